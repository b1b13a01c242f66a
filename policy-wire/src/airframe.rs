//! What a vehicle says it is: the airframe description both ends of the policy link share
//! (issue 17, "the handshake"). The vehicle serves it as parameters, the autopilot reads them
//! with PARAM_REQUEST_READ before its first command and compares them with the model's
//! metadata, the trainer writes the same description into the model.
//!
//! The parameters are PX4's own, so that the same autopilot reads a PX4 SIH the same way:
//! - `SYS_AUTOSTART`: the airframe id (PX4 `ROMFS/px4fmu_common/init.d*/airframes/<id>_*`).
//! - `SIH_MASS`, `SIH_IXX`, `SIH_IYY`, `SIH_IZZ`, `SIH_T_MAX`, `SIH_Q_MAX`, `SIH_L_ROLL`,
//!   `SIH_L_PITCH`, `SIH_T_TAU`: PX4's simulator-in-hardware model
//!   (`src/modules/simulation/simulator_sih/sih_params.c`): mass (kg), principal inertia
//!   (kg m^2), the largest thrust (N) and torque (N m) of one propeller at full speed, half
//!   the distance between the left and right (front and rear) motors (m), and the motor's
//!   first-order time constant (s).
//! - `SIM_GZ_EC_MIN1..4`, `SIM_GZ_EC_MAX1..4`: the rotor speed (rad/s) at output 0 and 1 of
//!   each ESC, as PX4's Gazebo bridge maps its outputs (`src/modules/simulation/gz_bridge/
//!   module.yaml`, output group `SIM_GZ_EC`; the x500 sets 150 and 1000 in
//!   `ROMFS/px4fmu_common/init.d-posix/airframes/4001_gz_x500`). PX4 generates them as int32
//!   (`Tools/module_config/generate_params.py`, standard params), so they travel bytewise and
//!   are whole rad/s.
//!
//! Not here: SIH's drag coefficients (`SIH_KDV`, `SIH_KDW`), which are one number each where
//! our presets have one per axis (and the x500's axial drag is 0): no value would be honest,
//! and the handshake is about the airframe's identity, which mass, inertia and rotors give.

/// Parameter names.
pub mod names {
    /// Airframe id.
    pub const SYS_AUTOSTART: &str = "SYS_AUTOSTART";
    /// Mass, kg.
    pub const SIH_MASS: &str = "SIH_MASS";
    /// Inertia about body x, kg m^2.
    pub const SIH_IXX: &str = "SIH_IXX";
    /// Inertia about body y, kg m^2.
    pub const SIH_IYY: &str = "SIH_IYY";
    /// Inertia about body z, kg m^2.
    pub const SIH_IZZ: &str = "SIH_IZZ";
    /// Largest thrust of one propeller, N.
    pub const SIH_T_MAX: &str = "SIH_T_MAX";
    /// Largest torque of one propeller, N m.
    pub const SIH_Q_MAX: &str = "SIH_Q_MAX";
    /// Roll arm, m.
    pub const SIH_L_ROLL: &str = "SIH_L_ROLL";
    /// Pitch arm, m.
    pub const SIH_L_PITCH: &str = "SIH_L_PITCH";
    /// Motor time constant, s.
    pub const SIH_T_TAU: &str = "SIH_T_TAU";
    /// Rotor speed at ESC output 0, motors 1..4, rad/s.
    pub const SIM_GZ_EC_MIN: [&str; 4] = [
        "SIM_GZ_EC_MIN1",
        "SIM_GZ_EC_MIN2",
        "SIM_GZ_EC_MIN3",
        "SIM_GZ_EC_MIN4",
    ];
    /// Rotor speed at ESC output 1, motors 1..4, rad/s.
    pub const SIM_GZ_EC_MAX: [&str; 4] = [
        "SIM_GZ_EC_MAX1",
        "SIM_GZ_EC_MAX2",
        "SIM_GZ_EC_MAX3",
        "SIM_GZ_EC_MAX4",
    ];
}

/// PX4's airframe id of the Gazebo x500 (`ROMFS/px4fmu_common/init.d-posix/airframes/
/// 4001_gz_x500`).
pub const AIRFRAME_GZ_X500: i32 = 4001;
/// PX4's airframe id of the Bitcraze Crazyflie 2.1 (`ROMFS/px4fmu_common/init.d/airframes/
/// 4901_crazyflie21`).
pub const AIRFRAME_CRAZYFLIE21: i32 = 4901;

/// Every parameter of the description, in the order it is asked for, with whether it is an
/// int32 on the wire (bytewise) or a real32.
pub const PARAMS: [(&str, bool); 18] = [
    (names::SYS_AUTOSTART, true),
    (names::SIH_MASS, false),
    (names::SIH_IXX, false),
    (names::SIH_IYY, false),
    (names::SIH_IZZ, false),
    (names::SIH_T_MAX, false),
    (names::SIH_Q_MAX, false),
    (names::SIH_L_ROLL, false),
    (names::SIH_L_PITCH, false),
    (names::SIH_T_TAU, false),
    (names::SIM_GZ_EC_MIN[0], true),
    (names::SIM_GZ_EC_MIN[1], true),
    (names::SIM_GZ_EC_MIN[2], true),
    (names::SIM_GZ_EC_MIN[3], true),
    (names::SIM_GZ_EC_MAX[0], true),
    (names::SIM_GZ_EC_MAX[1], true),
    (names::SIM_GZ_EC_MAX[2], true),
    (names::SIM_GZ_EC_MAX[3], true),
];

/// The airframe as the vehicle describes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Airframe {
    /// `SYS_AUTOSTART` (0: none).
    pub airframe_id: i32,
    /// `SIH_MASS`, kg.
    pub mass_kg: f64,
    /// `SIH_IXX`, `SIH_IYY`, `SIH_IZZ`, kg m^2.
    pub inertia_kg_m2: [f64; 3],
    /// `SIH_T_MAX`: one propeller at full speed, N.
    pub rotor_thrust_max_n: f64,
    /// `SIH_Q_MAX`: one propeller at full speed, N m.
    pub rotor_torque_max_nm: f64,
    /// `SIH_L_ROLL`, m.
    pub arm_roll_m: f64,
    /// `SIH_L_PITCH`, m.
    pub arm_pitch_m: f64,
    /// `SIH_T_TAU`, s.
    pub motor_time_constant_s: f64,
    /// `SIM_GZ_EC_MIN1..4`, rad/s.
    pub rotor_speed_min_rad_s: [f64; 4],
    /// `SIM_GZ_EC_MAX1..4`, rad/s.
    pub rotor_speed_max_rad_s: [f64; 4],
}

impl Airframe {
    /// The description as (name, value) pairs, in [`PARAMS`]' order; the int32 ones rounded
    /// to whole numbers as they are stored.
    pub fn to_params(&self) -> Vec<(&'static str, f64)> {
        let mut v = vec![
            (names::SYS_AUTOSTART, f64::from(self.airframe_id)),
            (names::SIH_MASS, self.mass_kg),
            (names::SIH_IXX, self.inertia_kg_m2[0]),
            (names::SIH_IYY, self.inertia_kg_m2[1]),
            (names::SIH_IZZ, self.inertia_kg_m2[2]),
            (names::SIH_T_MAX, self.rotor_thrust_max_n),
            (names::SIH_Q_MAX, self.rotor_torque_max_nm),
            (names::SIH_L_ROLL, self.arm_roll_m),
            (names::SIH_L_PITCH, self.arm_pitch_m),
            (names::SIH_T_TAU, self.motor_time_constant_s),
        ];
        for (i, n) in names::SIM_GZ_EC_MIN.iter().enumerate() {
            v.push((n, self.rotor_speed_min_rad_s[i].round()));
        }
        for (i, n) in names::SIM_GZ_EC_MAX.iter().enumerate() {
            v.push((n, self.rotor_speed_max_rad_s[i].round()));
        }
        v
    }

    /// The description from the parameters `get` knows (by name, as decoded from PARAM_VALUE);
    /// `Err` lists every parameter it does not know, in [`PARAMS`]' order. Values are taken as
    /// they come: the comparison judges them.
    pub fn from_params(get: impl Fn(&str) -> Option<f64>) -> Result<Airframe, Vec<&'static str>> {
        let missing: Vec<&'static str> = PARAMS
            .iter()
            .map(|(n, _)| *n)
            .filter(|n| get(n).is_none())
            .collect();
        if !missing.is_empty() {
            return Err(missing);
        }
        let g = |n: &str| get(n).unwrap_or(f64::NAN);
        let id = g(names::SYS_AUTOSTART);
        Ok(Airframe {
            // Saturating: an id outside int32 cannot come bytewise, but `get` is anyone's.
            airframe_id: id as i32,
            mass_kg: g(names::SIH_MASS),
            inertia_kg_m2: [g(names::SIH_IXX), g(names::SIH_IYY), g(names::SIH_IZZ)],
            rotor_thrust_max_n: g(names::SIH_T_MAX),
            rotor_torque_max_nm: g(names::SIH_Q_MAX),
            arm_roll_m: g(names::SIH_L_ROLL),
            arm_pitch_m: g(names::SIH_L_PITCH),
            motor_time_constant_s: g(names::SIH_T_TAU),
            rotor_speed_min_rad_s: names::SIM_GZ_EC_MIN.map(g),
            rotor_speed_max_rad_s: names::SIM_GZ_EC_MAX.map(g),
        })
    }
}

/// Whether `name` is an int32 parameter of the description (sent bytewise).
pub fn is_int(name: &str) -> Option<bool> {
    PARAMS.iter().find(|(n, _)| *n == name).map(|(_, i)| *i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn x500() -> Airframe {
        Airframe {
            airframe_id: AIRFRAME_GZ_X500,
            mass_kg: 2.0643,
            inertia_kg_m2: [0.023891, 0.023891, 0.044],
            rotor_thrust_max_n: 8.54858,
            rotor_torque_max_nm: 0.1367773,
            arm_roll_m: 0.174,
            arm_pitch_m: 0.174,
            motor_time_constant_s: 0.0125,
            rotor_speed_min_rad_s: [150.0; 4],
            rotor_speed_max_rad_s: [1000.0; 4],
        }
    }

    #[test]
    fn params_round_trip_and_fit_px4_names() {
        let a = x500();
        let p: BTreeMap<&str, f64> = a.to_params().into_iter().collect();
        assert_eq!(p.len(), PARAMS.len());
        for (n, _) in PARAMS {
            assert!(n.len() <= 16, "{n}");
            assert!(p.contains_key(n), "{n}");
        }
        assert_eq!(Airframe::from_params(|n| p.get(n).copied()), Ok(a));
    }

    #[test]
    fn every_missing_parameter_is_named() {
        let p: BTreeMap<&str, f64> = x500()
            .to_params()
            .into_iter()
            .filter(|(n, _)| !n.starts_with("SIH_"))
            .collect();
        let missing = Airframe::from_params(|n| p.get(n).copied()).unwrap_err();
        assert_eq!(missing.len(), 9);
        assert!(missing.iter().all(|n| n.starts_with("SIH_")), "{missing:?}");
        let none = Airframe::from_params(|_| None).unwrap_err();
        assert_eq!(none.len(), PARAMS.len());
    }

    #[test]
    fn rotor_limits_are_whole_rad_s_as_px4_stores_them() {
        let mut a = x500();
        a.rotor_speed_max_rad_s = [2272.63; 4];
        let p: BTreeMap<&str, f64> = a.to_params().into_iter().collect();
        assert_eq!(p["SIM_GZ_EC_MAX3"], 2273.0);
        assert_eq!(is_int("SIM_GZ_EC_MAX3"), Some(true));
        assert_eq!(is_int("SIH_MASS"), Some(false));
        assert_eq!(is_int("NOPE"), None);
    }
}
