//! A LeRobot v3.0 dataset, laid out, typed and described like the datasets
//! LeRobot writes (checked against a real v3.0 sample and loaded with the real `lerobot` in
//! the tests).
//!
//! ```text
//! OUT/meta/info.json                          codebase_version v3.0, features, splits, paths
//! OUT/meta/tasks.parquet                      task_index + the task label as pandas index
//! OUT/meta/episodes/chunk-000/file-000.parquet  per episode: tasks, length, row range, videos, stats
//! OUT/meta/stats.json                         per feature statistics (training episodes)
//! OUT/meta/tracekit.json                      LeRobot episode/task index -> dataset index, split
//! OUT/data/chunk-000/file-000.parquet         one row per step (images as `image` features)
//! OUT/videos/<key>/chunk-000/file-000.mp4     with a video encoder: one MP4 per camera and episode
//! ```
//!
//! Every LeRobot feature is described once, in [`features`]: its name, where its values come
//! from, dtype, shape and names; info.json, the Hugging Face metadata, the Parquet schema, the
//! rows and the statistics all follow from that table.
//!
//! LeRobot wants episodes and tasks numbered 0..N in file order, so both are renumbered
//! (train episodes first, then val, then unseen; `info.json` `splits` gives the ranges) and
//! `meta/tracekit.json` maps them back to the dataset. `timestamp` is `frame_index / fps`, as
//! in LeRobot's own datasets; the recording clock is kept in `observation.source_time_ns`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BooleanArray, Float32Array, Float64Array, Float64Builder, Int64Array, Int64Builder,
    ListArray, ListBuilder, RecordBatch, StringArray, StringBuilder,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Schema};
use rayon::prelude::*;
use serde_json::{Value, json};
use tracekit_schema::format::{self, ACTION_DIM, STATE_DIM};
use tracekit_schema::shards::SplitName;

use crate::error::{Error, ImageError, Result, create_parent, file_size};
use crate::plan::{EpisodeData, Plan};
use crate::shards::{StagedParquet, writer_properties};
use crate::stats::{Moments, PixelStats, StatsAccumulator};
use crate::video::VideoEncoder;

/// The LeRobot dataset format written (`info.json`'s `codebase_version`).
pub const CODEBASE_VERSION: &str = "v3.0";
/// The trace feature: `[K, 2]` pixels of the exported third-view image.
pub const VISUAL_TRACE: &str = "observation.visual_trace";
/// Which trace points are valid: `[K]` booleans.
pub const VISUAL_TRACE_MASK: &str = "observation.visual_trace_mask";
/// The recording clock of each step (the dataset's `time_ns`), since `timestamp` is
/// `frame_index / fps`.
pub const SOURCE_TIME_NS: &str = "observation.source_time_ns";
/// `robot_type` unless the options say otherwise (tracekit datasets do not record one).
pub const DEFAULT_ROBOT_TYPE: &str = "unknown";
const CHUNKS_SIZE: usize = 1000;
const VIDEO_FILES_SIZE_IN_MB: u64 = 500;
const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// The quantiles LeRobot records.
const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];
/// Frames decoded and encoded per call into the video encoder.
const VIDEO_BATCH: usize = 32;

/// What a LeRobot export writes besides the plan.
pub struct LerobotOptions {
    robot_type: String,
    video: Option<Box<dyn VideoEncoder>>,
}

impl Default for LerobotOptions {
    fn default() -> Self {
        LerobotOptions {
            robot_type: DEFAULT_ROBOT_TYPE.to_string(),
            video: None,
        }
    }
}

impl LerobotOptions {
    /// `robot_type` [`DEFAULT_ROBOT_TYPE`], images inside the Parquet rows.
    pub fn new() -> Self {
        Self::default()
    }

    /// `info.json`'s `robot_type`.
    pub fn robot_type(mut self, robot_type: impl Into<String>) -> Self {
        self.robot_type = robot_type.into();
        self
    }

    /// Store the cameras as MP4 videos encoded by `encoder` (LeRobot's default) instead of
    /// images inside the Parquet rows.
    pub fn video(mut self, encoder: Option<Box<dyn VideoEncoder>>) -> Self {
        self.video = encoder;
        self
    }
}

/// The kind of a feature's statistics.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Float,
    /// Exact integer statistics (indices, nanoseconds).
    Int,
    /// Per channel, values in [0, 1]: stats shaped [3, 1, 1], count = frames sampled.
    Image,
    /// [K, 2].
    Trace(usize),
}

/// Where a feature's values come from.
#[derive(Clone, Copy, PartialEq)]
enum Source {
    State,
    Action,
    /// The plan's camera of this index.
    Camera(usize),
    Trace,
    TraceMask,
    RecordingClock,
    Timestamp,
    FrameIndex,
    EpisodeIndex,
    Index,
    TaskIndex,
}

/// One LeRobot feature, described once.
struct Feature {
    name: String,
    source: Source,
    /// LeRobot's dtype: float32, int64, bool, image or video.
    dtype: &'static str,
    shape: Vec<usize>,
    names: Value,
}

impl Feature {
    fn new(name: &str, source: Source, dtype: &'static str, shape: &[usize], names: Value) -> Self {
        Feature {
            name: name.to_string(),
            source,
            dtype,
            shape: shape.to_vec(),
            names,
        }
    }

    fn kind(&self) -> Kind {
        match self.source {
            Source::Camera(_) => Kind::Image,
            Source::Trace => Kind::Trace(self.shape[0]),
            _ if self.dtype == "int64" => Kind::Int,
            _ => Kind::Float,
        }
    }

    fn components(&self) -> usize {
        match self.kind() {
            Kind::Image => 3,
            _ => self.shape.iter().product(),
        }
    }

    fn is_video(&self) -> bool {
        self.dtype == "video"
    }

    /// The Arrow type of its data column (none for videos).
    fn arrow_type(&self) -> DataType {
        match self.source {
            Source::State | Source::Action => list_of(DataType::Float32, self.shape[0]),
            Source::Camera(_) => format::image_struct(),
            Source::Trace => {
                let inner =
                    DataType::List(Arc::new(Field::new("element", DataType::Float32, true)));
                DataType::List(Arc::new(Field::new("element", inner, true)))
            }
            Source::TraceMask => list_of(DataType::Boolean, self.shape[0]),
            Source::Timestamp => DataType::Float32,
            _ => DataType::Int64,
        }
    }

    /// Its Hugging Face `datasets` description (the `huggingface` schema metadata).
    fn hf(&self) -> Value {
        match (self.dtype, self.shape.len()) {
            ("image", _) => json!({"_type": "Image"}),
            (dtype, 2) => json!({"shape": self.shape, "dtype": dtype, "_type": "Array2D"}),
            (dtype, _) if self.shape == [1] => json!({"dtype": dtype, "_type": "Value"}),
            (dtype, _) => {
                json!({"feature": {"dtype": dtype, "_type": "Value"}, "length": self.shape[0], "_type": "List"})
            }
        }
    }
}

/// The features of an export, in column order (LeRobot's default features last).
fn features(plan: &Plan, video: bool) -> Vec<Feature> {
    let meta = plan.meta();
    let none = Value::Null;
    let mut f = vec![
        Feature::new(
            format::STATE,
            Source::State,
            "float32",
            &[STATE_DIM],
            json!({ "motors": meta.state_names }),
        ),
        Feature::new(
            format::ACTION,
            Source::Action,
            "float32",
            &[ACTION_DIM],
            json!({ "motors": meta.action_names }),
        ),
    ];
    for (i, c) in plan.cameras().iter().enumerate() {
        let shape = [c.height as usize, c.width as usize, 3];
        let names = json!(["height", "width", "channel"]);
        f.push(Feature::new(
            &format::image_column(&c.name),
            Source::Camera(i),
            if video { "video" } else { "image" },
            &shape,
            names,
        ));
    }
    if plan.k() > 0 {
        f.push(Feature::new(
            VISUAL_TRACE,
            Source::Trace,
            "float32",
            &[plan.k(), 2],
            json!(["point", "xy"]),
        ));
        f.push(Feature::new(
            VISUAL_TRACE_MASK,
            Source::TraceMask,
            "bool",
            &[plan.k()],
            json!(["point"]),
        ));
    }
    f.push(Feature::new(
        SOURCE_TIME_NS,
        Source::RecordingClock,
        "int64",
        &[1],
        none.clone(),
    ));
    f.push(Feature::new(
        format::TIMESTAMP,
        Source::Timestamp,
        "float32",
        &[1],
        none.clone(),
    ));
    for (name, source) in [
        (format::FRAME_INDEX, Source::FrameIndex),
        (format::EPISODE_INDEX, Source::EpisodeIndex),
        (format::INDEX, Source::Index),
        (format::TASK_INDEX, Source::TaskIndex),
    ] {
        f.push(Feature::new(name, source, "int64", &[1], none.clone()));
    }
    f
}

/// LeRobot's frame sample for image statistics (`compute_stats.sample_indices`): about
/// `n^0.75` frames, at least 100 (or all when fewer), at most 10000, evenly spaced and rounded
/// half to even as numpy does.
pub fn sample_indices(n: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let min = 100.min(n);
    let count = min.max(((n as f64).powf(0.75) as usize).min(10_000));
    if count == 1 {
        return vec![0];
    }
    let step = (n - 1) as f64 / (count - 1) as f64;
    (0..count)
        .map(|i| {
            if i == count - 1 {
                n - 1
            } else {
                (i as f64 * step).round_ties_even() as usize
            }
        })
        .collect()
}

/// LeRobot's `auto_downsample_height_width`: images of 300 pixels or more on their longer
/// side keep every f-th row and column, f = longer side / 150 (rounded down).
pub fn downsample(rgb: &[u8], width: usize, height: usize) -> Vec<u8> {
    if width.max(height) < 300 {
        return rgb.to_vec();
    }
    let f = if width > height {
        width / 150
    } else {
        height / 150
    }
    .max(1);
    let mut out = Vec::with_capacity(3 * width.div_ceil(f) * height.div_ceil(f));
    for y in (0..height).step_by(f) {
        let row = &rgb[3 * y * width..3 * (y + 1) * width];
        for x in (0..width).step_by(f) {
            out.extend_from_slice(&row[3 * x..3 * x + 3]);
        }
    }
    out
}

/// One feature's values of one episode, ready for the statistics.
enum Values {
    /// Row-major, with an optional validity per value.
    Float(Vec<f32>, Option<Vec<bool>>),
    Int(Vec<i64>),
    /// Packed RGB8 of the sampled (downsampled) frames and how many frames.
    Pixels(Vec<u8>, u64),
    /// Nothing (a trace feature of an episode without traces).
    Empty,
}

/// The statistics of one feature over a scope (an episode, or the training episodes).
enum Acc {
    Float(StatsAccumulator),
    Int(Vec<i64>),
    Image(PixelStats, u64),
}

/// Accumulators of every feature for one scope.
struct FeatureSet {
    acc: Vec<Acc>,
}

impl FeatureSet {
    fn new(features: &[Feature]) -> Self {
        FeatureSet {
            acc: features
                .iter()
                .map(|f| match f.kind() {
                    Kind::Int => Acc::Int(Vec::new()),
                    Kind::Image => Acc::Image(PixelStats::default(), 0),
                    _ => Acc::Float(StatsAccumulator::new(f.components())),
                })
                .collect(),
        }
    }

    fn push(&mut self, values: &[Values]) {
        for (acc, v) in self.acc.iter_mut().zip(values) {
            match (acc, v) {
                (Acc::Float(a), Values::Float(x, None)) => a.push_rows(x, |_| true),
                (Acc::Float(a), Values::Float(x, Some(mask))) => a.push_rows(x, |i| mask[i]),
                (Acc::Int(a), Values::Int(x)) => a.extend_from_slice(x),
                (Acc::Image(a, frames), Values::Pixels(px, n)) => {
                    a.push_rgb8(px);
                    *frames += n;
                }
                _ => {}
            }
        }
    }

    /// Per feature: the moments and LeRobot's `count` (frames; sampled frames for images).
    fn finish(self) -> Vec<(Moments, u64)> {
        let qs: Vec<f64> = QUANTILES.iter().map(|q| q.1).collect();
        self.acc
            .into_iter()
            .map(|a| match a {
                Acc::Float(a) => {
                    let m = a.moments(&qs);
                    let count = m.count.iter().copied().max().unwrap_or(0);
                    (m, count)
                }
                Acc::Image(a, frames) => (a.moments(&qs), frames),
                Acc::Int(mut v) => {
                    let n = v.len() as u64;
                    (int_moments(&mut v, &qs), n)
                }
            })
            .collect()
    }
}

/// Statistics of integers without f32 rounding (nanosecond clocks do not fit f32): mean and
/// std from differences to the smallest value, numpy's linear quantiles; values are reported
/// as f64 (exact up to 2^53, within 256 ns for today's nanosecond clocks).
fn int_moments(v: &mut [i64], qs: &[f64]) -> Moments {
    let n = v.len();
    if n == 0 {
        return Moments {
            count: vec![0],
            mean: vec![f64::NAN],
            std: vec![f64::NAN],
            min: vec![f64::NAN],
            max: vec![f64::NAN],
            quantiles: vec![vec![f64::NAN]; qs.len()],
        };
    }
    v.sort_unstable();
    let base = v[0];
    let mean_rel = v.iter().map(|x| (x - base) as f64).sum::<f64>() / n as f64;
    let var = v
        .iter()
        .map(|x| ((x - base) as f64 - mean_rel).powi(2))
        .sum::<f64>()
        / n as f64;
    let q = |p: f64| {
        let pos = p * (n - 1) as f64;
        let lo = pos.floor() as usize;
        let hi = (lo + 1).min(n - 1);
        let frac = pos - lo as f64;
        v[lo] as f64 + frac * (v[hi] - v[lo]) as f64
    };
    Moments {
        count: vec![n as u64],
        mean: vec![base as f64 + mean_rel],
        std: vec![var.sqrt()],
        min: vec![v[0] as f64],
        max: vec![v[n - 1] as f64],
        quantiles: qs.iter().map(|p| vec![q(*p)]).collect(),
    }
}

/// Writes a LeRobot v3.0 dataset one episode at a time; [`LerobotWriter::finish`] writes the
/// metadata.
pub struct LerobotWriter {
    root: PathBuf,
    k: usize,
    /// Per camera: name, width, height (of the exported images).
    cameras: Vec<(String, u32, u32)>,
    fps: f64,
    robot_type: String,
    video: Option<Box<dyn VideoEncoder>>,
    bound: u64,
    schema: Arc<Schema>,
    props: parquet::file::properties::WriterProperties,
    features: Vec<Feature>,
    /// Dataset task index -> LeRobot task index (contiguous, in task-index order).
    task_map: BTreeMap<i64, i64>,
    task_labels: Vec<String>,
    writer: Option<StagedParquet>,
    file_index: usize,
    files: Vec<PathBuf>,
    video_bytes: u64,
    rows: i64,
    episodes: Vec<EpisodeRow>,
    train_stats: FeatureSet,
    split_ranges: BTreeMap<SplitName, (usize, usize)>,
}

struct EpisodeRow {
    episode_index: i64,
    source_episode: i64,
    split: SplitName,
    task: String,
    length: i64,
    chunk: i64,
    file: i64,
    from: i64,
    to: i64,
    stats: Vec<(Moments, u64)>,
}

fn data_file(index: usize) -> String {
    format!(
        "data/chunk-{:03}/file-{:03}.parquet",
        index / CHUNKS_SIZE,
        index % CHUNKS_SIZE
    )
}

/// `videos/<key>/chunk-XXX/file-YYY.mp4` of a file index.
fn video_file(key: &str, index: usize) -> String {
    format!(
        "videos/{key}/chunk-{:03}/file-{:03}.mp4",
        index / CHUNKS_SIZE,
        index % CHUNKS_SIZE
    )
}

/// What the per-camera work of an episode needs (shared between threads).
struct CameraJob<'a> {
    root: &'a Path,
    fps: f64,
    video: Option<&'a dyn VideoEncoder>,
    cameras: &'a [(String, u32, u32)],
}

/// The size of an encoded image from its header.
fn image_size(bytes: &[u8]) -> Result<(u32, u32), ImageError> {
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| ImageError::Decode(image::ImageError::IoError(e)))?;
    reader.into_dimensions().map_err(ImageError::Decode)
}

impl LerobotWriter {
    /// A dataset of `plan`'s episodes in the folder `root`, data files rolled at `bound` bytes.
    pub fn new(root: &Path, plan: &Plan, bound: u64, options: LerobotOptions) -> Result<Self> {
        let meta = plan.meta();
        let features = features(plan, options.video.is_some());
        let fields: Vec<Field> = features
            .iter()
            .filter(|f| !f.is_video())
            .map(|f| {
                Field::new(
                    &f.name,
                    f.arrow_type(),
                    matches!(f.source, Source::Camera(_)),
                )
            })
            .collect();
        let hf: serde_json::Map<String, Value> = features
            .iter()
            .filter(|f| !f.is_video())
            .map(|f| (f.name.clone(), f.hf()))
            .collect();
        let schema = Schema::new(fields).with_metadata(
            [(
                "huggingface".to_string(),
                json!({"info": {"features": hf}}).to_string(),
            )]
            .into_iter()
            .collect::<std::collections::HashMap<_, _>>(),
        );
        let tasks = plan.tasks();
        let image_columns: Vec<String> = if options.video.is_some() {
            Vec::new()
        } else {
            plan.cameras()
                .iter()
                .map(|c| format::image_column(&c.name))
                .collect()
        };
        Ok(LerobotWriter {
            root: root.to_path_buf(),
            k: plan.k(),
            cameras: plan
                .cameras()
                .iter()
                .map(|c| (c.name.clone(), c.width, c.height))
                .collect(),
            fps: meta.fps,
            robot_type: options.robot_type,
            video: options.video,
            bound,
            schema: Arc::new(schema),
            props: writer_properties(&image_columns),
            train_stats: FeatureSet::new(&features),
            features,
            task_map: tasks
                .iter()
                .enumerate()
                .map(|(i, t)| (t.task_index, i as i64))
                .collect(),
            task_labels: tasks.iter().map(|t| t.task.clone()).collect(),
            writer: None,
            file_index: 0,
            files: Vec::new(),
            video_bytes: 0,
            rows: 0,
            episodes: Vec::new(),
            split_ranges: BTreeMap::new(),
        })
    }

    /// `info.json`'s `features`.
    fn info_features(&self) -> Value {
        let mut m = serde_json::Map::new();
        for f in &self.features {
            let mut v = json!({"dtype": f.dtype, "shape": f.shape, "names": f.names});
            // Every camera's stream was opened when its first MP4 was written, so it resolves
            // here.
            let enc = match &self.video {
                Some(b) if f.is_video() => b.stream(f.shape[1] as u32, f.shape[0] as u32).ok(),
                _ => None,
            };
            if let Some(enc) = enc {
                // What LeRobot 0.7.1's get_video_info records: the stream, then the
                // encoder settings.
                v["info"] = json!({
                    "video.height": f.shape[0],
                    "video.width": f.shape[1],
                    "video.codec": enc.codec,
                    "video.pix_fmt": enc.pix_fmt,
                    "video.fps": self.fps_json(),
                    "video.channels": 3,
                    "has_audio": false,
                    "video.g": enc.gop,
                    "video.crf": enc.crf,
                    "video.preset": enc.preset,
                    "video.fast_decode": 0,
                    "video.video_backend": "pyav",
                    "video.extra_options": enc.extra_options,
                    "is_depth_map": false,
                    "video.encoder": enc.encoder,
                });
            }
            m.insert(f.name.clone(), v);
        }
        Value::Object(m)
    }

    fn fps_json(&self) -> Value {
        if self.fps.fract() == 0.0 {
            json!(self.fps as i64)
        } else {
            json!(self.fps)
        }
    }

    fn close(&mut self) -> Result<()> {
        if let Some(w) = self.writer.take() {
            self.files.push(w.close()?);
            self.file_index += 1;
        }
        Ok(())
    }

    /// One camera of one episode: checks that every frame has the camera's size, encodes the
    /// MP4 with a video encoder, and returns the downsampled pixels of LeRobot's statistics sample.
    fn camera_pass(
        job: &CameraJob<'_>,
        d: &EpisodeData,
        cam: usize,
        episode_index: i64,
    ) -> Result<(Vec<u8>, u64, u64)> {
        let (name, width, height) = &job.cameras[cam];
        let column = format::image_column(name);
        let (bytes, _) =
            tracekit_schema::image_columns(Path::new(&column), &column, d.images[cam].as_ref())?;
        let n = d.len();
        let (w, h) = (*width as usize, *height as usize);
        let image_error = |row: usize, source: ImageError| Error::Image {
            path: None,
            episode: d.episode_index,
            frame: row,
            camera: name.clone(),
            source: Box::new(source),
        };
        let check = |row: usize, size: (u32, u32)| -> Result<()> {
            if size != (*width, *height) {
                return Err(image_error(
                    row,
                    ImageError::Size {
                        found: size,
                        expected: (*width, *height),
                        changed: row > 0,
                    },
                ));
            }
            Ok(())
        };
        let decode = |row: usize| -> Result<Vec<u8>> {
            let img = image::load_from_memory(bytes.value(row))
                .map_err(|e| image_error(row, ImageError::Decode(e)))?
                .to_rgb8();
            check(row, img.dimensions())?;
            Ok(img.into_raw())
        };
        let sample = sample_indices(n);
        let mut pixels = Vec::new();
        let mut video_bytes = 0;
        match job.video {
            None => {
                (0..n).into_par_iter().try_for_each(|row| {
                    let size = image_size(bytes.value(row)).map_err(|e| image_error(row, e))?;
                    check(row, size)
                })?;
                let frames: Vec<Vec<u8>> = sample
                    .par_iter()
                    .map(|&row| decode(row).map(|rgb| downsample(&rgb, w, h)))
                    .collect::<Result<_>>()?;
                for f in frames {
                    pixels.extend_from_slice(&f);
                }
            }
            Some(encoder) => {
                let rel = video_file(&column, episode_index as usize);
                let path = job.root.join(&rel);
                create_parent(&path)?;
                let video = |action: &'static str| {
                    let path = path.clone();
                    move |source| Error::Video {
                        path,
                        action,
                        source,
                    }
                };
                let mut mp4 = encoder
                    .create(&path, job.fps, *width, *height)
                    .map_err(video("opening"))?;
                let mut next_sample = 0;
                for start in (0..n).step_by(VIDEO_BATCH) {
                    let rows: Vec<usize> = (start..(start + VIDEO_BATCH).min(n)).collect();
                    let frames: Vec<Vec<u8>> = rows
                        .par_iter()
                        .map(|&row| decode(row))
                        .collect::<Result<_>>()?;
                    for (row, rgb) in rows.iter().zip(&frames) {
                        while next_sample < sample.len() && sample[next_sample] == *row {
                            pixels.extend_from_slice(&downsample(rgb, w, h));
                            next_sample += 1;
                        }
                    }
                    mp4.push(&frames.concat(), frames.len())
                        .map_err(video("encoding"))?;
                }
                let written = mp4.finish().map_err(video("finishing"))?;
                if written != n {
                    return Err(Error::VideoFrames {
                        path,
                        written,
                        expected: n,
                    });
                }
                video_bytes = file_size(&path)?;
            }
        }
        Ok((pixels, sample.len() as u64, video_bytes))
    }

    /// Every feature's values of one episode (cameras in parallel, each with its MP4).
    fn episode_values(
        &self,
        d: &EpisodeData,
        episode_index: i64,
        task: i64,
    ) -> Result<(Vec<Values>, u64)> {
        let n = d.len();
        let job = CameraJob {
            root: &self.root,
            fps: self.fps,
            video: self.video.as_deref(),
            cameras: &self.cameras,
        };
        let cameras: Vec<(Vec<u8>, u64, u64)> = (0..self.cameras.len())
            .into_par_iter()
            .map(|c| Self::camera_pass(&job, d, c, episode_index))
            .collect::<Result<_>>()?;
        let video_bytes = cameras.iter().map(|c| c.2).sum();
        let mut cameras: Vec<Option<(Vec<u8>, u64)>> =
            cameras.into_iter().map(|(p, f, _)| Some((p, f))).collect();
        let values = self
            .features
            .iter()
            .map(|f| match f.source {
                Source::State => Values::Float(d.state.clone(), None),
                Source::Action => Values::Float(d.action.clone(), None),
                Source::Camera(c) => match cameras[c].take() {
                    Some((px, frames)) => Values::Pixels(px, frames),
                    None => Values::Empty,
                },
                Source::Trace => match &d.traces {
                    Some(t) => Values::Float(
                        t.px.clone(),
                        Some(
                            t.px.iter()
                                .enumerate()
                                .map(|(i, _)| t.valid[i / 2])
                                .collect(),
                        ),
                    ),
                    None => Values::Empty,
                },
                Source::TraceMask => match &d.traces {
                    Some(t) => Values::Float(
                        t.valid.iter().map(|b| f32::from(u8::from(*b))).collect(),
                        None,
                    ),
                    None => Values::Empty,
                },
                Source::RecordingClock => Values::Int(d.time_ns.clone()),
                Source::Timestamp => Values::Float(self.timestamps(n), None),
                Source::FrameIndex => Values::Int(d.frame_index.clone()),
                Source::EpisodeIndex => Values::Int(vec![episode_index; n]),
                Source::Index => Values::Int((self.rows..self.rows + n as i64).collect()),
                Source::TaskIndex => Values::Int(vec![task; n]),
            })
            .collect();
        Ok((values, video_bytes))
    }

    /// `frame_index / fps` (LeRobot's timestamps), as float32.
    fn timestamps(&self, n: usize) -> Vec<f32> {
        (0..n).map(|i| (i as f64 / self.fps) as f32).collect()
    }

    /// The data column of one feature for one episode.
    fn column(
        &self,
        f: &Feature,
        d: &EpisodeData,
        episode_index: i64,
        task: i64,
    ) -> Result<ArrayRef> {
        let n = d.len();
        let k = self.k;
        Ok(match f.source {
            Source::State => fixed_list(Float32Array::from(d.state.clone()), STATE_DIM),
            Source::Action => fixed_list(Float32Array::from(d.action.clone()), ACTION_DIM),
            Source::Camera(c) => d.images[c].clone(),
            Source::Trace | Source::TraceMask => {
                let Some(t) = &d.traces else {
                    return Err(Error::MissingTraces {
                        episode: d.episode_index,
                    });
                };
                if f.source == Source::TraceMask {
                    fixed_list(BooleanArray::from(t.valid.clone()), k)
                } else {
                    let inner = ListArray::new(
                        Arc::new(Field::new("element", DataType::Float32, true)),
                        OffsetBuffer::from_lengths(std::iter::repeat_n(2, n * k)),
                        Arc::new(Float32Array::from(t.px.clone())),
                        None,
                    );
                    Arc::new(ListArray::new(
                        Arc::new(Field::new(
                            "element",
                            arrow::array::Array::data_type(&inner).clone(),
                            true,
                        )),
                        OffsetBuffer::from_lengths(std::iter::repeat_n(k, n)),
                        Arc::new(inner),
                        None,
                    ))
                }
            }
            Source::RecordingClock => Arc::new(Int64Array::from(d.time_ns.clone())),
            Source::Timestamp => Arc::new(Float32Array::from(self.timestamps(n))),
            Source::FrameIndex => Arc::new(Int64Array::from(d.frame_index.clone())),
            Source::EpisodeIndex => Arc::new(Int64Array::from_value(episode_index, n)),
            Source::Index => Arc::new(Int64Array::from_iter_values(
                self.rows..self.rows + n as i64,
            )),
            Source::TaskIndex => Arc::new(Int64Array::from_value(task, n)),
        })
    }

    /// Appends one episode: its rows, its videos, its statistics.
    pub fn write(&mut self, d: &EpisodeData) -> Result<()> {
        let n = d.len();
        let episode_index = self.episodes.len() as i64;
        let task = *self
            .task_map
            .get(&d.task_index)
            .ok_or(Error::TaskNotExported {
                episode: d.episode_index,
                task: d.task_index,
            })?;
        let range = self
            .split_ranges
            .entry(d.split)
            .or_insert((self.episodes.len(), self.episodes.len()));
        range.1 = self.episodes.len() + 1;

        let (values, video_bytes) = self.episode_values(d, episode_index, task)?;
        self.video_bytes += video_bytes;
        let mut episode_stats = FeatureSet::new(&self.features);
        episode_stats.push(&values);
        if d.split == SplitName::Train {
            self.train_stats.push(&values);
        }

        let approx = if self.video.is_some() {
            n * 64
        } else {
            d.approx_bytes()
        };
        if let Some(w) = &self.writer
            && self.rows > 0
            && (w.size() + approx) as u64 > self.bound
        {
            self.close()?;
        }
        let columns: Vec<ArrayRef> = self
            .features
            .iter()
            .filter(|f| !f.is_video())
            .map(|f| self.column(f, d, episode_index, task))
            .collect::<Result<_>>()?;
        let batch =
            RecordBatch::try_new(self.schema.clone(), columns).map_err(|source| Error::Rows {
                episode: d.episode_index,
                source,
            })?;
        let w = match &mut self.writer {
            Some(w) => w,
            None => self.writer.insert(StagedParquet::create(
                self.root.join(data_file(self.file_index)),
                self.schema.clone(),
                self.props.clone(),
            )?),
        };
        w.write(&batch)?;
        self.episodes.push(EpisodeRow {
            episode_index,
            source_episode: d.episode_index,
            split: d.split,
            task: self.task_labels[task as usize].clone(),
            length: n as i64,
            chunk: (self.file_index / CHUNKS_SIZE) as i64,
            file: (self.file_index % CHUNKS_SIZE) as i64,
            from: self.rows,
            to: self.rows + n as i64,
            stats: episode_stats.finish(),
        });
        self.rows += n as i64;
        Ok(())
    }

    /// Shapes a per-component vector as LeRobot does for the feature.
    fn shaped(kind: Kind, v: &[f64]) -> Value {
        match kind {
            Kind::Image => Value::Array(v.iter().map(|x| json!([[num(*x)]])).collect()),
            Kind::Trace(k) => Value::Array(
                (0..k)
                    .map(|i| json!([num(v[2 * i]), num(v[2 * i + 1])]))
                    .collect(),
            ),
            Kind::Int => Value::Array(v.iter().map(|x| json!(*x as i64)).collect()),
            Kind::Float => Value::Array(v.iter().map(|x| num(*x)).collect()),
        }
    }

    fn stats_json(&self, moments: &[(Moments, u64)]) -> Value {
        let mut out = serde_json::Map::new();
        for (f, (m, count)) in self.features.iter().zip(moments) {
            let kind = f.kind();
            let mut s = serde_json::Map::new();
            s.insert("min".into(), Self::shaped(kind, &m.min));
            s.insert("max".into(), Self::shaped(kind, &m.max));
            let float_kind = if kind == Kind::Int { Kind::Float } else { kind };
            s.insert("mean".into(), Self::shaped(float_kind, &m.mean));
            s.insert("std".into(), Self::shaped(float_kind, &m.std));
            s.insert("count".into(), json!([count]));
            for ((name, _), q) in QUANTILES.iter().zip(&m.quantiles) {
                s.insert((*name).into(), Self::shaped(float_kind, q));
            }
            out.insert(f.name.clone(), Value::Object(s));
        }
        Value::Object(out)
    }

    /// Writes the metadata; returns the number of files and their bytes (data and videos).
    pub fn finish(mut self) -> Result<(usize, u64)> {
        self.close()?;
        let meta = self.root.join("meta");
        std::fs::create_dir_all(meta.join("episodes/chunk-000")).map_err(|source| Error::Io {
            path: meta.clone(),
            action: "creating",
            source,
        })?;
        self.write_tasks(&meta.join("tasks.parquet"))?;
        self.write_episodes(&meta.join("episodes/chunk-000/file-000.parquet"))?;
        let train = std::mem::replace(&mut self.train_stats, FeatureSet { acc: Vec::new() });
        let stats = self.stats_json(&train.finish());
        write_json(&meta.join("stats.json"), &stats)?;
        let splits: serde_json::Map<String, Value> = self
            .split_ranges
            .iter()
            .map(|(s, (a, b))| (s.as_str().to_string(), json!(format!("{a}:{b}"))))
            .collect();
        let info = json!({
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": self.episodes.len(),
            "total_frames": self.rows,
            "total_tasks": self.task_labels.len(),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": self.bound.div_ceil(1_000_000),
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": self.fps_json(),
            "splits": splits,
            "data_path": DATA_PATH,
            "video_path": if self.video.is_some() { json!(VIDEO_PATH) } else { Value::Null },
            "features": self.info_features(),
        });
        write_json(&meta.join("info.json"), &info)?;
        let mapping = json!({
            "episodes": self.episodes.iter().map(|e| json!({"episode_index": e.episode_index, "dataset_episode_index": e.source_episode, "split": e.split})).collect::<Vec<_>>(),
            "tasks": self.task_map.iter().map(|(src, dst)| json!({"task_index": dst, "dataset_task_index": src})).collect::<Vec<_>>(),
        });
        write_json(&meta.join("tracekit.json"), &mapping)?;
        let mut bytes = self.video_bytes;
        for f in &self.files {
            bytes += file_size(f)?;
        }
        let videos = if self.video.is_some() {
            self.episodes.len() * self.cameras.len()
        } else {
            0
        };
        Ok((self.files.len() + videos, bytes))
    }

    fn write_tasks(&self, path: &Path) -> Result<()> {
        let pandas = json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "creator": {"library": "tracekit", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.3.3"
        });
        let schema = Arc::new(
            Schema::new(vec![
                Field::new("task_index", DataType::Int64, true),
                Field::new("__index_level_0__", DataType::Utf8, true),
            ])
            .with_metadata(
                [("pandas".to_string(), pandas.to_string())]
                    .into_iter()
                    .collect::<std::collections::HashMap<_, _>>(),
            ),
        );
        let batch = RecordBatch::try_new(
            schema,
            vec![
                Arc::new(Int64Array::from_iter_values(
                    0..self.task_labels.len() as i64,
                )),
                Arc::new(StringArray::from_iter_values(self.task_labels.iter())),
            ],
        )
        .map_err(|source| Error::Table {
            path: path.to_path_buf(),
            source,
        })?;
        tracekit_schema::write_batch(path, &batch)?;
        Ok(())
    }

    fn write_episodes(&self, path: &Path) -> Result<()> {
        let mut fields = vec![
            Field::new("episode_index", DataType::Int64, true),
            Field::new(
                "tasks",
                DataType::List(Arc::new(Field::new("element", DataType::Utf8, true))),
                true,
            ),
            Field::new("length", DataType::Int64, true),
            Field::new("data/chunk_index", DataType::Int64, true),
            Field::new("data/file_index", DataType::Int64, true),
            Field::new("dataset_from_index", DataType::Int64, true),
            Field::new("dataset_to_index", DataType::Int64, true),
        ];
        let n = self.episodes.len();
        let int = |f: &dyn Fn(&EpisodeRow) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from_iter_values(self.episodes.iter().map(f)))
        };
        let mut tasks = ListBuilder::new(StringBuilder::new()).with_field(Arc::new(Field::new(
            "element",
            DataType::Utf8,
            true,
        )));
        for e in &self.episodes {
            tasks.values().append_value(&e.task);
            tasks.append(true);
        }
        let mut columns: Vec<ArrayRef> = vec![
            int(&|e| e.episode_index),
            Arc::new(tasks.finish()),
            int(&|e| e.length),
            int(&|e| e.chunk),
            int(&|e| e.file),
            int(&|e| e.from),
            int(&|e| e.to),
        ];
        // One MP4 per camera and episode: file index = episode index, from time 0.
        for f in self.features.iter().filter(|f| f.is_video()) {
            for (column, dt) in [
                ("chunk_index", DataType::Int64),
                ("file_index", DataType::Int64),
                ("from_timestamp", DataType::Float64),
                ("to_timestamp", DataType::Float64),
            ] {
                fields.push(Field::new(format!("videos/{}/{column}", f.name), dt, true));
            }
            columns.push(int(&|e| e.episode_index / CHUNKS_SIZE as i64));
            columns.push(int(&|e| e.episode_index % CHUNKS_SIZE as i64));
            columns.push(Arc::new(Float64Array::from_value(0.0, n)));
            columns.push(Arc::new(Float64Array::from_iter_values(
                self.episodes.iter().map(|e| e.length as f64 / self.fps),
            )));
        }
        let stat_names = [
            "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
        ];
        for (fi, f) in self.features.iter().enumerate() {
            let kind = f.kind();
            for stat in stat_names {
                let int_valued =
                    stat == "count" || (kind == Kind::Int && (stat == "min" || stat == "max"));
                let depth = match kind {
                    Kind::Image if stat != "count" => 3,
                    Kind::Trace(_) if stat != "count" => 2,
                    _ => 1,
                };
                let leaf = if int_valued {
                    DataType::Int64
                } else {
                    DataType::Float64
                };
                let mut dt = leaf.clone();
                for _ in 0..depth {
                    dt = DataType::List(Arc::new(Field::new("element", dt, true)));
                }
                fields.push(Field::new(format!("stats/{}/{stat}", f.name), dt, true));
                let values: Vec<Vec<f64>> = self
                    .episodes
                    .iter()
                    .map(|e| {
                        let (m, count) = &e.stats[fi];
                        match stat {
                            "min" => m.min.clone(),
                            "max" => m.max.clone(),
                            "mean" => m.mean.clone(),
                            "std" => m.std.clone(),
                            "count" => vec![*count as f64],
                            q => {
                                let i = QUANTILES.iter().position(|(n, _)| *n == q).unwrap_or(0);
                                m.quantiles[i].clone()
                            }
                        }
                    })
                    .collect();
                columns.push(nested_list(&values, depth, int_valued, kind));
            }
        }
        fields.push(Field::new(
            "meta/episodes/chunk_index",
            DataType::Int64,
            true,
        ));
        fields.push(Field::new(
            "meta/episodes/file_index",
            DataType::Int64,
            true,
        ));
        columns.push(Arc::new(Int64Array::from_value(0, n)));
        columns.push(Arc::new(Int64Array::from_value(0, n)));
        let batch =
            RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).map_err(|source| {
                Error::Table {
                    path: path.to_path_buf(),
                    source,
                }
            })?;
        tracekit_schema::write_batch(path, &batch)?;
        Ok(())
    }
}

/// `FixedSizeList<element, width>` as pyarrow writes it (nullable `element` items).
fn fixed_list<T: arrow::array::Array + 'static>(values: T, width: usize) -> ArrayRef {
    let dt = arrow::array::Array::data_type(&values).clone();
    Arc::new(arrow::array::FixedSizeListArray::new(
        Arc::new(Field::new("element", dt, true)),
        width as i32,
        Arc::new(values),
        None,
    ))
}

fn list_of(dt: DataType, n: usize) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("element", dt, true)), n as i32)
}

/// A JSON number, `null` for NaN (no valid values).
fn num(x: f64) -> Value {
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

/// One row per episode: the per-component values shaped as LeRobot stores them
/// (flat, [K][2], or [3][1][1]).
fn nested_list(rows: &[Vec<f64>], depth: usize, int_valued: bool, kind: Kind) -> ArrayRef {
    let field = |dt: DataType| Arc::new(Field::new("element", dt, true));
    match (depth, int_valued) {
        (1, true) => {
            let mut b = ListBuilder::new(Int64Builder::new()).with_field(field(DataType::Int64));
            for r in rows {
                for v in r {
                    b.values().append_value(*v as i64);
                }
                b.append(true);
            }
            Arc::new(b.finish())
        }
        (1, false) => {
            let mut b =
                ListBuilder::new(Float64Builder::new()).with_field(field(DataType::Float64));
            for r in rows {
                for v in r {
                    b.values().append_value(*v);
                }
                b.append(true);
            }
            Arc::new(b.finish())
        }
        (2, _) => {
            let inner_field = field(DataType::Float64);
            let mut b = ListBuilder::new(
                ListBuilder::new(Float64Builder::new()).with_field(inner_field.clone()),
            )
            .with_field(field(DataType::List(inner_field)));
            let k = if let Kind::Trace(k) = kind { k } else { 1 };
            for r in rows {
                for i in 0..k {
                    b.values().values().append_value(r[2 * i]);
                    b.values().values().append_value(r[2 * i + 1]);
                    b.values().append(true);
                }
                b.append(true);
            }
            Arc::new(b.finish())
        }
        _ => {
            let f1 = field(DataType::Float64);
            let f2 = field(DataType::List(f1.clone()));
            let mut b = ListBuilder::new(
                ListBuilder::new(ListBuilder::new(Float64Builder::new()).with_field(f1))
                    .with_field(f2.clone()),
            )
            .with_field(field(DataType::List(f2)));
            for r in rows {
                for v in r {
                    b.values().values().values().append_value(*v);
                    b.values().values().append(true);
                    b.values().append(true);
                }
                b.append(true);
            }
            Arc::new(b.finish())
        }
    }
}

fn write_json(path: &Path, value: &Value) -> Result<()> {
    Ok(tracekit_schema::fsio::save_json(path, value)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_sample_follows_lerobot() {
        // (n, count, sum, first six, last two) from numpy with LeRobot's sample_indices.
        type Case = (usize, usize, usize, &'static [usize], [usize; 2]);
        let cases: [Case; 6] = [
            (2, 2, 1, &[0, 1], [0, 1]),
            (7, 7, 21, &[0, 1, 2, 3, 4, 5], [5, 6]),
            (150, 100, 7450, &[0, 2, 3, 5, 6, 8], [147, 149]),
            (297, 100, 14800, &[0, 3, 6, 9, 12, 15], [293, 296]),
            (1000, 177, 88412, &[0, 6, 11, 17, 23, 28], [993, 999]),
            (
                20001,
                1681,
                16810000,
                &[0, 12, 24, 36, 48, 60],
                [19988, 20000],
            ),
        ];
        for (n, count, sum, first, last) in cases {
            let s = sample_indices(n);
            assert_eq!(s.len(), count, "n = {n}");
            assert_eq!(s.iter().sum::<usize>(), sum, "n = {n}");
            assert_eq!(&s[..first.len()], first, "n = {n}");
            assert_eq!([s[count - 2], s[count - 1]], last, "n = {n}");
        }
        assert_eq!(sample_indices(1), vec![0]);
        assert!(sample_indices(0).is_empty());
    }

    #[test]
    fn downsampling_follows_lerobot() {
        // Below 300 pixels: unchanged.
        let small = vec![7u8; 3 * 160 * 120];
        assert_eq!(downsample(&small, 160, 120), small);
        // 640x480: every 4th row and column (640 / 150 = 4) -> 160x120.
        let mut big = vec![0u8; 3 * 640 * 480];
        for y in 0..480 {
            for x in 0..640 {
                big[3 * (y * 640 + x)] = (x % 4 + y % 4) as u8;
            }
        }
        let d = downsample(&big, 640, 480);
        assert_eq!(d.len(), 3 * 160 * 120);
        assert!(d.chunks(3).all(|p| p[0] == 0));
    }

    #[test]
    fn integer_statistics_are_exact() {
        let mut v = vec![
            1_760_000_000_000_000_003i64,
            1_760_000_000_000_000_001,
            1_760_000_000_000_000_002,
        ];
        let m = int_moments(&mut v, &[0.5]);
        // f64 holds nanosecond clocks to 256 ns; the spread is computed from differences.
        assert_eq!(m.min[0], 1_760_000_000_000_000_001i64 as f64);
        assert_eq!(m.count, vec![3]);
        assert!((m.std[0] - (2.0f64 / 3.0).sqrt()).abs() < 1e-9);
        assert_eq!(m.quantiles[0][0], 1_760_000_000_000_000_002i64 as f64);
    }
}
