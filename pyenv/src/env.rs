//! [`Env`]: `training`'s vectorised environment (the one `train learn` trains on), stepped
//! from Python into numpy buffers that the Python side allocates once and owns.
//!
//! One call of [`Env::step`] reads the actions in place, steps every agent with the GIL
//! released, and writes observations, rewards and the two end flags straight into the
//! caller's buffers. The one copy left is the observation rows from the environment's own
//! buffer into the caller's (`VecEnv` writes its rows in its parallel pass; 4 bytes per
//! component, about 1 % of a step's time at 256 agents).

use crate::buffers::{Buf, disjoint};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use training::config::{TaskKind, TrainConfig};
use training::env::{EpisodeEnd, ResetMode, VecEnv};

/// The columns of `Env.step`'s `episodes` rows (flags as 0 or 1).
pub const EPISODE_COLUMNS: [&str; 8] = [
    "return",
    "length",
    "time_s",
    "gates",
    "success",
    "crash",
    "timeout",
    "final_error_m",
];

/// Most agents one environment may hold (a bound on what a caller can make us allocate).
pub const MAX_ENVS: usize = 1 << 20;

/// Parses a configuration: `config_toml`, the text of a `train` TOML file (text, not a path,
/// so that a Ray worker on another machine needs no copy of the file), `origin` its name for
/// the errors.
pub fn load_config(config_toml: &str, origin: &str) -> PyResult<TrainConfig> {
    TrainConfig::from_toml_str(config_toml, origin)
        .map_err(|e| PyValueError::new_err(format!("config: {e}")))
}

/// `num_envs` checked.
pub fn check_envs(num_envs: usize, name: &str) -> PyResult<usize> {
    if num_envs == 0 || num_envs > MAX_ENVS {
        return Err(PyValueError::new_err(format!(
            "{name}: {num_envs}, expected 1 to {MAX_ENVS}"
        )));
    }
    Ok(num_envs)
}

fn parse_mode(mode: &str) -> PyResult<ResetMode> {
    match mode {
        "train" => Ok(ResetMode::Train),
        "eval" => Ok(ResetMode::Eval),
        _ => Err(PyValueError::new_err(format!(
            "mode: {mode:?}, expected \"train\" or \"eval\""
        ))),
    }
}

/// The vectorised environment of `train`, for Python.
///
/// `Env(config_toml, num_envs, seed=0, mode="train", origin="config")`: `num_envs` agents of
/// the task of `config_toml` (the text of a `train` TOML file), seeded as `train learn --seed SEED` seeds its environment, resetting
/// as in training (`"train"`) or as `train eval` does (`"eval"`).
#[pyclass(module = "uav_policy._core")]
pub struct Env {
    cfg: TrainConfig,
    env: VecEnv,
    mode: ResetMode,
    ended: Vec<(usize, EpisodeEnd)>,
    /// The input rows a step started from, when they are stacks of observations (to push an
    /// ended episode's last frame onto, for its `final_obs`).
    prev: Vec<f32>,
}

impl Env {
    fn make(cfg: &TrainConfig, n: usize, seed: u64, mode: ResetMode) -> PyResult<VecEnv> {
        VecEnv::new(cfg, n, seed, mode).map_err(|e| PyValueError::new_err(format!("config: {e}")))
    }
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (config_toml, num_envs, seed = 0, mode = "train", origin = "config"))]
    fn new(
        config_toml: &str,
        num_envs: usize,
        seed: u64,
        mode: &str,
        origin: &str,
    ) -> PyResult<Self> {
        let cfg = load_config(config_toml, origin)?;
        let n = check_envs(num_envs, "num_envs")?;
        let mode = parse_mode(mode)?;
        let env = Self::make(&cfg, n, seed, mode)?;
        Ok(Env {
            cfg,
            env,
            mode,
            ended: Vec::new(),
            prev: Vec::new(),
        })
    }

    /// Number of agents.
    #[getter]
    fn num_envs(&self) -> usize {
        self.env.len()
    }

    /// Width of one observation row (the autopilot contract's layout; read it at run time,
    /// it is the model's input width).
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    /// A bound on every observation component: the largest of the contract's clamps
    /// (relative distance, speed, body rate, gate size; `autopilot::contract::observation`'s
    /// module documentation lists them; the attitude and action slots are within [-1, 1]).
    #[getter]
    fn obs_bound(&self) -> f64 {
        use autopilot::contract::observation as o;
        o::MAX_REL_DISTANCE_M
            .max(o::MAX_SPEED_M_S)
            .max(o::MAX_BODY_RATE_RAD_S)
            .max(o::MAX_GATE_SIZE_M)
    }

    /// Width of one critic (privileged) observation row.
    #[getter]
    fn critic_dim(&self) -> usize {
        self.env.critic_dim()
    }

    /// Width of one action row.
    #[getter]
    fn act_dim(&self) -> usize {
        autopilot::contract::ACT_DIM
    }

    /// Control period, s.
    #[getter]
    fn dt_s(&self) -> f64 {
        self.env.dt_s()
    }

    /// The action that holds hover for the nominal vehicle.
    #[getter]
    fn hover_action(&self) -> f32 {
        self.env.hover_action()
    }

    /// The configuration's name.
    #[getter]
    fn config_name(&self) -> String {
        self.cfg.name.clone()
    }

    /// The configuration's `task.n_agents` (the agents `train learn` trains with).
    #[getter]
    fn config_n_agents(&self) -> usize {
        self.cfg.task.n_agents
    }

    /// `"hover"` or `"gates"`.
    #[getter]
    fn task(&self) -> &'static str {
        match self.cfg.task.kind {
            TaskKind::Hover => "hover",
            TaskKind::Gates => "gates",
        }
    }

    /// Hover: steps of an episode before it is truncated; gates: `None` (tau_max per gate).
    #[getter]
    fn episode_steps(&self) -> Option<usize> {
        match self.cfg.task.kind {
            TaskKind::Hover => {
                Some((self.cfg.task.episode_s * self.cfg.task.control_rate_hz).round() as usize)
            }
            TaskKind::Gates => None,
        }
    }

    /// The observation layout (slot names joined by commas), as the model metadata writes it.
    #[getter]
    fn obs_layout(&self) -> PyResult<String> {
        Ok(crate::export::metadata(&self.cfg)?.obs_layout)
    }

    /// Makes the agents anew from `seed` (`train`'s environment with that seed), optionally
    /// switching the reset `mode` (`"train"` or `"eval"`).
    #[pyo3(signature = (seed, mode = None))]
    fn reseed(&mut self, seed: u64, mode: Option<&str>) -> PyResult<()> {
        if let Some(m) = mode {
            self.mode = parse_mode(m)?;
        }
        self.env = Self::make(&self.cfg, self.env.len(), seed, self.mode)?;
        self.ended.clear();
        Ok(())
    }

    /// Restarts every agent as at its first episode, continuing the random streams.
    fn reset_all(&mut self) {
        self.env.reset_all();
        self.ended.clear();
    }

    /// Copies the current observations into `obs` (float32, `num_envs * obs_dim` elements).
    fn observe(&self, obs: &Bound<'_, PyAny>) -> PyResult<()> {
        let o = Buf::<f32>::get(obs, "obs", self.env.obs.len(), true)?;
        // SAFETY: `o` is alive and the GIL is held.
        unsafe { o.raw().slice_mut() }.copy_from_slice(&self.env.obs);
        Ok(())
    }

    /// Copies the current critic observations into `out` (`num_envs * critic_dim`).
    fn critic_observe(&self, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let o = Buf::<f32>::get(out, "out", self.env.cobs.len(), true)?;
        // SAFETY: as in `observe`.
        unsafe { o.raw().slice_mut() }.copy_from_slice(&self.env.cobs);
        Ok(())
    }

    /// Steps every agent by one control period with `actions` (float32, `num_envs * act_dim`,
    /// in [-1, 1]; the contract clamps and counts anything else) and writes the next
    /// observations, the rewards (float32) and the flags `terminated` and `truncated` (uint8
    /// 0 or 1: pass a bool array's `.view(np.uint8)`, which shares its memory) into the given
    /// arrays. An agent whose episode ended has already restarted: `obs` holds
    /// its new episode's first observation; `final_obs` (if given, `num_envs * obs_dim`)
    /// receives the last observation of the ended episode in that agent's row (other rows are
    /// left as they are); `episodes` (if given, float64 `num_envs * 8`) receives each ended
    /// episode's record in its agent's row, in [`EPISODE_COLUMNS`]' order, and zeros in the
    /// other rows (those records are then not kept for `take_episodes`). Returns how many
    /// episodes ended. The GIL is released meanwhile.
    #[pyo3(signature = (actions, obs, reward, terminated, truncated, final_obs = None, episodes = None))]
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        obs: &Bound<'_, PyAny>,
        reward: &Bound<'_, PyAny>,
        terminated: &Bound<'_, PyAny>,
        truncated: &Bound<'_, PyAny>,
        final_obs: Option<&Bound<'_, PyAny>>,
        episodes: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<usize> {
        let n = self.env.len();
        let od = self.env.obs_dim();
        let ad = autopilot::contract::ACT_DIM;
        let a = Buf::<f32>::get(actions, "actions", n * ad, false)?;
        let o = Buf::<f32>::get(obs, "obs", n * od, true)?;
        let r = Buf::<f32>::get(reward, "reward", n, true)?;
        let te = Buf::<u8>::get(terminated, "terminated", n, true)?;
        let tr = Buf::<u8>::get(truncated, "truncated", n, true)?;
        let fo = match final_obs {
            Some(f) => Some(Buf::<f32>::get(f, "final_obs", n * od, true)?),
            None => None,
        };
        let ep = match episodes {
            Some(e) => Some(Buf::<f64>::get(
                e,
                "episodes",
                n * EPISODE_COLUMNS.len(),
                true,
            )?),
            None => None,
        };
        let mut spans = vec![
            ("actions", a.span()),
            ("obs", o.span()),
            ("reward", r.span()),
            ("terminated", te.span()),
            ("truncated", tr.span()),
        ];
        if let Some(f) = &fo {
            spans.push(("final_obs", f.span()));
        }
        if let Some(e) = &ep {
            spans.push(("episodes", e.span()));
        }
        disjoint(&spans)?;
        let (ra, ro, rr, rte, rtr) = (a.raw(), o.raw(), r.raw(), te.raw(), tr.raw());
        let rfo = fo.as_ref().map(|f| f.raw());
        let rep = ep.as_ref().map(|e| e.raw());
        let env = &mut self.env;
        let ended = &mut self.ended;
        let prev = &mut self.prev;
        let frame_dim = autopilot::contract::OBS_DIM;
        let stacked = od != frame_dim;
        let count = py.detach(move || {
            // SAFETY: every buffer is held by this call (a, o, r, te, tr, fo) until after
            // `detach` returns, and no two of them overlap (`disjoint` above). Python code
            // running meanwhile on another thread could write them (as it could any numpy
            // array handed to C code without the GIL): the values would be garbled, but all
            // are plain f32/u8, valid for every bit pattern.
            let (a, o, r, te, tr) = unsafe {
                (
                    ra.slice(),
                    ro.slice_mut(),
                    rr.slice_mut(),
                    rte.slice_mut(),
                    rtr.slice_mut(),
                )
            };
            if stacked && rfo.is_some() {
                prev.clear();
                prev.extend_from_slice(&env.obs);
            }
            env.step(a);
            o.copy_from_slice(&env.obs);
            r.copy_from_slice(&env.reward);
            let mut count = 0;
            for i in 0..n {
                let (d, t) = (env.done[i], env.truncated[i]);
                te[i] = (d && !t) as u8;
                tr[i] = t as u8;
                if d {
                    count += 1;
                    if let Some(f) = &rfo {
                        // SAFETY: as above.
                        let row = &mut unsafe { f.slice_mut() }[i * od..(i + 1) * od];
                        let frame = env.final_frame(i);
                        if stacked {
                            // The stack the step started from, with the last frame pushed on
                            // (what the actor would have seen next had the episode gone on).
                            row.copy_from_slice(&prev[i * od..(i + 1) * od]);
                            if let Ok(frame) =
                                <&[f32; autopilot::contract::OBS_DIM]>::try_from(frame)
                            {
                                autopilot::contract::stack::push_frame(row, frame, false);
                            }
                        } else {
                            row.copy_from_slice(frame);
                        }
                    }
                }
            }
            if let Some(e) = &rep {
                // SAFETY: as above.
                let e = unsafe { e.slice_mut() };
                let w = EPISODE_COLUMNS.len();
                for (i, d) in env.done.iter().enumerate() {
                    if !d {
                        e[i * w..(i + 1) * w].fill(0.0);
                    }
                }
                let from = ended.len();
                if count > 0 {
                    env.drain_ended_indexed(ended);
                }
                for (i, x) in ended.drain(from..) {
                    e[i * w..(i + 1) * w].copy_from_slice(&[
                        x.ret,
                        f64::from(x.steps),
                        x.time_s,
                        f64::from(x.gates),
                        f64::from(u8::from(x.success)),
                        f64::from(u8::from(x.crash)),
                        f64::from(u8::from(x.timeout)),
                        x.final_error_m,
                    ]);
                }
            } else if count > 0 {
                env.drain_ended_indexed(ended);
            }
            count
        });
        drop((a, o, r, te, tr, fo, ep));
        Ok(count)
    }

    /// The records of the episodes that ended since the last call: a dict of equal-length
    /// lists (`index`, `return`, `length`, `time_s`, `gates`, `success`, `crash`, `timeout`,
    /// `final_error_m`).
    fn take_episodes<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let e = std::mem::take(&mut self.ended);
        d.set_item("index", e.iter().map(|(i, _)| *i).collect::<Vec<_>>())?;
        d.set_item("return", e.iter().map(|(_, x)| x.ret).collect::<Vec<_>>())?;
        d.set_item("length", e.iter().map(|(_, x)| x.steps).collect::<Vec<_>>())?;
        d.set_item(
            "time_s",
            e.iter().map(|(_, x)| x.time_s).collect::<Vec<_>>(),
        )?;
        d.set_item("gates", e.iter().map(|(_, x)| x.gates).collect::<Vec<_>>())?;
        d.set_item(
            "success",
            e.iter().map(|(_, x)| x.success).collect::<Vec<_>>(),
        )?;
        d.set_item("crash", e.iter().map(|(_, x)| x.crash).collect::<Vec<_>>())?;
        d.set_item(
            "timeout",
            e.iter().map(|(_, x)| x.timeout).collect::<Vec<_>>(),
        )?;
        d.set_item(
            "final_error_m",
            e.iter().map(|(_, x)| x.final_error_m).collect::<Vec<_>>(),
        )?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "Env(config={:?}, num_envs={}, obs_dim={}, mode={})",
            self.cfg.name,
            self.env.len(),
            self.env.obs_dim(),
            match self.mode {
                ResetMode::Train => "train",
                ResetMode::Eval => "eval",
            }
        )
    }
}

/// A runtime error with context, for the learner's and workers' failures.
pub fn runtime(what: &str, e: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(format!("{what}: {e}"))
}

/// The text of a configuration shipped with the package: `"hover"`
/// (training/configs/hover.toml) or `"paper"` (training/configs/paper.toml), as built.
#[pyfunction]
pub fn default_config(name: &str) -> PyResult<&'static str> {
    match name {
        "hover" => Ok(include_str!("../../training/configs/hover.toml")),
        "paper" => Ok(include_str!("../../training/configs/paper.toml")),
        _ => Err(PyValueError::new_err(format!(
            "default_config: {name:?}, expected \"hover\" or \"paper\""
        ))),
    }
}
