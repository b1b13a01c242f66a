use super::*;
use crate::wire::{WireCounts, decode_datagram};
use mission::{MissionServer, World, WorldKind};

const VEHICLE: SocketAddr =
    SocketAddr::new(std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), 18570);

fn px4_heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: if armed {
            MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        } else {
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        },
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn frame(sysid: u8, msg: &MavMessage) -> Vec<u8> {
    encode_v2(sysid, 1, 0, msg)
}

/// Everything the station sent, decoded.
fn sent(st: &mut Station) -> Vec<MavMessage> {
    let mut out = Vec::new();
    while let Some((_, _, b)) = st.poll_transmit() {
        out.extend(
            decode_datagram(&b, &mut WireCounts::default())
                .into_iter()
                .map(|f| {
                    assert_eq!((f.sysid, f.compid), (OWN_SYSID, OWN_COMPID));
                    f.msg
                }),
        );
    }
    out
}

fn ack(sysid: u8) -> Vec<u8> {
    frame(
        sysid,
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            result: MavResult::MAV_RESULT_ACCEPTED,
            target_system: OWN_SYSID,
            target_component: OWN_COMPID,
            ..Default::default()
        }),
    )
}

#[test]
fn a_new_vehicle_is_asked_for_each_stream_in_turn_and_at_30_hz_or_more() {
    let mut st = Station::new();
    st.handle_datagram(0, 0, VEHICLE, &frame(1, &px4_heartbeat(0, false)));
    let mut asked = Vec::new();
    for step in 0..10u64 {
        for m in sent(&mut st) {
            if let MavMessage::COMMAND_LONG(c) = m {
                assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
                assert_eq!((c.target_system, c.target_component), (1, 1));
                asked.push((c.param1 as u32, 1.0e6 / c.param2 as f64));
            }
        }
        st.handle_datagram(step * 10, 0, VEHICLE, &ack(1));
        st.handle_timeout(step * 10 + 5);
    }
    let ids: Vec<u32> = asked.iter().map(|a| a.0).collect();
    assert_eq!(
        ids,
        STREAMS.iter().map(|s| s.0).collect::<Vec<_>>(),
        "one at a time, each once"
    );
    for (id, hz) in asked {
        if id == LOCAL_POSITION_NED_DATA::ID || id == ATTITUDE_QUATERNION_DATA::ID {
            assert!(hz >= 30.0, "message {id} at {hz} Hz");
        }
    }
    assert_eq!(st.counts.streams_refused, 0);
}

#[test]
fn an_unanswered_stream_request_is_sent_three_times_then_counted_as_refused() {
    let mut st = Station::new();
    st.handle_datagram(0, 0, VEHICLE, &frame(1, &px4_heartbeat(0, false)));
    let mut n = 0;
    for t in (0..20_000u64).step_by(100) {
        st.handle_timeout(t);
        n += sent(&mut st)
            .iter()
            .filter(|m| matches!(m, MavMessage::COMMAND_LONG(c) if c.param1 as u32 == STREAMS[0].0))
            .count();
    }
    assert_eq!(n, COMMAND_TRIES as usize);
    assert_eq!(st.counts.streams_refused, STREAMS.len() as u64);
}

#[test]
fn the_mission_is_downloaded_from_a_vehicle_and_its_gates_and_current_gate_follow() {
    // The vehicle side: the mission crate's own server, holding the open world's mission.
    let mission = World::generate(WorldKind::Open, 1)
        .default_mission()
        .unwrap();
    let items = mission::mission_to_items(&mission);
    let mut server = MissionServer::new(1, 1);
    server.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone());
    let mut st = Station::new();
    let mut now = 0u64;
    st.handle_datagram(now, 0, VEHICLE, &frame(1, &px4_heartbeat(0, false)));
    let home = MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: (mission.home.lat_deg * 1e7).round() as i32,
        longitude: (mission.home.lon_deg * 1e7).round() as i32,
        altitude: (mission.home.alt_m * 1e3).round() as i32,
        ..Default::default()
    });
    st.handle_datagram(now, 0, VEHICLE, &frame(1, &home));
    for _ in 0..500 {
        now += 5;
        for m in sent(&mut st) {
            server.handle_message(now, OWN_SYSID, OWN_COMPID, &m);
            while let Some(r) = server.poll_transmit() {
                st.handle_datagram(now, 0, VEHICLE, &frame(1, &r));
            }
        }
        st.handle_timeout(now);
    }
    assert_eq!(st.counts.missions_downloaded, 1);
    let got = st.mission().expect("gates from the download");
    assert_eq!(got.gates.len(), mission.gates.len());
    for (a, b) in got.gates.iter().zip(&mission.gates) {
        assert!(
            (a.center_ned_m - b.center_ned_m).norm() < 0.05,
            "{a:?} {b:?}"
        );
    }
    let cur = |seq| {
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq,
            total: items.len() as u16,
            ..Default::default()
        })
    };
    st.handle_datagram(now, 0, VEHICLE, &frame(1, &cur(3)));
    assert_eq!(st.vehicles[&1].current_gate(), Some(3));
    // A plan of another size on the vehicle: downloaded again.
    let before = st.counts.missions_downloaded;
    let mut shorter = cur(0);
    if let MavMessage::MISSION_CURRENT(m) = &mut shorter {
        m.total = 3;
    }
    st.handle_datagram(now, 0, VEHICLE, &frame(1, &shorter));
    assert!(st.vehicles[&1].items.is_none());
    server.set_items(
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        items[..3].to_vec(),
    );
    for _ in 0..500 {
        now += 5;
        for m in sent(&mut st) {
            server.handle_message(now, OWN_SYSID, OWN_COMPID, &m);
            while let Some(r) = server.poll_transmit() {
                st.handle_datagram(now, 0, VEHICLE, &frame(1, &r));
            }
        }
        st.handle_timeout(now);
    }
    assert_eq!(st.counts.missions_downloaded, before + 1);
    assert_eq!(st.mission().unwrap().gates.len(), 3);
}

#[test]
fn who_flies_follows_the_mode_and_the_vehicles_status_texts() {
    let mut st = Station::new();
    let text = |s: &str| {
        let mut t = [0u8; 50];
        t[..s.len()].copy_from_slice(s.as_bytes());
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_INFO,
            text: t.into(),
            ..Default::default()
        })
    };
    let mission_mode = (4u32 << 16) | (4u32 << 24);
    let neural = (4u32 << 16) | (11u32 << 24);
    st.handle_datagram(0, 0, VEHICLE, &frame(1, &px4_heartbeat(mission_mode, true)));
    assert_eq!(st.vehicles[&1].flier, Flier::Own);
    st.handle_datagram(
        1,
        0,
        VEHICLE,
        &frame(1, &text("Policy in control (autopilot link)")),
    );
    assert_eq!(st.vehicles[&1].flier, Flier::Policy);
    st.handle_datagram(2, 0, VEHICLE, &frame(1, &px4_heartbeat(mission_mode, true)));
    assert_eq!(
        st.vehicles[&1].flier,
        Flier::Policy,
        "a heartbeat in a mission keeps it"
    );
    st.handle_datagram(3, 0, VEHICLE, &frame(1, &text("Own controller in control")));
    assert_eq!(st.vehicles[&1].flier, Flier::Own);
    st.handle_datagram(4, 0, VEHICLE, &frame(1, &px4_heartbeat(neural, true)));
    assert_eq!(st.vehicles[&1].flier, Flier::Policy);
    assert_eq!(st.vehicles[&1].mode_name(), "Neural Control");
    st.handle_datagram(
        5,
        0,
        VEHICLE,
        &frame(1, &px4_heartbeat(mission_mode, false)),
    );
    assert_eq!(
        st.vehicles[&1].flier,
        Flier::Own,
        "disarmed: nobody's policy"
    );
    let hold = (4u32 << 16) | (3u32 << 24);
    st.handle_datagram(8, 0, VEHICLE, &frame(1, &px4_heartbeat(neural, true)));
    assert_eq!(st.vehicles[&1].flier, Flier::Policy);
    st.handle_datagram(9, 0, VEHICLE, &frame(1, &px4_heartbeat(hold, true)));
    assert_eq!(st.vehicles[&1].flier, Flier::Own, "out of Neural Control");
}

#[test]
fn vehicles_are_capped_ground_stations_ignored_and_garbage_counted() {
    let mut st = Station::new();
    for id in 1..=70u8 {
        st.handle_datagram(0, 0, VEHICLE, &frame(id, &px4_heartbeat(0, false)));
    }
    assert_eq!(st.vehicles.len(), MAX_VEHICLES);
    assert_eq!(st.counts.vehicles_refused, 70 - MAX_VEHICLES as u64);
    let mut gcs = px4_heartbeat(0, false);
    if let MavMessage::HEARTBEAT(h) = &mut gcs {
        h.mavtype = MavType::MAV_TYPE_GCS;
        h.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
    }
    let mut st = Station::new();
    st.handle_datagram(0, 0, VEHICLE, &frame(200, &gcs));
    assert!(
        st.vehicles.is_empty(),
        "another ground station is no vehicle"
    );
    st.handle_datagram(0, 0, VEHICLE, &frame(1, &px4_heartbeat(0, false)));
    let nan = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        x: f32::NAN,
        ..Default::default()
    });
    let huge = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        q1: 1e30,
        ..Default::default()
    });
    st.handle_datagram(1, 0, VEHICLE, &frame(1, &nan));
    st.handle_datagram(1, 0, VEHICLE, &frame(1, &huge));
    st.handle_datagram(1, 0, VEHICLE, b"\xfd\x09garbage");
    st.handle_datagram(1, 0, VEHICLE, &[]);
    assert_eq!(st.counts.bad_values, 2);
    assert!(st.vehicles[&1].pos_ned_m.is_none() && st.vehicles[&1].q.is_none());
    assert!(st.counts.wire.dropped() >= 1);
}

#[test]
fn the_trail_is_bounded_and_thinned() {
    let mut st = Station::new();
    st.handle_datagram(0, 0, VEHICLE, &frame(1, &px4_heartbeat(0, false)));
    for i in 0..(TRAIL_CAP * 3) {
        let p = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: i as f32 * 0.05, // every other sample is 0.1 m on
            ..Default::default()
        });
        st.handle_datagram(i as u64, 0, VEHICLE, &frame(1, &p));
    }
    let t = &st.vehicles[&1].trail;
    assert_eq!(t.len(), TRAIL_CAP);
    assert!((t.back().unwrap()[0] - (TRAIL_CAP * 3 - 2) as f32 * 0.05).abs() < 0.06);
}

#[test]
fn a_heartbeat_goes_to_every_vehicle_once_a_second() {
    let mut st = Station::new();
    let other: SocketAddr = "127.0.0.1:18571".parse().unwrap();
    st.handle_datagram(0, 0, VEHICLE, &frame(1, &px4_heartbeat(0, false)));
    st.handle_datagram(0, 0, other, &frame(2, &px4_heartbeat(0, false)));
    let mut beats = 0;
    for t in (0..3000u64).step_by(20) {
        st.handle_timeout(t);
        while let Some((_, _, b)) = st.poll_transmit() {
            for f in decode_datagram(&b, &mut WireCounts::default()) {
                if let MavMessage::HEARTBEAT(h) = f.msg {
                    assert_eq!(h.mavtype, MavType::MAV_TYPE_GCS);
                    beats += 1;
                }
            }
        }
    }
    assert_eq!(beats, 2 * 3, "two vehicles, three seconds");
}
