//! The measurement behind the tensor choice (README, "Training": the tensor choice): one dense layer of the
//! policy (`[batch, 64] x [64, 64]`) as a naive loop and as matrixmultiply's SGEMM, and the
//! whole actor's forward + backward at the rollout and minibatch sizes.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use training::mlp::{Mlp, matmul, matmul_naive};
use training::rng::Rng;

fn layer(c: &mut Criterion) {
    let mut rng = Rng::new(1, 0);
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

fn actor(c: &mut Criterion) {
    let mut rng = Rng::new(2, 0);
    let od = autopilot::contract::OBS_DIM;
    let net = Mlp::new(&[od, 64, 64, 4], 0.01, &mut rng);
    for batch in [256usize, 4096] {
        let x: Vec<f32> = (0..batch * od).map(|_| rng.normal() as f32).collect();
        let d: Vec<f32> = (0..batch * 4).map(|_| rng.normal() as f32).collect();
        let mut cache = net.cache(batch);
        let mut grad = vec![0.0; net.params.len()];
        c.bench_function(&format!("actor_forward_b{batch}"), |bch| {
            bch.iter(|| {
                net.forward(black_box(&x), batch, &mut cache);
            })
        });
        c.bench_function(&format!("actor_forward_backward_b{batch}"), |bch| {
            bch.iter(|| {
                net.forward(black_box(&x), batch, &mut cache);
                net.backward(&mut cache, batch, black_box(&d), &mut grad);
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).warm_up_time(std::time::Duration::from_millis(300)).measurement_time(std::time::Duration::from_secs(1));
    targets = layer, actor
}
criterion_main!(benches);
