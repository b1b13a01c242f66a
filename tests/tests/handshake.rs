//! Issue 17, the handshake, with the real binaries: `sitl` says what airframe it is (PX4's
//! SYS_AUTOSTART, SIH_* and SIM_GZ_EC_* parameters, its state interval), `autopilot` compares
//! it with the model before its first HIL_ACTUATOR_CONTROLS. The shipped policy (trained on
//! px4_quad) against `sitl --preset crazyflie` is refused, with both sides in the message, and
//! no command ever reaches the vehicle; `--allow-mismatch` flies it; against the default preset
//! it flies as before.

use anyhow::{Context, Result};
use integration_tests::{Proc, bin, figure, free_udp_port, repo_root, scratch_dir};
use std::process::Command;
use std::time::Duration;

/// What one run left: sitl's and the autopilot's stdout, the autopilot's stderr and exit code.
struct Run {
    sitl: String,
    ap_out: String,
    ap_err: String,
    ap_code: Option<i32>,
}

/// `sitl` (lockstep, waiting for the policy, the default mission started at once, 20 s of
/// simulation) with `sitl_args`, and `autopilot --policy policies/uav.onnx --lockstep` with
/// `ap_args`, each to its end.
fn run(test: &str, sitl_args: &[&str], ap_args: &[&str]) -> Result<Run> {
    let dir = scratch_dir(test);
    let port = free_udp_port().to_string();
    let mut s = Command::new(bin("sitl"));
    s.args(["--udp", &free_udp_port().to_string()])
        .args(["--autopilot-port", &port])
        .args(sitl_args)
        .args([
            "--default-mission",
            "--lockstep",
            "--wait-for-policy",
            "--auto-start",
            "--exit-when-done",
        ])
        .args(["--duration-s", "20"]);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(repo_root().join("policies/uav.onnx"))
        .args(["--lockstep", "--quiet"])
        .args(["--connect", &format!("udpout:127.0.0.1:{port}")])
        .args(ap_args);
    let mut ap = Proc::spawn("autopilot", a, &dir)?;
    // Deadlines for a hang, not speed goals.
    sitl.wait(&format!("{test}: sitl's end"), Duration::from_secs(300))?;
    let ap_code = match ap.wait(
        &format!("{test}: the autopilot's end"),
        Duration::from_secs(15),
    ) {
        Ok(status) => status.code(),
        // Still flying a finished vehicle: it would stop 3 s after the vehicle fell silent.
        Err(_) => ap.interrupt(Duration::from_secs(10))?.code(),
    };
    let read = |name: &str| {
        std::fs::read_to_string(dir.join(name)).with_context(|| format!("{test}: {name}"))
    };
    Ok(Run {
        sitl: read("sitl.stdout")?,
        ap_out: read("autopilot.stdout")?,
        ap_err: read("autopilot.stderr")?,
        ap_code,
    })
}

#[test]
fn the_shipped_policy_is_refused_by_a_crazyflie_and_no_command_reaches_it() -> Result<()> {
    let r = run(
        "handshake_crazyflie_refused",
        &["--preset", "crazyflie"],
        &[],
    )?;
    let what = format!("sitl:\n{}\nautopilot:\n{}{}", r.sitl, r.ap_out, r.ap_err);
    // The message names both sides: the policy's (from its metadata: preset, rotor limits,
    // rate) and the vehicle's (from its parameters).
    assert!(
        r.ap_err.contains(
            "autopilot: error: vehicle 1 refused: policy trained for px4_quad: rotors 150-1000 rad/s, 50 Hz; vehicle 1 is: airframe 4901, 0.027 kg, rotors 0-2273 rad/s"
        ),
        "{what}"
    );
    assert!(
        r.ap_err
            .contains("mismatch: rotor speed min 0 rad/s (policy 150 rad/s), rotor speed max 2273 rad/s (policy 1000 rad/s)"),
        "{what}"
    );
    assert!(r.ap_err.contains("--allow-mismatch flies anyway"), "{what}");
    // A failed pre-flight check: non-zero, at once (not after sitl's end).
    assert_eq!(r.ap_code, Some(1), "{what}");
    assert!(r.ap_out.contains("exit: refused"), "{what}");
    assert_eq!(figure(&r.ap_out, "refused"), Some(1.0), "{what}");
    assert_eq!(figure(&r.ap_out, "ticks"), Some(0.0), "{what}");
    // Nothing reached the motors: no command accepted, no step flown by the policy.
    assert_eq!(
        figure(&r.sitl, "policy_commands_accepted"),
        Some(0.0),
        "{what}"
    );
    assert_eq!(
        figure(&r.sitl, "policy_commands_rejected"),
        Some(0.0),
        "{what}"
    );
    assert_eq!(
        figure(&r.sitl, "steps_flown_by_policy"),
        Some(0.0),
        "{what}"
    );
    Ok(())
}

#[test]
fn allow_mismatch_flies_the_crazyflie_anyway_with_a_warning() -> Result<()> {
    let r = run(
        "handshake_crazyflie_allowed",
        &["--preset", "crazyflie"],
        &["--allow-mismatch"],
    )?;
    let what = format!("sitl:\n{}\nautopilot:\n{}{}", r.sitl, r.ap_out, r.ap_err);
    assert!(
        r.ap_err.contains(
            "autopilot: warning: vehicle 1 flown with --allow-mismatch: policy trained for px4_quad"
        ),
        "{what}"
    );
    assert_eq!(figure(&r.ap_out, "mismatch_allowed"), Some(1.0), "{what}");
    assert_eq!(figure(&r.ap_out, "refused"), Some(0.0), "{what}");
    assert!(
        figure(&r.sitl, "policy_commands_accepted").unwrap_or(0.0) > 0.0,
        "{what}"
    );
    assert!(
        figure(&r.sitl, "steps_flown_by_policy").unwrap_or(0.0) > 0.0,
        "{what}"
    );
    Ok(())
}

#[test]
fn the_default_preset_passes_the_handshake_and_flies_as_before() -> Result<()> {
    let r = run("handshake_x500_flies", &[], &[])?;
    let what = format!("sitl:\n{}\nautopilot:\n{}{}", r.sitl, r.ap_out, r.ap_err);
    assert!(!r.ap_err.contains("refused"), "{what}");
    assert_eq!(figure(&r.ap_out, "refused"), Some(0.0), "{what}");
    assert_eq!(figure(&r.ap_out, "mismatch_allowed"), Some(0.0), "{what}");
    assert!(
        figure(&r.sitl, "steps_flown_by_policy").unwrap_or(0.0) > 1000.0,
        "{what}"
    );
    assert_eq!(figure(&r.sitl, "crashes"), Some(0.0), "{what}");
    assert!(
        figure(&r.sitl, "gates_passed_by_policy").unwrap_or(0.0) >= 1.0,
        "{what}"
    );
    // The handshake did not hold the lockstep vehicle: no step waited out its timeout.
    assert_eq!(figure(&r.sitl, "lockstep_timeouts"), Some(0.0), "{what}");
    Ok(())
}
