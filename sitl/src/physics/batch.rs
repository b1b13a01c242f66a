//! The batched step of the training path: many vehicles stepped by the same code as one
//! ([`Quadcopter::step`]), those in the air [`LANES`] at a time, in parallel over all cores with
//! rayon. Vehicles are independent, so the result is bit-identical to stepping them one by one
//! (tests hold that).
//!
//! Call it from a worker of rayon's pool (inside `rayon::scope`, `ThreadPool::install`, or a
//! parallel iterator), as `sitl bench` does: the caller then steps its own share and the other
//! workers steal the rest. From outside the pool every step is handed to the pool while the
//! caller sleeps, two thread wake-ups per step: at 256 vehicles (14 us of work) that halved the
//! throughput on a busy machine (`sitl bench`: 4.0 M against 9.3 M vehicle-steps/s).

use rayon::prelude::*;

use super::lanes::LANES;
use super::quadcopter::Quadcopter;
use super::state::State;

/// Below this many vehicles per task the rayon split costs more than it gains.
const MIN_VEHICLES_PER_TASK: usize = 32;

/// Steps `states[i]` with `cmds[i]` (normalised commands, as [`Quadcopter::step`]) for
/// i < min(states.len(), cmds.len()), in parallel. Extra states (if `cmds` is shorter) are
/// not stepped. A `dt_s` that is not a finite positive number does nothing.
pub fn step_batch(quad: &Quadcopter, states: &mut [State], cmds: &[[f64; 4]], dt_s: f64) {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return;
    }
    let n = states.len().min(cmds.len());
    let (states, cmds) = (&mut states[..n], &cmds[..n]);
    let decay = quad.motor_lag().half_step_decay(dt_s);
    let threads = rayon::current_num_threads().max(1);
    if threads == 1 || n <= MIN_VEHICLES_PER_TASK {
        // Too little to split: not even a hand-over to the pool.
        quad.step_many(states, cmds, dt_s, decay);
        return;
    }
    // A few tasks per thread balances the load when some vehicles are on the ground (cheaper);
    // whole groups of lanes per task.
    let chunk = n
        .div_ceil(threads * 4)
        .max(MIN_VEHICLES_PER_TASK)
        .next_multiple_of(LANES);
    states
        .par_chunks_mut(chunk)
        .zip(cmds.par_chunks(chunk))
        .for_each(|(s, c)| quad.step_many(s, c, dt_s, decay));
}

/// The same as [`step_batch`] on the calling thread only.
pub fn step_batch_serial(quad: &Quadcopter, states: &mut [State], cmds: &[[f64; 4]], dt_s: f64) {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return;
    }
    quad.step_many(states, cmds, dt_s, quad.motor_lag().half_step_decay(dt_s));
}
