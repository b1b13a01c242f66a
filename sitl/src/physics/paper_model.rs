//! The paper's model: eqs. (1)-(9) of "A Reinforcement Learning approach to UAV trajectory
//! configuration" (section 2.2), in its own z-up frames, converted to NED/FRD at the boundary
//! (see [`super::frames`]). Euler-angle state [x y z, x' y' z', phi theta psi, phi' theta' psi'].
//!
//! Eqs. (4)-(6): x'' = (s_psi s_phi + c_psi s_theta c_phi) u_f / m,
//!               y'' = (s_psi s_theta c_phi - c_psi s_phi) u_f / m,  z'' = c_theta c_phi u_f / m - g.
//! Eqs. (7)-(9): the Euler-angle accelerations below.
//!
//! Where the paper contradicts itself we implement the physically consistent reading
//! (also listed in `sitl/docs/physics.md`):
//! 1. Eq. (1) gives u_psi = b(w1^2 - w2^2 - w3^2 - w4^2). That is not a yaw moment: three
//!    rotors pushing one way and one the other would also change the thrust balance, and a
//!    hovering vehicle (all w equal) would feel a yaw moment -2 b w^2. The drag torques of an X
//!    quadcopter cancel pairwise along the diagonals: with the paper's roll/pitch patterns the
//!    diagonals are (1, 4) and (2, 3), so u_psi = k_m(+-)(w1^2 - w2^2 - w3^2 + w4^2), the sign
//!    given by the spin of motors 1 and 4 (here computed from the preset's spins).
//! 2. Eq. (1) multiplies u_psi by the thrust factor b, but eq. (9) divides u_psi by J_z alone,
//!    so u_psi must be a moment: the rotor drag-torque coefficient k_m replaces b there.
//! 3. Eq. (7) writes (J_x - J_z)/J_x theta' psi'; Euler's equations give (J_y - J_z)/J_x.
//! 4. Eq. (8) divides by J_x for pitch; the pitch axis' moment is J_y:
//!    theta'' = (J_z - J_x)/J_y phi' psi' + l/J_y u_theta.
//! 5. Eq. (9) drops the coupling (J_x - J_y)/J_z phi' theta' (zero when J_x = J_y, as for both
//!    our presets); we keep it so the three equations have the same form.
//! 6. Motor numbering: eq. (1)'s patterns put motors 1 and 2 on the side whose thrust rolls
//!    positive (left in the z-up body frame) and 1 and 3 on the side that pitches positive
//!    (rear: positive theta tilts the thrust forward, eq. 4). So paper motor 1 = rear left,
//!    2 = front left, 3 = rear right, 4 = front right, i.e. PX4 motors 2, 3, 4, 1.
//! 7. l is the moment arm of each rotor about the roll and pitch axes, which for an X frame
//!    is arm_length / sqrt(2) (here the mean |x|, |y| of the rotor positions).
//!
//! Like the paper, this model has no aerodynamic drag; the motor lag and the ground are the
//! same as the rigid body's (shared code in [`super::Quadcopter`]).

use super::frames::{
    body_rates_to_euler_rates, euler_ned_to_zup, euler_rates_to_body_rates, euler_zup_to_ned,
    flip_yz,
};
use super::integrator::{Stage, rk4};
use super::motor::MotorSchedule;
use super::preset::{GRAVITY_M_S2, Preset};
use super::state::State;
use nalgebra::{UnitQuaternion, Vector3};

/// PX4 motor index (0-based) of paper motors 1..4 (point 6 above).
pub const PAPER_MOTOR_TO_PX4: [usize; 4] = [1, 2, 3, 0];

/// The paper's control effects of eq. (1) (z-up body frame FLU).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperInputs {
    /// Total thrust u_f (N).
    pub u_f: f64,
    /// Roll effect u_phi (N; moment = l u_phi).
    pub u_phi: f64,
    /// Pitch effect u_theta (N; moment = l u_theta).
    pub u_theta: f64,
    /// Yaw moment u_psi (N m).
    pub u_psi: f64,
}

/// Constants of the paper's model, derived from a preset.
#[derive(Debug, Clone, PartialEq)]
pub struct PaperModel {
    mass: f64,
    j: [f64; 3],
    /// Moment arm l (m).
    arm: f64,
    b: f64,
    k_m: f64,
    /// Sign of the z-up yaw moment of paper motors 1..4: -spin (a CCW propeller's reaction is
    /// clockwise from above, i.e. negative about z up).
    yaw_sign: [f64; 4],
}

type PaperVec = [f64; 12];

impl PaperModel {
    pub fn new(preset: &Preset) -> PaperModel {
        let arm = preset
            .rotor_pos_frd_m
            .iter()
            .map(|r| 0.5 * (r[0].abs() + r[1].abs()))
            .sum::<f64>()
            / 4.0;
        PaperModel {
            mass: preset.mass_kg,
            j: preset.inertia_kg_m2,
            arm,
            b: preset.thrust_coef,
            k_m: preset.torque_coef,
            yaw_sign: PAPER_MOTOR_TO_PX4.map(|i| -preset.rotor_spin[i]),
        }
    }

    /// Moment arm l of eqs. (7)-(8) (m).
    pub fn arm_m(&self) -> f64 {
        self.arm
    }

    /// Eq. (1), corrected as documented above, from rotor speeds in PX4 order.
    #[inline]
    pub fn inputs(&self, rotor_speed_px4_rad_s: &[f64; 4]) -> PaperInputs {
        let w2 = PAPER_MOTOR_TO_PX4.map(|i| rotor_speed_px4_rad_s[i] * rotor_speed_px4_rad_s[i]);
        let b = self.b;
        PaperInputs {
            u_f: b * (w2[0] + w2[1] + w2[2] + w2[3]),
            u_phi: b * (w2[0] + w2[1] - w2[2] - w2[3]),
            u_theta: b * (w2[0] - w2[1] + w2[2] - w2[3]),
            u_psi: self.k_m
                * (self.yaw_sign[0] * w2[0]
                    + self.yaw_sign[1] * w2[1]
                    + self.yaw_sign[2] * w2[2]
                    + self.yaw_sign[3] * w2[3]),
        }
    }

    /// Eqs. (4)-(9) (corrected): derivative of the z-up state.
    #[inline]
    fn derivative(&self, x: &PaperVec, u: &PaperInputs) -> PaperVec {
        let (phi, theta, psi) = (x[6], x[7], x[8]);
        let (dphi, dtheta, dpsi) = (x[9], x[10], x[11]);
        let (sphi, cphi) = phi.sin_cos();
        let (sth, cth) = theta.sin_cos();
        let (spsi, cpsi) = psi.sin_cos();
        let a = u.u_f / self.mass;
        let [jx, jy, jz] = self.j;
        [
            x[3],
            x[4],
            x[5],
            (spsi * sphi + cpsi * sth * cphi) * a, // (4)
            (spsi * sth * cphi - cpsi * sphi) * a, // (5)
            (cth * cphi) * a - GRAVITY_M_S2,       // (6)
            dphi,
            dtheta,
            dpsi,
            (jy - jz) / jx * dtheta * dpsi + self.arm / jx * u.u_phi, // (7), fix 3
            (jz - jx) / jy * dphi * dpsi + self.arm / jy * u.u_theta, // (8), fix 4
            (jx - jy) / jz * dphi * dtheta + u.u_psi / jz,            // (9), fix 5
        ]
    }

    /// Converts `state` to the paper's frame, advances it one RK4 step, converts back.
    pub fn advance(&self, state: &mut State, motors: &MotorSchedule, dt_s: f64) {
        let u0 = self.inputs(&motors.start);
        let um = self.inputs(&motors.mid);
        let u1 = self.inputs(&motors.end);
        let (r, p, y) = state.att.euler_angles();
        let rpy = [r, p, y];
        let e = euler_ned_to_zup(rpy);
        let de = euler_ned_to_zup(body_rates_to_euler_rates(rpy, &state.omega_frd_rad_s));
        let pos = flip_yz(&state.pos_ned_m);
        let vel = flip_yz(&state.vel_ned_m_s);
        let x: PaperVec = [
            pos.x, pos.y, pos.z, vel.x, vel.y, vel.z, e[0], e[1], e[2], de[0], de[1], de[2],
        ];
        let z = rk4(&x, dt_s, |stage, x| {
            let u = match stage {
                Stage::Start => &u0,
                Stage::Mid => &um,
                Stage::End => &u1,
            };
            self.derivative(x, u)
        });
        if z.iter().any(|v| !v.is_finite()) {
            return;
        }
        state.pos_ned_m = flip_yz(&Vector3::new(z[0], z[1], z[2]));
        state.vel_ned_m_s = flip_yz(&Vector3::new(z[3], z[4], z[5]));
        let rpy = euler_zup_to_ned([z[6], z[7], z[8]]);
        state.att = UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        state.omega_frd_rad_s =
            euler_rates_to_body_rates(rpy, euler_zup_to_ned([z[9], z[10], z[11]]));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::{BUILTIN_PRESETS, Mixer};

    #[test]
    fn paper_inputs_equal_the_rigid_body_wrench_in_z_up() {
        // u_f = T, l u_phi = tau_x(FLU) = tau_x(FRD), l u_theta = tau_y(FLU) = -tau_y(FRD),
        // u_psi = tau_z(FLU) = -tau_z(FRD).
        for name in BUILTIN_PRESETS {
            let p = Preset::builtin(name).unwrap();
            let pm = PaperModel::new(&p);
            let m = Mixer::new(&p);
            let w = [0.61, 0.47, 0.55, 0.52].map(|f| f * p.rotor_speed_max_rad_s);
            let u = pm.inputs(&w);
            let wr = m.wrench(&w);
            let t = wr.torque_frd_n_m;
            let tol = 1e-9 * wr.thrust_n;
            assert!((u.u_f - wr.thrust_n).abs() < tol, "{name}");
            assert!((pm.arm_m() * u.u_phi - t.x).abs() < tol, "{name}");
            assert!((pm.arm_m() * u.u_theta + t.y).abs() < tol, "{name}");
            assert!((u.u_psi + t.z).abs() < tol, "{name}");
        }
    }

    #[test]
    fn hover_has_no_moments() {
        let p = Preset::builtin("px4_quad").unwrap();
        let pm = PaperModel::new(&p);
        let u = pm.inputs(&[p.hover_rotor_speed_rad_s(); 4]);
        assert!(u.u_phi.abs() < 1e-12 && u.u_theta.abs() < 1e-12 && u.u_psi.abs() < 1e-15);
        assert!((u.u_f - p.mass_kg * GRAVITY_M_S2).abs() < 1e-9);
    }
}
