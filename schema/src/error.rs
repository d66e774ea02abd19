//! Errors of the data model: every variant names the file (and where it helps, the episode,
//! frame or column) so that a user can act on it.

use std::path::PathBuf;

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong reading, writing or interpreting a tracekit dataset.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable Parquet file: {source}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: {source}")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
    #[error("{path}: invalid JSON: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: column `{column}`: {message}")]
    Column {
        path: PathBuf,
        column: String,
        message: String,
    },
    #[error("{path}: not a tracekit dataset ({message})")]
    NotADataset { path: PathBuf, message: String },
    #[error("{path}: a dataset already exists here (resume it or choose another output)")]
    DatasetExists { path: PathBuf },
    #[error(
        "{path}: format {found:?} version {version} is not supported (expected {expected:?} version {expected_version})"
    )]
    UnsupportedFormat {
        path: PathBuf,
        found: String,
        version: u32,
        expected: &'static str,
        expected_version: u32,
    },
    #[error("episode {episode}: {message}")]
    Episode { episode: i64, message: String },
    #[error("no episode {episode} in the dataset")]
    NoSuchEpisode { episode: i64 },
    #[error("invalid pose: {0}")]
    InvalidPose(String),
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    #[error("episode selection `{spec}`: {message}")]
    EpisodeSpec { spec: String, message: String },
    #[error("no episode {episode} (the dataset has {count} episodes: 0..{count})")]
    EpisodeOutOfRange { episode: i64, count: u64 },
    #[error("shard `{spec}`: {message}")]
    ShardSpec { spec: String, message: String },
    #[error("{}: cannot merge the shards: {message}", dir.display())]
    Merge { dir: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn parquet(path: impl Into<PathBuf>, source: parquet::errors::ParquetError) -> Self {
        Error::Parquet {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn arrow(path: impl Into<PathBuf>, source: arrow::error::ArrowError) -> Self {
        Error::Arrow {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn column(
        path: impl Into<PathBuf>,
        column: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Column {
            path: path.into(),
            column: column.into(),
            message: message.into(),
        }
    }
}
