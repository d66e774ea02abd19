//! `tracekit train`: train the bundled ICLR-style policy on exported shards, evaluate it, and
//! with `--check` fail unless the data demonstrably trains.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tracekit_trainer::{RunOptions, TrainOptions, Variant};

/// Arguments of `tracekit train`.
#[derive(clap::Args)]
pub struct Args {
    /// Shard directory written by `tracekit export` (manifest.json, stats.json, <split>/shard-*.parquet).
    pub shards: PathBuf,
    /// Model variant: ours, ours-dropout, to, icrt, or all (trains ours, to and icrt and
    /// evaluates the four).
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
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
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
                "unknown variant `{}` (expected ours, ours-dropout, to, icrt or all)",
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
    let options = RunOptions::new(&args.shards, &out)
        .variants(variants.clone())
        .train_options(train)
        .check(args.check);
    let trained = variants
        .iter()
        .map(|v| v.training())
        .fold(Vec::new(), |mut acc, v| {
            if !acc.contains(&v) {
                acc.push(v);
            }
            acc
        })
        .len();
    let bar = super::progress((args.steps * trained) as u64, "train", args.json);
    let summary = tracekit_trainer::run(&options, &mut |variant, m| {
        bar.inc(1);
        if m.step % 10 == 0 {
            bar.set_message(format!("{variant} {:.3}", m.loss));
        }
    })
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
