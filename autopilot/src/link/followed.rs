//! The mission as the policy follows it: the gates of the downloaded items, and which gate
//! each item stands for (MISSION_CURRENT names an item, the observation needs a gate).

use mission::Mission;
use mission::items::CMD_NAV_WAYPOINT;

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
