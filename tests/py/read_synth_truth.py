import json, sys
import pyarrow.parquet as pq
t = pq.read_table(sys.argv[1])
print(json.dumps({"schema": [f"{f.name}:{f.type}" for f in t.schema], "rows": t.to_pylist()}))
