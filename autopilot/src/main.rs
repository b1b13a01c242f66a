//! `autopilot`: runs an ONNX policy against a vehicle over the MAVLink policy link, or
//! benchmarks its control tick.

use anyhow::{Result, bail};
use autopilot::driver::{self, RunOptions};
use autopilot::link::LinkConfig;
use autopilot::runtime::Policy;
use clap::Parser;
use std::path::PathBuf;
use std::time::Duration;

/// Fly a trained policy (ONNX, policy contract) on a vehicle reached over MAVLink: states in
/// (HIL_STATE_QUATERNION), rotor commands out (HIL_ACTUATOR_CONTROLS).
#[derive(Debug, Parser)]
#[command(name = "autopilot", version)]
struct Cli {
    /// The policy: an ONNX model exported with the policy contract (e.g. policies/uav.onnx).
    #[arg(long, value_name = "FILE.onnx", required_unless_present = "contract")]
    policy: Option<PathBuf>,
    /// The vehicle's policy link, in the mavlink crate's address syntax: udpout:HOST:PORT,
    /// udpin:HOST:PORT, tcpout:HOST:PORT, serial:PATH:BAUD. Given several times, one process
    /// serves several vehicles (link k has system id --sysid + k) with one batched inference
    /// per tick.
    #[arg(long, value_name = "ADDR", default_value = "udpout:127.0.0.1:14540", action = clap::ArgAction::Append)]
    connect: Vec<String>,
    /// Serve N vehicles of `sitl --vehicles N` from one process, batch inference: the links
    /// are the --connect address's port + i for i in 0..N, skipping 14550 as sitl does with
    /// its default --udp (`udpout:127.0.0.1:24600 --vehicles 16` for `sitl --autopilot-port
    /// 24600 --vehicles 16`); system ids --sysid + i.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=255), conflicts_with = "record")]
    vehicles: Option<u16>,
    /// With --vehicles N: the N vehicles share the one --connect link (`sitl --fleet-port`),
    /// one UDP socket for all, their frames sorted by system id and packed several to a
    /// datagram, instead of a port each.
    #[arg(long, requires = "vehicles")]
    shared_link: bool,
    /// Control rate, Hz [default: the model's control_rate_hz].
    #[arg(long, value_name = "HZ")]
    rate: Option<f64>,
    /// Answer every state as it arrives (the vehicle advances only after the answer) instead
    /// of ticking on a fixed-rate timer.
    #[arg(long)]
    lockstep: bool,
    /// The vehicle's MAVLink system id (also ours; our component id is 191).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=255))]
    sysid: u8,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    /// Do not log waiting states to stderr.
    #[arg(long)]
    quiet: bool,
    /// Benchmark the control tick on synthetic states instead of connecting.
    #[arg(long)]
    bench: bool,
    /// With --bench: one tick per control period (the model's control_rate_hz), the thread
    /// asleep in between as in flight, instead of back to back (the hot loop).
    #[arg(long, requires = "bench")]
    bench_paced: bool,
    /// Real time (and --bench-paced): no warm-up inference 200 us before each control slot,
    /// and no waking 400 us before that to wait awake. The warm-up (its output dropped)
    /// brings ONNX Runtime's code and the model's weights back into the caches after the loop
    /// slept, so the slot's inference is not a cold one (70-120 us instead of 6-16 us at 50 Hz
    /// on a 2-core VM).
    #[arg(long)]
    no_warm_up: bool,
    /// Print the policy contract a model must follow (names, shapes, metadata keys) and exit.
    #[arg(long, conflicts_with_all = ["bench", "lockstep", "rate", "duration_s"])]
    contract: bool,
    /// Run the control loop (and the link reader) under SCHED_FIFO at this priority, with
    /// memory locked, as PX4 runs its control tasks; needs CAP_SYS_NICE or root. Refused ->
    /// a warning, and the loop runs at normal priority.
    #[arg(long, value_name = "1-99", value_parser = clap::value_parser!(i32).range(1..=99))]
    rt_priority: Option<i32>,
    /// Write every tick's observation (contract slot names as columns) and action to this CSV
    /// file, to compare what the policy sees in flight with what it saw in training.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "bench")]
    record: Option<PathBuf>,
    /// MAVLink 2 signing on every link: FILE holds the 32-byte secret key as 64 hexadecimal
    /// characters and must be this user's, mode 0600 or stricter (the vehicle's `sitl
    /// --signing-key`). Frames sent are signed; unsigned, wrongly signed, replayed and stale
    /// frames are refused and counted (`signing_refused`).
    #[arg(long, value_name = "FILE", conflicts_with = "bench")]
    signing_key: Option<PathBuf>,
    /// Fly a vehicle whose airframe does not match the model's (or that does not describe
    /// itself), with a warning, instead of refusing it: for experiments. The handshake reads
    /// the vehicle's SYS_AUTOSTART, SIH_* and SIM_GZ_EC_* parameters, its type and its state
    /// rate before the first command.
    #[arg(long, conflicts_with = "bench")]
    allow_mismatch: bool,
    /// The policies directory: served over MAVLink FTP to the ground station (through the
    /// vehicle, component 191) and where a hot swap loads from [default: the directory of
    /// --policy]. Swap: PARAM_EXT_SET AP_POL_NEXT = FILE.onnx, then COMMAND_LONG 31010
    /// (MAV_CMD_USER_1; param1 = 1 with the file's CRC32 in param2 (upper 16 bits) and param3
    /// (lower 16 bits), or 0); examples/upload_policy.py does all of it.
    #[arg(long, value_name = "DIR", conflicts_with = "bench")]
    policies_dir: Option<PathBuf>,
    /// Ticks measured by --bench.
    #[arg(long, value_name = "N", default_value_t = 10_000, requires = "bench")]
    ticks: u64,
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("autopilot: error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let cli = Cli::parse();
    if let Some(r) = cli.rate
        && !(r.is_finite() && r > 0.0 && r <= 10_000.0)
    {
        bail!("--rate {r}: expected a rate in (0, 10000] Hz");
    }
    let duration = match cli.duration_s {
        Some(s) if s.is_finite() && s > 0.0 && s < 1e9 => Some(Duration::from_secs_f64(s)),
        Some(s) => bail!("--duration-s {s}: expected a positive number of seconds"),
        None => None,
    };
    if cli.bench && cli.ticks == 0 {
        bail!("--ticks 0: expected at least 1 tick");
    }
    let Some(policy_path) = cli.policy.clone() else {
        print!("{}", contract_text());
        return Ok(());
    };
    if cli.contract {
        print!("{}", contract_text());
        return Ok(());
    }
    let mut policy = Policy::load(&policy_path)?;
    // After loading (ONNX Runtime's start-up allocations are done), before the link's threads
    // start (they inherit the policy).
    let realtime = match cli.rt_priority {
        None => "normal priority".to_string(),
        Some(p) => match autopilot::realtime::enter(p) {
            Ok(rt) => match rt.memory_locked {
                Ok(()) => format!("SCHED_FIFO {}, memory locked", rt.priority),
                Err(e) => format!("SCHED_FIFO {}, {e}", rt.priority),
            },
            Err(e) => {
                eprintln!("autopilot: warning: --rt-priority: {e}; running at normal priority");
                "normal priority".to_string()
            }
        },
    };
    let meta = policy.metadata().clone();
    if cli.bench {
        let pace = cli.bench_paced.then_some(autopilot::bench::Pace {
            warm_up: !cli.no_warm_up,
        });
        let report = autopilot::bench::bench(&mut policy, cli.ticks, pace)?;
        print!("{}", report.bench_figures());
        return Ok(());
    }
    let connect = if cli.shared_link {
        shared_link(&cli.connect, cli.vehicles)?
    } else {
        links(&cli.connect, cli.vehicles)?
    };
    let signing_key = match &cli.signing_key {
        Some(p) => Some(
            policy_wire::signing::SecretKey::load(p)
                .map_err(|e| anyhow::anyhow!("--signing-key {}: {e}", p.display()))?,
        ),
        None => None,
    };
    let rate_hz = cli.rate.unwrap_or(meta.control_rate_hz);
    let policies_dir = match &cli.policies_dir {
        Some(d) if !d.is_dir() => bail!(
            "--policies-dir {}: not a directory (expected the folder of the policies to serve)",
            d.display()
        ),
        Some(d) => d.clone(),
        None => match policy_path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        },
    };
    let policy_crc32 = std::fs::read(&policy_path)
        .map(|b| mavftp::crc32::update(0, &b))
        .map_err(|e| anyhow::anyhow!("--policy {}: {e}", policy_path.display()))?;
    let name = policy_path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| policy_path.display().to_string());
    eprintln!(
        "autopilot: policy {} (preset {}, trained at {} Hz), {} Hz {}, {}, {realtime}",
        policy_path.display(),
        meta.preset,
        meta.control_rate_hz,
        rate_hz,
        if cli.lockstep {
            "lockstep"
        } else {
            "real time"
        },
        if connect.len() == 1 {
            connect[0].clone()
        } else if cli.shared_link {
            format!("{} vehicles on {}", connect.len(), connect[0])
        } else {
            format!("{} links from {}", connect.len(), connect[0])
        }
    );
    let opts = RunOptions {
        connect,
        link: LinkConfig {
            sysid: cli.sysid,
            rate_hz,
            lockstep: cli.lockstep,
            policy_name: name,
            expect: Some(meta.clone()),
            allow_mismatch: cli.allow_mismatch,
            obs_stack: meta.obs_stack,
        },
        duration,
        verbose: !cli.quiet,
        record: cli.record.clone(),
        signing_key,
        policies_dir: Some(policies_dir),
        policy_crc32,
        warm_up: !cli.no_warm_up,
        shared_link: cli.shared_link,
    };
    let report = driver::run(&mut policy, &opts)?;
    print!("{}", report.figures());
    if report.refused > 0 {
        // As a PX4 module failing its pre-flight check: never commanded; the reason was
        // printed when the handshake decided.
        bail!(
            "{} of {} vehicles refused: their airframe is not the policy's (--allow-mismatch flies anyway)",
            report.refused,
            report.links
        );
    }
    Ok(())
}

/// The GCS port `sitl` skips when it numbers its vehicles' policy ports (its default --udp).
const SITL_GCS_PORT: u16 = 14550;

/// The link addresses: the --connect ones, or with --vehicles N, N ports from the single one.
fn links(connect: &[String], vehicles: Option<u16>) -> Result<Vec<String>> {
    // Port 0 is no port: `udpin:...:0` would listen where no vehicle sends, silently.
    for c in connect {
        if (c.starts_with("udp") || c.starts_with("tcp"))
            && c.rsplit_once(':').is_some_and(|(_, p)| p == "0")
        {
            bail!("--connect {c}: port 0 is not a port (expected 1 to 65535)");
        }
    }
    let Some(n) = vehicles else {
        return Ok(connect.to_vec());
    };
    let [one] = connect else {
        bail!("--vehicles {n}: give one --connect address to number the ports from");
    };
    let Some((head, port)) = one.rsplit_once(':') else {
        bail!("--connect {one}: expected KIND:HOST:PORT");
    };
    let base: u16 = match port.parse() {
        Ok(p) if head.starts_with("udp") || head.starts_with("tcp") => p,
        _ => bail!("--vehicles needs a udp or tcp address with a port, not --connect {one}"),
    };
    let mut out = Vec::with_capacity(n as usize);
    let mut p = u32::from(base);
    while out.len() < n as usize {
        if p == u32::from(SITL_GCS_PORT) && base <= SITL_GCS_PORT {
            p += 1;
            continue;
        }
        if p > u32::from(u16::MAX) {
            bail!("--vehicles {n} from port {base}: runs past port 65535");
        }
        out.push(format!("{head}:{p}"));
        p += 1;
    }
    Ok(out)
}

/// With --shared-link: the one `udpout:` address, once per vehicle (the driver opens it once).
fn shared_link(connect: &[String], vehicles: Option<u16>) -> Result<Vec<String>> {
    let n = vehicles.unwrap_or(1);
    match connect {
        [one] if one.starts_with("udpout:") => {
            links(connect, None)?;
            Ok(vec![one.clone(); usize::from(n)])
        }
        _ => bail!(
            "--shared-link: give one --connect udpout:HOST:PORT (sitl --fleet-port PORT), not {}",
            connect.join(" ")
        ),
    }
}

/// `name: value` lines of the policy contract, for exporters outside this workspace.
fn contract_text() -> String {
    use autopilot::contract::{
        ACT_DIM, CONTRACT_VERSION, INPUT_NAME, MAX_OBS_STACK, OBS_DIM, OUTPUT_NAME, metadata::keys,
        obs_layout,
    };
    format!(
        "contract_version: {CONTRACT_VERSION}\n\
         obs_dim: {OBS_DIM}\n\
         act_dim: {ACT_DIM}\n\
         input: {INPUT_NAME} float32 [N, obs_stack * {OBS_DIM}] (obs_stack 1 in version 1)\n\
         obs_stack: 1 to {MAX_OBS_STACK} observations, oldest first (key `{}`, version 2 only)\n\
         output: {OUTPUT_NAME} float32 [N, {ACT_DIM}]\n\
         metadata_keys: {}\n\
         optional_metadata_keys: {}\n\
         obs_layout: {}\n\
         mavlink_component: 191\n\
         swap_command: {} (MAV_CMD_USER_1: param1 0, or 1 with the file's CRC32 in param2 (upper 16 bits) and param3 (lower 16 bits))\n\
         swap_file_param: {} (PARAM_EXT_SET, MAV_PARAM_EXT_TYPE_CUSTOM, a file name of --policies-dir)\n\
         active_policy_param: {} (PARAM_EXT, read-only)\n\
         params: AP_RATE_HZ,AP_LOCKSTEP,AP_FAULT_RUN,AP_STALE_MS,AP_POL_CRC,AP_POL_SWAPS (read-only)\n",
        keys::OBS_STACK,
        keys::ALL.join(","),
        keys::OPTIONAL.join(","),
        obs_layout(),
        autopilot::component::SWAP_COMMAND as u32,
        autopilot::component::PARAM_POLICY_NEXT,
        autopilot::component::PARAM_POLICY,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicles_number_the_ports_as_sitl_does() {
        let one = vec!["udpout:127.0.0.1:24600".to_string()];
        assert_eq!(links(&one, None).unwrap(), one);
        assert_eq!(
            links(&one, Some(3)).unwrap(),
            [
                "udpout:127.0.0.1:24600",
                "udpout:127.0.0.1:24601",
                "udpout:127.0.0.1:24602"
            ]
        );
        // sitl's vehicle i listens on 14540 + i, skipping its GCS port 14550.
        let px4 = vec!["udpout:127.0.0.1:14548".to_string()];
        let got = links(&px4, Some(4)).unwrap();
        assert_eq!(got[1], "udpout:127.0.0.1:14549");
        assert_eq!(got[2], "udpout:127.0.0.1:14551");
        assert_eq!(got[3], "udpout:127.0.0.1:14552");
    }

    #[test]
    fn vehicles_refuses_what_it_cannot_number() {
        let two = vec![
            "udpout:127.0.0.1:1".to_string(),
            "udpout:127.0.0.1:2".to_string(),
        ];
        let e = links(&two, Some(2)).unwrap_err().to_string();
        assert!(e.contains("one --connect"), "{e}");
        let serial = vec!["serial:/dev/ttyACM0:921600".to_string()];
        let e = links(&serial, Some(2)).unwrap_err().to_string();
        assert!(e.contains("udp or tcp"), "{e}");
        let high = vec!["udpout:127.0.0.1:65535".to_string()];
        let e = links(&high, Some(2)).unwrap_err().to_string();
        assert!(e.contains("65535"), "{e}");
    }

    #[test]
    fn a_shared_link_is_one_udpout_address_for_every_vehicle() {
        let one = vec!["udpout:127.0.0.1:24600".to_string()];
        assert_eq!(shared_link(&one, Some(3)).unwrap(), vec![one[0].clone(); 3]);
        let tcp = vec!["tcpout:127.0.0.1:5760".to_string()];
        let e = shared_link(&tcp, Some(3)).unwrap_err().to_string();
        assert!(e.contains("udpout"), "{e}");
        let zero = vec!["udpout:127.0.0.1:0".to_string()];
        assert!(shared_link(&zero, Some(3)).is_err());
        let two = vec![one[0].clone(), "udpout:127.0.0.1:24601".to_string()];
        assert!(shared_link(&two, Some(2)).is_err());
    }
}
