//! The checkpoints one agent flies and the world they stand in, from the `mission` crate: its
//! default missions per world and seed, its gate-passing rule and its collision test.

use crate::config::WorldKind;
use autopilot::contract::GateView;
use mission::Gate;
use mission::World;
use nalgebra::Vector3;
use sitl::physics::State;
use sitl::physics::contact::{self, Contact};

/// An ordered list of gates, a start pose and a world.
#[derive(Debug, Clone)]
pub struct Course {
    gates: Vec<Gate>,
    /// The frames the pass and miss tests use: `gates`, or copies shrunk by a margin.
    pass_gates: Vec<Gate>,
    start_pos_ned_m: Vector3<f64>,
    start_yaw_rad: f64,
    world: Option<World>,
    /// The world's buildings by grid cell, for the per-step collision test.
    grid: Option<BuildingGrid>,
}

/// Side of a [`BuildingGrid`] cell, m.
const GRID_CELL_M: f64 = 4.0;
/// A grid answers for spheres up to this radius, m (larger ones test every building).
const GRID_REACH_M: f64 = 1.0;

/// The buildings of a world by cell of a horizontal grid: a cell lists every building whose
/// footprint, grown by `GRID_REACH_M`, overlaps it, so a sphere of at most that radius
/// centred in the cell can touch no other. The answer is the world's own test
/// (`World::collides_among`) over fewer buildings: the same answer, bit for bit.
#[derive(Debug, Clone)]
struct BuildingGrid {
    /// South-west corner (north, east), m.
    origin: [f64; 2],
    /// Cells along north and east.
    dims: [usize; 2],
    /// Cell `c`'s buildings are `members[starts[c]..starts[c + 1]]` (indices into the world's).
    starts: Vec<u32>,
    members: Vec<u32>,
}

impl BuildingGrid {
    fn new(world: &World) -> Option<Self> {
        let b = &world.buildings;
        if b.is_empty() {
            return None;
        }
        let lo = |i: usize| {
            b.iter()
                .map(|x| x.min_ned_m[i])
                .fold(f64::INFINITY, f64::min)
        };
        let hi = |i: usize| {
            b.iter()
                .map(|x| x.max_ned_m[i])
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let origin = [lo(0) - GRID_REACH_M, lo(1) - GRID_REACH_M];
        let dims = [0, 1].map(|i| {
            (((hi(i) + GRID_REACH_M - origin[i]) / GRID_CELL_M).floor() as usize + 1).max(1)
        });
        let span = |x: &mission::Building, i: usize| {
            let c = |v: f64| {
                (((v - origin[i]) / GRID_CELL_M).floor().max(0.0) as usize).min(dims[i] - 1)
            };
            c(x.min_ned_m[i] - GRID_REACH_M)..=c(x.max_ned_m[i] + GRID_REACH_M)
        };
        let mut cells: Vec<Vec<u32>> = vec![Vec::new(); dims[0] * dims[1]];
        for (k, x) in b.iter().enumerate() {
            for i in span(x, 0) {
                for j in span(x, 1) {
                    cells[i * dims[1] + j].push(k as u32);
                }
            }
        }
        let mut starts = Vec::with_capacity(cells.len() + 1);
        let mut members = Vec::new();
        for c in &cells {
            starts.push(members.len() as u32);
            members.extend_from_slice(c);
        }
        starts.push(members.len() as u32);
        Some(BuildingGrid {
            origin,
            dims,
            starts,
            members,
        })
    }

    /// The buildings a sphere centred at `p` (radius at most `GRID_REACH_M`) may touch.
    fn near(&self, p: &Vector3<f64>) -> &[u32] {
        let i = ((p.x - self.origin[0]) / GRID_CELL_M).floor();
        let j = ((p.y - self.origin[1]) / GRID_CELL_M).floor();
        if !(i >= 0.0 && j >= 0.0 && i < self.dims[0] as f64 && j < self.dims[1] as f64) {
            return &[];
        }
        let c = i as usize * self.dims[1] + j as usize;
        &self.members[self.starts[c] as usize..self.starts[c + 1] as usize]
    }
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
            grid: None,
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
            grid: world.as_ref().and_then(BuildingGrid::new),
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

    /// The vehicle's contact with the ground and this course's buildings after a step
    /// (`sitl::physics::contact`'s one classification), the buildings from the grid near it
    /// as in [`Course::collides`]. `was_on_ground`: `state.on_ground` before the step; `r`:
    /// the preset's collision radius.
    pub fn contact(&self, state: &State, was_on_ground: bool, r: f64) -> Contact {
        let Some(w) = &self.world else {
            return contact::classify_among(state, was_on_ground, [], r);
        };
        match &self.grid {
            Some(g) if r <= GRID_REACH_M => {
                let near = g.near(&state.pos_ned_m).iter();
                contact::classify_among(
                    state,
                    was_on_ground,
                    near.map(|&k| &w.buildings[k as usize]),
                    r,
                )
            }
            _ => contact::classify(state, was_on_ground, w, r),
        }
    }

    /// Whether `p` is at or below this course's ground plane ([`Course::collides`] counts it
    /// a collision even in the air, as the world's test does); false without a world.
    pub fn below_ground(&self, p: &Vector3<f64>) -> bool {
        self.world.is_some() && p.z >= 0.0
    }

    /// Whether a sphere at `p` of radius `r` hits the world (buildings, or the centre at or
    /// below the ground); false without a world.
    pub fn collides(&self, p: &Vector3<f64>, r: f64) -> bool {
        let Some(w) = &self.world else {
            return false;
        };
        match &self.grid {
            // The world's test, on the buildings near p.
            Some(g) if r <= GRID_REACH_M => {
                World::collides_among(p, r, g.near(p).iter().map(|&k| &w.buildings[k as usize]))
            }
            _ => w.collides(p, r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mission::rng::Pcg64;

    #[test]
    fn the_building_grid_answers_as_the_world_does() {
        // Points near the buildings' faces, edges and corners, and anywhere in the field, for
        // the radii the training tests (px4_quad 0.373 m, crazyflie 0.0685 m, the grid's
        // reach, and one past it that takes the world's own path).
        let mut rng = Pcg64::new(5, 0);
        let mut hits = 0;
        for seed in 1..=5 {
            let c = Course::for_world(WorldKind::Urban, seed, 11).unwrap();
            let w = c.world.as_ref().unwrap();
            assert!(c.grid.is_some());
            for k in 0..20_000 {
                let p = if k % 2 == 0 {
                    let b = &w.buildings[rng.below(w.buildings.len())];
                    let mut q = |i: usize| {
                        let (lo, hi) = (b.min_ned_m[i], b.max_ned_m[i]);
                        rng.range(lo - 1.5, hi + 1.5)
                    };
                    Vector3::new(q(0), q(1), q(2).min(-0.01))
                } else {
                    let h = w.half_extent_m + 20.0;
                    Vector3::new(rng.range(-h, h), rng.range(-h, h), rng.range(-40.0, 1.0))
                };
                // The same point as a vehicle in the air: its contact is a crash, or its centre
                // below the ground plane, exactly where the world's test collides.
                let mut s = State::landed(p, 0.0);
                s.pos_ned_m = p;
                s.on_ground = false;
                for r in [0.0685, 0.373, GRID_REACH_M, 1.7] {
                    let want = w.collides(&p, r);
                    assert_eq!(c.collides(&p, r), want, "seed {seed}, {p:?}, r {r}");
                    let hit = c.contact(&s, false, r).is_crash() || c.below_ground(&p);
                    assert_eq!(hit, want, "contact: seed {seed}, {p:?}, r {r}");
                    hits += want as u32;
                }
            }
        }
        assert!(
            hits > 10_000,
            "{hits} hits: the points should often touch a building"
        );
        // Non-finite and ground answers are the world's too.
        let c = Course::for_world(WorldKind::Urban, 1, 11).unwrap();
        assert!(c.collides(&Vector3::new(f64::NAN, 0.0, -5.0), 0.3));
        assert!(c.collides(&Vector3::new(0.0, 0.0, 0.0), 0.3));
        let open = Course::for_world(WorldKind::Open, 1, 11).unwrap();
        assert!(open.grid.is_none() && !open.collides(&Vector3::new(0.0, 0.0, -5.0), 0.3));
    }
}
