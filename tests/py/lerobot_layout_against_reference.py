import sys, json, pyarrow.parquet as pq
ours, real, dataset = sys.argv[1], sys.argv[2], sys.argv[3]
problems = []
def load(p): return json.load(open(p))
oi, ri = load(ours + "/meta/info.json"), load(real + "/meta/info.json")
if set(oi) != set(ri): problems.append(f"info keys {sorted(set(oi) ^ set(ri))}")
for k in ri:
    if k in oi and k != "video_path" and type(oi[k]) != type(ri[k]): problems.append(f"info {k}: {type(oi[k])} vs {type(ri[k])}")
for name, f in ri["features"].items():
    if name in oi["features"] and f["dtype"] != "video":
        o = oi["features"][name]
        if o["dtype"] != f["dtype"] or len(o["shape"]) != len(f["shape"]): problems.append(f"feature {name}: {o} vs {f}")
def norm_type(t):
    s = str(t)
    import re
    return re.sub(r"\[\d+\]", "[n]", s)
for rel in ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"]:
    o, r = pq.read_schema(ours + "/" + rel), pq.read_schema(real + "/" + rel)
    for f in r:
        if f.name.startswith("videos/") or "observation.images" in f.name: continue
        if f.name not in o.names: problems.append(f"{rel}: missing column {f.name}"); continue
        if norm_type(o.field(f.name).type) != norm_type(f.type): problems.append(f"{rel}: {f.name} {o.field(f.name).type} vs {f.type}")
    if set(r.metadata or {}) != set(o.metadata or {}): problems.append(f"{rel}: schema metadata keys differ")
od = pq.read_table(ours + "/data/chunk-000/file-000.parquet")
img = od.schema.field("observation.images.third_view").type
if str(img) != "struct<bytes: binary, path: string>": problems.append(f"image type {img}")
vt = od.column("observation.visual_trace").to_pylist()[0]
if len(vt) != oi["features"]["observation.visual_trace"]["shape"][0] or len(vt[0]) != 2: problems.append("visual_trace shape")
hf = json.loads(od.schema.metadata[b"huggingface"])["info"]["features"]
if set(hf) != set(oi["features"]): problems.append("huggingface features differ from info.json")
if hf["observation.images.third_view"]["_type"] != "Image": problems.append("image feature type")
os_, rs = load(ours + "/meta/stats.json"), load(real + "/meta/stats.json")
for name in ["observation.state", "action", "timestamp", "frame_index", "index"]:
    if set(os_[name]) != set(rs[name]): problems.append(f"stats keys {name}")
ep = pq.read_table(ours + "/meta/episodes/chunk-000/file-000.parquet").to_pylist()
if [e["episode_index"] for e in ep] != list(range(len(ep))): problems.append("episode indices")
if sum(e["length"] for e in ep) != oi["total_frames"] or ep[-1]["dataset_to_index"] != oi["total_frames"]: problems.append("row ranges")
if od.num_rows != oi["total_frames"]: problems.append("rows")
idx = od.column("episode_index").to_pylist()
for e in ep:
    if set(idx[e["dataset_from_index"]:e["dataset_to_index"]]) != {e["episode_index"]}: problems.append(f"range of episode {e['episode_index']}")
tasks = pq.read_table(ours + "/meta/tasks.parquet").to_pandas() if False else pq.read_table(ours + "/meta/tasks.parquet").to_pylist()
if [t["task_index"] for t in tasks] != list(range(oi["total_tasks"])): problems.append("task indices")
# LeRobot's timestamps: frame_index / fps exactly; the recording clock in source_time_ns.
fps = oi["fps"]
import numpy as np
ts = od.column("timestamp").to_numpy()
fi = od.column("frame_index").to_numpy()
if not np.array_equal(ts, (fi / fps).astype(np.float32)): problems.append("timestamp != frame_index / fps")
import glob
steps = [r for f in sorted(glob.glob(dataset + "/steps/*.parquet")) for r in pq.read_table(f, columns=["episode_index", "frame_index", "time_ns"]).to_pylist()]
clock = {(r["episode_index"], r["frame_index"]): r["time_ns"] for r in steps}
src = {e["episode_index"]: e["dataset_episode_index"] for e in load(ours + "/meta/tracekit.json")["episodes"]}
got = od.select(["episode_index", "frame_index", "observation.source_time_ns"]).to_pylist()
if any(clock[(src[r["episode_index"]], r["frame_index"])] != r["observation.source_time_ns"] for r in got): problems.append("source_time_ns != time_ns")
if oi["features"]["observation.source_time_ns"] != {"dtype": "int64", "shape": [1], "names": None}: problems.append("source_time_ns feature")
# Names as the real sample writes them; robot_type from the flag.
for name in ["observation.state", "action"]:
    if set(oi["features"][name]["names"]) != set(ri["features"][name]["names"]): problems.append(f"names of {name}")
if oi["robot_type"] != "synthetic_arm": problems.append("robot_type")
# Image statistics as LeRobot's compute_stats: count = frames sampled (sample_indices).
def n_sampled(n):
    lo = min(100, n)
    return max(lo, min(int(n ** 0.75), 10000))
lengths = {e["episode_index"]: e["length"] for e in ep}
for e in ep:
    if e["stats/observation.images.third_view/count"] != [n_sampled(e["length"])]: problems.append(f"image count of episode {e['episode_index']}")
    if e["stats/observation.state/count"] != [e["length"]]: problems.append("state count")
train = range(*map(int, oi["splits"]["train"].split(":")))
if os_["observation.images.third_view"]["count"] != [sum(n_sampled(lengths[i]) for i in train)]: problems.append("image count in stats.json")
if os_["timestamp"]["count"] != [sum(lengths[i] for i in train)]: problems.append("frame count in stats.json")
print(json.dumps({"problems": problems, "splits": oi["splits"], "episodes": len(ep)}))
