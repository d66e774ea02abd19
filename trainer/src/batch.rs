//! Training sequences: n prompt episodes of a task followed by a target episode of the same
//! task, each cut to a fixed number of steps, turned into model inputs, loss targets and the
//! masks that keep the loss on the target and mask a fraction of its reasoning tokens.

use candle_core::{Device, Tensor};

use crate::Result;
use crate::data::{ACTION_DIM, STATE_DIM, TrainingData};
use crate::model::{Inputs, Variant, reasoning_input};
use tracekit_schema::Rng;

/// Episodes of one training or evaluation sequence (indices into
/// [`TrainingData::episodes`]), all of one task.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SequencePlan {
    /// The prompt episodes, in sequence order.
    pub prompts: Vec<usize>,
    /// The target episode, after the prompts; the loss and the errors are on its steps.
    pub target: usize,
    /// First cached frame of the target's window; `None`: drawn at random (training).
    pub target_start: Option<usize>,
}

impl SequencePlan {
    /// Prompts, then the target.
    pub(crate) fn episodes(&self) -> impl Iterator<Item = usize> + '_ {
        self.prompts
            .iter()
            .copied()
            .chain(std::iter::once(self.target))
    }
}

/// What the target's reasoning-token inputs hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
// `GroundTruth` serves the tests that check the loss and the variants' inputs.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) enum TargetTraceInput {
    /// Training: per sequence a ratio drawn uniformly from [0, 1] of the target's reasoning
    /// tokens is replaced by the zero vector, the rest hold the ground-truth trace.
    RandomMask,
    /// Every target step holds its ground-truth trace.
    GroundTruth,
    /// Every target step holds the zero vector (reasoning dropout, or before generation).
    Zero,
}

/// Shapes of a sequence (see [`crate::TrainOptions::shape`]).
#[derive(Clone, Copy, Debug)]
pub struct SequenceShape {
    /// Steps taken from each episode (long episodes are subsampled to this many).
    pub steps_per_episode: usize,
    /// Actions per chunk.
    pub chunk: usize,
    /// Probability of zeroing an image-patch token of a training sequence.
    pub patch_dropout: f64,
    /// Cached frames between consecutive target steps.
    pub target_stride: usize,
}

/// Model inputs and loss targets of a batch of sequences.
// The per-step bookkeeping (`is_target`, `trace_kept`, `mask_ratio`, `frames`) is what the
// tests check the batch against.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) struct Batch {
    pub inputs: Inputs,
    /// [B, S, 2K] ground-truth traces (normalised).
    pub trace_target: Tensor,
    /// [B, S, 2K]: 1 on valid points of target steps of a model with reasoning tokens.
    pub trace_mask: Tensor,
    /// [B, S, chunk * 7]: the next `chunk` actions of every step.
    pub action_target: Tensor,
    /// [B, S, chunk * 7]: 1 on target steps for actions inside the episode.
    pub action_mask: Tensor,
    /// [B * S]: whether the step belongs to the target episode.
    pub is_target: Vec<bool>,
    /// [B * S]: whether the reasoning-token input holds the step's trace (false: zero vector).
    pub trace_kept: Vec<bool>,
    /// [B]: the masking ratio drawn for each sequence (0 when no masking applies).
    pub mask_ratio: Vec<f64>,
    /// [B * S]: (episode, frame) of every step.
    pub frames: Vec<(usize, usize)>,
    /// Host copy of `inputs.trace` (reasoning inputs), [B * S * 3K].
    pub trace_input: Vec<f32>,
    /// Host copies of the targets and masks.
    pub trace_target_host: Vec<f32>,
    pub trace_mask_host: Vec<f32>,
    pub action_target_host: Vec<f32>,
    pub action_mask_host: Vec<f32>,
}

/// `count` frames out of the episode's frames with cached features: evenly spread, jittered
/// when `rng` is given, fixed (centred in each stretch) when it is not.
pub(crate) fn pick_frames(
    feature_frames: &[usize],
    count: usize,
    rng: Option<&mut Rng>,
) -> Vec<usize> {
    let m = feature_frames.len();
    let mut rng = rng;
    (0..count)
        .map(|i| {
            let u = match rng.as_deref_mut() {
                Some(r) => r.f64(),
                None => 0.5,
            };
            let pos = (((i as f64 + u) * m as f64 / count as f64) as usize).min(m - 1);
            feature_frames[pos]
        })
        .collect()
}

/// The target's window: `count` consecutive cached frames from `start` (or a random start),
/// so that each target step follows the previous one closely, as at inference.
pub(crate) fn window_frames(
    feature_frames: &[usize],
    count: usize,
    stride: usize,
    start: Option<usize>,
    rng: Option<&mut Rng>,
) -> Vec<usize> {
    let m = feature_frames.len();
    let stride = stride.max(1);
    let last_start = m.saturating_sub((count - 1) * stride + 1);
    let start = match (start, rng) {
        (Some(s), _) => s.min(last_start),
        (None, Some(r)) => r.below(last_start + 1),
        (None, None) => 0,
    };
    (0..count)
        .map(|i| feature_frames[(start + i * stride).min(m - 1)])
        .collect()
}

/// Build the batch for `plans`.
pub(crate) fn build_batch(
    data: &TrainingData,
    plans: &[SequencePlan],
    variant: Variant,
    target_input: TargetTraceInput,
    shape: SequenceShape,
    mut rng: Option<&mut Rng>,
    device: &Device,
) -> Result<Batch> {
    let b = plans.len();
    let per_episode = shape.steps_per_episode;
    let patch_dropout = shape.patch_dropout;
    let episodes_per_seq = plans.first().map_or(1, |p| p.prompts.len() + 1);
    let s = episodes_per_seq * per_episode;
    let n = b * s;
    let k2 = 2 * data.k;
    let k3 = 3 * data.k;
    let ftok = data.feature_tokens * data.feature_dim;
    let chunk_w = shape.chunk * ACTION_DIM;
    let mut features = Vec::with_capacity(n * ftok);
    let mut state = Vec::with_capacity(n * STATE_DIM);
    let mut action = Vec::with_capacity(n * ACTION_DIM);
    let mut trace_in = vec![0f32; n * k3];
    let mut trace_target = vec![0f32; n * k2];
    let mut trace_mask = vec![0f32; n * k2];
    let mut action_target = vec![0f32; n * chunk_w];
    let mut action_mask = vec![0f32; n * chunk_w];
    let mut is_target = vec![false; n];
    let mut trace_kept = vec![false; n];
    let mut mask_ratio = vec![0f64; b];
    let mut frames_out = Vec::with_capacity(n);
    for (bi, plan) in plans.iter().enumerate() {
        debug_assert_eq!(plan.prompts.len() + 1, episodes_per_seq);
        // Which target steps keep their trace.
        let mut keep_target = vec![true; per_episode];
        match target_input {
            TargetTraceInput::GroundTruth => {}
            TargetTraceInput::Zero => keep_target.fill(false),
            TargetTraceInput::RandomMask => {
                let ratio = rng.as_deref_mut().map_or(0.5, |r| r.f64());
                let masked = (ratio * per_episode as f64).round() as usize;
                mask_ratio[bi] = ratio;
                let mut local = Rng::new(0);
                let r = rng.as_deref_mut().unwrap_or(&mut local);
                for j in r.choose(per_episode, masked) {
                    keep_target[j] = false;
                }
            }
        }
        for (ei, episode) in plan.episodes().enumerate() {
            let ep = &data.episodes[episode];
            let target = ei + 1 == episodes_per_seq;
            let frames = if target {
                window_frames(
                    &ep.feature_frames,
                    per_episode,
                    shape.target_stride,
                    plan.target_start,
                    rng.as_deref_mut(),
                )
            } else {
                pick_frames(&ep.feature_frames, per_episode, rng.as_deref_mut())
            };
            for (j, &f) in frames.iter().enumerate() {
                let row = bi * s + ei * per_episode + j;
                frames_out.push((episode, f));
                let slot = data.feature_slot(episode, f);
                let start = features.len();
                features.extend_from_slice(&ep.features[slot * ftok..(slot + 1) * ftok]);
                // Training only: drop whole image-patch tokens, so that the policy cannot
                // memorise episodes by their scenes.
                if target_input == TargetTraceInput::RandomMask
                    && patch_dropout > 0.0
                    && let Some(r) = rng.as_deref_mut()
                {
                    for patch in features[start..].chunks_exact_mut(data.feature_dim) {
                        if r.f64() < patch_dropout {
                            patch.fill(0.0);
                        }
                    }
                }
                state.extend_from_slice(&ep.state[f * STATE_DIM..(f + 1) * STATE_DIM]);
                action.extend_from_slice(&ep.action[f * ACTION_DIM..(f + 1) * ACTION_DIM]);
                let trace = &ep.trace[f * k2..(f + 1) * k2];
                let valid = &ep.trace_valid[f * data.k..(f + 1) * data.k];
                let keep = if !variant.reasoning_tokens() {
                    false
                } else if target {
                    keep_target[j]
                } else {
                    variant.prompt_traces()
                };
                reasoning_input(
                    keep.then_some((trace, valid)),
                    &mut trace_in[row * k3..(row + 1) * k3],
                );
                trace_kept[row] = keep;
                if !target {
                    continue;
                }
                is_target[row] = true;
                trace_target[row * k2..(row + 1) * k2].copy_from_slice(trace);
                if variant.reasoning_tokens() {
                    for p in 0..data.k {
                        if ep.trace_valid[f * data.k + p] {
                            trace_mask[row * k2 + 2 * p] = 1.0;
                            trace_mask[row * k2 + 2 * p + 1] = 1.0;
                        }
                    }
                }
                for c in 0..shape.chunk {
                    let src = f + c;
                    if src >= ep.len {
                        break;
                    }
                    let dst = row * chunk_w + c * ACTION_DIM;
                    action_target[dst..dst + ACTION_DIM]
                        .copy_from_slice(&ep.action[src * ACTION_DIM..(src + 1) * ACTION_DIM]);
                    action_mask[dst..dst + ACTION_DIM].fill(1.0);
                }
            }
        }
    }
    let t3 = |v: &[f32], w: usize| Tensor::from_slice(v, (b, s, w), device);
    Ok(Batch {
        inputs: Inputs {
            batch: b,
            steps: s,
            features: Tensor::from_vec(
                features,
                (n, data.feature_tokens, data.feature_dim),
                device,
            )?,
            state: Tensor::from_vec(state, (n, STATE_DIM), device)?,
            trace: Tensor::from_slice(&trace_in, (n, k3), device)?,
            action: Tensor::from_vec(action, (n, ACTION_DIM), device)?,
        },
        trace_target: t3(&trace_target, k2)?,
        trace_mask: t3(&trace_mask, k2)?,
        action_target: t3(&action_target, chunk_w)?,
        action_mask: t3(&action_mask, chunk_w)?,
        is_target,
        trace_kept,
        mask_ratio,
        frames: frames_out,
        trace_input: trace_in,
        trace_target_host: trace_target,
        trace_mask_host: trace_mask,
        action_target_host: action_target,
        action_mask_host: action_mask,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::LoadOptions;
    use crate::fixture;

    fn data() -> (tempfile::TempDir, TrainingData) {
        let dir = tempfile::tempdir().unwrap();
        fixture::write(dir.path(), &fixture::episodes(3, 3, 0, false, 5), 3);
        let data = LoadOptions::new().load(dir.path()).unwrap();
        (dir, data)
    }

    const SHAPE: SequenceShape = SequenceShape {
        steps_per_episode: 10,
        chunk: 16,
        patch_dropout: 0.0,
        target_stride: 1,
    };

    fn plans() -> Vec<SequencePlan> {
        vec![
            SequencePlan {
                prompts: vec![0, 1],
                target: 2,
                target_start: None,
            },
            SequencePlan {
                prompts: vec![3, 5],
                target: 4,
                target_start: Some(3),
            },
        ]
    }

    #[test]
    fn shapes_and_loss_only_on_target_steps() {
        let (_d, data) = data();
        let dev = Device::Cpu;
        let mut rng = Rng::new(1);
        let b = build_batch(
            &data,
            &plans(),
            Variant::Ours,
            TargetTraceInput::RandomMask,
            SHAPE,
            Some(&mut rng),
            &dev,
        )
        .unwrap();
        let s = 30;
        assert_eq!(
            b.inputs.features.dims(),
            &[2 * s, data.feature_tokens, data.feature_dim]
        );
        assert_eq!(data.feature_tokens, 48 + 12);
        assert_eq!(b.inputs.state.dims(), &[2 * s, 8]);
        assert_eq!(b.inputs.trace.dims(), &[2 * s, 15]);
        assert_eq!(b.action_target.dims(), &[2, s, 16 * 7]);
        assert_eq!(b.trace_mask.dims(), &[2, s, 10]);
        for row in 0..2 * s {
            let target = row % s >= 20;
            assert_eq!(b.is_target[row], target);
            let am = &b.action_mask_host[row * 112..(row + 1) * 112];
            let tm = &b.trace_mask_host[row * 10..(row + 1) * 10];
            if target {
                assert!(
                    am[..7].iter().all(|&m| m == 1.0),
                    "the current action is always inside the episode"
                );
                assert!(tm.iter().all(|&m| m == 1.0));
            } else {
                assert!(
                    am.iter().chain(tm).all(|&m| m == 0.0),
                    "no loss on prompt step {row}"
                );
                // Prompt traces are never masked for `ours`.
                assert!(b.trace_kept[row]);
            }
        }
        // The action chunk of a step is the next 16 actions of its episode.
        let (ep, f) = b.frames[25];
        let e = &data.episodes[ep];
        for c in 0..16 {
            let got = &b.action_target_host[25 * 112 + c * 7..25 * 112 + c * 7 + 7];
            if f + c < e.len {
                assert_eq!(got, &e.action[(f + c) * 7..(f + c + 1) * 7]);
                assert_eq!(b.action_mask_host[25 * 112 + c * 7], 1.0);
            } else {
                assert_eq!(b.action_mask_host[25 * 112 + c * 7], 0.0);
            }
        }
    }

    #[test]
    fn masking_ratio_is_respected_and_prompt_traces_kept() {
        let (_d, data) = data();
        let dev = Device::Cpu;
        let mut rng = Rng::new(9);
        let mut ratios = Vec::new();
        for _ in 0..150 {
            let b = build_batch(
                &data,
                &plans(),
                Variant::Ours,
                TargetTraceInput::RandomMask,
                SHAPE,
                Some(&mut rng),
                &dev,
            )
            .unwrap();
            for (bi, &ratio) in b.mask_ratio.iter().enumerate() {
                let rows = bi * 30..(bi + 1) * 30;
                let masked = rows
                    .clone()
                    .filter(|&r| b.is_target[r] && !b.trace_kept[r])
                    .count();
                assert_eq!(masked, (ratio * 10.0).round() as usize);
                assert!(
                    rows.clone()
                        .filter(|&r| !b.is_target[r])
                        .all(|r| b.trace_kept[r])
                );
                // A masked step's reasoning input is the zero vector with every flag 0, a
                // kept one its trace with its validity flags.
                for r in rows {
                    let v = &b.trace_input[r * 15..(r + 1) * 15];
                    if !b.trace_kept[r] {
                        assert!(v.iter().all(|&x| x == 0.0));
                    } else {
                        let (ep, f) = b.frames[r];
                        let e = &data.episodes[ep];
                        assert_eq!(&v[..10], &e.trace[f * 10..(f + 1) * 10]);
                        let flags: Vec<f32> = e.trace_valid[f * 5..(f + 1) * 5]
                            .iter()
                            .map(|&ok| if ok { 1.0 } else { 0.0 })
                            .collect();
                        assert_eq!(&v[10..], &flags[..]);
                    }
                }
                ratios.push(ratio);
            }
        }
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        assert!((mean - 0.5).abs() < 0.06, "ratio ~ U[0,1], mean {mean}");
        assert!(ratios.iter().any(|&r| r < 0.1) && ratios.iter().any(|&r| r > 0.9));
    }

    #[test]
    fn target_windows_are_consecutive_and_prompts_span_the_episode() {
        let frames: Vec<usize> = (0..64).map(|i| i * 2).collect();
        let w = window_frames(&frames, 12, 1, Some(5), None);
        assert_eq!(w, (5..17).map(|i| i * 2).collect::<Vec<_>>());
        let w = window_frames(&frames, 12, 2, Some(100), None);
        assert_eq!(w.len(), 12);
        assert_eq!(
            *w.last().unwrap(),
            126,
            "a late start is clamped into the episode"
        );
        let mut rng = Rng::new(3);
        for _ in 0..50 {
            let w = window_frames(&frames, 12, 2, None, Some(&mut rng));
            assert!(w.windows(2).all(|p| p[1] == p[0] + 4));
        }
        let p = pick_frames(&frames, 12, None);
        assert!(p[0] < 12 && *p.last().unwrap() > 114, "{p:?}");
    }

    #[test]
    fn variants_fill_reasoning_inputs_as_specified() {
        let (_d, data) = data();
        let dev = Device::Cpu;
        let to = build_batch(
            &data,
            &plans(),
            Variant::To,
            TargetTraceInput::GroundTruth,
            SHAPE,
            None,
            &dev,
        )
        .unwrap();
        assert!(
            (0..60).all(|r| to.trace_kept[r] == to.is_target[r]),
            "to: no traces in prompts"
        );
        let icrt = build_batch(
            &data,
            &plans(),
            Variant::Icrt,
            TargetTraceInput::GroundTruth,
            SHAPE,
            None,
            &dev,
        )
        .unwrap();
        assert!(icrt.trace_kept.iter().all(|&k| !k));
        assert!(
            icrt.trace_mask_host.iter().all(|&m| m == 0.0),
            "icrt has no trace loss"
        );
        let drop = build_batch(
            &data,
            &plans(),
            Variant::OursDropout,
            TargetTraceInput::Zero,
            SHAPE,
            None,
            &dev,
        )
        .unwrap();
        assert!((0..60).all(|r| drop.trace_kept[r] != drop.is_target[r]));
    }
}
