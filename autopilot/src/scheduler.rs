//! When the driver runs a control batch, and for which vehicles: the fleet's batching in
//! lockstep (wait a moment for the vehicles answered last time) and the fixed-rate timer of
//! real-time mode (slots, skipped slots, missed deadlines). Sans-IO: it never reads a clock;
//! the driver passes the time in, and the tests advance it by hand.
//!
//! The driver calls [`Scheduler::poll`] with the time and which links have a command due; on
//! [`Step::Run`] it runs one batch for the members and reports what went out with
//! [`Scheduler::batch_done`]; on [`Step::Gather`] it waits for a message until the instant
//! given and polls again.

use std::time::{Duration, Instant};

/// In lockstep with several links, how long a batch waits for the states of the vehicles it
/// answered last time before it runs without them. `sitl --vehicles N` steps its vehicles
/// together and sends their states in one burst, so they arrive within tens of microseconds;
/// a vehicle that stops asking (mission done, crashed) costs this once.
pub const BATCH_GATHER: Duration = Duration::from_millis(1);

/// Real time: how long before each timer slot the policy runs once on the last observation,
/// its output dropped ([`Step::WarmUp`]), so that the slot's inference finds ONNX Runtime's code
/// and the model's weights in the caches. Measured (`autopilot --bench --bench-paced`, 50 Hz,
/// 2026-12-24, a loaded 2-core VM): after 20 ms asleep an inference takes 70-120 us (p50), as
/// long as one after streaming 64 MB through the caches between hot ticks (62 us, against 5.6
/// us hot): the other processes' work evicts ONNX Runtime's code and data while the loop
/// sleeps. Right after a warm-up it takes 8-16 us. The shorter the lead, the less time the
/// caches have to go cold again (p50 15 us at 100 us of lead, 27 us at 250, 38 us at 500 in
/// one run); 200 us leaves a cold warm-up (~0.1 ms) time to finish before the slot (design
/// choice).
pub const WARM_UP_LEAD: Duration = Duration::from_micros(200);

/// Real time: how long before the warm-up the driver wakes, to spend it awake (polling for
/// messages) rather than asleep, so that a wake-up that comes late still finds the warm-up to
/// do before the slot. Measured in flight (`sitl --world open --seed 1` + `autopilot --policy
/// policies/uav.onnx`, the default mission through `examples/fly_mission.py`, 2026-12-24
/// 21:1x, 2 runs each, alternating): with the driver asleep until the warm-up 200 us before the
/// slot, 4 % and 17 % of the slots found no warm-up done (the thread woke after the slot
/// began) and ran cold: inference p99 196-240 us, tick p99 325-361 us. Asleep until 600 us
/// before the slot, every slot was warmed: inference p99 65-96 us, tick p99 154-220 us. A
/// warm-up that far ahead leaves the caches longer to go cold (inference p50 18-20 us
/// against 15-18 us; 32-33 us with 1 ms), hence a margin awake before a warm-up that stays
/// at [`WARM_UP_LEAD`]. At most [`AWAKE_SHARE`] of the period is spent awake (design choice).
pub const WAKE_MARGIN: Duration = Duration::from_micros(400);

/// The most of each period the driver spends awake before a slot (warm-up lead and wake
/// margin): 3 % of a core at 50 Hz with the defaults (design choice).
pub const AWAKE_SHARE: f64 = 0.05;

/// How long before a slot's warm-up the driver wakes when the period is `period` and the
/// warm-up lead `lead`: [`WAKE_MARGIN`], less what [`AWAKE_SHARE`] does not leave.
pub fn wake_margin(period: Duration, lead: Duration) -> Duration {
    WAKE_MARGIN.min(period.mul_f64(AWAKE_SHARE).saturating_sub(lead))
}

/// Whether slots of `period` get a warm-up `lead` before them (a period of at least
/// [`WARM_UP_MIN_PERIOD`] and longer than the lead), and if so the [`wake_margin`] before it.
/// The one rule of the real-time loop ([`Scheduler::with_warm_up`]) and the paced bench.
pub fn warm_up_margin(period: Duration, lead: Duration) -> Option<Duration> {
    (period >= WARM_UP_MIN_PERIOD && period > lead).then(|| wake_margin(period, lead))
}

/// Periods below this get no warm-up: ticks come often enough to keep the caches warm, and a
/// warm-up would be a large share of the CPU (design choice; at 500 Hz and up).
pub const WARM_UP_MIN_PERIOD: Duration = Duration::from_millis(2);

/// What the driver does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step<'a> {
    /// Nothing to run now.
    Idle,
    /// Real time: the next slot is [`WARM_UP_LEAD`] away; run the policy once on the last
    /// observations and drop its output (no command, not counted as a tick).
    WarmUp,
    /// Lockstep fleet: a batch is due but vehicles answered last time have not sent their
    /// state yet; hand messages in until this instant at the latest, then poll again.
    Gather(Instant),
    /// Run one batch now for these vehicles (indices of links, ascending): those with a
    /// command due.
    Run(&'a [usize]),
}

#[derive(Debug)]
enum Mode {
    /// Answer every state as it comes (the vehicle waits for the answer).
    Lockstep {
        /// When the gather in progress ends.
        gather_end: Option<Instant>,
    },
    /// One batch per timer slot of `period`.
    FixedRate {
        period: Duration,
        /// Start of the next slot to run.
        next_slot: Instant,
        /// End of the slot of the batch in progress: a command sent after it missed.
        slot_end: Option<Instant>,
        /// How long before a slot to warm up (None: never).
        warm_lead: Option<Duration>,
        /// The warm-up of `next_slot` was asked for.
        warmed: bool,
        /// How long before the warm-up the driver wakes ([`wake_margin`]).
        margin: Duration,
        /// The driver is awake for `next_slot`'s warm-up (within `margin` of it).
        awake: bool,
    },
}

/// The schedule of the batches of a run over `n` links.
#[derive(Debug)]
pub struct Scheduler {
    mode: Mode,
    /// Link i was answered in the last batch: in lockstep its next state is due now.
    expected: Vec<bool>,
    members: Vec<usize>,
    missed_deadlines: u64,
    timer_slots: u64,
}

impl Scheduler {
    /// Lockstep over `n` links: a batch whenever a state waits (with a fleet, after gathering
    /// the states of the vehicles answered last time for up to [`BATCH_GATHER`]).
    pub fn lockstep(n: usize) -> Self {
        Self::with_mode(n, Mode::Lockstep { gather_end: None })
    }

    /// Real time over `n` links: one batch per slot of `period`, the first slot starting at
    /// `start + period`.
    pub fn fixed_rate(n: usize, start: Instant, period: Duration) -> Self {
        Self::with_mode(
            n,
            Mode::FixedRate {
                period,
                next_slot: start + period,
                slot_end: None,
                warm_lead: None,
                warmed: false,
                margin: Duration::ZERO,
                awake: false,
            },
        )
    }

    /// Real time: a [`Step::WarmUp`] `lead` before every slot, when the period is at least
    /// [`WARM_UP_MIN_PERIOD`] and longer than `lead` (else none), the driver awake from
    /// [`wake_margin`] before it. No effect in lockstep.
    pub fn with_warm_up(mut self, lead: Duration) -> Self {
        if let Mode::FixedRate {
            period,
            warm_lead,
            margin,
            ..
        } = &mut self.mode
            && let Some(m) = warm_up_margin(*period, lead)
        {
            *warm_lead = Some(lead);
            *margin = m;
        }
        self
    }

    fn with_mode(n: usize, mode: Mode) -> Self {
        Scheduler {
            mode,
            expected: vec![false; n],
            members: Vec::with_capacity(n),
            missed_deadlines: 0,
            timer_slots: 0,
        }
    }

    /// When [`Self::poll`] must be called again at the latest even if no message arrives
    /// (`None`: only when one does).
    pub fn poll_timeout(&self) -> Option<Instant> {
        match self.mode {
            Mode::Lockstep { gather_end } => gather_end,
            Mode::FixedRate {
                next_slot,
                warm_lead: Some(lead),
                warmed: false,
                margin,
                awake,
                ..
            } => Some(if awake {
                next_slot - lead
            } else {
                next_slot - lead - margin
            }),
            Mode::FixedRate { next_slot, .. } => Some(next_slot),
        }
    }

    /// Real time, after the warm-up of the next slot: that slot, which the driver waits for
    /// awake (polling for messages, not asleep) so that the tick starts on a running CPU.
    /// Measured in flight (`sitl --default-mission --auto-start` + `autopilot --policy
    /// policies/uav.onnx`, 11 s, 2026-12-24): after the warm-up the thread slept the rest of the
    /// lead, and on this VM a send after even 100-200 us asleep was slow (output p99 34-55 us
    /// of a 44-72 us tick p99). Before the warm-up, once woken within [`wake_margin`] of it:
    /// the warm-up's time. Costs at most the lead and the margin in CPU per slot (3 % at 50 Hz
    /// with 200 + 400 us). None otherwise (lockstep, no warm-up, or not yet woken for it).
    pub fn spin_until(&self) -> Option<Instant> {
        match self.mode {
            Mode::FixedRate {
                next_slot,
                warmed: true,
                ..
            } => Some(next_slot),
            // Woken within the margin: awake until the warm-up ([`WAKE_MARGIN`]).
            Mode::FixedRate {
                next_slot,
                warm_lead: Some(lead),
                awake: true,
                ..
            } => Some(next_slot - lead),
            _ => None,
        }
    }

    /// What to do at `now`; `ready[i]`: link i has a command due (a state to answer).
    pub fn poll(&mut self, now: Instant, ready: &[bool]) -> Step<'_> {
        let n = self.expected.len();
        match &mut self.mode {
            Mode::Lockstep { gather_end } => {
                let end = match *gather_end {
                    Some(end) => end,
                    None => {
                        if !ready.iter().any(|&r| r) {
                            return Step::Idle;
                        }
                        let end = now + BATCH_GATHER;
                        *gather_end = Some(end);
                        end
                    }
                };
                // With a fleet, give the vehicles answered last time until `end` to send
                // their states; once a gather began it always ends in a batch.
                let waiting_for_expected = self.expected.iter().zip(ready).any(|(&e, &r)| e && !r);
                if n > 1 && now < end && waiting_for_expected {
                    return Step::Gather(end);
                }
                *gather_end = None;
            }
            Mode::FixedRate {
                period,
                next_slot,
                slot_end,
                warm_lead,
                warmed,
                margin,
                awake,
            } => {
                if now < *next_slot {
                    if let Some(lead) = *warm_lead
                        && !*warmed
                    {
                        if now + lead >= *next_slot {
                            *warmed = true;
                            return Step::WarmUp;
                        }
                        if now + lead + *margin >= *next_slot {
                            *awake = true;
                        }
                    }
                    return Step::Idle;
                }
                *warmed = false;
                *awake = false;
                // Slots that ended while we were not ticking count as missed.
                let behind = now.saturating_duration_since(*next_slot);
                let skipped = (behind.as_nanos() / period.as_nanos().max(1)) as u64;
                if skipped > 0 {
                    // Missed only if a state was there to answer (else there was nothing to do).
                    if ready.iter().any(|&r| r) {
                        self.missed_deadlines += skipped;
                    }
                    self.timer_slots += skipped;
                    *next_slot += *period * u32::try_from(skipped).unwrap_or(u32::MAX);
                }
                self.timer_slots += 1;
                *slot_end = Some(*next_slot + *period);
                *next_slot += *period;
            }
        }
        self.members.clear();
        self.members.extend(
            ready
                .iter()
                .enumerate()
                .filter(|(_, r)| **r)
                .map(|(i, _)| i),
        );
        Step::Run(&self.members)
    }

    /// The batch [`Self::poll`] asked for ran: `done` is when its last command went out (None:
    /// none did), `answered` the links whose command went out.
    pub fn batch_done(&mut self, done: Option<Instant>, answered: &[usize]) {
        self.expected.iter_mut().for_each(|e| *e = false);
        for &i in answered {
            if let Some(e) = self.expected.get_mut(i) {
                *e = true;
            }
        }
        if let Mode::FixedRate { slot_end, .. } = &mut self.mode
            && let (Some(done), Some(end)) = (done, slot_end.take())
            && done > end
        {
            self.missed_deadlines += 1;
        }
    }

    /// Real-time mode: timer slots with a state to answer whose command was not sent before
    /// the slot ended (including slots skipped because the driver was late while a state was
    /// waiting). Always 0 in lockstep.
    pub fn missed_deadlines(&self) -> u64 {
        self.missed_deadlines
    }

    /// Timer slots in real-time mode (0 in lockstep).
    pub fn timer_slots(&self) -> u64 {
        self.timer_slots
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(k: u64) -> Duration {
        Duration::from_millis(k)
    }

    fn us(k: u64) -> Duration {
        Duration::from_micros(k)
    }

    #[test]
    fn lockstep_idles_until_a_state_waits() {
        let t0 = Instant::now();
        let mut s = Scheduler::lockstep(2);
        assert_eq!(s.poll(t0, &[false, false]), Step::Idle);
        assert_eq!(s.poll_timeout(), None);
        assert_eq!(s.poll(t0 + ms(5), &[false, true]), Step::Run(&[1]));
        assert_eq!(s.poll_timeout(), None);
    }

    #[test]
    fn lockstep_single_link_never_gathers() {
        let t0 = Instant::now();
        let mut s = Scheduler::lockstep(1);
        assert_eq!(s.poll(t0, &[true]), Step::Run(&[0]));
        s.batch_done(Some(t0), &[0]);
        assert_eq!(s.poll(t0 + us(10), &[true]), Step::Run(&[0]));
    }

    #[test]
    fn first_batch_of_a_fleet_runs_at_once() {
        // Nobody was answered yet, so nobody is expected.
        let t0 = Instant::now();
        let mut s = Scheduler::lockstep(3);
        assert_eq!(s.poll(t0, &[true, false, false]), Step::Run(&[0]));
    }

    #[test]
    fn fleet_gathers_the_vehicles_answered_last_time() {
        let t0 = Instant::now();
        let mut s = Scheduler::lockstep(3);
        assert_eq!(s.poll(t0, &[true, true, true]), Step::Run(&[0, 1, 2]));
        s.batch_done(Some(t0), &[0, 1, 2]);
        // Vehicle 1's state came first: wait for 0 and 2 until 1 ms later.
        let t1 = t0 + ms(10);
        assert_eq!(
            s.poll(t1, &[false, true, false]),
            Step::Gather(t1 + BATCH_GATHER)
        );
        assert_eq!(s.poll_timeout(), Some(t1 + BATCH_GATHER));
        assert_eq!(
            s.poll(t1 + us(20), &[true, true, false]),
            Step::Gather(t1 + BATCH_GATHER)
        );
        // The last one arrives: run all three at once, before the window ends.
        assert_eq!(
            s.poll(t1 + us(40), &[true, true, true]),
            Step::Run(&[0, 1, 2])
        );
        assert_eq!(s.poll_timeout(), None);
    }

    #[test]
    fn fleet_runs_without_a_silent_vehicle_when_the_window_ends() {
        let t0 = Instant::now();
        let mut s = Scheduler::lockstep(2);
        assert_eq!(s.poll(t0, &[true, true]), Step::Run(&[0, 1]));
        s.batch_done(Some(t0), &[0, 1]);
        let t1 = t0 + ms(10);
        assert_eq!(s.poll(t1, &[true, false]), Step::Gather(t1 + BATCH_GATHER));
        assert_eq!(s.poll(t1 + BATCH_GATHER, &[true, false]), Step::Run(&[0]));
        // Vehicle 1 was not answered: it is not waited for any more.
        s.batch_done(Some(t1 + BATCH_GATHER), &[0]);
        let t2 = t1 + ms(10);
        assert_eq!(s.poll(t2, &[true, false]), Step::Run(&[0]));
    }

    #[test]
    fn a_started_gather_ends_in_a_batch_even_if_nobody_is_ready_any_more() {
        let t0 = Instant::now();
        let mut s = Scheduler::lockstep(2);
        assert_eq!(s.poll(t0, &[true, true]), Step::Run(&[0, 1]));
        s.batch_done(Some(t0), &[0, 1]);
        assert_eq!(s.poll(t0 + ms(1), &[true, false]), Step::Gather(t0 + ms(2)));
        assert_eq!(s.poll(t0 + ms(2), &[false, false]), Step::Run(&[]));
        s.batch_done(None, &[]);
        assert_eq!(s.poll(t0 + ms(3), &[false, false]), Step::Idle);
    }

    #[test]
    fn lockstep_counts_no_slots() {
        let t0 = Instant::now();
        let mut s = Scheduler::lockstep(1);
        for k in 0..100 {
            assert_eq!(s.poll(t0 + ms(k * 50), &[true]), Step::Run(&[0]));
            s.batch_done(Some(t0 + ms(k * 50 + 49)), &[0]);
        }
        assert_eq!((s.missed_deadlines(), s.timer_slots()), (0, 0));
    }

    #[test]
    fn fixed_rate_runs_once_per_slot() {
        let t0 = Instant::now();
        let p = ms(10);
        let mut s = Scheduler::fixed_rate(1, t0, p);
        assert_eq!(s.poll_timeout(), Some(t0 + p));
        assert_eq!(s.poll(t0 + ms(9), &[true]), Step::Idle);
        assert_eq!(s.poll(t0 + ms(10), &[true]), Step::Run(&[0]));
        s.batch_done(Some(t0 + ms(11)), &[0]);
        assert_eq!(s.poll_timeout(), Some(t0 + ms(20)));
        assert_eq!(s.poll(t0 + ms(15), &[true]), Step::Idle);
        // A slot with nothing to answer still runs (and sends nothing).
        assert_eq!(s.poll(t0 + ms(20), &[false]), Step::Run(&[]));
        s.batch_done(None, &[]);
        assert_eq!((s.missed_deadlines(), s.timer_slots()), (0, 2));
    }

    #[test]
    fn fixed_rate_warms_up_once_a_lead_before_each_slot() {
        let t0 = Instant::now();
        let p = ms(20);
        let lead = us(500);
        let mut s = Scheduler::fixed_rate(1, t0, p).with_warm_up(lead);
        let margin = wake_margin(p, lead);
        assert_eq!(margin, WAKE_MARGIN);
        // The driver wakes a margin before the warm-up, stays awake until it, then until the
        // slot.
        assert_eq!(s.poll_timeout(), Some(t0 + p - lead - margin));
        assert_eq!(s.poll(t0 + ms(10), &[true]), Step::Idle);
        assert_eq!(s.spin_until(), None);
        assert_eq!(s.poll_timeout(), Some(t0 + p - lead - margin));
        assert_eq!(s.poll(t0 + p - lead - margin, &[true]), Step::Idle);
        assert_eq!(s.poll_timeout(), Some(t0 + p - lead));
        assert_eq!(s.spin_until(), Some(t0 + p - lead));
        assert_eq!(s.poll(t0 + p - lead - us(1), &[true]), Step::Idle);
        assert_eq!(s.poll(t0 + p - lead, &[true]), Step::WarmUp);
        assert_eq!(s.poll_timeout(), Some(t0 + p));
        // From the warm-up to the slot the driver stays awake, and only then.
        assert_eq!(s.spin_until(), Some(t0 + p));
        // Once per slot, however often the driver polls before it.
        assert_eq!(s.poll(t0 + p - us(100), &[true]), Step::Idle);
        assert_eq!(s.poll(t0 + p, &[true]), Step::Run(&[0]));
        assert_eq!(s.spin_until(), None);
        s.batch_done(Some(t0 + p + us(20)), &[0]);
        assert_eq!(s.poll_timeout(), Some(t0 + 2 * p - lead - margin));
        assert_eq!(s.spin_until(), None);
        // A driver that wakes late for the warm-up, still before the slot, warms up then.
        assert_eq!(s.poll(t0 + 2 * p - us(50), &[true]), Step::WarmUp);
        assert_eq!(s.poll(t0 + 2 * p, &[true]), Step::Run(&[0]));
        s.batch_done(Some(t0 + 2 * p + us(20)), &[0]);
        // One that wakes after the slot began runs the slot, without a warm-up.
        assert_eq!(s.poll(t0 + 3 * p + us(10), &[true]), Step::Run(&[0]));
        s.batch_done(Some(t0 + 3 * p + us(30)), &[0]);
        // The warm-up counts as nothing: no slot, no deadline.
        assert_eq!(s.timer_slots(), 3);
        assert_eq!(s.missed_deadlines(), 0);
        // A period too short for the margin gets the warm-up alone (250 Hz: 5 % is the lead).
        let p = us(4000);
        let mut s = Scheduler::fixed_rate(1, t0, p).with_warm_up(us(200));
        assert_eq!(warm_up_margin(p, us(200)), Some(Duration::ZERO));
        assert_eq!(s.poll_timeout(), Some(t0 + p - us(200)));
        assert_eq!(s.poll(t0 + p - us(200), &[true]), Step::WarmUp);
        // Short periods and lockstep get none.
        assert_eq!(warm_up_margin(us(1000), lead), None);
        let fast = Scheduler::fixed_rate(1, t0, us(1000)).with_warm_up(lead);
        assert_eq!(fast.poll_timeout(), Some(t0 + us(1000)));
        let mut ls = Scheduler::lockstep(1).with_warm_up(lead);
        assert_eq!(ls.poll(t0, &[true]), Step::Run(&[0]));
        assert_eq!(ls.spin_until(), None);
    }

    #[test]
    fn fixed_rate_counts_a_late_command_as_missed() {
        let t0 = Instant::now();
        let p = ms(10);
        let mut s = Scheduler::fixed_rate(1, t0, p);
        assert_eq!(s.poll(t0 + ms(10), &[true]), Step::Run(&[0]));
        // The slot [10, 20) ms: a command at 20 ms is in time, after it is not.
        s.batch_done(Some(t0 + ms(20)), &[0]);
        assert_eq!(s.missed_deadlines(), 0);
        assert_eq!(s.poll(t0 + ms(20), &[true]), Step::Run(&[0]));
        s.batch_done(Some(t0 + ms(30) + us(1)), &[0]);
        assert_eq!(s.missed_deadlines(), 1);
    }

    #[test]
    fn fixed_rate_skipped_slots_are_missed_only_with_a_state_waiting() {
        let t0 = Instant::now();
        let p = ms(10);
        let mut s = Scheduler::fixed_rate(2, t0, p);
        // 35 ms late for the slot at 10 ms: slots 10, 20 and 30 were skipped.
        assert_eq!(s.poll(t0 + ms(45), &[false, false]), Step::Run(&[]));
        s.batch_done(None, &[]);
        assert_eq!((s.missed_deadlines(), s.timer_slots()), (0, 4));
        assert_eq!(s.poll_timeout(), Some(t0 + ms(50)));
        // Late again, with a state waiting: the 2 skipped slots are missed.
        assert_eq!(s.poll(t0 + ms(75), &[false, true]), Step::Run(&[1]));
        s.batch_done(Some(t0 + ms(76)), &[1]);
        assert_eq!((s.missed_deadlines(), s.timer_slots()), (2, 7));
        assert_eq!(s.poll_timeout(), Some(t0 + ms(80)));
    }
}
