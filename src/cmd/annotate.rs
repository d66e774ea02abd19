//! `tracekit annotate`.

use std::path::PathBuf;
use std::process::ExitCode;

/// Which gripper-pixel method to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// Project the end-effector tool point with the calibrated third-view camera.
    Projection,
    /// Run a gripper-pointing ONNX model (`--model`).
    Model,
    /// Fit the third-view camera to pointed or imported pixels, then project.
    Fit,
}

/// Units of imported points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ImportScaleArg {
    /// Pixels of the stored image.
    Px,
    /// Normalised by image width and height (0..1).
    Norm,
}

/// Arguments of `tracekit annotate`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// How to find the gripper pixel in each frame.
    #[arg(long, value_enum, default_value_t = MethodArg::Projection)]
    pub method: MethodArg,
    /// The pointing model (ONNX) for `--method model` (and `--method fit` without imported points).
    #[arg(long, value_name = "PATH")]
    pub model: Option<PathBuf>,
    /// The model card (TOML); default: beside the model, or the model's ONNX metadata.
    #[arg(long, value_name = "PATH")]
    pub card: Option<PathBuf>,
    /// Frames per inference batch of the pointing model.
    #[arg(long, value_name = "N")]
    pub batch: Option<usize>,
    /// Worker threads (episodes in parallel; model intra-op threads).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Points computed elsewhere (CSV, JSONL or raw Molmo answers) instead of a model.
    #[arg(long, value_name = "FILE")]
    pub import_points: Option<PathBuf>,
    /// Units of `--import-points` coordinates given as x, y numbers.
    #[arg(long, value_enum, default_value_t = ImportScaleArg::Px)]
    pub import_scale: ImportScaleArg,
    /// Frames used to fit the camera (`--method fit`).
    #[arg(long, value_name = "N")]
    pub fit_frames: Option<usize>,
    /// Tool point in the end-effector frame, metres (projection): `x,y,z`.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub tool_offset: Option<String>,
    /// Points per trace (K).
    #[arg(long, value_name = "K", default_value_t = 5)]
    pub points: usize,
    /// Episodes to annotate, e.g. `0..10,12,20..=25` (default: all).
    #[arg(long, value_name = "LIST")]
    pub episodes: Option<String>,
    /// Annotate only shard I of N (0-based), into disjoint files that `--merge` combines.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Combine the outputs of a sharded run into the annotation files.
    #[arg(long, conflicts_with = "shard")]
    pub merge: bool,
    /// The camera to annotate (default: the dataset's first third-view camera).
    #[arg(long, value_name = "NAME")]
    pub camera: Option<String>,
    /// Longest run of missing frames filled by interpolation (0: never fill).
    #[arg(long, value_name = "FRAMES", default_value_t = 3)]
    pub max_gap: usize,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    super::not_implemented("annotate")
}
