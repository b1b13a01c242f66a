//! The viewer: a MAVLink ground station that draws flights in 3D in the browser.
//!
//! Owns: the ground-station side of the view (streams asked with SET_MESSAGE_INTERVAL, the
//! mission downloaded, who flies; [`station`], sans-IO), the frames of datagrams and logs
//! ([`wire`]), what the page draws as JSON ([`scene`]), recorded runs (`.tlog` files and
//! training episodes, [`replay`]) and the page's HTTP server ([`http`]). The page itself is
//! `viewer/web/` (three.js from the project's `node_modules`, no build step).
//! Does not own: the mission protocol (`mission::MissionClient`), gates and worlds
//! (`mission`), the vehicle (`sitl`, or any PX4 vehicle).

pub mod http;
pub mod replay;
pub mod scene;
pub mod station;
pub mod wire;

/// Live feed events per second at most: the page draws at its own frame rate and
/// interpolates nothing. A vehicle's pose is about 170 bytes of JSON, so 64 vehicles make
/// about 11 kB an event, 270 kB/s on loopback.
pub const FEED_RATE_HZ: f64 = 25.0;
