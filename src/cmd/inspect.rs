//! `tracekit inspect`: what a recording holds, and the profile `convert` would use.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use tracekit_convert::{McapRecording, Recording, inspect};

/// Topics, message types, counts, rates and duration of a recording, and a suggested profile
/// (which topic looks like the third-view camera, the wrist camera, the pose, the gripper).
#[derive(clap::Args)]
pub struct Args {
    /// An `.mcap` file, a ROS 1 `.bag`, or a ROS 2 bag folder / `.db3` file.
    recording: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// The recording at `path`, read as `convert` reads it by default: a truncated one up to its
/// last whole message.
fn open(path: &Path) -> anyhow::Result<Box<dyn Recording>> {
    if path.is_dir() && !tracekit_convert::is_ros_bag(path) {
        return open(&lone_recording(path)?);
    }
    if tracekit_convert::is_ros_bag(path) && !tracekit_convert::is_mcap_folder(path) {
        return Ok(tracekit_convert::open_recording_with(path, true)?);
    }
    let mut recording: Box<dyn Recording> = if tracekit_convert::is_mcap_folder(path) {
        Box::new(McapRecording::open_bag(path)?)
    } else {
        Box::new(McapRecording::open(path)?)
    };
    recording.set_salvage(true);
    Ok(recording)
}

/// The one recording of a folder that is not a ROS 2 bag (no `metadata.yaml`): an MCAP file
/// is self-describing (its channels carry topics, types and schemas), a `.db3` is read with
/// its own schema table, so a folder holding exactly one of them is read as that file.
/// Anything else is an error naming the folder and what it holds.
fn lone_recording(folder: &Path) -> anyhow::Result<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(folder)
        .with_context(|| format!("listing {}", folder.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| matches!(e, "mcap" | "db3" | "bag"))
        })
        .collect();
    found.sort();
    match found.as_slice() {
        [one] => Ok(one.clone()),
        [] => anyhow::bail!(
            "{}: a folder without metadata.yaml is not a ROS 2 bag, and it holds no recording \
             (.mcap, .db3 or .bag file)",
            folder.display()
        ),
        many => anyhow::bail!(
            "{}: a folder without metadata.yaml is not a ROS 2 bag; it holds {} recordings ({}): \
             inspect one of them, or restore the bag's metadata.yaml",
            folder.display(),
            many.len(),
            many.iter()
                .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut recording =
        open(&args.recording).with_context(|| format!("opening {}", args.recording.display()))?;
    let summary = inspect(recording.as_mut())
        .with_context(|| format!("reading {}", args.recording.display()))?;
    if args.json {
        super::say(serde_json::to_string_pretty(&summary)?);
        return Ok(ExitCode::SUCCESS);
    }
    super::say(format!(
        "{}: {} bytes, {} messages, {:.3} s",
        summary.path, summary.size_bytes, summary.message_count, summary.duration_secs
    ));
    if let Some(t) = &summary.truncated {
        super::say(format!("  {t}"));
    }
    let width = summary
        .topics
        .iter()
        .map(|t| t.info.topic.len())
        .max()
        .unwrap_or(5)
        .max(5);
    super::say(format!(
        "  {:width$}  {:40} {:>8} {:>9}  role",
        "topic", "type", "count", "rate Hz"
    ));
    for t in &summary.topics {
        let rate = t
            .rate_hz
            .map(|r| format!("{r:.2}"))
            .unwrap_or_else(|| "-".into());
        let ty = if t.decodable {
            t.info.message_type.clone()
        } else {
            format!("{} [{}]", t.info.message_type, t.info.encoding)
        };
        super::say(format!(
            "  {:width$}  {:40} {:>8} {:>9}  {}",
            t.info.topic,
            ty,
            t.info.message_count,
            rate,
            t.role.as_deref().unwrap_or("")
        ));
    }
    match (&summary.suggested_profile, &summary.suggestion_problem) {
        (Some(p), _) => super::say(format!(
            "\nsuggested profile (save as a .toml for --profile):\n{p}"
        )),
        (None, Some(why)) => super::say(format!("\nno profile suggested: {why}")),
        _ => {}
    }
    Ok(ExitCode::SUCCESS)
}
