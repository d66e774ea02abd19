//! Time alignment of streams to the third-view camera clock: nearest frames, pose interpolation,
//! gripper interpolation or hold.
//!
//! One step per third-view frame. For each frame time `t`:
//! - every other camera takes its nearest frame within `tolerance_periods` of *its own* frame
//!   period ([`frame_period_ns`]) (default 1.0, see [`DEFAULT_TOLERANCE_PERIODS`] for why), so cameras at any mix of
//!   rates (30/15, 30/10, 60/30 Hz) match every step while a camera that stops drops them;
//! - the end-effector pose is interpolated (lerp + slerp, [`tracekit_schema::interpolate`])
//!   between the poses bracketing `t`, never extrapolated before the first or after the last
//!   pose, and never across a gap in the pose stream wider than [`gap_limit_ns`];
//! - the gripper is interpolated the same way, or held at its last value when its stream is
//!   sparse (grippers often publish only on change); before its first message it is unknown.
//!
//! A frame that cannot be matched is dropped and counted with the first reason.

use tracekit_schema::{Pose, StampedPose, interpolate};

use crate::error::MatchProblem;

/// Median of the positive differences of sorted times (None with fewer than two).
pub fn median_period_ns(times: &[i64]) -> Option<i64> {
    let mut d: Vec<i64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0)
        .collect();
    if d.is_empty() {
        return None;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable(mid);
    Some(*m)
}

/// A camera's frame period: the mean of its intervals no longer than 1.5 median intervals.
/// The median alone is biased by jitter that is not independent from frame to frame; the
/// plain mean counts dropouts. None with fewer than two frames.
pub fn frame_period_ns(times: &[i64]) -> Option<i64> {
    let median = median_period_ns(times)?;
    let limit = median + median / 2;
    let (sum, n) = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0 && *d <= limit)
        .fold((0i128, 0i128), |(s, n), d| (s + d as i128, n + 1));
    Some(if n == 0 { median } else { (sum / n) as i64 })
}

/// Widest gap between two samples of a stream across which values are still interpolated:
/// two reference frame periods or three of the stream's own periods, whichever is larger.
pub fn gap_limit_ns(frame_period_ns: i64, stream_period_ns: Option<i64>) -> i64 {
    (2 * frame_period_ns).max(3 * stream_period_ns.unwrap_or(0))
}

/// Index of the element of sorted `times` nearest to `t`, if within `tolerance_ns`.
pub fn nearest_within(times: &[i64], t: i64, tolerance_ns: i64) -> Option<usize> {
    let i = times.partition_point(|&x| x < t);
    let mut best: Option<(usize, i64)> = None;
    for j in [i.checked_sub(1), Some(i)].into_iter().flatten() {
        if let Some(&x) = times.get(j) {
            let d = (x - t).abs();
            if d <= tolerance_ns && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((j, d));
            }
        }
    }
    best.map(|(j, _)| j)
}

/// The pose at `t`, interpolated between the bracketing samples of sorted `poses`.
pub fn pose_at(poses: &[StampedPose], t: i64, gap_limit: i64) -> Result<Pose, MatchProblem> {
    let (Some(first), Some(last)) = (poses.first(), poses.last()) else {
        return Err(MatchProblem::NoPose);
    };
    if t < first.time_ns || t > last.time_ns {
        return Err(MatchProblem::OutsidePoses {
            first_ns: first.time_ns,
            last_ns: last.time_ns,
        });
    }
    let i = poses.partition_point(|p| p.time_ns < t);
    let b = &poses[i.min(poses.len() - 1)];
    if b.time_ns == t {
        return Ok(b.pose);
    }
    let a = &poses[i - 1];
    if b.time_ns - a.time_ns > gap_limit {
        return Err(MatchProblem::PoseGap {
            from_ns: a.time_ns,
            to_ns: b.time_ns,
        });
    }
    Ok(interpolate(a, b, t))
}

/// The gripper value at `t`: interpolated between close samples, else held at the last one.
pub fn gripper_at(samples: &[(i64, f64)], t: i64, gap_limit: i64) -> Result<f64, MatchProblem> {
    let Some(first) = samples.first() else {
        return Err(MatchProblem::NoGripper);
    };
    if t < first.0 {
        return Err(MatchProblem::BeforeGripper { first_ns: first.0 });
    }
    let i = samples.partition_point(|s| s.0 <= t);
    let a = samples[i - 1];
    match samples.get(i) {
        Some(b) if b.0 - a.0 <= gap_limit && b.0 > a.0 => {
            let f = (t - a.0) as f64 / (b.0 - a.0) as f64;
            Ok(a.1 + (b.1 - a.1) * f)
        }
        _ => Ok(a.1),
    }
}

/// Options of [`align`].
#[derive(Debug, Clone, Copy)]
pub struct AlignOptions {
    /// Tolerance of other cameras, in *each camera's own* frame periods (`frame_period_ns`:
    /// the mean interval between its frames without gaps): a camera at 15 Hz next to a 30 Hz reference gets 67 ms at 1.0.
    pub tolerance_periods: f64,
}

/// Default of [`AlignOptions::tolerance_periods`]. The frame of a camera nearest a step is
/// never more than half the local interval between that camera's frames away, so one of its
/// own periods matches every step while the camera keeps publishing (any mix of rates, heavy
/// jitter, a single lost frame: intervals up to two periods), and drops the steps of a camera
/// that stopped (an interval of more than two periods). Half a period, the obvious choice,
/// fails on jitter alone: a 30 Hz step half-way between two 15 Hz frames sits at exactly half
/// the wrist period from both.
pub const DEFAULT_TOLERANCE_PERIODS: f64 = 1.0;

impl Default for AlignOptions {
    fn default() -> Self {
        Self {
            tolerance_periods: DEFAULT_TOLERANCE_PERIODS,
        }
    }
}

/// A non-reference camera's frames.
#[derive(Debug, Clone, Copy, Default)]
pub struct OtherCamera<'a> {
    /// Dataset camera name (for messages).
    pub name: &'a str,
    /// Sorted stamps.
    pub times: &'a [i64],
}

/// The times of the streams to align.
#[derive(Debug, Clone, Default)]
pub struct StreamTimes<'a> {
    /// Sorted stamps of the reference (third-view) camera.
    pub reference: &'a [i64],
    /// The other cameras.
    pub others: Vec<OtherCamera<'a>>,
    /// Sorted, validated end-effector poses.
    pub poses: &'a [StampedPose],
    /// Sorted gripper values (0..1); `None` when the profile has no gripper.
    pub gripper: Option<&'a [(i64, f64)]>,
}

/// One matched step.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignedFrame {
    /// Index into the reference stream.
    pub reference: usize,
    /// Index into each other camera's stream.
    pub others: Vec<usize>,
    /// Step time: the reference frame's stamp, recording clock.
    pub time_ns: i64,
    /// End-effector pose at the step, interpolated in the base frame.
    pub pose: Pose,
    /// Gripper state at the step, 0 open .. 1 closed.
    pub gripper: f64,
}

/// How one camera's frames were matched to the steps.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraMatch {
    /// The camera's frame period, [`frame_period_ns`] (0 with fewer than two frames).
    pub period_ns: i64,
    /// The tolerance it was matched with (0 for the reference).
    pub tolerance_ns: i64,
    /// Largest |frame stamp - step time| over the matched steps.
    pub max_offset_ns: i64,
    /// Reference frames dropped because this camera had no frame within its tolerance.
    pub dropped: usize,
}

impl CameraMatch {
    /// The measured frame rate (1 / `frame_period_ns`, the mean interval without gaps), if the camera has two frames.
    pub fn rate_hz(&self) -> Option<f64> {
        (self.period_ns > 0).then(|| 1e9 / self.period_ns as f64)
    }
}

/// The result of [`align`].
#[derive(Debug, Clone, Default)]
pub struct Aligned {
    /// The matched steps, in time order.
    pub frames: Vec<AlignedFrame>,
    /// Reference frames left without a match.
    pub dropped: usize,
    /// The first dropped frame's time and why.
    pub first_drop: Option<(i64, MatchProblem)>,
    /// Per camera: the reference first, then the others in their order.
    pub cameras: Vec<CameraMatch>,
}

/// Align every stream to the reference camera's frames.
pub fn align(streams: &StreamTimes<'_>, options: &AlignOptions) -> Aligned {
    let period = median_period_ns(streams.reference).unwrap_or(1);
    let pose_times: Vec<i64> = streams.poses.iter().map(|p| p.time_ns).collect();
    let pose_gap = gap_limit_ns(period, median_period_ns(&pose_times));
    let gripper_gap = streams.gripper.map(|g| {
        let times: Vec<i64> = g.iter().map(|s| s.0).collect();
        gap_limit_ns(period, median_period_ns(&times))
    });
    let mut cameras = vec![CameraMatch {
        period_ns: frame_period_ns(streams.reference).unwrap_or(0),
        ..CameraMatch::default()
    }];
    for other in &streams.others {
        // A camera with a single frame has no period of its own: it gets the reference's.
        let own = frame_period_ns(other.times);
        let tolerance = ((own.unwrap_or(period) as f64) * options.tolerance_periods).round() as i64;
        cameras.push(CameraMatch {
            period_ns: own.unwrap_or(0),
            tolerance_ns: tolerance,
            ..CameraMatch::default()
        });
    }
    let mut out = Aligned::default();
    for (reference, &t) in streams.reference.iter().enumerate() {
        let matched = (|| {
            let mut others = Vec::with_capacity(streams.others.len());
            for (k, other) in streams.others.iter().enumerate() {
                let tolerance = cameras[k + 1].tolerance_ns;
                match nearest_within(other.times, t, tolerance) {
                    Some(j) => others.push(j),
                    None => {
                        cameras[k + 1].dropped += 1;
                        return Err(MatchProblem::CameraFrame {
                            camera: other.name.to_string(),
                            tolerance_ns: tolerance,
                            tolerance_periods: options.tolerance_periods,
                            period_ns: cameras[k + 1].period_ns,
                        });
                    }
                }
            }
            let pose = pose_at(streams.poses, t, pose_gap)?;
            let gripper = match (streams.gripper, gripper_gap) {
                (Some(g), Some(gap)) => gripper_at(g, t, gap)?,
                _ => 0.0,
            };
            Ok(AlignedFrame {
                reference,
                others,
                time_ns: t,
                pose,
                gripper,
            })
        })();
        match matched {
            Ok(f) => {
                for (k, &j) in f.others.iter().enumerate() {
                    let offset = (streams.others[k].times[j] - t).abs();
                    let cam = &mut cameras[k + 1];
                    cam.max_offset_ns = cam.max_offset_ns.max(offset);
                }
                out.frames.push(f);
            }
            Err(reason) => {
                out.dropped += 1;
                if out.first_drop.is_none() {
                    out.first_drop = Some((t, reason));
                }
            }
        }
    }
    out.cameras = cameras;
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn sp(t: i64, x: f64, yaw: f64) -> StampedPose {
        StampedPose {
            time_ns: t,
            pose: Pose::new(
                Vector3::new(x, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            ),
        }
    }

    #[test]
    fn nearest_frame_within_tolerance() {
        let times = [0, 100, 200, 300];
        assert_eq!(nearest_within(&times, 140, 50), Some(1));
        assert_eq!(nearest_within(&times, 160, 50), Some(2));
        assert_eq!(nearest_within(&times, 150, 49), None);
        assert_eq!(nearest_within(&times, 360, 50), None);
        assert_eq!(nearest_within(&times, -50, 50), Some(0));
        assert_eq!(nearest_within(&[], 0, 50), None);
    }

    #[test]
    fn poses_interpolate_but_never_extrapolate() {
        let poses = [sp(0, 0.0, 0.0), sp(10, 1.0, 1.0), sp(20, 2.0, 1.0)];
        let p = pose_at(&poses, 5, 100).unwrap();
        assert!((p.position.x - 0.5).abs() < 1e-12);
        assert!((p.rotation.angle() - 0.5).abs() < 1e-9);
        assert_eq!(pose_at(&poses, 20, 100).unwrap().position.x, 2.0);
        assert!(pose_at(&poses, 21, 100).is_err());
        assert!(pose_at(&poses, -1, 100).is_err());
        // a gap wider than the limit is not bridged
        assert!(pose_at(&poses, 5, 9).is_err());
    }

    #[test]
    fn gripper_interpolates_or_holds() {
        let g = [(0, 0.0), (10, 1.0), (1000, 0.0)];
        assert!((gripper_at(&g, 5, 20).unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(gripper_at(&g, 500, 20).unwrap(), 1.0);
        assert_eq!(gripper_at(&g, 5000, 20).unwrap(), 0.0);
        assert!(gripper_at(&g, -1, 20).is_err());
    }

    #[test]
    fn unmatched_frames_are_dropped_and_counted() {
        // reference every 100 ns; wrist misses the frame at 300; poses start at 100
        let reference = [0, 100, 200, 300, 400];
        let wrist = [5, 98, 210, 390];
        let poses: Vec<StampedPose> = (1..=40).map(|i| sp(i * 10, i as f64, 0.0)).collect();
        let gripper = [(0, 0.0), (400, 1.0)];
        let streams = StreamTimes {
            reference: &reference,
            others: vec![OtherCamera {
                name: "wrist",
                times: &wrist,
            }],
            poses: &poses,
            gripper: Some(&gripper),
        };
        let a = align(
            &streams,
            &AlignOptions {
                tolerance_periods: 0.5,
            },
        );
        let kept: Vec<i64> = a.frames.iter().map(|f| f.time_ns).collect();
        assert_eq!(kept, vec![100, 200, 400]);
        assert_eq!(a.dropped, 2);
        assert_eq!(a.first_drop.as_ref().unwrap().0, 0);
        assert_eq!(a.frames[1].others, vec![2]);
        assert!((a.frames[1].pose.position.x - 20.0).abs() < 1e-9);
        assert_eq!(a.cameras[1].dropped, 1);
        assert_eq!(a.cameras[1].max_offset_ns, 10);
    }

    /// Stamps at `hz` from `start_s` to `end_s` seconds, jittered by up to `jitter_ns`
    /// (a fixed pseudo-random pattern), with no frame inside `gap` (seconds).
    fn stamps(
        hz: f64,
        start_s: f64,
        end_s: f64,
        jitter_ns: i64,
        gap: Option<(f64, f64)>,
    ) -> Vec<i64> {
        let period = 1e9 / hz;
        let mut out = Vec::new();
        let mut i = 0u64;
        loop {
            let nominal = start_s * 1e9 + i as f64 * period;
            if nominal > end_s * 1e9 {
                return out;
            }
            let j = ((i.wrapping_mul(2_654_435_761) >> 7) % 2001) as i64 - 1000;
            let t = nominal as i64 + j * jitter_ns / 1000;
            let s = nominal * 1e-9;
            if gap.is_none_or(|(a, b)| s < a || s >= b) {
                out.push(t);
            }
            i += 1;
        }
    }

    fn rig(reference: &[i64], wrist: &[i64]) -> Aligned {
        let poses: Vec<StampedPose> = (0..=1000)
            .map(|i| sp(i * 10_000_000, i as f64, 0.0))
            .collect();
        let gripper = [(0, 0.0)];
        let streams = StreamTimes {
            reference,
            others: vec![OtherCamera {
                name: "wrist",
                times: wrist,
            }],
            poses: &poses,
            gripper: Some(&gripper),
        };
        align(&streams, &AlignOptions::default())
    }

    #[test]
    fn cameras_at_any_mix_of_rates_match_every_step_by_default() {
        // third view / other camera: 30/15, 30/10, 60/30 and a faster wrist, 30/60 Hz, with
        // 2 ms of stamp jitter on both
        for (third_hz, other_hz) in [(30.0, 15.0), (30.0, 10.0), (60.0, 30.0), (30.0, 60.0)] {
            let third = stamps(third_hz, 0.01, 9.0, 2_000_000, None);
            let other = stamps(other_hz, 0.011, 9.05, 2_000_000, None);
            let a = rig(&third, &other);
            assert_eq!(a.dropped, 0, "{third_hz}/{other_hz} Hz: {:?}", a.first_drop);
            assert_eq!(a.frames.len(), third.len());
            let cam = a.cameras[1];
            assert!((cam.rate_hz().unwrap() - other_hz).abs() < 0.5, "{cam:?}");
            // the nearest frame: never more than half its period plus the jitter away
            let bound = (0.5e9 / other_hz) as i64 + 4_000_000;
            assert!(cam.max_offset_ns <= bound, "{third_hz}/{other_hz}: {cam:?}");
            assert!(cam.max_offset_ns > 0);
            assert!((a.cameras[0].rate_hz().unwrap() - third_hz).abs() < 0.5);
        }
    }

    #[test]
    fn a_camera_that_starts_late_or_stops_drops_the_steps_it_misses() {
        let third = stamps(30.0, 0.01, 9.0, 1_000_000, None);
        // the wrist starts 0.5 s late: the steps before its first frame (less one of its
        // periods) have no wrist image
        let late = stamps(15.0, 0.5, 9.0, 1_000_000, None);
        let a = rig(&third, &late);
        let first = a.frames[0].time_ns;
        assert!((430_000_000..=470_000_000).contains(&first), "{first}");
        assert_eq!(a.dropped, third.len() - a.frames.len());
        assert!((13..=16).contains(&a.dropped), "{}", a.dropped);
        assert_eq!(a.cameras[1].dropped, a.dropped);
        assert!(matches!(
            &a.first_drop.as_ref().unwrap().1,
            MatchProblem::CameraFrame { camera, .. } if camera == "wrist"
        ));
        assert!(
            a.first_drop
                .as_ref()
                .unwrap()
                .1
                .to_string()
                .starts_with("camera wrist has no frame within ")
        );
        // a 2 s dropout from 3 s to 5 s: steps more than one wrist period from the frames
        // around it are dropped, the rest kept
        let dropout = stamps(15.0, 0.0, 9.0, 1_000_000, Some((3.0, 5.0)));
        let a = rig(&third, &dropout);
        // the wrist's frames around the gap are at 2.933 s and 5.0 s: no frame within 1/15 s of
        // the steps from 3.0 s to 4.933 s
        let missing = 2.0 - 1.0 / 15.0;
        let expected = (missing * 30.0) as usize;
        assert!(
            a.dropped.abs_diff(expected) <= 2,
            "{} vs {expected}",
            a.dropped
        );
        assert!(a.frames.iter().all(|f| {
            let s = f.time_ns as f64 * 1e-9;
            !(3.01..5.0 - 1.0 / 15.0 - 0.01).contains(&s)
        }));
        assert!(a.cameras[1].max_offset_ns <= 67_000_000 + 2_000_000);
    }
}
