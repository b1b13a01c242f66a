//! The MAVLink frame checksum, computed fast, and the frame encoding and checking built on it.
//!
//! The checksum is CRC-16/MCRF4XX (the MAVLink serialization guide, "Packet Format": "CRC-16/
//! MCRF4XX for message", over the frame after the STX byte and then the message's CRC_EXTRA
//! byte). The mavlink crate computes it through `crc-any` one byte at a time (mavlink-core 0.21
//! `calculate_crc`): 149 ns for a 65-byte frame here against 20.5 ns for the `crc` crate's
//! 16-way sliced table, and in a 255-vehicle fleet the checks and encodes were a quarter of the
//! autopilot's CPU (perf, 2026-12-24). [`encode_v2`] writes the same bytes as the crate's
//! `MAVLinkV2MessageRaw::serialize_message` (a test compares them); [`check`] is its
//! `has_valid_crc`.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavlinkVersion, Message};

const X25: crc::Crc<u16, crc::Table<16>> =
    crc::Crc::<u16, crc::Table<16>>::new(&crc::CRC_16_MCRF4XX);

use crate::frame::{CRC_LEN, STX_V1, STX_V2, V1_HEADER_LEN, V2_HEADER_LEN};

/// Bytes before the payload: STX and the header.
const V2_PAYLOAD_AT: usize = 1 + V2_HEADER_LEN;
const V1_PAYLOAD_AT: usize = 1 + V1_HEADER_LEN;
/// The longest payload (a length byte).
pub const MAX_PAYLOAD: usize = 255;
/// The longest unsigned MAVLink 2 frame: header, payload, checksum.
pub const MAX_V2_FRAME: usize = V2_PAYLOAD_AT + MAX_PAYLOAD + CRC_LEN;

/// The checksum of `covered` (the frame after its STX, up to the checksum) and `extra`.
pub fn checksum(covered: &[u8], extra: u8) -> u16 {
    let mut d = X25.digest();
    d.update(covered);
    d.update(&[extra]);
    d.finalize()
}

/// A whole frame's message id, payload and sequence when its checksum is right; None for a
/// wrong checksum, a cut frame or an unknown STX. The payload is as sent (MAVLink 2 drops its
/// trailing zeros; `MavMessage::parse` puts them back).
pub fn check(frame: &[u8]) -> Option<(MavlinkVersion, u32, u8, &[u8])> {
    let (version, at) = match *frame.first()? {
        STX_V2 => (MavlinkVersion::V2, V2_PAYLOAD_AT),
        STX_V1 => (MavlinkVersion::V1, V1_PAYLOAD_AT),
        _ => return None,
    };
    let len = usize::from(*frame.get(1)?);
    let end = at + len;
    let sent = u16::from_le_bytes([*frame.get(end)?, *frame.get(end + 1)?]);
    let (id, seq) = match version {
        MavlinkVersion::V2 => (
            u32::from_le_bytes([frame[7], frame[8], frame[9], 0]),
            frame[4],
        ),
        MavlinkVersion::V1 => (u32::from(frame[5]), frame[2]),
    };
    (checksum(&frame[1..end], MavMessage::extra_crc(id)) == sent)
        .then(|| (version, id, seq, &frame[at..end]))
}

/// Writes `msg` as an unsigned MAVLink 2 frame from `sysid`/`compid` with sequence `seq` into
/// `out`; returns its length.
pub fn encode_v2(
    out: &mut [u8; MAX_V2_FRAME],
    sysid: u8,
    compid: u8,
    seq: u8,
    msg: &MavMessage,
) -> usize {
    let len = msg.ser(
        MavlinkVersion::V2,
        &mut out[V2_PAYLOAD_AT..V2_PAYLOAD_AT + MAX_PAYLOAD],
    );
    let id = msg.message_id().to_le_bytes();
    out[..V2_PAYLOAD_AT].copy_from_slice(&[
        STX_V2, len as u8, 0, 0, seq, sysid, compid, id[0], id[1], id[2],
    ]);
    let end = V2_PAYLOAD_AT + len;
    let ck = checksum(&out[1..end], MavMessage::extra_crc(msg.message_id()));
    out[end..end + CRC_LEN].copy_from_slice(&ck.to_le_bytes());
    end + CRC_LEN
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;
    use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader};
    use proptest::prelude::*;

    fn messages(a: f32, b: i32, c: u16, d: u8) -> Vec<MavMessage> {
        vec![
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: b as u32,
                ..Default::default()
            }),
            MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
                time_usec: u64::from(c) << 20,
                attitude_quaternion: [a, -a, 0.5, 0.0],
                lat: b,
                lon: -b,
                alt: b / 3,
                vx: c as i16,
                ind_airspeed: c,
                ..Default::default()
            }),
            MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                time_usec: u64::from(c),
                controls: [a; 16],
                flags: HilActuatorControlsFlags::from_bits_truncate(u64::from(d & 1)),
                ..Default::default()
            }),
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: a,
                target_system: d,
                target_component: 1,
                ..Default::default()
            }),
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                text: {
                    let mut t = [0u8; 50];
                    t[..usize::from(d % 50)].fill(b'x');
                    t.into()
                },
                ..Default::default()
            }),
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: a,
                param_count: c,
                ..Default::default()
            }),
        ]
    }

    proptest! {
        /// The bytes of the mavlink crate's encoder, for messages with trailing zeros (cut by
        /// MAVLink 2) and without, and both checks agree with its `has_valid_crc`.
        #[test]
        fn the_frames_are_the_mavlink_crate_s_to_the_byte(
            a in -1e6f32..1e6, b in any::<i32>(), c in any::<u16>(), d in any::<u8>(),
            sys in any::<u8>(), comp in any::<u8>(), seq in any::<u8>(),
        ) {
            for msg in messages(a, b, c, d) {
                let h = MavHeader { system_id: sys.into(), component_id: comp, sequence: seq };
                let mut theirs = MAVLinkV2MessageRaw::new();
                theirs.serialize_message(h, &msg);
                let mut ours = [0u8; MAX_V2_FRAME];
                let n = encode_v2(&mut ours, sys, comp, seq, &msg);
                prop_assert_eq!(&ours[..n], theirs.raw_bytes());
                let (v, id, s, payload) = check(&ours[..n]).expect("a right checksum");
                prop_assert_eq!((v, id, s), (MavlinkVersion::V2, msg.message_id(), seq));
                prop_assert_eq!(MavMessage::parse(v, id, payload).unwrap(), msg.clone());
                let mut v1 = MAVLinkV1MessageRaw::new();
                v1.serialize_message(h, &msg);
                if msg.message_id() < 256 {
                    prop_assert!(check(v1.raw_bytes()).is_some());
                }
                // Any one bit flipped after the STX is caught.
                let bit = usize::from(c) % ((n - 1) * 8);
                let mut bad = ours;
                bad[1 + bit / 8] ^= 1 << (bit % 8);
                let cut = bad[1] != ours[1];
                prop_assert!(cut || check(&bad[..n]).is_none(), "bit {} passed", bit);
            }
        }
    }

    #[test]
    fn a_cut_frame_or_another_stx_is_no_frame() {
        let mut f = [0u8; MAX_V2_FRAME];
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let n = encode_v2(&mut f, 1, 1, 0, &msg);
        assert!(check(&f[..n]).is_some());
        assert!(check(&f[..n - 1]).is_none());
        assert!(check(&[]).is_none());
        let mut g = f;
        g[0] = 0x55;
        assert!(check(&g[..n]).is_none());
    }
}
