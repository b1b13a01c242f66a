//! The policy contract: the one definition of what a policy sees (the observation vector) and
//! what its outputs mean (the action mapping), and the ONNX model metadata that carries the
//! contract's version. The runtime (`autopilot`) and the trainer (`training`) both use exactly
//! this code, so a policy trained against the simulator reads the same numbers in flight.
//!
//! Versioning: any change to the observation layout, its frames, its clipping, or to the
//! action mapping bumps [`CONTRACT_VERSION`]. A model records the version and the layout
//! string it was trained with (see [`metadata`]); the runtime refuses any other.

pub mod action;
pub mod metadata;
pub mod observation;
pub mod stack;

pub use action::{ActionCheck, ActionMap, CheckedAction, action_to_motor_command};
pub use metadata::{ContractError, ModelAirframe, ModelMetadata};
pub use observation::{GateView, ObservationInput, VehicleView, write_observation};
pub use stack::{ObsStack, input_dim};

/// Version of the contract (observation layout + action mapping). Bumped on any change. This
/// build reads every version from 1 up to this one:
/// - 1: the input is one observation ([`OBS_SLOTS`]);
/// - 2: the input is the last `obs_stack` observations, oldest first ([`stack`]), so that a
///   policy sees how its actions moved the vehicle (a short history, as RAPTOR and Learning to
///   Fly give theirs). A model of `obs_stack` 1 is still written as version 1.
pub const CONTRACT_VERSION: u32 = 2;

/// The most observations a model may stack (contract version 2): 16 frames are 0.32 s at
/// 50 Hz, 0.16 s at 100 Hz.
pub const MAX_OBS_STACK: usize = 16;

/// Number of actions: one per rotor, PX4 quadrotor-X motor order (control index i = motor i+1).
pub const ACT_DIM: usize = 4;

/// Name of the ONNX graph input: float32 `[N, obs_stack * OBS_DIM]` (`[N, OBS_DIM]` in
/// version 1).
pub const INPUT_NAME: &str = "obs";
/// Name of the ONNX graph output: float32 `[N, ACT_DIM]`, nominally in `[-1, 1]`.
pub const OUTPUT_NAME: &str = "action";

/// Names of the observation slots, in order. See [`observation`] for the frames and units.
/// `G` is the current gate's heading frame (local NED turned about Down by the gate's yaw).
pub const OBS_SLOTS: [&str; 33] = [
    // R_GB, rotation from body FRD to G, row-major (9)
    "rot_gb_xx",
    "rot_gb_xy",
    "rot_gb_xz",
    "rot_gb_yx",
    "rot_gb_yy",
    "rot_gb_yz",
    "rot_gb_zx",
    "rot_gb_zy",
    "rot_gb_zz",
    // linear velocity in G, m/s (3)
    "vel_g_x",
    "vel_g_y",
    "vel_g_z",
    // angular velocity in body FRD, rad/s (gyro) (3)
    "omega_b_x",
    "omega_b_y",
    "omega_b_z",
    // current gate centre minus vehicle position, in G, m (3)
    "gate_rel_g_x",
    "gate_rel_g_y",
    "gate_rel_g_z",
    // current gate's passing direction (unit normal), in G (3)
    "gate_normal_g_x",
    "gate_normal_g_y",
    "gate_normal_g_z",
    // current gate size, m (2)
    "gate_width",
    "gate_height",
    // next gate centre minus vehicle position, in G, m (3)
    "next_rel_g_x",
    "next_rel_g_y",
    "next_rel_g_z",
    // next gate's passing direction (unit normal), in G (3)
    "next_normal_g_x",
    "next_normal_g_y",
    "next_normal_g_z",
    // the previous tick's action, in [-1, 1] (4)
    "last_action_0",
    "last_action_1",
    "last_action_2",
    "last_action_3",
];

/// Length of the observation vector.
pub const OBS_DIM: usize = OBS_SLOTS.len();

/// The observation layout as written to (and checked from) a model's metadata: the slot
/// names joined by commas.
pub fn obs_layout() -> String {
    OBS_SLOTS.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slot_names_are_unique_and_layout_round_trips() {
        let layout = obs_layout();
        let back: Vec<&str> = layout.split(',').collect();
        assert_eq!(back.len(), OBS_DIM);
        assert_eq!(back, OBS_SLOTS.to_vec());
        let mut sorted = back.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), OBS_DIM, "duplicate slot name");
    }
}
