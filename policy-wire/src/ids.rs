//! Who is who on the policy link: component ids (MAVLink common.xml `MAV_COMPONENT`) and the
//! message the autopilot asks to be streamed.

use mavlink::MessageData;
use mavlink::dialects::common::HIL_STATE_QUATERNION_DATA;

/// The autopilot (policy runtime): `MAV_COMP_ID_ONBOARD_COMPUTER`. It shares the vehicle's
/// system id.
pub const AUTOPILOT_COMPID: u8 = 191;
/// The vehicle's flight controller: `MAV_COMP_ID_AUTOPILOT1`.
pub const VEHICLE_COMPID: u8 = 1;
/// HIL_STATE_QUATERNION's message id (115), what the autopilot asks for with
/// `MAV_CMD_SET_MESSAGE_INTERVAL` at the control rate.
pub const HIL_STATE_QUATERNION_ID: u32 = HIL_STATE_QUATERNION_DATA::ID;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_the_mavlink_ones() {
        use mavlink::dialects::common::MavComponent;
        assert_eq!(
            AUTOPILOT_COMPID,
            MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8
        );
        assert_eq!(VEHICLE_COMPID, MavComponent::MAV_COMP_ID_AUTOPILOT1 as u8);
        assert_eq!(HIL_STATE_QUATERNION_ID, 115);
    }
}
