//! Where the vehicle must go and what is in its way.
//!
//! Owns: checkpoints (rectangular gates) and gate passing ([`gate`]), ordered missions and
//! progress along them, the paper's default missions ([`mission`]), geodetic home and local
//! NED conversions ([`geo`]), the obstacle-free and urban worlds with collision ([`world`]),
//! mission items, what a plan asks besides its gates and QGroundControl `.plan` files
//! ([`items`], [`steps`], [`plan`]), the world file
//! ([`world_file`]), flown tracks as CSV ([`track`]) and pictures of a mission (`view`, behind
//! the `view` feature, which the binary's default `cli` feature turns on), and the MAVLink mission protocol as sans-IO state machines for both ends ([`protocol`]).
//! Does not own: vehicle dynamics (`sitl`), the policy (`autopilot`), rewards (`training`).
//! Nothing here does I/O except the explicit file helpers, and nothing reads a clock.

pub mod angle;
pub mod gate;
pub mod geo;
pub mod items;
pub mod mission;
pub mod plan;
pub mod protocol;
pub mod rng;
pub mod steps;
pub mod track;
#[cfg(feature = "view")]
pub mod view;
pub mod world;
pub mod world_file;

pub use gate::{Crossing, DEFAULT_GATE_HEIGHT_M, DEFAULT_GATE_WIDTH_M, Gate};
pub use geo::{EARTH_RADIUS_M, Geo, PX4_SITL_HOME};
pub use items::{ItemError, items_to_mission, mission_to_items};
pub use mission::{
    GenerateError, GenerateLimits, Mission, PAPER_N_CHECKPOINTS, Progress, StepOutcome,
};
pub use plan::{Plan, PlanError};
pub use protocol::{ClientEvent, MissionClient, MissionServer, ServerEvent};
pub use world::{Building, World, WorldKind};
pub use world_file::{WorldFile, WorldFileError, world_path};

/// The MAVLink dialect used throughout (re-exported so users name the same types).
pub use mavlink::dialects::common as mavlink_common;
