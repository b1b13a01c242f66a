//! The FILE_TRANSFER_PROTOCOL payload: its 12-byte header, the opcodes and the NAK codes.
//!
//! Source: the MAVLink FTP spec (mavlink/mavlink-devguide `en/services/ftp.md`, "Payload
//! Format", "OpCodes/Command", "NAK Error Information"), the same numbers as PX4's
//! `src/modules/mavlink/mavlink_ftp.h` (`PayloadHeader`, `Opcode`, `ErrorCode`).

/// FILE_TRANSFER_PROTOCOL.payload is `uint8_t[251]` (common.xml).
pub const PAYLOAD_LEN: usize = 251;
/// seq (2), session, opcode, size, req_opcode, burst_complete, padding, offset (4).
pub const HEADER_LEN: usize = 12;
/// Data bytes after the header: 239 (PX4's `kMaxDataLength`, the spec's "12 to (max) 250").
pub const MAX_DATA_LEN: usize = PAYLOAD_LEN - HEADER_LEN;

/// Opcodes (the spec's MAV_FTP_OPCODE).
pub mod op {
    pub const NONE: u8 = 0;
    pub const TERMINATE_SESSION: u8 = 1;
    pub const RESET_SESSIONS: u8 = 2;
    pub const LIST_DIRECTORY: u8 = 3;
    pub const OPEN_FILE_RO: u8 = 4;
    pub const READ_FILE: u8 = 5;
    pub const CREATE_FILE: u8 = 6;
    pub const WRITE_FILE: u8 = 7;
    pub const REMOVE_FILE: u8 = 8;
    pub const CREATE_DIRECTORY: u8 = 9;
    pub const REMOVE_DIRECTORY: u8 = 10;
    pub const OPEN_FILE_WO: u8 = 11;
    pub const TRUNCATE_FILE: u8 = 12;
    pub const RENAME: u8 = 13;
    pub const CALC_FILE_CRC32: u8 = 14;
    pub const BURST_READ_FILE: u8 = 15;
    pub const LIST_DIRECTORY_WITH_TIME: u8 = 16;
    pub const ACK: u8 = 128;
    pub const NAK: u8 = 129;
}

/// NAK codes, sent in `data[0]` (the spec's MAV_FTP_ERR).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum NakCode {
    Fail = 1,
    /// `data[1]` holds the server's errno.
    FailErrno = 2,
    InvalidDataSize = 3,
    InvalidSession = 4,
    NoSessionsAvailable = 5,
    Eof = 6,
    UnknownCommand = 7,
    FileExists = 8,
    FileProtected = 9,
    FileNotFound = 10,
}

/// The header of every request and reply (little-endian, as PX4's packed `PayloadHeader`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Header {
    pub seq: u16,
    pub session: u8,
    pub opcode: u8,
    pub size: u8,
    pub req_opcode: u8,
    pub burst_complete: u8,
    pub offset: u32,
}

/// A whole payload: header and data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Payload {
    pub header: Header,
    pub data: [u8; MAX_DATA_LEN],
}

impl Payload {
    /// Reads a payload from the message field. MAVLink 2 drops trailing zero bytes on the wire
    /// and decoders may hand over fewer than 251 bytes: the rest reads as zero. Bytes past 251
    /// are ignored. Never fails: what the bytes mean is checked by the server.
    pub fn parse(bytes: &[u8]) -> Payload {
        let mut b = [0u8; PAYLOAD_LEN];
        let n = bytes.len().min(PAYLOAD_LEN);
        b[..n].copy_from_slice(&bytes[..n]);
        let mut data = [0u8; MAX_DATA_LEN];
        data.copy_from_slice(&b[HEADER_LEN..]);
        Payload {
            header: Header {
                seq: u16::from_le_bytes([b[0], b[1]]),
                session: b[2],
                opcode: b[3],
                size: b[4],
                req_opcode: b[5],
                burst_complete: b[6],
                offset: u32::from_le_bytes([b[8], b[9], b[10], b[11]]),
            },
            data,
        }
    }

    /// A payload with `data` (at most [`MAX_DATA_LEN`] bytes are kept; `size` says how many).
    pub fn new(mut header: Header, data: &[u8]) -> Payload {
        let n = data.len().min(MAX_DATA_LEN);
        let mut d = [0u8; MAX_DATA_LEN];
        d[..n].copy_from_slice(&data[..n]);
        header.size = n as u8;
        Payload { header, data: d }
    }

    /// The 251 bytes of the message field. Bytes past `size` are zero (PX4's `_reply` clears
    /// them too), so MAVLink 2 trims them from the frame.
    pub fn to_bytes(&self) -> [u8; PAYLOAD_LEN] {
        let h = &self.header;
        let mut b = [0u8; PAYLOAD_LEN];
        b[0..2].copy_from_slice(&h.seq.to_le_bytes());
        b[2] = h.session;
        b[3] = h.opcode;
        b[4] = h.size;
        b[5] = h.req_opcode;
        b[6] = h.burst_complete;
        b[8..12].copy_from_slice(&h.offset.to_le_bytes());
        let n = usize::from(h.size).min(MAX_DATA_LEN);
        b[HEADER_LEN..HEADER_LEN + n].copy_from_slice(&self.data[..n]);
        b
    }

    /// The data bytes the header's `size` covers (at most [`MAX_DATA_LEN`]).
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.header.size).min(MAX_DATA_LEN)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_round_trips_and_short_input_reads_as_zeros() {
        let h = Header {
            seq: 0xBEEF,
            session: 2,
            opcode: op::READ_FILE,
            size: 3,
            req_opcode: 0,
            burst_complete: 1,
            offset: 0x0102_0304,
        };
        let p = Payload::new(h, b"abc");
        let b = p.to_bytes();
        assert_eq!(&b[..12], &[0xEF, 0xBE, 2, 5, 3, 0, 1, 0, 4, 3, 2, 1]);
        assert_eq!(Payload::parse(&b), p);
        // A frame with its trailing zeros trimmed (MAVLink 2) decodes the same.
        assert_eq!(Payload::parse(&b[..15]), p);
        assert_eq!(Payload::parse(&[]).header, Header::default());
        assert_eq!(Payload::parse(&[7u8; 400]).data().len(), 7);
    }
}
