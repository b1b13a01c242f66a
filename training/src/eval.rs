//! Evaluation of an exported policy through ONNX Runtime (`ort`), so that what is measured is
//! the shipped `.onnx` file, not the trainer's in-memory networks.

use crate::config::{TaskKind, TrainConfig};
use crate::env::{EnvError, EpisodeEnd, ResetMode, VecEnv};
use autopilot::contract::{ACT_DIM, INPUT_NAME, ModelMetadata, OBS_DIM, OUTPUT_NAME};
use ort::session::Session;
use ort::value::TensorRef;
use std::path::Path;

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// No ONNX Runtime library was found.
    #[error(
        "ONNX Runtime library not found (looked at {looked}); run `make venv` or set ORT_DYLIB_PATH"
    )]
    NoRuntime {
        /// Where we looked.
        looked: String,
    },
    /// ONNX Runtime refused something.
    #[error("{context}: {message}")]
    Ort {
        /// What we were doing.
        context: String,
        /// ONNX Runtime's message.
        message: String,
    },
    /// The model's metadata does not fit this contract or this configuration.
    #[error("{path}: {message}")]
    Model {
        /// The model.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The environment.
    #[error(transparent)]
    Env(#[from] EnvError),
}

fn ort_err(context: &str) -> impl Fn(ort::Error) -> EvalError + '_ {
    move |e| EvalError::Ort {
        context: context.to_string(),
        message: e.to_string(),
    }
}

/// The process's ONNX Runtime environment: the autopilot runtime's (one library discovery for
/// the whole workspace, and one environment per process, which ONNX Runtime requires).
pub fn ort_environment() -> Result<&'static ort::environment::Environment, EvalError> {
    use autopilot::runtime::RuntimeError;
    autopilot::runtime::ort_environment().map_err(|e| match e {
        RuntimeError::NoRuntime { looked } => EvalError::NoRuntime { looked },
        other => EvalError::Ort {
            context: "loading ONNX Runtime".into(),
            message: other.to_string(),
        },
    })
}

/// An exported policy in an ONNX Runtime session.
pub struct OrtPolicy {
    session: Session,
    /// The model's contract metadata.
    pub meta: ModelMetadata,
}

impl OrtPolicy {
    /// Loads and checks a model (contract metadata, input and output names).
    pub fn load(path: &Path) -> Result<Self, EvalError> {
        let env = ort_environment()?;
        let p = path.display().to_string();
        let session = Session::builder(env)
            .map_err(ort_err("session builder"))?
            .with_intra_threads(1)
            .map_err(|e| EvalError::Ort {
                context: "session options".into(),
                message: e.to_string(),
            })?
            .commit_from_file(path)
            .map_err(ort_err(&p))?;
        let md = session.metadata().map_err(ort_err(&p))?;
        let keys = md.custom_keys().map_err(ort_err(&p))?;
        let props: Vec<(String, String)> = keys
            .into_iter()
            .filter_map(|k| md.custom(&k).map(|v| (k, v)))
            .collect();
        drop(md);
        let meta = ModelMetadata::from_props(props).map_err(|e| EvalError::Model {
            path: p.clone(),
            message: e.to_string(),
        })?;
        let names_ok = session.inputs().iter().any(|i| i.name() == INPUT_NAME)
            && session.outputs().iter().any(|o| o.name() == OUTPUT_NAME);
        if !names_ok {
            return Err(EvalError::Model {
                path: p,
                message: format!("expected input `{INPUT_NAME}` and output `{OUTPUT_NAME}`"),
            });
        }
        Ok(OrtPolicy { session, meta })
    }

    /// Actions for `n` observations (`[n, OBS_DIM]`) into `out` (`[n, ACT_DIM]`).
    pub fn run(&mut self, obs: &[f32], n: usize, out: &mut [f32]) -> Result<(), EvalError> {
        let t = TensorRef::from_array_view(([n, OBS_DIM], &obs[..n * OBS_DIM]))
            .map_err(ort_err("input tensor"))?;
        let outputs = self
            .session
            .run(ort::inputs![INPUT_NAME => t])
            .map_err(ort_err("run"))?;
        let (shape, data) = outputs[OUTPUT_NAME]
            .try_extract_tensor::<f32>()
            .map_err(ort_err("output tensor"))?;
        if data.len() != n * ACT_DIM {
            return Err(EvalError::Ort {
                context: "output".into(),
                message: format!("shape {shape:?}, expected [{n}, {ACT_DIM}]"),
            });
        }
        out[..n * ACT_DIM].copy_from_slice(data);
        Ok(())
    }
}

/// Evaluation figures (`name: value` lines).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EvalSummary {
    /// Episodes evaluated.
    pub episodes: usize,
    /// Fraction that completed the mission (hover: held the point at the end).
    pub success_rate: f64,
    /// Mean checkpoints passed per episode.
    pub checkpoints_per_episode: f64,
    /// Fraction that crashed.
    pub crash_rate: f64,
    /// Mean duration of the successful episodes, s (0 when none succeeded).
    pub mean_time_s: f64,
}

impl EvalSummary {
    /// From episode records.
    pub fn from_episodes(eps: &[EpisodeEnd]) -> Self {
        let n = eps.len().max(1) as f64;
        let ok: Vec<&EpisodeEnd> = eps.iter().filter(|e| e.success).collect();
        EvalSummary {
            episodes: eps.len(),
            success_rate: ok.len() as f64 / n,
            checkpoints_per_episode: eps.iter().map(|e| e.gates as f64).sum::<f64>() / n,
            crash_rate: eps.iter().filter(|e| e.crash).count() as f64 / n,
            mean_time_s: if ok.is_empty() {
                0.0
            } else {
                ok.iter().map(|e| e.time_s).sum::<f64>() / ok.len() as f64
            },
        }
    }

    /// The `name: value` lines.
    pub fn lines(&self) -> String {
        format!(
            "episodes: {}\nsuccess_rate: {:.4}\ncheckpoints_per_episode: {:.3}\ncrash_rate: {:.4}\nmean_time_s: {:.3}\n",
            self.episodes,
            self.success_rate,
            self.checkpoints_per_episode,
            self.crash_rate,
            self.mean_time_s
        )
    }
}

/// Runs `episodes` evaluation episodes of `cfg`'s task with the policy `act` (any batch policy:
/// the ONNX session, or the trainer's forward pass in tests): one agent per episode, all
/// started together, each agent's first episode counted (later ones would over-sample short,
/// failed episodes).
pub fn evaluate(
    cfg: &TrainConfig,
    episodes: usize,
    seed: u64,
    mut act: impl FnMut(&[f32], usize, &mut [f32]) -> Result<(), EvalError>,
) -> Result<EvalSummary, EvalError> {
    let n = episodes.max(1);
    let mut env = VecEnv::new(cfg, n, seed, ResetMode::Eval)?;
    let mut actions = vec![0.0f32; n * ACT_DIM];
    let mut first: Vec<Option<EpisodeEnd>> = vec![None; n];
    let mut ended = Vec::with_capacity(n);
    let max_steps = match cfg.task.kind {
        TaskKind::Hover => (cfg.task.episode_s * cfg.task.control_rate_hz) as usize + 2,
        TaskKind::Gates => {
            ((cfg.reward.tau_max_s * cfg.reward.n_check as f64 + 1.0) * cfg.task.control_rate_hz)
                as usize
        }
    };
    let mut left = n;
    for _ in 0..max_steps {
        if left == 0 {
            break;
        }
        act(&env.obs, n, &mut actions)?;
        env.step(&actions);
        ended.clear();
        env.drain_ended_indexed(&mut ended);
        for &(i, e) in &ended {
            if first[i].is_none() {
                first[i] = Some(e);
                left -= 1;
            }
        }
    }
    let eps: Vec<EpisodeEnd> = first.into_iter().flatten().collect();
    Ok(EvalSummary::from_episodes(&eps[..eps.len().min(episodes)]))
}
