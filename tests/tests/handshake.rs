//! Issue 17, the handshake, with the real binaries: `sitl` says what airframe it is (PX4's
//! SYS_AUTOSTART, SIH_* and SIM_GZ_EC_* parameters, its state interval), `autopilot` compares
//! it with the model before its first HIL_ACTUATOR_CONTROLS. The shipped policy (trained on
//! px4_quad) against `sitl --preset crazyflie` is refused, with both sides in the message, and
//! no command ever reaches the vehicle; `--allow-mismatch` flies it; against the default preset
//! it flies as before.

use anyhow::Result;
use integration_tests::{Flight, figure, free_udp_port, lockstep_flight};

/// `sitl` (20 s of simulation) with `sitl_args` and `autopilot --policy policies/uav.onnx
/// --lockstep` with `ap_args`, each to its end ([`lockstep_flight`]).
fn run(test: &str, sitl_args: &[&str], ap_args: &[&str]) -> Result<Flight> {
    let port = free_udp_port().to_string();
    let connect = format!("udpout:127.0.0.1:{port}");
    let sitl: Vec<&str> = ["--autopilot-port", port.as_str()]
        .into_iter()
        .chain(sitl_args.iter().copied())
        .collect();
    let ap: Vec<&str> = ["--connect", connect.as_str()]
        .into_iter()
        .chain(ap_args.iter().copied())
        .collect();
    lockstep_flight(test, "policies/uav.onnx", &sitl, &ap, 20)
}

#[test]
fn the_shipped_policy_is_refused_by_a_crazyflie_and_no_command_reaches_it() -> Result<()> {
    let r = run(
        "handshake_crazyflie_refused",
        &["--preset", "crazyflie"],
        &[],
    )?;
    let what = format!("sitl:\n{}\nautopilot:\n{}{}", r.sitl, r.ap_out, r.ap_err);
    // The message names both sides: the policy's (from its metadata: preset, airframe, mass,
    // rotor limits and thrust, rate) and the vehicle's (from its parameters).
    assert!(
        r.ap_err.contains(
            "autopilot: error: vehicle 1 refused: policy trained for px4_quad (airframe 4001): 2.064 kg, rotors 150-1000 rad/s, 8.549 N per rotor, 50 Hz; vehicle 1 is: airframe 4901, 0.027 kg, rotors 0-2273 rad/s, 0.1488 N per rotor, 50 Hz"
        ),
        "{what}"
    );
    assert!(
        r.ap_err.contains(
            "mismatch: airframe 4901 (policy 4001), mass 0.027 kg (policy 2.064 kg, -98.7 %)"
        ),
        "{what}"
    );
    assert!(
        r.ap_err
            .contains("rotor speed min 0 rad/s (policy 150 rad/s), rotor speed max 2273 rad/s (policy 1000 rad/s)"),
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
