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
//! - [`BoxMuller`]: the normal transform of worlds and training (G. E. P. Box, M. E. Muller, "A
//!   note on the generation of random normal deviates", Ann. Math. Statist. 29, 1958), both
//!   values used.
//! - [`SplitMix64::ziggurat_normal`]: the sensors' normals, by the ziggurat method without
//!   `sin_cos` (J. A. Doornik, "An Improved Ziggurat Method to Generate Normal Random
//!   Samples", 2005, its ZIGNOR with 128 blocks; G. Marsaglia, W. W. Tsang, "The Ziggurat
//!   Method for Generating Random Variables", J. Stat. Software 5(8), 2000).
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

/// Blocks of the ziggurat (Doornik's ZIGNOR: 128, with the R and V below).
const ZIG_BLOCKS: usize = 128;
/// Where the tail starts: the right edge of the base block (ZIGNOR_R).
const ZIG_R: f64 = 3.442619855899;
/// The area of each block, the tail included in the base one (ZIGNOR_V).
const ZIG_V: f64 = 9.91256303526217e-3;

/// The ziggurat's tables: `x[i]`, block i's right edge (x[0] = V / f(R), wider than R so the
/// base block's rectangle has area V with the tail; x[128] = 0), and `r[i] = x[i+1] / x[i]`,
/// the part of block i under the block above (a sample there is accepted at once).
struct ZigTables {
    x: [f64; ZIG_BLOCKS + 1],
    r: [f64; ZIG_BLOCKS],
}

/// Doornik's `zigNorInit`: with f(x) = exp(-x^2 / 2), x[i] = sqrt(-2 ln(V / x[i-1] + f(x[i-1]))).
fn zig_tables() -> ZigTables {
    let mut x = [0.0; ZIG_BLOCKS + 1];
    let mut f = (-0.5 * ZIG_R * ZIG_R).exp();
    x[0] = ZIG_V / f;
    x[1] = ZIG_R;
    for i in 2..ZIG_BLOCKS {
        x[i] = (-2.0 * (ZIG_V / x[i - 1] + f).ln()).sqrt();
        f = (-0.5 * x[i] * x[i]).exp();
    }
    x[ZIG_BLOCKS] = 0.0;
    let mut r = [0.0; ZIG_BLOCKS];
    for i in 0..ZIG_BLOCKS {
        r[i] = x[i + 1] / x[i];
    }
    ZigTables { x, r }
}

static ZIG: std::sync::LazyLock<ZigTables> = std::sync::LazyLock::new(zig_tables);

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

    /// Standard normal by the ziggurat (Doornik's `DRanNormalZig`): one draw gives the sign and
    /// size (its top 53 bits, uniform in [-1, 1)) and the block (its low 7 bits); 98.8 % of
    /// samples end there, with no `ln`, `exp` or `sin_cos` (glibc's `sincos` was 10 % of a
    /// 255-vehicle sitl's time, the sensors' Box-Muller normals). The wedges and the tail
    /// (Marsaglia's method beyond R) take more draws. The sensors' stream.
    pub fn ziggurat_normal(&mut self) -> f64 {
        let z = &*ZIG;
        loop {
            let bits = self.next_u64();
            let u = 2.0 * unit_from(bits) - 1.0;
            let i = (bits & 0x7F) as usize;
            if u.abs() < z.r[i] {
                return u * z.x[i];
            }
            if i == 0 {
                // The tail beyond R: x = -ln(u1) / R, kept when -2 ln(u2) >= x^2.
                loop {
                    let x = self.unit_nonzero().ln() / ZIG_R;
                    let y = self.unit_nonzero().ln();
                    if -2.0 * y >= x * x {
                        return if u < 0.0 { x - ZIG_R } else { ZIG_R - x };
                    }
                }
            }
            // A wedge: accept under the density between the block's two edges.
            let x = u * z.x[i];
            let f0 = (-0.5 * (z.x[i] * z.x[i] - x * x)).exp();
            let f1 = (-0.5 * (z.x[i + 1] * z.x[i + 1] - x * x)).exp();
            if f1 + self.unit() * (f0 - f1) < 1.0 {
                return x;
            }
        }
    }

    /// Standard normal by Box-Muller; both uniforms from (0, 1] (worlds and tests).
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
    fn the_ziggurat_follows_the_normal_distribution() {
        // The tables close: the top block ends at 0, each block is narrower than the one below.
        let z = &*ZIG;
        assert!(z.x[ZIG_BLOCKS - 1] > 0.0 && z.x[ZIG_BLOCKS - 1] < 0.3);
        assert!(z.x.windows(2).all(|w| w[1] < w[0]));
        let n = 2_000_000;
        let mut g = SplitMix64::new(11);
        let xs: Vec<f64> = (0..n).map(|_| g.ziggurat_normal()).collect();
        let (mean, var) = moments(&xs);
        // Standard errors: 1/sqrt(n) = 7e-4 for the mean, sqrt(2/n) = 1e-3 for the variance.
        assert!(mean.abs() < 0.004, "mean {mean}");
        assert!((var - 1.0).abs() < 0.006, "var {var}");
        // The CDF at points inside the blocks, across the wedges and in the tail, against
        // Phi (Abramowitz and Stegun, table 26.1); standard error at most 3.5e-4.
        for (at, phi) in [
            (-3.0, 0.001_349_898),
            (-2.0, 0.022_750_132),
            (-1.0, 0.158_655_254),
            (-0.5, 0.308_537_539),
            (0.0, 0.5),
            (0.5, 0.691_462_461),
            (1.0, 0.841_344_746),
            (1.5, 0.933_192_799),
            (2.5, 0.993_790_335),
            (3.0, 0.998_650_102),
        ] {
            let below = xs.iter().filter(|&&x| x < at).count() as f64 / n as f64;
            assert!(
                (below - phi).abs() < 0.0018,
                "P(z < {at}) = {below}, Phi {phi}"
            );
        }
        // The tail beyond R: P(|z| > 3.4426) = 5.76e-4, about 1,150 of 2 M (sd 34).
        let tail = xs.iter().filter(|x| x.abs() > ZIG_R).count();
        assert!((1_000..1_310).contains(&tail), "{tail} beyond R");
        // Its shape: E[|z| | |z| > R] = phi(R) / (1 - Phi(R)) = 3.697 (sd about 0.25 each, so a
        // standard error of 0.008 over ~1,150).
        let beyond: Vec<f64> = xs.iter().map(|x| x.abs()).filter(|&x| x > ZIG_R).collect();
        let m = beyond.iter().sum::<f64>() / beyond.len() as f64;
        assert!((m - 3.697).abs() < 0.035, "mean beyond R {m}");
        assert!(xs.iter().all(|x| x.is_finite()));
        // Seeded.
        let mut h = SplitMix64::new(11);
        assert!(xs[..1000].iter().all(|&x| x == h.ziggurat_normal()));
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
