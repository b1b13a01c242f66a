//! `[task.domain]`: the randomised body, battery, latency, wind and estimator errors.

use super::*;

fn hover_cfg() -> TrainConfig {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/hover.toml");
    TrainConfig::from_file(&p).expect("shipped config")
}

fn robust_cfg() -> TrainConfig {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/gates_robust.toml");
    TrainConfig::from_file(&p).expect("shipped config")
}

#[test]
fn a_fixed_factor_makes_every_variant_that_body() {
    let mut cfg = hover_cfg();
    cfg.task.domain.mass = [1.2, 1.2];
    let env = VecEnv::new(&cfg, 4, 1, ResetMode::Eval).unwrap();
    let nominal = Preset::load(&cfg.task.preset).unwrap().mass_kg;
    assert_eq!(env.quads.len(), crate::config::DomainConfig::VARIANTS);
    for q in &env.quads {
        assert_eq!(q.preset().mass_kg, nominal * 1.2);
    }
}

#[test]
fn randomised_bodies_cover_the_ranges_and_keep_a_margin_to_fly() {
    let cfg = robust_cfg();
    let env = VecEnv::new(&cfg, 4, 1, ResetMode::Train).unwrap();
    let nominal = Preset::load(&cfg.task.preset).unwrap();
    let d = &cfg.task.domain;
    let masses: Vec<f64> = env
        .quads
        .iter()
        .map(|q| q.preset().mass_kg / nominal.mass_kg)
        .collect();
    let lo = masses.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = masses.iter().cloned().fold(0.0, f64::max);
    assert!(lo >= d.mass[0] && hi <= d.mass[1], "{lo} {hi}");
    assert!(lo < 0.85 && hi > 1.2, "the draws span the range: {lo} {hi}");
    for q in &env.quads {
        assert!(q.preset().hover_command() <= d.max_hover_command);
    }
}

/// Steps one hovering agent of `cfg` with `action` `n` times; returns it.
fn run(cfg: &TrainConfig, action: f32, n: usize) -> VecEnv {
    let mut env = VecEnv::new(cfg, 1, 5, ResetMode::Eval).unwrap();
    let act = [action; ACT_DIM];
    for _ in 0..n {
        env.step(&act);
    }
    env
}

#[test]
fn latency_delays_the_command_by_whole_sub_steps() {
    // hover.toml: 100 Hz, one physics step per control step (10 ms). With 20 ms of latency a
    // full-throttle command reaches the rotors two steps late: after one step the rotors still
    // spin at hover, after three they have sped up.
    let mut cfg = hover_cfg();
    cfg.task.hover_init = [0.0; 4];
    let w_after = |latency_ms: f64, steps: usize| {
        let mut c = cfg.clone();
        c.task.domain.latency_ms = [latency_ms, latency_ms];
        let env = run(&c, 1.0, steps);
        env.agents[0].state.rotor_speed_rad_s[0]
    };
    let hover = Preset::load(&cfg.task.preset)
        .unwrap()
        .hover_rotor_speed_rad_s();
    assert!(w_after(0.0, 1) > hover + 1.0, "no latency: at once");
    assert!(
        (w_after(20.0, 1) - hover).abs() < 1.0,
        "{}",
        w_after(20.0, 1)
    );
    assert!(
        (w_after(20.0, 2) - hover).abs() < 1.0,
        "{}",
        w_after(20.0, 2)
    );
    assert!(w_after(20.0, 3) > hover + 1.0);
}

#[test]
fn wind_pushes_a_hovering_vehicle_downwind() {
    let mut cfg = hover_cfg();
    cfg.task.hover_init = [0.0; 4];
    cfg.task.hover_bound_m = 100.0;
    cfg.task.domain.wind_m_s = [5.0, 5.0];
    let h = VecEnv::new(&cfg, 1, 5, ResetMode::Eval)
        .unwrap()
        .hover_action();
    let env = run(&cfg, h, 100);
    let a = &env.agents[0];
    let mean = a.domain.wind.config().mean_ned_m_s;
    assert!((mean.norm() - 5.0).abs() < 1e-9);
    let moved = a.state.pos_ned_m.xy();
    // Drag of the air moving past at 5 m/s: the vehicle drifts along the wind.
    assert!(
        moved.dot(&mean.xy()) > 0.0 && moved.norm() > 0.1,
        "{moved} vs {mean}"
    );
}

#[test]
fn a_sagging_battery_weakens_the_rotors() {
    // Full throttle for 1 s, over 6 of the Crazyflie's motor time constants (no episode end: a
    // wide bound).
    let mut base = hover_cfg();
    base.task.hover_init = [0.0; 4];
    base.task.hover_bound_m = 1000.0;
    let mut cfg = base.clone();
    cfg.task.domain.voltage = [0.9, 0.9];
    let full = run(&base, 1.0, 100).agents[0].state.rotor_speed_rad_s[0];
    let sag = run(&cfg, 1.0, 100).agents[0].state.rotor_speed_rad_s[0];
    let wmax = Preset::load(&cfg.task.preset)
        .unwrap()
        .rotor_speed_max_rad_s;
    assert!((full - wmax).abs() < 0.01 * wmax, "{full}");
    assert!((sag - 0.9 * wmax).abs() < 0.01 * wmax, "{sag}");
}

#[test]
fn estimator_errors_reach_every_slot_including_attitude() {
    let mut cfg = hover_cfg();
    cfg.task.hover_init = [0.0; 4];
    let clean = VecEnv::new(&cfg, 1, 5, ResetMode::Eval).unwrap().obs;
    cfg.task.domain.obs_noise = [0.05, 0.05, 0.02, 0.02];
    cfg.task.domain.obs_bias = [0.2, 0.05, 0.01, 0.005];
    let noisy = VecEnv::new(&cfg, 1, 5, ResetMode::Eval).unwrap().obs;
    // Position (slots of the gate vectors), velocity, rotation matrix and rates all differ.
    let layout = autopilot::contract::OBS_SLOTS;
    let differs = |prefix: &str| {
        layout
            .iter()
            .enumerate()
            .filter(|(_, n)| n.starts_with(prefix))
            .any(|(i, _)| (clean[i] - noisy[i]).abs() > 1e-6)
    };
    for p in ["rot_gb", "vel_g", "omega_b", "gate_rel_g"] {
        assert!(differs(p), "slots {p}*: {clean:?} vs {noisy:?}");
    }
}

#[test]
fn state_latency_shows_the_estimate_of_whole_periods_ago_and_the_present_action() {
    // The robust gates config (its estimator errors on): 20 ms are whole control periods.
    // Same seed, same actions: the physics and the noise are the same, only the observation is
    // late.
    let mut cfg = robust_cfg();
    cfg.task.obs_noise = [0.0; 3];
    let mut late = cfg.clone();
    late.task.domain.state_latency_ms = [20.0, 20.0];
    let delay = (20.0 * cfg.task.control_rate_hz / 1000.0).round() as usize;
    assert!(delay >= 1);
    let mut e0 = VecEnv::new(&cfg, 1, 5, ResetMode::Eval).unwrap();
    let mut e1 = VecEnv::new(&late, 1, 5, ResetMode::Eval).unwrap();
    let la = autopilot::contract::OBS_SLOTS
        .iter()
        .position(|s| *s == "last_action_0")
        .unwrap();
    let mut past = vec![e0.obs.clone()];
    let mut rng = Pcg64::new(3, 3);
    for k in 1..=40usize {
        let a: Vec<f32> = (0..ACT_DIM).map(|_| rng.range(-0.3, 0.6) as f32).collect();
        e0.step(&a);
        e1.step(&a);
        assert!(!e0.done[0], "the test flies one episode");
        past.push(e0.obs.clone());
        let then = &past[k.saturating_sub(delay)];
        assert_eq!(
            &e1.obs[..la],
            &then[..la],
            "step {k}: the estimate of {delay} periods ago"
        );
        assert_eq!(
            &e1.obs[la..],
            &e0.obs[la..],
            "step {k}: the present last action"
        );
    }
    assert_ne!(e0.obs, e1.obs);
}
