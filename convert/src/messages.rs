//! Decoded ROS messages the converter understands (images, camera info, poses, joint states,
//! TF, strings), independent of the recording format, and the [`Recording`] trait every reader
//! implements.
//!
//! # How readers plug into the conversion core
//!
//! A reader (MCAP in [`crate::mcap`], ROS bags and HDF5 in their own modules) has one job:
//! turn a file into [`TimedMessage`]s of the types below. Everything after that (choosing
//! topics by profile, time alignment, state and action, the no-op and failed-demo filters, the
//! summary, resume and errors) is done by the core ([`crate::align`], [`crate::episode`],
//! [`crate::pipeline`]) identically for every reader.
//!
//! - A message-based reader implements [`Recording`]: its `path`, its `topics` (name, type,
//!   count, time range) and `messages(topics)`, an iterator of `Result<TimedMessage>` for the
//!   topics the profile names. The iterator may yield messages in file order; the core sorts
//!   each stream by time itself, so readers need not. Topics of types this module does not
//!   know are listed by `topics` (with [`TopicInfo::kind`] `None`) but never yielded.
//! - A reader whose episodes are already per-step arrays (LIBERO / robomimic HDF5) skips the
//!   message layer and hands the core ready-made frames: [`crate::episode::RawEpisode`]
//!   (one pose, gripper value and encoded image per camera per frame). See
//!   [`crate::pipeline::Source`].
//!
//! Times are nanoseconds on the recording clock: `stamp_ns` is a message's header stamp (the
//! sensor time), `log_time_ns` the time the recorder logged it.

use std::path::Path;

use bytes::Bytes;

use crate::error::Result;

/// `std_msgs/Header`: the sensor time and the coordinate frame of a message.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    /// Header stamp, nanoseconds (sec * 1e9 + nanosec).
    pub stamp_ns: i64,
    /// Coordinate frame of the data.
    pub frame_id: String,
}

/// `sensor_msgs/CompressedImage`: encoded image bytes (JPEG or PNG) as the camera sent them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompressedImage {
    /// Stamp and camera frame.
    pub header: Header,
    /// `"jpeg"`, `"png"`, or a ROS 2 image_transport string such as `"rgb8; jpeg compressed bgr8"`.
    pub format: String,
    /// The encoded bytes (a view of the message they came in: cloning them copies nothing).
    pub data: Bytes,
}

/// `sensor_msgs/Image`: raw pixels.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Image {
    /// Stamp and camera optical frame.
    pub header: Header,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, `mono16`, ...
    pub encoding: String,
    /// Whether multi-byte pixels are big-endian.
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    /// Pixel rows, `step` bytes each.
    pub data: Vec<u8>,
}

/// `sensor_msgs/CameraInfo` (the fields the converter uses).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfo {
    /// Stamp and camera optical frame.
    pub header: Header,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`, or empty.
    pub distortion_model: String,
    /// Distortion coefficients of `distortion_model`.
    pub d: Vec<f64>,
    /// Row-major 3x3 intrinsic matrix.
    pub k: [f64; 9],
    /// Row-major 3x3 rectification matrix.
    pub r: [f64; 9],
    /// Row-major 3x4 projection matrix.
    pub p: [f64; 12],
}

/// A position and an xyzw quaternion as the message carries them (not yet validated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawPose {
    /// x, y, z, metres.
    pub position: [f64; 3],
    /// x, y, z, w
    pub orientation: [f64; 4],
}

impl Default for RawPose {
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

/// `geometry_msgs/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseStamped {
    /// Stamp and the frame the pose is in.
    pub header: Header,
    /// The pose in `header.frame_id`.
    pub pose: RawPose,
}

/// `geometry_msgs/TransformStamped`: `header.frame_id` is the parent, `child_frame_id` the child;
/// the transform is `parent_from_child`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// `parent_from_child`.
    pub transform: RawPose,
}

/// `tf2_msgs/TFMessage` (ROS 1: `tf/tfMessage`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms, each with its own stamp.
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/JointState`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointState {
    /// Stamp.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (rad or m), one per name or empty.
    pub position: Vec<f64>,
    /// Velocities, one per name or empty.
    pub velocity: Vec<f64>,
    /// Efforts, one per name or empty.
    pub effort: Vec<f64>,
}

/// `std_msgs/String`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StdString {
    /// The text.
    pub data: String,
}

/// The message types the converter reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MessageKind {
    /// `sensor_msgs/CompressedImage`.
    CompressedImage,
    /// `sensor_msgs/Image`.
    Image,
    /// `sensor_msgs/CameraInfo`.
    CameraInfo,
    /// `geometry_msgs/PoseStamped`.
    PoseStamped,
    /// `geometry_msgs/TransformStamped`.
    TransformStamped,
    /// `tf2_msgs/TFMessage` (ROS 1 `tf/tfMessage`).
    TfMessage,
    /// `sensor_msgs/JointState`.
    JointState,
    /// `std_msgs/String`.
    String,
}

impl MessageKind {
    /// The kind of a ROS type name, ROS 2 (`sensor_msgs/msg/Image`) or ROS 1 (`sensor_msgs/Image`)
    /// spelling; `None` for a type the converter does not read.
    pub fn from_type_name(name: &str) -> Option<Self> {
        let name = name.trim();
        let (package, rest) = name.split_once('/')?;
        let short = rest.strip_prefix("msg/").unwrap_or(rest);
        Some(match (package, short) {
            ("sensor_msgs", "CompressedImage") => Self::CompressedImage,
            ("sensor_msgs", "Image") => Self::Image,
            ("sensor_msgs", "CameraInfo") => Self::CameraInfo,
            ("sensor_msgs", "JointState") => Self::JointState,
            ("geometry_msgs", "PoseStamped") => Self::PoseStamped,
            ("geometry_msgs", "TransformStamped") => Self::TransformStamped,
            ("tf2_msgs", "TFMessage") | ("tf", "tfMessage") => Self::TfMessage,
            ("std_msgs", "String") => Self::String,
            _ => return None,
        })
    }

    /// The ROS 2 type name (`sensor_msgs/msg/Image`).
    pub fn ros2_name(self) -> &'static str {
        match self {
            Self::CompressedImage => "sensor_msgs/msg/CompressedImage",
            Self::Image => "sensor_msgs/msg/Image",
            Self::CameraInfo => "sensor_msgs/msg/CameraInfo",
            Self::PoseStamped => "geometry_msgs/msg/PoseStamped",
            Self::TransformStamped => "geometry_msgs/msg/TransformStamped",
            Self::TfMessage => "tf2_msgs/msg/TFMessage",
            Self::JointState => "sensor_msgs/msg/JointState",
            Self::String => "std_msgs/msg/String",
        }
    }

    /// Image-carrying kinds.
    pub fn is_image(self) -> bool {
        matches!(self, Self::CompressedImage | Self::Image)
    }
}

/// One decoded message.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// An encoded image.
    CompressedImage(CompressedImage),
    /// Raw pixels.
    Image(Image),
    /// Camera intrinsics.
    CameraInfo(CameraInfo),
    /// A stamped pose.
    PoseStamped(PoseStamped),
    /// A stamped transform.
    TransformStamped(TransformStamped),
    /// A batch of transforms.
    TfMessage(TfMessage),
    /// Joint positions.
    JointState(JointState),
    /// A text.
    String(StdString),
}

impl Message {
    /// Its type.
    pub fn kind(&self) -> MessageKind {
        match self {
            Self::CompressedImage(_) => MessageKind::CompressedImage,
            Self::Image(_) => MessageKind::Image,
            Self::CameraInfo(_) => MessageKind::CameraInfo,
            Self::PoseStamped(_) => MessageKind::PoseStamped,
            Self::TransformStamped(_) => MessageKind::TransformStamped,
            Self::TfMessage(_) => MessageKind::TfMessage,
            Self::JointState(_) => MessageKind::JointState,
            Self::String(_) => MessageKind::String,
        }
    }

    /// The header, for the kinds that carry one.
    pub fn header(&self) -> Option<&Header> {
        match self {
            Self::CompressedImage(m) => Some(&m.header),
            Self::Image(m) => Some(&m.header),
            Self::CameraInfo(m) => Some(&m.header),
            Self::PoseStamped(m) => Some(&m.header),
            Self::TransformStamped(m) => Some(&m.header),
            Self::JointState(m) => Some(&m.header),
            Self::TfMessage(_) | Self::String(_) => None,
        }
    }
}

/// A decoded message with the topic it came on and the time the recorder logged it.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedMessage {
    /// The topic.
    pub topic: String,
    /// The time the recorder logged it, nanoseconds, recording clock.
    pub log_time_ns: i64,
    /// The decoded message.
    pub message: Message,
}

impl TimedMessage {
    /// The sensor time: the header stamp when the message has a non-zero one, else the log time.
    pub fn stamp_ns(&self) -> i64 {
        match self.message.header() {
            Some(h) if h.stamp_ns != 0 => h.stamp_ns,
            _ => self.log_time_ns,
        }
    }
}

/// A topic of a recording as a reader lists it.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct TopicInfo {
    /// The topic name.
    pub topic: String,
    /// The type name as the file spells it (`sensor_msgs/msg/Image`).
    pub message_type: String,
    /// The message encoding (`cdr`, `ros1`, `json`, ...).
    pub encoding: String,
    /// Messages on the topic.
    pub message_count: u64,
    /// Log time of the first message, nanoseconds.
    pub first_log_time_ns: Option<i64>,
    /// Log time of the last message, nanoseconds.
    pub last_log_time_ns: Option<i64>,
}

impl TopicInfo {
    /// The kind the converter can decode this topic as, if any.
    pub fn kind(&self) -> Option<MessageKind> {
        MessageKind::from_type_name(&self.message_type)
    }

    /// Messages per second over the topic's time range (None with fewer than two messages).
    pub fn rate_hz(&self) -> Option<f64> {
        let (first, last) = (self.first_log_time_ns?, self.last_log_time_ns?);
        if self.message_count < 2 || last <= first {
            return None;
        }
        Some((self.message_count - 1) as f64 / ((last - first) as f64 * 1e-9))
    }
}

/// Messages of a recording, decoded, in the order the reader finds them.
pub type MessageIter<'a> = Box<dyn Iterator<Item = Result<TimedMessage>> + Send + 'a>;

/// A recording one reader opened: what the conversion core consumes. See the module docs.
pub trait Recording: Send {
    /// The file (or bag folder) the recording was read from; errors name it.
    fn path(&self) -> &Path;

    /// Every topic with its type, encoding, message count and time range.
    fn topics(&mut self) -> Result<Vec<TopicInfo>>;

    /// The topics with their types, encodings and message counts, as cheaply as the format
    /// allows (from an index or summary; time ranges may be missing): what choosing a profile
    /// needs. By default [`Recording::topics`].
    fn listed_topics(&mut self) -> Result<Vec<TopicInfo>> {
        self.topics()
    }

    /// Whether reading the camera topics a second time costs no more than keeping the first
    /// read's frames on disk (an uncompressed file: a second read is a copy from the page
    /// cache). The conversion core then reads them again instead (see [`crate::spill`]).
    fn rereads_cheaply(&self) -> bool {
        false
    }

    /// The decoded messages of `topics` (other topics are skipped, not decoded). Topics of a
    /// type the decoder does not support give an error naming the topic when they are asked for.
    fn messages<'a>(&'a mut self, topics: &[String]) -> Result<MessageIter<'a>>;

    /// The first message of `topic` (`None` when it has none), read as cheaply as the format
    /// allows, without reading ahead: what choosing a profile looks at. By default the first
    /// of [`Recording::messages`].
    fn first_message(&mut self, topic: &str) -> Option<Result<TimedMessage>> {
        match self.messages(&[topic.to_string()]) {
            Ok(mut messages) => messages.next(),
            Err(e) => Some(Err(e)),
        }
    }

    /// Whether a file that ends early (a recorder killed mid-write) yields its whole messages
    /// and then ends, instead of an error. Readers that cannot tell keep failing.
    fn set_salvage(&mut self, _salvage: bool) {}

    /// Where the last read found the recording to end early, when it was salvaged.
    fn truncation(&self) -> Option<Truncation> {
        None
    }
}

/// A recording that ends before its writer finished it.
#[derive(Debug, Clone, PartialEq)]
pub struct Truncation {
    /// The file that ends early (a split bag's storage file).
    pub file: std::path::PathBuf,
    /// Log time of the last whole message, nanoseconds.
    pub last_message_ns: i64,
    /// What the reader found where the file ends.
    pub reason: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_in_both_spellings() {
        assert_eq!(
            MessageKind::from_type_name("sensor_msgs/msg/CompressedImage"),
            Some(MessageKind::CompressedImage)
        );
        assert_eq!(
            MessageKind::from_type_name("sensor_msgs/Image"),
            Some(MessageKind::Image)
        );
        assert_eq!(
            MessageKind::from_type_name("tf/tfMessage"),
            Some(MessageKind::TfMessage)
        );
        assert_eq!(MessageKind::from_type_name("foxglove.PoseInFrame"), None);
        assert_eq!(MessageKind::from_type_name("sensor_msgs/msg/Imu"), None);
        for kind in [
            MessageKind::CompressedImage,
            MessageKind::TfMessage,
            MessageKind::String,
        ] {
            assert_eq!(MessageKind::from_type_name(kind.ros2_name()), Some(kind));
        }
    }

    #[test]
    fn stamp_falls_back_to_log_time() {
        let mut m = TimedMessage {
            topic: "/a".into(),
            log_time_ns: 5,
            message: Message::String(StdString::default()),
        };
        assert_eq!(m.stamp_ns(), 5);
        m.message = Message::PoseStamped(PoseStamped {
            header: Header {
                stamp_ns: 7,
                frame_id: "base".into(),
            },
            pose: RawPose::default(),
        });
        assert_eq!(m.stamp_ns(), 7);
    }
}
