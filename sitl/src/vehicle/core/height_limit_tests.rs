//! Issue 16 (low): no upper limit on take-off, reposition or gate altitude (3.4e38 m was
//! accepted in flight). Now each is refused above `mission::items::MAX_HEIGHT_ABOVE_HOME_M`
//! (10 km, PX4's highest GF_MAX_VER_DIST), with a text saying why.

use super::test_sim::*;
use super::*;

#[test]
fn a_takeoff_or_reposition_beyond_10_km_above_home_is_refused() {
    let mut s = Sim::new();
    s.run(0.2);
    let home = s.v.home().alt_m;
    let mut p = NAN7;
    p[6] = (home + 20_000.0) as f32;
    assert_eq!(
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, p),
        MavResult::MAV_RESULT_DENIED
    );
    assert!(
        s.texts()
            .iter()
            .any(|t| t.starts_with("Takeoff denied: 20000 m above home")),
        "{:?}",
        s.texts()
    );
    s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
    assert_eq!(
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7),
        MavResult::MAV_RESULT_ACCEPTED
    );
    s.run(6.0);
    for alt in [3.4e38_f32, (home + 10_001.0) as f32] {
        assert_eq!(
            s.command_int(
                MavCmd::MAV_CMD_DO_REPOSITION,
                [-1.0, 0.0, 0.0, f32::NAN],
                i32::MAX,
                i32::MAX,
                alt
            ),
            MavResult::MAV_RESULT_DENIED,
            "{alt}"
        );
    }
    assert!(s.texts().iter().any(|t| t.starts_with("Reposition denied")));
    // At the limit is accepted.
    assert_eq!(
        s.command_int(
            MavCmd::MAV_CMD_DO_REPOSITION,
            [-1.0, 0.0, 0.0, f32::NAN],
            i32::MAX,
            i32::MAX,
            (home + 9_999.0) as f32
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
}
