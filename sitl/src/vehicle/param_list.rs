//! The parameter list (PARAM_REQUEST_LIST's answer) sent at a bounded rate, as PX4's
//! `MavlinkParametersManager::send()` sends it (`src/modules/mavlink/mavlink_parameters.cpp`:
//! a few parameters per MAVLink iteration, as the link's TX buffer allows), instead of all at
//! once: a 14-byte request must not queue a frame per parameter without bound, and a second
//! request while the list is being sent restarts it instead of queueing it again.
//!
//! A token bucket on the time the driver hands in (wall time): [`RATE_PER_S`] parameters a
//! second, at most [`BURST`] at once.

/// Parameters a second (design choice: 186 parameters in about 0.2 s; PX4 SITL sends its 888
/// in about a second on loopback).
pub const RATE_PER_S: f64 = 1000.0;
/// Largest number sent at one time.
pub const BURST: f64 = 32.0;

/// The list's progress on one link.
#[derive(Debug, Clone, Copy)]
pub struct ParamList {
    /// Index of the next parameter to send; `None` when no list is being sent.
    next: Option<usize>,
    /// Parameters that may be sent now.
    credit: f64,
    /// Time of the last refill, us.
    last_us: u64,
}

impl Default for ParamList {
    /// Idle, with a full burst to spend.
    fn default() -> Self {
        ParamList {
            next: None,
            credit: BURST,
            last_us: 0,
        }
    }
}

impl ParamList {
    /// PARAM_REQUEST_LIST at `now_us`: (re)start from the first parameter. The credit is only
    /// what time has earned, so repeated requests do not send more.
    pub fn request(&mut self, now_us: u64) {
        self.refill(now_us);
        self.next = Some(0);
    }

    fn refill(&mut self, now_us: u64) {
        let dt = now_us.saturating_sub(self.last_us) as f64 * 1e-6;
        self.credit = (self.credit + dt * RATE_PER_S).min(BURST);
        self.last_us = self.last_us.max(now_us);
    }

    /// The indices (of `count`) to send at `now_us`.
    pub fn due(&mut self, now_us: u64, count: usize) -> std::ops::Range<usize> {
        let Some(next) = self.next else {
            return 0..0;
        };
        self.refill(now_us);
        let n = (self.credit as usize).min(count.saturating_sub(next));
        self.credit -= n as f64;
        let end = next + n;
        self.next = (end < count).then_some(end);
        next..end
    }

    /// When the next parameter can go, us; `None` when no list is being sent.
    pub fn next_due_us(&self) -> Option<u64> {
        self.next?;
        let wait_s = ((1.0 - self.credit) / RATE_PER_S).max(0.0);
        Some(self.last_us + (wait_s * 1e6).ceil() as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_then_the_rate_and_nothing_once_done() {
        let mut l = ParamList::default();
        assert_eq!(l.due(0, 186), 0..0);
        assert_eq!(l.next_due_us(), None);
        l.request(1_000);
        assert_eq!(l.due(1_000, 186), 0..32);
        // 10 ms later: 10 more at 1000 a second.
        assert_eq!(l.due(11_000, 186), 32..42);
        assert_eq!(l.next_due_us(), Some(12_000));
        let mut t = 11_000;
        let mut last = 42;
        while let Some(d) = l.next_due_us() {
            t = d.max(t + 1);
            let r = l.due(t, 186);
            assert_eq!(r.start, last);
            last = r.end;
        }
        assert_eq!(last, 186);
        // 186 in about 0.19 s of wall time.
        assert!((150_000..200_000).contains(&t), "{t}");
    }

    #[test]
    fn repeated_requests_restart_the_list_instead_of_queueing_copies() {
        let mut l = ParamList::default();
        let mut sent = 0;
        // 1000 requests in one millisecond send one burst, not 1000 lists.
        for k in 0..1000 {
            l.request(k);
            sent += l.due(k, 186).len();
        }
        assert!(sent <= 32 + 2, "{sent}");
    }
}
