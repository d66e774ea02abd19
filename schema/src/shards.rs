//! Task splits (`splits.json`), training-shard manifests (`manifest.json`) and feature
//! statistics (`stats.json`), shared by `tracekit split`, `tracekit export` and the trainer.
//!
//! ```text
//! DATASET/splits.json                 Splits: seed, rules, seen / unseen / too-small tasks, episode lists
//! SHARDS/manifest.json                Manifest: K, cameras and image sizes, tasks, shards with row ranges
//! SHARDS/stats.json                   Stats: per feature count, mean, std, min, max, q01, q99
//! SHARDS/<split>/shard-NNNNN.parquet  one row per step (see [`shard_schema`])
//! ```
//!
//! A loader draws same-task episodes from the manifest alone:
//!
//! ```no_run
//! # fn main() -> tracekit_schema::Result<()> {
//! use tracekit_schema::shards::{Manifest, SplitName};
//! let manifest = Manifest::load(std::path::Path::new("shards"))?;
//! for task in manifest.tasks_in(SplitName::Train) {
//!     let episodes = manifest.episodes_of_task(task.task_index, SplitName::Train);
//!     println!("{}: {} episodes", task.task, episodes.len());
//! }
//! # Ok(()) }
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use serde::{Deserialize, Serialize};

use crate::data::{EpisodeRecord, TaskRecord};
use crate::format::{self, ACTION_DIM, STATE_DIM};
use crate::write::atomic_write;
use crate::{Error, Result};

/// `splits.json`'s `format` value.
pub const SPLITS_FORMAT: &str = "tracekit-splits";
/// `manifest.json`'s `format` value.
pub const SHARDS_FORMAT: &str = "tracekit-shards";
/// The version of `splits.json`, `manifest.json` and `stats.json` this crate reads and writes.
pub const SHARDS_VERSION: u32 = 1;
/// File names inside a shards folder.
pub const MANIFEST_JSON: &str = "manifest.json";
pub const STATS_JSON: &str = "stats.json";

/// The splits a step can belong to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplitName {
    /// Episodes of seen tasks the model trains on.
    Train,
    /// Held-out episodes of seen tasks.
    Val,
    /// Every episode of the held-out (unseen) tasks.
    Unseen,
}

impl SplitName {
    pub const ALL: [SplitName; 3] = [SplitName::Train, SplitName::Val, SplitName::Unseen];

    /// `train`, `val`, `unseen`: also the folder of the split's shards.
    pub fn as_str(self) -> &'static str {
        match self {
            SplitName::Train => "train",
            SplitName::Val => "val",
            SplitName::Unseen => "unseen",
        }
    }
}

impl std::fmt::Display for SplitName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

fn load_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::Json {
        path: path.to_path_buf(),
        source: e,
    })
}

fn save_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| Error::Json {
        path: path.to_path_buf(),
        source: e,
    })?;
    text.push('\n');
    atomic_write(path, text.as_bytes())
}

fn check_format(path: &Path, found: &str, version: u32, expected: &'static str) -> Result<()> {
    if found != expected || version != SHARDS_VERSION {
        return Err(Error::UnsupportedFormat {
            path: path.to_path_buf(),
            found: found.to_string(),
            version,
            expected,
            expected_version: SHARDS_VERSION,
        });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// splits.json

/// How the unseen tasks are chosen.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule", content = "value")]
pub enum UnseenRule {
    /// No unseen tasks: every eligible task is seen.
    #[default]
    None,
    /// This many tasks.
    Count(usize),
    /// This fraction of the eligible tasks (rounded to the nearest task count).
    Fraction(f64),
    /// These task labels.
    Tasks(Vec<String>),
}

/// How many episodes of each seen task are held out for validation.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule", content = "value")]
pub enum ValRule {
    #[default]
    None,
    /// This many episodes per task.
    Episodes(usize),
    /// This fraction of each task's episodes (rounded).
    Fraction(f64),
}

/// The rules a split was made with (recorded in `splits.json`, so a split can be re-made).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitOptions {
    pub seed: u64,
    /// Tasks with fewer successful episodes are left out of every split.
    pub min_demos: usize,
    pub unseen: UnseenRule,
    /// Choose unseen tasks per task group, in proportion to the group's size.
    pub by_group: bool,
    pub val: ValRule,
    /// Only successful episodes are used (always true in format version 1; recorded for readers).
    pub successful_only: bool,
}

impl Default for SplitOptions {
    fn default() -> Self {
        SplitOptions {
            seed: 0,
            min_demos: 2,
            unseen: UnseenRule::None,
            by_group: false,
            val: ValRule::None,
            successful_only: true,
        }
    }
}

impl SplitOptions {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    pub fn min_demos(mut self, n: usize) -> Self {
        self.min_demos = n;
        self
    }
    pub fn unseen(mut self, rule: UnseenRule) -> Self {
        self.unseen = rule;
        self
    }
    pub fn by_group(mut self, by_group: bool) -> Self {
        self.by_group = by_group;
        self
    }
    pub fn val(mut self, rule: ValRule) -> Self {
        self.val = rule;
        self
    }
}

/// One task of a split and its episodes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitTask {
    pub task_index: i64,
    pub task: String,
    pub group: String,
    /// Successful episodes used for training (seen tasks) or evaluation (unseen tasks).
    pub episodes: Vec<i64>,
    /// Held-out validation episodes (seen tasks only).
    #[serde(default)]
    pub val_episodes: Vec<i64>,
}

/// A task left out because it has too few successful demonstrations.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExcludedTask {
    pub task_index: i64,
    pub task: String,
    pub group: String,
    /// Successful episodes it has.
    pub demos: usize,
    /// Its successful episodes (in no split).
    pub episodes: Vec<i64>,
}

/// The contents of `splits.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Splits {
    pub format: String,
    pub version: u32,
    pub seed: u64,
    pub rules: SplitOptions,
    /// Tasks trained on, by task index.
    pub seen_tasks: Vec<SplitTask>,
    /// Tasks held out entirely, by task index.
    pub unseen_tasks: Vec<SplitTask>,
    /// Tasks with fewer than `rules.min_demos` successful episodes.
    pub too_few_demos: Vec<ExcludedTask>,
    /// Episodes not used because they failed.
    pub failed_episodes: Vec<i64>,
    /// Flat episode lists per split (sorted), for readers that do not need the tasks.
    pub train_episodes: Vec<i64>,
    pub val_episodes: Vec<i64>,
    pub unseen_episodes: Vec<i64>,
}

impl Splits {
    /// Splits a dataset's tasks and episodes by `options` (deterministic for a seed).
    pub fn compute(
        tasks: &[TaskRecord],
        episodes: &[EpisodeRecord],
        options: &SplitOptions,
    ) -> Result<Splits> {
        split::compute(tasks, episodes, options)
    }

    /// Reads `DATASET/splits.json`.
    pub fn load(dataset_dir: &Path) -> Result<Splits> {
        let path = dataset_dir.join(format::SPLITS_JSON);
        let splits: Splits = load_json(&path)?;
        check_format(&path, &splits.format, splits.version, SPLITS_FORMAT)?;
        splits.check().map_err(|m| {
            Error::Invalid(format!("{}: {m}; re-run `tracekit split`", path.display()))
        })?;
        Ok(splits)
    }

    /// Writes `DATASET/splits.json` atomically.
    pub fn save(&self, dataset_dir: &Path) -> Result<()> {
        save_json(&dataset_dir.join(format::SPLITS_JSON), self)
    }

    /// The split an episode belongs to (`None`: failed, too-small task, or unknown).
    pub fn split_of(&self, episode_index: i64) -> Option<SplitName> {
        [
            (SplitName::Train, &self.train_episodes),
            (SplitName::Val, &self.val_episodes),
            (SplitName::Unseen, &self.unseen_episodes),
        ]
        .into_iter()
        .find(|(_, list)| list.binary_search(&episode_index).is_ok())
        .map(|(name, _)| name)
    }

    /// The sorted episodes of one split.
    pub fn episodes(&self, split: SplitName) -> &[i64] {
        match split {
            SplitName::Train => &self.train_episodes,
            SplitName::Val => &self.val_episodes,
            SplitName::Unseen => &self.unseen_episodes,
        }
    }

    /// Whether a task (by index) is unseen.
    pub fn is_unseen(&self, task_index: i64) -> bool {
        self.unseen_tasks.iter().any(|t| t.task_index == task_index)
    }

    /// Internal consistency: no task both seen and unseen, no episode in two splits, the flat
    /// lists sorted and equal to the per-task lists.
    pub fn check(&self) -> std::result::Result<(), String> {
        let seen: BTreeSet<i64> = self.seen_tasks.iter().map(|t| t.task_index).collect();
        if let Some(t) = self
            .unseen_tasks
            .iter()
            .find(|t| seen.contains(&t.task_index))
        {
            return Err(format!("task {:?} is both seen and unseen", t.task));
        }
        let mut all = BTreeSet::new();
        for (name, list) in [
            ("train", &self.train_episodes),
            ("val", &self.val_episodes),
            ("unseen", &self.unseen_episodes),
        ] {
            if !list.windows(2).all(|w| w[0] < w[1]) {
                return Err(format!("{name}_episodes is not sorted and unique"));
            }
            for e in list.iter() {
                if !all.insert(*e) {
                    return Err(format!("episode {e} is in more than one split"));
                }
            }
        }
        let flat = |it: &mut dyn Iterator<Item = i64>| {
            let mut v: Vec<i64> = it.collect();
            v.sort_unstable();
            v
        };
        let train = flat(&mut self.seen_tasks.iter().flat_map(|t| t.episodes.clone()));
        let val = flat(&mut self.seen_tasks.iter().flat_map(|t| t.val_episodes.clone()));
        let unseen = flat(&mut self.unseen_tasks.iter().flat_map(|t| t.episodes.clone()));
        if train != self.train_episodes
            || val != self.val_episodes
            || unseen != self.unseen_episodes
        {
            return Err("the episode lists do not match the task lists".to_string());
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// manifest.json

/// A camera's images as stored in the shards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardCamera {
    pub name: String,
    /// `third_view`, `wrist` or `other` (as in `dataset.json`).
    pub role: String,
    /// Size of the images in the shards.
    pub width: u32,
    pub height: u32,
    /// `jpeg` or `png`.
    pub encoding: String,
    /// Size of the images in the dataset.
    pub source_width: u32,
    pub source_height: u32,
    /// The centre crop taken from the dataset image before resizing, `[x0, y0, width, height]`
    /// in dataset pixels; `None` when the images are copied unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop: Option<[u32; 4]>,
}

/// A task as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ManifestTask {
    pub task_index: i64,
    pub task: String,
    pub group: String,
    /// Whether the task is held out (its episodes are in `unseen` shards only).
    pub unseen: bool,
}

/// One episode inside a shard: rows `row_start..row_start + row_count` of the shard file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardEpisode {
    pub episode_index: i64,
    pub task_index: i64,
    pub row_start: u64,
    pub row_count: u64,
}

/// One shard file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardRecord {
    /// Path relative to the shards folder, e.g. `train/shard-00000.parquet`.
    pub file: String,
    pub split: SplitName,
    pub rows: u64,
    pub bytes: u64,
    /// In row order.
    pub episodes: Vec<ShardEpisode>,
}

/// The contents of `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    /// Trace points per step; 0 when exported without traces (no trace columns).
    pub k: usize,
    /// The camera the traces refer to (their pixels are in its shard images).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace_camera: Option<String>,
    /// Steps per second.
    pub fps: f64,
    /// In the order of the image columns.
    pub cameras: Vec<ShardCamera>,
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    /// The dataset exported, and the split seed used.
    pub source: String,
    pub split_seed: u64,
    /// Every task with episodes in the shards, by task index.
    pub tasks: Vec<ManifestTask>,
    pub shards: Vec<ShardRecord>,
}

impl Manifest {
    /// Reads `SHARDS/manifest.json` and checks that every row range lies inside its shard.
    pub fn load(shards_dir: &Path) -> Result<Manifest> {
        let path = shards_dir.join(MANIFEST_JSON);
        let manifest: Manifest = load_json(&path)?;
        check_format(&path, &manifest.format, manifest.version, SHARDS_FORMAT)?;
        for shard in &manifest.shards {
            let mut next = 0u64;
            for e in &shard.episodes {
                if e.row_start != next {
                    return Err(Error::Invalid(format!(
                        "{}: shard {} episode {} starts at row {} (expected {next})",
                        path.display(),
                        shard.file,
                        e.episode_index,
                        e.row_start
                    )));
                }
                next += e.row_count;
            }
            if next != shard.rows {
                return Err(Error::Invalid(format!(
                    "{}: shard {} has {} rows but its episodes cover {next}",
                    path.display(),
                    shard.file,
                    shard.rows
                )));
            }
        }
        Ok(manifest)
    }

    /// Writes `SHARDS/manifest.json` atomically.
    pub fn save(&self, shards_dir: &Path) -> Result<()> {
        save_json(&shards_dir.join(MANIFEST_JSON), self)
    }

    /// The shards of one split.
    pub fn shards_of(&self, split: SplitName) -> impl Iterator<Item = &ShardRecord> {
        self.shards.iter().filter(move |s| s.split == split)
    }

    /// The tasks with at least one episode in `split`.
    pub fn tasks_in(&self, split: SplitName) -> Vec<&ManifestTask> {
        let present: BTreeSet<i64> = self
            .shards_of(split)
            .flat_map(|s| s.episodes.iter().map(|e| e.task_index))
            .collect();
        self.tasks
            .iter()
            .filter(|t| present.contains(&t.task_index))
            .collect()
    }

    /// A task's episodes in `split`, each with its shard.
    pub fn episodes_of_task(
        &self,
        task_index: i64,
        split: SplitName,
    ) -> Vec<(&ShardRecord, &ShardEpisode)> {
        self.shards_of(split)
            .flat_map(|s| s.episodes.iter().map(move |e| (s, e)))
            .filter(|(_, e)| e.task_index == task_index)
            .collect()
    }

    /// Where an episode is.
    pub fn find_episode(&self, episode_index: i64) -> Option<(&ShardRecord, &ShardEpisode)> {
        self.shards
            .iter()
            .flat_map(|s| s.episodes.iter().map(move |e| (s, e)))
            .find(|(_, e)| e.episode_index == episode_index)
    }

    /// Rows (steps) in a split.
    pub fn rows(&self, split: SplitName) -> u64 {
        self.shards_of(split).map(|s| s.rows).sum()
    }

    /// The camera the traces refer to.
    pub fn trace_camera(&self) -> Option<&ShardCamera> {
        let name = self.trace_camera.as_deref()?;
        self.cameras.iter().find(|c| c.name == name)
    }
}

/// The columns of a shard file: `episode_index`, `frame_index`, `task_index`, `timestamp`,
/// one `observation.images.<camera>` struct{bytes, path} per camera, `observation.state`,
/// `action`, and with traces (`k > 0`) `trace_px`, `trace_norm` (FixedSizeList<f32, 2K>,
/// pixels of the shard image and the same divided by its width/height) and `trace_valid`
/// (FixedSizeList<bool, K>).
pub fn shard_schema(cameras: &[String], k: usize) -> SchemaRef {
    let mut fields = vec![
        Field::new(format::EPISODE_INDEX, DataType::Int64, false),
        Field::new(format::FRAME_INDEX, DataType::Int64, false),
        Field::new(format::TASK_INDEX, DataType::Int64, false),
        Field::new(format::TIMESTAMP, DataType::Float64, false),
    ];
    for c in cameras {
        fields.push(Field::new(
            format::image_column(c),
            format::image_struct(),
            false,
        ));
    }
    fields.push(Field::new(
        format::STATE,
        format::fixed_list(DataType::Float32, STATE_DIM),
        false,
    ));
    fields.push(Field::new(
        format::ACTION,
        format::fixed_list(DataType::Float32, ACTION_DIM),
        false,
    ));
    if k > 0 {
        fields.push(Field::new(
            format::TRACE_PX,
            format::fixed_list(DataType::Float32, 2 * k),
            false,
        ));
        fields.push(Field::new(
            format::TRACE_NORM,
            format::fixed_list(DataType::Float32, 2 * k),
            false,
        ));
        fields.push(Field::new(
            format::TRACE_VALID,
            format::fixed_list(DataType::Boolean, k),
            false,
        ));
    }
    Arc::new(Schema::new(fields))
}

/// The file name of shard `n` of a split: `<split>/shard-NNNNN.parquet`.
pub fn shard_file(split: SplitName, n: usize) -> String {
    format!("{}/shard-{n:05}.parquet", split.as_str())
}

/// Values kept per component for the exact quantiles; beyond, a seeded reservoir sample.
pub const QUANTILE_SAMPLE: usize = 1 << 20;

/// Running statistics of one feature.
pub struct StatsAccumulator {
    count: Vec<u64>,
    mean: Vec<f64>,
    m2: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    sample: Vec<Vec<f32>>,
    rng: SplitRng,
}

impl StatsAccumulator {
    pub fn new(components: usize) -> Self {
        StatsAccumulator {
            count: vec![0; components],
            mean: vec![0.0; components],
            m2: vec![0.0; components],
            min: vec![f64::INFINITY; components],
            max: vec![f64::NEG_INFINITY; components],
            sample: vec![Vec::new(); components],
            rng: SplitRng::new(0, components as u64),
        }
    }

    /// Adds row-major values; `valid(i)` says whether value `i` counts.
    pub fn push_rows(&mut self, values: &[f32], valid: impl Fn(usize) -> bool) {
        let c = self.count.len();
        for (i, v) in values.iter().enumerate() {
            if valid(i) && v.is_finite() {
                self.push(i % c, *v);
            }
        }
    }

    /// Pushes every `stride`-th pixel of packed RGB8 `pixels` as three components in [0, 1]
    /// (LeRobot's image statistics).
    pub fn push_rgb8(&mut self, pixels: &[u8], stride: usize) {
        for p in pixels.chunks_exact(3).step_by(stride.max(1)) {
            for (c, v) in p.iter().enumerate() {
                self.push(c % self.count.len(), f32::from(*v) / 255.0);
            }
        }
    }

    fn push(&mut self, c: usize, v: f32) {
        let x = f64::from(v);
        self.count[c] += 1;
        let n = self.count[c] as f64;
        let delta = x - self.mean[c];
        self.mean[c] += delta / n;
        self.m2[c] += delta * (x - self.mean[c]);
        self.min[c] = self.min[c].min(x);
        self.max[c] = self.max[c].max(x);
        let sample = &mut self.sample[c];
        if sample.len() < QUANTILE_SAMPLE {
            sample.push(v);
        } else {
            let j = ((u128::from(self.rng.next_u64()) * u128::from(self.count[c])) >> 64) as usize;
            if j < QUANTILE_SAMPLE {
                sample[j] = v;
            }
        }
    }

    /// Count, mean, std, min, max and the quantiles `qs` (outer index: quantile) per component.
    pub fn moments(mut self, qs: &[f64]) -> Moments {
        let c = self.count.len();
        let mut quantiles = vec![Vec::with_capacity(c); qs.len()];
        for s in &mut self.sample {
            s.sort_unstable_by(f32::total_cmp);
            for (out, q) in quantiles.iter_mut().zip(qs) {
                out.push(quantile(s, *q));
            }
        }
        let empty = |v: f64, n: u64| if n == 0 { f64::NAN } else { v };
        Moments {
            std: (0..c)
                .map(|i| {
                    empty(
                        (self.m2[i] / self.count[i].max(1) as f64).sqrt(),
                        self.count[i],
                    )
                })
                .collect(),
            mean: (0..c).map(|i| empty(self.mean[i], self.count[i])).collect(),
            min: (0..c).map(|i| empty(self.min[i], self.count[i])).collect(),
            max: (0..c).map(|i| empty(self.max[i], self.count[i])).collect(),
            count: self.count,
            quantiles,
        }
    }

    pub fn finish(self) -> FeatureStats {
        let mut m = self.moments(&[0.01, 0.99]);
        let q99 = m.quantiles.pop().unwrap_or_default();
        let q01 = m.quantiles.pop().unwrap_or_default();
        FeatureStats {
            count: m.count,
            mean: m.mean,
            std: m.std,
            min: m.min,
            max: m.max,
            q01,
            q99,
        }
    }
}

/// What [`StatsAccumulator::moments`] gives.
pub struct Moments {
    pub count: Vec<u64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub quantiles: Vec<Vec<f64>>,
}

/// numpy's default (linear) quantile of sorted values; NaN when empty.
pub fn quantile(sorted: &[f32], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let (a, b) = (f64::from(sorted[lo]), f64::from(sorted[hi]));
    a + (b - a) * (pos - lo as f64)
}

/// JPEG quality of images re-encoded by [`crop_resize`].
pub const JPEG_QUALITY: u8 = 92;

/// Decodes an encoded image, crops the square `[x0, y0, side]`, resizes it to `size` x `size`
/// (triangle filter) and re-encodes it (PNG when `png`, else JPEG at [`JPEG_QUALITY`]).
/// Training-image preprocessing, done once at export; here so that it runs optimised.
pub fn crop_resize(bytes: &[u8], crop: [u32; 3], size: u32, png: bool) -> Result<Vec<u8>> {
    use image::GenericImageView;
    let [x0, y0, side] = crop;
    let bad = |m: String| Error::Invalid(m);
    let img =
        image::load_from_memory(bytes).map_err(|e| bad(format!("cannot decode the image: {e}")))?;
    let (w, h) = img.dimensions();
    if x0 + side > w || y0 + side > h || side == 0 || size == 0 {
        return Err(bad(format!(
            "image is {w}x{h}, too small for the crop {side}x{side} at ({x0}, {y0})"
        )));
    }
    let img = match img {
        image::DynamicImage::ImageRgb8(rgb) => {
            image::DynamicImage::ImageRgb8(resize_rgb8(&rgb, [x0, y0, side], size))
        }
        other => other.crop_imm(x0, y0, side, side).resize_exact(
            size,
            size,
            image::imageops::FilterType::Triangle,
        ),
    };
    let mut out = Vec::new();
    if png {
        img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .map_err(|e| bad(format!("cannot encode PNG: {e}")))?;
    } else {
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY)
            .encode_image(&img.to_rgb8())
            .map_err(|e| bad(format!("cannot encode JPEG: {e}")))?;
    }
    Ok(out)
}

/// The source pixels and weights (summing to 1 in 16.16 fixed point) of each output pixel of a
/// triangle (linear) filter from `from` pixels to `to`, widened by the scale when shrinking
/// (as `image`'s `FilterType::Triangle`), pixel centres at integers.
fn triangle_taps(from: u32, to: u32) -> Vec<(usize, Vec<i32>)> {
    let scale = from as f64 / to as f64;
    let support = scale.max(1.0);
    (0..to)
        .map(|u| {
            let centre = (u as f64 + 0.5) * scale - 0.5;
            let first = (centre - support).ceil().max(0.0) as usize;
            let last = ((centre + support).floor() as usize).min(from as usize - 1);
            let weights: Vec<f64> = (first..=last)
                .map(|i| (1.0 - (i as f64 - centre).abs() / support).max(0.0))
                .collect();
            let total: f64 = weights.iter().sum();
            let mut fixed: Vec<i32> = weights
                .iter()
                .map(|w| (w / total * 65536.0).round() as i32)
                .collect();
            // Rounding: put the remainder on the largest weight so a flat image stays flat.
            let rest = 65536 - fixed.iter().sum::<i32>();
            if let Some(m) = fixed.iter_mut().max() {
                *m += rest;
            }
            (first, fixed)
        })
        .collect()
}

/// Crop `[x0, y0, side]` out of an RGB image and resize it to `size` x `size` with a triangle
/// filter: two separable integer passes (the generic `image` resize works per pixel in floats
/// and was most of the time of `export --resize`).
fn resize_rgb8(img: &image::RgbImage, crop: [u32; 3], size: u32) -> image::RgbImage {
    let [x0, y0, side] = crop;
    let taps = triangle_taps(side, size);
    let (w, n, side_u) = (img.width() as usize, size as usize, side as usize);
    let raw = img.as_raw();
    // Horizontal pass over the crop's rows: side rows of n pixels, 16.16 fixed point.
    let mut mid = vec![0i32; side_u * n * 3];
    for y in 0..side_u {
        let row = &raw[((y0 as usize + y) * w + x0 as usize) * 3..][..side_u * 3];
        for (u, (first, weights)) in taps.iter().enumerate() {
            let mut acc = [0i32; 3];
            for (k, wt) in weights.iter().enumerate() {
                let p = &row[(first + k) * 3..(first + k) * 3 + 3];
                for c in 0..3 {
                    acc[c] += wt * p[c] as i32;
                }
            }
            // Keep 8 fractional bits: at most 255 * 2^8 per value, so the next pass fits in i32
            // with weights up to 2^16.
            for c in 0..3 {
                mid[(y * n + u) * 3 + c] = (acc[c] + (1 << 7)) >> 8;
            }
        }
    }
    let mut out = vec![0u8; n * n * 3];
    for (v, (first, weights)) in taps.iter().enumerate() {
        for u in 0..n {
            let mut acc = [0i64; 3];
            for (k, wt) in weights.iter().enumerate() {
                let at = ((first + k) * n + u) * 3;
                for c in 0..3 {
                    acc[c] += *wt as i64 * mid[at + c] as i64;
                }
            }
            for c in 0..3 {
                out[(v * n + u) * 3 + c] = ((acc[c] + (1 << 23)) >> 24).clamp(0, 255) as u8;
            }
        }
    }
    image::RgbImage::from_raw(size, size, out).unwrap_or_else(|| image::RgbImage::new(size, size))
}

// ---------------------------------------------------------------------------------------------
// stats.json

/// Statistics of one feature, per component (over training episodes only). Trace features
/// count valid points only, so `count` differs between components.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    pub count: Vec<u64>,
    pub mean: Vec<f64>,
    /// Population standard deviation (numpy's default, ddof = 0).
    pub std: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    /// 1 % and 99 % quantiles, linear interpolation between order statistics (numpy's default).
    pub q01: Vec<f64>,
    pub q99: Vec<f64>,
}

impl FeatureStats {
    /// Number of components.
    pub fn len(&self) -> usize {
        self.mean.len()
    }
    pub fn is_empty(&self) -> bool {
        self.mean.is_empty()
    }
}

/// The contents of `stats.json`: feature name (`observation.state`, `action`, `trace_px`,
/// `trace_norm`) to its statistics.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Stats {
    pub features: BTreeMap<String, FeatureStats>,
}

impl Stats {
    /// Reads `SHARDS/stats.json`.
    pub fn load(shards_dir: &Path) -> Result<Stats> {
        let path = shards_dir.join(STATS_JSON);
        let stats: Stats = load_json(&path)?;
        for (name, f) in &stats.features {
            let n = f.mean.len();
            if [&f.std, &f.min, &f.max, &f.q01, &f.q99]
                .iter()
                .any(|v| v.len() != n)
                || f.count.len() != n
            {
                return Err(Error::Invalid(format!(
                    "{}: feature {name:?} has statistics of different lengths",
                    path.display()
                )));
            }
        }
        Ok(stats)
    }

    /// Writes `SHARDS/stats.json` atomically.
    pub fn save(&self, shards_dir: &Path) -> Result<()> {
        save_json(&shards_dir.join(STATS_JSON), self)
    }

    pub fn get(&self, feature: &str) -> Option<&FeatureStats> {
        self.features.get(feature)
    }
}

/// SplitMix64: a small deterministic generator, so a seed gives the same split on every
/// platform and release (no dependency on an external RNG's stream stability).
#[derive(Debug, Clone)]
pub struct SplitRng(u64);

impl SplitRng {
    /// A stream for `seed`, separated by `stream` (so independent choices do not interfere).
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut rng = SplitRng(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        rng.next_u64();
        rng
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }
}

mod split {
    use super::*;

    const UNSEEN_STREAM: u64 = 1;
    const VAL_STREAM: u64 = 2;

    fn invalid(message: String) -> Error {
        Error::Invalid(message)
    }

    /// Largest-remainder apportionment of `n` among groups of the given sizes (ties to the
    /// earlier group), never more than a group has.
    pub(super) fn apportion(n: usize, sizes: &[usize]) -> Vec<usize> {
        let total: usize = sizes.iter().sum();
        if total == 0 {
            return vec![0; sizes.len()];
        }
        let mut quota: Vec<usize> = sizes.iter().map(|s| n * s / total).collect();
        let mut rest: Vec<(usize, usize)> = sizes
            .iter()
            .enumerate()
            .map(|(i, s)| ((n * s) % total, i))
            .collect();
        // Larger remainder first; equal remainders keep group order.
        rest.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut left = n - quota.iter().sum::<usize>();
        for (_, i) in rest.iter().cycle().take(rest.len() * 2) {
            if left == 0 {
                break;
            }
            if quota[*i] < sizes[*i] {
                quota[*i] += 1;
                left -= 1;
            }
        }
        quota
    }

    pub(super) fn compute(
        tasks: &[TaskRecord],
        episodes: &[EpisodeRecord],
        options: &SplitOptions,
    ) -> Result<Splits> {
        let mut by_task: BTreeMap<i64, Vec<i64>> = BTreeMap::new();
        let mut task_list: Vec<&TaskRecord> = tasks.iter().collect();
        task_list.sort_by_key(|t| t.task_index);
        for t in &task_list {
            if by_task.insert(t.task_index, Vec::new()).is_some() {
                return Err(invalid(format!(
                    "{}: task index {} appears twice",
                    format::TASKS_FILE,
                    t.task_index
                )));
            }
        }
        let mut failed = Vec::new();
        for e in episodes {
            let Some(list) = by_task.get_mut(&e.task_index) else {
                return Err(invalid(format!(
                    "{}: episode {} has task index {}, which {} does not list",
                    format::EPISODES_FILE,
                    e.episode_index,
                    e.task_index,
                    format::TASKS_FILE
                )));
            };
            if e.success {
                list.push(e.episode_index);
            } else {
                failed.push(e.episode_index);
            }
        }
        for list in by_task.values_mut() {
            list.sort_unstable();
        }
        failed.sort_unstable();

        let demos = |t: &TaskRecord| by_task.get(&t.task_index).map_or(0, Vec::len);
        let min_demos = options.min_demos.max(1);
        let (eligible, small): (Vec<&TaskRecord>, Vec<&TaskRecord>) =
            task_list.iter().partition(|t| demos(t) >= min_demos);

        let unseen: BTreeSet<i64> = match &options.unseen {
            UnseenRule::None => BTreeSet::new(),
            UnseenRule::Tasks(labels) => {
                let mut chosen = BTreeSet::new();
                for label in labels {
                    let label = label.trim();
                    let Some(t) = task_list.iter().find(|t| t.task == label) else {
                        return Err(invalid(format!(
                            "unseen task {label:?} is not in {}",
                            format::TASKS_FILE
                        )));
                    };
                    if demos(t) < min_demos {
                        return Err(invalid(format!(
                            "unseen task {label:?} has {} successful episodes, fewer than --min-demos {min_demos}",
                            demos(t)
                        )));
                    }
                    chosen.insert(t.task_index);
                }
                chosen
            }
            UnseenRule::Count(_) | UnseenRule::Fraction(_) => {
                let n = match options.unseen {
                    UnseenRule::Count(n) => n,
                    UnseenRule::Fraction(f) => {
                        if !(0.0..1.0).contains(&f) {
                            return Err(invalid(format!("unseen fraction {f} is not in [0, 1)")));
                        }
                        (f * eligible.len() as f64).round() as usize
                    }
                    _ => 0,
                };
                if n > 0 && n >= eligible.len() {
                    return Err(invalid(format!(
                        "{n} unseen tasks asked for, but only {} tasks have at least {min_demos} successful episodes (at least one must stay seen)",
                        eligible.len()
                    )));
                }
                let mut rng = SplitRng::new(options.seed, UNSEEN_STREAM);
                let mut chosen = BTreeSet::new();
                if options.by_group {
                    let mut groups: BTreeMap<&str, Vec<i64>> = BTreeMap::new();
                    for t in &eligible {
                        groups
                            .entry(t.group.as_str())
                            .or_default()
                            .push(t.task_index);
                    }
                    let sizes: Vec<usize> = groups.values().map(Vec::len).collect();
                    let quota = apportion(n, &sizes);
                    for (members, q) in groups.values_mut().zip(quota) {
                        rng.shuffle(members);
                        chosen.extend(members.iter().take(q));
                    }
                } else {
                    let mut order: Vec<i64> = eligible.iter().map(|t| t.task_index).collect();
                    rng.shuffle(&mut order);
                    chosen.extend(order.into_iter().take(n));
                }
                chosen
            }
        };

        let mut seen_tasks = Vec::new();
        let mut unseen_tasks = Vec::new();
        for t in &eligible {
            let mut eps = by_task.get(&t.task_index).cloned().unwrap_or_default();
            let mut val = Vec::new();
            if !unseen.contains(&t.task_index) {
                let spare = eps.len().saturating_sub(min_demos);
                let want = match options.val {
                    ValRule::None => 0,
                    ValRule::Episodes(n) => n,
                    ValRule::Fraction(f) => {
                        if !(0.0..1.0).contains(&f) {
                            return Err(invalid(format!(
                                "validation fraction {f} is not in [0, 1)"
                            )));
                        }
                        (f * eps.len() as f64).round() as usize
                    }
                };
                let hold = want.min(spare);
                if hold > 0 {
                    let mut rng = SplitRng::new(options.seed ^ VAL_STREAM, t.task_index as u64);
                    let mut order = eps.clone();
                    rng.shuffle(&mut order);
                    val = order[..hold].to_vec();
                    val.sort_unstable();
                    eps.retain(|e| val.binary_search(e).is_err());
                }
            }
            let task = SplitTask {
                task_index: t.task_index,
                task: t.task.clone(),
                group: t.group.clone(),
                episodes: eps,
                val_episodes: val,
            };
            if unseen.contains(&t.task_index) {
                unseen_tasks.push(task);
            } else {
                seen_tasks.push(task);
            }
        }
        let too_few_demos = small
            .iter()
            .map(|t| ExcludedTask {
                task_index: t.task_index,
                task: t.task.clone(),
                group: t.group.clone(),
                demos: demos(t),
                episodes: by_task.get(&t.task_index).cloned().unwrap_or_default(),
            })
            .collect();
        let flat = |tasks: &[SplitTask], val: bool| {
            let mut v: Vec<i64> = tasks
                .iter()
                .flat_map(|t| {
                    if val {
                        t.val_episodes.clone()
                    } else {
                        t.episodes.clone()
                    }
                })
                .collect();
            v.sort_unstable();
            v
        };
        let splits = Splits {
            format: SPLITS_FORMAT.to_string(),
            version: SHARDS_VERSION,
            seed: options.seed,
            rules: SplitOptions {
                min_demos,
                successful_only: true,
                ..options.clone()
            },
            train_episodes: flat(&seen_tasks, false),
            val_episodes: flat(&seen_tasks, true),
            unseen_episodes: flat(&unseen_tasks, false),
            seen_tasks,
            unseen_tasks,
            too_few_demos,
            failed_episodes: failed,
        };
        splits.check().map_err(invalid)?;
        Ok(splits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_integer_resize_matches_the_image_crates_triangle_filter() {
        // A busy image: gradients plus a hash pattern.
        let img = image::RgbImage::from_fn(40, 30, |x, y| {
            let h = (x * 7 + y * 13).wrapping_mul(2_654_435_761) >> 24;
            image::Rgb([(x * 6) as u8, (y * 8) as u8, h as u8])
        });
        for (crop, size) in [([5, 0, 30], 24), ([0, 0, 30], 30), ([3, 2, 20], 37)] {
            let ours = resize_rgb8(&img, crop, size);
            let theirs = image::DynamicImage::ImageRgb8(img.clone())
                .crop_imm(crop[0], crop[1], crop[2], crop[2])
                .resize_exact(size, size, image::imageops::FilterType::Triangle)
                .to_rgb8();
            let worst = ours
                .as_raw()
                .iter()
                .zip(theirs.as_raw())
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap_or(0);
            assert!(worst <= 2, "crop {crop:?} -> {size}: differs by {worst}");
        }
        // A flat image stays flat; the same size is a copy.
        let flat = image::RgbImage::from_pixel(50, 40, image::Rgb([200, 17, 3]));
        assert!(
            resize_rgb8(&flat, [4, 0, 40], 23)
                .pixels()
                .all(|p| p.0 == [200, 17, 3])
        );
        let same = resize_rgb8(&img, [5, 0, 30], 30);
        assert_eq!(
            same,
            image::imageops::crop_imm(&img, 5, 0, 30, 30).to_image()
        );
    }

    fn dataset(groups: &[(&str, usize)], per_task: usize) -> (Vec<TaskRecord>, Vec<EpisodeRecord>) {
        let mut tasks = Vec::new();
        let mut episodes = Vec::new();
        for (group, n) in groups {
            for _ in 0..*n {
                let task_index = tasks.len() as i64;
                tasks.push(TaskRecord {
                    task_index,
                    task: format!("task {task_index}"),
                    group: group.to_string(),
                });
                for j in 0..per_task {
                    episodes.push(EpisodeRecord {
                        episode_index: episodes.len() as i64,
                        task_index,
                        length: 10,
                        success: j != 0,
                        source: String::new(),
                        start_time_ns: 0,
                        steps_file: String::new(),
                    });
                }
            }
        }
        (tasks, episodes)
    }

    #[test]
    fn same_seed_same_split_and_no_task_both_ways() {
        let (tasks, episodes) = dataset(&[("kitchen", 6), ("study", 4)], 5);
        let opts = SplitOptions::new()
            .seed(7)
            .unseen(UnseenRule::Count(3))
            .val(ValRule::Episodes(1));
        let a = Splits::compute(&tasks, &episodes, &opts).unwrap();
        let b = Splits::compute(&tasks, &episodes, &opts).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.unseen_tasks.len(), 3);
        assert_eq!(a.seen_tasks.len(), 7);
        // Failed episodes are in no split.
        assert_eq!(a.failed_episodes.len(), 10);
        for e in &a.failed_episodes {
            assert_eq!(a.split_of(*e), None);
        }
        for t in &a.seen_tasks {
            assert_eq!((t.episodes.len(), t.val_episodes.len()), (3, 1));
        }
        a.check().unwrap();
        let other = Splits::compute(&tasks, &episodes, &opts.clone().seed(8)).unwrap();
        let sets: Vec<Vec<i64>> = (0..20)
            .map(|s| {
                Splits::compute(&tasks, &episodes, &opts.clone().seed(s))
                    .unwrap()
                    .unseen_tasks
                    .iter()
                    .map(|t| t.task_index)
                    .collect()
            })
            .collect();
        assert!(
            sets.iter().any(|s| *s != sets[0]),
            "the seed changes the split"
        );
        other.check().unwrap();
    }

    #[test]
    fn by_group_holds_out_in_proportion() {
        let (tasks, episodes) = dataset(&[("kitchen", 10), ("living", 6), ("study", 4)], 3);
        for seed in 0..10 {
            let s = Splits::compute(
                &tasks,
                &episodes,
                &SplitOptions::new()
                    .seed(seed)
                    .unseen(UnseenRule::Fraction(0.25))
                    .by_group(true),
            )
            .unwrap();
            let count = |g: &str| s.unseen_tasks.iter().filter(|t| t.group == g).count();
            assert_eq!(
                (count("kitchen"), count("living"), count("study")),
                (3, 1, 1)
            );
        }
        assert_eq!(split::apportion(5, &[10, 6, 4]), vec![3, 1, 1]);
        assert_eq!(split::apportion(3, &[1, 1, 1]), vec![1, 1, 1]);
        assert_eq!(split::apportion(2, &[5, 5, 5]), vec![1, 1, 0]);
    }

    #[test]
    fn small_tasks_are_reported_and_named_tasks_checked() {
        let (mut tasks, mut episodes) = dataset(&[("a", 3)], 3);
        tasks.push(TaskRecord {
            task_index: 3,
            task: "lonely".into(),
            group: "a".into(),
        });
        episodes.push(EpisodeRecord {
            episode_index: 100,
            task_index: 3,
            length: 4,
            success: true,
            source: String::new(),
            start_time_ns: 0,
            steps_file: String::new(),
        });
        let s = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Tasks(vec!["task 1".into()])),
        )
        .unwrap();
        assert_eq!(s.too_few_demos.len(), 1);
        assert_eq!(s.too_few_demos[0].demos, 1);
        assert_eq!(s.split_of(100), None);
        assert_eq!(s.unseen_tasks[0].task, "task 1");
        assert!(s.is_unseen(1));
        let err = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Tasks(vec!["lonely".into()])),
        )
        .unwrap_err();
        assert!(err.to_string().contains("fewer than --min-demos"), "{err}");
        let err = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Tasks(vec!["nope".into()])),
        )
        .unwrap_err();
        assert!(err.to_string().contains("not in"), "{err}");
        assert!(
            Splits::compute(
                &tasks,
                &episodes,
                &SplitOptions::new().unseen(UnseenRule::Count(3))
            )
            .is_err()
        );
    }

    #[test]
    fn files_round_trip_and_bad_manifests_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (tasks, episodes) = dataset(&[("a", 4)], 4);
        let s = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Count(1)),
        )
        .unwrap();
        s.save(dir.path()).unwrap();
        assert_eq!(Splits::load(dir.path()).unwrap(), s);
        let mut m = Manifest {
            format: SHARDS_FORMAT.into(),
            version: SHARDS_VERSION,
            k: 5,
            trace_camera: Some("third_view".into()),
            fps: 30.0,
            cameras: vec![],
            state_names: vec![],
            action_names: vec![],
            source: "d".into(),
            split_seed: 0,
            tasks: vec![ManifestTask {
                task_index: 0,
                task: "t".into(),
                group: String::new(),
                unseen: false,
            }],
            shards: vec![ShardRecord {
                file: shard_file(SplitName::Train, 0),
                split: SplitName::Train,
                rows: 7,
                bytes: 1,
                episodes: vec![
                    ShardEpisode {
                        episode_index: 1,
                        task_index: 0,
                        row_start: 0,
                        row_count: 3,
                    },
                    ShardEpisode {
                        episode_index: 2,
                        task_index: 0,
                        row_start: 3,
                        row_count: 4,
                    },
                ],
            }],
        };
        m.save(dir.path()).unwrap();
        let back = Manifest::load(dir.path()).unwrap();
        assert_eq!(back, m);
        assert_eq!(back.episodes_of_task(0, SplitName::Train).len(), 2);
        assert_eq!(back.rows(SplitName::Train), 7);
        assert_eq!(back.find_episode(2).unwrap().1.row_start, 3);
        m.shards[0].rows = 8;
        m.save(dir.path()).unwrap();
        assert!(
            Manifest::load(dir.path())
                .unwrap_err()
                .to_string()
                .contains("cover 7")
        );
        let text = std::fs::read_to_string(dir.path().join(MANIFEST_JSON)).unwrap();
        assert!(text.contains("\"split\": \"train\""));
    }
}
