#!/usr/bin/env python3
"""Plain onnxruntime on the same decoded frames the Rust pointer bench uses: the bound to approach.

Usage: .venv/bin/python scripts/bench_pointer.py MODEL.onnx FRAMES.npy [--threads N]
FRAMES.npy holds float32 [N, 3, H, W] model input (already scaled). Prints one line per batch
size: `batch B: F frames/s`.
"""

import argparse
import time

import numpy as np
import onnxruntime as ort


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("frames")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", default="1,8,32")
    args = ap.parse_args()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = args.threads
    opts.inter_op_num_threads = 1
    session = ort.InferenceSession(args.model, opts, providers=["CPUExecutionProvider"])
    name = session.get_inputs()[0].name
    frames = np.load(args.frames)
    for batch in [int(b) for b in args.batches.split(",")]:
        session.run(None, {name: frames[:batch]})  # warm-up
        start = time.perf_counter()
        for i in range(0, len(frames) - batch + 1, batch):
            session.run(None, {name: frames[i : i + batch]})
        done = (len(frames) // batch) * batch
        secs = time.perf_counter() - start
        print(f"batch {batch}: {done / secs:.1f} frames/s")


if __name__ == "__main__":
    main()
