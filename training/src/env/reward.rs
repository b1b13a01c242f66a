//! Rewards: the seed paper's (Table 1, eqs. 14-19), a shaped variant, and the hover reward.
//!
//! The paper's reward is a per-checkpoint outcome. Sec. 3.2 allots tau_max to travel from one
//! checkpoint to the next; reaching it pays `r_outcome = 1` (Table 1), missing it within
//! tau_max or crashing pays -1. Eq. 18 combines the outcome with the delay penalty of eq. 14
//! (`-alpha_pt * Delta_t`, Delta_t the time taken) and the direction penalty of eq. 15, weighted
//! by eq. 19. The paper says the penalties "are implemented at each second": we sample the
//! heading deviation once per simulated second of the attempt and use the mean of eq. 15 over
//! those samples. A failed attempt pays exactly -1 (eq. 18, second case), so the penalties
//! enter only successful ones. The reward is paid at the step the attempt ends; all other steps
//! pay 0 (the paper gives no per-step reward).
//!
//! Paper points that are self-contradictory or unspecified, and what we do:
//! - eq. 15 is stated for `0 < Delta_psi < alpha_psi`; outside it the paper is silent. We
//!   apply the same formula for any |Delta_psi| (it is continuous and bounded in
//!   [-0.75, -0.55]).
//! - eq. 17 bounds alpha_psi to `[0, pi/2)` while Table 2 sets it to pi/2: the config accepts
//!   the closed interval.
//! - eq. 15 with w_psi > 0 lowers the reward of every successful pass by at least 0.55 w_psi:
//!   it is a penalty, as its name says, not a bonus.

use crate::config::RewardConfig;

/// Eq. 14: the delay penalty for an attempt that took `dt_s` (0 < dt <= tau_max).
pub fn delay_penalty(alpha_pt: f64, dt_s: f64) -> f64 {
    -alpha_pt * dt_s
}

/// Eq. 15: the direction penalty for a heading deviation `dpsi_rad`.
pub fn direction_penalty(alpha_ppsi: f64, dpsi_rad: f64) -> f64 {
    let x = if alpha_ppsi > 0.0 {
        dpsi_rad / alpha_ppsi
    } else {
        f64::INFINITY
    };
    0.2 * (-(x * x)).exp() - 0.75
}

/// How an attempt at one checkpoint ended (Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Reached the checkpoint within tau_max.
    Reached,
    /// tau_max elapsed first.
    Timeout,
    /// Crashed (ground, obstacle, out of bounds).
    Crash,
}

/// Eq. 18: the reward of one attempt.
pub fn attempt_reward(cfg: &RewardConfig, outcome: Outcome, dt_s: f64, mean_dir_pen: f64) -> f64 {
    match outcome {
        Outcome::Reached => {
            1.0 + cfg.w_delay * delay_penalty(cfg.alpha_pt, dt_s) + cfg.w_psi * mean_dir_pen
        }
        Outcome::Timeout | Outcome::Crash => -1.0,
    }
}

/// Per-agent bookkeeping of the current attempt: elapsed time and the once-per-second samples
/// of eq. 15.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Attempt {
    /// Time since the attempt started, s.
    pub elapsed_s: f64,
    /// Sum of eq. 15 samples.
    pub dir_sum: f64,
    /// Number of samples.
    pub dir_n: u32,
}

impl Attempt {
    /// Advances by `dt_s`; samples eq. 15 at every whole second passed.
    pub fn advance(&mut self, dt_s: f64, alpha_ppsi: f64, dpsi_rad: f64) {
        let before = self.elapsed_s.floor();
        self.elapsed_s += dt_s;
        if self.elapsed_s.floor() > before {
            self.dir_sum += direction_penalty(alpha_ppsi, dpsi_rad);
            self.dir_n += 1;
        }
    }

    /// Mean of the eq. 15 samples; an attempt shorter than a second is sampled once, at its end.
    pub fn mean_dir_penalty(&self, alpha_ppsi: f64, dpsi_now: f64) -> f64 {
        if self.dir_n == 0 {
            direction_penalty(alpha_ppsi, dpsi_now)
        } else {
            self.dir_sum / self.dir_n as f64
        }
    }
}

/// The shaped variant's dense per-step terms: progress toward the gate (m gained), body rate
/// and action change.
pub fn shaped_step(
    cfg: &RewardConfig,
    progress_m: f64,
    rate_sq: f64,
    action_change_sq: f64,
) -> f64 {
    cfg.progress * progress_m - cfg.rate_penalty * rate_sq - cfg.smooth_penalty * action_change_sq
}

/// Hover reward per step: `exp(-cost)` in (0, 1], cost = 2 |p| + 0.2 |v| + 0.5 (1 - R_zz) +
/// 0.05 |w| + 0.5 |a - a_prev|^2 (position error m, velocity m/s, tilt via the body z axis'
/// vertical component, body rate rad/s). A bounded positive reward per surviving step makes a
/// crash (which ends the reward stream and pays [`HOVER_CRASH`]) always worse than staying up;
/// the weights follow the ordering of L2F's hover reward (position dominant, then attitude,
/// velocities, action), chosen here, not copied.
pub fn hover_step(pos_err_m: f64, speed_m_s: f64, r_zz: f64, rate_rad_s: f64, da_sq: f64) -> f64 {
    let cost =
        2.0 * pos_err_m + 0.2 * speed_m_s + 0.5 * (1.0 - r_zz) + 0.05 * rate_rad_s + 0.5 * da_sq;
    (-cost).exp()
}

/// Hover: reward of the step that leaves the bound or hits the ground.
pub const HOVER_CRASH: f64 = -10.0;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RewardKind;

    fn table2() -> RewardConfig {
        RewardConfig {
            kind: RewardKind::Paper,
            n_check: 11,
            alpha_pt: 0.002,
            alpha_ppsi: std::f64::consts::FRAC_PI_2,
            tau_max_s: 5.0,
            w_delay: 1.0,
            w_psi: 0.0,
            progress: 0.0,
            rate_penalty: 0.0,
            smooth_penalty: 0.0,
            fail_penalty: 1.0,
            crash_penalty: None,
            gate_reward: 1.0,
            miss_radius_m: 0.0,
            miss_ends_attempt: true,
            miss_restarts_clock: false,
            approach_m: 0.0,
            around_frame_m: 0.0,
            progress_cap_m_s: 0.0,
            overspeed_penalty: 0.0,
        }
    }

    #[test]
    fn table_1_and_eq_18() {
        let c = table2();
        // Reached after 3 s: 1 - 0.002 * 3 (eq. 14 with w_delay 1).
        assert!((attempt_reward(&c, Outcome::Reached, 3.0, -0.6) - 0.994).abs() < 1e-12);
        assert_eq!(attempt_reward(&c, Outcome::Timeout, 5.0, 0.0), -1.0);
        assert_eq!(attempt_reward(&c, Outcome::Crash, 1.0, 0.0), -1.0);
        let mut c2 = c.clone();
        c2.w_delay = 0.5;
        c2.w_psi = 0.5;
        let r = attempt_reward(
            &c2,
            Outcome::Reached,
            2.0,
            direction_penalty(c2.alpha_ppsi, 0.0),
        );
        assert!((r - (1.0 - 0.5 * 0.004 + 0.5 * (0.2 - 0.75))).abs() < 1e-12);
    }

    #[test]
    fn eq_15_values() {
        let a = std::f64::consts::FRAC_PI_2;
        assert!((direction_penalty(a, 0.0) + 0.55).abs() < 1e-12);
        assert!((direction_penalty(a, a) - (0.2 / std::f64::consts::E - 0.75)).abs() < 1e-12);
        // Monotone in |dpsi|.
        assert!(direction_penalty(a, 0.3) > direction_penalty(a, 0.6));
    }

    #[test]
    fn attempt_samples_once_per_second() {
        let mut at = Attempt::default();
        for _ in 0..250 {
            at.advance(0.01, 1.0, 0.0);
        }
        assert_eq!(at.dir_n, 2);
        assert!((at.mean_dir_penalty(1.0, 0.5) + 0.55).abs() < 1e-12);
    }

    #[test]
    fn hover_reward_is_bounded_and_best_at_target() {
        let best = hover_step(0.0, 0.0, 1.0, 0.0, 0.0);
        assert_eq!(best, 1.0);
        assert!(hover_step(0.5, 1.0, 0.9, 2.0, 0.1) < best);
        assert!(hover_step(100.0, 100.0, -1.0, 100.0, 4.0) >= 0.0);
    }
}
