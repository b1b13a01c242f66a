//! The MAVLink mission protocol (mavlink.io "Mission Protocol") as sans-IO state machines for
//! both ends: [`MissionServer`] on the vehicle, [`MissionClient`] on the ground station.
//!
//! No sockets and no clock: the driver passes every received message with the time and the
//! sender's ids to `handle_message`, calls `handle_timeout` when the time of `poll_timeout`
//! has come, and sends whatever `poll_transmit` yields (targeted messages carry their
//! destination in `target_system`/`target_component`). Outcomes come out of `poll_event`.
//!
//! Timeouts and retries are the spec's ("Timeouts and Retries"): 1500 ms for a reply in
//! general, 250 ms for a mission item after a request, 5 retries, then the transfer fails;
//! the vehicle, receiving an upload, re-requests every 250 ms and gives up after 5 s without
//! a message from the uploader, as PX4 does ([`UPLOAD_TIMEOUT_MS`]).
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

use crate::items::{ItemError, vehicle_check};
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
/// Resends before a transfer fails (spec), on the ground-station side.
pub const MAX_RETRIES: u32 = 5;
/// The vehicle gives up an upload when the uploader has been silent this long, ms, and
/// re-requests the item it needs every [`ITEM_TIMEOUT_MS`] until then: PX4's
/// `MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT` (5 s since the last message received) and
/// `MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT` (250 ms), `src/modules/mavlink/mavlink_mission.h`,
/// applied in `MavlinkMissionManager::send` (`mavlink_mission.cpp`). Five retries of 250 ms
/// (1.5 s) gave up a transfer that PX4 would have finished on a link with a 2 s gap.
pub const UPLOAD_TIMEOUT_MS: u64 = 5000;
/// Largest plan a vehicle accepts (answered with `MAV_MISSION_NO_SPACE` beyond), and the
/// largest `.plan` file read. PX4's is its dataman's `CONFIG_NUM_MISSION_ITMES_SUPPORTED`
/// (`src/modules/dataman/Kconfig`): 1000 on most flight-controller boards
/// (`boards/px4/fmu-v6x/default.px4board`), 10000 in SITL (`boards/px4/sitl/default.px4board`);
/// ours sits between, about ten times the items of the largest generated mission (`mission
/// generate`: 200 gates).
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

mod client;
mod server;

pub use client::{ClientError, ClientEvent, Completed, MissionClient};
pub use server::{MissionServer, ServerEvent};

#[cfg(test)]
mod tests;
