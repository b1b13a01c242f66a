//! Criterion benchmark of the single-vehicle physics step (RK4, motor lag, ground contact) for
//! both presets and both dynamics models, and of the batched step at 256 vehicles.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use sitl::physics::{ModelKind, Preset, Quadcopter, State, step_batch};
use std::hint::black_box;

fn single_step(c: &mut Criterion) {
    for preset in ["crazyflie", "px4_quad"] {
        for kind in [ModelKind::RigidBody, ModelKind::Paper] {
            let q = Quadcopter::new(Preset::builtin(preset).unwrap(), kind);
            let h = q.preset().hover_command();
            let start = State::hovering(q.preset(), Vector3::new(0.0, 0.0, -10.0), 0.0);
            let cmd = [h * 1.01, h * 0.99, h, h * 1.005];
            c.bench_function(&format!("step/{preset}/{kind}"), |b| {
                let mut s = start;
                let mut i = 0u32;
                b.iter(|| {
                    q.step(black_box(&mut s), black_box(&cmd), 0.01);
                    i += 1;
                    if i == 200 {
                        s = start;
                        i = 0;
                    }
                })
            });
        }
    }
}

fn batch_step(c: &mut Criterion) {
    let q = Quadcopter::new(Preset::builtin("crazyflie").unwrap(), ModelKind::RigidBody);
    let h = q.preset().hover_command();
    let start: Vec<State> = (0..256)
        .map(|i| State::hovering(q.preset(), Vector3::new(i as f64, 0.0, -10.0), 0.0))
        .collect();
    let cmds = vec![[h; 4]; 256];
    c.bench_function("step_batch/crazyflie/256", |b| {
        let mut s = start.clone();
        b.iter(|| step_batch(&q, black_box(&mut s), &cmds, 0.01))
    });
}

criterion_group!(benches, single_step, batch_step);
criterion_main!(benches);
