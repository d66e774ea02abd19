import sys, json, glob, pyarrow.parquet as pq
rec, ds = sys.argv[1], sys.argv[2]
truth = pq.read_table(rec + "/ground_truth.parquet").to_pylist()
scenes = json.load(open(rec + "/scenes.json"))
rows = [r for f in sorted(glob.glob(ds + "/steps/*.parquet")) for r in pq.read_table(f).to_pylist()]
eps = pq.read_table(ds + "/episodes.parquet").to_pylist()
by_time = {(t["episode"], t["time_ns"]): t for t in truth}
src = {e["episode_index"]: e["source"].rsplit("/", 1)[-1].rsplit(".", 1)[0] for e in eps}
worst_pos = 0.0
worst_grip = 0.0
matched = 0
for r in rows:
    t = by_time.get((src[r["episode_index"]], r["time_ns"]))
    if t is None:
        continue
    matched += 1
    s = r["observation.state"]
    worst_pos = max(worst_pos, max(abs(a - b) for a, b in zip(s[:3], t["ee_pose"][:3])))
    dot = abs(sum(a * b for a, b in zip(s[3:7], t["ee_pose"][3:7])))
    worst_grip = max(worst_grip, abs(s[7] - t["gripper"]))
paused = {}
for t in truth:
    paused[t["episode"]] = paused.get(t["episode"], 0) + (1 if t["paused"] else 0)
frames = {}
for t in truth:
    frames[t["episode"]] = frames.get(t["episode"], 0) + 1
lengths = {src[e["episode_index"]]: e["length"] for e in eps}
print(json.dumps(dict(rows=len(rows), matched=matched, worst_pos=worst_pos, worst_grip=worst_grip,
    paused=paused, frames=frames, lengths=lengths, scenes=scenes)))
