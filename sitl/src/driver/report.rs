//! What the run tells at its end: where the loop's wall time went, and the fleet's figures.

use std::time::Duration;

use crate::vehicle::{Link, Vehicle, VehicleStats};

/// Where the loop's wall time went: the start (until the first vehicle's first step: with
/// `--wait-for-policy`, until an autopilot was heard), then stepping the vehicles (physics,
/// sensors, estimators, controllers, the links' state machines), sending what they queued, and
/// waiting (for a datagram, a deadline or, paced, the next step's time). The rest of
/// `wall_time_s` is handing in datagrams and the wall-clock work. In lockstep with autopilots,
/// the waiting is theirs: how long the vehicles wait for their commands.
#[derive(Debug, Default)]
pub(super) struct LoopTimes {
    /// Since the loop's start, when a vehicle first stepped.
    pub(super) started: Option<Duration>,
    stepping: Duration,
    sending: Duration,
    waiting: Duration,
}

impl LoopTimes {
    /// `d` more of `part`, counted once the simulation runs (before, it is the start's).
    pub(super) fn count(&mut self, part: Part, d: Duration) {
        if self.started.is_none() {
            return;
        }
        *match part {
            Part::Stepping => &mut self.stepping,
            Part::Sending => &mut self.sending,
            Part::Waiting => &mut self.waiting,
        } += d;
    }

    /// The lines, for a run of `wall` in all.
    pub(super) fn lines(&self, wall: Duration) -> Vec<String> {
        vec![
            format!(
                "wall_starting_s: {:.3}",
                self.started.unwrap_or(wall).as_secs_f64()
            ),
            format!("wall_stepping_s: {:.3}", self.stepping.as_secs_f64()),
            format!("wall_sending_s: {:.3}", self.sending.as_secs_f64()),
            format!("wall_waiting_s: {:.3}", self.waiting.as_secs_f64()),
        ]
    }
}

/// The parts of [`LoopTimes`] after the start.
#[derive(Debug, Clone, Copy)]
pub(super) enum Part {
    Stepping,
    Sending,
    Waiting,
}

/// The exit report: `name: value` lines, totals over the fleet.
pub fn report(vehicles: &[Vehicle], wall_s: f64) -> Vec<String> {
    let mut tot = VehicleStats::default();
    let mut signing = [policy_wire::signing::RefusalCounts::default(); 2];
    let mut routed = crate::vehicle::RouteStats::default();
    for v in vehicles {
        let r = v.route_stats();
        routed.to_autopilot += r.to_autopilot;
        routed.to_gcs += r.to_gcs;
        routed.dropped += r.dropped;
        signing[0].add(&v.signing_refused(Link::Gcs));
        signing[1].add(&v.signing_refused(Link::Policy));
        let s = v.stats();
        tot.gcs.datagrams += s.gcs.datagrams;
        tot.gcs.malformed_datagrams += s.gcs.malformed_datagrams;
        tot.gcs.crc_errors += s.gcs.crc_errors;
        tot.gcs.sent_frames += s.gcs.sent_frames;
        tot.policy.datagrams += s.policy.datagrams;
        tot.policy.malformed_datagrams += s.policy.malformed_datagrams;
        tot.policy_accepted += s.policy_accepted;
        tot.policy_rejected += s.policy_rejected;
        tot.policy_foreign_refused += s.policy_foreign_refused;
        tot.steps += s.steps;
        tot.steps_flown_by_policy += s.steps_flown_by_policy;
        tot.gates_passed += s.gates_passed;
        tot.gates_passed_by_policy += s.gates_passed_by_policy;
        tot.crashes += s.crashes;
        tot.lockstep_timeouts += s.lockstep_timeouts;
        tot.missions_completed += s.missions_completed;
        tot.last_mission_time_s += s.last_mission_time_s;
    }
    // Per-vehicle counts, so that a fleet run shows that every vehicle took part (the totals
    // above hide one vehicle left on its pad).
    let flown_by_policy = vehicles
        .iter()
        .filter(|v| v.stats().steps_flown_by_policy > 0)
        .count();
    let airborne = vehicles
        .iter()
        .filter(|v| v.armed() && !v.state().on_ground)
        .count();
    let done = tot.missions_completed.max(1) as f64;
    let sim_s = vehicles.iter().map(|v| v.sim_us()).min().unwrap_or(0) as f64 * 1e-6;
    vec![
        format!("vehicles: {}", vehicles.len()),
        format!("sim_time_s: {sim_s:.3}"),
        format!("wall_time_s: {wall_s:.3}"),
        format!("realtime_factor: {:.1}", sim_s / wall_s.max(1e-9)),
        format!("vehicle_steps: {}", tot.steps),
        format!("gcs_datagrams_received: {}", tot.gcs.datagrams),
        format!("gcs_malformed_datagrams: {}", tot.gcs.malformed_datagrams),
        format!("gcs_crc_errors: {}", tot.gcs.crc_errors),
        format!("gcs_frames_sent: {}", tot.gcs.sent_frames),
        format!("policy_datagrams_received: {}", tot.policy.datagrams),
        format!(
            "policy_malformed_datagrams: {}",
            tot.policy.malformed_datagrams
        ),
        format!("policy_commands_accepted: {}", tot.policy_accepted),
        format!("policy_commands_rejected: {}", tot.policy_rejected),
        format!("policy_foreign_refused: {}", tot.policy_foreign_refused),
        format!("routed_to_autopilot: {}", routed.to_autopilot),
        format!("routed_to_gcs: {}", routed.to_gcs),
        format!("routed_dropped: {}", routed.dropped),
        signing_line("gcs", &signing[0]),
        signing_line("policy", &signing[1]),
        format!("steps_flown_by_policy: {}", tot.steps_flown_by_policy),
        format!("vehicles_flown_by_policy: {flown_by_policy}"),
        format!("vehicles_airborne: {airborne}"),
        format!("gates_passed: {}", tot.gates_passed),
        format!("gates_passed_by_policy: {}", tot.gates_passed_by_policy),
        format!("crashes: {}", tot.crashes),
        format!("lockstep_timeouts: {}", tot.lockstep_timeouts),
        format!("missions_completed: {}", tot.missions_completed),
        format!("mission_time_s: {:.2}", tot.last_mission_time_s / done),
    ]
}

/// `<link>_signing_refused: total (unsigned U, bad signature B, replayed R, stale S)`.
fn signing_line(link: &str, c: &policy_wire::signing::RefusalCounts) -> String {
    format!(
        "{link}_signing_refused: {} (unsigned {}, bad_signature {}, replayed {}, stale {})",
        c.total(),
        c.unsigned,
        c.bad_signature,
        c.replay,
        c.stale
    )
}
