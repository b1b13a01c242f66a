//! The policy runtime that could be pointed at hardware.
//!
//! Owns: the policy contract (observation vector, action mapping, its version and the ONNX
//! model's metadata), loading and running an ONNX policy through ONNX Runtime, output checks,
//! and the MAVLink policy link. Never depends on `sitl`: it must run against real hardware.
//! Does not own: the vehicle (`sitl` or a real flight controller), missions (`mission`),
//! training and export (`training`).

pub mod bench;
pub mod component;
pub mod contract;
pub mod driver;
pub mod encoder;
pub mod handshake;
pub mod latency;
pub mod link;
pub mod realtime;
pub mod recorder;
pub mod report;
pub mod runtime;
pub mod scheduler;
pub mod signals;
pub mod signing;
pub mod swap;
