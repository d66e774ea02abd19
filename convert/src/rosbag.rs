//! ROS 1 bags and ROS 2 bag folders through the Python `rosbags` library embedded with pyo3.
//!
//! Reading: [`open_recording`] opens a ROS 1 `.bag` (uncompressed, bz2 or lz4 chunks), a rosbag2
//! folder (`metadata.yaml` with sqlite3 or MCAP storage, split over several files) or a bare
//! `.db3` file, and returns it as a [`Recording`] the conversion core consumes like an MCAP file.
//! The pipeline's [`RosbagReader`] leaves bag folders with MCAP storage to the native MCAP
//! reader ([`crate::mcap::McapRecording::open_bag`]), which is several times faster:
//!
//! ```no_run
//! use std::path::Path;
//! let mut rec = tracekit_convert::open_recording(Path::new("run.bag")).unwrap();
//! let topics = rec.topics().unwrap();
//! for msg in rec.messages(&["/ee_pose".to_string()]).unwrap() {
//!     let msg = msg.unwrap();
//! }
//! ```
//!
//! Writing (used by `tracekit synth --format ros1`):
//! `write_ros1_bag(path: &Path, messages: &[TimedMessage]) -> Result<usize>` and
//! `write_ros1_bag_with(path, messages, Ros1Compression::Lz4)`; the bag is written under a
//! temporary name and renamed, `tf2_msgs/TFMessage` is registered with its standard definition.
//!
//! What real bags need, and what this reader does about it:
//! - Each connection is decoded with the built-in (noetic / latest ROS 2) definition when its
//!   checksum matches, else with the bag's own definitions, else with the built-in one anyway
//!   (old bags whose definition embeds `roslib/Header`).
//! - ROS 1 payloads with bytes past the standard layout (the RealSense SDK's Images) decode; the
//!   count is logged.
//! - rosbag2 folders are read storage file by storage file, matching topics by name and type
//!   (rosbags' own reader also compares QoS strings, which differ between `metadata.yaml` and
//!   the storage file in real bags and then silently yield nothing).
//! - Topics whose definition cannot be parsed (service events) are listed by
//!   [`BagRecording::skipped`] with the reason and never decoded.
//! - A bag with no messages is an error naming the file.
//!
//! Messages cross from Python in batches, so no Python code runs per pixel: a connection with
//! the standard definition as its serialised bytes, decoded here by [`crate::cdr`] (no Python
//! deserialisation); any other as a tuple of scalars and `bytes` (image payloads and numeric
//! arrays through numpy's `tobytes`) that `rosbags` deserialised with the definition that works.

use std::collections::VecDeque;
use std::ffi::CString;
use std::path::{Path, PathBuf};

use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBytes, PyList, PyModule, PyTuple};

use crate::cdr::{self, Wire};
use crate::error::{Error, InputProblem, ReadProblem, Result, UnsupportedKind};
use crate::messages::{
    CameraInfo, CompressedImage, Header, Image, JointState, Message, MessageIter, MessageKind,
    PoseStamped, RawPose, Recording, StdString, TfMessage, TimedMessage, TopicInfo,
    TransformStamped, Truncation,
};
use crate::pipeline::{Reader, Source};
use crate::profile::Profile;
use crate::python::{self, PythonError};

const BRIDGE_SOURCE: &str = include_str!("rosbag.py");
static BRIDGE: PyOnceLock<Py<PyModule>> = PyOnceLock::new();

/// Rows asked from Python per call.
const BATCH_ROWS: usize = 256;
/// Payload bytes per batch at most (images).
const BATCH_BYTES: usize = 32 << 20;

/// The Python half of the bridge, compiled once per process.
fn bridge(py: Python<'_>) -> std::result::Result<&Bound<'_, PyModule>, PythonError> {
    let module = BRIDGE.get_or_try_init(py, || {
        let code = CString::new(BRIDGE_SOURCE)
            .map_err(|e| PythonError::Exception(format!("bridge source: {e}")))?;
        python::module_from_source(
            py,
            &code,
            c"tracekit/rosbag.py",
            c"tracekit_rosbag_bridge",
            "rosbags",
        )
        .map(Bound::unbind)
    })?;
    Ok(module.bind(py))
}

fn read_error(path: &Path, err: PythonError) -> Error {
    Error::Read {
        path: path.to_path_buf(),
        problem: ReadProblem::Python(err),
    }
}

/// What kind of ROS bag a path is, if any.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BagKind {
    /// A ROS 1 `.bag` file.
    Ros1,
    /// A rosbag2 folder with `metadata.yaml`.
    Ros2Folder,
    /// A bare rosbag2 sqlite3 file (`.db3`) without `metadata.yaml`.
    Ros2Db3,
}

impl BagKind {
    /// The kind of `path` by its name and layout (no file is opened). `.mcap` files are not
    /// claimed: the native MCAP reader reads those.
    pub fn detect(path: &Path) -> Option<Self> {
        if path.is_dir() {
            return path
                .join("metadata.yaml")
                .is_file()
                .then_some(Self::Ros2Folder);
        }
        match path.extension().and_then(|e| e.to_str()) {
            Some("bag") => Some(Self::Ros1),
            Some("db3") => Some(Self::Ros2Db3),
            _ => None,
        }
    }
}

/// Whether [`open_recording`] reads `path` (a `.bag`, a `.db3`, or a folder with `metadata.yaml`).
pub fn is_ros_bag(path: &Path) -> bool {
    BagKind::detect(path).is_some()
}

/// Open a ROS bag as a [`Recording`] (see the module docs); a truncated bag is an error.
pub fn open_recording(path: &Path) -> Result<Box<dyn Recording>> {
    open_recording_with(path, false)
}

/// [`open_recording`], salvaging a truncated bag when `salvage` (see [`BagRecording::open_with`]).
pub fn open_recording_with(path: &Path, salvage: bool) -> Result<Box<dyn Recording>> {
    Ok(Box::new(BagRecording::open_with(path, salvage)?))
}

/// The pipeline's ROS bag reader: `.bag` files, `.db3` files and rosbag2 folders.
#[derive(Debug, Clone, Copy, Default)]
pub struct RosbagReader;

impl Reader for RosbagReader {
    fn name(&self) -> &'static str {
        "rosbag"
    }

    /// Not bag folders with MCAP storage: the native MCAP reader reads those.
    fn accepts(&self, path: &Path) -> bool {
        is_ros_bag(path)
            && (path.is_dir() || path.is_file())
            && !crate::rosbag2::is_mcap_folder(path)
    }

    fn open(&self, path: &Path, _profile: Option<&Profile>) -> Result<Source> {
        Ok(Source::Recording(open_recording(path)?))
    }

    fn open_salvaging(
        &self,
        path: &Path,
        _profile: Option<&Profile>,
        salvage: bool,
    ) -> Result<Source> {
        Ok(Source::Recording(open_recording_with(path, salvage)?))
    }
}

/// A topic of a bag the reader will not decode, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedTopic {
    /// The topic.
    pub topic: String,
    /// Its type name.
    pub message_type: String,
    /// Messages on it.
    pub messages: u64,
    /// Why it is not decoded.
    pub reason: String,
}

/// One topic as the bag lists it.
#[derive(Debug, Clone)]
struct BagTopic {
    info: TopicInfo,
    /// Why the topic is not decoded (empty: decodable).
    note: String,
    decodable: bool,
}

/// A ROS 1 or ROS 2 bag opened through rosbags.
pub struct BagRecording {
    path: PathBuf,
    kind: BagKind,
    bag: Py<PyAny>,
    topics: Vec<BagTopic>,
    message_count: u64,
    native: NativeStats,
    /// Where a salvaged bag ends early.
    truncation: Option<Truncation>,
}

/// Messages decoded on the Rust side (connections with the standard definition).
#[derive(Debug, Default)]
struct NativeStats {
    decoded: u64,
    /// Per topic: ROS 1 image messages with bytes past the standard layout.
    trailing: std::collections::BTreeMap<String, u64>,
}

impl std::fmt::Debug for BagRecording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagRecording")
            .field("path", &self.path)
            .field("kind", &self.kind)
            .field("message_count", &self.message_count)
            .finish()
    }
}

impl BagRecording {
    /// Open `path`; errors name the file (not a bag, unreadable, no messages, truncated).
    pub fn open(path: &Path) -> Result<Self> {
        Self::open_with(path, false)
    }

    /// Open `path`, and when its recorder was killed mid-write (a ROS 1 bag without a whole
    /// index, a sqlite3 bag with an un-checkpointed `-wal` file) and `salvage` is set, read a
    /// private repaired copy instead: a ROS 1 bag reindexed up to its last whole message, the
    /// sqlite3 storage with its write-ahead log applied. [`Recording::truncation`] then says
    /// where the bag ends. Without `salvage` such a bag is an error naming the file.
    pub fn open_with(path: &Path, salvage: bool) -> Result<Self> {
        let kind = BagKind::detect(path).ok_or_else(|| Error::UnknownInput {
            path: path.to_path_buf(),
            problem: InputProblem::NotABag,
        })?;
        if !path.exists() {
            return Err(Error::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
        let (bag, raw_topics, message_count, truncation) = python::attach(|py| {
            let module =
                bridge(py).map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
            let bag =
                module.call_method1("open_bag", (path.to_string_lossy().as_ref(), salvage))?;
            let topics: Vec<RawTopic> = bag.call_method0("topics")?.extract()?;
            let count: u64 = bag.call_method0("message_count")?.extract()?;
            let truncation: Option<(String, Option<i64>, String)> =
                bag.getattr("truncation")?.extract()?;
            Ok((bag.unbind(), topics, count, truncation))
        })
        .map_err(|e| match e {
            // a refused truncated bag: the bridge's message says what is wrong
            PythonError::Exception(m) if m.starts_with("TruncatedBag: ") => Error::Read {
                path: path.to_path_buf(),
                problem: ReadProblem::Truncated {
                    text: m["TruncatedBag: ".len()..].to_string(),
                },
            },
            e => read_error(path, e),
        })?;
        let truncation = truncation.and_then(|(file, last, reason)| {
            let truncation = Truncation {
                file: PathBuf::from(file),
                last_message_ns: last?,
                reason,
            };
            tracing::warn!(
                file = %path.display(),
                at_ns = truncation.last_message_ns,
                "truncated: {}",
                truncation.reason
            );
            Some(truncation)
        });
        let topics: Vec<BagTopic> = raw_topics
            .into_iter()
            .map(
                |(topic, message_type, encoding, count, kind, note, first, last)| BagTopic {
                    info: TopicInfo {
                        topic,
                        message_type,
                        encoding,
                        message_count: count,
                        first_log_time_ns: first,
                        last_log_time_ns: last,
                    },
                    decodable: !kind.is_empty(),
                    note,
                },
            )
            .collect();
        let recording = Self {
            path: path.to_path_buf(),
            kind,
            bag,
            topics,
            message_count,
            native: NativeStats::default(),
            truncation,
        };
        if message_count == 0 {
            return Err(Error::Read {
                path: path.to_path_buf(),
                problem: ReadProblem::NoMessages {
                    topics: recording.topics.len(),
                },
            });
        }
        for s in recording.skipped() {
            if s.reason.starts_with("cannot parse") {
                tracing::warn!(file = %path.display(), topic = %s.topic, message_type = %s.message_type, reason = %s.reason, "skipping topic");
            }
        }
        Ok(recording)
    }

    /// The kind of bag.
    pub fn kind(&self) -> BagKind {
        self.kind
    }

    /// Messages in the bag, over all topics.
    pub fn message_count(&self) -> u64 {
        self.message_count
    }

    /// Topics that are not decoded, with the reason: a type the converter does not read, or a
    /// definition rosbags cannot parse.
    pub fn skipped(&self) -> Vec<SkippedTopic> {
        self.topics
            .iter()
            .filter(|t| !t.decodable)
            .map(|t| SkippedTopic {
                topic: t.info.topic.clone(),
                message_type: t.info.message_type.clone(),
                messages: t.info.message_count,
                reason: t.note.clone(),
            })
            .collect()
    }

    /// Decoded messages so far, and per topic the messages that had bytes past their standard
    /// layout (decoded anyway).
    pub fn stats(&self) -> Result<(u64, Vec<(String, u64)>)> {
        python::attach(|py| {
            let stats = self.bag.bind(py).call_method0("stats")?;
            let (decoded, _failed, mut trailing): BridgeStats = stats.extract()?;
            for (topic, n) in &self.native.trailing {
                match trailing.iter_mut().find(|(t, _)| t == topic) {
                    Some(entry) => entry.1 += n,
                    None => trailing.push((topic.clone(), *n)),
                }
            }
            Ok((decoded + self.native.decoded, trailing))
        })
        .map_err(|e| read_error(&self.path, e))
    }
}

/// `Bag.stats()`: decoded count, per-topic failures, per-topic trailing-byte counts.
type BridgeStats = (u64, Vec<(String, u64, String)>, Vec<(String, u64)>);

type RawTopic = (
    String,
    String,
    String,
    u64,
    String,
    String,
    Option<i64>,
    Option<i64>,
);

impl Recording for BagRecording {
    fn path(&self) -> &Path {
        &self.path
    }

    fn topics(&mut self) -> Result<Vec<TopicInfo>> {
        Ok(self.topics.iter().map(|t| t.info.clone()).collect())
    }

    /// Decided when the bag is opened ([`BagRecording::open_with`]).
    fn truncation(&self) -> Option<Truncation> {
        self.truncation.clone()
    }

    fn messages<'a>(&'a mut self, topics: &[String]) -> Result<MessageIter<'a>> {
        for wanted in topics {
            if let Some(t) = self.topics.iter().find(|t| &t.info.topic == wanted)
                && !t.decodable
            {
                return Err(Error::Unsupported {
                    path: self.path.clone(),
                    topic: wanted.clone(),
                    what: UnsupportedKind::BagType {
                        message_type: t.info.message_type.clone(),
                        note: t.note.clone(),
                    },
                });
            }
        }
        python::attach(|py| {
            let list = PyList::new(py, topics)?;
            self.bag.bind(py).call_method1("start", (list,))?;
            Ok(())
        })
        .map_err(|e| read_error(&self.path, e))?;
        let wire = match self.kind {
            BagKind::Ros1 => Wire::Ros1,
            BagKind::Ros2Folder | BagKind::Ros2Db3 => Wire::Cdr,
        };
        Ok(Box::new(BagMessages {
            path: &self.path,
            bag: &self.bag,
            wire,
            native: &mut self.native,
            buffer: VecDeque::new(),
            done: false,
        }))
    }
}

impl Drop for BagRecording {
    fn drop(&mut self) {
        let closed = Python::attach(|py| self.bag.bind(py).call_method0("close").map(|_| ()));
        if let Err(e) = closed {
            tracing::debug!(file = %self.path.display(), error = %e, "closing the bag failed");
        }
    }
}

/// The message iterator of a [`BagRecording`]: pulls batches of rows from Python.
struct BagMessages<'a> {
    path: &'a Path,
    bag: &'a Py<PyAny>,
    wire: Wire,
    native: &'a mut NativeStats,
    buffer: VecDeque<Result<TimedMessage>>,
    done: bool,
}

impl BagMessages<'_> {
    fn fill(&mut self) {
        let path = self.path;
        let result = python::attach(|py| {
            let rows = self
                .bag
                .bind(py)
                .call_method1("next_batch", (BATCH_ROWS, BATCH_BYTES))?;
            let rows = rows.cast_into::<PyList>()?;
            let mut out = Vec::with_capacity(rows.len());
            for row in rows.iter() {
                let row = row.cast_into::<PyTuple>()?;
                let kind = row.get_item(0)?;
                if kind.cast::<pyo3::types::PyString>()?.to_str()? == "raw" {
                    out.push(decode_raw_row(path, self.wire, self.native, &row)?);
                } else {
                    out.push(row_to_message(path, &row)?);
                }
            }
            Ok(out)
        });
        match result {
            Ok(rows) if rows.is_empty() => self.done = true,
            Ok(rows) => self.buffer.extend(rows),
            Err(e) => {
                self.done = true;
                self.buffer.push_back(Err(read_error(path, e)));
            }
        }
    }
}

impl Iterator for BagMessages<'_> {
    type Item = Result<TimedMessage>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.buffer.is_empty() && !self.done {
            self.fill();
        }
        self.buffer.pop_front()
    }
}

fn item<'py, T: for<'a> FromPyObjectOwned<'py>>(
    row: &Bound<'py, PyTuple>,
    i: usize,
) -> PyResult<T> {
    row.get_item(i)?.extract::<T>().map_err(Into::into)
}

fn bytes_item(row: &Bound<'_, PyTuple>, i: usize) -> PyResult<Vec<u8>> {
    let b = row.get_item(i)?.cast_into::<PyBytes>()?;
    Ok(b.as_bytes().to_vec())
}

fn f64s(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect()
}

fn fixed<const N: usize>(v: Vec<f64>, what: &str) -> PyResult<[f64; N]> {
    let len = v.len();
    v.try_into().map_err(|_| {
        pyo3::exceptions::PyValueError::new_err(format!("{what} has {len} values, expected {N}"))
    })
}

fn transform_from(t: &Bound<'_, PyTuple>) -> PyResult<TransformStamped> {
    Ok(TransformStamped {
        header: Header {
            stamp_ns: item(t, 0)?,
            frame_id: item(t, 1)?,
        },
        child_frame_id: item(t, 2)?,
        transform: RawPose {
            position: [item(t, 3)?, item(t, 4)?, item(t, 5)?],
            orientation: [item(t, 6)?, item(t, 7)?, item(t, 8)?, item(t, 9)?],
        },
    })
}

/// A `raw` row (a payload in the standard layout) decoded by [`cdr::decode_counted`], straight
/// from the Python bytes object.
fn decode_raw_row(
    path: &Path,
    wire: Wire,
    native: &mut NativeStats,
    row: &Bound<'_, PyTuple>,
) -> PyResult<Result<TimedMessage>> {
    let topic: String = item(row, 1)?;
    let log_time_ns: i64 = item(row, 2)?;
    let message_type: String = item(row, 3)?;
    let payload = row.get_item(4)?.cast_into::<PyBytes>()?;
    let data = payload.as_bytes();
    let Some(kind) = MessageKind::from_type_name(&message_type) else {
        return Err(pyo3::exceptions::PyValueError::new_err(format!(
            "raw row of a type the decoder does not read: {message_type}"
        )));
    };
    Ok(match cdr::decode_counted(kind, wire, data) {
        Ok((message, used)) => {
            native.decoded += 1;
            if wire == Wire::Ros1 && kind.is_image() && used < data.len() {
                *native.trailing.entry(topic.clone()).or_default() += 1;
            }
            Ok(TimedMessage {
                topic,
                log_time_ns,
                message,
            })
        }
        Err(source) => Err(Error::Cdr {
            path: path.to_path_buf(),
            topic,
            time_ns: log_time_ns,
            message_type,
            source,
        }),
    })
}

/// One Python row (see `rosbag.py`) as a message; an `error` row becomes [`Error::Decode`].
fn row_to_message(path: &Path, row: &Bound<'_, PyTuple>) -> PyResult<Result<TimedMessage>> {
    let kind: String = item(row, 0)?;
    let topic: String = item(row, 1)?;
    let log_time_ns: i64 = item(row, 2)?;
    let header = |i: usize| -> PyResult<Header> {
        Ok(Header {
            stamp_ns: item(row, i)?,
            frame_id: item(row, i + 1)?,
        })
    };
    let message = match kind.as_str() {
        "image" => Message::Image(Image {
            header: header(3)?,
            height: item(row, 5)?,
            width: item(row, 6)?,
            encoding: item(row, 7)?,
            is_bigendian: item::<u8>(row, 8)? != 0,
            step: item(row, 9)?,
            data: bytes_item(row, 10)?,
        }),
        "compressed_image" => Message::CompressedImage(CompressedImage {
            header: header(3)?,
            format: item(row, 5)?,
            data: bytes_item(row, 6)?.into(),
        }),
        "camera_info" => Message::CameraInfo(CameraInfo {
            header: header(3)?,
            height: item(row, 5)?,
            width: item(row, 6)?,
            distortion_model: item(row, 7)?,
            d: item(row, 8)?,
            k: fixed(item(row, 9)?, "CameraInfo K")?,
            r: fixed(item(row, 10)?, "CameraInfo R")?,
            p: fixed(item(row, 11)?, "CameraInfo P")?,
        }),
        "joint_state" => Message::JointState(JointState {
            header: header(3)?,
            name: item(row, 5)?,
            position: f64s(&bytes_item(row, 6)?),
            velocity: f64s(&bytes_item(row, 7)?),
            effort: f64s(&bytes_item(row, 8)?),
        }),
        "pose_stamped" => Message::PoseStamped(PoseStamped {
            header: header(3)?,
            pose: RawPose {
                position: [item(row, 5)?, item(row, 6)?, item(row, 7)?],
                orientation: [item(row, 8)?, item(row, 9)?, item(row, 10)?, item(row, 11)?],
            },
        }),
        "tf" => {
            let list = row.get_item(3)?.cast_into::<PyList>()?;
            let mut transforms = Vec::with_capacity(list.len());
            for t in list.iter() {
                transforms.push(transform_from(&t.cast_into::<PyTuple>()?)?);
            }
            Message::TfMessage(TfMessage { transforms })
        }
        "transform_stamped" => {
            Message::TransformStamped(transform_from(&row.get_item(3)?.cast_into::<PyTuple>()?)?)
        }
        "string" => Message::String(StdString {
            data: item(row, 3)?,
        }),
        "error" => {
            return Ok(Err(Error::Decode {
                path: path.to_path_buf(),
                topic,
                time_ns: log_time_ns,
                message_type: item(row, 3)?,
                reason: item(row, 4)?,
            }));
        }
        other => {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "unknown row kind {other:?}"
            )));
        }
    };
    Ok(Ok(TimedMessage {
        topic,
        log_time_ns,
        message,
    }))
}

/// Chunk compression of a written ROS 1 bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Ros1Compression {
    /// Uncompressed chunks.
    #[default]
    None,
    /// bzip2 chunks.
    Bz2,
    /// LZ4 chunks.
    Lz4,
}

/// Write `messages` as a new ROS 1 bag at `path` (uncompressed chunks); returns the number of
/// messages written. Each topic becomes one connection of its message's ROS 1 type.
pub fn write_ros1_bag(path: &Path, messages: &[TimedMessage]) -> Result<usize> {
    write_ros1_bag_with(path, messages, Ros1Compression::None)
}

/// [`write_ros1_bag`] with a chunk compression.
pub fn write_ros1_bag_with(
    path: &Path,
    messages: &[TimedMessage],
    compression: Ros1Compression,
) -> Result<usize> {
    let compression = match compression {
        Ros1Compression::None => "",
        Ros1Compression::Bz2 => "bz2",
        Ros1Compression::Lz4 => "lz4",
    };
    python::attach(|py| {
        let module =
            bridge(py).map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
        let rows = PyList::empty(py);
        for m in messages {
            rows.append(message_to_row(py, m)?)?;
        }
        let written: usize = module
            .call_method1(
                "write_ros1_bag",
                (path.to_string_lossy().as_ref(), rows, compression),
            )?
            .extract()?;
        Ok(written)
    })
    .map_err(|e| read_error(path, e))
}

fn transform_row<'py>(py: Python<'py>, t: &TransformStamped) -> PyResult<Bound<'py, PyTuple>> {
    let p = t.transform.position;
    let q = t.transform.orientation;
    (
        t.header.stamp_ns,
        t.header.frame_id.as_str(),
        t.child_frame_id.as_str(),
        p[0],
        p[1],
        p[2],
        q[0],
        q[1],
        q[2],
        q[3],
    )
        .into_pyobject(py)
}

fn message_to_row<'py>(py: Python<'py>, m: &TimedMessage) -> PyResult<Bound<'py, PyTuple>> {
    let mut items: Vec<Bound<'py, PyAny>> = Vec::with_capacity(12);
    let kind = match m.message.kind() {
        MessageKind::Image => "image",
        MessageKind::CompressedImage => "compressed_image",
        MessageKind::CameraInfo => "camera_info",
        MessageKind::JointState => "joint_state",
        MessageKind::PoseStamped => "pose_stamped",
        MessageKind::TfMessage => "tf",
        MessageKind::TransformStamped => "transform_stamped",
        MessageKind::String => "string",
    };
    items.push(kind.into_pyobject(py)?.into_any());
    items.push(m.topic.as_str().into_pyobject(py)?.into_any());
    items.push(m.log_time_ns.into_pyobject(py)?.into_any());
    let push_header = |items: &mut Vec<Bound<'py, PyAny>>, h: &Header| -> PyResult<()> {
        items.push(h.stamp_ns.into_pyobject(py)?.into_any());
        items.push(h.frame_id.as_str().into_pyobject(py)?.into_any());
        Ok(())
    };
    let le = |v: &[f64]| {
        PyBytes::new(
            py,
            &v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>(),
        )
        .into_any()
    };
    match &m.message {
        Message::Image(i) => {
            push_header(&mut items, &i.header)?;
            items.push(i.height.into_pyobject(py)?.into_any());
            items.push(i.width.into_pyobject(py)?.into_any());
            items.push(i.encoding.as_str().into_pyobject(py)?.into_any());
            items.push(u8::from(i.is_bigendian).into_pyobject(py)?.into_any());
            items.push(i.step.into_pyobject(py)?.into_any());
            items.push(PyBytes::new(py, &i.data).into_any());
        }
        Message::CompressedImage(i) => {
            push_header(&mut items, &i.header)?;
            items.push(i.format.as_str().into_pyobject(py)?.into_any());
            items.push(PyBytes::new(py, &i.data).into_any());
        }
        Message::CameraInfo(c) => {
            push_header(&mut items, &c.header)?;
            items.push(c.height.into_pyobject(py)?.into_any());
            items.push(c.width.into_pyobject(py)?.into_any());
            items.push(c.distortion_model.as_str().into_pyobject(py)?.into_any());
            items.push(PyList::new(py, &c.d)?.into_any());
            items.push(PyList::new(py, c.k)?.into_any());
            items.push(PyList::new(py, c.r)?.into_any());
            items.push(PyList::new(py, c.p)?.into_any());
        }
        Message::JointState(j) => {
            push_header(&mut items, &j.header)?;
            items.push(PyList::new(py, &j.name)?.into_any());
            items.push(le(&j.position));
            items.push(le(&j.velocity));
            items.push(le(&j.effort));
        }
        Message::PoseStamped(p) => {
            push_header(&mut items, &p.header)?;
            for v in p.pose.position.iter().chain(p.pose.orientation.iter()) {
                items.push(v.into_pyobject(py)?.into_any());
            }
        }
        Message::TfMessage(tf) => {
            let list = PyList::empty(py);
            for t in &tf.transforms {
                list.append(transform_row(py, t)?)?;
            }
            items.push(list.into_any());
        }
        Message::TransformStamped(t) => items.push(transform_row(py, t)?.into_any()),
        Message::String(s) => items.push(s.data.as_str().into_pyobject(py)?.into_any()),
    }
    PyTuple::new(py, items)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bridge_tables_of_standard_definitions_match_rosbags() {
        let mismatches: Vec<String> = python::attach(|py| {
            let module =
                bridge(py).map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
            module.call_method0("standard_mismatches")?.extract()
        })
        .unwrap();
        assert!(mismatches.is_empty(), "{mismatches:?}");
    }
}
