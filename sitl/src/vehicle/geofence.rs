//! The geofence and the rally points, as pure functions: a fence plan
//! (`MAV_MISSION_TYPE_FENCE`) parsed into inclusion and exclusion polygons and circles, the
//! check of a position against them, PX4's predicted test point, and the choice of where a
//! return goes among home and the rally points (`MAV_MISSION_TYPE_RALLY`).
//!
//! What PX4 does and where (PX4-Autopilot, `src/modules/navigator/`):
//! - upload: `mavlink/mavlink_mission.cpp` refuses a polygon vertex whose vertex count
//!   (param1) is below 3 ("Fence: too few vertices", `MAV_MISSION_ERROR`). We refuse that too,
//!   and also what PX4 stores and later skips (`geofence.cpp` `_updateFence`): a polygon whose
//!   vertices do not all carry its count, a circle with a negative or non-finite radius, a
//!   vertex off the globe. A fence that is stored but not enforced must never happen.
//! - check: `geofence.cpp` `isInsidePolygonOrCircle` (PX4 v1.13): inside when inside at least
//!   one inclusion area (if there is any) and outside every exclusion area; polygons by the
//!   crossing-number test (W. R. Franklin's PNPOLY, as `insidePolygon`), circles by the
//!   horizontal distance to the centre (`insideCircle`). We test in the local NED frame around
//!   home, PX4 tests polygons in raw latitude/longitude: the same answer for fences of the size
//!   a field has. Altitude plays no part in a polygon or circle, as in PX4.
//!   PX4 v1.15 changed several inclusion areas to "inside all of them"; MAVLink's fence
//!   protocol (mavlink.io "Geofence") and QGroundControl's editor mean "inside any": we keep
//!   that.
//! - the maximum distances: `geofence.cpp` `isCloserThanMaxDistToHome` (GF_MAX_HOR_DIST) and
//!   `isBelowMaxAltitude` (GF_MAX_VER_DIST), each off at 0.
//! - prediction (GF_PREDICT = 1): `navigator_main.cpp` `geofence_breach_check` tests the point
//!   one braking distance ahead along the horizontal velocity, and the altitude one vertical
//!   braking distance ahead; the braking distances are
//!   `GeofenceBreachAvoidance/geofence_breach_avoidance.cpp`
//!   `computeBrakingDistanceMultirotor` / `computeVerticalBrakingDistanceMultirotor`: a
//!   jerk-limited stop (MPC_JERK_AUTO, MPC_ACC_HOR) that starts at the largest acceleration
//!   (MPC_ACC_HOR_MAX), plus the distance flown in one check interval (200 ms).
//! - rally points: `rtl.cpp` `findRtlDestination` (RTL_TYPE 0, PX4's default): home, unless a
//!   rally point more than 10 m from home is closer to the vehicle by more than 2 m.

use mavlink::dialects::common::{MISSION_ITEM_INT_DATA, MavMissionResult, MavMissionType};
use mission::Geo;
use mission::items::{
    CMD_FENCE_CIRCLE_EXCLUSION, CMD_FENCE_CIRCLE_INCLUSION, CMD_FENCE_POLYGON_VERTEX_EXCLUSION,
    CMD_FENCE_POLYGON_VERTEX_INCLUSION, CMD_FENCE_RETURN_POINT, CMD_RALLY_POINT, ItemError,
    RawItem,
};
use nalgebra::Vector3;

/// PX4 checks the fence every 200 ms (`navigator_main.cpp`, `GEOFENCE_CHECK_INTERVAL_US`); the
/// braking distance adds what is flown in that time.
pub const CHECK_INTERVAL_S: f64 = 0.2;
/// A rally point within this distance of home is not a destination of its own (`rtl.cpp`,
/// `MAX_DIST_FROM_HOME_FOR_LAND_APPROACHES`), m.
pub const RALLY_MIN_DIST_FROM_HOME_M: f64 = 10.0;
/// A rally point must be closer than the best destination so far by this much (`rtl.cpp`,
/// `MIN_DIST_THRESHOLD`), m.
pub const RALLY_MIN_GAIN_M: f64 = 2.0;
/// The smallest polygon (`mavlink_mission.cpp`: "Fence: too few vertices").
pub const MIN_POLYGON_VERTICES: usize = 3;

/// One fence area.
#[derive(Debug, Clone, PartialEq)]
pub enum Area {
    /// A polygon; `inclusion`: the vehicle must stay inside, else outside.
    Polygon { inclusion: bool, vertices: Vec<Geo> },
    /// A circle of `radius_m` around `center`.
    Circle {
        inclusion: bool,
        center: Geo,
        radius_m: f64,
    },
}

/// A parsed fence plan.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Fence {
    pub areas: Vec<Area>,
    /// MAV_CMD_NAV_FENCE_RETURN_POINT, stored as PX4 stores it (PX4's multicopter does not fly
    /// to it either: `geofence.cpp` skips it).
    pub return_point: Option<Geo>,
}

impl Fence {
    /// True when the plan has no area (an empty or return-point-only plan: nothing to enforce).
    pub fn is_empty(&self) -> bool {
        self.areas.is_empty()
    }

    /// The fence in the local NED frame around `home`.
    pub fn to_ned(&self, home: &Geo) -> FenceNed {
        let xy = |g: &Geo| {
            let n = home.to_ned(g);
            [n.x, n.y]
        };
        FenceNed {
            areas: self
                .areas
                .iter()
                .map(|a| match a {
                    Area::Polygon {
                        inclusion,
                        vertices,
                    } => AreaNed::Polygon {
                        inclusion: *inclusion,
                        vertices: vertices.iter().map(xy).collect(),
                    },
                    Area::Circle {
                        inclusion,
                        center,
                        radius_m,
                    } => AreaNed::Circle {
                        inclusion: *inclusion,
                        center: xy(center),
                        radius_m: *radius_m,
                    },
                })
                .collect(),
        }
    }
}

/// A fence area in local NED (north, east), m.
#[derive(Debug, Clone, PartialEq)]
pub enum AreaNed {
    Polygon {
        inclusion: bool,
        vertices: Vec<[f64; 2]>,
    },
    Circle {
        inclusion: bool,
        center: [f64; 2],
        radius_m: f64,
    },
}

impl AreaNed {
    fn inclusion(&self) -> bool {
        match self {
            AreaNed::Polygon { inclusion, .. } | AreaNed::Circle { inclusion, .. } => *inclusion,
        }
    }

    /// Whether the horizontal point `p` (north, east) is inside the area.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        match self {
            AreaNed::Polygon { vertices, .. } => inside_polygon(vertices, p),
            AreaNed::Circle {
                center, radius_m, ..
            } => {
                let (dn, de) = (p[0] - center[0], p[1] - center[1]);
                dn * dn + de * de < radius_m * radius_m
            }
        }
    }
}

/// The fence in local NED, ready for checks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FenceNed {
    pub areas: Vec<AreaNed>,
}

impl FenceNed {
    /// PX4 v1.13's rule: inside at least one inclusion area if there is any, and outside
    /// every exclusion area. An empty fence contains everything.
    pub fn allows(&self, p: [f64; 2]) -> bool {
        let mut any_inclusion = false;
        let mut inside_inclusion = false;
        for a in &self.areas {
            let inside = a.contains(p);
            if a.inclusion() {
                any_inclusion = true;
                inside_inclusion |= inside;
            } else if inside {
                return false;
            }
        }
        !any_inclusion || inside_inclusion
    }
}

/// Crossing-number point-in-polygon (PNPOLY): a ray from `p` towards +east crosses the edges
/// an odd number of times when `p` is inside. Vertices as (north, east).
pub fn inside_polygon(v: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut inside = false;
    let n = v.len();
    if n < MIN_POLYGON_VERTICES {
        return false;
    }
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (v[i], v[j]);
        if (a[0] > p[0]) != (b[0] > p[0]) {
            let east_at = (b[1] - a[1]) * (p[0] - a[0]) / (b[0] - a[0]) + a[1];
            if p[1] < east_at {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

fn err(index: usize, field: &'static str, problem: String, result: MavMissionResult) -> ItemError {
    ItemError {
        index,
        field,
        problem,
        result,
    }
}

/// The latitude and longitude of a fence or rally item, checked.
fn position(index: usize, it: &RawItem) -> Result<(f64, f64), ItemError> {
    let (lat, lon) = (it.params[4], it.params[5]);
    if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
        return Err(err(
            index,
            "latitude (x)",
            format!("{lat} is not a latitude in [-90, 90] deg"),
            MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
        ));
    }
    if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
        return Err(err(
            index,
            "longitude (y)",
            format!("{lon} is not a longitude in [-180, 180] deg"),
            MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y,
        ));
    }
    Ok((lat, lon))
}

/// A fence plan's items as areas, checked as the module docs say. Errors name the item (its
/// index in the plan) and the field.
pub fn parse_fence(items: &[MISSION_ITEM_INT_DATA]) -> Result<Fence, ItemError> {
    let raw: Vec<RawItem> = items.iter().map(RawItem::from_mavlink).collect();
    let mut fence = Fence::default();
    let mut i = 0;
    while i < raw.len() {
        let it = &raw[i];
        match it.command {
            CMD_FENCE_RETURN_POINT => {
                let (lat, lon) = position(i, it)?;
                fence.return_point = Some(Geo::new(lat, lon, it.params[6]));
                i += 1;
            }
            CMD_FENCE_CIRCLE_INCLUSION | CMD_FENCE_CIRCLE_EXCLUSION => {
                let (lat, lon) = position(i, it)?;
                let r = it.params[0];
                if !(r.is_finite() && r >= 0.0) {
                    return Err(err(
                        i,
                        "param1 (radius)",
                        format!("circle radius {r} m is not a distance (>= 0)"),
                        MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                    ));
                }
                fence.areas.push(Area::Circle {
                    inclusion: it.command == CMD_FENCE_CIRCLE_INCLUSION,
                    center: Geo::new(lat, lon, 0.0),
                    radius_m: r,
                });
                i += 1;
            }
            CMD_FENCE_POLYGON_VERTEX_INCLUSION | CMD_FENCE_POLYGON_VERTEX_EXCLUSION => {
                let count = it.params[0];
                // PX4 rounds param1 to the vertex count (`mavlink_mission.cpp`, + 0.5).
                let n = if count.is_finite() && count >= 0.0 {
                    (count + 0.5) as usize
                } else {
                    0
                };
                if n < MIN_POLYGON_VERTICES {
                    return Err(err(
                        i,
                        "param1 (vertex count)",
                        format!(
                            "a polygon needs at least {MIN_POLYGON_VERTICES} vertices, got {count}"
                        ),
                        MavMissionResult::MAV_MISSION_ERROR,
                    ));
                }
                let mut vertices = Vec::with_capacity(n.min(raw.len() - i));
                for k in 0..n {
                    let j = i + k;
                    let Some(v) = raw.get(j) else {
                        return Err(err(
                            i,
                            "param1 (vertex count)",
                            format!("the polygon has {n} vertices but the plan ends after {k}"),
                            MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                        ));
                    };
                    if v.command != it.command || v.params[0] != count {
                        return Err(err(
                            j,
                            "param1 (vertex count)",
                            format!(
                                "vertex {k} of the polygon starting at item {i} ({n} vertices) \
                                 is MAV_CMD {} with vertex count {}",
                                v.command, v.params[0]
                            ),
                            MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                        ));
                    }
                    let (lat, lon) = position(j, v)?;
                    vertices.push(Geo::new(lat, lon, 0.0));
                }
                fence.areas.push(Area::Polygon {
                    inclusion: it.command == CMD_FENCE_POLYGON_VERTEX_INCLUSION,
                    vertices,
                });
                i += n;
            }
            c => {
                return Err(err(
                    i,
                    "command",
                    format!("MAV_CMD {c} is not a fence item"),
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                ));
            }
        }
    }
    Ok(fence)
}

/// A rally point: where, and whether its altitude is above home (frames 3, 6) or AMSL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RallyPoint {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    pub alt_relative: bool,
}

/// A rally plan's points, checked.
pub fn parse_rally(items: &[MISSION_ITEM_INT_DATA]) -> Result<Vec<RallyPoint>, ItemError> {
    items
        .iter()
        .enumerate()
        .map(|(i, it)| {
            let raw = RawItem::from_mavlink(it);
            if raw.command != CMD_RALLY_POINT {
                return Err(err(
                    i,
                    "command",
                    format!("MAV_CMD {} is not a rally point (5100)", raw.command),
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                ));
            }
            let (lat, lon) = position(i, &raw)?;
            if !raw.params[6].is_finite() {
                return Err(err(
                    i,
                    "altitude (z)",
                    format!("{} is not an altitude", raw.params[6]),
                    MavMissionResult::MAV_MISSION_INVALID_PARAM7,
                ));
            }
            Ok(RallyPoint {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: raw.params[6],
                // MAV_FRAME_GLOBAL_RELATIVE_ALT (3) and its _INT twin (6).
                alt_relative: matches!(raw.frame, 3 | 6),
            })
        })
        .collect()
}

/// The mission servers' plan check: fence and rally plans must parse (flight plans are
/// checked item by item and flown by the mission manager).
pub fn check_plan(t: MavMissionType, items: &[MISSION_ITEM_INT_DATA]) -> Result<(), ItemError> {
    match t {
        MavMissionType::MAV_MISSION_TYPE_FENCE => parse_fence(items).map(|_| ()),
        MavMissionType::MAV_MISSION_TYPE_RALLY => parse_rally(items).map(|_| ()),
        _ => Ok(()),
    }
}

/// The limits a position is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Limits {
    /// GF_MAX_HOR_DIST, m from home (0: off).
    pub max_hor_m: f64,
    /// GF_MAX_VER_DIST, m above home (0: off).
    pub max_ver_m: f64,
    /// Home in the local frame, NED m (the distances are measured from it).
    pub home_ned_m: Vector3<f64>,
}

/// What a check found, as PX4's `geofence_result` has it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Verdict {
    pub max_dist: bool,
    pub max_alt: bool,
    pub custom_fence: bool,
}

impl Verdict {
    pub fn any(&self) -> bool {
        self.max_dist || self.max_alt || self.custom_fence
    }

    /// PX4's text for the first violation (`commander/HealthAndArmingChecks/checks/
    /// geofenceCheck.cpp`).
    pub fn text(&self) -> Option<&'static str> {
        if self.max_dist {
            Some("Geofence violation: exceeding maximum distance to Home")
        } else if self.max_alt {
            Some("Geofence violation: exceeding maximum altitude above Home")
        } else if self.custom_fence {
            Some("Geofence violation: approaching or outside geofence")
        } else {
            None
        }
    }
}

/// The check of one (test) point, NED in the local frame (the fence's).
pub fn check(p: &Vector3<f64>, fence: &FenceNed, l: &Limits) -> Verdict {
    let h = p - l.home_ned_m;
    Verdict {
        // PX4's inside is strictly below the limit (`dist_xy < GF_MAX_HOR_DIST`).
        max_dist: l.max_hor_m > 0.0 && h.x.hypot(h.y) >= l.max_hor_m,
        max_alt: l.max_ver_m > 0.0 && -h.z >= l.max_ver_m,
        custom_fence: !fence.allows([p.x, p.y]),
    }
}

/// The braking parameters of the prediction (PX4 names).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Braking {
    /// MPC_ACC_HOR, m/s^2.
    pub acc_hor: f64,
    /// MPC_ACC_HOR_MAX, m/s^2.
    pub acc_hor_max: f64,
    /// MPC_ACC_UP_MAX, m/s^2.
    pub acc_up_max: f64,
    /// MPC_ACC_DOWN_MAX, m/s^2.
    pub acc_down_max: f64,
    /// MPC_JERK_AUTO, m/s^3.
    pub jerk: f64,
}

/// Distance of a jerk-limited stop from speed `v` >= 0 with acceleration `a0` (in the
/// direction of motion) at its start: the jerk takes the acceleration from `a0` down to
/// `-acc` (at most), holds it, and back to 0 as the speed reaches 0. PX4 plans the same stop
/// with `VelocitySmoothing` (`computeBrakingDistanceMultirotor`). Closed form: the part
/// until the acceleration is 0, then a symmetric stop from the speed reached, whose distance
/// is its speed times half its duration.
pub fn stopping_distance(v: f64, a0: f64, acc: f64, jerk: f64) -> f64 {
    if !(v.is_finite() && v > 0.0 && acc > 0.0 && jerk > 0.0) {
        return 0.0;
    }
    let a0 = a0.max(0.0);
    let t0 = a0 / jerk;
    let d0 = v * t0 + 0.5 * a0 * t0 * t0 - jerk * t0 * t0 * t0 / 6.0;
    let v1 = v + 0.5 * a0 * t0;
    let duration = if v1 >= acc * acc / jerk {
        v1 / acc + acc / jerk
    } else {
        2.0 * (v1 / jerk).sqrt()
    };
    d0 + 0.5 * v1 * duration
}

/// PX4's test point with GF_PREDICT: the horizontal braking distance ahead along the
/// horizontal velocity, and the vertical one ahead along the climb rate, each with the
/// distance flown in one check interval.
pub fn predicted_point(p: &Vector3<f64>, vel: &Vector3<f64>, b: &Braking) -> Vector3<f64> {
    let v_hor = vel.x.hypot(vel.y);
    let a0 = b.acc_hor.max(b.acc_hor_max);
    let d_hor = stopping_distance(v_hor, a0, b.acc_hor, b.jerk) + CHECK_INTERVAL_S * v_hor;
    let (dn, de) = if v_hor > 1e-6 {
        (vel.x / v_hor * d_hor, vel.y / v_hor * d_hor)
    } else {
        (0.0, 0.0)
    };
    // Climbing (vz < 0 in NED) stops with the downward acceleration, as PX4's
    // `computeVerticalBrakingDistanceMultirotor` has it.
    let climb = -vel.z;
    let a0v = b.acc_up_max.max(b.acc_down_max);
    let acc_v = if climb > 0.0 {
        b.acc_down_max
    } else {
        b.acc_up_max
    };
    let d_ver = stopping_distance(climb.abs(), a0v, acc_v, b.jerk) + CHECK_INTERVAL_S * climb.abs();
    Vector3::new(p.x + dn, p.y + de, p.z - climb.signum() * d_ver)
}

/// Where a return goes (`rtl.cpp` `findRtlDestination`, RTL_TYPE 0): the index of the rally
/// point chosen, or `None` for home. `pos` and `rally` are (north, east) around home.
pub fn rtl_destination(pos: [f64; 2], rally: &[[f64; 2]]) -> Option<usize> {
    let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let mut best = dist(pos, [0.0, 0.0]);
    let mut chosen = None;
    for (i, r) in rally.iter().enumerate() {
        if dist(*r, [0.0, 0.0]) <= RALLY_MIN_DIST_FROM_HOME_M {
            continue;
        }
        let d = dist(pos, *r);
        if d + RALLY_MIN_GAIN_M < best {
            best = d;
            chosen = Some(i);
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use mission::PX4_SITL_HOME;

    const HOME: Geo = PX4_SITL_HOME;

    fn item(cmd: u16, p1: f32, north_m: f64, east_m: f64) -> MISSION_ITEM_INT_DATA {
        let g = HOME.from_ned(&Vector3::new(north_m, east_m, 0.0));
        mission::items::raw_to_mavlink(
            0,
            &RawItem {
                command: cmd,
                frame: 3,
                params: [f64::from(p1), 0.0, 0.0, 0.0, g.lat_deg, g.lon_deg, 0.0],
                autocontinue: true,
            },
        )
    }

    /// A square of half side `h` around (n, e), as a polygon's items.
    fn square(cmd: u16, n: f64, e: f64, h: f64) -> Vec<MISSION_ITEM_INT_DATA> {
        [(-h, -h), (h, -h), (h, h), (-h, h)]
            .iter()
            .map(|(dn, de)| item(cmd, 4.0, n + dn, e + de))
            .collect()
    }

    fn ned(items: &[MISSION_ITEM_INT_DATA]) -> FenceNed {
        parse_fence(items).unwrap().to_ned(&HOME)
    }

    #[test]
    fn point_in_polygon_convex_concave_and_edges() {
        let sq = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        assert!(inside_polygon(&sq, [5.0, 5.0]));
        assert!(!inside_polygon(&sq, [15.0, 5.0]));
        assert!(!inside_polygon(&sq, [5.0, -0.1]));
        // An L shape: the notch is outside.
        let l = [
            [0.0, 0.0],
            [10.0, 0.0],
            [10.0, 4.0],
            [4.0, 4.0],
            [4.0, 10.0],
            [0.0, 10.0],
        ];
        assert!(inside_polygon(&l, [2.0, 8.0]));
        assert!(inside_polygon(&l, [8.0, 2.0]));
        assert!(!inside_polygon(&l, [8.0, 8.0]));
        // The same polygon wound the other way.
        let mut r = l;
        r.reverse();
        assert!(!inside_polygon(&r, [8.0, 8.0]));
        assert!(inside_polygon(&r, [2.0, 8.0]));
        // Fewer than 3 vertices contain nothing.
        assert!(!inside_polygon(&sq[..2], [5.0, 0.0]));
    }

    #[test]
    fn a_polygon_in_local_ned_around_home() {
        let f = ned(&square(CMD_FENCE_POLYGON_VERTEX_INCLUSION, 0.0, 0.0, 40.0));
        assert!(f.allows([0.0, 0.0]));
        assert!(f.allows([39.0, -39.0]));
        assert!(!f.allows([41.0, 0.0]));
        assert!(!f.allows([0.0, -41.0]));
    }

    #[test]
    fn circles_inclusion_and_exclusion() {
        let f = ned(&[item(CMD_FENCE_CIRCLE_INCLUSION, 30.0, 0.0, 0.0)]);
        assert!(f.allows([29.0, 0.0]));
        assert!(!f.allows([0.0, 30.5]));
        let f = ned(&[item(CMD_FENCE_CIRCLE_EXCLUSION, 5.0, 20.0, 0.0)]);
        assert!(f.allows([0.0, 0.0]));
        assert!(!f.allows([22.0, 1.0]));
    }

    #[test]
    fn several_inclusion_areas_mean_inside_any_and_exclusions_cut_holes() {
        let mut items = square(CMD_FENCE_POLYGON_VERTEX_INCLUSION, 0.0, 0.0, 20.0);
        items.push(item(CMD_FENCE_CIRCLE_INCLUSION, 15.0, 100.0, 0.0));
        items.extend(square(CMD_FENCE_POLYGON_VERTEX_EXCLUSION, 10.0, 10.0, 3.0));
        let f = ned(&items);
        assert!(f.allows([0.0, 0.0]), "in the square");
        assert!(f.allows([100.0, 5.0]), "in the circle");
        assert!(!f.allows([50.0, 0.0]), "between them");
        assert!(!f.allows([10.0, 10.0]), "in the hole");
        // Exclusions alone: everything else is allowed.
        let f = ned(&square(CMD_FENCE_POLYGON_VERTEX_EXCLUSION, 10.0, 10.0, 3.0));
        assert!(f.allows([500.0, -300.0]));
        assert!(!f.allows([11.0, 9.0]));
        // No fence: everything.
        assert!(FenceNed::default().allows([1e6, 1e6]));
    }

    #[test]
    fn bad_fences_are_refused_naming_item_and_field() {
        // Fewer than 3 vertices: PX4's MAV_MISSION_ERROR.
        let two = vec![
            item(CMD_FENCE_POLYGON_VERTEX_INCLUSION, 2.0, 0.0, 0.0),
            item(CMD_FENCE_POLYGON_VERTEX_INCLUSION, 2.0, 10.0, 0.0),
        ];
        let e = parse_fence(&two).unwrap_err();
        assert_eq!(
            (e.index, e.field, e.result),
            (
                0,
                "param1 (vertex count)",
                MavMissionResult::MAV_MISSION_ERROR
            )
        );
        // A count that does not match: vertex 2 says 3, the others 4.
        let mut sq = square(CMD_FENCE_POLYGON_VERTEX_INCLUSION, 0.0, 0.0, 10.0);
        sq[2].param1 = 3.0;
        let e = parse_fence(&sq).unwrap_err();
        assert_eq!(
            (e.index, e.result),
            (2, MavMissionResult::MAV_MISSION_INVALID_PARAM1)
        );
        assert!(
            e.to_string().starts_with("item 2: param1 (vertex count): "),
            "{e}"
        );
        // More vertices announced than the plan has.
        let sq = square(CMD_FENCE_POLYGON_VERTEX_INCLUSION, 0.0, 0.0, 10.0);
        let e = parse_fence(&sq[..3]).unwrap_err();
        assert_eq!(
            (e.index, e.result),
            (0, MavMissionResult::MAV_MISSION_INVALID_PARAM1)
        );
        // A negative radius, a NaN one.
        for r in [-1.0, f32::NAN] {
            let e = parse_fence(&[item(CMD_FENCE_CIRCLE_INCLUSION, r, 0.0, 0.0)]).unwrap_err();
            assert_eq!(
                (e.field, e.result),
                (
                    "param1 (radius)",
                    MavMissionResult::MAV_MISSION_INVALID_PARAM1
                )
            );
        }
        // A vertex off the globe.
        let mut sq = square(CMD_FENCE_POLYGON_VERTEX_EXCLUSION, 0.0, 0.0, 10.0);
        sq[1].x = 1_000_000_000;
        let e = parse_fence(&sq).unwrap_err();
        assert_eq!(
            (e.index, e.result),
            (1, MavMissionResult::MAV_MISSION_INVALID_PARAM5_X)
        );
        // A rally plan with a fence item.
        let e = check_plan(MavMissionType::MAV_MISSION_TYPE_RALLY, &sq).unwrap_err();
        assert_eq!(e.result, MavMissionResult::MAV_MISSION_UNSUPPORTED);
        // And the good ones pass.
        let mut ok = square(CMD_FENCE_POLYGON_VERTEX_INCLUSION, 0.0, 0.0, 10.0);
        ok.push(item(CMD_FENCE_CIRCLE_EXCLUSION, 0.0, 3.0, 3.0));
        ok.push(item(CMD_FENCE_RETURN_POINT, 0.0, 1.0, 1.0));
        let f = parse_fence(&ok).unwrap();
        assert_eq!(f.areas.len(), 2);
        assert!(f.return_point.is_some());
        assert!(check_plan(MavMissionType::MAV_MISSION_TYPE_FENCE, &ok).is_ok());
    }

    #[test]
    fn the_maximum_distances_and_their_texts() {
        let l = Limits {
            max_hor_m: 50.0,
            max_ver_m: 20.0,
            home_ned_m: Vector3::zeros(),
        };
        let f = FenceNed::default();
        assert!(!check(&Vector3::new(30.0, 30.0, -19.0), &f, &l).any());
        let v = check(&Vector3::new(40.0, 30.0, -5.0), &f, &l);
        assert!(v.max_dist && !v.max_alt);
        // Measured from home: the same point is near a home moved next to it.
        let moved = Limits {
            home_ned_m: Vector3::new(30.0, 30.0, 0.0),
            ..l
        };
        assert!(!check(&Vector3::new(40.0, 30.0, -5.0), &f, &moved).any());
        assert_eq!(
            v.text(),
            Some("Geofence violation: exceeding maximum distance to Home")
        );
        assert!(check(&Vector3::new(0.0, 0.0, -20.0), &f, &l).max_alt);
        assert!(!check(&Vector3::new(1e4, 0.0, -1e3), &f, &Limits::default()).any());
    }

    #[test]
    fn stopping_distance_matches_a_jerk_limited_integration() {
        // Integrate the same stop in small steps: jerk down to -acc, hold, jerk back to 0.
        fn integrate(v0: f64, a0: f64, acc: f64, jerk: f64) -> f64 {
            let dt = 1e-5;
            let (mut v, mut a, mut x) = (v0, a0, 0.0);
            while v > 0.0 {
                // Ramp the acceleration back to 0 when the speed left equals what that ramp
                // removes (a^2 / 2j), else push it down towards -acc.
                let ramp = a * a / (2.0 * jerk);
                if a < 0.0 && v <= ramp {
                    a += jerk * dt;
                } else {
                    a = (a - jerk * dt).max(-acc);
                }
                v += a * dt;
                x += v * dt;
            }
            x
        }
        for (v, a0) in [(5.0, 5.0), (1.0, 5.0), (0.3, 0.0), (12.0, 0.0), (2.0, 3.0)] {
            let want = integrate(v, a0, 3.0, 4.0);
            let got = stopping_distance(v, a0, 3.0, 4.0);
            assert!(
                (got - want).abs() < 0.01 * want.max(0.1),
                "v {v} a0 {a0}: {got} vs {want}"
            );
        }
        assert_eq!(stopping_distance(0.0, 5.0, 3.0, 4.0), 0.0);
    }

    #[test]
    fn the_predicted_point_lies_ahead_along_the_velocity() {
        let b = Braking {
            acc_hor: 3.0,
            acc_hor_max: 5.0,
            acc_up_max: 4.0,
            acc_down_max: 3.0,
            jerk: 4.0,
        };
        let p = Vector3::new(10.0, 0.0, -5.0);
        assert_eq!(predicted_point(&p, &Vector3::zeros(), &b), p);
        let q = predicted_point(&p, &Vector3::new(0.0, 5.0, 0.0), &b);
        assert!(q.x == p.x && q.y > 5.0 && q.z == p.z, "{q:?}");
        let expect = stopping_distance(5.0, 5.0, 3.0, 4.0) + CHECK_INTERVAL_S * 5.0;
        assert!((q.y - expect).abs() < 1e-9);
        // Climbing: the point is higher (more negative down).
        let q = predicted_point(&p, &Vector3::new(0.0, 0.0, -2.0), &b);
        assert!(q.z < p.z, "{q:?}");
    }

    proptest::proptest! {
        /// Whatever a ground station sends: fence and rally plans parse or are refused with a
        /// named item, never panic; a parsed fence answers every point.
        #[test]
        fn any_plan_parses_or_is_refused_and_checks_never_panic(
            raw in proptest::collection::vec(
                (5000u16..5005, -3.0f32..8.0, proptest::num::i32::ANY, proptest::num::i32::ANY),
                0..24,
            ),
            pn in -1e4f64..1e4,
            pe in -1e4f64..1e4,
        ) {
            let items: Vec<MISSION_ITEM_INT_DATA> = raw
                .iter()
                .map(|&(cmd, p1, x, y)| {
                    let mut it = item(cmd, p1.round(), 0.0, 0.0);
                    it.x = x;
                    it.y = y;
                    it
                })
                .collect();
            match parse_fence(&items) {
                Ok(f) => {
                    let n = f.to_ned(&HOME);
                    let _ = n.allows([pn, pe]);
                    let _ = check(&Vector3::new(pn, pe, -5.0), &n, &Limits::default());
                }
                Err(e) => proptest::prop_assert!(e.index < items.len()),
            }
            let _ = parse_rally(&items);
        }
    }

    #[test]
    fn rtl_goes_to_the_closest_of_home_and_the_rally_points() {
        // Closer to a rally point: that one.
        assert_eq!(
            rtl_destination([45.0, 0.0], &[[30.0, 0.0], [-80.0, 0.0]]),
            Some(0)
        );
        // Closer to home: home.
        assert_eq!(rtl_destination([5.0, 0.0], &[[30.0, 0.0]]), None);
        // A rally point within 10 m of home is never one.
        assert_eq!(rtl_destination([9.0, 0.0], &[[9.0, 0.0]]), None);
        // Must be closer by more than 2 m.
        assert_eq!(rtl_destination([20.0, 0.0], &[[39.0, 0.0]]), None);
        assert_eq!(rtl_destination([20.0, 0.0], &[[37.5, 0.0]]), Some(0));
        // The closest of several.
        assert_eq!(
            rtl_destination([100.0, 0.0], &[[60.0, 0.0], [90.0, 0.0], [20.0, 0.0]]),
            Some(1)
        );
    }
}
