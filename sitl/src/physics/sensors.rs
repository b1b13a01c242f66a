//! Simulated sensors: IMU (accelerometer, gyroscope, magnetometer), GPS-like position and
//! velocity, barometer. Every noise source is drawn from one seeded generator, so the same
//! seed and the same states give the same samples (bit for bit).
//!
//! Noise models and their default figures follow PX4's Gazebo Classic sensor plugins
//! (`PX4-SITL_gazebo-classic`, `include/gazebo_imu_plugin.h` and `gazebo_gps_plugin.h`), which
//! take them from the ADIS16448 IMU datasheet: white noise given as a density (unit/sqrt(Hz),
//! discretised as density / sqrt(dt)), a bias that starts at a random turn-on value and
//! follows a first-order Gauss-Markov random walk with a correlation time.

use mission::rng::SplitMix64 as Rng;
use nalgebra::{UnitQuaternion, Vector3};

use super::preset::GRAVITY_M_S2;
use super::quadcopter::Quadcopter;
use super::state::State;

/// Sea-level standard pressure (Pa) and the ISA troposphere model constants
/// (ICAO Standard Atmosphere, Doc 7488: p = p0 (1 - L h / T0)^(g M / (R L))).
pub const SEA_LEVEL_PRESSURE_PA: f64 = 101_325.0;
const ISA_T0_K: f64 = 288.15;
const ISA_LAPSE_K_M: f64 = 0.0065;
/// g M / (R L) of the ISA troposphere.
const ISA_EXPONENT: f64 = 5.255_88;

/// Earth's field at PX4's default SITL home (Zurich, 47.3977 N, 8.5456 E), from the World
/// Magnetic Model 2020: total intensity about 0.48 gauss, inclination 63.3 deg (pointing
/// down), declination 2.6 deg east. Precise enough for a heading reference.
pub const EARTH_FIELD_GAUSS: f64 = 0.48;
pub const MAG_INCLINATION_RAD: f64 = 63.3 * std::f64::consts::PI / 180.0;
pub const MAG_DECLINATION_RAD: f64 = 2.6 * std::f64::consts::PI / 180.0;

/// Sensor rates of PX4's simulated sensors (`src/modules/simulation/`): the IMU at 250 Hz
/// (SIH samples it at min(IMU_GYRO_RATEMAX, IMU_INTEG_RATE), `simulator_sih/sih.cpp`,
/// 200-400 Hz; 250 Hz divides our 1 kHz physics), the magnetometer at 50 Hz
/// (`sensor_mag_sim/SensorMagSim.cpp`, `ScheduleOnInterval(20_ms)`), the barometer at 20 Hz
/// (`sensor_baro_sim/SensorBaroSim.cpp`, 50 ms) and GPS at 8 Hz
/// (`sensor_gps_sim/SensorGpsSim.cpp`, 125 ms).
pub const IMU_RATE_HZ: u32 = 250;
pub const MAG_RATE_HZ: u32 = 50;
pub const BARO_RATE_HZ: u32 = 20;
pub const GPS_RATE_HZ: u32 = 8;
/// Latency of a GPS fix, from measurement to the flight controller, us: what EKF2 assumes
/// by default (`EKF2_GPS_DELAY`, `src/modules/ekf2/params_gnss.yaml`: 110 ms). The
/// barometer's and magnetometer's are 0 (`EKF2_BARO_DELAY`, `EKF2_MAG_DELAY`).
pub const GPS_LATENCY_US: u64 = 110_000;

/// Full-scale ranges of the IMUs PX4's drivers configure (the ICM-42688-P at +-16 g and
/// +-2000 deg/s, `src/drivers/imu/invensense/icm42688p/ICM42688P.cpp`): each axis
/// saturates there.
pub const ACCEL_RANGE_M_S2: f64 = 16.0 * GRAVITY_M_S2;
pub const GYRO_RANGE_RAD_S: f64 = 2000.0 * std::f64::consts::PI / 180.0;

/// Noise figures. Defaults: PX4's Gazebo Classic plugins (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// Gyroscope white noise density, rad/s/sqrt(Hz) (gazebo_imu_plugin: 0.0003394).
    pub gyro_noise_density: f64,
    /// Gyroscope bias random walk, rad/s^2/sqrt(Hz) (3.8785e-5).
    pub gyro_random_walk: f64,
    /// Gyroscope bias correlation time, s (1000).
    pub gyro_bias_correlation_time_s: f64,
    /// Gyroscope turn-on bias sigma, rad/s (0.0087).
    pub gyro_turn_on_bias_sigma: f64,
    /// Accelerometer white noise density, m/s^2/sqrt(Hz) (0.004).
    pub accel_noise_density: f64,
    /// Accelerometer bias random walk, m/s^3/sqrt(Hz) (0.006).
    pub accel_random_walk: f64,
    /// Accelerometer bias correlation time, s (300).
    pub accel_bias_correlation_time_s: f64,
    /// Accelerometer turn-on bias sigma, m/s^2 (0.196).
    pub accel_turn_on_bias_sigma: f64,
    /// Magnetometer white noise, gauss per sample: twice the 2 mG resolution of the
    /// HMC5883L datasheet (a common PX4 magnetometer), 0.004.
    pub mag_noise_gauss: f64,
    /// GPS horizontal / vertical position white noise density, m/sqrt(Hz) (gazebo_gps_plugin:
    /// 2e-4 and 4e-4), and the random walk of the slowly wandering position error,
    /// m/s/sqrt(Hz), with its correlation time. The plugin's walk (2.0 / 4.0) wanders to tens
    /// of metres; ours (0.1 / 0.15 with 60 s) gives a stationary error of about 0.55 m / 0.8 m
    /// (sigma = walk * sqrt(tau / 2)), a u-blox M8-class receiver with SBAS.
    pub gps_xy_noise_density: f64,
    pub gps_z_noise_density: f64,
    pub gps_xy_random_walk: f64,
    pub gps_z_random_walk: f64,
    /// Correlation time of the GPS position error, s.
    pub gps_correlation_time_s: f64,
    /// GPS velocity noise density, m/s/sqrt(Hz) (0.2 horizontal, 0.4 vertical).
    pub gps_vxy_noise_density: f64,
    pub gps_vz_noise_density: f64,
    /// Barometer altitude noise, m per sample: MS5611 datasheet, RMS resolution 0.012 mbar at
    /// OSR 4096, about 0.1 m near sea level.
    pub baro_alt_noise_m: f64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        SensorNoise {
            gyro_noise_density: 0.000_339_4,
            gyro_random_walk: 3.8785e-5,
            gyro_bias_correlation_time_s: 1000.0,
            gyro_turn_on_bias_sigma: 0.0087,
            accel_noise_density: 0.004,
            accel_random_walk: 0.006,
            accel_bias_correlation_time_s: 300.0,
            accel_turn_on_bias_sigma: 0.196,
            mag_noise_gauss: 0.004,
            gps_xy_noise_density: 2.0e-4,
            gps_z_noise_density: 4.0e-4,
            gps_xy_random_walk: 0.1,
            gps_z_random_walk: 0.15,
            gps_correlation_time_s: 60.0,
            gps_vxy_noise_density: 0.2,
            gps_vz_noise_density: 0.4,
            baro_alt_noise_m: 0.1,
        }
    }
}

impl SensorNoise {
    /// No noise and no bias at all (ideal sensors).
    pub fn ideal() -> Self {
        SensorNoise {
            gyro_noise_density: 0.0,
            gyro_random_walk: 0.0,
            gyro_turn_on_bias_sigma: 0.0,
            accel_noise_density: 0.0,
            accel_random_walk: 0.0,
            accel_turn_on_bias_sigma: 0.0,
            mag_noise_gauss: 0.0,
            gps_xy_noise_density: 0.0,
            gps_z_noise_density: 0.0,
            gps_xy_random_walk: 0.0,
            gps_z_random_walk: 0.0,
            gps_vxy_noise_density: 0.0,
            gps_vz_noise_density: 0.0,
            baro_alt_noise_m: 0.0,
            ..SensorNoise::default()
        }
    }
}

/// One IMU sample, body FRD.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Specific force (what an accelerometer reads), m/s^2.
    pub accel_frd_m_s2: Vector3<f64>,
    /// Angular rate, rad/s.
    pub gyro_frd_rad_s: Vector3<f64>,
    /// Magnetic field, gauss.
    pub mag_frd_gauss: Vector3<f64>,
}

/// One GPS-like sample, local NED around home.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsSample {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    /// Horizontal and vertical position accuracy (1 sigma), m.
    pub eph_m: f64,
    pub epv_m: f64,
}

/// One barometer sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaroSample {
    pub abs_pressure_pa: f64,
    /// Pressure altitude (ISA), m above mean sea level.
    pub pressure_alt_m: f64,
    pub temperature_c: f64,
}

/// ISA pressure (Pa) at `alt_amsl_m`.
pub fn isa_pressure_pa(alt_amsl_m: f64) -> f64 {
    SEA_LEVEL_PRESSURE_PA * (1.0 - ISA_LAPSE_K_M * alt_amsl_m / ISA_T0_K).powf(ISA_EXPONENT)
}

/// ISA pressure altitude (m) of `pressure_pa`: the inverse of [`isa_pressure_pa`].
pub fn isa_pressure_altitude_m(pressure_pa: f64) -> f64 {
    ISA_T0_K / ISA_LAPSE_K_M
        * (1.0 - (pressure_pa / SEA_LEVEL_PRESSURE_PA).powf(1.0 / ISA_EXPONENT))
}

/// Earth's magnetic field in NED at home, gauss.
pub fn earth_field_ned_gauss() -> Vector3<f64> {
    let h = EARTH_FIELD_GAUSS * MAG_INCLINATION_RAD.cos();
    Vector3::new(
        h * MAG_DECLINATION_RAD.cos(),
        h * MAG_DECLINATION_RAD.sin(),
        EARTH_FIELD_GAUSS * MAG_INCLINATION_RAD.sin(),
    )
}

/// The sensors' generator: the workspace's SplitMix64 (`mission::rng`) on a seed offset from the
/// world's, its normals by the ziggurat ([`Rng::ziggurat_normal`]); portable and
/// bit-reproducible.
fn sensor_rng(seed: u64) -> Rng {
    Rng::new(seed ^ 0x5EED_5E75_0A5E_5EED)
}

/// Three independent normals scaled by `sigma`.
fn normal3(rng: &mut Rng, sigma: f64) -> Vector3<f64> {
    Vector3::new(
        rng.ziggurat_normal(),
        rng.ziggurat_normal(),
        rng.ziggurat_normal(),
    ) * sigma
}

/// First-order Gauss-Markov step of a bias b over dt: b' = b - b dt / tau + sigma_rw sqrt(dt) n
/// (the discretisation of gazebo_imu_plugin.cpp's `addNoise`).
fn gauss_markov(b: &mut Vector3<f64>, rng: &mut Rng, random_walk: f64, tau_s: f64, dt_s: f64) {
    let decay = if tau_s > 0.0 { dt_s / tau_s } else { 0.0 };
    *b = *b * (1.0 - decay) + normal3(rng, random_walk * dt_s.sqrt());
}

/// The sensors of one vehicle: noise figures, biases and the generator.
#[derive(Debug, Clone)]
pub struct Sensors {
    noise: SensorNoise,
    rng: Rng,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    gps_error_m: Vector3<f64>,
    /// Altitude of the local origin (home) above mean sea level, m.
    home_alt_amsl_m: f64,
}

impl Sensors {
    /// Sensors with `noise`, seeded; `home_alt_amsl_m` is the altitude of NED z = 0.
    pub fn new(noise: SensorNoise, seed: u64, home_alt_amsl_m: f64) -> Sensors {
        let mut rng = sensor_rng(seed);
        let gyro_bias = normal3(&mut rng, noise.gyro_turn_on_bias_sigma);
        let accel_bias = normal3(&mut rng, noise.accel_turn_on_bias_sigma);
        Sensors {
            noise,
            rng,
            gyro_bias,
            accel_bias,
            gps_error_m: Vector3::zeros(),
            home_alt_amsl_m,
        }
    }

    pub fn noise(&self) -> &SensorNoise {
        &self.noise
    }

    /// An IMU sample of `state` taken `dt_s` after the previous one.
    pub fn imu(&mut self, quad: &Quadcopter, state: &State, dt_s: f64) -> ImuSample {
        self.imu_of(state, &quad.specific_force_frd(state), dt_s)
    }

    /// An IMU sample of `state` whose true specific force is `specific_force_frd_m_s2`:
    /// for an accelerometer that reports what it integrated over its interval (PX4's IMU
    /// drivers publish delta velocities, `sensor_accel_fifo` -> `vehicle_imu`), including the
    /// ground's push at a touchdown. Each axis saturates at the sensor's full scale
    /// ([`ACCEL_RANGE_M_S2`], [`GYRO_RANGE_RAD_S`]).
    pub fn imu_of(
        &mut self,
        state: &State,
        specific_force_frd_m_s2: &Vector3<f64>,
        dt_s: f64,
    ) -> ImuSample {
        let n = self.noise;
        let dt = dt_s.max(1e-6);
        gauss_markov(
            &mut self.gyro_bias,
            &mut self.rng,
            n.gyro_random_walk,
            n.gyro_bias_correlation_time_s,
            dt,
        );
        gauss_markov(
            &mut self.accel_bias,
            &mut self.rng,
            n.accel_random_walk,
            n.accel_bias_correlation_time_s,
            dt,
        );
        let white = 1.0 / dt.sqrt();
        let gyro = state.omega_frd_rad_s
            + self.gyro_bias
            + normal3(&mut self.rng, n.gyro_noise_density * white);
        let accel = specific_force_frd_m_s2
            + self.accel_bias
            + normal3(&mut self.rng, n.accel_noise_density * white);
        let accel = accel.map(|a| a.clamp(-ACCEL_RANGE_M_S2, ACCEL_RANGE_M_S2));
        let gyro = gyro.map(|w| w.clamp(-GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S));
        let mag = body_from_world(&state.att, &earth_field_ned_gauss())
            + normal3(&mut self.rng, n.mag_noise_gauss);
        ImuSample {
            accel_frd_m_s2: accel,
            gyro_frd_rad_s: gyro,
            mag_frd_gauss: mag,
        }
    }

    /// A GPS sample of `state` taken `dt_s` after the previous one.
    pub fn gps(&mut self, state: &State, dt_s: f64) -> GpsSample {
        let n = self.noise;
        let dt = dt_s.max(1e-6);
        let rw = Vector3::new(
            n.gps_xy_random_walk * self.rng.ziggurat_normal(),
            n.gps_xy_random_walk * self.rng.ziggurat_normal(),
            n.gps_z_random_walk * self.rng.ziggurat_normal(),
        ) * dt.sqrt();
        let decay = (dt / n.gps_correlation_time_s.max(dt)).min(1.0);
        self.gps_error_m = self.gps_error_m * (1.0 - decay) + rw;
        let white = 1.0 / dt.sqrt();
        let pos_noise = Vector3::new(
            n.gps_xy_noise_density * white * self.rng.ziggurat_normal(),
            n.gps_xy_noise_density * white * self.rng.ziggurat_normal(),
            n.gps_z_noise_density * white * self.rng.ziggurat_normal(),
        );
        let vel_noise = Vector3::new(
            n.gps_vxy_noise_density * self.rng.ziggurat_normal(),
            n.gps_vxy_noise_density * self.rng.ziggurat_normal(),
            n.gps_vz_noise_density * self.rng.ziggurat_normal(),
        );
        // Reported accuracy: the stationary sigma of the error process, at least PX4's
        // simulated receiver's 0.3 m / 0.4 m (SensorGpsSim).
        let tau = n.gps_correlation_time_s;
        let eph = (n.gps_xy_random_walk * (tau / 2.0).sqrt()).max(0.3);
        let epv = (n.gps_z_random_walk * (tau / 2.0).sqrt()).max(0.4);
        GpsSample {
            pos_ned_m: state.pos_ned_m + self.gps_error_m + pos_noise,
            vel_ned_m_s: state.vel_ned_m_s + vel_noise,
            eph_m: if n.gps_xy_random_walk > 0.0 { eph } else { 0.0 },
            epv_m: if n.gps_z_random_walk > 0.0 { epv } else { 0.0 },
        }
    }

    /// A barometer sample of `state`.
    pub fn baro(&mut self, state: &State) -> BaroSample {
        let alt = self.home_alt_amsl_m - state.pos_ned_m.z
            + self.noise.baro_alt_noise_m * self.rng.ziggurat_normal();
        BaroSample {
            abs_pressure_pa: isa_pressure_pa(alt),
            pressure_alt_m: alt,
            temperature_c: ISA_T0_K - ISA_LAPSE_K_M * alt - 273.15,
        }
    }
}

fn body_from_world(att: &UnitQuaternion<f64>, v_ned: &Vector3<f64>) -> Vector3<f64> {
    att.inverse_transform_vector(v_ned)
}

/// Gravity as an accelerometer at rest reads it (body FRD, level): (0, 0, -g).
pub fn resting_specific_force_frd() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -GRAVITY_M_S2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::{ModelKind, Preset};

    fn quad() -> Quadcopter {
        Quadcopter::new(Preset::builtin("px4_quad").unwrap(), ModelKind::RigidBody)
    }

    #[test]
    fn ideal_sensors_read_the_true_state() {
        let q = quad();
        let mut s = State::hovering(q.preset(), Vector3::new(1.0, 2.0, -3.0), 0.3);
        s.omega_frd_rad_s = Vector3::new(0.1, -0.2, 0.3);
        let mut sens = Sensors::new(SensorNoise::ideal(), 7, 488.0);
        let imu = sens.imu(&q, &s, 0.004);
        assert!((imu.gyro_frd_rad_s - s.omega_frd_rad_s).norm() < 1e-12);
        assert!((imu.accel_frd_m_s2 - q.specific_force_frd(&s)).norm() < 1e-12);
        let gps = sens.gps(&s, 0.2);
        assert!((gps.pos_ned_m - s.pos_ned_m).norm() < 1e-12);
        let b = sens.baro(&s);
        assert!((b.pressure_alt_m - 491.0).abs() < 1e-9);
        assert!((isa_pressure_altitude_m(b.abs_pressure_pa) - 491.0).abs() < 1e-6);
    }

    #[test]
    fn landed_accelerometer_reads_one_g_up() {
        let q = quad();
        let s = State::landed(Vector3::zeros(), 0.0);
        let mut sens = Sensors::new(SensorNoise::ideal(), 1, 0.0);
        let a = sens.imu(&q, &s, 0.004).accel_frd_m_s2;
        assert!((a - resting_specific_force_frd()).norm() < 1e-9);
    }

    #[test]
    fn isa_pressure_matches_the_standard_table() {
        // ICAO standard atmosphere: 1000 m -> 89 874.6 Pa, 0 m -> 101 325 Pa.
        assert!((isa_pressure_pa(0.0) - 101_325.0).abs() < 1e-9);
        assert!((isa_pressure_pa(1000.0) - 89_874.6).abs() < 5.0);
    }

    #[test]
    fn magnetometer_points_north_and_down_when_level_facing_north() {
        let q = quad();
        let s = State::landed(Vector3::zeros(), 0.0);
        let mut sens = Sensors::new(SensorNoise::ideal(), 1, 0.0);
        let m = sens.imu(&q, &s, 0.004).mag_frd_gauss;
        assert!(m.x > 0.0 && m.z > 0.0 && m.y.abs() < 0.1 * m.x);
        // Facing east, the field's north component appears on the body's left (-y).
        let s = State::landed(Vector3::zeros(), std::f64::consts::FRAC_PI_2);
        let m = sens.imu(&q, &s, 0.004).mag_frd_gauss;
        assert!(m.y < 0.0 && m.x.abs() < 0.1 * m.y.abs());
    }

    #[test]
    fn noise_has_the_stated_size_and_is_seeded() {
        let q = quad();
        let s = State::hovering(q.preset(), Vector3::new(0.0, 0.0, -5.0), 0.0);
        let dt = 0.004;
        let mut a = Sensors::new(SensorNoise::default(), 42, 0.0);
        let mut b = Sensors::new(SensorNoise::default(), 42, 0.0);
        let n = 20_000;
        let mut gyro = Vec::with_capacity(n);
        for _ in 0..n {
            let x = a.imu(&q, &s, dt);
            let y = b.imu(&q, &s, dt);
            assert_eq!(x, y, "same seed, same samples");
            gyro.push(x.gyro_frd_rad_s.x);
        }
        let mean = gyro.iter().sum::<f64>() / n as f64;
        let sd = (gyro.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        let want = SensorNoise::default().gyro_noise_density / dt.sqrt();
        assert!((sd / want - 1.0).abs() < 0.1, "gyro sd {sd} vs {want}");
        let mut c = Sensors::new(SensorNoise::default(), 43, 0.0);
        assert_ne!(
            c.imu(&q, &s, dt),
            Sensors::new(SensorNoise::default(), 42, 0.0).imu(&q, &s, dt)
        );
    }

    #[test]
    fn gps_error_stays_gps_like() {
        let s = State::hovering(&Preset::builtin("px4_quad").unwrap(), Vector3::zeros(), 0.0);
        let mut sens = Sensors::new(SensorNoise::default(), 3, 0.0);
        let mut worst: f64 = 0.0;
        for _ in 0..10 * 60 * 5 {
            let g = sens.gps(&s, 0.2);
            worst = worst.max((g.pos_ned_m - s.pos_ned_m).xy().norm());
        }
        assert!(
            worst > 0.1 && worst < 25.0,
            "worst horizontal error {worst} m"
        );
    }
}
