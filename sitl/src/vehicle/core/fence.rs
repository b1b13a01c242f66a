//! The vehicle's geofence and rally points (PX4 `src/modules/navigator/geofence.cpp`,
//! `navigator_main.cpp` `geofence_breach_check`, `rtl.cpp`): the fence and rally plans of the
//! mission servers, parsed (`vehicle::geofence`), checked every slow step, acted on through the
//! failsafe (GF_ACTION), shown in SYS_STATUS, checked before arming, and the return's
//! destination among home and the rally points.

use mavlink::dialects::common::*;
use mission::Geo;
use nalgebra::Vector3;

use super::{Link, Vehicle};
use crate::vehicle::failsafe::Action;
use crate::vehicle::geofence::{
    self, Braking, Fence, FenceNed, Limits, RallyPoint, Verdict, parse_fence, parse_rally,
};
use crate::vehicle::modes::FlightMode;
use crate::vehicle::params::Param;

/// The geofence's state.
#[derive(Debug, Clone, Default)]
pub(super) struct FenceState {
    /// The stored fence plan, parsed.
    fence: Fence,
    /// `fence` in local NED around `ned_home` (recomputed when home moves).
    ned: FenceNed,
    ned_home: Option<Geo>,
    /// The rally points.
    rally: Vec<RallyPoint>,
    /// The latest check's verdict (of the test point).
    pub(super) verdict: Verdict,
    /// Where the current return goes: (north, east) and height above home, m.
    pub(super) rtl_dest: ([f64; 2], f64),
    /// The mode the latest geofence action switched to, while armed.
    action_mode: Option<FlightMode>,
}

impl FenceState {
    /// A fence with at least one area is stored.
    pub(super) fn has_fence(&self) -> bool {
        !self.fence.is_empty()
    }
}

impl Vehicle {
    /// A fence or rally plan changed on `from` (upload or clear): copy it to the other link's
    /// server and parse it (the plan check already accepted it).
    pub(super) fn fence_plan_changed(&mut self, from: Link, t: MavMissionType) {
        let types = match t {
            MavMissionType::MAV_MISSION_TYPE_ALL => vec![
                MavMissionType::MAV_MISSION_TYPE_FENCE,
                MavMissionType::MAV_MISSION_TYPE_RALLY,
            ],
            MavMissionType::MAV_MISSION_TYPE_FENCE | MavMissionType::MAV_MISSION_TYPE_RALLY => {
                vec![t]
            }
            MavMissionType::MAV_MISSION_TYPE_MISSION => return,
        };
        for t in types {
            let (src, dst) = match from {
                Link::Gcs => (&self.missions.gcs, &mut self.missions.policy),
                Link::Policy => (&self.missions.policy, &mut self.missions.gcs),
            };
            let items = src.plan(t).to_vec();
            dst.set_items(t, items.clone());
            if t == MavMissionType::MAV_MISSION_TYPE_FENCE {
                // The plan check has passed it; a failure here would be a bug, and then no
                // fence is better than half a fence.
                self.geofence.fence = parse_fence(&items).unwrap_or_default();
                self.geofence.ned_home = None;
                self.refresh_fence_frame();
            } else {
                self.geofence.rally = parse_rally(&items).unwrap_or_default();
            }
        }
    }

    /// An upload refused as a whole: say why, naming the item and the field.
    pub(super) fn plan_refused(&mut self, t: MavMissionType, error: &mission::items::ItemError) {
        let what = match t {
            MavMissionType::MAV_MISSION_TYPE_FENCE => "Geofence",
            MavMissionType::MAV_MISSION_TYPE_RALLY => "Rally points",
            _ => "Mission",
        };
        self.statustext(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            &format!("{what} upload refused: {error}"),
        );
    }

    /// The fence in the local frame, around its origin (where the world and the gates are).
    fn refresh_fence_frame(&mut self) {
        if self.geofence.ned_home != Some(self.origin) {
            self.geofence.ned = self.geofence.fence.to_ned(&self.origin);
            self.geofence.ned_home = Some(self.origin);
        }
    }

    fn fence_limits(&self) -> Limits {
        Limits {
            max_hor_m: f64::from(self.params.f(Param::GF_MAX_HOR_DIST)),
            max_ver_m: f64::from(self.params.f(Param::GF_MAX_VER_DIST)),
            home_ned_m: self.home.ned_m,
        }
    }

    /// The point the geofence tests: the position, or with GF_PREDICT = 1 PX4's point one
    /// braking distance ahead (`navigator_main.cpp` `geofence_breach_check`).
    fn fence_test_point(&self) -> Vector3<f64> {
        let p = self.est_state.pos_ned_m;
        if self.params.i(Param::GF_PREDICT) == 0 {
            return p;
        }
        let f = |n: Param| f64::from(self.params.f(n));
        let b = Braking {
            acc_hor: f(Param::MPC_ACC_HOR),
            acc_hor_max: f(Param::MPC_ACC_HOR_MAX),
            acc_up_max: f(Param::MPC_ACC_UP_MAX),
            acc_down_max: f(Param::MPC_ACC_DOWN_MAX),
            jerk: f(Param::MPC_JERK_AUTO),
        };
        geofence::predicted_point(&p, &self.est_state.vel_ned_m_s, &b)
    }

    /// The geofence check of this slow step: returns the test point and whether it is outside
    /// the fence's areas, for the failsafe (which adds GF_MAX_HOR/VER_DIST and acts with
    /// GF_ACTION once per breach).
    pub(super) fn fence_check(&mut self) -> (Vector3<f64>, bool) {
        self.refresh_fence_frame();
        if !self.commander.armed {
            self.geofence.action_mode = None;
        }
        let p = self.fence_test_point();
        self.geofence.verdict = geofence::check(&p, &self.geofence.ned, &self.fence_limits());
        (p, self.geofence.verdict.custom_fence)
    }

    /// The failsafe acts on a breach: PX4's text for what was breached, and the mode the
    /// action switches to (it is not repeated while the vehicle stays in it).
    pub(super) fn geofence_acted(&mut self, action: Action) {
        if let Some(t) = self.geofence.verdict.text() {
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, t);
        }
        self.geofence.action_mode = match action {
            Action::Hold => Some(FlightMode::Hold),
            Action::Rtl => Some(FlightMode::Rtl),
            Action::Land => Some(FlightMode::Land),
            _ => None,
        };
    }

    pub(super) fn in_geofence_action_mode(&self) -> bool {
        self.geofence.action_mode == Some(self.commander.mode)
    }

    /// The geofence's pre-arm check (PX4 `HealthAndArmingChecks/checks/geofenceCheck.cpp`):
    /// arming outside an inclusion area, inside an exclusion area or beyond a maximum distance
    /// is refused while GF_ACTION acts.
    pub(super) fn fence_prearm_failure(&self) -> Option<String> {
        if self.params.i(Param::GF_ACTION) == 0 {
            return None;
        }
        let v = geofence::check(
            &self.est_state.pos_ned_m,
            &self.geofence.ned,
            &self.fence_limits(),
        );
        v.text().map(|t| format!("Arming denied: {t}"))
    }

    /// Where a return goes, chosen now (`rtl.cpp` `findRtlDestination`, RTL_TYPE 0): home, or
    /// the closest rally point. Returns (north, east) and height above home, m.
    pub(super) fn choose_rtl_destination(&mut self) -> ([f64; 2], f64) {
        let (origin, home) = (self.origin, self.home);
        // Rally points in the local frame, with their height above home.
        let pts: Vec<([f64; 2], f64)> = self
            .geofence
            .rally
            .iter()
            .map(|r| {
                let n = origin.to_ned(&Geo::new(r.lat_deg, r.lon_deg, origin.alt_m));
                let h = if r.alt_relative {
                    r.alt_m
                } else {
                    r.alt_m - home.geo.alt_m
                };
                ([n.x, n.y], h)
            })
            .collect();
        // `rtl_destination` measures around home.
        let xy: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| [p.0[0] - home.ned_m.x, p.0[1] - home.ned_m.y])
            .collect();
        let p = self.est_state.pos_ned_m;
        let dest = match geofence::rtl_destination([p.x - home.ned_m.x, p.y - home.ned_m.y], &xy) {
            Some(i) => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("RTL: return to rally point {}", i + 1),
                );
                pts[i]
            }
            None => ([home.ned_m.x, home.ned_m.y], 0.0),
        };
        self.geofence.rtl_dest = dest;
        dest
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;
    use crate::vehicle::params::int_to_wire;

    /// The STATUSTEXTs received, each reassembled from its chunks (same `id`).
    fn texts(s: &Sim) -> Vec<String> {
        let mut out: Vec<(u16, String)> = Vec::new();
        for m in &s.gcs_rx {
            if let MavMessage::STATUSTEXT(t) = m {
                let part = t.text.to_str().unwrap_or("").to_string();
                match out.last_mut() {
                    Some((id, text)) if *id == t.id && t.chunk_seq > 0 => text.push_str(&part),
                    _ => out.push((t.id, part)),
                }
            }
        }
        out.into_iter().map(|(_, t)| t).collect()
    }

    fn set_real(s: &mut Sim, name: &str, v: f32) {
        s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
    }

    fn set_int(s: &mut Sim, name: &str, v: i32) {
        s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: int_to_wire(v),
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        }));
    }

    fn item(
        t: MavMissionType,
        cmd: MavCmd,
        p1: f32,
        north_m: f64,
        east_m: f64,
    ) -> MISSION_ITEM_INT_DATA {
        let g = PX4_SITL_HOME.from_ned(&Vector3::new(north_m, east_m, 0.0));
        MISSION_ITEM_INT_DATA {
            param1: p1,
            x: (g.lat_deg * 1e7).round() as i32,
            y: (g.lon_deg * 1e7).round() as i32,
            command: cmd,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mission_type: t,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }
    }

    fn square(cmd: MavCmd, h: f64) -> Vec<MISSION_ITEM_INT_DATA> {
        [(-h, -h), (h, -h), (h, h), (-h, h)]
            .iter()
            .map(|(n, e)| item(MavMissionType::MAV_MISSION_TYPE_FENCE, cmd, 4.0, *n, *e))
            .collect()
    }

    /// Uploads `items` as a ground station does; returns the MISSION_ACK's result.
    fn upload(s: &mut Sim, t: MavMissionType, items: &[MISSION_ITEM_INT_DATA]) -> MavMissionResult {
        s.gcs_rx.clear();
        s.gcs(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: t,
            opaque_id: 0,
        }));
        for _ in 0..=items.len() {
            let next = s.gcs_rx.iter().find_map(|m| match m {
                MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
                MavMessage::MISSION_ACK(a) => Some(u16::MAX - a.mavtype as u16),
                _ => None,
            });
            s.gcs_rx
                .retain(|m| !matches!(m, MavMessage::MISSION_REQUEST_INT(_)));
            match next {
                Some(seq) if (seq as usize) < items.len() => {
                    let mut it = items[seq as usize].clone();
                    it.seq = seq;
                    it.mission_type = t;
                    s.gcs(MavMessage::MISSION_ITEM_INT(it));
                }
                _ => break,
            }
        }
        s.gcs_rx
            .iter()
            .find_map(|m| match m {
                MavMessage::MISSION_ACK(a) => Some(a.mavtype),
                _ => None,
            })
            .expect("the upload is acknowledged")
    }

    fn sys_status_fence(s: &mut Sim) -> (bool, bool) {
        s.gcs_rx.clear();
        s.run(1.1);
        let st = s
            .gcs_rx
            .iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::SYS_STATUS(st) => Some(st.clone()),
                _ => None,
            })
            .expect("SYS_STATUS streams");
        let g = MavSysStatusSensor::MAV_SYS_STATUS_GEOFENCE;
        (
            st.onboard_control_sensors_enabled.contains(g),
            st.onboard_control_sensors_health.contains(g),
        )
    }

    fn reposition(s: &mut Sim, north_m: f64, east_m: f64, rel_alt_m: f64) -> MavResult {
        let g = PX4_SITL_HOME.from_ned(&Vector3::new(north_m, east_m, 0.0));
        s.command_int(
            MavCmd::MAV_CMD_DO_REPOSITION,
            [-1.0, 1.0, 0.0, f32::NAN],
            (g.lat_deg * 1e7).round() as i32,
            (g.lon_deg * 1e7).round() as i32,
            (PX4_SITL_HOME.alt_m + rel_alt_m) as f32,
        )
    }

    #[test]
    fn a_bad_fence_is_refused_naming_item_and_field_and_the_old_one_stays() {
        let mut s = Sim::new();
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        let good = square(MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 40.0);
        assert_eq!(
            upload(&mut s, fence, &good),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        let mut two = good[..2].to_vec();
        two.iter_mut().for_each(|it| it.param1 = 2.0);
        assert_eq!(
            upload(&mut s, fence, &two),
            MavMissionResult::MAV_MISSION_ERROR
        );
        assert!(
            texts(&s)
                .iter()
                .any(|t| t.starts_with("Geofence upload refused: item 0: param1 (vertex count)")),
            "{:?}",
            texts(&s)
        );
        let mut bad = good.clone();
        bad[3].param1 = 5.0;
        assert_eq!(
            upload(&mut s, fence, &bad),
            MavMissionResult::MAV_MISSION_INVALID_PARAM1
        );
        assert!(
            texts(&s).iter().any(|t| t.contains("item 3: param1")),
            "{:?}",
            texts(&s)
        );
        let circle = [item(
            fence,
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            -5.0,
            0.0,
            0.0,
        )];
        assert_eq!(
            upload(&mut s, fence, &circle),
            MavMissionResult::MAV_MISSION_INVALID_PARAM1
        );
        // The good fence is still enforced; both links serve it.
        assert!(s.v.geofence.has_fence());
        assert_eq!(s.v.missions.policy.plan(fence).len(), 4);
        // Cleared (MISSION_CLEAR_ALL of all plans): nothing is enforced, on both links.
        s.gcs(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_ALL,
        }));
        assert!(!s.v.geofence.has_fence());
        assert!(s.v.missions.policy.plan(fence).is_empty());
        assert_eq!(sys_status_fence(&mut s), (false, true));
    }

    #[test]
    fn arming_outside_an_inclusion_or_inside_an_exclusion_area_is_refused() {
        let mut s = Sim::new();
        s.run(0.5);
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        // An inclusion circle 100 m north: home is outside.
        let c = [item(
            fence,
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            20.0,
            100.0,
            0.0,
        )];
        assert_eq!(
            upload(&mut s, fence, &c),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        s.run(0.1);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_DENIED
        );
        assert!(
            texts(&s)
                .iter()
                .any(|t| t == "Arming denied: Geofence violation: approaching or outside geofence"),
            "{:?}",
            texts(&s)
        );
        // An exclusion square around home.
        let x = square(MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 5.0);
        assert_eq!(
            upload(&mut s, fence, &x),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        s.run(0.1);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_DENIED
        );
        // GF_ACTION 0: no check, as PX4.
        set_int(&mut s, "GF_ACTION", 0);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
    }

    #[test]
    fn leaving_an_inclusion_polygon_returns_once_and_sys_status_shows_it() {
        let mut s = Sim::new();
        s.run(0.5);
        // No fence: not present, healthy.
        assert_eq!(sys_status_fence(&mut s), (false, true));
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        let sq = square(MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 20.0);
        assert_eq!(
            upload(&mut s, fence, &sq),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        assert_eq!(sys_status_fence(&mut s), (true, true));
        set_int(&mut s, "GF_ACTION", 3);
        set_real(&mut s, "RTL_RETURN_ALT", 5.0);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        assert_eq!(
            reposition(&mut s, 60.0, 0.0, 2.5),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let mut t = 0.0;
        while s.v.mode() != FlightMode::Rtl && t < 30.0 {
            s.run(0.1);
            t += 0.1;
        }
        assert_eq!(s.v.mode(), FlightMode::Rtl, "{:?}", texts(&s));
        let n = s.v.state().pos_ned_m.x;
        assert!((20.0..25.0).contains(&n), "breach seen at {n} m north");
        let seen = texts(&s);
        let breach = "Geofence violation: approaching or outside geofence";
        assert_eq!(seen.iter().filter(|t| *t == breach).count(), 1, "{seen:?}");
        assert!(seen.iter().any(|t| t == "Failsafe: geofence breached"));
        // The return climbs where it is, outside: the health bit is clear there.
        assert_eq!(sys_status_fence(&mut s), (true, false));
        // It comes back in, lands at home, and the breach was reported once.
        s.run(40.0);
        assert!(s.v.landed(), "at {:?}", s.v.state().pos_ned_m);
        let p = s.v.state().pos_ned_m;
        assert!(p.x.hypot(p.y) < 1.5, "landed at {p:?}");
        assert!(!texts(&s).iter().any(|t| t == breach));
        assert_eq!(sys_status_fence(&mut s), (true, true));
    }

    #[test]
    fn with_gf_predict_the_breach_comes_before_the_fence() {
        let mut s = Sim::new();
        s.run(0.5);
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        let sq = square(MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 30.0);
        upload(&mut s, fence, &sq);
        set_int(&mut s, "GF_ACTION", 2);
        set_int(&mut s, "GF_PREDICT", 1);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        reposition(&mut s, 0.0, 80.0, 2.5);
        let mut t = 0.0;
        while !s.v.geofence.verdict.custom_fence && t < 30.0 {
            s.run(0.02);
            t += 0.02;
        }
        assert_eq!(s.v.mode(), FlightMode::Hold, "{:?}", texts(&s));
        let e = s.v.state().pos_ned_m.y;
        assert!(
            e < 29.0,
            "predicted breach at {e} m east, before the fence at 30 m"
        );
        // Hold: it brakes and stays about there.
        s.run(8.0);
        let e = s.v.state().pos_ned_m.y;
        assert!(e < 36.0, "held at {e} m east");
        let breach = "Geofence violation: approaching or outside geofence";
        let n = texts(&s).iter().filter(|t| *t == breach).count();
        assert_eq!(n, 1, "{:?}", texts(&s));
    }

    #[test]
    fn holding_on_the_fence_line_is_acted_on_once() {
        // GF_ACTION 2 without prediction: the vehicle stops across the line and swings back
        // and forth over it while it settles; the hold and its texts come once (PX4's clear
        // condition: a mode change or disarm).
        let mut s = Sim::new();
        s.run(0.5);
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        upload(
            &mut s,
            fence,
            &square(MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 20.0),
        );
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        reposition(&mut s, 60.0, 0.0, 2.5);
        s.run(20.0);
        assert_eq!(s.v.mode(), FlightMode::Hold);
        let x = s.v.state().pos_ned_m.x;
        assert!((19.0..24.0).contains(&x), "held at {x} m north");
        let seen = texts(&s);
        let n = seen
            .iter()
            .filter(|t| *t == "Failsafe: geofence breached")
            .count();
        assert_eq!(n, 1, "{seen:?}");
        // Flown back in by a reposition (Hold again: still the action's mode, nothing is
        // cleared), then the operator changes mode inside (Position): the next breach is acted
        // on again, as after PX4's OnModeChangeOrDisarm.
        assert_eq!(
            reposition(&mut s, 0.0, 0.0, 2.5),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(10.0);
        assert!(s.v.state().pos_ned_m.x < 5.0);
        assert_eq!(
            s.command(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(0.5);
        reposition(&mut s, 60.0, 0.0, 2.5);
        s.run(12.0);
        let n = texts(&s)
            .iter()
            .filter(|t| *t == "Failsafe: geofence breached")
            .count();
        assert_eq!(n, 1, "{:?}", texts(&s));
        assert_eq!(s.v.mode(), FlightMode::Hold);
    }

    #[test]
    fn rtl_lands_at_the_closest_rally_point() {
        let mut s = Sim::new();
        s.run(0.5);
        let rally = MavMissionType::MAV_MISSION_TYPE_RALLY;
        let pts = [
            item(rally, MavCmd::MAV_CMD_NAV_RALLY_POINT, 0.0, 30.0, 0.0),
            item(rally, MavCmd::MAV_CMD_NAV_RALLY_POINT, 0.0, -200.0, 0.0),
        ];
        assert_eq!(
            upload(&mut s, rally, &pts),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        set_real(&mut s, "RTL_RETURN_ALT", 5.0);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        reposition(&mut s, 40.0, 0.0, 2.5);
        s.run(15.0);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, NAN7),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(40.0);
        assert!(
            s.v.landed(),
            "at {:?} {:?}",
            s.v.state().pos_ned_m,
            texts(&s)
        );
        let p = s.v.state().pos_ned_m;
        assert!((p.x - 30.0).hypot(p.y) < 1.5, "landed at {p:?}");
        assert!(
            texts(&s)
                .iter()
                .any(|t| t == "RTL: return to rally point 1")
        );
    }
}
