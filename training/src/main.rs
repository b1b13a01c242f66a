//! `train`: learn a policy (PPO/MAPPO against the sitl physics), evaluate an exported ONNX
//! policy through ONNX Runtime, or measure the training loop's throughput.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;
use training::config::TrainConfig;
use training::env::eval::{Evaluation, Policy, evaluate_with_events};
use training::export;
use training::rl::record;
use training::rl::trainer::{Budget, Checkpoint, Trainer, recent};
use training::tensorboard;

// `train eval --episodes-out`: the episodes for the viewer (issue 21).
mod eval_record;

#[derive(Parser)]
#[command(
    name = "train",
    version,
    about = "Train, evaluate and benchmark UAV policies"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train a policy and export it to ONNX (with a CSV record and Figures 9-11 beside it).
    Learn {
        /// Training configuration (TOML), e.g. training/configs/shaped.toml.
        #[arg(long)]
        config: PathBuf,
        /// Output model, e.g. uav.onnx.
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many wall-clock seconds.
        #[arg(long)]
        time_budget_s: Option<f64>,
        /// Stop after this many environment steps (all agents together).
        #[arg(long)]
        steps: Option<u64>,
        /// Random seed (same seed, same machine, --steps budget -> same policy).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Continue from a checkpoint (`<out>.ckpt.json` of an earlier run).
        #[arg(long)]
        resume: Option<PathBuf>,
        /// Seconds between checkpoints.
        #[arg(long, default_value_t = 60.0)]
        checkpoint_every_s: f64,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// TensorBoard log directory (`tensorboard --logdir DIR`): each run's event file goes to
        /// DIR/<model stem>_<N>/ [default: `tb` beside --out].
        #[arg(long, value_name = "DIR", conflicts_with = "no_tensorboard")]
        tensorboard: Option<PathBuf>,
        /// Write no TensorBoard event files.
        #[arg(long)]
        no_tensorboard: bool,
    },
    /// Evaluate an exported ONNX policy through ONNX Runtime.
    Eval {
        /// The model.
        #[arg(long)]
        policy: PathBuf,
        /// The configuration whose task is flown.
        #[arg(long)]
        config: PathBuf,
        /// Episodes.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also write each episode's gate events (passes, misses with where the gate's plane
        /// was crossed, crashes, timeouts) to this CSV file.
        #[arg(long)]
        events: Option<PathBuf>,
        /// Also write each episode (gates, world, trajectory, outcome) as JSON for
        /// `viewer --replay FILE` (at most 1000 episodes).
        #[arg(long)]
        episodes_out: Option<PathBuf>,
        /// Samples per second of the trajectories in `--episodes-out`.
        #[arg(long, default_value_t = eval_record::DEFAULT_RATE_HZ)]
        episodes_rate_hz: f64,
    },
    /// Export the policy of a checkpoint to ONNX, with the metadata `learn` writes (for a
    /// checkpoint written by an older `train`, so that the model carries what this one adds).
    Export {
        /// The checkpoint (`<out>.ckpt.json` of `learn`).
        #[arg(long)]
        checkpoint: PathBuf,
        /// The configuration it was trained with (its task: the preset and the control rate).
        #[arg(long)]
        config: PathBuf,
        /// Output model.
        #[arg(long)]
        out: PathBuf,
        /// The seed recorded in the metadata (the last stage's `--seed`).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Throughput of the whole training loop (rollouts and updates).
    Bench {
        /// The configuration.
        #[arg(long)]
        config: PathBuf,
        /// Seconds to run.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
}

fn main() {
    // A closed pipe (`train eval ... | head`) ends the process quietly, as it does other
    // command-line tools, instead of a panic at the next print (Rust ignores SIGPIPE).
    // SAFETY: signal(2) with the default action, before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    if let Err(e) = run() {
        eprintln!("train: error: {e:#}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Export {
            checkpoint,
            config,
            out,
            seed,
        } => {
            let cfg = TrainConfig::from_file(&config)?;
            let ck = Checkpoint::load(&checkpoint)?;
            let t = Trainer::new(&cfg, seed, Some(ck))?;
            let meta = metadata(&cfg, seed, &t)?;
            export::write_policy(
                &out,
                &t.ppo.ac,
                &meta,
                t.ppo.ac.shape.obs_dim,
                autopilot::contract::ACT_DIM,
            )?;
            println!("policy: {}", out.display());
            println!("env_steps: {}", t.env_steps);
            Ok(())
        }
        Cmd::Learn {
            config,
            out,
            time_budget_s,
            steps,
            seed,
            resume,
            checkpoint_every_s,
            quiet,
            tensorboard,
            no_tensorboard,
        } => learn(
            &config,
            &out,
            Budget {
                time_s: time_budget_s,
                env_steps: steps,
            },
            seed,
            resume.as_deref(),
            checkpoint_every_s,
            quiet,
            match (no_tensorboard, tensorboard) {
                (true, _) => None,
                (false, Some(dir)) => Some(dir),
                (false, None) => Some(
                    out.parent()
                        .unwrap_or(Path::new(""))
                        .join(DEFAULT_TENSORBOARD_DIR),
                ),
            },
        ),
        Cmd::Eval {
            policy,
            config,
            episodes,
            seed,
            events,
            episodes_out,
            episodes_rate_hz,
        } => match episodes_out {
            Some(out) => eval_episodes(
                &policy,
                &config,
                episodes,
                seed,
                events.as_deref(),
                &out,
                episodes_rate_hz,
            ),
            None => eval(&policy, &config, episodes, seed, events.as_deref()),
        },
        Cmd::Bench { config, seconds } => bench(&config, seconds),
    }
}

/// Ctrl-C (SIGINT) or SIGTERM during `train learn`: finish the current update, then save the
/// checkpoint, export the policy and write the record, as if the budget had run out (a
/// second signal ends the process at once, the default action).
mod interrupt {
    use std::sync::atomic::{AtomicBool, Ordering};

    static REQUESTED: AtomicBool = AtomicBool::new(false);

    extern "C" fn on_signal(sig: libc::c_int) {
        // Async-signal-safe: an atomic store and signal(2) only.
        REQUESTED.store(true, Ordering::SeqCst);
        // SAFETY: restoring the default disposition is async-signal-safe.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
        }
    }

    /// Installs the handler for SIGINT and SIGTERM.
    pub fn install() {
        let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        // SAFETY: `on_signal` only does async-signal-safe work.
        unsafe {
            libc::signal(libc::SIGINT, handler);
            libc::signal(libc::SIGTERM, handler);
        }
    }

    /// Whether a signal asked training to stop.
    pub fn requested() -> bool {
        REQUESTED.load(Ordering::SeqCst)
    }
}

fn checkpoint_path(out: &Path) -> PathBuf {
    out.with_extension("ckpt.json")
}

fn metadata(
    cfg: &TrainConfig,
    seed: u64,
    t: &Trainer,
) -> Result<autopilot::contract::ModelMetadata> {
    let preset = sitl::physics::Preset::load(&cfg.task.preset)?;
    let mut m =
        export::metadata_for(&preset, cfg.task.control_rate_hz).with_obs_stack(cfg.task.obs_stack);
    m.extra.insert("training_config".into(), cfg.name.clone());
    m.extra.insert("training_seed".into(), seed.to_string());
    m.extra
        .insert("training_env_steps".into(), t.env_steps.to_string());
    Ok(m)
}

// The flags of `train learn`, one by one (a struct would only rename them).
#[allow(clippy::too_many_arguments)]
fn learn(
    config: &Path,
    out: &Path,
    budget: Budget,
    seed: u64,
    resume: Option<&Path>,
    checkpoint_every_s: f64,
    quiet: bool,
    tensorboard: Option<PathBuf>,
) -> Result<()> {
    if budget.time_s.is_none() && budget.env_steps.is_none() {
        bail!("give a budget: --time-budget-s S and/or --steps N");
    }
    if let Some(t) = budget.time_s
        && !(t.is_finite() && t > 0.0 && t <= MAX_SECONDS)
    {
        bail!("--time-budget-s: {t} must be a positive number of seconds, at most {MAX_SECONDS:e}");
    }
    if budget.env_steps == Some(0) {
        bail!("--steps: 0 would export an untrained policy; expected at least 1 step");
    }
    // NaN compares false (no checkpoint would ever be written) and 0 or less writes one after
    // every update.
    if !(checkpoint_every_s.is_finite() && checkpoint_every_s > 0.0) {
        bail!("--checkpoint-every-s: {checkpoint_every_s} must be a positive number of seconds");
    }
    let cfg = TrainConfig::from_file(config)?;
    let ck = match resume {
        Some(p) => Some(Checkpoint::load(p)?),
        None => None,
    };
    if let Some(dir) = out.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let ck_obs_dim = ck.as_ref().map(|c| c.ppo.ac.shape.obs_dim);
    let mut t = Trainer::new(&cfg, seed, ck)?;
    if let Some(d) = ck_obs_dim
        && d != t.ppo.ac.shape.obs_dim
    {
        eprintln!(
            "train: the checkpoint's policy takes one observation; widened to a stack of {} (zero weights for the older ones: its actions are unchanged at the start)",
            cfg.task.obs_stack
        );
    }
    let bar = progress_bar(quiet, budget);
    let start = Instant::now();
    let start_steps = t.env_steps;
    let mut tb = tensorboard
        .as_deref()
        .and_then(|logdir| open_tensorboard(logdir, out, resume.is_some(), start_steps));
    let ck_path = checkpoint_path(out);
    let mut last_ck = Instant::now();
    let mut ck_err: Option<String> = None;
    // Not a terminal (a log file, CI): the bar is invisible, so print a plain line every 10 s.
    let plain = !quiet && !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut last_line = Instant::now();
    interrupt::install();
    t.run(budget, |tr, row| {
        let done = tr.env_steps - start_steps;
        if budget.env_steps.is_some() {
            bar.set_position(done);
        } else {
            bar.set_position((start.elapsed().as_secs_f64() * 1000.0) as u64);
        }
        bar.set_message(format!(
            "{:.0} steps/s | reward {:.3} | success {:.2} | loss {:.4}",
            done as f64 / start.elapsed().as_secs_f64().max(1e-9),
            recent(&tr.rows, 5, |r| r.mean_return),
            recent(&tr.rows, 5, |r| r.success_rate),
            row.loss
        ));
        if plain && last_line.elapsed().as_secs_f64() >= 10.0 {
            last_line = Instant::now();
            eprintln!(
                "train: {:.0} s, {} steps, {:.0} steps/s, reward {:.3}, success {:.2}, gates/episode {:.2}, loss {:.4}",
                start.elapsed().as_secs_f64(),
                tr.env_steps,
                done as f64 / start.elapsed().as_secs_f64().max(1e-9),
                recent(&tr.rows, 5, |r| r.mean_return),
                recent(&tr.rows, 5, |r| r.success_rate),
                recent(&tr.rows, 5, |r| r.gates_per_episode),
                row.loss
            );
        }
        if let Some(f) = tb.as_mut() {
            write_tensorboard(f, tr, row, start_steps);
        }
        if last_ck.elapsed().as_secs_f64() >= checkpoint_every_s {
            if let Err(e) = tr.checkpoint().save(&ck_path) {
                ck_err = Some(e.to_string());
            }
            last_ck = Instant::now();
        }
        if interrupt::requested() {
            std::ops::ControlFlow::Break(())
        } else {
            std::ops::ControlFlow::Continue(())
        }
    });
    bar.finish_and_clear();
    let interrupted = interrupt::requested();
    if interrupted {
        eprintln!(
            "train: interrupted after {} updates; saving the checkpoint, the policy and the record",
            t.rows.len()
        );
    }
    if let Some(e) = ck_err {
        eprintln!("train: warning: {e}");
    }
    let wall = start.elapsed().as_secs_f64();
    t.checkpoint().save(&ck_path)?;
    let meta = metadata(&cfg, seed, &t)?;
    export::write_policy(
        out,
        &t.ppo.ac,
        &meta,
        t.ppo.ac.shape.obs_dim,
        autopilot::contract::ACT_DIM,
    )?;
    let (csv, figs) = record::paths(out);
    record::write_csv(&csv, &t.rows).with_context(|| format!("writing {}", csv.display()))?;
    if let Err(e) = record::write_plots(&figs, &t.rows, &cfg.name) {
        eprintln!("train: warning: plots not written: {e}");
    }
    let steps = t.env_steps - start_steps;
    print_report(&t, steps, interrupted, out, &csv, &ck_path, wall);
    if let Some(f) = &tb {
        let run = f.path().parent().unwrap_or(Path::new(""));
        println!("tensorboard: {}", run.display());
    }
    Ok(())
}

/// The log directory of `train learn`'s TensorBoard runs, beside `--out`.
const DEFAULT_TENSORBOARD_DIR: &str = "tb";

/// The event file of this `train learn` under `logdir` (run `<out stem>_<N>`, SB3's layout:
/// `tensorboard --logdir LOGDIR` lists each run by its folder), with its SessionLog START just
/// after the step it starts from. A file that cannot be made is a warning: training goes on without it.
fn open_tensorboard(
    logdir: &Path,
    out: &Path,
    resume: bool,
    start_steps: u64,
) -> Option<tensorboard::EventFile> {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "policy".into());
    let dir = tensorboard::run_dir(logdir, &stem, resume);
    let (unix_s, wall) = unix_now();
    let warn = |e: tensorboard::TensorBoardError| {
        eprintln!("train: warning: TensorBoard events not written: {e}; training goes on");
    };
    match tensorboard::EventFile::create(&dir, unix_s, &hostname(), wall) {
        Ok(mut f) => {
            // One past the checkpoint's step: a reader drops the run's points at or beyond the
            // START step, and the point at the checkpoint's own step is a good one.
            let start = tensorboard::session_start_event(wall, start_steps.saturating_add(1));
            if let Err(e) = f.append(&start) {
                warn(e);
            }
            Some(f)
        }
        Err(e) => {
            warn(e);
            None
        }
    }
}

/// One update's scalars into the event file; the first failed write warns, later ones are
/// dropped by the file itself.
fn write_tensorboard(
    f: &mut tensorboard::EventFile,
    tr: &Trainer,
    row: &record::Row,
    start_steps: u64,
) {
    let log_std = &tr.ppo.ac.log_std;
    let extras = tensorboard::UpdateExtras {
        env_steps_at_start: start_steps,
        learning_rate: tr.learning_rate,
        clip_range: tr.cfg.ppo.clip_eps as f64,
        // SB3's train/std: the mean of exp(log_std) (ppo/ppo.py).
        std: log_std.iter().map(|l| (*l as f64).exp()).sum::<f64>() / log_std.len().max(1) as f64,
    };
    let event = tensorboard::scalars_event(
        unix_now().1,
        row.env_steps,
        &tensorboard::scalars(row, &extras),
    );
    if let Err(e) = f.append(&event) {
        eprintln!("train: warning: TensorBoard events stop here: {e}; training goes on");
    }
}

/// Whole seconds and seconds since the Unix epoch (event files' names and wall times).
fn unix_now() -> (u64, f64) {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    (d.as_secs(), d.as_secs_f64())
}

/// This machine's name, as event file names carry it ("localhost" if it has none).
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname(2) writes at most `buf.len()` bytes into `buf`, which outlives the call.
    let r = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if r != 0 {
        return "localhost".into();
    }
    let n = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

/// The progress bar of `train learn` (hidden with --quiet): environment steps, or elapsed ms
/// of a time budget.
fn progress_bar(quiet: bool, budget: Budget) -> ProgressBar {
    let bar = if quiet {
        ProgressBar::hidden()
    } else if let Some(s) = budget.env_steps {
        ProgressBar::new(s)
    } else {
        ProgressBar::new((budget.time_s.unwrap_or(0.0) * 1000.0) as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar
}

/// The `name: value` lines a finished (or interrupted) `train learn` prints.
fn print_report(
    t: &Trainer,
    steps: u64,
    interrupted: bool,
    out: &Path,
    csv: &Path,
    ck_path: &Path,
    wall: f64,
) {
    if interrupted {
        println!("interrupted: true");
    }
    println!("policy: {}", out.display());
    println!("record: {}", csv.display());
    println!("checkpoint: {}", ck_path.display());
    println!("env_steps: {steps}");
    println!("updates: {}", t.rows.len());
    println!("wall_s: {wall:.1} s");
    println!("env_steps_per_s: {:.0}", steps as f64 / wall.max(1e-9));
    println!(
        "train_success_rate: {:.4}",
        recent(&t.rows, 5, |r| r.success_rate)
    );
    println!(
        "train_mean_return: {:.4}",
        recent(&t.rows, 5, |r| r.mean_return)
    );
}

/// Most `--episodes` of `train eval`: the paper's figures use 100; a million take hours, and
/// more is a typo.
const MAX_EPISODES: usize = 1_000_000;
/// Longest wall-clock budget (s): 10^7 s is 116 days; more is a typo.
const MAX_SECONDS: f64 = 1e7;

/// The configuration and the policy of `train eval`, checked against each other.
fn eval_setup(policy: &Path, config: &Path, episodes: usize) -> Result<(TrainConfig, Policy)> {
    if !(1..=MAX_EPISODES).contains(&episodes) {
        bail!("--episodes {episodes}: expected 1 to {MAX_EPISODES}");
    }
    let mut cfg = TrainConfig::from_file(config)?;
    let p = Policy::load(policy)?;
    // The stack of observations is the model's (its contract), not the task's.
    cfg.task.obs_stack = p.metadata().obs_stack;
    let preset = sitl::physics::Preset::load(&cfg.task.preset)?;
    if p.metadata().preset != preset.name {
        bail!(
            "{}: trained for preset `{}`, but {} flies `{}`",
            policy.display(),
            p.metadata().preset,
            config.display(),
            preset.name
        );
    }
    if (p.metadata().control_rate_hz - cfg.task.control_rate_hz).abs() > 1e-9 {
        bail!(
            "{}: trained at {} Hz, but {} runs at {} Hz",
            policy.display(),
            p.metadata().control_rate_hz,
            config.display(),
            cfg.task.control_rate_hz
        );
    }
    Ok((cfg, p))
}

/// `train eval --episodes-out FILE`: the evaluation, each episode written for the viewer.
fn eval_episodes(
    policy: &Path,
    config: &Path,
    episodes: usize,
    seed: u64,
    events: Option<&Path>,
    out: &Path,
    rate_hz: f64,
) -> Result<()> {
    if events.is_some() {
        bail!("--events and --episodes-out: give one at a time");
    }
    if episodes > eval_record::MAX_EPISODES {
        bail!(
            "--episodes {episodes} with --episodes-out: at most {} episodes are written",
            eval_record::MAX_EPISODES
        );
    }
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1000.0) {
        bail!("--episodes-rate-hz {rate_hz}: expected a rate in (0, 1000] Hz");
    }
    let (cfg, mut p) = eval_setup(policy, config, episodes)?;
    let r = eval_record::evaluate_recorded(&cfg, episodes, seed, rate_hz, |obs, n, o| {
        Ok(p.run_batch(obs, n, o)?)
    })?;
    print!("{}", r.summary.lines());
    eval_record::write(out, &eval_record::to_json(&cfg, rate_hz, &r)?)?;
    println!("episodes_out: {}", out.display());
    Ok(())
}

fn eval(
    policy: &Path,
    config: &Path,
    episodes: usize,
    seed: u64,
    events: Option<&Path>,
) -> Result<()> {
    let (cfg, mut p) = eval_setup(policy, config, episodes)?;
    let e = evaluate_with_events(&cfg, episodes, seed, |obs, n, out| {
        Ok(p.run_batch(obs, n, out)?)
    })?;
    print!("{}", e.summary.lines());
    if let Some(path) = events {
        write_events(path, &e)?;
        println!("events: {}", path.display());
    }
    Ok(())
}

/// `train eval --events`: one CSV row per gate event of each episode.
fn write_events(path: &Path, e: &Evaluation) -> Result<()> {
    let opt = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_default();
    let context = || format!("writing {}", path.display());
    let mut w = csv::Writer::from_path(path).with_context(context)?;
    w.write_record([
        "episode",
        "mission_seed",
        "gate",
        "event",
        "t_s",
        "speed_m_s",
        "right_m",
        "down_m",
        "clearance_m",
    ])
    .with_context(context)?;
    for (k, ep) in e.episodes.iter().enumerate() {
        for ev in &ep.events {
            w.write_record([
                k.to_string(),
                ep.mission_seed.to_string(),
                ev.gate.to_string(),
                ev.kind.name().to_string(),
                format!("{:.2}", ev.t_s),
                format!("{:.2}", ev.speed_m_s),
                opt(ev.at_m.map(|a| a.0)),
                opt(ev.at_m.map(|a| a.1)),
                opt(ev.clearance_m),
            ])
            .with_context(context)?;
        }
    }
    w.flush().with_context(context)
}

fn bench(config: &Path, seconds: f64) -> Result<()> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
        bail!("--seconds: {seconds} must be a positive number, at most 3600");
    }
    let cfg = TrainConfig::from_file(config)?;
    let mut t = Trainer::new(&cfg, 1, None)?;
    let start = Instant::now();
    t.run(
        Budget {
            time_s: Some(seconds),
            env_steps: None,
        },
        |_, _| std::ops::ControlFlow::Continue(()),
    );
    let wall = start.elapsed().as_secs_f64();
    println!("config: {}", cfg.name);
    println!("agents: {}", cfg.task.n_agents);
    println!("threads: {}", rayon::current_num_threads());
    println!("env_steps: {}", t.env_steps);
    println!("updates: {}", t.updates);
    let (roll, upd) = t
        .rows
        .iter()
        .fold((0.0, 0.0), |(a, b), r| (a + r.rollout_s, b + r.update_s));
    println!("rollout_s: {roll:.2}");
    println!("update_s: {upd:.2}");
    // The products' work of the updates (Mlp::train_flops_per_row), and its rate: what the
    // update would take with every product at the dense kernels' own speed is this work over
    // theirs (`cargo bench -p training --bench mlp`).
    let ac = &t.ppo.ac;
    let flops = t.ppo.samples_trained as f64
        * (ac.actor.train_flops_per_row() + ac.critic.train_flops_per_row()) as f64;
    println!("update_gflop: {:.1}", flops / 1e9);
    println!("update_gflop_per_s: {:.1}", flops / 1e9 / upd.max(1e-9));
    println!(
        "env_steps_per_s: {:.0}",
        t.env_steps as f64 / wall.max(1e-9)
    );
    Ok(())
}
