//! Vehicle physics: presets, dynamics models (the paper's and the rigid body), the X mixer,
//! motors, RK4, ground contact and its one classification (landing or crash, `contact`), the
//! batched step, and sensors.
//!
//! Frames: world local NED (z down, the open field's ground at z = 0), body FRD. Motors in
//! PX4 quad-X order: 1 front right (CCW), 2 rear left (CCW), 3 front left (CW), 4 rear right
//! (CW). The step is pure: `Quadcopter::step(&self, &mut State, &[f64; 4], dt_s)`.
//! See `sitl/docs/physics.md` for the models, their sources and the paper's corrections.

pub mod batch;
pub mod contact;
pub mod frames;
pub mod ground;
pub mod integrator;
pub mod lanes;
pub mod mixer;
pub mod motor;
pub mod paper_model;
pub mod perturbation;
pub mod preset;
pub mod quadcopter;
pub mod rigid_body;
pub mod sensors;
pub mod state;
pub mod wind;

pub use batch::{step_batch, step_batch_serial};
pub use contact::{CRASH_TOUCHDOWN_M_S, Contact, CrashKind};
pub use mixer::{Mixer, Wrench};
pub use motor::{
    MotorLag, MotorSchedule, command_at_voltage, command_to_rotor_speed, rotor_speed_to_command,
};
pub use paper_model::{PaperInputs, PaperModel};
pub use perturbation::ModelScale;
pub use preset::{BUILTIN_PRESETS, DEFAULT_PRESET, GRAVITY_M_S2, Preset, PresetError};
pub use quadcopter::{Dynamics, FixedStep, ModelKind, Quadcopter};
pub use rigid_body::RigidBody;
pub use sensors::{BaroSample, GpsSample, ImuSample, SensorNoise, Sensors};
pub use state::{State, StateSlots};
pub use wind::{Turbulence, Wind, WindConfig};
