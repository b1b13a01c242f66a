//! The fuzz targets' bodies, shared by `fuzz/` (libFuzzer, `cargo +nightly fuzz run NAME`) and
//! by the stable test `tests/tests/fuzz_targets.rs`, which runs each over its seed corpus
//! (`fuzz/corpus/NAME/`) and bounded random inputs. Each takes any bytes and must neither
//! panic nor hang; the properties each checks are in its docs.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, Message};

/// A target's body.
pub type Target = fn(&[u8]);

/// The targets, by name (the `fuzz/fuzz_targets/NAME.rs` files and corpus folders).
pub const TARGETS: &[(&str, Target)] = &[
    ("sitl_datagram", sitl_datagram),
    ("vehicle_frames", vehicle_frames),
    ("autopilot_link", autopilot_link),
    ("plan_parser", plan_parser),
    ("onnx_metadata", onnx_metadata),
    ("world_file", world_file),
    ("fleet_link", fleet_link),
];

/// sitl's datagram decoder (`wire::decode_datagram`): any bytes give frames and counts;
/// every frame decoded re-encodes to a frame that decodes to the same message.
pub fn sitl_datagram(data: &[u8]) {
    use sitl::vehicle::wire::{LinkStats, decode_datagram, encode_v2};
    let mut st = LinkStats::default();
    let frames = decode_datagram(data, &mut st);
    for f in frames {
        let again = encode_v2(1, 1, 0, &f.msg);
        let mut st2 = LinkStats::default();
        let back = decode_datagram(&again, &mut st2);
        assert_eq!(back.len(), 1, "a re-encoded frame decodes");
        assert_eq!(st2.crc_errors, 0);
    }
}

/// Message ids the vehicle handles on either link (sitl `vehicle::core::commands` and the
/// mission, parameter, FTP, log and offboard handlers): most generated frames carry one of
/// these, so that the fuzzer's bytes reach the handlers instead of the CRC check.
const HANDLED_IDS: &[u32] = &[
    0, 2, 4, 11, 20, 21, 22, 23, 38, 39, 40, 41, 43, 44, 45, 47, 51, 66, 69, 70, 73, 75, 76, 82,
    84, 86, 93, 110, 111, 117, 119, 121, 122, 256, 300,
];

/// A MAVLink 2 frame with a valid CRC for `msgid` and `payload` (truncated to 255 bytes).
pub fn frame_v2(seq: u8, sys: u8, comp: u8, msgid: u32, payload: &[u8]) -> Vec<u8> {
    let payload = &payload[..payload.len().min(255)];
    let mut f = vec![0xFD, payload.len() as u8, 0, 0, seq, sys, comp];
    f.extend_from_slice(&msgid.to_le_bytes()[..3]);
    f.extend_from_slice(payload);
    let crc = mavlink::calculate_crc(&f[1..], MavMessage::extra_crc(msgid));
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

/// A small reader of the fuzzer's bytes (0 once they run out).
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((b, rest)) => {
                self.0 = rest;
                *b
            }
            None => 0,
        }
    }
    fn take(&mut self, n: usize) -> &[u8] {
        let n = n.min(self.0.len());
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        a
    }
    fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// `Vehicle::handle_datagram` with frames of valid CRC made from the bytes: per frame a link,
/// a sender (the GCS, the vehicle's own autopilot 1/191, or any ids), a message id (mostly one
/// the vehicle handles), a payload; the vehicle steps between datagrams. At most 32 datagrams
/// and 2 s of simulation per input. Whatever arrives, no panic, and the state stays finite.
pub fn vehicle_frames(data: &[u8]) {
    vehicle_after(data);
}

/// [`vehicle_frames`]'s vehicle after the input (for the tests that check that the seeds
/// reach the handlers).
pub fn vehicle_after(data: &[u8]) -> sitl::vehicle::Vehicle {
    use sitl::physics::{Preset, SensorNoise};
    use sitl::vehicle::{Config, Link, Vehicle};
    let mut c = Config::new(
        1,
        Preset::builtin("px4_quad").expect("built-in preset"),
        mission::World::generate(mission::WorldKind::Open, 1),
        mission::PX4_SITL_HOME,
    );
    c.noise = SensorNoise::ideal();
    c.mission = mission::World::generate(mission::WorldKind::Open, 1)
        .default_mission()
        .ok();
    let mut v = Vehicle::new(c);
    let mut b = Bytes(data);
    let mut wall_us = 0u64;
    let mut datagrams = 0;
    while !b.is_empty() && datagrams < 32 {
        datagrams += 1;
        let sel = b.u8();
        let link = if sel & 1 == 0 {
            Link::Gcs
        } else {
            Link::Policy
        };
        let (sys, comp) = match (sel >> 1) & 3 {
            0 => (255, 190),
            1 => (1, 191),
            _ => (b.u8(), b.u8()),
        };
        let frames = 1 + usize::from((sel >> 3) & 3);
        let mut datagram = Vec::new();
        for k in 0..frames {
            let pick = b.u8();
            let msgid = if pick < 224 {
                HANDLED_IDS[usize::from(pick) % HANDLED_IDS.len()]
            } else {
                u32::from(b.u8()) | (u32::from(b.u8()) << 8)
            };
            let len = usize::from(b.u8());
            let payload = b.take(len).to_vec();
            datagram.extend(frame_v2(k as u8, sys, comp, msgid, &payload));
        }
        v.handle_datagram(link, wall_us, &datagram);
        // Up to 64 ms of simulation between datagrams.
        let steps = usize::from(b.u8() & 63);
        for _ in 0..steps {
            v.step();
            wall_us = v.sim_us();
            v.handle_wall_time(wall_us);
        }
        while v.poll_transmit().is_some() {}
        let s = v.state();
        assert!(
            s.pos_ned_m.iter().all(|x| x.is_finite()),
            "position not finite after datagram {datagrams}"
        );
    }
    v
}

/// The autopilot's policy link (`PolicyLink::handle_message`, `handle_timeout`, `tick`):
/// messages parsed from the bytes (any id, any payload, from the vehicle or another system)
/// and ticks in between, at most 64 messages per input. Every command it sends has finite
/// rotor commands in [0, 1] (or is a release).
pub fn autopilot_link(data: &[u8]) {
    link_after(data);
}

/// [`autopilot_link`]'s link after the input.
pub fn link_after(data: &[u8]) -> autopilot::link::PolicyLink {
    use autopilot::link::{LinkConfig, PolicyLink};
    struct Echo;
    impl autopilot::link::Actor for Echo {
        fn act(
            &mut self,
            obs: &[f32],
        ) -> Result<[f32; autopilot::contract::ACT_DIM], autopilot::runtime::RuntimeError> {
            // The observation's first components as the action: whatever reached it.
            let mut a = [0.0; autopilot::contract::ACT_DIM];
            a.copy_from_slice(&obs[..autopilot::contract::ACT_DIM]);
            Ok(a)
        }
    }
    let mut link = PolicyLink::new(LinkConfig {
        sysid: 1,
        rate_hz: 100.0,
        lockstep: data.first().is_some_and(|b| b & 1 == 1),
        policy_name: "fuzz.onnx".into(),
        // Bit 1: the handshake runs too (its PARAM_VALUE / MESSAGE_INTERVAL decoding).
        expect: data
            .first()
            .is_some_and(|b| b & 2 == 2)
            .then(|| autopilot::contract::ModelMetadata::new("px4_quad", 100.0, 150.0, 1000.0)),
        allow_mismatch: false,
        obs_stack: 1,
    });
    let mut b = Bytes(data);
    let mut now_ms = 0u64;
    let check = |m: &MavMessage| {
        if let MavMessage::HIL_ACTUATOR_CONTROLS(c) = m
            && !policy_wire::actuator::is_release(c)
        {
            for x in &c.controls[..4] {
                assert!((0.0..=1.0).contains(x), "motor command {x}");
            }
        }
    };
    for _ in 0..64 {
        if b.is_empty() {
            break;
        }
        let sel = b.u8();
        let header = MavHeader {
            system_id: if sel & 1 == 0 { 1 } else { b.u8().into() },
            component_id: if sel & 2 == 0 { 1 } else { b.u8() },
            sequence: b.u8(),
        };
        let pick = b.u8();
        let msgid = match pick % 8 {
            0 => 0,
            1 => 115,
            2 => 242,
            3 => 42,
            4 => 44,
            5 => 73,
            6 => 77,
            _ => u32::from(b.u8()) | (u32::from(b.u8()) << 8),
        };
        let len = usize::from(b.u8());
        let payload = b.take(len).to_vec();
        if let Ok(msg) = MavMessage::parse(mavlink::MavlinkVersion::V2, msgid, &payload) {
            link.handle_message(now_ms, &header, &msg);
        }
        now_ms += u64::from(b.u8());
        link.handle_timeout(now_ms);
        if let Some(out) = link.tick(now_ms, &mut Echo) {
            check(&MavMessage::HIL_ACTUATOR_CONTROLS(out.command));
        }
        while let Some(m) = link.poll_transmit() {
            check(&m);
        }
    }
    link
}

/// The `.plan` parser (`mission::Plan::parse`): an error or a plan; a plan gives a mission,
/// writes, and reads back to the same bytes.
pub fn plan_parser(data: &[u8]) {
    use mission::plan::Plan;
    if let Ok(plan) = Plan::parse(data, "fuzz.plan") {
        let m = plan
            .mission("fuzz.plan")
            .expect("a parsed plan gives a mission");
        let text = plan.to_json();
        let again = Plan::parse(text.as_bytes(), "fuzz.plan").expect("a written plan reads back");
        assert_eq!(again.to_json(), text);
        assert_eq!(
            again.mission("fuzz.plan").map(|x| x.gates.len()),
            Ok(m.gates.len())
        );
    }
}

/// The ONNX model's metadata reader (`ModelMetadata::from_props`): the bytes as `key=value`
/// lines (an ONNX model's `metadata_props`); an error or metadata that validates and writes
/// back to properties that read to the same metadata.
pub fn onnx_metadata(data: &[u8]) {
    use autopilot::contract::metadata::ModelMetadata;
    let text = String::from_utf8_lossy(data);
    let props: Vec<(String, String)> = text
        .lines()
        .take(256)
        .map(|l| match l.split_once('=') {
            Some((k, v)) => (k.to_string(), v.to_string()),
            None => (l.to_string(), String::new()),
        })
        .collect();
    if let Ok(m) = ModelMetadata::from_props(props) {
        m.validate().expect("read metadata validates");
        let again = ModelMetadata::from_props(m.to_props()).expect("written metadata reads");
        assert_eq!(again.to_props(), m.to_props());
    }
}

/// The world-file parser (`mission::WorldFile::parse`): an error or a world that writes and
/// reads back identical.
pub fn world_file(data: &[u8]) {
    use mission::world_file::WorldFile;
    if let Ok(world) = WorldFile::parse(data, "fuzz.world.json") {
        let text = WorldFile::to_json(&world);
        let again = WorldFile::parse(text.as_bytes(), "fuzz.world.json").expect("reads back");
        assert_eq!(again, world);
    }
}

/// A datagram of the shared fleet link as both ends cut it (`policy_wire::fleet`, the
/// readers of `sitl --fleet-port` and `autopilot --shared-link`): the frames `frame_at` finds
/// lie back to back from the start, within the datagram; a frame the checksum accepts either
/// decodes or is refused, never panics; one that decodes is owned by one system or by none
/// (`system_of`), and re-encoded (`checksum::encode_v2`) checks and decodes to the same message.
pub fn fleet_link(data: &[u8]) {
    use policy_wire::{checksum, fleet};
    let mut at = 0;
    while let Some((len, sys, comp)) = fleet::frame_at(&data[at..]) {
        assert!(
            len > 0 && at + len <= data.len(),
            "a frame within the datagram"
        );
        let frame = &data[at..at + len];
        assert_eq!(
            (frame[if frame[0] == 0xFD { 5 } else { 3 }], len),
            (sys, len)
        );
        at += len;
        let Some((version, id, seq, payload)) = checksum::check(frame) else {
            continue;
        };
        let Ok(msg) = MavMessage::parse(version, id, payload) else {
            continue;
        };
        let owner = fleet::system_of(sys, comp, || msg.target_system_id());
        assert!(owner != Some(0), "a broadcast belongs to no vehicle");
        let mut out = [0u8; checksum::MAX_V2_FRAME];
        let n = checksum::encode_v2(&mut out, sys, comp, seq, &msg);
        let (v2, id2, seq2, payload2) = checksum::check(&out[..n]).expect("re-encoded checks");
        assert_eq!((id2, seq2), (id, seq));
        let again = MavMessage::parse(v2, id2, payload2).expect("re-encoded decodes");
        assert_eq!(again, msg);
    }
    assert!(at <= data.len());
}
