//! `train eval --episodes-out FILE.json`: each evaluation episode as the viewer replays it
//! (`viewer --replay FILE.json`): the mission's gates, the world, the trajectory at a bounded
//! rate and how it ended, so that a failed episode can be watched.
//!
//! The episode loop is `training::env::eval::evaluate_with_events`'s, run here with the
//! states sampled between steps (that function hands its closure the observations only); a
//! test holds the two to the same episodes and figures.
//!
//! Format (`format` "uav-episodes", `version` 1; frames as the mission crate's: local NED, m,
//! around `mission::PX4_SITL_HOME`; attitudes as quaternions w, x, y, z, body FRD to NED):
//!
//! ```json
//! {"format": "uav-episodes", "version": 1, "rate_hz": 25.0, "episodes": [
//!   {"index": 0, "mission_seed": 7, "outcome": "completed", "gates_passed": 11,
//!    "time_s": 31.7, "start_gate": 0,
//!    "world": { a world file: mission::WorldFile },
//!    "gates": [{"center_ned_m": [n, e, d], "yaw_rad": 0.1, "pitch_rad": 0, "width_m": 3.5,
//!               "height_m": 3}],
//!    "track": {"t": [s...], "p": [n, e, d, ...], "q": [w, x, y, z, ...], "gate": [i...]}}]}
//! ```

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::{Value, json};
use training::config::{TaskKind, TrainConfig, WorldKind};
use training::env::eval::{EvalError, EvalSummary, evaluate_observed};
use training::env::{EpisodeEnd, GateEvent, GateEventKind};

/// Default sampling rate of the trajectories, Hz (the viewer draws at its own frame rate;
/// 25 Hz is under a metre between samples at the policy's 6 m/s).
pub const DEFAULT_RATE_HZ: f64 = 25.0;
/// Most episodes written (the viewer reads at most 10,000 and 400,000 samples).
pub const MAX_EPISODES: usize = 1000;

/// One episode's samples.
#[derive(Debug, Clone, Default)]
pub struct Track {
    pub t: Vec<f64>,
    pub p: Vec<[f64; 3]>,
    pub q: Vec<[f64; 4]>,
}

/// What [`evaluate_recorded`] returns: the figures, and per episode its end, events and track.
pub struct Recorded {
    pub summary: EvalSummary,
    pub episodes: Vec<(u64, EpisodeEnd, Vec<GateEvent>, Track)>,
}

/// `evaluate_with_events` with each episode's trajectory sampled every `1 / rate_hz` s.
pub fn evaluate_recorded(
    cfg: &TrainConfig,
    episodes: usize,
    seed: u64,
    rate_hz: f64,
    act: impl FnMut(&[f32], usize, &mut [f32]) -> Result<(), EvalError>,
) -> Result<Recorded, EvalError> {
    let every = (cfg.task.control_rate_hz / rate_hz).round().max(1.0) as usize;
    let dt = 1.0 / cfg.task.control_rate_hz;
    let mut tracks: Vec<Track> = vec![Track::default(); episodes.max(1)];
    let e = evaluate_observed(cfg, episodes, seed, act, |step, env, first| {
        if step % every != 0 {
            return;
        }
        for (i, s) in env.states().enumerate() {
            if first[i].is_none() {
                let a = s.att.quaternion();
                tracks[i].t.push(step as f64 * dt);
                tracks[i]
                    .p
                    .push([s.pos_ned_m.x, s.pos_ned_m.y, s.pos_ned_m.z]);
                tracks[i].q.push([a.w, a.i, a.j, a.k]);
            }
        }
    })?;
    let out = e
        .episodes
        .into_iter()
        .zip(tracks)
        .map(|(ev, track)| (ev.mission_seed, ev.end, ev.events, track))
        .collect();
    Ok(Recorded {
        summary: e.summary,
        episodes: out,
    })
}

fn outcome(e: &EpisodeEnd) -> &'static str {
    if e.success {
        "completed"
    } else if e.crash {
        "crash"
    } else if e.missed {
        "missed"
    } else {
        "timeout"
    }
}

/// The episodes file (see the module docs).
pub fn to_json(cfg: &TrainConfig, rate_hz: f64, r: &Recorded) -> Result<Value> {
    let world_kind = match cfg.task.world {
        WorldKind::Open => mission::WorldKind::Open,
        WorldKind::Urban => mission::WorldKind::Urban,
    };
    let mut eps = Vec::with_capacity(r.episodes.len());
    for (k, (seed, end, events, track)) in r.episodes.iter().enumerate() {
        let (world, gates) = match cfg.task.kind {
            TaskKind::Gates => {
                // The course of mission `seed`, as the environment builds it
                // (`Course::for_world`): the world of that seed and its mission.
                let w = mission::World::generate(world_kind, *seed);
                let course = training::env::course::Course::for_world(
                    cfg.task.world,
                    *seed,
                    cfg.reward.n_check,
                )
                .map_err(|e| anyhow::anyhow!("mission {seed}: {e}"))?;
                let world: Value = serde_json::from_str(&mission::WorldFile::to_json(&w))?;
                (world, serde_json::to_value(course.gates())?)
            }
            TaskKind::Hover => (Value::Null, json!([])),
        };
        // The gate each sample flies at: the start gate plus the passes before it.
        let passes: Vec<f64> = events
            .iter()
            .filter(|e| e.kind == GateEventKind::Pass)
            .map(|e| e.t_s)
            .collect();
        let gate: Vec<u32> = track
            .t
            .iter()
            .map(|&t| end.start_gate + passes.iter().filter(|&&p| p <= t + 1e-9).count() as u32)
            .collect();
        let round = |x: f64, s: f64| (x * s).round() / s;
        eps.push(json!({
            "index": k,
            "mission_seed": seed,
            "outcome": outcome(end),
            "gates_passed": end.gates,
            "time_s": round(end.time_s, 1e3),
            "start_gate": end.start_gate,
            "world": world,
            "gates": gates,
            "track": {
                "t": track.t.iter().map(|&t| round(t, 1e3)).collect::<Vec<_>>(),
                "p": track.p.iter().flatten().map(|&x| round(x, 1e3)).collect::<Vec<_>>(),
                "q": track.q.iter().flatten().map(|&x| round(x, 1e4)).collect::<Vec<_>>(),
                "gate": gate,
            },
        }));
    }
    Ok(json!({
        "format": "uav-episodes",
        "version": 1,
        "rate_hz": rate_hz,
        "episodes": eps,
    }))
}

pub fn write(path: &Path, v: &Value) -> Result<()> {
    let text = serde_json::to_string(v)?;
    std::fs::write(path, text).with_context(|| format!("{}: cannot write", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use autopilot::contract::ACT_DIM;
    use training::env::eval::evaluate_with_events;

    fn cfg() -> TrainConfig {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        TrainConfig::from_file(&root.join("configs/gates.toml")).expect("shipped config")
    }

    /// A fixed, slightly tilted command: every episode ends (crash or timeout) in a few steps.
    fn act(obs: &[f32], n: usize, out: &mut [f32]) -> Result<(), EvalError> {
        for i in 0..n {
            let o = obs[i * (obs.len() / n)];
            for j in 0..ACT_DIM {
                out[i * ACT_DIM + j] = 0.3 + 0.1 * j as f32 + 0.01 * o.clamp(-1.0, 1.0);
            }
        }
        Ok(())
    }

    #[test]
    fn recording_flies_the_same_episodes_as_the_evaluation() {
        let c = cfg();
        let a = evaluate_with_events(&c, 6, 3, act).unwrap();
        let b = evaluate_recorded(&c, 6, 3, 25.0, act).unwrap();
        assert_eq!(a.summary.lines(), b.summary.lines());
        for (x, y) in a.episodes.iter().zip(&b.episodes) {
            assert_eq!(x.mission_seed, y.0);
            assert_eq!(x.events, y.2);
        }
        for (_, end, _, tr) in &b.episodes {
            assert!(!tr.t.is_empty());
            // Sampled at 25 Hz until the episode's end.
            assert!(tr.t.windows(2).all(|w| (w[1] - w[0] - 0.04).abs() < 1e-9));
            assert!(*tr.t.last().unwrap() <= end.time_s + 1e-9);
        }
        let v = to_json(&c, 25.0, &b).unwrap();
        assert_eq!(v["episodes"].as_array().unwrap().len(), 6);
        assert_eq!(v["episodes"][0]["gates"].as_array().unwrap().len(), 11);
    }
}
