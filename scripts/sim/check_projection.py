"""Compare tracekit's gripper pixels with robosuite's ground truth.

    .venv/bin/python scripts/sim/check_projection.py RECORDINGS DATASET [--max-median PX]

RECORDINGS is a scripts/sim/record.py output (ground_truth.json), DATASET the tracekit dataset
converted from it and annotated (annotations/points.parquet). Each step is matched to its
recorded frame by its source (`file.hdf5#demo_N`) and time (`time_ns` x fps), and its pixel is
compared with robosuite's own projection of the end-effector site and with the fingertips'
midpoint in the segmentation mask. Prints one JSON line (frames, median/p95/max error in pixels
against each); exits 1 when the median error against robosuite's projection is at least
--max-median (default 1 px).
"""

import argparse
import json
import os
import sys

import numpy as np
import pyarrow.parquet as pq


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("recordings")
    parser.add_argument("dataset")
    parser.add_argument("--max-median", type=float, default=1.0)
    args = parser.parse_args()
    with open(os.path.join(args.recordings, "ground_truth.json")) as f:
        truth = json.load(f)
    with open(os.path.join(args.dataset, "dataset.json")) as f:
        fps = json.load(f)["fps"]
    episodes = pq.read_table(os.path.join(args.dataset, "episodes.parquet")).to_pylist()
    source = {e["episode_index"]: e["source"] for e in episodes}
    times = {}
    steps_dir = os.path.join(args.dataset, "steps")
    for name in sorted(os.listdir(steps_dir)):
        t = pq.read_table(os.path.join(steps_dir, name), columns=["episode_index", "frame_index", "time_ns"])
        for row in t.to_pylist():
            times[(row["episode_index"], row["frame_index"])] = row["time_ns"]
    points = pq.read_table(os.path.join(args.dataset, "annotations", "points.parquet")).to_pylist()
    to_projection, to_mask = [], []
    missing = 0
    for p in points:
        if p["camera"] != "third_view":
            continue
        path, demo = source[p["episode_index"]].rsplit("#", 1)
        stem = os.path.splitext(os.path.basename(path))[0]
        frame = round(times[(p["episode_index"], p["frame_index"])] * fps / 1e9)
        gt = truth[stem][demo]
        if p["point_px"] is None:
            missing += 1
            continue
        xy = np.array(p["point_px"], dtype=np.float64)
        to_projection.append(np.linalg.norm(xy - np.array(gt["projection"][frame])))
        if gt["fingertips"][frame] is not None:
            to_mask.append(np.linalg.norm(xy - np.array(gt["fingertips"][frame])))

    def summary(errors):
        if not errors:
            return None
        e = np.array(errors)
        return {
            "median": round(float(np.median(e)), 4),
            "p95": round(float(np.percentile(e, 95)), 4),
            "max": round(float(e.max()), 4),
        }

    report = {
        "frames": len(to_projection),
        "missing": missing,
        "vs_robosuite_projection_px": summary(to_projection),
        "mask_frames": len(to_mask),
        "vs_fingertip_mask_px": summary(to_mask),
    }
    print(json.dumps(report))
    if not to_projection or report["vs_robosuite_projection_px"]["median"] >= args.max_median:
        sys.exit(1)


if __name__ == "__main__":
    main()
