//! The command and parameter protocols both links serve: PARAM_*, COMMAND_LONG/INT (one
//! handler per command family) and SET_MODE.

use mavlink::MessageData;
use mavlink::dialects::common::*;
use mission::Geo;

use super::commander::Home;
use super::navigator::{AfterGoto, Nav};
use super::{COMP_ID, Link, Vehicle, control_period_us};
use crate::vehicle::controller::yaw_of;
use crate::vehicle::modes::FlightMode;
use crate::vehicle::params::{DEFS, Param, ParamError, id_to_str, index_of};
use crate::vehicle::telemetry;

/// Arguments of COMMAND_LONG / COMMAND_INT (x, y as integers for COMMAND_INT).
pub(super) struct CmdArgs {
    p: [f32; 7],
    x: Option<i32>,
    y: Option<i32>,
}

/// MAV_CMD_COMPONENT_ARM_DISARM's param 2 that forces (arms without the pre-arm checks,
/// disarms in the air): the MAVLink definition's magic number.
const FORCE_ARM_DISARM: f32 = 21196.0;

/// The high word of an f64 NaN (0x7ff8_0000_0000_0000): what a COMMAND_INT's x and y hold when
/// a sender put NaN there as an int (PX4 checks for this value).
const NAN_AS_INT: i32 = 0x7ff8_0000;
/// Farthest home from the local frame's origin, m, horizontally or vertically (design choice:
/// far beyond a multicopter's range, an x500's ~20 min at ~10 m/s being about 12 km, and
/// near enough that the frame's flat-earth distances stay metres; the pole and an altitude of
/// 3.4e38 m are not homes).
const HOME_MAX_DIST_M: f64 = 50_000.0;

impl CmdArgs {
    fn from_long(c: &COMMAND_LONG_DATA) -> CmdArgs {
        CmdArgs {
            p: [
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ],
            x: None,
            y: None,
        }
    }

    fn from_int(c: &COMMAND_INT_DATA) -> CmdArgs {
        CmdArgs {
            p: [
                c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
            ],
            x: Some(c.x),
            y: Some(c.y),
        }
    }

    /// Latitude and longitude (deg) of params 5 and 6: degE7 integers in COMMAND_INT (both
    /// INT32_MAX: not given, NaN, as PX4's `mavlink_receiver.cpp` reads them), degrees in
    /// COMMAND_LONG.
    fn lat_lon_deg(&self) -> (f64, f64) {
        match (self.x, self.y) {
            (Some(i32::MAX), Some(i32::MAX)) => (f64::NAN, f64::NAN),
            (Some(x), Some(y)) => (f64::from(x) * 1e-7, f64::from(y) * 1e-7),
            _ => (f64::from(self.p[4]), f64::from(self.p[5])),
        }
    }

    /// ARM_DISARM's force flag.
    fn force(&self) -> bool {
        (self.p[1] - FORCE_ARM_DISARM).abs() < 0.5
    }
}

/// The 16 bytes of a param_id field, whatever array type the dialect uses.
fn param_id_bytes(id: &mavlink::types::CharArray<16>) -> [u8; 16] {
    **id
}

impl Vehicle {
    /// Messages both links serve: parameters, commands, modes.
    pub(super) fn handle_common(&mut self, link: Link, sys: u8, comp: u8, msg: &MavMessage) {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_SET(_) => self.handle_param(link, msg),
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                let args = CmdArgs::from_long(c);
                let at = self.out.len();
                let res = self.command(link, c.command, &args);
                self.ack_at(at, link, sys, comp, c.command, res);
            }
            MavMessage::COMMAND_INT(c) if self.for_us(c.target_system, c.target_component) => {
                let args = CmdArgs::from_int(c);
                let at = self.out.len();
                // x and y both 0x7ff80000: a float NaN sent as an int by mistake; PX4
                // (`mavlink_receiver.cpp`, `handle_message_command_int`) denies the command.
                let res = if c.x == NAN_AS_INT && c.y == NAN_AS_INT {
                    MavResult::MAV_RESULT_DENIED
                } else {
                    self.command(link, c.command, &args)
                };
                self.ack_at(at, link, sys, comp, c.command, res);
            }
            // TIMESYNC from a peer (tc1 = 0): stamped with our clock and returned, as PX4's
            // `src/lib/timesync/Timesync.cpp` does (`tc1` = now in ns, `ts1` echoed, addressed
            // to the sender). Our clock is the simulation's, as PX4 SITL's in lockstep.
            MavMessage::TIMESYNC(t)
                if t.tc1 == 0 && (t.target_system == 0 || t.target_system == self.sysid) =>
            {
                let reply = MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: i64::try_from(self.sim_us.saturating_mul(1000)).unwrap_or(i64::MAX),
                    ts1: t.ts1,
                    target_system: sys,
                    target_component: comp,
                });
                self.send(link, reply);
            }
            // SET_MODE: superseded by DO_SET_MODE (2015), still sent by ground stations.
            #[allow(deprecated)]
            MavMessage::SET_MODE(m) if m.target_system == self.sysid => {
                if let Some(mode) = FlightMode::from_custom_mode(m.custom_mode) {
                    let _ = self.request_mode(mode);
                }
            }
            _ => {}
        }
    }

    /// The parameter protocol (PX4 `src/modules/mavlink/mavlink_parameters.cpp`).
    fn handle_param(&mut self, link: Link, msg: &MavMessage) {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                // Paced (`param_list`): the first burst now, the rest as wall time passes.
                self.param_lists[link as usize].request(self.wall_us);
                self.send_param_list(link);
            }
            MavMessage::PARAM_REQUEST_READ(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                let idx = if m.param_index >= 0 {
                    Some(m.param_index as usize)
                } else {
                    index_of(&id_to_str(&param_id_bytes(&m.param_id)))
                };
                // An unknown name or index is not answered (PX4 the same).
                if let Some(v) = idx.and_then(|i| self.params.param_value(i)) {
                    self.send(link, MavMessage::PARAM_VALUE(v));
                }
            }
            MavMessage::PARAM_SET(m) if self.for_us(m.target_system, m.target_component) => {
                let name = id_to_str(&param_id_bytes(&m.param_id));
                match self
                    .params
                    .set_from_wire(&name, m.param_value, m.param_type)
                {
                    Ok(i) => {
                        self.params_changed();
                        if let Some(v) = self.params.param_value(i) {
                            self.send(link, MavMessage::PARAM_VALUE(v));
                        }
                    }
                    Err(e) => {
                        // The spec: PARAM_SET is always answered with the current value. An
                        // unknown name has none and a mismatched type is not a write: as PX4
                        // (`mavlink_parameters.cpp`, "[pm] unknown param", "[pm] param types
                        // mismatch"), only a STATUSTEXT says so.
                        self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &format!("{e}"));
                        let answered = !matches!(e, ParamError::TypeMismatch { .. });
                        if let Some(v) = index_of(&name)
                            .filter(|_| answered)
                            .and_then(|i| self.params.param_value(i))
                        {
                            self.send(link, MavMessage::PARAM_VALUE(v));
                        }
                    }
                }
            }
            _ => {}
        }
    }

    pub(super) fn for_us(&self, sys: u8, comp: u8) -> bool {
        (sys == self.sysid || sys == 0) && (comp == COMP_ID || comp == 0)
    }

    /// COMMAND_ACK, queued before whatever the command itself sent (PX4 acknowledges first,
    /// then sends the requested message; clients wait for the ACK before reading on).
    pub(super) fn ack_at(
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

    /// COMMAND_LONG / COMMAND_INT: one handler per command family (PX4 splits them the same
    /// way between commander, navigator and the mavlink module).
    pub(super) fn command(&mut self, link: Link, cmd: MavCmd, a: &CmdArgs) -> MavResult {
        use MavCmd::*;
        match cmd {
            MAV_CMD_COMPONENT_ARM_DISARM | MAV_CMD_NAV_TAKEOFF => self.cmd_arming(cmd, a),
            MAV_CMD_NAV_LAND
            | MAV_CMD_NAV_RETURN_TO_LAUNCH
            | MAV_CMD_MISSION_START
            | MAV_CMD_DO_SET_MODE
            | MAV_CMD_DO_SET_STANDARD_MODE => self.cmd_mode(cmd, a),
            MAV_CMD_DO_REPOSITION => self.cmd_reposition(a),
            MAV_CMD_DO_CHANGE_SPEED => self.cmd_change_speed(a),
            MAV_CMD_DO_ORBIT => self.cmd_orbit(&a.p, a.lat_lon_deg()),
            MAV_CMD_DO_FLIGHTTERMINATION => self.cmd_flight_termination(a),
            MAV_CMD_DO_SET_HOME => self.cmd_set_home(a),
            // REQUEST_AUTOPILOT_CAPABILITIES: superseded by REQUEST_MESSAGE (2019), still sent
            // by older ground stations.
            #[allow(deprecated)]
            MAV_CMD_SET_MESSAGE_INTERVAL
            | MAV_CMD_GET_MESSAGE_INTERVAL
            | MAV_CMD_REQUEST_MESSAGE
            | MAV_CMD_REQUEST_PROTOCOL_VERSION
            | MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => self.cmd_messages(link, cmd, a),
            MAV_CMD_DO_SET_MISSION_CURRENT => self.cmd_set_mission_current(a),
            MAV_CMD_INJECT_FAILURE => self.cmd_inject_failure(a),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// Arming, disarming and takeoff (commander).
    fn cmd_arming(&mut self, cmd: MavCmd, a: &CmdArgs) -> MavResult {
        use MavResult::*;
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = a.force();
                if a.p[0] > 0.5 {
                    self.arm(force)
                } else {
                    self.disarm(force, "Disarmed by command")
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                // param7: altitude AMSL; NaN: MIS_TAKEOFF_ALT above home (PX4's navigator,
                // `takeoff.cpp`). Disarmed, the climb waits for the arming.
                let rel = if a.p[6].is_finite() {
                    f64::from(a.p[6]) - self.home.geo.alt_m
                } else {
                    f64::from(self.params.f(Param::MIS_TAKEOFF_ALT))
                };
                if rel > mission::items::MAX_HEIGHT_ABOVE_HOME_M {
                    return self.refuse_height("Takeoff", rel);
                }
                self.takeoff_or_wait(rel.max(0.5));
                MAV_RESULT_ACCEPTED
            }
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// Mode changes: land, return, mission start, DO_SET_MODE and standard modes.
    fn cmd_mode(&mut self, cmd: MavCmd, a: &CmdArgs) -> MavResult {
        use MavResult::*;
        match cmd {
            MavCmd::MAV_CMD_NAV_LAND => self.request_mode(FlightMode::Land),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.request_mode(FlightMode::Rtl),
            MavCmd::MAV_CMD_MISSION_START => {
                if self.missions.mission.is_none() {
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
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// DO_REPOSITION: fly to a point and hold there (navigator).
    /// A take-off or reposition above [`mission::items::MAX_HEIGHT_ABOVE_HOME_M`]: refused,
    /// with a text saying why.
    fn refuse_height(&mut self, what: &str, above_home_m: f64) -> MavResult {
        self.statustext(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            &format!(
                "{what} denied: {above_home_m:.0} m above home, max {:.0}",
                mission::items::MAX_HEIGHT_ABOVE_HOME_M
            ),
        );
        MavResult::MAV_RESULT_DENIED
    }

    fn cmd_reposition(&mut self, a: &CmdArgs) -> MavResult {
        use MavResult::*;
        if !self.commander.armed || self.landed {
            return MAV_RESULT_DENIED;
        }
        let (lat, lon) = a.lat_lon_deg();
        let here = self.origin.from_ned(&self.est_state.pos_ned_m);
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
        let target = self.origin.to_ned(&Geo::new(lat, lon, alt));
        if !target.iter().all(|c| c.is_finite()) {
            return MAV_RESULT_DENIED;
        }
        if alt - self.home.geo.alt_m > mission::items::MAX_HEIGHT_ABOVE_HOME_M {
            return self.refuse_height("Reposition", alt - self.home.geo.alt_m);
        }
        // param4: yaw in radians, NaN keeps the heading (PX4 `navigator_main.cpp`,
        // VEHICLE_CMD_DO_REPOSITION; MAVSDK's `goto_location` sends radians too).
        let yaw = if a.p[3].is_finite() {
            f64::from(a.p[3])
        } else {
            yaw_of(&self.est_state.att)
        };
        self.set_mode(FlightMode::Hold);
        self.nav = Nav::Goto {
            pos: target,
            yaw,
            then: AfterGoto::Hold,
        };
        MAV_RESULT_ACCEPTED
    }

    /// DO_CHANGE_SPEED: param2 > 0 is the auto modes' cruise speed until the mode changes, 0 or
    /// less (or NaN) the default again; always accepted, the speed type (param1) not told
    /// apart, as PX4's navigator does (`navigator_main.cpp`, VEHICLE_CMD_DO_CHANGE_SPEED).
    /// Bounded by MPC_XY_VEL_MAX.
    fn cmd_change_speed(&mut self, a: &CmdArgs) -> MavResult {
        let v = f64::from(a.p[1]);
        self.nav_speed_m_s = (v > f64::from(f32::EPSILON)).then(|| v.min(self.gains.xy_vel_max));
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// DO_FLIGHTTERMINATION: param1 > 0.5 stops the motors in flight (the vehicle falls), as
    /// PX4's commander enters its termination state (`Commander.cpp`,
    /// VEHICLE_CMD_DO_FLIGHTTERMINATION); denied when disarmed or with param1 <= 0.5.
    fn cmd_flight_termination(&mut self, a: &CmdArgs) -> MavResult {
        // NaN is no request either.
        let asked = a.p[0] > 0.5;
        if !asked || !self.commander.armed {
            return MavResult::MAV_RESULT_DENIED;
        }
        self.statustext(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "Flight termination active",
        );
        self.apply_action(crate::vehicle::failsafe::Action::Terminate);
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// DO_SET_HOME: here (param 1 = 1) or the given point, as PX4's commander handles it
    /// (`Commander.cpp`, VEHICLE_CMD_DO_SET_HOME; `HomePosition::setManually`): a home set by
    /// hand stays where it is at the next arming, and the local frame does not move (the
    /// world, the gates and the policy's frame stay put; only where RTL returns changes).
    /// PX4 checks only that the numbers are finite; we also refuse a home the local frame
    /// cannot hold (see [`HOME_MAX_DIST_M`]).
    fn cmd_set_home(&mut self, a: &CmdArgs) -> MavResult {
        use MavResult::*;
        let ned = if a.p[0] > 0.5 {
            self.est_state.pos_ned_m
        } else {
            let (lat, lon) = a.lat_lon_deg();
            let g = Geo::new(lat, lon, f64::from(a.p[6]));
            if !g.is_valid() || !g.alt_m.is_finite() {
                return MAV_RESULT_DENIED;
            }
            self.origin.to_ned(&g)
        };
        if !(ned.x.hypot(ned.y) <= HOME_MAX_DIST_M && ned.z.abs() <= HOME_MAX_DIST_M) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("Home refused: {HOME_MAX_DIST_M} m or more from the local origin"),
            );
            return MAV_RESULT_DENIED;
        }
        self.home = Home::at(&self.origin, ned);
        self.home.manual = true;
        self.home_set = true;
        self.send_home(Link::Gcs);
        MAV_RESULT_ACCEPTED
    }

    /// Message rates and one-off messages (mavlink module).
    fn cmd_messages(&mut self, link: Link, cmd: MavCmd, a: &CmdArgs) -> MavResult {
        use MavResult::*;
        match cmd {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = a.p[0] as u32;
                let interval = a.p[1];
                // The heartbeat cannot be changed (PX4 `MavlinkReceiver::set_message_interval`
                // returns an error, answered FAILED).
                if id == HEARTBEAT_DATA::ID {
                    return MAV_RESULT_FAILED;
                }
                match link {
                    // Each link has its own streams, as each PX4 MAVLink instance does: the
                    // policy link's one stream is HIL_STATE_QUATERNION at the control rate,
                    // and the ground station's streams are not its to change.
                    Link::Policy if id == HIL_STATE_QUATERNION_DATA::ID => {
                        if interval > 0.0 {
                            let hz = (1e6 / f64::from(interval)).round() as u32;
                            let period = control_period_us(hz, self.step_us);
                            // A new rate keeps the link's history (a repeated request must
                            // not reset the stream and flap who flies).
                            if period != self.control_period_us {
                                self.control_period_us = period;
                                self.policy.set_control_period(period);
                            }
                        }
                        MAV_RESULT_ACCEPTED
                    }
                    Link::Policy => MAV_RESULT_UNSUPPORTED,
                    Link::Gcs if self.streams.set_interval(id, interval) => MAV_RESULT_ACCEPTED,
                    Link::Gcs => MAV_RESULT_UNSUPPORTED,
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
            // Superseded by REQUEST_MESSAGE(MESSAGE_INTERVAL), still sent by older clients.
            #[allow(deprecated)]
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                let m = self.message_interval(link, a.p[0] as u32);
                self.send(link, m);
                MAV_RESULT_ACCEPTED
            }
            // Superseded by REQUEST_MESSAGE(PROTOCOL_VERSION), still sent by older clients.
            #[allow(deprecated)]
            MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                self.send(link, telemetry::protocol_version());
                MAV_RESULT_ACCEPTED
            }
            #[allow(deprecated)] // see `command`
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.send_requested(link, AUTOPILOT_VERSION_DATA::ID, 0.0);
                MAV_RESULT_ACCEPTED
            }
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// DO_SET_MISSION_CURRENT: param1 the mission item to fly next (PX4 `Commander.cpp`
    /// hands it to the navigator; an item past the end, or no mission, is denied).
    fn cmd_set_mission_current(&mut self, a: &CmdArgs) -> MavResult {
        let seq = a.p[0];
        let count = self.missions.gcs.items().len();
        if !(seq.is_finite() && seq >= 0.0 && (seq as usize) < count) {
            return MavResult::MAV_RESULT_DENIED;
        }
        self.set_current_item(seq as u16);
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// INJECT_FAILURE (GPS off/on), only with SYS_FAILURE_EN = 1 as in PX4.
    fn cmd_inject_failure(&mut self, a: &CmdArgs) -> MavResult {
        use MavResult::*;
        if self.params.i(Param::SYS_FAILURE_EN) != 1 {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Failure injection disabled (SYS_FAILURE_EN)",
            );
            return MAV_RESULT_DENIED;
        }
        // FAILURE_UNIT_SENSOR_GPS = 3; FAILURE_TYPE_OK = 0, FAILURE_TYPE_OFF = 1.
        if a.p[0] as u32 == 3 {
            self.commander.gps_failed = a.p[1] as u32 == 1;
            let t = if self.commander.gps_failed {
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

    /// Answers REQUEST_MESSAGE; false for a message we cannot send.
    /// MESSAGE_INTERVAL of message `id` on `link`: its interval, us (-1 off, 0 no such stream),
    /// as PX4's `mavlink_receiver.cpp` (`get_message_interval`) answers it.
    fn message_interval(&self, link: Link, id: u32) -> MavMessage {
        let interval_us = if link == Link::Policy && id == HIL_STATE_QUATERNION_DATA::ID {
            i32::try_from(self.control_period_us).unwrap_or(i32::MAX)
        } else {
            self.streams.interval_us(id)
        };
        MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us,
            message_id: id as u16,
        })
    }

    /// The parameters of `link`'s list that are due now.
    pub(super) fn send_param_list(&mut self, link: Link) {
        for i in self.param_lists[link as usize].due(self.wall_us, DEFS.len()) {
            if let Some(v) = self.params.param_value(i) {
                self.send(link, MavMessage::PARAM_VALUE(v));
            }
        }
    }

    pub(super) fn send_requested(&mut self, link: Link, id: u32, p2: f32) -> bool {
        let msgs: Vec<MavMessage> = match id {
            AUTOPILOT_VERSION_DATA::ID => {
                vec![telemetry::autopilot_version(self.uid, self.ftp_enabled())]
            }
            HOME_POSITION_DATA::ID => vec![match link {
                Link::Gcs => telemetry::home_position(&self.view()),
                Link::Policy => telemetry::frame_origin(&self.view()),
            }],
            AVAILABLE_MODES_DATA::ID => {
                let which = p2 as usize;
                telemetry::available_modes()
                    .into_iter()
                    .enumerate()
                    .filter(|(i, _)| which == 0 || which == i + 1)
                    .map(|(_, m)| m)
                    .collect()
            }
            CURRENT_MODE_DATA::ID => vec![telemetry::current_mode(self.commander.mode)],
            SYSTEM_TIME_DATA::ID => vec![telemetry::system_time(&self.view(), self.unix_base_us)],
            MISSION_CURRENT_DATA::ID => vec![self.missions.gcs.current_message()],
            MESSAGE_INTERVAL_DATA::ID => vec![self.message_interval(link, p2 as u32)],
            #[allow(deprecated)] // see `telemetry::protocol_version`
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
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;

    /// Issue 16, item 4: each 14-byte PARAM_REQUEST_LIST queued every parameter at once,
    /// without bound (22 datagrams made 5 M frames). Now a flood of requests sends one paced
    /// list.
    #[test]
    fn a_flood_of_param_request_lists_sends_one_paced_list() {
        let mut s = Sim::new();
        let n = DEFS.len();
        for _ in 0..1000 {
            s.gcs(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }));
        }
        s.run(1.0);
        let sent = s
            .gcs_rx
            .iter()
            .filter(|m| matches!(m, MavMessage::PARAM_VALUE(_)))
            .count();
        // One list (plus the burst of the first request, restarted) instead of 1000 lists.
        assert!(
            sent >= n && sent <= n + 32,
            "{sent} PARAM_VALUEs for {n} parameters"
        );
    }

    #[test]
    fn param_list_serves_every_index_and_set_is_always_answered() {
        let mut s = Sim::new();
        s.gcs(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }));
        // The first burst at once, the rest paced (`param_list`): all within 0.3 s.
        let first = s
            .gcs_rx
            .iter()
            .filter(|m| matches!(m, MavMessage::PARAM_VALUE(_)))
            .count();
        assert_eq!(first, crate::vehicle::param_list::BURST as usize);
        s.run(0.3);
        let vals: Vec<_> = s
            .gcs_rx
            .iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_VALUE(p) => Some(p.clone()),
                _ => None,
            })
            .collect();
        let n = vals[0].param_count as usize;
        assert_eq!(vals.len(), n);
        let mut idx: Vec<u16> = vals.iter().map(|p| p.param_index).collect();
        idx.sort();
        assert_eq!(idx, (0..n as u16).collect::<Vec<_>>());

        // Out of range: refused, answered with the unchanged value.
        s.gcs_rx.clear();
        s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 5000.0,
            target_system: 1,
            target_component: 1,
            param_id: "MIS_TAKEOFF_ALT".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        let pv = s
            .gcs_rx
            .iter()
            .find_map(|m| match m {
                MavMessage::PARAM_VALUE(p) => Some(p.clone()),
                _ => None,
            })
            .unwrap();
        assert_eq!(pv.param_value, 2.5);
    }

    #[test]
    fn unsupported_command_is_answered_unsupported() {
        let mut s = Sim::new();
        let r = s.command(
            MavCmd::MAV_CMD_DO_SET_SERVO,
            [1.0, 1500.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(r, MavResult::MAV_RESULT_UNSUPPORTED);
    }

    #[test]
    fn command_int_carries_lat_lon_in_deg_e7_command_long_in_degrees() {
        let long = CmdArgs::from_long(&COMMAND_LONG_DATA {
            param5: 47.25,
            param6: 8.5,
            ..Default::default()
        });
        assert_eq!(long.lat_lon_deg(), (47.25, 8.5));
        let int = CmdArgs::from_int(&COMMAND_INT_DATA {
            x: 473_977_420,
            y: 85_455_940,
            ..Default::default()
        });
        assert_eq!(
            int.lat_lon_deg(),
            (473_977_420.0 * 1e-7, 85_455_940.0 * 1e-7)
        );
    }

    #[test]
    fn only_the_magic_number_forces_arming() {
        let with = |p2: f32| CmdArgs {
            p: [1.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
            x: None,
            y: None,
        };
        assert!(with(21196.0).force());
        assert!(!with(21195.0).force());
        assert!(!with(0.0).force());
        assert!(!with(f32::NAN).force());
    }

    #[test]
    fn the_ack_comes_before_the_requested_message() {
        let mut s = Sim::new();
        let id = AUTOPILOT_VERSION_DATA::ID as f32;
        assert_eq!(
            s.command(
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [id, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let ack = s
            .gcs_rx
            .iter()
            .position(|m| matches!(m, MavMessage::COMMAND_ACK(_)));
        let ver = s
            .gcs_rx
            .iter()
            .position(|m| matches!(m, MavMessage::AUTOPILOT_VERSION(_)));
        assert!(ack.unwrap() < ver.unwrap(), "{:?}", s.gcs_rx);
    }

    #[test]
    fn unknown_parameters_are_not_answered_on_read() {
        let mut s = Sim::new();
        s.gcs_rx.clear();
        s.gcs(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: "NO_SUCH_PARAM".into(),
        }));
        assert!(
            !s.gcs_rx
                .iter()
                .any(|m| matches!(m, MavMessage::PARAM_VALUE(_))),
            "{:?}",
            s.gcs_rx
        );
    }

    /// Armed and holding at MIS_TAKEOFF_ALT (2.5 m) above home.
    fn airborne() -> Sim {
        let mut s = Sim::new();
        s.run(0.5);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        s
    }

    #[test]
    fn reposition_with_int32_max_keeps_the_position_and_reads_yaw_in_radians() {
        let mut s = airborne();
        let start = s.v.state().pos_ned_m;
        let amsl = (s.v.home().alt_m + 5.0) as f32;
        let yaw = std::f32::consts::FRAC_PI_2;
        assert_eq!(
            s.command_int(
                MavCmd::MAV_CMD_DO_REPOSITION,
                [-1.0, 0.0, 0.0, yaw],
                i32::MAX,
                i32::MAX,
                amsl
            ),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(10.0);
        let p = s.v.state().pos_ned_m;
        assert!(
            (p.x - start.x).hypot(p.y - start.y) < 0.3,
            "moved to {p:?} from {start:?}"
        );
        assert!((s.height() - 5.0).abs() < 0.3, "height {}", s.height());
        let heading = yaw_of(&s.v.state().att);
        assert!((heading - f64::from(yaw)).abs() < 0.05, "heading {heading}");
    }

    #[test]
    fn do_change_speed_sets_the_cruise_speed_until_the_mode_changes() {
        /// Repositions to `ned` 3 m up and returns the fastest horizontal speed in 6 s.
        fn fly_to(s: &mut Sim, ned: nalgebra::Vector3<f64>) -> f64 {
            let g = s.v.origin().from_ned(&ned);
            let r = s.command_int(
                MavCmd::MAV_CMD_DO_REPOSITION,
                [-1.0, 0.0, 0.0, f32::NAN],
                policy_wire::units::deg_to_e7(g.lat_deg),
                policy_wire::units::deg_to_e7(g.lon_deg),
                (s.v.origin().alt_m + 3.0) as f32,
            );
            assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
            let mut fastest = 0.0f64;
            for _ in 0..60 {
                s.run(0.1);
                let v = s.v.state().vel_ned_m_s;
                fastest = fastest.max(v.x.hypot(v.y));
            }
            fastest
        }
        let mut s = airborne();
        let mut p = NAN7;
        p[0] = 1.0;
        p[1] = 2.0;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_CHANGE_SPEED, p),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let slow = fly_to(&mut s, nalgebra::Vector3::new(30.0, 0.0, 0.0));
        assert!(slow < 2.2 && slow > 1.5, "{slow} m/s, not 2");
        // A new mode (Land, then Takeoff) resets it to MPC_XY_CRUISE (5 m/s).
        s.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
        s.run(1.0);
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(4.0);
        let fast = fly_to(&mut s, nalgebra::Vector3::zeros());
        assert!(fast > 3.0, "{fast} m/s after the mode changed");
    }

    #[test]
    fn flight_termination_stops_the_motors_in_flight_and_is_denied_on_the_ground() {
        let mut s = Sim::new();
        s.run(0.5);
        let mut p = NAN7;
        p[0] = 1.0;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, p),
            MavResult::MAV_RESULT_DENIED
        );
        let mut s = airborne();
        p[0] = 0.0;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, p),
            MavResult::MAV_RESULT_DENIED
        );
        assert!(s.v.armed());
        p[0] = 1.0;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, p),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(!s.v.armed());
        assert!(s.texts().iter().any(|t| t.contains("Flight termination")));
        s.run(3.0);
        assert!(s.v.landed() || s.v.crashed(), "still at {} m", s.height());
    }

    #[test]
    fn system_time_is_the_unix_base_plus_the_simulation_time() {
        let mut s = Sim::new();
        s.run(0.5);
        let ask = |s: &mut Sim| {
            let mut p = [0.0; 7];
            p[0] = SYSTEM_TIME_DATA::ID as f32;
            assert_eq!(
                s.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, p),
                MavResult::MAV_RESULT_ACCEPTED
            );
            s.gcs_rx
                .iter()
                .find_map(|m| match m {
                    MavMessage::SYSTEM_TIME(t) => Some(t.clone()),
                    _ => None,
                })
                .expect("SYSTEM_TIME")
        };
        let t = ask(&mut s);
        assert_eq!((t.time_unix_usec, t.time_boot_ms), (0, 500));
        let mut c = super::super::Config::new(
            1,
            Preset::builtin("px4_quad").unwrap(),
            World::generate(WorldKind::Open, 1),
            PX4_SITL_HOME,
        );
        c.unix_base_us = 1_781_000_000_000_000;
        s.v = super::super::Vehicle::new(c);
        s.run(2.0);
        let t = ask(&mut s);
        assert_eq!(t.time_unix_usec, 1_781_000_002_000_000);
    }

    /// A COMMAND_LONG from the autopilot (1/191) on the policy link; its result.
    fn policy_command(s: &mut Sim, command: MavCmd, p: [f32; 7]) -> MavResult {
        s.policy_rx.clear();
        s.send(
            Link::Policy,
            1,
            191,
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command,
                target_system: 1,
                target_component: 1,
                confirmation: 0,
            }),
        );
        s.policy_rx
            .iter()
            .find_map(|m| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .expect("answered")
    }

    /// Issue 16: HEARTBEAT could be switched off with SET_MESSAGE_INTERVAL (PX4 refuses message
    /// 0), and the ground station's streams could be changed from the policy link.
    #[test]
    fn the_heartbeat_stays_and_the_policy_link_cannot_change_the_gcs_streams() {
        let mut s = Sim::new();
        let off = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(
            s.command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, off),
            MavResult::MAV_RESULT_FAILED
        );
        let mut attitude_off = off;
        attitude_off[0] = ATTITUDE_DATA::ID as f32;
        assert_eq!(
            policy_command(&mut s, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, attitude_off),
            MavResult::MAV_RESULT_UNSUPPORTED
        );
        s.gcs_rx.clear();
        s.run(2.0);
        let count = |s: &Sim, f: fn(&MavMessage) -> bool| s.gcs_rx.iter().filter(|m| f(m)).count();
        assert!(count(&s, |m| matches!(m, MavMessage::HEARTBEAT(_))) >= 2);
        assert!(count(&s, |m| matches!(m, MavMessage::ATTITUDE(_))) >= 20);
    }

    /// Issue 16: SET_MESSAGE_INTERVAL(115) from the autopilot reset the policy link, so a
    /// repeated request flapped who flies.
    #[test]
    fn a_repeated_state_interval_request_keeps_the_policy_flying() {
        let mut s = Sim::policy_in_neural_control();
        let interval = s.v.control_period_us() as f32;
        let mut p = [0.0; 7];
        p[0] = HIL_STATE_QUATERNION_DATA::ID as f32;
        p[1] = interval;
        for _ in 0..20 {
            let states: Vec<MavMessage> = s.policy_rx.drain(..).collect();
            assert_eq!(
                policy_command(&mut s, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p),
                MavResult::MAV_RESULT_ACCEPTED
            );
            s.policy_rx.extend(states);
            s.run(0.01);
            s.answer_hover();
            assert!(s.v.policy_flying(), "the request flapped who flies");
        }
    }

    #[test]
    fn a_nan_sent_as_int_in_x_and_y_is_denied() {
        let mut s = airborne();
        assert_eq!(
            s.command_int(
                MavCmd::MAV_CMD_DO_REPOSITION,
                [-1.0, 0.0, 0.0, f32::NAN],
                NAN_AS_INT,
                NAN_AS_INT,
                f32::NAN
            ),
            MavResult::MAV_RESULT_DENIED
        );
    }

    fn interval_of(s: &mut Sim, id: u32) -> i32 {
        let mut p = NAN7;
        p[0] = id as f32;
        #[allow(deprecated)] // GET_MESSAGE_INTERVAL: still sent by older clients
        let cmd = MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL;
        assert_eq!(s.command(cmd, p), MavResult::MAV_RESULT_ACCEPTED);
        s.gcs_rx
            .iter()
            .find_map(|m| match m {
                MavMessage::MESSAGE_INTERVAL(x) if u32::from(x.message_id) == id => {
                    Some(x.interval_us)
                }
                _ => None,
            })
            .expect("MESSAGE_INTERVAL after the ACK")
    }

    #[test]
    fn message_intervals_are_reported_as_px4_reports_them() {
        let mut s = Sim::new();
        // ATTITUDE at PX4's normal-mode 15 Hz; not a stream: 0; switched off: -1.
        assert_eq!(interval_of(&mut s, ATTITUDE_DATA::ID), 66_666);
        assert_eq!(interval_of(&mut s, 12_345), 0);
        let mut p = NAN7;
        p[0] = ATTITUDE_DATA::ID as f32;
        p[1] = -1.0;
        s.command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p);
        assert_eq!(interval_of(&mut s, ATTITUDE_DATA::ID), -1);
        // REQUEST_MESSAGE(MESSAGE_INTERVAL, id) answers the same.
        let mut p = NAN7;
        p[0] = MESSAGE_INTERVAL_DATA::ID as f32;
        p[1] = VFR_HUD_DATA::ID as f32;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, p),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(s.gcs_rx.iter().any(|m| matches!(m,
            MavMessage::MESSAGE_INTERVAL(x) if u32::from(x.message_id) == VFR_HUD_DATA::ID
                && x.interval_us == 250_000)));
    }

    #[test]
    fn request_protocol_version_is_answered() {
        let mut s = Sim::new();
        #[allow(deprecated)] // REQUEST_PROTOCOL_VERSION: still sent by older clients
        let cmd = MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION;
        assert_eq!(s.command(cmd, NAN7), MavResult::MAV_RESULT_ACCEPTED);
        #[allow(deprecated)] // PROTOCOL_VERSION: see `telemetry::protocol_version`
        let answered = s
            .gcs_rx
            .iter()
            .any(|m| matches!(m, MavMessage::PROTOCOL_VERSION(v) if v.version == 200));
        assert!(answered);
    }

    #[test]
    fn timesync_is_stamped_and_returned_to_its_sender() {
        let mut s = Sim::new();
        s.run(1.0);
        s.gcs_rx.clear();
        s.gcs(MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 123_456_789,
            target_system: 0,
            target_component: 0,
        }));
        let reply = s.gcs_rx.iter().find_map(|m| match m {
            MavMessage::TIMESYNC(t) => Some(t.clone()),
            _ => None,
        });
        let t = reply.expect("a TIMESYNC back");
        assert_eq!(t.ts1, 123_456_789);
        assert_eq!(t.tc1, (s.v.sim_us() * 1000) as i64);
        assert_eq!((t.target_system, t.target_component), (255, 190));
        // A reply (tc1 set) is not answered again.
        s.gcs_rx.clear();
        s.gcs(MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 5, ..t }));
        assert!(
            !s.gcs_rx
                .iter()
                .any(|m| matches!(m, MavMessage::TIMESYNC(_)))
        );
    }
}
