//! The compiled module `uav_policy._core` of the Python package `uav_policy` (PyO3, built by
//! maturin from `pyenv/pyproject.toml`).
//!
//! Owns the Python-facing edge of `training`: [`env::Env`] (the vectorised environment of
//! `train`, stepping into numpy buffers the caller owns, the GIL released), [`learn`]'s
//! rollout worker and learner (our PPO, split so that Ray actors can run the rollouts), and
//! [`export::export_onnx`] (a policy trained in any framework written with the contract's
//! metadata). Does not own the environment, PPO or the ONNX writer (all `training`'s), nor
//! the Gymnasium classes and the Ray driver (Python, `python/uav_policy/`).
//!
//! Everything that comes from Python is checked: a wrong shape, dtype, layout or value is a
//! `ValueError` that names the argument and what was expected; nothing here panics on input.

use pyo3::prelude::*;

mod buffers;
mod env;
mod export;
mod learn;
mod wire;

/// The module `uav_policy._core`.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<env::Env>()?;
    m.add_class::<learn::RolloutWorker>()?;
    m.add_class::<learn::Learner>()?;
    m.add_function(wrap_pyfunction!(export::export_onnx, m)?)?;
    m.add_function(wrap_pyfunction!(env::default_config, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("EPISODE_COLUMNS", env::EPISODE_COLUMNS.to_vec())?;
    Ok(())
}
