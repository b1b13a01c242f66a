//! `mission`: generate, check and look at QGroundControl plans of gate missions.
//!
//! ```text
//! mission generate --world open|urban --checkpoints N --seed S --out FILE.plan
//! mission validate FILE.plan
//! mission show FILE.plan [--png FILE.png] [--track FILE.csv]
//! ```
//!
//! Errors are one line on stderr naming the file, the item and the field, with exit code 1
//! (2 for a bad command line, as clap does).

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use mission::plan::{Plan, read_mission};
use mission::world_file::{WorldFile, world_path};
use mission::{GenerateLimits, Mission, PX4_SITL_HOME, World, WorldKind};
use mission::{track, view};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Most checkpoints `generate` makes (the walk that places them backtracks; far more than
/// the paper's 11 would not fit a world's field anyway).
const MAX_CHECKPOINTS: usize = 200;

#[derive(Parser)]
#[command(
    name = "mission",
    version,
    about = "Gate missions as QGroundControl .plan files: generate, validate, show"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a mission for a world and write FILE.plan and FILE.world.json beside it.
    ///
    /// The world and the mission are functions of --world and --seed: `sitl` and `train`
    /// with the same --world and --seed fly the same buildings, and with --checkpoints 11
    /// the same mission. Same arguments, same bytes.
    Generate {
        /// Which world: `open` (obstacle-free field) or `urban` (random buildings, streets).
        #[arg(long, default_value = "open")]
        world: WorldKind,
        /// Number of checkpoints (gates), 1 to 200; the paper's missions have 11.
        #[arg(long, default_value_t = mission::PAPER_N_CHECKPOINTS)]
        checkpoints: usize,
        /// Seed of the world and the mission.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The plan file to write; the world goes beside it (X.plan -> X.world.json).
        #[arg(long)]
        out: PathBuf,
    },
    /// Check a plan file (and the world file beside it, if any); print `checkpoints: N`.
    Validate {
        /// The plan file.
        plan: PathBuf,
    },
    /// Print a plan's gates as a table; optionally draw them (top and side view) as a PNG.
    Show {
        /// The plan file.
        plan: PathBuf,
        /// Write a top and a side view of gates, buildings, home (and the track) to this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// A flown path to draw over the gates: CSV with header `t_s,x_m,y_m,z_m` (NED, m).
        #[arg(long)]
        track: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Generate {
            world,
            checkpoints,
            seed,
            out,
        } => generate(world, checkpoints, seed, &out),
        Command::Validate { plan } => validate(&plan),
        Command::Show { plan, png, track } => show(&plan, png.as_deref(), track.as_deref()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mission: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn generate(kind: WorldKind, n: usize, seed: u64, out: &Path) -> Result<()> {
    if !(1..=MAX_CHECKPOINTS).contains(&n) {
        bail!("--checkpoints: {n} is out of range (expected 1 to {MAX_CHECKPOINTS})");
    }
    let world = World::generate(kind, seed);
    let mission = world.generate_mission(PX4_SITL_HOME, seed, n, &GenerateLimits::default())?;
    let plan = Plan::from_mission(&mission);
    plan.write(out)?;
    let wpath = world_path(out);
    WorldFile::write(&world, &wpath)?;
    println!(
        "wrote {} ({} checkpoints, {} world, seed {}) and {} ({} buildings)",
        out.display(),
        mission.gates.len(),
        kind,
        seed,
        wpath.display(),
        world.buildings.len()
    );
    Ok(())
}

/// The world file beside `plan`, if there is one.
fn world_beside(plan: &Path) -> Result<Option<(PathBuf, World)>> {
    let wpath = world_path(plan);
    if !wpath.exists() {
        return Ok(None);
    }
    let world = WorldFile::read(&wpath)?;
    Ok(Some((wpath, world)))
}

/// Warnings about a plan that loads (complex items), on stderr.
fn warn_about(plan_path: &Path, plan: &Plan) {
    for (i, kind) in plan.complex_items() {
        eprintln!(
            "mission: warning: {}: item {i}: ComplexItem {kind:?} is kept but not flown \
             (QGroundControl expands it into waypoints only when it uploads)",
            plan_path.display()
        );
    }
}

/// Check the gates against the world: a gate touching a building is an error, a straight leg
/// through one a warning (the vehicle need not fly straight).
fn check_against_world(
    plan_path: &Path,
    plan: &Plan,
    mission: &Mission,
    wpath: &Path,
    world: &World,
) -> Result<()> {
    let items = plan.gate_item_indices();
    let mut prev = mission::mission::TAKEOFF_POINT_NED_M;
    for (g, gate) in mission.gates.iter().enumerate() {
        let item = items.get(g).copied().unwrap_or(g);
        if let Some(b) = world.gate_blocked_by(gate) {
            bail!(
                "{}: item {item}: params[4..7] (gate position): gate {g} at NED ({:.1}, {:.1}, \
                 {:.1}) m touches building {b} of {}",
                plan_path.display(),
                gate.center_ned_m.x,
                gate.center_ned_m.y,
                gate.center_ned_m.z,
                wpath.display()
            );
        }
        if let Some(b) = world.segment_blocked_by(&prev, &gate.center_ned_m) {
            eprintln!(
                "mission: warning: {}: item {item}: the straight leg to gate {g} passes through \
                 building {b} of {}",
                plan_path.display(),
                wpath.display()
            );
        }
        if !world.in_bounds(&gate.center_ned_m) {
            eprintln!(
                "mission: warning: {}: item {item}: gate {g} is outside the world's field \
                 (|north|, |east| <= {} m)",
                plan_path.display(),
                world.half_extent_m
            );
        }
        prev = gate.center_ned_m;
    }
    Ok(())
}

fn validate(path: &Path) -> Result<()> {
    let (plan, mission) = read_mission(path)?;
    warn_about(path, &plan);
    if let Some((wpath, world)) = world_beside(path)? {
        check_against_world(path, &plan, &mission, &wpath, &world)?;
        if !WorldFile::is_generated(&world) {
            eprintln!(
                "mission: note: {}: the buildings are not those of --world {} --seed {} \
                 (edited by hand?)",
                wpath.display(),
                world.kind,
                world.seed
            );
        }
    }
    println!("checkpoints: {}", mission.gates.len());
    Ok(())
}

fn show(path: &Path, png: Option<&Path>, track: Option<&Path>) -> Result<()> {
    let (plan, mission) = read_mission(path)?;
    warn_about(path, &plan);
    let world = world_beside(path)?;
    let track = match track {
        Some(t) => Some(track::read_track(t)?),
        None => None,
    };
    let home = mission.home;
    println!("plan: {}", path.display());
    println!(
        "home: {:.7} deg, {:.7} deg, {:.2} m AMSL",
        home.lat_deg, home.lon_deg, home.alt_m
    );
    match &world {
        Some((wpath, w)) => println!(
            "world: {} seed {}, {} buildings ({})",
            w.kind,
            w.seed,
            w.buildings.len(),
            wpath.display()
        ),
        None => println!("world: none ({} not found)", world_path(path).display()),
    }
    println!(
        "{:>4} {:>4} {:>12} {:>12} {:>8} {:>8} {:>8} {:>8} {:>7} {:>7} {:>8}",
        "gate",
        "item",
        "lat_deg",
        "lon_deg",
        "alt_m",
        "north_m",
        "east_m",
        "down_m",
        "yaw_deg",
        "width_m",
        "height_m"
    );
    let items = plan.gate_item_indices();
    for (g, gate) in mission.gates.iter().enumerate() {
        let geo = home.from_ned(&gate.center_ned_m);
        // + 0.0 prints -0.0 as 0.00.
        let c = gate.center_ned_m.map(|v| v + 0.0);
        println!(
            "{:>4} {:>4} {:>12.7} {:>12.7} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>7.1} {:>7.2} {:>8.2}",
            g,
            items.get(g).copied().unwrap_or(g),
            geo.lat_deg,
            geo.lon_deg,
            -c.z,
            c.x,
            c.y,
            c.z,
            gate.yaw_rad.to_degrees() + 0.0,
            gate.width_m,
            gate.height_m
        );
    }
    println!("(alt_m: above home; north/east/down: local NED around home, m)");
    if let Some(png) = png {
        let w = world.as_ref().map(|(_, w)| w);
        view::draw(png, &mission, w, track.as_deref())?;
        println!("wrote {}", png.display());
    } else if track.is_some() {
        // A track without --png is only read (and so checked).
        println!("track: read (give --png FILE to draw it)");
    }
    Ok(())
}
