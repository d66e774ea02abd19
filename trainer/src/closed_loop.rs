//! Closed-loop evaluation: the policy acts in an environment (any [`Environments`]; the CLI
//! plugs in the synthetic tabletop) and is scored by task success, as in the paper's Table I.
//!
//! A rollout prompts the policy with demonstrations of the task (each subsampled to
//! `steps_per_episode` steps spread over the whole episode, as in training), then every
//! `query_every` environment steps (a *policy step*, the spacing of consecutive target steps in
//! training) it renders both cameras, encodes them with the shards' frozen encoders, and runs
//! the transformer over the prompt and the last `steps_per_episode` policy steps of the rollout
//! (the window length the policy was trained on). Variants that reason (`ours`, `to`) first
//! generate the current step's trace from its state token and feed it back as the reasoning
//! token; the dropout rows feed the zero reasoning input, `icrt` has none. The action chunk read
//! from the last token is denormalised and merged with the chunks of earlier policy steps by
//! temporal ensembling (ACT: weights `exp(-m i)`, the oldest chunk i = 0), and every environment
//! step executes the ensembled action.
//!
//! No KV cache: the rollout context is a sliding window (the oldest policy step leaves it as a
//! new one enters), and under causal attention every later token's keys and values depend on
//! the tokens before it, so cached entries go stale at each policy step. The whole context is
//! short (about 72 tokens with one prompt) and recomputed; state, reasoning and action
//! *embeddings* are computed once per step and reused, which is where the image work is.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::batch::{SequenceShape, pick_frames};
use crate::data::{ACTION_DIM, STATE_DIM, TrainingData};
use crate::error::ObservationProblem;
use crate::model::{Policy, TargetTraces, Variant, reasoning_input};
use crate::{Error, Result};
use tracekit_schema::Rng;

/// ACT's temporal-ensembling decay per chunk (older chunks weigh more).
pub(crate) const ENSEMBLE_DECAY: f64 = 0.1;

/// What the policy sees at a policy step.
pub struct Observation {
    /// The third-view camera's image, the size of the shards' third-view frames.
    pub third_view: RgbImage,
    /// The wrist camera's image.
    pub wrist: RgbImage,
    /// The dataset's state (un-normalised): position, quaternion xyzw, gripper closure.
    pub state: [f32; STATE_DIM],
}

/// The result of one environment step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Outcome {
    /// The episode is over (task done or the step budget spent).
    pub done: bool,
    /// The task succeeded.
    pub success: bool,
}

/// One running episode.
pub trait Environment {
    /// Renders both cameras and reads the state.
    fn observe(&mut self) -> Result<Observation>;
    /// One step with an un-normalised action (delta pose, gripper command).
    fn step(&mut self, action: &[f32; ACTION_DIM]) -> Result<Outcome>;
}

/// Makes episodes: `scene` numbers a scene of `task` (the same number gives the same scene).
pub trait Environments {
    /// A new episode of `task` (its language label) in scene `scene`.
    fn reset(&self, task: &str, scene: u64) -> Result<Box<dyn Environment>>;
    /// Whether a scripted oracle (the demonstration's own plan) succeeds in that scene.
    fn oracle(&self, task: &str, scene: u64) -> Result<bool>;
}

/// How to evaluate.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClosedLoopOptions {
    /// Rollouts per row and task split.
    pub rollouts: usize,
    /// Environment steps per policy step; `None`: the training spacing of target steps.
    pub query_every: Option<usize>,
    /// Seed of the prompt choice of every rollout.
    pub seed: u64,
}

impl Default for ClosedLoopOptions {
    fn default() -> Self {
        Self {
            rollouts: 30,
            query_every: None,
            seed: 0,
        }
    }
}

/// A success rate with its 95 % Wilson score interval.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct Rate {
    pub successes: usize,
    pub rollouts: usize,
    pub rate: f64,
    pub low: f64,
    pub high: f64,
}

impl Rate {
    pub(crate) fn new(successes: usize, rollouts: usize) -> Self {
        let (low, high) = wilson(successes, rollouts);
        Self {
            successes,
            rollouts,
            rate: if rollouts > 0 {
                successes as f64 / rollouts as f64
            } else {
                0.0
            },
            low,
            high,
        }
    }
}

/// The 95 % Wilson score interval of `k` successes in `n` trials.
pub(crate) fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n_f = n as f64;
    let p = k as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// One row of the table as `summary.json` holds it under `closed_loop`: success rates on
/// seen and on unseen tasks, the rollouts of each, successes and 95 % Wilson intervals.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Success rate on seen tasks, 0..=1.
    pub seen: f64,
    /// Success rate on unseen tasks, 0..=1.
    pub unseen: f64,
    /// Rollouts per task split.
    pub rollouts: usize,
    /// Successful rollouts on seen tasks.
    pub seen_successes: usize,
    /// Successful rollouts on unseen tasks.
    pub unseen_successes: usize,
    /// 95 % Wilson interval (low, high) of the seen-task rate.
    pub seen_interval: [f64; 2],
    /// 95 % Wilson interval (low, high) of the unseen-task rate.
    pub unseen_interval: [f64; 2],
}

impl Row {
    pub(crate) fn new(seen: &Rate, unseen: &Rate) -> Self {
        Self {
            seen: seen.rate,
            unseen: unseen.rate,
            rollouts: seen.rollouts.max(unseen.rollouts),
            seen_successes: seen.successes,
            unseen_successes: unseen.successes,
            seen_interval: [seen.low, seen.high],
            unseen_interval: [unseen.low, unseen.high],
        }
    }
}

/// How the closed-loop table was made and what it cost.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ClosedLoopRun {
    /// The options of the evaluation.
    pub options: ClosedLoopOptions,
    /// Seen tasks rolled out.
    pub seen_tasks: usize,
    /// Unseen tasks rolled out.
    pub unseen_tasks: usize,
    /// The environment steps per policy step used.
    pub query_every: usize,
    /// Environment steps of all policy rollouts.
    pub env_steps: usize,
    /// Policy steps (transformer queries) of all rollouts.
    pub policy_steps: usize,
    /// Seconds of policy rollouts (the oracle excluded).
    pub secs: f64,
    /// Environment steps per second of the policy rollouts.
    pub env_steps_per_sec: f64,
}

/// What one rollout did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RolloutResult {
    /// The task succeeded.
    pub success: bool,
    /// Environment steps until the episode ended.
    pub env_steps: usize,
    /// Policy steps (transformer queries) of the rollout.
    pub policy_steps: usize,
}

/// Environment steps per policy step matching the training windows: `target_stride` cached
/// frames, each `(len - 1) / (cached - 1)` recorded frames apart on average.
pub(crate) fn training_query_spacing(
    data: &TrainingData,
    pool: &[usize],
    target_stride: usize,
) -> usize {
    let spacings: Vec<f64> = pool
        .iter()
        .map(|&e| &data.episodes[e])
        .filter(|e| e.feature_frames.len() > 1)
        .map(|e| (e.len - 1) as f64 / (e.feature_frames.len() - 1) as f64)
        .collect();
    if spacings.is_empty() {
        return target_stride.max(1);
    }
    let mean = spacings.iter().sum::<f64>() / spacings.len() as f64;
    ((mean * target_stride as f64).round() as usize).max(1)
}

/// Token embeddings of one step.
struct StepTokens {
    state: Tensor,
    reasoning: Option<Tensor>,
    action: Tensor,
}

fn encode_observation(
    policy: &Policy,
    data: &TrainingData,
    obs: &Observation,
    device: &Device,
) -> Result<Tensor> {
    if let Some((w, h)) = data.trace_image_size
        && (obs.third_view.width(), obs.third_view.height()) != (w, h)
    {
        return Err(Error::Observation(ObservationProblem::ImageSize {
            rendered: (obs.third_view.width(), obs.third_view.height()),
            shards: (w, h),
        }));
    }
    let mut features = Vec::with_capacity(data.feature_tokens * data.feature_dim);
    for (role, encoder) in &data.cameras {
        let image = if role == "wrist" {
            &obs.wrist
        } else {
            &obs.third_view
        };
        features.extend(encoder.encode(image));
    }
    if features.len() != data.feature_tokens * data.feature_dim {
        return Err(Error::Observation(ObservationProblem::Features {
            found: features.len(),
            expected: data.feature_tokens * data.feature_dim,
        }));
    }
    let mut state = obs.state.to_vec();
    if state.iter().any(|v| !v.is_finite()) {
        return Err(Error::Observation(ObservationProblem::StateNotFinite(
            state,
        )));
    }
    data.state_normaliser.apply(&mut state);
    let f = Tensor::from_vec(features, (1, data.feature_tokens, data.feature_dim), device)?;
    let s = Tensor::from_vec(state, (1, STATE_DIM), device)?;
    policy.embed_states(&f, &s)
}

fn reasoning_token(policy: &Policy, input: &[f32], device: &Device) -> Result<Tensor> {
    policy.embed_traces(&Tensor::from_slice(input, (1, input.len()), device)?)
}

fn action_token(policy: &Policy, action: &[f32], device: &Device) -> Result<Tensor> {
    policy.embed_actions(&Tensor::from_slice(action, (1, ACTION_DIM), device)?)
}

/// Prompt tokens of episodes `prompts` as the variant sees them.
fn prompt_tokens(
    policy: &Policy,
    data: &TrainingData,
    prompts: &[usize],
    variant: Variant,
    steps: usize,
    device: &Device,
) -> Result<Vec<StepTokens>> {
    let (k, k2, k3) = (data.k, 2 * data.k, 3 * data.k);
    let ftok = data.feature_tokens * data.feature_dim;
    let mut features = Vec::new();
    let mut state = Vec::new();
    let mut action = Vec::new();
    let mut reasoning = Vec::new();
    let mut n = 0;
    for &e in prompts {
        let ep = &data.episodes[e];
        for f in pick_frames(&ep.feature_frames, steps, None) {
            let slot = data.feature_slot(e, f);
            features.extend_from_slice(&ep.features[slot * ftok..(slot + 1) * ftok]);
            state.extend_from_slice(&ep.state[f * STATE_DIM..(f + 1) * STATE_DIM]);
            action.extend_from_slice(&ep.action[f * ACTION_DIM..(f + 1) * ACTION_DIM]);
            let mut r = vec![0f32; k3];
            let given = variant.prompt_traces().then(|| {
                (
                    &ep.trace[f * k2..(f + 1) * k2],
                    &ep.trace_valid[f * k..(f + 1) * k],
                )
            });
            reasoning_input(given, &mut r);
            reasoning.extend(r);
            n += 1;
        }
    }
    let s = policy.embed_states(
        &Tensor::from_vec(features, (n, data.feature_tokens, data.feature_dim), device)?,
        &Tensor::from_vec(state, (n, STATE_DIM), device)?,
    )?;
    let a = policy.embed_actions(&Tensor::from_vec(action, (n, ACTION_DIM), device)?)?;
    let r = if variant.reasoning_tokens() {
        Some(policy.embed_traces(&Tensor::from_vec(reasoning, (n, k3), device)?)?)
    } else {
        None
    };
    (0..n)
        .map(|i| {
            Ok(StepTokens {
                state: s.narrow(0, i, 1)?,
                reasoning: r.as_ref().map(|r| r.narrow(0, i, 1)).transpose()?,
                action: a.narrow(0, i, 1)?,
            })
        })
        .collect()
}

/// Runs the transformer over `tokens`; returns the last step's (trace, action chunk).
fn decode_last(policy: &Policy, tokens: &[&StepTokens]) -> Result<(Vec<f32>, Vec<f32>)> {
    let cat = |get: &dyn Fn(&StepTokens) -> Tensor| -> Result<Tensor> {
        let parts: Vec<Tensor> = tokens.iter().map(|t| get(t)).collect();
        Ok(Tensor::cat(&parts, 0)?)
    };
    let s = cat(&|t| t.state.clone())?;
    let a = cat(&|t| t.action.clone())?;
    let r = if policy.config().reasoning_tokens {
        let parts: Vec<Tensor> = tokens.iter().filter_map(|t| t.reasoning.clone()).collect();
        Some(Tensor::cat(&parts, 0)?)
    } else {
        None
    };
    let n = tokens.len();
    let out = policy.decode(&s, r.as_ref(), &a, 1, n)?;
    let trace = out
        .trace
        .narrow(1, n - 1, 1)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    let action = out
        .action
        .narrow(1, n - 1, 1)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    Ok((trace, action))
}

/// One closed-loop episode of `policy` used as `variant`, prompted with episodes `prompts`.
pub(crate) fn rollout(
    policy: &Policy,
    data: &TrainingData,
    variant: Variant,
    prompts: &[usize],
    env: &mut dyn Environment,
    shape: SequenceShape,
    query_every: usize,
) -> Result<RolloutResult> {
    let device = Device::Cpu;
    let k3 = 3 * data.k;
    let window = shape.steps_per_episode.max(1);
    let query_every = query_every.max(1);
    let prompt = prompt_tokens(policy, data, prompts, variant, window, &device)?;
    let zero_reasoning = vec![0f32; k3];
    let all_given = vec![true; data.k];
    let mut history: Vec<StepTokens> = Vec::new();
    // Chunks of un-normalised actions by the environment step they start at.
    let mut chunks: Vec<(usize, Vec<[f32; ACTION_DIM]>)> = Vec::new();
    let mut policy_steps = 0;
    let mut t = 0;
    loop {
        let query = t % query_every == 0;
        if query {
            let obs = env.observe()?;
            let state = encode_observation(policy, data, &obs, &device)?;
            let reasoning = variant
                .reasoning_tokens()
                .then(|| reasoning_token(policy, &zero_reasoning, &device))
                .transpose()?;
            history.push(StepTokens {
                state,
                reasoning,
                // Not seen by the current step's predictions (it comes after them).
                action: action_token(policy, &[0.0; ACTION_DIM], &device)?,
            });
            if history.len() > window {
                history.remove(0);
            }
            let (trace, mut chunk) = decode_last(policy, &context(&prompt, &history))?;
            if variant.target_traces() == TargetTraces::Generated {
                let mut input = vec![0f32; k3];
                reasoning_input(Some((&trace, &all_given)), &mut input);
                if let Some(last) = history.last_mut() {
                    last.reasoning = Some(reasoning_token(policy, &input, &device)?);
                }
                chunk = decode_last(policy, &context(&prompt, &history))?.1;
            }
            data.action_normaliser.invert(&mut chunk);
            let actions = chunk
                .chunks_exact(ACTION_DIM)
                .map(|a| {
                    let mut out = [0f32; ACTION_DIM];
                    out.copy_from_slice(a);
                    out
                })
                .collect();
            chunks.push((t, actions));
            policy_steps += 1;
        }
        chunks.retain(|(start, c)| t < start + c.len());
        let action = ensemble(&chunks, t);
        if query {
            let mut normalised = action.to_vec();
            data.action_normaliser.apply(&mut normalised);
            if let Some(last) = history.last_mut() {
                last.action = action_token(policy, &normalised, &device)?;
            }
        }
        let outcome = env.step(&action)?;
        t += 1;
        if outcome.done {
            return Ok(RolloutResult {
                success: outcome.success,
                env_steps: t,
                policy_steps,
            });
        }
    }
}

fn context<'a>(prompt: &'a [StepTokens], history: &'a [StepTokens]) -> Vec<&'a StepTokens> {
    prompt.iter().chain(history).collect()
}

/// ACT's temporal ensemble of the chunks covering step `t` (sorted oldest first).
fn ensemble(chunks: &[(usize, Vec<[f32; ACTION_DIM]>)], t: usize) -> [f32; ACTION_DIM] {
    let mut sum = [0f64; ACTION_DIM];
    let mut weights = 0f64;
    for (i, (start, chunk)) in chunks.iter().enumerate() {
        if let Some(a) = t.checked_sub(*start).and_then(|i| chunk.get(i)) {
            let w = (-ENSEMBLE_DECAY * i as f64).exp();
            for (s, v) in sum.iter_mut().zip(a) {
                *s += w * f64::from(*v);
            }
            weights += w;
        }
    }
    sum.map(|s| {
        if weights > 0.0 {
            (s / weights) as f32
        } else {
            0.0
        }
    })
}

/// Tasks of `pool` with at least `prompts` episodes: (label, episodes).
pub(crate) fn rollout_tasks(
    data: &TrainingData,
    pool: &[usize],
    prompts: usize,
) -> Vec<(String, Vec<usize>)> {
    let mut by_task: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for &e in pool {
        by_task
            .entry(data.episodes[e].task_index)
            .or_default()
            .push(e);
    }
    by_task
        .into_iter()
        .filter(|(_, eps)| eps.len() >= prompts.max(1))
        .filter_map(|(t, eps)| data.tasks.get(&t).map(|label| (label.clone(), eps)))
        .collect()
}

/// The rollouts of one task split: (task label, prompt episodes, scene number), the same for
/// every row, so that rows are compared on the same scenes and prompts.
pub(crate) fn rollout_plan(
    tasks: &[(String, Vec<usize>)],
    prompts: usize,
    rollouts: usize,
    scene_offset: u64,
    seed: u64,
) -> Vec<(String, Vec<usize>, u64)> {
    if tasks.is_empty() {
        return Vec::new();
    }
    let mut rng = Rng::new(seed ^ scene_offset);
    (0..rollouts)
        .map(|i| {
            let (label, eps) = &tasks[i % tasks.len()];
            let picked = rng
                .choose(eps.len(), prompts.min(eps.len()))
                .into_iter()
                .map(|j| eps[j])
                .collect();
            (label.clone(), picked, scene_offset + i as u64)
        })
        .collect()
}

/// Scene numbers of seen-task and unseen-task rollouts (disjoint).
pub(crate) const SEEN_SCENES: u64 = 0;
pub(crate) const UNSEEN_SCENES: u64 = 500_000;

/// Success of the scripted oracle on the same scenes.
pub(crate) fn oracle_row(
    envs: &dyn Environments,
    seen: &[(String, Vec<usize>, u64)],
    unseen: &[(String, Vec<usize>, u64)],
) -> Result<Row> {
    let rate = |plan: &[(String, Vec<usize>, u64)]| -> Result<Rate> {
        let mut k = 0;
        for (task, _, scene) in plan {
            if envs.oracle(task, *scene)? {
                k += 1;
            }
        }
        Ok(Rate::new(k, plan.len()))
    };
    Ok(Row::new(&rate(seen)?, &rate(unseen)?))
}

/// Rollouts of `plan` for one row; `on_rollout` sees each result.
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate_row(
    policy: &Policy,
    data: &TrainingData,
    variant: Variant,
    plan: &[(String, Vec<usize>, u64)],
    envs: &dyn Environments,
    shape: SequenceShape,
    query_every: usize,
    on_rollout: &mut dyn FnMut(&RolloutResult),
) -> Result<(Rate, usize, usize)> {
    let (mut k, mut env_steps, mut policy_steps) = (0, 0, 0);
    for (task, prompts, scene) in plan {
        let mut env = envs.reset(task, *scene)?;
        let r = rollout(
            policy,
            data,
            variant,
            prompts,
            env.as_mut(),
            shape,
            query_every,
        )?;
        k += usize::from(r.success);
        env_steps += r.env_steps;
        policy_steps += r.policy_steps;
        on_rollout(&r);
    }
    Ok((Rate::new(k, plan.len()), env_steps, policy_steps))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_known_values() {
        let (lo, hi) = wilson(15, 30);
        assert!(
            (lo - 0.3315).abs() < 1e-3 && (hi - 0.6685).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(30, 30);
        assert!(
            (lo - 0.8865).abs() < 1e-3 && (hi - 1.0).abs() < 1e-9,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 30);
        assert!(lo == 0.0 && (hi - 0.1135).abs() < 1e-3);
        assert_eq!(wilson(0, 0), (0.0, 1.0));
    }

    #[test]
    fn ensembling_weighs_older_chunks_more_and_covers_only_their_span() {
        let c0 = vec![[1.0f32; ACTION_DIM]; 4];
        let c1 = vec![[3.0f32; ACTION_DIM]; 4];
        let chunks = vec![(0usize, c0), (2usize, c1)];
        assert_eq!(ensemble(&chunks, 1), [1.0; ACTION_DIM]);
        let w1 = (-ENSEMBLE_DECAY).exp();
        let expect = ((1.0 + 3.0 * w1) / (1.0 + w1)) as f32;
        let got = ensemble(&chunks, 3);
        assert!((got[0] - expect).abs() < 1e-6 && got[0] < 2.0, "{got:?}");
        assert_eq!(ensemble(&chunks, 5), [3.0; ACTION_DIM]);
    }

    #[test]
    fn plans_cycle_tasks_with_prompts_of_the_task_and_distinct_scenes() {
        let tasks = vec![
            ("a".to_string(), vec![0, 1, 2]),
            ("b".to_string(), vec![3, 4]),
        ];
        let p = rollout_plan(&tasks, 1, 5, UNSEEN_SCENES, 3);
        assert_eq!(p.len(), 5);
        for (i, (label, prompts, scene)) in p.iter().enumerate() {
            assert_eq!(label, &tasks[i % 2].0);
            assert!(prompts.iter().all(|e| tasks[i % 2].1.contains(e)));
            assert_eq!(*scene, UNSEEN_SCENES + i as u64);
        }
        assert_eq!(p, rollout_plan(&tasks, 1, 5, UNSEEN_SCENES, 3));
    }
}
