//! `tracekit view`: log selected episodes to Rerun (a file, a running viewer, or a viewer
//! started for the purpose).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use tracekit_viewer::{EpisodeRanges, Output, Selection, ViewOptions};

/// Episodes shown when no `--episodes` is given, so a large dataset opens quickly.
const DEFAULT_LIMIT: usize = 10;

/// File written when neither `--save` nor `--connect` is given and no viewer is installed.
const DEFAULT_FILE: &str = "view.rrd";

/// Arguments of `tracekit view`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// Episodes to show, e.g. `0..20`, `3`, `1,4,9..=12`, `40..`.
    #[arg(long, value_name = "LIST")]
    pub episodes: Option<String>,
    /// Only episodes of this task (its language label, as in tasks.parquet).
    #[arg(long, value_name = "LABEL")]
    pub task: Option<String>,
    /// Only episodes that annotation flagged (low confidence, jumps, points outside the image).
    #[arg(long)]
    pub flagged: bool,
    /// At most this many of the matching episodes (default: 10 without --episodes, else all).
    #[arg(long, value_name = "N")]
    pub limit: Option<usize>,
    /// Cameras whose images are logged, comma-separated (default: all).
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    pub cameras: Option<Vec<String>>,
    /// Write the recordings to this .rrd file (open it with `rerun FILE.rrd`).
    #[arg(long, value_name = "FILE.rrd", conflicts_with = "connect")]
    pub save: Option<PathBuf>,
    /// Stream to a running viewer (default URL: rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = "")]
    pub connect: Option<String>,
    /// The Rerun viewer to start when neither --save nor --connect is given
    /// (default: $TRACEKIT_RERUN, `rerun` on PATH, or .venv/bin/rerun).
    #[arg(long, value_name = "PATH")]
    pub rerun: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut selection = Selection::new().flagged(args.flagged);
    if let Some(spec) = &args.episodes {
        let ranges: EpisodeRanges = spec.parse().context("--episodes")?;
        selection = selection.episodes(ranges);
    }
    if let Some(task) = &args.task {
        selection = selection.task(task.clone());
    }
    match (args.limit, &args.episodes) {
        (Some(limit), _) => selection = selection.limit(limit),
        (None, None) => selection = selection.limit(DEFAULT_LIMIT),
        (None, Some(_)) => {}
    }
    let mut options = ViewOptions::new()
        .selection(selection)
        .flush_timeout(Duration::from_secs(30));
    if let Some(cameras) = &args.cameras {
        options = options.cameras(cameras.clone());
    }

    let (output, fallback) = match (&args.save, &args.connect) {
        (Some(path), _) => (Output::Save(path.clone()), false),
        (None, Some(url)) if url.is_empty() => (
            Output::Connect(tracekit_viewer::default_connect_url()),
            false,
        ),
        (None, Some(url)) => (Output::Connect(url.clone()), false),
        (None, None) => match args.rerun.clone().or_else(find_rerun) {
            Some(exe) => (Output::Spawn(exe), false),
            None => (Output::Save(args.dataset.join(DEFAULT_FILE)), true),
        },
    };

    let selected = tracekit_viewer::select(&args.dataset, &options.selection)
        .map_err(super::hint::viewer_error)
        .with_context(|| format!("selecting episodes of {}", args.dataset.display()))?;
    let bar = super::progress(selected.len() as u64, "view", args.json);
    let summary = tracekit_viewer::view(&args.dataset, &options, &output, &super::Bar(bar.clone()))
        .map_err(super::hint::viewer_error)
        .with_context(|| format!("viewing {}", args.dataset.display()))?;
    bar.finish_and_clear();

    let destination = match &output {
        Output::Save(path) => path.display().to_string(),
        Output::Connect(url) => url.clone(),
        Output::Spawn(exe) => format!("a viewer started from {}", exe.display()),
    };
    if args.json {
        let json = serde_json::json!({
            "episodes": summary.episodes,
            "frames": summary.frames,
            "images": summary.images,
            "image_bytes": summary.image_bytes,
            "traces": summary.traces,
            "rrd_bytes": summary.rrd_bytes,
            "output": destination,
            "elapsed_secs": summary.elapsed_secs,
            "frames_per_sec": summary.frames_per_sec(),
        });
        super::say(json);
    } else {
        let size = summary
            .rrd_bytes
            .map(|b| {
                format!(
                    ", {:.1} MB ({:.2}x the image bytes)",
                    b as f64 / 1e6,
                    b as f64 / summary.image_bytes.max(1) as f64
                )
            })
            .unwrap_or_default();
        super::say(format!(
            "view: {} episodes, {} frames, {} traces -> {destination}{size} in {:.1} s ({:.0} frames/s)",
            summary.episodes.len(),
            summary.frames,
            summary.traces,
            summary.elapsed_secs,
            summary.frames_per_sec()
        ));
    }
    if fallback && let Output::Save(path) = &output {
        super::say(format!(
            "no Rerun viewer found; open the file with: rerun {}  (pip install rerun-sdk==0.36.3)",
            path.display()
        ));
    }
    Ok(ExitCode::SUCCESS)
}

/// The Rerun viewer: `$TRACEKIT_RERUN`, `rerun` on PATH, or a `.venv/bin/rerun` in the current
/// directory or beside the tracekit executable's checkout.
pub(crate) fn find_rerun() -> Option<PathBuf> {
    if let Some(path) = std::env::var_os("TRACEKIT_RERUN") {
        return Some(PathBuf::from(path));
    }
    if let Some(paths) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&paths) {
            let candidate = dir.join("rerun");
            if is_executable(&candidate) {
                return Some(candidate);
            }
        }
    }
    let mut roots: Vec<PathBuf> = std::env::current_dir().into_iter().collect();
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).map(Path::to_path_buf));
    }
    roots
        .into_iter()
        .map(|root| root.join(".venv/bin/rerun"))
        .find(|candidate| is_executable(candidate))
}

fn is_executable(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}
