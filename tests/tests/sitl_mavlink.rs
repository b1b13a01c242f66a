//! The `sitl` binary as a ground station sees it: the real process on loopback UDP, driven by
//! pymavlink (tests/py/sitl_gcs_check.py) and by MAVProxy, with its `.tlog` read back by
//! pymavlink.

use anyhow::{Context, Result};
use integration_tests::{
    bin, figure, python, run_py, run_with_timeout, scratch_dir, sitl_checks, spawn_sitl,
    wait_for_datagram, wait_for_text,
};
use std::process::Command;
use std::time::Duration;

#[test]
fn heartbeat_telemetry_parameters_and_commands() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_basics",
        &[
            "heartbeat",
            "telemetry",
            "params",
            "qgc_setup",
            "unsupported",
            "long_text",
            "services",
            "malformed",
        ],
        &[],
    )?;
    Ok(())
}

#[test]
fn mission_upload_download_clear_and_a_refused_upload() -> Result<()> {
    sitl_checks("sitl_gcs_check.py", "sitl_mission", &["mission"], &[])?;
    Ok(())
}

#[test]
fn arming_is_refused_when_a_prearm_check_fails() -> Result<()> {
    sitl_checks("sitl_gcs_check.py", "sitl_prearm", &["prearm"], &[])?;
    Ok(())
}

#[test]
fn takeoff_to_mis_takeoff_alt_then_land_and_auto_disarm() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_takeoff_land",
        &["takeoff_land"],
        &["--speed", "3"],
    )?;
    Ok(())
}

#[test]
fn qgc_takeoff_slider_takes_off_to_the_height_asked_for() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_qgc_takeoff",
        &["qgc_takeoff"],
        &["--speed", "3"],
    )?;
    Ok(())
}

#[test]
fn reposition_without_a_position_changes_height_and_heading_only() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_reposition",
        &["reposition"],
        &["--speed", "3"],
    )?;
    Ok(())
}

#[test]
fn a_fall_after_a_kill_is_a_crash() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_kill_fall",
        &["kill_fall"],
        &["--speed", "3"],
    )?;
    Ok(())
}

#[test]
fn return_to_launch_lands_at_home() -> Result<()> {
    sitl_checks("sitl_gcs_check.py", "sitl_rtl", &["rtl"], &["--speed", "3"])?;
    Ok(())
}

#[test]
fn a_plain_qgc_plan_takes_off_to_its_height_and_returns_at_its_end() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_qgc_plan",
        &["qgc_plan"],
        &["--speed", "3"],
    )?;
    Ok(())
}

#[test]
fn do_orbit_circles_the_point_at_its_radius() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_orbit",
        &["orbit"],
        &["--speed", "2"],
    )?;
    Ok(())
}

#[test]
fn each_vehicle_of_a_fleet_returns_to_its_own_pad() -> Result<()> {
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_fleet_home",
        &["fleet_home"],
        &["--vehicles", "2", "--speed", "3"],
    )?;
    Ok(())
}

#[test]
fn ground_station_loss_triggers_nav_dll_act() -> Result<()> {
    // Wall-clock failsafe even when simulation runs faster than real time.
    sitl_checks(
        "sitl_gcs_check.py",
        "sitl_gcs_loss",
        &["gcs_loss"],
        &["--speed", "3"],
    )?;
    Ok(())
}

#[test]
fn mavproxy_arms_it_and_the_tlog_records_the_session() -> Result<()> {
    let dir = scratch_dir("sitl_mavproxy");
    let tlog = dir.join("run.tlog");
    let (mut p, port, _, _) =
        spawn_sitl("sitl_mavproxy_sitl", &["--tlog", tlog.to_str().unwrap()])?;
    let mavproxy = python().parent().context("venv bin")?.join("mavproxy.py");
    // An operator's session: MAVProxy connects, then the operator types `arm throttle`.
    let mut c = Command::new(python());
    c.arg(&mavproxy)
        .args(["--master", &format!("udpin:127.0.0.1:{port}")])
        .args(["--state-basedir"])
        .arg(&dir)
        .current_dir(&dir)
        .stdin(std::process::Stdio::piped())
        .stdout(std::fs::File::create(dir.join("mavproxy.stdout"))?)
        .stderr(std::fs::File::create(dir.join("mavproxy.stderr"))?);
    let mut mp = c.spawn().context("starting MAVProxy")?;
    // Until MAVProxy has heard the vehicle (its "online system 1" line).
    let mp_out = dir.join("mavproxy.stdout");
    let heard = wait_for_text(&mp_out, "online system 1", Duration::from_secs(60));
    if heard.is_err() {
        let _ = mp.kill();
    }
    heard?;
    {
        use std::io::Write;
        let stdin = mp.stdin.as_mut().context("MAVProxy stdin")?;
        stdin.write_all(b"arm throttle\n")?;
        stdin.flush()?;
    }
    // Until MAVProxy reports the vehicle armed (its "ARMED" line on the armed heartbeat).
    let armed = wait_for_text(&mp_out, "ARMED", Duration::from_secs(60));
    // Then an integer parameter as the operator sets it, once MAVProxy has the parameters
    // ("Received N parameters"): it encodes the int bytewise for a PX4 autopilot, and shows the
    // value the vehicle echoes.
    let set = armed.and_then(|_| {
        wait_for_text(&mp_out, "parameters", Duration::from_secs(60))?;
        let stdin = mp.stdin.as_mut().context("MAVProxy stdin")?;
        use std::io::Write;
        stdin.write_all(b"param set NAV_DLL_ACT 2\n")?;
        stdin.flush()?;
        // `param show` prints MAVProxy's copy, which the vehicle's echo updates: ask again
        // each time an answer still shows the old value, until it shows 2.
        let mut asked = 0;
        integration_tests::wait_for(
            "MAVProxy showing NAV_DLL_ACT 2",
            Duration::from_secs(60),
            || {
                let text = std::fs::read_to_string(&mp_out).unwrap_or_default();
                let shown: Vec<String> = text
                    .lines()
                    .filter_map(|l| {
                        let mut w = l.rsplit("> ").next().unwrap_or(l).split_whitespace();
                        (w.next() == Some("NAV_DLL_ACT"))
                            .then(|| w.next().unwrap_or("").to_string())
                    })
                    .collect();
                if shown.last().is_some_and(|v| v == "2") {
                    return true;
                }
                if shown.len() >= asked {
                    let _ = stdin.write_all(b"param show NAV_DLL_ACT\n");
                    let _ = stdin.flush();
                    asked = shown.len() + 1;
                }
                false
            },
        )
    });
    let _ = mp.kill();
    let _ = mp.wait();
    p.interrupt(Duration::from_secs(5))?;
    set?;
    // The log holds our heartbeats, armed by MAVProxy's command, and MAVProxy's own.
    let script = format!(
        "from pymavlink import mavutil\n\
         m = mavutil.mavlink_connection({:?})\n\
         import struct\n\
         armed = gcs = n = nav2 = 0\n\
         while True:\n\
         \x20   msg = m.recv_match(type=['HEARTBEAT', 'PARAM_VALUE'])\n\
         \x20   if msg is None: break\n\
         \x20   if msg.get_type() == 'PARAM_VALUE':\n\
         \x20       v = struct.unpack('<i', struct.pack('<f', msg.param_value))[0]\n\
         \x20       if msg.param_id == 'NAV_DLL_ACT' and v == 2: nav2 += 1\n\
         \x20       continue\n\
         \x20   n += 1\n\
         \x20   if msg.get_srcSystem() == 1 and msg.base_mode & 128: armed += 1\n\
         \x20   if msg.type == 6: gcs += 1\n\
         print(f'heartbeats: {{n}}'); print(f'armed: {{armed}}'); print(f'gcs: {{gcs}}')\n\
         print(f'nav_dll_act_2: {{nav2}}')\n",
        tlog.to_str().unwrap()
    );
    let out = run_with_timeout(
        {
            let mut c = Command::new(python());
            c.args(["-c", &script]);
            c
        },
        Duration::from_secs(30),
    )?;
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // At least one of ours and one of MAVProxy's (the session lasts as long as it takes).
    assert!(figure(&text, "heartbeats").unwrap_or(0.0) >= 2.0, "{text}");
    assert!(
        figure(&text, "armed").unwrap_or(0.0) >= 1.0,
        "MAVProxy's `arm throttle` did not arm it: {text}"
    );
    assert!(figure(&text, "gcs").unwrap_or(0.0) >= 1.0, "{text}");
    // No fence is set: MAVProxy, which reads a clear GEOFENCE health bit as a breach, says none.
    let session = std::fs::read_to_string(&mp_out).unwrap_or_default();
    assert!(!session.contains("fence breach"), "{session}");
    // The vehicle's own PARAM_VALUE (in its tlog) says NAV_DLL_ACT is 2, bytewise.
    assert!(
        figure(&text, "nav_dll_act_2").unwrap_or(0.0) >= 1.0,
        "MAVProxy's `param set NAV_DLL_ACT 2` did not take: {text}"
    );
    Ok(())
}

#[test]
fn mavsdk_finds_it_healthy_arms_takes_off_and_lands() -> Result<()> {
    let (mut p, port, _, _dir) = spawn_sitl("sitl_mavsdk", &["--speed", "2"])?;
    let out = run_py(
        "sitl_mavsdk_check.py",
        &[&port.to_string()],
        Duration::from_secs(180),
    );
    p.interrupt(Duration::from_secs(5))?;
    let out = out?;
    for step in [
        "connected",
        "health_armable",
        "param_int",
        "arm",
        "takeoff",
        "goto_location",
        "do_orbit",
        "land_disarm",
    ] {
        assert!(
            out.contains(&format!("mavsdk {step}: ok")),
            "MAVSDK step {step} failed:\n{out}"
        );
    }
    assert!(out.contains("mavsdk flight_mode: HOLD"), "{out}");
    Ok(())
}

#[test]
fn exit_report_counts_what_was_dropped() -> Result<()> {
    let (mut p, port, _, dir) = spawn_sitl("sitl_report", &[])?;
    // Until it talks to the ground station's port: its run loop and signal handlers are up.
    wait_for_datagram(port, Duration::from_secs(30))?;
    p.interrupt(Duration::from_secs(5))?;
    let out = std::fs::read_to_string(dir.join("sitl.stdout")).unwrap_or_default();
    assert!(figure(&out, "sim_time_s").is_some(), "{out}");
    assert!(figure(&out, "gcs_malformed_datagrams").is_some(), "{out}");
    Ok(())
}

/// A ground station on another host (QGroundControl in a VM, on a container's host): with
/// `--gcs-bind 0.0.0.0 --gcs-partner IP` the vehicle sends to that address and answers a peer
/// that is not on loopback; bound to loopback (the default) it does not answer that peer. Run in
/// a network namespace of the test's own (`unshare -n`, so the fixed ports cannot collide),
/// where 10.200.0.1 is a second address that is not loopback.
#[test]
fn a_ground_station_on_another_address_connects_only_when_bound_wider() -> Result<()> {
    let dir = scratch_dir("sitl_gcs_bind");
    // The client is bound to 10.200.0.1, so what it sends comes from that address.
    let check = "import sys\n\
                 from pymavlink import mavutil\n\
                 c = mavutil.mavlink_connection('udpin:10.200.0.1:14550', source_system=255)\n\
                 hb = c.wait_heartbeat(timeout=30)\n\
                 assert hb is not None, 'no heartbeat'\n\
                 p = None\n\
                 for _ in range(int(sys.argv[1])):\n\
                 \x20   c.mav.param_request_read_send(1, 1, b'MIS_TAKEOFF_ALT', -1)\n\
                 \x20   p = c.recv_match(type='PARAM_VALUE', blocking=True, timeout=1)\n\
                 \x20   if p is not None: break\n\
                 print(sys.argv[2] + ':', 1 if p is not None else 0)\n";
    std::fs::write(dir.join("check.py"), check)?;
    let run = |bind: &str, tries: u32, name: &str| {
        format!(
            "{sitl} --udp 14550 --autopilot-port 14540 --gcs-bind {bind} --gcs-partner 10.200.0.1 \
               --duration-s 120 > {dir}/sitl-{name}.out 2>&1 &\n\
             {py} {dir}/check.py {tries} {name}\n\
             kill -INT $!\n\
             wait\n",
            sitl = bin("sitl").display(),
            py = python().display(),
            dir = dir.display()
        )
    };
    let script = format!(
        "set -e\nip link set lo up\nip addr add 10.200.0.1/32 dev lo\n{}{}",
        run("127.0.0.1", 5, "answered_bound_to_loopback"),
        run("0.0.0.0", 20, "answered_bound_to_any")
    );
    let mut c = Command::new("unshare");
    c.args(["-n", "bash", "-c", &script]);
    let out = run_with_timeout(c, Duration::from_secs(180))?;
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        figure(&text, "answered_bound_to_loopback"),
        Some(0.0),
        "{text}"
    );
    assert_eq!(figure(&text, "answered_bound_to_any"), Some(1.0), "{text}");
    Ok(())
}

/// Issue 16, item 6: a busy lockstep sitl (16 vehicles flying on their own controller, no
/// autopilot, so it never waits) ignored SIGINT and died on SIGTERM without its figures. Both
/// now stop it with its exit report and a `.tlog` that pymavlink reads to its end.
#[test]
fn sigint_and_sigterm_stop_a_busy_lockstep_fleet_with_its_figures() -> Result<()> {
    for sig in ["INT", "TERM"] {
        let name = format!("sitl_signal_{sig}");
        let tlog = scratch_dir(&name).join("run.tlog");
        let (mut p, port, _, dir) = spawn_sitl(
            &name,
            &[
                "--lockstep",
                "--vehicles",
                "16",
                "--default-mission",
                "--auto-start",
                "--tlog",
                tlog.to_str().unwrap(),
            ],
        )?;
        // It runs (and streams to the ground-station port) before the signal.
        wait_for_datagram(port, Duration::from_secs(20))?;
        let status = p.signal(sig, Duration::from_secs(10))?;
        assert!(status.success(), "SIG{sig}: {status}");
        let out = std::fs::read_to_string(dir.join("sitl.stdout"))?;
        let steps = figure(&out, "vehicle_steps").context("no exit report")?;
        assert!(steps > 0.0, "SIG{sig}: {out}");
        let script = format!(
            "from pymavlink import mavutil\nm = mavutil.mavlink_connection({:?})\nn = 0\n\
             while m.recv_match() is not None: n += 1\nprint('frames:', n)",
            tlog.to_str().unwrap()
        );
        let read = run_with_timeout(
            {
                let mut c = Command::new(python());
                c.args(["-c", &script]);
                c
            },
            Duration::from_secs(60),
        )?;
        let n = String::from_utf8_lossy(&read.stdout).to_string();
        assert!(figure(&n, "frames").unwrap_or(0.0) > 0.0, "SIG{sig}: {n}");
    }
    Ok(())
}
