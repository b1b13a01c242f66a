//! The emulated flight controller: a sans-IO MAVLink state machine.
