//! Issue 16 (medium): what the vehicle does when the policy fails. A failing policy kept
//! control about 1.15 s (tilt 73 degrees) because the autopilot went silent and the vehicle
//! waited COM_OF_LOSS_T; losing the policy in a mission handed the gates to the own controller
//! with no failsafe text and COM_OBL_RC_ACT ignored, contrary to the README ("with
//! COM_OBL_RC_ACT as the action after").

use super::test_sim::*;
use super::*;
use crate::vehicle::params::int_to_wire;

fn set_param_int(s: &mut Sim, name: &str, v: i32) {
    s.gcs(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: int_to_wire(v),
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }));
}

#[test]
fn a_failing_policy_released_by_its_autopilot_hands_back_control_at_once() {
    let mut s = Sim::policy_in_neural_control();
    s.gcs_rx.clear();
    // The autopilot's policy failed: it answers the newest state with a release.
    s.run(0.01);
    let t = *s.new_states().last().expect("a state");
    s.send(
        Link::Policy,
        1,
        191,
        MavMessage::HIL_ACTUATOR_CONTROLS(policy_wire::actuator::release(t, false)),
    );
    // One failsafe tick (50 Hz), not COM_OF_LOSS_T (1 s).
    s.run(0.03);
    assert!(!s.v.policy_flying(), "the release was not obeyed");
    assert!(
        s.texts()
            .iter()
            .any(|x| x == "Failsafe: policy failed, own controller flies"),
        "{:?}",
        s.texts()
    );
    // COM_OBL_RC_ACT 0 (default): Position.
    assert_eq!(s.v.mode(), FlightMode::Position);
    assert_eq!(s.v.stats().policy_rejected, 1);
    assert!(s.v.armed() && !s.v.crashed());
    // Releases keep it from taking control again.
    for _ in 0..30 {
        s.run(0.01);
        for t in s.new_states() {
            s.send(
                Link::Policy,
                1,
                191,
                MavMessage::HIL_ACTUATOR_CONTROLS(policy_wire::actuator::release(t, false)),
            );
        }
    }
    assert!(!s.v.policy_flying());
}

#[test]
fn losing_the_policy_in_a_mission_runs_the_failsafe_with_com_obl_rc_act() {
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
    let mut s = Sim::new();
    s.v = Vehicle::new(c);
    s.run(0.2);
    // COM_OBL_RC_ACT 4: Land.
    set_param_int(&mut s, "COM_OBL_RC_ACT", 4);
    s.send(Link::Policy, 1, 191, heartbeat_gcs());
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        s.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    // The own controller takes off; the policy takes the gates once its stream is steady.
    let mut waited = 0;
    while !s.v.policy_flying() {
        s.run(0.01);
        s.answer_hover();
        if waited % 100 == 0 {
            s.send(Link::Policy, 1, 191, heartbeat_gcs());
        }
        waited += 1;
        assert!(waited < 2000, "the policy never flew: {:?}", s.texts());
    }
    assert_eq!(s.v.mode(), FlightMode::Mission);
    s.gcs_rx.clear();
    // The autopilot stops answering: after COM_OF_LOSS_T (1 s), the failsafe.
    s.run(1.2);
    assert!(!s.v.policy_flying());
    assert!(
        s.texts()
            .iter()
            .any(|x| x == "Failsafe: policy link lost, own controller flies"),
        "{:?}",
        s.texts()
    );
    assert_eq!(s.v.mode(), FlightMode::Land);
    assert!(!s.v.crashed());
}
