//! The measurements behind the tensor choice (README, "Training"): one dense layer of the
//! policy (`[batch, 64] x [64, 64]`) as a naive loop and as matrixmultiply's SGEMM; the layer
//! products of training at their shapes on SGEMM (`_sgemm`) and on the kernels of
//! `training::nn::gemm` (`_kernel`); and the whole actor's forward + backward at the rollout and
//! minibatch-shard sizes.

use criterion::{Criterion, criterion_group, criterion_main};
use mission::rng::Pcg64;
use std::hint::black_box;
use training::nn::gemm::{Path, gemm, gemm_nt};
use training::nn::mlp::{Mlp, matmul, matmul_naive};

fn layer(c: &mut Criterion) {
    let mut rng = Pcg64::new(1, 0);
    for batch in [256usize, 4096] {
        let (k, n) = (64, 64);
        let a: Vec<f32> = (0..batch * k).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
        let mut out = vec![0.0f32; batch * n];
        c.bench_function(&format!("dense64_naive_b{batch}"), |bch| {
            bch.iter(|| matmul_naive(batch, k, n, black_box(&a), black_box(&b), &mut out))
        });
        c.bench_function(&format!("dense64_sgemm_b{batch}"), |bch| {
            bch.iter(|| matmul(batch, k, n, black_box(&a), black_box(&b), &mut out))
        });
    }
}

/// The products of one layer at the shapes training runs: the rollout's 128 rows per thread and
/// a minibatch shard's 1024 rows; inputs of the actor (OBS_DIM), the critic (CRITIC_DIM) and a
/// hidden layer (64); outputs 64 (hidden) and 4 (the action means).
fn kernels(c: &mut Criterion) {
    let mut rng = Pcg64::new(3, 0);
    let od = autopilot::contract::OBS_DIM;
    let cd = training::env::CRITIC_DIM;
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal() as f32).collect() };
    let fast = Path::detect();
    let paths = [
        ("sgemm", Path::Portable),
        ("avx2", Path::Avx2Fma),
        ("kernel", fast),
    ];
    let paths: Vec<_> = paths.into_iter().filter(|(_, p)| p.available()).collect();
    for rows in [128usize, 1024] {
        for k in [od, cd, 64] {
            // Forward Z = A W, [rows, k] x [k, 64].
            let (a, w) = (v(rows * k), v(k * 64));
            let mut z = vec![0.0f32; rows * 64];
            for &(name, p) in &paths {
                c.bench_function(&format!("fwd_{rows}x{k}x64_{name}"), |bch| {
                    bch.iter(|| gemm(p, rows, k, 64, black_box(&a), (k, 1), &w, false, &mut z))
                });
            }
        }
    }
    let rows = 1024;
    for k in [od, cd, 64] {
        // Weight gradient dW += A^T dZ, [k, rows] x [rows, 64].
        let (a, dz) = (v(rows * k), v(rows * 64));
        let mut gw = vec![0.0f32; k * 64];
        for &(name, p) in &paths {
            c.bench_function(&format!("dw_{k}x{rows}x64_{name}"), |bch| {
                bch.iter(|| gemm(p, k, rows, 64, black_box(&a), (1, k), &dz, true, &mut gw))
            });
        }
    }
    // Input gradient dA = dZ W^T, [rows, 64] x [64, 64]: SGEMM reads W with swapped strides,
    // the kernel a transposed copy (as `Mlp::backward` does).
    let (dz, w) = (v(rows * 64), v(64 * 64));
    let mut wt = vec![0.0f32; 64 * 64];
    for i in 0..64 {
        for j in 0..64 {
            wt[j * 64 + i] = w[i * 64 + j];
        }
    }
    let mut da = vec![0.0f32; rows * 64];
    c.bench_function(&format!("da_{rows}x64x64_sgemm"), |bch| {
        bch.iter(|| {
            gemm_nt(Path::Portable, rows, 64, 64, black_box(&dz), &w, &mut da);
        })
    });
    c.bench_function(&format!("da_{rows}x64x64_kernel"), |bch| {
        bch.iter(|| {
            gemm(
                fast,
                rows,
                64,
                64,
                black_box(&dz),
                (64, 1),
                &wt,
                false,
                &mut da,
            )
        })
    });
    // The actor's output layer, [rows, 64] x [64, 4]: SGEMM, and dot products with W^T's rows.
    let (a, w4) = (v(rows * 64), v(64 * 4));
    let mut w4t = vec![0.0f32; 4 * 64];
    for i in 0..64 {
        for j in 0..4 {
            w4t[j * 64 + i] = w4[i * 4 + j];
        }
    }
    let mut mu = vec![0.0f32; rows * 4];
    c.bench_function(&format!("out_{rows}x64x4_sgemm"), |bch| {
        bch.iter(|| {
            gemm(
                Path::Portable,
                rows,
                64,
                4,
                black_box(&a),
                (64, 1),
                &w4,
                false,
                &mut mu,
            )
        })
    });
    c.bench_function(&format!("out_{rows}x64x4_kernel"), |bch| {
        bch.iter(|| gemm_nt(fast, rows, 64, 4, black_box(&a), &w4t, &mut mu))
    });
}

fn actor(c: &mut Criterion) {
    let mut rng = Pcg64::new(2, 0);
    let od = autopilot::contract::OBS_DIM;
    let net = Mlp::new(&[od, 64, 64, 4], 0.01, &mut rng);
    for batch in [128usize, 1024] {
        let x: Vec<f32> = (0..batch * od).map(|_| rng.normal() as f32).collect();
        let d: Vec<f32> = (0..batch * 4).map(|_| rng.normal() as f32).collect();
        let mut cache = net.cache(batch);
        let mut grad = vec![0.0; net.params.len()];
        for (name, p) in [("sgemm", Path::Portable), ("kernel", Path::detect())] {
            c.bench_function(&format!("actor_forward_b{batch}_{name}"), |bch| {
                bch.iter(|| {
                    net.forward_on(p, black_box(&x), batch, &mut cache);
                })
            });
            c.bench_function(&format!("actor_forward_backward_b{batch}_{name}"), |bch| {
                bch.iter(|| {
                    net.forward_on(p, black_box(&x), batch, &mut cache);
                    net.backward_on(p, &mut cache, batch, black_box(&d), &mut grad);
                })
            });
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).warm_up_time(std::time::Duration::from_millis(300)).measurement_time(std::time::Duration::from_secs(1));
    targets = layer, kernels, actor
}
criterion_main!(benches);
