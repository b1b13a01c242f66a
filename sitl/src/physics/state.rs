//! The state of one simulated quadcopter.

use nalgebra::{UnitQuaternion, Vector3};

use super::preset::Preset;

/// Full state of one vehicle. World frame local NED (z down, the open field's ground at z = 0),
/// body frame FRD. `pos_ned_m` is the centre of mass; a landed vehicle rests with it at z = 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Position of the centre of mass, local NED (m).
    pub pos_ned_m: Vector3<f64>,
    /// Velocity, local NED (m/s).
    pub vel_ned_m_s: Vector3<f64>,
    /// Attitude: rotates body FRD vectors into world NED (v_ned = att * v_frd).
    pub att: UnitQuaternion<f64>,
    /// Angular velocity of the body relative to the world, in body FRD (rad/s).
    pub omega_frd_rad_s: Vector3<f64>,
    /// Actual rotor speeds (after the motor lag), PX4 motor order (rad/s).
    pub rotor_speed_rad_s: [f64; 4],
    /// Resting on the ground (held by the ground: no sinking, no bouncing).
    pub on_ground: bool,
    /// Speed (m/s) at the latest touchdown; 0 before any. Lets a caller tell a landing
    /// from a crash.
    pub touchdown_speed_m_s: f64,
    /// Velocity of the air at the vehicle, local NED (m/s): the mean wind plus gusts, set
    /// between steps by a [`super::wind::Wind`] (zero: still air). Drag acts on the velocity
    /// relative to it.
    pub wind_ned_m_s: Vector3<f64>,
}

impl Default for State {
    fn default() -> Self {
        State::landed(Vector3::zeros(), 0.0)
    }
}

impl State {
    /// At rest on the ground at the north/east of `pos_ned_m` (its z is set to 0), heading
    /// `yaw_rad` (0 = north, positive clockwise seen from above), rotors stopped.
    pub fn landed(pos_ned_m: Vector3<f64>, yaw_rad: f64) -> State {
        State {
            pos_ned_m: Vector3::new(pos_ned_m.x, pos_ned_m.y, 0.0),
            vel_ned_m_s: Vector3::zeros(),
            att: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            omega_frd_rad_s: Vector3::zeros(),
            rotor_speed_rad_s: [0.0; 4],
            on_ground: true,
            touchdown_speed_m_s: 0.0,
            wind_ned_m_s: Vector3::zeros(),
        }
    }

    /// Hovering in the air at `pos_ned_m`, level, heading `yaw_rad`, every rotor at the hover
    /// speed of `preset`.
    pub fn hovering(preset: &Preset, pos_ned_m: Vector3<f64>, yaw_rad: f64) -> State {
        let w = preset.hover_rotor_speed_rad_s();
        State {
            pos_ned_m,
            vel_ned_m_s: Vector3::zeros(),
            att: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            omega_frd_rad_s: Vector3::zeros(),
            rotor_speed_rad_s: [w; 4],
            on_ground: false,
            touchdown_speed_m_s: 0.0,
            wind_ned_m_s: Vector3::zeros(),
        }
    }

    /// (roll, pitch, yaw) in radians, aerospace ZYX convention (as MAVLink `ATTITUDE`).
    pub fn euler_rpy_rad(&self) -> (f64, f64, f64) {
        self.att.euler_angles()
    }

    /// Height above the ground plane z = 0 (m, positive up).
    pub fn height_m(&self) -> f64 {
        -self.pos_ned_m.z
    }

    /// Velocity in the body FRD frame (m/s).
    pub fn vel_frd_m_s(&self) -> Vector3<f64> {
        self.att.inverse_transform_vector(&self.vel_ned_m_s)
    }

    /// Velocity relative to the air, in the body FRD frame (m/s): what drag acts on.
    pub fn airspeed_frd_m_s(&self) -> Vector3<f64> {
        self.att
            .inverse_transform_vector(&(self.vel_ned_m_s - self.wind_ned_m_s))
    }

    /// True when every number of the state is finite.
    pub fn is_finite(&self) -> bool {
        // Not short-circuiting: every vehicle's state is checked every step, and all are
        // finite but for a fault ([`super::all_finite`]).
        super::all_finite(self.pos_ned_m.as_slice())
            & super::all_finite(self.vel_ned_m_s.as_slice())
            & super::all_finite(self.att.coords.as_slice())
            & super::all_finite(self.omega_frd_rad_s.as_slice())
            & super::all_finite(&self.rotor_speed_rad_s[..])
    }
}

/// Vehicle states addressed by index: what the batched step ([`super::Quadcopter::step_slots`])
/// steps. A slice of [`State`]s is one; a caller that keeps each state inside a larger record
/// (the training environment's agents) implements it over its records, and the batch steps them
/// in place, without copying them out and back.
pub trait StateSlots {
    /// How many states there are.
    fn slots(&self) -> usize;
    /// State `i` (`i < slots()`; may panic otherwise).
    fn slot(&mut self, i: usize) -> &mut State;
}

impl StateSlots for [State] {
    #[inline(always)]
    fn slots(&self) -> usize {
        self.len()
    }
    #[inline(always)]
    fn slot(&mut self, i: usize) -> &mut State {
        &mut self[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn landed_state_sits_on_the_ground_plane() {
        let s = State::landed(Vector3::new(3.0, -2.0, -7.0), 1.0);
        assert_eq!(s.pos_ned_m, Vector3::new(3.0, -2.0, 0.0));
        assert!(s.on_ground);
        let (r, p, y) = s.euler_rpy_rad();
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y - 1.0).abs() < 1e-12);
    }

    #[test]
    fn body_velocity_of_a_vehicle_facing_east() {
        let mut s = State::landed(Vector3::zeros(), std::f64::consts::FRAC_PI_2);
        s.vel_ned_m_s = Vector3::new(0.0, 2.0, 0.0); // moving east = forward
        let v = s.vel_frd_m_s();
        assert!((v - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-12, "{v}");
    }
}
