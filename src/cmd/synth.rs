//! `tracekit synth`: synthetic teleop recordings with known calibration and ground truth.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tracekit_synth::{Format, SynthOptions, Task};

/// Arguments of `tracekit synth`.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory (created; must not hold recordings already).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of episodes.
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// Seed: the same seed gives byte-identical files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera frame rate (Hz).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Fraction of failed demonstrations (missed grasp or poke), flagged "failure".
    #[arg(long, default_value_t = 0.0)]
    pub fail_rate: f64,
    /// Number of distinct tasks drawn from the catalogue.
    #[arg(long, default_value_t = 6)]
    pub tasks: usize,
    /// A task to demonstrate ("poke the X" or "put the X in the Y"); repeat for several.
    /// Overrides --tasks.
    #[arg(long = "task")]
    pub task: Vec<String>,
    /// Recording format.
    #[arg(long, value_enum, default_value_t = FormatArg::Mcap)]
    pub format: FormatArg,
    /// Most pauses per episode (each of zero motion, removed by the no-op filter).
    #[arg(long, default_value_t = 3)]
    pub max_pauses: usize,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `--format`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FormatArg {
    /// ROS 2 MCAP (CDR), one file per episode.
    Mcap,
    /// ROS 1 bag, one file per episode.
    Ros1,
    /// LIBERO-layout HDF5, one file per task.
    Libero,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, got {s:?}"))?;
    let w = w
        .trim()
        .parse()
        .map_err(|_| format!("bad width in {s:?}"))?;
    let h = h
        .trim()
        .parse()
        .map_err(|_| format!("bad height in {s:?}"))?;
    Ok((w, h))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let tasks = args
        .task
        .iter()
        .map(|t| Task::parse(t))
        .collect::<Result<Vec<_>, _>>()?;
    let format = match args.format {
        FormatArg::Mcap => Format::Mcap,
        FormatArg::Ros1 => Format::Ros1,
        FormatArg::Libero => {
            anyhow::bail!("--format libero is not available yet: use mcap or ros1")
        }
    };
    let options = SynthOptions::new()
        .episodes(args.episodes)
        .seed(args.seed)
        .fps(args.fps)
        .size(args.size.0, args.size.1)
        .fail_rate(args.fail_rate)
        .n_tasks(args.tasks)
        .tasks(tasks)
        .format(format)
        .max_pauses(args.max_pauses);
    let bar = super::progress(args.episodes as u64, "synth", args.json);
    let started = std::time::Instant::now();
    let summary = tracekit_synth::generate(&args.out, &options, &|n| bar.set_position(n as u64))
        .with_context(|| format!("synthesising recordings into {}", args.out.display()))?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["seconds"] = serde_json::json!(secs);
        super::say(serde_json::to_string_pretty(&v)?);
    } else {
        super::say(format!(
            "synth: {} episodes ({} tasks, {} failed), {} frames, {} pause steps, {:.1} MB in {} ({:.1} s, {:.0} frames/s)",
            summary.episodes,
            summary.tasks.len(),
            summary.failures,
            summary.frames,
            summary.pause_frames,
            summary.bytes as f64 / 1e6,
            args.out.display(),
            secs,
            summary.frames as f64 / secs.max(1e-9),
        ));
    }
    Ok(ExitCode::SUCCESS)
}
