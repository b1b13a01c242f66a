//! The reinforcement-learning layer: the actor-critic ([`policy`]), PPO/MAPPO with GAE and the
//! clipped objective ([`ppo`]), the training loop with its checkpoints ([`trainer`]) and the
//! training record and Figures 9-11 ([`record`]).
//!
//! Owns how a policy is learned from rollouts. Does not own the network arithmetic (`nn`), the
//! environment, its tasks and rewards (`env`), or the ONNX export (`export`).

pub mod policy;
pub mod ppo;
pub mod record;
pub mod trainer;
