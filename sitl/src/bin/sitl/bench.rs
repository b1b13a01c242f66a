//! `sitl bench` (a module of the binary; the library has no bench mode): batched physics
//! throughput, printed as `name: value unit` lines.
//!
//! What is measured is the training path: [`step_batch`] over `--vehicles` vehicles (RK4, motor
//! lag, ground contact, all cores through rayon), the same configuration as the reference in
//! issue 2 (L2F, "Learning to Fly in Seconds": Crazyflie, RK4 at 100 Hz, 256 vehicles). The
//! vehicles hover with small per-vehicle command offsets so that every step does the full
//! airborne work (attitude, rates and drag all change); each is put back at its start every
//! [`RESET_EVERY_STEPS`] steps so none drifts to the (cheaper) ground.

use std::time::{Duration, Instant};

use clap::Args;
use nalgebra::Vector3;

use sitl::physics::{ModelKind, Preset, Quadcopter, State, step_batch, step_batch_serial};

/// `--vehicles`: 1 to 1,000,000.
fn vehicles(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=1_000_000).contains(&n) => Ok(n),
        Ok(n) => Err(format!("{n}: expected 1 to 1000000 vehicles")),
        Err(e) => Err(format!("{e}: expected 1 to 1000000 vehicles")),
    }
}

/// Flags of `sitl bench`.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Vehicle preset (built-in name or a TOML file).
    #[arg(long, default_value = "crazyflie")]
    pub preset: String,
    /// Number of vehicles stepped together, 1 to 1,000,000 (a million states are 0.3 GB;
    /// more is an allocation failure, not a benchmark).
    #[arg(long, default_value_t = 256, value_parser = vehicles)]
    pub vehicles: usize,
    /// Physics step (s), in (0, 1]: a step beyond a second is not a physics step.
    #[arg(long, default_value_t = 0.01, value_parser = |s: &str| crate::flags::positive_up_to(s, 1.0))]
    pub dt: f64,
    /// Wall-clock duration of each measurement (s), in (0, 3600].
    #[arg(long, default_value_t = 3.0, value_parser = |s: &str| crate::flags::positive_up_to(s, 3600.0))]
    pub seconds: f64,
    /// Dynamics model: `rigid_body` (default) or `paper`.
    #[arg(long, default_value_t = ModelKind::RigidBody)]
    pub model: ModelKind,
}

/// Steps (per vehicle) between resets to the start state: 1 s of flight at 100 Hz.
pub const RESET_EVERY_STEPS: usize = 100;

/// The bench's vehicles: hovering 50 m up on a grid, each with its own small command offset
/// (within +-0.5 % of the hover command) so the attitudes wander as in flight.
fn fleet(quad: &Quadcopter, n: usize) -> (Vec<State>, Vec<[f64; 4]>) {
    let p = quad.preset();
    let hover = p.hover_command();
    let states = (0..n)
        .map(|i| {
            let pos = Vector3::new((i % 16) as f64 * 2.0, (i / 16) as f64 * 2.0, -50.0);
            State::hovering(p, pos, 0.0)
        })
        .collect();
    let cmds = (0..n)
        .map(|i| {
            let d = |k: usize| 0.005 * hover * (((i * 7 + k * 13) % 17) as f64 / 8.0 - 1.0);
            [hover + d(0), hover + d(1), hover + d(2), hover + d(3)]
        })
        .collect();
    (states, cmds)
}

/// Runs `step` over the fleet for about `seconds`; returns vehicle-steps per second.
fn measure(
    quad: &Quadcopter,
    n: usize,
    dt_s: f64,
    seconds: f64,
    step: fn(&Quadcopter, &mut [State], &[[f64; 4]], f64),
) -> f64 {
    // On a worker of rayon's pool, as a training loop runs: the batch's caller then takes its
    // own share of the vehicles instead of handing all of them over and sleeping.
    rayon::scope(|_| measure_here(quad, n, dt_s, seconds, step))
}

/// [`measure`] on the calling thread.
fn measure_here(
    quad: &Quadcopter,
    n: usize,
    dt_s: f64,
    seconds: f64,
    step: fn(&Quadcopter, &mut [State], &[[f64; 4]], f64),
) -> f64 {
    let (start, cmds) = fleet(quad, n);
    let mut states = start.clone();
    // Warm-up: thread pool, caches, branch predictors.
    for _ in 0..20 {
        step(quad, &mut states, &cmds, dt_s);
    }
    let budget = Duration::from_secs_f64(seconds.max(0.01));
    let t0 = Instant::now();
    let mut batches = 0usize;
    loop {
        for _ in 0..RESET_EVERY_STEPS {
            step(quad, &mut states, &cmds, dt_s);
        }
        batches += RESET_EVERY_STEPS;
        states.copy_from_slice(&start);
        if t0.elapsed() >= budget {
            break;
        }
    }
    let elapsed = t0.elapsed().as_secs_f64();
    std::hint::black_box(&states);
    (batches * n) as f64 / elapsed
}

/// Runs the benchmark and returns the report lines (`name: value unit`).
pub fn run(args: &BenchArgs) -> anyhow::Result<Vec<String>> {
    anyhow::ensure!(args.vehicles > 0, "--vehicles must be at least 1");
    anyhow::ensure!(
        args.dt.is_finite() && args.dt > 0.0,
        "--dt must be a positive number of seconds, got {}",
        args.dt
    );
    anyhow::ensure!(
        args.seconds.is_finite() && args.seconds > 0.0,
        "--seconds must be positive, got {}",
        args.seconds
    );
    let preset = Preset::load(&args.preset)?;
    let quad = Quadcopter::new(preset, args.model);
    let n = args.vehicles;
    let all = measure(&quad, n, args.dt, args.seconds, step_batch);
    let one = measure(&quad, n, args.dt, args.seconds / 3.0, step_batch_serial);
    Ok(vec![
        format!("preset: {}", quad.preset().name),
        format!("model: {}", args.model),
        format!("vehicles: {n}"),
        format!("dt_s: {}", args.dt),
        format!("threads: {}", rayon::current_num_threads()),
        format!("steps_per_s: {all:.0} vehicle-steps/s"),
        format!("ns_per_vehicle_step: {:.1} ns", 1e9 / all),
        format!("steps_per_s_one_thread: {one:.0} vehicle-steps/s"),
        format!("ns_per_step_one_thread: {:.1} ns", 1e9 / one),
        format!(
            "realtime_factor_per_vehicle: {:.0} x",
            all * args.dt / n as f64
        ),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_reports_its_figures_and_rejects_bad_flags() {
        let mut a = BenchArgs {
            preset: "crazyflie".into(),
            vehicles: 8,
            dt: 0.01,
            seconds: 0.01,
            model: ModelKind::RigidBody,
        };
        let lines = run(&a).unwrap();
        let v: f64 = lines
            .iter()
            .find_map(|l| l.strip_prefix("steps_per_s: "))
            .and_then(|v| v.strip_suffix(" vehicle-steps/s"))
            .unwrap()
            .parse()
            .unwrap();
        assert!(v > 0.0);
        a.vehicles = 0;
        assert!(run(&a).is_err());
        a.vehicles = 8;
        a.dt = f64::NAN;
        assert!(run(&a).is_err());
    }

    #[test]
    fn bench_fleet_stays_airborne_between_resets() {
        let q = Quadcopter::new(Preset::builtin("crazyflie").unwrap(), ModelKind::RigidBody);
        let (mut s, c) = fleet(&q, 64);
        for _ in 0..RESET_EVERY_STEPS {
            step_batch_serial(&q, &mut s, &c, 0.01);
        }
        assert!(s.iter().all(|s| !s.on_ground && s.is_finite()));
    }
}
