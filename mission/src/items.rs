//! Mission items (`MISSION_ITEM_INT`) and how gates map onto them.
//!
//! A gate is a `MAV_CMD_NAV_WAYPOINT` (16) item, so that a plan drawn in QGroundControl flies
//! and a generated one opens in QGroundControl and flies on PX4. Fields (MAVLink `MAV_CMD`
//! reference for `MAV_CMD_NAV_WAYPOINT`; our use of each):
//!
//! | field    | MAVLink meaning          | gate                                               |
//! |----------|--------------------------|----------------------------------------------------|
//! | param1   | hold time, s             | written 0; ignored when read                        |
//! | param2   | acceptance radius, m     | half the gate **width**; 0/NaN/absent: 3.5 m wide;  |
//! |          |                          | negative or over 10 km: refused                     |
//! | param3   | pass radius, m           | half the gate **height** (abs); 0/NaN: 3.0 m high;  |
//! |          |                          | over 10 km: refused                                 |
//! | param4   | yaw, deg (NaN: unchanged)| gate **yaw**, the passing heading, deg from north;  |
//! |          |                          | NaN: the heading of the leg arriving at the gate    |
//! | x, y     | latitude, longitude 1e7  | gate centre                                         |
//! | z        | altitude, m (per frame)  | gate centre altitude                                |
//!
//! The acceptance radius keeps its meaning for a flight controller that flies the mission as
//! plain waypoints: reaching half the gate's width from its centre is being in the gate.
//! Pass radius is a fixed-wing field that PX4 multicopters ignore. A gate's pitch has no
//! field in a waypoint: gates read from items have pitch 0 and a pitched gate is written
//! as a vertical one (documented loss; generated missions have pitch 0).
//!
//! Frames: `MAV_FRAME_GLOBAL` (0, altitude AMSL), `MAV_FRAME_GLOBAL_RELATIVE_ALT` (3,
//! altitude above home; what we write), and their deprecated `_INT` twins 5 and 6.
//! Other navigation items a QGroundControl plan has (take-off, land, return to launch,
//! change speed, delay) are accepted and are not checkpoints; the flight controller flies them
//! ([`crate::steps`]), and passes over the camera, gimbal and region-of-interest items, as a
//! PX4 vehicle without a payload does.

use crate::angle::wrap_pi;
use crate::gate::{DEFAULT_GATE_HEIGHT_M, DEFAULT_GATE_WIDTH_M, Gate};
use crate::geo::Geo;
use crate::mission::{Mission, TAKEOFF_POINT_NED_M};
use mavlink::dialects::common::{
    MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionResult, MavMissionType,
};
use num_traits::FromPrimitive;

/// `MAV_CMD` numbers accepted in a mission (flight plan) and what they are to us.
pub const CMD_NAV_WAYPOINT: u16 = 16;
pub const CMD_NAV_LOITER_TIME: u16 = 19;
pub const CMD_NAV_RETURN_TO_LAUNCH: u16 = 20;
pub const CMD_NAV_LAND: u16 = 21;
pub const CMD_NAV_TAKEOFF: u16 = 22;
pub const CMD_NAV_DELAY: u16 = 93;
pub const CMD_DO_CHANGE_SPEED: u16 = 178;
/// Geofence and rally point items (`MAV_CMD_NAV_FENCE_*`, `MAV_CMD_NAV_RALLY_POINT`).
pub const CMD_FENCE_RETURN_POINT: u16 = 5000;
pub const CMD_FENCE_POLYGON_VERTEX_INCLUSION: u16 = 5001;
pub const CMD_FENCE_POLYGON_VERTEX_EXCLUSION: u16 = 5002;
pub const CMD_FENCE_CIRCLE_INCLUSION: u16 = 5003;
pub const CMD_FENCE_CIRCLE_EXCLUSION: u16 = 5004;
pub const CMD_RALLY_POINT: u16 = 5100;

/// Commands of a flight plan we accept.
pub const MISSION_COMMANDS: [u16; 7] = [
    CMD_NAV_WAYPOINT,
    CMD_NAV_LOITER_TIME,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    CMD_NAV_DELAY,
    CMD_DO_CHANGE_SPEED,
];

/// Highest altitude above home of a mission item, a take-off or a reposition, m: the largest
/// vertical distance PX4's geofence can be set to keep (`GF_MAX_VER_DIST`, `@max 10000`,
/// `src/modules/navigator/geofence_params.c`); beyond it no PX4 vehicle could be fenced, and
/// a gate there is a typo (issue 16: 3.4e38 m was accepted).
pub const MAX_HEIGHT_ABOVE_HOME_M: f64 = 10_000.0;

/// Largest half width / half height of a gate (waypoint param2 / param3), m: far beyond any
/// field we fly in, small enough that sizes stay finite numbers.
pub const MAX_GATE_HALF_SIZE_M: f64 = 10_000.0;

/// Frame numbers (`MAV_FRAME`) accepted for positions.
pub const FRAME_GLOBAL: u8 = 0;
pub const FRAME_MISSION: u8 = 2;
pub const FRAME_GLOBAL_RELATIVE_ALT: u8 = 3;
pub const FRAME_GLOBAL_INT: u8 = 5;
pub const FRAME_GLOBAL_RELATIVE_ALT_INT: u8 = 6;

/// One bad field of one item: the message names the item index and the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("item {index}: {field}: {problem}")]
pub struct ItemError {
    pub index: usize,
    pub field: &'static str,
    pub problem: String,
    /// The MISSION_ACK result a vehicle answers for this problem.
    pub result: MavMissionResult,
}

/// An item in plain numbers (the common ground of `MISSION_ITEM_INT` and a plan's
/// `SimpleItem`): latitude and longitude in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawItem {
    pub command: u16,
    pub frame: u8,
    /// param1..param7 (param5/6: latitude/longitude in degrees for global frames).
    pub params: [f64; 7],
    pub autocontinue: bool,
}

impl RawItem {
    /// From a received MAVLink item.
    pub fn from_mavlink(it: &MISSION_ITEM_INT_DATA) -> RawItem {
        let global = is_global_frame(it.frame as u8);
        let scale = if global { 1e-7 } else { 1e-4 };
        RawItem {
            command: it.command as u16,
            frame: it.frame as u8,
            params: [
                it.param1 as f64,
                it.param2 as f64,
                it.param3 as f64,
                it.param4 as f64,
                it.x as f64 * scale,
                it.y as f64 * scale,
                it.z as f64,
            ],
            autocontinue: it.autocontinue != 0,
        }
    }
}

fn is_global_frame(frame: u8) -> bool {
    matches!(
        frame,
        FRAME_GLOBAL | FRAME_GLOBAL_RELATIVE_ALT | FRAME_GLOBAL_INT | FRAME_GLOBAL_RELATIVE_ALT_INT
    ) || frame == 10 // MAV_FRAME_GLOBAL_TERRAIN_ALT, refused later with a clear message
        || frame == 11
}

/// Degrees * 1e7 as the int32 of `MISSION_ITEM_INT`, or None when out of range.
pub fn deg_to_e7(deg: f64) -> Option<i32> {
    let v = (deg * 1e7).round();
    (v.is_finite() && v >= i32::MIN as f64 && v <= i32::MAX as f64).then_some(v as i32)
}

/// Check one flight-plan item (`index` for the message) and return its altitude above home
/// if it has a position.
pub fn check_item(index: usize, it: &RawItem, home: &Geo) -> Result<Option<f64>, ItemError> {
    let err = |(field, problem, result): Problem| ItemError {
        index,
        field,
        problem,
        result,
    };
    check_command_and_params(it).map_err(err)?;
    let positional = matches!(
        it.command,
        CMD_NAV_WAYPOINT | CMD_NAV_LOITER_TIME | CMD_NAV_TAKEOFF | CMD_NAV_LAND
    );
    if !positional {
        return Ok(None);
    }
    check_position(it, home).map(Some).map_err(err)
}

/// What is wrong with an item: the field, the problem, the MAVLink answer.
type Problem = (&'static str, String, MavMissionResult);

/// The command is one of a mission's, its params 1-4 are not infinite and a waypoint's gate
/// size is in range.
fn check_command_and_params(it: &RawItem) -> Result<(), Problem> {
    if !MISSION_COMMANDS.contains(&it.command) && !crate::steps::is_payload(it.command) {
        return Err((
            "command",
            format!(
                "MAV_CMD {} is not supported in a mission (supported: waypoint 16, loiter time 19, \
                 return to launch 20, land 21, takeoff 22, delay 93, change speed 178, and the \
                 camera, gimbal and region-of-interest items, which are passed over)",
                it.command
            ),
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
        ));
    }
    for (k, p) in it.params[..4].iter().enumerate() {
        if p.is_infinite() {
            const NAMES: [&str; 4] = ["param1", "param2", "param3", "param4"];
            let result = [
                MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                MavMissionResult::MAV_MISSION_INVALID_PARAM2,
                MavMissionResult::MAV_MISSION_INVALID_PARAM3,
                MavMissionResult::MAV_MISSION_INVALID_PARAM4,
            ][k];
            return Err((NAMES[k], format!("{p} is not a finite number"), result));
        }
    }
    // A waypoint's acceptance radius is half its gate's width: a negative one is out of range.
    if it.command == CMD_NAV_WAYPOINT && it.params[1] < 0.0 {
        return Err((
            "param2",
            format!(
                "acceptance radius (half the gate width) {} m is negative",
                it.params[1]
            ),
            MavMissionResult::MAV_MISSION_INVALID_PARAM2,
        ));
    }
    // Half width and half height doubled must stay numbers (1e308 m is not a gate).
    if it.command == CMD_NAV_WAYPOINT {
        for (k, name, result) in [
            (1, "param2", MavMissionResult::MAV_MISSION_INVALID_PARAM2),
            (2, "param3", MavMissionResult::MAV_MISSION_INVALID_PARAM3),
        ] {
            if it.params[k].abs() > MAX_GATE_HALF_SIZE_M {
                return Err((
                    name,
                    format!(
                        "{} m is out of range for half a gate's size (at most {MAX_GATE_HALF_SIZE_M} m)",
                        it.params[k]
                    ),
                    result,
                ));
            }
        }
    }
    Ok(())
}

/// A positional item's frame, latitude, longitude and altitude; its altitude above home, m.
fn check_position(it: &RawItem, home: &Geo) -> Result<f64, Problem> {
    let rel_alt = match it.frame {
        FRAME_GLOBAL_RELATIVE_ALT | FRAME_GLOBAL_RELATIVE_ALT_INT => it.params[6],
        FRAME_GLOBAL | FRAME_GLOBAL_INT => it.params[6] - home.alt_m,
        f => {
            return Err((
                "frame",
                format!(
                    "MAV_FRAME {f} is not supported (supported: 0 global AMSL, 3 global relative \
                     altitude, 5, 6)"
                ),
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            ));
        }
    };
    let (lat, lon) = (it.params[4], it.params[5]);
    // Land and take-off may leave the position at 0/0 (QGroundControl does for take-off
    // without position): "here". Only a waypoint must have one.
    let here = lat == 0.0 && lon == 0.0 && it.command != CMD_NAV_WAYPOINT;
    let lat_ok = lat.is_finite() && (-90.0..=90.0).contains(&lat);
    if !here && !lat_ok {
        return Err((
            "latitude (param5)",
            format!("{lat} is not a latitude in [-90, 90] deg"),
            MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
        ));
    }
    let lon_ok = lon.is_finite() && (-180.0..=180.0).contains(&lon);
    if !here && !lon_ok {
        return Err((
            "longitude (param6)",
            format!("{lon} is not a longitude in [-180, 180] deg"),
            MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y,
        ));
    }
    if !rel_alt.is_finite() {
        return Err((
            "altitude (param7)",
            format!("{} is not a finite altitude", it.params[6]),
            MavMissionResult::MAV_MISSION_INVALID_PARAM7,
        ));
    }
    if rel_alt > MAX_HEIGHT_ABOVE_HOME_M {
        return Err((
            "altitude (param7)",
            format!(
                "altitude {rel_alt} m above home is higher than {MAX_HEIGHT_ABOVE_HOME_M} m \
                 (PX4's highest GF_MAX_VER_DIST)"
            ),
            MavMissionResult::MAV_MISSION_INVALID_PARAM7,
        ));
    }
    if it.command != CMD_NAV_LAND && rel_alt < 0.0 {
        return Err((
            "altitude (param7)",
            format!("altitude {rel_alt} m is below ground (home)"),
            MavMissionResult::MAV_MISSION_INVALID_PARAM7,
        ));
    }
    Ok(rel_alt)
}

/// The gates of a flight plan's items: every waypoint in order, with the field mapping of
/// the module docs. Fails on the first bad item.
pub fn raw_items_to_mission(home: Geo, items: &[RawItem]) -> Result<Mission, ItemError> {
    let mut gates = Vec::new();
    let mut prev = TAKEOFF_POINT_NED_M;
    for (i, it) in items.iter().enumerate() {
        let rel_alt = check_item(i, it, &home)?;
        if it.command != CMD_NAV_WAYPOINT {
            continue;
        }
        let rel_alt = rel_alt.unwrap_or(0.0);
        let geo = Geo::new(it.params[4], it.params[5], home.alt_m + rel_alt);
        let center = home.to_ned(&geo);
        let half_w = it.params[1];
        let half_h = it.params[2].abs();
        let width = if half_w.is_finite() && half_w > 0.0 {
            2.0 * half_w
        } else {
            DEFAULT_GATE_WIDTH_M
        };
        let height = if half_h.is_finite() && half_h > 0.0 {
            2.0 * half_h
        } else {
            DEFAULT_GATE_HEIGHT_M
        };
        let yaw = if it.params[3].is_finite() {
            wrap_pi(it.params[3].to_radians())
        } else {
            let leg = center - prev;
            if leg.x.hypot(leg.y) > 1e-6 {
                leg.y.atan2(leg.x)
            } else {
                0.0
            }
        };
        gates.push(Gate {
            center_ned_m: center,
            yaw_rad: yaw,
            pitch_rad: 0.0,
            width_m: width,
            height_m: height,
        });
        prev = center;
    }
    Ok(Mission { home, gates })
}

/// The gates of received MAVLink items (see [`raw_items_to_mission`]).
pub fn items_to_mission(home: Geo, items: &[MISSION_ITEM_INT_DATA]) -> Result<Mission, ItemError> {
    let raw: Vec<RawItem> = items.iter().map(RawItem::from_mavlink).collect();
    raw_items_to_mission(home, &raw)
}

/// One waypoint per gate, in the plain form of [`RawItem`] (frame 3, altitude above home).
pub fn mission_to_raw_items(mission: &Mission) -> Vec<RawItem> {
    mission
        .gates
        .iter()
        .map(|g| {
            let geo = mission.home.from_ned(&g.center_ned_m);
            RawItem {
                command: CMD_NAV_WAYPOINT,
                frame: FRAME_GLOBAL_RELATIVE_ALT,
                params: [
                    0.0,
                    g.width_m / 2.0,
                    g.height_m / 2.0,
                    wrap_pi(g.yaw_rad).to_degrees(),
                    geo.lat_deg,
                    geo.lon_deg,
                    -g.center_ned_m.z,
                ],
                autocontinue: true,
            }
        })
        .collect()
}

/// Build a `MISSION_ITEM_INT` (untargeted: the protocol fills the target fields).
pub fn raw_to_mavlink(seq: u16, it: &RawItem) -> MISSION_ITEM_INT_DATA {
    let global = is_global_frame(it.frame);
    let scale = if global { 1e7 } else { 1e4 };
    let to_i32 = |v: f64| {
        let v = (v * scale).round();
        if v.is_finite() {
            v.clamp(i32::MIN as f64, i32::MAX as f64) as i32
        } else {
            0
        }
    };
    MISSION_ITEM_INT_DATA {
        param1: it.params[0] as f32,
        param2: it.params[1] as f32,
        param3: it.params[2] as f32,
        param4: it.params[3] as f32,
        x: to_i32(it.params[4]),
        y: to_i32(it.params[5]),
        z: it.params[6] as f32,
        seq,
        command: cmd_from_u16(it.command),
        target_system: 0,
        target_component: 0,
        frame: frame_from_u8(it.frame),
        current: 0,
        autocontinue: it.autocontinue as u8,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}

/// The mission as `MISSION_ITEM_INT`s, seq 0.. (untargeted).
pub fn mission_to_items(mission: &Mission) -> Vec<MISSION_ITEM_INT_DATA> {
    mission_to_raw_items(mission)
        .iter()
        .enumerate()
        .map(|(i, it)| raw_to_mavlink(i as u16, it))
        .collect()
}

/// `MavCmd` of a number the dialect knows (the commands we write all are).
pub(crate) fn cmd_from_u16(c: u16) -> MavCmd {
    MavCmd::from_u16(c).unwrap_or(MavCmd::MAV_CMD_NAV_WAYPOINT)
}

pub(crate) fn frame_from_u8(f: u8) -> MavFrame {
    MavFrame::from_u8(f).unwrap_or(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
}

/// A vehicle's check of one received item of a plan of `mission_type` (what its MISSION_ACK
/// says when an item is refused). Flight plans: [`check_item`] against the vehicle's `home`;
/// without one, an item in an AMSL frame (0, 5) cannot be judged and is refused (PX4's
/// mission feasibility checks compare with home too, `MissionFeasibilityChecker`), relative
/// ones are checked as usual. Fence and rally plans: their commands and global frames.
pub fn vehicle_check(
    mission_type: MavMissionType,
    it: &MISSION_ITEM_INT_DATA,
    home: Option<&Geo>,
) -> Result<(), MavMissionResult> {
    let raw = RawItem::from_mavlink(it);
    match mission_type {
        MavMissionType::MAV_MISSION_TYPE_MISSION => {
            // Without a home, one at -inf altitude: an AMSL item's height above it is not
            // finite (refused), a relative item does not use it. (Until issue 16 this was
            // used even where the vehicle knew its home: AMSL items were always refused.)
            let unknown = Geo::new(0.0, 0.0, f64::NEG_INFINITY);
            let home = home.unwrap_or(&unknown);
            match check_item(it.seq as usize, &raw, home) {
                Ok(_) => Ok(()),
                Err(e) => Err(e.result),
            }
        }
        MavMissionType::MAV_MISSION_TYPE_FENCE => {
            if !(CMD_FENCE_RETURN_POINT..=CMD_FENCE_CIRCLE_EXCLUSION).contains(&raw.command) {
                return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED);
            }
            if !is_global_frame(raw.frame) || raw.frame >= 10 {
                return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
            }
            Ok(())
        }
        MavMissionType::MAV_MISSION_TYPE_RALLY => {
            if raw.command != CMD_RALLY_POINT {
                return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED);
            }
            if !is_global_frame(raw.frame) || raw.frame >= 10 {
                return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
            }
            Ok(())
        }
        MavMissionType::MAV_MISSION_TYPE_ALL => Err(MavMissionResult::MAV_MISSION_ERROR),
    }
}
