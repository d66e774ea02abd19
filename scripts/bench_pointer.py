#!/usr/bin/env python3
"""Plain onnxruntime beside tracekit on the same model and frames.

Two uses:

  .venv/bin/python scripts/bench_pointer.py MODEL.onnx FRAMES.npy [--threads N] [--batches 1,8,32]
      FRAMES.npy holds float32 [N, 3, H, W] model input (already prepared). Prints one line per
      batch size: `batch B: F frames/s` (the Rust bench `annotate/benches/pointer.rs` calls this).

  .venv/bin/python scripts/bench_pointer.py MODEL.onnx --cli [--tracekit PATH] [--threads N]
      Synthesises a set (12 episodes of the rig look of tests/rig_pointer.rs, 320x240, or
      --dataset DS, copied), writes every third-view frame with `tracekit frames --every 1`, and
      per batch size times
        - bare onnxruntime on those frames decoded and prepared beforehand (only `run` timed),
        - onnxruntime in Python end to end (PIL decode, resize, normalise, `run`, one thread),
        - `tracekit annotate --method model` on the whole dataset (wall time of the command:
          Parquet reading, JPEG decoding, resizing, inference, traces, writing),
      and prints a Markdown table with the ratio tracekit / bare.
"""

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parent.parent
LOOK = ["--gripper", "parallel", "--background", "clutter", "--lighting", "varied"]


def session(model, threads):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(model), opts, providers=["CPUExecutionProvider"])


def bare(sess, frames, batch):
    """Frames/s of `run` alone over `frames` in batches (one warm-up call first)."""
    name = sess.get_inputs()[0].name
    sess.run(None, {name: frames[:batch]})
    start = time.perf_counter()
    for i in range(0, len(frames) - batch + 1, batch):
        sess.run(None, {name: np.ascontiguousarray(frames[i : i + batch])})
    done = (len(frames) // batch) * batch
    return done / (time.perf_counter() - start)


def card_of(sess):
    text = sess.get_modelmeta().custom_metadata_map.get("tracekit.card")
    if text is None:
        sys.exit("the model has no embedded card (tracekit.card); --cli needs one")
    return tomllib.loads(text)


def prepare(jpeg_bytes, card):
    """A frame as the card prepares it: stretched (triangle filter), scaled, NCHW."""
    from PIL import Image

    inp = card["input"]
    img = Image.open(io.BytesIO(jpeg_bytes)).convert("RGB")
    if inp.get("resize", "stretch") != "stretch":
        sys.exit("--cli handles stretch cards only")
    w, h = inp.get("width", img.width), inp.get("height", img.height)
    if (w, h) != img.size:
        img = img.resize((w, h), Image.Resampling.BILINEAR)
    x = np.asarray(img, dtype=np.float32)
    if inp.get("color", "rgb") == "bgr":
        x = x[:, :, ::-1]
    mean = np.asarray(inp.get("mean", [0, 0, 0]), dtype=np.float32)
    std = np.asarray(inp.get("std", [1, 1, 1]), dtype=np.float32)
    x = (x * np.float32(inp.get("scale", 1.0)) - mean) / std
    return x.transpose(2, 0, 1) if inp.get("layout", "NCHW") == "NCHW" else x


def end_to_end(sess, jpegs, card, batch):
    """Frames/s of decode + prepare + `run` in Python, one batch after another."""
    name = sess.get_inputs()[0].name
    start = time.perf_counter()
    for i in range(0, len(jpegs) - batch + 1, batch):
        x = np.stack([prepare(j, card) for j in jpegs[i : i + batch]])
        sess.run(None, {name: x})
    done = (len(jpegs) // batch) * batch
    return done / (time.perf_counter() - start)


def run(cmd):
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{out.stderr}")
    return out.stdout


def cli(args):
    tk = Path(args.tracekit) if args.tracekit else ROOT / "target/debug/tracekit"
    if not tk.is_file():
        sys.exit(f"{tk} does not exist (cargo build --bin tracekit, or --tracekit PATH)")
    sess = session(args.model, args.threads)
    card = card_of(sess)
    tmp = Path(tempfile.mkdtemp(prefix="bench_pointer_"))
    try:
        ds = tmp / "ds"
        if args.dataset:
            shutil.copytree(args.dataset, ds, ignore=shutil.ignore_patterns("annotations"))
        else:
            rec = tmp / "rec"
            run([tk, "synth", "--out", rec, "--episodes", str(args.episodes), "--seed", "912",
                 "--camera-jitter", "0.03", *LOOK])
            run([tk, "convert", rec, "--out", ds])
        run([tk, "frames", ds, "--out", tmp / "frames", "--every", "1"])
        rows = [json.loads(line) for line in open(tmp / "frames/frames.jsonl")]
        jpegs = [(tmp / "frames" / r["file"]).read_bytes() for r in rows]
        frames = np.stack([prepare(j, card) for j in jpegs]).astype(np.float32)
        size = os.path.getsize(args.model)
        print(f"model {args.model} ({size} bytes), {len(jpegs)} frames "
              f"{rows[0]['width']}x{rows[0]['height']} -> input {frames.shape[1:]}, "
              f"{args.threads} threads, load average {os.getloadavg()[0]:.1f}")
        print()
        print("| batch | bare onnxruntime, prepared input (frames/s) | onnxruntime + PIL decode "
              "in Python (frames/s) | tracekit annotate (frames/s) | tracekit / bare |")
        print("|---|---|---|---|---|")
        for batch in [int(b) for b in args.batches.split(",")]:
            b = bare(sess, frames, batch)
            e = end_to_end(sess, jpegs, card, batch)
            shutil.rmtree(ds / "annotations", ignore_errors=True)
            start = time.perf_counter()
            run([tk, "annotate", ds, "--method", "model", "--model", args.model,
                 "--batch", str(batch), "--threads", str(args.threads)])
            t = len(jpegs) / (time.perf_counter() - start)
            print(f"| {batch} | {b:.1f} | {e:.1f} | {t:.1f} | {t / b:.2f} |", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("frames", nargs="?", help="FRAMES.npy (prepared input); not with --cli")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", default="1,8,32")
    ap.add_argument("--cli", action="store_true", help="time tracekit annotate beside onnxruntime")
    ap.add_argument("--tracekit", help="the tracekit binary (default: target/debug/tracekit)")
    ap.add_argument("--dataset", help="--cli: a dataset to copy instead of a synthetic one")
    ap.add_argument("--episodes", type=int, default=12, help="--cli: synthetic episodes")
    args = ap.parse_args()
    if args.cli:
        return cli(args)
    if not args.frames:
        sys.exit("give FRAMES.npy, or --cli")
    sess = session(args.model, args.threads)
    frames = np.load(args.frames)
    for batch in [int(b) for b in args.batches.split(",")]:
        print(f"batch {batch}: {bare(sess, frames, batch):.1f} frames/s")


if __name__ == "__main__":
    main()
