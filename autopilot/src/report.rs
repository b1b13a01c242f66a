//! What a run or a bench reports: the `name: value` figures printed at exit (counters, latency
//! percentiles, missed deadlines) and why the run ended.

use crate::latency::LatencyHistogram;
use crate::link::LinkCounters;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitReason {
    /// Ctrl-C (SIGINT) or SIGTERM.
    Interrupted,
    /// The vehicle had been heard and then was silent for 3 s.
    VehicleLost,
    /// `--duration-s` elapsed.
    Duration,
    /// The connection was closed (TCP end of stream).
    Closed,
    /// The handshake refused every vehicle (`crate::handshake`): nothing is left to fly.
    Refused,
}

impl std::fmt::Display for ExitReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ExitReason::Interrupted => "interrupted",
            ExitReason::VehicleLost => "vehicle_lost",
            ExitReason::Duration => "duration",
            ExitReason::Closed => "connection_closed",
            ExitReason::Refused => "refused",
        })
    }
}

/// The figures of a run or a bench.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// The link's counters.
    pub counters: LinkCounters,
    /// Real-time mode: timer slots with a state to answer whose command was not sent before
    /// the slot ended (including slots skipped because the loop was late while a state was
    /// waiting). Always 0 in lockstep.
    pub missed_deadlines: u64,
    /// Timer slots in real-time mode.
    pub timer_slots: u64,
    /// Malformed frames dropped by the reader.
    pub malformed: u64,
    /// Frames of a shared link (`--shared-link`) that named none of its vehicles (a broadcast
    /// routed by a vehicle, another system's), dropped.
    pub unroutable: u64,
    /// Messages that could not be sent.
    pub send_errors: u64,
    /// Frames refused by the signing checks (`--signing-key`), by reason.
    pub signing_refused: policy_wire::signing::RefusalCounts,
    /// ONNX Runtime's `Run` with the copy in and out.
    pub inference: LatencyHistogram,
    /// The control tick: observation, inference, checks, HIL_ACTUATOR_CONTROLS encoding (and,
    /// in a run, handing the datagram to the OS).
    pub tick: LatencyHistogram,
    /// The tick's part before the inference: the observations (and stacks) of the links due.
    pub tick_prepare: LatencyHistogram,
    /// The tick's part after the inference: each output's checks, the command's encoding and
    /// (in a run) its send to the OS. With [`Self::tick_prepare`] and [`Self::inference`] it
    /// says where a slow tick spent its time.
    pub tick_output: LatencyHistogram,
    /// Why the run ended (None for a bench).
    pub exit: Option<ExitReason>,
    /// Vehicles served (links).
    pub links: usize,
    /// Vehicles the handshake refused (never commanded).
    pub refused: usize,
    /// Vehicles flown although the handshake found a mismatch (`--allow-mismatch`).
    pub mismatch_allowed: usize,
    /// Policies swapped in during the run (`crate::swap`).
    pub policy_swaps: u64,
    /// For each swap, the index of the first tick the new policy answered (ticks counted from
    /// 0 on the swapped link: the ticks before it were the old policy's).
    pub policy_swap_ticks: Vec<u64>,
    /// Swaps whose model failed a check (the old policy kept flying).
    pub policy_swaps_refused: u64,
    /// MAVLink FTP of the policies directory (`crate::component`): requests served, and those
    /// answered again because the client sent them again (its answer or the request was lost).
    pub ftp_requests: u64,
    pub ftp_resent: u64,
    /// Real time: warm-up inferences before the slots (`crate::scheduler::WARM_UP_LEAD`), not
    /// counted in `inference`.
    pub warm_ups: u64,
}

impl RunReport {
    pub(crate) fn new() -> Self {
        RunReport {
            counters: LinkCounters::default(),
            missed_deadlines: 0,
            timer_slots: 0,
            malformed: 0,
            unroutable: 0,
            send_errors: 0,
            signing_refused: Default::default(),
            inference: LatencyHistogram::new(),
            tick: LatencyHistogram::new(),
            tick_prepare: LatencyHistogram::new(),
            tick_output: LatencyHistogram::new(),
            exit: None,
            links: 1,
            refused: 0,
            mismatch_allowed: 0,
            policy_swaps: 0,
            policy_swap_ticks: Vec::new(),
            policy_swaps_refused: 0,
            ftp_requests: 0,
            ftp_resent: 0,
            warm_ups: 0,
        }
    }

    /// The `name: value` lines printed at exit.
    pub fn figures(&self) -> String {
        let c = &self.counters;
        let mut s = String::new();
        let mut line = |k: &str, v: String| {
            s.push_str(k);
            s.push_str(": ");
            s.push_str(&v);
            s.push('\n');
        };
        line("links", self.links.to_string());
        line("refused", self.refused.to_string());
        line("mismatch_allowed", self.mismatch_allowed.to_string());
        line("ticks", c.ticks.to_string());
        // One per tick with one link; with several, one batched run serves them all.
        line("inferences", self.inference.count().to_string());
        line("missed_deadlines", self.missed_deadlines.to_string());
        line("faults", c.faults.to_string());
        line("states_received", c.states_received.to_string());
        line("inference_p50_us", self.inference.figure(50.0));
        line("inference_p99_us", self.inference.figure(99.0));
        line("tick_p50_us", self.tick.figure(50.0));
        line("tick_p99_us", self.tick.figure(99.0));
        line("tick_prepare_p50_us", self.tick_prepare.figure(50.0));
        line("tick_prepare_p99_us", self.tick_prepare.figure(99.0));
        line("tick_output_p50_us", self.tick_output.figure(50.0));
        line("tick_output_p99_us", self.tick_output.figure(99.0));
        line("timer_slots", self.timer_slots.to_string());
        line("warm_ups", self.warm_ups.to_string());
        line("non_finite_outputs", c.non_finite.to_string());
        line("out_of_range_outputs", c.out_of_range.to_string());
        line("inference_errors", c.inference_errors.to_string());
        line("bad_states", c.bad_states.to_string());
        line("releases", c.releases.to_string());
        line("sensors_received", c.sensors_received.to_string());
        line("missions_loaded", c.missions_loaded.to_string());
        line("malformed_frames", self.malformed.to_string());
        line("unroutable_frames", self.unroutable.to_string());
        line("send_errors", self.send_errors.to_string());
        let r = &self.signing_refused;
        line(
            "signing_refused",
            format!(
                "{} (unsigned {}, bad_signature {}, replayed {}, stale {})",
                r.total(),
                r.unsigned,
                r.bad_signature,
                r.replay,
                r.stale
            ),
        );
        line("policy_swaps", self.policy_swaps.to_string());
        line(
            "policy_swap_ticks",
            if self.policy_swap_ticks.is_empty() {
                "none".to_string()
            } else {
                let t: Vec<String> = self.policy_swap_ticks.iter().map(u64::to_string).collect();
                t.join(",")
            },
        );
        line(
            "policy_swaps_refused",
            self.policy_swaps_refused.to_string(),
        );
        line("ftp_requests", self.ftp_requests.to_string());
        line("ftp_resent", self.ftp_resent.to_string());
        if let Some(e) = self.exit {
            line("exit", e.to_string());
        }
        s
    }
}

impl RunReport {
    /// The `name: value` lines of a bench (only the measured ticks are counted).
    pub fn bench_figures(&self) -> String {
        let c = &self.counters;
        format!(
            "ticks: {}\nfaults: {}\nwarm_ups: {}\ninference_p50_us: {}\ninference_p99_us: {}\ntick_p50_us: {}\ntick_p99_us: {}\ntick_max_us: {:.1}\n",
            self.tick.count(),
            c.faults,
            self.warm_ups,
            self.inference.figure(50.0),
            self.inference.figure(99.0),
            self.tick.figure(50.0),
            self.tick.figure(99.0),
            self.tick.max_us(),
        )
    }
}
