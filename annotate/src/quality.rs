//! Per-episode quality checks: low confidence, implausible jumps, points outside the image,
//! gaps (short ones filled by interpolation and marked, long ones left invalid).
//!
//! The checks run on a method's raw [`FramePoint`]s, in this order:
//! 1. **Outside**: a point outside the stored image (`[-0.5, W-0.5) x [-0.5, H-0.5)`) is
//!    invalid (never clamped) and counted. Such frames are known to have no gripper pixel in
//!    the image, so they are never filled.
//! 2. **Jumps**: between consecutive known points (frames `a < b`), the pixel displacement is
//!    compared with what the end effector's motion makes plausible:
//!    `allowed = jump_floor * diagonal * (b - a) + jump_factor * scale * |ee_b - ee_a|`,
//!    where `scale` (pixels per metre) is the episode's median ratio of pixel to end-effector
//!    displacement (robust to the outliers it is meant to find). A displacement above
//!    `allowed` flags frame `b`. A run of at most `max_gap` frames that is entered and left
//!    by a flagged jump while its neighbours agree with each other is an outlier burst: its
//!    points are rejected (made unknown, so the gap filling below may replace them).
//! 3. **Gaps**: a run of unknown frames of at most `max_gap` frames with known points on both
//!    sides is filled by linear interpolation (`filled = true`, confidence the smaller of the
//!    two ends'); longer runs, and runs at the start or end of the episode, stay invalid.
//! 4. **Low confidence**: known points with confidence below `min_confidence` are counted
//!    (kept, not removed); the episode is flagged when their share exceeds
//!    `low_confidence_fraction`.

use crate::error::{Error, PointProblem, Result};
use crate::method::FramePoint;
pub use tracekit_schema::annotations::EpisodeQuality;

/// Thresholds of the quality checks.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QualityOptions {
    /// Points below this confidence count as low confidence.
    pub min_confidence: f32,
    /// Share of low-confidence points above which the episode is flagged.
    pub low_confidence_fraction: f64,
    /// Longest run of unknown frames filled by interpolation (0: never fill).
    pub max_gap: usize,
    /// Per-frame displacement always allowed, as a fraction of the image diagonal.
    pub jump_floor: f64,
    /// Multiple of the end-effector-predicted displacement allowed on top of the floor.
    pub jump_factor: f64,
    /// Whether outlier bursts (see the module docs) are rejected before gap filling.
    pub reject_outliers: bool,
}

impl Default for QualityOptions {
    fn default() -> Self {
        Self {
            min_confidence: 0.5,
            low_confidence_fraction: 0.1,
            max_gap: 3,
            jump_floor: 0.05,
            jump_factor: 3.0,
            reject_outliers: true,
        }
    }
}

impl QualityOptions {
    /// The default thresholds.
    pub fn new() -> Self {
        Self::default()
    }
    /// Points below this confidence count as low confidence.
    pub fn min_confidence(mut self, value: f32) -> Self {
        self.min_confidence = value;
        self
    }
    /// Share of low-confidence points above which the episode is flagged.
    pub fn low_confidence_fraction(mut self, value: f64) -> Self {
        self.low_confidence_fraction = value;
        self
    }
    /// Longest run of unknown frames filled by interpolation (0: never fill).
    pub fn max_gap(mut self, frames: usize) -> Self {
        self.max_gap = frames;
        self
    }
    /// Per-frame displacement always allowed, as a fraction of the image diagonal.
    pub fn jump_floor(mut self, fraction_of_diagonal: f64) -> Self {
        self.jump_floor = fraction_of_diagonal;
        self
    }
    /// Multiple of the end-effector-predicted displacement allowed on top of the floor.
    pub fn jump_factor(mut self, factor: f64) -> Self {
        self.jump_factor = factor;
        self
    }
    /// Whether outlier bursts are rejected before gap filling.
    pub fn reject_outliers(mut self, on: bool) -> Self {
        self.reject_outliers = on;
        self
    }
}

/// A checked point, as stored in `points.parquet`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CheckedPoint {
    /// `None` when the frame has no (in-image) gripper pixel.
    pub point_px: Option<[f32; 2]>,
    pub confidence: f32,
    /// Interpolated over a short gap.
    pub filled: bool,
}

/// What the checks produced for one episode.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Checked {
    pub points: Vec<CheckedPoint>,
    pub quality: EpisodeQuality,
}

#[derive(Clone, Copy, PartialEq)]
enum State {
    Known([f64; 2]),
    Unknown,
    Outside,
}

/// Runs the checks on one episode's raw points. `ee_positions` are the end effector's base
/// frame positions per frame (from `observation.state`), `width`/`height` the stored image.
pub(crate) fn check_episode(
    episode_index: i64,
    method: &str,
    raw: &[FramePoint],
    ee_positions: &[[f64; 3]],
    width: u32,
    height: u32,
    options: &QualityOptions,
) -> Result<Checked> {
    let n = raw.len();
    if ee_positions.len() != n {
        return Err(Error::PointCount {
            method: method.to_string(),
            episode: episode_index,
            points: n,
            frames: ee_positions.len(),
        });
    }
    let (w, h) = (f64::from(width), f64::from(height));
    let mut quality = EpisodeQuality {
        episode_index,
        frames: n as i64,
        ..EpisodeQuality::default()
    };

    // 1. Outside the image, and sanity of what the method returned.
    let mut state = Vec::with_capacity(n);
    let mut confidence = Vec::with_capacity(n);
    for (frame, p) in raw.iter().enumerate() {
        if !(0.0..=1.0).contains(&p.confidence) {
            return Err(Error::BadPoint {
                method: method.to_string(),
                episode: episode_index,
                frame,
                problem: PointProblem::Confidence(p.confidence),
            });
        }
        confidence.push(p.confidence);
        state.push(match p.point_px {
            None => State::Unknown,
            Some([x, y]) if !x.is_finite() || !y.is_finite() => {
                return Err(Error::BadPoint {
                    method: method.to_string(),
                    episode: episode_index,
                    frame,
                    problem: PointProblem::NotFinite { x, y },
                });
            }
            Some([x, y]) if x >= -0.5 && y >= -0.5 && x < w - 0.5 && y < h - 0.5 => {
                State::Known([x, y])
            }
            Some(_) => {
                quality.outside_frames.push(frame as i64);
                State::Outside
            }
        });
    }

    // 2. Jumps between consecutive known points.
    let known: Vec<usize> = (0..n)
        .filter(|i| matches!(state[*i], State::Known(_)))
        .collect();
    // Positions as found: rejection below changes `state`, not these.
    let found: Vec<[f64; 2]> = state
        .iter()
        .map(|s| match s {
            State::Known(p) => *p,
            _ => [f64::NAN, f64::NAN],
        })
        .collect();
    let px_of = |i: usize| found[i];
    let dist = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let ee_dist = |a: usize, b: usize| {
        let (p, q) = (ee_positions[a], ee_positions[b]);
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
    };
    let mut ratios: Vec<f64> = known
        .windows(2)
        .filter_map(|pair| {
            let d_ee = ee_dist(pair[0], pair[1]);
            (d_ee > 1e-5 && d_ee.is_finite()).then(|| dist(px_of(pair[0]), px_of(pair[1])) / d_ee)
        })
        .collect();
    let scale = median(&mut ratios).unwrap_or(0.0);
    let diagonal = (w * w + h * h).sqrt();
    let implausible = |a: usize, b: usize| {
        let allowed = options.jump_floor * diagonal * (b - a) as f64
            + options.jump_factor * scale * ee_dist(a, b);
        dist(px_of(a), px_of(b)) > allowed
    };
    // jump_into[j] for known[j], j >= 1: the jump from known[j-1] is implausible.
    let jump_into: Vec<bool> = (0..known.len())
        .map(|j| j > 0 && implausible(known[j - 1], known[j]))
        .collect();
    for (j, jumped) in jump_into.iter().enumerate() {
        if *jumped {
            quality.jump_frames.push(known[j] as i64);
        }
    }
    if options.reject_outliers && options.max_gap > 0 {
        let mut j = 1;
        while j < known.len() {
            if !jump_into[j] {
                j += 1;
                continue;
            }
            // A burst known[j..e] entered by a jump; look for the jump that leaves it.
            let mut rejected = false;
            for e in j + 1..known.len() {
                if known[e - 1] - known[j] + 1 > options.max_gap {
                    break;
                }
                if jump_into[e] && !implausible(known[j - 1], known[e]) {
                    for &frame in &known[j..e] {
                        state[frame] = State::Unknown;
                        quality.rejected_frames.push(frame as i64);
                    }
                    j = e + 1;
                    rejected = true;
                    break;
                }
            }
            if !rejected {
                j += 1;
            }
        }
    }

    // 3. Gaps.
    let mut points: Vec<CheckedPoint> = state
        .iter()
        .zip(&confidence)
        .map(|(s, c)| match s {
            State::Known([x, y]) => CheckedPoint {
                point_px: Some([*x as f32, *y as f32]),
                confidence: *c,
                filled: false,
            },
            _ => CheckedPoint {
                point_px: None,
                confidence: 0.0,
                filled: false,
            },
        })
        .collect();
    let mut i = 0;
    while i < n {
        if state[i] != State::Unknown {
            i += 1;
            continue;
        }
        let start = i;
        while i < n && state[i] == State::Unknown {
            i += 1;
        }
        let end = i; // exclusive
        let left = start
            .checked_sub(1)
            .filter(|l| matches!(state[*l], State::Known(_)));
        let right = (end < n && matches!(state[end], State::Known(_))).then_some(end);
        match (left, right) {
            (Some(l), Some(r)) if end - start <= options.max_gap => {
                let (a, b) = (px_of(l), px_of(r));
                let c = confidence[l].min(confidence[r]);
                for (f, point) in points.iter_mut().enumerate().take(end).skip(start) {
                    let s = (f - l) as f64 / (r - l) as f64;
                    point.point_px = Some([
                        (a[0] + s * (b[0] - a[0])) as f32,
                        (a[1] + s * (b[1] - a[1])) as f32,
                    ]);
                    point.confidence = c;
                    point.filled = true;
                    quality.filled_frames.push(f as i64);
                }
            }
            _ => quality.gap_frames.extend((start..end).map(|f| f as i64)),
        }
    }

    // 4. Confidence.
    for (f, p) in points.iter().enumerate() {
        if p.point_px.is_some() {
            quality.valid += 1;
            if p.confidence < options.min_confidence {
                quality.low_confidence_frames.push(f as i64);
            }
        }
    }
    quality.set_flags(options.low_confidence_fraction);
    Ok(Checked { points, quality })
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some(values[values.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A gripper moving 1 cm per frame along x, seen at 100 px per metre... scaled: 2 px/frame.
    fn line(n: usize) -> (Vec<FramePoint>, Vec<[f64; 3]>) {
        let raw = (0..n)
            .map(|i| FramePoint::found([20.0 + 2.0 * i as f64, 100.0], 0.9))
            .collect();
        let ee = (0..n).map(|i| [0.01 * i as f64, 0.0, 0.5]).collect();
        (raw, ee)
    }

    fn run(raw: &[FramePoint], ee: &[[f64; 3]], options: &QualityOptions) -> Checked {
        check_episode(7, "test", raw, ee, 320, 240, options).unwrap()
    }

    #[test]
    fn a_clean_track_passes_unchanged() {
        let (raw, ee) = line(50);
        let checked = run(&raw, &ee, &QualityOptions::default());
        assert!(!checked.quality.flagged(), "{:?}", checked.quality);
        assert_eq!(checked.quality.valid, 50);
        for (p, r) in checked.points.iter().zip(&raw) {
            let [x, y] = r.point_px.unwrap();
            assert_eq!(p.point_px, Some([x as f32, y as f32]));
            assert!(!p.filled);
        }
    }

    #[test]
    fn a_spike_is_flagged_rejected_and_filled() {
        let (mut raw, ee) = line(50);
        raw[20] = FramePoint::found([250.0, 20.0], 0.9);
        let checked = run(&raw, &ee, &QualityOptions::default());
        let q = &checked.quality;
        assert_eq!(q.jump_frames, [20, 21]);
        assert_eq!(q.rejected_frames, [20]);
        assert_eq!(q.filled_frames, [20]);
        assert!(q.jump);
        let p = checked.points[20];
        assert!(p.filled);
        let [x, y] = p.point_px.unwrap();
        assert!(
            (x - 60.0).abs() < 1e-4 && (y - 100.0).abs() < 1e-4,
            "{x} {y}"
        );
    }

    #[test]
    fn a_jump_that_stays_is_flagged_not_removed() {
        let (mut raw, ee) = line(40);
        for p in raw.iter_mut().skip(25) {
            p.point_px = p.point_px.map(|[x, y]| [x + 120.0, y]);
        }
        let checked = run(&raw, &ee, &QualityOptions::default());
        assert_eq!(checked.quality.jump_frames, [25]);
        assert!(checked.quality.rejected_frames.is_empty());
        assert!(checked.points.iter().all(|p| p.point_px.is_some()));
    }

    #[test]
    fn fast_end_effector_motion_is_not_a_jump() {
        // 30 px per frame is large against the image, but the arm moves 15 cm in that frame.
        let raw: Vec<_> = (0..20)
            .map(|i| {
                FramePoint::found(
                    [10.0 + if i >= 10 { 30.0 } else { 0.0 } + i as f64, 50.0],
                    1.0,
                )
            })
            .collect();
        let ee: Vec<_> = (0..20)
            .map(|i| {
                [
                    0.005 * i as f64 + if i >= 10 { 0.15 } else { 0.0 },
                    0.0,
                    0.5,
                ]
            })
            .collect();
        let checked = run(&raw, &ee, &QualityOptions::default());
        assert!(
            checked.quality.jump_frames.is_empty(),
            "{:?}",
            checked.quality
        );
    }

    #[test]
    fn short_gaps_are_filled_long_gaps_and_edges_stay_invalid() {
        let (mut raw, ee) = line(40);
        for f in [0, 1, 10, 11, 12, 20, 21, 22, 23, 39] {
            raw[f] = FramePoint::missing();
        }
        let checked = run(&raw, &ee, &QualityOptions::default());
        let q = &checked.quality;
        assert_eq!(q.filled_frames, [10, 11, 12]);
        assert_eq!(q.gap_frames, [0, 1, 20, 21, 22, 23, 39]);
        assert!(q.gap);
        for f in [10, 11, 12] {
            let [x, _] = checked.points[f].point_px.unwrap();
            assert!((x - (20.0 + 2.0 * f as f32)).abs() < 1e-4);
            assert!(checked.points[f].filled);
        }
        for f in [0, 1, 20, 21, 22, 23, 39] {
            assert_eq!(checked.points[f].point_px, None);
        }
        assert_eq!(q.valid, 33);
        // max_gap 0 never fills.
        let none = run(&raw, &ee, &QualityOptions::default().max_gap(0));
        assert!(none.quality.filled_frames.is_empty());
        assert_eq!(none.quality.valid, 30);
    }

    #[test]
    fn outside_points_are_invalid_flagged_and_never_filled() {
        let (mut raw, ee) = line(30);
        raw[5] = FramePoint::found([-3.0, 100.0], 1.0);
        raw[6] = FramePoint::found([319.5, 100.0], 1.0);
        let checked = run(&raw, &ee, &QualityOptions::default());
        assert_eq!(checked.quality.outside_frames, [5, 6]);
        assert!(checked.quality.outside);
        assert_eq!(checked.points[5].point_px, None);
        assert_eq!(checked.points[6].point_px, None);
        assert!(checked.quality.filled_frames.is_empty());
    }

    #[test]
    fn low_confidence_is_counted_and_flagged_over_the_fraction() {
        let (mut raw, ee) = line(20);
        raw[3].confidence = 0.2;
        let one = run(&raw, &ee, &QualityOptions::default());
        assert_eq!(one.quality.low_confidence_frames, [3]);
        assert!(!one.quality.low_confidence, "1 of 20 is under 10%");
        for p in raw.iter_mut().take(6) {
            p.confidence = 0.1;
        }
        let many = run(&raw, &ee, &QualityOptions::default());
        assert!(many.quality.low_confidence);
        assert!(many.quality.flagged());
    }

    #[test]
    fn bad_method_output_is_an_error() {
        let (mut raw, ee) = line(5);
        raw[2] = FramePoint::found([f64::NAN, 1.0], 1.0);
        let err =
            check_episode(3, "m", &raw, &ee, 320, 240, &QualityOptions::default()).unwrap_err();
        assert!(err.to_string().contains("episode 3"), "{err}");
        let (mut raw, ee) = line(5);
        raw[1].confidence = 1.5;
        assert!(check_episode(3, "m", &raw, &ee, 320, 240, &QualityOptions::default()).is_err());
        let (raw, ee) = line(5);
        assert!(
            check_episode(3, "m", &raw, &ee[..4], 320, 240, &QualityOptions::default()).is_err()
        );
    }
}
