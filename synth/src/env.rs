//! The tabletop as a closed-loop environment: a scene of a task reset from the set's seed, a
//! hand moved by delta end-effector actions (the dataset's action convention), a gripper that
//! grasps, carries and releases objects, both cameras rendered with the recorder's renderer,
//! and success per task family.
//!
//! - **Reset**: `TabletopEnv::reset(&scenes, task, scene)` plans episode `scene` of the set's
//!   seed for `task` exactly as the recorder would (the same scene, and the set's look for that
//!   episode number: lights, table, third-view camera after `--camera-move` and
//!   `--camera-jitter`), with the hand at the demonstration's start. Indices past the recorded
//!   episodes give scenes nobody recorded.
//! - **Step**: `step(&[dx, dy, dz, rx, ry, rz, gripper])` adds the position delta (base frame),
//!   applies the rotation `exp(r) R`, and sets the fingers to the commanded closure
//!   (`0` open .. `1` closed). Fingers closing on an object held between them (centre within
//!   [`GRASP_REACH_M`] of the fingers' middle) grasp it; it then moves with the hand. Opening
//!   them releases it: it falls into the receptacle whose rim holds its centre, or onto the
//!   table. The fingertips never go below the table. Collisions are not modelled otherwise.
//! - **Success**: *poke the X*: the fingertips come within [`POKE_REACH_M`] of X's top while
//!   the tool point is over X's footprint; touching another object first ends the episode as a
//!   failure. *put the X in the Y*: X is released inside Y; the first release of any object
//!   ends the episode. An episode also ends after its step budget.
//! - **Oracle**: [`TabletopEnv::oracle_action`] replays the demonstration's plan (the motion
//!   the recorder would have recorded, without pauses) as delta actions, which shows that the
//!   environment is solvable by the data's own demonstrations.

use nalgebra::Vector3;
use tracekit_schema::{Camera, Pose, PoseDelta};

use crate::Rng;
use crate::episode::{Episode, EpisodeSpec, receptacle_items};
use crate::error::{Error, Result};
use crate::generate::{ScenesFile, table_salt};
use crate::motion::{Motion, gripper};
use crate::render::{self, Canvas, GripperPose, Item, Light, Rays, TableTexture, View};
use crate::rig::Rig;
use crate::scene::{Scene, Task};

/// How far (horizontally and vertically) an object's centre may be from the middle of the
/// fingers for closing fingers to grasp it.
pub const GRASP_REACH_M: f64 = 0.025;
/// How far past the held object's width the fingers must open to let it go, and how close to
/// it they must close to grasp it: the data's gripper command while holding is the measured
/// closure at the object's width, so a policy's command scatters around that value.
pub const GRIP_MARGIN_M: f64 = 0.006;
/// How far above an object's top the fingertips may be for a poke to count.
pub const POKE_REACH_M: f64 = 0.015;
/// Episode index offset of the closed-loop scenes: far past any recorded episode, so that
/// rollouts run in scenes the training data never showed.
pub const ROLLOUT_SCENE_BASE: u64 = 1_000_000;

/// Where an object is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Placement {
    /// On the table or inside receptacle `Some(i)`.
    Resting(Option<usize>),
    /// In the gripper, its centre at the tool point plus this base-frame offset.
    Held(Vector3<f64>),
}

#[derive(Debug, Clone, Copy)]
struct ObjectState {
    /// Footprint centre (base frame).
    position: Vector3<f64>,
    yaw: f64,
    placement: Placement,
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepOutcome {
    /// The episode is over (success, failure or the step budget).
    pub done: bool,
    /// Whether the task is achieved (false while not done).
    pub success: bool,
}

/// One closed-loop episode of the synthetic tabletop.
pub struct TabletopEnv {
    scene: Scene,
    rig: Rig,
    light: Light,
    table: TableTexture,
    third_background: Canvas,
    wrist_rays: Rays,
    noise: Rng,
    noise_sigma: f32,
    plan: Motion,
    fps: f64,
    hand: Pose,
    finger_m: f64,
    objects: Vec<ObjectState>,
    steps: usize,
    budget: usize,
    outcome: Option<bool>,
}

/// The rig the set was recorded with (the third view before any `--camera-move` or
/// `--camera-jitter`).
pub fn rig_of(scenes: &ScenesFile) -> Rig {
    Rig {
        third_view: scenes.cameras.third_view,
        wrist: scenes.cameras.wrist,
        tool_from_wrist: scenes.cameras.tool_from_wrist,
        gripper: scenes.look.gripper,
    }
}

impl TabletopEnv {
    /// Scene `scene` of the set's seed for `task`, with a budget of `budget` steps at the
    /// set's frame rate.
    pub fn reset(scenes: &ScenesFile, task: &Task, scene: u64, budget: usize) -> Result<Self> {
        if budget == 0 {
            return Err(Error::ZeroBudget);
        }
        let spec = EpisodeSpec {
            index: scene as usize,
            task: task.clone(),
            fail: false,
            fps: scenes.fps,
            max_pauses: 0,
            seed: scenes.seed,
            jpeg_quality: 85,
            noise_sigma: 2.0,
        };
        let mut episode = Episode::plan(&spec)?;
        // The recorder's look of this episode number: its lights, its table, its camera.
        episode.light = scenes.look.light(scenes.seed, scene, episode.light);
        let mut rig = rig_of(scenes);
        if let Some(moved) = &scenes.cameras.moved_third_view
            && scene >= moved.from_episode as u64
        {
            rig.third_view = moved.camera;
        }
        let rig = scenes
            .look
            .jittered(&rig, scenes.seed, scene)
            .unwrap_or(rig);
        let table = scenes
            .look
            .cluttered_table(scenes.seed, scene)
            .unwrap_or_else(|| TableTexture::new(table_salt(scenes.seed)));
        let view = View::new(&rig.third_view);
        let mut third_background = Canvas::new(
            rig.third_view.width as usize,
            rig.third_view.height as usize,
        );
        render::background(
            &view,
            &episode.light,
            &mut third_background,
            &table,
            &Rays::new(&rig.third_view),
        );
        let start = episode.motion.hand(0.0);
        let objects = episode
            .scene
            .objects
            .iter()
            .map(|o| ObjectState {
                position: Vector3::new(o.position[0], o.position[1], 0.0),
                yaw: o.yaw,
                placement: Placement::Resting(None),
            })
            .collect();
        Ok(Self {
            wrist_rays: Rays::new(&rig.wrist),
            noise: Rng::pcg32(scenes.seed, scene).derive(7),
            noise_sigma: spec.noise_sigma,
            scene: episode.scene,
            light: episode.light,
            plan: episode.motion,
            fps: scenes.fps,
            rig,
            table,
            third_background,
            hand: start.pose,
            finger_m: start.finger_m,
            objects,
            steps: 0,
            budget,
            outcome: None,
        })
    }

    /// The scene the episode plays on.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Steps taken so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The end-effector pose.
    pub fn hand(&self) -> &Pose {
        &self.hand
    }

    /// The dataset's state: tool point xyz, orientation xyzw, gripper 0 open .. 1 closed.
    pub fn state(&self) -> [f32; 8] {
        let p = self.hand.xyz();
        let q = self.hand.xyzw();
        let closure = (1.0 - self.finger_m / gripper::FINGER_OPEN_M).clamp(0.0, 1.0);
        [p[0], p[1], p[2], q[0], q[1], q[2], q[3], closure].map(|v| v as f32)
    }

    /// `None` while running; then whether the task succeeded.
    pub fn outcome(&self) -> Option<bool> {
        self.outcome
    }

    fn fingertips(&self) -> Vector3<f64> {
        self.hand
            .transform_point(&Vector3::new(0.0, 0.0, gripper::TIP_DEPTH))
    }

    fn finger_middle(&self) -> Vector3<f64> {
        let depth = gripper::PALM[2] / 2.0 + gripper::FINGER[2] / 2.0;
        self.hand.transform_point(&Vector3::new(0.0, 0.0, depth))
    }

    /// One control step with a delta end-effector action and a gripper command.
    pub fn step(&mut self, action: &[f64; 7]) -> Result<StepOutcome> {
        if let Some(success) = self.outcome {
            return Ok(StepOutcome {
                done: true,
                success,
            });
        }
        if action.iter().any(|v| !v.is_finite()) {
            return Err(Error::ActionNotFinite { action: *action });
        }
        let delta = PoseDelta::from_array([
            action[0], action[1], action[2], action[3], action[4], action[5],
        ]);
        let mut hand = delta.apply_to(&self.hand);
        // The fingertips stop at the table.
        let tips = hand.transform_point(&Vector3::new(0.0, 0.0, gripper::TIP_DEPTH));
        if tips.z < 0.0 {
            hand.position.z -= tips.z;
        }
        self.hand = hand;
        let yaw_change = delta.rotation.z;
        let command = action[6].clamp(0.0, 1.0);
        let wanted = gripper::FINGER_OPEN_M * (1.0 - command);
        self.steps += 1;
        let task = self.scene.task.clone();
        // Carry the held object; release it when the fingers open past its width.
        if let Some(i) = self.held() {
            let half = self.half_width(i);
            let Placement::Held(offset) = self.objects[i].placement else {
                unreachable!("held() returned a held object");
            };
            self.objects[i].position = self.hand.position + offset
                - Vector3::new(0.0, 0.0, self.scene.objects[i].height() / 2.0);
            self.objects[i].yaw += yaw_change;
            if wanted > half + GRIP_MARGIN_M {
                self.finger_m = wanted;
                let receptacle = self.receptacle_under(&self.objects[i].position);
                let o = &mut self.objects[i];
                o.position.z = 0.0;
                o.placement = Placement::Resting(receptacle);
                let right_object = self.scene.objects[i].name == task.object();
                let right_receptacle = receptacle.is_some_and(|r| {
                    Some(self.scene.receptacles[r].name.as_str()) == task.receptacle()
                });
                self.outcome = Some(right_object && right_receptacle);
            } else {
                self.finger_m = half.max(wanted);
            }
        } else {
            let before = self.finger_m;
            self.finger_m = wanted;
            if wanted < before
                && task.receptacle().is_some()
                && let Some(i) = self.graspable(wanted)
            {
                let centre = self.objects[i].position
                    + Vector3::new(0.0, 0.0, self.scene.objects[i].height() / 2.0);
                self.objects[i].placement = Placement::Held(centre - self.hand.position);
                self.finger_m = self.half_width(i);
            }
        }
        if task.receptacle().is_none() && self.outcome.is_none() {
            let tips = self.fingertips();
            let touched = self.objects.iter().enumerate().find(|(i, o)| {
                let placed = &self.scene.objects[*i];
                let over = (tips.x - o.position.x).hypot(tips.y - o.position.y) < placed.radius();
                over && tips.z < o.position.z + placed.height() + POKE_REACH_M
            });
            if let Some((i, _)) = touched {
                self.outcome = Some(self.scene.objects[i].name == task.object());
            }
        }
        if self.outcome.is_none() && self.steps >= self.budget {
            self.outcome = Some(false);
        }
        Ok(StepOutcome {
            done: self.outcome.is_some(),
            success: self.outcome == Some(true),
        })
    }

    fn held(&self) -> Option<usize> {
        self.objects
            .iter()
            .position(|o| matches!(o.placement, Placement::Held(_)))
    }

    fn half_width(&self, i: usize) -> f64 {
        (self.scene.objects[i].grasp_width() / 2.0).min(gripper::FINGER_OPEN_M)
    }

    /// An object on the table between the fingers that `finger_m` has closed on.
    fn graspable(&self, finger_m: f64) -> Option<usize> {
        let middle = self.finger_middle();
        self.objects
            .iter()
            .enumerate()
            .filter(|(i, o)| {
                let placed = &self.scene.objects[*i];
                let centre = o.position + Vector3::new(0.0, 0.0, placed.height() / 2.0);
                o.placement == Placement::Resting(None)
                    && finger_m <= self.half_width(*i) + GRIP_MARGIN_M
                    && (centre.x - middle.x).hypot(centre.y - middle.y) < GRASP_REACH_M
                    && (centre.z - middle.z).abs() < GRASP_REACH_M + placed.height() / 2.0
            })
            .min_by(|(_, a), (_, b)| {
                let d = |o: &ObjectState| (o.position.x - middle.x).hypot(o.position.y - middle.y);
                d(a).total_cmp(&d(b))
            })
            .map(|(i, _)| i)
    }

    /// The receptacle whose rim holds the point `p` (horizontally).
    fn receptacle_under(&self, p: &Vector3<f64>) -> Option<usize> {
        self.scene
            .receptacles
            .iter()
            .position(|r| (r.position[0] - p.x).hypot(r.position[1] - p.y) < r.radius())
    }

    /// The action of the demonstration's plan at step `k` (delta from the planned pose of
    /// step k to that of k + 1, gripper command k + 1), or `None` past the plan's end.
    pub fn oracle_action(&self, k: usize) -> Option<[f64; 7]> {
        let tau = |k: usize| k as f64 / self.fps;
        if tau(k) > self.plan.duration() {
            return None;
        }
        let now = self.plan.hand(tau(k));
        let next = self.plan.hand(tau(k + 1));
        let d = now.pose.delta_to(&next.pose).to_array();
        // The recorded command: the gripper's measured closure at the next step (which stops
        // at the object's width while holding it).
        Some([d[0], d[1], d[2], d[3], d[4], d[5], next.closure()])
    }

    /// Runs the oracle to the end of the episode; returns whether it succeeded.
    pub fn run_oracle(&mut self) -> Result<bool> {
        let mut k = 0;
        loop {
            // Past the plan: hold still with the last command.
            let hold = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f64::from(self.state()[7])];
            let action = self.oracle_action(k).unwrap_or(hold);
            let out = self.step(&action)?;
            if out.done {
                return Ok(out.success);
            }
            k += 1;
        }
    }

    /// The two cameras' images of the current state, 8-bit RGB row-major: (third view, wrist),
    /// each with the camera it was taken with.
    pub fn render(&mut self) -> ((Vec<u8>, Camera), (Vec<u8>, Camera)) {
        let mut receptacles = receptacle_items(&self.scene);
        let mut standing = Vec::new();
        let mut held = None;
        for (o, state) in self.scene.objects.iter().zip(&self.objects) {
            let item = Item {
                placed: o,
                position: state.position,
                yaw: state.yaw,
                contents: Vec::new(),
            };
            match state.placement {
                Placement::Held(_) => held = Some(item),
                Placement::Resting(Some(r)) => receptacles[r].contents.push(item),
                Placement::Resting(None) => standing.push(item),
            }
        }
        standing.extend(receptacles);
        let hand = GripperPose {
            pose: self.hand,
            finger_m: self.finger_m,
            look: self.rig.gripper,
        };
        let flicker = 1.0 + (self.noise.f64() as f32 - 0.5) * 0.02;
        let exposure = self.light.exposure * flicker;
        let third = View::new(&self.rig.third_view);
        let canvas = render::render(
            &third,
            &self.light,
            &self.third_background,
            &standing,
            held.as_ref(),
            &hand,
        );
        let third_rgb = canvas.finish(exposure, self.light.tint, self.noise_sigma, &mut self.noise);
        let wrist_cam = self.rig.wrist_at(&self.hand);
        let wrist_view = View::new(&wrist_cam);
        let mut wrist_bg = Canvas::new(wrist_cam.width as usize, wrist_cam.height as usize);
        render::background(
            &wrist_view,
            &self.light,
            &mut wrist_bg,
            &self.table,
            &self.wrist_rays,
        );
        let canvas = render::render(
            &wrist_view,
            &self.light,
            &wrist_bg,
            &standing,
            held.as_ref(),
            &hand,
        );
        let wrist_rgb = canvas.finish(exposure, self.light.tint, self.noise_sigma, &mut self.noise);
        ((third_rgb, self.rig.third_view), (wrist_rgb, wrist_cam))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::SynthOptions;
    use crate::scene::choose_tasks;

    fn scenes(seed: u64) -> ScenesFile {
        let options = SynthOptions::new().seed(seed).fps(15.0).size(96, 72);
        ScenesFile::for_options(&options, Default::default())
    }

    #[test]
    #[allow(clippy::print_stderr)]
    fn the_oracle_solves_every_task_family() {
        let scenes = scenes(3);
        let tasks = choose_tasks(12, &mut Rng::pcg32(8, 0));
        let mut successes = 0;
        let mut runs = 0;
        for (i, task) in tasks.iter().cycle().take(48).enumerate() {
            let mut env =
                TabletopEnv::reset(&scenes, task, ROLLOUT_SCENE_BASE + i as u64, 300).unwrap();
            runs += 1;
            if env.run_oracle().unwrap() {
                successes += 1;
            } else {
                eprintln!("oracle failed: {} in scene {i}", task.label());
            }
            assert!(env.steps() < 300, "{} ran out of steps", task.label());
        }
        assert!(successes * 100 >= runs * 95, "{successes}/{runs}");
    }

    #[test]
    fn the_environment_takes_the_sets_look_of_each_episode() {
        use crate::generate::{Background, Lighting, Look, generate};
        let tmp = tempfile::tempdir().unwrap();
        let look = Look {
            background: Background::Clutter,
            lighting: Lighting::Varied,
            camera_jitter_m: 0.03,
            ..Look::default()
        };
        let options = SynthOptions::new()
            .seed(9)
            .episodes(2)
            .n_tasks(1)
            .size(96, 72)
            .look(look);
        generate(tmp.path(), &options, &()).unwrap();
        let scenes = ScenesFile::load(&tmp.path().join("scenes.json")).unwrap();
        let task = Task::parse(&scenes.tasks[0]).unwrap();
        let plain = ScenesFile {
            look: Look::default(),
            ..scenes.clone()
        };
        for (index, stem) in [(0u64, "episode_0000"), (1, "episode_0001")] {
            let mut env = TabletopEnv::reset(&scenes, &task, index, 10).unwrap();
            let ((third, cam), _) = env.render();
            // The recorder's jittered camera of that episode (scenes.json holds it as JSON
            // numbers, so the rotation agrees to rounding, not bit for bit).
            let recorded = &scenes.cameras.jittered_third_view[stem];
            assert_eq!(
                (cam.width, cam.height, &cam.intrinsics),
                (recorded.width, recorded.height, &recorded.intrinsics),
                "{stem}"
            );
            let (a, b) = (
                cam.base_from_camera.as_ref().unwrap(),
                recorded.base_from_camera.as_ref().unwrap(),
            );
            assert!(
                (a.position - b.position).norm() < 1e-12 && a.rotation.angle_to(&b.rotation) < 1e-9,
                "{stem}: {a:?} vs {b:?}"
            );
            // Its lights and table: not those of the default look.
            let mut default = TabletopEnv::reset(&plain, &task, index, 10).unwrap();
            let ((other, other_cam), _) = default.render();
            assert_ne!(other_cam, cam);
            let differ = third.iter().zip(&other).filter(|(a, b)| a != b).count();
            assert!(
                differ * 2 > third.len(),
                "{stem}: {differ} of {}",
                third.len()
            );
        }
    }

    #[test]
    fn standing_still_fails_and_the_budget_ends_the_episode() {
        let scenes = scenes(4);
        for task in choose_tasks(4, &mut Rng::pcg32(2, 0)) {
            let mut env = TabletopEnv::reset(&scenes, &task, 7, 20).unwrap();
            let mut last = None;
            for _ in 0..20 {
                last = Some(env.step(&[0.0; 7]).unwrap());
            }
            assert_eq!(
                last,
                Some(StepOutcome {
                    done: true,
                    success: false
                })
            );
            assert_eq!(env.outcome(), Some(false));
        }
    }

    /// Drives the hand to `goal` (tool point) in steps of at most 1 cm with a fixed command.
    fn drive(env: &mut TabletopEnv, goal: Vector3<f64>, command: f64) -> StepOutcome {
        let mut out = StepOutcome {
            done: false,
            success: false,
        };
        for _ in 0..200 {
            let d = goal - env.hand().position;
            let d = if d.norm() > 0.01 {
                d * (0.01 / d.norm())
            } else {
                d
            };
            out = env.step(&[d.x, d.y, d.z, 0.0, 0.0, 0.0, command]).unwrap();
            if out.done || (goal - env.hand().position).norm() < 1e-6 {
                break;
            }
        }
        out
    }

    #[test]
    fn poking_another_object_fails_and_poking_the_target_succeeds() {
        let scenes = scenes(5);
        let task = Task::Poke {
            object: "tomato".into(),
        };
        for (target, expect) in [(true, true), (false, false)] {
            let mut env = TabletopEnv::reset(&scenes, &task, 11, 400).unwrap();
            let o = env
                .scene()
                .objects
                .iter()
                .find(|o| (o.name == "tomato") == target)
                .unwrap()
                .clone();
            let top = o.height() + gripper::TIP_DEPTH;
            let above = Vector3::new(o.position[0], o.position[1], top + 0.08);
            assert!(!drive(&mut env, above, 0.0).done);
            let out = drive(&mut env, Vector3::new(above.x, above.y, top - 0.01), 0.0);
            assert_eq!(
                out,
                StepOutcome {
                    done: true,
                    success: expect
                },
                "{}",
                o.name
            );
        }
    }

    #[test]
    fn grasping_carries_the_object_and_the_receptacle_decides() {
        let scenes = scenes(6);
        let task = Task::Put {
            object: "hippo".into(),
            receptacle: "blue bowl".into(),
        };
        let env0 = TabletopEnv::reset(&scenes, &task, 21, 600).unwrap();
        let other = env0
            .scene()
            .receptacles
            .iter()
            .find(|r| r.name != "blue bowl")
            .unwrap()
            .name
            .clone();
        for (into, expect) in [("blue bowl".to_string(), true), (other, false)] {
            let mut env = TabletopEnv::reset(&scenes, &task, 21, 600).unwrap();
            let o = env.scene().target().unwrap().clone();
            let r = env
                .scene()
                .receptacles
                .iter()
                .find(|r| r.name == into)
                .unwrap()
                .clone();
            let grasp_z = o.height() / 2.0 + gripper::PALM[2] / 2.0 + gripper::FINGER[2] / 2.0;
            let grasp_z = grasp_z.max(gripper::TIP_DEPTH + 0.004);
            let at = Vector3::new(o.position[0], o.position[1], grasp_z);
            drive(&mut env, at + Vector3::new(0.0, 0.0, 0.1), 0.0);
            drive(&mut env, at, 0.0);
            let closed = 1.0 - env.half_width(0) / gripper::FINGER_OPEN_M;
            assert!(
                !env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, closed])
                    .unwrap()
                    .done
            );
            assert_eq!(env.held(), Some(0), "the fingers closed on the hippo");
            let over = Vector3::new(r.position[0], r.position[1], r.height() + 0.02 + grasp_z);
            assert!(!drive(&mut env, at + Vector3::new(0.0, 0.0, 0.13), closed).done);
            assert!(!drive(&mut env, over, closed).done, "still held on the way");
            let carried = env.objects[0].position;
            assert!((carried.x - r.position[0]).hypot(carried.y - r.position[1]) < 0.02);
            let out = env.step(&[0.0; 7]).unwrap();
            assert_eq!(
                out,
                StepOutcome {
                    done: true,
                    success: expect
                },
                "into {into}"
            );
            // Both cameras render the result.
            let ((third, cam), (wrist, _)) = env.render();
            assert_eq!(third.len(), (cam.width * cam.height * 3) as usize);
            assert_eq!(wrist.len(), third.len());
        }
    }
}
