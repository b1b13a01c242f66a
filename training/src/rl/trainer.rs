//! The training loop: rollouts of the vectorised environment, PPO updates, the record,
//! checkpoints and the export. Sans-IO where it matters: the loop takes a clock and a progress
//! callback, so the binary draws a progress bar and tests run it with tiny budgets.

use crate::config::TrainConfig;
use crate::env::{CRITIC_DIM, EnvError, EpisodeEnd, ResetMode, VecEnv};
use crate::rl::policy::PolicyShape;
use crate::rl::ppo::{Ppo, PpoState, UpdateStats};
use crate::rl::record::Row;
use autopilot::contract::{ACT_DIM, OBS_DIM};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Why training failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The environment.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A checkpoint could not be read or written.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// When to stop.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Budget {
    /// Wall-clock seconds (rollouts and updates).
    pub time_s: Option<f64>,
    /// Environment steps (all agents together).
    pub env_steps: Option<u64>,
}

/// A checkpoint: networks, optimiser states and counters.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The configuration's name.
    pub config_name: String,
    /// Environment steps trained.
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Networks and optimisers.
    pub ppo: PpoState,
}

impl Checkpoint {
    /// Writes the checkpoint (JSON; f32 values round-trip exactly through serde_json).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let err = |message: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message,
        };
        let text = serde_json::to_string(self).map_err(|e| err(e.to_string()))?;
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, text).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }

    /// Reads a checkpoint.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let err = |message: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| err(e.to_string()))
    }
}

/// The trainer: environment, PPO, counters and the record.
pub struct Trainer {
    /// The configuration.
    pub cfg: TrainConfig,
    /// The environment.
    pub env: VecEnv,
    /// PPO.
    pub ppo: Ppo,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Updates so far.
    pub updates: u64,
    /// The record.
    pub rows: Vec<Row>,
    /// The learning rate of the last update, after the schedule (0 before the first).
    pub learning_rate: f64,
    actions: Vec<f32>,
    ended: Vec<EpisodeEnd>,
}

impl Trainer {
    /// A fresh trainer (or one resumed from `resume`).
    pub fn new(
        cfg: &TrainConfig,
        seed: u64,
        resume: Option<Checkpoint>,
    ) -> Result<Self, TrainError> {
        let n = cfg.task.n_agents;
        let env = VecEnv::new(cfg, n, seed, ResetMode::Train)?;
        let shape = PolicyShape {
            obs_dim: env.obs_dim(),
            critic_dim: CRITIC_DIM,
            act_dim: ACT_DIM,
            hidden: cfg.ppo.hidden.clone(),
        };
        // Hover-centred start: the untrained policy's mean action is the hover command, so early
        // episodes fly instead of falling (the contract's map itself stays (a + 1) / 2).
        let bias = [env.hover_action(); ACT_DIM];
        let mut ppo = Ppo::new(cfg.ppo.clone(), shape, n, &bias, seed);
        let (mut env_steps, mut updates) = (0, 0);
        if let Some(mut ck) = resume {
            // A policy of one observation resumed with a stack of them: the warm start of
            // `PpoState::widened_to_stack` (its actions unchanged at the start).
            let k = cfg.task.obs_stack;
            if ck.ppo.ac.shape.obs_dim == OBS_DIM
                && k > 1
                && let Some(w) = ck.ppo.widened_to_stack(OBS_DIM, k)
            {
                ck.ppo = w;
            }
            if ck.ppo.ac.shape != ppo.ac.shape {
                return Err(TrainError::Checkpoint {
                    path: "--resume".into(),
                    message: format!(
                        "network shape {:?} does not match the configuration's {:?}",
                        ck.ppo.ac.shape, ppo.ac.shape
                    ),
                });
            }
            ppo.set_state(ck.ppo);
            env_steps = ck.env_steps;
            updates = ck.updates;
        }
        Ok(Trainer {
            cfg: cfg.clone(),
            env,
            ppo,
            env_steps,
            updates,
            rows: Vec::new(),
            learning_rate: 0.0,
            actions: vec![0.0; n * ACT_DIM],
            ended: Vec::with_capacity(4 * n),
        })
    }

    /// The current checkpoint.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            config_name: self.cfg.name.clone(),
            env_steps: self.env_steps,
            updates: self.updates,
            ppo: self.ppo.state(),
        }
    }

    /// One rollout and one update; returns the record row. `progress` in [0, 1] drives the
    /// learning-rate schedule.
    pub fn iterate(&mut self, progress: f64, wall_s: f64) -> Row {
        let t0 = Instant::now();
        self.ended.clear();
        while !self.ppo.rollout_full() {
            self.ppo
                .act(&self.env.obs, &self.env.cobs, &mut self.actions);
            self.env.step(&self.actions);
            self.ppo.record(
                &self.env.reward,
                &self.env.done,
                &self.env.truncated,
                &self.env.final_cobs,
            );
            self.env.drain_ended(&mut self.ended);
        }
        let steps = (self.cfg.ppo.n_steps * self.env.len()) as u64;
        let t_roll = t0.elapsed().as_secs_f64();
        self.ppo.finish_rollout(&self.env.cobs);
        let lr_scale =
            1.0 - (1.0 - self.cfg.ppo.final_lr_fraction as f64) * progress.clamp(0.0, 1.0);
        let st: UpdateStats = self.ppo.update(lr_scale as f32);
        // The rate Ppo::update used, computed as it computes it (f32).
        self.learning_rate = (self.cfg.ppo.learning_rate * lr_scale as f32) as f64;
        self.env_steps += steps;
        self.updates += 1;
        let k = self.ended.len() as f64;
        let mean = |f: &dyn Fn(&EpisodeEnd) -> f64| {
            if k > 0.0 {
                self.ended.iter().map(f).sum::<f64>() / k
            } else {
                f64::NAN
            }
        };
        let row = Row {
            update: self.updates,
            env_steps: self.env_steps,
            wall_s: wall_s + t0.elapsed().as_secs_f64(),
            episodes: self.ended.len() as u64,
            mean_return: mean(&|e| e.ret),
            mean_length: mean(&|e| e.steps as f64),
            success_rate: mean(&|e| e.success as u8 as f64),
            crash_rate: mean(&|e| e.crash as u8 as f64),
            gates_per_episode: mean(&|e| e.gates as f64),
            loss: st.loss as f64,
            policy_loss: st.policy_loss as f64,
            value_loss: st.value_loss as f64,
            entropy: st.entropy as f64,
            approx_kl: st.approx_kl as f64,
            clip_fraction: st.clip_fraction as f64,
            explained_variance: st.explained_variance as f64,
            steps_per_s: steps as f64 / t0.elapsed().as_secs_f64().max(1e-9),
            rollout_s: t_roll,
            update_s: t0.elapsed().as_secs_f64() - t_roll,
            miss_rate: mean(&|e| e.missed as u8 as f64),
        };
        self.rows.push(row);
        row
    }

    /// Trains until the budget is spent or `on_row` (called after every update: progress bar,
    /// periodic checkpoints, an interrupt check) breaks.
    pub fn run(
        &mut self,
        budget: Budget,
        mut on_row: impl FnMut(&Trainer, &Row) -> std::ops::ControlFlow<()>,
    ) {
        let start = Instant::now();
        let start_steps = self.env_steps;
        loop {
            let wall = start.elapsed().as_secs_f64();
            let done_steps = self.env_steps - start_steps;
            let p_time = budget.time_s.map(|t| wall / t.max(1e-9));
            let p_steps = budget
                .env_steps
                .map(|s| done_steps as f64 / (s.max(1)) as f64);
            let progress = match (p_time, p_steps) {
                (Some(a), Some(b)) => a.max(b),
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => 1.0,
            };
            if progress >= 1.0 {
                break;
            }
            let row = self.iterate(progress, wall);
            if on_row(self, &row).is_break() {
                break;
            }
        }
    }
}

/// Mean of the last `k` rows' field over rows that had episodes.
pub fn recent(rows: &[Row], k: usize, f: impl Fn(&Row) -> f64) -> f64 {
    let xs: Vec<f64> = rows
        .iter()
        .rev()
        .filter(|r| r.episodes > 0)
        .take(k)
        .map(f)
        .collect();
    if xs.is_empty() {
        f64::NAN
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}
