//! MAVLink FTP of the `sitl` binary's storage directory (`--storage`) and its ULog flight logs
//! (LOG_REQUEST_LIST / LOG_REQUEST_DATA / LOG_ERASE, read back with pyulog), with real clients:
//! pymavlink's `mavftp` and hand-made requests (tests/py/ftp_check.py), and MAVProxy's `ftp`
//! and `log` modules as an operator types them. MAVProxy also asks for its parameters over FTP at connect
//! (`@PARAM/param.pck`); the test prints how long it took to have them (a figure for the
//! README, not an assertion).

use anyhow::{Context, Result};
use integration_tests::{
    Proc, bin, free_udp_port, python, run_py, scratch_dir, spawn_sitl, wait_for, wait_for_text,
};
use std::io::Write;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// The MAVLink CRC32 (mavlink-devguide `en/guide/crc.md`: reflected 0x04C11DB7, no initial or
/// final inversion), bit by bit: an oracle independent of the server's table.
fn mavlink_crc32(data: &[u8]) -> u32 {
    let mut crc = 0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    crc
}

#[test]
fn pymavlink_transfers_files_and_hostile_requests_are_refused() -> Result<()> {
    let dir = scratch_dir("sitl_ftp_pymavlink_storage");
    let storage = dir.join("root");
    let (mut p, port, _, _) = spawn_sitl(
        "sitl_ftp_pymavlink",
        &["--storage", storage.to_str().context("path")?],
    )?;
    let out = run_py(
        "ftp_check.py",
        &[
            &port.to_string(),
            storage.to_str().context("path")?,
            "capability",
            "transfer",
            "hostile",
            "resend",
        ],
        Duration::from_secs(240),
    );
    let status = p.interrupt(Duration::from_secs(5))?;
    let out = out?;
    for n in ["capability", "transfer", "hostile", "resend"] {
        assert!(
            out.contains(&format!("check {n}: ok")),
            "{n} did not pass:\n{out}"
        );
    }
    assert!(status.success(), "sitl exited with {status}");
    // The `log/` PX4 SITL makes in its rootfs at start.
    assert!(storage.join("log").is_dir());
    Ok(())
}

#[test]
fn a_flight_leaves_a_ulog_that_the_log_protocol_downloads_and_pyulog_reads() -> Result<()> {
    let dir = scratch_dir("sitl_ftp_ulog_storage");
    let storage = dir.join("root");
    let (mut p, port, _, _) = spawn_sitl(
        "sitl_ftp_ulog",
        &["--storage", storage.to_str().context("path")?],
    )?;
    let out = run_py(
        "ftp_check.py",
        &[&port.to_string(), storage.to_str().context("path")?, "ulog"],
        Duration::from_secs(240),
    );
    let status = p.interrupt(Duration::from_secs(5))?;
    let out = out?;
    assert!(out.contains("check ulog: ok"), "{out}");
    assert!(status.success(), "sitl exited with {status}");
    println!("{out}");
    Ok(())
}

/// Types `line` into MAVProxy.
fn type_line(mp: &mut std::process::Child, line: &str) -> Result<()> {
    let stdin = mp.stdin.as_mut().context("MAVProxy stdin")?;
    stdin.write_all(line.as_bytes())?;
    stdin.write_all(b"\n")?;
    stdin.flush()?;
    Ok(())
}

/// Whether MAVProxy's output has a "Received N parameters" line.
fn has_parameters(out: &Path) -> bool {
    std::fs::read_to_string(out).is_ok_and(|t| {
        t.lines()
            .any(|l| l.contains("Received ") && l.contains(" parameters"))
    })
}

#[test]
fn mavproxy_ftp_put_list_crc_get_rm_log_download_and_its_parameters_at_connect() -> Result<()> {
    let dir = scratch_dir("sitl_ftp_mavproxy");
    let storage = dir.join("root");
    let (mut p, port, _, _) = spawn_sitl(
        "sitl_ftp_mavproxy_sitl",
        &["--storage", storage.to_str().context("path")?],
    )?;
    // A file that is not a whole number of 239-byte chunks and needs two bursts.
    let data: Vec<u8> = (0..50_000u32).map(|i| (i * 131 + i / 239) as u8).collect();
    let up = dir.join("up.bin");
    std::fs::write(&up, &data)?;
    let down = dir.join("down.bin");
    let ulg = dir.join("flight.ulg");

    let mavproxy = python().parent().context("venv bin")?.join("mavproxy.py");
    let mp_out = dir.join("mavproxy.stdout");
    let mut c = Command::new(python());
    c.arg(&mavproxy)
        .args(["--master", &format!("udpin:127.0.0.1:{port}")])
        .args(["--state-basedir"])
        .arg(&dir)
        .current_dir(&dir)
        .stdin(std::process::Stdio::piped())
        .stdout(std::fs::File::create(&mp_out)?)
        .stderr(std::fs::File::create(dir.join("mavproxy.stderr"))?);
    let t0 = Instant::now();
    let mut mp = c.spawn().context("starting MAVProxy")?;
    let run = (|| -> Result<()> {
        // MAVProxy asks for @PARAM/param.pck over FTP first; the vehicle has no such file and
        // says so (FileNotFound), and MAVProxy falls back to PARAM_REQUEST_LIST at once.
        wait_for("MAVProxy's parameters", Duration::from_secs(90), || {
            has_parameters(&mp_out)
        })?;
        println!(
            "mavproxy_connect_to_parameters_s: {:.2}",
            t0.elapsed().as_secs_f64()
        );
        type_line(&mut mp, &format!("ftp put {} /up.bin", up.display()))?;
        wait_for_text(
            &mp_out,
            "Sent file of length 50000",
            Duration::from_secs(60),
        )?;
        assert_eq!(std::fs::read(storage.join("up.bin"))?, data);
        type_line(&mut mp, "ftp list /")?;
        wait_for_text(&mp_out, "up.bin\t50000", Duration::from_secs(30))?;
        type_line(&mut mp, "ftp crc /up.bin")?;
        let crc = format!("crc: /up.bin {:#010x}", mavlink_crc32(&data));
        wait_for_text(&mp_out, &crc, Duration::from_secs(30))?;
        type_line(&mut mp, &format!("ftp get /up.bin {}", down.display()))?;
        wait_for_text(&mp_out, "Wrote 50000 bytes", Duration::from_secs(60))?;
        // MAVProxy prints "Wrote" (`check_read_finished`) before it drops, and so closes, the
        // file (`terminate_session`: `self.fh = None`): its last write can still be in Python's
        // buffer then (a CI run read 49,951 of the 50,000 bytes). `ftp status` is handled after
        // that in MAVProxy's main loop and says "No transfer in progress" once the transfer's
        // worker is gone and its file closed.
        type_line(&mut mp, "ftp status")?;
        wait_for_text(&mp_out, "No transfer in progress", Duration::from_secs(30))?;
        assert_eq!(std::fs::read(&down)?, data, "ftp get gave other bytes");
        type_line(&mut mp, "ftp rm /up.bin")?;
        wait_for("ftp rm to remove the file", Duration::from_secs(30), || {
            !storage.join("up.bin").exists()
        })?;
        // A flight log, as the operator fetches it: arm, disarm, `log list`, `log download`.
        type_line(&mut mp, "arm throttle")?;
        wait_for_text(&mp_out, "ARMED", Duration::from_secs(60))?;
        type_line(&mut mp, "disarm")?;
        wait_for_text(&mp_out, "DISARMED", Duration::from_secs(60))?;
        type_line(&mut mp, "log list")?;
        wait_for_text(&mp_out, "Log 0  numLogs 1", Duration::from_secs(30))?;
        type_line(&mut mp, &format!("log download 0 {}", ulg.display()))?;
        wait_for_text(&mp_out, "Finished downloading", Duration::from_secs(60))?;
        Ok(())
    })();
    let _ = mp.kill();
    let _ = mp.wait();
    let status = p.interrupt(Duration::from_secs(5))?;
    if let Err(e) = run {
        let text = std::fs::read_to_string(&mp_out).unwrap_or_default();
        return Err(e.context(format!("MAVProxy said:\n{text}")));
    }
    assert!(status.success(), "sitl exited with {status}");
    let text = std::fs::read_to_string(&mp_out)?;
    assert!(!text.contains("Remove failed"), "{text}");
    // The log MAVProxy downloaded is the vehicle's file, byte for byte, and a ULog.
    let got = std::fs::read(&ulg)?;
    let on_disk = std::fs::read(storage.join("log/sess001/log001.ulg"))?;
    assert!(
        got == on_disk,
        "{} bytes downloaded, {} on disk",
        got.len(),
        on_disk.len()
    );
    assert_eq!(&got[..7], b"ULog\x01\x12\x35");
    Ok(())
}

#[test]
fn each_vehicle_of_a_fleet_has_its_own_storage() -> Result<()> {
    let dir = scratch_dir("sitl_ftp_fleet_storage");
    let storage = dir.join("rootfs");
    let ap = integration_tests::free_udp_port_block(2);
    let mut c = Command::new(bin("sitl"));
    c.args(["--udp", &free_udp_port().to_string()])
        .args(["--autopilot-port", &ap.to_string(), "--vehicles", "2"])
        .arg("--storage")
        .arg(&storage);
    let mut p = Proc::spawn("sitl", c, &dir)?;
    // As PX4 SITL instance i runs in rootfs/i: DIR/0 and DIR/1, each with its log/.
    let made = wait_for("both storage directories", Duration::from_secs(30), || {
        storage.join("0/log").is_dir() && storage.join("1/log").is_dir()
    });
    let status = p.interrupt(Duration::from_secs(5))?;
    made?;
    assert!(status.success(), "sitl exited with {status}");
    Ok(())
}
