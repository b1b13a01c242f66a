//! Recorded runs for the page's time slider: a `.tlog` (the telemetry log QGroundControl,
//! MAVProxy, pymavlink's `mavlogfile` and `sitl --tlog` write) or a training evaluation's
//! episodes file (`train eval --episodes-out`).
//!
//! A `.tlog` is a sequence of records, each a 64-bit big-endian UNIX time in microseconds and
//! one MAVLink frame (pymavlink `mavutil.mavlogfile`; MAVLink "Telemetry Log" of QGC). Its
//! frames go through the live ground station's own decoding ([`Station::passive`]), so a
//! replay shows what the live view would have shown. Time on the slider is the log's.
//!
//! Hostile input: a record whose frame is bad is counted and the reader resynchronises byte
//! by byte (as pymavlink does); a record cut by the end of the file is counted; the file size
//! and the samples kept are bounded ([`MAX_TLOG_BYTES`], [`MAX_SAMPLES`]); a file that holds
//! no vehicle is an error that says so.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;

use mavlink::dialects::common::{MavMessage, MavMissionType};
use mission::{Gate, World, WorldFile};
use serde::Serialize;
use serde_json::Value;

use crate::scene::{GateJson, WorldJson, gates_json};
use crate::station::{Flier, Station, StationCounts};
use crate::wire::{FrameError, read_frame};

/// Largest `.tlog` or episodes file read, bytes (an hour of a 16-vehicle fleet's telemetry at
/// the view's rates is about 400 MB; a larger file is refused, not read in part).
pub const MAX_TLOG_BYTES: u64 = 512 * 1024 * 1024;
/// Most samples kept over all vehicles and runs (each 8 numbers on the page): beyond, the
/// rest of the log is left out and the run says so (`truncated`).
pub const MAX_SAMPLES: usize = 400_000;
/// Samples closer than this to the previous one of a vehicle are skipped, us: a 50 Hz stream
/// (the view's rate) is kept whole with its jitter, a faster one thinned to about 66 Hz.
pub const MIN_SAMPLE_INTERVAL_US: u64 = 15_000;
/// Longest step between two records taken as time passing, us; a longer one (or a step
/// backwards) is taken as none.
pub const MAX_STEP_US: u64 = 60_000_000;
/// Most episodes of an episodes file.
pub const MAX_EPISODES: usize = 10_000;

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{file}: {problem}")]
    File { file: String, problem: String },
    #[error("{file}: {field}: {problem}")]
    Field {
        file: String,
        field: String,
        problem: String,
    },
}

/// One vehicle's samples: times (s from the run's start), NED positions (3 per sample),
/// attitude quaternions (w, x, y, z: 4 per sample), current gate (-1: unknown) and who flies
/// (1: the policy).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Track {
    pub id: u32,
    pub t: Vec<f32>,
    pub p: Vec<f32>,
    pub q: Vec<f32>,
    pub gate: Vec<i16>,
    pub policy: Vec<u8>,
}

impl Track {
    pub fn len(&self) -> usize {
        self.t.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// A recorded run for the slider.
#[derive(Debug, Clone, Serialize)]
pub struct Run {
    pub name: String,
    pub world: Option<WorldJson>,
    pub gates: Vec<GateJson>,
    pub home: Option<[f64; 3]>,
    pub duration_s: f64,
    pub vehicles: Vec<Track>,
    /// How the run ended (episodes: "completed", "crash", "timeout"), if known.
    pub outcome: Option<String>,
    /// The sample cap cut the run short.
    pub truncated: bool,
}

/// What a replay serves (`GET /api/replay`).
#[derive(Debug, Clone, Serialize)]
pub struct Replay {
    pub mode: &'static str,
    pub source: String,
    pub runs: Vec<Run>,
    /// Of a `.tlog`: what its frames were and what was dropped.
    pub counts: Option<StationCounts>,
    /// Records of a `.tlog` that were cut short or started no frame.
    pub bad_records: u64,
}

fn read_bounded(path: &Path) -> Result<Vec<u8>, ReplayError> {
    let file = path.display().to_string();
    let err = |problem: String| ReplayError::File {
        file: file.clone(),
        problem,
    };
    let meta = std::fs::metadata(path).map_err(|e| err(format!("cannot read: {e}")))?;
    if meta.len() > MAX_TLOG_BYTES {
        return Err(err(format!(
            "{} bytes, more than the {} a replay reads",
            meta.len(),
            MAX_TLOG_BYTES
        )));
    }
    std::fs::read(path).map_err(|e| err(format!("cannot read: {e}")))
}

/// Reads a `.tlog` into one run. `gates` and `world` (from `--plan` / `--world`) are drawn
/// when the log holds no downloaded mission.
pub fn read_tlog(
    path: &Path,
    plan_gates: Option<&[Gate]>,
    world: Option<&World>,
    clock: Clock,
) -> Result<Replay, ReplayError> {
    let bytes = read_bounded(path)?;
    let file = path.display().to_string();
    parse_tlog_with(&bytes, &file, plan_gates, world, clock)
}

/// Which time the slider shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Clock {
    /// The log's own timestamps (when the ground station received each frame), as
    /// QGroundControl's and MAVExplorer's replays do.
    #[default]
    Log,
    /// The vehicle's `time_boot_ms` of its position and attitude messages: the simulated time
    /// of a sitl flight run faster than real time (`--lockstep`, `--speed`). The vehicles of
    /// one log are taken to share one clock (one sitl process's fleet does).
    Vehicle,
}

/// The vehicle's clock of a pose message, us.
fn boot_us(m: &MavMessage) -> Option<u64> {
    match m {
        MavMessage::LOCAL_POSITION_NED(p) => Some(p.time_boot_ms as u64 * 1000),
        MavMessage::ATTITUDE_QUATERNION(a) => Some(a.time_boot_ms as u64 * 1000),
        _ => None,
    }
}

/// [`parse_tlog_with`] on the log's clock.
pub fn parse_tlog(
    bytes: &[u8],
    file: &str,
    plan_gates: Option<&[Gate]>,
    world: Option<&World>,
) -> Result<Replay, ReplayError> {
    parse_tlog_with(bytes, file, plan_gates, world, Clock::Log)
}

/// [`read_tlog`] on bytes; `file` names them in errors.
pub fn parse_tlog_with(
    bytes: &[u8],
    file: &str,
    plan_gates: Option<&[Gate]>,
    world: Option<&World>,
    clock: Clock,
) -> Result<Replay, ReplayError> {
    let mut boot0_us: Option<u64> = None;
    let mut st = Station::passive();
    let from: SocketAddr = ([127, 0, 0, 1], 0).into();
    let mut tracks: BTreeMap<u8, Track> = BTreeMap::new();
    let mut last_us: BTreeMap<u8, u64> = BTreeMap::new();
    // The mission as the vehicle sent it to a ground station that downloaded it (the log has
    // both directions): count, then items by sequence number.
    let mut downloads: BTreeMap<
        u8,
        (
            u16,
            BTreeMap<u16, mavlink::dialects::common::MISSION_ITEM_INT_DATA>,
        ),
    > = BTreeMap::new();
    // Time since the log's start: the sum of the steps between records, each step taken only
    // when it is forward and under MAX_STEP_US; a record with a wild timestamp (a clock step,
    // a flipped bit) costs the steps to and from it, not the rest of the log.
    let (mut i, mut prev_raw, mut t_us) = (0usize, None::<u64>, 0u64);
    let (mut bad_records, mut samples, mut truncated) = (0u64, 0usize, false);
    let mut resyncing = false;
    while i + 8 < bytes.len() {
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[i..i + 8]);
        let raw_us = u64::from_be_bytes(ts);
        match read_frame(&bytes[i + 8..]) {
            Ok((f, n)) => {
                resyncing = false;
                i += 8 + n;
                st.counts.wire.frames += 1;
                let step = prev_raw
                    .and_then(|p| raw_us.checked_sub(p))
                    .filter(|&d| d <= MAX_STEP_US)
                    .unwrap_or(0);
                prev_raw = Some(raw_us);
                t_us += step;
                let now_ms = t_us / 1000;
                match &f.msg {
                    MavMessage::MISSION_COUNT(m)
                        if m.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                    {
                        downloads.insert(f.sysid, (m.count, BTreeMap::new()));
                    }
                    MavMessage::MISSION_ITEM_INT(m)
                        if m.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                    {
                        if let Some((count, items)) = downloads.get_mut(&f.sysid)
                            && m.seq < *count
                        {
                            items.insert(m.seq, m.clone());
                            if items.len() == *count as usize {
                                st.set_items(f.sysid, items.values().cloned().collect());
                            }
                        }
                    }
                    _ => {}
                }
                st.handle_message(now_ms, 0, from, f.sysid, f.compid, &f.msg);
                let pose_msg = matches!(
                    f.msg,
                    MavMessage::LOCAL_POSITION_NED(_) | MavMessage::ATTITUDE_QUATERNION(_)
                );
                let sample_us = match clock {
                    Clock::Log => Some(t_us),
                    Clock::Vehicle => boot_us(&f.msg).map(|b| {
                        let b0 = *boot0_us.get_or_insert(b);
                        b.saturating_sub(b0)
                    }),
                };
                if pose_msg
                    && let Some(v) = st.vehicles.get(&f.sysid)
                    && let Some(su) = sample_us
                {
                    // Due when far enough on; a clock going backwards (a reboot) is skipped.
                    let due = last_us
                        .get(&f.sysid)
                        .is_none_or(|&l| su >= l + MIN_SAMPLE_INTERVAL_US);
                    if let (Some(p), Some(q), true) = (v.pos_ned_m, v.q, due) {
                        if samples >= MAX_SAMPLES {
                            truncated = true;
                            break;
                        }
                        samples += 1;
                        last_us.insert(f.sysid, su);
                        let t_s = su as f64 * 1e-6;
                        let tr = tracks.entry(f.sysid).or_insert_with(|| Track {
                            id: f.sysid as u32,
                            ..Track::default()
                        });
                        tr.t.push(t_s as f32);
                        tr.p.extend([p.x as f32, p.y as f32, p.z as f32]);
                        tr.q.extend(q.map(|c| c as f32));
                        tr.gate.push(
                            v.current_gate()
                                .map_or(-1, |g| g.min(i16::MAX as usize) as i16),
                        );
                        tr.policy.push((v.flier == Flier::Policy) as u8);
                    }
                }
            }
            Err(e) => {
                // A bad frame: count the record once, then look for the next one byte by byte.
                if !resyncing {
                    bad_records += 1;
                    match e {
                        FrameError::Crc(_) => st.counts.wire.crc_errors += 1,
                        FrameError::Unknown(_) => st.counts.wire.unknown += 1,
                        FrameError::Truncated => st.counts.wire.truncated += 1,
                        _ => st.counts.wire.malformed += 1,
                    }
                }
                resyncing = true;
                i += 1;
            }
        }
    }
    if !truncated && i < bytes.len() && !resyncing {
        // Fewer than a timestamp's bytes left: a record cut by the end of the file.
        bad_records += 1;
        st.counts.wire.truncated += 1;
    }
    st.counts.wire.datagrams = st.counts.wire.frames + bad_records;
    if tracks.is_empty() {
        return Err(ReplayError::File {
            file: file.to_string(),
            problem: format!(
                "no vehicle position in it ({} frames read, {} bad records): expected a MAVLink \
                 telemetry log (.tlog) with LOCAL_POSITION_NED and ATTITUDE_QUATERNION",
                st.counts.wire.frames, bad_records
            ),
        });
    }
    let gates = match (st.mission(), plan_gates) {
        (Some(m), _) => gates_json(&m.gates),
        (None, Some(g)) => gates_json(g),
        (None, None) => Vec::new(),
    };
    let home = st
        .vehicles
        .values()
        .find_map(|v| v.home.map(|(_, l)| [l.x, l.y, l.z]));
    let duration_s = tracks
        .values()
        .filter_map(|t| t.t.last())
        .fold(0.0f32, |a, &b| a.max(b)) as f64;
    let name = Path::new(file)
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| file.to_string());
    Ok(Replay {
        mode: "replay",
        source: file.to_string(),
        runs: vec![Run {
            name,
            world: world.map(WorldJson::from),
            gates,
            home,
            duration_s,
            vehicles: tracks.into_values().collect(),
            outcome: None,
            truncated,
        }],
        counts: Some(st.counts),
        bad_records,
    })
}

/// `format` of an episodes file.
pub const EPISODES_FORMAT: &str = "uav-episodes";
pub const EPISODES_VERSION: i64 = 1;

/// Reads a training evaluation's episodes file (`train eval --episodes-out`), one run per
/// episode. Errors name the episode and the field.
pub fn read_episodes(path: &Path) -> Result<Replay, ReplayError> {
    let bytes = read_bounded(path)?;
    parse_episodes(&bytes, &path.display().to_string())
}

pub fn parse_episodes(bytes: &[u8], file: &str) -> Result<Replay, ReplayError> {
    let field = |field: String, problem: String| ReplayError::Field {
        file: file.to_string(),
        field,
        problem,
    };
    let root: Value = serde_json::from_slice(bytes).map_err(|e| ReplayError::File {
        file: file.to_string(),
        problem: format!("invalid JSON: {e}"),
    })?;
    if root.get("format").and_then(Value::as_str) != Some(EPISODES_FORMAT) {
        return Err(field(
            "format".into(),
            format!("expected \"{EPISODES_FORMAT}\""),
        ));
    }
    if root.get("version").and_then(Value::as_i64) != Some(EPISODES_VERSION) {
        return Err(field(
            "version".into(),
            format!("expected {EPISODES_VERSION}"),
        ));
    }
    let eps = root
        .get("episodes")
        .and_then(Value::as_array)
        .ok_or_else(|| field("episodes".into(), "expected an array".into()))?;
    if eps.is_empty() || eps.len() > MAX_EPISODES {
        return Err(field(
            "episodes".into(),
            format!("{} episodes, expected 1 to {MAX_EPISODES}", eps.len()),
        ));
    }
    let mut runs = Vec::with_capacity(eps.len());
    let mut samples = 0usize;
    for (k, ep) in eps.iter().enumerate() {
        let at = |f: &str| format!("episodes[{k}].{f}");
        let world = match ep.get("world") {
            None | Some(Value::Null) => None,
            Some(w) => Some(
                WorldFile::parse(
                    w.to_string().as_bytes(),
                    &format!("{file}: episodes[{k}].world"),
                )
                .map_err(|e| ReplayError::File {
                    file: file.to_string(),
                    problem: e.to_string(),
                })?,
            ),
        };
        let gates: Vec<Gate> = match ep.get("gates") {
            None => Vec::new(),
            Some(g) => serde_json::from_value(g.clone())
                .map_err(|e| field(at("gates"), format!("expected gates: {e}")))?,
        };
        if let Some(j) = gates.iter().position(|g| !g.is_valid()) {
            return Err(field(at(&format!("gates[{j}]")), "not a valid gate".into()));
        }
        let track = ep
            .get("track")
            .ok_or_else(|| field(at("track"), "missing".into()))?;
        let nums = |name: &str, per: usize| -> Result<Vec<f32>, ReplayError> {
            let a = track
                .get(name)
                .and_then(Value::as_array)
                .ok_or_else(|| field(at(&format!("track.{name}")), "expected an array".into()))?;
            a.iter()
                .map(|v| {
                    v.as_f64()
                        .filter(|x| x.is_finite() && x.abs() < 1e6)
                        .map(|x| x as f32)
                })
                .collect::<Option<Vec<f32>>>()
                .filter(|v| v.len() % per == 0)
                .ok_or_else(|| {
                    field(
                        at(&format!("track.{name}")),
                        format!("expected finite numbers, {per} per sample"),
                    )
                })
        };
        let (t, p, q) = (nums("t", 1)?, nums("p", 3)?, nums("q", 4)?);
        let gate: Vec<i16> = nums("gate", 1)?.iter().map(|&g| g as i16).collect();
        let n = t.len();
        if p.len() != 3 * n || q.len() != 4 * n || gate.len() != n {
            return Err(field(
                at("track"),
                format!(
                    "{n} times but {} positions, {} attitudes, {} gates",
                    p.len() / 3,
                    q.len() / 4,
                    gate.len()
                ),
            ));
        }
        if t.windows(2).any(|w| w[1] < w[0]) {
            return Err(field(at("track.t"), "times go backwards".into()));
        }
        samples += n;
        if samples > MAX_SAMPLES {
            return Err(field(
                at("track"),
                format!("more than {MAX_SAMPLES} samples in the file"),
            ));
        }
        let outcome = ep
            .get("outcome")
            .and_then(Value::as_str)
            .map(str::to_string);
        let seed = ep.get("mission_seed").and_then(Value::as_u64);
        runs.push(Run {
            name: match seed {
                Some(s) => format!("episode {k} (mission {s})"),
                None => format!("episode {k}"),
            },
            world: world.as_ref().map(WorldJson::from),
            gates: gates_json(&gates),
            home: Some([0.0, 0.0, 0.0]),
            duration_s: t.last().copied().unwrap_or(0.0) as f64,
            vehicles: vec![Track {
                id: 1,
                policy: vec![1; n],
                t,
                p,
                q,
                gate,
            }],
            outcome,
            truncated: false,
        });
    }
    Ok(Replay {
        mode: "replay",
        source: file.to_string(),
        runs,
        counts: None,
        bad_records: 0,
    })
}

#[cfg(test)]
#[path = "replay_tests.rs"]
mod tests;
