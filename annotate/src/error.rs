//! Typed errors of the annotation stage.
//!
//! Every variant names what a user needs to act on: the dataset or file, the camera, the
//! episode and frame, the model and tensor.

use std::path::PathBuf;

/// Result of the annotation crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of the annotation stage and its methods.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing the dataset or the sidecar failed.
    #[error(transparent)]
    Schema(#[from] tracekit_schema::Error),

    /// A file system operation failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The dataset has no camera of role third view (or not the one asked for).
    #[error("dataset {}: {message}", dataset.display())]
    NoCamera { dataset: PathBuf, message: String },

    /// Projection needs a calibrated camera and the dataset has none for it.
    #[error(
        "camera `{camera}` of dataset {} has no calibration (dataset.json cameras[].calibration is null): \
         projection needs intrinsics and base_from_camera; use --method model (a pointing model) \
         or --method fit (fit the camera from pointed pixels) instead",
        dataset.display()
    )]
    MissingCalibration { dataset: PathBuf, camera: String },

    /// A calibrated camera lacks its extrinsic (`base_from_camera`).
    #[error(
        "camera `{camera}` of dataset {} has intrinsics but no base_from_camera: \
         projection of base-frame positions needs the camera pose; use --method model or --method fit",
        dataset.display()
    )]
    MissingExtrinsic { dataset: PathBuf, camera: String },

    /// A step's state is unusable (non-finite position, bad quaternion).
    #[error("episode {episode} frame {frame}: {message}")]
    BadState {
        episode: i64,
        frame: i64,
        message: String,
    },

    /// A method returned the wrong number of points or a non-finite value.
    #[error("method `{method}`, episode {episode}: {message}")]
    Method {
        method: String,
        episode: i64,
        message: String,
    },

    /// An option is out of range (K < 2, shard 3/3, ...).
    #[error("invalid option {option}: {message}")]
    Option {
        option: &'static str,
        message: String,
    },

    /// An episode selected with `--episodes` does not exist.
    #[error("dataset {} has no episode {episode}", dataset.display())]
    NoEpisode { dataset: PathBuf, episode: i64 },

    /// An episode is too short to annotate.
    #[error("episode {episode} has no steps")]
    EmptyEpisode { episode: i64 },

    /// Existing partial or shard outputs disagree with this run's settings.
    #[error("{}: {message}", path.display())]
    Mismatch { path: PathBuf, message: String },

    /// `--merge` found shard outputs missing, incomplete or overlapping.
    #[error("merge in {}: {message}", dir.display())]
    Merge { dir: PathBuf, message: String },

    /// A pointing model failed to load or run, or returned something unusable.
    #[error("model {}{}: {message}", model.display(), tensor.as_ref().map(|t| format!(", tensor `{t}`")).unwrap_or_default())]
    Model {
        model: PathBuf,
        tensor: Option<String>,
        message: String,
    },

    /// A model card is missing, unreadable or inconsistent with its model.
    #[error("model card {}: {message}", card.display())]
    Card { card: PathBuf, message: String },

    /// An image could not be decoded.
    #[error("episode {episode} frame {frame}, camera `{camera}`: cannot decode image: {message}")]
    Image {
        episode: i64,
        frame: i64,
        camera: String,
        message: String,
    },

    /// An imported points file is malformed.
    #[error("points file {}{}: {message}", file.display(), line.map(|l| format!(" line {l}")).unwrap_or_default())]
    Import {
        file: PathBuf,
        line: Option<usize>,
        message: String,
    },

    /// Camera fitting failed (too few points, degenerate geometry).
    #[error("camera fit for `{camera}`: {message}")]
    Fit { camera: String, message: String },

    /// Arrow failed while building annotation batches.
    #[error("building annotation columns: {0}")]
    Arrow(#[from] arrow::error::ArrowError),
}

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
