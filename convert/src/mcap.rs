//! Reading MCAP recordings (ros2/cdr and ros1 profiles) into timestamped messages: bare `.mcap`
//! files, and ROS 2 bag folders with MCAP storage (split over several files, payloads or files
//! zstd-compressed; see [`crate::rosbag2`]).
//!
//! The reader streams: it drives the `mcap` crate's sans-io [`MessageReader`] from a buffered
//! file, so at most one (decompressed) chunk is in memory at a time, whatever the recording's
//! length. A whole file (its summary reads) with compressed chunks is read differently: its
//! chunks are decompressed ahead of their consumer, a window of them at once, one thread each,
//! while the messages of the chunk before are handed out (a few chunks in memory; the messages
//! come out in the same order). Chunked and unchunked files, zstd/lz4/uncompressed chunks, with or without summary
//! and indexes all read the same way, in file order (the conversion core sorts streams by
//! time). Only the topics asked for are decoded; other channels are skipped, whatever their
//! encoding. A container error (truncated file, unclosed chunk, bad CRC) ends the stream with
//! [`Error::Mcap`].

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use bytes::Bytes;
use mcap::read::ChannelAccumulator;
use mcap::records::{MessageHeader, SchemaHeader, op};
use mcap::sans_io::{
    LinearReadEvent, LinearReader, LinearReaderOptions, MessageReadEvent, MessageReader,
    SummaryReadEvent, SummaryReader,
};

use crate::cdr::{self, Wire};
use crate::error::{Error, InputProblem, ReadProblem, Result, UnsupportedKind};
use crate::messages::{MessageIter, MessageKind, Recording, TimedMessage, TopicInfo, Truncation};
use crate::rosbag2::{BagMetadata, Compression};

/// Read buffer size: large enough that chunk reads are a few system calls.
const READ_BUFFER: usize = 1 << 20;

/// Read buffer size where whole records are read ([`ParallelChunks`]): the small records come
/// a buffer at a time, a chunk (larger) is read past the buffer, into its own.
const RECORD_READ_BUFFER: usize = 64 << 10;

/// The longest record a per-file compressed bag may hold (4 GiB: far above any image, below
/// what a corrupt length field would ask for).
const MAX_RECORD_BYTES: usize = 1 << 32;

/// A raw message: its channel and bytes, before decoding.
#[derive(Debug, Clone)]
pub struct RawMessage {
    /// The channel (topic, encoding, schema).
    pub channel: Arc<mcap::Channel<'static>>,
    /// Which of the recording's files it came from (0 for a bare file; split bags count up).
    pub file: usize,
    /// Log time, nanoseconds.
    pub log_time_ns: u64,
    /// Publish time, nanoseconds.
    pub publish_time_ns: u64,
    /// Sequence number the writer gave it.
    pub sequence: u32,
    /// The encoded message: a view of the chunk it was decompressed into, not a copy.
    pub data: Bytes,
}

/// Streams every message of an MCAP file, or of the files of a split bag in order, in file
/// order, undecoded.
pub struct RawMessages {
    files: Vec<PathBuf>,
    compression: Compression,
    /// Where a truncated file is reported, when salvaging (see [`RawMessages::salvage`]).
    salvage: Option<Arc<Mutex<Option<Truncation>>>>,
    /// Log time of the last message yielded.
    last_log_time_ns: Option<u64>,
    /// Only messages of these topics are copied out of the reader (all when `None`).
    only: Option<HashSet<String>>,
    /// Index of the file being read; `files.len()` when done.
    current: usize,
    input: Option<Box<dyn Read + Send>>,
    reader: Engine,
    /// Whether compressed chunks may be decompressed ahead ([`Engine::Parallel`]).
    parallel: bool,
    failed: bool,
}

/// How the current file is read.
enum Engine {
    /// The `mcap` crate's reader: one record after the other, chunks decompressed as they
    /// come (streaming, so a truncated chunk still gives its first messages).
    Linear(MessageReader),
    /// Whole compressed chunks a window at a time, decompressed in parallel: for files that
    /// end with their summary (not truncated) and have compressed chunks.
    Parallel(ParallelChunks),
}

impl RawMessages {
    /// Open `path` for streaming.
    pub fn open(path: &Path) -> Result<Self> {
        Self::open_files(vec![path.to_path_buf()], Compression::None, true)
    }

    /// `parallel`: whether compressed chunks may be decompressed ahead, in parallel (else one
    /// at a time, as they are reached: for a read that stops after a message or two).
    fn open_files(files: Vec<PathBuf>, compression: Compression, parallel: bool) -> Result<Self> {
        let mut raw = Self {
            files,
            compression,
            parallel,
            salvage: None,
            last_log_time_ns: None,
            only: None,
            current: 0,
            input: None,
            reader: Engine::Linear(MessageReader::new()),
            failed: false,
        };
        raw.open_current()?;
        Ok(raw)
    }

    /// Open the file at `current` (nothing when past the last).
    fn open_current(&mut self) -> Result<()> {
        let Some(path) = self.files.get(self.current) else {
            self.input = None;
            return Ok(());
        };
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
        // Chunks are decompressed in parallel only where the file is whole (its summary
        // reads, so it cannot end inside a chunk) and they are compressed at all.
        let parallel = self.parallel
            && self.compression != Compression::FileZstd
            && chunk_window() > 1
            && read_summary(path)
                .is_some_and(|s| s.chunk_indexes.iter().any(|c| !c.compression.is_empty()));
        let (input, limit): (Box<dyn Read + Send>, usize) = match self.compression {
            Compression::FileZstd => {
                let decoder =
                    zstd::stream::read::Decoder::new(file).map_err(|e| Error::io(path, e))?;
                // The decompressed size is unknown: bound records by what a message can be, so
                // a corrupt length fails instead of asking for an unbounded buffer.
                (Box::new(decoder), MAX_RECORD_BYTES)
            }
            Compression::None | Compression::MessageZstd => {
                // Whole records are read into buffers of their size when in parallel: a small
                // buffer, so that a chunk's bytes go from the kernel into its buffer directly.
                let capacity = if parallel {
                    RECORD_READ_BUFFER
                } else {
                    READ_BUFFER
                };
                (
                    Box::new(BufReader::with_capacity(capacity, file)),
                    // No record can be longer than the file: a larger length is corruption,
                    // refused before anything is allocated for it.
                    usize::try_from(size).unwrap_or(usize::MAX).max(64),
                )
            }
        };
        let options = LinearReaderOptions::default().with_record_length_limit(limit);
        self.reader = if parallel {
            Engine::Parallel(ParallelChunks::new(limit))
        } else {
            Engine::Linear(MessageReader::new_with_options(options))
        };
        self.input = Some(input);
        Ok(())
    }

    fn path(&self) -> PathBuf {
        self.files
            .get(self.current.min(self.files.len().saturating_sub(1)))
            .cloned()
            .unwrap_or_default()
    }

    /// Yield only the messages of `topics`: the others are skipped inside the reader, never
    /// copied (the second pass wants the cameras only).
    pub fn only(mut self, topics: HashSet<String>) -> Self {
        self.only = Some(topics);
        self
    }

    /// End at the first sign of truncation (the file ends inside a record or chunk) after
    /// at least one whole message, reporting it into `report` instead of yielding an error.
    pub fn salvage(mut self, report: Arc<Mutex<Option<Truncation>>>) -> Self {
        self.salvage = Some(report);
        self
    }

    /// An MCAP error: the end of a salvaged read when it is a truncation, else the error.
    fn mcap_error(&mut self, source: mcap::McapError) -> Option<Error> {
        self.failed = true;
        // The file ends inside a record or chunk; a record or chunk longer than what is left
        // of the file (the limit is the file's size) is the same cut seen from its header.
        let truncated = matches!(
            source,
            mcap::McapError::UnexpectedEof
                | mcap::McapError::RecordTooLarge { .. }
                | mcap::McapError::ChunkTooLarge(_)
        );
        if let (true, Some(report), Some(last)) =
            (truncated, self.salvage.as_ref(), self.last_log_time_ns)
        {
            let truncation = Truncation {
                file: self.path(),
                last_message_ns: i64::try_from(last).unwrap_or(i64::MAX),
                reason: source.to_string(),
            };
            tracing::warn!(file = %truncation.file.display(), at_ns = truncation.last_message_ns, "truncated: {source}");
            if let Ok(mut slot) = report.lock() {
                *slot = Some(truncation);
            }
            return None;
        }
        Some(Error::Mcap {
            path: self.path(),
            source,
        })
    }
}

impl RawMessages {
    /// The message as yielded, or `None` when its topic is not wanted.
    fn take(&mut self, m: Message) -> Option<RawMessage> {
        self.last_log_time_ns = Some(
            self.last_log_time_ns
                .map_or(m.log_time, |l| l.max(m.log_time)),
        );
        if self
            .only
            .as_ref()
            .is_some_and(|only| !only.contains(&m.channel.topic))
        {
            return None;
        }
        Some(RawMessage {
            channel: m.channel,
            file: self.current,
            log_time_ns: m.log_time,
            publish_time_ns: m.publish_time,
            sequence: m.sequence,
            data: m.data,
        })
    }

    /// The current file is done: on to the next of a split bag.
    fn next_file(&mut self) -> Option<Error> {
        self.current += 1;
        match self.open_current() {
            Ok(()) => None,
            Err(e) => {
                self.failed = true;
                Some(e)
            }
        }
    }
}

impl Iterator for RawMessages {
    type Item = Result<RawMessage>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.failed {
                return None;
            }
            let input = self.input.as_mut()?;
            let reader = match &mut self.reader {
                Engine::Linear(reader) => reader,
                Engine::Parallel(chunks) => match chunks.next(input.as_mut()) {
                    None => {
                        if let Some(e) = self.next_file() {
                            return Some(Err(e));
                        }
                        continue;
                    }
                    Some(Err(Fail::Mcap(e))) => return self.mcap_error(e).map(Err),
                    Some(Err(Fail::Io(e))) => {
                        self.failed = true;
                        return Some(Err(Error::io(self.path(), e)));
                    }
                    Some(Ok(m)) => match self.take(m) {
                        Some(raw) => return Some(Ok(raw)),
                        None => continue,
                    },
                },
            };
            match reader.next_event() {
                None => {
                    if let Some(e) = self.next_file() {
                        return Some(Err(e));
                    }
                }
                Some(Err(e)) => return self.mcap_error(e).map(Err),
                Some(Ok(MessageReadEvent::ReadRequest(n))) => {
                    let buf = reader.insert(n);
                    match input.read(buf) {
                        Ok(read) => reader.notify_read(read),
                        Err(e) => {
                            self.failed = true;
                            return Some(Err(Error::io(self.path(), e)));
                        }
                    }
                }
                Some(Ok(MessageReadEvent::Message(m))) => {
                    let m = Message {
                        channel: m.channel,
                        sequence: m.sequence,
                        log_time: m.log_time,
                        publish_time: m.publish_time,
                        data: Bytes::from(m.data.into_owned()),
                    };
                    if let Some(raw) = self.take(m) {
                        return Some(Ok(raw));
                    }
                }
            }
        }
    }
}

/// How many compressed chunks are decompressed at once, by as many [`Decompressors`] threads
/// (a few MB in memory: every chunk is held compressed and decompressed).
fn chunk_window() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(4))
}

/// What ended a read.
enum Fail {
    Mcap(mcap::McapError),
    Io(std::io::Error),
}

/// A message as a reader yields it: [`mcap::Message`] with its bytes shared, not copied.
struct Message {
    channel: Arc<mcap::Channel<'static>>,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    data: Bytes,
}

/// A data-section record the message stream needs, owned (a message's bytes a view of the
/// record or chunk it came in).
enum DataRecord {
    Schema(SchemaHeader, Vec<u8>),
    Channel(mcap::records::Channel),
    Message(MessageHeader, Bytes),
}

/// The record of `opcode` (its body `record`) if the message stream needs it (others: `None`).
fn data_record(
    opcode: u8,
    record: &Bytes,
) -> Option<std::result::Result<DataRecord, mcap::McapError>> {
    if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
        return None;
    }
    Some(
        mcap::parse_record(opcode, record).map(|parsed| match parsed {
            mcap::records::Record::Schema { header, data } => {
                DataRecord::Schema(header, data.into_owned())
            }
            mcap::records::Record::Channel(c) => DataRecord::Channel(c),
            mcap::records::Record::Message { header, data } => {
                let data = match data {
                    // The message's bytes are the end of the record's: shared, not copied.
                    Cow::Borrowed(view) => record.slice_ref(view),
                    Cow::Owned(data) => Bytes::from(data),
                };
                DataRecord::Message(header, data)
            }
            _ => unreachable!("parse_record gives the record of its opcode"),
        }),
    )
}

/// The schema, channel and message records of one chunk record's body. zstd and uncompressed
/// chunks are decompressed in one call into a buffer of their stated size and split into
/// records here; other compressions go through the `mcap` crate's reader.
fn chunk_records(
    body: Bytes,
    limit: usize,
) -> std::result::Result<Vec<DataRecord>, mcap::McapError> {
    let mcap::records::Record::Chunk { header, data } = mcap::parse_record(op::CHUNK, &body)?
    else {
        unreachable!("parse_record gives the record of its opcode")
    };
    // A chunk may decompress to more than the whole file; the bound is what a chunk can be.
    let size = usize::try_from(header.uncompressed_size)
        .ok()
        .filter(|&n| n <= MAX_RECORD_BYTES)
        .ok_or(mcap::McapError::ChunkTooLarge(header.uncompressed_size))?;
    let decompressed = match (header.compression.as_str(), data) {
        ("", Cow::Borrowed(records)) => body.slice_ref(records),
        ("", Cow::Owned(records)) => Bytes::from(records),
        ("zstd", data) => Bytes::from(
            zstd::bulk::decompress(&data, size)
                .map_err(|e| mcap::McapError::DecompressionError(e.to_string()))?,
        ),
        _ => return linear_chunk_records(&body, limit),
    };
    if decompressed.len() != size {
        return Err(mcap::McapError::DecompressionError(format!(
            "the chunk decompresses to {} bytes, its header says {size}",
            decompressed.len()
        )));
    }
    let mut out = Vec::new();
    let mut at = 0;
    while at < decompressed.len() {
        let rest = &decompressed[at..];
        let (Some(&opcode), Some(len)) = (rest.first(), rest.get(1..9)) else {
            return Err(mcap::McapError::UnexpectedEoc);
        };
        let mut le = [0u8; 8];
        le.copy_from_slice(len);
        let end = usize::try_from(u64::from_le_bytes(le))
            .ok()
            .and_then(|n| n.checked_add(9))
            .filter(|&end| end <= rest.len())
            .ok_or(mcap::McapError::UnexpectedEoc)?;
        if let Some(record) = data_record(opcode, &decompressed.slice(at + 9..at + end)) {
            out.push(record?);
        }
        at += end;
    }
    Ok(out)
}

/// [`chunk_records`] through the `mcap` crate's reader (its decompressors, its checks).
fn linear_chunk_records(
    body: &[u8],
    limit: usize,
) -> std::result::Result<Vec<DataRecord>, mcap::McapError> {
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_record_length_limit(limit);
    let mut reader = LinearReader::new_with_options(options);
    let (opcode, len) = ([op::CHUNK], (body.len() as u64).to_le_bytes());
    let mut input = opcode.as_slice().chain(len.as_slice()).chain(body);
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(n) => {
                let read = input.read(reader.insert(n))?;
                reader.notify_read(read);
            }
            LinearReadEvent::Record { opcode, data } => {
                if let Some(record) = data_record(opcode, &Bytes::copy_from_slice(data)) {
                    out.push(record?);
                }
            }
        }
    }
    Ok(out)
}

/// Records read ahead of their consumer at most (chunks count as one).
const MAX_PENDING: usize = 64;

/// A chunk's records, or why they cannot be read.
type ChunkRecords = std::result::Result<Vec<DataRecord>, mcap::McapError>;

/// A record of the data section in file order, as [`ParallelChunks`] queues it: needed outside
/// chunks, or a chunk being decompressed by a [`Decompressors`] thread.
enum Pending {
    Record(DataRecord),
    Chunk(std::sync::mpsc::Receiver<ChunkRecords>),
    /// A chunk decompressed where no thread could take it.
    Decoded(ChunkRecords),
}

/// A chunk to decompress: its record body, the record length limit, where its records go.
type ChunkJob = (Vec<u8>, usize, std::sync::mpsc::SyncSender<ChunkRecords>);

/// The threads that decompress a file's chunks ([`chunk_window`] of them, started once per
/// file: starting one per chunk cost a fresh stack, faulted in, for every megabyte read).
struct Decompressors {
    jobs: Option<std::sync::mpsc::Sender<ChunkJob>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Decompressors {
    fn new(n: usize) -> Self {
        let (jobs, incoming) = std::sync::mpsc::channel::<ChunkJob>();
        let incoming = Arc::new(Mutex::new(incoming));
        let threads = (0..n)
            .filter_map(|_| {
                let incoming = Arc::clone(&incoming);
                std::thread::Builder::new()
                    .name("mcap-chunk".into())
                    .spawn(move || {
                        loop {
                            // The lock is held only while waiting for the next job.
                            let job = match incoming.lock() {
                                Ok(rx) => rx.recv(),
                                Err(_) => return,
                            };
                            let Ok((body, limit, done)) = job else {
                                return;
                            };
                            let _ = done.send(chunk_records(Bytes::from(body), limit));
                        }
                    })
                    .ok()
            })
            .collect();
        Self {
            jobs: Some(jobs),
            threads,
        }
    }

    /// Queues `body` for a thread; `Err` gives it back when there is none.
    fn submit(
        &self,
        body: Vec<u8>,
        limit: usize,
    ) -> std::result::Result<std::sync::mpsc::Receiver<ChunkRecords>, Vec<u8>> {
        let Some(jobs) = self.jobs.as_ref().filter(|_| !self.threads.is_empty()) else {
            return Err(body);
        };
        let (done, result) = std::sync::mpsc::sync_channel(1);
        jobs.send((body, limit, done))
            .map(|()| result)
            .map_err(|std::sync::mpsc::SendError((body, _, _))| body)
    }
}

impl Drop for Decompressors {
    fn drop(&mut self) {
        self.jobs = None;
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

/// Messages of a whole MCAP file, its compressed chunks decompressed in parallel ahead of their
/// consumer ([`chunk_window`] threads, [`Decompressors`], while the records of the chunk
/// before are handed out), in file order, checked like [`MessageReader`] checks them
/// (schemas and channels through the `mcap` crate's `ChannelAccumulator`). The data section's
/// records are read here, each into a buffer of its size (the `mcap` crate's reader
/// zero-fills its buffer for every record and hands out a view that was then copied: three
/// passes over every compressed byte, not one); reading ends at the data end record (the
/// summary after it was read when the file was opened).
struct ParallelChunks {
    /// Whether the start magic was read.
    started: bool,
    /// The file's size: no record can be longer than what is left of it.
    limit: usize,
    /// Bytes read so far.
    read: usize,
    window: usize,
    channels: ChannelAccumulator<'static>,
    decompressors: Decompressors,
    /// Records and chunks read, in file order, not yet handed out.
    pending: VecDeque<Pending>,
    /// Chunks in `pending`.
    in_flight: usize,
    ready: VecDeque<DataRecord>,
    /// How the file's read ended, once it has (`None` inside: at the data end record or the
    /// footer); reported after the records before it.
    end: Option<Option<Fail>>,
    done: bool,
}

impl ParallelChunks {
    fn new(limit: usize) -> Self {
        let window = chunk_window();
        Self {
            started: false,
            limit,
            read: 0,
            window,
            decompressors: Decompressors::new(window),
            channels: ChannelAccumulator::default(),
            pending: VecDeque::new(),
            in_flight: 0,
            ready: VecDeque::new(),
            end: None,
            done: false,
        }
    }

    fn next(&mut self, input: &mut dyn Read) -> Option<std::result::Result<Message, Fail>> {
        loop {
            if self.done {
                return None;
            }
            let Some(record) = self.ready.pop_front() else {
                if self.pending.is_empty()
                    && let Some(end) = self.end.take()
                {
                    self.done = true;
                    return end.map(Err);
                }
                self.fill(input);
                continue;
            };
            let checked = match record {
                DataRecord::Schema(header, data) => {
                    self.channels.add_schema(header, Cow::Owned(data))
                }
                DataRecord::Channel(channel) => self.channels.add_channel(channel),
                DataRecord::Message(header, data) => {
                    let Some(channel) = self.channels.get(header.channel_id) else {
                        self.done = true;
                        return Some(Err(Fail::Mcap(mcap::McapError::UnknownChannel(
                            header.sequence,
                            header.channel_id,
                        ))));
                    };
                    return Some(Ok(Message {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    }));
                }
            };
            if let Err(e) = checked {
                self.done = true;
                return Some(Err(Fail::Mcap(e)));
            }
        }
    }

    /// Read on until [`chunk_window`] chunks are being decompressed beyond the first pending
    /// one (or to the end), then queue the records up to and including that first chunk's.
    fn fill(&mut self, input: &mut dyn Read) {
        while self.in_flight <= self.window
            && self.pending.len() < MAX_PENDING
            && self.end.is_none()
        {
            let record = if self.started {
                next_record(input, self.limit, self.limit.saturating_sub(self.read)).map(|r| {
                    self.read += 9 + r.1.len();
                    Some(r)
                })
            } else {
                self.started = true;
                self.read = mcap::MAGIC.len();
                start_magic(input).map(|()| None)
            };
            match record {
                Err(fail) => self.end = Some(Some(fail)),
                Ok(None) => {}
                // The summary was read when the file was opened (a file without a data end
                // record goes on to the summary's records, a footer ends it).
                Ok(Some((op::DATA_END | op::FOOTER, _))) => self.end = Some(None),
                Ok(Some((op::CHUNK, body))) => {
                    let chunk = self.decompressors.submit(body, self.limit);
                    self.pending.push_back(match chunk {
                        Ok(result) => Pending::Chunk(result),
                        Err(body) => Pending::Decoded(chunk_records(Bytes::from(body), self.limit)),
                    });
                    self.in_flight += 1;
                }
                Ok(Some((opcode, body))) => match data_record(opcode, &Bytes::from(body)) {
                    Some(Ok(record)) => self.pending.push_back(Pending::Record(record)),
                    Some(Err(e)) => self.end = Some(Some(Fail::Mcap(e))),
                    None => {}
                },
            }
        }
        while let Some(item) = self.pending.pop_front() {
            let decoded = match item {
                Pending::Record(record) => {
                    self.ready.push_back(record);
                    continue;
                }
                Pending::Chunk(result) => result.recv().unwrap_or_else(|_| {
                    Err(mcap::McapError::DecompressionError(
                        "a chunk's decompression failed".into(),
                    ))
                }),
                Pending::Decoded(decoded) => decoded,
            };
            self.in_flight -= 1;
            match decoded {
                Ok(records) => self.ready.extend(records),
                Err(e) => {
                    // The file's read ends here, after the records before this chunk; the
                    // chunks after it are not waited for.
                    self.pending.clear();
                    self.in_flight = 0;
                    self.end = Some(Some(Fail::Mcap(e)));
                }
            }
            return;
        }
    }
}

/// Reads and checks the start magic.
fn start_magic(input: &mut dyn Read) -> std::result::Result<(), Fail> {
    let mut magic = [0u8; 8];
    match input.read_exact(&mut magic) {
        Ok(()) if magic == mcap::MAGIC => Ok(()),
        Ok(()) => Err(Fail::Mcap(mcap::McapError::BadMagic)),
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            Err(Fail::Mcap(mcap::McapError::UnexpectedEof))
        }
        Err(e) => Err(Fail::Io(e)),
    }
}

/// The next record: its opcode and body, read into a buffer of the body's size. A record
/// longer than `limit` (more than the file) is an error, and so is one longer than the `left`
/// bytes of the file that follow, or cut short, before anything is allocated for it.
fn next_record(
    input: &mut dyn Read,
    limit: usize,
    left: usize,
) -> std::result::Result<(u8, Vec<u8>), Fail> {
    let eof = |e: std::io::Error| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            Fail::Mcap(mcap::McapError::UnexpectedEof)
        } else {
            Fail::Io(e)
        }
    };
    let mut head = [0u8; 9];
    input.read_exact(&mut head).map_err(eof)?;
    let opcode = head[0];
    let mut le = [0u8; 8];
    le.copy_from_slice(&head[1..]);
    let len = u64::from_le_bytes(le);
    let size = usize::try_from(len)
        .ok()
        .filter(|&n| n <= limit)
        .ok_or(Fail::Mcap(mcap::McapError::RecordTooLarge { opcode, len }))?;
    if size > left.saturating_sub(head.len()) {
        return Err(Fail::Mcap(mcap::McapError::UnexpectedEof));
    }
    let mut body = Vec::new();
    body.try_reserve_exact(size)
        .map_err(|_| Fail::Mcap(mcap::McapError::RecordTooLarge { opcode, len }))?;
    input.take(len).read_to_end(&mut body).map_err(Fail::Io)?;
    if body.len() != size {
        return Err(Fail::Mcap(mcap::McapError::UnexpectedEof));
    }
    Ok((opcode, body))
}

/// How a channel decodes: its kind and wire format, or why it cannot.
#[derive(Debug, Clone)]
enum ChannelCodec {
    Decode(MessageKind, Wire),
    Unsupported(UnsupportedKind),
}

fn codec_of(channel: &mcap::Channel<'_>) -> ChannelCodec {
    let type_name = channel
        .schema
        .as_ref()
        .map(|s| s.name.as_str())
        .unwrap_or("");
    let Some(wire) = Wire::from_encoding(&channel.message_encoding) else {
        return ChannelCodec::Unsupported(UnsupportedKind::Encoding {
            encoding: channel.message_encoding.clone(),
            message_type: type_name.to_string(),
        });
    };
    match MessageKind::from_type_name(type_name) {
        Some(kind) => ChannelCodec::Decode(kind, wire),
        None => ChannelCodec::Unsupported(UnsupportedKind::MessageType {
            message_type: type_name.to_string(),
        }),
    }
}

/// An MCAP file, or a ROS 2 bag folder with MCAP storage, as a [`Recording`].
pub struct McapRecording {
    /// What errors name: the file, or the bag folder.
    path: PathBuf,
    /// The storage files in order (one for a bare file).
    files: Vec<PathBuf>,
    compression: Compression,
    salvage: bool,
    /// Set by a salvaged read that found the recording truncated.
    truncation: Arc<Mutex<Option<Truncation>>>,
}

impl McapRecording {
    /// Open an MCAP file (checks the magic; the content is read lazily).
    pub fn open(path: impl Into<PathBuf>) -> Result<Self> {
        let path = path.into();
        check_magic(&path)?;
        Ok(Self {
            files: vec![path.clone()],
            path,
            compression: Compression::None,
            salvage: false,
            truncation: Arc::default(),
        })
    }

    /// Open a ROS 2 bag folder with MCAP storage: its `metadata.yaml` gives the files (split
    /// bags in order) and the compression (per message or per file, zstd).
    pub fn open_bag(folder: impl Into<PathBuf>) -> Result<Self> {
        let folder = folder.into();
        let meta = BagMetadata::load(&folder)?;
        if !meta.storage.eq_ignore_ascii_case("mcap") {
            return Err(Error::UnknownInput {
                path: folder,
                problem: InputProblem::Storage {
                    storage: meta.storage,
                },
            });
        }
        for file in &meta.files {
            if !file.is_file() {
                return Err(Error::Read {
                    path: folder.clone(),
                    problem: ReadProblem::ListedFileMissing { file: file.clone() },
                });
            }
            if meta.compression != Compression::FileZstd {
                check_magic(file)?;
            }
        }
        Ok(Self {
            path: folder,
            files: meta.files,
            compression: meta.compression,
            salvage: false,
            truncation: Arc::default(),
        })
    }

    /// The storage files, in order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Every message of the file (of every file, in order, for a split bag), undecoded. With
    /// [`Recording::set_salvage`], a truncated file ends the stream after its last whole
    /// message (and [`Recording::truncation`] says where) instead of with an error.
    pub fn raw_messages(&self) -> Result<RawMessages> {
        self.raw_messages_ahead(true)
    }

    /// [`McapRecording::raw_messages`], compressed chunks decompressed ahead in parallel or not.
    fn raw_messages_ahead(&self, parallel: bool) -> Result<RawMessages> {
        let raw = RawMessages::open_files(self.files.clone(), self.compression, parallel)?;
        if !self.salvage {
            return Ok(raw);
        }
        if let Ok(mut slot) = self.truncation.lock() {
            *slot = None;
        }
        Ok(raw.salvage(Arc::clone(&self.truncation)))
    }

    /// The summary section of each file that has one that reads cleanly (none for
    /// file-compressed bags, which cannot seek).
    fn summaries(&self) -> Vec<mcap::Summary> {
        if self.compression == Compression::FileZstd {
            return Vec::new();
        }
        self.files.iter().filter_map(|f| read_summary(f)).collect()
    }

    /// The summary section, when the recording is one file with a summary that reads cleanly.
    pub fn summary(&self) -> Option<mcap::Summary> {
        match self.files.as_slice() {
            [one] if self.compression != Compression::FileZstd => read_summary(one),
            _ => None,
        }
    }

    /// Topic names with their type names, from the summaries when they list channels,
    /// otherwise by reading the file.
    pub fn topic_types(&mut self) -> Result<Vec<(String, String)>> {
        let summaries = self.summaries();
        if summaries.len() == self.files.len() && summaries.iter().all(|s| !s.channels.is_empty()) {
            let mut out: Vec<(String, String)> = summaries
                .iter()
                .flat_map(|s| s.channels.values())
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

impl McapRecording {
    /// The messages of `topics` among `raw`, decoded.
    fn decoded(&self, raw: RawMessages, topics: &[String]) -> DecodedMessages {
        DecodedMessages {
            path: self.path.clone(),
            raw: raw.only(topics.iter().cloned().collect()),
            codecs: HashMap::new(),
            message_zstd: self.compression == Compression::MessageZstd,
            done: false,
        }
    }

    /// Topics, types and message counts from the summaries (no time ranges), when every file
    /// has a summary listing its channels and their message counts.
    fn summary_topics(&self) -> Option<Vec<TopicInfo>> {
        let summaries = self.summaries();
        if summaries.len() != self.files.len() {
            return None;
        }
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        for summary in &summaries {
            let stats = summary.stats.as_ref()?;
            if summary.channels.is_empty() {
                return None;
            }
            for (id, c) in &summary.channels {
                let entry = topics
                    .entry(c.topic.clone())
                    .or_insert_with(|| channel_topic(c));
                entry.message_count += stats.channel_message_counts.get(id).copied().unwrap_or(0);
            }
        }
        Some(topics.into_values().collect())
    }
}

fn check_magic(path: &Path) -> Result<()> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut magic = [0u8; 8];
    let n = read_up_to(&mut file, &mut magic).map_err(|e| Error::io(path, e))?;
    if n < magic.len() || magic != *mcap::MAGIC {
        return Err(Error::Mcap {
            path: path.to_path_buf(),
            source: mcap::McapError::BadMagic,
        });
    }
    Ok(())
}

fn read_summary(path: &Path) -> Option<mcap::Summary> {
    let mut file = File::open(path).ok()?;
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
        // Channels without messages are listed too, when a summary names them.
        for summary in self.summaries() {
            for c in summary.channels.values() {
                topics
                    .entry(c.topic.clone())
                    .or_insert_with(|| channel_topic(c));
            }
        }
        Ok(topics.into_values().collect())
    }

    /// Files without compression (no per-file or per-message zstd, no compressed chunk in
    /// their summaries).
    fn rereads_cheaply(&self) -> bool {
        if self.compression != Compression::None {
            return false;
        }
        let summaries = self.summaries();
        summaries.len() == self.files.len()
            && summaries
                .iter()
                .all(|s| s.chunk_indexes.iter().all(|c| c.compression.is_empty()))
    }

    /// From the summaries when every file has one with channels and message counts (no read
    /// of the messages), otherwise [`Recording::topics`].
    fn listed_topics(&mut self) -> Result<Vec<TopicInfo>> {
        match self.summary_topics() {
            Some(topics) => Ok(topics),
            None => self.topics(),
        }
    }

    fn set_salvage(&mut self, salvage: bool) {
        self.salvage = salvage;
    }

    fn truncation(&self) -> Option<Truncation> {
        self.truncation.lock().ok().and_then(|t| t.clone())
    }

    fn messages<'a>(&'a mut self, topics: &[String]) -> Result<MessageIter<'a>> {
        let raw = self.raw_messages()?;
        Ok(Box::new(self.decoded(raw, topics)))
    }

    /// Without read-ahead: one chunk decompressed at a time, up to the message.
    fn first_message(&mut self, topic: &str) -> Option<Result<TimedMessage>> {
        match self.raw_messages_ahead(false) {
            Ok(raw) => self.decoded(raw, &[topic.to_string()]).next(),
            Err(e) => Some(Err(e)),
        }
    }
}

/// Decoded messages of the wanted topics (the raw reader yields only those).
struct DecodedMessages {
    path: PathBuf,
    raw: RawMessages,
    /// Per (file, channel id): channel ids are per file in a split bag.
    codecs: HashMap<(usize, u16), ChannelCodec>,
    /// Payloads are zstd frames (rosbag2 `compression_mode: message`).
    message_zstd: bool,
    done: bool,
}

impl Iterator for DecodedMessages {
    type Item = Result<TimedMessage>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let raw = match self.raw.next()? {
            Ok(raw) => raw,
            Err(e) => {
                self.done = true;
                return Some(Err(e));
            }
        };
        let codec = self
            .codecs
            .entry((raw.file, raw.channel.id))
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
        let data = if self.message_zstd {
            match zstd::stream::decode_all(&raw.data[..]) {
                Ok(d) => Bytes::from(d),
                Err(e) => {
                    self.done = true;
                    return Some(Err(Error::Decompress {
                        path: self.path.clone(),
                        topic: raw.channel.topic.clone(),
                        time_ns: log_time_ns,
                        message_type: kind.ros2_name().to_string(),
                        source: e,
                    }));
                }
            }
        } else {
            raw.data
        };
        Some(match cdr::decode_shared(kind, wire, data) {
            Ok(message) => Ok(TimedMessage {
                topic: raw.channel.topic.clone(),
                log_time_ns,
                message,
            }),
            Err(e) => {
                self.done = true;
                Err(Error::Cdr {
                    path: self.path.clone(),
                    topic: raw.channel.topic.clone(),
                    time_ns: log_time_ns,
                    message_type: kind.ros2_name().to_string(),
                    source: e,
                })
            }
        })
    }
}

/// A channel's topic, type and encoding, with no messages counted yet.
fn channel_topic(c: &mcap::Channel) -> TopicInfo {
    TopicInfo {
        topic: c.topic.clone(),
        message_type: c
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default(),
        encoding: c.message_encoding.clone(),
        ..TopicInfo::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    /// A chunk record's body holding `records`, compressed with `compression` ("" or "zstd").
    fn chunk_body(records: &[u8], compression: &str) -> Vec<u8> {
        let data = match compression {
            "zstd" => zstd::bulk::compress(records, 3).unwrap(),
            _ => records.to_vec(),
        };
        let mut body = Vec::new();
        body.extend_from_slice(&0u64.to_le_bytes()); // start time
        body.extend_from_slice(&0u64.to_le_bytes()); // end time
        body.extend_from_slice(&(records.len() as u64).to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes()); // no CRC
        body.extend_from_slice(&(compression.len() as u32).to_le_bytes());
        body.extend_from_slice(compression.as_bytes());
        body.extend_from_slice(&(data.len() as u64).to_le_bytes());
        body.extend_from_slice(&data);
        body
    }

    fn message_record(sequence: u32, data: &[u8]) -> Vec<u8> {
        let mut body = 1u16.to_le_bytes().to_vec(); // channel
        body.extend_from_slice(&sequence.to_le_bytes());
        body.extend_from_slice(&u64::from(sequence).to_le_bytes()); // log time
        body.extend_from_slice(&u64::from(sequence).to_le_bytes()); // publish time
        body.extend_from_slice(data);
        record(op::MESSAGE, &body)
    }

    #[test]
    fn a_chunks_messages_are_views_of_its_buffer() {
        let mut records = message_record(1, &[1; 5000]);
        records.extend(message_record(2, &[2; 3000]));
        for compression in ["", "zstd"] {
            let body = Bytes::from(chunk_body(&records, compression));
            let messages: Vec<Bytes> = chunk_records(body.clone(), 1 << 20)
                .unwrap()
                .into_iter()
                .map(|r| match r {
                    DataRecord::Message(_, data) => data,
                    _ => panic!("only messages"),
                })
                .collect();
            assert_eq!(messages, [vec![1; 5000], vec![2; 3000]]);
            // the second message's bytes follow the first's in the same buffer, after the
            // second record's opcode, length and header (9 + 22 bytes): nothing was copied
            let after_first = messages[0].as_ptr() as usize + messages[0].len();
            assert_eq!(messages[1].as_ptr() as usize, after_first + 9 + 22);
            if compression.is_empty() {
                // an uncompressed chunk's messages are views of the record read from the file
                let within = body.as_ptr() as usize..body.as_ptr() as usize + body.len();
                assert!(within.contains(&(messages[0].as_ptr() as usize)));
            }
        }
    }

    #[test]
    fn data_records_are_read_whole_and_bad_ones_refused() {
        let mut bytes = mcap::MAGIC.to_vec();
        bytes.extend(record(op::CHUNK, &[7; 100]));
        bytes.extend(record(op::DATA_END, &[0; 4]));
        let mut input = bytes.as_slice();
        assert!(start_magic(&mut input).is_ok());
        let (opcode, body) = next_record(&mut input, 1000, 1000).ok().unwrap();
        assert_eq!((opcode, body), (op::CHUNK, vec![7; 100]));
        assert_eq!(
            next_record(&mut input, 1000, 1000).ok().unwrap().0,
            op::DATA_END
        );
        // at the end, and cut short
        let eof = |r: std::result::Result<(u8, Vec<u8>), Fail>| {
            matches!(r, Err(Fail::Mcap(mcap::McapError::UnexpectedEof)))
        };
        assert!(eof(next_record(&mut input, 1000, 1000)));
        let cut = &record(op::CHUNK, &[7; 100])[..50];
        assert!(eof(next_record(&mut &cut[..], 1000, 1000)));
        // longer than the file can hold, or than what is left of it
        let long = record(op::CHUNK, &[7; 100]);
        assert!(eof(next_record(&mut long.as_slice(), 1000, 108)));
        assert!(next_record(&mut long.as_slice(), 1000, 109).is_ok());
        assert!(matches!(
            next_record(&mut long.as_slice(), 99, 1000),
            Err(Fail::Mcap(mcap::McapError::RecordTooLarge {
                opcode: op::CHUNK,
                len: 100
            }))
        ));
        // not an MCAP file
        assert!(matches!(
            start_magic(&mut &b"PK\x03\x04 not mcap"[..]),
            Err(Fail::Mcap(mcap::McapError::BadMagic))
        ));
        assert!(matches!(
            start_magic(&mut &b"\x89MC"[..]),
            Err(Fail::Mcap(mcap::McapError::UnexpectedEof))
        ));
    }
}
