//! TensorBoard event files of the training record, so that `tensorboard --logdir` shows a
//! `train learn` run as it shows an SB3 or RLlib one.
//!
//! Owns: the file format (TFRecord framing with masked CRC32C, the `Event` and `Summary`
//! protobuf messages), the names of the scalars (Stable-Baselines3's logger keys) and how each
//! is read off a record [`Row`], and the layout of runs under a log directory. Does not own the
//! record itself ([`crate::rl::record`]) or when events are written (the `train` binary, after
//! every update).
//!
//! The format, from TensorFlow's and TensorBoard's definitions:
//! - A file is a sequence of records (tensorflow/core/lib/io/record_writer.cc,
//!   `RecordWriter::WriteRecord`): `u64 length`, `u32 masked CRC32C of those 8 bytes`,
//!   `length` bytes of data, `u32 masked CRC32C of the data`, all little-endian.
//! - The mask (tensorflow/core/lib/hash/crc32c.h, `Mask`): rotate right by 15 bits and add
//!   `0xa282ead8`, so that the CRC of data holding CRCs is not degenerate.
//! - Each record is one `Event` (tensorboard/compat/proto/event.proto): `wall_time` (double,
//!   field 1, s since the Unix epoch), `step` (int64, field 2) and one of `file_version`
//!   (string, field 3; the first event of a file, "brain.Event:2"), `summary` (Summary, field
//!   5) or `session_log` (SessionLog, field 7).
//! - A `Summary` (tensorboard/compat/proto/summary.proto) is `repeated Value value = 1`; a
//!   `Value` has `tag` (string, field 1) and, for a scalar, `simple_value` (float, field 2).
//!
//! The messages are prost types (the crate the ONNX export already uses) declared with the
//! field numbers above; the framing and the CRC are ours.

use crate::rl::record::Row;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Why an event file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum TensorBoardError {
    /// The run's folder or its event file could not be created.
    #[error("creating {path}: {source}")]
    Create {
        /// The folder or file.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// An event could not be appended.
    #[error("writing {path}: {source}")]
    Write {
        /// The event file.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
}

// ---------------------------------------------------------------------------------------------
// CRC32C and the record framing.

/// The Castagnoli polynomial 0x1EDC6F41 bit-reversed, as CRC32C is computed LSB first
/// (RFC 3720, appendix B.4, the iSCSI CRC that TensorFlow's `crc32c::Value` computes).
const CASTAGNOLI_REFLECTED: u32 = 0x82F6_3B78;

/// One table entry per byte value: the CRC of that byte alone, LSB-first.
const CRC32C_TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ CASTAGNOLI_REFLECTED
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// CRC32C (Castagnoli) of `data`: initial value and final XOR all ones, a byte per table step.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c = CRC32C_TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

/// The added constant of TensorFlow's CRC mask (tensorflow/core/lib/hash/crc32c.h,
/// `kMaskDelta`).
const MASK_DELTA: u32 = 0xa282_ead8;

/// The CRC as a record stores it: `((crc >> 15) | (crc << 17)) + 0xa282ead8`
/// (tensorflow/core/lib/hash/crc32c.h, `Mask`).
pub fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(MASK_DELTA)
}

/// Appends one record holding `data` to `out`: length, masked CRC of the length, the data,
/// masked CRC of the data (tensorflow/core/lib/io/record_writer.cc, `WriteRecord`).
pub fn frame_record(data: &[u8], out: &mut Vec<u8>) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
}

// ---------------------------------------------------------------------------------------------
// The messages (tensorboard/compat/proto/event.proto and summary.proto; only the fields we
// write, with their field numbers).

/// `tensorboard.Event`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Time of the event, s since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The x axis: environment steps (all agents), as SB3's `num_timesteps`.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// What happened.
    #[prost(oneof = "What", tags = "3, 5, 7")]
    pub what: Option<What>,
}

/// `Event.what`, the oneof.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum What {
    /// The first event of a file: "brain.Event:2".
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// Values of one step.
    #[prost(message, tag = "5")]
    Summary(Summary),
    /// A session's state (START on a restart, so that readers drop orphaned later steps).
    #[prost(message, tag = "7")]
    SessionLog(SessionLog),
}

/// `tensorboard.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// The values.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<Value>,
}

/// `tensorboard.Summary.Value` (scalars only).
#[derive(Clone, PartialEq, prost::Message)]
pub struct Value {
    /// The tag, e.g. `rollout/ep_rew_mean`.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The scalar (the `simple_value` member of the `value` oneof).
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

/// `tensorboard.SessionLog`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SessionLog {
    /// `SessionStatus`: 1 = START.
    #[prost(int32, tag = "1")]
    pub status: i32,
}

/// The file version every event file starts with (event.proto: "Current version is
/// brain.Event:2"); TensorBoard's loader reads version 2 files' restarts from SessionLog
/// START events.
pub const FILE_VERSION: &str = "brain.Event:2";

/// `SessionLog.SessionStatus.START` (event.proto).
const SESSION_START: i32 = 1;

/// The encoded first event of a file.
pub fn file_version_event(wall_time: f64) -> Vec<u8> {
    prost::Message::encode_to_vec(&Event {
        wall_time,
        step: 0,
        what: Some(What::FileVersion(FILE_VERSION.into())),
    })
}

/// The encoded SessionLog START at `step`: a run (fresh or resumed) starts here, so a reader
/// drops the run's earlier points at steps >= `step` (those a run killed after its last
/// checkpoint wrote; tensorboard's event_accumulator.py, `_CheckForRestartAndMaybePurge` and
/// `_Purge`, which keeps `x.step < event.step`).
pub fn session_start_event(wall_time: f64, step: u64) -> Vec<u8> {
    prost::Message::encode_to_vec(&Event {
        wall_time,
        step: step.min(i64::MAX as u64) as i64,
        what: Some(What::SessionLog(SessionLog {
            status: SESSION_START,
        })),
    })
}

/// The encoded event of one update's scalars.
pub fn scalars_event(wall_time: f64, step: u64, scalars: &[(&str, f32)]) -> Vec<u8> {
    prost::Message::encode_to_vec(&Event {
        wall_time,
        step: step.min(i64::MAX as u64) as i64,
        what: Some(What::Summary(Summary {
            value: scalars
                .iter()
                .map(|&(tag, v)| Value {
                    tag: tag.into(),
                    simple_value: Some(v),
                })
                .collect(),
        })),
    })
}

// ---------------------------------------------------------------------------------------------
// The scalars of an update.

/// What SB3 logs that the record row does not hold, read off the trainer after the update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateExtras {
    /// Environment steps when this `train learn` started (0, or the checkpoint's).
    pub env_steps_at_start: u64,
    /// Learning rate of the update (after the schedule).
    pub learning_rate: f64,
    /// PPO's clip range epsilon (eq. 12).
    pub clip_range: f64,
    /// Mean standard deviation of the policy's action distribution after the update.
    pub std: f64,
}

/// The scalars of one update, named as Stable-Baselines3's logger names them where SB3 has the
/// figure (stable_baselines3/common/on_policy_algorithm.py, `_dump_logs`; ppo/ppo.py, `train`;
/// common/base_class.py, `_update_learning_rate`), under the same prefixes where it has not.
///
/// The differences from SB3's own figures, so nobody reads more into a comparison:
/// - `rollout/*` episode figures are means over the episodes that ended during this update's
///   rollout (SB3: over the last 100 episodes); an update in which no episode ended has none
///   (SB3 skips them while its buffer is empty).
/// - `train/loss` is the mean over the update's minibatches (SB3: the last minibatch's).
/// - `train/entropy_loss` is minus the policy entropy, as SB3's `-mean(entropy)`.
/// - `time/fps` is SB3's: env steps since this run started over the wall time since then.
pub fn scalars(row: &Row, x: &UpdateExtras) -> Vec<(&'static str, f32)> {
    let mut s: Vec<(&'static str, f64)> = Vec::with_capacity(24);
    if row.episodes > 0 {
        s.extend([
            ("rollout/ep_rew_mean", row.mean_return),
            ("rollout/ep_len_mean", row.mean_length),
            ("rollout/success_rate", row.success_rate),
            // Ours, not SB3's: the rest of the record's episode figures.
            ("rollout/crash_rate", row.crash_rate),
            ("rollout/gates_per_episode", row.gates_per_episode),
            ("rollout/miss_rate", row.miss_rate),
        ]);
    }
    let fps = if row.wall_s > 0.0 {
        row.env_steps.saturating_sub(x.env_steps_at_start) as f64 / row.wall_s
    } else {
        f64::NAN
    };
    s.extend([
        ("rollout/episodes", row.episodes as f64),
        ("train/loss", row.loss),
        ("train/policy_gradient_loss", row.policy_loss),
        ("train/value_loss", row.value_loss),
        ("train/entropy_loss", -row.entropy),
        ("train/approx_kl", row.approx_kl),
        ("train/clip_fraction", row.clip_fraction),
        ("train/explained_variance", row.explained_variance),
        ("train/learning_rate", x.learning_rate),
        ("train/clip_range", x.clip_range),
        ("train/std", x.std),
        ("time/fps", fps),
        // Ours: this update's own throughput and where its time went (the CSV's columns).
        ("time/steps_per_s", row.steps_per_s),
        ("time/rollout_s", row.rollout_s),
        ("time/update_s", row.update_s),
    ]);
    s.into_iter()
        .filter(|(_, v)| !v.is_nan())
        .map(|(k, v)| (k, v as f32))
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Runs and files.

/// The run folder's name under the log directory, as SB3 names its runs
/// (stable_baselines3/common/utils.py, `configure_logger` and `get_latest_run_id`):
/// `<stem>_<N>` with N one above the highest existing, or, when training resumes, the highest
/// existing one (SB3's `reset_num_timesteps=False`), so that the stages of a curriculum draw
/// one curve. `existing` are the names of the log directory's entries.
pub fn run_name<I, S>(existing: I, stem: &str, resume: bool) -> String
where
    I: IntoIterator<Item = S>,
    S: AsRef<str>,
{
    let latest = existing
        .into_iter()
        .filter_map(|name| {
            let n = name.as_ref().strip_prefix(stem)?.strip_prefix('_')?;
            if n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            n.parse::<u64>().ok()
        })
        .max()
        .unwrap_or(0);
    let n = if resume {
        latest.max(1)
    } else {
        latest.saturating_add(1)
    };
    format!("{stem}_{n}")
}

/// The run folder for `stem` under `logdir` (see [`run_name`]); a missing log directory has no
/// runs yet.
pub fn run_dir(logdir: &Path, stem: &str, resume: bool) -> PathBuf {
    let names: Vec<String> = std::fs::read_dir(logdir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    logdir.join(run_name(names, stem, resume))
}

/// The event file's name: `events.out.tfevents.<unix time>.<host>`, as TensorFlow's
/// `EventsWriter` and tensorboardX name theirs (TensorBoard reads every file whose name holds
/// `tfevents`, in name order: zero-padded seconds keep that the order of time). Characters of
/// the host name that do not belong in a file name become `_`.
pub fn file_name(unix_s: u64, host: &str) -> String {
    let host: String = host
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let host = if host.is_empty() { "localhost" } else { &host };
    format!("events.out.tfevents.{unix_s:010}.{host}")
}

/// An event file being written: every event is framed and written at once, so that a running
/// `tensorboard` sees each update (SB3 flushes at every dump). After the first failed write
/// the file is closed and later events are dropped: the caller warns once and training goes on.
pub struct EventFile {
    path: PathBuf,
    file: Option<std::fs::File>,
    buf: Vec<u8>,
}

impl EventFile {
    /// Creates `run_dir` and a new event file in it (a name taken already, by a run started in
    /// the same second, gets a `.1`, `.2`, ... suffix), and writes the file version event.
    pub fn create(
        run_dir: &Path,
        unix_s: u64,
        host: &str,
        wall_time: f64,
    ) -> Result<Self, TensorBoardError> {
        std::fs::create_dir_all(run_dir).map_err(|source| TensorBoardError::Create {
            path: run_dir.display().to_string(),
            source,
        })?;
        let base = file_name(unix_s, host);
        let mut k = 0u32;
        let (path, file) = loop {
            let name = if k == 0 {
                base.clone()
            } else {
                format!("{base}.{k}")
            };
            let path = run_dir.join(name);
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(f) => break (path, f),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && k < 1000 => k += 1,
                Err(source) => {
                    return Err(TensorBoardError::Create {
                        path: path.display().to_string(),
                        source,
                    });
                }
            }
        };
        let mut f = EventFile {
            path,
            file: Some(file),
            buf: Vec::new(),
        };
        f.append(&file_version_event(wall_time))?;
        Ok(f)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether events are still written (no write has failed).
    pub fn is_open(&self) -> bool {
        self.file.is_some()
    }

    /// Frames one encoded event and writes it. The first failure closes the file and is
    /// returned; after it this does nothing and returns `Ok`.
    pub fn append(&mut self, event: &[u8]) -> Result<(), TensorBoardError> {
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        self.buf.clear();
        frame_record(event, &mut self.buf);
        let r = file.write_all(&self.buf).and_then(|()| file.flush());
        r.map_err(|source| {
            self.file = None;
            TensorBoardError::Write {
                path: self.path.display().to_string(),
                source,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn crc32c_has_the_standard_check_value() {
        // The CRC catalogue's check value of CRC-32/ISCSI (CRC32C) over "123456789".
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
        // RFC 3720 B.4: 32 bytes of zeros, and of 0xff.
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
    }

    #[test]
    fn the_mask_is_tensorflows() {
        // Values printed by tensorboard 2.21's own masked_crc32c
        // (tensorboard/compat/tensorflow_stub/pywrap_tensorflow.py).
        assert_eq!(masked_crc32c(b""), 0xa282_ead8);
        assert_eq!(masked_crc32c(b"123456789"), 0xc78a_b0e5);
        // Unmasking (rotate left 15 after subtracting the delta) gives the CRC back.
        let m = masked_crc32c(b"123456789");
        assert_eq!(m.wrapping_sub(MASK_DELTA).rotate_left(15), 0xE306_9283);
    }

    /// The bytes tensorboard 2.21's Python protobuf classes (tensorboard.compat.proto.event_pb2)
    /// serialise for `Event(wall_time=1700000000.5, file_version="brain.Event:2")`.
    const FILE_VERSION_EVENT: [u8; 24] = [
        0x09, 0x00, 0x00, 0x20, 0x40, 0xfc, 0x54, 0xd9, 0x41, 0x1a, 0x0d, 0x62, 0x72, 0x61, 0x69,
        0x6e, 0x2e, 0x45, 0x76, 0x65, 0x6e, 0x74, 0x3a, 0x32,
    ];

    #[test]
    fn events_encode_as_tensorboards_own_classes_do() {
        assert_eq!(file_version_event(1_700_000_000.5), FILE_VERSION_EVENT);
        // Event(wall_time=1700000001.25, step=300, summary=Summary(value=[
        //   Value(tag="rollout/ep_rew_mean", simple_value=-12.5),
        //   Value(tag="time/fps", simple_value=4096.0)])): the step's two-byte varint
        // (0xac 0x02), the nested lengths and the fixed32 floats.
        let want: [u8; 59] = [
            0x09, 0x00, 0x00, 0x50, 0x40, 0xfc, 0x54, 0xd9, 0x41, 0x10, 0xac, 0x02, 0x2a, 0x2d,
            0x0a, 0x1a, 0x0a, 0x13, 0x72, 0x6f, 0x6c, 0x6c, 0x6f, 0x75, 0x74, 0x2f, 0x65, 0x70,
            0x5f, 0x72, 0x65, 0x77, 0x5f, 0x6d, 0x65, 0x61, 0x6e, 0x15, 0x00, 0x00, 0x48, 0xc1,
            0x0a, 0x0f, 0x0a, 0x08, 0x74, 0x69, 0x6d, 0x65, 0x2f, 0x66, 0x70, 0x73, 0x15, 0x00,
            0x00, 0x80, 0x45,
        ];
        let got = scalars_event(
            1_700_000_001.25,
            300,
            &[("rollout/ep_rew_mean", -12.5), ("time/fps", 4096.0)],
        );
        assert_eq!(got, want);
        // Event(wall_time=2.0, step=2**40, session_log=SessionLog(status=START)): a six-byte
        // varint step.
        let want: [u8; 20] = [
            0x09, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x10, 0x80, 0x80, 0x80, 0x80,
            0x80, 0x20, 0x3a, 0x02, 0x08, 0x01,
        ];
        assert_eq!(session_start_event(2.0, 1 << 40), want);
    }

    #[test]
    fn a_zero_scalar_is_still_written() {
        // proto3 leaves out fields at their default; a scalar of 0 must still be present,
        // or the point would be missing (hence `optional` on simple_value).
        let b = scalars_event(1.0, 1, &[("train/clip_fraction", 0.0)]);
        let e = Event::decode(b.as_slice()).unwrap();
        let Some(What::Summary(s)) = e.what else {
            panic!("a summary event: {e:?}")
        };
        assert_eq!(s.value[0].simple_value, Some(0.0));
        assert!(b.ends_with(&[0x15, 0, 0, 0, 0]), "{b:02x?}");
    }

    #[test]
    fn a_record_is_framed_as_tensorboards_record_writer_frames_it() {
        // tensorboard.summary.writer.record_writer.RecordWriter.write(FILE_VERSION_EVENT).
        let mut want = vec![0x18, 0, 0, 0, 0, 0, 0, 0, 0xa3, 0x7f, 0x4b, 0x22];
        want.extend_from_slice(&FILE_VERSION_EVENT);
        want.extend_from_slice(&[0x2b, 0x35, 0x31, 0x10]);
        let mut got = Vec::new();
        frame_record(&FILE_VERSION_EVENT, &mut got);
        assert_eq!(got, want);
    }

    #[test]
    fn records_read_back_and_a_flipped_bit_is_caught() {
        let events = [
            file_version_event(10.0),
            session_start_event(10.5, 0),
            scalars_event(11.0, 2048, &[("rollout/ep_len_mean", 51.5)]),
        ];
        let mut file = Vec::new();
        for e in &events {
            frame_record(e, &mut file);
        }
        // A reader of our own, the way TensorBoard's reads: length, its CRC, data, its CRC.
        fn read(mut b: &[u8]) -> Result<Vec<Vec<u8>>, String> {
            let mut out = Vec::new();
            while !b.is_empty() {
                if b.len() < 12 {
                    return Err("truncated header".into());
                }
                let len = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
                if masked_crc32c(&b[..8]) != u32::from_le_bytes(b[8..12].try_into().unwrap()) {
                    return Err("header crc".into());
                }
                let rest = &b[12..];
                if rest.len() < len + 4 {
                    return Err("truncated data".into());
                }
                let data = &rest[..len];
                let crc = u32::from_le_bytes(rest[len..len + 4].try_into().unwrap());
                if masked_crc32c(data) != crc {
                    return Err("data crc".into());
                }
                out.push(data.to_vec());
                b = &rest[len + 4..];
            }
            Ok(out)
        }
        assert_eq!(read(&file).unwrap(), events.to_vec());
        let e = Event::decode(read(&file).unwrap()[2].as_slice()).unwrap();
        assert_eq!((e.wall_time, e.step), (11.0, 2048));
        for bit in 0..file.len() * 8 {
            let mut bad = file.clone();
            bad[bit / 8] ^= 1 << (bit % 8);
            assert!(read(&bad).is_err(), "bit {bit} flipped went unnoticed");
        }
    }

    fn row() -> Row {
        Row {
            update: 2,
            env_steps: 4096,
            wall_s: 2.0,
            episodes: 4,
            mean_return: -3.5,
            mean_length: 40.0,
            success_rate: 0.25,
            crash_rate: 0.5,
            gates_per_episode: 1.5,
            loss: 0.75,
            policy_loss: -0.01,
            value_loss: 1.5,
            entropy: 2.0,
            approx_kl: 0.002,
            clip_fraction: 0.1,
            explained_variance: 0.3,
            steps_per_s: 2500.0,
            rollout_s: 0.6,
            update_s: 0.2,
            miss_rate: 0.0,
        }
    }

    const EXTRAS: UpdateExtras = UpdateExtras {
        env_steps_at_start: 1024,
        learning_rate: 3e-4,
        clip_range: 0.2,
        std: 0.6,
    };

    #[test]
    fn the_scalars_carry_sb3s_names_and_the_rows_values() {
        let s = scalars(&row(), &EXTRAS);
        let get = |k: &str| s.iter().find(|(t, _)| *t == k).map(|(_, v)| *v);
        assert_eq!(get("rollout/ep_rew_mean"), Some(-3.5));
        assert_eq!(get("rollout/ep_len_mean"), Some(40.0));
        assert_eq!(get("rollout/success_rate"), Some(0.25));
        assert_eq!(get("rollout/miss_rate"), Some(0.0));
        assert_eq!(get("train/policy_gradient_loss"), Some(-0.01));
        assert_eq!(get("train/value_loss"), Some(1.5));
        assert_eq!(get("train/entropy_loss"), Some(-2.0));
        assert_eq!(get("train/learning_rate"), Some(3e-4));
        assert_eq!(get("train/std"), Some(0.6));
        // SB3's fps: (4096 - 1024) steps in 2 s.
        assert_eq!(get("time/fps"), Some(1536.0));
        assert_eq!(get("time/steps_per_s"), Some(2500.0));
        // Every tag once.
        let mut tags: Vec<_> = s.iter().map(|(t, _)| *t).collect();
        tags.sort();
        tags.dedup();
        assert_eq!(tags.len(), s.len());
    }

    #[test]
    fn an_update_without_episodes_has_no_episode_figures() {
        let r = Row {
            episodes: 0,
            mean_return: f64::NAN,
            mean_length: f64::NAN,
            success_rate: f64::NAN,
            crash_rate: f64::NAN,
            gates_per_episode: f64::NAN,
            miss_rate: f64::NAN,
            ..row()
        };
        let s = scalars(&r, &EXTRAS);
        assert!(
            s.iter()
                .all(|(t, _)| !t.starts_with("rollout/") || *t == "rollout/episodes")
        );
        assert!(s.iter().all(|(_, v)| !v.is_nan()));
        assert!(s.iter().any(|(t, _)| *t == "train/loss"));
    }

    #[test]
    fn runs_are_numbered_as_sb3_numbers_them() {
        let none: [&str; 0] = [];
        assert_eq!(run_name(none, "uav", false), "uav_1");
        assert_eq!(run_name(none, "uav", true), "uav_1");
        let have = [
            "uav_1", "uav_3", "uav_x", "uav_", "uav2_9", "other_7", "uav_04",
        ];
        assert_eq!(run_name(have, "uav", false), "uav_5");
        assert_eq!(run_name(have, "uav", true), "uav_4");
        assert_eq!(
            run_name(["uav_99999999999999999999999"], "uav", false),
            "uav_1"
        );
    }

    #[test]
    fn file_names_are_tensorflows_with_a_safe_host() {
        assert_eq!(
            file_name(1_766_000_000, "build-01.lan"),
            "events.out.tfevents.1766000000.build-01.lan"
        );
        assert_eq!(
            file_name(5, "a/b c"),
            "events.out.tfevents.0000000005.a_b_c"
        );
        assert_eq!(file_name(5, ""), "events.out.tfevents.0000000005.localhost");
    }

    #[test]
    fn the_file_starts_with_the_version_and_a_taken_name_is_not_overwritten() {
        let dir = std::env::temp_dir().join(format!("training-tb-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let run = dir.join("uav_1");
        let mut a = EventFile::create(&run, 7, "h", 7.0).unwrap();
        a.append(&scalars_event(8.0, 64, &[("train/loss", 1.0)]))
            .unwrap();
        let b = EventFile::create(&run, 7, "h", 7.5).unwrap();
        assert_ne!(a.path(), b.path());
        assert!(b.path().to_string_lossy().ends_with(".h.1"));
        let bytes = std::fs::read(a.path()).unwrap();
        let mut want = Vec::new();
        frame_record(&file_version_event(7.0), &mut want);
        assert!(bytes.starts_with(&want));
        assert!(bytes.len() > want.len());
        assert!(a.is_open());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_failed_write_is_reported_once_then_events_are_dropped() {
        // /dev/full fails every write with ENOSPC (Linux).
        let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
            return;
        };
        let mut f = EventFile {
            path: "/dev/full".into(),
            file: Some(full),
            buf: Vec::new(),
        };
        let e = f.append(&file_version_event(1.0)).unwrap_err();
        assert!(e.to_string().starts_with("writing /dev/full: "), "{e}");
        assert!(!f.is_open());
        assert!(f.append(&file_version_event(2.0)).is_ok());
    }

    #[test]
    fn an_unwritable_run_folder_is_an_error_that_names_it() {
        let e = EventFile::create(Path::new("/proc/no-such/tb/uav_1"), 1, "h", 1.0)
            .err()
            .expect("cannot create under /proc");
        assert!(e.to_string().contains("/proc/no-such/tb/uav_1"), "{e}");
    }
}
