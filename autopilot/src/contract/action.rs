//! The action mapping (contract version 1): policy output -> motor command -> rotor speed.
//!
//! A policy outputs `a` in `[-1, 1]^4`, one per rotor in PX4 quadrotor-X order (control index
//! i = motor i+1). It maps to the normalised motor command `u = (a + 1) / 2` in `[0, 1]` (what
//! HIL_ACTUATOR_CONTROLS carries for a multicopter's motors: PX4 sends its normalised motor
//! outputs in `controls[0..4]`, 0 = idle, 1 = full, see PX4 `SimulatorMavlink.cpp`), and the
//! vehicle turns `u` into a rotor speed setpoint `w = w_min + u (w_max - w_min)` between the
//! preset's limits (the same linear map as `sitl::physics::command_to_rotor_speed`; PX4's
//! Gazebo-classic bridge does likewise, `gazebo_mavlink_interface.cpp`: rotor velocity =
//! (control + input_offset) * input_scaling + zero_position_armed).
//!
//! Every output is checked: a non-finite component is replaced by the caller's fallback (the
//! runtime passes the last good action), a component outside `[-1, 1]` is clamped; both are
//! counted in [`ActionCheck`]. The runtime turns a run of such faults into a hand-over to the
//! flight controller.

use super::ACT_DIM;

/// What checking one action found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ActionCheck {
    /// Components that were NaN or infinite (replaced by the fallback).
    pub non_finite: u8,
    /// Finite components outside `[-1, 1]` (clamped).
    pub out_of_range: u8,
}

impl ActionCheck {
    /// True when any component had to be corrected.
    pub fn is_fault(&self) -> bool {
        self.non_finite > 0 || self.out_of_range > 0
    }
}

/// A checked action and the motor commands it maps to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckedAction {
    /// The action after the checks, each component in `[-1, 1]`.
    pub action: [f32; ACT_DIM],
    /// Normalised motor commands `u = (a + 1) / 2`, each in `[0, 1]`.
    pub motor_command: [f32; ACT_DIM],
    /// What the checks found.
    pub check: ActionCheck,
}

/// Checks a raw policy output and maps it to motor commands in `[0, 1]`. `fallback` replaces
/// non-finite components (it is itself sanitised: a non-finite fallback counts as 0, i.e.
/// mid-range); pass the last good action, or zeros.
pub fn action_to_motor_command(raw: &[f32; ACT_DIM], fallback: &[f32; ACT_DIM]) -> CheckedAction {
    let mut check = ActionCheck::default();
    let mut action = [0.0f32; ACT_DIM];
    let mut motor_command = [0.0f32; ACT_DIM];
    for i in 0..ACT_DIM {
        let a = raw[i];
        let a = if a.is_nan() || a.is_infinite() {
            check.non_finite += 1;
            let f = fallback[i];
            if f.is_finite() {
                f.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        } else if !(-1.0..=1.0).contains(&a) {
            check.out_of_range += 1;
            a.clamp(-1.0, 1.0)
        } else {
            a
        };
        action[i] = a;
        // (a + 1) / 2 is within [0, 1] for a in [-1, 1] in f32 arithmetic; clamp anyway so
        // the bound does not rest on rounding.
        motor_command[i] = ((a + 1.0) * 0.5).clamp(0.0, 1.0);
    }
    CheckedAction {
        action,
        motor_command,
        check,
    }
}

/// The vehicle's rotor speed limits (from the model's metadata or the vehicle preset).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionMap {
    /// Rotor speed at command 0 (idle), rad/s.
    pub rotor_speed_min_rad_s: f64,
    /// Rotor speed at command 1 (full), rad/s.
    pub rotor_speed_max_rad_s: f64,
}

impl ActionMap {
    /// Rotor speed for a normalised command `u` (clamped to `[0, 1]`, NaN as 0), rad/s:
    /// `w_min + u (w_max - w_min)`.
    pub fn command_to_rotor_speed(&self, u: f32) -> f64 {
        let u = if u.is_nan() {
            0.0
        } else {
            f64::from(u).clamp(0.0, 1.0)
        };
        self.rotor_speed_min_rad_s + u * (self.rotor_speed_max_rad_s - self.rotor_speed_min_rad_s)
    }

    /// Inverse of [`Self::command_to_rotor_speed`], clamped to `[0, 1]` (for hover-command
    /// estimates and tests).
    pub fn rotor_speed_to_command(&self, w_rad_s: f64) -> f32 {
        let span = self.rotor_speed_max_rad_s - self.rotor_speed_min_rad_s;
        if span <= 0.0 || !w_rad_s.is_finite() {
            return 0.0;
        }
        (((w_rad_s - self.rotor_speed_min_rad_s) / span).clamp(0.0, 1.0)) as f32
    }

    /// Rotor speeds for four motor commands, rad/s.
    pub fn rotor_speeds(&self, motor_command: &[f32; ACT_DIM]) -> [f64; ACT_DIM] {
        motor_command.map(|u| self.command_to_rotor_speed(u))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn endpoints_and_midpoint() {
        let c = action_to_motor_command(&[-1.0, 0.0, 1.0, 0.5], &[0.0; 4]);
        assert_eq!(c.motor_command, [0.0, 0.5, 1.0, 0.75]);
        assert!(!c.check.is_fault());
        let m = ActionMap {
            rotor_speed_min_rad_s: 100.0,
            rotor_speed_max_rad_s: 1100.0,
        };
        assert_eq!(
            m.rotor_speeds(&c.motor_command),
            [100.0, 600.0, 1100.0, 850.0]
        );
        assert_eq!(m.rotor_speed_to_command(600.0), 0.5);
    }

    #[test]
    fn nan_takes_fallback_and_big_values_are_clamped() {
        let c = action_to_motor_command(&[f32::NAN, 1e9, -f32::INFINITY, -3.0], &[0.2; 4]);
        assert_eq!(c.action, [0.2, 1.0, 0.2, -1.0]);
        assert_eq!(c.check.non_finite, 2);
        assert_eq!(c.check.out_of_range, 2);
        let c = action_to_motor_command(&[f32::NAN; 4], &[f32::NAN; 4]);
        assert_eq!(c.motor_command, [0.5; 4]);
    }

    proptest! {
        /// Law: any f32 bit pattern gives commands in [0, 1] and rotor speeds within limits.
        #[test]
        fn any_output_maps_into_limits(bits in proptest::array::uniform4(any::<u32>()),
                                       fb in proptest::array::uniform4(any::<u32>()),
                                       lo in 0.0f64..500.0, span in 1.0f64..3000.0) {
            let raw = bits.map(f32::from_bits);
            let c = action_to_motor_command(&raw, &fb.map(f32::from_bits));
            let m = ActionMap { rotor_speed_min_rad_s: lo, rotor_speed_max_rad_s: lo + span };
            for (u, w) in c.motor_command.iter().zip(m.rotor_speeds(&c.motor_command)) {
                prop_assert!((0.0..=1.0).contains(u));
                prop_assert!(w >= lo && w <= lo + span);
            }
        }

        /// Law: the map is monotone and in-range actions pass unchanged.
        #[test]
        fn monotone(a in -1.0f32..=1.0, b in -1.0f32..=1.0) {
            let ca = action_to_motor_command(&[a; 4], &[0.0; 4]);
            let cb = action_to_motor_command(&[b; 4], &[0.0; 4]);
            prop_assert!(!ca.check.is_fault());
            prop_assert_eq!(ca.action[0], a);
            if a <= b {
                prop_assert!(ca.motor_command[0] <= cb.motor_command[0]);
            }
        }
    }
}
