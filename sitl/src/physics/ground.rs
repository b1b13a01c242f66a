//! Ground contact with the flat ground plane z = 0 (NED) of the open field. Obstacles and gates
//! are not physics: the mission crate does those collisions.
//!
//! The model is a landed/flying switch rather than a spring-damper, so it cannot sink or
//! bounce at any dt:
//! - Flying: a step that ends below the plane is a touchdown: the vehicle is put on the plane,
//!   its speed at that moment is kept in `touchdown_speed_m_s` (`super::contact::classify`
//!   tells a landing from a crash by it), velocities are zeroed (a perfectly inelastic contact with friction), the
//!   attitude is levelled keeping the heading (it stands on its legs), `on_ground` is set.
//! - Landed: the ground holds the vehicle (no motion) until the rotors' thrust exceeds the
//!   weight; then it flies again from rest.

use nalgebra::{UnitQuaternion, Vector3};

use super::state::State;

/// Puts a vehicle that ended a step below the ground plane onto it (see the module docs).
/// Returns true if this step was a touchdown.
#[inline]
pub fn resolve_contact(state: &mut State) -> bool {
    if state.pos_ned_m.z > 0.0 || !state.pos_ned_m.z.is_finite() {
        state.touchdown_speed_m_s = state.vel_ned_m_s.norm();
        state.pos_ned_m.z = 0.0;
        hold(state);
        true
    } else {
        false
    }
}

/// The ground holds the vehicle: at rest, level, heading kept.
#[inline]
pub fn hold(state: &mut State) {
    state.vel_ned_m_s = Vector3::zeros();
    state.omega_frd_rad_s = Vector3::zeros();
    state.on_ground = true;
    let q = state.att.quaternion();
    // Heading of a ZYX attitude: atan2(2 (w z + x y), 1 - 2 (y^2 + z^2)).
    let yaw = (2.0 * (q.w * q.k + q.i * q.j)).atan2(1.0 - 2.0 * (q.j * q.j + q.k * q.k));
    let level = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
    if level.coords.iter().all(|c| c.is_finite()) {
        state.att = level;
    } else {
        state.att = UnitQuaternion::identity();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_below_the_plane_is_put_on_it_and_levelled() {
        let mut s = State::landed(Vector3::zeros(), 0.5);
        s.on_ground = false;
        s.pos_ned_m.z = 0.03;
        s.vel_ned_m_s = Vector3::new(1.0, 0.0, 2.0);
        s.att = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.5);
        assert!(resolve_contact(&mut s));
        assert_eq!(s.pos_ned_m.z, 0.0);
        assert!((s.touchdown_speed_m_s - 5f64.sqrt()).abs() < 1e-12);
        assert!(s.on_ground && s.vel_ned_m_s.norm() == 0.0);
        let (r, p, y) = s.euler_rpy_rad();
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12);
        assert!((y - 0.5).abs() < 1e-9, "{y}");
    }

    #[test]
    fn a_state_above_the_plane_is_untouched() {
        let mut s = State::landed(Vector3::zeros(), 0.0);
        s.on_ground = false;
        s.pos_ned_m.z = -1.0;
        s.vel_ned_m_s.z = 3.0;
        let before = s;
        assert!(!resolve_contact(&mut s));
        assert_eq!(s, before);
    }
}
