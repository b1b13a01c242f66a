//! Where the vehicles of `sitl --vehicles N` stand at start.
//!
//! Vehicle 1 stands at home; the others fill a square grid of [`FLEET_SPACING_M`] around it,
//! ring by ring (nearest first, then counter-clockwise from east, so vehicle 2 is 3 m east of
//! home as before), skipping any pad closer than [`PAD_CLEARANCE_M`] to a building.
//!
//! Why a grid around home and not a line to the east: a generated mission keeps its legs
//! clear of buildings from home (`mission::Limits::clearance_m`), so in the urban world a
//! vehicle started 45 m down a street has houses between it and the first gate. Sixteen
//! vehicles on the grid stand within 6.7 m of home, in the central crossing and the first metres
//! of its streets.

use mission::World;
use nalgebra::Vector3;

/// Distance between neighbouring pads, m (the spacing of the line this grid replaced).
pub const FLEET_SPACING_M: f64 = 3.0;
/// Least distance from a pad to a building, m (the mission generator's leg clearance,
/// `mission::Limits::default().clearance_m`).
pub const PAD_CLEARANCE_M: f64 = 2.0;
/// Rings searched before giving up: 40 rings reach 120 m, beyond which no world extends.
const MAX_RINGS: i64 = 40;

/// Start positions (local NED, on the ground) of `n` vehicles in `world`, vehicle 0 first.
pub fn start_positions(world: &World, n: usize) -> Result<Vec<Vector3<f64>>, String> {
    let mut out = Vec::with_capacity(n);
    for ring in 0..=MAX_RINGS {
        for (a, b) in ring_cells(ring) {
            if out.len() == n {
                return Ok(out);
            }
            let pad = Vector3::new(a as f64 * FLEET_SPACING_M, b as f64 * FLEET_SPACING_M, 0.0);
            // The building test is made just above the ground (a point at z = 0 counts as
            // the ground itself).
            let above = pad - Vector3::new(0.0, 0.0, 0.5);
            if world.clearance_m(&above) >= PAD_CLEARANCE_M {
                out.push(pad);
            }
        }
    }
    if out.len() == n {
        Ok(out)
    } else {
        Err(format!(
            "only {} free pads of {FLEET_SPACING_M} m within {} m of home for {n} vehicles",
            out.len(),
            MAX_RINGS as f64 * FLEET_SPACING_M
        ))
    }
}

/// The grid cells `(north, east)` with `max(|north|, |east|) == ring`, nearest to home first,
/// then by angle counter-clockwise (seen from above, north up) starting at east.
fn ring_cells(ring: i64) -> Vec<(i64, i64)> {
    let mut cells: Vec<(i64, i64)> = (-ring..=ring)
        .flat_map(|a| (-ring..=ring).map(move |b| (a, b)))
        .filter(|&(a, b)| a.abs().max(b.abs()) == ring)
        .collect();
    let angle = |&(a, b): &(i64, i64)| (a as f64).atan2(b as f64).rem_euclid(std::f64::consts::TAU);
    cells.sort_by(|p, q| {
        let (dp, dq) = (p.0 * p.0 + p.1 * p.1, q.0 * q.0 + q.1 * q.1);
        dp.cmp(&dq).then(angle(p).total_cmp(&angle(q)))
    });
    cells
}

#[cfg(test)]
mod tests {
    use super::*;
    use mission::WorldKind;

    #[test]
    fn first_pads_are_home_then_east_and_all_distinct() {
        let w = World::generate(WorldKind::Open, 1);
        let p = start_positions(&w, 25).unwrap();
        assert_eq!(p[0], Vector3::zeros());
        assert_eq!(p[1], Vector3::new(0.0, 3.0, 0.0));
        assert_eq!(p[2], Vector3::new(3.0, 0.0, 0.0));
        // 255 in the open world fill rings 0-7 (the 15 x 15 square, 225 pads) and 30 of ring 8.
        let all = start_positions(&w, 255).unwrap();
        assert_eq!(all[..25], p[..]);
        assert!(
            all.iter()
                .all(|a| a.x.abs().max(a.y.abs()) <= 8.0 * FLEET_SPACING_M)
        );
        // 25 pads fill the 5 x 5 square of rings 0-2 exactly.
        for (i, a) in p.iter().enumerate() {
            assert!(a.x.abs() <= 6.0 && a.y.abs() <= 6.0, "{a}");
            for b in &p[..i] {
                assert!((a - b).norm() >= FLEET_SPACING_M - 1e-9);
            }
        }
    }

    #[test]
    fn urban_pads_keep_clear_of_buildings_and_sixteen_stand_within_6_7_m() {
        for seed in 1..=20 {
            let w = World::generate(WorldKind::Urban, seed);
            let p = start_positions(&w, 16).unwrap();
            for a in &p {
                let above = a - Vector3::new(0.0, 0.0, 0.5);
                assert!(w.clearance_m(&above) >= PAD_CLEARANCE_M, "seed {seed}: {a}");
                assert!(a.norm() <= 45f64.sqrt() + 1e-9, "seed {seed}: {a}");
            }
            // A whole MAVLink fleet (255, `sitl --vehicles 255`) still fits, further out along
            // the streets, every pad distinct and clear.
            let all = start_positions(&w, 255).unwrap();
            assert_eq!(all.len(), 255);
            for (i, a) in all.iter().enumerate() {
                let above = a - Vector3::new(0.0, 0.0, 0.5);
                assert!(w.clearance_m(&above) >= PAD_CLEARANCE_M, "seed {seed}: {a}");
                for b in &all[..i] {
                    assert!((a - b).norm() >= FLEET_SPACING_M - 1e-9, "seed {seed}: {a}");
                }
            }
        }
    }

    #[test]
    fn too_many_vehicles_is_a_clear_error() {
        let w = World::generate(WorldKind::Urban, 1);
        let e = start_positions(&w, 100_000).unwrap_err();
        assert!(e.contains("free pads"), "{e}");
    }
}
