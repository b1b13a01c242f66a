//! What an evaluation episode met at its gates (`train eval --events`): passes, crossings
//! outside the frame or the wrong way, and the crash or timeout that ended an attempt. The
//! gates task (`task::gates`) says when; this module says what is recorded.

use mission::{Crossing, Gate};
use nalgebra::Vector3;

/// What an evaluation episode met at its gates (`train eval --events`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateEventKind {
    /// Through the frame, the right way.
    Pass,
    /// Across the gate's plane outside the frame (either way).
    OutsideFrame,
    /// Through the frame against its passing direction.
    WrongWay,
    /// The attempt at the gate ended in a crash.
    Crash,
    /// The attempt at the gate ran out of tau_max.
    Timeout,
}

impl GateEventKind {
    /// The CSV name.
    pub fn name(self) -> &'static str {
        match self {
            GateEventKind::Pass => "pass",
            GateEventKind::OutsideFrame => "outside_frame",
            GateEventKind::WrongWay => "wrong_way",
            GateEventKind::Crash => "crash",
            GateEventKind::Timeout => "timeout",
        }
    }
}

/// One event of an evaluation episode at its current gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateEvent {
    /// What happened.
    pub kind: GateEventKind,
    /// The gate's index in the mission.
    pub gate: u32,
    /// Time into the episode, s.
    pub t_s: f64,
    /// Speed, m/s.
    pub speed_m_s: f64,
    /// Where the plane was crossed, from the gate's centre along its width (right) and height
    /// (down) axes, m; None for a crash or a timeout.
    pub at_m: Option<(f64, f64)>,
    /// How far inside the frame that point is, m: the distance to the nearest side when
    /// positive, and outside by the larger overshoot of the two axes when negative.
    pub clearance_m: Option<f64>,
}

impl GateEvent {
    /// The step `p0 -> p1` crossed gate `gate`'s plane (`g`, the true frame) as `c`: where it
    /// met the plane, in the frame's axes, and how far inside the frame that is.
    pub(crate) fn crossing(
        g: &Gate,
        gate: usize,
        c: Crossing,
        p0: &Vector3<f64>,
        p1: &Vector3<f64>,
        t_s: f64,
        speed_m_s: f64,
    ) -> Self {
        let (d0, d1) = (g.signed_distance(p0), g.signed_distance(p1));
        let at = p0 + (p1 - p0) * (d0 / (d0 - d1));
        let rel = at - g.center_ned_m;
        let (u, v) = (rel.dot(&g.right()), rel.dot(&g.down()));
        GateEvent {
            kind: match c {
                Crossing::Passed => GateEventKind::Pass,
                Crossing::WrongWay => GateEventKind::WrongWay,
                Crossing::OutsideFrame => GateEventKind::OutsideFrame,
            },
            gate: gate as u32,
            t_s,
            speed_m_s,
            at_m: Some((u, v)),
            clearance_m: Some((g.width_m / 2.0 - u.abs()).min(g.height_m / 2.0 - v.abs())),
        }
    }

    /// The attempt at gate `gate` ended in a crash (`crash`) or by tau_max.
    pub(crate) fn attempt_ended(crash: bool, gate: usize, t_s: f64, speed_m_s: f64) -> Self {
        GateEvent {
            kind: if crash {
                GateEventKind::Crash
            } else {
                GateEventKind::Timeout
            },
            gate: gate as u32,
            t_s,
            speed_m_s,
            at_m: None,
            clearance_m: None,
        }
    }
}
