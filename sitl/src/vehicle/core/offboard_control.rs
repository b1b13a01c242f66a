//! OFFBOARD in the vehicle: the ground station's setpoints taken in, flown through the own
//! cascaded controller, the mode's entry and arming conditions and its loss failsafe, as PX4's
//! commander and multicopter controllers do (the setpoints' reading is `vehicle::offboard`'s).
//!
//! PX4: OFFBOARD needs the offboard signal, a setpoint within COM_OF_LOSS_T
//! (`src/modules/commander/HealthAndArmingChecks/checks/offboardCheck.cpp`). Armed, a switch to
//! it without the signal is refused (`UserModeIntention.cpp` asks `canRun`; `Commander.cpp`
//! `printRejectMode`: "Switching to Offboard is currently not available", and the command is
//! TEMPORARILY_REJECTED); disarmed any mode may be selected, and arming in OFFBOARD without the
//! signal is refused (`modeCheck.cpp`: "No offboard signal"). Losing the signal in OFFBOARD
//! triggers COM_OBL_RC_ACT (`failsafe.cpp`, `checkModeFallback`), told as "Failsafe activated"
//! (`framework.cpp`, `notifyUser`). The policy never flies in OFFBOARD: it has its own mode.

use mavlink::dialects::common::*;
use nalgebra::Vector3;

use super::Vehicle;
use crate::vehicle::controller::{AccelFeedforward, Output, Setpoint, yaw_of};
use crate::vehicle::failsafe::Action;
use crate::vehicle::modes::FlightMode;
use crate::vehicle::offboard::{self, Context, Target, loss_action, wrap_pi};
use crate::vehicle::params::Param;

impl Vehicle {
    /// A setpoint message from the ground station: taken, or refused with a STATUSTEXT.
    /// Returns whether `msg` was one (so that nothing else reads it).
    pub(super) fn handle_offboard_setpoint(&mut self, wall_us: u64, msg: &MavMessage) -> bool {
        let ctx = Context {
            yaw_rad: yaw_of(&self.est_state.att),
            // The local frame's origin (our flat ground is at home's altitude too).
            home: self.origin,
        };
        let (res, sys, comp) = match msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => (
                offboard::from_local_ned(m, &ctx),
                m.target_system,
                m.target_component,
            ),
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => (
                offboard::from_global_int(m, &ctx),
                m.target_system,
                m.target_component,
            ),
            MavMessage::SET_ATTITUDE_TARGET(m) => (
                offboard::from_attitude_target(m),
                m.target_system,
                m.target_component,
            ),
            _ => return false,
        };
        if !self.for_us(sys, comp) {
            return true;
        }
        match res {
            Ok(t) => self.offboard.accept(wall_us, t),
            Err(why) => {
                if let Some(text) = self.offboard.refuse(wall_us, &why) {
                    self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &text);
                }
            }
        }
        true
    }

    /// Whether the offboard signal is present now.
    pub(super) fn offboard_signal(&self) -> bool {
        self.offboard.signal(self.wall_us, self.hot.of_loss_t_us)
    }

    /// A switch to OFFBOARD: refused armed without the signal (PX4's words and result), else
    /// `None` and the mode starts from the current heading (and, for attitude setpoints without a
    /// thrust, from hover).
    pub(super) fn offboard_mode_refusal(&mut self) -> Option<MavResult> {
        if self.commander.armed && !self.offboard_signal() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Switching to Offboard is currently not available",
            );
            return Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        }
        if self.commander.mode != FlightMode::Offboard {
            self.offboard.yaw_sp_rad = None;
            self.offboard.thrust = None;
        }
        None
    }

    /// Arming in OFFBOARD needs the signal; the refusal, told, if it is missing.
    pub(super) fn offboard_arming_refused(&mut self) -> bool {
        if self.commander.mode == FlightMode::Offboard && !self.offboard_signal() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: No offboard signal",
            );
            return true;
        }
        false
    }

    /// The own controller's output for the latest setpoint, one control step of `dt_s`.
    pub(super) fn offboard_output(&mut self, dt_s: f64) -> Output {
        let g = self.gains;
        let yaw_now = yaw_of(&self.est_state.att);
        let held_yaw = self.offboard.yaw_sp_rad.unwrap_or(yaw_now);
        match self.offboard.target {
            None => {
                // Armed in OFFBOARD with no setpoint yet: hold here.
                self.offboard.yaw_sp_rad = Some(held_yaw);
                let sp = Setpoint::hold(self.est_state.pos_ned_m, held_yaw, &g);
                self.ctrl.update(&self.est_state, &sp, &g, dt_s)
            }
            Some(Target::Trajectory {
                pos_m,
                vel_m_s,
                acc_m_s2,
                yaw_rad,
                yaw_rate_rad_s,
            }) => {
                // A yaw; else the held yaw turned at the yaw rate (within MC_YAWRATE_MAX);
                // else the held yaw.
                let yaw = match (yaw_rad, yaw_rate_rad_s) {
                    (Some(y), _) => y,
                    (None, Some(r)) => {
                        let r = r.clamp(-g.rate_max_rad_s.z, g.rate_max_rad_s.z);
                        wrap_pi(held_yaw + r * dt_s)
                    }
                    (None, None) => held_yaw,
                };
                self.offboard.yaw_sp_rad = Some(yaw);
                let v = |i: usize| vel_m_s[i].unwrap_or(0.0);
                let sp = Setpoint {
                    xy_m: pos_m[0].zip(pos_m[1]).map(|(n, e)| [n, e]),
                    z_m: pos_m[2],
                    vel_m_s: Vector3::new(v(0), v(1), v(2)),
                    yaw_rad: yaw,
                    speed_xy_m_s: g.xy_vel_max,
                    speed_up_m_s: g.z_vel_max_up,
                    speed_down_m_s: g.z_vel_max_dn,
                };
                if acc_m_s2.iter().all(Option::is_none) {
                    return self.ctrl.update(&self.est_state, &sp, &g, dt_s);
                }
                let a = |i: usize| acc_m_s2[i].unwrap_or(0.0);
                let ff = AccelFeedforward {
                    acc_m_s2: Vector3::new(a(0), a(1), a(2)),
                    vel_controlled: [0, 1, 2].map(|i| pos_m[i].is_some() || vel_m_s[i].is_some()),
                };
                self.ctrl
                    .update_feedforward(&self.est_state, &sp, &ff, &g, dt_s)
            }
            Some(Target::Attitude { q, thrust }) => {
                let t = self.offboard_thrust(thrust);
                self.offboard.yaw_sp_rad = Some(yaw_now);
                self.ctrl.update_attitude(&self.est_state, &q, t, &g, dt_s)
            }
            Some(Target::Rates {
                rates_rad_s,
                thrust,
            }) => {
                let t = self.offboard_thrust(thrust);
                self.offboard.yaw_sp_rad = Some(yaw_now);
                let r = rates_rad_s.map(|x| x.unwrap_or(0.0));
                self.ctrl.update_rates(
                    &self.est_state,
                    &Vector3::new(r[0], r[1], r[2]),
                    t,
                    &g,
                    dt_s,
                )
            }
        }
    }

    /// The thrust of an attitude or rate setpoint: its own, else the last one, else hover.
    fn offboard_thrust(&mut self, thrust: Option<f64>) -> f64 {
        let t = thrust
            .or(self.offboard.thrust)
            .unwrap_or(self.gains.thr_hover);
        self.offboard.thrust = Some(t);
        t
    }

    /// The offboard loss failsafe (50 Hz): armed in OFFBOARD without the signal, COM_OBL_RC_ACT.
    pub(super) fn check_offboard_loss(&mut self) {
        if !self.commander.armed
            || self.commander.mode != FlightMode::Offboard
            || self.offboard_signal()
        {
            return;
        }
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Failsafe activated");
        match loss_action(self.params.i(Param::COM_OBL_RC_ACT)) {
            Action::Rtl => {
                self.set_mode(FlightMode::Rtl);
                self.begin_rtl();
            }
            Action::Land => {
                self.set_mode(FlightMode::Land);
                self.begin_land();
            }
            Action::Hold => {
                self.set_mode(FlightMode::Hold);
                self.begin_hold();
            }
            Action::Terminate => {
                self.disarm(true, "Flight termination active");
            }
            Action::Disarm => {
                self.disarm(true, "Disarmed by offboard loss failsafe");
            }
            Action::Position | Action::Warn => {
                self.set_mode(FlightMode::Position);
                self.begin_hold();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::Link;
    use super::super::test_sim::*;
    use super::*;
    use crate::vehicle::params::int_to_wire;

    const VEL_ONLY: u16 = 0b1001_1100_0111; // x/y/z, accelerations and yaw rate ignored
    const POS_ONLY: u16 = 0b1001_1111_1000; // velocities, accelerations and yaw rate ignored

    fn local(mask: u16, p: [f32; 3], v: [f32; 3], yaw: f32) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: p[0],
            y: p[1],
            z: p[2],
            vx: v[0],
            vy: v[1],
            vz: v[2],
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw,
            yaw_rate: 0.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(mask),
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        })
    }

    const SET_OFFBOARD: [f32; 7] = [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0];

    /// Runs `s` seconds streaming `msg` at 20 Hz (MAVSDK's rate).
    fn stream(s: &mut Sim, msg: &MavMessage, secs: f64) {
        for _ in 0..(secs * 20.0) as usize {
            s.gcs(msg.clone());
            s.run(0.05);
        }
    }

    fn set_param_int(s: &mut Sim, name: &str, v: i32) {
        s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: int_to_wire(v),
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        }));
    }

    /// Armed and hovering at 2.5 m in Hold.
    fn airborne() -> Sim {
        let mut s = Sim::new();
        s.run(0.5);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(7.0);
        assert!(s.height() > 2.0);
        s
    }

    #[test]
    fn armed_the_switch_needs_the_stream_and_then_flies_position_setpoints() {
        let mut s = airborne();
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert!(
            s.texts()
                .contains(&"Switching to Offboard is currently not available".to_string())
        );
        assert_eq!(s.v.mode(), FlightMode::Hold);
        let sp = local(POS_ONLY, [4.0, -3.0, -5.0], [0.0; 3], 1.0);
        stream(&mut s, &sp, 0.5);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), FlightMode::Offboard);
        stream(&mut s, &sp, 10.0);
        let p = s.v.state().pos_ned_m;
        assert!((p - Vector3::new(4.0, -3.0, -5.0)).norm() < 0.3, "{p:?}");
        let yaw = yaw_of(&s.v.state().att);
        assert!((yaw - 1.0).abs() < 0.05, "yaw {yaw}");
        assert!(!s.v.policy_flying());
    }

    #[test]
    fn velocity_setpoints_are_flown_and_the_loss_triggers_com_obl_rc_act() {
        let mut s = airborne();
        // Return (3) on offboard loss.
        set_param_int(&mut s, "COM_OBL_RC_ACT", 3);
        let sp = local(VEL_ONLY, [0.0; 3], [1.0, 0.0, 0.0], 0.0);
        stream(&mut s, &sp, 0.2);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD),
            MavResult::MAV_RESULT_ACCEPTED
        );
        stream(&mut s, &sp, 4.0);
        let v = s.v.state().vel_ned_m_s;
        assert!(
            (v.x - 1.0).abs() < 0.15 && v.y.abs() < 0.15 && v.z.abs() < 0.15,
            "{v:?}"
        );
        // The stream stops: within COM_OF_LOSS_T (1 s) and a failsafe tick, Return.
        s.gcs_rx.clear();
        s.run(0.9);
        assert_eq!(s.v.mode(), FlightMode::Offboard);
        s.run(0.3);
        assert_eq!(s.v.mode(), FlightMode::Rtl);
        assert!(
            s.texts().contains(&"Failsafe activated".to_string()),
            "{:?}",
            s.texts()
        );
        assert!(s.v.armed() && !s.v.crashed());
    }

    #[test]
    fn the_default_loss_action_is_position_and_disarm_disarms() {
        let mut s = airborne();
        let sp = local(POS_ONLY, [0.0, 0.0, -2.5], [0.0; 3], 0.0);
        stream(&mut s, &sp, 0.2);
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD);
        stream(&mut s, &sp, 1.0);
        s.run(1.5);
        assert_eq!(s.v.mode(), FlightMode::Position);
        assert!(s.v.armed());
        // COM_OBL_RC_ACT 7: disarm.
        set_param_int(&mut s, "COM_OBL_RC_ACT", 7);
        stream(&mut s, &sp, 0.2);
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD);
        stream(&mut s, &sp, 0.5);
        s.run(1.5);
        assert!(!s.v.armed());
    }

    #[test]
    fn acceleration_alone_is_flown_and_a_yaw_rate_turns_the_heading() {
        let mut s = airborne();
        // MAVSDK's set_acceleration_ned: positions, velocities, yaw and yaw rate ignored.
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(mut m) =
            local(0b1100_0011_1111, [0.0; 3], [0.0; 3], 0.0)
        else {
            unreachable!()
        };
        (m.afx, m.afy, m.afz) = (0.5, 0.0, 0.0);
        let acc = MavMessage::SET_POSITION_TARGET_LOCAL_NED(m);
        stream(&mut s, &acc, 0.2);
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD);
        let v0 = s.v.state().vel_ned_m_s.x;
        let h0 = s.height();
        stream(&mut s, &acc, 2.0);
        // 0.5 m/s^2 north for 2 s; no vertical acceleration asked for: the height is kept.
        let dv = s.v.state().vel_ned_m_s.x - v0;
        assert!((dv - 1.0).abs() < 0.3, "gained {dv} m/s");
        assert!(
            (s.height() - h0).abs() < 0.5,
            "height {} from {h0}",
            s.height()
        );
        // Hold a position and turn at 0.5 rad/s (yaw ignored, yaw rate set).
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(mut m) =
            local(0b0101_1111_1000, [0.0, 0.0, -3.0], [0.0; 3], 0.0)
        else {
            unreachable!()
        };
        m.yaw_rate = 0.5;
        let turn = MavMessage::SET_POSITION_TARGET_LOCAL_NED(m);
        stream(&mut s, &turn, 4.0);
        let yaw0 = yaw_of(&s.v.state().att);
        stream(&mut s, &turn, 1.0);
        let turned = wrap_pi(yaw_of(&s.v.state().att) - yaw0);
        assert!((turned - 0.5).abs() < 0.1, "turned {turned} rad in 1 s");
    }

    #[test]
    fn disarmed_the_mode_is_taken_but_arming_needs_the_stream() {
        let mut s = Sim::new();
        s.run(0.5);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_DENIED
        );
        assert!(
            s.texts()
                .contains(&"Arming denied: No offboard signal".to_string())
        );
        // With the stream: arms in OFFBOARD and takes off to the setpoint.
        let sp = local(POS_ONLY, [0.0, 0.0, -3.0], [0.0; 3], 0.0);
        stream(&mut s, &sp, 0.3);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), FlightMode::Offboard);
        stream(&mut s, &sp, 6.0);
        assert!((s.height() - 3.0).abs() < 0.3, "height {}", s.height());
    }

    #[test]
    fn attitude_and_rate_setpoints_go_through_the_inner_loops() {
        let mut s = airborne();
        let hover = s.v.params().f(Param::MPC_THR_HOVER);
        let att = |roll: f32| {
            let q = nalgebra::UnitQuaternion::from_euler_angles(f64::from(roll), 0.0, 0.0);
            MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: 0,
                q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                body_roll_rate: 0.0,
                body_pitch_rate: 0.0,
                body_yaw_rate: 0.0,
                thrust: hover,
                target_system: 1,
                target_component: 1,
                type_mask: AttitudeTargetTypemask::from_bits_truncate(0b111),
                thrust_body: [0.0; 3],
            })
        };
        stream(&mut s, &att(0.2), 0.2);
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD);
        stream(&mut s, &att(0.2), 1.0);
        let (r, p, _) = s.v.state().euler_rpy_rad();
        assert!(
            (r - 0.2).abs() < 0.03 && p.abs() < 0.03,
            "roll {r} pitch {p}"
        );
        // Tilted right, the vehicle drifts east.
        assert!(
            s.v.state().vel_ned_m_s.y > 0.5,
            "{:?}",
            s.v.state().vel_ned_m_s
        );
        // Body rates: a yaw rate of 0.5 rad/s, level.
        let rates = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: 0,
            q: [1.0, 0.0, 0.0, 0.0],
            body_roll_rate: 0.0,
            body_pitch_rate: 0.0,
            body_yaw_rate: 0.5,
            thrust: hover,
            target_system: 1,
            target_component: 1,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
            thrust_body: [0.0; 3],
        });
        // (The yaw axis is slow: its small torque and the rate loop's integrator settle it over a
        // few seconds, overshooting by about a fifth on the way.)
        stream(&mut s, &rates, 6.0);
        let w = s.v.state().omega_frd_rad_s;
        assert!((w.z - 0.5).abs() < 0.05, "{w:?}");
        assert!(!s.v.crashed());
    }

    #[test]
    fn refused_setpoints_are_told_and_do_not_count_as_the_signal() {
        let mut s = airborne();
        let bad = local(VEL_ONLY, [0.0; 3], [f32::NAN, 0.0, 0.0], 0.0);
        stream(&mut s, &bad, 0.5);
        // (Over 50 characters: it arrives in two chunks.)
        let all = s.texts().concat();
        let why = "SET_POSITION_TARGET_LOCAL_NED invalid: vx is not finite";
        assert!(all.contains(why), "{:?}", s.texts());
        // At most one a second, however many arrive.
        assert_eq!(all.matches(why).count(), 1);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        // Setpoints for another system are not ours.
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(mut m) =
            local(VEL_ONLY, [0.0; 3], [1.0, 0.0, 0.0], 0.0)
        else {
            unreachable!()
        };
        m.target_system = 7;
        stream(&mut s, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(m), 0.3);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
    }

    #[test]
    fn in_offboard_a_streaming_policy_never_flies() {
        let mut s = airborne();
        // A policy answering every state (a hover command), as the autopilot does.
        s.send(Link::Policy, 1, 191, heartbeat_gcs());
        let sp = local(POS_ONLY, [3.0, 0.0, -3.0], [0.0; 3], 0.0);
        stream(&mut s, &sp, 0.2);
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_OFFBOARD);
        for _ in 0..160 {
            s.answer_hover();
            stream(&mut s, &sp, 0.05);
            assert!(!s.v.policy_flying());
        }
        let p = s.v.state().pos_ned_m;
        assert!((p - Vector3::new(3.0, 0.0, -3.0)).norm() < 0.3, "{p:?}");
        assert_eq!(s.v.stats().steps_flown_by_policy, 0);
    }
}
