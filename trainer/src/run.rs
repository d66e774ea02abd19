//! A whole `tracekit train` run: load shards, train each requested variant, evaluate on
//! held-out episodes and unseen tasks, check that the data trains, write metrics,
//! checkpoints and summaries.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::batch::SequencePlan;
use crate::checkpoint::{self, write_atomic};
use crate::closed_loop::{self, ClosedLoopOptions, ClosedLoopRun, Environments, Rate, Row};
use crate::data::{LoadOptions, TrainingData};
use crate::error::OptionsProblem;
use crate::eval::{Errors, evaluate};
use crate::manifest::Split;
use crate::model::Variant;
use crate::train::{StepMetrics, TrainOptions, Trained, train};
use crate::{Error, Result};
use tracekit_schema::Progress;
use tracekit_schema::Rng;

/// The training loss must end below this fraction of the mean predictor's.
pub const TRAIN_LOSS_RATIO: f64 = 0.5;

/// What a run does.
#[derive(Clone, Debug)]
pub struct RunOptions {
    shards: PathBuf,
    out: PathBuf,
    variants: Vec<Variant>,
    train: TrainOptions,
    check: bool,
    frames_per_episode: usize,
    closed_loop: Option<ClosedLoopOptions>,
}

impl RunOptions {
    /// Train `ours` on the shards in `shards`, writing into `out`.
    pub fn new(shards: impl Into<PathBuf>, out: impl Into<PathBuf>) -> Self {
        Self {
            shards: shards.into(),
            out: out.into(),
            variants: vec![Variant::Ours],
            train: TrainOptions::new(),
            check: false,
            frames_per_episode: 64,
            closed_loop: None,
        }
    }
    /// The variants to train and evaluate (`ours-dropout` shares `ours`' training).
    pub fn variants(mut self, v: Vec<Variant>) -> Self {
        self.variants = v;
        self
    }
    /// How each variant is trained.
    pub fn train_options(mut self, t: TrainOptions) -> Self {
        self.train = t;
        self
    }
    /// Fail (`RunSummary::passed` false) unless the three checks hold.
    pub fn check(mut self, yes: bool) -> Self {
        self.check = yes;
        self
    }
    /// Evenly spaced frames of each episode whose images are encoded (at least the steps per
    /// episode; default 64).
    pub fn frames_per_episode(mut self, n: usize) -> Self {
        self.frames_per_episode = n;
        self
    }
    /// Evaluate every row in closed loop too (needs the environments passed to [`run_with`]).
    pub fn closed_loop(mut self, options: Option<ClosedLoopOptions>) -> Self {
        self.closed_loop = options;
        self
    }
}

/// Check 1: the training loss against the training-mean action predictor.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainLossCheck {
    /// Mean action L1 over the last tenth of training steps.
    pub model_action_l1: f64,
    /// The training-mean predictor's action L1 on the same batches.
    pub mean_predictor_action_l1: f64,
    /// `model_action_l1 / mean_predictor_action_l1`.
    pub ratio: f64,
    /// The ratio the check needs to stay below ([`TRAIN_LOSS_RATIO`]).
    pub max_ratio: f64,
    /// The ratio is below `max_ratio`.
    pub passed: bool,
}

/// Check 2: held-out episodes of training tasks.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HeldOutCheck {
    /// Where the held-out episodes come from: `manifest` (the `val` split) or `held out from
    /// train` (the last episode of each training task).
    pub source: String,
    /// The errors on them.
    pub errors: Errors,
    /// The action error beats the training-mean predictor's.
    pub passed: bool,
}

/// Check 3: unseen tasks with a prompt of the right task against one of another task.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct InContextCheck {
    /// Errors with a prompt of the target's own task.
    pub right_prompt: Errors,
    /// Errors on the same targets with a prompt of another task.
    pub wrong_prompt: Errors,
    /// The right prompt gives the lower action error (and trace error, with traces).
    pub passed: bool,
}

/// The three checks of one trained model.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checks {
    /// The variant the checks evaluate the model as.
    pub variant: Variant,
    /// Check 1.
    pub train_loss: TrainLossCheck,
    /// Check 2.
    pub held_out: HeldOutCheck,
    /// Check 3.
    pub in_context: InContextCheck,
    /// All three passed.
    pub passed: bool,
}

/// One trained model.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModelSummary {
    /// The variant whose training made it.
    pub trained_as: Variant,
    /// Scalar parameters.
    pub params: usize,
    /// Optimiser steps.
    pub steps: usize,
    /// Seconds of training.
    pub train_secs: f64,
    /// Optimiser steps per second.
    pub steps_per_sec: f64,
    /// The loss of the last step (NaN without steps).
    pub final_loss: f64,
    /// Its `model.safetensors`.
    pub checkpoint: PathBuf,
    /// Its `metrics.jsonl`.
    pub metrics: PathBuf,
    /// Offline errors on unseen tasks with right-task prompts, per variant it serves.
    pub unseen: BTreeMap<String, Errors>,
    /// Its checks (computed also when they were not asked for).
    pub checks: Checks,
}

/// The result of a run (`summary.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    /// The shard directory.
    pub shards: PathBuf,
    /// The output directory.
    pub out: PathBuf,
    /// The training options as given (the variant of each model is in `models`).
    pub options: TrainOptions,
    /// Training episodes.
    pub train_episodes: usize,
    /// Held-out episodes of training tasks.
    pub held_out_episodes: usize,
    /// Episodes of unseen tasks.
    pub unseen_episodes: usize,
    /// Tasks of the training episodes.
    pub train_tasks: usize,
    /// Unseen tasks.
    pub unseen_tasks: usize,
    /// Seconds to load the shards and encode their images.
    pub load_secs: f64,
    /// Seconds of the whole run.
    pub total_secs: f64,
    /// Every trained model.
    pub models: Vec<ModelSummary>,
    /// Variant name -> offline errors on unseen tasks (the paper's comparison).
    pub comparison: BTreeMap<String, Errors>,
    /// Variant name (and `oracle`, the scripted demonstrations) -> closed-loop success on
    /// seen and unseen tasks (empty without closed-loop evaluation).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub closed_loop: BTreeMap<String, Row>,
    /// How the closed-loop table was made and what it cost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_loop_run: Option<ClosedLoopRun>,
    /// Whether the checks were asked for.
    pub checked: bool,
    /// All checks passed (always true when they were not asked for).
    pub passed: bool,
}

/// Episodes for training, held-out validation and unseen-task evaluation.
pub(crate) struct Pools {
    pub train: Vec<usize>,
    pub held_out: Vec<usize>,
    pub unseen: Vec<usize>,
    /// "manifest" (the `val` split) or "held out from train" (one episode per task).
    pub held_out_source: String,
}

fn group_by_task(data: &TrainingData, pool: &[usize]) -> BTreeMap<i64, Vec<usize>> {
    let mut m: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for &e in pool {
        m.entry(data.episodes[e].task_index).or_default().push(e);
    }
    m
}

/// Pools of the manifest's splits. Without a `val` split, the last episode of every training
/// task that keeps enough episodes for sequences is held out instead.
pub(crate) fn pools(data: &TrainingData, prompts: usize) -> Pools {
    let mut train = data.episodes_of(Split::Train);
    let mut held_out = data.episodes_of(Split::Val);
    let unseen = data.episodes_of(Split::Unseen);
    let mut source = "manifest".to_string();
    if held_out.is_empty() {
        source = "held out from train".into();
        for eps in group_by_task(data, &train).values() {
            if eps.len() >= prompts + 2
                && let Some(&last) = eps.last()
            {
                held_out.push(last);
            }
        }
        train.retain(|e| !held_out.contains(e));
    }
    Pools {
        train,
        held_out,
        unseen,
        held_out_source: source,
    }
}

/// The rollouts every closed-loop row runs.
struct ClosedLoopSetup<'a> {
    envs: &'a dyn Environments,
    options: ClosedLoopOptions,
    seen: Vec<(String, Vec<usize>, u64)>,
    unseen: Vec<(String, Vec<usize>, u64)>,
    seen_tasks: usize,
    unseen_tasks: usize,
    query_every: usize,
}

impl<'a> ClosedLoopSetup<'a> {
    fn new(
        data: &TrainingData,
        pools: &Pools,
        options: &RunOptions,
        cl: &ClosedLoopOptions,
        envs: &'a dyn Environments,
    ) -> Result<Self> {
        let prompts = options.train.prompts;
        let seen_tasks = closed_loop::rollout_tasks(data, &pools.train, prompts);
        let unseen_tasks = closed_loop::rollout_tasks(data, &pools.unseen, prompts);
        if seen_tasks.is_empty() || unseen_tasks.is_empty() {
            return Err(Error::NoClosedLoopTasks {
                prompts,
                seen: seen_tasks.len(),
                unseen: unseen_tasks.len(),
            });
        }
        if cl.rollouts == 0 {
            return Err(Error::Options(OptionsProblem::NoRollouts));
        }
        let query_every = cl.query_every.unwrap_or_else(|| {
            closed_loop::training_query_spacing(data, &pools.train, options.train.target_stride)
        });
        Ok(Self {
            envs,
            options: cl.clone(),
            seen: closed_loop::rollout_plan(
                &seen_tasks,
                prompts,
                cl.rollouts,
                closed_loop::SEEN_SCENES,
                cl.seed,
            ),
            unseen: closed_loop::rollout_plan(
                &unseen_tasks,
                prompts,
                cl.rollouts,
                closed_loop::UNSEEN_SCENES,
                cl.seed,
            ),
            seen_tasks: seen_tasks.len(),
            unseen_tasks: unseen_tasks.len(),
            query_every,
        })
    }
}

/// Window starts that tile an episode's cached frames.
fn windows(data: &TrainingData, episode: usize, steps: usize, stride: usize) -> Vec<usize> {
    let m = data.episodes[episode].feature_frames.len();
    let span = (steps.max(1) - 1) * stride.max(1) + 1;
    let mut starts: Vec<usize> = (0..m.div_ceil(span))
        .map(|w| (w * span).min(m.saturating_sub(span)))
        .collect();
    starts.dedup();
    starts
}

/// Held-out targets with prompts from the training episodes of the same task.
pub(crate) fn held_out_plans(
    data: &TrainingData,
    pools: &Pools,
    prompts: usize,
    (steps, stride): (usize, usize),
    seed: u64,
) -> Vec<SequencePlan> {
    let by_task = group_by_task(data, &pools.train);
    let mut rng = Rng::new(seed);
    let mut plans = Vec::new();
    for &target in &pools.held_out {
        if let Some(eps) = by_task.get(&data.episodes[target].task_index)
            && eps.len() >= prompts
        {
            let prompts: Vec<usize> = rng
                .choose(eps.len(), prompts)
                .into_iter()
                .map(|i| eps[i])
                .collect();
            for start in windows(data, target, steps, stride) {
                plans.push(SequencePlan {
                    prompts: prompts.clone(),
                    target,
                    target_start: Some(start),
                });
            }
        }
    }
    plans
}

/// Unseen-task targets, each with a prompt of its own task (`right`) and the same target with
/// a prompt of another task (`wrong`; another unseen task when there is one).
pub(crate) fn unseen_plans(
    data: &TrainingData,
    pools: &Pools,
    prompts: usize,
    (steps, stride): (usize, usize),
    seed: u64,
) -> (Vec<SequencePlan>, Vec<SequencePlan>) {
    let unseen = group_by_task(data, &pools.unseen);
    let seen = group_by_task(data, &pools.train);
    let mut rng = Rng::new(seed);
    let tasks: Vec<i64> = unseen.keys().copied().collect();
    let (mut right, mut wrong) = (Vec::new(), Vec::new());
    for (ti, task) in tasks.iter().enumerate() {
        let eps = &unseen[task];
        if eps.len() < prompts + 1 {
            continue;
        }
        // Another task's episodes: the next unseen task, else a seen task.
        let other = (1..tasks.len())
            .map(|d| &unseen[&tasks[(ti + d) % tasks.len()]])
            .find(|o| o.len() >= prompts)
            .or_else(|| seen.values().find(|o| o.len() >= prompts));
        let Some(other) = other else { continue };
        for (i, &target) in eps.iter().enumerate() {
            let others: Vec<usize> = eps
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, &e)| e)
                .collect();
            let p: Vec<usize> = rng
                .choose(others.len(), prompts)
                .into_iter()
                .map(|j| others[j])
                .collect();
            let q: Vec<usize> = rng
                .choose(other.len(), prompts)
                .into_iter()
                .map(|j| other[j])
                .collect();
            for start in windows(data, target, steps, stride) {
                right.push(SequencePlan {
                    prompts: p.clone(),
                    target,
                    target_start: Some(start),
                });
                wrong.push(SequencePlan {
                    prompts: q.clone(),
                    target,
                    target_start: Some(start),
                });
            }
        }
    }
    (right, wrong)
}

fn train_loss_check(metrics: &[StepMetrics]) -> TrainLossCheck {
    let tail = (metrics.len() / 10).max(1).min(metrics.len());
    let last = &metrics[metrics.len() - tail..];
    let n = last.len().max(1) as f64;
    let model = last.iter().map(|m| f64::from(m.action_l1)).sum::<f64>() / n;
    let mean = last
        .iter()
        .map(|m| f64::from(m.mean_action_l1))
        .sum::<f64>()
        / n;
    let ratio = if mean > 0.0 {
        model / mean
    } else {
        f64::INFINITY
    };
    TrainLossCheck {
        model_action_l1: model,
        mean_predictor_action_l1: mean,
        ratio,
        max_ratio: TRAIN_LOSS_RATIO,
        passed: !metrics.is_empty() && ratio < TRAIN_LOSS_RATIO,
    }
}

fn in_context_passed(right: &Errors, wrong: &Errors) -> bool {
    let action = right.action_l1 < wrong.action_l1;
    let trace = match (right.trace_l1, wrong.trace_l1) {
        (Some(r), Some(w)) => r < w,
        _ => true,
    };
    right.sequences > 0 && action && trace
}

fn write_metrics(path: &Path, metrics: &[StepMetrics]) -> Result<()> {
    let mut text = String::new();
    for m in metrics {
        let line = serde_json::to_string(m).map_err(|source| Error::Json {
            path: path.to_path_buf(),
            source,
        })?;
        text.push_str(&line);
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())
}

/// The trainer's JSON files have no trailing newline (as they always had).
fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    Ok(tracekit_schema::fsio::save_json_without_newline(
        path, value,
    )?)
}

/// Which models to train for the requested variants.
fn trained_variants(requested: &[Variant]) -> Vec<Variant> {
    let mut out: Vec<Variant> = Vec::new();
    for v in requested {
        let t = v.training();
        if !out.contains(&t) {
            out.push(t);
        }
    }
    out
}

/// Run. `progress` counts training steps (of every trained model); see [`run_with`].
pub fn run(options: &RunOptions, progress: &dyn Progress) -> Result<RunSummary> {
    run_with(options, None, progress)
}

/// Run, with `envs` for the closed-loop evaluation when the options ask for it. `progress`
/// counts training steps of every trained model and then closed-loop rollouts of every row
/// (the oracle's not included); its message is the variant and its loss every 10 steps, then
/// each rollout's outcome.
pub fn run_with(
    options: &RunOptions,
    envs: Option<&dyn Environments>,
    progress: &dyn Progress,
) -> Result<RunSummary> {
    let start = Instant::now();
    let data = LoadOptions::new()
        .frames_per_episode(
            options
                .frames_per_episode
                .max(options.train.steps_per_episode),
        )
        .load(&options.shards)?;
    let load_secs = start.elapsed().as_secs_f64();
    let prompts = options.train.prompts;
    let pools = pools(&data, prompts);
    let window = (options.train.steps_per_episode, options.train.target_stride);
    let held = held_out_plans(&data, &pools, prompts, window, options.train.seed ^ 0xe7a1);
    let (right, wrong) = unseen_plans(&data, &pools, prompts, window, options.train.seed ^ 0x0115);
    if options.check {
        if held.is_empty() {
            return Err(Error::NoHeldOut { prompts });
        }
        if right.is_empty() {
            return Err(Error::NoUnseenTask {
                needed: prompts + 1,
            });
        }
    }
    let closed = match (&options.closed_loop, envs) {
        (Some(cl), Some(envs)) => Some(ClosedLoopSetup::new(&data, &pools, options, cl, envs)?),
        (Some(_), None) => {
            return Err(Error::Options(OptionsProblem::NoEnvironments));
        }
        _ => None,
    };
    let mut closed_rows: BTreeMap<String, Row> = BTreeMap::new();
    let mut closed_cost = (0usize, 0usize, 0f64);
    if let Some(c) = &closed {
        closed_rows.insert(
            "oracle".into(),
            closed_loop::oracle_row(c.envs, &c.seen, &c.unseen)?,
        );
    }
    std::fs::create_dir_all(&options.out).map_err(|e| Error::io(&options.out, e))?;
    // The closed-loop rows so far, rewritten as each row finishes, so a stopped run keeps
    // the rows it measured.
    let rows_path = options.out.join("closed_loop.json");
    if closed.is_some() {
        write_json(&rows_path, &closed_rows)?;
    }
    let trained_list = trained_variants(&options.variants);
    let rollouts = match (&options.closed_loop, &closed) {
        (Some(cl), Some(_)) => 2 * cl.rollouts * options.variants.len(),
        _ => 0,
    };
    progress.start(
        (options.train.steps * trained_list.len() + rollouts) as u64,
        0,
    );
    let several = trained_list.len() > 1;
    let mut models = Vec::new();
    let mut comparison = BTreeMap::new();
    let shape = options.train.shape();
    for &tv in &trained_list {
        let opts = options.train.clone().variant(tv);
        let trained: Trained = train(&data, &pools.train, &opts, &mut |m| {
            progress.advance(1);
            if m.step % 10 == 0 {
                progress.message(&format!("{tv} {:.3}", m.loss));
            }
        })?;
        let dir = if several {
            options.out.join(tv.name())
        } else {
            options.out.clone()
        };
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let metrics_path = dir.join("metrics.jsonl");
        write_metrics(&metrics_path, &trained.metrics)?;
        let ckpt = dir.join("model.safetensors");
        checkpoint::save(&trained.policy, tv, opts.steps, &ckpt)?;
        // The variant the checks are about: the one asked for among those this model serves.
        let primary = options
            .variants
            .iter()
            .copied()
            .find(|v| v.training() == tv)
            .unwrap_or(tv);
        let mut unseen = BTreeMap::new();
        for v in tv.evaluated_as() {
            let e = evaluate(&trained.policy, &data, &right, v, shape)?;
            comparison.insert(v.name().to_string(), e.clone());
            unseen.insert(v.name().to_string(), e);
        }
        if let Some(c) = &closed {
            for v in tv.evaluated_as() {
                if !options.variants.contains(&v) {
                    continue;
                }
                let t0 = Instant::now();
                let mut rates = Vec::new();
                for plan in [&c.seen, &c.unseen] {
                    let (rate, env_steps, policy_steps): (Rate, usize, usize) =
                        closed_loop::evaluate_row(
                            &trained.policy,
                            &data,
                            v,
                            plan,
                            c.envs,
                            shape,
                            c.query_every,
                            &mut |r| {
                                progress.advance(1);
                                progress.message(&format!(
                                    "{v} rollout: {} in {} steps",
                                    if r.success { "success" } else { "failure" },
                                    r.env_steps
                                ));
                            },
                        )?;
                    closed_cost.0 += env_steps;
                    closed_cost.1 += policy_steps;
                    rates.push(rate);
                }
                closed_cost.2 += t0.elapsed().as_secs_f64();
                closed_rows.insert(v.name().to_string(), Row::new(&rates[0], &rates[1]));
                write_json(&rows_path, &closed_rows)?;
            }
        }
        let train_loss = train_loss_check(&trained.metrics);
        let held_errors = evaluate(&trained.policy, &data, &held, primary, shape)?;
        let held_out = HeldOutCheck {
            source: pools.held_out_source.clone(),
            passed: held_errors.sequences > 0 && held_errors.action_l1 < held_errors.mean_action_l1,
            errors: held_errors,
        };
        let right_errors = unseen.get(primary.name()).cloned().unwrap_or_default();
        let wrong_errors = evaluate(&trained.policy, &data, &wrong, primary, shape)?;
        let in_context = InContextCheck {
            passed: in_context_passed(&right_errors, &wrong_errors),
            right_prompt: right_errors,
            wrong_prompt: wrong_errors,
        };
        let checks = Checks {
            variant: primary,
            passed: train_loss.passed && held_out.passed && in_context.passed,
            train_loss,
            held_out,
            in_context,
        };
        let steps = trained.metrics.len();
        let model = ModelSummary {
            trained_as: tv,
            params: trained.policy.params().count(),
            steps,
            train_secs: trained.train_secs,
            steps_per_sec: steps as f64 / trained.train_secs.max(1e-9),
            final_loss: trained
                .metrics
                .last()
                .map_or(f64::NAN, |m| f64::from(m.loss)),
            checkpoint: ckpt,
            metrics: metrics_path,
            unseen,
            checks,
        };
        if several {
            write_json(&dir.join("summary.json"), &model)?;
        }
        models.push(model);
    }
    let count_tasks = |pool: &[usize]| group_by_task(&data, pool).len();
    let passed = !options.check || models.iter().all(|m| m.checks.passed);
    let summary = RunSummary {
        shards: options.shards.clone(),
        out: options.out.clone(),
        options: options.train.clone(),
        train_episodes: pools.train.len(),
        held_out_episodes: pools.held_out.len(),
        unseen_episodes: pools.unseen.len(),
        train_tasks: count_tasks(&pools.train),
        unseen_tasks: count_tasks(&pools.unseen),
        load_secs,
        total_secs: start.elapsed().as_secs_f64(),
        models,
        comparison,
        closed_loop: closed_rows,
        closed_loop_run: closed.as_ref().map(|c| ClosedLoopRun {
            options: c.options.clone(),
            seen_tasks: c.seen_tasks,
            unseen_tasks: c.unseen_tasks,
            query_every: c.query_every,
            env_steps: closed_cost.0,
            policy_steps: closed_cost.1,
            secs: closed_cost.2,
            env_steps_per_sec: closed_cost.0 as f64 / closed_cost.2.max(1e-9),
        }),
        checked: options.check,
        passed,
    };
    write_json(&options.out.join("summary.json"), &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture;

    #[test]
    #[allow(clippy::print_stderr)]
    fn check_passes_on_a_fixture_export_and_writes_outputs() {
        let dir = tempfile::tempdir().unwrap();
        fixture::shards(dir.path());
        let out = dir.path().join("runs/ours");
        let options = RunOptions::new(dir.path(), &out)
            .train_options(TrainOptions::new().steps(200))
            .check(true);
        let summary = run(&options, &()).unwrap();
        eprintln!("{}", serde_json::to_string_pretty(&summary).unwrap());
        assert!(summary.passed);
        assert!(out.join("metrics.jsonl").is_file());
        assert!(out.join("summary.json").is_file());
        let lines = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
        assert_eq!(lines.lines().count(), 200);
        let (policy, variant) = checkpoint::load(&out.join("model.safetensors")).unwrap();
        assert_eq!(variant, Variant::Ours);
        assert_eq!(policy.params().count(), summary.models[0].params);
        assert!(summary.comparison.contains_key("ours-dropout"));
    }
}
