//! Errors of the viewer: each names the file, the episode or the flag the user has to fix.

use std::path::PathBuf;

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong selecting, reading or logging episodes.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The dataset itself could not be read.
    #[error(transparent)]
    Dataset(#[from] tracekit_schema::Error),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A column is missing or has an unexpected type or value.
    #[error("{path}: column `{column}`: {message}")]
    Column {
        path: PathBuf,
        column: String,
        message: String,
    },
    /// The selection names an episode the dataset does not have.
    #[error("{path}: no episode {episode} (the dataset has {count} episodes)")]
    NoSuchEpisode {
        path: PathBuf,
        episode: i64,
        count: usize,
    },
    /// `--task` names no task of the dataset.
    #[error("{path}: no task {task:?}; the dataset's tasks are: {known}")]
    NoSuchTask {
        path: PathBuf,
        task: String,
        known: String,
    },
    /// `--flagged` without annotations to take the flags from.
    #[error("{path}: no annotations (run `tracekit annotate` first, or drop --flagged)")]
    NoAnnotations { path: PathBuf },
    /// The selection is empty.
    #[error("{path}: no episode matches the selection ({what})")]
    NothingSelected { path: PathBuf, what: String },
    /// An episode's data cannot be shown as it is.
    #[error("{path}: episode {episode}: {message}")]
    Episode {
        path: PathBuf,
        episode: i64,
        message: String,
    },
    /// The Rerun SDK refused a log call or a sink.
    #[error("rerun: {0}")]
    Rerun(String),
    /// Writing the `.rrd` file failed.
    #[error("{path}: writing the recording failed: {message}")]
    Encode { path: PathBuf, message: String },
    /// Reading an `.rrd` file back failed.
    #[error("{path}: not a readable .rrd file: {message}")]
    Decode { path: PathBuf, message: String },
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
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

impl From<rerun::RecordingStreamError> for Error {
    fn from(err: rerun::RecordingStreamError) -> Self {
        Error::Rerun(err.to_string())
    }
}

impl From<rerun::SerializationError> for Error {
    fn from(err: rerun::SerializationError) -> Self {
        Error::Rerun(err.to_string())
    }
}
