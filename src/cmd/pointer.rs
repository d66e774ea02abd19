//! `tracekit pointer`: train a gripper pointer for this rig from the dataset's annotated
//! frames (`train`), and measure any pointer with a model card against the dataset's current
//! annotations (`eval`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use tracekit_annotate::{PointerMethod, PointerOptions};
use tracekit_pointer::{Error, ErrorStats, Selection, TrainOptions};
use tracekit_schema::StepProjection;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(clap::Subcommand)]
pub enum Command {
    /// Train a heatmap pointer on the annotated frames and write it as ONNX with its card.
    Train(TrainArgs),
    /// Pixel error of a pointer (any ONNX model with a card) against the current annotations.
    Eval(EvalArgs),
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Dataset directory with annotations (projection, fit or imported points).
    pub dataset: PathBuf,
    /// The ONNX file to write (the training report goes beside it as NAME.report.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Episodes to learn from, e.g. `0..4,7` (default: every annotated episode).
    #[arg(long)]
    pub episodes: Option<String>,
    /// Camera (default: the annotations' camera).
    #[arg(long)]
    pub camera: Option<String>,
    /// Network input size (square, frames are stretched to it); a multiple of 4.
    #[arg(long, default_value_t = 224)]
    pub size: u32,
    /// Optimiser steps.
    #[arg(long, default_value_t = 600)]
    pub steps: usize,
    /// Crops per step.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Peak learning rate (AdamW, warm-up then cosine decay).
    #[arg(long, default_value_t = 3e-3)]
    pub lr: f64,
    /// Last episodes held out for the report's error (0: none).
    #[arg(long, default_value_t = 1)]
    pub holdout: usize,
    /// Seed of initialisation and augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Dataset directory with annotations (the reference points).
    pub dataset: PathBuf,
    /// The pointer (ONNX) to measure.
    #[arg(long)]
    pub model: PathBuf,
    /// Model card (default: MODEL.toml beside it, else the ONNX metadata `tracekit.card`).
    #[arg(long)]
    pub card: Option<PathBuf>,
    /// Episodes to measure on (default: every annotated episode).
    #[arg(long)]
    pub episodes: Option<String>,
    /// Frames per inference batch.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// ONNX Runtime intra-op threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
    }
}

fn episodes(dataset: &Path, list: &Option<String>) -> anyhow::Result<Vec<i64>> {
    Ok(match list {
        Some(l) => super::episode_list(dataset, l)?,
        None => Vec::new(),
    })
}

/// The pointer trainer's error with what to do about it on this command line.
fn hint(error: Error) -> anyhow::Error {
    let hint = match &error {
        Error::NoAnnotations { .. } => {
            "run `tracekit annotate` with --method projection, fit or --import-points first"
        }
        Error::TooFewTrainingFrames { .. } => "hold out fewer episodes with --holdout",
        Error::Crop { crop, .. } => {
            return anyhow::anyhow!("{error}; --size must be at least the crop ({crop})");
        }
        Error::NoSteps => return anyhow::anyhow!("--steps and --batch must be at least 1"),
        _ => return anyhow::Error::new(error),
    };
    // These errors have no source: the hint follows the message, as in other commands.
    anyhow::anyhow!("{error}; {hint}")
}

/// Writes `bytes` to `path` atomically (`tracekit_schema::fsio`).
fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(tracekit_schema::fsio::write_bytes_atomic(path, bytes)?)
}

fn line(what: &str, e: &ErrorStats) -> String {
    format!(
        "{what}: {} frames, median {:.2} px, p95 {:.2} px, max {:.2} px, misses {} ({:.1} %)",
        e.frames,
        e.median_px,
        e.p95_px,
        e.max_px,
        e.misses,
        100.0 * e.miss_rate
    )
}

fn train(args: TrainArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.size.is_multiple_of(4) && (64..=1024).contains(&args.size),
        "--size {} must be a multiple of 4 in 64..1024",
        args.size
    );
    let sel = Selection {
        episodes: episodes(&args.dataset, &args.episodes)?,
        camera: args.camera.clone(),
    };
    // Every check on the dataset (annotations, camera, episodes, enough frames) runs here,
    // before any training.
    let data = tracekit_pointer::load(&args.dataset, &sel, args.size).map_err(hint)?;
    tracing::info!(
        frames = data.samples.len(),
        left_out = data.left_out,
        method = %data.method,
        "pointer training frames"
    );
    let opts = TrainOptions {
        steps: args.steps,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        holdout_episodes: args.holdout,
        ..TrainOptions::default()
    };
    let bar = super::progress(args.steps as u64, "train", args.json);
    let trained = tracekit_pointer::train(&data, &opts, &super::Bar(bar.clone())).map_err(hint)?;
    bar.finish_and_clear();
    let onnx = tracekit_pointer::to_onnx(&trained)?;
    write_atomic(&args.out, &onnx)?;
    // The file must load through ONNX Runtime with its card, as annotate will load it.
    PointerMethod::load(&args.out, &PointerOptions::new().threads(1)).with_context(|| {
        format!(
            "checking the written model {} with ONNX Runtime",
            args.out.display()
        )
    })?;
    let report_path = args.out.with_extension("report.json");
    let mut report = serde_json::to_value(&trained.report)?;
    report["model"] = serde_json::json!(args.out.display().to_string());
    report["model_bytes"] = serde_json::json!(onnx.len());
    write_atomic(
        &report_path,
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    let r = &trained.report;
    if args.json {
        super::say(serde_json::to_string_pretty(&report)?);
    } else {
        super::say(format!(
            "pointer: trained on {} frames of episodes {:?} ({} labels, {} left out), {} steps in {:.1} s; {} ({:.1} kB, {} parameters), report {}",
            r.train_frames,
            r.train_episodes,
            r.label_method,
            r.left_out_frames,
            r.steps,
            r.train_seconds,
            args.out.display(),
            onnx.len() as f64 / 1e3,
            r.parameters,
            report_path.display()
        ));
        super::say(line("  training frames", &r.train));
        match &r.holdout {
            Some(h) => super::say(line(&format!("  held out {:?}", r.holdout_episodes), h)),
            None => super::say("  no episode held out"),
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn eval(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let sel = Selection {
        episodes: episodes(&args.dataset, &args.episodes)?,
        camera: None,
    };
    let (reader, ann, camera) =
        tracekit_pointer::check_camera(&args.dataset, &sel).map_err(hint)?;
    let (labels, left_out) = tracekit_pointer::labels(&ann, &sel.episodes)?;
    anyhow::ensure!(
        !labels.is_empty(),
        "dataset {}: no valid annotated frame to measure against ({left_out} left out)",
        args.dataset.display()
    );
    let mut opts = PointerOptions::new()
        .card(args.card.clone())
        .batch(args.batch);
    if let Some(t) = args.threads {
        opts = opts.threads(t);
    }
    let pointer = PointerMethod::load(&args.model, &opts)
        .with_context(|| format!("loading {}", args.model.display()))?;
    let ci = reader
        .meta()
        .cameras
        .iter()
        .position(|c| c.name == camera)
        .unwrap_or(0);
    let mut eps: Vec<i64> = labels.iter().map(|l| l.0).collect();
    eps.dedup();
    let mut errors = Vec::new();
    let mut misses = 0;
    let started = std::time::Instant::now();
    for e in eps {
        let steps = reader
            .read_steps(e, &StepProjection::cameras(&[&camera]))
            .with_context(|| format!("reading episode {e} of {}", args.dataset.display()))?;
        let mine: Vec<&tracekit_pointer::Label> = labels
            .iter()
            .filter(|l| l.0 == e && l.1 < steps.len())
            .collect();
        let jpegs: Vec<&[u8]> = mine
            .iter()
            .map(|l| steps[l.1].images[ci].bytes.as_slice())
            .collect();
        let found = pointer.point_images(&jpegs)?;
        for (l, d) in mine.iter().zip(found) {
            match d.point_px {
                Some(p) => errors.push((p[0] - f64::from(l.2[0])).hypot(p[1] - f64::from(l.2[1]))),
                None => misses += 1,
            }
        }
    }
    let secs = started.elapsed().as_secs_f64();
    let stats = ErrorStats::from_errors(errors, misses);
    if args.json {
        let mut v = serde_json::to_value(&stats)?;
        v["model"] = serde_json::json!(args.model.display().to_string());
        v["reference"] = serde_json::json!(ann.meta().method);
        v["left_out"] = serde_json::json!(left_out);
        v["seconds"] = serde_json::json!(secs);
        super::say(serde_json::to_string_pretty(&v)?);
    } else {
        super::say(line(
            &format!(
                "pointer eval {} against the {} annotations",
                args.model.display(),
                ann.meta().method
            ),
            &stats,
        ));
    }
    Ok(ExitCode::SUCCESS)
}
