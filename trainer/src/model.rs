//! The policy: modality encoders (state with attention pooling, reasoning trace, action), a
//! Llama-style causal transformer over the interleaved tokens, and the trace and
//! action-chunk heads.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::OptionsProblem;
use crate::nn::{self, Linear, Mlp, Params, RmsNorm, SwiGlu};
use crate::{Error, Result};

/// Which of the paper's models is trained or evaluated. Every other component is shared.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Traces in prompts and targets; at inference the model generates the target's traces.
    Ours,
    /// Trained as `ours`; at inference a zero vector replaces the target's traces.
    OursDropout,
    /// Target-only reasoning: no traces in the prompts.
    To,
    /// Trained as `to`; at inference a zero vector replaces the target's traces.
    ToDropout,
    /// No traces at all (ICRT): state and action tokens only.
    Icrt,
}

/// What the target's reasoning tokens hold when the model is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum TargetTraces {
    /// The model's own trace predictions, generated step by step.
    Generated,
    /// A zero vector (reasoning dropout).
    Zero,
    /// The model has no reasoning tokens.
    Absent,
}

impl Variant {
    /// The paper's five rows (Table I), in its order.
    pub const ALL: [Variant; 5] = [
        Variant::Icrt,
        Variant::To,
        Variant::ToDropout,
        Variant::Ours,
        Variant::OursDropout,
    ];

    /// The variant's name on the command line and in `summary.json` (`ours`, `ours-dropout`,
    /// `to`, `to-dropout`, `icrt`).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Ours => "ours",
            Variant::OursDropout => "ours-dropout",
            Variant::To => "to",
            Variant::ToDropout => "to-dropout",
            Variant::Icrt => "icrt",
        }
    }

    /// The variant of a [`Variant::name`]; `None` for any other text.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }

    /// The variant whose training this one uses (the dropout rows differ only at inference).
    pub fn training(self) -> Self {
        match self {
            Variant::OursDropout => Variant::Ours,
            Variant::ToDropout => Variant::To,
            v => v,
        }
    }

    /// Whether the sequence has reasoning tokens (and the model a trace head that is trained).
    pub(crate) fn reasoning_tokens(self) -> bool {
        self != Variant::Icrt
    }

    /// Whether prompt episodes carry their traces.
    pub(crate) fn prompt_traces(self) -> bool {
        matches!(self, Variant::Ours | Variant::OursDropout)
    }

    /// What the target's reasoning tokens hold at evaluation.
    pub(crate) fn target_traces(self) -> TargetTraces {
        match self {
            Variant::Ours | Variant::To => TargetTraces::Generated,
            Variant::OursDropout | Variant::ToDropout => TargetTraces::Zero,
            Variant::Icrt => TargetTraces::Absent,
        }
    }

    /// The variants one trained model can be evaluated as.
    pub(crate) fn evaluated_as(self) -> Vec<Variant> {
        match self.training() {
            Variant::Ours => vec![Variant::Ours, Variant::OursDropout],
            Variant::To => vec![Variant::To, Variant::ToDropout],
            v => vec![v],
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Sizes of the policy, as a checkpoint's `model_config` metadata holds them (JSON).
///
/// Valid sizes: every size positive, `heads` divides `d_model` into parts of even width (the
/// rotary embedding rotates pairs), `pool_heads` divides `d_model`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Width d of every token and of the transformer.
    pub d_model: usize,
    /// Attention heads of each transformer block.
    pub heads: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// Hidden width of each block's SwiGLU feed-forward layer.
    pub ffn_hidden: usize,
    /// Heads of the attention pooling that makes a state token.
    pub pool_heads: usize,
    /// Components of the state (8: position xyz, quaternion xyzw, gripper).
    pub state_dim: usize,
    /// Components of an action (7: delta position xyz, delta rotation, gripper command).
    pub action_dim: usize,
    /// K: points per trace.
    pub trace_points: usize,
    /// Actions predicted per reasoning token (action chunking).
    pub chunk: usize,
    /// Size of one cached image-patch feature.
    pub feature_dim: usize,
    /// Patch features per step, over all cameras.
    pub feature_tokens: usize,
    /// False for ICRT: tokens are (state, action) per step.
    pub reasoning_tokens: bool,
}

impl ModelConfig {
    /// The default sizes for the given data shapes: small enough to train in seconds on a CPU.
    pub(crate) fn small(feature_tokens: usize, feature_dim: usize, trace_points: usize) -> Self {
        Self {
            d_model: 64,
            heads: 4,
            layers: 3,
            ffn_hidden: 172,
            pool_heads: 4,
            state_dim: 8,
            action_dim: 7,
            trace_points,
            chunk: 16,
            feature_dim,
            feature_tokens,
            reasoning_tokens: true,
        }
    }

    /// Width of a trace: 2K coordinates.
    pub(crate) fn trace_dim(&self) -> usize {
        2 * self.trace_points
    }

    /// Tokens per step: state, reasoning, action (state and action without reasoning tokens).
    pub(crate) fn tokens_per_step(&self) -> usize {
        if self.reasoning_tokens { 3 } else { 2 }
    }

    fn check(&self) -> Result<()> {
        let ok = self.d_model > 0
            && self.heads > 0
            && self.d_model.is_multiple_of(self.heads)
            && (self.d_model / self.heads).is_multiple_of(2)
            && self.pool_heads > 0
            && self.d_model.is_multiple_of(self.pool_heads)
            && self.layers > 0
            && self.chunk > 0
            && self.trace_points > 0
            && self.feature_tokens > 0
            && self.feature_dim > 0;
        if ok {
            Ok(())
        } else {
            Err(Error::Options(OptionsProblem::ModelSizes(Box::new(
                self.clone(),
            ))))
        }
    }
}

/// Writes the reasoning-token input of one trace into `out` ([3K]): the normalised
/// coordinates of every given point, then one flag per point, 1 when it is given and 0 when
/// it is not (an invalid point, or the whole trace masked or dropped). A missing point is
/// therefore never confused with a point at the training mean (0 after normalisation) or at
/// the image origin (0 before it): "no reasoning" is the all-zero input with every flag 0.
/// `trace` is `None` for a masked, dropped or absent trace.
pub(crate) fn reasoning_input(trace: Option<(&[f32], &[bool])>, out: &mut [f32]) {
    let k = out.len() / 3;
    out.fill(0.0);
    let Some((values, valid)) = trace else {
        return;
    };
    for p in 0..k {
        if valid.get(p).copied().unwrap_or(false) {
            out[2 * p] = values[2 * p];
            out[2 * p + 1] = values[2 * p + 1];
            out[2 * k + p] = 1.0;
        }
    }
}

fn p_flags(p: &mut Params, config: &ModelConfig) -> Result<Tensor> {
    p.constant(
        "reasoning.flags",
        &[config.trace_points, config.d_model],
        0.0,
    )
}

/// One step's inputs for a batch of sequences; every tensor has B*S rows, steps of one
/// sequence contiguous, in sequence order.
pub(crate) struct Inputs {
    pub batch: usize,
    pub steps: usize,
    /// [B*S, feature_tokens, feature_dim]: the frozen encoder's cached patch features.
    pub features: Tensor,
    /// [B*S, state_dim], normalised.
    pub state: Tensor,
    /// [B*S, 3K]: reasoning inputs (see [`reasoning_input`]); all zero where the trace is
    /// masked or absent.
    pub trace: Tensor,
    /// [B*S, action_dim], normalised.
    pub action: Tensor,
}

/// Predictions at every step: the trace (from the state token) and the action chunk (from
/// the reasoning token, or from the state token without reasoning tokens).
pub(crate) struct Outputs {
    /// [B, S, 2K]
    pub trace: Tensor,
    /// [B, S, chunk * action_dim]
    pub action: Tensor,
}

struct Block {
    attn_norm: RmsNorm,
    wq: Linear,
    wk: Linear,
    wv: Linear,
    wo: Linear,
    ffn_norm: RmsNorm,
    ffn: SwiGlu,
}

/// The policy network: modality encoders, the causal transformer and the two heads, its
/// parameters in a [`Params`].
pub struct Policy {
    config: ModelConfig,
    params: Params,
    patch_k: Linear,
    patch_v: Linear,
    pos_k: Tensor,
    pos_v: Tensor,
    proprio: Mlp,
    proprio_k: Linear,
    proprio_v: Linear,
    pool_query: Tensor,
    pool_q: Linear,
    pool_o: Linear,
    pool_norm: RmsNorm,
    pool_mlp: Mlp,
    reasoning: Mlp,
    /// [K, d]: what each given point adds to the reasoning MLP's hidden layer.
    reasoning_flags: Tensor,
    action_enc: Mlp,
    blocks: Vec<Block>,
    final_norm: RmsNorm,
    trace_head: Linear,
    action_head: Linear,
}

impl Policy {
    /// A policy of the given sizes with weights drawn from `seed`.
    pub(crate) fn new(config: ModelConfig, seed: u64, device: &Device) -> Result<Self> {
        config.check()?;
        let d = config.d_model;
        let mut p = Params::new(seed, device);
        // Keys and values of the patch tokens come straight from the cached features (the
        // patch embedding and the key/value maps folded into one linear map each).
        let patch_k = Linear::new(&mut p, "state.patch.k", config.feature_dim, d, true)?;
        let patch_v = Linear::new(&mut p, "state.patch.v", config.feature_dim, d, true)?;
        let pos_k = p.normal("state.patch.pos_k", &[config.feature_tokens, d], 0.1)?;
        let pos_v = p.normal("state.patch.pos_v", &[config.feature_tokens, d], 0.1)?;
        let proprio = Mlp::new(&mut p, "state.proprio", config.state_dim, d, d)?;
        let proprio_k = Linear::new(&mut p, "state.proprio.k", d, d, false)?;
        let proprio_v = Linear::new(&mut p, "state.proprio.v", d, d, false)?;
        let pool_query = p.normal("state.pool.query", &[1, d], 0.02)?;
        let pool_q = Linear::new(&mut p, "state.pool.q", d, d, false)?;
        let pool_o = Linear::new(&mut p, "state.pool.o", d, d, false)?;
        let pool_norm = RmsNorm::new(&mut p, "state.pool.norm", d)?;
        let pool_mlp = Mlp::new(&mut p, "state.pool.mlp", d, 2 * d, d)?;
        let reasoning = Mlp::new(&mut p, "reasoning", config.trace_dim(), d, d)?;
        let action_enc = Mlp::new(&mut p, "action", config.action_dim, d, d)?;
        let mut blocks = Vec::with_capacity(config.layers);
        for l in 0..config.layers {
            let n = |s: &str| format!("blocks.{l}.{s}");
            blocks.push(Block {
                attn_norm: RmsNorm::new(&mut p, &n("attn_norm"), d)?,
                wq: Linear::new(&mut p, &n("attn.q"), d, d, false)?,
                wk: Linear::new(&mut p, &n("attn.k"), d, d, false)?,
                wv: Linear::new(&mut p, &n("attn.v"), d, d, false)?,
                wo: Linear::scaled(&mut p, &n("attn.o"), d, d, 0.5)?,
                ffn_norm: RmsNorm::new(&mut p, &n("ffn_norm"), d)?,
                ffn: SwiGlu::new(&mut p, &n("ffn"), d, config.ffn_hidden)?,
            });
        }
        let final_norm = RmsNorm::new(&mut p, "final_norm", d)?;
        let trace_head = Linear::scaled(&mut p, "head.trace", d, config.trace_dim(), 0.1)?;
        let action_head = Linear::scaled(
            &mut p,
            "head.action",
            d,
            config.chunk * config.action_dim,
            0.1,
        )?;
        // Last, and without random draws: every other parameter starts as it would without
        // the flags. Zero at first, so "given" and "not given" start out alike and training
        // learns what a given point adds.
        let reasoning_flags = p_flags(&mut p, &config)?;
        Ok(Self {
            config,
            patch_k,
            patch_v,
            pos_k,
            pos_v,
            proprio,
            proprio_k,
            proprio_v,
            pool_query,
            pool_q,
            pool_o,
            pool_norm,
            pool_mlp,
            reasoning,
            action_enc,
            blocks,
            final_norm,
            trace_head,
            action_head,
            reasoning_flags,
            params: p,
        })
    }

    pub(crate) fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The trainable parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// State tokens [N, d]: patch features and proprioception pooled by one learned query
    /// (attention pooling, as the set transformer's PMA).
    pub(crate) fn embed_states(&self, features: &Tensor, state: &Tensor) -> Result<Tensor> {
        let c = &self.config;
        let (n, p, _f) = features.dims3()?;
        let d = c.d_model;
        let h = c.pool_heads;
        let dh = d / h;
        let proprio = self.proprio.forward(state)?.unsqueeze(1)?;
        let keys = Tensor::cat(
            &[
                &self.proprio_k.forward(&proprio)?,
                &self.patch_k.forward(features)?.broadcast_add(&self.pos_k)?,
            ],
            1,
        )?; // [N, P+1, d]
        let values = Tensor::cat(
            &[
                &self.proprio_v.forward(&proprio)?,
                &self.patch_v.forward(features)?.broadcast_add(&self.pos_v)?,
            ],
            1,
        )?;
        let q = self
            .pool_q
            .forward(&self.pool_query)?
            .reshape((1, h, 1, dh))?;
        let k = keys
            .reshape((n, p + 1, h, dh))?
            .transpose(1, 2)?
            .contiguous()?;
        let v = values
            .reshape((n, p + 1, h, dh))?
            .transpose(1, 2)?
            .contiguous()?;
        let scores = (q.broadcast_matmul(&k.t()?)? / (dh as f64).sqrt())?; // [N, h, 1, P+1]
        let att = nn::softmax_last(&scores)?;
        let pooled = att.matmul(&v)?.reshape((n, d))?;
        let x = self
            .pool_o
            .forward(&pooled)?
            .broadcast_add(&self.pool_query)?;
        Ok((&x + self.pool_mlp.forward(&self.pool_norm.forward(&x)?)?)?)
    }

    /// Reasoning tokens [N, d] from reasoning inputs [N, 3K] (see [`reasoning_input`]): the
    /// MLP of the coordinates, with the flags' learned embedding added to its hidden layer.
    pub(crate) fn embed_traces(&self, trace: &Tensor) -> Result<Tensor> {
        let k2 = self.config.trace_dim();
        let values = trace.narrow(1, 0, k2)?;
        let flags = trace.narrow(1, k2, self.config.trace_points)?;
        self.reasoning
            .forward_plus(&values, &flags.matmul(&self.reasoning_flags)?)
    }

    /// Action tokens [N, d].
    pub(crate) fn embed_actions(&self, action: &Tensor) -> Result<Tensor> {
        self.action_enc.forward(action)
    }

    /// The whole forward pass.
    pub(crate) fn forward(&self, inputs: &Inputs) -> Result<Outputs> {
        let s = self.embed_states(&inputs.features, &inputs.state)?;
        let a = self.embed_actions(&inputs.action)?;
        let r = if self.config.reasoning_tokens {
            Some(self.embed_traces(&inputs.trace)?)
        } else {
            None
        };
        self.decode(&s, r.as_ref(), &a, inputs.batch, inputs.steps)
    }

    /// Interleave (s, r, a) per step, run the causal transformer and the heads.
    pub(crate) fn decode(
        &self,
        s: &Tensor,
        r: Option<&Tensor>,
        a: &Tensor,
        batch: usize,
        steps: usize,
    ) -> Result<Outputs> {
        let c = &self.config;
        let d = c.d_model;
        let per = c.tokens_per_step();
        let stacked = match r {
            Some(r) if c.reasoning_tokens => Tensor::stack(&[s, r, a], 1)?,
            _ => Tensor::stack(&[s, a], 1)?,
        };
        let seq = steps * per;
        let mut x = stacked.reshape((batch, seq, d))?;
        let device = x.device().clone();
        let dh = d / c.heads;
        let (cos, sin) = nn::rope_tables(seq, dh, &device)?;
        let mask = nn::causal_mask(seq, &device)?;
        for block in &self.blocks {
            let hn = block.attn_norm.forward(&x)?;
            let split = |t: Tensor| -> Result<Tensor> {
                Ok(t.reshape((batch, seq, c.heads, dh))?
                    .transpose(1, 2)?
                    .contiguous()?)
            };
            let q = nn::apply_rope(&split(block.wq.forward(&hn)?)?, &cos, &sin)?;
            let k = nn::apply_rope(&split(block.wk.forward(&hn)?)?, &cos, &sin)?;
            let v = split(block.wv.forward(&hn)?)?;
            let scores = (q.matmul(&k.t()?)? / (dh as f64).sqrt())?.broadcast_add(&mask)?;
            let att = nn::softmax_last(&scores)?;
            let out = att
                .matmul(&v)?
                .transpose(1, 2)?
                .contiguous()?
                .reshape((batch, seq, d))?;
            x = (x + block.wo.forward(&out)?)?;
            x = (&x + block.ffn.forward(&block.ffn_norm.forward(&x)?)?)?;
        }
        let x = self
            .final_norm
            .forward(&x)?
            .reshape((batch, steps, per, d))?;
        let state_out = x.narrow(2, 0, 1)?.squeeze(2)?;
        let action_src = if per == 3 {
            x.narrow(2, 1, 1)?.squeeze(2)?
        } else {
            state_out.clone()
        };
        Ok(Outputs {
            trace: self.trace_head.forward(&state_out)?,
            action: self.action_head.forward(&action_src)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;

    fn inputs(c: &ModelConfig, batch: usize, steps: usize, dev: &Device) -> Inputs {
        let n = batch * steps;
        Inputs {
            batch,
            steps,
            features: Tensor::randn(0f32, 1.0, (n, c.feature_tokens, c.feature_dim), dev).unwrap(),
            state: Tensor::randn(0f32, 1.0, (n, c.state_dim), dev).unwrap(),
            trace: Tensor::randn(0f32, 1.0, (n, 3 * c.trace_points), dev).unwrap(),
            action: Tensor::randn(0f32, 1.0, (n, c.action_dim), dev).unwrap(),
        }
    }

    #[test]
    fn a_missing_trace_is_not_the_mean_trace() {
        let k = 5;
        let mean_trace = vec![0f32; 2 * k];
        let mut mean_in = vec![9f32; 3 * k];
        reasoning_input(Some((&mean_trace, &[true; 5])), &mut mean_in);
        let mut masked = vec![9f32; 3 * k];
        reasoning_input(None, &mut masked);
        assert!(masked.iter().all(|&v| v == 0.0));
        assert_eq!(&mean_in[2 * k..], &[1.0; 5], "given points are flagged");
        assert_ne!(mean_in, masked);
        // An invalid point: no value, flag 0; the others are kept.
        let trace: Vec<f32> = (0..2 * k).map(|i| i as f32 + 1.0).collect();
        let mut partial = vec![0f32; 3 * k];
        reasoning_input(
            Some((&trace, &[true, false, true, true, true])),
            &mut partial,
        );
        assert_eq!(&partial[..4], &[1.0, 2.0, 0.0, 0.0]);
        assert_eq!(&partial[10..], &[1.0, 0.0, 1.0, 1.0, 1.0]);
        // The flags' embedding starts at zero (training starts from the model without
        // flags) and is what tells the two apart once it has been learned.
        let dev = Device::Cpu;
        let m = Policy::new(ModelConfig::small(4, 6, k), 2, &dev).unwrap();
        let both = Tensor::from_vec([mean_in, masked].concat(), (2, 3 * k), &dev).unwrap();
        let r = m.embed_traces(&both).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(r[0], r[1]);
        let (_, flags) = m
            .params()
            .named()
            .iter()
            .find(|(n, _)| n == "reasoning.flags")
            .unwrap();
        assert_eq!(flags.dims(), &[k, 64]);
        flags
            .set(&Tensor::ones((k, 64), DType::F32, &dev).unwrap())
            .unwrap();
        let r = m.embed_traces(&both).unwrap().to_vec2::<f32>().unwrap();
        assert_ne!(r[0], r[1]);
    }

    #[test]
    fn the_five_rows_share_three_trainings() {
        assert_eq!(
            Variant::ALL.map(Variant::name),
            ["icrt", "to", "to-dropout", "ours", "ours-dropout"]
        );
        assert_eq!(Variant::ToDropout.training(), Variant::To);
        assert_eq!(Variant::ToDropout.target_traces(), TargetTraces::Zero);
        assert!(!Variant::ToDropout.prompt_traces());
        assert_eq!(
            Variant::To.evaluated_as(),
            vec![Variant::To, Variant::ToDropout]
        );
        assert_eq!(Variant::parse("to-dropout"), Some(Variant::ToDropout));
    }

    #[test]
    fn output_shapes_for_both_token_layouts() {
        let dev = Device::Cpu;
        for reasoning in [true, false] {
            let mut c = ModelConfig::small(10, 8, 5);
            c.layers = 1;
            c.reasoning_tokens = reasoning;
            let m = Policy::new(c.clone(), 3, &dev).unwrap();
            let out = m.forward(&inputs(&c, 2, 6, &dev)).unwrap();
            assert_eq!(out.trace.dims(), &[2, 6, 10]);
            assert_eq!(out.action.dims(), &[2, 6, 16 * 7]);
            assert_eq!(out.trace.dtype(), DType::F32);
        }
    }

    #[test]
    fn predictions_are_causal() {
        // Changing the last step's inputs must not change earlier predictions.
        let dev = Device::Cpu;
        let mut c = ModelConfig::small(4, 6, 5);
        c.layers = 2;
        let m = Policy::new(c.clone(), 5, &dev).unwrap();
        let a = inputs(&c, 1, 4, &dev);
        let mut action = a.action.to_vec2::<f32>().unwrap();
        action[3] = vec![9.0; 7];
        let b = Inputs {
            action: Tensor::new(action, &dev).unwrap(),
            features: a.features.clone(),
            state: a.state.clone(),
            trace: a.trace.clone(),
            ..a
        };
        let a = inputs(&c, 1, 4, &dev);
        let _ = a;
        let oa = m.forward(&b).unwrap().action.to_vec3::<f32>().unwrap();
        let mut action2 = b.action.to_vec2::<f32>().unwrap();
        action2[3] = vec![-9.0; 7];
        let c2 = Inputs {
            action: Tensor::new(action2, &dev).unwrap(),
            features: b.features.clone(),
            state: b.state.clone(),
            trace: b.trace.clone(),
            batch: 1,
            steps: 4,
        };
        let ob = m.forward(&c2).unwrap().action.to_vec3::<f32>().unwrap();
        assert_eq!(
            oa[0][..4],
            ob[0][..4],
            "the last action token is seen by no prediction"
        );
        let mut trace = c2.trace.to_vec2::<f32>().unwrap();
        trace[1] = vec![5.0; 15];
        let c3 = Inputs {
            trace: Tensor::new(trace, &dev).unwrap(),
            ..c2
        };
        let oc = m.forward(&c3).unwrap();
        let tc = oc.trace.to_vec3::<f32>().unwrap();
        let ac = oc.action.to_vec3::<f32>().unwrap();
        let tb = m
            .forward(&Inputs {
                trace: b.trace.clone(),
                ..c3
            })
            .unwrap()
            .trace
            .to_vec3::<f32>()
            .unwrap();
        // The trace of step 1 is input after the state token of step 1: the trace
        // predictions of steps 0 and 1 cannot see it, the action prediction of step 1 can.
        assert_eq!(tc[0][..2], tb[0][..2]);
        assert_ne!(tc[0][2], tb[0][2]);
        assert_ne!(ac[0][1], ob[0][1]);
    }
}
