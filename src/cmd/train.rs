//! `tracekit train`: train the bundled ICLR-style policy on exported shards, evaluate it, and
//! with `--check` fail unless the data demonstrably trains.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
mod robosuite;
use tracekit_synth::{ROLLOUT_SCENE_BASE, TabletopEnv};
use tracekit_synth::{ScenesFile, Task};
use tracekit_trainer::{
    ClosedLoopOptions, Environment, Environments, Error, Observation, OptionsProblem, Outcome, Row,
    RunOptions, TrainOptions, Variant,
};

/// Arguments of `tracekit train`.
#[derive(clap::Args)]
pub struct Args {
    /// Shard directory written by `tracekit export` (manifest.json, stats.json, <split>/shard-*.parquet).
    pub shards: PathBuf,
    /// Model variant: ours, ours-dropout, to, to-dropout, icrt, or all (trains ours, to and
    /// icrt and evaluates the five rows).
    #[arg(long, default_value = "ours")]
    pub variant: String,
    /// Optimiser steps.
    #[arg(long, default_value_t = 300)]
    pub steps: usize,
    /// Prompt episodes before the target in every sequence.
    #[arg(long, default_value_t = 1)]
    pub prompts: usize,
    /// Sequences per optimiser step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Steps taken from each episode of a sequence (longer episodes are subsampled).
    #[arg(long, default_value_t = 12)]
    pub steps_per_episode: usize,
    /// Peak learning rate (AdamW, warm-up then cosine decay).
    #[arg(long, default_value_t = 2e-3)]
    pub lr: f64,
    /// Seed of initialisation, sequence sampling and masking.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Cached frames between consecutive steps of a target window.
    #[arg(long, default_value_t = 2)]
    pub target_stride: usize,
    /// Width of the transformer.
    #[arg(long, default_value_t = 64)]
    pub d_model: usize,
    /// Transformer layers.
    #[arg(long, default_value_t = 3)]
    pub layers: usize,
    /// Probability of dropping an image-patch token in training sequences (regularises small
    /// datasets).
    #[arg(long, default_value_t = 0.0)]
    pub patch_dropout: f64,
    /// Output directory (default: SHARDS/runs/<variant>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Fail unless the training loss beats the mean predictor, held-out error beats it, and
    /// unseen tasks are predicted better with a prompt of the right task than of another.
    #[arg(long)]
    pub check: bool,
    /// Also evaluate every row in closed loop in the simulator of these recordings: the
    /// synthetic tabletop of a `tracekit synth` output (scenes.json), or robosuite for a
    /// `scripts/sim/record.py` output (sim.json).
    #[arg(long, value_name = "RECORDINGS")]
    pub closed_loop: Option<PathBuf>,
    /// Closed-loop rollouts per row on seen and on unseen tasks.
    #[arg(long, default_value_t = 30)]
    pub rollouts: usize,
    /// Environment steps before a closed-loop episode counts as failed (default: 1.5 times
    /// the longest recorded episode; robosuite: sim.json's `max_steps`).
    #[arg(long)]
    pub step_budget: Option<usize>,
    /// Environment steps per policy step in closed loop (default: the training spacing of
    /// target steps).
    #[arg(long)]
    pub query_every: Option<usize>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The synthetic tabletop of a set of recordings as the trainer's environments.
struct Tabletop {
    scenes: ScenesFile,
    budget: usize,
}

struct TabletopEpisode(TabletopEnv);

fn env_error(e: tracekit_synth::Error) -> tracekit_trainer::Error {
    tracekit_trainer::Error::Environment(Box::new(e))
}

impl Tabletop {
    fn load(recordings: &std::path::Path, budget: Option<usize>) -> anyhow::Result<Self> {
        let path = recordings.join("scenes.json");
        let scenes = ScenesFile::load(&path).with_context(|| {
            format!(
                "reading the scenes for --closed-loop (a `tracekit synth` output) from {}",
                path.display()
            )
        })?;
        let longest = scenes
            .episodes
            .values()
            .map(|e| e.frames)
            .max()
            .unwrap_or(0);
        let budget = budget.unwrap_or(longest * 3 / 2);
        anyhow::ensure!(
            budget > 0,
            "{}: no recorded episode to size the step budget by; pass --step-budget",
            path.display()
        );
        Ok(Self { scenes, budget })
    }

    fn reset_env(&self, task: &str, scene: u64) -> tracekit_trainer::Result<TabletopEnv> {
        let task = Task::parse(task).map_err(env_error)?;
        TabletopEnv::reset(&self.scenes, &task, ROLLOUT_SCENE_BASE + scene, self.budget)
            .map_err(env_error)
    }
}

impl Environments for Tabletop {
    fn reset(&self, task: &str, scene: u64) -> tracekit_trainer::Result<Box<dyn Environment>> {
        Ok(Box::new(TabletopEpisode(self.reset_env(task, scene)?)))
    }
    fn oracle(&self, task: &str, scene: u64) -> tracekit_trainer::Result<bool> {
        self.reset_env(task, scene)?.run_oracle().map_err(env_error)
    }
}

impl Environment for TabletopEpisode {
    fn observe(&mut self) -> tracekit_trainer::Result<Observation> {
        let image = |(rgb, cam): (Vec<u8>, tracekit_schema::Camera)| {
            image::RgbImage::from_raw(cam.width, cam.height, rgb).ok_or_else(|| {
                tracekit_trainer::Error::Environment("a rendered image has the wrong size".into())
            })
        };
        let (third, wrist) = self.0.render();
        Ok(Observation {
            third_view: image(third)?,
            wrist: image(wrist)?,
            state: self.0.state(),
        })
    }
    fn step(&mut self, action: &[f32; 7]) -> tracekit_trainer::Result<Outcome> {
        let out = self.0.step(&action.map(f64::from)).map_err(env_error)?;
        Ok(Outcome {
            done: out.done,
            success: out.success,
        })
    }
}

/// The closed-loop table, Table I style.
fn table_lines(rows: &std::collections::BTreeMap<String, Row>) -> Vec<String> {
    let mut lines = vec![format!(
        "{:<14} {:>24} {:>24} {:>9}",
        "closed loop", "seen tasks", "unseen tasks", "rollouts"
    )];
    let order = std::iter::once("oracle").chain(Variant::ALL.iter().map(|v| v.name()));
    for name in order {
        if let Some(r) = rows.get(name) {
            let cell = |rate: f64, k: usize, i: [f64; 2]| {
                format!(
                    "{:>5.1}% ({k:>2}) [{:>3.0}-{:>3.0}%]",
                    100.0 * rate,
                    100.0 * i[0],
                    100.0 * i[1]
                )
            };
            lines.push(format!(
                "{:<14} {:>24} {:>24} {:>9}",
                name,
                cell(r.seen, r.seen_successes, r.seen_interval),
                cell(r.unseen, r.unseen_successes, r.unseen_interval),
                r.rollouts
            ));
        }
    }
    lines
}

/// The trainer's error with what to do about it on this command line.
fn hint(error: Error) -> anyhow::Error {
    let hint = match &error {
        Error::NoTraces { .. } => "annotate the dataset and export again",
        Error::NoHeldOut { .. } => {
            "split with a validation hold-out (`tracekit split --val-episodes`) or record more episodes per task"
        }
        Error::Options(OptionsProblem::NoRollouts) => {
            return anyhow::anyhow!("--rollouts must be at least 1");
        }
        _ => return anyhow::Error::new(error),
    };
    // These errors have no source: the hint follows the message, as in other commands.
    anyhow::anyhow!("{error}; {hint}")
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.3}"))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let variants = if args.variant == "all" {
        Variant::ALL.to_vec()
    } else {
        vec![Variant::parse(&args.variant).with_context(|| {
            format!(
                "unknown variant `{}` (expected ours, ours-dropout, to, to-dropout, icrt or all)",
                args.variant
            )
        })?]
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.shards.join("runs").join(&args.variant));
    let train = TrainOptions::new()
        .steps(args.steps)
        .prompts(args.prompts)
        .batch(args.batch)
        .steps_per_episode(args.steps_per_episode)
        .learning_rate(args.lr)
        .seed(args.seed)
        .d_model(args.d_model)
        .layers(args.layers)
        .patch_dropout(args.patch_dropout)
        .target_stride(args.target_stride);
    let simulator: Option<Box<dyn Environments>> = match args.closed_loop.as_deref() {
        Some(rec) if robosuite::is_sim_recordings(rec) => Some(Box::new(
            robosuite::Robosuite::start(rec, args.step_budget)?,
        )),
        Some(rec) => Some(Box::new(Tabletop::load(rec, args.step_budget)?)),
        None => None,
    };
    let options = RunOptions::new(&args.shards, &out)
        .variants(variants.clone())
        .train_options(train)
        .check(args.check)
        .closed_loop(simulator.as_ref().map(|_| ClosedLoopOptions {
            rollouts: args.rollouts,
            query_every: args.query_every,
            seed: args.seed,
        }));
    let bar = super::progress(0, "train", args.json);
    let envs = simulator.as_deref();
    let summary = tracekit_trainer::run_with(&options, envs, &super::Bar(bar.clone()))
        .map_err(hint)
        .with_context(|| format!("training on {}", args.shards.display()))?;
    bar.finish_and_clear();
    if args.json {
        super::say(serde_json::to_string_pretty(&summary)?);
    } else {
        for m in &summary.models {
            let c = &m.checks;
            super::say(format!(
                "{}: {} steps in {:.1} s ({:.1} steps/s), loss {:.3}; train action L1 {:.3} vs mean {:.3} (ratio {:.2}); held-out ({}) {:.3} vs mean {:.3}; unseen right/wrong prompt: action {:.3}/{:.3}, trace {}/{}",
                m.trained_as,
                m.steps,
                m.train_secs,
                m.steps_per_sec,
                m.final_loss,
                c.train_loss.model_action_l1,
                c.train_loss.mean_predictor_action_l1,
                c.train_loss.ratio,
                c.held_out.source,
                c.held_out.errors.action_l1,
                c.held_out.errors.mean_action_l1,
                c.in_context.right_prompt.action_l1,
                c.in_context.wrong_prompt.action_l1,
                fmt_opt(c.in_context.right_prompt.trace_l1),
                fmt_opt(c.in_context.wrong_prompt.trace_l1),
            ));
        }
        for (variant, e) in &summary.comparison {
            super::say(format!(
                "unseen tasks, {variant}: action L1 {:.3} (mean predictor {:.3}), trace L1 {} ({} px)",
                e.action_l1,
                e.mean_action_l1,
                fmt_opt(e.trace_l1),
                fmt_opt(e.trace_l1_px),
            ));
        }
        if let Some(run) = &summary.closed_loop_run {
            for line in table_lines(&summary.closed_loop) {
                super::say(line);
            }
            super::say(format!(
                "closed loop: {} seen and {} unseen tasks, {} environment steps ({} policy steps, one every {}) in {:.1} s ({:.0} steps/s)",
                run.seen_tasks,
                run.unseen_tasks,
                run.env_steps,
                run.policy_steps,
                run.query_every,
                run.secs,
                run.env_steps_per_sec
            ));
        }
        super::say(format!(
            "wrote {} in {:.1} s{}",
            summary.out.display(),
            summary.total_secs,
            if summary.checked {
                if summary.passed {
                    "; checks passed"
                } else {
                    "; CHECKS FAILED"
                }
            } else {
                ""
            }
        ));
    }
    if summary.passed {
        Ok(ExitCode::SUCCESS)
    } else {
        #[allow(clippy::print_stderr)]
        {
            eprintln!(
                "error: the data did not pass the training checks (see {})",
                summary.out.join("summary.json").display()
            );
        }
        Ok(ExitCode::FAILURE)
    }
}
