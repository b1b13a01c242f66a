//! [`export_onnx`]: a policy trained in any framework (Stable-Baselines3, CleanRL, RLlib, ...)
//! written as `train learn` writes its own: `obs` -> normalisation -> tanh MLP -> clip to
//! [-1, 1] -> `action`, with the contract's metadata for the configuration's vehicle and
//! control rate, by `training::export` (the one ONNX writer).

use crate::buffers::Buf;
use crate::env::{load_config, runtime};
use autopilot::contract::ModelMetadata;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use training::config::TrainConfig;
use training::env::{ResetMode, VecEnv};
use training::nn::normalizer::{EPS, RunningNorm};
use training::rl::policy::{ActorCritic, PolicyShape};

/// The contract metadata of a policy for `cfg`'s task, as `train learn` writes it (its
/// observation stack, `training_config` among the extra keys).
pub fn metadata(cfg: &TrainConfig) -> PyResult<ModelMetadata> {
    let preset = sitl::physics::Preset::load(&cfg.task.preset)
        .map_err(|e| PyValueError::new_err(format!("config: task.preset: {e}")))?;
    let mut m = training::export::metadata_for(&preset, cfg.task.control_rate_hz)
        .with_obs_stack(cfg.task.obs_stack);
    m.extra.insert("training_config".into(), cfg.name.clone());
    Ok(m)
}

/// Writes the ONNX policy `path` for the task of `config_toml` (the text of a `train` TOML
/// file; `origin` names it in errors).
///
/// - `weights[l]`: float32 `[in, out]` (row-major; a `torch.nn.Linear`'s weight is `[out,
///   in]`: pass its transpose), `biases[l]`: float32 `[out]`. Hidden layers are followed by
///   tanh (the default of Stable-Baselines3's `MlpPolicy` for PPO); the first layer's input
///   is the environment's observation width and the last layer's output the action width (4).
/// - `obs_mean`, `obs_var`: float64-convertible per-component statistics the network was
///   trained on (`VecNormalize.obs_rms.mean` / `.var`); the graph computes
///   `clip((obs - mean) / sqrt(var + 1e-8), -10, 10)`. Both `None`: no normalisation.
/// - `metadata`: extra string key/values (the contract's own keys cannot be overridden).
///
/// The result is accepted by `autopilot --policy` and `train eval`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (path, weights, biases, config_toml, obs_mean = None, obs_var = None, metadata = None, origin = "config"))]
pub fn export_onnx(
    path: PathBuf,
    weights: Vec<Bound<'_, PyAny>>,
    biases: Vec<Bound<'_, PyAny>>,
    config_toml: &str,
    obs_mean: Option<Vec<f64>>,
    obs_var: Option<Vec<f64>>,
    metadata: Option<BTreeMap<String, String>>,
    origin: &str,
) -> PyResult<()> {
    let cfg = load_config(config_toml, origin)?;
    let probe = VecEnv::new(&cfg, 1, 0, ResetMode::Eval)
        .map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
    let (obs_dim, act_dim) = (probe.obs_dim(), autopilot::contract::ACT_DIM);
    if weights.is_empty() || weights.len() != biases.len() {
        return Err(PyValueError::new_err(format!(
            "weights, biases: {} and {} layers, expected the same number, at least 1",
            weights.len(),
            biases.len()
        )));
    }
    let mut sizes = vec![obs_dim];
    let mut params = Vec::new();
    for (l, (w, b)) in weights.iter().zip(&biases).enumerate() {
        let (wb, shape) = Buf::<f32>::get_any(w, &format!("weights[{l}]"))?;
        let fan_in = *sizes.last().unwrap_or(&0);
        if shape.len() != 2 || shape[0] != fan_in || shape[1] == 0 {
            return Err(PyValueError::new_err(format!(
                "weights[{l}]: shape {shape:?}, expected [{fan_in}, out] (float32, [in, out])"
            )));
        }
        let fan_out = shape[1];
        let bb = Buf::<f32>::get(b, &format!("biases[{l}]"), fan_out, false)?;
        let (wv, bv) = (wb.to_vec(), bb.to_vec());
        if let Some(k) = wv.iter().chain(&bv).position(|x| !x.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "weights[{l}] / biases[{l}]: value {k} is not finite"
            )));
        }
        params.extend(wv);
        params.extend(bv);
        sizes.push(fan_out);
    }
    if sizes.last() != Some(&act_dim) {
        return Err(PyValueError::new_err(format!(
            "weights[{}]: {} outputs, expected the action width {act_dim}",
            weights.len() - 1,
            sizes.last().unwrap_or(&0)
        )));
    }
    let norm = match (obs_mean, obs_var) {
        (None, None) => {
            RunningNorm::from_moments(vec![0.0; obs_dim], vec![1.0 - EPS; obs_dim], 1.0)
        }
        (Some(m), Some(v)) => {
            if m.len() != obs_dim || v.len() != obs_dim {
                return Err(PyValueError::new_err(format!(
                    "obs_mean, obs_var: {} and {} components, expected {obs_dim}",
                    m.len(),
                    v.len()
                )));
            }
            RunningNorm::from_moments(m, v, 1.0)
        }
        _ => {
            return Err(PyValueError::new_err(
                "obs_mean, obs_var: give both or neither",
            ));
        }
    }
    .ok_or_else(|| {
        PyValueError::new_err("obs_mean, obs_var: expected finite means and variances >= 0")
    })?;
    let shape = PolicyShape {
        obs_dim,
        critic_dim: probe.critic_dim(),
        act_dim,
        hidden: sizes[1..sizes.len() - 1].to_vec(),
    };
    let mut rng = mission::rng::Pcg64::new(0, 0);
    let mut ac = ActorCritic::new(shape, 0.0, &[0.0; 4], &mut rng);
    if ac.actor.params.len() != params.len() {
        return Err(runtime(
            "export",
            format!(
                "{} parameters for sizes {sizes:?}, the MLP has {}",
                params.len(),
                ac.actor.params.len()
            ),
        ));
    }
    ac.actor.params = params;
    ac.obs_norm = norm;
    let mut meta = self::metadata(&cfg)?;
    for (k, v) in metadata.unwrap_or_default() {
        meta.extra.insert(k, v);
    }
    meta.extra
        .entry("training_driver".into())
        .or_insert_with(|| "uav_policy.export_onnx".into());
    training::export::write_policy(&path, &ac, &meta, obs_dim, act_dim)
        .map_err(|e| runtime("export", e))
}
