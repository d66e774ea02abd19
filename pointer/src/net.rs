//! The network: a few 3x3 convolutions (two of stride 2, then dilated ones for context) and a
//! 1x1 head giving a heatmap at stride 4, read as a sigmoid. The same layer list drives the
//! candle forward pass and the ONNX graph, so the two cannot disagree.

use candle_core::{DType, Device, Tensor, Var};

use crate::error::Result;
use tracekit_schema::Rng;

/// One convolution: `input` -> `output` channels, `kernel` x `kernel`, with ReLU after it
/// unless it is the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Layer {
    pub input: usize,
    pub output: usize,
    pub kernel: usize,
    pub stride: usize,
    pub dilation: usize,
    pub relu: bool,
}

impl Layer {
    pub(crate) fn padding(&self) -> usize {
        self.dilation * (self.kernel - 1) / 2
    }
}

/// Channels after the first convolution and of every layer after it.
pub(crate) const WIDTH: [usize; 2] = [12, 16];

/// Total stride of the heatmap.
pub(crate) const STRIDE: usize = 4;

/// The architecture: 3x3 convolutions 3-12 (stride 2), 12-16 (stride 2), three 16-16 with
/// dilations 1, 2, 4 (a receptive field of 63 input pixels), then a 1x1 head: about 31 M
/// multiply-adds per 224x224 frame.
pub(crate) fn layers() -> Vec<Layer> {
    let c = |input, output, stride, dilation| Layer {
        input,
        output,
        kernel: 3,
        stride,
        dilation,
        relu: true,
    };
    vec![
        c(3, WIDTH[0], 2, 1),
        c(WIDTH[0], WIDTH[1], 2, 1),
        c(WIDTH[1], WIDTH[1], 1, 1),
        c(WIDTH[1], WIDTH[1], 1, 2),
        c(WIDTH[1], WIDTH[1], 1, 4),
        Layer {
            input: WIDTH[1],
            output: 1,
            kernel: 1,
            stride: 1,
            dilation: 1,
            relu: false,
        },
    ]
}

/// One layer's parameters: weight shape, weights (row-major), biases.
pub(crate) type LayerParams = (Vec<usize>, Vec<f32>, Vec<f32>);

/// Weights and biases of every layer.
pub(crate) struct Net {
    pub layers: Vec<Layer>,
    pub weights: Vec<Var>,
    pub biases: Vec<Var>,
}

impl Net {
    /// He-initialised weights from a seeded generator (the same seed gives the same network);
    /// the head's bias starts at -4 so the heatmap starts near zero everywhere.
    pub(crate) fn new(seed: u64) -> Result<Net> {
        let layers = layers();
        let mut rng = Rng::new(seed ^ 0x005E_ED0F_C0DE);
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for (i, l) in layers.iter().enumerate() {
            let fan_in = l.input * l.kernel * l.kernel;
            let sd = (2.0 / fan_in as f64).sqrt() * if l.relu { 1.0 } else { 0.3 };
            let n = l.output * fan_in;
            let w: Vec<f32> = (0..n).map(|_| (rng.normal() * sd) as f32).collect();
            let shape = (l.output, l.input, l.kernel, l.kernel);
            weights.push(Var::from_tensor(&Tensor::from_vec(
                w,
                shape,
                &Device::Cpu,
            )?)?);
            let b: f32 = if i + 1 == layers.len() { -4.0 } else { 0.0 };
            biases.push(Var::from_tensor(&Tensor::full(b, l.output, &Device::Cpu)?)?);
        }
        Ok(Net {
            layers,
            weights,
            biases,
        })
    }

    pub(crate) fn vars(&self) -> Vec<Var> {
        self.weights.iter().chain(&self.biases).cloned().collect()
    }

    /// Heatmap logits [N, 1, H/4, W/4] of a batch [N, 3, H, W] (values 0..1).
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for ((l, w), b) in self.layers.iter().zip(&self.weights).zip(&self.biases) {
            h = h.conv2d(w.as_tensor(), l.padding(), l.stride, l.dilation, 1)?;
            h = h.broadcast_add(&b.as_tensor().reshape((1, l.output, 1, 1))?)?;
            if l.relu {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// Every parameter as (shape, values), weights then bias per layer.
    pub(crate) fn export(&self) -> Result<Vec<LayerParams>> {
        let mut out = Vec::new();
        for (w, b) in self.weights.iter().zip(&self.biases) {
            let shape = w.as_tensor().dims().to_vec();
            let wv = w
                .as_tensor()
                .flatten_all()?
                .to_dtype(DType::F32)?
                .to_vec1()?;
            let bv = b.as_tensor().to_vec1()?;
            out.push((shape, wv, bv));
        }
        Ok(out)
    }
}

/// The peak of one heatmap (row-major `h` x `w` probabilities) refined as the model card's
/// `argmax` decode with `refine_radius = 2` does: the heat-weighted centroid of the 5x5
/// window around the peak, counting heat above half the peak. Returns (x, y) in cells and
/// the peak value.
pub(crate) fn decode(heat: &[f32], h: usize, w: usize) -> ([f64; 2], f32) {
    let (mut bi, mut bj, mut best) = (0, 0, f32::NEG_INFINITY);
    for i in 0..h {
        for j in 0..w {
            if heat[i * w + j] > best {
                (bi, bj, best) = (i, j, heat[i * w + j]);
            }
        }
    }
    let floor = 0.5 * best.max(0.0);
    let r = REFINE_RADIUS;
    let (mut sw, mut si, mut sj) = (0.0f64, 0.0f64, 0.0f64);
    for i in bi.saturating_sub(r)..(bi + r + 1).min(h) {
        for j in bj.saturating_sub(r)..(bj + r + 1).min(w) {
            let wgt = f64::from((heat[i * w + j] - floor).max(0.0));
            sw += wgt;
            si += wgt * i as f64;
            sj += wgt * j as f64;
        }
    }
    if sw > 0.0 {
        ([sj / sw, si / sw], best)
    } else {
        ([bj as f64, bi as f64], best)
    }
}

/// The card's `refine_radius`.
pub(crate) const REFINE_RADIUS: usize = 2;
/// A peak below this is "no gripper": the card's `min_score`.
pub(crate) const MIN_SCORE: f32 = 0.2;
