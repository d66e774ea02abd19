//! Generating a set of recordings: options, the parallel driver, `scenes.json`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tracekit_schema::{Camera, ImageFlip, Pose, Progress};

use crate::Rng;
use crate::episode::{Episode, EpisodeRecord, EpisodeSpec, FrameTruth, Sink};
use crate::error::{Error, Result, SynthOption};
use crate::mcap_sink::McapSink;
use crate::render::{GripperLook, Light, TableTexture};
use crate::rig::Rig;
use crate::scene::{Task, choose_tasks, unseen_combinations};

/// File formats of the recordings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// ROS 2 MCAP (CDR), one `episode_NNNN.mcap` per episode.
    Mcap,
    /// ROS 1 bag v2.0, one `episode_NNNN.bag` per episode.
    Ros1,
    /// LIBERO arrays staged in `REC/.libero/` (see [`crate::libero`]), one HDF5 per task
    /// once packed; images stored upside down.
    Libero,
}

impl Format {
    /// The file extension of one episode's recording (`mcap`, `bag`; `hdf5` for LIBERO).
    pub fn extension(self) -> &'static str {
        match self {
            Format::Mcap => "mcap",
            Format::Ros1 => "bag",
            Format::Libero => "hdf5",
        }
    }
}

/// What to generate.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    episodes: usize,
    seed: u64,
    fps: f64,
    width: u32,
    height: u32,
    fail_rate: f64,
    n_tasks: usize,
    tasks: Vec<Task>,
    format: Format,
    max_pauses: usize,
    jpeg_quality: u8,
    noise_sigma: f32,
    flip: ImageFlip,
    camera_move: Option<CameraMove>,
    look: Look,
    held_out_combinations: usize,
}

/// How the recordings look beyond the scene: the gripper, the table, the lights and the
/// camera's placement. The default is the look of every set before these options existed
/// (and gives byte-identical files).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Look {
    /// The gripper's shape and colours.
    pub gripper: GripperLook,
    /// The table.
    pub background: Background,
    /// The lights.
    pub lighting: Lighting,
    /// Each episode's third-view camera eye moved by up to this many metres per axis
    /// (uniform), still looking at the same point of the table; 0 = fixed camera.
    pub camera_jitter_m: f64,
}

impl Look {
    /// Whether this is the default look (then `scenes.json` leaves it out).
    pub fn is_default(&self) -> bool {
        *self == Look::default()
    }

    /// Episode `index`'s lights: the planned ones, or with varied lighting its own draw.
    pub fn light(&self, seed: u64, index: u64, planned: Light) -> Light {
        match self.lighting {
            Lighting::Standard => planned,
            Lighting::Varied => Light::varied(&mut Rng::pcg32(seed, index).derive(40)),
        }
    }

    /// Episode `index`'s table, or `None` for the set's shared wooden table.
    pub fn cluttered_table(&self, seed: u64, index: u64) -> Option<TableTexture> {
        (self.background == Background::Clutter)
            .then(|| TableTexture::cluttered(table_salt(seed) ^ ((index + 1) << 32)))
    }

    /// Episode `index`'s rig: `rig` with its third view moved by the camera jitter.
    pub fn jittered(&self, rig: &Rig, seed: u64, index: u64) -> Option<Rig> {
        let j = self.camera_jitter_m;
        if j <= 0.0 {
            return None;
        }
        let mut rng = Rng::pcg32(seed, index).derive(41);
        let offset = [rng.range(-j, j), rng.range(-j, j), rng.range(-j, j)];
        Some(rig.with_third_view_moved(offset))
    }
}

/// The seed of a set's wooden table.
pub fn table_salt(seed: u64) -> u64 {
    seed ^ 0x7AB1E
}

/// The table under the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Background {
    /// Wooden planks, the same for every episode of a seed.
    #[default]
    Wood,
    /// The planks under a litter of flat things in any colour, different in every episode.
    Clutter,
}

/// The lights of each episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Lighting {
    /// A light from the same side, a narrow range of brightness and colour.
    #[default]
    Standard,
    /// Any direction, dim to bright, warm to cold (`Light::varied`), per episode.
    Varied,
}

/// The third-view camera moved between recording days: from episode `from_episode` on, its eye
/// is `offset_m` (base frame, metres) away, still looking at the same point of the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraMove {
    /// The first episode recorded from the moved camera.
    pub from_episode: usize,
    /// How far its eye moved, base frame, metres.
    pub offset_m: [f64; 3],
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            episodes: 20,
            seed: 0,
            fps: 30.0,
            width: 320,
            height: 240,
            fail_rate: 0.0,
            n_tasks: 6,
            tasks: Vec::new(),
            format: Format::Mcap,
            max_pauses: 3,
            jpeg_quality: 85,
            noise_sigma: 2.0,
            flip: ImageFlip::None,
            camera_move: None,
            look: Look::default(),
            held_out_combinations: 0,
        }
    }
}

impl SynthOptions {
    /// 20 episodes of 6 tasks, 320x240 at 30 Hz, seed 0, MCAP.
    pub fn new() -> Self {
        Self::default()
    }
    /// Number of episodes (at least 1).
    pub fn episodes(mut self, n: usize) -> Self {
        self.episodes = n;
        self
    }
    /// The seed: the same seed gives byte-identical files.
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Camera frame rate, Hz (5..=60).
    pub fn fps(mut self, fps: f64) -> Self {
        self.fps = fps;
        self
    }
    /// Image size, pixels (each 32..=4096).
    pub fn size(mut self, width: u32, height: u32) -> Self {
        self.width = width;
        self.height = height;
        self
    }
    /// Fraction of episodes (rounded) that fail: a missed grasp or poke.
    pub fn fail_rate(mut self, rate: f64) -> Self {
        self.fail_rate = rate;
        self
    }
    /// Number of distinct tasks drawn from the catalogue (ignored when tasks are given).
    pub fn n_tasks(mut self, n: usize) -> Self {
        self.n_tasks = n;
        self
    }
    /// Exactly these tasks, cycled over the episodes.
    pub fn tasks(mut self, tasks: Vec<Task>) -> Self {
        self.tasks = tasks;
        self
    }
    /// The recording format.
    pub fn format(mut self, format: Format) -> Self {
        self.format = format;
        self
    }
    /// Up to this many pauses per episode (at least one when > 0).
    pub fn max_pauses(mut self, n: usize) -> Self {
        self.max_pauses = n;
        self
    }
    /// JPEG quality of the frames (1..=100).
    pub fn jpeg_quality(mut self, q: u8) -> Self {
        self.jpeg_quality = q;
        self
    }
    /// Standard deviation of the sensor noise, in 8-bit levels.
    pub fn noise(mut self, sigma: f32) -> Self {
        self.noise_sigma = sigma;
        self
    }
    /// How stored images relate to the pinhole image (LIBERO stores them upside down).
    pub fn flip(mut self, flip: ImageFlip) -> Self {
        self.flip = flip;
        self
    }
    /// Move the third-view camera from an episode on (a second recording day).
    pub fn camera_move(mut self, camera_move: Option<CameraMove>) -> Self {
        self.camera_move = camera_move;
        self
    }
    /// The gripper, table, lights and camera jitter.
    pub fn look(mut self, look: Look) -> Self {
        self.look = look;
        self
    }

    /// Add `n` put tasks (after the others) that recombine objects and receptacles of the
    /// other tasks into pairs none of them has, to be held out as unseen tasks (see
    /// [`unseen_combinations`]). 0 (the default) adds none.
    pub fn held_out_combinations(mut self, n: usize) -> Self {
        self.held_out_combinations = n;
        self
    }

    fn check(&self) -> Result<()> {
        let bad = |option, value: String, rule| {
            Err(Error::OutOfRange {
                option,
                value,
                rule,
            })
        };
        if self.episodes == 0 {
            return bad(SynthOption::Episodes, "0".into(), "must be at least 1");
        }
        if !(self.fps.is_finite() && (5.0..=60.0).contains(&self.fps)) {
            return bad(SynthOption::Fps, self.fps.to_string(), "is outside 5..60");
        }
        if !(32..=4096).contains(&self.width) || !(32..=4096).contains(&self.height) {
            let size = format!("{}x{}", self.width, self.height);
            return bad(SynthOption::Size, size, "is outside 32..4096");
        }
        if !(0.0..=1.0).contains(&self.fail_rate) {
            let rate = self.fail_rate.to_string();
            return bad(SynthOption::FailRate, rate, "is outside 0..1");
        }
        if self.tasks.is_empty() && self.n_tasks == 0 {
            return bad(SynthOption::Tasks, "0".into(), "must be at least 1");
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            let q = self.jpeg_quality.to_string();
            return bad(SynthOption::JpegQuality, q, "is outside 1..100");
        }
        if !(self.noise_sigma.is_finite() && self.noise_sigma >= 0.0) {
            let sigma = self.noise_sigma.to_string();
            return bad(SynthOption::Noise, sigma, "must be >= 0");
        }
        if let Some(m) = self.camera_move {
            let norm = m.offset_m.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm.is_finite() && norm <= 0.5) {
                let offset = format!("{:?}", m.offset_m);
                return bad(
                    SynthOption::CameraMove,
                    offset,
                    "must be finite and at most 0.5 m",
                );
            }
        }
        let jitter = self.look.camera_jitter_m;
        if !(jitter.is_finite() && (0.0..=0.1).contains(&jitter)) {
            let j = jitter.to_string();
            return bad(SynthOption::CameraJitter, j, "is outside 0..0.1 m");
        }
        if self.held_out_combinations > 0 {
            let found = self.held_out_tasks().len();
            if found < self.held_out_combinations {
                return Err(Error::TooFewCombinations {
                    asked: self.held_out_combinations,
                    found,
                });
            }
        }
        Ok(())
    }

    /// The episodes these options describe.
    pub fn specs(&self) -> Result<Vec<EpisodeSpec>> {
        self.check()?;
        let tasks = self.task_list();
        let mut rng = Rng::pcg32(self.seed, u64::MAX);
        let mut order: Vec<usize> = (0..self.episodes).collect();
        rng.shuffle(&mut order);
        let n_fail = (self.fail_rate * self.episodes as f64).round() as usize;
        let mut fail = vec![false; self.episodes];
        for &i in order.iter().take(n_fail) {
            fail[i] = true;
        }
        Ok((0..self.episodes)
            .map(|index| EpisodeSpec {
                index,
                task: tasks[index % tasks.len()].clone(),
                fail: fail[index],
                fps: self.fps,
                max_pauses: self.max_pauses,
                seed: self.seed,
                jpeg_quality: self.jpeg_quality,
                noise_sigma: self.noise_sigma,
            })
            .collect())
    }

    /// The tasks of the set: the chosen or given ones, then the held-out combinations.
    pub fn task_list(&self) -> Vec<Task> {
        let mut tasks = self.base_tasks();
        tasks.extend(self.held_out_tasks());
        tasks
    }

    fn base_tasks(&self) -> Vec<Task> {
        if self.tasks.is_empty() {
            choose_tasks(self.n_tasks, &mut Rng::pcg32(self.seed, u64::MAX - 1))
        } else {
            self.tasks.clone()
        }
    }

    /// The tasks `held_out_combinations` adds (empty by default).
    pub fn held_out_tasks(&self) -> Vec<Task> {
        if self.held_out_combinations == 0 {
            return Vec::new();
        }
        unseen_combinations(
            &self.base_tasks(),
            self.held_out_combinations,
            &mut Rng::pcg32(self.seed, u64::MAX - 2),
        )
    }

    /// The cameras and gripper of these options (LIBERO frames always flipped vertically).
    pub fn rig(&self) -> Rig {
        let flip = if self.format == Format::Libero {
            ImageFlip::Vertical
        } else {
            self.flip
        };
        Rig {
            gripper: self.look.gripper,
            ..Rig::new(self.width, self.height, flip)
        }
    }
}

/// Calibration as `scenes.json` records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CamerasRecord {
    /// The third-view camera with its `base_from_camera`.
    pub third_view: Camera,
    /// Intrinsics; the pose follows the end effector.
    pub wrist: Camera,
    /// The wrist camera's pose on the end effector.
    pub tool_from_wrist: Pose,
    /// The third view from `--camera-move`'s episode on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub moved_third_view: Option<MovedCamera>,
    /// Each episode's third view (by file stem) when `--camera-jitter` moved it.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub jittered_third_view: BTreeMap<String, Camera>,
}

/// A third-view camera that moved, and the first episode it recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MovedCamera {
    /// The first episode recorded from the moved camera.
    pub from_episode: usize,
    /// The moved camera.
    pub camera: Camera,
}

/// `scenes.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenesFile {
    /// `tracekit-synth-scenes`.
    pub format: String,
    /// Version of this layout (1).
    pub version: u32,
    /// The set's seed.
    pub seed: u64,
    /// Camera frame rate, Hz.
    pub fps: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The recording format.
    pub recording_format: Format,
    /// The cameras' calibration.
    pub cameras: CamerasRecord,
    /// Gripper, table, lights and camera jitter, when not the default.
    #[serde(default, skip_serializing_if = "Look::is_default")]
    pub look: Look,
    /// The task labels, in catalogue order of the set.
    pub tasks: Vec<String>,
    /// Tasks recombining seen objects and receptacles, meant to be held out
    /// (`--held-out-combinations`); absent when none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub held_out_tasks: Vec<String>,
    /// By file stem (`episode_0003`).
    pub episodes: BTreeMap<String, EpisodeRecord>,
}

impl ScenesFile {
    /// `scenes.json` of a set made with `options` holding `episodes` (the cameras of the
    /// standard rig, no camera move).
    pub fn for_options(options: &SynthOptions, episodes: BTreeMap<String, EpisodeRecord>) -> Self {
        let rig = options.rig();
        ScenesFile {
            format: "tracekit-synth-scenes".into(),
            version: 1,
            seed: options.seed,
            fps: options.fps,
            width: options.width,
            height: options.height,
            recording_format: options.format,
            cameras: CamerasRecord {
                third_view: rig.third_view,
                wrist: rig.wrist,
                tool_from_wrist: rig.tool_from_wrist,
                moved_third_view: None,
                jittered_third_view: BTreeMap::new(),
            },
            look: options.look,
            tasks: options.task_list().iter().map(Task::label).collect(),
            held_out_tasks: options.held_out_tasks().iter().map(Task::label).collect(),
            episodes,
        }
    }

    /// Reads a `scenes.json`.
    pub fn load(path: &Path) -> Result<ScenesFile> {
        let text = std::fs::read_to_string(path).map_err(Error::io("reading", path))?;
        serde_json::from_str(&text).map_err(|source| Error::Json {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// What a run produced.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Episodes written.
    pub episodes: usize,
    /// Third-view frames over all episodes.
    pub frames: usize,
    /// Episodes whose demonstration fails.
    pub failures: usize,
    /// Inserted zero-motion steps over all episodes.
    pub pause_frames: usize,
    /// Bytes written.
    pub bytes: u64,
    /// The task labels.
    pub tasks: Vec<String>,
    /// The recordings, in episode order.
    pub files: Vec<PathBuf>,
    /// `ground_truth.parquet`.
    pub ground_truth: PathBuf,
    /// `scenes.json`.
    pub scenes: PathBuf,
}

/// One recorded episode: stem, frame truths, scene record, file, jittered third view.
type Recorded = (
    String,
    Vec<FrameTruth>,
    EpisodeRecord,
    PathBuf,
    Option<Camera>,
);

/// A sink for one episode of `format`.
fn create_sink(
    format: Format,
    out: &Path,
    spec: &EpisodeSpec,
    demo: usize,
) -> Result<Box<dyn Sink>> {
    let path = out.join(format!("{}.{}", spec.stem(), format.extension()));
    Ok(match format {
        Format::Mcap => Box::new(McapSink::create(&path)?),
        Format::Ros1 => Box::new(crate::ros1::BagSink::create(&path)?),
        Format::Libero => Box::new(crate::libero::LiberoSink::create(
            &out.join(crate::libero::STAGING).join(spec.stem()),
            &spec.task.label(),
            demo,
            spec.fps,
        )?),
    })
}

/// Generates the recordings into `out` (created if missing; must not hold recordings
/// already). `progress` advances by one after each recorded episode.
pub fn generate(out: &Path, options: &SynthOptions, progress: &dyn Progress) -> Result<Summary> {
    let specs = options.specs()?;
    std::fs::create_dir_all(out).map_err(Error::io("creating", out))?;
    let gt_path = out.join("ground_truth.parquet");
    let scenes_path = out.join("scenes.json");
    let ext = options.format.extension();
    if gt_path.exists()
        || scenes_path.exists()
        || specs
            .iter()
            .any(|s| out.join(format!("{}.{ext}", s.stem())).exists())
    {
        return Err(Error::NotEmpty {
            path: out.to_path_buf(),
        });
    }
    let rig = options.rig();
    let moved = options
        .camera_move
        .map(|m| (m.from_episode, rig.with_third_view_moved(m.offset_m)));
    // LIBERO: demo number of each episode within its task's file.
    let mut per_task: BTreeMap<String, usize> = BTreeMap::new();
    let demos: Vec<usize> = specs
        .iter()
        .map(|s| {
            let n = per_task.entry(s.task.label()).or_insert(0);
            *n += 1;
            *n - 1
        })
        .collect();
    let table = TableTexture::new(table_salt(options.seed));
    let results: Vec<Result<Recorded>> = specs
        .par_iter()
        .zip(demos.par_iter())
        .map(|(spec, &demo)| {
            let (stem, path) = match options.format {
                Format::Libero => {
                    let file = crate::libero::file_stem(&spec.task.label());
                    (
                        format!("{file}/demo_{demo}"),
                        out.join(format!("{file}.hdf5")),
                    )
                }
                _ => (spec.stem(), out.join(format!("{}.{ext}", spec.stem()))),
            };
            let mut episode = Episode::plan(spec)?;
            episode.light = options
                .look
                .light(spec.seed, spec.index as u64, episode.light);
            let mut sink = create_sink(options.format, out, spec, demo)?;
            let rig = match &moved {
                Some((from, moved)) if spec.index >= *from => moved,
                _ => &rig,
            };
            let jittered = options.look.jittered(rig, options.seed, spec.index as u64);
            let rig = jittered.as_ref().unwrap_or(rig);
            let cluttered = options
                .look
                .cluttered_table(options.seed, spec.index as u64);
            let table = cluttered.as_ref().unwrap_or(&table);
            let (truth, record) = episode.record(rig, table, sink.as_mut())?;
            progress.advance(1);
            tracing::debug!(episode = %stem, frames = truth.len(), "recorded");
            let jittered = jittered.map(|r| r.third_view);
            Ok((stem, truth, record, path, jittered))
        })
        .collect();
    let mut truths = Vec::with_capacity(results.len());
    let mut episodes = BTreeMap::new();
    let mut files = Vec::new();
    let mut jittered_third_view = BTreeMap::new();
    for r in results {
        let (stem, truth, record, path, jittered) = r?;
        if let Some(camera) = jittered {
            jittered_third_view.insert(stem.clone(), camera);
        }
        episodes.insert(stem.clone(), record);
        truths.push((stem, truth));
        files.push(path);
    }
    crate::truth::write(&gt_path, &truths)?;
    let mut scenes = ScenesFile::for_options(options, episodes);
    scenes.cameras.moved_third_view = moved.as_ref().map(|(from, r)| MovedCamera {
        from_episode: *from,
        camera: r.third_view,
    });
    scenes.cameras.jittered_third_view = jittered_third_view;
    let tasks = scenes.tasks.clone();
    tracekit_schema::fsio::save_json_without_newline(&scenes_path, &scenes)?;
    if options.format == Format::Libero {
        files.sort();
        files.dedup();
    }
    let mut bytes = 0;
    let written: Vec<&PathBuf> = if options.format == Format::Libero {
        bytes += crate::libero::pack(out)?;
        Vec::new()
    } else {
        files.iter().collect()
    };
    for f in written.into_iter().chain([&gt_path, &scenes_path]) {
        bytes += std::fs::metadata(f)
            .map_err(Error::io("reading the size of", f))?
            .len();
    }
    let frames = truths.iter().map(|t| t.1.len()).sum();
    Ok(Summary {
        episodes: scenes.episodes.len(),
        frames,
        failures: scenes.episodes.values().filter(|e| !e.success).count(),
        pause_frames: scenes.episodes.values().map(|e| e.pause_frames).sum(),
        bytes,
        tasks,
        files,
        ground_truth: gt_path,
        scenes: scenes_path,
    })
}
