//! Missions: an ordered list of gates around a geodetic home, progress along it, and the
//! default missions of the paper (Table 2: N_check = 11, "different heights and with
//! different orientations", assumption 4; Figures 2 and 3).

use crate::angle::wrap_pi;
use crate::gate::{Crossing, DEFAULT_GATE_HEIGHT_M, Gate};
use crate::geo::{Geo, PX4_SITL_HOME};
use crate::rng::SplitMix64;
use crate::world::{World, WorldKind};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Number of checkpoints of the paper's missions (Table 2, N_check).
pub const PAPER_N_CHECKPOINTS: usize = 11;

/// An ordered list of gates to pass, in local NED around `home` (paper 2.1, assumption 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mission {
    pub home: Geo,
    pub gates: Vec<Gate>,
}

impl Mission {
    pub fn new(home: Geo, gates: Vec<Gate>) -> Self {
        Self { home, gates }
    }
}

/// What one step did to the progress along a mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// Nothing happened.
    None,
    /// Gate `index`, the next one, was passed.
    Passed { index: usize },
    /// The next gate's plane was crossed inside its rectangle the wrong way.
    WrongWay { index: usize },
    /// The next gate's plane was crossed outside its rectangle.
    Missed { index: usize },
}

/// Progress along a mission: gates count only in order (assumption 5); passing another gate
/// than the next one, the wrong way or outside the frame is not a pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Progress {
    next: usize,
}

impl Progress {
    pub fn new() -> Self {
        Self { next: 0 }
    }

    /// Start with gate `next` as the next one to pass (the paper restarts episodes from a
    /// random checkpoint, section 4.2).
    pub fn starting_at(next: usize) -> Self {
        Self { next }
    }

    /// Index of the next gate to pass (== number of gates when complete).
    pub fn next_gate(&self) -> usize {
        self.next
    }

    pub fn is_complete(&self, mission: &Mission) -> bool {
        self.next >= mission.gates.len()
    }

    /// Account for one step `p0 -> p1` of the centre of mass.
    pub fn step(&mut self, mission: &Mission, p0: &Vector3<f64>, p1: &Vector3<f64>) -> StepOutcome {
        let Some(gate) = mission.gates.get(self.next) else {
            return StepOutcome::None;
        };
        let index = self.next;
        match gate.crossing(p0, p1) {
            Some(Crossing::Passed) => {
                self.next += 1;
                StepOutcome::Passed { index }
            }
            Some(Crossing::WrongWay) => StepOutcome::WrongWay { index },
            Some(Crossing::OutsideFrame) => StepOutcome::Missed { index },
            None => StepOutcome::None,
        }
    }
}

/// Why a mission could not be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GenerateError {
    #[error("no mission of {n} checkpoints fits the {kind} world of seed {seed}")]
    NoFit {
        kind: WorldKind,
        seed: u64,
        n: usize,
    },
}

/// Limits of generated missions, sized for a ~2 kg quadcopter (DESIGN.md: a PX4 reference
/// quad of 1.5-2 kg) flying at a few m/s: a leg is a few seconds of flight, well inside the
/// paper's tau_max = 5 s per checkpoint only at ~5 m/s, which is why legs stay short.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenerateLimits {
    /// Leg length (3-D, gate centre to gate centre), m.
    pub leg_m: (f64, f64),
    /// Gate centre height above ground, m.
    pub height_m: (f64, f64),
    /// Gate width, m.
    pub width_m: (f64, f64),
    /// Gate height, m.
    pub gate_height_m: (f64, f64),
    /// Largest angle between a gate's normal and the leg arriving at it, rad.
    pub max_approach_angle_rad: f64,
    /// Largest angle between a gate's normal and the leg leaving it (horizontal), rad.
    pub max_turn_rad: f64,
    /// Largest climb or descent angle of a leg, rad.
    pub max_climb_rad: f64,
    /// Clearance of legs and gate frames from buildings, m.
    pub clearance_m: f64,
    /// Smallest distance between two gate centres, m.
    pub min_gate_spacing_m: f64,
}

impl Default for GenerateLimits {
    fn default() -> Self {
        Self {
            leg_m: (8.0, 25.0),
            height_m: (2.5, 15.0),
            width_m: (3.0, 4.0),
            gate_height_m: (DEFAULT_GATE_HEIGHT_M, DEFAULT_GATE_HEIGHT_M),
            max_approach_angle_rad: 35f64.to_radians(),
            max_turn_rad: 80f64.to_radians(),
            max_climb_rad: 30f64.to_radians(),
            clearance_m: 2.0,
            min_gate_spacing_m: 6.0,
        }
    }
}

/// Where a generated mission's first leg starts: above home, after a vertical take-off, m NED.
pub const TAKEOFF_POINT_NED_M: Vector3<f64> = Vector3::new(0.0, 0.0, -2.0);

impl World {
    /// The default mission of this world: [`PAPER_N_CHECKPOINTS`] gates drawn from the
    /// world's seed, home at the PX4 SITL default. Same world, same mission.
    pub fn default_mission(&self) -> Result<Mission, GenerateError> {
        self.generate_mission(
            PX4_SITL_HOME,
            self.seed,
            PAPER_N_CHECKPOINTS,
            &GenerateLimits::default(),
        )
    }

    /// `n` gates drawn from `seed`, never inside a building nor with a leg through one: a
    /// random walk from the take-off point where every leg and gate keeps `limits` (length,
    /// height, turn, climb, clearance), with backtracking when a walk gets stuck. A pure
    /// function of the world, `home`, `seed`, `n` and `limits`.
    pub fn generate_mission(
        &self,
        home: Geo,
        seed: u64,
        n: usize,
        limits: &GenerateLimits,
    ) -> Result<Mission, GenerateError> {
        const CANDIDATES_PER_GATE: usize = 400;
        const RESTARTS: u64 = 64;
        for restart in 0..RESTARTS {
            let mut rng = SplitMix64::derived(seed, 2 + restart);
            let mut gates: Vec<Gate> = Vec::with_capacity(n);
            let mut failures = 0usize;
            while gates.len() < n {
                match (0..CANDIDATES_PER_GATE)
                    .find_map(|_| self.candidate(&mut rng, &gates, limits))
                {
                    Some(g) => gates.push(g),
                    None => {
                        // Stuck: step back one gate (or give up this walk).
                        failures += 1;
                        if gates.pop().is_none() || failures > 4 * n + 8 {
                            break;
                        }
                    }
                }
            }
            if gates.len() == n {
                return Ok(Mission { home, gates });
            }
        }
        Err(GenerateError::NoFit {
            kind: self.kind,
            seed,
            n,
        })
    }

    /// One random candidate for the gate after `gates`, or None if it breaks a limit.
    fn candidate(
        &self,
        rng: &mut SplitMix64,
        gates: &[Gate],
        lim: &GenerateLimits,
    ) -> Option<Gate> {
        let (from, heading) = match gates.last() {
            Some(g) => (g.center_ned_m, g.yaw_rad),
            // First leg: any direction from above home.
            None => (TAKEOFF_POINT_NED_M, rng.range(-PI, PI)),
        };
        // Leg heading: open field, anywhere within the turn limit; urban, mostly straight on
        // or a right-angle turn (streets are a grid), which is what fits between buildings.
        let turn = match self.kind {
            WorldKind::Open => rng.range(-lim.max_turn_rad, lim.max_turn_rad),
            WorldKind::Urban => {
                let base = match rng.next_u64() % 4 {
                    0 | 1 => 0.0,
                    2 => PI / 2.0,
                    _ => -PI / 2.0,
                };
                (base + rng.range(-0.35, 0.35)).clamp(-lim.max_turn_rad, lim.max_turn_rad)
            }
        };
        let leg_heading = if gates.is_empty() {
            heading
        } else {
            heading + turn
        };
        let len = rng.range(lim.leg_m.0, lim.leg_m.1);
        let height = rng.range(lim.height_m.0, lim.height_m.1);
        let dz = -height - from.z; // NED: the new z is -height
        if dz.abs() >= len * lim.max_climb_rad.sin() {
            return None;
        }
        let horizontal = (len * len - dz * dz).sqrt();
        let to = from
            + Vector3::new(
                horizontal * leg_heading.cos(),
                horizontal * leg_heading.sin(),
                dz,
            );
        // Gate orientation: the arriving leg's heading, turned by up to the approach limit
        // so gates face different ways (assumption 4) yet stay passable from the leg.
        let yaw_offset = rng.range(-lim.max_approach_angle_rad, lim.max_approach_angle_rad) * 0.7;
        let gate = Gate {
            center_ned_m: to,
            yaw_rad: wrap_pi(leg_heading + yaw_offset),
            pitch_rad: 0.0,
            width_m: rng.range(lim.width_m.0, lim.width_m.1),
            height_m: rng.range(lim.gate_height_m.0, lim.gate_height_m.1),
        };
        self.admissible(&from, &gate, gates, lim).then_some(gate)
    }

    /// Every rule a generated gate and the leg to it obey.
    fn admissible(
        &self,
        from: &Vector3<f64>,
        gate: &Gate,
        gates: &[Gate],
        lim: &GenerateLimits,
    ) -> bool {
        let to = gate.center_ned_m;
        let leg = to - from;
        // Inside the field, with room to fly around the gate.
        let room = lim.leg_m.0;
        if to.x.abs() > self.half_extent_m - room || to.y.abs() > self.half_extent_m - room {
            return false;
        }
        // Bottom edge above the ground.
        if -to.z - gate.height_m / 2.0 < 0.5 {
            return false;
        }
        // Arrives within the approach angle of the normal.
        if leg.normalize().dot(&gate.normal()) < lim.max_approach_angle_rad.cos() {
            return false;
        }
        // Leaves the previous gate forward (within the turn limit, horizontally).
        if let Some(prev) = gates.last() {
            let h = Vector3::new(leg.x, leg.y, 0.0);
            let n = prev.normal();
            let nh = Vector3::new(n.x, n.y, 0.0);
            if h.norm() < 1e-9 || h.normalize().dot(&nh.normalize()) < lim.max_turn_rad.cos() {
                return false;
            }
        }
        // Clear of buildings: the leg, the frame's edges, and a straight run through the gate.
        if !self.segment_clear(from, &to, lim.clearance_m) {
            return false;
        }
        let c = gate.corners();
        for k in 0..4 {
            if !self.segment_clear(&c[k], &c[(k + 1) % 4], lim.clearance_m) {
                return false;
            }
        }
        let run = gate.normal() * 3.0;
        if !self.segment_clear(
            &(to - run),
            &(to + run),
            lim.clearance_m + gate.width_m / 2.0,
        ) {
            return false;
        }
        // Apart from earlier gates; the new leg not through an earlier gate's opening and no
        // earlier leg through the new one's (with a metre of margin around the frame).
        let mut prev_point = TAKEOFF_POINT_NED_M;
        for g in gates {
            if (g.center_ned_m - to).norm() < lim.min_gate_spacing_m {
                return false;
            }
            let grown = |g: &Gate| Gate {
                width_m: g.width_m + 2.0,
                height_m: g.height_m + 2.0,
                ..*g
            };
            // (The leg starts at the centre of the last gate, on its plane: never a crossing.)
            if matches!(
                grown(g).crossing(from, &to),
                Some(Crossing::Passed | Crossing::WrongWay)
            ) {
                return false;
            }
            if matches!(
                grown(gate).crossing(&prev_point, &g.center_ned_m),
                Some(Crossing::Passed | Crossing::WrongWay)
            ) {
                return false;
            }
            prev_point = g.center_ned_m;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_mission(w: &World, m: &Mission, lim: &GenerateLimits) {
        assert_eq!(m.gates.len(), PAPER_N_CHECKPOINTS);
        let mut from = TAKEOFF_POINT_NED_M;
        let mut heights = Vec::new();
        let mut yaws = Vec::new();
        for (i, g) in m.gates.iter().enumerate() {
            assert!(g.is_valid());
            let c = g.center_ned_m;
            let leg = (c - from).norm();
            assert!(
                leg >= lim.leg_m.0 - 1e-9 && leg <= lim.leg_m.1 + 1e-9,
                "leg {i}: {leg} m"
            );
            assert!(
                -c.z >= lim.height_m.0 && -c.z <= lim.height_m.1,
                "gate {i} height {}",
                -c.z
            );
            assert!(
                w.clearance_m(&c) >= lim.clearance_m,
                "gate {i} in or near a building"
            );
            assert!(
                w.segment_clear(&from, &c, lim.clearance_m),
                "leg {i} through a building"
            );
            assert!(!w.collides(&c, 1.0));
            // Flying the leg straight passes the gate: the polyline is a valid trajectory.
            let mut p = Progress::starting_at(i);
            let beyond = c + (c - from).normalize() * 0.5;
            assert_eq!(
                p.step(m, &from, &beyond),
                StepOutcome::Passed { index: i },
                "gate {i}"
            );
            heights.push(-c.z);
            yaws.push(g.yaw_rad);
            from = c;
        }
        // Different heights and orientations (assumption 4).
        let spread = |v: &[f64]| {
            v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(spread(&heights) > 3.0, "heights {heights:?}");
        assert!(spread(&yaws) > 0.5, "yaws {yaws:?}");
    }

    #[test]
    fn default_missions_obey_the_limits_in_both_worlds() {
        let lim = GenerateLimits::default();
        for kind in [WorldKind::Open, WorldKind::Urban] {
            for seed in 0..25 {
                let w = World::generate(kind, seed);
                let m = w
                    .default_mission()
                    .unwrap_or_else(|e| panic!("{kind} {seed}: {e}"));
                check_mission(&w, &m, &lim);
            }
        }
    }

    #[test]
    fn same_seed_same_mission() {
        let w = World::generate(WorldKind::Urban, 9);
        assert_eq!(w.default_mission(), w.default_mission());
        let w2 = World::generate(WorldKind::Urban, 10);
        assert_ne!(
            w.default_mission().unwrap().gates,
            w2.default_mission().unwrap().gates
        );
    }

    #[test]
    fn progress_counts_only_the_next_gate_in_order() {
        let g0 = Gate::new(Vector3::new(10.0, 0.0, -5.0), 0.0);
        let g1 = Gate::new(Vector3::new(20.0, 0.0, -5.0), 0.0);
        let m = Mission::new(PX4_SITL_HOME, vec![g0, g1]);
        let mut p = Progress::new();
        // Passing gate 1 first does not count.
        let a = Vector3::new(19.0, 0.0, -5.0);
        let b = Vector3::new(21.0, 0.0, -5.0);
        assert_eq!(p.step(&m, &a, &b), StepOutcome::None);
        assert_eq!(p.next_gate(), 0);
        // Wrong way through gate 0.
        let (a, b) = (Vector3::new(11.0, 0.0, -5.0), Vector3::new(9.0, 0.0, -5.0));
        assert_eq!(p.step(&m, &a, &b), StepOutcome::WrongWay { index: 0 });
        // Beside gate 0.
        let (a, b) = (Vector3::new(9.0, 5.0, -5.0), Vector3::new(11.0, 5.0, -5.0));
        assert_eq!(p.step(&m, &a, &b), StepOutcome::Missed { index: 0 });
        // Through gate 0, then gate 1.
        let (a, b) = (Vector3::new(9.0, 0.0, -5.0), Vector3::new(11.0, 0.0, -5.0));
        assert_eq!(p.step(&m, &a, &b), StepOutcome::Passed { index: 0 });
        let (a, b) = (Vector3::new(19.0, 0.0, -5.0), Vector3::new(21.0, 0.0, -5.0));
        assert_eq!(p.step(&m, &a, &b), StepOutcome::Passed { index: 1 });
        assert!(p.is_complete(&m));
        assert_eq!(p.step(&m, &a, &b), StepOutcome::None);
    }
}
