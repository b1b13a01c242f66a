//! The shipped policy flies the paper's 11-checkpoint missions end to end: `sitl` and
//! `autopilot --policy policies/uav.onnx` in lockstep (deterministic: seeded sensor noise,
//! simulation time), for several seeds of both worlds. Every checkpoint is passed in order
//! (the vehicle counts only its current gate), with no crash, and by the policy: the flight
//! controller's own controller only climbs to the take-off point (`gates_passed_by_policy`
//! counts the gates passed while the policy was flying).
//!
//! The seeds are 1 (the default mission) to 5 of both worlds. Today's policy completes every
//! default mission of seeds 1-30 of both worlds (`scripts/compare.sh`; policies/README.md).
//! This is a regression guard for the whole loop, not the success-rate goal, which `train eval`
//! measures over 100 missions.

use anyhow::{Context, Result};
use integration_tests::{
    Proc, bin, figure, free_udp_port, free_udp_port_block, lockstep_flight, repo_root, scratch_dir,
};
use std::process::Command;
use std::time::Duration;

/// Flies `sitl` (lockstep, waiting for the policy, the default mission, exiting when done) with
/// `sitl_args` against one `autopilot --policy policies/uav.onnx --lockstep` with `ap_args`;
/// returns both outputs.
fn flight(test: &str, sitl_args: &[&str], ap_args: &[&str]) -> Result<(String, String)> {
    flight_of("policies/uav.onnx", test, sitl_args, ap_args)
}

/// [`flight`] with another model of the repository.
fn flight_of(
    policy: &str,
    test: &str,
    sitl_args: &[&str],
    ap_args: &[&str],
) -> Result<(String, String)> {
    let f = lockstep_flight(test, policy, sitl_args, ap_args, 300)?;
    Ok((f.sitl, f.ap_out))
}

fn fly(world: &str, seed: &str) -> Result<String> {
    let port = free_udp_port().to_string();
    let connect = format!("udpout:127.0.0.1:{port}");
    let test = format!("policy_flight_{world}_{seed}");
    let sitl_args = ["--autopilot-port", &port, "--world", world, "--seed", seed];
    Ok(flight(&test, &sitl_args, &["--connect", &connect])?.0)
}

#[test]
fn the_shipped_policy_flies_every_checkpoint_of_missions_of_both_worlds() -> Result<()> {
    for (world, seed) in [
        ("open", "1"),
        ("open", "2"),
        ("open", "3"),
        ("open", "4"),
        ("open", "5"),
        ("urban", "1"),
        ("urban", "2"),
        ("urban", "3"),
        ("urban", "4"),
        ("urban", "5"),
    ] {
        let out = fly(world, seed)?;
        let what = format!("{world} world, seed {seed}:\n{out}");
        assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
        assert_eq!(figure(&out, "gates_passed"), Some(11.0), "{what}");
        assert_eq!(figure(&out, "gates_passed_by_policy"), Some(11.0), "{what}");
        assert_eq!(figure(&out, "missions_completed"), Some(1.0), "{what}");
        let flown = figure(&out, "steps_flown_by_policy").unwrap_or(0.0);
        assert!(flown > 1000.0, "{what}");
    }
    Ok(())
}

/// Lockstep makes a flight a function of its seeds: the same mission flown three times, each
/// with fresh processes, gives the same figures to the step (sitl waits for the answer to each
/// state before it steps on, whatever the machine's load).
#[test]
fn a_lockstep_flight_is_the_same_flight_every_time() -> Result<()> {
    let names = [
        "sim_time_s",
        "vehicle_steps",
        "steps_flown_by_policy",
        "gates_passed_by_policy",
        "mission_time_s",
        "lockstep_timeouts",
    ];
    let mut runs = Vec::new();
    for k in 0..3 {
        let port = free_udp_port().to_string();
        let connect = format!("udpout:127.0.0.1:{port}");
        let sitl_args = ["--autopilot-port", &port, "--world", "urban", "--seed", "2"];
        let (out, _) = flight(
            &format!("policy_flight_repeat_{k}"),
            &sitl_args,
            &["--connect", &connect],
        )?;
        runs.push((names.map(|n| figure(&out, n)), out));
    }
    assert_eq!(runs[0].0[3], Some(11.0), "{}", runs[0].1);
    for (figures, out) in &runs[1..] {
        assert_eq!(
            *figures, runs[0].0,
            "{names:?} differ\nfirst run:\n{}\nthis run:\n{out}",
            runs[0].1
        );
    }
    Ok(())
}

/// Several vehicles, one autopilot process: `sitl --vehicles 9` in the urban world and
/// `autopilot --vehicles 9`, which serves the nine policy links with one batched inference per
/// control step. The vehicles stand on sitl's 3 m grid around home, in the central crossing.
/// Every vehicle flies the whole default mission with the policy and touches no building, and
/// inferences serve several vehicles at once. How many states one batch gathers depends on
/// the machine's timing (the scheduler's gather window, tested on a hand-advanced clock in
/// `autopilot/src/scheduler.rs`), so this asserts only that batching happened: fewer
/// inferences than ticks. The flight itself does not depend on it (vehicle i is always row i).
#[test]
fn one_autopilot_process_flies_a_fleet_with_batched_inference() -> Result<()> {
    let n = 9;
    let base = free_udp_port_block(n + 1).to_string();
    let (out, ap_out) = flight(
        "policy_flight_fleet",
        &[
            "--autopilot-port",
            &base,
            "--vehicles",
            &n.to_string(),
            "--world",
            "urban",
        ],
        &[
            "--vehicles",
            &n.to_string(),
            "--sysid",
            "1",
            "--connect",
            &format!("udpout:127.0.0.1:{base}"),
        ],
    )?;
    let what = format!("sitl:\n{out}\nautopilot:\n{ap_out}");
    let n = n as f64;
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "missions_completed"), Some(n), "{what}");
    assert_eq!(
        figure(&out, "gates_passed_by_policy"),
        Some(11.0 * n),
        "{what}"
    );
    assert_eq!(figure(&ap_out, "links"), Some(n), "{what}");
    let ticks = figure(&ap_out, "ticks").unwrap_or(0.0);
    let inferences = figure(&ap_out, "inferences").unwrap_or(f64::INFINITY);
    assert!(ticks > 1000.0 * n, "{what}");
    assert!(
        inferences < ticks,
        "no inference served more than one vehicle: {what}"
    );
    Ok(())
}

/// Issue 19: a whole MAVLink fleet, 255 vehicles (system ids 1-255) in one `sitl` and one
/// `autopilot --vehicles 255` serving all of them with batched inference, in lockstep, on the
/// fleet's one shared policy link (`sitl --fleet-port`, `autopilot --shared-link`). Six seconds
/// of the default mission: every vehicle arms, climbs and is flown by the policy; none is left
/// on its pad; the link's datagrams carry many vehicles each and nothing on it is dropped.
/// Counts only, no speed: the figures of this run are `make bench`'s (`fleet255_*`). The
/// per-vehicle ports are flown by the nine-vehicle test above.
///
/// Four vehicles of the outer rings, all west of home (sysids 196, 221, 236 and 244, 21-28 m
/// out; a `--tlog` of this run's STATUSTEXTs names them), are put down by the shipped policy,
/// which was trained from starts near home; the own controller flies all 255 (README, "Several
/// vehicles"). With the sensors' Box-Muller noise it was two of them (236 and 244); the
/// ziggurat's other noise values put down 196 and 221 too. The bound is that known count, so
/// that any further crash fails.
#[test]
fn one_autopilot_flies_255_vehicles_of_one_sitl() -> Result<()> {
    let n: u16 = 255;
    let dir = scratch_dir("policy_flight_fleet_255");
    let (fleet, gcs) = (free_udp_port().to_string(), free_udp_port().to_string());
    let mut s = Command::new(bin("sitl"));
    s.args(["--udp", &gcs])
        .args(["--fleet-port", &fleet, "--vehicles", &n.to_string()])
        .args(["--default-mission", "--lockstep", "--wait-for-policy"])
        .args(["--auto-start", "--duration-s", "6"]);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(repo_root().join("policies/uav.onnx"))
        .args(["--lockstep", "--quiet", "--sysid", "1"])
        .args(["--vehicles", &n.to_string(), "--shared-link"])
        .args(["--connect", &format!("udpout:127.0.0.1:{fleet}")]);
    let mut ap = Proc::spawn("autopilot", a, &dir)?;
    // A deadline for a hung run, not a speed goal.
    sitl.wait(
        "255 vehicles: six seconds of flight",
        Duration::from_secs(900),
    )?;
    let _ = ap.interrupt(Duration::from_secs(30));
    let out = std::fs::read_to_string(dir.join("sitl.stdout")).context("sitl.stdout")?;
    let ap_out =
        std::fs::read_to_string(dir.join("autopilot.stdout")).context("autopilot.stdout")?;
    let what = format!("sitl:\n{out}\nautopilot:\n{ap_out}");
    let n = f64::from(n);
    assert_eq!(figure(&out, "vehicles"), Some(n), "{what}");
    assert_eq!(figure(&ap_out, "links"), Some(n), "{what}");
    assert_eq!(figure(&ap_out, "refused"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "vehicles_flown_by_policy"), Some(n), "{what}");
    let airborne = figure(&out, "vehicles_airborne").unwrap_or(0.0);
    let crashes = figure(&out, "crashes").unwrap_or(f64::INFINITY);
    assert_eq!(airborne + crashes, n, "a vehicle stayed on its pad: {what}");
    assert!(crashes <= 4.0, "{what}");
    // One inference served many vehicles.
    let ticks = figure(&ap_out, "ticks").unwrap_or(0.0);
    let inferences = figure(&ap_out, "inferences").unwrap_or(f64::INFINITY);
    assert!(ticks >= 100.0 * n, "{what}");
    assert!(inferences * 10.0 < ticks, "{what}");
    // Packed: each command datagram sitl received answered many vehicles (one per vehicle
    // would be `ticks` datagrams).
    let datagrams = figure(&out, "fleet_datagrams_received").unwrap_or(f64::INFINITY);
    assert!(datagrams * 10.0 < ticks, "{what}");
    for dropped in ["fleet_foreign_frames", "fleet_malformed_datagrams"] {
        assert_eq!(figure(&out, dropped), Some(0.0), "{dropped}: {what}");
    }
    // Where the wall time went: parts of it, none missing (each rounded to 1 ms).
    let parts = [
        "wall_starting_s",
        "wall_stepping_s",
        "wall_sending_s",
        "wall_waiting_s",
    ]
    .map(|k| figure(&out, k));
    assert!(parts.iter().all(|p| p.is_some_and(|p| p >= 0.0)), "{what}");
    let parts: f64 = parts.iter().flatten().sum();
    let wall = figure(&out, "wall_time_s").unwrap_or(0.0);
    assert!(parts > 0.0 && parts <= wall + 0.003, "{what}");
    assert!(
        figure(&out, "wall_waiting_s") > Some(0.0),
        "lockstep waits for the autopilot: {what}"
    );
    // (Not `send_errors`: the autopilot's last sends, after sitl exited, are refused by the
    // closed port.)
    for dropped in ["malformed_frames", "unroutable_frames"] {
        assert_eq!(figure(&ap_out, dropped), Some(0.0), "{dropped}: {what}");
    }
    Ok(())
}

/// Issue 16, item 1: anyone on the host could take the motors (a rogue process sending all
/// motors at 0 to the policy port crashed the vehicle in 1.25 s; the port also took ARM,
/// PARAM_SET and mode changes). Now the policy link is bound to the autopilot first heard: the
/// rogue, with the autopilot's own ids, is refused and counted and never answered, and the
/// policy flies every gate.
#[test]
fn a_rogue_process_on_the_policy_port_cannot_take_the_motors() -> Result<()> {
    use integration_tests::{file_contains, run_py, wait_for};
    let dir = scratch_dir("policy_flight_rogue");
    let port = free_udp_port().to_string();
    let mut s = Command::new(bin("sitl"));
    // Real time (not lockstep), so that the rogue's seconds overlap the flight.
    s.args([
        "--udp",
        &free_udp_port().to_string(),
        "--autopilot-port",
        &port,
    ])
    .args(["--default-mission", "--auto-start", "--exit-when-done"])
    .args(["--duration-s", "300"]);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(repo_root().join("policies/uav.onnx"))
        .args(["--connect", &format!("udpout:127.0.0.1:{port}")]);
    let mut ap = Proc::spawn("autopilot", a, &dir)?;
    // The rogue starts once the autopilot holds the link (it has the mission).
    let ap_log = dir.join("autopilot.stderr");
    wait_for(
        "the autopilot to load the mission",
        Duration::from_secs(60),
        || file_contains(&ap_log, "11 gates"),
    )?;
    // About 3 s of attack in the middle of the 35 s mission.
    wait_for("the first gate passed", Duration::from_secs(120), || {
        file_contains(&ap_log, "current mission item 1")
    })?;
    let rogue = run_py(
        "rogue_policy.py",
        &[&port, "3000"],
        Duration::from_secs(120),
    )?;
    sitl.wait("the end of the flight", Duration::from_secs(600))?;
    let _ = ap.interrupt(Duration::from_secs(10));
    let out = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    let what = format!("{out}\nrogue:\n{rogue}");
    assert_eq!(figure(&rogue, "received"), Some(0.0), "{what}");
    assert!(
        figure(&out, "policy_foreign_refused").unwrap_or(0.0) >= 1.0,
        "{what}"
    );
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "gates_passed_by_policy"), Some(11.0), "{what}");
    Ok(())
}

/// `policy` flies the default open mission (seed 1) on a vehicle perturbed by `perturb`
/// (`sitl --perturb`) that still says it is the nominal x500, on the estimator's output: every
/// gate by the policy, no crash, the mission completed, the handshake passed. Returns the
/// autopilot's report and a description of the flight for further checks.
fn flies_perturbed(policy: &str, test: &str, perturb: &str) -> Result<(String, String)> {
    let port = free_udp_port().to_string();
    let connect = format!("udpout:127.0.0.1:{port}");
    let sitl_args = [
        "--autopilot-port",
        &port,
        "--world",
        "open",
        "--seed",
        "1",
        "--perturb",
        perturb,
    ];
    let (out, ap) = flight_of(policy, test, &sitl_args, &["--connect", &connect])?;
    let what = format!("{policy} --perturb {perturb}:\n{out}\nautopilot:\n{ap}");
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "gates_passed_by_policy"), Some(11.0), "{what}");
    assert_eq!(figure(&out, "missions_completed"), Some(1.0), "{what}");
    assert_eq!(figure(&ap, "refused"), Some(0.0), "{what}");
    Ok((ap, what))
}

/// The shipped policy (`policies/uav.onnx`, the robust curriculum: trained with `[task.domain]`,
/// issue 17) flies the default open mission on a vehicle 20 % heavier and on one whose rotors
/// give 15 % less thrust than the model the vehicle says it is, on the estimator's noisy output:
/// every gate by the policy, no crash. The nominal policy (`policies/uav_nominal.onnx`, trained
/// on the nominal model) does not: on the weaker vehicle it passes 3 gates of this mission in
/// 300 s (`scripts/robustness.py`, policies/README.md).
#[test]
fn the_shipped_policy_flies_a_heavier_and_a_weaker_vehicle_through_the_estimator() -> Result<()> {
    for perturb in ["mass=1.2", "thrust=0.85"] {
        flies_perturbed(
            "policies/uav.onnx",
            &format!("policy_flight_robust_{perturb}"),
            perturb,
        )?;
    }
    Ok(())
}

/// The stacked policy (`policies/uav_stack.onnx`, contract version 2: the last 6 observations)
/// flies the default open mission on a vehicle 20 % heavier than it says, through the
/// estimator: every gate by the policy, no crash, the handshake passed, no fault.
#[test]
fn the_stacked_policy_flies_a_heavier_vehicle_through_the_estimator() -> Result<()> {
    let (ap, what) = flies_perturbed(
        "policies/uav_stack.onnx",
        "policy_flight_stack_mass",
        "mass=1.2",
    )?;
    assert_eq!(figure(&ap, "faults"), Some(0.0), "{what}");
    Ok(())
}
