//! Orbit (PX4's multicopter Orbit mode, `src/modules/flight_mode_manager/tasks/Orbit/
//! FlightTaskOrbit.cpp`, and `docs/en/flight_modes_mc/orbit.md`): circling a centre at a radius
//! and a tangential speed, with the heading behaviours of MAV_CMD_DO_ORBIT.
//!
//! DO_ORBIT: param1 the radius, m, its sign the direction (positive clockwise seen from above);
//! param2 the tangential speed, m/s; param3 the yaw behaviour (0 facing the centre, 1 the
//! heading at the start, 2 uncontrolled, 3 along the tangent, 4 RC: as 0 here, there is no RC;
//! 5 unchanged); x/y the centre (NaN or INT32_MAX: where the vehicle is when the orbit starts,
//! as PX4's `activate()` sets `_center = _position`), z the altitude AMSL (NaN: the current
//! height). A mode change to Orbit without the command orbits where the vehicle is, on PX4's
//! smallest radius at 1 m/s. The radius must be within [1 m, MC_ORBIT_RAD_MAX] ("Orbit radius
//! limit exceeded" otherwise); the speed is bounded by MPC_XY_VEL_MAX and by the centripetal
//! acceleration PX4 allows (`_sanitizeParams`: v^2 < 2 m/s^2 * r).

use mavlink::dialects::common::*;
use nalgebra::Vector3;

use super::Vehicle;
use super::navigator::Nav;
use crate::vehicle::controller::{Setpoint, yaw_of};
use crate::vehicle::modes::FlightMode;
use crate::vehicle::params::Param;

/// PX4's smallest orbit radius, m (`FlightTaskOrbit.hpp`, `_radius_min`).
pub const RADIUS_MIN_M: f64 = 1.0;
/// PX4's largest centripetal acceleration of an orbit, m/s^2 (`_acceleration_max`).
pub const ACCELERATION_MAX_M_S2: f64 = 2.0;
/// The speed of an orbit entered by a mode change, m/s (`activate()`: `_orbit_velocity = 1`).
const DEFAULT_SPEED_M_S: f64 = 1.0;

/// MAV_CMD_DO_ORBIT's yaw behaviours (ORBIT_YAW_BEHAVIOUR).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum OrbitYaw {
    /// Facing the centre (0; also 4, RC controlled, as there is no RC).
    Centre,
    /// The heading when the orbit started (1).
    Initial(f64),
    /// Whatever the heading is (2).
    Uncontrolled,
    /// Along the direction of flight (3).
    Tangent,
}

/// What the navigator flies in Orbit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Orbit {
    /// The centre, m NED (north, east).
    pub(super) centre: [f64; 2],
    /// The height flown, NED down, m.
    pub(super) z: f64,
    pub(super) radius_m: f64,
    /// Tangential speed, m/s, positive clockwise (seen from above).
    pub(super) speed_m_s: f64,
    pub(super) yaw: OrbitYaw,
}

impl Orbit {
    /// The setpoint at position `p` with heading `yaw_now`: the nearest point of the circle,
    /// the tangential speed as feed-forward, the heading of the behaviour.
    pub(super) fn setpoint(&self, p: &Vector3<f64>, yaw_now: f64, s: &Setpoint) -> Setpoint {
        let (dn, de) = (p.x - self.centre[0], p.y - self.centre[1]);
        let d = dn.hypot(de);
        // Right on the centre: leave it to the north.
        let (un, ue) = if d > 1e-6 {
            (dn / d, de / d)
        } else {
            (1.0, 0.0)
        };
        // Clockwise seen from above (north up, east right): north of the centre, fly east.
        let (tn, te) = (-ue, un);
        let v = self.speed_m_s;
        let yaw_rad = match self.yaw {
            OrbitYaw::Centre => (-ue).atan2(-un),
            OrbitYaw::Initial(y) => y,
            OrbitYaw::Uncontrolled => yaw_now,
            OrbitYaw::Tangent => (te * v.signum()).atan2(tn * v.signum()),
        };
        let mut sp = *s;
        sp.xy_m = Some([
            self.centre[0] + un * self.radius_m,
            self.centre[1] + ue * self.radius_m,
        ]);
        sp.z_m = Some(self.z);
        sp.vel_m_s = Vector3::new(tn * v, te * v, 0.0);
        sp.yaw_rad = yaw_rad;
        sp.speed_xy_m_s = sp.speed_xy_m_s.max(v.abs());
        sp
    }
}

/// ORBIT_YAW_BEHAVIOUR `k` (0-4) with the heading `yaw_now` at the start.
fn yaw_behaviour(k: i32, yaw_now: f64) -> OrbitYaw {
    match k {
        1 => OrbitYaw::Initial(yaw_now),
        2 => OrbitYaw::Uncontrolled,
        3 => OrbitYaw::Tangent,
        _ => OrbitYaw::Centre,
    }
}

impl Vehicle {
    /// MAV_CMD_DO_ORBIT (see the module docs).
    pub(super) fn cmd_orbit(&mut self, p: &[f32; 7], lat_lon_deg: (f64, f64)) -> MavResult {
        if !self.commander.armed || self.landed {
            return MavResult::MAV_RESULT_DENIED;
        }
        let pos = self.est_state.pos_ned_m;
        let max_r = f64::from(self.params.f(Param::MC_ORBIT_RAD_MAX));
        let (mut radius, mut clockwise) = (RADIUS_MIN_M, true);
        if p[0].is_finite() {
            radius = f64::from(p[0]).abs();
            clockwise = p[0] > 0.0;
        }
        if !(RADIUS_MIN_M..=max_r).contains(&radius) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Orbit radius limit exceeded",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        let speed = if p[1].is_finite() {
            f64::from(p[1]).abs()
        } else {
            DEFAULT_SPEED_M_S
        };
        let speed = speed
            .min(self.gains.xy_vel_max)
            .min((ACCELERATION_MAX_M_S2 * radius).sqrt());
        let (lat, lon) = lat_lon_deg;
        let centre = if lat.is_finite() && lon.is_finite() {
            let g = mission::Geo::new(lat, lon, self.origin.alt_m);
            if !g.is_valid() {
                return MavResult::MAV_RESULT_DENIED;
            }
            let c = self.origin.to_ned(&g);
            if c.xy().norm() > 50_000.0 {
                return MavResult::MAV_RESULT_DENIED;
            }
            [c.x, c.y]
        } else {
            [pos.x, pos.y]
        };
        let z = if p[6].is_finite() {
            self.origin.alt_m - f64::from(p[6])
        } else {
            pos.z
        };
        // Below the ground is no orbit.
        if !(z < 0.0 && z > -10_000.0) {
            return MavResult::MAV_RESULT_DENIED;
        }
        let yaw_now = yaw_of(&self.est_state.att);
        let mode = if p[2].is_finite() {
            p[2].round() as i32
        } else {
            5
        };
        let yaw = match (mode, self.nav) {
            // 5: unchanged: the current orbit's, or MC_ORBIT_YAW_MOD's at the start.
            (5, Nav::Orbit(o)) => o.yaw,
            (5, _) => yaw_behaviour(self.params.i(Param::MC_ORBIT_YAW_MOD), yaw_now),
            (k, _) => yaw_behaviour(k, yaw_now),
        };
        self.set_mode(FlightMode::Orbit);
        self.nav = Nav::Orbit(Orbit {
            centre,
            z,
            radius_m: radius,
            speed_m_s: if clockwise { speed } else { -speed },
            yaw,
        });
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// Orbit by a mode change: around where the vehicle is, PX4's defaults.
    pub(super) fn begin_orbit_here(&mut self) {
        let p = self.est_state.pos_ned_m;
        if self.landed || !self.commander.armed {
            self.begin_hold();
            return;
        }
        self.nav = Nav::Orbit(Orbit {
            centre: [p.x, p.y],
            z: p.z,
            radius_m: RADIUS_MIN_M,
            speed_m_s: DEFAULT_SPEED_M_S,
            yaw: yaw_behaviour(
                self.params.i(Param::MC_ORBIT_YAW_MOD),
                yaw_of(&self.est_state.att),
            ),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;

    fn airborne() -> Sim {
        let mut s = Sim::new();
        s.run(0.5);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        s
    }

    #[test]
    fn orbits_the_centre_at_the_radius_and_speed_facing_it() {
        let mut s = airborne();
        // 10 m north of home, radius 5 m clockwise, 2 m/s, facing the centre, 6 m up.
        let c = s.v.origin().from_ned(&Vector3::new(10.0, 0.0, 0.0));
        let mut p = [
            5.0,
            2.0,
            0.0,
            f32::NAN,
            0.0,
            0.0,
            (s.v.origin().alt_m + 6.0) as f32,
        ];
        p[4] = c.lat_deg as f32;
        p[5] = c.lon_deg as f32;
        let r = s.command_int(
            MavCmd::MAV_CMD_DO_ORBIT,
            [p[0], p[1], p[2], p[3]],
            policy_wire::units::deg_to_e7(c.lat_deg),
            policy_wire::units::deg_to_e7(c.lon_deg),
            p[6],
        );
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(s.v.mode(), FlightMode::Orbit);
        s.run(20.0);
        // Then one lap's worth: on the circle, at the speed, clockwise, facing the centre.
        let mut angle_prev: Option<f64> = None;
        let mut turned = 0.0;
        for _ in 0..160 {
            s.run(0.1);
            let st = s.v.state();
            let (dn, de) = (st.pos_ned_m.x - 10.0, st.pos_ned_m.y);
            let r = dn.hypot(de);
            assert!((r - 5.0).abs() < 0.6, "radius {r}");
            assert!((s.height() - 6.0).abs() < 0.3, "height {}", s.height());
            let v = st.vel_ned_m_s.xy().norm();
            assert!((v - 2.0).abs() < 0.4, "speed {v}");
            let to_centre = (-de).atan2(-dn);
            let yaw = yaw_of(&st.att);
            assert!(
                mission::angle::wrap_pi(yaw - to_centre).abs() < 0.2,
                "yaw {yaw} vs {to_centre}"
            );
            let a = de.atan2(dn);
            if let Some(b) = angle_prev {
                turned += mission::angle::wrap_pi(a - b);
            }
            angle_prev = Some(a);
        }
        // 16 s at 2 m/s on a 5 m circle: 6.4 rad, clockwise = increasing bearing.
        assert!(turned > 5.0 && turned < 8.0, "turned {turned} rad");
    }

    #[test]
    fn a_radius_out_of_range_is_refused_and_the_speed_is_bounded() {
        let mut s = airborne();
        let r = s.command(
            MavCmd::MAV_CMD_DO_ORBIT,
            [0.5, 1.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
        );
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
        assert!(
            s.texts()
                .iter()
                .any(|t| t.contains("Orbit radius limit exceeded"))
        );
        let r = s.command(
            MavCmd::MAV_CMD_DO_ORBIT,
            [1e6, 1.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
        );
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
        // 2 m radius, 50 m/s asked: bounded to sqrt(2 * 2) = 2 m/s, counter-clockwise.
        let r = s.command(
            MavCmd::MAV_CMD_DO_ORBIT,
            [-2.0, 50.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
        );
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        match s.v.nav {
            Nav::Orbit(o) => assert_eq!((o.radius_m, o.speed_m_s), (2.0, -2.0)),
            n => panic!("{n:?}"),
        }
        // On the ground: denied.
        let mut g = Sim::new();
        g.run(0.5);
        let r = g.command(
            MavCmd::MAV_CMD_DO_ORBIT,
            [5.0, 1.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
        );
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
    }
}
