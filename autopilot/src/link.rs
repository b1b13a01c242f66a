//! The autopilot's end of the policy link, as a sans-IO state machine.
//!
//! No sockets and no clock: the driver passes every received message with the time
//! ([`PolicyLink::handle_message`]), calls [`PolicyLink::handle_timeout`] when
//! [`PolicyLink::poll_timeout`] says, asks [`PolicyLink::tick`] for a command when a control
//! tick is due, and sends whatever [`PolicyLink::poll_transmit`] yields. The tests drive it
//! with hand-made messages and a hand-advanced clock.
//!
//! The wire contract (DESIGN.md "Policy link", the sitl side is written against the same):
//! - We are `(S, 191)` (`MAV_COMP_ID_ONBOARD_COMPUTER`) for the vehicle `(S, 1)`. Our
//!   HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, ACTIVE) goes out at 1 Hz
//!   from the start: the vehicle answers the address that last talked to it.
//! - At start, and until acknowledged, `MAV_CMD_SET_MESSAGE_INTERVAL` asks for
//!   HIL_STATE_QUATERNION (id 115) at the control rate.
//! - HOME_POSITION gives the origin of local NED; positions of states and mission items are
//!   converted around it with `mission::Geo` (PX4's map projection), exactly as missions are.
//! - The mission is downloaded with `mission::MissionClient` at start and whenever
//!   MISSION_CURRENT's `total` or `mission_id` changes; MISSION_CURRENT's `seq` is the current
//!   item, hence the current gate.
//! - Each state is answered with HIL_ACTUATOR_CONTROLS echoing its `time_usec`; no command is
//!   sent before there is a state, a home and a mission with a gate at the current item. In
//!   real-time mode a timer tick acts on the newest state only if it has not been answered yet
//!   (the vehicle refuses a repeated `time_usec`) and is at most [`STALE_STATE_MS`] old.
//! - The observation is built from HIL_STATE_QUATERNION alone (attitude, body rates, position,
//!   velocity: what the contract's `VehicleView` holds); HIL_SENSOR is counted, not used.
//! - Every policy output goes through the contract's action check; [`FAULT_RUN_LIMIT`]
//!   consecutive faulty ticks stop the command stream for the rest of the run; the tick that
//!   stops it and every state after it are answered with a release
//!   (`policy_wire::actuator::release`: mode disarmed, controls NaN), so that the vehicle hands
//!   control to its own controller at once instead of flying the last command until its
//!   offboard-loss timeout (PX4 `COM_OF_LOSS_T`, 1 s: issue 16 measured 1.15 s and 73
//!   degrees of tilt), and a STATUSTEXT says so.
//! - A state with non-finite values (the observation had to replace some) is a faulty tick,
//!   as a failed inference is: the last action is held and the fault run grows; it is not
//!   flown on as if it were good.
//! - The pre-flight handshake (`crate::handshake`, issue 17): from the vehicle's first message
//!   on, its airframe parameters, its type and its state interval are read; no command is sent
//!   until they match the model ([`LinkConfig::expect`]). A vehicle of another airframe, or one
//!   that does not describe itself within `handshake::DEADLINE_MS`, is refused for the run:
//!   the link never commands it, tells it once (STATUSTEXT) and goes silent (no heartbeat, so
//!   a lockstep vehicle does not wait for an autopilot that will never answer).
//!   [`LinkConfig::allow_mismatch`] flies anyway, with a warning.

use crate::contract::{
    ACT_DIM, ActionCheck, ModelMetadata, OBS_DIM, ObsStack, ObservationInput, VehicleView,
    action_to_motor_command, write_observation,
};
use crate::handshake::{Handshake, Refusal, StreamCheck};
use crate::runtime::RuntimeError;
use mavlink::MavHeader;
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, HIL_ACTUATOR_CONTROLS_DATA, HIL_STATE_QUATERNION_DATA,
    MavCmd, MavMessage, MavResult, MavSeverity, STATUSTEXT_DATA,
};
use mission::Geo;
use mission::protocol::MissionClient;
use policy_wire::ActuatorCommand;
use std::collections::VecDeque;

/// Who is who on the link (ours `MAV_COMP_ID_ONBOARD_COMPUTER`, the vehicle's
/// `MAV_COMP_ID_AUTOPILOT1`) and the message asked for with `MAV_CMD_SET_MESSAGE_INTERVAL`:
/// the contract both ends share.
pub use policy_wire::ids::{AUTOPILOT_COMPID, HIL_STATE_QUATERNION_ID, VEHICLE_COMPID};
/// Our heartbeat period, ms (MAVLink heartbeat protocol: 1 Hz).
pub const HEARTBEAT_PERIOD_MS: u64 = 1000;
/// The vehicle counts as gone after this long without any message from it, ms (the heartbeat
/// protocol's usual 3 missed heartbeats at 1 Hz).
pub const VEHICLE_TIMEOUT_MS: u64 = 3000;
/// `MAV_CMD_SET_MESSAGE_INTERVAL` is sent again after this long without its COMMAND_ACK (or,
/// once acknowledged, without states: the vehicle may have restarted), ms.
pub const INTERVAL_RETRY_MS: u64 = 1000;
/// Until the vehicle was first heard the request goes out this often instead, ms: a vehicle
/// started just after the autopilot (its port not bound yet, the first datagrams refused)
/// then starts within this long, not a whole [`INTERVAL_RETRY_MS`] later. Bounded: one
/// COMMAND_LONG of 33 bytes per period per link, and only while nothing was heard (MAVSDK
/// retries an unanswered command after 0.5 s, `src/mavsdk/core/mavlink_command_sender.h`,
/// `timeout_s`, but only to a system it has discovered; ours asks first).
pub const FIRST_CONTACT_RETRY_MS: u64 = 100;
/// A failed mission download is tried again after this long, ms.
pub const MISSION_RETRY_MS: u64 = 2000;
/// Consecutive faulty ticks that stop the command stream (`policy_wire::limits`).
pub use policy_wire::limits::FAULT_RUN_LIMIT;
/// In real-time mode a state older than this is not acted on, ms: commanding from a stale
/// state is worse than letting the flight controller's failsafe act.
pub const STALE_STATE_MS: u64 = 500;
/// Fault STATUSTEXTs are sent at most this often, ms (a ground station shows each one).
const FAULT_TEXT_PERIOD_MS: u64 = 1000;

/// How the link runs.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// The vehicle's system id (also ours).
    pub sysid: u8,
    /// Control rate asked of the vehicle, Hz.
    pub rate_hz: f64,
    /// Lockstep: answer every state as it arrives, with the lockstep flag set.
    pub lockstep: bool,
    /// Name of the policy, for the start STATUSTEXT.
    pub policy_name: String,
    /// The model whose airframe the vehicle must be (the handshake, `crate::handshake`);
    /// `None`: no handshake (the link's other tests, the bench).
    pub expect: Option<ModelMetadata>,
    /// Fly a vehicle the handshake refused, with a warning (`--allow-mismatch`).
    pub allow_mismatch: bool,
    /// Observations in the policy's input (the model's `obs_stack`, contract version 2; 1 for
    /// a version-1 model).
    pub obs_stack: usize,
}

/// The handshake's outcome on a link.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Not decided yet.
    Pending,
    /// The vehicle is the model's airframe (or no check was asked for).
    Passed,
    /// It is not, or did not say, and `allow_mismatch` flies it anyway.
    Overridden(Refusal),
    /// It is not, or did not say: never commanded.
    Refused(Refusal),
}

/// What maps a policy input (the observation, or the stack of the last ones: see
/// [`PolicyLink::policy_input`]) to a raw action: the ONNX policy in the binary, anything in
/// tests.
pub trait Actor {
    /// The raw (unchecked) action for one input row.
    fn act(&mut self, input: &[f32]) -> Result<[f32; ACT_DIM], RuntimeError>;
}

impl Actor for crate::runtime::Policy {
    fn act(&mut self, input: &[f32]) -> Result<[f32; ACT_DIM], RuntimeError> {
        self.run(input)
    }
}

pub use stacked::STACK_GAP_PERIODS;

/// Why no command is sent now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Waiting {
    /// No HIL_STATE_QUATERNION yet (or, in real time, none newer than the last answered).
    State,
    /// No HOME_POSITION yet.
    Home,
    /// The mission is not downloaded yet (or could not be converted to gates).
    Mission,
    /// The current mission item is past the last gate (or the mission has none).
    NoGate,
    /// The newest state is older than [`STALE_STATE_MS`] (real-time mode).
    StaleState,
    /// The command stream was stopped after a run of faults.
    Stopped,
    /// The vehicle has not described its airframe yet (the handshake).
    Handshake,
    /// The handshake refused the vehicle: another airframe, or undescribed.
    Refused,
}

impl std::fmt::Display for Waiting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Waiting::State => "waiting for HIL_STATE_QUATERNION",
            Waiting::Home => "waiting for HOME_POSITION",
            Waiting::Mission => "waiting for the mission",
            Waiting::NoGate => "no gate at the current mission item",
            Waiting::StaleState => "newest state is stale",
            Waiting::Stopped => "command stream stopped after a run of faults",
            Waiting::Handshake => "waiting for the vehicle to describe its airframe",
            Waiting::Refused => "vehicle refused: its airframe is not the policy's",
        })
    }
}

/// Counters of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Control ticks that produced a command.
    pub ticks: u64,
    /// Ticks whose policy output had to be corrected (or whose inference failed).
    pub faults: u64,
    /// Non-finite output components replaced.
    pub non_finite: u64,
    /// Finite output components outside `[-1, 1]` clamped.
    pub out_of_range: u64,
    /// Inferences that failed.
    pub inference_errors: u64,
    /// Non-finite state values replaced in observations.
    pub bad_inputs: u64,
    /// Ticks whose state had non-finite values (each a fault).
    pub bad_states: u64,
    /// Releases sent: states answered with "the policy no longer commands".
    pub releases: u64,
    /// HIL_STATE_QUATERNION received from the vehicle.
    pub states_received: u64,
    /// HIL_SENSOR received from the vehicle.
    pub sensors_received: u64,
    /// Missions downloaded and converted to gates.
    pub missions_loaded: u64,
    /// Messages from the vehicle ignored (other systems, or ones we have no use for).
    pub ignored: u64,
}

impl std::ops::AddAssign for LinkCounters {
    /// Sums a fleet's counters.
    fn add_assign(&mut self, o: Self) {
        self.ticks += o.ticks;
        self.faults += o.faults;
        self.non_finite += o.non_finite;
        self.out_of_range += o.out_of_range;
        self.inference_errors += o.inference_errors;
        self.bad_inputs += o.bad_inputs;
        self.bad_states += o.bad_states;
        self.releases += o.releases;
        self.states_received += o.states_received;
        self.sensors_received += o.sensors_received;
        self.missions_loaded += o.missions_loaded;
        self.ignored += o.ignored;
    }
}

/// What one control tick produced.
#[derive(Debug, Clone, PartialEq)]
pub struct TickOutput {
    /// The command to send.
    pub command: HIL_ACTUATOR_CONTROLS_DATA,
    /// What the action check found.
    pub check: ActionCheck,
}

#[derive(Debug, Clone)]
struct StateSample {
    msg: HIL_STATE_QUATERNION_DATA,
    received_ms: u64,
    /// MISSION_CURRENT's `seq` when the state arrived: the gate of the state's own moment. A
    /// MISSION_CURRENT that arrives after it (a gate passed in the next physics step) is for
    /// the next state, whenever the tick happens to read it.
    item: Option<u16>,
}

/// The autopilot's end of the policy link.
#[derive(Debug)]
pub struct PolicyLink {
    cfg: LinkConfig,
    tx: VecDeque<MavMessage>,
    log: VecDeque<String>,
    started: bool,
    next_heartbeat_ms: u64,
    interval_acked: bool,
    next_interval_ms: u64,
    vehicle_last_seen_ms: Option<u64>,
    vehicle_heartbeat: Option<HEARTBEAT_DATA>,
    home: Option<Geo>,
    client: MissionClient,
    /// The (total, mission_id) of MISSION_CURRENT that the loaded or loading mission is for.
    mission_key: Option<(u16, u32)>,
    download_due_ms: Option<u64>,
    raw_items: Option<Vec<mavlink::dialects::common::MISSION_ITEM_INT_DATA>>,
    mission: Option<FollowedMission>,
    current_item: Option<u16>,
    newest: Option<StateSample>,
    last_answered_time_usec: Option<u64>,
    last_action: [f32; ACT_DIM],
    obs: [f32; OBS_DIM],
    /// The policy's input: the last `cfg.obs_stack` observations (`crate::contract::stack`).
    stack: ObsStack,
    /// `time_usec` of the newest state in `stack`.
    stack_time_usec: Option<u64>,
    /// `time_usec` of the state [`PolicyLink::prepare`] built the observation of, until
    /// [`PolicyLink::complete`] answers it.
    prepared: Option<u64>,
    /// The prepared observation replaced non-finite state values.
    prepared_bad: bool,
    fault_run: u32,
    stopped: bool,
    last_fault_text_ms: Option<u64>,
    counters: LinkCounters,
    handshake: Handshake,
    /// The state stream's measured rate (`handshake::StreamCheck`).
    stream: StreamCheck,
    /// Warnings for the operator, always printed by the driver ([`Self::poll_warning`]).
    warnings: VecDeque<String>,
    verdict: Verdict,
    /// Whether [`Self::poll_verdict`] has told the decision.
    verdict_told: bool,
}

/// STATUSTEXT with `text` cut to the field's 50 bytes at a character boundary.
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    let mut end = text.len().min(50);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text[..end].into(),
        id: 0,
        chunk_seq: 0,
    })
}

impl PolicyLink {
    /// The observation of the last tick (the newest frame of what the policy saw).
    pub fn last_observation(&self) -> &[f32; OBS_DIM] {
        &self.obs
    }

    /// `time_usec` of the last state answered.
    pub fn last_answered_time_usec(&self) -> Option<u64> {
        self.last_answered_time_usec
    }

    /// The checked action of the last tick, in `[-1, 1]`.
    pub fn last_action(&self) -> &[f32; ACT_DIM] {
        &self.last_action
    }

    /// A link for `cfg`; nothing is sent until the first [`Self::handle_timeout`] (heartbeat and
    /// the message-interval request); the start STATUSTEXT goes out when the vehicle is first
    /// heard.
    pub fn new(cfg: LinkConfig) -> Self {
        let client = MissionClient::new(cfg.sysid, AUTOPILOT_COMPID, cfg.sysid, VEHICLE_COMPID);
        PolicyLink {
            tx: VecDeque::new(),
            log: VecDeque::new(),
            started: false,
            next_heartbeat_ms: 0,
            interval_acked: false,
            next_interval_ms: 0,
            vehicle_last_seen_ms: None,
            vehicle_heartbeat: None,
            home: None,
            client,
            mission_key: None,
            download_due_ms: None,
            raw_items: None,
            mission: None,
            current_item: None,
            newest: None,
            last_answered_time_usec: None,
            last_action: [0.0; ACT_DIM],
            obs: [0.0; OBS_DIM],
            stack: ObsStack::new(cfg.obs_stack),
            stack_time_usec: None,
            prepared: None,
            prepared_bad: false,
            fault_run: 0,
            stopped: false,
            last_fault_text_ms: None,
            counters: LinkCounters::default(),
            handshake: Handshake::default(),
            stream: StreamCheck::default(),
            warnings: VecDeque::new(),
            verdict: if cfg.expect.is_some() {
                Verdict::Pending
            } else {
                Verdict::Passed
            },
            verdict_told: true,
            cfg,
        }
    }

    /// The handshake's outcome so far.
    pub fn verdict(&self) -> &Verdict {
        &self.verdict
    }

    /// The handshake's decision, once, when it has been made (for the driver to print).
    pub fn poll_verdict(&mut self) -> Option<&Verdict> {
        if self.verdict_told {
            return None;
        }
        self.verdict_told = true;
        Some(&self.verdict)
    }

    /// The next warning for the operator (the driver prints it whatever `--quiet` says).
    pub fn poll_warning(&mut self) -> Option<String> {
        self.warnings.pop_front()
    }

    /// Whether the handshake refused the vehicle (the link never commands it).
    pub fn is_refused(&self) -> bool {
        matches!(self.verdict, Verdict::Refused(_))
    }

    /// What the vehicle said in the handshake, and how many requests it took.
    pub fn handshake(&self) -> &Handshake {
        &self.handshake
    }

    /// Decides the handshake when everything is in or the deadline passed.
    fn decide(&mut self, now_ms: u64) {
        if self.verdict != Verdict::Pending
            || !self.handshake.started()
            || !(self.handshake.complete() || self.handshake.expired(now_ms))
        {
            return;
        }
        let Some(model) = self.cfg.expect.as_ref() else {
            return;
        };
        let result = crate::handshake::compare(
            model,
            self.cfg.rate_hz,
            self.cfg.sysid,
            self.handshake.says(),
        );
        let preset = model.preset.clone();
        self.verdict = match result {
            Ok(()) => {
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("autopilot: airframe matches the policy ({preset})"),
                );
                Verdict::Passed
            }
            Err(r) if self.cfg.allow_mismatch => {
                self.tx.push_back(statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("autopilot: airframe mismatch ({preset}), flying"),
                ));
                Verdict::Overridden(r)
            }
            Err(r) => {
                // Short for the vehicle's STATUSTEXT; the whole text is the driver's to print.
                self.tx.push_back(statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("autopilot: refused, airframe is not {preset}"),
                ));
                Verdict::Refused(r)
            }
        };
        self.verdict_told = false;
    }

    /// The link's configuration.
    pub fn config(&self) -> &LinkConfig {
        &self.cfg
    }

    /// The header of everything we send (sequence numbers are the driver's).
    pub fn header(&self) -> MavHeader {
        MavHeader {
            system_id: self.cfg.sysid.into(),
            component_id: AUTOPILOT_COMPID,
            sequence: 0,
        }
    }

    /// Counters so far.
    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    /// Whether the command stream was stopped after a run of faults.
    pub fn is_stopped(&self) -> bool {
        self.stopped
    }

    /// Whether the vehicle has been heard and then went silent for [`VEHICLE_TIMEOUT_MS`].
    pub fn vehicle_lost(&self, now_ms: u64) -> bool {
        self.vehicle_last_seen_ms
            .is_some_and(|t| now_ms.saturating_sub(t) >= VEHICLE_TIMEOUT_MS)
    }

    /// Whether anything has been heard from the vehicle.
    pub fn vehicle_seen(&self) -> bool {
        self.vehicle_last_seen_ms.is_some()
    }

    /// The vehicle's last HEARTBEAT.
    pub fn vehicle_heartbeat(&self) -> Option<&HEARTBEAT_DATA> {
        self.vehicle_heartbeat.as_ref()
    }

    /// The home position (origin of local NED), once known.
    pub fn home(&self) -> Option<Geo> {
        self.home
    }

    /// Whether a state waits for its answer (lockstep mode: tick now).
    pub fn state_pending(&self) -> bool {
        match (&self.newest, self.last_answered_time_usec) {
            (Some(s), Some(t)) => s.msg.time_usec != t,
            (Some(_), None) => true,
            _ => false,
        }
    }

    /// Why a tick at `now_ms` would send nothing (`None`: it would send a command).
    pub fn waiting(&self, now_ms: u64) -> Option<Waiting> {
        if self.stopped {
            return Some(Waiting::Stopped);
        }
        if self.is_refused() {
            return Some(Waiting::Refused);
        }
        let Some(s) = &self.newest else {
            return Some(Waiting::State);
        };
        if self.home.is_none() {
            return Some(Waiting::Home);
        }
        if self.mission.is_none() {
            return Some(Waiting::Mission);
        }
        if self.state_gate().is_none() {
            return Some(Waiting::NoGate);
        }
        if self.verdict == Verdict::Pending {
            return Some(Waiting::Handshake);
        }
        if !self.state_pending() {
            return Some(Waiting::State);
        }
        if !self.cfg.lockstep && now_ms.saturating_sub(s.received_ms) > STALE_STATE_MS {
            return Some(Waiting::StaleState);
        }
        None
    }

    /// Queues a STATUSTEXT (cut to 50 bytes) and keeps the full text for [`Self::poll_log`].
    fn say(&mut self, severity: MavSeverity, text: &str) {
        self.tx.push_back(statustext(severity, text));
        self.log.push_back(text.to_string());
    }

    /// The next line of the link's log: every STATUSTEXT it sent, uncut.
    pub fn poll_log(&mut self) -> Option<String> {
        self.log.pop_front()
    }

    /// The next message to send.
    pub fn poll_transmit(&mut self) -> Option<MavMessage> {
        self.tx.pop_front()
    }

    /// When [`Self::handle_timeout`] must next be called, ms.
    pub fn poll_timeout(&self) -> u64 {
        if self.is_refused() {
            // Silent for the rest of the run: nothing to time.
            return u64::MAX;
        }
        let mut t = self.next_heartbeat_ms;
        if self.verdict == Verdict::Pending
            && let Some(h) = self.handshake.poll_timeout()
        {
            t = t.min(h);
        }
        if !self.interval_acked || self.vehicle_seen() {
            t = t.min(self.next_interval_ms);
        }
        if let Some(d) = self.download_due_ms {
            t = t.min(d);
        }
        if let Some(d) = self.client.poll_timeout() {
            t = t.min(d);
        }
        if let Some(seen) = self.vehicle_last_seen_ms {
            t = t.min(seen + VEHICLE_TIMEOUT_MS);
        }
        t
    }

    fn heartbeat(&self) -> MavMessage {
        MavMessage::HEARTBEAT(policy_wire::heartbeat::autopilot())
    }

    fn set_interval(&self) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: HIL_STATE_QUATERNION_ID as f32,
            // MAV_CMD_SET_MESSAGE_INTERVAL param2: interval in us.
            param2: (1e6 / self.cfg.rate_hz) as f32,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            // param7 = 0: the stream goes to the address that asked (the "requestor").
            param7: 0.0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: self.cfg.sysid,
            target_component: VEHICLE_COMPID,
            confirmation: 0,
        })
    }

    /// Advances the timers to `now_ms`: heartbeat, the message-interval request, the mission
    /// download and its retries. The first call also sends the start messages.
    pub fn handle_timeout(&mut self, now_ms: u64) {
        if self.is_refused() {
            return;
        }
        if self.verdict == Verdict::Pending {
            self.handshake.handle_timeout(
                now_ms,
                self.cfg.sysid,
                self.interval_acked,
                &mut self.tx,
            );
            self.decide(now_ms);
            if self.is_refused() {
                return;
            }
        }
        if !self.started {
            self.started = true;
            self.next_heartbeat_ms = now_ms;
            self.next_interval_ms = now_ms;
        }
        // The interval request goes before the heartbeat: a vehicle in lockstep that starts its
        // clock when it first hears the autopilot then streams at the policy's rate from its
        // first state on, and a lockstep flight does not depend on which of the two datagrams
        // the vehicle read before its first step.
        if now_ms >= self.next_interval_ms {
            // Before the ack: retry. After it: ask again only if states stopped while the
            // vehicle still talks (it restarted and forgot the interval).
            let states_stale = self
                .newest
                .as_ref()
                .is_none_or(|s| now_ms.saturating_sub(s.received_ms) >= INTERVAL_RETRY_MS);
            if !self.interval_acked || (self.vehicle_seen() && states_stale) {
                self.tx.push_back(self.set_interval());
            }
            self.next_interval_ms = now_ms
                + if self.vehicle_seen() {
                    INTERVAL_RETRY_MS
                } else {
                    FIRST_CONTACT_RETRY_MS
                };
        }
        if now_ms >= self.next_heartbeat_ms {
            self.tx.push_back(self.heartbeat());
            self.next_heartbeat_ms = now_ms + HEARTBEAT_PERIOD_MS;
        }
        self.client.handle_timeout(now_ms);
        if let Some(due) = self.download_due_ms
            && now_ms >= due
        {
            self.start_download(now_ms);
        }
        self.drain_client(now_ms);
    }

    /// Feeds one message received at `now_ms`. Only the vehicle `(S, 1)` is listened to.
    pub fn handle_message(&mut self, now_ms: u64, header: &MavHeader, msg: &MavMessage) {
        if header.system_id != u32::from(self.cfg.sysid) || header.component_id != VEHICLE_COMPID {
            self.counters.ignored += 1;
            return;
        }
        if self.vehicle_last_seen_ms.is_none() {
            // The start text goes out when the vehicle is first heard: before that nobody may
            // be listening (a vehicle answers whoever talked to it last).
            self.say(
                MavSeverity::MAV_SEVERITY_INFO,
                &format!(
                    "autopilot: policy {} loaded, {} Hz",
                    self.cfg.policy_name,
                    trim_float(self.cfg.rate_hz)
                ),
            );
        }
        self.vehicle_last_seen_ms = Some(now_ms);
        if self.is_refused() {
            return;
        }
        if self.verdict == Verdict::Pending {
            self.handshake.start(now_ms);
            let taken = self.handshake.handle_message(msg);
            self.decide(now_ms);
            if taken || self.is_refused() {
                return;
            }
        }
        let (sys, comp) = (self.cfg.sysid, VEHICLE_COMPID);
        match msg {
            MavMessage::HEARTBEAT(h) => {
                self.vehicle_heartbeat = Some(h.clone());
            }
            MavMessage::HIL_STATE_QUATERNION(s) => {
                self.counters.states_received += 1;
                // Measured from the acknowledgement of our interval on: before it the vehicle
                // streams at its own default rate.
                if self.cfg.expect.is_some()
                    && self.interval_acked
                    && let Some(w) = self.stream.observe(s.time_usec, self.cfg.rate_hz)
                {
                    self.say(MavSeverity::MAV_SEVERITY_WARNING, &w);
                    self.warnings.push_back(w);
                }
                if self.stopped {
                    self.release(s.time_usec);
                }
                self.newest = Some(StateSample {
                    msg: s.clone(),
                    received_ms: now_ms,
                    item: self.current_item,
                });
            }
            MavMessage::HIL_SENSOR(_) => {
                self.counters.sensors_received += 1;
            }
            MavMessage::HOME_POSITION(h) => {
                let geo = policy_wire::home::decode(h);
                if geo.is_valid() && self.home != Some(geo) {
                    self.home = Some(geo);
                    self.rebuild_mission(false);
                }
            }
            MavMessage::COMMAND_ACK(a)
                if a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && a.target_system == self.cfg.sysid =>
            {
                if a.result == MavResult::MAV_RESULT_ACCEPTED {
                    if !self.interval_acked {
                        self.stream = StreamCheck::default();
                    }
                    self.interval_acked = true;
                    self.handshake.interval_acked(now_ms);
                } else if !self.interval_acked {
                    self.say(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("autopilot: message interval refused: {:?}", a.result),
                    );
                    // Keep asking at the retry period: the vehicle may accept later.
                }
            }
            MavMessage::MISSION_CURRENT(m) => {
                if self.current_item != Some(m.seq) && self.current_item.is_some() {
                    self.say(
                        MavSeverity::MAV_SEVERITY_INFO,
                        &format!("autopilot: current mission item {}", m.seq),
                    );
                }
                self.current_item = Some(m.seq);
                let key = (m.total, m.mission_id);
                if self.mission_key != Some(key) {
                    self.mission_key = Some(key);
                    self.mission = None;
                    self.raw_items = None;
                    if self.client.is_busy() {
                        // A download of the old plan is in flight: drop it, fetch the new one.
                        self.client.cancel();
                        // cancel() reports Done(Err(cancelled)); not a failure to announce.
                        while self.client.poll_event().is_some() {}
                    }
                    self.start_download(now_ms);
                }
                self.client.handle_message(now_ms, sys, comp, msg);
            }
            _ => {
                if !self.client.handle_message(now_ms, sys, comp, msg) {
                    self.counters.ignored += 1;
                }
            }
        }
        self.drain_client(now_ms);
    }

    /// Queues the release answering the state stamped `time_usec`: the policy no longer
    /// commands (see the module docs).
    fn release(&mut self, time_usec: u64) {
        self.counters.releases += 1;
        self.tx.push_back(MavMessage::HIL_ACTUATOR_CONTROLS(
            policy_wire::actuator::release(time_usec, self.cfg.lockstep),
        ));
    }

    /// One control tick at `now_ms`: observation of the newest state, inference, checks, and
    /// the HIL_ACTUATOR_CONTROLS answering that state. `None` when nothing is to be sent (see
    /// [`Self::waiting`]). The path allocates nothing.
    pub fn tick<A: Actor + ?Sized>(&mut self, now_ms: u64, actor: &mut A) -> Option<TickOutput> {
        if !self.prepare(now_ms) {
            return None;
        }
        let raw = actor.act(self.policy_input());
        self.complete(now_ms, raw)
    }

    /// The first half of a tick, for callers that run one inference for many links (batch
    /// inference): builds the observation of the newest state into
    /// [`Self::last_observation`] and returns true when a command is due (false: see
    /// [`Self::waiting`]). The policy's output for it goes to [`Self::complete`].
    pub fn prepare(&mut self, now_ms: u64) -> bool {
        self.prepared = None;
        if self.waiting(now_ms).is_some() {
            return false;
        }
        let (Some(state), Some(home), Some(mission), Some(gate)) = (
            self.newest.as_ref(),
            self.home,
            self.mission.as_ref(),
            self.state_gate(),
        ) else {
            return false;
        };
        let current = mission.gates[gate];
        // The contract: the next gate, or the current one again when it is the last.
        let next = mission.gates.get(gate + 1).copied().unwrap_or(current);
        let time_usec = state.msg.time_usec;
        let input = ObservationInput {
            vehicle: vehicle_view(&home, &state.msg),
            current,
            next,
            last_action: self.last_action,
        };
        let bad = write_observation(&input, &mut self.obs);
        self.counters.bad_inputs += bad as u64;
        self.push_stack(time_usec);
        self.prepared = Some(time_usec);
        self.prepared_bad = bad > 0;
        true
    }

    /// The second half of a tick: `raw` is the policy's output for the observation
    /// [`Self::prepare`] built (or the inference's error); checks it and returns the
    /// HIL_ACTUATOR_CONTROLS that answers the state. `None` without a prepared observation,
    /// or when the command stream stops.
    pub fn complete(
        &mut self,
        now_ms: u64,
        raw: Result<[f32; ACT_DIM], RuntimeError>,
    ) -> Option<TickOutput> {
        let time_usec = self.prepared.take()?;
        let bad_state = std::mem::take(&mut self.prepared_bad);
        let checked = match raw {
            // An output computed from a non-finite state is not flown, however it looks.
            Ok(raw) if !bad_state => action_to_motor_command(&raw, &self.last_action),
            r => {
                // A failed inference (or a bad state) is a fault of every component: hold
                // the last action.
                if r.is_err() {
                    self.counters.inference_errors += 1;
                }
                let mut c = action_to_motor_command(&self.last_action, &self.last_action);
                c.check.non_finite = ACT_DIM as u8;
                c
            }
        };
        if bad_state {
            self.counters.bad_states += 1;
        }
        self.last_answered_time_usec = Some(time_usec);
        self.last_action = checked.action;
        if checked.check.is_fault() {
            self.counters.faults += 1;
            self.counters.non_finite += u64::from(checked.check.non_finite);
            self.counters.out_of_range += u64::from(checked.check.out_of_range);
            self.fault_run += 1;
            if self.fault_run >= FAULT_RUN_LIMIT {
                self.stopped = true;
                self.say(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("autopilot: {FAULT_RUN_LIMIT} faults in a row, commands stopped"),
                );
                self.release(time_usec);
                return None;
            }
            let due = self
                .last_fault_text_ms
                .is_none_or(|t| now_ms.saturating_sub(t) >= FAULT_TEXT_PERIOD_MS);
            if due {
                self.last_fault_text_ms = Some(now_ms);
                self.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &if bad_state {
                        "autopilot: fault: non-finite state".to_string()
                    } else {
                        format!(
                            "autopilot: fault: {} NaN/inf, {} out of range",
                            checked.check.non_finite, checked.check.out_of_range
                        )
                    },
                );
            }
        } else {
            self.fault_run = 0;
        }
        self.counters.ticks += 1;
        Some(TickOutput {
            command: policy_wire::actuator::encode(&ActuatorCommand {
                time_us: time_usec,
                motors: checked.motor_command,
                lockstep: self.cfg.lockstep,
            }),
            check: checked.check,
        })
    }
}

/// The vehicle's state in local NED around `home` (HIL_STATE_QUATERNION units: lat/lon
/// degE7, alt mm AMSL, velocity cm/s NED, rates rad/s body FRD).
pub fn vehicle_view(home: &Geo, s: &HIL_STATE_QUATERNION_DATA) -> VehicleView {
    let d = policy_wire::state::decode(home, s);
    VehicleView {
        pos_ned_m: d.pos_ned_m,
        vel_ned_m_s: d.vel_ned_m_s,
        q_wxyz: d.q_wxyz,
        omega_frd_rad_s: d.omega_frd_rad_s,
    }
}

/// `100` rather than `100.0`, `62.5` as is.
fn trim_float(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        format!("{}", x as i64)
    } else {
        format!("{x}")
    }
}

mod followed;
mod stacked;
mod swapped;
use followed::FollowedMission;

#[cfg(test)]
mod tests;
