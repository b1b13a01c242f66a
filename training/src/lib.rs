//! Produces the policies `autopilot` runs.
//!
//! Owns: the vectorised environment over `sitl`'s physics and `mission`'s courses, the paper's
//! episode rules and rewards (Table 1, eqs. 14-19), PPO/MAPPO, ONNX export with the `autopilot`
//! contract's metadata, and the training record. Does not own: physics (`sitl`), checkpoints,
//! gate crossing and worlds (`mission`), the observation layout and action mapping
//! (`autopilot::contract`).

pub mod adam;
pub mod config;
pub mod course;
pub mod env;
pub mod eval;
pub mod export;
pub mod gemm;
pub mod mlp;
pub mod normalizer;
pub mod policy;
pub mod ppo;
pub mod record;
pub mod reward;
pub mod rng;
pub mod trainer;
