//! Where the vehicle must go and what is in its way.
//!
//! Owns: checkpoints (rectangular gates) and gate passing, ordered missions, geodetic home and
//! local NED conversions, the obstacle-free and urban worlds with collision, QGroundControl
//! `.plan` files, and the MAVLink mission protocol as sans-IO state machines for both ends.
//! Does not own: vehicle dynamics (`sitl`), the policy (`autopilot`), rewards (`training`).
