//! Evaluation of an exported policy through ONNX Runtime (`ort`), so that what is measured is
//! the shipped `.onnx` file, not the trainer's in-memory networks.

use crate::config::{TaskKind, TrainConfig};
use crate::env::{EnvError, EpisodeEnd, GateEvent, ResetMode, VecEnv};
use autopilot::contract::ACT_DIM;
// Exported policies are loaded with the autopilot's runtime (`Policy::load`: one ONNX Runtime
// session, shapes, names and metadata checked), so what is evaluated is what flies.
pub use autopilot::runtime::{Policy, RuntimeError};

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// ONNX Runtime, or the model: missing library, a model that does not fit the policy
    /// contract, a failed run (the autopilot runtime's errors, which name what was expected).
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// The environment.
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// Evaluation figures (`name: value` lines).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EvalSummary {
    /// Episodes evaluated.
    pub episodes: usize,
    /// Fraction that completed the mission (hover: held the point at the end).
    pub success_rate: f64,
    /// Mean checkpoints passed per episode.
    pub checkpoints_per_episode: f64,
    /// Fraction that crashed.
    pub crash_rate: f64,
    /// Mean duration of the successful episodes, s (0 when none succeeded).
    pub mean_time_s: f64,
    /// Mean distance to the target at the end of the episodes that did not crash, m (hover:
    /// the position hold error; success needs it under 0.1 m).
    pub final_error_m: f64,
    /// Mean speed at the end of the episodes that did not crash, m/s.
    pub final_speed_m_s: f64,
}

impl EvalSummary {
    /// From episode records.
    pub fn from_episodes(eps: &[EpisodeEnd]) -> Self {
        let n = eps.len().max(1) as f64;
        let ok: Vec<&EpisodeEnd> = eps.iter().filter(|e| e.success).collect();
        let up: Vec<&EpisodeEnd> = eps.iter().filter(|e| !e.crash).collect();
        let mean_up = |f: &dyn Fn(&EpisodeEnd) -> f64| {
            if up.is_empty() {
                f64::NAN
            } else {
                up.iter().map(|e| f(e)).sum::<f64>() / up.len() as f64
            }
        };
        EvalSummary {
            episodes: eps.len(),
            success_rate: ok.len() as f64 / n,
            checkpoints_per_episode: eps.iter().map(|e| e.gates as f64).sum::<f64>() / n,
            crash_rate: eps.iter().filter(|e| e.crash).count() as f64 / n,
            mean_time_s: if ok.is_empty() {
                0.0
            } else {
                ok.iter().map(|e| e.time_s).sum::<f64>() / ok.len() as f64
            },
            final_error_m: mean_up(&|e| e.final_error_m),
            final_speed_m_s: mean_up(&|e| e.final_speed_m_s),
        }
    }

    /// The `name: value` lines.
    pub fn lines(&self) -> String {
        format!(
            "episodes: {}\nsuccess_rate: {:.4}\ncheckpoints_per_episode: {:.3}\ncrash_rate: {:.4}\nmean_time_s: {:.3}\nfinal_error_m: {:.3}\nfinal_speed_m_s: {:.3}\n",
            self.episodes,
            self.success_rate,
            self.checkpoints_per_episode,
            self.crash_rate,
            self.mean_time_s,
            self.final_error_m,
            self.final_speed_m_s
        )
    }
}

/// Runs `episodes` evaluation episodes of `cfg`'s task with the policy `act` (any batch policy:
/// the ONNX session, or the trainer's forward pass in tests): one agent per episode, all
/// started together, each agent's first episode counted (later ones would over-sample short,
/// failed episodes). An episode still going after tau_max x N_check + 1 s of flight (gates) or
/// the episode length (hover) counts as a failed timeout.
pub fn evaluate(
    cfg: &TrainConfig,
    episodes: usize,
    seed: u64,
    act: impl FnMut(&[f32], usize, &mut [f32]) -> Result<(), EvalError>,
) -> Result<EvalSummary, EvalError> {
    Ok(evaluate_with_events(cfg, episodes, seed, act)?.summary)
}

/// An evaluation's figures, and what each episode met at its gates.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The figures.
    pub summary: EvalSummary,
    /// Per episode (in order): the mission flown (its seed) and the gate events, in order.
    pub episodes: Vec<EpisodeEvents>,
}

/// What one evaluation episode met.
#[derive(Debug, Clone)]
pub struct EpisodeEvents {
    /// The mission's seed (gates task; the config's `mission_seed` for hover).
    pub mission_seed: u64,
    /// How it ended (a timeout at the evaluation's step limit if it was still flying).
    pub end: EpisodeEnd,
    /// Each gate crossing, crash and timeout, in order.
    pub events: Vec<GateEvent>,
}

/// [`evaluate`], keeping each episode's gate events: the passes and misses with where the
/// plane was crossed, and how it ended.
pub fn evaluate_with_events(
    cfg: &TrainConfig,
    episodes: usize,
    seed: u64,
    act: impl FnMut(&[f32], usize, &mut [f32]) -> Result<(), EvalError>,
) -> Result<Evaluation, EvalError> {
    evaluate_observed(cfg, episodes, seed, act, |_, _, _| {})
}

/// [`evaluate_with_events`], calling `observe(step, env, first)` before each step: `first[i]`
/// is `None` while agent `i` still flies its evaluated (first) episode. For callers that
/// record more than the events, e.g. `train eval --episodes-out`'s trajectories.
pub fn evaluate_observed(
    cfg: &TrainConfig,
    episodes: usize,
    seed: u64,
    mut act: impl FnMut(&[f32], usize, &mut [f32]) -> Result<(), EvalError>,
    mut observe: impl FnMut(usize, &VecEnv, &[Option<EpisodeEnd>]),
) -> Result<Evaluation, EvalError> {
    let n = episodes.max(1);
    let mut env = VecEnv::new(cfg, n, seed, ResetMode::Eval)?;
    let mut actions = vec![0.0f32; n * ACT_DIM];
    let mut first: Vec<Option<EpisodeEnd>> = vec![None; n];
    let mut events: Vec<Vec<GateEvent>> = vec![Vec::new(); n];
    let mut ended = Vec::with_capacity(n);
    let max_steps = match cfg.task.kind {
        TaskKind::Hover => (cfg.task.episode_s * cfg.task.control_rate_hz) as usize + 2,
        TaskKind::Gates => {
            ((cfg.reward.tau_max_s * cfg.reward.n_check as f64 + 1.0) * cfg.task.control_rate_hz)
                as usize
        }
    };
    let mut left = n;
    for step in 0..max_steps {
        if left == 0 {
            break;
        }
        observe(step, &env, &first);
        act(&env.obs, n, &mut actions)?;
        env.step(&actions);
        ended.clear();
        env.drain_ended_indexed(&mut ended);
        for &(i, e) in &ended {
            let ev = env.take_events(i);
            if first[i].is_none() {
                first[i] = Some(e);
                events[i] = ev;
                left -= 1;
            }
        }
    }
    // An episode still flying at the time limit counts, as a failure: dropping it would
    // leave out exactly the agents that were lost (a miss that restarts the clock lets an
    // episode outlast tau_max x N_check).
    let eps: Vec<EpisodeEnd> = first
        .iter()
        .enumerate()
        .map(|(i, e)| e.unwrap_or_else(|| env.unfinished(i)))
        .collect();
    let episodes_events = events
        .into_iter()
        .take(episodes)
        .enumerate()
        .map(|(i, ev)| EpisodeEvents {
            // Evaluation keeps each agent on its mission.
            mission_seed: env.mission_seed(i),
            end: eps[i],
            // An episode cut short keeps what it met so far.
            events: if first[i].is_some() {
                ev
            } else {
                env.take_events(i)
            },
        })
        .collect();
    Ok(Evaluation {
        summary: EvalSummary::from_episodes(&eps[..eps.len().min(episodes)]),
        episodes: episodes_events,
    })
}
