//! PPO (Schulman et al. 2017, "Proximal Policy Optimization Algorithms"): rollouts of many
//! agents sharing one network (MAPPO, seed paper sec. 4), generalised advantage estimation
//! (Schulman et al. 2016, "High-Dimensional Continuous Control Using GAE", eq. 16), the clipped
//! surrogate objective (seed paper eq. 12 = Schulman et al. 2017 eq. 7), a value loss and an
//! entropy bonus (Schulman et al. 2017 eq. 9), minibatches and epochs, global gradient-norm
//! clipping and Adam. All buffers are allocated when the trainer is made; a rollout step and an
//! update do not allocate.

use crate::nn::adam::Adam;
use crate::nn::mlp::MlpCache;
use crate::rl::policy::{ActorCritic, PolicyShape, log_prob};
use mission::rng::Pcg64;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// PPO hyper-parameters (defaults: Stable-Baselines3's PPO, except where a config says).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Rollout length per agent between updates, steps.
    pub n_steps: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Samples per gradient step.
    pub minibatch_size: usize,
    /// Discount factor gamma.
    pub gamma: f32,
    /// GAE lambda.
    pub gae_lambda: f32,
    /// Clip range epsilon of eq. 12.
    pub clip_eps: f32,
    /// Adam learning rate at the start.
    pub learning_rate: f32,
    /// Learning rate at the end of the budget, as a fraction of the start (linear anneal).
    pub final_lr_fraction: f32,
    /// Entropy bonus coefficient c_2.
    pub ent_coef: f32,
    /// Value loss coefficient c_1.
    pub vf_coef: f32,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
    /// Stop an update's epochs early when the approximate KL exceeds 1.5 x this (0 = never).
    pub target_kl: f32,
    /// Hidden layer widths of actor and critic.
    pub hidden: Vec<usize>,
    /// Initial log standard deviation of the policy.
    pub init_log_std: f32,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            n_steps: 64,
            epochs: 5,
            minibatch_size: 4096,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_eps: 0.2,
            learning_rate: 3e-4,
            final_lr_fraction: 1.0,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: 0.0,
            hidden: vec![64, 64],
            init_log_std: -0.5,
        }
    }
}

/// What one update measured (means over its minibatches).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Clipped surrogate loss (negated objective of eq. 12).
    pub policy_loss: f32,
    /// Value loss, mean (V - R)^2.
    pub value_loss: f32,
    /// Policy entropy.
    pub entropy: f32,
    /// Total loss: policy + c_1 value - c_2 entropy (the paper's Figure 10).
    pub loss: f32,
    /// Approximate KL(old || new), mean of (r - 1) - ln r.
    pub approx_kl: f32,
    /// Fraction of samples whose ratio was clipped.
    pub clip_fraction: f32,
    /// Explained variance of the value function on the rollout.
    pub explained_variance: f32,
    /// Global gradient norm before clipping (mean).
    pub grad_norm: f32,
    /// Gradient steps taken.
    pub steps: u32,
}

/// The rollout storage, `[n_steps, n_envs, ...]`.
#[derive(Debug, Clone)]
struct Rollout {
    obs: Vec<f32>,
    cobs: Vec<f32>,
    act: Vec<f32>,
    logp: Vec<f32>,
    val: Vec<f32>,
    rew: Vec<f32>,
    done: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    last_val: Vec<f32>,
}

/// A finished rollout of some agents (`[n_steps, n_envs, ...]`, observations already
/// normalised with the statistics they were sampled under, advantages and returns computed by
/// [`Ppo::finish_rollout`]): what a distributed rollout worker hands the learner
/// ([`Ppo::rollout_part`], [`Ppo::load_rollouts`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RolloutPart {
    /// Steps per agent.
    pub n_steps: usize,
    /// Agents.
    pub n_envs: usize,
    /// Normalised actor observations `[n_steps, n_envs, obs_dim]`.
    pub obs: Vec<f32>,
    /// Normalised critic observations `[n_steps, n_envs, critic_dim]`.
    pub cobs: Vec<f32>,
    /// Sampled (unclipped) actions `[n_steps, n_envs, act_dim]`.
    pub act: Vec<f32>,
    /// Their log-probabilities `[n_steps, n_envs]`.
    pub logp: Vec<f32>,
    /// Values `[n_steps, n_envs]`.
    pub val: Vec<f32>,
    /// GAE advantages `[n_steps, n_envs]`.
    pub adv: Vec<f32>,
    /// Returns `[n_steps, n_envs]`.
    pub ret: Vec<f32>,
}

/// Gradient shards per minibatch. Fixed (not the thread count) so that the summation order,
/// and hence the policy, does not depend on the machine's number of cores.
pub const SHARDS: usize = 4;

/// One shard of a minibatch: its rows, network caches and partial gradients.
#[derive(Debug, Clone)]
struct Shard {
    rows: usize,
    obs: Vec<f32>,
    cobs: Vec<f32>,
    act: Vec<f32>,
    logp: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    d_mu: Vec<f32>,
    d_v: Vec<f32>,
    cache_a: MlpCache,
    cache_c: MlpCache,
    grad_a: Vec<f32>,
    grad_s: Vec<f32>,
    grad_c: Vec<f32>,
    /// (policy loss sum, value loss sum, kl sum, clipped count)
    sums: [f64; 4],
    /// The values of this shard's part of a whole rollout.
    vals: Vec<f32>,
}

impl Shard {
    fn new(ac: &ActorCritic, cap: usize, rollout: usize) -> Self {
        let s = &ac.shape;
        Shard {
            rows: 0,
            obs: vec![0.0; cap * s.obs_dim],
            cobs: vec![0.0; cap * s.critic_dim],
            act: vec![0.0; cap * s.act_dim],
            logp: vec![0.0; cap],
            adv: vec![0.0; cap],
            ret: vec![0.0; cap],
            d_mu: vec![0.0; cap * s.act_dim],
            d_v: vec![0.0; cap],
            cache_a: ac.actor.cache(cap),
            cache_c: ac.critic.cache(cap),
            grad_a: vec![0.0; ac.actor.params.len()],
            grad_s: vec![0.0; ac.log_std.len()],
            grad_c: vec![0.0; ac.critic.params.len()],
            sums: [0.0; 4],
            vals: vec![0.0; rollout.div_ceil(SHARDS)],
        }
    }

    /// Loss gradients of this shard's rows (advantages already normalised over the whole
    /// minibatch of `n` rows; gradients are of the minibatch mean, so each row weighs 1/n).
    fn gradients(&mut self, ac: &ActorCritic, cfg: &PpoConfig, n: f32) {
        let (od, cd, ad) = (ac.shape.obs_dim, ac.shape.critic_dim, ac.shape.act_dim);
        let rows = self.rows;
        self.grad_a.fill(0.0);
        self.grad_s.fill(0.0);
        self.grad_c.fill(0.0);
        self.sums = [0.0; 4];
        if rows == 0 {
            return;
        }
        let eps = cfg.clip_eps;
        let mu = ac
            .actor
            .forward(&self.obs[..rows * od], rows, &mut self.cache_a);
        let mut inv_var = [0.0f32; 16];
        for (j, l) in ac.log_std.iter().enumerate().take(16) {
            inv_var[j] = (-2.0 * l).exp();
        }
        for k in 0..rows {
            let a = &self.act[k * ad..(k + 1) * ad];
            let mu_k = &mu[k * ad..(k + 1) * ad];
            let lp = log_prob(a, mu_k, &ac.log_std);
            let log_ratio = (lp - self.logp[k]).clamp(-20.0, 20.0);
            let ratio = log_ratio.exp();
            let adv = self.adv[k];
            let clipped = ratio.clamp(1.0 - eps, 1.0 + eps);
            self.sums[0] -= (ratio * adv).min(clipped * adv) as f64;
            self.sums[2] += ((ratio - 1.0) - log_ratio) as f64;
            if (ratio - 1.0).abs() > eps {
                self.sums[3] += 1.0;
            }
            // The min takes the clipped term (zero gradient) exactly when the ratio has left
            // the trust region on the side the advantage pushes towards.
            let active = !((adv > 0.0 && ratio > 1.0 + eps) || (adv < 0.0 && ratio < 1.0 - eps));
            let g = if active { -adv * ratio / n } else { 0.0 };
            for j in 0..ad {
                let e = a[j] - mu_k[j];
                // d log N / d mu = (a - mu) / sigma^2;
                // d log N / d log sigma = (a - mu)^2 / sigma^2 - 1.
                self.d_mu[k * ad + j] = g * e * inv_var[j];
                self.grad_s[j] += g * (e * e * inv_var[j] - 1.0);
            }
        }
        ac.actor.backward(
            &mut self.cache_a,
            rows,
            &self.d_mu[..rows * ad],
            &mut self.grad_a,
        );
        let v = ac
            .critic
            .forward(&self.cobs[..rows * cd], rows, &mut self.cache_c);
        for (k, &vk) in v.iter().enumerate().take(rows) {
            let e = vk - self.ret[k];
            self.sums[1] += (e * e) as f64;
            self.d_v[k] = 2.0 * cfg.vf_coef * e / n;
        }
        ac.critic
            .backward(&mut self.cache_c, rows, &self.d_v[..rows], &mut self.grad_c);
    }
}

/// The trainer: the networks, their optimisers, a rollout buffer and all scratch.
#[derive(Debug, Clone)]
pub struct Ppo {
    /// Hyper-parameters.
    pub cfg: PpoConfig,
    /// The networks and normalisers.
    pub ac: ActorCritic,
    /// Optimiser states (actor, log-std, critic).
    pub opt: [Adam; 3],
    n_envs: usize,
    t: usize,
    buf: Rollout,
    shards: Vec<Shard>,
    mb_size: usize,
    adv_scratch: Vec<f32>,
    row_scratch: Vec<f32>,
    /// The rollout's actor passes, one cache per half of the agents (two threads).
    roll_cache_a: [MlpCache; 2],
    roll_cache_c: MlpCache,
    /// The rollout's action means `[n_envs, act_dim]`.
    mu: Vec<f32>,
    idx: Vec<u32>,
    /// Sampling and shuffling stream.
    pub rng: Pcg64,
    /// Rows through the updates' gradient passes so far (each minibatch step's rows; `train
    /// bench` counts the products' work from it).
    pub samples_trained: u64,
}

/// Everything a checkpoint needs to continue training bit-for-bit.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PpoState {
    /// Networks and normalisers.
    pub ac: ActorCritic,
    /// Optimiser states.
    pub opt: [Adam; 3],
}

impl PpoState {
    /// The state of a policy of one observation turned into one of `k` stacked observations
    /// (contract version 2), for a warm start: the actor's first layer gets zero weights for
    /// the `k - 1` older frames (so its actions are unchanged until training uses them), the
    /// normaliser the present statistics for every frame, Adam a zero first moment and the
    /// first layer's mean second moment for the new weights ([`Adam::pad_front`]).
    /// The critic is untouched (it sees the newest observation either way). `None` unless the
    /// actor takes exactly one observation of `frame` slots.
    pub fn widened_to_stack(&self, frame: usize, k: usize) -> Option<PpoState> {
        if self.ac.shape.obs_dim != frame || k < 2 {
            return None;
        }
        let mut st = self.clone();
        let extra = (k - 1) * frame;
        let fan_out = st.ac.actor.sizes()[1];
        st.ac.actor.widen_input_front(extra);
        st.ac.obs_norm = st.ac.obs_norm.tiled(k);
        st.ac.shape.obs_dim = k * frame;
        // The second moments of the present first layer's weights stand for the new ones'.
        st.opt[0].pad_front(extra * fan_out, frame * fan_out);
        Some(st)
    }
}

impl Ppo {
    /// A trainer for `n_envs` agents with the given network shape.
    pub fn new(
        cfg: PpoConfig,
        shape: PolicyShape,
        n_envs: usize,
        action_bias: &[f32],
        seed: u64,
    ) -> Self {
        let mut init_rng = Pcg64::new(seed, 1);
        let ac = ActorCritic::new(shape, cfg.init_log_std, action_bias, &mut init_rng);
        Self::from_actor_critic(cfg, ac, n_envs, seed)
    }

    /// A trainer around existing networks (resume).
    pub fn from_actor_critic(cfg: PpoConfig, ac: ActorCritic, n_envs: usize, seed: u64) -> Self {
        let s = ac.shape.clone();
        let (t, n) = (cfg.n_steps, n_envs);
        let tn = t * n;
        let buf = Rollout {
            obs: vec![0.0; tn * s.obs_dim],
            cobs: vec![0.0; tn * s.critic_dim],
            act: vec![0.0; tn * s.act_dim],
            logp: vec![0.0; tn],
            val: vec![0.0; tn],
            rew: vec![0.0; tn],
            done: vec![0.0; tn],
            adv: vec![0.0; tn],
            ret: vec![0.0; tn],
            last_val: vec![0.0; n],
        };
        let b = cfg.minibatch_size.min(tn).max(1);
        let cap = b.div_ceil(SHARDS);
        let shards = (0..SHARDS).map(|_| Shard::new(&ac, cap, tn)).collect();
        let opt = [
            Adam::new(ac.actor.params.len()),
            Adam::new(ac.log_std.len()),
            Adam::new(ac.critic.params.len()),
        ];
        Ppo {
            roll_cache_a: [ac.actor.cache(n.div_ceil(2)), ac.actor.cache(n.div_ceil(2))],
            roll_cache_c: ac.critic.cache(n),
            mu: vec![0.0; n * s.act_dim],
            idx: (0..tn as u32).collect(),
            rng: Pcg64::new(seed, 2),
            samples_trained: 0,
            cfg,
            ac,
            opt,
            n_envs,
            t: 0,
            buf,
            shards,
            mb_size: b,
            adv_scratch: vec![0.0; b],
            row_scratch: vec![0.0; s.critic_dim],
        }
    }

    /// Restores optimiser states from a checkpoint.
    pub fn set_state(&mut self, st: PpoState) {
        self.ac = st.ac;
        self.opt = st.opt;
    }

    /// What a checkpoint stores.
    pub fn state(&self) -> PpoState {
        PpoState {
            ac: self.ac.clone(),
            opt: self.opt.clone(),
        }
    }

    /// Agents per rollout step.
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// Whether the rollout buffer is full (time to [`Ppo::finish_rollout`] and update).
    pub fn rollout_full(&self) -> bool {
        self.t >= self.cfg.n_steps
    }

    /// Chooses the actions for the current RAW observations (`[n_envs, obs_dim]`, critic
    /// `[n_envs, critic_dim]`) by sampling the policy; writes the actions the environment applies,
    /// clipped to `[-1, 1]`, into `env_actions`. Updates the normalisers and stores the step.
    pub fn act(&mut self, obs_raw: &[f32], cobs_raw: &[f32], env_actions: &mut [f32]) {
        let (n, s) = (self.n_envs, &self.ac.shape);
        let (od, cd, ad) = (s.obs_dim, s.critic_dim, s.act_dim);
        let t = self.t;
        assert!(t < self.cfg.n_steps, "rollout buffer full");
        self.ac.obs_norm.update(obs_raw, n);
        self.ac.critic_norm.update(cobs_raw, n);
        let obs = &mut self.buf.obs[t * n * od..(t + 1) * n * od];
        self.ac.obs_norm.normalize(obs_raw, n, obs);
        let cobs = &mut self.buf.cobs[t * n * cd..(t + 1) * n * cd];
        self.ac.critic_norm.normalize(cobs_raw, n, cobs);
        // The actor on both halves of the agents at once (rows are independent, so the
        // split does not change a bit). The values come later, all at once
        // (`finish_rollout`): the critic does not change during a rollout.
        let half = n.div_ceil(2);
        let (o0, o1) = obs.split_at(half * od);
        let (m0, m1) = self.mu.split_at_mut(half * ad);
        let [c0, c1] = &mut self.roll_cache_a;
        let actor = &self.ac.actor;
        rayon::join(
            || m0.copy_from_slice(actor.forward(o0, half, c0)),
            || m1.copy_from_slice(actor.forward(o1, n - half, c1)),
        );
        let mu = &self.mu;
        let act = &mut self.buf.act[t * n * ad..(t + 1) * n * ad];
        for i in 0..n {
            for j in 0..ad {
                let sd = self.ac.log_std[j].exp();
                let a = mu[i * ad + j] + sd * self.rng.normal() as f32;
                act[i * ad + j] = a;
                env_actions[i * ad + j] = a.clamp(-1.0, 1.0);
            }
            self.buf.logp[t * n + i] = log_prob(
                &act[i * ad..(i + 1) * ad],
                &mu[i * ad..(i + 1) * ad],
                &self.ac.log_std,
            );
        }
    }

    /// Records the outcome of the step chosen by the last [`Ppo::act`]. `done[i]` ends agent
    /// i's episode (terminal or truncated); for a truncated one (a time limit that is not a
    /// failure) the value of `final_cobs_raw` (its critic observation before the reset) is
    /// bootstrapped into the reward, as SB3 does.
    pub fn record(
        &mut self,
        reward: &[f32],
        done: &[bool],
        truncated: &[bool],
        final_cobs_raw: &[f32],
    ) {
        let n = self.n_envs;
        let t = self.t;
        self.buf.rew[t * n..(t + 1) * n].copy_from_slice(&reward[..n]);
        for (dst, &d) in self.buf.done[t * n..(t + 1) * n].iter_mut().zip(&done[..n]) {
            *dst = if d { 1.0 } else { 0.0 };
        }
        if truncated[..n].iter().any(|&x| x) {
            let cd = self.ac.shape.critic_dim;
            let gamma = self.cfg.gamma;
            for i in 0..n {
                if !truncated[i] {
                    continue;
                }
                let row = &mut self.row_scratch[..cd];
                self.ac
                    .critic_norm
                    .normalize(&final_cobs_raw[i * cd..(i + 1) * cd], 1, row);
                let v = self.ac.critic.forward(row, 1, &mut self.roll_cache_c)[0];
                self.buf.rew[t * n + i] += gamma * v;
            }
        }
        self.t += 1;
    }

    /// Closes the rollout with the RAW critic observation after its last step: values, GAE
    /// advantages and returns.
    pub fn finish_rollout(&mut self, cobs_raw: &[f32]) {
        let n = self.n_envs;
        let cd = self.ac.shape.critic_dim;
        let t_len = self.t;
        for i in 0..n {
            let row = &mut self.row_scratch[..cd];
            self.ac
                .critic_norm
                .normalize(&cobs_raw[i * cd..(i + 1) * cd], 1, row);
            self.buf.last_val[i] = self.ac.critic.forward(row, 1, &mut self.roll_cache_c)[0];
        }
        // V(s_t) of the whole rollout, in chunks spread over the shards (in parallel).
        let total = t_len * n;
        let per = total.div_ceil(SHARDS);
        let critic = &self.ac.critic;
        let cobs = &self.buf.cobs;
        self.shards.par_iter_mut().enumerate().for_each(|(si, sh)| {
            let lo = (si * per).min(total);
            let hi = ((si + 1) * per).min(total);
            let cap = sh.d_v.len();
            let mut r = lo;
            while r < hi {
                let m = (hi - r).min(cap);
                let v = critic.forward(&cobs[r * cd..(r + m) * cd], m, &mut sh.cache_c);
                sh.vals[r - lo..r - lo + m].copy_from_slice(v);
                r += m;
            }
        });
        for (si, sh) in self.shards.iter().enumerate() {
            let lo = (si * per).min(total);
            let hi = ((si + 1) * per).min(total);
            self.buf.val[lo..hi].copy_from_slice(&sh.vals[..hi - lo]);
        }
        let (g, l) = (self.cfg.gamma, self.cfg.gae_lambda);
        let b = &mut self.buf;
        for i in 0..n {
            let mut next_adv = 0.0;
            let mut next_val = b.last_val[i];
            for t in (0..t_len).rev() {
                let k = t * n + i;
                let not_done = 1.0 - b.done[k];
                // GAE (Schulman et al. 2016, eqs. 11-16): delta_t = r_t + gamma V(s_{t+1}) -
                // V(s_t); A_t = delta_t + gamma lambda A_{t+1}, both cut at an episode end.
                let delta = b.rew[k] + g * next_val * not_done - b.val[k];
                next_adv = delta + g * l * not_done * next_adv;
                b.adv[k] = next_adv;
                b.ret[k] = next_adv + b.val[k];
                next_val = b.val[k];
            }
        }
    }

    /// The finished rollout (after [`Ppo::finish_rollout`]), for a learner elsewhere. The
    /// buffer is left as it is; [`Ppo::discard_rollout`] empties it.
    pub fn rollout_part(&self) -> RolloutPart {
        let (n, t) = (self.n_envs, self.t);
        let s = &self.ac.shape;
        let b = &self.buf;
        RolloutPart {
            n_steps: t,
            n_envs: n,
            obs: b.obs[..t * n * s.obs_dim].to_vec(),
            cobs: b.cobs[..t * n * s.critic_dim].to_vec(),
            act: b.act[..t * n * s.act_dim].to_vec(),
            logp: b.logp[..t * n].to_vec(),
            val: b.val[..t * n].to_vec(),
            adv: b.adv[..t * n].to_vec(),
            ret: b.ret[..t * n].to_vec(),
        }
    }

    /// Empties the rollout buffer without an update (a worker whose rollout went to the
    /// learner).
    pub fn discard_rollout(&mut self) {
        self.t = 0;
    }

    /// Fills the rollout buffer with the workers' finished rollouts, agents of `parts[0]`
    /// first, ready for [`Ppo::update`]. Every part must have this trainer's `n_steps` and
    /// the network's widths, and their agents must add up to this trainer's `n_envs`.
    pub fn load_rollouts(&mut self, parts: &[RolloutPart]) -> Result<(), String> {
        let s = self.ac.shape.clone();
        let t_len = self.cfg.n_steps;
        let total: usize = parts.iter().map(|p| p.n_envs).sum();
        if total != self.n_envs {
            return Err(format!(
                "rollout parts: {total} agents in all, expected {}",
                self.n_envs
            ));
        }
        for (k, p) in parts.iter().enumerate() {
            let rows = p.n_steps * p.n_envs;
            let widths = [
                ("obs", p.obs.len(), rows * s.obs_dim),
                ("cobs", p.cobs.len(), rows * s.critic_dim),
                ("act", p.act.len(), rows * s.act_dim),
                ("logp", p.logp.len(), rows),
                ("val", p.val.len(), rows),
                ("adv", p.adv.len(), rows),
                ("ret", p.ret.len(), rows),
            ];
            if p.n_steps != t_len {
                return Err(format!(
                    "rollout part {k}: n_steps {}, expected {t_len}",
                    p.n_steps
                ));
            }
            for (name, got, want) in widths {
                if got != want {
                    return Err(format!(
                        "rollout part {k}: {name} has {got} values, expected {want}"
                    ));
                }
            }
        }
        let n = self.n_envs;
        let b = &mut self.buf;
        for t in 0..t_len {
            let mut at = 0;
            for p in parts {
                let (m, lo, hi) = (p.n_envs, t * p.n_envs, (t + 1) * p.n_envs);
                let dst = t * n + at;
                let rows = |w: usize| (dst * w, lo * w, hi * w, m * w);
                for (d, src, w) in [
                    (&mut b.obs, &p.obs, s.obs_dim),
                    (&mut b.cobs, &p.cobs, s.critic_dim),
                    (&mut b.act, &p.act, s.act_dim),
                    (&mut b.logp, &p.logp, 1),
                    (&mut b.val, &p.val, 1),
                    (&mut b.adv, &p.adv, 1),
                    (&mut b.ret, &p.ret, 1),
                ] {
                    let (d0, s0, s1, len) = rows(w);
                    d[d0..d0 + len].copy_from_slice(&src[s0..s1]);
                }
                at += m;
            }
        }
        self.t = t_len;
        Ok(())
    }

    /// PPO's update over the finished rollout; `lr_scale` multiplies the learning rate (the
    /// annealing schedule). Each minibatch's gradient is computed in [`SHARDS`] shards in
    /// parallel and summed in a fixed order. Resets the rollout buffer.
    pub fn update(&mut self, lr_scale: f32) -> UpdateStats {
        let (od, cd, ad) = (
            self.ac.shape.obs_dim,
            self.ac.shape.critic_dim,
            self.ac.shape.act_dim,
        );
        let total = self.t * self.n_envs;
        let mbs = self.mb_size.min(total).max(1);
        let lr = self.cfg.learning_rate * lr_scale;
        let mut st = UpdateStats {
            explained_variance: explained_variance(&self.buf.val[..total], &self.buf.ret[..total]),
            ..Default::default()
        };
        for (i, v) in self.idx[..total].iter_mut().enumerate() {
            *v = i as u32;
        }
        let per = mbs.div_ceil(SHARDS);
        let mut stop = false;
        for _epoch in 0..self.cfg.epochs {
            if stop {
                break;
            }
            self.rng.shuffle(&mut self.idx[..total]);
            let mut start = 0;
            while start + mbs <= total {
                let rows = &self.idx[start..start + mbs];
                start += mbs;
                self.samples_trained += mbs as u64;
                let b = &self.buf;
                // Advantage normalisation over the minibatch (SB3's `normalize_advantage`).
                let n = mbs as f32;
                for (k, &r) in rows.iter().enumerate() {
                    self.adv_scratch[k] = b.adv[r as usize];
                }
                let mean = self.adv_scratch[..mbs].iter().sum::<f32>() / n;
                let var = self.adv_scratch[..mbs]
                    .iter()
                    .map(|a| (a - mean) * (a - mean))
                    .sum::<f32>()
                    / n;
                let inv = 1.0 / (var.sqrt() + 1e-8);
                let (ac, cfg) = (&self.ac, &self.cfg);
                // Each shard gathers its rows and computes its gradients, in parallel.
                self.shards.par_iter_mut().enumerate().for_each(|(si, sh)| {
                    let lo = (si * per).min(mbs);
                    let hi = ((si + 1) * per).min(mbs);
                    sh.rows = hi - lo;
                    for (k, &r) in rows[lo..hi].iter().enumerate() {
                        let r = r as usize;
                        sh.obs[k * od..(k + 1) * od].copy_from_slice(&b.obs[r * od..(r + 1) * od]);
                        sh.cobs[k * cd..(k + 1) * cd]
                            .copy_from_slice(&b.cobs[r * cd..(r + 1) * cd]);
                        sh.act[k * ad..(k + 1) * ad].copy_from_slice(&b.act[r * ad..(r + 1) * ad]);
                        sh.logp[k] = b.logp[r];
                        sh.adv[k] = (b.adv[r] - mean) * inv;
                        sh.ret[k] = b.ret[r];
                    }
                    sh.gradients(ac, cfg, n);
                });
                // Sum the shards in order into shard 0's buffers.
                let (first, rest) = self.shards.split_at_mut(1);
                let s0 = &mut first[0];
                for sh in rest.iter() {
                    for (a, b) in s0.grad_a.iter_mut().zip(&sh.grad_a) {
                        *a += b;
                    }
                    for (a, b) in s0.grad_s.iter_mut().zip(&sh.grad_s) {
                        *a += b;
                    }
                    for (a, b) in s0.grad_c.iter_mut().zip(&sh.grad_c) {
                        *a += b;
                    }
                    for (a, b) in s0.sums.iter_mut().zip(&sh.sums) {
                        *a += b;
                    }
                }
                let ent = self.ac.entropy();
                for gs in s0.grad_s.iter_mut() {
                    *gs -= self.cfg.ent_coef; // entropy bonus: dH / d log sigma_j = 1
                }
                // Global gradient-norm clipping over all parameters.
                let sq: f32 = [&s0.grad_a, &s0.grad_s, &s0.grad_c]
                    .iter()
                    .map(|g| g.iter().map(|x| x * x).sum::<f32>())
                    .sum();
                let norm = sq.sqrt();
                if norm.is_finite() {
                    if norm > self.cfg.max_grad_norm {
                        let k = self.cfg.max_grad_norm / norm;
                        for g in [&mut s0.grad_a, &mut s0.grad_s, &mut s0.grad_c] {
                            for x in g.iter_mut() {
                                *x *= k;
                            }
                        }
                    }
                    self.opt[0].step(&mut self.ac.actor.params, &s0.grad_a, lr);
                    self.opt[1].step(&mut self.ac.log_std, &s0.grad_s, lr);
                    self.opt[2].step(&mut self.ac.critic.params, &s0.grad_c, lr);
                }
                // log sigma stays in a sane band (sigma in [e^-5, e^1]) so that collapsing or
                // exploding exploration cannot produce non-finite log-probabilities.
                for l in self.ac.log_std.iter_mut() {
                    *l = l.clamp(-5.0, 1.0);
                }
                let m = mbs as f64;
                let pl = (s0.sums[0] / m) as f32;
                let vl = (s0.sums[1] / m) as f32;
                let kl = (s0.sums[2] / m) as f32;
                st.policy_loss += pl;
                st.value_loss += vl;
                st.entropy += ent;
                st.loss += pl + self.cfg.vf_coef * vl - self.cfg.ent_coef * ent;
                st.approx_kl += kl;
                st.clip_fraction += (s0.sums[3] / m) as f32;
                st.grad_norm += norm;
                st.steps += 1;
                if self.cfg.target_kl > 0.0 && kl > 1.5 * self.cfg.target_kl {
                    stop = true;
                    break;
                }
            }
        }
        if st.steps > 0 {
            let k = st.steps as f32;
            st.policy_loss /= k;
            st.value_loss /= k;
            st.entropy /= k;
            st.loss /= k;
            st.approx_kl /= k;
            st.clip_fraction /= k;
            st.grad_norm /= k;
        }
        self.t = 0;
        st
    }
}

/// 1 - Var(R - V) / Var(R).
fn explained_variance(v: &[f32], r: &[f32]) -> f32 {
    let n = v.len().max(1) as f64;
    let mr = r.iter().map(|&x| x as f64).sum::<f64>() / n;
    let vr = r.iter().map(|&x| (x as f64 - mr).powi(2)).sum::<f64>() / n;
    let md = r.iter().zip(v).map(|(a, b)| (a - b) as f64).sum::<f64>() / n;
    let vd = r
        .iter()
        .zip(v)
        .map(|(a, b)| ((a - b) as f64 - md).powi(2))
        .sum::<f64>()
        / n;
    if vr < 1e-12 {
        0.0
    } else {
        (1.0 - vd / vr) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A contextual bandit with a 1-step episode: observation x ~ U(-1, 1)^2, the best action is
    /// (x0, -x1) / 2 and the reward is minus the squared error. PPO must learn it.
    #[test]
    fn learns_a_contextual_bandit() {
        let n = 64;
        let cfg = PpoConfig {
            n_steps: 8,
            epochs: 4,
            minibatch_size: 128,
            learning_rate: 3e-3,
            hidden: vec![16, 16],
            ..Default::default()
        };
        let shape = PolicyShape {
            obs_dim: 2,
            critic_dim: 2,
            act_dim: 2,
            hidden: cfg.hidden.clone(),
        };
        let mut ppo = Ppo::new(cfg, shape, n, &[0.0, 0.0], 5);
        let mut env_rng = Pcg64::new(5, 9);
        let mut obs = vec![0.0f32; n * 2];
        let mut act = vec![0.0f32; n * 2];
        let mut rew = vec![0.0f32; n];
        let done = vec![true; n];
        let trunc = vec![false; n];
        let mut mean_reward = Vec::new();
        for _ in 0..60 {
            let mut tot = 0.0;
            while !ppo.rollout_full() {
                for o in obs.iter_mut() {
                    *o = env_rng.range(-1.0, 1.0) as f32;
                }
                ppo.act(&obs.clone(), &obs.clone(), &mut act);
                for i in 0..n {
                    let e0 = act[2 * i] - 0.5 * obs[2 * i];
                    let e1 = act[2 * i + 1] + 0.5 * obs[2 * i + 1];
                    rew[i] = -(e0 * e0 + e1 * e1);
                    tot += rew[i];
                }
                ppo.record(&rew, &done, &trunc, &obs);
            }
            ppo.finish_rollout(&obs);
            let st = ppo.update(1.0);
            assert!(st.loss.is_finite());
            mean_reward.push(tot / (n * 8) as f32);
        }
        let first = mean_reward[0];
        let last = *mean_reward.last().unwrap();
        // Initially the error is ~ Var(x/2)*2 + 2 sigma^2 ~ 0.17 + 0.74; a learned mean with a
        // shrunken sigma gets well below 0.1.
        assert!(last > -0.1 && last > first + 0.3, "{first} -> {last}");
    }

    #[test]
    fn gae_matches_hand_computation() {
        let cfg = PpoConfig {
            n_steps: 3,
            gamma: 0.9,
            gae_lambda: 0.5,
            hidden: vec![4],
            ..Default::default()
        };
        let shape = PolicyShape {
            obs_dim: 1,
            critic_dim: 1,
            act_dim: 1,
            hidden: vec![4],
        };
        let mut ppo = Ppo::new(cfg, shape, 1, &[0.0], 1);
        let mut a = [0.0];
        let rews = [1.0, 2.0, 3.0];
        let dones = [false, true, false];
        for t in 0..3 {
            ppo.act(&[0.0], &[0.0], &mut a);
            ppo.record(&[rews[t]], &[dones[t]], &[false], &[0.0]);
        }
        ppo.finish_rollout(&[0.0]);
        let v = ppo.buf.val.clone();
        let lv = ppo.buf.last_val[0];
        let (g, l) = (0.9f32, 0.5f32);
        let d2 = 3.0 + g * lv - v[2];
        let a2 = d2;
        let d1 = 2.0 - v[1]; // episode ends at t = 1: no bootstrap
        let a1 = d1;
        let d0 = 1.0 + g * v[1] - v[0];
        let a0 = d0 + g * l * a1;
        for (x, y) in ppo.buf.adv.iter().zip([a0, a1, a2]) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
    }

    /// A rollout split over two workers and loaded back gives the update of the whole
    /// rollout done in one trainer.
    #[test]
    fn loaded_parts_update_as_the_whole_rollout() {
        let cfg = PpoConfig {
            n_steps: 3,
            minibatch_size: 6,
            hidden: vec![8],
            ..Default::default()
        };
        let shape = PolicyShape {
            obs_dim: 2,
            critic_dim: 2,
            act_dim: 1,
            hidden: vec![8],
        };
        let mut whole = Ppo::new(cfg.clone(), shape, 4, &[0.0], 3);
        let mut a = [0.0; 4];
        for t in 0..3 {
            let o = [t as f32, 1.0, -1.0, 0.5, 0.2, 0.1, 0.0, 2.0];
            whole.act(&o, &o, &mut a);
            whole.record(&[a[0], a[1], a[2], a[3]], &[false; 4], &[false; 4], &o);
        }
        whole.finish_rollout(&[0.0; 8]);
        let all = whole.rollout_part();
        // The same rows cut into agents {0, 1} and {2, 3}.
        let cut = |lo: usize| {
            let pick = |v: &[f32], w: usize| -> Vec<f32> {
                (0..3)
                    .flat_map(|t| v[(t * 4 + lo) * w..(t * 4 + lo + 2) * w].to_vec())
                    .collect()
            };
            RolloutPart {
                n_steps: 3,
                n_envs: 2,
                obs: pick(&all.obs, 2),
                cobs: pick(&all.cobs, 2),
                act: pick(&all.act, 1),
                logp: pick(&all.logp, 1),
                val: pick(&all.val, 1),
                adv: pick(&all.adv, 1),
                ret: pick(&all.ret, 1),
            }
        };
        let mut learner = whole.clone();
        learner.discard_rollout();
        learner.load_rollouts(&[cut(0), cut(2)]).unwrap();
        assert_eq!(learner.rollout_part(), all);
        whole.update(1.0);
        learner.update(1.0);
        assert_eq!(whole.ac, learner.ac);
        let mut short = cut(0);
        short.ret.pop();
        assert!(learner.load_rollouts(&[short, cut(2)]).is_err());
        assert!(learner.load_rollouts(&[cut(0)]).is_err());
    }

    #[test]
    fn same_seed_same_update() {
        let run = || {
            let cfg = PpoConfig {
                n_steps: 4,
                minibatch_size: 8,
                hidden: vec![8],
                ..Default::default()
            };
            let shape = PolicyShape {
                obs_dim: 2,
                critic_dim: 2,
                act_dim: 1,
                hidden: vec![8],
            };
            let mut ppo = Ppo::new(cfg, shape, 4, &[0.0], 11);
            let mut a = [0.0; 4];
            for t in 0..4 {
                let o = [t as f32, 1.0, -1.0, 0.5, 0.2, 0.1, 0.0, 2.0];
                ppo.act(&o, &o, &mut a);
                ppo.record(&[a[0], a[1], a[2], a[3]], &[false; 4], &[false; 4], &o);
            }
            ppo.finish_rollout(&[0.0; 8]);
            ppo.update(1.0);
            ppo.ac
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn a_policy_widened_to_a_stack_acts_as_before_whatever_the_older_frames() {
        let (frame, k) = (5, 3);
        let cfg = PpoConfig {
            hidden: vec![16, 16],
            ..Default::default()
        };
        let shape = PolicyShape {
            obs_dim: frame,
            critic_dim: frame + 2,
            act_dim: 2,
            hidden: cfg.hidden.clone(),
        };
        let mut ppo = Ppo::new(cfg, shape, 4, &[0.1, -0.2], 3);
        // Statistics other than the identity, and moments in Adam's state.
        let mut rng = Pcg64::new(1, 2);
        let xs: Vec<f32> = (0..64 * frame)
            .map(|_| 3.0 * rng.normal() as f32 + 1.0)
            .collect();
        ppo.ac.obs_norm.update(&xs, 64);
        ppo.opt[0] = {
            let mut a = Adam::new(ppo.ac.actor.params.len());
            let mut p = ppo.ac.actor.params.clone();
            let g: Vec<f32> = (0..p.len()).map(|i| (i as f32).sin()).collect();
            a.step(&mut p, &g, 0.0);
            a
        };
        let st = ppo.state();
        let w = st
            .widened_to_stack(frame, k)
            .expect("one observation widens");
        assert_eq!(w.ac.shape.obs_dim, k * frame);
        assert_eq!(w.ac.actor.input_dim(), k * frame);
        assert_eq!(w.ac.obs_norm.dim(), k * frame);
        assert_eq!(w.opt[0].len(), w.ac.actor.params.len());
        assert_eq!(w.opt[1], st.opt[1]);
        assert_eq!(w.opt[2], st.opt[2]);
        assert_eq!(w.ac.critic, st.ac.critic, "the critic is untouched");
        assert!(
            w.widened_to_stack(frame, k).is_none(),
            "only one observation widens"
        );
        let batch = 16;
        let newest: Vec<f32> = (0..batch * frame)
            .map(|_| 2.0 * rng.normal() as f32)
            .collect();
        let mut stacked = Vec::new();
        for r in 0..batch {
            for _ in 0..k - 1 {
                stacked.extend((0..frame).map(|_| 5.0 * rng.normal() as f32));
            }
            stacked.extend_from_slice(&newest[r * frame..(r + 1) * frame]);
        }
        let act = |ac: &ActorCritic, x: &[f32]| {
            let mut nb = vec![0.0; x.len()];
            let mut cache = ac.actor.cache(batch);
            let mut out = vec![0.0; batch * 2];
            ac.deterministic_action(x, batch, &mut nb, &mut cache, &mut out);
            out
        };
        let (a0, a1) = (act(&st.ac, &newest), act(&w.ac, &stacked));
        for (x, y) in a0.iter().zip(&a1) {
            assert!((x - y).abs() <= 1e-6, "{a0:?} {a1:?}");
        }
    }
}
