//! The thin driver around [`PolicyLink`]: a MAVLink connection per vehicle (the mavlink
//! crate's address syntax), one loop that moves messages and time into the links and their
//! commands out, Ctrl-C, and the latency figures. When to run a batch, and for whom, is the
//! [`Scheduler`]'s decision; the driver passes it the time. How frames arrive and leave (the
//! reader threads, the poller, a shared fleet link's reader and packed sends with
//! `--shared-link`, [`RunOptions::shared_link`]) is `transport`'s.
//!
//! Time: the link gets milliseconds since the start of the run (a monotonic clock); latency is
//! measured with `Instant` around the parts named in [`RunReport`].

use crate::component::{Component, ComponentConfig};
use crate::contract::{ACT_DIM, OBS_DIM};
use crate::encoder::Encoder;
use crate::link::{LinkConfig, PolicyLink, Verdict, Waiting};
use crate::recorder::Recorder;
use crate::runtime::{Policy, RuntimeError};
use crate::scheduler::{Scheduler, Step};
use crate::swap::{Loaded, Stage, SwapCheck, SwapEvent, SwapRefusal};
use mavlink::dialects::common::{MavMessage, MavResult};
use mavlink::{MavConnection, MavHeader};
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

mod transport;
use transport::{Conn, Outlet, Polled, Shared};

// At their old paths: they were declared here before the split.
pub use crate::report::{ExitReason, RunReport};
pub use crate::scheduler::BATCH_GATHER;

/// Why the driver could not run.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// The connection could not be opened.
    #[error("--connect {address}: {message}")]
    Connect {
        /// The address given.
        address: String,
        /// What went wrong.
        message: String,
    },
    /// Ctrl-C handling could not be set up.
    #[error("installing the Ctrl-C handler: {0}")]
    Signal(String),
    /// The policy failed.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// The `--record` file could not be created.
    #[error("--record {path}: {message}")]
    Record {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// Options of a run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// MAVLink addresses (`udpout:127.0.0.1:14540`, `udpin:`, `tcpout:`, `serial:PATH:BAUD`),
    /// one per vehicle.
    pub connect: Vec<String>,
    /// The link's configuration.
    pub link: LinkConfig,
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// Log waiting states and link events to stderr.
    pub verbose: bool,
    /// Write every tick's observation and action here as CSV (`--record`).
    pub record: Option<std::path::PathBuf>,
    /// MAVLink 2 signing of every link with this key (`--signing-key`; `signing.rs`).
    pub signing_key: Option<policy_wire::signing::SecretKey>,
    /// The policies directory served over FTP and swapped from (`--policies-dir`,
    /// `crate::component`); `None`: neither.
    pub policies_dir: Option<std::path::PathBuf>,
    /// The MAVLink CRC32 of the policy file flown at start (`AP_POL_CRC`).
    pub policy_crc32: u32,
    /// Real time: run the policy once [`crate::scheduler::WARM_UP_LEAD`] before each slot,
    /// its output dropped, so that the slot's inference runs on warm caches (`--no-warm-up`
    /// turns it off; `crate::scheduler::WARM_UP_LEAD` says what it is worth).
    pub warm_up: bool,
    /// The `connect` addresses are one `udpout:` link that every vehicle shares
    /// (`--shared-link`, `sitl --fleet-port`): opened once, its frames sorted by system id.
    pub shared_link: bool,
}

// Not boxed: boxing the message (280 bytes) was slower flying 255 vehicles than its copies on
// the way (13.0-13.8x against 13.6-14.2x, 2026-12-24).
#[allow(clippy::large_enum_variant)]
enum Event {
    /// A message on link `.0`.
    Msg(usize, Instant, MavHeader, MavMessage),
    Malformed,
    /// A frame of a shared link that names none of its vehicles.
    Unroutable,
    /// A frame on link `.0` refused by the signing checks.
    Refused(usize, policy_wire::signing::Refusal),
    /// Link `.0` reached the end of its stream (TCP).
    Closed(usize),
    /// The loader of a hot swap asked for on link `.0` (`crate::swap`).
    Swap(usize, SwapEvent),
    Interrupt,
}

fn ms_since(start: Instant, t: Instant) -> u64 {
    u64::try_from(t.saturating_duration_since(start).as_millis()).unwrap_or(u64::MAX)
}

/// One vehicle the run serves: its connection, its link state machine, its frame encoder.
struct Slot {
    out: Outlet,
    link: PolicyLink,
    /// Our MAVLink component: parameters, commands, FTP, swaps (`crate::component`).
    component: Component,
    enc: Encoder,
    /// Signs what is sent (`--signing-key`).
    signer: Option<crate::signing::Sending>,
    closed: bool,
}

impl Slot {
    fn send(&mut self, report: &mut RunReport, msg: &MavMessage) {
        let mut raw = *self.enc.encode(msg);
        if let Some(s) = self.signer.as_mut() {
            raw = s.sign(&raw);
        }
        self.out.send(raw, report);
    }
}

/// One control tick over every link with a command due: each builds its observation, ONE
/// inference runs on all of them (a batch when there are several: one ONNX Runtime call for a
/// fleet), each checks its row and sends its HIL_ACTUATOR_CONTROLS. The scratch is sized at
/// start; with one link the path allocates nothing.
struct Ticker {
    start: Instant,
    obs: Vec<f32>,
    act: Vec<f32>,
    /// The links of the tick in progress whose observation was built.
    members: Vec<usize>,
    /// The members whose command went out in the last tick.
    answered: Vec<usize>,
    recorder: Option<Recorder>,
    /// The shared link's sender (`--shared-link`): the tick's commands go out in its packed
    /// datagrams when the batch's last one is built.
    shared: Option<Shared>,
    /// A socket of this process's own, bound to loopback, that the warm-up sends one datagram
    /// to (and reads it back): see [`Ticker::warm_up`]. None where it could not be opened.
    sink: Option<UdpSocket>,
}

/// [`Ticker::sink`]: a non-blocking UDP socket on 127.0.0.1, connected to itself (public for
/// `examples/send_cost.rs`, which times the send this warm-up is for).
pub fn warm_up_sink() -> Option<UdpSocket> {
    let s = UdpSocket::bind((std::net::Ipv4Addr::LOCALHOST, 0)).ok()?;
    s.connect(s.local_addr().ok()?).ok()?;
    s.set_nonblocking(true).ok()?;
    Some(s)
}

/// One datagram to `sink` and back; returns how many were read (1: loopback delivers within
/// the send).
pub fn warm_send(sink: &UdpSocket) -> usize {
    let _ = sink.send(&[0u8; 64]);
    let mut buf = [0u8; 64];
    let mut got = 0;
    while sink.recv(&mut buf).is_ok() {
        got += 1;
    }
    got
}

impl Ticker {
    /// Runs the policy once on the observations of the last tick, as the next tick will (one
    /// row, or the batch of all the links), and drops the output: no command goes out, and it
    /// is not timed as an inference. Before any tick the rows are zeros.
    fn warm_up(&mut self, n: usize, report: &mut RunReport, policy: &mut Policy) {
        let d = policy.input_dim();
        if self.obs.len() != n * d {
            // A swapped-in model of another stack (one link: fleets do not swap).
            self.obs = vec![0.0; n * d];
        }
        let _ = if n == 1 {
            policy.run(&self.obs[..d]).map(|_| ())
        } else {
            policy.run_batch(&self.obs, n, &mut self.act)
        };
        // The kernel's UDP send path goes cold too while the loop sleeps: in flight the
        // command's send was most of a slow tick (tick_output_p99_us 54 us of tick_p99_us 70 us,
        // 2026-12-24), and a send 200 us before it cut a test sender's p50 from 26-28 to 7-8 us.
        // One datagram to our own socket (never to a vehicle), read back at once.
        if let Some(s) = &self.sink {
            warm_send(s);
        }
        report.warm_ups += 1;
    }

    /// Ticks the links `due` (those the scheduler put in the batch) at `t0`; returns when the
    /// last command went out, if any did (`answered` says whose).
    fn tick(
        &mut self,
        slots: &mut [Slot],
        due: &[usize],
        report: &mut RunReport,
        policy: &mut Policy,
        t0: Instant,
    ) -> Option<Instant> {
        let now_ms = ms_since(self.start, t0);
        self.members.clear();
        self.answered.clear();
        // Vehicle i is always row i of a batch of all N (a row without a new state keeps its
        // last observation, and its output is dropped): ONNX Runtime may round a row
        // differently with another batch size or position, and a fleet's flight should not
        // depend on which states happened to arrive together.
        // The policy's input rows: the observation, or the stack of the last ones.
        let n = slots.len();
        let d = policy.input_dim();
        if self.obs.len() != n * d {
            // A swapped-in model of another stack (one link: fleets do not swap).
            self.obs = vec![0.0; n * d];
        }
        for &i in due {
            let s = &mut slots[i];
            if s.link.prepare(now_ms) {
                let input = s.link.policy_input();
                if input.len() == d {
                    self.obs[i * d..(i + 1) * d].copy_from_slice(input);
                    self.members.push(i);
                }
            }
        }
        if self.members.is_empty() {
            return None;
        }
        let t_inf = Instant::now();
        let res = if n == 1 {
            policy
                .run(&self.obs[..d])
                .map(|a| self.act[..ACT_DIM].copy_from_slice(&a))
        } else {
            policy.run_batch(&self.obs, n, &mut self.act)
        };
        let t_out = Instant::now();
        report.tick_prepare.record(t_inf - t0);
        report.inference.record(t_out - t_inf);
        for &i in &self.members {
            let s = &mut slots[i];
            let raw = match &res {
                Ok(()) => {
                    let mut a = [0.0f32; ACT_DIM];
                    a.copy_from_slice(&self.act[i * ACT_DIM..(i + 1) * ACT_DIM]);
                    Ok(a)
                }
                Err(e) => Err(RuntimeError::Ort {
                    context: "batch".into(),
                    message: e.to_string(),
                }),
            };
            let Some(out) = s.link.complete(now_ms, raw) else {
                continue;
            };
            s.send(report, &MavMessage::HIL_ACTUATOR_CONTROLS(out.command));
            self.answered.push(i);
        }
        if let Some(sh) = self.shared.as_mut() {
            sh.send(slots.iter_mut().map(|s| &mut s.out), report);
        }
        if self.answered.is_empty() {
            return None;
        }
        let done = Instant::now();
        report.tick.record(done - t0);
        report.tick_output.record(done - t_out);
        if let Some(r) = self.recorder.as_mut() {
            for &i in &self.members {
                let link = &slots[i].link;
                r.row(
                    link.last_answered_time_usec().unwrap_or(0),
                    link.last_observation(),
                    link.last_action(),
                );
            }
        }
        Some(done)
    }
}

/// Opens the links of `opts.connect` (link `k` has system id `opts.link.sysid + k`), read into
/// `tx`: the `udpout:` links all by one poller thread, any other by a reader thread of its own.
fn open_links(
    opts: &RunOptions,
    tx: &mpsc::Sender<Event>,
) -> Result<(Vec<Slot>, Option<Shared>), DriverError> {
    if opts.shared_link {
        return open_shared(opts, tx).map(|(slots, shared)| (slots, Some(shared)));
    }
    let mut slots = Vec::with_capacity(opts.connect.len());
    let mut polled = Vec::new();
    for (k, address) in opts.connect.iter().enumerate() {
        let sysid = link_sysid(opts, k, address)?;
        let (mut conn, socket) = transport::open(address).map_err(|e| DriverError::Connect {
            address: address.clone(),
            message: e.to_string(),
        })?;
        conn.set_protocol_version(mavlink::MavlinkVersion::V2);
        conn.set_allow_recv_any_version(true);
        let conn: Conn = Arc::new(conn);
        let datagrams = address.starts_with("udp");
        // Link k's signature link id is k (the spec: "normally the same as the channel").
        let (checker, signer) = match opts.signing_key.clone() {
            Some(key) => {
                let (r, s) = crate::signing::link(key, k as u8);
                (Some(r), Some(s))
            }
            None => (None, None),
        };
        match socket {
            Some(socket) => polled.push(Polled {
                link: k,
                conn: conn.clone(),
                socket,
                checker,
            }),
            None => transport::spawn_reader(k, conn.clone(), datagrams, checker, tx.clone()),
        }
        slots.push(new_slot(opts, sysid, Outlet::Own(conn), signer));
    }
    if !polled.is_empty() {
        transport::spawn_poller(polled, tx.clone()).map_err(|e| DriverError::Connect {
            address: opts.connect.join(" "),
            message: format!("starting the UDP poller: {e}"),
        })?;
    }
    Ok((slots, None))
}

/// The system id of link `k`: `opts.link.sysid + k`, 1 to 255.
fn link_sysid(opts: &RunOptions, k: usize, address: &str) -> Result<u8, DriverError> {
    u8::try_from(usize::from(opts.link.sysid) + k)
        .ok()
        .filter(|&id| id > 0)
        .ok_or_else(|| DriverError::Connect {
            address: address.to_string(),
            message: format!(
                "link {k} would have system id {} (over 255)",
                usize::from(opts.link.sysid) + k
            ),
        })
}

fn new_slot(
    opts: &RunOptions,
    sysid: u8,
    out: Outlet,
    signer: Option<crate::signing::Sending>,
) -> Slot {
    let link = PolicyLink::new(LinkConfig {
        sysid,
        ..opts.link.clone()
    });
    let enc = Encoder::new(link.header());
    let component = Component::new(ComponentConfig {
        sysid,
        policies_dir: opts.policies_dir.clone(),
        rate_hz: opts.link.rate_hz,
        lockstep: opts.link.lockstep,
        policy_name: opts.link.policy_name.clone(),
        policy_crc32: opts.policy_crc32,
        links: opts.connect.len(),
    });
    Slot {
        out,
        link,
        component,
        enc,
        signer,
        closed: false,
    }
}

/// Opens the one `udpout:` link every vehicle of `opts.connect` shares (`--shared-link`): its
/// reader thread ([`spawn_shared_reader`]) and its sender.
fn open_shared(
    opts: &RunOptions,
    tx: &mpsc::Sender<Event>,
) -> Result<(Vec<Slot>, Shared), DriverError> {
    let address = opts.connect.first().cloned().unwrap_or_default();
    let fail = |message: String| DriverError::Connect {
        address: address.clone(),
        message,
    };
    let target = address
        .strip_prefix("udpout:")
        .ok_or_else(|| fail("a shared link is a udpout:HOST:PORT address".into()))?;
    let socket = transport::udpout_socket(target).map_err(|e| fail(e.to_string()))?;
    let reader = socket.try_clone().map_err(|e| fail(e.to_string()))?;
    let n = opts.connect.len();
    let (checker, signers) = match opts.signing_key.clone() {
        Some(key) => {
            let (r, s) = crate::signing::shared(key, n);
            (Some(r), s.into_iter().map(Some).collect())
        }
        None => (None, (0..n).map(|_| None).collect::<Vec<_>>()),
    };
    let mut by_sysid = vec![None; 256];
    let mut slots = Vec::with_capacity(n);
    for (k, signer) in signers.into_iter().enumerate() {
        let sysid = link_sysid(opts, k, &address)?;
        by_sysid[usize::from(sysid)] = Some(k);
        slots.push(new_slot(opts, sysid, Outlet::Shared(Vec::new()), signer));
    }
    transport::spawn_shared_reader(reader, by_sysid, checker, tx.clone())
        .map_err(|e| fail(format!("starting the shared link's reader: {e}")))?;
    Ok((slots, Shared::new(socket)))
}

/// The state of a run: the links, the events from their readers, the schedule of the batches
/// and the figures. Each method is one step of [`run`]'s loop.
struct Driver {
    slots: Vec<Slot>,
    rx: mpsc::Receiver<Event>,
    report: RunReport,
    sched: Scheduler,
    ticker: Ticker,
    /// Scratch for the scheduler: `ready[i]`, link i has a command due.
    ready: Vec<bool>,
    /// The last waiting state logged per link (`--verbose`).
    last_waiting: Vec<Option<Option<Waiting>>>,
    start: Instant,
    end: Option<Instant>,
    verbose: bool,
    /// Where the swap loaders send their events.
    swap_tx: mpsc::Sender<Event>,
    /// A model that passed its checks, put in at the next tick boundary (`turn`).
    ready_swap: Option<(usize, Box<Loaded>)>,
    allow_mismatch: bool,
}

impl Driver {
    /// Hands one event to its link. `Some` ends the run.
    fn handle(&mut self, ev: Event) -> Option<ExitReason> {
        let slots = &mut self.slots;
        match ev {
            Event::Msg(i, t, h, m) => {
                let now_ms = ms_since(self.start, t);
                let s = &mut slots[i];
                // The flight controller's messages are the policy link's; everyone else's
                // (the ground station's, routed by the vehicle) are our component's.
                if h.system_id == u32::from(s.link.config().sysid)
                    && h.component_id == crate::link::VEHICLE_COMPID
                {
                    s.link.handle_message(now_ms, &h, &m);
                } else {
                    s.component.handle_message(now_ms, &h, &m);
                }
            }
            Event::Swap(i, ev) => match ev {
                SwapEvent::Progress(p) => slots[i].component.swap_progress(p),
                SwapEvent::Refused(r) => slots[i]
                    .component
                    .swap_refused(MavResult::MAV_RESULT_FAILED, &r),
                SwapEvent::Ready(l) => self.ready_swap = Some((i, l)),
            },
            Event::Malformed => self.report.malformed += 1,
            Event::Unroutable => self.report.unroutable += 1,
            Event::Refused(i, r) => {
                let n = self.report.signing_refused.count(r);
                // Told on the 1st, 2nd, 4th... as the vehicle's STATUSTEXT does.
                if n.is_power_of_two() {
                    eprintln!("autopilot: link {i}: {n} frames refused by signing ({r:?})");
                }
            }
            Event::Closed(i) => {
                slots[i].closed = true;
                if slots.iter().all(|s| s.closed) {
                    return Some(ExitReason::Closed);
                }
            }
            Event::Interrupt => return Some(ExitReason::Interrupted),
        }
        None
    }

    /// Sends what the links queued, and logs their lines with `--verbose`.
    fn flush(&mut self) {
        let n = self.slots.len();
        for s in self.slots.iter_mut() {
            while let Some(m) = s.link.poll_transmit() {
                s.send(&mut self.report, &m);
            }
            while let Some(line) = s.link.poll_log() {
                if self.verbose {
                    // The link's lines already start with "autopilot:"; a fleet's say whose.
                    if n > 1 {
                        eprintln!("[{}] {line}", s.link.config().sysid);
                    } else {
                        eprintln!("{line}");
                    }
                }
            }
            while let Some(m) = s.component.poll_transmit() {
                s.send(&mut self.report, &m);
            }
            while let Some(line) = s.component.poll_log() {
                // Swaps and their refusals are always told.
                if n > 1 {
                    eprintln!("[{}] {line}", s.link.config().sysid);
                } else {
                    eprintln!("{line}");
                }
            }
            while let Some(w) = s.link.poll_warning() {
                let w = w.strip_prefix("autopilot: ").unwrap_or(&w);
                eprintln!("autopilot: warning: vehicle {}: {w}", s.link.config().sysid);
            }
            // The handshake's refusal (and an --allow-mismatch override) is always printed,
            // whole: it is why the vehicle is not flown.
            match s.link.poll_verdict() {
                Some(Verdict::Refused(r)) => {
                    eprintln!(
                        "autopilot: error: vehicle {} refused: {r}; --allow-mismatch flies anyway",
                        r.sysid
                    );
                }
                Some(Verdict::Overridden(r)) => {
                    eprintln!(
                        "autopilot: warning: vehicle {} flown with --allow-mismatch: {r}",
                        r.sysid
                    );
                }
                _ => {}
            }
        }
        if let Some(sh) = self.ticker.shared.as_mut() {
            sh.send(self.slots.iter_mut().map(|s| &mut s.out), &mut self.report);
        }
    }

    /// Waits for an event until the first link timeout, the scheduler's next slot or the end
    /// of the run, then hands in everything that is queued, so that a tick sees the newest
    /// states. `Some` ends the run.
    fn receive(&mut self) -> Option<ExitReason> {
        let now = Instant::now();
        let first_timeout = self
            .slots
            .iter()
            .map(|s| s.link.poll_timeout())
            .min()
            .unwrap_or(0);
        let mut wake = self.start + Duration::from_millis(first_timeout);
        for s in &self.slots {
            if let Some(t) = s.component.poll_timeout() {
                wake = wake.min(self.start + Duration::from_millis(t));
            }
        }
        if let Some(t) = self.sched.poll_timeout() {
            wake = wake.min(t);
        }
        if let Some(e) = self.end {
            wake = wake.min(e);
        }
        let spin = self.sched.spin_until().is_some_and(|t| t <= wake);
        let first = if spin {
            self.spin_for_event(wake)
        } else {
            self.rx.recv_timeout(wake.saturating_duration_since(now))
        };
        let mut ev = match first {
            Ok(ev) => Some(ev),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => return Some(ExitReason::Closed),
        };
        while let Some(e) = ev.take() {
            if let Some(x) = self.handle(e) {
                return Some(x);
            }
            ev = self.rx.try_recv().ok();
        }
        None
    }

    /// Polls for an event until `until`, awake ([`Scheduler::spin_until`]).
    fn spin_for_event(&self, until: Instant) -> Result<Event, RecvTimeoutError> {
        loop {
            match self.rx.try_recv() {
                Ok(ev) => return Ok(ev),
                Err(mpsc::TryRecvError::Disconnected) => {
                    return Err(RecvTimeoutError::Disconnected);
                }
                Err(mpsc::TryRecvError::Empty) => {}
            }
            if Instant::now() >= until {
                return Err(RecvTimeoutError::Timeout);
            }
            std::hint::spin_loop();
        }
    }

    /// Runs a batch when the scheduler says so: in lockstep for every state that waits (a
    /// fleet's after gathering the states of the vehicles answered last time), in real time
    /// once per timer slot. `Some` ends the run.
    fn batch(&mut self, policy: &mut Policy) -> Option<ExitReason> {
        let mut now = Instant::now();
        loop {
            let now_ms = ms_since(self.start, now);
            for (r, s) in self.ready.iter_mut().zip(&self.slots) {
                *r = s.link.waiting(now_ms).is_none();
            }
            match self.sched.poll(now, &self.ready) {
                Step::Idle => return None,
                Step::WarmUp => {
                    self.ticker
                        .warm_up(self.slots.len(), &mut self.report, policy);
                    return None;
                }
                Step::Gather(until) => {
                    match self
                        .rx
                        .recv_timeout(until.saturating_duration_since(Instant::now()))
                    {
                        Ok(e) => {
                            // And whatever else is queued, before the links are asked again
                            // whether they wait: a fleet's states come in a burst (a shared
                            // link's datagram holds a hundred), and asking all the links after
                            // each one was 5.5 % of a 255-vehicle run (perf, 2026-12-24).
                            let mut ev = Some(e);
                            while let Some(e) = ev.take() {
                                if let Some(x) = self.handle(e) {
                                    return Some(x);
                                }
                                ev = self.rx.try_recv().ok();
                            }
                        }
                        Err(RecvTimeoutError::Timeout) => {}
                        Err(RecvTimeoutError::Disconnected) => return Some(ExitReason::Closed),
                    }
                    now = Instant::now();
                }
                Step::Run(due) => {
                    let done =
                        self.ticker
                            .tick(&mut self.slots, due, &mut self.report, policy, now);
                    self.sched.batch_done(done, &self.ticker.answered);
                    return None;
                }
            }
        }
    }

    /// Hands the links their timeouts at `now_ms` and, with `--verbose`, logs each change of
    /// what a link waits for.
    fn timeouts(&mut self, now_ms: u64) {
        let n = self.slots.len();
        for (s, last) in self.slots.iter_mut().zip(self.last_waiting.iter_mut()) {
            if now_ms >= s.link.poll_timeout() {
                s.link.handle_timeout(now_ms);
            }
            if s.component.poll_timeout().is_none_or(|t| now_ms >= t) {
                s.component.handle_timeout(now_ms);
            }
            if self.verbose {
                // Between states the link always "waits for a state": not worth a line.
                let w = match s.link.waiting(now_ms) {
                    Some(Waiting::State) if s.link.counters().states_received > 0 => None,
                    w => w,
                };
                if *last != Some(w) {
                    let prefix = if n > 1 {
                        format!("autopilot[{}]", s.link.config().sysid)
                    } else {
                        "autopilot".to_string()
                    };
                    match w {
                        Some(w) => eprintln!("{prefix}: {w}"),
                        None => eprintln!("{prefix}: commanding"),
                    }
                    *last = Some(w);
                }
            }
        }
    }

    /// One turn of the loop. `Some` ends the run.
    fn turn(&mut self, policy: &mut Policy) -> Option<ExitReason> {
        self.flush();
        self.start_swaps();
        if let Some(x) = self.receive() {
            return Some(x);
        }
        // Between two batches: the tick boundary a swap happens at.
        self.install_swap(policy);
        if let Some(x) = self.batch(policy) {
            return Some(x);
        }
        let now_ms = ms_since(self.start, Instant::now());
        self.timeouts(now_ms);
        if self.slots.iter().all(|s| s.link.is_refused() || s.closed)
            && self.slots.iter().any(|s| s.link.is_refused())
        {
            // Sent first: the refusal's STATUSTEXT.
            self.flush();
            return Some(ExitReason::Refused);
        }
        // A refused vehicle may go on talking; it is not flown, so it does not keep the run.
        if self
            .slots
            .iter()
            .all(|s| s.link.vehicle_lost(now_ms) || s.link.is_refused())
        {
            return Some(ExitReason::VehicleLost);
        }
        if self.end.is_some_and(|e| Instant::now() >= e) {
            return Some(ExitReason::Duration);
        }
        None
    }

    /// Starts the loader of each swap the components asked for, or refuses it when the link
    /// cannot take a new policy now.
    fn start_swaps(&mut self) {
        for i in 0..self.slots.len() {
            while let Some(req) = self.slots[i].component.poll_swap() {
                let s = &mut self.slots[i];
                let busy = |reason: &str| SwapRefusal {
                    stage: Stage::Busy,
                    reason: reason.to_string(),
                };
                if s.link.is_stopped() {
                    // The flight controller flies since the fault run; a new policy does not
                    // take the motors back behind its back.
                    s.component.swap_refused(
                        MavResult::MAV_RESULT_DENIED,
                        &busy("the command stream was stopped after a run of faults"),
                    );
                    continue;
                }
                match s.link.verdict() {
                    Verdict::Passed | Verdict::Overridden(_) => {}
                    Verdict::Pending => {
                        s.component.swap_refused(
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                            &busy("the vehicle has not described its airframe yet"),
                        );
                        continue;
                    }
                    Verdict::Refused(_) => {
                        s.component.swap_refused(
                            MavResult::MAV_RESULT_DENIED,
                            &busy("the vehicle was refused at the handshake"),
                        );
                        continue;
                    }
                }
                let mut reference = vec![crate::swap::reference_observation()];
                if s.link.counters().ticks > 0 {
                    reference.push(*s.link.last_observation());
                }
                let chk = SwapCheck {
                    rate_hz: s.link.config().rate_hz,
                    sysid: s.link.config().sysid,
                    says: s.link.handshake().says().clone(),
                    allow_mismatch: self.allow_mismatch,
                    reference,
                };
                let tx = self.swap_tx.clone();
                if let Err(e) = crate::swap::spawn(req, chk, move |ev| {
                    let _ = tx.send(Event::Swap(i, ev));
                }) {
                    s.component.swap_refused(
                        MavResult::MAV_RESULT_FAILED,
                        &busy(&format!("cannot start the loader: {e}")),
                    );
                }
            }
        }
    }

    /// Puts in the model that passed its checks, if one waits: the next batch runs on it.
    fn install_swap(&mut self, policy: &mut Policy) {
        let Some((i, loaded)) = self.ready_swap.take() else {
            return;
        };
        let Loaded {
            policy: new,
            name,
            crc32,
            warning,
        } = *loaded;
        let s = &mut self.slots[i];
        let tick = s.link.counters().ticks;
        s.link.policy_swapped(&name, new.metadata().clone());
        let old = std::mem::replace(policy, new);
        // Freeing ONNX Runtime's session is not the control thread's work either.
        let _ = std::thread::Builder::new()
            .name("policy-drop".into())
            .spawn(move || drop(old));
        if let Some(w) = warning {
            eprintln!("autopilot: warning: {name} flown with --allow-mismatch: {w}");
        }
        s.component.swap_done(&name, crc32, tick);
        self.report.policy_swaps += 1;
        self.report.policy_swap_ticks.push(tick);
    }

    /// Sends what is left and returns the figures.
    fn finish(mut self, exit: ExitReason) -> RunReport {
        for s in self.slots.iter_mut() {
            while let Some(m) = s.link.poll_transmit() {
                s.send(&mut self.report, &m);
            }
            self.report.counters += *s.link.counters();
            self.report.policy_swaps_refused += s.component.stats().swaps_refused;
            if let Some(f) = s.component.ftp_stats() {
                self.report.ftp_requests += f.requests;
                self.report.ftp_resent += f.resent;
            }
            match s.link.verdict() {
                Verdict::Refused(_) => self.report.refused += 1,
                Verdict::Overridden(_) => self.report.mismatch_allowed += 1,
                Verdict::Pending | Verdict::Passed => {}
            }
        }
        if let Some(sh) = self.ticker.shared.as_mut() {
            sh.send(self.slots.iter_mut().map(|s| &mut s.out), &mut self.report);
        }
        self.report.missed_deadlines = self.sched.missed_deadlines();
        self.report.timer_slots = self.sched.timer_slots();
        self.report.links = self.slots.len();
        self.report.exit = Some(exit);
        self.report
    }
}

/// Runs the policy on the links of `opts.connect` (one vehicle each; link `k` has system id
/// `opts.link.sysid + k`) until Ctrl-C, the loss of every vehicle, the end of every connection
/// or `opts.duration`. With several links each control tick is one batched inference.
pub fn run(policy: &mut Policy, opts: &RunOptions) -> Result<RunReport, DriverError> {
    let n = opts.connect.len();
    if n == 0 {
        return Err(DriverError::Connect {
            address: String::new(),
            message: "no address given".into(),
        });
    }
    if n > 1 && opts.record.is_some() {
        return Err(DriverError::Record {
            path: opts
                .record
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            message: "records one vehicle: give a single --connect".into(),
        });
    }
    let (tx, rx) = mpsc::channel();
    let interrupt = tx.clone();
    crate::signals::watch_interrupt(move || {
        let _ = interrupt.send(Event::Interrupt);
    })
    .map_err(|e| DriverError::Signal(e.to_string()))?;
    let (slots, shared) = open_links(opts, &tx)?;

    let start = Instant::now();
    let ticker = Ticker {
        start,
        obs: vec![0.0; n * OBS_DIM * opts.link.obs_stack.max(1)],
        act: vec![0.0; n * ACT_DIM],
        members: Vec::with_capacity(n),
        answered: Vec::with_capacity(n),
        shared,
        sink: warm_up_sink(),
        recorder: match &opts.record {
            Some(p) => Some(Recorder::create(p).map_err(|e| DriverError::Record {
                path: p.display().to_string(),
                message: e.to_string(),
            })?),
            None => None,
        },
    };
    let mut d = Driver {
        slots,
        rx,
        report: RunReport::new(),
        sched: if opts.link.lockstep {
            Scheduler::lockstep(n)
        } else {
            let s =
                Scheduler::fixed_rate(n, start, Duration::from_secs_f64(1.0 / opts.link.rate_hz));
            if opts.warm_up {
                s.with_warm_up(crate::scheduler::WARM_UP_LEAD)
            } else {
                s
            }
        },
        ticker,
        ready: vec![false; n],
        last_waiting: vec![None; n],
        start,
        end: opts.duration.map(|d| start + d),
        verbose: opts.verbose,
        swap_tx: tx,
        ready_swap: None,
        allow_mismatch: opts.link.allow_mismatch,
    };
    for s in d.slots.iter_mut() {
        s.link.handle_timeout(0);
    }
    let exit = loop {
        if let Some(x) = d.turn(policy) {
            break x;
        }
    };
    Ok(d.finish(exit))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The warm-up's socket talks to itself on loopback only, and each warm-up's datagram is
    /// read back, so nothing piles up in its buffer however long a run lasts.
    #[test]
    fn the_warm_up_sink_is_loopback_to_itself_and_drained() {
        let s = warm_up_sink().expect("a loopback socket");
        let addr = s.local_addr().unwrap();
        assert!(addr.ip().is_loopback());
        assert_eq!(s.peer_addr().unwrap(), addr);
        for _ in 0..1000 {
            assert_eq!(warm_send(&s), 1);
        }
        let mut buf = [0u8; 64];
        assert!(s.recv(&mut buf).is_err(), "nothing left");
    }
}
