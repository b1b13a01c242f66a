//! What the vehicles queued, sent: the ground-station frames a datagram each, the policy
//! link's packed, and the `.tlog` of the ground-station link.

use std::io::Write;

use rayon::prelude::*;

use super::{Fleet, Sockets};
use crate::vehicle::{Link, Vehicle};

/// Most bytes of policy-link frames packed into one datagram (design choice: an Ethernet
/// MTU's UDP payload, 1472 bytes, less margin; the link is loopback, where a datagram could be
/// far larger, but a state and its sensors, about 150 bytes, are what is sent).
pub const MAX_POLICY_DATAGRAM: usize = 1400;

/// Fewer vehicles than this flush one after the other: the threads' hand-over costs about what
/// it saves at 32 and 64 vehicles (sending 9 -> 13-15 ms and 21 -> 23-28 ms of their lockstep
/// missions), against 0.20-0.23 -> 0.11-0.17 s at 255 (2026-12-25, 3 runs each alternating).
pub(super) const PARALLEL_FLUSH_MIN: usize = 128;

/// What [`flush`] keeps from turn to turn: the policy datagram being packed, and each
/// vehicle's policy frames of the turn.
#[derive(Default)]
pub(super) struct Outbox {
    packed: Vec<u8>,
    gathered: Vec<Vec<u8>>,
}

/// Sends what the vehicles queued. Ground-station frames go one per datagram, as PX4's
/// `Mavlink::send_finish` sends each message (`src/modules/mavlink/mavlink_main.cpp`). The
/// policy link's frames of one vehicle and one turn (a state: HIL_STATE_QUATERNION and
/// HIL_SENSOR) share a datagram up to [`MAX_POLICY_DATAGRAM`]: MAVLink over UDP is a byte
/// stream cut into datagrams, and the autopilot's reader (the mavlink crate's, which buffers
/// a datagram and parses frame after frame from it) and pymavlink's `parse_buffer` read
/// several frames from one. Issue 19: with 255 vehicles sendto was 43 % of sitl's time, most
/// of it the receiver's side of loopback delivery (a wakeup per datagram).
pub(super) fn flush(
    vehicles: &mut [Vehicle],
    socks: &[Sockets],
    fleet: Option<&mut Fleet>,
    tlog: &mut Option<std::io::BufWriter<std::fs::File>>,
    epoch_us: u64,
    wall_us: u64,
    out: &mut Outbox,
) {
    let parallel = tlog.is_none() && vehicles.len() >= PARALLEL_FLUSH_MIN;
    flush_with(
        vehicles, socks, fleet, tlog, epoch_us, wall_us, out, parallel,
    );
}

/// [`flush`], one vehicle after the other (with the `.tlog`, in the order sent), or with
/// `parallel` each vehicle's ground-station frames sent from the fleet's threads (a socket
/// each) and then its policy frames one vehicle after the other: packed in vehicle order on a
/// shared fleet link, a vehicle's datagrams on its own (sent from two threads to the one
/// autopilot's poller they were slower: 255 vehicles on their own ports, sending 5.0 -> 7.0 s).
#[allow(clippy::too_many_arguments)]
pub(super) fn flush_with(
    vehicles: &mut [Vehicle],
    socks: &[Sockets],
    mut fleet: Option<&mut Fleet>,
    tlog: &mut Option<std::io::BufWriter<std::fs::File>>,
    epoch_us: u64,
    wall_us: u64,
    out: &mut Outbox,
    parallel: bool,
) {
    let Outbox { packed, gathered } = out;
    gathered.resize_with(vehicles.len(), Vec::new);
    if parallel {
        vehicles
            .par_iter_mut()
            .zip(socks.par_iter())
            .zip(gathered.par_iter_mut())
            .for_each(|((v, s), buf)| gather(v, s, wall_us, buf, |_| {}));
        for (s, buf) in socks.iter().zip(gathered.iter()) {
            send_policy(s, buf, packed, fleet.as_deref_mut());
        }
    } else {
        for ((v, s), buf) in vehicles.iter_mut().zip(socks).zip(gathered.iter_mut()) {
            gather(v, s, wall_us, buf, |f| {
                if let Some(t) = tlog.as_mut() {
                    write_tlog(t, epoch_us + wall_us, f);
                }
            });
            send_policy(s, buf, packed, fleet.as_deref_mut());
        }
    }
    if let Some(f) = fleet {
        f.send_packed();
    }
}

/// A vehicle's gathered policy frames `buf` to its peer: on its own socket `s` in datagrams of
/// up to [`MAX_POLICY_DATAGRAM`] (`packed` the one being filled), or packed into the shared
/// fleet link's.
fn send_policy(s: &Sockets, buf: &[u8], packed: &mut Vec<u8>, mut fleet: Option<&mut Fleet>) {
    let Some(p) = s.policy_peer else { return };
    packed.clear();
    let mut at = 0;
    while let Some((n, _, _)) = policy_wire::fleet::frame_at(&buf[at..]) {
        let frame = &buf[at..at + n];
        at += n;
        match (&s.policy, fleet.as_deref_mut()) {
            (Some(sock), _) => {
                if !packed.is_empty() && packed.len() + frame.len() > MAX_POLICY_DATAGRAM {
                    let _ = sock.try_send_to(packed, p);
                    packed.clear();
                }
                packed.extend_from_slice(frame);
            }
            (None, Some(f)) => f.pack(p, frame),
            (None, None) => {}
        }
    }
    if let (false, Some(sock)) = (packed.is_empty(), &s.policy) {
        let _ = sock.try_send_to(packed, p);
    }
}

/// Vehicle `v`'s queued frames: the ground station's sent on its socket `s` (each also to
/// `sent`), the policy link's gathered into `buf` while it has a peer.
fn gather(
    v: &mut Vehicle,
    s: &Sockets,
    wall_us: u64,
    buf: &mut Vec<u8>,
    mut sent: impl FnMut(&[u8]),
) {
    buf.clear();
    while let Some((link, bytes)) = v.poll_transmit() {
        match link {
            Link::Gcs => {
                for peer in s.gcs_peers.targets(wall_us) {
                    let _ = s.gcs.try_send_to(&bytes, peer);
                }
                sent(&bytes);
            }
            Link::Policy if s.policy_peer.is_some() => buf.extend_from_slice(&bytes),
            Link::Policy => {}
        }
    }
}

/// A `.tlog` record: the 64-bit big-endian UNIX time in microseconds, then the frame (the
/// format pymavlink's `mavlogfile`, MAVExplorer and QGroundControl's replay read). A signed
/// frame is logged unsigned (the spec, "Logging": no signatures for an attacker to collect).
pub(super) fn write_tlog(w: &mut impl Write, t_us: u64, frame: &[u8]) {
    let _ = w.write_all(&t_us.to_be_bytes());
    let _ = w.write_all(&policy_wire::signing::strip_signature(frame));
}
