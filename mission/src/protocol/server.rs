//! The vehicle's end of the mission protocol: [`MissionServer`].

use super::*;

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
    /// Every item of an upload passed the item check but the plan as a whole did not (the
    /// plan check, e.g. a fence polygon whose vertex count does not match its vertices): the
    /// upload was refused with `error.result` and the old plan is still in place. `error`
    /// names the item and the field, for the operator's STATUSTEXT.
    PlanRefused {
        mission_type: MavMissionType,
        error: ItemError,
    },
}

/// Item check applied to every received item, with the vehicle's home when it is known
/// ([`MissionServer::set_home`]): `Err(result)` refuses the upload with that `MISSION_ACK`
/// result.
pub type ItemCheck =
    fn(MavMissionType, &MISSION_ITEM_INT_DATA, Option<&crate::Geo>) -> Result<(), MavMissionResult>;

/// Check of a whole received plan, run once its last item has arrived and before it replaces
/// the stored one: `Err` refuses the upload with the error's `MISSION_ACK` result (and a
/// [`ServerEvent::PlanRefused`] that says why). For what one item cannot tell alone: how the
/// items of a fence polygon belong together.
pub type PlanCheck = fn(MavMissionType, &[MISSION_ITEM_INT_DATA]) -> Result<(), ItemError>;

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
        /// When the uploading peer was last heard, for [`UPLOAD_TIMEOUT_MS`].
        last_recv_ms: u64,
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
    plan_check: Option<PlanCheck>,
    /// The vehicle's home, for the item check.
    home: Option<crate::Geo>,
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
            plan_check: None,
            home: None,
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

    /// The vehicle's home, against which items in AMSL frames are checked (none: such items
    /// are refused, their height above home cannot be judged).
    pub fn set_home(&mut self, home: crate::Geo) {
        self.home = Some(home);
    }

    /// Check every completed upload as a whole with `check` (none by default).
    pub fn with_plan_check(mut self, check: PlanCheck) -> Self {
        self.plan_check = Some(check);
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
            last_recv_ms: now_ms,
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
            last_recv_ms,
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
        *last_recv_ms = now_ms;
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
        if let Err(result) = (self.check)(mission_type, &item, self.home.as_ref()) {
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
            if let Some(Err(error)) = self.plan_check.map(|c| c(mission_type, &items)) {
                self.state = ServerState::Idle;
                self.ack(peer, mission_type, error.result);
                self.events.push_back(ServerEvent::PlanRefused {
                    mission_type,
                    error,
                });
                return;
            }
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
                last_recv_ms,
                ..
            } => {
                if now_ms < *deadline_ms {
                    return;
                }
                let (peer, t, next) = (*peer, *mission_type, items.len() as u16);
                // PX4 re-requests every 250 ms for as long as the sender was heard within
                // its protocol timeout (5 s), then gives up.
                if now_ms.saturating_sub(*last_recv_ms) < UPLOAD_TIMEOUT_MS {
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
