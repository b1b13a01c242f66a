//! Issue 18: a new policy from the ground station to the flying vehicle, over MAVLink, with no
//! restart. The ground station talks only to the vehicle's GCS link; the vehicle routes to the
//! autopilot (component 191) by target. `examples/upload_policy.py` (pymavlink) uploads over
//! MAVLink FTP, checks the CRC32, sets AP_POL_NEXT and sends the swap command; the autopilot
//! loads and checks the model off its control thread and switches at a tick boundary, or
//! refuses it with a STATUSTEXT while the old policy flies on. MAVProxy's `ftp` module and
//! pymavlink's FTP client reach the autopilot's policies directory the same way.

use anyhow::{Context, Result};
use integration_tests::{
    Proc, bin, figure, free_udp_port, python, repo_root, run_py, run_with_timeout, scratch_dir,
    wait_for, wait_for_text,
};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A vehicle flying the default mission with an autopilot on `policies/uav.onnx` copied into a
/// policies directory of the test's own (the ground station may write there).
struct Flight {
    dir: PathBuf,
    policies: PathBuf,
    sitl: Proc,
    ap: Proc,
    gcs_port: u16,
}

/// `lockstep`: `sitl --lockstep --max-speed 1` (lockstep, but at most real time, so that the
/// ground station's seconds fall in the middle of the flight) and `autopilot --lockstep`;
/// else both in real time. `mission`: fly the default mission (else stay on the ground).
fn start(test: &str, lockstep: bool, mission: bool) -> Result<Flight> {
    let dir = scratch_dir(test);
    let policies = dir.join("policies");
    std::fs::create_dir_all(&policies)?;
    std::fs::copy(
        repo_root().join("policies/uav.onnx"),
        policies.join("uav.onnx"),
    )?;
    let gcs_port = free_udp_port();
    let ap_port = free_udp_port();
    let mut s = Command::new(bin("sitl"));
    s.args(["--udp", &gcs_port.to_string()])
        .args(["--autopilot-port", &ap_port.to_string()])
        .args(["--duration-s", "300"]);
    if mission {
        s.args(["--default-mission", "--auto-start", "--exit-when-done"]);
    }
    if lockstep {
        s.args(["--lockstep", "--max-speed", "1", "--wait-for-policy"]);
    }
    let sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(policies.join("uav.onnx"))
        .args(["--connect", &format!("udpout:127.0.0.1:{ap_port}")]);
    if lockstep {
        a.arg("--lockstep");
    }
    let ap = Proc::spawn("autopilot", a, &dir)?;
    Ok(Flight {
        dir,
        policies,
        sitl,
        ap,
        gcs_port,
    })
}

impl Flight {
    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(name)).unwrap_or_default()
    }

    /// Waits until the policy flies past the first gate (mid-mission from then on).
    fn wait_mid_mission(&self) -> Result<()> {
        wait_for_text(
            &self.dir.join("autopilot.stderr"),
            "current mission item 1",
            Duration::from_secs(180),
        )
        .with_context(|| format!("autopilot said:\n{}", self.log("autopilot.stderr")))
    }

    /// Runs `examples/upload_policy.py FILE` against the vehicle; returns its stdout and
    /// whether it exited 0.
    fn upload(&self, file: &Path, extra: &[&str]) -> Result<(String, bool)> {
        let mut c = Command::new(python());
        c.arg(repo_root().join("examples/upload_policy.py"))
            .arg(file)
            .args(["--connect", &format!("udpin:127.0.0.1:{}", self.gcs_port)])
            .args(["--timeout", "60"])
            .args(extra);
        let out = run_with_timeout(c, Duration::from_secs(200))?;
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        let stderr = String::from_utf8_lossy(&out.stderr);
        anyhow::ensure!(
            out.status.code().is_some_and(|c| c <= 1),
            "upload_policy.py {} failed ({}):\n{stdout}\n{stderr}",
            file.display(),
            out.status
        );
        Ok((stdout, out.status.success()))
    }

    /// Waits for the flight's end; returns (sitl's report, the autopilot's report).
    fn finish(mut self) -> Result<(String, String, String)> {
        self.sitl
            .wait("the end of the flight", Duration::from_secs(600))?;
        let _ = self.ap.interrupt(Duration::from_secs(10));
        Ok((
            self.log("sitl.stdout"),
            self.log("autopilot.stdout"),
            self.log("autopilot.stderr"),
        ))
    }
}

/// The models to refuse (tests/py/hot_swap_models.py, from the shipped nominal policy).
/// The lockstep flight of a swap test, from sitl's and the autopilot's reports: every gate by
/// a policy, no crash, and no tick without an answer (the vehicle never waited out an answer
/// nor refused one, the autopilot answered every state it received, with no fault). Returns
/// the description of the flight for further checks.
fn flown_through_by_policies(sitl: &str, ap: &str, ap_log: &str) -> String {
    let what = format!("sitl:\n{sitl}\nautopilot:\n{ap}\n{ap_log}");
    assert_eq!(figure(sitl, "gates_passed_by_policy"), Some(11.0), "{what}");
    assert_eq!(figure(sitl, "crashes"), Some(0.0), "{what}");
    assert_eq!(figure(sitl, "lockstep_timeouts"), Some(0.0), "{what}");
    assert_eq!(
        figure(sitl, "policy_commands_rejected"),
        Some(0.0),
        "{what}"
    );
    assert_eq!(figure(ap, "faults"), Some(0.0), "{what}");
    assert_eq!(figure(ap, "ticks"), figure(ap, "states_received"), "{what}");
    what
}

fn bad_models(dir: &Path) -> Result<PathBuf> {
    let out = dir.join("bad");
    run_py(
        "hot_swap_models.py",
        &[
            repo_root()
                .join("policies/uav_nominal.onnx")
                .to_str()
                .context("path")?,
            out.to_str().context("path")?,
        ],
        Duration::from_secs(120),
    )?;
    Ok(out)
}

#[test]
fn mid_mission_in_lockstep_a_new_policy_is_swapped_at_a_tick_boundary_and_bad_ones_are_refused()
-> Result<()> {
    let f = start("hot_swap_lockstep", true, true)?;
    let bad = bad_models(&f.dir)?;
    f.wait_mid_mission()?;
    let (out, ok) = f.upload(&repo_root().join("policies/uav_nominal.onnx"), &[])?;
    assert!(ok, "{out}");
    assert!(out.contains("swap_result: MAV_RESULT_ACCEPTED"), "{out}");
    assert!(out.contains("swap_progress: 50 %"), "{out}");
    assert!(
        out.contains("policy uav_nominal.onnx flying from tick"),
        "{out}"
    );
    // The file that flies is the one uploaded.
    assert_eq!(
        std::fs::read(f.policies.join("uav_nominal.onnx"))?,
        std::fs::read(repo_root().join("policies/uav_nominal.onnx"))?
    );
    // Each refused, with its reason, at its check; the nominal policy keeps flying.
    for (name, stage, why) in [
        ("corrupt.onnx", 2, "not a valid ONNX model"),
        ("crazyflie.onnx", 3, "not for this vehicle"),
        ("nan.onnx", 4, "NaN"),
    ] {
        let (out, ok) = f.upload(&bad.join(name), &[])?;
        assert!(!ok, "{name}: {out}");
        assert!(
            out.contains("swap_result: MAV_RESULT_FAILED"),
            "{name}: {out}"
        );
        assert!(
            out.contains(&format!("swap_stage: {stage}")),
            "{name}: {out}"
        );
        assert!(
            out.contains("uav_nominal.onnx keeps flying") && out.contains(why),
            "{name}: {out}"
        );
    }
    let (sitl, ap, ap_log) = f.finish()?;
    // Every gate flown by a policy: the first ones by uav.onnx, the rest by uav_nominal.onnx.
    let what = flown_through_by_policies(&sitl, &ap, &ap_log);
    assert!(
        figure(&sitl, "routed_to_autopilot").unwrap_or(0.0) > 100.0,
        "{what}"
    );
    assert_eq!(figure(&sitl, "routed_dropped"), Some(0.0), "{what}");
    // One swap, at one tick boundary in the middle of the flight.
    assert_eq!(figure(&ap, "policy_swaps"), Some(1.0), "{what}");
    assert_eq!(figure(&ap, "policy_swaps_refused"), Some(3.0), "{what}");
    let tick = figure(&ap, "policy_swap_ticks").context("policy_swap_ticks")?;
    let ticks = figure(&ap, "ticks").context("ticks")?;
    assert!(tick > 0.0 && tick < ticks, "{what}");
    // The refusals came before the last gate: mid-mission too.
    let refused = ap_log.rfind("swap refused").context("no refusal logged")?;
    let last = ap_log
        .find("current mission item 10")
        .context("no last gate logged")?;
    assert!(refused < last, "{what}");
    Ok(())
}

#[test]
fn in_real_time_a_swap_misses_no_deadline() -> Result<()> {
    let f = start("hot_swap_realtime", false, true)?;
    f.wait_mid_mission()?;
    let (out, ok) = f.upload(&repo_root().join("policies/uav_nominal.onnx"), &[])?;
    assert!(
        ok && out.contains("swap_result: MAV_RESULT_ACCEPTED"),
        "{out}"
    );
    let (sitl, ap, ap_log) = f.finish()?;
    let what = format!("sitl:\n{sitl}\nautopilot:\n{ap}\n{ap_log}");
    assert_eq!(figure(&ap, "policy_swaps"), Some(1.0), "{what}");
    assert_eq!(figure(&ap, "missed_deadlines"), Some(0.0), "{what}");
    assert_eq!(figure(&ap, "faults"), Some(0.0), "{what}");
    assert_eq!(
        figure(&sitl, "gates_passed_by_policy"),
        Some(11.0),
        "{what}"
    );
    assert_eq!(figure(&sitl, "crashes"), Some(0.0), "{what}");
    Ok(())
}

#[test]
fn pymavlink_reaches_the_autopilot_through_the_vehicle_for_ftp_list_and_parameters() -> Result<()> {
    let mut f = start("hot_swap_pymavlink_ftp", false, false)?;
    std::fs::write(f.policies.join("notes.txt"), b"policies of this flight\n")?;
    wait_for_text(
        &f.dir.join("autopilot.stderr"),
        "airframe matches",
        Duration::from_secs(60),
    )?;
    let out = run_py(
        "autopilot_ftp_check.py",
        &[
            &f.gcs_port.to_string(),
            f.policies.to_str().context("path")?,
            "list",
            "params",
            "silent",
        ],
        Duration::from_secs(120),
    );
    let _ = f.sitl.interrupt(Duration::from_secs(10));
    let _ = f.ap.interrupt(Duration::from_secs(10));
    let out = out.with_context(|| f.log("autopilot.stderr"))?;
    for n in ["list", "params", "silent"] {
        assert!(out.contains(&format!("check {n}: ok")), "{n}:\n{out}");
    }
    Ok(())
}

fn type_line(mp: &mut std::process::Child, line: &str) -> Result<()> {
    let stdin = mp.stdin.as_mut().context("MAVProxy stdin")?;
    stdin.write_all(line.as_bytes())?;
    stdin.write_all(b"\n")?;
    stdin.flush()?;
    Ok(())
}

#[test]
fn mavproxy_ftp_put_and_list_reach_the_autopilot_through_the_vehicle() -> Result<()> {
    let mut f = start("hot_swap_mavproxy_ftp", false, false)?;
    wait_for_text(
        &f.dir.join("autopilot.stderr"),
        "airframe matches",
        Duration::from_secs(60),
    )?;
    let mavproxy = python().parent().context("venv bin")?.join("mavproxy.py");
    let mp_out = f.dir.join("mavproxy.stdout");
    let mut c = Command::new(python());
    c.arg(&mavproxy)
        .args(["--master", &format!("udpin:127.0.0.1:{}", f.gcs_port)])
        .arg("--state-basedir")
        .arg(&f.dir)
        .current_dir(&f.dir)
        .stdin(std::process::Stdio::piped())
        .stdout(std::fs::File::create(&mp_out)?)
        .stderr(std::fs::File::create(f.dir.join("mavproxy.stderr"))?);
    let mut mp = c.spawn().context("starting MAVProxy")?;
    let nominal = repo_root().join("policies/uav_nominal.onnx");
    let size = std::fs::metadata(&nominal)?.len();
    // The policy flying, as the fixture served it (its size, not a number that changes with
    // every retraining).
    let flying = std::fs::metadata(repo_root().join("policies/uav.onnx"))?.len();
    let run = (|| -> Result<()> {
        // The flight controller's parameters first (MAVProxy's own start), then the
        // autopilot's component is the target of what follows.
        wait_for("MAVProxy's parameters", Duration::from_secs(90), || {
            std::fs::read_to_string(&mp_out).is_ok_and(|t| {
                t.lines()
                    .any(|l| l.contains("Received ") && l.contains(" parameters"))
            })
        })?;
        type_line(&mut mp, "set target_component 191")?;
        type_line(
            &mut mp,
            &format!("ftp put {} /nominal.onnx", nominal.display()),
        )?;
        wait_for_text(
            &mp_out,
            &format!("Sent file of length {size}"),
            Duration::from_secs(60),
        )?;
        type_line(&mut mp, "ftp list /")?;
        wait_for_text(
            &mp_out,
            &format!("nominal.onnx\t{size}"),
            Duration::from_secs(30),
        )?;
        wait_for_text(
            &mp_out,
            &format!("uav.onnx\t{flying}"),
            Duration::from_secs(30),
        )?;
        Ok(())
    })();
    let _ = mp.kill();
    let _ = mp.wait();
    let _ = f.sitl.interrupt(Duration::from_secs(10));
    let _ = f.ap.interrupt(Duration::from_secs(10));
    if let Err(e) = run {
        let text = std::fs::read_to_string(&mp_out).unwrap_or_default();
        return Err(e.context(format!("MAVProxy said:\n{text}")));
    }
    assert_eq!(
        std::fs::read(f.policies.join("nominal.onnx"))?,
        std::fs::read(&nominal)?,
        "MAVProxy's upload differs from the file"
    );
    Ok(())
}

/// The upload time of the shipped policy over loopback, through the vehicle, with 0 % and 5 %
/// of the FTP frames lost each way (pymavlink's own loss simulation, `upload_policy.py
/// --loss`): figures for the README (`name: value unit`), not assertions on time.
#[test]
fn upload_time_of_the_shipped_policy_at_0_and_5_percent_frame_loss() -> Result<()> {
    let mut f = start("hot_swap_upload_time", false, false)?;
    wait_for_text(
        &f.dir.join("autopilot.stderr"),
        "airframe matches",
        Duration::from_secs(60),
    )?;
    let policy = repo_root().join("policies/uav.onnx");
    let mut lines = Vec::new();
    for loss in [0, 5] {
        let mut times = Vec::new();
        for k in 0..5 {
            let name = format!("up_{loss}_{k}.onnx");
            let (out, ok) = f.upload(
                &policy,
                &["--no-swap", "--name", &name, "--loss", &loss.to_string()],
            )?;
            assert!(ok, "{out}");
            times.push(figure(&out, "upload_s").context("upload_s")?);
            assert_eq!(
                std::fs::read(f.policies.join(&name))?,
                std::fs::read(&policy)?,
                "{name}"
            );
        }
        times.sort_by(f64::total_cmp);
        lines.push(format!("upload_s_loss_{loss}_median: {:.3} s", times[2]));
        lines.push(format!("upload_s_loss_{loss}_max: {:.3} s", times[4]));
    }
    let _ = f.sitl.interrupt(Duration::from_secs(10));
    let _ = f.ap.interrupt(Duration::from_secs(10));
    for l in lines {
        println!("{l}");
    }
    Ok(())
}

/// A swap across contract versions: uav.onnx (one observation) to uav_stack.onnx (the last 6,
/// contract version 2) mid-mission in lockstep. The autopilot's input row grows at the tick
/// boundary and the new policy flies the rest of the mission: every gate by a policy, no fault,
/// every state answered.
#[test]
fn mid_mission_a_policy_of_one_observation_is_swapped_for_a_stacked_one() -> Result<()> {
    let f = start("hot_swap_stack", true, true)?;
    f.wait_mid_mission()?;
    let (out, ok) = f.upload(&repo_root().join("policies/uav_stack.onnx"), &[])?;
    assert!(ok, "{out}");
    assert!(out.contains("swap_result: MAV_RESULT_ACCEPTED"), "{out}");
    assert!(
        out.contains("policy uav_stack.onnx flying from tick"),
        "{out}"
    );
    let (sitl, ap, ap_log) = f.finish()?;
    let what = flown_through_by_policies(&sitl, &ap, &ap_log);
    assert_eq!(figure(&ap, "inference_errors"), Some(0.0), "{what}");
    assert_eq!(figure(&ap, "policy_swaps"), Some(1.0), "{what}");
    Ok(())
}
