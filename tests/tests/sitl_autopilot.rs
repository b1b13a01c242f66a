//! `sitl` and `autopilot` together, as DESIGN.md wires them: the policy link in lockstep with a
//! hand-built hover model, the mission downloaded by the autopilot, MISSION_CURRENT followed,
//! and control handed to the policy by a ground station's mission start (pymavlink).

use anyhow::{Context, Result};
use integration_tests::{
    Proc, bin, figure, file_contains, free_udp_port, python, run_py, scratch_dir, wait_for,
};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

fn hover_model(dir: &Path) -> Result<std::path::PathBuf> {
    let out = Command::new(bin("autopilot")).arg("--contract").output()?;
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let layout = text
        .lines()
        .find_map(|l| l.strip_prefix("obs_layout: "))
        .context("no obs_layout line")?
        .to_string();
    let path = dir.join("hover.onnx");
    run_py(
        "autopilot_make_model.py",
        &[path.to_str().unwrap(), "hover", "--layout", &layout],
        Duration::from_secs(60),
    )?;
    Ok(path)
}

#[test]
fn lockstep_states_and_commands_and_the_mission_reach_the_autopilot() -> Result<()> {
    let dir = scratch_dir("sitl_autopilot_lockstep");
    let model = hover_model(&dir)?;
    let gcs = free_udp_port();
    let ap = free_udp_port();
    let mut s = Command::new(bin("sitl"));
    s.args([
        "--udp",
        &gcs.to_string(),
        "--autopilot-port",
        &ap.to_string(),
    ])
    .args(["--lockstep", "--default-mission"]);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy").arg(&model).args([
        "--connect",
        &format!("udpout:127.0.0.1:{ap}"),
        "--lockstep",
    ]);
    let mut auto = Proc::spawn("autopilot", a, &dir)?;
    // Deadlines below only bound a hang; each wait ends as soon as its condition holds.
    let ap_log = dir.join("autopilot.stderr");
    wait_for(
        "the autopilot to load the 11-gate mission",
        Duration::from_secs(60),
        || file_contains(&ap_log, "11 gates"),
    )?;
    // The ground station's side: set the current item to 3 once the autopilot has the
    // mission; the autopilot must follow (its STATUSTEXT/log names the gate).
    let script = format!(
        "from pymavlink import mavutil\n\
         import time\n\
         c = mavutil.mavlink_connection('udpin:127.0.0.1:{gcs}', source_system=255)\n\
         c.wait_heartbeat(timeout=30)\n\
         c.mav.mission_set_current_send(1, 1, 3)\n\
         mc = c.recv_match(type='MISSION_CURRENT', blocking=True, timeout=5, condition='MISSION_CURRENT.seq==3')\n\
         print('current:', mc.seq if mc else -1)\n\
         c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)\n\
         c.mav.command_long_send(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)\n\
         end = time.time() + 15\n\
         got = False\n\
         while time.time() < end and not got:\n\
         \x20   m = c.recv_match(type='STATUSTEXT', blocking=True, timeout=0.5)\n\
         \x20   got = m is not None and 'Policy in control' in m.text\n\
         print('policy_in_control:', got)\n"
    );
    let out = Command::new(python()).args(["-c", &script]).output()?;
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        text.contains("current: 3"),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    wait_for(
        "the autopilot to follow MISSION_CURRENT",
        Duration::from_secs(30),
        || file_contains(&ap_log, "current mission item 3"),
    )?;
    wait_for(
        "the autopilot to command the vehicle",
        Duration::from_secs(30),
        || file_contains(&ap_log, "autopilot: commanding"),
    )?;
    auto.interrupt(Duration::from_secs(10))?;
    // No pause before stopping sitl: in lockstep it steps only on an answer (or a lockstep
    // timeout), so at most one command per state is in flight when the autopilot stops,
    // which the `ticks - 2` below allows for.
    sitl.interrupt(Duration::from_secs(10))?;
    let ap_out = std::fs::read_to_string(dir.join("autopilot.stdout"))?;
    let ap_err = std::fs::read_to_string(dir.join("autopilot.stderr"))?;
    let sitl_out = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    let ticks = figure(&ap_out, "ticks").context("ticks")?;
    // A count, not a rate (ticks per wall second depend on the machine): the autopilot
    // answered states, however slow the machine.
    assert!(ticks >= 1.0, "no lockstep tick:\n{ap_out}\n{ap_err}");
    assert_eq!(figure(&ap_out, "faults"), Some(0.0), "{ap_out}");
    assert!(
        figure(&ap_out, "missions_loaded").unwrap_or(0.0) >= 1.0,
        "{ap_out}\n{ap_err}"
    );
    let accepted = figure(&sitl_out, "policy_commands_accepted").context("accepted")?;
    let rejected = figure(&sitl_out, "policy_commands_rejected").context("rejected")?;
    assert!(
        accepted >= ticks - 2.0,
        "sitl accepted {accepted} of {ticks}:\n{sitl_out}"
    );
    // Before the autopilot has the home and the mission it cannot answer: the vehicle waits
    // LOCKSTEP_WAIT_US and steps on (a lockstep timeout); the answer that finally comes for
    // that state is late and rejected. Nothing else may be rejected.
    let timeouts = figure(&sitl_out, "lockstep_timeouts").context("lockstep_timeouts")?;
    assert!(
        rejected <= timeouts,
        "{rejected} rejected, {timeouts} timeouts:\n{sitl_out}"
    );
    assert!(
        ap_err.contains("current mission item 3"),
        "the autopilot did not follow MISSION_CURRENT:\n{ap_err}"
    );
    assert!(
        ap_err.contains("11 gates"),
        "the autopilot did not load the 11-gate mission:\n{ap_err}"
    );
    Ok(())
}

/// Issue 19: a state and its sensors leave the vehicle in one datagram (one sendto per state
/// instead of one per frame, which with 255 vehicles was most of sitl's time), and the frames
/// in it are whole: pymavlink, reading the policy port as the autopilot does, finds each
/// HIL_STATE_QUATERNION with its HIL_SENSOR.
#[test]
fn a_state_and_its_sensors_share_one_datagram() -> Result<()> {
    let (mut sitl, _, ap_port, _) = integration_tests::spawn_sitl("sitl_policy_datagram", &[])?;
    let out = run_py(
        "policy_datagram_check.py",
        &[&ap_port.to_string()],
        Duration::from_secs(120),
    )?;
    assert_eq!(figure(&out, "packed_states"), Some(20.0), "{out}");
    let status = sitl.interrupt(Duration::from_secs(10))?;
    assert!(status.success(), "{status}");
    Ok(())
}

/// The fleet's shared policy link (`--fleet-port`), as a pretend autopilot of three vehicles
/// sees it: frames go to the vehicle of their system id; the vehicles' states come back packed
/// (datagrams with several vehicles' states), every frame whole; a frame of a system that is no
/// vehicle of the fleet and a datagram of garbage are dropped and counted; and a second process
/// speaking as one vehicle's autopilot is refused and never answered, as on a link of its own.
#[test]
fn a_fleet_shares_one_policy_socket_sorted_by_system_id_and_bound_per_vehicle() -> Result<()> {
    let fleet = free_udp_port().to_string();
    let dir = scratch_dir("sitl_fleet_link");
    let mut c = Command::new(bin("sitl"));
    c.args(["--udp", &free_udp_port().to_string()]).args([
        "--vehicles",
        "3",
        "--fleet-port",
        &fleet,
    ]);
    let mut sitl = Proc::spawn("sitl", c, &dir)?;
    let out = run_py("fleet_link_probe.py", &[&fleet], Duration::from_secs(120))?;
    assert_eq!(figure(&out, "systems_heard"), Some(3.0), "{out}");
    assert!(
        figure(&out, "mixed_datagrams").unwrap_or(0.0) >= 5.0,
        "{out}"
    );
    assert_eq!(figure(&out, "bad_frames"), Some(0.0), "{out}");
    assert_eq!(figure(&out, "rogue_received"), Some(0.0), "{out}");
    let status = sitl.interrupt(Duration::from_secs(10))?;
    assert!(status.success(), "{status}");
    let report = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    let what = format!("{report}\nprobe:\n{out}");
    assert!(
        figure(&report, "fleet_foreign_frames").unwrap_or(0.0) >= 1.0,
        "{what}"
    );
    assert_eq!(
        figure(&report, "fleet_malformed_datagrams"),
        Some(1.0),
        "{what}"
    );
    assert!(
        figure(&report, "policy_foreign_refused").unwrap_or(0.0) >= 1.0,
        "{what}"
    );
    Ok(())
}
