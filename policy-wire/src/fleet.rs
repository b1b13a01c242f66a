//! One policy link for a whole fleet (`sitl --fleet-port`, `autopilot --shared-link`): every
//! vehicle's frames travel on one UDP socket pair, packed several to a datagram, and each end
//! finds the vehicle of a frame by its MAVLink header, as a MAVLink router does on a link that
//! carries several systems (the MAVLink "Routing" guide: systems are told apart by their system
//! id, not by the link they came on).
//!
//! Why: with a socket per vehicle, 255 vehicles cost 255 datagrams each way per control step,
//! and on 2 cores the kernel's per-datagram work (send, wake-up, receive, about 6-7 us of CPU on
//! each side, measured in issue 19) capped one autopilot flying 255 vehicles at 3.4-4.9x real
//! time. Packed, a step's 255 states fit in one datagram.
//!
//! Whose a frame is ([`system_of`]):
//! - towards the vehicles (sitl's side), the system of its source: only the vehicles'
//!   autopilots (their system id, component 191) talk on the policy link, and each vehicle
//!   refuses and counts whatever else reaches it, as on its own link;
//! - towards the autopilot, a vehicle's own frame (component 1) is that vehicle's; a frame the
//!   vehicle routed from a ground station is the vehicle's its target system names. One that
//!   names none (a broadcast, target system 0) cannot be told apart on a shared link and is
//!   dropped and counted; on the per-vehicle links it still reaches the autopilot.
//!
//! The frame layout is the MAVLink serialization guide's "Packet Format" (v1 and v2 headers,
//! the 13-byte signature when the signed flag is set).

/// Most bytes packed into one datagram of a shared link (design choice: 60 KiB, under the
/// 65,507-byte UDP payload of IPv4 and the loopback interface's 64 KiB MTU, so never
/// fragmented: the link is loopback only, sitl binds it to 127.0.0.1). 255 vehicles' states
/// (about 150 bytes each) go in one datagram, their commands (92 bytes) in one. 16 KiB (three
/// datagrams of states a step) flew 255 vehicles at 12.0-12.3x against 12.6-13.6x (2026-12-24,
/// alternating). A reader must take a whole datagram: pymavlink (`udp` reads 65,535 bytes),
/// both ends here (64 KiB buffers); the mavlink crate's own UDP connection reads ahead only
/// 16 KiB (`mavlink-core` 0.21 `consts::DEFAULT_READ_BUFFER_CAPACITY`) and would cut one.
pub const MAX_FLEET_DATAGRAM: usize = 60 * 1024;

use crate::frame::{
    CRC_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2, V1_HEADER_LEN, V2_HEADER_LEN,
};

/// The frame at the start of `bytes`: its length and its source (system id, component id).
/// None when `bytes` do not start with a whole frame of a known layout (a wrong STX, an
/// unknown incompatibility flag, cut short). The CRC is not checked here: the reader that
/// decodes the frame does.
pub fn frame_at(bytes: &[u8]) -> Option<(usize, u8, u8)> {
    let (len, sys, comp) = match *bytes.first()? {
        STX_V2 => {
            let h = bytes.get(1..1 + V2_HEADER_LEN)?;
            let incompat = h[1];
            if incompat & !IFLAG_SIGNED != 0 {
                return None;
            }
            let sig = if incompat & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            (
                1 + V2_HEADER_LEN + usize::from(h[0]) + CRC_LEN + sig,
                h[4],
                h[5],
            )
        }
        STX_V1 => {
            let h = bytes.get(1..1 + V1_HEADER_LEN)?;
            (1 + V1_HEADER_LEN + usize::from(h[0]) + CRC_LEN, h[2], h[3])
        }
        _ => return None,
    };
    (bytes.len() >= len).then_some((len, sys, comp))
}

/// The system a frame from the vehicles' side belongs to (module docs): its source's when the
/// source is a vehicle (component 1), else the target system its message names (`target`,
/// asked only then), None for a broadcast or no target.
pub fn system_of(sys: u8, comp: u8, target: impl FnOnce() -> Option<u8>) -> Option<u8> {
    if comp == crate::ids::VEHICLE_COMPID {
        return Some(sys);
    }
    target().filter(|&t| t != 0)
}

/// Appends `frame` to the datagram being packed in `buf`, first handing the packed datagram
/// to `send` when `frame` would take it past [`MAX_FLEET_DATAGRAM`].
pub fn pack(buf: &mut Vec<u8>, frame: &[u8], mut send: impl FnMut(&[u8])) {
    if !buf.is_empty() && buf.len() + frame.len() > MAX_FLEET_DATAGRAM {
        send(buf);
        buf.clear();
    }
    buf.extend_from_slice(frame);
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavHeader;
    use mavlink::dialects::common::MavMessage;

    /// `msg` as a frame of MAVLink `version` from `sys`/`comp`.
    fn frame(version: mavlink::MavlinkVersion, sys: u8, comp: u8, msg: &MavMessage) -> Vec<u8> {
        let mut b = Vec::new();
        let h = MavHeader {
            system_id: sys.into(),
            component_id: comp,
            sequence: 7,
        };
        mavlink::write_versioned_msg(&mut b, version, h, msg).unwrap();
        b
    }

    fn v2(sys: u8, comp: u8, msg: &MavMessage) -> Vec<u8> {
        frame(mavlink::MavlinkVersion::V2, sys, comp, msg)
    }

    fn v1(sys: u8, comp: u8, msg: &MavMessage) -> Vec<u8> {
        frame(mavlink::MavlinkVersion::V1, sys, comp, msg)
    }

    #[test]
    fn frames_of_both_versions_are_found_back_to_back_with_their_sources() {
        let hb = MavMessage::HEARTBEAT(crate::heartbeat::autopilot());
        let mut d = v2(3, 191, &hb);
        let a = d.len();
        d.extend(v1(200, 1, &hb));
        let b = d.len();
        assert_eq!(frame_at(&d), Some((a, 3, 191)));
        assert_eq!(frame_at(&d[a..]), Some((b - a, 200, 1)));
        assert_eq!(frame_at(&d[b..]), None, "nothing left");
    }

    #[test]
    fn a_signed_frame_counts_its_signature_and_garbage_or_a_cut_frame_is_none() {
        let hb = MavMessage::HEARTBEAT(crate::heartbeat::autopilot());
        let mut f = v2(9, 191, &hb);
        let n = f.len();
        f[2] |= IFLAG_SIGNED;
        f.extend([0u8; SIGNATURE_LEN]);
        assert_eq!(frame_at(&f), Some((n + SIGNATURE_LEN, 9, 191)));
        assert_eq!(frame_at(&f[..f.len() - 1]), None, "cut by one byte");
        let mut unknown = v2(9, 191, &hb);
        unknown[2] = 0x02;
        assert_eq!(frame_at(&unknown), None, "an unknown incompatibility flag");
        assert_eq!(frame_at(&[0x55, 1, 2, 3]), None);
        assert_eq!(frame_at(&[]), None);
        assert_eq!(frame_at(&[STX_V2, 9]), None, "a header cut short");
    }

    #[test]
    fn a_vehicle_s_frame_is_its_own_and_a_routed_one_its_target_s() {
        assert_eq!(system_of(7, 1, || panic!("not asked")), Some(7));
        assert_eq!(system_of(255, 190, || Some(7)), Some(7), "a GCS's, routed");
        assert_eq!(system_of(255, 190, || Some(0)), None, "a broadcast");
        assert_eq!(system_of(255, 190, || None), None, "no target");
    }

    #[test]
    fn packing_sends_before_a_frame_would_pass_the_bound_and_never_sends_an_empty_datagram() {
        let mut buf = Vec::new();
        let mut sent: Vec<usize> = Vec::new();
        let frame = vec![0u8; 1000];
        // As many whole frames of 1000 bytes as fit in the bound (61 in 60 KiB, 61,440 bytes).
        let per = MAX_FLEET_DATAGRAM / 1000;
        for _ in 0..2 * per + 8 {
            pack(&mut buf, &frame, |d| sent.push(d.len()));
        }
        assert_eq!(sent, vec![per * 1000, per * 1000]);
        assert_eq!(buf.len(), 8_000);
        // A frame larger than the bound still goes, alone.
        let mut buf = Vec::new();
        let mut sent = 0;
        pack(&mut buf, &vec![1u8; MAX_FLEET_DATAGRAM + 1], |_| sent += 1);
        assert_eq!((sent, buf.len()), (0, MAX_FLEET_DATAGRAM + 1));
    }
}
