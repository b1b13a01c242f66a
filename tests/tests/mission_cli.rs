//! The `mission` binary as a user runs it: generate (same seed, same bytes), validate, show
//! (table and PNG, with a flown track), and bad plan files that must fail with one message
//! naming the file, the item and the field, never a panic.

use anyhow::Result;
use integration_tests::{bin, figure, run_with_timeout, scratch_dir};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

fn mission(args: &[&str]) -> Result<Output> {
    let mut c = Command::new(bin("mission"));
    c.args(args);
    run_with_timeout(c, Duration::from_secs(60))
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn ok(args: &[&str]) -> Result<String> {
    let o = mission(args)?;
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "mission {args:?} failed\n{out}\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    Ok(out)
}

/// Runs `mission validate FILE` on a bad file: non-zero, one line on stderr, no panic.
fn refused(file: &Path) -> Result<String> {
    let o = mission(&["validate", file.to_str().unwrap()])?;
    let err = text(&o.stderr);
    assert!(
        !o.status.success(),
        "accepted {}\n{}",
        file.display(),
        text(&o.stdout)
    );
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one message: {err}");
    assert!(
        err.contains(&file.display().to_string()),
        "names the file: {err}"
    );
    Ok(err)
}

fn generate(dir: &Path, name: &str, world: &str, n: &str, seed: &str) -> Result<PathBuf> {
    let p = dir.join(name);
    ok(&[
        "generate",
        "--world",
        world,
        "--checkpoints",
        n,
        "--seed",
        seed,
        "--out",
        p.to_str().unwrap(),
    ])?;
    Ok(p)
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() -> Result<()> {
    let dir = scratch_dir("mission_cli_same_bytes");
    for world in ["open", "urban"] {
        let a = generate(&dir, &format!("{world}-a.plan"), world, "11", "5")?;
        let b = generate(&dir, &format!("{world}-b.plan"), world, "11", "5")?;
        let c = generate(&dir, &format!("{world}-c.plan"), world, "11", "6")?;
        assert_eq!(
            std::fs::read(&a)?,
            std::fs::read(&b)?,
            "{world}: plan bytes"
        );
        assert_ne!(
            std::fs::read(&a)?,
            std::fs::read(&c)?,
            "{world}: other seed"
        );
        let wa = dir.join(format!("{world}-a.world.json"));
        let wb = dir.join(format!("{world}-b.world.json"));
        assert_eq!(
            std::fs::read(&wa)?,
            std::fs::read(&wb)?,
            "{world}: world bytes"
        );
    }
    Ok(())
}

#[test]
fn generate_validate_show_round_trip() -> Result<()> {
    let dir = scratch_dir("mission_cli_round_trip");
    let plan = generate(&dir, "m.plan", "urban", "11", "3")?;
    // The plan is QGroundControl's format.
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&plan)?)?;
    assert_eq!(v["fileType"], "Plan");
    assert_eq!(v["mission"]["firmwareType"], 12);
    let items = v["mission"]["items"].as_array().unwrap();
    assert_eq!(items.len(), 11);
    assert!(
        items
            .iter()
            .all(|it| it["command"] == 16 && it["type"] == "SimpleItem")
    );
    let world: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("m.world.json"))?)?;
    assert_eq!(world["kind"], "urban");
    assert_eq!(world["seed"], 3);
    assert!(world["buildings"].as_array().unwrap().len() > 40);

    let out = ok(&["validate", plan.to_str().unwrap()])?;
    assert_eq!(figure(&out, "checkpoints"), Some(11.0), "{out}");

    let out = ok(&["show", plan.to_str().unwrap()])?;
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| {
            l.split_whitespace()
                .next()
                .is_some_and(|w| w.parse::<usize>().is_ok())
        })
        .collect();
    assert_eq!(rows.len(), 11, "{out}");
    // Each row: gate, item, lat, lon, alt, north, east, down, yaw, width, height; the table
    // agrees with the file (latitude, altitude = -down, width = 2 * param2).
    for (i, row) in rows.iter().enumerate() {
        let f: Vec<f64> = row.split_whitespace().map(|w| w.parse().unwrap()).collect();
        assert_eq!(f.len(), 11, "{row}");
        let p = &items[i]["params"];
        assert!((f[2] - p[4].as_f64().unwrap()).abs() < 1e-6, "{row}");
        assert!((f[4] - p[6].as_f64().unwrap()).abs() < 0.01, "{row}");
        assert!((f[4] + f[7]).abs() < 0.011, "{row}");
        assert!((f[9] - 2.0 * p[1].as_f64().unwrap()).abs() < 0.01, "{row}");
    }
    assert!(out.contains("world: urban seed 3"), "{out}");
    Ok(())
}

#[test]
fn show_png_draws_gates_world_and_track() -> Result<()> {
    let dir = scratch_dir("mission_cli_png");
    let plan = generate(&dir, "m.plan", "urban", "11", "1")?;
    // A track as examples/fly_mission.py writes it.
    let track = dir.join("track.csv");
    let mut csv = String::from("t_s,x_m,y_m,z_m\n");
    for k in 0..200 {
        let t = k as f64 * 0.1;
        csv.push_str(&format!("{t},{},{},{}\n", t * 2.0, t, -2.0 - t * 0.3));
    }
    std::fs::write(&track, csv)?;
    let png = dir.join("m.png");
    let out = ok(&[
        "show",
        plan.to_str().unwrap(),
        "--track",
        track.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
    ])?;
    assert!(out.contains("wrote"), "{out}");
    let bytes = std::fs::read(&png)?;
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() > 10_000);
    // A bad track names its file, line and column.
    std::fs::write(&track, "t_s,x_m,y_m,z_m\n0,1,2,3\n0.1,1,x,3\n")?;
    let o = mission(&[
        "show",
        plan.to_str().unwrap(),
        "--track",
        track.to_str().unwrap(),
    ])?;
    let err = text(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("track.csv: line 3: column y_m"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    Ok(())
}

/// A plan as QGroundControl saves it (take-off, waypoints, return to launch), edited to be bad.
const QGC_PLAN: &str = r#"{
    "fileType": "Plan",
    "geoFence": { "circles": [], "polygons": [], "version": 2 },
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 12,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            { "AMSLAltAboveTerrain": null, "Altitude": 10, "AltitudeMode": 1, "autoContinue": true,
              "command": 22, "doJumpId": 1, "frame": 3,
              "params": [0, 0, 0, null, 47.397742, 8.545594, 10], "type": "SimpleItem" },
            { "AMSLAltAboveTerrain": null, "Altitude": 10, "AltitudeMode": 1, "autoContinue": true,
              "command": 16, "doJumpId": 2, "frame": 3,
              "params": [0, 0, 0, null, 47.397922, 8.545594, 10], "type": "SimpleItem" },
            { "AMSLAltAboveTerrain": null, "Altitude": 12, "AltitudeMode": 1, "autoContinue": true,
              "command": 16, "doJumpId": 3, "frame": 3,
              "params": [0, 2, 1.5, 90, 47.397922, 8.545860, 12], "type": "SimpleItem" },
            { "autoContinue": true, "command": 20, "doJumpId": 4, "frame": 2,
              "params": [0, 0, 0, 0, 0, 0, 0], "type": "SimpleItem" }
        ],
        "plannedHomePosition": [47.397742, 8.545594, 488],
        "vehicleType": 2,
        "version": 2
    },
    "rallyPoints": { "points": [], "version": 2 },
    "version": 1
}
"#;

#[test]
fn a_qgroundcontrol_plan_validates() -> Result<()> {
    let dir = scratch_dir("mission_cli_qgc");
    let p = dir.join("qgc.plan");
    std::fs::write(&p, QGC_PLAN)?;
    let out = ok(&["validate", p.to_str().unwrap()])?;
    assert_eq!(figure(&out, "checkpoints"), Some(2.0), "{out}");
    let out = ok(&["show", p.to_str().unwrap()])?;
    assert!(out.contains("world: none"), "{out}");
    Ok(())
}

#[test]
fn bad_files_name_file_item_and_field() -> Result<()> {
    let dir = scratch_dir("mission_cli_bad");
    let write = |name: &str, body: &str| -> Result<PathBuf> {
        let p = dir.join(name);
        std::fs::write(&p, body)?;
        Ok(p)
    };
    let edit = |from: &str, to: &str| {
        assert_eq!(QGC_PLAN.matches(from).count(), 1, "{from}");
        QGC_PLAN.replace(from, to)
    };

    let err = refused(&write(
        "truncated.plan",
        &QGC_PLAN[..QGC_PLAN.len() * 2 / 3],
    )?)?;
    assert!(err.contains("truncated.plan: line "), "{err}");
    assert!(err.contains(", column "), "{err}");

    let err = refused(&write(
        "command.plan",
        &edit("\"command\": 20,", "\"command\": 4242,"),
    )?)?;
    assert!(
        err.contains("command.plan: item 3: command: MAV_CMD 4242"),
        "{err}"
    );

    let err = refused(&write(
        "param.plan",
        &edit("[0, 2, 1.5, 90,", "[0, 2, \"wide\", 90,"),
    )?)?;
    assert!(
        err.contains("param.plan: item 2: params[2]: expected a number or null, found string"),
        "{err}"
    );

    let err = refused(&write(
        "ground.plan",
        &edit("8.545860, 12]", "8.545860, -5]"),
    )?)?;
    assert!(
        err.contains("ground.plan: item 2: params[6] (altitude): altitude -5 m is below ground"),
        "{err}"
    );

    let err = refused(&write(
        "range.plan",
        &edit("47.397922, 8.545860", "47.397922, 188.5"),
    )?)?;
    assert!(
        err.contains("range.plan: item 2: params[5] (longitude)"),
        "{err}"
    );

    let err = refused(&write("filetype.plan", &edit("\"Plan\"", "\"Survey\""))?)?;
    assert!(
        err.contains("filetype.plan: fileType: expected \"Plan\""),
        "{err}"
    );

    let err = refused(&write("empty.plan", "")?)?;
    assert!(err.contains("empty.plan: line 1"), "{err}");

    let err = refused(&write("binary.plan", "\u{0}\u{1}\u{ff}garbage")?)?;
    assert!(err.contains("binary.plan: line 1"), "{err}");

    let err = refused(&dir.join("missing.plan"))?;
    assert!(err.contains("missing.plan: cannot read"), "{err}");

    // A generated plan whose world file was damaged: the world file is named.
    let plan = generate(&dir, "w.plan", "urban", "11", "2")?;
    let wpath = dir.join("w.world.json");
    let body = std::fs::read_to_string(&wpath)?;
    std::fs::write(
        &wpath,
        body.replacen("\"height_m\": ", "\"height_m\": -", 1),
    )?;
    let o = mission(&["validate", plan.to_str().unwrap()])?;
    let err = text(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("w.world.json: buildings[0].height_m"), "{err}");
    Ok(())
}

#[test]
fn a_gate_inside_a_building_is_refused() -> Result<()> {
    let dir = scratch_dir("mission_cli_blocked");
    let plan = generate(&dir, "b.plan", "urban", "3", "4")?;
    // Put a building around gate 1.
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&plan)?)?;
    let p = &v["mission"]["items"][1]["params"];
    let (lat, lon) = (p[4].as_f64().unwrap(), p[5].as_f64().unwrap());
    let show = ok(&["show", plan.to_str().unwrap()])?;
    let row = show
        .lines()
        .find(|l| l.split_whitespace().take(2).collect::<Vec<_>>() == ["1", "1"])
        .unwrap();
    let f: Vec<f64> = row.split_whitespace().map(|w| w.parse().unwrap()).collect();
    assert!(
        (f[2] - lat).abs() < 1e-6 && (f[3] - lon).abs() < 1e-6,
        "{row}"
    );
    let (n, e) = (f[5], f[6]);
    let wpath = dir.join("b.world.json");
    let body = std::fs::read_to_string(&wpath)?;
    let block = format!(
        "  \"buildings\": [\n    {{\"north_m\": [{}, {}], \"east_m\": [{}, {}], \"height_m\": 40.0}},\n",
        n - 1.0,
        n + 1.0,
        e - 1.0,
        e + 1.0
    );
    std::fs::write(&wpath, body.replacen("  \"buildings\": [\n", &block, 1))?;
    let o = mission(&["validate", plan.to_str().unwrap()])?;
    let err = text(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("b.plan: item 1: "), "{err}");
    assert!(err.contains("touches building 0 of"), "{err}");
    Ok(())
}

#[test]
fn bad_arguments_are_refused() -> Result<()> {
    let dir = scratch_dir("mission_cli_args");
    let out = dir.join("x.plan");
    let o = mission(&[
        "generate",
        "--world",
        "moon",
        "--out",
        out.to_str().unwrap(),
    ])?;
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("moon"));
    let o = mission(&[
        "generate",
        "--checkpoints",
        "0",
        "--out",
        out.to_str().unwrap(),
    ])?;
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("--checkpoints"),
        "{}",
        text(&o.stderr)
    );
    assert!(!out.exists());
    Ok(())
}
