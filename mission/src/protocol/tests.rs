//! Both ends against each other over a simulated link (with losses), and the vehicle end
//! with hand-made messages.

use super::*;
use crate::items::{CMD_FENCE_CIRCLE_INCLUSION, mission_to_items};
use crate::world::{World, WorldKind};
use mavlink::dialects::common::{MavCmd, MavFrame};
use proptest::prelude::*;

const GCS: (u8, u8) = (255, 190);
const VEHICLE: (u8, u8) = (1, 1);

fn mission_items(seed: u64) -> Vec<MISSION_ITEM_INT_DATA> {
    let w = World::generate(WorldKind::Open, seed);
    mission_to_items(&w.default_mission().expect("mission"))
}

fn fence_item(seq: u16) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: 50.0,
        x: 473_977_420,
        y: 85_455_940,
        seq,
        command: MavCmd::from_u16(CMD_FENCE_CIRCLE_INCLUSION).expect("fence cmd"),
        frame: MavFrame::MAV_FRAME_GLOBAL,
        mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        ..Default::default()
    }
}

use num_traits::FromPrimitive;

/// Decides whether the message with a running index (per direction) is lost.
type DropRule = Box<dyn FnMut(usize, &MavMessage) -> bool>;

/// A link that drops the messages whose running index (per direction) is in a set.
struct Link {
    client: MissionClient,
    server: MissionServer,
    now_ms: u64,
    sent_up: usize,
    sent_down: usize,
    drop_up: DropRule,
    drop_down: DropRule,
    client_events: Vec<ClientEvent>,
    server_events: Vec<ServerEvent>,
    log: Vec<String>,
}

impl Link {
    fn new() -> Self {
        Self {
            client: MissionClient::new(GCS.0, GCS.1, VEHICLE.0, VEHICLE.1),
            server: MissionServer::new(VEHICLE.0, VEHICLE.1),
            now_ms: 0,
            sent_up: 0,
            sent_down: 0,
            drop_up: Box::new(|_, _| false),
            drop_down: Box::new(|_, _| false),
            client_events: Vec::new(),
            server_events: Vec::new(),
            log: Vec::new(),
        }
    }

    /// Move messages both ways and fire timers, in 10 ms steps, until the client reports
    /// `Done` or `limit_ms` passes. Returns the client's result.
    fn run(&mut self, limit_ms: u64) -> Option<Result<Completed, ClientError>> {
        let end = self.now_ms + limit_ms;
        while self.now_ms <= end {
            let mut moved = true;
            while moved {
                moved = false;
                while let Some(m) = self.client.poll_transmit() {
                    moved = true;
                    let i = self.sent_up;
                    self.sent_up += 1;
                    let dropped = (self.drop_up)(i, &m);
                    self.log.push(format!(
                        "{} up{} {:?}",
                        self.now_ms,
                        if dropped { " LOST" } else { "" },
                        name(&m)
                    ));
                    if !dropped {
                        self.server.handle_message(self.now_ms, GCS.0, GCS.1, &m);
                    }
                }
                while let Some(m) = self.server.poll_transmit() {
                    moved = true;
                    let i = self.sent_down;
                    self.sent_down += 1;
                    let dropped = (self.drop_down)(i, &m);
                    self.log.push(format!(
                        "{} down{} {:?}",
                        self.now_ms,
                        if dropped { " LOST" } else { "" },
                        name(&m)
                    ));
                    if !dropped {
                        self.client
                            .handle_message(self.now_ms, VEHICLE.0, VEHICLE.1, &m);
                    }
                }
            }
            while let Some(e) = self.server.poll_event() {
                self.server_events.push(e);
            }
            let mut done = None;
            while let Some(e) = self.client.poll_event() {
                if let ClientEvent::Done(r) = &e {
                    done = Some(r.clone());
                }
                self.client_events.push(e);
            }
            if done.is_some() {
                // Let the last messages (the final ACK) reach the other side.
                while let Some(m) = self.client.poll_transmit() {
                    self.server.handle_message(self.now_ms, GCS.0, GCS.1, &m);
                }
                while let Some(e) = self.server.poll_event() {
                    self.server_events.push(e);
                }
                return done;
            }
            self.now_ms += 10;
            self.client.handle_timeout(self.now_ms);
            self.server.handle_timeout(self.now_ms);
        }
        None
    }
}

fn name(m: &MavMessage) -> String {
    match m {
        MavMessage::MISSION_ITEM_INT(i) => format!("ITEM_INT({})", i.seq),
        MavMessage::MISSION_REQUEST_INT(r) => format!("REQUEST_INT({})", r.seq),
        MavMessage::MISSION_COUNT(c) => format!("COUNT({})", c.count),
        MavMessage::MISSION_ACK(a) => format!("ACK({:?})", a.mavtype),
        other => format!("{other:?}").chars().take(40).collect(),
    }
}

fn strip(items: &[MISSION_ITEM_INT_DATA]) -> Vec<MISSION_ITEM_INT_DATA> {
    items
        .iter()
        .map(|i| MISSION_ITEM_INT_DATA {
            target_system: 0,
            target_component: 0,
            current: 0,
            ..i.clone()
        })
        .collect()
}

#[test]
fn upload_then_download_round_trip() {
    let items = mission_items(1);
    let mut l = Link::new();
    l.client
        .start_upload(0, MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone())
        .unwrap();
    let r = l.run(5_000);
    assert_eq!(
        r,
        Some(Ok(Completed::Uploaded {
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION
        }))
    );
    assert_eq!(strip(l.server.items()), strip(&items));
    assert_eq!(
        l.server_events,
        vec![ServerEvent::Replaced {
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            count: items.len() as u16
        }]
    );
    // 1 count + 11 items up, 11 requests + 1 ack down: nothing repeated on a clean link.
    assert_eq!((l.sent_up, l.sent_down), (1 + items.len(), items.len() + 1));

    l.client
        .start_download(l.now_ms, MavMissionType::MAV_MISSION_TYPE_MISSION)
        .unwrap();
    match l.run(5_000) {
        Some(Ok(Completed::Downloaded { items: got, .. })) => {
            assert_eq!(strip(&got), strip(&items))
        }
        other => panic!("{other:?}"),
    }
    assert!(
        !l.server.is_busy(),
        "the final ACK ends the vehicle's download"
    );
}

#[test]
fn upload_survives_lost_messages_in_both_directions() {
    let items = mission_items(2);
    let mut l = Link::new();
    // Lose the first COUNT, every third item and every fourth request, and the first ACK.
    l.drop_up =
        Box::new(|i, m| i == 0 || (matches!(m, MavMessage::MISSION_ITEM_INT(_)) && i % 3 == 0));
    let mut acks = 0;
    l.drop_down = Box::new(move |i, m| {
        if let MavMessage::MISSION_ACK(_) = m {
            acks += 1;
            return acks == 1;
        }
        i % 4 == 1
    });
    l.client
        .start_upload(0, MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone())
        .unwrap();
    let r = l.run(60_000);
    assert!(
        matches!(r, Some(Ok(Completed::Uploaded { .. }))),
        "{r:?}\n{}",
        l.log.join("\n")
    );
    assert_eq!(strip(l.server.items()), strip(&items));
}

#[test]
fn download_survives_lost_messages() {
    let items = mission_items(3);
    let mut l = Link::new();
    l.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone());
    l.drop_up = Box::new(|i, _| i % 3 == 0);
    l.drop_down = Box::new(|i, _| i % 5 == 2);
    l.client
        .start_download(0, MavMissionType::MAV_MISSION_TYPE_MISSION)
        .unwrap();
    match l.run(60_000) {
        Some(Ok(Completed::Downloaded { items: got, .. })) => {
            assert_eq!(strip(&got), strip(&items))
        }
        other => panic!("{other:?}\n{}", l.log.join("\n")),
    }
}

#[test]
fn a_dead_link_fails_the_upload_and_keeps_the_old_mission() {
    let old = mission_items(4);
    let new = mission_items(5);
    let mut l = Link::new();
    l.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, old.clone());
    // The link dies both ways after the vehicle has requested item 4.
    l.drop_up = Box::new(|_, m| matches!(m, MavMessage::MISSION_ITEM_INT(i) if i.seq >= 4));
    l.drop_down = Box::new(|i, _| i >= 5);
    l.client
        .start_upload(0, MavMissionType::MAV_MISSION_TYPE_MISSION, new)
        .unwrap();
    let r = l.run(60_000);
    assert_eq!(r, Some(Err(ClientError::Timeout)));
    // Client: the request for item 4 came at t0 and was answered, then the resends of item 4
    // every 1500 ms, 5 times: it gives up after 6 x 1500 ms.
    assert!(
        l.now_ms >= 6 * TIMEOUT_MS && l.now_ms < 7 * TIMEOUT_MS,
        "{}",
        l.now_ms
    );
    assert_eq!(strip(l.server.items()), strip(&old));
    assert!(l.server_events.iter().any(|e| matches!(
        e,
        ServerEvent::UploadFailed {
            result: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            ..
        }
    )));
    assert!(!l.server.is_busy());
}

/// Issue 16: the vehicle gave up an upload 1.5 s after the uploader fell silent (5 retries of
/// 250 ms) where PX4 waits 5 s (`MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT`).
#[test]
fn a_mission_upload_gives_up_5_s_after_the_uploader_fell_silent_as_px4() {
    let old = mission_items(4);
    let mut l = Link::new();
    l.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, old.clone());
    // Items from 4 on are lost; the vehicle's messages arrive.
    l.drop_up = Box::new(|_, m| matches!(m, MavMessage::MISSION_ITEM_INT(i) if i.seq >= 4));
    l.client
        .start_upload(
            0,
            MavMissionType::MAV_MISSION_TYPE_MISSION,
            mission_items(5),
        )
        .unwrap();
    assert_eq!(
        l.run(60_000),
        Some(Err(ClientError::Rejected(
            MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
        )))
    );
    // A re-request every 250 ms; the cancel 5 s after the last item arrived.
    assert!(
        l.now_ms >= UPLOAD_TIMEOUT_MS && l.now_ms < UPLOAD_TIMEOUT_MS + ITEM_TIMEOUT_MS + 50,
        "{}",
        l.now_ms
    );
    assert_eq!(strip(l.server.items()), strip(&old));
}

#[test]
fn a_refused_item_fails_the_upload_and_keeps_the_old_mission() {
    let old = mission_items(6);
    let mut new = mission_items(7);
    new[3].z = -5.0; // below home
    let mut l = Link::new();
    l.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, old.clone());
    l.client
        .start_upload(0, MavMissionType::MAV_MISSION_TYPE_MISSION, new)
        .unwrap();
    assert_eq!(
        l.run(5_000),
        Some(Err(ClientError::Rejected(
            MavMissionResult::MAV_MISSION_INVALID_PARAM7
        )))
    );
    assert_eq!(strip(l.server.items()), strip(&old));
}

/// A plan check that refuses any fence of fewer than two items (test stand-in for a vehicle's).
fn two_or_more(t: MavMissionType, items: &[MISSION_ITEM_INT_DATA]) -> Result<(), ItemError> {
    if t == MavMissionType::MAV_MISSION_TYPE_FENCE && items.len() < 2 {
        return Err(ItemError {
            index: 0,
            field: "param1",
            problem: "alone".into(),
            result: MavMissionResult::MAV_MISSION_INVALID_PARAM1,
        });
    }
    Ok(())
}

#[test]
fn a_refused_plan_fails_the_upload_says_why_and_keeps_the_old_plan() {
    let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
    let mut l = Link::new();
    l.server = MissionServer::new(VEHICLE.0, VEHICLE.1).with_plan_check(two_or_more);
    l.server
        .set_items(fence, vec![fence_item(0), fence_item(1)]);
    l.client
        .start_upload(0, fence, vec![fence_item(0)])
        .unwrap();
    assert_eq!(
        l.run(5_000),
        Some(Err(ClientError::Rejected(
            MavMissionResult::MAV_MISSION_INVALID_PARAM1
        )))
    );
    assert_eq!(l.server.plan(fence).len(), 2);
    let ev = &l.server_events;
    assert!(
        ev.iter().any(
            |e| matches!(e, ServerEvent::PlanRefused { mission_type, error }
            if *mission_type == fence && error.field == "param1")
        ),
        "{ev:?}"
    );
    // The same check passes a plan of two.
    l.client
        .start_upload(l.now_ms, fence, vec![fence_item(0), fence_item(1)])
        .unwrap();
    assert!(matches!(l.run(5_000), Some(Ok(_))));
    assert_eq!(l.server.plan(fence).len(), 2);
}

#[test]
fn empty_download_clear_and_set_current() {
    let mut l = Link::new();
    l.client
        .start_download(0, MavMissionType::MAV_MISSION_TYPE_MISSION)
        .unwrap();
    assert_eq!(
        l.run(5_000),
        Some(Ok(Completed::Downloaded {
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            items: vec![]
        }))
    );
    l.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, mission_items(8));
    l.client.start_set_current(l.now_ms, 4).unwrap();
    assert_eq!(l.run(5_000), Some(Ok(Completed::CurrentSet(4))));
    assert_eq!(l.server.current(), 4);
    assert!(l.server_events.contains(&ServerEvent::CurrentSet(4)));
    // Out of range: the vehicle keeps 4 and the client gives up after its retries.
    l.client.start_set_current(l.now_ms, 40).unwrap();
    assert_eq!(l.run(20_000), Some(Err(ClientError::Timeout)));
    assert_eq!(l.server.current(), 4);

    l.client
        .start_clear(l.now_ms, MavMissionType::MAV_MISSION_TYPE_ALL)
        .unwrap();
    assert_eq!(
        l.run(5_000),
        Some(Ok(Completed::Cleared {
            mission_type: MavMissionType::MAV_MISSION_TYPE_ALL
        }))
    );
    assert!(l.server.items().is_empty());
    match l.server.current_message() {
        MavMessage::MISSION_CURRENT(c) => {
            assert_eq!(
                (c.seq, c.total, c.mission_state),
                (0, 0, MissionState::MISSION_STATE_NO_MISSION)
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn fence_and_mission_are_stored_apart() {
    let mut l = Link::new();
    l.server
        .set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, mission_items(9));
    let fence = vec![fence_item(0)];
    l.client
        .start_upload(0, MavMissionType::MAV_MISSION_TYPE_FENCE, fence.clone())
        .unwrap();
    assert!(matches!(l.run(5_000), Some(Ok(Completed::Uploaded { .. }))));
    assert_eq!(l.server.items().len(), 11);
    assert_eq!(
        l.server.plan(MavMissionType::MAV_MISSION_TYPE_FENCE).len(),
        1
    );
    l.client
        .start_download(l.now_ms, MavMissionType::MAV_MISSION_TYPE_RALLY)
        .unwrap();
    assert!(
        matches!(l.run(5_000), Some(Ok(Completed::Downloaded { items, .. })) if items.is_empty())
    );
    // A waypoint is not a fence item.
    l.client
        .start_upload(
            l.now_ms,
            MavMissionType::MAV_MISSION_TYPE_FENCE,
            mission_items(9),
        )
        .unwrap();
    assert_eq!(
        l.run(5_000),
        Some(Err(ClientError::Rejected(
            MavMissionResult::MAV_MISSION_UNSUPPORTED
        )))
    );
    assert_eq!(
        l.server.plan(MavMissionType::MAV_MISSION_TYPE_FENCE).len(),
        1
    );
}

// ---- the vehicle end with hand-made messages ----------------------------------------------

fn drain(s: &mut MissionServer) -> Vec<MavMessage> {
    std::iter::from_fn(|| s.poll_transmit()).collect()
}

fn count_msg(count: u16, t: MavMissionType) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count,
        target_system: 1,
        target_component: 1,
        mission_type: t,
        opaque_id: 0,
    })
}

#[test]
fn server_ignores_messages_for_someone_else() {
    let mut s = MissionServer::new(1, 1);
    let mut m = MISSION_REQUEST_LIST_DATA {
        target_system: 2,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    };
    assert!(!s.handle_message(0, 255, 190, &MavMessage::MISSION_REQUEST_LIST(m.clone())));
    m.target_system = 1;
    m.target_component = 7; // another component of our system
    assert!(!s.handle_message(0, 255, 190, &MavMessage::MISSION_REQUEST_LIST(m.clone())));
    assert!(drain(&mut s).is_empty());
    // Component 0 (all) and 190 (mission planner) are ours, as in PX4.
    for c in [0, 190, 1] {
        m.target_component = c;
        assert!(s.handle_message(0, 255, 190, &MavMessage::MISSION_REQUEST_LIST(m.clone())));
        assert!(
            matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_COUNT(c)] if c.count == 0 && c.target_system == 255 && c.target_component == 190)
        );
    }
    assert!(!s.handle_message(0, 255, 190, &MavMessage::HEARTBEAT(Default::default())));
}

#[test]
fn server_re_requests_every_250_ms_for_5_s_then_cancels() {
    let mut s = MissionServer::new(1, 1);
    let old = mission_items(10);
    s.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, old.clone());
    s.handle_message(
        1000,
        255,
        190,
        &count_msg(3, MavMissionType::MAV_MISSION_TYPE_MISSION),
    );
    assert!(matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_REQUEST_INT(r)] if r.seq == 0));
    assert_eq!(s.poll_timeout(), Some(1250));
    let mut t = 1000;
    // Re-requests until 5 s after the COUNT, the last message heard.
    for k in 1..(UPLOAD_TIMEOUT_MS / ITEM_TIMEOUT_MS) {
        s.handle_timeout(t + 249);
        assert!(drain(&mut s).is_empty(), "no resend before 250 ms");
        t += 250;
        s.handle_timeout(t);
        assert!(
            matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_REQUEST_INT(r)] if r.seq == 0),
            "retry {k}"
        );
    }
    s.handle_timeout(t + 250);
    assert!(
        matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_ACK(a)]
        if a.mavtype == MavMissionResult::MAV_MISSION_OPERATION_CANCELLED && a.target_system == 255)
    );
    assert_eq!(
        s.poll_event(),
        Some(ServerEvent::UploadFailed {
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            result: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
        })
    );
    assert_eq!(strip(s.items()), strip(&old));
    assert_eq!(s.poll_timeout(), None);
}

#[test]
fn server_answers_legacy_request_with_legacy_item() {
    let mut s = MissionServer::new(1, 1);
    let items = mission_items(11);
    s.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, items.clone());
    let req = MavMessage::MISSION_REQUEST(mavlink::dialects::common::MISSION_REQUEST_DATA {
        seq: 2,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    assert!(s.handle_message(0, 255, 190, &req));
    match drain(&mut s).as_slice() {
        [MavMessage::MISSION_ITEM(it)] => {
            assert_eq!(it.seq, 2);
            assert!((it.x as f64 - items[2].x as f64 * 1e-7).abs() < 1e-5);
            assert_eq!(it.z, items[2].z);
        }
        other => panic!("{other:?}"),
    }
    // Past the end: INVALID_SEQUENCE.
    let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 99,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    s.handle_message(0, 255, 190, &req);
    assert!(
        matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)
    );
}

#[test]
fn server_accepts_legacy_items_and_reacks_a_repeated_last_item() {
    let mut s = MissionServer::new(1, 1);
    let items = mission_items(12);
    s.handle_message(
        0,
        255,
        190,
        &count_msg(2, MavMissionType::MAV_MISSION_TYPE_MISSION),
    );
    drain(&mut s);
    for seq in 0..2u16 {
        let mut it = item_to_legacy(&items[seq as usize]);
        it.seq = seq;
        it.target_system = 1;
        it.target_component = 1;
        s.handle_message(10, 255, 190, &MavMessage::MISSION_ITEM(it));
    }
    let out = drain(&mut s);
    assert!(
        matches!(out.last(), Some(MavMessage::MISSION_ACK(a)) if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
    );
    assert_eq!(s.items().len(), 2);
    // Legacy floats carry ~1e-7 deg (~1 cm): the int item is within a few units.
    assert!((s.items()[1].x - items[1].x).abs() < 20);
    // The ACK was lost; the ground station resends its last item and gets the ACK again.
    let mut last = items[1].clone();
    last.seq = 1;
    last.target_system = 1;
    last.target_component = 1;
    s.handle_message(1500, 255, 190, &MavMessage::MISSION_ITEM_INT(last));
    assert!(
        matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
    );
}

#[test]
fn server_denies_a_second_uploader_and_count_zero_clears() {
    let mut s = MissionServer::new(1, 1);
    s.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, mission_items(13));
    s.handle_message(
        0,
        255,
        190,
        &count_msg(5, MavMissionType::MAV_MISSION_TYPE_MISSION),
    );
    drain(&mut s);
    s.handle_message(
        5,
        254,
        1,
        &count_msg(2, MavMissionType::MAV_MISSION_TYPE_MISSION),
    );
    assert!(
        matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_ACK(a)]
        if a.mavtype == MavMissionResult::MAV_MISSION_DENIED && a.target_system == 254)
    );
    // The first uploader restarts with count 0: a clear.
    s.handle_message(
        10,
        255,
        190,
        &count_msg(0, MavMissionType::MAV_MISSION_TYPE_MISSION),
    );
    assert!(
        matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
    );
    assert!(s.items().is_empty());
    assert_eq!(
        s.poll_event(),
        Some(ServerEvent::Cleared {
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION
        })
    );
    // Too many items.
    s.handle_message(
        20,
        255,
        190,
        &count_msg(MAX_ITEMS + 1, MavMissionType::MAV_MISSION_TYPE_MISSION),
    );
    assert!(
        matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_NO_SPACE)
    );
}

#[test]
fn item_reached_advances_current_and_reports() {
    let mut s = MissionServer::new(1, 1);
    s.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, mission_items(14));
    s.item_reached(0);
    let out = drain(&mut s);
    assert!(
        matches!(out.as_slice(), [MavMessage::MISSION_ITEM_REACHED(r), MavMessage::MISSION_CURRENT(c)]
        if r.seq == 0 && c.seq == 1 && c.total == 11)
    );
    s.item_reached(10);
    assert!(
        matches!(drain(&mut s).as_slice(), [MavMessage::MISSION_ITEM_REACHED(r)] if r.seq == 10)
    );
}

#[test]
fn extension_fields_survive_the_wire() {
    // mission_type is a MAVLink 2 extension: it must be encoded and decoded, or a fence
    // request would read as a mission request.
    let header = mavlink::MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 7,
    };
    let msg = count_msg(3, MavMissionType::MAV_MISSION_TYPE_FENCE);
    let mut buf = Vec::new();
    mavlink::write_v2_msg(&mut buf, header, &msg).expect("encode");
    let mut reader = mavlink::MavlinkReader::new(buf.as_slice());
    let (_, back): (_, MavMessage) = reader
        .read_message(mavlink::MavlinkVersion::V2)
        .expect("decode");
    assert_eq!(back, msg);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Whatever the losses, an upload either succeeds with the new plan on the vehicle, or
    /// fails with the old plan still there: never a partial plan.
    #[test]
    fn lossy_upload_is_all_or_nothing(seed in 0u64..1000, loss_up in 0u32..60, loss_down in 0u32..60) {
        let old = mission_items(seed % 7);
        let new = mission_items(seed % 7 + 100);
        let mut l = Link::new();
        l.server.set_items(MavMissionType::MAV_MISSION_TYPE_MISSION, old.clone());
        let mut r1 = crate::rng::SplitMix64::new(seed);
        let mut r2 = crate::rng::SplitMix64::new(seed ^ 0xABCD);
        l.drop_up = Box::new(move |_, _| r1.unit() * 100.0 < loss_up as f64);
        l.drop_down = Box::new(move |_, _| r2.unit() * 100.0 < loss_down as f64);
        l.client.start_upload(0, MavMissionType::MAV_MISSION_TYPE_MISSION, new.clone()).unwrap();
        let r = l.run(200_000);
        prop_assert!(r.is_some(), "the client always finishes");
        // Let the vehicle's own timers run out.
        for _ in 0..400 { l.now_ms += 10; l.server.handle_timeout(l.now_ms); }
        let on_vehicle = strip(l.server.items());
        prop_assert!(on_vehicle == strip(&old) || on_vehicle == strip(&new));
        if matches!(r, Some(Ok(_))) {
            prop_assert_eq!(on_vehicle, strip(&new));
        }
        prop_assert!(!l.server.is_busy());
    }
}

/// Issue 16: AMSL-frame waypoints (MAV_FRAME_GLOBAL 0 and GLOBAL_INT 5) were always refused
/// over MAVLink (the vehicle checked them against a home at minus infinity). With the
/// vehicle's home known they are checked against it: above home accepted, below refused.
#[test]
fn amsl_frame_waypoints_are_checked_against_the_vehicles_home() {
    let home = crate::PX4_SITL_HOME;
    let amsl = |frame, above_home_m: f64| {
        let mut items = mission_items(1);
        for it in items.iter_mut() {
            if it.frame == MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                || it.frame == MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            {
                it.frame = frame;
                it.z = (home.alt_m + above_home_m) as f32;
            }
        }
        items
    };
    let upload = |items: Vec<MISSION_ITEM_INT_DATA>, with_home: bool| {
        let mut l = Link::new();
        if with_home {
            l.server.set_home(home);
        }
        l.client
            .start_upload(0, MavMissionType::MAV_MISSION_TYPE_MISSION, items)
            .unwrap();
        l.run(60_000)
    };
    for frame in [MavFrame::MAV_FRAME_GLOBAL, MavFrame::MAV_FRAME_GLOBAL_INT] {
        assert!(
            matches!(upload(amsl(frame, 3.0), true), Some(Ok(_))),
            "{frame:?} above home"
        );
        assert_eq!(
            upload(amsl(frame, -5.0), true),
            Some(Err(ClientError::Rejected(
                MavMissionResult::MAV_MISSION_INVALID_PARAM7
            ))),
            "{frame:?} below home"
        );
        // Without a home the height above it cannot be judged.
        assert!(matches!(upload(amsl(frame, 3.0), false), Some(Err(_))));
    }
}
