//! The model card of a trained pointer (the TOML `tracekit annotate` reads from the ONNX
//! metadata entry `tracekit.card`; its schema is annotate's `card.rs`).

use crate::net::{MIN_SCORE, REFINE_RADIUS, STRIDE};
use crate::train::Report;

pub(crate) const INPUT: &str = "image";
pub(crate) const OUTPUT: &str = "heatmap";

/// The card: stretch to the input size, RGB in 0..1, a sigmoid heatmap at stride 4 whose cell
/// (i, j) is centred on input pixel (4 j, 4 i), argmax refined by the 5x5 centroid.
pub(crate) fn card_toml(r: &Report) -> String {
    let holdout = r
        .holdout
        .as_ref()
        .map(|h| {
            format!(
                "; held-out median {:.2} px, p95 {:.2} px, misses {}/{}",
                h.median_px, h.p95_px, h.misses, h.frames
            )
        })
        .unwrap_or_default();
    format!(
        r#"# Model card of a gripper pointer trained by `tracekit pointer train`.
[model]
name = "rig_pointer"
description = "Gripper heatmap CNN trained on {frames} frames of camera {camera} ({method} labels, {steps} steps){holdout}"

[input]
name = "{INPUT}"
layout = "NCHW"
width = {size}
height = {size}
resize = "stretch"
color = "rgb"
scale = 0.00392156862745098
mean = [0.0, 0.0, 0.0]
std = [1.0, 1.0, 1.0]

[output]
kind = "heatmap"
name = "{OUTPUT}"
layout = "NCHW"
channel = 0
decode = "argmax"
refine_radius = {REFINE_RADIUS}
stride = [{STRIDE}.0, {STRIDE}.0]
offset = [0.0, 0.0]
min_score = {MIN_SCORE}
"#,
        frames = r.train_frames,
        camera = r.camera,
        method = r.label_method,
        steps = r.steps,
        size = r.input_size,
    )
}
