//! Guidance of the built-in controller: where to fly for each navigation task, as pure
//! functions of the vehicle's position and the task (no state, no clock).
//!
//! Gates are flown "through the centre along the normal": the vehicle first goes to a
//! pre-gate point on the gate's axis, `pre_gate_distance` before the plane, then follows the
//! axis line (position target on the foot point of the line, velocity feed-forward along the
//! normal), which crosses the plane at the centre in the passing direction. A vehicle found
//! off the approach cone (behind the gate, far to the side, or past the plane without a pass)
//! goes back to the pre-gate point.

use mission::Gate;
use nalgebra::Vector3;

use super::controller::{Gains, Setpoint};

/// Half-angle slope of the approach cone: lateral error allowed per metre before the plane.
const CONE_SLOPE: f64 = 0.3;

/// Distance of the pre-gate point before the plane (m): twice the gate's larger side, within
/// [2, 6] m, so that the vehicle is aligned before it reaches the frame.
pub fn pre_gate_distance(g: &Gate) -> f64 {
    (2.0 * g.width_m.max(g.height_m)).clamp(2.0, 6.0)
}

/// The pre-gate point.
pub fn pre_gate_point(g: &Gate) -> Vector3<f64> {
    g.center_ned_m - g.normal() * pre_gate_distance(g)
}

/// Whether `p` is on the approach: before the plane (or just past it) and close enough to the
/// axis for the line follower to bring it through the frame.
pub fn on_approach(g: &Gate, p: &Vector3<f64>) -> bool {
    let n = g.normal();
    let d = p - g.center_ned_m;
    let s = d.dot(&n);
    let lateral = (d - n * s).norm();
    let half = 0.5 * g.width_m.min(g.height_m);
    s < 0.5
        && s > -(pre_gate_distance(g) + 1.0)
        && lateral < 0.5 * half + CONE_SLOPE * (-s).max(0.0)
}

/// Setpoint that flies through gate `g` at `speed_m_s`.
pub fn gate_setpoint(g: &Gate, p: &Vector3<f64>, speed_m_s: f64, gains: &Gains) -> Setpoint {
    let n = g.normal();
    if on_approach(g, p) {
        let s = (p - g.center_ned_m).dot(&n);
        // Foot point on the axis a little ahead, so the along-axis P term adds to the feed-forward
        // instead of braking it.
        let foot = g.center_ned_m + n * s;
        Setpoint {
            xy_m: Some([foot.x, foot.y]),
            z_m: Some(foot.z),
            vel_m_s: n * speed_m_s,
            yaw_rad: g.yaw_rad,
            speed_xy_m_s: speed_m_s,
            speed_up_m_s: gains.z_vel_max_up,
            speed_down_m_s: gains.z_vel_max_dn,
        }
    } else {
        let mut sp = Setpoint::hold(pre_gate_point(g), g.yaw_rad, gains);
        sp.speed_xy_m_s = speed_m_s;
        sp
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pre_gate_point_is_on_the_axis_before_the_plane() {
        let g = Gate::new(Vector3::new(10.0, 0.0, -3.0), 0.0);
        let p = pre_gate_point(&g);
        assert!(p.x < 10.0 && (p.y).abs() < 1e-12 && (p.z + 3.0).abs() < 1e-12);
        assert!(on_approach(&g, &p));
        // Behind the plane, to the side: not on the approach.
        assert!(!on_approach(&g, &Vector3::new(12.0, 0.0, -3.0)));
        assert!(!on_approach(&g, &Vector3::new(8.0, 5.0, -3.0)));
    }
}
