//! The one definition of a vehicle's contact with the ground and the buildings: what counts
//! as a landing and what counts as a crash, for the flight controller (`vehicle`) and for
//! whoever else scores flights (training's episode rules).
//!
//! The physics ([`super::ground`]) only resolves the contact: a step that ends below the ground
//! plane puts the vehicle on it and keeps its speed at that moment in
//! [`State::touchdown_speed_m_s`]. Buildings are not physics at all (the mission crate's
//! [`World`] holds them). [`classify`] turns one step's result into a [`Contact`]:
//!
//! - a building within the vehicle's collision radius of its centre of mass is a crash
//!   ([`CrashKind::Obstacle`]), whatever the vehicle was doing;
//! - a touchdown (on the ground after this step, not before it) faster than
//!   [`CRASH_TOUCHDOWN_M_S`] is a crash ([`CrashKind::HardTouchdown`]);
//! - a slower touchdown is a landing ([`Contact::Touchdown`]);
//! - resting on the ground is [`Contact::Resting`], anything else [`Contact::Free`];
//! - a state that is not finite (a diverged integration) is a crash ([`CrashKind::Diverged`]).
//!
//! A caller with stricter rules (the paper's episodes end at any ground contact) matches on
//! the [`Contact`] rather than redefining the crash: `Touchdown` and `Resting` are the ground
//! contacts that are not crashes.

use mission::{Building, World};

use super::state::State;

/// A touchdown faster than this is a crash, m/s. Design value of this project: the landing
/// gear of a PX4 x500-class quad takes about 3 m/s (a drop from about 0.45 m, v = sqrt(2 g h));
/// PX4's own landings descend at MPC_LAND_SPEED = 0.7 m/s, far below it.
pub const CRASH_TOUCHDOWN_M_S: f64 = 3.0;

/// Why a contact is a crash.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CrashKind {
    /// A building came within the collision radius of the centre of mass.
    Obstacle,
    /// Touched the ground faster than [`CRASH_TOUCHDOWN_M_S`].
    HardTouchdown { speed_m_s: f64 },
    /// The state is not finite (the integration diverged).
    Diverged,
}

/// A vehicle's contact with the world after one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Contact {
    /// In the air, touching nothing.
    Free,
    /// On the ground since before this step (standing on its legs).
    Resting,
    /// Touched the ground during this step, at `speed_m_s` (at most [`CRASH_TOUCHDOWN_M_S`]):
    /// a landing.
    Touchdown { speed_m_s: f64 },
    /// A crash.
    Crash(CrashKind),
}

impl Contact {
    /// Whether this contact is a crash.
    pub fn is_crash(&self) -> bool {
        matches!(self, Contact::Crash(_))
    }

    /// Whether the vehicle touches the ground (resting, landing or crashed into it).
    pub fn on_ground(&self) -> bool {
        matches!(
            self,
            Contact::Resting
                | Contact::Touchdown { .. }
                | Contact::Crash(CrashKind::HardTouchdown { .. })
        )
    }
}

/// Classifies `state` after a step (see the module docs). `was_on_ground` is
/// `state.on_ground` before the step; `collision_radius_m` is the preset's
/// (`Preset::collision_radius_m`).
pub fn classify(
    state: &State,
    was_on_ground: bool,
    world: &World,
    collision_radius_m: f64,
) -> Contact {
    classify_among(state, was_on_ground, &world.buildings, collision_radius_m)
}

/// [`classify`] against the given buildings only: those a spatial index found near the
/// vehicle, for a caller that classifies every step of many vehicles.
pub fn classify_among<'a>(
    state: &State,
    was_on_ground: bool,
    buildings: impl IntoIterator<Item = &'a Building>,
    collision_radius_m: f64,
) -> Contact {
    if !state.is_finite() {
        return Contact::Crash(CrashKind::Diverged);
    }
    let p = &state.pos_ned_m;
    if buildings
        .into_iter()
        .any(|b| b.distance_m(p) <= collision_radius_m)
    {
        return Contact::Crash(CrashKind::Obstacle);
    }
    if !state.on_ground {
        return Contact::Free;
    }
    if was_on_ground {
        return Contact::Resting;
    }
    let speed_m_s = state.touchdown_speed_m_s;
    if speed_m_s > CRASH_TOUCHDOWN_M_S {
        Contact::Crash(CrashKind::HardTouchdown { speed_m_s })
    } else {
        Contact::Touchdown { speed_m_s }
    }
}

#[cfg(test)]
mod tests {
    use mission::WorldKind;
    use nalgebra::Vector3;

    use super::*;

    fn flying(z: f64) -> State {
        let mut s = State::landed(Vector3::zeros(), 0.0);
        s.on_ground = false;
        s.pos_ned_m.z = z;
        s
    }

    fn touched_down(speed_m_s: f64) -> State {
        let mut s = State::landed(Vector3::zeros(), 0.0);
        s.touchdown_speed_m_s = speed_m_s;
        s
    }

    #[test]
    fn in_the_air_of_the_open_field_is_free() {
        let w = World::generate(WorldKind::Open, 1);
        assert_eq!(classify(&flying(-5.0), false, &w, 0.3), Contact::Free);
    }

    #[test]
    fn touchdown_speed_decides_landing_or_crash() {
        let w = World::generate(WorldKind::Open, 1);
        let soft = classify(&touched_down(0.7), false, &w, 0.3);
        assert_eq!(soft, Contact::Touchdown { speed_m_s: 0.7 });
        assert!(!soft.is_crash() && soft.on_ground());
        // Exactly the limit is still a landing; above it a crash.
        assert!(!classify(&touched_down(CRASH_TOUCHDOWN_M_S), false, &w, 0.3).is_crash());
        assert_eq!(
            classify(&touched_down(3.5), false, &w, 0.3),
            Contact::Crash(CrashKind::HardTouchdown { speed_m_s: 3.5 })
        );
        // Already on the ground before the step: resting, whatever speed the last touchdown had.
        assert_eq!(
            classify(&touched_down(3.5), true, &w, 0.3),
            Contact::Resting
        );
    }

    #[test]
    fn a_building_within_the_radius_is_a_crash_even_at_rest() {
        let b = Building::on_ground(-1.0, 1.0, 2.0, 4.0, 10.0);
        let mut s = flying(-5.0);
        s.pos_ned_m.y = 1.8;
        assert_eq!(
            classify_among(&s, false, &[b], 0.3),
            Contact::Crash(CrashKind::Obstacle)
        );
        s.pos_ned_m.y = 1.6;
        assert_eq!(classify_among(&s, false, &[b], 0.3), Contact::Free);
        let mut r = touched_down(0.0);
        r.pos_ned_m.y = 1.9;
        assert!(classify_among(&r, true, &[b], 0.3).is_crash());
    }

    #[test]
    fn a_diverged_state_is_a_crash() {
        let w = World::generate(WorldKind::Open, 1);
        let mut s = flying(-5.0);
        s.vel_ned_m_s.x = f64::NAN;
        assert_eq!(
            classify(&s, false, &w, 0.3),
            Contact::Crash(CrashKind::Diverged)
        );
    }

    #[test]
    fn classify_agrees_with_the_worlds_clearance() {
        // The urban world's buildings: a crash exactly where the clearance is within reach.
        let w = World::generate(WorldKind::Urban, 3);
        for i in 0..400 {
            let p = Vector3::new(
                (i % 20) as f64 * 7.0 - 70.0,
                (i / 20) as f64 * 7.0 - 70.0,
                -3.0,
            );
            let mut s = flying(-3.0);
            s.pos_ned_m = p;
            let hit = w.clearance_m(&p) <= 0.5;
            assert_eq!(classify(&s, false, &w, 0.5).is_crash(), hit, "{p:?}");
        }
    }
}
