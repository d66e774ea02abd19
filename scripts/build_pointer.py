#!/usr/bin/env python3
"""Build the default gripper pointer, models/gripper_pointer.onnx, and its card.

The synthetic gripper is painted a saturated magenta (about sRGB 230, 40, 210, shaded), a hue
nothing else in the scene has. The graph is a classic colour-heatmap detector written in ONNX
operators, so it runs through ONNX Runtime like any other pointing model:

  image [N,3,H,W] float RGB in 0..1 (any H, W)
    -> per-pixel magenta membership in 0..1, invariant to shading: the chroma
       (min(R,B) - G) / max(R,G,B), the red/blue balance |R-B| / max and the brightness max
       each pass a soft ramp and the three are multiplied
    -> a 33x33 matched filter (ONNX Conv): the mean gripper-membership patch around the
       true tool point over training frames, normalised to sum 1. The palm centre (the tool
       point) is not the centroid of the gripper colour: the fingers hang below it and the
       dark arm link sits above, and the template encodes exactly that shape prior, averaged
       over the poses, openings and distances of the training frames
  heatmap [N,1,H,W]

The card (models/gripper_pointer.toml, also embedded as the metadata entry `tracekit.card`)
tells tracekit to take the heatmap's argmax and refine it with a centroid in a small window.

Training frames are a synthetic recording set with ground truth (`tracekit synth`); the
shipped model was built from seed 1000 (5 episodes), and the tests measure it on other
seeds. Deterministic: the same recordings give byte-identical files.

Usage:
  tracekit synth --out /tmp/pointer_train --episodes 5 --seed 1000
  .venv/bin/python scripts/build_pointer.py --train /tmp/pointer_train [--out models/gripper_pointer.onnx]
"""

import argparse
import pathlib

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

# Membership ramps: value v passes 0 below `lo`, 1 above `hi`, linear between.
CHROMA = (0.30, 0.50)  # (min(R,B) - G) / max: magenta (230,40,210) gives 0.74 at any shading
BALANCE = (0.45, 0.25)  # |R - B| / max, decreasing ramp: magenta 0.09, violet/blue/red 0.5..1
BRIGHT = (0.10, 0.20)  # max(R,G,B): very dark pixels have unreliable hue after JPEG
RADIUS = 16  # the matched filter is (2 RADIUS + 1) square
RANK = 4  # separable terms kept of the matched filter
EPS = 1e-3

CARD = """\
# Model card of the default gripper pointer (built by scripts/build_pointer.py).
[model]
name = "gripper_pointer"
description = "Magenta gripper colour membership (chroma, balance, brightness ramps) and a 33x33 matched filter of the gripper around its tool point, in ONNX operators"

[input]
name = "image"
layout = "NCHW"
# No fixed size: the graph is fully convolutional and runs on frames as stored.
color = "rgb"
scale = 0.00392156862745098
mean = [0.0, 0.0, 0.0]
std = [1.0, 1.0, 1.0]

[output]
kind = "heatmap"
name = "heatmap"
layout = "NCHW"
channel = 0
decode = "argmax"
refine_radius = 2
min_score = 0.05
"""


def const(name, value):
    return numpy_helper.from_array(np.asarray(value, dtype=np.float32), name)


def ramp(nodes, inits, x, lo, hi, out):
    """Clip((x - lo) / (hi - lo), 0, 1); a decreasing ramp when hi < lo."""
    inits.append(const(f"{out}_lo", lo))
    inits.append(const(f"{out}_inv", 1.0 / (hi - lo)))
    nodes.append(helper.make_node("Sub", [x, f"{out}_lo"], [f"{out}_d"]))
    nodes.append(helper.make_node("Mul", [f"{out}_d", f"{out}_inv"], [f"{out}_s"]))
    nodes.append(helper.make_node("Clip", [f"{out}_s", "zero", "one"], [out]))


def build(template):
    nodes, inits = [], []
    inits += [const("zero", 0.0), const("one", 1.0), const("eps", EPS)]
    for i, c in enumerate("rgb"):
        inits.append(numpy_helper.from_array(np.array([i], dtype=np.int64), f"{c}_start"))
        inits.append(numpy_helper.from_array(np.array([i + 1], dtype=np.int64), f"{c}_end"))
    inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "axis_c"))
    for c in "rgb":
        nodes.append(helper.make_node("Slice", ["image", f"{c}_start", f"{c}_end", "axis_c"], [c]))
    nodes.append(helper.make_node("Max", ["r", "g", "b"], ["vmax"]))
    nodes.append(helper.make_node("Min", ["r", "b"], ["rb_min"]))
    nodes.append(helper.make_node("Add", ["vmax", "eps"], ["vmax_eps"]))
    nodes.append(helper.make_node("Sub", ["rb_min", "g"], ["chroma_num"]))
    nodes.append(helper.make_node("Div", ["chroma_num", "vmax_eps"], ["chroma"]))
    nodes.append(helper.make_node("Sub", ["r", "b"], ["rb_diff"]))
    nodes.append(helper.make_node("Abs", ["rb_diff"], ["rb_abs"]))
    nodes.append(helper.make_node("Div", ["rb_abs", "vmax_eps"], ["balance"]))
    ramp(nodes, inits, "chroma", *CHROMA, "m_chroma")
    ramp(nodes, inits, "balance", *BALANCE, "m_balance")
    ramp(nodes, inits, "vmax", *BRIGHT, "m_bright")
    nodes.append(helper.make_node("Mul", ["m_chroma", "m_balance"], ["m_cb"]))
    nodes.append(helper.make_node("Mul", ["m_cb", "m_bright"], ["score"]))
    # The matched filter as a sum of RANK separable filters (the template's leading singular
    # vectors): a 33-tap column pass into RANK channels, a 33-tap row pass per channel, and
    # the channel sum; ~15x fewer operations than the dense 33x33 Conv, same peak.
    u, sv, vt = np.linalg.svd(template.astype(np.float64))
    cols = (u[:, :RANK] * np.sqrt(sv[:RANK])).T  # [RANK, K]
    rows = vt[:RANK] * np.sqrt(sv[:RANK])[:, None]  # [RANK, K]
    k = 2 * RADIUS + 1
    inits.append(numpy_helper.from_array(cols.astype(np.float32).reshape(RANK, 1, k, 1), "template_cols"))
    inits.append(numpy_helper.from_array(rows.astype(np.float32).reshape(RANK, 1, 1, k), "template_rows"))
    inits.append(numpy_helper.from_array(np.ones((1, RANK, 1, 1), np.float32), "channel_sum"))
    nodes.append(
        helper.make_node(
            "Conv", ["score", "template_cols"], ["filtered_cols"], name="matched_filter_cols",
            pads=[RADIUS, 0, RADIUS, 0],
        )
    )
    nodes.append(
        helper.make_node(
            "Conv", ["filtered_cols", "template_rows"], ["filtered"], name="matched_filter_rows",
            pads=[0, RADIUS, 0, RADIUS], group=RANK,
        )
    )
    nodes.append(helper.make_node("Conv", ["filtered", "channel_sum"], ["heatmap"], name="sum"))
    graph = helper.make_graph(
        nodes,
        "gripper_pointer",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, "H", "W"])],
        [helper.make_tensor_value_info("heatmap", TensorProto.FLOAT, ["N", 1, "H", "W"])],
        inits,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", 17)],
        producer_name="tracekit scripts/build_pointer.py",
        producer_version="1",
        ir_version=8,
    )
    model.doc_string = "Gripper pointer: magenta colour heatmap of the synthetic gripper"
    helper.set_model_props(model, {"tracekit.card": CARD})
    onnx.checker.check_model(model, full_check=True)
    return model


def membership_graph():
    """The per-pixel membership part alone (output `score`), to build the template with."""
    model = build(np.zeros((2 * RADIUS + 1, 2 * RADIUS + 1), np.float32))
    del model.graph.output[:]
    model.graph.output.extend(
        [helper.make_tensor_value_info("score", TensorProto.FLOAT, ["N", 1, "H", "W"])]
    )
    return model


def training_frames(rec):
    """Third-view frames of a synthetic recording set with their true tool pixels."""
    import io

    import pyarrow.parquet as pq
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from PIL import Image

    truth = pq.read_table(rec / "ground_truth.parquet").to_pylist()
    by_key = {(r["episode"], r["time_ns"]): r for r in truth}
    for path in sorted(rec.glob("episode_*.mcap")):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, _, _, msg in reader.iter_decoded_messages(
                topics=["/camera/third_view/image/compressed"]
            ):
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                row = by_key.get((path.stem, stamp))
                if row is None or not row["visible"] or row["point_px"] is None:
                    continue
                image = np.asarray(Image.open(io.BytesIO(bytes(msg.data))).convert("RGB"))
                yield image, row["point_px"]


def mean_template(rec):
    import onnxruntime as ort

    session = ort.InferenceSession(
        membership_graph().SerializeToString(), providers=["CPUExecutionProvider"]
    )
    acc = np.zeros((2 * RADIUS + 1, 2 * RADIUS + 1), np.float64)
    n = 0
    for image, (x, y) in training_frames(rec):
        score = session.run(None, {"image": image.astype(np.float32).transpose(2, 0, 1)[None] / 255.0})[0][0, 0]
        x, y = int(round(x)), int(round(y))
        if RADIUS <= x < score.shape[1] - RADIUS and RADIUS <= y < score.shape[0] - RADIUS:
            acc += score[y - RADIUS : y + RADIUS + 1, x - RADIUS : x + RADIUS + 1]
            n += 1
    if n < 50:
        raise SystemExit(f"only {n} usable training frames in {rec}; synthesise more episodes")
    template = acc / acc.sum()
    print(f"template from {n} frames of {rec}")
    return template


def main():
    root = pathlib.Path(__file__).resolve().parent.parent
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=pathlib.Path, required=True, help="a `tracekit synth` output directory")
    ap.add_argument("--out", type=pathlib.Path, default=root / "models" / "gripper_pointer.onnx")
    args = ap.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model = build(mean_template(args.train))
    tmp = args.out.with_suffix(".onnx.tmp")
    tmp.write_bytes(model.SerializeToString())
    tmp.replace(args.out)
    card = args.out.with_suffix(".toml")
    tmp = card.with_suffix(".toml.tmp")
    tmp.write_text(CARD)
    tmp.replace(card)
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes) and {card}")


if __name__ == "__main__":
    main()
