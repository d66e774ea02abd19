//! Typed errors of the synthetic recorder.

use std::path::PathBuf;

/// What went wrong while generating recordings.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("unknown task {label:?}: expected \"poke the X\" or \"put the X in the Y\" with X one of {objects} and Y one of {receptacles}", objects = crate::scene::OBJECTS.iter().map(|k| k.name).collect::<Vec<_>>().join(", "), receptacles = crate::scene::RECEPTACLES.iter().map(|k| k.name).collect::<Vec<_>>().join(", "))]
    BadTask { label: String },
    #[error("no room on the table for the items of {task:?}")]
    NoRoom { task: String },
    #[error("invalid option: {0}")]
    InvalidOption(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Recording {
        path: PathBuf,
        #[source]
        source: tracekit_convert::write::WriteError,
    },
    #[error("{path}: {source}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("building the ground-truth table: {0}")]
    Arrow(#[from] arrow::error::ArrowError),
    #[error(transparent)]
    File(#[from] tracekit_schema::Error),
    #[error("encoding a frame: {0}")]
    Image(#[from] image::ImageError),
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: {source}")]
    Convert {
        path: PathBuf,
        #[source]
        source: Box<tracekit_convert::error::Error>,
    },
    /// A staged LIBERO array does not have the size its `meta.json` gives.
    #[error("{}: {found} bytes staged, {expected} expected", path.display())]
    Staged {
        path: PathBuf,
        expected: usize,
        found: usize,
    },
    #[error("{path} already holds recordings; choose an empty directory")]
    NotEmpty { path: PathBuf },
}

/// Result of the synthetic recorder.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
        let path = path.into();
        move |source| Error::Io { path, source }
    }
}
