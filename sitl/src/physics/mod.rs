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

/// Whether every value of `xs` is finite, as `xs.iter().all(|v| v.is_finite())` says, without
/// a branch per value, so that the compiler vectorises it: a value is NaN or infinite exactly
/// when its exponent bits are all ones (IEEE 754-2019, 3.4). perf of a 255-vehicle fleet
/// (2026-12-24): the short-circuiting check of the estimator's 16 x 16 covariance was 60 % of
/// its covariance prediction, a tenth of the whole run.
#[inline]
pub fn all_finite(xs: &[f64]) -> bool {
    const EXP: u64 = 0x7ff0_0000_0000_0000;
    !xs.iter()
        .fold(false, |bad, v| bad | (v.to_bits() & EXP == EXP))
}

#[cfg(test)]
mod all_finite_tests {
    use super::all_finite;

    #[test]
    fn all_finite_says_what_is_finite_says() {
        let specials = [
            0.0,
            -0.0,
            1.0,
            -2.5e300,
            f64::MIN_POSITIVE,
            f64::MIN_POSITIVE / 2.0, // subnormal
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -f64::NAN,
            f64::from_bits(0x7ff0_0000_0000_0001), // a signalling NaN
        ];
        for &a in &specials {
            assert_eq!(all_finite(&[a]), a.is_finite(), "{a:e}");
            for &b in &specials {
                let mut xs = [1.0; 37];
                xs[5] = a;
                xs[31] = b;
                assert_eq!(
                    all_finite(&xs),
                    a.is_finite() && b.is_finite(),
                    "{a:e} {b:e}"
                );
            }
        }
        assert!(all_finite(&[]));
    }
}
