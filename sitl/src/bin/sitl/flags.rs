//! Parsers for the numeric flags: every value out of its range is refused by clap with the
//! flag's name and the range, instead of being clamped or taken silently (issue 16: a
//! physics rate of 0 ran at 50 Hz, a control rate of 0 at 1 kHz, `--duration-s nan` stopped
//! at once and `--udp 0` sent the GCS link to port 0).

/// Physics rate range (Hz): what the vehicle's fixed step supports (`Vehicle::new` clamps to
/// it). PX4 SITL's simulators step at 250 Hz-1 kHz; below 50 Hz RK4 does not resolve the
/// motors (tau 15 ms in the Crazyflie preset) and above 10 kHz the step is under 100 us.
pub const PHYSICS_RATE_HZ: std::ops::RangeInclusive<i64> = 50..=10_000;
/// Policy-link rate range (Hz): a state at least once a second (the autopilot's own lost-link
/// timeout is 1 s) and at most 1 kHz, the highest HIL_STATE_QUATERNION rate the vehicle
/// streams (`control_period_us` clamps to it); it may not exceed the physics rate either.
pub const CONTROL_RATE_HZ: std::ops::RangeInclusive<i64> = 1..=1_000;
/// Longest `--duration-s` (s): 10^7 s is 116 days of simulated time, far beyond any battery;
/// a larger value is a typo, and the simulated clock counts microseconds in a u64.
pub const MAX_DURATION_S: f64 = 1e7;

/// A UDP port to send to or listen on: 0 is no port (the OS would pick one at random).
pub fn port(s: &str) -> Result<u16, String> {
    match s.parse::<u16>() {
        Ok(0) => Err("0 is not a port: expected 1 to 65535".into()),
        Ok(p) => Ok(p),
        Err(e) => Err(format!("{e}: expected a port, 1 to 65535")),
    }
}

/// A positive, finite number of seconds up to [`MAX_DURATION_S`].
pub fn duration_s(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}: expected seconds"))?;
    if v.is_finite() && v > 0.0 && v <= MAX_DURATION_S {
        Ok(v)
    } else {
        Err(format!(
            "{s} is not a duration: expected seconds in (0, {MAX_DURATION_S:e}]"
        ))
    }
}

/// A finite number in `(0, max]`, for the bench's step and measuring time.
pub fn positive_up_to(s: &str, max: f64) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}: expected a number"))?;
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(v)
    } else {
        Err(format!("{s}: expected a number in (0, {max}]"))
    }
}

/// `--wind SPEED[,FROM_DEG[,TURBULENCE]]` (`physics::WindConfig::parse`).
pub fn wind(s: &str) -> Result<sitl::physics::WindConfig, String> {
    sitl::physics::WindConfig::parse(s)
}

/// `--perturb KEY=FACTOR,...` (`physics::ModelScale::parse`).
pub fn perturb(s: &str) -> Result<sitl::physics::ModelScale, String> {
    sitl::physics::ModelScale::parse(s)
}

/// Longest actuator latency, ms (design choice: a link slower than half a second is lost, the
/// vehicle's offboard-loss timeout is 0.5-1 s).
pub const MAX_LATENCY_MS: f64 = 500.0;

/// `--latency-ms`: a finite number of milliseconds in `[0, MAX_LATENCY_MS]`.
pub fn latency_ms(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e| format!("{e}: expected milliseconds"))?;
    if v.is_finite() && (0.0..=MAX_LATENCY_MS).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "{s}: expected milliseconds in [0, {MAX_LATENCY_MS}]"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn udp_port_zero_is_refused() {
        assert!(port("0").is_err());
        assert!(port("-1").is_err());
        assert!(port("65536").is_err());
        assert_eq!(port("14550"), Ok(14550));
    }

    #[test]
    fn latency_wind_perturb_are_checked() {
        for bad in ["-1", "nan", "501", "x"] {
            assert!(latency_ms(bad).is_err(), "{bad}");
        }
        assert_eq!(latency_ms("20"), Ok(20.0));
        assert!(wind("5,90,moderate").is_ok());
        assert!(wind("50").is_err());
        assert!(perturb("mass=1.2").is_ok());
        assert!(perturb("mass=-1").is_err());
    }

    #[test]
    fn duration_nan_negative_infinite_is_refused() {
        for bad in ["nan", "NaN", "-1", "0", "inf", "-inf", "1e300", "x"] {
            assert!(duration_s(bad).is_err(), "{bad}");
        }
        assert_eq!(duration_s("2.5"), Ok(2.5));
    }
}
