//! The `autopilot` binary as a user runs it: tiny ONNX models built with the `onnx` package
//! (tests/py/autopilot_make_model.py) against a vehicle played by pymavlink
//! (tests/py/autopilot_vehicle.py) over loopback UDP; refusals of bad models; the bench.

use anyhow::{Context, Result};
use integration_tests::{
    Proc, bin, figure, free_udp_port, parse_figures, run_py, run_with_timeout, scratch_dir,
};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The contract's observation layout, as the binary under test prints it.
fn layout() -> Result<String> {
    let out = run_with_timeout(
        {
            let mut c = Command::new(bin("autopilot"));
            c.arg("--contract");
            c
        },
        Duration::from_secs(10),
    )?;
    anyhow::ensure!(out.status.success(), "autopilot --contract failed");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    parse_figures(&text)
        .into_iter()
        .find(|(k, _)| k == "obs_layout")
        .map(|(_, v)| v)
        .context("no obs_layout line")
}

fn make_model(dir: &Path, kind: &str) -> Result<PathBuf> {
    let path = dir.join(format!("{kind}.onnx"));
    let layout = layout()?;
    run_py(
        "autopilot_make_model.py",
        &[path.to_str().unwrap(), kind, "--layout", &layout],
        Duration::from_secs(60),
    )?;
    Ok(path)
}

fn spawn_autopilot(
    dir: &Path,
    name: &str,
    model: &Path,
    port: u16,
    extra: &[&str],
) -> Result<Proc> {
    let mut c = Command::new(bin("autopilot"));
    c.arg("--policy")
        .arg(model)
        .arg("--connect")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .args(extra);
    Proc::spawn(name, c, dir)
}

fn stdout_of(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.stdout"))).unwrap_or_default()
}

fn stderr_of(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.stderr"))).unwrap_or_default()
}

fn value<'a>(figs: &'a [(String, String)], key: &str) -> &'a str {
    figs.iter()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
        .unwrap_or_else(|| panic!("no `{key}` in {figs:?}"))
}

fn controls(figs: &[(String, String)], key: &str) -> Vec<f64> {
    value(figs, key)
        .split(',')
        .map(|c| c.parse().unwrap())
        .collect()
}

fn assert_close(found: &[f64], want: &[f64], what: &str) {
    assert_eq!(found.len(), want.len(), "{what}");
    for (f, w) in found.iter().zip(want) {
        assert!(
            (f - w).abs() < 2e-3,
            "{what}: found {found:?}, expected {want:?}"
        );
    }
}

/// The linear model (autopilot_make_model.py): action = b + W^T obs with
/// b = [-0.6, -0.2, 0.2, 0], W[rot_gb_zz] = [0.1, 0.2, 0.3, 0.4], W[gate_rel_g_y] =
/// [0.02, 0, 0, 0], W[gate_rel_g_z] = [0, 0, 0, 0.05]; motor command u = (a + 1) / 2.
/// The vehicle is level (rot_gb_zz = 1) and 1 m above home.
/// Gate 0 (10 m north, 5 m up, facing north): rel_g = (10, 0, -4) ->
///   a = [-0.5, 0, 0.5, 0.2] -> u = [0.25, 0.5, 0.75, 0.6].
/// Gate 1 (10 m north, 10 m east, 6 m up, facing east): rel in its heading frame =
///   (10, -10, -5) -> a = [-0.7, 0, 0.5, 0.15] -> u = [0.15, 0.5, 0.75, 0.575].
const GATE0_COMMANDS: [f64; 4] = [0.25, 0.5, 0.75, 0.6];
const GATE1_COMMANDS: [f64; 4] = [0.15, 0.5, 0.75, 0.575];

#[test]
fn known_linear_model_gives_known_rotor_commands_in_lockstep_and_follows_mission_current()
-> Result<()> {
    let dir = scratch_dir("autopilot_cli_linear");
    let model = make_model(&dir, "linear")?;
    let port = free_udp_port();
    let record = dir.join("ticks.csv");
    let mut ap = spawn_autopilot(
        &dir,
        "autopilot",
        &model,
        port,
        &["--lockstep", "--record", record.to_str().unwrap()],
    )?;
    let out = run_py(
        "autopilot_vehicle.py",
        &[
            "--port",
            &port.to_string(),
            "--states",
            "20",
            "--switch-at",
            "10",
        ],
        Duration::from_secs(60),
    )?;
    let figs = parse_figures(&out);
    // The autopilot's identity and its request for the state stream.
    assert_eq!(
        value(&figs, "autopilot_type"),
        "18",
        "MAV_TYPE_ONBOARD_CONTROLLER"
    );
    assert_eq!(
        value(&figs, "autopilot_autopilot"),
        "8",
        "MAV_AUTOPILOT_INVALID"
    );
    assert_eq!(value(&figs, "autopilot_status"), "4", "MAV_STATE_ACTIVE");
    assert_eq!(figure(&out, "interval_us"), Some(10_000.0), "{out}");
    assert_eq!(figure(&out, "mission_downloads"), Some(1.0));
    // One answer per state, echoing its time.
    assert_eq!(figure(&out, "answers"), Some(20.0), "{out}");
    assert_eq!(figure(&out, "answered_states"), Some(20.0));
    assert_eq!(figure(&out, "unknown_answers"), Some(0.0));
    assert_eq!(figure(&out, "duplicate_answers"), Some(0.0));
    assert_eq!(
        value(&figs, "flags"),
        "1",
        "HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP"
    );
    assert_eq!(
        value(&figs, "mode"),
        "129",
        "SAFETY_ARMED | CUSTOM_MODE_ENABLED"
    );
    assert_eq!(figure(&out, "extra_nonzero"), Some(0.0));
    assert_close(
        &controls(&figs, "controls_first"),
        &GATE0_COMMANDS,
        "gate 0",
    );
    assert_close(
        &controls(&figs, "controls_gate0"),
        &GATE0_COMMANDS,
        "gate 0",
    );
    assert_close(&controls(&figs, "controls_last"), &GATE1_COMMANDS, "gate 1");
    let texts: Vec<&str> = figs
        .iter()
        .filter(|(k, _)| k == "statustext")
        .map(|(_, v)| v.as_str())
        .collect();
    assert!(
        texts.contains(&"autopilot: policy linear.onnx loaded, 100 Hz"),
        "{texts:?}"
    );
    assert!(
        texts.contains(&"autopilot: mission of 2 items, 2 gates"),
        "{texts:?}"
    );

    let status = ap.interrupt(Duration::from_secs(5))?;
    assert!(
        status.success(),
        "{status:?}\n{}",
        stderr_of(&dir, "autopilot")
    );
    let summary = stdout_of(&dir, "autopilot");
    assert_eq!(figure(&summary, "ticks"), Some(20.0), "{summary}");
    assert_eq!(figure(&summary, "faults"), Some(0.0));
    assert_eq!(figure(&summary, "states_received"), Some(20.0));
    assert_eq!(figure(&summary, "missed_deadlines"), Some(0.0));
    assert_eq!(figure(&summary, "missions_loaded"), Some(1.0));
    for k in [
        "inference_p50_us",
        "inference_p99_us",
        "tick_p50_us",
        "tick_p99_us",
    ] {
        let v = figure(&summary, k).with_context(|| format!("{k} in {summary}"))?;
        assert!(v > 0.0, "{k} = {v}");
    }
    assert!(summary.contains("exit: interrupted"), "{summary}");
    // --record: a header of the contract's slot names and one row per tick, whose action
    // maps to the commands the vehicle received ((a + 1) / 2).
    let csv = std::fs::read_to_string(&record)?;
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 21, "{csv}");
    let head: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(head[0], "time_usec");
    assert_eq!(head[1], "rot_gb_xx");
    assert_eq!(head.len(), 1 + 33 + 4, "{}", lines[0]);
    let first: Vec<f64> = lines[1]
        .split(',')
        .map(|v| v.parse::<f64>())
        .collect::<Result<_, _>>()?;
    let cmds: Vec<f64> = first[34..].iter().map(|a| (a + 1.0) / 2.0).collect();
    assert_close(&cmds, &GATE0_COMMANDS, "recorded action, gate 0");
    Ok(())
}

#[test]
fn nan_and_huge_outputs_never_leave_0_1_and_a_run_of_faults_stops_the_stream() -> Result<()> {
    let dir = scratch_dir("autopilot_cli_faults");
    for (kind, want_min, want_max) in [("nan", 0.5, 0.6), ("huge", 0.0, 1.0)] {
        let model = make_model(&dir, kind)?;
        let port = free_udp_port();
        let name = format!("autopilot_{kind}");
        let mut ap = spawn_autopilot(&dir, &name, &model, port, &["--lockstep"])?;
        let out = run_py(
            "autopilot_vehicle.py",
            &[
                "--port",
                &port.to_string(),
                "--states",
                "20",
                "--answer-timeout",
                "0.3",
            ],
            Duration::from_secs(60),
        )?;
        // 9 clamped commands, then the 10th fault in a row stops the stream: that state and
        // the 10 after it are answered with a release (the vehicle falls back at once).
        assert_eq!(figure(&out, "answers"), Some(9.0), "{kind}: {out}");
        assert_eq!(figure(&out, "releases"), Some(11.0), "{kind}: {out}");
        let lo = figure(&out, "control_min").unwrap();
        let hi = figure(&out, "control_max").unwrap();
        assert!(
            (0.0..=1.0).contains(&lo) && (0.0..=1.0).contains(&hi),
            "{kind}: {out}"
        );
        // NaN components are replaced by the last good action (zeros at the start: 0.5);
        // 1e9 and -1e9 are clamped to full and idle.
        assert!(
            (lo - want_min).abs() < 2e-3 && (hi - want_max).abs() < 2e-3,
            "{kind}: {out}"
        );
        assert!(
            out.contains("statustext: autopilot: 10 faults in a row, commands stopped"),
            "{kind}: {out}"
        );
        ap.interrupt(Duration::from_secs(5))?;
        let summary = stdout_of(&dir, &name);
        assert_eq!(figure(&summary, "faults"), Some(10.0), "{kind}: {summary}");
        assert_eq!(figure(&summary, "ticks"), Some(9.0), "{kind}: {summary}");
        assert_eq!(figure(&summary, "states_received"), Some(20.0), "{kind}");
    }
    Ok(())
}

#[test]
fn bad_models_and_flags_are_refused_with_clear_messages() -> Result<()> {
    let dir = scratch_dir("autopilot_cli_refusals");
    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, b"this is not a protobuf")?;
    let linear = make_model(&dir, "linear")?;
    let cases: Vec<(PathBuf, Vec<&str>, &str)> = vec![
        (
            make_model(&dir, "wrong_input")?,
            vec![],
            "input `obs`: expected float32 [N, 33], found float32 [N, 12]",
        ),
        (
            make_model(&dir, "no_metadata")?,
            vec![],
            "model metadata: key `contract_version` is missing (expected 1 to 2)",
        ),
        (
            make_model(&dir, "old_contract")?,
            vec![],
            "`contract_version`: expected 1 to 2, found 0",
        ),
        (
            make_model(&dir, "wrong_output")?,
            vec![],
            "outputs: expected an output `action` float32 [N, 4], found `act` float32 [N, 4]",
        ),
        (
            corrupt.clone(),
            vec![],
            "corrupt.onnx: not a valid ONNX model",
        ),
        (
            dir.join("missing.onnx"),
            vec![],
            "missing.onnx: no such file",
        ),
        (
            linear.clone(),
            vec!["--rate", "0"],
            "--rate 0: expected a rate in (0, 10000] Hz",
        ),
        (
            linear.clone(),
            vec!["--duration-s", "0"],
            "--duration-s 0: expected a positive number of seconds",
        ),
        (
            linear.clone(),
            vec!["--connect", "carrier-pigeon:1"],
            "--connect carrier-pigeon:1",
        ),
    ];
    for (model, extra, want) in cases {
        let mut c = Command::new(bin("autopilot"));
        c.arg("--policy").arg(&model).args(&extra);
        if !extra.contains(&"--duration-s") {
            // A case that wrongly starts must not hang the test.
            c.args(["--duration-s", "2"]);
        }
        let out = run_with_timeout(c, Duration::from_secs(20))?;
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{model:?} {extra:?}: {err}");
        assert!(
            err.contains(want),
            "{model:?} {extra:?}: expected `{want}` in:\n{err}"
        );
        assert_eq!(err.matches("error:").count(), 1, "one message: {err}");
    }
    Ok(())
}

#[test]
fn a_missing_or_broken_onnx_runtime_is_one_clear_message() -> Result<()> {
    let dir = scratch_dir("autopilot_cli_no_runtime");
    let model = make_model(&dir, "linear")?;
    let not_a_library = dir.join("libonnxruntime.so.1");
    std::fs::write(&not_a_library, b"not an ELF file")?;
    let missing = dir.join("nowhere/libonnxruntime.so");
    for (lib, want) in [
        (&missing, "ONNX Runtime library not found"),
        (&not_a_library, "loading ONNX Runtime"),
    ] {
        let mut c = Command::new(bin("autopilot"));
        c.arg("--policy")
            .arg(&model)
            .arg("--bench")
            .env("ORT_DYLIB_PATH", lib);
        let out = run_with_timeout(c, Duration::from_secs(20))?;
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(
            err.contains(want) && err.contains(lib.to_str().unwrap()),
            "{err}"
        );
        assert_eq!(err.matches("error:").count(), 1, "one message: {err}");
    }
    Ok(())
}

#[test]
fn bench_prints_latency_figures() -> Result<()> {
    let dir = scratch_dir("autopilot_cli_bench");
    // A 64-64 tanh MLP: the size of the trained policies.
    let model = make_model(&dir, "mlp")?;
    let mut c = Command::new(bin("autopilot"));
    c.arg("--policy")
        .arg(&model)
        .args(["--bench", "--ticks", "3000"]);
    let out = run_with_timeout(c, Duration::from_secs(60))?;
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(figure(&text, "ticks"), Some(3000.0), "{text}");
    assert_eq!(figure(&text, "faults"), Some(0.0));
    let p50 = figure(&text, "tick_p50_us").context("tick_p50_us")?;
    let p99 = figure(&text, "tick_p99_us").context("tick_p99_us")?;
    let i50 = figure(&text, "inference_p50_us").context("inference_p50_us")?;
    assert!(0.0 < i50 && i50 <= p50 && p50 <= p99, "{text}");
    assert_eq!(figure(&text, "warm_ups"), Some(0.0), "back to back: {text}");
    // Paced as in flight (the model's 50 Hz, asleep in between): a warm-up before every tick
    // (the 100 uncounted ones too), none with --no-warm-up; the figures are there either way.
    for (flag, warm) in [(None, 120.0), (Some("--no-warm-up"), 0.0)] {
        let mut c = Command::new(bin("autopilot"));
        c.arg("--policy")
            .arg(&model)
            .args(["--bench", "--bench-paced", "--ticks", "20"]);
        c.args(flag);
        let out = run_with_timeout(c, Duration::from_secs(60))?;
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{flag:?}: {text}");
        assert_eq!(figure(&text, "ticks"), Some(20.0), "{flag:?}: {text}");
        assert_eq!(figure(&text, "warm_ups"), Some(warm), "{flag:?}: {text}");
        assert!(
            figure(&text, "inference_p50_us").is_some_and(|v| v > 0.0),
            "{text}"
        );
    }
    // A faulty model cannot be benchmarked: it says why.
    let nan = make_model(&dir, "nan")?;
    let mut c = Command::new(bin("autopilot"));
    c.arg("--policy").arg(&nan).arg("--bench");
    let out = run_with_timeout(c, Duration::from_secs(60))?;
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(err.contains("faulty 10 ticks in a row"), "{err}");
    Ok(())
}

#[test]
fn real_time_mode_answers_on_its_timer_and_exits_when_the_vehicle_goes_silent() -> Result<()> {
    let dir = scratch_dir("autopilot_cli_realtime");
    let model = make_model(&dir, "linear")?;
    let port = free_udp_port();
    let mut ap = spawn_autopilot(&dir, "autopilot", &model, port, &["--rate", "250"])?;
    let out = run_py(
        "autopilot_vehicle.py",
        &[
            "--port",
            &port.to_string(),
            "--states",
            "500",
            "--realtime",
            "250",
        ],
        Duration::from_secs(60),
    )?;
    assert_eq!(figure(&out, "interval_us"), Some(4000.0), "{out}");
    let answers = figure(&out, "answers").unwrap();
    // How many of the states the timer answers depends on the machine's timing (a state is
    // answered only while fresh), so only that the timer answers at all is asserted; what it
    // answers is checked below, exactly.
    assert!(answers >= 1.0, "{out}");
    assert_eq!(figure(&out, "unknown_answers"), Some(0.0));
    assert_eq!(figure(&out, "duplicate_answers"), Some(0.0));
    assert_eq!(
        value(&parse_figures(&out), "flags"),
        "0",
        "no lockstep flag"
    );
    assert_close(
        &controls(&parse_figures(&out), "controls_last"),
        &GATE0_COMMANDS,
        "gate 0",
    );
    // The vehicle script has ended: 3 s of silence and the autopilot stops by itself (the
    // deadline only bounds a hang).
    ap.wait("the vehicle went silent", Duration::from_secs(30))?;
    let summary = stdout_of(&dir, "autopilot");
    assert!(summary.contains("exit: vehicle_lost"), "{summary}");
    assert_eq!(figure(&summary, "ticks"), Some(answers), "{summary}");
    assert!(figure(&summary, "missed_deadlines").is_some());
    assert!(figure(&summary, "timer_slots").unwrap() >= answers);
    Ok(())
}

#[test]
fn duration_ends_a_run_without_a_vehicle() -> Result<()> {
    let dir = scratch_dir("autopilot_cli_duration");
    let model = make_model(&dir, "linear")?;
    let port = free_udp_port();
    let mut c = Command::new(bin("autopilot"));
    c.arg("--policy")
        .arg(&model)
        .arg("--connect")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .args(["--duration-s", "1"]);
    let t0 = Instant::now();
    let out = run_with_timeout(c, Duration::from_secs(20))?;
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(t0.elapsed() >= Duration::from_secs(1));
    assert!(text.contains("exit: duration"), "{text}");
    assert_eq!(figure(&text, "ticks"), Some(0.0), "no vehicle, no commands");
    assert!(text.contains("inference_p50_us: n/a"), "{text}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("waiting for HIL_STATE_QUATERNION"), "{err}");
    Ok(())
}

/// Issue 16, item 2: one zero-length UDP datagram ended the autopilot with exit code 0 (the
/// mavlink crate reads it as the end of a stream), and its `udpout` socket was bound to
/// 0.0.0.0, so any host that reached the port could do it. Now a foreign sender cannot reach
/// the socket at all (bound to loopback, connected to the vehicle), and an empty datagram
/// from the vehicle's own address is counted as malformed and the run goes on.
#[test]
fn a_zero_length_or_foreign_datagram_does_not_end_the_autopilot() -> Result<()> {
    use std::net::UdpSocket;
    let dir = scratch_dir("autopilot_cli_empty_datagram");
    let model = make_model(&dir, "linear")?;
    // The vehicle's end of the policy link, played by the test.
    let vehicle = UdpSocket::bind("127.0.0.1:0")?;
    vehicle.set_read_timeout(Some(Duration::from_secs(10)))?;
    let port = vehicle.local_addr()?.port();
    let mut ap = spawn_autopilot(&dir, "autopilot", &model, port, &["--duration-s", "60"])?;
    let mut buf = [0u8; 512];
    let (_, ap_addr) = vehicle
        .recv_from(&mut buf)
        .context("no heartbeat from the autopilot")?;
    assert!(ap_addr.ip().is_loopback(), "{ap_addr}");
    let foreign = UdpSocket::bind("127.0.0.1:0")?;
    foreign.send_to(&[], ap_addr)?;
    foreign.send_to(b"\xfd\x09 not a frame", ap_addr)?;
    vehicle.send_to(&[], ap_addr)?;
    // Two more heartbeats (1 Hz) after the datagrams: it is still running.
    for k in 0..2 {
        vehicle
            .recv_from(&mut buf)
            .with_context(|| format!("heartbeat {k} after the empty datagrams"))?;
    }
    assert!(ap.is_running(), "{}", stderr_of(&dir, "autopilot"));
    let status = ap.interrupt(Duration::from_secs(10))?;
    assert!(status.success(), "{status}");
    let summary = stdout_of(&dir, "autopilot");
    // The vehicle's empty datagram is the one malformed frame; the foreign ones never arrived.
    assert_eq!(figure(&summary, "malformed_frames"), Some(1.0), "{summary}");
    Ok(())
}

/// Issue 17: a vehicle that does not describe its airframe (a PX4 without SIH: pymavlink's
/// vehicle answering no parameter) is refused once the handshake's deadline passes, naming
/// the parameters it lacks; it is never commanded, and the autopilot exits non-zero. The
/// same vehicle describing the test models' airframe is flown (the tests above).
#[test]
fn a_vehicle_that_does_not_describe_its_airframe_is_refused_naming_what_is_missing() -> Result<()> {
    let dir = scratch_dir("autopilot_cli_undescribed");
    let model = make_model(&dir, "linear")?;
    let port = free_udp_port();
    let mut ap = spawn_autopilot(&dir, "autopilot", &model, port, &["--lockstep"])?;
    let out = run_py(
        "autopilot_vehicle.py",
        &[
            "--port",
            &port.to_string(),
            "--states",
            "5",
            "--airframe",
            "none",
        ],
        Duration::from_secs(60),
    )?;
    assert_eq!(figure(&out, "answers"), Some(0.0), "{out}");
    assert_eq!(figure(&out, "releases"), Some(0.0), "{out}");
    // Asked by name, again for those not answered, and bounded (18 names, 3 s, every 250 ms).
    let reads = figure(&out, "param_reads").context("param_reads")?;
    assert!((18.0 * 2.0..=18.0 * 13.0).contains(&reads), "{out}");
    let status = ap.wait("the refusal", Duration::from_secs(30))?;
    let err = stderr_of(&dir, "autopilot");
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("vehicle 1 is: undescribed, 100 Hz; the vehicle does not describe its airframe: no SYS_AUTOSTART, SIH_MASS, SIH_IXX"),
        "{err}"
    );
    assert!(err.contains("SIM_GZ_EC_MAX4"), "{err}");
    let summary = stdout_of(&dir, "autopilot");
    assert_eq!(figure(&summary, "ticks"), Some(0.0), "{summary}");
    assert!(summary.contains("exit: refused"), "{summary}");
    Ok(())
}
