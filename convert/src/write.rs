//! Writing ROS 2 MCAP recordings (CDR encoders with their ros2msg schemas), used by the synthetic recorder.
//!
//! A recording written here looks like one a ROS 2 rig records with `ros2 bag record -s mcap`:
//! profile `ros2`, one schema per message type with encoding `ros2msg` whose text is the full
//! message definition followed by every dependency (`MSG: pkg/Type` blocks separated by `=`
//! lines, as rosbag2 writes them), channels with message encoding `cdr`, and payloads in
//! little-endian CDR with the 4-byte encapsulation header. The Python `mcap-ros2-support` and
//! `rosbags` readers decode these files, and so does the converter's own reader.
//!
//! ```no_run
//! use tracekit_convert::messages::StdString;
//! use tracekit_convert::{McapRecorder, RecorderOptions};
//! let file = std::fs::File::create("episode.mcap")?;
//! let mut rec = McapRecorder::new(std::io::BufWriter::new(file), &RecorderOptions::new())?;
//! rec.write("/task", 1_000, &StdString { data: "poke the lion".into() })?;
//! rec.finish()?;
//! # Ok::<(), tracekit_convert::WriteError>(())
//! ```

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use crate::messages::Message;

/// Errors of writing a recording.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    /// The MCAP writer failed.
    #[error("writing MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// Writing the file failed.
    #[error("writing recording: {0}")]
    Io(#[from] std::io::Error),
    /// A topic got a message of another type than its first.
    #[error("topic {topic} was registered with type {registered}, not {given}")]
    TypeMismatch {
        /// The topic.
        topic: String,
        /// The type of its first message.
        registered: String,
        /// The type of this one.
        given: String,
    },
}

/// Result of the writers in this module.
pub type Result<T, E = WriteError> = std::result::Result<T, E>;

/// A little-endian CDR (XCDR1, `CDR_LE`) serialiser. Alignment is relative to the first byte
/// after the encapsulation header, as ROS 2 (Fast DDS, Cyclone) does.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// A buffer holding the encapsulation header (CDR little endian, no options).
    pub fn new() -> Self {
        CdrWriter {
            buf: vec![0x00, 0x01, 0x00, 0x00],
        }
    }

    /// A writer with room for `capacity` payload bytes.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + 4);
        buf.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - 4;
        let pad = (n - offset % n) % n;
        self.buf.extend(std::iter::repeat_n(0u8, pad));
    }

    /// Appends a byte.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// Appends a bool as one byte.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    /// Appends a little-endian i32, 4-aligned.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// Appends a little-endian u32, 4-aligned.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// Appends a little-endian f64, 8-aligned.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence or string length. Lengths above `u32::MAX` cannot be represented in CDR;
    /// the messages written here are far below that (an image of 4 GB is not a message).
    fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// A string: length including the terminating NUL, the bytes, the NUL.
    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.len(b.len());
        self.buf.extend_from_slice(b);
    }

    /// `float64[]`.
    pub fn f64_seq(&mut self, v: &[f64]) {
        self.len(v.len());
        self.f64_array(v);
    }

    /// `float64[N]` (no length prefix).
    pub fn f64_array(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    /// `string[]`.
    pub fn string_seq(&mut self, v: &[String]) {
        self.len(v.len());
        for s in v {
            self.string(s);
        }
    }

    /// Sequence length of a sequence of structures.
    pub fn seq_len(&mut self, n: usize) {
        self.len(n);
    }

    /// The serialised message, header included.
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }
}

/// A ROS 2 message type this module can write.
pub trait Ros2Message {
    /// `pkg/msg/Type`, the MCAP schema name.
    const TYPE_NAME: &'static str;
    /// The `ros2msg` schema text: the definition and its dependencies.
    fn definition() -> String;
    /// Serialise the fields (after the encapsulation header).
    fn encode(&self, w: &mut CdrWriter);
    /// A payload size hint for the buffer.
    fn size_hint(&self) -> usize {
        64
    }
    /// The complete CDR payload.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(self.size_hint());
        self.encode(&mut w);
        w.into_bytes()
    }
}

/// The ROS 2 schemas (`ros2msg` text) and CDR encodings of the converter's message types.
pub mod ros2 {
    use super::{CdrWriter, Ros2Message};
    use crate::messages::{
        CameraInfo, CompressedImage, Header, Image, JointState, PoseStamped, RawPose, StdString,
        TfMessage, TransformStamped,
    };

    const SEPARATOR: &str =
        "================================================================================";

    /// Joins a main definition with its dependencies the way rosbag2 writes `ros2msg` schemas.
    fn with_deps(main: &str, deps: &[(&str, &str)]) -> String {
        let mut out = String::from(main.trim_end());
        out.push('\n');
        for (name, text) in deps {
            out.push_str(SEPARATOR);
            out.push('\n');
            out.push_str("MSG: ");
            out.push_str(name);
            out.push('\n');
            out.push_str(text.trim_end());
            out.push('\n');
        }
        out
    }

    const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec");
    const HEADER: (&str, &str) = (
        "std_msgs/Header",
        "builtin_interfaces/Time stamp\nstring frame_id",
    );
    const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z");
    const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z");
    const QUATERNION: (&str, &str) = (
        "geometry_msgs/Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    );
    const POSE: (&str, &str) = (
        "geometry_msgs/Pose",
        "Point position\nQuaternion orientation",
    );
    const TRANSFORM: (&str, &str) = (
        "geometry_msgs/Transform",
        "Vector3 translation\nQuaternion rotation",
    );
    const TRANSFORM_STAMPED: (&str, &str) = (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\nTransform transform",
    );
    const ROI: (&str, &str) = (
        "sensor_msgs/RegionOfInterest",
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify",
    );

    /// `builtin_interfaces/Time` of a nanosecond stamp: (sec, nanosec); negative stamps
    /// clamp to 0, stamps past 2038 to `i32::MAX` seconds.
    pub fn time_from_ns(ns: i64) -> (i32, u32) {
        let ns = ns.max(0);
        (
            i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            (ns % 1_000_000_000) as u32,
        )
    }

    fn header(w: &mut CdrWriter, h: &Header) {
        let (sec, nanosec) = time_from_ns(h.stamp_ns);
        w.i32(sec);
        w.u32(nanosec);
        w.string(&h.frame_id);
    }

    fn pose(w: &mut CdrWriter, p: &RawPose) {
        w.f64_array(&p.position);
        w.f64_array(&p.orientation);
    }

    /// `sensor_msgs/msg/CompressedImage`.
    impl Ros2Message for CompressedImage {
        const TYPE_NAME: &'static str = "sensor_msgs/msg/CompressedImage";
        fn definition() -> String {
            with_deps(
                "std_msgs/Header header\nstring format\nuint8[] data",
                &[HEADER, TIME],
            )
        }
        fn encode(&self, w: &mut CdrWriter) {
            header(w, &self.header);
            w.string(&self.format);
            w.bytes(&self.data);
        }
        fn size_hint(&self) -> usize {
            self.data.len() + 64
        }
    }

    /// `sensor_msgs/msg/Image`.
    impl Ros2Message for Image {
        const TYPE_NAME: &'static str = "sensor_msgs/msg/Image";
        fn definition() -> String {
            with_deps(
                "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
                 uint8 is_bigendian\nuint32 step\nuint8[] data",
                &[HEADER, TIME],
            )
        }
        fn encode(&self, w: &mut CdrWriter) {
            header(w, &self.header);
            w.u32(self.height);
            w.u32(self.width);
            w.string(&self.encoding);
            w.u8(u8::from(self.is_bigendian));
            w.u32(self.step);
            w.bytes(&self.data);
        }
        fn size_hint(&self) -> usize {
            self.data.len() + 64
        }
    }

    /// `sensor_msgs/msg/CameraInfo`; binning 0 and an empty region of interest (full image).
    impl Ros2Message for CameraInfo {
        const TYPE_NAME: &'static str = "sensor_msgs/msg/CameraInfo";
        fn definition() -> String {
            with_deps(
                "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n\
                 float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n\
                 uint32 binning_y\nRegionOfInterest roi",
                &[HEADER, TIME, ROI],
            )
        }
        fn encode(&self, w: &mut CdrWriter) {
            header(w, &self.header);
            w.u32(self.height);
            w.u32(self.width);
            w.string(&self.distortion_model);
            w.f64_seq(&self.d);
            w.f64_array(&self.k);
            w.f64_array(&self.r);
            w.f64_array(&self.p);
            w.u32(0); // binning_x
            w.u32(0); // binning_y
            for _ in 0..4 {
                w.u32(0); // roi x_offset, y_offset, height, width
            }
            w.bool(false); // roi do_rectify
        }
        fn size_hint(&self) -> usize {
            400
        }
    }

    /// `geometry_msgs/msg/PoseStamped`.
    impl Ros2Message for PoseStamped {
        const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseStamped";
        fn definition() -> String {
            with_deps(
                "std_msgs/Header header\nPose pose",
                &[HEADER, TIME, POSE, POINT, QUATERNION],
            )
        }
        fn encode(&self, w: &mut CdrWriter) {
            header(w, &self.header);
            pose(w, &self.pose);
        }
    }

    /// `sensor_msgs/msg/JointState`.
    impl Ros2Message for JointState {
        const TYPE_NAME: &'static str = "sensor_msgs/msg/JointState";
        fn definition() -> String {
            with_deps(
                "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n\
                 float64[] effort",
                &[HEADER, TIME],
            )
        }
        fn encode(&self, w: &mut CdrWriter) {
            header(w, &self.header);
            w.string_seq(&self.name);
            w.f64_seq(&self.position);
            w.f64_seq(&self.velocity);
            w.f64_seq(&self.effort);
        }
    }

    /// `geometry_msgs/msg/TransformStamped`.
    impl Ros2Message for TransformStamped {
        const TYPE_NAME: &'static str = "geometry_msgs/msg/TransformStamped";
        fn definition() -> String {
            with_deps(
                TRANSFORM_STAMPED.1,
                &[HEADER, TIME, TRANSFORM, VECTOR3, QUATERNION],
            )
        }
        fn encode(&self, w: &mut CdrWriter) {
            header(w, &self.header);
            w.string(&self.child_frame_id);
            pose(w, &self.transform);
        }
    }

    /// `tf2_msgs/msg/TFMessage`.
    impl Ros2Message for TfMessage {
        const TYPE_NAME: &'static str = "tf2_msgs/msg/TFMessage";
        fn definition() -> String {
            with_deps(
                "geometry_msgs/TransformStamped[] transforms",
                &[
                    TRANSFORM_STAMPED,
                    HEADER,
                    TIME,
                    TRANSFORM,
                    VECTOR3,
                    QUATERNION,
                ],
            )
        }
        fn encode(&self, w: &mut CdrWriter) {
            w.seq_len(self.transforms.len());
            for t in &self.transforms {
                header(w, &t.header);
                w.string(&t.child_frame_id);
                pose(w, &t.transform);
            }
        }
    }

    /// `std_msgs/msg/String`.
    impl Ros2Message for StdString {
        const TYPE_NAME: &'static str = "std_msgs/msg/String";
        fn definition() -> String {
            "string data\n".to_string()
        }
        fn encode(&self, w: &mut CdrWriter) {
            w.string(&self.data);
        }
    }
}

/// Options of [`McapRecorder`].
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    compression: Option<mcap::Compression>,
    chunk_size: u64,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            compression: Some(mcap::Compression::Zstd),
            chunk_size: 1 << 20,
        }
    }
}

impl RecorderOptions {
    /// zstd chunks of 1 MiB, as `ros2 bag record` with the `zstd_fast` preset writes them.
    pub fn new() -> Self {
        Self::default()
    }

    /// `None` writes uncompressed chunks.
    pub fn compression(mut self, compression: Option<mcap::Compression>) -> Self {
        self.compression = compression;
        self
    }

    /// Target uncompressed chunk size in bytes.
    pub fn chunk_size(mut self, bytes: u64) -> Self {
        self.chunk_size = bytes;
        self
    }
}

/// Writes ROS 2 messages into an MCAP file: schemas and channels are registered on a topic's
/// first message; messages get per-channel sequence numbers. Call [`McapRecorder::finish`]:
/// without it the file has no summary and footer.
pub struct McapRecorder<W: Write + Seek> {
    inner: mcap::Writer<W>,
    /// topic -> (channel id, type name, next sequence number)
    channels: BTreeMap<String, (u16, &'static str, u32)>,
    /// type name -> schema id
    schemas: BTreeMap<&'static str, u16>,
}

impl<W: Write + Seek> McapRecorder<W> {
    /// Starts an MCAP file on `writer`.
    pub fn new(writer: W, options: &RecorderOptions) -> Result<Self> {
        // One compression thread: the output is then independent of the machine's core count
        // (byte-identical files per seed), and callers parallelise over files instead.
        let opts = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(options.compression)
            .chunk_size(Some(options.chunk_size))
            .compression_threads(0);
        Ok(McapRecorder {
            inner: opts.create(writer)?,
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
        })
    }

    /// [`Self::write`] of any decoded message.
    pub fn write_message(&mut self, topic: &str, time_ns: u64, msg: &Message) -> Result<()> {
        match msg {
            Message::CompressedImage(m) => self.write(topic, time_ns, m),
            Message::Image(m) => self.write(topic, time_ns, m),
            Message::CameraInfo(m) => self.write(topic, time_ns, m),
            Message::PoseStamped(m) => self.write(topic, time_ns, m),
            Message::TransformStamped(m) => self.write(topic, time_ns, m),
            Message::TfMessage(m) => self.write(topic, time_ns, m),
            Message::JointState(m) => self.write(topic, time_ns, m),
            Message::String(m) => self.write(topic, time_ns, m),
        }
    }

    /// Writes `msg` on `topic` with log and publish time `time_ns` (nanoseconds on the
    /// recording clock).
    pub fn write<M: Ros2Message>(&mut self, topic: &str, time_ns: u64, msg: &M) -> Result<()> {
        let channel = match self.channels.get_mut(topic) {
            Some(c) => c,
            None => {
                let schema_id = match self.schemas.get(M::TYPE_NAME) {
                    Some(&id) => id,
                    None => {
                        let id = self.inner.add_schema(
                            M::TYPE_NAME,
                            "ros2msg",
                            M::definition().as_bytes(),
                        )?;
                        self.schemas.insert(M::TYPE_NAME, id);
                        id
                    }
                };
                let mut metadata = BTreeMap::new();
                metadata.insert(
                    "offered_qos_profiles".to_string(),
                    qos_profile(topic).to_string(),
                );
                let id = self.inner.add_channel(schema_id, topic, "cdr", &metadata)?;
                self.channels
                    .entry(topic.to_string())
                    .or_insert((id, M::TYPE_NAME, 0))
            }
        };
        if channel.1 != M::TYPE_NAME {
            return Err(WriteError::TypeMismatch {
                topic: topic.to_string(),
                registered: channel.1.to_string(),
                given: M::TYPE_NAME.to_string(),
            });
        }
        let header = mcap::records::MessageHeader {
            channel_id: channel.0,
            sequence: channel.2,
            log_time: time_ns,
            publish_time: time_ns,
        };
        channel.2 = channel.2.wrapping_add(1);
        self.inner.write_to_known_channel(&header, &msg.to_cdr())?;
        Ok(())
    }

    /// Writes the summary and footer and returns the underlying writer.
    pub fn finish(mut self) -> Result<W> {
        self.inner.finish()?;
        Ok(self.inner.into_inner())
    }
}

/// The QoS rosbag2 records: latched (transient local) for static transforms and one-shot
/// labels, volatile otherwise.
fn qos_profile(topic: &str) -> &'static str {
    let latched = topic == "/tf_static" || topic == "/task" || topic.ends_with("/outcome");
    if latched {
        "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n  avoid_ros_namespace_conventions: false"
    } else {
        "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n  avoid_ros_namespace_conventions: false"
    }
}

#[cfg(test)]
mod tests {
    use super::ros2::*;
    use super::*;
    use crate::messages::{Header, PoseStamped, RawPose, StdString, TfMessage};

    #[test]
    fn cdr_aligns_after_the_encapsulation_header() {
        let msg = PoseStamped {
            header: Header {
                stamp_ns: 1_500_000_001,
                frame_id: "base".into(),
            },
            pose: RawPose {
                position: [1.0, 2.0, 3.0],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
        };
        let b = msg.to_cdr();
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(i32::from_le_bytes(b[4..8].try_into().unwrap()), 1);
        assert_eq!(
            u32::from_le_bytes(b[8..12].try_into().unwrap()),
            500_000_001
        );
        // "base\0": length 5 at body offset 8, chars to body offset 17, then f64 at 24.
        assert_eq!(u32::from_le_bytes(b[12..16].try_into().unwrap()), 5);
        assert_eq!(&b[16..21], b"base\0");
        assert_eq!(f64::from_le_bytes(b[28..36].try_into().unwrap()), 1.0);
        assert_eq!(b.len(), 4 + 24 + 7 * 8);
    }

    #[test]
    fn encodings_decode_with_the_converters_cdr_reader() {
        use crate::cdr::{Wire, decode};
        use crate::messages::{
            CameraInfo, CompressedImage, JointState, Message, MessageKind, TransformStamped,
        };
        let header = Header {
            stamp_ns: 42_000_000_007,
            frame_id: "base".into(),
        };
        let pose = RawPose {
            position: [0.5, -0.25, 0.125],
            orientation: [0.0, 1.0, 0.0, 0.0],
        };
        let cases: Vec<(MessageKind, Vec<u8>, Message)> = vec![
            {
                let m = PoseStamped {
                    header: header.clone(),
                    pose,
                };
                (
                    MessageKind::PoseStamped,
                    m.to_cdr(),
                    Message::PoseStamped(m),
                )
            },
            {
                let m = CompressedImage {
                    header: header.clone(),
                    format: "jpeg".into(),
                    data: vec![1, 2, 3, 4, 5].into(),
                };
                (
                    MessageKind::CompressedImage,
                    m.to_cdr(),
                    Message::CompressedImage(m),
                )
            },
            {
                let m = JointState {
                    header: header.clone(),
                    name: vec!["gripper_finger_joint".into()],
                    position: vec![0.04],
                    velocity: vec![0.0],
                    effort: vec![],
                };
                (MessageKind::JointState, m.to_cdr(), Message::JointState(m))
            },
            {
                let m = TfMessage {
                    transforms: vec![TransformStamped {
                        header: header.clone(),
                        child_frame_id: "third_view_optical".into(),
                        transform: pose,
                    }],
                };
                (MessageKind::TfMessage, m.to_cdr(), Message::TfMessage(m))
            },
            {
                let m = StdString {
                    data: "put the zebra in the red box".into(),
                };
                (MessageKind::String, m.to_cdr(), Message::String(m))
            },
            {
                let m = CameraInfo {
                    header: header.clone(),
                    width: 320,
                    height: 240,
                    distortion_model: "plumb_bob".into(),
                    d: vec![0.0; 5],
                    k: [250.0, 0.0, 159.5, 0.0, 250.0, 119.5, 0.0, 0.0, 1.0],
                    r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    p: [
                        250.0, 0.0, 159.5, 0.0, 0.0, 250.0, 119.5, 0.0, 0.0, 0.0, 1.0, 0.0,
                    ],
                };
                (MessageKind::CameraInfo, m.to_cdr(), Message::CameraInfo(m))
            },
        ];
        for (kind, bytes, expected) in cases {
            assert_eq!(
                decode(kind, Wire::Cdr, &bytes).unwrap(),
                expected,
                "{kind:?}"
            );
        }
    }

    #[test]
    fn definitions_list_every_dependency_once() {
        let def = TfMessage::definition();
        for dep in [
            "MSG: geometry_msgs/TransformStamped",
            "MSG: std_msgs/Header",
            "MSG: builtin_interfaces/Time",
            "MSG: geometry_msgs/Transform",
            "MSG: geometry_msgs/Vector3",
            "MSG: geometry_msgs/Quaternion",
        ] {
            let line = format!("{dep}\n");
            assert_eq!(def.matches(line.as_str()).count(), 1, "{dep} in {def}");
        }
        assert!(def.starts_with("geometry_msgs/TransformStamped[] transforms\n===="));
    }

    #[test]
    fn time_splits_nanoseconds() {
        assert_eq!(
            time_from_ns(1_700_000_000_123_456_789),
            (1_700_000_000, 123_456_789)
        );
        assert_eq!(time_from_ns(-5), (0, 0));
    }

    #[test]
    fn recorder_refuses_a_second_type_on_a_topic() {
        let mut rec =
            McapRecorder::new(std::io::Cursor::new(Vec::new()), &RecorderOptions::new()).unwrap();
        rec.write("/task", 1, &StdString { data: "x".into() })
            .unwrap();
        let err = rec.write("/task", 2, &PoseStamped::default()).unwrap_err();
        assert!(matches!(err, WriteError::TypeMismatch { .. }), "{err}");
        let bytes = rec.finish().unwrap().into_inner();
        assert_eq!(&bytes[..8], b"\x89MCAP0\r\n");
    }
}
