//! The thin driver around [`PolicyLink`]: a MAVLink connection (the mavlink crate's address
//! syntax) read by one thread, one loop that moves messages and time into the link and its
//! commands out, the fixed-rate timer of real-time mode, Ctrl-C, and the latency figures. Also
//! the `--bench` loop, which runs the same tick on synthetic states without a connection.
//!
//! Time: the link gets milliseconds since the start of the run (a monotonic clock); latency is
//! measured with `Instant` around the parts named in [`RunReport`].

use crate::contract::{ACT_DIM, OBS_DIM};
use crate::latency::LatencyHistogram;
use crate::link::{Actor, LinkConfig, LinkCounters, PolicyLink, VEHICLE_COMPID, Waiting};
use crate::runtime::{Policy, RuntimeError};
use mavlink::dialects::common::{
    HIL_STATE_QUATERNION_DATA, HOME_POSITION_DATA, MavMessage, MavMissionType,
};
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavConnection, MavHeader};
use mission::Geo;
use mission::protocol::MissionServer;
use std::sync::Arc;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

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
    /// The bench's synthetic vehicle did not get the link ready (a bug, reported).
    #[error("bench: {0}")]
    Bench(String),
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

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitReason {
    /// Ctrl-C (SIGINT) or SIGTERM.
    Interrupted,
    /// The vehicle had been heard and then was silent for 3 s.
    VehicleLost,
    /// `--duration-s` elapsed.
    Duration,
    /// The connection was closed (TCP end of stream).
    Closed,
}

impl std::fmt::Display for ExitReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ExitReason::Interrupted => "interrupted",
            ExitReason::VehicleLost => "vehicle_lost",
            ExitReason::Duration => "duration",
            ExitReason::Closed => "connection_closed",
        })
    }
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
}

/// The figures of a run or a bench.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// The link's counters.
    pub counters: LinkCounters,
    /// Real-time mode: timer slots with a state to answer whose command was not sent before
    /// the slot ended (including slots skipped because the loop was late while a state was
    /// waiting). Always 0 in lockstep.
    pub missed_deadlines: u64,
    /// Timer slots in real-time mode.
    pub timer_slots: u64,
    /// Malformed frames dropped by the reader.
    pub malformed: u64,
    /// Messages that could not be sent.
    pub send_errors: u64,
    /// ONNX Runtime's `Run` with the copy in and out.
    pub inference: LatencyHistogram,
    /// The control tick: observation, inference, checks, HIL_ACTUATOR_CONTROLS encoding (and,
    /// in a run, handing the datagram to the OS).
    pub tick: LatencyHistogram,
    /// Why the run ended (None for a bench).
    pub exit: Option<ExitReason>,
    /// Vehicles served (links).
    pub links: usize,
}

impl RunReport {
    fn new() -> Self {
        RunReport {
            counters: LinkCounters::default(),
            missed_deadlines: 0,
            timer_slots: 0,
            malformed: 0,
            send_errors: 0,
            inference: LatencyHistogram::new(),
            tick: LatencyHistogram::new(),
            exit: None,
            links: 1,
        }
    }

    /// The `name: value` lines printed at exit.
    pub fn figures(&self) -> String {
        let c = &self.counters;
        let mut s = String::new();
        let mut line = |k: &str, v: String| {
            s.push_str(k);
            s.push_str(": ");
            s.push_str(&v);
            s.push('\n');
        };
        line("links", self.links.to_string());
        line("ticks", c.ticks.to_string());
        // One per tick with one link; with several, one batched run serves them all.
        line("inferences", self.inference.count().to_string());
        line("missed_deadlines", self.missed_deadlines.to_string());
        line("faults", c.faults.to_string());
        line("states_received", c.states_received.to_string());
        line("inference_p50_us", self.inference.figure(50.0));
        line("inference_p99_us", self.inference.figure(99.0));
        line("tick_p50_us", self.tick.figure(50.0));
        line("tick_p99_us", self.tick.figure(99.0));
        line("timer_slots", self.timer_slots.to_string());
        line("non_finite_outputs", c.non_finite.to_string());
        line("out_of_range_outputs", c.out_of_range.to_string());
        line("inference_errors", c.inference_errors.to_string());
        line("sensors_received", c.sensors_received.to_string());
        line("missions_loaded", c.missions_loaded.to_string());
        line("malformed_frames", self.malformed.to_string());
        line("send_errors", self.send_errors.to_string());
        if let Some(e) = self.exit {
            line("exit", e.to_string());
        }
        s
    }
}

/// The policy with its inference timed into a histogram.
struct Timed<'a> {
    policy: &'a mut Policy,
    hist: &'a mut LatencyHistogram,
}

impl Actor for Timed<'_> {
    fn act(&mut self, obs: &[f32; OBS_DIM]) -> Result<[f32; ACT_DIM], RuntimeError> {
        let t0 = Instant::now();
        let r = self.policy.run(obs);
        self.hist.record(t0.elapsed());
        r
    }
}

/// Serialises messages as MAVLink 2 frames with our own sequence numbers (one buffer, reused).
#[derive(Debug)]
pub struct Encoder {
    header: MavHeader,
    seq: u8,
    raw: MAVLinkV2MessageRaw,
}

impl Encoder {
    /// An encoder for messages from `header`'s system and component.
    pub fn new(header: MavHeader) -> Self {
        Encoder {
            header,
            seq: 0,
            raw: MAVLinkV2MessageRaw::new(),
        }
    }

    /// Encodes `msg` into the reused buffer and returns the frame.
    pub fn encode(&mut self, msg: &MavMessage) -> &MAVLinkV2MessageRaw {
        let h = MavHeader {
            sequence: self.seq,
            ..self.header
        };
        self.seq = self.seq.wrapping_add(1);
        self.raw.serialize_message(h, msg);
        &self.raw
    }
}

// Messages are moved through the channel once each; boxing them would allocate per message.
#[allow(clippy::large_enum_variant)]
enum Event {
    /// A message on link `.0`.
    Msg(usize, Instant, MavHeader, MavMessage),
    Malformed,
    /// Link `.0` reached the end of its stream (TCP).
    Closed(usize),
    Interrupt,
}

type Conn = Arc<dyn MavConnection<MavMessage> + Send + Sync>;

fn spawn_reader(link: usize, conn: Conn, tx: mpsc::Sender<Event>) {
    std::thread::spawn(move || {
        loop {
            let ev = match conn.recv() {
                Ok((h, m)) => Event::Msg(link, Instant::now(), h, m),
                Err(MessageReadError::Parse(_)) => Event::Malformed,
                Err(MessageReadError::Io(e)) => match e.kind() {
                    std::io::ErrorKind::UnexpectedEof => {
                        let _ = tx.send(Event::Closed(link));
                        return;
                    }
                    std::io::ErrorKind::WouldBlock
                    | std::io::ErrorKind::TimedOut
                    | std::io::ErrorKind::Interrupted => continue,
                    _ => {
                        // E.g. ICMP "port unreachable" reported on a UDP socket while the
                        // vehicle is not up yet: not fatal, try again shortly.
                        std::thread::sleep(Duration::from_millis(10));
                        continue;
                    }
                },
            };
            if tx.send(ev).is_err() {
                return;
            }
        }
    });
}

/// Registers SIGINT and SIGTERM now (so a signal arriving during start-up is not lost) and
/// forwards the first one as [`Event::Interrupt`].
fn spawn_signal_watch(tx: mpsc::Sender<Event>) -> Result<(), DriverError> {
    use tokio::signal::unix::{SignalKind, signal};
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| DriverError::Signal(e.to_string()))?;
    let (mut int, mut term) = {
        let _guard = rt.enter();
        let int =
            signal(SignalKind::interrupt()).map_err(|e| DriverError::Signal(e.to_string()))?;
        let term =
            signal(SignalKind::terminate()).map_err(|e| DriverError::Signal(e.to_string()))?;
        (int, term)
    };
    std::thread::spawn(move || {
        rt.block_on(async {
            tokio::select! {
                _ = int.recv() => {}
                _ = term.recv() => {}
            }
        });
        let _ = tx.send(Event::Interrupt);
    });
    Ok(())
}

/// `--record`: one CSV row per tick, `time_usec` of the answered state, the observation
/// (contract slot names as the header) and the checked action. Buffered; a write error stops
/// the recording and is reported once at the end, it never stops the control loop.
struct Recorder {
    out: std::io::BufWriter<std::fs::File>,
    line: String,
    path: std::path::PathBuf,
    error: Option<std::io::Error>,
}

impl Recorder {
    fn create(path: &std::path::Path) -> Result<Self, DriverError> {
        use std::io::Write;
        let err = |e: std::io::Error| DriverError::Record {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let f = std::fs::File::create(path).map_err(err)?;
        let mut out = std::io::BufWriter::new(f);
        let mut head = String::from("time_usec");
        for n in crate::contract::OBS_SLOTS {
            head.push(',');
            head.push_str(n);
        }
        for i in 0..crate::contract::ACT_DIM {
            head.push_str(&format!(",action_{i}"));
        }
        writeln!(out, "{head}").map_err(err)?;
        Ok(Recorder {
            out,
            line: String::with_capacity(512),
            path: path.to_path_buf(),
            error: None,
        })
    }

    fn row(&mut self, time_usec: u64, obs: &[f32], act: &[f32]) {
        use std::fmt::Write as _;
        use std::io::Write as _;
        if self.error.is_some() {
            return;
        }
        self.line.clear();
        let _ = write!(self.line, "{time_usec}");
        for v in obs.iter().chain(act) {
            let _ = write!(self.line, ",{v}");
        }
        self.line.push('\n');
        if let Err(e) = self.out.write_all(self.line.as_bytes()) {
            self.error = Some(e);
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        use std::io::Write as _;
        if let Err(e) = self.out.flush() {
            self.error.get_or_insert(e);
        }
        if let Some(e) = &self.error {
            eprintln!("autopilot: warning: --record {}: {e}", self.path.display());
        }
    }
}

fn ms_since(start: Instant, t: Instant) -> u64 {
    u64::try_from(t.saturating_duration_since(start).as_millis()).unwrap_or(u64::MAX)
}

/// In lockstep with several links, how long a batch waits for the states of the vehicles it
/// answered last time before it runs without them. `sitl --vehicles N` steps its vehicles
/// together and sends their states in one burst, so they arrive within tens of microseconds;
/// a vehicle that stops asking (mission done, crashed) costs this once.
pub const BATCH_GATHER: Duration = Duration::from_millis(1);

/// One vehicle the run serves: its connection, its link state machine, its frame encoder.
struct Slot {
    conn: Conn,
    link: PolicyLink,
    enc: Encoder,
    closed: bool,
    /// Answered in the last batch: in lockstep its next state is due now.
    expected: bool,
}

impl Slot {
    fn send(&mut self, report: &mut RunReport, msg: &MavMessage) {
        let raw = *self.enc.encode(msg);
        if self.conn.send_raw(&MAVLinkMessageRaw::V2(raw)).is_err() {
            report.send_errors += 1;
        }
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
    members: Vec<usize>,
    recorder: Option<Recorder>,
}

impl Ticker {
    /// Ticks at `t0`; returns when the last command went out, if any did.
    fn tick(
        &mut self,
        slots: &mut [Slot],
        report: &mut RunReport,
        policy: &mut Policy,
        t0: Instant,
    ) -> Option<Instant> {
        let now_ms = ms_since(self.start, t0);
        self.members.clear();
        // Vehicle i is always row i of a batch of all N (a row without a new state keeps its
        // last observation, and its output is dropped): ONNX Runtime may round a row
        // differently with another batch size or position, and a fleet's flight should not
        // depend on which states happened to arrive together.
        for (i, s) in slots.iter_mut().enumerate() {
            s.expected = false;
            if s.link.prepare(now_ms) {
                self.obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(s.link.last_observation());
                self.members.push(i);
            }
        }
        if self.members.is_empty() {
            return None;
        }
        let n = slots.len();
        let t_inf = Instant::now();
        let res = if n == 1 {
            let mut row = [0.0f32; OBS_DIM];
            row.copy_from_slice(&self.obs[..OBS_DIM]);
            policy
                .run(&row)
                .map(|a| self.act[..ACT_DIM].copy_from_slice(&a))
        } else {
            policy.run_batch(&self.obs, n, &mut self.act)
        };
        report.inference.record(t_inf.elapsed());
        let mut sent = false;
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
            s.expected = true;
            sent = true;
        }
        if !sent {
            return None;
        }
        let done = Instant::now();
        report.tick.record(done - t0);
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
    spawn_signal_watch(tx.clone())?;
    let mut slots = Vec::with_capacity(n);
    for (k, address) in opts.connect.iter().enumerate() {
        let sysid = u8::try_from(usize::from(opts.link.sysid) + k)
            .ok()
            .filter(|&id| id > 0)
            .ok_or_else(|| DriverError::Connect {
                address: address.clone(),
                message: format!(
                    "link {k} would have system id {} (over 255)",
                    usize::from(opts.link.sysid) + k
                ),
            })?;
        let mut conn =
            mavlink::connect::<MavMessage>(address).map_err(|e| DriverError::Connect {
                address: address.clone(),
                message: e.to_string(),
            })?;
        conn.set_protocol_version(mavlink::MavlinkVersion::V2);
        conn.set_allow_recv_any_version(true);
        let conn: Conn = Arc::new(conn);
        spawn_reader(k, conn.clone(), tx.clone());
        let link = PolicyLink::new(LinkConfig {
            sysid,
            ..opts.link.clone()
        });
        let enc = Encoder::new(link.header());
        slots.push(Slot {
            conn,
            link,
            enc,
            closed: false,
            expected: false,
        });
    }
    drop(tx);

    let mut report = RunReport::new();
    let start = Instant::now();
    let end = opts.duration.map(|d| start + d);
    let period = Duration::from_secs_f64(1.0 / opts.link.rate_hz);
    let mut next_slot = start + period;
    let mut last_waiting: Vec<Option<Option<Waiting>>> = vec![None; n];
    let lockstep = opts.link.lockstep;
    let verbose = opts.verbose;
    let prefix = |s: &Slot| -> String {
        if n > 1 {
            format!("autopilot[{}]", s.link.config().sysid)
        } else {
            "autopilot".to_string()
        }
    };
    let mut ticker = Ticker {
        start,
        obs: vec![0.0; n * OBS_DIM],
        act: vec![0.0; n * ACT_DIM],
        members: Vec::with_capacity(n),
        recorder: match &opts.record {
            Some(p) => Some(Recorder::create(p)?),
            None => None,
        },
    };

    // Hands one event to its link. `Some` ends the run.
    let handle = |slots: &mut [Slot], report: &mut RunReport, ev: Event| -> Option<ExitReason> {
        match ev {
            Event::Msg(i, t, h, m) => slots[i].link.handle_message(ms_since(start, t), &h, &m),
            Event::Malformed => report.malformed += 1,
            Event::Closed(i) => {
                slots[i].closed = true;
                if slots.iter().all(|s| s.closed) {
                    return Some(ExitReason::Closed);
                }
            }
            Event::Interrupt => return Some(ExitReason::Interrupted),
        }
        None
    };

    for s in slots.iter_mut() {
        s.link.handle_timeout(0);
    }
    let exit = 'run: loop {
        for s in slots.iter_mut() {
            while let Some(m) = s.link.poll_transmit() {
                s.send(&mut report, &m);
            }
            while let Some(line) = s.link.poll_log() {
                if verbose {
                    // The link's lines already start with "autopilot:"; a fleet's say whose.
                    if n > 1 {
                        eprintln!("[{}] {line}", s.link.config().sysid);
                    } else {
                        eprintln!("{line}");
                    }
                }
            }
        }
        let now = Instant::now();
        let first_timeout = slots
            .iter()
            .map(|s| s.link.poll_timeout())
            .min()
            .unwrap_or(0);
        let mut wake = start + Duration::from_millis(first_timeout);
        if !lockstep {
            wake = wake.min(next_slot);
        }
        if let Some(e) = end {
            wake = wake.min(e);
        }
        let mut ev = match rx.recv_timeout(wake.saturating_duration_since(now)) {
            Ok(ev) => Some(ev),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break 'run ExitReason::Closed,
        };
        // Take everything that is queued, so that a tick sees the newest states.
        while let Some(e) = ev.take() {
            if let Some(x) = handle(&mut slots, &mut report, e) {
                break 'run x;
            }
            ev = rx.try_recv().ok();
        }
        if lockstep {
            // Answer every state that waits, in one batch; with a fleet, first give the
            // vehicles answered last time a moment to send theirs.
            let ready = |s: &Slot, now_ms: u64| s.link.waiting(now_ms).is_none();
            let now_ms = ms_since(start, Instant::now());
            if slots.iter().any(|s| ready(s, now_ms)) {
                let gather_end = Instant::now() + BATCH_GATHER;
                while n > 1 && Instant::now() < gather_end {
                    let now_ms = ms_since(start, Instant::now());
                    if !slots.iter().any(|s| s.expected && !ready(s, now_ms)) {
                        break;
                    }
                    let left = gather_end.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    match rx.recv_timeout(left) {
                        Ok(e) => {
                            if let Some(x) = handle(&mut slots, &mut report, e) {
                                break 'run x;
                            }
                        }
                        Err(RecvTimeoutError::Timeout) => break,
                        Err(RecvTimeoutError::Disconnected) => break 'run ExitReason::Closed,
                    }
                }
                ticker.tick(&mut slots, &mut report, policy, Instant::now());
            }
        }
        let now = Instant::now();
        if !lockstep && now >= next_slot {
            // Slots that ended while we were not ticking count as missed.
            let behind = now.saturating_duration_since(next_slot);
            let skipped = (behind.as_nanos() / period.as_nanos().max(1)) as u64;
            if skipped > 0 {
                // Missed only if a state was there to answer (else there was nothing to do).
                let now_ms = ms_since(start, now);
                if slots.iter().any(|s| s.link.waiting(now_ms).is_none()) {
                    report.missed_deadlines += skipped;
                }
                report.timer_slots += skipped;
                next_slot += period * u32::try_from(skipped).unwrap_or(u32::MAX);
            }
            report.timer_slots += 1;
            let slot_end = next_slot + period;
            if let Some(done) = ticker.tick(&mut slots, &mut report, policy, now)
                && done > slot_end
            {
                report.missed_deadlines += 1;
            }
            next_slot += period;
        }
        let now_ms = ms_since(start, Instant::now());
        for (s, last) in slots.iter_mut().zip(last_waiting.iter_mut()) {
            if now_ms >= s.link.poll_timeout() {
                s.link.handle_timeout(now_ms);
            }
            if verbose {
                // Between states the link always "waits for a state": not worth a line.
                let w = match s.link.waiting(now_ms) {
                    Some(Waiting::State) if s.link.counters().states_received > 0 => None,
                    w => w,
                };
                if *last != Some(w) {
                    match w {
                        Some(w) => eprintln!("{}: {w}", prefix(s)),
                        None => eprintln!("{}: commanding", prefix(s)),
                    }
                    *last = Some(w);
                }
            }
        }
        if slots.iter().all(|s| s.link.vehicle_lost(now_ms)) {
            break 'run ExitReason::VehicleLost;
        }
        if end.is_some_and(|e| Instant::now() >= e) {
            break 'run ExitReason::Duration;
        }
    };
    for s in slots.iter_mut() {
        while let Some(m) = s.link.poll_transmit() {
            s.send(&mut report, &m);
        }
        report.counters += *s.link.counters();
    }
    report.links = n;
    report.exit = Some(exit);
    Ok(report)
}

/// A synthetic vehicle state at tick `k` of a bench: a slow climbing circle around home with a
/// rocking, turning attitude, so every observation differs.
fn synthetic_state(home: &Geo, k: u64, rate_hz: f64) -> HIL_STATE_QUATERNION_DATA {
    let t = k as f64 / rate_hz;
    let ned = nalgebra::Vector3::new(
        5.0 * (0.3 * t).cos(),
        5.0 * (0.3 * t).sin(),
        -2.0 - 0.05 * t,
    );
    let geo = home.from_ned(&ned);
    let (roll, pitch, yaw) = (0.1 * (2.0 * t).sin(), 0.1 * (1.7 * t).cos(), 0.3 * t);
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    // ZYX Euler angles to a quaternion (e.g. PX4 `matrix::Quaternion(Eulerf)`).
    let q = [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ];
    HIL_STATE_QUATERNION_DATA {
        time_usec: (t * 1e6) as u64 + 1,
        attitude_quaternion: q.map(|c| c as f32),
        rollspeed: (0.2 * (2.0 * t).cos()) as f32,
        pitchspeed: (-0.17 * (1.7 * t).sin()) as f32,
        yawspeed: 0.3,
        lat: (geo.lat_deg * 1e7).round() as i32,
        lon: (geo.lon_deg * 1e7).round() as i32,
        alt: (geo.alt_m * 1e3).round() as i32,
        vx: (-150.0 * (0.3 * t).sin()) as i16,
        vy: (150.0 * (0.3 * t).cos()) as i16,
        vz: -5,
        ind_airspeed: 0,
        true_airspeed: 0,
        xacc: 0,
        yacc: 0,
        zacc: -1000,
    }
}

/// `autopilot --bench`: `ticks` control ticks (after 100 warm-up ticks that are not counted)
/// on synthetic states, through the same [`PolicyLink::tick`] and [`Encoder`] as a run, with
/// the mission downloaded from an in-process `MissionServer` over the real protocol.
pub fn bench(policy: &mut Policy, ticks: u64) -> Result<RunReport, DriverError> {
    const WARMUP: u64 = 100;
    let rate_hz = policy.metadata().control_rate_hz;
    let name = policy
        .path()
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let sysid = 1;
    let mut link = PolicyLink::new(LinkConfig {
        sysid,
        rate_hz,
        lockstep: true,
        policy_name: name,
    });
    let home = mission::PX4_SITL_HOME;
    let vehicle = MavHeader {
        system_id: sysid.into(),
        component_id: VEHICLE_COMPID,
        sequence: 0,
    };
    // A square of four gates 10 m from home at 3 m altitude.
    let gates: Vec<mission::Gate> = (0..4)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::FRAC_PI_2;
            mission::Gate::new(
                nalgebra::Vector3::new(10.0 * a.cos(), 10.0 * a.sin(), -3.0),
                a + std::f64::consts::FRAC_PI_2,
            )
        })
        .collect();
    let mut server = MissionServer::new(sysid, VEHICLE_COMPID);
    server.set_items(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        mission::mission_to_items(&mission::Mission::new(home, gates)),
    );
    link.handle_timeout(0);
    link.handle_message(
        0,
        &vehicle,
        &MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: (home.lat_deg * 1e7).round() as i32,
            longitude: (home.lon_deg * 1e7).round() as i32,
            altitude: (home.alt_m * 1e3).round() as i32,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            q: [1.0, 0.0, 0.0, 0.0],
            approach_x: 0.0,
            approach_y: 0.0,
            approach_z: 0.0,
            time_usec: 0,
        }),
    );
    link.handle_message(0, &vehicle, &server.current_message());
    for _ in 0..1000 {
        let mut moved = false;
        while let Some(m) = link.poll_transmit() {
            moved = true;
            server.handle_message(0, sysid, crate::link::AUTOPILOT_COMPID, &m);
        }
        while let Some(m) = server.poll_transmit() {
            moved = true;
            link.handle_message(0, &vehicle, &m);
        }
        if !moved {
            break;
        }
    }
    if link.gate_count() != Some(4) {
        return Err(DriverError::Bench(format!(
            "the synthetic mission did not load (gates: {:?})",
            link.gate_count()
        )));
    }
    let mut enc = Encoder::new(link.header());
    let mut report = RunReport::new();
    let mut scratch = LatencyHistogram::new();
    let mut bytes = 0usize;
    for k in 0..(WARMUP + ticks) {
        let state = MavMessage::HIL_STATE_QUATERNION(synthetic_state(&home, k, rate_hz));
        link.handle_message(0, &vehicle, &state);
        let counted = k >= WARMUP;
        let hist = if counted {
            &mut report.inference
        } else {
            &mut scratch
        };
        let t0 = Instant::now();
        let out = link.tick(0, &mut Timed { policy, hist });
        let Some(out) = out else {
            if link.is_stopped() {
                return Err(DriverError::Bench(format!(
                    "the policy's output was faulty {} ticks in a row (tick {k}; {} NaN/inf and \
                     {} out-of-range values so far): nothing to measure",
                    crate::link::FAULT_RUN_LIMIT,
                    link.counters().non_finite,
                    link.counters().out_of_range
                )));
            }
            return Err(DriverError::Bench(format!(
                "tick {k} produced no command ({})",
                link.waiting(0).map(|w| w.to_string()).unwrap_or_default()
            )));
        };
        let frame = enc.encode(&MavMessage::HIL_ACTUATOR_CONTROLS(out.command));
        bytes += frame.raw_bytes().len();
        let dt = t0.elapsed();
        if counted {
            report.tick.record(dt);
        }
    }
    std::hint::black_box(bytes);
    // Discard the link's own messages (start text, heartbeat) and keep its counters.
    while link.poll_transmit().is_some() {}
    report.counters = *link.counters();
    Ok(report)
}

impl RunReport {
    /// The `name: value` lines of a bench (only the measured ticks are counted).
    pub fn bench_figures(&self) -> String {
        let c = &self.counters;
        format!(
            "ticks: {}\nfaults: {}\ninference_p50_us: {}\ninference_p99_us: {}\ntick_p50_us: {}\ntick_p99_us: {}\ntick_max_us: {:.1}\n",
            self.tick.count(),
            c.faults,
            self.inference.figure(50.0),
            self.inference.figure(99.0),
            self.tick.figure(50.0),
            self.tick.figure(99.0),
            self.tick.max_us(),
        )
    }
}
