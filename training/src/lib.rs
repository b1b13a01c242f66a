//! Produces the policies `autopilot` runs.
//!
//! Owns: the vectorised environment over `sitl`'s batched physics and `mission`'s worlds, the
//! paper's episode rules and rewards (Table 1, eqs. 14-19), PPO/MAPPO, and ONNX export with
//! the `autopilot` contract's metadata. Does not own: physics, missions, the observation layout.
