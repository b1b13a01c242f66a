//! The full rigid-body model (the default): quaternion attitude, Newton-Euler equations
//!   p' = v,  v' = g e_z + R (F_thrust + F_drag) / m,  q' = 1/2 q (x) (0, w),
//!   w' = J^-1 (tau - w x J w)
//! (e.g. Mahony, Kumar, Corke, "Multirotor Aerial Vehicles", IEEE RAM 2012, eqs. 1-3), with
//! per-rotor thrust k_f w^2 and drag torque k_m w^2 through the [`Mixer`], linear drag
//! F_drag = -D v_body, and gravity. World NED, body FRD, R = R(q) body -> world.

use super::integrator::{Stage, rk4};
use super::mixer::{Mixer, Wrench};
use super::motor::MotorSchedule;
use super::preset::{GRAVITY_M_S2, Preset};
use super::state::State;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Constants of the rigid-body model, derived once from a preset.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidBody {
    inv_mass: f64,
    inertia: [f64; 3],
    inv_inertia: [f64; 3],
    drag: [f64; 3],
}

/// x = [p (3), v (3), q (w, x, y, z), omega (3)]
pub(crate) type RbVec = [f64; 13];

impl RigidBody {
    pub fn new(preset: &Preset) -> RigidBody {
        let j = preset.inertia_kg_m2;
        RigidBody {
            inv_mass: 1.0 / preset.mass_kg,
            inertia: j,
            inv_inertia: [1.0 / j[0], 1.0 / j[1], 1.0 / j[2]],
            drag: preset.linear_drag,
        }
    }

    /// Time derivative of the state vector under the given wrench.
    #[inline(always)]
    pub(crate) fn derivative(&self, x: &RbVec, wr: &Wrench, wind_ned_m_s: &[f64; 3]) -> RbVec {
        let (vx, vy, vz) = (x[3], x[4], x[5]);
        // Drag acts on the velocity relative to the air (the wind is held over the step).
        let (ux, uy, uz) = (
            vx - wind_ned_m_s[0],
            vy - wind_ned_m_s[1],
            vz - wind_ned_m_s[2],
        );
        let (qw, qx, qy, qz) = (x[6], x[7], x[8], x[9]);
        let (wx, wy, wz) = (x[10], x[11], x[12]);
        // Rotation matrix body -> world of the (near-unit) quaternion.
        let r00 = 1.0 - 2.0 * (qy * qy + qz * qz);
        let r01 = 2.0 * (qx * qy - qw * qz);
        let r02 = 2.0 * (qx * qz + qw * qy);
        let r10 = 2.0 * (qx * qy + qw * qz);
        let r11 = 1.0 - 2.0 * (qx * qx + qz * qz);
        let r12 = 2.0 * (qy * qz - qw * qx);
        let r20 = 2.0 * (qx * qz - qw * qy);
        let r21 = 2.0 * (qy * qz + qw * qx);
        let r22 = 1.0 - 2.0 * (qx * qx + qy * qy);
        // Body air-relative velocity v_b = R^T (v - v_wind) and body force.
        let vbx = r00 * ux + r10 * uy + r20 * uz;
        let vby = r01 * ux + r11 * uy + r21 * uz;
        let vbz = r02 * ux + r12 * uy + r22 * uz;
        let fbx = -self.drag[0] * vbx;
        let fby = -self.drag[1] * vby;
        let fbz = -wr.thrust_n - self.drag[2] * vbz;
        let m = self.inv_mass;
        let ax = m * (r00 * fbx + r01 * fby + r02 * fbz);
        let ay = m * (r10 * fbx + r11 * fby + r12 * fbz);
        let az = m * (r20 * fbx + r21 * fby + r22 * fbz) + GRAVITY_M_S2;
        // q' = 1/2 q (x) (0, w)
        let dqw = -0.5 * (qx * wx + qy * wy + qz * wz);
        let dqx = 0.5 * (qw * wx + qy * wz - qz * wy);
        let dqy = 0.5 * (qw * wy - qx * wz + qz * wx);
        let dqz = 0.5 * (qw * wz + qx * wy - qy * wx);
        // Euler's equations with a diagonal inertia: J w' = tau - w x J w.
        let [jx, jy, jz] = self.inertia;
        let t = &wr.torque_frd_n_m;
        let dwx = self.inv_inertia[0] * (t.x - (wy * jz * wz - wz * jy * wy));
        let dwy = self.inv_inertia[1] * (t.y - (wz * jx * wx - wx * jz * wz));
        let dwz = self.inv_inertia[2] * (t.z - (wx * jy * wy - wy * jx * wx));
        [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz]
    }

    /// Advances position, velocity, attitude and body rates by one RK4 step with the rotor
    /// speeds of `motors` (rotor speeds themselves are advanced by the caller).
    #[inline]
    pub fn advance(&self, mixer: &Mixer, state: &mut State, motors: &MotorSchedule, dt_s: f64) {
        let w0 = mixer.wrench(&motors.start);
        let wm = mixer.wrench(&motors.mid);
        let w1 = mixer.wrench(&motors.end);
        let q = state.att.quaternion();
        let wind = [
            state.wind_ned_m_s.x,
            state.wind_ned_m_s.y,
            state.wind_ned_m_s.z,
        ];
        let x: RbVec = [
            state.pos_ned_m.x,
            state.pos_ned_m.y,
            state.pos_ned_m.z,
            state.vel_ned_m_s.x,
            state.vel_ned_m_s.y,
            state.vel_ned_m_s.z,
            q.w,
            q.i,
            q.j,
            q.k,
            state.omega_frd_rad_s.x,
            state.omega_frd_rad_s.y,
            state.omega_frd_rad_s.z,
        ];
        let y = rk4(&x, dt_s, |stage, x| {
            let wr = match stage {
                Stage::Start => &w0,
                Stage::Mid => &wm,
                Stage::End => &w1,
            };
            self.derivative(x, wr, &wind)
        });
        state.pos_ned_m = Vector3::new(y[0], y[1], y[2]);
        state.vel_ned_m_s = Vector3::new(y[3], y[4], y[5]);
        state.att = normalize(y[6], y[7], y[8], y[9], state.att);
        state.omega_frd_rad_s = Vector3::new(y[10], y[11], y[12]);
    }
}

/// Renormalises the integrated quaternion (RK4 does not preserve the unit norm); keeps the
/// previous attitude if the result is degenerate or not finite.
#[inline]
fn normalize(w: f64, x: f64, y: f64, z: f64, fallback: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let n2 = w * w + x * x + y * y + z * z;
    if n2.is_finite() && n2 > 1e-12 {
        let inv = 1.0 / n2.sqrt();
        UnitQuaternion::new_unchecked(Quaternion::new(w * inv, x * inv, y * inv, z * inv))
    } else {
        fallback
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torque_free_spin_about_a_principal_axis_is_steady() {
        let p = Preset::builtin("px4_quad").unwrap();
        let rb = RigidBody::new(&p);
        let x: RbVec = [
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0,
        ];
        let wr = Wrench {
            thrust_n: 0.0,
            torque_frd_n_m: Vector3::zeros(),
        };
        let d = rb.derivative(&x, &wr, &[0.0; 3]);
        assert!(d[10].abs() < 1e-15 && d[11].abs() < 1e-15 && d[12].abs() < 1e-15);
        // quaternion rate about z: dq = 1/2 (0, 0, 0, 2)
        assert!((d[9] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn gyroscopic_coupling_follows_eulers_equations() {
        // J = diag(1, 2, 3): with w = (1, 1, 0), w x J w = (0, 0, 2 - 1) -> dwz = -1/3.
        let mut p = Preset::builtin("px4_quad").unwrap();
        p.inertia_kg_m2 = [1.0, 2.0, 3.0];
        let rb = RigidBody::new(&p);
        let x: RbVec = [
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0,
        ];
        let wr = Wrench {
            thrust_n: 0.0,
            torque_frd_n_m: Vector3::zeros(),
        };
        let d = rb.derivative(&x, &wr, &[0.0; 3]);
        assert!((d[12] + 1.0 / 3.0).abs() < 1e-15, "{}", d[12]);
    }

    #[test]
    fn drag_opposes_velocity() {
        let p = Preset::builtin("px4_quad").unwrap();
        let rb = RigidBody::new(&p);
        let x: RbVec = [
            0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let wr = Wrench {
            thrust_n: 0.0,
            torque_frd_n_m: Vector3::zeros(),
        };
        let d = rb.derivative(&x, &wr, &[0.0; 3]);
        assert!((d[3] + 3.0 * p.linear_drag[0] / p.mass_kg).abs() < 1e-12);
        assert!((d[5] - GRAVITY_M_S2).abs() < 1e-12);
    }

    #[test]
    fn drag_acts_on_the_velocity_relative_to_the_air() {
        // At rest in a 3 m/s wind towards +x: pushed along +x as hard as moving at -3 m/s in
        // still air; moving with the wind: no drag.
        let p = Preset::builtin("px4_quad").unwrap();
        let rb = RigidBody::new(&p);
        let wr = Wrench {
            thrust_n: 0.0,
            torque_frd_n_m: Vector3::zeros(),
        };
        let rest: RbVec = [
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let d = rb.derivative(&rest, &wr, &[3.0, 0.0, 0.0]);
        assert!(
            (d[3] - 3.0 * p.linear_drag[0] / p.mass_kg).abs() < 1e-12,
            "{}",
            d[3]
        );
        let mut with = rest;
        with[3] = 3.0;
        let d = rb.derivative(&with, &wr, &[3.0, 0.0, 0.0]);
        assert!(d[3].abs() < 1e-15);
    }
}
