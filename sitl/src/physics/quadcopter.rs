//! One simulated quadcopter: a preset, a dynamics model, and the pure step function.

use nalgebra::Vector3;

use super::ground;
use super::mixer::Mixer;
use super::motor::{MotorLag, MotorSchedule, command_to_rotor_speed};
use super::paper_model::PaperModel;
use super::preset::{GRAVITY_M_S2, Preset};
use super::rigid_body::RigidBody;
use super::state::State;

/// Which dynamics model steps the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ModelKind {
    /// The full rigid-body model (quaternion, Newton-Euler, drag). The default.
    #[default]
    RigidBody,
    /// The paper's Euler-angle model, eqs. (1)-(9).
    Paper,
}

impl std::str::FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "rigid_body" | "rigid-body" | "rigidbody" => Ok(ModelKind::RigidBody),
            "paper" => Ok(ModelKind::Paper),
            _ => Err(format!(
                "unknown dynamics model `{s}` (expected `rigid_body` or `paper`)"
            )),
        }
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ModelKind::RigidBody => "rigid_body",
            ModelKind::Paper => "paper",
        })
    }
}

/// A dynamics model: advances position, velocity, attitude and body rates over one step
/// given the rotor speeds at the RK4 sample times. Ground contact and motors are shared.
pub trait Dynamics {
    fn advance(&self, mixer: &Mixer, state: &mut State, motors: &MotorSchedule, dt_s: f64);
}

impl Dynamics for RigidBody {
    #[inline]
    fn advance(&self, mixer: &Mixer, state: &mut State, motors: &MotorSchedule, dt_s: f64) {
        RigidBody::advance(self, mixer, state, motors, dt_s)
    }
}

impl Dynamics for PaperModel {
    #[inline]
    fn advance(&self, _mixer: &Mixer, state: &mut State, motors: &MotorSchedule, dt_s: f64) {
        PaperModel::advance(self, state, motors, dt_s)
    }
}

/// A step length with its motor decay factors (see [`Quadcopter::fixed_step`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedStep {
    pub dt_s: f64,
    half_decay: (f64, f64),
}

/// A simulated quadcopter. Immutable: all state lives in [`State`], so one `Quadcopter`
/// steps any number of vehicles (see [`super::batch`]).
#[derive(Debug, Clone)]
pub struct Quadcopter {
    preset: Preset,
    kind: ModelKind,
    mixer: Mixer,
    lag: MotorLag,
    rigid: RigidBody,
    paper: PaperModel,
    weight_n: f64,
}

impl Quadcopter {
    pub fn new(preset: Preset, kind: ModelKind) -> Quadcopter {
        Quadcopter {
            mixer: Mixer::new(&preset),
            lag: MotorLag::from_preset(&preset),
            rigid: RigidBody::new(&preset),
            paper: PaperModel::new(&preset),
            weight_n: preset.mass_kg * GRAVITY_M_S2,
            preset,
            kind,
        }
    }

    pub fn preset(&self) -> &Preset {
        &self.preset
    }

    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    pub fn mixer(&self) -> &Mixer {
        &self.mixer
    }

    pub fn motor_lag(&self) -> &MotorLag {
        &self.lag
    }

    /// One physics step with normalised motor commands in [0, 1] (PX4 motor order; control
    /// i of HIL_ACTUATOR_CONTROLS is motor i+1). Out-of-range commands are clamped and
    /// non-finite ones count as 0 ([`command_to_rotor_speed`]). Pure: no allocation, no I/O,
    /// no clock; never panics. A `dt_s` that is not a finite positive number does nothing.
    #[inline]
    pub fn step(&self, state: &mut State, cmd: &[f64; 4], dt_s: f64) {
        let w_ref = cmd.map(|u| command_to_rotor_speed(u, &self.preset));
        self.step_rotor_speed(state, &w_ref, dt_s);
    }

    /// One physics step with rotor speed references (rad/s) instead of commands, clamped to
    /// [0, rotor_speed_max]. A disarmed vehicle steps with `[0.0; 4]` (motors stop; command 0
    /// of an armed vehicle is the idle speed `rotor_speed_min_rad_s`).
    #[inline]
    pub fn step_rotor_speed(&self, state: &mut State, rotor_speed_ref_rad_s: &[f64; 4], dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        self.step_with_decay(
            state,
            rotor_speed_ref_rad_s,
            dt_s,
            self.lag.half_step_decay(dt_s),
        );
    }

    /// A fixed step of `dt_s` whose motor decay factors are computed once ([`Self::step_fixed`]
    /// with it is [`Self::step`] without two `exp` per step: the flight controller's loop).
    pub fn fixed_step(&self, dt_s: f64) -> FixedStep {
        FixedStep {
            dt_s,
            half_decay: self.lag.half_step_decay(dt_s),
        }
    }

    /// [`Self::step`] with a precomputed [`FixedStep`]; bit-identical to `step(.., fixed.dt_s)`.
    #[inline]
    pub fn step_fixed(&self, state: &mut State, cmd: &[f64; 4], fixed: &FixedStep) {
        if !(fixed.dt_s.is_finite() && fixed.dt_s > 0.0) {
            return;
        }
        let w_ref = cmd.map(|u| command_to_rotor_speed(u, &self.preset));
        self.step_with_decay(state, &w_ref, fixed.dt_s, fixed.half_decay);
    }

    /// The step with the motor decay factors of `dt_s` precomputed (shared by the batch).
    #[inline]
    pub(crate) fn step_with_decay(
        &self,
        state: &mut State,
        rotor_speed_ref_rad_s: &[f64; 4],
        dt_s: f64,
        half_decay: (f64, f64),
    ) {
        let w_max = self.preset.rotor_speed_max_rad_s;
        let w_ref = rotor_speed_ref_rad_s.map(|w| {
            if w.is_finite() {
                w.clamp(0.0, w_max)
            } else {
                0.0
            }
        });
        let motors = MotorSchedule::new(&state.rotor_speed_rad_s, &w_ref, half_decay);
        state.rotor_speed_rad_s = motors.end;
        if state.on_ground {
            // Held level by the ground, so the thrust is vertical: lift off once it exceeds
            // the weight at the end of the step.
            if self.mixer.wrench(&motors.end).thrust_n <= self.weight_n {
                ground::hold(state);
                return;
            }
            state.on_ground = false;
        }
        match self.kind {
            ModelKind::RigidBody => self.rigid.advance(&self.mixer, state, &motors, dt_s),
            ModelKind::Paper => self.paper.advance(state, &motors, dt_s),
        }
        ground::resolve_contact(state);
    }

    /// Specific force (m/s^2, body FRD): what an ideal accelerometer reads, i.e. the
    /// non-gravitational acceleration (rotor thrust, drag; on the ground, the ground's push).
    pub fn specific_force_frd(&self, state: &State) -> Vector3<f64> {
        if state.on_ground {
            return state
                .att
                .inverse_transform_vector(&Vector3::new(0.0, 0.0, -GRAVITY_M_S2));
        }
        let wr = self.mixer.wrench(&state.rotor_speed_rad_s);
        let mut f = Vector3::new(0.0, 0.0, -wr.thrust_n);
        if self.kind == ModelKind::RigidBody {
            let vb = state.airspeed_frd_m_s();
            let d = self.preset.linear_drag;
            f -= Vector3::new(d[0] * vb.x, d[1] * vb.y, d[2] * vb.z);
        }
        f / self.preset.mass_kg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_kind_parses_and_prints() {
        for k in [ModelKind::RigidBody, ModelKind::Paper] {
            assert_eq!(k.to_string().parse::<ModelKind>().unwrap(), k);
        }
        assert!("euler".parse::<ModelKind>().is_err());
    }

    #[test]
    fn bad_dt_is_a_no_op() {
        let q = Quadcopter::new(Preset::builtin("crazyflie").unwrap(), ModelKind::RigidBody);
        let p = q.preset().clone();
        let mut s = State::hovering(&p, Vector3::new(0.0, 0.0, -1.0), 0.0);
        let before = s;
        for dt in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            q.step(&mut s, &[1.0; 4], dt);
            assert_eq!(s, before);
        }
    }

    #[test]
    fn garbage_commands_never_produce_non_finite_state() {
        for kind in [ModelKind::RigidBody, ModelKind::Paper] {
            let q = Quadcopter::new(Preset::builtin("px4_quad").unwrap(), kind);
            let mut s = State::hovering(q.preset(), Vector3::new(0.0, 0.0, -5.0), 0.0);
            let cmds = [
                [f64::NAN, 1.0, f64::INFINITY, -1.0],
                [1e300, -1e300, 0.5, f64::NEG_INFINITY],
            ];
            for i in 0..500 {
                q.step(&mut s, &cmds[i % 2], 0.01);
                assert!(s.is_finite(), "{kind}: {s:?}");
            }
        }
    }

    #[test]
    fn landed_specific_force_is_one_g_up() {
        let q = Quadcopter::new(Preset::builtin("px4_quad").unwrap(), ModelKind::RigidBody);
        let s = State::landed(Vector3::zeros(), 1.0);
        let f = q.specific_force_frd(&s);
        assert!((f - Vector3::new(0.0, 0.0, -GRAVITY_M_S2)).norm() < 1e-12);
    }
}
