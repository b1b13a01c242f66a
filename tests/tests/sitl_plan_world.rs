//! Issue 16 (low): a missing world file beside a plan silently fell back to `--world`: a
//! generated urban plan whose `.world.json` went missing was flown in the open world (or
//! another seed's buildings) without a word. Now sitl says so, naming the file and the world
//! it flies instead (a warning, since a plan drawn in QGroundControl has no world file).

use std::process::Command;
use std::time::Duration;

use anyhow::Result;
use integration_tests::{bin, free_udp_port, run_with_timeout, scratch_dir};

fn run_sitl(plan: &std::path::Path, storage: &std::path::Path) -> Result<String> {
    let mut c = Command::new(bin("sitl"));
    c.arg("--mission")
        .arg(plan)
        .args(["--lockstep", "--duration-s", "0.05", "--storage"])
        .arg(storage)
        .args(["--udp", &free_udp_port().to_string()])
        .args(["--autopilot-port", &free_udp_port().to_string()]);
    let out = run_with_timeout(c, Duration::from_secs(60))?;
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    Ok(err)
}

#[test]
fn a_missing_world_file_beside_a_plan_is_warned_about() -> Result<()> {
    let dir = scratch_dir("sitl_plan_world");
    let plan = dir.join("u.plan");
    let mut g = Command::new(bin("mission"));
    g.args(["generate", "--world", "urban", "--seed", "3", "--out"])
        .arg(&plan);
    let out = run_with_timeout(g, Duration::from_secs(60))?;
    assert!(out.status.success());
    // `mission generate` writes X.world.json beside X.plan.
    let world = dir.join("u.world.json");
    assert!(world.exists());
    // With its world: no warning.
    let err = run_sitl(&plan, &dir.join("rootfs"))?;
    assert!(!err.contains("warning: no world file"), "{err}");
    std::fs::remove_file(&world)?;
    let err = run_sitl(&plan, &dir.join("rootfs"))?;
    assert!(
        err.contains(&format!(
            "sitl: warning: no world file {} beside the plan: flying --world open (seed 1)",
            world.display()
        )),
        "{err}"
    );
    Ok(())
}
