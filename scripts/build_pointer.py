#!/usr/bin/env python3
"""Build the default gripper pointer, models/gripper_pointer.onnx, and its card.

The synthetic gripper is painted a saturated magenta (about sRGB 230, 40, 210, shaded), a hue
nothing else in the scene has. The graph is a classic colour-heatmap detector written in ONNX
operators, so it runs through ONNX Runtime like any other pointing model:

  image [N,3,H,W] float RGB in 0..1 (any H, W)
    -> per-pixel magenta membership in 0..1, invariant to shading: the chroma
       (min(R,B) - G) / max(R,G,B), the red/blue balance |R-B| / max and the brightness max
       each pass a soft ramp and the three are multiplied
    -> two 5x5 box filters (a 9x9 triangular blur): the heatmap peaks at the centre of the
       densest patch of gripper colour, the palm, rather than on a thin finger
  heatmap [N,1,H,W]

The card (models/gripper_pointer.toml, also embedded as the metadata entry `tracekit.card`)
tells tracekit to take the heatmap's argmax and refine it with a centroid in a small window.

Deterministic: the same script gives byte-identical files.

Usage: .venv/bin/python scripts/build_pointer.py [--out models/gripper_pointer.onnx]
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
BLUR = 5  # box size of each of the two blur passes
EPS = 1e-3

CARD = """\
# Model card of the default gripper pointer (built by scripts/build_pointer.py).
[model]
name = "gripper_pointer"
description = "Magenta gripper colour heatmap in ONNX operators (chroma, balance, brightness ramps; 9x9 blur)"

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
refine_radius = 4
min_score = 0.15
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


def build():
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
    pad = BLUR // 2
    for i, (src, dst) in enumerate([("score", "blur1"), ("blur1", "heatmap")]):
        nodes.append(
            helper.make_node(
                "AveragePool",
                [src],
                [dst],
                name=f"blur{i}",
                kernel_shape=[BLUR, BLUR],
                pads=[pad, pad, pad, pad],
                strides=[1, 1],
                count_include_pad=1,
            )
        )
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


def main():
    root = pathlib.Path(__file__).resolve().parent.parent
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=root / "models" / "gripper_pointer.onnx")
    args = ap.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model = build()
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
