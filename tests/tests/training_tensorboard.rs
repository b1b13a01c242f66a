//! `train learn`'s TensorBoard event files as users meet them: read back by TensorBoard's own
//! reader (EventAccumulator) and held against the CSV record, a resumed run continuing the
//! same curve, the flags that move or drop them, and `tensorboard --logdir` serving the run.

use anyhow::{Context, Result, bail};
use integration_tests::{
    Proc, bin, figure, python, repo_root, run_py, run_with_timeout, scratch_dir, wait_for,
};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A copy of the hover config with 32 agents and small minibatches: 2048 env steps per update.
fn small_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(repo_root().join("training/configs/hover.toml"))
        .expect("shipped config");
    let mut out = String::new();
    for line in text.lines() {
        if line.trim_start().starts_with("n_agents") {
            out.push_str("n_agents = 32\n");
        } else if line.trim_start().starts_with("minibatch_size") {
            out.push_str("minibatch_size = 256\n");
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    let p = dir.join("hover.toml");
    std::fs::write(&p, out).expect("write config");
    p
}

/// Runs `train learn` with `args`; returns its stdout, or fails with both streams.
fn learn(cfg: &Path, out: &Path, args: &[&str]) -> Result<String> {
    let mut c = Command::new(bin("train"));
    c.args(["learn", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(["--seed", "3", "--quiet"])
        .args(args)
        .current_dir(repo_root());
    let o = run_with_timeout(c, Duration::from_secs(120))?;
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    if !o.status.success() {
        bail!("{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    }
    Ok(stdout)
}

/// The `tensorboard: DIR` line of learn's report.
fn run_dir_of(stdout: &str) -> Option<PathBuf> {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("tensorboard: "))
        .map(PathBuf::from)
}

fn event_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| rd.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.to_string_lossy().contains("events.out.tfevents."));
    v.sort();
    v
}

fn check(run: &Path, csvs: &[&Path]) -> Result<String> {
    let mut args = vec![run.to_str().unwrap()];
    args.extend(csvs.iter().map(|p| p.to_str().unwrap()));
    run_py("tensorboard_check.py", &args, Duration::from_secs(120))
}

#[test]
fn the_event_file_reads_back_as_the_csv_and_a_resumed_run_continues_it() -> Result<()> {
    let dir = scratch_dir("training_tensorboard_record");
    let cfg = small_config(&dir);
    let out = dir.join("hover.onnx");
    let s = learn(&cfg, &out, &["--steps", "8192"])?;
    let run = run_dir_of(&s).context(s.clone())?;
    assert_eq!(run, dir.join("tb/hover_1"), "{s}");
    let files = event_files(&run);
    assert_eq!(files.len(), 1, "{files:?}");
    let csv1 = dir.join("stage1.csv");
    std::fs::copy(dir.join("hover.csv"), &csv1)?;
    let ck1 = dir.join("stage1.ckpt.json");
    std::fs::copy(dir.join("hover.ckpt.json"), &ck1)?;
    let c = check(&run, &[&csv1])?;
    assert!(c.contains("tensorboard_check: ok"), "{c}");
    assert_eq!(
        figure(&c, "points"),
        Some(4.0),
        "8192 steps = 4 updates: {c}"
    );
    assert_eq!(figure(&c, "first_step"), Some(2048.0), "{c}");
    assert_eq!(figure(&c, "file_version"), Some(2.0), "{c}");

    // Resumed with the same --out, as the curriculum runs: the same run, a second file, the
    // step axis going on from the checkpoint's 8192.
    let s = learn(
        &cfg,
        &out,
        &[
            "--steps",
            "4096",
            "--resume",
            dir.join("hover.ckpt.json").to_str().unwrap(),
        ],
    )?;
    assert_eq!(run_dir_of(&s), Some(run.clone()), "{s}");
    assert_eq!(event_files(&run).len(), 2);
    let c = check(&run, &[&csv1, &dir.join("hover.csv")])?;
    assert_eq!(figure(&c, "points"), Some(6.0), "{c}");
    assert_eq!(figure(&c, "last_step"), Some(12288.0), "{c}");

    // Resumed again from the first stage's checkpoint, as after a run killed past its last
    // checkpoint: the reader drops the second stage's points beyond 8192 (the SessionLog
    // START) and the curve is the first stage's and this one's.
    let s = learn(
        &cfg,
        &out,
        &["--steps", "2048", "--resume", ck1.to_str().unwrap()],
    )?;
    assert_eq!(run_dir_of(&s), Some(run.clone()), "{s}");
    let c = check(&run, &[&csv1, &dir.join("hover.csv")])?;
    assert_eq!(figure(&c, "points"), Some(5.0), "{c}");
    assert_eq!(figure(&c, "last_step"), Some(10240.0), "{c}");

    // A fresh run beside it is a new run, as SB3 numbers them.
    let s = learn(&cfg, &out, &["--steps", "2048"])?;
    assert_eq!(run_dir_of(&s), Some(dir.join("tb/hover_2")), "{s}");
    let c = check(&dir.join("tb/hover_2"), &[&dir.join("hover.csv")])?;
    assert_eq!(figure(&c, "points"), Some(1.0), "{c}");
    Ok(())
}

#[test]
fn the_flags_move_or_drop_the_event_files_and_a_bad_folder_only_warns() -> Result<()> {
    let dir = scratch_dir("training_tensorboard_flags");
    let cfg = small_config(&dir);
    let out = dir.join("m/uav.onnx");
    let s = learn(&cfg, &out, &["--steps", "2048", "--no-tensorboard"])?;
    assert_eq!(run_dir_of(&s), None, "{s}");
    assert!(!dir.join("m/tb").exists());
    assert!(dir.join("m/uav.csv").exists());

    let logs = dir.join("runs");
    let s = learn(
        &cfg,
        &out,
        &["--steps", "2048", "--tensorboard", logs.to_str().unwrap()],
    )?;
    assert_eq!(run_dir_of(&s), Some(logs.join("uav_1")), "{s}");
    assert_eq!(event_files(&logs.join("uav_1")).len(), 1);

    // A log directory that cannot be made (a file is in the way): a warning, and the model,
    // the record and the checkpoint as always.
    let blocked = dir.join("blocked");
    std::fs::write(&blocked, "a file, not a folder")?;
    let mut c = Command::new(bin("train"));
    c.args(["learn", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("b/uav.onnx"))
        .args(["--steps", "2048", "--quiet", "--tensorboard"])
        .arg(&blocked)
        .current_dir(repo_root());
    let o = run_with_timeout(c, Duration::from_secs(120))?;
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning: TensorBoard events not written")
            && err.contains(blocked.to_str().unwrap()),
        "{err}"
    );
    assert!(dir.join("b/uav.onnx").exists() && dir.join("b/uav.csv").exists());

    // Both flags at once is a usage error.
    let mut c = Command::new(bin("train"));
    c.args(["learn", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .args(["--steps", "2048", "--no-tensorboard", "--tensorboard", "x"]);
    let o = run_with_timeout(c, Duration::from_secs(30))?;
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("cannot be used with"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    Ok(())
}

/// One HTTP/1.0 GET on loopback; the body of a 200 answer.
fn http_get(port: u16, path: &str) -> Result<String> {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port))?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1:{port}\r\n\r\n")?;
    let mut text = String::new();
    s.read_to_string(&mut text)?;
    let (head, body) = text.split_once("\r\n\r\n").context("no end of headers")?;
    if !head.starts_with("HTTP/1.0 200") && !head.starts_with("HTTP/1.1 200") {
        bail!("{path}: {head}");
    }
    Ok(body.to_string())
}

#[test]
fn tensorboard_serves_the_run_and_its_scalars() -> Result<()> {
    let dir = scratch_dir("training_tensorboard_serve");
    let cfg = small_config(&dir);
    let s = learn(&cfg, &dir.join("uav.onnx"), &["--steps", "4096"])?;
    assert_eq!(run_dir_of(&s), Some(dir.join("tb/uav_1")), "{s}");

    // Loopback only; port 0: the OS picks a free one and TensorBoard prints it.
    let tb = python().with_file_name("tensorboard");
    let mut cmd = Command::new(&tb);
    cmd.arg("--logdir")
        .arg(dir.join("tb"))
        .args(["--host", "127.0.0.1", "--port", "0"]);
    let mut server = Proc::spawn("tensorboard", cmd, &dir)?;
    let log = dir.join("tensorboard.stderr");
    let mut port = None;
    wait_for("TensorBoard's address", Duration::from_secs(90), || {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        port = text
            .split("at http://127.0.0.1:")
            .nth(1)
            .and_then(|r| r.split('/').next())
            .and_then(|p| p.parse::<u16>().ok());
        port.is_some() || !server.is_running()
    })?;
    let port = port.with_context(|| {
        format!(
            "tensorboard ended: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        )
    })?;

    // The run and its tags appear once the loader has read the file.
    let mut tags = serde_json::Value::Null;
    wait_for("the run's tags", Duration::from_secs(90), || {
        if let Ok(body) = http_get(port, "/data/plugin/scalars/tags")
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&body)
        {
            tags = v;
        }
        tags["uav_1"]["train/loss"].is_object() || !server.is_running()
    })?;
    let run = tags["uav_1"].as_object().context(tags.to_string())?;
    for t in [
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "rollout/success_rate",
        "train/policy_gradient_loss",
        "train/value_loss",
        "train/entropy_loss",
        "train/approx_kl",
        "train/clip_fraction",
        "train/learning_rate",
        "train/std",
        "time/fps",
    ] {
        assert!(run.contains_key(t), "{t} not served: {tags}");
    }
    let runs: serde_json::Value = serde_json::from_str(&http_get(port, "/data/runs")?)?;
    assert_eq!(runs, serde_json::json!(["uav_1"]));
    // The points of one scalar: [wall_time, step, value] per update.
    let body = http_get(
        port,
        "/data/plugin/scalars/scalars?run=uav_1&tag=train/loss",
    )?;
    let pts: serde_json::Value = serde_json::from_str(&body)?;
    let steps: Vec<u64> = pts
        .as_array()
        .context(body.clone())?
        .iter()
        .filter_map(|p| p[1].as_u64())
        .collect();
    assert_eq!(steps, [2048, 4096], "{body}");
    server.interrupt(Duration::from_secs(30)).ok();
    Ok(())
}
