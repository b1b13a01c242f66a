//! MAVLink 2 message signing on both links (issue 16 item 3: signatures were skipped and never
//! checked, SETUP_SIGNING was dropped, and unsigned, wrong-key and replayed frames were obeyed).
//! `sitl --signing-key` against pymavlink with the same key (`tests/py/signing_check.py`), the
//! key file's checks at start, the `.tlog` without signatures, and a lockstep flight of
//! `sitl --signing-key` with `autopilot --signing-key`: with the same key the policy flies
//! every gate, with another one the autopilot is refused and the own controller flies.

use anyhow::{Context, Result};
use integration_tests::{
    Proc, bin, figure, free_udp_port, repo_root, run_py, run_with_timeout, scratch_dir,
};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A key file `name` in `dir` with `hex` in it and mode `mode`.
fn key_file(dir: &Path, name: &str, hex: &str, mode: u32) -> Result<PathBuf> {
    let p = dir.join(name);
    std::fs::write(&p, format!("{hex}\n"))?;
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode))?;
    Ok(p)
}

/// A fresh random key as 64 hexadecimal characters.
fn random_hex() -> Result<String> {
    let mut b = [0u8; 32];
    use std::io::Read;
    std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

fn sitl_cmd(gcs: u16, policy: u16) -> Command {
    let mut s = Command::new(bin("sitl"));
    s.args(["--udp", &gcs.to_string()])
        .args(["--autopilot-port", &policy.to_string()]);
    s
}

fn autopilot_cmd(policy: u16) -> Command {
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(repo_root().join("policies/uav.onnx"))
        .args([
            "--quiet",
            "--connect",
            &format!("udpout:127.0.0.1:{policy}"),
        ]);
    a
}

#[test]
fn a_key_file_others_can_read_or_that_is_no_key_is_refused_at_start() -> Result<()> {
    let dir = scratch_dir("signing_key_file");
    let hex = random_hex()?;
    let open = key_file(&dir, "open.key", &hex, 0o644)?;
    let short = key_file(&dir, "short.key", &hex[..40], 0o600)?;
    for (file, says) in [(&open, "chmod 600"), (&short, "64 hexadecimal")] {
        for mut cmd in [
            sitl_cmd(free_udp_port(), free_udp_port()),
            autopilot_cmd(free_udp_port()),
        ] {
            cmd.arg("--signing-key")
                .arg(file)
                .args(["--duration-s", "1"]);
            let out = run_with_timeout(cmd, Duration::from_secs(60))?;
            let err = String::from_utf8_lossy(&out.stderr);
            let all = format!("{err}{}", String::from_utf8_lossy(&out.stdout));
            assert!(!out.status.success(), "{file:?} accepted:\n{all}");
            assert!(err.contains("--signing-key") && err.contains(says), "{all}");
            assert!(!all.contains(&hex[..16]), "the key was printed:\n{all}");
        }
    }
    Ok(())
}

/// The tlog's frames (after each 8-byte time): every one must be unsigned.
fn tlog_frames(path: &Path) -> Result<(usize, usize)> {
    let b = std::fs::read(path).with_context(|| format!("{}", path.display()))?;
    let (mut i, mut frames, mut signed) = (0, 0, 0);
    while i + 8 + 12 <= b.len() {
        let f = &b[i + 8..];
        anyhow::ensure!(f[0] == 0xFD, "not a MAVLink 2 frame at {i}");
        let sig = if f[2] & 1 != 0 { 13 } else { 0 };
        signed += usize::from(sig != 0);
        frames += 1;
        i += 8 + 12 + usize::from(f[1]) + sig;
    }
    Ok((frames, signed))
}

#[test]
fn pymavlink_with_the_key_commands_the_vehicle_and_unsigned_wrong_key_and_replayed_frames_are_refused()
-> Result<()> {
    let dir = scratch_dir("signing_pymavlink");
    let hex = random_hex()?;
    let key = key_file(&dir, "vehicle.key", &hex, 0o600)?;
    let tlog = dir.join("flight.tlog");
    let gcs = free_udp_port();
    let mut s = sitl_cmd(gcs, free_udp_port());
    s.arg("--signing-key").arg(&key).arg("--tlog").arg(&tlog);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let key_arg = key.to_string_lossy().to_string();
    let py = run_py(
        "signing_check.py",
        &[&gcs.to_string(), &key_arg],
        Duration::from_secs(120),
    )?;
    sitl.interrupt(Duration::from_secs(10))?;
    let out = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    let err = std::fs::read_to_string(dir.join("sitl.stderr"))?;
    let what = format!("pymavlink:\n{py}\nsitl:\n{out}{err}");
    assert_eq!(figure(&py, "signed_command_obeyed"), Some(1.0), "{what}");
    assert_eq!(
        figure(&py, "refused_commands_answered"),
        Some(0.0),
        "{what}"
    );
    assert!(
        out.contains("gcs_signing_refused: 3 (unsigned 1, bad_signature 1, replayed 1, stale 0)"),
        "{what}"
    );
    assert!(!what.contains(&hex[..16]), "the key was printed:\n{what}");
    // The telemetry log holds the frames without their signatures (the spec, "Logging").
    let (frames, signed) = tlog_frames(&tlog)?;
    assert!(frames > 10, "{frames} frames in the tlog");
    assert_eq!(signed, 0, "{signed} of {frames} tlog frames signed");
    let raw = std::fs::read(&tlog)?;
    let key_bytes: Vec<u8> = (0..32)
        .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
        .collect();
    assert!(
        !raw.windows(32).any(|w| w == key_bytes),
        "the key is in the tlog"
    );
    Ok(())
}

/// `sitl --signing-key A` and `autopilot --signing-key B` fly the default mission; returns
/// both exit reports. `lockstep`: as `policy_flight.rs` flies it (sitl waits for the policy);
/// otherwise at 5x real time, so that the autopilot, refused, is talking during the flight.
fn flight(test: &str, sitl_key: &Path, ap_key: &Path, lockstep: bool) -> Result<(String, String)> {
    let dir = scratch_dir(test);
    let policy = free_udp_port();
    let mut s = sitl_cmd(free_udp_port(), policy);
    s.arg("--signing-key")
        .arg(sitl_key)
        .args(["--default-mission", "--auto-start", "--exit-when-done"])
        .args(["--duration-s", "300"]);
    if lockstep {
        s.args(["--lockstep", "--wait-for-policy"]);
    } else {
        s.args(["--speed", "5"]);
    }
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = autopilot_cmd(policy);
    a.arg("--signing-key").arg(ap_key);
    if lockstep {
        a.arg("--lockstep");
    }
    let mut ap = Proc::spawn("autopilot", a, &dir)?;
    // A deadline for a hung flight, not a speed goal.
    sitl.wait(
        &format!("{test}: the end of the flight"),
        Duration::from_secs(600),
    )?;
    let _ = ap.interrupt(Duration::from_secs(10));
    let read = |n: &str| std::fs::read_to_string(dir.join(n)).with_context(|| n.to_string());
    Ok((
        format!("{}{}", read("sitl.stdout")?, read("sitl.stderr")?),
        format!("{}{}", read("autopilot.stdout")?, read("autopilot.stderr")?),
    ))
}

#[test]
fn signed_sitl_and_autopilot_fly_the_default_mission_in_lockstep() -> Result<()> {
    let dir = scratch_dir("signing_keys_same");
    let key = key_file(&dir, "shared.key", &random_hex()?, 0o600)?;
    let (out, ap) = flight("signing_flight_same_key", &key, &key, true)?;
    let what = format!("sitl:\n{out}\nautopilot:\n{ap}");
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "gates_passed_by_policy"), Some(11.0), "{what}");
    assert_eq!(figure(&out, "missions_completed"), Some(1.0), "{what}");
    assert_eq!(figure(&out, "policy_signing_refused"), Some(0.0), "{what}");
    assert_eq!(figure(&ap, "signing_refused"), Some(0.0), "{what}");
    assert!(figure(&ap, "ticks").unwrap_or(0.0) > 1000.0, "{what}");
    Ok(())
}

/// A signed fleet on its shared policy link (`sitl --fleet-port`, `autopilot --shared-link`):
/// the three vehicles' streams share one socket and one link id, told apart by system id; every
/// frame each way is signed and checked, none is refused, and the policy flies every gate of
/// every vehicle's default mission in lockstep.
#[test]
fn a_signed_fleet_flies_on_its_shared_link() -> Result<()> {
    let dir = scratch_dir("signing_fleet_shared");
    let key = key_file(&dir, "fleet.key", &random_hex()?, 0o600)?;
    let fleet = free_udp_port();
    let mut s = Command::new(bin("sitl"));
    s.args(["--udp", &free_udp_port().to_string()])
        .args(["--fleet-port", &fleet.to_string(), "--vehicles", "3"])
        .arg("--signing-key")
        .arg(&key)
        .args(["--default-mission", "--auto-start", "--exit-when-done"])
        .args(["--lockstep", "--wait-for-policy", "--duration-s", "300"]);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = autopilot_cmd(fleet);
    a.args(["--lockstep", "--shared-link", "--vehicles", "3"])
        .arg("--signing-key")
        .arg(&key);
    let mut ap = Proc::spawn("autopilot", a, &dir)?;
    // A deadline for a hung flight, not a speed goal.
    sitl.wait("a signed fleet's flight", Duration::from_secs(600))?;
    let _ = ap.interrupt(Duration::from_secs(10));
    let out = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    let ap_out = std::fs::read_to_string(dir.join("autopilot.stdout"))?;
    let what = format!("sitl:\n{out}\nautopilot:\n{ap_out}");
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "missions_completed"), Some(3.0), "{what}");
    assert_eq!(figure(&out, "gates_passed_by_policy"), Some(33.0), "{what}");
    assert_eq!(figure(&out, "policy_signing_refused"), Some(0.0), "{what}");
    assert_eq!(figure(&ap_out, "signing_refused"), Some(0.0), "{what}");
    assert_eq!(figure(&ap_out, "links"), Some(3.0), "{what}");
    Ok(())
}

#[test]
fn an_autopilot_with_another_key_is_refused_and_the_own_controller_flies() -> Result<()> {
    let dir = scratch_dir("signing_keys_differ");
    let a = key_file(&dir, "vehicle.key", &random_hex()?, 0o600)?;
    let b = key_file(&dir, "autopilot.key", &random_hex()?, 0o400)?;
    let (out, ap) = flight("signing_flight_other_key", &a, &b, false)?;
    let what = format!("sitl:\n{out}\nautopilot:\n{ap}");
    assert_eq!(figure(&out, "crashes"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "missions_completed"), Some(1.0), "{what}");
    assert_eq!(figure(&out, "gates_passed"), Some(11.0), "{what}");
    assert_eq!(figure(&out, "gates_passed_by_policy"), Some(0.0), "{what}");
    assert_eq!(figure(&out, "steps_flown_by_policy"), Some(0.0), "{what}");
    assert!(
        figure(&out, "policy_signing_refused").unwrap_or(0.0) >= 1.0,
        "{what}"
    );
    assert!(out.contains("bad_signature"), "{what}");
    // Never bound, the vehicle never sent it a state: nothing to answer.
    assert_eq!(figure(&ap, "states_received"), Some(0.0), "{what}");
    Ok(())
}

/// SETUP_SIGNING was dropped silently. Now a vehicle without `--signing-key` takes the key
/// pymavlink's `setup_signing_send` gives it on the GCS link (the first one sets it, as PX4's
/// `check_for_signing`), signs from then on and refuses what pymavlink sends unsigned, with
/// another key or again.
#[test]
fn setup_signing_from_pymavlink_sets_the_key_of_the_gcs_link() -> Result<()> {
    let dir = scratch_dir("signing_setup");
    let hex = random_hex()?;
    let key = key_file(&dir, "gcs.key", &hex, 0o600)?;
    let gcs = free_udp_port();
    let mut sitl = Proc::spawn("sitl", sitl_cmd(gcs, free_udp_port()), &dir)?;
    let key_arg = key.to_string_lossy().to_string();
    let py = run_py(
        "signing_check.py",
        &[&gcs.to_string(), &key_arg, "setup"],
        Duration::from_secs(120),
    )?;
    sitl.interrupt(Duration::from_secs(10))?;
    let out = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    let what = format!("pymavlink:\n{py}\nsitl:\n{out}");
    assert_eq!(figure(&py, "signed_command_obeyed"), Some(1.0), "{what}");
    assert_eq!(
        figure(&py, "refused_commands_answered"),
        Some(0.0),
        "{what}"
    );
    assert!(
        out.contains("gcs_signing_refused: 3 (unsigned 1, bad_signature 1, replayed 1, stale 0)"),
        "{what}"
    );
    Ok(())
}

/// Found while adding signing: every sender on the GCS link became a ground-station peer, even
/// one whose every frame the signing checks refused; the peers are bounded (8 besides the
/// partner, the one heard longest ago replaced), so 16 unsigned senders pushed a signed
/// ground station out and it heard nothing more. Now a refused sender is not a peer.
#[test]
fn refused_senders_cannot_push_a_signed_ground_station_out() -> Result<()> {
    let dir = scratch_dir("signing_peers");
    let key = key_file(&dir, "vehicle.key", &random_hex()?, 0o600)?;
    let gcs = free_udp_port();
    let mut s = sitl_cmd(gcs, free_udp_port());
    s.arg("--signing-key").arg(&key);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let key_arg = key.to_string_lossy().to_string();
    let py = run_py(
        "signing_peers_check.py",
        &[&gcs.to_string(), &key_arg, "16"],
        Duration::from_secs(120),
    )?;
    sitl.interrupt(Duration::from_secs(10))?;
    let out = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    assert_eq!(
        figure(&py, "signed_peer_told_of_refusal_16"),
        Some(1.0),
        "{py}\n{out}"
    );
    assert_eq!(
        figure(&out, "gcs_signing_refused"),
        Some(16.0),
        "{py}\n{out}"
    );
    Ok(())
}

/// The autopilot's end: its frames are signed with the key, what a vehicle sends it unsigned,
/// with another key or again is refused and counted (`signing_refused`), and its timestamps
/// follow a vehicle's newer correctly signed one.
#[test]
fn the_autopilot_signs_and_refuses_unsigned_wrong_key_and_replayed_frames() -> Result<()> {
    use integration_tests::wait_for_text;
    let dir = scratch_dir("signing_autopilot");
    let key = key_file(&dir, "autopilot.key", &random_hex()?, 0o600)?;
    let port = free_udp_port();
    let mut a = autopilot_cmd(port);
    a.arg("--signing-key").arg(&key);
    let mut ap = Proc::spawn("autopilot", a, &dir)?;
    let key_arg = key.to_string_lossy().to_string();
    let py = run_py(
        "signing_autopilot_check.py",
        &[&port.to_string(), &key_arg],
        Duration::from_secs(120),
    )?;
    // Told on the 1st, 2nd and 4th refusal: the 4th says all were read.
    wait_for_text(
        &dir.join("autopilot.stderr"),
        "4 frames refused by signing",
        Duration::from_secs(30),
    )?;
    ap.interrupt(Duration::from_secs(10))?;
    let out = std::fs::read_to_string(dir.join("autopilot.stdout"))?;
    let what = format!("pymavlink:\n{py}\nautopilot:\n{out}");
    assert_eq!(
        figure(&py, "autopilot_heartbeat_signed"),
        Some(1.0),
        "{what}"
    );
    assert!(
        out.contains("signing_refused: 4 (unsigned 2, bad_signature 1, replayed 1, stale 0)"),
        "{what}"
    );
    Ok(())
}
