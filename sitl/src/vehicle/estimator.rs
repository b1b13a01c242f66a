//! The state estimator between the sensors and the controllers: what the own controller, the
//! navigator, the land detector, HIL_STATE_QUATERNION and the ground station's telemetry see
//! (DESIGN.md, "What the controllers see"). The true state is for physics and scoring only.
//!
//! An error-state extended Kalman filter like the core of PX4's EKF2
//! (`src/modules/ekf2/EKF/python/ekf_derivation/derivation.py`, after Sola, "Quaternion
//! kinematics for the error-state Kalman filter", arXiv:1711.02508): the nominal state
//! (position, velocity, attitude quaternion, gyro bias, accelerometer bias) is propagated with
//! every IMU sample; the covariance of its error state (position, velocity, the attitude error
//! as a rotation vector in the earth frame as EKF2 defines it, both biases, and the GPS height
//! bias EKF2 keeps beside its height reference) with it; measurements correct the error state,
//! which is injected into the nominal state and reset to zero.
//!
//! - GPS position and velocity (`aid_sources/gnss/gps_control.cpp`), delayed by
//!   `EKF2_GPS_DELAY`: the innovation is taken against the state of the measurement's time,
//!   kept in a history ring at the IMU rate, and the correction applied to the present state,
//!   as PX4's `local_position_estimator` does (`sensors/gps.cpp`, `_xDelay.get(i_hist)`).
//!   EKF2 instead runs its filter at the delayed horizon and predicts forward with an output
//!   predictor (`output_predictor/output_predictor.cpp`); both compare each measurement with
//!   the state of its own time, ours keeps one filter instead of two.
//! - The barometer as the height reference (`EKF2_HGT_REF` = baro), GPS height with an
//!   estimated bias (`aid_sources/gnss/gnss_height_control.cpp`, `gps_hgt_bias_nsd`).
//! - The magnetometer's three axes against the known earth field (EKF2's 3-axis fusion,
//!   `aid_sources/magnetometer/mag_control.cpp`; the field from the world magnetic model, ours
//!   the simulated one).
//! - Alignment on the ground (`ekf.cpp` `initialiseFilter`: tilt from the mean accelerometer,
//!   heading from the magnetometer), here also the gyro bias from the mean rate at rest; the
//!   position from the first GPS fix. Until then [`Estimator::not_aligned`] says why, and the
//!   commander refuses to arm, as PX4's does while its EKF is not aligned.
//!
//! The noise, delay and gate figures are EKF2's defaults (`src/modules/ekf2/module.yaml`,
//! `params_*.yaml`; see [`EstimatorParams`]).
//!
//! Pure and sans-IO: samples with their times go in, [`Estimate`] comes out; no allocation
//! per sample (fixed-size matrices, a fixed history ring). A non-finite or out-of-range sample
//! is dropped and counted; an update that would leave a non-finite state is undone.

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};

use crate::physics::{GRAVITY_M_S2, all_finite};

/// Error-state dimension: position (3), velocity (3), attitude (3), gyro bias (3),
/// accelerometer bias (3), GPS height bias (1).
const NX: usize = 16;
type Vx = SVector<f64, NX>;
type Px = SMatrix<f64, NX, NX>;
type Hx = SMatrix<f64, 1, NX>;
const IP: usize = 0;
const IV: usize = 3;
const ITH: usize = 6;
const IBG: usize = 9;
const IBA: usize = 12;
const IBH: usize = 15;

/// History ring of the nominal position and velocity at the IMU rate: 64 samples at
/// 250 Hz are 256 ms, more than EKF2's largest default delay (`EKF2_DELAY_MAX` in
/// common.h: 110 ms).
const HISTORY: usize = 64;

/// Covariance prediction period, s (`EKF2_PREDICT_US`: 10 ms, a whole number of IMU
/// samples: two at 250 Hz).
const COV_PERIOD_S: f64 = 0.008;

// A sample beyond the IMU's full scale (`physics::sensors`) cannot come from the sensor and
// is dropped.
use crate::physics::sensors::{ACCEL_RANGE_M_S2, GYRO_RANGE_RAD_S};

/// Filter parameters. Defaults: EKF2's (`src/modules/ekf2/`, the file per field).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorParams {
    /// `EKF2_GYR_NOISE`, rad/s (module.yaml): 0.015.
    pub gyro_noise_rad_s: f64,
    /// `EKF2_ACC_NOISE`, m/s^2 (module.yaml): 0.35.
    pub accel_noise_m_s2: f64,
    /// `EKF2_GYR_B_NOISE`, rad/s^2 (params_gyro_bias.yaml): 0.001.
    pub gyro_bias_noise_rad_s2: f64,
    /// `EKF2_ACC_B_NOISE`, m/s^3 (params_accel_bias.yaml): 0.003.
    pub accel_bias_noise_m_s3: f64,
    /// `EKF2_ABL_LIM`, m/s^2 (params_accel_bias.yaml): 0.4.
    pub accel_bias_limit_m_s2: f64,
    /// `EKF2_GYR_B_LIM`, rad/s (params_gyro_bias.yaml): 0.4.
    pub gyro_bias_limit_rad_s: f64,
    /// `EKF2_ABIAS_INIT`, m/s^2: 0.2; `EKF2_GBIAS_INIT`, rad/s: 0.1; `EKF2_ANGERR_INIT`,
    /// rad: 0.1 (initial uncertainties; the gyro bias's is smaller here because alignment
    /// measured it).
    pub accel_bias_init_m_s2: f64,
    pub gyro_bias_init_rad_s: f64,
    pub angle_err_init_rad: f64,
    /// `EKF2_GPS_DELAY` (params_gnss.yaml): 110 ms.
    pub gps_delay_s: f64,
    /// `EKF2_BARO_DELAY` and `EKF2_MAG_DELAY`: 0 ms.
    pub baro_delay_s: f64,
    /// `EKF2_GPS_P_NOISE`, m: 0.5 (vertical 1.5 times, gnss_height_control.cpp).
    pub gps_pos_noise_m: f64,
    /// `EKF2_GPS_V_NOISE`, m/s: 0.3 (vertical 1.5 times, gps_control.cpp).
    pub gps_vel_noise_m_s: f64,
    /// `EKF2_BARO_NOISE`, m (params_barometer.yaml): 3.5.
    pub baro_noise_m: f64,
    /// `EKF2_MAG_NOISE`, gauss (params_magnetometer.yaml): 0.05.
    pub mag_noise_gauss: f64,
    /// GPS height bias process noise, m/s/sqrt(Hz) (common.h `gps_hgt_bias_nsd`): 0.13.
    pub gps_hgt_bias_nsd: f64,
    /// `EKF2_GPS_P_GATE`, `EKF2_GPS_V_GATE`, `EKF2_BARO_GATE`, `EKF2_MAG_GATE`... EKF2's
    /// gates are 3-5 sigma; 5 for all here.
    pub gate_sigma: f64,
    /// Horizontal position innovations rejected this long reset the position and velocity
    /// to GPS (common.h `reset_timeout_max`: 7 s).
    pub gps_reset_timeout_s: f64,
    /// IMU samples at rest that align the attitude and the gyro bias (1 s at 250 Hz).
    pub align_samples: u32,
}

impl Default for EstimatorParams {
    fn default() -> Self {
        EstimatorParams {
            gyro_noise_rad_s: 0.015,
            accel_noise_m_s2: 0.35,
            gyro_bias_noise_rad_s2: 0.001,
            accel_bias_noise_m_s3: 0.003,
            accel_bias_limit_m_s2: 0.4,
            gyro_bias_limit_rad_s: 0.4,
            accel_bias_init_m_s2: 0.2,
            gyro_bias_init_rad_s: 0.01,
            angle_err_init_rad: 0.1,
            gps_delay_s: 0.110,
            baro_delay_s: 0.0,
            gps_pos_noise_m: 0.5,
            gps_vel_noise_m_s: 0.3,
            baro_noise_m: 3.5,
            mag_noise_gauss: 0.05,
            gps_hgt_bias_nsd: 0.13,
            gate_sigma: 5.0,
            gps_reset_timeout_s: 7.0,
            align_samples: 250,
        }
    }
}

/// What the controllers fly on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    /// Body FRD to NED.
    pub att: UnitQuaternion<f64>,
    /// Bias-corrected gyro, body FRD, rad/s.
    pub omega_frd_rad_s: Vector3<f64>,
    /// Estimated gyro bias (gyro = true rate + bias), rad/s.
    pub gyro_bias_rad_s: Vector3<f64>,
    /// Estimated accelerometer bias, body FRD, m/s^2.
    pub accel_bias_m_s2: Vector3<f64>,
    /// 1-sigma horizontal and vertical position uncertainty, m.
    pub eph_m: f64,
    pub epv_m: f64,
}

/// Why the estimator is not yet usable (the pre-arm check's message).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotAligned {
    /// Still averaging the IMU (and waiting for a magnetometer sample) at rest.
    Attitude,
    /// Attitude aligned; waiting for the first GPS fix.
    Position,
}

/// Samples dropped, per sensor: a number not finite or beyond the sensor's range.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejected {
    pub imu: u64,
    pub mag: u64,
    pub gps: u64,
    pub baro: u64,
    /// Measurements outside the innovation gate.
    pub gated: u64,
    /// Position resets to GPS after a run of rejected fixes.
    pub resets: u64,
}

/// The nominal position, velocity and GPS height bias at one time.
#[derive(Debug, Clone, Copy)]
struct HistoryEntry {
    t_us: u64,
    pos: Vector3<f64>,
    vel: Vector3<f64>,
}

/// The nominal state.
#[derive(Debug, Clone, Copy)]
struct Nominal {
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    q: UnitQuaternion<f64>,
    bg: Vector3<f64>,
    ba: Vector3<f64>,
    bh: f64,
}

impl Nominal {
    fn is_finite(&self) -> bool {
        finite3(&self.pos)
            && finite3(&self.vel)
            && self.q.coords.iter().all(|v| v.is_finite())
            && finite3(&self.bg)
            && finite3(&self.ba)
            && self.bh.is_finite()
    }
}

/// The estimator of one vehicle.
#[derive(Debug, Clone)]
pub struct Estimator {
    p: EstimatorParams,
    /// Altitude of the local origin (NED z = 0) above mean sea level, m: the barometer's
    /// reference (EKF2 sets its origin where it initialises, on the pad).
    origin_alt_amsl_m: f64,
    /// The earth's field, NED, gauss (EKF2 takes it from the world magnetic model).
    earth_field_ned_gauss: Vector3<f64>,

    align_n: u32,
    align_accel: Vector3<f64>,
    align_gyro: Vector3<f64>,
    align_mag: Vector3<f64>,
    align_mag_n: u32,
    att_aligned: bool,
    pos_aligned: bool,

    x: Nominal,
    cov: Px,
    /// Time since the covariance was last predicted, s, and the latest specific force.
    cov_dt: f64,
    last_accel: Vector3<f64>,
    omega: Vector3<f64>,
    history: [HistoryEntry; HISTORY],
    history_len: usize,
    history_head: usize,
    t_us: u64,
    started: bool,
    gps_rejected_since_us: Option<u64>,
    rejected: Rejected,
}

impl Estimator {
    /// An estimator of a vehicle whose local frame has its origin at `origin_alt_amsl_m`
    /// in the earth field `earth_field_ned_gauss`.
    pub fn new(
        p: EstimatorParams,
        origin_alt_amsl_m: f64,
        earth_field_ned_gauss: Vector3<f64>,
    ) -> Estimator {
        Estimator {
            p,
            origin_alt_amsl_m,
            earth_field_ned_gauss,
            align_n: 0,
            align_accel: Vector3::zeros(),
            align_gyro: Vector3::zeros(),
            align_mag: Vector3::zeros(),
            align_mag_n: 0,
            att_aligned: false,
            pos_aligned: false,
            x: Nominal {
                pos: Vector3::zeros(),
                vel: Vector3::zeros(),
                q: UnitQuaternion::identity(),
                bg: Vector3::zeros(),
                ba: Vector3::zeros(),
                bh: 0.0,
            },
            cov: Px::zeros(),
            cov_dt: 0.0,
            last_accel: Vector3::zeros(),
            omega: Vector3::zeros(),
            history: [HistoryEntry {
                t_us: 0,
                pos: Vector3::zeros(),
                vel: Vector3::zeros(),
            }; HISTORY],
            history_len: 0,
            history_head: 0,
            t_us: 0,
            started: false,
            gps_rejected_since_us: None,
            rejected: Rejected::default(),
        }
    }

    pub fn params(&self) -> &EstimatorParams {
        &self.p
    }

    /// `None` once attitude and position are initialised (PX4 refuses to arm before).
    pub fn not_aligned(&self) -> Option<NotAligned> {
        if !self.att_aligned {
            Some(NotAligned::Attitude)
        } else if !self.pos_aligned {
            Some(NotAligned::Position)
        } else {
            None
        }
    }

    pub fn aligned(&self) -> bool {
        self.not_aligned().is_none()
    }

    pub fn rejected(&self) -> Rejected {
        self.rejected
    }

    /// The present estimate.
    pub fn estimate(&self) -> Estimate {
        let c = &self.cov;
        Estimate {
            pos_ned_m: self.x.pos,
            vel_ned_m_s: self.x.vel,
            att: self.x.q,
            omega_frd_rad_s: self.omega,
            gyro_bias_rad_s: self.x.bg,
            accel_bias_m_s2: self.x.ba,
            eph_m: (c[(IP, IP)].max(0.0) + c[(IP + 1, IP + 1)].max(0.0)).sqrt(),
            epv_m: c[(IP + 2, IP + 2)].max(0.0).sqrt(),
        }
    }

    /// One IMU sample at time `t_us`: specific force and angular rate, body FRD.
    pub fn imu(&mut self, t_us: u64, accel_frd_m_s2: &Vector3<f64>, gyro_frd_rad_s: &Vector3<f64>) {
        let ok = finite3(accel_frd_m_s2)
            && finite3(gyro_frd_rad_s)
            && accel_frd_m_s2.amax() <= ACCEL_RANGE_M_S2
            && gyro_frd_rad_s.amax() <= GYRO_RANGE_RAD_S
            && (!self.started || t_us >= self.t_us);
        if !ok {
            self.rejected.imu += 1;
            return;
        }
        let dt = if self.started {
            ((t_us - self.t_us) as f64 * 1e-6).min(0.1)
        } else {
            0.0
        };
        self.started = true;
        self.t_us = t_us;
        if !self.att_aligned {
            self.align(accel_frd_m_s2, gyro_frd_rad_s);
            return;
        }
        let x0 = self.x;
        self.predict(accel_frd_m_s2, gyro_frd_rad_s, dt);
        if !self.x.is_finite() {
            self.x = x0;
            self.omega = Vector3::zeros();
            self.rejected.imu += 1;
            return;
        }
        self.push_history();
    }

    /// Averages the IMU at rest, then sets the attitude from gravity and the magnetometer
    /// (as `init_attitude_q` in PX4's attitude_estimator_q and EKF2's `initialiseTilt` +
    /// heading reset do: k = -accel is down, the field's part orthogonal to k is magnetic
    /// north, then the declination), and the gyro bias from the mean rate.
    fn align(&mut self, accel: &Vector3<f64>, gyro: &Vector3<f64>) {
        let at_rest = gyro.norm() < 0.1 && (accel.norm() - GRAVITY_M_S2).abs() < 1.0;
        if !at_rest {
            self.align_n = 0;
            self.align_accel = Vector3::zeros();
            self.align_gyro = Vector3::zeros();
            self.align_mag = Vector3::zeros();
            self.align_mag_n = 0;
            return;
        }
        self.align_n += 1;
        self.align_accel += accel;
        self.align_gyro += gyro;
        if self.align_n < self.p.align_samples.max(1) || self.align_mag_n == 0 {
            return;
        }
        let mag = self.align_mag / f64::from(self.align_mag_n);
        let n = f64::from(self.align_n);
        let k = -(self.align_accel / n).normalize();
        let i = mag - k * mag.dot(&k);
        let e = self.earth_field_ned_gauss;
        if i.norm() < 1e-9 || e.xy().norm() < 1e-9 {
            return;
        }
        let i = i.normalize();
        let j = k.cross(&i);
        // Rows i, j, k: the magnetic NED axes in body coordinates, which are the rows of the
        // body-to-magnetic-NED rotation; then the declination (the field's heading).
        let r = nalgebra::Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
            i.transpose(),
            j.transpose(),
            k.transpose(),
        ]));
        let decl = e.y.atan2(e.x);
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, decl)
            * UnitQuaternion::from_rotation_matrix(&r);
        if !q.coords.iter().all(|v| v.is_finite()) {
            return;
        }
        let lim = self.p.gyro_bias_limit_rad_s;
        self.x.q = q;
        self.x.bg = (self.align_gyro / n).map(|b| b.clamp(-lim, lim));
        self.omega = gyro - self.x.bg;
        self.att_aligned = true;
    }

    /// Propagates the nominal state and the error covariance over `dt` (Sola eqs. 260 and
    /// 269 with a global angle error, as derivation.py's `predict_covariance`).
    fn predict(&mut self, accel: &Vector3<f64>, gyro: &Vector3<f64>, dt: f64) {
        let w = gyro - self.x.bg;
        self.omega = w;
        let f = accel - self.x.ba;
        self.last_accel = *accel;
        let r = *self.x.q.to_rotation_matrix().matrix();
        let q_new = self.x.q * UnitQuaternion::from_scaled_axis(w * dt);
        // The mean rotation over the step for the acceleration (trapezoidal).
        let r_mid = (r + *q_new.to_rotation_matrix().matrix()) * 0.5;
        self.x.q = q_new;
        if !self.pos_aligned {
            return;
        }
        let a = r_mid * f + Vector3::new(0.0, 0.0, GRAVITY_M_S2);
        self.x.pos += self.x.vel * dt + a * (0.5 * dt * dt);
        self.x.vel += a * dt;

        // The covariance follows at EKF2's prediction period (`EKF2_PREDICT_US`, module.yaml:
        // 10 ms, "an integer multiple of the IMU time delta": 8 ms at 250 Hz).
        self.cov_dt += dt;
        if self.cov_dt >= COV_PERIOD_S - 1e-6 {
            self.predict_covariance(&r, &(r * f));
        }
    }

    /// Propagates the error covariance over the time accumulated since its last prediction:
    /// P <- F P F^T + Q with F = I + A dt, d(dp) = dv, d(dv) = -[R f]x dth - R dba,
    /// d(dth) = -R dbg (Sola eq. 269 with a global angle error, as derivation.py's
    /// `predict_covariance`). F is sparse: its blocks are applied to rows, then to columns.
    fn predict_covariance(&mut self, r: &Matrix3<f64>, rf: &Vector3<f64>) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (detected just above), all that the function needs.
            unsafe { self.predict_covariance_avx2(r, rf) };
            return;
        }
        self.predict_covariance_portable(r, rf);
    }

    /// [`Self::predict_covariance`] compiled for AVX2, as the batched physics is
    /// (`Quadcopter::step_many`): four f64 per instruction instead of SSE2's two, no fused
    /// multiply-add, so every operation rounds as before and the covariance keeps its bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn predict_covariance_avx2(&mut self, r: &Matrix3<f64>, rf: &Vector3<f64>) {
        self.predict_covariance_portable(r, rf);
    }

    /// [`Self::predict_covariance`] for any CPU.
    #[inline(always)]
    fn predict_covariance_portable(&mut self, r: &Matrix3<f64>, rf: &Vector3<f64>) {
        let dt = self.cov_dt;
        self.cov_dt = 0.0;
        if dt <= 0.0 {
            return;
        }
        let a_vth = -skew(rf) * dt;
        let a_vba = -r * dt;
        let a_thbg = -r * dt;
        // F P, in place, each block row from rows not yet changed: position from velocity,
        // velocity from attitude and accelerometer bias, attitude from gyro bias.
        let c = &mut self.cov;
        for j in 0..NX {
            let v = Vector3::new(c[(IV, j)], c[(IV + 1, j)], c[(IV + 2, j)]);
            let th = Vector3::new(c[(ITH, j)], c[(ITH + 1, j)], c[(ITH + 2, j)]);
            let ba = Vector3::new(c[(IBA, j)], c[(IBA + 1, j)], c[(IBA + 2, j)]);
            let bg = Vector3::new(c[(IBG, j)], c[(IBG + 1, j)], c[(IBG + 2, j)]);
            let dv = a_vth * th + a_vba * ba;
            let dth = a_thbg * bg;
            for i in 0..3 {
                c[(IP + i, j)] += v[i] * dt;
                c[(IV + i, j)] += dv[i];
                c[(ITH + i, j)] += dth[i];
            }
        }
        // (F P) F^T, in place, by columns the same way.
        for i in 0..NX {
            let v = Vector3::new(c[(i, IV)], c[(i, IV + 1)], c[(i, IV + 2)]);
            let th = Vector3::new(c[(i, ITH)], c[(i, ITH + 1)], c[(i, ITH + 2)]);
            let ba = Vector3::new(c[(i, IBA)], c[(i, IBA + 1)], c[(i, IBA + 2)]);
            let bg = Vector3::new(c[(i, IBG)], c[(i, IBG + 1)], c[(i, IBG + 2)]);
            let dv = a_vth * th + a_vba * ba;
            let dth = a_thbg * bg;
            for j in 0..3 {
                c[(i, IP + j)] += v[j] * dt;
                c[(i, IV + j)] += dv[j];
                c[(i, ITH + j)] += dth[j];
            }
        }
        // Process noise as EKF2's covariance prediction adds it (covariance.cpp): the IMU
        // noise as (noise dt)^2 on the velocity and the angle, the biases' random walks as
        // (noise dt)^2, the height bias as nsd^2 dt.
        let qv = (self.p.accel_noise_m_s2 * dt).powi(2);
        let qa = (self.p.gyro_noise_rad_s * dt).powi(2);
        let qbg = (self.p.gyro_bias_noise_rad_s2 * dt).powi(2);
        let qba = (self.p.accel_bias_noise_m_s3 * dt).powi(2);
        for i in 0..3 {
            c[(IV + i, IV + i)] += qv;
            c[(ITH + i, ITH + i)] += qa;
            c[(IBG + i, IBG + i)] += qbg;
            c[(IBA + i, IBA + i)] += qba;
        }
        c[(IBH, IBH)] += self.p.gps_hgt_bias_nsd.powi(2) * dt;
        if !all_finite(c.as_slice()) {
            // Never keep a poisoned covariance: back to the initial uncertainties.
            self.reset_covariance();
        }
    }

    /// Brings the covariance up to the present before a measurement is fused.
    fn flush_covariance(&mut self) {
        if self.cov_dt > 0.0 {
            let r = *self.x.q.to_rotation_matrix().matrix();
            let rf = r * (self.last_accel - self.x.ba);
            self.predict_covariance(&r, &rf);
        }
    }

    fn push_history(&mut self) {
        if !self.pos_aligned {
            return;
        }
        self.history[self.history_head] = HistoryEntry {
            t_us: self.t_us,
            pos: self.x.pos,
            vel: self.x.vel,
        };
        self.history_head = (self.history_head + 1) % HISTORY;
        self.history_len = (self.history_len + 1).min(HISTORY);
    }

    /// The nominal position and velocity at `t_us`: the newest entry not after it, the
    /// oldest kept if none, the present without history.
    fn state_at(&self, t_us: u64) -> (Vector3<f64>, Vector3<f64>) {
        for k in 1..=self.history_len {
            let e = &self.history[(self.history_head + HISTORY - k) % HISTORY];
            if e.t_us <= t_us {
                return (e.pos, e.vel);
            }
        }
        if self.history_len == 0 {
            (self.x.pos, self.x.vel)
        } else {
            let e = &self.history[(self.history_head + HISTORY - self.history_len) % HISTORY];
            (e.pos, e.vel)
        }
    }

    /// One magnetometer sample, body FRD, gauss: fused at once (`EKF2_MAG_DELAY` = 0), one
    /// axis after the other, against the field the attitude predicts.
    pub fn mag(&mut self, mag_frd_gauss: &Vector3<f64>) {
        if !finite3(mag_frd_gauss) || mag_frd_gauss.norm() < 1e-6 || mag_frd_gauss.amax() > 16.0 {
            self.rejected.mag += 1;
            return;
        }
        if !self.att_aligned {
            self.align_mag += mag_frd_gauss;
            self.align_mag_n += 1;
        }
        if !self.pos_aligned {
            return;
        }
        self.flush_covariance();
        let var = self.p.mag_noise_gauss.powi(2);
        let e = self.earth_field_ned_gauss;
        for axis in 0..3 {
            // m_body = R^T exp(-[dth]x) e ~ R^T e + R^T [e]x dth.
            let rt = self.x.q.to_rotation_matrix().matrix().transpose();
            let pred = rt * e;
            let h_th = rt * skew(&e);
            let mut h = Hx::zeros();
            for j in 0..3 {
                h[ITH + j] = h_th[(axis, j)];
            }
            let innov = mag_frd_gauss[axis] - pred[axis];
            if let Some(dx) = self.fuse_scalar(&h, innov, var) {
                self.inject(&dx);
            }
        }
    }

    /// One GPS fix arriving at `t_us` (measured `gps_delay_s` earlier): local NED position
    /// and velocity, with the receiver's reported accuracies.
    pub fn gps(
        &mut self,
        t_us: u64,
        pos_ned_m: &Vector3<f64>,
        vel_ned_m_s: &Vector3<f64>,
        eph_m: f64,
        epv_m: f64,
    ) {
        if !finite3(pos_ned_m) || !finite3(vel_ned_m_s) || !eph_m.is_finite() || !epv_m.is_finite()
        {
            self.rejected.gps += 1;
            return;
        }
        // Observation noise as gps_control.cpp and gnss_height_control.cpp set it.
        let pos_sd = eph_m.max(self.p.gps_pos_noise_m);
        let hgt_sd = epv_m.max(1.5 * self.p.gps_pos_noise_m);
        let vel_sd = self.p.gps_vel_noise_m_s.max(0.01);
        if !self.att_aligned {
            return;
        }
        if !self.pos_aligned {
            self.initialise_position(pos_ned_m, vel_ned_m_s, pos_sd, hgt_sd, vel_sd);
            return;
        }
        self.flush_covariance();
        let t_meas = t_us.saturating_sub((self.p.gps_delay_s * 1e6) as u64);
        let (p_then, v_then) = self.state_at(t_meas);
        let mut dx_sum = Vx::zeros();
        let mut pos_rejected = false;
        // Sequential scalar updates of the error state; each innovation is taken against
        // the state of the fix's time plus the corrections already made.
        for row in 0..6 {
            let mut h = Hx::zeros();
            let (innov, var) = match row {
                0 | 1 => {
                    h[IP + row] = 1.0;
                    (pos_ned_m[row] - p_then[row], pos_sd * pos_sd)
                }
                2 => {
                    h[IP + 2] = 1.0;
                    h[IBH] = 1.0;
                    (pos_ned_m.z - (p_then.z + self.x.bh), hgt_sd * hgt_sd)
                }
                _ => {
                    let i = row - 3;
                    h[IV + i] = 1.0;
                    let s = if i == 2 { 1.5 * vel_sd } else { vel_sd };
                    (vel_ned_m_s[i] - v_then[i], s * s)
                }
            };
            let innov = innov - (h * dx_sum)[0];
            match self.fuse_scalar(&h, innov, var) {
                Some(dx) => dx_sum += dx,
                None if row < 2 => pos_rejected = true,
                None => {}
            }
        }
        self.inject(&dx_sum);
        if !pos_rejected {
            self.gps_rejected_since_us = None;
            return;
        }
        let since = *self.gps_rejected_since_us.get_or_insert(t_us);
        if (t_us - since) as f64 * 1e-6 > self.p.gps_reset_timeout_s {
            // EKF2 resets its horizontal position and velocity to GPS after
            // `reset_timeout_max` of rejected fusion; the history moves with them.
            let dp = Vector3::new(pos_ned_m.x - p_then.x, pos_ned_m.y - p_then.y, 0.0);
            let dv = Vector3::new(vel_ned_m_s.x - v_then.x, vel_ned_m_s.y - v_then.y, 0.0);
            self.x.pos += dp;
            self.x.vel += dv;
            for e in self.history.iter_mut() {
                e.pos += dp;
                e.vel += dv;
            }
            for i in [IP, IP + 1, IV, IV + 1] {
                for j in 0..NX {
                    self.cov[(i, j)] = 0.0;
                    self.cov[(j, i)] = 0.0;
                }
            }
            for i in 0..2 {
                self.cov[(IP + i, IP + i)] = pos_sd * pos_sd;
                self.cov[(IV + i, IV + i)] = vel_sd * vel_sd;
            }
            self.gps_rejected_since_us = None;
            self.rejected.resets += 1;
        }
    }

    /// One barometer sample at `t_us`: pressure altitude above mean sea level, m.
    pub fn baro(&mut self, t_us: u64, pressure_alt_amsl_m: f64) {
        if !pressure_alt_amsl_m.is_finite() {
            self.rejected.baro += 1;
            return;
        }
        if !self.pos_aligned {
            return;
        }
        self.flush_covariance();
        let z = -(pressure_alt_amsl_m - self.origin_alt_amsl_m);
        let z_then = if self.p.baro_delay_s > 0.0 {
            let t = t_us.saturating_sub((self.p.baro_delay_s * 1e6) as u64);
            self.state_at(t).0.z
        } else {
            self.x.pos.z
        };
        let mut h = Hx::zeros();
        h[IP + 2] = 1.0;
        if let Some(dx) = self.fuse_scalar(&h, z - z_then, self.p.baro_noise_m.powi(2)) {
            self.inject(&dx);
        }
    }

    fn initialise_position(
        &mut self,
        pos: &Vector3<f64>,
        vel: &Vector3<f64>,
        pos_sd: f64,
        hgt_sd: f64,
        vel_sd: f64,
    ) {
        self.x.pos = *pos;
        self.x.vel = *vel;
        self.x.ba = Vector3::zeros();
        self.x.bh = 0.0;
        self.cov = self.initial_covariance(pos_sd, hgt_sd, vel_sd);
        self.cov_dt = 0.0;
        self.history_len = 0;
        self.pos_aligned = true;
        self.push_history();
    }

    /// The uncertainties a filter starts with (EKF2's `initialiseCovariance` and its
    /// `EKF2_*_INIT` parameters).
    fn initial_covariance(&self, pos_sd: f64, hgt_sd: f64, vel_sd: f64) -> Px {
        let p = &self.p;
        let mut c = Px::zeros();
        for i in 0..3 {
            c[(IP + i, IP + i)] = pos_sd * pos_sd;
            c[(IV + i, IV + i)] = vel_sd * vel_sd;
            c[(ITH + i, ITH + i)] = p.angle_err_init_rad.powi(2);
            c[(IBG + i, IBG + i)] = p.gyro_bias_init_rad_s.powi(2);
            c[(IBA + i, IBA + i)] = p.accel_bias_init_m_s2.powi(2);
        }
        c[(IP + 2, IP + 2)] = hgt_sd * hgt_sd;
        c[(IBH, IBH)] = hgt_sd * hgt_sd;
        c
    }

    fn reset_covariance(&mut self) {
        let sd = self.p.gps_pos_noise_m;
        self.cov = self.initial_covariance(sd, 1.5 * sd, self.p.gps_vel_noise_m_s);
    }

    /// One scalar Kalman update of the error state with innovation `innov` and observation
    /// variance `var`; returns the error-state correction (not yet injected), `None` when
    /// outside the gate or not finite. Updates the covariance.
    fn fuse_scalar(&mut self, h: &Hx, innov: f64, var: f64) -> Option<Vx> {
        // P h^T from the few non-zero entries of h; P is symmetric, so h P = (P h^T)^T and
        // the update P - P h^T h P / s stays symmetric.
        let mut ph = Vx::zeros();
        for (j, hj) in h.iter().enumerate() {
            if *hj != 0.0 {
                ph += self.cov.column(j) * *hj;
            }
        }
        let s = (h * ph)[0] + var;
        if !s.is_finite() || s <= 0.0 || !innov.is_finite() {
            return None;
        }
        if innov * innov > self.p.gate_sigma.powi(2) * s {
            self.rejected.gated += 1;
            return None;
        }
        let k = ph / s;
        let dx = k * innov;
        if !all_finite(dx.as_slice()) || !all_finite(k.as_slice()) {
            return None;
        }
        self.cov.ger(-1.0, &k, &ph, 1.0);
        for i in 0..NX {
            self.cov[(i, i)] = self.cov[(i, i)].max(1e-12);
        }
        Some(dx)
    }

    /// Injects an error-state correction into the nominal state (the attitude error is a
    /// rotation in the earth frame: q <- exp(dth) q) and limits the biases
    /// (`EKF2_GYR_B_LIM`, `EKF2_ABL_LIM`).
    fn inject(&mut self, dx: &Vx) {
        let before = self.x;
        self.x.pos += dx.fixed_rows::<3>(IP);
        self.x.vel += dx.fixed_rows::<3>(IV);
        let dth: Vector3<f64> = dx.fixed_rows::<3>(ITH).into_owned();
        self.x.q = UnitQuaternion::from_scaled_axis(dth) * self.x.q;
        let (lg, la) = (self.p.gyro_bias_limit_rad_s, self.p.accel_bias_limit_m_s2);
        self.x.bg = (self.x.bg + dx.fixed_rows::<3>(IBG)).map(|b| b.clamp(-lg, lg));
        self.x.ba = (self.x.ba + dx.fixed_rows::<3>(IBA)).map(|b| b.clamp(-la, la));
        self.x.bh += dx[IBH];
        if !self.x.is_finite() {
            self.x = before;
        }
    }
}

/// The cross-product matrix: skew(a) b = a x b.
fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

fn finite3(v: &Vector3<f64>) -> bool {
    all_finite(v.as_slice())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::sensors::{
        BARO_RATE_HZ, GPS_RATE_HZ, IMU_RATE_HZ, MAG_RATE_HZ, earth_field_ned_gauss,
    };
    use crate::physics::{ModelKind, Preset, Quadcopter, SensorNoise, Sensors, State};

    const HOME_ALT_M: f64 = 488.0;

    fn est() -> Estimator {
        Estimator::new(
            EstimatorParams::default(),
            HOME_ALT_M,
            earth_field_ned_gauss(),
        )
    }

    fn quad() -> Quadcopter {
        Quadcopter::new(Preset::builtin("px4_quad").unwrap(), ModelKind::RigidBody)
    }

    /// Feeds the estimator the sensors of a constant `state` from `t0_us` for `secs`, each
    /// sensor at its rate; `gps_offset_m` is added to every GPS position, `gyro_extra` to
    /// every gyro sample.
    #[allow(clippy::too_many_arguments)]
    fn feed(
        est: &mut Estimator,
        sens: &mut Sensors,
        q: &Quadcopter,
        state: &State,
        t0_us: u64,
        secs: f64,
        gps_offset_m: Vector3<f64>,
        gyro_extra: Vector3<f64>,
    ) -> u64 {
        let imu_us = 1_000_000 / u64::from(IMU_RATE_HZ);
        let steps = (secs * f64::from(IMU_RATE_HZ)) as u64;
        let mut t = t0_us;
        for _ in 0..steps {
            t += imu_us;
            let imu = sens.imu(q, state, imu_us as f64 * 1e-6);
            if t.is_multiple_of(1_000_000 / u64::from(MAG_RATE_HZ)) {
                est.mag(&imu.mag_frd_gauss);
            }
            est.imu(t, &imu.accel_frd_m_s2, &(imu.gyro_frd_rad_s + gyro_extra));
            if t.is_multiple_of(1_000_000 / u64::from(BARO_RATE_HZ)) {
                est.baro(t, sens.baro(state).pressure_alt_m);
            }
            if t.is_multiple_of(1_000_000 / u64::from(GPS_RATE_HZ)) {
                let g = sens.gps(state, 1.0 / f64::from(GPS_RATE_HZ));
                est.gps(
                    t,
                    &(g.pos_ned_m + gps_offset_m),
                    &g.vel_ned_m_s,
                    g.eph_m,
                    g.epv_m,
                );
            }
        }
        t
    }

    fn att_err_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        a.angle_to(b).to_degrees()
    }

    /// The attitude of an estimate with PX4 SITL's noise in hover: the tilt within what the
    /// accelerometer's turn-on bias hides (0.196 m/s^2 per axis: 1.15 deg per sigma, 3 sigma
    /// 3.4 deg), the heading within 5 deg (hovering for a minute, seeds 1-60: at most 4.3 deg).
    fn assert_attitude_close(e: &Estimate, s: &State, what: &str) {
        let z = Vector3::z();
        let tilt = (e.att * z).angle(&(s.att * z)).to_degrees();
        let (_, _, yaw_e) = e.att.euler_angles();
        let (_, _, yaw_s) = s.att.euler_angles();
        let heading = (yaw_e - yaw_s).to_degrees().abs();
        assert!(tilt < 3.4, "{what}: tilt error {tilt} deg");
        assert!(heading < 5.0, "{what}: heading error {heading} deg");
    }

    fn hovering() -> State {
        State::hovering(
            &Preset::builtin("px4_quad").unwrap(),
            Vector3::new(3.0, -2.0, -5.0),
            0.7,
        )
    }

    #[test]
    fn refuses_to_be_used_before_it_is_aligned() {
        let q = quad();
        let s = State::landed(Vector3::zeros(), 0.0);
        let mut sens = Sensors::new(SensorNoise::ideal(), 1, HOME_ALT_M);
        let mut est = est();
        assert_eq!(est.not_aligned(), Some(NotAligned::Attitude));
        // 0.5 s: not enough samples at rest yet.
        let t = feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            0,
            0.5,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        assert_eq!(est.not_aligned(), Some(NotAligned::Attitude));
        feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            t,
            1.0,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        assert!(est.aligned());
    }

    #[test]
    fn aligns_and_tracks_with_ideal_sensors() {
        let q = quad();
        for yaw in [0.0, 0.7, -2.5, 3.0] {
            let s = State::landed(Vector3::new(1.0, 2.0, 0.0), yaw);
            let mut sens = Sensors::new(SensorNoise::ideal(), 1, HOME_ALT_M);
            let mut est = est();
            feed(
                &mut est,
                &mut sens,
                &q,
                &s,
                0,
                5.0,
                Vector3::zeros(),
                Vector3::zeros(),
            );
            let e = est.estimate();
            assert!(att_err_deg(&e.att, &s.att) < 0.01, "yaw {yaw}: {e:?}");
            assert!(
                (e.pos_ned_m - s.pos_ned_m).norm() < 0.01,
                "yaw {yaw}: {e:?}"
            );
            assert!(e.vel_ned_m_s.norm() < 0.01);
        }
    }

    #[test]
    fn converges_from_the_aligned_start_with_px4_noise() {
        // Hover, default noise, 20 seeds: the attitude as `assert_attitude_close`, the position
        // within the GPS error.
        let q = quad();
        let s = hovering();
        let mut errors = Vec::new();
        for seed in 1..=20 {
            let mut sens = Sensors::new(SensorNoise::default(), seed, HOME_ALT_M);
            let mut est = est();
            // Align (hovering still, the accelerometer reads one g), then hover for a minute.
            let t = feed(
                &mut est,
                &mut sens,
                &q,
                &s,
                0,
                2.0,
                Vector3::zeros(),
                Vector3::zeros(),
            );
            assert!(est.aligned());
            feed(
                &mut est,
                &mut sens,
                &q,
                &s,
                t,
                60.0,
                Vector3::zeros(),
                Vector3::zeros(),
            );
            let e = est.estimate();
            let pos = (e.pos_ned_m - s.pos_ned_m).norm();
            assert_attitude_close(&e, &s, &format!("seed {seed}"));
            errors.push(att_err_deg(&e.att, &s.att));
            assert!(pos < 2.0, "seed {seed}: position error {pos} m");
            // GPS velocity noise: 0.2 m/s horizontal, 0.4 m/s vertical per fix.
            assert!(e.vel_ned_m_s.norm() < 0.5, "seed {seed}: {e:?}");
            assert!(e.omega_frd_rad_s.norm() < 0.05, "seed {seed}: {e:?}");
        }
        // Typically much closer: the median attitude error within 2 deg (1.5 over seeds 1-20).
        errors.sort_by(f64::total_cmp);
        assert!(errors[10] < 2.0, "median attitude error {} deg", errors[10]);
    }

    #[test]
    fn learns_a_gyro_bias_that_appears_after_alignment() {
        let q = quad();
        let s = hovering();
        let mut sens = Sensors::new(SensorNoise::ideal(), 1, HOME_ALT_M);
        let mut est = est();
        let t = feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            0,
            2.0,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        assert!(est.estimate().gyro_bias_rad_s.norm() < 1e-9);
        let bias = Vector3::new(0.02, -0.015, 0.01);
        feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            t,
            150.0,
            Vector3::zeros(),
            bias,
        );
        let e = est.estimate();
        assert!(
            (e.gyro_bias_rad_s - bias).norm() < 0.1 * bias.norm(),
            "learnt {:?} of {bias:?}",
            e.gyro_bias_rad_s
        );
        assert!(att_err_deg(&e.att, &s.att) < 0.5, "{e:?}");
        assert!(e.omega_frd_rad_s.norm() < 0.002, "{e:?}");
    }

    #[test]
    fn a_gps_step_is_absorbed_and_a_jump_is_reset_to() {
        let q = quad();
        let s = hovering();
        let mut sens = Sensors::new(SensorNoise::ideal(), 1, HOME_ALT_M);
        let mut est = est();
        let mut t = feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            0,
            2.0,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        t = feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            t,
            5.0,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        // A 1 m step north (inside the gate): followed smoothly, without overshoot.
        let step = Vector3::new(1.0, 0.0, 0.0);
        let mut worst_over: f64 = 0.0;
        for _ in 0..20 {
            t = feed(&mut est, &mut sens, &q, &s, t, 1.0, step, Vector3::zeros());
            let n = est.estimate().pos_ned_m.x - s.pos_ned_m.x;
            worst_over = worst_over.max(n - 1.0);
            assert!(est.estimate().vel_ned_m_s.norm() < 1.0);
        }
        let e = est.estimate();
        assert!((e.pos_ned_m - (s.pos_ned_m + step)).norm() < 0.05, "{e:?}");
        assert!(worst_over < 0.2, "overshoot {worst_over} m");
        // A 30 m jump: refused by the innovation gate at first, then the position is reset to
        // GPS after EKF2's 7 s.
        let jump = Vector3::new(31.0, 0.0, 0.0);
        t = feed(&mut est, &mut sens, &q, &s, t, 3.0, jump, Vector3::zeros());
        assert!((est.estimate().pos_ned_m - (s.pos_ned_m + step)).norm() < 0.5);
        assert!(est.rejected().gated > 0);
        feed(&mut est, &mut sens, &q, &s, t, 8.0, jump, Vector3::zeros());
        let e = est.estimate();
        assert!(
            (e.pos_ned_m.xy() - (s.pos_ned_m + jump).xy()).norm() < 0.5,
            "{e:?}"
        );
        assert!(e.vel_ned_m_s.norm() < 0.5, "{e:?}");
    }

    #[test]
    fn non_finite_samples_never_reach_the_estimate() {
        let q = quad();
        let s = hovering();
        let mut sens = Sensors::new(SensorNoise::default(), 4, HOME_ALT_M);
        let mut est = est();
        let t = feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            0,
            2.0,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        let mut t = feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            t,
            5.0,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        let before = est.estimate();
        let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY];
        for (i, b) in bad.iter().enumerate() {
            let v = Vector3::new(*b, 0.0, -9.8);
            t += 4000;
            est.imu(t, &v, &Vector3::zeros());
            est.imu(
                t,
                &Vector3::new(0.0, 0.0, -9.8),
                &Vector3::new(0.0, *b, 0.0),
            );
            est.mag(&Vector3::new(0.2, *b, 0.4));
            est.baro(t, *b);
            est.gps(t, &Vector3::new(*b, 0.0, 0.0), &Vector3::zeros(), 0.5, 0.8);
            est.gps(t, &Vector3::zeros(), &Vector3::new(0.0, 0.0, *b), 0.5, 0.8);
            est.gps(t, &Vector3::zeros(), &Vector3::zeros(), *b, 0.8);
            let r = est.rejected();
            assert_eq!(r.imu, 2 * (i as u64 + 1));
            assert_eq!((r.mag, r.baro), (i as u64 + 1, i as u64 + 1));
            assert_eq!(r.gps, 3 * (i as u64 + 1));
        }
        // A huge but finite specific force: the state stays finite.
        t += 4000;
        est.imu(
            t,
            &Vector3::new(1e300, -1e300, 1e300),
            &Vector3::new(1e300, 1e300, 0.0),
        );
        let e = est.estimate();
        for v in e
            .pos_ned_m
            .iter()
            .chain(e.vel_ned_m_s.iter())
            .chain(e.att.coords.iter())
        {
            assert!(v.is_finite(), "{e:?}");
        }
        assert!(
            (e.pos_ned_m - before.pos_ned_m).norm() < 0.1,
            "{e:?} vs {before:?}"
        );
        // And it keeps estimating afterwards.
        feed(
            &mut est,
            &mut sens,
            &q,
            &s,
            t,
            10.0,
            Vector3::zeros(),
            Vector3::zeros(),
        );
        let e = est.estimate();
        assert!((e.pos_ned_m - s.pos_ned_m).norm() < 2.0, "{e:?}");
        assert_attitude_close(&e, &s, "after the bad samples");
    }
}
