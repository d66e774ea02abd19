//! Typed errors of the conversion stage, each naming the file, topic and time. Messages never
//! name command-line flags; a command line adds its own hints by matching the variant.

use std::path::PathBuf;

/// Result alias of the conversion stage.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong, with the file (and where it applies the topic and time) a user needs to act.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },

    /// The MCAP container itself is broken (truncated, bad CRC, unclosed chunk, ...).
    #[error("{}: corrupt or truncated MCAP: {source}", path.display())]
    Mcap {
        /// The MCAP file.
        path: PathBuf,
        /// The mcap reader's error.
        #[source]
        source: mcap::McapError,
    },

    /// A message's bytes do not decode as its declared type in rosbags (the Python reader).
    #[error("{}: topic {topic} at {time_ns} ns: cannot decode {message_type}: {reason}", path.display())]
    Decode {
        /// The recording.
        path: PathBuf,
        /// The message's topic.
        topic: String,
        /// The message's log time, recording clock.
        time_ns: i64,
        /// The declared type (`sensor_msgs/msg/JointState`).
        message_type: String,
        /// The text of the Python exception rosbags raised.
        reason: String,
    },

    /// A message's bytes do not decode as its declared type in the converter's own CDR or ROS 1
    /// decoder.
    #[error("{}: topic {topic} at {time_ns} ns: cannot decode {message_type}: {source}", path.display())]
    Cdr {
        /// The recording.
        path: PathBuf,
        /// The message's topic.
        topic: String,
        /// The message's log time, recording clock.
        time_ns: i64,
        /// The declared type (`sensor_msgs/msg/JointState`).
        message_type: String,
        /// Where and why decoding stopped.
        #[source]
        source: crate::cdr::DecodeError,
    },

    /// A message payload of a bag with per-message zstd compression does not decompress.
    #[error("{}: topic {topic} at {time_ns} ns: cannot decode {message_type}: the zstd-compressed payload does not decompress: {source}", path.display())]
    Decompress {
        /// The recording.
        path: PathBuf,
        /// The message's topic.
        topic: String,
        /// The message's log time, recording clock.
        time_ns: i64,
        /// The declared type.
        message_type: String,
        /// zstd's error.
        #[source]
        source: std::io::Error,
    },

    /// A topic (or the whole file) uses an encoding or type the converter cannot decode.
    #[error("{}: topic {topic}: unsupported {what}", path.display())]
    Unsupported {
        /// The recording.
        path: PathBuf,
        /// The topic, or `(all)` for the whole file.
        topic: String,
        /// The encoding or message type, with what is read instead.
        what: String,
    },

    /// A topic the profile requires is not in the recording.
    #[error("{}: no topic {topic} for the {role} (profile {profile}); the file has: {}", path.display(), available.join(", "))]
    MissingTopic {
        /// The recording.
        path: PathBuf,
        /// What the topic is for (`camera wrist`, `gripper`).
        role: String,
        /// The topic the profile names.
        topic: String,
        /// The profile's name.
        profile: String,
        /// The topics the recording has.
        available: Vec<String>,
    },

    /// No profile was given and none could be suggested from the topics.
    #[error("{}: no profile given and none fits: {reason}; the file has: {}", path.display(), available.join(", "))]
    NoProfile {
        /// The recording.
        path: PathBuf,
        /// Why no profile could be suggested (which role has no or several candidate topics).
        reason: String,
        /// The recording's topics with their message types.
        available: Vec<String>,
    },

    /// A required stream is present but holds no usable message.
    #[error("{}: topic {topic}: {reason}", path.display())]
    EmptyStream {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What is missing (`no image`, `no joint "finger"`).
        reason: String,
    },

    /// Header stamps of a stream go backwards (or repeat, for camera frames).
    #[error("{}: topic {topic}: clock not monotonic at {time_ns} ns (previous stamp {previous_ns} ns)", path.display())]
    NonMonotonic {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The stamp that goes back, recording clock.
        time_ns: i64,
        /// The stamp before it.
        previous_ns: i64,
    },

    /// A pose or joint value is NaN/infinite or a quaternion is not unit length.
    #[error("{}: topic {topic} at {time_ns} ns: {reason}", path.display())]
    BadValue {
        /// The recording.
        path: PathBuf,
        /// The topic (or the stream: `end-effector pose`, `gripper`).
        topic: String,
        /// The message's stamp, recording clock.
        time_ns: i64,
        /// Which value and what is wrong with it.
        reason: String,
    },

    /// Fewer than two steps are left.
    #[error("{}: episode too short: {steps} step(s) after alignment and filtering, at least 2 needed", path.display())]
    TooShort {
        /// The recording.
        path: PathBuf,
        /// Steps left.
        steps: usize,
    },

    /// Too many third-view frames could not be matched to the other streams.
    #[error("{}: {dropped} of {total} third-view frames could not be matched within tolerance (more than {limit_percent}%; first at {first_time_ns} ns: {first_reason})", path.display())]
    TooManyGaps {
        /// The recording.
        path: PathBuf,
        /// Third-view frames left without a match.
        dropped: usize,
        /// Third-view frames read.
        total: usize,
        /// The profile's `max_gap_fraction`, in percent.
        limit_percent: f64,
        /// Stamp of the first unmatched frame, recording clock.
        first_time_ns: i64,
        /// Why it was not matched (which stream had no message within tolerance).
        first_reason: String,
    },

    /// An image could not be decoded or encoded.
    #[error("{}: topic {topic} at {time_ns} ns: image: {reason}", path.display())]
    Image {
        /// The recording.
        path: PathBuf,
        /// The camera's topic (the dataset name, for HDF5).
        topic: String,
        /// The frame's stamp, recording clock (the frame index, for HDF5).
        time_ns: i64,
        /// What is wrong with the image.
        reason: String,
    },

    /// A profile file is not valid TOML or does not have the profile's fields.
    #[error("profile {}: {source}", path.display())]
    ProfileSyntax {
        /// The profile file.
        path: PathBuf,
        /// The TOML parser's error (with line and column).
        #[source]
        source: Box<toml::de::Error>,
    },

    /// A profile parses but is inconsistent.
    #[error("profile {}: {problem}", path.display())]
    Profile {
        /// The profile file (or the profile's name).
        path: PathBuf,
        /// Which rule it breaks.
        problem: ProfileProblem,
    },

    /// No reader accepts this input.
    #[error("{}: not a recording tracekit can read ({reason})", path.display())]
    UnknownInput {
        /// The input.
        path: PathBuf,
        /// Why no reader takes it.
        reason: String,
    },

    /// A reader-specific failure (ROS bag, HDF5) with its own explanation.
    #[error("{}: {reason}", path.display())]
    Read {
        /// The recording.
        path: PathBuf,
        /// The reader's explanation (for ROS bags, the text of the Python exception).
        reason: String,
    },

    /// The temporary copy of a recording's camera frames could not be read back.
    #[error("{}: the temporary copy of its camera frames cannot be read: {source}", path.display())]
    Spill {
        /// The recording.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },

    /// The second read of a recording found the images of fewer steps than the first.
    #[error(
        "{}: the recording changed while it was converted: the second read found the images of \
         {found} of {total} steps",
        path.display()
    )]
    Changed {
        /// The recording.
        path: PathBuf,
        /// Steps whose images the second read found.
        found: usize,
        /// Steps of the episode.
        total: usize,
    },

    /// The temporary copy of a recording's camera frames holds the images of fewer steps than
    /// the first read kept.
    #[error("{}: the images of {found} of {total} steps were found in the first read", path.display())]
    SpillIncomplete {
        /// The recording.
        path: PathBuf,
        /// Steps whose images the copy holds.
        found: usize,
        /// Steps of the episode.
        total: usize,
    },

    /// The recording's cameras differ from the dataset's.
    #[error("{}: cameras {found:?} do not match the dataset's {expected:?}", path.display())]
    CameraMismatch {
        /// The recording.
        path: PathBuf,
        /// The dataset's cameras.
        expected: Vec<String>,
        /// The recording's cameras.
        found: Vec<String>,
    },

    /// Writing the dataset failed.
    #[error("dataset {}: {source}", path.display())]
    Schema {
        /// The dataset folder.
        path: PathBuf,
        /// The dataset writer's error.
        #[source]
        source: tracekit_schema::Error,
    },

    /// A recording failed after some of its steps were written; the open part file had to be
    /// removed, and the run stops.
    #[error(
        "{}: {error}; the steps already written could not be kept, so the run stopped (the \
         dataset keeps its closed parts: run the same command again to resume)",
        path.display()
    )]
    PartLost {
        /// The recording.
        path: PathBuf,
        /// What failed (its text is part of this message).
        error: Box<Error>,
    },

    /// Every input failed (or none was given).
    #[error(
        "nothing converted: {failed} input(s) failed, first: {}",
        first.as_ref().map_or_else(|| "no episode survived the filters".to_string(), |e| e.to_string())
    )]
    NothingConverted {
        /// Inputs that failed.
        failed: usize,
        /// The first failure (its text is part of this message); `None` when no input failed
        /// but the filters left no episode.
        first: Option<std::sync::Arc<Error>>,
    },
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

/// What is inconsistent in a profile.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProfileProblem {
    /// No camera has the role that gives the steps their clock.
    #[error("no camera has role \"third_view\" (the reference clock)")]
    NoThirdView,
    /// Two cameras have the same name.
    #[error("camera names must be unique")]
    DuplicateCamera,
    /// A camera name is empty or has other characters than letters, digits and `_`.
    #[error("camera names must be non-empty and use only letters, digits and _")]
    CameraName,
    /// `[ee_pose]` has neither a topic nor a parent/child pair, or both.
    #[error("[ee_pose] needs either `topic` or both `parent` and `child`")]
    PoseSource,
    /// `[task]` names more than one source.
    #[error("[task] takes one of `text`, `topic`, `file_regex`")]
    TaskSources,
    /// `[task] file_regex` is not a regular expression.
    #[error("[task] file_regex: {0}")]
    FileRegex(regex::Error),
    /// `[gripper]` open and closed are not finite or equal.
    #[error("[gripper] open and closed must be finite and differ")]
    GripperRange,
    /// `[alignment]` tolerances out of range.
    #[error("[alignment] tolerance_periods must be > 0 and max_gap_fraction in [0, 1]")]
    Alignment,
}
