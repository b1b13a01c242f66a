//! The navigator (PX4 `src/modules/navigator`): what the own controller flies in the auto
//! modes, as the sub-states [`Nav`] and the setpoint of each.

use mavlink::dialects::common::*;
use mission::Progress;
use nalgebra::Vector3;

use super::Vehicle;
use crate::vehicle::controller::{Setpoint, yaw_of};
use crate::vehicle::guidance;
use crate::vehicle::modes::FlightMode;
use crate::vehicle::params::Param;

/// Take-off point of a mission flown from the ground: the mission crate's
/// [`mission::mission::TAKEOFF_POINT_NED_M`] height above home.
const MISSION_TAKEOFF_HEIGHT_M: f64 = 2.0;
/// A mission's climb ends (and the gates begin) below this speed, m/s (design choice: a
/// calm hand-over to the policy; the own controller settles within about a second).
const CLIMB_SETTLED_SPEED_M_S: f64 = 0.5;
/// ... and below this body rate, rad/s.
const CLIMB_SETTLED_RATE_RAD_S: f64 = 0.5;

/// What the navigator of the own controller is doing (the sub-states of the auto modes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Nav {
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
    /// Circle a centre (Orbit mode, `orbit`).
    Orbit(super::orbit::Orbit),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum AfterClimb {
    Hold,
    Gates,
    /// Fly to the return's destination (home or the rally point chosen), then land.
    RtlGoHome,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum AfterGoto {
    Hold,
    Land,
}

impl Vehicle {
    /// The own controller's setpoint for this control step; `None` = motors idle.
    pub(super) fn navigate(&mut self) -> Option<Setpoint> {
        let g = self.gains;
        let p = self.est_state.pos_ned_m;
        match self.nav {
            Nav::Idle => {
                if self.landed {
                    None
                } else {
                    // Airborne with nothing to do: hold here.
                    self.nav = Nav::Hold {
                        pos: p,
                        yaw: yaw_of(&self.est_state.att),
                    };
                    self.navigate()
                }
            }
            Nav::Hold { pos, yaw } => Some(Setpoint::hold(pos, yaw, &g)),
            Nav::Orbit(o) => {
                let base = Setpoint::hold(p, yaw_of(&self.est_state.att), &g);
                Some(o.setpoint(&p, yaw_of(&self.est_state.att), &base))
            }
            Nav::Climb { xy, z, yaw, then } => self.climb(xy, z, yaw, then),
            Nav::Goto { pos, yaw, then } => self.goto(pos, yaw, then),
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
                let next = self.missions.progress.next_gate();
                let gate = self
                    .missions
                    .mission
                    .as_ref()
                    .and_then(|m| m.gates.get(next))
                    .copied();
                match gate {
                    Some(gate) => {
                        let speed = self.cruise_speed();
                        Some(guidance::gate_setpoint(&gate, &p, speed, &g))
                    }
                    None => {
                        self.nav = Nav::Hold {
                            pos: p,
                            yaw: yaw_of(&self.est_state.att),
                        };
                        self.navigate()
                    }
                }
            }
        }
    }

    /// Climb: the take-off setpoint, and what follows once at height (and settled).
    fn climb(&mut self, xy: [f64; 2], z: f64, yaw: f64, then: AfterClimb) -> Option<Setpoint> {
        let g = self.gains;
        let p = self.est_state.pos_ned_m;
        let mut sp = Setpoint::hold(Vector3::new(xy[0], xy[1], z), yaw, &g);
        sp.speed_up_m_s = self.hot.tko_speed;
        // A mission's gates start once the vehicle has also settled (slow, not
        // turning), so that a policy taking over is handed a calm vehicle.
        let settled = self.est_state.vel_ned_m_s.norm() < CLIMB_SETTLED_SPEED_M_S
            && self.est_state.omega_frd_rad_s.norm() < CLIMB_SETTLED_RATE_RAD_S;
        if (p.z - z).abs() < 0.3 && (settled || !matches!(then, AfterClimb::Gates)) {
            match then {
                AfterClimb::Hold => {
                    if self.commander.mode == FlightMode::Takeoff {
                        self.set_mode(FlightMode::Hold);
                    }
                    self.nav = Nav::Hold {
                        pos: Vector3::new(xy[0], xy[1], z),
                        yaw,
                    };
                }
                AfterClimb::Gates => self.nav = Nav::Gates,
                AfterClimb::RtlGoHome => {
                    let (dest, _) = self.geofence.rtl_dest;
                    self.nav = Nav::Goto {
                        pos: Vector3::new(dest[0], dest[1], z),
                        yaw,
                        then: AfterGoto::Land,
                    }
                }
            }
        }
        Some(sp)
    }

    /// Goto: hold the target at cruise speed, then what follows once there and slow.
    fn goto(&mut self, pos: Vector3<f64>, yaw: f64, then: AfterGoto) -> Option<Setpoint> {
        let g = self.gains;
        let p = self.est_state.pos_ned_m;
        let mut sp = Setpoint::hold(pos, yaw, &g);
        sp.speed_xy_m_s = self.cruise_speed();
        let d = pos - p;
        if d.norm() < self.hot.acc_rad.min(1.0) && self.est_state.vel_ned_m_s.norm() < 0.5 {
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

    pub(super) fn takeoff_to(&mut self, rel_alt_m: f64) {
        self.set_mode(FlightMode::Takeoff);
        let p = self.est_state.pos_ned_m;
        // Heights are above home, whose down coordinate is 0 in the local frame.
        self.nav = Nav::Climb {
            xy: [p.x, p.y],
            z: -rel_alt_m,
            yaw: yaw_of(&self.est_state.att),
            then: AfterClimb::Hold,
        };
    }

    pub(super) fn begin_hold(&mut self) {
        if self.commander.armed && !self.landed {
            self.nav = Nav::Hold {
                pos: self.est_state.pos_ned_m,
                yaw: yaw_of(&self.est_state.att),
            };
        } else {
            self.nav = Nav::Idle;
        }
    }

    pub(super) fn begin_land(&mut self) {
        let p = self.est_state.pos_ned_m;
        self.nav = if self.landed {
            Nav::Idle
        } else {
            Nav::Descend {
                xy: [p.x, p.y],
                yaw: yaw_of(&self.est_state.att),
            }
        };
    }

    pub(super) fn begin_rtl(&mut self) {
        if self.landed {
            self.nav = Nav::Idle;
            return;
        }
        let p = self.est_state.pos_ned_m;
        let ret = f64::from(self.params.f(Param::RTL_RETURN_ALT));
        // Home or the closest rally point (`rtl.cpp`); the climb is relative to it: PX4
        // returns at RTL_RETURN_ALT above the destination's altitude, which is `dest_h` above
        // home.
        let (dest, dest_h) = self.choose_rtl_destination();
        let home_z = self.home.ned_m.z;
        let rel = Vector3::new(p.x - dest[0], p.y - dest[1], p.z - home_z + dest_h);
        let acc = f64::from(self.params.f(Param::NAV_ACC_RAD));
        let z = rtl_climb_z(&rel, ret, acc) - dest_h + home_z;
        self.nav = Nav::Climb {
            xy: [p.x, p.y],
            z,
            yaw: yaw_of(&self.est_state.att),
            then: AfterClimb::RtlGoHome,
        };
    }

    pub(super) fn start_mission(&mut self) {
        let Some(m) = &self.missions.mission else {
            return;
        };
        if self.missions.progress.is_complete(m) {
            self.missions.progress = Progress::new();
            self.missions.gcs.set_current(0);
            self.missions.policy.set_current(0);
        }
        self.missions.running = true;
        self.missions.started_us = self.sim_us;
        self.missions
            .gcs
            .set_mission_state(MissionState::MISSION_STATE_ACTIVE);
        self.missions
            .policy
            .set_mission_state(MissionState::MISSION_STATE_ACTIVE);
        let p = self.est_state.pos_ned_m;
        // The plan's TAKEOFF height, or a gate mission's take-off point.
        let height = self
            .missions
            .steps
            .takeoff_m
            .unwrap_or(MISSION_TAKEOFF_HEIGHT_M);
        self.nav = if self.landed || self.home.ned_m.z - p.z < 0.5 * height {
            Nav::Climb {
                xy: [p.x, p.y],
                z: self.home.ned_m.z - height,
                yaw: self.first_gate_yaw(),
                then: AfterClimb::Gates,
            }
        } else {
            Nav::Gates
        };
        self.flush_mission_tx();
    }

    /// The horizontal cruise speed of the auto modes, m/s: a DO_CHANGE_SPEED command's, else
    /// the flown mission's for its next gate (its DO_CHANGE_SPEED items), else MPC_XY_CRUISE
    /// (PX4 `Navigator::get_cruising_speed`).
    pub(super) fn cruise_speed(&self) -> f64 {
        self.nav_speed_m_s
            .or_else(|| {
                let next = self.missions.progress.next_gate();
                self.missions
                    .running
                    .then(|| self.missions.steps.speed_for_gate(next))
                    .flatten()
            })
            .unwrap_or(self.hot.xy_cruise)
    }

    pub(super) fn first_gate_yaw(&self) -> f64 {
        self.missions
            .mission
            .as_ref()
            .and_then(|m| m.gates.get(self.missions.progress.next_gate()))
            .map(|g| yaw_towards(g, &self.est_state.pos_ned_m))
            .unwrap_or(0.0)
    }
}

/// The height (NED down, m) RTL climbs to from `p`, relative to the return's destination
/// (home or a rally point): PX4 climbs to RTL_RETURN_ALT unless already higher, unless within
/// NAV_ACC_RAD of the destination.
fn rtl_climb_z(p: &Vector3<f64>, return_alt_m: f64, acc_rad_m: f64) -> f64 {
    if p.x.hypot(p.y) < acc_rad_m {
        p.z
    } else {
        p.z.min(-return_alt_m)
    }
}

/// The heading from `pos` to the gate's centre, or the gate's own yaw when right below it.
fn yaw_towards(g: &mission::Gate, pos: &Vector3<f64>) -> f64 {
    let d = g.center_ned_m - pos;
    if d.x.hypot(d.y) > 0.5 {
        d.y.atan2(d.x)
    } else {
        g.yaw_rad
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;

    #[test]
    fn takeoff_hold_land_and_auto_disarm() {
        let mut s = Sim::new();
        s.run(0.5);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(s.v.armed());
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(8.0);
        let h = s.height();
        assert!((h - 2.5).abs() < 0.3, "height {h}");
        assert_eq!(s.v.mode(), FlightMode::Hold);
        assert!(!s.v.landed());
        // Holds.
        s.run(3.0);
        assert!((s.height() - 2.5).abs() < 0.3, "height {}", s.height());
        let p = s.v.state().pos_ned_m;
        assert!(p.x.hypot(p.y) < 0.3, "drift {p:?}");
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_LAND, NAN7),
            MavResult::MAV_RESULT_ACCEPTED
        );
        // The land detector reads the estimate, which settles within seconds of the
        // touchdown: wait for the auto-disarm with a deadline.
        let mut t = 0.0;
        while s.v.armed() && t < 20.0 {
            s.run(0.5);
            t += 0.5;
        }
        assert!(s.v.landed(), "height {}", s.height());
        assert!(!s.v.armed(), "auto-disarm after landing");
        assert!(!s.v.crashed(), "{:?}", s.texts());
    }

    #[test]
    fn rtl_climbs_to_the_return_altitude_unless_higher_or_near_home() {
        // NED: 10 m up is z = -10.
        assert_eq!(
            rtl_climb_z(&Vector3::new(50.0, 0.0, -10.0), 60.0, 2.0),
            -60.0
        );
        assert_eq!(
            rtl_climb_z(&Vector3::new(50.0, 0.0, -80.0), 60.0, 2.0),
            -80.0
        );
        assert_eq!(
            rtl_climb_z(&Vector3::new(1.0, 1.0, -10.0), 60.0, 2.0),
            -10.0
        );
    }

    #[test]
    fn the_first_heading_points_at_the_gate_or_takes_its_yaw_right_below_it() {
        let g = mission::Gate::new(Vector3::new(10.0, 10.0, -2.0), 0.3);
        let yaw = yaw_towards(&g, &Vector3::zeros());
        assert!((yaw - std::f64::consts::FRAC_PI_4).abs() < 1e-12, "{yaw}");
        assert_eq!(yaw_towards(&g, &Vector3::new(10.0, 10.2, 0.0)), 0.3);
    }

    #[test]
    fn rtl_from_the_air_returns_home_and_lands() {
        let mut s = Sim::new();
        s.run(0.5);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, NAN7),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), FlightMode::Rtl);
        // Near home, RTL does not climb to RTL_RETURN_ALT: it descends where it is.
        s.run(12.0);
        assert!(s.v.landed(), "height {}", s.height());
        assert!(!s.v.crashed(), "{:?}", s.texts());
    }
}
