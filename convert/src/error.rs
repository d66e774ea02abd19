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
        what: UnsupportedKind,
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
    #[error("{}: no profile given and none fits: {problem}; the file has: {}", path.display(), available.join(", "))]
    NoProfile {
        /// The recording.
        path: PathBuf,
        /// Why no profile could be suggested (which role has no candidate topic).
        problem: SuggestProblem,
        /// The recording's topics with their message types.
        available: Vec<String>,
    },

    /// A required stream is present but holds no usable message.
    #[error("{}: topic {topic}: {problem}", path.display())]
    EmptyStream {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What is missing (`no image`, `no joint "finger"`).
        problem: StreamProblem,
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
    #[error("{}: topic {topic} at {time_ns} ns: {problem}", path.display())]
    BadValue {
        /// The recording.
        path: PathBuf,
        /// The topic (or the stream: `end-effector pose`, `gripper`).
        topic: String,
        /// The message's stamp, recording clock.
        time_ns: i64,
        /// Which value and what is wrong with it.
        problem: ValueProblem,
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
        first_reason: MatchProblem,
    },

    /// An image could not be decoded or encoded.
    #[error("{}: topic {topic} at {time_ns} ns: image: {problem}", path.display())]
    Image {
        /// The recording.
        path: PathBuf,
        /// The camera's topic (the dataset name, for HDF5).
        topic: String,
        /// The frame's stamp, recording clock (the frame index, for HDF5).
        time_ns: i64,
        /// What is wrong with the image.
        problem: ImageProblem,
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

    /// A part of the dataset being resumed is not whole (a power cut), and some of the
    /// episodes that must be converted again come from recordings this run leaves out.
    #[error(
        "{}: {file} is not whole ({problem}): its episodes and those after it must be converted \
         again, but {} of their recordings are not among this run's inputs ({}); run the \
         command that wrote them again, with every recording it had",
        out.display(),
        missing.len(),
        list_some(missing)
    )]
    PartNotWhole {
        /// The dataset.
        out: PathBuf,
        /// The part, relative to the dataset.
        file: String,
        /// What is wrong with it.
        problem: String,
        /// The sources left out.
        missing: Vec<String>,
    },

    /// No reader accepts this input.
    #[error("{}: not a recording tracekit can read ({problem})", path.display())]
    UnknownInput {
        /// The input.
        path: PathBuf,
        /// Why no reader takes it.
        problem: InputProblem,
    },

    /// A reader-specific failure (ROS bag, bag folder, HDF5) with its own explanation.
    #[error("{}: {problem}", path.display())]
    Read {
        /// The recording (for a bag folder's metadata, `metadata.yaml`).
        path: PathBuf,
        /// What is wrong with it.
        problem: ReadProblem,
    },

    /// A LIBERO file could not be written.
    #[error("{}: {problem}", path.display())]
    LiberoWrite {
        /// The file being written.
        path: PathBuf,
        /// What is wrong with the demos or the options.
        problem: LiberoWriteProblem,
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

/// What encoding or message type a topic (or the whole file) has that the converter cannot
/// decode.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum UnsupportedKind {
    /// An MCAP channel's message encoding is neither ROS 2 CDR nor ROS 1.
    #[error(
        "message encoding {encoding:?} (only ROS 2 \"cdr\" and ROS 1 \"ros1\" are read) for type {message_type:?}"
    )]
    Encoding {
        /// The channel's message encoding.
        encoding: String,
        /// The channel's schema name.
        message_type: String,
    },
    /// No topic of the recording has an encoding the converter reads.
    #[error(
        "message encodings {} (only ROS 2 \"cdr\" and ROS 1 \"ros1\" are read)",
        encodings.join(", ")
    )]
    Encodings {
        /// The encodings the recording's topics use, sorted, each once.
        encodings: Vec<String>,
    },
    /// An MCAP channel's message type is not one the converter decodes.
    #[error("message type {message_type:?}")]
    MessageType {
        /// The channel's schema name.
        message_type: String,
    },
    /// A ROS bag topic's message type is not decoded by the rosbags bridge.
    #[error("message type {message_type} ({note})")]
    BagType {
        /// The declared type.
        message_type: String,
        /// Why the bridge does not decode it, in the bridge's words (it can quote rosbags' own
        /// message, so it stays text).
        note: String,
    },
    /// A camera topic carries messages that are not images.
    #[error("message type {kind:?} for a camera")]
    CameraMessage {
        /// The kind of message found.
        kind: crate::messages::MessageKind,
    },
    /// The end-effector pose topic carries messages that are not poses or transforms.
    #[error("message type {kind:?} for the end-effector pose")]
    PoseMessage {
        /// The kind of message found.
        kind: crate::messages::MessageKind,
    },
}

/// Why no profile could be suggested from a recording's topics.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SuggestProblem {
    /// No topic carries images.
    #[error("no image topic (sensor_msgs CompressedImage or Image)")]
    NoImage,
    /// The only image topic looks like a wrist camera.
    #[error("only a wrist camera; no third-view image topic")]
    OnlyWrist,
    /// No topic carries poses or transforms.
    #[error("no end-effector pose topic (geometry_msgs PoseStamped or TransformStamped)")]
    NoPose,
}

/// What a required stream lacks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum StreamProblem {
    /// A camera topic holds no image.
    #[error("no image")]
    NoImage,
    /// The pose topic holds no pose.
    #[error("no end-effector pose")]
    NoPose,
    /// The transform topics never give the profile's parent -> child transform.
    #[error("no transform {parent} -> {child}")]
    NoTransform {
        /// The parent frame.
        parent: String,
        /// The child frame.
        child: String,
    },
    /// The gripper topic never names the profile's joint.
    #[error("no joint {joint:?} (joints seen: {})", seen.join(", "))]
    NoJoint {
        /// The joint the profile names.
        joint: String,
        /// The joint names the topic has.
        seen: Vec<String>,
    },
    /// The task topic holds no (non-empty) label.
    #[error("no task label")]
    NoTask,
}

/// What is wrong with a pose or joint value.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ValueProblem {
    /// A pose has a NaN or infinite component.
    #[error(
        "pose is not finite: position {:?}, orientation {:?}",
        pose.position,
        pose.orientation
    )]
    PoseNotFinite {
        /// The pose as read (position m, orientation quaternion xyzw).
        pose: Box<crate::messages::RawPose>,
    },
    /// A pose is finite but not a valid rigid transform (a quaternion far from unit length).
    #[error("{0}")]
    Pose(#[source] Box<tracekit_schema::Error>),
    /// The gripper value is NaN or infinite.
    #[error("gripper value {value} is not finite")]
    Gripper {
        /// The value.
        value: f64,
    },
    /// A JointState names the gripper joint but gives it no position.
    #[error("joint {joint} has no position")]
    NoJointPosition {
        /// The joint.
        joint: String,
    },
    /// The gripper joint's position is NaN or infinite.
    #[error("joint {joint} position is {value}")]
    JointPosition {
        /// The joint.
        joint: String,
        /// The position.
        value: f64,
    },
}

/// Why a third-view frame could not be matched to the other streams.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MatchProblem {
    /// Another camera has no frame close enough.
    #[error(
        "camera {camera} has no frame within {:.1} ms ({tolerance_periods} of its {:.1} ms period)",
        *tolerance_ns as f64 * 1e-6,
        *period_ns as f64 * 1e-6
    )]
    CameraFrame {
        /// The camera.
        camera: String,
        /// The tolerance, ns.
        tolerance_ns: i64,
        /// The tolerance in the camera's frame periods.
        tolerance_periods: f64,
        /// The camera's frame period, ns.
        period_ns: i64,
    },
    /// There is no pose at all.
    #[error("no pose")]
    NoPose,
    /// The frame lies before the first or after the last pose.
    #[error("outside the pose stream ({first_ns} .. {last_ns} ns): not extrapolated")]
    OutsidePoses {
        /// The first pose's stamp, recording clock.
        first_ns: i64,
        /// The last pose's stamp.
        last_ns: i64,
    },
    /// The poses around the frame are too far apart to interpolate.
    #[error("pose stream has a gap {from_ns} .. {to_ns} ns")]
    PoseGap {
        /// The pose before the frame.
        from_ns: i64,
        /// The pose after it.
        to_ns: i64,
    },
    /// There is no gripper state at all.
    #[error("no gripper state")]
    NoGripper,
    /// The frame lies before the first gripper state.
    #[error("before the first gripper state at {first_ns} ns")]
    BeforeGripper {
        /// The first gripper state's stamp.
        first_ns: i64,
    },
}

/// What is wrong with an image.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImageProblem {
    /// A raw image has an encoding the converter does not read.
    #[error("unsupported raw image encoding {encoding:?}")]
    RawEncoding {
        /// The message's `encoding`.
        encoding: String,
    },
    /// A raw image's buffer is shorter than its size and row step need (or it is empty).
    #[error("{width}x{height} {encoding} image with step {step} needs {needed} bytes, has {found}")]
    RawBuffer {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// The message's `encoding`.
        encoding: String,
        /// The message's row step, bytes (0: packed).
        step: u32,
        /// Bytes the image needs.
        needed: usize,
        /// Bytes the buffer has.
        found: usize,
    },
    /// The packed pixels do not fill the image's size.
    #[error("image buffer size mismatch")]
    SizeMismatch,
    /// The image crate could not encode the frame.
    #[error("{0}")]
    Encode(#[source] Box<image::ImageError>),
    /// A compressed image is neither JPEG nor PNG.
    #[error("unsupported compressed format {format:?} (JPEG and PNG are stored)")]
    CompressedFormat {
        /// The message's `format`.
        format: String,
    },
    /// Neither the camera info nor the image header gives the image's size.
    #[error("cannot read the image size")]
    NoSize,
}

/// Why no reader takes an input.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum InputProblem {
    /// A folder holds no file or folder a reader accepts.
    #[error("the folder holds no recording")]
    EmptyFolder,
    /// No reader accepts the file's type.
    #[error("no reader for this file type (MCAP files end in .mcap)")]
    NoReader,
    /// The ROS bag reader was given something that is not a bag.
    #[error("not a ROS bag: expected a .bag file, a .db3 file or a folder with metadata.yaml")]
    NotABag,
    /// The MCAP reader was given a bag folder of another storage.
    #[error("storage {storage:?}: the MCAP reader reads bags with MCAP storage")]
    Storage {
        /// The folder's `storage_identifier`.
        storage: String,
    },
}

/// What is wrong with a recording, as its reader found it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadProblem {
    /// The rosbags bridge failed: the venv or the import (typed), or an exception Python
    /// raised (its text).
    #[error("{0}")]
    Python(#[source] crate::python::PythonError),
    /// A truncated bag was refused (salvaging is off, or nothing whole is left).
    #[error("{text}")]
    Truncated {
        /// The bridge's explanation, which quotes rosbags' own error text.
        text: String,
    },
    /// The bag declares topics but holds no message.
    #[error("the bag holds no messages ({topics} topic(s) declared, 0 messages)")]
    NoMessages {
        /// Topics declared.
        topics: usize,
    },
    /// A bag folder's `metadata.yaml` lacks what the reader needs.
    #[error("{0}")]
    Metadata(MetadataProblem),
    /// A storage file `metadata.yaml` lists is not in the folder.
    #[error("metadata.yaml lists {}, which is not in the folder", file.display())]
    ListedFileMissing {
        /// The storage file.
        file: PathBuf,
    },
    /// A LIBERO / robomimic file's layout is not what the reader needs.
    #[error("{0}")]
    Hdf5(Hdf5Problem),
    /// A dataset of a LIBERO / robomimic demo is unreadable or has the wrong shape or values.
    #[error("{dataset}: {problem}")]
    Hdf5Dataset {
        /// The dataset's path in the file (`data/demo_0/obs/ee_pos`).
        dataset: String,
        /// What is wrong with it.
        problem: DatasetProblem,
    },
}

/// What a bag folder's `metadata.yaml` lacks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MetadataProblem {
    /// No `storage_identifier`.
    #[error("no storage_identifier")]
    NoStorage,
    /// No storage file listed.
    #[error("relative_file_paths lists no storage file")]
    NoFiles,
    /// A compression other than rosbag2's zstd.
    #[error(
        "compression_mode {mode:?} with compression_format {format:?} is not supported (rosbag2 writes zstd)"
    )]
    Compression {
        /// `compression_mode`, lower case.
        mode: String,
        /// `compression_format`, lower case.
        format: String,
    },
}

/// What is wrong with the groups and attributes of a LIBERO / robomimic HDF5 file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Hdf5Problem {
    /// The file is not HDF5 (or is damaged).
    #[error("not a readable HDF5 file: {0}")]
    NotHdf5(#[source] Box<hdf5_pure::Error>),
    /// The file has no `data` group.
    #[error("no group `data` (not a robomimic/LIBERO file): {0}")]
    NoDataGroup(#[source] Box<hdf5_pure::Error>),
    /// The groups of `data` cannot be listed.
    #[error("cannot list data/: {0}")]
    ListDemos(#[source] Box<hdf5_pure::Error>),
    /// `data` holds no `demo_N` group.
    #[error("data/ holds no demo_N group")]
    NoDemos,
    /// A demo group cannot be opened.
    #[error("no group data/{demo}: {source}")]
    NoDemo {
        /// The demo (`demo_0`).
        demo: String,
        /// The HDF5 reader's error.
        #[source]
        source: Box<hdf5_pure::Error>,
    },
    /// The attributes of a group cannot be read.
    #[error("{group}: attributes: {source}")]
    Attributes {
        /// The group (`data/`, `data/demo_0`).
        group: String,
        /// The HDF5 reader's error.
        #[source]
        source: Box<hdf5_pure::Error>,
    },
    /// A demo has no `model_file` attribute (the MJCF model with the camera).
    #[error("data/{demo} has no model_file attribute")]
    NoModelFile {
        /// The demo.
        demo: String,
    },
    /// A demo's `model_file` has no usable `agentview` camera.
    #[error("data/{demo} model_file: {source}")]
    Model {
        /// The demo.
        demo: String,
        /// What is wrong with the model.
        #[source]
        source: Box<crate::mjcf::MjcfError>,
    },
    /// Neither `problem_info` nor the file name gives a task label.
    #[error(
        "no task label: no problem_info attribute with language_instruction, and the file name gives none"
    )]
    NoTask,
    /// A demo has no `obs` group (a raw robosuite demo).
    #[error(
        "data/{demo} has no obs group (a raw robosuite demo holds only simulator states; tracekit reads LIBERO / robomimic files with observations)"
    )]
    NoObservations {
        /// The demo.
        demo: String,
    },
    /// A demo's `obs` group has none of the names a required stream is stored under.
    #[error("data/{demo}/obs has none of {}", names.join(", "))]
    NoStream {
        /// The demo.
        demo: String,
        /// The dataset names looked for (LIBERO's, then robomimic's).
        names: Vec<String>,
    },
}

/// What is wrong with one dataset of a LIBERO / robomimic demo.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetProblem {
    /// The shape cannot be read.
    #[error("shape: {0}")]
    Shape(#[source] Box<hdf5_pure::Error>),
    /// The values cannot be read.
    #[error("{0}")]
    Values(#[source] Box<hdf5_pure::Error>),
    /// A per-step value stream has the wrong shape.
    #[error(
        "shape {shape:?}, expected ({steps}, {})",
        columns.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(" or ")
    )]
    ValueShape {
        /// The shape found.
        shape: Vec<u64>,
        /// Steps of the demo.
        steps: usize,
        /// The column counts accepted.
        columns: Vec<usize>,
    },
    /// A value is NaN or infinite.
    #[error("non-finite value at step {step} (column {column})")]
    NotFinite {
        /// The step.
        step: usize,
        /// The column.
        column: usize,
    },
    /// A frame stream does not have the shape `(T, H, W, 3)`.
    #[error("shape {shape:?}, expected (T, H, W, 3) uint8 frames")]
    FrameShape {
        /// The shape found.
        shape: Vec<u64>,
    },
    /// A frame stream holds another number of bytes than its shape says.
    #[error("{bytes} bytes for shape {shape:?}")]
    FrameBytes {
        /// Bytes read.
        bytes: usize,
        /// The shape.
        shape: Vec<u64>,
    },
    /// The third view has no frame.
    #[error("no frames")]
    NoFrames,
}

/// Why a LIBERO file cannot be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LiberoWriteProblem {
    /// The third-view camera has no pose in the robot base frame.
    #[error("the agentview camera needs base_from_camera")]
    NoCameraPose,
    /// The frame rate is zero, negative or not finite.
    #[error("fps must be positive, got {fps}")]
    Fps {
        /// The frame rate given.
        fps: f64,
    },
    /// A demo has no step.
    #[error("a demo needs at least one step")]
    EmptyDemo,
    /// A step's image sizes or joint count differ from the demo's first step.
    #[error("{demo} step {step}: image sizes or joint count differ from step 0")]
    StepMismatch {
        /// The demo (`demo_0`).
        demo: String,
        /// The step.
        step: usize,
    },
    /// [`crate::LiberoWriter::finish`] was called before any demo.
    #[error("no demo written")]
    NoDemo,
    /// The HDF5 writer failed.
    #[error("encoding HDF5: {0}")]
    Encode(#[source] Box<hdf5_pure::Error>),
}

/// The first three of `items`, and how many more.
fn list_some(items: &[String]) -> String {
    let mut text = items
        .iter()
        .take(3)
        .map(String::as_str)
        .collect::<Vec<_>>()
        .join(", ");
    if items.len() > 3 {
        text.push_str(&format!(" and {} more", items.len() - 3));
    }
    text
}
