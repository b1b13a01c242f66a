//! Routing between the ground station's link and the policy link, by target system and
//! component, so that a ground station reaches the autopilot (component 191, the policy
//! contract's `policy_wire::ids::AUTOPILOT_COMPID`) through the vehicle, as a ground station
//! reaches a companion computer through PX4.
//!
//! PX4 (`src/modules/mavlink/mavlink_main.cpp`, `Mavlink::forward_message`, called from
//! `Mavlink::handle_message` for every message received on an instance with forwarding on)
//! passes a message to the other instances unless it is addressed to PX4 itself (its system
//! and component), never forwards HEARTBEAT unless asked to (`forward_heartbeats_enabled`), and
//! hands it to an instance only when that instance has seen the target component
//! (`MavlinkReceiver::component_was_seen`, `mavlink_receiver.cpp`: any component for a
//! broadcast). Frames are passed on as they came (header, sequence number and all), as PX4's
//! `pass_message` and mavlink-router do. Here:
//!
//! - GCS -> policy link: a message whose target is this system (or every system, 0) and the
//!   autopilot's component goes to the autopilot only; one whose target component is 0
//!   (broadcast) goes to both (the vehicle serves it too); anything else stays here. The
//!   autopilot must be there (bound and heard: the "component was seen" of PX4). Messages
//!   without a target (a ground station's HEARTBEAT, SYSTEM_TIME...) are not forwarded: the
//!   autopilot has no use for them, and its link carries the control loop.
//! - policy link -> GCS: a message of the bound autopilot (only its frames reach this code,
//!   `Vehicle::handle_datagram_from`) addressed to another system (the ground station's
//!   COMMAND_ACK, FILE_TRANSFER_PROTOCOL) or to none (STATUSTEXT, PARAM_VALUE,
//!   PARAM_EXT_VALUE) goes to the ground station as well; its HEARTBEAT does not (PX4's
//!   default), nor its HIL_ACTUATOR_CONTROLS (the control stream, the vehicle's by contract).
//!   The vehicle still handles every policy-link message as before: routing only adds frames
//!   on the GCS link, so a flight with no ground-station traffic flies as it did.
//!
//! Bounded: at most [`MAX_ROUTED_PER_WINDOW`] frames each way per [`ROUTE_WINDOW_US`] of wall
//! time; beyond that frames are dropped and counted (`RouteStats::dropped`).

use mavlink::Message;
use mavlink::dialects::common::MavMessage;

use super::{COMP_ID, Link, Vehicle};
use policy_wire::ids::AUTOPILOT_COMPID;

/// The window of the routing bound, us of wall time.
pub const ROUTE_WINDOW_US: u64 = 100_000;
/// Frames routed each way per window: 10,000 a second, some forty times what an FTP upload
/// through pymavlink (five 239-byte writes in flight) needs on loopback, far below what would
/// crowd the control stream's socket buffers.
pub const MAX_ROUTED_PER_WINDOW: u32 = 1_000;

/// Counters of the router.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RouteStats {
    /// Ground-station frames passed to the autopilot.
    pub to_autopilot: u64,
    /// Autopilot frames passed to the ground station.
    pub to_gcs: u64,
    /// Frames that would have been routed but were over the bound.
    pub dropped: u64,
}

/// Where a ground-station message goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GcsRoute {
    /// The vehicle only.
    Vehicle,
    /// The autopilot only.
    Autopilot,
    /// Both (a broadcast to every component of this system).
    Both,
}

/// Where a message from the ground station goes, for vehicle `sysid` (see the module docs).
pub fn gcs_route(sysid: u8, msg: &MavMessage) -> GcsRoute {
    if matches!(msg, MavMessage::HEARTBEAT(_)) {
        return GcsRoute::Vehicle;
    }
    match (msg.target_system_id(), msg.target_component_id()) {
        (Some(s), Some(c)) if s == sysid || s == 0 => match c {
            AUTOPILOT_COMPID => GcsRoute::Autopilot,
            0 => GcsRoute::Both,
            _ => GcsRoute::Vehicle,
        },
        _ => GcsRoute::Vehicle,
    }
}

/// Whether a message of the bound autopilot also goes to the ground station.
pub fn autopilot_to_gcs(sysid: u8, msg: &MavMessage) -> bool {
    if matches!(
        msg,
        MavMessage::HEARTBEAT(_) | MavMessage::HIL_ACTUATOR_CONTROLS(_)
    ) {
        return false;
    }
    match msg.target_system_id() {
        // Addressed to this vehicle (its flight controller or any of its components): ours.
        Some(s) if s == sysid => msg
            .target_component_id()
            .is_some_and(|c| c != COMP_ID && c != 0 && c != AUTOPILOT_COMPID),
        Some(_) => true,
        None => true,
    }
}

/// The routing bound's state.
#[derive(Debug, Default, Clone)]
pub struct Router {
    window_start_us: u64,
    /// Frames routed in this window: to the autopilot, to the ground station.
    used: [u32; 2],
    pub stats: RouteStats,
}

impl Router {
    /// Whether one more frame may go to `link` at `wall_us`.
    fn admit(&mut self, link: Link, wall_us: u64) -> bool {
        if wall_us.saturating_sub(self.window_start_us) >= ROUTE_WINDOW_US {
            self.window_start_us = wall_us;
            self.used = [0; 2];
        }
        let i = match link {
            Link::Policy => 0,
            Link::Gcs => 1,
        };
        if self.used[i] >= MAX_ROUTED_PER_WINDOW {
            self.stats.dropped += 1;
            return false;
        }
        self.used[i] += 1;
        true
    }
}

impl Vehicle {
    /// Passes the frame `raw` (as it came) on to `link` if the bound allows; counts it.
    pub(super) fn route(&mut self, link: Link, wall_us: u64, raw: &[u8]) {
        if link == Link::Policy && !self.policy_present(wall_us) {
            // Nobody to pass it to: not forwarded, as PX4 forwards only to a component it has
            // seen.
            return;
        }
        if !self.router.admit(link, wall_us) {
            return;
        }
        match link {
            Link::Policy => {
                self.router.stats.to_autopilot += 1;
                self.stats.policy.sent_frames += 1;
            }
            Link::Gcs => {
                self.router.stats.to_gcs += 1;
                self.stats.gcs.sent_frames += 1;
            }
        }
        self.out.push_back((link, raw.to_vec()));
    }

    /// The router's counters.
    pub fn route_stats(&self) -> RouteStats {
        self.router.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn command(sys: u8, comp: u8) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: sys,
            target_component: comp,
            command: MavCmd::MAV_CMD_USER_1,
            ..Default::default()
        })
    }

    #[test]
    fn ground_station_messages_go_by_target() {
        assert_eq!(gcs_route(1, &command(1, 191)), GcsRoute::Autopilot);
        assert_eq!(gcs_route(1, &command(0, 191)), GcsRoute::Autopilot);
        assert_eq!(gcs_route(1, &command(1, 0)), GcsRoute::Both);
        assert_eq!(gcs_route(1, &command(1, 1)), GcsRoute::Vehicle);
        // Another system's, or no target at all: not the autopilot's.
        assert_eq!(gcs_route(1, &command(2, 191)), GcsRoute::Vehicle);
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert_eq!(gcs_route(1, &hb), GcsRoute::Vehicle);
        let ftp = MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
            target_network: 0,
            target_system: 1,
            target_component: 191,
            payload: [0; 251],
        });
        assert_eq!(gcs_route(1, &ftp), GcsRoute::Autopilot);
    }

    #[test]
    fn autopilot_replies_go_to_the_ground_station_its_control_stays() {
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            target_system: 255,
            target_component: 190,
            ..Default::default()
        });
        assert!(autopilot_to_gcs(1, &ack));
        let text = MavMessage::STATUSTEXT(STATUSTEXT_DATA::default());
        assert!(autopilot_to_gcs(1, &text));
        let pv = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA::default());
        assert!(autopilot_to_gcs(1, &pv));
        // The vehicle's own: the interval request, the mission download, the control stream.
        assert!(!autopilot_to_gcs(1, &command(1, 1)));
        let hil = MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA::default());
        assert!(!autopilot_to_gcs(1, &hil));
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert!(!autopilot_to_gcs(1, &hb));
    }

    #[test]
    fn the_bound_drops_and_counts_past_the_window_then_admits_again() {
        let mut r = Router::default();
        for _ in 0..MAX_ROUTED_PER_WINDOW {
            assert!(r.admit(Link::Policy, 10));
        }
        assert!(!r.admit(Link::Policy, 10));
        // The other direction has its own budget.
        assert!(r.admit(Link::Gcs, 10));
        assert_eq!(r.stats.dropped, 1);
        assert!(r.admit(Link::Policy, 10 + ROUTE_WINDOW_US));
    }

    /// Through a whole vehicle: the ground station's command for component 191 reaches the
    /// bound autopilot byte for byte (its own header kept), the autopilot's answer reaches the
    /// ground station, and a foreign sender on the policy link is still refused and routes
    /// nothing.
    #[test]
    fn a_vehicle_routes_between_its_ground_station_and_its_autopilot() {
        use super::super::test_sim::*;
        use crate::vehicle::wire::{LinkStats, decode_datagram, encode_v2};
        use std::net::SocketAddr;
        let autopilot: SocketAddr = "127.0.0.1:40011".parse().unwrap();
        let rogue: SocketAddr = "127.0.0.1:40012".parse().unwrap();
        let mut s = Sim::new();
        let drain = |s: &mut Sim| {
            let mut out = Vec::new();
            let mut st = LinkStats::default();
            while let Some((link, bytes)) = s.v.poll_transmit() {
                for f in decode_datagram(&bytes, &mut st) {
                    out.push((link, f.header.system_id as u8, f.header.component_id, f.msg));
                }
            }
            out
        };
        // Nobody bound yet: nothing to pass it to.
        let cmd = encode_v2(GCS_SYS, GCS_COMP, 7, &command(1, 191));
        s.v.handle_datagram(Link::Gcs, 0, &cmd);
        assert!(drain(&mut s).iter().all(|(l, ..)| *l == Link::Gcs));
        assert_eq!(s.v.route_stats(), RouteStats::default());
        // The autopilot binds.
        let hb = encode_v2(1, 191, 0, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        s.v.handle_datagram_from(Link::Policy, autopilot, 0, &hb);
        drain(&mut s);
        s.v.handle_datagram(Link::Gcs, 0, &cmd);
        let out = drain(&mut s);
        let routed: Vec<_> = out.iter().filter(|(l, ..)| *l == Link::Policy).collect();
        assert_eq!(routed.len(), 1, "{out:?}");
        assert_eq!((routed[0].1, routed[0].2), (GCS_SYS, GCS_COMP));
        assert_eq!(routed[0].3, command(1, 191));
        // The vehicle did not take it for itself (no COMMAND_ACK of its own).
        assert!(
            !out.iter()
                .any(|(l, _, _, m)| *l == Link::Gcs && matches!(m, MavMessage::COMMAND_ACK(_)))
        );
        // The autopilot's answer goes to the ground station; its heartbeat does not.
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_USER_1,
            result: MavResult::MAV_RESULT_ACCEPTED,
            target_system: GCS_SYS,
            target_component: GCS_COMP,
            ..Default::default()
        });
        let b = encode_v2(1, 191, 1, &ack);
        s.v.handle_datagram_from(Link::Policy, autopilot, 0, &b);
        s.v.handle_datagram_from(Link::Policy, autopilot, 0, &hb);
        let out = drain(&mut s);
        assert_eq!(out.len(), 1, "{out:?}");
        assert_eq!(out[0].0, Link::Gcs);
        assert_eq!((out[0].1, out[0].2), (1, 191));
        assert_eq!(out[0].3, ack);
        // A rogue on the policy link with the autopilot's ids: refused, nothing routed.
        s.v.handle_datagram_from(Link::Policy, rogue, 0, &b);
        assert!(
            drain(&mut s)
                .iter()
                .all(|(_, _, _, m)| !matches!(m, MavMessage::COMMAND_ACK(_)))
        );
        assert_eq!(s.v.stats().policy_foreign_refused, 1);
        assert_eq!(s.v.route_stats().to_autopilot, 1);
        assert_eq!(s.v.route_stats().to_gcs, 1);
    }
}
