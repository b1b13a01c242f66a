//! The emulated flight controller: a sans-IO MAVLink state machine ([`Vehicle`]) and its
//! parts.

pub mod airframe;
pub mod battery;
pub mod controller;
pub mod core;
pub mod estimator;
pub mod failsafe;
pub mod geofence;
pub mod guidance;
pub mod land_detector;
pub mod modes;
pub mod offboard;
pub mod param_list;
pub mod params;
pub mod policy_link;
pub mod telemetry;
pub mod ulog;
pub mod wire;

pub use self::core::{Config, Link, RouteStats, Vehicle, VehicleStats};

#[cfg(test)]
mod core_tests;
