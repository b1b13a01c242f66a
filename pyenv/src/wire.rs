//! What a rollout worker sends the learner, as bytes (Ray moves bytes between machines without
//! pickling a Python object per number): `UAVROLL1`, the header's length (u64 little endian),
//! the header (JSON: shapes, the worker's normaliser statistics, its ended episodes, its
//! rollout time), then the rollout's f32 arrays, little endian: obs, cobs, act, logp, val, adv, ret (`RolloutPart`'s fields).

use serde::{Deserialize, Serialize};
use training::nn::normalizer::RunningNorm;
use training::rl::policy::ActorCritic;
use training::rl::ppo::RolloutPart;

const MAGIC: &[u8; 8] = b"UAVROLL1";
/// Largest header accepted, bytes.
const MAX_HEADER: u64 = 64 << 20;

/// One ended episode, as the record needs it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Sum of rewards.
    pub ret: f64,
    /// Control steps.
    pub steps: u32,
    /// Gates passed.
    pub gates: u32,
    /// Succeeded.
    pub success: bool,
    /// Crashed.
    pub crash: bool,
    /// Missed a gate (shaped rewards).
    pub missed: bool,
}

/// A worker's rollout and what came with it.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkerRollout {
    /// The rollout.
    pub part: RolloutPart,
    /// Statistics of the actor observations this rollout saw (only these).
    pub obs_norm: RunningNorm,
    /// Statistics of the critic observations this rollout saw.
    pub critic_norm: RunningNorm,
    /// Episodes that ended during the rollout.
    pub episodes: Vec<Episode>,
    /// Wall time of the rollout on the worker, s.
    pub rollout_s: f64,
}

/// A normaliser's statistics as numbers (rebuilt through the checked
/// `RunningNorm::from_moments`, never deserialised into the struct directly).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Mean per component.
    pub mean: Vec<f64>,
    /// Variance per component.
    pub var: Vec<f64>,
    /// Samples.
    pub count: f64,
}

impl Moments {
    /// The statistics of `n`.
    pub fn of(n: &RunningNorm) -> Self {
        let (m, v) = n.moments();
        Moments {
            mean: m.to_vec(),
            var: v.to_vec(),
            count: n.count(),
        }
    }

    /// Back to a normaliser of width `dim`; `what` names it in the error.
    pub fn to_norm(&self, dim: usize, what: &str) -> Result<RunningNorm, String> {
        if self.mean.len() != dim {
            return Err(format!(
                "{what}: {} components, expected {dim}",
                self.mean.len()
            ));
        }
        RunningNorm::from_moments(self.mean.clone(), self.var.clone(), self.count).ok_or_else(
            || format!("{what}: expected finite means, variances >= 0 and a count >= 0"),
        )
    }
}

#[derive(Serialize, Deserialize)]
struct Header {
    n_steps: usize,
    n_envs: usize,
    lens: [usize; 7],
    obs_norm: Moments,
    critic_norm: Moments,
    episodes: Vec<Episode>,
    rollout_s: f64,
}

fn arrays(p: &RolloutPart) -> [&Vec<f32>; 7] {
    [&p.obs, &p.cobs, &p.act, &p.logp, &p.val, &p.adv, &p.ret]
}

impl WorkerRollout {
    /// The bytes.
    pub fn encode(&self) -> Vec<u8> {
        let a = arrays(&self.part);
        let header = Header {
            n_steps: self.part.n_steps,
            n_envs: self.part.n_envs,
            lens: a.map(|v| v.len()),
            obs_norm: Moments::of(&self.obs_norm),
            critic_norm: Moments::of(&self.critic_norm),
            episodes: self.episodes.clone(),
            rollout_s: self.rollout_s,
        };
        // A derived Serialize of plain numbers, vectors and a map cannot fail.
        let h = serde_json::to_vec(&header).unwrap_or_default();
        let floats: usize = a.iter().map(|v| v.len()).sum();
        let mut out = Vec::with_capacity(16 + h.len() + 4 * floats);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(h.len() as u64).to_le_bytes());
        out.extend_from_slice(&h);
        for v in a {
            for x in v {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    /// Reads [`WorkerRollout::encode`]'s bytes for networks of widths `obs_dim` and
    /// `critic_dim`; an error says what is wrong where.
    pub fn decode(b: &[u8], obs_dim: usize, critic_dim: usize) -> Result<Self, String> {
        if b.len() < 16 || &b[..8] != MAGIC {
            return Err("rollout: not a worker rollout (no UAVROLL1 header)".into());
        }
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&b[8..16]);
        let hl = u64::from_le_bytes(len8);
        if hl > MAX_HEADER || 16 + hl as usize > b.len() {
            return Err(format!(
                "rollout: header of {hl} bytes, {} available",
                b.len() - 16
            ));
        }
        let hl = hl as usize;
        let h: Header =
            serde_json::from_slice(&b[16..16 + hl]).map_err(|e| format!("rollout: header: {e}"))?;
        let total = h
            .lens
            .iter()
            .try_fold(0usize, |a, &x| a.checked_add(x))
            .and_then(|t| t.checked_mul(4))
            .ok_or("rollout: array lengths overflow")?;
        let body = &b[16 + hl..];
        if body.len() != total {
            return Err(format!(
                "rollout: {} bytes of arrays, the header says {total}",
                body.len()
            ));
        }
        let mut at = 0;
        let mut take = |n: usize| -> Vec<f32> {
            let v = body[at..at + 4 * n]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            at += 4 * n;
            v
        };
        let l = h.lens;
        let part = RolloutPart {
            n_steps: h.n_steps,
            n_envs: h.n_envs,
            obs: take(l[0]),
            cobs: take(l[1]),
            act: take(l[2]),
            logp: take(l[3]),
            val: take(l[4]),
            adv: take(l[5]),
            ret: take(l[6]),
        };
        if !h.rollout_s.is_finite() || h.rollout_s < 0.0 {
            return Err(format!("rollout: rollout_s {} is not a time", h.rollout_s));
        }
        Ok(WorkerRollout {
            part,
            obs_norm: h.obs_norm.to_norm(obs_dim, "rollout: obs_norm")?,
            critic_norm: h.critic_norm.to_norm(critic_dim, "rollout: critic_norm")?,
            episodes: h.episodes,
            rollout_s: h.rollout_s,
        })
    }
}

/// The networks the learner broadcasts to its workers each iteration (JSON): the actor's and
/// the critic's parameters, the log-std and both normalisers' statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    /// Actor parameters (`training::nn::mlp::Mlp::params`).
    pub actor: Vec<f32>,
    /// Log standard deviation per action component.
    pub log_std: Vec<f32>,
    /// Critic parameters.
    pub critic: Vec<f32>,
    /// Actor observation statistics.
    pub obs_norm: Moments,
    /// Critic observation statistics.
    pub critic_norm: Moments,
}

impl Weights {
    /// The weights of `ac`.
    pub fn of(ac: &ActorCritic) -> Self {
        Weights {
            actor: ac.actor.params.clone(),
            log_std: ac.log_std.clone(),
            critic: ac.critic.params.clone(),
            obs_norm: Moments::of(&ac.obs_norm),
            critic_norm: Moments::of(&ac.critic_norm),
        }
    }

    /// Writes them into `ac`, whose networks must have the same sizes (else nothing changes).
    pub fn apply(&self, ac: &mut ActorCritic) -> Result<(), String> {
        let lens = [
            ("actor", self.actor.len(), ac.actor.params.len()),
            ("log_std", self.log_std.len(), ac.log_std.len()),
            ("critic", self.critic.len(), ac.critic.params.len()),
        ];
        for (name, got, want) in lens {
            if got != want {
                return Err(format!("weights: {name} has {got} values, expected {want}"));
            }
        }
        let on = self
            .obs_norm
            .to_norm(ac.shape.obs_dim, "weights: obs_norm")?;
        let cn = self
            .critic_norm
            .to_norm(ac.shape.critic_dim, "weights: critic_norm")?;
        ac.actor.params.copy_from_slice(&self.actor);
        ac.log_std.copy_from_slice(&self.log_std);
        ac.critic.params.copy_from_slice(&self.critic);
        ac.obs_norm = on;
        ac.critic_norm = cn;
        Ok(())
    }
}
