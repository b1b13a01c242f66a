//! The vehicle under issue 17's disturbances: wind and turbulence, a body off its nominal
//! model, actuator latency. The own controller takes off and holds; the true state is watched.

use super::Config;
use super::test_sim::*;
use crate::physics::{ModelScale, WindConfig};
use mavlink::dialects::common::MavCmd;

/// Takes off (MIS_TAKEOFF_ALT, 2.5 m), settles 8 s, then holds 20 s: the largest horizontal
/// and vertical distance from the hold point over the hold, m, and the mean motor command at
/// its end.
fn hold(mut s: Sim) -> (f64, f64, f64) {
    s.run(0.2);
    s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
    s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
    s.run(8.0);
    let p0 = s.v.state().pos_ned_m;
    let (mut h, mut v) = (0.0f64, 0.0f64);
    for _ in 0..200 {
        s.run(0.1);
        let d = s.v.state().pos_ned_m - p0;
        h = h.max(d.xy().norm());
        v = v.max(d.z.abs());
    }
    assert!(!s.v.crashed());
    let cmd = s.v.ctrl_out.cmd.iter().sum::<f64>() / 4.0;
    (h, v, cmd)
}

#[test]
fn the_own_controller_holds_in_wind_and_turbulence() {
    let (h0, v0, _) = hold(Sim::with(|_| {}));
    let (h1, v1, _) = hold(Sim::with(|c| {
        c.wind = WindConfig::parse("5,90,moderate").unwrap();
    }));
    eprintln!("calm: {h0:.3} m / {v0:.3} m; 5 m/s moderate: {h1:.3} m / {v1:.3} m");
    assert!(h0 < 0.05 && v0 < 0.05, "calm: {h0} {v0}");
    // Gusts of sigma 3 m/s along the wind move the vehicle, and the controller brings it back.
    assert!(h1 > 5.0 * h0.max(0.01), "turbulence had no effect: {h1}");
    assert!(h1 < 1.5 && v1 < 0.5, "{h1} {v1}");
}

#[test]
fn a_heavier_body_and_latency_are_flown_by_the_nominal_tuning() {
    let (_, _, nominal_cmd) = hold(Sim::with(|_| {}));
    // Hover command ratio: the rotor speed must rise by sqrt(mass / k_f) (thrust k_f w^2).
    for (what, speed_ratio, f) in [
        (
            "mass x1.2",
            1.2f64.sqrt(),
            Box::new(|c: &mut Config| c.model_scale = ModelScale::parse("mass=1.2").unwrap())
                as Box<dyn FnOnce(&mut Config)>,
        ),
        (
            "thrust x0.85",
            (1.0f64 / 0.85).sqrt(),
            Box::new(|c: &mut Config| c.model_scale = ModelScale::parse("thrust=0.85").unwrap()),
        ),
        (
            "20 ms latency",
            1.0,
            Box::new(|c: &mut Config| c.actuator_latency_us = 20_000),
        ),
    ] {
        let s = Sim::with(f);
        // The vehicle still says it is the nominal x500.
        assert_eq!(
            s.v.params().f(crate::vehicle::params::Param::MPC_THR_HOVER),
            Sim::with(|_| {})
                .v
                .params()
                .f(crate::vehicle::params::Param::MPC_THR_HOVER)
        );
        let (h, v, cmd) = hold(s);
        eprintln!("{what}: {h:.3} m / {v:.3} m, hover command {cmd:.3} (nominal {nominal_cmd:.3})");
        assert!(h < 0.3 && v < 0.3, "{what}: {h} {v}");
        // The command maps linearly onto 150-1000 rad/s: the simulated body needs the faster
        // rotors, the nominal one does not.
        let p = Preset::builtin("px4_quad").unwrap();
        let w = |u: f64| crate::physics::command_to_rotor_speed(u, &p);
        let got = w(cmd) / w(nominal_cmd);
        assert!(
            (got - speed_ratio).abs() < 0.01,
            "{what}: rotor speed x{got}, expected x{speed_ratio}"
        );
    }
}

/// HIL_STATE_QUATERNION (time, altitude mm, climb rate cm/s) on the policy link while the own
/// controller takes off, with the state latency `latency_us`.
fn policy_states(latency_us: u64) -> Vec<(u64, i32, i16)> {
    let mut s = Sim::with(|c| c.state_latency_us = latency_us);
    s.send(super::Link::Policy, 1, 191, heartbeat_gcs());
    s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
    s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
    for _ in 0..30 {
        s.run(0.1);
        s.send(super::Link::Policy, 1, 191, heartbeat_gcs());
    }
    assert!(!s.v.crashed());
    s.policy_rx
        .iter()
        .filter_map(|m| match m {
            mavlink::dialects::common::MavMessage::HIL_STATE_QUATERNION(h) => {
                Some((h.time_usec, h.alt, h.vz))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn the_state_latency_delays_what_the_policy_link_carries_and_nothing_else() {
    let now = policy_states(0);
    let late = policy_states(20_000);
    assert_eq!(now.len(), late.len());
    assert!(now.len() > 100, "{} states", now.len());
    // The vehicle climbs: the states change from one to the next.
    let climb = now.iter().filter(|(_, _, vz)| *vz < -20).count();
    assert!(climb > 50, "{climb} states climbing faster than 0.2 m/s");
    // The delayed vehicle flies the same (the own controller reads the current estimate), and
    // its state at t is the other one's at t - 20 ms.
    let mut compared = 0;
    for &(t, alt, vz) in &late {
        if t < 100_000 {
            continue;
        }
        let (_, alt0, vz0) = *now
            .iter()
            .find(|(t0, _, _)| *t0 == t - 20_000)
            .expect("a state 20 ms earlier");
        assert_eq!((alt, vz), (alt0, vz0), "state of {t} us");
        compared += 1;
    }
    assert!(compared > 100);
    // Without a policy-link latency the state is the current one: it differs from that of
    // 20 ms earlier while climbing.
    let differs = now
        .windows(3)
        .filter(|w| w[0].0 + 20_000 == w[2].0 && w[0].1 != w[2].1)
        .count();
    assert!(differs > 50, "{differs}");
}
