//! Tests of the vehicle's composition (links, heartbeat, lockstep), driven by hand; the
//! harness is `core::test_sim`, each part's tests are in its module.

use super::core::test_sim::*;
use super::core::*;
use super::modes::FlightMode;
use super::wire::encode_v2;
use crate::physics::Preset;
use mavlink::dialects::common::*;
use mission::{PX4_SITL_HOME, World, WorldKind};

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
                mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                flags: HilActuatorControlsFlags::empty(),
            }),
        );
        assert!(s.v.can_step(s.wall_us));
    }
}

/// Issue 16, item 1: the vehicle answered whoever last wrote to the policy port and checked no
/// system or component id; a rogue process sending all motors at 0 crashed it in 1.25 s. Now
/// the link is bound to the autopilot first heard (address and ids) for the flight.
#[test]
fn the_policy_link_is_bound_to_its_autopilot_and_refuses_others() {
    use std::net::SocketAddr;
    let autopilot: SocketAddr = "127.0.0.1:40001".parse().unwrap();
    let rogue: SocketAddr = "127.0.0.1:40002".parse().unwrap();
    let mut s = Sim::new();
    let frame = |s: &mut Sim, sys: u8, comp: u8, msg: &MavMessage| {
        let b = encode_v2(sys, comp, s.seq, msg);
        s.seq = s.seq.wrapping_add(1);
        b
    };
    // The autopilot (system 1, component 191) binds the link.
    let hb = frame(&mut s, 1, 191, &heartbeat_gcs());
    s.v.handle_datagram_from(Link::Policy, autopilot, 0, &hb);
    assert_eq!(s.v.policy_peer(), Some(autopilot));
    // Another component of the same system, or another system, on the same address: refused.
    for (sys, comp) in [(1, 190), (2, 191), (255, 190)] {
        let b = frame(&mut s, sys, comp, &heartbeat_gcs());
        s.v.handle_datagram_from(Link::Policy, autopilot, 0, &b);
    }
    assert_eq!(s.v.stats().policy_foreign_refused, 3);
    // Another address, even with the right ids: refused, and the link stays bound.
    let zero = MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
        time_usec: 0,
        controls: [0.0; 16],
        mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        flags: HilActuatorControlsFlags::empty(),
    });
    let b = frame(&mut s, 1, 191, &zero);
    s.v.handle_datagram_from(Link::Policy, rogue, 0, &b);
    assert_eq!(s.v.stats().policy_foreign_refused, 4);
    assert_eq!(s.v.policy_peer(), Some(autopilot));
    // A ground station's ARM on the policy link from another component: not obeyed.
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    });
    let b = frame(&mut s, 255, 190, &arm);
    s.v.handle_datagram_from(Link::Policy, autopilot, 0, &b);
    assert!(!s.v.armed());
    s.collect();
    assert!(
        s.texts()
            .iter()
            .any(|t| t.contains("foreign frames refused")),
        "{:?}",
        s.texts()
    );
    // Disarmed and the autopilot silent for longer than its presence time: a new one binds.
    s.run(4.0);
    let hb = frame(&mut s, 1, 191, &heartbeat_gcs());
    s.v.handle_datagram_from(Link::Policy, rogue, s.wall_us, &hb);
    assert_eq!(s.v.policy_peer(), Some(rogue));
}
