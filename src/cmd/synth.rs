//! `tracekit synth`: synthetic teleop recordings with known calibration and ground truth.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tracekit_synth::{
    Background, CameraMove, Format, GripperLook, Lighting, Look, SynthOption, SynthOptions, Task,
};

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
    /// Add N put tasks that recombine the other tasks' objects and receptacles into pairs
    /// none of them has (scenes.json lists them as held_out_tasks; hold them out with
    /// `split --unseen-tasks`).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub held_out_combinations: usize,
    /// Recording format.
    #[arg(long, value_enum, default_value_t = FormatArg::Mcap)]
    pub format: FormatArg,
    /// Most pauses per episode (each of zero motion, removed by the no-op filter).
    #[arg(long, default_value_t = 3)]
    pub max_pauses: usize,
    /// Move the third-view camera from episode N on by DX,DY,DZ metres (still looking at the
    /// table), as between two recording days: `N:DX,DY,DZ`.
    #[arg(long, value_name = "N:DX,DY,DZ", value_parser = parse_camera_move, allow_hyphen_values = true)]
    pub camera_move: Option<CameraMove>,
    /// The gripper: `magenta` (the default, what models/gripper_pointer.onnx was built for),
    /// `parallel` (a two-finger parallel gripper, orange body; `--gripper-rgb` sets it) or
    /// `dark` (the parallel gripper in dark anodised grey).
    #[arg(long, value_enum, default_value_t = GripperArg::Magenta)]
    pub gripper: GripperArg,
    /// Body colour of the parallel gripper, R,G,B (0..255).
    #[arg(long, value_name = "R,G,B", value_parser = parse_rgb)]
    pub gripper_rgb: Option<[u8; 3]>,
    /// The table: `wood`, or `clutter` (the planks under a litter of flat things in any
    /// colour, different in every episode).
    #[arg(long, value_enum, default_value_t = BackgroundArg::Wood)]
    pub background: BackgroundArg,
    /// The lights: `standard`, or `varied` (any direction, dim to bright, warm to cold, per
    /// episode).
    #[arg(long, value_enum, default_value_t = LightingArg::Standard)]
    pub lighting: LightingArg,
    /// Move each episode's third-view camera by up to this many metres per axis (still looking
    /// at the table), as a camera bumped between episodes. 0 = fixed.
    #[arg(long, value_name = "METRES", default_value_t = 0.0)]
    pub camera_jitter: f64,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The option's flag of this command, for an option that has one.
fn flag(option: SynthOption) -> Option<&'static str> {
    Some(match option {
        SynthOption::Episodes => "--episodes",
        SynthOption::Fps => "--fps",
        SynthOption::Size => "--size",
        SynthOption::FailRate => "--fail-rate",
        SynthOption::Tasks => "--tasks",
        SynthOption::CameraMove => "--camera-move offset",
        SynthOption::CameraJitter => "--camera-jitter",
        _ => return None,
    })
}

/// A synthesis error in the command's terms: an option out of range names its flag.
fn with_hint(error: tracekit_synth::Error) -> anyhow::Error {
    match &error {
        tracekit_synth::Error::OutOfRange {
            option,
            value,
            rule,
        } => match flag(*option) {
            Some(flag) => anyhow::anyhow!("invalid option: {flag} {value} {rule}"),
            None => anyhow::Error::new(error),
        },
        tracekit_synth::Error::TooFewCombinations { asked, found } => anyhow::anyhow!(
            "invalid option: --held-out-combinations {asked}: the tasks allow only {found} \
             unseen object/receptacle combinations"
        ),
        _ => anyhow::Error::new(error),
    }
}

fn parse_camera_move(s: &str) -> Result<CameraMove, String> {
    let (n, xyz) = s
        .split_once(':')
        .ok_or_else(|| format!("expected N:DX,DY,DZ, got {s:?}"))?;
    let from_episode = n
        .trim()
        .parse()
        .map_err(|_| format!("bad episode in {s:?}"))?;
    let v: Vec<f64> = xyz
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("bad offset in {s:?}"))?;
    let [x, y, z] = v[..] else {
        return Err(format!("expected three offsets in {s:?}"));
    };
    Ok(CameraMove {
        from_episode,
        offset_m: [x, y, z],
    })
}

/// `--gripper`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GripperArg {
    Magenta,
    Parallel,
    Dark,
}

/// `--background`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackgroundArg {
    Wood,
    Clutter,
}

/// `--lighting`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LightingArg {
    Standard,
    Varied,
}

fn parse_rgb(s: &str) -> Result<[u8; 3], String> {
    let v: Vec<u8> = s
        .split(',')
        .map(|t| t.trim().parse::<u8>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected R,G,B with values 0..255, got {s:?}"))?;
    let [r, g, b] = v[..] else {
        return Err(format!("expected three values R,G,B, got {s:?}"));
    };
    Ok([r, g, b])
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
        FormatArg::Libero => Format::Libero,
    };
    let gripper = match (args.gripper, args.gripper_rgb) {
        (GripperArg::Magenta, None) => GripperLook::Magenta,
        (GripperArg::Parallel, rgb) => GripperLook::parallel(rgb.unwrap_or([235, 120, 30])),
        (GripperArg::Dark, None) => GripperLook::dark(),
        (_, Some(_)) => anyhow::bail!("--gripper-rgb needs --gripper parallel"),
    };
    let look = Look {
        gripper,
        background: match args.background {
            BackgroundArg::Wood => Background::Wood,
            BackgroundArg::Clutter => Background::Clutter,
        },
        lighting: match args.lighting {
            LightingArg::Standard => Lighting::Standard,
            LightingArg::Varied => Lighting::Varied,
        },
        camera_jitter_m: args.camera_jitter,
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
        .max_pauses(args.max_pauses)
        .camera_move(args.camera_move)
        .look(look)
        .held_out_combinations(args.held_out_combinations);
    let bar = super::progress(args.episodes as u64, "synth", args.json);
    let started = std::time::Instant::now();
    let summary = tracekit_synth::generate(&args.out, &options, &super::Bar(bar.clone()))
        .map_err(with_hint)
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
        let held: Vec<String> = options.held_out_tasks().iter().map(Task::label).collect();
        if !held.is_empty() {
            super::say(format!(
                "held-out combinations (split --unseen-tasks \"{}\")",
                held.join(",")
            ));
        }
    }
    Ok(ExitCode::SUCCESS)
}
