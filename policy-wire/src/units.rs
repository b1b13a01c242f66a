//! The integer units of the policy link's messages (MAVLink common.xml field units): degE7
//! (degrees * 1e7), mm, cm/s and mG (milli standard gravity), and back to SI.
//!
//! Encoders round to the nearest step and saturate at the field's range; a non-finite value
//! is sent as 0. Decoders are exact conversions of the integer (`f64::from(x) * step`).
//! Quantisation (half a step, within range): degE7 5e-8 deg (at most 5.6 mm on the ground),
//! 0.5 mm, 0.5 cm/s, 0.5 mG (4.9e-3 m/s^2).

/// Standard gravity, m/s^2: the "G" of MAVLink's mG fields (CGPM 1901, the conventional value
/// 9.80665; the same constant as sitl's `physics::preset::GRAVITY_M_S2`).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// Degrees as degE7 (`lat`/`lon` of HIL_STATE_QUATERNION, HOME_POSITION, GLOBAL_POSITION_INT),
/// saturating. Rounds as [`mission::items::deg_to_e7`] does (the mission items' conversion);
/// only its out-of-range case differs: saturation here, where that one refuses.
pub fn deg_to_e7(deg: f64) -> i32 {
    mission::items::deg_to_e7(deg).unwrap_or(if deg.is_nan() {
        0
    } else if deg > 0.0 {
        i32::MAX
    } else {
        i32::MIN
    })
}

/// degE7 as degrees.
pub fn e7_to_deg(e7: i32) -> f64 {
    f64::from(e7) * 1e-7
}

/// Metres as mm (`alt` fields), saturating (`as` saturates; NaN gives 0).
pub fn m_to_mm(m: f64) -> i32 {
    (m * 1000.0).round() as i32
}

/// mm as metres.
pub fn mm_to_m(mm: i32) -> f64 {
    f64::from(mm) * 1e-3
}

/// m/s as cm/s in an int16 field (`vx`, `vy`, `vz`), saturating; non-finite gives 0.
pub fn m_s_to_cm_s(v_m_s: f64) -> i16 {
    sat_i16(v_m_s * 100.0)
}

/// cm/s as m/s.
pub fn cm_s_to_m_s(v_cm_s: i16) -> f64 {
    f64::from(v_cm_s) * 0.01
}

/// A speed (>= 0) as cm/s in a uint16 field (`ind_airspeed`, `true_airspeed`), clamped to
/// [0, 65534] (65535 is "unknown" in several MAVLink messages); NaN gives 0.
pub fn speed_to_cm_s_u16(speed_m_s: f64) -> u16 {
    (speed_m_s * 100.0).round().clamp(0.0, 65534.0) as u16
}

/// m/s^2 as mG in an int16 field (`xacc`, `yacc`, `zacc`), saturating; non-finite gives 0.
pub fn m_s2_to_mg(a_m_s2: f64) -> i16 {
    sat_i16(a_m_s2 / STANDARD_GRAVITY_M_S2 * 1000.0)
}

/// mG as m/s^2.
pub fn mg_to_m_s2(mg: i16) -> f64 {
    f64::from(mg) * 1e-3 * STANDARD_GRAVITY_M_S2
}

/// `v` rounded into an int16, saturating; non-finite gives 0.
pub fn sat_i16(v: f64) -> i16 {
    if v.is_finite() {
        v.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn saturation_and_non_finite() {
        assert_eq!(deg_to_e7(1e9), i32::MAX);
        assert_eq!(deg_to_e7(-1e9), i32::MIN);
        assert_eq!(deg_to_e7(f64::INFINITY), i32::MAX);
        assert_eq!(deg_to_e7(f64::NEG_INFINITY), i32::MIN);
        assert_eq!(deg_to_e7(f64::NAN), 0);
        assert_eq!(m_to_mm(f64::NAN), 0);
        assert_eq!(m_to_mm(1e12), i32::MAX);
        assert_eq!(m_s_to_cm_s(1e6), i16::MAX);
        assert_eq!(m_s_to_cm_s(-1e6), i16::MIN);
        assert_eq!(m_s_to_cm_s(f64::NAN), 0);
        assert_eq!(speed_to_cm_s_u16(1e9), 65534);
        assert_eq!(speed_to_cm_s_u16(f64::NAN), 0);
        assert_eq!(m_s2_to_mg(f64::INFINITY), 0);
        assert_eq!(m_s2_to_mg(-STANDARD_GRAVITY_M_S2), -1000);
    }

    #[test]
    fn deg_to_e7_is_the_clamping_one_of_the_old_encoders() {
        // The encoders of sitl's telemetry used `(deg * 1e7).round().clamp(..) as i32`.
        let old = |d: f64| (d * 1e7).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32;
        for d in [
            0.0,
            -0.0,
            47.397742,
            8.545594,
            -179.99999995,
            214.7483647,
            214.7483648,
            1e300,
        ] {
            assert_eq!(deg_to_e7(d), old(d), "{d}");
            assert_eq!(deg_to_e7(-d), old(-d), "{d}");
        }
    }

    proptest! {
        #[test]
        fn round_trips_are_within_half_a_step(
            deg in -180.0f64..180.0, m in -1e5f64..1e5, v in -327.0f64..327.0,
            a in -300.0f64..300.0,
        ) {
            prop_assert!((e7_to_deg(deg_to_e7(deg)) - deg).abs() <= 0.5e-7 + 1e-12);
            prop_assert!((mm_to_m(m_to_mm(m)) - m).abs() <= 0.5e-3 + 1e-9);
            prop_assert!((cm_s_to_m_s(m_s_to_cm_s(v)) - v).abs() <= 0.5e-2 + 1e-12);
            prop_assert!((mg_to_m_s2(m_s2_to_mg(a)) - a).abs()
                <= 0.5e-3 * STANDARD_GRAVITY_M_S2 + 1e-9);
        }

        #[test]
        fn integers_survive_decode_then_encode(e7 in proptest::num::i32::ANY,
                                               mm in proptest::num::i32::ANY,
                                               cm in proptest::num::i16::ANY,
                                               mg in proptest::num::i16::ANY) {
            prop_assert_eq!(deg_to_e7(e7_to_deg(e7)), e7);
            prop_assert_eq!(m_to_mm(mm_to_m(mm)), mm);
            prop_assert_eq!(m_s_to_cm_s(cm_s_to_m_s(cm)), cm);
            prop_assert_eq!(m_s2_to_mg(mg_to_m_s2(mg)), mg);
        }
    }
}
