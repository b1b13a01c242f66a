//! `viewer`: live (a MAVLink ground station on one or more UDP ports) or a replay (a `.tlog`
//! or a training evaluation's episodes file), served to a browser page on loopback.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use bytes::Bytes;
use clap::Parser;
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::watch;

use mission::{Mission, Plan, World, WorldFile, world_path};
use viewer::http::{Content, Server, check_loopback};
use viewer::replay::{self, Replay};
use viewer::scene::{self, Given};
use viewer::station::Station;

#[derive(Parser, Debug)]
#[command(
    name = "viewer",
    about = "3D view of live and recorded flights in the browser (three.js), a MAVLink ground station"
)]
struct Args {
    /// A ground-station port to listen on, as `udp:IP:PORT` (or `udpin:` / `IP:PORT`); one
    /// port serves a whole `sitl --vehicles N` fleet. Repeat for several. Default
    /// udp:127.0.0.1:14550 when not replaying.
    #[arg(long = "gcs")]
    gcs: Vec<String>,
    /// Listen on COUNT consecutive ports from FIRST (`FIRST:COUNT`), as `--gcs` each.
    #[arg(long = "gcs-range")]
    gcs_range: Option<String>,
    /// Where the page is served (loopback only; port 0: any free port, printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: String,
    /// The world file to draw (buildings); default: the one beside `--plan`.
    #[arg(long)]
    world: Option<PathBuf>,
    /// A QGroundControl plan: its gates until the vehicle's mission is downloaded (or the
    /// log has none), and the world file beside it.
    #[arg(long)]
    plan: Option<PathBuf>,
    /// Replay a `.tlog` or a `train eval --episodes-out` file instead of connecting.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// The replay's time: `log` (when each frame was received, as QGC replays) or `vehicle`
    /// (the vehicle's time_boot_ms: simulated time of a lockstep or --speed flight).
    #[arg(long, default_value = "log", value_parser = ["log", "vehicle"])]
    replay_clock: String,
    /// three.js's directory (`node_modules/three`); default: found upwards from the binary
    /// and the working directory (`viewer/node_modules/three`, made by `make web`).
    #[arg(long)]
    three_dir: Option<PathBuf>,
    /// Stop after this many seconds (tests, scripts); default: run until interrupted.
    #[arg(long)]
    duration_s: Option<f64>,
}

/// `udp:IP:PORT`, `udpin:IP:PORT` or `IP:PORT`.
fn parse_gcs(s: &str) -> Result<SocketAddr> {
    let rest = s
        .strip_prefix("udpin:")
        .or_else(|| s.strip_prefix("udp:"))
        .unwrap_or(s);
    let a: SocketAddr = rest
        .parse()
        .with_context(|| format!("--gcs {s}: expected udp:IP:PORT, e.g. udp:127.0.0.1:14550"))?;
    check_loopback(&a, "--gcs")?;
    Ok(a)
}

fn gcs_addrs(args: &Args) -> Result<Vec<SocketAddr>> {
    let mut out = Vec::new();
    for g in &args.gcs {
        out.push(parse_gcs(g)?);
    }
    if let Some(r) = &args.gcs_range {
        let (first, count) = r
            .split_once(':')
            .and_then(|(a, b)| Some((a.parse::<u16>().ok()?, b.parse::<u16>().ok()?)))
            .with_context(|| format!("--gcs-range {r}: expected FIRST:COUNT, e.g. 14550:16"))?;
        if count == 0 || count > 255 || first == 0 || first as u32 + count as u32 > 65536 {
            bail!("--gcs-range {r}: expected 1 to 255 ports within 1-65535");
        }
        for p in first..first + (count - 1) + 1 {
            out.push(SocketAddr::from(([127, 0, 0, 1], p)));
        }
    }
    if out.is_empty() {
        out.push(SocketAddr::from(([127, 0, 0, 1], 14550)));
    }
    if out.len() > 255 {
        bail!("{} ground-station ports: at most 255", out.len());
    }
    Ok(out)
}

/// `node_modules/three` upwards from `start`.
fn find_three(start: &Path) -> Option<PathBuf> {
    let mut d = Some(start);
    while let Some(dir) = d {
        for cand in [
            dir.join("viewer/node_modules/three"),
            dir.join("node_modules/three"),
        ] {
            if cand.join("build/three.module.js").is_file() {
                return Some(cand);
            }
        }
        d = dir.parent();
    }
    None
}

fn three_dir(args: &Args) -> Result<PathBuf> {
    if let Some(d) = &args.three_dir {
        if !d.join("build/three.module.js").is_file() {
            bail!(
                "--three-dir {}: no build/three.module.js there (expected node_modules/three)",
                d.display()
            );
        }
        return Ok(d.clone());
    }
    let mut starts = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        starts.push(exe.parent().map(Path::to_path_buf).unwrap_or_default());
    }
    if let Ok(cwd) = std::env::current_dir() {
        starts.push(cwd);
    }
    starts.iter().find_map(|s| find_three(s)).context(
        "three.js not found (viewer/node_modules/three): run `make web`, or give --three-dir",
    )
}

fn load_given(args: &Args) -> Result<Given> {
    let mut g = Given::default();
    if let Some(p) = &args.plan {
        let (_, m): (Plan, Mission) = mission::plan::read_mission(p)?;
        g.plan = Some(m);
    }
    let world_file = args.world.clone().or_else(|| {
        args.plan
            .as_ref()
            .map(|p| world_path(p))
            .filter(|w| w.is_file())
    });
    if let Some(w) = world_file {
        let world: World = WorldFile::read(&w)?;
        g.world = Some(world);
    }
    Ok(g)
}

fn main() -> Result<()> {
    let args = Args::parse();
    if let Some(d) = args.duration_s
        && !(d.is_finite() && d > 0.0 && d <= 1e7)
    {
        bail!("--duration-s {d}: expected a number of seconds in (0, 1e7]");
    }
    let http: SocketAddr = args.http.parse().with_context(|| {
        format!(
            "--http {}: expected IP:PORT, e.g. 127.0.0.1:8080",
            args.http
        )
    })?;
    check_loopback(&http, "--http")?;
    let three = three_dir(&args)?;
    let given = load_given(&args)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(run(args, http, three, given))
}

fn load_replay(path: &Path, given: &Given, clock: replay::Clock) -> Result<Replay> {
    let head = std::fs::read(path)
        .map(|b| b.iter().copied().find(|c| !c.is_ascii_whitespace()))
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let r = if head == Some(b'{') {
        replay::read_episodes(path)?
    } else {
        replay::read_tlog(
            path,
            given.plan.as_ref().map(|m| m.gates.as_slice()),
            given.world.as_ref(),
            clock,
        )?
    };
    Ok(r)
}

async fn run(args: Args, http: SocketAddr, three: PathBuf, given: Given) -> Result<()> {
    let feed_dropped = Arc::new(AtomicU64::new(0));
    let mut live: Option<Arc<Mutex<Station>>> = None;
    let content = if let Some(path) = &args.replay {
        let clock = match args.replay_clock.as_str() {
            "vehicle" => replay::Clock::Vehicle,
            _ => replay::Clock::Log,
        };
        let r = load_replay(path, &given, clock)?;
        let samples: usize = r
            .runs
            .iter()
            .flat_map(|r| &r.vehicles)
            .map(|v| v.len())
            .sum();
        println!(
            "replay: {} run(s), {} vehicle track(s), {samples} samples, {} bad records",
            r.runs.len(),
            r.runs.iter().map(|r| r.vehicles.len()).sum::<usize>(),
            r.bad_records
        );
        Content::Replay {
            json: Bytes::from(serde_json::to_vec(&r)?),
        }
    } else {
        let addrs = gcs_addrs(&args)?;
        let mut socks = Vec::new();
        for a in &addrs {
            let s = UdpSocket::bind(a)
                .await
                .with_context(|| format!("--gcs {a}: cannot bind"))?;
            println!("gcs: udp:{}", s.local_addr()?);
            socks.push(s);
        }
        let socks = Arc::new(socks);
        let st = Arc::new(Mutex::new(Station::new()));
        live = Some(st.clone());
        let t0 = Instant::now();
        let now_ms = move || t0.elapsed().as_millis() as u64;
        // Receivers: one task per port.
        for link in 0..socks.len() {
            let (socks, st) = (socks.clone(), st.clone());
            tokio::spawn(async move {
                let mut buf = vec![0u8; 65536];
                loop {
                    let Ok((n, from)) = socks[link].recv_from(&mut buf).await else {
                        // A socket error (ICMP errors of earlier sends): go on, without spinning.
                        tokio::time::sleep(Duration::from_millis(1)).await;
                        continue;
                    };
                    if !from.ip().is_loopback() {
                        continue;
                    }
                    if let Ok(mut s) = st.lock() {
                        s.handle_datagram(now_ms(), link, from, &buf[..n]);
                        flush(&mut s, &socks);
                    }
                }
            });
        }
        // Timers: heartbeat, retries (every 20 ms; the finest is the mission items' 250 ms).
        {
            let (socks, st) = (socks.clone(), st.clone());
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_millis(20));
                loop {
                    tick.tick().await;
                    if let Ok(mut s) = st.lock() {
                        s.handle_timeout(now_ms());
                        flush(&mut s, &socks);
                    }
                }
            });
        }
        // The feed.
        let (tx, rx) = watch::channel((0u64, Bytes::from_static(b"{}")));
        {
            let (st, dropped) = (st.clone(), feed_dropped.clone());
            tokio::spawn(async move {
                let period = Duration::from_secs_f64(1.0 / viewer::FEED_RATE_HZ);
                let mut tick = tokio::time::interval(period);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                let mut seq = 0u64;
                loop {
                    tick.tick().await;
                    seq += 1;
                    let snap = match st.lock() {
                        Ok(s) => {
                            scene::snapshot(&s, now_ms(), seq, dropped.load(Ordering::Relaxed))
                        }
                        Err(_) => return,
                    };
                    if let Ok(b) = serde_json::to_vec(&snap) {
                        let _ = tx.send((seq, Bytes::from(b)));
                    }
                }
            });
        }
        let given = Arc::new(given);
        let st2 = st.clone();
        let scene_fn = move || {
            let sc = match st2.lock() {
                Ok(s) => scene::live_scene(&s, &given),
                Err(_) => return Bytes::new(),
            };
            Bytes::from(serde_json::to_vec(&sc).unwrap_or_default())
        };
        Content::Live {
            scene: Arc::new(scene_fn),
            feed: rx,
        }
    };
    let listener = TcpListener::bind(http)
        .await
        .with_context(|| format!("--http {http}: cannot listen"))?;
    println!("http: http://{}/", listener.local_addr()?);
    let server = Arc::new(Server {
        content,
        three_dir: three,
        feed_dropped: feed_dropped.clone(),
        report: Mutex::new(None),
        connections: AtomicU64::new(0),
    });
    let serve = tokio::spawn(server.serve(listener));
    let stop = async {
        match args.duration_s {
            Some(d) => tokio::time::sleep(Duration::from_secs_f64(d)).await,
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = stop => {}
        _ = tokio::signal::ctrl_c() => {}
        _ = terminate() => {}
    }
    serve.abort();
    if let Some(st) = live
        && let Ok(s) = st.lock()
    {
        let c = s.counts;
        println!("vehicles: {}", s.vehicles.len());
        println!("frames: {}", c.wire.frames);
        println!("frames_dropped: {}", c.wire.dropped());
        println!("bad_values: {}", c.bad_values);
        println!("vehicles_refused: {}", c.vehicles_refused);
        println!("streams_refused: {}", c.streams_refused);
        println!("missions_downloaded: {}", c.missions_downloaded);
        println!("missions_failed: {}", c.missions_failed);
        println!("feed_dropped: {}", feed_dropped.load(Ordering::Relaxed));
    }
    Ok(())
}

async fn terminate() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let Ok(mut s) = signal(SignalKind::terminate()) {
            s.recv().await;
            return;
        }
    }
    std::future::pending::<()>().await
}

fn flush(s: &mut Station, socks: &[UdpSocket]) {
    while let Some((link, to, bytes)) = s.poll_transmit() {
        if let Some(sock) = socks.get(link) {
            let _ = sock.try_send_to(&bytes, to);
        }
    }
}
