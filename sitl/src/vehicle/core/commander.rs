//! The commander (PX4 `src/modules/commander`): arming and its pre-arm checks, the flight
//! modes and their transitions, and what a failsafe's action does to them. The failsafe's
//! decision itself is the pure `failsafe::Failsafe::update`.

use mavlink::dialects::common::*;
use mission::Geo;
use nalgebra::Vector3;

use super::navigator::Nav;
use super::{Link, Vehicle};
use crate::vehicle::failsafe::{self, Action, Failsafe, Reason};
use crate::vehicle::modes::FlightMode;
use crate::vehicle::params::Param;
use crate::vehicle::telemetry;

/// The home position (PX4 `src/modules/commander/HomePosition.cpp`): where RTL returns and
/// what the geofence's distances and the relative altitudes shown to a ground station are
/// measured from. Each vehicle's home starts at its own pad and is set again where it arms
/// (`Commander::arm`: `setHomePosition()` when COM_HOME_EN, unless a mission is in progress or
/// home was set by hand); DO_SET_HOME sets it by hand and keeps the local frame, as PX4's
/// `HomePosition::setManually` does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Home {
    pub(super) geo: Geo,
    /// Home in the local frame (NED, m, from the frame origin).
    pub(super) ned_m: Vector3<f64>,
    /// Set by DO_SET_HOME (PX4 `manual_home`): arming does not move it.
    pub(super) manual: bool,
}

impl Home {
    /// Home at `ned_m` in the frame whose origin is `origin`.
    pub(super) fn at(origin: &Geo, ned_m: Vector3<f64>) -> Home {
        // The origin itself exactly (a projection there and back may move it by an ulp).
        let geo = if ned_m == Vector3::zeros() {
            *origin
        } else {
            origin.from_ned(&ned_m)
        };
        Home {
            geo,
            ned_m,
            manual: false,
        }
    }
}

/// The commander's state.
#[derive(Debug, Clone)]
pub(super) struct Commander {
    pub(super) mode: FlightMode,
    pub(super) armed: bool,
    /// Simulation time of the latest arming.
    pub(super) armed_at_us: u64,
    /// Simulation time since which the vehicle is landed, if it is.
    pub(super) landed_since_us: Option<u64>,
    pub(super) crashed: bool,
    /// GPS failure injected (MAV_CMD_INJECT_FAILURE).
    pub(super) gps_failed: bool,
    pub(super) failsafe: Failsafe,
    /// The height above home, m, of a takeoff asked for while disarmed (Takeoff mode): the
    /// climb starts at arming, as PX4's does.
    pub(super) pending_takeoff_m: Option<f64>,
}

impl Commander {
    /// Disarmed in Hold, nothing failed.
    pub(super) fn new() -> Commander {
        Commander {
            mode: FlightMode::Hold,
            armed: false,
            armed_at_us: 0,
            landed_since_us: None,
            crashed: false,
            gps_failed: false,
            failsafe: Failsafe::default(),
            pending_takeoff_m: None,
        }
    }

    /// Pre-arm checks, as PX4's commander reports them ("Arming denied: ..."), with the
    /// battery's remaining fraction, BAT_CRIT_THR and the land detector's verdict.
    pub(super) fn prearm_failure(
        &self,
        battery_remaining: f64,
        bat_crit_thr: f64,
        landed: bool,
    ) -> Option<String> {
        if self.gps_failed {
            return Some("Arming denied: GPS fix missing (position estimate invalid)".into());
        }
        if self.crashed {
            return Some("Arming denied: vehicle crashed, reset required".into());
        }
        let rem = battery_remaining;
        if rem <= bat_crit_thr {
            return Some(format!(
                "Arming denied: battery {:.0} % below BAT_CRIT_THR",
                rem * 100.0
            ));
        }
        if !landed {
            return Some("Arming denied: not landed".into());
        }
        None
    }
}

impl Vehicle {
    /// Arms and starts the loaded mission, as a ground station's "arm, start mission" does
    /// (`sitl --auto-start`, for unattended runs and benchmarks). Returns the refusal, if any.
    pub fn arm_and_start_mission(&mut self) -> Result<(), String> {
        if self.missions.mission.is_none() {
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

    /// Pre-arm checks, as PX4's commander reports them ("Arming denied: ...").
    pub(super) fn prearm_failure(&self) -> Option<String> {
        let rem = self.battery.last().remaining;
        let crit = f64::from(self.params.f(Param::BAT_CRIT_THR));
        self.commander
            .prearm_failure(rem, crit, self.landed)
            .or_else(|| self.estimator_prearm_failure())
            .or_else(|| self.fence_prearm_failure())
    }

    pub(super) fn arm(&mut self, force: bool) -> MavResult {
        if self.commander.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && let Some(why) = self.prearm_failure() {
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &why);
            return MavResult::MAV_RESULT_DENIED;
        }
        if !force && self.offboard_arming_refused() {
            return MavResult::MAV_RESULT_DENIED;
        }
        self.commander.armed = true;
        self.commander.armed_at_us = self.sim_us;
        // PX4 sets home where it arms (Commander::arm, COM_HOME_EN default 1), unless a
        // mission is in progress or home was set by hand.
        if !self.home.manual && !self.missions.running {
            self.home = Home::at(&self.origin, self.est_state.pos_ned_m);
        }
        self.commander.landed_since_us = Some(self.sim_us);
        self.ctrl.reset();
        self.commander.failsafe = Failsafe::default();
        self.nav = Nav::Idle;
        // Armed in Takeoff mode (QGroundControl's Takeoff slider: NAV_TAKEOFF, then arm), the
        // vehicle climbs to the height asked for, as PX4's navigator does in AUTO_TAKEOFF.
        let takeoff_m = (self.commander.mode == FlightMode::Takeoff).then(|| {
            self.commander
                .pending_takeoff_m
                .take()
                .unwrap_or_else(|| f64::from(self.params.f(Param::MIS_TAKEOFF_ALT)))
        });
        if takeoff_m.is_none()
            && self.commander.mode != FlightMode::Mission
            && self.commander.mode != FlightMode::Offboard
            && !self.commander.mode.policy_flies()
        {
            self.commander.mode = FlightMode::Hold;
        }
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Armed by external command");
        if self.commander.mode == FlightMode::Mission {
            self.start_mission();
        }
        if let Some(h) = takeoff_m {
            self.takeoff_to(h);
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn disarm(&mut self, force: bool, why: &str) -> MavResult {
        if !self.commander.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.landed {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Disarming denied: not landed",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        self.commander.armed = false;
        self.policy_flying = false;
        self.missions.running = false;
        self.nav = Nav::Idle;
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, why);
        self.mode_after_disarm();
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// After a disarm, PX4 returns to the last mode one may arm in
    /// (`UserModeIntention::onDisarm`): a vehicle that landed in Return, Land, Takeoff or at
    /// the end of a mission is in Hold again (what PX4 SIH showed after a QGC mission's RTL,
    /// `scripts/px4_compare.sh`).
    fn mode_after_disarm(&mut self) {
        if matches!(
            self.commander.mode,
            FlightMode::Rtl | FlightMode::Land | FlightMode::Takeoff | FlightMode::Mission
        ) {
            self.set_mode(FlightMode::Hold);
        }
    }

    /// PX4 moves home to where a landed, disarmed vehicle now stands once it has moved from it
    /// (`HomePosition::update` with `hasMovedFromCurrentHomeLocation`: more than
    /// kMinHomePositionChangeEPH = 1 m horizontally or kMinHomePositionChangeEPV = 1.5 m
    /// vertically, `HomePosition.hpp`), unless home was set by hand or a mission is in progress.
    pub(super) fn update_home_while_landed(&mut self) {
        if self.commander.armed || !self.landed || self.home.manual || self.missions.running {
            return;
        }
        let d = self.est_state.pos_ned_m - self.home.ned_m;
        if d.xy().norm() > 1.0 || d.z.abs() > 1.5 {
            self.home = Home::at(&self.origin, self.est_state.pos_ned_m);
            self.send_home(Link::Gcs);
        }
    }

    /// A mode asked for by the operator (or the autopilot); PX4's rules for OFFBOARD
    /// (`offboard_control`), the policy's mode needs a steady policy stream.
    pub(super) fn request_mode(&mut self, mode: FlightMode) -> MavResult {
        if mode == FlightMode::Offboard
            && let Some(refused) = self.offboard_mode_refusal()
        {
            return refused;
        }
        if mode.policy_flies() && !self.policy_steady() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!(
                    "Switching to {} denied: no steady policy command stream",
                    mode.name()
                ),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if mode == FlightMode::Mission && self.missions.mission.is_none() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mission mode denied: no mission",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if mode == FlightMode::Takeoff {
            self.takeoff_or_wait(f64::from(self.params.f(Param::MIS_TAKEOFF_ALT)));
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        self.set_mode(mode);
        match mode {
            FlightMode::Mission if self.commander.armed => self.start_mission(),
            FlightMode::Land => self.begin_land(),
            FlightMode::Rtl => self.begin_rtl(),
            FlightMode::Hold | FlightMode::Position => self.begin_hold(),
            FlightMode::Orbit => self.begin_orbit_here(),
            _ => {}
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn policy_steady(&self) -> bool {
        let loss = self.hot.of_loss_t_us.max(50_000);
        self.policy.steady(self.sim_us, loss)
    }

    /// Takeoff to `height_m` above home: at once when armed; disarmed, Takeoff mode with the
    /// climb waiting for the arming. PX4 the same: `Commander.cpp` answers VEHICLE_CMD_NAV_TAKEOFF
    /// by a change to AUTO_TAKEOFF whatever the arming state, and the navigator's takeoff flies
    /// once armed.
    pub(super) fn takeoff_or_wait(&mut self, height_m: f64) {
        if self.commander.armed {
            self.takeoff_to(height_m);
        } else {
            self.set_mode(FlightMode::Takeoff);
            self.commander.pending_takeoff_m = Some(height_m);
        }
    }

    pub(super) fn set_mode(&mut self, mode: FlightMode) {
        if mode != FlightMode::Takeoff {
            self.commander.pending_takeoff_m = None;
        }
        if mode != self.commander.mode {
            self.commander.mode = mode;
            // PX4's navigator resets the cruise speed as each auto mode activates
            // (`reset_cruising_speed()` in land, loiter, mission_base, rtl_direct, takeoff).
            self.nav_speed_m_s = None;
            if !mode.policy_flies() && mode != FlightMode::Mission {
                self.missions.running = false;
            }
            self.statustext(
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("Mode: {}", mode.name()),
            );
            let cm = telemetry::current_mode(mode);
            self.send(Link::Gcs, cm);
        }
    }

    pub(super) fn apply_failsafe(&mut self, reason: Reason, action: Action) {
        let sev = match action {
            Action::Warn => MavSeverity::MAV_SEVERITY_WARNING,
            _ => MavSeverity::MAV_SEVERITY_CRITICAL,
        };
        if reason == Reason::Geofence {
            self.geofence_acted(action);
        }
        self.statustext(sev, reason.text());
        if matches!(
            reason,
            Reason::PolicyLinkLost | Reason::PolicyCommandsFaulty | Reason::PolicyReleased
        ) {
            self.policy_dropped = false;
            self.policy_flying = false;
            self.policy.reset_runs();
            self.ctrl.reset();
        }
        self.apply_action(action);
    }

    /// What a failsafe's action (or a command that asks for one) does to mode and motors.
    pub(super) fn apply_action(&mut self, action: Action) {
        match action {
            Action::Warn => {}
            Action::Hold | Action::Position => {
                let m = if action == Action::Hold {
                    FlightMode::Hold
                } else {
                    FlightMode::Position
                };
                self.missions.running = false;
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
                self.commander.armed = false;
                self.policy_flying = false;
                self.missions.running = false;
                self.nav = Nav::Idle;
            }
        }
    }

    /// Auto-disarm: COM_DISARM_LAND after landing, COM_DISARM_PRFLT if never taken off.
    pub(super) fn auto_disarm(&mut self) {
        if self.commander.armed && self.landed {
            let flew = self.commander.armed_at_us < self.commander.landed_since_us.unwrap_or(0);
            let wait = if flew || matches!(self.nav, Nav::Descend { .. }) {
                self.params.f(Param::COM_DISARM_LAND)
            } else {
                self.params.f(Param::COM_DISARM_PRFLT)
            };
            let since = self.commander.landed_since_us.unwrap_or(self.sim_us);
            let in_descent = matches!(self.nav, Nav::Descend { .. } | Nav::Idle);
            if wait > 0.0
                && in_descent
                && (self.sim_us - since) as f64 * 1e-6 > f64::from(wait)
                && !self.policy_flying
            {
                self.disarm(true, "Disarmed by auto disarm on land");
            }
        }
    }

    /// The failsafe's decision on this slow step (the pure `Failsafe::update`), applied.
    pub(super) fn run_failsafes(&mut self) {
        // The geofence's test point (the position, or ahead of it with GF_PREDICT).
        let (p, outside_fence) = self.fence_check();
        let inputs = failsafe::Inputs {
            armed: self.commander.armed,
            in_air: !self.landed,
            gcs_silence_s: self
                .gcs_heard_wall_us
                .map(|t| self.wall_us.saturating_sub(t) as f64 * 1e-6),
            // A mission's policy lost on the fast step (`update_who_flies`) still counts:
            // the failsafe acts on it with COM_OBL_RC_ACT, as the README says.
            policy_in_control: self.policy_flying
                || self.policy_dropped
                || (self.commander.armed && self.commander.mode.policy_flies()),
            policy_silence_s: self.policy.silence_s(self.sim_us),
            policy_fault_run: self.policy.fault_run,
            policy_released: self.policy.released,
            battery_remaining: self.battery.last().remaining,
            dist_home_hor_m: (p.x - self.home.ned_m.x).hypot(p.y - self.home.ned_m.y),
            height_above_home_m: self.home.ned_m.z - p.z,
            outside_fence,
            in_geofence_action_mode: self.in_geofence_action_mode(),
            crashed: self.commander.crashed,
        };
        let fp = self.hot.failsafe;
        for (reason, action) in self.commander.failsafe.update(&inputs, &fp) {
            self.apply_failsafe(reason, action);
        }
    }

    pub(super) fn on_crash(&mut self, why: &str) {
        self.commander.crashed = true;
        self.stats.crashes += 1;
        self.statustext(MavSeverity::MAV_SEVERITY_EMERGENCY, why);
        self.commander.armed = false;
        self.policy_flying = false;
        self.missions.running = false;
        self.nav = Nav::Idle;
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;
    use mavlink::MessageData;

    #[test]
    fn arming_is_refused_with_the_reason_when_a_check_fails() {
        let mut s = Sim::new();
        // Enable failure injection, fail the GPS (PX4's `failure gps off`).
        s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: crate::vehicle::params::int_to_wire(1),
            target_system: 1,
            target_component: 1,
            param_id: "SYS_FAILURE_EN".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        }));
        let r = s.command(
            MavCmd::MAV_CMD_INJECT_FAILURE,
            [3.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        let r = s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
        assert!(
            s.texts().iter().any(|t| t.contains("Arming denied")),
            "{:?}",
            s.texts()
        );
        assert!(!s.v.armed());
    }

    #[test]
    fn neural_control_needs_a_steady_policy_stream_and_falls_back_when_it_stops() {
        let mut s = Sim::new();
        s.run(0.2);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        // No stream: refused.
        let r = s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_NEURAL_CONTROL);
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
        // A policy that answers every state with the hover command.
        s.send(Link::Policy, 1, 191, heartbeat_gcs());
        s.run_answering(0.5);
        let r = s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_NEURAL_CONTROL);
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        s.run_answering(0.2);
        assert!(s.v.policy_flying());
        // Stream stops: after COM_OF_LOSS_T (1 s) the own controller flies again.
        s.run(1.5);
        assert!(!s.v.policy_flying());
        assert_ne!(s.v.mode(), FlightMode::NeuralControl);
        assert!(s.v.armed() && !s.v.crashed());
        // Out-of-range commands are rejected and counted.
        let before = s.v.stats().policy_rejected;
        let mut controls = [0.0f32; 16];
        controls[0] = 7.0;
        s.send(
            Link::Policy,
            1,
            191,
            MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                time_usec: s.v.sim_us(),
                controls,
                mode: MavModeFlag::empty(),
                flags: HilActuatorControlsFlags::empty(),
            }),
        );
        assert_eq!(s.v.stats().policy_rejected, before + 1);
    }

    #[test]
    fn prearm_checks_report_the_first_failure_in_px4_order() {
        let mut c = Commander::new();
        assert_eq!(c.prearm_failure(1.0, 0.07, true), None);
        let not_landed = c.prearm_failure(1.0, 0.07, false).unwrap();
        assert!(not_landed.contains("not landed"), "{not_landed}");
        let low = c.prearm_failure(0.05, 0.07, false).unwrap();
        assert!(low.contains("battery 5 % below BAT_CRIT_THR"), "{low}");
        // At the threshold is refused too (PX4: remaining <= critical).
        assert!(c.prearm_failure(0.07, 0.07, true).is_some());
        c.crashed = true;
        assert!(
            c.prearm_failure(0.05, 0.07, false)
                .unwrap()
                .contains("crashed")
        );
        c.gps_failed = true;
        assert!(c.prearm_failure(0.05, 0.07, false).unwrap().contains("GPS"));
    }

    #[test]
    fn disarming_in_the_air_is_refused_unless_forced() {
        let mut s = Sim::new();
        s.run(0.5);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), FlightMode::Takeoff);
        s.run(5.0);
        assert!(!s.v.landed());
        let disarm = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm),
            MavResult::MAV_RESULT_DENIED
        );
        assert!(
            s.texts()
                .iter()
                .any(|t| t.contains("Disarming denied: not landed"))
        );
        assert!(s.v.armed());
        let force = [0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, force),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(!s.v.armed());
    }

    #[test]
    #[allow(deprecated)] // SET_MODE, as ground stations still send it
    fn mission_mode_without_a_mission_is_denied_and_the_mode_kept() {
        let mut s = Sim::new();
        let mission = FlightMode::Mission.custom_mode();
        s.gcs(MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode: mission,
            target_system: 1,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        }));
        assert_eq!(s.v.mode(), FlightMode::Hold);
        assert!(s.texts().iter().any(|t| t.contains("Mission mode denied")));
    }

    #[test]
    fn takeoff_while_disarmed_waits_in_takeoff_mode_and_climbs_at_arming() {
        // QGroundControl's Takeoff slider: NAV_TAKEOFF (param7 = the height AMSL) while
        // disarmed, then the arming once it is accepted.
        let mut s = Sim::new();
        s.run(0.5);
        let mut p = NAN7;
        p[6] = (s.v.home().alt_m + 6.0) as f32;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, p),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), FlightMode::Takeoff);
        assert!(!s.v.armed());
        s.run(2.0);
        assert!(s.v.landed(), "left the ground disarmed");
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), FlightMode::Takeoff);
        s.run(12.0);
        let h = s.height();
        assert!((h - 6.0).abs() < 0.3, "height {h}");
        assert_eq!(s.v.mode(), FlightMode::Hold);
    }

    #[test]
    fn another_mode_before_arming_cancels_the_waiting_takeoff() {
        let mut s = Sim::new();
        s.run(0.5);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), FlightMode::Takeoff);
        assert_eq!(
            s.v.request_mode(FlightMode::Hold),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.run(3.0);
        assert!(s.v.landed(), "took off in Hold");
        assert_eq!(s.v.mode(), FlightMode::Hold);
    }

    fn last_sys_status(s: &Sim) -> SYS_STATUS_DATA {
        s.gcs_rx
            .iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::SYS_STATUS(x) => Some(x.clone()),
                _ => None,
            })
            .expect("SYS_STATUS streams at 1 Hz")
    }

    #[test]
    fn sys_status_shows_the_geofence_and_no_breach_without_one() {
        use MavSysStatusSensor as S;
        let mut s = Sim::new();
        s.run(2.0);
        let st = last_sys_status(&s);
        // No fence set: not present, and healthy (a clear bit reads as a breach).
        assert!(
            !st.onboard_control_sensors_present
                .contains(S::MAV_SYS_STATUS_GEOFENCE)
        );
        assert!(
            st.onboard_control_sensors_health
                .contains(S::MAV_SYS_STATUS_GEOFENCE)
        );
        s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 50.0,
            target_system: 1,
            target_component: 1,
            param_id: "GF_MAX_HOR_DIST".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        s.run(2.0);
        let st = last_sys_status(&s);
        assert!(
            st.onboard_control_sensors_present
                .contains(S::MAV_SYS_STATUS_GEOFENCE)
        );
        assert!(
            st.onboard_control_sensors_enabled
                .contains(S::MAV_SYS_STATUS_GEOFENCE)
        );
        assert!(
            st.onboard_control_sensors_health
                .contains(S::MAV_SYS_STATUS_GEOFENCE)
        );
    }

    #[test]
    fn a_fall_after_a_kill_is_a_crash() {
        let mut s = Sim::new();
        s.run(0.5);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        assert!(s.height() > 2.0);
        // MAVProxy's `disarm force` / QGC's kill: disarm in the air with the magic number.
        let kill = [0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, kill),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(!s.v.armed());
        s.run(3.0);
        assert_eq!(s.v.stats().crashes, 1);
        assert!(
            s.texts().iter().any(|t| t.contains("hard impact")),
            "{:?}",
            s.texts()
        );
    }

    #[test]
    fn standing_disarmed_on_the_ground_is_no_crash() {
        let mut s = Sim::new();
        s.run(5.0);
        assert_eq!(s.v.stats().crashes, 0);
    }

    /// The last HOME_POSITION the ground station was sent.
    fn last_home(s: &Sim) -> HOME_POSITION_DATA {
        s.gcs_rx
            .iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::HOME_POSITION(h) => Some(h.clone()),
                _ => None,
            })
            .expect("HOME_POSITION sent")
    }

    /// Vehicle `sysid` on the pad at `pad` (m NED from the frame origin), ideal sensors.
    fn on_pad(sysid: u8, pad: Vector3<f64>) -> Sim {
        Sim::with(|c| {
            c.sysid = sysid;
            c.seed = u64::from(sysid);
            c.start_ned_m = pad;
        })
    }

    /// DO_REPOSITION to `ned` (m from the frame origin) at `height` m above the origin.
    fn reposition(s: &mut Sim, ned: Vector3<f64>, height: f64) {
        let g = s.v.origin().from_ned(&ned);
        let r = s.command_int(
            MavCmd::MAV_CMD_DO_REPOSITION,
            [-1.0, 0.0, 0.0, f32::NAN],
            policy_wire::units::deg_to_e7(g.lat_deg),
            policy_wire::units::deg_to_e7(g.lon_deg),
            (s.v.origin().alt_m + height) as f32,
        );
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    }

    /// Runs until landed (RTL first climbs to RTL_RETURN_ALT, 60 m, and descends at 0.7 m/s),
    /// at most `limit_s`.
    fn land_within(s: &mut Sim, limit_s: f64) {
        let mut t = 0.0;
        while !(s.v.landed() && t > 1.0) && t < limit_s {
            s.run(1.0);
            t += 1.0;
        }
    }

    #[test]
    fn each_vehicle_returns_to_its_own_pad() {
        // Vehicle 2 of a fleet stands 3 m east of the frame origin (vehicle 1's pad); the
        // harness talks to system 1.
        let pad = Vector3::new(0.0, 3.0, 0.0);
        let mut s = on_pad(1, pad);
        s.run(0.5);
        s.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, {
            let mut p = [0.0; 7];
            p[0] = HOME_POSITION_DATA::ID as f32;
            p
        });
        let h = last_home(&s);
        assert_eq!((h.x, h.y, h.z), (0.0, 3.0, 0.0));
        let pad_geo = s.v.origin().from_ned(&pad);
        assert_eq!(h.longitude, policy_wire::units::deg_to_e7(pad_geo.lon_deg));
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        reposition(&mut s, Vector3::new(12.0, -6.0, 0.0), 4.0);
        s.run(12.0);
        assert!((s.v.state().pos_ned_m.x - 12.0).abs() < 0.5);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        land_within(&mut s, 300.0);
        let p = s.v.state().pos_ned_m;
        assert!(s.v.landed(), "not landed at {p:?}");
        assert!((p - pad).xy().norm() < 0.5, "landed at {p:?}, pad {pad:?}");
    }

    #[test]
    fn home_is_set_again_where_the_vehicle_lands_and_arms() {
        let mut s = on_pad(1, Vector3::zeros());
        s.run(0.5);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        reposition(&mut s, Vector3::new(-8.0, 5.0, 0.0), 3.0);
        s.run(10.0);
        s.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
        let mut t = 0.0;
        while s.v.armed() && t < 30.0 {
            s.run(1.0);
            t += 1.0;
        }
        assert!(!s.v.armed(), "still armed after landing");
        let spot = s.v.state().pos_ned_m;
        assert!(
            (spot - Vector3::new(-8.0, 5.0, 0.0)).norm() < 0.5,
            "{spot:?}"
        );
        // Landed and disarmed more than 1 m from home: home moves there (PX4's
        // `HomePosition::update`), and arming there keeps it there; the mode is Hold again.
        // Home is where the estimate says the vehicle stands, as PX4 sets it.
        s.run(0.5);
        // (set when it moved there; the estimate settles by centimetres since).
        let est = s.v.estimate().pos_ned_m;
        let home = s.v.origin().to_ned(&s.v.home());
        assert!((home - est).norm() < 0.1, "home {home:?}, estimate {est:?}");
        assert!((est - spot).norm() < 0.3, "{est:?} vs {spot:?}");
        assert_eq!(s.v.mode(), FlightMode::Hold);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        let est = s.v.estimate().pos_ned_m;
        assert_eq!(s.v.home(), s.v.origin().from_ned(&est));
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        reposition(&mut s, Vector3::new(0.0, 0.0, 0.0), 3.0);
        s.run(10.0);
        s.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]);
        land_within(&mut s, 300.0);
        let p = s.v.state().pos_ned_m;
        assert!(
            s.v.landed(),
            "at {p:?} in {:?}: {:?}",
            s.v.mode(),
            s.texts()
        );
        assert!(
            (p - spot).xy().norm() < 0.5,
            "landed at {p:?}, home {spot:?}"
        );
    }

    #[test]
    fn a_home_set_by_hand_keeps_the_frame_and_outlives_arming() {
        let mut s = on_pad(1, Vector3::zeros());
        s.run(0.5);
        let target = s.v.origin().from_ned(&Vector3::new(20.0, 0.0, 0.0));
        let mut p = [0.0f32; 7];
        p[4] = target.lat_deg as f32;
        p[5] = target.lon_deg as f32;
        p[6] = target.alt_m as f32;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_HOME, p),
            MavResult::MAV_RESULT_ACCEPTED
        );
        // The vehicle did not move in its frame; only home did.
        assert_eq!(s.v.state().pos_ned_m, Vector3::zeros());
        let h = last_home(&s);
        assert!(
            (f64::from(h.x) - 20.0).abs() < 0.5 && h.y.abs() < 0.5,
            "{h:?}"
        );
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        assert!((s.v.home().lat_deg - target.lat_deg).abs() < 1e-6);
        // The pole, an absurd altitude and NaN are no homes.
        for (lat, alt) in [
            (90.0, target.alt_m),
            (target.lat_deg, 3.4e38),
            (f64::NAN, 0.0),
        ] {
            p[4] = lat as f32;
            p[6] = alt as f32;
            assert_eq!(
                s.command(MavCmd::MAV_CMD_DO_SET_HOME, p),
                MavResult::MAV_RESULT_DENIED,
                "lat {lat} alt {alt}"
            );
        }
        assert!((s.v.home().lat_deg - target.lat_deg).abs() < 1e-6);
    }
}
