//! The viewer's ground station as a sans-IO state machine: datagrams and time in, datagrams
//! out, and what it knows of each vehicle for the page. No sockets, no clock: the driver
//! passes `now_ms` (any monotonic milliseconds) and the link a datagram came on.
//!
//! What it does, as QGroundControl does with a new vehicle:
//! - sends its own HEARTBEAT (`MAV_TYPE_GCS`, sysid 255, compid 190, QGC's ids) at 1 Hz to
//!   every vehicle it has heard;
//! - on a vehicle's first heartbeat asks for the streams the view needs with
//!   `MAV_CMD_SET_MESSAGE_INTERVAL` ([`STREAMS`]), one command at a time per vehicle, each
//!   sent again after [`COMMAND_TIMEOUT_MS`], [`COMMAND_TRIES`] times in all (QGC's `Vehicle`
//!   queues a vehicle's commands one at a time too, `_mavCommandMaxRetryCount` 3 tries,
//!   `_mavCommandAckTimeoutMSecs` 3000 ms, `src/Vehicle/Vehicle.h`, `Vehicle.cc`; we wait one
//!   second, the link being loopback), and again when the vehicle comes back after a silence;
//! - downloads the mission with `MISSION_REQUEST_LIST` / `MISSION_REQUEST_INT` through
//!   [`mission::MissionClient`], whose timeouts are QGroundControl's `PlanManager`'s
//!   (`src/MissionManager/PlanManager.h`: `_ackTimeoutMilliseconds` 1500 for the list and the
//!   count, `_retryTimeoutMilliseconds` 250 while it asks for items, `_maxRetryCount` 5), and
//!   downloads it again when `MISSION_CURRENT.total` says the plan changed;
//! - tells who flies from the vehicle's mode (PX4's `AUTO.EXTERNAL1`, sitl's "Neural
//!   Control") and the STATUSTEXTs sitl sends when control changes hands ("Policy in control",
//!   "Own controller in control", `sitl/src/vehicle/core.rs`).
//!
//! Bounded: at most [`MAX_VEHICLES`] vehicles (others are counted, not tracked), a trail of at
//! most [`TRAIL_CAP`] points each. Every frame is checked (finite, plausible values); what is
//! dropped is counted in [`StationCounts`].

use std::collections::{BTreeMap, VecDeque};
use std::net::SocketAddr;

use mavlink::dialects::common::*;
use mission::protocol::Completed;
use mission::{ClientEvent, Geo, Mission, MissionClient};
use nalgebra::Vector3;

use crate::wire::{WireCounts, decode_datagram, encode_v2};

/// The viewer's system id: 255, what QGroundControl and MAVProxy use by default.
pub const OWN_SYSID: u8 = 255;
/// `MAV_COMP_ID_MISSIONPLANNER`, QGroundControl's component id.
pub const OWN_COMPID: u8 = 190;
/// Most vehicles drawn at once (issue 21: up to 64).
pub const MAX_VEHICLES: usize = 64;
/// Most trail points kept per vehicle (the newest; one point per 0.1 m moved, so about 500 m
/// of flight, more than a default mission's 250 m).
pub const TRAIL_CAP: usize = 5000;
/// A new trail point when the vehicle has moved this far from the last one, m.
pub const TRAIL_STEP_M: f64 = 0.1;
/// GCS heartbeat period, ms (MAVLink's 1 Hz).
pub const HEARTBEAT_PERIOD_MS: u64 = 1000;
/// A vehicle silent this long is shown as lost, and asked for its streams again when it comes
/// back, ms (QGC's `VehicleLinkManager::_heartbeatMaxElpasedMSecs`, 3500 ms: "comm loss").
pub const LOST_AFTER_MS: u64 = 3500;
/// Time to wait for a COMMAND_ACK before resending, ms.
pub const COMMAND_TIMEOUT_MS: u64 = 1000;
/// Times one command is sent before it is given up (QGC's `_mavCommandMaxRetryCount`).
pub const COMMAND_TRIES: u32 = 3;
/// Wait after a failed mission download before the next try, ms; at most this many tries.
pub const DOWNLOAD_RETRY_MS: u64 = 3000;
pub const DOWNLOAD_TRIES: u32 = 5;
/// Largest |coordinate| taken from a position message, m: beyond, a value is garbage.
pub const MAX_POSITION_M: f64 = 1.0e6;

/// PX4's `custom_mode`: main mode in bits 16-23, sub mode in 24-31
/// (`src/modules/commander/px4_custom_mode.h`, `union px4_custom_mode`).
const PX4_MAIN_AUTO: u8 = 4;
/// `PX4_CUSTOM_SUB_MODE_EXTERNAL1`, the mode sitl offers as "Neural Control".
const PX4_SUB_EXTERNAL1: u8 = 11;

/// The streams the view asks for: (message id, rate Hz). Position and attitude at 50 Hz
/// (issue 21: at least 30); MISSION_CURRENT for the current gate, HOME_POSITION for the frame.
/// HEARTBEAT is not asked for: PX4 always sends it at 1 Hz and answers a request for its
/// interval with FAILED (`MavlinkReceiver::set_message_interval`).
pub const STREAMS: [(u32, f64); 4] = [
    (LOCAL_POSITION_NED_DATA::ID, 50.0),
    (ATTITUDE_QUATERNION_DATA::ID, 50.0),
    (MISSION_CURRENT_DATA::ID, 2.0),
    (HOME_POSITION_DATA::ID, 1.0),
];

use mavlink::MessageData;

/// Who moves the motors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Flier {
    /// The flight controller's own controller.
    Own,
    /// The policy (through the autopilot).
    Policy,
}

/// Counters of the ground station.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StationCounts {
    pub wire: WireCounts,
    /// Values that were not finite or not plausible (dropped).
    pub bad_values: u64,
    /// Frames from systems past [`MAX_VEHICLES`] (dropped).
    pub vehicles_refused: u64,
    /// Stream requests the vehicle refused (COMMAND_ACK not ACCEPTED) or never answered.
    pub streams_refused: u64,
    /// Mission downloads finished, and failed.
    pub missions_downloaded: u64,
    pub missions_failed: u64,
}

/// What the station knows of one vehicle.
#[derive(Debug, Clone)]
pub struct Tracked {
    pub sysid: u8,
    pub compid: u8,
    /// Which of the driver's links, and the address it talks from.
    pub link: usize,
    pub addr: SocketAddr,
    pub last_heard_ms: u64,
    pub custom_mode: u32,
    pub armed: bool,
    pub flier: Flier,
    /// Local NED position, m, and attitude quaternion (w, x, y, z), body FRD to NED.
    pub pos_ned_m: Option<Vector3<f64>>,
    pub q: Option<[f64; 4]>,
    /// Home: geodetic and in the local frame.
    pub home: Option<(Geo, Vector3<f64>)>,
    /// MISSION_CURRENT: the current item and the plan's size.
    pub current_item: Option<u16>,
    pub mission_total: Option<u16>,
    /// The downloaded plan's items and, once home is known, its gates.
    pub items: Option<Vec<MISSION_ITEM_INT_DATA>>,
    pub mission: Option<Mission>,
    pub trail: VecDeque<[f32; 3]>,
    client: MissionClient,
    download_tries: u32,
    next_download_ms: u64,
    /// Stream requests still to be acknowledged: index into [`STREAMS`], tries, deadline.
    pending_stream: Option<(usize, u32, u64)>,
    next_stream: usize,
}

impl Tracked {
    fn new(sysid: u8, compid: u8, link: usize, addr: SocketAddr, now_ms: u64) -> Self {
        Tracked {
            sysid,
            compid,
            link,
            addr,
            last_heard_ms: now_ms,
            custom_mode: 0,
            armed: false,
            flier: Flier::Own,
            pos_ned_m: None,
            q: None,
            home: None,
            current_item: None,
            mission_total: None,
            items: None,
            mission: None,
            trail: VecDeque::new(),
            client: MissionClient::new(OWN_SYSID, OWN_COMPID, sysid, compid),
            download_tries: 0,
            next_download_ms: now_ms,
            pending_stream: None,
            next_stream: 0,
        }
    }

    /// Silent for [`LOST_AFTER_MS`].
    pub fn lost(&self, now_ms: u64) -> bool {
        now_ms.saturating_sub(self.last_heard_ms) > LOST_AFTER_MS
    }

    /// The gate (index into the mission's gates) the current mission item is, or the next
    /// gate after it (a take-off item before the first gate: gate 0).
    pub fn current_gate(&self) -> Option<usize> {
        let (items, seq) = (self.items.as_ref()?, self.current_item? as usize);
        Some(
            items
                .iter()
                .take(seq.min(items.len()))
                .filter(|it| it.command == MavCmd::MAV_CMD_NAV_WAYPOINT)
                .count(),
        )
    }

    /// The PX4 mode's name (main and sub mode of `custom_mode`).
    pub fn mode_name(&self) -> &'static str {
        mode_name(self.custom_mode)
    }

    fn push_trail(&mut self, p: &Vector3<f64>) {
        let far = self.trail.back().is_none_or(|l| {
            let d = Vector3::new(l[0] as f64, l[1] as f64, l[2] as f64) - p;
            d.norm() >= TRAIL_STEP_M
        });
        if far {
            if self.trail.len() >= TRAIL_CAP {
                self.trail.pop_front();
            }
            self.trail.push_back([p.x as f32, p.y as f32, p.z as f32]);
        }
    }

    /// The gates of the downloaded items in the frame whose origin is home's.
    fn update_mission(&mut self) {
        if let (Some(items), Some((home, home_ned))) = (&self.items, &self.home) {
            // The local frame's origin: home less its local offset (HOME_POSITION's x, y, z,
            // PX4's `HomePosition::fillLocalHomePos`); gates are then in the same local NED
            // frame as LOCAL_POSITION_NED.
            let origin = home.from_ned(&-home_ned);
            self.mission = mission::items_to_mission(origin, items).ok();
        }
    }
}

/// PX4's `AUTO.EXTERNAL1`, where the policy flies.
fn is_external1(custom_mode: u32) -> bool {
    ((custom_mode >> 16) & 0xff) as u8 == PX4_MAIN_AUTO
        && ((custom_mode >> 24) & 0xff) as u8 == PX4_SUB_EXTERNAL1
}

/// Name of PX4's mode `custom_mode` (`px4_custom_mode.h`).
pub fn mode_name(custom_mode: u32) -> &'static str {
    let main = ((custom_mode >> 16) & 0xff) as u8;
    let sub = ((custom_mode >> 24) & 0xff) as u8;
    match (main, sub) {
        (1, _) => "Manual",
        (2, _) => "Altitude",
        (3, 1) => "Orbit",
        (3, _) => "Position",
        (4, 1) => "Ready",
        (4, 2) => "Takeoff",
        (4, 3) => "Hold",
        (4, 4) => "Mission",
        (4, 5) => "Return",
        (4, 6) => "Land",
        (4, 11) => "Neural Control",
        (4, _) => "Auto",
        (5, _) => "Acro",
        (6, _) => "Offboard",
        (7, _) => "Stabilized",
        (10, _) => "Termination",
        _ => "Unknown",
    }
}

/// One outgoing datagram: which link, to whom, the bytes.
pub type Transmit = (usize, SocketAddr, Vec<u8>);

/// The ground station.
#[derive(Debug, Default)]
pub struct Station {
    pub vehicles: BTreeMap<u8, Tracked>,
    pub counts: StationCounts,
    seq: u8,
    next_heartbeat_ms: u64,
    tx: VecDeque<Transmit>,
    /// Bumped whenever what the page draws besides poses changes (a mission, a home).
    pub scene_version: u64,
    /// Passive: sends nothing (a replay of a log).
    passive: bool,
}

impl Station {
    pub fn new() -> Self {
        Self::default()
    }

    /// A station that only listens: the replay of a log goes through the same decoding.
    pub fn passive() -> Self {
        Station {
            passive: true,
            ..Self::default()
        }
    }

    pub fn poll_transmit(&mut self) -> Option<Transmit> {
        self.tx.pop_front()
    }

    fn send(&mut self, link: usize, addr: SocketAddr, msg: &MavMessage) {
        if self.passive {
            return;
        }
        let b = encode_v2(OWN_SYSID, OWN_COMPID, self.seq, msg);
        self.seq = self.seq.wrapping_add(1);
        self.tx.push_back((link, addr, b));
    }

    /// One datagram received on `link` from `from`.
    pub fn handle_datagram(&mut self, now_ms: u64, link: usize, from: SocketAddr, bytes: &[u8]) {
        for f in decode_datagram(bytes, &mut self.counts.wire) {
            self.handle_message(now_ms, link, from, f.sysid, f.compid, &f.msg);
        }
    }

    /// One decoded message (also the entry for a log's frames).
    pub fn handle_message(
        &mut self,
        now_ms: u64,
        link: usize,
        from: SocketAddr,
        sysid: u8,
        compid: u8,
        msg: &MavMessage,
    ) {
        if sysid == OWN_SYSID && compid == OWN_COMPID {
            return; // our own frames, as a log of both directions holds them
        }
        if let MavMessage::HEARTBEAT(hb) = msg {
            // A vehicle is what sends a heartbeat of a flight controller: not another ground
            // station (QGC's `MultiVehicleManager::_vehicleHeartbeatInfo` makes no vehicle of
            // MAV_TYPE_GCS, ONBOARD_CONTROLLER, GIMBAL or ADSB), and here also no component
            // without an autopilot (MAV_AUTOPILOT_INVALID: the autopilot process, a camera).
            if matches!(
                hb.mavtype,
                MavType::MAV_TYPE_GCS
                    | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                    | MavType::MAV_TYPE_GIMBAL
                    | MavType::MAV_TYPE_ADSB
            ) || hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID
            {
                return;
            }
            if !self.vehicles.contains_key(&sysid) {
                if self.vehicles.len() >= MAX_VEHICLES {
                    self.counts.vehicles_refused += 1;
                    return;
                }
                self.vehicles
                    .insert(sysid, Tracked::new(sysid, compid, link, from, now_ms));
                self.scene_version += 1;
            }
            let v = self.vehicles.get_mut(&sysid).expect("inserted above");
            if v.compid != compid {
                return;
            }
            if v.lost(now_ms) && !self.passive {
                // Back after a silence (a restarted vehicle): its streams and plan again.
                v.next_stream = 0;
                v.pending_stream = None;
                v.download_tries = 0;
                v.items = None;
                v.mission = None;
                v.next_download_ms = now_ms;
                self.scene_version += 1;
            }
            v.last_heard_ms = now_ms;
            v.link = link;
            v.addr = from;
            let was_external = is_external1(v.custom_mode);
            v.custom_mode = hb.custom_mode;
            v.armed = hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            // The policy flies in EXTERNAL1; leaving it (a PX4 vehicle says nothing else) or
            // disarming hands back to the own controller; in a mission the STATUSTEXTs tell.
            if is_external1(hb.custom_mode) {
                v.flier = Flier::Policy;
            } else if was_external || !v.armed {
                v.flier = Flier::Own;
            }
            self.service(now_ms, sysid);
            return;
        }
        let Some(v) = self.vehicles.get_mut(&sysid) else {
            return;
        };
        // The autopilot process (compid 191) speaks through the vehicle too (its STATUSTEXTs).
        if let MavMessage::STATUSTEXT(t) = msg {
            let text: Vec<u8> = t.text.iter().copied().take_while(|&b| b != 0).collect();
            let text = String::from_utf8_lossy(&text);
            if text.starts_with("Policy in control") {
                v.flier = Flier::Policy;
            } else if text.starts_with("Own controller in control")
                || text.starts_with("Failsafe: policy")
            {
                v.flier = Flier::Own;
            }
            return;
        }
        if compid != v.compid {
            return;
        }
        let mut bad = false;
        let mut scene = false;
        match msg {
            MavMessage::LOCAL_POSITION_NED(m) => {
                let p = Vector3::new(m.x as f64, m.y as f64, m.z as f64);
                if p.iter().all(|c| c.is_finite() && c.abs() < MAX_POSITION_M) {
                    v.pos_ned_m = Some(p);
                    v.push_trail(&p);
                } else {
                    bad = true;
                }
            }
            MavMessage::ATTITUDE_QUATERNION(m) => {
                let q = [m.q1 as f64, m.q2 as f64, m.q3 as f64, m.q4 as f64];
                let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
                if n.is_finite() && (0.5..2.0).contains(&n) {
                    v.q = Some(q.map(|c| c / n));
                } else {
                    bad = true;
                }
            }
            MavMessage::HOME_POSITION(m) => {
                let g = Geo::new(
                    m.latitude as f64 * 1e-7,
                    m.longitude as f64 * 1e-7,
                    m.altitude as f64 * 1e-3,
                );
                let l = Vector3::new(m.x as f64, m.y as f64, m.z as f64);
                if g.is_valid() && l.iter().all(|c| c.is_finite() && c.abs() < MAX_POSITION_M) {
                    let changed = v
                        .home
                        .is_none_or(|(h, hl)| (hl - l).norm() > 0.01 || h != g);
                    if changed {
                        v.home = Some((g, l));
                        v.update_mission();
                        scene = true;
                    }
                } else {
                    bad = true;
                }
            }
            MavMessage::MISSION_CURRENT(m) => {
                if v.current_item != Some(m.seq) {
                    v.current_item = Some(m.seq);
                }
                // The plan's size changed (an upload by another ground station): download it
                // again. Only on a change, so that a vehicle whose count differs from its
                // items' is not asked for ever.
                if v.mission_total.is_some_and(|t| t != m.total) {
                    v.download_tries = 0;
                    v.next_download_ms = now_ms;
                    v.items = None;
                }
                v.mission_total = Some(m.total);
            }
            MavMessage::COMMAND_ACK(a)
                if a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && v.pending_stream.is_some() =>
            {
                if a.result != MavResult::MAV_RESULT_ACCEPTED {
                    self.counts.streams_refused += 1;
                }
                v.pending_stream = None;
                v.next_stream += 1;
            }
            _ => {}
        }
        if bad {
            self.counts.bad_values += 1;
        }
        // The mission protocol's replies.
        v.client.handle_message(now_ms, sysid, compid, msg);
        if scene {
            self.scene_version += 1;
        }
        self.drain_client(now_ms, sysid);
    }

    fn drain_client(&mut self, now_ms: u64, sysid: u8) {
        let Some(v) = self.vehicles.get_mut(&sysid) else {
            return;
        };
        let mut out = Vec::new();
        while let Some(m) = v.client.poll_transmit() {
            out.push(m);
        }
        let mut scene = false;
        while let Some(e) = v.client.poll_event() {
            match e {
                ClientEvent::Done(Ok(Completed::Downloaded { items, .. })) => {
                    v.items = Some(items);
                    v.update_mission();
                    self.counts.missions_downloaded += 1;
                    scene = true;
                }
                ClientEvent::Done(Err(_)) => {
                    self.counts.missions_failed += 1;
                    v.next_download_ms = now_ms + DOWNLOAD_RETRY_MS;
                }
                _ => {}
            }
        }
        let (link, addr) = (v.link, v.addr);
        for m in out {
            self.send(link, addr, &m);
        }
        if scene {
            self.scene_version += 1;
        }
    }

    /// Start what a vehicle still needs: its next stream request, its mission download.
    fn service(&mut self, now_ms: u64, sysid: u8) {
        if self.passive {
            return;
        }
        let Some(v) = self.vehicles.get_mut(&sysid) else {
            return;
        };
        let mut msgs = Vec::new();
        if let Some((i, tries, deadline)) = v.pending_stream
            && now_ms >= deadline
        {
            if tries + 1 >= COMMAND_TRIES {
                self.counts.streams_refused += 1;
                v.pending_stream = None;
                v.next_stream += 1;
            } else {
                v.pending_stream = Some((i, tries + 1, now_ms + COMMAND_TIMEOUT_MS));
                msgs.push(interval_command(v, i, tries + 1));
            }
        }
        if v.pending_stream.is_none() && v.next_stream < STREAMS.len() {
            let i = v.next_stream;
            v.pending_stream = Some((i, 0, now_ms + COMMAND_TIMEOUT_MS));
            msgs.push(interval_command(v, i, 0));
        }
        if v.items.is_none()
            && !v.client.is_busy()
            && v.download_tries < DOWNLOAD_TRIES
            && now_ms >= v.next_download_ms
            && v.client
                .start_download(now_ms, MavMissionType::MAV_MISSION_TYPE_MISSION)
                .is_ok()
        {
            v.download_tries += 1;
        }
        let (link, addr) = (v.link, v.addr);
        for m in msgs {
            self.send(link, addr, &m);
        }
        self.drain_client(now_ms, sysid);
    }

    /// Advance timers: the GCS heartbeat, command and mission-protocol retries.
    pub fn handle_timeout(&mut self, now_ms: u64) {
        if self.passive {
            return;
        }
        if now_ms >= self.next_heartbeat_ms {
            self.next_heartbeat_ms = now_ms + HEARTBEAT_PERIOD_MS;
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_GCS,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            });
            let to: Vec<(usize, SocketAddr)> = self
                .vehicles
                .values()
                .filter(|v| !v.lost(now_ms))
                .map(|v| (v.link, v.addr))
                .collect();
            // One heartbeat per address (a fleet's vehicles each have their own).
            for (link, addr) in to {
                self.send(link, addr, &hb);
            }
        }
        let ids: Vec<u8> = self.vehicles.keys().copied().collect();
        for id in ids {
            if let Some(v) = self.vehicles.get_mut(&id) {
                v.client.handle_timeout(now_ms);
            }
            self.service(now_ms, id);
        }
    }

    /// When `handle_timeout` must next be called, ms.
    pub fn poll_timeout(&self) -> u64 {
        let mut t = self.next_heartbeat_ms;
        for v in self.vehicles.values() {
            if let Some(c) = v.client.poll_timeout() {
                t = t.min(c);
            }
            if let Some((_, _, d)) = v.pending_stream {
                t = t.min(d);
            }
            if v.items.is_none() && v.download_tries < DOWNLOAD_TRIES && !v.client.is_busy() {
                t = t.min(v.next_download_ms.max(1));
            }
        }
        t
    }

    /// Items of vehicle `sysid`'s plan read elsewhere (a log's download).
    pub fn set_items(&mut self, sysid: u8, items: Vec<MISSION_ITEM_INT_DATA>) {
        if let Some(v) = self.vehicles.get_mut(&sysid) {
            v.items = Some(items);
            v.update_mission();
            self.scene_version += 1;
        }
    }

    /// The gates to draw: the mission of the lowest system id that has one (a fleet flies
    /// one mission; vehicles with another plan still show their current gate's index).
    pub fn mission(&self) -> Option<&Mission> {
        self.vehicles.values().find_map(|v| v.mission.as_ref())
    }
}

fn interval_command(v: &Tracked, i: usize, confirmation: u32) -> MavMessage {
    let (id, rate_hz) = STREAMS[i];
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: v.sysid,
        target_component: v.compid,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        confirmation: confirmation.min(255) as u8,
        param1: id as f32,
        param2: (1.0e6 / rate_hz) as f32,
        ..Default::default()
    })
}

#[cfg(test)]
#[path = "station_tests.rs"]
mod tests;
