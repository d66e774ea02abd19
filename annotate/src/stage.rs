//! The annotation stage: episodes in parallel, resumable, sharded, merged.
//!
//! [`annotate`] runs a [`PointMethod`] over the selected episodes of a dataset (rayon, one
//! episode per task), checks each episode's points ([`crate::quality`]) and keeps every
//! finished episode as its own small Parquet file in a work folder. When all are done it
//! builds the traces ([`crate::trace`]) and writes the annotation files in one go
//! ([`tracekit_schema::annotations::AnnotationsWriter`]), then removes the work folder.
//!
//! ```text
//! DATASET/annotations/
//!   points.parquet traces.parquet annotation.json     a whole (unsharded or merged) run
//!   work/                                             an unfinished run:
//!     settings.json                                   method, K, camera, quality thresholds
//!     ep-00000042.parquet                             one finished episode (points + quality)
//!   shard-00001-of-00003/                             shard 1 of 3 (`--shard 1/3`):
//!     points.parquet traces.parquet annotation.json   its episodes only
//!     shard.json                                      which shard, the whole selection
//!     work/                                           while it runs
//! ```
//!
//! - **Resume**: each episode file is written under a temporary name and renamed, so it is
//!   complete or absent. A new run with the same `settings.json` keeps the episode files that
//!   load and match the dataset, and redoes the rest; with other settings the work folder is
//!   started afresh. The final files are only replaced at the very end
//!   (`AnnotationsWriter::finish`), so killing a run at any moment leaves the previous
//!   annotations (complete), no annotations, or the new ones.
//! - **Shards**: `--shard I/N` takes the episodes at positions `I, I+N, I+2N, ..` of the
//!   selection and writes its own folder; [`merge`] checks that all N folders are there, agree
//!   on the settings and the selection, and cover it exactly once, then streams them into the
//!   dataset's annotation files. Both paths write episode by episode through the same writer,
//!   so a merged run's files are byte-identical to a single run's.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tracekit_schema::annotations::{
    self, AnnotationMeta, Annotations, AnnotationsWriter, EpisodePoints, EpisodeQuality,
};
use tracekit_schema::format::ANNOTATIONS_DIR;
use tracekit_schema::{CameraMeta, DatasetReader, Progress, Step, StepProjection};

use crate::error::{Error, MergeProblem, Result, StaleProblem};
use crate::method::{EpisodeInput, PointMethod};
use crate::quality::{QualityOptions, check_episode};
use crate::trace::{build_traces, check_points};

const WORK_DIR: &str = "work";
const SETTINGS_JSON: &str = "settings.json";
const SHARD_JSON: &str = "shard.json";
const QUALITY_KEY: &str = "tracekit.quality";

/// One of N parts of a run (`--shard I/N`); the folder prefix of an annotation shard.
pub use tracekit_schema::Shard;
const SHARD_PREFIX: &str = "shard";

/// Settings of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct StageOptions {
    /// Points per trace (K).
    pub points: usize,
    /// The camera to annotate; default: the first third-view camera.
    pub camera: Option<String>,
    /// The episodes to annotate; default: all.
    pub episodes: Option<Vec<i64>>,
    /// Only this part of the selection.
    pub shard: Option<Shard>,
    /// Thresholds of the quality checks.
    pub quality: QualityOptions,
    /// Worker threads; default: rayon's (all cores).
    pub threads: Option<usize>,
}

impl Default for StageOptions {
    fn default() -> Self {
        Self {
            points: tracekit_schema::format::DEFAULT_TRACE_POINTS,
            camera: None,
            episodes: None,
            shard: None,
            quality: QualityOptions::default(),
            threads: None,
        }
    }
}

impl StageOptions {
    /// K = 5, the first third-view camera, every episode, default quality checks.
    pub fn new() -> Self {
        Self::default()
    }
    /// Points per trace (K, 2 to [`crate::MAX_TRACE_POINTS`]).
    pub fn points(mut self, k: usize) -> Self {
        self.points = k;
        self
    }
    /// The camera to annotate.
    pub fn camera(mut self, name: impl Into<String>) -> Self {
        self.camera = Some(name.into());
        self
    }
    /// Only these episodes.
    pub fn episodes(mut self, episodes: Vec<i64>) -> Self {
        self.episodes = Some(episodes);
        self
    }
    /// Only this part of the selection.
    pub fn shard(mut self, shard: Shard) -> Self {
        self.shard = Some(shard);
        self
    }
    /// Thresholds of the quality checks.
    pub fn quality(mut self, quality: QualityOptions) -> Self {
        self.quality = quality;
        self
    }
    /// Worker threads (episodes in parallel).
    pub fn threads(mut self, threads: usize) -> Self {
        self.threads = Some(threads);
        self
    }
}

/// What a run (or a merge) did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Where the annotation files are.
    pub output: PathBuf,
    /// The method's name (`projection`, `model`, ...).
    pub method: String,
    /// Points per trace.
    pub k: usize,
    /// The annotated camera.
    pub camera: String,
    /// The shard this run was, if any.
    pub shard: Option<Shard>,
    /// Episodes annotated.
    pub episodes: usize,
    /// Episodes taken over from an interrupted run.
    pub resumed_episodes: usize,
    /// Frames annotated.
    pub frames: u64,
    /// Frames with a gripper pixel (including filled ones).
    pub valid_frames: u64,
    /// `valid_frames / frames`.
    pub valid_fraction: f64,
    /// Frames whose pixel was filled by interpolation.
    pub filled_frames: u64,
    /// Frames whose pixel fell outside the image.
    pub outside_frames: u64,
    /// Frames dropped as jumps.
    pub jump_frames: u64,
    /// Frames below the confidence threshold.
    pub low_confidence_frames: u64,
    /// Flagged episodes and their flags.
    pub flagged: BTreeMap<i64, Vec<String>>,
}

impl Summary {
    fn from_meta(
        output: PathBuf,
        meta: &AnnotationMeta,
        shard: Option<Shard>,
        resumed: usize,
    ) -> Self {
        let sum = |f: &dyn Fn(&EpisodeQuality) -> usize| {
            meta.episodes.iter().map(|q| f(q) as u64).sum::<u64>()
        };
        let frames = sum(&|q| q.frames.max(0) as usize);
        let valid_frames = sum(&|q| q.valid.max(0) as usize);
        Self {
            output,
            method: meta.method.clone(),
            k: meta.k,
            camera: meta.camera.clone(),
            shard,
            episodes: meta.episodes.len(),
            resumed_episodes: resumed,
            frames,
            valid_frames,
            valid_fraction: if frames == 0 {
                0.0
            } else {
                valid_frames as f64 / frames as f64
            },
            filled_frames: sum(&|q| q.filled_frames.len()),
            outside_frames: sum(&|q| q.outside_frames.len()),
            jump_frames: sum(&|q| q.jump_frames.len()),
            low_confidence_frames: sum(&|q| q.low_confidence_frames.len()),
            flagged: meta
                .episodes
                .iter()
                .filter(|q| q.flagged())
                .map(|q| {
                    (
                        q.episode_index,
                        q.flag_names().into_iter().map(str::to_string).collect(),
                    )
                })
                .collect(),
        }
    }
}

/// What must agree for work files to be reused and shards to be merged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Settings {
    method: String,
    method_info: serde_json::Value,
    k: usize,
    camera: String,
    image_width: u32,
    image_height: u32,
    fitted_camera: Option<tracekit_schema::Camera>,
    quality: QualityOptions,
}

/// What a shard folder says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ShardInfo {
    shard: Shard,
    /// The whole run's selection (all shards).
    selection: Vec<i64>,
}

/// The camera to annotate and its index in `dataset.json`.
pub(crate) fn pick_camera<'a>(
    reader: &'a DatasetReader,
    name: Option<&str>,
) -> Result<(usize, &'a CameraMeta)> {
    let meta = reader.meta();
    let found = match name {
        Some(name) => meta.cameras.iter().position(|c| c.name == name),
        None => meta.third_view_index(),
    };
    found
        .map(|i| (i, &meta.cameras[i]))
        .ok_or_else(|| match name {
            Some(name) => Error::NoCamera {
                dataset: reader.dir().to_path_buf(),
                camera: name.to_string(),
                cameras: meta.camera_names(),
            },
            None => Error::NoThirdView {
                dataset: reader.dir().to_path_buf(),
                cameras: meta.camera_names(),
            },
        })
}

/// The camera a run annotates: the one named, else the first third-view camera.
pub fn camera_of<'a>(reader: &'a DatasetReader, name: Option<&str>) -> Result<&'a CameraMeta> {
    pick_camera(reader, name).map(|(_, c)| c)
}

fn io<T>(path: &Path, result: std::io::Result<T>) -> Result<T> {
    result.map_err(|e| Error::io(path, e))
}

fn episode_file(work: &Path, episode: i64) -> PathBuf {
    work.join(format!("ep-{episode:08}.parquet"))
}

/// Annotates the selected episodes of `reader`'s dataset with `method`.
pub fn annotate(
    reader: &DatasetReader,
    method: &dyn PointMethod,
    options: &StageOptions,
    progress: &dyn Progress,
) -> Result<Summary> {
    check_points(options.points)?;
    let (camera_index, camera) = pick_camera(reader, options.camera.as_deref())?;
    let selection = select(reader, options.episodes.as_deref())?;
    let mine: Vec<i64> = match options.shard {
        Some(shard) => selection
            .iter()
            .enumerate()
            .filter(|(i, _)| i % shard.count == shard.index)
            .map(|(_, e)| *e)
            .collect(),
        None => selection.clone(),
    };
    let annotations_dir = reader.dir().join(ANNOTATIONS_DIR);
    let out_dir = match options.shard {
        Some(shard) => annotations_dir.join(shard.dir_name(SHARD_PREFIX)),
        None => annotations_dir.clone(),
    };
    let work = out_dir.join(WORK_DIR);
    let settings = Settings {
        method: method.name().to_string(),
        method_info: method.info(),
        k: options.points,
        camera: camera.name.clone(),
        image_width: camera.width,
        image_height: camera.height,
        fitted_camera: method.fitted_camera(),
        quality: options.quality.clone(),
    };
    // Settings go through JSON once on every path, so that a merged run carries exactly the
    // numbers a single run does.
    let settings = prepare_work(&work, &settings)?;

    // Resume: keep the episode files that load completely and fit the dataset.
    let resumed: BTreeSet<i64> = mine
        .iter()
        .copied()
        .filter(|e| load_episode(reader, &work, *e, &settings).is_ok())
        .collect();
    if !resumed.is_empty() {
        tracing::info!(
            episodes = resumed.len(),
            dir = %work.display(),
            "resuming: finished episodes kept"
        );
    }
    let todo: Vec<i64> = mine
        .iter()
        .copied()
        .filter(|e| !resumed.contains(e))
        .collect();
    progress.start(mine.len() as u64, resumed.len() as u64);

    let failed = AtomicBool::new(false);
    let one = |episode: &i64| {
        let steps = read_episode(reader, method, camera, *episode)?;
        annotate_episode(
            reader,
            method,
            camera_index,
            camera,
            *episode,
            steps,
            &settings,
            &work,
        )
        .inspect(|()| progress.advance(1))
    };
    if method.needs_images() {
        // Image methods parallelise inside an episode (decoding, batched inference) and may
        // block while they wait for that work; running them on a pool worker could starve
        // the pool they wait for. Episodes go one after another on this thread instead,
        // while a second thread reads the next episode's steps (images included).
        std::thread::scope(|scope| -> Result<()> {
            let (tx, rx) = std::sync::mpsc::sync_channel(1);
            let todo = &todo;
            scope.spawn(move || {
                for episode in todo {
                    if tx
                        .send(read_episode(reader, method, camera, *episode))
                        .is_err()
                    {
                        return;
                    }
                }
            });
            for (episode, steps) in todo.iter().zip(rx) {
                annotate_episode(
                    reader,
                    method,
                    camera_index,
                    camera,
                    *episode,
                    steps?,
                    &settings,
                    &work,
                )?;
                progress.advance(1);
            }
            Ok(())
        })?;
    } else {
        annotate_parallel(&todo, options.threads, &failed, &one)?;
    }

    // Combine, in episode order, through the one writer every path uses.
    let mut writer = AnnotationsWriter::create(&out_dir, meta_of(&settings))?;
    for episode in &mine {
        let (points, quality) = load_episode(reader, &work, *episode, &settings)?;
        let traces = build_traces(
            *episode,
            &points.point_px,
            settings.k,
            settings.image_width,
            settings.image_height,
        )?;
        writer.write_episode(&points, &traces, quality)?;
    }
    let meta = writer.finish()?;
    if let Some(shard) = options.shard {
        let info = ShardInfo { shard, selection };
        write_json(&out_dir.join(SHARD_JSON), &info)?;
    }
    io(&work, std::fs::remove_dir_all(&work))?;
    Ok(Summary::from_meta(
        out_dir,
        &meta,
        options.shard,
        resumed.len(),
    ))
}

/// Episodes in parallel (rayon; a pool of `threads` if given); stops at the first error.
fn annotate_parallel(
    todo: &[i64],
    threads: Option<usize>,
    failed: &AtomicBool,
    one: &(dyn Fn(&i64) -> Result<()> + Sync),
) -> Result<()> {
    let run = || {
        todo.par_iter().try_for_each(|episode| {
            if failed.load(Ordering::Relaxed) {
                return Ok(());
            }
            let result = one(episode);
            if result.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            result
        })
    };
    match threads {
        Some(threads) => rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|source| Error::ThreadPool { threads, source })?
            .install(run),
        None => run(),
    }
}

fn meta_of(settings: &Settings) -> AnnotationMeta {
    let mut meta = AnnotationMeta::new(
        &settings.method,
        settings.k,
        &settings.camera,
        settings.image_width,
        settings.image_height,
    );
    meta.method_info = settings.method_info.clone();
    meta.fitted_camera = settings.fitted_camera;
    meta.quality_options = serde_json::to_value(&settings.quality).unwrap_or_default();
    meta
}

pub(crate) fn select(reader: &DatasetReader, episodes: Option<&[i64]>) -> Result<Vec<i64>> {
    let all: BTreeSet<i64> = reader.episodes().iter().map(|e| e.episode_index).collect();
    match episodes {
        None => Ok(all.into_iter().collect()),
        Some(list) => {
            let mut out = BTreeSet::new();
            for e in list {
                if !all.contains(e) {
                    return Err(Error::NoEpisode {
                        dataset: reader.dir().to_path_buf(),
                        episode: *e,
                    });
                }
                out.insert(*e);
            }
            Ok(out.into_iter().collect())
        }
    }
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    Ok(tracekit_schema::fsio::save_json(path, value)?)
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    Ok(tracekit_schema::fsio::load_json(path)?)
}

/// Opens the work folder for `settings`, clearing it when it holds another run's work.
/// Returns the settings as read back from `settings.json`.
fn prepare_work(work: &Path, settings: &Settings) -> Result<Settings> {
    let path = work.join(SETTINGS_JSON);
    if work.is_dir() {
        match read_json::<Settings>(&path) {
            Ok(old) if &old == settings || roundtrip(settings).is_ok_and(|s| s == old) => {
                return Ok(old);
            }
            _ => {
                tracing::warn!(dir = %work.display(), "unfinished run with other settings: starting afresh");
                io(work, std::fs::remove_dir_all(work))?;
            }
        }
    }
    io(work, std::fs::create_dir_all(work))?;
    write_json(&path, settings)?;
    read_json(&path)
}

fn roundtrip(settings: &Settings) -> Result<Settings> {
    let json = |source| Error::Json {
        path: PathBuf::from(SETTINGS_JSON),
        source,
    };
    let text = serde_json::to_string(settings).map_err(json)?;
    serde_json::from_str(&text).map_err(json)
}

/// A finished episode's file, if it loads completely and fits the dataset and the settings.
fn load_episode(
    reader: &DatasetReader,
    work: &Path,
    episode: i64,
    settings: &Settings,
) -> Result<(EpisodePoints, EpisodeQuality)> {
    let path = episode_file(work, episode);
    let (points, camera, method, kv) = annotations::read_episode_points(&path)?;
    let stale = |problem: StaleProblem| Error::StaleEpisode {
        path: path.clone(),
        problem,
    };
    let record = reader.episode(episode)?;
    if points.episode_index != episode || points.len() as i64 != record.length {
        return Err(stale(StaleProblem::Frames {
            found: points.episode_index,
            found_frames: points.len(),
            episode,
            frames: record.length,
        }));
    }
    if camera != settings.camera || method != settings.method {
        return Err(stale(StaleProblem::Settings));
    }
    let quality: EpisodeQuality = kv
        .get(QUALITY_KEY)
        .and_then(|q| serde_json::from_str(q).ok())
        .ok_or_else(|| stale(StaleProblem::NoQuality))?;
    if quality.episode_index != episode || quality.frames != record.length {
        return Err(stale(StaleProblem::OtherQuality));
    }
    Ok((points, quality))
}

/// The steps of `episode`, with `camera`'s images when `method` needs them.
fn read_episode(
    reader: &DatasetReader,
    method: &dyn PointMethod,
    camera: &CameraMeta,
    episode: i64,
) -> Result<Vec<Step>> {
    let projection = if method.needs_images() {
        StepProjection::cameras(&[camera.name.as_str()])
    } else {
        StepProjection::without_images()
    };
    Ok(reader.read_steps(episode, &projection)?)
}

#[allow(clippy::too_many_arguments)]
fn annotate_episode(
    reader: &DatasetReader,
    method: &dyn PointMethod,
    camera_index: usize,
    camera: &CameraMeta,
    episode: i64,
    steps: Vec<Step>,
    settings: &Settings,
    work: &Path,
) -> Result<()> {
    let record = reader.episode(episode)?;
    if steps.is_empty() {
        return Err(Error::EmptyEpisode { episode });
    }
    if steps.len() as i64 != record.length {
        return Err(Error::StepCount {
            path: reader.dir().join(&record.steps_file),
            episode,
            steps: steps.len(),
            length: record.length,
        });
    }
    let frame_indices: Vec<i64> = (0..steps.len() as i64).collect();
    let input = EpisodeInput {
        record,
        camera,
        camera_index,
        steps: &steps,
        frame_indices: &frame_indices,
    };
    let raw = method.points(&input)?;
    if raw.len() != steps.len() {
        return Err(Error::PointCount {
            method: method.name().to_string(),
            episode,
            points: raw.len(),
            frames: steps.len(),
        });
    }
    let ee: Vec<[f64; 3]> = steps
        .iter()
        .map(|s| {
            [
                f64::from(s.state[0]),
                f64::from(s.state[1]),
                f64::from(s.state[2]),
            ]
        })
        .collect();
    let mut checked = check_episode(
        episode,
        method.name(),
        &raw,
        &ee,
        camera.width,
        camera.height,
        &settings.quality,
    )?;
    checked.quality.raw_points = method.keeps_raw_points(episode);
    let points = EpisodePoints {
        episode_index: episode,
        point_px: checked.points.iter().map(|p| p.point_px).collect(),
        confidence: checked.points.iter().map(|p| p.confidence).collect(),
        filled: checked.points.iter().map(|p| p.filled).collect(),
    };
    let quality = serde_json::to_string(&checked.quality).map_err(|source| Error::Json {
        path: episode_file(work, episode),
        source,
    })?;
    annotations::write_episode_points(
        &episode_file(work, episode),
        &settings.camera,
        &settings.method,
        &points,
        &[(QUALITY_KEY.to_string(), quality)],
    )?;
    tracing::debug!(
        episode,
        frames = steps.len(),
        valid = checked.quality.valid,
        "episode annotated"
    );
    Ok(())
}

/// Combines the folders of a sharded run (`annotations/shard-*-of-N`) into the dataset's
/// annotation files, byte-identical to a single run over the same selection, then removes
/// the shard folders.
pub fn merge(reader: &DatasetReader, progress: &dyn Progress) -> Result<Summary> {
    let dir = reader.dir().join(ANNOTATIONS_DIR);
    let merge_err = |problem: MergeProblem| Error::Merge {
        dir: dir.clone(),
        problem,
    };
    let mut shards: BTreeMap<usize, (Shard, PathBuf)> = BTreeMap::new();
    let mut counts = BTreeSet::new();
    if dir.is_dir() {
        for entry in io(&dir, std::fs::read_dir(&dir))? {
            let entry = io(&dir, entry)?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(shard) = Shard::from_dir_name(SHARD_PREFIX, &name) {
                counts.insert(shard.count);
                shards.insert(shard.index, (shard, entry.path()));
            }
        }
    }
    let count = match counts.len() {
        0 => return Err(merge_err(MergeProblem::NoShards)),
        1 => counts.first().copied().unwrap_or(0),
        _ => {
            return Err(merge_err(MergeProblem::MixedCounts {
                counts: counts.into_iter().collect(),
            }));
        }
    };
    let missing: Vec<usize> = (0..count).filter(|i| !shards.contains_key(i)).collect();
    if !missing.is_empty() {
        return Err(merge_err(MergeProblem::Missing { missing, count }));
    }
    let mut opened = Vec::new();
    let mut selection: Option<Vec<i64>> = None;
    let mut settings: Option<AnnotationMeta> = None;
    for (shard, path) in shards.values() {
        let ann = Annotations::open_dir(path).map_err(|source| Error::ShardUnfinished {
            dir: dir.clone(),
            index: shard.index,
            count,
            source,
        })?;
        let info: ShardInfo = read_json(&path.join(SHARD_JSON))?;
        if info.shard != *shard {
            return Err(merge_err(MergeProblem::WrongShard {
                path: path.clone(),
                index: info.shard.index,
                count: info.shard.count,
            }));
        }
        match &selection {
            None => selection = Some(info.selection.clone()),
            Some(s) if *s != info.selection => {
                return Err(merge_err(MergeProblem::OtherSelection {
                    index: shard.index,
                    count,
                }));
            }
            Some(_) => {}
        }
        let mut head = ann.meta().clone();
        head.episodes.clear();
        head.files.clear();
        match &settings {
            None => settings = Some(head),
            Some(s) if *s != head => {
                return Err(merge_err(MergeProblem::OtherSettings {
                    index: shard.index,
                    count,
                }));
            }
            Some(_) => {}
        }
        opened.push(ann);
    }
    let (Some(selection), Some(head)) = (selection, settings) else {
        return Err(merge_err(MergeProblem::NoShards));
    };
    // Which shard holds which episode; exactly once each.
    let mut owner: BTreeMap<i64, usize> = BTreeMap::new();
    for (i, ann) in opened.iter().enumerate() {
        for q in &ann.meta().episodes {
            if owner.insert(q.episode_index, i).is_some() {
                return Err(merge_err(MergeProblem::Duplicate(q.episode_index)));
            }
        }
    }
    let owned: Vec<i64> = owner.keys().copied().collect();
    if owned != selection {
        return Err(merge_err(MergeProblem::Coverage {
            held: owned.len(),
            selected: selection.len(),
        }));
    }
    for e in &selection {
        reader.episode(*e)?;
    }
    progress.start(selection.len() as u64, 0);
    let mut streams = opened
        .iter()
        .map(Annotations::iter_episodes)
        .collect::<tracekit_schema::Result<Vec<_>>>()?;
    let mut writer = AnnotationsWriter::create(&dir, head)?;
    for episode in &selection {
        let i = owner[episode];
        let (points, traces, quality) = streams[i].next().ok_or_else(|| {
            merge_err(MergeProblem::EndedEarly {
                shard: i,
                episode: *episode,
            })
        })??;
        if points.episode_index != *episode {
            return Err(merge_err(MergeProblem::Order {
                shard: i,
                expected: *episode,
                found: points.episode_index,
            }));
        }
        writer.write_episode(&points, &traces, quality)?;
        progress.advance(1);
    }
    let meta = writer.finish()?;
    drop(streams);
    for (_, path) in shards.values() {
        io(path, std::fs::remove_dir_all(path))?;
    }
    Ok(Summary::from_meta(dir, &meta, None, 0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracekit_schema::CameraRole;

    /// An image method that waits for rayon work it spawns from another thread, like the
    /// ONNX pointer's decode-ahead pipeline.
    struct Blocking;

    impl PointMethod for Blocking {
        fn name(&self) -> &str {
            "blocking"
        }
        fn needs_images(&self) -> bool {
            true
        }
        fn points(&self, episode: &EpisodeInput<'_>) -> Result<Vec<crate::method::FramePoint>> {
            let n = episode.steps.len();
            let sizes = std::thread::scope(|scope| {
                let (tx, rx) = std::sync::mpsc::sync_channel(1);
                scope.spawn(move || {
                    let sizes: Vec<usize> = (0..n)
                        .into_par_iter()
                        .map(|i| episode.image(i).map_or(0, |im| im.bytes.len()))
                        .collect();
                    let _ = tx.send(sizes);
                });
                rx.recv().unwrap_or_default()
            });
            Ok(sizes
                .iter()
                .map(|size| {
                    if *size > 0 {
                        crate::method::FramePoint::found([1.0, 2.0], 1.0)
                    } else {
                        crate::method::FramePoint::missing()
                    }
                })
                .collect())
        }
    }

    #[test]
    fn image_methods_that_block_on_rayon_finish_and_get_images() {
        use tracekit_schema::{
            DatasetMeta, DatasetWriter, EncodedImage, Episode, Step, WriterOptions,
        };
        let tmp = tempfile::tempdir().unwrap();
        let cameras = vec![
            CameraMeta {
                name: "wrist".into(),
                role: CameraRole::Wrist,
                width: 8,
                height: 8,
                encoding: "png".into(),
                calibration: None,
            },
            CameraMeta {
                name: "third_view".into(),
                role: CameraRole::ThirdView,
                width: 8,
                height: 8,
                encoding: "png".into(),
                calibration: None,
            },
        ];
        let mut writer = DatasetWriter::create(
            tmp.path(),
            DatasetMeta::new(30.0, cameras),
            WriterOptions::new(),
        )
        .unwrap();
        for e in 0..6 {
            let steps = (0..10)
                .map(|i| Step {
                    timestamp: i as f64 / 30.0,
                    time_ns: i,
                    images: vec![
                        EncodedImage {
                            bytes: vec![],
                            path: Some("w.png".into()),
                        },
                        EncodedImage {
                            bytes: vec![7; 5],
                            path: None,
                        },
                    ],
                    state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                    action: [0.0; 7],
                    joints: None,
                })
                .collect();
            let episode = Episode {
                task: "t".into(),
                group: String::new(),
                success: true,
                source: format!("s{e}"),
                start_time_ns: 0,
                steps,
            };
            writer.write_episode(&episode).unwrap();
        }
        writer.finish().unwrap();
        // On another thread, so that a deadlock fails the test (after a minute) instead of
        // hanging it; the stuck thread is left behind.
        let dir = tmp.path().to_path_buf();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let reader = DatasetReader::open(&dir).unwrap();
            let _ = tx.send(annotate(&reader, &Blocking, &StageOptions::new(), &()));
        });
        let summary = rx
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("annotate finishes within a minute (a deadlock otherwise)")
            .unwrap();
        assert_eq!(summary.episodes, 6);
        assert_eq!(summary.camera, "third_view");
        assert_eq!(
            summary.valid_frames, 60,
            "every frame got its third-view image"
        );
    }
}
