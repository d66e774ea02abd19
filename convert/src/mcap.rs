//! Reading MCAP recordings (ros2/cdr and ros1 profiles) into timestamped messages.
//!
//! The reader streams: it drives the `mcap` crate's sans-io [`MessageReader`] from a buffered
//! file, so at most one (decompressed) chunk is in memory at a time, whatever the recording's
//! length. Chunked and unchunked files, zstd/lz4/uncompressed chunks, with or without summary
//! and indexes all read the same way, in file order (the conversion core sorts streams by
//! time). Only the topics asked for are decoded; other channels are skipped, whatever their
//! encoding. A container error (truncated file, unclosed chunk, bad CRC) ends the stream with
//! [`Error::Mcap`].

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::sans_io::{
    LinearReaderOptions, MessageReadEvent, MessageReader, SummaryReadEvent, SummaryReader,
};

use crate::cdr::{self, Wire};
use crate::error::{Error, Result};
use crate::messages::{MessageIter, MessageKind, Recording, TimedMessage, TopicInfo};

/// Read buffer size: large enough that chunk reads are a few system calls.
const READ_BUFFER: usize = 1 << 20;

/// A raw message: its channel and bytes, before decoding.
#[derive(Debug, Clone)]
pub struct RawMessage {
    pub channel: Arc<mcap::Channel<'static>>,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub sequence: u32,
    pub data: Vec<u8>,
}

/// Streams every message of an MCAP file in file order, undecoded.
pub struct RawMessages {
    path: PathBuf,
    file: BufReader<File>,
    reader: MessageReader,
    failed: bool,
}

impl RawMessages {
    /// Open `path` for streaming.
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
        // No record can be longer than the file: a larger length is corruption, refused before
        // anything is allocated for it.
        let limit = usize::try_from(size).unwrap_or(usize::MAX).max(64);
        let options = LinearReaderOptions::default().with_record_length_limit(limit);
        Ok(Self {
            path: path.to_path_buf(),
            file: BufReader::with_capacity(READ_BUFFER, file),
            reader: MessageReader::new_with_options(options),
            failed: false,
        })
    }

    fn mcap_error(&mut self, source: mcap::McapError) -> Error {
        self.failed = true;
        Error::Mcap {
            path: self.path.clone(),
            source,
        }
    }
}

impl Iterator for RawMessages {
    type Item = Result<RawMessage>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            match self.reader.next_event()? {
                Err(e) => return Some(Err(self.mcap_error(e))),
                Ok(MessageReadEvent::ReadRequest(n)) => {
                    let buf = self.reader.insert(n);
                    match self.file.read(buf) {
                        Ok(read) => self.reader.notify_read(read),
                        Err(e) => {
                            self.failed = true;
                            return Some(Err(Error::io(&self.path, e)));
                        }
                    }
                }
                Ok(MessageReadEvent::Message(m)) => {
                    return Some(Ok(RawMessage {
                        channel: m.channel,
                        log_time_ns: m.log_time,
                        publish_time_ns: m.publish_time,
                        sequence: m.sequence,
                        data: m.data.into_owned(),
                    }));
                }
            }
        }
    }
}

/// How a channel decodes: its kind and wire format, or why it cannot.
#[derive(Debug, Clone)]
enum ChannelCodec {
    Decode(MessageKind, Wire),
    Unsupported(String),
}

fn codec_of(channel: &mcap::Channel<'_>) -> ChannelCodec {
    let type_name = channel
        .schema
        .as_ref()
        .map(|s| s.name.as_str())
        .unwrap_or("");
    let Some(wire) = Wire::from_encoding(&channel.message_encoding) else {
        return ChannelCodec::Unsupported(format!(
            "message encoding {:?} (only ROS 2 \"cdr\" and ROS 1 \"ros1\" are read) for type {type_name:?}",
            channel.message_encoding
        ));
    };
    match MessageKind::from_type_name(type_name) {
        Some(kind) => ChannelCodec::Decode(kind, wire),
        None => ChannelCodec::Unsupported(format!("message type {type_name:?}")),
    }
}

/// An MCAP file as a [`Recording`].
pub struct McapRecording {
    path: PathBuf,
}

impl McapRecording {
    /// Open an MCAP file (checks the magic; the content is read lazily).
    pub fn open(path: impl Into<PathBuf>) -> Result<Self> {
        let path = path.into();
        let mut file = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let mut magic = [0u8; 8];
        let n = read_up_to(&mut file, &mut magic).map_err(|e| Error::io(&path, e))?;
        if n < magic.len() || magic != *mcap::MAGIC {
            return Err(Error::Mcap {
                path,
                source: mcap::McapError::BadMagic,
            });
        }
        Ok(Self { path })
    }

    /// Every message of the file, undecoded, in file order.
    pub fn raw_messages(&self) -> Result<RawMessages> {
        RawMessages::open(&self.path)
    }

    /// The summary section, when the file has one that reads cleanly.
    pub fn summary(&self) -> Option<mcap::Summary> {
        let mut file = File::open(&self.path).ok()?;
        let mut reader = SummaryReader::new();
        while let Some(event) = reader.next_event() {
            match event.ok()? {
                SummaryReadEvent::SeekRequest(pos) => {
                    let at = file.seek(pos).ok()?;
                    reader.notify_seeked(at);
                }
                SummaryReadEvent::ReadRequest(n) => {
                    let read = file.read(reader.insert(n)).ok()?;
                    reader.notify_read(read);
                }
            }
        }
        reader.finish()
    }

    /// Topic names with their type names, from the summary when it lists channels, otherwise
    /// by reading the file.
    pub fn topic_types(&mut self) -> Result<Vec<(String, String)>> {
        if let Some(summary) = self.summary().filter(|s| !s.channels.is_empty()) {
            let mut out: Vec<(String, String)> = summary
                .channels
                .values()
                .map(|c| {
                    (
                        c.topic.clone(),
                        c.schema
                            .as_ref()
                            .map(|s| s.name.clone())
                            .unwrap_or_default(),
                    )
                })
                .collect();
            out.sort();
            out.dedup();
            return Ok(out);
        }
        Ok(self
            .topics()?
            .into_iter()
            .map(|t| (t.topic, t.message_type))
            .collect())
    }
}

fn read_up_to(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut total = 0;
    while total < buf.len() {
        match file.read(&mut buf[total..])? {
            0 => break,
            n => total += n,
        }
    }
    Ok(total)
}

impl Recording for McapRecording {
    fn path(&self) -> &Path {
        &self.path
    }

    /// Reads the whole file (exact counts and time ranges, whatever the summary says).
    fn topics(&mut self) -> Result<Vec<TopicInfo>> {
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        for raw in self.raw_messages()? {
            let raw = raw?;
            let t = i64::try_from(raw.log_time_ns).unwrap_or(i64::MAX);
            let entry = topics
                .entry(raw.channel.topic.clone())
                .or_insert_with(|| TopicInfo {
                    topic: raw.channel.topic.clone(),
                    message_type: raw
                        .channel
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    encoding: raw.channel.message_encoding.clone(),
                    ..TopicInfo::default()
                });
            entry.message_count += 1;
            entry.first_log_time_ns = Some(entry.first_log_time_ns.map_or(t, |f| f.min(t)));
            entry.last_log_time_ns = Some(entry.last_log_time_ns.map_or(t, |l| l.max(t)));
        }
        // Channels without messages are listed too, when the summary names them.
        if let Some(summary) = self.summary() {
            for c in summary.channels.values() {
                topics.entry(c.topic.clone()).or_insert_with(|| TopicInfo {
                    topic: c.topic.clone(),
                    message_type: c
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    encoding: c.message_encoding.clone(),
                    ..TopicInfo::default()
                });
            }
        }
        Ok(topics.into_values().collect())
    }

    fn messages<'a>(&'a mut self, topics: &[String]) -> Result<MessageIter<'a>> {
        Ok(Box::new(DecodedMessages {
            path: self.path.clone(),
            raw: self.raw_messages()?,
            wanted: topics.iter().cloned().collect(),
            codecs: HashMap::new(),
            done: false,
        }))
    }
}

/// Decoded messages of the wanted topics.
struct DecodedMessages {
    path: PathBuf,
    raw: RawMessages,
    wanted: HashSet<String>,
    codecs: HashMap<u16, ChannelCodec>,
    done: bool,
}

impl Iterator for DecodedMessages {
    type Item = Result<TimedMessage>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        loop {
            let raw = match self.raw.next()? {
                Ok(raw) => raw,
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            };
            if !self.wanted.contains(&raw.channel.topic) {
                continue;
            }
            let codec = self
                .codecs
                .entry(raw.channel.id)
                .or_insert_with(|| codec_of(&raw.channel))
                .clone();
            let log_time_ns = i64::try_from(raw.log_time_ns).unwrap_or(i64::MAX);
            let (kind, wire) = match codec {
                ChannelCodec::Decode(kind, wire) => (kind, wire),
                ChannelCodec::Unsupported(what) => {
                    self.done = true;
                    return Some(Err(Error::Unsupported {
                        path: self.path.clone(),
                        topic: raw.channel.topic.clone(),
                        what,
                    }));
                }
            };
            return Some(match cdr::decode(kind, wire, &raw.data) {
                Ok(message) => Ok(TimedMessage {
                    topic: raw.channel.topic.clone(),
                    log_time_ns,
                    message,
                }),
                Err(e) => {
                    self.done = true;
                    Err(Error::Decode {
                        path: self.path.clone(),
                        topic: raw.channel.topic.clone(),
                        time_ns: log_time_ns,
                        message_type: kind.ros2_name().to_string(),
                        reason: e.to_string(),
                    })
                }
            });
        }
    }
}
