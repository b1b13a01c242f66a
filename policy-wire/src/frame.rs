//! The MAVLink frame layout, one definition for every reader and writer of raw frames here
//! (the serialization guide, "Packet Format"): the start markers, the headers after them, the
//! checksum, and the signature block of a signed MAVLink 2 frame (`crate::signing`'s
//! `IFLAG_SIGNED` and `SIGNATURE_LEN`).

/// MAVLink 1's start-of-frame marker.
pub const STX_V1: u8 = 0xFE;
/// MAVLink 2's start-of-frame marker.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 2's header after the STX byte: len, incompat, compat, seq, sysid, compid, msgid[3].
pub const V2_HEADER_LEN: usize = 9;
/// MAVLink 1's header after the STX byte: len, seq, sysid, compid, msgid.
pub const V1_HEADER_LEN: usize = 5;
/// The checksum after the payload.
pub const CRC_LEN: usize = 2;
pub use crate::signing::{IFLAG_SIGNED, SIGNATURE_LEN};
