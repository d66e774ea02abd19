//! Teleoperator-like motion: minimum-jerk segments along gently curved paths between
//! waypoints, hand tremor, varied speed, and pauses of exactly zero motion.
//!
//! The motion is a function of *active time* `tau`; pauses are intervals of real time in
//! which `tau` stands still, so pose, tremor and gripper all freeze exactly (the converter's
//! no-op filter then removes precisely the paused steps). A slow tilt wobble of the hand
//! (a circle in roll/pitch at constant angular speed) keeps every other step above the no-op
//! threshold.

use nalgebra::{UnitQuaternion, Vector3};
use tracekit_schema::Pose;

use crate::Rng;
use crate::scene::{Placed, Scene, Shape};

/// Gripper geometry in the tool frame (z along the approach direction, x across the fingers).
pub mod gripper {
    /// Finger joint travel: 0.04 m open (per finger), 0 closed.
    pub const FINGER_OPEN_M: f64 = 0.04;
    /// Palm (the gripper body) extents: x across the fingers, y, z along the approach.
    pub const PALM: [f64; 3] = [0.085, 0.035, 0.03];
    /// Finger extents.
    pub const FINGER: [f64; 3] = [0.012, 0.022, 0.045];
    /// Distance from the palm centre (the tool point) to the finger tips along the approach.
    pub const TIP_DEPTH: f64 = PALM[2] / 2.0 + FINGER[2];
}

/// One waypoint: where the hand is when the segment that ends here finishes.
#[derive(Debug, Clone, Copy)]
struct Key {
    position: Vector3<f64>,
    yaw: f64,
    /// Commanded closure, 0 open .. 1 closed.
    grip: f64,
    /// Seconds of active time from the previous key.
    duration: f64,
    /// Offset of the quadratic Bezier control point from the segment's midpoint.
    bend: Vector3<f64>,
}

/// Small sinusoidal hand motion.
#[derive(Debug, Clone)]
struct Tremor {
    /// (amplitude m, frequency Hz, phase) per axis.
    position: Vec<[(f64, f64, f64); 3]>,
    /// Tilt wobble: radius (rad), angular frequency (rad/s), phase.
    wobble: (f64, f64, f64),
    /// A faster, smaller tilt component.
    flutter: [(f64, f64, f64); 2],
}

impl Tremor {
    fn random(rng: &mut Rng) -> Tremor {
        let mut position = Vec::new();
        // Slow wander (the operator's imprecision) and fast physiological tremor.
        for (amp, freq) in [
            ((0.0015, 0.0035), (0.2, 0.6)),
            ((0.0001, 0.0003), (4.0, 9.0)),
        ] {
            let mut axes = [(0.0, 0.0, 0.0); 3];
            for a in &mut axes {
                *a = (
                    rng.range(amp.0, amp.1),
                    rng.range(freq.0, freq.1),
                    rng.range(0.0, std::f64::consts::TAU),
                );
            }
            position.push(axes);
        }
        let wobble = (
            rng.range(0.006, 0.012),
            std::f64::consts::TAU * rng.range(0.6, 1.0),
            rng.range(0.0, std::f64::consts::TAU),
        );
        let flutter = [
            (
                rng.range(0.00005, 0.00015),
                std::f64::consts::TAU * rng.range(5.0, 8.0),
                rng.range(0.0, std::f64::consts::TAU),
            ),
            (
                rng.range(0.00005, 0.00015),
                std::f64::consts::TAU * rng.range(5.0, 8.0),
                rng.range(0.0, std::f64::consts::TAU),
            ),
        ];
        Tremor {
            position,
            wobble,
            flutter,
        }
    }

    fn offset(&self, tau: f64) -> Vector3<f64> {
        let mut v = Vector3::zeros();
        for axes in &self.position {
            for (i, (a, f, p)) in axes.iter().enumerate() {
                v[i] += a * (std::f64::consts::TAU * f * tau + p).sin();
            }
        }
        v
    }

    /// Roll and pitch of the hand.
    fn tilt(&self, tau: f64) -> (f64, f64) {
        let (r, w, p) = self.wobble;
        let [(a0, w0, p0), (a1, w1, p1)] = self.flutter;
        (
            r * (w * tau + p).cos() + a0 * (w0 * tau + p0).sin(),
            r * (w * tau + p).sin() + a1 * (w1 * tau + p1).sin(),
        )
    }
}

/// Minimum-jerk time scaling: 10s^3 - 15s^4 + 6s^5.
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
}

/// The held object, when a grasp succeeds.
#[derive(Debug, Clone, Copy)]
pub struct Grasp {
    /// Index into `scene.objects`.
    pub object: usize,
    /// Active time when the fingers reach the object.
    pub attach_tau: f64,
    /// Active time when they let go.
    pub release_tau: f64,
    /// Object centre relative to the tool point when attached (base frame).
    pub offset: Vector3<f64>,
    /// Half the object's width: the finger joint position while holding it.
    pub half_width: f64,
    /// Where the object rests after the release (centre of its footprint).
    pub rest: Vector3<f64>,
}

/// A planned demonstration: the motion over active time, and what it does to the scene.
#[derive(Debug, Clone)]
pub struct Motion {
    keys: Vec<Key>,
    /// Active time at which each key is reached.
    key_tau: Vec<f64>,
    tremor: Tremor,
    /// The grasp, for a put task.
    pub grasp: Option<Grasp>,
    /// Whether the demonstration achieves its task.
    pub success: bool,
}

/// Where a hand is at an instant.
#[derive(Debug, Clone, Copy)]
pub struct HandState {
    /// End-effector pose: the tool point (palm centre) and orientation (z = approach).
    pub pose: Pose,
    /// Finger joint position, metres (0.04 open .. 0 closed), as the gripper reports it.
    pub finger_m: f64,
}

impl HandState {
    /// The gripper state of the dataset: 0 open .. 1 closed.
    pub fn closure(&self) -> f64 {
        (1.0 - self.finger_m / gripper::FINGER_OPEN_M).clamp(0.0, 1.0)
    }
}

/// The tool orientation for a yaw: approach axis pointing down, fingers across `yaw`.
fn tool_rotation(yaw: f64, roll: f64, pitch: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        * UnitQuaternion::from_euler_angles(roll, pitch, 0.0)
}

/// The yaw nearest `reference` among the gripper's two symmetric grasps of an item.
fn grasp_yaw(item: &Placed, reference: f64) -> f64 {
    let base = match item.shape {
        // Fingers close across the short (y) side of a box.
        Shape::Box | Shape::OpenBox => item.yaw + std::f64::consts::FRAC_PI_2,
        _ => reference,
    };
    let mut best = base;
    for k in -2..=2 {
        let c = base + f64::from(k) * std::f64::consts::PI;
        if (c - reference).abs() < (best - reference).abs() {
            best = c;
        }
    }
    best
}

/// Palm height for holding an item between the fingers (finger middles at the item's
/// middle, tips clear of the table).
fn grasp_height(item: &Placed) -> f64 {
    let middle = item.height() / 2.0;
    (middle + gripper::PALM[2] / 2.0 + gripper::FINGER[2] / 2.0).max(gripper::TIP_DEPTH + 0.004)
}

impl Motion {
    /// Plans a demonstration of the scene's task. With `fail`, the grasp misses (put) or the
    /// poke lands beside the object, and the demonstration is a failure.
    pub fn plan(scene: &Scene, fail: bool, rng: &mut Rng) -> Motion {
        let speed = rng.range(0.8, 1.25);
        let mut keys = Vec::new();
        let home = Vector3::new(
            rng.range(0.30, 0.40),
            rng.range(-0.08, 0.08),
            rng.range(0.24, 0.30),
        );
        let home_yaw = rng.range(-0.4, 0.4);
        let mut grasp: Option<(usize, usize, Placed)> = None;
        // Closed-fist pokes are common; so are pokes with open fingers.
        let poke_grip = if rng.chance(0.5) { 1.0 } else { 0.0 };
        let start_grip = match scene.task {
            crate::scene::Task::Poke { .. } => poke_grip,
            crate::scene::Task::Put { .. } => 0.0,
        };
        keys.push(Key {
            position: home,
            yaw: home_yaw,
            grip: start_grip,
            duration: 0.0,
            bend: Vector3::zeros(),
        });
        let Some(target_idx) = scene
            .objects
            .iter()
            .position(|o| o.name == scene.task.object())
        else {
            // Not feasible: a scene from Scene::random always holds its target; hold still.
            return Motion::from_keys(keys, Tremor::random(rng), None, false);
        };
        let target = &scene.objects[target_idx];
        let t = Vector3::new(target.position[0], target.position[1], 0.0);
        let mut jitter: Vec<f64> = (0..12).map(|_| rng.range(0.85, 1.15)).collect();
        let mut push = |keys: &mut Vec<Key>, position: Vector3<f64>, yaw, grip, secs: f64, bend| {
            let j = jitter.pop().unwrap_or(1.0);
            keys.push(Key {
                position,
                yaw,
                grip,
                duration: secs * j / speed,
                bend,
            });
        };
        let travel = |a: &Vector3<f64>, b: &Vector3<f64>| 0.45 + (b - a).norm() / 0.28;
        let bend = |rng: &mut Rng, scale: f64| {
            Vector3::new(
                rng.range(-0.03, 0.03) * scale,
                rng.range(-0.05, 0.05) * scale,
                rng.range(0.0, 0.05) * scale,
            )
        };
        let success;
        match scene.target_receptacle() {
            None => {
                // poke the X
                let miss = if fail {
                    let a = rng.range(0.0, std::f64::consts::TAU);
                    Vector3::new(a.cos(), a.sin(), 0.0) * (target.radius() + 0.04)
                } else {
                    Vector3::new(rng.range(-0.008, 0.008), rng.range(-0.008, 0.008), 0.0)
                };
                let surface = if fail { 0.0 } else { target.height() };
                let yaw = home_yaw + rng.range(-0.3, 0.3);
                let above = t + miss + Vector3::new(0.0, 0.0, surface + 0.09);
                let touch = t + miss + Vector3::new(0.0, 0.0, surface + gripper::TIP_DEPTH + 0.002);
                let b = bend(rng, 1.0);
                push(&mut keys, above, yaw, start_grip, travel(&home, &above), b);
                push(&mut keys, touch, yaw, start_grip, 0.75, Vector3::zeros());
                push(&mut keys, touch, yaw, start_grip, 0.25, Vector3::zeros());
                let back = above + Vector3::new(-0.06, rng.range(-0.05, 0.05), 0.05);
                push(&mut keys, back, yaw, start_grip, 0.8, Vector3::zeros());
                success = !fail;
            }
            Some(receptacle) => {
                // put the X in the Y
                let yaw = grasp_yaw(target, home_yaw);
                let z_grasp = grasp_height(target);
                let (sin, cos) = yaw.sin_cos();
                // A miss: the fingers close beside the object, offset along the palm's y.
                let miss = if fail {
                    let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
                    Vector3::new(-sin, cos, 0.0) * side * (target.radius() + 0.03)
                } else {
                    Vector3::new(rng.range(-0.004, 0.004), rng.range(-0.004, 0.004), 0.0)
                };
                let above = t + miss + Vector3::new(0.0, 0.0, target.height() + 0.10);
                let at = t + miss + Vector3::new(0.0, 0.0, z_grasp);
                let lifted = at + Vector3::new(0.0, 0.0, 0.13);
                let r = Vector3::new(receptacle.position[0], receptacle.position[1], 0.0);
                let drop_z = receptacle.height() + 0.02 + z_grasp;
                let over = r + Vector3::new(
                    rng.range(-0.01, 0.01),
                    rng.range(-0.01, 0.01),
                    drop_z + 0.06,
                );
                let lowered = Vector3::new(over.x, over.y, drop_z);
                let put_yaw = yaw + rng.range(-0.25, 0.25);
                let b = bend(rng, 1.0);
                push(&mut keys, above, yaw, 0.0, travel(&home, &above), b);
                push(&mut keys, at, yaw, 0.0, 0.7, Vector3::zeros());
                let close_start = keys.len();
                push(&mut keys, at, yaw, 1.0, 0.45, Vector3::zeros());
                push(&mut keys, lifted, yaw, 1.0, 0.6, Vector3::zeros());
                let b = bend(rng, 1.2);
                push(&mut keys, over, put_yaw, 1.0, travel(&lifted, &over), b);
                push(&mut keys, lowered, put_yaw, 1.0, 0.5, Vector3::zeros());
                let open_start = keys.len();
                push(&mut keys, lowered, put_yaw, 0.0, 0.35, Vector3::zeros());
                let retreat = lowered + Vector3::new(-0.07, rng.range(-0.04, 0.04), 0.12);
                push(&mut keys, retreat, put_yaw, 0.0, 0.7, Vector3::zeros());
                success = !fail;
                if !fail {
                    grasp = Some((close_start, open_start, receptacle.clone()));
                }
            }
        }
        let tremor = Tremor::random(rng);
        let mut motion = Motion::from_keys(keys, tremor, None, success);
        if let Some((close_key, open_key, receptacle)) = grasp {
            let object = target_idx;
            let half_width = (target.grasp_width() / 2.0).min(gripper::FINGER_OPEN_M);
            // The fingers reach the object when the commanded opening falls to its width.
            let close_frac = 1.0 - half_width / gripper::FINGER_OPEN_M;
            let attach_tau = motion.tau_of_grip(close_key, close_frac);
            let release_tau = motion.tau_of_grip(open_key, 1.0 - close_frac);
            let hand_at_attach = motion.hand_pose(attach_tau);
            let centre = Vector3::new(
                target.position[0],
                target.position[1],
                target.height() / 2.0,
            );
            let offset = centre - hand_at_attach.position;
            let hand_at_release = motion.hand_pose(release_tau);
            let floor = match receptacle.shape {
                Shape::Bowl | Shape::OpenBox => 0.006,
                _ => receptacle.height(),
            };
            let rest = Vector3::new(
                hand_at_release.position.x + offset.x,
                hand_at_release.position.y + offset.y,
                floor,
            );
            motion.grasp = Some(Grasp {
                object,
                attach_tau,
                release_tau,
                offset,
                half_width,
                rest,
            });
        }
        motion
    }

    fn from_keys(keys: Vec<Key>, tremor: Tremor, grasp: Option<Grasp>, success: bool) -> Motion {
        let mut key_tau = Vec::with_capacity(keys.len());
        let mut acc = 0.0;
        for k in &keys {
            acc += k.duration;
            key_tau.push(acc);
        }
        Motion {
            keys,
            key_tau,
            tremor,
            grasp,
            success,
        }
    }

    /// Stretches or compresses every segment by `factor`.
    pub fn scale_time(&mut self, factor: f64) {
        for k in &mut self.keys {
            k.duration *= factor;
        }
        let mut acc = 0.0;
        for (k, t) in self.keys.iter().zip(self.key_tau.iter_mut()) {
            acc += k.duration;
            *t = acc;
        }
        if let Some(g) = &mut self.grasp {
            g.attach_tau *= factor;
            g.release_tau *= factor;
        }
    }

    /// Active seconds from the first key to the last.
    pub fn duration(&self) -> f64 {
        self.key_tau.last().copied().unwrap_or(0.0)
    }

    /// The segment at `tau` and the min-jerk progress in it.
    fn segment(&self, tau: f64) -> (usize, f64) {
        let tau = tau.clamp(0.0, self.duration());
        for i in 1..self.keys.len() {
            if tau <= self.key_tau[i] || i == self.keys.len() - 1 {
                let d = self.keys[i].duration;
                let s = if d > 0.0 {
                    (tau - self.key_tau[i - 1]) / d
                } else {
                    1.0
                };
                return (i, min_jerk(s));
            }
        }
        (0, 0.0)
    }

    /// The time within segment `key` (ending at that key) at which the commanded closure
    /// passes `frac` of its change.
    fn tau_of_grip(&self, key: usize, frac: f64) -> f64 {
        let (t0, d) = (self.key_tau[key - 1], self.keys[key].duration);
        // Invert min_jerk by bisection.
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if min_jerk(mid) < frac {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        t0 + d * 0.5 * (lo + hi)
    }

    /// The planned path without tremor (position, yaw, commanded grip).
    fn nominal(&self, tau: f64) -> (Vector3<f64>, f64, f64) {
        if self.keys.len() < 2 {
            let k = &self.keys[0];
            return (k.position, k.yaw, k.grip);
        }
        let (i, s) = self.segment(tau);
        let (a, b) = (&self.keys[i - 1], &self.keys[i]);
        let c = (a.position + b.position) * 0.5 + b.bend;
        let p =
            a.position * ((1.0 - s) * (1.0 - s)) + c * (2.0 * s * (1.0 - s)) + b.position * (s * s);
        (
            p,
            a.yaw + (b.yaw - a.yaw) * s,
            a.grip + (b.grip - a.grip) * s,
        )
    }

    fn hand_pose(&self, tau: f64) -> Pose {
        let (p, yaw, _) = self.nominal(tau);
        let (roll, pitch) = self.tremor.tilt(tau);
        Pose::new(p + self.tremor.offset(tau), tool_rotation(yaw, roll, pitch))
    }

    /// The hand at active time `tau`.
    pub fn hand(&self, tau: f64) -> HandState {
        let (_, _, grip) = self.nominal(tau);
        let mut finger_m = gripper::FINGER_OPEN_M * (1.0 - grip.clamp(0.0, 1.0));
        if let Some(g) = &self.grasp
            && tau >= g.attach_tau
            && tau < g.release_tau
        {
            finger_m = finger_m.max(g.half_width);
        }
        HandState {
            pose: self.hand_pose(tau),
            finger_m,
        }
    }

    /// Where object `index` of `scene` is at active time `tau` (footprint centre, yaw).
    pub fn object_pose(&self, scene: &Scene, index: usize, tau: f64) -> (Vector3<f64>, f64) {
        let o = &scene.objects[index];
        let start = Vector3::new(o.position[0], o.position[1], 0.0);
        let Some(g) = self.grasp.filter(|g| g.object == index) else {
            return (start, o.yaw);
        };
        if tau < g.attach_tau {
            return (start, o.yaw);
        }
        let yaw_at = |t: f64| self.nominal(t).1;
        let held = |t: f64| {
            let hand = self.hand_pose(t);
            let c = hand.position + g.offset;
            (
                Vector3::new(c.x, c.y, c.z - o.height() / 2.0),
                o.yaw + yaw_at(t) - yaw_at(g.attach_tau),
            )
        };
        if tau < g.release_tau {
            return held(tau);
        }
        // Falls into the receptacle in a fraction of a second.
        let (at_release, yaw) = held(g.release_tau);
        let fall = ((tau - g.release_tau) / 0.15).clamp(0.0, 1.0);
        let z = at_release.z + (g.rest.z - at_release.z) * fall * fall;
        (Vector3::new(g.rest.x, g.rest.y, z.max(g.rest.z)), yaw)
    }
}

/// Pauses in real time, built so that whole frames see exactly zero motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Timeline {
    /// Nanoseconds between frames (rounded per frame from the exact rate).
    fps: f64,
    /// (start, end) of each hold, ns relative to the first frame; `tau` stands still inside.
    holds: Vec<(i64, i64)>,
    /// (first frame, number of zero-motion steps) of each pause.
    pub pauses: Vec<(usize, usize)>,
    /// Number of frames.
    pub frames: usize,
}

/// Margin of a hold beyond its frames: more than one end-effector pose period (10 ms at
/// 100 Hz), so that the poses interpolated at the paused frames come from samples inside
/// the hold.
pub const HOLD_MARGIN_NS: i64 = 10_200_000;

impl Timeline {
    /// Frame `k`'s time relative to the first frame.
    pub fn frame_ns(&self, k: usize) -> i64 {
        (k as f64 * 1e9 / self.fps).round() as i64
    }

    /// Active time (seconds) at real time `t_ns` (relative to the first frame).
    pub fn tau(&self, t_ns: i64) -> f64 {
        let mut held = 0i64;
        for &(start, end) in &self.holds {
            if t_ns < start {
                break;
            }
            if t_ns <= end {
                return (start - held) as f64 * 1e-9;
            }
            held += end - start;
        }
        (t_ns - held) as f64 * 1e-9
    }

    /// Inserts pauses into `duration` seconds of motion at `fps`: up to `max_pauses`, each
    /// of `min_steps..=max_steps` zero-motion steps, away from the start and end.
    pub fn new(duration: f64, fps: f64, rng: &mut Rng, max_pauses: usize) -> Timeline {
        let mut t = Timeline {
            fps,
            holds: Vec::new(),
            pauses: Vec::new(),
            frames: 0,
        };
        let n = if max_pauses == 0 {
            0
        } else {
            1 + rng.below(max_pauses)
        };
        let mut taus: Vec<f64> = (0..n).map(|_| rng.range(0.12, 0.88) * duration).collect();
        taus.sort_by(f64::total_cmp);
        let mut last_end_frame = 0usize;
        for tau in taus {
            let steps = ((rng.range(0.13, 0.4) * fps).round() as usize).max(2);
            // First frame at or after this active time.
            let mut a = last_end_frame + 3;
            while t.tau(t.frame_ns(a)) < tau {
                a += 1;
            }
            let start = t.frame_ns(a) - HOLD_MARGIN_NS;
            let end = t.frame_ns(a + steps) + HOLD_MARGIN_NS;
            if start <= t.holds.last().map_or(i64::MIN, |h| h.1) {
                continue;
            }
            t.holds.push((start, end));
            t.pauses.push((a, steps));
            last_end_frame = a + steps;
        }
        let mut k = 0;
        while t.tau(t.frame_ns(k + 1)) <= duration {
            k += 1;
        }
        t.frames = k + 1;
        // Pauses must end a few frames before the last one.
        while let Some(&(a, steps)) = t.pauses.last() {
            if a + steps + 3 < t.frames {
                break;
            }
            t.pauses.pop();
            t.holds.pop();
            let mut k = 0;
            while t.tau(t.frame_ns(k + 1)) <= duration {
                k += 1;
            }
            t.frames = k + 1;
        }
        t
    }

    /// Whether frame `k`'s step is a zero-motion step of a pause.
    pub fn paused(&self, k: usize) -> bool {
        self.pauses.iter().any(|&(a, n)| k >= a && k < a + n)
    }

    /// Total zero-motion steps.
    pub fn pause_steps(&self) -> usize {
        self.pauses.iter().map(|p| p.1).sum()
    }

    /// Real seconds from the first frame to the last.
    pub fn span_secs(&self) -> f64 {
        self.frame_ns(self.frames.saturating_sub(1)) as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Scene, Task, choose_tasks};

    #[test]
    fn min_jerk_is_smooth_and_monotone() {
        assert_eq!(min_jerk(0.0), 0.0);
        assert_eq!(min_jerk(1.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-12);
        let mut prev = 0.0;
        for i in 1..=100 {
            let v = min_jerk(f64::from(i) / 100.0);
            assert!(v >= prev);
            prev = v;
        }
    }

    #[test]
    fn paused_frames_see_exactly_the_same_active_time() {
        let mut rng = Rng::pcg32(4, 0);
        let t = Timeline::new(4.0, 30.0, &mut rng, 3);
        assert!(!t.pauses.is_empty());
        for &(a, n) in &t.pauses {
            let tau = t.tau(t.frame_ns(a));
            for k in a..=a + n {
                assert_eq!(t.tau(t.frame_ns(k)), tau);
                // Pose samples within 10 ms of a paused frame fall inside the hold too.
                assert_eq!(t.tau(t.frame_ns(k) - 10_000_000), tau);
                assert_eq!(t.tau(t.frame_ns(k) + 10_000_000), tau);
            }
            assert!(t.tau(t.frame_ns(a - 1)) < tau);
            assert!(t.tau(t.frame_ns(a + n + 1)) > tau);
        }
        assert!(t.tau(t.frame_ns(t.frames - 1)) <= 4.0);
        assert!(t.tau(t.frame_ns(t.frames)) > 4.0);
    }

    #[test]
    fn every_unpaused_step_moves_and_grasps_hold_the_object() {
        let mut rng = Rng::pcg32(9, 1);
        for task in choose_tasks(6, &mut rng) {
            let scene = Scene::random(&task, &mut rng).unwrap();
            let motion = Motion::plan(&scene, false, &mut rng);
            let timeline = Timeline::new(motion.duration(), 30.0, &mut rng, 2);
            let poses: Vec<HandState> = (0..timeline.frames)
                .map(|k| motion.hand(timeline.tau(timeline.frame_ns(k))))
                .collect();
            for k in 0..timeline.frames - 1 {
                let d = poses[k].pose.delta_to(&poses[k + 1].pose).to_array();
                let biggest = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                if timeline.paused(k) {
                    assert!(biggest < 1e-12, "{} step {k}: {biggest}", task.label());
                    assert_eq!(poses[k].pose, poses[k + 1].pose);
                    assert_eq!(poses[k].finger_m, poses[k + 1].finger_m);
                } else {
                    assert!(biggest > 2e-4, "{} step {k}: {biggest}", task.label());
                }
            }
            if let Task::Put { .. } = task {
                let g = motion.grasp.expect("a successful put grasps");
                let target = scene.target().unwrap();
                let (p, _) = motion.object_pose(&scene, g.object, motion.duration());
                let r = scene.target_receptacle().unwrap();
                let d = (p.x - r.position[0]).hypot(p.y - r.position[1]);
                assert!(d < r.radius(), "{} ends {d} m from {}", target.name, r.name);
                let held = motion.hand((g.attach_tau + g.release_tau) / 2.0);
                assert!((held.finger_m - g.half_width).abs() < 1e-12);
            }
        }
    }
}
