//! What the vehicle tells a ground station: the telemetry streams with their rates, and one
//! builder per message. Builders are pure functions of the vehicle's state.

use mavlink::MessageData;
use mavlink::dialects::common::*;
use nalgebra::Vector3;

use mission::Geo;
use policy_wire::units::{deg_to_e7, m_s_to_cm_s, m_to_mm, sat_i16};
use policy_wire::{SensorSample, VehicleState};

use super::battery::BatteryReading;
use super::modes::FlightMode;
use super::params::{Param, ParamStore};
use crate::physics::{BaroSample, GpsSample, ImuSample, Quadcopter, State};

/// What the builders read of the vehicle: a read-only view it lends for one message, so that
/// telemetry depends on the values and not on the vehicle (no import cycle).
pub struct View<'a> {
    pub sim_us: u64,
    /// The estimated state (`vehicle::estimator`): what PX4 reports is its estimate.
    pub state: &'a State,
    /// The bias-corrected accelerometer, body FRD, m/s^2.
    pub specific_force_frd_m_s2: Vector3<f64>,
    pub quad: &'a Quadcopter,
    pub params: &'a ParamStore,
    /// The origin of the local NED frame (the world's and the mission's, fixed).
    pub origin: Geo,
    /// Home: where the vehicle returns to (its pad, set again at arming as PX4 does).
    pub home: Geo,
    /// Home in the local frame, m NED.
    pub home_ned_m: Vector3<f64>,
    pub home_set: bool,
    pub mode: FlightMode,
    pub armed: bool,
    pub landed: bool,
    /// A failsafe at its critical stage, or crashed.
    pub critical: bool,
    pub gps_failed: bool,
    /// The commander's pre-arm refusal, if any.
    pub prearm_failure: Option<String>,
    pub battery: BatteryReading,
    /// Mean motor command (0..1) of whoever flies, 0 when disarmed.
    pub thrust_fraction: f64,
    /// A geofence is set: a fence plan with an area, or GF_MAX_HOR_DIST / GF_MAX_VER_DIST
    /// acted on (GF_ACTION).
    pub fence_enabled: bool,
    /// Outside the geofence.
    pub fence_breached: bool,
}

impl View<'_> {
    fn sim_us(&self) -> u64 {
        self.sim_us
    }
    fn state(&self) -> &State {
        self.state
    }
    fn params(&self) -> &ParamStore {
        self.params
    }
    fn origin(&self) -> Geo {
        self.origin
    }
    fn is_home_set(&self) -> bool {
        self.home_set
    }
    fn mode(&self) -> FlightMode {
        self.mode
    }
    fn armed(&self) -> bool {
        self.armed
    }
    fn landed(&self) -> bool {
        self.landed
    }
    fn critical(&self) -> bool {
        self.critical
    }
    fn gps_failed(&self) -> bool {
        self.gps_failed
    }
    fn prearm_failure(&self) -> Option<&str> {
        self.prearm_failure.as_deref()
    }
    fn battery_reading(&self) -> BatteryReading {
        self.battery
    }
    fn attitude(&self) -> nalgebra::UnitQuaternion<f64> {
        self.state.att
    }
    fn thrust_fraction(&self) -> f64 {
        self.thrust_fraction
    }
    fn specific_force_frd(&self) -> Vector3<f64> {
        self.specific_force_frd_m_s2
    }
}

/// One periodic message.
#[derive(Debug, Clone, Copy)]
struct Stream {
    id: u32,
    default_interval_us: i64,
    /// Interval in us; <= 0 = off.
    interval_us: i64,
    next_us: u64,
}

/// The periodic messages of the GCS link and when each is next due (wall time).
#[derive(Debug, Clone)]
pub struct Streams {
    streams: Vec<Stream>,
}

impl Streams {
    /// PX4's rates for a GCS link in "Normal" mode (PX4-Autopilot
    /// `src/modules/mavlink/mavlink_main.cpp`, `Mavlink::configure_streams_to_default`,
    /// MAVLINK_MODE_NORMAL), HEARTBEAT at 1 Hz as PX4 always sends it.
    pub fn px4_normal() -> Streams {
        let hz = |id: u32, rate: f64| Stream {
            id,
            default_interval_us: (1e6 / rate) as i64,
            interval_us: (1e6 / rate) as i64,
            next_us: 0,
        };
        Streams {
            streams: vec![
                hz(HEARTBEAT_DATA::ID, 1.0),
                hz(SYS_STATUS_DATA::ID, 1.0),
                hz(EXTENDED_SYS_STATE_DATA::ID, 1.0),
                hz(ATTITUDE_DATA::ID, 15.0),
                hz(ATTITUDE_QUATERNION_DATA::ID, 10.0),
                hz(GLOBAL_POSITION_INT_DATA::ID, 5.0),
                hz(LOCAL_POSITION_NED_DATA::ID, 1.0),
                hz(GPS_RAW_INT_DATA::ID, 1.0),
                hz(VFR_HUD_DATA::ID, 4.0),
                hz(BATTERY_STATUS_DATA::ID, 0.5),
                hz(HOME_POSITION_DATA::ID, 0.5),
                hz(MISSION_CURRENT_DATA::ID, 1.0),
                hz(CURRENT_MODE_DATA::ID, 0.5),
                hz(AVAILABLE_MODES_MONITOR_DATA::ID, 0.2),
            ],
        }
    }

    /// MAV_CMD_GET_MESSAGE_INTERVAL's answer for `id`: its interval, us; -1 when it is off, 0
    /// when it is not a stream of this link (MESSAGE_INTERVAL's own encoding).
    pub fn interval_us(&self, id: u32) -> i32 {
        match self.streams.iter().find(|s| s.id == id) {
            Some(s) if s.interval_us > 0 => i32::try_from(s.interval_us).unwrap_or(i32::MAX),
            Some(_) => -1,
            None => 0,
        }
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: `interval_us` -1 disables, 0 restores the default,
    /// otherwise the interval. Unknown messages: false (UNSUPPORTED).
    pub fn set_interval(&mut self, id: u32, interval_us: f32) -> bool {
        let Some(s) = self.streams.iter_mut().find(|s| s.id == id) else {
            return false;
        };
        if !interval_us.is_finite() {
            return false;
        }
        s.interval_us = if interval_us == 0.0 {
            s.default_interval_us
        } else if interval_us < 0.0 {
            -1
        } else {
            (interval_us as i64).max(1000) // at most 1 kHz on a ground-station link
        };
        s.next_us = 0;
        true
    }

    /// Messages due at `now_us`, rescheduled.
    pub fn due(&mut self, now_us: u64) -> Vec<u32> {
        let mut out = Vec::new();
        for s in &mut self.streams {
            if s.interval_us > 0 && now_us >= s.next_us {
                out.push(s.id);
                let next = s.next_us + s.interval_us as u64;
                s.next_us = if next <= now_us {
                    now_us + s.interval_us as u64
                } else {
                    next
                };
            }
        }
        out
    }

    /// The earliest due time.
    pub fn next_due_us(&self) -> u64 {
        self.streams
            .iter()
            .filter(|s| s.interval_us > 0)
            .map(|s| s.next_us)
            .min()
            .unwrap_or(u64::MAX)
    }
}

fn boot_ms(v: &View<'_>) -> u32 {
    (v.sim_us() / 1000) as u32
}

pub fn heartbeat(v: &View<'_>) -> MavMessage {
    let status = if v.critical() {
        MavState::MAV_STATE_CRITICAL
    } else if v.armed() {
        MavState::MAV_STATE_ACTIVE
    } else {
        MavState::MAV_STATE_STANDBY
    };
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: v.mode().custom_mode(),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: v.mode().base_mode(v.armed()),
        system_status: status,
        mavlink_version: 3,
    })
}

/// SYS_STATUS with the sensor bits PX4 reports for a healthy multicopter in SITL, including
/// MAV_SYS_STATUS_PREARM_CHECK (health set when the pre-arm checks pass), which MAVSDK's
/// `health.is_armable` reads.
pub fn sys_status(v: &View<'_>) -> MavMessage {
    use MavSysStatusSensor as S;
    let mut present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | S::MAV_SYS_STATUS_SENSOR_3D_MAG
        | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | S::MAV_SYS_STATUS_SENSOR_GPS
        | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | S::MAV_SYS_STATUS_AHRS
        | S::MAV_SYS_STATUS_SENSOR_BATTERY
        | S::MAV_SYS_STATUS_PREARM_CHECK;
    // The geofence: present and enabled when one is set; its health bit is clear only in a
    // breach. Ground stations read a clear bit as a breach whether or not a fence is present
    // (MAVProxy's fence module starts "healthy" and says "fence breach" on the first SYS_STATUS
    // without the bit), so it is set whenever the vehicle is inside.
    if v.fence_enabled {
        present |= S::MAV_SYS_STATUS_GEOFENCE;
    }
    let mut health = present | S::MAV_SYS_STATUS_GEOFENCE;
    if v.fence_breached {
        health.remove(S::MAV_SYS_STATUS_GEOFENCE);
    }
    if v.gps_failed() {
        health.remove(S::MAV_SYS_STATUS_SENSOR_GPS);
    }
    if v.prearm_failure().is_some() {
        health.remove(S::MAV_SYS_STATUS_PREARM_CHECK);
    }
    let b = v.battery_reading();
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: present,
        onboard_control_sensors_health: health,
        load: 250,
        voltage_battery: (b.voltage_v * 1000.0).round().clamp(0.0, 65534.0) as u16,
        current_battery: sat_i16(b.current_a * 100.0),
        battery_remaining: (b.remaining * 100.0).round().clamp(0.0, 100.0) as i8,
        // The extended sensor bits name none of ours. Spelled out: the dialect's Default for a
        // bitmask is its first flag (MAV_SYS_STATUS_RECOVERY_SYSTEM), not the empty set.
        onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
        ..Default::default()
    })
}

pub fn attitude(v: &View<'_>) -> MavMessage {
    let (r, p, y) = v.attitude().euler_angles();
    let w = v.state().omega_frd_rad_s;
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: boot_ms(v),
        roll: r as f32,
        pitch: p as f32,
        yaw: y as f32,
        rollspeed: w.x as f32,
        pitchspeed: w.y as f32,
        yawspeed: w.z as f32,
    })
}

pub fn attitude_quaternion(v: &View<'_>) -> MavMessage {
    let q = v.attitude();
    let w = v.state().omega_frd_rad_s;
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: boot_ms(v),
        q1: q.w as f32,
        q2: q.i as f32,
        q3: q.j as f32,
        q4: q.k as f32,
        rollspeed: w.x as f32,
        pitchspeed: w.y as f32,
        yawspeed: w.z as f32,
        repr_offset_q: [0.0; 4],
    })
}

fn heading_cdeg(v: &View<'_>) -> u16 {
    let (_, _, y) = v.attitude().euler_angles();
    let d = y.to_degrees().rem_euclid(360.0);
    ((d * 100.0).round() as u32 % 36000) as u16
}

pub fn global_position_int(v: &View<'_>) -> MavMessage {
    let s = v.state();
    let g = v.origin().from_ned(&s.pos_ned_m);
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: boot_ms(v),
        lat: deg_to_e7(g.lat_deg),
        lon: deg_to_e7(g.lon_deg),
        alt: m_to_mm(g.alt_m),
        // Above home (PX4: the altitude above the home position).
        relative_alt: m_to_mm(v.home_ned_m.z - s.pos_ned_m.z),
        vx: m_s_to_cm_s(s.vel_ned_m_s.x),
        vy: m_s_to_cm_s(s.vel_ned_m_s.y),
        vz: m_s_to_cm_s(s.vel_ned_m_s.z),
        hdg: heading_cdeg(v),
    })
}

pub fn local_position_ned(v: &View<'_>) -> MavMessage {
    let s = v.state();
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: boot_ms(v),
        x: s.pos_ned_m.x as f32,
        y: s.pos_ned_m.y as f32,
        z: s.pos_ned_m.z as f32,
        vx: s.vel_ned_m_s.x as f32,
        vy: s.vel_ned_m_s.y as f32,
        vz: s.vel_ned_m_s.z as f32,
    })
}

pub fn gps_raw_int(v: &View<'_>, gps: &GpsSample) -> MavMessage {
    let g = v.origin().from_ned(&gps.pos_ned_m);
    let vel = gps.vel_ned_m_s;
    let ground = vel.x.hypot(vel.y);
    let cog = vel.y.atan2(vel.x).to_degrees().rem_euclid(360.0);
    let (fix, sats) = if v.gps_failed() {
        (GpsFixType::GPS_FIX_TYPE_NO_FIX, 0)
    } else {
        (GpsFixType::GPS_FIX_TYPE_3D_FIX, 16)
    };
    MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec: v.sim_us(),
        lat: deg_to_e7(g.lat_deg),
        lon: deg_to_e7(g.lon_deg),
        alt: m_to_mm(g.alt_m),
        eph: (gps.eph_m * 100.0).round().clamp(0.0, 65534.0) as u16,
        epv: (gps.epv_m * 100.0).round().clamp(0.0, 65534.0) as u16,
        vel: (ground * 100.0).round().clamp(0.0, 65534.0) as u16,
        cog: ((cog * 100.0).round() as u32 % 36000) as u16,
        fix_type: fix,
        satellites_visible: sats,
        alt_ellipsoid: m_to_mm(g.alt_m),
        h_acc: (gps.eph_m * 1000.0) as u32,
        v_acc: (gps.epv_m * 1000.0) as u32,
        vel_acc: 100,
        hdg_acc: 0,
        yaw: 0,
    })
}

pub fn vfr_hud(v: &View<'_>) -> MavMessage {
    let s = v.state();
    let g = v.origin().from_ned(&s.pos_ned_m);
    let ground = s.vel_ned_m_s.x.hypot(s.vel_ned_m_s.y);
    MavMessage::VFR_HUD(VFR_HUD_DATA {
        airspeed: s.vel_ned_m_s.norm() as f32,
        groundspeed: ground as f32,
        alt: g.alt_m as f32,
        climb: -s.vel_ned_m_s.z as f32,
        heading: (heading_cdeg(v) / 100) as i16,
        throttle: (v.thrust_fraction() * 100.0).round().clamp(0.0, 100.0) as u16,
    })
}

pub fn extended_sys_state(v: &View<'_>) -> MavMessage {
    let landed = if v.landed() {
        MavLandedState::MAV_LANDED_STATE_ON_GROUND
    } else if v.mode() == FlightMode::Takeoff {
        MavLandedState::MAV_LANDED_STATE_TAKEOFF
    } else if v.mode() == FlightMode::Land {
        MavLandedState::MAV_LANDED_STATE_LANDING
    } else {
        MavLandedState::MAV_LANDED_STATE_IN_AIR
    };
    MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
        landed_state: landed,
    })
}

pub fn battery_status(v: &View<'_>) -> MavMessage {
    let b = v.battery_reading();
    let cells = v.params().i(Param::BAT1_N_CELLS).clamp(1, 10) as usize;
    let mut voltages = [u16::MAX; 10];
    let per_cell = (b.voltage_v / cells as f64 * 1000.0)
        .round()
        .clamp(0.0, 65534.0) as u16;
    for c in voltages.iter_mut().take(cells) {
        *c = per_cell;
    }
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: b.consumed_mah.round() as i32,
        energy_consumed: (b.consumed_wh * 36.0).round() as i32, // hJ: 1 Wh = 36 hJ
        temperature: i16::MAX,
        voltages,
        current_battery: sat_i16(b.current_a * 100.0),
        id: 0,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        battery_remaining: (b.remaining * 100.0).round().clamp(0.0, 100.0) as i8,
        time_remaining: 0,
        charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
        // No fault. Spelled out: the dialect's Default for this bitmask is its first flag
        // (MAV_BATTERY_FAULT_DEEP_DISCHARGE), which a ground station shows as a battery fault.
        fault_bitmask: MavBatteryFault::empty(),
        mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
        ..Default::default()
    })
}

/// HOME_POSITION of the GCS link: home, and where it is in the local frame (`x, y, z`, as
/// PX4's `HomePosition::fillLocalHomePos` fills them).
pub fn home_position(v: &View<'_>) -> MavMessage {
    let set_us = if v.is_home_set() { v.sim_us() } else { 0 };
    let mut m = policy_wire::home::encode(&v.home, set_us);
    m.x = v.home_ned_m.x as f32;
    m.y = v.home_ned_m.y as f32;
    m.z = v.home_ned_m.z as f32;
    MavMessage::HOME_POSITION(m)
}

/// HOME_POSITION of the policy link: the policy contract's frame origin (`policy_wire::home`),
/// which stays where it is when the vehicle's home moves.
pub fn frame_origin(v: &View<'_>) -> MavMessage {
    let set_us = if v.is_home_set() { v.sim_us() } else { 0 };
    MavMessage::HOME_POSITION(policy_wire::home::encode(&v.origin, set_us))
}

/// AUTOPILOT_VERSION: the capabilities QGroundControl and MAVSDK look for; FTP only when the
/// storage directory is served (the FTP spec's "Protocol Discovery": set by a component that
/// supports FTP v1, by no other).
// PX4 still sets MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT (deprecated in common.xml in 2022 for the
// PARAM_ENCODE_* bits); an older ground station looks for it.
#[allow(deprecated)]
pub fn autopilot_version(uid: u64, ftp: bool) -> MavMessage {
    use MavProtocolCapability as C;
    let ftp = if ftp {
        C::MAV_PROTOCOL_CAPABILITY_FTP
    } else {
        C::empty()
    };
    let mut uid2 = [0u8; 18];
    uid2[..8].copy_from_slice(&uid.to_le_bytes());
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        // PX4's set (`Mavlink::send_autopilot_capabilities`), FTP only when it is served.
        capabilities: C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | C::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | C::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | C::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | C::MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
            | C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
            | ftp,
        uid,
        // PX4 encodes versions as major << 24 | minor << 16 | patch << 8 | type (255 = release).
        // 1.15.0: the PX4 release whose MAVLink behaviour we follow, which ground stations gate
        // features on (QGroundControl's PX4 plugin compares it); the build is told apart by
        // its git hash and our own version in the custom versions, as PX4 fills them.
        flight_sw_version: (1 << 24) | (15 << 16) | 0xFF,
        middleware_sw_version: (1 << 24) | (15 << 16) | 0xFF,
        os_sw_version: 0,
        board_version: 0,
        vendor_id: 0,
        product_id: 0,
        flight_custom_version: flight_custom_version(),
        middleware_custom_version: git_hash_binary(),
        os_custom_version: [0; 8],
        uid2,
    })
}

/// SYSTEM_TIME: the vehicle's Unix time (`unix_base_us` plus the simulation time; 0 when the
/// base is unknown, MAVLink's "unknown") and its boot time. PX4 sends it on request and on its
/// onboard links (`streams/SYSTEM_TIME.hpp`).
pub fn system_time(v: &View<'_>, unix_base_us: u64) -> MavMessage {
    MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
        time_unix_usec: if unix_base_us == 0 {
            0
        } else {
            unix_base_us.saturating_add(v.sim_us())
        },
        time_boot_ms: boot_ms(v),
    })
}

/// The first 16 hex digits of the build's git commit as 8 bytes, least significant first: how
/// PX4 fills `flight_custom_version` (`px4_firmware_version_binary()`), and how QGroundControl
/// reads a PX4 vehicle's git hash back (`InitialConnectStateMachine.cc`: the bytes in reverse).
pub fn git_hash_binary() -> [u8; 8] {
    let hex = env!("SITL_GIT_HASH16");
    let v = u64::from_str_radix(hex, 16).unwrap_or(0);
    v.to_le_bytes()
}

/// `flight_custom_version` as PX4 fills it (`mavlink_main.cpp`): the git hash's first 10 hex
/// digits in the high 5 bytes and the vendor version (here this crate's, major.minor.patch) in
/// the low 3, which QGroundControl shows as the custom firmware version (bytes 2, 1, 0).
pub fn flight_custom_version() -> [u8; 8] {
    let hash = u64::from_le_bytes(git_hash_binary()) & 0xFFFF_FFFF_FF00_0000;
    let part = |s: &str| s.parse::<u64>().unwrap_or(0) & 0xFF;
    let vendor = (part(env!("CARGO_PKG_VERSION_MAJOR")) << 16)
        | (part(env!("CARGO_PKG_VERSION_MINOR")) << 8)
        | part(env!("CARGO_PKG_VERSION_PATCH"));
    (hash | vendor).to_le_bytes()
}

/// PROTOCOL_VERSION: deprecated in the spec (2025), still requested by older ground stations.
#[allow(deprecated)]
pub fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: [0; 8],
    })
}

/// The modes the vehicle offers, by name (standard-modes protocol, AVAILABLE_MODES), so a
/// ground station lists "Neural Control" beside PX4's own modes.
pub fn available_modes() -> Vec<MavMessage> {
    let n = FlightMode::ALL.len() as u8;
    FlightMode::ALL
        .iter()
        .enumerate()
        .map(|(i, m)| {
            MavMessage::AVAILABLE_MODES(AVAILABLE_MODES_DATA {
                custom_mode: m.custom_mode(),
                properties: m.properties(),
                number_modes: n,
                mode_index: i as u8 + 1,
                standard_mode: m.standard_mode(),
                mode_name: m.name().into(),
            })
        })
        .collect()
}

pub fn current_mode(mode: FlightMode) -> MavMessage {
    MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
        custom_mode: mode.custom_mode(),
        intended_custom_mode: mode.custom_mode(),
        standard_mode: mode.standard_mode(),
    })
}

/// The set of modes never changes: sequence 0 forever.
pub fn available_modes_monitor() -> MavMessage {
    MavMessage::AVAILABLE_MODES_MONITOR(AVAILABLE_MODES_MONITOR_DATA { seq: 0 })
}

/// STATUSTEXT of `text`, numbered `id`, in chunks of the field's 50 bytes as PX4 sends a long
/// text (`src/modules/mavlink/streams/STATUSTEXT.hpp`: `chunk_seq` from 0, a last chunk shorter
/// than 50 bytes padded with NULs ends the text; a text of exactly 50 n bytes ends with a full
/// chunk). Chunks are cut at character boundaries, so each is valid UTF-8.
pub fn statustext(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    const CHUNK: usize = 50;
    let mut out = Vec::new();
    let mut rest = text;
    loop {
        let mut n = rest.len().min(CHUNK);
        while !rest.is_char_boundary(n) {
            n -= 1;
        }
        let (chunk, tail) = rest.split_at(n);
        out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: chunk.into(),
            id,
            chunk_seq: out.len().min(255) as u8,
        }));
        rest = tail;
        if rest.is_empty() || out.len() == 256 {
            return out;
        }
    }
}

/// HIL_STATE_QUATERNION of the policy link (units of the MAVLink definition: degE7, mm,
/// cm/s, mG; attitude body FRD -> NED).
pub fn hil_state_quaternion(v: &View<'_>, time_us: u64) -> MavMessage {
    MavMessage::HIL_STATE_QUATERNION(policy_wire::state::encode(
        &v.origin(),
        &wire_state(v.state(), &v.specific_force_frd(), time_us),
    ))
}

/// The physics state as the policy link carries it.
pub fn wire_state(s: &State, specific_force_frd: &Vector3<f64>, time_us: u64) -> VehicleState {
    let q = s.att;
    VehicleState {
        time_us,
        q_wxyz: [q.w, q.i, q.j, q.k],
        omega_frd_rad_s: s.omega_frd_rad_s.into(),
        pos_ned_m: s.pos_ned_m.into(),
        vel_ned_m_s: s.vel_ned_m_s.into(),
        specific_force_frd_m_s2: (*specific_force_frd).into(),
    }
}

/// HIL_SENSOR beside each state (the policy link's raw sensors).
pub fn hil_sensor(time_us: u64, imu: &ImuSample, baro: &BaroSample) -> MavMessage {
    MavMessage::HIL_SENSOR(policy_wire::sensor::encode(&SensorSample {
        time_us,
        accel_frd_m_s2: imu.accel_frd_m_s2.into(),
        gyro_frd_rad_s: imu.gyro_frd_rad_s.into(),
        mag_frd_gauss: imu.mag_frd_gauss.into(),
        abs_pressure_pa: baro.abs_pressure_pa,
        pressure_alt_m: baro.pressure_alt_m,
        temperature_c: baro.temperature_c,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_follow_their_intervals_and_can_be_changed() {
        let mut s = Streams::px4_normal();
        let first = s.due(0);
        assert!(first.contains(&HEARTBEAT_DATA::ID));
        assert!(s.due(500_000).is_empty() || !s.due(500_000).contains(&HEARTBEAT_DATA::ID));
        assert!(s.due(1_000_000).contains(&HEARTBEAT_DATA::ID));
        // 50 Hz attitude.
        assert!(s.set_interval(ATTITUDE_DATA::ID, 20_000.0));
        let mut n = 0;
        for t in (1_000_000..2_000_000).step_by(1000) {
            n += s
                .due(t)
                .iter()
                .filter(|&&id| id == ATTITUDE_DATA::ID)
                .count();
        }
        assert!((49..=51).contains(&n), "{n}");
        // Off, then default again.
        assert!(s.set_interval(ATTITUDE_DATA::ID, -1.0));
        assert!(!s.due(3_000_000).contains(&ATTITUDE_DATA::ID));
        assert!(s.set_interval(ATTITUDE_DATA::ID, 0.0));
        assert!(s.due(4_000_000).contains(&ATTITUDE_DATA::ID));
        assert!(!s.set_interval(12345, 1000.0));
    }

    #[test]
    fn the_dialect_defaults_of_bitmasks_are_not_empty_so_they_are_spelled_out() {
        // Why sys_status and battery_status set these fields: the defaults report a recovery
        // system and a deep-discharge fault.
        assert!(
            !SYS_STATUS_DATA::default()
                .onboard_control_sensors_present_extended
                .is_empty()
        );
        assert!(!BATTERY_STATUS_DATA::default().fault_bitmask.is_empty());
    }

    #[test]
    fn a_long_statustext_goes_in_numbered_chunks() {
        let text = |m: &MavMessage| match m {
            MavMessage::STATUSTEXT(t) => {
                (t.text.to_str().unwrap_or("").to_string(), t.id, t.chunk_seq)
            }
            _ => unreachable!(),
        };
        let short = statustext(MavSeverity::MAV_SEVERITY_INFO, "Armed", 7);
        assert_eq!(
            short.iter().map(text).collect::<Vec<_>>(),
            [("Armed".to_string(), 7, 0)]
        );
        let long =
            "Switching to Offboard denied: no steady policy command stream, and more besides";
        let chunks = statustext(MavSeverity::MAV_SEVERITY_CRITICAL, long, 8);
        let got: Vec<_> = chunks.iter().map(text).collect();
        assert_eq!(got.len(), 2);
        assert_eq!((got[0].1, got[0].2, got[1].1, got[1].2), (8, 0, 8, 1));
        assert_eq!(got[0].0.len(), 50);
        assert_eq!(format!("{}{}", got[0].0, got[1].0), long);
        // Multi-byte characters are never split.
        let wide = "é".repeat(40);
        let parts: Vec<_> = statustext(MavSeverity::MAV_SEVERITY_INFO, &wide, 1)
            .iter()
            .map(text)
            .collect();
        assert_eq!(parts.iter().map(|p| p.0.as_str()).collect::<String>(), wide);
    }
}
