//! The world beside a plan: `X.plan` has its buildings in `X.world.json`, a small JSON format
//! of our own (QGroundControl's plan has no place for obstacles).
//!
//! ```json
//! {
//!   "format": "mission-world",
//!   "version": 1,
//!   "kind": "urban",
//!   "seed": 5,
//!   "half_extent_m": 102.0,
//!   "buildings": [
//!     {"north_m": [-90.4, -71.9], "east_m": [-89.0, -80.7], "height_m": 23.5},
//!     {"north_m": [-70.1, -61.0], "east_m": [-89.9, -70.2], "height_m": 14.2, "base_m": 3.0}
//!   ]
//! }
//! ```
//!
//! - `format` is `"mission-world"` and `version` 1.
//! - `kind` (`"open"` or `"urban"`) and `seed` say where the buildings came from:
//!   `mission generate --world KIND --seed SEED` wrote them, and `sitl`/`train` with the same
//!   `--world KIND --seed SEED` fly among the same ones. `seed` is an integer in 0..2^64.
//! - `half_extent_m`: the field is the square |north|, |east| <= half_extent_m around home, m.
//! - `buildings`: axis-aligned boxes in the plan's local NED frame (metres north and east of
//!   the plan's `plannedHomePosition`): `north_m` and `east_m` are the `[min, max]` extents,
//!   `height_m` is the roof's height above the ground, `base_m` (optional, default 0: the
//!   building stands on the ground) the height of its underside. One building per line.
//!
//! The buildings in the file are what `mission show` and `mission validate` use, so a world
//! can be edited by hand; [`WorldFile::is_generated`] tells whether it still is the generated
//! one. Writing is a pure function of the world (same world, same bytes) and reading gives
//! back the identical world. Errors name the file and the field (`buildings[4].height_m`).

use crate::plan::describe;
use crate::world::{Building, World, WorldKind};
use nalgebra::Vector3;
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `format` of a world file.
pub const FORMAT: &str = "mission-world";
/// `version` of the world file format.
pub const VERSION: i64 = 1;

/// A world file that could not be read, with where and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldFileError {
    #[error("{file}: {problem}")]
    Io { file: String, problem: String },
    #[error("{file}: line {line}, column {column}: invalid JSON: {problem}")]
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
}

/// Where the world file of the plan at `plan` lives: `X.plan` -> `X.world.json` (a name
/// without the `.plan` extension gets `.world.json` appended).
pub fn world_path(plan: &Path) -> PathBuf {
    let name = plan
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = name.strip_suffix(".plan").unwrap_or(&name);
    plan.with_file_name(format!("{stem}.world.json"))
}

/// Reading and writing [`World`]s.
pub struct WorldFile;

impl WorldFile {
    /// The world as a world file (see the module docs). Same world, same bytes.
    pub fn to_json(world: &World) -> String {
        let num = |x: f64| serde_json::to_string(&x).unwrap_or_else(|_| "null".to_string());
        let mut s = String::new();
        s.push_str("{\n");
        let _ = writeln!(s, "  \"format\": \"{FORMAT}\",");
        let _ = writeln!(s, "  \"version\": {VERSION},");
        let _ = writeln!(s, "  \"kind\": \"{}\",", world.kind.as_str());
        let _ = writeln!(s, "  \"seed\": {},", world.seed);
        let _ = writeln!(s, "  \"half_extent_m\": {},", num(world.half_extent_m));
        if world.buildings.is_empty() {
            s.push_str("  \"buildings\": []\n");
        } else {
            s.push_str("  \"buildings\": [\n");
            for (i, b) in world.buildings.iter().enumerate() {
                let _ = write!(
                    s,
                    "    {{\"north_m\": [{}, {}], \"east_m\": [{}, {}], \"height_m\": {}",
                    num(b.min_ned_m.x),
                    num(b.max_ned_m.x),
                    num(b.min_ned_m.y),
                    num(b.max_ned_m.y),
                    num(-b.min_ned_m.z)
                );
                if b.max_ned_m.z != 0.0 {
                    let _ = write!(s, ", \"base_m\": {}", num(-b.max_ned_m.z));
                }
                s.push('}');
                if i + 1 < world.buildings.len() {
                    s.push(',');
                }
                s.push('\n');
            }
            s.push_str("  ]\n");
        }
        s.push_str("}\n");
        s
    }

    /// Write `world` to `path`.
    pub fn write(world: &World, path: &Path) -> Result<(), WorldFileError> {
        std::fs::write(path, WorldFile::to_json(world)).map_err(|e| WorldFileError::Io {
            file: path.display().to_string(),
            problem: format!("cannot write the world file: {e}"),
        })
    }

    /// Read the world file at `path`.
    pub fn read(path: &Path) -> Result<World, WorldFileError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| WorldFileError::Io {
            file: file.clone(),
            problem: format!("cannot read the world file: {e}"),
        })?;
        WorldFile::parse(&bytes, &file)
    }

    /// Parse a world file; `file` names it in errors.
    pub fn parse(bytes: &[u8], file: &str) -> Result<World, WorldFileError> {
        let root: Value = serde_json::from_slice(bytes).map_err(|e| {
            let msg = e.to_string();
            let suffix = format!(" at line {} column {}", e.line(), e.column());
            WorldFileError::Syntax {
                file: file.to_string(),
                line: e.line(),
                column: e.column(),
                problem: msg.strip_suffix(&suffix).unwrap_or(&msg).to_string(),
            }
        })?;
        parse_world(&root).map_err(|(field, problem)| WorldFileError::Field {
            file: file.to_string(),
            field,
            problem,
        })
    }

    /// True if `world`'s buildings are those its kind and seed generate (not edited).
    pub fn is_generated(world: &World) -> bool {
        World::generate(world.kind, world.seed) == *world
    }
}

type FieldResult<T> = Result<T, (String, String)>;

fn parse_world(root: &Value) -> FieldResult<World> {
    let o = root.as_object().ok_or_else(|| {
        (
            "(file)".to_string(),
            format!("expected a JSON object, found {}", describe(root)),
        )
    })?;
    let get = |name: &str| {
        o.get(name)
            .ok_or_else(|| (name.to_string(), "missing".to_string()))
    };
    match get("format")? {
        Value::String(s) if s == FORMAT => {}
        v => {
            return Err((
                "format".to_string(),
                format!("expected \"{FORMAT}\", found {}", describe(v)),
            ));
        }
    }
    match get("version")?.as_i64() {
        Some(VERSION) => {}
        _ => {
            return Err((
                "version".to_string(),
                format!(
                    "{} is not supported (expected {VERSION})",
                    describe(get("version")?)
                ),
            ));
        }
    }
    let kind = match get("kind")? {
        Value::String(s) => s
            .parse::<WorldKind>()
            .map_err(|e| ("kind".to_string(), e.to_string()))?,
        v => {
            return Err((
                "kind".to_string(),
                format!("expected \"open\" or \"urban\", found {}", describe(v)),
            ));
        }
    };
    let seed_v = get("seed")?;
    let seed = seed_v.as_u64().ok_or_else(|| {
        (
            "seed".to_string(),
            format!(
                "expected an integer in 0..18446744073709551615, found {}",
                describe(seed_v)
            ),
        )
    })?;
    let half_extent_m = positive(get("half_extent_m")?, "half_extent_m")?;
    let list = match get("buildings")? {
        Value::Array(a) => a,
        v => {
            return Err((
                "buildings".to_string(),
                format!("expected an array, found {}", describe(v)),
            ));
        }
    };
    let buildings = list
        .iter()
        .enumerate()
        .map(|(i, b)| parse_building(i, b))
        .collect::<FieldResult<Vec<_>>>()?;
    Ok(World {
        kind,
        seed,
        half_extent_m,
        buildings,
    })
}

fn number(v: &Value, field: &str) -> FieldResult<f64> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        _ => Err((
            field.to_string(),
            format!("expected a number, found {}", describe(v)),
        )),
    }
}

fn positive(v: &Value, field: &str) -> FieldResult<f64> {
    let x = number(v, field)?;
    if x > 0.0 {
        Ok(x)
    } else {
        Err((field.to_string(), format!("{x} m is not > 0")))
    }
}

/// `[min, max]` with min <= max.
fn extent(v: Option<&Value>, field: &str) -> FieldResult<(f64, f64)> {
    match v {
        Some(Value::Array(a)) if a.len() == 2 => {
            let lo = number(&a[0], &format!("{field}[0]"))?;
            let hi = number(&a[1], &format!("{field}[1]"))?;
            if lo > hi {
                return Err((
                    field.to_string(),
                    format!("[{lo}, {hi}] is not [min, max] (min > max)"),
                ));
            }
            Ok((lo, hi))
        }
        Some(v) => Err((
            field.to_string(),
            format!("expected [min, max] in metres, found {}", describe(v)),
        )),
        None => Err((field.to_string(), "missing".to_string())),
    }
}

fn parse_building(i: usize, v: &Value) -> FieldResult<Building> {
    let name = |f: &str| format!("buildings[{i}].{f}");
    let o = v.as_object().ok_or_else(|| {
        (
            format!("buildings[{i}]"),
            format!("expected an object, found {}", describe(v)),
        )
    })?;
    let (n0, n1) = extent(o.get("north_m"), &name("north_m"))?;
    let (e0, e1) = extent(o.get("east_m"), &name("east_m"))?;
    let height = match o.get("height_m") {
        Some(v) => positive(v, &name("height_m"))?,
        None => return Err((name("height_m"), "missing".to_string())),
    };
    let base = match o.get("base_m") {
        None => 0.0,
        Some(v) => {
            let b = number(v, &name("base_m"))?;
            if !(0.0..height).contains(&b) {
                return Err((
                    name("base_m"),
                    format!("{b} m is not in [0, height_m = {height} m)"),
                ));
            }
            b
        }
    };
    Ok(Building {
        min_ned_m: Vector3::new(n0, e0, -height),
        max_ned_m: Vector3::new(n1, e1, if base == 0.0 { 0.0 } else { -base }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn generated_worlds_read_back_identical() {
        for kind in [WorldKind::Open, WorldKind::Urban] {
            for seed in [0, 7, u64::MAX] {
                let w = World::generate(kind, seed);
                let text = WorldFile::to_json(&w);
                let back = WorldFile::parse(text.as_bytes(), "w.json").unwrap();
                assert_eq!(back, w);
                assert!(WorldFile::is_generated(&back));
                assert_eq!(WorldFile::to_json(&back), text);
            }
        }
        let w = World::generate(WorldKind::Urban, 3);
        let text = WorldFile::to_json(&w);
        assert_eq!(
            text.lines().count(),
            9 + w.buildings.len(),
            "one building a line"
        );
    }

    #[test]
    fn edited_worlds_are_not_generated_and_bases_round_trip() {
        let mut w = World::generate(WorldKind::Urban, 3);
        w.buildings.push(Building {
            min_ned_m: Vector3::new(1.0, 2.0, -10.0),
            max_ned_m: Vector3::new(3.0, 4.0, -4.0),
        });
        let back = WorldFile::parse(WorldFile::to_json(&w).as_bytes(), "w.json").unwrap();
        assert_eq!(back, w);
        assert!(!WorldFile::is_generated(&back));
    }

    #[test]
    fn plan_and_world_sit_side_by_side() {
        assert_eq!(
            world_path(Path::new("out/x.plan")),
            PathBuf::from("out/x.world.json")
        );
        assert_eq!(world_path(Path::new("m")), PathBuf::from("m.world.json"));
    }

    fn field_of(text: &str) -> String {
        match WorldFile::parse(text.as_bytes(), "w.json") {
            Err(WorldFileError::Field { file, field, .. }) => {
                assert_eq!(file, "w.json");
                field
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn errors_name_the_file_and_field() {
        let good = WorldFile::to_json(&World::generate(WorldKind::Urban, 1));
        let first = good.find("\"height_m\": ").unwrap();
        let mut bad = good.clone();
        bad.replace_range(first..first + 12, "\"height_m\": -");
        assert_eq!(field_of(&bad), "buildings[0].height_m");
        let bad = good.replacen("\"north_m\": [", "\"north_m\": [\"x\", ", 1);
        let e = WorldFile::parse(bad.as_bytes(), "w.json").unwrap_err();
        assert!(
            e.to_string().starts_with("w.json: buildings[0].north_m"),
            "{e}"
        );
        assert_eq!(field_of(&good.replace("\"urban\"", "\"city\"")), "kind");
        assert_eq!(
            field_of(&good.replace("\"seed\": 1", "\"seed\": -1")),
            "seed"
        );
        assert_eq!(
            field_of(&good.replace("\"version\": 1", "\"version\": 2")),
            "version"
        );
        assert_eq!(
            field_of(&good.replace("\"format\": \"mission-world\",", "")),
            "format"
        );
        let e = WorldFile::parse(&good.as_bytes()[..good.len() / 3], "w.json").unwrap_err();
        assert!(e.to_string().starts_with("w.json: line "), "{e}");
        let e = WorldFile::read(Path::new("/nonexistent/w.world.json")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/w.world.json: cannot read"),
            "{e}"
        );
    }

    proptest! {
        #[test]
        fn random_and_cut_bytes_do_not_panic(
            bytes in proptest::collection::vec(any::<u8>(), 0..256),
            cut in 0usize..4000,
        ) {
            let _ = WorldFile::parse(&bytes, "w.json");
            let good = WorldFile::to_json(&World::generate(WorldKind::Urban, 2));
            let _ = WorldFile::parse(&good.as_bytes()[..cut.min(good.len())], "w.json");
        }

        #[test]
        fn random_worlds_round_trip(
            seed in any::<u64>(),
            boxes in proptest::collection::vec(
                (-500.0f64..500.0, 0.0f64..50.0, -500.0f64..500.0, 0.0f64..50.0, 0.1f64..80.0, 0.0f64..0.9),
                0..30),
        ) {
            let buildings = boxes.into_iter().map(|(n, dn, e, de, h, base)| Building {
                min_ned_m: Vector3::new(n, e, -h),
                max_ned_m: Vector3::new(n + dn, e + de, if base == 0.0 { 0.0 } else { -base * h }),
            }).collect();
            let w = World { kind: WorldKind::Urban, seed, half_extent_m: 600.0, buildings };
            let back = WorldFile::parse(WorldFile::to_json(&w).as_bytes(), "w.json")
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(back, w);
        }
    }
}
