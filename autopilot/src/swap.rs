//! Hot swap of the policy: a file of the policies directory is loaded and checked OFF the
//! control thread, then handed to the driver, which puts it in at a tick boundary (between two
//! batches: the tick in progress finishes on the old policy, the next one runs on the new).
//!
//! The checks, in order, each a refusal with its [`Stage`] and a sentence saying why:
//! 1. the file: readable, at most [`MAX_POLICY_BYTES`], and (when the command gave one) of the
//!    CRC32 the ground station verified after its upload (`CalcFileCRC32`'s MAVLink CRC32);
//! 2. the contract: [`Policy::load`] (an ONNX model, graph shapes, metadata of the policy
//!    contract, `crate::contract`);
//! 3. the vehicle: the pre-flight handshake's comparison (`crate::handshake::compare`) of the
//!    new model with what the vehicle already said about its airframe and its state rate (no
//!    new request to the vehicle: its answers were read before the first command);
//! 4. a test inference on reference observations (the contract's reference state and the
//!    link's newest observation): every output finite and within `[-1, 1]`, as the contract's
//!    action check (`contract::action_to_motor_command`) would pass it without a fault.
//!
//! Progress is reported after each stage (percent), so that the command can be acknowledged
//! with MAV_RESULT_IN_PROGRESS as the command protocol describes for long-running commands
//! (mavlink-devguide `en/services/command.md`, "Long running commands").

use std::path::PathBuf;

use crate::contract::{
    ACT_DIM, GateView, OBS_DIM, ObservationInput, VehicleView, action_to_motor_command,
    write_observation,
};
use crate::handshake::VehicleSays;
use crate::runtime::{Policy, RuntimeError};

/// The largest policy file accepted (our policies are tens of kB; the bound keeps a hostile
/// upload from taking the loader's memory).
pub const MAX_POLICY_BYTES: u64 = 64 * 1024 * 1024;

/// A swap asked for by the ground station (`crate::component`).
#[derive(Debug, Clone, PartialEq)]
pub struct SwapRequest {
    /// The file, inside the policies directory.
    pub path: PathBuf,
    /// Its name as the ground station gave it (`AP_POL_NEXT`).
    pub name: String,
    /// The CRC32 the command said the file must have.
    pub expect_crc32: Option<u32>,
}

/// What the new model must fit.
#[derive(Debug, Clone)]
pub struct SwapCheck {
    /// The run's control rate, Hz.
    pub rate_hz: f64,
    /// The vehicle's system id.
    pub sysid: u8,
    /// What the vehicle said in its handshake.
    pub says: VehicleSays,
    /// `--allow-mismatch`: an airframe mismatch is a warning, as at start.
    pub allow_mismatch: bool,
    /// Observations the test inference runs on.
    pub reference: Vec<[f32; OBS_DIM]>,
}

/// The check that refused a model; its number is COMMAND_ACK's `result_param2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum Stage {
    /// Name, file, size or CRC32.
    File = 1,
    /// Not an ONNX model of the policy contract.
    Contract = 2,
    /// Not for this vehicle's airframe (or rate).
    Airframe = 3,
    /// The test inference failed or gave non-finite or out-of-range outputs.
    Inference = 4,
    /// The autopilot cannot swap now (another swap, no handshake yet, a fleet).
    Busy = 5,
}

/// Why a model was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SwapRefusal {
    pub stage: Stage,
    pub reason: String,
}

impl std::fmt::Display for SwapRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reason)
    }
}

/// A model that passed every check.
pub struct Loaded {
    pub policy: Policy,
    pub name: String,
    pub crc32: u32,
    /// The airframe mismatch flown anyway (`--allow-mismatch`).
    pub warning: Option<String>,
}

impl std::fmt::Debug for Loaded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Loaded")
            .field("name", &self.name)
            .field("crc32", &self.crc32)
            .finish_non_exhaustive()
    }
}

/// What the loader thread reports.
#[derive(Debug)]
pub enum SwapEvent {
    /// A stage passed: percent done.
    Progress(u8),
    /// Every check passed.
    Ready(Box<Loaded>),
    /// A check failed.
    Refused(SwapRefusal),
}

/// The contract's reference observation: at rest 2 m above the origin, level, facing north,
/// the current gate 5 m ahead and the next 10 m ahead at the same height, no last action.
pub fn reference_observation() -> [f32; OBS_DIM] {
    let input = ObservationInput {
        vehicle: VehicleView::at_rest([0.0, 0.0, -2.0]),
        current: GateView::point([5.0, 0.0, -2.0], 0.0),
        next: GateView::point([10.0, 0.0, -2.0], 0.0),
        last_action: [0.0; ACT_DIM],
    };
    let mut obs = [0.0f32; OBS_DIM];
    write_observation(&input, &mut obs);
    obs
}

/// Runs the checks of the module docs on `req`, reporting each stage's end to `progress`.
/// Synchronous: [`spawn`] runs it on a thread of its own.
pub fn check(
    req: &SwapRequest,
    chk: &SwapCheck,
    mut progress: impl FnMut(u8),
) -> Result<Loaded, SwapRefusal> {
    let refuse = |stage: Stage, reason: String| SwapRefusal { stage, reason };
    let name = &req.name;
    let meta = std::fs::metadata(&req.path)
        .map_err(|e| refuse(Stage::File, format!("{name}: cannot be read: {e}")))?;
    if !meta.is_file() {
        return Err(refuse(Stage::File, format!("{name}: is not a file")));
    }
    if meta.len() > MAX_POLICY_BYTES {
        return Err(refuse(
            Stage::File,
            format!(
                "{name}: {} bytes, more than the {MAX_POLICY_BYTES} a policy may have",
                meta.len()
            ),
        ));
    }
    let bytes = std::fs::read(&req.path)
        .map_err(|e| refuse(Stage::File, format!("{name}: cannot be read: {e}")))?;
    let crc32 = mavftp::crc32::update(0, &bytes);
    if let Some(want) = req.expect_crc32
        && want != crc32
    {
        return Err(refuse(
            Stage::File,
            format!("{name}: CRC32 {crc32:#010x}, not the {want:#010x} the command gave"),
        ));
    }
    progress(25);
    let mut policy = Policy::load(&req.path).map_err(|e: RuntimeError| {
        refuse(
            Stage::Contract,
            format!("{name}: {}", strip_path(&e.to_string(), &req.path)),
        )
    })?;
    progress(50);
    let warning =
        match crate::handshake::compare(policy.metadata(), chk.rate_hz, chk.sysid, &chk.says) {
            Ok(()) => None,
            Err(r) if chk.allow_mismatch => Some(r.to_string()),
            Err(r) => {
                return Err(refuse(
                    Stage::Airframe,
                    format!("{name}: not for this vehicle: {r}"),
                ));
            }
        };
    progress(75);
    for (k, obs) in chk.reference.iter().enumerate() {
        let what = if k == 0 {
            "the reference observation".to_string()
        } else {
            "the newest flight observation".to_string()
        };
        // A stacked model sees the observation in every frame, as at a start.
        let mut stack = crate::contract::ObsStack::new(policy.metadata().obs_stack);
        stack.push(obs);
        let raw = policy.run(stack.row()).map_err(|e| {
            refuse(
                Stage::Inference,
                format!("{name}: test inference on {what} failed: {e}"),
            )
        })?;
        let c = action_to_motor_command(&raw, &[0.0; ACT_DIM]).check;
        if c.is_fault() {
            return Err(refuse(
                Stage::Inference,
                format!(
                    "{name}: test inference on {what}: {} NaN/inf and {} out-of-range outputs of {ACT_DIM} ({raw:?})",
                    c.non_finite, c.out_of_range
                ),
            ));
        }
    }
    progress(95);
    Ok(Loaded {
        policy,
        name: name.clone(),
        crc32,
        warning,
    })
}

/// The error text without the file's full path (the ground station knows the name; the
/// 50-byte STATUSTEXT chunks are better spent on the reason).
fn strip_path(text: &str, path: &std::path::Path) -> String {
    let p = path.display().to_string();
    text.strip_prefix(&format!("{p}: "))
        .unwrap_or(text)
        .replace(&p, "the file")
}

/// Runs [`check`] on a thread of its own (at normal priority even when the control loop runs
/// under SCHED_FIFO, `crate::realtime::leave`), sending each event to `send`.
pub fn spawn(
    req: SwapRequest,
    chk: SwapCheck,
    send: impl Fn(SwapEvent) + Send + 'static,
) -> std::io::Result<()> {
    std::thread::Builder::new()
        .name("policy-loader".into())
        .spawn(move || {
            crate::realtime::leave();
            let r = check(&req, &chk, |p| send(SwapEvent::Progress(p)));
            send(match r {
                Ok(l) => SwapEvent::Ready(Box::new(l)),
                Err(e) => SwapEvent::Refused(e),
            });
        })
        .map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("autopilot-swap-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn chk() -> SwapCheck {
        SwapCheck {
            rate_hz: 100.0,
            sysid: 1,
            says: VehicleSays::default(),
            allow_mismatch: false,
            reference: vec![reference_observation()],
        }
    }

    #[test]
    fn the_reference_observation_is_finite() {
        assert!(reference_observation().iter().all(|x| x.is_finite()));
    }

    #[test]
    fn a_missing_a_corrupt_and_a_mismatched_crc_file_are_refused_at_the_file_stage_or_contract() {
        let d = scratch("file");
        let req = |name: &str, crc: Option<u32>| SwapRequest {
            path: d.join(name),
            name: name.into(),
            expect_crc32: crc,
        };
        let e = check(&req("none.onnx", None), &chk(), |_| {}).unwrap_err();
        assert_eq!(e.stage, Stage::File, "{e}");
        assert!(e.reason.contains("none.onnx"), "{e}");
        std::fs::write(d.join("junk.onnx"), b"not a model").unwrap();
        let e = check(&req("junk.onnx", Some(1)), &chk(), |_| {}).unwrap_err();
        assert_eq!(e.stage, Stage::File);
        assert!(e.reason.contains("CRC32"), "{e}");
        let mut seen = Vec::new();
        let crc = mavftp::crc32::update(0, b"not a model");
        let e = check(&req("junk.onnx", Some(crc)), &chk(), |p| seen.push(p)).unwrap_err();
        // Past the file stage (25 %), refused as no model of the contract (or no runtime).
        assert_eq!(seen, [25]);
        assert_eq!(e.stage, Stage::Contract, "{e}");
        assert!(!e.reason.contains(&d.display().to_string()), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
