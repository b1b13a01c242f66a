//! Worlds: the obstacle-free field and the urban world of random buildings (paper 2.3).
//!
//! Both are in local NED metres around home (the origin, on the ground, z = 0; ground is the
//! plane z = 0 and "up" is negative z). A world is a pure function of its kind and seed
//! ([`World::generate`]): `mission generate`, `sitl` and `train` given the same
//! `--world urban --seed S` get the same buildings.
//!
//! Urban layout: a Manhattan grid of square blocks separated by streets, home at the crossing
//! of the two central streets. Each block is a plaza (empty) or holds one to four buildings
//! (the block split in two or not along each axis), each an axis-aligned box from the ground
//! to a random height, set back from the street by a random amount so street walls are not
//! perfectly flat. Gates of generated missions sit in the streets (they keep clear of every
//! building), which is the paper's Figure 3.

use crate::gate::Gate;
use crate::rng::SplitMix64;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Which of the paper's two environments (section 2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WorldKind {
    /// "An obstacle-free training field".
    Open,
    /// "An urban environment that includes random obstacles".
    Urban,
}

impl WorldKind {
    pub fn as_str(self) -> &'static str {
        match self {
            WorldKind::Open => "open",
            WorldKind::Urban => "urban",
        }
    }
}

impl fmt::Display for WorldKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Error of [`WorldKind::from_str`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown world kind {0:?} (expected \"open\" or \"urban\")")]
pub struct UnknownWorldKind(pub String);

impl FromStr for WorldKind {
    type Err = UnknownWorldKind;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "open" => Ok(WorldKind::Open),
            "urban" => Ok(WorldKind::Urban),
            other => Err(UnknownWorldKind(other.to_string())),
        }
    }
}

/// An obstacle: an axis-aligned box in local NED. A building stands on the ground, so
/// `max_ned_m.z` is 0 and `min_ned_m.z` is minus its height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Building {
    pub min_ned_m: Vector3<f64>,
    pub max_ned_m: Vector3<f64>,
}

impl Building {
    /// A building on the ground covering `[n0, n1] x [e0, e1]`, `height_m` tall.
    pub fn on_ground(n0: f64, n1: f64, e0: f64, e1: f64, height_m: f64) -> Self {
        Self {
            min_ned_m: Vector3::new(n0.min(n1), e0.min(e1), -height_m.abs()),
            max_ned_m: Vector3::new(n0.max(n1), e0.max(e1), 0.0),
        }
    }

    pub fn height_m(&self) -> f64 {
        -self.min_ned_m.z
    }

    /// Euclidean distance from `p` to the box, m (0 inside).
    pub fn distance_m(&self, p: &Vector3<f64>) -> f64 {
        let mut sq = 0.0;
        for i in 0..3 {
            let v = p[i];
            let d = if v < self.min_ned_m[i] {
                self.min_ned_m[i] - v
            } else if v > self.max_ned_m[i] {
                v - self.max_ned_m[i]
            } else {
                0.0
            };
            sq += d * d;
        }
        sq.sqrt()
    }

    /// True if the straight segment `a -> b` comes within `margin_m` of the box. Exact for the
    /// box grown by `margin_m` on every side (slab method, Kay and Kajiya 1986), which is a
    /// slightly conservative stand-in for the rounded Minkowski sum at the edges.
    pub fn segment_hits(&self, a: &Vector3<f64>, b: &Vector3<f64>, margin_m: f64) -> bool {
        let d = b - a;
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for i in 0..3 {
            let lo = self.min_ned_m[i] - margin_m;
            let hi = self.max_ned_m[i] + margin_m;
            if d[i].abs() < 1e-12 {
                if a[i] < lo || a[i] > hi {
                    return false;
                }
            } else {
                let inv = 1.0 / d[i];
                let (mut ta, mut tb) = ((lo - a[i]) * inv, (hi - a[i]) * inv);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                t0 = t0.max(ta);
                t1 = t1.min(tb);
                if t0 > t1 {
                    return false;
                }
            }
        }
        true
    }
}

/// Urban grid: distance between the centre lines of two parallel streets, m.
pub const URBAN_BLOCK_PITCH_M: f64 = 32.0;
/// Urban grid: street width, wall to wall, m (a two-lane street with pavements).
pub const URBAN_STREET_WIDTH_M: f64 = 12.0;
/// Urban grid: blocks per axis (home at the centre crossing).
pub const URBAN_BLOCKS_PER_AXIS: i32 = 6;
/// Urban building heights, m (4 to 12 storeys of ~3 m).
pub const URBAN_HEIGHT_RANGE_M: (f64, f64) = (12.0, 36.0);
/// Probability that a block is an open plaza.
pub const URBAN_PLAZA_PROBABILITY: f64 = 0.12;
/// Half the side of the obstacle-free field, m.
pub const OPEN_HALF_EXTENT_M: f64 = 60.0;

/// Everything a vehicle can hit, and the area it flies in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub kind: WorldKind,
    pub seed: u64,
    /// The field is the square |north|, |east| <= `half_extent_m` around home, m.
    pub half_extent_m: f64,
    pub buildings: Vec<Building>,
}

impl World {
    /// The world of `kind` for `seed`; a pure function of both.
    pub fn generate(kind: WorldKind, seed: u64) -> World {
        match kind {
            WorldKind::Open => World {
                kind,
                seed,
                half_extent_m: OPEN_HALF_EXTENT_M,
                buildings: Vec::new(),
            },
            WorldKind::Urban => World {
                kind,
                seed,
                half_extent_m: (URBAN_BLOCKS_PER_AXIS / 2) as f64 * URBAN_BLOCK_PITCH_M
                    + URBAN_STREET_WIDTH_M / 2.0,
                buildings: urban_buildings(seed),
            },
        }
    }

    /// True if a sphere of `radius_m` around `p` touches a building, or if `p` itself is at
    /// or below the ground (z >= 0). The ground test uses the centre alone: contact of the
    /// landing gear with the ground is the vehicle model's business (a vehicle resting on its
    /// legs has not crashed), a centre of mass at ground level has. Non-finite positions
    /// collide.
    pub fn collides(&self, p: &Vector3<f64>, radius_m: f64) -> bool {
        Self::collides_among(p, radius_m, &self.buildings)
    }

    /// [`World::collides`] over the given buildings only: those a spatial index found near
    /// `p`, for a caller that tests every step.
    pub fn collides_among<'a>(
        p: &Vector3<f64>,
        radius_m: f64,
        buildings: impl IntoIterator<Item = &'a Building>,
    ) -> bool {
        if !p.iter().all(|v| v.is_finite()) {
            return true;
        }
        if p.z >= 0.0 {
            return true;
        }
        buildings.into_iter().any(|b| b.distance_m(p) <= radius_m)
    }

    /// Distance from `p` to the nearest building, m (infinite when there are none).
    pub fn clearance_m(&self, p: &Vector3<f64>) -> f64 {
        self.buildings
            .iter()
            .map(|b| b.distance_m(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// True if the segment `a -> b` keeps at least `margin_m` from every building and stays
    /// above the ground.
    pub fn segment_clear(&self, a: &Vector3<f64>, b: &Vector3<f64>, margin_m: f64) -> bool {
        a.z < 0.0
            && b.z < 0.0
            && !self
                .buildings
                .iter()
                .any(|bd| bd.segment_hits(a, b, margin_m))
    }

    /// Index of the first building the straight segment `a -> b` passes through or touches
    /// (no margin), None when it is clear of all of them.
    pub fn segment_blocked_by(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Option<usize> {
        self.buildings
            .iter()
            .position(|bd| bd.segment_hits(a, b, 0.0))
    }

    /// Index of the first building that touches `gate`'s frame or reaches into its opening,
    /// None when the gate is free. The opening is tested along its edges, its diagonals and
    /// the lines at every quarter of its width and height (a box thinner than a quarter of
    /// the gate between those lines is missed; buildings are metres wide).
    pub fn gate_blocked_by(&self, gate: &Gate) -> Option<usize> {
        let c = gate.corners();
        let (r, d) = (gate.right() * gate.width_m, gate.down() * gate.height_m);
        let mut segments = vec![(c[0], c[2]), (c[1], c[3])];
        for k in 0..=4 {
            let f = k as f64 / 4.0;
            segments.push((c[0] + d * f, c[0] + d * f + r));
            segments.push((c[0] + r * f, c[0] + r * f + d));
        }
        segments
            .iter()
            .find_map(|(a, b)| self.segment_blocked_by(a, b))
    }

    /// True if `p` is inside the field's square (horizontally).
    pub fn in_bounds(&self, p: &Vector3<f64>) -> bool {
        p.x.abs() <= self.half_extent_m && p.y.abs() <= self.half_extent_m
    }
}

/// The urban grid's buildings for `seed`.
fn urban_buildings(seed: u64) -> Vec<Building> {
    let mut rng = SplitMix64::derived(seed, 1);
    let half_street = URBAN_STREET_WIDTH_M / 2.0;
    let n = URBAN_BLOCKS_PER_AXIS;
    let mut out = Vec::new();
    for i in -n / 2..n / 2 {
        for j in -n / 2..n / 2 {
            // Block (i, j) lies between the streets at i*pitch and (i+1)*pitch.
            let n0 = i as f64 * URBAN_BLOCK_PITCH_M + half_street;
            let n1 = (i + 1) as f64 * URBAN_BLOCK_PITCH_M - half_street;
            let e0 = j as f64 * URBAN_BLOCK_PITCH_M + half_street;
            let e1 = (j + 1) as f64 * URBAN_BLOCK_PITCH_M - half_street;
            if rng.chance(URBAN_PLAZA_PROBABILITY) {
                continue;
            }
            let splits_n = split(&mut rng, n0, n1);
            let splits_e = split(&mut rng, e0, e1);
            for w in splits_n.windows(2) {
                for v in splits_e.windows(2) {
                    // Setbacks of up to 1.5 m from each side; a gap between neighbours of up
                    // to 3 m is a courtyard, too narrow to be flown.
                    let s = |rng: &mut SplitMix64| rng.range(0.0, 1.5);
                    let (a0, a1) = (w[0] + s(&mut rng), w[1] - s(&mut rng));
                    let (b0, b1) = (v[0] + s(&mut rng), v[1] - s(&mut rng));
                    let h = rng.range(URBAN_HEIGHT_RANGE_M.0, URBAN_HEIGHT_RANGE_M.1);
                    out.push(Building::on_ground(a0, a1, b0, b1, h));
                }
            }
        }
    }
    out
}

/// Split `[lo, hi]` in one or two parts (the cut between 35 % and 65 %).
fn split(rng: &mut SplitMix64, lo: f64, hi: f64) -> Vec<f64> {
    if rng.chance(0.5) {
        vec![lo, lo + (hi - lo) * rng.range(0.35, 0.65), hi]
    } else {
        vec![lo, hi]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn open_world_has_no_buildings_and_a_ground() {
        let w = World::generate(WorldKind::Open, 3);
        assert!(w.buildings.is_empty());
        assert!(!w.collides(&Vector3::new(5.0, 5.0, -0.01), 0.3));
        assert!(w.collides(&Vector3::new(5.0, 5.0, 0.0), 0.3));
        assert!(w.collides(&Vector3::new(5.0, 5.0, 2.0), 0.3));
        assert!(w.collides(&Vector3::new(f64::NAN, 5.0, -3.0), 0.3));
    }

    #[test]
    fn same_seed_same_world_other_seed_other_world() {
        let a = World::generate(WorldKind::Urban, 42);
        let b = World::generate(WorldKind::Urban, 42);
        let c = World::generate(WorldKind::Urban, 43);
        assert_eq!(a, b);
        assert_ne!(a.buildings, c.buildings);
        assert!(a.buildings.len() > 40, "{}", a.buildings.len());
    }

    #[test]
    fn streets_and_home_are_free() {
        for seed in 0..20 {
            let w = World::generate(WorldKind::Urban, seed);
            // Home and the centre lines of every street, at any height up to 40 m.
            assert!(w.clearance_m(&Vector3::new(0.0, 0.0, -1.0)) >= URBAN_STREET_WIDTH_M / 2.0);
            for k in -3..=3 {
                let c = k as f64 * URBAN_BLOCK_PITCH_M;
                for s in -90..=90 {
                    let p = Vector3::new(c, s as f64, -10.0);
                    assert!(w.clearance_m(&p) >= URBAN_STREET_WIDTH_M / 2.0 - 1e-9);
                    let p = Vector3::new(s as f64, c, -10.0);
                    assert!(w.clearance_m(&p) >= URBAN_STREET_WIDTH_M / 2.0 - 1e-9);
                }
            }
        }
    }

    #[test]
    fn collision_with_a_building_counts_the_radius() {
        let w = World {
            kind: WorldKind::Urban,
            seed: 0,
            half_extent_m: 50.0,
            buildings: vec![Building::on_ground(10.0, 20.0, -5.0, 5.0, 15.0)],
        };
        assert!(w.collides(&Vector3::new(15.0, 0.0, -5.0), 0.0)); // inside
        assert!(w.collides(&Vector3::new(9.8, 0.0, -5.0), 0.25)); // 0.2 m from the wall
        assert!(!w.collides(&Vector3::new(9.7, 0.0, -5.0), 0.25));
        assert!(!w.collides(&Vector3::new(15.0, 0.0, -15.5), 0.25)); // above the roof
        assert!(w.collides(&Vector3::new(15.0, 0.0, -15.2), 0.25));
    }

    #[test]
    fn segment_through_a_building_is_not_clear() {
        let w = World {
            kind: WorldKind::Urban,
            seed: 0,
            half_extent_m: 50.0,
            buildings: vec![Building::on_ground(10.0, 20.0, -5.0, 5.0, 15.0)],
        };
        let (a, b) = (Vector3::new(0.0, 0.0, -5.0), Vector3::new(30.0, 0.0, -5.0));
        assert!(!w.segment_clear(&a, &b, 0.0));
        let (a, b) = (
            Vector3::new(0.0, 0.0, -20.0),
            Vector3::new(30.0, 0.0, -20.0),
        );
        assert!(w.segment_clear(&a, &b, 2.0));
        assert!(!w.segment_clear(&a, &b, 6.0));
        // Alongside, 1 m off the wall.
        let (a, b) = (Vector3::new(0.0, 6.0, -5.0), Vector3::new(30.0, 6.0, -5.0));
        assert!(w.segment_clear(&a, &b, 0.5));
        assert!(!w.segment_clear(&a, &b, 1.5));
        // Touching the ground is not clear.
        assert!(!w.segment_clear(
            &Vector3::new(0.0, 0.0, -1.0),
            &Vector3::new(0.0, 1.0, 0.0),
            0.0
        ));
    }

    #[test]
    fn blocked_gates_and_legs_name_the_building() {
        let w = World {
            kind: WorldKind::Urban,
            seed: 0,
            half_extent_m: 50.0,
            buildings: vec![
                Building::on_ground(-30.0, -20.0, -5.0, 5.0, 15.0),
                Building::on_ground(10.0, 20.0, -5.0, 5.0, 15.0),
            ],
        };
        let free = Gate::new(Vector3::new(0.0, 0.0, -5.0), 0.0);
        assert_eq!(w.gate_blocked_by(&free), None);
        // Centre inside building 1.
        assert_eq!(
            w.gate_blocked_by(&Gate::new(Vector3::new(15.0, 0.0, -5.0), 0.0)),
            Some(1)
        );
        // Only the right edge of the frame in the wall (the gate faces east, its right is south).
        let edge = Gate::new(Vector3::new(-18.5, 0.0, -5.0), std::f64::consts::FRAC_PI_2);
        assert_eq!(w.gate_blocked_by(&edge), Some(0));
        // A thin pole through the middle of a wide opening.
        let pole = World {
            buildings: vec![Building::on_ground(-0.1, 0.1, 0.9, 1.1, 30.0)],
            ..w.clone()
        };
        let wide = Gate {
            width_m: 8.0,
            ..Gate::new(Vector3::new(0.0, 0.0, -5.0), 0.0)
        };
        assert_eq!(pole.gate_blocked_by(&wide), Some(0));
        let (a, b) = (Vector3::new(0.0, 0.0, -5.0), Vector3::new(30.0, 0.0, -5.0));
        assert_eq!(w.segment_blocked_by(&a, &b), Some(1));
        assert_eq!(
            w.segment_blocked_by(&a, &Vector3::new(0.0, 30.0, -5.0)),
            None
        );
    }

    #[test]
    fn kind_parses_and_prints() {
        assert_eq!("urban".parse::<WorldKind>(), Ok(WorldKind::Urban));
        assert_eq!(WorldKind::Open.to_string(), "open");
        assert!("city".parse::<WorldKind>().is_err());
    }

    proptest! {
        /// The slab test agrees with dense sampling of the segment against the grown box.
        #[test]
        fn segment_test_agrees_with_sampling(
            a in proptest::array::uniform3(-10.0f64..10.0),
            b in proptest::array::uniform3(-10.0f64..10.0),
            margin in 0.0f64..2.0,
        ) {
            let bd = Building { min_ned_m: Vector3::new(-2.0, -3.0, -4.0), max_ned_m: Vector3::new(2.0, 1.0, 0.0) };
            let (a, b) = (Vector3::from(a), Vector3::from(b));
            let inside_grown = |p: &Vector3<f64>| (0..3).all(|i| p[i] >= bd.min_ned_m[i] - margin && p[i] <= bd.max_ned_m[i] + margin);
            let n = 4000;
            let hit = (0..=n).any(|k| inside_grown(&(a + (b - a) * (k as f64 / n as f64))));
            if hit {
                prop_assert!(bd.segment_hits(&a, &b, margin));
            }
            // The converse, away from grazing contact: shrink the margin slightly.
            if bd.segment_hits(&a, &b, margin) {
                let grown = |p: &Vector3<f64>| (0..3).all(|i| p[i] >= bd.min_ned_m[i] - margin - 0.05 && p[i] <= bd.max_ned_m[i] + margin + 0.05);
                prop_assert!((0..=n).any(|k| grown(&(a + (b - a) * (k as f64 / n as f64)))));
            }
        }

        /// When a sphere does not collide, no point of it is inside a building.
        #[test]
        fn a_free_sphere_has_no_point_inside_a_building(
            p in proptest::array::uniform3(-40.0f64..40.0),
            r in 0.05f64..3.0,
            dirs in proptest::collection::vec(proptest::array::uniform3(-1.0f64..1.0), 32),
        ) {
            let w = World::generate(WorldKind::Urban, 5);
            let p = Vector3::from(p) - Vector3::new(0.0, 0.0, 40.0);
            if !w.collides(&p, r) {
                for d in dirs {
                    let d = Vector3::from(d);
                    if d.norm() < 1e-6 { continue; }
                    let q = p + d.normalize() * (r * 0.999);
                    prop_assert!(w.buildings.iter().all(|b| b.distance_m(&q) > 0.0));
                }
            }
        }
    }
}
