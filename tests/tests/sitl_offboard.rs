//! OFFBOARD from a ground station against the real `sitl`: MAVSDK flies a velocity leg and a
//! square of position setpoints (tests/py/offboard_check.py), pymavlink sees PX4's refusal and
//! its offboard-loss failsafe, and with an autopilot streaming the shipped policy OFFBOARD still
//! flies the ground station's setpoints and never the policy.

use anyhow::{Context, Result};
use integration_tests::{
    Proc, bin, figure, file_contains, repo_root, run_py, spawn_sitl, wait_for,
};
use std::process::Command;
use std::time::Duration;

/// Runs one part of offboard_check.py and checks that each of `steps` passed.
fn checks(which: &str, port: u16, steps: &[&str]) -> Result<String> {
    let out = run_py(
        "offboard_check.py",
        &[which, &port.to_string()],
        Duration::from_secs(240),
    )?;
    for s in steps {
        assert!(
            out.contains(&format!("offboard {s}: ok")),
            "{which} step {s} failed:\n{out}"
        );
    }
    Ok(out)
}

const MAVSDK_STEPS: &[&str] = &[
    "connected",
    "takeoff",
    "start_needs_a_setpoint",
    "start",
    "velocity_ned",
    "position_square",
    "position_global",
    "stop",
    "land",
    "never_the_policy",
];

#[test]
fn mavsdk_flies_velocity_and_a_square_of_positions_in_offboard() -> Result<()> {
    let (mut p, port, _, _dir) = spawn_sitl("sitl_offboard_mavsdk", &["--speed", "2"])?;
    let out = checks("mavsdk", port, MAVSDK_STEPS);
    p.interrupt(Duration::from_secs(5))?;
    out?;
    Ok(())
}

#[test]
fn pymavlink_sees_the_refusal_without_a_stream_and_the_loss_failsafe() -> Result<()> {
    let (mut p, port, _, _dir) = spawn_sitl("sitl_offboard_pymavlink", &["--speed", "2"])?;
    let out = checks(
        "pymavlink",
        port,
        &[
            "takeoff",
            "refused_without_stream",
            "flies_setpoints",
            "loss_failsafe",
        ],
    );
    p.interrupt(Duration::from_secs(5))?;
    out?;
    Ok(())
}

#[test]
fn with_an_autopilot_streaming_offboard_flies_the_ground_stations_setpoints() -> Result<()> {
    // The shipped policy, streaming steady commands on the policy link all along: before the
    // fix, OFFBOARD handed it the motors and it flew off to its gates.
    let policy = repo_root().join("policies/uav.onnx");
    let (mut s, port, ap, dir) = spawn_sitl("sitl_offboard_autopilot", &["--default-mission"])?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(&policy)
        .args(["--connect", &format!("udpout:127.0.0.1:{ap}")]);
    let mut auto = Proc::spawn("autopilot", a, &dir)?;
    let ap_log = dir.join("autopilot.stderr");
    // Deadlines only bound a hang; each wait ends as soon as its condition holds.
    wait_for(
        "the autopilot to command the vehicle",
        Duration::from_secs(60),
        || file_contains(&ap_log, "autopilot: commanding"),
    )?;
    let out = checks("mavsdk", port, MAVSDK_STEPS);
    auto.interrupt(Duration::from_secs(10))?;
    s.interrupt(Duration::from_secs(10))?;
    out?;
    let report = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    let accepted = figure(&report, "policy_commands_accepted").context("accepted")?;
    assert!(
        accepted > 100.0,
        "the policy did not stream through the flight:\n{report}"
    );
    assert_eq!(
        figure(&report, "steps_flown_by_policy"),
        Some(0.0),
        "the policy flew in OFFBOARD:\n{report}"
    );
    Ok(())
}
