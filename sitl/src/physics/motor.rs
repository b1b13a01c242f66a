//! Motors: the mapping from a normalised command to a rotor speed reference, and the
//! first-order lag of the rotor speed behind it.

use super::preset::Preset;

/// THE mapping from a normalised motor command to a rotor speed reference (rad/s):
/// `w_min + clamp(u, 0, 1) * (w_max - w_min)`. A non-finite command counts as 0.
///
/// This is what PX4's Gazebo bridge does with an actuator output in [0, 1] and
/// `SIM_GZ_EC_MIN`/`SIM_GZ_EC_MAX` (PX4 `src/modules/simulation/gz_bridge/GZMixingInterfaceESC.cpp`).
/// The autopilot uses the same linear map with the preset's limits carried in the model metadata.
#[inline]
pub fn command_to_rotor_speed(u: f64, preset: &Preset) -> f64 {
    let u = if u.is_finite() {
        u.clamp(0.0, 1.0)
    } else {
        0.0
    };
    preset.rotor_speed_min_rad_s + u * (preset.rotor_speed_max_rad_s - preset.rotor_speed_min_rad_s)
}

/// Inverse of [`command_to_rotor_speed`], clamped to [0, 1].
pub fn rotor_speed_to_command(w_rad_s: f64, preset: &Preset) -> f64 {
    let span = preset.rotor_speed_max_rad_s - preset.rotor_speed_min_rad_s;
    let u = (w_rad_s - preset.rotor_speed_min_rad_s) / span;
    if u.is_finite() {
        u.clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// The command that gives, at `voltage_scale` of the reference voltage, the rotor speed
/// reference the nominal map gives `u` times that scale: a brushless motor's speed is about
/// Kv x voltage x duty cycle (no-load; e.g. Chapman, "Electric Machinery Fundamentals", DC motor
/// speed equation), so a sagging battery slows every rotor in proportion and its thrust k_f w^2
/// falls with the square. `voltage_scale` is clamped to [0, 1]: a battery never makes a rotor
/// faster than the preset's map (whose limits are measured on a full pack).
pub fn command_at_voltage(u: f64, voltage_scale: f64, preset: &Preset) -> f64 {
    let k = if voltage_scale.is_finite() {
        voltage_scale.clamp(0.0, 1.0)
    } else {
        1.0
    };
    if k == 1.0 {
        return u;
    }
    rotor_speed_to_command(k * command_to_rotor_speed(u, preset), preset)
}

/// First-order motor lag dw/dt = (w_ref - w) / tau, with tau = `motor_time_constant_s` when
/// speeding up and `motor_time_constant_down_s` when slowing down (Gazebo
/// `MulticopterMotorModel`'s timeConstantUp/Down; L2F `crazyflie.h` uses one constant).
///
/// The reference is held constant over a physics step, so the lag is integrated exactly,
/// w(t) = w_ref + (w0 - w_ref) exp(-t / tau), instead of by RK4: exact at any dt and never
/// stiff, even with x500's 12.5 ms constant at dt = 10 ms. The rigid-body RK4 stages read the
/// rotor speed at their own times from [`MotorSchedule`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorLag {
    pub tau_up_s: f64,
    pub tau_down_s: f64,
}

impl MotorLag {
    pub fn from_preset(preset: &Preset) -> MotorLag {
        MotorLag {
            tau_up_s: preset.motor_time_constant_s,
            tau_down_s: preset.motor_time_constant_down(),
        }
    }

    /// Decay factors exp(-dt/(2 tau)) for the half step, (up, down).
    pub fn half_step_decay(&self, dt_s: f64) -> (f64, f64) {
        (
            (-0.5 * dt_s / self.tau_up_s).exp(),
            (-0.5 * dt_s / self.tau_down_s).exp(),
        )
    }

    /// Exact rotor speed after `dt_s` from `w0` towards `w_ref`.
    pub fn advance(&self, w0: f64, w_ref: f64, dt_s: f64) -> f64 {
        let tau = if w_ref >= w0 {
            self.tau_up_s
        } else {
            self.tau_down_s
        };
        w_ref + (w0 - w_ref) * (-dt_s / tau).exp()
    }
}

/// Rotor speeds at the three RK4 sample times of one step: t0, t0 + dt/2, t0 + dt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorSchedule {
    pub start: [f64; 4],
    pub mid: [f64; 4],
    pub end: [f64; 4],
}

impl MotorSchedule {
    /// Rotor speeds over one step from `w0` towards `w_ref`, given the half-step decay factors
    /// of [`MotorLag::half_step_decay`].
    #[inline(always)]
    pub fn new(w0: &[f64; 4], w_ref: &[f64; 4], half_decay: (f64, f64)) -> MotorSchedule {
        let mut mid = [0.0; 4];
        let mut end = [0.0; 4];
        for i in 0..4 {
            let k = if w_ref[i] >= w0[i] {
                half_decay.0
            } else {
                half_decay.1
            };
            let d = w0[i] - w_ref[i];
            mid[i] = w_ref[i] + d * k;
            end[i] = w_ref[i] + d * (k * k);
        }
        MotorSchedule {
            start: *w0,
            mid,
            end,
        }
    }

    /// Every rotor at a constant speed (no lag), e.g. for tests of the rigid body alone.
    pub fn constant(w: &[f64; 4]) -> MotorSchedule {
        MotorSchedule {
            start: *w,
            mid: *w,
            end: *w,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::Preset;

    #[test]
    fn command_maps_linearly_and_clamps() {
        let p = Preset::builtin("px4_quad").unwrap();
        assert_eq!(command_to_rotor_speed(0.0, &p), 150.0);
        assert_eq!(command_to_rotor_speed(1.0, &p), 1000.0);
        assert_eq!(command_to_rotor_speed(0.5, &p), 575.0);
        assert_eq!(command_to_rotor_speed(-3.0, &p), 150.0);
        assert_eq!(command_to_rotor_speed(7.0, &p), 1000.0);
        assert_eq!(command_to_rotor_speed(f64::NAN, &p), 150.0);
        assert_eq!(command_to_rotor_speed(f64::INFINITY, &p), 150.0);
        for u in [0.0, 0.1, 0.37, 0.9, 1.0] {
            let w = command_to_rotor_speed(u, &p);
            assert!((rotor_speed_to_command(w, &p) - u).abs() < 1e-12);
        }
    }

    #[test]
    fn lag_reaches_63_percent_after_one_time_constant() {
        let lag = MotorLag {
            tau_up_s: 0.0125,
            tau_down_s: 0.025,
        };
        let w = lag.advance(0.0, 1000.0, 0.0125);
        assert!((w - 1000.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{w}");
        let w = lag.advance(1000.0, 0.0, 0.025);
        assert!((w - 1000.0 * (-1.0f64).exp()).abs() < 1e-9, "{w}");
    }

    #[test]
    fn schedule_end_equals_a_full_step_of_the_lag() {
        let lag = MotorLag {
            tau_up_s: 0.02,
            tau_down_s: 0.05,
        };
        let w0 = [100.0, 900.0, 500.0, 500.0];
        let r = [800.0, 200.0, 500.0, 0.0];
        let dt = 0.01;
        let s = MotorSchedule::new(&w0, &r, lag.half_step_decay(dt));
        for i in 0..4 {
            assert!((s.end[i] - lag.advance(w0[i], r[i], dt)).abs() < 1e-9);
            assert!((s.mid[i] - lag.advance(w0[i], r[i], dt / 2.0)).abs() < 1e-9);
        }
    }
}
