//! [`DatasetWriter`]: streams episodes into a dataset directory, atomically.
//!
//! Steps go to `steps/part-NNNNN.parquet`, one row group per episode (long episodes are split
//! into row groups of at most [`WriterOptions::rows_per_group`] rows, and a streamed episode,
//! [`DatasetWriter::begin_episode`], also at [`STREAM_BUFFER_BYTES`] of images), zstd for
//! everything but the image bytes (JPEG/PNG do not compress). A part is written under a hidden temporary name
//! and renamed into place when it reaches [`WriterOptions::part_size_bytes`] or at
//! [`DatasetWriter::finish`]; then `episodes.parquet`, `tasks.parquet` and `dataset.json` are
//! rewritten (each atomically), so at every moment the directory is a valid dataset of the
//! episodes in closed parts, whatever happens to the process. Parts are not synced unless
//! [`WriterOptions::sync`]: after a power cut a part may be short, which resuming finds
//! ([`first_part_not_whole`]). A writer dropped before `finish` removes its temporary part.
//!
//! ```no_run
//! # use tracekit_schema::*;
//! # fn demo(meta: DatasetMeta, episode: Episode, info: EpisodeInfo, steps: Vec<Step>) -> Result<()> {
//! let mut writer = DatasetWriter::create("out".as_ref(), meta, WriterOptions::new())?;
//! writer.write_episode(&episode)?;
//! // or a step at a time, for episodes too long to hold:
//! writer.begin_episode(info)?;
//! for step in steps {
//!     writer.push_step(step)?;
//! }
//! writer.end_episode()?;
//! let summary = writer.finish()?;
//! # Ok(()) }
//! ```

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryBuilder, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int64Array, RecordBatch, StringArray, StringBuilder, StructArray,
};
use arrow::datatypes::{DataType, Field, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use crate::data::{Episode, EpisodeRecord, Step, TaskRecord};
use crate::error::{DatasetProblem, EpisodeProblem};
use crate::format::{self, ACTION_DIM, IMAGE_BYTES, STATE_DIM};
use crate::fsio::WriteBehind;
use crate::meta::{CameraRole, DatasetMeta};
use crate::read::{read_episodes, read_tasks};
use crate::{Error, Result};

mod encoder;

use encoder::PartEncoder;

/// How a [`DatasetWriter`] lays out its files.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    part_size_bytes: u64,
    rows_per_group: usize,
    resume: bool,
    sync: bool,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            part_size_bytes: 256 * 1024 * 1024,
            rows_per_group: 4096,
            resume: false,
            sync: false,
        }
    }
}

impl WriterOptions {
    /// Parts of 256 MiB, row groups of 4096 rows, no resume, parts not synced.
    pub fn new() -> Self {
        Self::default()
    }
    /// Start a new part once the current one holds this many bytes (default 256 MiB).
    pub fn part_size_bytes(mut self, bytes: u64) -> Self {
        self.part_size_bytes = bytes.max(1);
        self
    }
    /// At most this many rows per row group (default 4096); episodes never share one.
    pub fn rows_per_group(mut self, rows: usize) -> Self {
        self.rows_per_group = rows.max(1);
        self
    }
    /// The part size bound.
    pub fn part_size_bytes_value(&self) -> u64 {
        self.part_size_bytes
    }
    /// Continue an existing dataset in the directory instead of refusing it.
    pub fn resume(mut self, resume: bool) -> Self {
        self.resume = resume;
        self
    }
    /// Sync each step part to disk before it is renamed into place (default off).
    ///
    /// The metadata files are always synced before they are renamed. An unsynced part is
    /// complete for every reader once renamed, but a power cut (not a killed process) can
    /// leave it shorter than its record; resuming checks every part's footer and row count,
    /// and converts such a part's episodes, and those after it, again. A part that is the
    /// only copy of its steps (a merge, which then removes the shards) should be synced.
    pub fn sync(mut self, sync: bool) -> Self {
        self.sync = sync;
        self
    }
}

/// What a finished writer wrote.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct WriteSummary {
    /// Episodes in the dataset.
    pub episodes: usize,
    /// Steps in the dataset.
    pub steps: u64,
    /// Step part files.
    pub parts: usize,
    /// Bytes of the step part files.
    pub bytes: u64,
}

struct OpenPart {
    number: usize,
    tmp_path: PathBuf,
    /// The part's Parquet writer, on a thread of its own.
    encoder: PartEncoder,
    episodes: Vec<EpisodeRecord>,
    /// The global step index and the task count when the part was opened (restored when an
    /// aborted episode takes the part with it).
    first_global_index: i64,
    tasks_before: usize,
}

/// What the writer records about an episode besides its steps.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeInfo {
    /// The language label; episodes with the same label form a task.
    pub task: String,
    /// The task's group (e.g. the scene); empty when unknown.
    pub group: String,
    /// Whether the demonstration succeeded.
    pub success: bool,
    /// The recording it came from (used to resume a conversion).
    pub source: String,
    /// The first step's time on the recording clock, nanoseconds.
    pub start_time_ns: i64,
}

/// An episode being streamed in.
struct OpenEpisode {
    info: EpisodeInfo,
    episode_index: i64,
    task_index: i64,
    /// Rows in the part's finished row groups.
    rows_written: usize,
    /// Rows handed to the encoder for the row group in progress, and the image bytes of those
    /// that came through [`DatasetWriter::push_step`] (what bounds a streamed row group).
    group_rows: usize,
    group_bytes: usize,
    /// Steps not handed to the encoder yet.
    buffer: Vec<Step>,
    buffer_bytes: usize,
}

/// Image bytes a streamed episode buffers before they are written as a row group.
pub const STREAM_BUFFER_BYTES: usize = 16 * 1024 * 1024;

/// Rows of an episode handed to the part's encoder at a time, so that it encodes them while
/// the next are gathered (a few MB of rig images). Every row group is handed over in such
/// slices (streamed, whole and copied episodes alike), so the same rows make the same pages.
/// A multiple of [`format::IMAGE_ROWS_PER_PAGE`]: the Parquet writer checks a column's page
/// size per that many values of each call, so the image pages (one value a row) are those of
/// the whole row group in one call.
const SLICE_ROWS: usize = 2 * format::IMAGE_ROWS_PER_PAGE;

/// What a part's file buffers before a write to the kernel.
const PART_WRITE_BUFFER: usize = 1 << 20;

/// The largest dictionary page of a dictionary-encoded image column: a streamed row group's
/// images, and then some, so a row group's distinct frames all fit; past it the rest of the
/// row group's column is stored plainly.
const IMAGE_DICTIONARY_BYTES: usize = 2 * STREAM_BUFFER_BYTES;

/// Streams episodes into a dataset directory; see the module docs.
pub struct DatasetWriter {
    dir: PathBuf,
    meta: DatasetMeta,
    options: WriterOptions,
    schema: SchemaRef,
    episodes: Vec<EpisodeRecord>,
    tasks: Vec<TaskRecord>,
    task_lookup: HashMap<String, i64>,
    sources: HashSet<String>,
    part: Option<OpenPart>,
    current: Option<OpenEpisode>,
    next_part: usize,
    next_global_index: i64,
    finished: bool,
}

impl DatasetWriter {
    /// Creates a dataset in `dir` (made if missing), or, with [`WriterOptions::resume`],
    /// continues the one there. `meta` must describe the same cameras when resuming.
    pub fn create(dir: &Path, meta: DatasetMeta, options: WriterOptions) -> Result<Self> {
        std::fs::create_dir_all(dir.join(format::STEPS_DIR))
            .map_err(|e| Error::io("creating", dir.join(format::STEPS_DIR), e))?;
        let exists = dir.join(format::DATASET_JSON).exists();
        if exists && !options.resume {
            return Err(Error::DatasetExists {
                path: dir.to_path_buf(),
            });
        }
        let joints = meta.joint_names.as_ref().map(|j| j.len());
        let schema = format::steps_schema(&meta.camera_names(), joints);
        // Hugging Face `datasets` then decodes the image columns as images.
        let hf = format::huggingface_metadata(&schema);
        let schema = Arc::new(
            schema.as_ref().clone().with_metadata(
                [("huggingface".to_string(), hf)]
                    .into_iter()
                    .collect::<HashMap<_, _>>(),
            ),
        );
        let mut writer = DatasetWriter {
            dir: dir.to_path_buf(),
            meta: meta.clone(),
            options,
            schema,
            episodes: Vec::new(),
            tasks: Vec::new(),
            task_lookup: HashMap::new(),
            sources: HashSet::new(),
            part: None,
            current: None,
            next_part: 0,
            next_global_index: 0,
            finished: false,
        };
        if exists {
            let old = DatasetMeta::load(dir)?;
            if old
                .cameras
                .iter()
                .map(|c| (&c.name, c.role))
                .ne(meta.cameras.iter().map(|c| (&c.name, c.role)))
            {
                return Err(Error::NotADataset {
                    path: dir.to_path_buf(),
                    problem: DatasetProblem::OtherCameras,
                });
            }
            // The dataset stays described as it was; this run adds its sources, its command
            // and the timing of its cameras.
            writer.meta = old.absorb(&meta);
            writer.load_existing()?;
        }
        writer.write_metadata()?;
        Ok(writer)
    }

    fn load_existing(&mut self) -> Result<()> {
        let episodes_path = self.dir.join(format::EPISODES_FILE);
        if episodes_path.exists() {
            self.episodes = read_episodes(&episodes_path)?;
        }
        let tasks_path = self.dir.join(format::TASKS_FILE);
        if tasks_path.exists() {
            self.tasks = read_tasks(&tasks_path)?;
        }
        self.keep_whole_parts()?;
        for t in &self.tasks {
            self.task_lookup.insert(t.task.clone(), t.task_index);
        }
        let referenced: HashSet<String> =
            self.episodes.iter().map(|e| e.steps_file.clone()).collect();
        for e in &self.episodes {
            self.sources.insert(e.source.clone());
            self.next_global_index += e.length;
        }
        // Parts nobody references (a run stopped between renaming a part and recording its
        // episodes) and temporary parts are removed: their episodes are converted again.
        let steps_dir = self.dir.join(format::STEPS_DIR);
        let entries =
            std::fs::read_dir(&steps_dir).map_err(|e| Error::io("listing", &steps_dir, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| Error::io("listing", &steps_dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let rel = format!("{}/{name}", format::STEPS_DIR);
            // A part removed here gives its number to the next one, so that a run that
            // converts its episodes again writes the parts an uninterrupted run would have.
            let kept = referenced.contains(&rel) || {
                tracing::debug!(file = %rel, "removing an unfinished part");
                std::fs::remove_file(entry.path()).is_err()
            };
            if let Some(n) = part_number(&name).filter(|_| kept) {
                self.next_part = self.next_part.max(n + 1);
            }
        }
        Ok(())
    }

    /// Drops the episodes of the first part that is not whole ([`first_part_not_whole`]),
    /// and of every part after it, so that this run converts them again; tasks first used by
    /// a dropped episode go too. The parts no episode references are then removed by the
    /// caller.
    fn keep_whole_parts(&mut self) -> Result<()> {
        let Some(torn) = first_part_not_whole(&self.dir, &self.episodes)? else {
            return Ok(());
        };
        let dropped = &self.episodes[torn.kept..];
        let own = match dropped.iter().filter(|e| e.steps_file == torn.file).count() {
            1 => "episode".to_string(),
            n => format!("{n} episodes"),
        };
        let after = match dropped.iter().filter(|e| e.steps_file != torn.file).count() {
            0 => String::new(),
            n => format!(" and the {n} in the parts after it"),
        };
        tracing::warn!(
            "{}: {} is not whole ({}); dropped, to be converted again: its {own}{after}",
            self.dir.display(),
            torn.file,
            torn.problem,
        );
        self.episodes.truncate(torn.kept);
        // A task is added when an episode first uses it, so the kept ones are a prefix.
        let tasks = self
            .episodes
            .iter()
            .map(|e| e.task_index + 1)
            .max()
            .unwrap_or(0);
        self.tasks.retain(|t| t.task_index < tasks);
        Ok(())
    }

    /// Whether an episode from this source is already in the dataset.
    pub fn has_source(&self, source: &str) -> bool {
        self.sources.contains(source)
            || self
                .part
                .as_ref()
                .is_some_and(|p| p.episodes.iter().any(|e| e.source == source))
    }

    /// The description `dataset.json` will hold.
    pub fn meta(&self) -> &DatasetMeta {
        &self.meta
    }

    /// Fold an episode's camera timing into `dataset.json`'s (written with the metadata).
    pub fn record_camera_timing(&mut self, timing: &[crate::meta::CameraTiming]) {
        crate::meta::CameraTiming::merge_all(&mut self.meta.camera_timing, timing);
    }

    /// Appends an episode; returns its index.
    pub fn write_episode(&mut self, episode: &Episode) -> Result<i64> {
        if episode.steps.is_empty() {
            return Err(Error::Episode {
                episode: self.episodes.len() as i64
                    + self.part.as_ref().map_or(0, |p| p.episodes.len() as i64),
                problem: EpisodeProblem::NoSteps {
                    episode_source: episode.source.clone(),
                },
            });
        }
        let info = EpisodeInfo {
            task: episode.task.clone(),
            group: episode.group.clone(),
            success: episode.success,
            source: episode.source.clone(),
            start_time_ns: episode.start_time_ns,
        };
        self.begin_episode(info)?;
        let written = (|| {
            for chunk in episode.steps.chunks(self.options.rows_per_group) {
                self.write_rows(chunk)?;
            }
            self.end_episode()
        })();
        if written.is_err() {
            let _ = self.abort_episode();
        }
        written
    }

    /// Starts an episode whose steps come one at a time ([`Self::push_step`]), so that a long
    /// recording is never held in memory whole: steps are written as row groups once
    /// [`WriterOptions::rows_per_group`] rows or [`STREAM_BUFFER_BYTES`] of images are buffered.
    /// Returns the episode's index. End it with [`Self::end_episode`] or
    /// [`Self::abort_episode`].
    pub fn begin_episode(&mut self, info: EpisodeInfo) -> Result<i64> {
        if self.current.is_some() {
            return Err(Error::misuse(
                "begin_episode: the previous episode was not ended",
            ));
        }
        let episode_index =
            self.episodes.len() as i64 + self.part.as_ref().map_or(0, |p| p.episodes.len() as i64);
        if self.part.is_none() {
            self.open_part()?;
        }
        // A new task is recorded when its first episode ends (an aborted one leaves none).
        let task_index = self
            .task_lookup
            .get(&info.task)
            .copied()
            .unwrap_or(self.tasks.len() as i64);
        self.current = Some(OpenEpisode {
            info,
            episode_index,
            task_index,
            rows_written: 0,
            group_rows: 0,
            group_bytes: 0,
            buffer: Vec::new(),
            buffer_bytes: 0,
        });
        Ok(episode_index)
    }

    /// Appends a step to the episode begun with [`Self::begin_episode`].
    pub fn push_step(&mut self, step: Step) -> Result<()> {
        let current = self
            .current
            .as_mut()
            .ok_or_else(|| Error::misuse("push_step: no episode begun"))?;
        current.buffer_bytes += step.images.iter().map(|i| i.bytes.len()).sum::<usize>();
        current.buffer.push(step);
        if current.group_rows + current.buffer.len() >= self.options.rows_per_group
            || current.group_bytes + current.buffer_bytes >= STREAM_BUFFER_BYTES
        {
            self.flush_buffer()?;
        } else if current.buffer.len() >= SLICE_ROWS {
            self.send_buffer()?;
        }
        Ok(())
    }

    /// Writes the rest of the episode begun with [`Self::begin_episode`] and records it;
    /// returns its index. An episode without steps is an error (and is aborted).
    pub fn end_episode(&mut self) -> Result<i64> {
        self.flush_buffer()?;
        // Every row group of the episode written (a failed write is found here, the episode
        // still open), and the part's size then.
        let size = match self.part.as_mut() {
            Some(part) => part
                .encoder
                .bytes_written()
                .map_err(|e| Error::parquet(&part.tmp_path, e))? as u64,
            None => 0,
        };
        let current = self
            .current
            .take()
            .ok_or_else(|| Error::misuse("end_episode: no episode begun"))?;
        if current.rows_written == 0 {
            return Err(Error::Episode {
                episode: current.episode_index,
                problem: EpisodeProblem::NoSteps {
                    episode_source: current.info.source,
                },
            });
        }
        self.task_index(&current.info.task, &current.info.group);
        let part = self
            .part
            .as_mut()
            .ok_or_else(|| Error::misuse("no open part"))?;
        part.episodes.push(EpisodeRecord {
            episode_index: current.episode_index,
            task_index: current.task_index,
            length: current.rows_written as i64,
            success: current.info.success,
            source: current.info.source,
            start_time_ns: current.info.start_time_ns,
            steps_file: format::part_file(part.number),
        });
        if size >= self.options.part_size_bytes {
            self.close_part()?;
        }
        Ok(current.episode_index)
    }

    /// Gives up the episode begun with [`Self::begin_episode`]. When none of its rows reached
    /// the part yet this costs nothing; otherwise the open part cannot be kept (Parquet row
    /// groups cannot be taken back), nor can a part whose writing failed: it is removed with
    /// the episodes written to it since it was opened (a resumed run converts them again), and
    /// the writer starts a new part. Returns whether the part was removed.
    pub fn abort_episode(&mut self) -> bool {
        let Some(current) = self.current.take() else {
            return false;
        };
        // The row group in progress is only in the encoder's memory: dropped, it costs nothing,
        // once the encoder has answered that it took the discard and is still writing (a slice
        // queued before it may have failed; the part does not survive that either).
        let kept = current.rows_written == 0
            && self.part.as_mut().is_none_or(|part| {
                let discarded = current.group_rows == 0 || part.encoder.discard_row_group().is_ok();
                discarded && part.encoder.bytes_written().is_ok()
            });
        if kept {
            self.next_global_index -= current.group_rows as i64;
            return false;
        }
        if let Some(part) = self.part.take() {
            tracing::warn!(
                source = %current.info.source,
                dropped = part.episodes.len(),
                "an episode failed after part of it was written: its part is removed"
            );
            drop(part.encoder);
            let _ = std::fs::remove_file(&part.tmp_path);
            self.next_global_index = part.first_global_index;
            for task in self.tasks.drain(part.tasks_before..) {
                self.task_lookup.remove(&task.task);
            }
        }
        true
    }

    /// Hands the buffered steps to the encoder and ends the row group in progress.
    fn flush_buffer(&mut self) -> Result<()> {
        self.send_buffer()?;
        self.end_row_group()
    }

    /// Hands the buffered steps to the encoder as the next rows of the row group in progress.
    fn send_buffer(&mut self) -> Result<()> {
        let Some(current) = self.current.as_mut() else {
            return Ok(());
        };
        if current.buffer.is_empty() {
            return Ok(());
        }
        let steps = std::mem::take(&mut current.buffer);
        let bytes = std::mem::take(&mut current.buffer_bytes);
        self.send_rows(&steps)?;
        if let Some(current) = self.current.as_mut() {
            current.group_bytes += bytes;
        }
        Ok(())
    }

    /// Writes `steps` of the episode in progress as one row group.
    fn write_rows(&mut self, steps: &[Step]) -> Result<()> {
        for slice in steps.chunks(SLICE_ROWS) {
            self.send_rows(slice)?;
        }
        self.end_row_group()
    }

    /// Hands `steps` to the encoder as the next rows of the row group in progress.
    fn send_rows(&mut self, steps: &[Step]) -> Result<()> {
        if steps.is_empty() {
            return Ok(());
        }
        let current = self
            .current
            .as_ref()
            .ok_or_else(|| Error::misuse("no episode begun"))?;
        let batch = self.steps_batch(
            steps,
            current.episode_index,
            current.task_index,
            current.rows_written + current.group_rows,
            &current.info.source,
        )?;
        self.send_batch(batch)
    }

    /// Queues a batch of rows of the episode in progress as the part's next row groups, of at
    /// most [`WriterOptions::rows_per_group`] rows, in slices (a failed write of an earlier one
    /// is the error here or at [`Self::end_episode`]).
    fn write_row_group(&mut self, batch: RecordBatch) -> Result<()> {
        let (rows, per_group) = (batch.num_rows(), self.options.rows_per_group.max(1));
        let mut at = 0;
        while at < rows {
            let group_end = (at + per_group).min(rows);
            while at < group_end {
                let n = SLICE_ROWS.min(group_end - at);
                self.send_batch(batch.slice(at, n))?;
                at += n;
            }
            self.end_row_group()?;
        }
        Ok(())
    }

    /// Ends the row group in progress, if rows were handed over: it goes into the part.
    fn end_row_group(&mut self) -> Result<()> {
        let Some(current) = self.current.as_mut() else {
            return Ok(());
        };
        if current.group_rows == 0 {
            return Ok(());
        }
        let part = self
            .part
            .as_mut()
            .ok_or_else(|| Error::misuse("no open part"))?;
        part.encoder
            .end_row_group()
            .map_err(|e| Error::parquet(&part.tmp_path, e))?;
        current.rows_written += std::mem::take(&mut current.group_rows);
        current.group_bytes = 0;
        Ok(())
    }

    /// Hands a batch of rows of the episode in progress to the encoder (a failed write of an
    /// earlier row group is the error here or at [`Self::end_episode`]).
    fn send_batch(&mut self, batch: RecordBatch) -> Result<()> {
        let rows = batch.num_rows();
        let part = self
            .part
            .as_mut()
            .ok_or_else(|| Error::misuse("no open part"))?;
        part.encoder
            .write_rows(batch)
            .map_err(|e| Error::parquet(&part.tmp_path, e))?;
        self.next_global_index += rows as i64;
        if let Some(current) = self.current.as_mut() {
            current.group_rows += rows;
        }
        Ok(())
    }

    /// Appends an episode of another dataset with the same step schema, row group by row
    /// group as it was written there (`row_groups`, in frame order), renumbered: its episode,
    /// task and global step indices become this dataset's. Every other column is kept, so
    /// the bytes are those this writer would have written from the original steps.
    pub(crate) fn copy_episode(
        &mut self,
        info: EpisodeInfo,
        row_groups: impl IntoIterator<Item = Result<RecordBatch>>,
    ) -> Result<i64> {
        let source = info.source.clone();
        self.begin_episode(info)?;
        let copied = (|| {
            let columns = [format::EPISODE_INDEX, format::TASK_INDEX, format::INDEX]
                .map(|name| self.schema.index_of(name));
            let [Ok(episode_col), Ok(task_col), Ok(index_col)] = columns else {
                return Err(Error::misuse("the step schema lacks its index columns"));
            };
            for batch in row_groups {
                let batch = batch?;
                let current = self
                    .current
                    .as_ref()
                    .ok_or_else(|| Error::misuse("no episode begun"))?;
                let n = batch.num_rows();
                let mut columns = batch.columns().to_vec();
                columns[episode_col] = Arc::new(Int64Array::from(vec![current.episode_index; n]));
                columns[task_col] = Arc::new(Int64Array::from(vec![current.task_index; n]));
                columns[index_col] = Arc::new(Int64Array::from_iter_values(
                    self.next_global_index..self.next_global_index + n as i64,
                ));
                let batch = RecordBatch::try_new(self.schema.clone(), columns).map_err(|e| {
                    Error::Episode {
                        episode: current.episode_index,
                        problem: EpisodeProblem::StepsDoNotFit {
                            episode_source: source.clone(),
                            error: e,
                        },
                    }
                })?;
                self.write_row_group(batch)?;
            }
            self.end_episode()
        })();
        if copied.is_err() {
            let _ = self.abort_episode();
        }
        copied
    }

    /// Whether the next episode would start a new part (none is open).
    pub(crate) fn between_parts(&self) -> bool {
        self.part.is_none() && self.current.is_none()
    }

    /// The index the next episode gets, the global index of its first step, and the task
    /// index a label would get.
    pub(crate) fn next_episode_index(&self) -> i64 {
        self.episodes.len() as i64 + self.part.as_ref().map_or(0, |p| p.episodes.len() as i64)
    }
    pub(crate) fn next_global_index(&self) -> i64 {
        self.next_global_index
    }
    pub(crate) fn known_task(&self, task: &str) -> Option<i64> {
        self.task_lookup.get(task).copied()
    }
    pub(crate) fn task_count(&self) -> usize {
        self.tasks.len()
    }

    /// Takes a closed part of another dataset whole, as the next part: `file` is linked (or,
    /// where the file system cannot link, copied) into `steps/`, never rewritten. The caller
    /// guarantees that the part holds exactly `episodes` (with their lengths), numbered as
    /// this writer numbers them next ([`Self::next_episode_index`],
    /// [`Self::next_global_index`], [`Self::known_task`]), and that this writer would
    /// have closed a part after them; then the part's bytes are the ones it would write.
    pub(crate) fn adopt_part(
        &mut self,
        file: &Path,
        episodes: Vec<(EpisodeInfo, i64)>,
    ) -> Result<()> {
        if !self.between_parts() {
            return Err(Error::misuse("adopt_part: a part is open"));
        }
        let number = self.next_part;
        self.next_part += 1;
        let rel = format::part_file(number);
        let target = self.dir.join(&rel);
        if std::fs::hard_link(file, &target).is_err() {
            let tmp = crate::fsio::temp_path(&target);
            std::fs::copy(file, &tmp).map_err(|e| Error::io("copying", file, e))?;
            crate::fsio::commit(&tmp, &target)?;
        }
        if self.options.sync {
            File::open(&target)
                .and_then(|f| f.sync_all())
                .map_err(|e| Error::io("syncing", &target, e))?;
        }
        for (info, length) in episodes {
            let task_index = self.task_index(&info.task, &info.group);
            self.episodes.push(EpisodeRecord {
                episode_index: self.episodes.len() as i64,
                task_index,
                length,
                success: info.success,
                source: info.source.clone(),
                start_time_ns: info.start_time_ns,
                steps_file: rel.clone(),
            });
            self.sources.insert(info.source);
            self.next_global_index += length;
        }
        self.write_metadata()
    }

    /// The part size bound.
    pub(crate) fn part_size_bytes(&self) -> u64 {
        self.options.part_size_bytes
    }

    /// Closes the last part and writes the metadata files.
    pub fn finish(mut self) -> Result<WriteSummary> {
        let _ = self.abort_episode();
        if !self.close_part()? {
            self.write_metadata()?;
        }
        self.finished = true;
        let mut bytes = 0;
        let mut parts = HashSet::new();
        for e in &self.episodes {
            if parts.insert(e.steps_file.clone()) {
                bytes += std::fs::metadata(self.dir.join(&e.steps_file))
                    .map(|m| m.len())
                    .unwrap_or(0);
            }
        }
        Ok(WriteSummary {
            episodes: self.episodes.len(),
            steps: self.episodes.iter().map(|e| e.length as u64).sum(),
            parts: parts.len(),
            bytes,
        })
    }

    fn task_index(&mut self, task: &str, group: &str) -> i64 {
        if let Some(&i) = self.task_lookup.get(task) {
            return i;
        }
        let i = self.tasks.len() as i64;
        self.tasks.push(TaskRecord {
            task_index: i,
            task: task.to_string(),
            group: group.to_string(),
        });
        self.task_lookup.insert(task.to_string(), i);
        i
    }

    fn open_part(&mut self) -> Result<()> {
        let number = self.next_part;
        self.next_part += 1;
        let final_rel = format::part_file(number);
        let tmp_path = crate::fsio::temp_path(&self.dir.join(&final_rel));
        // Image row groups are megabytes: hand them to the kernel in large pieces, not in the
        // Parquet writer's own 8 KiB (tens of thousands of system calls per part), and on a
        // thread of its own while the next row group is encoded. Through the page cache, not
        // past it (`WriteBehind::direct`): on a disk slower than the encoding, the kernel's
        // write-back (started every few MB by the encoder) kept it busier than our one direct
        // write at a time: 0.46 s against 0.58 s for the rig bench's 10x bare MCAP (best of
        // 8 alternating runs).
        let file = File::create(&tmp_path)
            .and_then(|file| WriteBehind::new(file, PART_WRITE_BUFFER, "part-write"))
            .map_err(|e| Error::io("creating", &tmp_path, e))?;
        // Row groups are cut here (`push_step`, `write_row_group`), not by the Parquet writer,
        // whose row group writers the encoder drives itself.
        let mut props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::default()))
            // image pages of a megabyte or two, not a row group's whole column
            .set_write_batch_size(format::IMAGE_ROWS_PER_PAGE)
            .set_created_by(format!("tracekit {}", env!("CARGO_PKG_VERSION")));
        for camera in &self.meta.cameras {
            let path =
                ColumnPath::new(vec![format::image_column(&camera.name), IMAGE_BYTES.into()]);
            // A camera slower than the steps has its frames in several steps: a dictionary
            // stores each once (a 15 Hz wrist beside 30 Hz steps: a third smaller part, and
            // fewer bytes to write). The third view's frames are the steps, each its own.
            let repeats = camera.role != CameraRole::ThirdView;
            props = props
                .set_column_compression(path.clone(), Compression::UNCOMPRESSED)
                .set_column_dictionary_enabled(path.clone(), repeats)
                .set_column_dictionary_page_size_limit(path.clone(), IMAGE_DICTIONARY_BYTES)
                .set_column_statistics_enabled(path, EnabledStatistics::None);
        }
        let encoder = ArrowWriter::try_new(file, self.schema.clone(), Some(props.build()))
            .map_err(|e| Error::parquet(&tmp_path, e))
            .and_then(|writer| {
                PartEncoder::new(writer, self.schema.clone(), self.options.sync)
                    .map_err(|e| Error::io("starting a thread for", &tmp_path, e))
            });
        let encoder = match encoder {
            Ok(encoder) => encoder,
            Err(e) => {
                let _ = std::fs::remove_file(&tmp_path);
                return Err(e);
            }
        };
        tracing::debug!(part = %final_rel, "opened part");
        self.part = Some(OpenPart {
            number,
            tmp_path,
            encoder,
            episodes: Vec::new(),
            first_global_index: self.next_global_index,
            tasks_before: self.tasks.len(),
        });
        Ok(())
    }

    /// Closes the open part, if it holds episodes, and then rewrites the metadata; returns
    /// whether it did.
    fn close_part(&mut self) -> Result<bool> {
        let Some(part) = self.part.take() else {
            return Ok(false);
        };
        if part.episodes.is_empty() {
            drop(part.encoder);
            let _ = std::fs::remove_file(&part.tmp_path);
            return Ok(false);
        }
        let final_path = self.dir.join(format::part_file(part.number));
        let tmp = &part.tmp_path;
        let written = part
            .encoder
            .finish()
            .map_err(|e| Error::parquet(tmp, e))
            .and_then(|writer| {
                let file = writer
                    .into_inner()
                    .map_err(|e| Error::parquet(tmp, e))?
                    .into_file()
                    .map_err(|e| Error::io("writing", tmp, e))?;
                if self.options.sync {
                    file.sync_all().map_err(|e| Error::io("syncing", tmp, e))?;
                }
                Ok(())
            });
        if let Err(e) = written {
            // A part that could not be finished is no data: nothing may mistake it for some.
            let _ = std::fs::remove_file(tmp);
            return Err(e);
        }
        crate::fsio::commit(&part.tmp_path, &final_path)?;
        for e in &part.episodes {
            self.sources.insert(e.source.clone());
        }
        self.episodes.extend(part.episodes);
        self.write_metadata()?;
        Ok(true)
    }

    fn write_metadata(&self) -> Result<()> {
        write_batch(
            &self.dir.join(format::TASKS_FILE),
            &tasks_batch(&self.tasks)?,
        )?;
        write_batch(
            &self.dir.join(format::EPISODES_FILE),
            &episodes_batch(&self.episodes)?,
        )?;
        self.meta.save(&self.dir)
    }

    /// The rows of `steps`, the episode's steps from `first_frame` on.
    fn steps_batch(
        &self,
        steps: &[Step],
        episode_index: i64,
        task_index: i64,
        first_frame: usize,
        source: &str,
    ) -> Result<RecordBatch> {
        let n = steps.len();
        let cameras = self.meta.cameras.len();
        let joints = self.meta.joint_names.as_ref().map(|j| j.len());
        let bad = |problem: EpisodeProblem| Error::Episode {
            episode: episode_index,
            problem,
        };
        let mut columns: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from(vec![episode_index; n])),
            Arc::new(Int64Array::from_iter_values(
                first_frame as i64..(first_frame + n) as i64,
            )),
            Arc::new(Float64Array::from_iter_values(
                steps.iter().map(|s| s.timestamp),
            )),
            Arc::new(Int64Array::from_iter_values(
                steps.iter().map(|s| s.time_ns),
            )),
        ];
        for (c, step) in steps.iter().enumerate() {
            let c = first_frame + c;
            if step.images.len() != cameras {
                return Err(bad(EpisodeProblem::ImageCount {
                    episode_source: source.to_string(),
                    step: c,
                    images: step.images.len(),
                    cameras,
                }));
            }
            if step.joints.as_ref().map(|j| j.len()) != joints {
                return Err(bad(EpisodeProblem::JointCount {
                    episode_source: source.to_string(),
                    step: c,
                }));
            }
        }
        for c in 0..cameras {
            let mut bytes = BinaryBuilder::with_capacity(
                n,
                steps.iter().map(|s| s.images[c].bytes.len()).sum(),
            );
            let mut paths = StringBuilder::new();
            for s in steps {
                bytes.append_value(&s.images[c].bytes);
                paths.append_option(s.images[c].path.as_deref());
            }
            columns.push(Arc::new(image_array(
                Arc::new(bytes.finish()),
                Arc::new(paths.finish()),
            )));
        }
        columns.push(Arc::new(fixed_f32(
            steps.iter().flat_map(|s| s.state),
            STATE_DIM,
        )));
        columns.push(Arc::new(fixed_f32(
            steps.iter().flat_map(|s| s.action),
            ACTION_DIM,
        )));
        columns.push(Arc::new(Int64Array::from(vec![task_index; n])));
        columns.push(Arc::new(Int64Array::from_iter_values(
            self.next_global_index..self.next_global_index + n as i64,
        )));
        if let Some(j) = joints {
            columns.push(Arc::new(fixed_f32(
                steps
                    .iter()
                    .flat_map(|s| s.joints.iter().flatten().copied()),
                j,
            )));
        }
        RecordBatch::try_new(self.schema.clone(), columns).map_err(|error| {
            bad(EpisodeProblem::StepTable {
                episode_source: source.to_string(),
                error,
            })
        })
    }
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        if !self.finished
            && let Some(part) = self.part.take()
        {
            // The part never got its footer: remove it so nothing mistakes it for data.
            drop(part.encoder);
            let _ = std::fs::remove_file(&part.tmp_path);
        }
    }
}

/// The first step part of a dataset that is not whole, found by [`first_part_not_whole`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PartNotWhole {
    /// The part, relative to the dataset (`steps/part-NNNNN.parquet`).
    pub file: String,
    /// What is wrong with it.
    pub problem: String,
    /// How many episodes come before its first: those a resumed run keeps.
    pub kept: usize,
}

/// The first part of `episodes` (a dataset's, in order) that is missing, has no whole footer
/// (shorter than written: parts are not synced unless [`WriterOptions::sync`], and a power cut
/// can lose what had not reached the disk) or holds other rows than its episodes'; `None`
/// when every part is whole. A resumed run keeps the episodes before it, so that they stay
/// numbered `0..n` with their steps in order, and converts the others again. A part that
/// cannot be read for another reason (permissions, an I/O error) is an error: nothing is
/// dropped for it.
pub fn first_part_not_whole(
    dir: &Path,
    episodes: &[EpisodeRecord],
) -> Result<Option<PartNotWhole>> {
    // Each part's rows and first episode, in the order of their first episodes.
    let mut parts: Vec<(&str, i64, usize)> = Vec::new();
    let mut index: HashMap<&str, usize> = HashMap::new();
    for (i, e) in episodes.iter().enumerate() {
        let at = *index.entry(&e.steps_file).or_insert_with(|| {
            parts.push((&e.steps_file, 0, i));
            parts.len() - 1
        });
        parts[at].1 += e.length;
    }
    for (file, rows, first) in parts {
        let path = dir.join(file);
        let problem = match part_rows(&path).map_err(|e| Error::io("reading", &path, e))? {
            Ok(n) if n == rows => continue,
            Ok(n) => format!("it holds {n} rows, its episodes {rows}"),
            Err(problem) => problem,
        };
        return Ok(Some(PartNotWhole {
            file: file.to_string(),
            problem,
            kept: first,
        }));
    }
    Ok(None)
}

/// The rows a part's footer records, or what is wrong with it (`Ok(Err(..))`: missing, no
/// whole footer); `Err` when it cannot be read.
fn part_rows(path: &Path) -> std::io::Result<std::result::Result<i64, String>> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = match File::open(path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Err("missing".into())),
        Err(e) => return Err(e),
    };
    let metadata = file.metadata()?;
    if !metadata.is_file() {
        return Err(std::io::Error::other("not a file"));
    }
    let len = metadata.len();
    let mut tail = [0u8; 8];
    if len < tail.len() as u64 {
        return Ok(Err(format!("{len} bytes, no footer")));
    }
    file.seek(SeekFrom::End(-8))?;
    file.read_exact(&mut tail)?;
    let [a, b, c, d, magic @ ..] = tail;
    let footer = u64::from(u32::from_le_bytes([a, b, c, d]));
    if magic != *b"PAR1" || footer + 8 > len {
        return Ok(Err(format!("{len} bytes, no whole footer at the end")));
    }
    let mut metadata = vec![0; footer as usize];
    file.seek(SeekFrom::Start(len - 8 - footer))?;
    file.read_exact(&mut metadata)?;
    Ok(
        match parquet::file::metadata::ParquetMetaDataReader::decode_metadata(&metadata) {
            Ok(m) => Ok(m.file_metadata().num_rows()),
            Err(e) => Err(format!("{len} bytes, a footer that does not decode: {e}")),
        },
    )
}

fn part_number(name: &str) -> Option<usize> {
    name.strip_prefix("part-")?
        .strip_suffix(".parquet")?
        .parse()
        .ok()
}

/// The image struct array of one camera column.
pub fn image_array(bytes: ArrayRef, paths: ArrayRef) -> StructArray {
    let DataType::Struct(fields) = format::image_struct() else {
        unreachable!("image_struct is a struct")
    };
    StructArray::new(fields, vec![bytes, paths], None)
}

/// A `FixedSizeList<f32, width>` array from row-major values.
pub fn fixed_f32(values: impl IntoIterator<Item = f32>, width: usize) -> FixedSizeListArray {
    let values = Float32Array::from_iter_values(values);
    FixedSizeListArray::new(
        Arc::new(Field::new("item", DataType::Float32, false)),
        width as i32,
        Arc::new(values),
        None,
    )
}

fn tasks_batch(tasks: &[TaskRecord]) -> Result<RecordBatch> {
    RecordBatch::try_new(
        format::tasks_schema(),
        vec![
            Arc::new(Int64Array::from_iter_values(
                tasks.iter().map(|t| t.task_index),
            )),
            Arc::new(StringArray::from_iter_values(tasks.iter().map(|t| &t.task))),
            Arc::new(StringArray::from_iter_values(
                tasks.iter().map(|t| &t.group),
            )),
        ],
    )
    .map_err(|e| Error::arrow(format::TASKS_FILE, e))
}

fn episodes_batch(episodes: &[EpisodeRecord]) -> Result<RecordBatch> {
    RecordBatch::try_new(
        format::episodes_schema(),
        vec![
            Arc::new(Int64Array::from_iter_values(
                episodes.iter().map(|e| e.episode_index),
            )),
            Arc::new(Int64Array::from_iter_values(
                episodes.iter().map(|e| e.task_index),
            )),
            Arc::new(Int64Array::from_iter_values(
                episodes.iter().map(|e| e.length),
            )),
            Arc::new(BooleanArray::from(
                episodes.iter().map(|e| e.success).collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from_iter_values(
                episodes.iter().map(|e| &e.source),
            )),
            Arc::new(Int64Array::from_iter_values(
                episodes.iter().map(|e| e.start_time_ns),
            )),
            Arc::new(StringArray::from_iter_values(
                episodes.iter().map(|e| &e.steps_file),
            )),
        ],
    )
    .map_err(|e| Error::arrow(format::EPISODES_FILE, e))
}

/// Writes one record batch as a whole Parquet file (zstd), atomically.
pub fn write_batch(path: &Path, batch: &RecordBatch) -> Result<()> {
    write_batches(path, batch.schema(), std::slice::from_ref(batch))
}

/// Writes `batches` to the Parquet file `path` (zstd) atomically: a temporary name beside the
/// target, then a rename ([`crate::fsio::write_atomic`]).
pub fn write_batches(path: &Path, schema: SchemaRef, batches: &[RecordBatch]) -> Result<()> {
    crate::fsio::write_atomic(path, |file, tmp| {
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::default()))
            .set_created_by(format!("tracekit {}", env!("CARGO_PKG_VERSION")))
            .build();
        let mut writer =
            ArrowWriter::try_new(file, schema, Some(props)).map_err(|e| Error::parquet(tmp, e))?;
        for b in batches {
            writer.write(b).map_err(|e| Error::parquet(tmp, e))?;
        }
        writer.close().map_err(|e| Error::parquet(tmp, e))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(i: usize) -> Step {
        Step {
            timestamp: i as f64 / 30.0,
            time_ns: i as i64,
            images: Vec::new(),
            state: [i as f32; STATE_DIM],
            action: [0.5; ACTION_DIM],
            joints: None,
        }
    }

    fn info(source: &str) -> EpisodeInfo {
        EpisodeInfo {
            task: "stack the cups".into(),
            group: String::new(),
            success: true,
            source: source.into(),
            start_time_ns: 0,
        }
    }

    /// The row groups of the dataset's first part, in rows.
    fn row_groups(dir: &Path) -> Vec<i64> {
        let file = File::open(dir.join(format::part_file(0))).unwrap();
        let reader = parquet::file::reader::SerializedFileReader::new(file).unwrap();
        use parquet::file::reader::FileReader;
        reader
            .metadata()
            .row_groups()
            .iter()
            .map(|g| g.num_rows())
            .collect()
    }

    /// Episodes `sources` of `10 + 2 * i` steps, tasks t0 t1 t0 t2 ..., one part each.
    fn write_one_part_each(dir: &Path, sources: &[&str], options: WriterOptions) {
        let mut w = DatasetWriter::create(
            dir,
            DatasetMeta::new(30.0, vec![]),
            options.part_size_bytes(1),
        )
        .unwrap();
        for (i, source) in sources.iter().enumerate() {
            if w.has_source(source) {
                continue;
            }
            let task = ["t0", "t1", "t0", "t2", "t1"][i % 5];
            w.write_episode(&Episode {
                task: task.into(),
                group: String::new(),
                success: true,
                source: source.to_string(),
                start_time_ns: 0,
                steps: (0..10 + 2 * i).map(step).collect(),
            })
            .unwrap();
        }
        w.finish().unwrap();
    }

    /// The bytes of a dataset's tables and parts (not `dataset.json`, whose provenance a
    /// resumed run extends), by file name.
    fn tables(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut files: Vec<(String, Vec<u8>)> = [format::TASKS_FILE, format::EPISODES_FILE]
            .iter()
            .map(|f| (f.to_string(), std::fs::read(dir.join(f)).unwrap()))
            .collect();
        let mut parts: Vec<_> = std::fs::read_dir(dir.join(format::STEPS_DIR))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        parts.sort();
        for p in parts {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            files.push((name, std::fs::read(p).unwrap()));
        }
        files
    }

    #[test]
    fn a_part_that_is_not_whole_is_written_again_with_the_parts_after_it() {
        let sources = ["a.mcap", "b.mcap", "c.mcap", "d.mcap", "e.mcap"];
        let whole = tempfile::tempdir().unwrap();
        // the reference, uninterrupted, with every part synced (same bytes either way)
        write_one_part_each(whole.path(), &sources, WriterOptions::new().sync(true));
        let part = |dir: &Path, i: usize| dir.join(format::part_file(i));
        // what happened, to which part, how (the part, the last part)
        type Damage = fn(&Path, &Path);
        let damages: [(&str, usize, Damage); 4] = [
            ("cut in half", 1, |p, _| {
                let len = std::fs::metadata(p).unwrap().len();
                File::options()
                    .write(true)
                    .open(p)
                    .unwrap()
                    .set_len(len / 2)
                    .unwrap();
            }),
            ("empty", 1, |p, _| File::create(p).map(drop).unwrap()),
            ("another part's rows", 2, |p, other| {
                std::fs::copy(other, p).map(drop).unwrap()
            }),
            ("missing", 3, |p, _| std::fs::remove_file(p).unwrap()),
        ];
        for (what, damaged, damage) in damages {
            let dir = tempfile::tempdir().unwrap();
            write_one_part_each(dir.path(), &sources, WriterOptions::new());
            assert_eq!(tables(dir.path()), tables(whole.path()), "{what}");
            damage(&part(dir.path(), damaged), &part(dir.path(), 4));
            let w = DatasetWriter::create(
                dir.path(),
                DatasetMeta::new(30.0, vec![]),
                WriterOptions::new().resume(true),
            )
            .unwrap();
            for (i, source) in sources.iter().enumerate() {
                assert_eq!(w.has_source(source), i < damaged, "{what}: {source}");
            }
            // t0 t1 t0 t2: the tasks of the episodes kept
            assert_eq!(w.tasks.len(), [0, 1, 2, 2][damaged], "{what}");
            drop(w);
            for i in damaged..sources.len() {
                assert!(!part(dir.path(), i).exists(), "{what}: part {i}");
            }
            write_one_part_each(dir.path(), &sources, WriterOptions::new().resume(true));
            assert_eq!(tables(dir.path()), tables(whole.path()), "{what}");
        }
    }

    #[test]
    fn a_part_that_cannot_be_read_stops_the_resume_and_drops_nothing() {
        let sources = ["a.mcap", "b.mcap", "c.mcap"];
        let dir = tempfile::tempdir().unwrap();
        write_one_part_each(dir.path(), &sources, WriterOptions::new());
        let before = tables(dir.path());
        // a folder where part 1 was: it opens, but reading it fails (EISDIR)
        let part = dir.path().join(format::part_file(1));
        let saved = dir.path().join("saved.parquet");
        std::fs::rename(&part, &saved).unwrap();
        std::fs::create_dir(&part).unwrap();
        let resumed = DatasetWriter::create(
            dir.path(),
            DatasetMeta::new(30.0, vec![]),
            WriterOptions::new().resume(true),
        );
        let err = resumed.err().unwrap().to_string();
        assert!(err.contains("part-00001.parquet"), "{err}");
        std::fs::remove_dir(&part).unwrap();
        std::fs::rename(&saved, &part).unwrap();
        assert_eq!(tables(dir.path()), before);
    }

    #[test]
    fn a_copied_row_group_is_cut_at_rows_per_group_like_a_written_one() {
        let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
        let options = || WriterOptions::new().rows_per_group(8);
        let steps: Vec<Step> = (0..20).map(step).collect();
        // written whole
        let mut w =
            DatasetWriter::create(dirs[0].path(), DatasetMeta::new(30.0, vec![]), options())
                .unwrap();
        let i = info("a.mcap");
        w.write_episode(&Episode {
            task: i.task,
            group: i.group,
            success: i.success,
            source: i.source,
            start_time_ns: i.start_time_ns,
            steps: steps.clone(),
        })
        .unwrap();
        w.finish().unwrap();
        // copied as one row group of 20 rows
        let mut w =
            DatasetWriter::create(dirs[1].path(), DatasetMeta::new(30.0, vec![]), options())
                .unwrap();
        let batch = w.steps_batch(&steps, 0, 0, 0, "a.mcap").unwrap();
        w.copy_episode(info("a.mcap"), [Ok(batch)]).unwrap();
        w.finish().unwrap();
        for dir in &dirs {
            assert_eq!(row_groups(dir.path()), [8, 8, 4]);
        }
        assert_eq!(
            std::fs::read(dirs[0].path().join(format::part_file(0))).unwrap(),
            std::fs::read(dirs[1].path().join(format::part_file(0))).unwrap()
        );
    }

    #[test]
    fn a_slower_cameras_repeated_frames_are_stored_once() {
        use parquet::file::reader::FileReader;
        let cameras = [
            ("third_view", CameraRole::ThirdView),
            ("wrist", CameraRole::Wrist),
        ]
        .map(|(name, role)| crate::meta::CameraMeta {
            name: name.into(),
            role,
            width: 64,
            height: 48,
            encoding: "jpeg".into(),
            calibration: None,
        });
        let meta = DatasetMeta::new(30.0, cameras.to_vec());
        // 40 steps: a new third-view frame each, a wrist frame every other step
        let frame = |seed: usize, n: usize| crate::data::EncodedImage {
            bytes: (0..n).map(|j| (seed * 31 + j * 7) as u8).collect(),
            path: None,
        };
        let steps: Vec<Step> = (0..40)
            .map(|i| Step {
                images: vec![frame(i, 3000), frame(1000 + i / 2, 2000)],
                ..step(i)
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), meta, WriterOptions::new()).unwrap();
        w.begin_episode(info("a.mcap")).unwrap();
        for s in steps.clone() {
            w.push_step(s).unwrap();
        }
        w.end_episode().unwrap();
        w.finish().unwrap();

        let file = File::open(dir.path().join(format::part_file(0))).unwrap();
        let reader = parquet::file::reader::SerializedFileReader::new(file).unwrap();
        let group = reader.metadata().row_group(0);
        let chunk = |camera: &str| {
            let path = format!("{}.{IMAGE_BYTES}", format::image_column(camera));
            group
                .columns()
                .iter()
                .find(|c| c.column_path().string() == path)
                .unwrap()
                .clone()
        };
        let (third, wrist) = (chunk("third_view"), chunk("wrist"));
        let dictionary = |c: &parquet::file::metadata::ColumnChunkMetaData| {
            c.encodings()
                .any(|e| e == parquet::basic::Encoding::RLE_DICTIONARY)
        };
        assert!(!dictionary(&third) && dictionary(&wrist));
        // 20 distinct wrist frames of 2000 bytes; plainly, 40 of them would take 80 000
        assert!(
            third.compressed_size() > 40 * 3000,
            "{}",
            third.compressed_size()
        );
        assert!(
            wrist.compressed_size() < 20 * 2000 + 2000,
            "{}",
            wrist.compressed_size()
        );
        let read = crate::read::DatasetReader::open(dir.path())
            .unwrap()
            .read_steps(0, &crate::read::StepProjection::all())
            .unwrap();
        assert_eq!(read.len(), steps.len());
        for (r, s) in read.iter().zip(&steps) {
            let bytes = |images: &[crate::data::EncodedImage]| {
                images.iter().map(|i| i.bytes.clone()).collect::<Vec<_>>()
            };
            assert_eq!(bytes(&r.images), bytes(&s.images));
        }
    }
}
