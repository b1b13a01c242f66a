//! The driver's transport: how frames reach the links and leave them. The readers (a thread
//! per stream link, ONE polling thread for every `udpout:` link, ONE thread cutting a shared
//! fleet link's datagrams by system id) turn what arrives into [`Event`]s for the loop; the
//! outlets send what the links queued, a frame at a time on their own connection or packed
//! into a shared link's datagrams ([`Shared`]). What to do with a frame is the loop's
//! (`super`): this module only moves bytes.

use super::Event;
use crate::report::RunReport;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavConnection, MavHeader};
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub(super) type Conn = Arc<dyn MavConnection<MavMessage> + Send + Sync>;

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
pub(super) fn spawn_reader(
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
pub(super) struct Polled {
    pub(super) link: usize,
    pub(super) conn: Conn,
    pub(super) socket: std::net::UdpSocket,
    pub(super) checker: Option<crate::signing::Reading>,
}

/// Reads every link of `links` on ONE thread: it sleeps in poll(2) until a socket has a
/// datagram, then drains each readable socket into `tx`. A fleet of 255 vehicles had 255 reader
/// threads, each woken for every state (255 wake-ups per control step on 2 cores); this is
/// one wake-up for all the states that arrived together. The sockets are made non-blocking
/// (for the connection's sends too: on UDP a send does not wait for the receiver anyway).
pub(super) fn spawn_poller(links: Vec<Polled>, tx: mpsc::Sender<Event>) -> std::io::Result<()> {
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
pub(super) fn open(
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
pub(super) fn udpout_socket(target: &str) -> std::io::Result<UdpSocket> {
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
pub(super) fn spawn_shared_reader(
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

/// Where a slot's frames go.
pub(super) enum Outlet {
    /// Its own connection, a frame per send.
    Own(Conn),
    /// Into `.0`, until [`Shared::send`] packs every slot's frames into the shared link's
    /// datagrams.
    Shared(Vec<u8>),
}

impl Outlet {
    /// Sends `raw` (its own connection), or keeps it for [`Shared::send`].
    pub(super) fn send(&mut self, raw: MAVLinkV2MessageRaw, report: &mut RunReport) {
        match self {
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
pub(super) struct Shared {
    socket: UdpSocket,
    buf: Vec<u8>,
}

impl Shared {
    /// The sender of a shared link's socket.
    pub(super) fn new(socket: UdpSocket) -> Shared {
        Shared {
            socket,
            buf: Vec::with_capacity(policy_wire::fleet::MAX_FLEET_DATAGRAM),
        }
    }

    /// Sends every outlet's pending frames, packed (`policy_wire::fleet::pack`), in order.
    pub(super) fn send<'a>(
        &mut self,
        outlets: impl Iterator<Item = &'a mut Outlet>,
        report: &mut RunReport,
    ) {
        let socket = &self.socket;
        let mut sent = |d: &[u8]| {
            if socket.send(d).is_err() {
                report.send_errors += 1;
            }
        };
        for out in outlets {
            let Outlet::Shared(pending) = out else {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoder::Encoder;
    use mavlink::Message;
    use mavlink::dialects::common::{HEARTBEAT_DATA, SYSTEM_TIME_DATA};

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

    /// The outlets' frames of one pass go out packed: 300 commands of three vehicles (about
    /// 28 KB, under `MAX_FLEET_DATAGRAM`) in one datagram, outlet after outlet, nothing lost.
    #[test]
    fn a_shared_link_packs_every_slot_s_frames_into_few_datagrams() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        tx.connect(rx.local_addr().unwrap()).unwrap();
        let mut shared = Shared::new(tx);
        let mut outlets: Vec<Outlet> = (0..3).map(|_| Outlet::Shared(Vec::new())).collect();
        let mut encoders: Vec<Encoder> = (1..=3u8)
            .map(|id| {
                Encoder::new(MavHeader {
                    system_id: id.into(),
                    component_id: 191,
                    sequence: 0,
                })
            })
            .collect();
        let mut report = RunReport::new();
        // Controls MAVLink 2 cannot cut short: 92-byte frames as in flight (only the zero mode
        // byte at the end goes).
        let cmd = MavMessage::HIL_ACTUATOR_CONTROLS(
            mavlink::dialects::common::HIL_ACTUATOR_CONTROLS_DATA {
                time_usec: 1,
                controls: [0.5; 16],
                mode: mavlink::dialects::common::MavModeFlag::empty(),
                flags: mavlink::dialects::common::HilActuatorControlsFlags::empty(),
            },
        );
        for _ in 0..100 {
            for (o, e) in outlets.iter_mut().zip(encoders.iter_mut()) {
                o.send(*e.encode(&cmd), &mut report);
            }
        }
        shared.send(outlets.iter_mut(), &mut report);
        let mut buf = vec![0u8; 65_536];
        let (mut frames, mut datagrams, mut order) = (0, 0, Vec::new());
        let mut bytes = 0;
        while frames < 300 {
            let n = rx.recv(&mut buf).expect("the packed datagrams");
            assert!(n <= policy_wire::fleet::MAX_FLEET_DATAGRAM, "{n} bytes");
            datagrams += 1;
            bytes += n;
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
        assert_eq!(order, vec![1, 2, 3], "outlet after outlet");
        assert_eq!(bytes, 300 * 92, "whole frames");
        assert_eq!(datagrams, 1, "{datagrams} datagrams for 300 frames");
    }
}
