//! The vehicle's parameters, served by the MAVLink parameter protocol.
//!
//! Two kinds of parameters. Most change behaviour (controller gains, failsafe timeouts and
//! actions, takeoff altitude, geofence, battery). The others are the ones QGroundControl's PX4
//! setup pages read without checking that they exist (airframe, sensor calibration ids, RC
//! maps and calibration, flight-mode slots, logging): without them QGC reports "Parameters are
//! missing from firmware" and marks its setup incomplete (QGC `ParameterManager::getParameter`,
//! `src/AutoPilotPlugins/PX4/*Component.cc` `setupComplete()`). They are stored and served with
//! a PX4 x500 SITL's values (PX4 `ROMFS/px4fmu_common/init.d-posix/rcS`, `rc.mc_defaults`,
//! `airframes/4001_gz_x500`), and nothing acts on them: the simulated vehicle has no RC, no
//! sensor to calibrate and no payload.
//!
//! Names, defaults and ranges are PX4's (PX4-Autopilot's `PARAM_DEFINE_*` and `module.yaml`
//! definitions; docs.px4.io "Parameter Reference"), with the values a PX4 x500 SITL sets where
//! it overrides them; the defaults that depend on the airframe (gains, hover thrust, battery)
//! come from the preset's tuning. Departures: NAV_DLL_ACT stays 0 (PX4 x500 SITL: 2, return),
//! so that a script which stops sending heartbeats does not send the vehicle home.
//! Integers travel bytewise, as PX4 sends them: the int32's four bytes in PARAM_VALUE's and
//! PARAM_SET's float field (MAVLink parameter protocol, "Parameter Encoding";
//! MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, advertised in AUTOPILOT_VERSION as PX4's
//! `Mavlink::send_autopilot_capabilities` in `src/modules/mavlink/mavlink_main.cpp` does).
//! QGroundControl, MAVSDK and MAVProxy decode a PX4 autopilot that way whatever it advertises.

use mavlink::dialects::common::{MavParamType, PARAM_VALUE_DATA};

/// Type of a parameter on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    Int32,
    Real32,
}

impl ParamKind {
    pub fn mav_type(self) -> MavParamType {
        match self {
            ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
            ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        }
    }
}

/// One parameter's definition.
#[derive(Debug, Clone, Copy)]
pub struct ParamDef {
    pub name: &'static str,
    pub kind: ParamKind,
    /// Values as f64, which holds every int32 exactly (a device id beyond 2^24 too) and every
    /// f32.
    pub default: f64,
    pub min: f64,
    pub max: f64,
    /// Served, never written by PARAM_SET: the airframe description (`policy_wire::airframe`),
    /// which says what the simulated vehicle is and cannot change it (see [`ParamError::ReadOnly`]).
    pub read_only: bool,
}

/// Why a PARAM_SET was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("parameter {0} does not exist")]
    Unknown(String),
    #[error("{name}: {value} is outside [{min}, {max}]")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{name}: {value} is not a whole number")]
    NotInteger { name: &'static str, value: f64 },
    #[error("{name}: value is not finite")]
    NotFinite { name: &'static str },
    /// The airframe description is read-only: PX4 SIH re-reads its SIH_* parameters and flies
    /// the new mass, but our physics is the preset's (`--preset`), so a written SIH_MASS would
    /// only make the vehicle say it is something it is not (the policy handshake trusts it).
    #[error(
        "{name} is read-only: it describes the airframe (--preset), which a parameter cannot change"
    )]
    ReadOnly { name: &'static str },
    /// PARAM_SET's `param_type` is not the parameter's (PX4 refuses it the same way,
    /// `mavlink_parameters.cpp`: "param types mismatch").
    #[error("{name}: param type mismatch (sent {sent:?}, the parameter is {kind:?})")]
    TypeMismatch {
        name: &'static str,
        sent: MavParamType,
        kind: ParamKind,
    },
}

/// An int32 parameter's value as the float field carries it: its bytes (bytewise encoding).
pub fn int_to_wire(v: i32) -> f32 {
    f32::from_bits(v as u32)
}

/// The int32 whose bytes a bytewise-encoded float field carries.
pub fn wire_to_int(field: f32) -> i32 {
    field.to_bits() as i32
}

const fn real(name: &'static str, default: f32, min: f32, max: f32) -> ParamDef {
    ParamDef {
        name,
        kind: ParamKind::Real32,
        default: default as f64,
        min: min as f64,
        max: max as f64,
        read_only: false,
    }
}

const fn int(name: &'static str, default: i32, min: i32, max: i32) -> ParamDef {
    ParamDef {
        name,
        kind: ParamKind::Int32,
        default: default as f64,
        min: min as f64,
        max: max as f64,
        read_only: false,
    }
}

/// A read-only real32 (the airframe description).
const fn real_ro(name: &'static str, default: f32, min: f32, max: f32) -> ParamDef {
    ParamDef {
        read_only: true,
        ..real(name, default, min, max)
    }
}

/// A read-only int32 (the airframe description).
const fn int_ro(name: &'static str, default: i32, min: i32, max: i32) -> ParamDef {
    ParamDef {
        read_only: true,
        ..int(name, default, min, max)
    }
}

/// Defines the parameter table and its typed handles from one list: [`Param`] has one variant
/// per row, named as the parameter and in the table's order, so `Param::X as usize` is the row
/// of `X` in [`DEFS`] and a misspelt name in code does not compile.
macro_rules! params {
    ($($kind:ident $name:ident = ($default:expr, $min:expr, $max:expr);)*) => {
        /// A parameter the code reads (a handle into [`DEFS`]); the wire looks parameters up by
        /// name with [`index_of`] and [`ParamStore::get`] instead, which can fail.
        #[allow(non_camel_case_types)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum Param {
            $($name,)*
        }

        impl Param {
            /// Every parameter, in the table's order.
            pub const ALL: &[Param] = &[$(Param::$name,)*];
        }

        /// The parameter table with PX4's defaults; [`ParamStore::new`] overrides the airframe
        /// ones. Sorted by name so that indices are stable and QGroundControl's list reads in
        /// order.
        pub const DEFS: &[ParamDef] = &[$($kind(stringify!($name), $default, $min, $max),)*];
    };
}

params! {
    // Battery (PX4 battery_status / battery params; SITL keeps BAT1 as the simulated pack).
    real BAT1_CAPACITY = (5000.0, 50.0, 100_000.0);
    int BAT1_N_CELLS = (4, 1, 14);
    // Battery source: 0 power module (QGC's Power page).
    int BAT1_SOURCE = (0, -1, 2);
    real BAT1_V_CHARGED = (4.05, 3.5, 4.35);
    real BAT1_V_EMPTY = (3.6, 2.5, 4.0);
    real BAT_CRIT_THR = (0.07, 0.05, 0.5);
    real BAT_EMERGEN_THR = (0.05, 0.03, 0.5);
    real BAT_LOW_THR = (0.15, 0.12, 0.5);
    // Sensor calibration ids: PX4 SITL's rcS sets the simulated sensors' device ids, so QGC's
    // Sensors page shows calibrated. Device ids are any int32.
    int CAL_ACC0_ID = (1_310_988, i32::MIN, i32::MAX);
    int CAL_GYRO0_ID = (1_310_988, i32::MIN, i32::MAX);
    int CAL_MAG0_ID = (197_388, i32::MIN, i32::MAX);
    int CAL_MAG0_ROT = (-1, -1, 100);
    int CAL_MAG1_ID = (197_644, i32::MIN, i32::MAX);
    int CAL_MAG1_ROT = (-1, -1, 100);
    int CAL_MAG2_ID = (0, i32::MIN, i32::MAX);
    int CAL_MAG2_ROT = (-1, -1, 100);
    int CAL_MAG_SIDES = (63, 0, 63);
    // Commander: arming, disarming, link loss.
    real COM_DISARM_LAND = (2.0, -1.0, 20.0);
    real COM_DISARM_PRFLT = (10.0, -1.0, 20.0);
    int COM_DL_LOSS_T = (10, 5, 300);
    // Flight mode slots of the RC mode switch (QGC's Flight Modes page); -1 unassigned.
    int COM_FLTMODE1 = (-1, -1, 107);
    int COM_FLTMODE2 = (-1, -1, 107);
    int COM_FLTMODE3 = (-1, -1, 107);
    int COM_FLTMODE4 = (-1, -1, 107);
    int COM_FLTMODE5 = (-1, -1, 107);
    int COM_FLTMODE6 = (-1, -1, 107);
    // 0 warning, 2 land, 3 return at critical level then land at emergency (PX4 values).
    int COM_LOW_BAT_ACT = (3, 0, 3);
    // Offboard loss action (OFFBOARD's setpoint stream, and the policy link's): 0 position,
    // 1 altitude, 2 stabilized, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm; and its time-out
    // (s). PX4's defaults and ranges, `src/modules/commander/commander_params.c`.
    int COM_OBL_RC_ACT = (0, 0, 7);
    real COM_OF_LOSS_T = (1.0, 0.0, 60.0);
    // RC: 1 = no RC needed (PX4 SITL's rcS), which completes QGC's Radio page. The channel maps
    // (RC_MAP_*), calibration (RCn_*) and switch thresholds (RC_*_TH) are stored and served, not
    // used: the simulated vehicle has no RC.
    int COM_RC_IN_MODE = (1, 0, 8);
    real COM_RC_LOSS_T = (0.5, 0.0, 35.0);
    // Collision prevention distance, -1 off (QGC's Safety page).
    real CP_DIST = (-1.0, -1.0, 15.0);
    // Geofence: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land (PX4 GF_ACTION).
    int GF_ACTION = (2, 0, 5);
    real GF_MAX_HOR_DIST = (0.0, 0.0, 10_000.0);
    real GF_MAX_VER_DIST = (0.0, 0.0, 10_000.0);
    // Predictive geofence: test the point a braking distance ahead (PX4 geofence_params.c,
    // default 0).
    int GF_PREDICT = (0, 0, 1);
    // The vehicle's MAVLink system id, set per vehicle at start (a change takes effect at restart,
    // as on PX4; PX4's range ends at 250, ours at 255 as a fleet's system ids may).
    int MAV_SYS_ID = (1, 1, 255);
    // MAV_TYPE_QUADROTOR (rc.mc_defaults).
    int MAV_TYPE = (2, 0, 22);
    int MC_AIRMODE = (0, 0, 2);
    // Orbit: the largest radius, m, and the default yaw behaviour (PX4 flight_mode_manager
    // tasks/Orbit/flight_task_orbit_params.c: 1000 m, 0 facing the centre).
    real MC_ORBIT_RAD_MAX = (1000.0, 1.0, 10_000.0);
    int MC_ORBIT_YAW_MOD = (0, 0, 4);
    // Attitude and rate control (PX4 mc_att_control, mc_rate_control); rate gains act on
    // normalised torque as in PX4.
    real MC_PITCHRATE_D = (0.003, 0.0, 0.1);
    real MC_PITCHRATE_I = (0.2, 0.0, 1.5);
    real MC_PITCHRATE_K = (1.0, 0.01, 5.0);
    real MC_PITCHRATE_MAX = (220.0, 0.0, 1800.0);
    real MC_PITCHRATE_P = (0.15, 0.01, 1.5);
    real MC_PITCH_P = (6.5, 0.0, 12.0);
    real MC_ROLLRATE_D = (0.003, 0.0, 0.1);
    real MC_ROLLRATE_I = (0.2, 0.0, 1.5);
    // Rate controller global gains (PX4 mc_rate_control_params.c): output = K (P e + I int e + D
    // de/dt); QGC's Tuning page reads them.
    real MC_ROLLRATE_K = (1.0, 0.01, 5.0);
    real MC_ROLLRATE_MAX = (220.0, 0.0, 1800.0);
    real MC_ROLLRATE_P = (0.15, 0.01, 1.5);
    real MC_ROLL_P = (6.5, 0.0, 12.0);
    real MC_YAWRATE_I = (0.1, 0.0, 1.5);
    real MC_YAWRATE_K = (1.0, 0.01, 5.0);
    real MC_YAWRATE_MAX = (200.0, 0.0, 1800.0);
    real MC_YAWRATE_P = (0.2, 0.0, 1.5);
    real MC_YAW_P = (2.8, 0.0, 5.0);
    // Takeoff altitude above home (PX4 navigator).
    real MIS_TAKEOFF_ALT = (2.5, 0.0, 1000.0);
    // Position control (PX4 mc_pos_control). The acceleration and jerk limits are PX4's
    // defaults (mc_pos_control_params.c); the geofence's braking distance reads them.
    real MPC_ACC_DOWN_MAX = (3.0, 2.0, 15.0);
    real MPC_ACC_HOR = (3.0, 2.0, 15.0);
    real MPC_ACC_HOR_MAX = (5.0, 2.0, 15.0);
    real MPC_ACC_UP_MAX = (4.0, 2.0, 15.0);
    real MPC_JERK_AUTO = (4.0, 1.0, 80.0);
    real MPC_LAND_SPEED = (0.7, 0.3, 3.0);
    real MPC_THR_HOVER = (0.5, 0.1, 0.8);
    real MPC_TILTMAX_AIR = (45.0, 20.0, 89.0);
    real MPC_TKO_SPEED = (1.5, 1.0, 5.0);
    real MPC_XY_CRUISE = (5.0, 0.5, 20.0);
    real MPC_XY_P = (0.95, 0.0, 2.0);
    real MPC_XY_VEL_D_ACC = (0.2, 0.1, 2.0);
    real MPC_XY_VEL_I_ACC = (0.4, 0.0, 60.0);
    real MPC_XY_VEL_MAX = (12.0, 0.0, 20.0);
    real MPC_XY_VEL_P_ACC = (1.8, 1.2, 5.0);
    real MPC_Z_P = (1.0, 0.1, 1.5);
    real MPC_Z_VEL_D_ACC = (0.0, 0.0, 2.0);
    real MPC_Z_VEL_I_ACC = (2.0, 0.2, 3.0);
    real MPC_Z_VEL_MAX_DN = (1.5, 0.5, 4.0);
    real MPC_Z_VEL_MAX_UP = (3.0, 0.5, 8.0);
    real MPC_Z_VEL_P_ACC = (4.0, 2.0, 15.0);
    // Acceptance radius of a plain waypoint (PX4 NAV_ACC_RAD); gates pass by crossing.
    real NAV_ACC_RAD = (2.0, 0.05, 200.0);
    // Data link loss action: 0 disabled, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm
    // (PX4 NAV_DLL_ACT).
    int NAV_DLL_ACT = (0, 0, 6);
    // RC loss action (no RC here, COM_RC_IN_MODE = 1: never triggered).
    int NAV_RCL_ACT = (2, 1, 6);
    real RC10_MAX = (2000.0, 1500.0, 2200.0);
    real RC10_MIN = (1000.0, 800.0, 1500.0);
    real RC10_REV = (1.0, -1.0, 1.0);
    real RC10_TRIM = (1500.0, 800.0, 2200.0);
    real RC11_MAX = (2000.0, 1500.0, 2200.0);
    real RC11_MIN = (1000.0, 800.0, 1500.0);
    real RC11_REV = (1.0, -1.0, 1.0);
    real RC11_TRIM = (1500.0, 800.0, 2200.0);
    real RC12_MAX = (2000.0, 1500.0, 2200.0);
    real RC12_MIN = (1000.0, 800.0, 1500.0);
    real RC12_REV = (1.0, -1.0, 1.0);
    real RC12_TRIM = (1500.0, 800.0, 2200.0);
    real RC13_MAX = (2000.0, 1500.0, 2200.0);
    real RC13_MIN = (1000.0, 800.0, 1500.0);
    real RC13_REV = (1.0, -1.0, 1.0);
    real RC13_TRIM = (1500.0, 800.0, 2200.0);
    real RC14_MAX = (2000.0, 1500.0, 2200.0);
    real RC14_MIN = (1000.0, 800.0, 1500.0);
    real RC14_REV = (1.0, -1.0, 1.0);
    real RC14_TRIM = (1500.0, 800.0, 2200.0);
    real RC15_MAX = (2000.0, 1500.0, 2200.0);
    real RC15_MIN = (1000.0, 800.0, 1500.0);
    real RC15_REV = (1.0, -1.0, 1.0);
    real RC15_TRIM = (1500.0, 800.0, 2200.0);
    real RC16_MAX = (2000.0, 1500.0, 2200.0);
    real RC16_MIN = (1000.0, 800.0, 1500.0);
    real RC16_REV = (1.0, -1.0, 1.0);
    real RC16_TRIM = (1500.0, 800.0, 2200.0);
    real RC17_MAX = (2000.0, 1500.0, 2200.0);
    real RC17_MIN = (1000.0, 800.0, 1500.0);
    real RC17_REV = (1.0, -1.0, 1.0);
    real RC17_TRIM = (1500.0, 800.0, 2200.0);
    real RC18_MAX = (2000.0, 1500.0, 2200.0);
    real RC18_MIN = (1000.0, 800.0, 1500.0);
    real RC18_REV = (1.0, -1.0, 1.0);
    real RC18_TRIM = (1500.0, 800.0, 2200.0);
    real RC1_MAX = (2000.0, 1500.0, 2200.0);
    real RC1_MIN = (1000.0, 800.0, 1500.0);
    real RC1_REV = (1.0, -1.0, 1.0);
    real RC1_TRIM = (1500.0, 800.0, 2200.0);
    real RC2_MAX = (2000.0, 1500.0, 2200.0);
    real RC2_MIN = (1000.0, 800.0, 1500.0);
    real RC2_REV = (1.0, -1.0, 1.0);
    real RC2_TRIM = (1500.0, 800.0, 2200.0);
    real RC3_MAX = (2000.0, 1500.0, 2200.0);
    real RC3_MIN = (1000.0, 800.0, 1500.0);
    real RC3_REV = (1.0, -1.0, 1.0);
    real RC3_TRIM = (1500.0, 800.0, 2200.0);
    real RC4_MAX = (2000.0, 1500.0, 2200.0);
    real RC4_MIN = (1000.0, 800.0, 1500.0);
    real RC4_REV = (1.0, -1.0, 1.0);
    real RC4_TRIM = (1500.0, 800.0, 2200.0);
    real RC5_MAX = (2000.0, 1500.0, 2200.0);
    real RC5_MIN = (1000.0, 800.0, 1500.0);
    real RC5_REV = (1.0, -1.0, 1.0);
    real RC5_TRIM = (1500.0, 800.0, 2200.0);
    real RC6_MAX = (2000.0, 1500.0, 2200.0);
    real RC6_MIN = (1000.0, 800.0, 1500.0);
    real RC6_REV = (1.0, -1.0, 1.0);
    real RC6_TRIM = (1500.0, 800.0, 2200.0);
    real RC7_MAX = (2000.0, 1500.0, 2200.0);
    real RC7_MIN = (1000.0, 800.0, 1500.0);
    real RC7_REV = (1.0, -1.0, 1.0);
    real RC7_TRIM = (1500.0, 800.0, 2200.0);
    real RC8_MAX = (2000.0, 1500.0, 2200.0);
    real RC8_MIN = (1000.0, 800.0, 1500.0);
    real RC8_REV = (1.0, -1.0, 1.0);
    real RC8_TRIM = (1500.0, 800.0, 2200.0);
    real RC9_MAX = (2000.0, 1500.0, 2200.0);
    real RC9_MIN = (1000.0, 800.0, 1500.0);
    real RC9_REV = (1.0, -1.0, 1.0);
    real RC9_TRIM = (1500.0, 800.0, 2200.0);
    real RC_ARMSWITCH_TH = (0.75, -1.0, 1.0);
    int RC_CHAN_CNT = (0, 0, 18);
    real RC_GEAR_TH = (0.75, -1.0, 1.0);
    real RC_KILLSWITCH_TH = (0.75, -1.0, 1.0);
    real RC_LOITER_TH = (0.75, -1.0, 1.0);
    int RC_MAP_ARM_SW = (0, 0, 18);
    int RC_MAP_AUX1 = (0, 0, 18);
    int RC_MAP_AUX2 = (0, 0, 18);
    int RC_MAP_FLAPS = (0, 0, 18);
    int RC_MAP_FLTMODE = (0, 0, 18);
    int RC_MAP_GEAR_SW = (0, 0, 18);
    int RC_MAP_KILL_SW = (0, 0, 18);
    int RC_MAP_LOITER_SW = (0, 0, 18);
    int RC_MAP_OFFB_SW = (0, 0, 18);
    int RC_MAP_PARAM1 = (0, 0, 18);
    int RC_MAP_PARAM2 = (0, 0, 18);
    int RC_MAP_PARAM3 = (0, 0, 18);
    int RC_MAP_PAY_SW = (0, 0, 18);
    int RC_MAP_PITCH = (0, 0, 18);
    int RC_MAP_RETURN_SW = (0, 0, 18);
    int RC_MAP_ROLL = (0, 0, 18);
    int RC_MAP_THROTTLE = (0, 0, 18);
    int RC_MAP_TRANS_SW = (0, 0, 18);
    int RC_MAP_YAW = (0, 0, 18);
    real RC_OFFB_TH = (0.75, -1.0, 1.0);
    real RC_RETURN_TH = (0.75, -1.0, 1.0);
    real RC_TRANS_TH = (0.75, -1.0, 1.0);
    real RTL_DESCEND_ALT = (10.0, 0.0, 500.0);
    real RTL_LAND_DELAY = (0.0, -1.0, 300.0);
    // PX4's multicopter defaults (rc.mc_defaults): return at 30 m, descend to 10 m.
    real RTL_RETURN_ALT = (30.0, 0.0, 500.0);
    // Logging: 1 from boot until disarm (PX4 SITL's rcS); QGC's Safety page shows it.
    int SDLOG_MODE = (1, -1, 4);
    int SENS_BOARD_ROT = (0, -1, 40);
    real SENS_DPRES_OFF = (0.001, -f32::MAX, f32::MAX);
    // The airframe description (policy_wire::airframe, issue 17's handshake), read-only: PX4
    // SIH's model parameters with PX4's defaults and minimums (src/modules/simulation/
    // simulator_sih/sih_params.c; PX4 gives no maximum: f32::MAX), overridden from the preset
    // (`airframe::describe`). SIH_VEHICLE_TYPE 0 = quadcopter.
    real_ro SIH_IXX = (0.025, 0.0, f32::MAX);
    real_ro SIH_IYY = (0.025, 0.0, f32::MAX);
    real_ro SIH_IZZ = (0.030, 0.0, f32::MAX);
    real_ro SIH_L_PITCH = (0.2, 0.0, f32::MAX);
    real_ro SIH_L_ROLL = (0.2, 0.0, f32::MAX);
    real_ro SIH_MASS = (1.0, 0.0, f32::MAX);
    real_ro SIH_Q_MAX = (0.1, 0.0, f32::MAX);
    real_ro SIH_T_MAX = (5.0, 0.0, f32::MAX);
    real_ro SIH_T_TAU = (0.05, 0.0, f32::MAX);
    int_ro SIH_VEHICLE_TYPE = (0, 0, 5);
    // PX4 SITL's simulated battery never drains below this (SIM_BAT_MIN_PCT, default 50 %).
    real SIM_BAT_MIN_PCT = (50.0, 0.0, 100.0);
    // ESC output range of PX4's Gazebo bridge, rad/s (gz_bridge/module.yaml, SIM_GZ_EC: default
    // 0 and 1000, range 0..1000; 4001_gz_x500 sets 150 and 1000), read-only as above. Departure:
    // the range ends at 65535, generate_params.py's bound for output-group parameters, since the
    // Crazyflie's 2273 rad/s is beyond the x500's 1000.
    int_ro SIM_GZ_EC_MAX1 = (1000, 0, 65_535);
    int_ro SIM_GZ_EC_MAX2 = (1000, 0, 65_535);
    int_ro SIM_GZ_EC_MAX3 = (1000, 0, 65_535);
    int_ro SIM_GZ_EC_MAX4 = (1000, 0, 65_535);
    int_ro SIM_GZ_EC_MIN1 = (0, 0, 65_535);
    int_ro SIM_GZ_EC_MIN2 = (0, 0, 65_535);
    int_ro SIM_GZ_EC_MIN3 = (0, 0, 65_535);
    int_ro SIM_GZ_EC_MIN4 = (0, 0, 65_535);
    int SYS_AUTOCONFIG = (0, 0, 1);
    // Airframe id (PX4 x500 SITL airframe 4001_gz_x500; the preset's, `airframe::describe`):
    // QGC's Airframe page is complete when != 0. Read-only: part of the airframe description.
    int_ro SYS_AUTOSTART = (4001, 0, 9_999_999);
    // Failure injection (MAV_CMD_INJECT_FAILURE) is refused unless enabled (PX4).
    int SYS_FAILURE_EN = (0, 0, 1);
    int SYS_HAS_MAG = (1, 0, 4);
    int SYS_HAS_NUM_ASPD = (0, 0, 1);
}

/// Parameter values, indexed as [`DEFS`].
#[derive(Debug, Clone)]
pub struct ParamStore {
    values: Vec<f64>,
}

impl Default for ParamStore {
    fn default() -> Self {
        ParamStore::new(&[])
    }
}

impl ParamStore {
    /// Defaults, with `overrides` replacing them (airframe tuning).
    pub fn new(overrides: &[(Param, f32)]) -> Self {
        let mut values: Vec<f64> = DEFS.iter().map(|d| d.default).collect();
        for &(p, v) in overrides {
            values[p as usize] = f64::from(v);
        }
        ParamStore { values }
    }

    pub fn count(&self) -> usize {
        DEFS.len()
    }

    /// Value of `name` as the wire names it; `None` if there is no such parameter.
    pub fn get(&self, name: &str) -> Option<f32> {
        index_of(name).map(|i| self.values[i] as f32)
    }

    /// Value of `name` exactly (an int32 beyond f32's integers too); `None` if there is none.
    pub fn get_f64(&self, name: &str) -> Option<f64> {
        index_of(name).map(|i| self.values[i])
    }

    /// Value of a parameter the code reads.
    pub fn f(&self, p: Param) -> f32 {
        self.values[p as usize] as f32
    }

    /// Integer value.
    pub fn i(&self, p: Param) -> i32 {
        self.values[p as usize] as i32
    }

    /// Sets `name` (as the wire names it) after checking type and range; returns the stored
    /// index, or [`ParamError::Unknown`] for a name that is not in the table.
    pub fn set(&mut self, name: &str, value: f32) -> Result<usize, ParamError> {
        self.set_value(name, f64::from(value))
    }

    fn set_value(&mut self, name: &str, value: f64) -> Result<usize, ParamError> {
        let i = index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let d = &DEFS[i];
        if d.read_only {
            return Err(ParamError::ReadOnly { name: d.name });
        }
        if !value.is_finite() {
            return Err(ParamError::NotFinite { name: d.name });
        }
        if d.kind == ParamKind::Int32 && value.fract() != 0.0 {
            return Err(ParamError::NotInteger {
                name: d.name,
                value,
            });
        }
        if value < d.min || value > d.max {
            return Err(ParamError::OutOfRange {
                name: d.name,
                value,
                min: d.min,
                max: d.max,
            });
        }
        self.values[i] = value;
        Ok(i)
    }

    /// Sets `name` from a PARAM_SET's float field and `param_type`: an int32 parameter's value
    /// is the field's bytes (bytewise), a real32's the field itself; a `param_type` other than
    /// the parameter's is refused ([`ParamError::TypeMismatch`]), then [`Self::set`]'s checks.
    pub fn set_from_wire(
        &mut self,
        name: &str,
        field: f32,
        sent: MavParamType,
    ) -> Result<usize, ParamError> {
        let i = index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let d = &DEFS[i];
        if sent != d.kind.mav_type() {
            return Err(ParamError::TypeMismatch {
                name: d.name,
                sent,
                kind: d.kind,
            });
        }
        let value = match d.kind {
            ParamKind::Int32 => f64::from(wire_to_int(field)),
            ParamKind::Real32 => f64::from(field),
        };
        self.set_value(name, value)
    }

    /// PARAM_VALUE for index `i` (an int32 bytewise); `None` past the end.
    pub fn param_value(&self, i: usize) -> Option<PARAM_VALUE_DATA> {
        let d = DEFS.get(i)?;
        let field = match d.kind {
            ParamKind::Int32 => int_to_wire(self.values[i] as i32),
            ParamKind::Real32 => self.values[i] as f32,
        };
        Some(PARAM_VALUE_DATA {
            param_value: field,
            param_count: DEFS.len() as u16,
            param_index: i as u16,
            param_id: d.name.into(),
            param_type: d.kind.mav_type(),
        })
    }
}

/// Index of `name` in [`DEFS`].
pub fn index_of(name: &str) -> Option<usize> {
    DEFS.binary_search_by(|d| d.name.cmp(name)).ok()
}

/// Decodes a PARAM_* param_id (NUL-padded, maybe not NUL-terminated when 16 long).
pub fn id_to_str(id: &[u8; 16]) -> String {
    let n = id.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&id[..n]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_sorted_unique_and_fits_16_chars() {
        for w in DEFS.windows(2) {
            assert!(w[0].name < w[1].name, "{} !< {}", w[0].name, w[1].name);
        }
        for d in DEFS {
            assert!(d.name.len() <= 16, "{}", d.name);
            assert!(d.min <= d.default && d.default <= d.max, "{}", d.name);
        }
    }

    #[test]
    fn set_checks_range_type_and_existence() {
        let mut p = ParamStore::default();
        assert_eq!(p.get("MIS_TAKEOFF_ALT"), Some(2.5));
        assert!(p.set("MIS_TAKEOFF_ALT", 7.0).is_ok());
        assert_eq!(p.f(Param::MIS_TAKEOFF_ALT), 7.0);
        assert!(matches!(
            p.set("MIS_TAKEOFF_ALT", -1.0),
            Err(ParamError::OutOfRange { .. })
        ));
        assert_eq!(p.f(Param::MIS_TAKEOFF_ALT), 7.0);
        assert!(matches!(
            p.set("NAV_DLL_ACT", 1.5),
            Err(ParamError::NotInteger { .. })
        ));
        assert!(matches!(
            p.set("NAV_DLL_ACT", f32::NAN),
            Err(ParamError::NotFinite { .. })
        ));
        assert!(matches!(p.set("NOPE", 1.0), Err(ParamError::Unknown(_))));
    }

    #[test]
    fn each_handle_names_its_row() {
        assert_eq!(Param::ALL.len(), DEFS.len());
        for (i, &p) in Param::ALL.iter().enumerate() {
            assert_eq!(p as usize, i);
            assert_eq!(format!("{p:?}"), DEFS[i].name);
            assert_eq!(index_of(DEFS[i].name), Some(i));
        }
        let p = ParamStore::new(&[(Param::MPC_XY_P, 0.5)]);
        assert_eq!(p.f(Param::MPC_XY_P), 0.5);
        assert_eq!(p.get("MPC_XY_P"), Some(0.5));
        assert_eq!(p.i(Param::BAT1_N_CELLS), 4);
    }

    #[test]
    fn unknown_names_from_the_wire_are_none_or_an_error() {
        let mut p = ParamStore::default();
        assert_eq!(p.get("MPC_XY_Q"), None);
        assert_eq!(index_of(""), None);
        assert_eq!(
            p.set("MPC_XY_Q", 1.0),
            Err(ParamError::Unknown("MPC_XY_Q".into()))
        );
    }

    #[test]
    fn every_index_has_a_value_with_the_count() {
        let p = ParamStore::default();
        for i in 0..p.count() {
            let v = p.param_value(i).unwrap();
            assert_eq!(v.param_index as usize, i);
            assert_eq!(v.param_count as usize, DEFS.len());
            assert_eq!(index_of(v.param_id.to_str().unwrap()), Some(i));
        }
        assert!(p.param_value(p.count()).is_none());
    }

    #[test]
    fn ids_of_16_chars_decode() {
        let mut id = [b'A'; 16];
        assert_eq!(id_to_str(&id).len(), 16);
        id[3] = 0;
        assert_eq!(id_to_str(&id), "AAA");
    }

    #[test]
    fn integers_travel_bytewise_as_px4_sends_them() {
        let mut p = ParamStore::default();
        // BAT1_N_CELLS = 4: the field's bytes are the int32 4 (0x00000004), a denormal float,
        // not 4.0 (whose bytes read as 1082130432 to a ground station that decodes PX4).
        let i = index_of("BAT1_N_CELLS").unwrap();
        let v = p.param_value(i).unwrap();
        assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
        assert_eq!(v.param_value.to_bits(), 4);
        assert_eq!(wire_to_int(v.param_value), p.i(Param::BAT1_N_CELLS));
        // A write the same way: NAV_DLL_ACT = 2 as QGroundControl sends it.
        let w = p
            .set_from_wire(
                "NAV_DLL_ACT",
                int_to_wire(2),
                MavParamType::MAV_PARAM_TYPE_INT32,
            )
            .unwrap();
        assert_eq!(p.i(Param::NAV_DLL_ACT), 2);
        assert_eq!(wire_to_int(p.param_value(w).unwrap().param_value), 2);
        // The old C-cast field (2.0f) is the int 1073741824 bytewise: out of range, refused.
        assert!(matches!(
            p.set_from_wire("NAV_DLL_ACT", 2.0, MavParamType::MAV_PARAM_TYPE_INT32),
            Err(ParamError::OutOfRange { .. })
        ));
        // Negative integers keep their sign through the bytes.
        assert_eq!(wire_to_int(int_to_wire(-3)), -3);
        // Reals are the field itself.
        p.set_from_wire("MIS_TAKEOFF_ALT", 6.5, MavParamType::MAV_PARAM_TYPE_REAL32)
            .unwrap();
        assert_eq!(p.f(Param::MIS_TAKEOFF_ALT), 6.5);
    }

    #[test]
    fn a_write_of_the_wrong_type_is_refused_as_px4_refuses_it() {
        let mut p = ParamStore::default();
        assert!(matches!(
            p.set_from_wire("NAV_DLL_ACT", 2.0, MavParamType::MAV_PARAM_TYPE_REAL32),
            Err(ParamError::TypeMismatch { .. })
        ));
        assert!(matches!(
            p.set_from_wire(
                "MIS_TAKEOFF_ALT",
                int_to_wire(3),
                MavParamType::MAV_PARAM_TYPE_INT32
            ),
            Err(ParamError::TypeMismatch { .. })
        ));
        assert!(matches!(
            p.set_from_wire("NOPE", 1.0, MavParamType::MAV_PARAM_TYPE_REAL32),
            Err(ParamError::Unknown(_))
        ));
        assert_eq!(p.i(Param::NAV_DLL_ACT), 0);
    }
}
