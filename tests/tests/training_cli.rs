//! The `train` binary as a user runs it: learn with a tiny budget, the files it writes, the
//! `onnx` checker on the exported model, eval through ONNX Runtime, bench, resume, and config
//! errors that name the field and the bound.

use anyhow::Result;
use integration_tests::{
    bin, figure, free_udp_port, lockstep_flight, repo_root, run_py, run_with_timeout, scratch_dir,
};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// OBS_DIM of the policy contract (autopilot::contract::OBS_DIM); the checker asserts it
/// against the model's metadata and its input shape.
const OBS_DIM: &str = "33";

/// A copy of a shipped config with a few agents, so the test runs in seconds.
fn small_config(dir: &Path, name: &str, agents: usize) -> PathBuf {
    let text = std::fs::read_to_string(repo_root().join("training/configs").join(name))
        .expect("shipped config");
    let mut out = String::new();
    for line in text.lines() {
        if line.trim_start().starts_with("n_agents") {
            out.push_str(&format!("n_agents = {agents}\n"));
        } else if line.trim_start().starts_with("minibatch_size") {
            out.push_str("minibatch_size = 256\n");
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    let p = dir.join(name);
    std::fs::write(&p, out).expect("write config");
    p
}

/// The stdout of a run that must have succeeded (else the assertion shows both streams).
fn succeeded(o: &std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

fn train(args: &[&str]) -> Result<std::process::Output> {
    let mut c = Command::new(bin("train"));
    c.args(args).current_dir(repo_root());
    run_with_timeout(c, Duration::from_secs(120))
}

#[test]
fn learn_writes_model_record_plots_and_checkpoint_then_eval_and_resume() -> Result<()> {
    let dir = scratch_dir("training_cli_learn");
    let cfg = small_config(&dir, "hover.toml", 32);
    let out = dir.join("hover.onnx");
    let o = train(&[
        "learn",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "4096",
        "--seed",
        "3",
        "--quiet",
    ])?;
    let stdout = succeeded(&o);
    assert_eq!(figure(&stdout, "env_steps"), Some(4096.0), "{stdout}");
    for f in [
        "hover.onnx",
        "hover.csv",
        "hover.ckpt.json",
        "hover_fig9_reward.png",
        "hover_fig10_loss.png",
        "hover_fig11_episode_length.png",
    ] {
        let p = dir.join(f);
        assert!(
            p.metadata().map(|m| m.len() > 0).unwrap_or(false),
            "{f} missing"
        );
    }
    let csv = std::fs::read_to_string(dir.join("hover.csv"))?;
    assert!(csv.starts_with("update,env_steps"));
    assert_eq!(
        csv.lines().count(),
        1 + 2,
        "4096 steps = 2 updates of 64 steps x 32 agents: {csv}"
    );

    let checked = run_py(
        "training_onnx_check.py",
        &[out.to_str().unwrap(), OBS_DIM],
        Duration::from_secs(60),
    )?;
    assert!(checked.contains("onnx_checker: ok"), "{checked}");
    assert_eq!(figure(&checked, "opset"), Some(17.0));

    let e = train(&[
        "eval",
        "--policy",
        out.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--episodes",
        "20",
        "--seed",
        "1",
    ])?;
    let es = succeeded(&e);
    for k in [
        "success_rate",
        "checkpoints_per_episode",
        "crash_rate",
        "mean_time_s",
    ] {
        let v = figure(&es, k).unwrap_or(f64::NAN);
        assert!(v.is_finite() && v >= 0.0, "{k}: {es}");
    }
    assert_eq!(figure(&es, "episodes"), Some(20.0));

    // Resume continues the step count of the checkpoint.
    let out2 = dir.join("hover2.onnx");
    let r = train(&[
        "learn",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
        "--steps",
        "2048",
        "--resume",
        dir.join("hover.ckpt.json").to_str().unwrap(),
        "--quiet",
    ])?;
    succeeded(&r);
    let ck = std::fs::read_to_string(dir.join("hover2.ckpt.json"))?;
    assert!(
        ck.contains("\"env_steps\":6144"),
        "resumed count: {}",
        &ck[..ck.len().min(200)]
    );
    Ok(())
}

#[test]
fn same_seed_same_policy_bytes() -> Result<()> {
    let dir = scratch_dir("training_cli_determinism");
    let cfg = small_config(&dir, "shaped.toml", 16);
    let mut models = Vec::new();
    for k in 0..2 {
        let out = dir.join(format!("m{k}.onnx"));
        let o = train(&[
            "learn",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--steps",
            "2048",
            "--seed",
            "9",
            "--quiet",
        ])?;
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        models.push(std::fs::read(&out)?);
    }
    assert_eq!(
        models[0], models[1],
        "same seed, same machine -> same policy"
    );
    Ok(())
}

#[test]
fn eval_writes_each_episodes_gate_events() -> Result<()> {
    // The shipped policy on 10 default missions of the open world.
    let dir = scratch_dir("training_cli_events");
    let csv_path = dir.join("events.csv");
    let e = train(&[
        "eval",
        "--policy",
        "policies/uav.onnx",
        "--config",
        "training/configs/gates_recover.toml",
        "--episodes",
        "10",
        "--seed",
        "7",
        "--events",
        csv_path.to_str().unwrap(),
    ])?;
    let out = succeeded(&e);
    let csv = std::fs::read_to_string(&csv_path)?;
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("episode,mission_seed,gate,event,t_s,speed_m_s,right_m,down_m,clearance_m")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == 9), "{csv}");
    // As many passes as checkpoints, in gate order within each episode, each inside the
    // frame; the missions are seeds 1-10 (episode k flies mission_seed + k).
    let passes: Vec<&Vec<&str>> = rows.iter().filter(|r| r[3] == "pass").collect();
    let checkpoints = figure(&out, "checkpoints_per_episode").unwrap() * 10.0;
    assert_eq!(passes.len() as f64, checkpoints.round(), "{out}\n{csv}");
    for k in 0..10 {
        let gates: Vec<u32> = passes
            .iter()
            .filter(|r| r[0] == k.to_string())
            .map(|r| r[2].parse().unwrap())
            .collect();
        assert_eq!(gates, (0..gates.len() as u32).collect::<Vec<_>>(), "{csv}");
    }
    for r in &rows {
        let episode: u64 = r[0].parse()?;
        assert_eq!(r[1], (episode + 1).to_string(), "{r:?}");
        let clearance: Option<f64> = r[8].parse().ok();
        match r[3] {
            "pass" | "wrong_way" => assert!(clearance.unwrap() >= -1e-3, "{r:?}"),
            "outside_frame" => assert!(clearance.unwrap() < 1e-3, "{r:?}"),
            "crash" | "timeout" => assert!(clearance.is_none() && r[6].is_empty(), "{r:?}"),
            other => panic!("unknown event {other}"),
        }
    }
    Ok(())
}

#[test]
fn a_closed_stdout_ends_eval_quietly() -> Result<()> {
    // As `train eval ... | head -1`: the reader is gone before the first line is written.
    let mut child = Command::new(bin("train"))
        .args([
            "eval",
            "--policy",
            "policies/uav.onnx",
            "--config",
            "training/configs/gates.toml",
            "--episodes",
            "2",
        ])
        .current_dir(repo_root())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    drop(child.stdout.take());
    let o = child.wait_with_output()?;
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    use std::os::unix::process::ExitStatusExt;
    const SIGPIPE: i32 = 13; // Linux
    assert_eq!(o.status.signal(), Some(SIGPIPE), "{:?} {err}", o.status);
    Ok(())
}

#[test]
fn bench_prints_env_steps_per_s() -> Result<()> {
    let o = train(&[
        "bench",
        "--config",
        "training/configs/paper.toml",
        "--seconds",
        "1",
    ])?;
    let s = succeeded(&o);
    let v = figure(&s, "env_steps_per_s").expect("env_steps_per_s line");
    assert!(v > 0.0, "{s}");
    Ok(())
}

#[test]
fn config_errors_name_the_field_and_the_bound() -> Result<()> {
    let dir = scratch_dir("training_cli_config_errors");
    let text = std::fs::read_to_string(repo_root().join("training/configs/paper.toml"))?;
    let cases = [
        (
            text.replace("alpha_pt = 0.002", "alpha_pt = 0.07"),
            vec!["reward.alpha_pt", "[0, 0.05)", "eq. 16"],
        ),
        (
            text.replace("[reward]", "[reward]\nalpha_tp = 0.001"),
            vec!["alpha_tp"],
        ),
        (
            text.replace("n_agents = 256", "n_agents = 0"),
            vec!["task.n_agents"],
        ),
    ];
    for (i, (bad, needles)) in cases.iter().enumerate() {
        let p = dir.join(format!("bad{i}.toml"));
        std::fs::write(&p, bad)?;
        let o = train(&[
            "learn",
            "--config",
            p.to_str().unwrap(),
            "--out",
            dir.join("x.onnx").to_str().unwrap(),
            "--steps",
            "10",
        ])?;
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "case {i} accepted");
        for n in needles {
            assert!(err.contains(n), "case {i}: `{n}` not in: {err}");
        }
    }
    Ok(())
}

/// Ctrl-C during `train learn` stops after the current update and still writes the
/// checkpoint, the policy and the record, as a finished budget does.
#[test]
fn ctrl_c_saves_the_checkpoint_policy_and_record() -> Result<()> {
    let dir = scratch_dir("training_cli_ctrl_c");
    let cfg = small_config(&dir, "hover.toml", 32);
    let out = dir.join("hover.onnx");
    let mut c = Command::new(bin("train"));
    c.args([
        "learn",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--time-budget-s",
        "600",
        "--checkpoint-every-s",
        "0.001",
        "--quiet",
    ])
    .current_dir(repo_root());
    let mut p = integration_tests::Proc::spawn("train", c, &dir)?;
    // Until the first update is done: with this checkpoint period the checkpoint appears
    // after it (written by rename, so it is there whole), and the handler is installed.
    integration_tests::wait_for("the first checkpoint", Duration::from_secs(300), || {
        dir.join("hover.ckpt.json").exists() || !p.is_running()
    })?;
    assert!(p.is_running(), "train learn ended before the signal");
    let status = p.interrupt(Duration::from_secs(30))?;
    let stdout = std::fs::read_to_string(dir.join("train.stdout"))?;
    let stderr = std::fs::read_to_string(dir.join("train.stderr"))?;
    assert!(status.success(), "exit {status}\n{stdout}\n{stderr}");
    assert!(stdout.contains("interrupted: true"), "{stdout}");
    assert!(stderr.contains("interrupted after"), "{stderr}");
    let updates = figure(&stdout, "updates").unwrap_or(0.0);
    assert!(updates >= 1.0, "{stdout}");
    for f in ["hover.onnx", "hover.ckpt.json", "hover.csv"] {
        let len = std::fs::metadata(dir.join(f))?.len();
        assert!(len > 0, "{f} is empty");
    }
    Ok(())
}

#[test]
fn export_of_the_final_checkpoint_is_the_model_learn_wrote() -> Result<()> {
    let dir = scratch_dir("training_cli_export");
    let cfg = small_config(&dir, "hover.toml", 32);
    let out = dir.join("hover.onnx");
    let c = cfg.to_str().unwrap();
    succeeded(&train(&[
        "learn",
        "--config",
        c,
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "4096",
        "--seed",
        "5",
        "--quiet",
    ])?);
    let again = dir.join("again.onnx");
    let ck = dir.join("hover.ckpt.json");
    let s = succeeded(&train(&[
        "export",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--config",
        c,
        "--out",
        again.to_str().unwrap(),
        "--seed",
        "5",
    ])?);
    assert!(s.contains("policy: "), "{s}");
    assert_eq!(
        std::fs::read(&out)?,
        std::fs::read(&again)?,
        "not the same model"
    );
    // A checkpoint that is not one is refused with its name.
    std::fs::write(dir.join("bad.ckpt.json"), "{")?;
    let o = train(&[
        "export",
        "--checkpoint",
        dir.join("bad.ckpt.json").to_str().unwrap(),
        "--config",
        c,
        "--out",
        dir.join("x.onnx").to_str().unwrap(),
    ])?;
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.ckpt.json"));
    Ok(())
}

/// Contract version 2: a hover policy of one observation resumed with `obs_stack = 3` is widened
/// (the warm start), trains on, is exported as version 2 with a 99-wide input, and is flown by
/// `train eval`, by `autopilot --bench` and by `autopilot` against sitl in lockstep.
#[test]
fn a_stacked_policy_warm_starts_from_one_observation_and_flies_everywhere() -> Result<()> {
    let dir = scratch_dir("training_cli_stack");
    let one = small_config(&dir, "hover.toml", 32);
    let text = std::fs::read_to_string(&one)?;
    assert!(text.contains("[task]\n"));
    let three = dir.join("hover_stack3.toml");
    std::fs::write(
        &three,
        text.replacen("[task]\n", "[task]\nobs_stack = 3\n", 1),
    )?;
    let out1 = dir.join("one.onnx");
    succeeded(&train(&[
        "learn",
        "--config",
        one.to_str().unwrap(),
        "--out",
        out1.to_str().unwrap(),
        "--steps",
        "4096",
        "--seed",
        "3",
        "--quiet",
        "--no-tensorboard",
    ])?);
    let out3 = dir.join("stack.onnx");
    let r = train(&[
        "learn",
        "--config",
        three.to_str().unwrap(),
        "--out",
        out3.to_str().unwrap(),
        "--steps",
        "2048",
        "--resume",
        dir.join("one.ckpt.json").to_str().unwrap(),
        "--quiet",
        "--no-tensorboard",
    ])?;
    succeeded(&r);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("widened to a stack of 3"), "{err}");

    let checked = run_py(
        "training_onnx_check.py",
        &[out3.to_str().unwrap(), OBS_DIM],
        Duration::from_secs(60),
    )?;
    assert!(checked.contains("onnx_checker: ok"), "{checked}");
    assert_eq!(figure(&checked, "contract_version"), Some(2.0), "{checked}");
    assert_eq!(figure(&checked, "obs_stack"), Some(3.0), "{checked}");
    assert_eq!(figure(&checked, "input_dim"), Some(99.0), "{checked}");

    // `train eval` takes the stack from the model, whatever the config says.
    let e = succeeded(&train(&[
        "eval",
        "--policy",
        out3.to_str().unwrap(),
        "--config",
        one.to_str().unwrap(),
        "--episodes",
        "5",
        "--seed",
        "1",
    ])?);
    assert_eq!(figure(&e, "episodes"), Some(5.0), "{e}");

    let mut b = Command::new(bin("autopilot"));
    b.arg("--policy")
        .arg(&out3)
        .args(["--bench", "--ticks", "200"]);
    let bench = succeeded(&run_with_timeout(b, Duration::from_secs(60))?);
    assert_eq!(figure(&bench, "ticks"), Some(200.0), "{bench}");
    assert_eq!(figure(&bench, "faults"), Some(0.0), "{bench}");

    // A lockstep flight of the crazyflie the policy was trained on: every state answered by
    // the stacked policy, none refused, no fault.
    let port = free_udp_port().to_string();
    let connect = format!("udpout:127.0.0.1:{port}");
    let rel = out3.strip_prefix(repo_root()).unwrap_or(&out3);
    let f = lockstep_flight(
        "training_cli_stack_flight",
        rel.to_str().unwrap(),
        &["--autopilot-port", &port, "--preset", "crazyflie"],
        &["--connect", &connect],
        5,
    )?;
    assert!(
        figure(&f.ap_out, "ticks").unwrap_or(0.0) > 100.0,
        "{}\n{}",
        f.ap_out,
        f.ap_err
    );
    assert_eq!(figure(&f.ap_out, "faults"), Some(0.0), "{}", f.ap_out);
    Ok(())
}
