//! The geofence and rally points of the `sitl` binary as a ground station uses them: the real
//! process on loopback UDP, driven by pymavlink (tests/py/fence_check.py): fence and rally plans
//! uploaded with the mission protocol, bad fences refused, a breach acted on with GF_ACTION and
//! the return landing at the rally point.

use anyhow::Result;
use integration_tests::{Proc, bin, figure, free_udp_port, run_py, scratch_dir};
use std::process::Command;
use std::time::Duration;

fn sitl(test: &str, extra: &[&str]) -> Result<(Proc, u16)> {
    let dir = scratch_dir(test);
    let port = free_udp_port();
    let ap = free_udp_port();
    let mut c = Command::new(bin("sitl"));
    c.args([
        "--udp",
        &port.to_string(),
        "--autopilot-port",
        &ap.to_string(),
    ]);
    c.args(extra);
    let p = Proc::spawn("sitl", c, &dir)?;
    Ok((p, port))
}

fn checks(test: &str, names: &[&str], extra: &[&str]) -> Result<String> {
    let (mut p, port) = sitl(test, extra)?;
    let port_s = port.to_string();
    let mut args = vec![port_s.as_str()];
    args.extend_from_slice(names);
    let out = run_py("fence_check.py", &args, Duration::from_secs(240));
    let status = p.interrupt(Duration::from_secs(5))?;
    let out = out?;
    for n in names {
        assert!(
            out.contains(&format!("check {n}: ok")),
            "{n} did not pass:\n{out}"
        );
    }
    assert!(status.success(), "sitl exited with {status}");
    Ok(out)
}

#[test]
fn a_bad_fence_is_refused_and_arming_outside_the_fence_too() -> Result<()> {
    checks("sitl_fence_refused", &["refused", "prearm"], &[])?;
    Ok(())
}

#[test]
fn leaving_the_fence_returns_and_lands_at_the_rally_point() -> Result<()> {
    let out = checks("sitl_fence_breach", &["breach"], &["--speed", "2"])?;
    let d = figure(&out, "fence_landing_from_rally_m").expect("the landing's distance");
    assert!(d < 2.0, "{out}");
    eprintln!("{out}");
    Ok(())
}

#[test]
fn mavsdk_uploads_a_geofence_and_the_breach_returns_home() -> Result<()> {
    let (mut p, port) = sitl("sitl_fence_mavsdk", &["--speed", "2"])?;
    let out = run_py(
        "fence_mavsdk_check.py",
        &[&port.to_string()],
        Duration::from_secs(240),
    );
    let status = p.interrupt(Duration::from_secs(5))?;
    let out = out?;
    for step in [
        "connected",
        "upload_download",
        "takeoff",
        "breach_return",
        "landed_home",
    ] {
        assert!(
            out.contains(&format!("mavsdk_fence {step}: ok")),
            "{step} did not pass:\n{out}"
        );
    }
    assert!(status.success(), "sitl exited with {status}");
    eprintln!("{out}");
    Ok(())
}
