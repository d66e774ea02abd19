//! `tracekit export`: training shards (tracekit shards, LeRobot v3.0, MolmoAct traces).
//!
//! Flag parsing, progress and the summary; the export itself (plan, episode loading, crop
//! and resize, the writers, the staging folder) is `tracekit_export`'s. The one piece that
//! stays here is the video encoder of `--video` (`video.rs`), which runs PyAV through the
//! embedded interpreter of `tracekit_convert::python`.

mod video;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use tracekit_export::{
    DEFAULT_ROBOT_TYPE, EpisodeData, Error, LerobotOptions, LerobotWriter, Plan, PlanOptions,
    ShardOptions, ShardWriter, ShardsSource, Staging,
};
use tracekit_schema::shards::SplitName;

/// Shard size bound unless `--shard-size` says otherwise.
const DEFAULT_SHARD_SIZE: &str = "256MB";
/// Image size of a MolmoAct export without `--resize`.
const MOLMOACT_DEFAULT_SIZE: u32 = 256;

/// Output layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FormatArg {
    /// Parquet shards per split with manifest.json and stats.json (what `tracekit train` reads).
    Shards,
    /// A LeRobot v3.0 dataset (meta/, data/chunk-000/...), traces as `observation.visual_trace`.
    Lerobot,
    /// Shards plus `trace_molmoact`: integer trace points in [0, 256) on the resized image.
    Molmoact,
}

/// Arguments of `tracekit export`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory (with splits.json from `tracekit split` and annotations/).
    pub dataset: PathBuf,
    /// The output folder (must not exist unless --overwrite).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = FormatArg::Shards)]
    pub format: FormatArg,
    /// Upper bound of a shard file's size, e.g. 256MB, 1GB, 500000 (bytes); whole episodes
    /// only, so one episode larger than the bound makes a shard of its own.
    #[arg(long, value_name = "SIZE", default_value = DEFAULT_SHARD_SIZE)]
    pub shard_size: String,
    /// Centre-crop every image to a square and resize it to SIZE x SIZE (traces follow).
    #[arg(long, value_name = "SIZE")]
    pub resize: Option<u32>,
    /// Export without traces (for datasets that are not annotated).
    #[arg(long)]
    pub no_traces: bool,
    /// Replace an existing output folder.
    #[arg(long)]
    pub overwrite: bool,
    /// Only these splits (comma-separated: train,val,unseen).
    #[arg(long, value_name = "SPLITS", value_delimiter = ',')]
    pub splits: Option<Vec<String>>,
    /// `--format lerobot`: info.json's `robot_type` (tracekit datasets do not record one).
    #[arg(long, value_name = "NAME", default_value = DEFAULT_ROBOT_TYPE)]
    pub robot_type: String,
    /// `--format lerobot`: store the cameras as MP4 videos (LeRobot's default) instead of
    /// images inside the Parquet rows.
    #[arg(long)]
    pub video: bool,
    /// The video codec of `--video`: av1 (SVT-AV1, LeRobot's default) or h264.
    #[arg(long, value_enum, default_value_t = video::VideoCodec::Av1, requires = "video")]
    pub video_codec: video::VideoCodec,
    /// The constant rate factor of `--video` (lower is better and larger; LeRobot's default 30).
    #[arg(long, value_name = "CRF", default_value_t = video::DEFAULT_CRF, requires = "video")]
    pub crf: u32,
    /// The pixel format of `--video`: auto (yuv444p for cameras smaller than 640x480, where
    /// yuv420p's half-resolution chroma keeps the PSNR under 35 dB; yuv420p from there on),
    /// yuv420p (LeRobot's default) or yuv444p.
    #[arg(long, value_enum, default_value_t = video::PixFmtArg::Auto, requires = "video")]
    pub pix_fmt: video::PixFmtArg,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Parses `256MB`, `1GB`, `64KiB`, `1000` (bytes).
pub fn parse_size(text: &str) -> anyhow::Result<u64> {
    let t = text.trim();
    let digits = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(digits);
    let value: f64 = num
        .parse()
        .with_context(|| format!("--shard-size {text:?}: not a size like 256MB"))?;
    let scale = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kb" => 1e3,
        "kib" => 1024.0,
        "m" | "mb" => 1e6,
        "mib" => 1024.0 * 1024.0,
        "g" | "gb" => 1e9,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        other => bail!("--shard-size {text:?}: unknown unit {other:?} (use B, KB, MB, GB)"),
    };
    let bytes = value * scale;
    if bytes.is_nan() || bytes < 1.0 {
        bail!("--shard-size {text:?}: must be at least one byte");
    }
    Ok(bytes as u64)
}

/// What an export did.
#[derive(Debug, serde::Serialize)]
pub struct Summary {
    pub out: String,
    pub format: String,
    pub episodes: usize,
    pub steps: u64,
    pub train_steps: u64,
    pub val_steps: u64,
    pub unseen_steps: u64,
    pub files: usize,
    pub bytes: u64,
    pub k: usize,
    pub image_size: Option<u32>,
    /// Trace points invalidated because the centre crop cut them off.
    pub cropped_trace_points: usize,
    /// `--video`: the FFmpeg encoder and the PyAV it came with.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub video_encoder: Option<String>,
    pub seconds: f64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let summary = export(&args)?;
    if args.json {
        super::say(serde_json::to_string_pretty(&summary)?);
    } else {
        super::say(format!(
            "{}: {} episodes, {} steps ({} train, {} val, {} unseen) in {} files, {:.1} MB, K = {}{} ({:.0} steps/s)",
            summary.out,
            summary.episodes,
            summary.steps,
            summary.train_steps,
            summary.val_steps,
            summary.unseen_steps,
            summary.files,
            summary.bytes as f64 / 1e6,
            summary.k,
            summary
                .image_size
                .map(|s| format!(", images {s}x{s}"))
                .unwrap_or_default(),
            summary.steps as f64 / summary.seconds.max(1e-9),
        ));
    }
    Ok(ExitCode::SUCCESS)
}

/// Adds what a user of the command line can do about an export error.
fn hint(error: Error, dataset: &std::path::Path) -> anyhow::Error {
    let d = dataset.display();
    let hint = match &error {
        Error::NoSplits { .. } => Some(format!("run `tracekit split {d}` first")),
        Error::SplitEpisodeMissing { .. } | Error::SplitsOutdated { .. } => {
            Some("re-run `tracekit split`".to_string())
        }
        Error::NoAnnotations { .. } => Some(format!(
            "run `tracekit annotate {d}` first, or export with --no-traces"
        )),
        Error::TraceCount { .. } => Some("re-run `tracekit annotate`".to_string()),
        Error::ZeroImageSize => return anyhow::anyhow!("--resize must be at least 1"),
        Error::OutputExists { .. } => Some("choose another --out or pass --overwrite".to_string()),
        Error::Schema(e) => super::hint::schema(e),
        _ => super::hint::schema_in(&error),
    };
    // The hint follows the message and its sources, as in other commands.
    super::hint::with(error, hint)
}

/// Runs an export (the CLI's `run` without the printing).
pub fn export(args: &Args) -> anyhow::Result<Summary> {
    let start = Instant::now();
    let bound = parse_size(&args.shard_size)?;
    let resize = match (args.format, args.resize) {
        (FormatArg::Molmoact, None) => Some(MOLMOACT_DEFAULT_SIZE),
        (_, r) => r,
    };
    if args.format == FormatArg::Molmoact && args.no_traces {
        bail!("--format molmoact exports traces; it cannot be combined with --no-traces");
    }
    if args.format != FormatArg::Lerobot && (args.video || args.robot_type != DEFAULT_ROBOT_TYPE) {
        bail!("--video and --robot-type are options of --format lerobot");
    }
    let splits: Vec<SplitName> = match &args.splits {
        None => SplitName::ALL.to_vec(),
        Some(names) => names
            .iter()
            .map(|n| {
                SplitName::ALL
                    .into_iter()
                    .find(|s| s.as_str() == n.trim())
                    .with_context(|| format!("--splits: unknown split {n:?} (train, val, unseen)"))
            })
            .collect::<anyhow::Result<_>>()?,
    };
    // The encoder is checked before anything is written.
    let video = if args.video {
        Some(video::backend(args.video_codec, args.crf, args.pix_fmt)?)
    } else {
        None
    };
    let with_hint = |e: Error| hint(e, &args.dataset);
    let options = PlanOptions::new()
        .image_size(resize)
        .traces(!args.no_traces)
        .splits(&splits);
    let plan = Plan::new(&args.dataset, &options).map_err(with_hint)?;
    if let Some(b) = &video {
        for c in plan.cameras() {
            video::check_size(b, &c.name, c.width, c.height)?;
        }
    }
    let staging = Staging::new(&args.out, args.overwrite).map_err(with_hint)?;
    let bar = super::progress(plan.episodes().len() as u64, "export", args.json);
    let mut summary = Summary {
        out: args.out.display().to_string(),
        format: format!("{:?}", args.format).to_lowercase(),
        episodes: plan.episodes().len(),
        steps: 0,
        train_steps: 0,
        val_steps: 0,
        unseen_steps: 0,
        files: 0,
        bytes: 0,
        k: plan.k(),
        image_size: resize,
        cropped_trace_points: 0,
        video_encoder: video.as_ref().map(video::Backend::describe),
        seconds: 0.0,
    };
    let count = |d: &EpisodeData, s: &mut Summary| {
        let n = d.len() as u64;
        s.steps += n;
        match d.split {
            SplitName::Train => s.train_steps += n,
            SplitName::Val => s.val_steps += n,
            SplitName::Unseen => s.unseen_steps += n,
        }
        s.cropped_trace_points += d.outside;
    };
    if args.format == FormatArg::Lerobot {
        let options = LerobotOptions::new()
            .robot_type(args.robot_type.clone())
            .video(video.map(|b| Box::new(b) as Box<dyn tracekit_export::VideoEncoder>));
        let mut w = LerobotWriter::new(staging.dir(), &plan, bound, options)?;
        for (split, e) in plan.episodes() {
            let d = plan.load(*split, *e).map_err(with_hint)?;
            w.write(&d)?;
            count(&d, &mut summary);
            bar.inc(1);
        }
        let (files, bytes) = w.finish()?;
        summary.files = files;
        summary.bytes = bytes;
    } else {
        let options = ShardOptions::new(bound).molmoact(args.format == FormatArg::Molmoact);
        let mut writer = ShardWriter::new(staging.dir(), plan.cameras(), plan.k(), options);
        for (split, e) in plan.episodes() {
            let d = plan.load(*split, *e).map_err(with_hint)?;
            writer.write(&d)?;
            count(&d, &mut summary);
            bar.inc(1);
        }
        let manifest = writer.finish(ShardsSource::of(&plan))?;
        summary.files = manifest.shards.len();
        summary.bytes = manifest.shards.iter().map(|s| s.bytes).sum();
    }
    bar.finish_and_clear();
    staging.publish()?;
    summary.seconds = start.elapsed().as_secs_f64();
    tracing::info!(
        "exported {} steps in {:.2} s ({:.0} steps/s, {:.1} MB/s)",
        summary.steps,
        summary.seconds,
        summary.steps as f64 / summary.seconds.max(1e-9),
        summary.bytes as f64 / 1e6 / summary.seconds.max(1e-9)
    );
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("256MB").unwrap(), 256_000_000);
        assert_eq!(parse_size("1GiB").unwrap(), 1 << 30);
        assert_eq!(parse_size("1000").unwrap(), 1000);
        assert!(parse_size("12 parsecs").is_err());
        assert!(parse_size("0").is_err());
    }
}
