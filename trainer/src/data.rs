//! Loading training shards into memory: per episode the normalised state, action and trace
//! rows, and the frozen encoder's features of a fixed set of frames.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow::array::{
    Array, ArrayRef, AsArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array,
    RecordBatch,
};
use arrow::datatypes::{DataType, Float32Type, Int64Type};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rayon::prelude::*;

use crate::encoder::PatchEncoder;
use tracekit_schema::shards::ShardRecord;

use crate::error::{ColumnProblem, EpisodeProblem};
use crate::manifest::{Manifest, Normaliser, Split, Stats, normaliser};
use crate::{Error, Result};

/// Components of a state: end-effector position xyz (m), orientation quaternion xyzw, gripper
/// closure (0 open, 1 closed).
pub const STATE_DIM: usize = 8;
/// Components of an action: delta position xyz (m), delta rotation axis-angle (rad), gripper
/// command.
pub const ACTION_DIM: usize = 7;

/// One episode, ready for sequence building. Buffers are row-major, one row per step.
#[derive(Clone, Debug)]
pub struct EpisodeData {
    /// The dataset's episode index.
    pub episode_index: i64,
    /// The dataset's task index.
    pub task_index: i64,
    /// The split of the shards the episode is in.
    pub split: Split,
    /// Number of steps.
    pub len: usize,
    /// [len, 8], normalised.
    pub state: Vec<f32>,
    /// [len, 7], normalised.
    pub action: Vec<f32>,
    /// [len, 2K], normalised; 0 at invalid points.
    pub trace: Vec<f32>,
    /// [len, K]
    pub trace_valid: Vec<bool>,
    /// Frames whose image features are cached, ascending.
    pub feature_frames: Vec<usize>,
    /// [feature_frames.len(), feature_tokens, feature_dim]
    pub features: Vec<f32>,
}

/// Everything the trainer needs from a shard directory.
#[derive(Clone, Debug)]
pub struct TrainingData {
    /// The shard directory.
    pub source: PathBuf,
    /// Points per trace.
    pub k: usize,
    /// Patch features per step, over all cameras.
    pub feature_tokens: usize,
    /// Values per patch feature.
    pub feature_dim: usize,
    /// Every episode of every split, in manifest order.
    pub episodes: Vec<EpisodeData>,
    /// task_index -> language label.
    pub tasks: BTreeMap<i64, String>,
    /// The normalisation of `trace_norm`, to express trace errors in image units.
    pub trace_normaliser: Normaliser,
    /// Third-view image size (width, height) in pixels, when the manifest gives it.
    pub trace_image_size: Option<(u32, u32)>,
    /// The normalisation of states and actions (closed-loop rollouts apply and undo them).
    pub state_normaliser: Normaliser,
    /// The normalisation of actions.
    pub action_normaliser: Normaliser,
    /// Per camera of the shards, in feature order: its role (`third_view`, `wrist`) and the
    /// frozen encoder its images went through.
    pub cameras: Vec<(String, PatchEncoder)>,
}

impl TrainingData {
    /// Indices of the episodes of `split`.
    pub(crate) fn episodes_of(&self, split: Split) -> Vec<usize> {
        (0..self.episodes.len())
            .filter(|&i| self.episodes[i].split == split)
            .collect()
    }

    /// The feature row of `frame` (the nearest cached frame at or before it).
    pub(crate) fn feature_slot(&self, episode: usize, frame: usize) -> usize {
        let frames = &self.episodes[episode].feature_frames;
        match frames.binary_search(&frame) {
            Ok(i) => i,
            Err(0) => 0,
            Err(i) => i - 1,
        }
    }
}

/// How shards are turned into [`TrainingData`].
#[derive(Clone, Debug)]
pub(crate) struct LoadOptions {
    feature_dim: usize,
    frames_per_episode: usize,
    encoder_seed: u64,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self::new()
    }
}

impl LoadOptions {
    pub(crate) fn new() -> Self {
        Self {
            feature_dim: 32,
            frames_per_episode: 32,
            encoder_seed: 0x7ace,
        }
    }

    /// How many evenly spaced frames of each episode get image features (the frames that
    /// training sequences are drawn from); the numeric columns are kept for every frame.
    pub(crate) fn frames_per_episode(mut self, n: usize) -> Self {
        self.frames_per_episode = n.max(2);
        self
    }

    /// Reads the shards in `dir`.
    pub(crate) fn load(&self, dir: &Path) -> Result<TrainingData> {
        load(dir, self)
    }
}

/// Evenly spaced frames 0..len-1, at most `count` of them.
pub(crate) fn spaced_frames(len: usize, count: usize) -> Vec<usize> {
    if len <= count {
        return (0..len).collect();
    }
    let mut out: Vec<usize> = (0..count)
        .map(|i| (i * (len - 1) + (count - 1) / 2) / (count - 1))
        .collect();
    out.dedup();
    out
}

fn load(dir: &Path, options: &LoadOptions) -> Result<TrainingData> {
    let manifest = Manifest::load(dir)?;
    let stats = Stats::load(dir)?;
    let k = manifest.k;
    if k == 0 {
        return Err(Error::NoTraces {
            path: dir.join(tracekit_schema::shards::MANIFEST_JSON),
        });
    }
    if manifest.cameras.is_empty() {
        return Err(Error::NoCameras {
            path: dir.join(tracekit_schema::shards::MANIFEST_JSON),
        });
    }
    let state_norm = normaliser(&stats, dir, "observation.state", STATE_DIM)?;
    let action_norm = normaliser(&stats, dir, "action", ACTION_DIM)?;
    let trace_norm = normaliser(&stats, dir, "trace_norm", 2 * k)?;
    // One frozen encoder per camera: the wrist view is encoded more coarsely.
    let encoders: Vec<PatchEncoder> = manifest
        .cameras
        .iter()
        .enumerate()
        .map(|(i, camera)| {
            let seed = options.encoder_seed + i as u64;
            if camera.role == "wrist" {
                PatchEncoder::coarse(options.feature_dim, seed)
            } else {
                PatchEncoder::new(options.feature_dim, seed)
            }
        })
        .collect();
    let feature_tokens = encoders.iter().map(PatchEncoder::patches).sum();
    let mut episodes = Vec::new();
    for shard in &manifest.shards {
        let loaded = load_shard(dir, shard, &manifest, options, &encoders)?;
        for mut ep in loaded {
            state_norm.apply(&mut ep.state);
            action_norm.apply(&mut ep.action);
            trace_norm.apply(&mut ep.trace);
            for (v, valid) in ep
                .trace
                .chunks_exact_mut(2)
                .zip(ep.trace_valid.iter().copied())
            {
                if !valid {
                    v.fill(0.0);
                }
            }
            episodes.push(ep);
        }
    }
    tracing::info!(
        episodes = episodes.len(),
        shards = manifest.shards.len(),
        "loaded training shards from {}",
        dir.display()
    );
    let trace_camera = manifest
        .trace_camera()
        .or_else(|| manifest.cameras.iter().find(|c| c.role == "third_view"))
        .map(|c| (c.width, c.height));
    Ok(TrainingData {
        source: dir.to_path_buf(),
        k,
        feature_tokens,
        feature_dim: options.feature_dim,
        episodes,
        tasks: manifest
            .tasks
            .iter()
            .map(|t| (t.task_index, t.task.clone()))
            .collect(),
        trace_normaliser: trace_norm,
        trace_image_size: trace_camera,
        state_normaliser: state_norm,
        action_normaliser: action_norm,
        cameras: manifest
            .cameras
            .iter()
            .map(|c| c.role.clone())
            .zip(encoders)
            .collect(),
    })
}

struct Columns {
    episode: Int64Array,
    state: Float32Array,
    action: Float32Array,
    trace: FixedSizeListArray,
    valid: FixedSizeListArray,
    images: Vec<ArrayRef>,
}

fn column<'a>(batch: &'a RecordBatch, path: &Path, name: &str) -> Result<&'a ArrayRef> {
    batch.column_by_name(name).ok_or_else(|| Error::Column {
        path: path.to_path_buf(),
        column: name.to_string(),
        problem: ColumnProblem::Missing,
    })
}

fn fixed_f32(
    batch: &RecordBatch,
    path: &Path,
    name: &str,
    width: usize,
) -> Result<(FixedSizeListArray, Float32Array)> {
    let bad = |problem: ColumnProblem| Error::Column {
        path: path.to_path_buf(),
        column: name.to_string(),
        problem,
    };
    let list = column(batch, path, name)?
        .as_fixed_size_list_opt()
        .ok_or_else(|| bad(ColumnProblem::Type("a fixed-size list of float32".into())))?
        .clone();
    if list.value_length() as usize != width {
        return Err(bad(ColumnProblem::Width {
            found: list.value_length() as usize,
            expected: width,
        }));
    }
    let values = list
        .values()
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| bad(ColumnProblem::Type("float32 values".into())))?
        .clone();
    Ok((list, values))
}

fn read_columns(path: &Path, manifest: &Manifest) -> Result<Columns> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let pq = |source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq)?;
    let image_columns: Vec<String> = manifest
        .cameras
        .iter()
        .map(|c| format!("observation.images.{}", c.name))
        .collect();
    let mut wanted: Vec<String> = [
        "episode_index",
        "observation.state",
        "action",
        "trace_norm",
        "trace_valid",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    wanted.extend(image_columns.iter().cloned());
    let schema = builder.schema().clone();
    let mut roots = Vec::new();
    for name in &wanted {
        let idx = schema.index_of(name).map_err(|_| Error::Column {
            path: path.to_path_buf(),
            column: name.clone(),
            problem: ColumnProblem::Missing,
        })?;
        roots.push(idx);
    }
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder.with_projection(mask).build().map_err(pq)?;
    let mut batches = Vec::new();
    for batch in reader {
        batches.push(batch.map_err(|source| Error::Arrow {
            path: path.to_path_buf(),
            source,
        })?);
    }
    let projected = match batches.first() {
        Some(b) => b.schema(),
        None => {
            return Err(Error::Column {
                path: path.to_path_buf(),
                column: "episode_index".into(),
                problem: ColumnProblem::NoRows,
            });
        }
    };
    let batch =
        arrow::compute::concat_batches(&projected, &batches).map_err(|source| Error::Arrow {
            path: path.to_path_buf(),
            source,
        })?;
    let episode = column(&batch, path, "episode_index")?
        .as_primitive_opt::<Int64Type>()
        .ok_or_else(|| Error::Column {
            path: path.to_path_buf(),
            column: "episode_index".into(),
            problem: ColumnProblem::Type("int64".into()),
        })?
        .clone();
    let (_, state) = fixed_f32(&batch, path, "observation.state", STATE_DIM)?;
    let (_, action) = fixed_f32(&batch, path, "action", ACTION_DIM)?;
    let (trace, _) = fixed_f32(&batch, path, "trace_norm", 2 * manifest.k)?;
    let valid = column(&batch, path, "trace_valid")?
        .as_fixed_size_list_opt()
        .filter(|l| l.value_length() as usize == manifest.k && l.value_type() == DataType::Boolean)
        .ok_or_else(|| Error::Column {
            path: path.to_path_buf(),
            column: "trace_valid".into(),
            problem: ColumnProblem::Type(format!("a fixed-size list of {} booleans", manifest.k)),
        })?
        .clone();
    let mut images = Vec::new();
    for name in &image_columns {
        images.push(column(&batch, path, name)?.clone());
    }
    Ok(Columns {
        episode,
        state,
        action,
        trace,
        valid,
        images,
    })
}

/// The encoded bytes of row `row` of an image column (struct{bytes, path} or plain binary).
fn image_bytes(array: &ArrayRef, row: usize) -> Option<&[u8]> {
    if array.is_null(row) {
        return None;
    }
    let bytes: &ArrayRef = match array.as_struct_opt() {
        Some(s) => s.column_by_name("bytes")?,
        None => array,
    };
    if bytes.is_null(row) {
        return None;
    }
    if let Some(b) = bytes.as_binary_opt::<i32>() {
        return Some(b.value(row));
    }
    if let Some(b) = bytes.as_binary_opt::<i64>() {
        return Some(b.value(row));
    }
    bytes.as_binary_view_opt().map(|b| b.value(row))
}

fn load_shard(
    dir: &Path,
    shard: &ShardRecord,
    manifest: &Manifest,
    options: &LoadOptions,
    encoders: &[PatchEncoder],
) -> Result<Vec<EpisodeData>> {
    let path = dir.join(&shard.file);
    let cols = read_columns(&path, manifest)?;
    let rows = cols.episode.len();
    if rows as u64 != shard.rows {
        return Err(Error::ShardRows {
            path: dir.join(tracekit_schema::shards::MANIFEST_JSON),
            shard: shard.file.clone(),
            rows,
            expected: shard.rows,
        });
    }
    let k = manifest.k;
    let trace_values = cols
        .trace
        .values()
        .as_primitive_opt::<Float32Type>()
        .cloned()
        .unwrap_or_else(|| Float32Array::from(Vec::<f32>::new()));
    let valid_values: BooleanArray = cols.valid.values().as_boolean().clone();
    let mut episodes = Vec::with_capacity(shard.episodes.len());
    let mut jobs = Vec::new();
    for (slot, ep) in shard.episodes.iter().enumerate() {
        let bad = |problem: EpisodeProblem| Error::Episode {
            path: path.clone(),
            episode: ep.episode_index,
            problem,
        };
        if ep.row_count == 0 {
            return Err(bad(EpisodeProblem::NoSteps));
        }
        let (row_start, row_count) = (ep.row_start as usize, ep.row_count as usize);
        if row_start + row_count > rows {
            return Err(bad(EpisodeProblem::RowsOutside {
                start: row_start,
                end: row_start + row_count,
                rows,
            }));
        }
        let range = row_start..row_start + row_count;
        if let Some(r) = range
            .clone()
            .find(|&r| cols.episode.is_null(r) || cols.episode.value(r) != ep.episode_index)
        {
            return Err(bad(EpisodeProblem::OtherEpisode {
                row: r,
                found: (!cols.episode.is_null(r)).then(|| cols.episode.value(r)),
            }));
        }
        let state = cols.state.values()[row_start * STATE_DIM..range.end * STATE_DIM].to_vec();
        let action = cols.action.values()[row_start * ACTION_DIM..range.end * ACTION_DIM].to_vec();
        if let Some(i) = state.iter().position(|v| !v.is_finite()) {
            return Err(bad(EpisodeProblem::NotFinite {
                column: "observation.state",
                row: row_start + i / STATE_DIM,
            }));
        }
        if let Some(i) = action.iter().position(|v| !v.is_finite()) {
            return Err(bad(EpisodeProblem::NotFinite {
                column: "action",
                row: row_start + i / ACTION_DIM,
            }));
        }
        let mut trace = Vec::with_capacity(row_count * 2 * k);
        let mut trace_valid = Vec::with_capacity(row_count * k);
        for r in range.clone() {
            let row_ok = !cols.trace.is_null(r) && !cols.valid.is_null(r);
            for p in 0..k {
                let x = trace_values.value(r * 2 * k + 2 * p);
                let y = trace_values.value(r * 2 * k + 2 * p + 1);
                let v = row_ok
                    && valid_values.value(r * k + p)
                    && !trace_values.is_null(r * 2 * k + 2 * p)
                    && x.is_finite()
                    && y.is_finite();
                trace.push(if v { x } else { 0.0 });
                trace.push(if v { y } else { 0.0 });
                trace_valid.push(v);
            }
        }
        let feature_frames = spaced_frames(row_count, options.frames_per_episode);
        for (i, &f) in feature_frames.iter().enumerate() {
            for cam in 0..manifest.cameras.len() {
                jobs.push((slot, i, cam, row_start + f, ep.episode_index, f));
            }
        }
        episodes.push(EpisodeData {
            episode_index: ep.episode_index,
            task_index: ep.task_index,
            split: shard.split,
            len: row_count,
            state,
            action,
            trace,
            trace_valid,
            features: Vec::new(),
            feature_frames,
        });
    }
    let fdim = options.feature_dim;
    // Offset of each camera's patches within a frame's features.
    let mut offsets = Vec::with_capacity(encoders.len());
    let mut per_frame = 0;
    for e in encoders {
        offsets.push(per_frame);
        per_frame += e.patches() * fdim;
    }
    let encoded: Vec<Vec<f32>> = jobs
        .par_iter()
        .map(|&(_, _, cam, row, episode, frame)| {
            let camera = || manifest.cameras[cam].name.clone();
            let bytes = image_bytes(&cols.images[cam], row).ok_or_else(|| Error::NoImage {
                path: path.clone(),
                episode,
                frame: frame as i64,
                camera: camera(),
            })?;
            let img = image::load_from_memory(bytes).map_err(|source| Error::Image {
                path: path.clone(),
                episode,
                frame: frame as i64,
                camera: camera(),
                source: Box::new(source),
            })?;
            Ok(encoders[cam].encode(&img.to_rgb8()))
        })
        .collect::<Result<_>>()?;
    for ep in &mut episodes {
        ep.features = vec![0.0; ep.feature_frames.len() * per_frame];
    }
    for (&(slot, i, cam, ..), feats) in jobs.iter().zip(encoded) {
        let ep = &mut episodes[slot];
        let start = i * per_frame + offsets[cam];
        ep.features[start..start + feats.len()].copy_from_slice(&feats);
    }
    Ok(episodes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaced_frames_cover_both_ends() {
        assert_eq!(spaced_frames(5, 10), vec![0, 1, 2, 3, 4]);
        let f = spaced_frames(100, 5);
        assert_eq!(f.len(), 5);
        assert_eq!(f[0], 0);
        assert_eq!(*f.last().unwrap(), 99);
        assert!(f.windows(2).all(|w| w[0] < w[1]));
    }
}
