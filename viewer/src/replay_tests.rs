use super::*;
use crate::wire::encode_v2;
use mavlink::dialects::common::*;

fn record(t_us: u64, sysid: u8, msg: &MavMessage, out: &mut Vec<u8>) {
    out.extend(t_us.to_be_bytes());
    out.extend(encode_v2(sysid, 1, 0, msg));
}

/// A small log: a heartbeat, then 100 poses 20 ms apart along north.
fn log() -> Vec<u8> {
    let mut b = Vec::new();
    let t0 = 1_700_000_000_000_000u64;
    record(
        t0,
        1,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..Default::default()
        }),
        &mut b,
    );
    for i in 0..100u64 {
        let t = t0 + i * 20_000;
        record(
            t,
            1,
            &MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                q1: 1.0,
                ..Default::default()
            }),
            &mut b,
        );
        record(
            t,
            1,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                x: i as f32,
                z: -5.0,
                ..Default::default()
            }),
            &mut b,
        );
    }
    b
}

#[test]
fn a_log_becomes_one_track_at_most_50_hz() {
    let r = parse_tlog(&log(), "t.tlog", None, None).unwrap();
    assert_eq!(r.runs.len(), 1);
    let tr = &r.runs[0].vehicles[0];
    assert_eq!(tr.id, 1);
    assert!((99..=101).contains(&tr.len()), "{}", tr.len());
    assert_eq!(tr.p.len(), 3 * tr.len());
    assert_eq!(tr.q.len(), 4 * tr.len());
    assert!((r.runs[0].duration_s - 1.98).abs() < 0.01);
    assert_eq!(r.bad_records, 0);
}

#[test]
fn the_vehicle_clock_gives_the_simulated_time_of_a_faster_than_real_time_flight() {
    // 100 poses 20 ms apart in the log, 100 ms apart on the vehicle's clock (5x real time).
    let mut b = Vec::new();
    let t0 = 1_700_000_000_000_000u64;
    record(
        t0,
        1,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..Default::default()
        }),
        &mut b,
    );
    for i in 0..100u32 {
        let t = t0 + i as u64 * 20_000;
        let boot = 5000 + i * 100;
        record(
            t,
            1,
            &MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: boot,
                q1: 1.0,
                ..Default::default()
            }),
            &mut b,
        );
        record(
            t,
            1,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: boot,
                x: i as f32,
                ..Default::default()
            }),
            &mut b,
        );
    }
    let log = parse_tlog_with(&b, "t.tlog", None, None, Clock::Log).unwrap();
    let veh = parse_tlog_with(&b, "t.tlog", None, None, Clock::Vehicle).unwrap();
    assert!((log.runs[0].duration_s - 1.98).abs() < 0.01);
    assert!(
        (veh.runs[0].duration_s - 9.9).abs() < 0.01,
        "{}",
        veh.runs[0].duration_s
    );
    assert_eq!(veh.runs[0].vehicles[0].len(), 100);
}

#[test]
fn a_log_cut_anywhere_or_with_any_byte_flipped_never_panics() {
    let b = log();
    for cut in 0..b.len() {
        match parse_tlog(&b[..cut], "t.tlog", None, None) {
            Ok(r) => assert!(r.runs[0].vehicles[0].len() <= 101),
            Err(e) => assert!(e.to_string().contains("t.tlog"), "{e}"),
        }
    }
    for i in (0..b.len()).step_by(7) {
        let mut x = b.clone();
        x[i] ^= 0x5a;
        if let Ok(r) = parse_tlog(&x, "t.tlog", None, None) {
            // One bad record costs at most that record and the resynchronisation.
            assert!(r.runs[0].vehicles[0].len() >= 95, "flip at {i}");
        }
    }
}

#[test]
fn garbage_and_an_empty_log_are_errors_that_say_what_was_expected() {
    for bytes in [
        &b""[..],
        b"hello, this is no telemetry log at all",
        &[0xfd; 300],
    ] {
        let e = parse_tlog(bytes, "x.tlog", None, None)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.tlog: no vehicle position"), "{e}");
    }
}

#[test]
fn a_cut_record_at_the_end_is_counted() {
    let mut b = log();
    b.extend([0u8; 5]);
    let r = parse_tlog(&b, "t.tlog", None, None).unwrap();
    assert_eq!(r.bad_records, 1);
}

fn episodes(track: &str) -> String {
    let world = mission::WorldFile::to_json(&World::generate(mission::WorldKind::Urban, 3));
    format!(
        r#"{{"format":"uav-episodes","version":1,"episodes":[{{"mission_seed":3,"outcome":"crash",
        "world":{world},
        "gates":[{{"center_ned_m":[10,0,-5],"yaw_rad":0,"pitch_rad":0,"width_m":3.5,"height_m":3}}],
        "track":{track}}}]}}"#
    )
}

#[test]
fn an_episodes_file_gives_one_run_per_episode() {
    let ok = episodes(r#"{"t":[0,0.1],"p":[0,0,-1,1,0,-1],"q":[1,0,0,0,1,0,0,0],"gate":[0,0]}"#);
    let r = parse_episodes(ok.as_bytes(), "e.json").unwrap();
    assert_eq!(r.runs.len(), 1);
    assert_eq!(r.runs[0].gates.len(), 1);
    assert!(r.runs[0].world.as_ref().unwrap().buildings.len() > 10);
    assert_eq!(r.runs[0].outcome.as_deref(), Some("crash"));
    assert_eq!(r.runs[0].vehicles[0].len(), 2);
}

#[test]
fn a_bad_episodes_file_names_the_episode_and_the_field() {
    let cases = [
        (
            episodes(r#"{"t":[0,0.1],"p":[0,0,-1],"q":[1,0,0,0,1,0,0,0],"gate":[0,0]}"#),
            "episodes[0].track",
        ),
        (
            episodes(r#"{"t":[0,"x"],"p":[0,0,-1,1,0,-1],"q":[1,0,0,0,1,0,0,0],"gate":[0,0]}"#),
            "episodes[0].track.t",
        ),
        (
            episodes(r#"{"t":[1,0],"p":[0,0,-1,1,0,-1],"q":[1,0,0,0,1,0,0,0],"gate":[0,0]}"#),
            "times go backwards",
        ),
        (
            episodes(r#"{"t":[0],"p":[0,0,-1],"q":[1,0,0,0],"gate":[0]}"#)
                .replace("\"width_m\":3.5", "\"width_m\":-1"),
            "episodes[0].gates[0]",
        ),
        (
            episodes(r#"{"t":[0],"p":[0,0,-1],"q":[1,0,0,0],"gate":[0]}"#)
                .replace("\"mission-world\"", "\"other\""),
            "format",
        ),
        (
            r#"{"format":"uav-episodes","version":2}"#.to_string(),
            "version",
        ),
        ("[1,2".to_string(), "invalid JSON"),
    ];
    for (text, needle) in cases {
        let e = parse_episodes(text.as_bytes(), "e.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("e.json") && e.contains(needle),
            "{needle}: {e}"
        );
    }
}

mod prop {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        /// Any bytes, and any log with bytes overwritten, read without a panic; what reads
        /// holds equal-length arrays.
        #[test]
        fn any_bytes_read_without_a_panic(
            junk in proptest::collection::vec(any::<u8>(), 0..3000),
            at in 0usize..5000,
            patch in proptest::collection::vec(any::<u8>(), 0..64),
        ) {
            let _ = parse_tlog(&junk, "j.tlog", None, None);
            let _ = parse_episodes(&junk, "j.json");
            let mut b = log();
            let at = at.min(b.len());
            let end = (at + patch.len()).min(b.len());
            b[at..end].copy_from_slice(&patch[..end - at]);
            if let Ok(r) = parse_tlog(&b, "p.tlog", None, None) {
                for tr in &r.runs[0].vehicles {
                    prop_assert_eq!(tr.p.len(), 3 * tr.len());
                    prop_assert_eq!(tr.q.len(), 4 * tr.len());
                    prop_assert_eq!(tr.gate.len(), tr.len());
                    prop_assert!(tr.t.windows(2).all(|w| w[1] >= w[0]));
                }
            }
        }
    }
}
