//! QGroundControl `.plan` files, read and written in QGroundControl's own format, so that a
//! plan drawn in QGroundControl flies here and a generated one opens in QGroundControl.
//!
//! The format is QGroundControl's "Plan" file (QGroundControl `PlanMasterController`,
//! `MissionController::_loadJsonMissionFileV2`, `SimpleMissionItem::save`; user guide "Plan
//! View", file format "Plan File Format"):
//!
//! ```json
//! {
//!     "fileType": "Plan",
//!     "geoFence": { "circles": [], "polygons": [], "version": 2 },
//!     "groundStation": "QGroundControl",
//!     "mission": {
//!         "cruiseSpeed": 15,
//!         "firmwareType": 12,
//!         "globalPlanAltitudeMode": 1,
//!         "hoverSpeed": 5,
//!         "items": [
//!             { "AMSLAltAboveTerrain": null, "Altitude": 10, "AltitudeMode": 1,
//!               "autoContinue": true, "command": 16, "doJumpId": 1, "frame": 3,
//!               "params": [0, 1.75, 1.5, 90, 47.3978, 8.5457, 10], "type": "SimpleItem" }
//!         ],
//!         "plannedHomePosition": [47.397742, 8.545594, 488],
//!         "vehicleType": 2,
//!         "version": 2
//!     },
//!     "rallyPoints": { "points": [], "version": 2 },
//!     "version": 1
//! }
//! ```
//!
//! What is read, and what it means here:
//! - `fileType` must be `"Plan"`, `version` 1, `mission.version` 2 (the format QGroundControl
//!   has written since v3.3). `groundStation` is kept as written.
//! - `mission.plannedHomePosition` `[lat deg, lon deg, alt m AMSL]` is the home of the local
//!   NED frame (and the ground: the worlds are flat at home altitude).
//! - `mission.firmwareType` (`MAV_AUTOPILOT`, 12 = PX4), `vehicleType` (`MAV_TYPE`, 2 =
//!   quadrotor), `cruiseSpeed`/`hoverSpeed` (m/s) and `globalPlanAltitudeMode` are kept as
//!   written; missing ones take QGroundControl's defaults (PX4, quadrotor, 15 m/s, 5 m/s).
//! - `mission.items`: each `SimpleItem` is one mission item (`command`, `frame`, `params` of
//!   7 numbers where `null` is NaN, `autoContinue`, `doJumpId`). Its meaning is the one of
//!   [`crate::items`]: every `MAV_CMD_NAV_WAYPOINT` (16) is a gate, `params[1]` is half the
//!   gate's width (default 3.5 m when 0 or null), `params[2]` half its height (default 3.0 m),
//!   `params[3]` its yaw in degrees from north (null: the heading of the leg arriving at it),
//!   `params[4..7]` latitude, longitude and altitude of its centre. The altitude the vehicle
//!   gets is `params[6]`, as for QGroundControl when it uploads; the `Altitude`,
//!   `AltitudeMode` and `AMSLAltAboveTerrain` fields QGroundControl keeps for its editor are
//!   checked to be numbers, kept and written back, but not used.
//! - Take-off (22), land (21), return to launch (20), loiter time (19), delay (93) and change
//!   speed (178) are accepted and are not gates: the flight controller flies them (their
//!   positions are checked: a take-off below ground is an error). Any other command is an
//!   error naming the item and `command`; so is a frame other than 0 (global, AMSL), 3
//!   (global, relative to home) and their `_INT` twins 5 and 6 on an item with a position.
//! - `ComplexItem`s (survey, corridor scan, structure scan) are patterns that QGroundControl
//!   expands into waypoints only when it uploads them; we do not expand them. They are kept
//!   (and written back unchanged), are not gates, and [`Plan::complex_items`] lists them so
//!   that the `mission` command can warn about them.
//! - `geoFence` and `rallyPoints` are kept as written (or written empty).
//!
//! An item is named by its index in `mission.items`, from 0 (the MAVLink `seq` it gets on
//! PX4 when the plan has no complex items). Every error names the file, the item and the
//! field, e.g. `a.plan: item 3: params[6] (altitude): altitude -5 m is below ground (home)`;
//! malformed JSON is reported with its line and column. Nothing here panics on any input.
//!
//! Writing follows QGroundControl's layout (keys in the order it sorts them, four-space
//! indent, NaN as `null`), and is a pure function of the plan: the same plan gives the same
//! bytes.

use crate::geo::Geo;
use crate::items::{self, RawItem};
use crate::mission::Mission;
use serde::Serialize;
use serde_json::Value;
use std::path::Path;

/// `fileType` of a plan file.
pub const FILE_TYPE: &str = "Plan";
/// Plan file `version` (QGroundControl `PlanMasterController::kPlanFileVersion`).
pub const PLAN_VERSION: i64 = 1;
/// `mission.version` (QGroundControl `MissionController::_missionFileVersion`).
pub const MISSION_VERSION: i64 = 2;
/// `geoFence.version` / `rallyPoints.version` written for empty fences and rally points.
pub const GEOFENCE_VERSION: i64 = 2;
pub const RALLY_VERSION: i64 = 2;
/// `MAV_AUTOPILOT_PX4` (MAVLink common.xml), what our vehicle reports.
pub const FIRMWARE_PX4: i64 = 12;
/// `MAV_TYPE_QUADROTOR` (MAVLink common.xml).
pub const VEHICLE_QUADROTOR: i64 = 2;
/// QGroundControl's offline-editing defaults, m/s (QGroundControl `App.SettingsGroup.json`:
/// `offlineEditingCruiseSpeed` 15, `offlineEditingHoverSpeed` 5).
pub const DEFAULT_CRUISE_SPEED_M_S: f64 = 15.0;
pub const DEFAULT_HOVER_SPEED_M_S: f64 = 5.0;
/// QGroundControl's `AltMode` numbers (`QGroundControlQmlGlobal::AltMode`): 1 relative to
/// home (frame 3), 2 AMSL (frame 0).
pub const ALT_MODE_RELATIVE: i64 = 1;
pub const ALT_MODE_ABSOLUTE: i64 = 2;
/// `groundStation` of the plans we write.
pub const GROUND_STATION: &str = "mission";

/// A plan file that could not be read, with where and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("{file}: {problem}")]
    Io { file: String, problem: String },
    #[error("{file}: line {line}, column {column}: {problem}")]
    Syntax {
        file: String,
        line: usize,
        column: usize,
        problem: String,
    },
    #[error("{file}: {field}: {problem}")]
    Field {
        file: String,
        field: String,
        problem: String,
    },
    #[error("{file}: item {index}: {field}: {problem}")]
    Item {
        file: String,
        index: usize,
        field: String,
        problem: String,
    },
}

/// QGroundControl's editor fields of a `SimpleItem` (kept and written back, not used).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QgcAltitude {
    /// `Altitude`, m (NaN: `null`).
    pub altitude_m: f64,
    /// `AltitudeMode` (`QGroundControlQmlGlobal::AltMode`).
    pub mode: i64,
    /// `AMSLAltAboveTerrain`, m (NaN: `null`).
    pub amsl_alt_above_terrain_m: f64,
}

/// A `SimpleItem`: one mission item.
#[derive(Debug, Clone, PartialEq)]
pub struct SimpleItem {
    pub raw: RawItem,
    /// `doJumpId` (QGroundControl numbers items from 1).
    pub do_jump_id: Option<i64>,
    pub qgc_altitude: Option<QgcAltitude>,
}

/// A `ComplexItem` (survey, corridor scan, structure scan): kept as written, not flown.
#[derive(Debug, Clone, PartialEq)]
pub struct ComplexItem {
    /// `complexItemType` (e.g. `"survey"`), or `"?"` when absent.
    pub complex_type: String,
    /// The item's JSON as read, written back unchanged.
    pub json: Value,
}

#[derive(Debug, Clone, PartialEq)]
pub enum PlanItem {
    Simple(SimpleItem),
    Complex(ComplexItem),
}

/// A QGroundControl plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub ground_station: String,
    pub firmware_type: i64,
    pub vehicle_type: i64,
    pub cruise_speed_m_s: f64,
    pub hover_speed_m_s: f64,
    pub global_plan_altitude_mode: Option<i64>,
    /// `plannedHomePosition`.
    pub home: Geo,
    pub items: Vec<PlanItem>,
    /// `geoFence` and `rallyPoints` as read.
    pub geo_fence: Value,
    pub rally_points: Value,
}

/// One bad field: (field, problem).
type FieldResult<T> = Result<T, (String, String)>;

impl Plan {
    /// The plan of a mission: one waypoint per gate (frame 3, altitude above home, the field
    /// mapping of [`crate::items`]), for PX4 on a quadrotor, empty fence and rally points.
    pub fn from_mission(mission: &Mission) -> Plan {
        let items = items::mission_to_raw_items(mission)
            .into_iter()
            .enumerate()
            .map(|(i, raw)| {
                PlanItem::Simple(SimpleItem {
                    raw,
                    do_jump_id: Some(i as i64 + 1),
                    qgc_altitude: Some(QgcAltitude {
                        altitude_m: raw.params[6],
                        mode: ALT_MODE_RELATIVE,
                        amsl_alt_above_terrain_m: f64::NAN,
                    }),
                })
            })
            .collect();
        Plan {
            ground_station: GROUND_STATION.to_string(),
            firmware_type: FIRMWARE_PX4,
            vehicle_type: VEHICLE_QUADROTOR,
            cruise_speed_m_s: DEFAULT_CRUISE_SPEED_M_S,
            hover_speed_m_s: DEFAULT_HOVER_SPEED_M_S,
            global_plan_altitude_mode: Some(ALT_MODE_RELATIVE),
            home: mission.home,
            items,
            geo_fence: empty_geo_fence(),
            rally_points: empty_rally_points(),
        }
    }

    /// Read and check the plan file at `path` (see [`Plan::parse`]).
    pub fn read(path: &Path) -> Result<Plan, PlanError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| PlanError::Io {
            file: file.clone(),
            problem: format!("cannot read the plan file: {e}"),
        })?;
        Plan::parse(&bytes, &file)
    }

    /// Parse and check a plan; `file` names it in errors. A plan that parses also gives a
    /// mission ([`Plan::mission`] cannot fail on it).
    pub fn parse(bytes: &[u8], file: &str) -> Result<Plan, PlanError> {
        let root: Value = serde_json::from_slice(bytes).map_err(|e| syntax_error(file, &e))?;
        let plan = Plan::from_json(&root).map_err(|e| e.into_plan_error(file))?;
        plan.mission(file)?;
        Ok(plan)
    }

    fn from_json(root: &Value) -> Result<Plan, ItemOrField> {
        let root = root.as_object().ok_or_else(|| {
            field(
                "(file)",
                format!("expected a JSON object, found {}", describe(root)),
            )
        })?;
        match root.get("fileType") {
            Some(Value::String(s)) if s == FILE_TYPE => {}
            Some(v) => {
                return Err(field(
                    "fileType",
                    format!("expected \"{FILE_TYPE}\", found {}", describe(v)),
                ));
            }
            None => {
                return Err(field(
                    "fileType",
                    format!("missing (expected \"{FILE_TYPE}\")"),
                ));
            }
        }
        let version = get_int(root.get("version"), "version")?;
        if version != Some(PLAN_VERSION) {
            return Err(field(
                "version",
                format!(
                    "{} is not supported (expected {PLAN_VERSION})",
                    version.map_or("missing".to_string(), |v| v.to_string())
                ),
            ));
        }
        let ground_station = match root.get("groundStation") {
            None => String::new(),
            Some(Value::String(s)) => s.clone(),
            Some(v) => {
                return Err(field(
                    "groundStation",
                    format!("expected a string, found {}", describe(v)),
                ));
            }
        };
        let geo_fence = section(root.get("geoFence"), "geoFence", empty_geo_fence)?;
        let rally_points = section(root.get("rallyPoints"), "rallyPoints", empty_rally_points)?;
        let m = match root.get("mission") {
            Some(Value::Object(m)) => m,
            Some(v) => {
                return Err(field(
                    "mission",
                    format!("expected an object, found {}", describe(v)),
                ));
            }
            None => return Err(field("mission", "missing".to_string())),
        };
        let mversion = get_int(m.get("version"), "mission.version")?;
        if mversion != Some(MISSION_VERSION) {
            return Err(field(
                "mission.version",
                format!(
                    "{} is not supported (expected {MISSION_VERSION}, the format of \
                     QGroundControl 3.3 and later)",
                    mversion.map_or("missing".to_string(), |v| v.to_string())
                ),
            ));
        }
        let firmware_type =
            get_int(m.get("firmwareType"), "mission.firmwareType")?.unwrap_or(FIRMWARE_PX4);
        let vehicle_type =
            get_int(m.get("vehicleType"), "mission.vehicleType")?.unwrap_or(VEHICLE_QUADROTOR);
        let cruise_speed_m_s = get_speed(m.get("cruiseSpeed"), "mission.cruiseSpeed")?
            .unwrap_or(DEFAULT_CRUISE_SPEED_M_S);
        let hover_speed_m_s = get_speed(m.get("hoverSpeed"), "mission.hoverSpeed")?
            .unwrap_or(DEFAULT_HOVER_SPEED_M_S);
        let global_plan_altitude_mode = get_int(
            m.get("globalPlanAltitudeMode"),
            "mission.globalPlanAltitudeMode",
        )?;
        let home = get_home(m.get("plannedHomePosition"))?;
        let items = match m.get("items") {
            Some(Value::Array(a)) => a,
            Some(v) => {
                return Err(field(
                    "mission.items",
                    format!("expected an array, found {}", describe(v)),
                ));
            }
            None => return Err(field("mission.items", "missing".to_string())),
        };
        // Each item is one MAVLink mission item; a plan the vehicle would answer with
        // MAV_MISSION_NO_SPACE is refused here, before any item is parsed.
        if items.len() > usize::from(crate::protocol::MAX_ITEMS) {
            return Err(field(
                "mission.items",
                format!(
                    "{} items, more than a vehicle takes ({})",
                    items.len(),
                    crate::protocol::MAX_ITEMS
                ),
            ));
        }
        let items = items
            .iter()
            .enumerate()
            .map(|(i, it)| parse_item(it).map_err(|(f, p)| ItemOrField::Item(i, f, p)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Plan {
            ground_station,
            firmware_type,
            vehicle_type,
            cruise_speed_m_s,
            hover_speed_m_s,
            global_plan_altitude_mode,
            home,
            items,
            geo_fence,
            rally_points,
        })
    }

    /// The gates of the plan (every waypoint, in order; see [`crate::items`]), after the
    /// checks of every item. `file` names the plan in errors.
    pub fn mission(&self, file: &str) -> Result<Mission, PlanError> {
        let mut raw = Vec::with_capacity(self.items.len());
        let mut index = Vec::with_capacity(self.items.len());
        for (i, it) in self.items.iter().enumerate() {
            if let PlanItem::Simple(s) = it {
                raw.push(s.raw);
                index.push(i);
            }
        }
        items::raw_items_to_mission(self.home, &raw).map_err(|e| PlanError::Item {
            file: file.to_string(),
            index: index.get(e.index).copied().unwrap_or(e.index),
            field: plan_field_name(e.field),
            problem: e.problem,
        })
    }

    /// The index in `mission.items` of each gate of [`Plan::mission`] (its waypoints).
    pub fn gate_item_indices(&self) -> Vec<usize> {
        self.items
            .iter()
            .enumerate()
            .filter_map(|(i, it)| match it {
                PlanItem::Simple(s) if s.raw.command == items::CMD_NAV_WAYPOINT => Some(i),
                _ => None,
            })
            .collect()
    }

    /// Index and type of every complex item (kept, not flown).
    pub fn complex_items(&self) -> impl Iterator<Item = (usize, &str)> {
        self.items
            .iter()
            .enumerate()
            .filter_map(|(i, it)| match it {
                PlanItem::Complex(c) => Some((i, c.complex_type.as_str())),
                PlanItem::Simple(_) => None,
            })
    }

    /// The plan as QGroundControl writes it (sorted keys, four-space indent, trailing
    /// newline). The same plan gives the same bytes.
    pub fn to_json(&self) -> String {
        let items: Vec<ItemOut> = self
            .items
            .iter()
            .map(|it| match it {
                PlanItem::Simple(s) => ItemOut::Simple(SimpleOut::new(s)),
                PlanItem::Complex(c) => ItemOut::Complex(&c.json),
            })
            .collect();
        let out = PlanOut {
            file_type: FILE_TYPE,
            geo_fence: &self.geo_fence,
            ground_station: &self.ground_station,
            mission: MissionOut {
                cruise_speed: finite_or_null(self.cruise_speed_m_s),
                firmware_type: self.firmware_type,
                global_plan_altitude_mode: self.global_plan_altitude_mode,
                hover_speed: finite_or_null(self.hover_speed_m_s),
                items,
                planned_home_position: [
                    finite_or_null(self.home.lat_deg),
                    finite_or_null(self.home.lon_deg),
                    finite_or_null(self.home.alt_m),
                ],
                vehicle_type: self.vehicle_type,
                version: MISSION_VERSION,
            },
            rally_points: &self.rally_points,
            version: PLAN_VERSION,
        };
        let mut buf = Vec::new();
        let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
        let mut ser = serde_json::Serializer::with_formatter(&mut buf, fmt);
        // Serialising these plain structs into memory cannot fail (no maps with non-string
        // keys, no I/O); should it ever, the plan is written as far as it got.
        let _ = out.serialize(&mut ser);
        let mut s = String::from_utf8_lossy(&buf).into_owned();
        s.push('\n');
        s
    }

    /// Write the plan to `path` ([`Plan::to_json`]).
    pub fn write(&self, path: &Path) -> Result<(), PlanError> {
        std::fs::write(path, self.to_json()).map_err(|e| PlanError::Io {
            file: path.display().to_string(),
            problem: format!("cannot write the plan file: {e}"),
        })
    }
}

/// Read a plan file and its mission in one go.
pub fn read_mission(path: &Path) -> Result<(Plan, Mission), PlanError> {
    let plan = Plan::read(path)?;
    let mission = plan.mission(&path.display().to_string())?;
    Ok((plan, mission))
}

fn empty_geo_fence() -> Value {
    serde_json::json!({ "circles": [], "polygons": [], "version": GEOFENCE_VERSION })
}

fn empty_rally_points() -> Value {
    serde_json::json!({ "points": [], "version": RALLY_VERSION })
}

/// A top-level problem or one of item `i`.
enum ItemOrField {
    Field((String, String)),
    Item(usize, String, String),
}

fn field(name: &str, problem: String) -> ItemOrField {
    ItemOrField::Field((name.to_string(), problem))
}

impl From<(String, String)> for ItemOrField {
    fn from(e: (String, String)) -> Self {
        ItemOrField::Field(e)
    }
}

impl ItemOrField {
    fn into_plan_error(self, file: &str) -> PlanError {
        match self {
            ItemOrField::Field((field, problem)) => PlanError::Field {
                file: file.to_string(),
                field,
                problem,
            },
            ItemOrField::Item(index, field, problem) => PlanError::Item {
                file: file.to_string(),
                index,
                field,
                problem,
            },
        }
    }
}

fn syntax_error(file: &str, e: &serde_json::Error) -> PlanError {
    let msg = e.to_string();
    // serde_json appends " at line L column C"; the position is given separately.
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    let msg = msg.strip_suffix(&suffix).unwrap_or(&msg).to_string();
    let problem = if e.is_eof() {
        format!("invalid JSON: {msg} (the file is truncated)")
    } else {
        format!("invalid JSON: {msg}")
    };
    PlanError::Syntax {
        file: file.to_string(),
        line: e.line(),
        column: e.column(),
        problem,
    }
}

/// A short description of a JSON value for messages: its type and, for scalars, the value.
pub(crate) fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".to_string(),
        Value::Bool(b) => format!("boolean {b}"),
        Value::Number(n) => format!("number {n}"),
        Value::String(s) => {
            let short: String = s.chars().take(40).collect();
            if short.len() < s.len() {
                format!("string {short:?}...")
            } else {
                format!("string {short:?}")
            }
        }
        Value::Array(a) => format!("an array of {}", a.len()),
        Value::Object(_) => "an object".to_string(),
    }
}

/// An integer field (a JSON number with no fraction), None when absent.
pub(crate) fn get_int(v: Option<&Value>, name: &str) -> FieldResult<Option<i64>> {
    match v {
        None => Ok(None),
        Some(v) => as_int(v).map(Some).ok_or_else(|| {
            (
                name.to_string(),
                format!("expected an integer, found {}", describe(v)),
            )
        }),
    }
}

fn as_int(v: &Value) -> Option<i64> {
    if let Some(i) = v.as_i64() {
        return Some(i);
    }
    // 16.0 is accepted as 16; 16.5 or 1e30 are not integers.
    let f = v.as_f64()?;
    (f.fract() == 0.0 && f.abs() < 9.0e15).then_some(f as i64)
}

/// A number or `null` (NaN).
pub(crate) fn as_number_or_null(v: &Value) -> Option<f64> {
    match v {
        Value::Null => Some(f64::NAN),
        Value::Number(n) => n.as_f64(),
        _ => None,
    }
}

fn get_speed(v: Option<&Value>, name: &str) -> FieldResult<Option<f64>> {
    match v {
        None => Ok(None),
        Some(v) => match v.as_f64() {
            Some(s) if s.is_finite() && s >= 0.0 => Ok(Some(s)),
            _ => Err((
                name.to_string(),
                format!("expected a speed >= 0 m/s, found {}", describe(v)),
            )),
        },
    }
}

fn get_home(v: Option<&Value>) -> FieldResult<Geo> {
    const NAME: &str = "mission.plannedHomePosition";
    let a = match v {
        Some(Value::Array(a)) if a.len() == 3 => a,
        Some(v) => {
            return Err((
                NAME.to_string(),
                format!(
                    "expected [latitude deg, longitude deg, altitude m AMSL], found {}",
                    describe(v)
                ),
            ));
        }
        None => return Err((NAME.to_string(), "missing".to_string())),
    };
    let mut x = [0.0; 3];
    const WHAT: [&str; 3] = ["latitude", "longitude", "altitude"];
    for (k, v) in a.iter().enumerate() {
        x[k] = v.as_f64().ok_or_else(|| {
            (
                format!("{NAME}[{k}] ({})", WHAT[k]),
                format!("expected a number, found {}", describe(v)),
            )
        })?;
    }
    let home = Geo::new(x[0], x[1], x[2]);
    if !(-90.0..=90.0).contains(&home.lat_deg) {
        return Err((
            format!("{NAME}[0] (latitude)"),
            format!("{} is not a latitude in [-90, 90] deg", home.lat_deg),
        ));
    }
    if !(-180.0..=180.0).contains(&home.lon_deg) {
        return Err((
            format!("{NAME}[1] (longitude)"),
            format!("{} is not a longitude in [-180, 180] deg", home.lon_deg),
        ));
    }
    Ok(home)
}

/// `geoFence` / `rallyPoints`: an object kept as is, or the empty one when absent.
fn section(v: Option<&Value>, name: &str, empty: fn() -> Value) -> Result<Value, ItemOrField> {
    match v {
        None => Ok(empty()),
        Some(v @ Value::Object(_)) => Ok(v.clone()),
        Some(v) => Err(field(
            name,
            format!("expected an object, found {}", describe(v)),
        )),
    }
}

/// The names of [`items::check_item`]'s fields as they are in a plan file.
fn plan_field_name(item_field: &str) -> String {
    match item_field {
        "param1" => "params[0]".to_string(),
        "param2" => "params[1]".to_string(),
        "param3" => "params[2]".to_string(),
        "param4" => "params[3]".to_string(),
        "latitude (param5)" => "params[4] (latitude)".to_string(),
        "longitude (param6)" => "params[5] (longitude)".to_string(),
        "altitude (param7)" => "params[6] (altitude)".to_string(),
        other => other.to_string(),
    }
}

/// One element of `mission.items`, checked for types only (the meaning is checked by
/// [`Plan::mission`]).
fn parse_item(v: &Value) -> FieldResult<PlanItem> {
    let o = v.as_object().ok_or_else(|| {
        (
            "(item)".to_string(),
            format!("expected an object, found {}", describe(v)),
        )
    })?;
    if let Some(complex) = complex_item(o, v)? {
        return Ok(complex);
    }
    let command = bounded_int(o, "command", u16::MAX.into(), "MAV_CMD")? as u16;
    let frame = bounded_int(o, "frame", u8::MAX.into(), "MAV_FRAME")? as u8;
    let p = item_params(o)?;
    let autocontinue = match o.get("autoContinue") {
        None => true,
        Some(Value::Bool(b)) => *b,
        Some(v) => {
            return Err((
                "autoContinue".to_string(),
                format!("expected true or false, found {}", describe(v)),
            ));
        }
    };
    let do_jump_id = get_int(o.get("doJumpId"), "doJumpId")?;
    let number = |name: &str| -> FieldResult<f64> {
        match o.get(name) {
            None => Ok(f64::NAN),
            Some(v) => as_number_or_null(v).ok_or_else(|| {
                (
                    name.to_string(),
                    format!("expected a number or null, found {}", describe(v)),
                )
            }),
        }
    };
    let altitude_m = number("Altitude")?;
    let amsl = number("AMSLAltAboveTerrain")?;
    let mode = get_int(o.get("AltitudeMode"), "AltitudeMode")?;
    let qgc_altitude = mode.map(|mode| QgcAltitude {
        altitude_m,
        mode,
        amsl_alt_above_terrain_m: amsl,
    });
    Ok(PlanItem::Simple(SimpleItem {
        raw: RawItem {
            command,
            frame,
            params: p,
            autocontinue,
        },
        do_jump_id,
        qgc_altitude,
    }))
}

/// `None` for a "SimpleItem"; the item itself, kept whole, for a "ComplexItem"; an error for
/// any other `type`.
fn complex_item(o: &serde_json::Map<String, Value>, v: &Value) -> FieldResult<Option<PlanItem>> {
    match o.get("type") {
        Some(Value::String(t)) if t == "SimpleItem" => Ok(None),
        Some(Value::String(t)) if t == "ComplexItem" => {
            let complex_type = match o.get("complexItemType") {
                Some(Value::String(s)) => s.clone(),
                _ => "?".to_string(),
            };
            Ok(Some(PlanItem::Complex(ComplexItem {
                complex_type,
                json: v.clone(),
            })))
        }
        Some(t) => Err((
            "type".to_string(),
            format!(
                "expected \"SimpleItem\" or \"ComplexItem\", found {}",
                describe(t)
            ),
        )),
        None => Err((
            "type".to_string(),
            "missing (expected \"SimpleItem\" or \"ComplexItem\")".to_string(),
        )),
    }
}

/// The required integer field `name` in 0..=`max`; `what` names the numbering (MAV_CMD).
fn bounded_int(
    o: &serde_json::Map<String, Value>,
    name: &str,
    max: i64,
    what: &str,
) -> FieldResult<i64> {
    match get_int(o.get(name), name)? {
        Some(x) if (0..=max).contains(&x) => Ok(x),
        Some(x) => Err((
            name.to_string(),
            format!("{x} is not a {what} number (0..{max})"),
        )),
        None => Err((name.to_string(), "missing".to_string())),
    }
}

/// The item's 7 `params`, numbers or null (NaN).
fn item_params(o: &serde_json::Map<String, Value>) -> FieldResult<[f64; 7]> {
    let params = match o.get("params") {
        Some(Value::Array(a)) if a.len() == 7 => a,
        Some(Value::Array(a)) => {
            return Err((
                "params".to_string(),
                format!("expected 7 entries, found {}", a.len()),
            ));
        }
        Some(v) => {
            return Err((
                "params".to_string(),
                format!("expected an array of 7 numbers, found {}", describe(v)),
            ));
        }
        None => return Err(("params".to_string(), "missing".to_string())),
    };
    let mut p = [0.0; 7];
    for (k, v) in params.iter().enumerate() {
        p[k] = as_number_or_null(v).ok_or_else(|| {
            (
                format!("params[{k}]"),
                format!("expected a number or null, found {}", describe(v)),
            )
        })?;
    }
    Ok(p)
}

/// A number as QGroundControl writes it: integral values without a fraction (`15`, not
/// `15.0`), NaN and infinities as `null`, everything else the shortest decimal that reads
/// back to the same f64.
#[derive(Clone, Copy)]
struct Num(f64);

impl Serialize for Num {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let x = self.0;
        // 2^53: every integer below is exact in an f64; -0.0 keeps its sign as a float.
        if x.fract() == 0.0
            && x.abs() < 9_007_199_254_740_992.0
            && !(x == 0.0 && x.is_sign_negative())
        {
            s.serialize_i64(x as i64)
        } else if x.is_finite() {
            s.serialize_f64(x)
        } else {
            s.serialize_none()
        }
    }
}

fn finite_or_null(x: f64) -> Num {
    Num(x)
}

// Output structs: field order is QGroundControl's (it writes keys sorted, upper case first),
// and does not depend on serde_json's map type.

#[derive(Serialize)]
struct PlanOut<'a> {
    #[serde(rename = "fileType")]
    file_type: &'a str,
    #[serde(rename = "geoFence")]
    geo_fence: &'a Value,
    #[serde(rename = "groundStation")]
    ground_station: &'a str,
    mission: MissionOut<'a>,
    #[serde(rename = "rallyPoints")]
    rally_points: &'a Value,
    version: i64,
}

#[derive(Serialize)]
struct MissionOut<'a> {
    #[serde(rename = "cruiseSpeed")]
    cruise_speed: Num,
    #[serde(rename = "firmwareType")]
    firmware_type: i64,
    #[serde(
        rename = "globalPlanAltitudeMode",
        skip_serializing_if = "Option::is_none"
    )]
    global_plan_altitude_mode: Option<i64>,
    #[serde(rename = "hoverSpeed")]
    hover_speed: Num,
    items: Vec<ItemOut<'a>>,
    #[serde(rename = "plannedHomePosition")]
    planned_home_position: [Num; 3],
    #[serde(rename = "vehicleType")]
    vehicle_type: i64,
    version: i64,
}

#[derive(Serialize)]
#[serde(untagged)]
enum ItemOut<'a> {
    Simple(SimpleOut),
    Complex(&'a Value),
}

#[derive(Serialize)]
struct SimpleOut {
    #[serde(
        rename = "AMSLAltAboveTerrain",
        skip_serializing_if = "Option::is_none"
    )]
    amsl_alt_above_terrain: Option<Num>,
    #[serde(rename = "Altitude", skip_serializing_if = "Option::is_none")]
    altitude: Option<Num>,
    #[serde(rename = "AltitudeMode", skip_serializing_if = "Option::is_none")]
    altitude_mode: Option<i64>,
    #[serde(rename = "autoContinue")]
    auto_continue: bool,
    command: u16,
    #[serde(rename = "doJumpId", skip_serializing_if = "Option::is_none")]
    do_jump_id: Option<i64>,
    frame: u8,
    params: [Num; 7],
    #[serde(rename = "type")]
    item_type: &'static str,
}

impl SimpleOut {
    fn new(s: &SimpleItem) -> SimpleOut {
        let q = s.qgc_altitude;
        SimpleOut {
            amsl_alt_above_terrain: q.map(|q| finite_or_null(q.amsl_alt_above_terrain_m)),
            altitude: q.map(|q| finite_or_null(q.altitude_m)),
            altitude_mode: q.map(|q| q.mode),
            auto_continue: s.raw.autocontinue,
            command: s.raw.command,
            do_jump_id: s.do_jump_id,
            frame: s.raw.frame,
            params: s.raw.params.map(finite_or_null),
            item_type: "SimpleItem",
        }
    }
}

#[cfg(test)]
mod tests;
