//! Golden digests of `VecEnv` rollouts: a fixed seed, a fixed action sequence, and an FNV-1a
//! hash of everything a step writes (observations, critic observations, rewards, done and
//! truncated flags, the records of ended episodes, the evaluation's gate events). The digests
//! were computed by the environment before it was split into tasks (issue 14), so a refactor
//! that changes any bit of any rollout fails here.
//!
//! The rollouts cover both tasks, both modes, the paper's and the shaped reward, the open and
//! the urban world, parameter randomisation and observation noise; the actions swing through
//! the whole range, so agents pass gates, miss them, time out, crash and restart.

use super::*;
use crate::config::WorldKind;
use std::path::Path;

/// FNV-1a, 64 bits (Fowler, Noll, Vo; offset basis and prime from the IETF draft
/// draft-eastlake-fnv).
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }

    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= u64::from(x);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    fn f64(&mut self, x: f64) {
        self.bytes(&x.to_bits().to_le_bytes());
    }

    fn u64(&mut self, x: u64) {
        self.bytes(&x.to_le_bytes());
    }

    fn end(&mut self, e: &EpisodeEnd) {
        for x in [e.ret, e.time_s, e.final_error_m, e.final_speed_m_s] {
            self.f64(x);
        }
        for x in [e.steps, e.gates, e.start_gate] {
            self.u64(u64::from(x));
        }
        self.bytes(&[
            u8::from(e.success),
            u8::from(e.crash),
            u8::from(e.timeout),
            u8::from(e.missed),
        ]);
    }
}

fn config(name: &str) -> TrainConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    TrainConfig::from_file(&p).expect("shipped config")
}

/// How agent `i` starts: most where the environment puts them; every fourth 0.3 m before its
/// gate, flying through the middle of the frame at 5 m/s (a pass), and every fourth after that
/// the same 4.5 m to the side (a miss; in evaluation, an event outside the frame).
fn place(env: &mut VecEnv) {
    if env.cfg.task.kind != TaskKind::Gates {
        return;
    }
    for (i, a) in env.agents.iter_mut().enumerate() {
        let lateral = match i % 4 {
            1 => 0.0,
            2 => 4.5,
            _ => continue,
        };
        let g = env.courses[a.course].gates()[a.gate];
        a.state.pos_ned_m = g.center_ned_m - 0.3 * g.normal() + lateral * g.right();
        a.state.vel_ned_m_s = 5.0 * g.normal();
        a.prev_dist_m = (a.target - a.state.pos_ned_m).norm();
    }
}

/// Agent `i`'s action at step `t`: around hover, swinging at different rates per agent and
/// motor, wide (crashes) for every fourth agent and narrow (timeouts) for the others, and for
/// a few agents motors off or full for a while.
fn action(hover: f32, t: usize, i: usize, k: usize) -> f32 {
    let phase = 0.013 * (t as f64) * (1.0 + (i % 5) as f64) + 0.7 * k as f64 + 0.31 * i as f64;
    let amplitude = if i.is_multiple_of(4) { 0.45 } else { 0.03 };
    let a = f64::from(hover) + amplitude * phase.sin();
    match (i % 7, t / 60 % 4) {
        (3, 1) => -1.0,
        (5, 2) => 1.0,
        _ => a.clamp(-1.0, 1.0) as f32,
    }
}

/// How the episodes of a rollout ended, and the gates passed.
#[derive(Debug, Default)]
struct Ends {
    episodes: u32,
    success: u32,
    crash: u32,
    timeout: u32,
    missed: u32,
    gates: u32,
}

/// The digest of `steps` steps of `n` agents on `cfg`, and how its episodes ended.
fn digest(cfg: &TrainConfig, n: usize, seed: u64, mode: ResetMode, steps: usize) -> (u64, Ends) {
    let mut ends = Ends::default();
    let mut env = VecEnv::new(cfg, n, seed, mode).expect("env");
    place(&mut env);
    let mut h = Fnv::new();
    let mut acts = vec![0.0f32; n * ACT_DIM];
    let mut ended = Vec::new();
    for t in 0..steps {
        for i in 0..n {
            for k in 0..ACT_DIM {
                acts[i * ACT_DIM + k] = action(env.hover_action(), t, i, k);
            }
        }
        env.step(&acts);
        for &x in env.obs.iter().chain(&env.cobs).chain(&env.final_cobs) {
            h.f64(f64::from(x));
        }
        for &r in &env.reward {
            h.f64(f64::from(r));
        }
        for i in 0..n {
            h.bytes(&[u8::from(env.done[i]), u8::from(env.truncated[i])]);
        }
        ended.clear();
        env.drain_ended_indexed(&mut ended);
        for (i, e) in &ended {
            h.u64(*i as u64);
            h.end(e);
            ends.episodes += 1;
            ends.success += u32::from(e.success);
            ends.crash += u32::from(e.crash);
            ends.timeout += u32::from(e.timeout);
            ends.missed += u32::from(e.missed);
            ends.gates += e.gates;
            h.u64(env.mission_seed(*i));
            for ev in env.take_events(*i) {
                h.bytes(&[ev.kind as u8]);
                h.u64(u64::from(ev.gate));
                h.f64(ev.t_s);
                h.f64(ev.speed_m_s);
                let (u, v) = ev.at_m.unwrap_or((-1.0, -1.0));
                h.f64(u);
                h.f64(v);
                h.f64(ev.clearance_m.unwrap_or(-1.0));
            }
        }
    }
    for s in env.states() {
        h.f64(s.pos_ned_m.x);
        h.f64(s.pos_ned_m.y);
        h.f64(s.pos_ned_m.z);
    }
    (h.0, ends)
}

/// Randomised vehicles and noisy observations, so those draws are in the digest too.
fn noisy(mut cfg: TrainConfig) -> TrainConfig {
    cfg.task.randomize = [0.1, 0.1, 0.1];
    cfg.task.obs_noise = [0.02, 0.05, 0.01];
    cfg
}

#[test]
fn shaped_gates_in_training() {
    let mut cfg = noisy(config("gates.toml"));
    cfg.task.missions = 12;
    let (d, ends) = digest(&cfg, 24, 3, ResetMode::Train, 600);
    assert!(
        ends.gates > 0 && ends.missed > 0 && ends.timeout > 0,
        "{ends:?}"
    );
    assert_eq!(d, 0x513a_cf9b_920f_cdb3, "{ends:?}");
}

#[test]
fn urban_gates_in_training() {
    let mut cfg = config("gates_urban.toml");
    cfg.task.missions = 6;
    assert_eq!(cfg.task.world, WorldKind::Urban);
    let (d, ends) = digest(&cfg, 20, 11, ResetMode::Train, 600);
    assert!(ends.gates > 0 && ends.timeout > 0, "{ends:?}");
    assert_eq!(d, 0x72d5_9b58_fc96_a951, "{ends:?}");
}

#[test]
fn paper_gates_in_evaluation() {
    let cfg = config("paper.toml");
    let (d, ends) = digest(&cfg, 12, 5, ResetMode::Eval, 600);
    assert!(ends.gates > 0 && ends.crash > 0, "{ends:?}");
    assert_eq!(d, 0xb6cc_8517_cc2e_7b6b, "{ends:?}");
}

#[test]
fn shaped_gates_in_evaluation() {
    let cfg = config("shaped.toml");
    let (d, ends) = digest(&cfg, 12, 7, ResetMode::Eval, 600);
    assert!(
        ends.gates > 0 && ends.missed > 0 && ends.timeout > 0,
        "{ends:?}"
    );
    assert_eq!(d, 0x50b2_f74f_8d20_c66b, "{ends:?}");
}

#[test]
fn hover_in_training() {
    let cfg = noisy(config("hover.toml"));
    let (d, ends) = digest(&cfg, 16, 2, ResetMode::Train, 600);
    assert!(ends.crash > 100, "{ends:?}");
    assert_eq!(d, 0xf4c5_f3bc_c6be_1e9a, "{ends:?}");
}
