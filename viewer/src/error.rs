//! Errors of the viewer: each names the file, the episode or the camera the user has to fix,
//! and keeps the error it came from (the dataset's, the operating system's, Rerun's) as its
//! source. Messages never name command-line flags; a command line adds its own hints by
//! matching the variant.

use std::path::PathBuf;

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An error of the Rerun SDK (a recording stream, its serialisation, the `.rrd` decoder),
/// kept as the source.
pub type RerunError = Box<dyn std::error::Error + Send + Sync>;

/// What can go wrong selecting, reading or logging episodes.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The dataset itself could not be read.
    #[error(transparent)]
    Dataset(#[from] tracekit_schema::Error),
    /// A file could not be opened, created or written. The message names the file and the
    /// action; the operating system's error is the source (printed after it by `{:#}`).
    #[error("{}: {action}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done (`opening`, `creating`, `renaming`, ...).
        action: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A step column is missing.
    #[error("{}: column `{column}`: missing", path.display())]
    MissingColumn {
        /// The steps part file.
        path: PathBuf,
        /// The column (`observation.images.<camera>.bytes` for an image's field).
        column: String,
    },
    /// A step column has another type than dataset format v1 gives it.
    #[error("{}: column `{column}`: expected {expected}", path.display())]
    ColumnType {
        /// The steps part file.
        path: PathBuf,
        /// The column.
        column: String,
        /// The type format v1 gives it (`int64`, `a fixed-size list`, ...).
        expected: &'static str,
    },
    /// A fixed-size list column has another number of values per row.
    #[error("{}: column `{column}`: expected {expected} values per row, found {found}", path.display())]
    ColumnWidth {
        /// The steps part file.
        path: PathBuf,
        /// The column.
        column: String,
        /// Values per row format v1 gives it.
        expected: usize,
        /// Values per row in the file.
        found: usize,
    },
    /// The selection names an episode the dataset does not have.
    #[error("{}: no episode {episode} (the dataset has {count} episodes)", path.display())]
    NoSuchEpisode {
        /// The dataset folder.
        path: PathBuf,
        /// The episode asked for.
        episode: i64,
        /// Episodes of the dataset (`0..count`).
        count: usize,
    },
    /// The task filter names no task of the dataset.
    #[error("{}: no task {task:?}; the dataset's tasks are: {known}", path.display())]
    NoSuchTask {
        /// The dataset folder.
        path: PathBuf,
        /// The task asked for.
        task: String,
        /// The dataset's tasks, quoted and comma-separated.
        known: String,
    },
    /// The options name a camera the dataset does not have.
    #[error("{}: no camera {camera:?} (cameras: {})", path.display(), known.join(", "))]
    NoSuchCamera {
        /// `dataset.json`.
        path: PathBuf,
        /// The camera asked for.
        camera: String,
        /// The dataset's cameras.
        known: Vec<String>,
    },
    /// Flagged episodes were asked for but the dataset has no annotations to flag them.
    #[error("{}: no annotations", path.display())]
    NoAnnotations {
        /// The dataset folder.
        path: PathBuf,
    },
    /// The selection is empty.
    #[error("{}: no episode matches the selection ({what})", path.display())]
    NothingSelected {
        /// The dataset folder.
        path: PathBuf,
        /// The selection, as the user gave it (`episodes 3..5, task "stack"`).
        what: String,
    },
    /// An episode has no steps.
    #[error("{}: episode {episode}: has no steps", path.display())]
    NoSteps {
        /// The steps part file.
        path: PathBuf,
        /// The episode.
        episode: i64,
    },
    /// An episode's `frame_index` does not increase, so its steps cannot be placed on a
    /// timeline.
    #[error(
        "{}: episode {episode}: frame_index not increasing at row {row}: {frame} after {previous}",
        path.display()
    )]
    FrameOrder {
        /// The steps part file.
        path: PathBuf,
        /// The episode.
        episode: i64,
        /// The row within the episode (0-based).
        row: usize,
        /// Its `frame_index`.
        frame: i64,
        /// The previous row's `frame_index`.
        previous: i64,
    },
    /// A step's timestamp is NaN or infinite.
    #[error("{}: episode {episode}: frame {frame}: timestamp is {timestamp}", path.display())]
    Timestamp {
        /// The steps part file.
        path: PathBuf,
        /// The episode.
        episode: i64,
        /// The frame.
        frame: i64,
        /// The timestamp found, in seconds.
        timestamp: f64,
    },
    /// A camera's focal length cannot place its image in 3-D.
    #[error("camera focal length fx={fx} fy={fy} is not positive")]
    FocalLength {
        /// Focal length along x, in pixels.
        fx: f32,
        /// Focal length along y, in pixels.
        fy: f32,
    },
    /// The Rerun SDK refused a log call or a sink.
    #[error("rerun")]
    Rerun(#[source] RerunError),
    /// The Rerun SDK refused to build or send the blueprint.
    #[error("rerun: blueprint")]
    Blueprint(#[source] RerunError),
    /// The Rerun SDK built a blueprint without the command that activates it.
    #[error("rerun: blueprint: no activation command")]
    BlueprintActivation,
    /// The Rerun viewer could not be started.
    #[error("rerun: starting the viewer {}", executable.display())]
    Spawn {
        /// The viewer's executable.
        executable: PathBuf,
        /// Rerun's error.
        #[source]
        source: RerunError,
    },
    /// Streaming to a viewer failed or timed out.
    #[error("rerun: streaming to {url}")]
    Stream {
        /// The viewer's URL.
        url: String,
        /// Rerun's error.
        #[source]
        source: RerunError,
    },
    /// Writing the `.rrd` file failed.
    #[error("{}: writing the recording failed", path.display())]
    Encode {
        /// The `.rrd` file.
        path: PathBuf,
        /// Rerun's encoder error.
        #[source]
        source: rerun::external::re_log_encoding::EncodeError,
    },
    /// Reading an `.rrd` file back failed.
    #[error("{}: not a readable .rrd file", path.display())]
    Decode {
        /// The `.rrd` file.
        path: PathBuf,
        /// Rerun's decoder error.
        #[source]
        source: RerunError,
    },
}

impl Error {
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
        source: std::io::Error,
    ) -> Self {
        Error::Io {
            path: path.into(),
            action,
            source,
        }
    }

    pub(crate) fn missing_column(path: impl Into<PathBuf>, column: impl Into<String>) -> Self {
        Error::MissingColumn {
            path: path.into(),
            column: column.into(),
        }
    }

    pub(crate) fn column_type(
        path: impl Into<PathBuf>,
        column: impl Into<String>,
        expected: &'static str,
    ) -> Self {
        Error::ColumnType {
            path: path.into(),
            column: column.into(),
            expected,
        }
    }
}

impl From<rerun::RecordingStreamError> for Error {
    fn from(err: rerun::RecordingStreamError) -> Self {
        Error::Rerun(Box::new(err))
    }
}

impl From<rerun::SerializationError> for Error {
    fn from(err: rerun::SerializationError) -> Self {
        Error::Rerun(Box::new(err))
    }
}
