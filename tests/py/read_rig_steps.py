import sys, json, glob, hashlib, pyarrow.parquet as pq
d = sys.argv[1]
rows = [r for f in sorted(glob.glob(d + "/steps/*.parquet")) for r in pq.read_table(f).to_pylist()]
meta = json.load(open(d + "/dataset.json"))
cams = [c["name"] for c in meta["cameras"]]
print(json.dumps(dict(
    steps=[dict(t=r["time_ns"], s=r["observation.state"], a=r["action"],
                img=[hashlib.md5(r["observation.images." + c]["bytes"]).hexdigest() for c in cams])
           for r in rows],
    meta=meta)))
