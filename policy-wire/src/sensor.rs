//! HIL_SENSOR: the raw sensor readings sent beside each state (IMU, magnetometer,
//! barometer). All fields are f32 in SI units except `abs_pressure`, which is hPa; every field
//! is marked updated (`fields_updated` all bits), `diff_pressure` is 0 (no airspeed sensor),
//! `id` 0 (the first IMU). Quantisation: f32 rounding (relative 2^-24).

use mavlink::dialects::common::{HIL_SENSOR_DATA, HilSensorUpdatedFlags};

/// Pa per hPa (`abs_pressure` is in hPa, MAVLink common.xml).
const PA_PER_HPA: f64 = 100.0;

/// One HIL_SENSOR's readings, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorSample {
    /// The time stamp of the state it goes with, simulation us.
    pub time_us: u64,
    /// Specific force, body FRD, m/s^2.
    pub accel_frd_m_s2: [f64; 3],
    /// Angular rate, body FRD, rad/s.
    pub gyro_frd_rad_s: [f64; 3],
    /// Magnetic field, body FRD, gauss.
    pub mag_frd_gauss: [f64; 3],
    /// Absolute pressure, Pa.
    pub abs_pressure_pa: f64,
    /// Pressure altitude, m.
    pub pressure_alt_m: f64,
    /// Temperature, degrees Celsius.
    pub temperature_c: f64,
}

/// The message for `s`.
pub fn encode(s: &SensorSample) -> HIL_SENSOR_DATA {
    let [ax, ay, az] = s.accel_frd_m_s2.map(|x| x as f32);
    let [gx, gy, gz] = s.gyro_frd_rad_s.map(|x| x as f32);
    let [mx, my, mz] = s.mag_frd_gauss.map(|x| x as f32);
    HIL_SENSOR_DATA {
        time_usec: s.time_us,
        xacc: ax,
        yacc: ay,
        zacc: az,
        xgyro: gx,
        ygyro: gy,
        zgyro: gz,
        xmag: mx,
        ymag: my,
        zmag: mz,
        abs_pressure: (s.abs_pressure_pa / PA_PER_HPA) as f32,
        diff_pressure: 0.0,
        pressure_alt: s.pressure_alt_m as f32,
        temperature: s.temperature_c as f32,
        fields_updated: HilSensorUpdatedFlags::all(),
        id: 0,
    }
}

/// The readings `m` carries (all fields, whatever `fields_updated` says).
pub fn decode(m: &HIL_SENSOR_DATA) -> SensorSample {
    SensorSample {
        time_us: m.time_usec,
        accel_frd_m_s2: [m.xacc, m.yacc, m.zacc].map(f64::from),
        gyro_frd_rad_s: [m.xgyro, m.ygyro, m.zgyro].map(f64::from),
        mag_frd_gauss: [m.xmag, m.ymag, m.zmag].map(f64::from),
        abs_pressure_pa: f64::from(m.abs_pressure) * PA_PER_HPA,
        pressure_alt_m: f64::from(m.pressure_alt),
        temperature_c: f64::from(m.temperature),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rel_ok(a: f64, b: f64) -> bool {
        // f32 rounding of the value, and for the pressure also of the hPa quotient.
        (a - b).abs() <= b.abs() * 2f64.powi(-23)
    }

    #[test]
    fn pressure_is_sent_in_hpa() {
        let m = encode(&SensorSample {
            abs_pressure_pa: 101_325.0,
            ..Default::default()
        });
        assert_eq!(m.abs_pressure, 1013.25);
        assert_eq!(m.fields_updated, HilSensorUpdatedFlags::all());
    }

    proptest! {
        #[test]
        fn encode_decode_within_f32_and_decode_encode_decode_exact(
            t in proptest::num::u64::ANY,
            a in [-200.0f64..200.0, -200.0f64..200.0, -200.0f64..200.0],
            g in [-40.0f64..40.0, -40.0f64..40.0, -40.0f64..40.0],
            mag in [-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0],
            p in 10_000.0f64..120_000.0, alt in -500.0f64..9000.0, temp in -60.0f64..60.0,
        ) {
            let s = SensorSample {
                time_us: t, accel_frd_m_s2: a, gyro_frd_rad_s: g, mag_frd_gauss: mag,
                abs_pressure_pa: p, pressure_alt_m: alt, temperature_c: temp,
            };
            let d = decode(&encode(&s));
            prop_assert_eq!(d.time_us, t);
            for i in 0..3 {
                prop_assert!(rel_ok(d.accel_frd_m_s2[i], a[i]));
                prop_assert!(rel_ok(d.gyro_frd_rad_s[i], g[i]));
                prop_assert!(rel_ok(d.mag_frd_gauss[i], mag[i]));
            }
            prop_assert!(rel_ok(d.abs_pressure_pa, p));
            prop_assert!(rel_ok(d.pressure_alt_m, alt));
            prop_assert!(rel_ok(d.temperature_c, temp));
            prop_assert_eq!(decode(&encode(&d)), d);
        }
    }
}
