//! Feature statistics: running moments with exact (or, past a million values, seeded
//! reservoir-sampled) quantiles, and the `stats.json` of a shard export.

use tracekit_schema::Rng;
use tracekit_schema::format::{self, ACTION_DIM, STATE_DIM};
use tracekit_schema::shards::{FeatureStats, Stats};

use crate::plan::EpisodeData;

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
    rng: Rng,
}

impl StatsAccumulator {
    /// Statistics of a feature of `components` values per row.
    pub fn new(components: usize) -> Self {
        StatsAccumulator {
            count: vec![0; components],
            mean: vec![0.0; components],
            m2: vec![0.0; components],
            min: vec![f64::INFINITY; components],
            max: vec![f64::NEG_INFINITY; components],
            sample: vec![Vec::new(); components],
            rng: Rng::with_stream(0, components as u64),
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
            let j = self.rng.below(self.count[c] as usize);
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

    /// The `stats.json` entry: count, mean, std, min, max, q01, q99.
    ///
    /// A component without a single value (a trace point that is invalid in every training
    /// episode) gets `count` 0, `mean` 0, `std` 1 and `min`, `max`, `q01`, `q99` 0: JSON has
    /// no NaN (it would be written as `null`, which no reader takes for a number), and
    /// normalising with mean 0 and std 1 leaves the component as it is.
    pub fn finish(self) -> FeatureStats {
        let mut m = self.moments(&[0.01, 0.99]);
        let mut q99 = m.quantiles.pop().unwrap_or_default();
        let mut q01 = m.quantiles.pop().unwrap_or_default();
        for (i, _) in m.count.iter().enumerate().filter(|(_, n)| **n == 0) {
            m.mean[i] = 0.0;
            m.std[i] = 1.0;
            for v in [&mut m.min, &mut m.max, &mut q01, &mut q99] {
                v[i] = 0.0;
            }
        }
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

/// Exact statistics of packed RGB8 pixels as three components in [0, 1] (LeRobot's image
/// statistics): a histogram of the 256 values of each channel. A pixel costs three increments,
/// and every quantile is exact however many frames are counted (the general accumulator would
/// sort a million-value sample per channel, and reservoir-sample beyond it).
pub struct PixelStats {
    histogram: Box<[[u64; 256]; 3]>,
}

impl Default for PixelStats {
    fn default() -> Self {
        PixelStats {
            histogram: Box::new([[0; 256]; 3]),
        }
    }
}

impl PixelStats {
    /// Counts every pixel of packed RGB8 `pixels` (a trailing partial pixel is ignored).
    pub fn push_rgb8(&mut self, pixels: &[u8]) {
        let [r, g, b] = &mut *self.histogram;
        for p in pixels.chunks_exact(3) {
            r[usize::from(p[0])] += 1;
            g[usize::from(p[1])] += 1;
            b[usize::from(p[2])] += 1;
        }
    }

    /// Count, mean, population std, min, max and the quantiles `qs` (numpy's linear ones) of
    /// each channel, its values taken as `f32` byte / 255 like the general accumulator's; NaN
    /// for a channel without values.
    pub fn moments(&self, qs: &[f64]) -> Moments {
        let value = |k: usize| f64::from(k as f32 / 255.0);
        let mut m = Moments {
            count: Vec::with_capacity(3),
            mean: Vec::with_capacity(3),
            std: Vec::with_capacity(3),
            min: Vec::with_capacity(3),
            max: Vec::with_capacity(3),
            quantiles: vec![Vec::with_capacity(3); qs.len()],
        };
        for h in self.histogram.iter() {
            let n: u64 = h.iter().sum();
            m.count.push(n);
            if n == 0 {
                for v in [&mut m.mean, &mut m.std, &mut m.min, &mut m.max] {
                    v.push(f64::NAN);
                }
                for q in &mut m.quantiles {
                    q.push(f64::NAN);
                }
                continue;
            }
            let bins = || h.iter().enumerate().filter(|(_, c)| **c > 0);
            let mean = bins().map(|(k, c)| *c as f64 * value(k)).sum::<f64>() / n as f64;
            let var = bins()
                .map(|(k, c)| *c as f64 * (value(k) - mean).powi(2))
                .sum::<f64>()
                / n as f64;
            m.mean.push(mean);
            m.std.push(var.sqrt());
            m.min
                .push(bins().next().map_or(f64::NAN, |(k, _)| value(k)));
            m.max
                .push(bins().next_back().map_or(f64::NAN, |(k, _)| value(k)));
            // The value at index `i` of the sorted values: the first bin whose running count
            // passes `i`.
            let at = |i: u64| {
                let mut seen = 0;
                for (k, c) in bins() {
                    seen += c;
                    if seen > i {
                        return value(k);
                    }
                }
                value(255)
            };
            for (out, q) in m.quantiles.iter_mut().zip(qs) {
                let pos = q * (n - 1) as f64;
                let (lo, hi) = (pos.floor(), pos.ceil());
                let (a, b) = (at(lo as u64), at(hi as u64));
                out.push(a + (b - a) * (pos - lo));
            }
        }
        m
    }
}

/// What [`StatsAccumulator::moments`] gives.
pub struct Moments {
    /// Values counted per component.
    pub count: Vec<u64>,
    /// Mean per component (NaN without values).
    pub mean: Vec<f64>,
    /// Population standard deviation per component.
    pub std: Vec<f64>,
    /// Smallest value per component.
    pub min: Vec<f64>,
    /// Largest value per component.
    pub max: Vec<f64>,
    /// Per quantile asked for, the value per component.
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

/// Statistics of the training episodes: state, action and (with traces) trace_px, trace_norm.
pub struct TrainStats {
    state: StatsAccumulator,
    action: StatsAccumulator,
    px: Option<StatsAccumulator>,
    norm: Option<StatsAccumulator>,
}

impl TrainStats {
    /// Statistics of episodes with `k` trace points per step (0: no traces).
    pub fn new(k: usize) -> Self {
        TrainStats {
            state: StatsAccumulator::new(STATE_DIM),
            action: StatsAccumulator::new(ACTION_DIM),
            px: (k > 0).then(|| StatsAccumulator::new(2 * k)),
            norm: (k > 0).then(|| StatsAccumulator::new(2 * k)),
        }
    }

    /// Adds an episode's steps (trace statistics count valid points only).
    pub fn add(&mut self, d: &EpisodeData) {
        self.state.push_rows(&d.state, |_| true);
        self.action.push_rows(&d.action, |_| true);
        if let (Some(t), Some(px), Some(norm)) = (&d.traces, &mut self.px, &mut self.norm) {
            px.push_rows(&t.px, |i| t.valid[i / 2]);
            norm.push_rows(&t.norm, |i| t.valid[i / 2]);
        }
    }

    /// The contents of `stats.json`.
    pub fn finish(self) -> Stats {
        let mut stats = Stats::default();
        stats
            .features
            .insert(format::STATE.to_string(), self.state.finish());
        stats
            .features
            .insert(format::ACTION.to_string(), self.action.finish());
        if let Some(px) = self.px {
            stats
                .features
                .insert(format::TRACE_PX.to_string(), px.finish());
        }
        if let Some(norm) = self.norm {
            stats
                .features
                .insert(format::TRACE_NORM.to_string(), norm.finish());
        }
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_follow_numpy() {
        let v = [1.0f32, 2.0, 3.0, 4.0, 10.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 10.0);
        assert!((quantile(&v, 0.99) - 9.76).abs() < 1e-9);
        assert!(quantile(&[], 0.5).is_nan());
    }

    /// A trace point never valid in a training episode: before, its NaN moments became
    /// `null` in stats.json and `Stats::load` refused the file.
    #[test]
    fn a_component_without_values_is_finite_and_round_trips() {
        let mut acc = StatsAccumulator::new(2);
        acc.push_rows(&[1.0, f32::NAN, 3.0, 7.0], |i| i % 2 == 0);
        let f = acc.finish();
        assert_eq!(f.count, [2, 0]);
        assert_eq!(
            (f.mean[0], f.std[0], f.min[0], f.max[0]),
            (2.0, 1.0, 1.0, 3.0)
        );
        assert_eq!(
            (f.mean[1], f.std[1], f.min[1], f.max[1]),
            (0.0, 1.0, 0.0, 0.0)
        );
        assert_eq!((f.q01[1], f.q99[1]), (0.0, 0.0));
        let mut stats = Stats::default();
        stats.features.insert(format::TRACE_PX.to_string(), f);
        let dir = tempfile::tempdir().unwrap();
        stats.save(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join("stats.json")).unwrap();
        assert!(!text.contains("null"), "{text}");
        assert_eq!(Stats::load(dir.path()).unwrap(), stats);
    }

    /// The histogram gives what sorting every value gives: the same quantiles, min and max
    /// exactly, mean and std to rounding.
    #[test]
    fn pixel_statistics_match_the_general_accumulator() {
        let mut rng = Rng::with_stream(7, 1);
        let pixels: Vec<u8> = (0..3 * 5000)
            .map(|i| {
                if i % 3 == 2 {
                    200
                } else {
                    (rng.below(97) * 2) as u8
                }
            })
            .collect();
        let mut exact = StatsAccumulator::new(3);
        let as_f32: Vec<f32> = pixels.iter().map(|v| f32::from(*v) / 255.0).collect();
        exact.push_rows(&as_f32, |_| true);
        let mut hist = PixelStats::default();
        hist.push_rgb8(&pixels[..3 * 2500]);
        hist.push_rgb8(&pixels[3 * 2500..]);
        let qs = [0.0, 0.01, 0.1, 0.5, 0.9, 0.99, 1.0];
        let (a, b) = (exact.moments(&qs), hist.moments(&qs));
        assert_eq!(a.count, b.count);
        assert_eq!((&a.min, &a.max), (&b.min, &b.max));
        assert_eq!(a.quantiles, b.quantiles);
        for c in 0..3 {
            assert!(
                (a.mean[c] - b.mean[c]).abs() < 1e-12,
                "{a:?} {b:?}",
                a = a.mean,
                b = b.mean
            );
            assert!((a.std[c] - b.std[c]).abs() < 1e-12);
        }
        assert_eq!(b.std[2], 0.0);
        let empty = PixelStats::default().moments(&qs);
        assert_eq!(empty.count, [0, 0, 0]);
        assert!(
            empty
                .mean
                .iter()
                .chain(&empty.quantiles[3])
                .all(|v| v.is_nan())
        );
    }
}
