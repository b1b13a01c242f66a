//! Checkpoints: rectangular gates, and the rule for passing one.
//!
//! Paper section 2.1, assumption 4: "Each checkpoint consists of a rectangular area through
//! which an UAV has to pass", placed "at different heights and with different orientations";
//! assumption 2: the vehicle's position is its centre of mass. So a pass is decided on the
//! centre-of-mass segment travelled in one step.
//!
//! Gate frame (FRD-like, like a vehicle body frame): the gate is rotated from the local NED
//! axes by yaw about down, then pitch about the new right axis (aerospace Z-Y order, roll 0).
//! Its x axis is the *normal*, the direction a vehicle must travel to pass; its y axis is
//! *right* (the width direction, always horizontal); its z axis is *down* in the gate's plane
//! (the height direction). Yaw 0 means passing northwards; yaw pi/2 passing eastwards. A
//! positive pitch tilts the normal upwards (like an aircraft's nose).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A rectangular checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gate {
    /// Centre of the rectangle, local NED, m.
    pub center_ned_m: Vector3<f64>,
    /// Heading of the passing direction, rad, clockwise from north (NED yaw).
    pub yaw_rad: f64,
    /// Tilt of the passing direction above the horizontal, rad.
    pub pitch_rad: f64,
    /// Extent along the gate's right axis, m.
    pub width_m: f64,
    /// Extent along the gate's in-plane down axis, m.
    pub height_m: f64,
}

/// What one step's segment did with respect to a gate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Crossing {
    /// Crossed the plane inside the rectangle in the passing direction: a pass.
    Passed,
    /// Crossed the plane inside the rectangle against the passing direction.
    WrongWay,
    /// Crossed the plane (either direction) outside the rectangle.
    OutsideFrame,
}

/// Default gate width for waypoints that carry none, m. About 3.5 m: "wide enough" (paper 2.1,
/// assumption 4) for a 2 kg quadcopter of ~0.5 m span with position errors of a metre.
pub const DEFAULT_GATE_WIDTH_M: f64 = 3.5;
/// Default gate height for waypoints that carry none, m.
pub const DEFAULT_GATE_HEIGHT_M: f64 = 3.0;

impl Gate {
    /// A vertical gate (pitch 0) of the default size.
    pub fn new(center_ned_m: Vector3<f64>, yaw_rad: f64) -> Self {
        Self {
            center_ned_m,
            yaw_rad,
            pitch_rad: 0.0,
            width_m: DEFAULT_GATE_WIDTH_M,
            height_m: DEFAULT_GATE_HEIGHT_M,
        }
    }

    /// Unit vector of the passing direction (the gate frame's x axis), NED.
    pub fn normal(&self) -> Vector3<f64> {
        let (sy, cy) = self.yaw_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        Vector3::new(cp * cy, cp * sy, -sp)
    }

    /// Unit vector of the width direction (the gate frame's y axis), NED; horizontal.
    pub fn right(&self) -> Vector3<f64> {
        let (sy, cy) = self.yaw_rad.sin_cos();
        Vector3::new(-sy, cy, 0.0)
    }

    /// Unit vector of the height direction in the gate's plane (the gate frame's z axis), NED.
    pub fn down(&self) -> Vector3<f64> {
        let (sy, cy) = self.yaw_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        Vector3::new(sp * cy, sp * sy, cp)
    }

    /// The four corners, NED: top-left, top-right, bottom-right, bottom-left (seen from
    /// behind, looking in the passing direction).
    pub fn corners(&self) -> [Vector3<f64>; 4] {
        let r = self.right() * (self.width_m / 2.0);
        let d = self.down() * (self.height_m / 2.0);
        let c = self.center_ned_m;
        [c - r - d, c + r - d, c + r + d, c - r + d]
    }

    /// Signed distance of `p` from the gate's plane, m: negative before the gate (on the side
    /// a passing vehicle comes from), positive after it.
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal().dot(&(p - self.center_ned_m))
    }

    /// Classify the straight segment `p0 -> p1` (one step of the centre of mass).
    ///
    /// Rules, chosen so that a continuous trajectory cut into steps passes a gate exactly once
    /// however the steps fall:
    /// - the plane is crossed when the start is strictly on one side and the end is on the
    ///   other side or exactly on the plane (a step that starts on the plane does not cross
    ///   it again; it was counted by the step that ended there);
    /// - the rectangle is closed: a crossing point on the edge or a corner is inside
    ///   (grazing a corner of the opening counts);
    /// - non-finite positions never cross.
    ///
    /// Returns `None` when the segment does not cross the plane.
    pub fn crossing(&self, p0: &Vector3<f64>, p1: &Vector3<f64>) -> Option<Crossing> {
        let d0 = self.signed_distance(p0);
        let d1 = self.signed_distance(p1);
        if !(d0.is_finite() && d1.is_finite()) {
            return None;
        }
        let forward = d0 < 0.0 && d1 >= 0.0;
        let backward = d0 > 0.0 && d1 <= 0.0;
        if !forward && !backward {
            return None;
        }
        // d0 != d1 here, so the division is well defined; t in (0, 1].
        let t = d0 / (d0 - d1);
        let q = p0 + (p1 - p0) * t - self.center_ned_m;
        let u = self.right().dot(&q);
        let v = self.down().dot(&q);
        // A relative tolerance of a few ulps keeps points computed on the edge inside.
        let tol = 1e-9 * (1.0 + self.width_m.max(self.height_m));
        let inside = u.abs() <= self.width_m / 2.0 + tol && v.abs() <= self.height_m / 2.0 + tol;
        Some(match (inside, forward) {
            (true, true) => Crossing::Passed,
            (true, false) => Crossing::WrongWay,
            (false, _) => Crossing::OutsideFrame,
        })
    }

    /// True if the segment `p0 -> p1` passes the gate: crosses its plane inside the
    /// rectangle, in the passing direction. See [`Gate::crossing`] for the edge cases.
    pub fn crossed(&self, p0: &Vector3<f64>, p1: &Vector3<f64>) -> bool {
        self.crossing(p0, p1) == Some(Crossing::Passed)
    }

    /// True if every field is finite and the size is positive.
    pub fn is_valid(&self) -> bool {
        self.center_ned_m.iter().all(|v| v.is_finite())
            && self.yaw_rad.is_finite()
            && self.pitch_rad.is_finite()
            && self.width_m.is_finite()
            && self.height_m.is_finite()
            && self.width_m > 0.0
            && self.height_m > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn north_gate() -> Gate {
        Gate {
            center_ned_m: Vector3::new(10.0, 0.0, -5.0),
            yaw_rad: 0.0,
            pitch_rad: 0.0,
            width_m: 4.0,
            height_m: 2.0,
        }
    }

    #[test]
    fn frame_is_orthonormal_and_right_handed() {
        let g = Gate {
            yaw_rad: 0.7,
            pitch_rad: -0.3,
            ..north_gate()
        };
        let (n, r, d) = (g.normal(), g.right(), g.down());
        assert!((n.norm() - 1.0).abs() < 1e-12);
        assert!(n.dot(&r).abs() < 1e-12 && n.dot(&d).abs() < 1e-12 && r.dot(&d).abs() < 1e-12);
        assert!((n.cross(&r) - d).norm() < 1e-12);
        assert_eq!(r.z, 0.0);
    }

    #[test]
    fn yaw_east_and_pitch_up() {
        let g = Gate {
            yaw_rad: FRAC_PI_2,
            ..north_gate()
        };
        assert!((g.normal() - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        let g = Gate {
            pitch_rad: FRAC_PI_2,
            ..north_gate()
        };
        assert!((g.normal() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn straight_through_the_centre_passes() {
        let g = north_gate();
        assert!(g.crossed(
            &Vector3::new(9.5, 0.0, -5.0),
            &Vector3::new(10.5, 0.0, -5.0)
        ));
    }

    #[test]
    fn wrong_way_is_not_a_pass() {
        let g = north_gate();
        let (a, b) = (Vector3::new(10.5, 0.0, -5.0), Vector3::new(9.5, 0.0, -5.0));
        assert!(!g.crossed(&a, &b));
        assert_eq!(g.crossing(&a, &b), Some(Crossing::WrongWay));
    }

    #[test]
    fn outside_the_frame_is_not_a_pass() {
        let g = north_gate();
        // 2.1 m to the right of a 4 m wide gate.
        let (a, b) = (Vector3::new(9.0, 2.1, -5.0), Vector3::new(11.0, 2.1, -5.0));
        assert_eq!(g.crossing(&a, &b), Some(Crossing::OutsideFrame));
        // Over the top of a 2 m high gate (z up is negative).
        let (a, b) = (Vector3::new(9.0, 0.0, -6.1), Vector3::new(11.0, 0.0, -6.1));
        assert_eq!(g.crossing(&a, &b), Some(Crossing::OutsideFrame));
    }

    #[test]
    fn segment_that_stops_short_or_starts_after_does_not_cross() {
        let g = north_gate();
        assert_eq!(
            g.crossing(
                &Vector3::new(8.0, 0.0, -5.0),
                &Vector3::new(9.99, 0.0, -5.0)
            ),
            None
        );
        assert_eq!(
            g.crossing(
                &Vector3::new(10.01, 0.0, -5.0),
                &Vector3::new(12.0, 0.0, -5.0)
            ),
            None
        );
        // Parallel to the plane, in the opening.
        assert_eq!(
            g.crossing(
                &Vector3::new(10.0, -1.0, -5.0),
                &Vector3::new(10.0, 1.0, -5.0)
            ),
            None
        );
    }

    #[test]
    fn grazing_a_corner_counts() {
        let g = north_gate();
        // Crosses the plane exactly at the top-right corner (y = +2, z = -6).
        let (a, b) = (Vector3::new(9.0, 2.0, -6.0), Vector3::new(11.0, 2.0, -6.0));
        assert!(g.crossed(&a, &b));
        // Diagonal segment through the corner point.
        let (a, b) = (Vector3::new(9.0, 1.0, -7.0), Vector3::new(11.0, 3.0, -5.0));
        assert!(g.crossed(&a, &b));
        // A hair outside the corner.
        let (a, b) = (
            Vector3::new(9.0, 2.0 + 1e-6, -6.0),
            Vector3::new(11.0, 2.0 + 1e-6, -6.0),
        );
        assert!(!g.crossed(&a, &b));
    }

    #[test]
    fn ending_exactly_on_the_plane_counts_once() {
        let g = north_gate();
        let a = Vector3::new(9.0, 0.0, -5.0);
        let on = Vector3::new(10.0, 0.0, -5.0);
        let c = Vector3::new(11.0, 0.0, -5.0);
        assert!(g.crossed(&a, &on));
        assert!(
            !g.crossed(&on, &c),
            "the step that starts on the plane does not pass again"
        );
        // Touching the plane and going back is a pass and then nothing (not a wrong-way pass).
        assert_eq!(g.crossing(&on, &a), None);
    }

    #[test]
    fn non_finite_positions_never_cross() {
        let g = north_gate();
        let nan = Vector3::new(f64::NAN, 0.0, -5.0);
        assert_eq!(g.crossing(&nan, &Vector3::new(11.0, 0.0, -5.0)), None);
        let inf = Vector3::new(f64::INFINITY, 0.0, -5.0);
        assert_eq!(g.crossing(&Vector3::new(9.0, 0.0, -5.0), &inf), None);
    }

    #[test]
    fn pitched_gate_is_passed_along_its_normal() {
        let g = Gate {
            pitch_rad: 0.5,
            ..north_gate()
        };
        let n = g.normal();
        let c = g.center_ned_m;
        assert!(g.crossed(&(c - n * 0.3), &(c + n * 0.3)));
        // A horizontal pass at the centre still crosses the tilted plane at the centre.
        assert!(g.crossed(&(c - Vector3::x() * 0.3), &(c + Vector3::x() * 0.3)));
        // Below the tilted rectangle's bottom edge horizontally: the plane is crossed outside.
        let low = c + Vector3::new(0.0, 0.0, 1.5);
        assert_eq!(
            g.crossing(&(low - Vector3::x()), &(low + Vector3::x())),
            Some(Crossing::OutsideFrame)
        );
    }

    fn gate_strategy() -> impl Strategy<Value = Gate> {
        (
            -50.0f64..50.0,
            -50.0f64..50.0,
            -20.0f64..-1.0,
            -PI..PI,
            -1.2f64..1.2,
            0.5f64..6.0,
            0.5f64..6.0,
        )
            .prop_map(|(n, e, d, yaw, pitch, w, h)| Gate {
                center_ned_m: Vector3::new(n, e, d),
                yaw_rad: yaw,
                pitch_rad: pitch,
                width_m: w,
                height_m: h,
            })
    }

    proptest! {
        /// A segment built in the gate's own frame through a point (u, v) of its plane passes
        /// exactly when |u| <= w/2 and |v| <= h/2, and only in the forward direction.
        #[test]
        fn crossing_matches_the_rectangle(
            g in gate_strategy(),
            u in -4.0f64..4.0, v in -4.0f64..4.0,
            before in 0.01f64..3.0, after in 0.001f64..3.0,
            su in -1.0f64..1.0, sv in -1.0f64..1.0,
        ) {
            // Direction with a positive normal component and a random in-plane slant.
            let dir = g.normal() + g.right() * su + g.down() * sv;
            let q = g.center_ned_m + g.right() * u + g.down() * v;
            let p0 = q - dir * before;
            let p1 = q + dir * after;
            let margin = 1e-6;
            let inside = u.abs() <= g.width_m / 2.0 - margin && v.abs() <= g.height_m / 2.0 - margin;
            let outside = u.abs() > g.width_m / 2.0 + margin || v.abs() > g.height_m / 2.0 + margin;
            if inside {
                prop_assert!(g.crossed(&p0, &p1));
                prop_assert_eq!(g.crossing(&p1, &p0), Some(Crossing::WrongWay));
            }
            if outside {
                prop_assert_eq!(g.crossing(&p0, &p1), Some(Crossing::OutsideFrame));
            }
        }

        /// Cutting one straight path into steps anywhere gives exactly one pass.
        #[test]
        fn a_path_cut_into_steps_passes_once(
            g in gate_strategy(),
            u in -0.2f64..0.2, v in -0.2f64..0.2,
            cuts in proptest::collection::vec(0.0f64..1.0, 1..30),
        ) {
            let q = g.center_ned_m + g.right() * (u * g.width_m) + g.down() * (v * g.height_m);
            let a = q - g.normal() * 2.0;
            let b = q + g.normal() * 2.0;
            let mut ts = cuts.clone();
            ts.push(0.0);
            ts.push(1.0);
            ts.push(0.5); // a step boundary exactly on the plane
            ts.sort_by(f64::total_cmp);
            let passes = ts.windows(2)
                .filter(|w| g.crossed(&(a + (b - a) * w[0]), &(a + (b - a) * w[1])))
                .count();
            prop_assert_eq!(passes, 1);
        }

        /// A segment that stays on one side of the plane never crosses.
        #[test]
        fn one_sided_segments_never_cross(
            g in gate_strategy(),
            a in proptest::array::uniform3(-3.0f64..3.0),
            b in proptest::array::uniform3(-3.0f64..3.0),
            offset in 0.001f64..5.0,
        ) {
            let shift = g.normal() * offset;
            let lift = |p: [f64; 3]| {
                let local = g.right() * p[0] + g.down() * p[1];
                g.center_ned_m + local + g.normal() * p[2].abs() + shift
            };
            prop_assert_eq!(g.crossing(&lift(a), &lift(b)), None);
            let sink = |p: [f64; 3]| {
                let local = g.right() * p[0] + g.down() * p[1];
                g.center_ned_m + local - g.normal() * p[2].abs() - shift
            };
            prop_assert_eq!(g.crossing(&sink(a), &sink(b)), None);
        }
    }
}
