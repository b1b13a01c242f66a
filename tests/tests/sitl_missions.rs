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

#[test]
fn a_generated_plan_with_its_world_file_flies() -> Result<()> {
    let dir = scratch_dir("sitl_generated_plan");
    let plan = dir.join("u.plan");
    let mut g = Command::new(bin("mission"));
    g.args(["generate", "--world", "urban", "--seed", "4", "--out"])
        .arg(&plan);
    let out = run_with_timeout(g, Duration::from_secs(30))?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // --world open here: the world file beside the plan (urban, seed 4) must win.
    let out = fly(&["--mission", plan.to_str().unwrap(), "--world", "open"])?;
    assert_eq!(figure(&out, "gates_passed"), Some(11.0), "{out}");
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{out}");
    Ok(())
}
