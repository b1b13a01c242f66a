//! The batched step of the training path: many vehicles stepped by the same code as one
//! ([`Quadcopter::step`]), in parallel over all cores with rayon. Vehicles are independent, so
//! the result is bit-identical to stepping them one by one (a test holds that).

use rayon::prelude::*;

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
    // A few tasks per thread balances the load when some vehicles are on the ground (cheaper).
    let chunk = n.div_ceil(threads * 4).max(MIN_VEHICLES_PER_TASK);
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
