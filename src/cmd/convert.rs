//! `tracekit convert`: recordings (MCAP, ROS bags, LIBERO HDF5) into one tracekit dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tracekit_convert::{ConvertOptions, Error, ImageCodec, InputFailure, Profile, convert};
use tracekit_schema::CameraRole;

mod scale;

/// Convert recordings into a tracekit dataset. Files are converted in parallel; episodes are
/// written in input order. Re-running with the same output skips recordings already in it.
#[derive(clap::Args)]
pub struct Args {
    /// Recordings: `.mcap` files, ROS 1 `.bag` files, ROS 2 bag folders or `.db3` files,
    /// LIBERO `.hdf5` files, or folders holding them.
    #[arg(required_unless_present = "merge")]
    recordings: Vec<PathBuf>,
    /// The dataset directory to write (or to continue).
    #[arg(long, required_unless_present = "merge")]
    out: Option<PathBuf>,
    /// Convert only shard I of N (0-based) of the sorted inputs, into
    /// `OUT/shards/convert-IIIII-of-NNNNN/`; `--merge OUT` joins the shards.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Join the finished shards of a sharded convert into the dataset DATASET.
    #[arg(long, value_name = "DATASET", conflicts_with_all = [
        "recordings", "out", "shard", "profile", "failed_list", "keep_noops", "keep_failed", "allow_gaps",
    ])]
    merge: Option<PathBuf>,
    /// Profile (TOML) mapping topics to cameras, pose, gripper, task (default: the synthetic
    /// recordings' layout, else one suggested from the topics; see `tracekit inspect`).
    #[arg(long)]
    profile: Option<PathBuf>,
    /// Stop at the first recording that fails instead of skipping it.
    #[arg(long)]
    fail_fast: bool,
    /// Refuse recordings that end early (a recorder killed mid-write) instead of converting
    /// them up to their last whole message.
    #[arg(long)]
    no_salvage: bool,
    /// Keep episodes that lose more frames in alignment than the profile allows.
    #[arg(long)]
    allow_gaps: bool,
    /// Keep steps without motion or gripper change (the no-op filter is on by default).
    #[arg(long)]
    keep_noops: bool,
    /// Keep demos flagged as failed (written with success = false).
    #[arg(long)]
    keep_failed: bool,
    /// A file listing failed demos (file names or stems, one per line; `#` comments).
    #[arg(long)]
    failed_list: Option<PathBuf>,
    /// How raw (uncompressed) images are encoded; compressed images are stored as they are.
    #[arg(long, value_enum, default_value = "png")]
    image_codec: Codec,
    /// JPEG quality for `--image-codec jpeg`.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: u8,
    /// Sync each steps part to disk before renaming it into place. Without it the dataset's
    /// tables are still synced, and a run resumed after a power cut finds a part cut short
    /// and converts its episodes again.
    #[arg(long)]
    sync: bool,
    /// Start a new steps part file after this many MiB.
    #[arg(long, default_value_t = 256)]
    part_size_mb: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Codec {
    Png,
    Jpeg,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if let Some(dataset) = &args.merge {
        return scale::merge(dataset, args.json);
    }
    let out = args.out.clone().context("--out is required")?;
    if let Some(jobs) = args.jobs {
        rayon::ThreadPoolBuilder::new()
            .num_threads(jobs.max(1))
            .build_global()
            .context("setting up the worker threads")?;
    }
    let codec = match args.image_codec {
        Codec::Png => ImageCodec::Png,
        Codec::Jpeg => ImageCodec::Jpeg(args.jpeg_quality),
    };
    let command = scale::one_process_command(std::env::args());
    let mut options = ConvertOptions::new()
        .keep_noops(args.keep_noops)
        .keep_failed(args.keep_failed)
        .allow_gaps(args.allow_gaps)
        .fail_fast(args.fail_fast)
        .salvage(!args.no_salvage)
        .sync(args.sync)
        .image_codec(codec)
        .part_size_bytes(args.part_size_mb.max(1) * 1024 * 1024)
        .command(command);
    if let Some(path) = &args.profile {
        let profile = Profile::load(path)?;
        if !profile
            .cameras
            .iter()
            .any(|c| c.role == CameraRole::ThirdView)
        {
            anyhow::bail!("profile {}: no third_view camera", path.display());
        }
        options = options.profile(profile);
    }
    if let Some(path) = &args.failed_list {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the failed-demo list {}", path.display()))?;
        let names = text
            .lines()
            .map(|l| l.split('#').next().unwrap_or("").trim().to_string())
            .filter(|l| !l.is_empty());
        options = options.failed_list(names);
    }
    if let Some(spec) = &args.shard {
        return scale::shard(&args.recordings, &out, spec, options, args.json);
    }
    let inputs = tracekit_convert::expand_inputs(&args.recordings, options.readers())?;
    let bar = super::progress(inputs.len() as u64, "convert", args.json);
    options = options.on_progress(std::sync::Arc::new(super::Bar(bar.clone())));
    let started = std::time::Instant::now();
    let result = convert(&args.recordings, &out, &options);
    bar.finish_and_clear();
    let mut summary = result
        .map_err(with_hint)
        .with_context(|| format!("converting into {}", out.display()))?;
    add_hints(&mut summary.failures);
    let secs = started.elapsed().as_secs_f64();
    if args.json {
        super::say(serde_json::to_string_pretty(&serde_json::json!({
            "summary": summary,
            "seconds": secs,
        }))?);
    } else {
        for f in &summary.failures {
            super::say(format!("skipped {}: {}", f.path, f.error));
        }
        for t in &summary.truncated {
            super::say(format!(
                "truncated {} at {:.3} s (last whole message at {} ns: {}): {} steps kept",
                t.path, t.at_secs, t.last_message_ns, t.reason, t.steps
            ));
        }
        super::say(format!(
            "{}: {} episodes ({} steps) written from {} recordings in {:.1} s; {} already there, {} failed, {} failed demos left out, {} no-op steps removed, {} of {} frames dropped in alignment",
            summary.out,
            summary.episodes_written,
            summary.steps_written,
            summary.inputs,
            secs,
            summary.skipped_existing,
            summary.failures.len(),
            summary.failed_demos_dropped,
            summary.noops_removed,
            summary.frames_dropped,
            summary.frames_read,
        ));
        if !summary.cameras.is_empty() {
            super::say(format!("  cameras: {}", camera_line(&summary.cameras)));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The advice the command line adds to a conversion error: what to pass (or run) to get past
/// it.
fn hint(error: &Error) -> Option<String> {
    match error {
        Error::TooManyGaps { .. } => Some("pass --allow-gaps to keep the rest".to_string()),
        Error::NoProfile { .. } => {
            Some("write one (see `tracekit inspect`) and pass it with --profile".to_string())
        }
        Error::Schema { source, .. } => super::hint::schema(source),
        Error::PartLost { error, .. } => hint(error),
        Error::NothingConverted {
            first: Some(first), ..
        } => hint(first),
        _ => None,
    }
}

/// `error` with its hint after the message.
fn with_hint(error: Error) -> anyhow::Error {
    match hint(&error) {
        // A conversion error's message already holds its source's text: the hint follows it.
        Some(h) => anyhow::anyhow!("{error}; {h}"),
        None => anyhow::Error::new(error),
    }
}

/// The hints of skipped inputs, after their messages (in the printed lines and in `--json`).
fn add_hints(failures: &mut [InputFailure]) {
    for f in failures {
        if let Some(h) = hint(&f.cause) {
            f.error = format!("{}; {h}", f.error);
        }
    }
}

/// `third_view 30.0 Hz, wrist 15.0 Hz (frames up to 33.4 ms from their step)`.
fn camera_line(cameras: &[tracekit_schema::CameraTiming]) -> String {
    cameras
        .iter()
        .map(|c| {
            let rate = if (c.rate_hz_max - c.rate_hz_min).abs() < 0.05 {
                format!("{:.1} Hz", c.rate_hz_min)
            } else {
                format!("{:.1}-{:.1} Hz", c.rate_hz_min, c.rate_hz_max)
            };
            if c.max_offset_ms > 0.0 {
                format!(
                    "{} {rate} (frames up to {:.1} ms from their step)",
                    c.camera, c.max_offset_ms
                )
            } else {
                format!("{} {rate}", c.camera)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaps() -> Error {
        Error::TooManyGaps {
            path: "gap.mcap".into(),
            dropped: 58,
            total: 181,
            limit_percent: 10.0,
            first_time_ns: 3_000_000_000,
            first_reason: tracekit_convert::MatchProblem::CameraFrame {
                camera: "wrist".into(),
                tolerance_ns: 66_700_000,
                tolerance_periods: 1.0,
                period_ns: 66_700_000,
            },
        }
    }

    #[test]
    fn the_command_adds_the_flag_that_gets_past_an_error() {
        let message = format!("{:#}", with_hint(gaps()));
        assert!(
            message.starts_with("gap.mcap: 58 of 181 third-view frames could not be matched")
                && message.ends_with("; pass --allow-gaps to keep the rest"),
            "{message}"
        );
        let nothing = Error::NothingConverted {
            failed: 1,
            first: Some(std::sync::Arc::new(gaps())),
        };
        let message = format!("{:#}", with_hint(nothing));
        assert!(
            message.starts_with("nothing converted: 1 input(s) failed, first: gap.mcap: ")
                && message.ends_with("; pass --allow-gaps to keep the rest"),
            "{message}"
        );
        let none_fits = Error::NoProfile {
            path: "x.mcap".into(),
            problem: tracekit_convert::SuggestProblem::NoImage,
            available: vec!["/a (std_msgs/msg/String)".into()],
        };
        assert_eq!(
            format!("{:#}", with_hint(none_fits)),
            "x.mcap: no profile given and none fits: no image topic (sensor_msgs \
             CompressedImage or Image); the file has: /a (std_msgs/msg/String); write one (see \
             `tracekit inspect`) and pass it with --profile"
        );
        let plain = Error::TooShort {
            path: "s.mcap".into(),
            steps: 1,
        };
        assert!(!format!("{:#}", with_hint(plain)).contains("--"));
    }
}
