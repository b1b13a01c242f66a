//! The X-configuration mixer, derived from r x F for each rotor rather than written as a sign
//! table, so that any preset geometry gets the right signs.
//!
//! Rotor i at r_i (body FRD) pushes F_i = (0, 0, -k_f w_i^2) (thrust points up, -z in FRD), so
//! its moment is r_i x F_i = (-y_i, x_i, 0) * k_f w_i^2, and its propeller's drag puts
//! (0, 0, s_i k_m w_i^2) on the body (s_i = +1 for a CCW propeller, see `preset`).
//! Summed: [T, tau_x, tau_y, tau_z] = A w^2 with the allocation matrix
//!   A = [[k_f ...], [-y_i k_f ...], [x_i k_f ...], [s_i k_m ...]].
//! For PX4's quad X this gives the familiar rules (checked by the tests below): roll right
//! (+tau_x) speeds up the left rotors 2 and 3, pitch nose up (+tau_y) the front rotors 1 and 3,
//! yaw right (+tau_z) the CCW rotors 1 and 2.

use nalgebra::{Matrix4, Vector3, Vector4};

use super::lanes::Real;
use super::preset::Preset;

/// Total thrust (N, along -z body) and moment about the centre of mass (N m, body FRD).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wrench {
    pub thrust_n: f64,
    pub torque_frd_n_m: Vector3<f64>,
}

/// Allocation between rotor speeds squared and the body wrench.
#[derive(Debug, Clone, PartialEq)]
pub struct Mixer {
    /// Row-wise allocation: thrust, tau_x, tau_y, tau_z coefficients per rotor.
    thrust: [f64; 4],
    tau_x: [f64; 4],
    tau_y: [f64; 4],
    tau_z: [f64; 4],
    allocation: Matrix4<f64>,
    inverse: Matrix4<f64>,
}

impl Mixer {
    pub fn new(preset: &Preset) -> Mixer {
        let kf = preset.thrust_coef;
        let km = preset.torque_coef;
        let mut thrust = [0.0; 4];
        let mut tau_x = [0.0; 4];
        let mut tau_y = [0.0; 4];
        let mut tau_z = [0.0; 4];
        for i in 0..4 {
            let r = Vector3::from(preset.rotor_pos_frd_m[i]);
            let f = Vector3::new(0.0, 0.0, -kf); // per unit w^2
            let m = r.cross(&f);
            thrust[i] = kf;
            tau_x[i] = m.x;
            tau_y[i] = m.y;
            tau_z[i] = m.z + preset.rotor_spin[i] * km;
        }
        let allocation = Matrix4::from_rows(&[
            Vector4::from(thrust).transpose(),
            Vector4::from(tau_x).transpose(),
            Vector4::from(tau_y).transpose(),
            Vector4::from(tau_z).transpose(),
        ]);
        // A validated preset (two rotors each way, one in each quadrant) is invertible; the
        // zero fallback only keeps this total for a hand-built `Preset`.
        let inverse = allocation.try_inverse().unwrap_or_else(Matrix4::zeros);
        Mixer {
            thrust,
            tau_x,
            tau_y,
            tau_z,
            allocation,
            inverse,
        }
    }

    /// Wrench produced by the given rotor speeds (rad/s).
    #[inline]
    pub fn wrench(&self, rotor_speed_rad_s: &[f64; 4]) -> Wrench {
        let [t, x, y, z] = self.wrench_of(rotor_speed_rad_s);
        Wrench {
            thrust_n: t,
            torque_frd_n_m: Vector3::new(x, y, z),
        }
    }

    /// [`Self::wrench`] as [thrust, tau_x, tau_y, tau_z], over `f64` or several vehicles'
    /// [`Lanes`](super::lanes::Lanes) (the same sums in the same order).
    #[inline(always)]
    pub(crate) fn wrench_of<T: Real>(&self, rotor_speed_rad_s: &[T; 4]) -> [T; 4] {
        let mut t = T::splat(0.0);
        let mut x = T::splat(0.0);
        let mut y = T::splat(0.0);
        let mut z = T::splat(0.0);
        for (i, &w) in rotor_speed_rad_s.iter().enumerate() {
            let w2 = w * w;
            t = t + T::splat(self.thrust[i]) * w2;
            x = x + T::splat(self.tau_x[i]) * w2;
            y = y + T::splat(self.tau_y[i]) * w2;
            z = z + T::splat(self.tau_z[i]) * w2;
        }
        [t, x, y, z]
    }

    /// The 4x4 allocation matrix A: [T, tau_x, tau_y, tau_z] = A w^2.
    pub fn allocation(&self) -> &Matrix4<f64> {
        &self.allocation
    }

    /// Rotor speeds squared that produce `thrust_n` and `torque_frd_n_m` (A^-1), unclamped:
    /// entries may be negative or above w_max^2 when the wrench is not reachable.
    pub fn rotor_speed_sq_for(&self, thrust_n: f64, torque_frd_n_m: &Vector3<f64>) -> [f64; 4] {
        let v = self.inverse
            * Vector4::new(
                thrust_n,
                torque_frd_n_m.x,
                torque_frd_n_m.y,
                torque_frd_n_m.z,
            );
        [v[0], v[1], v[2], v[3]]
    }

    /// Rotor speeds (rad/s) for a wrench, each clamped to [w_min, w_max] of `preset`.
    pub fn rotor_speeds_for(
        &self,
        thrust_n: f64,
        torque_frd_n_m: &Vector3<f64>,
        preset: &Preset,
    ) -> [f64; 4] {
        let sq = self.rotor_speed_sq_for(thrust_n, torque_frd_n_m);
        sq.map(|s| {
            let w = if s.is_finite() {
                s.max(0.0).sqrt()
            } else {
                0.0
            };
            w.clamp(preset.rotor_speed_min_rad_s, preset.rotor_speed_max_rad_s)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::BUILTIN_PRESETS;

    /// Rotors whose speed must rise (+1) or fall (-1) to produce a pure moment on `axis`.
    fn pattern(m: &Mixer, axis: usize) -> [i32; 4] {
        let mut tau = Vector3::zeros();
        tau[axis] = 1e-3;
        let base = m.rotor_speed_sq_for(1.0, &Vector3::zeros());
        let d = m.rotor_speed_sq_for(1.0, &tau);
        [0, 1, 2, 3].map(|i| (d[i] - base[i]).signum() as i32)
    }

    #[test]
    fn roll_right_speeds_up_the_left_rotors_2_and_3() {
        for name in BUILTIN_PRESETS {
            let m = Mixer::new(&Preset::builtin(name).unwrap());
            assert_eq!(pattern(&m, 0), [-1, 1, 1, -1], "{name}");
        }
    }

    #[test]
    fn pitch_nose_up_speeds_up_the_front_rotors_1_and_3() {
        for name in BUILTIN_PRESETS {
            let m = Mixer::new(&Preset::builtin(name).unwrap());
            assert_eq!(pattern(&m, 1), [1, -1, 1, -1], "{name}");
        }
    }

    #[test]
    fn yaw_right_speeds_up_the_ccw_rotors_1_and_2() {
        for name in BUILTIN_PRESETS {
            let m = Mixer::new(&Preset::builtin(name).unwrap());
            assert_eq!(pattern(&m, 2), [1, 1, -1, -1], "{name}");
        }
    }

    #[test]
    fn single_rotor_moments_point_the_right_way() {
        // Motor 1 (front right, CCW) alone: rolls left (-x), pitches nose up (+y), yaws right (+z).
        let p = Preset::builtin("px4_quad").unwrap();
        let m = Mixer::new(&p);
        let w = m.wrench(&[800.0, 0.0, 0.0, 0.0]);
        let t = w.torque_frd_n_m;
        assert!(t.x < 0.0 && t.y > 0.0 && t.z > 0.0, "{t}");
        assert!((w.thrust_n - p.thrust_coef * 640_000.0).abs() < 1e-9);
    }

    #[test]
    fn equal_speeds_give_pure_thrust() {
        let p = Preset::builtin("crazyflie").unwrap();
        let m = Mixer::new(&p);
        let w = m.wrench(&[1500.0; 4]);
        assert!(w.torque_frd_n_m.norm() < 1e-15);
        assert!((w.thrust_n - 4.0 * p.thrust_coef * 1500.0 * 1500.0).abs() < 1e-12);
    }

    #[test]
    fn inverse_allocation_round_trips() {
        let p = Preset::builtin("px4_quad").unwrap();
        let m = Mixer::new(&p);
        let tau = Vector3::new(0.3, -0.2, 0.05);
        let w = m.rotor_speeds_for(20.0, &tau, &p);
        let back = m.wrench(&w);
        assert!((back.thrust_n - 20.0).abs() < 1e-9);
        assert!((back.torque_frd_n_m - tau).norm() < 1e-9);
    }
}
