//! The fault limits of the policy link: how many good or bad commands in a row each end
//! counts before it hands control over or back, and when an answer is late.

/// The vehicle: consecutive accepted HIL_ACTUATOR_CONTROLS before the stream counts as steady
/// and the motors may follow it (PX4 requires a setpoint stream before it enters OFFBOARD; at
/// 100 Hz this is 0.1 s of commands).
pub const STEADY_RUN: u32 = 10;
/// The vehicle: consecutive rejected commands that hand control back to the flight controller,
/// as a loss of the link would.
pub const REJECTED_RUN_LIMIT: u32 = 10;
/// The vehicle: a command answering a state older than this many control periods is late.
pub const MAX_AGE_PERIODS: u64 = 5;
/// The autopilot: consecutive faulty ticks (an output that had to be clamped or replaced, or a
/// failed inference) that stop its command stream. At 100 Hz this is 0.1 s: well inside PX4's
/// default offboard-loss timeout `COM_OF_LOSS_T` (1 s), so the flight controller takes over
/// before a broken policy has flown far, while a single glitch does not end the flight.
pub const FAULT_RUN_LIMIT: u32 = 10;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_are_the_documented_ones() {
        // DESIGN.md and the README name these numbers; a change is a contract change.
        assert_eq!(
            (STEADY_RUN, REJECTED_RUN_LIMIT, FAULT_RUN_LIMIT),
            (10, 10, 10)
        );
        assert_eq!(MAX_AGE_PERIODS, 5);
    }
}
