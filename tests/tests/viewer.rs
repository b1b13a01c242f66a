//! The viewer (issue 21) as a user meets it: the real `viewer` binary connected to the real
//! `sitl` (and `autopilot`), its page opened in Debian's headless Chromium with a software GL
//! (SwiftShader), and what the page drew read from the page's own state (`window.__viewer`,
//! dumped into the DOM or posted back to the viewer with `?report=1`) and from a screenshot.
//!
//! Chromium is part of the test set-up (`make test` installs Debian's `chromium` when it is
//! missing); without it these tests fail and say so, they do not skip.

use anyhow::{Context, Result, bail, ensure};
use integration_tests::{
    Proc, bin, figure, free_udp_port, free_udp_port_block_below_ephemeral, repo_root,
    run_with_timeout, scratch_dir, wait_for,
};
use serde_json::Value;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// Debian's Chromium, or a failure that says how to get it.
fn chromium() -> PathBuf {
    for p in ["/usr/bin/chromium", "/usr/bin/chromium-browser"] {
        if Path::new(p).exists() {
            return PathBuf::from(p);
        }
    }
    panic!(
        "chromium is missing: `make test` installs Debian's `chromium` package (as root), or \
         run `apt-get install -y chromium`"
    );
}

/// Headless Chromium with a software GL, a profile of its own in `dir`, the page at `url`.
fn chromium_cmd(dir: &Path, url: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(chromium());
    c.args([
        "--headless=new",
        // Root in a container has no user namespace for the sandbox.
        "--no-sandbox",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-gpu-sandbox",
        "--no-first-run",
        "--window-size=1280,800",
    ])
    .arg(format!(
        "--user-data-dir={}",
        dir.join("chromium-profile").display()
    ))
    .args(extra)
    .arg(url);
    c
}

/// Starts `viewer` with `args` and waits for the address it serves the page on.
fn spawn_viewer(dir: &Path, name: &str, args: &[&str]) -> Result<(Proc, String)> {
    let mut c = Command::new(bin("viewer"));
    c.args(["--http", "127.0.0.1:0"]).args(args);
    let p = Proc::spawn(name, c, dir)?;
    let out = dir.join(format!("{name}.stdout"));
    let mut url = String::new();
    wait_for(
        &format!("{name} to serve its page"),
        Duration::from_secs(30),
        || {
            if let Ok(t) = std::fs::read_to_string(&out)
                && let Some(l) = t.lines().find_map(|l| l.strip_prefix("http: "))
            {
                url = l.trim().trim_end_matches('/').to_string();
                return true;
            }
            false
        },
    )
    .with_context(|| {
        std::fs::read_to_string(dir.join(format!("{name}.stderr"))).unwrap_or_default()
    })?;
    Ok((p, url))
}

/// A plain HTTP/1.1 GET on loopback: status and body.
fn get(url: &str, path: &str) -> Result<(u16, Vec<u8>)> {
    let host = url.strip_prefix("http://").context("http URL")?;
    let mut s = TcpStream::connect(host)?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )?;
    let mut b = Vec::new();
    s.read_to_end(&mut b)?;
    let head_end = b
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .context("HTTP head")?;
    let head = String::from_utf8_lossy(&b[..head_end]).to_string();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .context("status")?;
    Ok((status, b[head_end + 4..].to_vec()))
}

/// The page's `window.__viewer`, as `--dump-dom` wrote it into `<pre id="state">`.
fn state_from_dom(html: &str) -> Result<Value> {
    let start = html
        .find("<pre id=\"state\">")
        .context("no state element in the page")?
        + "<pre id=\"state\">".len();
    let end = start + html[start..].find("</pre>").context("state element end")?;
    let text = html[start..end]
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&");
    serde_json::from_str(&text).with_context(|| format!("page state {text:?}"))
}

/// Luminance standard deviation and distinct colours of a PNG screenshot.
fn picture_spread(png_path: &Path) -> Result<(f64, usize)> {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(png_path)?));
    let mut r = dec.read_info()?;
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf)?;
    let ch = info.color_type.samples();
    ensure!(ch >= 3, "{}: not an RGB picture", png_path.display());
    let px = &buf[..info.buffer_size()];
    let (mut sum, mut sq, mut n) = (0.0f64, 0.0f64, 0.0f64);
    let mut colours = std::collections::HashSet::new();
    for p in px.chunks(ch) {
        let y = 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64;
        sum += y;
        sq += y * y;
        n += 1.0;
        colours.insert((p[0] >> 3, p[1] >> 3, p[2] >> 3));
    }
    let mean = sum / n;
    Ok(((sq / n - mean * mean).max(0.0).sqrt(), colours.len()))
}

#[test]
fn an_eleven_gate_policy_flight_recorded_in_a_tlog_replays_with_its_gates_track_and_a_picture()
-> Result<()> {
    let test = "viewer_replay";
    let dir = scratch_dir(test);
    let gcs = free_udp_port();
    let ap = free_udp_port();
    // The viewer live during the flight: the ground station that asks the vehicle for its
    // 50 Hz streams and downloads the mission, as QGroundControl would; sitl's .tlog of the
    // GCS link then holds both directions.
    let (mut live, _) = spawn_viewer(
        &dir,
        "viewer-live",
        &["--gcs", &format!("udp:127.0.0.1:{gcs}")],
    )?;
    let tlog = dir.join("flight.tlog");
    let mut s = Command::new(bin("sitl"));
    s.args([
        "--udp",
        &gcs.to_string(),
        "--autopilot-port",
        &ap.to_string(),
    ])
    .args([
        "--default-mission",
        "--lockstep",
        "--wait-for-policy",
        "--auto-start",
    ])
    .args([
        "--exit-when-done",
        "--max-speed",
        "5",
        "--duration-s",
        "120",
    ])
    .arg("--tlog")
    .arg(&tlog);
    let mut sitl = Proc::spawn("sitl", s, &dir)?;
    let mut a = Command::new(bin("autopilot"));
    a.arg("--policy")
        .arg(repo_root().join("policies/uav.onnx"))
        .args([
            "--lockstep",
            "--quiet",
            "--connect",
            &format!("udpout:127.0.0.1:{ap}"),
        ]);
    let mut autopilot = Proc::spawn("autopilot", a, &dir)?;
    // A deadline for a hung flight (about 8 s of wall time at 5x), not a speed goal.
    let st = sitl.wait("the end of the flight", Duration::from_secs(600))?;
    let _ = autopilot.interrupt(Duration::from_secs(10));
    ensure!(st.success(), "sitl exited with {st}");
    let report = std::fs::read_to_string(dir.join("sitl.stdout"))?;
    assert_eq!(figure(&report, "gates_passed"), Some(11.0), "{report}");
    assert_eq!(figure(&report, "missions_completed"), Some(1.0), "{report}");
    assert!(
        figure(&report, "gates_passed_by_policy").unwrap_or(0.0) >= 10.0,
        "the policy flew: {report}"
    );
    live.interrupt(Duration::from_secs(10))?;
    let lr = std::fs::read_to_string(dir.join("viewer-live.stdout"))?;
    assert_eq!(figure(&lr, "missions_downloaded"), Some(1.0), "{lr}");
    assert_eq!(figure(&lr, "frames_dropped"), Some(0.0), "{lr}");
    assert_eq!(figure(&lr, "streams_refused"), Some(0.0), "{lr}");

    // The replay, opened at its end: the whole track drawn.
    let (_replay, url) =
        spawn_viewer(&dir, "viewer-replay", &["--replay", tlog.to_str().unwrap()])?;
    let page = format!("{url}/?t=end");
    let out = run_with_timeout(
        chromium_cmd(&dir, &page, &["--virtual-time-budget=8000", "--dump-dom"]),
        Duration::from_secs(180),
    )?;
    let html = String::from_utf8_lossy(&out.stdout);
    let v = state_from_dom(&html)
        .with_context(|| format!("chromium: {}", String::from_utf8_lossy(&out.stderr)))?;
    assert_eq!(v["mode"], "replay", "{v}");
    assert_eq!(v["ready"], true, "{v}");
    assert_eq!(v["errors"].as_array().map(Vec::len), Some(0), "{v}");
    assert_eq!(v["gates"], 11, "{v}");
    assert_eq!(v["vehicles"], 1, "{v}");
    let points = v["trackPoints"].as_u64().unwrap_or(0);
    // About 8 s of wall time at 50 Hz: several hundred samples; the page draws all of them.
    assert!(points >= 150, "{points} track points drawn: {v}");
    let policy = v["policyPoints"].as_u64().unwrap_or(0);
    assert!(
        policy * 2 > points,
        "{policy} of {points} points flown by the policy: {v}"
    );
    assert_eq!(
        v["currentGates"],
        serde_json::json!([10]),
        "at the end, the last gate: {v}"
    );
    let dur = v["replayDuration"].as_f64().unwrap_or(0.0);
    assert!(dur > 1.0 && v["replayTime"].as_f64() == Some(dur), "{v}");

    // On the vehicle's clock the slider spans the simulated flight, not the 5x faster log.
    let (_sim, sim_url) = spawn_viewer(
        &dir,
        "viewer-sim",
        &[
            "--replay",
            tlog.to_str().unwrap(),
            "--replay-clock",
            "vehicle",
        ],
    )?;
    let (_, body) = get(&sim_url, "/api/replay")?;
    let sim: Value = serde_json::from_slice(&body)?;
    let sim_s = sim["runs"][0]["duration_s"].as_f64().unwrap_or(0.0);
    let mission_s = figure(&report, "mission_time_s").unwrap_or(0.0);
    assert!(
        sim_s > 3.0 * dur && (sim_s - mission_s).abs() < 5.0,
        "vehicle clock {sim_s} s, log {dur} s, mission {mission_s} s"
    );

    // A screenshot that is not blank.
    let shot = dir.join("replay.png");
    let out = run_with_timeout(
        chromium_cmd(
            &dir,
            &page,
            &[
                "--virtual-time-budget=8000",
                &format!("--screenshot={}", shot.display()),
            ],
        ),
        Duration::from_secs(180),
    )?;
    ensure!(
        shot.exists(),
        "no screenshot: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (spread, colours) = picture_spread(&shot)?;
    assert!(
        spread > 10.0 && colours > 50,
        "the screenshot looks blank: luminance spread {spread:.1}, {colours} colours"
    );
    Ok(())
}

#[test]
fn sixteen_vehicles_flying_live_show_on_the_page() -> Result<()> {
    let test = "viewer_live16";
    let dir = scratch_dir(test);
    let gcs = free_udp_port();
    let ap = free_udp_port_block_below_ephemeral(17);
    let (_viewer, url) = spawn_viewer(&dir, "viewer", &["--gcs", &format!("udp:127.0.0.1:{gcs}")])?;
    // The own controller flies all 16 the default mission in real time (about 50 s): long
    // enough for the page to open and see them fly; the test ends as soon as it has.
    let mut s = Command::new(bin("sitl"));
    s.args([
        "--udp",
        &gcs.to_string(),
        "--autopilot-port",
        &ap.to_string(),
    ])
    .args(["--vehicles", "16", "--default-mission", "--auto-start"])
    .args(["--duration-s", "300"]);
    let _sitl = Proc::spawn("sitl", s, &dir)?;
    let _browser = Proc::spawn(
        "chromium",
        chromium_cmd(&dir, &format!("{url}/?report=1&aa=0"), &[]),
        &dir,
    )?;
    let mut last = Value::Null;
    let seen = wait_for(
        "the page to show 16 flying vehicles",
        Duration::from_secs(240),
        || {
            let Ok((200, body)) = get(&url, "/api/report") else {
                return false;
            };
            let Ok(v) = serde_json::from_slice::<Value>(&body) else {
                return false;
            };
            let ok = v["mode"] == "live"
            && v["vehicles"] == 16
            && v["gates"] == 11
            && v["fliers"]["own"] == 16
            && v["feedEvents"].as_u64().unwrap_or(0) >= 5
            // Every vehicle has moved: more than a point per vehicle drawn.
            && v["trackPoints"].as_u64().unwrap_or(0) > 16 * 20;
            last = v;
            ok
        },
    );
    seen.with_context(|| format!("the page's last state: {last}"))?;
    assert_eq!(last["errors"].as_array().map(Vec::len), Some(0), "{last}");
    assert_eq!(
        last["gatesFrom"], "vehicle",
        "gates downloaded, not given: {last}"
    );
    // The feed as any client sees it: 16 poses an event.
    let (code, scene) = get(&url, "/api/scene")?;
    assert_eq!(code, 200);
    let scene: Value = serde_json::from_slice(&scene)?;
    assert_eq!(scene["trails"].as_array().map(Vec::len), Some(16));
    Ok(())
}

#[test]
fn a_bad_log_a_bad_world_file_and_bad_flags_are_refused_with_what_was_expected() -> Result<()> {
    let dir = scratch_dir("viewer_hostile");
    let run = |args: &[&str]| -> Result<String> {
        let mut c = Command::new(bin("viewer"));
        if !args.contains(&"--http") {
            c.args(["--http", "127.0.0.1:0"]);
        }
        c.args(["--duration-s", "1"]).args(args);
        let out = run_with_timeout(c, Duration::from_secs(30))?;
        if out.status.success() {
            bail!("viewer {args:?} was not refused");
        }
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        ensure!(!err.contains("panicked"), "viewer {args:?} panicked: {err}");
        Ok(err)
    };
    let junk = dir.join("junk.tlog");
    std::fs::write(&junk, b"this is no telemetry log\n")?;
    let e = run(&["--replay", junk.to_str().unwrap()])?;
    assert!(e.contains("junk.tlog: no vehicle position"), "{e}");
    let world = dir.join("bad.world.json");
    std::fs::write(
        &world,
        br#"{"format": "mission-world", "version": 1, "kind": "moon"}"#,
    )?;
    let e = run(&["--world", world.to_str().unwrap()])?;
    assert!(e.contains("bad.world.json") && e.contains("kind"), "{e}");
    let eps = dir.join("episodes.json");
    std::fs::write(
        &eps,
        br#"{"format": "uav-episodes", "version": 1, "episodes": []}"#,
    )?;
    let e = run(&["--replay", eps.to_str().unwrap()])?;
    assert!(e.contains("episodes.json: episodes: 0 episodes"), "{e}");
    let e = run(&["--gcs", "udp:10.0.0.1:14550"])?;
    assert!(e.contains("only loopback"), "{e}");
    let e = run(&["--gcs", "udp:nowhere"])?;
    assert!(e.contains("expected udp:IP:PORT"), "{e}");
    let e = run(&["--http", "0.0.0.0:8080"])?;
    assert!(e.contains("only loopback"), "{e}");
    let e = run(&["--gcs-range", "14550:0"])?;
    assert!(e.contains("--gcs-range"), "{e}");
    let e = run(&["--three-dir", dir.to_str().unwrap()])?;
    assert!(e.contains("no build/three.module.js"), "{e}");

    // Garbage datagrams at a live viewer: counted, never fatal.
    let gcs = free_udp_port();
    let (mut v, url) = spawn_viewer(&dir, "viewer", &["--gcs", &format!("udp:127.0.0.1:{gcs}")])?;
    let sock = std::net::UdpSocket::bind("127.0.0.1:0")?;
    for n in 0..200usize {
        let junk: Vec<u8> = (0..n).map(|i| (i * 7 + n) as u8 | 0xfd).collect();
        sock.send_to(&junk, ("127.0.0.1", gcs))?;
    }
    wait_for(
        "the viewer to read the junk",
        Duration::from_secs(20),
        || {
            get(&url, "/api/scene")
                .ok()
                .and_then(|(_, b)| serde_json::from_slice::<Value>(&b).ok())
                .and_then(|s| s["counts"]["wire"]["datagrams"].as_u64())
                .is_some_and(|n| n >= 200)
        },
    )?;
    let (code, _) = get(&url, "/three/../package.json")?;
    assert_eq!(code, 404, "only three.js modules are served");
    let (code, body) = get(&url, "/three/build/three.module.js")?;
    assert_eq!(code, 200);
    assert!(String::from_utf8_lossy(&body).contains("three.core.js"));
    v.interrupt(Duration::from_secs(10))?;
    let out = std::fs::read_to_string(dir.join("viewer.stdout"))?;
    assert_eq!(figure(&out, "vehicles"), Some(0.0), "{out}");
    assert!(
        figure(&out, "frames_dropped").unwrap_or(0.0) >= 1.0,
        "{out}"
    );
    Ok(())
}

#[test]
fn a_training_evaluation_written_by_train_eval_replays_episode_by_episode() -> Result<()> {
    let dir = scratch_dir("viewer_episodes");
    let eps = dir.join("episodes.json");
    let mut c = Command::new(bin("train"));
    c.args(["eval", "--policy"])
        .arg(repo_root().join("policies/uav.onnx"))
        .arg("--config")
        .arg(repo_root().join("training/configs/gates_urban.toml"))
        .args(["--episodes", "3", "--seed", "7", "--episodes-out"])
        .arg(&eps);
    let out = run_with_timeout(c, Duration::from_secs(300))?;
    let text = String::from_utf8_lossy(&out.stdout);
    ensure!(
        out.status.success(),
        "train eval: {text} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(figure(&text, "episodes"), Some(3.0), "{text}");
    let (_v, url) = spawn_viewer(&dir, "viewer", &["--replay", eps.to_str().unwrap()])?;
    let (code, body) = get(&url, "/api/replay")?;
    assert_eq!(code, 200);
    let replay: Value = serde_json::from_slice(&body)?;
    let runs = replay["runs"].as_array().context("runs")?;
    assert_eq!(runs.len(), 3);
    // The second episode, opened at its end, in the urban world it was flown in.
    let page = format!("{url}/?run=1&t=end");
    let out = run_with_timeout(
        chromium_cmd(&dir, &page, &["--virtual-time-budget=8000", "--dump-dom"]),
        Duration::from_secs(180),
    )?;
    let v = state_from_dom(&String::from_utf8_lossy(&out.stdout))?;
    assert_eq!(v["runs"], 3, "{v}");
    assert_eq!(v["run"], 1, "{v}");
    assert_eq!(v["gates"], 11, "{v}");
    assert!(
        v["buildings"].as_u64().unwrap_or(0) > 10,
        "the urban world: {v}"
    );
    let samples = runs[1]["vehicles"][0]["t"]
        .as_array()
        .map(Vec::len)
        .unwrap_or(0);
    assert!(samples > 100, "{samples} samples");
    assert_eq!(v["trackPoints"].as_u64(), Some(samples as u64), "{v}");
    Ok(())
}

#[test]
fn two_sitl_processes_on_two_ground_station_ports_are_two_vehicles_of_one_view() -> Result<()> {
    let dir = scratch_dir("viewer_two_ports");
    let (g1, g2) = (free_udp_port(), free_udp_port());
    let (_v, url) = spawn_viewer(
        &dir,
        "viewer",
        &[
            "--gcs",
            &format!("udp:127.0.0.1:{g1}"),
            "--gcs",
            &format!("127.0.0.1:{g2}"),
        ],
    )?;
    let mut sitls = Vec::new();
    for (k, (g, sysid)) in [(g1, "1"), (g2, "2")].into_iter().enumerate() {
        let mut s = Command::new(bin("sitl"));
        s.args(["--udp", &g.to_string(), "--sysid", sysid])
            .args(["--autopilot-port", &free_udp_port().to_string()])
            .args(["--default-mission", "--duration-s", "120"]);
        sitls.push(Proc::spawn(&format!("sitl{k}"), s, &dir)?);
    }
    let mut last = Value::Null;
    let seen = wait_for(
        "both vehicles with their missions",
        Duration::from_secs(60),
        || {
            let Some(s) = get(&url, "/api/scene")
                .ok()
                .and_then(|(_, b)| serde_json::from_slice::<Value>(&b).ok())
            else {
                return false;
            };
            let ids: Vec<u64> = s["trails"]
                .as_array()
                .map(|t| t.iter().filter_map(|x| x["id"].as_u64()).collect())
                .unwrap_or_default();
            let ok = ids == [1, 2]
                && s["counts"]["missions_downloaded"] == 2
                && s["gates"].as_array().map(Vec::len) == Some(11);
            last = s;
            ok
        },
    );
    seen.with_context(|| {
        format!(
            "the last scene: {}",
            last.to_string().chars().take(600).collect::<String>()
        )
    })?;
    Ok(())
}
