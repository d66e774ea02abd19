//! tracekit shards: Parquet files per split (`<split>/shard-NNNNN.parquet`, whole episodes,
//! rolled at a size bound), `manifest.json` with every episode's row range, and `stats.json`
//! over the training episodes. The file types are `tracekit_schema::shards`'s, which the
//! trainer reads, so the two sides cannot drift apart.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array,
    Int64Array, RecordBatch,
};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use tracekit_schema::format::{self, ACTION_DIM, STATE_DIM};
use tracekit_schema::fsio::WriteBehind;
use tracekit_schema::shards::{
    MANIFEST_JSON, Manifest, ManifestTask, SHARDS_FORMAT, SHARDS_VERSION, STATS_JSON, ShardCamera,
    ShardEpisode, ShardRecord, SplitName, shard_file, shard_schema,
};

use crate::error::{Error, Result, create_parent, file_size};
use crate::plan::{EpisodeData, Plan};
use crate::stats::TrainStats;

/// A row group is closed at an episode boundary once it holds this many bytes.
pub(crate) const ROW_GROUP_BYTES: usize = 32 * 1024 * 1024;
/// What an exported file buffers before a write to the kernel.
const WRITE_BUFFER: usize = 1 << 20;
/// The MolmoAct trace column.
pub const TRACE_MOLMOACT: &str = "trace_molmoact";

/// Parquet writer settings of exported files: zstd, but image bytes left uncompressed
/// (JPEG/PNG do not compress), without dictionary (images are unique) and statistics.
pub(crate) fn writer_properties(image_columns: &[String]) -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_created_by(format!("tracekit {}", env!("CARGO_PKG_VERSION")))
        .set_max_row_group_row_count(None)
        .set_write_batch_size(format::IMAGE_ROWS_PER_PAGE);
    for c in image_columns {
        let col = ColumnPath::new(vec![c.clone(), format::IMAGE_BYTES.to_string()]);
        b = b
            .set_column_compression(col.clone(), Compression::UNCOMPRESSED)
            .set_column_dictionary_enabled(col.clone(), false)
            .set_column_statistics_enabled(col, EnabledStatistics::None);
    }
    b.build()
}

/// A Parquet file written under a temporary name and renamed into place by [`Self::close`].
pub(crate) struct StagedParquet {
    pub(crate) tmp: PathBuf,
    pub(crate) path: PathBuf,
    pub(crate) writer: ArrowWriter<WriteBehind>,
}

impl StagedParquet {
    /// Creates `path`'s folder and its temporary file.
    pub(crate) fn create(
        path: PathBuf,
        schema: Arc<Schema>,
        props: WriterProperties,
    ) -> Result<Self> {
        create_parent(&path)?;
        let tmp = tracekit_schema::fsio::temp_path(&path);
        // Row groups are megabytes of images: hand them to the kernel in large pieces, not
        // in the Parquet writer's own 8 KiB, on a thread of its own while the next row group
        // is encoded, and past the page cache (the shard is synced before it is renamed).
        let f = File::create(&tmp)
            .and_then(|f| WriteBehind::direct(f, WRITE_BUFFER, "shard-write"))
            .map_err(|source| Error::Io {
                path: tmp.clone(),
                action: "creating",
                source,
            })?;
        let writer =
            ArrowWriter::try_new(f, schema, Some(props)).map_err(|source| Error::Parquet {
                path: tmp.clone(),
                source,
            })?;
        Ok(StagedParquet { tmp, path, writer })
    }

    /// Writes an episode's rows, closing the row group once it is large.
    pub(crate) fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        let parquet = |source| Error::Parquet {
            path: self.tmp.clone(),
            source,
        };
        self.writer.write(batch).map_err(parquet)?;
        if self.writer.in_progress_size() >= ROW_GROUP_BYTES {
            self.writer.flush().map_err(|source| Error::Parquet {
                path: self.tmp.clone(),
                source,
            })?;
        }
        Ok(())
    }

    /// Bytes written so far, including the open row group.
    pub(crate) fn size(&self) -> usize {
        self.writer.bytes_written() + self.writer.in_progress_size()
    }

    /// Finishes the file, syncs it and renames it into place; returns its path.
    pub(crate) fn close(self) -> Result<PathBuf> {
        let StagedParquet { tmp, path, writer } = self;
        let file = writer
            .into_inner()
            .map_err(|source| Error::Parquet {
                path: tmp.clone(),
                source,
            })?
            .into_file()
            .map_err(|source| Error::Io {
                path: tmp.clone(),
                action: "writing",
                source,
            })?;
        file.sync_all().map_err(|source| Error::Io {
            path: tmp.clone(),
            action: "writing",
            source,
        })?;
        tracekit_schema::fsio::commit(&tmp, &path)?;
        Ok(path)
    }
}

/// What a shard export is: its columns and its size bound.
#[derive(Debug, Clone)]
pub struct ShardOptions {
    size_bound: u64,
    molmoact: bool,
}

impl ShardOptions {
    /// Shards of at most `size_bound` bytes (whole episodes only, so one episode larger than
    /// the bound makes a shard of its own).
    pub fn new(size_bound: u64) -> Self {
        ShardOptions {
            size_bound,
            molmoact: false,
        }
    }

    /// Add MolmoAct's integer trace column, [`TRACE_MOLMOACT`].
    pub fn molmoact(mut self, molmoact: bool) -> Self {
        self.molmoact = molmoact;
        self
    }
}

/// What `manifest.json` says besides the shards: where the episodes come from.
#[derive(Debug, Clone)]
pub struct ShardsSource {
    /// Steps per second.
    pub fps: f64,
    /// Names of the state components.
    pub state_names: Vec<String>,
    /// Names of the action components.
    pub action_names: Vec<String>,
    /// The dataset exported.
    pub source: String,
    /// The seed of its split.
    pub split_seed: u64,
    /// Every task with episodes in the export, by task index.
    pub tasks: Vec<ManifestTask>,
    /// The camera the traces refer to.
    pub trace_camera: Option<String>,
}

impl ShardsSource {
    /// The description of a planned export.
    pub fn of(plan: &Plan) -> Self {
        let meta = plan.meta();
        ShardsSource {
            fps: meta.fps,
            state_names: meta.state_names.clone(),
            action_names: meta.action_names.clone(),
            source: plan.dataset().display().to_string(),
            split_seed: plan.splits().seed,
            tasks: plan.tasks(),
            trace_camera: plan.trace_camera().map(str::to_string),
        }
    }
}

/// The shard being written for one split.
struct OpenShard {
    record: ShardRecord,
    file: StagedParquet,
}

/// Writes the shards of every split, rolling at the size bound, with the statistics of the
/// training episodes; [`ShardWriter::finish`] writes `stats.json` and `manifest.json`.
///
/// Episodes come split by split (a new split closes the open shard).
pub struct ShardWriter {
    root: PathBuf,
    cameras: Vec<ShardCamera>,
    schema: Arc<Schema>,
    props: WriterProperties,
    options: ShardOptions,
    k: usize,
    open: Option<OpenShard>,
    counts: [usize; 3],
    done: Vec<ShardRecord>,
    stats: TrainStats,
}

impl ShardWriter {
    /// Shards of `cameras` (in image-column order) with `k` trace points per step (0: no
    /// trace columns) into the folder `root`.
    pub fn new(root: &Path, cameras: &[ShardCamera], k: usize, options: ShardOptions) -> Self {
        let camera_names: Vec<String> = cameras.iter().map(|c| c.name.clone()).collect();
        let mut schema = shard_schema(&camera_names, k).as_ref().clone();
        if options.molmoact {
            let mut fields: Vec<Field> =
                schema.fields().iter().map(|f| f.as_ref().clone()).collect();
            fields.push(Field::new(
                TRACE_MOLMOACT,
                format::fixed_list(DataType::Int32, 2 * k),
                false,
            ));
            schema = Schema::new(fields);
        }
        let image_cols: Vec<String> = camera_names
            .iter()
            .map(|c| format::image_column(c))
            .collect();
        ShardWriter {
            root: root.to_path_buf(),
            cameras: cameras.to_vec(),
            schema: Arc::new(schema),
            props: writer_properties(&image_cols),
            options,
            k,
            open: None,
            counts: [0; 3],
            done: Vec::new(),
            stats: TrainStats::new(k),
        }
    }

    fn split_slot(split: SplitName) -> usize {
        match split {
            SplitName::Train => 0,
            SplitName::Val => 1,
            SplitName::Unseen => 2,
        }
    }

    /// Appends one episode to its split's current shard (opening the next one at the bound).
    pub fn write(&mut self, d: &EpisodeData) -> Result<()> {
        let approx = d.approx_bytes() as u64;
        let roll = match &self.open {
            Some(s) => {
                s.record.split != d.split
                    || (!s.record.episodes.is_empty()
                        && s.file.size() as u64 + approx > self.options.size_bound)
            }
            None => false,
        };
        if roll {
            self.close()?;
        }
        let batch = shard_batch(&self.schema, d, self.k, self.options.molmoact)?;
        let s = match &mut self.open {
            Some(s) => s,
            None => {
                let slot = Self::split_slot(d.split);
                let file = shard_file(d.split, self.counts[slot]);
                self.counts[slot] += 1;
                let staged = StagedParquet::create(
                    self.root.join(&file),
                    self.schema.clone(),
                    self.props.clone(),
                )?;
                self.open.insert(OpenShard {
                    record: ShardRecord {
                        file,
                        split: d.split,
                        rows: 0,
                        bytes: 0,
                        episodes: Vec::new(),
                    },
                    file: staged,
                })
            }
        };
        s.file.write(&batch)?;
        s.record.episodes.push(ShardEpisode {
            episode_index: d.episode_index,
            task_index: d.task_index,
            row_start: s.record.rows,
            row_count: d.len() as u64,
        });
        s.record.rows += d.len() as u64;
        if d.split == SplitName::Train {
            self.stats.add(d);
        }
        Ok(())
    }

    fn close(&mut self) -> Result<()> {
        let Some(mut s) = self.open.take() else {
            return Ok(());
        };
        let path = s.file.close()?;
        s.record.bytes = file_size(&path)?;
        self.done.push(s.record);
        Ok(())
    }

    /// Closes the last shard and writes `stats.json` and `manifest.json`; returns the manifest.
    pub fn finish(mut self, source: ShardsSource) -> Result<Manifest> {
        self.close()?;
        let manifest = Manifest {
            format: SHARDS_FORMAT.to_string(),
            version: SHARDS_VERSION,
            k: self.k,
            trace_camera: source.trace_camera,
            fps: source.fps,
            cameras: self.cameras,
            state_names: source.state_names,
            action_names: source.action_names,
            source: source.source,
            split_seed: source.split_seed,
            tasks: source.tasks,
            shards: self.done,
        };
        self.stats
            .finish()
            .save(&self.root)
            .map_err(|source| Error::Write {
                file: STATS_JSON,
                source,
            })?;
        manifest.save(&self.root).map_err(|source| Error::Write {
            file: MANIFEST_JSON,
            source,
        })?;
        Ok(manifest)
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
) -> Result<RecordBatch> {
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
    RecordBatch::try_new(schema.clone(), columns).map_err(|source| Error::Rows {
        episode: d.episode_index,
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracekit_schema::annotations::EpisodeTraces;

    fn episode(split: SplitName, episode_index: i64, len: usize) -> EpisodeData {
        let k = 2;
        EpisodeData {
            split,
            episode_index,
            task_index: episode_index % 2,
            frame_index: (0..len as i64).collect(),
            timestamp: (0..len).map(|t| t as f64 / 10.0).collect(),
            time_ns: (0..len as i64).collect(),
            images: Vec::new(),
            state: (0..len * STATE_DIM).map(|v| v as f32).collect(),
            action: vec![0.5; len * ACTION_DIM],
            traces: Some(EpisodeTraces {
                episode_index,
                k,
                px: vec![3.0; 2 * k * len],
                norm: vec![0.25; 2 * k * len],
                frames: vec![0; k * len],
                // The first point of each episode's first step is unknown.
                valid: (0..k * len).map(|i| i != 0).collect(),
            }),
            outside: 0,
        }
    }

    #[test]
    fn shards_roll_at_the_bound_and_the_manifest_gives_every_row_range() {
        let dir = tempfile::tempdir().unwrap();
        // A bound below one episode: every episode makes a shard of its own.
        let mut w = ShardWriter::new(dir.path(), &[], 2, ShardOptions::new(1).molmoact(true));
        for (split, e, len) in [
            (SplitName::Train, 0, 3),
            (SplitName::Train, 1, 4),
            (SplitName::Unseen, 2, 5),
        ] {
            w.write(&episode(split, e, len)).unwrap();
        }
        let source = ShardsSource {
            fps: 10.0,
            state_names: Vec::new(),
            action_names: Vec::new(),
            source: "d".into(),
            split_seed: 7,
            tasks: Vec::new(),
            trace_camera: None,
        };
        let m = w.finish(source).unwrap();
        let files: Vec<&str> = m.shards.iter().map(|s| s.file.as_str()).collect();
        assert_eq!(
            files,
            [
                "train/shard-00000.parquet",
                "train/shard-00001.parquet",
                "unseen/shard-00000.parquet"
            ]
        );
        assert_eq!(Manifest::load(dir.path()).unwrap(), m);
        assert_eq!(m.rows(SplitName::Train), 7);
        for s in &m.shards {
            assert_eq!(
                std::fs::metadata(dir.path().join(&s.file)).unwrap().len(),
                s.bytes
            );
        }
        // Statistics cover the training episodes only, trace points only where valid.
        let stats = tracekit_schema::shards::Stats::load(dir.path()).unwrap();
        assert_eq!(stats.get(format::STATE).unwrap().count[0], 7);
        assert_eq!(stats.get(format::TRACE_PX).unwrap().count, vec![5, 5, 7, 7]);
        // Nothing is left under a temporary name.
        let names: Vec<String> = std::fs::read_dir(dir.path().join("train"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    }

    #[test]
    fn molmoact_traces_are_bins_of_the_normalised_points() {
        let d = episode(SplitName::Train, 0, 1);
        assert_eq!(d.molmoact_trace(), vec![-1, -1, 64, 64]);
    }
}
