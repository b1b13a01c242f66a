//! The tasks an agent flies, one type each: [`hover::HoverTask`] (hold a point, the L2F hover
//! task) and [`gates::GatesTask`] (the seed paper's ordered checkpoints, sec. 3.2 and 4.2).
//!
//! A task owns where an episode starts, what the observation shows as the current and next
//! target, the reward of a step and when the episode ends. The environment
//! ([`super::vec_env`]) owns what both share: the physics, the observations, the episode record
//! and the restarts.
//!
//! Crashes are `sitl::physics::contact`'s: every task ends an episode at a
//! [`Contact::Crash`], and, as the seed paper's episodes do, at any ground contact
//! ([`Contact::Touchdown`] and [`Contact::Resting`] too): a racing policy never lands.

pub mod gates;
pub mod hover;

use super::vec_env::{Agent, Ctx};
use crate::config::TaskKind;
use autopilot::contract::GateView;
use mission::rng::Pcg64;
use nalgebra::{UnitQuaternion, Vector3};
use sitl::physics::Contact;

/// What one control step did to the vehicle, for the task to judge.
pub(super) struct Moved {
    /// Position before the step, NED m.
    pub p0: Vector3<f64>,
    /// Position after the step, NED m.
    pub p1: Vector3<f64>,
    /// Whether the state after the step is finite.
    pub finite: bool,
    /// Body rate after the step, rad/s.
    pub rate: f64,
    /// Squared change of the action over the step.
    pub da: f64,
    /// The vehicle's contact with the ground and the course's buildings after the step.
    pub contact: Contact,
}

/// What a task decided about one step.
#[derive(Debug, Default)]
pub(super) struct Verdict {
    /// The step's reward.
    pub r: f64,
    /// The episode ended.
    pub done: bool,
    /// It ended by a time limit, not a failure (bootstrap its value).
    pub truncated: bool,
    /// Mission complete (gates) / holding the point at the end (hover).
    pub success: bool,
    /// Ended by a crash.
    pub crash: bool,
    /// Ended by tau_max (gates).
    pub timeout: bool,
    /// Ended by crossing the gate's plane outside the frame (shaped `miss_radius_m`).
    pub missed: bool,
}

/// One task's rules.
pub(super) trait Task: Sync {
    /// Puts agent `a` at the start of a new episode (its common fields already cleared and its
    /// vehicle variant drawn). `failed`: the episode that just ended was a crash or a timeout.
    fn reset(&self, ctx: &Ctx, a: &mut Agent, failed: bool);
    /// The reward of the step `a` just flew, and whether it ended the episode.
    fn step(&self, ctx: &Ctx, a: &mut Agent, m: &Moved) -> Verdict;
    /// The current and next target as the observation shows them.
    fn targets(&self, ctx: &Ctx, a: &Agent) -> (GateView, GateView);
    /// For the critic: the fraction of time left (of the attempt or the episode, unclamped)
    /// and of the course still to fly.
    fn left(&self, ctx: &Ctx, a: &Agent) -> (f64, f64);
}

/// Whether a step's contact ends the episode as a crash: a crash, or any ground contact.
fn crashed(contact: &Contact) -> bool {
    match contact {
        Contact::Free => false,
        Contact::Resting | Contact::Touchdown { .. } | Contact::Crash(_) => true,
    }
}

/// The task of a configuration.
pub(super) fn of_kind(kind: TaskKind) -> &'static dyn Task {
    match kind {
        TaskKind::Hover => &hover::HoverTask,
        TaskKind::Gates => &gates::GatesTask,
    }
}

/// A vector with components uniform in `[-h, h]` (drawn x, y, z in that order).
fn uniform3(r: &mut Pcg64, h: f64) -> Vector3<f64> {
    let x = r.range(-h, h);
    let y = r.range(-h, h);
    let z = r.range(-h, h);
    Vector3::new(x, y, z)
}

/// A tilt about a random horizontal axis by an angle uniform in `[0, tilt]`.
fn random_tilt(r: &mut Pcg64, tilt: f64) -> UnitQuaternion<f64> {
    let axis_angle = r.range(0.0, std::f64::consts::TAU);
    let angle = r.range(0.0, tilt);
    let axis = nalgebra::Unit::new_normalize(Vector3::new(axis_angle.cos(), axis_angle.sin(), 0.0));
    UnitQuaternion::from_axis_angle(&axis, angle)
}
