import json, sys, pyarrow.parquet as pq
rows = pq.read_table(sys.argv[1]).to_pylist()
print(json.dumps([[r["episode"], r["time_ns"], r["visible"], r["point_px"], r["ee_pose"][:3]] for r in rows]))
