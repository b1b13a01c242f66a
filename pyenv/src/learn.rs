//! Our PPO split for distributed training (Ray): [`RolloutWorker`]s each hold a batch of
//! environments and a copy of the actor-critic, and return a finished rollout (GAE done on
//! the worker, with the broadcast critic); the [`Learner`] holds the optimiser, loads every
//! worker's rollout into one buffer (`Ppo::load_rollouts`), merges the workers' observation
//! statistics, runs `train learn`'s PPO update and writes `train learn`'s outputs (ONNX with
//! the contract's metadata, the CSV record, Figures 9-11, a checkpoint `train learn --resume`
//! reads).

use crate::env::{check_envs, load_config, runtime};
use crate::wire::{Episode, Weights, WorkerRollout};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::path::PathBuf;
use std::time::Instant;
use training::config::TrainConfig;
use training::env::{EpisodeEnd, ResetMode, VecEnv};
use training::nn::normalizer::RunningNorm;
use training::rl::policy::PolicyShape;
use training::rl::ppo::Ppo;
use training::rl::record::{self, Row};
use training::rl::trainer::Checkpoint;

/// The network shape `train learn` builds for `env` and `cfg` (the widths read from the
/// environment, never assumed).
fn shape_of(cfg: &TrainConfig, env: &VecEnv) -> PolicyShape {
    PolicyShape {
        obs_dim: env.obs_dim(),
        critic_dim: env.critic_dim(),
        act_dim: autopilot::contract::ACT_DIM,
        hidden: cfg.ppo.hidden.clone(),
    }
}

/// A rollout worker: `RolloutWorker(config_toml, num_envs, seed, origin="config")`: `num_envs` agents of the
/// configuration's task (environment seeded `seed`, as `train learn --seed` seeds its one).
#[pyclass(module = "uav_policy._core")]
pub struct RolloutWorker {
    env: VecEnv,
    ppo: Ppo,
    actions: Vec<f32>,
    ended: Vec<EpisodeEnd>,
}

#[pymethods]
impl RolloutWorker {
    #[new]
    #[pyo3(signature = (config_toml, num_envs, seed, origin = "config"))]
    fn new(config_toml: &str, num_envs: usize, seed: u64, origin: &str) -> PyResult<Self> {
        let cfg = load_config(config_toml, origin)?;
        let n = check_envs(num_envs, "num_envs")?;
        let env = VecEnv::new(&cfg, n, seed, ResetMode::Train)
            .map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
        let bias = [env.hover_action(); autopilot::contract::ACT_DIM];
        let ppo = Ppo::new(cfg.ppo.clone(), shape_of(&cfg, &env), n, &bias, seed);
        Ok(RolloutWorker {
            actions: vec![0.0; n * autopilot::contract::ACT_DIM],
            ended: Vec::new(),
            env,
            ppo,
        })
    }

    /// Agents.
    #[getter]
    fn num_envs(&self) -> usize {
        self.env.len()
    }

    /// One rollout of `n_steps` per agent with the broadcast `weights` (the bytes of
    /// `Learner.weights()`), sampled from the policy as `train learn` samples; returns the
    /// bytes `Learner.learn` takes. The GIL is released during the rollout.
    fn rollout<'py>(&mut self, py: Python<'py>, weights: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let w: Weights = serde_json::from_slice(weights)
            .map_err(|e| PyValueError::new_err(format!("weights: {e}")))?;
        w.apply(&mut self.ppo.ac).map_err(PyValueError::new_err)?;
        let bytes = py.detach(|| {
            let t0 = Instant::now();
            let (od, cd) = (self.env.obs_dim(), self.env.critic_dim());
            let n = self.env.len();
            // Only this rollout's observations, for the learner to merge.
            let mut d_obs = RunningNorm::empty(od);
            let mut d_cobs = RunningNorm::empty(cd);
            self.ended.clear();
            while !self.ppo.rollout_full() {
                d_obs.update(&self.env.obs, n);
                d_cobs.update(&self.env.cobs, n);
                self.ppo
                    .act(&self.env.obs, &self.env.cobs, &mut self.actions);
                self.env.step(&self.actions);
                self.ppo.record(
                    &self.env.reward,
                    &self.env.done,
                    &self.env.truncated,
                    &self.env.final_cobs,
                );
                self.env.drain_ended(&mut self.ended);
            }
            self.ppo.finish_rollout(&self.env.cobs);
            let part = self.ppo.rollout_part();
            self.ppo.discard_rollout();
            WorkerRollout {
                part,
                obs_norm: d_obs,
                critic_norm: d_cobs,
                episodes: self
                    .ended
                    .iter()
                    .map(|e| Episode {
                        ret: e.ret,
                        steps: e.steps,
                        gates: e.gates,
                        success: e.success,
                        crash: e.crash,
                        missed: e.missed,
                    })
                    .collect(),
                rollout_s: t0.elapsed().as_secs_f64(),
            }
            .encode()
        });
        Ok(PyBytes::new(py, &bytes))
    }
}

/// The learner: `Learner(config_toml, num_envs, seed, origin="config")`: the actor-critic and its optimiser for
/// `num_envs` agents in all (the sum over the workers), initialised as `train learn --seed`
/// initialises its networks.
#[pyclass(module = "uav_policy._core")]
pub struct Learner {
    cfg: TrainConfig,
    ppo: Ppo,
    seed: u64,
    env_steps: u64,
    rows: Vec<Row>,
}

fn mean(eps: &[Episode], f: impl Fn(&Episode) -> f64) -> f64 {
    if eps.is_empty() {
        f64::NAN
    } else {
        eps.iter().map(f).sum::<f64>() / eps.len() as f64
    }
}

fn row_dict<'py>(py: Python<'py>, r: &Row) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in record::HEADER.split(',').zip(r.fields()) {
        d.set_item(k, v.parse::<f64>().unwrap_or(f64::NAN))?;
    }
    Ok(d)
}

#[pymethods]
impl Learner {
    #[new]
    #[pyo3(signature = (config_toml, num_envs, seed, origin = "config"))]
    fn new(config_toml: &str, num_envs: usize, seed: u64, origin: &str) -> PyResult<Self> {
        let cfg = load_config(config_toml, origin)?;
        let n = check_envs(num_envs, "num_envs")?;
        // One agent is enough to read the widths and the hover action.
        let probe = VecEnv::new(&cfg, 1, seed, ResetMode::Train)
            .map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
        let bias = [probe.hover_action(); autopilot::contract::ACT_DIM];
        let ppo = Ppo::new(cfg.ppo.clone(), shape_of(&cfg, &probe), n, &bias, seed);
        Ok(Learner {
            cfg,
            ppo,
            seed,
            env_steps: 0,
            rows: Vec::new(),
        })
    }

    /// Agents per iteration, all workers together.
    #[getter]
    fn num_envs(&self) -> usize {
        self.ppo.n_envs()
    }

    /// Steps per agent and rollout (`[ppo] n_steps`).
    #[getter]
    fn n_steps(&self) -> usize {
        self.ppo.cfg.n_steps
    }

    /// Environment steps learned from so far.
    #[getter]
    fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Updates so far.
    #[getter]
    fn updates(&self) -> usize {
        self.rows.len()
    }

    /// The configuration's name.
    #[getter]
    fn config_name(&self) -> String {
        self.cfg.name.clone()
    }

    /// The current networks, for the workers' `rollout` (bytes).
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let w =
            serde_json::to_vec(&Weights::of(&self.ppo.ac)).map_err(|e| runtime("weights", e))?;
        Ok(PyBytes::new(py, &w))
    }

    /// One PPO update on the workers' rollouts (`parts`: the bytes of their `rollout`, in a
    /// fixed order), `progress` in [0, 1] driving the learning-rate schedule as in `train
    /// learn`; `wall_s` the run's time so far and `rollout_s` the time the rollouts took as the
    /// driver measured it. Returns the record row (a dict of the CSV's columns).
    fn learn<'py>(
        &mut self,
        py: Python<'py>,
        parts: Vec<Bound<'py, PyBytes>>,
        progress: f64,
        wall_s: f64,
        rollout_s: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        if !progress.is_finite() || !wall_s.is_finite() || !rollout_s.is_finite() {
            return Err(PyValueError::new_err(
                "progress, wall_s, rollout_s: expected finite numbers",
            ));
        }
        let (od, cd) = (self.ppo.ac.shape.obs_dim, self.ppo.ac.shape.critic_dim);
        let raw: Vec<&[u8]> = parts.iter().map(|p| p.as_bytes()).collect();
        let row = py.detach(|| -> Result<Row, String> {
            let t0 = Instant::now();
            let got = raw
                .iter()
                .enumerate()
                .map(|(k, b)| {
                    WorkerRollout::decode(b, od, cd).map_err(|e| format!("parts[{k}]: {e}"))
                })
                .collect::<Result<Vec<_>, _>>()?;
            let rollouts: Vec<_> = got.iter().map(|w| w.part.clone()).collect();
            self.ppo.load_rollouts(&rollouts)?;
            for w in &got {
                self.ppo.ac.obs_norm.merge(&w.obs_norm);
                self.ppo.ac.critic_norm.merge(&w.critic_norm);
            }
            let lr_scale =
                1.0 - (1.0 - self.cfg.ppo.final_lr_fraction as f64) * progress.clamp(0.0, 1.0);
            let st = self.ppo.update(lr_scale as f32);
            let steps = (self.ppo.cfg.n_steps * self.ppo.n_envs()) as u64;
            self.env_steps += steps;
            let eps: Vec<Episode> = got.iter().flat_map(|w| w.episodes.clone()).collect();
            let update_s = t0.elapsed().as_secs_f64();
            let row = Row {
                update: self.rows.len() as u64 + 1,
                env_steps: self.env_steps,
                wall_s: wall_s + update_s,
                episodes: eps.len() as u64,
                mean_return: mean(&eps, |e| e.ret),
                mean_length: mean(&eps, |e| e.steps as f64),
                success_rate: mean(&eps, |e| e.success as u8 as f64),
                crash_rate: mean(&eps, |e| e.crash as u8 as f64),
                gates_per_episode: mean(&eps, |e| e.gates as f64),
                loss: st.loss as f64,
                policy_loss: st.policy_loss as f64,
                value_loss: st.value_loss as f64,
                entropy: st.entropy as f64,
                approx_kl: st.approx_kl as f64,
                clip_fraction: st.clip_fraction as f64,
                explained_variance: st.explained_variance as f64,
                steps_per_s: steps as f64 / (rollout_s + update_s).max(1e-9),
                rollout_s,
                update_s,
                miss_rate: mean(&eps, |e| e.missed as u8 as f64),
            };
            self.rows.push(row);
            Ok(row)
        });
        let row = row.map_err(PyValueError::new_err)?;
        row_dict(py, &row)
    }

    /// Writes `train learn`'s outputs for model `out` (e.g. `hover.onnx`): the ONNX policy with
    /// the contract's metadata, the CSV record and Figures 9-11 beside it, and the checkpoint
    /// `<out>.ckpt.json`. Returns a dict of the paths written.
    fn save<'py>(&self, py: Python<'py>, out: PathBuf) -> PyResult<Bound<'py, PyDict>> {
        if let Some(dir) = out.parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::create_dir_all(dir).map_err(|e| runtime(&dir.display().to_string(), e))?;
        }
        let mut meta = crate::export::metadata(&self.cfg)?;
        meta.extra
            .insert("training_seed".into(), self.seed.to_string());
        meta.extra
            .insert("training_env_steps".into(), self.env_steps.to_string());
        meta.extra
            .insert("training_driver".into(), "uav_policy.ray_train".into());
        let s = &self.ppo.ac.shape;
        training::export::write_policy(&out, &self.ppo.ac, &meta, s.obs_dim, s.act_dim)
            .map_err(|e| runtime("export", e))?;
        let (csv, figs) = record::paths(&out);
        record::write_csv(&csv, &self.rows).map_err(|e| runtime(&csv.display().to_string(), e))?;
        let d = PyDict::new(py);
        d.set_item("policy", out.display().to_string())?;
        d.set_item("record", csv.display().to_string())?;
        match record::write_plots(&figs, &self.rows, &self.cfg.name) {
            Ok(()) => d.set_item(
                "figures",
                figs.iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>(),
            )?,
            Err(e) => d.set_item("figures_error", e)?,
        }
        let ck_path = out.with_extension("ckpt.json");
        Checkpoint {
            config_name: self.cfg.name.clone(),
            env_steps: self.env_steps,
            updates: self.rows.len() as u64,
            ppo: self.ppo.state(),
        }
        .save(&ck_path)
        .map_err(|e| runtime("checkpoint", e))?;
        d.set_item("checkpoint", ck_path.display().to_string())?;
        Ok(d)
    }
}
