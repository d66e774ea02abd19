//! [`DatasetReader`]: opens a dataset and reads one episode's steps at a time, with column
//! projection, touching only that episode's part file and row groups.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use arrow::array::{
    Array, AsArray, BinaryArray, BooleanArray, FixedSizeListArray, Float64Array, Int64Array,
    RecordBatch, StringArray, StructArray,
};
use arrow::datatypes::{ArrowPrimitiveType, Float32Type, Int64Type};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::file::statistics::Statistics;

use crate::data::{EncodedImage, EpisodeRecord, Step, TaskRecord};
use crate::error::{ColumnProblem, DatasetProblem};
use crate::format::{self, ACTION_DIM, STATE_DIM};
use crate::meta::DatasetMeta;
use crate::{Error, Result};

/// Which step columns to read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepProjection {
    /// `None`: every camera; otherwise only these (others come back as empty images).
    cameras: Option<Vec<String>>,
    joints: bool,
}

impl StepProjection {
    /// Every column.
    pub fn all() -> Self {
        StepProjection {
            cameras: None,
            joints: true,
        }
    }
    /// Everything but the images (which come back empty).
    pub fn without_images() -> Self {
        StepProjection {
            cameras: Some(Vec::new()),
            joints: true,
        }
    }
    /// Only these cameras' images.
    pub fn cameras(names: &[&str]) -> Self {
        StepProjection {
            cameras: Some(names.iter().map(|s| s.to_string()).collect()),
            joints: true,
        }
    }
    fn wants_camera(&self, name: &str) -> bool {
        self.cameras
            .as_ref()
            .is_none_or(|c| c.iter().any(|n| n == name))
    }
}

/// An opened dataset: its description, episodes and tasks in memory (small), steps on demand.
#[derive(Debug, Clone)]
pub struct DatasetReader {
    dir: PathBuf,
    meta: DatasetMeta,
    episodes: Vec<EpisodeRecord>,
    tasks: Vec<TaskRecord>,
    footers: Arc<FooterCache>,
}

/// Parsed footers of the part files read so far (parts never change once written), so that
/// reading episode after episode of a part parses its footer once.
#[derive(Default)]
struct FooterCache(Mutex<HashMap<PathBuf, ArrowReaderMetadata>>);

impl std::fmt::Debug for FooterCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.0.lock().map(|m| m.len()).unwrap_or(0);
        write!(f, "FooterCache({n} parts)")
    }
}

impl FooterCache {
    fn get(&self, path: &Path, file: &File) -> Result<ArrowReaderMetadata> {
        if let Some(m) = self.0.lock().ok().and_then(|c| c.get(path).cloned()) {
            return Ok(m);
        }
        let metadata = ArrowReaderMetadata::load(file, ArrowReaderOptions::default())
            .map_err(|e| Error::parquet(path, e))?;
        if let Ok(mut cache) = self.0.lock() {
            cache.insert(path.to_path_buf(), metadata.clone());
        }
        Ok(metadata)
    }
}

impl DatasetReader {
    /// Opens the dataset at `dir`: reads `dataset.json`, the episode and task tables.
    pub fn open(dir: &Path) -> Result<DatasetReader> {
        let meta = DatasetMeta::load(dir)?;
        let episodes_path = dir.join(format::EPISODES_FILE);
        let tasks_path = dir.join(format::TASKS_FILE);
        for p in [&episodes_path, &tasks_path] {
            if !p.exists() {
                return Err(Error::NotADataset {
                    path: dir.to_path_buf(),
                    problem: DatasetProblem::MissingFile { file: p.clone() },
                });
            }
        }
        let episodes = read_episodes(&episodes_path)?;
        let tasks = read_tasks(&tasks_path)?;
        Ok(DatasetReader {
            dir: dir.to_path_buf(),
            meta,
            episodes,
            tasks,
            footers: Arc::default(),
        })
    }

    /// The dataset folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    /// The contents of `dataset.json`.
    pub fn meta(&self) -> &DatasetMeta {
        &self.meta
    }
    /// Every episode, by index.
    pub fn episodes(&self) -> &[EpisodeRecord] {
        &self.episodes
    }
    /// Every task, by index.
    pub fn tasks(&self) -> &[TaskRecord] {
        &self.tasks
    }

    /// The episode with this index.
    pub fn episode(&self, episode_index: i64) -> Result<&EpisodeRecord> {
        self.episodes
            .iter()
            .find(|e| e.episode_index == episode_index)
            .ok_or(Error::NoSuchEpisode {
                episode: episode_index,
            })
    }

    /// The task with this index.
    pub fn task(&self, task_index: i64) -> Option<&TaskRecord> {
        self.tasks.iter().find(|t| t.task_index == task_index)
    }

    /// The raw Arrow batches of one episode's steps, projected to `columns` (top-level column
    /// names; `None` for all), in frame order.
    pub fn read_batches(
        &self,
        episode_index: i64,
        columns: Option<&[&str]>,
    ) -> Result<Vec<RecordBatch>> {
        let record = self.episode(episode_index)?;
        let path = self.dir.join(&record.steps_file);
        let file = File::open(&path).map_err(|e| Error::io("opening", &path, e))?;
        let metadata = self.footers.get(&path, &file)?;
        let builder = ParquetRecordBatchReaderBuilder::new_with_metadata(file, metadata);
        let arrow_schema = builder.schema().clone();
        let episode_col = arrow_schema
            .index_of(format::EPISODE_INDEX)
            .map_err(|e| Error::arrow(&path, e))?;
        let row_groups = row_groups_of(builder.metadata(), episode_col, episode_index);
        let mut builder = builder.with_row_groups(row_groups).with_batch_size(1024);
        if let Some(cols) = columns {
            let mut roots = vec![episode_col];
            for c in cols {
                let i = arrow_schema
                    .index_of(c)
                    .map_err(|_| Error::column(&path, *c, ColumnProblem::NotInStepTable))?;
                if !roots.contains(&i) {
                    roots.push(i);
                }
            }
            roots.sort_unstable();
            let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
            builder = builder.with_projection(mask);
        }
        let reader = builder.build().map_err(|e| Error::parquet(&path, e))?;
        let mut out = Vec::new();
        for batch in reader {
            let batch = batch.map_err(|e| Error::arrow(&path, e))?;
            let ep = batch
                .column_by_name(format::EPISODE_INDEX)
                .and_then(|c| c.as_primitive_opt::<Int64Type>())
                .ok_or_else(|| {
                    Error::column(
                        &path,
                        format::EPISODE_INDEX,
                        ColumnProblem::NotOfType {
                            expected: "an int64 column",
                        },
                    )
                })?;
            let mask = BooleanArray::from_iter(ep.iter().map(|v| Some(v == Some(episode_index))));
            let batch = arrow::compute::filter_record_batch(&batch, &mask)
                .map_err(|e| Error::arrow(&path, e))?;
            if batch.num_rows() > 0 {
                out.push(batch);
            }
        }
        Ok(out)
    }

    /// One episode's steps, in frame order.
    pub fn read_steps(&self, episode_index: i64, projection: &StepProjection) -> Result<Vec<Step>> {
        let record = self.episode(episode_index)?;
        let path = self.dir.join(&record.steps_file);
        let mut columns = vec![
            format::FRAME_INDEX.to_string(),
            format::TIMESTAMP.to_string(),
            format::TIME_NS.to_string(),
            format::STATE.to_string(),
            format::ACTION.to_string(),
        ];
        let cameras = self.meta.camera_names();
        for c in &cameras {
            if projection.wants_camera(c) {
                columns.push(format::image_column(c));
            }
        }
        if projection.joints && self.meta.joint_names.is_some() {
            columns.push(format::JOINTS.to_string());
        }
        let names: Vec<&str> = columns.iter().map(String::as_str).collect();
        let batches = self.read_batches(episode_index, Some(&names))?;
        let mut steps = Vec::with_capacity(record.length as usize);
        for batch in &batches {
            steps_from_batch(&path, batch, &cameras, &mut steps)?;
        }
        Ok(steps)
    }
}

/// Row groups whose `episode_index` statistics admit the episode (all, without statistics).
fn row_groups_of(
    metadata: &parquet::file::metadata::ParquetMetaData,
    column: usize,
    episode_index: i64,
) -> Vec<usize> {
    let mut out = Vec::new();
    for (i, rg) in metadata.row_groups().iter().enumerate() {
        let keep = match rg.columns().get(column).and_then(|c| c.statistics()) {
            Some(Statistics::Int64(s)) => match (s.min_opt(), s.max_opt()) {
                (Some(&lo), Some(&hi)) => lo <= episode_index && episode_index <= hi,
                _ => true,
            },
            _ => true,
        };
        if keep {
            out.push(i);
        }
    }
    out
}

fn steps_from_batch(
    path: &Path,
    batch: &RecordBatch,
    cameras: &[String],
    out: &mut Vec<Step>,
) -> Result<()> {
    let col = |name: &str| {
        batch
            .column_by_name(name)
            .ok_or_else(|| Error::column(path, name, ColumnProblem::MissingFromStepTable))
    };
    let ts = col(format::TIMESTAMP)?
        .as_any()
        .downcast_ref::<Float64Array>()
        .ok_or_else(|| Error::column(path, format::TIMESTAMP, not("float64")))?;
    let time_ns = col(format::TIME_NS)?
        .as_any()
        .downcast_ref::<Int64Array>()
        .ok_or_else(|| Error::column(path, format::TIME_NS, not("int64")))?;
    let state = fixed_f32_values(path, col(format::STATE)?.as_ref(), format::STATE, STATE_DIM)?;
    let action = fixed_f32_values(
        path,
        col(format::ACTION)?.as_ref(),
        format::ACTION,
        ACTION_DIM,
    )?;
    let joints = match batch.column_by_name(format::JOINTS) {
        Some(c) => {
            let list = c
                .as_any()
                .downcast_ref::<FixedSizeListArray>()
                .ok_or_else(|| Error::column(path, format::JOINTS, not("a fixed-size list")))?;
            let width = list.value_length() as usize;
            Some((
                fixed_f32_values(path, c.as_ref(), format::JOINTS, width)?,
                width,
            ))
        }
        None => None,
    };
    let mut images: Vec<Option<(&BinaryArray, &StringArray)>> = Vec::new();
    for c in cameras {
        let name = format::image_column(c);
        images.push(match batch.column_by_name(&name) {
            Some(col) => Some(image_columns(path, &name, col.as_ref())?),
            None => None,
        });
    }
    for row in 0..batch.num_rows() {
        let mut s = [0f32; STATE_DIM];
        s.copy_from_slice(&state[row * STATE_DIM..(row + 1) * STATE_DIM]);
        let mut a = [0f32; ACTION_DIM];
        a.copy_from_slice(&action[row * ACTION_DIM..(row + 1) * ACTION_DIM]);
        out.push(Step {
            timestamp: ts.value(row),
            time_ns: time_ns.value(row),
            images: images
                .iter()
                .map(|img| match img {
                    Some((bytes, paths)) => EncodedImage {
                        bytes: if bytes.is_null(row) {
                            Vec::new()
                        } else {
                            bytes.value(row).to_vec()
                        },
                        path: (!paths.is_null(row)).then(|| paths.value(row).to_string()),
                    },
                    None => EncodedImage::default(),
                })
                .collect(),
            state: s,
            action: a,
            joints: joints
                .as_ref()
                .map(|(v, w)| v[row * w..(row + 1) * w].to_vec()),
        });
    }
    Ok(())
}

/// The bytes and path children of an image struct column.
pub fn image_columns<'a>(
    path: &Path,
    name: &str,
    col: &'a dyn Array,
) -> Result<(&'a BinaryArray, &'a StringArray)> {
    let st = col
        .as_any()
        .downcast_ref::<StructArray>()
        .ok_or_else(|| Error::column(path, name, not("a struct{bytes, path} image column")))?;
    let bytes = st
        .column_by_name(format::IMAGE_BYTES)
        .and_then(|c| c.as_any().downcast_ref::<BinaryArray>())
        .ok_or_else(|| {
            Error::column(
                path,
                name,
                ColumnProblem::NoField {
                    field: "bytes",
                    kind: "binary",
                },
            )
        })?;
    let paths = st
        .column_by_name(format::IMAGE_PATH)
        .and_then(|c| c.as_any().downcast_ref::<StringArray>())
        .ok_or_else(|| {
            Error::column(
                path,
                name,
                ColumnProblem::NoField {
                    field: "path",
                    kind: "string",
                },
            )
        })?;
    Ok((bytes, paths))
}

/// The row-major values of a `FixedSizeList<f32, width>` column (the slice it covers).
pub fn fixed_f32_values<'a>(
    path: &Path,
    col: &'a dyn Array,
    name: &str,
    width: usize,
) -> Result<&'a [f32]> {
    fixed_values::<Float32Type>(path, col, name, width)
}

/// The row-major values of a `FixedSizeList<T, width>` column (the slice it covers).
pub fn fixed_values<'a, T: ArrowPrimitiveType>(
    path: &Path,
    col: &'a dyn Array,
    name: &str,
    width: usize,
) -> Result<&'a [T::Native]> {
    let list = col
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .ok_or_else(|| Error::column(path, name, not("a fixed-size list")))?;
    if list.value_length() as usize != width {
        return Err(Error::column(
            path,
            name,
            ColumnProblem::Width {
                found: list.value_length() as usize,
                expected: width,
            },
        ));
    }
    let values = list
        .values()
        .as_primitive_opt::<T>()
        .ok_or_else(|| Error::column(path, name, ColumnProblem::ValueType))?;
    let start = list.offset() * width;
    Ok(&values.values()[start..start + list.len() * width])
}

/// Reads a whole small Parquet file into one batch list.
pub fn read_parquet(path: &Path) -> Result<Vec<RecordBatch>> {
    let file = File::open(path).map_err(|e| Error::io("opening", path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::parquet(path, e))?
        .build()
        .map_err(|e| Error::parquet(path, e))?;
    reader
        .map(|b| b.map_err(|e| Error::arrow(path, e)))
        .collect()
}

fn typed<'a, T: 'static>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| Error::column(path, name, ColumnProblem::MissingOrWrongType))
}

pub(crate) fn read_episodes(path: &Path) -> Result<Vec<EpisodeRecord>> {
    let mut out = Vec::new();
    for b in read_parquet(path)? {
        let ep = typed::<Int64Array>(path, &b, format::EPISODE_INDEX)?;
        let task = typed::<Int64Array>(path, &b, format::TASK_INDEX)?;
        let len = typed::<Int64Array>(path, &b, format::LENGTH)?;
        let ok = typed::<BooleanArray>(path, &b, format::SUCCESS)?;
        let src = typed::<StringArray>(path, &b, format::SOURCE)?;
        let start = typed::<Int64Array>(path, &b, format::START_TIME_NS)?;
        let file = typed::<StringArray>(path, &b, format::STEPS_FILE)?;
        for i in 0..b.num_rows() {
            out.push(EpisodeRecord {
                episode_index: ep.value(i),
                task_index: task.value(i),
                length: len.value(i),
                success: ok.value(i),
                source: src.value(i).to_string(),
                start_time_ns: start.value(i),
                steps_file: file.value(i).to_string(),
            });
        }
    }
    Ok(out)
}

pub(crate) fn read_tasks(path: &Path) -> Result<Vec<TaskRecord>> {
    let mut out = Vec::new();
    for b in read_parquet(path)? {
        let idx = typed::<Int64Array>(path, &b, format::TASK_INDEX)?;
        let task = typed::<StringArray>(path, &b, format::TASK)?;
        let group = typed::<StringArray>(path, &b, format::GROUP)?;
        for i in 0..b.num_rows() {
            out.push(TaskRecord {
                task_index: idx.value(i),
                task: task.value(i).to_string(),
                group: group.value(i).to_string(),
            });
        }
    }
    Ok(out)
}

/// A column that is not of the type format v1 gives it.
fn not(expected: &'static str) -> ColumnProblem {
    ColumnProblem::NotOfType { expected }
}
