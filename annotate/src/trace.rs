//! Trace sampling: K future gripper pixels per step, with frames and validity masks.
//!
//! For step `t` of an episode of `T` steps, point `k` (`k = 0..K-1`) is the gripper pixel at
//! frame `t + floor(k (T-1-t) / (K-1))`, computed in integers (docs/format.md; the same frames as
//! MolmoAct's `np.linspace(0, m-1, K, dtype=int)` over the remaining `m = T-t` frames). Point 0
//! is the current frame and point K-1 the last; near the end the frames repeat, so every step
//! has exactly K points. A point whose frame has no gripper pixel is invalid: its mask entry is
//! `false` and its coordinates are NaN (never a made-up number).

pub use tracekit_schema::annotations::EpisodeTraces;

use crate::error::{Error, Result};

/// The frame of trace point `k` for step `t` of an episode of `len` steps with `points` points
/// per trace. Requires `t < len`, `k < points`, `points >= 2`.
pub fn trace_frame(t: usize, len: usize, k: usize, points: usize) -> usize {
    debug_assert!(t < len && k < points && points >= 2);
    // u128 keeps k * (T-1-t) exact for any episode length.
    let remaining = (len - 1 - t) as u128;
    t + ((k as u128 * remaining) / (points as u128 - 1)) as usize
}

/// The most points per trace.
pub const MAX_TRACE_POINTS: usize = 1024;

/// Checks a requested number of trace points (2 to [`MAX_TRACE_POINTS`]).
pub(crate) fn check_points(points: usize) -> Result<()> {
    if points < 2 {
        return Err(Error::TooFewTracePoints { points });
    }
    if points > MAX_TRACE_POINTS {
        return Err(Error::TooManyTracePoints { points });
    }
    Ok(())
}

/// Builds every step's trace from an episode's per-frame points (`None` = no gripper pixel).
///
/// `width` and `height` are the stored image size, used for the normalised copy.
pub fn build_traces(
    episode_index: i64,
    frame_points: &[Option<[f32; 2]>],
    points: usize,
    width: u32,
    height: u32,
) -> Result<EpisodeTraces> {
    check_points(points)?;
    let len = frame_points.len();
    if len > i32::MAX as usize {
        return Err(Error::EpisodeTooLong {
            episode: episode_index,
            frames: len,
        });
    }
    let (w, h) = (f64::from(width.max(1)), f64::from(height.max(1)));
    let mut traces = EpisodeTraces {
        episode_index,
        k: points,
        px: Vec::with_capacity(2 * points * len),
        norm: Vec::with_capacity(2 * points * len),
        frames: Vec::with_capacity(points * len),
        valid: Vec::with_capacity(points * len),
    };
    for t in 0..len {
        for k in 0..points {
            let frame = trace_frame(t, len, k, points);
            traces.frames.push(frame as i32);
            match frame_points[frame] {
                Some([x, y]) => {
                    traces.px.extend([x, y]);
                    traces
                        .norm
                        .extend([(f64::from(x) / w) as f32, (f64::from(y) / h) as f32]);
                    traces.valid.push(true);
                }
                None => {
                    traces.px.extend([f32::NAN, f32::NAN]);
                    traces.norm.extend([f32::NAN, f32::NAN]);
                    traces.valid.push(false);
                }
            }
        }
    }
    Ok(traces)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames_of(t: usize, len: usize, points: usize) -> Vec<usize> {
        (0..points)
            .map(|k| trace_frame(t, len, k, points))
            .collect()
    }

    /// MolmoAct's `np.linspace(0, m-1, K, dtype=int)`, computed the way numpy does for these
    /// small integers (exact in f64), offset by t.
    fn linspace_frames(t: usize, len: usize, points: usize) -> Vec<usize> {
        let m = (len - t) as f64;
        let step = (m - 1.0) / (points as f64 - 1.0);
        (0..points)
            .map(|k| {
                if k == points - 1 {
                    t + (m - 1.0) as usize
                } else {
                    t + (k as f64 * step).floor() as usize
                }
            })
            .collect()
    }

    #[test]
    fn frames_at_start_middle_and_end() {
        // T = 101, K = 5: from t = 0 the quarters of the episode.
        assert_eq!(frames_of(0, 101, 5), [0, 25, 50, 75, 100]);
        // Mid-episode: remaining 50 frames (50..=100), 50 * k / 4 floored.
        assert_eq!(frames_of(51, 101, 5), [51, 63, 75, 87, 100]);
        // T-2: two frames left, indices repeat.
        assert_eq!(frames_of(99, 101, 5), [99, 99, 99, 99, 100]);
        // T-1: the last frame five times.
        assert_eq!(frames_of(100, 101, 5), [100; 5]);
    }

    #[test]
    fn frames_match_linspace() {
        for len in 1..60 {
            for points in 2..9 {
                for t in 0..len {
                    assert_eq!(
                        frames_of(t, len, points),
                        linspace_frames(t, len, points),
                        "t={t} T={len} K={points}"
                    );
                }
            }
        }
    }

    #[test]
    fn other_k() {
        assert_eq!(frames_of(0, 10, 2), [0, 9]);
        assert_eq!(frames_of(0, 10, 3), [0, 4, 9]);
        assert_eq!(frames_of(3, 10, 8), [3, 3, 4, 5, 6, 7, 8, 9]);
        assert!(check_points(1).is_err());
        assert!(check_points(0).is_err());
        assert!(check_points(2).is_ok());
    }

    #[test]
    fn episode_shorter_than_k_has_k_points_per_step() {
        let track: Vec<_> = (0..3).map(|i| Some([i as f32 * 10.0, 5.0])).collect();
        let traces = build_traces(0, &track, 5, 100, 50).unwrap();
        assert_eq!(traces.len(), 3);
        assert_eq!(traces.frames.len(), 15);
        assert_eq!(traces.step_frames(0), [0, 0, 1, 1, 2]);
        assert_eq!(traces.step_frames(1), [1, 1, 1, 1, 2]);
        assert_eq!(traces.step_frames(2), [2, 2, 2, 2, 2]);
        assert_eq!(
            traces.step_px(0),
            [0.0, 5.0, 0.0, 5.0, 10.0, 5.0, 10.0, 5.0, 20.0, 5.0]
        );
        // One-step episode.
        let one = build_traces(0, &[Some([1.0, 2.0])], 5, 100, 50).unwrap();
        assert_eq!(one.step_frames(0), [0; 5]);
        assert!(one.valid.iter().all(|v| *v));
    }

    #[test]
    fn invalid_points_propagate_to_the_mask() {
        let mut track: Vec<_> = (0..9).map(|i| Some([i as f32, 2.0 * i as f32])).collect();
        track[4] = None;
        track[8] = None;
        let traces = build_traces(0, &track, 5, 10, 20).unwrap();
        // Step 0 samples 0, 2, 4, 6, 8: frames 4 and 8 are unknown.
        assert_eq!(traces.step_frames(0), [0, 2, 4, 6, 8]);
        assert_eq!(traces.step_valid(0), [true, true, false, true, false]);
        let px = traces.step_px(0);
        assert!(px[4].is_nan() && px[5].is_nan() && px[8].is_nan());
        assert_eq!(&px[..4], [0.0, 0.0, 2.0, 4.0]);
        // Every step's last point is frame 8: invalid everywhere.
        for t in 0..traces.len() {
            assert!(!traces.step_valid(t)[4]);
        }
        // Normalised copy divides by width and height.
        assert_eq!(traces.norm[2..4], [0.2, 0.2]);
        // The mask agrees with the per-frame points everywhere.
        for (i, frame) in traces.frames.iter().enumerate() {
            assert_eq!(traces.valid[i], track[*frame as usize].is_some());
        }
    }
}
