//! The thin tokio driver of `sitl`: sockets, clocks and the telemetry log around the sans-IO
//! [`Vehicle`]s. It only moves bytes and time; every protocol decision is the vehicle's.
//!
//! Links, as PX4 SITL has them (PX4 `ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink`):
//! vehicle `i` (0-based) has its GCS socket on `--gcs-bind`:(18570 + i) (127.0.0.1 unless asked;
//! an ephemeral port when that one is taken) sending to `--gcs-partner`:`--udp` (127.0.0.1
//! unless asked) and answering every peer that talks to it (only loopback peers while bound to
//! loopback), and its policy socket on 127.0.0.1:(`--autopilot-port` + i) (skipping the GCS
//! port, see [`policy_port`]), answering the autopilot that talks to it. The policy link stays
//! on loopback: it commands the motors.
//!
//! With `--fleet-port PORT` the vehicles share ONE policy socket instead, 127.0.0.1:PORT, for
//! an autopilot that flies them all (`autopilot --shared-link`): inbound frames go to the
//! vehicle of their source system id, and each turn's outbound frames of every vehicle are
//! packed into as few datagrams as fit (`policy_wire::fleet`). Each vehicle still binds its
//! policy link to the autopilot that first talked to it, by address and ids.

use std::io::Write;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use rayon::prelude::*;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

use crate::physics::{FixedStep, Quadcopter};
use crate::vehicle::{Link, Vehicle};

mod report;
mod send;

pub use report::report;
use report::{LoopTimes, Part};
pub use send::MAX_POLICY_DATAGRAM;
use send::{Outbox, flush, write_tlog};

/// How the simulation is paced against the wall clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Simulation time runs `speed` times as fast as wall time (1 = real time).
    Speed(f64),
    /// As fast as the autopilots answer (or as fast as possible without one), and with
    /// `max_speed` never faster than that many times the wall clock: PX4's lockstep SITL runs
    /// so, at its speed factor (`PX4_SIM_SPEED_FACTOR`, `Tools/simulation/sitl_run.sh`), which
    /// gives a ground station time to act in the middle of a lockstep flight.
    Lockstep { max_speed: Option<f64> },
}

/// What the driver needs besides the vehicles.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    pub gcs_port: u16,
    /// The address the GCS sockets bind (`--gcs-bind`): loopback by default; another address
    /// (`0.0.0.0` for all) lets a ground station on another host (a VM, a container's host)
    /// connect, as PX4 SITL's MAVLink instances bind any address.
    pub gcs_bind: IpAddr,
    /// Where the GCS link sends before a ground station has talked (`--gcs-partner`): PX4's
    /// `mavlink start -t <partner IP>` (`src/modules/mavlink/mavlink_main.cpp`).
    pub gcs_partner: IpAddr,
    pub autopilot_port: u16,
    /// One policy socket for every vehicle on 127.0.0.1:PORT (`--fleet-port`) instead of one
    /// each from `autopilot_port`.
    pub fleet_port: Option<u16>,
    pub pacing: Pacing,
    pub tlog: Option<PathBuf>,
    /// Stop after this much simulation time.
    pub duration_s: Option<f64>,
    /// Stop when every vehicle has finished its mission (or crashed).
    pub exit_when_done: bool,
}

/// The policy port of vehicle `i`: `base + i`, skipping the GCS port (PX4's 14540 + i would
/// reach 14550, the ground station's, from the 11th vehicle on; the paper flies 16).
pub fn policy_port(base: u16, gcs_port: u16, i: usize) -> Option<u16> {
    let i = u16::try_from(i).ok()?;
    let p = base.checked_add(i)?;
    if base <= gcs_port && p >= gcs_port {
        p.checked_add(1)
    } else {
        Some(p)
    }
}

/// The GCS port vehicle `i` binds if it is free: PX4 SITL's `udp_gcs_port_local`, 18570 + i
/// (`ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink`); 255 vehicles end at 18824.
pub fn gcs_port_of(i: usize) -> u16 {
    u16::try_from(18_570 + i).unwrap_or(0)
}

struct Inbound {
    /// The vehicle whose socket it came on; None: the shared fleet socket.
    vehicle: Option<usize>,
    link: Link,
    from: SocketAddr,
    bytes: Vec<u8>,
}

/// Most ground-station peers answered at once (design choice: QGroundControl, MAVProxy,
/// MAVSDK and a few scripts; PX4 answers one partner per MAVLink instance).
pub const MAX_GCS_PEERS: usize = 8;
/// A peer not heard for this long is no longer sent to, us (design choice: PX4's default
/// COM_DL_LOSS_T, after which the vehicle counts the ground station as lost).
pub const GCS_PEER_TIMEOUT_US: u64 = 10_000_000;

/// Where the GCS link sends: the configured partner (always, as PX4's `-t` partner), and the
/// peers that talked to it, at most [`MAX_GCS_PEERS`], each until it has been silent for
/// [`GCS_PEER_TIMEOUT_US`]. The list no longer grows with every one-shot sender (issue 16:
/// 8,000 of them made 300 k datagrams a second go out).
#[derive(Debug, Clone)]
pub struct GcsPeers {
    partner: SocketAddr,
    /// Peers and the wall time each was last heard, us.
    heard: Vec<(SocketAddr, u64)>,
}

impl GcsPeers {
    pub fn new(partner: SocketAddr) -> GcsPeers {
        GcsPeers {
            partner,
            heard: Vec::new(),
        }
    }

    /// `from` talked at `now_us`. A new peer beyond the limit replaces the one heard longest ago.
    pub fn heard(&mut self, from: SocketAddr, now_us: u64) {
        if from == self.partner {
            return;
        }
        if let Some(p) = self.heard.iter_mut().find(|(a, _)| *a == from) {
            p.1 = now_us;
            return;
        }
        if self.heard.len() >= MAX_GCS_PEERS
            && let Some(oldest) = (0..self.heard.len()).min_by_key(|&i| self.heard[i].1)
        {
            self.heard.swap_remove(oldest);
        }
        self.heard.push((from, now_us));
    }

    /// The addresses to send to at `now_us`: the partner, then the peers heard recently.
    pub fn targets(&self, now_us: u64) -> impl Iterator<Item = SocketAddr> + '_ {
        std::iter::once(self.partner).chain(
            self.heard
                .iter()
                .filter(move |(_, t)| now_us.saturating_sub(*t) <= GCS_PEER_TIMEOUT_US)
                .map(|(a, _)| *a),
        )
    }
}

struct Sockets {
    gcs: Arc<UdpSocket>,
    /// The vehicle's own policy socket; None with a shared fleet socket ([`Fleet`]).
    policy: Option<Arc<UdpSocket>>,
    gcs_peers: GcsPeers,
    /// The GCS socket is bound beyond loopback: peers from other hosts are answered.
    gcs_open: bool,
    policy_peer: Option<SocketAddr>,
}

/// Runs until Ctrl-C, SIGTERM or the configured duration; returns the exit report lines.
pub async fn run(mut vehicles: Vec<Vehicle>, cfg: DriverConfig) -> anyhow::Result<Vec<String>> {
    let (tx, mut rx) = mpsc::unbounded_channel::<Inbound>();
    let (mut socks, mut fleet) = bind_links(&vehicles, &cfg, tx).await?;
    // Every socket is bound: what a script waits for before it starts the autopilots (one
    // started earlier has its first datagrams refused and asks again only 100 ms later).
    eprintln!("sitl: links bound, running");

    let mut tlog = match &cfg.tlog {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };

    // What `flush` keeps from turn to turn.
    let mut outbox = Outbox::default();
    let start = Instant::now();
    let epoch_us = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    let step_us = vehicles.first().map(|v| v.step_us()).unwrap_or(1000);
    // Bodies never change after the vehicles are built: whether the fleet's physics can be
    // batched is decided once.
    let body = shared_body(&vehicles);
    let end_sim_us = cfg.duration_s.map(|s| (s * 1e6) as u64);
    // SIGINT/SIGTERM set the flag and wake the wait. The flag is what a busy loop (lockstep
    // vehicles that can always step, which never reach the wait) sees: it stops within one
    // chunk of steps, with its figures and a flushed `.tlog`.
    let stopping = Arc::new(AtomicBool::new(false));
    let woken = Arc::new(tokio::sync::Notify::new());
    {
        let signal = shutdown_signal();
        let (stopping, woken) = (stopping.clone(), woken.clone());
        tokio::spawn(async move {
            signal.await;
            stopping.store(true, Ordering::SeqCst);
            woken.notify_one();
        });
    }

    let mut times = LoopTimes::default();
    loop {
        if stopping.load(Ordering::SeqCst) {
            break;
        }
        let wall_us = start.elapsed().as_micros() as u64;

        // Inbound.
        while let Ok(m) = rx.try_recv() {
            inbound(
                &mut vehicles,
                &mut socks,
                &mut fleet,
                &mut tlog,
                epoch_us,
                wall_us,
                m,
            );
        }

        // Physics.
        let t = Instant::now();
        step_vehicles(
            &mut vehicles,
            body.as_ref(),
            cfg.pacing,
            wall_us,
            step_us,
            end_sim_us,
        );
        if times.started.is_none() && vehicles.iter().any(|v| v.sim_us() > 0) {
            times.started = Some(t - start);
        }
        times.count(Part::Stepping, t.elapsed());
        for v in vehicles.iter_mut() {
            v.handle_wall_time(wall_us);
        }
        let t = Instant::now();
        flush(
            &mut vehicles,
            &socks,
            fleet.as_mut(),
            &mut tlog,
            epoch_us,
            wall_us,
            &mut outbox,
        );
        times.count(Part::Sending, t.elapsed());

        if let Some(e) = end_sim_us
            && vehicles.iter().all(|v| v.sim_us() >= e)
        {
            break;
        }
        if cfg.exit_when_done && vehicles.iter().all(|v| v.finished()) {
            break;
        }

        // Wait: for a datagram, the next wall deadline or the next physics step.
        let (busy, until) = next_wake(&mut vehicles, cfg.pacing, wall_us);
        if busy {
            tokio::task::yield_now().await;
            continue;
        }
        let sleep = Duration::from_micros((until - wall_us).min(50_000));
        let waiting = Instant::now();
        tokio::select! {
            biased;
            _ = woken.notified() => break,
            m = rx.recv() => {
                times.count(Part::Waiting, waiting.elapsed());
                match m {
                    Some(m) => {
                        let now = start.elapsed().as_micros() as u64;
                        inbound(&mut vehicles, &mut socks, &mut fleet, &mut tlog, epoch_us, now, m);
                    }
                    None => break,
                }
            }
            _ = tokio::time::sleep(sleep) => times.count(Part::Waiting, waiting.elapsed()),
        }
    }

    if let Some(t) = tlog.as_mut() {
        t.flush().ok();
    }
    let wall = start.elapsed();
    let mut lines = report(&vehicles, wall.as_secs_f64());
    // After `realtime_factor`, the figure they explain.
    let at = lines
        .iter()
        .position(|l| l.starts_with("realtime_factor:"))
        .map_or(lines.len(), |i| i + 1);
    lines.splice(at..at, times.lines(wall));
    if let Some(f) = &fleet {
        lines.extend(f.stats.lines());
    }
    Ok(lines)
}

/// The policy socket a fleet shares (`--fleet-port`) and what it needs to sort frames.
struct Fleet {
    socket: Arc<UdpSocket>,
    /// `by_sysid[s]`: the vehicle of system id s.
    by_sysid: Vec<Option<usize>>,
    /// The datagram being packed, and the autopilot it goes to.
    out: Vec<u8>,
    out_peer: Option<SocketAddr>,
    stats: FleetStats,
}

/// Counters of the shared fleet socket (the vehicles count their frames as on their own links).
#[derive(Debug, Clone, Copy, Default)]
struct FleetStats {
    datagrams_received: u64,
    datagrams_sent: u64,
    /// Frames from a system id that is none of the fleet's vehicles.
    foreign_frames: u64,
    /// Datagrams with bytes that do not start a frame (the rest of it is dropped).
    malformed_datagrams: u64,
}

impl FleetStats {
    fn lines(&self) -> Vec<String> {
        vec![
            format!("fleet_datagrams_received: {}", self.datagrams_received),
            format!("fleet_datagrams_sent: {}", self.datagrams_sent),
            format!("fleet_foreign_frames: {}", self.foreign_frames),
            format!("fleet_malformed_datagrams: {}", self.malformed_datagrams),
        ]
    }
}

impl Fleet {
    /// Sends the packed datagram, if any.
    fn send_packed(&mut self) {
        if let (false, Some(p)) = (self.out.is_empty(), self.out_peer)
            && self.socket.try_send_to(&self.out, p).is_ok()
        {
            self.stats.datagrams_sent += 1;
        }
        self.out.clear();
    }

    /// Packs `frame` for `peer`, sending first what was packed for another peer or what the
    /// frame would take past the bound.
    fn pack(&mut self, peer: SocketAddr, frame: &[u8]) {
        if self.out_peer != Some(peer) {
            self.send_packed();
            self.out_peer = Some(peer);
        }
        let (socket, stats) = (&self.socket, &mut self.stats);
        policy_wire::fleet::pack(&mut self.out, frame, |d| {
            if socket.try_send_to(d, peer).is_ok() {
                stats.datagrams_sent += 1;
            }
        });
    }
}

/// Hands a datagram to its vehicle; one from the fleet socket is cut into runs of frames of one
/// source system, each handed to that system's vehicle as if it came on its own link.
fn inbound(
    vehicles: &mut [Vehicle],
    socks: &mut [Sockets],
    fleet: &mut Option<Fleet>,
    tlog: &mut Option<std::io::BufWriter<std::fs::File>>,
    epoch_us: u64,
    wall_us: u64,
    m: Inbound,
) {
    if let Some(i) = m.vehicle {
        deliver(
            vehicles, socks, tlog, epoch_us, wall_us, i, m.link, m.from, &m.bytes,
        );
        return;
    }
    let Some(f) = fleet.as_mut() else {
        return;
    };
    f.stats.datagrams_received += 1;
    let b = &m.bytes[..];
    let mut at = 0;
    while at < b.len() {
        let Some((n, sys, _)) = policy_wire::fleet::frame_at(&b[at..]) else {
            f.stats.malformed_datagrams += 1;
            return;
        };
        let start = at;
        at += n;
        let mut frames = 1;
        // The frames of one system that follow go with it.
        while let Some((n, s, _)) = policy_wire::fleet::frame_at(&b[at..])
            && s == sys
        {
            at += n;
            frames += 1;
        }
        match f.by_sysid[usize::from(sys)] {
            Some(i) => deliver(
                vehicles,
                socks,
                tlog,
                epoch_us,
                wall_us,
                i,
                Link::Policy,
                m.from,
                &b[start..at],
            ),
            None => f.stats.foreign_frames += frames,
        }
    }
}

/// Binds each vehicle's two sockets and spawns their receivers, which forward every datagram
/// to `tx`.
async fn bind_links(
    vehicles: &[Vehicle],
    cfg: &DriverConfig,
    tx: mpsc::UnboundedSender<Inbound>,
) -> anyhow::Result<(Vec<Sockets>, Option<Fleet>)> {
    let fleet = match cfg.fleet_port {
        Some(port) => {
            let socket = Arc::new(
                UdpSocket::bind(("127.0.0.1", port))
                    .await
                    .with_context(|| format!("cannot bind the fleet link 127.0.0.1:{port}"))?,
            );
            spawn_receiver(socket.clone(), None, Link::Policy, tx.clone());
            let mut by_sysid = vec![None; 256];
            for (i, v) in vehicles.iter().enumerate() {
                by_sysid[usize::from(v.sysid())] = Some(i);
            }
            Some(Fleet {
                socket,
                by_sysid,
                out: Vec::with_capacity(policy_wire::fleet::MAX_FLEET_DATAGRAM),
                out_peer: None,
                stats: FleetStats::default(),
            })
        }
        None => None,
    };
    // The policy sockets first: their ports are the layout the autopilot numbers by
    // (`autopilot --vehicles N`), while a GCS socket whose 18570 + i is taken (by another
    // vehicle's policy port of a base near 18570, or another program) takes an ephemeral one.
    let mut policies = Vec::with_capacity(vehicles.len());
    for (i, v) in vehicles.iter().enumerate() {
        if fleet.is_some() {
            policies.push(None);
            continue;
        }
        let pport =
            policy_port(cfg.autopilot_port, cfg.gcs_port, i).context("policy port overflow")?;
        let policy = UdpSocket::bind(("127.0.0.1", pport))
            .await
            .with_context(|| {
                format!(
                    "vehicle {}: cannot bind the policy link 127.0.0.1:{pport}",
                    v.sysid()
                )
            })?;
        policies.push(Some(Arc::new(policy)));
    }
    let mut socks = Vec::with_capacity(vehicles.len());
    for (i, policy) in policies.into_iter().enumerate() {
        let gcs = match UdpSocket::bind((cfg.gcs_bind, gcs_port_of(i))).await {
            Ok(s) => s,
            Err(_) => UdpSocket::bind((cfg.gcs_bind, 0))
                .await
                .with_context(|| format!("cannot bind the GCS link on {}", cfg.gcs_bind))?,
        };
        let gcs = Arc::new(gcs);
        spawn_receiver(gcs.clone(), Some(i), Link::Gcs, tx.clone());
        if let Some(p) = &policy {
            spawn_receiver(p.clone(), Some(i), Link::Policy, tx.clone());
        }
        socks.push(Sockets {
            gcs,
            policy,
            gcs_peers: GcsPeers::new(SocketAddr::new(cfg.gcs_partner, cfg.gcs_port)),
            gcs_open: !cfg.gcs_bind.is_loopback(),
            policy_peer: None,
        });
    }
    Ok((socks, fleet))
}

/// Forwards every datagram of `sock` to `tx`, as from `vehicle`'s `link` (None: the fleet's).
fn spawn_receiver(
    sock: Arc<UdpSocket>,
    vehicle: Option<usize>,
    link: Link,
    tx: mpsc::UnboundedSender<Inbound>,
) {
    tokio::spawn(async move {
        let mut buf = vec![0u8; 65_536];
        loop {
            match sock.recv_from(&mut buf).await {
                Ok((n, from)) => {
                    let m = Inbound {
                        vehicle,
                        link,
                        from,
                        bytes: buf[..n].to_vec(),
                    };
                    if tx.send(m).is_err() {
                        break;
                    }
                }
                // ICMP port unreachable from a peer that went away: keep listening.
                Err(_) => tokio::time::sleep(Duration::from_millis(1)).await,
            }
        }
    });
}

/// The body and step every vehicle of a fleet shares (`Quadcopter: PartialEq`), with which
/// [`step_vehicles`] steps their physics in batches; None for one vehicle, or bodies that
/// differ.
fn shared_body(vehicles: &[Vehicle]) -> Option<(Quadcopter, FixedStep)> {
    let (first, rest) = vehicles.split_first()?;
    let body = first.physics();
    (!rest.is_empty() && rest.iter().all(|v| v.physics() == body))
        .then(|| (body.0.clone(), *body.1))
}

/// Advances every vehicle by up to one chunk of steps, as far as the pacing, the duration and
/// lockstep let it. With `body` (every vehicle's, [`shared_body`]) their physics is stepped in
/// batches.
fn step_vehicles(
    vehicles: &mut [Vehicle],
    body: Option<&(Quadcopter, FixedStep)>,
    pacing: Pacing,
    wall_us: u64,
    step_us: u64,
    end_sim_us: Option<u64>,
) {
    let target = match pacing {
        Pacing::Speed(s) | Pacing::Lockstep { max_speed: Some(s) } => {
            Some((wall_us as f64 * s) as u64)
        }
        Pacing::Lockstep { max_speed: None } => None,
    };
    // At most 20 ms of simulation per vehicle per turn (100 ms when running free in
    // lockstep without autopilots), so that the links stay served.
    let chunk_us = match pacing {
        Pacing::Lockstep { max_speed: None } => 100_000,
        Pacing::Lockstep { .. } | Pacing::Speed(_) => 20_000,
    };
    let max_steps = (chunk_us / step_us).max(1) as usize;
    let may_step = |v: &mut Vehicle| {
        target.is_none_or(|t| v.sim_us() + v.step_us() <= t)
            && end_sim_us.is_none_or(|e| v.sim_us() < e)
            && v.can_step(wall_us)
    };
    let step_all = |v: &mut Vehicle| {
        for _ in 0..max_steps {
            if !may_step(v) {
                break;
            }
            v.step();
        }
    };
    let Some((quad, fixed)) = body else {
        if vehicles.len() > 1 {
            vehicles.par_iter_mut().for_each(step_all);
        } else {
            vehicles.iter_mut().for_each(step_all);
        }
        return;
    };
    // One body for all: the physics of each group's vehicles is stepped together, four
    // vehicles side by side (`Quadcopter::step_slots`, the same bits as one at a time). perf of
    // a 255-vehicle fleet: the one-vehicle RK4 step was a third of the time.
    // Groups small enough for every thread to get several (a fleet of 16 in one group ran on
    // one core: 324x -> 274x), large enough for the lanes.
    let size = (vehicles.len() / (4 * rayon::current_num_threads())).clamp(4, BATCH_GROUP);
    vehicles
        .par_chunks_mut(size)
        .for_each(|group| step_group(group, quad, fixed, max_steps, &may_step));
}

/// The most vehicles of one [`step_vehicles`] task whose physics is stepped together.
const BATCH_GROUP: usize = 16;

/// Up to `max_steps` steps of each vehicle of `group` (all with the body `quad` and the step
/// `fixed`), as far as `may_step` lets each: the vehicles in step, their physics in one batch
/// per step. A vehicle that may not step stays out for the rest of the turn, as it would
/// stepping alone.
fn step_group(
    group: &mut [Vehicle],
    quad: &Quadcopter,
    fixed: &FixedStep,
    max_steps: usize,
    may_step: &(impl Fn(&mut Vehicle) -> bool + Sync),
) {
    let mut out = [false; BATCH_GROUP];
    let mut members = [0usize; BATCH_GROUP];
    let mut cmds = [[0.0f64; 4]; BATCH_GROUP];
    for _ in 0..max_steps {
        let mut n = 0;
        for (i, v) in group.iter_mut().enumerate() {
            if out[i] {
                continue;
            }
            if !may_step(v) {
                out[i] = true;
                continue;
            }
            members[n] = i;
            cmds[n] = v.step_begin();
            n += 1;
        }
        if n == 0 {
            return;
        }
        quad.step_slots(
            &mut Members {
                group: &mut *group,
                members: &members[..n],
            },
            &cmds[..n],
            fixed,
        );
        for &i in &members[..n] {
            group[i].step_end();
        }
    }
}

/// The states of a group's vehicles in step, for the batched physics.
struct Members<'a> {
    group: &'a mut [Vehicle],
    members: &'a [usize],
}

impl crate::physics::StateSlots for Members<'_> {
    fn slots(&self) -> usize {
        self.members.len()
    }
    fn slot(&mut self, i: usize) -> &mut crate::physics::State {
        self.group[self.members[i]].state_mut()
    }
}

/// Whether a lockstep vehicle can step at once, and the wall time of the next work.
fn next_wake(vehicles: &mut [Vehicle], pacing: Pacing, wall_us: u64) -> (bool, u64) {
    let busy = match pacing {
        Pacing::Lockstep { max_speed: None } => vehicles.iter_mut().any(|v| v.can_step(wall_us)),
        Pacing::Lockstep { max_speed: Some(s) } => {
            let target = (wall_us as f64 * s) as u64;
            vehicles
                .iter_mut()
                .any(|v| v.sim_us() + v.step_us() <= target && v.can_step(wall_us))
        }
        Pacing::Speed(_) => false,
    };
    let wall_next = vehicles
        .iter()
        .map(|v| v.next_wall_deadline_us())
        .min()
        .unwrap_or(u64::MAX);
    let phys_next = match pacing {
        Pacing::Speed(s) | Pacing::Lockstep { max_speed: Some(s) } => {
            let next_sim = vehicles
                .iter()
                .map(|v| v.sim_us() + v.step_us())
                .min()
                .unwrap_or(0);
            (next_sim as f64 / s) as u64
        }
        Pacing::Lockstep { max_speed: None } => wall_us + 1000,
    };
    let until = wall_next.min(phys_next).max(wall_us);
    (busy, until)
}

// The datagram's parts, as `Inbound` has them, borrowed (a fleet datagram is handed on in runs).
#[allow(clippy::too_many_arguments)]
fn deliver(
    vehicles: &mut [Vehicle],
    socks: &mut [Sockets],
    tlog: &mut Option<std::io::BufWriter<std::fs::File>>,
    epoch_us: u64,
    wall_us: u64,
    vehicle: usize,
    link: Link,
    from: SocketAddr,
    bytes: &[u8],
) {
    let s = &mut socks[vehicle];
    match link {
        Link::Gcs => {
            // Bound to loopback (the default), only loopback peers; bound wider by the
            // operator (`--gcs-bind`), any peer that talks is answered, as PX4 SITL does.
            if !from.ip().is_loopback() && !s.gcs_open {
                return;
            }
        }
        Link::Policy => {}
    }
    let v = &mut vehicles[vehicle];
    let refused = v.signing_refused(Link::Gcs).total();
    let raws = v.handle_datagram_from(link, from, wall_us, bytes);
    // A sender whose every frame the signing checks refused is no ground station: it is not
    // answered, and cannot push one out of the bounded peer list (the peer heard longest ago
    // goes), as nine unsigned senders did to a signed ground station.
    let all_refused = raws.is_empty() && v.signing_refused(Link::Gcs).total() > refused;
    if link == Link::Gcs && !all_refused {
        s.gcs_peers.heard(from, wall_us);
    }
    // Answer only the autopilot the vehicle bound its policy link to.
    s.policy_peer = v.policy_peer();
    if link == Link::Gcs
        && let Some(t) = tlog.as_mut()
    {
        for r in raws {
            write_tlog(t, epoch_us + wall_us, &r);
        }
    }
}

/// SIGINT (Ctrl-C) and SIGTERM, registered when this is called, before the run loop sends its
/// first datagram: a client that has heard from the vehicle can stop it with its exit report
/// at once (the handlers of an `async fn` would only be installed on its first poll).
fn shutdown_signal() -> impl std::future::Future<Output = ()> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let int = signal(SignalKind::interrupt());
        let term = signal(SignalKind::terminate());
        async move {
            match (int, term) {
                (Ok(mut int), Ok(mut term)) => {
                    tokio::select! {
                        _ = int.recv() => {}
                        _ = term.recv() => {}
                    }
                }
                (Ok(mut int), Err(_)) => {
                    int.recv().await;
                }
                _ => {
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        }
    }
    #[cfg(not(unix))]
    {
        async {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gcs_peers_are_bounded_and_expire_but_the_partner_stays() {
        let addr = |p: u16| SocketAddr::from(([127, 0, 0, 1], p));
        let mut peers = GcsPeers::new(addr(14550));
        // 8,000 one-shot senders: at most MAX_GCS_PEERS (and the partner) are sent to.
        for k in 0..8000u16 {
            peers.heard(addr(20000 + k), u64::from(k));
        }
        let now: Vec<_> = peers.targets(8000).collect();
        assert_eq!(now.len(), 1 + MAX_GCS_PEERS);
        assert_eq!(now[0], addr(14550));
        // The most recent ones are kept.
        assert!(now.contains(&addr(20000 + 7999)));
        // A peer that keeps talking stays; silent ones expire; the partner never does.
        peers.heard(addr(20000 + 7999), 8000 + GCS_PEER_TIMEOUT_US);
        let later: Vec<_> = peers.targets(8001 + GCS_PEER_TIMEOUT_US).collect();
        assert_eq!(later, vec![addr(14550), addr(20000 + 7999)]);
        // The partner talking is not a second entry.
        peers.heard(addr(14550), 9000);
        assert_eq!(peers.targets(9000).filter(|a| *a == addr(14550)).count(), 1);
    }

    /// A lockstep fleet of `n` on the default open mission, armed and started, with noise.
    fn fleet(n: usize) -> Vec<Vehicle> {
        use mission::{PX4_SITL_HOME, World, WorldKind};
        let world = World::generate(WorldKind::Open, 1);
        let mission = world.default_mission().unwrap();
        let pads = crate::fleet::start_positions(&world, n).unwrap();
        let preset = crate::physics::Preset::load(crate::physics::DEFAULT_PRESET).unwrap();
        pads.iter()
            .enumerate()
            .map(|(i, pad)| {
                let mut c = crate::vehicle::Config::new(
                    u8::try_from(1 + i).unwrap(),
                    preset.clone(),
                    world.clone(),
                    PX4_SITL_HOME,
                );
                c.start_ned_m = *pad;
                c.seed = 1000 + i as u64;
                c.mission = Some(mission.clone());
                c.lockstep = true;
                let mut v = Vehicle::new(c);
                v.arm_and_start_mission().unwrap();
                v
            })
            .collect()
    }

    /// A fleet's flush from its threads sends what one after the other sends: every vehicle's
    /// ground-station frames, each in its own datagram from its own socket, in its order.
    #[test]
    fn a_fleet_flushed_in_parallel_sends_what_one_after_the_other_sends() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let n = send::PARALLEL_FLUSH_MIN;
            // Per vehicle (by the source port), the message ids of the datagrams `flush` sends.
            async fn sent(n: usize, parallel: bool) -> Vec<Vec<u32>> {
                // A ground station per vehicle (one would overflow its socket's buffer): loopback
                // delivers a datagram into the receiver's queue before the send returns.
                let stations: Vec<_> = (0..n)
                    .map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap())
                    .collect();
                let mut vehicles = fleet(n);
                let mut socks = Vec::new();
                for station in &stations {
                    let gcs = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
                    gcs.writable().await.unwrap();
                    socks.push(Sockets {
                        gcs,
                        policy: None,
                        gcs_peers: GcsPeers::new(station.local_addr().unwrap()),
                        gcs_open: false,
                        policy_peer: None,
                    });
                }
                let mut out = Outbox::default();
                let mut tlog = None;
                for k in 0..3u64 {
                    let wall_us = 1_000_000 * k;
                    for v in vehicles.iter_mut() {
                        for _ in 0..20 {
                            v.step();
                        }
                        v.handle_wall_time(wall_us);
                    }
                    send::flush_with(
                        &mut vehicles,
                        &socks,
                        None,
                        &mut tlog,
                        0,
                        wall_us,
                        &mut out,
                        parallel,
                    );
                }
                let mut buf = [0u8; 2048];
                let mut ids = vec![Vec::new(); n];
                for (station, ids) in stations.iter().zip(ids.iter_mut()) {
                    station.set_nonblocking(true).unwrap();
                    while let Ok(len) = station.recv(&mut buf) {
                        let (_, id, _, _) = policy_wire::checksum::check(&buf[..len]).unwrap();
                        ids.push(id);
                    }
                }
                ids
            }
            let parallel = sent(n, true).await;
            let serial = sent(n, false).await;
            assert!(parallel.iter().all(|v| !v.is_empty()), "{parallel:?}");
            assert_eq!(parallel, serial);
        });
    }

    fn bits(s: &crate::physics::State) -> Vec<u64> {
        let mut b: Vec<u64> = s
            .pos_ned_m
            .iter()
            .chain(s.vel_ned_m_s.iter())
            .map(|x| x.to_bits())
            .collect();
        b.extend(
            s.att
                .coords
                .iter()
                .chain(s.omega_frd_rad_s.iter())
                .map(|x| x.to_bits()),
        );
        b.extend(s.rotor_speed_rad_s.iter().map(|x| x.to_bits()));
        b.push(u64::from(s.on_ground));
        b.push(s.touchdown_speed_m_s.to_bits());
        b
    }

    #[test]
    fn a_fleet_stepped_in_batches_is_each_vehicle_stepped_alone_to_the_bit() {
        // 21 vehicles: a full group of 16 and one of 5 (the batch's lanes, four at a time, and
        // a remainder), on the ground then climbing (the batch steps vehicles on the ground one
        // at a time).
        let mut batched = fleet(21);
        let mut alone = fleet(21);
        let pacing = Pacing::Lockstep { max_speed: None };
        let body = shared_body(&batched);
        assert!(body.is_some(), "one body for the whole fleet");
        let mut turns = 0;
        while batched[0].sim_us() < 20_000_000 {
            let wall = batched[0].sim_us();
            step_vehicles(
                &mut batched,
                body.as_ref(),
                pacing,
                wall,
                1000,
                Some(20_000_000),
            );
            for v in &mut alone {
                while v.sim_us() < batched[0].sim_us() {
                    v.step();
                }
            }
            turns += 1;
        }
        assert!(turns > 100, "{turns} turns");
        for (i, (a, b)) in batched.iter().zip(&alone).enumerate() {
            assert_eq!(a.sim_us(), b.sim_us(), "vehicle {i}");
            assert_eq!(bits(a.state()), bits(b.state()), "vehicle {i}");
            assert!(a.state().pos_ned_m.z < -1.0, "vehicle {i} is flying");
        }
    }

    #[test]
    fn policy_ports_skip_the_gcs_port() {
        let ports: Vec<u16> = (0..16)
            .map(|i| policy_port(14540, 14550, i).unwrap())
            .collect();
        assert_eq!(ports[..10], (14540..14550).collect::<Vec<_>>()[..]);
        assert_eq!(ports[10..], (14551..14557).collect::<Vec<_>>()[..]);
        assert!(!ports.contains(&14550));
        // A base above the GCS port is not shifted.
        assert_eq!(policy_port(15000, 14550, 3), Some(15003));
        assert_eq!(policy_port(65535, 14550, 1), None);
    }
}
