//! Land detector, after PX4's `MulticopterLandDetector`
//! (PX4-Autopilot `src/modules/land_detector/MulticopterLandDetector.cpp`): the vehicle is
//! landed when, for LNDMC_TRIG_TIME, it has ground contact (low thrust and small vertical
//! speed) and is still (small horizontal speed and rotation). It reads only what a real
//! flight controller estimates (velocities, body rates, its own thrust command), never the
//! simulator's contact flag.

/// Vertical speed below which ground contact is possible (m/s; PX4 LNDMC_Z_VEL_MAX 0.5).
pub const Z_VEL_MAX_M_S: f64 = 0.5;
/// Horizontal speed limit when landed (m/s; PX4 LNDMC_XY_VEL_MAX 1.5).
pub const XY_VEL_MAX_M_S: f64 = 1.5;
/// Rotation limit when landed (rad/s; PX4 LNDMC_ROT_MAX 20 deg/s).
pub const ROT_MAX_RAD_S: f64 = 20.0 * std::f64::consts::PI / 180.0;
/// Time all conditions must hold (s; PX4 LNDMC_TRIG_TIME 1.0).
pub const TRIG_TIME_S: f64 = 1.0;
/// Thrust below this fraction of hover thrust counts as "low thrust" (PX4 uses the
/// minimum-thrust flag of the position controller; 0.3 x hover is our stand-in).
pub const LOW_THRUST_OF_HOVER: f64 = 0.3;

/// One sample of what the detector looks at.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub armed: bool,
    /// Down speed (m/s, NED).
    pub vz_m_s: f64,
    pub v_xy_m_s: f64,
    pub rate_rad_s: f64,
    /// Collective thrust command over hover thrust.
    pub thrust_over_hover: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct LandDetector {
    landed: bool,
    since_s: Option<f64>,
}

impl Default for LandDetector {
    fn default() -> Self {
        LandDetector {
            landed: true,
            since_s: None,
        }
    }
}

impl LandDetector {
    /// Feeds one sample at time `t_s`; returns whether the vehicle is landed.
    pub fn update(&mut self, t_s: f64, s: &Sample) -> bool {
        if !s.armed {
            self.landed = true;
            self.since_s = None;
            return true;
        }
        let low_thrust = s.thrust_over_hover < LOW_THRUST_OF_HOVER;
        let still = s.vz_m_s.abs() < Z_VEL_MAX_M_S
            && s.v_xy_m_s < XY_VEL_MAX_M_S
            && s.rate_rad_s < ROT_MAX_RAD_S;
        if self.landed {
            // Take-off: thrust above the low-thrust band, as PX4 leaves "landed" when the
            // position controller asks for thrust.
            if !low_thrust {
                self.landed = false;
                self.since_s = None;
            }
        } else if low_thrust && still {
            let since = *self.since_s.get_or_insert(t_s);
            if t_s - since >= TRIG_TIME_S {
                self.landed = true;
            }
        } else {
            self.since_s = None;
        }
        self.landed
    }

    pub fn landed(&self) -> bool {
        self.landed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(thrust: f64, vz: f64) -> Sample {
        Sample {
            armed: true,
            vz_m_s: vz,
            v_xy_m_s: 0.0,
            rate_rad_s: 0.0,
            thrust_over_hover: thrust,
        }
    }

    #[test]
    fn takes_off_on_thrust_and_lands_after_trigger_time() {
        let mut d = LandDetector::default();
        assert!(d.update(0.0, &s(0.1, 0.0)));
        assert!(!d.update(0.1, &s(1.2, -0.5)));
        // Descending fast with low thrust: not landed.
        assert!(!d.update(1.0, &s(0.1, 1.0)));
        // Still and low thrust: landed only after TRIG_TIME_S.
        assert!(!d.update(2.0, &s(0.1, 0.0)));
        assert!(!d.update(2.99, &s(0.1, 0.0)));
        assert!(d.update(3.0, &s(0.1, 0.0)));
    }

    #[test]
    fn interruption_restarts_the_timer() {
        let mut d = LandDetector::default();
        d.update(0.0, &s(1.0, 0.0));
        d.update(1.0, &s(0.1, 0.0));
        d.update(1.5, &s(0.1, 0.8));
        assert!(!d.update(2.4, &s(0.1, 0.0)));
        assert!(d.update(3.4, &s(0.1, 0.0)));
    }

    #[test]
    fn disarmed_is_landed() {
        let mut d = LandDetector::default();
        d.update(0.0, &s(1.0, 0.0));
        let mut x = s(1.0, 0.0);
        x.armed = false;
        assert!(d.update(0.1, &x));
    }
}
