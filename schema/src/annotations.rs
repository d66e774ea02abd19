//! The `annotations/` sidecar: gripper points and traces (I/O of `points.parquet`,
//! `traces.parquet` and `annotation.json`).
//!
//! ```text
//! DATASET/annotations/
//!   points.parquet    format::points_schema(): one row per third-view frame
//!   traces.parquet    format::traces_schema(K): one row per step
//!   annotation.json   AnnotationMeta: method, K, camera, fitted camera, per-episode quality,
//!                     and the size of both Parquet files
//! ```
//!
//! Rows are sorted by (episode_index, frame_index); each row group holds whole episodes, so
//! [`Annotations::points`] and [`Annotations::traces`] read one episode without loading the
//! file. Invalid trace points have `trace_valid = false` and NaN coordinates; frames without
//! a gripper pixel have a null `point_px`.
//!
//! Consistency under interruption: [`AnnotationsWriter::finish`] removes `annotation.json`
//! first, renames the two Parquet files into place, and writes `annotation.json` last with
//! their sizes. [`Annotations::open`] refuses a folder whose `annotation.json` is missing or
//! whose files do not match it, so a reader sees complete annotations or none.
//!
//! ```no_run
//! # fn main() -> tracekit_schema::Result<()> {
//! use tracekit_schema::annotations::Annotations;
//! let ann = Annotations::open(std::path::Path::new("dataset"))?;
//! let traces = ann.traces(0)?;
//! println!("K = {}, step 0 frames {:?}", ann.meta().k, traces.step_frames(0));
//! # Ok(()) }
//! ```

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, BooleanArray, FixedSizeListArray, Float32Array, Int32Array,
    Int64Array, RecordBatch, StringArray,
};
use arrow::buffer::NullBuffer;
use arrow::datatypes::{DataType, Field, Float32Type, Int32Type, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::statistics::Statistics;
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::error::{AnnotationsProblem, ColumnProblem, EpisodeProblem};
use crate::format::{self, ANNOTATIONS_DIR};
use crate::fsio::{commit, save_json, temp_path};
use crate::read::DatasetReader;
use crate::{Error, Result};

/// `annotation.json`'s `format` value.
pub const ANNOTATIONS_FORMAT: &str = "tracekit-annotations";
/// The annotation format version this crate reads and writes.
pub const ANNOTATIONS_VERSION: u32 = 1;
/// File names inside an annotations folder.
pub const POINTS_NAME: &str = "points.parquet";
/// The traces file inside an annotations folder.
pub const TRACES_NAME: &str = "traces.parquet";
/// The metadata file inside an annotations folder.
pub const META_NAME: &str = "annotation.json";
/// `annotations/annotation.json`, relative to the dataset.
pub const ANNOTATION_JSON: &str = "annotations/annotation.json";
/// A row group is closed after the episode that brings it to this many rows.
const ROW_GROUP_ROWS: usize = 32 * 1024;

/// Quality of one episode's points (see `tracekit_annotate::quality` for the checks).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EpisodeQuality {
    /// The episode.
    pub episode_index: i64,
    /// Frames annotated (the episode's length).
    pub frames: i64,
    /// Frames with a gripper pixel (including filled ones).
    pub valid: i64,
    /// Flag: the share of low-confidence points is above the threshold.
    pub low_confidence: bool,
    /// Flag: at least one implausible jump.
    pub jump: bool,
    /// Flag: at least one point outside the image.
    pub outside: bool,
    /// Flag: at least one gap left invalid (too long to fill, or at the episode's ends).
    pub gap: bool,
    /// Flag: a camera fit could not place this episode (its camera moved, or too few of its
    /// frames were pointed at), so it keeps the pointing method's raw points.
    #[serde(default)]
    pub raw_points: bool,
    /// Frames whose point has a confidence below the threshold.
    pub low_confidence_frames: Vec<i64>,
    /// Frames reached by an implausible jump from the previous known point.
    pub jump_frames: Vec<i64>,
    /// Frames whose point lay outside the image (stored as no point).
    pub outside_frames: Vec<i64>,
    /// Frames whose point was rejected as an outlier burst.
    pub rejected_frames: Vec<i64>,
    /// Frames filled by interpolation.
    pub filled_frames: Vec<i64>,
    /// Frames left without a point in gaps.
    pub gap_frames: Vec<i64>,
}

impl EpisodeQuality {
    /// Sets the four frame-list flags from the frame lists (`raw_points` is the method's).
    pub fn set_flags(&mut self, low_confidence_fraction: f64) {
        let valid = self.valid.max(1) as f64;
        self.low_confidence =
            self.low_confidence_frames.len() as f64 / valid > low_confidence_fraction;
        self.jump = !self.jump_frames.is_empty();
        self.outside = !self.outside_frames.is_empty();
        self.gap = !self.gap_frames.is_empty();
    }

    /// Whether any flag is set.
    pub fn flagged(&self) -> bool {
        self.low_confidence || self.jump || self.outside || self.gap || self.raw_points
    }

    /// The names of the set flags.
    pub fn flag_names(&self) -> Vec<&'static str> {
        [
            (self.low_confidence, "low_confidence"),
            (self.jump, "jump"),
            (self.outside, "outside"),
            (self.gap, "gap"),
            (self.raw_points, "raw_points"),
        ]
        .into_iter()
        .filter_map(|(set, name)| set.then_some(name))
        .collect()
    }
}

/// Size of a file the metadata vouches for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileRecord {
    /// The file's name inside the annotations folder.
    pub name: String,
    /// Rows it holds.
    pub rows: u64,
    /// Its size in bytes.
    pub bytes: u64,
}

/// The contents of `annotation.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnnotationMeta {
    /// [`ANNOTATIONS_FORMAT`].
    pub format: String,
    /// [`ANNOTATIONS_VERSION`].
    pub version: u32,
    /// The method's name (`projection`, `model`, `fit`, `import`).
    pub method: String,
    /// The method's settings (and a fit's results).
    #[serde(default)]
    pub method_info: serde_json::Value,
    /// Points per trace.
    pub k: usize,
    /// The annotated camera and its stored image size.
    pub camera: String,
    /// Width of the camera's stored images, in pixels.
    pub image_width: u32,
    /// Height of the camera's stored images, in pixels.
    pub image_height: u32,
    /// A camera estimated by the method (camera fit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fitted_camera: Option<Camera>,
    /// The quality thresholds used.
    #[serde(default)]
    pub quality_options: serde_json::Value,
    /// Per annotated episode, in episode order.
    pub episodes: Vec<EpisodeQuality>,
    /// The Parquet files of this folder and their sizes (written by [`AnnotationsWriter`]).
    #[serde(default)]
    pub files: Vec<FileRecord>,
}

impl AnnotationMeta {
    /// A description with no episodes yet.
    pub fn new(method: &str, k: usize, camera: &str, image_width: u32, image_height: u32) -> Self {
        Self {
            format: ANNOTATIONS_FORMAT.to_string(),
            version: ANNOTATIONS_VERSION,
            method: method.to_string(),
            method_info: serde_json::Value::Null,
            k,
            camera: camera.to_string(),
            image_width,
            image_height,
            fitted_camera: None,
            quality_options: serde_json::Value::Null,
            episodes: Vec::new(),
            files: Vec::new(),
        }
    }

    /// The quality of one episode.
    pub fn episode(&self, episode_index: i64) -> Option<&EpisodeQuality> {
        self.episodes
            .binary_search_by_key(&episode_index, |e| e.episode_index)
            .ok()
            .map(|i| &self.episodes[i])
    }

    /// Loads `annotation.json` from an annotations folder.
    pub fn load(annotations_dir: &Path) -> Result<Self> {
        let path = annotations_dir.join(META_NAME);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io("reading", &path, e))?;
        let meta: AnnotationMeta = serde_json::from_str(&text).map_err(|e| Error::Json {
            path: path.clone(),
            source: e,
        })?;
        if meta.format != ANNOTATIONS_FORMAT || meta.version != ANNOTATIONS_VERSION {
            return Err(Error::UnsupportedFormat {
                path,
                found: meta.format,
                version: meta.version,
                expected: ANNOTATIONS_FORMAT,
                expected_version: ANNOTATIONS_VERSION,
            });
        }
        if meta.k < 2 {
            return Err(Error::Annotations {
                path,
                problem: AnnotationsProblem::TooFewPoints { k: meta.k },
            });
        }
        Ok(meta)
    }

    /// Saves `annotation.json` into an annotations folder, atomically.
    pub fn save(&self, annotations_dir: &Path) -> Result<()> {
        save_json(&annotations_dir.join(META_NAME), self)
    }
}

/// One episode's points, frame `i` at index `i`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodePoints {
    /// The episode.
    pub episode_index: i64,
    /// Stored-image pixels; `None` where the frame has no gripper pixel.
    pub point_px: Vec<Option<[f32; 2]>>,
    /// Confidence of each point, 0..1.
    pub confidence: Vec<f32>,
    /// Whether each point was filled in from its neighbours.
    pub filled: Vec<bool>,
}

impl EpisodePoints {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.point_px.len()
    }
    /// Whether the episode has no frames.
    pub fn is_empty(&self) -> bool {
        self.point_px.is_empty()
    }
}

/// One episode's traces, row-major: step `t`'s values are `frames[t*K..(t+1)*K]`,
/// `px[2tK..2(t+1)K]` (x0, y0, x1, y1, ..), `valid[t*K..(t+1)*K]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeTraces {
    /// The episode.
    pub episode_index: i64,
    /// Points per trace (K).
    pub k: usize,
    /// Stored-image pixels, NaN where invalid.
    pub px: Vec<f32>,
    /// `px` divided by image width (x) and height (y), NaN where invalid.
    pub norm: Vec<f32>,
    /// Source frame of each point.
    pub frames: Vec<i32>,
    /// Whether each point's gripper pixel is known.
    pub valid: Vec<bool>,
}

impl EpisodeTraces {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.frames.len() / self.k.max(1)
    }
    /// Whether the episode has no steps.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
    /// Step `t`'s frames.
    pub fn step_frames(&self, t: usize) -> &[i32] {
        &self.frames[t * self.k..(t + 1) * self.k]
    }
    /// Step `t`'s pixels (2K values).
    pub fn step_px(&self, t: usize) -> &[f32] {
        &self.px[2 * t * self.k..2 * (t + 1) * self.k]
    }
    /// Step `t`'s normalised pixels (2K values).
    pub fn step_norm(&self, t: usize) -> &[f32] {
        &self.norm[2 * t * self.k..2 * (t + 1) * self.k]
    }
    /// Step `t`'s mask.
    pub fn step_valid(&self, t: usize) -> &[bool] {
        &self.valid[t * self.k..(t + 1) * self.k]
    }
}

fn item(data_type: DataType) -> Arc<Field> {
    Arc::new(Field::new("item", data_type, false))
}

/// The record batch of one episode's points.
pub fn points_batch(camera: &str, method: &str, points: &EpisodePoints) -> Result<RecordBatch> {
    let n = points.len();
    if points.confidence.len() != n || points.filled.len() != n {
        return Err(Error::Episode {
            episode: points.episode_index,
            problem: EpisodeProblem::PointArrays {
                points: n,
                confidences: points.confidence.len(),
                filled: points.filled.len(),
            },
        });
    }
    let xy = Float32Array::from_iter_values(
        points.point_px.iter().flat_map(|p| p.unwrap_or([0.0, 0.0])),
    );
    let nulls = NullBuffer::from(
        points
            .point_px
            .iter()
            .map(Option::is_some)
            .collect::<Vec<_>>(),
    );
    let point_px = FixedSizeListArray::new(
        item(DataType::Float32),
        2,
        Arc::new(xy),
        nulls.null_count().gt(&0).then_some(nulls),
    );
    let columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from_value(points.episode_index, n)),
        Arc::new(Int64Array::from_iter_values(0..n as i64)),
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(
            camera, n,
        ))),
        Arc::new(point_px),
        Arc::new(Float32Array::from(points.confidence.clone())),
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(
            method, n,
        ))),
        Arc::new(BooleanArray::from(points.filled.clone())),
    ];
    RecordBatch::try_new(format::points_schema(), columns)
        .map_err(|e| Error::arrow(format::POINTS_FILE, e))
}

/// The record batch of one episode's traces.
pub fn traces_batch(traces: &EpisodeTraces) -> Result<RecordBatch> {
    let (k, n) = (traces.k, traces.len());
    if k < 2
        || traces.frames.len() != n * k
        || traces.valid.len() != n * k
        || traces.px.len() != 2 * n * k
        || traces.norm.len() != 2 * n * k
    {
        return Err(Error::Episode {
            episode: traces.episode_index,
            problem: EpisodeProblem::TraceArrays { k },
        });
    }
    let list_f32 = |values: &[f32]| {
        FixedSizeListArray::new(
            item(DataType::Float32),
            2 * k as i32,
            Arc::new(Float32Array::from(values.to_vec())),
            None,
        )
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from_value(traces.episode_index, n)),
        Arc::new(Int64Array::from_iter_values(0..n as i64)),
        Arc::new(list_f32(&traces.px)),
        Arc::new(list_f32(&traces.norm)),
        Arc::new(FixedSizeListArray::new(
            item(DataType::Int32),
            k as i32,
            Arc::new(Int32Array::from(traces.frames.clone())),
            None,
        )),
        Arc::new(FixedSizeListArray::new(
            item(DataType::Boolean),
            k as i32,
            Arc::new(BooleanArray::from(traces.valid.clone())),
            None,
        )),
    ];
    RecordBatch::try_new(format::traces_schema(k), columns)
        .map_err(|e| Error::arrow(format::TRACES_FILE, e))
}

fn writer_properties(kv: Vec<KeyValue>) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_created_by(format!("tracekit {}", env!("CARGO_PKG_VERSION")))
        .set_max_row_group_row_count(None)
        .set_key_value_metadata((!kv.is_empty()).then_some(kv))
        .build()
}

/// A Parquet file being written under a temporary name.
struct PendingFile {
    path: PathBuf,
    tmp: PathBuf,
    writer: ArrowWriter<File>,
    rows: u64,
}

impl PendingFile {
    fn create(path: PathBuf, schema: SchemaRef, kv: Vec<KeyValue>) -> Result<Self> {
        let tmp = temp_path(&path);
        let file = File::create(&tmp).map_err(|e| Error::io("creating", &tmp, e))?;
        let writer = ArrowWriter::try_new(file, schema, Some(writer_properties(kv)))
            .map_err(|e| Error::parquet(&tmp, e))?;
        Ok(Self {
            path,
            tmp,
            writer,
            rows: 0,
        })
    }

    /// Writes one episode; closes the row group once it is big enough (whole episodes only).
    fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        self.writer
            .write(batch)
            .map_err(|e| Error::parquet(&self.tmp, e))?;
        self.rows += batch.num_rows() as u64;
        if self.writer.in_progress_rows() >= ROW_GROUP_ROWS {
            self.writer
                .flush()
                .map_err(|e| Error::parquet(&self.tmp, e))?;
        }
        Ok(())
    }

    /// Closes the file under its temporary name; returns it for [`Self::publish`].
    fn close(self) -> Result<(PathBuf, PathBuf, u64)> {
        let file = self
            .writer
            .into_inner()
            .map_err(|e| Error::parquet(&self.tmp, e))?;
        file.sync_all()
            .map_err(|e| Error::io("syncing", &self.tmp, e))?;
        Ok((self.path, self.tmp, self.rows))
    }
}

/// Writes an annotations folder (`points.parquet`, `traces.parquet`, `annotation.json`) one
/// episode at a time, in episode order; nothing is visible until [`Self::finish`].
pub struct AnnotationsWriter {
    dir: PathBuf,
    meta: AnnotationMeta,
    points: Option<PendingFile>,
    traces: Option<PendingFile>,
    last_episode: Option<i64>,
}

impl AnnotationsWriter {
    /// Starts writing into `annotations_dir` (created if missing). `meta` gives method, K,
    /// camera and image size; its `episodes` are filled by [`Self::write_episode`].
    pub fn create(annotations_dir: &Path, mut meta: AnnotationMeta) -> Result<Self> {
        std::fs::create_dir_all(annotations_dir)
            .map_err(|e| Error::io("creating", annotations_dir, e))?;
        meta.episodes.clear();
        meta.files.clear();
        let points = PendingFile::create(
            annotations_dir.join(POINTS_NAME),
            format::points_schema(),
            Vec::new(),
        )?;
        let traces = PendingFile::create(
            annotations_dir.join(TRACES_NAME),
            format::traces_schema(meta.k),
            Vec::new(),
        )?;
        Ok(Self {
            dir: annotations_dir.to_path_buf(),
            meta,
            points: Some(points),
            traces: Some(traces),
            last_episode: None,
        })
    }

    /// Appends one episode (episodes must come in increasing order).
    pub fn write_episode(
        &mut self,
        points: &EpisodePoints,
        traces: &EpisodeTraces,
        quality: EpisodeQuality,
    ) -> Result<()> {
        let episode = points.episode_index;
        if self.last_episode.is_some_and(|last| last >= episode)
            || traces.episode_index != episode
            || quality.episode_index != episode
            || traces.len() != points.len()
            || traces.k != self.meta.k
        {
            return Err(Error::Episode {
                episode,
                problem: EpisodeProblem::AnnotationOrder,
            });
        }
        let batch = points_batch(&self.meta.camera, &self.meta.method, points)?;
        if let Some(file) = self.points.as_mut() {
            file.write(&batch)?;
        }
        let batch = traces_batch(traces)?;
        if let Some(file) = self.traces.as_mut() {
            file.write(&batch)?;
        }
        self.meta.episodes.push(quality);
        self.last_episode = Some(episode);
        Ok(())
    }

    /// Publishes the folder: removes the old `annotation.json`, renames both Parquet files
    /// into place, then writes `annotation.json` with their sizes. Returns the metadata.
    pub fn finish(mut self) -> Result<AnnotationMeta> {
        let (Some(points), Some(traces)) = (self.points.take(), self.traces.take()) else {
            return Err(Error::misuse("annotations writer already finished"));
        };
        let closed = [points.close()?, traces.close()?];
        let meta_path = self.dir.join(META_NAME);
        match std::fs::remove_file(&meta_path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(Error::io("removing", &meta_path, e)),
        }
        for (path, tmp, rows) in closed {
            let bytes = std::fs::metadata(&tmp)
                .map_err(|e| Error::io("reading the size of", &tmp, e))?
                .len();
            commit(&tmp, &path)?;
            self.meta.files.push(FileRecord {
                name: path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                rows,
                bytes,
            });
        }
        self.meta.save(&self.dir)?;
        Ok(self.meta.clone())
    }
}

impl Drop for AnnotationsWriter {
    fn drop(&mut self) {
        // An unfinished writer leaves nothing a reader would take for annotations.
        for file in [self.points.take(), self.traces.take()]
            .into_iter()
            .flatten()
        {
            let tmp = file.tmp.clone();
            drop(file);
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// Writes one episode's points as a standalone Parquet file (atomically), with `key_values`
/// in the file's metadata: the unit of work a resumable run keeps per finished episode.
pub fn write_episode_points(
    path: &Path,
    camera: &str,
    method: &str,
    points: &EpisodePoints,
    key_values: &[(String, String)],
) -> Result<()> {
    let kv = key_values
        .iter()
        .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
        .collect();
    let mut file = PendingFile::create(path.to_path_buf(), format::points_schema(), kv)?;
    let result = file
        .write(&points_batch(camera, method, points)?)
        .and_then(|()| file.close());
    match result {
        Ok((path, tmp, _)) => commit(&tmp, &path),
        Err(e) => {
            let _ = std::fs::remove_file(temp_path(path));
            Err(e)
        }
    }
}

/// Reads a file written by [`write_episode_points`]: the points (which must be one episode,
/// frames 0..n-1 in order), the camera and method columns' value, and the key-value metadata.
pub fn read_episode_points(
    path: &Path,
) -> Result<(EpisodePoints, String, String, HashMap<String, String>)> {
    let file = File::open(path).map_err(|e| Error::io("opening", path, e))?;
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| Error::parquet(path, e))?;
    let kv: HashMap<String, String> = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kvs| {
            kvs.iter()
                .filter_map(|kv| kv.value.clone().map(|v| (kv.key.clone(), v)))
                .collect()
        })
        .unwrap_or_default();
    let reader = builder.build().map_err(|e| Error::parquet(path, e))?;
    let mut rows = PointRows::default();
    for batch in reader {
        let batch = batch.map_err(|e| Error::arrow(path, e))?;
        rows.append(path, &batch, None)?;
    }
    let episode = rows.episode_index.first().copied().unwrap_or(-1);
    let (camera, method) = (
        rows.camera.first().cloned().unwrap_or_default(),
        rows.method.first().cloned().unwrap_or_default(),
    );
    let points = rows.into_episode(path, episode)?;
    Ok((points, camera, method, kv))
}

/// Points rows as read (any episodes), columnar.
#[derive(Debug, Default)]
struct PointRows {
    episode_index: Vec<i64>,
    frame_index: Vec<i64>,
    camera: Vec<String>,
    point_px: Vec<Option<[f32; 2]>>,
    confidence: Vec<f32>,
    method: Vec<String>,
    filled: Vec<bool>,
}

fn check_schema(path: &Path, batch: &RecordBatch, expected: &SchemaRef) -> Result<()> {
    let schema = batch.schema();
    for field in expected.fields() {
        match schema.field_with_name(field.name()) {
            Ok(f) if f.data_type() == field.data_type() => {}
            Ok(f) => {
                return Err(Error::column(
                    path,
                    field.name(),
                    ColumnProblem::Type {
                        found: f.data_type().clone(),
                        expected: field.data_type().clone(),
                    },
                ));
            }
            Err(_) => return Err(Error::column(path, field.name(), ColumnProblem::Missing)),
        }
    }
    Ok(())
}

fn column<'a, T: 'static>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| Error::column(path, name, ColumnProblem::MissingOrWrongType))
}

fn list_values<'a, T: arrow::datatypes::ArrowPrimitiveType>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
    width: usize,
) -> Result<&'a [T::Native]> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| Error::column(path, name, ColumnProblem::Missing))?;
    crate::read::fixed_values::<T>(path, col.as_ref(), name, width)
}

impl PointRows {
    /// Appends a batch's rows (only those of `only_episode` if given).
    fn append(
        &mut self,
        path: &Path,
        batch: &RecordBatch,
        only_episode: Option<i64>,
    ) -> Result<()> {
        check_schema(path, batch, &format::points_schema())?;
        let ep = column::<Int64Array>(path, batch, format::EPISODE_INDEX)?;
        let frame = column::<Int64Array>(path, batch, format::FRAME_INDEX)?;
        let camera = column::<StringArray>(path, batch, format::CAMERA)?;
        let px_list = column::<FixedSizeListArray>(path, batch, format::POINT_PX)?;
        let px = list_values::<Float32Type>(path, batch, format::POINT_PX, 2)?;
        let conf = column::<Float32Array>(path, batch, format::CONFIDENCE)?;
        let method = column::<StringArray>(path, batch, format::METHOD)?;
        let filled = column::<BooleanArray>(path, batch, format::FILLED)?;
        for row in 0..batch.num_rows() {
            if only_episode.is_some_and(|e| e != ep.value(row)) {
                continue;
            }
            self.episode_index.push(ep.value(row));
            self.frame_index.push(frame.value(row));
            self.camera.push(camera.value(row).to_string());
            self.point_px.push(
                px_list
                    .is_valid(row)
                    .then(|| [px[2 * row], px[2 * row + 1]]),
            );
            self.confidence.push(conf.value(row));
            self.method.push(method.value(row).to_string());
            self.filled.push(filled.value(row));
        }
        Ok(())
    }

    fn into_episode(self, path: &Path, episode: i64) -> Result<EpisodePoints> {
        check_frames(
            path,
            format::POINTS_FILE,
            episode,
            &self.episode_index,
            &self.frame_index,
        )?;
        Ok(EpisodePoints {
            episode_index: episode,
            point_px: self.point_px,
            confidence: self.confidence,
            filled: self.filled,
        })
    }
}

fn check_frames(
    path: &Path,
    what: &'static str,
    episode: i64,
    episodes: &[i64],
    frames: &[i64],
) -> Result<()> {
    for (i, (e, f)) in episodes.iter().zip(frames).enumerate() {
        if *e != episode || *f != i as i64 {
            return Err(Error::column(
                path,
                format::FRAME_INDEX,
                ColumnProblem::FramesOutOfOrder {
                    table: what,
                    episode,
                    frames: frames.len(),
                    row: i,
                    row_episode: *e,
                    row_frame: *f,
                },
            ));
        }
    }
    Ok(())
}

/// An opened annotations folder: `annotation.json` in memory, points and traces on demand.
#[derive(Debug, Clone)]
pub struct Annotations {
    dir: PathBuf,
    meta: AnnotationMeta,
}

impl Annotations {
    /// Opens `DATASET/annotations`.
    pub fn open(dataset_dir: &Path) -> Result<Self> {
        Self::open_dir(&dataset_dir.join(ANNOTATIONS_DIR))
    }

    /// Opens an annotations folder (the dataset's, or one shard's output).
    pub fn open_dir(annotations_dir: &Path) -> Result<Self> {
        let meta = AnnotationMeta::load(annotations_dir)?;
        for name in [POINTS_NAME, TRACES_NAME] {
            let path = annotations_dir.join(name);
            let record =
                meta.files
                    .iter()
                    .find(|f| f.name == name)
                    .ok_or_else(|| Error::Annotations {
                        path: annotations_dir.join(META_NAME),
                        problem: AnnotationsProblem::Unlisted { name },
                    })?;
            let bytes = std::fs::metadata(&path)
                .map_err(|e| Error::io("reading the size of", &path, e))?
                .len();
            if bytes != record.bytes {
                return Err(Error::Annotations {
                    path,
                    problem: AnnotationsProblem::Size {
                        bytes,
                        recorded: record.bytes,
                    },
                });
            }
        }
        Ok(Self {
            dir: annotations_dir.to_path_buf(),
            meta,
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `annotation.json`.
    pub fn meta(&self) -> &AnnotationMeta {
        &self.meta
    }

    /// Path of `points.parquet`.
    pub fn points_path(&self) -> PathBuf {
        self.dir.join(POINTS_NAME)
    }

    /// Path of `traces.parquet`.
    pub fn traces_path(&self) -> PathBuf {
        self.dir.join(TRACES_NAME)
    }

    /// The batches of the row groups that may hold `episode` (by column statistics).
    fn episode_batches(&self, path: &Path, episode: i64) -> Result<Vec<RecordBatch>> {
        let file = File::open(path).map_err(|e| Error::io("opening", path, e))?;
        let builder =
            ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| Error::parquet(path, e))?;
        let groups: Vec<usize> = builder
            .metadata()
            .row_groups()
            .iter()
            .enumerate()
            .filter(|(_, rg)| match rg.column(0).statistics() {
                Some(Statistics::Int64(s)) => match (s.min_opt(), s.max_opt()) {
                    (Some(lo), Some(hi)) => *lo <= episode && episode <= *hi,
                    _ => true,
                },
                _ => true,
            })
            .map(|(i, _)| i)
            .collect();
        let reader = builder
            .with_row_groups(groups)
            .build()
            .map_err(|e| Error::parquet(path, e))?;
        reader
            .map(|b| b.map_err(|e| Error::arrow(path, e)))
            .collect()
    }

    /// One episode's points (frame `i` at index `i`).
    pub fn points(&self, episode: i64) -> Result<EpisodePoints> {
        if self.meta.episode(episode).is_none() {
            return Err(Error::NoSuchEpisode { episode });
        }
        let path = self.points_path();
        let mut rows = PointRows::default();
        for batch in self.episode_batches(&path, episode)? {
            rows.append(&path, &batch, Some(episode))?;
        }
        rows.into_episode(&path, episode)
    }

    /// One episode's traces.
    pub fn traces(&self, episode: i64) -> Result<EpisodeTraces> {
        if self.meta.episode(episode).is_none() {
            return Err(Error::NoSuchEpisode { episode });
        }
        let path = self.traces_path();
        let k = self.meta.k;
        let mut out = EpisodeTraces {
            episode_index: episode,
            k,
            ..EpisodeTraces::default()
        };
        let mut frame_index = Vec::new();
        for batch in self.episode_batches(&path, episode)? {
            append_traces(&path, &batch, k, Some(episode), &mut out, &mut frame_index)?;
        }
        check_frames(
            &path,
            format::TRACES_FILE,
            episode,
            &vec![episode; frame_index.len()],
            &frame_index,
        )?;
        Ok(out)
    }
}

impl Annotations {
    /// Every annotated episode in order, streaming both files once:
    /// `(points, traces, quality)` per episode. For readers that need all of them (export,
    /// merge) without one file scan per episode.
    pub fn iter_episodes(&self) -> Result<EpisodeIter<'_>> {
        Ok(EpisodeIter {
            ann: self,
            next: 0,
            points: BatchStream::open(self.points_path())?,
            traces: BatchStream::open(self.traces_path())?,
        })
    }
}

/// Iterator of [`Annotations::iter_episodes`].
pub struct EpisodeIter<'a> {
    ann: &'a Annotations,
    next: usize,
    points: BatchStream,
    traces: BatchStream,
}

impl EpisodeIter<'_> {
    fn read(&mut self, quality: &EpisodeQuality) -> Result<(EpisodePoints, EpisodeTraces)> {
        let (episode, n) = (quality.episode_index, quality.frames.max(0) as usize);
        let mut rows = PointRows::default();
        for batch in self.points.take(n)? {
            rows.append(&self.points.path, &batch, None)?;
        }
        let points = rows.into_episode(&self.points.path, episode)?;
        let k = self.ann.meta.k;
        let mut traces = EpisodeTraces {
            episode_index: episode,
            k,
            ..EpisodeTraces::default()
        };
        let mut frame_index = Vec::new();
        let mut episodes = Vec::new();
        for batch in self.traces.take(n)? {
            episodes.extend(append_traces(
                &self.traces.path,
                &batch,
                k,
                None,
                &mut traces,
                &mut frame_index,
            )?);
        }
        check_frames(
            &self.traces.path,
            format::TRACES_FILE,
            episode,
            &episodes,
            &frame_index,
        )?;
        Ok((points, traces))
    }
}

impl Iterator for EpisodeIter<'_> {
    type Item = Result<(EpisodePoints, EpisodeTraces, EpisodeQuality)>;

    fn next(&mut self) -> Option<Self::Item> {
        let quality = self.ann.meta.episodes.get(self.next)?.clone();
        self.next += 1;
        Some(self.read(&quality).map(|(p, t)| (p, t, quality)))
    }
}

/// Sequential reading of a Parquet file in row counts of the caller's choosing.
struct BatchStream {
    path: PathBuf,
    reader: parquet::arrow::arrow_reader::ParquetRecordBatchReader,
    current: Option<RecordBatch>,
}

impl BatchStream {
    fn open(path: PathBuf) -> Result<Self> {
        let file = File::open(&path).map_err(|e| Error::io("opening", &path, e))?;
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .and_then(|b| b.build())
            .map_err(|e| Error::parquet(&path, e))?;
        Ok(Self {
            path,
            reader,
            current: None,
        })
    }

    /// The next `n` rows (as slices of the file's batches).
    fn take(&mut self, mut n: usize) -> Result<Vec<RecordBatch>> {
        let mut out = Vec::new();
        while n > 0 {
            let batch = match self.current.take() {
                Some(b) => b,
                None => match self.reader.next() {
                    Some(b) => b.map_err(|e| Error::arrow(&self.path, e))?,
                    None => {
                        return Err(Error::Annotations {
                            path: self.path.clone(),
                            problem: AnnotationsProblem::FewerRows,
                        });
                    }
                },
            };
            let rows = batch.num_rows();
            if rows <= n {
                n -= rows;
                out.push(batch);
            } else {
                out.push(batch.slice(0, n));
                self.current = Some(batch.slice(n, rows - n));
                n = 0;
            }
        }
        Ok(out)
    }
}

/// Appends a traces batch's rows (only `only_episode`'s if given) to `out`.
fn append_traces(
    path: &Path,
    batch: &RecordBatch,
    k: usize,
    only_episode: Option<i64>,
    out: &mut EpisodeTraces,
    frame_index: &mut Vec<i64>,
) -> Result<Vec<i64>> {
    check_schema(path, batch, &format::traces_schema(k))?;
    let ep = column::<Int64Array>(path, batch, format::EPISODE_INDEX)?;
    let frame = column::<Int64Array>(path, batch, format::FRAME_INDEX)?;
    let px = list_values::<Float32Type>(path, batch, format::TRACE_PX, 2 * k)?;
    let norm = list_values::<Float32Type>(path, batch, format::TRACE_NORM, 2 * k)?;
    let frames = list_values::<Int32Type>(path, batch, format::TRACE_FRAMES, k)?;
    let valid_list = column::<FixedSizeListArray>(path, batch, format::TRACE_VALID)?;
    let valid = valid_list
        .values()
        .as_boolean_opt()
        .ok_or_else(|| Error::column(path, format::TRACE_VALID, ColumnProblem::NotBooleans))?;
    let valid_offset = valid_list.offset() * k;
    let mut episodes = Vec::new();
    for row in 0..batch.num_rows() {
        if only_episode.is_some_and(|e| e != ep.value(row)) {
            continue;
        }
        episodes.push(ep.value(row));
        frame_index.push(frame.value(row));
        out.px
            .extend_from_slice(&px[2 * k * row..2 * k * (row + 1)]);
        out.norm
            .extend_from_slice(&norm[2 * k * row..2 * k * (row + 1)]);
        out.frames
            .extend_from_slice(&frames[k * row..k * (row + 1)]);
        out.valid
            .extend((0..k).map(|i| valid.value(valid_offset + k * row + i)));
    }
    Ok(episodes)
}

/// A problem `validate_annotations` found, naming the file (relative to the dataset), and
/// where it helps the episode, frame and column.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AnnotationProblem {
    /// The file, relative to the dataset.
    pub file: String,
    /// The episode, where the problem is in one.
    pub episode: Option<i64>,
    /// The frame, where the problem is in one.
    pub frame: Option<i64>,
    /// The column, where the problem is in one.
    pub column: Option<String>,
    /// What is wrong.
    pub message: String,
    /// The error the problem was found as, where it is one (annotations that cannot be
    /// opened): a caller can match it to add its own advice. Not serialised.
    #[serde(skip)]
    pub cause: Option<std::sync::Arc<Error>>,
}

/// Problems reported before the rest are summarised in one line.
const MAX_PROBLEMS: usize = 200;

struct Problems {
    list: Vec<AnnotationProblem>,
    dropped: usize,
}

impl Problems {
    fn push(
        &mut self,
        file: &str,
        episode: Option<i64>,
        frame: Option<i64>,
        column: Option<&str>,
        message: String,
    ) {
        if self.list.len() >= MAX_PROBLEMS {
            self.dropped += 1;
            return;
        }
        self.list.push(AnnotationProblem {
            file: file.to_string(),
            episode,
            frame,
            column: column.map(str::to_string),
            message,
            cause: None,
        });
    }
    /// A problem that is an error: `prefix` and the error's chain, the error its cause.
    fn push_error(&mut self, file: &str, prefix: &str, error: Error) {
        if self.list.len() >= MAX_PROBLEMS {
            self.dropped += 1;
            return;
        }
        self.list.push(AnnotationProblem {
            file: file.to_string(),
            episode: None,
            frame: None,
            column: None,
            message: format!("{prefix}{}", crate::error::chain(&error)),
            cause: Some(std::sync::Arc::new(error)),
        });
    }
}

/// Checks `DATASET/annotations` against the dataset: `annotation.json` readable and matching
/// the files, the annotated camera present, every frame of every episode covered exactly once
/// in `points.parquet` and `traces.parquet` (and no rows for frames that do not exist), trace
/// frames inside the episode and equal to `t + floor(k (T-1-t) / (K-1))`, masks consistent
/// with the points (`trace_valid` true exactly where the source frame has a point, coordinates
/// equal to that point, NaN where invalid, `trace_norm = trace_px / size`), points finite and
/// inside the image, confidences in [0, 1].
///
/// A dataset without an `annotations/` folder has no annotation problems. At most 200
/// problems are listed; a last entry counts the rest.
pub fn validate_annotations(reader: &DatasetReader) -> Vec<AnnotationProblem> {
    let mut problems = Problems {
        list: Vec::new(),
        dropped: 0,
    };
    let dir = reader.dir().join(ANNOTATIONS_DIR);
    if dir.is_dir() {
        check_annotations(reader, &dir, &mut problems);
    }
    if problems.dropped > 0 {
        problems.list.push(AnnotationProblem {
            file: ANNOTATIONS_DIR.to_string(),
            episode: None,
            frame: None,
            column: None,
            message: format!("{} more annotation problems not listed", problems.dropped),
            cause: None,
        });
    }
    problems.list
}

fn check_annotations(reader: &DatasetReader, dir: &Path, problems: &mut Problems) {
    let has_any = [POINTS_NAME, TRACES_NAME, META_NAME]
        .iter()
        .any(|n| dir.join(n).exists());
    if !has_any {
        return;
    }
    let ann = match Annotations::open_dir(dir) {
        Ok(ann) => ann,
        Err(e) => {
            problems.push_error(ANNOTATION_JSON, "annotations cannot be opened: ", e);
            return;
        }
    };
    let meta = ann.meta();
    let (w, h) = (meta.image_width, meta.image_height);
    match reader.meta().camera(&meta.camera) {
        None => problems.push(
            ANNOTATION_JSON,
            None,
            None,
            Some("camera"),
            format!("camera `{}` is not a camera of the dataset", meta.camera),
        ),
        Some(cam) if (cam.width, cam.height) != (w, h) => problems.push(
            ANNOTATION_JSON,
            None,
            None,
            Some("camera"),
            format!(
                "image size {w}x{h} differs from camera `{}`'s {}x{}",
                meta.camera, cam.width, cam.height
            ),
        ),
        Some(_) => {}
    }
    let lengths: HashMap<i64, i64> = reader
        .episodes()
        .iter()
        .map(|e| (e.episode_index, e.length))
        .collect();
    let annotated: HashMap<i64, &EpisodeQuality> =
        meta.episodes.iter().map(|q| (q.episode_index, q)).collect();
    for e in reader.episodes() {
        match annotated.get(&e.episode_index) {
            None => problems.push(
                ANNOTATION_JSON,
                Some(e.episode_index),
                None,
                None,
                "episode has no annotations".to_string(),
            ),
            Some(q) if q.frames != e.length => problems.push(
                ANNOTATION_JSON,
                Some(e.episode_index),
                None,
                None,
                format!(
                    "annotated {} frames, the episode has {}",
                    q.frames, e.length
                ),
            ),
            Some(_) => {}
        }
    }
    for q in &meta.episodes {
        if !lengths.contains_key(&q.episode_index) {
            problems.push(
                ANNOTATION_JSON,
                Some(q.episode_index),
                None,
                None,
                "annotated episode is not in the dataset".to_string(),
            );
        }
    }

    // Points: coverage and values; keep which frames have a point for the mask check.
    let mut known: HashMap<i64, Vec<Option<Option<[f32; 2]>>>> = lengths
        .iter()
        .filter(|(e, _)| annotated.contains_key(e))
        .map(|(e, len)| (*e, vec![None; (*len).max(0) as usize]))
        .collect();
    let points_file = format::POINTS_FILE;
    let path = ann.points_path();
    let mut read_points = || -> Result<()> {
        let file = File::open(&path).map_err(|e| Error::io("opening", &path, e))?;
        let batches = ParquetRecordBatchReaderBuilder::try_new(file)
            .and_then(|b| b.build())
            .map_err(|e| Error::parquet(&path, e))?;
        for batch in batches {
            let batch = batch.map_err(|e| Error::arrow(&path, e))?;
            let mut rows = PointRows::default();
            rows.append(&path, &batch, None)?;
            for i in 0..rows.episode_index.len() {
                let (e, f) = (rows.episode_index[i], rows.frame_index[i]);
                let Some(frames) = known.get_mut(&e) else {
                    problems.push(
                        points_file,
                        Some(e),
                        Some(f),
                        Some(format::EPISODE_INDEX),
                        "row for an episode that is not annotated or not in the dataset".into(),
                    );
                    continue;
                };
                let Some(slot) = usize::try_from(f).ok().and_then(|f| frames.get_mut(f)) else {
                    problems.push(
                        points_file,
                        Some(e),
                        Some(f),
                        Some(format::FRAME_INDEX),
                        format!("frame outside the episode (length {})", frames.len()),
                    );
                    continue;
                };
                if slot.is_some() {
                    problems.push(
                        points_file,
                        Some(e),
                        Some(f),
                        Some(format::FRAME_INDEX),
                        "frame annotated more than once".into(),
                    );
                    continue;
                }
                let point = rows.point_px[i];
                *slot = Some(point);
                if rows.camera[i] != meta.camera {
                    problems.push(
                        points_file,
                        Some(e),
                        Some(f),
                        Some(format::CAMERA),
                        format!(
                            "camera `{}`, annotation.json says `{}`",
                            rows.camera[i], meta.camera
                        ),
                    );
                }
                let c = rows.confidence[i];
                if !(0.0..=1.0).contains(&c) {
                    problems.push(
                        points_file,
                        Some(e),
                        Some(f),
                        Some(format::CONFIDENCE),
                        format!("confidence {c} is not in [0, 1]"),
                    );
                }
                match point {
                    Some([x, y]) => {
                        let inside = x.is_finite()
                            && y.is_finite()
                            && x >= -0.5
                            && y >= -0.5
                            && f64::from(x) < f64::from(w) - 0.5
                            && f64::from(y) < f64::from(h) - 0.5;
                        if !inside {
                            problems.push(
                                points_file,
                                Some(e),
                                Some(f),
                                Some(format::POINT_PX),
                                format!("point ({x}, {y}) is not a pixel of the {w}x{h} image"),
                            );
                        }
                    }
                    None if rows.filled[i] => problems.push(
                        points_file,
                        Some(e),
                        Some(f),
                        Some(format::FILLED),
                        "marked filled but has no point".into(),
                    ),
                    None => {}
                }
            }
        }
        Ok(())
    };
    if let Err(e) = read_points() {
        problems.push_error(points_file, "", e);
        return;
    }
    let mut sorted: Vec<_> = known.iter().collect();
    sorted.sort_by_key(|(e, _)| **e);
    for (e, frames) in &sorted {
        let missing: Vec<usize> = frames
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_none())
            .map(|(i, _)| i)
            .collect();
        if let Some(first) = missing.first() {
            problems.push(
                points_file,
                Some(**e),
                Some(*first as i64),
                None,
                format!("{} frames have no row (first: {first})", missing.len()),
            );
        }
    }

    // Traces: coverage, frames, masks and values.
    let k = meta.k;
    let traces_file = format::TRACES_FILE;
    let mut covered: HashMap<i64, Vec<bool>> = known
        .iter()
        .map(|(e, f)| (*e, vec![false; f.len()]))
        .collect();
    let path = ann.traces_path();
    let mut read_traces = || -> Result<()> {
        let file = File::open(&path).map_err(|e| Error::io("opening", &path, e))?;
        let batches = ParquetRecordBatchReaderBuilder::try_new(file)
            .and_then(|b| b.build())
            .map_err(|e| Error::parquet(&path, e))?;
        for batch in batches {
            let batch = batch.map_err(|e| Error::arrow(&path, e))?;
            let mut rows = EpisodeTraces {
                k,
                ..EpisodeTraces::default()
            };
            let mut frame_index = Vec::new();
            let episodes = append_traces(&path, &batch, k, None, &mut rows, &mut frame_index)?;
            for (row, (e, t)) in episodes.iter().zip(&frame_index).enumerate() {
                let (e, t) = (*e, *t);
                let (Some(points), Some(cover)) = (known.get(&e), covered.get_mut(&e)) else {
                    problems.push(
                        traces_file,
                        Some(e),
                        Some(t),
                        Some(format::EPISODE_INDEX),
                        "row for an episode that is not annotated or not in the dataset".into(),
                    );
                    continue;
                };
                let len = points.len();
                let Some(slot) = usize::try_from(t).ok().filter(|t| *t < len) else {
                    problems.push(
                        traces_file,
                        Some(e),
                        Some(t),
                        Some(format::FRAME_INDEX),
                        format!("step outside the episode (length {len})"),
                    );
                    continue;
                };
                if cover[slot] {
                    problems.push(
                        traces_file,
                        Some(e),
                        Some(t),
                        Some(format::FRAME_INDEX),
                        "step has more than one trace".into(),
                    );
                    continue;
                }
                cover[slot] = true;
                for i in 0..k {
                    let frame = rows.frames[row * k + i];
                    let expected =
                        slot + ((i as u128 * (len - 1 - slot) as u128) / (k as u128 - 1)) as usize;
                    if frame < 0 || frame as usize >= len {
                        problems.push(
                            traces_file,
                            Some(e),
                            Some(t),
                            Some(format::TRACE_FRAMES),
                            format!(
                                "point {i} refers to frame {frame}, past the episode (length {len})"
                            ),
                        );
                        continue;
                    }
                    if frame as usize != expected {
                        problems.push(
                            traces_file,
                            Some(e),
                            Some(t),
                            Some(format::TRACE_FRAMES),
                            format!("point {i} is frame {frame}, expected {expected}"),
                        );
                    }
                    let valid = rows.valid[row * k + i];
                    let (x, y) = (rows.px[2 * (row * k + i)], rows.px[2 * (row * k + i) + 1]);
                    let (nx, ny) = (
                        rows.norm[2 * (row * k + i)],
                        rows.norm[2 * (row * k + i) + 1],
                    );
                    let point = points[frame as usize].flatten();
                    match (valid, point) {
                        (true, Some([px, py])) => {
                            if x != px || y != py {
                                problems.push(traces_file, Some(e), Some(t), Some(format::TRACE_PX), format!("point {i} ({x}, {y}) differs from frame {frame}'s point ({px}, {py})"));
                            }
                            let close = |a: f32, b: f64| {
                                (f64::from(a) - b).abs() <= 1e-6 * b.abs().max(1.0)
                            };
                            if !close(nx, f64::from(x) / f64::from(w))
                                || !close(ny, f64::from(y) / f64::from(h))
                            {
                                problems.push(
                                    traces_file,
                                    Some(e),
                                    Some(t),
                                    Some(format::TRACE_NORM),
                                    format!("point {i} ({nx}, {ny}) is not trace_px / image size"),
                                );
                            }
                        }
                        (true, None) => problems.push(
                            traces_file,
                            Some(e),
                            Some(t),
                            Some(format::TRACE_VALID),
                            format!(
                                "point {i} marked valid but frame {frame} has no gripper pixel"
                            ),
                        ),
                        (false, Some(_)) => problems.push(
                            traces_file,
                            Some(e),
                            Some(t),
                            Some(format::TRACE_VALID),
                            format!(
                                "point {i} marked invalid but frame {frame} has a gripper pixel"
                            ),
                        ),
                        (false, None) => {
                            if !(x.is_nan() && y.is_nan() && nx.is_nan() && ny.is_nan()) {
                                problems.push(traces_file, Some(e), Some(t), Some(format::TRACE_PX), format!("invalid point {i} has coordinates ({x}, {y}) instead of NaN"));
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    };
    if let Err(e) = read_traces() {
        problems.push_error(traces_file, "", e);
        return;
    }
    let mut sorted: Vec<_> = covered.iter().collect();
    sorted.sort_by_key(|(e, _)| **e);
    for (e, cover) in sorted {
        let missing: Vec<usize> = cover
            .iter()
            .enumerate()
            .filter(|(_, c)| !**c)
            .map(|(i, _)| i)
            .collect();
        if let Some(first) = missing.first() {
            problems.push(
                traces_file,
                Some(*e),
                Some(*first as i64),
                None,
                format!("{} steps have no trace (first: {first})", missing.len()),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points(episode: i64, n: usize) -> EpisodePoints {
        EpisodePoints {
            episode_index: episode,
            point_px: (0..n)
                .map(|i| (i % 4 != 3).then_some([i as f32, 2.0 * i as f32]))
                .collect(),
            confidence: vec![0.75; n],
            filled: (0..n).map(|i| i == 1).collect(),
        }
    }

    fn traces(p: &EpisodePoints, k: usize) -> EpisodeTraces {
        let n = p.len();
        let mut t = EpisodeTraces {
            episode_index: p.episode_index,
            k,
            ..EpisodeTraces::default()
        };
        for s in 0..n {
            for i in 0..k {
                let f = s + i * (n - 1 - s) / (k - 1);
                t.frames.push(f as i32);
                match p.point_px[f] {
                    Some([x, y]) => {
                        t.px.extend([x, y]);
                        t.norm.extend([x / 320.0, y / 240.0]);
                        t.valid.push(true);
                    }
                    None => {
                        t.px.extend([f32::NAN; 2]);
                        t.norm.extend([f32::NAN; 2]);
                        t.valid.push(false);
                    }
                }
            }
        }
        t
    }

    fn quality(p: &EpisodePoints) -> EpisodeQuality {
        EpisodeQuality {
            episode_index: p.episode_index,
            frames: p.len() as i64,
            ..EpisodeQuality::default()
        }
    }

    #[test]
    fn write_then_read_episodes() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("annotations");
        let mut w = AnnotationsWriter::create(
            &out,
            AnnotationMeta::new("projection", 3, "third_view", 320, 240),
        )
        .unwrap();
        let (a, b) = (points(0, 10), points(2, 7));
        for p in [&a, &b] {
            w.write_episode(p, &traces(p, 3), quality(p)).unwrap();
        }
        // Out of order is refused.
        assert!(w.write_episode(&a, &traces(&a, 3), quality(&a)).is_err());
        let meta = w.finish().unwrap();
        assert_eq!(meta.files.len(), 2);
        assert_eq!(meta.files[0].rows, 17);
        let ann = Annotations::open_dir(&out).unwrap();
        assert_eq!(ann.points(2).unwrap(), b);
        let t = ann.traces(0).unwrap();
        let expected = traces(&a, 3);
        assert_eq!(t.frames, expected.frames);
        assert_eq!(t.valid, expected.valid);
        assert_eq!(t.step_px(0)[..2], [0.0, 0.0]);
        assert!(t.step_px(3)[0].is_nan());
        assert!(ann.points(1).is_err());
        // A file that no longer matches annotation.json is refused.
        std::fs::write(out.join(TRACES_NAME), b"truncated").unwrap();
        let err = Annotations::open_dir(&out).unwrap_err().to_string();
        assert!(err.contains("interrupted"), "{err}");
    }

    #[test]
    fn an_unfinished_writer_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("annotations");
        {
            let mut w = AnnotationsWriter::create(
                &out,
                AnnotationMeta::new("projection", 5, "third_view", 320, 240),
            )
            .unwrap();
            let p = points(0, 4);
            w.write_episode(&p, &traces(&p, 5), quality(&p)).unwrap();
        }
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0);
        assert!(Annotations::open_dir(&out).is_err());
    }

    #[test]
    fn episode_points_files_round_trip_with_metadata() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ep.parquet");
        let p = points(5, 9);
        write_episode_points(&path, "cam", "m", &p, &[("key".into(), "value".into())]).unwrap();
        let (back, camera, method, kv) = read_episode_points(&path).unwrap();
        assert_eq!(back, p);
        assert_eq!((camera.as_str(), method.as_str()), ("cam", "m"));
        assert_eq!(kv["key"], "value");
        std::fs::write(&path, b"PAR1 broken").unwrap();
        assert!(read_episode_points(&path).is_err());
    }
}
