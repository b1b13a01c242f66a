//! The neural-network layer: dense f32 matrix kernels ([`gemm`]), the multilayer perceptron
//! with its batched forward and backward passes ([`mlp`]), the Adam optimiser ([`adam`]) and
//! running observation normalisation ([`normalizer`]).
//!
//! Owns numbers only: nothing here knows about vehicles, rewards or PPO. Does not own the
//! actor-critic built from these parts (`rl::policy`) or the ONNX graph they are exported to
//! (`export`).

pub mod adam;
pub mod gemm;
pub mod mlp;
pub mod normalizer;
