//! The full rigid-body model (the default): quaternion attitude, Newton-Euler equations
//!   p' = v,  v' = g e_z + R (F_thrust + F_drag) / m,  q' = 1/2 q (x) (0, w),
//!   w' = J^-1 (tau - w x J w)
//! (e.g. Mahony, Kumar, Corke, "Multirotor Aerial Vehicles", IEEE RAM 2012, eqs. 1-3), with
//! per-rotor thrust k_f w^2 and drag torque k_m w^2 through the [`Mixer`], linear drag
//! F_drag = -D v_body, and gravity. World NED, body FRD, R = R(q) body -> world.

use super::integrator::{Derivative, Stage, rk4_of};
use super::lanes::{LANES, Lanes, Real};
use super::mixer::Mixer;
#[cfg(test)]
use super::mixer::Wrench;
use super::motor::MotorSchedule;
use super::preset::{GRAVITY_M_S2, Preset};
use super::state::{State, StateSlots};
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

    /// Time derivative of the state vector under the given wrench (the tests' entry point).
    #[cfg(test)]
    pub(crate) fn derivative(&self, x: &RbVec, wr: &Wrench, wind_ned_m_s: &[f64; 3]) -> RbVec {
        let t = &wr.torque_frd_n_m;
        self.derivative_of(x, &[wr.thrust_n, t.x, t.y, t.z], wind_ned_m_s)
    }

    /// [`Self::derivative`] over `f64` or several vehicles' [`Lanes`] (one source for both:
    /// the same operations in the same order), with the wrench as [thrust, tau_x, tau_y, tau_z]
    /// ([`Mixer::wrench_of`]).
    #[inline(always)]
    pub(crate) fn derivative_of<T: Real>(
        &self,
        x: &[T; 13],
        wrench: &[T; 4],
        wind_ned_m_s: &[T; 3],
    ) -> [T; 13] {
        let c = T::splat;
        let (one, two, half) = (c(1.0), c(2.0), c(0.5));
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
        let r00 = one - two * (qy * qy + qz * qz);
        let r01 = two * (qx * qy - qw * qz);
        let r02 = two * (qx * qz + qw * qy);
        let r10 = two * (qx * qy + qw * qz);
        let r11 = one - two * (qx * qx + qz * qz);
        let r12 = two * (qy * qz - qw * qx);
        let r20 = two * (qx * qz - qw * qy);
        let r21 = two * (qy * qz + qw * qx);
        let r22 = one - two * (qx * qx + qy * qy);
        // Body air-relative velocity v_b = R^T (v - v_wind) and body force.
        let vbx = r00 * ux + r10 * uy + r20 * uz;
        let vby = r01 * ux + r11 * uy + r21 * uz;
        let vbz = r02 * ux + r12 * uy + r22 * uz;
        let fbx = c(-self.drag[0]) * vbx;
        let fby = c(-self.drag[1]) * vby;
        let fbz = -wrench[0] - c(self.drag[2]) * vbz;
        let m = c(self.inv_mass);
        let ax = m * (r00 * fbx + r01 * fby + r02 * fbz);
        let ay = m * (r10 * fbx + r11 * fby + r12 * fbz);
        let az = m * (r20 * fbx + r21 * fby + r22 * fbz) + c(GRAVITY_M_S2);
        // q' = 1/2 q (x) (0, w)
        let dqw = c(-0.5) * (qx * wx + qy * wy + qz * wz);
        let dqx = half * (qw * wx + qy * wz - qz * wy);
        let dqy = half * (qw * wy - qx * wz + qz * wx);
        let dqz = half * (qw * wz + qx * wy - qy * wx);
        // Euler's equations with a diagonal inertia: J w' = tau - w x J w.
        let [jx, jy, jz] = self.inertia.map(c);
        let [tx, ty, tz] = [wrench[1], wrench[2], wrench[3]];
        let dwx = c(self.inv_inertia[0]) * (tx - (wy * jz * wz - wz * jy * wy));
        let dwy = c(self.inv_inertia[1]) * (ty - (wz * jx * wx - wx * jz * wz));
        let dwz = c(self.inv_inertia[2]) * (tz - (wx * jy * wy - wy * jx * wx));
        [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz]
    }

    /// Advances position, velocity, attitude and body rates by one RK4 step with the rotor
    /// speeds of `motors` (rotor speeds themselves are advanced by the caller).
    #[inline]
    pub fn advance(&self, mixer: &Mixer, state: &mut State, motors: &MotorSchedule, dt_s: f64) {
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
        let y = self.integrate(
            mixer,
            &x,
            &wind,
            [&motors.start, &motors.mid, &motors.end],
            dt_s,
        );
        state.pos_ned_m = Vector3::new(y[0], y[1], y[2]);
        state.vel_ned_m_s = Vector3::new(y[3], y[4], y[5]);
        state.att = normalize(y[6], y[7], y[8], y[9], state.att);
        state.omega_frd_rad_s = Vector3::new(y[10], y[11], y[12]);
    }

    /// The RK4 step of [`Self::advance`] on the state vector, over `f64` or [`Lanes`]: the
    /// wrench at the rotor speeds of the step's start, middle and end, the wind held.
    #[inline(always)]
    pub(crate) fn integrate<T: Real>(
        &self,
        mixer: &Mixer,
        x: &[T; 13],
        wind_ned_m_s: &[T; 3],
        rotor_speeds_rad_s: [&[T; 4]; 3],
        dt_s: f64,
    ) -> [T; 13] {
        let [start, mid, end] = rotor_speeds_rad_s;
        let mut f = Rhs {
            body: self,
            wrench: [
                mixer.wrench_of(start),
                mixer.wrench_of(mid),
                mixer.wrench_of(end),
            ],
            wind_ned_m_s,
        };
        rk4_of(x, dt_s, &mut f)
    }
}

/// The rigid body's right-hand side over one step: the wrench at the start, middle and end.
struct Rhs<'a, T> {
    body: &'a RigidBody,
    wrench: [[T; 4]; 3],
    wind_ned_m_s: &'a [T; 3],
}

impl<T: Real> Derivative<T, 13> for Rhs<'_, T> {
    #[inline(always)]
    fn at(&mut self, stage: Stage, x: &[T; 13]) -> [T; 13] {
        let wr = match stage {
            Stage::Start => &self.wrench[0],
            Stage::Mid => &self.wrench[1],
            Stage::End => &self.wrench[2],
        };
        self.body.derivative_of(x, wr, self.wind_ned_m_s)
    }
}

/// Several vehicles' RK4 step side by side ([`RigidBody::advance_lanes`]).
impl RigidBody {
    /// [`Self::advance`] for up to [`LANES`] vehicles at once: `states[group[l]]` with the rotor
    /// speeds `motors[l]` for l < `len` (1 to [`LANES`]; unused lanes repeat the last vehicle and
    /// are dropped). Each vehicle gets the bits [`Self::advance`] gives it (the same source over
    /// [`Lanes`]; a test holds it). Indices out of range and an empty group do nothing.
    #[inline(always)]
    pub(crate) fn advance_lanes<S: StateSlots + ?Sized>(
        &self,
        mixer: &Mixer,
        states: &mut S,
        group: &[usize; LANES],
        motors: &[MotorSchedule; LANES],
        len: usize,
        dt_s: f64,
    ) {
        let len = len.min(LANES);
        if len == 0 || group[..len].iter().any(|&i| i >= states.slots()) {
            return;
        }
        let zero = Lanes::splat(0.0);
        let mut x = [zero; 13];
        let mut wind = [zero; 3];
        let mut rotors = [[zero; 4]; 3];
        for l in 0..LANES {
            let k = l.min(len - 1);
            let s = &*states.slot(group[k]);
            let q = s.att.quaternion();
            let v = [
                s.pos_ned_m.x,
                s.pos_ned_m.y,
                s.pos_ned_m.z,
                s.vel_ned_m_s.x,
                s.vel_ned_m_s.y,
                s.vel_ned_m_s.z,
                q.w,
                q.i,
                q.j,
                q.k,
                s.omega_frd_rad_s.x,
                s.omega_frd_rad_s.y,
                s.omega_frd_rad_s.z,
            ];
            for (xi, vi) in x.iter_mut().zip(v) {
                xi.0[l] = vi;
            }
            for (d, w) in wind.iter_mut().zip(s.wind_ned_m_s.iter()) {
                d.0[l] = *w;
            }
            let m = &motors[k];
            for (r, src) in rotors.iter_mut().zip([&m.start, &m.mid, &m.end]) {
                for (d, w) in r.iter_mut().zip(src) {
                    d.0[l] = *w;
                }
            }
        }
        let y = self.integrate(mixer, &x, &wind, [&rotors[0], &rotors[1], &rotors[2]], dt_s);
        // normalize(), lane by lane: the same products, the fallback chosen per vehicle.
        let n2 = y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9];
        let inv = Lanes::splat(1.0) / n2.map(f64::sqrt);
        let (qw, qx, qy, qz) = (y[6] * inv, y[7] * inv, y[8] * inv, y[9] * inv);
        for (l, &slot) in group[..len].iter().enumerate() {
            let s = states.slot(slot);
            s.pos_ned_m = Vector3::new(y[0].0[l], y[1].0[l], y[2].0[l]);
            s.vel_ned_m_s = Vector3::new(y[3].0[l], y[4].0[l], y[5].0[l]);
            if unit_norm_ok(n2.0[l]) {
                s.att = UnitQuaternion::new_unchecked(Quaternion::new(
                    qw.0[l], qx.0[l], qy.0[l], qz.0[l],
                ));
            }
            s.omega_frd_rad_s = Vector3::new(y[10].0[l], y[11].0[l], y[12].0[l]);
        }
    }
}

/// Whether a quaternion of squared norm `n2` can be renormalised (else the attitude is kept).
#[inline(always)]
fn unit_norm_ok(n2: f64) -> bool {
    n2.is_finite() && n2 > 1e-12
}

/// Renormalises the integrated quaternion (RK4 does not preserve the unit norm); keeps the
/// previous attitude if the result is degenerate or not finite.
#[inline]
fn normalize(w: f64, x: f64, y: f64, z: f64, fallback: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let n2 = w * w + x * x + y * y + z * z;
    if unit_norm_ok(n2) {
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
