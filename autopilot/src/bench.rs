//! `autopilot --bench`: the control tick measured on a synthetic vehicle, without a
//! connection. The synthetic vehicle serves a mission over the real mission protocol and sends
//! states of a slow climbing circle.

use crate::contract::{ACT_DIM, OBS_DIM};
use crate::encoder::Encoder;
use crate::latency::LatencyHistogram;
use crate::link::{Actor, LinkConfig, PolicyLink, VEHICLE_COMPID};
use crate::report::RunReport;
use crate::runtime::{Policy, RuntimeError};
use mavlink::MavHeader;
use mavlink::dialects::common::{HIL_STATE_QUATERNION_DATA, MavMessage, MavMissionType};
use mission::Geo;
use mission::protocol::MissionServer;
use policy_wire::VehicleState;
use policy_wire::units::STANDARD_GRAVITY_M_S2;
use std::time::Instant;

/// Why the bench could not measure.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The synthetic vehicle did not get the link ready, or the policy's output stopped the
    /// command stream.
    #[error("bench: {0}")]
    Vehicle(String),
}

/// The policy with its inference timed into a histogram.
struct Timed<'a> {
    policy: &'a mut Policy,
    hist: &'a mut LatencyHistogram,
}

impl Actor for Timed<'_> {
    fn act(&mut self, obs: &[f32]) -> Result<[f32; ACT_DIM], RuntimeError> {
        let t0 = Instant::now();
        let r = self.policy.run(obs);
        self.hist.record(t0.elapsed());
        r
    }
}

fn sleep_until(t: Instant) {
    if let Some(wait) = t.checked_duration_since(Instant::now()) {
        std::thread::sleep(wait);
    }
}

/// Awake (polling the clock) until `t`.
fn spin_until(t: Instant) {
    while Instant::now() < t {
        std::hint::spin_loop();
    }
}

/// A synthetic vehicle state at tick `k` of a bench: a slow climbing circle around home with a
/// rocking, turning attitude, so every observation differs.
fn synthetic_state(home: &Geo, k: u64, rate_hz: f64) -> HIL_STATE_QUATERNION_DATA {
    let t = k as f64 / rate_hz;
    let ned = nalgebra::Vector3::new(
        5.0 * (0.3 * t).cos(),
        5.0 * (0.3 * t).sin(),
        -2.0 - 0.05 * t,
    );
    let (roll, pitch, yaw) = (0.1 * (2.0 * t).sin(), 0.1 * (1.7 * t).cos(), 0.3 * t);
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    // ZYX Euler angles to a quaternion (e.g. PX4 `matrix::Quaternion(Eulerf)`).
    let q = [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ];
    policy_wire::state::encode(
        home,
        &VehicleState {
            time_us: (t * 1e6) as u64 + 1,
            q_wxyz: q,
            omega_frd_rad_s: [0.2 * (2.0 * t).cos(), -0.17 * (1.7 * t).sin(), 0.3],
            pos_ned_m: ned.into(),
            vel_ned_m_s: [-1.5 * (0.3 * t).sin(), 1.5 * (0.3 * t).cos(), -0.05],
            specific_force_frd_m_s2: [0.0, 0.0, -STANDARD_GRAVITY_M_S2],
        },
    )
}

/// A link that has the home and the mission of the synthetic vehicle (a square of four gates),
/// downloaded from an in-process `MissionServer` over the real protocol; with the vehicle's
/// header and its home.
fn ready_link(policy: &Policy, rate_hz: f64) -> Result<(PolicyLink, MavHeader, Geo), BenchError> {
    let name = policy
        .path()
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let sysid = 1;
    let mut link = PolicyLink::new(LinkConfig {
        sysid,
        rate_hz,
        lockstep: true,
        policy_name: name,
        // The bench's synthetic vehicle does not describe itself: no handshake.
        expect: None,
        allow_mismatch: false,
        obs_stack: policy.input_dim() / OBS_DIM,
    });
    let home = mission::PX4_SITL_HOME;
    let vehicle = MavHeader {
        system_id: sysid.into(),
        component_id: VEHICLE_COMPID,
        sequence: 0,
    };
    // A square of four gates 10 m from home at 3 m altitude.
    let gates: Vec<mission::Gate> = (0..4)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::FRAC_PI_2;
            mission::Gate::new(
                nalgebra::Vector3::new(10.0 * a.cos(), 10.0 * a.sin(), -3.0),
                a + std::f64::consts::FRAC_PI_2,
            )
        })
        .collect();
    let mut server = MissionServer::new(sysid, VEHICLE_COMPID);
    server.set_items(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        mission::mission_to_items(&mission::Mission::new(home, gates)),
    );
    link.handle_timeout(0);
    link.handle_message(
        0,
        &vehicle,
        &MavMessage::HOME_POSITION(policy_wire::home::encode(&home, 0)),
    );
    link.handle_message(0, &vehicle, &server.current_message());
    for _ in 0..1000 {
        let mut moved = false;
        while let Some(m) = link.poll_transmit() {
            moved = true;
            server.handle_message(0, sysid, crate::link::AUTOPILOT_COMPID, &m);
        }
        while let Some(m) = server.poll_transmit() {
            moved = true;
            link.handle_message(0, &vehicle, &m);
        }
        if !moved {
            break;
        }
    }
    if link.gate_count() != Some(4) {
        return Err(BenchError::Vehicle(format!(
            "the synthetic mission did not load (gates: {:?})",
            link.gate_count()
        )));
    }
    Ok((link, vehicle, home))
}

/// `--bench-paced`: ticks one control period apart, the thread asleep in between (with the
/// warm-up: asleep until the wake margin before it, then awake until the tick).
#[derive(Debug, Clone, Copy)]
pub struct Pace {
    /// Warm up [`crate::scheduler::WARM_UP_LEAD`] before each tick, as the real-time loop does.
    pub warm_up: bool,
}

/// `autopilot --bench`: `ticks` control ticks (after 100 warm-up ticks that are not counted)
/// on synthetic states, through the same [`PolicyLink::tick`] and [`Encoder`] as a run, with
/// the mission downloaded from an in-process `MissionServer` over the real protocol. Back to
/// back, or with `pace` one per control period with the thread asleep in between
/// (`--bench-paced`), as the control loop runs in flight, with its warm-ups or without.
pub fn bench(policy: &mut Policy, ticks: u64, pace: Option<Pace>) -> Result<RunReport, BenchError> {
    const WARMUP: u64 = 100;
    let rate_hz = policy.metadata().control_rate_hz;
    let (mut link, vehicle, home) = ready_link(policy, rate_hz)?;
    let mut enc = Encoder::new(link.header());
    let mut report = RunReport::new();
    let mut scratch = LatencyHistogram::new();
    let mut bytes = 0usize;
    let period = std::time::Duration::from_secs_f64(1.0 / rate_hz);
    let start = Instant::now();
    for k in 0..(WARMUP + ticks) {
        if let Some(p) = pace {
            let due = start + period.mul_f64(k as f64);
            let lead = crate::scheduler::WARM_UP_LEAD;
            if p.warm_up
                && let Some(margin) = crate::scheduler::warm_up_margin(period, lead)
            {
                // Asleep until the wake margin before the warm-up, awake from then on until
                // the slot, as the loop waits (`Scheduler::poll_timeout`,
                // `Scheduler::spin_until`).
                sleep_until(due - lead - margin);
                spin_until(due - lead);
                let _ = policy.run(link.policy_input());
                report.warm_ups += 1;
                spin_until(due);
            }
            sleep_until(due);
        }
        let state = MavMessage::HIL_STATE_QUATERNION(synthetic_state(&home, k, rate_hz));
        link.handle_message(0, &vehicle, &state);
        let counted = k >= WARMUP;
        let hist = if counted {
            &mut report.inference
        } else {
            &mut scratch
        };
        let t0 = Instant::now();
        let out = link.tick(0, &mut Timed { policy, hist });
        let Some(out) = out else {
            if link.is_stopped() {
                return Err(BenchError::Vehicle(format!(
                    "the policy's output was faulty {} ticks in a row (tick {k}; {} NaN/inf and \
                     {} out-of-range values so far): nothing to measure",
                    crate::link::FAULT_RUN_LIMIT,
                    link.counters().non_finite,
                    link.counters().out_of_range
                )));
            }
            return Err(BenchError::Vehicle(format!(
                "tick {k} produced no command ({})",
                link.waiting(0).map(|w| w.to_string()).unwrap_or_default()
            )));
        };
        let frame = enc.encode(&MavMessage::HIL_ACTUATOR_CONTROLS(out.command));
        bytes += frame.raw_bytes().len();
        let dt = t0.elapsed();
        if counted {
            report.tick.record(dt);
        }
    }
    std::hint::black_box(bytes);
    // Discard the link's own messages (start text, heartbeat) and keep its counters.
    while link.poll_transmit().is_some() {}
    report.counters = *link.counters();
    Ok(report)
}
