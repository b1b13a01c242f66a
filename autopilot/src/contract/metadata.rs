//! The ONNX model's metadata (`metadata_props` key/value strings): which contract, which
//! vehicle, which rate, which rotor-speed limits. Written by the trainer's exporter, read and
//! checked by the runtime before the first tick.
//!
//! | key                      | value                                             |
//! |--------------------------|---------------------------------------------------|
//! | `contract_version`       | 1, or 2 for a stacked observation (below)         |
//! | `obs_layout`             | [`obs_layout()`]: slot names joined by commas     |
//! | `obs_dim`, `act_dim`     | [`OBS_DIM`], [`ACT_DIM`], decimal                 |
//! | `preset`                 | vehicle preset name (e.g. `crazyflie2`)           |
//! | `control_rate_hz`        | control rate the policy was trained at, Hz        |
//! | `rotor_speed_min_rad_s`  | rotor speed at motor command 0, rad/s             |
//! | `rotor_speed_max_rad_s`  | rotor speed at motor command 1, rad/s             |
//!
//! Version 2 adds one key, required there and absent in version 1 (a model of `obs_stack` 1 is
//! written as version 1, so a build that reads only version 1 still flies it):
//!
//! | key                      | value                                             |
//! |--------------------------|---------------------------------------------------|
//! | `obs_stack`              | frames in the input, 1 to [`MAX_OBS_STACK`]       |
//!
//! The graph's input is then `obs_stack` observations of `obs_dim` slots each, the oldest
//! first and the newest last (the order of Stable-Baselines3's `VecFrameStack`): see
//! [`super::stack`].
//!
//! Optional keys, the airframe the policy was trained on (issue 17's handshake; the
//! vehicle's side of each is in `policy_wire::airframe`). Models exported before them (the
//! shipped `policies/uav.onnx`) have none: the handshake compares what a model has.
//!
//! | key                      | value                                             |
//! |--------------------------|---------------------------------------------------|
//! | `airframe_id`            | PX4 airframe id (`SYS_AUTOSTART`), decimal        |
//! | `mass_kg`                | mass, kg (`SIH_MASS`)                             |
//! | `inertia_xx_kg_m2` (yy, zz) | principal inertia, kg m^2 (`SIH_IXX`...)       |
//! | `rotor_thrust_max_n`     | one rotor at full speed, N (`SIH_T_MAX`)          |
//! | `motor_time_constant_s`  | motor time constant, s (`SIH_T_TAU`)              |
//!
//! Unknown keys are kept in [`ModelMetadata::extra`] (a producer may add its own, e.g. a
//! training record's name), never rejected.

use super::action::ActionMap;
use super::{ACT_DIM, CONTRACT_VERSION, MAX_OBS_STACK, OBS_DIM, OBS_SLOTS, obs_layout};
use std::collections::BTreeMap;

/// Metadata key names.
pub mod keys {
    /// Contract version key.
    pub const CONTRACT_VERSION: &str = "contract_version";
    /// Observation layout key.
    pub const OBS_LAYOUT: &str = "obs_layout";
    /// Observation length key.
    pub const OBS_DIM: &str = "obs_dim";
    /// Action length key.
    pub const ACT_DIM: &str = "act_dim";
    /// Frames in the input (contract version 2).
    pub const OBS_STACK: &str = "obs_stack";
    /// Vehicle preset key.
    pub const PRESET: &str = "preset";
    /// Control rate key.
    pub const CONTROL_RATE_HZ: &str = "control_rate_hz";
    /// Rotor speed at command 0 key.
    pub const ROTOR_SPEED_MIN: &str = "rotor_speed_min_rad_s";
    /// Rotor speed at command 1 key.
    pub const ROTOR_SPEED_MAX: &str = "rotor_speed_max_rad_s";
    /// Airframe id key (optional).
    pub const AIRFRAME_ID: &str = "airframe_id";
    /// Mass key (optional).
    pub const MASS: &str = "mass_kg";
    /// Inertia keys (optional).
    pub const INERTIA: [&str; 3] = ["inertia_xx_kg_m2", "inertia_yy_kg_m2", "inertia_zz_kg_m2"];
    /// Largest rotor thrust key (optional).
    pub const ROTOR_THRUST_MAX: &str = "rotor_thrust_max_n";
    /// Motor time constant key (optional).
    pub const MOTOR_TIME_CONSTANT: &str = "motor_time_constant_s";
    /// The optional keys: the airframe the policy was trained on.
    pub const OPTIONAL: [&str; 7] = [
        AIRFRAME_ID,
        MASS,
        INERTIA[0],
        INERTIA[1],
        INERTIA[2],
        ROTOR_THRUST_MAX,
        MOTOR_TIME_CONSTANT,
    ];
    /// All keys the contract requires.
    pub const ALL: [&str; 8] = [
        CONTRACT_VERSION,
        OBS_LAYOUT,
        OBS_DIM,
        ACT_DIM,
        PRESET,
        CONTROL_RATE_HZ,
        ROTOR_SPEED_MIN,
        ROTOR_SPEED_MAX,
    ];
}

/// Why a model's metadata does not fit the contract. Every message says what was expected and
/// what was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContractError {
    /// A required key is absent.
    #[error(
        "model metadata: key `{key}` is missing (expected {expected}); was the model exported with the policy contract?"
    )]
    MissingKey {
        /// The key.
        key: &'static str,
        /// What its value should be.
        expected: String,
    },
    /// A value does not parse or is out of its domain.
    #[error("model metadata: `{key}`: expected {expected}, found `{found}`")]
    BadValue {
        /// The key.
        key: &'static str,
        /// What was expected.
        expected: String,
        /// What was found.
        found: String,
    },
    /// The model was made for another contract version.
    #[error(
        "model metadata: `contract_version`: expected 1 to {expected}, found {found} (the model was exported for another version of the policy contract)"
    )]
    VersionMismatch {
        /// The newest version this build reads (it reads every one from 1).
        expected: u32,
        /// The model's.
        found: u32,
    },
    /// The observation layout differs.
    #[error(
        "model metadata: `obs_layout`: expected {expected_len} slots `{expected_first_diff}` at slot {slot}, found {found_len} slots with `{found_first_diff}` there"
    )]
    LayoutMismatch {
        /// First differing slot index.
        slot: usize,
        /// This build's name there.
        expected_first_diff: String,
        /// The model's name there (`<none>` when shorter).
        found_first_diff: String,
        /// This build's slot count.
        expected_len: usize,
        /// The model's slot count.
        found_len: usize,
    },
}

/// The policy contract's part of a model's metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMetadata {
    /// The contract version the model was exported for.
    pub contract_version: u32,
    /// The observation layout string the model was trained with.
    pub obs_layout: String,
    /// Observations in the input, oldest first (1: the current one only, contract version 1).
    pub obs_stack: usize,
    /// The vehicle preset the model was trained on.
    pub preset: String,
    /// The control rate the model was trained at, Hz.
    pub control_rate_hz: f64,
    /// Rotor speed at motor command 0, rad/s.
    pub rotor_speed_min_rad_s: f64,
    /// Rotor speed at motor command 1, rad/s.
    pub rotor_speed_max_rad_s: f64,
    /// The airframe the policy was trained on, as far as the model says (optional keys).
    pub airframe: ModelAirframe,
    /// Other keys the producer wrote (kept, not checked).
    pub extra: BTreeMap<String, String>,
}

/// The optional airframe keys of a model; `None` where the model does not say.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ModelAirframe {
    /// PX4 airframe id (`SYS_AUTOSTART`).
    pub airframe_id: Option<i32>,
    /// Mass, kg.
    pub mass_kg: Option<f64>,
    /// Principal inertia about body x, y, z, kg m^2.
    pub inertia_kg_m2: [Option<f64>; 3],
    /// Thrust of one rotor at full speed, N.
    pub rotor_thrust_max_n: Option<f64>,
    /// Motor time constant, s.
    pub motor_time_constant_s: Option<f64>,
}

impl ModelAirframe {
    /// All of it, from the vehicle-side description of the preset trained on (the trainer's
    /// export).
    pub fn from_description(a: &policy_wire::airframe::Airframe) -> Self {
        ModelAirframe {
            airframe_id: Some(a.airframe_id),
            mass_kg: Some(a.mass_kg),
            inertia_kg_m2: a.inertia_kg_m2.map(Some),
            rotor_thrust_max_n: Some(a.rotor_thrust_max_n),
            motor_time_constant_s: Some(a.motor_time_constant_s),
        }
    }

    /// The (key, value) pairs of the keys present.
    fn props(&self) -> Vec<(String, String)> {
        let mut v = Vec::new();
        let mut put = |k: &str, x: Option<String>| {
            if let Some(x) = x {
                v.push((k.to_string(), x));
            }
        };
        put(keys::AIRFRAME_ID, self.airframe_id.map(|i| i.to_string()));
        put(keys::MASS, self.mass_kg.map(|x| x.to_string()));
        for (k, j) in keys::INERTIA.iter().zip(self.inertia_kg_m2) {
            put(k, j.map(|x| x.to_string()));
        }
        put(
            keys::ROTOR_THRUST_MAX,
            self.rotor_thrust_max_n.map(|x| x.to_string()),
        );
        put(
            keys::MOTOR_TIME_CONSTANT,
            self.motor_time_constant_s.map(|x| x.to_string()),
        );
        v
    }

    /// Takes the optional keys out of `map`, each checked: an id is an int32, a quantity a
    /// finite number above 0.
    fn take(map: &mut BTreeMap<String, String>) -> Result<Self, ContractError> {
        let id = match map.remove(keys::AIRFRAME_ID) {
            None => None,
            Some(s) => Some(
                s.trim()
                    .parse::<i32>()
                    .map_err(|_| ContractError::BadValue {
                        key: keys::AIRFRAME_ID,
                        expected: "a PX4 airframe id (SYS_AUTOSTART), a whole number".into(),
                        found: s.clone(),
                    })?,
            ),
        };
        let mut positive = |key: &'static str, what: &str| -> Result<Option<f64>, ContractError> {
            let Some(s) = map.remove(key) else {
                return Ok(None);
            };
            let x = parse_f64(key, &s)?;
            if !(x.is_finite() && x > 0.0) {
                return Err(ContractError::BadValue {
                    key,
                    expected: format!("a finite {what} above 0"),
                    found: s,
                });
            }
            Ok(Some(x))
        };
        Ok(ModelAirframe {
            airframe_id: id,
            mass_kg: positive(keys::MASS, "mass in kg")?,
            inertia_kg_m2: [
                positive(keys::INERTIA[0], "inertia in kg m^2")?,
                positive(keys::INERTIA[1], "inertia in kg m^2")?,
                positive(keys::INERTIA[2], "inertia in kg m^2")?,
            ],
            rotor_thrust_max_n: positive(keys::ROTOR_THRUST_MAX, "thrust in N")?,
            motor_time_constant_s: positive(keys::MOTOR_TIME_CONSTANT, "time constant in s")?,
        })
    }
}

impl ModelMetadata {
    /// Metadata for this build's contract.
    pub fn new(
        preset: &str,
        control_rate_hz: f64,
        rotor_speed_min_rad_s: f64,
        rotor_speed_max_rad_s: f64,
    ) -> Self {
        ModelMetadata {
            contract_version: 1,
            obs_layout: obs_layout(),
            obs_stack: 1,
            preset: preset.to_string(),
            control_rate_hz,
            rotor_speed_min_rad_s,
            rotor_speed_max_rad_s,
            airframe: ModelAirframe::default(),
            extra: BTreeMap::new(),
        }
    }

    /// The same metadata for an input of `k` stacked observations: version 2 when `k > 1`,
    /// version 1 (the single observation) when `k == 1`.
    pub fn with_obs_stack(mut self, k: usize) -> Self {
        self.obs_stack = k;
        self.contract_version = if k == 1 { 1 } else { 2 };
        self
    }

    /// Width of the graph's input row: `obs_stack` observations of [`OBS_DIM`] slots.
    pub fn input_dim(&self) -> usize {
        super::stack::input_dim(self.obs_stack)
    }

    /// The action mapping these limits define.
    pub fn action_map(&self) -> ActionMap {
        ActionMap {
            rotor_speed_min_rad_s: self.rotor_speed_min_rad_s,
            rotor_speed_max_rad_s: self.rotor_speed_max_rad_s,
        }
    }

    /// The key/value pairs to write into the ONNX model's `metadata_props` (contract keys
    /// first, then `extra`). f64 values are written in Rust's shortest round-trip form.
    pub fn to_props(&self) -> Vec<(String, String)> {
        let mut v = vec![
            (
                keys::CONTRACT_VERSION.to_string(),
                self.contract_version.to_string(),
            ),
            (keys::OBS_LAYOUT.to_string(), self.obs_layout.clone()),
            (
                keys::OBS_DIM.to_string(),
                self.obs_layout.split(',').count().to_string(),
            ),
            (keys::ACT_DIM.to_string(), ACT_DIM.to_string()),
            (keys::PRESET.to_string(), self.preset.clone()),
            (
                keys::CONTROL_RATE_HZ.to_string(),
                self.control_rate_hz.to_string(),
            ),
            (
                keys::ROTOR_SPEED_MIN.to_string(),
                self.rotor_speed_min_rad_s.to_string(),
            ),
            (
                keys::ROTOR_SPEED_MAX.to_string(),
                self.rotor_speed_max_rad_s.to_string(),
            ),
        ];
        if self.contract_version >= 2 {
            v.push((keys::OBS_STACK.to_string(), self.obs_stack.to_string()));
        }
        v.extend(self.airframe.props());
        for (k, val) in &self.extra {
            if !keys::ALL.contains(&k.as_str())
                && !keys::OPTIONAL.contains(&k.as_str())
                && k != keys::OBS_STACK
            {
                v.push((k.clone(), val.clone()));
            }
        }
        v
    }

    /// Reads and checks metadata from key/value pairs (an ONNX model's `metadata_props`).
    /// Refuses a missing key, an unparsable value, another contract version or layout, and
    /// values out of their domain, saying what was expected and what was found.
    pub fn from_props<K, V, I>(props: I) -> Result<Self, ContractError>
    where
        K: AsRef<str>,
        V: AsRef<str>,
        I: IntoIterator<Item = (K, V)>,
    {
        let mut map: BTreeMap<String, String> = props
            .into_iter()
            .map(|(k, v)| (k.as_ref().to_string(), v.as_ref().to_string()))
            .collect();
        let mut take = |key: &'static str, expected: String| {
            map.remove(key)
                .ok_or(ContractError::MissingKey { key, expected })
        };
        let version_s = take(keys::CONTRACT_VERSION, format!("1 to {CONTRACT_VERSION}"))?;
        let contract_version: u32 =
            version_s
                .trim()
                .parse()
                .map_err(|_| ContractError::BadValue {
                    key: keys::CONTRACT_VERSION,
                    expected: "an unsigned integer".into(),
                    found: version_s.clone(),
                })?;
        if !(1..=CONTRACT_VERSION).contains(&contract_version) {
            return Err(ContractError::VersionMismatch {
                expected: CONTRACT_VERSION,
                found: contract_version,
            });
        }
        let obs_stack = if contract_version >= 2 {
            let expected = format!("a number of observations, 1 to {MAX_OBS_STACK}");
            let s = take(keys::OBS_STACK, expected.clone())?;
            match s.trim().parse::<usize>() {
                Ok(k) if (1..=MAX_OBS_STACK).contains(&k) => k,
                _ => {
                    return Err(ContractError::BadValue {
                        key: keys::OBS_STACK,
                        expected,
                        found: s,
                    });
                }
            }
        } else {
            1
        };
        let layout = take(keys::OBS_LAYOUT, "the observation slot names".into())?;
        check_layout(&layout)?;
        let obs_dim_s = take(keys::OBS_DIM, format!("{OBS_DIM}"))?;
        if obs_dim_s.trim() != OBS_DIM.to_string() {
            return Err(ContractError::BadValue {
                key: keys::OBS_DIM,
                expected: format!("{OBS_DIM}"),
                found: obs_dim_s,
            });
        }
        let act_dim_s = take(keys::ACT_DIM, format!("{ACT_DIM}"))?;
        if act_dim_s.trim() != ACT_DIM.to_string() {
            return Err(ContractError::BadValue {
                key: keys::ACT_DIM,
                expected: format!("{ACT_DIM}"),
                found: act_dim_s,
            });
        }
        let preset = take(keys::PRESET, "a vehicle preset name".into())?;
        if preset.trim().is_empty() {
            return Err(ContractError::BadValue {
                key: keys::PRESET,
                expected: "a vehicle preset name".into(),
                found: preset,
            });
        }
        let rate_s = take(keys::CONTROL_RATE_HZ, "a rate in Hz".into())?;
        let control_rate_hz = parse_f64(keys::CONTROL_RATE_HZ, &rate_s)?;
        let wmin_s = take(keys::ROTOR_SPEED_MIN, "a rotor speed in rad/s".into())?;
        let rotor_speed_min_rad_s = parse_f64(keys::ROTOR_SPEED_MIN, &wmin_s)?;
        let wmax_s = take(keys::ROTOR_SPEED_MAX, "a rotor speed in rad/s".into())?;
        let rotor_speed_max_rad_s = parse_f64(keys::ROTOR_SPEED_MAX, &wmax_s)?;
        let airframe = ModelAirframe::take(&mut map)?;
        let md = ModelMetadata {
            contract_version,
            obs_layout: layout,
            obs_stack,
            preset,
            control_rate_hz,
            rotor_speed_min_rad_s,
            rotor_speed_max_rad_s,
            airframe,
            extra: map,
        };
        md.validate()?;
        Ok(md)
    }

    /// Checks the values' domains (rate in (0, 10 kHz], 0 <= w_min < w_max, finite, the stack
    /// in 1..=[`MAX_OBS_STACK`] and 1 in version 1) and that version and layout are this
    /// build's.
    pub fn validate(&self) -> Result<(), ContractError> {
        if !(1..=CONTRACT_VERSION).contains(&self.contract_version) {
            return Err(ContractError::VersionMismatch {
                expected: CONTRACT_VERSION,
                found: self.contract_version,
            });
        }
        let stack_ok = if self.contract_version == 1 {
            self.obs_stack == 1
        } else {
            (1..=MAX_OBS_STACK).contains(&self.obs_stack)
        };
        if !stack_ok {
            return Err(ContractError::BadValue {
                key: keys::OBS_STACK,
                expected: if self.contract_version == 1 {
                    "1 in contract version 1".into()
                } else {
                    format!("a number of observations, 1 to {MAX_OBS_STACK}")
                },
                found: self.obs_stack.to_string(),
            });
        }
        check_layout(&self.obs_layout)?;
        // 10 kHz: well above any flight controller's control loop (PX4's fastest rate
        // controller runs at the gyro rate, 8 kHz at most; PX4 docs "IMU/Gyro Filtering").
        if !(self.control_rate_hz.is_finite()
            && self.control_rate_hz > 0.0
            && self.control_rate_hz <= 10_000.0)
        {
            return Err(ContractError::BadValue {
                key: keys::CONTROL_RATE_HZ,
                expected: "a rate in (0, 10000] Hz".into(),
                found: self.control_rate_hz.to_string(),
            });
        }
        if !(self.rotor_speed_min_rad_s.is_finite() && self.rotor_speed_min_rad_s >= 0.0) {
            return Err(ContractError::BadValue {
                key: keys::ROTOR_SPEED_MIN,
                expected: "a finite rotor speed >= 0 rad/s".into(),
                found: self.rotor_speed_min_rad_s.to_string(),
            });
        }
        if !(self.rotor_speed_max_rad_s.is_finite()
            && self.rotor_speed_max_rad_s > self.rotor_speed_min_rad_s)
        {
            return Err(ContractError::BadValue {
                key: keys::ROTOR_SPEED_MAX,
                expected: format!(
                    "a finite rotor speed above rotor_speed_min_rad_s = {} rad/s",
                    self.rotor_speed_min_rad_s
                ),
                found: self.rotor_speed_max_rad_s.to_string(),
            });
        }
        Ok(())
    }
}

fn parse_f64(key: &'static str, s: &str) -> Result<f64, ContractError> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| ContractError::BadValue {
            key,
            expected: "a decimal number".into(),
            found: s.to_string(),
        })
}

fn check_layout(found: &str) -> Result<(), ContractError> {
    let f: Vec<&str> = found.split(',').map(str::trim).collect();
    if f.len() == OBS_SLOTS.len() && f.iter().zip(OBS_SLOTS.iter()).all(|(a, b)| a == b) {
        return Ok(());
    }
    let slot = f
        .iter()
        .zip(OBS_SLOTS.iter())
        .position(|(a, b)| a != b)
        .unwrap_or(f.len().min(OBS_SLOTS.len()));
    Err(ContractError::LayoutMismatch {
        slot,
        expected_first_diff: OBS_SLOTS.get(slot).unwrap_or(&"<none>").to_string(),
        found_first_diff: f.get(slot).unwrap_or(&"<none>").to_string(),
        expected_len: OBS_SLOTS.len(),
        found_len: f.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> ModelMetadata {
        ModelMetadata::new("crazyflie2", 100.0, 0.0, 2618.0)
    }

    #[test]
    fn round_trip_keeps_extra() {
        let mut md = good();
        md.extra.insert("producer".into(), "train 0.1".into());
        let back = ModelMetadata::from_props(md.to_props()).unwrap();
        assert_eq!(back, md);
        assert_eq!(back.action_map().rotor_speed_max_rad_s, 2618.0);
    }

    fn without(key: &str) -> Vec<(String, String)> {
        good()
            .to_props()
            .into_iter()
            .filter(|(k, _)| k != key)
            .collect()
    }

    fn with(key: &str, val: &str) -> Vec<(String, String)> {
        good()
            .to_props()
            .into_iter()
            .map(|(k, v)| {
                if k == key {
                    (k, val.to_string())
                } else {
                    (k, v)
                }
            })
            .collect()
    }

    #[test]
    fn every_missing_key_is_named() {
        for key in keys::ALL {
            let err = ModelMetadata::from_props(without(key)).unwrap_err();
            assert!(
                matches!(&err, ContractError::MissingKey { key: k, .. } if *k == key),
                "{key}: {err}"
            );
            assert!(err.to_string().contains(key));
        }
        let err = ModelMetadata::from_props(Vec::<(String, String)>::new()).unwrap_err();
        assert!(err.to_string().contains("contract_version"), "{err}");
    }

    #[test]
    fn other_version_says_expected_and_found() {
        let err = ModelMetadata::from_props(with(keys::CONTRACT_VERSION, "7")).unwrap_err();
        assert_eq!(
            err,
            ContractError::VersionMismatch {
                expected: CONTRACT_VERSION,
                found: 7
            }
        );
        let msg = err.to_string();
        assert!(
            msg.contains("expected 1 to 2") && msg.contains("found 7"),
            "{msg}"
        );
    }

    #[test]
    fn other_layout_names_the_first_differing_slot() {
        let mut slots: Vec<&str> = OBS_SLOTS.to_vec();
        slots[9] = "speed";
        let err = ModelMetadata::from_props(with(keys::OBS_LAYOUT, &slots.join(","))).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("slot 9") && msg.contains("vel_g_x") && msg.contains("speed"));
        let short = OBS_SLOTS[..20].join(",");
        let err = ModelMetadata::from_props(with(keys::OBS_LAYOUT, &short)).unwrap_err();
        assert!(matches!(
            err,
            ContractError::LayoutMismatch {
                slot: 20,
                found_len: 20,
                ..
            }
        ));
    }

    #[test]
    fn the_airframe_keys_are_optional_and_round_trip() {
        // Old models (the shipped uav.onnx) have none.
        let md = ModelMetadata::from_props(good().to_props()).unwrap();
        assert_eq!(md.airframe, ModelAirframe::default());
        let mut md = good();
        md.airframe = ModelAirframe {
            airframe_id: Some(4901),
            mass_kg: Some(0.027),
            inertia_kg_m2: [Some(3.85e-6), Some(3.85e-6), Some(5.9675e-6)],
            rotor_thrust_max_n: Some(0.148829),
            motor_time_constant_s: Some(0.15),
        };
        let props = md.to_props();
        for k in keys::OPTIONAL {
            assert!(props.iter().any(|(p, _)| p == k), "{k}");
        }
        let back = ModelMetadata::from_props(props).unwrap();
        assert_eq!(back, md);
        assert!(back.extra.is_empty(), "{:?}", back.extra);
        // One key alone is fine too.
        let mut one = good().to_props();
        one.push((keys::MASS.into(), "2.0643".into()));
        let md = ModelMetadata::from_props(one).unwrap();
        assert_eq!(md.airframe.mass_kg, Some(2.0643));
        assert_eq!(md.airframe.airframe_id, None);
    }

    #[test]
    fn bad_airframe_values_are_refused_by_key() {
        for (key, val) in [
            (keys::AIRFRAME_ID, "x500"),
            (keys::AIRFRAME_ID, "1e12"),
            (keys::MASS, "0"),
            (keys::MASS, "-2"),
            (keys::MASS, "inf"),
            (keys::INERTIA[2], "NaN"),
            (keys::ROTOR_THRUST_MAX, "heavy"),
            (keys::MOTOR_TIME_CONSTANT, "0"),
        ] {
            let mut p = good().to_props();
            p.push((key.into(), val.into()));
            let msg = ModelMetadata::from_props(p).unwrap_err().to_string();
            assert!(
                msg.contains(key) && msg.contains("expected"),
                "{key}={val}: {msg}"
            );
        }
    }

    #[test]
    fn bad_values_are_refused() {
        for (key, val) in [
            (keys::CONTROL_RATE_HZ, "fast"),
            (keys::CONTROL_RATE_HZ, "0"),
            (keys::CONTROL_RATE_HZ, "NaN"),
            (keys::ROTOR_SPEED_MIN, "-1"),
            (keys::ROTOR_SPEED_MAX, "0"),
            (keys::OBS_DIM, "12"),
            (keys::ACT_DIM, "6"),
            (keys::PRESET, " "),
            (keys::CONTRACT_VERSION, "one"),
        ] {
            let err = ModelMetadata::from_props(with(key, val)).unwrap_err();
            let msg = err.to_string();
            assert!(msg.contains(key), "{key}={val}: {msg}");
            assert!(msg.contains("expected"), "{msg}");
        }
    }

    #[test]
    fn a_stacked_model_is_version_2_and_a_single_observation_stays_version_1() {
        let one = good().with_obs_stack(1);
        assert_eq!(one.contract_version, 1);
        assert!(!one.to_props().iter().any(|(k, _)| k == keys::OBS_STACK));
        assert_eq!(one.input_dim(), OBS_DIM);
        let md = good().with_obs_stack(4);
        assert_eq!(md.contract_version, 2);
        assert_eq!(md.input_dim(), 4 * OBS_DIM);
        let back = ModelMetadata::from_props(md.to_props()).unwrap();
        assert_eq!(back, md);
        assert!(back.extra.is_empty(), "{:?}", back.extra);
    }

    #[test]
    fn a_bad_stack_is_refused_by_key() {
        let v2 = |stack: Option<&str>| {
            let mut p: Vec<(String, String)> = good()
                .with_obs_stack(2)
                .to_props()
                .into_iter()
                .filter(|(k, _)| k != keys::OBS_STACK)
                .collect();
            if let Some(s) = stack {
                p.push((keys::OBS_STACK.into(), s.into()));
            }
            ModelMetadata::from_props(p)
        };
        assert!(matches!(
            v2(None),
            Err(ContractError::MissingKey {
                key: keys::OBS_STACK,
                ..
            })
        ));
        for bad in ["0", "17", "-1", "two", "1e9"] {
            let msg = v2(Some(bad)).unwrap_err().to_string();
            assert!(
                msg.contains("obs_stack") && msg.contains("1 to 16"),
                "{bad}: {msg}"
            );
        }
        assert_eq!(v2(Some("16")).unwrap().obs_stack, 16);
        // Version 1 says nothing of a stack: the key there is an unknown key, kept, unused.
        let mut p = good().to_props();
        p.push((keys::OBS_STACK.into(), "4".into()));
        assert_eq!(ModelMetadata::from_props(p).unwrap().obs_stack, 1);
        // A version-1 value with a stack does not validate.
        let mut md = good();
        md.obs_stack = 3;
        assert!(md.validate().unwrap_err().to_string().contains("obs_stack"));
    }
}
