//! `tracekit frames`: chosen third-view frames out to a pointing model, with the index
//! `--import-points` reads back.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use tracekit_annotate::{FrameChoice, FramesOptions, write_frames};
use tracekit_schema::DatasetReader;

/// Arguments of `tracekit frames`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// Output folder (created; must not exist or be empty).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The camera (default: the dataset's first third-view camera).
    #[arg(long, value_name = "NAME")]
    pub camera: Option<String>,
    /// Frames per episode, spread over the episode and the workspace (default 5).
    #[arg(long, value_name = "N", conflicts_with = "every")]
    pub per_episode: Option<usize>,
    /// Every Nth frame of each episode instead.
    #[arg(long, value_name = "N")]
    pub every: Option<usize>,
    /// Episodes, e.g. `0..10,12,20..=25` (default: all).
    #[arg(long, value_name = "LIST")]
    pub episodes: Option<String>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let reader = DatasetReader::open(&args.dataset)
        .with_context(|| format!("opening dataset {}", args.dataset.display()))?;
    let choice = match (args.per_episode, args.every) {
        (_, Some(n)) => FrameChoice::Every(n),
        (Some(n), None) => FrameChoice::PerEpisode(n),
        (None, None) => FrameChoice::PerEpisode(5),
    };
    let episodes = args
        .episodes
        .as_deref()
        .map(|spec| super::episode_list(&args.dataset, spec))
        .transpose()?;
    let total = episodes
        .as_ref()
        .map_or(reader.episodes().len(), |e| e.len());
    let bar = super::progress(total as u64, "frames", args.json);
    let options = FramesOptions::new()
        .camera(args.camera.clone())
        .choice(choice)
        .episodes(episodes);
    let summary = write_frames(&reader, &args.out, &options, &super::Bar(bar.clone()))
        .map_err(super::annotate::hint)
        .with_context(|| {
            format!(
                "writing frames of {} to {}",
                args.dataset.display(),
                args.out.display()
            )
        })?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["elapsed_secs"] = serde_json::json!(secs);
        super::say(serde_json::to_string_pretty(&v)?);
    } else {
        super::say(format!(
            "frames: {} frames of {} episodes (camera `{}`, {:.1} MB) in {:.1} s -> {}",
            summary.frames,
            summary.episodes,
            summary.camera,
            summary.bytes as f64 / 1e6,
            secs,
            summary.out.join(tracekit_annotate::FRAMES_JSONL).display()
        ));
    }
    Ok(ExitCode::SUCCESS)
}
