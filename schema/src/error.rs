//! Errors of the data model: every variant names the file (and where it helps, the episode,
//! frame or column) so that a user can act on it.

use std::path::PathBuf;

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong reading, writing or interpreting a tracekit dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be opened, created, read, written, renamed or removed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A Parquet file could not be read or written.
    #[error("{path}: not a readable Parquet file: {source}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The Parquet library's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// An Arrow table could not be built or converted.
    #[error("{path}: {source}")]
    Arrow {
        /// The file the table belongs to.
        path: PathBuf,
        /// Arrow's error.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A JSON file could not be parsed or serialised.
    #[error("{path}: invalid JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// A column is missing or is not what dataset format v1 says.
    #[error("{path}: column `{column}`: {message}")]
    Column {
        /// The Parquet file.
        path: PathBuf,
        /// The column.
        column: String,
        /// What is wrong (`not int64`, `is missing`, ...).
        message: String,
    },
    /// The folder is not a dataset, or its `dataset.json` does not describe one.
    #[error("{path}: not a tracekit dataset ({message})")]
    NotADataset {
        /// The dataset folder or `dataset.json`.
        path: PathBuf,
        /// What is missing or wrong.
        message: String,
    },
    /// A new dataset was to be written where one already is.
    #[error("{path}: a dataset already exists here (resume it or choose another output)")]
    DatasetExists {
        /// The dataset folder.
        path: PathBuf,
    },
    /// A file names another format, or a version this build does not read.
    #[error(
        "{path}: format {found:?} version {version} is not supported (expected {expected:?} version {expected_version})"
    )]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
        /// The format name the file gives.
        found: String,
        /// The version the file gives.
        version: u32,
        /// The format name expected.
        expected: &'static str,
        /// The version this build reads.
        expected_version: u32,
    },
    /// An episode cannot be written or read as it is.
    #[error("episode {episode}: {message}")]
    Episode {
        /// The episode.
        episode: i64,
        /// What is wrong.
        message: String,
    },
    /// The episode index is not among the dataset's episodes.
    #[error("no episode {episode} in the dataset")]
    NoSuchEpisode {
        /// The episode asked for.
        episode: i64,
    },
    /// A pose has a non-finite value or a quaternion that is not a unit one.
    #[error("invalid pose: {0}")]
    InvalidPose(String),
    /// A camera's size or intrinsics cannot project.
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    /// An episode selection (`3`, `0..4`, `5..`) could not be parsed.
    #[error("episode selection `{spec}`: {message}")]
    EpisodeSpec {
        /// The selection as given.
        spec: String,
        /// What is wrong.
        message: String,
    },
    /// An episode selection names an episode the dataset does not have.
    #[error("no episode {episode} (the dataset has {count} episodes: 0..{count})")]
    EpisodeOutOfRange {
        /// The episode.
        episode: i64,
        /// Episodes of the dataset.
        count: u64,
    },
    /// A shard (`I/N`) could not be parsed.
    #[error("shard `{spec}`: {message}")]
    ShardSpec {
        /// The shard as given.
        spec: String,
        /// What is wrong.
        message: String,
    },
    /// The shards of a sharded run cannot be merged.
    #[error("{}: cannot merge the shards: {message}", dir.display())]
    Merge {
        /// The merge's output folder (or the shard's folder the problem is in).
        dir: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A shard of a sharded run has not finished, so the run cannot be merged yet.
    #[error(
        "{}: cannot merge the shards: shard {shard} ({}) is not finished",
        dir.display(),
        shard_dir.display()
    )]
    ShardNotFinished {
        /// The merge's output folder.
        dir: PathBuf,
        /// The shard.
        shard: crate::sharding::Shard,
        /// The shard's folder.
        shard_dir: PathBuf,
    },
    /// A task chosen to be unseen has fewer successful episodes than a split's minimum.
    #[error(
        "unseen task {task:?} has {demos} successful episodes, fewer than the minimum of {min_demos}"
    )]
    UnseenTaskTooSmall {
        /// The task's language label.
        task: String,
        /// Its successful episodes.
        demos: usize,
        /// The minimum ([`crate::shards::SplitOptions::min_demos`]).
        min_demos: usize,
    },
    /// Anything else that is inconsistent: a file that contradicts another, or a writer used
    /// out of order.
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
