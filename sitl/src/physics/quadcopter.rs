//! One simulated quadcopter: a preset, a dynamics model, and the pure step function.

use nalgebra::Vector3;

use super::ground;
use super::lanes::LANES;
use super::mixer::Mixer;
use super::motor::{MotorLag, MotorSchedule, command_to_rotor_speed};
use super::paper_model::PaperModel;
use super::preset::{GRAVITY_M_S2, Preset};
use super::rigid_body::RigidBody;
use super::state::{State, StateSlots};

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
#[derive(Debug, Clone, PartialEq)]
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

    /// [`Self::step_fixed`] of `states.slot(i)` with `cmds[i]` for i < min(slots, cmds.len()), on
    /// the calling thread, the vehicles in the air [`LANES`] at a time (the batch's path; each
    /// vehicle gets the bits `step_fixed` gives it). For a caller whose states are not one
    /// slice (the training environment's agents), through [`StateSlots`].
    pub fn step_slots<S: StateSlots + ?Sized>(
        &self,
        states: &mut S,
        cmds: &[[f64; 4]],
        fixed: &FixedStep,
    ) {
        if !(fixed.dt_s.is_finite() && fixed.dt_s > 0.0) {
            return;
        }
        self.step_many(states, cmds, fixed.dt_s, fixed.half_decay);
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
        let Some(motors) = self.begin_step(state, rotor_speed_ref_rad_s, half_decay) else {
            return;
        };
        match self.kind {
            ModelKind::RigidBody => self.rigid.advance(&self.mixer, state, &motors, dt_s),
            ModelKind::Paper => self.paper.advance(state, &motors, dt_s),
        }
        ground::resolve_contact(state);
    }

    /// The step's start, before the dynamics: the rotor speeds over the step (the state keeps
    /// the end's), and the ground's hold. `None`: held on the ground, the step is done.
    #[inline(always)]
    fn begin_step(
        &self,
        state: &mut State,
        rotor_speed_ref_rad_s: &[f64; 4],
        half_decay: (f64, f64),
    ) -> Option<MotorSchedule> {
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
                return None;
            }
            state.on_ground = false;
        }
        Some(motors)
    }

    /// [`Self::step`] of `states[i]` with `cmds[i]` for i < min(states.len(), cmds.len()), a fixed `dt_s` (with
    /// its [`MotorLag::half_step_decay`] factors), on the calling thread. The rigid body's
    /// vehicles in the air are integrated [`LANES`] at a time ([`RigidBody::advance_lanes`]);
    /// every vehicle gets the bits [`Self::step`] gives it (tests hold it).
    pub(crate) fn step_many<S: StateSlots + ?Sized>(
        &self,
        states: &mut S,
        cmds: &[[f64; 4]],
        dt_s: f64,
        half_decay: (f64, f64),
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (detected just above), all that `step_many_avx2` needs.
            unsafe { self.step_many_avx2(states, cmds, dt_s, half_decay) };
            return;
        }
        self.step_many_portable(states, cmds, dt_s, half_decay);
    }

    /// [`Self::step_many`] compiled for AVX2 (four f64 per instruction, where the portable
    /// build has SSE2's two). Only the instructions differ: AVX2 has no fused multiply-add
    /// (that is FMA, not enabled here), and every lane operation rounds as the f64 one.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_many_avx2<S: StateSlots + ?Sized>(
        &self,
        states: &mut S,
        cmds: &[[f64; 4]],
        dt_s: f64,
        half_decay: (f64, f64),
    ) {
        self.step_many_portable(states, cmds, dt_s, half_decay);
    }

    /// [`Self::step_many`] for any CPU.
    #[inline(always)]
    fn step_many_portable<S: StateSlots + ?Sized>(
        &self,
        states: &mut S,
        cmds: &[[f64; 4]],
        dt_s: f64,
        half_decay: (f64, f64),
    ) {
        let n = states.slots().min(cmds.len());
        if self.kind != ModelKind::RigidBody {
            for (i, cmd) in cmds[..n].iter().enumerate() {
                let w_ref = cmd.map(|u| command_to_rotor_speed(u, &self.preset));
                self.step_with_decay(states.slot(i), &w_ref, dt_s, half_decay);
            }
            return;
        }
        let mut group = [0usize; LANES];
        let mut motors = [MotorSchedule::constant(&[0.0; 4]); LANES];
        let mut len = 0;
        for (i, cmd) in cmds[..n].iter().enumerate() {
            let w_ref = cmd.map(|u| command_to_rotor_speed(u, &self.preset));
            let Some(m) = self.begin_step(states.slot(i), &w_ref, half_decay) else {
                continue;
            };
            group[len] = i;
            motors[len] = m;
            len += 1;
            if len == LANES {
                self.finish_lanes(states, &group, &motors, len, dt_s);
                len = 0;
            }
        }
        if len > 0 {
            self.finish_lanes(states, &group, &motors, len, dt_s);
        }
    }

    /// The rest of [`Self::step_with_decay`] for a group of [`Self::step_many`]: the dynamics,
    /// then the ground contact.
    #[inline(always)]
    fn finish_lanes<S: StateSlots + ?Sized>(
        &self,
        states: &mut S,
        group: &[usize; LANES],
        motors: &[MotorSchedule; LANES],
        len: usize,
        dt_s: f64,
    ) {
        self.rigid
            .advance_lanes(&self.mixer, states, group, motors, len, dt_s);
        for &i in &group[..len] {
            ground::resolve_contact(states.slot(i));
        }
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

    /// A fixed pseudo-random sequence in [0, 1) (a 64-bit LCG, Knuth's MMIX constants).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn within(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next()
        }
    }

    /// Vehicles of every kind the batch must step as the single step does: in the air at any
    /// attitude, rates, speed and wind; on the ground (held, or lifting off); about to touch
    /// down within the step; and broken ones (a non-finite rate, a degenerate attitude).
    fn mixed_fleet(q: &Quadcopter, n: usize, rng: &mut Lcg) -> Vec<State> {
        let p = q.preset();
        (0..n)
            .map(|i| {
                let mut s = State::hovering(p, Vector3::new(i as f64, 0.0, -5.0), 0.0);
                s.att = nalgebra::UnitQuaternion::from_euler_angles(
                    rng.within(-1.0, 1.0),
                    rng.within(-1.0, 1.0),
                    rng.within(-3.0, 3.0),
                );
                s.vel_ned_m_s = Vector3::new(
                    rng.within(-3.0, 3.0),
                    rng.within(-3.0, 3.0),
                    rng.within(-3.0, 3.0),
                );
                s.omega_frd_rad_s = Vector3::new(
                    rng.within(-5.0, 5.0),
                    rng.within(-5.0, 5.0),
                    rng.within(-5.0, 5.0),
                );
                s.wind_ned_m_s = Vector3::new(rng.within(-4.0, 4.0), rng.within(-4.0, 4.0), 0.0);
                for w in &mut s.rotor_speed_rad_s {
                    *w = rng.within(0.0, p.rotor_speed_max_rad_s);
                }
                match i % 11 {
                    // Landed, held or lifting off with the commands it gets.
                    3 | 7 => s = State::landed(s.pos_ned_m, 0.4),
                    // A few centimetres up, falling fast: touches down within the step.
                    5 => {
                        s.pos_ned_m.z = -0.01;
                        s.vel_ned_m_s.z = 3.0;
                    }
                    // Broken: the integration diverges, the attitude must fall back.
                    9 if i % 2 == 0 => s.omega_frd_rad_s.x = f64::NAN,
                    9 => {
                        s.att = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                            0.0, 0.0, 0.0, 0.0,
                        ))
                    }
                    _ => {}
                }
                s
            })
            .collect()
    }

    fn bits(s: &State) -> Vec<u64> {
        let mut v: Vec<u64> = s
            .pos_ned_m
            .iter()
            .chain(s.vel_ned_m_s.iter())
            .chain(s.att.coords.iter())
            .chain(s.omega_frd_rad_s.iter())
            .chain(s.rotor_speed_rad_s.iter())
            .chain(std::iter::once(&s.touchdown_speed_m_s))
            .map(|x| x.to_bits())
            .collect();
        v.push(u64::from(s.on_ground));
        v
    }

    #[test]
    fn stepping_many_side_by_side_gives_every_vehicle_the_bits_of_the_single_step() {
        for preset in ["crazyflie", "px4_quad"] {
            for kind in [ModelKind::RigidBody, ModelKind::Paper] {
                let q = Quadcopter::new(Preset::builtin(preset).unwrap(), kind);
                let hover = q.preset().hover_command();
                let mut rng = Lcg(7);
                // Sizes around the lane count, and one of many groups.
                for n in [1, 2, 3, 4, 5, 7, 8, 9, 67] {
                    let start = mixed_fleet(&q, n, &mut rng);
                    let (mut one, mut many, mut portable) =
                        (start.clone(), start.clone(), start.clone());
                    let dt = 0.01;
                    let decay = q.motor_lag().half_step_decay(dt);
                    let (mut held, mut touched, mut broken) = (false, false, false);
                    for k in 0..60 {
                        let cmds: Vec<[f64; 4]> = (0..n)
                            .map(|i| {
                                let mut c = [0.0; 4];
                                for u in &mut c {
                                    *u = hover * rng.within(0.6, 1.6);
                                }
                                if (i + k) % 13 == 0 {
                                    c[1] = f64::NAN;
                                }
                                c
                            })
                            .collect();
                        for (s, c) in one.iter_mut().zip(&cmds) {
                            q.step(s, c, dt);
                        }
                        q.step_many(many.as_mut_slice(), &cmds, dt, decay);
                        q.step_many_portable(portable.as_mut_slice(), &cmds, dt, decay);
                        for i in 0..n {
                            let what =
                                format!("{preset} {kind}, {n} vehicles, step {k}, vehicle {i}");
                            assert_eq!(bits(&one[i]), bits(&many[i]), "{what}: step_many");
                            assert_eq!(bits(&one[i]), bits(&portable[i]), "{what}: portable");
                        }
                        held |= one
                            .iter()
                            .any(|s| s.on_ground && s.touchdown_speed_m_s == 0.0);
                        touched |= one.iter().any(|s| s.touchdown_speed_m_s > 0.0);
                        broken |= one.iter().any(|s| !s.is_finite());
                    }
                    // The fleet did all it was built for (else the test proves less).
                    if n == 67 {
                        assert!(held && touched && broken, "{held} {touched} {broken}");
                    }
                }
            }
        }
    }

    #[test]
    fn step_many_takes_the_shorter_of_states_and_commands() {
        let q = Quadcopter::new(Preset::builtin("crazyflie").unwrap(), ModelKind::RigidBody);
        let start = State::hovering(q.preset(), Vector3::new(0.0, 0.0, -5.0), 0.0);
        let mut s = vec![start; 6];
        let decay = q.motor_lag().half_step_decay(0.01);
        q.step_many(s.as_mut_slice(), &[[1.0; 4]; 3], 0.01, decay);
        assert!(s[..3].iter().all(|v| *v != start));
        assert!(s[3..].iter().all(|v| *v == start));
        q.step_many(&mut [] as &mut [State], &[[1.0; 4]; 3], 0.01, decay);
    }

    #[test]
    fn landed_specific_force_is_one_g_up() {
        let q = Quadcopter::new(Preset::builtin("px4_quad").unwrap(), ModelKind::RigidBody);
        let s = State::landed(Vector3::zeros(), 1.0);
        let f = q.specific_force_frd(&s);
        assert!((f - Vector3::new(0.0, 0.0, -GRAVITY_M_S2)).norm() < 1e-12);
    }
}
