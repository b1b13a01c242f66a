//! The one module of seeded random streams of the workspace: worlds and default missions
//! (`mission`), sensor noise (`sitl`) and training (`training`) all draw from here.
//!
//! A world is a function of its kind and seed, in `mission generate`, `sitl` and `train` alike,
//! and a trained policy a function of its seed, so the generators are ours and fixed, across
//! dependency updates:
//! - [`SplitMix64`] (G. L. Steele, D. Lea, C. H. Flood, "Fast splittable pseudorandom number
//!   generators", OOPSLA 2014; constants from S. Vigna's reference `splitmix64.c`): layouts and
//!   sensor noise, where a 64-bit state is plenty.
//! - [`Pcg64`] (PCG-64, MCG variant, M. E. O'Neill, "PCG: A family of simple fast
//!   space-efficient statistically good algorithms for random number generation", 2014, through
//!   `rand_pcg`): training's streams (weights, minibatch order, episode starts).
//! - [`BoxMuller`]: the one normal transform (G. E. P. Box, M. E. Muller, "A note on the
//!   generation of random normal deviates", Ann. Math. Statist. 29, 1958), both values used.
//!
//! Each generator keeps the draws it has always made, so worlds, sensor noise and trained
//! policies are bit-identical to those of earlier versions.

use rand_core::{Rng as _, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// 53 random bits as a float in [0, 1).
fn unit_from(x: u64) -> f64 {
    (x >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The normal transform of two uniforms, keeping the second value for the next draw.
#[derive(Debug, Clone, Default)]
pub struct BoxMuller {
    spare: Option<f64>,
}

impl BoxMuller {
    /// A standard normal. `draw` gives (u1, u2), u1 in (0, 1] (so ln u1 is finite) and u2 in
    /// [0, 1]; it is called only every second sample.
    pub fn sample(&mut self, draw: impl FnOnce() -> (f64, f64)) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let (u1, u2) = draw();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// SplitMix64 with the draws worlds, missions and sensor noise make.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
    normal: BoxMuller,
}

impl SplitMix64 {
    /// A generator whose state starts at `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed,
            normal: BoxMuller::default(),
        }
    }

    /// A generator for an independent stream derived from `seed` and a `stream` label, so
    /// that e.g. the buildings and the mission of one seed do not share draws.
    pub fn derived(seed: u64, stream: u64) -> Self {
        let mut g = Self::new(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        g.next_u64();
        g
    }

    /// The next 64 bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1): the top 53 bits as the mantissa.
    pub fn unit(&mut self) -> f64 {
        unit_from(self.next_u64())
    }

    /// Uniform in (0, 1]: the top 53 bits plus one.
    pub fn unit_nonzero(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Standard normal; both uniforms from (0, 1] (the sensor noise stream).
    pub fn normal(&mut self) -> f64 {
        let mut normal = std::mem::take(&mut self.normal);
        let z = normal.sample(|| {
            let u1 = self.unit_nonzero();
            (u1, self.unit_nonzero())
        });
        self.normal = normal;
        z
    }
}

/// PCG-64 (MCG) with the draws training makes.
#[derive(Debug, Clone)]
pub struct Pcg64 {
    inner: Pcg64Mcg,
    normal: BoxMuller,
}

impl Pcg64 {
    /// A stream from a seed; `stream` separates independent uses of one user seed.
    pub fn new(seed: u64, stream: u64) -> Self {
        // SplitMix64's finaliser over (seed, stream) so neighbouring seeds give unrelated streams.
        let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        Pcg64 {
            inner: Pcg64Mcg::seed_from_u64(z),
            normal: BoxMuller::default(),
        }
    }

    /// Uniform in [0, 1), 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        unit_from(self.inner.next_u64())
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n); `n` must be non-zero (returns 0 for n = 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        // Lemire's multiply-shift; the bias for n << 2^64 is far below anything measurable here.
        ((self.inner.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Standard normal; u1 = 1 - uniform in (0, 1], u2 = uniform.
    pub fn normal(&mut self) -> f64 {
        let mut normal = std::mem::take(&mut self.normal);
        let z = normal.sample(|| {
            let u1 = 1.0 - self.uniform();
            (u1, self.uniform())
        });
        self.normal = normal;
        z
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, xs: &mut [T]) {
        for i in (1..xs.len()).rev() {
            let j = self.below(i + 1);
            xs.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_reference_sequence() {
        // First outputs of Vigna's splitmix64.c seeded with 1234567.
        let mut g = SplitMix64::new(1234567);
        assert_eq!(g.next_u64(), 6457827717110365317);
        assert_eq!(g.next_u64(), 3203168211198807973);
        assert_eq!(g.next_u64(), 9817491932198370423);
    }

    #[test]
    fn unit_is_in_range() {
        let mut g = SplitMix64::new(7);
        for _ in 0..10_000 {
            let u = g.unit();
            assert!((0.0..1.0).contains(&u));
        }
    }

    #[test]
    fn pcg_same_seed_same_stream_and_streams_differ() {
        let (mut a, mut b, mut c) = (Pcg64::new(7, 0), Pcg64::new(7, 0), Pcg64::new(7, 1));
        let xa: Vec<f64> = (0..8).map(|_| a.uniform()).collect();
        let xb: Vec<f64> = (0..8).map(|_| b.uniform()).collect();
        let xc: Vec<f64> = (0..8).map(|_| c.uniform()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
    }

    fn moments(xs: &[f64]) -> (f64, f64) {
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        (mean, var)
    }

    #[test]
    fn normals_have_unit_moments() {
        // Standard error of the mean is 1/sqrt(n) ~ 0.0022.
        let mut p = Pcg64::new(1, 2);
        let mut s = SplitMix64::new(1);
        for xs in [
            (0..200_000).map(|_| p.normal()).collect::<Vec<_>>(),
            (0..200_000).map(|_| s.normal()).collect::<Vec<_>>(),
        ] {
            let (mean, var) = moments(&xs);
            assert!(mean.abs() < 0.01, "mean {mean}");
            assert!((var - 1.0).abs() < 0.02, "var {var}");
        }
    }

    #[test]
    fn unit_nonzero_is_in_range() {
        let mut g = SplitMix64::new(9);
        for _ in 0..10_000 {
            let u = g.unit_nonzero();
            assert!(u > 0.0 && u <= 1.0);
        }
    }

    #[test]
    fn below_in_range_and_shuffle_is_permutation() {
        let mut r = Pcg64::new(3, 0);
        for n in 1..50 {
            assert!(r.below(n) < n);
        }
        let mut v: Vec<usize> = (0..100).collect();
        r.shuffle(&mut v);
        let mut s = v.clone();
        s.sort();
        assert_eq!(s, (0..100).collect::<Vec<_>>());
        assert_ne!(v, s);
    }
}
