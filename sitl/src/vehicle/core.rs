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
//!
//! The vehicle is composed as PX4 composes its own: the `commander` (arming, pre-arm checks,
//! modes, what a failsafe does), the `commands` both links serve (parameters, COMMAND_LONG/INT),
//! the `navigator` (what the own controller flies in the auto modes) and the
//! `mission_manager` (both links' mission servers and the flown mission). Each owns its state;
//! `Vehicle` routes the datagrams and the time to them and runs the physics, the controller and
//! the pure failsafe decision (`failsafe::Failsafe::update`).

use std::collections::VecDeque;
use std::net::SocketAddr;

use mavlink::MessageData;
use mavlink::dialects::common::*;
use mission::{Geo, Mission, World};
use nalgebra::Vector3;

use super::battery::Battery;
use super::controller::{Controller, Gains, Output, preset_tuning};
use super::estimator::{Estimator, EstimatorParams};
use super::failsafe;
use super::land_detector::{LandDetector, Sample};
use super::modes::FlightMode;
use super::offboard::Offboard;
use super::param_list::ParamList;
use super::params::{Param, ParamStore};
use super::policy_link::PolicyLink;
use super::telemetry::{self, Streams};
use super::wire::{LinkStats, decode_datagram, encode_v2};
use crate::physics::contact::{self, Contact, CrashKind};
use crate::physics::perturbation::ModelScale;
use crate::physics::{
    BaroSample, ImuSample, ModelKind, Preset, Quadcopter, SensorNoise, Sensors, State, Wind,
    WindConfig,
};

mod commander;
mod commands;
#[cfg(test)]
mod disturbance_tests;
mod estimation;
#[cfg(test)]
mod estimator_flight_tests;
mod fence;
mod ftp;
#[cfg(test)]
mod height_limit_tests;
mod logger;
mod mission_manager;
mod navigator;
mod offboard_control;
mod orbit;
#[cfg(test)]
mod policy_failure_tests;
mod router;
mod signing;
#[cfg(test)]
pub(super) mod test_sim;

use commander::{Commander, Home};
use fence::FenceState;
use mission_manager::MissionManager;
use navigator::Nav;
pub use router::RouteStats;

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

/// How a vehicle is built.
#[derive(Debug, Clone)]
pub struct Config {
    /// MAVLink system id (1..=255).
    pub sysid: u8,
    pub preset: Preset,
    pub model: ModelKind,
    pub world: World,
    /// The geodetic origin of the local frame: the world's, the mission's and the policy
    /// link's (the first vehicle's pad).
    pub home: Geo,
    /// Start position relative to that origin, NED (m); multi-vehicle fleets spread out, and
    /// each vehicle's own home is its pad.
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
    /// Unix time at simulation time 0, us (0: unknown). SYSTEM_TIME reports this plus the
    /// simulation time: the binary sets it from the host's clock at start, a test leaves it 0.
    pub unix_base_us: u64,
    /// The physics' departure from the nominal preset (`--perturb`): only the simulated body
    /// is scaled; what the vehicle says it is and the own controller's tuning stay nominal.
    pub model_scale: ModelScale,
    /// Mean wind and turbulence (`--wind`).
    pub wind: WindConfig,
    /// Delay between a motor command (the policy's or the own controller's) and the ESCs,
    /// us of simulation time (`--latency-ms`), rounded to whole physics steps.
    pub actuator_latency_us: u64,
    /// Age of the state the policy link carries (`--state-latency-ms`), us of simulation
    /// time: HIL_STATE_QUATERNION sent at t holds the estimate of t minus this (the newest
    /// estimate at least that old; estimates come at the IMU's 250 Hz), as a state that took
    /// this long through the estimator's output, a companion link and the runtime reaches a
    /// policy. The own controller flies on the current estimate.
    pub state_latency_us: u64,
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
            unix_base_us: 0,
            model_scale: ModelScale::NOMINAL,
            wind: WindConfig::calm(),
            actuator_latency_us: 0,
            state_latency_us: 0,
        }
    }
}

/// Counters a driver prints on exit.
#[derive(Debug, Clone, Copy, Default)]
pub struct VehicleStats {
    pub gcs: LinkStats,
    pub policy: LinkStats,
    pub policy_accepted: u64,
    pub policy_rejected: u64,
    /// Policy-link frames refused because they were not from the bound autopilot: another
    /// system or component id, or another address (issue 16: anyone on the host could take
    /// the motors).
    pub policy_foreign_refused: u64,
    /// Policy-link frames from the bound autopilot.
    pub policy_owner_frames: u64,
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
    /// On the ground before the step in progress (set by `step_begin`).
    was_on_ground: bool,
    sensors: Sensors,
    /// The state estimator (`estimation`, `vehicle::estimator`) and its output as a state:
    /// what the controllers, the navigator, the land detector and the telemetry read.
    est: Estimator,
    est_state: State,
    sensor_clock: estimation::SensorClock,
    imu_last: ImuSample,
    baro_last: BaroSample,
    /// The air the vehicle flies in (`physics::wind`).
    wind: Wind,
    /// Motor commands on their way to the ESCs (`Config::actuator_latency_us`), oldest first.
    cmd_delay: VecDeque<[f64; 4]>,
    /// Length of that delay, physics steps.
    cmd_delay_steps: usize,
    /// Estimates with their times, oldest first, for the policy link's delayed state
    /// (`Config::state_latency_us`; empty when it is 0).
    state_delay: VecDeque<(u64, State)>,
    state_latency_us: u64,
    battery: Battery,
    land: LandDetector,
    landed: bool,
    ctrl: Controller,
    ctrl_out: Output,
    gains: Gains,
    params: ParamStore,
    hot: Hot,
    world: World,
    lockstep: bool,
    wait_for_policy: bool,

    /// Arming, modes, pre-arm checks and the failsafe state (`commander`).
    commander: Commander,
    /// What the own controller's navigator is doing (`navigator`).
    nav: Nav,
    /// A DO_CHANGE_SPEED command's cruise speed, m/s, until the mode changes.
    nav_speed_m_s: Option<f64>,
    unix_base_us: u64,
    /// The parameter list being sent on each link (GCS, policy), paced.
    param_lists: [ParamList; 2],
    /// The address of the autopilot the policy link is bound to (see
    /// [`Vehicle::handle_datagram_from`]).
    policy_addr: Option<SocketAddr>,
    /// The ground station's OFFBOARD setpoints (`offboard_control`).
    offboard: Offboard,

    sim_us: u64,
    step_us: u64,
    step_count: u64,
    /// Origin of the local frame (fixed: the world and the gates are drawn in it).
    origin: Geo,
    /// Where the vehicle returns to (`commander::Home`).
    home: Home,
    home_set: bool,

    /// Both links' mission servers and the flown mission (`mission_manager`).
    missions: MissionManager,
    /// The geofence and rally points (`fence`).
    geofence: FenceState,

    policy: PolicyLink,
    control_period_us: u64,
    next_state_us: u64,
    next_policy_slow_us: u64,
    policy_heard_wall_us: Option<u64>,
    policy_flying: bool,
    /// The policy flew a mission's gates and was lost (silent, faulty or released) on the
    /// fast step: the failsafe's next check acts on it (COM_OBL_RC_ACT).
    policy_dropped: bool,
    /// Wall time at which lockstep began waiting for an answer.
    waiting_since_wall_us: Option<u64>,

    gcs_heard_wall_us: Option<u64>,
    wall_us: u64,
    streams: Streams,
    /// MAVLink FTP of the storage directory (`ftp`), when enabled, and its next burst turn.
    ftp: Option<mavftp::Server>,
    next_ftp_burst_us: u64,
    /// The ULog flight log and its download (`logger`), when enabled.
    flight_log: Option<logger::FlightLog>,

    out: VecDeque<(Link, Vec<u8>)>,
    seq: [u8; 2],
    /// MAVLink 2 signing of both links (`signing.rs`; off without a key).
    signing: signing::Signing,
    /// Routing between the two links by target (`router`).
    router: router::Router,
    /// STATUSTEXT `id` of the next text (PX4 numbers every text, from 0).
    statustext_id: u16,
    stats: VehicleStats,
    uid: u64,
}

impl Vehicle {
    /// A disarmed vehicle on the ground at its start position.
    pub fn new(cfg: Config) -> Vehicle {
        // The nominal preset: the parameters (and the airframe description the policy
        // handshake reads, `airframe`) say what the vehicle is, whatever physics it flies.
        let mut tuning = preset_tuning(&cfg.preset);
        tuning.push((Param::MAV_SYS_ID, f32::from(cfg.sysid)));
        let params = ParamStore::new(&tuning);
        let gains = Gains::from_params(&params);
        // The simulated body may differ from the nominal preset; everything else uses it.
        let quad = Quadcopter::new(cfg.model_scale.apply(&cfg.preset), cfg.model);
        let mut state = State::landed(cfg.start_ned_m, 0.0);
        state.pos_ned_m.z = 0.0;
        let mut sensors = Sensors::new(cfg.noise, cfg.seed, cfg.home.alt_m);
        let imu_last = sensors.imu(&quad, &state, 1e-3);
        let baro_last = sensors.baro(&state);
        let est = Estimator::new(
            EstimatorParams::default(),
            cfg.home.alt_m,
            crate::physics::sensors::earth_field_ned_gauss(),
        );
        let mut battery = Battery::new(
            params.i(Param::BAT1_N_CELLS).max(1) as u32,
            f64::from(params.f(Param::BAT1_CAPACITY)),
            f64::from(params.f(Param::BAT1_V_CHARGED)),
            f64::from(params.f(Param::BAT1_V_EMPTY)),
        );
        battery.min_remaining = f64::from(params.f(Param::SIM_BAT_MIN_PCT)) / 100.0;
        let physics_rate = cfg.physics_rate_hz.clamp(50, 10_000);
        let step_us = 1_000_000 / u64::from(physics_rate);
        let control_period_us = control_period_us(cfg.control_rate_hz, step_us);
        let cmd_delay_steps =
            usize::try_from((cfg.actuator_latency_us + step_us / 2) / step_us).unwrap_or(0);
        let mut v = Vehicle {
            wind: Wind::new(cfg.wind, cfg.seed),
            cmd_delay: VecDeque::with_capacity(cmd_delay_steps + 1),
            cmd_delay_steps,
            state_delay: VecDeque::new(),
            state_latency_us: cfg.state_latency_us,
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
            was_on_ground: state.on_ground,
            est_state: state,
            state,
            sensors,
            est,
            sensor_clock: estimation::SensorClock::default(),
            imu_last,
            baro_last,
            battery,
            land: LandDetector::default(),
            landed: true,
            gains,
            hot: Hot::from(&params),
            params,
            world: cfg.world,
            lockstep: cfg.lockstep,
            wait_for_policy: cfg.wait_for_policy,
            commander: Commander::new(),
            nav: Nav::Idle,
            nav_speed_m_s: None,
            unix_base_us: cfg.unix_base_us,
            param_lists: [ParamList::default(); 2],
            policy_addr: None,
            offboard: Offboard::default(),
            sim_us: 0,
            step_us,
            step_count: 0,
            home: Home::at(&cfg.home, cfg.start_ned_m),
            origin: cfg.home,
            home_set: true,
            missions: MissionManager::new(cfg.sysid, COMP_ID),
            geofence: FenceState::default(),
            policy: PolicyLink::new(control_period_us),
            control_period_us,
            next_state_us: 0,
            next_policy_slow_us: 0,
            policy_heard_wall_us: None,
            policy_flying: false,
            policy_dropped: false,
            waiting_since_wall_us: None,
            gcs_heard_wall_us: None,
            wall_us: 0,
            streams: Streams::px4_normal(),
            ftp: None,
            next_ftp_burst_us: 0,
            flight_log: None,
            out: VecDeque::new(),
            seq: [0; 2],
            signing: signing::Signing::default(),
            router: router::Router::default(),
            statustext_id: 0,
            stats: VehicleStats::default(),
            uid: 0x5349_544c_0000_0000 ^ (u64::from(cfg.sysid) << 8) ^ cfg.seed,
        };
        v.boot_estimator();
        if let Some(m) = cfg.mission {
            v.missions.load_at_start(m);
        }
        v
    }

    // --------------------------------------------------------------------------------
    // Accessors
    // --------------------------------------------------------------------------------

    pub fn sysid(&self) -> u8 {
        self.sysid
    }
    /// The true state (physics, contact, gates, scoring); the controllers fly on
    /// [`Vehicle::estimate`].
    pub fn state(&self) -> &State {
        &self.state
    }
    pub fn mode(&self) -> FlightMode {
        self.commander.mode
    }
    pub fn armed(&self) -> bool {
        self.commander.armed
    }
    pub fn landed(&self) -> bool {
        self.landed
    }
    pub fn crashed(&self) -> bool {
        self.commander.crashed
    }
    pub fn sim_us(&self) -> u64 {
        self.sim_us
    }
    pub fn step_us(&self) -> u64 {
        self.step_us
    }
    /// The vehicle's home (its pad, or where it last armed, or set by DO_SET_HOME).
    pub fn home(&self) -> Geo {
        self.home.geo
    }
    /// The geodetic origin of the local frame (the world's and the mission's).
    pub fn origin(&self) -> Geo {
        self.origin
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
        self.missions.mission.as_ref()
    }
    pub fn next_gate(&self) -> usize {
        self.missions.progress.next_gate()
    }
    /// Whether the policy's commands drive the motors right now.
    pub fn policy_flying(&self) -> bool {
        self.policy_flying
    }
    /// The control period of the policy link (us of simulation time).
    pub fn control_period_us(&self) -> u64 {
        self.control_period_us
    }

    /// Whether the mission has been flown to its last gate and the vehicle is holding, landed
    /// or crashed (nothing more will happen without a ground station).
    pub fn finished(&self) -> bool {
        self.commander.crashed || (self.stats.missions_completed > 0 && !self.missions.running)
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

    /// One datagram from `from` on `link`. The policy link is bound to the autopilot first
    /// heard on it, by address and by ids (the vehicle's system id, component 191, the policy
    /// contract's `policy_wire::ids`), for the flight: a datagram from another address is
    /// refused and counted while the bound autopilot is present or the vehicle armed; once the
    /// vehicle is disarmed and the autopilot silent ([`POLICY_PRESENT_US`]) a new one may bind.
    /// An autopilot restarted in flight (a new port) is refused until then: the own controller
    /// flies meanwhile (the policy-loss failsafe).
    pub fn handle_datagram_from(
        &mut self,
        link: Link,
        from: SocketAddr,
        wall_us: u64,
        bytes: &[u8],
    ) -> Vec<Vec<u8>> {
        if link == Link::Policy
            && let Some(bound) = self.policy_addr
            && bound != from
        {
            let released = !self.commander.armed && !self.policy_present(wall_us);
            if !released {
                self.refuse_foreign_policy_frame();
                return Vec::new();
            }
            self.policy_addr = None;
        }
        let owner_before = self.stats.policy_owner_frames;
        let raws = self.handle_datagram(link, wall_us, bytes);
        if link == Link::Policy && self.stats.policy_owner_frames > owner_before {
            self.policy_addr = Some(from);
        }
        raws
    }

    /// The address the policy link is bound to (where its messages go).
    pub fn policy_peer(&self) -> Option<SocketAddr> {
        self.policy_addr
    }

    fn refuse_foreign_policy_frame(&mut self) {
        self.stats.policy_foreign_refused += 1;
        let n = self.stats.policy_foreign_refused;
        if n.is_power_of_two() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("policy link: {n} foreign frames refused"),
            );
        }
    }

    /// One datagram from `link` at wall time `wall_us`, from an address the caller has
    /// checked (see [`Vehicle::handle_datagram_from`]). Malformed frames are dropped and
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
            if let Some(n) = self.signing.check(link, &f.raw) {
                self.refuse_unsigned_frame(link, n);
                continue;
            }
            let sys = f.header.system_id as u8;
            let comp = f.header.component_id;
            if let MavMessage::SETUP_SIGNING(m) = &f.msg {
                // Never logged: it carries the key (the spec, "Logging").
                let signed = f.raw.get(2).is_some_and(|b| b & 1 != 0);
                self.handle_setup_signing(link, m, signed);
                continue;
            }
            if sys == self.sysid && comp == COMP_ID {
                raws.push(f.raw);
                continue; // our own echo
            }
            match link {
                Link::Gcs => match router::gcs_route(self.sysid, &f.msg) {
                    router::GcsRoute::Vehicle => self.handle_gcs(wall_us, sys, comp, &f.msg),
                    router::GcsRoute::Autopilot => self.route(Link::Policy, wall_us, &f.raw),
                    router::GcsRoute::Both => {
                        self.route(Link::Policy, wall_us, &f.raw);
                        self.handle_gcs(wall_us, sys, comp, &f.msg)
                    }
                },
                // Only the autopilot's component of this system speaks on the policy link.
                Link::Policy if (sys, comp) == (self.sysid, policy_wire::ids::AUTOPILOT_COMPID) => {
                    self.stats.policy_owner_frames += 1;
                    if router::autopilot_to_gcs(self.sysid, &f.msg) {
                        self.route(Link::Gcs, wall_us, &f.raw);
                    }
                    self.handle_policy(wall_us, sys, comp, &f.msg)
                }
                Link::Policy => self.refuse_foreign_policy_frame(),
            }
            raws.push(f.raw);
        }
        raws
    }

    fn handle_gcs(&mut self, wall_us: u64, sys: u8, comp: u8, msg: &MavMessage) {
        if let MavMessage::HEARTBEAT(hb) = msg
            && hb.mavtype == MavType::MAV_TYPE_GCS
        {
            self.gcs_heard_wall_us = Some(wall_us);
        }
        if let MavMessage::FILE_TRANSFER_PROTOCOL(m) = msg {
            self.handle_ftp(wall_us, sys, comp, m);
            return;
        }
        if self.handle_log_request(sys, comp, msg) {
            return;
        }
        if self.handle_offboard_setpoint(wall_us, msg) {
            return;
        }
        // AMSL items are checked against where the vehicle's home is now.
        self.missions.gcs.set_home(self.home.geo);
        if self
            .missions
            .gcs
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
                self.missions.policy.set_home(self.home.geo);
                if self
                    .missions
                    .policy
                    .handle_message(self.sim_us / 1000, sys, comp, msg)
                {
                    self.drain_mission(Link::Policy);
                } else {
                    self.handle_common(Link::Policy, sys, comp, msg);
                }
            }
        }
    }

    /// A parameter changed: re-read what depends on parameters.
    fn params_changed(&mut self) {
        self.gains = Gains::from_params(&self.params);
        self.hot = Hot::from(&self.params);
        self.battery.min_remaining = f64::from(self.params.f(Param::SIM_BAT_MIN_PCT)) / 100.0;
    }

    // --------------------------------------------------------------------------------
    // Time
    // --------------------------------------------------------------------------------

    /// Wall-clock work of the GCS link: telemetry at its rates, GCS heartbeat loss, the
    /// mission protocol's timeouts. Call it often (every loop turn).
    pub fn handle_wall_time(&mut self, wall_us: u64) {
        self.wall_us = self.wall_us.max(wall_us);
        self.missions.gcs.handle_timeout(wall_us / 1000);
        while let Some(m) = self.missions.gcs.poll_transmit() {
            self.send(Link::Gcs, m);
        }
        self.ftp_wall_time(wall_us);
        for id in self.streams.due(wall_us) {
            if let Some(m) = self.telemetry_message(id) {
                self.send(Link::Gcs, m);
            }
        }
        self.send_param_list(Link::Gcs);
        self.send_param_list(Link::Policy);
        // The policy link's slow messages at 1 Hz of wall time (in lockstep, simulation time
        // stands still until the autopilot answers, and the autopilot needs the home and the
        // mission before it can answer).
        if self.policy_present(wall_us) && wall_us >= self.next_policy_slow_us {
            self.next_policy_slow_us = wall_us + 1_000_000;
            self.send(Link::Policy, telemetry::heartbeat(&self.view()));
            self.send_home(Link::Policy);
            let mc = self.missions.policy.current_message();
            self.send(Link::Policy, mc);
        }
    }

    /// Earliest wall time at which [`Vehicle::handle_wall_time`] has work.
    pub fn next_wall_deadline_us(&self) -> u64 {
        let mut t = self.streams.next_due_us();
        if let Some(ms) = self.missions.gcs.poll_timeout() {
            t = t.min(ms * 1000);
        }
        for l in &self.param_lists {
            if let Some(due) = l.next_due_us() {
                t = t.min(due);
            }
        }
        if let Some(f) = self.ftp_deadline_us() {
            t = t.min(f);
        }
        t
    }

    /// Advances the simulation by one physics step (`step_us`).
    pub fn step(&mut self) {
        let cmd = self.step_begin();
        self.quad.step_fixed(&mut self.state, &cmd, &self.fixed);
        self.step_end();
    }

    /// The vehicle's body and step: vehicles whose bodies and steps compare equal can have
    /// their physics stepped together (the driver's batch, `Quadcopter::step_slots`).
    pub(crate) fn physics(&self) -> (&Quadcopter, &crate::physics::FixedStep) {
        (&self.quad, &self.fixed)
    }

    /// [`Self::step`] with the physics done by the caller: `step_begin` gives the motor command,
    /// the caller steps [`Self::state_mut`] with `Quadcopter::step_fixed` (or a batch of
    /// vehicles with `Quadcopter::step_slots`, which gives the same bits) with
    /// [`Self::physics`], then calls [`Self::step_end`]. The fleet's driver batches the
    /// physics of its vehicles this way.
    pub(crate) fn step_begin(&mut self) -> [f64; 4] {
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
        self.missions.policy.handle_timeout(self.sim_us / 1000);
        while let Some(m) = self.missions.policy.poll_transmit() {
            self.send(Link::Policy, m);
        }

        self.update_who_flies(wall);

        // Motor commands, through the actuator delay, at the battery's voltage.
        let cmd = self.motor_command(dt);
        let cmd = self.delayed(cmd);
        let cmd = self.at_battery_voltage(cmd);
        self.wind.update(&mut self.state, dt);

        // The physics follows (the caller's), from here.
        self.prev_pos = self.state.pos_ned_m;
        self.was_on_ground = self.state.on_ground;
        cmd
    }

    /// The vehicle state the physics steps between [`Self::step_begin`] and
    /// [`Self::step_end`].
    pub(crate) fn state_mut(&mut self) -> &mut State {
        &mut self.state
    }

    /// The rest of a step after its physics (see [`Self::step_begin`]).
    pub(crate) fn step_end(&mut self) {
        let was_on_ground = self.was_on_ground;
        self.sim_us += self.step_us;
        self.step_count += 1;
        self.stats.steps += 1;
        if !self.state.is_finite() {
            // Never propagate NaN: a diverged state is a crash at the last good place.
            let p = self.prev_pos;
            self.state = State::landed(Vector3::new(p.x, p.y, 0.0), 0.0);
            self.on_crash("Critical failure: simulation diverged");
        }
        self.sense();

        // Contacts: the one crash definition (`physics::contact`). Armed or not: a vehicle that
        // falls after a kill (a forced disarm in the air) and hits the ground hard has crashed
        // too. A disarmed vehicle standing on the ground does not collide with anything.
        if !self.commander.crashed && (self.commander.armed || !was_on_ground) {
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
        if self.missions.running && self.commander.armed {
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

    /// `cmd` after the actuator latency: the command of `cmd_delay_steps` steps ago.
    fn delayed(&mut self, cmd: [f64; 4]) -> [f64; 4] {
        if self.cmd_delay_steps == 0 {
            return cmd;
        }
        self.cmd_delay.push_back(cmd);
        if self.cmd_delay.len() > self.cmd_delay_steps {
            self.cmd_delay.pop_front().unwrap_or(cmd)
        } else {
            [0.0; 4]
        }
    }

    /// `cmd` as the motors turn it at the battery's loaded voltage (`motor::command_at_voltage`).
    /// The preset's ESC range is taken as what the motors reach at the pack's nominal voltage,
    /// 3.7 V per cell (the LiPo cell's nominal voltage, e.g. IEC 61960; design choice): a fuller
    /// pack's extra headroom is not modelled, a pack sagging below it slows every rotor in
    /// proportion.
    fn at_battery_voltage(&self, cmd: [f64; 4]) -> [f64; 4] {
        let nominal_v = 3.7 * f64::from(self.battery.cells);
        let v = self.battery.last().voltage_v;
        if !self.commander.armed || v >= nominal_v {
            return cmd;
        }
        let k = v / nominal_v;
        let p = self.quad.preset();
        cmd.map(|u| crate::physics::motor::command_at_voltage(u, k, p))
    }

    /// Who flies this step, the policy or the own controller (and the messages of a change).
    fn update_who_flies(&mut self, wall: u64) {
        let policy_wanted = self.commander.armed
            && (self.commander.mode.policy_flies()
                || (self.commander.mode == FlightMode::Mission
                    && self.missions.running
                    && self.nav == Nav::Gates
                    && self.policy_present(wall)));
        let policy_ok = policy_wanted && self.policy_flying_allowed();
        let in_gates = self.commander.armed
            && self.commander.mode == FlightMode::Mission
            && self.missions.running
            && self.nav == Nav::Gates;
        // Lost while flying the gates (not ended by the mission or the operator).
        self.policy_dropped =
            in_gates && (self.policy_dropped || (self.policy_flying && !policy_ok));
        if policy_ok {
            self.policy_dropped = false;
        }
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
                if self.commander.mode.policy_flies() {
                    self.begin_hold();
                }
            }
        }
    }

    /// The motor commands of this step: none disarmed or crashed, else the policy's or the
    /// own controller's (run every [`CONTROLLER_DECIMATION`] steps).
    fn motor_command(&mut self, dt: f64) -> [f64; 4] {
        if !self.commander.armed || self.commander.crashed {
            [0.0; 4]
        } else if self.policy_flying {
            self.stats.steps_flown_by_policy += 1;
            self.policy.cmd
        } else {
            if self.step_count.is_multiple_of(CONTROLLER_DECIMATION) {
                let cdt = dt * CONTROLLER_DECIMATION as f64;
                if self.commander.mode == FlightMode::Offboard {
                    self.ctrl_out = self.offboard_output(cdt);
                    return self.ctrl_out.cmd;
                }
                let sp = self.navigate();
                self.ctrl_out = match sp {
                    Some(sp) => self.ctrl.update(&self.est_state, &sp, &self.gains, cdt),
                    None => Output {
                        cmd: [0.0; 4],
                        thrust_n: 0.0,
                        thrust_over_hover: 0.0,
                    },
                };
            }
            self.ctrl_out.cmd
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
            .update(if self.commander.armed { power } else { 0.0 }, dt);

        let v = self.est_state.vel_ned_m_s;
        let thrust_over_hover = if self.policy_flying {
            let u: f64 = self.policy.cmd.iter().sum::<f64>() / 4.0;
            u / self.gains.thr_hover.max(1e-3)
        } else {
            self.ctrl_out.thrust_over_hover
        };
        let landed = self.land.update(
            self.sim_us as f64 * 1e-6,
            &Sample {
                armed: self.commander.armed,
                vz_m_s: v.z,
                v_xy_m_s: v.x.hypot(v.y),
                rate_rad_s: self.est_state.omega_frd_rad_s.norm(),
                thrust_over_hover,
            },
        ) || (self.state.on_ground && !self.commander.armed);
        if landed != self.landed {
            self.landed = landed;
            self.commander.landed_since_us = landed.then_some(self.sim_us);
            if landed && self.commander.armed {
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
            }
        }
        self.auto_disarm();
        self.update_home_while_landed();

        self.run_failsafes();
        self.check_offboard_loss();
        self.logger_update();
    }

    // --------------------------------------------------------------------------------
    // Output
    // --------------------------------------------------------------------------------

    /// The next datagram to send and its link.
    pub fn poll_transmit(&mut self) -> Option<(Link, Vec<u8>)> {
        // Signed as it leaves, not when queued: a COMMAND_ACK is queued ahead of the messages
        // its command already queued (commands.rs, `ack_at`), and each stream's signing
        // timestamps must increase in the order the frames are sent.
        let (link, bytes) = self.out.pop_front()?;
        Some((link, self.signing.outgoing(link, bytes)))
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
        let id = self.statustext_id;
        self.statustext_id = id.wrapping_add(1);
        let to_policy = self.policy_present(self.wall_us);
        self.log_text(severity, text);
        for m in telemetry::statustext(severity, text, id) {
            self.send(Link::Gcs, m.clone());
            if to_policy {
                self.send(Link::Policy, m);
            }
        }
    }

    /// HOME_POSITION: the vehicle's home to the ground station, the frame origin to the
    /// policy (the policy contract, `policy_wire::home`).
    fn send_home(&mut self, link: Link) {
        let m = match link {
            Link::Gcs => telemetry::home_position(&self.view()),
            Link::Policy => telemetry::frame_origin(&self.view()),
        };
        self.send(link, m);
    }

    /// HIL_STATE_QUATERNION (the estimate) and HIL_SENSOR (the latest IMU, magnetometer and
    /// barometer samples, as the estimator got them).
    fn send_policy_state(&mut self) {
        let imu = self.imu_last;
        let baro = self.baro_last;
        let t = self.sim_us;
        let mut view = self.view();
        if self.state_latency_us > 0
            && let Some((_, old)) = self.state_delay.front()
        {
            view.state = old;
        }
        let hs = telemetry::hil_state_quaternion(&view, t);
        self.send(Link::Policy, hs);
        let sensor = telemetry::hil_sensor(t, &imu, &baro);
        self.send(Link::Policy, sensor);
        self.policy.state_sent(t);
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
                // The newest fix the flight controller received (the boot guarantees one).
                let gps = self.sensor_clock.gps_last?;
                telemetry::gps_raw_int(&self.view(), &gps)
            }
            VFR_HUD_DATA::ID => telemetry::vfr_hud(&self.view()),
            EXTENDED_SYS_STATE_DATA::ID => telemetry::extended_sys_state(&self.view()),
            BATTERY_STATUS_DATA::ID => telemetry::battery_status(&self.view()),
            HOME_POSITION_DATA::ID => telemetry::home_position(&self.view()),
            MISSION_CURRENT_DATA::ID => self.missions.gcs.current_message(),
            CURRENT_MODE_DATA::ID => telemetry::current_mode(self.commander.mode),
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
            state: &self.est_state,
            specific_force_frd_m_s2: self.estimated_specific_force_frd(),
            quad: &self.quad,
            params: &self.params,
            origin: self.origin,
            home: self.home.geo,
            home_ned_m: self.home.ned_m,
            home_set: self.home_set,
            mode: self.commander.mode,
            armed: self.commander.armed,
            landed: self.landed,
            critical: self.commander.failsafe.critical() || self.commander.crashed,
            gps_failed: self.commander.gps_failed,
            prearm_failure: self.prearm_failure(),
            battery: self.battery.last(),
            thrust_fraction: if self.commander.armed {
                c.iter().sum::<f64>() / 4.0
            } else {
                0.0
            },
            fence_enabled: self.geofence.has_fence()
                || (self.params.i(Param::GF_ACTION) != 0
                    && (self.params.f(Param::GF_MAX_HOR_DIST) > 0.0
                        || self.params.f(Param::GF_MAX_VER_DIST) > 0.0)),
            fence_breached: self.commander.failsafe.fence_breached(),
        }
    }
}

/// The parameters read every step, cached in the units the loops use (`params_changed`
/// refreshes them after every PARAM_SET).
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
        let f = |n: Param| f64::from(p.f(n));
        Hot {
            of_loss_t_us: (f(Param::COM_OF_LOSS_T) * 1e6) as u64,
            tko_speed: f(Param::MPC_TKO_SPEED),
            xy_cruise: f(Param::MPC_XY_CRUISE),
            acc_rad: f(Param::NAV_ACC_RAD),
            land_speed: f(Param::MPC_LAND_SPEED),
            failsafe: failsafe::Params::from_params(p),
        }
    }
}

/// The policy link's control period for `hz`, a whole number of physics steps.
fn control_period_us(hz: u32, step_us: u64) -> u64 {
    let hz = hz.clamp(1, 1000);
    let raw = 1_000_000 / u64::from(hz);
    (raw / step_us).max(1) * step_us
}
