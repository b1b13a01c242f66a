//! The flight log and its download: a ULog file written from arming to disarming, as PX4's
//! logger does by default (SDLOG_MODE 0, `src/modules/logger/logger.cpp`), into the storage's
//! `log/`, and LOG_REQUEST_LIST / LOG_REQUEST_DATA / LOG_ERASE / LOG_REQUEST_END on the GCS
//! link, as PX4's `src/modules/mavlink/mavlink_log_handler.cpp` answers them.
//!
//! Like the FTP server, the logger's one I/O is the storage directory; everything it writes is
//! the vehicle's own state at simulation time, so a lockstep flight's log is the same on any
//! machine. Names: the vehicle has no clock of the wall's, so logs are named as PX4 names them
//! without one: `log/sessNNN/logNNN.ulg`, a new session directory per run (`create_log_dir`).

use std::fs::{self, File};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use mavlink::dialects::common::*;

use super::{Link, Vehicle};
use crate::vehicle::params::{DEFS, ParamKind};
use crate::vehicle::ulog;

/// Samples of every topic at this period of simulation time: 50 Hz, the vehicle's slow loop.
/// PX4's default profile is slower (`src/modules/logger/logged_topics.cpp`: vehicle_attitude
/// every 50 ms, vehicle_local_position every 100 ms, vehicle_status on change); these logs are
/// small (about 5 kB a second) and a policy's flight is worth the detail.
pub const SAMPLE_PERIOD_US: u64 = 20_000;
/// Logs listed at most (PX4 lists every file; this bounds the work of one LOG_REQUEST_LIST).
pub const MAX_LOGS: usize = 1000;
/// LOG_ENTRY / LOG_DATA frames per turn of the wall-clock work ([`super::ftp::BURST_PERIOD_US`]):
/// 16 LOG_DATA of 90 bytes per ms, ~1.4 MB/s, paced as the FTP bursts are (PX4 sends as much
/// as its link's buffer takes, `MavlinkLogHandler::send`).
pub const LOG_FRAMES_PER_TURN: usize = 16;
/// LOG_DATA.data is `uint8_t[90]` (common.xml).
const LOG_DATA_LEN: usize = 90;
/// PX4 numbers its session directories and its logs from 1 (`create_log_dir`,
/// `get_log_file_name`: sess001, log001.ulg), up to 999 (`MAX_NO_LOGFOLDER`).
const FIRST_NUMBER: u32 = 1;
const LAST_SESSION: u32 = 999;
/// Session directories kept: at the first log of a run, the oldest beyond this are deleted, as
/// PX4 does at start with SDLOG_DIRS_MAX (whose default, 0, keeps all; the default storage is
/// shared by every run on the machine, tests included, so it must not fill up).
pub const SESSIONS_KEPT: usize = 100;
/// Free space the logger keeps on the storage: at the first log of a run the oldest session
/// directories are deleted while less than this is free, or a tenth of the file system if that
/// is less (PX4 v1.15, `src/modules/logger/util.cpp`, `check_free_space`, run as its logger
/// starts).
const MIN_FREE_BYTES: u64 = 300 * MIB;
/// With less than this free after those deletions the run is not logged (the same function:
/// "[logger] Not logging; SD almost full").
const NO_LOG_BELOW_BYTES: u64 = 50 * MIB;
const MIB: u64 = 1024 * 1024;

/// The storage file system's available and total bytes; None when they cannot be asked.
type SpaceFn = fn(&Path) -> Option<(u64, u64)>;

/// [`SpaceFn`] of the real file system: `statvfs`, blocks available to an unprivileged user
/// (PX4 reads `statfs`'s `f_bavail`).
#[cfg(unix)]
// The fields are u64 on 64-bit Linux, narrower elsewhere (`c_ulong`, `fsblkcnt_t`).
#[allow(clippy::unnecessary_cast)]
fn storage_space(dir: &Path) -> Option<(u64, u64)> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `path` is a NUL-terminated string that outlives the call, and `st` is a buffer of
    // the struct's size that statvfs fills when it returns 0, the only case read below.
    if unsafe { libc::statvfs(path.as_ptr(), st.as_mut_ptr()) } != 0 {
        return None;
    }
    // SAFETY: statvfs returned 0, so it initialised the struct.
    let st = unsafe { st.assume_init() };
    let block = st.f_frsize as u64;
    Some((
        (st.f_bavail as u64).saturating_mul(block),
        (st.f_blocks as u64).saturating_mul(block),
    ))
}

#[cfg(not(unix))]
fn storage_space(_: &Path) -> Option<(u64, u64)> {
    None
}

/// Why no log file was created.
#[derive(Debug)]
enum CreateError {
    Io(std::io::Error),
    /// Less than [`NO_LOG_BELOW_BYTES`] free after deleting the old sessions.
    StorageFull {
        free_mib: u64,
    },
}

impl From<std::io::Error> for CreateError {
    fn from(e: std::io::Error) -> Self {
        CreateError::Io(e)
    }
}

/// One topic: its ULog format name and fields.
struct Topic {
    name: &'static str,
    fields: &'static [(&'static str, &'static str)],
}

/// The logged topics, named and laid out as PX4's uORB messages of the same name (a subset of
/// their fields: `msg/VehicleLocalPosition.msg`, `VehicleAttitude.msg`, `VehicleStatus.msg`,
/// `BatteryStatus.msg`), so that a PX4 log viewer finds them. vehicle_status carries the mode
/// as HEARTBEAT's custom_mode parts (`main_mode`, `sub_mode`), not PX4's `nav_state`, whose
/// numbering the vehicle does not keep.
const TOPICS: [Topic; 4] = [
    Topic {
        name: "vehicle_local_position",
        fields: &[
            ("uint64_t", "timestamp"),
            ("float", "x"),
            ("float", "y"),
            ("float", "z"),
            ("float", "vx"),
            ("float", "vy"),
            ("float", "vz"),
        ],
    },
    Topic {
        name: "vehicle_attitude",
        fields: &[("uint64_t", "timestamp"), ("float[4]", "q")],
    },
    Topic {
        name: "vehicle_status",
        fields: &[
            ("uint64_t", "timestamp"),
            ("uint8_t", "arming_state"),
            ("uint8_t", "main_mode"),
            ("uint8_t", "sub_mode"),
        ],
    },
    Topic {
        name: "battery_status",
        fields: &[
            ("uint64_t", "timestamp"),
            ("float", "voltage_v"),
            ("float", "remaining"),
        ],
    },
];

/// The log being written.
struct Writer {
    out: BufWriter<File>,
    /// A sample's bytes before they are written (kept to be reused).
    scratch: Vec<u8>,
    path: PathBuf,
    next_sample_us: u64,
}

/// A download under way (LOG_REQUEST_DATA).
struct Download {
    id: u16,
    file: File,
    offset: u32,
    remaining: u32,
}

/// The storage's logs: the one being written, the listing and the download.
pub(super) struct FlightLog {
    log_dir: PathBuf,
    session_dir: Option<PathBuf>,
    next_log: u32,
    writer: Option<Writer>,
    failed: bool,
    /// The logs as last listed (LOG_REQUEST_LIST), id = index.
    listed: Vec<(PathBuf, u32, u32)>,
    /// Entries still to send: next id, last id.
    listing: Option<(usize, usize)>,
    download: Option<Download>,
    requester: (u8, u8),
    space: SpaceFn,
}

impl FlightLog {
    fn new(storage: &Path) -> FlightLog {
        FlightLog::with_space(storage, storage_space)
    }

    /// A log whose free-space figures come from `space` (tests give a file system of their own).
    fn with_space(storage: &Path, space: SpaceFn) -> FlightLog {
        FlightLog {
            log_dir: storage.join("log"),
            session_dir: None,
            next_log: FIRST_NUMBER,
            writer: None,
            failed: false,
            listed: Vec::new(),
            listing: None,
            download: None,
            requester: (0, 0),
            space,
        }
    }

    /// Whether frames are waiting to be sent.
    pub(super) fn busy(&self) -> bool {
        self.listing.is_some() || self.download.is_some()
    }

    /// A new log file: the first free `sessNNN` of this run, then `logNNN.ulg` in it. The
    /// run's first makes room on the storage first ([`Self::make_room`]).
    fn create(&mut self) -> Result<(File, PathBuf), CreateError> {
        if self.session_dir.is_none() {
            fs::create_dir_all(&self.log_dir)?;
            if let Some(free) = self.make_room()
                && free < NO_LOG_BELOW_BYTES
            {
                return Err(CreateError::StorageFull {
                    free_mib: free / MIB,
                });
            }
            let mut n = FIRST_NUMBER;
            loop {
                let d = self.log_dir.join(format!("sess{n:03}"));
                match fs::create_dir(&d) {
                    Ok(()) => {
                        self.session_dir = Some(d);
                        break;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < LAST_SESSION => {
                        n += 1
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        }
        let dir = self.session_dir.clone().unwrap_or_default();
        let path = dir.join(format!("log{:03}.ulg", self.next_log));
        self.next_log += 1;
        Ok((File::create(&path)?, path))
    }

    /// Deletes the oldest `sessNNN` directories (by modification time) so that a new one
    /// leaves at most [`SESSIONS_KEPT`], then more of the oldest while the storage has less
    /// than [`MIN_FREE_BYTES`] (or a tenth of it) free. Returns the bytes free after it, None
    /// when the file system cannot say.
    fn make_room(&self) -> Option<u64> {
        let Ok(dirs) = fs::read_dir(&self.log_dir) else {
            return (self.space)(&self.log_dir).map(|(free, _)| free);
        };
        let mut sessions: Vec<(std::time::SystemTime, PathBuf)> = dirs
            .flatten()
            .take(10 * LAST_SESSION as usize)
            .filter(|d| d.file_name().to_string_lossy().starts_with("sess"))
            .filter_map(|d| {
                let meta = d.path().symlink_metadata().ok()?;
                meta.is_dir().then(|| {
                    (
                        meta.modified().ok().unwrap_or(std::time::UNIX_EPOCH),
                        d.path(),
                    )
                })
            })
            .collect();
        sessions.sort();
        let excess = (sessions.len() + 1).saturating_sub(SESSIONS_KEPT);
        let mut oldest_first = sessions.into_iter();
        for (_, d) in oldest_first.by_ref().take(excess) {
            let _ = fs::remove_dir_all(d);
        }
        let (mut free, total) = (self.space)(&self.log_dir)?;
        let min_free = MIN_FREE_BYTES.min(total / 10);
        while free < min_free {
            let Some((_, d)) = oldest_first.next() else {
                break;
            };
            if fs::remove_dir_all(&d).is_err() {
                break;
            }
            free = (self.space)(&self.log_dir)?.0;
        }
        Some(free)
    }

    /// Every `.ulg` under `log/` (one level of session or date directories, as PX4's
    /// `LogListHelper::_init` scans them), sorted by path: (path, size, mtime).
    fn scan(&self) -> Vec<(PathBuf, u32, u32)> {
        let mut out = Vec::new();
        let Ok(dirs) = fs::read_dir(&self.log_dir) else {
            return out;
        };
        for d in dirs.flatten().filter(|d| d.path().is_dir()).take(MAX_LOGS) {
            let Ok(files) = fs::read_dir(d.path()) else {
                continue;
            };
            for f in files.flatten().take(MAX_LOGS) {
                let p = f.path();
                let Ok(meta) = p.symlink_metadata() else {
                    continue;
                };
                if meta.is_file() && p.extension().is_some_and(|e| e == "ulg") {
                    let mtime = meta
                        .modified()
                        .ok()
                        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                        .map_or(0, |d| d.as_secs() as u32);
                    out.push((p, u32::try_from(meta.len()).unwrap_or(u32::MAX), mtime));
                }
            }
        }
        out.sort();
        out.truncate(MAX_LOGS);
        out
    }
}

impl Vehicle {
    /// Writes a ULog flight log into `storage`/log from each arming to its disarming, and
    /// serves the logs with the MAVLink log protocol.
    pub fn enable_logging(&mut self, storage: &Path) {
        self.flight_log = Some(FlightLog::new(storage));
    }

    /// The log being written, if any.
    pub fn current_log(&self) -> Option<&Path> {
        self.flight_log
            .as_ref()
            .and_then(|l| l.writer.as_ref())
            .map(|w| w.path.as_path())
    }

    /// At the slow loop's rate: start at arming, a sample when one is due, stop at disarming.
    pub(super) fn logger_update(&mut self) {
        let Some(log) = self.flight_log.as_ref() else {
            return;
        };
        let armed = self.commander.armed;
        if armed && log.writer.is_none() && !log.failed {
            self.start_log();
        }
        let due = self
            .flight_log
            .as_ref()
            .and_then(|l| l.writer.as_ref())
            .is_some_and(|w| self.sim_us >= w.next_sample_us);
        if due {
            // The sample goes through the writer's kept buffer, taken and given back: no
            // allocation per sample (a dozen small vectors each were 4-5 % of a 64-vehicle
            // fleet's time in realloc and finish_grow).
            let mut bytes = self
                .log_writer()
                .map(|w| std::mem::take(&mut w.scratch))
                .unwrap_or_default();
            bytes.clear();
            self.log_sample(&mut bytes);
            self.log_write(&bytes, SAMPLE_PERIOD_US);
            if let Some(w) = self.log_writer() {
                w.scratch = bytes;
            }
        }
        if !armed && let Some(w) = self.flight_log.as_mut().and_then(|l| l.writer.take()) {
            let mut out = w.out;
            if out.flush().is_err() {
                self.log_failed(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    "cannot write the flight log",
                );
            }
        }
    }

    /// A STATUSTEXT as a logged string ('L'), as PX4 logs its `mavlink_log` messages.
    pub(super) fn log_text(&mut self, severity: MavSeverity, text: &str) {
        if self.flight_log.as_ref().is_none_or(|l| l.writer.is_none()) {
            return;
        }
        // MAV_SEVERITY is the kernel's level numbering ('0' emergency .. '7' debug).
        let level = b'0' + (severity as u8).min(7);
        let bytes = ulog::logged_string(level, self.sim_us, text);
        self.log_write(&bytes, 0);
    }

    fn start_log(&mut self) {
        let Some(log) = self.flight_log.as_mut() else {
            return;
        };
        let (file, path) = match log.create() {
            Ok(f) => f,
            Err(CreateError::Io(e)) => {
                let dir = log.log_dir.display().to_string();
                self.log_failed(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    &format!("cannot create a flight log in {dir}: {e}"),
                );
                return;
            }
            Err(CreateError::StorageFull { free_mib }) => {
                // PX4's words and severity (`mavlink_log_critical`), the storage named as ours.
                self.log_failed(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("Not logging; storage almost full: {free_mib} MiB"),
                );
                return;
            }
        };
        let mut b = ulog::header(self.sim_us);
        b.extend(ulog::flag_bits());
        for t in &TOPICS {
            b.extend(ulog::format(t.name, t.fields));
        }
        b.extend(ulog::info_str("sys_name", "PX4"));
        b.extend(ulog::info_str("ver_hw", "SITL"));
        b.extend(ulog::info_str("ver_sw", env!("CARGO_PKG_VERSION")));
        // As AUTOPILOT_VERSION's flight_sw_version (`telemetry::autopilot_version`).
        b.extend(ulog::info_u32(
            "ver_sw_release",
            (1 << 24) | (15 << 16) | 0xFF,
        ));
        b.extend(ulog::info_str("sys_uuid", &format!("{:016x}", self.uid)));
        for d in DEFS.iter() {
            let v = self.params.get_f64(d.name).unwrap_or(d.default);
            b.extend(match d.kind {
                ParamKind::Int32 => ulog::param_i32(d.name, v as i32),
                ParamKind::Real32 => ulog::param_f32(d.name, v as f32),
            });
        }
        for (i, t) in TOPICS.iter().enumerate() {
            b.extend(ulog::subscribe(i as u16, t.name));
        }
        // Named from the storage's root, as PX4 says "[logger] ./log/...".
        let name = path
            .strip_prefix(log.log_dir.parent().unwrap_or(Path::new("")))
            .unwrap_or(&path)
            .display()
            .to_string();
        if let Some(log) = self.flight_log.as_mut() {
            log.writer = Some(Writer {
                out: BufWriter::new(file),
                scratch: Vec::new(),
                path,
                next_sample_us: self.sim_us,
            });
        }
        self.log_write(&b, 0);
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, &format!("[logger] {name}"));
    }

    /// One sample of every topic, appended to `b`.
    fn log_sample(&self, b: &mut Vec<u8>) {
        let t = self.sim_us.to_le_bytes();
        let s = &self.est_state;
        let mut lp = [0u8; 24];
        for (k, x) in [
            s.pos_ned_m.x,
            s.pos_ned_m.y,
            s.pos_ned_m.z,
            s.vel_ned_m_s.x,
            s.vel_ned_m_s.y,
            s.vel_ned_m_s.z,
        ]
        .into_iter()
        .enumerate()
        {
            lp[4 * k..4 * k + 4].copy_from_slice(&(x as f32).to_le_bytes());
        }
        ulog::data_into(b, 0, &[&t, &lp]);
        let q = s.att.quaternion();
        let mut att = [0u8; 16];
        // PX4's q: w, x, y, z, body FRD to NED, as `att`.
        for (k, x) in [q.w, q.i, q.j, q.k].into_iter().enumerate() {
            att[4 * k..4 * k + 4].copy_from_slice(&(x as f32).to_le_bytes());
        }
        ulog::data_into(b, 1, &[&t, &att]);
        // arming_state: PX4's vehicle_status ARMING_STATE_DISARMED 1, ARMED 2.
        let (main, sub) = self.commander.mode.main_sub();
        let st = [if self.commander.armed { 2 } else { 1 }, main, sub];
        ulog::data_into(b, 2, &[&t, &st]);
        let bat = self.battery.last();
        let v = (bat.voltage_v as f32).to_le_bytes();
        let r = (bat.remaining as f32).to_le_bytes();
        ulog::data_into(b, 3, &[&t, &v, &r]);
    }

    /// The log being written.
    fn log_writer(&mut self) -> Option<&mut Writer> {
        self.flight_log.as_mut().and_then(|l| l.writer.as_mut())
    }

    fn log_write(&mut self, bytes: &[u8], advance_us: u64) {
        let sim_us = self.sim_us;
        let Some(w) = self.log_writer() else {
            return;
        };
        if advance_us > 0 {
            w.next_sample_us = sim_us + advance_us;
        }
        if w.out.write_all(bytes).is_err() {
            if let Some(l) = self.flight_log.as_mut() {
                l.writer = None;
            }
            self.log_failed(
                MavSeverity::MAV_SEVERITY_ERROR,
                "cannot write the flight log",
            );
        }
    }

    /// Logging stops for this run; the operator is told once, at `severity`.
    fn log_failed(&mut self, severity: MavSeverity, why: &str) {
        if let Some(l) = self.flight_log.as_mut() {
            l.failed = true;
        }
        self.statustext(severity, &format!("[logger] {why}"));
    }

    // ------------------------------------------------------------------------------
    // The log protocol
    // ------------------------------------------------------------------------------

    /// LOG_REQUEST_*; returns whether `msg` was one.
    pub(super) fn handle_log_request(&mut self, sys: u8, comp: u8, msg: &MavMessage) -> bool {
        let (ts, tc) = match msg {
            MavMessage::LOG_REQUEST_LIST(m) => (m.target_system, m.target_component),
            MavMessage::LOG_REQUEST_DATA(m) => (m.target_system, m.target_component),
            MavMessage::LOG_ERASE(m) => (m.target_system, m.target_component),
            MavMessage::LOG_REQUEST_END(m) => (m.target_system, m.target_component),
            _ => return false,
        };
        if !self.for_us(ts, tc) {
            return true;
        }
        let current = self.current_log().map(Path::to_path_buf);
        let Some(log) = self.flight_log.as_mut() else {
            return true;
        };
        log.requester = (sys, comp);
        match msg {
            MavMessage::LOG_REQUEST_LIST(m) => {
                // A fresh list every time (PX4 keeps its list while a request's range fits it;
                // the files are the truth here).
                log.listed = log.scan();
                log.download = None;
                let n = log.listed.len();
                let last = n.saturating_sub(1);
                log.listing = Some((usize::from(m.start).min(last), usize::from(m.end).min(last)));
            }
            MavMessage::LOG_REQUEST_DATA(m) => {
                // PX4 ignores a request for a log it has not listed.
                let Some((path, size, _)) = log.listed.get(usize::from(m.id)).cloned() else {
                    return true;
                };
                log.listing = None;
                let Ok(mut file) = File::open(&path) else {
                    return true;
                };
                // The size now (the log being written grows).
                let size = file
                    .metadata()
                    .ok()
                    .and_then(|md| u32::try_from(md.len()).ok())
                    .unwrap_or(size);
                let remaining = size.saturating_sub(m.ofs).min(m.count);
                if file.seek(SeekFrom::Start(u64::from(m.ofs))).is_err() {
                    return true;
                }
                // Past the end, one LOG_DATA of count 0 says so (as PX4's).
                log.download = Some(Download {
                    id: m.id,
                    file,
                    offset: m.ofs,
                    remaining,
                });
            }
            MavMessage::LOG_ERASE(_) => {
                // Every log but the one being written (PX4 deletes the whole log directory;
                // it refuses nothing, but its logger holds the open file).
                log.listing = None;
                log.download = None;
                for (p, _, _) in log.scan() {
                    if Some(&p) != current.as_ref() {
                        let _ = fs::remove_file(&p);
                    }
                }
                if let Ok(dirs) = fs::read_dir(&log.log_dir) {
                    for d in dirs.flatten() {
                        if Some(d.path()) != log.session_dir {
                            let _ = fs::remove_dir(d.path()); // only when empty
                        }
                    }
                }
                log.listed.clear();
            }
            _ => {
                log.listing = None;
                log.download = None;
            }
        }
        true
    }

    /// Wall-clock work: the next LOG_ENTRY or LOG_DATA frames, [`LOG_FRAMES_PER_TURN`] at most.
    pub(super) fn log_wall_time(&mut self, turn: bool) {
        if !turn {
            return;
        }
        for _ in 0..LOG_FRAMES_PER_TURN {
            let Some(log) = self.flight_log.as_mut() else {
                return;
            };
            let msg = if let Some((next, last)) = log.listing {
                let (size, time_utc) = log
                    .listed
                    .get(next)
                    .map_or((0, 0), |(_, size, t)| (*size, *t));
                log.listing = (next < last).then_some((next + 1, last));
                // With no log, one entry of num_logs 0 (PX4's `_log_send_listing`).
                MavMessage::LOG_ENTRY(LOG_ENTRY_DATA {
                    time_utc,
                    size,
                    id: next as u16,
                    num_logs: log.listed.len() as u16,
                    last_log_num: last as u16,
                })
            } else if let Some(d) = log.download.as_mut() {
                let mut data = [0u8; LOG_DATA_LEN];
                let want = (d.remaining as usize).min(LOG_DATA_LEN);
                let mut got = 0;
                while got < want {
                    match d.file.read(&mut data[got..want]) {
                        Ok(0) | Err(_) => break,
                        Ok(n) => got += n,
                    }
                }
                let m = LOG_DATA_DATA {
                    ofs: d.offset,
                    id: d.id,
                    count: got as u8,
                    data,
                };
                d.offset += got as u32;
                d.remaining -= got as u32;
                // Done at the end of the request or of the file (PX4's `_log_send_data`).
                if got < LOG_DATA_LEN || d.remaining == 0 {
                    log.download = None;
                }
                MavMessage::LOG_DATA(m)
            } else {
                return;
            };
            self.send(Link::Gcs, msg);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;

    #[test]
    fn a_flight_from_arming_to_disarming_is_one_ulog_the_log_protocol_serves() {
        let dir = std::env::temp_dir().join(format!("sitl-logger-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut s = Sim::new();
        s.v.enable_logging(&dir);
        s.run(0.1);
        assert!(
            s.v.current_log().is_none(),
            "nothing is logged before arming"
        );
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(1.0);
        let path = s.v.current_log().unwrap().to_path_buf();
        assert!(
            path.ends_with("log/sess001/log001.ulg"),
            "{}",
            path.display()
        );
        assert!(
            s.texts()
                .iter()
                .any(|t| t == "[logger] log/sess001/log001.ulg")
        );
        let mut disarm = arm_args();
        disarm[0] = 0.0;
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm);
        s.run(0.1);
        assert!(s.v.current_log().is_none());
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"ULog\x01\x12\x35\x01");
        // The flag bits right after the header, as the spec wants.
        assert_eq!(&bytes[16..19], &[40, 0, b'B']);

        // LOG_REQUEST_LIST: one log, its size.
        s.gcs(MavMessage::LOG_REQUEST_LIST(LOG_REQUEST_LIST_DATA {
            start: 0,
            end: 0xFFFF,
            target_system: 1,
            target_component: 1,
        }));
        s.v.handle_wall_time(s.wall_us + 10_000);
        s.collect();
        let entries: Vec<LOG_ENTRY_DATA> = s
            .gcs_rx
            .iter()
            .filter_map(|m| match m {
                MavMessage::LOG_ENTRY(e) => Some(e.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(entries.len(), 1);
        assert_eq!((entries[0].id, entries[0].num_logs), (0, 1));
        assert_eq!(entries[0].size as usize, bytes.len());

        // LOG_REQUEST_DATA: the bytes, at most LOG_FRAMES_PER_TURN frames a turn.
        s.gcs(MavMessage::LOG_REQUEST_DATA(LOG_REQUEST_DATA_DATA {
            ofs: 0,
            count: u32::MAX,
            id: 0,
            target_system: 1,
            target_component: 1,
        }));
        let mut got = Vec::new();
        let mut t = s.wall_us + 20_000;
        for _ in 0..10_000 {
            s.gcs_rx.clear();
            s.v.handle_wall_time(t);
            s.collect();
            let frames: Vec<LOG_DATA_DATA> = s
                .gcs_rx
                .iter()
                .filter_map(|m| match m {
                    MavMessage::LOG_DATA(d) => Some(d.clone()),
                    _ => None,
                })
                .collect();
            assert!(frames.len() <= LOG_FRAMES_PER_TURN);
            for f in &frames {
                assert_eq!(f.ofs as usize, got.len());
                got.extend_from_slice(&f.data[..usize::from(f.count)]);
            }
            if frames
                .last()
                .is_some_and(|f| usize::from(f.count) < LOG_DATA_LEN)
            {
                break;
            }
            t += super::super::ftp::BURST_PERIOD_US;
        }
        assert_eq!(got, bytes);

        // LOG_ERASE: gone; the list says no log.
        s.gcs(MavMessage::LOG_ERASE(LOG_ERASE_DATA {
            target_system: 1,
            target_component: 1,
        }));
        assert!(!path.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A file system of 1000 MiB (so the logger keeps 100 MiB free, a tenth) on which other
    /// files take 100 MiB and each session directory 150 MiB: six sessions leave nothing
    /// free, five leave 150 MiB.
    fn crowded(log_dir: &Path) -> Option<(u64, u64)> {
        let sessions = std::fs::read_dir(log_dir)
            .ok()?
            .flatten()
            .filter(|d| d.file_name().to_string_lossy().starts_with("sess"))
            .count() as u64;
        Some(((900 * MIB).saturating_sub(sessions * 150 * MIB), 1000 * MIB))
    }

    /// 30 MiB free of 1000 MiB, whatever is deleted.
    fn almost_full(_: &Path) -> Option<(u64, u64)> {
        Some((30 * MIB, 1000 * MIB))
    }

    #[test]
    fn the_oldest_sessions_go_while_the_storage_is_short_of_space() {
        let dir = std::env::temp_dir().join(format!("sitl-logger-space-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // Created oldest first (sessions of equal times go by name, sess001 first).
        for n in 1..=6 {
            std::fs::create_dir_all(dir.join(format!("log/sess{n:03}"))).unwrap();
        }
        let mut log = FlightLog::with_space(&dir, crowded);
        let (_f, path) = log.create().unwrap();
        let mut left: Vec<String> = std::fs::read_dir(dir.join("log"))
            .unwrap()
            .flatten()
            .map(|d| d.file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        // sess001 (the oldest) was deleted and its number taken by this run's session.
        assert_eq!(
            left,
            [
                "sess001", "sess002", "sess003", "sess004", "sess005", "sess006"
            ]
        );
        assert!(path.ends_with("sess001/log001.ulg"), "{}", path.display());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_storage_almost_full_is_not_logged_and_the_operator_is_told() {
        let dir = std::env::temp_dir().join(format!("sitl-logger-full-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut s = Sim::new();
        s.v.flight_log = Some(FlightLog::with_space(&dir, almost_full));
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args()),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run(1.0);
        assert!(s.v.current_log().is_none());
        assert!(
            s.texts()
                .iter()
                .any(|t| t == "[logger] Not logging; storage almost full: 30 MiB"),
            "{:?}",
            s.texts()
        );
        let sessions = std::fs::read_dir(dir.join("log")).unwrap().count();
        assert_eq!(
            sessions, 0,
            "no session directory for a run that is not logged"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn old_sessions_are_removed_beyond_the_ones_kept() {
        let dir = std::env::temp_dir().join(format!("sitl-logger-old-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for n in 1..=SESSIONS_KEPT + 5 {
            std::fs::create_dir_all(dir.join(format!("log/sess{n:03}"))).unwrap();
        }
        let mut log = FlightLog::new(&dir);
        let (_f, path) = log.create().unwrap();
        let left = std::fs::read_dir(dir.join("log")).unwrap().count();
        assert_eq!(left, SESSIONS_KEPT);
        assert!(path.starts_with(dir.join("log")));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
