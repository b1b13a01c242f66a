//! The Python package `uav_policy` (issue 20; `pyenv/`, installed into `.venv` by `make venv`):
//! Gymnasium's checker, the same trajectory as `train`'s own environment for the same seed, a
//! policy exported from Python flying `train eval` exactly as `train learn`'s own export, and
//! PPO on a local Ray cluster (head plus two rollout actors) training the hover task to the
//! success `train learn` reaches in the same number of steps.

use anyhow::{Context, Result, bail, ensure};
use integration_tests::{bin, figure, repo_root, run_py, run_with_timeout, scratch_dir};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;
use training::config::TrainConfig;
use training::env::{ResetMode, VecEnv};

fn config(name: &str) -> PathBuf {
    repo_root().join("training/configs").join(name)
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn gymnasium_checker_and_vector_api() -> Result<()> {
    let out = run_py("pyenv_gym_check.py", &[], Duration::from_secs(300))?;
    for check in [
        "check_env_Hover-v0",
        "check_env_Gates-v0",
        "vector_checks_Hover-v0",
        "vector_checks_Gates-v0",
        "obs_stack_3",
        "config_errors",
    ] {
        ensure!(
            out.contains(&format!("{check}: ok")),
            "{check} missing:\n{out}"
        );
    }
    Ok(())
}

/// Steps `train`'s VecEnv (as `train learn --seed` makes it) with varied actions, some out of
/// range, and writes what it saw for the Python side to replay.
fn reference_rollout(dir: &Path, cfg_path: &Path, n: usize, seed: u64, steps: usize) -> Result<()> {
    let cfg = TrainConfig::from_file(cfg_path)?;
    let mut env = VecEnv::new(&cfg, n, seed, ResetMode::Train)?;
    let (mut obs, mut act, mut rew) = (env.obs.clone(), Vec::new(), Vec::new());
    let (mut term, mut trunc) = (Vec::new(), Vec::new());
    let mut a = vec![0.0f32; n * 4];
    for t in 0..steps {
        for (k, x) in a.iter_mut().enumerate() {
            // Around hover with a slow wobble per agent and motor; every 97th value out of
            // range (the contract clamps it).
            let w = ((t * 7 + k * 13) % 29) as f32 / 29.0 - 0.5;
            *x = if (t + k) % 97 == 0 {
                1.5
            } else {
                env.hover_action() + 0.3 * w
            };
        }
        env.step(&a);
        act.extend_from_slice(&a);
        obs.extend_from_slice(&env.obs);
        rew.extend_from_slice(&env.reward);
        for i in 0..n {
            term.push(u8::from(env.done[i] && !env.truncated[i]));
            trunc.push(u8::from(env.truncated[i]));
        }
    }
    std::fs::write(dir.join("obs.f32"), f32_bytes(&obs))?;
    std::fs::write(dir.join("act.f32"), f32_bytes(&act))?;
    std::fs::write(dir.join("rew.f32"), f32_bytes(&rew))?;
    std::fs::write(dir.join("term.u8"), term)?;
    std::fs::write(dir.join("trunc.u8"), trunc)?;
    Ok(())
}

#[test]
fn same_seed_same_trajectory_as_trains_environment() -> Result<()> {
    // Hover (episodes truncate at 5 s = 500 steps) and the paper's gates task (crashes and
    // restarts at random checkpoints).
    for (name, n, seed, steps) in [("hover.toml", 16, 5, 700), ("paper.toml", 8, 9, 600)] {
        let dir = scratch_dir(&format!("pyenv_trajectory_{name}"));
        let cfg = config(name);
        reference_rollout(&dir, &cfg, n, seed, steps)?;
        let out = run_py(
            "pyenv_trajectory_check.py",
            &[
                dir.to_str().context("path")?,
                cfg.to_str().context("path")?,
                &n.to_string(),
                &seed.to_string(),
                &steps.to_string(),
            ],
            Duration::from_secs(300),
        )
        .with_context(|| name.to_string())?;
        ensure!(
            figure(&out, "steps_compared") == Some(steps as f64),
            "{name}:\n{out}"
        );
        // The comparison covered episode ends and restarts.
        let ended = figure(&out, "episodes_ended").unwrap_or(0.0);
        ensure!(ended >= 1.0, "{name}: no episode ended:\n{out}");
    }
    Ok(())
}

fn run_ok(cmd: Command, what: &str, timeout: Duration) -> Result<String> {
    let o = run_with_timeout(cmd, timeout)?;
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    if !o.status.success() {
        bail!(
            "{what} failed ({})\nstdout:\n{stdout}\nstderr:\n{}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        );
    }
    Ok(stdout)
}

fn train_learn(cfg: &Path, out: &Path, steps: u64, seed: u64) -> Result<String> {
    let mut c = Command::new(bin("train"));
    c.args(["learn", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(["--steps", &steps.to_string(), "--seed", &seed.to_string()])
        .args(["--quiet", "--no-tensorboard"]);
    run_ok(c, "train learn", Duration::from_secs(900))
}

fn train_eval(policy: &Path, cfg: &Path, episodes: usize) -> Result<String> {
    let mut c = Command::new(bin("train"));
    c.args(["eval", "--policy"])
        .arg(policy)
        .arg("--config")
        .arg(cfg)
        .args(["--episodes", &episodes.to_string(), "--seed", "3"]);
    run_ok(c, "train eval", Duration::from_secs(600))
}

#[test]
fn onnx_exported_from_python_flies_train_eval() -> Result<()> {
    let dir = scratch_dir("pyenv_export");
    let cfg = config("hover.toml");
    let reference = dir.join("hover.onnx");
    // 2 M steps: what the hover task needs to succeed (1 M gave 0 of 200 in a trial run, 2 M
    // 0.98).
    train_learn(&cfg, &reference, 2_000_000, 2)?;
    let ours = dir.join("hover_py.onnx");
    let out = run_py(
        "pyenv_export_check.py",
        &[
            dir.join("hover.ckpt.json").to_str().context("path")?,
            cfg.to_str().context("path")?,
            ours.to_str().context("path")?,
            reference.to_str().context("path")?,
        ],
        Duration::from_secs(300),
    )?;
    ensure!(out.contains("same_actions: true"), "{out}");
    // `train eval` takes it (the contract's metadata and shapes are checked at load) and it
    // flies exactly as the policy `train learn` exported.
    let a = train_eval(&reference, &cfg, 100)?;
    let b = train_eval(&ours, &cfg, 100)?;
    ensure!(a == b, "the evaluations differ:\n{a}\nvs\n{b}");
    let success = figure(&b, "success_rate").context("success_rate")?;
    ensure!(success > 0.0, "the exported policy never succeeded:\n{b}");
    // The autopilot loads it too (its contract checks, then ticks on a synthetic vehicle).
    let mut c = Command::new(bin("autopilot"));
    c.arg("--policy")
        .arg(&ours)
        .args(["--bench", "--ticks", "200"]);
    run_ok(c, "autopilot --bench", Duration::from_secs(120))?;
    Ok(())
}

/// Processes whose command line mentions `needle` (Ray's daemons and workers carry their
/// session folder in their arguments), other than this test process.
fn processes_with(needle: &str) -> Vec<(u32, String)> {
    let me = std::process::id();
    let mut found = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return found;
    };
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if pid == me {
            continue;
        }
        if let Ok(raw) = std::fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&raw).replace('\0', " ");
            if cmd.contains(needle) {
                found.push((pid, cmd));
            }
        }
    }
    found
}

#[test]
fn ray_cluster_trains_hover_as_train_learn() -> Result<()> {
    let dir = scratch_dir("pyenv_ray");
    let cfg = config("hover.toml");
    // The budget that trains hover with `train learn` (see the export test).
    let steps: u64 = 2_000_000;
    let learn = dir.join("learn.onnx");
    let learn_out = train_learn(&cfg, &learn, steps, 1)?;
    // Ray's session folder: its own, fresh, short (Ray's Unix socket paths must fit in 107
    // bytes), removed at the end. Ray picks free ports for the cluster it starts.
    let ray_tmp = std::env::temp_dir().join(format!("uavray-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&ray_tmp);
    std::fs::create_dir_all(&ray_tmp)?;
    let ray_onnx = dir.join("ray.onnx");
    let mut c = Command::new(integration_tests::python());
    c.args(["-m", "uav_policy.ray_train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&ray_onnx)
        .args([
            "--actors",
            "2",
            "--steps",
            &steps.to_string(),
            "--seed",
            "1",
        ])
        .arg("--ray-temp-dir")
        .arg(&ray_tmp)
        .arg("--quiet")
        .env("RAY_USAGE_STATS_ENABLED", "0");
    // Ray's start-up alone takes 10-30 s on 2 busy cores; the deadline is generous.
    let result = run_ok(c, "ray_train", Duration::from_secs(1800));
    // Shut down cleanly: nothing of the cluster is left running (whatever the outcome).
    let needle = ray_tmp.to_string_lossy().to_string();
    let gone =
        integration_tests::wait_for("Ray's processes to exit", Duration::from_secs(120), || {
            processes_with(&needle).is_empty()
        });
    let left = processes_with(&needle);
    let _ = std::fs::remove_dir_all(&ray_tmp);
    let ray_out = result?;
    gone.with_context(|| format!("left running: {left:?}"))?;
    ensure!(figure(&ray_out, "actors") == Some(2.0), "{ray_out}");
    ensure!(
        figure(&ray_out, "env_steps") == figure(&learn_out, "env_steps"),
        "not the same number of steps:\n{ray_out}\nvs\n{learn_out}"
    );
    // `train learn`'s outputs, the record with its columns.
    for f in [
        "ray.onnx",
        "ray.csv",
        "ray.ckpt.json",
        "ray_fig9_reward.png",
        "ray_fig10_loss.png",
        "ray_fig11_episode_length.png",
    ] {
        ensure!(dir.join(f).exists(), "{f} missing");
    }
    let header = |p: &str| -> Result<String> {
        Ok(std::fs::read_to_string(dir.join(p))?
            .lines()
            .next()
            .unwrap_or_default()
            .to_string())
    };
    ensure!(
        header("ray.csv")? == header("learn.csv")?,
        "CSV columns differ"
    );
    ensure!(header("ray.csv")? == training::rl::record::HEADER);
    // The same success as `train learn`, by the same evaluation.
    let a = figure(&train_eval(&learn, &cfg, 200)?, "success_rate").context("success_rate")?;
    let b = figure(&train_eval(&ray_onnx, &cfg, 200)?, "success_rate").context("success_rate")?;
    ensure!(
        a >= 0.8,
        "train learn itself did not train hover: success {a}"
    );
    ensure!(
        b >= a - 0.1,
        "Ray: success {b}, train learn {a} in the same {steps} steps"
    );
    Ok(())
}
