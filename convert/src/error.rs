//! Typed errors of the conversion stage, each naming the file, topic and time.

use std::path::PathBuf;

/// Result alias of the conversion stage.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong, with the file (and where it applies the topic and time) a user needs to act.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The MCAP container itself is broken (truncated, bad CRC, unclosed chunk, ...).
    #[error("{}: corrupt or truncated MCAP: {source}", path.display())]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },

    /// A message's bytes do not decode as its declared type.
    #[error("{}: topic {topic} at {time_ns} ns: cannot decode {message_type}: {reason}", path.display())]
    Decode {
        path: PathBuf,
        topic: String,
        time_ns: i64,
        message_type: String,
        reason: String,
    },

    /// A topic (or the whole file) uses an encoding or type the converter cannot decode.
    #[error("{}: topic {topic}: unsupported {what}", path.display())]
    Unsupported {
        path: PathBuf,
        topic: String,
        what: String,
    },

    /// A topic the profile requires is not in the recording.
    #[error("{}: no topic {topic} for the {role} (profile {profile}); the file has: {}", path.display(), available.join(", "))]
    MissingTopic {
        path: PathBuf,
        role: String,
        topic: String,
        profile: String,
        available: Vec<String>,
    },

    /// No profile was given and none could be suggested from the topics.
    #[error("{}: no profile given and none fits: {reason}; write one (see `tracekit inspect`) and pass --profile; the file has: {}", path.display(), available.join(", "))]
    NoProfile {
        path: PathBuf,
        reason: String,
        available: Vec<String>,
    },

    /// A required stream is present but holds no usable message.
    #[error("{}: topic {topic}: {reason}", path.display())]
    EmptyStream {
        path: PathBuf,
        topic: String,
        reason: String,
    },

    /// Header stamps of a stream go backwards (or repeat, for camera frames).
    #[error("{}: topic {topic}: clock not monotonic at {time_ns} ns (previous stamp {previous_ns} ns)", path.display())]
    NonMonotonic {
        path: PathBuf,
        topic: String,
        time_ns: i64,
        previous_ns: i64,
    },

    /// A pose or joint value is NaN/infinite or a quaternion is not unit length.
    #[error("{}: topic {topic} at {time_ns} ns: {reason}", path.display())]
    BadValue {
        path: PathBuf,
        topic: String,
        time_ns: i64,
        reason: String,
    },

    /// Fewer than two steps are left.
    #[error("{}: episode too short: {steps} step(s) after alignment and filtering, at least 2 needed", path.display())]
    TooShort { path: PathBuf, steps: usize },

    /// Too many third-view frames could not be matched to the other streams.
    #[error("{}: {dropped} of {total} third-view frames could not be matched within tolerance (more than {limit_percent}%; first at {first_time_ns} ns: {first_reason}); pass --allow-gaps to keep the rest", path.display())]
    TooManyGaps {
        path: PathBuf,
        dropped: usize,
        total: usize,
        limit_percent: f64,
        first_time_ns: i64,
        first_reason: String,
    },

    /// An image could not be decoded or encoded.
    #[error("{}: topic {topic} at {time_ns} ns: image: {reason}", path.display())]
    Image {
        path: PathBuf,
        topic: String,
        time_ns: i64,
        reason: String,
    },

    /// A profile file is unreadable or inconsistent.
    #[error("profile {}: {reason}", path.display())]
    Profile { path: PathBuf, reason: String },

    /// No reader accepts this input.
    #[error("{}: not a recording tracekit can read ({reason})", path.display())]
    UnknownInput { path: PathBuf, reason: String },

    /// A reader-specific failure (ROS bag, HDF5) with its own explanation.
    #[error("{}: {reason}", path.display())]
    Read { path: PathBuf, reason: String },

    /// The recording's cameras differ from the dataset's.
    #[error("{}: cameras {found:?} do not match the dataset's {expected:?}", path.display())]
    CameraMismatch {
        path: PathBuf,
        expected: Vec<String>,
        found: Vec<String>,
    },

    /// Writing the dataset failed.
    #[error("dataset {}: {source}", path.display())]
    Schema {
        path: PathBuf,
        #[source]
        source: tracekit_schema::Error,
    },

    /// A recording failed after some of its steps were written; the open part file had to be
    /// removed, and the run stops.
    #[error(
        "{}: {reason}; the steps already written could not be kept, so the run stopped (the \
         dataset keeps its closed parts: run the same command again to resume)",
        path.display()
    )]
    PartLost { path: PathBuf, reason: String },

    /// Every input failed (or none was given).
    #[error("nothing converted: {failed} input(s) failed, first: {first}")]
    NothingConverted { failed: usize, first: String },
}

impl Error {
    /// Whether the run cannot go on after this error (the dataset being written is affected,
    /// not only one input).
    pub fn is_fatal(&self) -> bool {
        matches!(self, Self::Schema { .. } | Self::PartLost { .. })
    }

    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
