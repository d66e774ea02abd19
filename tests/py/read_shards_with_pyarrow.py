import sys, json, numpy as np, pyarrow.parquet as pq, pyarrow as pa
t = pa.concat_tables([pq.read_table(p) for p in sys.argv[1:]])
out = {}
for name in ["observation.state", "action", "trace_px", "trace_norm"]:
    a = np.array(t.column(name).to_pylist(), dtype=np.float64)
    if name.startswith("trace"):
        m = np.repeat(np.array(t.column("trace_valid").to_pylist()), 2, axis=1)
        a[~m] = np.nan
    cols = []
    for c in range(a.shape[1]):
        v = a[:, c][~np.isnan(a[:, c])]
        cols.append([len(v), v.mean(), v.std(), v.min(), v.max(), np.quantile(v, 0.01), np.quantile(v, 0.99)])
    out[name] = cols
print(json.dumps(out))
