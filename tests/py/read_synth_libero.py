import json, sys, pathlib
import h5py, numpy as np
import pyarrow.parquet as pq
rec = pathlib.Path(sys.argv[1])
gt = pq.read_table(rec / "ground_truth.parquet").to_pylist()
out = {"files": {}, "checked": 0, "magenta": 0}
for path in sorted(rec.glob("*_demo.hdf5")):
    with h5py.File(path, "r") as f:
        data = f["data"]
        info = json.loads(data.attrs["problem_info"])
        demos = {}
        for name in data:
            g = data[name]
            obs = g["obs"]
            t = g["actions"].shape[0]
            demos[name] = {
                "shapes": {k: list(obs[k].shape) for k in obs},
                "actions": list(g["actions"].shape),
                "dones_last": int(g["dones"][-1]),
                "has_camera": "agentview" in g.attrs["model_file"],
            }
            rows = [r for r in gt if r["episode"] == f"{path.stem}/{name}"]
            demos[name]["gt_rows"] = len(rows)
            img = obs["agentview_rgb"]
            for r in rows[::7]:
                if not r["visible"]:
                    continue
                x, y = (int(round(v)) for v in r["point_px"])
                p = img[r["frame"], y, x].astype(int)
                out["checked"] += 1
                out["magenta"] += int(p[0] > 140 and p[2] > 120 and p[1] < 110)
        out["files"][path.name] = {"label": info["language_instruction"], "demos": demos}
print(json.dumps(out))
