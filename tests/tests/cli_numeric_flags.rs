//! Issue 16 (medium and low): numeric flags taken silently. Every numeric flag of `sitl`,
//! `autopilot`, `train` and `mission` refuses NaN, 0 where 0 means nothing, negative, infinite
//! and absurd values at once, with a message that names the flag, and the process exits
//! non-zero. Before the fix `sitl --physics-rate 0` flew at 50 Hz, `--control-rate 0` at 1 kHz,
//! `--duration-s nan` stopped at once with exit code 0, `--udp 0` sent to port 0,
//! `sitl bench --seconds 1e300` panicked, `train learn --checkpoint-every-s nan` never wrote a
//! checkpoint and `autopilot --connect udpin:127.0.0.1:0` listened where no vehicle sends.

use std::process::Command;
use std::time::Duration;

use anyhow::Result;
use integration_tests::{bin, repo_root, run_with_timeout, scratch_dir};

/// Runs `name args`, expects a refusal (non-zero exit, no panic) whose stderr names `flag`.
fn refused(name: &str, args: &[&str], flag: &str) -> Result<()> {
    let mut c = Command::new(bin(name));
    // `--flag -1` reads -1 as a flag: give negative values as `--flag=-1`.
    let mut joined: Vec<String> = Vec::new();
    for a in args {
        match joined.last_mut() {
            Some(prev) if prev.starts_with("--") && a.starts_with('-') && !a.starts_with("--") => {
                prev.push('=');
                prev.push_str(a);
            }
            _ => joined.push((*a).to_string()),
        }
    }
    c.args(&joined);
    // A flag wrongly taken must not hang the test: the run would go on, and time out here.
    let out = run_with_timeout(c, Duration::from_secs(20))?;
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "{name} {args:?} was accepted:\n{err}"
    );
    assert!(
        !err.contains("panicked"),
        "{name} {args:?} panicked:\n{err}"
    );
    assert!(
        err.contains(flag),
        "{name} {args:?}: the message does not name {flag}:\n{err}"
    );
    Ok(())
}

#[test]
fn sitl_physics_rate_zero_control_rate_zero_duration_nan_udp_zero_are_refused() -> Result<()> {
    let bad_f64 = ["nan", "inf", "-inf", "-1", "0", "1e300"];
    for v in bad_f64 {
        refused("sitl", &["--duration-s", v], "--duration-s")?;
    }
    for v in ["0", "49", "10001", "-5", "4294967296"] {
        refused("sitl", &["--physics-rate", v], "--physics-rate")?;
    }
    for v in ["0", "1001", "-1"] {
        refused("sitl", &["--control-rate", v], "--control-rate")?;
    }
    // A state stream faster than the physics would repeat states.
    refused(
        "sitl",
        &["--physics-rate", "100", "--control-rate", "500"],
        "--control-rate",
    )?;
    for v in ["0", "65536", "-1"] {
        refused("sitl", &["--udp", v], "--udp")?;
        refused("sitl", &["--autopilot-port", v], "--autopilot-port")?;
        refused("sitl", &["--fleet-port", v], "--fleet-port")?;
    }
    // The fleet's one policy port is neither the ground station's nor beside per-vehicle ones.
    refused("sitl", &["--fleet-port", "14550"], "--fleet-port")?;
    refused(
        "sitl",
        &["--fleet-port", "24600", "--autopilot-port", "14540"],
        "--fleet-port",
    )?;
    for v in ["nan", "0", "-1", "inf", "10001"] {
        refused("sitl", &["--speed", v], "--speed")?;
    }
    for v in ["0", "255"] {
        refused("sitl", &["--sysid", v], "--sysid")?;
    }
    for v in ["0", "256"] {
        refused("sitl", &["--vehicles", v], "--vehicles")?;
    }
    // Vehicle i has system id --sysid + i, and MAVLink's ends at 255.
    refused("sitl", &["--sysid", "2", "--vehicles", "255"], "--sysid")?;
    refused("sitl", &["--home", "nan,8,400"], "--home")?;
    Ok(())
}

#[test]
fn sitl_bench_absurd_seconds_dt_vehicles_are_refused() -> Result<()> {
    for v in ["nan", "0", "-1", "inf", "1e300"] {
        refused("sitl", &["bench", "--seconds", v], "--seconds")?;
        refused("sitl", &["bench", "--dt", v], "--dt")?;
    }
    for v in ["0", "1000001", "-1"] {
        refused("sitl", &["bench", "--vehicles", v], "--vehicles")?;
    }
    Ok(())
}

#[test]
fn autopilot_rate_duration_port_zero_are_refused() -> Result<()> {
    let policy = repo_root().join("policies/uav.onnx");
    let p = policy.to_str().unwrap();
    for v in ["nan", "0", "-1", "inf", "10001"] {
        refused("autopilot", &["--policy", p, "--rate", v], "--rate")?;
    }
    for v in ["nan", "0", "-1", "inf", "1e300"] {
        refused(
            "autopilot",
            &["--policy", p, "--duration-s", v],
            "--duration-s",
        )?;
    }
    for c in [
        "udpin:127.0.0.1:0",
        "udpout:127.0.0.1:0",
        "tcpout:127.0.0.1:0",
    ] {
        refused(
            "autopilot",
            &["--policy", p, "--connect", c, "--duration-s", "2"],
            "--connect",
        )?;
    }
    // A shared link is one udpout: address for --vehicles N.
    refused("autopilot", &["--policy", p, "--shared-link"], "--vehicles")?;
    refused(
        "autopilot",
        &[
            "--policy",
            p,
            "--shared-link",
            "--vehicles",
            "2",
            "--connect",
            "tcpout:127.0.0.1:5760",
        ],
        "--shared-link",
    )?;
    for v in ["0", "256"] {
        refused("autopilot", &["--policy", p, "--vehicles", v], "--vehicles")?;
        refused("autopilot", &["--policy", p, "--sysid", v], "--sysid")?;
    }
    refused(
        "autopilot",
        &["--policy", p, "--bench", "--ticks", "0"],
        "--ticks",
    )?;
    Ok(())
}

#[test]
fn train_checkpoint_every_nan_steps_zero_episodes_absurd_are_refused() -> Result<()> {
    let dir = scratch_dir("train_numeric_flags");
    let out = dir.join("x.onnx");
    let o = out.to_str().unwrap();
    let config = repo_root().join("training/configs/shaped.toml");
    let c = config.to_str().unwrap();
    for v in ["nan", "0", "-1", "inf"] {
        refused(
            "train",
            &[
                "learn",
                "--config",
                c,
                "--out",
                o,
                "--steps",
                "10",
                "--checkpoint-every-s",
                v,
            ],
            "--checkpoint-every-s",
        )?;
    }
    for v in ["nan", "0", "-1", "inf", "1e300"] {
        refused(
            "train",
            &["learn", "--config", c, "--out", o, "--time-budget-s", v],
            "--time-budget-s",
        )?;
        refused(
            "train",
            &["bench", "--config", c, "--seconds", v],
            "--seconds",
        )?;
    }
    refused(
        "train",
        &["learn", "--config", c, "--out", o, "--steps", "0"],
        "--steps",
    )?;
    let policy = repo_root().join("policies/uav.onnx");
    for v in ["0", "1000001"] {
        refused(
            "train",
            &[
                "eval",
                "--policy",
                policy.to_str().unwrap(),
                "--config",
                c,
                "--episodes",
                v,
            ],
            "--episodes",
        )?;
    }
    assert!(!out.exists(), "a refused run wrote {}", out.display());
    Ok(())
}

#[test]
fn mission_checkpoints_out_of_range_are_refused() -> Result<()> {
    let dir = scratch_dir("mission_numeric_flags");
    let out = dir.join("m.plan");
    for v in ["0", "201", "-1"] {
        refused(
            "mission",
            &[
                "generate",
                "--checkpoints",
                v,
                "--out",
                out.to_str().unwrap(),
            ],
            "--checkpoints",
        )?;
    }
    assert!(!out.exists());
    Ok(())
}

/// Issue 17's disturbance flags: out-of-range wind, factors and latency are refused naming the
/// flag and what was expected.
#[test]
fn sitl_wind_perturb_and_latency_out_of_range_are_refused() -> Result<()> {
    for v in [
        "nan",
        "-1",
        "31",
        "5,abc",
        "5,0,stormy",
        "5,0,light,extra",
        "5,1e9",
    ] {
        refused("sitl", &["--wind", v], "--wind")?;
    }
    for v in [
        "mass",
        "mass=0",
        "mass=nan",
        "mass=10",
        "wings=2",
        "thrust=-1",
    ] {
        refused("sitl", &["--perturb", v], "--perturb")?;
    }
    for v in ["nan", "-1", "501", "inf"] {
        refused("sitl", &["--latency-ms", v], "--latency-ms")?;
        refused("sitl", &["--state-latency-ms", v], "--state-latency-ms")?;
    }
    Ok(())
}

/// Issue 18's flags: `sitl --lockstep --max-speed` and `autopilot --policies-dir`.
#[test]
fn sitl_max_speed_and_autopilot_policies_dir_are_checked() -> Result<()> {
    for v in ["nan", "inf", "-1", "0", "1e300"] {
        refused("sitl", &["--lockstep", "--max-speed", v], "--max-speed")?;
    }
    let policy = repo_root().join("policies/uav.onnx");
    let policy = policy.to_str().unwrap_or_default();
    let dir = scratch_dir("cli_numeric_policies_dir");
    let file = dir.join("a-file");
    std::fs::write(&file, b"")?;
    for d in [
        dir.join("missing").to_str().unwrap_or_default(),
        file.to_str().unwrap_or_default(),
    ] {
        refused(
            "autopilot",
            &["--policy", policy, "--policies-dir", d, "--duration-s", "1"],
            "--policies-dir",
        )?;
    }
    Ok(())
}

/// An error in a run (not a flag clap refuses) is one line, `NAME: error: ...`, that names what
/// was wrong, and no stack backtrace, even where the environment sets RUST_BACKTRACE=1 (it did
/// on the development machine: `sitl --mission` with a missing file printed anyhow's `Error:`
/// and a backtrace).
#[test]
fn a_run_s_error_is_one_line_without_a_backtrace() -> Result<()> {
    let dir = scratch_dir("error_line");
    let missing = dir.join("missing.plan");
    let missing = missing.to_string_lossy().to_string();
    let cases: [(&str, Vec<&str>); 3] = [
        ("sitl", vec!["--mission", &missing, "--duration-s", "0.1"]),
        ("autopilot", vec!["--policy", &missing]),
        ("mission", vec!["validate", &missing]),
    ];
    for (name, args) in cases {
        let mut c = Command::new(bin(name));
        c.args(&args)
            .env("RUST_BACKTRACE", "1")
            .env("XDG_DATA_HOME", &dir);
        let out = run_with_timeout(c, Duration::from_secs(20))?;
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name} {args:?} succeeded:\n{err}");
        let line = err
            .lines()
            .find(|l| l.contains("missing.plan"))
            .unwrap_or_else(|| panic!("{name} {args:?}: the error does not name the file:\n{err}"));
        assert!(
            line.starts_with(&format!("{name}: ")),
            "{name} {args:?}: the error is not the tool's line:\n{err}"
        );
        assert!(
            !err.contains("backtrace") && !err.contains("Error: "),
            "{name} {args:?}: a backtrace or anyhow's report:\n{err}"
        );
    }
    Ok(())
}
