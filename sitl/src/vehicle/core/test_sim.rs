//! The test harness of the vehicle and its parts: a [`Vehicle`] driven by hand, datagrams in,
//! steps and wall time, what it sends decoded.

use mavlink::dialects::common::*;

use super::{Config, Link, Vehicle};
use crate::vehicle::params::Param;
use crate::vehicle::wire::{LinkStats, decode_datagram, encode_v2};
// What the tests of the vehicle's parts use besides their module's names (`use test_sim::*`).
pub(crate) use crate::physics::{Preset, SensorNoise};
pub(crate) use mission::{PX4_SITL_HOME, World, WorldKind};

pub(crate) const GCS_SYS: u8 = 255;
pub(crate) const GCS_COMP: u8 = 190;

pub(crate) struct Sim {
    pub(crate) v: Vehicle,
    pub(crate) wall_us: u64,
    pub(crate) gcs_rx: Vec<MavMessage>,
    pub(crate) policy_rx: Vec<MavMessage>,
    pub(crate) seq: u8,
}

impl Sim {
    /// An x500 (sysid 1) in the open world of seed 1, ideal sensors.
    pub(crate) fn new() -> Sim {
        Sim::with(|_| {})
    }

    /// [`Sim::new`] with its config changed by `f` first.
    pub(crate) fn with(f: impl FnOnce(&mut Config)) -> Sim {
        let mut c = Config::new(
            1,
            Preset::builtin("px4_quad").unwrap(),
            World::generate(WorldKind::Open, 1),
            PX4_SITL_HOME,
        );
        c.noise = SensorNoise::ideal();
        f(&mut c);
        Sim {
            v: Vehicle::new(c),
            wall_us: 0,
            gcs_rx: Vec::new(),
            policy_rx: Vec::new(),
            seq: 0,
        }
    }

    pub(crate) fn send(&mut self, link: Link, sys: u8, comp: u8, msg: MavMessage) {
        let b = encode_v2(sys, comp, self.seq, &msg);
        self.seq = self.seq.wrapping_add(1);
        self.v.handle_datagram(link, self.wall_us, &b);
        self.collect();
    }

    pub(crate) fn gcs(&mut self, msg: MavMessage) {
        self.send(Link::Gcs, GCS_SYS, GCS_COMP, msg);
    }

    pub(crate) fn collect(&mut self) {
        let mut st = LinkStats::default();
        while let Some((link, bytes)) = self.v.poll_transmit() {
            for f in decode_datagram(&bytes, &mut st) {
                match link {
                    Link::Gcs => self.gcs_rx.push(f.msg),
                    Link::Policy => self.policy_rx.push(f.msg),
                }
            }
        }
        assert_eq!(st.malformed_datagrams, 0);
    }

    /// Runs `s` seconds of simulation in real time (wall = sim), with a GCS heartbeat
    /// every second.
    pub(crate) fn run(&mut self, s: f64) {
        let steps = (s * 1e6 / self.v.step_us() as f64) as u64;
        for _ in 0..steps {
            self.v.step();
            self.wall_us = self.v.sim_us();
            if self.wall_us.is_multiple_of(1_000_000) {
                self.gcs(heartbeat_gcs());
            }
            self.v.handle_wall_time(self.wall_us);
            self.collect();
        }
    }

    pub(crate) fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.gcs_rx.clear();
        self.gcs(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }));
        self.ack_of(command)
    }

    /// The result of the COMMAND_ACK for `command` among the messages since the last command.
    fn ack_of(&self, command: MavCmd) -> MavResult {
        self.gcs_rx
            .iter()
            .find_map(|m| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .expect("every command is answered")
    }

    /// COMMAND_INT with params 1-4, x, y (degE7) and z (m AMSL), in MAV_FRAME_GLOBAL.
    pub(crate) fn command_int(
        &mut self,
        command: MavCmd,
        p: [f32; 4],
        x: i32,
        y: i32,
        z: f32,
    ) -> MavResult {
        self.gcs_rx.clear();
        self.gcs(MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            x,
            y,
            z,
            command,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            current: 0,
            autocontinue: 0,
        }));
        self.ack_of(command)
    }

    pub(crate) fn texts(&self) -> Vec<String> {
        self.gcs_rx
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => t.text.to_str().ok().map(str::to_string),
                _ => None,
            })
            .collect()
    }

    pub(crate) fn height(&self) -> f64 {
        -self.v.state().pos_ned_m.z
    }

    /// The `time_usec` of the states the vehicle sent the policy since the last call.
    pub(crate) fn new_states(&mut self) -> Vec<u64> {
        self.policy_rx
            .drain(..)
            .filter_map(|m| match m {
                MavMessage::HIL_STATE_QUATERNION(h) => Some(h.time_usec),
                _ => None,
            })
            .collect()
    }

    /// An autopilot (1/191) that answers every new state with the hover command.
    pub(crate) fn answer_hover(&mut self) {
        let hover = self.v.params().f(Param::MPC_THR_HOVER);
        for t in self.new_states() {
            let mut controls = [0.0f32; 16];
            controls[..4].fill(hover);
            self.send(
                Link::Policy,
                1,
                191,
                MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                    time_usec: t,
                    controls,
                    mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                    flags: HilActuatorControlsFlags::empty(),
                }),
            );
        }
    }

    /// The hover-answering autopilot heard, then `seconds` of it answering.
    pub(crate) fn run_answering(&mut self, seconds: f64) {
        let n = (seconds / 0.01).round() as usize;
        for _ in 0..n {
            self.run(0.01);
            self.answer_hover();
        }
    }

    /// Armed, 2.5 m up (MIS_TAKEOFF_ALT), the policy flying in Neural Control.
    pub(crate) fn policy_in_neural_control() -> Sim {
        let mut s = Sim::new();
        s.run(0.2);
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm_args());
        s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, NAN7);
        s.run(6.0);
        s.send(Link::Policy, 1, 191, heartbeat_gcs());
        s.run_answering(0.5);
        assert_eq!(
            s.command(MavCmd::MAV_CMD_DO_SET_MODE, SET_NEURAL_CONTROL),
            MavResult::MAV_RESULT_ACCEPTED
        );
        s.run_answering(0.2);
        assert!(s.v.policy_flying());
        s
    }
}

/// DO_SET_MODE's params for Neural Control (AUTO, sub mode EXTERNAL1).
pub(crate) const SET_NEURAL_CONTROL: [f32; 7] = [1.0, 4.0, 11.0, 0.0, 0.0, 0.0, 0.0];

pub(crate) fn heartbeat_gcs() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

pub(crate) const NAN7: [f32; 7] = [f32::NAN; 7];

pub(crate) fn arm_args() -> [f32; 7] {
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
}
