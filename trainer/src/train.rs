//! The training loop: sequences drawn per task, teacher forcing, reasoning masking, the
//! L1 action-chunk + 0.3 L1 trace loss on target steps only, AdamW with warm-up and cosine
//! decay.

use std::collections::BTreeMap;
use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use serde::{Deserialize, Serialize};

use crate::batch::{Batch, SequencePlan, SequenceShape, TargetTraceInput, build_batch};
use crate::data::TrainingData;
use crate::error::OptionsProblem;
use crate::model::{ModelConfig, Outputs, Policy, Variant};
use crate::nn::masked_l1;
use crate::{Error, Result};
use tracekit_schema::Rng;

/// Weight of the trace (reasoning) loss, as in the paper.
pub(crate) const TRACE_LOSS_WEIGHT: f64 = 0.3;

/// How to train (`summary.json` records them under `options`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainOptions {
    /// The variant whose training is run (a dropout row trains as its base variant).
    pub variant: Variant,
    /// Optimiser steps.
    pub steps: usize,
    /// Sequences per optimiser step.
    pub batch: usize,
    /// Prompt episodes before the target in every sequence.
    pub prompts: usize,
    /// Steps taken from each episode of a sequence (longer episodes are subsampled).
    pub steps_per_episode: usize,
    /// Actions predicted per step (the action chunk).
    pub chunk: usize,
    /// Peak learning rate of AdamW (warm-up over a tenth of the steps, at most 50, then
    /// cosine decay to a tenth of it).
    pub learning_rate: f64,
    /// AdamW's weight decay.
    pub weight_decay: f64,
    /// Seed of initialisation, sequence sampling and masking.
    pub seed: u64,
    /// Width of the transformer.
    pub d_model: usize,
    /// Transformer layers.
    pub layers: usize,
    /// Probability of dropping an image-patch token in training sequences.
    pub patch_dropout: f64,
    /// Cached frames between consecutive steps of a target window.
    pub target_stride: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self::new()
    }
}

impl TrainOptions {
    /// The defaults: `ours`, 300 steps of batch 8, 1 prompt, 12 steps per episode, chunks of
    /// 16, learning rate 2e-3, weight decay 0.01, seed 0, width 64, 3 layers, no patch
    /// dropout, target stride 2.
    pub fn new() -> Self {
        Self {
            variant: Variant::Ours,
            steps: 300,
            batch: 8,
            prompts: 1,
            steps_per_episode: 12,
            chunk: 16,
            learning_rate: 2e-3,
            weight_decay: 0.01,
            seed: 0,
            d_model: 64,
            layers: 3,
            patch_dropout: 0.0,
            target_stride: 2,
        }
    }
    /// Sets [`TrainOptions::variant`].
    pub fn variant(mut self, v: Variant) -> Self {
        self.variant = v;
        self
    }
    /// Sets [`TrainOptions::steps`].
    pub fn steps(mut self, n: usize) -> Self {
        self.steps = n;
        self
    }
    /// Sets [`TrainOptions::batch`].
    pub fn batch(mut self, n: usize) -> Self {
        self.batch = n;
        self
    }
    /// Sets [`TrainOptions::prompts`].
    pub fn prompts(mut self, n: usize) -> Self {
        self.prompts = n;
        self
    }
    /// Sets [`TrainOptions::steps_per_episode`].
    pub fn steps_per_episode(mut self, n: usize) -> Self {
        self.steps_per_episode = n;
        self
    }
    /// Sets [`TrainOptions::learning_rate`].
    pub fn learning_rate(mut self, lr: f64) -> Self {
        self.learning_rate = lr;
        self
    }
    /// Sets [`TrainOptions::seed`].
    pub fn seed(mut self, s: u64) -> Self {
        self.seed = s;
        self
    }
    /// Sets [`TrainOptions::d_model`].
    pub fn d_model(mut self, d: usize) -> Self {
        self.d_model = d;
        self
    }
    /// Sets [`TrainOptions::layers`].
    pub fn layers(mut self, n: usize) -> Self {
        self.layers = n;
        self
    }
    /// Sets [`TrainOptions::target_stride`] (at least 1).
    pub fn target_stride(mut self, n: usize) -> Self {
        self.target_stride = n.max(1);
        self
    }
    /// Sets [`TrainOptions::patch_dropout`] (clamped to 0..=1).
    pub fn patch_dropout(mut self, p: f64) -> Self {
        self.patch_dropout = p.clamp(0.0, 1.0);
        self
    }

    /// The shape of the sequences these options train on.
    pub fn shape(&self) -> SequenceShape {
        SequenceShape {
            steps_per_episode: self.steps_per_episode,
            chunk: self.chunk,
            patch_dropout: self.patch_dropout,
            target_stride: self.target_stride,
        }
    }

    /// The model sizes for the shapes of `data`.
    pub(crate) fn model_config(&self, data: &TrainingData) -> ModelConfig {
        let mut c = ModelConfig::small(data.feature_tokens, data.feature_dim, data.k);
        c.d_model = self.d_model;
        c.layers = self.layers;
        c.ffn_hidden = (self.d_model * 8 / 3).div_ceil(4) * 4;
        c.chunk = self.chunk;
        c.reasoning_tokens = self.variant.reasoning_tokens();
        c
    }

    fn check(&self) -> Result<()> {
        if self.batch == 0 || self.steps_per_episode == 0 || self.chunk == 0 {
            return Err(Error::Options(OptionsProblem::ZeroSize));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(Error::Options(OptionsProblem::LearningRate(
                self.learning_rate,
            )));
        }
        Ok(())
    }
}

/// One line of `metrics.jsonl`: one optimiser step. Losses are in normalised units.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepMetrics {
    /// The step, from 1.
    pub step: usize,
    /// L1(action chunk) + 0.3 L1(trace) on target steps.
    pub loss: f32,
    /// L1 of the action chunk on target steps.
    pub action_l1: f32,
    /// L1 of the trace on valid points of target steps.
    pub trace_l1: f32,
    /// The action loss of predicting the training mean on the same batch.
    pub mean_action_l1: f32,
    /// The learning rate of this step.
    pub learning_rate: f64,
    /// Seconds since training started.
    pub elapsed_secs: f64,
    /// Steps per second so far.
    pub steps_per_sec: f64,
}

/// Losses of one batch.
pub(crate) struct Losses {
    pub total: Tensor,
    pub action: Tensor,
    pub trace: Tensor,
}

/// The paper's loss on the batch's masks: L1 over the action chunk plus 0.3 L1 over the
/// trace, both only where the masks are 1 (target steps).
pub(crate) fn loss(outputs: &Outputs, batch: &Batch) -> Result<Losses> {
    let (action, _) = masked_l1(&outputs.action, &batch.action_target, &batch.action_mask)?;
    let (trace, _) = masked_l1(&outputs.trace, &batch.trace_target, &batch.trace_mask)?;
    let total = (&action + (&trace * TRACE_LOSS_WEIGHT)?)?;
    Ok(Losses {
        total,
        action,
        trace,
    })
}

/// Mean |target| under the mask: the L1 of predicting the training mean (0 once normalised).
pub(crate) fn mean_predictor_l1(target: &[f32], mask: &[f32]) -> f32 {
    let (mut sum, mut n) = (0f64, 0f64);
    for (t, m) in target.iter().zip(mask) {
        sum += f64::from(t.abs() * m);
        n += f64::from(*m);
    }
    if n > 0.0 { (sum / n) as f32 } else { 0.0 }
}

/// Draws training sequences: a task with enough episodes, n prompts and a target of it.
pub(crate) struct SequenceSampler {
    by_task: Vec<Vec<usize>>,
    prompts: usize,
}

impl SequenceSampler {
    /// From the episodes in `pool`; tasks with fewer than prompts + 1 episodes are left out.
    pub(crate) fn new(data: &TrainingData, pool: &[usize], prompts: usize) -> Result<Self> {
        let mut tasks: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
        for &e in pool {
            tasks
                .entry(data.episodes[e].task_index)
                .or_default()
                .push(e);
        }
        let by_task: Vec<Vec<usize>> = tasks
            .into_values()
            .filter(|eps| eps.len() > prompts)
            .collect();
        if by_task.is_empty() {
            return Err(Error::NoTrainingTask {
                prompts,
                needed: prompts + 1,
            });
        }
        Ok(Self { by_task, prompts })
    }

    pub(crate) fn tasks(&self) -> usize {
        self.by_task.len()
    }

    pub(crate) fn draw(&self, rng: &mut Rng) -> SequencePlan {
        let eps = &self.by_task[rng.below(self.by_task.len())];
        let picked = rng.choose(eps.len(), self.prompts + 1);
        let mut it = picked.into_iter().map(|i| eps[i]);
        let prompts: Vec<usize> = it.by_ref().take(self.prompts).collect();
        let target = it.next().unwrap_or(eps[0]);
        SequencePlan {
            prompts,
            target,
            target_start: None,
        }
    }
}

/// A trained model and its training record.
pub struct Trained {
    /// The trained policy.
    pub policy: Policy,
    /// The options it was trained with.
    pub options: TrainOptions,
    /// Every step's metrics, in order.
    pub metrics: Vec<StepMetrics>,
    /// Seconds of training.
    pub train_secs: f64,
}

fn learning_rate(opts: &TrainOptions, step: usize) -> f64 {
    let warmup = (opts.steps / 10).clamp(1, 50);
    if step < warmup {
        return opts.learning_rate * (step + 1) as f64 / warmup as f64;
    }
    let progress = (step - warmup) as f64 / (opts.steps.saturating_sub(warmup)).max(1) as f64;
    let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos());
    opts.learning_rate * (0.1 + 0.9 * cosine)
}

/// Train a policy on the episodes in `pool` (the training episodes of seen tasks).
/// `on_step` sees every step's metrics (for progress bars).
pub fn train(
    data: &TrainingData,
    pool: &[usize],
    opts: &TrainOptions,
    on_step: &mut dyn FnMut(&StepMetrics),
) -> Result<Trained> {
    opts.check()?;
    let device = Device::Cpu;
    let training_variant = opts.variant.training();
    let sampler = SequenceSampler::new(data, pool, opts.prompts)?;
    let config = opts.model_config(data);
    let policy = Policy::new(config, opts.seed ^ 0x5eed, &device)?;
    tracing::info!(
        variant = %opts.variant,
        params = policy.params().count(),
        tasks = sampler.tasks(),
        "training"
    );
    let mut optimiser = AdamW::new(
        policy.params().vars(),
        ParamsAdamW {
            lr: opts.learning_rate,
            weight_decay: opts.weight_decay,
            ..ParamsAdamW::default()
        },
    )?;
    let mut rng = Rng::new(opts.seed);
    let shape = opts.shape();
    let start = Instant::now();
    let mut metrics = Vec::with_capacity(opts.steps);
    for step in 0..opts.steps {
        let lr = learning_rate(opts, step);
        optimiser.set_learning_rate(lr);
        let plans: Vec<SequencePlan> = (0..opts.batch).map(|_| sampler.draw(&mut rng)).collect();
        let batch = build_batch(
            data,
            &plans,
            training_variant,
            TargetTraceInput::RandomMask,
            shape,
            Some(&mut rng),
            &device,
        )?;
        let outputs = policy.forward(&batch.inputs)?;
        let losses = loss(&outputs, &batch)?;
        optimiser.backward_step(&losses.total)?;
        let total = losses.total.to_scalar::<f32>()?;
        if !total.is_finite() {
            return Err(Error::Diverged { step, value: total });
        }
        let elapsed = start.elapsed().as_secs_f64();
        let m = StepMetrics {
            step: step + 1,
            loss: total,
            action_l1: losses.action.to_scalar::<f32>()?,
            trace_l1: losses.trace.to_scalar::<f32>()?,
            mean_action_l1: mean_predictor_l1(&batch.action_target_host, &batch.action_mask_host),
            learning_rate: lr,
            elapsed_secs: elapsed,
            steps_per_sec: (step + 1) as f64 / elapsed.max(1e-9),
        };
        on_step(&m);
        metrics.push(m);
    }
    Ok(Trained {
        policy,
        options: opts.clone(),
        metrics,
        train_secs: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::LoadOptions;
    use crate::fixture;

    #[test]
    fn loss_weights_trace_by_0_3_and_ignores_prompt_predictions() {
        let dir = tempfile::tempdir().unwrap();
        fixture::write(dir.path(), &fixture::episodes(2, 2, 0, false, 3), 2);
        let data = LoadOptions::new().load(dir.path()).unwrap();
        let dev = Device::Cpu;
        let shape = SequenceShape {
            steps_per_episode: 6,
            chunk: 16,
            patch_dropout: 0.0,
            target_stride: 1,
        };
        let plans = vec![SequencePlan {
            prompts: vec![0],
            target: 1,
            target_start: Some(0),
        }];
        let batch = build_batch(
            &data,
            &plans,
            Variant::Ours,
            TargetTraceInput::GroundTruth,
            shape,
            None,
            &dev,
        )
        .unwrap();
        // Predictions: target + 1 everywhere on target steps, garbage on prompt steps.
        let s = 12;
        let mk = |target: &Tensor, width: usize, off: f32| {
            let t = target.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let v: Vec<f32> = t
                .iter()
                .enumerate()
                .map(|(i, x)| {
                    if (i / width) % s >= 6 {
                        x + off
                    } else {
                        1000.0
                    }
                })
                .collect();
            Tensor::from_vec(v, (1, s, width), &dev).unwrap()
        };
        let out = Outputs {
            trace: mk(&batch.trace_target, 10, 2.0),
            action: mk(&batch.action_target, 112, 1.0),
        };
        let l = loss(&out, &batch).unwrap();
        let a = l.action.to_scalar::<f32>().unwrap();
        let t = l.trace.to_scalar::<f32>().unwrap();
        assert!((a - 1.0).abs() < 1e-5, "{a}");
        assert!((t - 2.0).abs() < 1e-5, "{t}");
        assert!((l.total.to_scalar::<f32>().unwrap() - 1.6).abs() < 1e-5);
    }

    #[test]
    fn one_sequence_is_overfit() {
        let dir = tempfile::tempdir().unwrap();
        fixture::write(dir.path(), &fixture::episodes(1, 2, 0, false, 4), 1);
        let data = LoadOptions::new().load(dir.path()).unwrap();
        let dev = Device::Cpu;
        let opts = TrainOptions::new()
            .steps_per_episode(6)
            .layers(2)
            .d_model(32);
        let policy = Policy::new(opts.model_config(&data), 1, &dev).unwrap();
        let plans = vec![SequencePlan {
            prompts: vec![0],
            target: 1,
            target_start: Some(0),
        }];
        let batch = build_batch(
            &data,
            &plans,
            Variant::Ours,
            TargetTraceInput::GroundTruth,
            opts.shape(),
            None,
            &dev,
        )
        .unwrap();
        let mut adam = AdamW::new(
            policy.params().vars(),
            ParamsAdamW {
                lr: 3e-3,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )
        .unwrap();
        let mut losses = Vec::new();
        for _ in 0..200 {
            let l = loss(&policy.forward(&batch.inputs).unwrap(), &batch).unwrap();
            losses.push(l.total.to_scalar::<f32>().unwrap());
            adam.backward_step(&l.total).unwrap();
        }
        let (first, last) = (losses[0], *losses.last().unwrap());
        assert!(last < 0.05 * first && last < 0.03, "loss {first} -> {last}");
    }
}
