//! Produces the policies `autopilot` runs.
//!
//! Owns: the vectorised environment over `sitl`'s physics and `mission`'s courses, the paper's
//! episode rules and rewards (Table 1, eqs. 14-19), PPO/MAPPO, ONNX export with the `autopilot`
//! contract's metadata, and the training record. Does not own: physics (`sitl`), checkpoints,
//! gate crossing and worlds (`mission`), the observation layout and action mapping
//! (`autopilot::contract`).
//!
//! Layers (`nn` and `env` do not use each other; `rl` builds on both, `export` on `rl`):
//! - [`nn`]: numbers only: the GEMM kernels, the MLP, Adam and the observation normaliser.
//! - [`env`]: the environment: the vectorised environment, its courses, the rewards and the
//!   evaluation of exported policies.
//! - [`rl`]: learning: the actor-critic, PPO/MAPPO, the training loop and its record.
//! - [`export`]: the ONNX file of a trained actor-critic.
//! - [`tensorboard`]: TensorBoard event files of the record's rows (SB3's scalar names).
//!
//! [`config`] (the TOML configuration, with `rl`'s PPO section) serves all of them; the seeded
//! random streams are `mission::rng::Pcg64`, the workspace's one generator module.

pub mod config;
pub mod env;
pub mod export;
pub mod nn;
pub mod rl;
pub mod tensorboard;
