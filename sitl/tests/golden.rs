//! Golden-digest determinism test (rapier's habit, STYLE.md "Tests"): one whole lockstep flight
//! of a sans-IO [`Vehicle`] hashes to a fixed value. It is the flight of
//! `sitl --lockstep --default-mission --auto-start` (open world, seed 1, no autopilot: the
//! vehicle's own cascaded controller flies every gate), driven as `sitl::driver` drives it but
//! with a wall clock made by hand, plus a ground station that sends its heartbeat and asks for
//! the parameters and the mission (so the protocol code is in the digest too).
//!
//! A second flight has a scripted autopilot on the policy link (lockstep, `--wait-for-policy`):
//! it answers every state with equal rotor commands that hold a height, so the policy link's
//! handshake, takeover and commands are in that digest.
//!
//! The digest covers the physical state after every step (every f64's bits) and every byte the
//! vehicle transmits, on either link. A refactoring that keeps behaviour bit-for-bit keeps the
//! digest; if a change of behaviour is intended, record the new value with the reason.

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkVersion, Message, write_v2_msg};
use mission::{PX4_SITL_HOME, World, WorldKind};
use sitl::physics::{DEFAULT_PRESET, Preset, State};
use sitl::vehicle::{Config, Link, Vehicle};

/// FNV-1a, 64 bit (Fowler, Noll, Vo; the offset basis and prime of the IETF draft
/// draft-eastlake-fnv): fixed, tiny, and no crate.
struct Fnv1a(u64);

impl Fnv1a {
    const OFFSET_BASIS: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;

    fn new() -> Fnv1a {
        Fnv1a(Self::OFFSET_BASIS)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= u64::from(x);
            self.0 = self.0.wrapping_mul(Self::PRIME);
        }
    }
    fn f64(&mut self, x: f64) {
        self.bytes(&x.to_bits().to_le_bytes());
    }
    fn state(&mut self, s: &State) {
        for x in s.pos_ned_m.iter().chain(s.vel_ned_m_s.iter()) {
            self.f64(*x);
        }
        for x in s.att.coords.iter().chain(s.omega_frd_rad_s.iter()) {
            self.f64(*x);
        }
        for x in s.rotor_speed_rad_s {
            self.f64(x);
        }
        self.bytes(&[u8::from(s.on_ground)]);
        self.f64(s.touchdown_speed_m_s);
    }
}

const GCS_SYS: u8 = 255;
const GCS_COMP: u8 = 190;

/// The scripted autopilot's ids (MAV_COMP_ID_ONBOARD_COMPUTER).
const POLICY_SYS: u8 = 1;
const POLICY_COMP: u8 = 191;

fn gcs_frame(seq: u8, msg: &MavMessage) -> Vec<u8> {
    frame(GCS_SYS, GCS_COMP, seq, msg)
}

fn frame(sys: u8, comp: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let h = MavHeader {
        system_id: u32::from(sys),
        component_id: comp,
        sequence: seq,
    };
    let mut b = Vec::new();
    write_v2_msg(&mut b, h, msg).unwrap();
    b
}

fn heartbeat_gcs() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// The vehicle `sitl --lockstep --default-mission --auto-start` builds (`build` in the binary).
fn vehicle() -> Vehicle {
    let world = World::generate(WorldKind::Open, 1);
    let mission = world.default_mission().unwrap();
    let pad = sitl::fleet::start_positions(&world, 1).unwrap()[0];
    let mut c = Config::new(
        1,
        Preset::load(DEFAULT_PRESET).unwrap(),
        world,
        PX4_SITL_HOME,
    );
    c.start_ned_m = pad;
    c.seed = 1000;
    c.mission = Some(mission);
    c.lockstep = true;
    let mut v = Vehicle::new(c);
    v.arm_and_start_mission().unwrap();
    v
}

/// Flies the mission to its end (at most 300 s of simulation) and returns the digest, the
/// steps and the gates passed.
fn fly() -> (u64, u64, u64) {
    let mut v = vehicle();
    let mut h = Fnv1a::new();
    let mut seq = 0u8;
    let mut send = |v: &mut Vehicle, wall_us: u64, msg: MavMessage| {
        let raws = v.handle_datagram(Link::Gcs, wall_us, &gcs_frame(seq, &msg));
        seq = seq.wrapping_add(1);
        assert_eq!(raws.len(), 1);
    };
    let drain = |v: &mut Vehicle, h: &mut Fnv1a| {
        while let Some((link, bytes)) = v.poll_transmit() {
            h.bytes(&[link as u8]);
            h.bytes(&(bytes.len() as u32).to_le_bytes());
            h.bytes(&bytes);
        }
    };
    drain(&mut v, &mut h);
    while v.sim_us() < 300_000_000 && !v.finished() {
        // Lockstep without an autopilot: the driver steps whenever `can_step` lets it.
        let wall_us = v.sim_us();
        assert!(v.can_step(wall_us));
        v.step();
        h.state(v.state());
        let wall_us = v.sim_us();
        if wall_us.is_multiple_of(1_000_000) {
            send(&mut v, wall_us, heartbeat_gcs());
        }
        if wall_us == 1_500_000 {
            let m = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            });
            send(&mut v, wall_us, m);
        }
        if wall_us == 2_500_000 {
            let m = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            });
            send(&mut v, wall_us, m);
        }
        v.handle_wall_time(wall_us);
        drain(&mut v, &mut h);
    }
    let s = v.stats();
    (h.0, s.steps, s.gates_passed)
}

/// The one MAVLink 2 frame of a datagram the vehicle sent, decoded (its trailing zeros
/// restored).
fn decode(bytes: &[u8]) -> MavMessage {
    let len = usize::from(bytes[1]);
    let id = u32::from(bytes[7]) | u32::from(bytes[8]) << 8 | u32::from(bytes[9]) << 16;
    let mut payload = bytes[10..10 + len].to_vec();
    payload.resize(255, 0);
    MavMessage::parse(MavlinkVersion::V2, id, &payload).unwrap()
}

/// The scripted autopilot's answer to a state: all four rotors alike (no torque, so the
/// vehicle stays level), hover thrust plus a PD term holding 3 m above home.
fn policy_answer(s: &HIL_STATE_QUATERNION_DATA, hover: f64) -> MavMessage {
    let height_m = f64::from(s.alt) * 1e-3 - PX4_SITL_HOME.alt_m;
    let climb_m_s = -f64::from(s.vz) * 1e-2;
    let u = (hover + 0.05 * (3.0 - height_m) - 0.05 * climb_m_s).clamp(0.0, 1.0) as f32;
    let mut controls = [0.0; 16];
    controls[..4].fill(u);
    MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
        time_usec: s.time_usec,
        controls,
        mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
    })
}

/// Flies 30 s of the default mission in lockstep with the scripted autopilot: the own
/// controller climbs, then the policy holds its height. Returns the digest, the steps and
/// the steps flown by the policy.
fn fly_with_policy() -> (u64, u64, u64) {
    let world = World::generate(WorldKind::Open, 1);
    let mission = world.default_mission().unwrap();
    let pad = sitl::fleet::start_positions(&world, 1).unwrap()[0];
    let preset = Preset::load(DEFAULT_PRESET).unwrap();
    let hover = preset.hover_command();
    let mut c = Config::new(1, preset, world, PX4_SITL_HOME);
    c.start_ned_m = pad;
    c.seed = 1000;
    c.mission = Some(mission);
    c.lockstep = true;
    c.wait_for_policy = true;
    let mut v = Vehicle::new(c);
    v.arm_and_start_mission().unwrap();
    let mut h = Fnv1a::new();
    let mut seq = 0u8;
    let mut to_vehicle = |v: &mut Vehicle, wall_us: u64, msg: MavMessage| {
        v.handle_datagram(
            Link::Policy,
            wall_us,
            &frame(POLICY_SYS, POLICY_COMP, seq, &msg),
        );
        seq = seq.wrapping_add(1);
    };
    let mut answers = Vec::new();
    let mut next_heartbeat_us = 0;
    for _ in 0..200_000 {
        if v.sim_us() >= 30_000_000 || v.finished() {
            break;
        }
        let wall_us = v.sim_us();
        if wall_us >= next_heartbeat_us {
            next_heartbeat_us = wall_us + 1_000_000;
            let hb = MavMessage::HEARTBEAT(policy_wire::heartbeat::autopilot());
            to_vehicle(&mut v, wall_us, hb);
        }
        for a in answers.drain(..) {
            to_vehicle(&mut v, wall_us, a);
        }
        if v.can_step(wall_us) {
            v.step();
            h.state(v.state());
        }
        let wall_us = v.sim_us();
        v.handle_wall_time(wall_us);
        while let Some((link, bytes)) = v.poll_transmit() {
            h.bytes(&[link as u8]);
            h.bytes(&(bytes.len() as u32).to_le_bytes());
            h.bytes(&bytes);
            if link == Link::Policy
                && let MavMessage::HIL_STATE_QUATERNION(s) = decode(&bytes)
            {
                answers.push(policy_answer(&s, hover));
            }
        }
    }
    let s = v.stats();
    (h.0, s.steps, s.steps_flown_by_policy)
}

/// Recorded from the code before the vehicle's split (issue 14): 0x8d4e_1db8_3f66_2e33, kept by
/// the split. Issue 15 then changed the bytes of some messages and nothing else (the same
/// steps, the same gates): the int32 PARAM_VALUEs bytewise, SYS_STATUS's GEOFENCE bit, every
/// STATUSTEXT numbered (`id`) as PX4 numbers them, SYS_STATUS's extended bits and
/// BATTERY_STATUS's fault bits empty instead of the dialect's defaults (0x4221_82f5_58bb_202c).
/// Then the parameter list the ground station downloads grew by QGroundControl's setup-page
/// parameters (186 instead of 55) and COM_DL_LOSS_T became an int32 as on PX4: the same steps,
/// the same gates (0x89fc_6133_6a61_22df). Then the list is paced (`param_list`, issue 16's
/// amplification): the same PARAM_VALUEs, sent over 0.2 s instead of at once; the same steps,
/// the same gates (0x57f4_ac25_dd3c_b2dc). The geofence (issue 15, item 3) then added six parameters (GF_PREDICT and the
/// MPC_ACC_* / MPC_JERK_AUTO limits of its braking distance): the PARAM_VALUEs' count and indices
/// changed, nothing else (0x5455_c4fd_c471_0b22). Orbit (DO_ORBIT, issue 15 item 9) added two
/// parameters (MC_ORBIT_RAD_MAX, MC_ORBIT_YAW_MOD) and a mode to the mode list: the same steps,
/// the same gates (0x1d64_c0c3_0a17_67ed, 49,142 steps). Issue 17's battery sag (the rotors
/// slow with the pack's loaded voltage below 3.7 V per cell: at full throttle, 45 A through
/// 40 mOhm) made the full-throttle climbs a little weaker: the mission takes 103 steps (0.1 s)
/// longer, the same 11 gates (0x0b9c_38ce_5535_09d1). The airframe description of the policy
/// handshake (issue 17: SIH_* and SIM_GZ_EC_MIN/MAX1..4, read-only) added eighteen parameters:
/// the PARAM_VALUEs' count and indices changed, nothing else; the same steps, the same gates (0xa69d_35f8_b142_394f, 49,245 steps). The estimator (issue 17) then put
/// sensor noise into the flight: the own controller, the navigator, the land detector and the
/// telemetry read the estimate fused from noisy, biased, delayed sensors instead of the true
/// state, so the flight itself changed: 49,102 steps, the same 11 gates
/// (0xe640_8fe6_3ffc_2d11). The sensors then drew their normals by the ziggurat instead of
/// Box-Muller (issue 19: `sincos` was 10 % of a 255-vehicle fleet's time): the same
/// distribution, other values, so another noisy flight: 49,422 steps, the same 11 gates.
const GOLDEN: (u64, u64, u64) = (0xc993_df9f_a7ba_a057, 49_422, 11);

#[test]
fn lockstep_default_mission_flight_hashes_to_the_golden_digest() {
    let got = fly();
    eprintln!("digest {:#018x}, {} steps, {} gates", got.0, got.1, got.2);
    assert!(got.2 > 0, "no gate passed");
    assert_eq!(got, GOLDEN, "digest {:#018x}", got.0);
}

/// Recorded from the code before the vehicle's split (issue 14), commit 7a2ff26:
/// 0xd7b3_b98a_81a4_9dce, kept by the split; issue 15's message changes (see [`GOLDEN`]) changed
/// bytes only: the same steps, flown by the policy (0xec1a_1120_dac9_87b4, 27,847 by the policy).
/// Issue 17's battery sag slowed the own controller's full-throttle take-off: the policy takes
/// over 8 steps later (0x2a23_c0ba_66d7_6fc5). The estimator (issue 17): HIL_STATE_QUATERNION carries
/// the estimate and the own controller flies the climb on it: the policy takes over 32 steps later
/// (0x2e1e_fee7_8079_471f). The sensors' ziggurat normals (see [`GOLDEN`]): another noisy
/// climb, the policy takes over 104 steps later.
const GOLDEN_POLICY: (u64, u64, u64) = (0xd4f5_f27b_bde7_22f2, 30_000, 27_703);

#[test]
fn lockstep_policy_flight_hashes_to_the_golden_digest() {
    let got = fly_with_policy();
    eprintln!(
        "digest {:#018x}, {} steps, {} by the policy",
        got.0, got.1, got.2
    );
    assert!(got.2 > 0, "the policy never flew");
    assert_eq!(got, GOLDEN_POLICY, "digest {:#018x}", got.0);
}

#[test]
fn the_flight_is_deterministic() {
    assert_eq!(fly(), fly());
}
