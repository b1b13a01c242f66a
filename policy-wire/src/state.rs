//! HIL_STATE_QUATERNION: the vehicle's state as the policy sees it, one message per control
//! tick, positions and velocities in MAVLink's integer units around the vehicle's home.
//!
//! Fields (MAVLink common.xml, units of [`crate::units`]): `attitude_quaternion` body FRD to
//! NED (w, x, y, z) as f32, body rates rad/s FRD as f32, `lat`/`lon` degE7 and `alt` mm AMSL of
//! the position (local NED around home through `mission::Geo`, PX4's map projection),
//! `vx`/`vy`/`vz` cm/s NED, `ind_airspeed` = `true_airspeed` = |velocity| in cm/s (no wind),
//! `xacc`/`yacc`/`zacc` the specific force in mG, body FRD.
//!
//! Quantisation of [`quantise`] (encode then decode), per component, within the fields'
//! ranges: attitude and rates: f32 rounding (relative 2^-24); position: 0.5 mm down, at most
//! 5.6 mm north and east (half a degE7 step on the sphere of `mission::EARTH_RADIUS_M`);
//! velocity 0.005 m/s; specific force 0.5 mG. Out of range: velocities saturate at
//! +-327.67 m/s, specific force at +-32.767 g; non-finite values are sent as 0.

use mavlink::dialects::common::HIL_STATE_QUATERNION_DATA;
use mission::Geo;
use nalgebra::Vector3;

use crate::units::{
    cm_s_to_m_s, deg_to_e7, e7_to_deg, m_s_to_cm_s, m_s2_to_mg, m_to_mm, mg_to_m_s2, mm_to_m,
    speed_to_cm_s_u16,
};

/// The vehicle's state carried by one HIL_STATE_QUATERNION, in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleState {
    /// The state's time stamp (`time_usec`), simulation us; the command answering it echoes it.
    pub time_us: u64,
    /// Attitude, body FRD to NED, (w, x, y, z).
    pub q_wxyz: [f64; 4],
    /// Body rates, FRD, rad/s.
    pub omega_frd_rad_s: [f64; 3],
    /// Position, local NED around home, m.
    pub pos_ned_m: [f64; 3],
    /// Velocity, NED, m/s.
    pub vel_ned_m_s: [f64; 3],
    /// Specific force (what an accelerometer reads), body FRD, m/s^2.
    pub specific_force_frd_m_s2: [f64; 3],
}

/// The message for `s`, positions around `home`.
pub fn encode(home: &Geo, s: &VehicleState) -> HIL_STATE_QUATERNION_DATA {
    let g = home.from_ned(&Vector3::from(s.pos_ned_m));
    let v = Vector3::from(s.vel_ned_m_s);
    let speed = speed_to_cm_s_u16(v.norm());
    let [fx, fy, fz] = s.specific_force_frd_m_s2;
    HIL_STATE_QUATERNION_DATA {
        time_usec: s.time_us,
        attitude_quaternion: s.q_wxyz.map(|c| c as f32),
        rollspeed: s.omega_frd_rad_s[0] as f32,
        pitchspeed: s.omega_frd_rad_s[1] as f32,
        yawspeed: s.omega_frd_rad_s[2] as f32,
        lat: deg_to_e7(g.lat_deg),
        lon: deg_to_e7(g.lon_deg),
        alt: m_to_mm(g.alt_m),
        vx: m_s_to_cm_s(v.x),
        vy: m_s_to_cm_s(v.y),
        vz: m_s_to_cm_s(v.z),
        ind_airspeed: speed,
        true_airspeed: speed,
        xacc: m_s2_to_mg(fx),
        yacc: m_s2_to_mg(fy),
        zacc: m_s2_to_mg(fz),
    }
}

/// The state `m` carries, positions in local NED around `home`. Total: any message decodes
/// (a position far from home decodes to a far position; the caller judges it).
pub fn decode(home: &Geo, m: &HIL_STATE_QUATERNION_DATA) -> VehicleState {
    let here = Geo::new(e7_to_deg(m.lat), e7_to_deg(m.lon), mm_to_m(m.alt));
    let p = home.to_ned(&here);
    VehicleState {
        time_us: m.time_usec,
        q_wxyz: m.attitude_quaternion.map(f64::from),
        omega_frd_rad_s: [
            f64::from(m.rollspeed),
            f64::from(m.pitchspeed),
            f64::from(m.yawspeed),
        ],
        pos_ned_m: [p.x, p.y, p.z],
        vel_ned_m_s: [cm_s_to_m_s(m.vx), cm_s_to_m_s(m.vy), cm_s_to_m_s(m.vz)],
        specific_force_frd_m_s2: [mg_to_m_s2(m.xacc), mg_to_m_s2(m.yacc), mg_to_m_s2(m.zacc)],
    }
}

/// `s` as the other end of the link sees it: [`encode`] then [`decode`] around `home`, so that
/// a user without a link (training's environment) observes exactly what the autopilot would
/// observe of the same state. The quantisation is the module's (see the module docs);
/// quantising twice gives the same state as once.
pub fn quantise(home: &Geo, s: &VehicleState) -> VehicleState {
    decode(home, &encode(home, s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::STANDARD_GRAVITY_M_S2;
    use mission::{EARTH_RADIUS_M, PX4_SITL_HOME};
    use proptest::prelude::*;

    /// Half a degE7 step on the sphere, m.
    const HALF_E7_M: f64 = 0.5e-7 * EARTH_RADIUS_M * std::f64::consts::PI / 180.0;

    fn state() -> impl Strategy<Value = VehicleState> {
        let v3 = |r: f64| [-r..r, -r..r, -r..r];
        (
            proptest::num::u64::ANY,
            [-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0],
            v3(30.0),
            v3(2000.0),
            v3(100.0),
            v3(150.0),
        )
            .prop_map(|(t, q, w, p, v, f)| VehicleState {
                time_us: t,
                q_wxyz: q,
                omega_frd_rad_s: w,
                pos_ned_m: p,
                vel_ned_m_s: v,
                specific_force_frd_m_s2: f,
            })
    }

    fn home() -> impl Strategy<Value = Geo> {
        (-80.0f64..80.0, -179.0f64..179.0, -100.0f64..3000.0)
            .prop_map(|(lat, lon, alt)| Geo::new(lat, lon, alt))
    }

    #[test]
    fn fields_and_units() {
        let home = PX4_SITL_HOME;
        let s = VehicleState {
            time_us: 42,
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            omega_frd_rad_s: [0.1, -0.2, 0.3],
            pos_ned_m: [0.0, 0.0, -10.0],
            vel_ned_m_s: [3.0, 4.0, 0.0],
            specific_force_frd_m_s2: [0.0, 0.0, -STANDARD_GRAVITY_M_S2],
        };
        let m = encode(&home, &s);
        assert_eq!(m.time_usec, 42);
        assert_eq!((m.lat, m.lon), (473977420, 85455940));
        assert_eq!(m.alt, 498_000);
        assert_eq!((m.vx, m.vy, m.vz), (300, 400, 0));
        assert_eq!((m.ind_airspeed, m.true_airspeed), (500, 500));
        assert_eq!((m.xacc, m.yacc, m.zacc), (0, 0, -1000));
        assert_eq!(m.rollspeed, 0.1f32);
        let d = decode(&home, &m);
        assert!((d.pos_ned_m[2] + 10.0).abs() < 1e-9);
        assert_eq!(d.vel_ned_m_s, [3.0, 4.0, 0.0]);
    }

    #[test]
    fn non_finite_and_out_of_range_are_sent_bounded() {
        let s = VehicleState {
            vel_ned_m_s: [f64::NAN, 1e6, -1e6],
            specific_force_frd_m_s2: [f64::INFINITY, 1e6, -1e6],
            ..Default::default()
        };
        let m = encode(&PX4_SITL_HOME, &s);
        assert_eq!((m.vx, m.vy, m.vz), (0, i16::MAX, i16::MIN));
        assert_eq!((m.xacc, m.yacc, m.zacc), (0, i16::MAX, i16::MIN));
        assert_eq!(m.ind_airspeed, 0); // |v| is NaN
    }

    proptest! {
        #[test]
        fn encode_decode_is_within_the_documented_quantisation(h in home(), s in state()) {
            let d = quantise(&h, &s);
            prop_assert_eq!(d.time_us, s.time_us);
            for i in 0..4 {
                prop_assert!((d.q_wxyz[i] - s.q_wxyz[i]).abs() <= s.q_wxyz[i].abs() * 2f64.powi(-24));
            }
            for i in 0..3 {
                prop_assert!((d.omega_frd_rad_s[i] - s.omega_frd_rad_s[i]).abs()
                    <= s.omega_frd_rad_s[i].abs() * 2f64.powi(-24));
                prop_assert!((d.vel_ned_m_s[i] - s.vel_ned_m_s[i]).abs() <= 0.005 + 1e-12);
                prop_assert!((d.specific_force_frd_m_s2[i] - s.specific_force_frd_m_s2[i]).abs()
                    <= 0.5e-3 * STANDARD_GRAVITY_M_S2 + 1e-9);
            }
            // North/east: half a step of latitude and of longitude (<= latitude's), plus the
            // projection's own round-trip error (1e-4 m in mission::geo's tests).
            let dn = d.pos_ned_m[0] - s.pos_ned_m[0];
            let de = d.pos_ned_m[1] - s.pos_ned_m[1];
            prop_assert!(dn.abs() <= HALF_E7_M * 1.01 + 1e-4, "north {dn}");
            prop_assert!(de.abs() <= HALF_E7_M * 1.01 + 1e-4, "east {de}");
            prop_assert!((d.pos_ned_m[2] - s.pos_ned_m[2]).abs() <= 0.5e-3 + 1e-9);
        }

        #[test]
        fn decode_encode_decode_is_exact(h in home(), s in state()) {
            let once = quantise(&h, &s);
            prop_assert_eq!(quantise(&h, &once), once);
            // And a message of the link survives decode then encode (ind_airspeed is derived
            // from the velocity, so the first decode-encode may move it by one cm/s).
            let m = encode(&h, &decode(&h, &encode(&h, &s)));
            prop_assert_eq!(encode(&h, &decode(&h, &m)), m);
        }
    }
}
