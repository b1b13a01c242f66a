//! Adam (Kingma & Ba 2015, "Adam: A Method for Stochastic Optimization", Algorithm 1), with
//! the bias correction folded into the step size as in their section 2.

use serde::{Deserialize, Serialize};

/// Adam's moment estimates for one parameter vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
    /// beta_1 = 0.9, beta_2 = 0.999 (the paper's defaults).
    beta1: f32,
    beta2: f32,
    /// epsilon = 1e-5 as in Stable-Baselines3's PPO (PyTorch default 1e-8).
    eps: f32,
}

impl Adam {
    /// Zeroed moments for `n` parameters.
    pub fn new(n: usize) -> Self {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
        }
    }

    /// The moments of `n` new parameters put before the present ones: a first moment of zero,
    /// and as second moment the mean of the first `like` present ones' (the weights the new
    /// ones stand beside), the step count kept. With a zero second moment and a step count far
    /// from 0 the bias correction is 1, and the new weights' first steps would be
    /// `lr * (1 - beta1) / sqrt(1 - beta2)`, about 3 lr, whatever their gradient: enough to
    /// throw a trained policy off its course in one update.
    pub fn pad_front(&mut self, n: usize, like: usize) {
        let like = like.min(self.v.len());
        let v0 = if like > 0 {
            self.v[..like].iter().map(|&x| f64::from(x)).sum::<f64>() / like as f64
        } else {
            0.0
        };
        let pad = |v: &mut Vec<f32>, x: f32| {
            let mut w = vec![x; n];
            w.extend_from_slice(v);
            *v = w;
        };
        pad(&mut self.m, 0.0);
        pad(&mut self.v, v0 as f32);
    }

    /// Number of parameters this optimiser was made for.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether it holds no parameters.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// One descent step on `params` with gradient `grad`, learning rate `lr`.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f32) {
        assert_eq!(params.len(), self.m.len());
        assert_eq!(grad.len(), self.m.len());
        self.t += 1;
        let t = self.t as i32;
        let (b1, b2) = (self.beta1, self.beta2);
        // alpha_t = alpha * sqrt(1 - beta2^t) / (1 - beta1^t)  (Kingma & Ba, section 2).
        let step = lr * (1.0 - b2.powi(t)).sqrt() / (1.0 - b1.powi(t));
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grad)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step * *m / (v.sqrt() + self.eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_a_quadratic() {
        // f(x) = sum (x_i - c_i)^2
        let c = [1.0f32, -2.0, 0.5];
        let mut x = [0.0f32; 3];
        let mut opt = Adam::new(3);
        for _ in 0..3000 {
            let g: Vec<f32> = x.iter().zip(&c).map(|(a, b)| 2.0 * (a - b)).collect();
            opt.step(&mut x, &g, 0.01);
        }
        for (a, b) in x.iter().zip(&c) {
            assert!((a - b).abs() < 1e-2, "{a} vs {b}");
        }
    }

    #[test]
    fn first_step_is_lr_in_sign_direction() {
        // With bias correction, the first step is lr * g / (|g| + eps') ~ lr * sign(g).
        let mut x = [0.0f32, 0.0];
        let mut opt = Adam::new(2);
        opt.step(&mut x, &[3.0, -0.5], 0.1);
        assert!(
            (x[0] + 0.1).abs() < 1e-4 && (x[1] - 0.1).abs() < 1e-4,
            "{x:?}"
        );
    }
}
