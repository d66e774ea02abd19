//! Errors of the trainer: every variant names the file, shard or episode a user has to look at.

use std::path::PathBuf;

/// Everything that can go wrong while loading shards, training or evaluating.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Stats { path: PathBuf, message: String },
    #[error("{path}: cannot read Parquet: {source}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: cannot read Arrow data: {source}")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
    #[error("{path}: column `{column}`: {message}")]
    Column {
        path: PathBuf,
        column: String,
        message: String,
    },
    #[error("{path}: episode {episode}: {message}")]
    Episode {
        path: PathBuf,
        episode: i64,
        message: String,
    },
    #[error(
        "{path}: episode {episode}, frame {frame}: cannot decode the `{camera}` image: {message}"
    )]
    Image {
        path: PathBuf,
        episode: i64,
        frame: i64,
        camera: String,
        message: String,
    },
    #[error("not enough data to {what}: {message}")]
    NotEnoughData { what: String, message: String },
    #[error("invalid training option: {0}")]
    Options(String),
    /// The closed-loop environment failed (reset, render or step).
    #[error("closed-loop environment: {0}")]
    Environment(String),
    #[error("{path}: checkpoint: {message}")]
    Checkpoint { path: PathBuf, message: String },
    #[error("the loss became {value} at step {step}: training diverged")]
    Diverged { step: usize, value: f32 },
    #[error(transparent)]
    Schema(#[from] tracekit_schema::Error),
    #[error("tensor computation failed: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// The trainer's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
