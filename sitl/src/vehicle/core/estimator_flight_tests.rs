//! The estimate against the truth in flight: a hover and the default mission flown by the
//! own controller on the estimate, with PX4's sensor noise. Prints the error statistics
//! (`cargo test --release -p sitl estimate_error -- --nocapture`) and bounds them by what
//! PX4's EKF2 achieves in SITL (position within the GPS error of about half a metre,
//! attitude within 1-2 degrees).

use mavlink::dialects::common::*;
use nalgebra::Vector3;

use super::Vehicle;
use super::test_sim::*;

/// RMS and maximum of an error, per axis and of its norm.
#[derive(Debug, Default, Clone, Copy)]
struct Err3 {
    n: u64,
    sum_sq: [f64; 3],
    max: [f64; 3],
    norm_sum_sq: f64,
    norm_max: f64,
}

impl Err3 {
    fn add(&mut self, e: &Vector3<f64>) {
        self.n += 1;
        for i in 0..3 {
            self.sum_sq[i] += e[i] * e[i];
            self.max[i] = self.max[i].max(e[i].abs());
        }
        self.norm_sum_sq += e.norm_squared();
        self.norm_max = self.norm_max.max(e.norm());
    }
    fn merge(&mut self, o: &Err3) {
        self.n += o.n;
        for i in 0..3 {
            self.sum_sq[i] += o.sum_sq[i];
            self.max[i] = self.max[i].max(o.max[i]);
        }
        self.norm_sum_sq += o.norm_sum_sq;
        self.norm_max = self.norm_max.max(o.norm_max);
    }
    fn rms(&self) -> [f64; 3] {
        let n = self.n.max(1) as f64;
        self.sum_sq.map(|s| (s / n).sqrt())
    }
    fn norm_rms(&self) -> f64 {
        (self.norm_sum_sq / self.n.max(1) as f64).sqrt()
    }
    fn line(&self, name: &str, unit: &str, scale: f64) -> String {
        let r = self.rms();
        format!(
            "{name}: rms {:.3} {unit} (x {:.3} y {:.3} z {:.3}), max {:.3} {unit} (x {:.3} y {:.3} z {:.3})",
            self.norm_rms() * scale,
            r[0] * scale,
            r[1] * scale,
            r[2] * scale,
            self.norm_max * scale,
            self.max[0] * scale,
            self.max[1] * scale,
            self.max[2] * scale,
        )
    }
}

#[derive(Debug, Default, Clone, Copy)]
struct Errors {
    pos: Err3,
    vel: Err3,
    /// Attitude error as a rotation vector in body axes (x roll, y pitch, z yaw), rad.
    att: Err3,
    rate: Err3,
}

impl Errors {
    fn add(&mut self, v: &Vehicle) {
        let (s, e) = (v.state(), v.estimate());
        self.pos.add(&(e.pos_ned_m - s.pos_ned_m));
        self.vel.add(&(e.vel_ned_m_s - s.vel_ned_m_s));
        self.att.add(&(s.att.inverse() * e.att).scaled_axis());
        self.rate.add(&(e.omega_frd_rad_s - s.omega_frd_rad_s));
    }
    fn merge(&mut self, o: &Errors) {
        self.pos.merge(&o.pos);
        self.vel.merge(&o.vel);
        self.att.merge(&o.att);
        self.rate.merge(&o.rate);
    }
    fn print(&self, what: &str) {
        eprintln!("{what}: {} samples", self.pos.n);
        eprintln!("  {}", self.pos.line("position", "m", 1.0));
        eprintln!("  {}", self.vel.line("velocity", "m/s", 1.0));
        eprintln!(
            "  {}",
            self.att
                .line("attitude", "deg", 180.0 / std::f64::consts::PI)
        );
        eprintln!(
            "  {}",
            self.rate
                .line("rate", "deg/s", 180.0 / std::f64::consts::PI)
        );
    }
}

fn noisy_sim(seed: u64, mission: bool) -> Sim {
    Sim::with(|c| {
        c.noise = SensorNoise::default();
        c.seed = seed;
        if mission {
            c.mission = Some(c.world.default_mission().unwrap());
        }
    })
}

fn hover(seed: u64) -> Errors {
    let mut s = noisy_sim(seed, false);
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
        MavResult::MAV_RESULT_ACCEPTED,
        "{:?}",
        s.texts()
    );
    s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
    s.run(10.0);
    assert!(s.v.state().height_m() > 1.5, "took off: {:?}", s.v.state());
    let mut errs = Errors::default();
    for _ in 0..60 {
        s.run(0.5);
        errs.add(&s.v);
    }
    // Sampled every step for the rates (their noise is white).
    for _ in 0..2000 {
        s.run(0.001);
        errs.add(&s.v);
    }
    errs
}

fn mission(seed: u64) -> (Errors, u64) {
    let mut s = noisy_sim(seed, true);
    s.v.arm_and_start_mission().unwrap();
    let mut errs = Errors::default();
    let mut t = 0.0;
    while !s.v.finished() && t < 240.0 {
        s.run(0.02);
        t += 0.02;
        if s.v.armed() && !s.v.landed() && s.v.state().height_m() > 0.5 {
            errs.add(&s.v);
        }
    }
    assert!(!s.v.crashed(), "{:?}", s.texts());
    (errs, s.v.stats().gates_passed)
}

#[test]
fn estimate_error_in_hover_and_in_a_mission_is_px4_like() {
    let mut all_hover = Errors::default();
    let mut all_mission = Errors::default();
    for seed in 1..=3 {
        let h = hover(seed);
        h.print(&format!("hover, seed {seed}"));
        let (m, gates) = mission(seed);
        m.print(&format!("default mission, seed {seed}, {gates} gates"));
        let n = World::generate(WorldKind::Open, 1)
            .default_mission()
            .unwrap()
            .gates
            .len();
        assert_eq!(
            gates, n as u64,
            "seed {seed}: the own controller flies every gate"
        );
        all_hover.merge(&h);
        all_mission.merge(&m);
    }
    all_hover.print("hover, seeds 1-3");
    all_mission.print("default mission, seeds 1-3");
    let deg = 180.0 / std::f64::consts::PI;
    // Bounds (RMS over seeds 1-3) with their reasons:
    // - position: the simulated GPS wanders with a stationary error of 0.55 m per horizontal
    //   axis (`physics::sensors`), which any GPS-aided filter follows; 1 m.
    // - velocity: 0.3 m/s (EKF2_GPS_V_NOISE).
    // - attitude: in a still hover the accelerometer bias (turn-on sigma 0.2 m/s^2, the
    //   ADIS16448 figure of PX4's Gazebo plugin) cannot be told from a tilt of up to about a
    //   degree, nor a rotation about the magnetic field's direction from anything: EKF2 has
    //   the same blind direction; 2.5 deg. Manoeuvring makes both observable: 1 deg in the
    //   mission.
    // - rates: the gyro's white noise (0.3 deg/s per 250 Hz sample) and, in the mission, the
    //   age of the latest IMU sample (up to 4 ms) during fast rotations: 1 and 3 deg/s.
    for (what, e, att_deg, rate_deg_s) in [
        ("hover", all_hover, 2.5, 1.0),
        ("mission", all_mission, 1.0, 3.0),
    ] {
        assert!(
            e.pos.norm_rms() < 1.0,
            "{what}: {}",
            e.pos.line("position", "m", 1.0)
        );
        assert!(
            e.vel.norm_rms() < 0.3,
            "{what}: {}",
            e.vel.line("velocity", "m/s", 1.0)
        );
        assert!(
            e.att.norm_rms() * deg < att_deg,
            "{what}: {}",
            e.att.line("attitude", "deg", deg)
        );
        assert!(
            e.rate.norm_rms() * deg < rate_deg_s,
            "{what}: {}",
            e.rate.line("rate", "deg/s", deg)
        );
        // And the estimate is not the truth: the noise reaches the controllers.
        assert!(
            e.pos.norm_rms() > 0.01 && e.att.norm_rms() * deg > 0.01,
            "{what}: {e:?}"
        );
    }
}

#[test]
fn ideal_sensors_give_an_estimate_close_to_the_truth() {
    // `--no-noise`: no noise and no bias, the same rates and delays.
    let mut s = Sim::new();
    s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
    s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
    s.run(10.0);
    let mut errs = Errors::default();
    for _ in 0..100 {
        s.run(0.1);
        errs.add(&s.v);
    }
    errs.print("hover, ideal sensors");
    let deg = 180.0 / std::f64::consts::PI;
    assert!(
        errs.pos.norm_max < 0.05,
        "{}",
        errs.pos.line("position", "m", 1.0)
    );
    assert!(
        errs.vel.norm_max < 0.05,
        "{}",
        errs.vel.line("velocity", "m/s", 1.0)
    );
    assert!(
        errs.att.norm_max * deg < 0.1,
        "{}",
        errs.att.line("attitude", "deg", deg)
    );
}

#[test]
fn arming_is_refused_until_the_estimator_is_aligned() {
    let mut s = noisy_sim(1, false);
    // A vehicle whose estimator has not aligned yet (as one that has just booted).
    s.v.est = crate::vehicle::estimator::Estimator::new(
        Default::default(),
        PX4_SITL_HOME.alt_m,
        crate::physics::sensors::earth_field_ned_gauss(),
    );
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
        MavResult::MAV_RESULT_DENIED
    );
    assert!(
        s.texts()
            .iter()
            .any(|t| t == "Arming denied: attitude estimate not aligned"),
        "{:?}",
        s.texts()
    );
    // Standing still, it aligns within seconds (1 s of IMU samples, then the next GPS fix),
    // and arms.
    s.run(0.5);
    assert!(s.v.estimator_prearm_failure().is_some());
    let mut t = 0.5;
    while s.v.estimator_prearm_failure().is_some() && t < 5.0 {
        s.run(0.1);
        t += 0.1;
    }
    assert!(t > 0.9 && t < 3.0, "aligned after {t} s");
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
        MavResult::MAV_RESULT_ACCEPTED,
        "{:?}",
        s.texts()
    );
}
