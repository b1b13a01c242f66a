//! Pictures of a mission (`mission show --png`): a top view (east right, north up, the map's
//! orientation) above a side view (height up) seen from the south (east right) or, when the
//! planned path runs more north-south than east-west, from the east (north right). Drawn: buildings (grey, darker when taller), the gates (blue bars across their
//! width in the top view with a tick in the passing direction; their outline in the side
//! view), the planned path home -> take-off point -> gate 0 -> ... (light blue), home (red
//! triangle) and, if given, a flown track (orange). Both views are in local NED metres
//! around home.

use crate::mission::{Mission, TAKEOFF_POINT_NED_M};
use crate::track::TrackPoint;
use crate::world::{Building, World};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;

/// Picture size, pixels: the top view is about square.
const WIDTH_PX: u32 = 1000;
const TOP_PX: u32 = 1020;
const SIDE_PX: u32 = 420;

const GATE: RGBColor = RGBColor(20, 70, 200);
const PATH: RGBColor = RGBColor(120, 160, 235);
const TRACK: RGBColor = RGBColor(240, 120, 0);
const HOME: RGBColor = RGBColor(210, 20, 20);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: cannot draw the picture: {problem}")]
pub struct ViewError {
    pub file: String,
    pub problem: String,
}

/// Grey of a building of `height_m`: 12 m light, 36 m and more dark.
fn building_colour(height_m: f64) -> RGBAColor {
    let f = ((height_m - 12.0) / 24.0).clamp(0.0, 1.0);
    let v = (200.0 - 90.0 * f) as u8;
    RGBColor(v, v, v).mix(0.85)
}

/// Square (east, north) window around everything drawn, m.
fn top_window(
    mission: &Mission,
    world: Option<&World>,
    track: &[TrackPoint],
) -> (f64, f64, f64, f64) {
    let mut pts: Vec<(f64, f64)> = vec![(0.0, 0.0)];
    pts.extend(
        mission
            .gates
            .iter()
            .map(|g| (g.center_ned_m.y, g.center_ned_m.x)),
    );
    pts.extend(track.iter().map(|p| (p.ned_m.y, p.ned_m.x)));
    if let Some(w) = world {
        let h = w.half_extent_m;
        pts.extend([(-h, -h), (h, h)]);
    }
    let (mut e0, mut e1, mut n0, mut n1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (e, n) in pts {
        e0 = e0.min(e);
        e1 = e1.max(e);
        n0 = n0.min(n);
        n1 = n1.max(n);
    }
    let span = (e1 - e0).max(n1 - n0).max(20.0) * 1.08;
    let (ce, cn) = ((e0 + e1) / 2.0, (n0 + n1) / 2.0);
    (
        ce - span / 2.0,
        ce + span / 2.0,
        cn - span / 2.0,
        cn + span / 2.0,
    )
}

/// Draw `mission` (and `world`, `track`) into the PNG at `path`.
pub fn draw(
    path: &Path,
    mission: &Mission,
    world: Option<&World>,
    track: Option<&[TrackPoint]>,
) -> Result<(), ViewError> {
    let err = |e: &dyn std::fmt::Display| ViewError {
        file: path.display().to_string(),
        problem: e.to_string(),
    };
    let track = track.unwrap_or(&[]);
    // Non-finite inputs cannot come from a checked plan or track, but keep the axes sane.
    let track: Vec<TrackPoint> = track
        .iter()
        .copied()
        .filter(|p| p.ned_m.iter().all(|v| v.is_finite()))
        .collect();
    let root = BitMapBackend::new(path, (WIDTH_PX, TOP_PX + SIDE_PX)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (top, side) = root.split_vertically(TOP_PX);
    let window = top_window(mission, world, &track);
    let buildings = world.map(|w| w.buildings.as_slice()).unwrap_or(&[]);

    // Planned path: home, straight up to the take-off point, then gate to gate.
    let mut planned = vec![
        (0.0, 0.0, 0.0),
        (
            TAKEOFF_POINT_NED_M.y,
            TAKEOFF_POINT_NED_M.x,
            -TAKEOFF_POINT_NED_M.z,
        ),
    ];
    planned.extend(
        mission
            .gates
            .iter()
            .map(|g| (g.center_ned_m.y, g.center_ned_m.x, -g.center_ned_m.z)),
    );

    let scene = Scene {
        mission,
        world,
        buildings,
        track: &track,
        planned: &planned,
        window,
    };
    draw_top(&top, &scene).map_err(|e| err(&e))?;
    draw_side(&side, &scene).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// What both views draw: the mission, the world's buildings, the flown track, the planned path
/// (east, north, up) and the top view's window (east from, to, north from, to), m.
struct Scene<'a> {
    mission: &'a Mission,
    world: Option<&'a World>,
    buildings: &'a [Building],
    track: &'a [TrackPoint],
    planned: &'a [(f64, f64, f64)],
    window: (f64, f64, f64, f64),
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// The top view: buildings, planned path, track, gates with their passing direction, home.
fn draw_top(top: &Area<'_>, scene: &Scene<'_>) -> Result<(), String> {
    let Scene {
        mission,
        world,
        buildings,
        track,
        planned,
        window,
    } = *scene;
    let (e0, e1, n0, n1) = window;
    let title = match world {
        Some(w) => format!(
            "top view: {} gates, {} world (seed {}), {} buildings",
            mission.gates.len(),
            w.kind,
            w.seed,
            w.buildings.len()
        ),
        None => format!("top view: {} gates", mission.gates.len()),
    };
    let mut chart = ChartBuilder::on(top)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(e0..e1, n0..n1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("east (m)")
        .y_desc("north (m)")
        .light_line_style(WHITE)
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(buildings.iter().map(|b| {
            Rectangle::new(
                [
                    (b.min_ned_m.y, b.min_ned_m.x),
                    (b.max_ned_m.y, b.max_ned_m.x),
                ],
                building_colour(b.height_m()).filled(),
            )
        }))
        .map_err(|e| e.to_string())?
        .label("building")
        .legend(|(x, y)| {
            Rectangle::new(
                [(x, y - 5), (x + 16, y + 5)],
                building_colour(20.0).filled(),
            )
        });
    chart
        .draw_series(LineSeries::new(
            planned.iter().map(|p| (p.0, p.1)),
            PATH.stroke_width(2),
        ))
        .map_err(|e| e.to_string())?
        .label("planned path")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], PATH.stroke_width(2)));
    if !track.is_empty() {
        chart
            .draw_series(LineSeries::new(
                track.iter().map(|p| (p.ned_m.y, p.ned_m.x)),
                TRACK.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label("flown track")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], TRACK.stroke_width(2)));
    }
    let tick_m = (e1 - e0) / 60.0;
    top_gates(&mut chart, mission, tick_m)?;
    chart
        .draw_series(std::iter::once(TriangleMarker::new(
            (0.0, 0.0),
            9,
            HOME.filled(),
        )))
        .map_err(|e| e.to_string())?
        .label("home")
        .legend(|(x, y)| TriangleMarker::new((x + 8, y), 6, HOME.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// The side view along the axis the planned path spreads most on: from the south (east
/// right) or from the east (north right), height up.
fn draw_side(side: &Area<'_>, scene: &Scene<'_>) -> Result<(), String> {
    let Scene {
        mission,
        buildings,
        track,
        planned,
        window,
        ..
    } = *scene;
    let (e0, e1, n0, n1) = window;
    let spread = |k: usize| {
        let v = planned.iter().map(|p| if k == 0 { p.1 } else { p.0 });
        v.clone().fold(f64::MIN, f64::max) - v.fold(f64::MAX, f64::min)
    };
    // a: NED index of the horizontal axis (0 north, 1 east).
    let a = if spread(0) > spread(1) { 0 } else { 1 };
    let (h0, h1) = if a == 1 { (e0, e1) } else { (n0, n1) };
    let (caption, axis_desc) = if a == 1 {
        ("side view (from the south)", "east (m)")
    } else {
        ("side view (from the east)", "north (m)")
    };
    let mut top_m: f64 = 5.0;
    for g in &mission.gates {
        top_m = top_m.max(-g.center_ned_m.z + g.height_m / 2.0);
    }
    for p in track {
        top_m = top_m.max(-p.ned_m.z);
    }
    for b in buildings {
        if b.max_ned_m[a] >= h0 && b.min_ned_m[a] <= h1 {
            top_m = top_m.max(b.height_m());
        }
    }
    let top_m = top_m * 1.12;
    let bottom_m = track.iter().map(|p| -p.ned_m.z).fold(0.0f64, f64::min) - top_m * 0.03;
    let mut chart = ChartBuilder::on(side)
        .caption(caption, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(h0..h1, bottom_m..top_m)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(axis_desc)
        .y_desc("height (m)")
        .light_line_style(WHITE)
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(buildings.iter().map(|b| {
            Rectangle::new(
                [
                    (b.min_ned_m[a], -b.max_ned_m.z),
                    (b.max_ned_m[a], b.height_m()),
                ],
                building_colour(b.height_m()).mix(0.5).filled(),
            )
        }))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(h0, 0.0), (h1, 0.0)],
            BLACK.stroke_width(1),
        )))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(
            planned
                .iter()
                .map(|p| (if a == 1 { p.0 } else { p.1 }, p.2)),
            PATH.stroke_width(2),
        ))
        .map_err(|e| e.to_string())?;
    if !track.is_empty() {
        chart
            .draw_series(LineSeries::new(
                track.iter().map(|p| (p.ned_m[a], -p.ned_m.z)),
                TRACK.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?;
    }
    side_gates(&mut chart, mission, a, top_m)?;
    chart
        .draw_series(std::iter::once(TriangleMarker::new(
            (0.0, 0.0),
            9,
            HOME.filled(),
        )))
        .map_err(|e| e.to_string())?;
    Ok(())
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The top view's gates: the opening as a bar, a tick in the passing direction, the index.
fn top_gates(chart: &mut Chart<'_, '_>, mission: &Mission, tick_m: f64) -> Result<(), String> {
    chart
        .draw_series(mission.gates.iter().map(|g| {
            let c = g.center_ned_m;
            let r = g.right() * (g.width_m / 2.0);
            PathElement::new(
                vec![(c.y - r.y, c.x - r.x), (c.y + r.y, c.x + r.x)],
                GATE.stroke_width(4),
            )
        }))
        .map_err(|e| e.to_string())?
        .label("gate (tick: passing direction)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], GATE.stroke_width(4)));
    chart
        .draw_series(mission.gates.iter().map(|g| {
            let c = g.center_ned_m;
            let n = g.normal() * tick_m.max(1.0);
            PathElement::new(
                vec![(c.y, c.x), (c.y + n.y, c.x + n.x)],
                GATE.stroke_width(2),
            )
        }))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(mission.gates.iter().enumerate().map(|(i, g)| {
            let c = g.center_ned_m;
            Text::new(
                format!("{i}"),
                (c.y + tick_m * 0.6, c.x + tick_m * 1.6),
                ("sans-serif", 18).into_font().color(&GATE),
            )
        }))
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// The side view's gates: the opening seen along axis `a` (NED index), with the index above.
fn side_gates(
    chart: &mut Chart<'_, '_>,
    mission: &Mission,
    a: usize,
    top_m: f64,
) -> Result<(), String> {
    chart
        .draw_series(mission.gates.iter().map(|g| {
            let c = g.center_ned_m;
            // The opening seen from the side: its extent along the axis and its height
            // (a gate facing the viewer's way is seen edge on, as a vertical bar).
            let half_e = (g.right()[a] * g.width_m / 2.0).abs().max(0.15);
            let up = -c.z;
            Rectangle::new(
                [
                    (c[a] - half_e, up - g.height_m / 2.0),
                    (c[a] + half_e, up + g.height_m / 2.0),
                ],
                GATE.stroke_width(2),
            )
        }))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(mission.gates.iter().enumerate().map(|(i, g)| {
            let c = g.center_ned_m;
            Text::new(
                format!("{i}"),
                (c[a], -c.z + g.height_m / 2.0 + top_m * 0.06),
                ("sans-serif", 16).into_font().color(&GATE),
            )
        }))
        .map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::WorldKind;

    #[test]
    fn draws_a_png_of_both_worlds() {
        let dir = std::env::temp_dir().join(format!("mission-view-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for kind in [WorldKind::Open, WorldKind::Urban] {
            let w = World::generate(kind, 2);
            let m = w.default_mission().unwrap();
            let track: Vec<TrackPoint> = m
                .gates
                .iter()
                .enumerate()
                .map(|(i, g)| TrackPoint {
                    t_s: i as f64,
                    ned_m: g.center_ned_m + nalgebra::Vector3::new(0.5, -0.5, 0.2),
                })
                .collect();
            let p = dir.join(format!("{kind}.png"));
            draw(&p, &m, Some(&w), Some(&track)).unwrap();
            let bytes = std::fs::read(&p).unwrap();
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
            assert!(bytes.len() > 10_000, "{}", bytes.len());
        }
        // An unwritable place is an error that names the file, not a panic.
        let bad = dir.join("no/such/dir/x.png");
        let m = World::generate(WorldKind::Open, 2)
            .default_mission()
            .unwrap();
        let e = draw(&bad, &m, None, None).unwrap_err();
        assert!(e.to_string().starts_with(&bad.display().to_string()), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
