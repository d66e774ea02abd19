//! `--format lerobot`: a LeRobot v3.0 dataset, laid out and typed like the datasets LeRobot
//! writes (checked against a real v3.0 sample in the tests).
//!
//! ```text
//! OUT/meta/info.json                          codebase_version v3.0, features, splits, paths
//! OUT/meta/tasks.parquet                      task_index + the task label as pandas index
//! OUT/meta/episodes/chunk-000/file-000.parquet  per episode: tasks, length, row range, stats
//! OUT/meta/stats.json                         per feature statistics (training episodes)
//! OUT/meta/tracekit.json                      LeRobot episode/task index -> dataset index, split
//! OUT/data/chunk-000/file-000.parquet         one row per step, images as `image` features
//! ```
//!
//! LeRobot wants episodes and tasks numbered 0..N in file order, so both are renumbered
//! (train episodes first, then val, then unseen; `info.json` `splits` gives the ranges) and
//! `meta/tracekit.json` maps them back to the dataset. The trace is
//! `observation.visual_trace` (float32 [K, 2], pixels of the exported image, NaN where
//! unknown) with `observation.visual_trace_mask` (bool [K]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use arrow::array::{
    ArrayRef, BooleanArray, Float32Array, Float64Builder, Int64Array, Int64Builder, ListArray,
    ListBuilder, RecordBatch, StringArray, StringBuilder,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use serde_json::{Value, json};
use tracekit_schema::format::{self, ACTION_DIM, STATE_DIM};
use tracekit_schema::shards::SplitName;

use tracekit_schema::shards::{Moments, StatsAccumulator};

use super::{EpisodeData, Plan, writer_properties};

pub const CODEBASE_VERSION: &str = "v3.0";
pub const VISUAL_TRACE: &str = "observation.visual_trace";
pub const VISUAL_TRACE_MASK: &str = "observation.visual_trace_mask";
const CHUNKS_SIZE: usize = 1000;
const VIDEO_FILES_SIZE_IN_MB: u64 = 500;
/// The quantiles LeRobot records.
const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];
/// Frames per episode decoded for image statistics, and the pixel stride within them.
const IMAGE_STAT_FRAMES: usize = 8;
const IMAGE_STAT_STRIDE: usize = 4;

/// The kind of a feature's statistics.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Float,
    Int,
    /// Per channel, values in [0, 1]: stats shaped [3, 1, 1].
    Image,
    /// [K, 2].
    Trace(usize),
}

struct Feature {
    name: String,
    kind: Kind,
    components: usize,
}

/// Accumulators of every feature for one scope (an episode, or the training episodes).
struct FeatureSet {
    acc: Vec<StatsAccumulator>,
}

pub struct LerobotWriter {
    root: PathBuf,
    k: usize,
    cameras: Vec<(String, u32, u32)>,
    fps: f64,
    state_names: Vec<String>,
    action_names: Vec<String>,
    bound: u64,
    schema: Arc<Schema>,
    props: parquet::file::properties::WriterProperties,
    features: Vec<Feature>,
    /// Dataset task index -> LeRobot task index (contiguous, in task-index order).
    task_map: BTreeMap<i64, i64>,
    task_labels: Vec<String>,
    writer: Option<(ArrowWriter<std::fs::File>, PathBuf, PathBuf)>,
    file_index: usize,
    files: Vec<PathBuf>,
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
    stats: Vec<Moments>,
}

fn data_file(index: usize) -> String {
    format!(
        "data/chunk-{:03}/file-{:03}.parquet",
        index / CHUNKS_SIZE,
        index % CHUNKS_SIZE
    )
}

/// A feature's Hugging Face `datasets` description (the `huggingface` schema metadata).
fn hf_feature(kind: &str, dtype: &str, shape: &[usize]) -> Value {
    match (kind, shape.len()) {
        ("image", _) => json!({"_type": "Image"}),
        (_, 2) => json!({"shape": shape, "dtype": dtype, "_type": "Array2D"}),
        (_, _) if shape == [1] => json!({"dtype": dtype, "_type": "Value"}),
        _ => {
            json!({"feature": {"dtype": dtype, "_type": "Value"}, "length": shape[0], "_type": "List"})
        }
    }
}

impl LerobotWriter {
    pub fn new(root: &Path, plan: &Plan, bound: u64) -> anyhow::Result<Self> {
        let k = plan.k;
        let cameras: Vec<(String, u32, u32)> = plan
            .cameras
            .iter()
            .map(|c| (c.name.clone(), c.width, c.height))
            .collect();
        let mut fields = vec![
            Field::new(format::STATE, list_of(DataType::Float32, STATE_DIM), false),
            Field::new(
                format::ACTION,
                list_of(DataType::Float32, ACTION_DIM),
                false,
            ),
        ];
        for (name, _, _) in &cameras {
            fields.push(Field::new(
                format::image_column(name),
                format::image_struct(),
                true,
            ));
        }
        if k > 0 {
            let inner = DataType::List(Arc::new(Field::new("element", DataType::Float32, true)));
            fields.push(Field::new(
                VISUAL_TRACE,
                DataType::List(Arc::new(Field::new("element", inner, true))),
                false,
            ));
            fields.push(Field::new(
                VISUAL_TRACE_MASK,
                list_of(DataType::Boolean, k),
                false,
            ));
        }
        fields.push(Field::new(format::TIMESTAMP, DataType::Float32, false));
        for c in [
            format::FRAME_INDEX,
            format::EPISODE_INDEX,
            format::INDEX,
            format::TASK_INDEX,
        ] {
            fields.push(Field::new(c, DataType::Int64, false));
        }
        let mut features = vec![
            Feature {
                name: format::STATE.into(),
                kind: Kind::Float,
                components: STATE_DIM,
            },
            Feature {
                name: format::ACTION.into(),
                kind: Kind::Float,
                components: ACTION_DIM,
            },
        ];
        for (name, _, _) in &cameras {
            features.push(Feature {
                name: format::image_column(name),
                kind: Kind::Image,
                components: 3,
            });
        }
        if k > 0 {
            features.push(Feature {
                name: VISUAL_TRACE.into(),
                kind: Kind::Trace(k),
                components: 2 * k,
            });
            features.push(Feature {
                name: VISUAL_TRACE_MASK.into(),
                kind: Kind::Float,
                components: k,
            });
        }
        features.push(Feature {
            name: format::TIMESTAMP.into(),
            kind: Kind::Float,
            components: 1,
        });
        for c in [
            format::FRAME_INDEX,
            format::EPISODE_INDEX,
            format::INDEX,
            format::TASK_INDEX,
        ] {
            features.push(Feature {
                name: c.into(),
                kind: Kind::Int,
                components: 1,
            });
        }
        let tasks = plan.tasks();
        let task_map = tasks
            .iter()
            .enumerate()
            .map(|(i, t)| (t.task_index, i as i64))
            .collect();
        let task_labels = tasks.iter().map(|t| t.task.clone()).collect();
        let meta = plan.reader.meta();
        let mut w = LerobotWriter {
            root: root.to_path_buf(),
            k,
            cameras,
            fps: meta.fps,
            state_names: meta.state_names.clone(),
            action_names: meta.action_names.clone(),
            bound,
            schema: Arc::new(Schema::new(fields)),
            props: writer_properties(
                &plan
                    .cameras
                    .iter()
                    .map(|c| format::image_column(&c.name))
                    .collect::<Vec<_>>(),
            ),
            features,
            task_map,
            task_labels,
            writer: None,
            file_index: 0,
            files: Vec::new(),
            rows: 0,
            episodes: Vec::new(),
            train_stats: FeatureSet { acc: Vec::new() },
            split_ranges: BTreeMap::new(),
        };
        w.train_stats = w.feature_set();
        let hf = w.hf_metadata();
        w.schema = Arc::new(
            w.schema.as_ref().clone().with_metadata(
                [("huggingface".to_string(), hf.to_string())]
                    .into_iter()
                    .collect::<std::collections::HashMap<_, _>>(),
            ),
        );
        Ok(w)
    }

    fn feature_set(&self) -> FeatureSet {
        FeatureSet {
            acc: self
                .features
                .iter()
                .map(|f| StatsAccumulator::new(f.components))
                .collect(),
        }
    }

    /// `info.json`'s `features`.
    fn info_features(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert(
            format::STATE.into(),
            json!({"dtype": "float32", "shape": [STATE_DIM], "names": self.state_names}),
        );
        m.insert(
            format::ACTION.into(),
            json!({"dtype": "float32", "shape": [ACTION_DIM], "names": self.action_names}),
        );
        for (name, w, h) in &self.cameras {
            m.insert(
                format::image_column(name),
                json!({"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channel"]}),
            );
        }
        if self.k > 0 {
            m.insert(
                VISUAL_TRACE.into(),
                json!({"dtype": "float32", "shape": [self.k, 2], "names": ["point", "xy"]}),
            );
            m.insert(
                VISUAL_TRACE_MASK.into(),
                json!({"dtype": "bool", "shape": [self.k], "names": null}),
            );
        }
        m.insert(
            format::TIMESTAMP.into(),
            json!({"dtype": "float32", "shape": [1], "names": null}),
        );
        for c in [
            format::FRAME_INDEX,
            format::EPISODE_INDEX,
            format::INDEX,
            format::TASK_INDEX,
        ] {
            m.insert(
                c.into(),
                json!({"dtype": "int64", "shape": [1], "names": null}),
            );
        }
        Value::Object(m)
    }

    fn hf_metadata(&self) -> Value {
        let mut m = serde_json::Map::new();
        if let Value::Object(features) = self.info_features() {
            for (name, f) in features {
                let dtype = f["dtype"].as_str().unwrap_or("float32").to_string();
                let shape: Vec<usize> = f["shape"]
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .filter_map(|v| v.as_u64())
                            .map(|v| v as usize)
                            .collect()
                    })
                    .unwrap_or_default();
                m.insert(name, hf_feature(&dtype, &dtype, &shape));
            }
        }
        json!({"info": {"features": m}})
    }

    fn open(&mut self) -> anyhow::Result<()> {
        let rel = data_file(self.file_index);
        let path = self.root.join(&rel);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let tmp = tracekit_schema::write::tmp_path(&path);
        let f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let writer = ArrowWriter::try_new(f, self.schema.clone(), Some(self.props.clone()))
            .with_context(|| format!("writing {}", tmp.display()))?;
        self.writer = Some((writer, tmp, path));
        Ok(())
    }

    fn close(&mut self) -> anyhow::Result<()> {
        if let Some((writer, tmp, path)) = self.writer.take() {
            let f = writer
                .into_inner()
                .with_context(|| format!("finishing {}", tmp.display()))?;
            f.sync_all()
                .with_context(|| format!("writing {}", tmp.display()))?;
            std::fs::rename(&tmp, &path)
                .with_context(|| format!("renaming to {}", path.display()))?;
            self.files.push(path);
            self.file_index += 1;
        }
        Ok(())
    }

    /// Per-feature values of one episode (row-major) with their masks, fed to `set`.
    fn add_stats(
        &self,
        set: &mut FeatureSet,
        d: &EpisodeData,
        lerobot_episode: i64,
        task: i64,
    ) -> anyhow::Result<()> {
        let n = d.len();
        let ts: Vec<f32> = d.timestamp.iter().map(|t| *t as f32).collect();
        for (f, acc) in self.features.iter().zip(set.acc.iter_mut()) {
            match (f.kind, f.name.as_str()) {
                (_, format::STATE) => acc.push_rows(&d.state, |_| true),
                (_, format::ACTION) => acc.push_rows(&d.action, |_| true),
                (_, format::TIMESTAMP) => acc.push_rows(&ts, |_| true),
                (Kind::Trace(_), _) => {
                    if let Some(t) = &d.traces {
                        acc.push_rows(&t.px, |i| t.valid[i / 2]);
                    }
                }
                (_, VISUAL_TRACE_MASK) => {
                    if let Some(t) = &d.traces {
                        let v: Vec<f32> = t.valid.iter().map(|b| f32::from(u8::from(*b))).collect();
                        acc.push_rows(&v, |_| true);
                    }
                }
                (Kind::Int, name) => {
                    let v: Vec<f32> = match name {
                        format::FRAME_INDEX => d.frame_index.iter().map(|v| *v as f32).collect(),
                        format::EPISODE_INDEX => vec![lerobot_episode as f32; n],
                        format::INDEX => (0..n).map(|i| (self.rows + i as i64) as f32).collect(),
                        _ => vec![task as f32; n],
                    };
                    acc.push_rows(&v, |_| true);
                }
                (Kind::Image, name) => {
                    let cam = self
                        .cameras
                        .iter()
                        .position(|(c, _, _)| format::image_column(c) == name)
                        .unwrap_or(0);
                    let (bytes, _) = tracekit_schema::read::image_columns(
                        Path::new(name),
                        name,
                        d.images[cam].as_ref(),
                    )?;
                    let picks = IMAGE_STAT_FRAMES.min(n);
                    for j in 0..picks {
                        let row = if picks > 1 {
                            j * (n - 1) / (picks - 1)
                        } else {
                            0
                        };
                        let img = image::load_from_memory(bytes.value(row))
                            .with_context(|| {
                                format!(
                                    "episode {} frame {row}: {name}: cannot decode",
                                    d.episode_index
                                )
                            })?
                            .to_rgb8();
                        acc.push_rgb8(img.as_raw(), IMAGE_STAT_STRIDE);
                    }
                }
                _ => {}
            }
        }
        Ok(())
    }

    pub fn write(&mut self, d: &EpisodeData) -> anyhow::Result<()> {
        let n = d.len();
        let episode_index = self.episodes.len() as i64;
        let task = *self.task_map.get(&d.task_index).with_context(|| {
            format!(
                "episode {}: task {} not in the export",
                d.episode_index, d.task_index
            )
        })?;
        let range = self
            .split_ranges
            .entry(d.split)
            .or_insert((self.episodes.len(), self.episodes.len()));
        range.1 = self.episodes.len() + 1;

        if let Some((w, _, _)) = &self.writer
            && self.rows > 0
            && (w.bytes_written() + w.in_progress_size() + d.approx_bytes()) as u64 > self.bound
        {
            self.close()?;
        }
        if self.writer.is_none() {
            self.open()?;
        }
        let mut episode_stats = self.feature_set();
        self.add_stats(&mut episode_stats, d, episode_index, task)?;
        if d.split == SplitName::Train {
            let mut set = std::mem::replace(&mut self.train_stats, FeatureSet { acc: Vec::new() });
            self.add_stats(&mut set, d, episode_index, task)?;
            self.train_stats = set;
        }

        let mut columns: Vec<ArrayRef> = vec![
            fixed_list(Float32Array::from(d.state.clone()), STATE_DIM),
            fixed_list(Float32Array::from(d.action.clone()), ACTION_DIM),
        ];
        columns.extend(d.images.iter().cloned());
        if let Some(t) = &d.traces {
            let k = self.k;
            let inner = ListArray::new(
                Arc::new(Field::new("element", DataType::Float32, true)),
                OffsetBuffer::from_lengths(std::iter::repeat_n(2, n * k)),
                Arc::new(Float32Array::from(t.px.clone())),
                None,
            );
            let outer = ListArray::new(
                Arc::new(Field::new(
                    "element",
                    arrow::array::Array::data_type(&inner).clone(),
                    true,
                )),
                OffsetBuffer::from_lengths(std::iter::repeat_n(k, n)),
                Arc::new(inner),
                None,
            );
            columns.push(Arc::new(outer));
            columns.push(fixed_list(BooleanArray::from(t.valid.clone()), k));
        } else if self.k > 0 {
            bail!("episode {}: no traces", d.episode_index);
        }
        columns.push(Arc::new(Float32Array::from_iter_values(
            d.timestamp.iter().map(|t| *t as f32),
        )));
        columns.push(Arc::new(Int64Array::from(d.frame_index.clone())));
        columns.push(Arc::new(Int64Array::from_value(episode_index, n)));
        columns.push(Arc::new(Int64Array::from_iter_values(
            self.rows..self.rows + n as i64,
        )));
        columns.push(Arc::new(Int64Array::from_value(task, n)));
        let batch = RecordBatch::try_new(self.schema.clone(), columns)
            .with_context(|| format!("building the rows of episode {}", d.episode_index))?;
        let Some((w, tmp, _)) = self.writer.as_mut() else {
            bail!("no open data file");
        };
        w.write(&batch)
            .with_context(|| format!("writing {}", tmp.display()))?;
        if w.in_progress_size() >= super::ROW_GROUP_BYTES {
            w.flush()
                .with_context(|| format!("writing {}", tmp.display()))?;
        }
        let qs: Vec<f64> = QUANTILES.iter().map(|q| q.1).collect();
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
            stats: episode_stats
                .acc
                .into_iter()
                .map(|a| a.moments(&qs))
                .collect(),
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

    fn stats_json(&self, moments: &[Moments]) -> Value {
        let mut out = serde_json::Map::new();
        for (f, m) in self.features.iter().zip(moments) {
            let mut s = serde_json::Map::new();
            s.insert("min".into(), Self::shaped(f.kind, &m.min));
            s.insert("max".into(), Self::shaped(f.kind, &m.max));
            let float_kind = if f.kind == Kind::Int {
                Kind::Float
            } else {
                f.kind
            };
            s.insert("mean".into(), Self::shaped(float_kind, &m.mean));
            s.insert("std".into(), Self::shaped(float_kind, &m.std));
            // LeRobot counts frames (one number per feature).
            s.insert(
                "count".into(),
                json!([m.count.iter().copied().max().unwrap_or(0)]),
            );
            for ((name, _), q) in QUANTILES.iter().zip(&m.quantiles) {
                s.insert((*name).into(), Self::shaped(float_kind, q));
            }
            out.insert(f.name.clone(), Value::Object(s));
        }
        Value::Object(out)
    }

    /// Writes the metadata; returns the number of files and their bytes.
    pub fn finish(mut self) -> anyhow::Result<(usize, u64)> {
        self.close()?;
        let meta = self.root.join("meta");
        std::fs::create_dir_all(meta.join("episodes/chunk-000"))
            .with_context(|| format!("creating {}", meta.display()))?;
        self.write_tasks(&meta.join("tasks.parquet"))?;
        self.write_episodes(&meta.join("episodes/chunk-000/file-000.parquet"))?;
        let qs: Vec<f64> = QUANTILES.iter().map(|q| q.1).collect();
        let train = std::mem::replace(&mut self.train_stats, FeatureSet { acc: Vec::new() });
        let moments: Vec<Moments> = train.acc.into_iter().map(|a| a.moments(&qs)).collect();
        let stats = self.stats_json(&moments);
        write_json(&meta.join("stats.json"), &stats)?;
        let splits: serde_json::Map<String, Value> = self
            .split_ranges
            .iter()
            .map(|(s, (a, b))| (s.as_str().to_string(), json!(format!("{a}:{b}"))))
            .collect();
        let fps = if self.fps.fract() == 0.0 {
            json!(self.fps as i64)
        } else {
            json!(self.fps)
        };
        let info = json!({
            "codebase_version": CODEBASE_VERSION,
            "robot_type": "unknown",
            "total_episodes": self.episodes.len(),
            "total_frames": self.rows,
            "total_tasks": self.task_labels.len(),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": self.bound.div_ceil(1_000_000),
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": fps,
            "splits": splits,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": null,
            "features": self.info_features(),
        });
        write_json(&meta.join("info.json"), &info)?;
        let mapping = json!({
            "episodes": self.episodes.iter().map(|e| json!({"episode_index": e.episode_index, "dataset_episode_index": e.source_episode, "split": e.split})).collect::<Vec<_>>(),
            "tasks": self.task_map.iter().map(|(src, dst)| json!({"task_index": dst, "dataset_task_index": src})).collect::<Vec<_>>(),
        });
        write_json(&meta.join("tracekit.json"), &mapping)?;
        let mut bytes = 0;
        for f in &self.files {
            bytes += std::fs::metadata(f)
                .with_context(|| f.display().to_string())?
                .len();
        }
        Ok((self.files.len(), bytes))
    }

    fn write_tasks(&self, path: &Path) -> anyhow::Result<()> {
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
        )?;
        tracekit_schema::write::write_batch(path, &batch)?;
        Ok(())
    }

    fn write_episodes(&self, path: &Path) -> anyhow::Result<()> {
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
        let stat_names = [
            "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
        ];
        for (fi, f) in self.features.iter().enumerate() {
            for stat in stat_names {
                let int_valued =
                    stat == "count" || (f.kind == Kind::Int && (stat == "min" || stat == "max"));
                let depth = match f.kind {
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
                        let m = &e.stats[fi];
                        match stat {
                            "min" => m.min.clone(),
                            "max" => m.max.clone(),
                            "mean" => m.mean.clone(),
                            "std" => m.std.clone(),
                            "count" => vec![m.count.iter().copied().max().unwrap_or(0) as f64],
                            q => {
                                let i = QUANTILES.iter().position(|(n, _)| *n == q).unwrap_or(0);
                                m.quantiles[i].clone()
                            }
                        }
                    })
                    .collect();
                columns.push(nested_list(&values, depth, int_valued, f.kind));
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
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)?;
        tracekit_schema::write::write_batch(path, &batch)?;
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

fn write_json(path: &Path, value: &Value) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    tracekit_schema::write::atomic_write(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}
