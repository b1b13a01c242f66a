//! The geofence and rally points of the `sitl` binary as ground stations use them: the real
//! process on loopback UDP, driven by pymavlink (tests/py/fence_check.py: bad fences refused,
//! arming outside refused, a breach acted on with GF_ACTION and the return landing at the rally
//! point), by MAVSDK (tests/py/fence_mavsdk_check.py: Geofence.upload_geofence, the breach
//! returns home) and by MAVProxy (`fence load`, its fence module's breach and OK from
//! SYS_STATUS, the return).

use anyhow::Result;
use integration_tests::{figure, run_py, scratch_dir, sitl_checks, spawn_sitl};
use std::process::Command;
use std::time::Duration;

#[test]
fn a_bad_fence_is_refused_and_arming_outside_the_fence_too() -> Result<()> {
    sitl_checks(
        "fence_check.py",
        "sitl_fence_refused",
        &["refused", "prearm"],
        &[],
    )?;
    Ok(())
}

#[test]
fn leaving_the_fence_returns_and_lands_at_the_rally_point() -> Result<()> {
    let out = sitl_checks(
        "fence_check.py",
        "sitl_fence_breach",
        &["breach"],
        &["--speed", "2"],
    )?;
    let d = figure(&out, "fence_landing_from_rally_m").expect("the landing's distance");
    assert!(d < 2.0, "{out}");
    eprintln!("{out}");
    Ok(())
}

#[test]
fn mavsdk_uploads_a_geofence_and_the_breach_returns_home() -> Result<()> {
    let (mut p, port, _, _) = spawn_sitl("sitl_fence_mavsdk", &["--speed", "2"])?;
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

/// A fence polygon in the waypoint-file format MAVProxy's `fence load` reads (QGC WPL 110):
/// a square of half side `half_m` around PX4 SITL's home, each vertex carrying `count`.
fn fence_file(half_m: f64, count: usize, vertices: usize) -> String {
    // PX4 SITL's home (mission::PX4_SITL_HOME); metres per degree on PX4's sphere.
    let (lat0, lon0) = (47.397742_f64, 8.545594_f64);
    let m_per_deg = 6_371_000.0 * std::f64::consts::PI / 180.0;
    let pts = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
    let mut out = String::from("QGC WPL 110\n");
    for (i, (n, e)) in pts.iter().take(vertices).enumerate() {
        let lat = lat0 + n * half_m / m_per_deg;
        let lon = lon0 + e * half_m / (m_per_deg * lat0.to_radians().cos());
        out.push_str(&format!(
            "{i}\t0\t3\t5001\t{count}\t0\t0\t0\t{lat:.7}\t{lon:.7}\t0\t1\n"
        ));
    }
    out
}

#[test]
fn mavproxy_loads_a_fence_and_sees_the_breach_and_the_return() -> Result<()> {
    use integration_tests::{python, wait_for_text};
    use std::io::Write;
    let dir = scratch_dir("sitl_fence_mavproxy");
    std::fs::write(dir.join("bad.txt"), fence_file(30.0, 2, 2))?;
    std::fs::write(dir.join("good.txt"), fence_file(30.0, 4, 4))?;
    let (mut p, port, _, _) = spawn_sitl("sitl_fence_mavproxy_sitl", &["--speed", "2"])?;
    let mavproxy = python()
        .parent()
        .ok_or_else(|| anyhow::anyhow!("venv bin"))?
        .join("mavproxy.py");
    let mut c = Command::new(python());
    c.arg(&mavproxy)
        .args(["--master", &format!("udpin:127.0.0.1:{port}")])
        .args(["--state-basedir"])
        .arg(&dir)
        .current_dir(&dir)
        .stdin(std::process::Stdio::piped())
        .stdout(std::fs::File::create(dir.join("mavproxy.stdout"))?)
        .stderr(std::fs::File::create(dir.join("mavproxy.stderr"))?);
    let mut mp = c.spawn()?;
    let out = dir.join("mavproxy.stdout");
    let t = Duration::from_secs(60);
    let session = (|| -> Result<()> {
        let stdin = mp
            .stdin
            .as_mut()
            .ok_or_else(|| anyhow::anyhow!("MAVProxy stdin"))?;
        let mut say = |line: &str| -> Result<()> {
            stdin.write_all(line.as_bytes())?;
            stdin.write_all(b"\n")?;
            stdin.flush()?;
            Ok(())
        };
        wait_for_text(&out, "online system 1", t)?;
        // A polygon of 2 vertices: refused, and the vehicle says why (MAVProxy prints the
        // STATUSTEXT's chunks as they come).
        say("fence load bad.txt")?;
        wait_for_text(&out, "TYPE_FENCE: ERROR", t)?;
        wait_for_text(
            &out,
            "Geofence upload refused: item 0: param1 (vertex co",
            t,
        )?;
        say("fence load good.txt")?;
        wait_for_text(&out, "TYPE_FENCE: ACCEPTED", t)?;
        // MAVProxy's fence module reads SYS_STATUS's GEOFENCE bits.
        wait_for_text(&out, "fence present", t)?;
        wait_for_text(&out, "fence enabled", t)?;
        wait_for_text(&out, "parameters", t)?;
        say("param set GF_ACTION 3")?;
        say("param set RTL_RETURN_ALT 5")?;
        say("arm throttle")?;
        wait_for_text(&out, "ARMED", t)?;
        say("long NAV_TAKEOFF 0 0 0 nan nan nan nan")?;
        wait_for_text(&out, "Mode: Hold", t)?;
        // 70 m north (outside), 2.5 m above home (488 m AMSL): COMMAND_LONG's degrees.
        say("long DO_REPOSITION -1 1 0 nan 47.3983715 8.545594 490.5")?;
        wait_for_text(&out, "fence breach", t)?;
        wait_for_text(&out, "Geofence violation: approaching or outside geofen", t)?;
        wait_for_text(&out, "Mode: Return", t)?;
        wait_for_text(&out, "fence OK", t)?;
        wait_for_text(&out, "DISARMED", Duration::from_secs(90))?;
        Ok(())
    })();
    let _ = mp.kill();
    let _ = mp.wait();
    let status = p.interrupt(Duration::from_secs(5))?;
    if let Err(e) = session {
        let text = std::fs::read_to_string(&out).unwrap_or_default();
        anyhow::bail!("{e}\nMAVProxy said:\n{text}");
    }
    assert!(status.success(), "sitl exited with {status}");
    let text = std::fs::read_to_string(&out)?;
    let n = text
        .matches("Geofence violation: approaching or outside geofen")
        .count();
    assert_eq!(n, 1, "{text}");
    Ok(())
}
