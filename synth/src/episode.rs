//! One demonstration: scene, motion, pauses, rendered frames and the ground truth of every
//! frame, streamed to a [`Sink`] in time order.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tracekit_schema::{Camera, Pose};

use crate::Rng;
use crate::error::Result;
use crate::motion::{HandState, Motion, Timeline};
use crate::render::{self, Canvas, GripperPose, Item, Light, Rays, TableTexture, View};
use crate::rig::Rig;
use crate::scene::{Scene, Shape, Task};

/// End-effector pose rate of the recordings.
pub const POSE_RATE_HZ: f64 = 100.0;
/// Gripper joint-state rate.
pub const GRIPPER_RATE_HZ: f64 = 50.0;
/// Recording clock of episode 0 (a fixed date, never the wall clock: files are reproducible).
pub const CLOCK_ORIGIN_NS: i64 = 1_760_000_000_000_000_000;

/// What to generate for one episode.
#[derive(Debug, Clone)]
pub struct EpisodeSpec {
    /// Index of the episode in the set (`episode_NNNN`).
    pub index: usize,
    /// The task demonstrated.
    pub task: Task,
    /// Whether the demonstration misses its grasp or poke.
    pub fail: bool,
    /// Camera frame rate, Hz.
    pub fps: f64,
    /// Inserted pauses: at most this many.
    pub max_pauses: usize,
    /// Seed of the episode's draws.
    pub seed: u64,
    /// JPEG quality of the frames, 1..=100.
    pub jpeg_quality: u8,
    /// Standard deviation of the sensor noise, 8-bit levels.
    pub noise_sigma: f32,
}

impl EpisodeSpec {
    /// `episode_NNNN`.
    pub fn stem(&self) -> String {
        format!("episode_{:04}", self.index)
    }
}

/// The truth of one third-view frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTruth {
    /// Frame index within the episode.
    pub frame: i64,
    /// Frame stamp, recording clock.
    pub time_ns: i64,
    /// xyz + quaternion xyzw at the frame time.
    pub ee_pose: [f64; 7],
    /// 0 open .. 1 closed.
    pub gripper: f32,
    /// Projection of the tool point into the stored third-view image (`None` behind it).
    pub point_px: Option<[f32; 2]>,
    /// Whether the tool point's pixel lies inside the image.
    pub visible: bool,
    /// Whether the frame lies in an inserted pause.
    pub paused: bool,
}

/// An item of a scene as `scenes.json` lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ItemRecord {
    /// Catalogue name (`hippo`, `red box`).
    pub name: String,
    /// Its shape.
    pub shape: Shape,
    /// Base colour, sRGB.
    pub colour: [u8; 3],
    /// Metres (see [`Shape`]).
    pub size: [f64; 3],
    /// Footprint centre at the start, base frame.
    pub position: [f64; 3],
    /// Rotation about the vertical, radians.
    pub yaw: f64,
    /// Footprint centre at the end (moved objects differ).
    pub final_position: [f64; 3],
}

/// The summary of one episode in `scenes.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// The task label.
    pub task: String,
    /// `poke` or `put`.
    pub family: String,
    /// The object of the task.
    pub object: String,
    /// The receptacle of a put task.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub receptacle: Option<String>,
    /// Whether the demonstration achieves its task.
    pub success: bool,
    /// Third-view frames.
    pub frames: usize,
    /// Zero-motion steps inserted (the steps the no-op filter removes; the last step's
    /// zero action, which every episode has, is not counted).
    pub pause_frames: usize,
    /// (first frame, steps) of each pause.
    pub pauses: Vec<(usize, usize)>,
    /// Stamp of the first frame, recording clock.
    pub start_time_ns: i64,
    /// From the first to the last frame, seconds.
    pub duration_secs: f64,
    /// The objects on the table.
    pub objects: Vec<ItemRecord>,
    /// The receptacles on the table.
    pub receptacles: Vec<ItemRecord>,
}

/// The messages of a recording, in time order. Implemented by each output format.
pub trait Sink {
    /// Once, at the start (static transform, task label, camera calibration).
    fn start(&mut self, start_ns: i64, task: &str, rig: &Rig) -> Result<()>;
    /// A third-view and a wrist frame taken at `stamp_ns`, JPEG-encoded.
    fn frame(
        &mut self,
        stamp_ns: i64,
        third_view: &[u8],
        wrist: &[u8],
        truth: &FrameTruth,
        hand: &HandState,
    ) -> Result<()>;
    /// An end-effector pose sample.
    fn pose(&mut self, stamp_ns: i64, pose: &Pose) -> Result<()>;
    /// A gripper joint sample (finger position, metres).
    fn gripper(&mut self, stamp_ns: i64, finger_m: f64) -> Result<()>;
    /// Once, at the end.
    fn finish(&mut self, end_ns: i64, success: bool) -> Result<()>;
}

/// A planned, not yet rendered episode.
pub struct Episode {
    /// What was asked for.
    pub spec: EpisodeSpec,
    /// The table and its items.
    pub scene: Scene,
    /// The hand's trajectory.
    pub motion: Motion,
    /// Where the pauses fall in time.
    pub timeline: Timeline,
    /// The episode's light.
    pub light: Light,
    /// Stamp of the first frame, recording clock.
    pub start_ns: i64,
    rng: Rng,
}

const MIN_FRAMES_AT_30: f64 = 84.0;
const MAX_FRAMES_AT_30: f64 = 196.0;

impl Episode {
    /// Plans the scene, the motion and the pauses; lengths fall within about 80 to 200 steps
    /// at 30 Hz.
    pub fn plan(spec: &EpisodeSpec) -> Result<Episode> {
        let root = Rng::pcg32(spec.seed, spec.index as u64);
        let mut scene_rng = root.derive(1);
        let scene = Scene::random(&spec.task, &mut scene_rng)?;
        let mut motion_rng = root.derive(2);
        let mut motion = Motion::plan(&scene, spec.fail, &mut motion_rng);
        let pause_rng = root.derive(3);
        let plan_pauses = |m: &Motion| {
            Timeline::new(
                m.duration(),
                spec.fps,
                &mut pause_rng.clone(),
                spec.max_pauses,
            )
        };
        let mut timeline = plan_pauses(&motion);
        // Keep episodes within about 80..200 steps at 30 Hz: stretch or compress the motion
        // (pauses stay as drawn) until the span fits.
        let (lo, hi) = (MIN_FRAMES_AT_30 / 30.0, MAX_FRAMES_AT_30 / 30.0);
        for _ in 0..4 {
            let span = timeline.span_secs();
            if (lo..=hi).contains(&span) {
                break;
            }
            let pauses = span - motion.duration();
            let target = if span < lo { lo + 0.05 } else { hi - 0.05 };
            motion.scale_time(((target - pauses) / motion.duration()).max(0.2));
            timeline = plan_pauses(&motion);
        }
        let light = Light::random(&mut root.derive(4));
        let start_ns = CLOCK_ORIGIN_NS
            + spec.index as i64 * 120_000_000_000
            + (root.derive(5).f64() * 1e9) as i64;
        Ok(Episode {
            spec: spec.clone(),
            scene,
            motion,
            timeline,
            light,
            start_ns,
            rng: root.derive(6),
        })
    }

    fn tau_at(&self, stamp_ns: i64) -> f64 {
        self.timeline.tau(stamp_ns - self.start_ns).max(0.0)
    }

    /// The items of the scene at active time `tau`: standing ones (receptacles with their
    /// contents) and the one in the gripper.
    fn items_at(&self, tau: f64) -> (Vec<Item<'_>>, Option<Item<'_>>) {
        let mut receptacles = receptacle_items(&self.scene);
        let mut standing = Vec::new();
        let mut held = None;
        for (i, o) in self.scene.objects.iter().enumerate() {
            let (position, yaw) = self.motion.object_pose(&self.scene, i, tau);
            let item = Item {
                placed: o,
                position,
                yaw,
                contents: Vec::new(),
            };
            match self.motion.grasp {
                Some(g) if g.object == i && tau >= g.attach_tau && tau < g.release_tau => {
                    held = Some(item);
                }
                Some(g) if g.object == i && tau >= g.release_tau => {
                    let inside = receptacles.iter_mut().find(|r| {
                        (r.position.x - position.x).hypot(r.position.y - position.y)
                            < r.placed.radius()
                    });
                    match inside {
                        Some(r) => r.contents.push(item),
                        None => standing.push(item),
                    }
                }
                _ => standing.push(item),
            }
        }
        standing.extend(receptacles);
        (standing, held)
    }

    /// The ground truth of frame `k`.
    pub fn truth(&self, rig: &Rig, k: usize) -> (FrameTruth, HandState) {
        let stamp = self.start_ns + self.timeline.frame_ns(k);
        let hand = self.motion.hand(self.tau_at(stamp));
        let p = hand.pose.position;
        let q = hand.pose.xyzw();
        let px = rig.third_view.project(&p);
        let visible = px.is_some_and(|px| rig.third_view.contains(&px));
        (
            FrameTruth {
                frame: k as i64,
                time_ns: stamp,
                ee_pose: [p.x, p.y, p.z, q[0], q[1], q[2], q[3]],
                gripper: hand.closure() as f32,
                point_px: px.map(|px| [px.x as f32, px.y as f32]),
                visible,
                paused: self.timeline.paused(k),
            },
            hand,
        )
    }

    /// Renders and streams the episode to `sink`; returns every frame's truth and the
    /// record for `scenes.json`.
    pub fn record(
        mut self,
        rig: &Rig,
        table: &TableTexture,
        sink: &mut dyn Sink,
    ) -> Result<(Vec<FrameTruth>, EpisodeRecord)> {
        let task = self.spec.task.label();
        sink.start(self.start_ns, &task, rig)?;
        let third = View::new(&rig.third_view);
        let mut third_bg = Canvas::new(
            rig.third_view.width as usize,
            rig.third_view.height as usize,
        );
        render::background(
            &third,
            &self.light,
            &mut third_bg,
            table,
            &Rays::new(&rig.third_view),
        );
        let wrist_rays = Rays::new(&rig.wrist);
        let frames = self.timeline.frames;
        let last_frame_ns = self.start_ns + self.timeline.frame_ns(frames - 1);
        // Streams not aligned with the frames: each starts a little before the first frame.
        let pose_period = (1e9 / POSE_RATE_HZ) as i64;
        let grip_period = (1e9 / GRIPPER_RATE_HZ) as i64;
        let mut next_pose = self.start_ns - 1 - (self.rng.f64() * (pose_period - 2) as f64) as i64;
        let mut next_grip = self.start_ns - 1 - (self.rng.f64() * (grip_period - 2) as f64) as i64;
        let end_ns = last_frame_ns + pose_period + 1;
        let mut truths = Vec::with_capacity(frames);
        let mut frame = 0usize;
        let mut noise = self.rng.derive(7);
        while frame < frames || next_pose <= end_ns || next_grip <= end_ns {
            let frame_ns = if frame < frames {
                self.start_ns + self.timeline.frame_ns(frame)
            } else {
                i64::MAX
            };
            let t = frame_ns.min(next_pose).min(next_grip);
            if t == next_pose {
                let hand = self.motion.hand(self.tau_at(t));
                sink.pose(t, &hand.pose)?;
                next_pose = if t > end_ns {
                    i64::MAX
                } else {
                    t + pose_period
                };
                continue;
            }
            if t == next_grip {
                let hand = self.motion.hand(self.tau_at(t));
                sink.gripper(t, hand.finger_m)?;
                next_grip = if t > end_ns {
                    i64::MAX
                } else {
                    t + grip_period
                };
                continue;
            }
            let (truth, hand) = self.truth(rig, frame);
            let tau = self.tau_at(frame_ns);
            let (items, held) = self.items_at(tau);
            let gripper = GripperPose {
                pose: hand.pose,
                finger_m: hand.finger_m,
                look: rig.gripper,
            };
            // Per-frame flicker of the lights.
            let flicker = 1.0 + (noise.f64() as f32 - 0.5) * 0.02;
            let exposure = self.light.exposure * flicker;
            let canvas = render::render(
                &third,
                &self.light,
                &third_bg,
                &items,
                held.as_ref(),
                &gripper,
            );
            let third_rgb =
                canvas.finish(exposure, self.light.tint, self.spec.noise_sigma, &mut noise);
            let wrist_cam: Camera = rig.wrist_at(&hand.pose);
            let wrist_view = View::new(&wrist_cam);
            let mut wrist_bg = Canvas::new(wrist_cam.width as usize, wrist_cam.height as usize);
            render::background(&wrist_view, &self.light, &mut wrist_bg, table, &wrist_rays);
            let canvas = render::render(
                &wrist_view,
                &self.light,
                &wrist_bg,
                &items,
                held.as_ref(),
                &gripper,
            );
            let wrist_rgb =
                canvas.finish(exposure, self.light.tint, self.spec.noise_sigma, &mut noise);
            let q = self.spec.jpeg_quality;
            let third_jpeg =
                encode_jpeg(&third_rgb, rig.third_view.width, rig.third_view.height, q)?;
            let wrist_jpeg = encode_jpeg(&wrist_rgb, wrist_cam.width, wrist_cam.height, q)?;
            sink.frame(frame_ns, &third_jpeg, &wrist_jpeg, &truth, &hand)?;
            truths.push(truth);
            frame += 1;
        }
        let success = self.motion.success;
        sink.finish(end_ns + 1, success)?;
        let record = self.scene_record(success);
        Ok((truths, record))
    }

    fn scene_record(&self, success: bool) -> EpisodeRecord {
        let end_tau = self.motion.duration();
        let objects = self
            .scene
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let (p, _) = self.motion.object_pose(&self.scene, i, end_tau);
                ItemRecord {
                    name: o.name.clone(),
                    shape: o.shape,
                    colour: o.colour,
                    size: o.size,
                    position: o.position,
                    yaw: o.yaw,
                    final_position: [p.x, p.y, p.z],
                }
            })
            .collect();
        let receptacles = self
            .scene
            .receptacles
            .iter()
            .map(|r| ItemRecord {
                name: r.name.clone(),
                shape: r.shape,
                colour: r.colour,
                size: r.size,
                position: r.position,
                yaw: r.yaw,
                final_position: r.position,
            })
            .collect();
        EpisodeRecord {
            task: self.spec.task.label(),
            family: self.spec.task.family().to_string(),
            object: self.spec.task.object().to_string(),
            receptacle: self.spec.task.receptacle().map(str::to_string),
            success,
            frames: self.timeline.frames,
            pause_frames: self.timeline.pause_steps(),
            pauses: self.timeline.pauses.clone(),
            start_time_ns: self.start_ns,
            duration_secs: self.timeline.span_secs(),
            objects,
            receptacles,
        }
    }
}

/// The scene's receptacles where they stand, still empty.
pub(crate) fn receptacle_items(scene: &Scene) -> Vec<Item<'_>> {
    scene
        .receptacles
        .iter()
        .map(|r| Item {
            placed: r,
            position: Vector3::new(r.position[0], r.position[1], 0.0),
            yaw: r.yaw,
            contents: Vec::new(),
        })
        .collect()
}

/// Baseline JPEG (4:2:0), as camera drivers send.
pub fn encode_jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
    enc.encode(rgb, width, height, image::ExtendedColorType::Rgb8)?;
    Ok(out)
}
