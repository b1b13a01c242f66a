//! The exported ONNX model, run by ONNX Runtime through `ort`, computes the trainer's own
//! deterministic policy to 1e-5 on random inputs (including inputs far outside the
//! normalisation statistics, so the folded clip is exercised), and carries the contract
//! metadata the runtime checks.

use autopilot::contract::{ACT_DIM, ModelMetadata, OBS_DIM};
use mission::rng::Pcg64;
use training::env::eval::Policy;
use training::export::write_policy;
use training::rl::policy::{ActorCritic, PolicyShape};

#[test]
fn ort_matches_trainer_forward_to_1e_5() {
    let mut rng = Pcg64::new(42, 0);
    let shape = PolicyShape {
        obs_dim: OBS_DIM,
        critic_dim: OBS_DIM + 9,
        act_dim: ACT_DIM,
        hidden: vec![64, 64],
    };
    let mut ac = ActorCritic::new(shape, -1.0, &[0.45; ACT_DIM], &mut rng);
    // Trained-looking statistics and weights: a non-trivial mean/std and a larger last layer.
    let batch: Vec<f32> = (0..512 * OBS_DIM)
        .map(|i| ((i % OBS_DIM) as f32 - 10.0) * 0.3 + rng.normal() as f32 * (1.0 + (i % 5) as f32))
        .collect();
    ac.obs_norm.update(&batch, 512);
    for p in ac.actor.params.iter_mut() {
        *p *= 2.0;
    }
    let dir = std::env::temp_dir().join(format!("training-ort-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("p.onnx");
    let meta = ModelMetadata::new("px4_quad", 100.0, 150.0, 1000.0);
    write_policy(&path, &ac, &meta, OBS_DIM, ACT_DIM).unwrap();

    let mut policy = Policy::load(&path).expect("ONNX Runtime (run `make venv`)");
    assert_eq!(policy.metadata().preset, "px4_quad");
    assert_eq!(policy.metadata().control_rate_hz, 100.0);

    for &n in &[1usize, 7, 256] {
        let obs: Vec<f32> = (0..n * OBS_DIM)
            .map(|_| (rng.normal() * 4.0) as f32)
            .collect();
        let mut got = vec![0.0f32; n * ACT_DIM];
        policy.run_batch(&obs, n, &mut got).unwrap();
        let mut want = vec![0.0f32; n * ACT_DIM];
        let mut nb = vec![0.0f32; n * OBS_DIM];
        let mut cache = ac.actor.cache(n);
        ac.deterministic_action(&obs, n, &mut nb, &mut cache, &mut want);
        let worst = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-5, "batch {n}: max |ort - trainer| = {worst}");
        let interior = want.iter().filter(|x| x.abs() < 0.999).count();
        assert!(
            interior > want.len() / 4,
            "most outputs saturated: weak test"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
