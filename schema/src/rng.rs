//! The one seeded random number generator of tracekit.
//!
//! Every random choice (splits, reservoir-sampled statistics, synthetic recordings, camera
//! fits, policy and pointer training) draws from [`Rng`], so a seed gives the same files on
//! every machine and with every version of third-party crates. The derived draws (uniform
//! floats, ranges, unbiased integers, normals, shuffles) are written once here, over one of two
//! bit generators:
//!
//! - [`SplitMix64`] (the default, `Rng`): tiny and fast; seeds the splits, the statistics, the
//!   camera fits and the trainers;
//! - [`Pcg32`] (`Rng<Pcg32>`): PCG-XSH-RR 64/32 on a chosen stream, with
//!   [`Rng::derive`] for generators per named purpose; the synthetic recordings use it, so
//!   adding draws in one part of a scene does not shift the numbers of another.
//!
//! ```
//! use tracekit_schema::{Pcg32, Rng};
//!
//! let mut rng = Rng::new(7);
//! let mut order = [0, 1, 2, 3];
//! rng.shuffle(&mut order);
//! assert!(rng.below(10) < 10);
//!
//! let scene = Rng::<Pcg32>::pcg32(7, 0);
//! let mut lights = scene.derive(40);
//! assert!((0.0..1.0).contains(&lights.f64()));
//! ```

/// A source of uniformly random words for [`Rng`].
pub trait BitGenerator {
    /// Bits in one word of [`BitGenerator::next_word`] (32 or 64).
    const WORD_BITS: u32;
    /// The next word (the low [`BitGenerator::WORD_BITS`] bits are random, the rest zero).
    fn next_word(&mut self) -> u64;
}

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64 (Steele, Lea, Flood 2014): one 64-bit word per step.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl BitGenerator for SplitMix64 {
    const WORD_BITS: u32 = 64;
    fn next_word(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN);
        mix(self.state)
    }
}

/// PCG-XSH-RR 64/32 (O'Neill 2014): one 32-bit word per step, on one of 2^63 streams.
#[derive(Debug, Clone)]
pub struct Pcg32 {
    state: u64,
    inc: u64,
}

const PCG_MULTIPLIER: u64 = 6_364_136_223_846_793_005;

impl BitGenerator for Pcg32 {
    const WORD_BITS: u32 = 32;
    fn next_word(&mut self) -> u64 {
        let old = self.state;
        self.state = old.wrapping_mul(PCG_MULTIPLIER).wrapping_add(self.inc);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        u64::from(xorshifted.rotate_right(rot))
    }
}

/// The SplitMix64 output function: a bijective mix of 64 bits.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seeded random number generator over a [`BitGenerator`] (SplitMix64 unless named).
#[derive(Debug, Clone)]
pub struct Rng<G = SplitMix64> {
    bits: G,
}

impl Rng<SplitMix64> {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Self::from_state(seed ^ GOLDEN)
    }

    /// A generator whose SplitMix64 state is `state` as it is (no seed mixing).
    pub fn from_state(state: u64) -> Self {
        Rng {
            bits: SplitMix64 { state },
        }
    }

    /// A generator for `seed` on stream `stream`, so independent choices made with one seed
    /// (the unseen tasks, each task's validation episodes) do not interfere.
    pub fn with_stream(seed: u64, stream: u64) -> Self {
        let mut rng = Self::from_state(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        rng.next_u64();
        rng
    }

    /// A child generator seeded from this one's next draw, for an independent stream.
    pub fn fork(&mut self) -> Self {
        Self::new(self.next_u64())
    }
}

impl Rng<Pcg32> {
    /// A PCG32 generator for `seed` on stream `stream` (independent sequences per stream).
    pub fn pcg32(seed: u64, stream: u64) -> Self {
        let mut rng = Rng {
            bits: Pcg32 {
                state: 0,
                inc: (mix(stream.wrapping_add(GOLDEN)) << 1) | 1,
            },
        };
        rng.next_u32();
        rng.bits.state = rng.bits.state.wrapping_add(mix(seed.wrapping_add(GOLDEN)));
        rng.next_u32();
        rng
    }

    /// A generator derived from this one for a named purpose `tag` (an episode, a camera),
    /// without drawing from this one: adding draws in one part does not shift another.
    pub fn derive(&self, tag: u64) -> Self {
        Self::pcg32(
            self.bits.state ^ mix(tag.wrapping_add(GOLDEN)),
            self.bits.inc ^ tag,
        )
    }

    /// The next 32-bit word.
    pub fn next_u32(&mut self) -> u32 {
        self.bits.next_word() as u32
    }
}

impl<G: BitGenerator> Rng<G> {
    /// The next 64 random bits (two words of a 32-bit generator, the first one high).
    pub fn next_u64(&mut self) -> u64 {
        if G::WORD_BITS >= 64 {
            self.bits.next_word()
        } else {
            let hi = self.bits.next_word();
            (hi << 32) | self.bits.next_word()
        }
    }

    /// Uniform in [0, 1), with 53 random bits.
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [0, 1), with 24 random bits.
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.f64() < p
    }

    /// Uniform integer in [0, n), exactly unbiased (Lemire's multiply-shift with rejection:
    /// one word per draw but for a probability below n / 2^word); 0 without a draw when n is 0.
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        let n = n as u64;
        let k = if G::WORD_BITS < 64 && n <= u64::from(u32::MAX) {
            lemire(n, 32, || self.bits.next_word())
        } else {
            lemire(n, 64, || self.next_u64())
        };
        k as usize
    }

    /// Standard normal (Box-Muller, the cosine branch).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.f64().max(1e-300);
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Fisher-Yates shuffle (from the last element down).
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }

    /// `count` distinct indices of [0, n) in random order (a partial Fisher-Yates from the
    /// front); all n when `count > n`.
    pub fn choose(&mut self, n: usize, count: usize) -> Vec<usize> {
        let mut all: Vec<usize> = (0..n).collect();
        let count = count.min(n);
        for i in 0..count {
            let j = i + self.below(n - i);
            all.swap(i, j);
        }
        all.truncate(count);
        all
    }
}

/// Lemire (2019), "Fast random integer generation in an interval", on `bits`-bit words.
fn lemire(n: u64, bits: u32, mut word: impl FnMut() -> u64) -> u64 {
    let mask = if bits >= 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    };
    let mut m = u128::from(word()) * u128::from(n);
    if ((m as u64) & mask) < n {
        // 2^bits mod n: the low products below it belong to a partial last interval.
        let threshold = (mask - n + 1) % n;
        while ((m as u64) & mask) < threshold {
            m = u128::from(word()) * u128::from(n);
        }
    }
    (m >> bits) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference SplitMix64 sequence for seed 1234567 (Vigna's splitmix64.c).
    #[test]
    fn splitmix_matches_the_reference_sequence() {
        let mut r = Rng::from_state(1_234_567);
        let got: Vec<u64> = (0..3).map(|_| r.next_u64()).collect();
        assert_eq!(
            got,
            [
                6_457_827_717_110_365_317,
                3_203_168_211_198_807_973,
                9_817_491_932_198_370_423
            ]
        );
    }

    /// The reference PCG32 sequence of pcg32-demo (seed 42, stream 54), with the
    /// canonical seeding (this type mixes seed and stream first, so seed the state directly).
    #[test]
    fn pcg32_matches_the_reference_sequence() {
        let mut r = Rng {
            bits: Pcg32 {
                state: 0,
                inc: (54 << 1) | 1,
            },
        };
        r.next_u32();
        r.bits.state = r.bits.state.wrapping_add(42);
        r.next_u32();
        let got: Vec<u32> = (0..6).map(|_| r.next_u32()).collect();
        assert_eq!(
            got,
            [
                0xa15c_02b7,
                0x7b47_f409,
                0xba1d_3330,
                0x83d2_f293,
                0xbfa4_784b,
                0xcbed_606e
            ]
        );
    }

    #[test]
    fn same_seed_same_stream_other_seed_other_stream() {
        let take = |mut r: Rng| (0..8).map(|_| r.next_u64()).collect::<Vec<_>>();
        assert_eq!(take(Rng::new(7)), take(Rng::new(7)));
        assert_ne!(take(Rng::new(7)), take(Rng::new(8)));
        assert_ne!(take(Rng::with_stream(7, 1)), take(Rng::with_stream(7, 2)));
        let take32 = |mut r: Rng<Pcg32>| (0..8).map(|_| r.next_u32()).collect::<Vec<_>>();
        assert_eq!(take32(Rng::pcg32(7, 0)), take32(Rng::pcg32(7, 0)));
        assert_ne!(take32(Rng::pcg32(7, 0)), take32(Rng::pcg32(8, 0)));
        let root = Rng::pcg32(7, 0);
        assert_ne!(take32(root.derive(1)), take32(root.derive(2)));
        assert_eq!(take32(root.derive(1)), take32(root.clone().derive(1)));
    }

    #[test]
    fn below_is_in_range_and_unbiased_where_modulo_is_not() {
        // n = 3 * 2^62 on 64-bit words: modulo maps twice as many words to 0..2^62 as to any
        // other quarter of the range, so the low half would come up 5/8 of the time.
        let n = 3usize << 62;
        let mut r = Rng::new(1);
        let draws = 30_000;
        let low = (0..draws).filter(|_| r.below(n) < n / 2).count();
        assert!((low as f64 / draws as f64 - 0.5).abs() < 0.02, "{low}");
        // Without the rejection, multiply-shift gives multiples of 3 half of the time.
        let threes = (0..draws).filter(|_| r.below(n).is_multiple_of(3)).count();
        assert!(
            (threes as f64 / draws as f64 - 1.0 / 3.0).abs() < 0.02,
            "{threes}"
        );
        let mut p = Rng::pcg32(1, 2);
        let counts = (0..3000).fold([0usize; 3], |mut c, _| {
            c[p.below(3)] += 1;
            c
        });
        assert!(counts.iter().all(|&c| c > 900), "{counts:?}");
        assert_eq!(r.below(0), 0);
        assert!((0..1000).all(|_| r.below(7) < 7 && p.below(7) < 7));
    }

    #[test]
    fn floats_and_normals_have_the_right_moments() {
        let mut r = Rng::pcg32(1, 2);
        let n = 20_000;
        let u: Vec<f64> = (0..n).map(|_| r.f64()).collect();
        let mean = u.iter().sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        assert!(u.iter().all(|&x| (0.0..1.0).contains(&x)));
        let mut s = Rng::new(3);
        assert!((0..n).all(|_| (0.0..1.0).contains(&s.f32())));
        let g: Vec<f64> = (0..n).map(|_| s.normal()).collect();
        let m = g.iter().sum::<f64>() / n as f64;
        let var = g.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64;
        assert!(m.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{m} {var}");
    }

    #[test]
    fn choose_and_shuffle_are_permutations() {
        let mut r = Rng::new(7);
        let picked = r.choose(10, 6);
        let mut sorted = picked.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 6);
        assert!(picked.iter().all(|&i| i < 10));
        assert_eq!(r.choose(3, 5).len(), 3);
        let mut items: Vec<u32> = (0..20).collect();
        r.shuffle(&mut items);
        assert_ne!(items, (0..20).collect::<Vec<_>>());
        items.sort_unstable();
        assert_eq!(items, (0..20).collect::<Vec<_>>());
    }
}
