//! A MAVLink FTP server (FILE_TRANSFER_PROTOCOL), sans-IO: FTP messages and time in, FTP
//! messages out; the vehicle (`sitl`) and later the autopilot put it on their links.
//!
//! Owns: the payload format, the opcodes and NAK codes of the spec (mavlink-devguide
//! `en/services/ftp.md`), sessions, sequence numbers and resends, bursts, the MAVLink CRC32,
//! and the confinement of every path to one root directory. Its only I/O is the file system
//! below that root. Does not own: MAVLink framing (the caller decodes and encodes the
//! message), sockets, clocks (time is passed in), pacing across links (the caller says how
//! many burst frames a step may send).
//!
//! It follows PX4's server (`src/modules/mavlink/mavlink_ftp.cpp`), its behaviour cited where
//! it is matched and named where it is not (see [`server`] and [`root`]).

pub mod crc32;
pub mod protocol;
pub mod root;
pub mod server;

pub use protocol::{HEADER_LEN, Header, MAX_DATA_LEN, NakCode, PAYLOAD_LEN, Payload, op};
pub use server::{Config, Error, Reply, Request, Server, Stats};
