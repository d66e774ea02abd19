//! Offline evaluation: teacher-forced states and actions of held-out episodes, with the
//! target's reasoning tokens as each variant fills them at inference (generated step by step,
//! zero vectors, or absent), against the training-mean predictor.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::Result;
use crate::batch::{SequencePlan, SequenceShape, TargetTraceInput, build_batch};
use crate::data::TrainingData;
use crate::model::{Policy, TargetTraces, Variant, reasoning_input};

/// Mean absolute errors over a set of sequences' target steps.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Errors {
    /// Sequences evaluated.
    pub sequences: usize,
    /// L1 of the action chunk, in normalised units.
    pub action_l1: f64,
    /// L1 of the training-mean action predictor on the same entries.
    pub mean_action_l1: f64,
    /// L1 of the predicted trace, in normalised units (None without reasoning tokens).
    pub trace_l1: Option<f64>,
    /// The trace error in third-view pixels (when the image size is known).
    pub trace_l1_px: Option<f64>,
    /// L1 of the training-mean trace predictor.
    pub mean_trace_l1: Option<f64>,
}

#[derive(Default)]
struct Sums {
    action: f64,
    action_mean: f64,
    action_n: f64,
    trace: f64,
    trace_px: f64,
    trace_mean: f64,
    trace_n: f64,
}

/// Evaluate `policy` (trained as `variant.training()`) used as `variant` on `plans`, with the
/// sequence shape it was trained with.
pub fn evaluate(
    policy: &Policy,
    data: &TrainingData,
    plans: &[SequencePlan],
    variant: Variant,
    shape: SequenceShape,
) -> Result<Errors> {
    let device = Device::Cpu;
    let mut sums = Sums::default();
    let k2 = 2 * data.k;
    let k3 = 3 * data.k;
    let all_given = vec![true; data.k];
    let px_scale: Option<Vec<f64>> = data.trace_image_size.map(|(w, h)| {
        (0..k2)
            .map(|c| {
                let size = if c % 2 == 0 { w } else { h };
                f64::from(data.trace_normaliser.std[c]) * f64::from(size)
            })
            .collect()
    });
    for group in plans.chunks(16) {
        // Target reasoning tokens start as zero vectors: dropout keeps them so, generation
        // fills them in step by step.
        let batch = build_batch(
            data,
            group,
            variant,
            TargetTraceInput::Zero,
            shape,
            None,
            &device,
        )?;
        let (b, s) = (batch.inputs.batch, batch.inputs.steps);
        let states = policy.embed_states(&batch.inputs.features, &batch.inputs.state)?;
        let actions = policy.embed_actions(&batch.inputs.action)?;
        let outputs = if variant.target_traces() == TargetTraces::Generated {
            // Closed-loop reasoning: the trace predicted at each target step (from its state
            // token) becomes that step's reasoning-token input before the next step.
            let mut trace_in = batch.trace_input.clone();
            let target_start = s - shape.steps_per_episode;
            for j in 0..shape.steps_per_episode {
                let t = Tensor::from_slice(&trace_in, (b * s, k3), &device)?;
                let r = policy.embed_traces(&t)?;
                let out = policy.decode(&states, Some(&r), &actions, b, s)?;
                let step = target_start + j;
                let pred = out.trace.narrow(1, step, 1)?.squeeze(1)?.to_vec2::<f32>()?;
                for (bi, row) in pred.into_iter().enumerate() {
                    let at = (bi * s + step) * k3;
                    reasoning_input(Some((&row, &all_given)), &mut trace_in[at..at + k3]);
                }
            }
            let t = Tensor::from_slice(&trace_in, (b * s, k3), &device)?;
            let r = policy.embed_traces(&t)?;
            policy.decode(&states, Some(&r), &actions, b, s)?
        } else if variant.reasoning_tokens() {
            let r = policy.embed_traces(&batch.inputs.trace)?;
            policy.decode(&states, Some(&r), &actions, b, s)?
        } else {
            policy.decode(&states, None, &actions, b, s)?
        };
        let action = outputs.action.flatten_all()?.to_vec1::<f32>()?;
        for ((p, t), m) in action
            .iter()
            .zip(&batch.action_target_host)
            .zip(&batch.action_mask_host)
        {
            if *m > 0.0 {
                sums.action += f64::from((p - t).abs());
                sums.action_mean += f64::from(t.abs());
                sums.action_n += 1.0;
            }
        }
        if variant.reasoning_tokens() {
            let trace = outputs.trace.flatten_all()?.to_vec1::<f32>()?;
            for (i, ((p, t), m)) in trace
                .iter()
                .zip(&batch.trace_target_host)
                .zip(&batch.trace_mask_host)
                .enumerate()
            {
                if *m > 0.0 {
                    let err = f64::from((p - t).abs());
                    sums.trace += err;
                    if let Some(scale) = &px_scale {
                        sums.trace_px += err * scale[i % k2];
                    }
                    sums.trace_mean += f64::from(t.abs());
                    sums.trace_n += 1.0;
                }
            }
        }
    }
    let div = |a: f64, n: f64| if n > 0.0 { a / n } else { 0.0 };
    let has_trace = variant.reasoning_tokens() && sums.trace_n > 0.0;
    Ok(Errors {
        sequences: plans.len(),
        action_l1: div(sums.action, sums.action_n),
        mean_action_l1: div(sums.action_mean, sums.action_n),
        trace_l1: has_trace.then(|| div(sums.trace, sums.trace_n)),
        trace_l1_px: (has_trace && px_scale.is_some()).then(|| div(sums.trace_px, sums.trace_n)),
        mean_trace_l1: has_trace.then(|| div(sums.trace_mean, sums.trace_n)),
    })
}
