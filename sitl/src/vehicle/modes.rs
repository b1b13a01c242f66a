//! Flight modes as PX4 encodes them on MAVLink, and the standard-modes protocol table.
//!
//! PX4 packs its mode into HEARTBEAT.custom_mode as `main_mode << 16 | sub_mode << 24`
//! (PX4-Autopilot `src/modules/commander/px4_custom_mode.h`, union px4_custom_mode: reserved
//! u16, main_mode u8, sub_mode u8). Main modes: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5,
//! OFFBOARD 6, STABILIZED 7. AUTO sub modes: READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5,
//! LAND 6, ..., EXTERNAL1 11 (the first mode registered by an external component, as PX4
//! 1.17's `mc_nn_control` registers "Neural Control").

use mavlink::dialects::common::{MavModeFlag, MavModeProperty, MavStandardMode};

pub const MAIN_POSCTL: u8 = 3;
pub const MAIN_AUTO: u8 = 4;
pub const MAIN_OFFBOARD: u8 = 6;
pub const SUB_AUTO_READY: u8 = 1;
pub const SUB_AUTO_TAKEOFF: u8 = 2;
pub const SUB_AUTO_LOITER: u8 = 3;
pub const SUB_AUTO_MISSION: u8 = 4;
pub const SUB_AUTO_RTL: u8 = 5;
pub const SUB_AUTO_LAND: u8 = 6;
pub const SUB_EXTERNAL1: u8 = 11;
/// POSCTL sub mode ORBIT (`px4_custom_mode.h`, PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT).
pub const SUB_POSCTL_ORBIT: u8 = 1;

/// The modes this vehicle flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// POSCTL: holds position (no sticks in simulation, so it is a hold without RC).
    Position,
    /// AUTO.TAKEOFF: climbs to MIS_TAKEOFF_ALT (or the commanded altitude), then holds.
    Takeoff,
    /// AUTO.LOITER ("Hold").
    Hold,
    /// AUTO.MISSION.
    Mission,
    /// AUTO.RTL.
    Rtl,
    /// AUTO.LAND.
    Land,
    /// OFFBOARD: the own controller flies the ground station's setpoints
    /// (SET_POSITION_TARGET_*, SET_ATTITUDE_TARGET), as PX4's does; never the policy.
    Offboard,
    /// AUTO.EXTERNAL1, offered by name as "Neural Control": the policy flies.
    NeuralControl,
    /// POSCTL.ORBIT: circles a centre (MAV_CMD_DO_ORBIT).
    Orbit,
}

impl FlightMode {
    pub const ALL: [FlightMode; 9] = [
        FlightMode::Position,
        FlightMode::Takeoff,
        FlightMode::Hold,
        FlightMode::Mission,
        FlightMode::Rtl,
        FlightMode::Land,
        FlightMode::Offboard,
        FlightMode::NeuralControl,
        FlightMode::Orbit,
    ];

    /// (main, sub) per px4_custom_mode.h.
    pub fn main_sub(self) -> (u8, u8) {
        match self {
            FlightMode::Position => (MAIN_POSCTL, 0),
            FlightMode::Takeoff => (MAIN_AUTO, SUB_AUTO_TAKEOFF),
            FlightMode::Hold => (MAIN_AUTO, SUB_AUTO_LOITER),
            FlightMode::Mission => (MAIN_AUTO, SUB_AUTO_MISSION),
            FlightMode::Rtl => (MAIN_AUTO, SUB_AUTO_RTL),
            FlightMode::Land => (MAIN_AUTO, SUB_AUTO_LAND),
            FlightMode::Offboard => (MAIN_OFFBOARD, 0),
            FlightMode::NeuralControl => (MAIN_AUTO, SUB_EXTERNAL1),
            FlightMode::Orbit => (MAIN_POSCTL, SUB_POSCTL_ORBIT),
        }
    }

    /// HEARTBEAT.custom_mode.
    pub fn custom_mode(self) -> u32 {
        let (main, sub) = self.main_sub();
        (u32::from(main) << 16) | (u32::from(sub) << 24)
    }

    /// The mode a (main, sub) pair names; `None` for modes this vehicle does not fly.
    /// AUTO.READY is accepted as Hold (PX4's commander maps it to the loiter nav state).
    pub fn from_main_sub(main: u8, sub: u8) -> Option<FlightMode> {
        match (main, sub) {
            (MAIN_POSCTL, SUB_POSCTL_ORBIT) => Some(FlightMode::Orbit),
            (MAIN_POSCTL, _) => Some(FlightMode::Position),
            (MAIN_AUTO, SUB_AUTO_TAKEOFF) => Some(FlightMode::Takeoff),
            (MAIN_AUTO, SUB_AUTO_LOITER) | (MAIN_AUTO, SUB_AUTO_READY) => Some(FlightMode::Hold),
            (MAIN_AUTO, SUB_AUTO_MISSION) => Some(FlightMode::Mission),
            (MAIN_AUTO, SUB_AUTO_RTL) => Some(FlightMode::Rtl),
            (MAIN_AUTO, SUB_AUTO_LAND) => Some(FlightMode::Land),
            (MAIN_OFFBOARD, _) => Some(FlightMode::Offboard),
            (MAIN_AUTO, SUB_EXTERNAL1) => Some(FlightMode::NeuralControl),
            _ => None,
        }
    }

    /// Decodes HEARTBEAT/SET_MODE custom_mode.
    pub fn from_custom_mode(custom_mode: u32) -> Option<FlightMode> {
        let main = ((custom_mode >> 16) & 0xFF) as u8;
        let sub = ((custom_mode >> 24) & 0xFF) as u8;
        FlightMode::from_main_sub(main, sub)
    }

    /// Whether the policy (and not the built-in controller) flies in this mode: only in its own
    /// (OFFBOARD is the ground station's setpoints, flown by the own controller).
    pub fn policy_flies(self) -> bool {
        matches!(self, FlightMode::NeuralControl)
    }

    /// Name as PX4 and QGroundControl show it.
    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Position => "Position",
            FlightMode::Takeoff => "Takeoff",
            FlightMode::Hold => "Hold",
            FlightMode::Mission => "Mission",
            FlightMode::Rtl => "Return",
            FlightMode::Land => "Land",
            FlightMode::Offboard => "Offboard",
            FlightMode::NeuralControl => "Neural Control",
            FlightMode::Orbit => "Orbit",
        }
    }

    /// The MAVLink standard mode (MAV_STANDARD_MODE) PX4 reports for it.
    pub fn standard_mode(self) -> MavStandardMode {
        match self {
            FlightMode::Position => MavStandardMode::MAV_STANDARD_MODE_POSITION_HOLD,
            FlightMode::Takeoff => MavStandardMode::MAV_STANDARD_MODE_TAKEOFF,
            FlightMode::Mission => MavStandardMode::MAV_STANDARD_MODE_MISSION,
            FlightMode::Rtl => MavStandardMode::MAV_STANDARD_MODE_SAFE_RECOVERY,
            FlightMode::Land => MavStandardMode::MAV_STANDARD_MODE_LAND,
            FlightMode::Orbit => MavStandardMode::MAV_STANDARD_MODE_ORBIT,
            _ => MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
        }
    }

    /// The mode a MAV_STANDARD_MODE selects (MAV_CMD_DO_SET_STANDARD_MODE).
    pub fn from_standard_mode(m: u32) -> Option<FlightMode> {
        FlightMode::ALL
            .into_iter()
            .find(|f| f.standard_mode() as u32 == m && m != 0)
    }

    /// AVAILABLE_MODES.properties: auto modes carry MAV_MODE_PROPERTY_AUTO_MODE (PX4 sets it
    /// for the AUTO main mode's modes).
    pub fn properties(self) -> MavModeProperty {
        match self {
            FlightMode::Position | FlightMode::Offboard | FlightMode::Orbit => {
                MavModeProperty::empty()
            }
            _ => MavModeProperty::MAV_MODE_PROPERTY_AUTO_MODE,
        }
    }

    /// HEARTBEAT.base_mode for this mode (PX4 `mavlink_messages.cpp`,
    /// get_mavlink_navigation_mode): CUSTOM_MODE_ENABLED always; position modes add
    /// MANUAL_INPUT|STABILIZE|GUIDED; auto and offboard modes add AUTO|STABILIZE|GUIDED;
    /// SAFETY_ARMED when armed.
    pub fn base_mode(self, armed: bool) -> MavModeFlag {
        let mut f = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        f |= match self {
            FlightMode::Position | FlightMode::Orbit => {
                MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            }
            _ => MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED,
        };
        if armed {
            f |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_mode_matches_px4_numbers() {
        // PX4 reports AUTO.LOITER as 0x0304_0000 and OFFBOARD as 0x0006_0000.
        assert_eq!(FlightMode::Hold.custom_mode(), 0x0304_0000);
        assert_eq!(FlightMode::Offboard.custom_mode(), 0x0006_0000);
        assert_eq!(FlightMode::Mission.custom_mode(), 4 << 16 | 4 << 24);
        assert_eq!(FlightMode::NeuralControl.custom_mode(), 4 << 16 | 11 << 24);
    }

    #[test]
    fn encode_decode_round_trip() {
        for m in FlightMode::ALL {
            assert_eq!(FlightMode::from_custom_mode(m.custom_mode()), Some(m));
        }
        assert_eq!(FlightMode::from_custom_mode(1 << 16), None); // MANUAL
        assert_eq!(FlightMode::from_custom_mode(4 << 16 | 8 << 24), None); // FOLLOW_TARGET
    }

    #[test]
    fn standard_modes_select_the_right_mode() {
        assert_eq!(FlightMode::from_standard_mode(7), Some(FlightMode::Land));
        assert_eq!(FlightMode::from_standard_mode(5), Some(FlightMode::Rtl));
        assert_eq!(FlightMode::from_standard_mode(0), None);
        assert_eq!(FlightMode::from_standard_mode(2), Some(FlightMode::Orbit));
    }

    #[test]
    fn armed_flag_only_when_armed() {
        let b = FlightMode::Hold.base_mode(false);
        assert!(!b.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        assert!(b.contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
        assert!(
            FlightMode::Hold
                .base_mode(true)
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        );
    }
}
