//! OFFBOARD setpoints from a ground station, as PX4 reads them: what a
//! SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT or SET_ATTITUDE_TARGET asks
//! for ([`Target`]), checked and bounded, and the stream's "proof of life" ([`Offboard`]).
//!
//! Followed: PX4-Autopilot `src/modules/mavlink/mavlink_receiver.cpp`
//! (`handle_message_set_position_target_local_ned`, `_global_int`, `handle_message_set_attitude_target`):
//! every ignore bit of `type_mask` makes its field NaN (not controlled); LOCAL_NED is taken as it
//! is, BODY_NED rotates velocity and acceleration into the local frame and drops the position;
//! any other frame is refused with a STATUSTEXT; FORCE_SET is refused; a message that sets
//! nothing is refused ("... invalid"). The global message converts latitude and longitude around
//! the local origin and its altitude by frame (AMSL, above home, above the terrain). The attitude
//! message is an attitude with thrust, or else body rates with thrust. PX4's
//! `docs/en/flight_modes/offboard.md` gives the combinations a multicopter flies, and that
//! BODY_NED rotates by the vehicle's heading. And PX4's position controller
//! (`src/modules/mc_pos_control/PositionControl/PositionControl.cpp`, `_inputValid`) needs every
//! axis set by one of position, velocity or acceleration, and x and y in pairs.
//!
//! Unlike PX4, and why: PX4 checks no value for finiteness or range (a NaN in an unmasked field
//! silently turns the axis off); here every used value must be finite and within the bounds below,
//! or the whole message is refused with a STATUSTEXT and does not count as a setpoint. An
//! incomplete setpoint (an axis without any target) is refused here, where PX4 accepts it as the
//! offboard signal and its position controller then falls back to a failsafe setpoint.
//! A thrust left out (THROTTLE_IGNORE) keeps the last thrust (hover if none) instead of PX4's
//! zero.

use mavlink::dialects::common::*;
use mission::Geo;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// The farthest a position setpoint may be from the local origin, horizontally and vertically
/// (m). Design choice: far beyond any flight of this simulator (the missions span ~100 m), near
/// enough that a corrupt or unit-confused setpoint (cm for m, degrees for degE7) is refused.
pub const MAX_DISTANCE_M: f64 = 10_000.0;
/// The largest velocity setpoint accepted per axis (m/s); the controller then limits it to
/// MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN. Design choice: above any multicopter's
/// reach, so only nonsense is refused.
pub const MAX_SPEED_M_S: f64 = 100.0;
/// The largest acceleration setpoint accepted per axis (m/s^2, 5 g); the controller then limits
/// it by the tilt limit and the thrust range. Design choice, as [`MAX_SPEED_M_S`].
pub const MAX_ACCEL_M_S2: f64 = 50.0;
/// The largest body or yaw rate accepted (rad/s, 20 rad/s = 1146 deg/s); the controller then
/// limits rates to MC_ROLLRATE_MAX and its siblings.
pub const MAX_RATE_RAD_S: f64 = 20.0;
/// A quaternion shorter than this is no attitude: PX4's offboard doc (SET_ATTITUDE_TARGET:
/// "zero or non-finite q (norm below 0.001) is ignored as a whole").
const MIN_QUATERNION_NORM: f64 = 0.001;

/// What a ground station asks the vehicle to fly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Position, velocity and acceleration per axis in the local NED frame (`None`: not set),
    /// with a yaw or a yaw rate. A position's velocity and acceleration are feed-forward; a
    /// velocity's acceleration too; an axis with acceleration only flies that acceleration.
    Trajectory {
        pos_m: [Option<f64>; 3],
        vel_m_s: [Option<f64>; 3],
        acc_m_s2: [Option<f64>; 3],
        yaw_rad: Option<f64>,
        yaw_rate_rad_s: Option<f64>,
    },
    /// An attitude (body FRD to NED) with a collective thrust in [0, 1] (`None`: the last).
    Attitude {
        q: UnitQuaternion<f64>,
        thrust: Option<f64>,
    },
    /// Body rates (FRD, rad/s; `None` for yaw: hold no yaw rate) with a collective thrust.
    Rates {
        rates_rad_s: [Option<f64>; 3],
        thrust: Option<f64>,
    },
}

/// Why a setpoint was refused (the STATUSTEXT, worded as PX4's where PX4 has one).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("{msg} coordinate frame {frame} unsupported")]
    Frame { msg: &'static str, frame: u8 },
    #[error("{msg} force not supported")]
    Force { msg: &'static str },
    #[error("{msg} invalid")]
    NothingSet { msg: &'static str },
    #[error("{msg} invalid: {why}")]
    Incomplete {
        msg: &'static str,
        why: &'static str,
    },
    #[error("{msg} invalid: {field} is not finite")]
    NotFinite {
        msg: &'static str,
        field: &'static str,
    },
    #[error("{msg} invalid: {field} {value} outside +-{limit}")]
    OutOfRange {
        msg: &'static str,
        field: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("SET_ATTITUDE_TARGET invalid: q is no rotation (norm {0:.4})")]
    Quaternion(f64),
    #[error("SET_ATTITUDE_TARGET invalid: thrust {0} outside [0, 1]")]
    Thrust(f64),
    #[error("{msg} invalid: latitude or longitude out of range")]
    LatLon { msg: &'static str },
}

/// What the conversions need of the vehicle: its heading (BODY_NED) and the local origin.
#[derive(Debug, Clone, Copy)]
pub struct Context {
    pub yaw_rad: f64,
    /// The local frame's origin (home): its altitude is the ground's, the world being flat.
    pub home: Geo,
}

const LOCAL: &str = "SET_POSITION_TARGET_LOCAL_NED";
const GLOBAL: &str = "SET_POSITION_TARGET_GLOBAL_INT";

/// A field's value unless its ignore bit is set; checked finite and within `limit`.
fn field(
    msg: &'static str,
    name: &'static str,
    mask: u16,
    bit: PositionTargetTypemask,
    v: f32,
    limit: f64,
) -> Result<Option<f64>, Refusal> {
    if mask & bit.bits() != 0 {
        return Ok(None);
    }
    checked(msg, name, f64::from(v), limit).map(Some)
}

fn checked(msg: &'static str, name: &'static str, v: f64, limit: f64) -> Result<f64, Refusal> {
    if !v.is_finite() {
        return Err(Refusal::NotFinite { msg, field: name });
    }
    if v.abs() > limit {
        return Err(Refusal::OutOfRange {
            msg,
            field: name,
            value: v,
            limit,
        });
    }
    Ok(v)
}

/// The velocity, acceleration, yaw and yaw rate fields, in the message's own axes.
struct Rest {
    vel: [Option<f64>; 3],
    acc: [Option<f64>; 3],
    yaw: Option<f64>,
    yaw_rate: Option<f64>,
}

fn rest(
    msg: &'static str,
    mask: u16,
    v: [f32; 3],
    a: [f32; 3],
    yaw: f32,
    yaw_rate: f32,
) -> Result<Rest, Refusal> {
    use PositionTargetTypemask as M;
    let vel = [
        field(
            msg,
            "vx",
            mask,
            M::POSITION_TARGET_TYPEMASK_VX_IGNORE,
            v[0],
            MAX_SPEED_M_S,
        )?,
        field(
            msg,
            "vy",
            mask,
            M::POSITION_TARGET_TYPEMASK_VY_IGNORE,
            v[1],
            MAX_SPEED_M_S,
        )?,
        field(
            msg,
            "vz",
            mask,
            M::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
            v[2],
            MAX_SPEED_M_S,
        )?,
    ];
    let acc = [
        field(
            msg,
            "afx",
            mask,
            M::POSITION_TARGET_TYPEMASK_AX_IGNORE,
            a[0],
            MAX_ACCEL_M_S2,
        )?,
        field(
            msg,
            "afy",
            mask,
            M::POSITION_TARGET_TYPEMASK_AY_IGNORE,
            a[1],
            MAX_ACCEL_M_S2,
        )?,
        field(
            msg,
            "afz",
            mask,
            M::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
            a[2],
            MAX_ACCEL_M_S2,
        )?,
    ];
    if acc.iter().any(Option::is_some) && mask & M::POSITION_TARGET_TYPEMASK_FORCE_SET.bits() != 0 {
        return Err(Refusal::Force { msg });
    }
    // Yaw: any finite angle (it is wrapped); the bound only refuses nonsense.
    let yaw = field(
        msg,
        "yaw",
        mask,
        M::POSITION_TARGET_TYPEMASK_YAW_IGNORE,
        yaw,
        1e3,
    )?;
    let yaw_rate = field(
        msg,
        "yaw_rate",
        mask,
        M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        yaw_rate,
        MAX_RATE_RAD_S,
    )?;
    Ok(Rest {
        vel,
        acc,
        yaw,
        yaw_rate,
    })
}

/// The trajectory of local-frame position, velocity and acceleration, checked complete.
fn trajectory(msg: &'static str, pos: [Option<f64>; 3], r: Rest) -> Result<Target, Refusal> {
    let set = |i: usize| pos[i].is_some() || r.vel[i].is_some() || r.acc[i].is_some();
    if !(0..3).any(set) {
        return Err(Refusal::NothingSet { msg });
    }
    if !(0..3).all(set) {
        return Err(Refusal::Incomplete {
            msg,
            why: "an axis has no position, velocity or acceleration",
        });
    }
    if pos[0].is_some() != pos[1].is_some() {
        return Err(Refusal::Incomplete {
            msg,
            why: "x and y positions come in pairs",
        });
    }
    Ok(Target::Trajectory {
        pos_m: pos,
        vel_m_s: r.vel,
        acc_m_s2: r.acc,
        yaw_rad: r.yaw.map(wrap_pi),
        yaw_rate_rad_s: r.yaw_rate,
    })
}

/// Rotates a body-axes vector given per axis (a missing axis counts as 0, as PX4 does) by the
/// heading into the local frame; all `None` stays `None`.
fn by_heading(v: [Option<f64>; 3], yaw_rad: f64) -> [Option<f64>; 3] {
    if v.iter().all(Option::is_none) {
        return v;
    }
    let b = Vector3::new(
        v[0].unwrap_or(0.0),
        v[1].unwrap_or(0.0),
        v[2].unwrap_or(0.0),
    );
    let (s, c) = yaw_rad.sin_cos();
    [Some(c * b.x - s * b.y), Some(s * b.x + c * b.y), Some(b.z)]
}

/// SET_POSITION_TARGET_LOCAL_NED. (BODY_NED is deprecated in the spec, yet the frame PX4
/// takes and MAVSDK's `set_velocity_body` sends.)
#[allow(deprecated)]
pub fn from_local_ned(
    m: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    ctx: &Context,
) -> Result<Target, Refusal> {
    use PositionTargetTypemask as M;
    let mask = m.type_mask.bits();
    let r = rest(
        LOCAL,
        mask,
        [m.vx, m.vy, m.vz],
        [m.afx, m.afy, m.afz],
        m.yaw,
        m.yaw_rate,
    )?;
    match m.coordinate_frame {
        MavFrame::MAV_FRAME_LOCAL_NED => {
            let pos = [
                field(
                    LOCAL,
                    "x",
                    mask,
                    M::POSITION_TARGET_TYPEMASK_X_IGNORE,
                    m.x,
                    MAX_DISTANCE_M,
                )?,
                field(
                    LOCAL,
                    "y",
                    mask,
                    M::POSITION_TARGET_TYPEMASK_Y_IGNORE,
                    m.y,
                    MAX_DISTANCE_M,
                )?,
                field(
                    LOCAL,
                    "z",
                    mask,
                    M::POSITION_TARGET_TYPEMASK_Z_IGNORE,
                    m.z,
                    MAX_DISTANCE_M,
                )?,
            ];
            trajectory(LOCAL, pos, r)
        }
        // Velocity and acceleration in the body's axes, rotated by the heading; a position in a
        // frame that moves with the body means nothing and is dropped (PX4's offboard doc).
        MavFrame::MAV_FRAME_BODY_NED => {
            let r = Rest {
                vel: by_heading(r.vel, ctx.yaw_rad),
                acc: by_heading(r.acc, ctx.yaw_rad),
                ..r
            };
            trajectory(LOCAL, [None; 3], r)
        }
        f => Err(Refusal::Frame {
            msg: LOCAL,
            frame: f as u8,
        }),
    }
}

/// SET_POSITION_TARGET_GLOBAL_INT. The position is set only with all three of latitude,
/// longitude and altitude (PX4 drops it if any is ignored). (The `*_INT` frames are deprecated
/// in the spec, yet the ones PX4 takes and MAVSDK's `set_position_global` sends.)
#[allow(deprecated)]
pub fn from_global_int(
    m: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
    ctx: &Context,
) -> Result<Target, Refusal> {
    use PositionTargetTypemask as M;
    let mask = m.type_mask.bits();
    let r = rest(
        GLOBAL,
        mask,
        [m.vx, m.vy, m.vz],
        [m.afx, m.afy, m.afz],
        m.yaw,
        m.yaw_rate,
    )?;
    // The altitude's reference, by frame: AMSL, above home, above the terrain (the ground of a
    // flat world is at home's altitude).
    let base_m = match m.coordinate_frame {
        MavFrame::MAV_FRAME_GLOBAL_INT => 0.0,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => ctx.home.alt_m,
        f => {
            return Err(Refusal::Frame {
                msg: GLOBAL,
                frame: f as u8,
            });
        }
    };
    let pos_bits = (M::POSITION_TARGET_TYPEMASK_X_IGNORE
        | M::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | M::POSITION_TARGET_TYPEMASK_Z_IGNORE)
        .bits();
    let pos = if mask & pos_bits == 0 {
        let alt = checked(GLOBAL, "alt", f64::from(m.alt), 1e5)?;
        let p = Geo::new(
            f64::from(m.lat_int) * 1e-7,
            f64::from(m.lon_int) * 1e-7,
            base_m + alt,
        );
        if !p.is_valid() {
            return Err(Refusal::LatLon { msg: GLOBAL });
        }
        let ned = ctx.home.to_ned(&p);
        for (name, v) in [("latitude", ned.x), ("longitude", ned.y), ("alt", ned.z)] {
            checked(GLOBAL, name, v, MAX_DISTANCE_M)?;
        }
        [Some(ned.x), Some(ned.y), Some(ned.z)]
    } else {
        [None; 3]
    };
    trajectory(GLOBAL, pos, r)
}

/// SET_ATTITUDE_TARGET: the attitude unless ATTITUDE_IGNORE, else the body rates if roll and
/// pitch rates are set (PX4's order); the thrust unless THROTTLE_IGNORE (THRUST_BODY_SET: the
/// body z thrust, up being negative).
pub fn from_attitude_target(m: &SET_ATTITUDE_TARGET_DATA) -> Result<Target, Refusal> {
    use AttitudeTargetTypemask as A;
    const MSG: &str = "SET_ATTITUDE_TARGET";
    let mask = m.type_mask.bits();
    let has = |b: A| mask & b.bits() == 0;
    let thrust = if !has(A::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE) {
        None
    } else {
        let t = if !has(A::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET) {
            -f64::from(m.thrust_body[2])
        } else {
            f64::from(m.thrust)
        };
        if !t.is_finite() {
            return Err(Refusal::NotFinite {
                msg: MSG,
                field: "thrust",
            });
        }
        if !(0.0..=1.0).contains(&t) {
            return Err(Refusal::Thrust(t));
        }
        Some(t)
    };
    if has(A::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) {
        let q = Quaternion::new(
            f64::from(m.q[0]),
            f64::from(m.q[1]),
            f64::from(m.q[2]),
            f64::from(m.q[3]),
        );
        let n = q.norm();
        if !n.is_finite() || n < MIN_QUATERNION_NORM {
            return Err(Refusal::Quaternion(n));
        }
        return Ok(Target::Attitude {
            q: UnitQuaternion::from_quaternion(q),
            thrust,
        });
    }
    if has(A::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE)
        && has(A::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
    {
        let rate = |name, v: f32| checked(MSG, name, f64::from(v), MAX_RATE_RAD_S);
        let yaw = if has(A::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE) {
            Some(rate("body_yaw_rate", m.body_yaw_rate)?)
        } else {
            None
        };
        return Ok(Target::Rates {
            rates_rad_s: [
                Some(rate("body_roll_rate", m.body_roll_rate)?),
                Some(rate("body_pitch_rate", m.body_pitch_rate)?),
                yaw,
            ],
            thrust,
        });
    }
    Err(Refusal::NothingSet { msg: MSG })
}

/// The angle wrapped into [-pi, pi).
pub fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (a + PI).rem_euclid(TAU) - PI
}

/// The offboard stream and what the vehicle flies of it.
#[derive(Debug, Clone, Default)]
pub struct Offboard {
    /// The latest accepted setpoint.
    pub target: Option<Target>,
    /// Wall time of the latest accepted setpoint: PX4's offboard signal is the stream of
    /// setpoints (`offboardCheck.cpp`: the latest within COM_OF_LOSS_T).
    pub heard_wall_us: Option<u64>,
    /// The yaw flown when the setpoint gives none (latched at the switch, integrated from a yaw
    /// rate).
    pub yaw_sp_rad: Option<f64>,
    /// The thrust of the latest attitude or rate setpoint that had one.
    pub thrust: Option<f64>,
    /// Refused setpoints, counted.
    pub refused: u64,
    /// Wall time of the latest refusal told to the operator (at most one a second: a 20 Hz
    /// stream of bad setpoints must not flood the link).
    told_wall_us: Option<u64>,
}

impl Offboard {
    /// A setpoint accepted at `wall_us`.
    pub fn accept(&mut self, wall_us: u64, t: Target) {
        self.target = Some(t);
        self.heard_wall_us = Some(wall_us);
    }

    /// A setpoint refused at `wall_us`: the text to tell the operator, if one is due.
    pub fn refuse(&mut self, wall_us: u64, why: &Refusal) -> Option<String> {
        self.refused += 1;
        let due = self
            .told_wall_us
            .is_none_or(|t| wall_us.saturating_sub(t) >= 1_000_000);
        due.then(|| {
            self.told_wall_us = Some(wall_us);
            why.to_string()
        })
    }

    /// Whether the offboard signal is present at `wall_us`: a setpoint within `loss_t_us`.
    pub fn signal(&self, wall_us: u64, loss_t_us: u64) -> bool {
        matches!(self.heard_wall_us, Some(t) if wall_us.saturating_sub(t) <= loss_t_us)
    }
}

/// The failsafe action of COM_OBL_RC_ACT (PX4 `src/modules/commander/failsafe/failsafe.cpp`,
/// `fromOffboardLossActParam`: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold,
/// 6 Terminate, 7 Disarm; anything else Position). Altitude and Stabilized are modes this
/// vehicle does not fly: Position (a hold without sticks) stands in for them.
pub fn loss_action(com_obl_rc_act: i32) -> super::failsafe::Action {
    use super::failsafe::Action;
    match com_obl_rc_act {
        3 => Action::Rtl,
        4 => Action::Land,
        5 => Action::Hold,
        6 => Action::Terminate,
        7 => Action::Disarm,
        _ => Action::Position,
    }
}

#[cfg(test)]
#[allow(deprecated)] // the frames PX4 and MAVSDK use, deprecated in the spec
mod tests {
    use super::*;
    use crate::vehicle::failsafe::Action;
    use PositionTargetTypemask as M;

    const CTX: Context = Context {
        yaw_rad: 0.0,
        home: mission::PX4_SITL_HOME,
    };

    fn local(frame: MavFrame, mask: M) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vx: 0.5,
            vy: -0.5,
            vz: 0.25,
            afx: 0.1,
            afy: 0.2,
            afz: 0.3,
            yaw: 1.0,
            yaw_rate: 0.2,
            type_mask: mask,
            target_system: 1,
            target_component: 1,
            coordinate_frame: frame,
        }
    }

    /// MAVSDK's masks (`offboard_impl.cpp`): position + yaw, velocity + yaw, acceleration only.
    fn mask_pos_yaw() -> M {
        M::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    }
    fn mask_vel_yaw() -> M {
        M::POSITION_TARGET_TYPEMASK_X_IGNORE
            | M::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | M::POSITION_TARGET_TYPEMASK_Z_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    }

    #[test]
    fn every_ignore_bit_turns_its_field_off() {
        let t = from_local_ned(&local(MavFrame::MAV_FRAME_LOCAL_NED, mask_pos_yaw()), &CTX);
        assert_eq!(
            t,
            Ok(Target::Trajectory {
                pos_m: [Some(1.0), Some(2.0), Some(-3.0)],
                vel_m_s: [None; 3],
                acc_m_s2: [None; 3],
                yaw_rad: Some(1.0),
                yaw_rate_rad_s: None,
            })
        );
        let t = from_local_ned(&local(MavFrame::MAV_FRAME_LOCAL_NED, mask_vel_yaw()), &CTX);
        let Ok(Target::Trajectory { pos_m, vel_m_s, .. }) = t else {
            panic!("{t:?}")
        };
        assert_eq!(pos_m, [None; 3]);
        assert_eq!(vel_m_s, [Some(0.5), Some(-0.5), Some(0.25)]);
        // Nothing masked: position with velocity and acceleration feed-forward, yaw and rate.
        let t = from_local_ned(&local(MavFrame::MAV_FRAME_LOCAL_NED, M::empty()), &CTX);
        let Ok(Target::Trajectory {
            acc_m_s2,
            yaw_rate_rad_s,
            ..
        }) = t
        else {
            panic!("{t:?}")
        };
        assert_eq!(
            acc_m_s2,
            [
                Some(0.1f32 as f64),
                Some(0.2f32 as f64),
                Some(0.3f32 as f64)
            ]
        );
        assert_eq!(yaw_rate_rad_s, Some(0.2f32 as f64));
    }

    #[test]
    fn a_masked_nan_is_fine_and_an_unmasked_one_is_refused() {
        let mut m = local(MavFrame::MAV_FRAME_LOCAL_NED, mask_vel_yaw());
        m.x = f32::NAN;
        m.afz = f32::INFINITY;
        assert!(from_local_ned(&m, &CTX).is_ok());
        m.vy = f32::NAN;
        let e = from_local_ned(&m, &CTX).unwrap_err();
        assert_eq!(
            e.to_string(),
            "SET_POSITION_TARGET_LOCAL_NED invalid: vy is not finite"
        );
    }

    #[test]
    fn out_of_range_values_and_incomplete_or_empty_setpoints_are_refused() {
        let mut m = local(MavFrame::MAV_FRAME_LOCAL_NED, mask_pos_yaw());
        m.x = 20_000.0;
        assert!(matches!(
            from_local_ned(&m, &CTX),
            Err(Refusal::OutOfRange { field: "x", .. })
        ));
        let mut m = local(MavFrame::MAV_FRAME_LOCAL_NED, mask_vel_yaw());
        m.vx = 500.0;
        assert!(from_local_ned(&m, &CTX).is_err());
        // z only: x and y have nothing.
        let m = local(
            MavFrame::MAV_FRAME_LOCAL_NED,
            M::from_bits_truncate(0b1111_1111_1011),
        );
        assert!(matches!(
            from_local_ned(&m, &CTX),
            Err(Refusal::Incomplete { .. })
        ));
        // x without y (y has a velocity instead): PX4's x/y pairs.
        let m = local(
            MavFrame::MAV_FRAME_LOCAL_NED,
            M::POSITION_TARGET_TYPEMASK_Y_IGNORE | M::POSITION_TARGET_TYPEMASK_AX_IGNORE,
        );
        assert!(matches!(
            from_local_ned(&m, &CTX),
            Err(Refusal::Incomplete { .. })
        ));
        let all = M::from_bits_truncate(0x0FFF & !M::POSITION_TARGET_TYPEMASK_FORCE_SET.bits());
        let e = from_local_ned(&local(MavFrame::MAV_FRAME_LOCAL_NED, all), &CTX).unwrap_err();
        assert_eq!(e.to_string(), "SET_POSITION_TARGET_LOCAL_NED invalid");
        // Force instead of acceleration: PX4 refuses it.
        let m = local(
            MavFrame::MAV_FRAME_LOCAL_NED,
            M::POSITION_TARGET_TYPEMASK_FORCE_SET,
        );
        assert_eq!(
            from_local_ned(&m, &CTX).unwrap_err().to_string(),
            "SET_POSITION_TARGET_LOCAL_NED force not supported"
        );
    }

    #[test]
    fn body_ned_rotates_velocity_by_the_heading_and_drops_the_position() {
        let ctx = Context {
            yaw_rad: std::f64::consts::FRAC_PI_2,
            ..CTX
        };
        // 1 m/s forward and 0.5 m/s down while heading east: east at 1 m/s.
        let mut m = local(MavFrame::MAV_FRAME_BODY_NED, M::empty());
        (m.vx, m.vy, m.vz) = (1.0, 0.0, 0.5);
        let Ok(Target::Trajectory {
            pos_m,
            vel_m_s,
            acc_m_s2,
            ..
        }) = from_local_ned(&m, &ctx)
        else {
            panic!()
        };
        assert_eq!(pos_m, [None; 3]);
        let v = vel_m_s.map(Option::unwrap);
        assert!(
            v[0].abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12 && v[2] == 0.5,
            "{v:?}"
        );
        // The acceleration turns with it (afx 0.1, afy 0.2: north -0.2, east 0.1).
        let a = acc_m_s2.map(Option::unwrap);
        assert!(
            (a[0] + 0.2).abs() < 1e-6 && (a[1] - 0.1).abs() < 1e-6,
            "{a:?}"
        );
        // A position alone in the body frame is nothing.
        let m = local(MavFrame::MAV_FRAME_BODY_NED, mask_pos_yaw());
        assert!(matches!(
            from_local_ned(&m, &ctx),
            Err(Refusal::NothingSet { .. })
        ));
    }

    #[test]
    fn frames_px4_does_not_take_are_refused_with_its_words() {
        for f in [
            MavFrame::MAV_FRAME_BODY_FRD,
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
            MavFrame::MAV_FRAME_BODY_OFFSET_NED,
            MavFrame::MAV_FRAME_GLOBAL,
        ] {
            let e = from_local_ned(&local(f, mask_vel_yaw()), &CTX).unwrap_err();
            assert_eq!(
                e.to_string(),
                format!(
                    "SET_POSITION_TARGET_LOCAL_NED coordinate frame {} unsupported",
                    f as u8
                )
            );
        }
    }

    fn global(frame: MavFrame, alt: f32) -> SET_POSITION_TARGET_GLOBAL_INT_DATA {
        let h = CTX.home;
        // 10 m north of home (1 degree of latitude is about 111.2 km).
        SET_POSITION_TARGET_GLOBAL_INT_DATA {
            time_boot_ms: 0,
            lat_int: ((h.lat_deg + 10.0 / 111_195.0) * 1e7).round() as i32,
            lon_int: (h.lon_deg * 1e7).round() as i32,
            alt,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: mask_pos_yaw(),
            target_system: 1,
            target_component: 1,
            coordinate_frame: frame,
        }
    }

    #[test]
    fn global_int_converts_around_home_with_each_altitude_reference() {
        let h = CTX.home;
        let cases = [
            (MavFrame::MAV_FRAME_GLOBAL_INT, (h.alt_m + 5.0) as f32),
            (MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 5.0),
            (MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 5.0),
        ];
        for (frame, alt) in cases {
            let Ok(Target::Trajectory { pos_m, .. }) = from_global_int(&global(frame, alt), &CTX)
            else {
                panic!("{frame:?}")
            };
            let p = pos_m.map(Option::unwrap);
            assert!(
                (p[0] - 10.0).abs() < 0.05 && p[1].abs() < 0.05,
                "{frame:?} {p:?}"
            );
            assert!(
                (p[2] + 5.0).abs() < 0.01,
                "{frame:?}: 5 m up is z -5, got {}",
                p[2]
            );
        }
        let e = from_global_int(&global(MavFrame::MAV_FRAME_LOCAL_NED, 5.0), &CTX).unwrap_err();
        assert_eq!(
            e.to_string(),
            "SET_POSITION_TARGET_GLOBAL_INT coordinate frame 1 unsupported"
        );
        // A latitude beyond the pole, and a point 100 km away.
        let mut m = global(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 5.0);
        m.lat_int = 950_000_000;
        assert!(matches!(
            from_global_int(&m, &CTX),
            Err(Refusal::LatLon { .. })
        ));
        m.lat_int = ((h.lat_deg + 1.0) * 1e7) as i32;
        assert!(matches!(
            from_global_int(&m, &CTX),
            Err(Refusal::OutOfRange { .. })
        ));
    }

    fn attitude(mask: AttitudeTargetTypemask) -> SET_ATTITUDE_TARGET_DATA {
        SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: 0,
            q: [1.0, 0.0, 0.0, 0.0],
            body_roll_rate: 0.1,
            body_pitch_rate: -0.1,
            body_yaw_rate: 0.3,
            thrust: 0.6,
            target_system: 1,
            target_component: 1,
            type_mask: mask,
            thrust_body: [0.0, 0.0, -0.4],
        }
    }

    #[test]
    fn attitude_target_is_an_attitude_or_else_rates_with_thrust() {
        use AttitudeTargetTypemask as A;
        let rates_off = A::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | A::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | A::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE;
        // MAVSDK's set_attitude: rates ignored.
        assert_eq!(
            from_attitude_target(&attitude(rates_off)),
            Ok(Target::Attitude {
                q: UnitQuaternion::identity(),
                thrust: Some(0.6f32 as f64),
            })
        );
        // MAVSDK's set_attitude_rate: attitude ignored.
        let t = from_attitude_target(&attitude(A::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE));
        assert_eq!(
            t,
            Ok(Target::Rates {
                rates_rad_s: [
                    Some(0.1f32 as f64),
                    Some(-0.1f32 as f64),
                    Some(0.3f32 as f64)
                ],
                thrust: Some(0.6f32 as f64),
            })
        );
        // The body thrust vector when asked for (up is -z), none when ignored.
        let t = from_attitude_target(&attitude(
            rates_off | A::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
        ));
        assert!(
            matches!(t, Ok(Target::Attitude { thrust: Some(x), .. }) if (x - 0.4).abs() < 1e-6)
        );
        let t = from_attitude_target(&attitude(
            rates_off | A::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE,
        ));
        assert!(matches!(t, Ok(Target::Attitude { thrust: None, .. })));
        // Nothing, a zero quaternion, a thrust out of range: refused.
        let none = rates_off | A::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE;
        assert_eq!(
            from_attitude_target(&attitude(none))
                .unwrap_err()
                .to_string(),
            "SET_ATTITUDE_TARGET invalid"
        );
        let mut m = attitude(rates_off);
        m.q = [0.0; 4];
        assert!(matches!(
            from_attitude_target(&m),
            Err(Refusal::Quaternion(_))
        ));
        let mut m = attitude(rates_off);
        m.thrust = 1.5;
        assert!(matches!(from_attitude_target(&m), Err(Refusal::Thrust(_))));
        let mut m = attitude(A::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE);
        m.body_roll_rate = f32::NAN;
        assert!(matches!(
            from_attitude_target(&m),
            Err(Refusal::NotFinite { .. })
        ));
    }

    #[test]
    fn the_signal_lasts_com_of_loss_t_and_refusals_are_told_once_a_second() {
        let mut o = Offboard::default();
        assert!(!o.signal(0, 1_000_000));
        o.accept(
            5_000_000,
            Target::Rates {
                rates_rad_s: [Some(0.0); 3],
                thrust: Some(0.5),
            },
        );
        assert!(o.signal(5_900_000, 1_000_000));
        assert!(o.signal(6_000_000, 1_000_000));
        assert!(!o.signal(6_000_001, 1_000_000));
        let r = Refusal::NothingSet { msg: LOCAL };
        assert!(o.refuse(7_000_000, &r).is_some());
        assert!(o.refuse(7_500_000, &r).is_none());
        assert!(o.refuse(8_000_000, &r).is_some());
        assert_eq!(o.refused, 3);
    }

    #[test]
    fn loss_actions_are_px4s() {
        assert_eq!(loss_action(0), Action::Position);
        assert_eq!(loss_action(1), Action::Position);
        assert_eq!(loss_action(2), Action::Position);
        assert_eq!(loss_action(3), Action::Rtl);
        assert_eq!(loss_action(4), Action::Land);
        assert_eq!(loss_action(5), Action::Hold);
        assert_eq!(loss_action(6), Action::Terminate);
        assert_eq!(loss_action(7), Action::Disarm);
    }

    fn finite_within(v: &[Option<f64>; 3], limit: f64) -> bool {
        v.iter()
            .flatten()
            .all(|x| x.is_finite() && x.abs() <= limit)
    }

    /// Any accepted target holds only finite values within the bounds (the body frame's
    /// rotation may lift a horizontal component to sqrt(2) of its bound).
    fn bounded(t: &Target) -> bool {
        let r2 = std::f64::consts::SQRT_2 * (1.0 + 1e-9);
        match t {
            Target::Trajectory {
                pos_m,
                vel_m_s,
                acc_m_s2,
                yaw_rad,
                yaw_rate_rad_s,
            } => {
                finite_within(pos_m, MAX_DISTANCE_M)
                    && finite_within(vel_m_s, MAX_SPEED_M_S * r2)
                    && finite_within(acc_m_s2, MAX_ACCEL_M_S2 * r2)
                    && yaw_rad.is_none_or(|y| y.abs() <= std::f64::consts::PI)
                    && yaw_rate_rad_s.is_none_or(|r| r.abs() <= MAX_RATE_RAD_S)
            }
            Target::Attitude { q, thrust } => {
                q.coords.iter().all(|c| c.is_finite())
                    && (q.norm() - 1.0).abs() < 1e-9
                    && thrust.is_none_or(|t| (0.0..=1.0).contains(&t))
            }
            Target::Rates {
                rates_rad_s,
                thrust,
            } => {
                finite_within(rates_rad_s, MAX_RATE_RAD_S)
                    && thrust.is_none_or(|t| (0.0..=1.0).contains(&t))
            }
        }
    }

    const FRAMES: [MavFrame; 6] = [
        MavFrame::MAV_FRAME_LOCAL_NED,
        MavFrame::MAV_FRAME_BODY_NED,
        MavFrame::MAV_FRAME_GLOBAL_INT,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
        MavFrame::MAV_FRAME_BODY_FRD,
    ];

    proptest::proptest! {
        /// Whatever the bits of every field, the mask and the frame: no panic, and what is
        /// accepted is finite and bounded.
        #[test]
        fn any_setpoint_is_refused_or_bounded(
            bits in proptest::collection::vec(proptest::num::u32::ANY, 14),
            mask in proptest::num::u16::ANY,
            frame in 0usize..6,
            yaw in -10.0f64..10.0,
        ) {
            let f = |i: usize| f32::from_bits(bits[i]);
            let ctx = Context { yaw_rad: yaw, ..CTX };
            let mask = M::from_bits_truncate(mask);
            let l = SET_POSITION_TARGET_LOCAL_NED_DATA {
                x: f(0), y: f(1), z: f(2), vx: f(3), vy: f(4), vz: f(5),
                afx: f(6), afy: f(7), afz: f(8), yaw: f(9), yaw_rate: f(10),
                ..local(FRAMES[frame], mask)
            };
            if let Ok(t) = from_local_ned(&l, &ctx) {
                proptest::prop_assert!(bounded(&t), "{t:?}");
            }
            let g = SET_POSITION_TARGET_GLOBAL_INT_DATA {
                lat_int: bits[0] as i32, lon_int: bits[1] as i32, alt: f(2),
                vx: f(3), vy: f(4), vz: f(5), afx: f(6), afy: f(7), afz: f(8),
                yaw: f(9), yaw_rate: f(10), type_mask: mask,
                ..global(FRAMES[frame], 0.0)
            };
            if let Ok(t) = from_global_int(&g, &ctx) {
                proptest::prop_assert!(bounded(&t), "{t:?}");
            }
            let a = SET_ATTITUDE_TARGET_DATA {
                q: [f(0), f(1), f(2), f(3)],
                body_roll_rate: f(4), body_pitch_rate: f(5), body_yaw_rate: f(6),
                thrust: f(7), thrust_body: [f(8), f(9), f(10)],
                type_mask: AttitudeTargetTypemask::from_bits_truncate(bits[11] as u8),
                ..attitude(AttitudeTargetTypemask::empty())
            };
            if let Ok(t) = from_attitude_target(&a) {
                proptest::prop_assert!(bounded(&t), "{t:?}");
            }
        }

        /// BODY_NED turns a velocity by the heading: its horizontal speed and its vertical
        /// part are kept.
        #[test]
        fn the_body_frame_keeps_speeds(
            vx in -50.0f32..50.0, vy in -50.0f32..50.0, vz in -50.0f32..50.0,
            yaw in -10.0f64..10.0,
        ) {
            let mut m = local(MavFrame::MAV_FRAME_BODY_NED, mask_vel_yaw());
            (m.vx, m.vy, m.vz) = (vx, vy, vz);
            let ctx = Context { yaw_rad: yaw, ..CTX };
            let Ok(Target::Trajectory { vel_m_s, .. }) = from_local_ned(&m, &ctx) else {
                return Err(proptest::test_runner::TestCaseError::fail("refused"));
            };
            let v = vel_m_s.map(Option::unwrap);
            let h = f64::from(vx).hypot(f64::from(vy));
            proptest::prop_assert!((v[0].hypot(v[1]) - h).abs() < 1e-9 * (1.0 + h));
            proptest::prop_assert_eq!(v[2], f64::from(vz));
        }
    }

    #[test]
    fn wrap_pi_wraps() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) + std::f64::consts::PI).abs() < 1e-12);
        assert_eq!(wrap_pi(0.5), 0.5);
    }
}
