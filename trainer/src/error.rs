//! Errors of the trainer: every variant names the file, shard or episode a user has to look at
//! and keeps the error it came from as its source. Messages never name command-line flags; a
//! command line adds its own hints by matching the variant.

use std::path::PathBuf;

use crate::model::ModelConfig;

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An error of a closed-loop environment (see [`crate::Environments`]), kept as the source.
pub type EnvironmentError = Box<dyn std::error::Error + Send + Sync>;

/// Everything that can go wrong while loading shards, training or evaluating.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be read, written or created.
    #[error("{}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The shards were exported without traces (`k` = 0 in `manifest.json`).
    #[error("{}: the shards were exported without traces (k = 0)", path.display())]
    NoTraces {
        /// `manifest.json`.
        path: PathBuf,
    },
    /// `manifest.json` lists no camera.
    #[error("{}: no cameras listed", path.display())]
    NoCameras {
        /// `manifest.json`.
        path: PathBuf,
    },
    /// A shard has another number of rows than `manifest.json` says.
    #[error("{}: shard {shard} has {rows} rows, the manifest says {expected}", path.display())]
    ShardRows {
        /// `manifest.json`.
        path: PathBuf,
        /// The shard file, relative to the shard directory.
        shard: String,
        /// Rows the shard holds.
        rows: usize,
        /// Rows the manifest gives it.
        expected: u64,
    },
    /// The statistics of a feature in `stats.json` are missing or unusable.
    #[error("{}: {problem}", path.display())]
    Stats {
        /// `stats.json`.
        path: PathBuf,
        /// What is wrong.
        problem: StatsProblem,
    },
    /// A shard is not a readable Parquet file.
    #[error("{}: cannot read Parquet", path.display())]
    Parquet {
        /// The shard file.
        path: PathBuf,
        /// The Parquet reader's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// A shard's rows could not be decoded or joined.
    #[error("{}: cannot read Arrow data", path.display())]
    Arrow {
        /// The shard file.
        path: PathBuf,
        /// Arrow's error.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A column of a shard is missing or has another type or width.
    #[error("{}: column `{column}`: {problem}", path.display())]
    Column {
        /// The shard file.
        path: PathBuf,
        /// The column.
        column: String,
        /// What is wrong.
        problem: ColumnProblem,
    },
    /// An episode's rows in a shard do not match the manifest or hold non-finite values.
    #[error("{}: episode {episode}: {problem}", path.display())]
    Episode {
        /// The shard file.
        path: PathBuf,
        /// The dataset's episode index.
        episode: i64,
        /// What is wrong.
        problem: EpisodeProblem,
    },
    /// A shard's row has no image of a camera.
    #[error(
        "{}: episode {episode}, frame {frame}: no image bytes for the `{camera}` image",
        path.display()
    )]
    NoImage {
        /// The shard file.
        path: PathBuf,
        /// The dataset's episode index.
        episode: i64,
        /// The frame within the episode.
        frame: i64,
        /// The camera's name.
        camera: String,
    },
    /// A shard's image could not be decoded.
    #[error(
        "{}: episode {episode}, frame {frame}: cannot decode the `{camera}` image",
        path.display()
    )]
    Image {
        /// The shard file.
        path: PathBuf,
        /// The dataset's episode index.
        episode: i64,
        /// The frame within the episode.
        frame: i64,
        /// The camera's name.
        camera: String,
        /// The decoder's error.
        #[source]
        source: Box<image::ImageError>,
    },
    /// No training task has enough episodes for a sequence of prompts and a target.
    #[error(
        "not enough data to draw training sequences: no training task has the {needed} episodes a sequence of {prompts} prompt(s) and a target needs"
    )]
    NoTrainingTask {
        /// Prompt episodes per sequence.
        prompts: usize,
        /// Episodes a task needs (prompts + 1).
        needed: usize,
    },
    /// The checks were asked for but no held-out episode can be prompted.
    #[error(
        "not enough data to check the held-out error: no held-out episode of a training task with {prompts} training episode(s) of its task for prompts"
    )]
    NoHeldOut {
        /// Prompt episodes per sequence.
        prompts: usize,
    },
    /// The checks were asked for but no unseen task has a prompt, a target and another task.
    #[error(
        "not enough data to check in-context use on unseen tasks: no unseen task has {needed} episodes (a prompt and a target) alongside another task to prompt with"
    )]
    NoUnseenTask {
        /// Episodes an unseen task needs (prompts + 1).
        needed: usize,
    },
    /// Closed-loop evaluation needs seen and unseen tasks with enough episodes for prompts.
    #[error(
        "not enough data to evaluate in closed loop: closed-loop rows need seen and unseen tasks with {prompts} episode(s) each for prompts ({seen} seen, {unseen} unseen found)"
    )]
    NoClosedLoopTasks {
        /// Prompt episodes per rollout.
        prompts: usize,
        /// Seen tasks with enough episodes.
        seen: usize,
        /// Unseen tasks with enough episodes.
        unseen: usize,
    },
    /// A training, model or evaluation option is out of range.
    #[error("invalid training option: {0}")]
    Options(OptionsProblem),
    /// The closed-loop environment failed (reset, render or step).
    #[error("closed-loop environment")]
    Environment(#[source] EnvironmentError),
    /// The closed-loop environment's observation does not fit the shards.
    #[error("closed-loop environment: {0}")]
    Observation(ObservationProblem),
    /// A checkpoint could not be written or read back.
    #[error("{}: checkpoint", path.display())]
    Checkpoint {
        /// The `model.safetensors` file.
        path: PathBuf,
        /// What is wrong.
        #[source]
        problem: Box<CheckpointProblem>,
    },
    /// A JSON line of `metrics.jsonl` could not be serialised.
    #[error("{}: serialising JSON", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// The training loss became NaN or infinite.
    #[error("the loss became {value} at step {step}: training diverged")]
    Diverged {
        /// The optimiser step (0-based).
        step: usize,
        /// The loss.
        value: f32,
    },
    /// Reading `manifest.json` or `stats.json`, or writing a JSON file or a checkpoint.
    #[error(transparent)]
    Schema(#[from] tracekit_schema::Error),
    /// The tensor library failed.
    #[error("tensor computation failed")]
    Tensor(#[from] candle_core::Error),
}

/// What is wrong with a feature's statistics in `stats.json`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum StatsProblem {
    /// The feature has no statistics.
    #[error("no statistics for `{feature}`")]
    Missing {
        /// The feature (`observation.state`, `action`, `trace_norm`).
        feature: String,
    },
    /// The feature's mean or std has another number of components.
    #[error("`{feature}` has {means} means and {stds} stds, expected {expected}")]
    Components {
        /// The feature.
        feature: String,
        /// Components of the mean.
        means: usize,
        /// Components of the std.
        stds: usize,
        /// Components the trainer needs.
        expected: usize,
    },
    /// A mean or std is NaN or infinite.
    #[error("`{feature}` has a non-finite mean or std")]
    NotFinite {
        /// The feature.
        feature: String,
    },
}

/// What is wrong with a column of a shard.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ColumnProblem {
    /// The column is missing.
    #[error("missing")]
    Missing,
    /// The shard has no rows.
    #[error("the shard has no rows")]
    NoRows,
    /// The column has another type.
    #[error("expected {0}")]
    Type(String),
    /// A fixed-size list column has another width.
    #[error("has {found} components, expected {expected}")]
    Width {
        /// Components per row in the shard.
        found: usize,
        /// Components the trainer needs.
        expected: usize,
    },
}

/// What is wrong with an episode's rows in a shard.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeProblem {
    /// The manifest gives the episode no rows.
    #[error("has no steps")]
    NoSteps,
    /// The manifest's rows of the episode lie outside the shard.
    #[error("rows {start}..{end} lie outside the shard's {rows} rows")]
    RowsOutside {
        /// First row (0-based) the manifest gives.
        start: usize,
        /// One past the last row.
        end: usize,
        /// Rows of the shard.
        rows: usize,
    },
    /// A row of the episode's range belongs to another episode (or none).
    #[error("row {row} belongs to episode {found:?}, not to this episode as the manifest says")]
    OtherEpisode {
        /// The row of the shard.
        row: usize,
        /// Its `episode_index` (`None` when null).
        found: Option<i64>,
    },
    /// A state or action value is NaN or infinite.
    #[error("{column} is not finite at row {row}")]
    NotFinite {
        /// `observation.state` or `action`.
        column: &'static str,
        /// The row of the shard.
        row: usize,
    },
}

/// An out-of-range training, model or evaluation option.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum OptionsProblem {
    /// The batch, the steps per episode or the action chunk is zero.
    #[error("batch, steps per episode and chunk must be positive")]
    ZeroSize,
    /// The learning rate is not a positive finite number.
    #[error("learning rate {0} is not positive")]
    LearningRate(f64),
    /// The model sizes do not fit together (heads must divide the width into even parts,
    /// every size must be positive).
    #[error("inconsistent model sizes: {0:?}")]
    ModelSizes(Box<ModelConfig>),
    /// Closed-loop evaluation was asked for with zero rollouts.
    #[error("closed-loop evaluation needs at least 1 rollout per row")]
    NoRollouts,
    /// Closed-loop evaluation was asked for without environments.
    #[error("closed-loop evaluation needs environments to roll out in")]
    NoEnvironments,
}

/// How an environment's observation does not fit the shards the policy was trained on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ObservationProblem {
    /// The third-view image has another size than the shards' trace camera.
    #[error(
        "the environment renders {}x{} third-view images, the shards hold {}x{}",
        rendered.0, rendered.1, shards.0, shards.1
    )]
    ImageSize {
        /// Width and height the environment renders, in pixels.
        rendered: (u32, u32),
        /// Width and height of the shards' third-view images, in pixels.
        shards: (u32, u32),
    },
    /// The encoded images give another number of features than the shards' frames.
    #[error("the environment's images give {found} features, the shards {expected}")]
    Features {
        /// Features of the environment's images.
        found: usize,
        /// Features of a frame of the shards (patches times features per patch).
        expected: usize,
    },
    /// The environment's state holds a NaN or infinite value.
    #[error("the environment's state {0:?} is not finite")]
    StateNotFinite(Vec<f32>),
}

/// What is wrong with a checkpoint.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointProblem {
    /// The model configuration could not be serialised or the file's is not readable.
    #[error("model_config")]
    Config(#[source] serde_json::Error),
    /// The safetensors container could not be written or read.
    #[error("safetensors")]
    Safetensors(#[source] safetensors::SafeTensorError),
    /// The file has no metadata.
    #[error("no metadata")]
    NoMetadata,
    /// The metadata has no `model_config`.
    #[error("no readable model_config in the metadata")]
    NoConfig,
    /// The metadata names no known variant.
    #[error("no known variant in the metadata")]
    NoVariant,
    /// A parameter of the model is not in the file.
    #[error("parameter `{0}` is missing")]
    MissingParameter(String),
    /// A parameter has another shape than the model's.
    #[error("parameter `{name}` has shape {found:?}, the model expects {expected:?}")]
    ParameterShape {
        /// The parameter's name.
        name: String,
        /// Its shape in the file.
        found: Vec<usize>,
        /// Its shape in the model.
        expected: Vec<usize>,
    },
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
