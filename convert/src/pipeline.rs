//! The conversion core: recordings in, dataset out, in parallel, resumable.
//!
//! ```text
//! first pass (parallel, a window of inputs)           second pass (input order, writing thread)
//! Recording ──collect small streams──▶ align ──▶      read camera topics again ──▶ steps + images
//!   build_episode, failed-demo filter ──▶ Plan ──────▶ ──▶ DatasetWriter::push_step
//! Episodes (per-step readers, e.g. HDF5) ────────────▶ build_episode ──▶ DatasetWriter::write_episode
//! ```
//!
//! - A [`Reader`] says which paths it accepts and opens them as a [`Source`]: either a
//!   [`Recording`] (message-based: MCAP, ROS bags) or an iterator of ready-made
//!   [`RawEpisode`]s (per-step data such as LIBERO HDF5, one `RawEpisode` per demo, each with a
//!   unique `source` like `file.hdf5#demo_3`). [`default_readers`] has every reader of this
//!   crate (ROS bags, HDF5, MCAP); others are added with [`ConvertOptions::reader`].
//! - Files are planned in parallel (rayon) in windows of a few files; episodes are written in
//!   input order, so the same inputs always give the same dataset bytes. Image payloads are
//!   held only between their second read and their row group, so memory does not grow with
//!   recording length.
//! - Resume: inputs whose source (the canonical path) is already in the output dataset are
//!   skipped without being read; nothing is rewritten when nothing is new.
//! - A bad input is reported in [`ConvertSummary::failures`] and skipped (or, with
//!   [`ConvertOptions::fail_fast`], ends the run); when nothing converts, [`convert`] returns
//!   [`Error::NothingConverted`] and leaves no dataset files behind (the writer is created only
//!   for the first episode that converts).

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use bytes::Bytes;
use rayon::prelude::*;
use serde::Serialize;
use tracekit_schema::format::{TRUNCATED_NOTE, input_names, source_key};
use tracekit_schema::{
    Camera, CameraMeta, CameraRole, CameraTiming, DatasetMeta, DatasetReader, DatasetWriter,
    Distortion, EncodedImage, EpisodeInfo, Pose, Progress, StampedPose, Step, WriteSummary,
    WriterOptions,
};

use crate::align::{
    AlignOptions, OtherCamera, StreamTimes, align, frame_period_ns, median_period_ns,
};
use crate::episode::{
    self, BuiltEpisode, EpisodeOptions, ImageCodec, RawEpisode, RawFrame, checked_pose,
    compressed_encoding, encode_raw_image, encoded_dimensions, raw_layout,
};
use crate::error::{
    Error, ImageProblem, InputProblem, Result, StreamProblem, UnsupportedKind, ValueProblem,
};
use crate::inspect::{first_joint_names, suggest_profile};
use crate::mcap::McapRecording;
use crate::messages::{
    CameraInfo, Image, Message, MessageIter, RawPose, Recording, TimedMessage, TopicInfo,
    TransformStamped,
};
use crate::profile::Profile;
use crate::spill::Spill;

/// What a reader hands the core.
pub enum Source {
    /// A message-based recording: one episode, assembled by the core with the profile.
    Recording(Box<dyn Recording>),
    /// Ready-made episodes of per-step data (each one goes through `build_episode` and the
    /// filters like any other).
    Episodes(Box<dyn Iterator<Item = Result<RawEpisode>> + Send>),
}

/// A recording format.
pub trait Reader: Send + Sync {
    /// Short name for messages (`mcap`, `rosbag`, `hdf5`).
    fn name(&self) -> &'static str;
    /// Whether this reader handles `path` (by extension or folder layout).
    fn accepts(&self, path: &Path) -> bool;
    /// Open `path`. `profile` is the user's profile, if one was given (per-step readers may use
    /// its task settings).
    fn open(&self, path: &Path, profile: Option<&Profile>) -> Result<Source>;
    /// [`Reader::open`] for a conversion that salvages truncated recordings (`salvage`) or
    /// refuses them. By default the recording is told with [`Recording::set_salvage`]; readers
    /// that must know when opening (a ROS 1 bag without index does not open) override this.
    fn open_salvaging(
        &self,
        path: &Path,
        profile: Option<&Profile>,
        salvage: bool,
    ) -> Result<Source> {
        let mut source = self.open(path, profile)?;
        if let Source::Recording(recording) = &mut source {
            recording.set_salvage(salvage);
        }
        Ok(source)
    }
}

/// MCAP files (`.mcap`) and ROS 2 bag folders with MCAP storage.
pub struct McapReader;

impl Reader for McapReader {
    fn name(&self) -> &'static str {
        "mcap"
    }
    fn accepts(&self, path: &Path) -> bool {
        (path.is_file()
            && path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("mcap")))
            || crate::rosbag2::is_mcap_folder(path)
    }
    fn open(&self, path: &Path, _profile: Option<&Profile>) -> Result<Source> {
        let recording = if path.is_dir() {
            McapRecording::open_bag(path)?
        } else {
            McapRecording::open(path)?
        };
        Ok(Source::Recording(Box::new(recording)))
    }
}

/// Every reader built into this crate, in the order they are asked: ROS bags (`.bag`, `.db3`,
/// rosbag2 folders other than MCAP ones; through rosbags), HDF5 (LIBERO/robomimic), MCAP
/// (files and rosbag2 folders with MCAP storage, read natively).
pub fn default_readers() -> Vec<Arc<dyn Reader>> {
    vec![
        Arc::new(crate::rosbag::RosbagReader),
        Arc::new(crate::hdf5::Hdf5Reader::default()),
        Arc::new(McapReader),
    ]
}

/// Options of [`convert`].
#[derive(Clone)]
pub struct ConvertOptions {
    profile: Option<Profile>,
    episode: EpisodeOptions,
    keep_failed: bool,
    allow_gaps: bool,
    fail_fast: bool,
    image_codec: ImageCodec,
    failed_list: HashSet<String>,
    part_size_bytes: Option<u64>,
    command: String,
    readers: Vec<Arc<dyn Reader>>,
    progress: Arc<dyn Progress>,
    window: usize,
    salvage: bool,
    spill: bool,
    sync: bool,
}

impl Default for ConvertOptions {
    fn default() -> Self {
        Self::new()
    }
}

impl ConvertOptions {
    /// Defaults: the suggested or built-in profile, the no-op and failed-demo filters on, salvage on, PNG for raw images, every reader of [`default_readers`].
    pub fn new() -> Self {
        Self {
            profile: None,
            episode: EpisodeOptions::new(),
            keep_failed: false,
            allow_gaps: false,
            fail_fast: false,
            image_codec: ImageCodec::Png,
            failed_list: HashSet::new(),
            part_size_bytes: None,
            command: String::new(),
            readers: default_readers(),
            progress: Arc::new(()),
            window: 2 * rayon::current_num_threads().max(1),
            salvage: true,
            spill: true,
            sync: false,
        }
    }
    /// Use this profile for every input (default: the synth profile, or a suggested one).
    pub fn profile(mut self, profile: Profile) -> Self {
        self.profile = Some(profile);
        self
    }
    /// Keep the steps the no-op filter would drop.
    pub fn keep_noops(mut self, keep: bool) -> Self {
        self.episode = self.episode.keep_noops(keep);
        self
    }
    /// Keep demos flagged as failed (written with `success = false`).
    pub fn keep_failed(mut self, keep: bool) -> Self {
        self.keep_failed = keep;
        self
    }
    /// Keep an episode even when more frames than the profile allows could not be matched.
    pub fn allow_gaps(mut self, allow: bool) -> Self {
        self.allow_gaps = allow;
        self
    }
    /// Stop at the first bad input instead of skipping it.
    pub fn fail_fast(mut self, fail_fast: bool) -> Self {
        self.fail_fast = fail_fast;
        self
    }
    /// How raw images are encoded.
    pub fn image_codec(mut self, codec: ImageCodec) -> Self {
        self.image_codec = codec;
        self
    }
    /// Recordings (file names or stems, or episode sources) known to be failed demos.
    pub fn failed_list(mut self, names: impl IntoIterator<Item = String>) -> Self {
        self.failed_list = names.into_iter().collect();
        self
    }
    /// Size bound of step part files.
    pub fn part_size_bytes(mut self, bytes: u64) -> Self {
        self.part_size_bytes = Some(bytes);
        self
    }
    /// The command line recorded in `dataset.json`.
    pub fn command(mut self, command: impl Into<String>) -> Self {
        self.command = command.into();
        self
    }
    /// Add a reader (tried before the built-in ones).
    pub fn reader(mut self, reader: Arc<dyn Reader>) -> Self {
        self.readers.insert(0, reader);
        self
    }
    /// Reports progress in inputs: one [`advance`](Progress::advance) after each input
    /// (converted, skipped or failed).
    pub fn on_progress(mut self, progress: Arc<dyn Progress>) -> Self {
        self.progress = progress;
        self
    }
    /// Convert a truncated recording (a recorder killed mid-write: an MCAP without summary
    /// or footer) up to its last whole message (the default), or refuse it (`false`).
    pub fn salvage(mut self, salvage: bool) -> Self {
        self.salvage = salvage;
        self
    }
    /// Keep the compressed camera frames the first pass reads in a temporary file for the
    /// second (the default), or read them from the recording again (`false`). The output is
    /// the same; see [`crate::spill`] for the disk it takes.
    pub fn spill(mut self, spill: bool) -> Self {
        self.spill = spill;
        self
    }
    /// Sync each step part to disk before it is renamed into place (default off: the
    /// metadata files are synced, and a resumed run converts again a part a power cut left
    /// short; see [`WriterOptions::sync`]).
    pub fn sync(mut self, sync: bool) -> Self {
        self.sync = sync;
        self
    }
    /// How many inputs are converted in parallel before their episodes are written.
    pub fn window(mut self, files: usize) -> Self {
        self.window = files.max(1);
        self
    }
}

/// What a sharded run records and compares ([`crate::shard`]).
impl ConvertOptions {
    /// The readers tried on each input.
    pub fn readers(&self) -> &[Arc<dyn Reader>] {
        &self.readers
    }

    /// The command line recorded in `dataset.json`.
    pub fn command_line(&self) -> &str {
        &self.command
    }

    /// The part size bound the writer uses.
    pub fn effective_part_size(&self) -> u64 {
        self.part_size_bytes
            .unwrap_or_else(|| WriterOptions::new().part_size_bytes_value())
    }

    /// Every option that shapes the output, for shards to compare: an option added to
    /// [`ConvertOptions`] that changes what is written belongs here too. (Failing fast,
    /// progress and parallelism change only how a run goes, not what it writes.)
    pub fn settings(&self) -> serde_json::Value {
        let mut failed: Vec<&String> = self.failed_list.iter().collect();
        failed.sort();
        serde_json::json!({
            "profile": self.profile,
            "episode": format!("{:?}", self.episode),
            "keep_failed": self.keep_failed,
            "allow_gaps": self.allow_gaps,
            "image_codec": format!("{:?}", self.image_codec),
            "failed_list": failed,
            "salvage": self.salvage,
        })
    }
}

/// An input that could not be converted.
#[derive(Debug, Clone, Serialize)]
pub struct InputFailure {
    /// The input (file or bag folder).
    pub path: String,
    /// The error's message.
    pub error: String,
    /// The error itself, for a caller to match.
    #[serde(skip)]
    pub cause: Arc<Error>,
}

/// A recording converted up to where it ends early.
#[derive(Debug, Clone, Serialize)]
pub struct TruncatedInput {
    /// The input (file or bag folder).
    pub path: String,
    /// The file that ends early (a split bag's last storage file, or the input).
    pub file: String,
    /// Log time of the last whole message, recording clock.
    pub last_message_ns: i64,
    /// The same, in seconds from the episode's first step.
    pub at_secs: f64,
    /// What the reader found where the file ends.
    pub reason: String,
    /// Steps written from it.
    pub steps: usize,
    /// Third-view frames read but left out because they lie too close to the cut for all
    /// their inputs to have been written (counted in `frames_read`, not in `frames_dropped`).
    pub frames_trimmed: usize,
}

/// What [`convert`] did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ConvertSummary {
    /// The dataset folder.
    pub out: String,
    /// Inputs listed.
    pub inputs: usize,
    /// Episodes written by this run.
    pub episodes_written: usize,
    /// Steps written by this run.
    pub steps_written: u64,
    /// Inputs (or episodes) already in the dataset.
    pub skipped_existing: usize,
    /// Demos flagged as failed and left out.
    pub failed_demos_dropped: usize,
    /// Steps the no-op filter removed.
    pub noops_removed: usize,
    /// Third-view frames that could not be matched to the other streams.
    pub frames_dropped: usize,
    /// Third-view frames read.
    pub frames_read: usize,
    /// Bytes of the inputs read.
    pub input_bytes: u64,
    /// Per camera, over the episodes written by this run: measured frame rate (lowest and
    /// highest) and the largest offset of a frame stored with a step.
    pub cameras: Vec<CameraTiming>,
    /// Recordings that end early (a recorder killed mid-write), converted up to their last
    /// whole message.
    pub truncated: Vec<TruncatedInput>,
    /// Inputs that failed and were skipped.
    pub failures: Vec<InputFailure>,
    /// The dataset as a whole after this run (absent when nothing was written).
    pub dataset: Option<WriteSummary>,
}

/// List the inputs: files and folders a reader accepts; other folders are expanded (sorted).
pub fn expand_inputs(inputs: &[PathBuf], readers: &[Arc<dyn Reader>]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for input in inputs {
        if !input.exists() {
            return Err(Error::io(
                input,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
        if input.is_dir() && !readers.iter().any(|r| r.accepts(input)) {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(input)
                .map_err(|e| Error::io(input, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| readers.iter().any(|r| r.accepts(p)))
                .collect();
            entries.sort();
            if entries.is_empty() {
                return Err(Error::UnknownInput {
                    path: input.clone(),
                    problem: InputProblem::EmptyFolder,
                });
            }
            out.extend(entries);
        } else {
            out.push(input.clone());
        }
    }
    Ok(out)
}

/// The resume key of a file: its canonical path.
pub fn source_name(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
}

/// What the first pass learnt about one input, for the summary.
#[derive(Default)]
struct InputStats {
    skipped_existing: usize,
    failed_demos_dropped: usize,
    frames_dropped: usize,
    frames_read: usize,
    input_bytes: u64,
}

impl InputStats {
    fn add_to(&self, summary: &mut ConvertSummary) {
        summary.skipped_existing += self.skipped_existing;
        summary.failed_demos_dropped += self.failed_demos_dropped;
        summary.frames_dropped += self.frames_dropped;
        summary.frames_read += self.frames_read;
        summary.input_bytes += self.input_bytes;
    }
}

/// An input after the first pass.
enum Prepared {
    /// Nothing to write: already in the dataset, or its demo was left out.
    Nothing,
    /// A recording and the plan of its episode; the images are read in the second pass.
    Recording {
        recording: Box<dyn Recording>,
        plan: Box<Plan>,
    },
    /// Per-step episodes, built and written one at a time in the second pass.
    Episodes(Box<dyn Iterator<Item = Result<RawEpisode>> + Send>),
}

/// A recording's episode, planned: every step but its images, and where the images are.
struct Plan {
    built: BuiltEpisode,
    /// Per step, per camera: the image's position among its topic's messages in file order.
    images: Vec<Vec<usize>>,
    /// Camera topics, in camera order.
    topics: Vec<String>,
    /// Where the recording ends early, when it was salvaged.
    truncation: Option<TruncatedInput>,
    /// The camera frames as the first pass read them; `None` when the second pass reads
    /// them from the recording again.
    spill: Option<Spill>,
}

/// Convert `inputs` (files or folders) into the dataset at `out`.
///
/// Two passes per recording keep memory flat however long a recording is: the first reads
/// the small streams (poses, gripper, camera info, frame times) and plans the episode, in
/// parallel over a window of inputs; the second, in input order and overlapping the next
/// window's first pass, reads the camera topics again and streams the planned steps with their
/// images into the writer.
pub fn convert(inputs: &[PathBuf], out: &Path, options: &ConvertOptions) -> Result<ConvertSummary> {
    let files = expand_inputs(inputs, &options.readers)?;
    let sources: Vec<String> = files.iter().map(|p| source_name(p)).collect();
    let existing: HashSet<String> = if out.join("dataset.json").exists() {
        existing_sources(out, &sources)?
    } else {
        HashSet::new()
    };
    let mut summary = ConvertSummary {
        out: out.display().to_string(),
        inputs: files.len(),
        ..ConvertSummary::default()
    };
    let mut writer: Option<DatasetWriter> = None;

    type Window = Vec<(usize, Result<(Prepared, InputStats)>)>;
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Window>(1);
        let (files, sources, existing) = (&files, &sources, &existing);
        scope.spawn(move || {
            let mut start = 0;
            while start < files.len() {
                let end = (start + options.window).min(files.len());
                let window: Window = (start..end)
                    .into_par_iter()
                    .map(|i| (i, prepare(&files[i], &sources[i], existing, options)))
                    .collect();
                if tx.send(window).is_err() {
                    return; // the writing side stopped
                }
                start = end;
            }
        });
        for window in rx {
            for (i, prepared) in window {
                let path = &files[i];
                let written = prepared.and_then(|(prepared, stats)| {
                    stats.add_to(&mut summary);
                    let mut target = Target {
                        writer: &mut writer,
                        out,
                        sources,
                        existing,
                        options,
                    };
                    target.write(prepared, &mut summary)
                });
                options.progress.advance(1);
                if let Err(e) = written {
                    if options.fail_fast || e.is_fatal() {
                        return Err(e);
                    }
                    record_failure(&mut summary, path, e);
                }
            }
        }
        Ok(())
    })?;
    if let Some(w) = writer {
        summary.dataset = Some(w.finish().map_err(|source| Error::Schema {
            path: out.to_path_buf(),
            source,
        })?);
    }
    if summary.episodes_written == 0 && summary.skipped_existing == 0 {
        return Err(Error::NothingConverted {
            failed: summary.failures.len(),
            first: summary.failures.first().map(|f| f.cause.clone()),
        });
    }
    Ok(summary)
}

fn record_failure(summary: &mut ConvertSummary, path: &Path, e: Error) {
    tracing::warn!(file = %path.display(), "skipped: {e}");
    summary.failures.push(InputFailure {
        path: path.display().to_string(),
        error: e.to_string(),
        cause: Arc::new(e),
    });
}

/// The sources of the dataset at `out` that a run of `inputs` (their sources) skips: all of
/// its episodes', but those of the first part a power cut left short and of the parts after it,
/// which the writer drops when it resumes the dataset and this run converts again. Every one of
/// them must then be among the inputs, or the run would lose them.
fn existing_sources(out: &Path, inputs: &[String]) -> Result<HashSet<String>> {
    let schema = |source| Error::Schema {
        path: out.to_path_buf(),
        source,
    };
    let reader = DatasetReader::open(out).map_err(schema)?;
    let episodes = reader.episodes();
    let torn = tracekit_schema::first_part_not_whole(out, episodes).map_err(schema)?;
    if let Some(torn) = &torn {
        let inputs: HashSet<&str> = inputs.iter().map(String::as_str).collect();
        let mut missing: Vec<String> = Vec::new();
        for e in &episodes[torn.kept..] {
            let source = source_key(&e.source);
            let is_input = input_names(source).any(|name| inputs.contains(name));
            if !is_input && !missing.iter().any(|m| m == source) {
                missing.push(source.to_string());
            }
        }
        if !missing.is_empty() {
            return Err(Error::PartNotWhole {
                out: out.to_path_buf(),
                file: torn.file.clone(),
                problem: torn.problem.clone(),
                missing,
            });
        }
    }
    let whole = torn.map_or(episodes.len(), |torn| torn.kept);
    Ok(episodes[..whole]
        .iter()
        .map(|e| source_key(&e.source).to_string())
        .collect())
}

/// The first pass over one input.
fn prepare(
    path: &Path,
    source: &str,
    existing: &HashSet<String>,
    options: &ConvertOptions,
) -> Result<(Prepared, InputStats)> {
    if existing.contains(source) {
        let stats = InputStats {
            skipped_existing: 1,
            ..InputStats::default()
        };
        return Ok((Prepared::Nothing, stats));
    }
    let reader = options
        .readers
        .iter()
        .find(|r| r.accepts(path))
        .ok_or_else(|| Error::UnknownInput {
            path: path.to_path_buf(),
            problem: InputProblem::NoReader,
        })?;
    let mut stats = InputStats {
        input_bytes: crate::inspect::dir_or_file_size(path),
        ..InputStats::default()
    };
    let prepared = match reader.open_salvaging(path, options.profile.as_ref(), options.salvage)? {
        Source::Recording(mut recording) => {
            let Assembled {
                raw,
                keys,
                topics,
                truncation,
                trimmed,
                spill,
            } = assemble(recording.as_mut(), source, options)?;
            stats.frames_read = raw.frames.len() + raw.dropped_frames + trimmed;
            stats.frames_dropped = raw.dropped_frames;
            match finish_episode(raw, options, &mut stats)? {
                Some(built) => {
                    let images = built.kept.iter().map(|&i| keys[i].clone()).collect();
                    let truncation = truncation.map(|mut t| {
                        t.steps = built.episode.steps.len();
                        t
                    });
                    Prepared::Recording {
                        recording,
                        plan: Box::new(Plan {
                            built,
                            images,
                            topics,
                            truncation,
                            spill,
                        }),
                    }
                }
                None => Prepared::Nothing,
            }
        }
        Source::Episodes(episodes) => Prepared::Episodes(episodes),
    };
    Ok((prepared, stats))
}

/// The failed-demo filter and [`episode::build_episode`]; `None` for a demo left out.
fn finish_episode(
    raw: RawEpisode,
    options: &ConvertOptions,
    stats: &mut InputStats,
) -> Result<Option<BuiltEpisode>> {
    let listed_failed = {
        let name = raw
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned());
        let stem = raw
            .path
            .file_stem()
            .map(|n| n.to_string_lossy().into_owned());
        [name, stem, Some(raw.source.clone())]
            .into_iter()
            .flatten()
            .any(|n| options.failed_list.contains(&n))
    };
    let mut raw = raw;
    if listed_failed {
        raw.success = Some(false);
    }
    if raw.success == Some(false) && !options.keep_failed {
        tracing::info!(file = %raw.path.display(), "failed demo left out");
        stats.failed_demos_dropped += 1;
        return Ok(None);
    }
    episode::build_episode(raw, &options.episode).map(Some)
}

/// The second pass: where prepared inputs are written.
struct Target<'a> {
    writer: &'a mut Option<DatasetWriter>,
    out: &'a Path,
    sources: &'a [String],
    existing: &'a HashSet<String>,
    options: &'a ConvertOptions,
}

impl Target<'_> {
    fn write(&mut self, prepared: Prepared, summary: &mut ConvertSummary) -> Result<()> {
        match prepared {
            Prepared::Nothing => Ok(()),
            Prepared::Recording {
                mut recording,
                plan,
            } => {
                let (steps, noops) = (plan.built.episode.steps.len(), plan.built.noops_removed);
                let (codec, out) = (self.options.image_codec, self.out);
                let timing = plan.built.camera_timing.clone();
                let truncation = plan.truncation.clone();
                let writer = self.writer_for(&plan.built)?;
                write_streamed(writer, recording.as_mut(), plan, codec, out)?;
                writer.record_camera_timing(&timing);
                CameraTiming::merge_all(&mut summary.cameras, &timing);
                summary.truncated.extend(truncation);
                summary.episodes_written += 1;
                summary.steps_written += steps as u64;
                summary.noops_removed += noops;
                Ok(())
            }
            Prepared::Episodes(episodes) => {
                for raw in episodes {
                    let raw = raw?;
                    if self.existing.contains(&raw.source) {
                        summary.skipped_existing += 1;
                        continue;
                    }
                    let mut stats = InputStats {
                        frames_read: raw.frames.len() + raw.dropped_frames,
                        frames_dropped: raw.dropped_frames,
                        ..InputStats::default()
                    };
                    let built = finish_episode(raw, self.options, &mut stats);
                    stats.add_to(summary);
                    let Some(built) = built? else {
                        continue;
                    };
                    let out = self.out;
                    let writer = self.writer_for(&built)?;
                    writer
                        .write_episode(&built.episode)
                        .map_err(|source| Error::Schema {
                            path: out.to_path_buf(),
                            source,
                        })?;
                    writer.record_camera_timing(&built.camera_timing);
                    CameraTiming::merge_all(&mut summary.cameras, &built.camera_timing);
                    summary.episodes_written += 1;
                    summary.steps_written += built.episode.steps.len() as u64;
                    summary.noops_removed += built.noops_removed;
                }
                Ok(())
            }
        }
    }

    /// The writer, created for the first episode (so that a run where nothing converts leaves
    /// no files); an episode with other cameras than the dataset's is an error.
    fn writer_for(&mut self, built: &BuiltEpisode) -> Result<&mut DatasetWriter> {
        let schema_err = |source| Error::Schema {
            path: self.out.to_path_buf(),
            source,
        };
        if self.writer.is_none() {
            let mut meta = DatasetMeta::new(built.fps, built.cameras.clone());
            meta.provenance.command = self.options.command.clone();
            meta.provenance.sources = self.sources.to_vec();
            meta.joint_names = built.joint_names.clone();
            let mut wopts = WriterOptions::new().resume(true).sync(self.options.sync);
            if let Some(b) = self.options.part_size_bytes {
                wopts = wopts.part_size_bytes(b);
            }
            *self.writer = Some(DatasetWriter::create(self.out, meta, wopts).map_err(schema_err)?);
        }
        let Some(writer) = self.writer.as_mut() else {
            unreachable!("the writer was created above")
        };
        let expected: Vec<String> = writer.meta().camera_names();
        let found: Vec<String> = built.cameras.iter().map(|c| c.name.clone()).collect();
        if expected != found {
            return Err(Error::CameraMismatch {
                path: PathBuf::from(&built.episode.source),
                expected,
                found,
            });
        }
        Ok(writer)
    }
}

/// Raw frames encoded together, in parallel, in the second pass.
const RAW_BATCH: usize = 16;

/// The second pass over a recording: read its camera topics again and stream the planned
/// steps, each with its images, into the writer. Compressed images are stored as they are,
/// raw ones encoded once. Steps are written as soon as all their images have come, so only
/// the frames between the cameras' streams are held.
fn write_streamed(
    writer: &mut DatasetWriter,
    recording: &mut dyn Recording,
    plan: Box<Plan>,
    codec: ImageCodec,
    out: &Path,
) -> Result<()> {
    let Plan {
        built,
        images,
        topics,
        spill,
        ..
    } = *plan;
    let episode = built.episode;
    let info = EpisodeInfo {
        task: episode.task,
        group: episode.group,
        success: episode.success,
        source: episode.source,
        start_time_ns: episode.start_time_ns,
    };
    let schema_err = |source| Error::Schema {
        path: out.to_path_buf(),
        source,
    };
    writer.begin_episode(info).map_err(schema_err)?;
    let mut stream = StepStream::new(episode.steps, &images, topics.len());
    let streamed = match spill {
        Some(mut spill) => stream.run_spilled(writer, &mut spill, recording.path(), out),
        None => stream.run(writer, recording, &topics, codec, out),
    };
    // A failed write can also surface when the episode ends (its row groups are written on a
    // thread of their own): it takes the episode and its part the same way.
    match streamed.and_then(|()| writer.end_episode().map(drop).map_err(schema_err)) {
        Ok(()) => Ok(()),
        Err(e) => {
            if writer.abort_episode() {
                return Err(Error::PartLost {
                    path: recording.path().to_path_buf(),
                    error: Box::new(e),
                });
            }
            Err(e)
        }
    }
}

/// Messages a reader thread may be ahead of their consumer: [`PREFETCH_BATCHES`] batches, each
/// closed at [`PREFETCH_BATCH`] messages or [`PREFETCH_BATCH_BYTES`] of image data, whichever
/// comes first, handed over a batch at a time so that the two threads wake each other once per
/// batch, not once per message. The count bounds the small messages (a 200 Hz pose stream
/// would otherwise wake the consumer every few dozen microseconds), the bytes the frames (a
/// few MB in flight, raw frames included).
const PREFETCH_BATCH: usize = 256;
const PREFETCH_BATCH_BYTES: usize = 1 << 20;
const PREFETCH_BATCHES: usize = 2;

/// The bytes of image data a message carries (0 for the small kinds).
fn image_bytes(message: &Result<TimedMessage>) -> usize {
    match message {
        Ok(TimedMessage {
            message: Message::CompressedImage(c),
            ..
        }) => c.data.len(),
        Ok(TimedMessage {
            message: Message::Image(i),
            ..
        }) => i.data.len(),
        _ => 0,
    }
}

/// Items gathered into the batches a reading thread hands over (see [`PREFETCH_BATCH`]).
struct Batcher<T> {
    batch: Vec<T>,
    bytes: usize,
}

impl<T> Batcher<T> {
    fn new() -> Self {
        Self {
            batch: Vec::with_capacity(PREFETCH_BATCH),
            bytes: 0,
        }
    }

    /// Adds `item` of `bytes` of image data; the batch, when it is full or `close` is set.
    fn push(&mut self, item: T, bytes: usize, close: bool) -> Option<Vec<T>> {
        self.batch.push(item);
        self.bytes += bytes;
        let full = self.batch.len() == PREFETCH_BATCH || self.bytes >= PREFETCH_BATCH_BYTES;
        (full || close).then(|| {
            self.bytes = 0;
            std::mem::replace(&mut self.batch, Vec::with_capacity(PREFETCH_BATCH))
        })
    }

    /// What is left, if anything.
    fn rest(self) -> Option<Vec<T>> {
        (!self.batch.is_empty()).then_some(self.batch)
    }
}

/// `consume` over `messages`, which are read on a thread of their own up to
/// ([`PREFETCH_BATCHES`] + 1) batches ahead: reading (decompression, decoding) and what is done
/// with the messages (collecting, placing images, writing steps) overlap on two cores, in the
/// same order. When `consume` returns early it drops its receiver, and the reader stops at its
/// next batch.
fn prefetched<R>(
    messages: MessageIter<'_>,
    consume: impl FnOnce(&mut dyn Iterator<Item = Result<TimedMessage>>) -> R,
) -> R {
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<Result<TimedMessage>>>(PREFETCH_BATCHES);
        scope.spawn(move || {
            let mut batcher = Batcher::new();
            for m in messages {
                let (bytes, failed) = (image_bytes(&m), m.is_err());
                if let Some(batch) = batcher.push(m, bytes, failed)
                    && tx.send(batch).is_err()
                {
                    return;
                }
            }
            if let Some(batch) = batcher.rest() {
                let _ = tx.send(batch);
            }
        });
        consume(&mut rx.into_iter().flatten())
    })
}

/// The steps of a planned episode waiting for their images.
struct StepStream {
    /// Per camera: image position in file order -> the steps that use it.
    wanted: Vec<HashMap<usize, Vec<usize>>>,
    /// Steps not written yet; the first is step `next`.
    steps: std::collections::VecDeque<Step>,
    next: usize,
    /// Images that came for steps not written yet.
    images: std::collections::BTreeMap<usize, Vec<Option<Vec<u8>>>>,
    cameras: usize,
}

impl StepStream {
    fn new(steps: Vec<Step>, images: &[Vec<usize>], cameras: usize) -> Self {
        let mut wanted: Vec<HashMap<usize, Vec<usize>>> = vec![HashMap::new(); cameras];
        for (j, ordinals) in images.iter().enumerate() {
            for (k, &o) in ordinals.iter().enumerate() {
                wanted[k].entry(o).or_default().push(j);
            }
        }
        Self {
            wanted,
            steps: steps.into(),
            next: 0,
            images: Default::default(),
            cameras,
        }
    }

    fn run(
        &mut self,
        writer: &mut DatasetWriter,
        recording: &mut dyn Recording,
        topics: &[String],
        codec: ImageCodec,
        out: &Path,
    ) -> Result<()> {
        let path = recording.path().to_path_buf();
        let total = self.steps.len();
        let mut unique = topics.to_vec();
        unique.sort();
        unique.dedup();
        let mut ordinals = vec![0usize; self.cameras];
        let mut raw: Vec<(usize, Vec<usize>, i64, Image)> = Vec::new();
        let messages = recording.messages(&unique)?;
        prefetched(messages, |messages| -> Result<()> {
            for m in messages {
                let m = m?;
                let Some(k) = topics.iter().position(|t| *t == m.topic) else {
                    continue;
                };
                let ordinal = ordinals[k];
                ordinals[k] += 1;
                let Some(users) = self.wanted[k].remove(&ordinal) else {
                    continue;
                };
                let stamp = m.stamp_ns();
                match m.message {
                    Message::CompressedImage(c) => self.place(k, users, Vec::from(c.data)),
                    Message::Image(i) => {
                        raw.push((k, users, stamp, i));
                        if raw.len() >= RAW_BATCH {
                            self.encode(&mut raw, topics, codec, &path)?;
                        }
                    }
                    other => {
                        return Err(Error::Unsupported {
                            path: path.clone(),
                            topic: m.topic,
                            what: UnsupportedKind::CameraMessage { kind: other.kind() },
                        });
                    }
                }
                self.drain(writer, out)?;
            }
            self.encode(&mut raw, topics, codec, &path)?;
            self.drain(writer, out)
        })?;
        if self.next < total {
            return Err(Error::Changed {
                path,
                found: self.next,
                total,
            });
        }
        Ok(())
    }

    /// [`StepStream::run`] over the frames the first pass kept (compressed images only, in
    /// the order it read them), without reading the recording again. The spill is read on a
    /// thread of its own, ahead of the encoding, like a recording's second read.
    fn run_spilled(
        &mut self,
        writer: &mut DatasetWriter,
        spill: &mut Spill,
        path: &Path,
        out: &Path,
    ) -> Result<()> {
        let total = self.steps.len();
        let spill_err = |source: std::io::Error| Error::Spill {
            path: path.to_path_buf(),
            source,
        };
        let mut replay = spill.replay().map_err(spill_err)?;
        // Each frame's ordinal among its camera's frames, in spill order, when a step uses it;
        // the others are passed over unread.
        let mut ordinals = vec![0usize; self.cameras];
        let wanted: Vec<Option<usize>> = replay
            .cameras()
            .map(|k| {
                let ordinal = ordinals[k];
                ordinals[k] += 1;
                self.wanted[k].contains_key(&ordinal).then_some(ordinal)
            })
            .collect();
        std::thread::scope(|scope| -> Result<()> {
            type Batch = std::io::Result<Vec<(usize, usize, Vec<u8>)>>;
            let (tx, rx) = std::sync::mpsc::sync_channel::<Batch>(PREFETCH_BATCHES);
            scope.spawn(move || {
                let mut batcher = Batcher::new();
                for wanted in wanted {
                    let Some((k, len)) = replay.next_frame() else {
                        break;
                    };
                    let read = match wanted {
                        None => replay.skip(len).map(|()| None),
                        Some(ordinal) => replay.read(len).map(|bytes| Some((k, ordinal, bytes))),
                    };
                    let frame = match read {
                        Ok(None) => continue,
                        Ok(Some(frame)) => frame,
                        Err(e) => {
                            let _ = tx.send(Err(e));
                            return;
                        }
                    };
                    let bytes = frame.2.len();
                    if let Some(batch) = batcher.push(frame, bytes, false)
                        && tx.send(Ok(batch)).is_err()
                    {
                        return;
                    }
                }
                if let Some(batch) = batcher.rest() {
                    let _ = tx.send(Ok(batch));
                }
            });
            'frames: for batch in rx {
                for (k, ordinal, bytes) in batch.map_err(spill_err)? {
                    let Some(users) = self.wanted[k].remove(&ordinal) else {
                        continue;
                    };
                    self.place(k, users, bytes);
                    self.drain(writer, out)?;
                    if self.next == total {
                        break 'frames;
                    }
                }
            }
            Ok(())
        })?;
        if self.next < total {
            return Err(Error::SpillIncomplete {
                path: path.to_path_buf(),
                found: self.next,
                total,
            });
        }
        Ok(())
    }

    /// Encode the raw frames gathered so far (in parallel) and place them.
    fn encode(
        &mut self,
        raw: &mut Vec<(usize, Vec<usize>, i64, Image)>,
        topics: &[String],
        codec: ImageCodec,
        path: &Path,
    ) -> Result<()> {
        let encoded: Vec<Result<Vec<u8>>> = raw
            .par_iter()
            .map(|(k, _, stamp, img)| {
                encode_raw_image(img, codec).map_err(|problem| Error::Image {
                    path: path.to_path_buf(),
                    topic: topics[*k].clone(),
                    time_ns: *stamp,
                    problem,
                })
            })
            .collect();
        for ((k, users, _, _), bytes) in raw.drain(..).zip(encoded) {
            self.place(k, users, bytes?);
        }
        Ok(())
    }

    fn place(&mut self, camera: usize, users: Vec<usize>, bytes: Vec<u8>) {
        let last = users.len().saturating_sub(1);
        let mut bytes = Some(bytes);
        for (n, step) in users.into_iter().enumerate() {
            let image = if n == last {
                bytes.take().unwrap_or_default()
            } else {
                bytes.clone().unwrap_or_default()
            };
            self.images
                .entry(step)
                .or_insert_with(|| vec![None; self.cameras])[camera] = Some(image);
        }
    }

    /// Write the steps, in order, whose images have all come.
    fn drain(&mut self, writer: &mut DatasetWriter, out: &Path) -> Result<()> {
        while let Some(entry) = self.images.first_entry() {
            if *entry.key() != self.next || entry.get().iter().any(Option::is_none) {
                return Ok(());
            }
            let images = entry.remove();
            let Some(mut step) = self.steps.pop_front() else {
                return Ok(());
            };
            step.images = images
                .into_iter()
                .map(|bytes| EncodedImage {
                    bytes: bytes.unwrap_or_default(),
                    path: None,
                })
                .collect();
            writer.push_step(step).map_err(|source| Error::Schema {
                path: out.to_path_buf(),
                source,
            })?;
            self.next += 1;
        }
        Ok(())
    }
}

/// Streams of one recording, collected for the profile's roles.
#[derive(Default)]
struct Streams {
    /// Per camera: (stamp, position among the topic's messages in file order), in log order.
    /// Payloads are not kept: they are read again when the episode is written.
    frames: Vec<Vec<(i64, usize)>>,
    /// Per camera: the payload of its first frame in log order (for the encoding and size).
    first_image: Vec<Option<FirstImage>>,
    infos: Vec<Option<CameraInfo>>,
    /// Frame id of each camera's images.
    image_frames: Vec<Option<String>>,
    poses: Vec<(i64, RawPose)>,
    gripper: Vec<(i64, f64)>,
    gripper_joints_seen: Vec<String>,
    tf_static: Vec<TransformStamped>,
    task: Option<String>,
    outcome: Option<String>,
    counts: HashMap<String, usize>,
    /// The camera frames in file order, for the second pass.
    spill: Option<Spill>,
}

enum FrameImage {
    Compressed { format: String, data: Bytes },
    Raw(Image),
}

impl FrameImage {
    /// The image with bytes of its own: a compressed frame's bytes are a view of the chunk
    /// they were read in, which a frame kept for the whole conversion would hold in memory.
    fn detached(self) -> Self {
        match self {
            Self::Compressed { format, data } => Self::Compressed {
                format,
                data: Bytes::copy_from_slice(&data),
            },
            raw => raw,
        }
    }
}

/// The first frame of a camera: its log order key, stamp and payload.
struct FirstImage {
    key: (i64, usize),
    stamp: i64,
    image: FrameImage,
}

/// Check that `stamp` does not go back (strictly increasing when `strict`).
fn check_monotonic(
    path: &Path,
    topic: &str,
    last: Option<i64>,
    stamp: i64,
    strict: bool,
) -> Result<()> {
    if let Some(prev) = last
        && (stamp < prev || (strict && stamp == prev))
    {
        return Err(Error::NonMonotonic {
            path: path.to_path_buf(),
            topic: topic.to_string(),
            time_ns: stamp,
            previous_ns: prev,
        });
    }
    Ok(())
}

fn collect(recording: &mut dyn Recording, profile: &Profile, spill: bool) -> Result<Streams> {
    let path = recording.path().to_path_buf();
    let n = profile.cameras.len();
    let mut s = Streams {
        frames: (0..n).map(|_| Vec::new()).collect(),
        first_image: (0..n).map(|_| None).collect(),
        infos: vec![None; n],
        image_frames: vec![None; n],
        ..Streams::default()
    };
    let pose_topic = profile.ee_pose.topic.clone();
    let tf_pair = match (&profile.ee_pose.parent, &profile.ee_pose.child) {
        (Some(p), Some(c)) if pose_topic.is_none() => Some((p.clone(), c.clone())),
        _ => None,
    };
    let topics = profile.topics();
    // Messages may come in file order; keep log order per stream for the clock checks. Image
    // payloads are dropped as they are read (all but each camera's first), so this pass holds
    // only the small streams, however long the recording.
    let mut logged: Vec<(i64, usize, TimedPayload)> = Vec::new();
    let mut ordinals = vec![0usize; n];
    // The compressed frames are kept on disk for the second pass (see `spill`).
    let mut spill = if spill && !recording.rereads_cheaply() {
        Spill::new()
    } else {
        None
    };
    let mut seq = 0usize;
    prefetched(recording.messages(&topics)?, |messages| -> Result<()> {
        for m in messages {
            let m = m?;
            *s.counts.entry(m.topic.clone()).or_default() += 1;
            seq += 1;
            let Some(k) = profile.cameras.iter().position(|c| c.topic == m.topic) else {
                logged.push((m.log_time_ns, seq, TimedPayload::Message(Box::new(m))));
                continue;
            };
            let ordinal = ordinals[k];
            ordinals[k] += 1;
            let stamp = m.stamp_ns();
            let kind = m.message.kind();
            let (frame_id, image) = match m.message {
                Message::CompressedImage(c) => {
                    if spill.as_mut().is_some_and(|sp| !sp.push(k, &c.data)) {
                        spill = None;
                    }
                    (
                        c.header.frame_id,
                        FrameImage::Compressed {
                            format: c.format,
                            data: c.data,
                        },
                    )
                }
                Message::Image(i) => {
                    // Raw frames are encoded in the second pass, from the whole message.
                    spill = None;
                    raw_layout(&i).map_err(|problem| Error::Image {
                        path: path.clone(),
                        topic: m.topic.clone(),
                        time_ns: stamp,
                        problem,
                    })?;
                    (i.header.frame_id.clone(), FrameImage::Raw(i))
                }
                _ => {
                    return Err(Error::Unsupported {
                        path: path.clone(),
                        topic: m.topic,
                        what: UnsupportedKind::CameraMessage { kind },
                    });
                }
            };
            let key = (m.log_time_ns, seq);
            if s.first_image[k].as_ref().is_none_or(|f| key < f.key) {
                s.first_image[k] = Some(FirstImage {
                    key,
                    stamp,
                    image: image.detached(),
                });
            }
            logged.push((
                m.log_time_ns,
                seq,
                TimedPayload::Frame {
                    camera: k,
                    ordinal,
                    stamp,
                    frame_id,
                },
            ));
        }
        Ok(())
    })?;
    s.spill = spill.and_then(Spill::finish);
    logged.sort_by_key(|(t, seq, _)| (*t, *seq));
    let mut last_frame: Vec<Option<i64>> = vec![None; n];
    let mut last_pose: Option<i64> = None;
    let mut last_gripper: Option<i64> = None;
    for (_, _, payload) in logged {
        let m = match payload {
            TimedPayload::Frame {
                camera: k,
                ordinal,
                stamp,
                frame_id,
            } => {
                let topic = &profile.cameras[k].topic;
                check_monotonic(&path, topic, last_frame[k], stamp, true)?;
                last_frame[k] = Some(stamp);
                if s.image_frames[k].is_none() && !frame_id.is_empty() {
                    s.image_frames[k] = Some(frame_id);
                }
                s.frames[k].push((stamp, ordinal));
                continue;
            }
            TimedPayload::Message(m) => *m,
        };
        let stamp = m.stamp_ns();
        let topic = m.topic.clone();
        for (k, cam) in profile.cameras.iter().enumerate() {
            if cam.info_topic.as_deref() == Some(topic.as_str())
                && s.infos[k].is_none()
                && let Message::CameraInfo(info) = &m.message
            {
                s.infos[k] = Some(info.clone());
            }
        }
        if pose_topic.as_deref() == Some(topic.as_str()) {
            let pose = match &m.message {
                Message::PoseStamped(p) => Some(p.pose),
                Message::TransformStamped(t) => Some(t.transform),
                _ => None,
            };
            let Some(pose) = pose else {
                return Err(Error::Unsupported {
                    path,
                    topic,
                    what: UnsupportedKind::PoseMessage {
                        kind: m.message.kind(),
                    },
                });
            };
            check_monotonic(&path, &topic, last_pose, stamp, false)?;
            last_pose = Some(stamp);
            s.poses.push((stamp, pose));
        }
        if let (Some((parent, child)), Message::TfMessage(tf)) = (&tf_pair, &m.message)
            && profile.ee_pose.tf_topics.contains(&topic)
        {
            for t in &tf.transforms {
                if &t.header.frame_id == parent && &t.child_frame_id == child {
                    let stamp = if t.header.stamp_ns != 0 {
                        t.header.stamp_ns
                    } else {
                        m.log_time_ns
                    };
                    check_monotonic(&path, &topic, last_pose, stamp, false)?;
                    last_pose = Some(stamp);
                    s.poses.push((stamp, t.transform));
                }
            }
        }
        if let Some(g) = &profile.gripper
            && g.topic == topic
            && let Message::JointState(j) = &m.message
        {
            match j.name.iter().position(|n| n == &g.joint) {
                Some(i) => {
                    let Some(&p) = j.position.get(i) else {
                        return Err(Error::BadValue {
                            path,
                            topic,
                            time_ns: stamp,
                            problem: ValueProblem::NoJointPosition {
                                joint: g.joint.clone(),
                            },
                        });
                    };
                    if !p.is_finite() {
                        return Err(Error::BadValue {
                            path,
                            topic,
                            time_ns: stamp,
                            problem: ValueProblem::JointPosition {
                                joint: g.joint.clone(),
                                value: p,
                            },
                        });
                    }
                    check_monotonic(&path, &topic, last_gripper, stamp, false)?;
                    last_gripper = Some(stamp);
                    s.gripper.push((stamp, g.normalise(p)));
                }
                None => {
                    for name in &j.name {
                        if !s.gripper_joints_seen.contains(name) {
                            s.gripper_joints_seen.push(name.clone());
                        }
                    }
                }
            }
        }
        if topic == profile.tf_static_topic
            && let Message::TfMessage(tf) = &m.message
        {
            s.tf_static.extend(tf.transforms.iter().cloned());
        }
        if let Message::String(text) = &m.message {
            if profile.task.topic.as_deref() == Some(topic.as_str()) && s.task.is_none() {
                s.task = Some(text.data.trim().to_string());
            }
            if profile.outcome.as_ref().is_some_and(|o| o.topic == topic) {
                s.outcome = Some(text.data.trim().to_string());
            }
        }
    }
    Ok(s)
}

/// A message of the first pass: a camera frame without its payload, or any other message.
enum TimedPayload {
    Frame {
        camera: usize,
        ordinal: usize,
        stamp: i64,
        frame_id: String,
    },
    Message(Box<crate::messages::TimedMessage>),
}

/// The default profile for a recording: the synth profile when its required topics are there,
/// else one suggested from the topics.
fn auto_profile(recording: &mut dyn Recording, topics: Vec<TopicInfo>) -> Result<Profile> {
    let path = recording.path().to_path_buf();
    if !topics.is_empty()
        && topics
            .iter()
            .all(|t| crate::cdr::Wire::from_encoding(&t.encoding).is_none())
    {
        let mut encodings: Vec<String> = topics.iter().map(|t| t.encoding.clone()).collect();
        encodings.sort();
        encodings.dedup();
        return Err(Error::Unsupported {
            path,
            topic: "(all)".into(),
            what: UnsupportedKind::Encodings { encodings },
        });
    }
    suggest_profile(&topics, |t| first_joint_names(recording, t)).map_err(|problem| {
        Error::NoProfile {
            path: path.clone(),
            problem,
            available: topics
                .iter()
                .map(|t| format!("{} ({})", t.topic, t.message_type))
                .collect(),
        }
    })
}

/// Required topics the recording lacks, as an error listing what it has.
fn missing_topic(
    recording: &mut dyn Recording,
    profile: &Profile,
    streams: &Streams,
) -> Result<()> {
    for need in profile.needs().into_iter().filter(|n| n.required) {
        if streams.counts.get(&need.topic).copied().unwrap_or(0) == 0 {
            let available = recording
                .topics()
                .map(|ts| {
                    ts.into_iter()
                        .map(|t| format!("{} ({}, {})", t.topic, t.message_type, t.message_count))
                        .collect()
                })
                .unwrap_or_default();
            return Err(Error::MissingTopic {
                path: recording.path().to_path_buf(),
                role: need.role,
                topic: need.topic,
                profile: if profile.name.is_empty() {
                    "given".into()
                } else {
                    profile.name.clone()
                },
                available,
            });
        }
    }
    Ok(())
}

/// Read one recording's small streams into an aligned episode (the first pass).
fn assemble(
    recording: &mut dyn Recording,
    source: &str,
    options: &ConvertOptions,
) -> Result<Assembled> {
    let path = recording.path().to_path_buf();
    let (profile, mut streams) = match &options.profile {
        Some(p) => {
            let s = collect(recording, p, options.spill)?;
            missing_topic(recording, p, &s)?;
            (p.clone(), s)
        }
        None => {
            // The synth profile when the recording has its topics, else a suggested one. The
            // topic list (from the summary of an indexed MCAP) decides without reading the
            // messages, so a recording is read once for the first pass, not once per profile.
            let synth = Profile::synth();
            let listed = recording.listed_topics()?;
            let has = |topic: &str| {
                listed
                    .iter()
                    .any(|t| t.topic == topic && t.message_count > 0)
            };
            let synth_listed = synth
                .needs()
                .into_iter()
                .filter(|n| n.required)
                .all(|n| has(&n.topic));
            let from_synth = if synth_listed {
                let s = collect(recording, &synth, options.spill)?;
                let fits = synth
                    .needs()
                    .into_iter()
                    .filter(|n| n.required)
                    .all(|n| s.counts.get(&n.topic).copied().unwrap_or(0) > 0);
                fits.then_some(s)
            } else {
                None
            };
            match from_synth {
                Some(s) => (synth, s),
                None => {
                    let p = auto_profile(recording, listed)?;
                    tracing::info!(file = %path.display(), "using a suggested profile:\n{}", p.to_toml());
                    let s = collect(recording, &p, options.spill)?;
                    missing_topic(recording, &p, &s)?;
                    (p, s)
                }
            }
        }
    };
    let truncation = recording.truncation();
    let spill = streams.spill.take();
    let mut assembled = build_raw(
        &path,
        source,
        &profile,
        streams,
        options,
        truncation.as_ref(),
    )?;
    if let Some(t) = truncation {
        let start = assembled
            .raw
            .frames
            .first()
            .map_or(t.last_message_ns, |f| f.time_ns);
        assembled.raw.source = truncated_source(source, &t, start);
        assembled.truncation = Some(TruncatedInput {
            path: path.display().to_string(),
            file: t.file.display().to_string(),
            last_message_ns: t.last_message_ns,
            at_secs: (t.last_message_ns - start) as f64 * 1e-9,
            reason: t.reason,
            steps: 0,
            frames_trimmed: assembled.trimmed,
        });
    }
    assembled.spill = spill;
    Ok(assembled)
}

/// The `source` of an episode salvaged from a truncated recording: the resume key, then a note.
fn truncated_source(source: &str, t: &crate::messages::Truncation, start_ns: i64) -> String {
    format!(
        "{source}{TRUNCATED_NOTE}{:.3} s: the last whole message is at {} ns)",
        (t.last_message_ns - start_ns) as f64 * 1e-9,
        t.last_message_ns
    )
}

/// A recording's episode after the first pass: aligned frames without images, and where to
/// find each frame's images.
struct Assembled {
    raw: RawEpisode,
    /// Per frame, per camera: the image's position among its topic's messages in file order.
    keys: Vec<Vec<usize>>,
    /// Camera topics, in camera order.
    topics: Vec<String>,
    /// Where the recording ends early, when it was salvaged.
    truncation: Option<TruncatedInput>,
    /// Third-view frames left out at the cut of a truncated recording.
    trimmed: usize,
    /// The camera frames as the first pass read them.
    spill: Option<Spill>,
}

fn build_raw(
    path: &Path,
    source: &str,
    profile: &Profile,
    mut s: Streams,
    options: &ConvertOptions,
    truncation: Option<&crate::messages::Truncation>,
) -> Result<Assembled> {
    let reference = profile
        .cameras
        .iter()
        .position(|c| c.role == CameraRole::ThirdView)
        .ok_or_else(|| Error::Profile {
            path: PathBuf::from(&profile.name),
            problem: crate::error::ProfileProblem::NoThirdView,
        })?;
    let pose_topic = profile
        .ee_pose
        .topic
        .clone()
        .unwrap_or_else(|| profile.ee_pose.tf_topics.join(" + "));
    if s.poses.is_empty() {
        return Err(Error::EmptyStream {
            path: path.to_path_buf(),
            topic: pose_topic,
            problem: match (&profile.ee_pose.parent, &profile.ee_pose.child) {
                (Some(p), Some(c)) => StreamProblem::NoTransform {
                    parent: p.clone(),
                    child: c.clone(),
                },
                _ => StreamProblem::NoPose,
            },
        });
    }
    let mut poses = Vec::with_capacity(s.poses.len());
    for (t, raw) in &s.poses {
        let pose = checked_pose(raw).map_err(|problem| Error::BadValue {
            path: path.to_path_buf(),
            topic: pose_topic.clone(),
            time_ns: *t,
            problem,
        })?;
        // Equal stamps: the later message wins.
        if poses.last().is_some_and(|p: &StampedPose| p.time_ns == *t) {
            poses.pop();
        }
        poses.push(StampedPose { time_ns: *t, pose });
    }
    if let Some(g) = &profile.gripper {
        if s.gripper.is_empty() {
            return Err(Error::EmptyStream {
                path: path.to_path_buf(),
                topic: g.topic.clone(),
                problem: StreamProblem::NoJoint {
                    joint: g.joint.clone(),
                    seen: s.gripper_joints_seen.clone(),
                },
            });
        }
        s.gripper.dedup_by(|b, a| a.0 == b.0);
    }
    let mut trimmed = 0;
    if let Some(t) = truncation {
        // A step is kept only when everything it is built from was written before the cut: the
        // other cameras' frames up to one tolerance after it, the pose and gripper samples
        // after it, with the recorder's latency. So the salvaged steps are the whole file's.
        let period = median_period_ns(&s.frames[reference].iter().map(|f| f.0).collect::<Vec<_>>())
            .unwrap_or(0);
        let widest = s
            .frames
            .iter()
            .map(|f| frame_period_ns(&f.iter().map(|x| x.0).collect::<Vec<_>>()).unwrap_or(0))
            .max()
            .unwrap_or(0);
        let margin = (widest as f64 * profile.alignment.tolerance_periods) as i64 + 2 * period;
        let cut = t.last_message_ns.saturating_sub(margin);
        let read = s.frames[reference].len();
        s.frames[reference].retain(|f| f.0 <= cut);
        trimmed = read - s.frames[reference].len();
    }
    let times: Vec<Vec<i64>> = s
        .frames
        .iter()
        .map(|f| f.iter().map(|(t, _)| *t).collect())
        .collect();
    let others: Vec<usize> = (0..profile.cameras.len())
        .filter(|k| *k != reference)
        .collect();
    let stream_times = StreamTimes {
        reference: &times[reference],
        others: others
            .iter()
            .map(|k| OtherCamera {
                name: &profile.cameras[*k].name,
                times: &times[*k],
            })
            .collect(),
        poses: &poses,
        gripper: profile.gripper.as_ref().map(|_| s.gripper.as_slice()),
    };
    let aligned = align(
        &stream_times,
        &AlignOptions {
            tolerance_periods: profile.alignment.tolerance_periods,
        },
    );
    let total = times[reference].len();
    if aligned.dropped > 0 {
        tracing::info!(file = %path.display(), dropped = aligned.dropped, total, "frames dropped in alignment");
    }
    // A frame was dropped whenever the limit is exceeded, so the first drop is known.
    if !options.allow_gaps
        && total > 0
        && aligned.dropped as f64 > profile.alignment.max_gap_fraction * total as f64
        && let Some((first_time_ns, first_reason)) = aligned.first_drop.clone()
    {
        return Err(Error::TooManyGaps {
            path: path.to_path_buf(),
            dropped: aligned.dropped,
            total,
            limit_percent: profile.alignment.max_gap_fraction * 100.0,
            first_time_ns,
            first_reason,
        });
    }

    // Camera metadata from the first frame and CameraInfo.
    let mut cameras = Vec::with_capacity(profile.cameras.len());
    for (k, cam) in profile.cameras.iter().enumerate() {
        let Some(FirstImage {
            stamp: t0,
            image: first,
            ..
        }) = &s.first_image[k]
        else {
            return Err(Error::EmptyStream {
                path: path.to_path_buf(),
                topic: cam.topic.clone(),
                problem: StreamProblem::NoImage,
            });
        };
        let (encoding, dims) = match first {
            FrameImage::Compressed { format, data } => {
                let enc = compressed_encoding(format, data).ok_or_else(|| Error::Image {
                    path: path.to_path_buf(),
                    topic: cam.topic.clone(),
                    time_ns: *t0,
                    problem: ImageProblem::CompressedFormat {
                        format: format.clone(),
                    },
                })?;
                (enc.to_string(), encoded_dimensions(data))
            }
            FrameImage::Raw(img) => (
                options.image_codec.name().to_string(),
                Some((img.width, img.height)),
            ),
        };
        let info = s.infos[k].as_ref();
        let (width, height) = match (info.filter(|i| i.width > 0 && i.height > 0), dims) {
            (Some(i), _) => (i.width, i.height),
            (None, Some(d)) => d,
            (None, None) => {
                return Err(Error::Image {
                    path: path.to_path_buf(),
                    topic: cam.topic.clone(),
                    time_ns: *t0,
                    problem: ImageProblem::NoSize,
                });
            }
        };
        let optical = cam
            .optical_frame
            .clone()
            .or_else(|| {
                info.map(|i| i.header.frame_id.clone())
                    .filter(|f| !f.is_empty())
            })
            .or_else(|| s.image_frames[k].clone());
        let calibration = info.and_then(|i| {
            calibration(
                i,
                width,
                height,
                optical.as_deref(),
                &profile.base_frame,
                &s.tf_static,
            )
        });
        cameras.push(CameraMeta {
            name: cam.name.clone(),
            role: cam.role,
            width,
            height,
            encoding,
            calibration,
        });
    }

    // The kept frames, each with the file position of its image per camera (the images are
    // read in the second pass, see `write_streamed`).
    let mut frames = Vec::with_capacity(aligned.frames.len());
    let mut keys = Vec::with_capacity(aligned.frames.len());
    for f in &aligned.frames {
        let mut ordinals = Vec::with_capacity(profile.cameras.len());
        let mut other_iter = f.others.iter();
        for k in 0..profile.cameras.len() {
            let idx = if k == reference {
                f.reference
            } else {
                *other_iter.next().unwrap_or(&0)
            };
            ordinals.push(s.frames[k][idx].1);
        }
        keys.push(ordinals);
        let p = f.pose.xyz();
        let q = f.pose.xyzw();
        frames.push(RawFrame {
            time_ns: f.time_ns,
            images: Vec::new(),
            pose: RawPose {
                position: p,
                orientation: q,
            },
            gripper: f.gripper,
            joints: None,
        });
    }
    let task = task_label(path, profile, &s)?;
    let success = profile.outcome.as_ref().and_then(|o| {
        s.outcome
            .as_ref()
            .map(|v| !o.failure_values.iter().any(|f| f.eq_ignore_ascii_case(v)))
    });
    let fps = median_period_ns(&times[reference])
        .map(|p| (1e9 / p as f64 * 1000.0).round() / 1000.0)
        .unwrap_or(0.0);
    let camera_timing = profile
        .cameras
        .iter()
        .enumerate()
        .map(|(k, cam)| {
            let m = if k == reference {
                aligned.cameras[0]
            } else {
                let i = others.iter().position(|o| *o == k).unwrap_or(0);
                aligned.cameras.get(i + 1).copied().unwrap_or_default()
            };
            let rate = m
                .rate_hz()
                .map(|r| (r * 1000.0).round() / 1000.0)
                .unwrap_or(0.0);
            CameraTiming {
                camera: cam.name.clone(),
                rate_hz_min: rate,
                rate_hz_max: rate,
                max_offset_ms: (m.max_offset_ns as f64 * 1e-3).round() / 1000.0,
            }
        })
        .collect();
    let raw = RawEpisode {
        path: path.to_path_buf(),
        source: source.to_string(),
        task,
        group: profile.task.group.clone().unwrap_or_default(),
        success,
        cameras,
        fps,
        joint_names: None,
        frames,
        dropped_frames: aligned.dropped,
        camera_timing,
    };
    Ok(Assembled {
        raw,
        keys,
        topics: profile.cameras.iter().map(|c| c.topic.clone()).collect(),
        truncation: None,
        trimmed,
        spill: None,
    })
}

fn task_label(path: &Path, profile: &Profile, s: &Streams) -> Result<String> {
    if let Some(topic) = &profile.task.topic {
        return match &s.task {
            Some(t) if !t.is_empty() => Ok(t.clone()),
            _ => Err(Error::EmptyStream {
                path: path.to_path_buf(),
                topic: topic.clone(),
                problem: StreamProblem::NoTask,
            }),
        };
    }
    if let Some(label) = profile.task_from_path(path)
        && !label.is_empty()
    {
        return Ok(label);
    }
    Ok(path
        .file_stem()
        .map(|s| s.to_string_lossy().replace('_', " "))
        .unwrap_or_default())
}

/// `base_from_frame` by walking `/tf_static` parents up to `base`.
pub fn resolve_static(tf: &[TransformStamped], base: &str, frame: &str) -> Option<Pose> {
    let mut pose = Pose::identity();
    let mut current = frame.to_string();
    for _ in 0..64 {
        if current == base {
            return Some(pose);
        }
        let t = tf.iter().rev().find(|t| t.child_frame_id == current)?;
        let parent_from_child = checked_pose(&t.transform).ok()?;
        pose = parent_from_child.compose(&pose);
        current = t.header.frame_id.clone();
    }
    None
}

/// Calibration of a camera from its CameraInfo and the static transforms.
fn calibration(
    info: &CameraInfo,
    width: u32,
    height: u32,
    optical_frame: Option<&str>,
    base: &str,
    tf: &[TransformStamped],
) -> Option<Camera> {
    let k = info.k;
    if !(k[0] > 0.0 && k[4] > 0.0) || k.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut camera = Camera::pinhole(width, height, k[0], k[4], k[2], k[5]);
    let model = info.distortion_model.as_str();
    if (model == "plumb_bob" || model == "rational_polynomial" || model.is_empty())
        && info.d.len() >= 5
        && info.d.iter().any(|v| *v != 0.0)
        && info.d.iter().all(|v| v.is_finite())
    {
        camera = camera.with_distortion(Distortion {
            k1: info.d[0],
            k2: info.d[1],
            p1: info.d[2],
            p2: info.d[3],
            k3: info.d[4],
        });
    }
    if let Some(frame) = optical_frame
        && frame != base
        && let Some(pose) = resolve_static(tf, base, frame)
    {
        camera = camera.with_base_from_camera(pose);
    }
    Some(camera)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Header;

    fn tf(parent: &str, child: &str, xyz: [f64; 3]) -> TransformStamped {
        TransformStamped {
            header: Header {
                stamp_ns: 0,
                frame_id: parent.into(),
            },
            child_frame_id: child.into(),
            transform: RawPose {
                position: xyz,
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
        }
    }

    #[test]
    fn a_kept_first_frame_does_not_hold_its_chunk() {
        let chunk = Bytes::from(vec![7u8; 1 << 20]);
        let frame = FrameImage::Compressed {
            format: "jpeg".into(),
            data: chunk.slice(1000..34_000),
        };
        let FrameImage::Compressed { data, .. } = frame.detached() else {
            panic!("still compressed")
        };
        assert_eq!(data, chunk.slice(1000..34_000));
        // its own buffer: the chunk's is freed once its other views are
        let within = chunk.as_ptr() as usize..chunk.as_ptr() as usize + chunk.len();
        assert!(!within.contains(&(data.as_ptr() as usize)));
    }

    #[test]
    fn batches_close_at_their_count_their_bytes_or_when_told() {
        let mut b = Batcher::new();
        let sizes: Vec<usize> = (0..PREFETCH_BATCH)
            .filter_map(|i| b.push(i, 10, false).map(|batch| batch.len()))
            .collect();
        assert_eq!(sizes, [PREFETCH_BATCH], "small items: a batch per count");
        assert_eq!(b.push(0, PREFETCH_BATCH_BYTES / 2, false), None);
        assert_eq!(
            b.push(1, PREFETCH_BATCH_BYTES / 2, false),
            Some(vec![0, 1]),
            "the bytes"
        );
        assert_eq!(b.push(2, 0, false), None, "the byte count starts again");
        assert_eq!(b.push(3, 0, true), Some(vec![2, 3]), "told");
        assert_eq!(b.push(4, 0, false), None);
        assert_eq!(b.rest(), Some(vec![4]));
        assert_eq!(Batcher::<u8>::new().rest(), None);
    }

    #[test]
    fn static_chains_compose_up_to_the_base() {
        let tfs = vec![
            tf("base", "mount", [1.0, 0.0, 0.0]),
            tf("mount", "cam_optical", [0.0, 2.0, 0.0]),
        ];
        let p = resolve_static(&tfs, "base", "cam_optical").unwrap();
        assert_eq!(p.xyz(), [1.0, 2.0, 0.0]);
        assert!(resolve_static(&tfs, "world", "cam_optical").is_none());
        assert_eq!(
            resolve_static(&tfs, "base", "base").unwrap().xyz(),
            [0.0; 3]
        );
    }

    #[test]
    fn calibration_from_camera_info() {
        let info = CameraInfo {
            width: 320,
            height: 240,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, 0.0, 0.0, 0.0, 0.0],
            k: [300.0, 0.0, 160.0, 0.0, 310.0, 120.0, 0.0, 0.0, 1.0],
            ..CameraInfo::default()
        };
        let tfs = vec![tf("base", "cam", [0.5, 0.0, 1.0])];
        let c = calibration(&info, 320, 240, Some("cam"), "base", &tfs).unwrap();
        assert_eq!(c.intrinsics.fx, 300.0);
        assert_eq!(c.intrinsics.cy, 120.0);
        assert_eq!(c.distortion.unwrap().k1, 0.1);
        assert_eq!(c.base_from_camera.unwrap().xyz(), [0.5, 0.0, 1.0]);
        let zero = CameraInfo::default();
        assert!(calibration(&zero, 320, 240, None, "base", &[]).is_none());
    }
}
