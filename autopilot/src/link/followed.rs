//! The mission as the policy follows it: its download with the mission protocol, the gates
//! of the downloaded items around home, and which gate each item stands for (MISSION_CURRENT
//! names an item, the observation needs a gate).

use mavlink::dialects::common::{MavMissionType, MavSeverity};
use mission::Mission;
use mission::items::CMD_NAV_WAYPOINT;
use mission::protocol::{ClientEvent, Completed};

use super::{MISSION_RETRY_MS, PolicyLink};
use crate::contract::GateView;

#[derive(Debug, Clone)]
pub(super) struct FollowedMission {
    pub(super) gates: Vec<GateView>,
    /// For each mission item, the gate it stands for: the first waypoint at or after it (a
    /// take-off item leads to the first gate); `None` past the last gate.
    gate_of_item: Vec<Option<usize>>,
}

impl FollowedMission {
    /// The gates of a converted mission `m` and the gate of each of its `items`.
    pub(super) fn new(
        m: &Mission,
        items: &[mavlink::dialects::common::MISSION_ITEM_INT_DATA],
    ) -> FollowedMission {
        let gates: Vec<GateView> = m
            .gates
            .iter()
            .map(|g| GateView {
                center_ned_m: [g.center_ned_m.x, g.center_ned_m.y, g.center_ned_m.z],
                yaw_rad: g.yaw_rad,
                pitch_rad: g.pitch_rad,
                width_m: g.width_m,
                height_m: g.height_m,
            })
            .collect();
        // items_to_mission makes one gate per waypoint item, in order.
        let mut gate_of_item = vec![None; items.len()];
        let mut next_gate = gates.len();
        for (i, it) in items.iter().enumerate().rev() {
            if it.command as u16 == CMD_NAV_WAYPOINT {
                next_gate = next_gate.saturating_sub(1);
                gate_of_item[i] = Some(next_gate);
            } else if next_gate < gates.len() {
                gate_of_item[i] = Some(next_gate);
            }
        }
        FollowedMission {
            gates,
            gate_of_item,
        }
    }

    /// The gate item `seq` stands for.
    pub(super) fn gate_of_item(&self, seq: u16) -> Option<usize> {
        self.gate_of_item.get(usize::from(seq)).copied().flatten()
    }
}

impl PolicyLink {
    /// Number of gates of the followed mission, once loaded.
    pub fn gate_count(&self) -> Option<usize> {
        self.mission.as_ref().map(|m| m.gates.len())
    }

    /// The gate the policy flies to now (index into the mission's gates).
    pub fn current_gate(&self) -> Option<usize> {
        self.gate_of_item(self.current_item?)
    }

    /// The gate the newest state is answered for: the current item when that state arrived
    /// (so that the answer does not depend on which later messages a tick read first, and a
    /// lockstep flight is the same flight every time), else the current item now.
    pub(super) fn state_gate(&self) -> Option<usize> {
        let item = self.newest.as_ref().and_then(|s| s.item);
        self.gate_of_item(item.or(self.current_item)?)
    }

    fn gate_of_item(&self, seq: u16) -> Option<usize> {
        self.mission.as_ref()?.gate_of_item(seq)
    }

    pub(super) fn start_download(&mut self, now_ms: u64) {
        if self.client.is_busy() {
            // An operation is running; try when it is done.
            self.download_due_ms = Some(now_ms + MISSION_RETRY_MS);
            return;
        }
        match self
            .client
            .start_download(now_ms, MavMissionType::MAV_MISSION_TYPE_MISSION)
        {
            Ok(()) => self.download_due_ms = None,
            Err(_) => self.download_due_ms = Some(now_ms + MISSION_RETRY_MS),
        }
    }

    pub(super) fn drain_client(&mut self, now_ms: u64) {
        while let Some(m) = self.client.poll_transmit() {
            self.tx.push_back(m);
        }
        while let Some(ev) = self.client.poll_event() {
            match ev {
                ClientEvent::Done(Ok(Completed::Downloaded { items, .. })) => {
                    self.raw_items = Some(items);
                    self.rebuild_mission(true);
                }
                ClientEvent::Done(Ok(_)) => {}
                ClientEvent::Done(Err(e)) => {
                    self.say(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("autopilot: mission download failed: {e}"),
                    );
                    self.download_due_ms = Some(now_ms + MISSION_RETRY_MS);
                }
                ClientEvent::Current { .. } | ClientEvent::ItemReached(_) => {}
            }
        }
        while let Some(m) = self.client.poll_transmit() {
            self.tx.push_back(m);
        }
    }

    /// Converts the downloaded items to gates around home (when both are there).
    pub(super) fn rebuild_mission(&mut self, announce: bool) {
        let (Some(home), Some(items)) = (self.home, self.raw_items.as_ref()) else {
            return;
        };
        match mission::items_to_mission(home, items) {
            Ok(m) => {
                let followed = FollowedMission::new(&m, items);
                if announce {
                    self.counters.missions_loaded += 1;
                    self.say(
                        MavSeverity::MAV_SEVERITY_INFO,
                        &format!(
                            "autopilot: mission of {} items, {} gates",
                            items.len(),
                            followed.gates.len()
                        ),
                    );
                }
                self.mission = Some(followed);
            }
            Err(e) => {
                self.mission = None;
                self.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("autopilot: mission refused: {e}"),
                );
            }
        }
    }
}
