//! The pre-flight check of the policy link (issue 17): before its first HIL_ACTUATOR_CONTROLS
//! the autopilot asks the vehicle what it is and refuses to command an airframe the policy was
//! not trained for, as a PX4 module that fails its pre-flight check keeps the vehicle from
//! arming.
//!
//! What the vehicle says (sans-IO: [`Handshake`] queues the requests, takes the answers, and
//! decides on a clock the link hands in):
//! - its airframe, as PX4 parameters (`policy_wire::airframe`: SYS_AUTOSTART, PX4 SIH's
//!   SIH_MASS, SIH_IXX/IYY/IZZ, SIH_T_MAX, SIH_Q_MAX, SIH_L_ROLL/PITCH, SIH_T_TAU, and the Gazebo
//!   ESC range SIM_GZ_EC_MIN1..4/MAX1..4), read by name with PARAM_REQUEST_READ, all at once,
//!   again every [`RETRY_MS`] for those not answered, until [`DEADLINE_MS`] after the vehicle
//!   was first heard (bounded: at most `DEADLINE_MS / RETRY_MS + 1` rounds of 18 requests).
//!   PX4 answers an unknown name with nothing (`mavlink_parameters.cpp`), so a parameter is
//!   missing when the deadline passes without it;
//! - its type, from its HEARTBEAT (`MAV_TYPE_QUADROTOR`: the contract's four rotors);
//! - the interval of the state stream it actually runs, from MESSAGE_INTERVAL of
//!   HIL_STATE_QUATERNION, asked with MAV_CMD_REQUEST_MESSAGE once it acknowledged our
//!   SET_MESSAGE_INTERVAL (PX4 answers it, `src/modules/mavlink/mavlink_receiver.cpp`,
//!   `get_message_interval`; our sitl rounds the period to whole physics steps). AUTOPILOT_VERSION
//!   is not read: it carries versions, capabilities and ids, nothing about the airframe.
//!
//! What is compared, with what tolerance ([`compare`]; the model's optional keys are compared
//! only where the model has them, so an old model is checked on its rotor limits and rate):
//! - mass, inertia, largest rotor thrust, motor time constant: within [`REL_TOLERANCE`] (10 %)
//!   of the model's. The handshake is about the airframe's identity, not its exact mass:
//!   policies are trained robust to +-20 % of mass, so 10 % passes a re-measured or lightly
//!   loaded airframe of the same type and refuses another type (the x500 is 76 times the
//!   Crazyflie's mass);
//! - rotor speed at command 0 and 1 of every motor: within [`ROTOR_RANGE_TOLERANCE`] (1 %) of
//!   the model's speed range. These are not physics but the action mapping (a command means
//!   a rotor speed): 1 % passes PX4's whole-rad/s integers (0.5 rad/s of 850 is 0.06 %) and
//!   refuses any other ESC calibration;
//! - the state interval: within [`RATE_TOLERANCE`] (10 %) of the rate the autopilot runs at
//!   (`--rate`, default the model's): a policy's dynamics are learnt per control step;
//! - the airframe id: equal, when the model has one;
//! - the vehicle type: a quadrotor.

use crate::contract::ModelMetadata;
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, MavCmd, MavMessage, MavParamType, MavType, PARAM_REQUEST_READ_DATA,
    PARAM_VALUE_DATA,
};
use policy_wire::airframe::{Airframe, PARAMS};
use policy_wire::ids::{HIL_STATE_QUATERNION_ID, VEHICLE_COMPID};
use std::collections::BTreeMap;

/// Unanswered parameters are asked again after this long, ms.
pub const RETRY_MS: u64 = 250;
/// The vehicle must have described itself this long after it was first heard, ms (a PX4
/// answers a read within milliseconds; three heartbeats' time covers a lossy radio).
pub const DEADLINE_MS: u64 = 3000;
/// Tolerance of mass, inertia, rotor thrust and motor time constant, relative.
pub const REL_TOLERANCE: f64 = 0.10;
/// Tolerance of the rotor speed limits, as a fraction of the model's speed range.
pub const ROTOR_RANGE_TOLERANCE: f64 = 0.01;
/// Tolerance of the state stream's rate, relative.
pub const RATE_TOLERANCE: f64 = 0.10;
/// MESSAGE_INTERVAL's message id (asked with MAV_CMD_REQUEST_MESSAGE).
const MESSAGE_INTERVAL_ID: u32 = 244;

/// What the vehicle said so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VehicleSays {
    /// Airframe parameters answered, by name (int32 ones decoded bytewise).
    pub params: BTreeMap<&'static str, f64>,
    /// Its HEARTBEAT's type.
    pub mav_type: Option<MavType>,
    /// HIL_STATE_QUATERNION's interval, us, as MESSAGE_INTERVAL reported it (<= 0: off).
    pub state_interval_us: Option<i32>,
}

/// Why a vehicle was refused: what is missing, what differs, and both sides.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// The vehicle's system id.
    pub sysid: u8,
    /// What the vehicle did not say (parameter names, "HEARTBEAT", "MESSAGE_INTERVAL ...").
    pub missing: Vec<String>,
    /// Each difference beyond its tolerance: "mass 0.027 kg (policy 2.0643 kg, -98.7 %)".
    pub mismatches: Vec<String>,
    /// The policy's side: "px4_quad (airframe 4001): 2.0643 kg, rotors 150-1000 rad/s, 50 Hz".
    pub policy: String,
    /// The vehicle's side, as far as it said.
    pub vehicle: String,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "policy trained for {}; vehicle {} is: {}",
            self.policy, self.sysid, self.vehicle
        )?;
        if !self.missing.is_empty() {
            write!(
                f,
                "; the vehicle does not describe its airframe: no {}",
                self.missing.join(", ")
            )?;
        }
        if !self.mismatches.is_empty() {
            write!(f, "; mismatch: {}", self.mismatches.join(", "))?;
        }
        write!(
            f,
            " (tolerance {} % on mass, inertia, thrust, motor time constant and rate, {} % of the \
             speed range on rotor limits)",
            REL_TOLERANCE * 100.0,
            ROTOR_RANGE_TOLERANCE * 100.0
        )
    }
}

/// A quantity with 4 significant digits ("0.027", "2.064", "1000").
fn num(x: f64) -> String {
    if !x.is_finite() {
        return x.to_string();
    }
    if x == x.round() && x.abs() < 1e7 {
        return format!("{}", x as i64);
    }
    let digits = (3 - x.abs().log10().floor() as i32).clamp(0, 12) as usize;
    let s = format!("{x:.digits$}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

fn policy_side(model: &ModelMetadata, rate_hz: f64) -> String {
    let a = &model.airframe;
    let mut s = model.preset.clone();
    if let Some(id) = a.airframe_id {
        s += &format!(" (airframe {id})");
    }
    s += ":";
    if let Some(m) = a.mass_kg {
        s += &format!(" {} kg,", num(m));
    }
    s += &format!(
        " rotors {}-{} rad/s,",
        num(model.rotor_speed_min_rad_s),
        num(model.rotor_speed_max_rad_s)
    );
    if let Some(t) = a.rotor_thrust_max_n {
        s += &format!(" {} N per rotor,", num(t));
    }
    s += &format!(" {} Hz", num(rate_hz));
    s
}

fn vehicle_side(v: &VehicleSays) -> String {
    let p = |n: &str| v.params.get(n).copied();
    let mut parts = Vec::new();
    if let Some(id) = p("SYS_AUTOSTART") {
        parts.push(format!("airframe {}", num(id)));
    }
    if let Some(m) = p("SIH_MASS") {
        parts.push(format!("{} kg", num(m)));
    }
    if let (Some(lo), Some(hi)) = (p("SIM_GZ_EC_MIN1"), p("SIM_GZ_EC_MAX1")) {
        parts.push(format!("rotors {}-{} rad/s", num(lo), num(hi)));
    }
    if let Some(t) = p("SIH_T_MAX") {
        parts.push(format!("{} N per rotor", num(t)));
    }
    if v.params.is_empty() {
        parts.push("undescribed".into());
    }
    if let Some(us) = v.state_interval_us.filter(|&us| us > 0) {
        parts.push(format!("{} Hz", num(1e6 / f64::from(us))));
    }
    if let Some(t) = v.mav_type
        && t != MavType::MAV_TYPE_QUADROTOR
    {
        parts.push(format!("{t:?}"));
    }
    parts.join(", ")
}

/// One relative comparison: `Some(text)` when `found` is beyond `tol` of `want` (or not a
/// number).
fn relative(what: &str, unit: &str, found: f64, want: f64, tol: f64) -> Option<String> {
    let rel = (found - want) / want;
    if found.is_finite() && rel.abs() <= tol {
        return None;
    }
    Some(format!(
        "{what} {} {unit} (policy {} {unit}, {:+.1} %)",
        num(found),
        num(want),
        rel * 100.0
    ))
}

/// Compares what the vehicle said with the model, for a run at `rate_hz`. `Ok` when the vehicle
/// described itself completely and every field the model has is within its tolerance.
pub fn compare(
    model: &ModelMetadata,
    rate_hz: f64,
    sysid: u8,
    v: &VehicleSays,
) -> Result<(), Refusal> {
    let mut missing: Vec<String> = Vec::new();
    let mut mismatches: Vec<String> = Vec::new();
    let airframe = Airframe::from_params(|n| v.params.get(n).copied());
    if let Err(names) = &airframe {
        missing.extend(names.iter().map(|n| n.to_string()));
    }
    match v.mav_type {
        None => missing.push("HEARTBEAT".into()),
        Some(MavType::MAV_TYPE_QUADROTOR) => {}
        Some(t) => mismatches.push(format!("type {t:?} (policy MAV_TYPE_QUADROTOR)")),
    }
    match v.state_interval_us {
        None => missing.push("MESSAGE_INTERVAL of HIL_STATE_QUATERNION".into()),
        Some(us) if us <= 0 => mismatches.push(format!(
            "state stream off (interval {us} us; policy {} Hz)",
            num(rate_hz)
        )),
        Some(us) => {
            let hz = 1e6 / f64::from(us);
            mismatches.extend(relative("rate", "Hz", hz, rate_hz, RATE_TOLERANCE));
        }
    }
    if let Ok(a) = &airframe {
        let m = &model.airframe;
        if let Some(id) = m.airframe_id
            && id != a.airframe_id
        {
            mismatches.push(format!("airframe {} (policy {id})", a.airframe_id));
        }
        let rel = |what, unit, found, want: Option<f64>| {
            want.and_then(|w| relative(what, unit, found, w, REL_TOLERANCE))
        };
        mismatches.extend(rel("mass", "kg", a.mass_kg, m.mass_kg));
        for (k, axis) in ["Jxx", "Jyy", "Jzz"].iter().enumerate() {
            mismatches.extend(rel(axis, "kg m^2", a.inertia_kg_m2[k], m.inertia_kg_m2[k]));
        }
        mismatches.extend(rel(
            "thrust per rotor",
            "N",
            a.rotor_thrust_max_n,
            m.rotor_thrust_max_n,
        ));
        mismatches.extend(rel(
            "motor time constant",
            "s",
            a.motor_time_constant_s,
            m.motor_time_constant_s,
        ));
        let range = model.rotor_speed_max_rad_s - model.rotor_speed_min_rad_s;
        let limit = ROTOR_RANGE_TOLERANCE * range;
        for (name, found, want) in [
            ("min", a.rotor_speed_min_rad_s, model.rotor_speed_min_rad_s),
            ("max", a.rotor_speed_max_rad_s, model.rotor_speed_max_rad_s),
        ] {
            let bad = |w: &f64| !(w.is_finite() && (*w - want).abs() <= limit);
            let off: Vec<String> = if found.iter().all(bad) && found.iter().all(|w| *w == found[0])
            {
                // The usual case: every motor the same, said once.
                vec![format!("{} rad/s", num(found[0]))]
            } else {
                found
                    .iter()
                    .enumerate()
                    .filter(|(_, w)| bad(w))
                    .map(|(i, w)| format!("motor {} {} rad/s", i + 1, num(*w)))
                    .collect()
            };
            if !off.is_empty() {
                mismatches.push(format!(
                    "rotor speed {name} {} (policy {} rad/s)",
                    off.join(", "),
                    num(want)
                ));
            }
        }
    }
    if missing.is_empty() && mismatches.is_empty() {
        return Ok(());
    }
    Err(Refusal {
        sysid,
        missing,
        mismatches,
        policy: policy_side(model, rate_hz),
        vehicle: vehicle_side(v),
    })
}

/// The value of a PARAM_VALUE: the field's bytes for an integer type (PX4 and our sitl send
/// int32 bytewise, `MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`), the field for a real.
fn param_value(p: &PARAM_VALUE_DATA) -> f64 {
    use MavParamType::*;
    match p.param_type {
        MAV_PARAM_TYPE_REAL32 | MAV_PARAM_TYPE_REAL64 => f64::from(p.param_value),
        MAV_PARAM_TYPE_UINT32 => f64::from(p.param_value.to_bits()),
        _ => f64::from(p.param_value.to_bits() as i32),
    }
}

/// Consecutive state steps measured by [`StreamCheck`].
pub const STREAM_SAMPLES: u32 = 10;

/// What the vehicle actually streams, after what it said: the shortest `time_usec` step
/// between consecutive HIL_STATE_QUATERNIONs of the first [`STREAM_SAMPLES`] steps (the
/// shortest, so that a dropped datagram does not count as a slow stream; simulation time, so
/// `--speed` and lockstep measure the same; the first step is not counted, as it may straddle
/// the vehicle's change of rate), compared once with the run's rate within
/// [`RATE_TOLERANCE`]. A warning, not a refusal: by then the policy may be flying, and
/// MESSAGE_INTERVAL was the pre-flight check.
#[derive(Debug, Clone, Default)]
pub struct StreamCheck {
    last_time_usec: Option<u64>,
    min_step_us: Option<u64>,
    samples: u32,
    /// Steps seen, the first one not counted.
    steps: u32,
    done: bool,
}

impl StreamCheck {
    /// Takes one state's `time_usec`; once the period is measured, `Some(text)` if it is not
    /// `rate_hz`'s (said once).
    pub fn observe(&mut self, time_usec: u64, rate_hz: f64) -> Option<String> {
        if self.done {
            return None;
        }
        let last = self.last_time_usec.replace(time_usec);
        let step = time_usec.checked_sub(last?).filter(|&d| d > 0)?;
        self.steps += 1;
        if self.steps == 1 {
            return None;
        }
        self.min_step_us = Some(self.min_step_us.map_or(step, |m| m.min(step)));
        self.samples += 1;
        if self.samples < STREAM_SAMPLES {
            return None;
        }
        self.done = true;
        let period_us = self.min_step_us? as f64;
        let hz = 1e6 / period_us;
        relative("stream", "Hz", hz, rate_hz, RATE_TOLERANCE).map(|_| {
            format!(
                "autopilot: the vehicle streams a state every {} ms ({} Hz), the policy runs at {} Hz",
                num(period_us / 1000.0),
                num(hz),
                num(rate_hz)
            )
        })
    }
}

/// The handshake's progress on one link.
#[derive(Debug, Clone, Default)]
pub struct Handshake {
    /// When the vehicle was first heard, ms (the deadline runs from it).
    started_ms: Option<u64>,
    next_request_ms: u64,
    says: VehicleSays,
    /// Requests sent (bounded, see the module docs).
    pub requests_sent: u64,
}

impl Handshake {
    /// What the vehicle said so far.
    pub fn says(&self) -> &VehicleSays {
        &self.says
    }

    /// Whether the vehicle has been heard (the handshake runs).
    pub fn started(&self) -> bool {
        self.started_ms.is_some()
    }

    /// The vehicle was heard at `now_ms` (the first call starts the deadline).
    pub fn start(&mut self, now_ms: u64) {
        if self.started_ms.is_none() {
            self.started_ms = Some(now_ms);
            self.next_request_ms = now_ms;
        }
    }

    /// Takes what the vehicle's message says; true when it was for the handshake.
    pub fn handle_message(&mut self, msg: &MavMessage) -> bool {
        match msg {
            MavMessage::HEARTBEAT(h) => {
                self.says.mav_type = Some(h.mavtype);
                false
            }
            MavMessage::PARAM_VALUE(p) => {
                let name = p.param_id.to_str().unwrap_or("");
                let Some((n, _)) = PARAMS.iter().find(|(n, _)| *n == name) else {
                    return false;
                };
                self.says.params.insert(n, param_value(p));
                true
            }
            MavMessage::MESSAGE_INTERVAL(m)
                if u32::from(m.message_id) == HIL_STATE_QUATERNION_ID =>
            {
                self.says.state_interval_us = Some(m.interval_us);
                true
            }
            _ => false,
        }
    }

    /// Whether everything has been said.
    pub fn complete(&self) -> bool {
        self.says.mav_type.is_some()
            && self.says.state_interval_us.is_some()
            && PARAMS.iter().all(|(n, _)| self.says.params.contains_key(n))
    }

    /// Whether the deadline has passed at `now_ms`.
    pub fn expired(&self, now_ms: u64) -> bool {
        self.started_ms
            .is_some_and(|t| now_ms.saturating_sub(t) >= DEADLINE_MS)
    }

    /// When [`Self::handle_timeout`] has work, ms (`None` before the start).
    pub fn poll_timeout(&self) -> Option<u64> {
        let t0 = self.started_ms?;
        Some(self.next_request_ms.min(t0 + DEADLINE_MS))
    }

    /// The requests due at `now_ms` for vehicle `sysid`, pushed onto `out`: a read of each
    /// parameter not answered yet, and once the interval was acknowledged (`interval_acked`)
    /// the MESSAGE_INTERVAL request.
    pub fn handle_timeout(
        &mut self,
        now_ms: u64,
        sysid: u8,
        interval_acked: bool,
        out: &mut impl Extend<MavMessage>,
    ) {
        if self.started_ms.is_none() || now_ms < self.next_request_ms || self.expired(now_ms) {
            return;
        }
        self.next_request_ms = now_ms + RETRY_MS;
        let before = self.requests_sent;
        for (name, _) in PARAMS {
            if self.says.params.contains_key(name) {
                continue;
            }
            self.requests_sent += 1;
            out.extend([MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: sysid,
                target_component: VEHICLE_COMPID,
                param_id: name.into(),
            })]);
        }
        if interval_acked && self.says.state_interval_us.is_none() {
            self.requests_sent += 1;
            out.extend([MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: MESSAGE_INTERVAL_ID as f32,
                param2: HIL_STATE_QUATERNION_ID as f32,
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                target_system: sysid,
                target_component: VEHICLE_COMPID,
                confirmation: 0,
            })]);
        }
        debug_assert!(self.requests_sent - before <= PARAMS.len() as u64 + 1);
    }

    /// Asks for the interval at once (the SET_MESSAGE_INTERVAL was just acknowledged).
    pub fn interval_acked(&mut self, now_ms: u64) {
        if self.started_ms.is_some() && self.says.state_interval_us.is_none() {
            self.next_request_ms = self.next_request_ms.min(now_ms);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::ModelAirframe;
    use mavlink::dialects::common::MESSAGE_INTERVAL_DATA;

    /// The px4_quad preset as sitl serves it (its airframe tests hold the same numbers).
    fn x500_params() -> BTreeMap<&'static str, f64> {
        let a = Airframe {
            airframe_id: 4001,
            mass_kg: 2.0643,
            inertia_kg_m2: [0.023891, 0.023891, 0.044],
            rotor_thrust_max_n: 8.54858,
            rotor_torque_max_nm: 0.1367773,
            arm_roll_m: 0.174,
            arm_pitch_m: 0.174,
            motor_time_constant_s: 0.0125,
            rotor_speed_min_rad_s: [150.0; 4],
            rotor_speed_max_rad_s: [1000.0; 4],
        };
        a.to_params().into_iter().collect()
    }

    fn crazyflie_params() -> BTreeMap<&'static str, f64> {
        let a = Airframe {
            airframe_id: 4901,
            mass_kg: 0.027,
            inertia_kg_m2: [3.85e-6, 3.85e-6, 5.9675e-6],
            rotor_thrust_max_n: 0.148829,
            rotor_torque_max_nm: 8.877e-4,
            arm_roll_m: 0.028,
            arm_pitch_m: 0.028,
            motor_time_constant_s: 0.15,
            rotor_speed_min_rad_s: [0.0; 4],
            rotor_speed_max_rad_s: [2273.0; 4],
        };
        a.to_params().into_iter().collect()
    }

    fn says(params: BTreeMap<&'static str, f64>, interval_us: i32) -> VehicleSays {
        VehicleSays {
            params,
            mav_type: Some(MavType::MAV_TYPE_QUADROTOR),
            state_interval_us: Some(interval_us),
        }
    }

    /// An old model: preset, rate and rotor limits only (the shipped uav.onnx).
    fn old_model() -> ModelMetadata {
        ModelMetadata::new("px4_quad", 50.0, 150.0, 1000.0)
    }

    fn new_model() -> ModelMetadata {
        let mut m = old_model();
        m.airframe = ModelAirframe {
            airframe_id: Some(4001),
            mass_kg: Some(2.0643),
            inertia_kg_m2: [Some(0.023891), Some(0.023891), Some(0.044)],
            rotor_thrust_max_n: Some(8.54858),
            motor_time_constant_s: Some(0.0125),
        };
        m
    }

    #[test]
    fn the_same_airframe_passes_with_an_old_and_a_new_model() {
        let v = says(x500_params(), 20_000);
        assert_eq!(compare(&old_model(), 50.0, 1, &v), Ok(()));
        assert_eq!(compare(&new_model(), 50.0, 1, &v), Ok(()));
    }

    #[test]
    fn an_old_model_refuses_a_crazyflie_by_its_rotor_limits_and_says_both_sides() {
        let v = says(crazyflie_params(), 20_000);
        let r = compare(&old_model(), 50.0, 1, &v).unwrap_err();
        let msg = r.to_string();
        assert!(
            msg.starts_with("policy trained for px4_quad: rotors 150-1000 rad/s, 50 Hz; vehicle 1 is: airframe 4901, 0.027 kg, rotors 0-2273 rad/s"),
            "{msg}"
        );
        assert!(
            msg.contains("mismatch: rotor speed min 0 rad/s (policy 150 rad/s), rotor speed max 2273 rad/s (policy 1000 rad/s)"),
            "{msg}"
        );
        assert!(r.missing.is_empty());
        // The model has no mass: mass is not compared.
        assert_eq!(r.mismatches.len(), 2, "{msg}");
        // A new model names every field.
        let r = compare(&new_model(), 50.0, 1, &v).unwrap_err();
        let msg = r.to_string();
        assert!(
            msg.starts_with("policy trained for px4_quad (airframe 4001): 2.064 kg"),
            "{msg}"
        );
        for what in [
            "airframe 4901 (policy 4001)",
            "mass 0.027 kg (policy 2.064 kg, -98.7 %)",
            "Jxx",
            "Jyy",
            "Jzz",
            "thrust per rotor",
            "motor time constant 0.15 s",
        ] {
            assert!(msg.contains(what), "{what}: {msg}");
        }
    }

    /// Each field alone, at and beyond its tolerance.
    #[test]
    fn each_field_has_its_tolerance() {
        let m = new_model();
        let cases: [(&str, f64, f64); 6] = [
            // (parameter, factor within, factor beyond)
            ("SIH_MASS", 1.09, 1.12),
            ("SIH_IXX", 0.91, 0.85),
            ("SIH_IYY", 1.09, 1.2),
            ("SIH_IZZ", 0.95, 0.5),
            ("SIH_T_MAX", 1.05, 1.15),
            ("SIH_T_TAU", 0.92, 1.5),
        ];
        for (name, ok, bad) in cases {
            let mut p = x500_params();
            *p.get_mut(name).unwrap() *= ok;
            assert_eq!(
                compare(&m, 50.0, 1, &says(p.clone(), 20_000)),
                Ok(()),
                "{name}"
            );
            let mut p = x500_params();
            *p.get_mut(name).unwrap() *= bad;
            let r = compare(&m, 50.0, 1, &says(p, 20_000)).unwrap_err();
            assert_eq!(r.mismatches.len(), 1, "{name}: {r}");
            // A mismatch the old model cannot see (it has no such key) passes.
            let mut p = x500_params();
            *p.get_mut(name).unwrap() *= bad;
            assert_eq!(compare(&old_model(), 50.0, 1, &says(p, 20_000)), Ok(()));
        }
        // Rotor limits: 1 % of 850 rad/s is 8.5 rad/s, per motor.
        let mut p = x500_params();
        p.insert("SIM_GZ_EC_MAX3", 1008.0);
        p.insert("SIM_GZ_EC_MIN2", 142.0);
        assert_eq!(
            compare(&old_model(), 50.0, 1, &says(p.clone(), 20_000)),
            Ok(())
        );
        p.insert("SIM_GZ_EC_MAX3", 1009.0);
        let r = compare(&old_model(), 50.0, 1, &says(p, 20_000)).unwrap_err();
        assert_eq!(
            r.mismatches,
            ["rotor speed max motor 3 1009 rad/s (policy 1000 rad/s)"]
        );
        // The airframe id is compared exactly.
        let mut p = x500_params();
        p.insert("SYS_AUTOSTART", 4002.0);
        assert!(compare(&m, 50.0, 1, &says(p.clone(), 20_000)).is_err());
        assert_eq!(compare(&old_model(), 50.0, 1, &says(p, 20_000)), Ok(()));
        // Rate: 10 % of the run's rate.
        assert_eq!(compare(&m, 50.0, 1, &says(x500_params(), 21_000)), Ok(()));
        let r = compare(&m, 50.0, 1, &says(x500_params(), 10_000)).unwrap_err();
        assert_eq!(r.mismatches, ["rate 100 Hz (policy 50 Hz, +100.0 %)"]);
        let r = compare(&m, 50.0, 1, &says(x500_params(), -1)).unwrap_err();
        assert!(r.mismatches[0].contains("state stream off"), "{r}");
        // --rate 100: the run's rate is what the stream must give.
        assert_eq!(compare(&m, 100.0, 1, &says(x500_params(), 10_000)), Ok(()));
        // Not a quadrotor.
        let mut v = says(x500_params(), 20_000);
        v.mav_type = Some(MavType::MAV_TYPE_HEXAROTOR);
        let r = compare(&m, 50.0, 1, &v).unwrap_err();
        assert!(r.to_string().contains("MAV_TYPE_HEXAROTOR"), "{r}");
        // Non-numbers never pass.
        let mut p = x500_params();
        p.insert("SIH_MASS", f64::NAN);
        assert!(compare(&m, 50.0, 1, &says(p, 20_000)).is_err());
    }

    #[test]
    fn a_vehicle_that_does_not_describe_itself_is_refused_with_what_is_missing() {
        let v = VehicleSays::default();
        let r = compare(&old_model(), 50.0, 3, &v).unwrap_err();
        let msg = r.to_string();
        assert!(msg.contains("vehicle 3 is: undescribed"), "{msg}");
        for (n, _) in PARAMS {
            assert!(msg.contains(n), "{n}: {msg}");
        }
        assert!(
            msg.contains("HEARTBEAT") && msg.contains("MESSAGE_INTERVAL"),
            "{msg}"
        );
        // A PX4 without SIH: airframe id and ESC range only.
        let mut p = x500_params();
        p.retain(|n, _| !n.starts_with("SIH_"));
        let r = compare(&old_model(), 50.0, 1, &says(p, 20_000)).unwrap_err();
        assert_eq!(r.missing.len(), 9, "{r}");
        assert!(r.missing.iter().all(|n| n.starts_with("SIH_")));
    }

    fn param(name: &str, value: f32, int: bool) -> MavMessage {
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: if int {
                f32::from_bits(value as i32 as u32)
            } else {
                value
            },
            param_count: 200,
            param_index: 0,
            param_id: name.into(),
            param_type: if int {
                MavParamType::MAV_PARAM_TYPE_INT32
            } else {
                MavParamType::MAV_PARAM_TYPE_REAL32
            },
        })
    }

    #[test]
    fn requests_are_retried_for_what_is_missing_until_the_deadline() {
        let mut h = Handshake::default();
        let mut out: Vec<MavMessage> = Vec::new();
        h.handle_timeout(0, 1, false, &mut out);
        assert!(out.is_empty(), "nothing before the vehicle is heard");
        h.start(100);
        h.handle_timeout(100, 1, false, &mut out);
        assert_eq!(out.len(), PARAMS.len());
        assert!(matches!(&out[0], MavMessage::PARAM_REQUEST_READ(r)
            if r.param_id.to_str() == Ok("SYS_AUTOSTART") && r.param_index == -1 && r.target_system == 1));
        // The answers: ints bytewise.
        for (n, v) in x500_params() {
            if n != "SIH_MASS" {
                assert!(h.handle_message(&param(n, v as f32, is_int(n))));
            }
        }
        assert!(!h.handle_message(&param("MPC_XY_P", 1.0, false)));
        assert_eq!(h.says().params["SYS_AUTOSTART"], 4001.0);
        assert_eq!(h.says().params["SIM_GZ_EC_MIN1"], 150.0);
        // Nothing again before the retry period; then only the missing one, and the interval
        // once acknowledged.
        out.clear();
        h.handle_timeout(100 + RETRY_MS - 1, 1, true, &mut out);
        assert!(out.is_empty());
        h.handle_timeout(100 + RETRY_MS, 1, true, &mut out);
        assert_eq!(out.len(), 2, "{out:?}");
        assert!(
            matches!(&out[1], MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && c.param1 == 244.0 && c.param2 == 115.0)
        );
        assert!(!h.complete());
        // Bounded: nothing after the deadline, however often asked.
        out.clear();
        for t in (100 + RETRY_MS..100 + DEADLINE_MS + 5000).step_by(7) {
            h.handle_timeout(t, 1, true, &mut out);
        }
        assert!(
            out.len() <= 2 * (DEADLINE_MS / RETRY_MS) as usize,
            "{}",
            out.len()
        );
        assert!(h.expired(100 + DEADLINE_MS));
        assert_eq!(h.poll_timeout(), Some(100 + DEADLINE_MS));
        // Complete once everything is in.
        h.handle_message(&param("SIH_MASS", 2.0643, false));
        h.handle_message(&MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us: 20_000,
            message_id: 115,
        }));
        h.handle_message(&MavMessage::HEARTBEAT(
            mavlink::dialects::common::HEARTBEAT_DATA {
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                ..Default::default()
            },
        ));
        assert!(h.complete());
        assert_eq!(compare(&old_model(), 50.0, 1, h.says()), Ok(()));
    }

    fn is_int(n: &str) -> bool {
        policy_wire::airframe::is_int(n).unwrap()
    }

    #[test]
    fn the_stream_is_measured_once_and_a_wrong_rate_is_said() {
        let mut c = StreamCheck::default();
        // 50 Hz as asked, one state dropped, a duplicate: nothing to say.
        let mut t = 0u64;
        let mut said = Vec::new();
        for k in 0..30 {
            t += if k == 4 { 40_000 } else { 20_000 };
            said.extend(c.observe(t, 50.0));
            said.extend(c.observe(t, 50.0));
        }
        assert!(said.is_empty(), "{said:?}");
        // 100 Hz where 50 was asked: said once.
        let mut c = StreamCheck::default();
        let said: Vec<String> = (1..40u64)
            .filter_map(|k| c.observe(k * 10_000, 50.0))
            .collect();
        assert_eq!(
            said,
            [
                "autopilot: the vehicle streams a state every 10 ms (100 Hz), the policy runs at 50 Hz"
            ]
        );
        // Time going backwards (a restarted vehicle) is no step.
        let mut c = StreamCheck::default();
        assert!(
            (0..40u64)
                .rev()
                .all(|k| c.observe(k * 10_000, 50.0).is_none())
        );
    }

    #[test]
    fn numbers_read_as_people_write_them() {
        assert_eq!(num(0.027), "0.027");
        assert_eq!(num(2.0643), "2.064");
        assert_eq!(num(1000.0), "1000");
        assert_eq!(num(3.85e-6), "0.00000385");
        assert_eq!(num(0.148829), "0.1488");
    }
}
