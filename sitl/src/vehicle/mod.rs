//! The emulated flight controller: a sans-IO MAVLink state machine.

pub mod battery;
pub mod failsafe;
pub mod land_detector;
pub mod modes;
pub mod params;
pub mod policy_link;
pub mod wire;
