//! Frame conversions between our frames (world NED, body FRD) and the paper's z-up frames
//! (world x forward / y left / z up, i.e. NWU, and body FLU), and Euler-angle kinematics.
//!
//! With S = diag(1, -1, -1) (a rotation by pi about x, so proper): v_nwu = S v_ned,
//! v_flu = S v_frd, and R_nwu = S R_ned S. Conjugating the ZYX Euler factors by S gives
//! S Rx(phi) S = Rx(phi), S Ry(theta) S = Ry(-theta), S Rz(psi) S = Rz(-psi), so the paper's
//! angles are (phi, -theta, -psi) of ours, and its Euler rates likewise.

use nalgebra::Vector3;

/// NED <-> NWU (and FRD <-> FLU): flips y and z. Its own inverse.
#[inline]
pub fn flip_yz(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// ZYX Euler angles (roll, pitch, yaw) of ours -> the paper's z-up (phi, theta, psi).
#[inline]
pub fn euler_ned_to_zup(rpy: [f64; 3]) -> [f64; 3] {
    [rpy[0], -rpy[1], -rpy[2]]
}

/// The paper's z-up (phi, theta, psi) -> ZYX Euler angles of ours. Same map as its inverse.
#[inline]
pub fn euler_zup_to_ned(a: [f64; 3]) -> [f64; 3] {
    [a[0], -a[1], -a[2]]
}

/// Smallest |cos(pitch)| used by the Euler-rate kinematics, to stay finite at gimbal lock.
const MIN_COS_PITCH: f64 = 1e-9;

/// Body rates (p, q, r) -> ZYX Euler-angle rates, valid in any right-handed pair of frames
/// (Stevens, Lewis, Johnson, "Aircraft Control and Simulation", 3rd ed., eq. 1.4-4).
#[inline]
pub fn body_rates_to_euler_rates(rpy: [f64; 3], w: &Vector3<f64>) -> [f64; 3] {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let cp = if cp.abs() < MIN_COS_PITCH {
        MIN_COS_PITCH.copysign(cp)
    } else {
        cp
    };
    let a = w.y * sr + w.z * cr;
    [w.x + a * sp / cp, w.y * cr - w.z * sr, a / cp]
}

/// ZYX Euler-angle rates -> body rates (p, q, r) (inverse of [`body_rates_to_euler_rates`]).
#[inline]
pub fn euler_rates_to_body_rates(rpy: [f64; 3], d: [f64; 3]) -> Vector3<f64> {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    Vector3::new(
        d[0] - d[2] * sp,
        d[1] * cr + d[2] * sr * cp,
        -d[1] * sr + d[2] * cr * cp,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, UnitQuaternion};
    use proptest::prelude::*;

    fn s() -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
    }

    proptest! {
        #[test]
        fn zup_euler_angles_describe_the_same_rotation(
            r in -3.0f64..3.0, p in -1.5f64..1.5, y in -3.0f64..3.0
        ) {
            let ned = UnitQuaternion::from_euler_angles(r, p, y);
            let z = euler_ned_to_zup([r, p, y]);
            let zup = UnitQuaternion::from_euler_angles(z[0], z[1], z[2]);
            let expect = s() * ned.to_rotation_matrix().matrix() * s();
            prop_assert!((zup.to_rotation_matrix().matrix() - expect).norm() < 1e-12);
            prop_assert_eq!(euler_zup_to_ned(z), [r, p, y]);
        }

        #[test]
        fn euler_rate_kinematics_round_trip(
            r in -3.0f64..3.0, p in -1.4f64..1.4, y in -3.0f64..3.0,
            wx in -5.0f64..5.0, wy in -5.0f64..5.0, wz in -5.0f64..5.0
        ) {
            let w = Vector3::new(wx, wy, wz);
            let d = body_rates_to_euler_rates([r, p, y], &w);
            let back = euler_rates_to_body_rates([r, p, y], d);
            prop_assert!((back - w).norm() < 1e-9 * (1.0 + w.norm()));
        }

        #[test]
        fn euler_rates_match_a_finite_difference_of_the_attitude(
            r in -1.0f64..1.0, p in -1.0f64..1.0, y in -3.0f64..3.0,
            wx in -2.0f64..2.0, wy in -2.0f64..2.0, wz in -2.0f64..2.0
        ) {
            let q = UnitQuaternion::from_euler_angles(r, p, y);
            let w = Vector3::new(wx, wy, wz);
            let h = 1e-6;
            let q2 = q * UnitQuaternion::from_scaled_axis(w * h);
            let (r2, p2, y2) = q2.euler_angles();
            let d = body_rates_to_euler_rates([r, p, y], &w);
            let wrap = |a: f64| (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
            prop_assert!((wrap(r2 - r) / h - d[0]).abs() < 1e-4);
            prop_assert!((wrap(p2 - p) / h - d[1]).abs() < 1e-4);
            prop_assert!((wrap(y2 - y) / h - d[2]).abs() < 1e-4);
        }

        #[test]
        fn flip_is_an_involution_and_preserves_length(x in -9.0f64..9.0, y in -9.0f64..9.0, z in -9.0f64..9.0) {
            let v = Vector3::new(x, y, z);
            prop_assert_eq!(flip_yz(&flip_yz(&v)), v);
            prop_assert!((flip_yz(&v).norm() - v.norm()).abs() < 1e-12);
        }
    }
}
