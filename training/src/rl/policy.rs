//! The actor-critic: a Gaussian policy (tanh MLP mean, learned state-independent log-std) over
//! the contract observation, and a value function over the critic's (possibly larger)
//! observation: MAPPO's centralised critic, decentralised actor (Yu et al. 2022, "The Surprising
//! Effectiveness of PPO in Cooperative Multi-Agent Games"; seed paper sec. 4.1).

use crate::nn::mlp::{Mlp, MlpCache};
use crate::nn::normalizer::RunningNorm;
use mission::rng::Pcg64;
use serde::{Deserialize, Serialize};

/// ln(2 pi) / 2.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// Shapes of the two networks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyShape {
    /// Actor input width (the contract's OBS_DIM).
    pub obs_dim: usize,
    /// Critic input width.
    pub critic_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Hidden layer widths (both networks).
    pub hidden: Vec<usize>,
}

/// Everything that defines a policy and its value function; what a checkpoint stores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorCritic {
    /// Shapes.
    pub shape: PolicyShape,
    /// Statistics of the actor observation (exported into the graph).
    pub obs_norm: RunningNorm,
    /// Statistics of the critic observation.
    pub critic_norm: RunningNorm,
    /// Mean action network.
    pub actor: Mlp,
    /// Log standard deviation per action component.
    pub log_std: Vec<f32>,
    /// Value network.
    pub critic: Mlp,
}

impl ActorCritic {
    /// Fresh networks. `action_bias` initialises the actor's output bias (e.g. the action that
    /// hovers, so that the untrained policy starts near hover rather than at mid-throttle).
    pub fn new(
        shape: PolicyShape,
        init_log_std: f32,
        action_bias: &[f32],
        rng: &mut Pcg64,
    ) -> Self {
        let mut a_sizes = vec![shape.obs_dim];
        a_sizes.extend(&shape.hidden);
        a_sizes.push(shape.act_dim);
        let mut c_sizes = vec![shape.critic_dim];
        c_sizes.extend(&shape.hidden);
        c_sizes.push(1);
        // Output gains 0.01 (actor) and 1 (critic) as in SB3 / Andrychowicz et al. 2021 ("What
        // matters in on-policy RL", the policy's last layer scaled down is their recommendation).
        let mut actor = Mlp::new(&a_sizes, 0.01, rng);
        let critic = Mlp::new(&c_sizes, 1.0, rng);
        // The last layer's bias is the tail of the parameter vector.
        let n = actor.params.len();
        let out = shape.act_dim;
        actor.params[n - out..].copy_from_slice(&action_bias[..out]);
        ActorCritic {
            obs_norm: RunningNorm::new(shape.obs_dim),
            critic_norm: RunningNorm::new(shape.critic_dim),
            log_std: vec![init_log_std; shape.act_dim],
            actor,
            critic,
            shape,
        }
    }

    /// The deterministic action of the deployed policy for `batch` RAW observations:
    /// `clip(mean(normalise(obs)), -1, 1)`, exactly the exported graph.
    pub fn deterministic_action(
        &self,
        obs_raw: &[f32],
        batch: usize,
        norm_buf: &mut [f32],
        cache: &mut MlpCache,
        out: &mut [f32],
    ) {
        self.obs_norm.normalize(obs_raw, batch, norm_buf);
        let mu = self.actor.forward(norm_buf, batch, cache);
        for (o, m) in out[..batch * self.shape.act_dim].iter_mut().zip(mu) {
            *o = m.clamp(-1.0, 1.0);
        }
    }

    /// Entropy of the Gaussian: sum_j (log sigma_j + ln(2 pi e) / 2).
    pub fn entropy(&self) -> f32 {
        self.log_std.iter().map(|l| l + HALF_LN_2PI + 0.5).sum()
    }
}

/// log N(a; mu, sigma) summed over components.
pub fn log_prob(a: &[f32], mu: &[f32], log_std: &[f32]) -> f32 {
    let mut s = 0.0;
    for ((x, m), l) in a.iter().zip(mu).zip(log_std) {
        let z = (x - m) * (-l).exp();
        s += -0.5 * z * z - l - HALF_LN_2PI;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_prob_matches_closed_form() {
        // 1-D standard normal at 0: -ln(2 pi)/2.
        assert!((log_prob(&[0.0], &[0.0], &[0.0]) + HALF_LN_2PI).abs() < 1e-6);
        // sigma = e, x - mu = e: -1/2 - 1 - ln(2 pi)/2.
        let e = std::f32::consts::E;
        assert!((log_prob(&[e], &[0.0], &[1.0]) - (-1.5 - HALF_LN_2PI)).abs() < 1e-5);
    }

    #[test]
    fn action_bias_sets_initial_mean() {
        let mut rng = Pcg64::new(0, 0);
        let shape = PolicyShape {
            obs_dim: 3,
            critic_dim: 5,
            act_dim: 2,
            hidden: vec![8],
        };
        let ac = ActorCritic::new(shape, -0.5, &[0.3, -0.2], &mut rng);
        let mut c = ac.actor.cache(1);
        let mut nb = [0.0; 3];
        let mut out = [0.0; 2];
        ac.deterministic_action(&[0.0; 3], 1, &mut nb, &mut c, &mut out);
        assert!((out[0] - 0.3).abs() < 1e-6 && (out[1] + 0.2).abs() < 1e-6);
    }
}
