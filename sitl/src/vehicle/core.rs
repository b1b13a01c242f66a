#![allow(deprecated)] // SET_MODE, REQUEST_AUTOPILOT_CAPABILITIES, PROTOCOL_VERSION: still sent by ground stations

//! The emulated flight controller as a sans-IO state machine ([`Vehicle`]).
//!
//! The driver (`sitl` binary, tests) moves bytes and time in and out:
//! [`Vehicle::handle_datagram`] for every datagram of either link, [`Vehicle::step`] to
//! advance the physics by one fixed step, [`Vehicle::handle_wall_time`] for the wall-clock
//! work of the ground-station link, and [`Vehicle::poll_transmit`] for what to send. The
//! vehicle never reads a clock and never touches a socket (STYLE.md, "sans-IO").
//!
//! Two clocks: simulation time (`sim_us`, advanced only by [`Vehicle::step`]) drives the
//! physics, the controller, the policy link and the failsafes of the flight; wall time
//! (`wall_us`, given by the driver) drives the ground-station link: its telemetry rates, its
//! heartbeat-loss detection and its mission-protocol timeouts. With `--speed 50` or
//! `--lockstep` a ground station therefore sees ordinary rates and timeouts, which is what
//! PX4 achieves by scaling those timeouts with its speed factor.

use std::collections::VecDeque;

use mavlink::MessageData;
use mavlink::dialects::common::*;
use mission::items::vehicle_check;
use mission::{Geo, Mission, MissionServer, Progress, ServerEvent, StepOutcome, World};
use nalgebra::Vector3;

use super::battery::Battery;
use super::controller::{Controller, Gains, Output, Setpoint, preset_tuning, yaw_of};
use super::failsafe::{self, Action, Failsafe, Reason};
use super::guidance;
use super::land_detector::{LandDetector, Sample};
use super::modes::FlightMode;
use super::params::{DEFS, ParamStore, id_to_str, index_of};
use super::policy_link::PolicyLink;
use super::telemetry::{self, Streams};
use super::wire::{LinkStats, decode_datagram, encode_v2};
use crate::physics::contact::{self, Contact, CrashKind};
use crate::physics::{ModelKind, Preset, Quadcopter, SensorNoise, Sensors, State};

/// Which link a datagram came from or goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// The ground station's (`--udp`, 14550).
    Gcs,
    /// The autopilot's (`--autopilot-port`, 14540).
    Policy,
}

/// Our component id (MAV_COMP_ID_AUTOPILOT1).
pub const COMP_ID: u8 = 1;
/// Default physics rate (Hz): PX4 SITL steps its simulator at 250 Hz-1 kHz; 1 kHz keeps the
/// Crazyflie's fast motor dynamics (tau 15 ms in its preset) well resolved for RK4.
pub const DEFAULT_PHYSICS_RATE_HZ: u32 = 1000;
/// Default control rate of the policy link (Hz); the autopilot may ask for another one with
/// SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION).
pub const DEFAULT_CONTROL_RATE_HZ: u32 = 100;
/// The own controller runs every this many physics steps: 125 Hz at 1 kHz physics. PX4 runs
/// its rate loop at the gyro rate (250-1000 Hz) and its position loop at 50 Hz; one 125 Hz
/// cascade keeps a 16-vehicle fleet fast and is stable for both presets (controller tests).
const CONTROLLER_DECIMATION: u64 = 8;
/// Lockstep waits at most this long (wall) for the autopilot's answer before it steps on
/// (an autopilot that died; its loss failsafe then follows in simulation time).
pub const LOCKSTEP_WAIT_US: u64 = 500_000;
/// The policy peer counts as present while it was heard within this wall time (three of
/// its 1 Hz heartbeats).
const POLICY_PRESENT_US: u64 = 3_000_000;
/// Take-off point of a mission flown from the ground: the mission crate's
/// [`mission::mission::TAKEOFF_POINT_NED_M`] height above home.
const MISSION_TAKEOFF_HEIGHT_M: f64 = 2.0;
/// A mission's climb ends (and the gates begin) below this speed, m/s (design choice: a
/// calm hand-over to the policy; the own controller settles within about a second).
const CLIMB_SETTLED_SPEED_M_S: f64 = 0.5;
/// ... and below this body rate, rad/s.
const CLIMB_SETTLED_RATE_RAD_S: f64 = 0.5;

/// How a vehicle is built.
#[derive(Debug, Clone)]
pub struct Config {
    /// MAVLink system id (1..=255).
    pub sysid: u8,
    pub preset: Preset,
    pub model: ModelKind,
    pub world: World,
    /// Geodetic home (and the start position).
    pub home: Geo,
    /// Start position relative to home, NED (m); multi-vehicle fleets spread out.
    pub start_ned_m: Vector3<f64>,
    /// Seed of the sensor noise.
    pub seed: u64,
    pub physics_rate_hz: u32,
    pub control_rate_hz: u32,
    pub noise: SensorNoise,
    /// A mission loaded at start (`--mission`).
    pub mission: Option<Mission>,
    /// Whether physics waits for the autopilot's answers (`--lockstep`).
    pub lockstep: bool,
    /// Lockstep: hold the simulation at its start until an autopilot has been heard on the
    /// policy link (`--wait-for-policy`), so an unattended run (`--auto-start`) is flown by
    /// the policy from its first step instead of racing ahead before the autopilot is up.
    pub wait_for_policy: bool,
}

impl Config {
    /// A vehicle of `preset` at `home` in `world` with the defaults of the `sitl` binary.
    pub fn new(sysid: u8, preset: Preset, world: World, home: Geo) -> Config {
        Config {
            sysid,
            preset,
            model: ModelKind::RigidBody,
            world,
            home,
            start_ned_m: Vector3::zeros(),
            seed: u64::from(sysid),
            physics_rate_hz: DEFAULT_PHYSICS_RATE_HZ,
            control_rate_hz: DEFAULT_CONTROL_RATE_HZ,
            noise: SensorNoise::default(),
            mission: None,
            lockstep: false,
            wait_for_policy: false,
        }
    }
}

/// What the navigator of the own controller is doing (the sub-states of the auto modes).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Nav {
    /// Hold a position and yaw.
    Hold { pos: Vector3<f64>, yaw: f64 },
    /// Climb vertically to `z` (NED down, m), then `then`.
    Climb {
        xy: [f64; 2],
        z: f64,
        yaw: f64,
        then: AfterClimb,
    },
    /// Fly to a point at its height, then `then`.
    Goto {
        pos: Vector3<f64>,
        yaw: f64,
        then: AfterGoto,
    },
    /// Descend to the ground at the landing speed.
    Descend { xy: [f64; 2], yaw: f64 },
    /// Fly the mission's gates (own controller) from the next one on.
    Gates,
    /// On the ground, disarmed or idling.
    Idle,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum AfterClimb {
    Hold,
    Gates,
    RtlGoHome,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum AfterGoto {
    Hold,
    Land,
}

/// Counters a driver prints on exit.
#[derive(Debug, Clone, Copy, Default)]
pub struct VehicleStats {
    pub gcs: LinkStats,
    pub policy: LinkStats,
    pub policy_accepted: u64,
    pub policy_rejected: u64,
    pub steps: u64,
    pub steps_flown_by_policy: u64,
    pub gates_passed: u64,
    pub gates_passed_by_policy: u64,
    pub crashes: u64,
    pub lockstep_timeouts: u64,
    /// Missions flown to their last gate.
    pub missions_completed: u64,
    /// Simulation time from MISSION_START (or arming in Mission mode) to the last gate of
    /// the latest completed mission, s.
    pub last_mission_time_s: f64,
}

/// The flight controller.
pub struct Vehicle {
    sysid: u8,
    quad: Quadcopter,
    fixed: crate::physics::FixedStep,
    state: State,
    prev_pos: Vector3<f64>,
    sensors: Sensors,
    battery: Battery,
    land: LandDetector,
    landed: bool,
    ctrl: Controller,
    ctrl_out: Output,
    gains: Gains,
    params: ParamStore,
    hot: Hot,
    failsafe: Failsafe,
    world: World,
    lockstep: bool,
    wait_for_policy: bool,

    mode: FlightMode,
    nav: Nav,
    armed: bool,
    armed_at_us: u64,
    landed_since_us: Option<u64>,
    crashed: bool,
    gps_failed: bool,

    sim_us: u64,
    step_us: u64,
    step_count: u64,
    home: Geo,
    home_set: bool,

    gcs_mission: MissionServer,
    policy_mission: MissionServer,
    mission: Option<Mission>,
    /// Item index of each gate of `mission`.
    gate_items: Vec<u16>,
    progress: Progress,
    mission_running: bool,
    mission_started_us: u64,

    policy: PolicyLink,
    control_period_us: u64,
    next_state_us: u64,
    next_policy_slow_us: u64,
    policy_heard_wall_us: Option<u64>,
    policy_flying: bool,
    /// Wall time at which lockstep began waiting for an answer.
    waiting_since_wall_us: Option<u64>,

    gcs_heard_wall_us: Option<u64>,
    wall_us: u64,
    streams: Streams,

    out: VecDeque<(Link, Vec<u8>)>,
    seq: [u8; 2],
    stats: VehicleStats,
    uid: u64,
}

impl Vehicle {
    /// A disarmed vehicle on the ground at its start position.
    pub fn new(cfg: Config) -> Vehicle {
        let tuning = preset_tuning(&cfg.preset);
        let params = ParamStore::new(&tuning);
        let gains = Gains::from_params(&params);
        let quad = Quadcopter::new(cfg.preset.clone(), cfg.model);
        let mut state = State::landed(cfg.start_ned_m, 0.0);
        state.pos_ned_m.z = 0.0;
        let sensors = Sensors::new(cfg.noise, cfg.seed, cfg.home.alt_m);
        let mut battery = Battery::new(
            params.i("BAT1_N_CELLS").max(1) as u32,
            f64::from(params.f("BAT1_CAPACITY")),
            f64::from(params.f("BAT1_V_CHARGED")),
            f64::from(params.f("BAT1_V_EMPTY")),
        );
        battery.min_remaining = f64::from(params.f("SIM_BAT_MIN_PCT")) / 100.0;
        let physics_rate = cfg.physics_rate_hz.clamp(50, 10_000);
        let step_us = 1_000_000 / u64::from(physics_rate);
        let control_period_us = control_period_us(cfg.control_rate_hz, step_us);
        let mut v = Vehicle {
            sysid: cfg.sysid,
            ctrl: Controller::new(&cfg.preset),
            ctrl_out: Output {
                cmd: [0.0; 4],
                thrust_n: 0.0,
                thrust_over_hover: 0.0,
            },
            fixed: quad.fixed_step(step_us as f64 * 1e-6),
            quad,
            prev_pos: state.pos_ned_m,
            state,
            sensors,
            battery,
            land: LandDetector::default(),
            landed: true,
            gains,
            hot: Hot::from(&params),
            params,
            failsafe: Failsafe::default(),
            world: cfg.world,
            lockstep: cfg.lockstep,
            wait_for_policy: cfg.wait_for_policy,
            mode: FlightMode::Hold,
            nav: Nav::Idle,
            armed: false,
            armed_at_us: 0,
            landed_since_us: None,
            crashed: false,
            gps_failed: false,
            sim_us: 0,
            step_us,
            step_count: 0,
            home: cfg.home,
            home_set: true,
            gcs_mission: MissionServer::new(cfg.sysid, COMP_ID).with_item_check(vehicle_check),
            policy_mission: MissionServer::new(cfg.sysid, COMP_ID).with_item_check(vehicle_check),
            mission: None,
            gate_items: Vec::new(),
            progress: Progress::new(),
            mission_running: false,
            mission_started_us: 0,
            policy: PolicyLink::new(control_period_us),
            control_period_us,
            next_state_us: 0,
            next_policy_slow_us: 0,
            policy_heard_wall_us: None,
            policy_flying: false,
            waiting_since_wall_us: None,
            gcs_heard_wall_us: None,
            wall_us: 0,
            streams: Streams::px4_normal(),
            out: VecDeque::new(),
            seq: [0; 2],
            stats: VehicleStats::default(),
            uid: 0x5349_544c_0000_0000 ^ (u64::from(cfg.sysid) << 8) ^ cfg.seed,
        };
        if let Some(m) = cfg.mission {
            // A loaded mission is served on both links; every item is a gate.
            let items = mission::mission_to_items(&m);
            v.gate_items = (0..items.len() as u16).collect();
            v.gcs_mission
                .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone());
            v.policy_mission
                .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items);
            v.mission = Some(m);
        }
        v
    }

    // --------------------------------------------------------------------------------
    // Accessors
    // --------------------------------------------------------------------------------

    pub fn sysid(&self) -> u8 {
        self.sysid
    }
    pub fn state(&self) -> &State {
        &self.state
    }
    pub fn mode(&self) -> FlightMode {
        self.mode
    }
    pub fn armed(&self) -> bool {
        self.armed
    }
    pub fn landed(&self) -> bool {
        self.landed
    }
    pub fn crashed(&self) -> bool {
        self.crashed
    }
    pub fn sim_us(&self) -> u64 {
        self.sim_us
    }
    pub fn step_us(&self) -> u64 {
        self.step_us
    }
    pub fn home(&self) -> Geo {
        self.home
    }
    pub fn stats(&self) -> VehicleStats {
        let mut s = self.stats;
        s.policy_accepted = self.policy.accepted;
        s.policy_rejected = self.policy.rejections.total();
        s
    }
    pub fn params(&self) -> &ParamStore {
        &self.params
    }
    pub fn mission(&self) -> Option<&Mission> {
        self.mission.as_ref()
    }
    pub fn next_gate(&self) -> usize {
        self.progress.next_gate()
    }
    /// Whether the policy's commands drive the motors right now.
    pub fn policy_flying(&self) -> bool {
        self.policy_flying
    }
    /// The control period of the policy link (us of simulation time).
    pub fn control_period_us(&self) -> u64 {
        self.control_period_us
    }

    /// Arms and starts the loaded mission, as a ground station's "arm, start mission" does
    /// (`sitl --auto-start`, for unattended runs and benchmarks). Returns the refusal, if any.
    pub fn arm_and_start_mission(&mut self) -> Result<(), String> {
        if self.mission.is_none() {
            return Err("no mission loaded".into());
        }
        if self.arm(false) != MavResult::MAV_RESULT_ACCEPTED {
            return Err(self
                .prearm_failure()
                .unwrap_or_else(|| "arming refused".into()));
        }
        match self.request_mode(FlightMode::Mission) {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            r => Err(format!("mission start refused: {r:?}")),
        }
    }

    /// Whether the mission has been flown to its last gate and the vehicle is holding, landed
    /// or crashed (nothing more will happen without a ground station).
    pub fn finished(&self) -> bool {
        self.crashed || (self.stats.missions_completed > 0 && !self.mission_running)
    }

    /// Whether the physics may advance now: in lockstep with a present autopilot, only once
    /// it answered the newest state (or after [`LOCKSTEP_WAIT_US`] of wall time), so that a
    /// lockstep flight is the same flight on any machine.
    pub fn can_step(&mut self, wall_us: u64) -> bool {
        if self.lockstep && self.wait_for_policy && self.policy_heard_wall_us.is_none() {
            return false;
        }
        if !self.lockstep || !self.policy_present(wall_us) || self.policy.latest_answered() {
            self.waiting_since_wall_us = None;
            return true;
        }
        // No step until the answer is in, as PX4's lockstep waits for the actuator controls
        // after each sensor message: the answer to the state of time t then drives the motors
        // from the step after t on, whatever the wall time it took. (Stepping on to the next
        // state while the answer travelled made a flight depend on the machine's load.)
        let since = *self.waiting_since_wall_us.get_or_insert(wall_us);
        if wall_us.saturating_sub(since) > LOCKSTEP_WAIT_US {
            self.stats.lockstep_timeouts += 1;
            self.waiting_since_wall_us = None;
            return true;
        }
        false
    }

    fn policy_present(&self, wall_us: u64) -> bool {
        matches!(self.policy_heard_wall_us, Some(t) if wall_us.saturating_sub(t) < POLICY_PRESENT_US)
    }

    // --------------------------------------------------------------------------------
    // Input
    // --------------------------------------------------------------------------------

    /// One datagram from `link` at wall time `wall_us`. Malformed frames are dropped and
    /// counted (see [`VehicleStats`]); never fails. Returns the raw bytes of every frame
    /// decoded (for telemetry logs).
    pub fn handle_datagram(&mut self, link: Link, wall_us: u64, bytes: &[u8]) -> Vec<Vec<u8>> {
        self.wall_us = self.wall_us.max(wall_us);
        let stats = match link {
            Link::Gcs => &mut self.stats.gcs,
            Link::Policy => &mut self.stats.policy,
        };
        let before = stats.malformed_datagrams;
        let frames = decode_datagram(bytes, stats);
        let malformed = stats.malformed_datagrams > before;
        let total_malformed = stats.malformed_datagrams;
        if malformed && total_malformed.is_power_of_two() {
            // Tell the operator, without flooding: on the 1st, 2nd, 4th, 8th... bad datagram.
            let which = if link == Link::Gcs { "GCS" } else { "policy" };
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("{which} link: {total_malformed} malformed datagrams dropped"),
            );
        }
        let mut raws = Vec::with_capacity(frames.len());
        for f in frames {
            let sys = f.header.system_id as u8;
            let comp = f.header.component_id;
            raws.push(f.raw);
            if sys == self.sysid && comp == COMP_ID {
                continue; // our own echo
            }
            match link {
                Link::Gcs => self.handle_gcs(wall_us, sys, comp, &f.msg),
                Link::Policy => self.handle_policy(wall_us, sys, comp, &f.msg),
            }
        }
        raws
    }

    fn handle_gcs(&mut self, wall_us: u64, sys: u8, comp: u8, msg: &MavMessage) {
        if let MavMessage::HEARTBEAT(hb) = msg
            && hb.mavtype == MavType::MAV_TYPE_GCS
        {
            self.gcs_heard_wall_us = Some(wall_us);
        }
        if self
            .gcs_mission
            .handle_message(wall_us / 1000, sys, comp, msg)
        {
            self.drain_mission(Link::Gcs);
            return;
        }
        self.handle_common(Link::Gcs, sys, comp, msg);
    }

    fn handle_policy(&mut self, wall_us: u64, sys: u8, comp: u8, msg: &MavMessage) {
        if !self.policy_present(wall_us) {
            // A new (or returning) autopilot: tell it home and mission at once.
            self.next_policy_slow_us = 0;
        }
        self.policy_heard_wall_us = Some(wall_us);
        match msg {
            MavMessage::HIL_ACTUATOR_CONTROLS(c) => {
                let _ = self.policy.handle(self.sim_us, wall_us, c);
                if self.policy.latest_answered() {
                    self.waiting_since_wall_us = None;
                }
            }
            _ => {
                if self
                    .policy_mission
                    .handle_message(self.sim_us / 1000, sys, comp, msg)
                {
                    self.drain_mission(Link::Policy);
                } else {
                    self.handle_common(Link::Policy, sys, comp, msg);
                }
            }
        }
    }

    /// Messages both links serve: parameters, commands, modes.
    fn handle_common(&mut self, link: Link, sys: u8, comp: u8, msg: &MavMessage) {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                for i in 0..DEFS.len() {
                    if let Some(v) = self.params.param_value(i) {
                        self.send(link, MavMessage::PARAM_VALUE(v));
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                let idx = if m.param_index >= 0 {
                    Some(m.param_index as usize)
                } else {
                    index_of(&id_to_str(&param_id_bytes(&m.param_id)))
                };
                if let Some(v) = idx.and_then(|i| self.params.param_value(i)) {
                    self.send(link, MavMessage::PARAM_VALUE(v));
                }
            }
            MavMessage::PARAM_SET(m) if self.for_us(m.target_system, m.target_component) => {
                let name = id_to_str(&param_id_bytes(&m.param_id));
                match self.params.set(&name, m.param_value) {
                    Ok(i) => {
                        self.params_changed();
                        if let Some(v) = self.params.param_value(i) {
                            self.send(link, MavMessage::PARAM_VALUE(v));
                        }
                    }
                    Err(e) => {
                        // The spec: PARAM_SET is always answered with the current value.
                        self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &format!("{e}"));
                        if let Some(v) = index_of(&name).and_then(|i| self.params.param_value(i)) {
                            self.send(link, MavMessage::PARAM_VALUE(v));
                        }
                    }
                }
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                let args = CmdArgs {
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                    ],
                    x: None,
                    y: None,
                };
                let at = self.out.len();
                let res = self.command(link, c.command, &args);
                self.ack_at(at, link, sys, comp, c.command, res);
            }
            MavMessage::COMMAND_INT(c) if self.for_us(c.target_system, c.target_component) => {
                let args = CmdArgs {
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                    ],
                    x: Some(c.x),
                    y: Some(c.y),
                };
                let at = self.out.len();
                let res = self.command(link, c.command, &args);
                self.ack_at(at, link, sys, comp, c.command, res);
            }
            MavMessage::SET_MODE(m) if m.target_system == self.sysid => {
                if let Some(mode) = FlightMode::from_custom_mode(m.custom_mode) {
                    let _ = self.request_mode(mode);
                }
            }
            _ => {}
        }
    }

    fn for_us(&self, sys: u8, comp: u8) -> bool {
        (sys == self.sysid || sys == 0) && (comp == COMP_ID || comp == 0)
    }

    /// COMMAND_ACK, queued before whatever the command itself sent (PX4 acknowledges first,
    /// then sends the requested message; clients wait for the ACK before reading on).
    fn ack_at(
        &mut self,
        at: usize,
        link: Link,
        sys: u8,
        comp: u8,
        command: MavCmd,
        result: MavResult,
    ) {
        self.send(
            link,
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command,
                result,
                progress: 0,
                result_param2: 0,
                target_system: sys,
                target_component: comp,
            }),
        );
        if let Some(ack) = self.out.pop_back() {
            self.out.insert(at.min(self.out.len()), ack);
        }
    }

    /// A parameter changed: re-read what depends on parameters.
    fn params_changed(&mut self) {
        self.gains = Gains::from_params(&self.params);
        self.hot = Hot::from(&self.params);
        self.battery.min_remaining = f64::from(self.params.f("SIM_BAT_MIN_PCT")) / 100.0;
    }

    /// Events of the mission servers: keep both links' copies and the flown mission equal.
    fn drain_mission(&mut self, from: Link) {
        loop {
            let (ev, msgs) = {
                let srv = match from {
                    Link::Gcs => &mut self.gcs_mission,
                    Link::Policy => &mut self.policy_mission,
                };
                let mut msgs = Vec::new();
                while let Some(m) = srv.poll_transmit() {
                    msgs.push(m);
                }
                (srv.poll_event(), msgs)
            };
            for m in msgs {
                self.send(from, m);
            }
            let Some(ev) = ev else { break };
            match ev {
                ServerEvent::Replaced { mission_type, .. }
                | ServerEvent::Cleared { mission_type } => {
                    if mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION {
                        let items = match from {
                            Link::Gcs => self.gcs_mission.plan(mission_type).to_vec(),
                            Link::Policy => self.policy_mission.plan(mission_type).to_vec(),
                        };
                        self.load_mission_items(from, items);
                    }
                }
                ServerEvent::CurrentSet(seq) => {
                    self.set_current_item(seq);
                }
                ServerEvent::UploadFailed { .. } => {}
            }
        }
        self.flush_mission_tx();
    }

    fn flush_mission_tx(&mut self) {
        while let Some(m) = self.gcs_mission.poll_transmit() {
            self.send(Link::Gcs, m);
        }
        while let Some(m) = self.policy_mission.poll_transmit() {
            self.send(Link::Policy, m);
        }
    }

    /// A new flight plan arrived on `from`: parse its gates, copy it to the other link.
    fn load_mission_items(&mut self, from: Link, items: Vec<MISSION_ITEM_INT_DATA>) {
        let other = match from {
            Link::Gcs => &mut self.policy_mission,
            Link::Policy => &mut self.gcs_mission,
        };
        other.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone());
        self.mission_running = false;
        self.progress = Progress::new();
        if items.is_empty() {
            self.mission = None;
            self.gate_items.clear();
            return;
        }
        match mission::items_to_mission(self.home, &items) {
            Ok(m) => {
                self.gate_items = items
                    .iter()
                    .filter(|it| it.command as u16 == mission::items::CMD_NAV_WAYPOINT)
                    .map(|it| it.seq)
                    .collect();
                let n = m.gates.len();
                self.mission = Some(m);
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("Mission loaded: {} items, {n} gates", items.len()),
                );
            }
            Err(e) => {
                self.mission = None;
                self.gate_items.clear();
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mission not flyable: {e}"),
                );
            }
        }
        self.gcs_mission.set_current(0);
        self.policy_mission.set_current(0);
        self.flush_mission_tx();
    }

    fn set_current_item(&mut self, seq: u16) {
        let gate = self
            .gate_items
            .iter()
            .position(|&s| s >= seq)
            .unwrap_or(self.gate_items.len());
        self.progress = Progress::starting_at(gate);
        self.gcs_mission.set_current(seq);
        self.policy_mission.set_current(seq);
        self.flush_mission_tx();
    }

    // --------------------------------------------------------------------------------
    // Commands
    // --------------------------------------------------------------------------------

    fn command(&mut self, link: Link, cmd: MavCmd, a: &CmdArgs) -> MavResult {
        use MavResult::*;
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (a.p[1] - 21196.0).abs() < 0.5;
                if a.p[0] > 0.5 {
                    self.arm(force)
                } else {
                    self.disarm(force, "Disarmed by command")
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                if !self.armed {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Takeoff denied: disarmed",
                    );
                    return MAV_RESULT_DENIED;
                }
                let rel = if a.p[6].is_finite() {
                    f64::from(a.p[6]) - self.home.alt_m
                } else {
                    f64::from(self.params.f("MIS_TAKEOFF_ALT"))
                };
                self.takeoff_to(rel.max(0.5));
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_NAV_LAND => self.request_mode(FlightMode::Land),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.request_mode(FlightMode::Rtl),
            MavCmd::MAV_CMD_MISSION_START => {
                if self.mission.is_none() {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Mission start denied: no mission",
                    );
                    return MAV_RESULT_DENIED;
                }
                let first = a.p[0];
                if first.is_finite() && first > 0.0 {
                    self.set_current_item(first as u16);
                }
                self.request_mode(FlightMode::Mission)
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let base = a.p[0] as u32;
                if base & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32 == 0 {
                    return MAV_RESULT_UNSUPPORTED;
                }
                match FlightMode::from_main_sub(a.p[1] as u8, a.p[2] as u8) {
                    Some(m) => self.request_mode(m),
                    None => {
                        self.statustext(MavSeverity::MAV_SEVERITY_WARNING, "Mode not supported");
                        MAV_RESULT_UNSUPPORTED
                    }
                }
            }
            MavCmd::MAV_CMD_DO_SET_STANDARD_MODE => {
                match FlightMode::from_standard_mode(a.p[0] as u32) {
                    Some(m) => self.request_mode(m),
                    None => MAV_RESULT_UNSUPPORTED,
                }
            }
            MavCmd::MAV_CMD_DO_REPOSITION => {
                if !self.armed || self.landed {
                    return MAV_RESULT_DENIED;
                }
                let (lat, lon) = match (a.x, a.y) {
                    (Some(x), Some(y)) => (f64::from(x) * 1e-7, f64::from(y) * 1e-7),
                    _ => (f64::from(a.p[4]), f64::from(a.p[5])),
                };
                let here = self.home.from_ned(&self.state.pos_ned_m);
                let lat = if lat.is_finite() && lat != 0.0 {
                    lat
                } else {
                    here.lat_deg
                };
                let lon = if lon.is_finite() && lon != 0.0 {
                    lon
                } else {
                    here.lon_deg
                };
                let alt = if a.p[6].is_finite() {
                    f64::from(a.p[6])
                } else {
                    here.alt_m
                };
                let target = self.home.to_ned(&Geo::new(lat, lon, alt));
                if !target.iter().all(|c| c.is_finite()) {
                    return MAV_RESULT_DENIED;
                }
                let yaw = if a.p[3].is_finite() {
                    f64::from(a.p[3]).to_radians()
                } else {
                    yaw_of(&self.state.att)
                };
                self.set_mode(FlightMode::Hold);
                self.nav = Nav::Goto {
                    pos: target,
                    yaw,
                    then: AfterGoto::Hold,
                };
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_HOME => {
                let g = if a.p[0] > 0.5 {
                    self.home.from_ned(&self.state.pos_ned_m)
                } else {
                    let (lat, lon) = match (a.x, a.y) {
                        (Some(x), Some(y)) => (f64::from(x) * 1e-7, f64::from(y) * 1e-7),
                        _ => (f64::from(a.p[4]), f64::from(a.p[5])),
                    };
                    Geo::new(lat, lon, f64::from(a.p[6]))
                };
                if !g.is_valid() {
                    return MAV_RESULT_DENIED;
                }
                // Keep the local frame; the new home is a point in it.
                let ned = self.home.to_ned(&g);
                self.home = g;
                self.state.pos_ned_m -= ned;
                self.prev_pos -= ned;
                self.home_set = true;
                self.send_home(Link::Gcs);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = a.p[0] as u32;
                let interval = a.p[1];
                if link == Link::Policy && id == HIL_STATE_QUATERNION_DATA::ID {
                    if interval > 0.0 {
                        let hz = (1e6 / f64::from(interval)).round() as u32;
                        self.control_period_us = control_period_us(hz, self.step_us);
                        self.policy = PolicyLink::new(self.control_period_us);
                    }
                    return MAV_RESULT_ACCEPTED;
                }
                if self.streams.set_interval(id, interval) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_UNSUPPORTED
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = a.p[0] as u32;
                if self.send_requested(link, id, a.p[1]) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_UNSUPPORTED
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.send_requested(link, AUTOPILOT_VERSION_DATA::ID, 0.0);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_INJECT_FAILURE => {
                if self.params.i("SYS_FAILURE_EN") != 1 {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Failure injection disabled (SYS_FAILURE_EN)",
                    );
                    return MAV_RESULT_DENIED;
                }
                // FAILURE_UNIT_SENSOR_GPS = 3; FAILURE_TYPE_OK = 0, FAILURE_TYPE_OFF = 1.
                if a.p[0] as u32 == 3 {
                    self.gps_failed = a.p[1] as u32 == 1;
                    let t = if self.gps_failed {
                        "GPS failure injected"
                    } else {
                        "GPS restored"
                    };
                    self.statustext(MavSeverity::MAV_SEVERITY_WARNING, t);
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_UNSUPPORTED
                }
            }
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// Pre-arm checks, as PX4's commander reports them ("Arming denied: ...").
    pub(crate) fn prearm_failure(&self) -> Option<String> {
        if self.gps_failed {
            return Some("Arming denied: GPS fix missing (position estimate invalid)".into());
        }
        if self.crashed {
            return Some("Arming denied: vehicle crashed, reset required".into());
        }
        let rem = self.battery.last().remaining;
        if rem <= f64::from(self.params.f("BAT_CRIT_THR")) {
            return Some(format!(
                "Arming denied: battery {:.0} % below BAT_CRIT_THR",
                rem * 100.0
            ));
        }
        if !self.landed {
            return Some("Arming denied: not landed".into());
        }
        None
    }

    fn arm(&mut self, force: bool) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && let Some(why) = self.prearm_failure() {
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &why);
            return MavResult::MAV_RESULT_DENIED;
        }
        self.armed = true;
        self.armed_at_us = self.sim_us;
        self.landed_since_us = Some(self.sim_us);
        self.ctrl.reset();
        self.failsafe = Failsafe::default();
        self.nav = Nav::Idle;
        if self.mode != FlightMode::Mission && !self.mode.policy_flies() {
            self.mode = FlightMode::Hold;
        }
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Armed by external command");
        if self.mode == FlightMode::Mission {
            self.start_mission();
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self, force: bool, why: &str) -> MavResult {
        if !self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.landed {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Disarming denied: not landed",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        self.armed = false;
        self.policy_flying = false;
        self.mission_running = false;
        self.nav = Nav::Idle;
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, why);
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// A mode asked for by the operator (or the autopilot); PX4's rules for OFFBOARD.
    fn request_mode(&mut self, mode: FlightMode) -> MavResult {
        if mode.policy_flies() && !self.policy_steady() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Switching to Offboard denied: no steady policy command stream",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if mode == FlightMode::Mission && self.mission.is_none() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mission mode denied: no mission",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if matches!(mode, FlightMode::Takeoff) && !self.armed {
            return MavResult::MAV_RESULT_DENIED;
        }
        if mode == FlightMode::Takeoff {
            self.takeoff_to(f64::from(self.params.f("MIS_TAKEOFF_ALT")));
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        self.set_mode(mode);
        match mode {
            FlightMode::Mission if self.armed => self.start_mission(),
            FlightMode::Land => self.begin_land(),
            FlightMode::Rtl => self.begin_rtl(),
            FlightMode::Hold | FlightMode::Position => self.begin_hold(),
            _ => {}
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn policy_steady(&self) -> bool {
        let loss = self.hot.of_loss_t_us.max(50_000);
        self.policy.steady(self.sim_us, loss)
    }

    fn set_mode(&mut self, mode: FlightMode) {
        if mode != self.mode {
            self.mode = mode;
            if !mode.policy_flies() && mode != FlightMode::Mission {
                self.mission_running = false;
            }
            self.statustext(
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("Mode: {}", mode.name()),
            );
            let cm = telemetry::current_mode(mode);
            self.send(Link::Gcs, cm);
        }
    }

    fn takeoff_to(&mut self, rel_alt_m: f64) {
        self.set_mode(FlightMode::Takeoff);
        let p = self.state.pos_ned_m;
        // Heights are above home, whose down coordinate is 0 in the local frame.
        self.nav = Nav::Climb {
            xy: [p.x, p.y],
            z: -rel_alt_m,
            yaw: yaw_of(&self.state.att),
            then: AfterClimb::Hold,
        };
    }

    fn begin_hold(&mut self) {
        if self.armed && !self.landed {
            self.nav = Nav::Hold {
                pos: self.state.pos_ned_m,
                yaw: yaw_of(&self.state.att),
            };
        } else {
            self.nav = Nav::Idle;
        }
    }

    fn begin_land(&mut self) {
        let p = self.state.pos_ned_m;
        self.nav = if self.landed {
            Nav::Idle
        } else {
            Nav::Descend {
                xy: [p.x, p.y],
                yaw: yaw_of(&self.state.att),
            }
        };
    }

    fn begin_rtl(&mut self) {
        if self.landed {
            self.nav = Nav::Idle;
            return;
        }
        let p = self.state.pos_ned_m;
        let ret = f64::from(self.params.f("RTL_RETURN_ALT"));
        // PX4: climb to RTL_RETURN_ALT unless already higher, unless close to home.
        let z = if p.x.hypot(p.y) < f64::from(self.params.f("NAV_ACC_RAD")) {
            p.z
        } else {
            p.z.min(-ret)
        };
        self.nav = Nav::Climb {
            xy: [p.x, p.y],
            z,
            yaw: yaw_of(&self.state.att),
            then: AfterClimb::RtlGoHome,
        };
    }

    fn start_mission(&mut self) {
        let Some(m) = &self.mission else { return };
        if self.progress.is_complete(m) {
            self.progress = Progress::new();
            self.gcs_mission.set_current(0);
            self.policy_mission.set_current(0);
        }
        self.mission_running = true;
        self.mission_started_us = self.sim_us;
        self.gcs_mission
            .set_mission_state(MissionState::MISSION_STATE_ACTIVE);
        self.policy_mission
            .set_mission_state(MissionState::MISSION_STATE_ACTIVE);
        let p = self.state.pos_ned_m;
        self.nav = if self.landed || -p.z < 0.5 * MISSION_TAKEOFF_HEIGHT_M {
            Nav::Climb {
                xy: [p.x, p.y],
                z: -MISSION_TAKEOFF_HEIGHT_M,
                yaw: self.first_gate_yaw(),
                then: AfterClimb::Gates,
            }
        } else {
            Nav::Gates
        };
        self.flush_mission_tx();
    }

    fn first_gate_yaw(&self) -> f64 {
        self.mission
            .as_ref()
            .and_then(|m| m.gates.get(self.progress.next_gate()))
            .map(|g| {
                let d = g.center_ned_m - self.state.pos_ned_m;
                if d.x.hypot(d.y) > 0.5 {
                    d.y.atan2(d.x)
                } else {
                    g.yaw_rad
                }
            })
            .unwrap_or(0.0)
    }

    // --------------------------------------------------------------------------------
    // Time
    // --------------------------------------------------------------------------------

    /// Wall-clock work of the GCS link: telemetry at its rates, GCS heartbeat loss, the
    /// mission protocol's timeouts. Call it often (every loop turn).
    pub fn handle_wall_time(&mut self, wall_us: u64) {
        self.wall_us = self.wall_us.max(wall_us);
        self.gcs_mission.handle_timeout(wall_us / 1000);
        while let Some(m) = self.gcs_mission.poll_transmit() {
            self.send(Link::Gcs, m);
        }
        for id in self.streams.due(wall_us) {
            if let Some(m) = self.telemetry_message(id) {
                self.send(Link::Gcs, m);
            }
        }
        // The policy link's slow messages at 1 Hz of wall time (in lockstep, simulation time
        // stands still until the autopilot answers, and the autopilot needs the home and the
        // mission before it can answer).
        if self.policy_present(wall_us) && wall_us >= self.next_policy_slow_us {
            self.next_policy_slow_us = wall_us + 1_000_000;
            self.send(Link::Policy, telemetry::heartbeat(&self.view()));
            self.send_home(Link::Policy);
            let mc = self.policy_mission.current_message();
            self.send(Link::Policy, mc);
        }
    }

    /// Earliest wall time at which [`Vehicle::handle_wall_time`] has work.
    pub fn next_wall_deadline_us(&self) -> u64 {
        let mut t = self.streams.next_due_us();
        if let Some(ms) = self.gcs_mission.poll_timeout() {
            t = t.min(ms * 1000);
        }
        t
    }

    /// Advances the simulation by one physics step (`step_us`).
    pub fn step(&mut self) {
        let dt = self.step_us as f64 * 1e-6;
        let wall = self.wall_us;

        // Policy link: send the state at the control rate, before stepping: this step still
        // runs on the previous command, and the answer to the state of time t drives the
        // motors from the next step on (in lockstep always exactly that step: `can_step`).
        if self.sim_us >= self.next_state_us {
            self.next_state_us = self.sim_us + self.control_period_us;
            if self.policy_present(wall) {
                self.send_policy_state();
            }
        }
        self.policy_mission.handle_timeout(self.sim_us / 1000);
        while let Some(m) = self.policy_mission.poll_transmit() {
            self.send(Link::Policy, m);
        }

        // Who flies.
        let policy_wanted = self.armed
            && (self.mode.policy_flies()
                || (self.mode == FlightMode::Mission
                    && self.mission_running
                    && self.nav == Nav::Gates
                    && self.policy_present(wall)));
        let policy_ok = policy_wanted && self.policy_flying_allowed();
        if policy_ok != self.policy_flying {
            self.policy_flying = policy_ok;
            let t = if policy_ok {
                "Policy in control (autopilot link)"
            } else {
                "Own controller in control"
            };
            self.statustext(MavSeverity::MAV_SEVERITY_INFO, t);
            if !policy_ok {
                self.ctrl.reset();
                if self.mode.policy_flies() {
                    self.begin_hold();
                }
            }
        }

        // Motor commands.
        let cmd = if !self.armed || self.crashed {
            [0.0; 4]
        } else if self.policy_flying {
            self.stats.steps_flown_by_policy += 1;
            self.policy.cmd
        } else {
            if self.step_count.is_multiple_of(CONTROLLER_DECIMATION) {
                let sp = self.navigate();
                let cdt = dt * CONTROLLER_DECIMATION as f64;
                self.ctrl_out = match sp {
                    Some(sp) => self.ctrl.update(&self.state, &sp, &self.gains, cdt),
                    None => Output {
                        cmd: [0.0; 4],
                        thrust_n: 0.0,
                        thrust_over_hover: 0.0,
                    },
                };
            }
            self.ctrl_out.cmd
        };

        // Physics.
        self.prev_pos = self.state.pos_ned_m;
        let was_on_ground = self.state.on_ground;
        self.quad.step_fixed(&mut self.state, &cmd, &self.fixed);
        self.sim_us += self.step_us;
        self.step_count += 1;
        self.stats.steps += 1;
        if !self.state.is_finite() {
            // Never propagate NaN: a diverged state is a crash at the last good place.
            let p = self.prev_pos;
            self.state = State::landed(Vector3::new(p.x, p.y, 0.0), 0.0);
            self.on_crash("Critical failure: simulation diverged");
        }

        // Contacts: the one crash definition (`physics::contact`).
        if self.armed && !self.crashed {
            let radius = self.quad.preset().collision_radius_m;
            match contact::classify(&self.state, was_on_ground, &self.world, radius) {
                Contact::Crash(CrashKind::Obstacle) => {
                    self.on_crash("Critical failure: collision with an obstacle")
                }
                Contact::Crash(_) => self.on_crash("Critical failure: hard impact with the ground"),
                Contact::Free | Contact::Resting | Contact::Touchdown { .. } => {}
            }
        }

        // Gates.
        if self.mission_running && self.armed {
            self.account_gates();
        }

        // Slow work at 50 Hz: battery, land detector, failsafes.
        if self
            .step_count
            .is_multiple_of((20_000 / self.step_us).max(1))
        {
            self.slow_update(20_000.0 * 1e-6);
        }
    }

    fn policy_flying_allowed(&self) -> bool {
        if self.policy_flying {
            // Keep flying until the failsafe takes control back.
            let loss = self.hot.of_loss_t_us;
            let silent = self
                .policy
                .silence_s(self.sim_us)
                .is_none_or(|s| s * 1e6 > loss as f64);
            !silent && self.policy.fault_run < failsafe::POLICY_FAULT_RUN_LIMIT
        } else {
            self.policy_steady()
        }
    }

    fn account_gates(&mut self) {
        let Some(m) = &self.mission else { return };
        let p0 = self.prev_pos;
        let p1 = self.state.pos_ned_m;
        // A step can only cross the next gate's rectangle if it ends within the gate's
        // half-diagonal plus the step's length of its centre: skip the exact test otherwise.
        if let Some(g) = m.gates.get(self.progress.next_gate()) {
            let half_diag = 0.5 * (g.width_m * g.width_m + g.height_m * g.height_m).sqrt();
            let reach = half_diag + (p1 - p0).norm() + 0.01;
            if (p1 - g.center_ned_m).norm_squared() > reach * reach {
                return;
            }
        }
        match self.progress.step(m, &p0, &p1) {
            StepOutcome::Passed { index } => {
                self.stats.gates_passed += 1;
                if self.policy_flying {
                    self.stats.gates_passed_by_policy += 1;
                }
                let seq = self.gate_items.get(index).copied().unwrap_or(index as u16);
                let n = m.gates.len();
                let who = if self.policy_flying {
                    "policy"
                } else {
                    "own controller"
                };
                let done = index + 1 >= n;
                self.gcs_mission.item_reached(seq);
                self.policy_mission.item_reached(seq);
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("Checkpoint {} of {n} passed ({who})", index + 1),
                );
                if done {
                    self.mission_running = false;
                    self.stats.missions_completed += 1;
                    self.stats.last_mission_time_s =
                        (self.sim_us - self.mission_started_us) as f64 * 1e-6;
                    self.gcs_mission
                        .set_mission_state(MissionState::MISSION_STATE_COMPLETE);
                    self.policy_mission
                        .set_mission_state(MissionState::MISSION_STATE_COMPLETE);
                    let mc = self.gcs_mission.current_message();
                    self.send(Link::Gcs, mc);
                    let mc = self.policy_mission.current_message();
                    self.send(Link::Policy, mc);
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Mission finished, holding");
                    // PX4 loiters at the end of a mission.
                    self.policy_flying = false;
                    self.set_mode(FlightMode::Hold);
                    self.begin_hold();
                } else if let Some(next) = self.gate_items.get(index + 1).copied() {
                    // item_reached already advanced by one item; skip non-gate items.
                    if next != seq + 1 {
                        self.gcs_mission.set_current(next);
                        self.policy_mission.set_current(next);
                    }
                }
                self.flush_mission_tx();
            }
            // Crossing the plane the wrong way or outside the frame is not a pass (assumption
            // 5): the gate stays the next one.
            StepOutcome::WrongWay { .. } | StepOutcome::Missed { .. } | StepOutcome::None => {}
        }
    }

    fn on_crash(&mut self, why: &str) {
        self.crashed = true;
        self.stats.crashes += 1;
        self.statustext(MavSeverity::MAV_SEVERITY_EMERGENCY, why);
        self.armed = false;
        self.policy_flying = false;
        self.mission_running = false;
        self.nav = Nav::Idle;
    }

    /// Battery, land detector, auto-disarm and failsafes (50 Hz of simulation time).
    fn slow_update(&mut self, dt: f64) {
        // Shaft power: torque k_m w^2 times w per rotor (the preset's torque coefficient).
        let km = self.quad.preset().torque_coef;
        let power: f64 = self
            .state
            .rotor_speed_rad_s
            .iter()
            .map(|w| km * w * w * w.abs())
            .sum();
        self.battery
            .update(if self.armed { power } else { 0.0 }, dt);

        let v = self.state.vel_ned_m_s;
        let thrust_over_hover = if self.policy_flying {
            let u: f64 = self.policy.cmd.iter().sum::<f64>() / 4.0;
            u / self.gains.thr_hover.max(1e-3)
        } else {
            self.ctrl_out.thrust_over_hover
        };
        let landed = self.land.update(
            self.sim_us as f64 * 1e-6,
            &Sample {
                armed: self.armed,
                vz_m_s: v.z,
                v_xy_m_s: v.x.hypot(v.y),
                rate_rad_s: self.state.omega_frd_rad_s.norm(),
                thrust_over_hover,
            },
        ) || (self.state.on_ground && !self.armed);
        if landed != self.landed {
            self.landed = landed;
            self.landed_since_us = landed.then_some(self.sim_us);
            if landed && self.armed {
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
            }
        }
        // Auto-disarm: COM_DISARM_LAND after landing, COM_DISARM_PRFLT if never taken off.
        if self.armed && self.landed {
            let flew = self.armed_at_us < self.landed_since_us.unwrap_or(0);
            let wait = if flew || matches!(self.nav, Nav::Descend { .. }) {
                self.params.f("COM_DISARM_LAND")
            } else {
                self.params.f("COM_DISARM_PRFLT")
            };
            let since = self.landed_since_us.unwrap_or(self.sim_us);
            let in_descent = matches!(self.nav, Nav::Descend { .. } | Nav::Idle);
            if wait > 0.0
                && in_descent
                && (self.sim_us - since) as f64 * 1e-6 > f64::from(wait)
                && !self.policy_flying
            {
                self.disarm(true, "Disarmed by auto disarm on land");
            }
        }

        // Failsafes.
        let p = self.state.pos_ned_m;
        let inputs = failsafe::Inputs {
            armed: self.armed,
            in_air: !self.landed,
            gcs_silence_s: self
                .gcs_heard_wall_us
                .map(|t| self.wall_us.saturating_sub(t) as f64 * 1e-6),
            policy_in_control: self.policy_flying || (self.armed && self.mode.policy_flies()),
            policy_silence_s: self.policy.silence_s(self.sim_us),
            policy_fault_run: self.policy.fault_run,
            battery_remaining: self.battery.last().remaining,
            dist_home_hor_m: p.x.hypot(p.y),
            height_above_home_m: -p.z,
            crashed: self.crashed,
        };
        let fp = self.hot.failsafe;
        for (reason, action) in self.failsafe.update(&inputs, &fp) {
            self.apply_failsafe(reason, action);
        }
    }

    fn apply_failsafe(&mut self, reason: Reason, action: Action) {
        let sev = match action {
            Action::Warn => MavSeverity::MAV_SEVERITY_WARNING,
            _ => MavSeverity::MAV_SEVERITY_CRITICAL,
        };
        self.statustext(sev, reason.text());
        if matches!(
            reason,
            Reason::PolicyLinkLost | Reason::PolicyCommandsFaulty
        ) {
            self.policy_flying = false;
            self.policy.reset_runs();
            self.ctrl.reset();
        }
        match action {
            Action::Warn => {}
            Action::Hold | Action::Position => {
                let m = if action == Action::Hold {
                    FlightMode::Hold
                } else {
                    FlightMode::Position
                };
                self.mission_running = false;
                self.set_mode(m);
                self.begin_hold();
            }
            Action::Rtl => {
                self.set_mode(FlightMode::Rtl);
                self.begin_rtl();
            }
            Action::Land => {
                self.set_mode(FlightMode::Land);
                self.begin_land();
            }
            Action::Terminate | Action::Disarm => {
                self.armed = false;
                self.policy_flying = false;
                self.mission_running = false;
                self.nav = Nav::Idle;
            }
        }
    }

    /// The own controller's setpoint for this control step; `None` = motors idle.
    fn navigate(&mut self) -> Option<Setpoint> {
        let g = self.gains;
        let p = self.state.pos_ned_m;
        match self.nav {
            Nav::Idle => {
                if self.landed {
                    None
                } else {
                    // Airborne with nothing to do: hold here.
                    self.nav = Nav::Hold {
                        pos: p,
                        yaw: yaw_of(&self.state.att),
                    };
                    self.navigate()
                }
            }
            Nav::Hold { pos, yaw } => Some(Setpoint::hold(pos, yaw, &g)),
            Nav::Climb { xy, z, yaw, then } => {
                let mut sp = Setpoint::hold(Vector3::new(xy[0], xy[1], z), yaw, &g);
                sp.speed_up_m_s = self.hot.tko_speed;
                // A mission's gates start once the vehicle has also settled (slow, not
                // turning), so that a policy taking over is handed a calm vehicle.
                let settled = self.state.vel_ned_m_s.norm() < CLIMB_SETTLED_SPEED_M_S
                    && self.state.omega_frd_rad_s.norm() < CLIMB_SETTLED_RATE_RAD_S;
                if (p.z - z).abs() < 0.3 && (settled || !matches!(then, AfterClimb::Gates)) {
                    match then {
                        AfterClimb::Hold => {
                            if self.mode == FlightMode::Takeoff {
                                self.set_mode(FlightMode::Hold);
                            }
                            self.nav = Nav::Hold {
                                pos: Vector3::new(xy[0], xy[1], z),
                                yaw,
                            };
                        }
                        AfterClimb::Gates => self.nav = Nav::Gates,
                        AfterClimb::RtlGoHome => {
                            self.nav = Nav::Goto {
                                pos: Vector3::new(0.0, 0.0, z),
                                yaw,
                                then: AfterGoto::Land,
                            }
                        }
                    }
                }
                Some(sp)
            }
            Nav::Goto { pos, yaw, then } => {
                let mut sp = Setpoint::hold(pos, yaw, &g);
                sp.speed_xy_m_s = self.hot.xy_cruise;
                let d = pos - p;
                if d.norm() < self.hot.acc_rad.min(1.0) && self.state.vel_ned_m_s.norm() < 0.5 {
                    match then {
                        AfterGoto::Hold => self.nav = Nav::Hold { pos, yaw },
                        AfterGoto::Land => {
                            self.nav = Nav::Descend {
                                xy: [pos.x, pos.y],
                                yaw,
                            }
                        }
                    }
                }
                Some(sp)
            }
            Nav::Descend { xy, yaw } => {
                if self.landed {
                    return None;
                }
                let speed = self.hot.land_speed;
                Some(Setpoint {
                    xy_m: Some(xy),
                    z_m: None,
                    vel_m_s: Vector3::new(0.0, 0.0, speed),
                    yaw_rad: yaw,
                    speed_xy_m_s: g.xy_vel_max,
                    speed_up_m_s: g.z_vel_max_up,
                    speed_down_m_s: speed,
                })
            }
            Nav::Gates => {
                let next = self.progress.next_gate();
                let gate = self
                    .mission
                    .as_ref()
                    .and_then(|m| m.gates.get(next))
                    .copied();
                match gate {
                    Some(gate) => {
                        let speed = self.hot.xy_cruise;
                        Some(guidance::gate_setpoint(&gate, &p, speed, &g))
                    }
                    None => {
                        self.nav = Nav::Hold {
                            pos: p,
                            yaw: yaw_of(&self.state.att),
                        };
                        self.navigate()
                    }
                }
            }
        }
    }

    // --------------------------------------------------------------------------------
    // Output
    // --------------------------------------------------------------------------------

    /// The next datagram to send and its link.
    pub fn poll_transmit(&mut self) -> Option<(Link, Vec<u8>)> {
        self.out.pop_front()
    }

    fn send(&mut self, link: Link, msg: MavMessage) {
        let i = link as usize;
        let bytes = encode_v2(self.sysid, COMP_ID, self.seq[i], &msg);
        self.seq[i] = self.seq[i].wrapping_add(1);
        match link {
            Link::Gcs => self.stats.gcs.sent_frames += 1,
            Link::Policy => self.stats.policy.sent_frames += 1,
        }
        self.out.push_back((link, bytes));
    }

    /// STATUSTEXT to both links (the policy link only when an autopilot is there).
    pub fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let m = telemetry::statustext(severity, text);
        self.send(Link::Gcs, m.clone());
        if self.policy_present(self.wall_us) {
            self.send(Link::Policy, m);
        }
    }

    fn send_home(&mut self, link: Link) {
        let m = telemetry::home_position(&self.view());
        self.send(link, m);
    }

    fn send_policy_state(&mut self) {
        let period_s = self.control_period_us as f64 * 1e-6;
        let imu = self.sensors.imu(&self.quad, &self.state, period_s);
        let baro = self.sensors.baro(&self.state);
        let t = self.sim_us;
        let hs = telemetry::hil_state_quaternion(&self.view(), t);
        self.send(Link::Policy, hs);
        let sensor = telemetry::hil_sensor(t, &imu, &baro);
        self.send(Link::Policy, sensor);
        self.policy.state_sent(t);
    }

    /// Answers REQUEST_MESSAGE; false for a message we cannot send.
    fn send_requested(&mut self, link: Link, id: u32, p2: f32) -> bool {
        let msgs: Vec<MavMessage> = match id {
            AUTOPILOT_VERSION_DATA::ID => vec![telemetry::autopilot_version(self.uid)],
            HOME_POSITION_DATA::ID => vec![telemetry::home_position(&self.view())],
            AVAILABLE_MODES_DATA::ID => {
                let which = p2 as usize;
                telemetry::available_modes()
                    .into_iter()
                    .enumerate()
                    .filter(|(i, _)| which == 0 || which == i + 1)
                    .map(|(_, m)| m)
                    .collect()
            }
            CURRENT_MODE_DATA::ID => vec![telemetry::current_mode(self.mode)],
            MISSION_CURRENT_DATA::ID => vec![self.gcs_mission.current_message()],
            PROTOCOL_VERSION_DATA::ID => vec![telemetry::protocol_version()],
            _ => match self.telemetry_message(id) {
                Some(m) => vec![m],
                None => return false,
            },
        };
        for m in msgs {
            self.send(link, m);
        }
        true
    }

    fn telemetry_message(&mut self, id: u32) -> Option<MavMessage> {
        Some(match id {
            HEARTBEAT_DATA::ID => telemetry::heartbeat(&self.view()),
            SYS_STATUS_DATA::ID => telemetry::sys_status(&self.view()),
            ATTITUDE_DATA::ID => telemetry::attitude(&self.view()),
            ATTITUDE_QUATERNION_DATA::ID => telemetry::attitude_quaternion(&self.view()),
            GLOBAL_POSITION_INT_DATA::ID => telemetry::global_position_int(&self.view()),
            LOCAL_POSITION_NED_DATA::ID => telemetry::local_position_ned(&self.view()),
            GPS_RAW_INT_DATA::ID => {
                let dt = 0.2;
                let gps = self.sensors.gps(&self.state, dt);
                telemetry::gps_raw_int(&self.view(), &gps)
            }
            VFR_HUD_DATA::ID => telemetry::vfr_hud(&self.view()),
            EXTENDED_SYS_STATE_DATA::ID => telemetry::extended_sys_state(&self.view()),
            BATTERY_STATUS_DATA::ID => telemetry::battery_status(&self.view()),
            HOME_POSITION_DATA::ID => telemetry::home_position(&self.view()),
            MISSION_CURRENT_DATA::ID => self.gcs_mission.current_message(),
            CURRENT_MODE_DATA::ID => telemetry::current_mode(self.mode),
            AVAILABLE_MODES_MONITOR_DATA::ID => telemetry::available_modes_monitor(),
            _ => return None,
        })
    }

    /// What the telemetry builders read.
    fn view(&self) -> telemetry::View<'_> {
        let c = if self.policy_flying {
            self.policy.cmd
        } else {
            self.ctrl_out.cmd
        };
        telemetry::View {
            sim_us: self.sim_us,
            state: &self.state,
            quad: &self.quad,
            params: &self.params,
            home: self.home,
            home_set: self.home_set,
            mode: self.mode,
            armed: self.armed,
            landed: self.landed,
            critical: self.failsafe.critical() || self.crashed,
            gps_failed: self.gps_failed,
            prearm_failure: self.prearm_failure(),
            battery: self.battery.last(),
            thrust_fraction: if self.armed {
                c.iter().sum::<f64>() / 4.0
            } else {
                0.0
            },
        }
    }
}

/// The parameters read every step, cached (a lookup by name costs a binary search over
/// strings; `params_changed` refreshes them after every PARAM_SET).
#[derive(Debug, Clone, Copy)]
struct Hot {
    of_loss_t_us: u64,
    tko_speed: f64,
    xy_cruise: f64,
    acc_rad: f64,
    land_speed: f64,
    failsafe: failsafe::Params,
}

impl Hot {
    fn from(p: &ParamStore) -> Hot {
        let f = |n: &str| f64::from(p.f(n));
        Hot {
            of_loss_t_us: (f("COM_OF_LOSS_T") * 1e6) as u64,
            tko_speed: f("MPC_TKO_SPEED"),
            xy_cruise: f("MPC_XY_CRUISE"),
            acc_rad: f("NAV_ACC_RAD"),
            land_speed: f("MPC_LAND_SPEED"),
            failsafe: failsafe_params(p),
        }
    }
}

/// Arguments of COMMAND_LONG / COMMAND_INT (x, y as integers for COMMAND_INT).
struct CmdArgs {
    p: [f32; 7],
    x: Option<i32>,
    y: Option<i32>,
}

/// The policy link's control period for `hz`, a whole number of physics steps.
fn control_period_us(hz: u32, step_us: u64) -> u64 {
    let hz = hz.clamp(1, 1000);
    let raw = 1_000_000 / u64::from(hz);
    (raw / step_us).max(1) * step_us
}

fn failsafe_params(p: &ParamStore) -> failsafe::Params {
    let f = |n: &str| f64::from(p.f(n));
    failsafe::Params {
        nav_dll_act: p.i("NAV_DLL_ACT"),
        com_dl_loss_t_s: f("COM_DL_LOSS_T"),
        com_of_loss_t_s: f("COM_OF_LOSS_T"),
        com_obl_rc_act: p.i("COM_OBL_RC_ACT"),
        gf_action: p.i("GF_ACTION"),
        gf_max_hor_m: f("GF_MAX_HOR_DIST"),
        gf_max_ver_m: f("GF_MAX_VER_DIST"),
        low_bat_act: p.i("COM_LOW_BAT_ACT"),
        bat_low: f("BAT_LOW_THR"),
        bat_crit: f("BAT_CRIT_THR"),
        bat_emerg: f("BAT_EMERGEN_THR"),
    }
}

/// The 16 bytes of a param_id field, whatever array type the dialect uses.
fn param_id_bytes(id: &mavlink::types::CharArray<16>) -> [u8; 16] {
    **id
}
