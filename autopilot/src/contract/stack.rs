//! The stacked observation of contract version 2: the input row is the last `k` observations
//! of [`OBS_DIM`] slots each, the oldest first and the newest (this tick's) last, the order of
//! Stable-Baselines3's `VecFrameStack` on a flat observation. Each observation carries the
//! action of the tick before it (`last_action_*`), so the row holds the last `k` actions too.
//!
//! At the start of a run (an episode in training; in flight the first tick, or the first after
//! a gap) every frame is the first observation. SB3 fills with zeros instead; a zero rotation
//! matrix is no state a vehicle can be in, and a copy of the present is what a vehicle that has
//! been holding still would have seen.
//!
//! The trainer ([`push_frame`] on its observation rows) and the runtime ([`ObsStack`] per
//! vehicle) share this code, so both build the same row from the same frames.

use super::OBS_DIM;

/// Width of an input row of `k` stacked observations.
pub const fn input_dim(k: usize) -> usize {
    k * OBS_DIM
}

/// Writes `frame` as the newest observation of `row` (`k * OBS_DIM` long): with `fresh`, into
/// every frame (a start); otherwise the older frames move one place towards the front (the
/// oldest is dropped) and `frame` goes last.
pub fn push_frame(row: &mut [f32], frame: &[f32; OBS_DIM], fresh: bool) {
    debug_assert!(row.len() >= OBS_DIM && row.len().is_multiple_of(OBS_DIM));
    if fresh {
        for f in row.chunks_exact_mut(OBS_DIM) {
            f.copy_from_slice(frame);
        }
    } else {
        let n = row.len();
        row.copy_within(OBS_DIM.., 0);
        row[n - OBS_DIM..].copy_from_slice(frame);
    }
}

/// One vehicle's stacked input in flight: [`Self::push`] each tick's observation,
/// [`Self::restart`] after a gap (the next push fills every frame).
#[derive(Debug, Clone, PartialEq)]
pub struct ObsStack {
    row: Vec<f32>,
    started: bool,
}

impl ObsStack {
    /// A stack of `k >= 1` observations (allocated once here).
    pub fn new(k: usize) -> Self {
        ObsStack {
            row: vec![0.0; input_dim(k.max(1))],
            started: false,
        }
    }

    /// Number of observations stacked.
    pub fn frames(&self) -> usize {
        self.row.len() / OBS_DIM
    }

    /// Makes the next [`Self::push`] a start.
    pub fn restart(&mut self) {
        self.started = false;
    }

    /// Whether a push since the last restart has filled the row.
    pub fn started(&self) -> bool {
        self.started
    }

    /// Pushes this tick's observation.
    pub fn push(&mut self, frame: &[f32; OBS_DIM]) {
        push_frame(&mut self.row, frame, !self.started);
        self.started = true;
    }

    /// The input row, `frames() * OBS_DIM` long, oldest observation first.
    pub fn row(&self) -> &[f32] {
        &self.row
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(x: f32) -> [f32; OBS_DIM] {
        let mut f = [0.0; OBS_DIM];
        for (i, v) in f.iter_mut().enumerate() {
            *v = x + i as f32 * 0.001;
        }
        f
    }

    #[test]
    fn a_start_fills_every_frame_and_then_the_oldest_drops_out() {
        let mut s = ObsStack::new(3);
        assert_eq!(s.frames(), 3);
        assert_eq!(s.row().len(), 3 * OBS_DIM);
        s.push(&frame(1.0));
        for f in s.row().chunks(OBS_DIM) {
            assert_eq!(f, frame(1.0));
        }
        s.push(&frame(2.0));
        s.push(&frame(3.0));
        s.push(&frame(4.0));
        let got: Vec<&[f32]> = s.row().chunks(OBS_DIM).collect();
        assert_eq!(got, vec![&frame(2.0)[..], &frame(3.0)[..], &frame(4.0)[..]]);
        s.restart();
        s.push(&frame(9.0));
        assert!(s.row().chunks(OBS_DIM).all(|f| f == frame(9.0)));
    }

    #[test]
    fn a_stack_of_one_is_the_observation() {
        let mut s = ObsStack::new(1);
        s.push(&frame(1.0));
        s.push(&frame(5.0));
        assert_eq!(s.row(), &frame(5.0)[..]);
        assert_eq!(ObsStack::new(0).frames(), 1);
    }
}
