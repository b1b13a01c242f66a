//! Running observation normalisation (the statistics of Stable-Baselines3's `VecNormalize`),
//! exported into the ONNX graph as `Sub`, `Div`, `Clip`, so the deployed policy sees the raw
//! contract observation.

use serde::{Deserialize, Serialize};

/// Clip of the normalised observation, as SB3's `VecNormalize(clip_obs=10)`.
pub const CLIP: f32 = 10.0;
/// Added to the variance before the square root, as SB3's `epsilon=1e-8`.
pub const EPS: f64 = 1e-8;

/// Mean and variance of every observation component, merged batch by batch (Chan, Golub and
/// LeVeque 1979, "Updating formulae and a pairwise algorithm for computing sample variances").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningNorm {
    mean: Vec<f64>,
    var: Vec<f64>,
    count: f64,
    /// Frozen statistics no longer update (evaluation, or a finished policy).
    pub frozen: bool,
    /// Scratch for a batch's moments (kept to avoid allocating per update).
    #[serde(skip)]
    scratch: Vec<f64>,
}

impl RunningNorm {
    /// Identity statistics for `dim` components (count starts at a tiny prior as in SB3).
    pub fn new(dim: usize) -> Self {
        RunningNorm {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
            frozen: false,
            scratch: vec![0.0; 2 * dim],
        }
    }

    /// The statistics of `k` stacked copies of the input (a stack of observations whose frames
    /// share one distribution): every component's mean and variance repeated `k` times.
    pub fn tiled(&self, k: usize) -> Self {
        let rep = |v: &[f64]| -> Vec<f64> { (0..k).flat_map(|_| v.iter().copied()).collect() };
        RunningNorm {
            mean: rep(&self.mean),
            var: rep(&self.var),
            count: self.count,
            frozen: self.frozen,
            scratch: vec![0.0; 2 * k * self.mean.len()],
        }
    }

    /// Width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Merges the statistics of `batch` rows of `x` (`[batch, dim]`).
    pub fn update(&mut self, x: &[f32], batch: usize) {
        if self.frozen || batch == 0 {
            return;
        }
        let d = self.dim();
        self.scratch.resize(2 * d, 0.0);
        let (bm, bv) = self.scratch.split_at_mut(d);
        bm.fill(0.0);
        bv.fill(0.0);
        for row in x[..batch * d].chunks_exact(d) {
            for (m, v) in bm.iter_mut().zip(row) {
                *m += *v as f64;
            }
        }
        let n = batch as f64;
        for m in bm.iter_mut() {
            *m /= n;
        }
        for row in x[..batch * d].chunks_exact(d) {
            for ((s, v), m) in bv.iter_mut().zip(row).zip(bm.iter()) {
                let e = *v as f64 - m;
                *s += e * e;
            }
        }
        let tot = self.count + n;
        for i in 0..d {
            let delta = bm[i] - self.mean[i];
            let m2 = self.var[i] * self.count + bv[i] + delta * delta * self.count * n / tot;
            self.mean[i] += delta * n / tot;
            self.var[i] = m2 / tot;
        }
        self.count = tot;
    }

    /// Statistics with no sample at all (count 0): what a rollout worker accumulates its own
    /// observations into, to be [`RunningNorm::merge`]d by the learner.
    pub fn empty(dim: usize) -> Self {
        RunningNorm {
            count: 0.0,
            ..RunningNorm::new(dim)
        }
    }

    /// Given moments (a policy trained elsewhere: mean and variance per component, `count`
    /// samples). `None` when the widths differ or a value is not finite or a variance is
    /// negative.
    pub fn from_moments(mean: Vec<f64>, var: Vec<f64>, count: f64) -> Option<Self> {
        let ok = mean.len() == var.len()
            && mean.iter().all(|m| m.is_finite())
            && var.iter().all(|v| v.is_finite() && *v >= 0.0)
            && count.is_finite()
            && count >= 0.0;
        ok.then(|| RunningNorm {
            scratch: vec![0.0; 2 * mean.len()],
            mean,
            var,
            count,
            frozen: false,
        })
    }

    /// Samples merged so far.
    pub fn count(&self) -> f64 {
        self.count
    }

    /// Mean and variance per component (f64, as kept).
    pub fn moments(&self) -> (&[f64], &[f64]) {
        (&self.mean, &self.var)
    }

    /// Merges another set of statistics of the same width (Chan et al.'s pairwise formula, as
    /// [`RunningNorm::update`] merges a batch): the learner of a distributed run adds each
    /// worker's [`RunningNorm::empty`]-started statistics. Returns false (and changes nothing)
    /// when the widths differ.
    pub fn merge(&mut self, other: &RunningNorm) -> bool {
        if other.dim() != self.dim() || other.var.len() != other.dim() {
            return false;
        }
        if self.frozen || other.count <= 0.0 {
            return true;
        }
        let (n, tot) = (other.count, self.count + other.count);
        for i in 0..self.dim() {
            let delta = other.mean[i] - self.mean[i];
            let m2 =
                self.var[i] * self.count + other.var[i] * n + delta * delta * self.count * n / tot;
            self.mean[i] += delta * n / tot;
            self.var[i] = m2 / tot;
        }
        self.count = tot;
        true
    }

    /// Per-component mean, as f32 (what the exported graph subtracts).
    pub fn mean_f32(&self) -> Vec<f32> {
        self.mean.iter().map(|&m| m as f32).collect()
    }

    /// Per-component standard deviation sqrt(var + eps), as f32 (what the graph divides by).
    pub fn std_f32(&self) -> Vec<f32> {
        self.var.iter().map(|&v| (v + EPS).sqrt() as f32).collect()
    }

    /// Normalises `batch` rows of `x` into `out`, in f32 exactly as the exported graph does
    /// (`clip((x - mean) / std, -10, 10)`), so the trainer's and ONNX Runtime's outputs agree.
    pub fn normalize(&self, x: &[f32], batch: usize, out: &mut [f32]) {
        let d = self.dim();
        for (ro, ri) in out[..batch * d]
            .chunks_exact_mut(d)
            .zip(x[..batch * d].chunks_exact(d))
        {
            for i in 0..d {
                let m = self.mean[i] as f32;
                let s = (self.var[i] + EPS).sqrt() as f32;
                ro[i] = ((ri[i] - m) / s).clamp(-CLIP, CLIP);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Merging batches gives the moments of the whole sample (the law Chan et al. prove).
        #[test]
        fn merged_moments_equal_whole_sample(
            xs in proptest::collection::vec(-100.0f32..100.0, 6..60),
            split in 1usize..5,
        ) {
            let d = 2;
            let rows = xs.len() / d;
            let xs = &xs[..rows * d];
            let mut rn = RunningNorm::new(d);
            rn.count = 0.0;
            let cut = (rows * split / 5).max(1).min(rows);
            rn.update(&xs[..cut * d], cut);
            rn.update(&xs[cut * d..], rows - cut);
            for i in 0..d {
                let col: Vec<f64> = xs.chunks_exact(d).map(|r| r[i] as f64).collect();
                let m = col.iter().sum::<f64>() / rows as f64;
                let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / rows as f64;
                prop_assert!((rn.mean[i] - m).abs() < 1e-6 * (1.0 + m.abs()));
                prop_assert!((rn.var[i] - v).abs() < 1e-6 * (1.0 + v));
            }
        }
    }

    #[test]
    fn normalized_has_zero_mean_unit_var_and_is_clipped() {
        let mut rn = RunningNorm::new(1);
        let xs: Vec<f32> = (0..1000).map(|i| 5.0 + (i % 10) as f32).collect();
        rn.update(&xs, 1000);
        let mut out = vec![0.0; 1000];
        rn.normalize(&xs, 1000, &mut out);
        let m: f32 = out.iter().sum::<f32>() / 1000.0;
        let v: f32 = out.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / 1000.0;
        assert!(m.abs() < 1e-3 && (v - 1.0).abs() < 1e-2, "{m} {v}");
        let mut o = [0.0];
        rn.normalize(&[1e6], 1, &mut o);
        assert_eq!(o[0], CLIP);
    }

    #[test]
    fn merging_workers_equals_one_stream() {
        let xs: Vec<f32> = (0..60).map(|i| ((i * 37) % 11) as f32 - 3.0).collect();
        let mut whole = RunningNorm::new(2);
        whole.update(&xs, 30);
        let mut merged = RunningNorm::new(2);
        let (mut a, mut b) = (RunningNorm::empty(2), RunningNorm::empty(2));
        a.update(&xs[..24], 12);
        b.update(&xs[24..], 18);
        assert!(merged.merge(&a) && merged.merge(&b));
        for i in 0..2 {
            assert!((merged.mean[i] - whole.mean[i]).abs() < 1e-9);
            assert!((merged.var[i] - whole.var[i]).abs() < 1e-9);
        }
        assert!(!merged.merge(&RunningNorm::empty(3)));
    }

    #[test]
    fn frozen_does_not_update() {
        let mut rn = RunningNorm::new(1);
        rn.frozen = true;
        rn.update(&[100.0], 1);
        assert_eq!(rn.mean_f32(), vec![0.0]);
    }
}
