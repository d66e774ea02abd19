//! The plan of an export (which episodes, in which order, which cameras at which size, with
//! or without traces), settled before anything is written, and the loading of one episode
//! with everything an exported row needs.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, AsArray, BinaryArray};
use arrow::datatypes::{Float64Type, Int64Type};
use rayon::prelude::*;
use tracekit_schema::annotations::{Annotations, EpisodeTraces, META_NAME};
use tracekit_schema::format::{self, ACTION_DIM, STATE_DIM};
use tracekit_schema::image_array;
use tracekit_schema::shards::{ManifestTask, ShardCamera, SplitName, Splits};
use tracekit_schema::{CameraRole, DatasetMeta, DatasetReader};

use crate::error::{Error, Result, StepsProblem};
use crate::image::crop_resize;

/// MolmoAct's trace coordinates are integers in `[0, MOLMOACT_BINS)`.
pub const MOLMOACT_BINS: u32 = 256;

/// What a [`Plan`] exports: image size, traces, splits.
#[derive(Debug, Clone)]
pub struct PlanOptions {
    image_size: Option<u32>,
    traces: bool,
    splits: Vec<SplitName>,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            image_size: None,
            traces: true,
            splits: SplitName::ALL.to_vec(),
        }
    }
}

impl PlanOptions {
    /// Every split, with traces, images as stored.
    pub fn new() -> Self {
        Self::default()
    }

    /// Centre-crop every image to a square and resize it to `size` x `size` (traces follow);
    /// `None` keeps the images as stored.
    pub fn image_size(mut self, size: Option<u32>) -> Self {
        self.image_size = size;
        self
    }

    /// Export the traces of `annotations/` (the default), or none.
    pub fn traces(mut self, traces: bool) -> Self {
        self.traces = traces;
        self
    }

    /// Only these splits (exported in train, val, unseen order whatever the order here).
    pub fn splits(mut self, splits: &[SplitName]) -> Self {
        self.splits = splits.to_vec();
        self
    }
}

/// What the export writes, settled before the first episode is read.
pub struct Plan {
    dataset: PathBuf,
    reader: DatasetReader,
    splits: Splits,
    annotations: Option<Annotations>,
    k: usize,
    trace_camera: Option<String>,
    cameras: Vec<ShardCamera>,
    image_size: Option<u32>,
    episodes: Vec<(SplitName, i64)>,
}

impl Plan {
    /// Opens the dataset, its `splits.json` and (with traces) its annotations, and checks that
    /// they agree with each other before anything is written.
    pub fn new(dataset: &Path, options: &PlanOptions) -> Result<Plan> {
        let reader = DatasetReader::open(dataset).map_err(|source| Error::OpenDataset {
            path: dataset.to_path_buf(),
            source,
        })?;
        let splits_path = dataset.join(format::SPLITS_JSON);
        if !splits_path.exists() {
            return Err(Error::NoSplits { path: splits_path });
        }
        let splits = Splits::load(dataset).map_err(|source| Error::Read {
            path: splits_path.clone(),
            source,
        })?;
        let mut episodes = Vec::new();
        for split in SplitName::ALL {
            if !options.splits.contains(&split) {
                continue;
            }
            for &e in splits.episodes(split) {
                let record = reader.episode(e).map_err(|_| Error::SplitEpisodeMissing {
                    path: splits_path.clone(),
                    episode: e,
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
                    return Err(Error::SplitsOutdated {
                        path: splits_path,
                        episode: e,
                        task: record.task_index,
                    });
                }
                episodes.push((split, e));
            }
        }
        if episodes.is_empty() {
            return Err(Error::NothingToExport { path: splits_path });
        }

        let meta = reader.meta();
        let (annotations, k, trace_camera) = if options.traces {
            let ann_dir = dataset.join(format::ANNOTATIONS_DIR);
            if !ann_dir.join(META_NAME).exists() {
                return Err(Error::NoAnnotations { path: ann_dir });
            }
            let ann = Annotations::open(dataset).map_err(|source| Error::Read {
                path: ann_dir.clone(),
                source,
            })?;
            let am = ann.meta();
            let camera = meta
                .camera(&am.camera)
                .ok_or_else(|| Error::TraceCameraMissing {
                    path: ann_dir.clone(),
                    camera: am.camera.clone(),
                })?;
            if (camera.width, camera.height) != (am.image_width, am.image_height) {
                return Err(Error::TraceImageSize {
                    path: ann_dir,
                    camera: camera.name.clone(),
                    traces: (am.image_width, am.image_height),
                    image: (camera.width, camera.height),
                });
            }
            for (_, e) in &episodes {
                if am.episode(*e).is_none() {
                    return Err(Error::TraceCount {
                        path: ann.traces_path(),
                        episode: *e,
                        found: 0,
                        steps: reader.episode(*e).map_or(0, |r| r.length as usize),
                    });
                }
            }
            let (k, name) = (am.k, am.camera.clone());
            (Some(ann), k, Some(name))
        } else {
            (None, 0, None)
        };
        let resize = options.image_size;
        if resize == Some(0) {
            return Err(Error::ZeroImageSize);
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
            dataset: dataset.to_path_buf(),
            reader,
            splits,
            annotations,
            k,
            trace_camera,
            cameras,
            image_size: resize,
            episodes,
        })
    }

    /// The dataset folder, as given to [`Plan::new`].
    pub fn dataset(&self) -> &Path {
        &self.dataset
    }

    /// The dataset's `dataset.json`.
    pub fn meta(&self) -> &DatasetMeta {
        self.reader.meta()
    }

    /// The dataset's `splits.json`.
    pub fn splits(&self) -> &Splits {
        &self.splits
    }

    /// Trace points per step; 0 without traces.
    pub fn k(&self) -> usize {
        self.k
    }

    /// The camera the traces refer to.
    pub fn trace_camera(&self) -> Option<&str> {
        self.trace_camera.as_deref()
    }

    /// The cameras as exported (size, encoding, crop), in image-column order.
    pub fn cameras(&self) -> &[ShardCamera] {
        &self.cameras
    }

    /// The side of the exported square images, when they are cropped and resized.
    pub fn image_size(&self) -> Option<u32> {
        self.image_size
    }

    /// Episodes in export order (train, val, unseen; by index within a split).
    pub fn episodes(&self) -> &[(SplitName, i64)] {
        &self.episodes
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
    pub fn load(&self, split: SplitName, episode_index: i64) -> Result<EpisodeData> {
        let record = self
            .reader
            .episode(episode_index)
            .map_err(|source| Error::ReadEpisode {
                episode: episode_index,
                source,
            })?;
        let steps_path = self.reader.dir().join(&record.steps_file);
        let problem = |problem: StepsProblem| Error::Steps {
            path: steps_path.clone(),
            episode: episode_index,
            problem,
        };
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
            .map_err(|source| Error::ReadEpisode {
                episode: episode_index,
                source,
            })?;
        let schema = match batches.first() {
            Some(b) => b.schema(),
            None => return Err(problem(StepsProblem::Empty)),
        };
        let batch =
            arrow::compute::concat_batches(&schema, &batches).map_err(|source| Error::Rows {
                episode: episode_index,
                source,
            })?;
        let n = batch.num_rows();
        let column = |name: &str| -> Result<&ArrayRef> {
            batch
                .column_by_name(name)
                .ok_or_else(|| problem(StepsProblem::MissingColumn(name.to_string())))
        };
        let wrong_type = |column: &str, expected: &'static str| {
            problem(StepsProblem::ColumnType {
                column: column.to_string(),
                expected,
            })
        };
        let frame_index = column(format::FRAME_INDEX)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| wrong_type(format::FRAME_INDEX, "int64"))?
            .values()
            .to_vec();
        if frame_index.iter().enumerate().any(|(i, f)| *f != i as i64) {
            return Err(problem(StepsProblem::FrameOrder(n)));
        }
        let timestamp = column(format::TIMESTAMP)?
            .as_primitive_opt::<Float64Type>()
            .ok_or_else(|| wrong_type(format::TIMESTAMP, "float64"))?
            .values()
            .to_vec();
        let time_ns = column(format::TIME_NS)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| wrong_type(format::TIME_NS, "int64"))?
            .values()
            .to_vec();
        let fixed = |name: &str, width: usize| -> Result<Vec<f32>> {
            let values = tracekit_schema::fixed_f32_values(
                &steps_path,
                column(name)?.as_ref(),
                name,
                width,
            )?;
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(problem(StepsProblem::NotFinite {
                    column: name.to_string(),
                    frame: i / width,
                }));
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
                    .map_err(|source| Error::ReadTraces {
                        episode: episode_index,
                        source,
                    })?;
                if t.len() != n {
                    return Err(Error::TraceCount {
                        path: ann.traces_path(),
                        episode: episode_index,
                        found: t.len(),
                        steps: n,
                    });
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
        if let Some(size) = self.image_size {
            self.resize_episode(&mut data, size, &steps_path)?;
        }
        Ok(data)
    }

    fn resize_episode(&self, data: &mut EpisodeData, size: u32, path: &Path) -> Result<()> {
        for (i, cam) in self.cameras.iter().enumerate() {
            let Some([x0, y0, side, _]) = cam.crop else {
                continue;
            };
            let (bytes, paths) = tracekit_schema::image_columns(
                path,
                &format::image_column(&cam.name),
                data.images[i].as_ref(),
            )?;
            let png = cam.encoding == "png";
            let out: Vec<Vec<u8>> = (0..bytes.len())
                .into_par_iter()
                .map(|row| {
                    crop_resize(bytes.value(row), [x0, y0, side], size, png).map_err(|source| {
                        Error::Image {
                            path: Some(path.to_path_buf()),
                            episode: data.episode_index,
                            frame: row,
                            camera: cam.name.clone(),
                            source: Box::new(source),
                        }
                    })
                })
                .collect::<Result<_>>()?;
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

/// One episode ready to be written: what [`Plan::load`] returns, and what every writer takes.
pub struct EpisodeData {
    /// The split the episode is exported in.
    pub split: SplitName,
    /// The dataset's episode index.
    pub episode_index: i64,
    /// The dataset's task index.
    pub task_index: i64,
    /// `0..len`.
    pub frame_index: Vec<i64>,
    /// Seconds from the episode's start.
    pub timestamp: Vec<f64>,
    /// The recording clock of each step (the dataset's `time_ns`).
    pub time_ns: Vec<i64>,
    /// One struct{bytes, path} array per camera, in manifest order.
    pub images: Vec<ArrayRef>,
    /// Row-major `observation.state`, [`STATE_DIM`] values per step.
    pub state: Vec<f32>,
    /// Row-major `action`, [`ACTION_DIM`] values per step.
    pub action: Vec<f32>,
    /// The episode's traces (in exported image pixels), unless exported without.
    pub traces: Option<EpisodeTraces>,
    /// Trace points invalidated because the crop cut them off.
    pub outside: usize,
}

impl EpisodeData {
    /// Steps.
    pub fn len(&self) -> usize {
        self.frame_index.len()
    }

    /// Whether the episode has no steps.
    pub fn is_empty(&self) -> bool {
        self.frame_index.is_empty()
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

#[cfg(test)]
mod tests {
    use super::*;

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
