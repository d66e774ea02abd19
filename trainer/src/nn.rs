//! The layers the policy is built from, written on the tensor library's differentiable
//! primitives (the fused RMSNorm, softmax and rotary kernels of candle-nn have no backward
//! pass on the CPU), with a deterministic, seeded initialisation.

use candle_core::{D, DType, Device, Tensor, Var};

use crate::Result;
use tracekit_schema::Rng;

/// The trainable parameters of a model, in creation order, with their checkpoint names.
pub struct Params {
    vars: Vec<(String, Var)>,
    rng: Rng,
    device: Device,
}

impl Params {
    pub(crate) fn new(seed: u64, device: &Device) -> Self {
        Self {
            vars: Vec::new(),
            rng: Rng::new(seed),
            device: device.clone(),
        }
    }

    /// A new parameter drawn uniformly from [-bound, bound].
    pub(crate) fn uniform(&mut self, name: &str, shape: &[usize], bound: f64) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let values: Vec<f32> = (0..n)
            .map(|_| ((self.rng.f64() * 2.0 - 1.0) * bound) as f32)
            .collect();
        self.add(name, Tensor::from_vec(values, shape, &self.device)?)
    }

    /// A new parameter drawn from N(0, std^2).
    pub(crate) fn normal(&mut self, name: &str, shape: &[usize], std: f64) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| (self.rng.normal() * std) as f32).collect();
        self.add(name, Tensor::from_vec(values, shape, &self.device)?)
    }

    /// A new parameter filled with `value`.
    pub(crate) fn constant(&mut self, name: &str, shape: &[usize], value: f32) -> Result<Tensor> {
        let t = (Tensor::ones(shape, DType::F32, &self.device)? * f64::from(value))?;
        self.add(name, t)
    }

    fn add(&mut self, name: &str, tensor: Tensor) -> Result<Tensor> {
        let var = Var::from_tensor(&tensor)?;
        let t = var.as_tensor().clone();
        self.vars.push((name.to_string(), var));
        Ok(t)
    }

    /// All variables, for the optimiser.
    pub(crate) fn vars(&self) -> Vec<Var> {
        self.vars.iter().map(|(_, v)| v.clone()).collect()
    }

    /// Name and variable of every parameter.
    pub(crate) fn named(&self) -> &[(String, Var)] {
        &self.vars
    }

    /// Number of scalar parameters.
    pub fn count(&self) -> usize {
        self.vars.iter().map(|(_, v)| v.elem_count()).sum()
    }
}

/// y = x W^T + b over the last dimension of any-rank input.
pub(crate) struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    pub(crate) fn new(
        p: &mut Params,
        name: &str,
        d_in: usize,
        d_out: usize,
        bias: bool,
    ) -> Result<Self> {
        let bound = 1.0 / (d_in as f64).sqrt();
        let weight = p.uniform(&format!("{name}.weight"), &[d_out, d_in], bound)?;
        let bias = if bias {
            Some(p.constant(&format!("{name}.bias"), &[d_out], 0.0)?)
        } else {
            None
        };
        Ok(Self { weight, bias })
    }

    /// A linear layer with weights scaled by `scale` (small output heads start near zero).
    pub(crate) fn scaled(
        p: &mut Params,
        name: &str,
        d_in: usize,
        d_out: usize,
        scale: f64,
    ) -> Result<Self> {
        let bound = scale / (d_in as f64).sqrt();
        let weight = p.uniform(&format!("{name}.weight"), &[d_out, d_in], bound)?;
        let bias = Some(p.constant(&format!("{name}.bias"), &[d_out], 0.0)?);
        Ok(Self { weight, bias })
    }

    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let d_in = dims.last().copied().unwrap_or(0);
        let rows = x.elem_count() / d_in.max(1);
        let flat = x.reshape((rows, d_in))?;
        let mut y = flat.matmul(&self.weight.t()?)?;
        if let Some(b) = &self.bias {
            y = y.broadcast_add(b)?;
        }
        let mut out_dims = dims;
        if let Some(last) = out_dims.last_mut() {
            *last = self.weight.dim(0)?;
        }
        Ok(y.reshape(out_dims)?)
    }
}

/// Root-mean-square normalisation with a learned gain (Llama).
pub(crate) struct RmsNorm {
    gain: Tensor,
    eps: f64,
}

impl RmsNorm {
    pub(crate) fn new(p: &mut Params, name: &str, dim: usize) -> Result<Self> {
        Ok(Self {
            gain: p.constant(&format!("{name}.weight"), &[dim], 1.0)?,
            eps: 1e-5,
        })
    }

    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dim = x.dim(D::Minus1)? as f64;
        let ms = (x.sqr()?.sum_keepdim(D::Minus1)? / dim)?;
        let normed = x.broadcast_div(&(ms + self.eps)?.sqrt()?)?;
        Ok(normed.broadcast_mul(&self.gain)?)
    }
}

/// A two-layer MLP with a SiLU in between: the modality encoders.
pub(crate) struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    pub(crate) fn new(
        p: &mut Params,
        name: &str,
        d_in: usize,
        hidden: usize,
        d_out: usize,
    ) -> Result<Self> {
        Ok(Self {
            fc1: Linear::new(p, &format!("{name}.fc1"), d_in, hidden, true)?,
            fc2: Linear::new(p, &format!("{name}.fc2"), hidden, d_out, true)?,
        })
    }

    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(x)?.silu()?)
    }

    /// The MLP with `extra` added to the first layer's output (before the activation).
    pub(crate) fn forward_plus(&self, x: &Tensor, extra: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&(self.fc1.forward(x)? + extra)?.silu()?)
    }
}

/// The SwiGLU feed-forward block of Llama: W2 (silu(W1 x) * W3 x).
pub(crate) struct SwiGlu {
    w1: Linear,
    w2: Linear,
    w3: Linear,
}

impl SwiGlu {
    pub(crate) fn new(p: &mut Params, name: &str, dim: usize, hidden: usize) -> Result<Self> {
        Ok(Self {
            w1: Linear::new(p, &format!("{name}.w1"), dim, hidden, false)?,
            w2: Linear::new(p, &format!("{name}.w2"), hidden, dim, false)?,
            w3: Linear::new(p, &format!("{name}.w3"), dim, hidden, false)?,
        })
    }

    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let gate = self.w1.forward(x)?.silu()?;
        self.w2.forward(&(gate * self.w3.forward(x)?)?)
    }
}

/// Softmax over the last dimension from differentiable primitives.
pub(crate) fn softmax_last(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?;
    let e = x.broadcast_sub(&max)?.exp()?;
    let sum = e.sum_keepdim(D::Minus1)?;
    Ok(e.broadcast_div(&sum)?)
}

/// Rotary position tables (cos, sin), each [seq, head_dim / 2].
pub(crate) fn rope_tables(
    seq: usize,
    head_dim: usize,
    device: &Device,
) -> Result<(Tensor, Tensor)> {
    let half = head_dim / 2;
    let mut cos = Vec::with_capacity(seq * half);
    let mut sin = Vec::with_capacity(seq * half);
    for pos in 0..seq {
        for i in 0..half {
            let freq = 1.0 / 10_000f64.powf(2.0 * i as f64 / head_dim as f64);
            let angle = pos as f64 * freq;
            cos.push(angle.cos() as f32);
            sin.push(angle.sin() as f32);
        }
    }
    Ok((
        Tensor::from_vec(cos, (seq, half), device)?,
        Tensor::from_vec(sin, (seq, half), device)?,
    ))
}

/// Apply rotary embeddings to x [batch, heads, seq, head_dim] (rotate-half convention).
pub(crate) fn apply_rope(x: &Tensor, cos: &Tensor, sin: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::rotary_emb::rope_slow(x, cos, sin)?)
}

/// Additive causal mask [seq, seq]: 0 on and below the diagonal, -inf above.
pub(crate) fn causal_mask(seq: usize, device: &Device) -> Result<Tensor> {
    let values: Vec<f32> = (0..seq)
        .flat_map(|i| (0..seq).map(move |j| if j > i { f32::NEG_INFINITY } else { 0.0 }))
        .collect();
    Ok(Tensor::from_vec(values, (seq, seq), device)?)
}

/// Mean absolute error over the entries where `mask` is 1; 0 when the mask is empty.
/// Returns (loss, number of entries).
pub(crate) fn masked_l1(pred: &Tensor, target: &Tensor, mask: &Tensor) -> Result<(Tensor, f32)> {
    let count = mask.sum_all()?.to_scalar::<f32>()?;
    let abs = (pred - target)?.abs()?.mul(mask)?;
    let loss = (abs.sum_all()? / f64::from(count.max(1.0)))?;
    Ok((loss, count))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rms_norm_and_softmax_match_definitions() {
        let dev = Device::Cpu;
        let mut p = Params::new(1, &dev);
        let norm = RmsNorm::new(&mut p, "n", 4).unwrap();
        let x = Tensor::new(&[[1f32, 2.0, 3.0, 4.0]], &dev).unwrap();
        let y = norm.forward(&x).unwrap().to_vec2::<f32>().unwrap();
        let rms = ((1.0 + 4.0 + 9.0 + 16.0) / 4.0f32 + 1e-5).sqrt();
        assert!((y[0][3] - 4.0 / rms).abs() < 1e-5);
        let s = softmax_last(&x).unwrap().to_vec2::<f32>().unwrap();
        let total: f32 = s[0].iter().sum();
        assert!((total - 1.0).abs() < 1e-6);
        assert!(s[0][3] > s[0][2]);
    }

    #[test]
    fn causal_mask_hides_the_future_and_linear_keeps_leading_dims() {
        let dev = Device::Cpu;
        let m = causal_mask(3, &dev).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(m[0][0], 0.0);
        assert!(m[0][1].is_infinite());
        assert_eq!(m[2][1], 0.0);
        let mut p = Params::new(1, &dev);
        let lin = Linear::new(&mut p, "l", 5, 3, true).unwrap();
        let x = Tensor::zeros((2, 4, 5), DType::F32, &dev).unwrap();
        assert_eq!(lin.forward(&x).unwrap().dims(), &[2, 4, 3]);
        assert_eq!(p.count(), 5 * 3 + 3);
    }

    #[test]
    fn masked_l1_ignores_masked_entries() {
        let dev = Device::Cpu;
        let pred = Tensor::new(&[1f32, 5.0, -2.0], &dev).unwrap();
        let tgt = Tensor::new(&[0f32, 0.0, 0.0], &dev).unwrap();
        let mask = Tensor::new(&[1f32, 0.0, 1.0], &dev).unwrap();
        let (loss, n) = masked_l1(&pred, &tgt, &mask).unwrap();
        assert_eq!(n, 2.0);
        assert!((loss.to_scalar::<f32>().unwrap() - 1.5).abs() < 1e-6);
    }
}
