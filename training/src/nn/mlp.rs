//! A multilayer perceptron over f32 slices: tanh hidden layers, linear output, batched forward
//! and backward passes on the kernels of [`crate::nn::gemm`] (AVX-512F, or AVX2 + FMA, written for
//! these shapes; `matrixmultiply`'s SGEMM on other CPUs).
//!
//! Why hand-written: the networks are 2 x 64 wide; at this size a tensor library's dispatch and
//! allocation dominate, and candle/burn are heavy to build on 2 cores. The figures that decided it
//! are in the README ("Training", `cargo bench -p training --bench mlp`).
//!
//! Layout: layer `l` has weights `W_l` of shape `[in, out]` row-major and bias `b_l` `[out]`, all
//! in one flat parameter vector (so Adam, gradient clipping and checkpoints see one slice).
//! Forward: `Z_l = A_{l-1} W_l + b_l`, `A_l = tanh(Z_l)` for hidden layers, `A_L = Z_L`.

use crate::nn::gemm::{Path, gemm, gemm_nt, sgemm};
use mission::rng::Pcg64;
use serde::{Deserialize, Serialize};

/// Clamp of [`tanh_fast`]: beyond it the rational form is 1 to within f32 rounding (Eigen).
const TANH_CLAMP: f32 = 7.905_311;

/// `tanh` as a rational function, `x P(x^2) / Q(x^2)` with P of degree 6 and Q of degree 3
/// (odd numerator degree 13, even denominator degree 6), clamped at +-7.905 where it reaches 1.
/// The form and its coefficients are Eigen's `generic_fast_tanh_float` (Eigen 3.4,
/// `Eigen/src/Core/MathFunctionsImpl.h`); its error against libm is under 3e-7 (test below),
/// far below the 1e-5 to which the export test holds ONNX Runtime's `Tanh` to this forward pass. Branch-free, so the compiler vectorises a loop over it: libm's
/// `tanhf` (via `expm1f`) took three quarters of the training time. Plain multiply-adds, not
/// `mul_add`: without a target FMA that is a libm call.
#[inline(always)]
pub fn tanh_fast(x: f32) -> f32 {
    // Eigen's coefficients rounded to the nearest f32 (the same values the longer decimals
    // denote in f32).
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_5e-4;
    const A5: f32 = 1.485_722_35e-5;
    const A7: f32 = 5.122_297_3e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_4e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_7e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = x.clamp(-TANH_CLAMP, TANH_CLAMP);
    let x2 = x * x;
    let p = A13 * x2 + A11;
    let p = x2 * p + A9;
    let p = x2 * p + A7;
    let p = x2 * p + A5;
    let p = x2 * p + A3;
    let p = x2 * p + A1;
    let p = x * p;
    let q = B6 * x2 + B4;
    let q = x2 * q + B2;
    let q = x2 * q + B0;
    p / q
}

/// `z_r <- z_r + b` for every row `z_r` of `z` (rows as wide as `bias`), then through
/// [`tanh_fast`] when `tanh` is set: one pass over the layer's output instead of a bias copy
/// before the GEMM and a `tanh` pass after it. Compiled three times, and the AVX-512 (16 lanes)
/// or AVX2 (8 lanes) copy is taken where the CPU has it (instead of SSE2's 4). No copy
/// contracts to FMA, so all give the same bits.
fn bias_act(z: &mut [f32], bias: &[f32], tanh: bool) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            unsafe { bias_act_avx512(z, bias, tanh) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { bias_act_avx2(z, bias, tanh) };
            return;
        }
    }
    bias_act_generic(z, bias, tanh);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn bias_act_avx512(z: &mut [f32], bias: &[f32], tanh: bool) {
    bias_act_generic(z, bias, tanh);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bias_act_avx2(z: &mut [f32], bias: &[f32], tanh: bool) {
    bias_act_generic(z, bias, tanh);
}

#[inline(always)]
fn bias_act_generic(z: &mut [f32], bias: &[f32], tanh: bool) {
    for row in z.chunks_exact_mut(bias.len()) {
        if tanh {
            for (v, b) in row.iter_mut().zip(bias) {
                *v = tanh_fast(*v + b);
            }
        } else {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    }
}

/// The naive triple loop, kept for the benchmark that chose SGEMM and as the test oracle.
pub fn matmul_naive(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    for i in 0..m {
        let row = &mut c[i * n..(i + 1) * n];
        row.fill(0.0);
        for p in 0..k {
            let aip = a[i * k + p];
            let brow = &b[p * n..(p + 1) * n];
            for (cj, bj) in row.iter_mut().zip(brow) {
                *cj += aip * bj;
            }
        }
    }
}

/// Row-major `C = A B` through SGEMM (public for the benchmark).
pub fn matmul(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    sgemm(m, k, n, a, (k, 1), b, (n, 1), 0.0, c);
}

/// Where one layer's weights and biases sit in the flat parameter vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
struct LayerAt {
    fan_in: usize,
    fan_out: usize,
    w: usize,
    b: usize,
}

/// The network: layer sizes and one flat parameter vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    sizes: Vec<usize>,
    layers: Vec<LayerAt>,
    /// All weights and biases, layer after layer (`W_0, b_0, W_1, b_1, ...`).
    pub params: Vec<f32>,
}

/// Per-batch scratch for forward and backward: allocated once for a maximum batch, reused.
#[derive(Debug, Clone)]
pub struct MlpCache {
    batch_cap: usize,
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer `l` (after tanh if hidden).
    acts: Vec<Vec<f32>>,
    /// Gradient with respect to a layer's pre-activation, two ping-pong buffers.
    delta: [Vec<f32>; 2],
    /// A layer's weights transposed (`[out, in]`), and its weight gradient transposed: scratch
    /// as large as the largest layer.
    wt: Vec<f32>,
    gt: Vec<f32>,
}

impl Mlp {
    /// A network with layer sizes `[in, hidden.., out]`, initialised orthogonally as in
    /// Stable-Baselines3's PPO (gain sqrt(2) on hidden layers, `out_gain` on the last layer, zero
    /// biases; Saxe et al. 2014 "Exact solutions to the nonlinear dynamics of learning").
    pub fn new(sizes: &[usize], out_gain: f32, rng: &mut Pcg64) -> Self {
        assert!(
            sizes.len() >= 2 && sizes.iter().all(|&s| s > 0),
            "bad sizes {sizes:?}"
        );
        let mut layers = Vec::new();
        let mut at = 0;
        for w in sizes.windows(2) {
            let (fan_in, fan_out) = (w[0], w[1]);
            layers.push(LayerAt {
                fan_in,
                fan_out,
                w: at,
                b: at + fan_in * fan_out,
            });
            at += fan_in * fan_out + fan_out;
        }
        let mut params = vec![0.0; at];
        let last = layers.len() - 1;
        for (i, l) in layers.iter().enumerate() {
            let gain = if i == last {
                out_gain
            } else {
                std::f32::consts::SQRT_2
            };
            let q = orthogonal(l.fan_in, l.fan_out, rng);
            for (p, v) in params[l.w..l.b].iter_mut().zip(q) {
                *p = gain * v;
            }
        }
        Mlp {
            sizes: sizes.to_vec(),
            layers,
            params,
        }
    }

    /// The same network with `extra` inputs put before the present ones, their weights zero:
    /// its outputs do not change (the new inputs are ignored until training moves their
    /// weights). `W_0` is `[in, out]` row-major and first in `params`, so the new rows are
    /// zeros prepended to the parameter vector.
    pub fn widen_input_front(&mut self, extra: usize) {
        let fan_out = self.sizes[1];
        let mut sizes = self.sizes.clone();
        sizes[0] += extra;
        let mut at = 0;
        for (l, w) in self.layers.iter_mut().zip(sizes.windows(2)) {
            *l = LayerAt {
                fan_in: w[0],
                fan_out: w[1],
                w: at,
                b: at + w[0] * w[1],
            };
            at += w[0] * w[1] + w[1];
        }
        let mut params = vec![0.0; extra * fan_out];
        params.extend_from_slice(&self.params);
        debug_assert_eq!(params.len(), at);
        self.params = params;
        self.sizes = sizes;
    }

    /// Layer sizes `[in, hidden.., out]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        *self.sizes.last().unwrap_or(&0)
    }

    /// Floating-point operations of one row through [`Mlp::forward`] and [`Mlp::backward`]:
    /// a multiply and an add per weight in the forward product, in the weight gradient, and in
    /// the input gradient of every layer but the first (which `backward` does not form). The
    /// bias adds and the activations are not counted: this is the products' work, the part the
    /// dense kernels run (`train bench` divides it by the update's time).
    pub fn train_flops_per_row(&self) -> u64 {
        let product = |l: &LayerAt| 2 * (l.fan_in * l.fan_out) as u64;
        let all: u64 = self.layers.iter().map(product).sum();
        let first = self.layers.first().map_or(0, product);
        2 * all + (all - first)
    }

    /// Number of layers (weight matrices).
    pub fn num_layers(&self) -> usize {
        self.layers.len()
    }

    /// Layer `l`'s weights (`[in, out]` row-major) and bias.
    pub fn layer(&self, l: usize) -> (&[f32], &[f32]) {
        let at = self.layers[l];
        (
            &self.params[at.w..at.b],
            &self.params[at.b..at.b + at.fan_out],
        )
    }

    /// A cache for batches of up to `batch_cap` rows.
    pub fn cache(&self, batch_cap: usize) -> MlpCache {
        let widest = *self.sizes.iter().max().unwrap_or(&1);
        let largest = self
            .layers
            .iter()
            .map(|l| l.fan_in * l.fan_out)
            .max()
            .unwrap_or(0);
        MlpCache {
            batch_cap,
            acts: self
                .sizes
                .iter()
                .map(|&s| vec![0.0; s * batch_cap])
                .collect(),
            delta: [vec![0.0; widest * batch_cap], vec![0.0; widest * batch_cap]],
            wt: vec![0.0; largest],
            gt: vec![0.0; largest],
        }
    }

    /// Forward pass over `batch` rows of `x` (`[batch, in]` row-major); returns the output
    /// `[batch, out]`, which stays in the cache for [`Mlp::backward`]. No allocation.
    pub fn forward<'c>(&self, x: &[f32], batch: usize, cache: &'c mut MlpCache) -> &'c [f32] {
        self.forward_on(Path::detect(), x, batch, cache)
    }

    /// [`Mlp::forward`] on the given path (tests compare the paths).
    pub fn forward_on<'c>(
        &self,
        path: Path,
        x: &[f32],
        batch: usize,
        cache: &'c mut MlpCache,
    ) -> &'c [f32] {
        assert!(
            batch <= cache.batch_cap,
            "batch {batch} > cache {}",
            cache.batch_cap
        );
        let d_in = self.sizes[0];
        cache.acts[0][..batch * d_in].copy_from_slice(&x[..batch * d_in]);
        let last = self.layers.len() - 1;
        for (l, at) in self.layers.iter().enumerate() {
            let (prev, rest) = cache.acts.split_at_mut(l + 1);
            let a_in = &prev[l][..batch * at.fan_in];
            let z = &mut rest[0][..batch * at.fan_out];
            let bias = &self.params[at.b..at.b + at.fan_out];
            let w = &self.params[at.w..at.b];
            if at.fan_out.is_multiple_of(8) {
                gemm(
                    path,
                    batch,
                    at.fan_in,
                    at.fan_out,
                    a_in,
                    (at.fan_in, 1),
                    w,
                    false,
                    z,
                );
            } else {
                // Narrow outputs (the action means, the value): dot products of A's rows with
                // W's columns, i.e. the rows of W^T.
                let wt = &mut cache.wt[..at.fan_in * at.fan_out];
                transpose(at.fan_in, at.fan_out, w, wt);
                gemm_nt(path, batch, at.fan_in, at.fan_out, a_in, wt, z);
            }
            bias_act(z, bias, l != last);
        }
        &cache.acts[self.layers.len()][..batch * self.output_dim()]
    }

    /// Backward pass for the batch of the last [`Mlp::forward`] with this cache: `d_out` is the
    /// loss gradient with respect to the output (`[batch, out]`); the parameter gradient is
    /// ADDED to `grad` (same layout as `params`). No allocation.
    pub fn backward(&self, cache: &mut MlpCache, batch: usize, d_out: &[f32], grad: &mut [f32]) {
        self.backward_on(Path::detect(), cache, batch, d_out, grad);
    }

    /// [`Mlp::backward`] on the given path (tests compare the paths).
    pub fn backward_on(
        &self,
        path: Path,
        cache: &mut MlpCache,
        batch: usize,
        d_out: &[f32],
        grad: &mut [f32],
    ) {
        assert_eq!(grad.len(), self.params.len());
        let out = self.output_dim();
        let MlpCache {
            acts,
            delta,
            wt,
            gt,
            ..
        } = cache;
        let [d_cur, d_prev] = delta;
        d_cur[..batch * out].copy_from_slice(&d_out[..batch * out]);
        for l in (0..self.layers.len()).rev() {
            let at = self.layers[l];
            let dz = &d_cur[..batch * at.fan_out];
            let a_in = &acts[l][..batch * at.fan_in];
            let gw = &mut grad[at.w..at.b];
            if at.fan_out.is_multiple_of(8) || !at.fan_in.is_multiple_of(8) {
                // dW += A_in^T dZ: A_in^T is [in, batch] = A_in with swapped strides.
                gemm(
                    path,
                    at.fan_in,
                    batch,
                    at.fan_out,
                    a_in,
                    (1, at.fan_in),
                    dz,
                    true,
                    gw,
                );
            } else {
                // A narrow output: dW^T = dZ^T A_in ([out, in], as wide as the layer's input),
                // then added transposed.
                let g = &mut gt[..at.fan_out * at.fan_in];
                gemm(
                    path,
                    at.fan_out,
                    batch,
                    at.fan_in,
                    dz,
                    (1, at.fan_out),
                    a_in,
                    false,
                    g,
                );
                for (p, row) in gw.chunks_exact_mut(at.fan_out).enumerate() {
                    for (j, x) in row.iter_mut().enumerate() {
                        *x += g[j * at.fan_in + p];
                    }
                }
            }
            bias_grad(dz, &mut grad[at.b..at.b + at.fan_out]);
            if l == 0 {
                break;
            }
            // dA_in = dZ W^T (W^T: [out, in], transposed into scratch), then through tanh:
            // d tanh(z) / dz = 1 - tanh(z)^2, and A_in holds tanh(z) of the layer below.
            let w = &self.params[at.w..at.b];
            let w_t = &mut wt[..at.fan_in * at.fan_out];
            transpose(at.fan_in, at.fan_out, w, w_t);
            let da = &mut d_prev[..batch * at.fan_in];
            gemm(
                path,
                batch,
                at.fan_out,
                at.fan_in,
                dz,
                (at.fan_out, 1),
                w_t,
                false,
                da,
            );
            tanh_grad(da, a_in);
            std::mem::swap(d_cur, d_prev);
        }
    }
}

/// `dst (cols x rows) = src^T` for `src` `rows x cols`, both row-major.
fn transpose(rows: usize, cols: usize, src: &[f32], dst: &mut [f32]) {
    assert!(src.len() >= rows * cols && dst.len() >= rows * cols);
    for (i, row) in src.chunks_exact(cols).take(rows).enumerate() {
        for (j, &x) in row.iter().enumerate() {
            dst[j * rows + i] = x;
        }
    }
}

/// `gb += sum of the rows of dz` (the bias gradient), rows as wide as `gb`.
fn bias_grad(dz: &[f32], gb: &mut [f32]) {
    for row in dz.chunks_exact(gb.len()) {
        for (g, d) in gb.iter_mut().zip(row) {
            *g += d;
        }
    }
}

/// `d *= 1 - a^2` elementwise (the tanh derivative, `a` being the tanh).
fn tanh_grad(da: &mut [f32], a: &[f32]) {
    for (d, a) in da.iter_mut().zip(a) {
        *d *= 1.0 - a * a;
    }
}

/// A `rows x cols` matrix (row-major) with orthonormal rows or columns (whichever are fewer),
/// from the QR decomposition of a Gaussian matrix (sign-corrected so it is Haar distributed;
/// Mezzadri 2007, "How to generate random matrices from the classical compact groups").
fn orthogonal(rows: usize, cols: usize, rng: &mut Pcg64) -> Vec<f32> {
    let (r, c) = if rows >= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let g = nalgebra::DMatrix::<f64>::from_fn(r, c, |_, _| rng.normal());
    let qr = g.qr();
    let mut q = qr.q();
    let rr = qr.r();
    for j in 0..c {
        if rr[(j, j)] < 0.0 {
            q.column_mut(j).neg_mut();
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for i in 0..rows {
        for j in 0..cols {
            out[i * cols + j] = if rows >= cols { q[(i, j)] } else { q[(j, i)] } as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loss(net: &Mlp, x: &[f32], batch: usize, target: &[f32]) -> f64 {
        let mut c = net.cache(batch);
        let y = net.forward(x, batch, &mut c);
        y.iter()
            .zip(target)
            .map(|(a, b)| 0.5 * ((a - b) as f64).powi(2))
            .sum()
    }

    #[test]
    fn train_flops_count_the_products_of_both_passes() {
        let mut rng = Pcg64::new(1, 0);
        // The paper config's actor (33 -> 64 -> 64 -> 4) and critic (42 -> 64 -> 64 -> 1):
        // forward 2 (33*64 + 64*64 + 64*4) = 12,928, weight gradients the same, input
        // gradients of the upper two layers 2 (64*64 + 64*4) = 8,704.
        let actor = Mlp::new(&[33, 64, 64, 4], 0.01, &mut rng);
        assert_eq!(actor.train_flops_per_row(), 12_928 + 12_928 + 8_704);
        let critic = Mlp::new(&[42, 64, 64, 1], 1.0, &mut rng);
        assert_eq!(critic.train_flops_per_row(), 13_696 + 13_696 + 8_320);
        let single = Mlp::new(&[5, 3], 1.0, &mut rng);
        assert_eq!(single.train_flops_per_row(), 30 + 30, "no input gradient");
    }

    #[test]
    fn tanh_fast_matches_libm() {
        let mut worst = 0.0f32;
        let mut x = -12.0f32;
        while x < 12.0 {
            worst = worst.max((tanh_fast(x) - x.tanh()).abs());
            x += 1e-3;
        }
        assert!(worst < 3e-7, "max |error| {worst}");
        assert_eq!(tanh_fast(0.0), 0.0);
        assert_eq!(tanh_fast(f32::INFINITY), 1.0);
        assert_eq!(tanh_fast(f32::NEG_INFINITY), -1.0);
        assert!(tanh_fast(f32::NAN).is_nan());
        assert!(tanh_fast(1e-30) == 1e-30 || (tanh_fast(1e-30) - 1e-30).abs() < 1e-36);
    }

    #[test]
    fn sgemm_matches_naive_with_transposes() {
        let mut rng = Pcg64::new(1, 0);
        let (m, k, n) = (7, 5, 3);
        let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
        let mut c1 = vec![0.0; m * n];
        let mut c2 = vec![0.0; m * n];
        matmul(m, k, n, &a, &b, &mut c1);
        matmul_naive(m, k, n, &a, &b, &mut c2);
        for (x, y) in c1.iter().zip(&c2) {
            assert!((x - y).abs() < 1e-5);
        }
    }

    #[test]
    fn orthogonal_columns() {
        let mut rng = Pcg64::new(2, 0);
        for (r, c) in [(10, 4), (4, 10), (6, 6)] {
            let q = orthogonal(r, c, &mut rng);
            // Q^T Q = I (cols <= rows) or Q Q^T = I (rows < cols).
            let k = r.min(c);
            for i in 0..k {
                for j in 0..k {
                    let dot: f32 = if r >= c {
                        (0..r).map(|t| q[t * c + i] * q[t * c + j]).sum()
                    } else {
                        (0..c).map(|t| q[i * c + t] * q[j * c + t]).sum()
                    };
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-5, "{r}x{c} ({i},{j}) = {dot}");
                }
            }
        }
    }

    /// The analytic gradient matches central finite differences (in f64 arithmetic of the f32
    /// network, hence the loose tolerance).
    #[test]
    fn backward_matches_finite_differences() {
        let mut rng = Pcg64::new(3, 0);
        let net = Mlp::new(&[5, 8, 6, 3], 1.0, &mut rng);
        let batch = 4;
        let x: Vec<f32> = (0..batch * 5).map(|_| rng.normal() as f32).collect();
        let t: Vec<f32> = (0..batch * 3).map(|_| rng.normal() as f32).collect();
        let mut c = net.cache(batch);
        let y = net.forward(&x, batch, &mut c).to_vec();
        let d: Vec<f32> = y.iter().zip(&t).map(|(a, b)| a - b).collect();
        let mut g = vec![0.0; net.params.len()];
        net.backward(&mut c, batch, &d, &mut g);
        let h = 1e-2f32;
        for i in (0..net.params.len()).step_by(3) {
            let mut p = net.clone();
            p.params[i] += h;
            let lp = loss(&p, &x, batch, &t);
            p.params[i] -= 2.0 * h;
            let lm = loss(&p, &x, batch, &t);
            let fd = (lp - lm) / (2.0 * h as f64);
            let err = (fd - g[i] as f64).abs();
            assert!(
                err < 2e-3 * (1.0 + fd.abs()),
                "param {i}: fd {fd} vs {}",
                g[i]
            );
        }
    }

    /// Every kernel path gives the SGEMM path's forward pass and gradient to within rounding,
    /// at the real networks' shapes (the actor's and the critic's input widths are not
    /// multiples of 8; their outputs, 4 and 1, take the narrow-output paths) and odd batches.
    #[test]
    fn kernel_paths_match_sgemm() {
        let mut rng = Pcg64::new(5, 0);
        let od = autopilot::contract::OBS_DIM;
        let cd = crate::env::vec_env::CRITIC_DIM;
        for sizes in [vec![od, 64, 64, 4], vec![cd, 64, 64, 1], vec![5, 8, 6, 3]] {
            let net = Mlp::new(&sizes, 0.5, &mut rng);
            for batch in [1usize, 7, 130] {
                let x: Vec<f32> = (0..batch * sizes[0]).map(|_| rng.normal() as f32).collect();
                let out = net.output_dim();
                let d: Vec<f32> = (0..batch * out).map(|_| rng.normal() as f32).collect();
                let run = |path: Path| {
                    let mut c = net.cache(batch);
                    let y = net.forward_on(path, &x, batch, &mut c).to_vec();
                    let mut g = vec![0.0; net.params.len()];
                    net.backward_on(path, &mut c, batch, &d, &mut g);
                    (y, g)
                };
                let (y0, g0) = run(Path::Portable);
                for path in [Path::Avx512, Path::Avx2Fma] {
                    if !path.available() {
                        continue;
                    }
                    let (y, g) = run(path);
                    for (a, b) in y.iter().zip(&y0).chain(g.iter().zip(&g0)) {
                        assert!(
                            (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                            "{path:?} {sizes:?} batch {batch}: {a} vs {b}"
                        );
                    }
                }
            }
        }
    }

    /// The vector copies of `bias_act` give the portable copy's bits.
    #[test]
    fn bias_act_copies_agree_bitwise() {
        let mut rng = Pcg64::new(6, 0);
        let bias: Vec<f32> = (0..64).map(|_| rng.normal() as f32).collect();
        let z0: Vec<f32> = (0..64 * 37).map(|_| 3.0 * rng.normal() as f32).collect();
        for tanh in [true, false] {
            let (mut a, mut b) = (z0.clone(), z0.clone());
            bias_act(&mut a, &bias, tanh);
            bias_act_generic(&mut b, &bias, tanh);
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }

    #[test]
    fn backward_accumulates() {
        let mut rng = Pcg64::new(4, 0);
        let net = Mlp::new(&[3, 4, 2], 1.0, &mut rng);
        let x = [0.1, -0.2, 0.3, 0.5, 0.0, -1.0];
        let d = [1.0, 0.5, -0.3, 0.2];
        let mut c = net.cache(2);
        net.forward(&x, 2, &mut c);
        let mut g1 = vec![0.0; net.params.len()];
        net.backward(&mut c, 2, &d, &mut g1);
        let mut g2 = g1.clone();
        net.forward(&x, 2, &mut c);
        net.backward(&mut c, 2, &d, &mut g2);
        for (a, b) in g1.iter().zip(&g2) {
            assert!((2.0 * a - b).abs() < 1e-6);
        }
    }
}
