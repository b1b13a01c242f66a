//! The fuzz targets (`fuzz/`, libFuzzer on nightly) as ordinary tests on stable: each target's
//! body (`integration_tests::fuzz`) runs over its seed corpus `fuzz/corpus/NAME/*` and over
//! bounded random inputs (a fixed seed, so a failure repeats), and prints how many ran.
//! `FUZZ_INPUTS=N` sets the random inputs per target (default 20,000).

use std::path::PathBuf;

use integration_tests::fuzz::TARGETS;
use integration_tests::repo_root;

/// splitmix64: a small, fixed, seedable generator (no dependency for a test's noise).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

fn corpus(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = repo_root().join("fuzz/corpus").join(target);
    let mut out: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            let b = std::fs::read(&p).unwrap();
            (p, b)
        })
        .collect();
    out.sort();
    out
}

/// Random inputs: half fresh bytes, half a corpus entry with a few bytes changed (so the
/// random inputs also get past the first checks).
fn random_inputs(seeds: &[Vec<u8>], n: usize, seed: u64) -> impl Iterator<Item = Vec<u8>> + '_ {
    let mut r = Rng(seed);
    (0..n).map(move |k| {
        if k % 2 == 0 || seeds.is_empty() {
            let len = (r.next() % 512) as usize;
            (0..len).map(|_| r.next() as u8).collect()
        } else {
            let mut v = seeds[(r.next() as usize) % seeds.len()].clone();
            for _ in 0..1 + r.next() % 8 {
                if v.is_empty() {
                    break;
                }
                let i = (r.next() as usize) % v.len();
                match r.next() % 3 {
                    0 => v[i] = r.next() as u8,
                    1 => {
                        v.remove(i);
                    }
                    _ => v.insert(i, r.next() as u8),
                }
            }
            v
        }
    })
}

fn run(name: &str) {
    let (_, f) = TARGETS.iter().find(|(n, _)| *n == name).unwrap();
    let seeds = corpus(name);
    assert!(!seeds.is_empty(), "{name}: empty seed corpus");
    for (p, b) in &seeds {
        let r = std::panic::catch_unwind(|| f(b));
        assert!(r.is_ok(), "{name}: {} fails", p.display());
    }
    let n: usize = std::env::var("FUZZ_INPUTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000);
    let bytes: Vec<Vec<u8>> = seeds.into_iter().map(|(_, b)| b).collect();
    let mut ran = 0;
    for input in random_inputs(&bytes, n, 0x5EED ^ name.len() as u64) {
        let r = std::panic::catch_unwind(|| f(&input));
        assert!(r.is_ok(), "{name}: random input {ran} fails: {input:?}");
        ran += 1;
    }
    println!(
        "fuzz {name}: {} corpus inputs, {ran} random inputs",
        bytes.len()
    );
}

#[test]
fn fuzz_sitl_datagram() {
    run("sitl_datagram");
}

#[test]
fn fuzz_vehicle_frames() {
    run("vehicle_frames");
}

#[test]
fn fuzz_autopilot_link() {
    run("autopilot_link");
}

#[test]
fn fuzz_plan_parser() {
    run("plan_parser");
}

#[test]
fn fuzz_onnx_metadata() {
    run("onnx_metadata");
}

#[test]
fn fuzz_world_file() {
    run("world_file");
}

#[test]
fn fuzz_fleet_link() {
    run("fleet_link");
}

/// Every target has its libFuzzer file and a corpus folder.
#[test]
fn every_target_has_a_fuzz_file_and_a_corpus() {
    for (name, _) in TARGETS {
        let f = repo_root()
            .join("fuzz/fuzz_targets")
            .join(format!("{name}.rs"));
        assert!(f.exists(), "{}", f.display());
        assert!(!corpus(name).is_empty());
    }
}

/// The generated frames get past the CRC check to the handlers: the seed arms the vehicle,
/// and the policy link's seed gets the autopilot to command.
#[test]
fn the_seeds_reach_the_handlers() {
    let seed =
        std::fs::read(repo_root().join("fuzz/corpus/vehicle_frames/arm_takeoff_policy")).unwrap();
    let v = integration_tests::fuzz::vehicle_after(&seed);
    assert!(v.armed(), "{:?}", v.stats());
    assert_eq!(v.stats().gcs.crc_errors, 0);
    let seed = std::fs::read(repo_root().join("fuzz/corpus/autopilot_link/session")).unwrap();
    let link = integration_tests::fuzz::link_after(&seed);
    assert!(link.counters().ticks > 0, "{:?}", link.counters());
}

/// The fleet link's seeds get past the checksum: a step's states of three vehicles decode to
/// six messages of systems 1, 2 and 3, and the routed pair to a command for vehicle 3 and a
/// broadcast that belongs to no vehicle.
#[test]
fn the_fleet_link_seeds_decode() {
    use mavlink::Message;
    use mavlink::dialects::common::MavMessage;
    use policy_wire::{checksum, fleet};
    let owners = |name: &str| {
        let d = std::fs::read(repo_root().join("fuzz/corpus/fleet_link").join(name)).unwrap();
        let mut at = 0;
        let mut out = Vec::new();
        while let Some((len, sys, comp)) = fleet::frame_at(&d[at..]) {
            let (v, id, _, payload) = checksum::check(&d[at..at + len]).expect("a right checksum");
            let msg = MavMessage::parse(v, id, payload).expect("a message");
            out.push(fleet::system_of(sys, comp, || msg.target_system_id()));
            at += len;
        }
        assert_eq!(at, d.len(), "{name}: whole frames");
        out
    };
    let s = |x: u8| Some(x);
    assert_eq!(owners("states"), vec![s(1), s(1), s(2), s(2), s(3), s(3)]);
    assert_eq!(owners("routed"), vec![s(3), None]);
}
