//! The link's stack of observations (contract version 2, `crate::contract::stack`): each
//! prepared observation goes on the vehicle's stack, and the policy is given the stack.

use super::PolicyLink;

/// A state more than this many control periods after the last one the stack took restarts the
/// stack (a gap: the link waited, the stream stalled): the frames before it are not the recent
/// past the policy was trained on.
pub const STACK_GAP_PERIODS: f64 = 3.0;

impl PolicyLink {
    /// The policy's input of the last tick: the last `obs_stack` observations, oldest first
    /// (the observation itself for a stack of one).
    pub fn policy_input(&self) -> &[f32] {
        self.stack.row()
    }

    /// Pushes the observation just built (of the state stamped `time_usec`) on the stack; a
    /// first state, one older than the last, or one after a gap starts the stack afresh.
    pub(super) fn push_stack(&mut self, time_usec: u64) {
        let gap_us = (STACK_GAP_PERIODS * 1e6 / self.cfg.rate_hz) as u64;
        if self
            .stack_time_usec
            .is_none_or(|t| time_usec < t || time_usec - t > gap_us)
        {
            self.stack.restart();
        }
        self.stack.push(&self.obs);
        self.stack_time_usec = Some(time_usec);
    }
}
