//! Golden-digest determinism test (rapier's habit, STYLE.md "Tests"): one whole lockstep flight
//! of a sans-IO [`Vehicle`] hashes to a fixed value. It is the flight of
//! `sitl --lockstep --default-mission --auto-start` (open world, seed 1, no autopilot: the
//! vehicle's own cascaded controller flies every gate), driven as `sitl::driver` drives it but
//! with a wall clock made by hand, plus a ground station that sends its heartbeat and asks for
//! the parameters and the mission (so the protocol code is in the digest too).
//!
//! The digest covers the physical state after every step (every f64's bits) and every byte the
//! vehicle transmits, on either link. A refactoring that keeps behaviour bit-for-bit keeps the
//! digest; if a change of behaviour is intended, record the new value with the reason.

use mavlink::dialects::common::*;
use mavlink::{MavHeader, write_v2_msg};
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

fn gcs_frame(seq: u8, msg: &MavMessage) -> Vec<u8> {
    let h = MavHeader {
        system_id: u32::from(GCS_SYS),
        component_id: GCS_COMP,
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

/// Recorded from the code before the vehicle's split (issue 14), commit of this test.
const GOLDEN: (u64, u64, u64) = (0x8d4e_1db8_3f66_2e33, 49_142, 11);

#[test]
fn lockstep_default_mission_flight_hashes_to_the_golden_digest() {
    let got = fly();
    eprintln!("digest {:#018x}, {} steps, {} gates", got.0, got.1, got.2);
    assert!(got.2 > 0, "no gate passed");
    assert_eq!(got, GOLDEN, "digest {:#018x}", got.0);
}

#[test]
fn the_flight_is_deterministic() {
    assert_eq!(fly(), fly());
}
