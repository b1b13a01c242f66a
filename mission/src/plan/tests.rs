use super::*;
use crate::gate::{DEFAULT_GATE_HEIGHT_M, DEFAULT_GATE_WIDTH_M, Gate};
use crate::geo::PX4_SITL_HOME;
use crate::world::{World, WorldKind};
use nalgebra::Vector3;
use proptest::prelude::*;

/// A plan as QGroundControl 4.x saves it after drawing: take-off, a waypoint with the default
/// (null) yaw and 0 acceptance radius, a waypoint with yaw and radius in the AMSL frame, a
/// survey, a land, a return to launch.
const QGC_PLAN: &str = r#"{
    "fileType": "Plan",
    "geoFence": {
        "circles": [
        ],
        "polygons": [
        ],
        "version": 2
    },
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 12,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 10,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 22,
                "doJumpId": 1,
                "frame": 3,
                "params": [0, 0, 0, null, 47.397742, 8.545594, 10],
                "type": "SimpleItem"
            },
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 10,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 16,
                "doJumpId": 2,
                "frame": 3,
                "params": [0, 0, 0, null, 47.397922, 8.545594, 10],
                "type": "SimpleItem"
            },
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 500,
                "AltitudeMode": 2,
                "autoContinue": true,
                "command": 16,
                "doJumpId": 3,
                "frame": 0,
                "params": [0, 2, 1.25, 90, 47.397922, 8.545860, 500],
                "type": "SimpleItem"
            },
            {
                "TransectStyleComplexItem": {
                    "CameraCalc": { "AdjustedFootprintFrontal": 25, "DistanceToSurface": 50,
                                    "version": 1 },
                    "Items": [],
                    "version": 1
                },
                "angle": 0,
                "complexItemType": "survey",
                "polygon": [[47.3981, 8.5452], [47.3981, 8.5462], [47.3976, 8.5462]],
                "type": "ComplexItem",
                "version": 5
            },
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": 0,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 21,
                "doJumpId": 5,
                "frame": 3,
                "params": [0, 0, 0, null, 47.397742, 8.545594, 0],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 20,
                "doJumpId": 6,
                "frame": 2,
                "params": [0, 0, 0, 0, 0, 0, 0],
                "type": "SimpleItem"
            }
        ],
        "plannedHomePosition": [47.397742, 8.545594, 488],
        "vehicleType": 2,
        "version": 2
    },
    "rallyPoints": {
        "points": [
        ],
        "version": 2
    },
    "version": 1
}
"#;

fn parse(text: &str) -> Result<Plan, PlanError> {
    Plan::parse(text.as_bytes(), "a.plan")
}

/// QGC_PLAN with `from` replaced by `to` (exactly once).
fn edit(from: &str, to: &str) -> String {
    assert_eq!(QGC_PLAN.matches(from).count(), 1, "{from}");
    QGC_PLAN.replace(from, to)
}

fn item_error(text: &str) -> (usize, String, String) {
    match parse(text) {
        Err(PlanError::Item {
            file,
            index,
            field,
            problem,
        }) => {
            assert_eq!(file, "a.plan");
            (index, field, problem)
        }
        other => panic!("expected an item error, got {other:?}"),
    }
}

#[test]
fn a_plan_drawn_in_qgroundcontrol_loads() {
    let plan = parse(QGC_PLAN).unwrap();
    assert_eq!(plan.ground_station, "QGroundControl");
    assert_eq!(plan.firmware_type, 12);
    assert_eq!(plan.items.len(), 6);
    assert_eq!(
        plan.complex_items().collect::<Vec<_>>(),
        vec![(3, "survey")]
    );
    let m = plan.mission("a.plan").unwrap();
    // Two waypoints, two gates; take-off, land, RTL and the survey are not gates.
    assert_eq!(m.gates.len(), 2);
    let (g0, g1) = (m.gates[0], m.gates[1]);
    // 0.00018 deg of latitude north of home: 20.0 m (R * pi / 180 * 0.00018).
    assert!((g0.center_ned_m - Vector3::new(20.015, 0.0, -10.0)).norm() < 0.01);
    // Defaults: no radius, no yaw -> default size, heading of the leg from the take-off point.
    assert_eq!(g0.width_m, DEFAULT_GATE_WIDTH_M);
    assert_eq!(g0.height_m, DEFAULT_GATE_HEIGHT_M);
    assert!(g0.yaw_rad.abs() < 1e-6, "{}", g0.yaw_rad);
    // AMSL frame: 500 m AMSL over a home at 488 m is 12 m up; yaw 90 deg, 4 m x 2.5 m.
    assert!((g1.center_ned_m.z + 12.0).abs() < 1e-9);
    assert!(g1.center_ned_m.y > 19.0 && g1.center_ned_m.y < 21.0);
    assert!((g1.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert_eq!((g1.width_m, g1.height_m), (4.0, 2.5));
}

#[test]
fn reading_and_writing_keeps_everything_of_a_qgroundcontrol_plan() {
    let plan = parse(QGC_PLAN).unwrap();
    let text = plan.to_json();
    let again = parse(&text).unwrap();
    assert_eq!(again.to_json(), text);
    // The survey comes back unchanged, and so do the editor fields.
    let before: Value = serde_json::from_str(QGC_PLAN).unwrap();
    let after: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(before["mission"]["items"][3], after["mission"]["items"][3]);
    assert_eq!(before["mission"]["items"][2], after["mission"]["items"][2]);
    assert_eq!(before["mission"]["items"][0], after["mission"]["items"][0]);
    assert_eq!(before["geoFence"], after["geoFence"]);
}

#[test]
fn written_plans_have_qgroundcontrols_layout() {
    let w = World::generate(WorldKind::Open, 4);
    let m = w.default_mission().unwrap();
    let text = Plan::from_mission(&m).to_json();
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["fileType"], "Plan");
    assert_eq!(v["version"], 1);
    assert_eq!(v["mission"]["version"], 2);
    assert_eq!(v["mission"]["firmwareType"], 12);
    assert_eq!(v["mission"]["vehicleType"], 2);
    assert_eq!(v["geoFence"]["version"], 2);
    assert_eq!(v["rallyPoints"]["version"], 2);
    let items = v["mission"]["items"].as_array().unwrap();
    assert_eq!(items.len(), m.gates.len());
    let it = &items[0];
    assert_eq!(it["type"], "SimpleItem");
    assert_eq!(it["command"], 16);
    assert_eq!(it["frame"], 3);
    assert_eq!(it["doJumpId"], 1);
    assert_eq!(it["autoContinue"], true);
    assert_eq!(it["AltitudeMode"], 1);
    assert!(it["AMSLAltAboveTerrain"].is_null());
    assert_eq!(it["Altitude"], it["params"][6]);
    assert_eq!(it["params"].as_array().unwrap().len(), 7);
    assert_eq!(
        it["params"][1].as_f64().unwrap(),
        m.gates[0].width_m / 2.0,
        "param2 is half the width"
    );
    // Keys in QGroundControl's (sorted) order, four-space indent.
    let keys = [
        "\"fileType\"",
        "\"geoFence\"",
        "\"groundStation\"",
        "\"mission\"",
        "\"rallyPoints\"",
        "\"version\": 1",
    ];
    let pos: Vec<usize> = keys.iter().map(|k| text.find(k).unwrap()).collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "{pos:?}");
    assert!(text.starts_with("{\n    \"fileType\": \"Plan\",\n"));
    assert!(text.ends_with("}\n"));
}

#[test]
fn same_mission_same_bytes() {
    for kind in [WorldKind::Open, WorldKind::Urban] {
        let a = Plan::from_mission(&World::generate(kind, 7).default_mission().unwrap());
        let b = Plan::from_mission(&World::generate(kind, 7).default_mission().unwrap());
        assert_eq!(a.to_json(), b.to_json());
    }
}

fn assert_same_mission(a: &Mission, b: &Mission) {
    assert_eq!(a.home, b.home);
    assert_eq!(a.gates.len(), b.gates.len());
    for (i, (g, h)) in a.gates.iter().zip(&b.gates).enumerate() {
        // The geodetic round trip is good to well under a millimetre (geo.rs tests).
        assert!(
            (g.center_ned_m - h.center_ned_m).norm() < 1e-6,
            "gate {i}: {:?} vs {:?}",
            g.center_ned_m,
            h.center_ned_m
        );
        let dyaw = crate::angle::wrap_pi(g.yaw_rad - h.yaw_rad);
        assert!(
            dyaw.abs() < 1e-12,
            "gate {i}: yaw {} vs {}",
            g.yaw_rad,
            h.yaw_rad
        );
        assert!((g.width_m - h.width_m).abs() < 1e-12);
        assert!((g.height_m - h.height_m).abs() < 1e-12);
    }
}

#[test]
fn generated_missions_round_trip_in_both_worlds() {
    for kind in [WorldKind::Open, WorldKind::Urban] {
        for seed in [0, 1, 99] {
            let m = World::generate(kind, seed).default_mission().unwrap();
            let text = Plan::from_mission(&m).to_json();
            let plan = parse(&text).unwrap();
            assert_same_mission(&m, &plan.mission("a.plan").unwrap());
            assert_eq!(plan.to_json(), text);
        }
    }
}

fn gate_strategy() -> impl Strategy<Value = Gate> {
    (
        -2000.0f64..2000.0,
        -2000.0f64..2000.0,
        0.5f64..300.0,
        -3.2f64..3.2,
        0.2f64..20.0,
        0.2f64..20.0,
    )
        .prop_map(|(n, e, up, yaw, w, h)| Gate {
            center_ned_m: Vector3::new(n, e, -up),
            yaw_rad: crate::angle::wrap_pi(yaw),
            pitch_rad: 0.0,
            width_m: w,
            height_m: h,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// Written then read: the same mission (to the geodetic round trip), and the same bytes
    /// when written again.
    #[test]
    fn missions_round_trip_through_plan_files(
        lat in -80.0f64..80.0, lon in -179.0f64..179.0, alt in -400.0f64..4000.0,
        gates in proptest::collection::vec(gate_strategy(), 0..20),
    ) {
        let m = Mission::new(Geo::new(lat, lon, alt), gates);
        let text = Plan::from_mission(&m).to_json();
        let plan = parse(&text).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let back = plan.mission("a.plan").map_err(|e| TestCaseError::fail(e.to_string()))?;
        assert_same_mission(&m, &back);
        prop_assert_eq!(plan.to_json(), text);
    }

    /// Random bytes never panic the parser.
    #[test]
    fn random_bytes_do_not_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = Plan::parse(&bytes, "x.plan");
    }

    /// Nor do valid plans with bytes changed, inserted or cut.
    #[test]
    fn mutated_plans_do_not_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0u8..3), 1..8),
    ) {
        let mut b = QGC_PLAN.as_bytes().to_vec();
        for (at, byte, op) in edits {
            let i = at.index(b.len().max(1));
            match op {
                0 if i < b.len() => b[i] = byte,
                1 => b.insert(i.min(b.len()), byte),
                _ => b.truncate(i),
            }
        }
        if let Err(e) = Plan::parse(&b, "x.plan") {
            prop_assert!(e.to_string().starts_with("x.plan: "), "{}", e);
        }
    }

    /// Every JSON number or value in place of a parameter is handled without a panic, and a
    /// non-number is named.
    #[test]
    fn any_parameter_value_is_handled(k in 0usize..7, v in prop_oneof![
        any::<f64>().prop_map(|x| serde_json::json!(x)),
        any::<i64>().prop_map(|x| serde_json::json!(x)),
        "[a-z]{0,5}".prop_map(|s| serde_json::json!(s)),
        Just(serde_json::json!(true)),
        Just(serde_json::json!([1, 2])),
    ]) {
        let mut root: Value = serde_json::from_str(QGC_PLAN).unwrap();
        root["mission"]["items"][1]["params"][k] = v.clone();
        let text = serde_json::to_string(&root).unwrap();
        match parse(&text) {
            Ok(_) => prop_assert!(v.is_number() || v.is_null()),
            Err(PlanError::Item { index, field, .. }) => {
                prop_assert_eq!(index, 1);
                prop_assert!(field.starts_with(&format!("params[{k}]")), "{}", field);
            }
            Err(e) => prop_assert!(false, "{}", e),
        }
    }
}

#[test]
fn truncated_json_gives_line_and_column() {
    let cut = &QGC_PLAN[..QGC_PLAN.len() / 2];
    let e = parse(cut).unwrap_err();
    let PlanError::Syntax { line, column, .. } = &e else {
        panic!("expected a syntax error, got {e:?}");
    };
    assert!(*line > 10, "{e}");
    assert!(*column >= 1, "{e}");
    let msg = e.to_string();
    assert!(msg.starts_with("a.plan: line "), "{msg}");
    assert!(msg.contains("truncated"), "{msg}");
    let e = parse("{\n  \"fileType\": \"Plan\",\n  oops\n}").unwrap_err();
    assert!(
        e.to_string()
            .starts_with("a.plan: line 3, column 3: invalid JSON: "),
        "{e}"
    );
}

#[test]
fn unknown_command_names_item_and_field() {
    let text = edit("\"command\": 21,", "\"command\": 31000,");
    let (i, f, p) = item_error(&text);
    assert_eq!((i, f.as_str()), (4, "command"));
    assert!(p.contains("31000"), "{p}");
}

#[test]
fn non_numeric_param_names_item_and_field() {
    let text = edit("[0, 2, 1.25, 90,", "[0, 2, \"wide\", 90,");
    let (i, f, p) = item_error(&text);
    assert_eq!((i, f.as_str()), (2, "params[2]"));
    assert_eq!(p, "expected a number or null, found string \"wide\"");
}

#[test]
fn altitude_below_ground_names_item_and_field() {
    // Relative frame: a negative altitude.
    let text = edit(
        "[0, 0, 0, null, 47.397922, 8.545594, 10]",
        "[0, 0, 0, null, 47.397922, 8.545594, -5]",
    );
    let e = parse(&text).unwrap_err();
    assert_eq!(
        e.to_string(),
        "a.plan: item 1: params[6] (altitude): altitude -5 m is below ground (home)"
    );
    // AMSL frame: below the home's altitude.
    let text = edit("8.545860, 500]", "8.545860, 480]");
    let (i, f, p) = item_error(&text);
    assert_eq!((i, f.as_str()), (2, "params[6] (altitude)"));
    assert!(p.contains("-8"), "{p}");
    // A take-off below ground too.
    let text = edit(
        "[0, 0, 0, null, 47.397742, 8.545594, 10]",
        "[0, 0, 0, null, 47.397742, 8.545594, -1]",
    );
    assert_eq!(item_error(&text).0, 0);
}

#[test]
fn out_of_range_fields_are_named() {
    let (i, f, _) = item_error(&edit("47.397922, 8.545860, 500]", "97.4, 8.545860, 500]"));
    assert_eq!((i, f.as_str()), (2, "params[4] (latitude)"));
    let (i, f, _) = item_error(&edit("[0, 2, 1.25, 90,", "[0, -2, 1.25, 90,"));
    assert_eq!((i, f.as_str()), (2, "params[1]"));
    let (i, f, p) = item_error(&edit("\"frame\": 0,", "\"frame\": 10,"));
    assert_eq!((i, f.as_str()), (2, "frame"));
    assert!(p.contains("MAV_FRAME 10"), "{p}");
    let (i, f, _) = item_error(&edit("\"frame\": 0,", "\"frame\": 1000,"));
    assert_eq!((i, f.as_str()), (2, "frame"));
    let (i, f, p) = item_error(&edit("[0, 0, 0, 0, 0, 0, 0]", "[0, 0, 0, 0, 0, 0]"));
    assert_eq!((i, f.as_str()), (5, "params"));
    assert_eq!(p, "expected 7 entries, found 6");
    let (i, f, _) = item_error(&edit("\"type\": \"ComplexItem\"", "\"type\": \"Fancy\""));
    assert_eq!((i, f.as_str()), (3, "type"));
    let (i, f, _) = item_error(&edit("\"command\": 20,", "\"command\": \"rtl\","));
    assert_eq!((i, f.as_str()), (5, "command"));
    let (i, f, _) = item_error(&edit("\"command\": 20,", "\"command\": 16.5,"));
    assert_eq!((i, f.as_str()), (5, "command"));
}

#[test]
fn top_level_problems_are_named() {
    let field_of = |text: &str| match parse(text) {
        Err(PlanError::Field { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    assert_eq!(field_of("[1, 2]"), "(file)");
    assert_eq!(
        field_of(&edit("\"fileType\": \"Plan\"", "\"fileType\": \"Mission\"")),
        "fileType"
    );
    assert_eq!(
        field_of(&edit("\"version\": 1\n}", "\"version\": 3\n}")),
        "version"
    );
    assert_eq!(
        field_of(&edit(
            "\"version\": 2\n    },\n    \"rallyPoints\"",
            "\"version\": 1\n    },\n    \"rallyPoints\""
        )),
        "mission.version"
    );
    assert_eq!(
        field_of(&edit("[47.397742, 8.545594, 488]", "[47.397742, 8.545594]")),
        "mission.plannedHomePosition"
    );
    assert_eq!(
        field_of(&edit(
            "[47.397742, 8.545594, 488]",
            "[47.397742, 8.545594, \"high\"]"
        )),
        "mission.plannedHomePosition[2] (altitude)"
    );
    assert_eq!(
        field_of(&edit("[47.397742, 8.545594, 488]", "[47.397742, 190, 488]")),
        "mission.plannedHomePosition[1] (longitude)"
    );
    assert_eq!(
        field_of(&edit("\"cruiseSpeed\": 15", "\"cruiseSpeed\": -1")),
        "mission.cruiseSpeed"
    );
    assert_eq!(
        field_of(&edit("\"rallyPoints\": {", "\"rallyPoints\": 3, \"x\": {")),
        "rallyPoints"
    );
    let e = parse("{\"fileType\": \"Plan\", \"version\": 1}").unwrap_err();
    assert_eq!(e.to_string(), "a.plan: mission: missing");
}

#[test]
fn empty_mission_is_a_plan_without_gates() {
    let m = Mission::new(PX4_SITL_HOME, vec![]);
    let plan = parse(&Plan::from_mission(&m).to_json()).unwrap();
    assert!(plan.mission("a.plan").unwrap().gates.is_empty());
}

#[test]
fn read_and_write_name_the_file() {
    let dir = std::env::temp_dir().join(format!("mission-plan-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("m.plan");
    let m = World::generate(WorldKind::Urban, 3)
        .default_mission()
        .unwrap();
    Plan::from_mission(&m).write(&p).unwrap();
    let (_, back) = read_mission(&p).unwrap();
    assert_same_mission(&m, &back);
    let missing = dir.join("nope.plan");
    let e = Plan::read(&missing).unwrap_err();
    assert!(
        e.to_string()
            .starts_with(&format!("{}: cannot read", missing.display())),
        "{e}"
    );
    let e = Plan::from_mission(&m)
        .write(&dir.join("no/such/dir/m.plan"))
        .unwrap_err();
    assert!(e.to_string().contains("cannot write"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 16: a `.plan` of 2001 items loaded, though no vehicle takes more than
/// [`crate::protocol::MAX_ITEMS`] over MAVLink (PX4's dataman limit; ours is 2000).
#[test]
fn a_plan_of_2001_items_is_refused() {
    let base = parse(QGC_PLAN).unwrap();
    let with = |n: usize| {
        let mut p = base.clone();
        let wp = p.items[1].clone();
        while p.items.len() < n {
            p.items.insert(1, wp.clone());
        }
        p.items.truncate(n);
        p.to_json()
    };
    let max = usize::from(crate::protocol::MAX_ITEMS);
    match parse(&with(max + 1)) {
        Err(PlanError::Field { field, problem, .. }) => {
            assert_eq!(field, "mission.items");
            assert!(problem.contains("2001 items"), "{problem}");
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    // At the limit the count is not what is refused.
    if let Err(PlanError::Field { field, .. }) = parse(&with(max)) {
        assert_ne!(field, "mission.items");
    }
}

/// Issue 16: no upper limit on a gate's or a take-off's altitude (3.4e38 m loaded). Now
/// above [`crate::items::MAX_HEIGHT_ABOVE_HOME_M`] (10 km, PX4's highest GF_MAX_VER_DIST)
/// is refused, in both frames.
#[test]
fn a_gate_or_takeoff_beyond_10_km_above_home_is_refused() {
    let text = edit(
        "[0, 0, 0, null, 47.397922, 8.545594, 10]",
        "[0, 0, 0, null, 47.397922, 8.545594, 3.4e38]",
    );
    let (i, f, p) = item_error(&text);
    assert_eq!((i, f.as_str()), (1, "params[6] (altitude)"));
    assert!(p.contains("higher than 10000 m"), "{p}");
    // AMSL frame: home is 488 m AMSL; 10,489 m AMSL is 10,001 m above it.
    let (i, _, p) = item_error(&edit("8.545860, 500]", "8.545860, 10489]"));
    assert_eq!(i, 2);
    assert!(p.contains("higher than"), "{p}");
    let text = edit(
        "[0, 0, 0, null, 47.397742, 8.545594, 10]",
        "[0, 0, 0, null, 47.397742, 8.545594, 10001]",
    );
    assert_eq!(item_error(&text).0, 0);
    // At the limit is accepted.
    let text = edit(
        "[0, 0, 0, null, 47.397922, 8.545594, 10]",
        "[0, 0, 0, null, 47.397922, 8.545594, 10000]",
    );
    assert!(parse(&text).is_ok());
}
