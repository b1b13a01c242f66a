//! HEARTBEAT on the policy link: what the autopilot sends once a second (MAVLink heartbeat
//! protocol, 1 Hz) so that the vehicle knows a policy runtime is there: a companion computer
//! (`MAV_TYPE_ONBOARD_CONTROLLER`) that is not an autopilot itself (`MAV_AUTOPILOT_INVALID`),
//! active, no mode of its own; MAVLink 2 (`mavlink_version` 3, as the spec fixes it).

use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType};

/// The autopilot's heartbeat.
pub fn autopilot() -> HEARTBEAT_DATA {
    HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_a_companion_computer_not_an_autopilot() {
        let h = autopilot();
        assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
        assert_eq!(h.mavlink_version, 3);
    }
}
