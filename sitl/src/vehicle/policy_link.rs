//! The vehicle's side of the policy link: which states were sent, which HIL_ACTUATOR_CONTROLS
//! answer them, and whether the stream is steady enough to hand control to.
//!
//! Contract (DESIGN.md, "Policy link"): the vehicle sends HIL_STATE_QUATERNION + HIL_SENSOR
//! at the control rate, each pair stamped with the simulation time `time_usec`; the autopilot
//! answers each with HIL_ACTUATOR_CONTROLS whose `time_usec` echoes the state it answers,
//! controls[0..4] the normalised rotor commands in [0, 1] (PX4 motor order) and `flags` bit 0
//! HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP when it runs in lockstep (PX4
//! `SimulatorMavlink::send_controls` sets the same bit). A command is rejected and counted
//! when it is non-finite, out of [0, 1], answers no state we sent (future), is older than
//! the last accepted one (out of order or duplicate), or answers a state older than
//! [`MAX_AGE_PERIODS`] control periods (late). A release (`policy_wire::actuator::is_release`:
//! the autopilot's policy failed and it no longer commands) is rejected too, and takes the
//! fault run to [`REJECTED_RUN_LIMIT`] at once, so that the vehicle falls back on its next
//! step instead of flying the last command until COM_OF_LOSS_T (issue 16: 1.15 s and 73
//! degrees of tilt).

use std::collections::VecDeque;

use mavlink::dialects::common::HIL_ACTUATOR_CONTROLS_DATA;

/// The link's limits: lateness in control periods and the run of accepted commands that
/// makes the stream steady (the contract both ends share).
pub use policy_wire::limits::{MAX_AGE_PERIODS, REJECTED_RUN_LIMIT, STEADY_RUN};
/// States remembered for matching answers.
const SENT_WINDOW: usize = 64;

/// Counters of rejected commands, by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejections {
    pub non_finite: u64,
    pub out_of_range: u64,
    pub late: u64,
    pub out_of_order: u64,
    pub unknown_state: u64,
    /// Releases: the autopilot said its policy no longer commands.
    pub released: u64,
}

impl Rejections {
    pub fn total(&self) -> u64 {
        self.non_finite
            + self.out_of_range
            + self.late
            + self.out_of_order
            + self.unknown_state
            + self.released
    }
}

/// Why one command was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    NonFinite,
    OutOfRange,
    Late,
    OutOfOrder,
    UnknownState,
    Released,
}

#[derive(Debug, Clone)]
pub struct PolicyLink {
    control_period_us: u64,
    sent: VecDeque<u64>,
    last_accepted_time_us: Option<u64>,
    /// The newest state a release answered (a lockstep vehicle need not wait for it again).
    last_released_time_us: Option<u64>,
    /// Simulation time at which the last command was accepted.
    pub last_ok_sim_us: Option<u64>,
    /// Wall time at which anything arrived from the policy.
    pub last_heard_wall_us: Option<u64>,
    pub good_run: u32,
    pub fault_run: u32,
    pub accepted: u64,
    pub rejections: Rejections,
    /// The latest accepted rotor commands.
    pub cmd: [f64; 4],
    /// Whether the latest accepted command carried the lockstep flag.
    pub lockstep: bool,
    /// Whether the latest command was a release.
    pub released: bool,
}

impl PolicyLink {
    pub fn new(control_period_us: u64) -> Self {
        PolicyLink {
            control_period_us: control_period_us.max(1),
            sent: VecDeque::with_capacity(SENT_WINDOW),
            last_accepted_time_us: None,
            last_released_time_us: None,
            last_ok_sim_us: None,
            last_heard_wall_us: None,
            good_run: 0,
            fault_run: 0,
            accepted: 0,
            rejections: Rejections::default(),
            cmd: [0.0; 4],
            lockstep: false,
            released: false,
        }
    }

    /// A new control period (SET_MESSAGE_INTERVAL of HIL_STATE_QUATERNION), keeping the
    /// link's history and runs.
    pub fn set_control_period(&mut self, control_period_us: u64) {
        self.control_period_us = control_period_us.max(1);
    }

    /// Records that the state stamped `time_us` was sent.
    pub fn state_sent(&mut self, time_us: u64) {
        if self.sent.len() == SENT_WINDOW {
            self.sent.pop_front();
        }
        self.sent.push_back(time_us);
    }

    /// The newest state sent.
    pub fn latest_sent(&self) -> Option<u64> {
        self.sent.back().copied()
    }

    /// Whether the newest state sent has been answered.
    pub fn latest_answered(&self) -> bool {
        let answered = self.last_accepted_time_us.max(self.last_released_time_us);
        match (self.sent.back(), answered) {
            (Some(s), Some(a)) => a >= *s,
            (None, _) => true,
            _ => false,
        }
    }

    /// Checks one command received at simulation time `sim_us` (wall `wall_us`).
    pub fn handle(
        &mut self,
        sim_us: u64,
        wall_us: u64,
        m: &HIL_ACTUATOR_CONTROLS_DATA,
    ) -> Result<[f64; 4], Reject> {
        self.last_heard_wall_us = Some(wall_us);
        let r = self.check(m);
        self.released = r == Err(Reject::Released);
        match r {
            Ok(cmd) => {
                self.accepted += 1;
                self.good_run = self.good_run.saturating_add(1);
                self.fault_run = 0;
                self.last_accepted_time_us = Some(m.time_usec);
                self.last_ok_sim_us = Some(sim_us);
                self.cmd = cmd;
                self.lockstep = policy_wire::actuator::decode(m).lockstep;
            }
            Err(e) => {
                self.good_run = 0;
                self.fault_run = self.fault_run.saturating_add(1);
                if e == Reject::Released {
                    // The autopilot says so: no need to count a run of failures.
                    self.fault_run = self.fault_run.max(REJECTED_RUN_LIMIT);
                    if self.sent.contains(&m.time_usec) {
                        self.last_released_time_us =
                            self.last_released_time_us.max(Some(m.time_usec));
                    }
                }
                let c = &mut self.rejections;
                match e {
                    Reject::NonFinite => c.non_finite += 1,
                    Reject::OutOfRange => c.out_of_range += 1,
                    Reject::Late => c.late += 1,
                    Reject::OutOfOrder => c.out_of_order += 1,
                    Reject::UnknownState => c.unknown_state += 1,
                    Reject::Released => c.released += 1,
                }
            }
        }
        r
    }

    fn check(&self, m: &HIL_ACTUATOR_CONTROLS_DATA) -> Result<[f64; 4], Reject> {
        if policy_wire::actuator::is_release(m) {
            return Err(Reject::Released);
        }
        let c = policy_wire::actuator::decode(m).motors;
        if c.iter().any(|x| !x.is_finite()) {
            return Err(Reject::NonFinite);
        }
        if c.iter().any(|&x| !(0.0..=1.0).contains(&x)) {
            return Err(Reject::OutOfRange);
        }
        if let Some(a) = self.last_accepted_time_us
            && m.time_usec <= a
        {
            return Err(Reject::OutOfOrder);
        }
        let latest = self.latest_sent().ok_or(Reject::UnknownState)?;
        if !self.sent.contains(&m.time_usec) {
            return if m.time_usec < latest {
                Err(Reject::Late)
            } else {
                Err(Reject::UnknownState)
            };
        }
        if latest - m.time_usec > MAX_AGE_PERIODS * self.control_period_us {
            return Err(Reject::Late);
        }
        Ok([
            f64::from(c[0]),
            f64::from(c[1]),
            f64::from(c[2]),
            f64::from(c[3]),
        ])
    }

    /// Steady: the last [`STEADY_RUN`] commands were all accepted and the latest arrived
    /// within `loss_timeout_us` of simulation time.
    pub fn steady(&self, sim_us: u64, loss_timeout_us: u64) -> bool {
        self.good_run >= STEADY_RUN
            && matches!(self.last_ok_sim_us, Some(t) if sim_us.saturating_sub(t) <= loss_timeout_us)
    }

    /// Seconds of simulation time since the last accepted command.
    pub fn silence_s(&self, sim_us: u64) -> Option<f64> {
        self.last_ok_sim_us
            .map(|t| sim_us.saturating_sub(t) as f64 * 1e-6)
    }

    /// Forget the run counters (when control was handed back).
    pub fn reset_runs(&mut self) {
        self.good_run = 0;
        self.fault_run = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(t: u64, v: f32) -> HIL_ACTUATOR_CONTROLS_DATA {
        let mut m = HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: t,
            mode: mavlink::dialects::common::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            ..Default::default()
        };
        m.controls[..4].copy_from_slice(&[v; 4]);
        m
    }

    #[test]
    fn accepts_echoes_and_rejects_each_fault_kind() {
        let mut p = PolicyLink::new(10_000);
        for k in 1..=3 {
            p.state_sent(k * 10_000);
        }
        assert!(p.handle(0, 0, &cmd(10_000, 0.5)).is_ok());
        assert_eq!(p.handle(0, 0, &cmd(10_000, 0.5)), Err(Reject::OutOfOrder));
        assert_eq!(
            p.handle(0, 0, &cmd(20_000, f32::NAN)),
            Err(Reject::NonFinite)
        );
        assert_eq!(p.handle(0, 0, &cmd(20_000, 1.01)), Err(Reject::OutOfRange));
        assert_eq!(p.handle(0, 0, &cmd(20_000, -0.01)), Err(Reject::OutOfRange));
        assert_eq!(p.handle(0, 0, &cmd(40_000, 0.5)), Err(Reject::UnknownState));
        assert_eq!(p.handle(0, 0, &cmd(25_000, 0.5)), Err(Reject::Late));
        assert_eq!(p.handle(0, 0, &cmd(30_000, 0.25)), Ok([0.25; 4]));
        assert_eq!(p.rejections.total(), 6);
        assert_eq!(p.accepted, 2);
        assert_eq!(p.cmd, [0.25; 4]);
        assert!(p.latest_answered());
    }

    #[test]
    fn old_answers_are_late() {
        let mut p = PolicyLink::new(10_000);
        for k in 1..=10 {
            p.state_sent(k * 10_000);
        }
        // Latest 100_000; 5 periods back is 50_000: still fine, 40_000 is late.
        assert_eq!(p.handle(0, 0, &cmd(40_000, 0.5)), Err(Reject::Late));
        assert!(p.handle(0, 0, &cmd(50_000, 0.5)).is_ok());
    }

    #[test]
    fn steady_after_a_run_and_lost_after_silence() {
        let mut p = PolicyLink::new(10_000);
        for k in 1..=STEADY_RUN as u64 {
            p.state_sent(k * 10_000);
            assert!(!p.steady(k * 10_000, 1_000_000));
            p.handle(k * 10_000, 0, &cmd(k * 10_000, 0.5)).unwrap();
        }
        let t = STEADY_RUN as u64 * 10_000;
        assert!(p.steady(t, 1_000_000));
        assert!(!p.steady(t + 1_000_001, 1_000_000));
        // A single bad command breaks the run.
        p.handle(t, 0, &cmd(t, f32::INFINITY)).unwrap_err();
        assert!(!p.steady(t, 1_000_000));
        assert_eq!(p.fault_run, 1);
    }
}
