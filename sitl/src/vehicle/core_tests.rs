//! Tests of the vehicle state machine, driven by hand: datagrams in, steps, time.

use super::core::*;
use super::modes::FlightMode;
use super::wire::{LinkStats, decode_datagram, encode_v2};
use crate::physics::{Preset, SensorNoise};
use mavlink::dialects::common::*;
use mission::{PX4_SITL_HOME, World, WorldKind};

const GCS_SYS: u8 = 255;
const GCS_COMP: u8 = 190;

struct Sim {
    v: Vehicle,
    wall_us: u64,
    gcs_rx: Vec<MavMessage>,
    policy_rx: Vec<MavMessage>,
    seq: u8,
}

impl Sim {
    fn new() -> Sim {
        let mut c = Config::new(
            1,
            Preset::builtin("px4_quad").unwrap(),
            World::generate(WorldKind::Open, 1),
            PX4_SITL_HOME,
        );
        c.noise = SensorNoise::ideal();
        Sim {
            v: Vehicle::new(c),
            wall_us: 0,
            gcs_rx: Vec::new(),
            policy_rx: Vec::new(),
            seq: 0,
        }
    }

    fn send(&mut self, link: Link, sys: u8, comp: u8, msg: MavMessage) {
        let b = encode_v2(sys, comp, self.seq, &msg);
        self.seq = self.seq.wrapping_add(1);
        self.v.handle_datagram(link, self.wall_us, &b);
        self.collect();
    }

    fn gcs(&mut self, msg: MavMessage) {
        self.send(Link::Gcs, GCS_SYS, GCS_COMP, msg);
    }

    fn collect(&mut self) {
        let mut st = LinkStats::default();
        while let Some((link, bytes)) = self.v.poll_transmit() {
            for f in decode_datagram(&bytes, &mut st) {
                match link {
                    Link::Gcs => self.gcs_rx.push(f.msg),
                    Link::Policy => self.policy_rx.push(f.msg),
                }
            }
        }
        assert_eq!(st.malformed_datagrams, 0);
    }

    /// Runs `s` seconds of simulation in real time (wall = sim), with a GCS heartbeat
    /// every second.
    fn run(&mut self, s: f64) {
        let steps = (s * 1e6 / self.v.step_us() as f64) as u64;
        for _ in 0..steps {
            self.v.step();
            self.wall_us = self.v.sim_us();
            if self.wall_us.is_multiple_of(1_000_000) {
                self.gcs(heartbeat_gcs());
            }
            self.v.handle_wall_time(self.wall_us);
            self.collect();
        }
    }

    fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.gcs_rx.clear();
        self.gcs(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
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
        }));
        self.gcs_rx
            .iter()
            .find_map(|m| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .expect("every command is answered")
    }

    fn texts(&self) -> Vec<String> {
        self.gcs_rx
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => t.text.to_str().ok().map(str::to_string),
                _ => None,
            })
            .collect()
    }

    fn height(&self) -> f64 {
        -self.v.state().pos_ned_m.z
    }
}

fn heartbeat_gcs() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

const NAN7: [f32; 7] = [f32::NAN; 7];

fn arm_args() -> [f32; 7] {
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
}

#[test]
fn heartbeat_says_px4_quadrotor_standby_in_hold() {
    let mut s = Sim::new();
    s.v.handle_wall_time(0);
    s.collect();
    let hb = s
        .gcs_rx
        .iter()
        .find_map(|m| match m {
            MavMessage::HEARTBEAT(h) => Some(h.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    );
    assert!(
        !hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    assert_eq!(hb.custom_mode, FlightMode::Hold.custom_mode());
}

#[test]
fn param_list_serves_every_index_and_set_is_always_answered() {
    let mut s = Sim::new();
    s.gcs(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }));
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
    s.run(10.0);
    assert!(s.v.landed(), "height {}", s.height());
    assert!(!s.v.armed(), "auto-disarm after landing");
    assert!(!s.v.crashed(), "{:?}", s.texts());
}

#[test]
fn arming_is_refused_with_the_reason_when_a_check_fails() {
    let mut s = Sim::new();
    // Enable failure injection, fail the GPS (PX4's `failure gps off`).
    s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 1.0,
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
fn offboard_needs_a_steady_policy_stream_and_falls_back_when_it_stops() {
    let mut s = Sim::new();
    s.run(0.2);
    s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
    s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
    s.run(6.0);
    // No stream: refused.
    let r = s.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(r, MavResult::MAV_RESULT_DENIED);
    // A policy that answers every state with the hover command.
    let hover = s.v.params().f("MPC_THR_HOVER");
    let answer = |s: &mut Sim| {
        let states: Vec<u64> = s
            .policy_rx
            .drain(..)
            .filter_map(|m| match m {
                MavMessage::HIL_STATE_QUATERNION(h) => Some(h.time_usec),
                _ => None,
            })
            .collect();
        for t in states {
            let mut controls = [0.0f32; 16];
            controls[..4].fill(hover);
            s.send(
                Link::Policy,
                1,
                191,
                MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                    time_usec: t,
                    controls,
                    mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                    flags: HilActuatorControlsFlags::empty(),
                }),
            );
        }
    };
    s.send(Link::Policy, 1, 191, heartbeat_gcs());
    for _ in 0..50 {
        s.run(0.01);
        answer(&mut s);
    }
    let r = s.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    for _ in 0..20 {
        s.run(0.01);
        answer(&mut s);
    }
    assert!(s.v.policy_flying());
    // Stream stops: after COM_OF_LOSS_T (1 s) the own controller flies again.
    s.run(1.5);
    assert!(!s.v.policy_flying());
    assert_ne!(s.v.mode(), FlightMode::Offboard);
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
fn malformed_datagrams_are_dropped_and_counted() {
    let mut s = Sim::new();
    let mut b = encode_v2(GCS_SYS, GCS_COMP, 0, &heartbeat_gcs());
    let n = b.len();
    b[n - 1] ^= 0xFF; // wrong CRC
    s.v.handle_datagram(Link::Gcs, 0, &b);
    s.v.handle_datagram(Link::Gcs, 0, &[0xFD, 9, 0]); // truncated
    s.v.handle_datagram(Link::Gcs, 0, b"hello");
    assert_eq!(s.v.stats().gcs.malformed_datagrams, 3);
    s.collect();
    assert!(s.texts().iter().any(|t| t.contains("malformed")));
}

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
fn wait_for_policy_holds_the_lockstep_clock_until_an_autopilot_is_heard() {
    let mut c = Config::new(
        1,
        Preset::builtin("px4_quad").unwrap(),
        World::generate(WorldKind::Open, 1),
        PX4_SITL_HOME,
    );
    c.lockstep = true;
    c.wait_for_policy = true;
    let mut v = Vehicle::new(c.clone());
    for wall in [0, 1_000_000, 60_000_000] {
        assert!(
            !v.can_step(wall),
            "stepped at wall {wall} us with no autopilot"
        );
    }
    let hb = encode_v2(1, 191, 0, &heartbeat_gcs());
    v.handle_datagram(Link::Policy, 60_000_000, &hb);
    assert!(v.can_step(60_000_000));
    // Without the flag, lockstep runs free until an autopilot appears.
    c.wait_for_policy = false;
    let mut free = Vehicle::new(c);
    assert!(free.can_step(0));
}

#[test]
fn lockstep_waits_for_the_answer_right_after_each_state() {
    let mut s = Sim::new();
    let mut c = Config::new(
        1,
        Preset::builtin("px4_quad").unwrap(),
        World::generate(WorldKind::Open, 1),
        PX4_SITL_HOME,
    );
    c.lockstep = true;
    s.v = Vehicle::new(c);
    s.send(Link::Policy, 1, 191, heartbeat_gcs());
    let step = s.v.step_us();
    for _ in 0..3 {
        // Step while allowed; the first step sends a state and the physics stops right after
        // it, not at the next state's time.
        let mut n = 0;
        while s.v.can_step(s.wall_us) && n < 10_000 {
            s.v.step();
            s.collect();
            n += 1;
        }
        let t = s
            .policy_rx
            .drain(..)
            .filter_map(|m| match m {
                MavMessage::HIL_STATE_QUATERNION(h) => Some(h.time_usec),
                _ => None,
            })
            .next_back()
            .expect("a state was sent");
        assert_eq!(
            s.v.sim_us(),
            t + step,
            "stepped on past the unanswered state"
        );
        assert!(!s.v.can_step(s.wall_us));
        s.send(
            Link::Policy,
            1,
            191,
            MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                time_usec: t,
                controls: [0.0; 16],
                mode: MavModeFlag::empty(),
                flags: HilActuatorControlsFlags::empty(),
            }),
        );
        assert!(s.v.can_step(s.wall_us));
    }
}
