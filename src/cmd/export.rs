//! `tracekit export`: training shards (tracekit shards, LeRobot v3.0, MolmoAct traces).
//!
//! The export reads `splits.json`, then streams the dataset one episode at a time: step
//! columns, the episode's traces from `annotations/traces.parquet`, optional centre crop and
//! resize (images decoded, cropped, resized and re-encoded once, trace pixels transformed the
//! same way), then the episode goes whole into the current shard of its split. Everything is
//! written into a hidden folder beside the output and renamed into place at the end, so an
//! interrupted export leaves no partial output.

mod lerobot;
mod video;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use arrow::array::{
    Array, ArrayRef, AsArray, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array,
    Float64Array, Int32Array, Int64Array, RecordBatch,
};
use arrow::datatypes::{DataType, Field, Float64Type, Int64Type, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;
use rayon::prelude::*;
use tracekit_schema::annotations::{Annotations, EpisodeTraces};
use tracekit_schema::format::{self, ACTION_DIM, STATE_DIM};
use tracekit_schema::shards::{
    MANIFEST_JSON, Manifest, ManifestTask, SHARDS_FORMAT, SHARDS_VERSION, STATS_JSON, ShardCamera,
    ShardEpisode, ShardRecord, SplitName, Splits, Stats, StatsAccumulator, crop_resize, shard_file,
    shard_schema,
};
use tracekit_schema::write::image_array;
use tracekit_schema::{CameraRole, DatasetReader};

/// Shard size bound unless `--shard-size` says otherwise.
const DEFAULT_SHARD_SIZE: &str = "256MB";
/// A row group is closed at an episode boundary once it holds this many bytes.
const ROW_GROUP_BYTES: usize = 32 * 1024 * 1024;
/// MolmoAct's trace coordinates are integers in [0, MOLMOACT_BINS).
pub const MOLMOACT_BINS: u32 = 256;
/// Image size of a MolmoAct export without `--resize`.
const MOLMOACT_DEFAULT_SIZE: u32 = 256;
/// The MolmoAct trace column.
pub const TRACE_MOLMOACT: &str = "trace_molmoact";

/// Output layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FormatArg {
    /// Parquet shards per split with manifest.json and stats.json (what `tracekit train` reads).
    Shards,
    /// A LeRobot v3.0 dataset (meta/, data/chunk-000/...), traces as `observation.visual_trace`.
    Lerobot,
    /// Shards plus `trace_molmoact`: integer trace points in [0, 256) on the resized image.
    Molmoact,
}

/// Arguments of `tracekit export`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory (with splits.json from `tracekit split` and annotations/).
    pub dataset: PathBuf,
    /// The output folder (must not exist unless --overwrite).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = FormatArg::Shards)]
    pub format: FormatArg,
    /// Upper bound of a shard file's size, e.g. 256MB, 1GB, 500000 (bytes); whole episodes
    /// only, so one episode larger than the bound makes a shard of its own.
    #[arg(long, value_name = "SIZE", default_value = DEFAULT_SHARD_SIZE)]
    pub shard_size: String,
    /// Centre-crop every image to a square and resize it to SIZE x SIZE (traces follow).
    #[arg(long, value_name = "SIZE")]
    pub resize: Option<u32>,
    /// Export without traces (for datasets that are not annotated).
    #[arg(long)]
    pub no_traces: bool,
    /// Replace an existing output folder.
    #[arg(long)]
    pub overwrite: bool,
    /// Only these splits (comma-separated: train,val,unseen).
    #[arg(long, value_name = "SPLITS", value_delimiter = ',')]
    pub splits: Option<Vec<String>>,
    /// `--format lerobot`: info.json's `robot_type` (tracekit datasets do not record one).
    #[arg(long, value_name = "NAME", default_value = lerobot::DEFAULT_ROBOT_TYPE)]
    pub robot_type: String,
    /// `--format lerobot`: store the cameras as MP4 videos (LeRobot's default) instead of
    /// images inside the Parquet rows.
    #[arg(long)]
    pub video: bool,
    /// The video codec of `--video`: av1 (SVT-AV1, LeRobot's default) or h264.
    #[arg(long, value_enum, default_value_t = video::VideoCodec::Av1, requires = "video")]
    pub video_codec: video::VideoCodec,
    /// The constant rate factor of `--video` (lower is better and larger; LeRobot's default 30).
    #[arg(long, value_name = "CRF", default_value_t = video::DEFAULT_CRF, requires = "video")]
    pub crf: u32,
    /// The pixel format of `--video`: auto (yuv444p for cameras smaller than 640x480, where
    /// yuv420p's half-resolution chroma keeps the PSNR under 35 dB; yuv420p from there on),
    /// yuv420p (LeRobot's default) or yuv444p.
    #[arg(long, value_enum, default_value_t = video::PixFmtArg::Auto, requires = "video")]
    pub pix_fmt: video::PixFmtArg,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Parses `256MB`, `1GB`, `64KiB`, `1000` (bytes).
pub fn parse_size(text: &str) -> anyhow::Result<u64> {
    let t = text.trim();
    let digits = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(digits);
    let value: f64 = num
        .parse()
        .with_context(|| format!("--shard-size {text:?}: not a size like 256MB"))?;
    let scale = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kb" => 1e3,
        "kib" => 1024.0,
        "m" | "mb" => 1e6,
        "mib" => 1024.0 * 1024.0,
        "g" | "gb" => 1e9,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        other => bail!("--shard-size {text:?}: unknown unit {other:?} (use B, KB, MB, GB)"),
    };
    let bytes = value * scale;
    if bytes.is_nan() || bytes < 1.0 {
        bail!("--shard-size {text:?}: must be at least one byte");
    }
    Ok(bytes as u64)
}

/// What the export writes, settled before the first episode is read.
pub struct Plan {
    pub reader: DatasetReader,
    pub splits: Splits,
    pub annotations: Option<Annotations>,
    pub k: usize,
    pub trace_camera: Option<String>,
    pub cameras: Vec<ShardCamera>,
    /// Per camera: the centre crop `[x0, y0, side, side]` and the output size.
    pub resize: Option<u32>,
    /// Episodes in export order (train, val, unseen; by index within a split).
    pub episodes: Vec<(SplitName, i64)>,
}

impl Plan {
    pub fn new(
        dataset: &Path,
        resize: Option<u32>,
        no_traces: bool,
        only: Option<&[String]>,
    ) -> anyhow::Result<Plan> {
        let reader = DatasetReader::open(dataset)
            .with_context(|| format!("opening dataset {}", dataset.display()))?;
        let splits_path = dataset.join(format::SPLITS_JSON);
        if !splits_path.exists() {
            bail!(
                "{}: missing; run `tracekit split {}` first",
                splits_path.display(),
                dataset.display()
            );
        }
        let splits =
            Splits::load(dataset).with_context(|| format!("reading {}", splits_path.display()))?;
        let wanted: Vec<SplitName> = match only {
            None => SplitName::ALL.to_vec(),
            Some(names) => names
                .iter()
                .map(|n| {
                    SplitName::ALL
                        .into_iter()
                        .find(|s| s.as_str() == n.trim())
                        .with_context(|| {
                            format!("--splits: unknown split {n:?} (train, val, unseen)")
                        })
                })
                .collect::<anyhow::Result<_>>()?,
        };
        let mut episodes = Vec::new();
        for split in SplitName::ALL {
            if !wanted.contains(&split) {
                continue;
            }
            for &e in splits.episodes(split) {
                let record = reader.episode(e).with_context(|| {
                    format!(
                        "{}: lists episode {e}, which the dataset does not have (re-run `tracekit split`)",
                        splits_path.display()
                    )
                })?;
                let expected = if split == SplitName::Unseen {
                    splits.is_unseen(record.task_index)
                } else {
                    splits
                        .seen_tasks
                        .iter()
                        .any(|t| t.task_index == record.task_index)
                };
                if !expected || !record.success {
                    bail!(
                        "{}: episode {e} (task {}) does not match the dataset any more; re-run `tracekit split`",
                        splits_path.display(),
                        record.task_index
                    );
                }
                episodes.push((split, e));
            }
        }
        if episodes.is_empty() {
            bail!("{}: no episodes to export", splits_path.display());
        }

        let meta = reader.meta();
        let (annotations, k, trace_camera) = if no_traces {
            (None, 0, None)
        } else {
            let ann_dir = dataset.join(format::ANNOTATIONS_DIR);
            if !ann_dir
                .join(tracekit_schema::annotations::META_NAME)
                .exists()
            {
                bail!(
                    "{}: the dataset has no annotations; run `tracekit annotate {}` first, or export with --no-traces",
                    ann_dir.display(),
                    dataset.display()
                );
            }
            let ann = Annotations::open(dataset)
                .with_context(|| format!("opening {}", ann_dir.display()))?;
            let am = ann.meta();
            let camera = meta.camera(&am.camera).with_context(|| {
                format!(
                    "{}: traces refer to camera {:?}, which dataset.json does not have",
                    ann_dir.display(),
                    am.camera
                )
            })?;
            if (camera.width, camera.height) != (am.image_width, am.image_height) {
                bail!(
                    "{}: traces are for {}x{} images but camera {:?} is {}x{}",
                    ann_dir.display(),
                    am.image_width,
                    am.image_height,
                    camera.name,
                    camera.width,
                    camera.height
                );
            }
            for (_, e) in &episodes {
                if am.episode(*e).is_none() {
                    bail!(
                        "{}: episode {e} has no traces; re-run `tracekit annotate`",
                        ann_dir.display()
                    );
                }
            }
            let (k, name) = (am.k, am.camera.clone());
            (Some(ann), k, Some(name))
        };
        if resize == Some(0) {
            bail!("--resize must be at least 1");
        }
        let cameras = meta
            .cameras
            .iter()
            .map(|c| {
                let role = match c.role {
                    CameraRole::ThirdView => "third_view",
                    CameraRole::Wrist => "wrist",
                    CameraRole::Other => "other",
                };
                let (width, height, crop) = match resize {
                    Some(size) => {
                        let side = c.width.min(c.height);
                        (
                            size,
                            size,
                            Some([(c.width - side) / 2, (c.height - side) / 2, side, side]),
                        )
                    }
                    None => (c.width, c.height, None),
                };
                ShardCamera {
                    name: c.name.clone(),
                    role: role.to_string(),
                    width,
                    height,
                    encoding: if resize.is_some() && c.encoding != "png" {
                        "jpeg".to_string()
                    } else {
                        c.encoding.clone()
                    },
                    source_width: c.width,
                    source_height: c.height,
                    crop,
                }
            })
            .collect();
        Ok(Plan {
            reader,
            splits,
            annotations,
            k,
            trace_camera,
            cameras,
            resize,
            episodes,
        })
    }

    /// The tasks with episodes in the export, by task index.
    pub fn tasks(&self) -> Vec<ManifestTask> {
        let mut present: Vec<i64> = self
            .episodes
            .iter()
            .filter_map(|(_, e)| self.reader.episode(*e).ok().map(|r| r.task_index))
            .collect();
        present.sort_unstable();
        present.dedup();
        present
            .into_iter()
            .filter_map(|t| self.reader.task(t))
            .map(|t| ManifestTask {
                task_index: t.task_index,
                task: t.task.clone(),
                group: t.group.clone(),
                unseen: self.splits.is_unseen(t.task_index),
            })
            .collect()
    }

    /// Reads one episode with everything an exported row needs.
    pub fn load(&self, split: SplitName, episode_index: i64) -> anyhow::Result<EpisodeData> {
        let record = self.reader.episode(episode_index)?;
        let steps_path = self.reader.dir().join(&record.steps_file);
        let image_cols: Vec<String> = self
            .cameras
            .iter()
            .map(|c| format::image_column(&c.name))
            .collect();
        let mut cols: Vec<&str> = vec![
            format::FRAME_INDEX,
            format::TIMESTAMP,
            format::TIME_NS,
            format::STATE,
            format::ACTION,
        ];
        cols.extend(image_cols.iter().map(String::as_str));
        let batches = self
            .reader
            .read_batches(episode_index, Some(&cols))
            .with_context(|| format!("reading episode {episode_index}"))?;
        let schema = match batches.first() {
            Some(b) => b.schema(),
            None => bail!(
                "{}: episode {episode_index} has no steps",
                steps_path.display()
            ),
        };
        let batch = arrow::compute::concat_batches(&schema, &batches)
            .with_context(|| format!("{}: episode {episode_index}", steps_path.display()))?;
        let n = batch.num_rows();
        let column = |name: &str| -> anyhow::Result<&ArrayRef> {
            batch
                .column_by_name(name)
                .with_context(|| format!("{}: column {name} is missing", steps_path.display()))
        };
        let frame_index = column(format::FRAME_INDEX)?
            .as_primitive_opt::<Int64Type>()
            .with_context(|| format!("{}: frame_index is not int64", steps_path.display()))?
            .values()
            .to_vec();
        if frame_index.iter().enumerate().any(|(i, f)| *f != i as i64) {
            bail!(
                "{}: episode {episode_index}: frame_index is not 0..{n} in order",
                steps_path.display()
            );
        }
        let timestamp = column(format::TIMESTAMP)?
            .as_primitive_opt::<Float64Type>()
            .with_context(|| format!("{}: timestamp is not float64", steps_path.display()))?
            .values()
            .to_vec();
        let time_ns = column(format::TIME_NS)?
            .as_primitive_opt::<Int64Type>()
            .with_context(|| format!("{}: time_ns is not int64", steps_path.display()))?
            .values()
            .to_vec();
        let fixed = |name: &str, width: usize| -> anyhow::Result<Vec<f32>> {
            let values = tracekit_schema::read::fixed_f32_values(
                &steps_path,
                column(name)?.as_ref(),
                name,
                width,
            )?;
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                bail!(
                    "{}: episode {episode_index} frame {}: {name} is not finite",
                    steps_path.display(),
                    i / width
                );
            }
            Ok(values.to_vec())
        };
        let state = fixed(format::STATE, STATE_DIM)?;
        let action = fixed(format::ACTION, ACTION_DIM)?;
        let mut images = Vec::with_capacity(image_cols.len());
        for name in &image_cols {
            images.push(column(name)?.clone());
        }
        let traces = match &self.annotations {
            None => None,
            Some(ann) => {
                let t = ann
                    .traces(episode_index)
                    .with_context(|| format!("reading traces of episode {episode_index}"))?;
                if t.len() != n {
                    bail!(
                        "{}: episode {episode_index} has {} traces but {n} steps; re-run `tracekit annotate`",
                        ann.traces_path().display(),
                        t.len()
                    );
                }
                Some(t)
            }
        };
        let mut data = EpisodeData {
            split,
            episode_index,
            task_index: record.task_index,
            frame_index,
            timestamp,
            time_ns,
            images,
            state,
            action,
            traces,
            outside: 0,
        };
        if let Some(size) = self.resize {
            self.resize_episode(&mut data, size, &steps_path)?;
        }
        Ok(data)
    }

    fn resize_episode(&self, data: &mut EpisodeData, size: u32, path: &Path) -> anyhow::Result<()> {
        for (i, cam) in self.cameras.iter().enumerate() {
            let Some([x0, y0, side, _]) = cam.crop else {
                continue;
            };
            let (bytes, paths) = tracekit_schema::read::image_columns(
                path,
                &format::image_column(&cam.name),
                data.images[i].as_ref(),
            )?;
            let png = cam.encoding == "png";
            let out: Vec<anyhow::Result<Vec<u8>>> = (0..bytes.len())
                .into_par_iter()
                .map(|row| {
                    crop_resize(bytes.value(row), [x0, y0, side], size, png).with_context(|| {
                        format!(
                            "{}: episode {} frame {row}: camera {}",
                            path.display(),
                            data.episode_index,
                            cam.name
                        )
                    })
                })
                .collect();
            let out: Vec<Vec<u8>> = out.into_iter().collect::<anyhow::Result<_>>()?;
            let new_bytes: ArrayRef = Arc::new(BinaryArray::from_iter_values(out.iter()));
            let new_paths: ArrayRef = Arc::new(paths.clone());
            data.images[i] = Arc::new(image_array(new_bytes, new_paths));
            if self.trace_camera.as_deref() == Some(cam.name.as_str())
                && let Some(t) = data.traces.as_mut()
            {
                data.outside += transform_traces(t, x0, y0, side, size);
            }
        }
        Ok(())
    }
}

/// Maps trace pixels into the cropped and resized image (pixel centres at integers, so
/// `x' = (x + 0.5 - x0) * size / side - 0.5`); points that land outside it become invalid.
/// Returns how many points were invalidated.
pub fn transform_traces(t: &mut EpisodeTraces, x0: u32, y0: u32, side: u32, size: u32) -> usize {
    let scale = f64::from(size) / f64::from(side);
    let limit = f64::from(size) - 0.5;
    let mut outside = 0;
    for (i, valid) in t.valid.iter_mut().enumerate() {
        if !*valid {
            continue;
        }
        let x = (f64::from(t.px[2 * i]) + 0.5 - f64::from(x0)) * scale - 0.5;
        let y = (f64::from(t.px[2 * i + 1]) + 0.5 - f64::from(y0)) * scale - 0.5;
        if (-0.5..limit).contains(&x) && (-0.5..limit).contains(&y) {
            t.px[2 * i] = x as f32;
            t.px[2 * i + 1] = y as f32;
            t.norm[2 * i] = (x / f64::from(size)) as f32;
            t.norm[2 * i + 1] = (y / f64::from(size)) as f32;
        } else {
            *valid = false;
            outside += 1;
            for v in [&mut t.px, &mut t.norm] {
                v[2 * i] = f32::NAN;
                v[2 * i + 1] = f32::NAN;
            }
        }
    }
    outside
}

/// One episode ready to be written.
pub struct EpisodeData {
    pub split: SplitName,
    pub episode_index: i64,
    pub task_index: i64,
    pub frame_index: Vec<i64>,
    pub timestamp: Vec<f64>,
    /// The recording clock of each step (the dataset's `time_ns`).
    pub time_ns: Vec<i64>,
    /// One struct{bytes, path} array per camera, in manifest order.
    pub images: Vec<ArrayRef>,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub traces: Option<EpisodeTraces>,
    /// Trace points invalidated because the crop cut them off.
    pub outside: usize,
}

impl EpisodeData {
    pub fn len(&self) -> usize {
        self.frame_index.len()
    }

    /// Approximate encoded size (images dominate and do not compress).
    pub fn approx_bytes(&self) -> usize {
        let images: usize = self.images.iter().map(|a| a.get_array_memory_size()).sum();
        images + self.len() * (8 * 3 + 4 * (STATE_DIM + ACTION_DIM))
    }

    /// MolmoAct's integer trace: `floor(norm * 256)` per coordinate, -1 where invalid.
    pub fn molmoact_trace(&self) -> Vec<i32> {
        let Some(t) = &self.traces else {
            return Vec::new();
        };
        t.norm
            .iter()
            .enumerate()
            .map(|(i, v)| {
                if t.valid[i / 2] {
                    ((f64::from(*v) * f64::from(MOLMOACT_BINS)).floor() as i64)
                        .clamp(0, i64::from(MOLMOACT_BINS) - 1) as i32
                } else {
                    -1
                }
            })
            .collect()
    }
}

fn fixed_list<T: Array + 'static>(values: T, width: usize) -> ArrayRef {
    Arc::new(FixedSizeListArray::new(
        Arc::new(Field::new("item", values.data_type().clone(), false)),
        width as i32,
        Arc::new(values),
        None,
    ))
}

/// The shard rows of one episode.
fn shard_batch(
    schema: &Arc<Schema>,
    d: &EpisodeData,
    k: usize,
    molmoact: bool,
) -> anyhow::Result<RecordBatch> {
    let n = d.len();
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from_value(d.episode_index, n)),
        Arc::new(Int64Array::from(d.frame_index.clone())),
        Arc::new(Int64Array::from_value(d.task_index, n)),
        Arc::new(Float64Array::from(d.timestamp.clone())),
    ];
    columns.extend(d.images.iter().cloned());
    columns.push(fixed_list(Float32Array::from(d.state.clone()), STATE_DIM));
    columns.push(fixed_list(Float32Array::from(d.action.clone()), ACTION_DIM));
    if let Some(t) = &d.traces {
        columns.push(fixed_list(Float32Array::from(t.px.clone()), 2 * k));
        columns.push(fixed_list(Float32Array::from(t.norm.clone()), 2 * k));
        columns.push(fixed_list(BooleanArray::from(t.valid.clone()), k));
        if molmoact {
            columns.push(fixed_list(Int32Array::from(d.molmoact_trace()), 2 * k));
        }
    }
    RecordBatch::try_new(schema.clone(), columns)
        .with_context(|| format!("building the rows of episode {}", d.episode_index))
}

/// Statistics of the training episodes: state, action and (with traces) trace_px, trace_norm.
pub struct TrainStats {
    state: StatsAccumulator,
    action: StatsAccumulator,
    px: Option<StatsAccumulator>,
    norm: Option<StatsAccumulator>,
    k: usize,
}

impl TrainStats {
    pub fn new(k: usize) -> Self {
        TrainStats {
            state: StatsAccumulator::new(STATE_DIM),
            action: StatsAccumulator::new(ACTION_DIM),
            px: (k > 0).then(|| StatsAccumulator::new(2 * k)),
            norm: (k > 0).then(|| StatsAccumulator::new(2 * k)),
            k,
        }
    }

    pub fn add(&mut self, d: &EpisodeData) {
        self.state.push_rows(&d.state, |_| true);
        self.action.push_rows(&d.action, |_| true);
        if let (Some(t), Some(px), Some(norm)) = (&d.traces, &mut self.px, &mut self.norm) {
            let _ = self.k;
            px.push_rows(&t.px, |i| t.valid[i / 2]);
            norm.push_rows(&t.norm, |i| t.valid[i / 2]);
        }
    }

    pub fn finish(self) -> Stats {
        let mut stats = Stats::default();
        stats
            .features
            .insert(format::STATE.to_string(), self.state.finish());
        stats
            .features
            .insert(format::ACTION.to_string(), self.action.finish());
        if let Some(px) = self.px {
            stats
                .features
                .insert(format::TRACE_PX.to_string(), px.finish());
        }
        if let Some(norm) = self.norm {
            stats
                .features
                .insert(format::TRACE_NORM.to_string(), norm.finish());
        }
        stats
    }
}

/// A hidden folder beside the output that becomes the output on [`Staging::publish`] and
/// is removed otherwise.
pub struct Staging {
    pub dir: PathBuf,
    out: PathBuf,
    published: bool,
}

impl Staging {
    pub fn new(out: &Path, overwrite: bool) -> anyhow::Result<Staging> {
        if out.exists() && !overwrite {
            bail!(
                "{}: already exists (choose another --out or pass --overwrite)",
                out.display()
            );
        }
        let name = out
            .file_name()
            .with_context(|| format!("{}: not a folder name", out.display()))?
            .to_string_lossy()
            .into_owned();
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent)
            .with_context(|| format!("creating {}", parent.display()))?;
        let dir = parent.join(format!(".{name}.export-{}.tmp", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
        }
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(Staging {
            dir,
            out: out.to_path_buf(),
            published: false,
        })
    }

    /// Moves the staged folder into place (replacing an old output).
    pub fn publish(mut self) -> anyhow::Result<()> {
        if self.out.exists() {
            let old = self.dir.with_extension("old");
            std::fs::rename(&self.out, &old)
                .with_context(|| format!("moving the old {} aside", self.out.display()))?;
            std::fs::rename(&self.dir, &self.out)
                .with_context(|| format!("renaming into {}", self.out.display()))?;
            std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
        } else {
            std::fs::rename(&self.dir, &self.out)
                .with_context(|| format!("renaming into {}", self.out.display()))?;
        }
        self.published = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.published {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Parquet writer settings of exported files: zstd, but image bytes left uncompressed
/// (JPEG/PNG do not compress), without dictionary (images are unique) and statistics.
pub fn writer_properties(image_columns: &[String]) -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_created_by(format!("tracekit {}", env!("CARGO_PKG_VERSION")))
        .set_max_row_group_row_count(None);
    for c in image_columns {
        let col = ColumnPath::new(vec![c.clone(), format::IMAGE_BYTES.to_string()]);
        b = b
            .set_column_compression(col.clone(), Compression::UNCOMPRESSED)
            .set_column_dictionary_enabled(col.clone(), false)
            .set_column_statistics_enabled(col, parquet::file::properties::EnabledStatistics::None);
    }
    b.build()
}

/// The shard being written for one split.
struct OpenShard {
    record: ShardRecord,
    tmp: PathBuf,
    path: PathBuf,
    writer: ArrowWriter<std::fs::File>,
}

/// Writes the shards of every split, rolling at the size bound.
struct ShardWriter {
    root: PathBuf,
    schema: Arc<Schema>,
    props: WriterProperties,
    bound: u64,
    k: usize,
    molmoact: bool,
    open: Option<OpenShard>,
    counts: [usize; 3],
    done: Vec<ShardRecord>,
}

impl ShardWriter {
    fn split_slot(split: SplitName) -> usize {
        match split {
            SplitName::Train => 0,
            SplitName::Val => 1,
            SplitName::Unseen => 2,
        }
    }

    fn write(&mut self, d: &EpisodeData) -> anyhow::Result<()> {
        let approx = d.approx_bytes() as u64;
        let roll = match &self.open {
            Some(s) => {
                s.record.split != d.split
                    || (!s.record.episodes.is_empty()
                        && s.writer.bytes_written() as u64
                            + s.writer.in_progress_size() as u64
                            + approx
                            > self.bound)
            }
            None => false,
        };
        if roll {
            self.close()?;
        }
        if self.open.is_none() {
            let slot = Self::split_slot(d.split);
            let file = shard_file(d.split, self.counts[slot]);
            self.counts[slot] += 1;
            let path = self.root.join(&file);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)
                    .with_context(|| format!("creating {}", parent.display()))?;
            }
            let tmp = tracekit_schema::write::tmp_path(&path);
            let f = std::fs::File::create(&tmp)
                .with_context(|| format!("creating {}", tmp.display()))?;
            let writer = ArrowWriter::try_new(f, self.schema.clone(), Some(self.props.clone()))
                .with_context(|| format!("writing {}", tmp.display()))?;
            self.open = Some(OpenShard {
                record: ShardRecord {
                    file,
                    split: d.split,
                    rows: 0,
                    bytes: 0,
                    episodes: Vec::new(),
                },
                tmp,
                path,
                writer,
            });
        }
        let batch = shard_batch(&self.schema, d, self.k, self.molmoact)?;
        let Some(s) = self.open.as_mut() else {
            bail!("no open shard");
        };
        s.writer
            .write(&batch)
            .with_context(|| format!("writing {}", s.tmp.display()))?;
        if s.writer.in_progress_size() >= ROW_GROUP_BYTES {
            s.writer
                .flush()
                .with_context(|| format!("writing {}", s.tmp.display()))?;
        }
        s.record.episodes.push(ShardEpisode {
            episode_index: d.episode_index,
            task_index: d.task_index,
            row_start: s.record.rows,
            row_count: d.len() as u64,
        });
        s.record.rows += d.len() as u64;
        Ok(())
    }

    fn close(&mut self) -> anyhow::Result<()> {
        let Some(mut s) = self.open.take() else {
            return Ok(());
        };
        let file = s
            .writer
            .into_inner()
            .with_context(|| format!("finishing {}", s.tmp.display()))?;
        file.sync_all()
            .with_context(|| format!("writing {}", s.tmp.display()))?;
        std::fs::rename(&s.tmp, &s.path)
            .with_context(|| format!("renaming to {}", s.path.display()))?;
        s.record.bytes = std::fs::metadata(&s.path)
            .with_context(|| format!("{}", s.path.display()))?
            .len();
        self.done.push(s.record);
        Ok(())
    }
}

/// What an export did.
#[derive(Debug, serde::Serialize)]
pub struct Summary {
    pub out: String,
    pub format: String,
    pub episodes: usize,
    pub steps: u64,
    pub train_steps: u64,
    pub val_steps: u64,
    pub unseen_steps: u64,
    pub files: usize,
    pub bytes: u64,
    pub k: usize,
    pub image_size: Option<u32>,
    /// Trace points invalidated because the centre crop cut them off.
    pub cropped_trace_points: usize,
    /// `--video`: the FFmpeg encoder and the PyAV it came with.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub video_encoder: Option<String>,
    pub seconds: f64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let summary = export(&args)?;
    if args.json {
        super::say(serde_json::to_string_pretty(&summary)?);
    } else {
        super::say(format!(
            "{}: {} episodes, {} steps ({} train, {} val, {} unseen) in {} files, {:.1} MB, K = {}{} ({:.0} steps/s)",
            summary.out,
            summary.episodes,
            summary.steps,
            summary.train_steps,
            summary.val_steps,
            summary.unseen_steps,
            summary.files,
            summary.bytes as f64 / 1e6,
            summary.k,
            summary
                .image_size
                .map(|s| format!(", images {s}x{s}"))
                .unwrap_or_default(),
            summary.steps as f64 / summary.seconds.max(1e-9),
        ));
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs an export (the CLI's `run` without the printing).
pub fn export(args: &Args) -> anyhow::Result<Summary> {
    let start = Instant::now();
    let bound = parse_size(&args.shard_size)?;
    let resize = match (args.format, args.resize) {
        (FormatArg::Molmoact, None) => Some(MOLMOACT_DEFAULT_SIZE),
        (_, r) => r,
    };
    if args.format == FormatArg::Molmoact && args.no_traces {
        bail!("--format molmoact exports traces; it cannot be combined with --no-traces");
    }
    if args.format != FormatArg::Lerobot
        && (args.video || args.robot_type != lerobot::DEFAULT_ROBOT_TYPE)
    {
        bail!("--video and --robot-type are options of --format lerobot");
    }
    // The encoder is checked before anything is written.
    let video = if args.video {
        Some(video::backend(args.video_codec, args.crf, args.pix_fmt)?)
    } else {
        None
    };
    let plan = Plan::new(
        &args.dataset,
        resize,
        args.no_traces,
        args.splits.as_deref(),
    )?;
    if let Some(b) = &video {
        for c in &plan.cameras {
            video::check_size(b, &c.name, c.width, c.height)?;
        }
    }
    let staging = Staging::new(&args.out, args.overwrite)?;
    let bar = super::progress(plan.episodes.len() as u64, "export", args.json);
    let mut summary = Summary {
        out: args.out.display().to_string(),
        format: format!("{:?}", args.format).to_lowercase(),
        episodes: plan.episodes.len(),
        steps: 0,
        train_steps: 0,
        val_steps: 0,
        unseen_steps: 0,
        files: 0,
        bytes: 0,
        k: plan.k,
        image_size: resize,
        cropped_trace_points: 0,
        video_encoder: video.as_ref().map(video::Backend::describe),
        seconds: 0.0,
    };
    let count = |d: &EpisodeData, s: &mut Summary| {
        let n = d.len() as u64;
        s.steps += n;
        match d.split {
            SplitName::Train => s.train_steps += n,
            SplitName::Val => s.val_steps += n,
            SplitName::Unseen => s.unseen_steps += n,
        }
        s.cropped_trace_points += d.outside;
    };
    if args.format == FormatArg::Lerobot {
        let options = lerobot::Options {
            robot_type: args.robot_type.clone(),
            video,
        };
        let mut w = lerobot::LerobotWriter::new(&staging.dir, &plan, bound, options)?;
        for (split, e) in &plan.episodes {
            let d = plan.load(*split, *e)?;
            w.write(&d)?;
            count(&d, &mut summary);
            bar.inc(1);
        }
        let (files, bytes) = w.finish()?;
        summary.files = files;
        summary.bytes = bytes;
    } else {
        let camera_names: Vec<String> = plan.cameras.iter().map(|c| c.name.clone()).collect();
        let molmoact = args.format == FormatArg::Molmoact;
        let mut schema = shard_schema(&camera_names, plan.k).as_ref().clone();
        if molmoact {
            let mut fields: Vec<Field> =
                schema.fields().iter().map(|f| f.as_ref().clone()).collect();
            fields.push(Field::new(
                TRACE_MOLMOACT,
                format::fixed_list(DataType::Int32, 2 * plan.k),
                false,
            ));
            schema = Schema::new(fields);
        }
        let image_cols: Vec<String> = camera_names
            .iter()
            .map(|c| format::image_column(c))
            .collect();
        let mut writer = ShardWriter {
            root: staging.dir.clone(),
            schema: Arc::new(schema),
            props: writer_properties(&image_cols),
            bound,
            k: plan.k,
            molmoact,
            open: None,
            counts: [0; 3],
            done: Vec::new(),
        };
        let mut stats = TrainStats::new(plan.k);
        for (split, e) in &plan.episodes {
            let d = plan.load(*split, *e)?;
            if d.split == SplitName::Train {
                stats.add(&d);
            }
            writer.write(&d)?;
            count(&d, &mut summary);
            bar.inc(1);
        }
        writer.close()?;
        let meta = plan.reader.meta();
        let manifest = Manifest {
            format: SHARDS_FORMAT.to_string(),
            version: SHARDS_VERSION,
            k: plan.k,
            trace_camera: plan.trace_camera.clone(),
            fps: meta.fps,
            cameras: plan.cameras.clone(),
            state_names: meta.state_names.clone(),
            action_names: meta.action_names.clone(),
            source: args.dataset.display().to_string(),
            split_seed: plan.splits.seed,
            tasks: plan.tasks(),
            shards: writer.done,
        };
        stats
            .finish()
            .save(&staging.dir)
            .with_context(|| format!("writing {STATS_JSON}"))?;
        manifest
            .save(&staging.dir)
            .with_context(|| format!("writing {MANIFEST_JSON}"))?;
        summary.files = manifest.shards.len();
        summary.bytes = manifest.shards.iter().map(|s| s.bytes).sum();
    }
    bar.finish_and_clear();
    staging.publish()?;
    summary.seconds = start.elapsed().as_secs_f64();
    tracing::info!(
        "exported {} steps in {:.2} s ({:.0} steps/s, {:.1} MB/s)",
        summary.steps,
        summary.seconds,
        summary.steps as f64 / summary.seconds.max(1e-9),
        summary.bytes as f64 / 1e6 / summary.seconds.max(1e-9)
    );
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracekit_schema::shards::quantile;

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("256MB").unwrap(), 256_000_000);
        assert_eq!(parse_size("1GiB").unwrap(), 1 << 30);
        assert_eq!(parse_size("1000").unwrap(), 1000);
        assert!(parse_size("12 parsecs").is_err());
        assert!(parse_size("0").is_err());
    }

    #[test]
    fn quantiles_follow_numpy() {
        let v = [1.0f32, 2.0, 3.0, 4.0, 10.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 10.0);
        assert!((quantile(&v, 0.99) - 9.76).abs() < 1e-9);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn traces_follow_the_crop() {
        let mut t = EpisodeTraces {
            episode_index: 0,
            k: 2,
            px: vec![40.0, 0.0, 359.0, 239.0],
            norm: vec![0.0; 4],
            frames: vec![0, 0],
            valid: vec![true, true],
        };
        // 320x240 -> crop x0 = 40, side 240 -> 120.
        let outside = transform_traces(&mut t, 40, 0, 240, 120);
        assert_eq!(outside, 1);
        assert_eq!(t.valid, vec![true, false]);
        assert!((t.px[0] - (0.5 * 0.5 - 0.5)).abs() < 1e-6);
        assert!(t.px[2].is_nan());
    }
}
