mod bench;
mod flags;

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand};
use mission::{Geo, PX4_SITL_HOME, World, WorldKind};
use sitl::driver::{DriverConfig, Pacing};
use sitl::physics::{DEFAULT_PRESET, ModelKind, Preset, SensorNoise};
use sitl::vehicle::{Config, Vehicle};

/// A simulated PX4-like quadcopter that a ground station and an autopilot reach over MAVLink.
#[derive(Debug, Parser)]
#[command(name = "sitl", version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Batched physics throughput (vehicle-steps per second).
    Bench(bench::BenchArgs),
}

#[derive(Debug, Args)]
struct RunArgs {
    /// GCS link: send to PARTNER:PORT (QGroundControl, pymavlink `udpin:0.0.0.0:PORT`).
    #[arg(long, default_value_t = 14550, value_parser = flags::port)]
    udp: u16,
    /// GCS link: the address its sockets bind. Loopback by default: only this host's ground
    /// stations connect. `0.0.0.0` (any) or an interface's address lets QGroundControl in a VM,
    /// on a container's host or on another machine connect, as to PX4 SITL.
    #[arg(long, default_value = "127.0.0.1")]
    gcs_bind: std::net::IpAddr,
    /// GCS link: where it sends before a ground station has talked to it (PX4's `mavlink start
    /// -t <partner IP>`); a ground station that talks is answered wherever it is.
    #[arg(long, default_value = "127.0.0.1")]
    gcs_partner: std::net::IpAddr,
    /// Policy link: vehicle i listens on 127.0.0.1:(PORT + i) for the autopilot, skipping the
    /// GCS port (16 vehicles: 14540-14549 and 14551-14556).
    #[arg(long, default_value_t = 14540, value_parser = flags::port)]
    autopilot_port: u16,
    /// Policy link of a fleet: every vehicle on ONE socket, 127.0.0.1:PORT, instead of a port
    /// each, for one `autopilot --shared-link --vehicles N` that flies them all (frames sorted
    /// by system id, packed several to a datagram: 255 vehicles' states in three).
    #[arg(long, value_parser = flags::port, conflicts_with = "autopilot_port")]
    fleet_port: Option<u16>,
    /// MAVLink system id of the first vehicle (the others follow).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=254))]
    sysid: u8,
    /// Number of vehicles, 1 to 255 (sysids sysid..sysid+N-1, at most 255: MAVLink's system id
    /// is a byte): the first at home, the others on a 3 m grid around it, nearest first, on
    /// pads at least 2 m from any building.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=255))]
    vehicles: u8,
    /// Vehicle preset: a built-in name (px4_quad, crazyflie) or a TOML file.
    #[arg(long, default_value = DEFAULT_PRESET)]
    preset: String,
    /// Dynamics: the full rigid body (default) or the paper's Euler-angle model.
    #[arg(long, default_value = "rigid-body", value_parser = ["rigid-body", "paper"])]
    model: String,
    /// World: open (obstacle-free) or urban (random buildings from --seed).
    #[arg(long, default_value = "open")]
    world: String,
    /// Seed of the world and of the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Start with this QGroundControl plan loaded (a `.plan` file).
    #[arg(long)]
    mission: Option<PathBuf>,
    /// Start with the world's default 11-checkpoint mission loaded.
    #[arg(long, conflicts_with = "mission")]
    default_mission: bool,
    /// Simulation speed factor (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Advance physics only when the autopilot answered (as fast as possible without one).
    #[arg(long)]
    lockstep: bool,
    /// With --lockstep: hold the simulation at its start until an autopilot is heard on the
    /// policy link (each vehicle its own), so --auto-start runs are flown by the policy.
    #[arg(long, requires = "lockstep")]
    wait_for_policy: bool,
    /// With --lockstep: never run faster than this many times real time (PX4's lockstep at
    /// a speed factor), so that a ground station can act during a lockstep flight.
    #[arg(long, value_name = "S", requires = "lockstep")]
    max_speed: Option<f64>,
    /// Record the GCS link as a MAVLink telemetry log.
    #[arg(long)]
    tlog: Option<PathBuf>,
    /// Home as LAT,LON,ALT (deg, deg, m AMSL); default PX4 SITL's (Zurich).
    #[arg(long)]
    home: Option<String>,
    /// Physics rate (Hz), 50 to 10000.
    #[arg(long, default_value_t = sitl::vehicle::core::DEFAULT_PHYSICS_RATE_HZ,
          value_parser = clap::value_parser!(u32).range(flags::PHYSICS_RATE_HZ))]
    physics_rate: u32,
    /// Rate of the state stream on the policy link (Hz), 1 to 1000 and at most the physics
    /// rate, until the autopilot asks for another.
    #[arg(long, default_value_t = sitl::vehicle::core::DEFAULT_CONTROL_RATE_HZ,
          value_parser = clap::value_parser!(u32).range(flags::CONTROL_RATE_HZ))]
    control_rate: u32,
    /// Sensors without noise.
    #[arg(long)]
    no_noise: bool,
    /// Wind as SPEED[,FROM_DEG[,TURBULENCE]]: a mean wind of SPEED m/s (0 to 30) blowing from
    /// FROM_DEG (0 north, 90 east; default 0), with Dryden turbulence of MIL-F-8785C's
    /// severity none, light, moderate or severe (default none). E.g. `--wind 5,270,moderate`.
    #[arg(long, value_parser = flags::wind, value_name = "SPEED[,FROM_DEG[,TURBULENCE]]")]
    wind: Option<sitl::physics::WindConfig>,
    /// The simulated body differs from the preset by these factors, KEY=FACTOR,... with keys
    /// mass, inertia, thrust, torque, motor-lag (0.25 to 4), e.g. `--perturb mass=1.2`. What the
    /// vehicle says it is (its airframe parameters) and the own controller's tuning stay the
    /// preset's, as a real airframe's configuration does.
    #[arg(long, value_parser = flags::perturb, value_name = "KEY=FACTOR,...")]
    perturb: Option<sitl::physics::ModelScale>,
    /// Delay from every motor command (policy or own controller) to the motors, ms of
    /// simulation time (0 to 500), in whole physics steps.
    #[arg(long, default_value_t = 0.0, value_parser = flags::latency_ms)]
    latency_ms: f64,
    /// Age of the state sent to the policy (HIL_STATE_QUATERNION), ms of simulation time (0
    /// to 500): the estimate of this long ago, in the estimator's 4 ms steps. The own
    /// controller flies on the current estimate.
    #[arg(long, default_value_t = 0.0, value_parser = flags::latency_ms)]
    state_latency_ms: f64,
    /// Stop after this many seconds of simulation time (and print the figures).
    #[arg(long, value_parser = flags::duration_s)]
    duration_s: Option<f64>,
    /// Arm and start the loaded mission at once (unattended runs, benchmarks).
    #[arg(long)]
    auto_start: bool,
    /// Exit when every vehicle has flown its mission (or crashed), printing the figures.
    #[arg(long)]
    exit_when_done: bool,
    /// The vehicle's storage (PX4's SD card), served over MAVLink FTP on the GCS link: FTP `/`
    /// is this directory, `@MAV_LOG` its `log/`, where a ULog flight log is written from each
    /// arming to its disarming (LOG_REQUEST_LIST/DATA serve them too). Of several vehicles, vehicle i (0-based) has
    /// DIR/i, as PX4 SITL instance i runs in rootfs/i. Default: $XDG_DATA_HOME/sitl/rootfs
    /// (~/.local/share/sitl/rootfs), where an installed PX4 SITL keeps its rootfs.
    #[arg(long)]
    storage: Option<PathBuf>,
    /// MAVLink 2 signing on both links: FILE holds the 32-byte secret key as 64 hexadecimal
    /// characters and must be this user's, mode 0600 or stricter. Every frame sent is signed;
    /// unsigned, wrongly signed, replayed and stale frames are refused and counted (RADIO_STATUS,
    /// ADSB_VEHICLE and COLLISION are taken unsigned, as PX4 does). The autopilot needs the
    /// same key (`autopilot --signing-key`).
    #[arg(long, value_name = "FILE")]
    signing_key: Option<PathBuf>,
}

/// The default storage: PX4 SITL serves its instance's working directory, its rootfs
/// (`build/px4_sitl_default/rootfs` from a source tree, `$XDG_DATA_HOME/px4/rootfs` when
/// installed: `platforms/posix/src/px4/common/main.cpp`), which persists from run to run. This
/// binary has no build tree to live in, so it takes the installed one's place.
fn default_storage() -> PathBuf {
    let data = std::env::var_os("XDG_DATA_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")));
    match data {
        Some(d) => d.join("sitl/rootfs"),
        None => std::env::temp_dir().join("sitl/rootfs"),
    }
}

/// Vehicle `i`'s storage directory, made ready to serve (with the `log/` PX4's `create_dirs`
/// makes at start).
fn storage_of(args: &RunArgs, i: u8) -> anyhow::Result<PathBuf> {
    let base = args.storage.clone().unwrap_or_else(default_storage);
    let dir = if args.vehicles > 1 {
        base.join(i.to_string())
    } else {
        base
    };
    let log = dir.join("log");
    std::fs::create_dir_all(&log)
        .with_context(|| format!("--storage: cannot create {}", log.display()))?;
    Ok(dir)
}

fn parse_home(s: &str) -> anyhow::Result<Geo> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--home {s}: expected LAT,LON,ALT in numbers"))?;
    if v.len() != 3 {
        bail!(
            "--home {s}: expected three numbers LAT,LON,ALT, found {}",
            v.len()
        );
    }
    let g = Geo::new(v[0], v[1], v[2]);
    if !g.is_valid() {
        bail!("--home {s}: latitude must be in [-90, 90] and longitude in [-180, 180]");
    }
    Ok(g)
}

fn build(args: &RunArgs) -> anyhow::Result<Vec<Vehicle>> {
    let preset = Preset::load(&args.preset)?;
    let kind: WorldKind = args
        .world
        .parse()
        .map_err(|e| anyhow::anyhow!("--world: {e}"))?;
    let mut world = World::generate(kind, args.seed);
    // The host's clock at start, for SYSTEM_TIME (the simulation's own time runs on from it).
    let unix_base_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    // Vehicle i has system id --sysid + i; MAVLink's system id is one byte (0 is broadcast).
    let last_sysid = u16::from(args.sysid) + u16::from(args.vehicles) - 1;
    if last_sysid > 255 {
        bail!(
            "--sysid {} --vehicles {}: the last vehicle's system id would be {last_sysid}, beyond MAVLink's 255 (at most {} vehicles from this --sysid)",
            args.sysid,
            args.vehicles,
            256 - u16::from(args.sysid)
        );
    }
    let mut home = match &args.home {
        Some(h) => parse_home(h)?,
        None => PX4_SITL_HOME,
    };
    if let Some(s) = args.max_speed
        && !(s.is_finite() && s > 0.0 && s <= 10_000.0)
    {
        bail!("--max-speed {s}: must be in (0, 10000]");
    }
    if !(args.speed.is_finite() && args.speed > 0.0 && args.speed <= 10_000.0) {
        bail!("--speed {}: must be in (0, 10000]", args.speed);
    }
    if args.control_rate > args.physics_rate {
        bail!(
            "--control-rate {}: must not exceed --physics-rate {} (a state per physics step at most)",
            args.control_rate,
            args.physics_rate
        );
    }
    let mission = if let Some(path) = &args.mission {
        let (_plan, m) = mission::plan::read_mission(path)?;
        // The world saved beside the plan (`mission generate` writes it) is the one flown.
        let wpath = mission::world_path(path);
        if wpath.exists() {
            world = mission::WorldFile::read(&wpath)?;
        } else {
            // A warning, not an error: a plan drawn in QGroundControl has no world file. But
            // a generated plan whose world file went missing would fly through another
            // world's buildings, so say loudly which world is flown.
            eprintln!(
                "sitl: warning: no world file {} beside the plan: flying --world {} (seed {}) instead of the plan's own world",
                wpath.display(),
                args.world,
                args.seed
            );
        }
        // The plan's planned home is where the vehicle stands, unless --home says otherwise.
        if args.home.is_none() {
            home = m.home;
        }
        Some(m)
    } else if args.default_mission {
        Some(world.default_mission()?)
    } else {
        None
    };
    let model = if args.model == "paper" {
        ModelKind::Paper
    } else {
        ModelKind::RigidBody
    };
    let pads = sitl::fleet::start_positions(&world, usize::from(args.vehicles))
        .map_err(|e| anyhow::anyhow!("--vehicles {}: {e}", args.vehicles))?;
    let key = match &args.signing_key {
        Some(p) => Some(
            policy_wire::signing::SecretKey::load(p)
                .map_err(|e| anyhow::anyhow!("--signing-key {}: {e}", p.display()))?,
        ),
        None => None,
    };
    let mut out = Vec::new();
    for (i, pad) in (0..args.vehicles).zip(pads) {
        let sysid = args
            .sysid
            .checked_add(i)
            .context("--sysid + --vehicles exceeds 255")?;
        let mut c = Config::new(sysid, preset.clone(), world.clone(), home);
        c.model = model;
        c.start_ned_m = pad;
        c.seed = args.seed.wrapping_mul(1000).wrapping_add(u64::from(i));
        c.physics_rate_hz = args.physics_rate;
        c.control_rate_hz = args.control_rate;
        if args.no_noise {
            c.noise = SensorNoise::ideal();
        }
        c.wind = args.wind.unwrap_or_default();
        c.model_scale = args.perturb.unwrap_or_default();
        c.actuator_latency_us = (args.latency_ms * 1000.0).round() as u64;
        c.state_latency_us = (args.state_latency_ms * 1000.0).round() as u64;
        c.mission = mission.clone();
        c.lockstep = args.lockstep;
        c.wait_for_policy = args.wait_for_policy;
        c.unix_base_us = unix_base_us;
        let mut v = Vehicle::new(c);
        let storage = storage_of(args, i)?;
        v.enable_ftp(&storage)
            .with_context(|| format!("--storage {}", storage.display()))?;
        v.enable_logging(&storage);
        if let Some(k) = &key {
            v.set_signing_key(k.clone());
        }
        if args.auto_start {
            v.arm_and_start_mission()
                .map_err(|e| anyhow::anyhow!("--auto-start, vehicle {sysid}: {e}"))?;
        }
        out.push(v);
    }
    Ok(out)
}

fn main() {
    // As the autopilot, train and mission do: the error and its causes on one line, exit code
    // 1. Returning it from main printed anyhow's `Error: ...` and, with RUST_BACKTRACE set in
    // the environment, a stack backtrace after a plain mistake such as a missing plan file.
    if let Err(e) = real_main() {
        eprintln!("sitl: error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if let Some(Command::Bench(args)) = cli.command {
        for line in bench::run(&args)? {
            println!("{line}");
        }
        return Ok(());
    }
    let args = cli.run;
    if args.fleet_port == Some(args.udp) {
        // The vehicles would stream their ground-station telemetry into their own policy link.
        bail!(
            "--fleet-port {}: the same port as --udp (the ground station's); give another",
            args.udp
        );
    }
    let vehicles = build(&args)?;
    if args.vehicles > 1 && args.fleet_port.is_none() {
        let ports: Vec<String> = (0..usize::from(args.vehicles))
            .filter_map(|i| sitl::driver::policy_port(args.autopilot_port, args.udp, i))
            .map(|p| p.to_string())
            .collect();
        eprintln!(
            "sitl: policy ports of sysids {}..: {}",
            args.sysid,
            ports.join(" ")
        );
    }
    let cfg = DriverConfig {
        gcs_port: args.udp,
        gcs_bind: args.gcs_bind,
        gcs_partner: args.gcs_partner,
        autopilot_port: args.autopilot_port,
        fleet_port: args.fleet_port,
        pacing: if args.lockstep {
            Pacing::Lockstep {
                max_speed: args.max_speed,
            }
        } else {
            Pacing::Speed(args.speed)
        },
        tlog: args.tlog.clone(),
        duration_s: args.duration_s,
        exit_when_done: args.exit_when_done,
    };
    eprintln!(
        "sitl: storage (MAVLink FTP) {}{}",
        args.storage
            .clone()
            .unwrap_or_else(default_storage)
            .display(),
        if args.vehicles > 1 { "/<i>" } else { "" }
    );
    eprintln!(
        "sitl: {} vehicle(s) ({}, {} world, seed {}), GCS link on {} -> {}:{}, policy link on 127.0.0.1:{}",
        vehicles.len(),
        args.preset,
        args.world,
        args.seed,
        args.gcs_bind,
        args.gcs_partner,
        args.udp,
        match args.fleet_port {
            Some(p) => format!("{p} (shared by the fleet)"),
            None if args.vehicles > 1 => format!("{}+i", args.autopilot_port),
            None => args.autopilot_port.to_string(),
        }
    );
    if let Some(p) = &args.signing_key {
        eprintln!(
            "sitl: MAVLink 2 signing on both links (key file {})",
            p.display()
        );
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let lines = rt.block_on(sitl::driver::run(vehicles, cfg))?;
    for l in lines {
        println!("{l}");
    }
    Ok(())
}
