//! Failsafes as a pure function of (time, state, flags), in the manner of PX4's
//! `src/modules/commander/failsafe/failsafe.cpp` (`update(time, state, flags) -> action`):
//! no clock, no I/O, tests advance time by hand.
//!
//! Each check latches when it trips and reports once; it re-arms when its condition clears
//! (link regained, back inside the fence). Battery levels escalate low -> critical ->
//! emergency, each reported once. The caller applies the action (mode switch, disarm).

use super::params::{Param, ParamStore};

/// What the vehicle should do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Tell the operator, change nothing.
    Warn,
    /// Hold position (AUTO.LOITER).
    Hold,
    /// Return to launch.
    Rtl,
    /// Land where it is.
    Land,
    /// Cut the motors in the air (flight termination).
    Terminate,
    /// Disarm (on the ground, or lockdown).
    Disarm,
    /// Back to the own controller in Position mode.
    Position,
}

/// Why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    GcsLinkLost,
    GcsLinkRegained,
    PolicyLinkLost,
    PolicyCommandsFaulty,
    /// The autopilot released control: its policy failed (`policy_wire::actuator::release`).
    PolicyReleased,
    Geofence,
    BatteryLow,
    BatteryCritical,
    BatteryEmergency,
    Crash,
}

impl Reason {
    /// Operator message (STATUSTEXT), worded as PX4's.
    pub fn text(self) -> &'static str {
        match self {
            Reason::GcsLinkLost => "Failsafe: connection to ground station lost",
            Reason::GcsLinkRegained => "Connection to ground station regained",
            Reason::PolicyLinkLost => "Failsafe: policy link lost, own controller flies",
            Reason::PolicyCommandsFaulty => {
                "Failsafe: policy commands faulty, own controller flies"
            }
            Reason::PolicyReleased => "Failsafe: policy failed, own controller flies",
            Reason::Geofence => "Failsafe: geofence breached",
            Reason::BatteryLow => "Low battery level",
            Reason::BatteryCritical => "Failsafe: critical battery level",
            Reason::BatteryEmergency => "Failsafe: emergency battery level",
            Reason::Crash => "Critical failure detected: attitude or impact, motors stopped",
        }
    }
}

/// The parameters the checks read (PX4 names in [`super::params`]).
#[derive(Debug, Clone, Copy)]
pub struct Params {
    /// NAV_DLL_ACT: 0 disabled, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm.
    pub nav_dll_act: i32,
    /// COM_DL_LOSS_T (s, ground-station wall-clock time).
    pub com_dl_loss_t_s: f64,
    /// COM_OF_LOSS_T (s).
    pub com_of_loss_t_s: f64,
    /// COM_OBL_RC_ACT: 0 position, 1 altitude, 2 manual, 3 return, 4 land, 5 hold,
    /// 6 terminate, 7 disarm.
    pub com_obl_rc_act: i32,
    /// GF_ACTION: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land.
    pub gf_action: i32,
    /// GF_MAX_HOR_DIST (m, 0 = off).
    pub gf_max_hor_m: f64,
    /// GF_MAX_VER_DIST (m, 0 = off).
    pub gf_max_ver_m: f64,
    /// COM_LOW_BAT_ACT: 0 warning, 2 land, 3 return at critical then land at emergency.
    pub low_bat_act: i32,
    pub bat_low: f64,
    pub bat_crit: f64,
    pub bat_emerg: f64,
}

impl Params {
    /// The failsafe parameters of `p`, in the units the checks use.
    pub fn from_params(p: &ParamStore) -> Params {
        let f = |n: Param| f64::from(p.f(n));
        Params {
            nav_dll_act: p.i(Param::NAV_DLL_ACT),
            com_dl_loss_t_s: f(Param::COM_DL_LOSS_T),
            com_of_loss_t_s: f(Param::COM_OF_LOSS_T),
            com_obl_rc_act: p.i(Param::COM_OBL_RC_ACT),
            gf_action: p.i(Param::GF_ACTION),
            gf_max_hor_m: f(Param::GF_MAX_HOR_DIST),
            gf_max_ver_m: f(Param::GF_MAX_VER_DIST),
            low_bat_act: p.i(Param::COM_LOW_BAT_ACT),
            bat_low: f(Param::BAT_LOW_THR),
            bat_crit: f(Param::BAT_CRIT_THR),
            bat_emerg: f(Param::BAT_EMERGEN_THR),
        }
    }
}

/// What the checks look at, assembled by the vehicle each tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs {
    pub armed: bool,
    pub in_air: bool,
    /// Seconds (wall clock) since the last GCS heartbeat; `None` if no GCS was ever heard
    /// (PX4 does not trip data-link loss before a GCS connected).
    pub gcs_silence_s: Option<f64>,
    /// Whether the policy is the active controller.
    pub policy_in_control: bool,
    /// Seconds since the last valid policy command; `None` if none ever arrived.
    pub policy_silence_s: Option<f64>,
    /// Consecutive rejected policy commands.
    pub policy_fault_run: u32,
    /// The latest policy message was a release (the autopilot's policy failed).
    pub policy_released: bool,
    /// Battery remaining in [0, 1].
    pub battery_remaining: f64,
    /// Horizontal distance from home (m).
    pub dist_home_hor_m: f64,
    /// Height above home (m).
    pub height_above_home_m: f64,
    /// Outside the uploaded fence's areas (`geofence::FenceNed::allows`).
    pub outside_fence: bool,
    /// Still in the mode a geofence action switched to (hold, return, land). PX4 clears those
    /// actions on a mode change or disarm (`failsafe.cpp` `fromGfActParam`,
    /// `ClearCondition::OnModeChangeOrDisarm`): a vehicle holding on the fence line that
    /// swings in and out again is not sent the action (and its texts) again.
    pub in_geofence_action_mode: bool,
    /// The physics reported a crash (impact, tilt beyond recovery).
    pub crashed: bool,
}

/// A run of this many rejected commands hands control back, as a loss would (the link's
/// contract, `policy_wire::limits`).
pub use policy_wire::limits::REJECTED_RUN_LIMIT as POLICY_FAULT_RUN_LIMIT;

/// The checks' latched state.
#[derive(Debug, Clone, Copy, Default)]
pub struct Failsafe {
    gcs_lost: bool,
    policy_lost: bool,
    fence: bool,
    /// The geofence action was taken and is not cleared yet.
    fence_acted: bool,
    battery_level: u8,
    crash: bool,
}

impl Failsafe {
    /// Runs every check once; returns the newly tripped (reason, action) pairs, most severe
    /// last so that applying them in order leaves the most severe action in force.
    pub fn update(&mut self, i: &Inputs, p: &Params) -> Vec<(Reason, Action)> {
        let mut out = Vec::new();
        self.check_gcs_link(i, p, &mut out);
        self.check_policy_link(i, p, &mut out);
        self.check_geofence(i, p, &mut out);
        self.check_battery(i, p, &mut out);
        self.check_crash(i, &mut out);
        out
    }

    /// GCS data link loss and its return.
    fn check_gcs_link(&mut self, i: &Inputs, p: &Params, out: &mut Vec<(Reason, Action)>) {
        // GCS data link loss (PX4 commander: datalink lost after COM_DL_LOSS_T; action
        // NAV_DLL_ACT only when armed; regained reported always).
        let gcs_lost = matches!(i.gcs_silence_s, Some(s) if s > p.com_dl_loss_t_s);
        if gcs_lost && !self.gcs_lost {
            self.gcs_lost = true;
            if i.armed {
                let a = match p.nav_dll_act {
                    1 => Some(Action::Hold),
                    2 => Some(Action::Rtl),
                    3 => Some(Action::Land),
                    5 => Some(Action::Terminate),
                    6 => Some(Action::Disarm),
                    _ => None,
                };
                out.push((Reason::GcsLinkLost, a.unwrap_or(Action::Warn)));
            } else {
                out.push((Reason::GcsLinkLost, Action::Warn));
            }
        } else if !gcs_lost && self.gcs_lost {
            self.gcs_lost = false;
            out.push((Reason::GcsLinkRegained, Action::Warn));
        }
    }

    /// Policy link loss or faulty commands while the policy flies.
    fn check_policy_link(&mut self, i: &Inputs, p: &Params, out: &mut Vec<(Reason, Action)>) {
        // Policy link: silence beyond COM_OF_LOSS_T, or a run of bad commands, while the
        // policy flies: the own controller takes over with COM_OBL_RC_ACT.
        if i.policy_in_control {
            let silent = match i.policy_silence_s {
                Some(s) => s > p.com_of_loss_t_s,
                None => true,
            };
            let faulty = i.policy_fault_run >= POLICY_FAULT_RUN_LIMIT;
            if (silent || faulty) && !self.policy_lost {
                self.policy_lost = true;
                let a = match p.com_obl_rc_act {
                    0..=2 => Action::Position,
                    3 => Action::Rtl,
                    4 => Action::Land,
                    6 => Action::Terminate,
                    7 => Action::Disarm,
                    _ => Action::Hold,
                };
                let r = if i.policy_released && faulty {
                    Reason::PolicyReleased
                } else if faulty && !silent {
                    Reason::PolicyCommandsFaulty
                } else {
                    Reason::PolicyLinkLost
                };
                out.push((r, a));
            }
        } else {
            self.policy_lost = false;
        }
    }

    /// Geofence breach while armed.
    fn check_geofence(&mut self, i: &Inputs, p: &Params, out: &mut Vec<(Reason, Action)>) {
        // Geofence (PX4 geofence: max horizontal distance from home and max height, and the
        // uploaded fence's polygons and circles).
        // At the limit is outside: PX4's inside is `dist < GF_MAX_*` (`geofence.cpp`), as
        // `geofence::check` has it.
        let breach = (p.gf_max_hor_m > 0.0 && i.dist_home_hor_m >= p.gf_max_hor_m)
            || (p.gf_max_ver_m > 0.0 && i.height_above_home_m >= p.gf_max_ver_m)
            || i.outside_fence;
        self.fence = breach && i.armed;
        if breach && i.armed && !self.fence_acted {
            self.fence_acted = true;
            let a = match p.gf_action {
                0 => None,
                1 => Some(Action::Warn),
                2 => Some(Action::Hold),
                3 => Some(Action::Rtl),
                4 => Some(Action::Terminate),
                5 => Some(Action::Land),
                _ => Some(Action::Hold),
            };
            if let Some(a) = a {
                out.push((Reason::Geofence, a));
            }
        } else if !i.armed || (!breach && !i.in_geofence_action_mode) {
            self.fence_acted = false;
        }
    }

    /// Battery levels, each reported once as it is reached.
    fn check_battery(&mut self, i: &Inputs, p: &Params, out: &mut Vec<(Reason, Action)>) {
        // Battery (PX4 battery warning levels and COM_LOW_BAT_ACT).
        let level = if i.battery_remaining <= p.bat_emerg {
            3
        } else if i.battery_remaining <= p.bat_crit {
            2
        } else if i.battery_remaining <= p.bat_low {
            1
        } else {
            0
        };
        if level > self.battery_level {
            self.battery_level = level;
            let in_flight = i.armed && i.in_air;
            let (r, a) = match level {
                1 => (Reason::BatteryLow, Action::Warn),
                2 => (
                    Reason::BatteryCritical,
                    match p.low_bat_act {
                        2 if in_flight => Action::Land,
                        3 if in_flight => Action::Rtl,
                        _ => Action::Warn,
                    },
                ),
                _ => (
                    Reason::BatteryEmergency,
                    match p.low_bat_act {
                        2 | 3 if in_flight => Action::Land,
                        _ => Action::Warn,
                    },
                ),
            };
            out.push((r, a));
        } else if level < self.battery_level {
            // Battery swapped or recovered: re-arm the levels.
            self.battery_level = level;
        }
    }

    /// Crash: motors off.
    fn check_crash(&mut self, i: &Inputs, out: &mut Vec<(Reason, Action)>) {
        // Crash: motors off (PX4 failure detector with lockdown).
        if i.crashed && i.armed && !self.crash {
            self.crash = true;
            out.push((Reason::Crash, Action::Disarm));
        } else if !i.armed {
            self.crash = false;
        }
    }

    /// Whether the vehicle is outside its geofence now (while armed).
    pub fn fence_breached(&self) -> bool {
        self.fence
    }

    /// Whether a failsafe is currently active (HEARTBEAT system_status CRITICAL).
    pub fn critical(&self) -> bool {
        self.gcs_lost || self.policy_lost || self.fence || self.battery_level >= 2 || self.crash
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> Params {
        Params {
            nav_dll_act: 2,
            com_dl_loss_t_s: 10.0,
            com_of_loss_t_s: 1.0,
            com_obl_rc_act: 5,
            gf_action: 3,
            gf_max_hor_m: 100.0,
            gf_max_ver_m: 0.0,
            low_bat_act: 3,
            bat_low: 0.15,
            bat_crit: 0.07,
            bat_emerg: 0.05,
        }
    }

    fn flying() -> Inputs {
        Inputs {
            armed: true,
            in_air: true,
            gcs_silence_s: Some(0.0),
            battery_remaining: 0.9,
            ..Inputs::default()
        }
    }

    #[test]
    fn gcs_loss_trips_once_after_timeout_and_regains() {
        let p = params();
        let mut f = Failsafe::default();
        let mut i = flying();
        // Advance the silence by hand: nothing until it exceeds COM_DL_LOSS_T.
        for s in [1.0, 5.0, 9.99, 10.0] {
            i.gcs_silence_s = Some(s);
            assert!(f.update(&i, &p).is_empty(), "at {s}");
        }
        i.gcs_silence_s = Some(10.01);
        assert_eq!(f.update(&i, &p), vec![(Reason::GcsLinkLost, Action::Rtl)]);
        i.gcs_silence_s = Some(30.0);
        assert!(f.update(&i, &p).is_empty(), "latched");
        assert!(f.critical());
        i.gcs_silence_s = Some(0.1);
        assert_eq!(
            f.update(&i, &p),
            vec![(Reason::GcsLinkRegained, Action::Warn)]
        );
    }

    #[test]
    fn gcs_loss_never_trips_without_a_gcs_or_when_disabled() {
        let mut p = params();
        let mut f = Failsafe::default();
        let mut i = flying();
        i.gcs_silence_s = None;
        assert!(f.update(&i, &p).is_empty());
        p.nav_dll_act = 0;
        i.gcs_silence_s = Some(100.0);
        assert_eq!(f.update(&i, &p), vec![(Reason::GcsLinkLost, Action::Warn)]);
    }

    #[test]
    fn policy_silence_and_fault_runs_hand_back_control() {
        let p = params();
        let mut f = Failsafe::default();
        let mut i = flying();
        i.policy_in_control = true;
        i.policy_silence_s = Some(0.5);
        assert!(f.update(&i, &p).is_empty());
        i.policy_silence_s = Some(1.5);
        assert_eq!(
            f.update(&i, &p),
            vec![(Reason::PolicyLinkLost, Action::Hold)]
        );
        // Policy no longer in control: re-armed.
        i.policy_in_control = false;
        assert!(f.update(&i, &p).is_empty());
        i.policy_in_control = true;
        i.policy_silence_s = Some(0.01);
        i.policy_fault_run = POLICY_FAULT_RUN_LIMIT - 1;
        assert!(f.update(&i, &p).is_empty());
        i.policy_fault_run = POLICY_FAULT_RUN_LIMIT;
        assert_eq!(
            f.update(&i, &p),
            vec![(Reason::PolicyCommandsFaulty, Action::Hold)]
        );
    }

    #[test]
    fn geofence_and_battery_escalation() {
        let p = params();
        let mut f = Failsafe::default();
        let mut i = flying();
        i.dist_home_hor_m = 99.9;
        assert!(f.update(&i, &p).is_empty());
        // At GF_MAX_HOR_DIST (100 m) is outside, as in PX4.
        i.dist_home_hor_m = 100.0;
        assert_eq!(f.update(&i, &p), vec![(Reason::Geofence, Action::Rtl)]);
        i.dist_home_hor_m = 50.0;
        // The uploaded fence's areas trip the same check.
        i.outside_fence = true;
        assert!(
            f.update(&i, &p).is_empty(),
            "the same breach, still latched"
        );
        i.outside_fence = false;
        assert!(f.update(&i, &p).is_empty());
        i.outside_fence = true;
        assert_eq!(f.update(&i, &p), vec![(Reason::Geofence, Action::Rtl)]);
        i.outside_fence = false;
        i.dist_home_hor_m = 100.5;
        assert!(f.update(&i, &p).is_empty(), "still the same breach");
        // Back and forth across the line while still in the action's mode: acted on once.
        i.in_geofence_action_mode = true;
        for d in [99.0, 101.0, 99.0, 102.0] {
            i.dist_home_hor_m = d;
            assert!(f.update(&i, &p).is_empty(), "at {d} m");
            assert_eq!(f.fence_breached(), d >= 100.0);
        }
        // A mode change, inside: the next breach is acted on again.
        i.in_geofence_action_mode = false;
        i.dist_home_hor_m = 99.0;
        assert!(f.update(&i, &p).is_empty());
        i.dist_home_hor_m = 101.0;
        assert_eq!(f.update(&i, &p), vec![(Reason::Geofence, Action::Rtl)]);
        i.dist_home_hor_m = 50.0;
        i.battery_remaining = 0.14;
        assert_eq!(f.update(&i, &p), vec![(Reason::BatteryLow, Action::Warn)]);
        i.battery_remaining = 0.06;
        assert_eq!(
            f.update(&i, &p),
            vec![(Reason::BatteryCritical, Action::Rtl)]
        );
        i.battery_remaining = 0.01;
        assert_eq!(
            f.update(&i, &p),
            vec![(Reason::BatteryEmergency, Action::Land)]
        );
        assert!(f.update(&i, &p).is_empty());
    }

    #[test]
    fn crash_disarms_once() {
        let p = params();
        let mut f = Failsafe::default();
        let mut i = flying();
        i.crashed = true;
        assert_eq!(f.update(&i, &p), vec![(Reason::Crash, Action::Disarm)]);
        assert!(f.update(&i, &p).is_empty());
    }
}
