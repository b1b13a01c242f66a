//! The policy link's wire contract, one definition for both ends (DESIGN.md, "Policy link").
//!
//! Owns: the typed encode and decode of the four messages of the link
//! (HIL_STATE_QUATERNION [`state`], HIL_SENSOR [`sensor`], HIL_ACTUATOR_CONTROLS
//! [`actuator`], HOME_POSITION [`home`]) and the autopilot's HEARTBEAT [`heartbeat`], the
//! airframe description the vehicle serves as parameters and the autopilot checks before its
//! first command ([`airframe`]), the unit conversions of their integer fields
//! ([`units`]: degE7, mm, cm/s, mG), the component ids ([`ids`]) and the fault limits both ends
//! count against ([`limits`]), and MAVLink 2 message signing ([`signing`]: keys, signing,
//! checking, stripping for logs), which both ends of the link and the vehicle's ground-station
//! link use, the frame layout's constants ([`frame`]), the packing and sorting of a fleet's frames on one shared link ([`fleet`]), and the frame
//! checksum computed fast, with the encoding and checking built on it ([`checksum`]).
//! [`state::quantise`] runs a state through the wire's
//! quantisation (encode then decode) for users that never touch a socket (training).
//! Does not own: framing and transport (the mavlink crate, the binaries' drivers), what either
//! end does with a message (sitl's `vehicle::policy_link`, the autopilot's `link`), the
//! observation built from a state (`autopilot::contract`). `sitl` and `autopilot` both depend
//! on this crate; it depends on neither (only `mission`, for the geodetic home).
//!
//! Every function here is total: decoding outside input never fails and never panics, encoding
//! saturates out-of-range values and sends non-finite ones as 0.

pub mod actuator;
pub mod airframe;
pub mod checksum;
pub mod fleet;
pub mod frame;
pub mod heartbeat;
pub mod home;
pub mod ids;
pub mod limits;
pub mod sensor;
pub mod signing;
pub mod state;
pub mod units;

pub use actuator::ActuatorCommand;
pub use sensor::SensorSample;
pub use state::VehicleState;
