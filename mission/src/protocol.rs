//! The MAVLink mission protocol (mavlink.io "Mission Protocol") as sans-IO state machines for
//! both ends: [`MissionServer`] on the vehicle, [`MissionClient`] on the ground station.
//!
//! No sockets and no clock: the driver passes every received message with the time and the
//! sender's ids to `handle_message`, calls `handle_timeout` when the time of `poll_timeout`
//! has come, and sends whatever `poll_transmit` yields (targeted messages carry their
//! destination in `target_system`/`target_component`). Outcomes come out of `poll_event`.
//!
//! Timeouts and retries are the spec's ("Timeouts and Retries"): 1500 ms for a reply in
//! general, 250 ms for a mission item after a request, 5 retries, then the transfer fails.
//! A failed or cancelled upload leaves the old plan in place: items are only committed when
//! the last one has arrived. All three plan types (mission, fence, rally; the `mission_type`
//! extension) are stored and transferred independently, as the spec requires; PX4's
//! target-component rule is used (own id, `MAV_COMP_ID_ALL` or `MAV_COMP_ID_MISSIONPLANNER`).
//! Legacy `MISSION_REQUEST` is answered with a legacy `MISSION_ITEM`, and a legacy
//! `MISSION_ITEM` is accepted during an upload, as PX4 does.

// The legacy messages (MISSION_REQUEST, MISSION_ITEM, MISSION_SET_CURRENT) are deprecated in
// common.xml but still sent by pymavlink scripts, MAVProxy and older ground stations; a
// vehicle that a ground station cannot tell from PX4 answers them.
#![allow(deprecated)]

use crate::items::vehicle_check;
use mavlink::dialects::common::{
    MISSION_ACK_DATA, MISSION_CLEAR_ALL_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA,
    MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA, MISSION_ITEM_REACHED_DATA, MISSION_REQUEST_INT_DATA,
    MISSION_REQUEST_LIST_DATA, MISSION_SET_CURRENT_DATA, MavMessage, MavMissionResult,
    MavMissionType, MissionState,
};
use std::collections::VecDeque;

/// Time to wait for a reply before resending, ms (spec default).
pub const TIMEOUT_MS: u64 = 1500;
/// Time to wait for a mission item after requesting it, ms (spec).
pub const ITEM_TIMEOUT_MS: u64 = 250;
/// Resends before a transfer fails (spec).
pub const MAX_RETRIES: u32 = 5;
/// Largest plan a vehicle accepts (answered with `MAV_MISSION_NO_SPACE` beyond).
pub const MAX_ITEMS: u16 = 2000;
/// `MAV_COMP_ID_ALL`.
pub const COMP_ID_ALL: u8 = 0;
/// `MAV_COMP_ID_MISSIONPLANNER`, also accepted as a target by PX4's mission manager.
pub const COMP_ID_MISSIONPLANNER: u8 = 190;

/// Index of a storable plan type (None for `MAV_MISSION_TYPE_ALL`).
fn slot(t: MavMissionType) -> Option<usize> {
    match t {
        MavMissionType::MAV_MISSION_TYPE_MISSION => Some(0),
        MavMissionType::MAV_MISSION_TYPE_FENCE => Some(1),
        MavMissionType::MAV_MISSION_TYPE_RALLY => Some(2),
        MavMissionType::MAV_MISSION_TYPE_ALL => None,
    }
}

/// A MAVLink system/component pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer {
    pub system: u8,
    pub component: u8,
}

/// FNV-1a over a plan's fields: the plan id (`opaque_id`, `MISSION_CURRENT.mission_id`),
/// the same for the same items; never 0 (0 means "no id" in the spec).
fn plan_id(items: &[MISSION_ITEM_INT_DATA]) -> u32 {
    if items.is_empty() {
        return 0;
    }
    let mut h: u32 = 0x811C_9DC5;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= *b as u32;
            h = h.wrapping_mul(0x0100_0193);
        }
    };
    for it in items {
        eat(&(it.command as u16).to_le_bytes());
        eat(&[it.frame as u8, it.autocontinue]);
        for p in [it.param1, it.param2, it.param3, it.param4, it.z] {
            eat(&p.to_bits().to_le_bytes());
        }
        eat(&it.x.to_le_bytes());
        eat(&it.y.to_le_bytes());
    }
    h.max(1)
}

/// Legacy float item -> int item (global frames: degrees -> degE7; local: m -> m*1e4).
fn item_from_legacy(it: &MISSION_ITEM_DATA) -> MISSION_ITEM_INT_DATA {
    let global = matches!(it.frame as u8, 0 | 3 | 5 | 6 | 10 | 11);
    let scale = if global { 1e7 } else { 1e4 };
    let conv = |v: f32| {
        let v = (v as f64 * scale).round();
        if v.is_finite() {
            v.clamp(i32::MIN as f64, i32::MAX as f64) as i32
        } else {
            i32::MAX // refused by the item check (out of range)
        }
    };
    MISSION_ITEM_INT_DATA {
        param1: it.param1,
        param2: it.param2,
        param3: it.param3,
        param4: it.param4,
        x: conv(it.x),
        y: conv(it.y),
        z: it.z,
        seq: it.seq,
        command: it.command,
        target_system: it.target_system,
        target_component: it.target_component,
        frame: it.frame,
        current: it.current,
        autocontinue: it.autocontinue,
        mission_type: it.mission_type,
    }
}

/// Int item -> legacy float item (for a legacy `MISSION_REQUEST`).
fn item_to_legacy(it: &MISSION_ITEM_INT_DATA) -> MISSION_ITEM_DATA {
    let global = matches!(it.frame as u8, 0 | 3 | 5 | 6 | 10 | 11);
    let scale = if global { 1e-7 } else { 1e-4 };
    MISSION_ITEM_DATA {
        param1: it.param1,
        param2: it.param2,
        param3: it.param3,
        param4: it.param4,
        x: (it.x as f64 * scale) as f32,
        y: (it.y as f64 * scale) as f32,
        z: it.z,
        seq: it.seq,
        command: it.command,
        target_system: it.target_system,
        target_component: it.target_component,
        frame: it.frame,
        current: it.current,
        autocontinue: it.autocontinue,
        mission_type: it.mission_type,
    }
}

// ------------------------------------------------------------------------------------------
// Vehicle side
// ------------------------------------------------------------------------------------------

/// What happened on the vehicle side.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerEvent {
    /// An upload completed: the plan of `mission_type` is now the `count` received items.
    Replaced {
        mission_type: MavMissionType,
        count: u16,
    },
    /// The plan of `mission_type` was cleared (`MISSION_CLEAR_ALL`, or an upload of 0 items).
    Cleared { mission_type: MavMissionType },
    /// The ground station set the current mission item (`MISSION_SET_CURRENT`).
    CurrentSet(u16),
    /// An upload failed (refused item, timeout, cancel); the old plan is still in place.
    UploadFailed {
        mission_type: MavMissionType,
        result: MavMissionResult,
    },
}

/// Item check applied to every received item: `Err(result)` refuses the upload with that
/// `MISSION_ACK` result.
pub type ItemCheck = fn(MavMissionType, &MISSION_ITEM_INT_DATA) -> Result<(), MavMissionResult>;

#[derive(Debug, Clone)]
enum ServerState {
    Idle,
    Receiving {
        peer: Peer,
        mission_type: MavMissionType,
        count: u16,
        items: Vec<MISSION_ITEM_INT_DATA>,
        deadline_ms: u64,
        retries: u32,
    },
    Sending {
        peer: Peer,
        mission_type: MavMissionType,
        deadline_ms: u64,
    },
}

/// The vehicle end of the mission protocol.
#[derive(Debug, Clone)]
pub struct MissionServer {
    own: Peer,
    plans: [Vec<MISSION_ITEM_INT_DATA>; 3],
    current: u16,
    mission_state: MissionState,
    state: ServerState,
    /// The last completed upload (to re-acknowledge a repeated last item when our ACK was
    /// lost): peer, type, count.
    last_upload: Option<(Peer, MavMissionType, u16)>,
    check: ItemCheck,
    tx: VecDeque<MavMessage>,
    events: VecDeque<ServerEvent>,
    dropped: u64,
}

impl MissionServer {
    /// A vehicle with system id `sysid`, component id `compid`, and no plans. Items are
    /// checked with [`vehicle_check`].
    pub fn new(sysid: u8, compid: u8) -> Self {
        Self {
            own: Peer {
                system: sysid,
                component: compid,
            },
            plans: [Vec::new(), Vec::new(), Vec::new()],
            current: 0,
            mission_state: MissionState::MISSION_STATE_NO_MISSION,
            state: ServerState::Idle,
            last_upload: None,
            check: vehicle_check,
            tx: VecDeque::new(),
            events: VecDeque::new(),
            dropped: 0,
        }
    }

    /// Replace the item check (e.g. to accept more commands).
    pub fn with_item_check(mut self, check: ItemCheck) -> Self {
        self.check = check;
        self
    }

    /// The stored flight plan.
    pub fn items(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.plans[0]
    }

    /// The stored plan of `mission_type` (empty for `ALL`).
    pub fn plan(&self, mission_type: MavMissionType) -> &[MISSION_ITEM_INT_DATA] {
        slot(mission_type)
            .map(|s| self.plans[s].as_slice())
            .unwrap_or(&[])
    }

    /// Load a flight plan locally (e.g. from a file at start-up); seq numbers are rewritten.
    /// Emits no event (the caller knows).
    pub fn set_items(
        &mut self,
        mission_type: MavMissionType,
        mut items: Vec<MISSION_ITEM_INT_DATA>,
    ) {
        let Some(s) = slot(mission_type) else { return };
        for (i, it) in items.iter_mut().enumerate() {
            it.seq = i as u16;
            it.mission_type = mission_type;
        }
        self.plans[s] = items;
        if s == 0 {
            self.current = 0;
            self.refresh_state();
        }
    }

    /// Index of the current mission item.
    pub fn current(&self) -> u16 {
        self.current
    }

    /// Set the current item (the flight controller's own decision, or
    /// `MAV_CMD_DO_SET_MISSION_CURRENT`); queues a `MISSION_CURRENT`. False if out of range.
    pub fn set_current(&mut self, seq: u16) -> bool {
        if (seq as usize) < self.plans[0].len() {
            self.current = seq;
            self.tx.push_back(self.current_message());
            true
        } else {
            false
        }
    }

    /// The flight controller reached item `seq`: queues `MISSION_ITEM_REACHED` and, if there
    /// is a next item, makes it current (queues `MISSION_CURRENT`).
    pub fn item_reached(&mut self, seq: u16) {
        self.tx.push_back(MavMessage::MISSION_ITEM_REACHED(
            MISSION_ITEM_REACHED_DATA { seq },
        ));
        if (seq as usize + 1) < self.plans[0].len() {
            self.set_current(seq + 1);
        }
    }

    /// Tell the server what the flight controller does with the mission (reported in
    /// `MISSION_CURRENT.mission_state`). `NO_MISSION` is kept while the plan is empty.
    pub fn set_mission_state(&mut self, state: MissionState) {
        self.mission_state = state;
        self.refresh_state();
    }

    fn refresh_state(&mut self) {
        if self.plans[0].is_empty() {
            self.mission_state = MissionState::MISSION_STATE_NO_MISSION;
        } else if self.mission_state == MissionState::MISSION_STATE_NO_MISSION {
            self.mission_state = MissionState::MISSION_STATE_NOT_STARTED;
        }
    }

    /// A `MISSION_CURRENT` for the periodic stream (PX4 sends it at 1 Hz or more).
    pub fn current_message(&self) -> MavMessage {
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: self.current,
            total: self.plans[0].len() as u16,
            mission_state: self.mission_state,
            mission_mode: 0,
            mission_id: plan_id(&self.plans[0]),
            fence_id: plan_id(&self.plans[1]),
            rally_points_id: plan_id(&self.plans[2]),
        })
    }

    /// True while an upload or download is in progress.
    pub fn is_busy(&self) -> bool {
        !matches!(self.state, ServerState::Idle)
    }

    /// Mission-protocol messages that were addressed to us but made no sense in the current
    /// state (ignored; counted for diagnostics).
    pub fn ignored_count(&self) -> u64 {
        self.dropped
    }

    /// Next message to send.
    pub fn poll_transmit(&mut self) -> Option<MavMessage> {
        self.tx.pop_front()
    }

    /// Next event.
    pub fn poll_event(&mut self) -> Option<ServerEvent> {
        self.events.pop_front()
    }

    /// When `handle_timeout` must next be called, ms (None: no timer running).
    pub fn poll_timeout(&self) -> Option<u64> {
        match &self.state {
            ServerState::Idle => None,
            ServerState::Receiving { deadline_ms, .. }
            | ServerState::Sending { deadline_ms, .. } => Some(*deadline_ms),
        }
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        target_system == self.own.system
            && (target_component == self.own.component
                || target_component == COMP_ID_ALL
                || target_component == COMP_ID_MISSIONPLANNER)
    }

    fn ack(&mut self, to: Peer, mission_type: MavMissionType, result: MavMissionResult) {
        let opaque_id = slot(mission_type)
            .map(|s| plan_id(&self.plans[s]))
            .unwrap_or(0);
        self.tx.push_back(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.system,
            target_component: to.component,
            mavtype: result,
            mission_type,
            opaque_id,
        }));
    }

    fn request(&mut self, to: Peer, mission_type: MavMissionType, seq: u16) {
        self.tx
            .push_back(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: to.system,
                target_component: to.component,
                mission_type,
            }));
    }

    fn fail_upload(
        &mut self,
        peer: Peer,
        mission_type: MavMissionType,
        result: MavMissionResult,
        send_ack: bool,
    ) {
        self.state = ServerState::Idle;
        if send_ack {
            self.ack(peer, mission_type, result);
        }
        self.events.push_back(ServerEvent::UploadFailed {
            mission_type,
            result,
        });
    }

    /// Feed one received message from `(from_sys, from_comp)` at `now_ms`. Returns true if it
    /// was a mission-protocol message addressed to this vehicle (whether or not it was
    /// accepted), false otherwise (not ours: the caller handles or drops it).
    pub fn handle_message(
        &mut self,
        now_ms: u64,
        from_sys: u8,
        from_comp: u8,
        msg: &MavMessage,
    ) -> bool {
        let peer = Peer {
            system: from_sys,
            component: from_comp,
        };
        match msg {
            MavMessage::MISSION_REQUEST_LIST(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                self.on_request_list(now_ms, peer, m.mission_type);
            }
            MavMessage::MISSION_REQUEST_INT(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                self.on_request(now_ms, peer, m.mission_type, m.seq, false);
            }
            MavMessage::MISSION_REQUEST(m) if self.for_us(m.target_system, m.target_component) => {
                self.on_request(now_ms, peer, m.mission_type, m.seq, true);
            }
            MavMessage::MISSION_COUNT(m) if self.for_us(m.target_system, m.target_component) => {
                self.on_count(now_ms, peer, m.mission_type, m.count);
            }
            MavMessage::MISSION_ITEM_INT(m) if self.for_us(m.target_system, m.target_component) => {
                self.on_item(now_ms, peer, m.clone());
            }
            MavMessage::MISSION_ITEM(m) if self.for_us(m.target_system, m.target_component) => {
                self.on_item(now_ms, peer, item_from_legacy(m));
            }
            MavMessage::MISSION_ACK(m) if self.for_us(m.target_system, m.target_component) => {
                self.on_ack(peer, m.mission_type, m.mavtype);
            }
            MavMessage::MISSION_CLEAR_ALL(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                self.on_clear(peer, m.mission_type);
            }
            MavMessage::MISSION_SET_CURRENT(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                if self.set_current(m.seq) {
                    self.events.push_back(ServerEvent::CurrentSet(m.seq));
                } else {
                    // Out of range: the spec has the vehicle report the unchanged current.
                    self.tx.push_back(self.current_message());
                    self.dropped += 1;
                }
            }
            _ => return false,
        }
        true
    }

    /// Busy with a transfer for someone else: refuse `peer`.
    fn busy_with_other(&mut self, peer: Peer, mission_type: MavMissionType) -> bool {
        let other = match &self.state {
            ServerState::Idle => None,
            ServerState::Receiving { peer: p, .. } => Some(*p),
            // A download is read-only and may be abandoned; it never blocks anyone.
            ServerState::Sending { .. } => None,
        };
        match other {
            Some(p) if p != peer => {
                self.ack(peer, mission_type, MavMissionResult::MAV_MISSION_DENIED);
                true
            }
            _ => false,
        }
    }

    /// An upload from `peer` in progress is abandoned by a new request of the same peer.
    fn abandon_upload_of(&mut self, peer: Peer) {
        if let ServerState::Receiving {
            peer: p,
            mission_type,
            ..
        } = &self.state
            && *p == peer
        {
            let t = *mission_type;
            self.fail_upload(
                peer,
                t,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                false,
            );
        }
    }

    fn on_request_list(&mut self, now_ms: u64, peer: Peer, mission_type: MavMissionType) {
        if self.busy_with_other(peer, mission_type) {
            return;
        }
        self.abandon_upload_of(peer);
        let Some(s) = slot(mission_type) else {
            self.ack(
                peer,
                mission_type,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            );
            return;
        };
        let count = self.plans[s].len() as u16;
        self.tx
            .push_back(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count,
                target_system: peer.system,
                target_component: peer.component,
                mission_type,
                opaque_id: plan_id(&self.plans[s]),
            }));
        self.state = if count == 0 {
            ServerState::Idle
        } else {
            ServerState::Sending {
                peer,
                mission_type,
                deadline_ms: now_ms + TIMEOUT_MS * (MAX_RETRIES as u64 + 1),
            }
        };
    }

    fn on_request(
        &mut self,
        now_ms: u64,
        peer: Peer,
        mission_type: MavMissionType,
        seq: u16,
        legacy: bool,
    ) {
        if let ServerState::Receiving { peer: p, .. } = &self.state
            && *p != peer
        {
            // Reading while someone else writes: refused like any other transfer.
            self.ack(peer, mission_type, MavMissionResult::MAV_MISSION_DENIED);
            return;
        }
        self.abandon_upload_of(peer);
        let Some(s) = slot(mission_type) else {
            self.ack(
                peer,
                mission_type,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            );
            return;
        };
        let Some(item) = self.plans[s].get(seq as usize) else {
            self.ack(
                peer,
                mission_type,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
            );
            return;
        };
        let mut item = item.clone();
        item.target_system = peer.system;
        item.target_component = peer.component;
        item.mission_type = mission_type;
        item.current = (s == 0 && seq == self.current) as u8;
        self.tx.push_back(if legacy {
            MavMessage::MISSION_ITEM(item_to_legacy(&item))
        } else {
            MavMessage::MISSION_ITEM_INT(item)
        });
        self.state = ServerState::Sending {
            peer,
            mission_type,
            deadline_ms: now_ms + TIMEOUT_MS * (MAX_RETRIES as u64 + 1),
        };
    }

    fn on_count(&mut self, now_ms: u64, peer: Peer, mission_type: MavMissionType, count: u16) {
        if self.busy_with_other(peer, mission_type) {
            return;
        }
        // A new count from the same peer restarts its upload (a lost first request).
        self.state = ServerState::Idle;
        let Some(s) = slot(mission_type) else {
            self.ack(
                peer,
                mission_type,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            );
            return;
        };
        if count == 0 {
            self.clear_slot(s);
            self.last_upload = None;
            self.ack(peer, mission_type, MavMissionResult::MAV_MISSION_ACCEPTED);
            self.events.push_back(ServerEvent::Cleared { mission_type });
            return;
        }
        if count > MAX_ITEMS {
            self.ack(peer, mission_type, MavMissionResult::MAV_MISSION_NO_SPACE);
            self.events.push_back(ServerEvent::UploadFailed {
                mission_type,
                result: MavMissionResult::MAV_MISSION_NO_SPACE,
            });
            return;
        }
        self.last_upload = None;
        self.state = ServerState::Receiving {
            peer,
            mission_type,
            count,
            items: Vec::with_capacity(count as usize),
            deadline_ms: now_ms + ITEM_TIMEOUT_MS,
            retries: 0,
        };
        self.request(peer, mission_type, 0);
    }

    fn on_item(&mut self, now_ms: u64, peer: Peer, item: MISSION_ITEM_INT_DATA) {
        let ServerState::Receiving {
            peer: p,
            mission_type,
            count,
            items,
            deadline_ms,
            retries,
        } = &mut self.state
        else {
            // Not receiving. If this repeats the last item of the upload just completed, our
            // ACK was lost: acknowledge again. Otherwise tell the sender there is no upload.
            match self.last_upload {
                Some((lp, lt, lc))
                    if lp == peer && lt == item.mission_type && item.seq + 1 == lc =>
                {
                    self.ack(peer, lt, MavMissionResult::MAV_MISSION_ACCEPTED);
                }
                _ => {
                    self.dropped += 1;
                    self.ack(peer, item.mission_type, MavMissionResult::MAV_MISSION_ERROR);
                }
            }
            return;
        };
        if *p != peer {
            let t = item.mission_type;
            self.dropped += 1;
            self.ack(peer, t, MavMissionResult::MAV_MISSION_DENIED);
            return;
        }
        let (peer, mission_type, count) = (*p, *mission_type, *count);
        if item.mission_type != mission_type {
            self.dropped += 1;
            return;
        }
        let next = items.len() as u16;
        if item.seq < next {
            // A duplicate (our request was repeated, or the link doubled it): the timer
            // re-requests if the next item does not come.
            self.dropped += 1;
            return;
        }
        if item.seq > next {
            // Out of order: ask again for the one we need.
            self.dropped += 1;
            *deadline_ms = now_ms + ITEM_TIMEOUT_MS;
            self.request(peer, mission_type, next);
            return;
        }
        if let Err(result) = (self.check)(mission_type, &item) {
            self.fail_upload(peer, mission_type, result, true);
            return;
        }
        let mut item = item;
        item.target_system = 0;
        item.target_component = 0;
        item.current = 0;
        items.push(item);
        *retries = 0;
        if items.len() as u16 == count {
            let items = std::mem::take(items);
            let s = slot(mission_type).unwrap_or(0);
            self.plans[s] = items;
            if s == 0 {
                self.current = 0;
                if self.mission_state != MissionState::MISSION_STATE_NO_MISSION {
                    self.mission_state = MissionState::MISSION_STATE_NOT_STARTED;
                }
                self.refresh_state();
            }
            self.state = ServerState::Idle;
            self.last_upload = Some((peer, mission_type, count));
            self.ack(peer, mission_type, MavMissionResult::MAV_MISSION_ACCEPTED);
            self.events.push_back(ServerEvent::Replaced {
                mission_type,
                count,
            });
        } else {
            *deadline_ms = now_ms + ITEM_TIMEOUT_MS;
            self.request(peer, mission_type, next + 1);
        }
    }

    fn on_ack(&mut self, peer: Peer, mission_type: MavMissionType, result: MavMissionResult) {
        match &self.state {
            ServerState::Sending {
                peer: p,
                mission_type: t,
                ..
            } if *p == peer && *t == mission_type => self.state = ServerState::Idle,
            ServerState::Receiving {
                peer: p,
                mission_type: t,
                ..
            } if *p == peer && *t == mission_type => {
                // The ground station gave up (e.g. MAV_MISSION_OPERATION_CANCELLED).
                let r = if result == MavMissionResult::MAV_MISSION_ACCEPTED {
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
                } else {
                    result
                };
                self.fail_upload(peer, mission_type, r, false);
            }
            // An ACK of an empty download, or a late one: nothing to do.
            _ => {}
        }
    }

    fn clear_slot(&mut self, s: usize) {
        self.plans[s].clear();
        if s == 0 {
            self.current = 0;
            self.refresh_state();
        }
    }

    fn on_clear(&mut self, peer: Peer, mission_type: MavMissionType) {
        if self.busy_with_other(peer, mission_type) {
            return;
        }
        self.abandon_upload_of(peer);
        self.state = ServerState::Idle;
        self.last_upload = None;
        match slot(mission_type) {
            Some(s) => self.clear_slot(s),
            None => (0..3).for_each(|s| self.clear_slot(s)),
        }
        self.ack(peer, mission_type, MavMissionResult::MAV_MISSION_ACCEPTED);
        self.events.push_back(ServerEvent::Cleared { mission_type });
    }

    /// Advance timers to `now_ms`: re-request a missing item (250 ms, up to 5 times, then
    /// the upload fails with `MAV_MISSION_OPERATION_CANCELLED` and the old plan stays); end
    /// an abandoned download.
    pub fn handle_timeout(&mut self, now_ms: u64) {
        match &mut self.state {
            ServerState::Idle => {}
            ServerState::Sending { deadline_ms, .. } => {
                if now_ms >= *deadline_ms {
                    self.state = ServerState::Idle;
                }
            }
            ServerState::Receiving {
                peer,
                mission_type,
                items,
                deadline_ms,
                retries,
                ..
            } => {
                if now_ms < *deadline_ms {
                    return;
                }
                let (peer, t, next) = (*peer, *mission_type, items.len() as u16);
                if *retries < MAX_RETRIES {
                    *retries += 1;
                    *deadline_ms = now_ms + ITEM_TIMEOUT_MS;
                    self.request(peer, t, next);
                } else {
                    self.fail_upload(
                        peer,
                        t,
                        MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                        true,
                    );
                }
            }
        }
    }
}

// ------------------------------------------------------------------------------------------
// Ground-station side
// ------------------------------------------------------------------------------------------

/// What a finished client operation produced.
#[derive(Debug, Clone, PartialEq)]
pub enum Completed {
    Downloaded {
        mission_type: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
    },
    Uploaded {
        mission_type: MavMissionType,
    },
    Cleared {
        mission_type: MavMissionType,
    },
    CurrentSet(u16),
}

/// Why a client operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClientError {
    #[error("no answer from the vehicle after {MAX_RETRIES} retries")]
    Timeout,
    #[error("the vehicle refused: {0:?}")]
    Rejected(MavMissionResult),
    #[error("another mission operation is in progress")]
    Busy,
    #[error("a plan has at most 65535 items")]
    TooManyItems,
    #[error("MAV_MISSION_TYPE_ALL can only be cleared")]
    InvalidType,
}

/// What the ground-station side reports.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientEvent {
    /// The operation started last has finished.
    Done(Result<Completed, ClientError>),
    /// The vehicle's `MISSION_CURRENT`.
    Current {
        seq: u16,
        total: u16,
        state: MissionState,
    },
    /// The vehicle's `MISSION_ITEM_REACHED`.
    ItemReached(u16),
}

#[derive(Debug, Clone)]
enum Op {
    Idle,
    ListRequested {
        mission_type: MavMissionType,
    },
    Downloading {
        mission_type: MavMissionType,
        count: u16,
        items: Vec<MISSION_ITEM_INT_DATA>,
    },
    Uploading {
        mission_type: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
    },
    Clearing {
        mission_type: MavMissionType,
    },
    SettingCurrent {
        seq: u16,
    },
}

/// The ground-station end of the mission protocol, talking to one vehicle.
#[derive(Debug, Clone)]
pub struct MissionClient {
    own: Peer,
    target: Peer,
    op: Op,
    /// What is resent on a timeout.
    last_sent: Option<MavMessage>,
    deadline_ms: u64,
    retries: u32,
    tx: VecDeque<MavMessage>,
    events: VecDeque<ClientEvent>,
}

impl MissionClient {
    /// A ground station `(own_sys, own_comp)` for the vehicle `(target_sys, target_comp)`.
    /// A `target_comp` of 0 accepts answers from any component of the target system.
    pub fn new(own_sys: u8, own_comp: u8, target_sys: u8, target_comp: u8) -> Self {
        Self {
            own: Peer {
                system: own_sys,
                component: own_comp,
            },
            target: Peer {
                system: target_sys,
                component: target_comp,
            },
            op: Op::Idle,
            last_sent: None,
            deadline_ms: 0,
            retries: 0,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    pub fn is_busy(&self) -> bool {
        !matches!(self.op, Op::Idle)
    }

    fn begin(&mut self, now_ms: u64, op: Op, msg: MavMessage, timeout_ms: u64) {
        self.op = op;
        self.retries = 0;
        self.send(now_ms, msg, timeout_ms);
    }

    fn send(&mut self, now_ms: u64, msg: MavMessage, timeout_ms: u64) {
        self.last_sent = Some(msg.clone());
        self.deadline_ms = now_ms + timeout_ms;
        self.tx.push_back(msg);
    }

    fn finish(&mut self, result: Result<Completed, ClientError>) {
        self.op = Op::Idle;
        self.last_sent = None;
        self.events.push_back(ClientEvent::Done(result));
    }

    /// Read the vehicle's flight plan (`mission_type` MISSION), fence or rally points.
    pub fn start_download(
        &mut self,
        now_ms: u64,
        mission_type: MavMissionType,
    ) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        if slot(mission_type).is_none() {
            return Err(ClientError::InvalidType);
        }
        let msg = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
        });
        self.begin(now_ms, Op::ListRequested { mission_type }, msg, TIMEOUT_MS);
        Ok(())
    }

    /// Write `items` as the vehicle's plan of `mission_type` (seq, target and type fields are
    /// filled in here). An empty list clears the plan (the spec's upload of count 0).
    pub fn start_upload(
        &mut self,
        now_ms: u64,
        mission_type: MavMissionType,
        mut items: Vec<MISSION_ITEM_INT_DATA>,
    ) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        if slot(mission_type).is_none() {
            return Err(ClientError::InvalidType);
        }
        if items.len() > u16::MAX as usize {
            return Err(ClientError::TooManyItems);
        }
        for (i, it) in items.iter_mut().enumerate() {
            it.seq = i as u16;
            it.target_system = self.target.system;
            it.target_component = self.target.component;
            it.mission_type = mission_type;
            it.current = (i == 0) as u8;
        }
        let msg = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
            opaque_id: 0,
        });
        self.begin(
            now_ms,
            Op::Uploading {
                mission_type,
                items,
            },
            msg,
            TIMEOUT_MS,
        );
        Ok(())
    }

    /// Clear the vehicle's plan of `mission_type` (`ALL` clears all three).
    pub fn start_clear(
        &mut self,
        now_ms: u64,
        mission_type: MavMissionType,
    ) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        let msg = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
        });
        self.begin(now_ms, Op::Clearing { mission_type }, msg, TIMEOUT_MS);
        Ok(())
    }

    /// Make item `seq` current (`MISSION_SET_CURRENT`; done when `MISSION_CURRENT` says so).
    pub fn start_set_current(&mut self, now_ms: u64, seq: u16) -> Result<(), ClientError> {
        if self.is_busy() {
            return Err(ClientError::Busy);
        }
        let msg = MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
            seq,
            target_system: self.target.system,
            target_component: self.target.component,
        });
        self.begin(now_ms, Op::SettingCurrent { seq }, msg, TIMEOUT_MS);
        Ok(())
    }

    /// Give up the operation in progress (an upload is cancelled on the vehicle too, which
    /// keeps its old plan). Emits `Done(Err(Rejected(OPERATION_CANCELLED)))`.
    pub fn cancel(&mut self) {
        let t = match &self.op {
            Op::Idle => return,
            Op::Uploading { mission_type, .. } => Some(*mission_type),
            _ => None,
        };
        if let Some(mission_type) = t {
            self.tx.push_back(self.ack_msg(
                mission_type,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            ));
        }
        self.finish(Err(ClientError::Rejected(
            MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
        )));
    }

    fn ack_msg(&self, mission_type: MavMissionType, result: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mavtype: result,
            mission_type,
            opaque_id: 0,
        })
    }

    fn request_msg(&self, mission_type: MavMissionType, seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type,
        })
    }

    pub fn poll_transmit(&mut self) -> Option<MavMessage> {
        self.tx.pop_front()
    }

    pub fn poll_event(&mut self) -> Option<ClientEvent> {
        self.events.pop_front()
    }

    /// When `handle_timeout` must next be called, ms.
    pub fn poll_timeout(&self) -> Option<u64> {
        (!matches!(self.op, Op::Idle)).then_some(self.deadline_ms)
    }

    fn is_from_target(&self, from_sys: u8, from_comp: u8) -> bool {
        from_sys == self.target.system
            && (self.target.component == COMP_ID_ALL || from_comp == self.target.component)
    }

    fn to_us(&self, target_system: u8, target_component: u8) -> bool {
        target_system == self.own.system
            && (target_component == self.own.component || target_component == COMP_ID_ALL)
    }

    /// Feed one received message. True if it was a mission-protocol message from the target
    /// vehicle (to us, or broadcast `MISSION_CURRENT`/`MISSION_ITEM_REACHED`).
    pub fn handle_message(
        &mut self,
        now_ms: u64,
        from_sys: u8,
        from_comp: u8,
        msg: &MavMessage,
    ) -> bool {
        if !self.is_from_target(from_sys, from_comp) {
            return false;
        }
        match msg {
            MavMessage::MISSION_CURRENT(m) => {
                self.events.push_back(ClientEvent::Current {
                    seq: m.seq,
                    total: m.total,
                    state: m.mission_state,
                });
                if let Op::SettingCurrent { seq } = self.op
                    && m.seq == seq
                {
                    self.finish(Ok(Completed::CurrentSet(seq)));
                }
            }
            MavMessage::MISSION_ITEM_REACHED(m) => {
                self.events.push_back(ClientEvent::ItemReached(m.seq));
            }
            MavMessage::MISSION_COUNT(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_count(now_ms, m.mission_type, m.count);
            }
            MavMessage::MISSION_ITEM_INT(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_item(now_ms, m.clone());
            }
            MavMessage::MISSION_ITEM(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_item(now_ms, item_from_legacy(m));
            }
            MavMessage::MISSION_REQUEST_INT(m)
                if self.to_us(m.target_system, m.target_component) =>
            {
                self.on_request(now_ms, m.mission_type, m.seq, false);
            }
            MavMessage::MISSION_REQUEST(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_request(now_ms, m.mission_type, m.seq, true);
            }
            MavMessage::MISSION_ACK(m) if self.to_us(m.target_system, m.target_component) => {
                self.on_ack(m.mission_type, m.mavtype);
            }
            _ => return false,
        }
        true
    }

    fn on_count(&mut self, now_ms: u64, t: MavMissionType, count: u16) {
        let Op::ListRequested { mission_type } = self.op else {
            return; // a repeated COUNT while downloading, or a stray one
        };
        if t != mission_type {
            return;
        }
        if count == 0 {
            self.tx
                .push_back(self.ack_msg(mission_type, MavMissionResult::MAV_MISSION_ACCEPTED));
            self.finish(Ok(Completed::Downloaded {
                mission_type,
                items: Vec::new(),
            }));
            return;
        }
        self.op = Op::Downloading {
            mission_type,
            count,
            items: Vec::with_capacity(count as usize),
        };
        self.retries = 0;
        let msg = self.request_msg(mission_type, 0);
        self.send(now_ms, msg, ITEM_TIMEOUT_MS);
    }

    fn on_item(&mut self, now_ms: u64, item: MISSION_ITEM_INT_DATA) {
        let Op::Downloading {
            mission_type,
            count,
            items,
        } = &mut self.op
        else {
            return;
        };
        if item.mission_type != *mission_type || item.seq as usize != items.len() {
            return; // duplicate or out of order: the timer asks again
        }
        let (mission_type, count) = (*mission_type, *count);
        let mut item = item;
        item.target_system = 0;
        item.target_component = 0;
        items.push(item);
        self.retries = 0;
        if items.len() as u16 == count {
            let items = std::mem::take(items);
            self.tx
                .push_back(self.ack_msg(mission_type, MavMissionResult::MAV_MISSION_ACCEPTED));
            self.finish(Ok(Completed::Downloaded {
                mission_type,
                items,
            }));
        } else {
            let next = items.len() as u16;
            let msg = self.request_msg(mission_type, next);
            self.send(now_ms, msg, ITEM_TIMEOUT_MS);
        }
    }

    fn on_request(&mut self, now_ms: u64, t: MavMissionType, seq: u16, legacy: bool) {
        let Op::Uploading {
            mission_type,
            items,
        } = &self.op
        else {
            return;
        };
        if t != *mission_type {
            return;
        }
        let Some(item) = items.get(seq as usize) else {
            return;
        };
        let msg = if legacy {
            MavMessage::MISSION_ITEM(item_to_legacy(item))
        } else {
            MavMessage::MISSION_ITEM_INT(item.clone())
        };
        self.retries = 0;
        self.send(now_ms, msg, TIMEOUT_MS);
    }

    fn on_ack(&mut self, t: MavMissionType, result: MavMissionResult) {
        let accepted = result == MavMissionResult::MAV_MISSION_ACCEPTED;
        match &self.op {
            Op::Uploading { mission_type, .. } if *mission_type == t => {
                let mission_type = *mission_type;
                self.finish(if accepted {
                    Ok(Completed::Uploaded { mission_type })
                } else {
                    Err(ClientError::Rejected(result))
                });
            }
            Op::Clearing { mission_type } if *mission_type == t => {
                let mission_type = *mission_type;
                self.finish(if accepted {
                    Ok(Completed::Cleared { mission_type })
                } else {
                    Err(ClientError::Rejected(result))
                });
            }
            Op::ListRequested { mission_type } | Op::Downloading { mission_type, .. }
                if *mission_type == t && !accepted =>
            {
                self.finish(Err(ClientError::Rejected(result)));
            }
            _ => {}
        }
    }

    /// Advance timers to `now_ms`: resend the last message (1500 ms, or 250 ms when waiting
    /// for an item), up to 5 times, then fail with [`ClientError::Timeout`].
    pub fn handle_timeout(&mut self, now_ms: u64) {
        if matches!(self.op, Op::Idle) || now_ms < self.deadline_ms {
            return;
        }
        if self.retries >= MAX_RETRIES {
            if let Op::Uploading { mission_type, .. } = self.op {
                // Tell the vehicle to drop the partial upload (it keeps its old plan).
                self.tx.push_back(self.ack_msg(
                    mission_type,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                ));
            }
            self.finish(Err(ClientError::Timeout));
            return;
        }
        self.retries += 1;
        let timeout = if matches!(self.op, Op::Downloading { .. }) {
            ITEM_TIMEOUT_MS
        } else {
            TIMEOUT_MS
        };
        if let Some(msg) = self.last_sent.clone() {
            self.send(now_ms, msg, timeout);
        }
    }
}

#[cfg(test)]
mod tests;
