import sys, json, glob, pyarrow.parquet as pq
d = sys.argv[1]
steps = [pq.read_table(f).to_pylist() for f in sorted(glob.glob(d + "/steps/*.parquet"))]
rows = [r for t in steps for r in t]
eps = pq.read_table(d + "/episodes.parquet").to_pylist()
tasks = pq.read_table(d + "/tasks.parquet").to_pylist()
meta = json.load(open(d + "/dataset.json"))
print(json.dumps(dict(
    steps=[dict(e=r["episode_index"], f=r["frame_index"], t=r["time_ns"], ts=r["timestamp"], s=r["observation.state"], a=r["action"], img=len(r["observation.images.third_view"]["bytes"])) for r in rows],
    episodes=eps, tasks=tasks, meta=meta)))
