//! What a flight plan asks of the flight controller besides its gates: the take-off height,
//! speed changes, how the mission ends, and the payload items a vehicle without a payload
//! passes over.
//!
//! A QGroundControl plan is a TAKEOFF, waypoints (our gates, [`crate::items`]), maybe speed
//! changes and camera items, and a final RETURN_TO_LAUNCH or LAND. PX4's navigator flies it so
//! (`src/modules/navigator/mission_base.cpp`, `mission_block.cpp`):
//! - TAKEOFF climbs to the item's altitude (MIS_TAKEOFF_ALT is the height "if not otherwise
//!   specified", `mission_params.c`); a plan without one starts from the mission crate's
//!   take-off point, 2 m above home ([`crate::mission::TAKEOFF_POINT_NED_M`]);
//! - DO_CHANGE_SPEED's param2 > 0 sets the cruise speed from there on, and a speed of 0 or
//!   less returns to the default (MPC_XY_CRUISE) (`navigator_main.cpp`, VEHICLE_CMD_DO_CHANGE_SPEED);
//! - RETURN_TO_LAUNCH hands over to Return mode (the item is issued as the
//!   VEHICLE_CMD_NAV_RETURN_TO_LAUNCH command); LAND lands at its position in Mission mode;
//!   a mission with neither ends holding (loiter) at its last waypoint;
//! - camera, gimbal, region-of-interest, gripper and winch items are done at once
//!   (`MissionBlock::is_mission_item_reached_or_completed`) when nothing executes them.
//!
//! Departure: the gates are every waypoint of the plan (as [`crate::items`] maps them, the
//! autopilot's contract), so a RETURN_TO_LAUNCH or LAND before the last waypoint is refused
//! here, where PX4 would end the mission there.

use crate::geo::Geo;
use crate::items::{
    CMD_DO_CHANGE_SPEED, CMD_NAV_LAND, CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_TAKEOFF, CMD_NAV_WAYPOINT,
    ItemError, RawItem, check_item,
};
use mavlink::dialects::common::MavMissionResult;

/// Commands a PX4 vehicle accepts in a mission (`mavlink_mission.cpp`,
/// `parse_mavlink_mission_item`) and, with no camera, gimbal, gripper or winch, completes at
/// once: accepted, not flown, counted in [`Steps::ignored`].
pub const PAYLOAD_COMMANDS: [u16; 27] = [
    80,   // NAV_ROI
    187,  // DO_SET_ACTUATOR
    189,  // DO_LAND_START (a marker)
    195,  // DO_SET_ROI_LOCATION
    196,  // DO_SET_ROI_WPNEXT_OFFSET
    197,  // DO_SET_ROI_NONE
    200,  // DO_CONTROL_VIDEO
    201,  // DO_SET_ROI
    203,  // DO_DIGICAM_CONTROL
    204,  // DO_MOUNT_CONFIGURE
    205,  // DO_MOUNT_CONTROL
    206,  // DO_SET_CAM_TRIGG_DIST
    211,  // DO_GRIPPER
    212,  // DO_AUTOTUNE_ENABLE
    214,  // DO_SET_CAM_TRIGG_INTERVAL
    260,  // OBLIQUE_SURVEY
    530,  // SET_CAMERA_MODE
    531,  // SET_CAMERA_ZOOM
    532,  // SET_CAMERA_FOCUS
    534,  // SET_CAMERA_SOURCE
    1000, // DO_GIMBAL_MANAGER_PITCHYAW
    1001, // DO_GIMBAL_MANAGER_CONFIGURE
    2000, // IMAGE_START_CAPTURE
    2001, // IMAGE_STOP_CAPTURE
    2003, // DO_TRIGGER_CONTROL
    2500, // VIDEO_START_CAPTURE
    2501, // VIDEO_STOP_CAPTURE
];

/// Whether `command` is one of [`PAYLOAD_COMMANDS`].
pub fn is_payload(command: u16) -> bool {
    PAYLOAD_COMMANDS.contains(&command) || command == 42600 // DO_WINCH
}

/// How a mission ends after its last gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum End {
    /// Hold at the last gate (no RETURN_TO_LAUNCH or LAND item: PX4 loiters).
    Hold,
    /// RETURN_TO_LAUNCH: Return mode.
    ReturnToLaunch,
    /// LAND at this point (latitude, longitude in degrees), or where the vehicle is (`None`:
    /// the item left its position at 0/0).
    Land { at: Option<(f64, f64)> },
}

/// The steps of a flight plan other than its gates.
#[derive(Debug, Clone, PartialEq)]
pub struct Steps {
    /// Height above home of the plan's first TAKEOFF item, m (before any gate).
    pub takeoff_m: Option<f64>,
    /// Cruise speed changes: from gate `.0` on, `.1` m/s (`None`: back to the default).
    pub speeds: Vec<(usize, Option<f64>)>,
    pub end: End,
    /// Item indices accepted and passed over (payload items).
    pub ignored: Vec<usize>,
}

impl Steps {
    /// A plan of gates only: the default take-off, the default speed, holding at the end.
    pub fn none() -> Steps {
        Steps {
            takeoff_m: None,
            speeds: Vec::new(),
            end: End::Hold,
            ignored: Vec::new(),
        }
    }

    /// The cruise speed in force for gate `gate` (`None`: the default), m/s.
    pub fn speed_for_gate(&self, gate: usize) -> Option<f64> {
        self.speeds
            .iter()
            .rev()
            .find(|(from, _)| *from <= gate)
            .and_then(|(_, s)| *s)
    }
}

/// The steps of `items` (checked as [`check_item`] checks them, against `home`).
pub fn steps(home: &Geo, items: &[RawItem]) -> Result<Steps, ItemError> {
    let mut out = Steps::none();
    let mut gates = 0usize;
    let mut end_item: Option<usize> = None;
    for (i, it) in items.iter().enumerate() {
        let rel_alt = check_item(i, it, home)?;
        match it.command {
            CMD_NAV_WAYPOINT => {
                if let Some(e) = end_item {
                    return Err(ItemError {
                        index: e,
                        field: "command",
                        problem: format!(
                            "the mission ends here (return to launch or land) before waypoint \
                             {i}: every waypoint is a gate, and gates come before the end"
                        ),
                        result: MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                    });
                }
                gates += 1;
            }
            CMD_NAV_TAKEOFF if gates == 0 && out.takeoff_m.is_none() => {
                out.takeoff_m = rel_alt;
            }
            CMD_DO_CHANGE_SPEED => {
                let speed = it.params[1];
                out.speeds
                    .push((gates, (speed > f64::from(f32::EPSILON)).then_some(speed)));
            }
            CMD_NAV_RETURN_TO_LAUNCH | CMD_NAV_LAND if end_item.is_none() => {
                end_item = Some(i);
                out.end = if it.command == CMD_NAV_RETURN_TO_LAUNCH {
                    End::ReturnToLaunch
                } else {
                    let (lat, lon) = (it.params[4], it.params[5]);
                    End::Land {
                        at: (lat != 0.0 || lon != 0.0).then_some((lat, lon)),
                    }
                };
            }
            c if is_payload(c) => out.ignored.push(i),
            _ => {}
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::PX4_SITL_HOME;
    use crate::items::{CMD_NAV_LOITER_TIME, FRAME_GLOBAL_RELATIVE_ALT, FRAME_MISSION};

    fn item(command: u16, frame: u8, params: [f64; 7]) -> RawItem {
        RawItem {
            command,
            frame,
            params,
            autocontinue: true,
        }
    }

    fn wp(north_m: f64, alt: f64) -> RawItem {
        let g = PX4_SITL_HOME.from_ned(&nalgebra::Vector3::new(north_m, 0.0, 0.0));
        item(
            CMD_NAV_WAYPOINT,
            FRAME_GLOBAL_RELATIVE_ALT,
            [0.0, 0.0, 0.0, f64::NAN, g.lat_deg, g.lon_deg, alt],
        )
    }

    /// A plain QGroundControl plan: TAKEOFF 10 m, speed 3 m/s, two waypoints, a camera
    /// trigger, a waypoint, RTL (QGC writes RTL in MAV_FRAME_MISSION).
    fn qgc_plan() -> Vec<RawItem> {
        let h = PX4_SITL_HOME;
        vec![
            item(
                CMD_NAV_TAKEOFF,
                FRAME_GLOBAL_RELATIVE_ALT,
                [0.0, 0.0, 0.0, f64::NAN, h.lat_deg, h.lon_deg, 10.0],
            ),
            item(
                CMD_DO_CHANGE_SPEED,
                FRAME_MISSION,
                [1.0, 3.0, -1.0, 0.0, 0.0, 0.0, 0.0],
            ),
            wp(10.0, 10.0),
            wp(20.0, 10.0),
            item(2000, FRAME_MISSION, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
            item(
                CMD_DO_CHANGE_SPEED,
                FRAME_MISSION,
                [1.0, -1.0, -1.0, 0.0, 0.0, 0.0, 0.0],
            ),
            wp(30.0, 10.0),
            item(
                CMD_NAV_RETURN_TO_LAUNCH,
                FRAME_MISSION,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
        ]
    }

    #[test]
    fn a_qgc_plan_takes_off_changes_speed_passes_the_camera_and_returns() {
        let s = steps(&PX4_SITL_HOME, &qgc_plan()).unwrap();
        assert_eq!(s.takeoff_m, Some(10.0));
        assert_eq!(s.speeds, vec![(0, Some(3.0)), (2, None)]);
        assert_eq!(
            [0, 1, 2, 3].map(|g| s.speed_for_gate(g)),
            [Some(3.0), Some(3.0), None, None]
        );
        assert_eq!(s.end, End::ReturnToLaunch);
        assert_eq!(s.ignored, vec![4]);
    }

    #[test]
    fn land_at_its_point_or_here_and_no_end_item_holds() {
        let mut p = qgc_plan();
        p[7] = item(
            CMD_NAV_LAND,
            FRAME_GLOBAL_RELATIVE_ALT,
            [0.0, 0.0, 0.0, f64::NAN, 47.4, 8.5, 0.0],
        );
        let s = steps(&PX4_SITL_HOME, &p).unwrap();
        assert_eq!(
            s.end,
            End::Land {
                at: Some((47.4, 8.5))
            }
        );
        p[7].params[4] = 0.0;
        p[7].params[5] = 0.0;
        let s = steps(&PX4_SITL_HOME, &p).unwrap();
        assert_eq!(s.end, End::Land { at: None });
        p.pop();
        assert_eq!(steps(&PX4_SITL_HOME, &p).unwrap().end, End::Hold);
    }

    #[test]
    fn an_end_before_the_last_gate_is_refused_naming_the_item() {
        let mut p = qgc_plan();
        p.insert(3, item(CMD_NAV_RETURN_TO_LAUNCH, FRAME_MISSION, [0.0; 7]));
        let e = steps(&PX4_SITL_HOME, &p).unwrap_err();
        assert_eq!(e.index, 3);
        assert!(e.to_string().contains("before waypoint 4"), "{e}");
    }

    #[test]
    fn a_takeoff_after_the_first_gate_and_other_items_change_nothing() {
        let mut p = vec![wp(10.0, 5.0)];
        p.push(item(
            CMD_NAV_TAKEOFF,
            FRAME_GLOBAL_RELATIVE_ALT,
            [0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 30.0],
        ));
        p.push(item(
            CMD_NAV_LOITER_TIME,
            FRAME_GLOBAL_RELATIVE_ALT,
            [5.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 5.0],
        ));
        let s = steps(&PX4_SITL_HOME, &p).unwrap();
        assert_eq!((s.takeoff_m, s.end), (None, End::Hold));
        assert!(s.ignored.is_empty() && s.speeds.is_empty());
    }
}
