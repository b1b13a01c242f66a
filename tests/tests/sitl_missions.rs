//! The flight controller's own cascaded controller (the classical baseline) flies the paper's
//! default 11-checkpoint missions of both worlds for several seeds, in lockstep, through every
//! gate in order and without a crash; and a plan written by `mission generate` flies the same.

use anyhow::{Context, Result};
use integration_tests::{bin, figure, free_udp_port, run_with_timeout, scratch_dir};
use std::process::Command;
use std::time::Duration;

fn fly(args: &[&str]) -> Result<String> {
    let mut c = Command::new(bin("sitl"));
    c.args(["--udp", &free_udp_port().to_string()])
        .args(["--autopilot-port", &free_udp_port().to_string()])
        .args([
            "--lockstep",
            "--auto-start",
            "--exit-when-done",
            "--duration-s",
            "300",
        ])
        .args(args);
    let out = run_with_timeout(c, Duration::from_secs(120))?;
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    anyhow::ensure!(
        out.status.success(),
        "sitl {args:?} failed: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(text)
}

#[test]
fn own_controller_flies_every_default_mission_of_both_worlds() -> Result<()> {
    for world in ["open", "urban"] {
        for seed in ["1", "2", "3"] {
            let out = fly(&["--world", world, "--seed", seed, "--default-mission"])?;
            let what = format!("{world} world, seed {seed}:\n{out}");
            assert_eq!(figure(&out, "gates_passed"), Some(11.0), "{what}");
            assert_eq!(figure(&out, "missions_completed"), Some(1.0), "{what}");
            assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
            assert_eq!(figure(&out, "gates_passed_by_policy"), Some(0.0), "{what}");
            let t = figure(&out, "mission_time_s").context("mission_time_s")?;
            assert!(t > 10.0 && t < 200.0, "{what}");
        }
    }
    Ok(())
}

/// `mission generate --world WORLD --seed SEED --out DIR/NAME`: the plan's path.
fn generate(
    dir: &std::path::Path,
    name: &str,
    world: &str,
    seed: &str,
) -> Result<std::path::PathBuf> {
    let plan = dir.join(name);
    let mut g = Command::new(bin("mission"));
    g.args(["generate", "--world", world, "--seed", seed, "--out"])
        .arg(&plan);
    let out = run_with_timeout(g, Duration::from_secs(30))?;
    anyhow::ensure!(
        out.status.success(),
        "mission generate: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(plan)
}

#[test]
fn a_generated_plan_with_its_world_file_flies() -> Result<()> {
    let dir = scratch_dir("sitl_generated_plan");
    let plan = generate(&dir, "u.plan", "urban", "4")?;
    // --world open here: the world file beside the plan (urban, seed 4) must win.
    let out = fly(&["--mission", plan.to_str().unwrap(), "--world", "open"])?;
    assert_eq!(figure(&out, "gates_passed"), Some(11.0), "{out}");
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{out}");
    Ok(())
}

/// `make demo`'s ground station: `examples/fly_mission.py` uploads a generated plan to a running
/// `sitl`, flies it to the end and records the session as a `.tlog` that pymavlink reads back,
/// both directions (the vehicle's heartbeats and our MISSION_COUNT).
#[test]
fn the_demo_ground_station_flies_a_plan_and_records_a_readable_tlog() -> Result<()> {
    let dir = scratch_dir("sitl_demo_gcs");
    let plan = generate(&dir, "o.plan", "open", "1")?;
    let gcs = free_udp_port();
    let mut s = Command::new(bin("sitl"));
    s.args(["--udp", &gcs.to_string()])
        .args(["--autopilot-port", &free_udp_port().to_string()])
        .args(["--world", "open", "--seed", "1", "--speed", "10"]);
    let mut sitl = integration_tests::Proc::spawn("sitl", s, &dir)?;
    let tlog = dir.join("gcs.tlog");
    let mut f = Command::new(integration_tests::python());
    f.arg(integration_tests::repo_root().join("examples/fly_mission.py"))
        .arg(&plan)
        .args(["--connect", &format!("udpin:127.0.0.1:{gcs}")])
        .arg("--tlog")
        .arg(&tlog)
        .args(["--timeout-s", "120"]);
    let flown = run_with_timeout(f, Duration::from_secs(180));
    sitl.interrupt(Duration::from_secs(5))?;
    let flown = flown?;
    let summary = String::from_utf8_lossy(&flown.stdout).to_string();
    assert!(
        flown.status.success(),
        "{summary}\n{}",
        String::from_utf8_lossy(&flown.stderr)
    );
    let script = format!(
        "from pymavlink import mavutil\n\
         m = mavutil.mavlink_connection({:?})\n\
         hb = count = 0\n\
         while True:\n\
         \x20   msg = m.recv_match(type=['HEARTBEAT', 'MISSION_COUNT'])\n\
         \x20   if msg is None: break\n\
         \x20   if msg.get_type() == 'HEARTBEAT' and msg.get_srcSystem() == 1: hb += 1\n\
         \x20   if msg.get_type() == 'MISSION_COUNT' and msg.get_srcSystem() == 255: count += 1\n\
         print(f'vehicle_heartbeats: {{hb}}'); print(f'mission_counts_sent: {{count}}')\n",
        tlog.to_str().context("path")?
    );
    let mut py = Command::new(integration_tests::python());
    py.args(["-c", &script]);
    let read = run_with_timeout(py, Duration::from_secs(30))?;
    let text = String::from_utf8_lossy(&read.stdout).to_string();
    assert!(
        read.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&read.stderr)
    );
    assert!(
        figure(&text, "vehicle_heartbeats").unwrap_or(0.0) >= 1.0,
        "{text}"
    );
    assert!(
        figure(&text, "mission_counts_sent").unwrap_or(0.0) >= 1.0,
        "{text}"
    );
    Ok(())
}
