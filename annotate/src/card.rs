//! Model cards: how to feed a pointing model and read its output.
//!
//! A card is a small TOML file (beside the model as `MODEL.toml`, or embedded in the ONNX file's
//! metadata under the key [`METADATA_KEY`]) with three tables:
//!
//! ```toml
//! [model]
//! name = "gripper_pointer"
//!
//! [input]
//! name = "image"          # the graph input to feed
//! layout = "NCHW"         # or "NHWC"
//! width = 320             # optional: without a size frames are fed as stored
//! height = 240            #   (fully convolutional models)
//! resize = "stretch"      # or "letterbox" (aspect kept, padded with pad_value)
//! color = "rgb"           # or "bgr"
//! scale = 0.0039215686    # value = (pixel * scale - mean[c]) / std[c], pixel in 0..255
//! mean = [0.0, 0.0, 0.0]
//! std = [1.0, 1.0, 1.0]
//!
//! [output]
//! kind = "heatmap"        # or "point" or "keypoints"
//! name = "heatmap"
//! ```
//!
//! Points come back in the pixels of the frame as stored, whatever the resize.

use std::path::Path;

use image::RgbImage;
use serde::{Deserialize, Serialize};

/// The ONNX metadata key under which a card's TOML text may be embedded in the model.
pub const METADATA_KEY: &str = "tracekit.card";

/// Errors reading or checking a model card.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CardError {
    /// The card file could not be read.
    #[error("cannot read model card {path}")]
    Read {
        /// The card file.
        path: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The card is not valid TOML of the card's shape.
    #[error("model card {origin} is malformed")]
    Parse {
        /// Where the card came from (a path, or the metadata of a model).
        origin: String,
        /// The TOML parser's error.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// The card parses but says something impossible.
    #[error("model card {origin}: {problem}")]
    Invalid {
        /// Where the card came from (a path, or the metadata of a model).
        origin: String,
        /// What is impossible.
        problem: CardProblem,
    },
}

/// What a model card says that cannot be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CardProblem {
    /// Only one of `input.width` and `input.height` is given.
    #[error("input.width and input.height go together")]
    HalfSize,
    /// The input size is zero.
    #[error("input size must be positive")]
    ZeroSize,
    /// `input.scale` or `input.mean` is NaN or infinite.
    #[error("input.scale and input.mean must be finite")]
    ScaleMean,
    /// `input.std` is NaN, infinite or zero.
    #[error("input.std must be finite and non-zero")]
    Std,
    /// `output.index` names no keypoint (or there are none).
    #[error("output.index {index} is not one of the {count} keypoints")]
    KeypointIndex {
        /// The keypoint index given.
        index: usize,
        /// Keypoints the model outputs.
        count: usize,
    },
    /// The soft-argmax temperature is not positive.
    #[error("output.temperature must be positive")]
    Temperature,
}

/// Why an output of the model cannot be read the way its card says.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum OutputProblem {
    /// The output's first axis is not a batch axis.
    #[error("the output has no batch axis (shape {shape:?})")]
    NoBatchAxis {
        /// The output's shape.
        shape: Vec<i64>,
    },
    /// The score index lies outside the score tensor's values per frame.
    #[error("score index {index} is outside its {values} values")]
    ScoreIndex {
        /// The index the card gives.
        index: usize,
        /// Values per frame of the score tensor.
        values: usize,
    },
    /// A point output has neither 2 nor 3 values per frame.
    #[error("a point output has 2 or 3 values per frame, this one {values} (shape {shape:?})")]
    PointValues {
        /// Values per frame.
        values: usize,
        /// The output's shape.
        shape: Vec<i64>,
    },
    /// A keypoint output has another number of values per frame than its keypoints need.
    #[error(
        "{count} keypoints need {} values per frame, the output has {values} (shape {shape:?})",
        2 * count
    )]
    KeypointValues {
        /// Keypoints the card names.
        count: usize,
        /// Values per frame.
        values: usize,
        /// The output's shape.
        shape: Vec<i64>,
    },
    /// A heatmap output has another rank than its layout.
    #[error(
        "a {layout:?} heatmap needs rank {}, the output has shape {shape:?}",
        if *layout == HeatmapLayout::Nhw { 3 } else { 4 }
    )]
    HeatmapRank {
        /// The card's heatmap layout.
        layout: HeatmapLayout,
        /// The output's shape.
        shape: Vec<i64>,
    },
    /// The card's heatmap channel does not exist.
    #[error("heatmap channel {channel} does not exist (the output has {channels})")]
    HeatmapChannel {
        /// The channel the card names.
        channel: usize,
        /// Channels of the output.
        channels: usize,
    },
    /// The heatmap has no cell.
    #[error("the heatmap is empty (shape {shape:?})")]
    EmptyHeatmap {
        /// The output's shape.
        shape: Vec<i64>,
    },
    /// The decoded point or score is NaN or infinite.
    #[error("the output is not finite")]
    NotFinite,
}

/// A model card: what the model is, how to feed it, how to read it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// Name and description.
    #[serde(default)]
    pub model: ModelInfo,
    /// How frames are fed to the model.
    pub input: InputSpec,
    /// What the model outputs and how to read it.
    pub output: OutputSpec,
}

/// Free-form description of the model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    /// The model's name.
    #[serde(default)]
    pub name: String,
    /// What the model is, in words.
    #[serde(default)]
    pub description: String,
}

/// Tensor layout of an image input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Layout {
    /// Batch, channel, height, width.
    #[serde(rename = "NCHW", alias = "nchw")]
    Nchw,
    /// Batch, height, width, channel.
    #[serde(rename = "NHWC", alias = "nhwc")]
    Nhwc,
}

/// How a frame is brought to the model's input size.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Resize {
    /// Scale each axis independently to the input size.
    #[default]
    Stretch,
    /// Scale uniformly to fit, centre, pad the rest with `pad_value`.
    Letterbox,
}

/// Channel order the model expects.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColorOrder {
    /// Red, green, blue.
    #[default]
    Rgb,
    /// Blue, green, red (OpenCV models).
    Bgr,
}

/// The image input of the model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// The input tensor's name.
    pub name: String,
    /// Where the channel axis sits.
    pub layout: Layout,
    /// Input width in pixels; `None`: the graph's, else the frame's.
    #[serde(default)]
    pub width: Option<u32>,
    /// Input height in pixels; `None`: the graph's, else the frame's.
    #[serde(default)]
    pub height: Option<u32>,
    /// How a frame is brought to the input size.
    #[serde(default)]
    pub resize: Resize,
    /// Raw value (0..255) written into padding, before scaling.
    #[serde(default)]
    pub pad_value: f32,
    /// Channel order.
    #[serde(default)]
    pub color: ColorOrder,
    /// Factor on raw 0..255 values before `mean` and `std`: `(raw * scale - mean) / std`.
    #[serde(default = "one")]
    pub scale: f32,
    /// Subtracted per channel after `scale`.
    #[serde(default = "zeros")]
    pub mean: [f32; 3],
    /// Divides per channel after `mean`; non-zero.
    #[serde(default = "ones")]
    pub std: [f32; 3],
}

fn one() -> f32 {
    1.0
}
fn zeros() -> [f32; 3] {
    [0.0; 3]
}
fn ones() -> [f32; 3] {
    [1.0; 3]
}

/// Where the channels sit in a heatmap output.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum HeatmapLayout {
    /// Batch, channel, height, width.
    #[serde(rename = "NCHW", alias = "nchw")]
    Nchw,
    /// Batch, height, width, channel.
    #[serde(rename = "NHWC", alias = "nhwc")]
    Nhwc,
    /// One map per frame, no channel axis.
    #[serde(rename = "NHW", alias = "nhw")]
    Nhw,
}

/// How a heatmap becomes a point.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeatmapDecode {
    /// The peak cell, refined to sub-pixel precision (see `refine_radius`).
    #[default]
    Argmax,
    /// The expectation of the cell coordinates under softmax(heat / temperature).
    SoftArgmax,
}

/// Order of the coordinates in a keypoint vector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeypointOrder {
    /// x0, y0, x1, y1, ...
    #[default]
    Xyxy,
    /// x0, x1, ..., y0, y1, ... (MTCNN)
    Xxyy,
}

/// What the model outputs and how to read it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum OutputSpec {
    /// A tensor [N, 2] or [N, 3]: x, y (and a score).
    Point {
        /// The output tensor's name.
        name: String,
        /// Coordinates in 0..1 of the model input's width/height rather than input pixels.
        #[serde(default)]
        normalized: bool,
        /// A separate score tensor [N] or [N, 1] (otherwise the third column, or 1).
        #[serde(default)]
        score: Option<String>,
        /// A score below this is a miss (no gripper in the frame).
        #[serde(default)]
        min_score: f32,
    },
    /// A dense score map; the point is its peak.
    Heatmap {
        /// The output tensor's name.
        name: String,
        /// Where the channels sit.
        layout: HeatmapLayout,
        /// The channel holding the gripper's map.
        #[serde(default)]
        channel: usize,
        /// How the map becomes a point.
        #[serde(default)]
        decode: HeatmapDecode,
        /// Argmax only: 0 fits a parabola through the peak's neighbours, r > 0 takes the
        /// heat-weighted centroid of the (2r+1)^2 window around the peak.
        #[serde(default = "default_radius")]
        refine_radius: usize,
        /// Soft-argmax only.
        #[serde(default = "one")]
        temperature: f32,
        /// Input pixel of heatmap cell (i, j) = offset + stride * (j, i); by default the cells
        /// tile the input evenly.
        #[serde(default)]
        stride: Option<[f64; 2]>,
        /// Input pixel of cell (0, 0); with `stride`.
        #[serde(default)]
        offset: Option<[f64; 2]>,
        /// A peak below this is a miss (no gripper in the frame).
        #[serde(default)]
        min_score: f32,
    },
    /// A tensor [N, 2K] (or [N, K, 2]) of keypoints, of which one is the point.
    Keypoints {
        /// The output tensor's name.
        name: String,
        /// Keypoints per frame (K).
        count: usize,
        /// The keypoint that is the gripper (0-based).
        index: usize,
        /// Order of the coordinates.
        #[serde(default)]
        order: KeypointOrder,
        /// Coordinates in 0..1 of the model input's width/height rather than input pixels.
        #[serde(default)]
        normalized: bool,
        /// A score tensor whose last axis holds the score at `score_index`.
        #[serde(default)]
        score: Option<String>,
        /// Position of the gripper's score on the score tensor's last axis.
        #[serde(default)]
        score_index: usize,
        /// A score below this is a miss (no gripper in the frame).
        #[serde(default)]
        min_score: f32,
    },
}

fn default_radius() -> usize {
    2
}

impl OutputSpec {
    /// The tensor the point is read from.
    pub fn name(&self) -> &str {
        match self {
            OutputSpec::Point { name, .. }
            | OutputSpec::Heatmap { name, .. }
            | OutputSpec::Keypoints { name, .. } => name,
        }
    }

    /// The optional separate score tensor.
    pub fn score_name(&self) -> Option<&str> {
        match self {
            OutputSpec::Point { score, .. } | OutputSpec::Keypoints { score, .. } => {
                score.as_deref()
            }
            OutputSpec::Heatmap { .. } => None,
        }
    }

    fn min_score(&self) -> f32 {
        match self {
            OutputSpec::Point { min_score, .. }
            | OutputSpec::Heatmap { min_score, .. }
            | OutputSpec::Keypoints { min_score, .. } => *min_score,
        }
    }
}

impl ModelCard {
    /// Parse a card from TOML; `origin` names it in errors (a path or "metadata of MODEL").
    pub fn from_toml_str(text: &str, origin: &str) -> Result<ModelCard, CardError> {
        let card: ModelCard = toml::from_str(text).map_err(|source| CardError::Parse {
            origin: origin.to_string(),
            source: Box::new(source),
        })?;
        card.check(origin)?;
        Ok(card)
    }

    /// Read a card file.
    pub fn load(path: &Path) -> Result<ModelCard, CardError> {
        let text = std::fs::read_to_string(path).map_err(|source| CardError::Read {
            path: path.display().to_string(),
            source,
        })?;
        ModelCard::from_toml_str(&text, &path.display().to_string())
    }

    /// The card as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    fn check(&self, origin: &str) -> Result<(), CardError> {
        let bad = |problem: CardProblem| CardError::Invalid {
            origin: origin.to_string(),
            problem,
        };
        let i = &self.input;
        if i.width.is_some() != i.height.is_some() {
            return Err(bad(CardProblem::HalfSize));
        }
        if i.width == Some(0) || i.height == Some(0) {
            return Err(bad(CardProblem::ZeroSize));
        }
        if !i.scale.is_finite() || i.mean.iter().any(|m| !m.is_finite()) {
            return Err(bad(CardProblem::ScaleMean));
        }
        if i.std.iter().any(|s| !s.is_finite() || *s == 0.0) {
            return Err(bad(CardProblem::Std));
        }
        match &self.output {
            OutputSpec::Keypoints { count, index, .. } if index >= count || *count == 0 => {
                Err(bad(CardProblem::KeypointIndex {
                    index: *index,
                    count: *count,
                }))
            }
            OutputSpec::Heatmap {
                decode: HeatmapDecode::SoftArgmax,
                temperature,
                ..
            } if !(temperature.is_finite() && *temperature > 0.0) => {
                Err(bad(CardProblem::Temperature))
            }
            _ => Ok(()),
        }
    }

    /// The model input size (width, height) for a frame of the given size.
    pub fn input_size(&self, frame_w: u32, frame_h: u32) -> (u32, u32) {
        match (self.input.width, self.input.height) {
            (Some(w), Some(h)) => (w, h),
            _ => (frame_w, frame_h),
        }
    }

    /// Write one frame, brought to the input size, into `out` (3 * w * h values in the card's
    /// layout and channel order) and return how input pixels map back to frame pixels.
    ///
    /// The resize is `image`'s triangle filter (the same taps, sums and rounding to 0..255 as
    /// `imageops::resize` with `FilterType::Triangle`), fused with the normalisation and the
    /// layout: rows are filtered straight from the frame into one row buffer and written out,
    /// with no intermediate image.
    pub fn prepare_into(&self, frame: &RgbImage, out: &mut [f32]) -> FrameTransform {
        let (fw, fh) = frame.dimensions();
        let (w, h) = self.input_size(fw, fh);
        let i = &self.input;
        let (transform, (rw, rh), (px, py)) = if (w, h) == (fw, fh) {
            (FrameTransform::identity(fw, fh), (fw, fh), (0, 0))
        } else {
            match i.resize {
                Resize::Stretch => {
                    let t = FrameTransform {
                        scale_x: f64::from(w) / f64::from(fw),
                        scale_y: f64::from(h) / f64::from(fh),
                        pad_x: 0.0,
                        pad_y: 0.0,
                        frame_width: fw,
                        frame_height: fh,
                    };
                    (t, (w, h), (0, 0))
                }
                Resize::Letterbox => {
                    let s = (f64::from(w) / f64::from(fw)).min(f64::from(h) / f64::from(fh));
                    let rw = ((f64::from(fw) * s).round() as u32).clamp(1, w);
                    let rh = ((f64::from(fh) * s).round() as u32).clamp(1, h);
                    let px = (w - rw) / 2;
                    let py = (h - rh) / 2;
                    let t = FrameTransform {
                        scale_x: f64::from(rw) / f64::from(fw),
                        scale_y: f64::from(rh) / f64::from(fh),
                        pad_x: f64::from(px),
                        pad_y: f64::from(py),
                        frame_width: fw,
                        frame_height: fh,
                    };
                    (t, (rw, rh), (px, py))
                }
            }
        };
        let plane = (w as usize) * (h as usize);
        let chan: [usize; 3] = match i.color {
            ColorOrder::Rgb => [0, 1, 2],
            ColorOrder::Bgr => [2, 1, 0],
        };
        let norm = |c: usize, raw: f32| (raw * i.scale - i.mean[c]) / i.std[c];
        if (rw, rh) != (w, h) {
            let pad_vals = [
                norm(0, i.pad_value),
                norm(1, i.pad_value),
                norm(2, i.pad_value),
            ];
            for (k, v) in out.iter_mut().enumerate().take(3 * plane) {
                *v = match i.layout {
                    Layout::Nchw => pad_vals[k / plane],
                    Layout::Nhwc => pad_vals[k % 3],
                };
            }
        }
        let (w, px, py) = (w as usize, px as usize, py as usize);
        // Every input value is one of 256 per channel: look them up (the same numbers as the
        // formula, computed once).
        let lut: Vec<[f32; 256]> = (0..3)
            .map(|c| std::array::from_fn(|v| norm(c, v as f32)))
            .collect();
        let layout = i.layout;
        // One output row of 0..255 values (RGB interleaved) at a time.
        let mut put_row = |y: usize, row: &[u8]| {
            let at = (y + py) * w + px;
            match layout {
                Layout::Nchw => {
                    for c in 0..3 {
                        let (table, from) = (&lut[c], chan[c]);
                        let dst = &mut out[c * plane + at..c * plane + at + row.len() / 3];
                        for (d, p) in dst.iter_mut().zip(row.chunks_exact(3)) {
                            *d = table[usize::from(p[from])];
                        }
                    }
                }
                Layout::Nhwc => {
                    let dst = &mut out[3 * at..3 * at + row.len()];
                    for (d, p) in dst.chunks_exact_mut(3).zip(row.chunks_exact(3)) {
                        for c in 0..3 {
                            d[c] = lut[c][usize::from(p[chan[c]])];
                        }
                    }
                }
            }
        };
        let raw = frame.as_raw();
        let stride = 3 * fw as usize;
        if (rw, rh) == (fw, fh) {
            for y in 0..fh as usize {
                put_row(y, &raw[y * stride..(y + 1) * stride]);
            }
            return transform;
        }
        let cols = triangle_taps(fw, rw);
        let rows = triangle_taps(fh, rh);
        let mut vert = vec![0.0f32; stride];
        let mut row = vec![0u8; 3 * rw as usize];
        for y in 0..rh as usize {
            let (top, weights) = rows.of(y);
            // The first tap sets the sums (as adding it to zero would), the others add.
            let src = &raw[top * stride..(top + 1) * stride];
            for (v, b) in vert.iter_mut().zip(src) {
                *v = f32::from(*b) * weights[0];
            }
            for (k, wgt) in weights.iter().enumerate().skip(1) {
                let src = &raw[(top + k) * stride..(top + k + 1) * stride];
                for (v, b) in vert.iter_mut().zip(src) {
                    *v += f32::from(*b) * wgt;
                }
            }
            match cols.n {
                3 => horizontal::<3>(&vert, &cols, &mut row),
                4 => horizontal::<4>(&vert, &cols, &mut row),
                5 => horizontal::<5>(&vert, &cols, &mut row),
                6 => horizontal::<6>(&vert, &cols, &mut row),
                _ => horizontal_any(&vert, &cols, &mut row),
            }
            put_row(y, &row);
        }
        transform
    }

    /// Read frame `n` of a batch from the output tensors: `main` is the tensor named by the
    /// card (its shape with the batch axis), `score` the optional score tensor. `input` is the
    /// model input size (width, height). Returns the point in input pixels and a score; the
    /// point is None when the score is below the card's `min_score`.
    pub fn decode(
        &self,
        main: (&[i64], &[f32]),
        score: Option<(&[i64], &[f32])>,
        n: usize,
        input: (u32, u32),
    ) -> Result<(Option<[f64; 2]>, f32), OutputProblem> {
        let (shape, data) = main;
        let per = per_item(shape, data.len())?;
        let item = &data[n * per..(n + 1) * per];
        let score_of = |idx: usize| -> Result<Option<f32>, OutputProblem> {
            match score {
                None => Ok(None),
                Some((s_shape, s_data)) => {
                    let s_per = per_item(s_shape, s_data.len())?;
                    let row = &s_data[n * s_per..(n + 1) * s_per];
                    row.get(idx)
                        .copied()
                        .map(Some)
                        .ok_or(OutputProblem::ScoreIndex {
                            index: idx,
                            values: s_per,
                        })
                }
            }
        };
        let (iw, ih) = (f64::from(input.0), f64::from(input.1));
        let (point, s) = match &self.output {
            OutputSpec::Point { normalized, .. } => {
                if per != 2 && per != 3 {
                    return Err(OutputProblem::PointValues {
                        values: per,
                        shape: shape.to_vec(),
                    });
                }
                let (mut x, mut y) = (f64::from(item[0]), f64::from(item[1]));
                if *normalized {
                    x *= iw;
                    y *= ih;
                }
                let s = match score_of(0)? {
                    Some(s) => s,
                    None if per == 3 => item[2],
                    None => 1.0,
                };
                ([x, y], s)
            }
            OutputSpec::Keypoints {
                count,
                index,
                order,
                normalized,
                score_index,
                ..
            } => {
                if per != 2 * count {
                    return Err(OutputProblem::KeypointValues {
                        count: *count,
                        values: per,
                        shape: shape.to_vec(),
                    });
                }
                let (xi, yi) = match order {
                    KeypointOrder::Xyxy => (2 * index, 2 * index + 1),
                    KeypointOrder::Xxyy => (*index, count + index),
                };
                let (mut x, mut y) = (f64::from(item[xi]), f64::from(item[yi]));
                if *normalized {
                    x *= iw;
                    y *= ih;
                }
                ([x, y], score_of(*score_index)?.unwrap_or(1.0))
            }
            OutputSpec::Heatmap {
                layout,
                channel,
                decode,
                refine_radius,
                temperature,
                stride,
                offset,
                ..
            } => {
                let dims: Vec<usize> = shape.iter().map(|d| (*d).max(0) as usize).collect();
                let (hh, hw, chans) = match (layout, dims.len()) {
                    (HeatmapLayout::Nchw, 4) => (dims[2], dims[3], dims[1]),
                    (HeatmapLayout::Nhwc, 4) => (dims[1], dims[2], dims[3]),
                    (HeatmapLayout::Nhw, 3) => (dims[1], dims[2], 1),
                    _ => {
                        return Err(OutputProblem::HeatmapRank {
                            layout: *layout,
                            shape: shape.to_vec(),
                        });
                    }
                };
                if *channel >= chans {
                    return Err(OutputProblem::HeatmapChannel {
                        channel: *channel,
                        channels: chans,
                    });
                }
                if hh == 0 || hw == 0 {
                    return Err(OutputProblem::EmptyHeatmap {
                        shape: shape.to_vec(),
                    });
                }
                let at = |i: usize, j: usize| -> f32 {
                    match layout {
                        HeatmapLayout::Nchw => item[channel * hh * hw + i * hw + j],
                        HeatmapLayout::Nhwc => item[(i * hw + j) * chans + channel],
                        HeatmapLayout::Nhw => item[i * hw + j],
                    }
                };
                let (cell, peak) = match decode {
                    HeatmapDecode::Argmax => argmax_refined(&at, hh, hw, *refine_radius),
                    HeatmapDecode::SoftArgmax => soft_argmax(&at, hh, hw, *temperature),
                };
                let (sx, sy) = match stride {
                    Some([sx, sy]) => (*sx, *sy),
                    None => (iw / hw as f64, ih / hh as f64),
                };
                let (ox, oy) = match offset {
                    Some([ox, oy]) => (*ox, *oy),
                    None => ((sx - 1.0) / 2.0, (sy - 1.0) / 2.0),
                };
                ([ox + sx * cell[1], oy + sy * cell[0]], peak)
            }
        };
        if !s.is_finite() || point.iter().any(|v| !v.is_finite()) {
            return Err(OutputProblem::NotFinite);
        }
        if s < self.output.min_score() {
            return Ok((None, s));
        }
        Ok((Some(point), s))
    }
}

fn per_item(shape: &[i64], len: usize) -> Result<usize, OutputProblem> {
    let n = shape.first().copied().unwrap_or(0);
    if n <= 0 {
        return Err(OutputProblem::NoBatchAxis {
            shape: shape.to_vec(),
        });
    }
    Ok(len / n as usize)
}

/// Peak cell (row, col) refined to sub-cell precision, and the peak value.
fn argmax_refined(
    at: &dyn Fn(usize, usize) -> f32,
    h: usize,
    w: usize,
    r: usize,
) -> ([f64; 2], f32) {
    let (mut bi, mut bj, mut best) = (0, 0, f32::NEG_INFINITY);
    for i in 0..h {
        for j in 0..w {
            let v = at(i, j);
            if v > best {
                (bi, bj, best) = (i, j, v);
            }
        }
    }
    if r == 0 {
        // Parabola through the peak and its two neighbours along each axis.
        let para = |m: f32, c: f32, p: f32| -> f64 {
            let den = f64::from(m) - 2.0 * f64::from(c) + f64::from(p);
            if den < -1e-12 {
                (0.5 * (f64::from(m) - f64::from(p)) / den).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        };
        let di = if bi > 0 && bi + 1 < h {
            para(at(bi - 1, bj), best, at(bi + 1, bj))
        } else {
            0.0
        };
        let dj = if bj > 0 && bj + 1 < w {
            para(at(bi, bj - 1), best, at(bi, bj + 1))
        } else {
            0.0
        };
        return ([bi as f64 + di, bj as f64 + dj], best);
    }
    // Heat-weighted centroid of the window, counting only heat above half the peak so a
    // neighbouring blob or the background does not pull the point.
    let floor = 0.5 * best.max(0.0);
    let (mut sw, mut si, mut sj) = (0.0f64, 0.0f64, 0.0f64);
    for i in bi.saturating_sub(r)..(bi + r + 1).min(h) {
        for j in bj.saturating_sub(r)..(bj + r + 1).min(w) {
            let wgt = f64::from((at(i, j) - floor).max(0.0));
            sw += wgt;
            si += wgt * i as f64;
            sj += wgt * j as f64;
        }
    }
    if sw > 0.0 {
        ([si / sw, sj / sw], best)
    } else {
        ([bi as f64, bj as f64], best)
    }
}

/// Expected cell (row, col) under softmax(heat / t), and the peak value.
fn soft_argmax(at: &dyn Fn(usize, usize) -> f32, h: usize, w: usize, t: f32) -> ([f64; 2], f32) {
    let mut peak = f32::NEG_INFINITY;
    for i in 0..h {
        for j in 0..w {
            peak = peak.max(at(i, j));
        }
    }
    let (mut sw, mut si, mut sj) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..h {
        for j in 0..w {
            let wgt = (f64::from(at(i, j) - peak) / f64::from(t)).exp();
            sw += wgt;
            si += wgt * i as f64;
            sj += wgt * j as f64;
        }
    }
    ([si / sw, sj / sw], peak)
}

/// How pixels of the model input relate to pixels of the frame as stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTransform {
    /// Input pixels per frame pixel, horizontally.
    pub scale_x: f64,
    /// Input pixels per frame pixel, vertically.
    pub scale_y: f64,
    /// Input pixels of padding on the left.
    pub pad_x: f64,
    /// Input pixels of padding on the top.
    pub pad_y: f64,
    /// Width of the frame as stored, pixels.
    pub frame_width: u32,
    /// Height of the frame as stored, pixels.
    pub frame_height: u32,
}

impl FrameTransform {
    /// The frame fed as is.
    pub fn identity(w: u32, h: u32) -> FrameTransform {
        FrameTransform {
            scale_x: 1.0,
            scale_y: 1.0,
            pad_x: 0.0,
            pad_y: 0.0,
            frame_width: w,
            frame_height: h,
        }
    }

    /// Input pixel -> frame pixel (pixel centres at integers on both sides).
    pub fn to_frame(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (p[0] - self.pad_x + 0.5) / self.scale_x - 0.5,
            (p[1] - self.pad_y + 0.5) / self.scale_y - 0.5,
        ]
    }

    /// Frame pixel -> input pixel.
    pub fn to_input(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (p[0] + 0.5) * self.scale_x - 0.5 + self.pad_x,
            (p[1] + 0.5) * self.scale_y - 0.5 + self.pad_y,
        ]
    }
}

/// The taps of a triangle-filter resize along one axis: output sample `o` is the weighted sum
/// of the `n` input samples from `start[o]` with `weights[o * n..(o + 1) * n]`. Every output
/// has the same number of taps (outputs with fewer get zero weights, placed so that no tap
/// reads past the end), so the loops over them have a fixed length; the zeros change no sum.
struct Taps {
    n: usize,
    start: Vec<usize>,
    weights: Vec<f32>,
}

impl Taps {
    fn of(&self, o: usize) -> (usize, &[f32]) {
        (self.start[o], &self.weights[o * self.n..(o + 1) * self.n])
    }
}

/// The taps of `image::imageops::resize` with `FilterType::Triangle` from `src` to `dst`
/// samples, so that the fused resize gives its pixels (the support widens with the reduction,
/// so a downscale averages rather than skips pixels).
fn triangle_taps(src: u32, dst: u32) -> Taps {
    let ratio = src as f32 / dst as f32;
    let sratio = ratio.max(1.0);
    let taps: Vec<(usize, Vec<f32>)> = (0..dst)
        .map(|o| {
            let centre = (o as f32 + 0.5) * ratio;
            let left = ((centre - sratio).floor() as i64).clamp(0, i64::from(src) - 1);
            let right = ((centre + sratio).ceil() as i64).clamp(left + 1, i64::from(src));
            let centre = centre - 0.5;
            let mut weights: Vec<f32> = (left..right)
                .map(|k| {
                    let x = ((k as f32 - centre) / sratio).abs();
                    if x < 1.0 { 1.0 - x } else { 0.0 }
                })
                .collect();
            let sum: f32 = weights.iter().sum();
            for w in &mut weights {
                *w /= sum;
            }
            (left as usize, weights)
        })
        .collect();
    let n = taps.iter().map(|(_, w)| w.len()).max().unwrap_or(1);
    let mut start = Vec::with_capacity(taps.len());
    let mut weights = vec![0.0f32; taps.len() * n];
    for (o, (left, w)) in taps.iter().enumerate() {
        // Zeros after the taps, or before them where the window would pass the last sample.
        let first = (*left).min(src as usize - n);
        start.push(first);
        let at = o * n + (left - first);
        weights[at..at + w.len()].copy_from_slice(w);
    }
    Taps { n, start, weights }
}

/// One output row of the horizontal pass: `vert` (RGB interleaved sums of the vertical
/// pass) filtered by `cols` into `row` (0..255, RGB interleaved), `N` taps per output.
fn horizontal<const N: usize>(vert: &[f32], cols: &Taps, row: &mut [u8]) {
    for ((o, &left), weights) in row
        .chunks_exact_mut(3)
        .zip(&cols.start)
        .zip(cols.weights.chunks_exact(N))
    {
        let p = &vert[3 * left..3 * left + 3 * N];
        let mut t = [0.0f32; 3];
        for k in 0..N {
            t[0] += p[3 * k] * weights[k];
            t[1] += p[3 * k + 1] * weights[k];
            t[2] += p[3 * k + 2] * weights[k];
        }
        store(o, t);
    }
}

/// [`horizontal`] for any number of taps.
fn horizontal_any(vert: &[f32], cols: &Taps, row: &mut [u8]) {
    for (x, o) in row.chunks_exact_mut(3).enumerate() {
        let (left, weights) = cols.of(x);
        let mut t = [0.0f32; 3];
        for (k, wgt) in weights.iter().enumerate() {
            let p = &vert[3 * (left + k)..3 * (left + k) + 3];
            t[0] += p[0] * wgt;
            t[1] += p[1] * wgt;
            t[2] += p[2] * wgt;
        }
        store(o, t);
    }
}

/// Round half up (the sums are never negative): as `f32::round`, without the library call.
fn store(o: &mut [u8], t: [f32; 3]) {
    for c in 0..3 {
        o[c] = (t[c].clamp(0.0, 255.0) + 0.5) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAT: &str = r#"
[input]
name = "x"
layout = "NHWC"
width = 40
height = 20
resize = "letterbox"
[output]
kind = "heatmap"
name = "h"
layout = "NCHW"
"#;

    #[test]
    fn parses_and_rejects_unknown_fields() {
        let c = ModelCard::from_toml_str(HEAT, "t").unwrap();
        assert_eq!(c.input.layout, Layout::Nhwc);
        assert_eq!(c.input.resize, Resize::Letterbox);
        assert_eq!(c.input.std, [1.0; 3]);
        let e = ModelCard::from_toml_str(
            &HEAT.replace("layout = \"NHWC\"", "layout = \"NCHW\"\nfoo = 1"),
            "t",
        )
        .unwrap_err();
        let parse_error = |e: &CardError| match e {
            CardError::Parse { source, .. } => source.to_string(),
            other => panic!("not a parse error: {other}"),
        };
        assert!(parse_error(&e).contains("foo"), "{e}");
        let e =
            ModelCard::from_toml_str(&HEAT.replace("kind = \"heatmap\"", "kind = \"boxes\""), "t")
                .unwrap_err();
        assert!(parse_error(&e).contains("boxes"), "{e}");
        let kp = "[input]\nname='x'\nlayout='NCHW'\n[output]\nkind='keypoints'\nname='k'\ncount=5\nindex=5\n";
        let e = ModelCard::from_toml_str(kp, "t").unwrap_err();
        assert!(
            matches!(
                e,
                CardError::Invalid {
                    problem: CardProblem::KeypointIndex { index: 5, count: 5 },
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(
            e.to_string(),
            "model card t: output.index 5 is not one of the 5 keypoints"
        );
    }

    #[test]
    fn the_fused_resize_gives_the_pixels_of_image_resize() {
        let card = |w: u32, h: u32, layout: &str| {
            ModelCard::from_toml_str(
                &format!(
                    "[input]\nname='x'\nlayout='{layout}'\nwidth={w}\nheight={h}\ncolor='bgr'\n\
                     scale=0.5\nmean=[1.0, 2.0, 3.0]\nstd=[2.0, 4.0, 8.0]\n\
                     [output]\nkind='heatmap'\nname='h'\nlayout='NCHW'\n"
                ),
                "t",
            )
            .unwrap()
        };
        let mut frame = RgbImage::new(320, 240);
        let mut seed = 7u32;
        for p in frame.pixels_mut() {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            *p = image::Rgb([(seed >> 24) as u8, (seed >> 16) as u8, (seed >> 8) as u8]);
        }
        // Down, up, one axis each way, and the frame's own size.
        for (w, h) in [(224, 224), (401, 300), (160, 260), (320, 240)] {
            for layout in ["NCHW", "NHWC"] {
                let c = card(w, h, layout);
                let mut ours = vec![0.0; 3 * (w * h) as usize];
                c.prepare_into(&frame, &mut ours);
                let theirs =
                    image::imageops::resize(&frame, w, h, image::imageops::FilterType::Triangle);
                let plane = (w * h) as usize;
                for (k, p) in theirs.pixels().enumerate() {
                    for (c_out, c_in) in [(0, 2), (1, 1), (2, 0)] {
                        let want = (f32::from(p.0[c_in]) * 0.5 - [1.0, 2.0, 3.0][c_out])
                            / [2.0, 4.0, 8.0][c_out];
                        let got = if layout == "NCHW" {
                            ours[c_out * plane + k]
                        } else {
                            ours[3 * k + c_out]
                        };
                        assert_eq!(got, want, "{w}x{h} {layout} pixel {k} channel {c_out}");
                    }
                }
            }
        }
    }

    #[test]
    fn letterbox_maps_back_to_frame_pixels() {
        let c = ModelCard::from_toml_str(HEAT, "t").unwrap();
        // 80x20 frame into 40x20: scale 0.5, 40x10 image padded 5 rows top and bottom.
        let mut frame = RgbImage::new(80, 20);
        frame.put_pixel(60, 10, image::Rgb([255, 255, 255]));
        let mut buf = vec![0.0; 3 * 40 * 20];
        let t = c.prepare_into(&frame, &mut buf);
        assert_eq!((t.pad_x, t.pad_y), (0.0, 5.0));
        for p in [[0.0, 0.0], [60.0, 10.0], [79.0, 19.0], [12.3, 4.5]] {
            let back = t.to_frame(t.to_input(p));
            assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
        }
        // The bright pixel lands near input (30, 10): the brightest input pixel is there.
        let (mut best, mut at) = (0.0, 0);
        for k in 0..40 * 20 {
            if buf[k * 3] > best {
                (best, at) = (buf[k * 3], k);
            }
        }
        let (x, y) = (at % 40, at / 40);
        assert!((29..=31).contains(&x) && (9..=11).contains(&y), "{x},{y}");
        // Padding rows hold pad_value.
        assert_eq!(buf[0], 0.0);
    }

    #[test]
    fn nchw_bgr_normalisation() {
        let text = "[input]\nname='x'\nlayout='NCHW'\ncolor='bgr'\nscale=1.0\nmean=[10.0,20.0,30.0]\nstd=[2.0,4.0,8.0]\n[output]\nkind='point'\nname='p'\n";
        let c = ModelCard::from_toml_str(text, "t").unwrap();
        let mut frame = RgbImage::new(2, 1);
        frame.put_pixel(1, 0, image::Rgb([100, 60, 50]));
        let mut buf = vec![0.0; 6];
        c.prepare_into(&frame, &mut buf);
        // channel 0 is blue (50), 1 green (60), 2 red (100); plane size 2, pixel 1.
        assert_eq!(buf[1], (50.0 - 10.0) / 2.0);
        assert_eq!(buf[3], (60.0 - 20.0) / 4.0);
        assert_eq!(buf[5], (100.0 - 30.0) / 8.0);
    }

    fn heat_card(extra: &str) -> ModelCard {
        let text = format!(
            "[input]\nname='x'\nlayout='NCHW'\n[output]\nkind='heatmap'\nname='h'\nlayout='NHW'\n{extra}"
        );
        ModelCard::from_toml_str(&text, "t").unwrap()
    }

    #[test]
    fn heatmap_peak_subpixel() {
        // A Gaussian centred at (x 7.3, y 4.6) on a 16x12 map of a 32x24 input.
        let (w, h) = (16usize, 12usize);
        let g: Vec<f32> = (0..h * w)
            .map(|k| {
                let (i, j) = ((k / w) as f64, (k % w) as f64);
                (-((j - 7.3).powi(2) + (i - 4.6).powi(2)) / 4.0).exp() as f32
            })
            .collect();
        let shape = [1i64, h as i64, w as i64];
        for (extra, tol) in [
            ("refine_radius = 0", 0.3),
            ("refine_radius = 3", 0.3),
            // Soft-argmax is biased towards the nearest cell (narrow) or the map centre (wide).
            ("decode = 'soft_argmax'\ntemperature = 0.2", 0.6),
        ] {
            let c = heat_card(extra);
            let (p, s) = c.decode((&shape, &g), None, 0, (32, 24)).unwrap();
            let p = p.unwrap();
            // cell j -> input 0.5 + 2 j
            assert!((p[0] - (0.5 + 2.0 * 7.3)).abs() < tol, "{extra}: {p:?}");
            assert!((p[1] - (0.5 + 2.0 * 4.6)).abs() < tol, "{extra}: {p:?}");
            assert!(s > 0.8);
        }
        let c = heat_card("min_score = 2.0");
        let (p, _) = c.decode((&shape, &g), None, 0, (32, 24)).unwrap();
        assert!(p.is_none());
        let c = heat_card("stride = [2.0, 2.0]\noffset = [5.5, 5.5]\nrefine_radius = 0");
        let (p, _) = c.decode((&shape, &g), None, 0, (32, 24)).unwrap();
        assert!((p.unwrap()[0] - (5.5 + 2.0 * 7.3)).abs() < 0.3);
    }

    #[test]
    fn keypoints_and_points() {
        let text = "[input]\nname='x'\nlayout='NHWC'\nwidth=48\nheight=48\n[output]\nkind='keypoints'\nname='k'\ncount=3\nindex=1\norder='xxyy'\nnormalized=true\nscore='s'\nscore_index=1\n";
        let c = ModelCard::from_toml_str(text, "t").unwrap();
        let kp = [0.1f32, 0.5, 0.9, 0.2, 0.25, 0.3, 0., 0., 0., 0., 0., 0.];
        let sc = [0.1f32, 0.7, 0.2, 0.9];
        let (p, s) = c
            .decode((&[2, 6], &kp), Some((&[2, 2], &sc)), 0, (48, 48))
            .unwrap();
        assert_eq!(p.unwrap(), [24.0, 12.0]);
        assert_eq!(s, 0.7);
        let (_, s) = c
            .decode((&[2, 6], &kp), Some((&[2, 2], &sc)), 1, (48, 48))
            .unwrap();
        assert_eq!(s, 0.9);
        assert!(c.decode((&[1, 4], &kp[..4]), None, 0, (48, 48)).is_err());

        let text =
            "[input]\nname='x'\nlayout='NCHW'\n[output]\nkind='point'\nname='p'\nmin_score=0.5\n";
        let c = ModelCard::from_toml_str(text, "t").unwrap();
        let (p, s) = c
            .decode((&[1, 3], &[3.0, 4.0, 0.9]), None, 0, (10, 10))
            .unwrap();
        assert_eq!((p, s), (Some([3.0, 4.0]), 0.9));
        let (p, _) = c
            .decode((&[1, 3], &[3.0, 4.0, 0.2]), None, 0, (10, 10))
            .unwrap();
        assert_eq!(p, None);
        assert!(
            c.decode((&[1, 3], &[f32::NAN, 4.0, 0.9]), None, 0, (10, 10))
                .is_err()
        );
    }
}
