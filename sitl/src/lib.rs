//! The simulated quadcopter and the flight controller a ground station talks to.
//!
//! Owns: vehicle presets, the dynamics models (the paper's and the rigid body), the X mixer,
//! motors, RK4 integration, the batched step, sensors, and the emulated PX4-like flight
//! controller (`Vehicle`, a sans-IO MAVLink state machine) with its cascaded controller and
//! failsafes. Does not own: missions and worlds (`mission`), the policy (`autopilot`).

pub mod driver;
pub mod fleet;
pub mod physics;
pub mod vehicle;
