//! The autopilot as a MAVLink component a ground station reaches through the vehicle (the
//! vehicle routes by target system and component, `sitl`'s `vehicle::core::router`): its
//! parameters, its commands and MAVLink FTP of its policies directory. Sans-IO like the
//! policy link: messages and time in, messages out; the driver runs the swaps it asks for
//! (`crate::swap`) and reports their progress back.
//!
//! We are `(S, 191)`. A message is ours when its target system is S or 0 and its target
//! component 191 or 0 (broadcast), as PX4's `MavlinkReceiver::evaluate_target_ok` decides for
//! its own component (`src/modules/mavlink/mavlink_receiver.cpp`). A broadcast command that
//! is not one of ours is left alone (the flight controller answers it); one addressed to us
//! always gets a COMMAND_ACK (MAV_RESULT_UNSUPPORTED when it is not ours), as the command
//! protocol asks.
//!
//! Parameters (PARAM_REQUEST_LIST / _READ / PARAM_SET; integers bytewise, as PX4 and the
//! vehicle send them), all read-only: PARAM_SET of one is answered with PARAM_ERROR
//! (MAV_PARAM_ERROR_READ_ONLY) and its unchanged PARAM_VALUE:
//! - `AP_RATE_HZ` (REAL32): the control rate of the run;
//! - `AP_LOCKSTEP` (INT32): 1 in lockstep;
//! - `AP_FAULT_RUN` (INT32): consecutive faulty ticks that stop the commands
//!   (`policy_wire::limits::FAULT_RUN_LIMIT`);
//! - `AP_STALE_MS` (INT32): the oldest state acted on in real time (`link::STALE_STATE_MS`);
//! - `AP_POL_CRC` (INT32): the MAVLink CRC32 of the active policy file (what `CalcFileCRC32`
//!   of it answers);
//! - `AP_POL_SWAPS` (INT32): swaps done in this run.
//!
//! String parameters (PARAM_EXT_REQUEST_LIST / _READ / PARAM_EXT_SET,
//! MAV_PARAM_EXT_TYPE_CUSTOM, the extended parameter protocol's way to carry text):
//! - `AP_POLICY`: the active policy's file name (read-only: a swap changes it);
//! - `AP_POL_NEXT`: the file of the policies directory that [`SWAP_COMMAND`] loads.
//!
//! The swap: PARAM_EXT_SET `AP_POL_NEXT` to a file name, then COMMAND_LONG [`SWAP_COMMAND`]
//! (MAV_CMD_USER_1, 31010) with param1 = 1 and the file's CRC32 in param2 (upper 16 bits) and
//! param3 (lower 16 bits) to load only those bytes, or param1 = 0 to skip that check.
//! COMMAND_LONG has only floats, which carry a file name badly and a 32-bit CRC only in two
//! halves; a string parameter is what the extended parameter protocol is for, and a pymavlink
//! user sends it with one `param_ext_set_send` call. The command is answered
//! MAV_RESULT_IN_PROGRESS (progress 0, then after each check), then ACCEPTED once the new
//! policy flies, or DENIED (nothing to load), TEMPORARILY_REJECTED (busy) or FAILED (a check
//! refused the model; `result_param2` is the [`Stage`]), each refusal with a STATUSTEXT (in
//! chunks, the MAVLink 2 way to send a long text) saying why.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use mavlink::MavHeader;
use mavlink::dialects::common::*;

use crate::swap::{Stage, SwapRefusal, SwapRequest};
use policy_wire::ids::AUTOPILOT_COMPID;

/// AUTOPILOT_VERSION's message id (MAV_CMD_REQUEST_MESSAGE's param1).
const AUTOPILOT_VERSION_ID: u32 = 148;
/// The hot-swap command (a MAV_CMD_USER_* id is free for a system's own use, common.xml).
pub const SWAP_COMMAND: MavCmd = MavCmd::MAV_CMD_USER_1;
/// Burst frames per wall-clock turn of [`Component::handle_timeout`], and the turn, ms: 8
/// frames of 239 bytes a millisecond, as the vehicle paces its own FTP bursts
/// (`sitl::vehicle::core::ftp`).
pub const BURST_FRAMES_PER_TURN: usize = 8;
pub const BURST_PERIOD_MS: u64 = 1;
/// The names of the string parameters.
pub const PARAM_POLICY: &str = "AP_POLICY";
pub const PARAM_POLICY_NEXT: &str = "AP_POL_NEXT";
/// A file name the string parameters can carry: PARAM_EXT_VALUE's 128 characters, less one so
/// that the text always ends with a NUL.
pub const MAX_NAME_LEN: usize = 127;

/// How the component is set up.
#[derive(Debug, Clone)]
pub struct ComponentConfig {
    pub sysid: u8,
    /// The policies directory served over FTP and loaded from (`--policies-dir`); `None`:
    /// no FTP and no swap.
    pub policies_dir: Option<PathBuf>,
    pub rate_hz: f64,
    pub lockstep: bool,
    /// The active policy's file name and CRC32.
    pub policy_name: String,
    pub policy_crc32: u32,
    /// Vehicles one policy serves: a swap is refused for a fleet (one batched policy).
    pub links: usize,
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ComponentStats {
    /// Messages addressed to us (or broadcast) that we handled.
    pub handled: u64,
    /// Messages from the ground station that were not for us.
    pub ignored: u64,
    pub swaps: u64,
    pub swaps_refused: u64,
}

#[derive(Debug, Clone)]
struct Pending {
    requester: (u8, u8),
}

/// The autopilot's MAVLink component on one link.
#[derive(Debug)]
pub struct Component {
    cfg: ComponentConfig,
    ftp: Option<mavftp::Server>,
    /// Why FTP is off although a directory was given.
    ftp_error: Option<String>,
    next_burst_ms: u64,
    next_name: String,
    pending: Option<Pending>,
    requests: VecDeque<SwapRequest>,
    tx: VecDeque<MavMessage>,
    log: VecDeque<String>,
    text_id: u16,
    stats: ComponentStats,
}

/// A numeric parameter: name, type, value as PARAM_VALUE's float field carries it.
type NumParam = (&'static str, MavParamType, f32);

fn int(v: i32) -> f32 {
    // Bytewise: the int32's four bytes in the float field (PX4, the vehicle's params.rs).
    f32::from_bits(v as u32)
}

fn text_of<const N: usize>(c: &mavlink::types::CharArray<N>) -> String {
    let b: &[u8] = &c[..];
    let end = b.iter().position(|&x| x == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// Whether `name` is a plain file name the policies directory may hold: not empty, at most
/// [`MAX_NAME_LEN`] bytes, no `/`, no NUL, not `.` or `..`.
pub fn valid_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("empty (expected a file name of the policies directory)".into());
    }
    if name.len() > MAX_NAME_LEN {
        return Err(format!("{} bytes (at most {MAX_NAME_LEN})", name.len()));
    }
    if name.contains('/') || name.contains('\0') || name == "." || name == ".." {
        return Err(format!(
            "{name:?} is not a plain file name (expected e.g. uav_nominal.onnx)"
        ));
    }
    Ok(())
}

impl Component {
    /// A component of `cfg`; FTP starts when the policies directory can be served (else it
    /// stays off and [`Self::poll_log`] says why).
    pub fn new(cfg: ComponentConfig) -> Self {
        let (ftp, ftp_error) = match &cfg.policies_dir {
            Some(d) => {
                match mavftp::Server::new(mavftp::Config::new(d, cfg.sysid, AUTOPILOT_COMPID)) {
                    Ok(s) => (Some(s), None),
                    Err(e) => (None, Some(e.to_string())),
                }
            }
            None => (None, None),
        };
        let mut c = Component {
            cfg,
            ftp,
            ftp_error,
            next_burst_ms: 0,
            next_name: String::new(),
            pending: None,
            requests: VecDeque::new(),
            tx: VecDeque::new(),
            log: VecDeque::new(),
            text_id: 0,
            stats: ComponentStats::default(),
        };
        if let Some(e) = c.ftp_error.clone() {
            c.log
                .push_back(format!("autopilot: FTP off: {e}; swaps refused"));
        }
        c
    }

    /// The policies directory served (canonical), if FTP runs.
    pub fn policies_dir(&self) -> Option<&Path> {
        self.ftp.as_ref().map(|f| f.root())
    }

    pub fn stats(&self) -> ComponentStats {
        self.stats
    }

    /// The FTP server's counters, if it runs.
    pub fn ftp_stats(&self) -> Option<mavftp::Stats> {
        self.ftp.as_ref().map(|f| f.stats())
    }

    /// The active policy's file name.
    pub fn policy_name(&self) -> &str {
        &self.cfg.policy_name
    }

    /// The next message to send.
    pub fn poll_transmit(&mut self) -> Option<MavMessage> {
        self.tx.pop_front()
    }

    /// The next line for the operator's log (every swap's outcome, uncut).
    pub fn poll_log(&mut self) -> Option<String> {
        self.log.pop_front()
    }

    /// The next swap to run (the driver checks the link's state and starts `crate::swap`).
    pub fn poll_swap(&mut self) -> Option<SwapRequest> {
        self.requests.pop_front()
    }

    /// When [`Self::handle_timeout`] has work, ms (a burst or a CRC under way).
    pub fn poll_timeout(&self) -> Option<u64> {
        self.ftp
            .as_ref()
            .is_some_and(|f| f.busy())
            .then_some(self.next_burst_ms)
    }

    /// Time: FTP bursts (paced), CRC work, idle sessions.
    pub fn handle_timeout(&mut self, now_ms: u64) {
        let turn = now_ms >= self.next_burst_ms;
        if turn {
            self.next_burst_ms = now_ms + BURST_PERIOD_MS;
        }
        if let Some(f) = self.ftp.as_mut() {
            f.poll(now_ms, if turn { BURST_FRAMES_PER_TURN } else { 0 });
        }
        self.drain_ftp();
    }

    fn for_us(&self, sys: u8, comp: u8) -> bool {
        (sys == self.cfg.sysid || sys == 0) && (comp == AUTOPILOT_COMPID || comp == 0)
    }

    /// One message from anyone but the vehicle's flight controller (the driver gives those to
    /// the policy link) at `now_ms`.
    pub fn handle_message(&mut self, now_ms: u64, h: &MavHeader, msg: &MavMessage) {
        let from = (h.system_id as u8, h.component_id);
        let handled = match msg {
            MavMessage::PARAM_REQUEST_LIST(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                let n = self.num_params().len();
                for i in 0..n {
                    self.send_param(i);
                }
                true
            }
            MavMessage::PARAM_REQUEST_READ(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                self.param_read(
                    from,
                    m.target_component,
                    m.param_index,
                    &text_of(&m.param_id),
                )
            }
            MavMessage::PARAM_SET(m) if self.for_us(m.target_system, m.target_component) => {
                self.param_set(from, m.target_component, &text_of(&m.param_id))
            }
            MavMessage::PARAM_EXT_REQUEST_LIST(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                self.send_ext(0);
                self.send_ext(1);
                true
            }
            MavMessage::PARAM_EXT_REQUEST_READ(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                let id = text_of(&m.param_id);
                let i = match m.param_index {
                    -1 => [PARAM_POLICY, PARAM_POLICY_NEXT]
                        .iter()
                        .position(|n| *n == id),
                    k => usize::try_from(k).ok().filter(|&k| k < 2),
                };
                match i {
                    Some(i) => {
                        self.send_ext(i);
                        true
                    }
                    None => false,
                }
            }
            MavMessage::PARAM_EXT_SET(m) if self.for_us(m.target_system, m.target_component) => {
                self.param_ext_set(&text_of(&m.param_id), &text_of(&m.param_value))
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                if c.command == SWAP_COMMAND {
                    self.swap_command(from, c);
                    true
                } else if c.target_component == AUTOPILOT_COMPID
                    && c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE
                    && c.param1 == AUTOPILOT_VERSION_ID as f32
                {
                    // The FTP spec's "Protocol Discovery": AUTOPILOT_VERSION with
                    // MAV_PROTOCOL_CAPABILITY_FTP, sent after its ACK.
                    self.ack(from, c.command, MavResult::MAV_RESULT_ACCEPTED, 0, 0);
                    self.tx.push_back(self.version());
                    true
                } else if c.target_component == AUTOPILOT_COMPID {
                    self.ack(from, c.command, MavResult::MAV_RESULT_UNSUPPORTED, 0, 0);
                    true
                } else {
                    false
                }
            }
            MavMessage::COMMAND_INT(c)
                if c.target_component == AUTOPILOT_COMPID
                    && (c.target_system == self.cfg.sysid || c.target_system == 0) =>
            {
                let r = if c.command == SWAP_COMMAND {
                    MavResult::MAV_RESULT_COMMAND_LONG_ONLY
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                };
                self.ack(from, c.command, r, 0, 0);
                true
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(m) => self.handle_ftp(now_ms, from, m),
            _ => false,
        };
        if handled {
            self.stats.handled += 1;
        } else {
            self.stats.ignored += 1;
        }
    }

    fn handle_ftp(&mut self, now_ms: u64, from: (u8, u8), m: &FILE_TRANSFER_PROTOCOL_DATA) -> bool {
        let Some(ftp) = self.ftp.as_mut() else {
            return false;
        };
        let req = mavftp::Request {
            from_system: from.0,
            from_component: from.1,
            target_network: m.target_network,
            target_system: m.target_system,
            target_component: m.target_component,
            payload: &m.payload,
        };
        if !ftp.handle(now_ms, &req) {
            return false;
        }
        // A CRC job (our files are small) may be done at once; bursts wait for their turns.
        ftp.poll(now_ms, 0);
        self.drain_ftp();
        true
    }

    fn drain_ftp(&mut self) {
        while let Some(r) = self.ftp.as_mut().and_then(|f| f.poll_transmit()) {
            self.tx.push_back(MavMessage::FILE_TRANSFER_PROTOCOL(
                FILE_TRANSFER_PROTOCOL_DATA {
                    target_network: 0,
                    target_system: r.target_system,
                    target_component: r.target_component,
                    payload: r.payload,
                },
            ));
        }
    }

    /// AUTOPILOT_VERSION of this component: MAVLink 2, int parameters bytewise, and FTP when
    /// the policies directory is served.
    fn version(&self) -> MavMessage {
        let mut caps = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE;
        if self.ftp.is_some() {
            caps |= MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_FTP;
        }
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: caps,
            uid: 0x4150_0000_0000_0000 | u64::from(self.cfg.sysid),
            ..Default::default()
        })
    }

    fn num_params(&self) -> [NumParam; 6] {
        use MavParamType::{MAV_PARAM_TYPE_INT32 as I, MAV_PARAM_TYPE_REAL32 as R};
        [
            ("AP_RATE_HZ", R, self.cfg.rate_hz as f32),
            ("AP_LOCKSTEP", I, int(i32::from(self.cfg.lockstep))),
            (
                "AP_FAULT_RUN",
                I,
                int(policy_wire::limits::FAULT_RUN_LIMIT as i32),
            ),
            ("AP_STALE_MS", I, int(crate::link::STALE_STATE_MS as i32)),
            ("AP_POL_CRC", I, int(self.cfg.policy_crc32 as i32)),
            ("AP_POL_SWAPS", I, int(self.stats.swaps as i32)),
        ]
    }

    fn send_param(&mut self, i: usize) {
        let p = self.num_params();
        let Some(&(name, ty, value)) = p.get(i) else {
            return;
        };
        self.tx.push_back(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: p.len() as u16,
            param_index: i as u16,
            param_id: name.into(),
            param_type: ty,
        }));
    }

    fn param_index(&self, index: i16, id: &str) -> Option<usize> {
        let p = self.num_params();
        match index {
            -1 => p.iter().position(|(n, ..)| *n == id),
            k => usize::try_from(k).ok().filter(|&k| k < p.len()),
        }
    }

    fn param_error(&mut self, to: (u8, u8), index: i16, id: &str, error: MavParamError) {
        self.tx.push_back(MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
            param_index: index,
            target_system: to.0,
            target_component: to.1,
            param_id: id.into(),
            error,
        }));
    }

    fn param_read(&mut self, from: (u8, u8), target: u8, index: i16, id: &str) -> bool {
        match self.param_index(index, id) {
            Some(i) => {
                self.send_param(i);
                true
            }
            // Only one addressed to us hears "no such parameter"; a broadcast is the others'.
            None if target == AUTOPILOT_COMPID => {
                self.param_error(
                    from,
                    index,
                    id,
                    MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                );
                true
            }
            None => false,
        }
    }

    fn param_set(&mut self, from: (u8, u8), target: u8, id: &str) -> bool {
        match self.param_index(-1, id) {
            Some(i) => {
                self.param_error(from, i as i16, id, MavParamError::MAV_PARAM_ERROR_READ_ONLY);
                // Older ground stations wait for a PARAM_VALUE: the value, unchanged.
                self.send_param(i);
                true
            }
            None if target == AUTOPILOT_COMPID => {
                self.param_error(from, -1, id, MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST);
                true
            }
            None => false,
        }
    }

    fn ext_value(&self, i: usize) -> (&'static str, &str) {
        if i == 0 {
            (PARAM_POLICY, &self.cfg.policy_name)
        } else {
            (PARAM_POLICY_NEXT, &self.next_name)
        }
    }

    fn send_ext(&mut self, i: usize) {
        let (id, value) = self.ext_value(i);
        let m = MavMessage::PARAM_EXT_VALUE(PARAM_EXT_VALUE_DATA {
            param_count: 2,
            param_index: i as u16,
            param_id: id.into(),
            param_value: value.into(),
            param_type: MavParamExtType::MAV_PARAM_EXT_TYPE_CUSTOM,
        });
        self.tx.push_back(m);
    }

    fn ext_ack(&mut self, id: &str, value: &str, result: ParamAck) {
        self.tx
            .push_back(MavMessage::PARAM_EXT_ACK(PARAM_EXT_ACK_DATA {
                param_id: id.into(),
                param_value: value.into(),
                param_type: MavParamExtType::MAV_PARAM_EXT_TYPE_CUSTOM,
                param_result: result,
            }));
    }

    fn param_ext_set(&mut self, id: &str, value: &str) -> bool {
        match id {
            PARAM_POLICY_NEXT => match valid_name(value) {
                Ok(()) => {
                    self.next_name = value.to_string();
                    self.ext_ack(id, value, ParamAck::PARAM_ACK_ACCEPTED);
                }
                Err(e) => {
                    let current = self.next_name.clone();
                    self.ext_ack(id, &current, ParamAck::PARAM_ACK_VALUE_UNSUPPORTED);
                    self.text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("autopilot: {PARAM_POLICY_NEXT}: {e}"),
                    );
                }
            },
            PARAM_POLICY => {
                let current = self.cfg.policy_name.clone();
                self.ext_ack(id, &current, ParamAck::PARAM_ACK_FAILED);
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!(
                        "autopilot: {PARAM_POLICY} is read-only: set {PARAM_POLICY_NEXT} and send command {}",
                        SWAP_COMMAND as u32
                    ),
                );
            }
            _ => return false,
        }
        true
    }

    /// COMMAND_ACK to `to`.
    fn ack(&mut self, to: (u8, u8), command: MavCmd, result: MavResult, progress: u8, p2: i32) {
        self.tx.push_back(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress,
            result_param2: p2,
            target_system: to.0,
            target_component: to.1,
        }));
    }

    /// A STATUSTEXT of any length: one message, or 50-byte chunks sharing a non-zero `id`
    /// with `chunk_seq` counting from 0 (common.xml STATUSTEXT; a text that fills its last
    /// chunk is followed by an empty one, whose NUL ends it). Also logged whole.
    pub fn text(&mut self, severity: MavSeverity, text: &str) {
        self.log.push_back(text.to_string());
        let bytes = text.as_bytes();
        if bytes.len() < 50 {
            self.tx.push_back(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: text.into(),
                id: 0,
                chunk_seq: 0,
            }));
            return;
        }
        self.text_id = self.text_id.wrapping_add(1).max(1);
        let mut chunks: Vec<&[u8]> = bytes.chunks(50).collect();
        if bytes.len().is_multiple_of(50) {
            chunks.push(&[]);
        }
        // At most 255 chunks (chunk_seq is a u8): 12 kB, far more than any text of ours.
        for (k, c) in chunks.iter().enumerate().take(256) {
            let mut t = [0u8; 50];
            t[..c.len()].copy_from_slice(c);
            self.tx.push_back(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: t.into(),
                id: self.text_id,
                chunk_seq: k as u8,
            }));
        }
    }

    fn swap_command(&mut self, from: (u8, u8), c: &COMMAND_LONG_DATA) {
        let refuse = |s: &mut Self, result: MavResult, stage: Stage, why: String| {
            s.stats.swaps_refused += 1;
            s.ack(from, SWAP_COMMAND, result, 0, stage as i32);
            s.text(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("autopilot: swap refused: {why}"),
            );
        };
        if self.pending.is_some() {
            let why = "another swap is in progress".to_string();
            return refuse(
                self,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                Stage::Busy,
                why,
            );
        }
        if self.cfg.links > 1 {
            let why = format!(
                "one policy flies {} vehicles in one batch; swap with one vehicle per autopilot",
                self.cfg.links
            );
            return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::Busy, why);
        }
        let Some(root) = self.ftp.as_ref().map(|f| f.root().to_path_buf()) else {
            let why = match &self.ftp_error {
                Some(e) => format!("no policies directory ({e})"),
                None => "no policies directory".to_string(),
            };
            return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::File, why);
        };
        let name = self.next_name.clone();
        if let Err(e) = valid_name(&name) {
            let why = format!("{PARAM_POLICY_NEXT} {e}");
            return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::File, why);
        }
        let expect_crc32 = match c.param1 {
            0.0 => None,
            1.0 => match (half(c.param2), half(c.param3)) {
                (Some(hi), Some(lo)) => Some(hi << 16 | lo),
                _ => {
                    let why = format!(
                        "param2 {} and param3 {}: expected the CRC32's halves, whole numbers 0 to 65535",
                        c.param2, c.param3
                    );
                    return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::File, why);
                }
            },
            x => {
                let why =
                    format!("param1 {x}: expected 0 (no CRC check) or 1 (CRC32 in param2, param3)");
                return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::File, why);
            }
        };
        let root = match mavftp::root::Root::new(&root) {
            Ok(r) => r,
            Err(e) => {
                let why = format!("policies directory: {e}");
                return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::File, why);
            }
        };
        let path = match root.resolve(name.as_bytes()) {
            Ok(r) if r.full.is_file() => r.full,
            Ok(_) => {
                let why = format!("{name}: no such file in the policies directory");
                return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::File, why);
            }
            Err(_) => {
                let why = format!("{name}: outside the policies directory");
                return refuse(self, MavResult::MAV_RESULT_DENIED, Stage::File, why);
            }
        };
        self.pending = Some(Pending { requester: from });
        self.ack(from, SWAP_COMMAND, MavResult::MAV_RESULT_IN_PROGRESS, 0, 0);
        self.log
            .push_back(format!("autopilot: loading {name} for a swap"));
        self.requests.push_back(SwapRequest {
            path,
            name,
            expect_crc32,
        });
    }

    /// The swap under way reached `percent`.
    pub fn swap_progress(&mut self, percent: u8) {
        if let Some(p) = self.pending.clone() {
            self.ack(
                p.requester,
                SWAP_COMMAND,
                MavResult::MAV_RESULT_IN_PROGRESS,
                percent.min(99),
                0,
            );
        }
    }

    /// The swap under way was refused (by a check, or by the driver: `result`).
    pub fn swap_refused(&mut self, result: MavResult, r: &SwapRefusal) {
        let Some(p) = self.pending.take() else {
            return;
        };
        self.stats.swaps_refused += 1;
        self.ack(p.requester, SWAP_COMMAND, result, 0, r.stage as i32);
        self.text(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!(
                "autopilot: swap refused, {} keeps flying: {r}",
                self.cfg.policy_name
            ),
        );
    }

    /// The new policy flies from tick `tick` on: ACCEPTED, the announcement, the parameters.
    pub fn swap_done(&mut self, name: &str, crc32: u32, tick: u64) {
        let Some(p) = self.pending.take() else {
            return;
        };
        let old = std::mem::replace(&mut self.cfg.policy_name, name.to_string());
        self.cfg.policy_crc32 = crc32;
        self.stats.swaps += 1;
        self.ack(
            p.requester,
            SWAP_COMMAND,
            MavResult::MAV_RESULT_ACCEPTED,
            100,
            0,
        );
        self.text(
            MavSeverity::MAV_SEVERITY_NOTICE,
            &format!("autopilot: policy {name} flying from tick {tick} (was {old})"),
        );
        // A changed parameter is sent unasked (the parameter protocol).
        self.send_ext(0);
        for (i, (n, ..)) in self.num_params().iter().enumerate() {
            if *n == "AP_POL_CRC" || *n == "AP_POL_SWAPS" {
                self.send_param(i);
            }
        }
    }

    /// Whether a swap is under way.
    pub fn swap_pending(&self) -> bool {
        self.pending.is_some()
    }
}

/// A whole number 0..=65535 carried in a float.
fn half(x: f32) -> Option<u32> {
    ((0.0..=65535.0).contains(&x) && x.fract() == 0.0).then_some(x as u32)
}

#[cfg(test)]
#[path = "component_tests.rs"]
mod tests;
