//! The link state machine driven by hand-made messages and a hand-advanced clock; the vehicle's
//! side of the mission protocol is the mission crate's real `MissionServer`.

use super::*;

use crate::contract::OBS_SLOTS;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_INT_DATA, MavMissionType, MissionState,
};
use mavlink::dialects::common::{
    HilActuatorControlsFlags, MavAutopilot, MavModeFlag, MavState, MavType,
};
use mission::items::CMD_NAV_WAYPOINT;
use mission::items::{CMD_NAV_TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT, RawItem, raw_to_mavlink};
use mission::protocol::MissionServer;
use nalgebra::Vector3;

const S: u8 = 1;
const HOME: Geo = mission::PX4_SITL_HOME;

fn cfg(lockstep: bool) -> LinkConfig {
    LinkConfig {
        sysid: S,
        rate_hz: 100.0,
        lockstep,
        policy_name: "test.onnx".into(),
        expect: None,
        allow_mismatch: false,
        obs_stack: 1,
    }
}

fn vehicle_header() -> MavHeader {
    MavHeader {
        system_id: S.into(),
        component_id: VEHICLE_COMPID,
        sequence: 0,
    }
}

/// Returns a given action whatever it sees; keeps the newest observation of each input, and
/// the whole inputs.
struct Fixed {
    action: [f32; ACT_DIM],
    seen: Vec<[f32; OBS_DIM]>,
    inputs: Vec<Vec<f32>>,
}

impl Actor for Fixed {
    fn act(&mut self, obs: &[f32]) -> Result<[f32; ACT_DIM], RuntimeError> {
        let newest: [f32; OBS_DIM] = obs[obs.len() - OBS_DIM..].try_into().unwrap();
        self.seen.push(newest);
        self.inputs.push(obs.to_vec());
        Ok(self.action)
    }
}

fn fixed(action: [f32; ACT_DIM]) -> Fixed {
    Fixed {
        action,
        seen: Vec::new(),
        inputs: Vec::new(),
    }
}

/// Fails every inference.
struct Broken;

impl Actor for Broken {
    fn act(&mut self, _: &[f32]) -> Result<[f32; ACT_DIM], RuntimeError> {
        Err(RuntimeError::Ort {
            context: "run".into(),
            message: "test failure".into(),
        })
    }
}

fn raw_waypoint(north_m: f64, east_m: f64, alt_m: f64, yaw_deg: f64) -> RawItem {
    let geo = HOME.from_ned(&Vector3::new(north_m, east_m, 0.0));
    RawItem {
        command: CMD_NAV_WAYPOINT,
        frame: FRAME_GLOBAL_RELATIVE_ALT,
        params: [0.0, 1.5, 1.0, yaw_deg, geo.lat_deg, geo.lon_deg, alt_m],
        autocontinue: true,
    }
}

fn items(raw: &[RawItem]) -> Vec<MISSION_ITEM_INT_DATA> {
    raw.iter()
        .enumerate()
        .map(|(i, r)| raw_to_mavlink(i as u16, r))
        .collect()
}

/// Two gates: 10 m north at 5 m facing north, then 10 m north 10 m east at 6 m facing east.
fn two_gates() -> Vec<MISSION_ITEM_INT_DATA> {
    items(&[
        raw_waypoint(10.0, 0.0, 5.0, 0.0),
        raw_waypoint(10.0, 10.0, 6.0, 90.0),
    ])
}

fn home_msg(home: Geo) -> MavMessage {
    MavMessage::HOME_POSITION(policy_wire::home::encode(&home, 0))
}

/// A level, still vehicle at `ned` around HOME (drifting 1 m/s north, 0.5 m/s west).
fn state_msg(time_usec: u64, ned: [f64; 3]) -> MavMessage {
    MavMessage::HIL_STATE_QUATERNION(policy_wire::state::encode(
        &HOME,
        &policy_wire::VehicleState {
            time_us: time_usec,
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            omega_frd_rad_s: [0.0; 3],
            pos_ned_m: ned,
            vel_ned_m_s: [1.0, -0.5, 0.0],
            specific_force_frd_m_s2: [0.0, 0.0, -policy_wire::units::STANDARD_GRAVITY_M_S2],
        },
    ))
}

fn vehicle_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        // PX4's AUTO (4) sub mode EXTERNAL1 (11), "Neural Control": the mode a policy flies in.
        custom_mode: (4 << 16) | (11 << 24),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// The vehicle end: a real mission server; everything the link sends reaches it.
struct Vehicle {
    server: MissionServer,
    from_link: Vec<MavMessage>,
}

impl Vehicle {
    fn new(items: Vec<MISSION_ITEM_INT_DATA>) -> Self {
        let mut server = MissionServer::new(S, VEHICLE_COMPID);
        server.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items);
        while server.poll_transmit().is_some() {}
        Vehicle {
            server,
            from_link: Vec::new(),
        }
    }

    /// Moves messages both ways until neither side has anything to say.
    fn pump(&mut self, now_ms: u64, link: &mut PolicyLink) {
        loop {
            let mut moved = false;
            while let Some(m) = link.poll_transmit() {
                moved = true;
                self.server.handle_message(now_ms, S, AUTOPILOT_COMPID, &m);
                self.from_link.push(m);
            }
            while let Some(m) = self.server.poll_transmit() {
                moved = true;
                link.handle_message(now_ms, &vehicle_header(), &m);
            }
            if !moved {
                break;
            }
        }
    }

    fn send(&mut self, now_ms: u64, link: &mut PolicyLink, msg: MavMessage) {
        link.handle_message(now_ms, &vehicle_header(), &msg);
        self.pump(now_ms, link);
    }

    fn statustexts(&self) -> Vec<String> {
        self.from_link
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect()
    }
}

/// A link that has a home, the two-gate mission (current item 0) and is ready for states.
fn ready(lockstep: bool) -> (PolicyLink, Vehicle) {
    let mut link = PolicyLink::new(cfg(lockstep));
    let mut v = Vehicle::new(two_gates());
    link.handle_timeout(0);
    v.pump(0, &mut link);
    v.send(1, &mut link, home_msg(HOME));
    let current = v.server.current_message();
    v.send(2, &mut link, current);
    assert_eq!(link.gate_count(), Some(2), "{:?}", v.statustexts());
    (link, v)
}

fn slot(name: &str) -> usize {
    OBS_SLOTS.iter().position(|s| *s == name).unwrap()
}

#[test]
fn start_sends_interval_request_then_heartbeat_and_greets_the_vehicle() {
    let mut link = PolicyLink::new(cfg(false));
    assert_eq!(
        link.poll_transmit(),
        None,
        "nothing before the first timeout"
    );
    link.handle_timeout(0);
    let sent: Vec<MavMessage> = std::iter::from_fn(|| link.poll_transmit()).collect();
    // The interval request first: a lockstep vehicle starts its clock when it first hears
    // the autopilot and must stream at the policy's rate from its first state on.
    let MavMessage::COMMAND_LONG(c) = &sent[0] else {
        panic!("{sent:?}")
    };
    assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    assert_eq!(c.param1, 115.0);
    assert_eq!(c.param2, 10_000.0, "1e6 / 100 Hz us");
    assert_eq!((c.target_system, c.target_component), (S, VEHICLE_COMPID));
    let MavMessage::HEARTBEAT(h) = &sent[1] else {
        panic!("{sent:?}")
    };
    assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
    assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
    assert_eq!(sent.len(), 2);
    assert_eq!(link.header().component_id, 191);
    // First contact: the start text, once.
    link.handle_message(5, &vehicle_header(), &vehicle_heartbeat());
    link.handle_message(6, &vehicle_header(), &vehicle_heartbeat());
    let sent: Vec<MavMessage> = std::iter::from_fn(|| link.poll_transmit()).collect();
    assert_eq!(sent.len(), 1, "{sent:?}");
    let MavMessage::STATUSTEXT(t) = &sent[0] else {
        panic!("{sent:?}")
    };
    assert_eq!(
        t.text.to_str().unwrap(),
        "autopilot: policy test.onnx loaded, 100 Hz"
    );
    assert_eq!(t.severity, MavSeverity::MAV_SEVERITY_INFO);
    assert_eq!(
        link.poll_log().as_deref(),
        Some("autopilot: policy test.onnx loaded, 100 Hz")
    );
}

#[test]
fn heartbeat_at_1_hz_and_interval_retried_until_acked() {
    let mut link = PolicyLink::new(cfg(false));
    let mut heartbeats = 0;
    let mut requests = Vec::new();
    let mut t = 0;
    while t <= 5000 {
        link.handle_timeout(t);
        while let Some(m) = link.poll_transmit() {
            match m {
                MavMessage::HEARTBEAT(_) => heartbeats += 1,
                MavMessage::COMMAND_LONG(_) => requests.push(t),
                _ => {}
            }
        }
        if t == 450 {
            // The vehicle is heard, but does not answer the request yet.
            link.handle_message(t, &vehicle_header(), &vehicle_heartbeat());
        }
        if t == 2200 {
            link.handle_message(t, &vehicle_header(), &interval_ack());
            // States flow from now on.
            link.handle_message(t, &vehicle_header(), &state_msg(1, [0.0; 3]));
        }
        if t > 2200 && t % 100 == 0 {
            link.handle_message(t, &vehicle_header(), &state_msg(t * 1000, [0.0; 3]));
        }
        t += 10;
    }
    assert_eq!(heartbeats, 6, "0, 1, ..., 5 s");
    assert_eq!(
        requests,
        [0, 100, 200, 300, 400, 500, 1500],
        "every {FIRST_CONTACT_RETRY_MS} ms until the vehicle is heard (450 ms; the timer set \
         before it runs out at 500), then every {INTERVAL_RETRY_MS} ms; acked at 2.2 s"
    );
}

#[test]
fn no_command_before_state_home_and_mission() {
    let mut link = PolicyLink::new(cfg(true));
    let mut v = Vehicle::new(two_gates());
    let mut actor = fixed([0.0; 4]);
    link.handle_timeout(0);
    v.pump(0, &mut link);
    assert_eq!(link.waiting(0), Some(Waiting::State));
    v.send(1, &mut link, state_msg(1000, [0.0, 0.0, -1.0]));
    assert_eq!(link.waiting(1), Some(Waiting::Home));
    assert!(link.tick(1, &mut actor).is_none());
    v.send(2, &mut link, home_msg(HOME));
    assert_eq!(link.waiting(2), Some(Waiting::Mission));
    assert!(link.tick(2, &mut actor).is_none());
    assert!(actor.seen.is_empty(), "no inference while waiting");
    // MISSION_CURRENT starts the download; the real server answers it.
    let current = v.server.current_message();
    v.send(3, &mut link, current);
    assert!(
        v.from_link
            .iter()
            .any(|m| matches!(m, MavMessage::MISSION_REQUEST_LIST(_)))
    );
    assert_eq!(link.gate_count(), Some(2));
    assert_eq!(link.current_gate(), Some(0));
    assert!(
        v.statustexts()
            .iter()
            .any(|t| t == "autopilot: mission of 2 items, 2 gates"),
        "{:?}",
        v.statustexts()
    );
    assert_eq!(link.waiting(3), None);
    assert!(link.tick(3, &mut actor).is_some());
}

#[test]
fn lockstep_answers_each_state_once_echoing_its_time() {
    let (mut link, mut v) = ready(true);
    let mut actor = fixed([-1.0, 0.0, 0.5, 1.0]);
    v.send(10, &mut link, state_msg(4_000, [0.0, 0.0, -5.0]));
    let out = link.tick(10, &mut actor).expect("a command");
    assert_eq!(out.command.time_usec, 4_000);
    assert_eq!(&out.command.controls[..4], &[0.0, 0.5, 0.75, 1.0]);
    assert!(out.command.controls[4..].iter().all(|c| *c == 0.0));
    assert_eq!(
        out.command.flags,
        HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    );
    assert_eq!(
        out.command.mode,
        MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    );
    assert!(!out.check.is_fault());
    assert!(link.tick(11, &mut actor).is_none(), "one answer per state");
    v.send(12, &mut link, state_msg(8_000, [0.0, 0.0, -5.0]));
    assert_eq!(link.tick(12, &mut actor).unwrap().command.time_usec, 8_000);
    assert_eq!(link.counters().ticks, 2);
    assert_eq!(link.counters().states_received, 2);
    // The last action goes into the next observation.
    let last = &actor.seen[1][slot("last_action_0")..slot("last_action_0") + 4];
    assert_eq!(last, &[-1.0, 0.0, 0.5, 1.0]);
}

#[test]
fn a_stacked_policy_sees_its_last_observations_oldest_first_and_a_gap_restarts_them() {
    let mut link = PolicyLink::new(LinkConfig {
        obs_stack: 3,
        ..cfg(true)
    });
    let mut v = Vehicle::new(two_gates());
    link.handle_timeout(0);
    v.pump(0, &mut link);
    v.send(1, &mut link, home_msg(HOME));
    let current = v.server.current_message();
    v.send(2, &mut link, current);
    let mut actor = fixed([0.0; 4]);
    // 100 Hz states, the vehicle 1 m lower each tick.
    for k in 0..4u64 {
        v.send(
            10 + k,
            &mut link,
            state_msg(10_000 * (k + 1), [0.0, 0.0, -(k as f64) - 1.0]),
        );
        link.tick(10 + k, &mut actor).expect("a command");
    }
    let dz = slot("gate_rel_g_z");
    let frames = |input: &[f32]| -> Vec<f32> { input.chunks(OBS_DIM).map(|f| f[dz]).collect() };
    for input in &actor.inputs {
        assert_eq!(input.len(), 3 * OBS_DIM);
    }
    // The gate is at 5 m: the vehicle 1, 2, 3, 4 m up is 4, 3, 2, 1 m below it.
    assert_eq!(
        frames(&actor.inputs[0]),
        [-4.0, -4.0, -4.0],
        "a start fills every frame"
    );
    assert_eq!(frames(&actor.inputs[1]), [-4.0, -4.0, -3.0]);
    assert_eq!(frames(&actor.inputs[3]), [-3.0, -2.0, -1.0], "oldest first");
    assert_eq!(&actor.inputs[3][2 * OBS_DIM..], &actor.seen[3][..]);
    assert_eq!(link.policy_input(), &actor.inputs[3][..]);
    // A state 50 ms after the last (more than STACK_GAP_PERIODS periods): a new start.
    v.send(20, &mut link, state_msg(90_000, [0.0, 0.0, -5.0]));
    link.tick(20, &mut actor).expect("a command");
    assert_eq!(frames(&actor.inputs[4]), [0.0, 0.0, 0.0]);
}

#[test]
fn observation_uses_home_relative_state_and_current_gate() {
    let (mut link, mut v) = ready(true);
    let mut actor = fixed([0.0; 4]);
    // Vehicle 1 m above home; gate 0 is 10 m north at 5 m altitude, facing north.
    v.send(10, &mut link, state_msg(1, [0.0, 0.0, -1.0]));
    link.tick(10, &mut actor).unwrap();
    let o = actor.seen[0];
    assert!((o[slot("gate_rel_g_x")] - 10.0).abs() < 0.05, "{o:?}");
    assert!(o[slot("gate_rel_g_y")].abs() < 0.05);
    assert!((o[slot("gate_rel_g_z")] + 4.0).abs() < 0.05);
    assert!((o[slot("vel_g_x")] - 1.0).abs() < 1e-6, "vx 100 cm/s");
    assert!((o[slot("vel_g_y")] + 0.5).abs() < 1e-6);
    assert_eq!(o[slot("gate_width")], 3.0, "param2 = half width");
    assert_eq!(o[slot("gate_height")], 2.0, "param3 = half height");
    // Next gate: 10 m north, 10 m east, 5 m higher than the vehicle.
    assert!((o[slot("next_rel_g_x")] - 10.0).abs() < 0.05);
    assert!((o[slot("next_rel_g_y")] - 10.0).abs() < 0.05);
    assert!(
        (o[slot("next_normal_g_y")] - 1.0).abs() < 1e-5,
        "faces east"
    );

    // MISSION_CURRENT moves on: gate 1 is current and, being the last, also the next.
    v.server.set_current(1);
    v.pump(11, &mut link);
    assert_eq!(link.current_gate(), Some(1));
    v.send(12, &mut link, state_msg(2, [0.0, 0.0, -1.0]));
    link.tick(12, &mut actor).unwrap();
    let o = actor.seen[1];
    // In gate 1's heading frame (facing east): 10 m east = +x, 10 m north = -y.
    assert!((o[slot("gate_rel_g_x")] - 10.0).abs() < 0.05, "{o:?}");
    assert!((o[slot("gate_rel_g_y")] + 10.0).abs() < 0.05);
    assert_eq!(
        o[slot("gate_rel_g_x")..slot("gate_rel_g_x") + 3],
        o[slot("next_rel_g_x")..slot("next_rel_g_x") + 3]
    );
    assert!(!v.statustexts().is_empty());
}

#[test]
fn a_state_is_answered_for_the_gate_current_when_it_arrived() {
    let (mut link, mut v) = ready(true);
    let mut actor = fixed([0.0; 4]);
    // The state, then MISSION_CURRENT moving on (a gate passed in the step after the state),
    // both read before the tick: the answer is still for gate 0, 10 m north.
    v.send(10, &mut link, state_msg(1, [0.0, 0.0, -1.0]));
    v.server.set_current(1);
    v.pump(11, &mut link);
    assert_eq!(link.current_gate(), Some(1));
    link.tick(12, &mut actor).unwrap();
    let o = actor.seen[0];
    assert!((o[slot("gate_rel_g_x")] - 10.0).abs() < 0.05, "{o:?}");
    assert!(o[slot("gate_rel_g_y")].abs() < 0.05, "{o:?}");
    // The next state is answered for gate 1 (facing east: 10 m east = +x, 10 m north = -y).
    v.send(13, &mut link, state_msg(2, [0.0, 0.0, -1.0]));
    link.tick(14, &mut actor).unwrap();
    let o = actor.seen[1];
    assert!((o[slot("gate_rel_g_x")] - 10.0).abs() < 0.05, "{o:?}");
    assert!((o[slot("gate_rel_g_y")] + 10.0).abs() < 0.05, "{o:?}");
}

#[test]
fn non_waypoint_items_map_to_the_following_gate() {
    let mut takeoff = raw_waypoint(0.0, 0.0, 3.0, 0.0);
    takeoff.command = CMD_NAV_TAKEOFF;
    let plan = items(&[takeoff, raw_waypoint(10.0, 0.0, 5.0, 0.0)]);
    let mut link = PolicyLink::new(cfg(true));
    let mut v = Vehicle::new(plan);
    link.handle_timeout(0);
    v.send(1, &mut link, home_msg(HOME));
    let current = v.server.current_message();
    v.send(2, &mut link, current);
    assert_eq!(link.gate_count(), Some(1));
    assert_eq!(
        link.current_gate(),
        Some(0),
        "take-off item flies to gate 0"
    );
}

#[test]
fn new_mission_is_downloaded_when_total_or_id_changes() {
    let (mut link, mut v) = ready(true);
    let three = items(&[
        raw_waypoint(5.0, 0.0, 5.0, 0.0),
        raw_waypoint(10.0, 0.0, 5.0, 0.0),
        raw_waypoint(15.0, 0.0, 5.0, 0.0),
    ]);
    v.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, three);
    v.pump(20, &mut link);
    let current = v.server.current_message();
    v.send(21, &mut link, current);
    assert_eq!(link.gate_count(), Some(3));
    assert_eq!(link.counters().missions_loaded, 2);
    // Same total, other items: the mission id changes, so it is downloaded again.
    let moved = items(&[
        raw_waypoint(6.0, 0.0, 5.0, 0.0),
        raw_waypoint(11.0, 0.0, 5.0, 0.0),
        raw_waypoint(16.0, 0.0, 5.0, 0.0),
    ]);
    v.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, moved);
    let current = v.server.current_message();
    v.send(22, &mut link, current);
    assert_eq!(link.counters().missions_loaded, 3);
    // An unchanged MISSION_CURRENT does not download again.
    let current = v.server.current_message();
    v.send(23, &mut link, current);
    assert_eq!(link.counters().missions_loaded, 3);
}

#[test]
fn nan_and_huge_outputs_are_clamped_counted_and_a_run_stops_the_stream() {
    let (mut link, mut v) = ready(true);
    let mut actor = fixed([f32::NAN, 1e9, -1e9, f32::INFINITY]);
    for k in 0..(FAULT_RUN_LIMIT as u64 - 1) {
        v.send(
            10 + k,
            &mut link,
            state_msg(1000 * (k + 1), [0.0, 0.0, -2.0]),
        );
        let out = link.tick(10 + k, &mut actor).expect("clamped command");
        for c in &out.command.controls[..4] {
            assert!((0.0..=1.0).contains(c), "{c}");
        }
        assert_eq!(out.check.non_finite, 2);
        assert_eq!(out.check.out_of_range, 2);
    }
    assert!(!link.is_stopped());
    v.send(99, &mut link, state_msg(999_000, [0.0, 0.0, -2.0]));
    assert!(link.tick(99, &mut actor).is_none(), "the 10th stops it");
    assert!(link.is_stopped());
    assert_eq!(link.waiting(100), Some(Waiting::Stopped));
    assert_eq!(link.counters().faults, FAULT_RUN_LIMIT as u64);
    assert_eq!(link.counters().ticks, FAULT_RUN_LIMIT as u64 - 1);
    v.pump(100, &mut link);
    let texts = v.statustexts();
    assert!(
        texts
            .iter()
            .any(|t| t == "autopilot: 10 faults in a row, commands stopped"),
        "{texts:?}"
    );
    assert_eq!(
        texts
            .iter()
            .filter(|t| t.contains("fault: 2 NaN/inf, 2 out of range"))
            .count(),
        1,
        "fault texts are rate-limited: {texts:?}"
    );
    // Even a good policy does not restart the stream.
    v.send(101, &mut link, state_msg(1_000_000, [0.0, 0.0, -2.0]));
    assert!(link.tick(101, &mut fixed([0.0; 4])).is_none());
}

#[test]
fn a_good_tick_resets_the_fault_run() {
    let (mut link, mut v) = ready(true);
    let mut t = 0;
    for round in 0..3 {
        for _ in 0..(FAULT_RUN_LIMIT - 1) {
            t += 1;
            v.send(t, &mut link, state_msg(t * 1000, [0.0; 3]));
            assert!(
                link.tick(t, &mut fixed([2.0; 4])).is_some(),
                "round {round}"
            );
        }
        t += 1;
        v.send(t, &mut link, state_msg(t * 1000, [0.0; 3]));
        assert!(link.tick(t, &mut fixed([0.1; 4])).is_some());
    }
    assert!(!link.is_stopped());
    assert_eq!(link.counters().faults, 3 * (FAULT_RUN_LIMIT as u64 - 1));
}

#[test]
fn failed_inference_holds_the_last_action_and_counts_as_fault() {
    let (mut link, mut v) = ready(true);
    v.send(10, &mut link, state_msg(1, [0.0; 3]));
    link.tick(10, &mut fixed([0.5; 4])).unwrap();
    v.send(11, &mut link, state_msg(2, [0.0; 3]));
    let out = link.tick(11, &mut Broken).unwrap();
    assert_eq!(&out.command.controls[..4], &[0.75; 4]);
    assert!(out.check.is_fault());
    assert_eq!(link.counters().inference_errors, 1);
}

#[test]
fn real_time_mode_does_not_act_on_stale_or_answered_states() {
    let (mut link, mut v) = ready(false);
    let mut actor = fixed([0.0; 4]);
    v.send(10, &mut link, state_msg(5, [0.0; 3]));
    let out = link.tick(10, &mut actor).unwrap();
    assert_eq!(out.command.flags, HilActuatorControlsFlags::empty());
    assert!(link.tick(20, &mut actor).is_none(), "no new state");
    assert_eq!(link.waiting(20), Some(Waiting::State));
    v.send(30, &mut link, state_msg(6, [0.0; 3]));
    assert_eq!(
        link.waiting(30 + STALE_STATE_MS + 1),
        Some(Waiting::StaleState)
    );
    assert!(link.tick(30 + STALE_STATE_MS + 1, &mut actor).is_none());
    assert!(link.tick(31, &mut actor).is_some());
}

#[test]
fn other_systems_are_ignored_and_a_silent_vehicle_is_lost() {
    let mut link = PolicyLink::new(cfg(true));
    link.handle_timeout(0);
    let other = MavHeader {
        system_id: 7,
        component_id: 1,
        sequence: 0,
    };
    link.handle_message(5, &other, &state_msg(1, [0.0; 3]));
    link.handle_message(5, &other, &home_msg(HOME));
    assert_eq!(link.counters().states_received, 0);
    assert_eq!(link.home(), None);
    assert_eq!(link.counters().ignored, 2);
    assert!(!link.vehicle_lost(10_000), "never seen: not lost");
    link.handle_message(100, &vehicle_header(), &vehicle_heartbeat());
    assert_eq!(
        link.vehicle_heartbeat().map(|h| h.custom_mode),
        Some((4 << 16) | (11 << 24))
    );
    assert!(!link.vehicle_lost(100 + VEHICLE_TIMEOUT_MS - 1));
    assert!(link.vehicle_lost(100 + VEHICLE_TIMEOUT_MS));
    assert!(link.poll_timeout() <= 100 + VEHICLE_TIMEOUT_MS);
}

#[test]
fn invalid_home_is_ignored_and_a_refused_mission_is_reported() {
    let mut link = PolicyLink::new(cfg(true));
    link.handle_timeout(0);
    link.handle_message(1, &vehicle_header(), &home_msg(Geo::new(95.0, 0.0, 0.0)));
    assert_eq!(link.home(), None);
    // A waypoint below ground is refused by items_to_mission.
    let mut v = Vehicle::new(items(&[raw_waypoint(10.0, 0.0, -5.0, 0.0)]));
    v.send(2, &mut link, home_msg(HOME));
    let current = v.server.current_message();
    v.send(3, &mut link, current);
    assert_eq!(link.gate_count(), None);
    assert_eq!(link.waiting(3), Some(Waiting::State));
    assert!(
        v.statustexts()
            .iter()
            .any(|t| t.starts_with("autopilot: mission refused: item 0")),
        "{:?}",
        v.statustexts()
    );
}

#[test]
fn download_retries_after_a_timeout() {
    let mut link = PolicyLink::new(cfg(true));
    link.handle_timeout(0);
    link.handle_message(
        1,
        &vehicle_header(),
        &MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: 0,
            total: 2,
            mission_state: MissionState::MISSION_STATE_ACTIVE,
            mission_mode: 0,
            mission_id: 42,
            fence_id: 0,
            rally_points_id: 0,
        }),
    );
    let mut lists = 0;
    let mut failed = false;
    let mut t = 1;
    // Nobody answers: 1 + 5 retries at 1.5 s, failure, a new attempt 2 s later.
    while t < 14_000 {
        link.handle_timeout(t);
        while let Some(m) = link.poll_transmit() {
            match m {
                MavMessage::MISSION_REQUEST_LIST(_) => lists += 1,
                MavMessage::STATUSTEXT(s) => {
                    failed |= s.text.to_str().unwrap().contains("mission download failed")
                }
                _ => {}
            }
        }
        // Keep the vehicle "alive" with heartbeats so the test is about the mission only.
        if t % 500 == 0 {
            link.handle_message(t, &vehicle_header(), &vehicle_heartbeat());
        }
        t += 50;
    }
    assert!(failed);
    assert!(lists >= 7, "{lists}");
}

#[test]
fn statustext_is_cut_at_50_bytes_on_a_char_boundary() {
    let MavMessage::STATUSTEXT(t) = statustext(MavSeverity::MAV_SEVERITY_INFO, &"é".repeat(40))
    else {
        unreachable!()
    };
    assert_eq!(t.text.to_str().unwrap(), "é".repeat(25));
}

/// The releases the link sent, by the `time_usec` they answer.
fn releases(v: &Vehicle) -> Vec<u64> {
    v.from_link
        .iter()
        .filter_map(|m| match m {
            MavMessage::HIL_ACTUATOR_CONTROLS(c) if policy_wire::actuator::is_release(c) => {
                Some(c.time_usec)
            }
            _ => None,
        })
        .collect()
}

/// Issue 16: a failing policy kept control about 1.15 s (tilt 73 degrees) because the
/// autopilot went silent and the vehicle waited its offboard-loss timeout. Now the tick that
/// stops the stream, and every state after it, is answered with a release.
#[test]
fn a_failing_policy_tells_the_vehicle_at_once_with_a_release() {
    let (mut link, mut v) = ready(true);
    let mut actor = fixed([f32::NAN; 4]);
    let mut flown = 0;
    for k in 0..u64::from(FAULT_RUN_LIMIT) {
        v.send(
            10 + k,
            &mut link,
            state_msg(1000 * (k + 1), [0.0, 0.0, -2.0]),
        );
        flown += usize::from(link.tick(10 + k, &mut actor).is_some());
    }
    assert_eq!(flown, FAULT_RUN_LIMIT as usize - 1);
    assert!(link.is_stopped());
    v.pump(50, &mut link);
    let stop_t = 1000 * u64::from(FAULT_RUN_LIMIT);
    assert_eq!(
        releases(&v),
        [stop_t],
        "the stopping tick answers with a release"
    );
    // Later states: each answered with a release, never with a command.
    v.send(60, &mut link, state_msg(stop_t + 1000, [0.0, 0.0, -2.0]));
    v.send(61, &mut link, state_msg(stop_t + 2000, [0.0, 0.0, -2.0]));
    assert!(link.tick(62, &mut fixed([0.0; 4])).is_none());
    v.pump(62, &mut link);
    assert_eq!(releases(&v), [stop_t, stop_t + 1000, stop_t + 2000]);
    assert_eq!(link.counters().releases, 3);
}

/// Issue 16: non-finite states were flown on without counting as faults (the observation
/// replaced the values and the policy's output was sent as a good command).
#[test]
fn non_finite_states_are_faults_and_not_flown_on() {
    let (mut link, mut v) = ready(true);
    let mut good = fixed([0.5; 4]);
    v.send(10, &mut link, state_msg(1000, [0.0, 0.0, -2.0]));
    let first = link.tick(10, &mut good).unwrap();
    assert!(!first.check.is_fault());
    let mut nan_state = state_msg(2000, [0.0, 0.0, -2.0]);
    if let MavMessage::HIL_STATE_QUATERNION(s) = &mut nan_state {
        s.rollspeed = f32::NAN;
        s.attitude_quaternion = [f32::NAN; 4];
    }
    v.send(11, &mut link, nan_state.clone());
    // A policy that would answer full throttle is not asked: the last action is held.
    let out = link.tick(11, &mut fixed([1.0; 4])).unwrap();
    assert!(out.check.is_fault());
    assert_eq!(&out.command.controls[..4], &first.command.controls[..4]);
    assert_eq!(link.counters().bad_states, 1);
    assert_eq!(link.counters().faults, 1);
    v.pump(12, &mut link);
    assert!(
        v.statustexts()
            .iter()
            .any(|t| t == "autopilot: fault: non-finite state"),
        "{:?}",
        v.statustexts()
    );
    // A run of them stops the stream with a release, as any other fault run does.
    for k in 2..=u64::from(FAULT_RUN_LIMIT) {
        let mut m = nan_state.clone();
        if let MavMessage::HIL_STATE_QUATERNION(s) = &mut m {
            s.time_usec = 1000 * (k + 1);
        }
        v.send(10 + k, &mut link, m);
        let _ = link.tick(10 + k, &mut good);
    }
    assert!(link.is_stopped());
    v.pump(40, &mut link);
    assert_eq!(releases(&v).len(), 1);
}

// ------------------------------------------------------------------------------------------
// The handshake (issue 17): the vehicle's airframe checked before the first command.
// ------------------------------------------------------------------------------------------

/// The link's model: an old one (preset, rate, rotor limits), as the shipped uav.onnx.
fn checked_cfg(allow_mismatch: bool) -> LinkConfig {
    LinkConfig {
        expect: Some(ModelMetadata::new("px4_quad", 100.0, 150.0, 1000.0)),
        allow_mismatch,
        obs_stack: 1,
        ..cfg(true)
    }
}

fn airframe(id: i32, mass_kg: f64, w_min: f64, w_max: f64) -> policy_wire::airframe::Airframe {
    policy_wire::airframe::Airframe {
        airframe_id: id,
        mass_kg,
        inertia_kg_m2: [0.02, 0.02, 0.04],
        rotor_thrust_max_n: 8.5,
        rotor_torque_max_nm: 0.14,
        arm_roll_m: 0.174,
        arm_pitch_m: 0.174,
        motor_time_constant_s: 0.0125,
        rotor_speed_min_rad_s: [w_min; 4],
        rotor_speed_max_rad_s: [w_max; 4],
    }
}

fn interval_ack() -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        result: MavResult::MAV_RESULT_ACCEPTED,
        progress: 0,
        result_param2: 0,
        target_system: S,
        target_component: AUTOPILOT_COMPID,
    })
}

/// Answers every handshake request the link sent since `*seen` as a vehicle of `airframe`
/// (None: one that knows none of the parameters, as a PX4 without SIH) streaming at
/// `interval_us`.
fn answer_requests(
    v: &mut Vehicle,
    link: &mut PolicyLink,
    now_ms: u64,
    seen: &mut usize,
    airframe: Option<&policy_wire::airframe::Airframe>,
    interval_us: i32,
) {
    let params: std::collections::BTreeMap<&str, f64> = airframe
        .map(|a| a.to_params().into_iter().collect())
        .unwrap_or_default();
    let asked: Vec<MavMessage> = v.from_link[*seen..].to_vec();
    *seen = v.from_link.len();
    for m in asked {
        match m {
            MavMessage::PARAM_REQUEST_READ(r) => {
                let name = r.param_id.to_str().unwrap().to_string();
                let Some(&x) = params.get(name.as_str()) else {
                    continue;
                };
                let int = policy_wire::airframe::is_int(&name).unwrap();
                v.send(
                    now_ms,
                    link,
                    MavMessage::PARAM_VALUE(mavlink::dialects::common::PARAM_VALUE_DATA {
                        param_value: if int {
                            f32::from_bits(x as i32 as u32)
                        } else {
                            x as f32
                        },
                        param_count: 200,
                        param_index: 0,
                        param_id: name.as_str().into(),
                        param_type: if int {
                            mavlink::dialects::common::MavParamType::MAV_PARAM_TYPE_INT32
                        } else {
                            mavlink::dialects::common::MavParamType::MAV_PARAM_TYPE_REAL32
                        },
                    }),
                );
            }
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                v.send(
                    now_ms,
                    link,
                    MavMessage::MESSAGE_INTERVAL(
                        mavlink::dialects::common::MESSAGE_INTERVAL_DATA {
                            interval_us,
                            message_id: c.param2 as u16,
                        },
                    ),
                );
            }
            _ => {}
        }
    }
}

/// A checked link with home, mission and a state, whose vehicle answers as `airframe`; the
/// clock runs to `until_ms` in 10 ms steps.
fn handshake_with(
    cfg: LinkConfig,
    airframe: Option<&policy_wire::airframe::Airframe>,
    until_ms: u64,
) -> (PolicyLink, Vehicle) {
    let mut link = PolicyLink::new(cfg);
    let mut v = Vehicle::new(two_gates());
    let mut seen = 0;
    link.handle_timeout(0);
    v.pump(0, &mut link);
    v.send(1, &mut link, vehicle_heartbeat());
    v.send(1, &mut link, interval_ack());
    v.send(1, &mut link, home_msg(HOME));
    let current = v.server.current_message();
    v.send(2, &mut link, current);
    v.send(2, &mut link, state_msg(1_000, [0.0, 0.0, -1.0]));
    let mut t = 2;
    while t <= until_ms {
        if t >= link.poll_timeout() {
            link.handle_timeout(t);
            v.pump(t, &mut link);
        }
        answer_requests(&mut v, &mut link, t, &mut seen, airframe, 10_000);
        t += 10;
    }
    (link, v)
}

fn commands_sent(v: &Vehicle) -> usize {
    v.from_link
        .iter()
        .filter(|m| matches!(m, MavMessage::HIL_ACTUATOR_CONTROLS(_)))
        .count()
}

#[test]
fn no_command_until_the_vehicle_has_described_itself_then_the_same_airframe_flies() {
    let x500 = airframe(4001, 2.0643, 150.0, 1000.0);
    let mut actor = fixed([0.0; 4]);
    // Nothing answered yet: the link waits for the handshake, however ready otherwise.
    let (mut link, _) = handshake_with(checked_cfg(false), None, 2);
    assert_eq!(link.waiting(2), Some(Waiting::Handshake));
    assert!(link.tick(2, &mut actor).is_none());
    assert!(actor.seen.is_empty());
    assert_eq!(link.poll_verdict(), None);
    // The x500 answers: it flies.
    let (mut link, v) = handshake_with(checked_cfg(false), Some(&x500), 50);
    assert_eq!(link.verdict(), &Verdict::Passed);
    assert_eq!(link.poll_verdict(), Some(&Verdict::Passed));
    assert_eq!(link.poll_verdict(), None, "told once");
    assert_eq!(link.waiting(50), None);
    assert!(link.tick(50, &mut actor).is_some());
    // Every parameter was asked for by name, and answered at the first asking.
    let reads = v
        .from_link
        .iter()
        .filter(|m| matches!(m, MavMessage::PARAM_REQUEST_READ(_)))
        .count();
    assert_eq!(reads, policy_wire::airframe::PARAMS.len());
    assert!(
        v.statustexts()
            .iter()
            .any(|t| t == "autopilot: airframe matches the policy (px4_quad)"),
        "{:?}",
        v.statustexts()
    );
}

#[test]
fn another_airframe_is_refused_never_commanded_and_the_link_goes_silent() {
    let crazyflie = airframe(4901, 0.027, 0.0, 2273.0);
    let (mut link, mut v) = handshake_with(checked_cfg(false), Some(&crazyflie), 50);
    let Verdict::Refused(r) = link.verdict().clone() else {
        panic!("{:?}", link.verdict())
    };
    let text = r.to_string();
    assert!(
        text.starts_with("policy trained for px4_quad: rotors 150-1000 rad/s, 100 Hz; vehicle 1 is: airframe 4901, 0.027 kg, rotors 0-2273 rad/s"),
        "{text}"
    );
    assert!(matches!(link.poll_verdict(), Some(Verdict::Refused(_))));
    let mut actor = fixed([0.0; 4]);
    assert_eq!(link.waiting(60), Some(Waiting::Refused));
    for k in 0..50u64 {
        let t = 60 + k * 100;
        v.send(
            t,
            &mut link,
            state_msg(2_000 + k * 10_000, [0.0, 0.0, -1.0]),
        );
        assert!(link.tick(t, &mut actor).is_none());
        if t >= link.poll_timeout() {
            link.handle_timeout(t);
        }
        v.pump(t, &mut link);
    }
    assert_eq!(commands_sent(&v), 0, "no HIL_ACTUATOR_CONTROLS ever");
    assert!(actor.seen.is_empty());
    assert_eq!(link.poll_timeout(), u64::MAX);
    // It told the vehicle once, then said nothing more: no heartbeat after the refusal.
    let texts = v.statustexts();
    assert!(
        texts
            .iter()
            .any(|t| t == "autopilot: refused, airframe is not px4_quad"),
        "{texts:?}"
    );
    let after = v
        .from_link
        .iter()
        .rposition(|m| matches!(m, MavMessage::STATUSTEXT(_)))
        .unwrap();
    assert!(
        v.from_link[after..]
            .iter()
            .all(|m| !matches!(m, MavMessage::HEARTBEAT(_))),
        "silent after the refusal"
    );
}

#[test]
fn allow_mismatch_flies_another_airframe_with_a_warning() {
    let crazyflie = airframe(4901, 0.027, 0.0, 2273.0);
    let (mut link, v) = handshake_with(checked_cfg(true), Some(&crazyflie), 50);
    assert!(matches!(link.verdict(), Verdict::Overridden(_)));
    assert!(matches!(link.poll_verdict(), Some(Verdict::Overridden(_))));
    assert!(
        v.statustexts()
            .iter()
            .any(|t| t == "autopilot: airframe mismatch (px4_quad), flying"),
        "{:?}",
        v.statustexts()
    );
    let mut actor = fixed([0.0; 4]);
    assert!(link.tick(60, &mut actor).is_some());
}

#[test]
fn a_vehicle_that_does_not_describe_itself_is_refused_at_the_deadline_naming_the_parameters() {
    use crate::handshake::{DEADLINE_MS, RETRY_MS};
    let (link, v) = handshake_with(checked_cfg(false), None, DEADLINE_MS - 10);
    assert_eq!(link.verdict(), &Verdict::Pending, "not before the deadline");
    let (link, v2) = handshake_with(checked_cfg(false), None, DEADLINE_MS + 20);
    let Verdict::Refused(r) = link.verdict() else {
        panic!("{:?}", link.verdict())
    };
    assert_eq!(r.missing.len(), policy_wire::airframe::PARAMS.len());
    let text = r.to_string();
    assert!(
        text.contains("does not describe its airframe: no SYS_AUTOSTART, SIH_MASS"),
        "{text}"
    );
    // Retried, and bounded.
    let reads = |v: &Vehicle| {
        v.from_link
            .iter()
            .filter(|m| matches!(m, MavMessage::PARAM_REQUEST_READ(_)))
            .count()
    };
    let rounds = (DEADLINE_MS / RETRY_MS + 1) as usize;
    assert!(reads(&v) > policy_wire::airframe::PARAMS.len());
    assert!(
        reads(&v2) <= rounds * policy_wire::airframe::PARAMS.len(),
        "{}",
        reads(&v2)
    );
    assert_eq!(commands_sent(&v2), 0);
}

#[test]
fn a_stream_at_another_rate_than_asked_is_warned_about_once() {
    let x500 = airframe(4001, 2.0643, 150.0, 1000.0);
    let (mut link, mut v) = handshake_with(checked_cfg(false), Some(&x500), 50);
    assert_eq!(link.verdict(), &Verdict::Passed);
    // The model runs at 100 Hz; the vehicle said 100 Hz but streams every 20 ms.
    for k in 1..=30u64 {
        v.send(
            60 + k,
            &mut link,
            state_msg(1_000 + k * 20_000, [0.0, 0.0, -1.0]),
        );
    }
    let w = link.poll_warning().expect("a warning");
    assert_eq!(
        w,
        "autopilot: the vehicle streams a state every 20 ms (50 Hz), the policy runs at 100 Hz"
    );
    assert_eq!(link.poll_warning(), None, "once");
    assert!(v.statustexts().iter().any(|t| w.starts_with(t.as_str())));
}
