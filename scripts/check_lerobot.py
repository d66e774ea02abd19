#!/usr/bin/env python3
"""Load a `tracekit export --format lerobot` output with the real LeRobot and compare it
with the tracekit dataset it came from.

    .venv-lerobot/bin/python scripts/check_lerobot.py EXPORT DATASET [--chunk 16] [--json]

Runs offline (HF_HUB_OFFLINE=1) in the venv of `scripts/setup.sh --lerobot`. Checks:
- `LeRobotDataset(repo_id, root=EXPORT)` opens it; every frame is read through a DataLoader;
- per frame: observation.state, action, observation.source_time_ns (the dataset's time_ns),
  the trace and its mask (annotations/traces.parquet) equal tracekit's own reading, and
  `timestamp == float32(frame_index / fps)`;
- images: LeRobot's decoded image equals the dataset's decoded JPEG/PNG exactly (image
  features); video features: the mean PSNR over each camera's frames (RGB, against the
  dataset's decoded images) must exceed --min-psnr dB (35), and the lowest frame's is reported;
- `delta_timestamps` chunks: `action` over the next --chunk steps equals the dataset's
  actions of those steps (padding past the episode end flagged by `action_is_pad`).
Prints a report (and a JSON summary with --json); exits 1 when a check fails.
"""

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import io

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
from PIL import Image


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


class Truth:
    """tracekit's own reading of the dataset: steps and traces by (episode, frame)."""

    def __init__(self, dataset: Path, cameras):
        cols = ["episode_index", "frame_index", "time_ns", "observation.state", "action"]
        cols += cameras
        self.steps = {}
        for part in sorted((dataset / "steps").glob("*.parquet")):
            t = pq.read_table(part, columns=cols)
            for ep in pc.unique(t.column("episode_index")).to_pylist():
                rows = t.filter(pc.equal(t.column("episode_index"), ep))
                self.steps[ep] = rows
        self.traces = {}
        tp = dataset / "annotations" / "traces.parquet"
        if tp.exists():
            t = pq.read_table(tp, columns=["episode_index", "frame_index", "trace_px", "trace_valid"])
            for ep in pc.unique(t.column("episode_index")).to_pylist():
                self.traces[ep] = t.filter(pc.equal(t.column("episode_index"), ep))
        self.cache = {}

    def episode(self, ep):
        if ep not in self.cache:
            self.cache.clear()
            s = self.steps[ep]
            d = {
                "frame_index": np.asarray(s.column("frame_index").to_numpy()),
                "time_ns": np.asarray(s.column("time_ns").to_numpy()),
                "state": np.stack(s.column("observation.state").to_numpy(zero_copy_only=False)),
                "action": np.stack(s.column("action").to_numpy(zero_copy_only=False)),
                "images": {c: s.column(c).to_pylist() for c in s.column_names if c.startswith("observation.images.")},
            }
            if ep in self.traces:
                t = self.traces[ep]
                d["trace"] = np.stack(t.column("trace_px").to_numpy(zero_copy_only=False))
                d["valid"] = np.stack(t.column("trace_valid").to_numpy(zero_copy_only=False))
            self.cache[ep] = d
        return self.cache[ep]

    def image(self, ep, camera, frame):
        v = self.episode(ep)["images"][camera][frame]
        return np.asarray(Image.open(io.BytesIO(v["bytes"])).convert("RGB"))


def same(a, b):
    """Equal arrays, NaN equal to NaN."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("export", type=Path)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--chunk", type=int, default=16, help="steps of the delta_timestamps action chunk")
    ap.add_argument("--min-psnr", type=float, default=35.0)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    import torch
    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    t0 = time.time()
    repo_id = "local/" + args.export.name
    ds = LeRobotDataset(repo_id, root=args.export)
    info = ds.meta.info
    fps = ds.fps
    mapping = json.loads((args.export / "meta" / "tracekit.json").read_text())
    to_source = {e["episode_index"]: e["dataset_episode_index"] for e in mapping["episodes"]}
    features = {k: dict(v) for k, v in info.features.items()}
    cameras = [k for k, f in features.items() if f["dtype"] in ("image", "video")]
    video = [k for k in cameras if features[k]["dtype"] == "video"]
    truth = Truth(args.dataset, cameras)
    problems = []

    def problem(text):
        if len(problems) < 50:
            problems.append(text)

    loader = torch.utils.data.DataLoader(ds, batch_size=args.batch_size, shuffle=False, num_workers=0)
    frames = 0
    exact_images = 0
    psnrs = {k: [] for k in video}
    ts_exact = 0
    for batch in loader:
        n = len(batch["index"])
        for i in range(n):
            ep = int(batch["episode_index"][i])
            fi = int(batch["frame_index"][i])
            src = to_source[ep]
            t = truth.episode(src)
            where = f"episode {ep} (dataset {src}) frame {fi}"
            ts = float(batch["timestamp"][i])
            if np.float32(ts) == np.float32(fi / fps):
                ts_exact += 1
            else:
                problem(f"{where}: timestamp {ts} != frame_index / fps = {fi / fps}")
            if not same(batch["observation.state"][i].numpy(), t["state"][fi]):
                problem(f"{where}: observation.state differs")
            if not same(batch["action"][i].numpy(), t["action"][fi]):
                problem(f"{where}: action differs")
            if "observation.source_time_ns" in batch and int(batch["observation.source_time_ns"][i]) != int(t["time_ns"][fi]):
                problem(f"{where}: observation.source_time_ns differs from time_ns")
            if "observation.visual_trace" in batch and "trace" in t:
                got = batch["observation.visual_trace"][i].numpy().reshape(-1)
                if not same(got, t["trace"][fi]):
                    problem(f"{where}: observation.visual_trace differs")
                if not same(batch["observation.visual_trace_mask"][i].numpy(), t["valid"][fi]):
                    problem(f"{where}: observation.visual_trace_mask differs")
            for cam in cameras:
                got = batch[cam][i]
                want = truth.image(src, cam, fi)
                img = (got.permute(1, 2, 0).numpy() * 255.0).round().clip(0, 255).astype(np.uint8)
                if img.shape != want.shape:
                    problem(f"{where}: {cam} is {img.shape}, the dataset's {want.shape}")
                    continue
                if cam in video:
                    psnrs[cam].append(psnr(img, want))
                elif np.array_equal(img, want):
                    exact_images += 1
                else:
                    problem(f"{where}: {cam} differs from the dataset's image")
            frames += 1
    iterate_s = time.time() - t0
    # What the MP4s hold, against what info.json says (LeRobot reads the pixel format from it).
    stream_pix_fmt = {}
    for cam in video:
        import av

        first = args.export / info.video_path.format(video_key=cam, chunk_index=0, file_index=0)
        with av.open(str(first)) as c:
            stream_pix_fmt[cam] = c.streams.video[0].format.name
        if stream_pix_fmt[cam] != features[cam].get("info", {}).get("video.pix_fmt"):
            problem(f"{cam}: {first} is {stream_pix_fmt[cam]}, info.json says {features[cam].get('info', {}).get('video.pix_fmt')}")
    for cam, values in psnrs.items():
        if values and float(np.mean(values)) <= args.min_psnr:
            worst = int(np.argmin(values))
            problem(f"{cam}: mean PSNR {np.mean(values):.2f} dB <= {args.min_psnr} (lowest {values[worst]:.2f} dB at frame {worst} of the export)")
    if frames != info.total_frames or frames != len(ds):
        problem(f"iterated {frames} frames; info.json says {info['total_frames']}, len {len(ds)}")

    # delta_timestamps: the next `chunk` actions, at the first, a middle and the last frames.
    chunk = [k / fps for k in range(args.chunk)]
    cds = LeRobotDataset(repo_id, root=args.export, delta_timestamps={"action": chunk})
    chunks = 0
    padded = 0
    eps = cds.meta.episodes
    for ep in range(cds.meta.total_episodes):
        start = int(eps["dataset_from_index"][ep])
        end = int(eps["dataset_to_index"][ep])
        length = end - start
        t = truth.episode(to_source[ep])
        for fi in sorted({0, length // 2, max(0, length - args.chunk // 2), length - 1}):
            item = cds[start + fi]
            a = item["action"].numpy()
            pad = item["action_is_pad"].numpy()
            if a.shape != (args.chunk, t["action"].shape[1]):
                problem(f"chunk at episode {ep} frame {fi}: shape {a.shape}")
                continue
            for k in range(args.chunk):
                want_pad = fi + k >= length
                if bool(pad[k]) != want_pad:
                    problem(f"chunk at episode {ep} frame {fi}: step {k} action_is_pad {bool(pad[k])}")
                src_frame = min(fi + k, length - 1)
                if not same(a[k], t["action"][src_frame]):
                    problem(f"chunk at episode {ep} frame {fi}: step {k} is not the action of frame {src_frame}")
            padded += int(pad.sum())
            chunks += 1

    summary = {
        "lerobot": lerobot.__version__ if hasattr(lerobot, "__version__") else "?",
        "export": str(args.export),
        "episodes": ds.meta.total_episodes,
        "frames": frames,
        "fps": fps,
        "cameras": {k: features[k]["dtype"] for k in cameras},
        "video_codec": {k: features[k].get("info", {}).get("video.codec") for k in video},
        "video_pix_fmt": {k: features[k].get("info", {}).get("video.pix_fmt") for k in video},
        "stream_pix_fmt": stream_pix_fmt,
        "video_backend": getattr(ds, "_video_backend", "?") if video else None,
        "timestamps_exact": ts_exact,
        "images_equal": exact_images,
        "psnr_db": {k: {"min": round(min(v), 2), "mean": round(float(np.mean(v)), 2)} for k, v in psnrs.items() if v},
        "action_chunks": chunks,
        "chunk_steps": args.chunk,
        "padded_steps": padded,
        "seconds": round(time.time() - t0, 1),
        "iterate_seconds": round(iterate_s, 1),
        "problems": problems,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"lerobot {summary['lerobot']}: {args.export} loaded offline, {summary['episodes']} episodes, {frames} frames at {fps} fps ({summary['seconds']} s)")
        for k in cameras:
            kind = features[k]["dtype"]
            if kind == "video":
                p = summary["psnr_db"].get(k, {})
                print(f"  {k}: video ({summary['video_codec'][k]} {summary['stream_pix_fmt'][k]}, decoded by {getattr(ds, "_video_backend", "?")}), PSNR min {p.get('min')} dB, mean {p.get('mean')} dB over {len(psnrs[k])} frames")
            else:
                print(f"  {k}: image, equal to the dataset's")
        print(f"  images equal: {exact_images}; timestamps == frame_index / fps: {ts_exact} of {frames}")
        print(f"  state, action, source_time_ns, trace, mask compared on every frame")
        print(f"  {chunks} delta_timestamps action chunks of {args.chunk} steps ({padded} padded steps past episode ends)")
        print(f"  {len(problems)} problems" + ("" if not problems else ":"))
        for p in problems:
            print("   -", p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
