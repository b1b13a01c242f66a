//! The vehicle's side of the estimator (`vehicle::estimator`): each sensor sampled from the
//! true state at its own rate (`physics::sensors`, PX4 SITL's rates), GPS fixes delivered
//! after the receiver's latency, and the estimate kept as a [`State`] for the controllers.
//!
//! Sensor time runs [`BOOT_US`] ahead of simulation time: the vehicle boots and its estimator
//! aligns on the pad before simulation time 0 (PX4 SITL takes seconds to boot before a
//! ground station can arm it), so that a vehicle is ready to arm at time 0 as before.

use nalgebra::Vector3;

use super::Vehicle;
use crate::physics::sensors::{
    BARO_RATE_HZ, GPS_LATENCY_US, GPS_RATE_HZ, GpsSample, IMU_RATE_HZ, MAG_RATE_HZ,
};
use crate::physics::{GRAVITY_M_S2, State};
use crate::vehicle::estimator::{Estimate, NotAligned};

/// Time on the pad before simulation time 0, us: the alignment (1 s of IMU samples) plus
/// the first GPS fix and its latency, with margin.
pub(super) const BOOT_US: u64 = 2_000_000;

/// GPS fixes in flight between the receiver and the flight controller: the latency (110 ms)
/// is shorter than the fix interval (125 ms), so one is enough; two leave room.
pub(super) const GPS_QUEUE: usize = 2;

/// The sampling schedule and the latest samples.
#[derive(Debug, Clone)]
pub(super) struct SensorClock {
    next_imu_us: u64,
    next_mag_us: u64,
    next_baro_us: u64,
    next_gps_us: u64,
    /// GPS fixes measured but not yet delivered: (delivery time, fix).
    gps_queue: [Option<(u64, GpsSample)>; GPS_QUEUE],
    /// The newest GPS fix delivered (GPS_RAW_INT reports it).
    pub(super) gps_last: Option<GpsSample>,
    /// The true velocity at the previous IMU sample.
    imu_vel_ned_m_s: Option<Vector3<f64>>,
}

impl Default for SensorClock {
    fn default() -> Self {
        SensorClock {
            next_imu_us: 0,
            next_mag_us: 0,
            next_baro_us: 0,
            next_gps_us: 0,
            gps_queue: [None; GPS_QUEUE],
            gps_last: None,
            imu_vel_ned_m_s: None,
        }
    }
}

fn period_us(hz: u32) -> u64 {
    1_000_000 / u64::from(hz.max(1))
}

impl Vehicle {
    /// Sensor time of the present simulation time.
    fn sensor_us(&self) -> u64 {
        BOOT_US + self.sim_us
    }

    /// Boot: the vehicle stands on its pad for [`BOOT_US`] while its sensors run and its
    /// estimator aligns (called by `Vehicle::new`).
    pub(super) fn boot_estimator(&mut self) {
        let mut t = 0;
        while t < BOOT_US {
            self.sense_at(t);
            t += self.step_us;
        }
    }

    /// The sensors due by the present time, fed to the estimator (after every physics step).
    pub(super) fn sense(&mut self) {
        self.sense_at(self.sensor_us());
    }

    fn sense_at(&mut self, t_us: u64) {
        let c = &mut self.sensor_clock;
        let imu_due = t_us >= c.next_imu_us;
        let mag_due = t_us >= c.next_mag_us;
        let baro_due = t_us >= c.next_baro_us;
        let gps_due = t_us >= c.next_gps_us;
        if imu_due {
            c.next_imu_us = t_us + period_us(IMU_RATE_HZ);
            let dt = period_us(IMU_RATE_HZ) as f64 * 1e-6;
            // What the accelerometer integrated since its previous sample: the change of the
            // true velocity less gravity (ground contact included), in the body frame.
            let vel = self.state.vel_ned_m_s;
            let dv = vel - c.imu_vel_ned_m_s.unwrap_or(vel);
            c.imu_vel_ned_m_s = Some(vel);
            let f_ned = dv / dt - Vector3::new(0.0, 0.0, GRAVITY_M_S2);
            let f = self.state.att.inverse_transform_vector(&f_ned);
            self.imu_last = self.sensors.imu_of(&self.state, &f, dt);
            if mag_due {
                self.sensor_clock.next_mag_us = t_us + period_us(MAG_RATE_HZ);
                self.est.mag(&self.imu_last.mag_frd_gauss);
            }
            let imu = self.imu_last;
            self.est.imu(t_us, &imu.accel_frd_m_s2, &imu.gyro_frd_rad_s);
        }
        if baro_due {
            self.sensor_clock.next_baro_us = t_us + period_us(BARO_RATE_HZ);
            self.baro_last = self.sensors.baro(&self.state);
            self.est.baro(t_us, self.baro_last.pressure_alt_m);
        }
        if gps_due {
            self.sensor_clock.next_gps_us = t_us + period_us(GPS_RATE_HZ);
            let fix = self
                .sensors
                .gps(&self.state, period_us(GPS_RATE_HZ) as f64 * 1e-6);
            let at = t_us + GPS_LATENCY_US;
            let q = &mut self.sensor_clock.gps_queue;
            // The oldest slot when full (cannot happen at these rates; never blocks).
            let slot = q.iter().position(Option::is_none).unwrap_or(0);
            q[slot] = Some((at, fix));
        }
        for i in 0..GPS_QUEUE {
            if let Some((at, fix)) = self.sensor_clock.gps_queue[i]
                && at <= t_us
            {
                self.sensor_clock.gps_queue[i] = None;
                self.sensor_clock.gps_last = Some(fix);
                self.est
                    .gps(at, &fix.pos_ned_m, &fix.vel_ned_m_s, fix.eph_m, fix.epv_m);
            }
        }
        if imu_due {
            self.est_state = estimated_state(&self.est.estimate(), &self.state);
            if self.state_latency_us > 0 {
                self.delay_state(t_us);
            }
        }
    }

    /// Keeps the estimate of `t_us` for the policy link's delayed state: its front stays the
    /// newest estimate at least `state_latency_us` old once there is one (before, the oldest).
    fn delay_state(&mut self, t_us: u64) {
        self.state_delay.push_back((t_us, self.est_state));
        let due = t_us.saturating_sub(self.state_latency_us);
        while self.state_delay.len() >= 2 && self.state_delay[1].0 <= due {
            self.state_delay.pop_front();
        }
    }

    /// The estimator's output (what the controllers fly on).
    pub fn estimate(&self) -> Estimate {
        self.est.estimate()
    }

    /// The pre-arm refusal while the estimator is not aligned (PX4's commander refuses to arm
    /// until its EKF reports a valid attitude and position: `estimatorCheck`).
    pub(super) fn estimator_prearm_failure(&self) -> Option<String> {
        self.est.not_aligned().map(|n| match n {
            NotAligned::Attitude => "Arming denied: attitude estimate not aligned".into(),
            NotAligned::Position => "Arming denied: position estimate invalid (no GPS)".into(),
        })
    }

    /// The bias-corrected specific force of the latest IMU sample, body FRD.
    pub(super) fn estimated_specific_force_frd(&self) -> Vector3<f64> {
        self.imu_last.accel_frd_m_s2 - self.est.estimate().accel_bias_m_s2
    }
}

/// The estimate as a [`State`] for the controller code: position, velocity, attitude and
/// rates estimated; rotor speeds (the ESCs' telemetry) and the contact flags as they are.
pub(super) fn estimated_state(e: &Estimate, truth: &State) -> State {
    State {
        pos_ned_m: e.pos_ned_m,
        vel_ned_m_s: e.vel_ned_m_s,
        att: e.att,
        omega_frd_rad_s: e.omega_frd_rad_s,
        ..*truth
    }
}
