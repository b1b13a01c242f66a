//! HIL_ACTUATOR_CONTROLS: the autopilot's answer to one state.
//!
//! `time_usec` echoes the `time_usec` of the HIL_STATE_QUATERNION it answers;
//! `controls[0..4]` are the normalised rotor commands in [0, 1], control i driving motor i+1 in
//! PX4's quadrotor-X order (DESIGN.md "Physics"); `controls[4..16]` are 0; `flags` bit 0
//! (`HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`) says the autopilot runs in lockstep, as PX4's
//! `SimulatorMavlink::send_controls` sets it; `mode` is armed with a custom mode (the policy
//! runs only armed). Quantisation: none, the commands are f32 on both ends.
//!
//! A **release** is a HIL_ACTUATOR_CONTROLS whose `mode` lacks `MAV_MODE_FLAG_SAFETY_ARMED`
//! (the spec: `mode` is the sender's "system mode, includes arming state"; the policy runs only
//! armed): the autopilot says its policy no longer commands (a run of faults stopped it), and
//! the vehicle hands control back at once instead of waiting COM_OF_LOSS_T. Its controls are
//! NaN, so that a vehicle that ignores `mode` rejects them as non-finite and falls back after
//! its own run of rejections instead of flying them.
//!
//! Decoding checks nothing: whether a command is acceptable (finite, in range, answering a
//! state that was sent) is the vehicle's judgement (sitl `vehicle::policy_link`).

use mavlink::dialects::common::{
    HIL_ACTUATOR_CONTROLS_DATA, HilActuatorControlsFlags, MavModeFlag,
};

/// Rotor commands in a HIL_ACTUATOR_CONTROLS.
pub const MOTORS: usize = 4;

/// One command of the policy link.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActuatorCommand {
    /// The `time_usec` of the state answered.
    pub time_us: u64,
    /// Normalised rotor commands, motor 1..4 (PX4 order), nominally in [0, 1].
    pub motors: [f32; MOTORS],
    /// The lockstep flag.
    pub lockstep: bool,
}

/// The lockstep flag of `flags` (PX4's simulator API).
pub const LOCKSTEP_FLAG: HilActuatorControlsFlags =
    HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP;

/// The message for `c`.
pub fn encode(c: &ActuatorCommand) -> HIL_ACTUATOR_CONTROLS_DATA {
    let mut controls = [0.0f32; 16];
    controls[..MOTORS].copy_from_slice(&c.motors);
    HIL_ACTUATOR_CONTROLS_DATA {
        time_usec: c.time_us,
        flags: if c.lockstep {
            LOCKSTEP_FLAG
        } else {
            HilActuatorControlsFlags::empty()
        },
        controls,
        mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    }
}

/// The release answering the state stamped `time_us` (see the module docs).
pub fn release(time_us: u64, lockstep: bool) -> HIL_ACTUATOR_CONTROLS_DATA {
    let mut m = encode(&ActuatorCommand {
        time_us,
        motors: [f32::NAN; MOTORS],
        lockstep,
    });
    m.mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    m
}

/// Whether `m` is a release: the sender is not armed, so its controls command nothing.
pub fn is_release(m: &HIL_ACTUATOR_CONTROLS_DATA) -> bool {
    !m.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
}

/// The command `m` carries (unchecked; see the module docs).
pub fn decode(m: &HIL_ACTUATOR_CONTROLS_DATA) -> ActuatorCommand {
    let mut motors = [0.0f32; MOTORS];
    motors.copy_from_slice(&m.controls[..MOTORS]);
    ActuatorCommand {
        time_us: m.time_usec,
        motors,
        lockstep: m.flags.contains(LOCKSTEP_FLAG),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn lockstep_is_bit_0_and_other_flags_are_ignored() {
        let c = ActuatorCommand {
            time_us: 7,
            motors: [0.1, 0.2, 0.3, 0.4],
            lockstep: true,
        };
        let m = encode(&c);
        assert_eq!(m.flags.bits(), 1);
        assert_eq!(&m.controls[4..], &[0.0; 12]);
        let mut other = m.clone();
        other.flags = HilActuatorControlsFlags::from_bits_retain(0xFE);
        assert!(!decode(&other).lockstep);
    }

    #[test]
    fn a_release_is_a_disarmed_mode_with_nan_controls() {
        let r = release(42, true);
        assert!(is_release(&r));
        assert_eq!(r.time_usec, 42);
        assert!(decode(&r).lockstep);
        assert!(r.controls[..MOTORS].iter().all(|c| c.is_nan()));
        let c = encode(&ActuatorCommand::default());
        assert!(!is_release(&c));
    }

    proptest! {
        #[test]
        fn round_trip_is_exact(t in proptest::num::u64::ANY,
                               m in proptest::array::uniform4(proptest::num::f32::ANY),
                               lockstep in proptest::bool::ANY) {
            let c = ActuatorCommand { time_us: t, motors: m, lockstep };
            let d = decode(&encode(&c));
            prop_assert_eq!(d.time_us, t);
            prop_assert_eq!(d.lockstep, lockstep);
            // Bitwise, so that NaN payloads count too.
            prop_assert_eq!(d.motors.map(f32::to_bits), m.map(f32::to_bits));
            let (a, b) = (encode(&d), encode(&c));
            prop_assert_eq!(a.controls.map(f32::to_bits), b.controls.map(f32::to_bits));
            prop_assert_eq!((a.time_usec, a.flags, a.mode), (b.time_usec, b.flags, b.mode));
        }
    }
}
