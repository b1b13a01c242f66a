//! The checkpoints one agent flies and the world they stand in, from the `mission` crate: its
//! default missions per world and seed, its gate-passing rule and its collision test.

use crate::config::WorldKind;
use autopilot::contract::GateView;
use mission::Gate;
use mission::World;
use nalgebra::Vector3;

/// An ordered list of gates, a start pose and a world.
#[derive(Debug, Clone)]
pub struct Course {
    gates: Vec<Gate>,
    /// The frames the pass and miss tests use: `gates`, or copies shrunk by a margin.
    pass_gates: Vec<Gate>,
    start_pos_ned_m: Vector3<f64>,
    start_yaw_rad: f64,
    world: Option<World>,
}

impl Course {
    /// No gates (hover).
    pub fn empty() -> Self {
        Course {
            gates: Vec::new(),
            pass_gates: Vec::new(),
            start_pos_ned_m: Vector3::zeros(),
            start_yaw_rad: 0.0,
            world: None,
        }
    }

    /// From explicit parts (tests, or a mission file).
    pub fn new(
        gates: Vec<Gate>,
        start_pos_ned_m: Vector3<f64>,
        world: Option<World>,
    ) -> Result<Self, String> {
        if gates.is_empty() {
            return Err("a course needs at least one gate".into());
        }
        if let Some(i) = gates.iter().position(|g| !g.is_valid()) {
            return Err(format!("gate {i} is not valid (non-finite or empty)"));
        }
        let d = gates[0].center_ned_m - start_pos_ned_m;
        Ok(Course {
            start_yaw_rad: d.y.atan2(d.x),
            pass_gates: gates.clone(),
            gates,
            start_pos_ned_m,
            world,
        })
    }

    /// The mission crate's mission of the task's world for `seed` with `n_check` gates (for
    /// N_check = 11 that is the world's default mission, `World::default_mission`), starting
    /// at its take-off point.
    pub fn for_world(world: WorldKind, seed: u64, n_check: usize) -> Result<Self, String> {
        let kind = match world {
            WorldKind::Open => mission::WorldKind::Open,
            WorldKind::Urban => mission::WorldKind::Urban,
        };
        let w = World::generate(kind, seed);
        let m = if n_check == mission::PAPER_N_CHECKPOINTS {
            w.default_mission()
        } else {
            w.generate_mission(
                mission::PX4_SITL_HOME,
                seed,
                n_check,
                &mission::mission::GenerateLimits::default(),
            )
        }
        .map_err(|e| e.to_string())?;
        Course::new(m.gates, mission::mission::TAKEOFF_POINT_NED_M, Some(w))
    }

    /// The same course whose pass and miss tests need `margin_m` of clearance inside each
    /// frame: width and height shrink by `2 margin_m`, to no less than half their size. The
    /// gates as observed ([`Course::view`]) keep their true size.
    pub fn with_pass_margin(mut self, margin_m: f64) -> Self {
        for (p, g) in self.pass_gates.iter_mut().zip(&self.gates) {
            p.width_m = (g.width_m - 2.0 * margin_m).max(g.width_m / 2.0);
            p.height_m = (g.height_m - 2.0 * margin_m).max(g.height_m / 2.0);
        }
        self
    }

    /// Number of gates.
    pub fn len(&self) -> usize {
        self.gates.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.gates.is_empty()
    }

    /// The gates.
    pub fn gates(&self) -> &[Gate] {
        &self.gates
    }

    /// Gate `i` as the policy sees it (the contract's view).
    pub fn view(&self, i: usize) -> GateView {
        let g = &self.gates[i];
        GateView {
            center_ned_m: [g.center_ned_m.x, g.center_ned_m.y, g.center_ned_m.z],
            yaw_rad: g.yaw_rad,
            pitch_rad: g.pitch_rad,
            width_m: g.width_m,
            height_m: g.height_m,
        }
    }

    /// Centre of gate `i`, NED m.
    pub fn centre(&self, i: usize) -> Vector3<f64> {
        self.gates[i].center_ned_m
    }

    /// Where an attempt at gate `i` starts (position, yaw): the mission start for 0 (facing the
    /// first gate), else the centre of gate i-1 facing its passing direction (the paper's
    /// "restarts from a new, random checkpoint", sec. 4.2).
    pub fn start_pose(&self, i: usize) -> (Vector3<f64>, f64) {
        if i == 0 || i > self.gates.len() {
            (self.start_pos_ned_m, self.start_yaw_rad)
        } else {
            let g = &self.gates[i - 1];
            (g.center_ned_m, g.yaw_rad)
        }
    }

    /// How the step p0 -> p1 crosses gate `i`'s plane, if it does (the mission crate's rule,
    /// on the frame shrunk by any pass margin).
    pub fn crossing(
        &self,
        i: usize,
        p0: &Vector3<f64>,
        p1: &Vector3<f64>,
    ) -> Option<mission::Crossing> {
        self.pass_gates.get(i).and_then(|g| g.crossing(p0, p1))
    }

    /// Whether the step p0 -> p1 passes gate `i` (the mission crate's rule, on the frame
    /// shrunk by any pass margin).
    pub fn crossed(&self, i: usize, p0: &Vector3<f64>, p1: &Vector3<f64>) -> bool {
        self.pass_gates.get(i).is_some_and(|g| g.crossed(p0, p1))
    }

    /// Whether a sphere at `p` of radius `r` hits the world (buildings, or the centre at or
    /// below the ground); false without a world.
    pub fn collides(&self, p: &Vector3<f64>, r: f64) -> bool {
        self.world.as_ref().is_some_and(|w| w.collides(p, r))
    }
}
