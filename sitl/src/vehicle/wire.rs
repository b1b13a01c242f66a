//! MAVLink framing of UDP datagrams: one datagram in, the frames it holds out; one message in,
//! one MAVLink 2 frame out. The mavlink crate checks CRCs and decodes payloads; this module
//! only finds frame boundaries in a datagram and counts what it had to drop.
//!
//! A datagram may carry several frames back to back (MAVLink over UDP, as PX4 and
//! MAVProxy send it). A frame that is truncated, has a wrong CRC, an unknown incompatibility
//! flag or a payload that does not decode is dropped and counted; bytes that do not start a
//! frame make the rest of the datagram unreadable (counted once). Never panics.
//!
//! Why not the mavlink crate's own reader (the autopilot's stream links use it): its frame
//! decoder (mavlink-core 0.21 `src/frame_decoder.rs`, `FrameDecoder::next_frame`) steps over a
//! candidate with a wrong CRC, an unknown message id or unknown incompatibility flags one byte
//! at a time (`reject_candidate`) and tells its caller nothing, so the counts of dropped frames
//! of this module (the exit report's `*_crc_errors`, `*_malformed_datagrams`) could not be
//! kept. What is shared is the crate's part: payload decoding and encoding (`MavMessage::parse`
//! and `ser`); the checksum is `policy_wire::checksum`'s, the crate's computed faster.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};

use policy_wire::frame::{
    CRC_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2, V1_HEADER_LEN, V2_HEADER_LEN,
};

/// Counters of what arrived on one link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Datagrams received.
    pub datagrams: u64,
    /// Frames decoded into messages.
    pub frames: u64,
    /// Datagrams that held at least one malformed, truncated or wrong-CRC frame, or garbage.
    pub malformed_datagrams: u64,
    /// Frames dropped for a wrong CRC.
    pub crc_errors: u64,
    /// Frames cut short by the end of the datagram.
    pub truncated_frames: u64,
    /// Frames with a valid layout whose message id is not in the common dialect.
    pub unknown_messages: u64,
    /// Frames sent.
    pub sent_frames: u64,
}

/// One decoded frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub msg: MavMessage,
    /// The frame's bytes as received (for telemetry logs).
    pub raw: Vec<u8>,
}

/// Splits `bytes` into MAVLink frames, decoding each; updates `stats`. Frames before a bad
/// one are still returned.
pub fn decode_datagram(bytes: &[u8], stats: &mut LinkStats) -> Vec<Frame> {
    stats.datagrams += 1;
    let mut out = Vec::new();
    let mut bad = false;
    let mut i = 0;
    while i < bytes.len() {
        let rest = &bytes[i..];
        match rest[0] {
            STX_V2 => {
                if rest.len() < 1 + V2_HEADER_LEN {
                    stats.truncated_frames += 1;
                    bad = true;
                    break;
                }
                let len = rest[1] as usize;
                let incompat = rest[2];
                if incompat & !IFLAG_SIGNED != 0 {
                    // Unknown incompatibility flags: the spec says drop the frame; we cannot
                    // know its length, so the rest of the datagram goes too.
                    bad = true;
                    break;
                }
                let sig = if incompat & IFLAG_SIGNED != 0 {
                    SIGNATURE_LEN
                } else {
                    0
                };
                let frame_len = 1 + V2_HEADER_LEN + len + CRC_LEN + sig;
                if rest.len() < frame_len {
                    stats.truncated_frames += 1;
                    bad = true;
                    break;
                }
                match check_frame(&rest[..frame_len]) {
                    Ok(mut f) => {
                        f.raw = rest[..frame_len].to_vec();
                        stats.frames += 1;
                        out.push(f);
                    }
                    Err(e) => {
                        bad = true;
                        count(stats, e);
                    }
                }
                i += frame_len;
            }
            STX_V1 => {
                if rest.len() < 1 + V1_HEADER_LEN {
                    stats.truncated_frames += 1;
                    bad = true;
                    break;
                }
                let len = rest[1] as usize;
                let frame_len = 1 + V1_HEADER_LEN + len + CRC_LEN;
                if rest.len() < frame_len {
                    stats.truncated_frames += 1;
                    bad = true;
                    break;
                }
                match check_frame(&rest[..frame_len]) {
                    Ok(mut f) => {
                        f.raw = rest[..frame_len].to_vec();
                        stats.frames += 1;
                        out.push(f);
                    }
                    Err(e) => {
                        bad = true;
                        count(stats, e);
                    }
                }
                i += frame_len;
            }
            _ => {
                bad = true;
                break;
            }
        }
    }
    if bad {
        stats.malformed_datagrams += 1;
    }
    out
}

#[derive(Debug, Clone, Copy)]
enum FrameError {
    Crc,
    Unknown,
    Payload,
}

fn count(stats: &mut LinkStats, e: FrameError) {
    match e {
        FrameError::Crc => stats.crc_errors += 1,
        FrameError::Unknown => stats.unknown_messages += 1,
        FrameError::Payload => {}
    }
}

fn known(id: u32) -> bool {
    MavMessage::default_message_from_id(id).is_some()
}

/// One whole frame (v1 or v2, its length found by the caller) checked and decoded: a known
/// message id, the checksum (`policy_wire::checksum`, the crate's `has_valid_crc` computed
/// faster), a payload that decodes.
fn check_frame(bytes: &[u8]) -> Result<Frame, FrameError> {
    let (id, sys, comp) = if bytes[0] == STX_V2 {
        (
            u32::from_le_bytes([bytes[7], bytes[8], bytes[9], 0]),
            bytes[5],
            bytes[6],
        )
    } else {
        (u32::from(bytes[5]), bytes[3], bytes[4])
    };
    if !known(id) {
        return Err(FrameError::Unknown);
    }
    let (version, id, seq, payload) = policy_wire::checksum::check(bytes).ok_or(FrameError::Crc)?;
    let msg = MavMessage::parse(version, id, payload).map_err(|_| FrameError::Payload)?;
    Ok(Frame {
        header: MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: seq,
        },
        version,
        msg,
        raw: Vec::new(),
    })
}

/// Encodes `msg` as one MAVLink 2 frame from (`sysid`, `compid`) with sequence `seq`.
pub fn encode_v2(sysid: u8, compid: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut out = [0u8; policy_wire::checksum::MAX_V2_FRAME];
    let n = policy_wire::checksum::encode_v2(&mut out, sysid, compid, seq, msg);
    out[..n].to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, PARAM_REQUEST_LIST_DATA};

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    #[test]
    fn round_trip_single_and_concatenated() {
        let a = encode_v2(255, 190, 7, &hb());
        let b = encode_v2(
            255,
            190,
            8,
            &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
        );
        let mut st = LinkStats::default();
        let f = decode_datagram(&a, &mut st);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].header.system_id, 255);
        assert_eq!(f[0].header.sequence, 7);
        let mut both = a.clone();
        both.extend_from_slice(&b);
        let f = decode_datagram(&both, &mut st);
        assert_eq!(f.len(), 2);
        assert!(matches!(f[1].msg, MavMessage::PARAM_REQUEST_LIST(_)));
        assert_eq!(st.malformed_datagrams, 0);
        assert_eq!(st.frames, 3);
    }

    #[test]
    fn every_truncation_is_counted_never_panics() {
        let a = encode_v2(1, 1, 0, &hb());
        for n in 1..a.len() {
            let mut st = LinkStats::default();
            let f = decode_datagram(&a[..n], &mut st);
            assert!(f.is_empty(), "cut at {n}");
            assert_eq!(st.malformed_datagrams, 1, "cut at {n}");
        }
    }

    #[test]
    fn wrong_crc_is_dropped_and_counted() {
        let mut a = encode_v2(1, 1, 0, &hb());
        let last = a.len() - 1;
        a[last] ^= 0x5A;
        let mut st = LinkStats::default();
        assert!(decode_datagram(&a, &mut st).is_empty());
        assert_eq!(st.crc_errors, 1);
        assert_eq!(st.malformed_datagrams, 1);
    }

    #[test]
    fn garbage_after_a_frame_keeps_the_frame() {
        let mut a = encode_v2(1, 1, 0, &hb());
        a.extend_from_slice(b"hello");
        let mut st = LinkStats::default();
        assert_eq!(decode_datagram(&a, &mut st).len(), 1);
        assert_eq!(st.malformed_datagrams, 1);
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            let mut st = LinkStats::default();
            let _ = decode_datagram(&bytes, &mut st);
            proptest::prop_assert_eq!(st.datagrams, 1);
        }

        #[test]
        fn one_flipped_bit_is_never_accepted(bit in 0usize..(8 * 64)) {
            // Every byte of a MAVLink 2 frame but the STX is under the CRC, and a flipped STX
            // is garbage: any single flipped bit must drop the frame and count it.
            let mut a = encode_v2(1, 1, 3, &hb());
            let byte = bit / 8;
            proptest::prop_assume!(byte < a.len());
            a[byte] ^= 1 << (bit % 8);
            let mut st = LinkStats::default();
            let f = decode_datagram(&a, &mut st);
            proptest::prop_assert!(f.is_empty());
            proptest::prop_assert_eq!(st.malformed_datagrams, 1);
        }
    }
}
