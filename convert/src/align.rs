//! Time alignment of streams to the third-view camera clock: nearest frames, pose interpolation,
//! gripper interpolation or hold.
//!
//! One step per third-view frame. For each frame time `t`:
//! - every other camera takes its nearest frame within `tolerance_periods` third-view frame
//!   periods;
//! - the end-effector pose is interpolated (lerp + slerp, [`tracekit_schema::geometry::interpolate`])
//!   between the poses bracketing `t`, never extrapolated before the first or after the last
//!   pose, and never across a gap in the pose stream wider than [`gap_limit_ns`];
//! - the gripper is interpolated the same way, or held at its last value when its stream is
//!   sparse (grippers often publish only on change); before its first message it is unknown.
//!
//! A frame that cannot be matched is dropped and counted with the first reason.

use tracekit_schema::{Pose, StampedPose, geometry::interpolate};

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
pub fn pose_at(poses: &[StampedPose], t: i64, gap_limit: i64) -> Result<Pose, String> {
    let (Some(first), Some(last)) = (poses.first(), poses.last()) else {
        return Err("no pose".into());
    };
    if t < first.time_ns || t > last.time_ns {
        return Err(format!(
            "outside the pose stream ({} .. {} ns): not extrapolated",
            first.time_ns, last.time_ns
        ));
    }
    let i = poses.partition_point(|p| p.time_ns < t);
    let b = &poses[i.min(poses.len() - 1)];
    if b.time_ns == t {
        return Ok(b.pose);
    }
    let a = &poses[i - 1];
    if b.time_ns - a.time_ns > gap_limit {
        return Err(format!(
            "pose stream has a gap {} .. {} ns",
            a.time_ns, b.time_ns
        ));
    }
    Ok(interpolate(a, b, t))
}

/// The gripper value at `t`: interpolated between close samples, else held at the last one.
pub fn gripper_at(samples: &[(i64, f64)], t: i64, gap_limit: i64) -> Result<f64, String> {
    let Some(first) = samples.first() else {
        return Err("no gripper state".into());
    };
    if t < first.0 {
        return Err(format!("before the first gripper state at {} ns", first.0));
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
    /// Tolerance of other cameras, in third-view frame periods.
    pub tolerance_periods: f64,
}

impl Default for AlignOptions {
    fn default() -> Self {
        Self {
            tolerance_periods: 0.5,
        }
    }
}

/// The times of the streams to align.
#[derive(Debug, Clone, Default)]
pub struct StreamTimes<'a> {
    /// Sorted stamps of the reference (third-view) camera.
    pub reference: &'a [i64],
    /// Sorted stamps of each other camera.
    pub others: Vec<&'a [i64]>,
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
    pub time_ns: i64,
    pub pose: Pose,
    pub gripper: f64,
}

/// The result of [`align`].
#[derive(Debug, Clone, Default)]
pub struct Aligned {
    pub frames: Vec<AlignedFrame>,
    pub dropped: usize,
    /// The first dropped frame's time and why.
    pub first_drop: Option<(i64, String)>,
    /// Median reference frame period.
    pub frame_period_ns: i64,
}

/// Align every stream to the reference camera's frames.
pub fn align(streams: &StreamTimes<'_>, options: &AlignOptions) -> Aligned {
    let period = median_period_ns(streams.reference).unwrap_or(1);
    let tolerance = ((period as f64) * options.tolerance_periods).round() as i64;
    let pose_times: Vec<i64> = streams.poses.iter().map(|p| p.time_ns).collect();
    let pose_gap = gap_limit_ns(period, median_period_ns(&pose_times));
    let gripper_gap = streams.gripper.map(|g| {
        let times: Vec<i64> = g.iter().map(|s| s.0).collect();
        gap_limit_ns(period, median_period_ns(&times))
    });
    let mut out = Aligned {
        frame_period_ns: period,
        ..Aligned::default()
    };
    for (reference, &t) in streams.reference.iter().enumerate() {
        let matched = (|| {
            let mut others = Vec::with_capacity(streams.others.len());
            for (k, times) in streams.others.iter().enumerate() {
                match nearest_within(times, t, tolerance) {
                    Some(j) => others.push(j),
                    None => {
                        return Err(format!(
                            "camera {} has no frame within {tolerance} ns",
                            k + 1
                        ));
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
            Ok(f) => out.frames.push(f),
            Err(reason) => {
                out.dropped += 1;
                if out.first_drop.is_none() {
                    out.first_drop = Some((t, reason));
                }
            }
        }
    }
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
            others: vec![&wrist],
            poses: &poses,
            gripper: Some(&gripper),
        };
        let a = align(&streams, &AlignOptions::default());
        assert_eq!(a.frame_period_ns, 100);
        let kept: Vec<i64> = a.frames.iter().map(|f| f.time_ns).collect();
        assert_eq!(kept, vec![100, 200, 400]);
        assert_eq!(a.dropped, 2);
        assert_eq!(a.first_drop.as_ref().unwrap().0, 0);
        assert_eq!(a.frames[1].others, vec![2]);
        assert!((a.frames[1].pose.position.x - 20.0).abs() < 1e-9);
    }
}
