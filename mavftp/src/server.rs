//! The FTP server: requests in ([`Server::handle`]), time in ([`Server::poll`]), replies out
//! ([`Server::poll_transmit`]). It follows PX4's server (`src/modules/mavlink/mavlink_ftp.cpp`
//! and `mavlink_ftp.h`, the multi-session version) where the spec (mavlink-devguide
//! `en/services/ftp.md`) leaves a choice, and says where it does not.
//!
//! Bounded work: one request does at most one read or write of at most 239 bytes, one
//! directory scan of at most [`MAX_DIR_SCAN`] entries or the start of a CRC job; a burst and a
//! CRC advance only in [`Server::poll`], by at most the frames and bytes its caller allows.

use std::collections::VecDeque;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::crc32;
use crate::protocol::{HEADER_LEN, Header, MAX_DATA_LEN, NakCode, PAYLOAD_LEN, Payload, op};
use crate::root::{PathError, Resolved, Root};

/// Sessions open at once: PX4's `kMaxSessions` (3: a ground station and a companion each
/// transferring a file next to a parameter transfer).
pub const DEFAULT_MAX_SESSIONS: usize = 3;
/// Sessions close after this long without a request or a burst frame (PX4's `send()`: 30 s).
pub const SESSION_IDLE_MS: u64 = 30_000;
/// A burst ends (`burst_complete`) once it has sent this many bytes; the client asks for the
/// next one. PX4's "35K chunks - this is determined empirical" (`MavlinkFTP::send`).
pub const BURST_CHUNK_BYTES: usize = 35_000;
/// Directory entries one ListDirectory request may walk (skipped ones included): entries past
/// this index are not listed. Bounds the work of one datagram; PX4 has no bound.
pub const MAX_DIR_SCAN: usize = 10_000;
/// The largest file a client may make (WriteFile, TruncateFile). A bound on what a ground
/// station can fill the disk with; policies (tens of kB) and flight logs fit.
pub const DEFAULT_MAX_FILE_BYTES: u64 = 256 * 1024 * 1024;
/// CRC work per [`Server::poll`] call: a quarter MiB, well under a millisecond of table CRC
/// on a PC, so a CRC of a large file does not stall a caller that polls every millisecond.
pub const CRC_BYTES_PER_POLL: usize = 256 * 1024;

/// errno values sent in a FailErrno NAK's `data[1]` where the server itself refuses (Linux
/// `include/uapi/asm-generic/errno-base.h`); file-system errors send the OS's own number.
mod errno {
    pub const EISDIR: u8 = 21;
    pub const EINVAL: u8 = 22;
    pub const EFBIG: u8 = 27;
}

/// How a server is set up.
#[derive(Debug, Clone)]
pub struct Config {
    /// The directory served (created if missing).
    pub root: PathBuf,
    /// Our MAVLink system and component: requests for another are not ours.
    pub system_id: u8,
    pub component_id: u8,
    pub max_sessions: usize,
    pub max_file_bytes: u64,
    /// Refuse every change (NAK FileProtected).
    pub read_only: bool,
}

impl Config {
    pub fn new(root: impl Into<PathBuf>, system_id: u8, component_id: u8) -> Config {
        Config {
            root: root.into(),
            system_id,
            component_id,
            max_sessions: DEFAULT_MAX_SESSIONS,
            max_file_bytes: DEFAULT_MAX_FILE_BYTES,
            read_only: false,
        }
    }
}

/// The server could not start.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("FTP root {path}: {source}")]
    Root { path: PathBuf, source: io::Error },
    #[error("FTP root {0} is not a directory")]
    NotADirectory(PathBuf),
}

/// One FILE_TRANSFER_PROTOCOL message received.
#[derive(Debug, Clone, Copy)]
pub struct Request<'a> {
    /// The sender (the frame header's system and component).
    pub from_system: u8,
    pub from_component: u8,
    pub target_network: u8,
    pub target_system: u8,
    pub target_component: u8,
    pub payload: &'a [u8],
}

/// One FILE_TRANSFER_PROTOCOL message to send (target_network 0).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    pub target_system: u8,
    pub target_component: u8,
    pub payload: [u8; PAYLOAD_LEN],
}

impl Reply {
    /// The payload's header and data.
    pub fn decoded(&self) -> Payload {
        Payload::parse(&self.payload)
    }
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Requests for us.
    pub requests: u64,
    /// Requests answered with the last reply again (a resend, its answer was lost).
    pub resent: u64,
    pub naks: u64,
    pub burst_frames: u64,
    /// Paths refused for leaving the root.
    pub refused_paths: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Read,
    Write,
}

#[derive(Debug)]
struct Burst {
    offset: u32,
    seq: u16,
    /// Data bytes per frame.
    frame_len: usize,
    sent: usize,
}

#[derive(Debug)]
struct Session {
    id: u8,
    owner: (u8, u8),
    file: File,
    mode: Mode,
    /// Size at open (reads past it are EOF, as PX4's `file_size`).
    size: u32,
    burst: Option<Burst>,
}

#[derive(Debug)]
struct CrcJob {
    owner: (u8, u8),
    request: Header,
    file: File,
    crc: u32,
}

#[derive(Debug)]
struct LastReply {
    owner: (u8, u8),
    request: Header,
    reply: Reply,
}

/// A NAK: its code and, for FailErrno, the errno.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Nak(NakCode, u8);

impl From<NakCode> for Nak {
    fn from(c: NakCode) -> Nak {
        Nak(c, 0)
    }
}

impl From<io::Error> for Nak {
    /// As PX4's `_process_request`: EEXIST is FileExists, ENOENT FileNotFound, anything else
    /// FailErrno with the OS's errno.
    fn from(e: io::Error) -> Nak {
        match e.kind() {
            io::ErrorKind::AlreadyExists => NakCode::FileExists.into(),
            io::ErrorKind::NotFound => NakCode::FileNotFound.into(),
            _ => Nak(
                NakCode::FailErrno,
                e.raw_os_error().map_or(0, |n| n.clamp(0, 255) as u8),
            ),
        }
    }
}

/// What a request led to.
enum Outcome {
    /// An ACK: session, data.
    Ack(u8, Vec<u8>),
    /// A burst started: its frames are the answer.
    Burst,
    /// A CRC job started: answered when it is done.
    Pending,
}

/// The MAVLink FTP server of one component.
#[derive(Debug)]
pub struct Server {
    cfg: Config,
    root: Root,
    sessions: Vec<Session>,
    next_session_id: u8,
    burst_cursor: usize,
    crc: Option<CrcJob>,
    last: Option<LastReply>,
    last_activity_ms: u64,
    out: VecDeque<Reply>,
    stats: Stats,
}

impl Server {
    /// A server of `cfg.root` (created, with its parents, if missing).
    pub fn new(cfg: Config) -> Result<Server, Error> {
        let path = cfg.root.clone();
        fs::create_dir_all(&path).map_err(|source| Error::Root {
            path: path.clone(),
            source,
        })?;
        let root = Root::new(&path).map_err(|source| Error::Root {
            path: path.clone(),
            source,
        })?;
        if !root.dir().is_dir() {
            return Err(Error::NotADirectory(path));
        }
        Ok(Server {
            cfg,
            root,
            sessions: Vec::new(),
            next_session_id: 0,
            burst_cursor: 0,
            crc: None,
            last: None,
            last_activity_ms: 0,
            out: VecDeque::new(),
            stats: Stats::default(),
        })
    }

    /// The canonical root directory served.
    pub fn root(&self) -> &Path {
        self.root.dir()
    }

    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Open sessions.
    pub fn sessions(&self) -> usize {
        self.sessions.len()
    }

    /// Whether [`Server::poll`] has frames or CRC work to do.
    pub fn busy(&self) -> bool {
        self.crc.is_some() || self.sessions.iter().any(|s| s.burst.is_some())
    }

    /// The next reply to send.
    pub fn poll_transmit(&mut self) -> Option<Reply> {
        self.out.pop_front()
    }

    /// One FILE_TRANSFER_PROTOCOL message at time `now_ms`. Returns false (and does nothing)
    /// when it is not addressed to us: PX4's `handle_message` serves target system and
    /// component ours or 0 (broadcast); the spec's target_network must be 0 (no network
    /// routing here).
    pub fn handle(&mut self, now_ms: u64, req: &Request<'_>) -> bool {
        let ours = |t: u8, me: u8| t == me || t == 0;
        if req.target_network != 0
            || !ours(req.target_system, self.cfg.system_id)
            || !ours(req.target_component, self.cfg.component_id)
        {
            return false;
        }
        self.stats.requests += 1;
        self.last_activity_ms = now_ms;
        let p = Payload::parse(req.payload);
        let owner = (req.from_system, req.from_component);

        // A request sent again because its answer was lost gets that answer again (the spec's
        // "Timeouts/Resending"; PX4 compares the sequence number and the sender). The whole
        // header is compared here, so that a new request which happens to reuse a number is
        // still served.
        if let Some(l) = &self.last
            && l.owner == owner
            && l.request == p.header
        {
            self.stats.resent += 1;
            self.out.push_back(l.reply.clone());
            return true;
        }
        if let Some(j) = &self.crc
            && j.owner == owner
            && j.request == p.header
        {
            return true; // its answer is being computed
        }

        let outcome = if usize::from(p.header.size) > MAX_DATA_LEN {
            Err(NakCode::InvalidDataSize.into())
        } else {
            self.dispatch(&p, owner)
        };
        match outcome {
            Ok(Outcome::Ack(session, data)) => {
                let mut h = reply_header(&p.header, op::ACK);
                h.session = session;
                self.answer(owner, p.header, Payload::new(h, &data));
            }
            Ok(Outcome::Burst) | Ok(Outcome::Pending) => self.last = None,
            Err(nak) => {
                let reply = self.nak_payload(&p.header, nak);
                // A retry after "no sessions" must be able to open then (PX4 keeps no copy).
                if nak.0 == NakCode::NoSessionsAvailable {
                    self.last = None;
                    self.push(owner, reply);
                } else {
                    self.answer(owner, p.header, reply);
                }
            }
        }
        true
    }

    /// Time: closes idle sessions, advances the CRC job and sends at most `max_frames` burst
    /// frames (round robin over the bursting sessions, as PX4's `_next_burst_session`).
    pub fn poll(&mut self, now_ms: u64, max_frames: usize) {
        if !self.sessions.is_empty()
            && now_ms.saturating_sub(self.last_activity_ms) > SESSION_IDLE_MS
        {
            self.sessions.clear();
            self.last = None;
        }
        self.advance_crc();
        for _ in 0..max_frames {
            let n = self.sessions.len();
            let Some(i) = (0..n)
                .map(|k| (self.burst_cursor + k) % n)
                .find(|&i| self.sessions[i].burst.is_some())
            else {
                break;
            };
            self.burst_cursor = (i + 1) % n;
            self.last_activity_ms = now_ms;
            self.burst_frame(i);
        }
    }

    fn push(&mut self, owner: (u8, u8), p: Payload) {
        if p.header.opcode == op::NAK {
            self.stats.naks += 1;
        }
        self.out.push_back(Reply {
            target_system: owner.0,
            target_component: owner.1,
            payload: p.to_bytes(),
        });
    }

    /// Sends a reply to a request and keeps it for a resend.
    fn answer(&mut self, owner: (u8, u8), request: Header, p: Payload) {
        self.push(owner, p);
        if let Some(reply) = self.out.back().cloned() {
            self.last = Some(LastReply {
                owner,
                request,
                reply,
            });
        }
    }

    fn nak_payload(&mut self, req: &Header, nak: Nak) -> Payload {
        if nak.0 == NakCode::FileProtected {
            self.stats.refused_paths += 1;
        }
        let h = reply_header(req, op::NAK);
        if nak.0 == NakCode::FailErrno {
            Payload::new(h, &[nak.0 as u8, nak.1])
        } else {
            Payload::new(h, &[nak.0 as u8])
        }
    }

    fn resolve(&self, data: &[u8]) -> Result<Resolved, Nak> {
        self.root.resolve(data).map_err(|e| match e {
            PathError::NotUtf8 => NakCode::Fail.into(),
            PathError::Outside => NakCode::FileProtected.into(),
        })
    }

    fn writable(&self, r: &Resolved) -> Result<(), Nak> {
        if self.cfg.read_only || r.is_root {
            Err(NakCode::FileProtected.into())
        } else {
            Ok(())
        }
    }

    fn session_index(&self, id: u8, owner: (u8, u8)) -> Result<usize, Nak> {
        // Only the client that opened a session may use it (PX4's `_find_session`).
        self.sessions
            .iter()
            .position(|s| s.id == id && s.owner == owner)
            .ok_or(NakCode::InvalidSession.into())
    }

    fn dispatch(&mut self, p: &Payload, owner: (u8, u8)) -> Result<Outcome, Nak> {
        let h = &p.header;
        let data = p.data();
        match h.opcode {
            op::NONE => Ok(Outcome::Ack(h.session, Vec::new())),
            op::TERMINATE_SESSION => {
                let i = self.session_index(h.session, owner)?;
                self.sessions.swap_remove(i);
                Ok(Outcome::Ack(h.session, Vec::new()))
            }
            op::RESET_SESSIONS => {
                // Every session of every client, as the spec says (and PX4's `_workReset`).
                self.sessions.clear();
                self.crc = None;
                Ok(Outcome::Ack(h.session, Vec::new()))
            }
            op::LIST_DIRECTORY => self.list(h, data, false),
            op::LIST_DIRECTORY_WITH_TIME => self.list(h, data, true),
            op::OPEN_FILE_RO | op::OPEN_FILE_WO | op::CREATE_FILE => self.open(h, data, owner),
            op::READ_FILE => self.read(h, owner),
            op::BURST_READ_FILE => self.start_burst(h, owner),
            op::WRITE_FILE => self.write(h, data, owner),
            op::REMOVE_FILE => {
                let r = self.resolve(data)?;
                self.writable(&r)?;
                fs::remove_file(&r.full)?;
                Ok(Outcome::Ack(h.session, Vec::new()))
            }
            op::CREATE_DIRECTORY => {
                let r = self.resolve(data)?;
                self.writable(&r)?;
                fs::create_dir(&r.full)?;
                Ok(Outcome::Ack(h.session, Vec::new()))
            }
            op::REMOVE_DIRECTORY => {
                let r = self.resolve(data)?;
                self.writable(&r)?;
                fs::remove_dir(&r.full)?;
                Ok(Outcome::Ack(h.session, Vec::new()))
            }
            op::TRUNCATE_FILE => {
                let r = self.resolve(data)?;
                self.writable(&r)?;
                if u64::from(h.offset) > self.cfg.max_file_bytes {
                    return Err(Nak(NakCode::FailErrno, errno::EFBIG));
                }
                // Never creates: truncating a file that is not there is FileNotFound.
                OpenOptions::new()
                    .write(true)
                    .open(&r.full)?
                    .set_len(u64::from(h.offset))?;
                Ok(Outcome::Ack(h.session, Vec::new()))
            }
            op::RENAME => {
                // "old\0new": PX4's `_workRename` wants a non-empty new path after the NUL.
                let cut = data.iter().position(|&b| b == 0);
                let (old, new) = match cut {
                    Some(i) if i > 0 && i + 1 < data.len() && data[i + 1] != 0 => {
                        (&data[..i], &data[i + 1..])
                    }
                    _ => return Err(Nak(NakCode::FailErrno, errno::EINVAL)),
                };
                let from = self.resolve(old)?;
                let to = self.resolve(new)?;
                self.writable(&from)?;
                self.writable(&to)?;
                fs::rename(&from.full, &to.full)?;
                Ok(Outcome::Ack(h.session, Vec::new()))
            }
            op::CALC_FILE_CRC32 => {
                let r = self.resolve(data)?;
                let file = File::open(&r.full)?;
                if !file.metadata()?.is_file() {
                    return Err(Nak(NakCode::FailErrno, errno::EISDIR));
                }
                // One job at a time: a new request replaces a job its client gave up on.
                self.crc = Some(CrcJob {
                    owner,
                    request: *h,
                    file,
                    crc: 0,
                });
                Ok(Outcome::Pending)
            }
            _ => Err(NakCode::UnknownCommand.into()),
        }
    }

    /// ListDirectory(WithTime): the entries from index `offset` on that fit one payload, in the
    /// directory's own order (PX4: `readdir`), `F<name>\t<size>\0`, `D<name>\0` or `S\0`; with
    /// time, `<name>\t<size>\t<mtime>\0` for both (the spec's "List Directory with
    /// Timestamps"). EOF when no entry is left, also for an empty directory (PX4).
    /// The answer keeps the request's session field, as PX4 answers in the request's own
    /// buffer (clients match it).
    fn list(&self, h: &Header, data: &[u8], with_time: bool) -> Result<Outcome, Nak> {
        let r = self.resolve(data)?;
        // PX4 answers FileNotFound whenever `opendir` fails (not there, not a directory).
        let dir = fs::read_dir(&r.full).map_err(|_| Nak::from(NakCode::FileNotFound))?;
        let mut out = Vec::with_capacity(MAX_DATA_LEN);
        let start = h.offset as usize;
        for (i, entry) in dir.take(MAX_DIR_SCAN).enumerate() {
            if i < start {
                continue;
            }
            let text = entry_text(entry.ok(), with_time);
            if out.len() + text.len() > MAX_DATA_LEN {
                break;
            }
            out.extend_from_slice(&text);
        }
        if out.is_empty() {
            return Err(NakCode::Eof.into());
        }
        Ok(Outcome::Ack(h.session, out))
    }

    fn open(&mut self, h: &Header, data: &[u8], owner: (u8, u8)) -> Result<Outcome, Nak> {
        let opcode = h.opcode;
        // Opening never closes another session (PX4's `_workOpen`).
        if self.sessions.len() >= self.cfg.max_sessions {
            return Err(NakCode::NoSessionsAvailable.into());
        }
        let r = self.resolve(data)?;
        let (file, mode) = if opcode == op::OPEN_FILE_RO {
            (File::open(&r.full)?, Mode::Read)
        } else {
            self.writable(&r)?;
            // CreateFile truncates (PX4: O_CREAT | O_TRUNC | O_WRONLY), OpenFileWO keeps the
            // content (O_CREAT | O_WRONLY), so a client can append.
            let f = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(opcode == op::CREATE_FILE)
                .open(&r.full)?;
            (f, Mode::Write)
        };
        let meta = file.metadata()?;
        if !meta.is_file() {
            return Err(Nak(NakCode::FailErrno, errno::EISDIR));
        }
        // Offsets are 32-bit: a larger file cannot be served.
        let size = u32::try_from(meta.len()).map_err(|_| Nak(NakCode::FailErrno, errno::EFBIG))?;
        // The session id the client asked for, if no open session has it: ArduPilot's server
        // takes the request's session field as the id, and MAVProxy (which picks its own ids
        // and routes replies to its transfers by them) needs that. Otherwise (PX4's clients
        // send 0 and take the id from the ACK) a fresh one, as PX4's `_workOpen` allocates.
        let id = if self.sessions.iter().any(|s| s.id == h.session) {
            self.allocate_session_id()
        } else {
            h.session
        };
        self.sessions.push(Session {
            id,
            owner,
            file,
            mode,
            size,
            burst: None,
        });
        // OpenFileRO/WO: size 4, the file's size (spec, PX4); CreateFile: no data (spec).
        let ack = if opcode == op::CREATE_FILE {
            Vec::new()
        } else {
            size.to_le_bytes().to_vec()
        };
        Ok(Outcome::Ack(id, ack))
    }

    /// The next id no open session uses, so that a late request for a closed session does not
    /// reach a new one (PX4's `_allocate_session_id`).
    fn allocate_session_id(&mut self) -> u8 {
        while self.sessions.iter().any(|s| s.id == self.next_session_id) {
            self.next_session_id = self.next_session_id.wrapping_add(1);
        }
        let id = self.next_session_id;
        self.next_session_id = id.wrapping_add(1);
        id
    }

    fn read(&mut self, h: &Header, owner: (u8, u8)) -> Result<Outcome, Nak> {
        let i = self.session_index(h.session, owner)?;
        let s = &mut self.sessions[i];
        if s.mode != Mode::Read {
            return Err(NakCode::InvalidSession.into());
        }
        let want = frame_len(h.size);
        let buf = read_at(s, h.offset, want)?;
        if buf.is_empty() {
            return Err(NakCode::Eof.into());
        }
        Ok(Outcome::Ack(h.session, buf))
    }

    fn start_burst(&mut self, h: &Header, owner: (u8, u8)) -> Result<Outcome, Nak> {
        let i = self.session_index(h.session, owner)?;
        let s = &mut self.sessions[i];
        if s.mode != Mode::Read {
            return Err(NakCode::InvalidSession.into());
        }
        // The burst's frames are the answer, numbered on from the request (PX4's `_workBurst`:
        // `stream_seq_number = seq_number + 1`); `size` is the data per frame, 0 for as much as
        // fits (PX4, ArduPilot).
        s.burst = Some(Burst {
            offset: h.offset,
            seq: h.seq.wrapping_add(1),
            frame_len: frame_len(h.size),
            sent: 0,
        });
        Ok(Outcome::Burst)
    }

    /// One frame of session `i`'s burst: data at its offset; `burst_complete` once
    /// [`BURST_CHUNK_BYTES`] are out; at the end of the file a NAK EOF with `burst_complete`
    /// set (PX4's `send()`, as ArduPilot marks it).
    fn burst_frame(&mut self, i: usize) {
        let s = &mut self.sessions[i];
        let owner = s.owner;
        let Some(b) = s.burst.as_mut() else { return };
        let (offset, seq, len) = (b.offset, b.seq, b.frame_len);
        b.seq = b.seq.wrapping_add(1);
        let read = read_at(s, offset, len);
        let b = s.burst.as_mut().expect("burst present");
        let mut h = Header {
            seq,
            session: s.id,
            opcode: op::ACK,
            size: 0,
            req_opcode: op::BURST_READ_FILE,
            burst_complete: 0,
            offset,
        };
        let payload = match read {
            Ok(buf) if !buf.is_empty() => {
                b.offset = offset.saturating_add(buf.len() as u32);
                b.sent += buf.len();
                if b.sent >= BURST_CHUNK_BYTES {
                    h.burst_complete = 1;
                    s.burst = None;
                }
                Payload::new(h, &buf)
            }
            other => {
                s.burst = None;
                h.opcode = op::NAK;
                h.burst_complete = 1;
                match other {
                    Err(Nak(NakCode::FailErrno, e)) => {
                        Payload::new(h, &[NakCode::FailErrno as u8, e])
                    }
                    Err(Nak(c, _)) => Payload::new(h, &[c as u8]),
                    Ok(_) => Payload::new(h, &[NakCode::Eof as u8]),
                }
            }
        };
        self.stats.burst_frames += 1;
        self.push(owner, payload);
    }

    fn advance_crc(&mut self) {
        let Some(job) = self.crc.as_mut() else { return };
        let mut buf = vec![0u8; 16 * 1024];
        let mut done = 0usize;
        let result = loop {
            if done >= CRC_BYTES_PER_POLL {
                return; // more next time
            }
            match job.file.read(&mut buf) {
                Ok(0) => break Ok(job.crc),
                Ok(n) => {
                    job.crc = crc32::update(job.crc, &buf[..n]);
                    done += n;
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => break Err(Nak::from(e)),
            }
        };
        let Some(job) = self.crc.take() else { return };
        let payload = match result {
            Ok(crc) => Payload::new(reply_header(&job.request, op::ACK), &crc.to_le_bytes()),
            Err(nak) => self.nak_payload(&job.request, nak),
        };
        self.answer(job.owner, job.request, payload);
    }
}

/// The header of the answer to `req`: sequence number one up (the spec; PX4 increments the
/// request's own), `req_opcode` the request's, offset and session as they came.
fn reply_header(req: &Header, opcode: u8) -> Header {
    Header {
        seq: req.seq.wrapping_add(1),
        session: req.session,
        opcode,
        size: 0,
        req_opcode: req.opcode,
        burst_complete: 0,
        offset: req.offset,
    }
}

/// Data bytes per read: what was asked for, at most a payload; 0 asks for as much as fits.
fn frame_len(size: u8) -> usize {
    match usize::from(size) {
        0 => MAX_DATA_LEN,
        n => n.min(MAX_DATA_LEN),
    }
}

/// Up to `len` bytes of the session's file at `offset`; empty at or past its size at open.
fn read_at(s: &mut Session, offset: u32, len: usize) -> Result<Vec<u8>, Nak> {
    if offset >= s.size {
        return Ok(Vec::new());
    }
    let len = len.min((s.size - offset) as usize);
    s.file.seek(SeekFrom::Start(u64::from(offset)))?;
    let mut buf = vec![0u8; len];
    let mut got = 0;
    while got < len {
        match s.file.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    buf.truncate(got);
    Ok(buf)
}

impl Server {
    fn write(&mut self, h: &Header, data: &[u8], owner: (u8, u8)) -> Result<Outcome, Nak> {
        let i = self.session_index(h.session, owner)?;
        let max = self.cfg.max_file_bytes;
        let s = &mut self.sessions[i];
        if s.mode != Mode::Write {
            return Err(NakCode::InvalidSession.into());
        }
        if u64::from(h.offset) + data.len() as u64 > max {
            return Err(Nak(NakCode::FailErrno, errno::EFBIG));
        }
        s.file.seek(SeekFrom::Start(u64::from(h.offset)))?;
        s.file.write_all(data)?;
        // PX4 answers with the bytes written (size 4).
        Ok(Outcome::Ack(
            h.session,
            (data.len() as u32).to_le_bytes().to_vec(),
        ))
    }
}

/// One listing entry. A name the format cannot carry (a tab, not UTF-8, too long for a
/// payload), a link or anything but a file or a directory is a skip entry, so that indexes stay
/// as they are (the spec's warning under "List Directory"; PX4 skips all but files and
/// directories).
fn entry_text(entry: Option<fs::DirEntry>, with_time: bool) -> Vec<u8> {
    const SKIP: &[u8] = b"S\0";
    let Some(entry) = entry else {
        return SKIP.to_vec();
    };
    let Ok(name) = entry.file_name().into_string() else {
        return SKIP.to_vec();
    };
    if name.contains('\t') || name.contains('\0') {
        return SKIP.to_vec();
    }
    // The link itself, not what it points to.
    let Ok(meta) = entry.path().symlink_metadata() else {
        return SKIP.to_vec();
    };
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_secs());
    let size = u32::try_from(meta.len()).unwrap_or(u32::MAX);
    let text = if meta.is_file() {
        if with_time {
            format!("F{name}\t{size}\t{mtime}\0")
        } else {
            format!("F{name}\t{size}\0")
        }
    } else if meta.is_dir() {
        if with_time {
            format!("D{name}\t0\t{mtime}\0")
        } else {
            format!("D{name}\0")
        }
    } else {
        return SKIP.to_vec();
    };
    if text.len() > MAX_DATA_LEN {
        return SKIP.to_vec();
    }
    text.into_bytes()
}

// Keep HEADER_LEN referenced for readers of this module: a reply is HEADER_LEN + size bytes.
const _: () = assert!(HEADER_LEN + MAX_DATA_LEN == PAYLOAD_LEN);

#[cfg(test)]
#[path = "server_tests.rs"]
mod tests;
