//! The thin driver around [`PolicyLink`]: a MAVLink connection per vehicle (the mavlink
//! crate's address syntax) read by one thread each, one loop that moves messages and time into
//! the links and their commands out, Ctrl-C, and the latency figures. When to run a batch, and
//! for whom, is the [`Scheduler`]'s decision; the driver passes it the time.
//!
//! With `--shared-link` ([`RunOptions::shared_link`]) every vehicle is on one UDP socket
//! (`sitl --fleet-port`): one reader thread cuts each datagram into frames and hands each to
//! its vehicle's link (`policy_wire::fleet::system_of`), and what the links send in one pass
//! of the loop is packed into as few datagrams as fit.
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
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkMessageRaw, MavConnection, MavHeader};
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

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

// Messages are moved through the channel once each; boxing them would allocate per message.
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

type Conn = Arc<dyn MavConnection<MavMessage> + Send + Sync>;

/// What one read of a link gave.
// As `Event`: moved once per read; boxing the message would allocate per message.
#[allow(clippy::large_enum_variant)]
enum Read {
    /// An event for the driver.
    Event(Event),
    /// Nothing more now: the socket is drained (a non-blocking one) or was interrupted.
    Drained,
    /// An I/O error, e.g. ICMP "port unreachable" reported on a UDP socket while the vehicle
    /// is not up yet: not fatal, read again later.
    Failed,
    /// The stream ended (TCP, serial, file): the link is closed.
    Closed,
}

/// Reads link `link`'s next message. `datagrams`: the link is UDP, where the end of the data
/// is the end of one datagram (an empty or cut one), not of the connection: it is counted as
/// malformed and reading goes on. Only a stream (TCP, serial, file) closes. With `checker`,
/// every frame is checked first (a signed link).
fn read_one(
    link: usize,
    conn: &Conn,
    datagrams: bool,
    checker: &mut Option<crate::signing::Reading>,
) -> Read {
    let read = match checker.as_mut() {
        Some(c) => c.recv(&**conn),
        None => conn.recv().map(|(h, m)| crate::signing::Checked::Msg(h, m)),
    };
    Read::Event(match read {
        Ok(crate::signing::Checked::Msg(h, m)) => Event::Msg(link, Instant::now(), h, m),
        Ok(crate::signing::Checked::Refused(r)) => Event::Refused(link, r),
        Err(MessageReadError::Parse(_)) => Event::Malformed,
        Err(MessageReadError::Io(e)) => match e.kind() {
            std::io::ErrorKind::UnexpectedEof if datagrams => Event::Malformed,
            std::io::ErrorKind::UnexpectedEof => return Read::Closed,
            std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::Interrupted => return Read::Drained,
            _ => return Read::Failed,
        },
    })
}

/// Reads link `link`'s messages into `tx`, on a thread of its own (a stream, or a UDP link
/// whose socket the driver did not open; see [`spawn_poller`] for the others).
fn spawn_reader(
    link: usize,
    conn: Conn,
    datagrams: bool,
    mut checker: Option<crate::signing::Reading>,
    tx: mpsc::Sender<Event>,
) {
    std::thread::spawn(move || {
        loop {
            let ev = match read_one(link, &conn, datagrams, &mut checker) {
                Read::Event(ev) => ev,
                Read::Drained => continue,
                Read::Failed => {
                    std::thread::sleep(Duration::from_millis(10));
                    continue;
                }
                Read::Closed => {
                    let _ = tx.send(Event::Closed(link));
                    return;
                }
            };
            if tx.send(ev).is_err() {
                return;
            }
        }
    });
}

/// A UDP link read by the poller: its connection and its socket (the same one: the
/// connection's reads return WouldBlock once the socket is drained).
struct Polled {
    link: usize,
    conn: Conn,
    socket: std::net::UdpSocket,
    checker: Option<crate::signing::Reading>,
}

/// Reads every link of `links` on ONE thread: it sleeps in poll(2) until a socket has a
/// datagram, then drains each readable socket into `tx`. A fleet of 255 vehicles had 255 reader
/// threads, each woken for every state (255 wake-ups per control step on 2 cores); this is
/// one wake-up for all the states that arrived together. The sockets are made non-blocking
/// (for the connection's sends too: on UDP a send does not wait for the receiver anyway).
fn spawn_poller(links: Vec<Polled>, tx: mpsc::Sender<Event>) -> std::io::Result<()> {
    use std::os::fd::AsRawFd;
    for l in &links {
        l.socket.set_nonblocking(true)?;
    }
    let mut fds: Vec<libc::pollfd> = links
        .iter()
        .map(|l| libc::pollfd {
            fd: l.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    let nfds = libc::nfds_t::try_from(fds.len())
        .map_err(|_| std::io::Error::other("too many links to poll"))?;
    let mut links = links;
    std::thread::Builder::new()
        .name("udp-poller".into())
        .spawn(move || {
            loop {
                // SAFETY: `fds` is an array of `nfds` initialised pollfd that outlives the
                // call; every fd in it belongs to a socket of `links`, owned by this thread.
                let ready = unsafe { libc::poll(fds.as_mut_ptr(), nfds, -1) };
                if ready < 0 {
                    // EINTR, or a kernel short of memory (ENOMEM): try again shortly.
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                }
                for (fd, l) in fds.iter_mut().zip(links.iter_mut()) {
                    if std::mem::take(&mut fd.revents) == 0 {
                        continue;
                    }
                    // Until it is drained, or reports an error (the read clears it); a UDP
                    // link never closes (`read_one` with `datagrams`).
                    while let Read::Event(ev) = read_one(l.link, &l.conn, true, &mut l.checker) {
                        if tx.send(ev).is_err() {
                            return;
                        }
                    }
                }
            }
        })?;
    Ok(())
}

/// Opens a MAVLink connection. `udpout:HOST:PORT` gets a socket bound to the loopback
/// interface when HOST is a loopback address (the crate binds 0.0.0.0, where any host that
/// reaches the port could talk to the policy link) and connected to HOST:PORT, so that the
/// kernel delivers only the vehicle's datagrams to it.
/// Returns the socket too for `udpout:` (a handle on the connection's own socket, for
/// [`spawn_poller`]).
fn open(
    address: &str,
) -> std::io::Result<(mavlink::Connection<MavMessage>, Option<std::net::UdpSocket>)> {
    use mavlink::Connectable;
    let Some(target) = address.strip_prefix("udpout:") else {
        return Ok((mavlink::connect::<MavMessage>(address)?, None));
    };
    let socket = udpout_socket(target)?;
    let handle = socket.try_clone()?;
    let conn = mavlink::UdpConfig::from_socket(socket, mavlink::UdpMode::Udpout)?
        .connect::<MavMessage>()?;
    Ok((conn, Some(handle)))
}

/// The socket of `udpout:TARGET`: bound to loopback when TARGET is a loopback address (any
/// address otherwise) and connected to TARGET.
fn udpout_socket(target: &str) -> std::io::Result<UdpSocket> {
    let to: std::net::SocketAddr = std::net::ToSocketAddrs::to_socket_addrs(target)?
        .next()
        .ok_or_else(|| std::io::Error::from(std::io::ErrorKind::AddrNotAvailable))?;
    let local: std::net::SocketAddr = match (to.ip().is_loopback(), to.is_ipv4()) {
        (true, true) => (std::net::Ipv4Addr::LOCALHOST, 0).into(),
        (true, false) => (std::net::Ipv6Addr::LOCALHOST, 0).into(),
        (false, true) => (std::net::Ipv4Addr::UNSPECIFIED, 0).into(),
        (false, false) => (std::net::Ipv6Addr::UNSPECIFIED, 0).into(),
    };
    let socket = std::net::UdpSocket::bind(local)?;
    socket.connect(to)?;
    Ok(socket)
}

/// Reads a shared link (`--shared-link`) on a thread of its own: cuts each datagram into
/// frames, checks each (CRC, decoding, signing) and hands it to its vehicle's link,
/// `by_sysid[system]` (the system `policy_wire::fleet::system_of` names). Bounded work per
/// datagram: one pass over its bytes; the rest of a datagram after bytes that start no frame
/// is dropped and counted.
fn spawn_shared_reader(
    socket: UdpSocket,
    by_sysid: Vec<Option<usize>>,
    mut checker: Option<crate::signing::Reading>,
    tx: mpsc::Sender<Event>,
) -> std::io::Result<()> {
    std::thread::Builder::new()
        .name("shared-link".into())
        .spawn(move || {
            let mut buf = vec![0u8; 65_536];
            loop {
                let n = match socket.recv(&mut buf) {
                    Ok(n) => n,
                    // ICMP port unreachable while the vehicles are not up: read again later.
                    Err(_) => {
                        std::thread::sleep(Duration::from_millis(10));
                        continue;
                    }
                };
                let t = Instant::now();
                let d = &buf[..n];
                if d.is_empty() && tx.send(Event::Malformed).is_err() {
                    return;
                }
                let mut at = 0;
                while at < d.len() {
                    let Some((len, sys, comp)) = policy_wire::fleet::frame_at(&d[at..]) else {
                        if tx.send(Event::Malformed).is_err() {
                            return;
                        }
                        break;
                    };
                    let frame = &d[at..at + len];
                    at += len;
                    let ev = shared_frame(frame, sys, comp, t, &by_sysid, checker.as_mut());
                    if tx.send(ev).is_err() {
                        return;
                    }
                }
            }
        })?;
    Ok(())
}

/// The event of one whole frame of a shared link (see [`spawn_shared_reader`]).
fn shared_frame(
    frame: &[u8],
    sys: u8,
    comp: u8,
    t: Instant,
    by_sysid: &[Option<usize>],
    checker: Option<&mut crate::signing::Reading>,
) -> Event {
    use mavlink::Message;
    let decoded = policy_wire::checksum::check(frame)
        .map(|(version, id, seq, payload)| (seq, MavMessage::parse(version, id, payload)));
    let Some((seq, Ok(msg))) = decoded else {
        return Event::Malformed;
    };
    let Some(link) = policy_wire::fleet::system_of(sys, comp, || msg.target_system_id())
        .and_then(|s| by_sysid[usize::from(s)])
    else {
        return Event::Unroutable;
    };
    if let Some(c) = checker
        && let policy_wire::signing::Verdict::Refused(r) = c.check(frame)
    {
        return Event::Refused(link, r);
    }
    let header = MavHeader {
        system_id: sys.into(),
        component_id: comp,
        sequence: seq,
    };
    Event::Msg(link, t, header, msg)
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

/// Where a slot's frames go.
enum Outlet {
    /// Its own connection, a frame per send.
    Own(Conn),
    /// Into `.0`, until [`Shared::send`] packs every slot's frames into the shared link's
    /// datagrams.
    Shared(Vec<u8>),
}

impl Slot {
    fn send(&mut self, report: &mut RunReport, msg: &MavMessage) {
        let mut raw = *self.enc.encode(msg);
        if let Some(s) = self.signer.as_mut() {
            raw = s.sign(&raw);
        }
        match &mut self.out {
            Outlet::Own(conn) => {
                if conn.send_raw(&MAVLinkMessageRaw::V2(raw)).is_err() {
                    report.send_errors += 1;
                }
            }
            Outlet::Shared(pending) => pending.extend_from_slice(raw.raw_bytes()),
        }
    }
}

/// The sending side of a shared link: its socket and the datagram being packed.
struct Shared {
    socket: UdpSocket,
    buf: Vec<u8>,
}

impl Shared {
    /// Sends every slot's pending frames, packed (`policy_wire::fleet::pack`), in slot order.
    fn send(&mut self, slots: &mut [Slot], report: &mut RunReport) {
        let socket = &self.socket;
        let mut sent = |d: &[u8]| {
            if socket.send(d).is_err() {
                report.send_errors += 1;
            }
        };
        for s in slots.iter_mut() {
            let Outlet::Shared(pending) = &mut s.out else {
                continue;
            };
            let mut at = 0;
            while let Some((n, _, _)) = policy_wire::fleet::frame_at(&pending[at..]) {
                policy_wire::fleet::pack(&mut self.buf, &pending[at..at + n], &mut sent);
                at += n;
            }
            pending.clear();
        }
        if !self.buf.is_empty() {
            sent(&self.buf);
            self.buf.clear();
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

/// [`Ticker::sink`]: a non-blocking UDP socket on 127.0.0.1, connected to itself.
fn warm_up_sink() -> Option<UdpSocket> {
    let s = UdpSocket::bind((std::net::Ipv4Addr::LOCALHOST, 0)).ok()?;
    s.connect(s.local_addr().ok()?).ok()?;
    s.set_nonblocking(true).ok()?;
    Some(s)
}

/// One datagram to `sink` and back; returns how many were read (1: loopback delivers within
/// the send).
fn warm_send(sink: &UdpSocket) -> usize {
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
            sh.send(slots, report);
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
        let (mut conn, socket) = open(address).map_err(|e| DriverError::Connect {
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
            None => spawn_reader(k, conn.clone(), datagrams, checker, tx.clone()),
        }
        slots.push(new_slot(opts, sysid, Outlet::Own(conn), signer));
    }
    if !polled.is_empty() {
        spawn_poller(polled, tx.clone()).map_err(|e| DriverError::Connect {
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
    let socket = udpout_socket(target).map_err(|e| fail(e.to_string()))?;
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
    spawn_shared_reader(reader, by_sysid, checker, tx.clone())
        .map_err(|e| fail(format!("starting the shared link's reader: {e}")))?;
    let shared = Shared {
        socket,
        buf: Vec::with_capacity(policy_wire::fleet::MAX_FLEET_DATAGRAM),
    };
    Ok((slots, shared))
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
            sh.send(&mut self.slots, &mut self.report);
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
            sh.send(&mut self.slots, &mut self.report);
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
    use mavlink::Message;
    use mavlink::dialects::common::{HEARTBEAT_DATA, SYSTEM_TIME_DATA};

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

    fn frame(seq: u8, msg: &MavMessage) -> Vec<u8> {
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        };
        let mut b = Vec::new();
        mavlink::write_v2_msg(&mut b, h, msg).unwrap();
        b
    }

    /// The next event within a deadline (no fixed sleep: the poller is a thread).
    fn next(rx: &mpsc::Receiver<Event>) -> Event {
        rx.recv_timeout(Duration::from_secs(10))
            .expect("an event within 10 s")
    }

    #[test]
    fn one_poller_drains_every_link_two_messages_a_datagram_and_counts_an_empty_one() {
        // Three vehicles' sockets, and the autopilot's udpout links to them.
        let vehicles: Vec<std::net::UdpSocket> = (0..3)
            .map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap())
            .collect();
        let (tx, rx) = mpsc::channel();
        let mut polled = Vec::new();
        for (k, v) in vehicles.iter().enumerate() {
            let addr = format!("udpout:{}", v.local_addr().unwrap());
            let (conn, socket) = open(&addr).unwrap();
            let conn: Conn = Arc::new(conn);
            polled.push(Polled {
                link: k,
                conn,
                socket: socket.expect("udpout gives its socket"),
                checker: None,
            });
        }
        let ours: Vec<_> = polled
            .iter()
            .map(|p| p.socket.local_addr().unwrap())
            .collect();
        spawn_poller(polled, tx).unwrap();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let time = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA::default());
        // Link 2 first, then 0: each gets one datagram holding two frames.
        for &k in &[2usize, 0] {
            let mut d = frame(0, &hb);
            d.extend(frame(1, &time));
            vehicles[k].send_to(&d, ours[k]).unwrap();
        }
        let mut got = Vec::new();
        for _ in 0..4 {
            match next(&rx) {
                Event::Msg(k, _, h, m) => got.push((k, h.sequence, m.message_id())),
                _ => panic!("expected messages"),
            }
        }
        got.sort();
        assert_eq!(got, vec![(0, 0, 0), (0, 1, 2), (2, 0, 0), (2, 1, 2)]);
        // An empty datagram on link 1 is malformed; the link still reads the next one.
        vehicles[1].send_to(&[], ours[1]).unwrap();
        assert!(matches!(next(&rx), Event::Malformed));
        vehicles[1].send_to(&frame(5, &hb), ours[1]).unwrap();
        match next(&rx) {
            Event::Msg(1, _, h, _) => assert_eq!(h.sequence, 5),
            _ => panic!("expected link 1's heartbeat"),
        }
    }

    fn frame_of(sys: u8, comp: u8, msg: &MavMessage) -> Vec<u8> {
        let h = MavHeader {
            system_id: sys.into(),
            component_id: comp,
            sequence: 0,
        };
        let mut b = Vec::new();
        mavlink::write_v2_msg(&mut b, h, msg).unwrap();
        b
    }

    fn shared_event(frame: &[u8], checker: Option<&mut crate::signing::Reading>) -> Event {
        // Vehicles of system ids 3 and 4 on links 0 and 1.
        let mut by_sysid = vec![None; 256];
        by_sysid[3] = Some(0);
        by_sysid[4] = Some(1);
        let (_, sys, comp) = policy_wire::fleet::frame_at(frame).expect("a whole frame");
        shared_frame(frame, sys, comp, Instant::now(), &by_sysid, checker)
    }

    fn command_to(target_system: u8) -> MavMessage {
        MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
            target_system,
            target_component: 191,
            ..Default::default()
        })
    }

    /// On a shared link a vehicle's own frame goes to its link, a ground station's frame routed
    /// by a vehicle to the link its target system names; a broadcast, a frame of another system
    /// and a corrupt one go nowhere, each counted as what it is.
    #[test]
    fn a_shared_link_sorts_frames_by_vehicle_and_target_and_counts_the_rest() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert!(matches!(
            shared_event(&frame_of(4, 1, &hb), None),
            Event::Msg(1, _, h, MavMessage::HEARTBEAT(_)) if h.system_id == 4
        ));
        assert!(matches!(
            shared_event(&frame_of(255, 190, &command_to(3)), None),
            Event::Msg(0, _, h, MavMessage::COMMAND_LONG(_)) if h.system_id == 255
        ));
        assert!(matches!(
            shared_event(&frame_of(255, 190, &command_to(0)), None),
            Event::Unroutable
        ));
        assert!(matches!(
            shared_event(&frame_of(9, 1, &hb), None),
            Event::Unroutable
        ));
        assert!(matches!(
            shared_event(&frame_of(255, 190, &hb), None),
            Event::Unroutable
        ));
        let mut bad = frame_of(3, 1, &hb);
        let last = bad.len() - 1;
        bad[last] ^= 0xFF;
        assert!(matches!(shared_event(&bad, None), Event::Malformed));
    }

    /// A signed shared link refuses an unsigned frame, on the link of the vehicle it is for, and
    /// takes a frame signed with the key.
    #[test]
    fn a_signed_shared_link_checks_every_frame() {
        let key = policy_wire::signing::SecretKey::from_bytes([5; 32]);
        let (mut reading, _senders) = crate::signing::shared(key.clone(), 2);
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let unsigned = frame_of(4, 1, &hb);
        assert!(matches!(
            shared_event(&unsigned, Some(&mut reading)),
            Event::Refused(1, policy_wire::signing::Refusal::Unsigned)
        ));
        let mut signer = policy_wire::signing::Signer::new(key, 0);
        let signed = signer.sign(&unsigned).expect("a MAVLink 2 frame is signed");
        let signed = &signed[..];
        assert!(matches!(
            shared_event(signed, Some(&mut reading)),
            Event::Msg(1, _, _, MavMessage::HEARTBEAT(_))
        ));
    }

    /// The slots' frames of one pass go out packed: 300 commands of three vehicles (about 28 KB,
    /// under `MAX_FLEET_DATAGRAM`) in one datagram, slot after slot, nothing lost.
    #[test]
    fn a_shared_link_packs_every_slot_s_frames_into_few_datagrams() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        tx.connect(rx.local_addr().unwrap()).unwrap();
        let mut shared = Shared {
            socket: tx,
            buf: Vec::new(),
        };
        let opts = RunOptions {
            connect: vec!["udpout:127.0.0.1:9".into(); 3],
            link: LinkConfig {
                sysid: 1,
                rate_hz: 50.0,
                lockstep: true,
                policy_name: "test".into(),
                expect: None,
                allow_mismatch: false,
                obs_stack: 1,
            },
            duration: None,
            verbose: false,
            record: None,
            signing_key: None,
            policies_dir: None,
            policy_crc32: 0,
            warm_up: false,
            shared_link: true,
        };
        let mut slots: Vec<Slot> = (1..=3)
            .map(|id| new_slot(&opts, id, Outlet::Shared(Vec::new()), None))
            .collect();
        let mut report = RunReport::new();
        let cmd = MavMessage::HIL_ACTUATOR_CONTROLS(Default::default());
        for _ in 0..100 {
            for s in slots.iter_mut() {
                s.send(&mut report, &cmd);
            }
        }
        shared.send(&mut slots, &mut report);
        let mut buf = vec![0u8; 65_536];
        let (mut frames, mut datagrams, mut order) = (0, 0, Vec::new());
        while frames < 300 {
            let n = rx.recv(&mut buf).expect("the packed datagrams");
            assert!(n <= policy_wire::fleet::MAX_FLEET_DATAGRAM, "{n} bytes");
            datagrams += 1;
            let mut at = 0;
            while let Some((len, sys, _)) = policy_wire::fleet::frame_at(&buf[at..n]) {
                at += len;
                frames += 1;
                if order.last() != Some(&sys) {
                    order.push(sys);
                }
            }
            assert_eq!(at, n, "whole frames only");
        }
        assert_eq!(report.send_errors, 0);
        assert_eq!(order, vec![1, 2, 3], "slot after slot");
        assert_eq!(datagrams, 1, "{datagrams} datagrams for 300 frames");
    }
}
