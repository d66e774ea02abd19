//! Typed errors of the synthetic recorder. Messages never name command-line flags; a command
//! line adds its own hints by matching the variant.

use std::path::PathBuf;

/// What went wrong while generating recordings.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A task label is not one of the two families or names an item the catalogue lacks.
    #[error("unknown task {label:?}: expected \"poke the X\" or \"put the X in the Y\" with X one of {objects} and Y one of {receptacles}", objects = crate::scene::OBJECTS.iter().map(|k| k.name).collect::<Vec<_>>().join(", "), receptacles = crate::scene::RECEPTACLES.iter().map(|k| k.name).collect::<Vec<_>>().join(", "))]
    BadTask {
        /// The label as given.
        label: String,
    },
    /// The items of a task do not fit on the table without overlapping.
    #[error("no room on the table for the items of {task:?}")]
    NoRoom {
        /// The task's label.
        task: String,
    },
    /// An option of [`crate::SynthOptions`] is out of its range.
    #[error("invalid option: {option} {value} {rule}")]
    OutOfRange {
        /// The option.
        option: SynthOption,
        /// Its value, as given.
        value: String,
        /// What it must be (`is outside 5..60`, `must be at least 1`).
        rule: &'static str,
    },
    /// More held-out combinations were asked for than the tasks allow.
    #[error(
        "invalid option: {asked} held-out combinations asked for, but the tasks allow only {found} unseen object/receptacle combinations"
    )]
    TooFewCombinations {
        /// Combinations asked for.
        asked: usize,
        /// Unseen object/receptacle pairs the tasks allow.
        found: usize,
    },
    /// An environment was reset with a step budget of 0.
    #[error("the step budget must be positive")]
    ZeroBudget,
    /// An environment step got an action with a NaN or infinite value.
    #[error("the action {action:?} is not finite")]
    ActionNotFinite {
        /// The action (delta position xyz m, delta rotation axis-angle rad, gripper).
        action: [f64; 7],
    },
    /// A message was written to, or a close asked of, a recording already finished.
    #[error("{} is already finished", path.display())]
    Finished {
        /// The recording.
        path: PathBuf,
    },
    /// A file or folder could not be created, written or renamed. The message names the file
    /// and the action; the operating system's error is the source (printed after it by `{:#}`).
    #[error("{}: {action}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done (`opening`, `creating`, `renaming`, ...).
        action: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Writing a recording's messages failed.
    #[error("{path}: {source}")]
    Recording {
        /// The recording being written.
        path: PathBuf,
        /// The recorder's error.
        #[source]
        source: tracekit_convert::WriteError,
    },
    /// Writing `ground_truth.parquet` failed.
    #[error("{path}: {source}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The Parquet writer's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// The ground-truth table could not be built.
    #[error("building the ground-truth table: {0}")]
    Arrow(#[from] arrow::error::ArrowError),
    /// Writing a file through the schema crate failed.
    #[error(transparent)]
    File(#[from] tracekit_schema::Error),
    /// A frame could not be encoded.
    #[error("encoding a frame: {0}")]
    Image(#[from] image::ImageError),
    /// `scenes.json` could not be serialised or parsed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// Writing a recording through the converter's writers (ROS 1 bags, LIBERO HDF5) failed.
    #[error("{path}: {source}")]
    Convert {
        /// The recording.
        path: PathBuf,
        /// The converter's error.
        #[source]
        source: Box<tracekit_convert::Error>,
    },
    /// A staged LIBERO array does not have the size its `meta.json` gives.
    #[error("{}: {found} bytes staged, {expected} expected", path.display())]
    Staged {
        /// The staged file.
        path: PathBuf,
        /// The size `meta.json`'s frames and image size give, in bytes.
        expected: usize,
        /// The file's size in bytes.
        found: usize,
    },
    /// The output folder already holds recordings.
    #[error("{path} already holds recordings; choose an empty directory")]
    NotEmpty {
        /// The output folder.
        path: PathBuf,
    },
}

/// An option of [`crate::SynthOptions`] that has a range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum SynthOption {
    /// [`crate::SynthOptions::episodes`].
    Episodes,
    /// [`crate::SynthOptions::fps`], Hz.
    Fps,
    /// [`crate::SynthOptions::size`], pixels.
    Size,
    /// [`crate::SynthOptions::fail_rate`].
    FailRate,
    /// [`crate::SynthOptions::n_tasks`].
    Tasks,
    /// [`crate::SynthOptions::jpeg_quality`].
    JpegQuality,
    /// [`crate::SynthOptions::noise`].
    Noise,
    /// The offset of [`crate::SynthOptions::camera_move`], metres.
    CameraMove,
    /// The camera jitter of [`crate::SynthOptions::look`], metres.
    CameraJitter,
}

impl std::fmt::Display for SynthOption {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Episodes => "episodes",
            Self::Fps => "frame rate",
            Self::Size => "image size",
            Self::FailRate => "fail rate",
            Self::Tasks => "tasks",
            Self::JpegQuality => "JPEG quality",
            Self::Noise => "noise",
            Self::CameraMove => "camera-move offset",
            Self::CameraJitter => "camera jitter",
        })
    }
}

/// Result of the synthetic recorder.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Error {
        let path = path.into();
        move |source| Error::Io {
            path,
            action,
            source,
        }
    }
}
