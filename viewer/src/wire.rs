//! MAVLink frames in and out of byte buffers: a UDP datagram (or a `.tlog` record) in, the
//! frames it holds out, with a count of everything that had to be dropped; one message in,
//! one MAVLink 2 frame out. The mavlink crate checks CRCs and decodes payloads; this module
//! only finds frame boundaries. Never panics on any input.
//!
//! Not the crate's own reader: its frame decoder steps over a bad candidate one byte at a time
//! and tells the caller nothing (mavlink-core 0.21 `src/frame_decoder.rs`), and the viewer
//! counts what it drops (the exit report, the page's counters).

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

/// Start-of-frame markers (MAVLink serialization guide, "Packet Format").
pub const STX_V1: u8 = 0xFE;
pub const STX_V2: u8 = 0xFD;
/// Header bytes after the STX: v2 len, incompat, compat, seq, sysid, compid, msgid[3].
const V2_HEADER_LEN: usize = 9;
/// v1: len, seq, sysid, compid, msgid.
const V1_HEADER_LEN: usize = 5;
const CRC_LEN: usize = 2;
/// The signature block of a signed MAVLink 2 frame: link id, 6-byte timestamp, 6-byte signature.
const SIGNATURE_LEN: usize = 13;
/// MAVLINK_IFLAG_SIGNED, the only incompatibility flag of the standard.
const IFLAG_SIGNED: u8 = 0x01;

/// What was received, and what of it was dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WireCounts {
    /// Datagrams (or log records) read.
    pub datagrams: u64,
    /// Frames decoded into messages.
    pub frames: u64,
    /// Datagrams with at least one bad frame or bytes that start no frame.
    pub malformed: u64,
    /// Frames with a wrong CRC.
    pub crc_errors: u64,
    /// Frames cut short.
    pub truncated: u64,
    /// Frames whose message id the common dialect does not have.
    pub unknown: u64,
}

impl WireCounts {
    /// Everything dropped.
    pub fn dropped(&self) -> u64 {
        self.malformed + self.crc_errors + self.truncated + self.unknown
    }
}

/// One decoded frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub sysid: u8,
    pub compid: u8,
    pub msg: MavMessage,
}

/// Why a frame at the start of a buffer could not be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// The first byte is no STX.
    NoStart,
    /// The buffer ends inside the frame.
    Truncated,
    /// Unknown incompatibility flags: the length cannot be known.
    BadFlags,
    /// A complete frame (of this many bytes) with a wrong CRC.
    Crc(usize),
    /// A complete frame (of this many bytes) with a message id the dialect lacks.
    Unknown(usize),
    /// A complete frame (of this many bytes) whose payload does not decode.
    Payload(usize),
}

/// Reads the frame at the start of `bytes`: the frame and its length in bytes.
pub fn read_frame(bytes: &[u8]) -> Result<(Frame, usize), FrameError> {
    match bytes.first() {
        Some(&STX_V2) => {
            if bytes.len() < 1 + V2_HEADER_LEN {
                return Err(FrameError::Truncated);
            }
            let (len, incompat) = (bytes[1] as usize, bytes[2]);
            if incompat & !IFLAG_SIGNED != 0 {
                return Err(FrameError::BadFlags);
            }
            let sig = if incompat & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            let n = 1 + V2_HEADER_LEN + len + CRC_LEN + sig;
            if bytes.len() < n {
                return Err(FrameError::Truncated);
            }
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.as_mut_slice()[..n].copy_from_slice(&bytes[..n]);
            let id = raw.message_id();
            if MavMessage::default_message_from_id(id).is_none() {
                return Err(FrameError::Unknown(n));
            }
            if !raw.has_valid_crc::<MavMessage>() {
                return Err(FrameError::Crc(n));
            }
            let msg = MavMessage::parse(MavlinkVersion::V2, id, raw.payload())
                .map_err(|_| FrameError::Payload(n))?;
            Ok((
                Frame {
                    // The v2 header's system id is one byte; the crate widens it.
                    sysid: u8::try_from(raw.system_id()).unwrap_or(u8::MAX),
                    compid: raw.component_id(),
                    msg,
                },
                n,
            ))
        }
        Some(&STX_V1) => {
            if bytes.len() < 1 + V1_HEADER_LEN {
                return Err(FrameError::Truncated);
            }
            let n = 1 + V1_HEADER_LEN + bytes[1] as usize + CRC_LEN;
            if bytes.len() < n {
                return Err(FrameError::Truncated);
            }
            let mut raw = MAVLinkV1MessageRaw::new();
            raw.as_mut_slice()[..n].copy_from_slice(&bytes[..n]);
            let id = u32::from(raw.message_id());
            if MavMessage::default_message_from_id(id).is_none() {
                return Err(FrameError::Unknown(n));
            }
            if !raw.has_valid_crc::<MavMessage>() {
                return Err(FrameError::Crc(n));
            }
            let msg = MavMessage::parse(MavlinkVersion::V1, id, raw.payload())
                .map_err(|_| FrameError::Payload(n))?;
            Ok((
                Frame {
                    sysid: raw.system_id(),
                    compid: raw.component_id(),
                    msg,
                },
                n,
            ))
        }
        _ => Err(FrameError::NoStart),
    }
}

/// Splits a datagram into frames (several may share one, back to back), counting drops. A
/// complete frame that is bad is stepped over; bytes that start no frame end the datagram.
pub fn decode_datagram(bytes: &[u8], counts: &mut WireCounts) -> Vec<Frame> {
    counts.datagrams += 1;
    let mut out = Vec::new();
    let mut bad = false;
    let mut i = 0;
    while i < bytes.len() {
        match read_frame(&bytes[i..]) {
            Ok((f, n)) => {
                counts.frames += 1;
                out.push(f);
                i += n;
            }
            Err(e) => {
                bad = true;
                match e {
                    FrameError::Crc(n) => {
                        counts.crc_errors += 1;
                        i += n;
                    }
                    FrameError::Unknown(n) => {
                        counts.unknown += 1;
                        i += n;
                    }
                    FrameError::Payload(n) => i += n,
                    FrameError::Truncated => {
                        counts.truncated += 1;
                        break;
                    }
                    FrameError::NoStart | FrameError::BadFlags => break,
                }
            }
        }
    }
    if bad {
        counts.malformed += 1;
    }
    out
}

/// `msg` as one MAVLink 2 frame from (`sysid`, `compid`) with sequence number `seq`.
pub fn encode_v2(sysid: u8, compid: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: u32::from(sysid),
            component_id: compid,
            sequence: seq,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA};

    fn two_frames() -> Vec<u8> {
        let mut b = encode_v2(1, 1, 0, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        b.extend(encode_v2(
            1,
            1,
            1,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                x: 1.0,
                ..Default::default()
            }),
        ));
        b
    }

    #[test]
    fn two_frames_in_one_datagram() {
        let mut c = WireCounts::default();
        let f = decode_datagram(&two_frames(), &mut c);
        assert_eq!(f.len(), 2);
        assert_eq!((f[0].sysid, f[0].compid), (1, 1));
        assert_eq!(c.dropped(), 0);
    }

    #[test]
    fn every_cut_and_every_bit_flip_is_dropped_or_decoded_never_a_panic() {
        let b = two_frames();
        let first_len = read_frame(&b).unwrap().1;
        for cut in 1..b.len() {
            let mut c = WireCounts::default();
            let f = decode_datagram(&b[..cut], &mut c);
            assert!(f.len() <= 1);
            if cut != first_len {
                assert!(c.dropped() > 0, "cut {cut} dropped silently");
            }
        }
        for bit in 0..b.len() * 8 {
            let mut x = b.clone();
            x[bit / 8] ^= 1 << (bit % 8);
            let mut c = WireCounts::default();
            let f = decode_datagram(&x, &mut c);
            assert!(
                f.len() == 2 || c.dropped() > 0,
                "bit {bit} dropped silently"
            );
        }
    }
}
