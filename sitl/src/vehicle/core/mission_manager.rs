//! The mission manager (PX4 `src/modules/navigator/mission*` and the mavlink mission
//! manager): both links' mission servers (the mission crate's protocol), kept equal, and the
//! flown mission with its progress through the gates.

use mavlink::dialects::common::*;
use mission::items::{RawItem, vehicle_check};
use mission::steps::{End, Steps};
use mission::{Mission, MissionServer, Progress, ServerEvent, StepOutcome};

use super::navigator::{AfterGoto, Nav};
use super::{Link, Vehicle};
use crate::vehicle::controller::yaw_of;
use crate::vehicle::geofence;
use crate::vehicle::modes::FlightMode;

/// The mission manager's state.
pub(super) struct MissionManager {
    /// The mission server of the GCS link.
    pub(super) gcs: MissionServer,
    /// The mission server of the policy link.
    pub(super) policy: MissionServer,
    /// The flown mission, parsed from the plan.
    pub(super) mission: Option<Mission>,
    /// What the plan asks besides its gates (take-off height, speeds, its end).
    pub(super) steps: Steps,
    /// Item index of each gate of `mission`.
    pub(super) gate_items: Vec<u16>,
    pub(super) progress: Progress,
    /// The mission is being flown (Mission mode, or the policy flying its gates).
    pub(super) running: bool,
    /// Simulation time of the mission's start.
    pub(super) started_us: u64,
}

impl MissionManager {
    /// No mission; both servers answer as `sysid`/`compid` and check items as a vehicle does.
    pub(super) fn new(sysid: u8, compid: u8) -> MissionManager {
        MissionManager {
            gcs: MissionServer::new(sysid, compid)
                .with_item_check(vehicle_check)
                .with_plan_check(geofence::check_plan),
            policy: MissionServer::new(sysid, compid)
                .with_item_check(vehicle_check)
                .with_plan_check(geofence::check_plan),
            mission: None,
            steps: Steps::none(),
            gate_items: Vec::new(),
            progress: Progress::new(),
            running: false,
            started_us: 0,
        }
    }

    /// A mission loaded at start (`--mission`) is served on both links; every item is a gate.
    pub(super) fn load_at_start(&mut self, m: Mission) {
        let items = mission::mission_to_items(&m);
        self.gate_items = (0..items.len() as u16).collect();
        self.gcs
            .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone());
        self.policy
            .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items);
        self.mission = Some(m);
    }

    /// The first gate at or after mission item `seq` (the gate count past the last).
    pub(super) fn gate_from_item(&self, seq: u16) -> usize {
        self.gate_items
            .iter()
            .position(|&s| s >= seq)
            .unwrap_or(self.gate_items.len())
    }
}

impl Vehicle {
    /// Events of the mission servers: keep both links' copies and the flown mission equal.
    pub(super) fn drain_mission(&mut self, from: Link) {
        loop {
            let (ev, msgs) = {
                let srv = match from {
                    Link::Gcs => &mut self.missions.gcs,
                    Link::Policy => &mut self.missions.policy,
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
                    // MISSION_CLEAR_ALL of MAV_MISSION_TYPE_ALL clears all three plans.
                    let all = mission_type == MavMissionType::MAV_MISSION_TYPE_ALL;
                    if all || mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION {
                        let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
                        let items = match from {
                            Link::Gcs => self.missions.gcs.plan(t).to_vec(),
                            Link::Policy => self.missions.policy.plan(t).to_vec(),
                        };
                        self.load_mission_items(from, items);
                    }
                    if mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION {
                        self.fence_plan_changed(from, mission_type);
                    }
                }
                ServerEvent::CurrentSet(seq) => {
                    self.set_current_item(seq);
                }
                ServerEvent::PlanRefused {
                    mission_type,
                    error,
                } => self.plan_refused(mission_type, &error),
                ServerEvent::UploadFailed { .. } => {}
            }
        }
        self.flush_mission_tx();
    }

    pub(super) fn flush_mission_tx(&mut self) {
        while let Some(m) = self.missions.gcs.poll_transmit() {
            self.send(Link::Gcs, m);
        }
        while let Some(m) = self.missions.policy.poll_transmit() {
            self.send(Link::Policy, m);
        }
    }

    /// A new flight plan arrived on `from`: parse its gates, copy it to the other link.
    pub(super) fn load_mission_items(&mut self, from: Link, items: Vec<MISSION_ITEM_INT_DATA>) {
        let other = match from {
            Link::Gcs => &mut self.missions.policy,
            Link::Policy => &mut self.missions.gcs,
        };
        other.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone());
        self.missions.running = false;
        self.missions.progress = Progress::new();
        self.missions.steps = Steps::none();
        if items.is_empty() {
            self.missions.mission = None;
            self.missions.gate_items.clear();
            return;
        }
        // Gates are drawn in the local frame, around its origin (the policy link's frame), with
        // relative altitudes above it: on our flat ground the same as above home.
        let raw: Vec<RawItem> = items.iter().map(RawItem::from_mavlink).collect();
        let parsed = mission::items::raw_items_to_mission(self.origin, &raw)
            .and_then(|m| Ok((m, mission::steps::steps(&self.origin, &raw)?)));
        match parsed {
            Ok((m, steps)) => {
                self.missions.gate_items = items
                    .iter()
                    .filter(|it| it.command as u16 == mission::items::CMD_NAV_WAYPOINT)
                    .map(|it| it.seq)
                    .collect();
                let n = m.gates.len();
                self.missions.mission = Some(m);
                let ignored = steps.ignored.len();
                self.missions.steps = steps;
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("Mission loaded: {} items, {n} gates", items.len()),
                );
                if ignored > 0 {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_INFO,
                        &format!(
                            "Mission: {ignored} camera/gimbal/ROI items passed over (no payload)"
                        ),
                    );
                }
            }
            Err(e) => {
                self.missions.mission = None;
                self.missions.gate_items.clear();
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mission not flyable: {e}"),
                );
            }
        }
        self.missions.gcs.set_current(0);
        self.missions.policy.set_current(0);
        self.flush_mission_tx();
    }

    pub(super) fn set_current_item(&mut self, seq: u16) {
        let gate = self.missions.gate_from_item(seq);
        self.missions.progress = Progress::starting_at(gate);
        self.missions.gcs.set_current(seq);
        self.missions.policy.set_current(seq);
        self.flush_mission_tx();
    }

    /// After the last gate: the plan's end (`mission::steps`). PX4 loiters at the end of a
    /// mission without a RETURN_TO_LAUNCH or LAND item; RETURN_TO_LAUNCH switches to Return
    /// mode; LAND lands (at its point) in Mission mode.
    fn end_mission(&mut self) {
        match self.missions.steps.end {
            End::Hold => {
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Mission finished, holding");
                self.set_mode(FlightMode::Hold);
                self.begin_hold();
            }
            End::ReturnToLaunch => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Mission finished, returning",
                );
                self.set_mode(FlightMode::Rtl);
                self.begin_rtl();
            }
            End::Land { at } => {
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Mission finished, landing");
                match at {
                    Some((lat, lon)) => {
                        let p = self.est_state.pos_ned_m;
                        let alt = self.origin.alt_m - p.z;
                        let mut t = self.origin.to_ned(&mission::Geo::new(lat, lon, alt));
                        t.z = p.z;
                        self.nav = Nav::Goto {
                            pos: t,
                            yaw: yaw_of(&self.est_state.att),
                            then: AfterGoto::Land,
                        };
                    }
                    None => self.begin_land(),
                }
            }
        }
    }

    pub(super) fn account_gates(&mut self) {
        let Some(m) = &self.missions.mission else {
            return;
        };
        let p0 = self.prev_pos;
        let p1 = self.state.pos_ned_m;
        // A step can only cross the next gate's rectangle if it ends within the gate's
        // half-diagonal plus the step's length of its centre: skip the exact test otherwise.
        if let Some(g) = m.gates.get(self.missions.progress.next_gate()) {
            let half_diag = 0.5 * (g.width_m * g.width_m + g.height_m * g.height_m).sqrt();
            let reach = half_diag + (p1 - p0).norm() + 0.01;
            if (p1 - g.center_ned_m).norm_squared() > reach * reach {
                return;
            }
        }
        match self.missions.progress.step(m, &p0, &p1) {
            StepOutcome::Passed { index } => {
                // The plan's own speed change at the next gate outdates a commanded one.
                if self
                    .missions
                    .steps
                    .speeds
                    .iter()
                    .any(|(g, _)| *g == index + 1)
                {
                    self.nav_speed_m_s = None;
                }
                self.stats.gates_passed += 1;
                if self.policy_flying {
                    self.stats.gates_passed_by_policy += 1;
                }
                let seq = self
                    .missions
                    .gate_items
                    .get(index)
                    .copied()
                    .unwrap_or(index as u16);
                let n = m.gates.len();
                let who = if self.policy_flying {
                    "policy"
                } else {
                    "own controller"
                };
                let done = index + 1 >= n;
                self.missions.gcs.item_reached(seq);
                self.missions.policy.item_reached(seq);
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("Checkpoint {} of {n} passed ({who})", index + 1),
                );
                if done {
                    self.missions.running = false;
                    self.stats.missions_completed += 1;
                    self.stats.last_mission_time_s =
                        (self.sim_us - self.missions.started_us) as f64 * 1e-6;
                    self.missions
                        .gcs
                        .set_mission_state(MissionState::MISSION_STATE_COMPLETE);
                    self.missions
                        .policy
                        .set_mission_state(MissionState::MISSION_STATE_COMPLETE);
                    let mc = self.missions.gcs.current_message();
                    self.send(Link::Gcs, mc);
                    let mc = self.missions.policy.current_message();
                    self.send(Link::Policy, mc);
                    self.policy_flying = false;
                    self.end_mission();
                } else if let Some(next) = self.missions.gate_items.get(index + 1).copied() {
                    // item_reached already advanced by one item; skip non-gate items.
                    if next != seq + 1 {
                        self.missions.gcs.set_current(next);
                        self.missions.policy.set_current(next);
                    }
                }
                self.flush_mission_tx();
            }
            // Crossing the plane the wrong way or outside the frame is not a pass (assumption
            // 5): the gate stays the next one.
            StepOutcome::WrongWay { .. } | StepOutcome::Missed { .. } | StepOutcome::None => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::super::{COMP_ID, Config};
    use super::*;

    #[test]
    fn own_controller_flies_the_default_mission_through_every_gate() {
        let mut s = Sim::new();
        let world = World::generate(WorldKind::Open, 1);
        let m = world.default_mission().unwrap();
        let mut c = Config::new(
            1,
            Preset::builtin("px4_quad").unwrap(),
            world,
            PX4_SITL_HOME,
        );
        c.noise = SensorNoise::ideal();
        c.mission = Some(m.clone());
        s.v = Vehicle::new(c);
        s.run(0.2);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            s.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let mut t = 0.0;
        while t < 240.0 && s.v.next_gate() < m.gates.len() {
            s.run(1.0);
            t += 1.0;
            assert!(!s.v.crashed(), "crashed at {t} s: {:?}", s.texts());
        }
        assert_eq!(
            s.v.next_gate(),
            m.gates.len(),
            "after {t} s at {:?}",
            s.v.state().pos_ned_m
        );
        assert_eq!(s.v.stats().gates_passed_by_policy, 0);
        eprintln!("mission flown in {t} s, {} gates", s.v.stats().gates_passed);
    }

    #[test]
    fn an_item_maps_to_the_first_gate_at_or_after_it() {
        let mut m = MissionManager::new(1, COMP_ID);
        // Items 0 and 3 are not gates (a takeoff, a speed change).
        m.gate_items = vec![1, 2, 4];
        let gates: Vec<usize> = (0..6).map(|seq| m.gate_from_item(seq)).collect();
        assert_eq!(gates, [0, 0, 1, 2, 2, 3]);
    }

    #[test]
    fn a_mission_loaded_at_start_is_served_on_both_links() {
        let world = World::generate(WorldKind::Open, 1);
        let m = world.default_mission().unwrap();
        let n = mission::mission_to_items(&m).len();
        let mut c = Config::new(
            1,
            Preset::builtin("px4_quad").unwrap(),
            world,
            PX4_SITL_HOME,
        );
        c.mission = Some(m);
        let mut s = Sim::new();
        s.v = Vehicle::new(c);
        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        s.gcs(list.clone());
        s.send(Link::Policy, 1, 191, list);
        let count = |rx: &[MavMessage]| {
            rx.iter().find_map(|m| match m {
                MavMessage::MISSION_COUNT(c) => Some(usize::from(c.count)),
                _ => None,
            })
        };
        assert_eq!(count(&s.gcs_rx), Some(n));
        assert_eq!(count(&s.policy_rx), Some(n));
    }

    #[test]
    fn do_set_mission_current_picks_the_next_item_and_refuses_one_past_the_end() {
        let mut s = Sim::new();
        let mut p = NAN7;
        p[0] = 2.0;
        // No mission yet.
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, p),
            MavResult::MAV_RESULT_DENIED
        );
        let world = World::generate(WorldKind::Open, 1);
        let m = world.default_mission().unwrap();
        let mut c = Config::new(
            1,
            Preset::builtin("px4_quad").unwrap(),
            world,
            PX4_SITL_HOME,
        );
        c.noise = SensorNoise::ideal();
        c.mission = Some(m);
        s.v = Vehicle::new(c);
        s.run(0.2);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, p),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(1.5);
        let current = s.gcs_rx.iter().rev().find_map(|m| match m {
            MavMessage::MISSION_CURRENT(c) => Some(c.seq),
            _ => None,
        });
        assert_eq!(current, Some(2));
        p[0] = 9999.0;
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, p),
            MavResult::MAV_RESULT_DENIED
        );
    }

    /// A plain QGroundControl plan around home, as QGC writes it: TAKEOFF 10 m, a speed of
    /// 3 m/s, three waypoints 10 m up with a camera trigger between them, RETURN_TO_LAUNCH in
    /// MAV_FRAME_MISSION.
    fn qgc_plan(home: &mission::Geo) -> Vec<MISSION_ITEM_INT_DATA> {
        use mission::items::*;
        let at = |n: f64, e: f64| home.from_ned(&nalgebra::Vector3::new(n, e, 0.0));
        let item = |command, frame, p: [f64; 7]| RawItem {
            command,
            frame,
            params: p,
            autocontinue: true,
        };
        let wp = |n, e| {
            let g = at(n, e);
            item(
                CMD_NAV_WAYPOINT,
                FRAME_GLOBAL_RELATIVE_ALT,
                [0.0, 0.0, 0.0, f64::NAN, g.lat_deg, g.lon_deg, 10.0],
            )
        };
        let raw = [
            item(
                CMD_NAV_TAKEOFF,
                FRAME_GLOBAL_RELATIVE_ALT,
                [0.0, 0.0, 0.0, f64::NAN, home.lat_deg, home.lon_deg, 10.0],
            ),
            item(
                CMD_DO_CHANGE_SPEED,
                FRAME_MISSION,
                [1.0, 3.0, -1.0, 0.0, 0.0, 0.0, 0.0],
            ),
            wp(15.0, 0.0),
            item(2000, FRAME_MISSION, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
            wp(30.0, 5.0),
            wp(30.0, 20.0),
            item(CMD_NAV_RETURN_TO_LAUNCH, FRAME_MISSION, [0.0; 7]),
        ];
        raw.iter()
            .enumerate()
            .map(|(i, it)| raw_to_mavlink(i as u16, it))
            .collect()
    }

    #[test]
    fn a_qgc_plan_climbs_to_its_takeoff_height_flies_at_its_speed_and_returns() {
        let mut s = Sim::new();
        s.run(0.5);
        let items = qgc_plan(&s.v.origin());
        s.v.load_mission_items(Link::Gcs, items);
        s.collect();
        assert!(
            s.texts()
                .iter()
                .any(|t| t.contains("1 camera/gimbal/ROI items passed over")),
            "{:?}",
            s.texts()
        );
        assert_eq!(s.v.mission().map(|m| m.gates.len()), Some(3));
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        assert_eq!(
            s.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let (mut top_before_gate, mut fastest) = (0.0f64, 0.0f64);
        let mut t = 0.0;
        while t < 120.0 && s.v.next_gate() < 3 {
            s.run(0.1);
            t += 0.1;
            if s.v.next_gate() == 0 {
                top_before_gate = top_before_gate.max(s.height());
            }
            let v = s.v.state().vel_ned_m_s;
            fastest = fastest.max(v.x.hypot(v.y));
        }
        assert_eq!(s.v.next_gate(), 3, "after {t} s: {:?}", s.texts());
        assert!(
            top_before_gate > 9.5,
            "climbed to {top_before_gate} m, not 10"
        );
        assert!(
            fastest < 3.3 && fastest > 2.0,
            "cruise {fastest} m/s, not 3"
        );
        assert_eq!(s.v.mode(), FlightMode::Rtl);
        let mut t = 0.0;
        while (s.v.armed() || !s.v.landed()) && t < 200.0 {
            s.run(1.0);
            t += 1.0;
        }
        let p = s.v.state().pos_ned_m;
        assert!(s.v.landed() && !s.v.armed(), "at {p:?}: {:?}", s.texts());
        assert!(p.xy().norm() < 1.0, "landed at {p:?}");
    }
}
