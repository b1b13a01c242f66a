//! The observation vector (contract version 1): what a policy sees each control tick.
//!
//! The paper's agents "only receive data from simulated inertial sensors and the position of
//! the checkpoints" and their state vector carries the previous actions (seed paper, sec. 3.2,
//! eq. 13). We give the policy the vehicle's attitude, velocity and body rates (what an
//! inertial navigation filter produces), the current and the next checkpoint relative to the
//! vehicle, and the last action. The choice of a rotation matrix rather than Euler angles or a
//! quaternion (continuous, no double cover) follows Eschmann et al., "Learning to Fly in
//! Seconds" (L2F, IEEE RA-L 2024), whose observation is position, rotation matrix, linear and
//! angular velocity and the previous action.
//!
//! ## Frames
//! Inputs: world local NED, body FRD, `q_wxyz` rotates body FRD vectors into NED (PX4 and
//! MAVLink convention, as HIL_STATE_QUATERNION's `attitude_quaternion`).
//!
//! Output vectors are expressed in `G`, the current gate's *heading frame*: local NED turned
//! about its Down axis by the current gate's yaw (`x_G = Rz(yaw_gate)^T x_NED`). So the
//! observation is invariant to turning the whole scene (vehicle and gates) about the vertical:
//! a policy that learnt to fly through a gate facing north flies the same through one facing
//! east. Gravity stays along `+z_G`. The frame is always defined (a gate always has a yaw),
//! unlike a vehicle-heading frame, which degenerates when the vehicle points straight up. The
//! frame jumps when the current gate changes; the observation is a function of the state, not
//! of its history, so that does no harm.
//!
//! A hover target (a waypoint that is not a gate) is a point gate: [`GateView::point`], with
//! zero width and height, pitch 0 and the target yaw; for a single target pass it as both the
//! current and the next gate.
//!
//! ## Clipping
//! Relative vectors longer than [`MAX_REL_DISTANCE_M`] are shortened to that length keeping
//! their direction (a far gate tells only where to go); velocity is norm-clipped at
//! [`MAX_SPEED_M_S`], body rates per axis at [`MAX_BODY_RATE_RAD_S`], gate sizes to
//! `[0, MAX_GATE_SIZE_M]`, the last action to `[-1, 1]`. Non-finite inputs (a corrupt
//! datagram, a diverged simulation) are replaced by zero (a zero-norm quaternion by identity)
//! and counted, so the output is always finite and bounded.

use super::{ACT_DIM, OBS_DIM};

/// Relative gate vectors are norm-clipped to this length, m. A design choice: beyond 20 m the
/// policy needs only the direction (the paper's checkpoint spacing is of that order, Fig. 7).
pub const MAX_REL_DISTANCE_M: f64 = 20.0;
/// Velocity is norm-clipped to this speed, m/s. A design choice above any speed the presets
/// reach in our missions; it only bounds the input of a diverged state.
pub const MAX_SPEED_M_S: f64 = 30.0;
/// Body rates are clipped per axis to the full-scale range of flight-controller gyros,
/// +-2000 deg/s (e.g. TDK InvenSense ICM-42688-P and ICM-20689 datasheets, gyro FSR), in rad/s.
pub const MAX_BODY_RATE_RAD_S: f64 = 2000.0 * std::f64::consts::PI / 180.0;
/// Gate width and height are clipped to `[0, MAX_GATE_SIZE_M]`, m (design choice).
pub const MAX_GATE_SIZE_M: f64 = 20.0;

/// The vehicle's state, as an estimator (or HIL_STATE_QUATERNION, or the simulator) gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleView {
    /// Position in local NED, m.
    pub pos_ned_m: [f64; 3],
    /// Velocity in local NED, m/s.
    pub vel_ned_m_s: [f64; 3],
    /// Attitude quaternion (w, x, y, z) rotating body FRD into NED. Need not be normalised.
    pub q_wxyz: [f64; 4],
    /// Angular velocity of the body in body FRD, rad/s (what a gyro measures).
    pub omega_frd_rad_s: [f64; 3],
}

impl VehicleView {
    /// At rest at `pos_ned_m`, level, facing north.
    pub fn at_rest(pos_ned_m: [f64; 3]) -> Self {
        VehicleView {
            pos_ned_m,
            vel_ned_m_s: [0.0; 3],
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            omega_frd_rad_s: [0.0; 3],
        }
    }
}

/// A checkpoint as the policy sees it: a rectangular gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateView {
    /// Centre in local NED, m.
    pub center_ned_m: [f64; 3],
    /// Heading of the passing direction, rad, from North towards East (NED yaw).
    pub yaw_rad: f64,
    /// Tilt of the passing direction, rad, positive when it points upwards (nose-up pitch).
    pub pitch_rad: f64,
    /// Width (horizontal extent), m; 0 for a point.
    pub width_m: f64,
    /// Height (vertical extent when pitch is 0), m; 0 for a point.
    pub height_m: f64,
}

impl GateView {
    /// A gate-less target point (hover or waypoint): zero size, level, facing `yaw_rad`.
    pub fn point(center_ned_m: [f64; 3], yaw_rad: f64) -> Self {
        GateView {
            center_ned_m,
            yaw_rad,
            pitch_rad: 0.0,
            width_m: 0.0,
            height_m: 0.0,
        }
    }

    /// Unit passing direction in local NED: `Rz(yaw) Ry(pitch) e_x` with pitch positive
    /// upwards, i.e. `(cos p cos y, cos p sin y, -sin p)`.
    pub fn normal_ned(&self) -> [f64; 3] {
        normal_from(sin_cos(self.yaw_rad), self.pitch_rad)
    }
}

/// `x.sin_cos()`, with the answer for zero (every level gate's pitch, the hover target's yaw)
/// given without the call: glibc's `sincos` saves and sets the rounding mode on every call, and
/// at 256 hovering agents its five calls per observation were 13 % of a step (perf,
/// 2026-12-24). The same bits: `sin(+-0) = +-0`, `cos(+-0) = 1`, exact in IEEE 754.
#[inline]
fn sin_cos(x: f64) -> (f64, f64) {
    if x == 0.0 { (x, 1.0) } else { x.sin_cos() }
}

/// [`GateView::normal_ned`] of a gate whose yaw's sine and cosine are known.
#[inline]
fn normal_from((sy, cy): (f64, f64), pitch_rad: f64) -> [f64; 3] {
    let (sp, cp) = sin_cos(pitch_rad);
    [cp * cy, cp * sy, -sp]
}

/// Everything one observation is computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationInput {
    /// The vehicle's state.
    pub vehicle: VehicleView,
    /// The checkpoint to pass now.
    pub current: GateView,
    /// The one after it (the current one again when it is the last).
    pub next: GateView,
    /// The action of the previous tick, in `[-1, 1]` (zeros at the start).
    pub last_action: [f32; ACT_DIM],
}

/// Replaces a non-finite value by 0, counting it.
#[inline]
fn finite_or_zero(x: f64, bad: &mut usize) -> f64 {
    if x.is_finite() {
        x
    } else {
        *bad += 1;
        0.0
    }
}

#[inline]
fn finite3(v: [f64; 3], bad: &mut usize) -> [f64; 3] {
    [
        finite_or_zero(v[0], bad),
        finite_or_zero(v[1], bad),
        finite_or_zero(v[2], bad),
    ]
}

/// Shortens `v` to length `max` if it is longer, keeping its direction. Scaled by the largest
/// component first so that huge (finite) vectors do not overflow; a vector whose components
/// overflowed to infinity becomes zero (its caller counts non-finite inputs).
#[inline]
fn clip_norm(v: [f64; 3], max: f64) -> [f64; 3] {
    let m = v[0].abs().max(v[1].abs()).max(v[2].abs());
    // Short for sure (the usual case): |v| <= sqrt(3) m, and 1.7321 > sqrt(3) by more than
    // `clip_norm_in_full`'s test could round (a few ulps of m * nu), so it would return `v` too;
    // without its three divisions and a square root (write_observation 20 % -> 14 % of a hover
    // step at 1024 agents, perf, 2026-12-24). Infinite or NaN `m` fails this.
    if m * 1.7321 <= max {
        return v;
    }
    clip_norm_in_full(v, m, max)
}

/// [`clip_norm`] without its shortcut, `m` the largest absolute component of `v`.
#[inline]
fn clip_norm_in_full(v: [f64; 3], m: f64, max: f64) -> [f64; 3] {
    if !m.is_finite() {
        return [0.0; 3];
    }
    if m == 0.0 {
        return v;
    }
    let u = [v[0] / m, v[1] / m, v[2] / m];
    let nu = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    if m * nu > max {
        let s = max / nu;
        [u[0] * s, u[1] * s, u[2] * s]
    } else {
        v
    }
}

/// `Rz(yaw)^T v`: a NED vector expressed in the heading frame of `yaw`.
#[inline]
fn to_heading_frame(v: [f64; 3], sin_yaw: f64, cos_yaw: f64) -> [f64; 3] {
    [
        cos_yaw * v[0] + sin_yaw * v[1],
        -sin_yaw * v[0] + cos_yaw * v[1],
        v[2],
    ]
}

#[inline]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Rotation matrix (row-major) of a unit quaternion (w, x, y, z), the body-to-world map
/// `v_world = R v_body` (standard formula, e.g. Sola, "Quaternion kinematics for the
/// error-state Kalman filter", 2017, eq. 115, Hamilton convention as PX4's `matrix::Dcm`).
#[inline]
fn rotation_from_quaternion(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Writes the observation of `input` into `out` (layout [`super::OBS_SLOTS`]), without
/// allocating. Returns how many non-finite input values were replaced (0 when all is well);
/// the output is always finite and bounded whatever the input.
pub fn write_observation(input: &ObservationInput, out: &mut [f32; OBS_DIM]) -> usize {
    let mut bad = 0usize;
    let v = &input.vehicle;

    // Attitude: normalise; a zero or non-finite quaternion becomes identity (counted).
    let mut q = v.q_wxyz;
    let n2: f64 = q.iter().map(|c| c * c).sum();
    if n2.is_finite() && n2 > 1e-12 {
        let inv = 1.0 / n2.sqrt();
        for c in &mut q {
            *c *= inv;
        }
    } else {
        bad += 1;
        q = [1.0, 0.0, 0.0, 0.0];
    }
    let r_nb = rotation_from_quaternion(q);

    let gate_yaw = finite_or_zero(input.current.yaw_rad, &mut bad);
    let (sy, cy) = sin_cos(gate_yaw);

    // R_GB = Rz(yaw)^T R_NB: each column of R_NB (a body axis in NED) to G.
    let mut i = 0;
    let mut r_gb = [[0.0f64; 3]; 3];
    for col in 0..3 {
        let c = to_heading_frame([r_nb[0][col], r_nb[1][col], r_nb[2][col]], sy, cy);
        for (row, val) in c.iter().enumerate() {
            r_gb[row][col] = *val;
        }
    }
    for row in &r_gb {
        for val in row {
            out[i] = *val as f32;
            i += 1;
        }
    }

    let vel = clip_norm(finite3(v.vel_ned_m_s, &mut bad), MAX_SPEED_M_S);
    for c in to_heading_frame(vel, sy, cy) {
        out[i] = c as f32;
        i += 1;
    }

    for c in finite3(v.omega_frd_rad_s, &mut bad) {
        out[i] = c.clamp(-MAX_BODY_RATE_RAD_S, MAX_BODY_RATE_RAD_S) as f32;
        i += 1;
    }

    let pos = finite3(v.pos_ned_m, &mut bad);
    let gates = [&input.current, &input.next];
    for (k, gate) in gates.into_iter().enumerate() {
        let centre = finite3(gate.center_ned_m, &mut bad);
        let d = sub(centre, pos);
        if d.iter().any(|x| !x.is_finite()) {
            bad += 1; // finite inputs whose difference overflowed
        }
        let rel = clip_norm(d, MAX_REL_DISTANCE_M);
        for c in to_heading_frame(rel, sy, cy) {
            out[i] = c as f32;
            i += 1;
        }
        let yaw = finite_or_zero(gate.yaw_rad, &mut bad);
        let pitch = finite_or_zero(gate.pitch_rad, &mut bad);
        // The current gate's yaw is the frame's: its sine and cosine are at hand.
        let yaw_sc = if yaw.to_bits() == gate_yaw.to_bits() {
            (sy, cy)
        } else {
            sin_cos(yaw)
        };
        for c in to_heading_frame(normal_from(yaw_sc, pitch), sy, cy) {
            out[i] = c as f32;
            i += 1;
        }
        if k == 0 {
            for s in [gate.width_m, gate.height_m] {
                out[i] = finite_or_zero(s, &mut bad).clamp(0.0, MAX_GATE_SIZE_M) as f32;
                i += 1;
            }
        }
    }

    for a in input.last_action {
        out[i] = if a.is_finite() {
            a.clamp(-1.0, 1.0)
        } else {
            bad += 1;
            0.0
        };
        i += 1;
    }
    debug_assert_eq!(i, OBS_DIM);
    bad
}

#[cfg(test)]
mod tests {
    use super::super::OBS_SLOTS;
    use super::*;
    use proptest::prelude::*;

    /// The shortcut's edge: vectors whose length is within a few ulps of the limit on either
    /// side, in every direction the threshold is tight for (the diagonals), and at random.
    #[test]
    fn clip_norm_is_the_full_computation_to_the_bit() {
        let bits = |v: [f64; 3]| v.map(f64::to_bits);
        let clip_norm_full = |v: [f64; 3], max: f64| {
            clip_norm_in_full(v, v[0].abs().max(v[1].abs()).max(v[2].abs()), max)
        };
        let mut rng = mission::rng::Pcg64::new(7, 0);
        for max in [MAX_SPEED_M_S, MAX_REL_DISTANCE_M, 1.0] {
            let edge = max / 3f64.sqrt();
            for k in -2000i64..2000 {
                let c = f64::from_bits((edge.to_bits() as i64 + k) as u64);
                for v in [
                    [c, c, c],
                    [c, -c, c],
                    [-c, -c, -c],
                    [c * 1.7321 / 1.7320508, 0.0, 0.0],
                ] {
                    assert_eq!(
                        bits(clip_norm(v, max)),
                        bits(clip_norm_full(v, max)),
                        "{v:?}"
                    );
                }
            }
            for _ in 0..100_000 {
                let s = max * 2.0 * rng.uniform();
                let v = [0, 1, 2].map(|_| s * rng.range(-1.0, 1.0));
                assert_eq!(
                    bits(clip_norm(v, max)),
                    bits(clip_norm_full(v, max)),
                    "{v:?}"
                );
            }
        }
    }

    /// The shortcut for zero gives libm's own bits, signed zeros included.
    #[test]
    fn sin_cos_is_the_library_s_to_the_bit() {
        for x in [
            0.0,
            -0.0,
            1e-300,
            -5e-324,
            0.3,
            -2.0,
            3.0e9,
            f64::NAN,
            f64::INFINITY,
        ] {
            let (a, b) = (sin_cos(x), x.sin_cos());
            assert_eq!(
                (a.0.to_bits(), a.1.to_bits()),
                (b.0.to_bits(), b.1.to_bits()),
                "{x}"
            );
        }
    }

    fn slot(name: &str) -> usize {
        OBS_SLOTS.iter().position(|s| *s == name).expect(name)
    }

    fn obs(input: &ObservationInput) -> [f32; OBS_DIM] {
        let mut out = [f32::NAN; OBS_DIM];
        assert_eq!(write_observation(input, &mut out), 0);
        out
    }

    fn hover_input() -> ObservationInput {
        let target = GateView::point([0.0, 0.0, -2.0], 0.0);
        ObservationInput {
            vehicle: VehicleView::at_rest([0.0, 0.0, -2.0]),
            current: target,
            next: target,
            last_action: [0.0; 4],
        }
    }

    /// Quaternion of a yaw rotation about Down.
    fn q_yaw(yaw: f64) -> [f64; 4] {
        [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
    }

    /// Hamilton product a*b.
    fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
        let [aw, ax, ay, az] = a;
        let [bw, bx, by, bz] = b;
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    }

    fn rot_z(v: [f64; 3], yaw: f64) -> [f64; 3] {
        let (s, c) = yaw.sin_cos();
        [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
    }

    #[test]
    fn level_hover_on_target_gives_identity_and_zeros() {
        let o = obs(&hover_input());
        let expect_rot = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(&o[0..9], &expect_rot);
        for name in [
            "vel_g_x",
            "omega_b_z",
            "gate_rel_g_x",
            "gate_rel_g_z",
            "next_rel_g_y",
        ] {
            assert_eq!(o[slot(name)], 0.0, "{name}");
        }
        // A point target faces its yaw: normal along x_G.
        assert_eq!(o[slot("gate_normal_g_x")], 1.0);
        assert_eq!(o[slot("gate_width")], 0.0);
    }

    #[test]
    fn relative_vector_points_from_vehicle_to_gate_in_gate_frame() {
        // A gate 5 m east of the vehicle, facing east (yaw 90 deg): in G, "east" is +x.
        let mut input = hover_input();
        input.current = GateView {
            center_ned_m: [0.0, 5.0, -3.0],
            yaw_rad: std::f64::consts::FRAC_PI_2,
            pitch_rad: 0.0,
            width_m: 2.0,
            height_m: 1.5,
        };
        let o = obs(&input);
        assert!((o[slot("gate_rel_g_x")] - 5.0).abs() < 1e-6);
        assert!(o[slot("gate_rel_g_y")].abs() < 1e-6);
        assert!(
            (o[slot("gate_rel_g_z")] + 1.0).abs() < 1e-6,
            "1 m above = -1 down"
        );
        assert!((o[slot("gate_normal_g_x")] - 1.0).abs() < 1e-6);
        assert_eq!(o[slot("gate_width")], 2.0);
        assert_eq!(o[slot("gate_height")], 1.5);
        // The vehicle faces north = 90 deg left of the gate: its x axis is -y_G.
        assert!((o[slot("rot_gb_yx")] + 1.0).abs() < 1e-6);
    }

    #[test]
    fn pitched_gate_normal_points_up() {
        let mut input = hover_input();
        input.current.pitch_rad = std::f64::consts::FRAC_PI_6;
        let o = obs(&input);
        assert!(
            (o[slot("gate_normal_g_z")] + 0.5).abs() < 1e-6,
            "sin 30 deg upwards"
        );
    }

    #[test]
    fn far_gate_is_clipped_keeping_direction() {
        let mut input = hover_input();
        input.next.center_ned_m = [300.0, 400.0, -2.0];
        let o = obs(&input);
        let (x, y) = (o[slot("next_rel_g_x")], o[slot("next_rel_g_y")]);
        assert!(((x * x + y * y).sqrt() - MAX_REL_DISTANCE_M as f32).abs() < 1e-4);
        assert!((y / x - 4.0 / 3.0).abs() < 1e-5);
    }

    #[test]
    fn non_finite_inputs_are_replaced_and_counted() {
        let mut input = hover_input();
        input.vehicle.vel_ned_m_s[1] = f64::NAN;
        input.vehicle.q_wxyz = [0.0; 4];
        input.last_action[2] = f32::INFINITY;
        let mut out = [0.0; OBS_DIM];
        assert_eq!(write_observation(&input, &mut out), 3);
        assert!(out.iter().all(|x| x.is_finite()));
        assert_eq!(out[0], 1.0, "zero quaternion -> identity");
    }

    fn arb_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -1e3f64..1e3,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(-1e300),
        ]
    }

    fn arb_gate() -> impl Strategy<Value = GateView> {
        (
            proptest::array::uniform3(-100.0f64..100.0),
            -7.0f64..7.0,
            -1.5f64..1.5,
            0.0f64..5.0,
            0.0f64..5.0,
        )
            .prop_map(|(c, yaw_rad, pitch_rad, width_m, height_m)| GateView {
                center_ned_m: c,
                yaw_rad,
                pitch_rad,
                width_m,
                height_m,
            })
    }

    fn arb_vehicle() -> impl Strategy<Value = VehicleView> {
        (
            proptest::array::uniform3(-100.0f64..100.0),
            proptest::array::uniform3(-20.0f64..20.0),
            proptest::array::uniform4(-1.0f64..1.0),
            proptest::array::uniform3(-10.0f64..10.0),
        )
            .prop_filter("non-degenerate quaternion", |(_, _, q, _)| {
                q.iter().map(|c| c * c).sum::<f64>() > 0.01
            })
            .prop_map(|(p, v, q, w)| VehicleView {
                pos_ned_m: p,
                vel_ned_m_s: v,
                q_wxyz: q,
                omega_frd_rad_s: w,
            })
    }

    proptest! {
        /// Law: turning the whole scene about the vertical does not change the observation.
        #[test]
        fn heading_invariant(veh in arb_vehicle(), cur in arb_gate(), nxt in arb_gate(),
                             alpha in -7.0f64..7.0) {
            let last_action = [0.1, -0.2, 0.3, -0.4];
            let a = obs(&ObservationInput { vehicle: veh, current: cur, next: nxt, last_action });
            let turn = |g: GateView| GateView {
                center_ned_m: rot_z(g.center_ned_m, alpha),
                yaw_rad: g.yaw_rad + alpha,
                ..g
            };
            let veh2 = VehicleView {
                pos_ned_m: rot_z(veh.pos_ned_m, alpha),
                vel_ned_m_s: rot_z(veh.vel_ned_m_s, alpha),
                q_wxyz: qmul(q_yaw(alpha), veh.q_wxyz),
                omega_frd_rad_s: veh.omega_frd_rad_s,
            };
            let b = obs(&ObservationInput {
                vehicle: veh2, current: turn(cur), next: turn(nxt), last_action,
            });
            for k in 0..OBS_DIM {
                prop_assert!((a[k] - b[k]).abs() < 1e-3, "slot {} {}: {} vs {}",
                             k, OBS_SLOTS[k], a[k], b[k]);
            }
        }

        /// Law: the rotation block is orthonormal with determinant +1.
        #[test]
        fn rotation_block_is_a_rotation(veh in arb_vehicle(), cur in arb_gate()) {
            let o = obs(&ObservationInput { vehicle: veh, current: cur, next: cur,
                                            last_action: [0.0; 4] });
            let r = |i: usize, j: usize| f64::from(o[3 * i + j]);
            for i in 0..3 {
                for j in 0..3 {
                    let dot: f64 = (0..3).map(|k| r(k, i) * r(k, j)).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    prop_assert!((dot - want).abs() < 1e-5);
                }
            }
            let det = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1))
                - r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0))
                + r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0));
            prop_assert!((det - 1.0).abs() < 1e-5);
        }

        /// Law: whatever comes in, the output is finite and within the stated bounds.
        #[test]
        fn output_always_finite_and_bounded(
            p in proptest::array::uniform3(arb_f64()),
            v in proptest::array::uniform3(arb_f64()),
            q in proptest::array::uniform4(arb_f64()),
            w in proptest::array::uniform3(arb_f64()),
            g in proptest::array::uniform3(arb_f64()),
            yaw in arb_f64(), size in arb_f64(),
            a in proptest::array::uniform4(prop_oneof![Just(f32::NAN), -1e9f32..1e9]),
        ) {
            let gate = GateView { center_ned_m: g, yaw_rad: yaw, pitch_rad: yaw,
                                  width_m: size, height_m: size };
            let input = ObservationInput {
                vehicle: VehicleView { pos_ned_m: p, vel_ned_m_s: v, q_wxyz: q,
                                       omega_frd_rad_s: w },
                current: gate, next: gate, last_action: a,
            };
            let mut out = [0.0f32; OBS_DIM];
            write_observation(&input, &mut out);
            let bound = (MAX_REL_DISTANCE_M.max(MAX_SPEED_M_S).max(MAX_BODY_RATE_RAD_S)
                .max(MAX_GATE_SIZE_M) + 1e-3) as f32;
            for x in out {
                prop_assert!(x.is_finite() && x.abs() <= bound, "{x}");
            }
        }
    }
}
