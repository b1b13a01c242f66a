//! What the page draws, as JSON: the static scene (world, gates, home), the live poses, and
//! recorded runs. Everything stays in the local NED frame (metres north, east, down of the
//! frame origin, the first vehicle's pad); the page converts to three.js axes in one place
//! (`viewer/web/main.js`, `nedToThree`).

use mission::{Gate, Mission, World};
use serde::Serialize;

use crate::station::{Flier, Station, StationCounts};

/// A gate as the page draws it: centre (NED, m), yaw and pitch of the passing direction
/// (rad, the mission crate's gate frame), width and height (m).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GateJson {
    pub c: [f64; 3],
    pub yaw: f64,
    pub pitch: f64,
    pub w: f64,
    pub h: f64,
}

impl From<&Gate> for GateJson {
    fn from(g: &Gate) -> Self {
        GateJson {
            c: [g.center_ned_m.x, g.center_ned_m.y, g.center_ned_m.z],
            yaw: g.yaw_rad,
            pitch: g.pitch_rad,
            w: g.width_m,
            h: g.height_m,
        }
    }
}

/// A building: its NED box (min and max corners; min.z is the roof, negative up).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BuildingJson {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// The world: kind, the field's half extent, buildings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorldJson {
    pub kind: String,
    pub half_extent_m: f64,
    pub buildings: Vec<BuildingJson>,
}

impl From<&World> for WorldJson {
    fn from(w: &World) -> Self {
        WorldJson {
            kind: w.kind.as_str().to_string(),
            half_extent_m: w.half_extent_m,
            buildings: w
                .buildings
                .iter()
                .map(|b| BuildingJson {
                    min: [b.min_ned_m.x, b.min_ned_m.y, b.min_ned_m.z],
                    max: [b.max_ned_m.x, b.max_ned_m.y, b.max_ned_m.z],
                })
                .collect(),
        }
    }
}

pub fn gates_json(gates: &[Gate]) -> Vec<GateJson> {
    gates.iter().map(GateJson::from).collect()
}

/// The static part of the live scene (`GET /api/scene`): the world, the gates (downloaded,
/// else the `--plan`'s), home, and each vehicle's trail so far.
#[derive(Debug, Clone, Serialize)]
pub struct LiveScene {
    pub mode: &'static str,
    pub version: u64,
    pub world: Option<WorldJson>,
    pub gates: Vec<GateJson>,
    /// Where the gates came from: "vehicle" (downloaded), "plan" (`--plan`), or "none".
    pub gates_from: &'static str,
    pub home: Option<[f64; 3]>,
    pub trails: Vec<TrailJson>,
    pub counts: StationCounts,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrailJson {
    pub id: u8,
    /// n, e, d, n, e, d, ... m.
    pub p: Vec<f32>,
}

/// One vehicle's pose for the live feed.
#[derive(Debug, Clone, Serialize)]
pub struct PoseJson {
    pub id: u8,
    pub p: Option<[f32; 3]>,
    pub q: Option<[f32; 4]>,
    pub flier: Flier,
    pub armed: bool,
    pub mode: &'static str,
    pub gate: Option<usize>,
    pub lost: bool,
}

/// One event of the live feed (`GET /api/live`, Server-Sent Events).
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    pub seq: u64,
    pub scene_version: u64,
    pub vehicles: Vec<PoseJson>,
    pub counts: StationCounts,
    /// Feed events no page got because it was slow (summed over pages).
    pub feed_dropped: u64,
}

/// What the live viewer was given at start: the world and the plan.
#[derive(Debug, Clone, Default)]
pub struct Given {
    pub world: Option<World>,
    pub plan: Option<Mission>,
}

pub fn live_scene(st: &Station, given: &Given) -> LiveScene {
    let (gates, from) = match (st.mission(), &given.plan) {
        (Some(m), _) => (gates_json(&m.gates), "vehicle"),
        (None, Some(p)) => (gates_json(&p.gates), "plan"),
        (None, None) => (Vec::new(), "none"),
    };
    let home = st
        .vehicles
        .values()
        .find_map(|v| v.home.map(|(_, l)| [l.x, l.y, l.z]))
        .or(given.plan.as_ref().map(|_| [0.0, 0.0, 0.0]));
    LiveScene {
        mode: "live",
        version: st.scene_version,
        world: given.world.as_ref().map(WorldJson::from),
        gates,
        gates_from: from,
        home,
        trails: st
            .vehicles
            .values()
            .map(|v| TrailJson {
                id: v.sysid,
                p: v.trail.iter().flatten().copied().collect(),
            })
            .collect(),
        counts: st.counts,
    }
}

pub fn snapshot(st: &Station, now_ms: u64, seq: u64, feed_dropped: u64) -> Snapshot {
    Snapshot {
        seq,
        scene_version: st.scene_version,
        vehicles: st
            .vehicles
            .values()
            .map(|v| PoseJson {
                id: v.sysid,
                p: v.pos_ned_m.map(|p| [p.x as f32, p.y as f32, p.z as f32]),
                q: v.q.map(|q| q.map(|c| c as f32)),
                flier: v.flier,
                armed: v.armed,
                mode: v.mode_name(),
                gate: v.current_gate(),
                lost: v.lost(now_ms),
            })
            .collect(),
        counts: st.counts,
        feed_dropped,
    }
}
