//! MAVLink 2 message signing, one implementation for both ends of the policy link and for the
//! vehicle's ground-station link: the secret key and its file, signing outgoing frames,
//! checking incoming ones, and stripping signatures for telemetry logs.
//!
//! The layout and the rules are the MAVLink developer guide's (`en/guide/message_signing.md`,
//! cited as "the spec" below):
//! - a signed frame has incompatibility flag 0x01 and 13 more bytes after the CRC: link id (1),
//!   timestamp (6, little-endian, 10 us units since 2015-01-01 00:00 GMT), signature (6);
//! - signature = first 48 bits of SHA-256(secret key + header + payload + CRC + link id +
//!   timestamp); the header starts with the 0xFD magic byte, as in the C library and pymavlink,
//!   so the hashed bytes are the whole frame before the signature;
//! - a signed frame is refused when its signature does not match, when its timestamp is not
//!   newer than the last one of its (system, component, link id) stream, or when it is more
//!   than one minute (6,000,000 units) behind the local timestamp;
//! - the local timestamp is the greater of the clock and the newest correctly signed timestamp
//!   seen; each frame sent carries a timestamp at least one more than the previous one.
//!
//! Why not the mavlink crate's `SigningData` (feature `mav2-message-signing`): its reader
//! drops a refused frame inside `recv` and says neither that it did nor why, so refusals could
//! not be counted or reported; and its unsigned-frame rule is all or nothing
//! (`allow_unsigned`), with no per-message exception such as RADIO_STATUS. The hashing is the
//! same: the `sha2` crate's SHA-256.
//!
//! Every function here is total: any bytes in, a verdict out, never a panic.

use mavlink::Message;
use mavlink::dialects::common::MavMessage;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::Path;

/// Length of the secret key (spec, "Secret Key Management": 32 bytes).
pub const KEY_LEN: usize = 32;
/// The signed-frame incompatibility flag (MAVLINK_IFLAG_SIGNED, serialization guide).
pub const IFLAG_SIGNED: u8 = 0x01;
/// The signature block: link id (1) + timestamp (6) + signature (6).
pub const SIGNATURE_LEN: usize = 13;
use crate::frame::{CRC_LEN, STX_V2, V2_HEADER_LEN};
/// STX and the MAVLink 2 header.
const HEADER_LEN: usize = 1 + V2_HEADER_LEN;
/// One minute in timestamp units of 10 us (spec, "Timestamp Handling": 6 million).
pub const STALE_UNITS: u64 = 6_000_000;
/// 2015-01-01 00:00:00 GMT in UNIX seconds (spec: "an offset in seconds of 1420070400").
const EPOCH_2015_UNIX_S: u64 = 1_420_070_400;
/// The 48-bit timestamp's range.
const TIMESTAMP_MASK: u64 = (1 << 48) - 1;
/// Streams remembered per checker. Only correctly signed frames make one, so only a key
/// holder can fill the table; the bound keeps even a misbehaving one from growing it without
/// limit. When full, the stream heard least recently is forgotten (see [`Checker::check_at`]).
const MAX_STREAMS: usize = 256;

/// Messages accepted unsigned while a key is set: PX4's list
/// (`src/modules/mavlink/mavlink_sign_control.cpp`, `unsigned_messages`: RADIO_STATUS,
/// ADSB_VEHICLE, COLLISION), after the spec's suggestion that RADIO_STATUS is always accepted
/// "to make life easier for telemetry radios". None of them commands anything here.
pub const ACCEPTED_UNSIGNED: [u32; 3] = [109, 246, 247];

/// The 32-byte secret. Never printed: `Debug` shows no byte of it.
#[derive(Clone, PartialEq, Eq)]
pub struct SecretKey([u8; KEY_LEN]);

impl std::fmt::Debug for SecretKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SecretKey(..)")
    }
}

/// Why a key could not be had. The messages never contain the key or the file's content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeyError {
    /// The file could not be read.
    Io(String),
    /// The file is readable or writable by its group or others.
    Mode(u32),
    /// The file belongs to another user.
    Owner { file_uid: u32, our_uid: u32 },
    /// The content is not 64 hexadecimal characters (surrounding white space allowed).
    Format,
    /// All 32 bytes are zero: PX4 and the spec take that as "signing disabled".
    Blank,
}

impl std::fmt::Display for KeyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KeyError::Io(e) => write!(f, "cannot read the key file: {e}"),
            KeyError::Mode(m) => write!(
                f,
                "the key file has mode {m:04o}; it must be readable by its owner only (chmod 600)"
            ),
            KeyError::Owner { file_uid, our_uid } => write!(
                f,
                "the key file belongs to uid {file_uid}, not to this user (uid {our_uid})"
            ),
            KeyError::Format => {
                f.write_str("the key file must hold the 32-byte key as 64 hexadecimal characters")
            }
            KeyError::Blank => f.write_str("the key is all zeros, which means signing disabled"),
        }
    }
}

impl std::error::Error for KeyError {}

/// Largest key file read: 64 characters and some white space; a larger file is not a key.
const MAX_KEY_FILE: u64 = 256;

impl SecretKey {
    /// A key from its bytes.
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        SecretKey(bytes)
    }

    /// The key's bytes (to sign with; never to print).
    pub fn bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }

    /// Whether this is the all-zero key (signing disabled, as PX4's `is_array_all_zeros`).
    pub fn is_blank(&self) -> bool {
        self.0.iter().all(|&b| b == 0)
    }

    /// Parses 64 hexadecimal characters, white space around them allowed.
    pub fn from_hex(text: &str) -> Result<Self, KeyError> {
        let t = text.trim().as_bytes();
        if t.len() != 2 * KEY_LEN {
            return Err(KeyError::Format);
        }
        let mut out = [0u8; KEY_LEN];
        for (i, pair) in t.chunks_exact(2).enumerate() {
            let hi = hex_digit(pair[0]).ok_or(KeyError::Format)?;
            let lo = hex_digit(pair[1]).ok_or(KeyError::Format)?;
            out[i] = (hi << 4) | lo;
        }
        let key = SecretKey(out);
        if key.is_blank() {
            return Err(KeyError::Blank);
        }
        Ok(key)
    }

    /// Reads a key file: it must belong to this user and be readable by nobody else (mode
    /// 0600 or stricter, as PX4 creates its key file with `PX4_O_MODE_600`), and hold the key
    /// as 64 hexadecimal characters.
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        use std::io::Read;
        let file = std::fs::File::open(path).map_err(|e| KeyError::Io(e.to_string()))?;
        let meta = file.metadata().map_err(|e| KeyError::Io(e.to_string()))?;
        check_permissions(&meta)?;
        if !meta.is_file() {
            return Err(KeyError::Io("not a regular file".into()));
        }
        let mut text = String::new();
        file.take(MAX_KEY_FILE + 1)
            .read_to_string(&mut text)
            .map_err(|_| KeyError::Format)?;
        if text.len() as u64 > MAX_KEY_FILE {
            return Err(KeyError::Format);
        }
        SecretKey::from_hex(&text)
    }
}

#[cfg(unix)]
fn check_permissions(meta: &std::fs::Metadata) -> Result<(), KeyError> {
    use std::os::unix::fs::MetadataExt;
    let mode = meta.mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(KeyError::Mode(mode));
    }
    // SAFETY: geteuid has no preconditions and cannot fail (POSIX).
    let our_uid = unsafe { libc::geteuid() };
    if meta.uid() != our_uid {
        return Err(KeyError::Owner {
            file_uid: meta.uid(),
            our_uid,
        });
    }
    Ok(())
}

#[cfg(not(unix))]
fn check_permissions(_meta: &std::fs::Metadata) -> Result<(), KeyError> {
    Ok(())
}

fn hex_digit(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// The signing timestamp of the system clock: 10 us units since 2015-01-01 GMT (0 before).
pub fn clock_timestamp() -> u64 {
    let us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros())
        .unwrap_or(0);
    let since = us.saturating_sub(u128::from(EPOCH_2015_UNIX_S) * 1_000_000) / 10;
    u64::try_from(since).unwrap_or(u64::MAX) & TIMESTAMP_MASK
}

/// The 48-bit signature of `signed_part` (a frame up to and including its timestamp).
fn signature(key: &SecretKey, signed_part: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key.0);
    h.update(signed_part);
    let d = h.finalize();
    let mut out = [0u8; 6];
    out.copy_from_slice(&d[..6]);
    out
}

/// The length without signature of the MAVLink 2 frame at the start of `frame`, if the
/// bytes hold a whole one.
fn layout(frame: &[u8]) -> Option<usize> {
    if frame.len() < HEADER_LEN + CRC_LEN || frame[0] != STX_V2 {
        return None;
    }
    let unsigned_len = HEADER_LEN + usize::from(frame[1]) + CRC_LEN;
    (frame.len() >= unsigned_len).then_some(unsigned_len)
}

fn msg_id(frame: &[u8]) -> u32 {
    u32::from_le_bytes([frame[7], frame[8], frame[9], 0])
}

/// Rewrites the CRC of the unsigned part `f` (after a change of its flags).
fn recrc(f: &mut [u8]) {
    let end = f.len() - CRC_LEN;
    let crc = mavlink::calculate_crc(&f[1..end], MavMessage::extra_crc(msg_id(f)));
    f[end..].copy_from_slice(&crc.to_le_bytes());
}

/// Signs outgoing frames of one link.
#[derive(Debug)]
pub struct Signer {
    key: SecretKey,
    link_id: u8,
    /// The last timestamp sent.
    last: u64,
}

impl Signer {
    /// A signer for link `link_id` (the spec: "normally the same as the channel").
    pub fn new(key: SecretKey, link_id: u8) -> Self {
        Signer {
            key,
            link_id,
            last: 0,
        }
    }

    /// Never sign with a timestamp below `t` (SETUP_SIGNING's initial_timestamp; a newer
    /// correctly signed frame received).
    pub fn advance_to(&mut self, t: u64) {
        self.last = self.last.max(t & TIMESTAMP_MASK);
    }

    /// Signs the unsigned MAVLink 2 frame `frame` with the clock's timestamp (or one more
    /// than the last, if that is later). Returns `None` for anything else (a MAVLink 1 frame,
    /// a signed one, bytes that are not a frame): those are never signed.
    pub fn sign(&mut self, frame: &[u8]) -> Option<Vec<u8>> {
        let t = clock_timestamp().max(self.last.saturating_add(1)) & TIMESTAMP_MASK;
        self.sign_at(frame, t)
    }

    /// [`Signer::sign`] with timestamp `t` (for tests and known vectors).
    pub fn sign_at(&mut self, frame: &[u8], t: u64) -> Option<Vec<u8>> {
        let unsigned_len = layout(frame)?;
        if frame[2] != 0 || frame.len() != unsigned_len {
            return None;
        }
        let mut out = Vec::with_capacity(unsigned_len + SIGNATURE_LEN);
        out.extend_from_slice(frame);
        out[2] |= IFLAG_SIGNED;
        recrc(&mut out);
        out.push(self.link_id);
        out.extend_from_slice(&t.to_le_bytes()[..6]);
        let sig = signature(&self.key, &out);
        out.extend_from_slice(&sig);
        self.last = self.last.max(t);
        Some(out)
    }
}

/// Why an incoming frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Unsigned (or MAVLink 1) while a key is set, and not one of [`ACCEPTED_UNSIGNED`].
    Unsigned,
    /// The signature does not match the key (another key, or altered bytes).
    BadSignature,
    /// The timestamp is not newer than the last of its stream: a replay.
    Replay,
    /// More than a minute behind the local timestamp.
    Stale,
}

/// What [`Checker::check`] says of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Correctly signed, in order: obey it.
    Signed,
    /// Unsigned but of a kind accepted unsigned ([`ACCEPTED_UNSIGNED`]).
    AcceptedUnsigned,
    /// Drop it.
    Refused(Refusal),
}

/// Counts of refused frames, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefusalCounts {
    pub unsigned: u64,
    pub bad_signature: u64,
    pub replay: u64,
    pub stale: u64,
}

impl RefusalCounts {
    /// All refusals.
    pub fn total(&self) -> u64 {
        self.unsigned + self.bad_signature + self.replay + self.stale
    }

    /// Counts `r`; returns the new total.
    pub fn count(&mut self, r: Refusal) -> u64 {
        match r {
            Refusal::Unsigned => self.unsigned += 1,
            Refusal::BadSignature => self.bad_signature += 1,
            Refusal::Replay => self.replay += 1,
            Refusal::Stale => self.stale += 1,
        }
        self.total()
    }

    /// Adds `o`'s counts.
    pub fn add(&mut self, o: &RefusalCounts) {
        self.unsigned += o.unsigned;
        self.bad_signature += o.bad_signature;
        self.replay += o.replay;
        self.stale += o.stale;
    }
}

/// Checks incoming frames of one link against one key.
#[derive(Debug)]
pub struct Checker {
    key: SecretKey,
    /// The last correctly signed timestamp of each (system, component, link id) stream.
    streams: HashMap<(u8, u8, u8), u64>,
    /// The newest correctly signed timestamp seen.
    newest: u64,
}

impl Checker {
    /// A checker for `key`.
    pub fn new(key: SecretKey) -> Self {
        Checker {
            key,
            streams: HashMap::new(),
            newest: 0,
        }
    }

    /// The newest correctly signed timestamp seen (0 before any).
    pub fn newest(&self) -> u64 {
        self.newest
    }

    /// Checks one whole frame (MAVLink 1 or 2, as the decoder cut it, its CRC checked) against
    /// the clock.
    pub fn check(&mut self, frame: &[u8]) -> Verdict {
        self.check_at(frame, clock_timestamp())
    }

    /// [`Checker::check`] with the local clock at `now` (timestamp units).
    pub fn check_at(&mut self, frame: &[u8], now: u64) -> Verdict {
        let Some(unsigned_len) = layout(frame) else {
            // MAVLink 1 (or not a frame): cannot be signed. Its message id is one byte.
            let id = if frame.len() > 5 && frame[0] == 0xFE {
                Some(u32::from(frame[5]))
            } else {
                None
            };
            return unsigned_verdict(id);
        };
        if frame[2] & IFLAG_SIGNED == 0 {
            return unsigned_verdict(Some(msg_id(frame)));
        }
        if frame.len() != unsigned_len + SIGNATURE_LEN {
            return Verdict::Refused(Refusal::BadSignature);
        }
        let (signed_part, sig) = frame.split_at(unsigned_len + 7);
        if signature(&self.key, signed_part) != sig {
            return Verdict::Refused(Refusal::BadSignature);
        }
        let link_id = frame[unsigned_len];
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&frame[unsigned_len + 1..unsigned_len + 7]);
        let t = u64::from_le_bytes(ts);
        let stream = (frame[5], frame[6], link_id);
        if let Some(&last) = self.streams.get(&stream)
            && t <= last
        {
            return Verdict::Refused(Refusal::Replay);
        }
        let local = self.newest.max(now);
        if t.saturating_add(STALE_UNITS) < local {
            return Verdict::Refused(Refusal::Stale);
        }
        if self.streams.len() >= MAX_STREAMS && !self.streams.contains_key(&stream) {
            // Forget the stream heard least recently; its frames older than a minute stay
            // refused as stale, newer ones are taken as the start of a new stream.
            if let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, t)| **t)
                .map(|(k, _)| *k)
            {
                self.streams.remove(&oldest);
            }
        }
        self.streams.insert(stream, t);
        self.newest = self.newest.max(t);
        Verdict::Signed
    }
}

fn unsigned_verdict(id: Option<u32>) -> Verdict {
    match id {
        Some(id) if ACCEPTED_UNSIGNED.contains(&id) => Verdict::AcceptedUnsigned,
        _ => Verdict::Refused(Refusal::Unsigned),
    }
}

/// The frame as a telemetry log should hold it (spec, "Logging": the signed flag cleared and
/// the signature block removed, so that a log gives an attacker no signatures to work on):
/// an unsigned copy of a signed MAVLink 2 frame with its CRC rewritten; anything else as it is.
pub fn strip_signature(frame: &[u8]) -> std::borrow::Cow<'_, [u8]> {
    match layout(frame) {
        Some(unsigned_len)
            if frame[2] & IFLAG_SIGNED != 0 && frame.len() == unsigned_len + SIGNATURE_LEN =>
        {
            let mut out = frame[..unsigned_len].to_vec();
            out[2] &= !IFLAG_SIGNED;
            recrc(&mut out);
            std::borrow::Cow::Owned(out)
        }
        _ => std::borrow::Cow::Borrowed(frame),
    }
}

#[cfg(test)]
mod tests;
