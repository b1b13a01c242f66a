//! The vectorised environment: many agents, each a `sitl` quadcopter (the same `Quadcopter::step`
//! the simulator runs), flying the paper's task (ordered checkpoints of a `mission` course,
//! tau_max per checkpoint, crash and timeout end the attempt with the maximum penalty, restart
//! from a random checkpoint: seed paper sec. 3.2 and 4.2) or the hover task. Observation and
//! action are `autopilot::contract`'s, the one definition the deployed runtime uses.
//!
//! One step of all agents is one parallel pass over chunks of [`CHUNK`] agents: action mapping,
//! physics sub-steps (the chunk's vehicles [`sitl::physics::lanes::LANES`] at a time, in place,
//! when they share one body), gate crossing, collision, reward, reset and the next observation,
//! with no allocation. The calling thread steps chunks itself beside rayon's workers
//! ([`shards`]). Every agent has its own random stream, so results do not depend on which thread
//! steps which chunk.

use super::task::{self, Moved, Task};
use crate::config::{DomainConfig, TaskKind, TrainConfig};
use crate::env::course::Course;
use crate::env::reward::Attempt;
use autopilot::contract::{
    ACT_DIM, OBS_DIM, ObservationInput, VehicleView, action_to_motor_command,
    stack::{input_dim, push_frame},
    write_observation,
};
use mission::rng::Pcg64;
use nalgebra::{UnitQuaternion, Vector3};
use sitl::physics::{
    FixedStep, ModelKind, ModelScale, Preset, Quadcopter, State, StateSlots, Turbulence, Wind,
    WindConfig, command_at_voltage,
};

/// Extra (privileged) inputs of the centralised critic, after the actor's observation:
/// noise-free position error to the current target in NED (3), rotor speeds / max (4),
/// remaining time of the attempt or episode as a fraction (1), fraction of the course still to
/// fly (1).
pub const CRITIC_EXTRA: usize = 9;
/// Critic input width.
pub const CRITIC_DIM: usize = OBS_DIM + CRITIC_EXTRA;
/// Number of randomised vehicle variants drawn at start (parameter randomisation picks one per
/// episode, so that resets do not allocate).
const VARIANTS: usize = 64;
/// Evaluation flies at most this many different missions (one per episode).
pub const EVAL_MISSIONS: usize = 100;
/// Agents per parallel task (a multiple of the physics' lanes).
pub(super) const CHUNK: usize = 16;
pub use super::events::{GateEvent, GateEventKind};
pub use super::task::gates::COURSE_BOUND_M;
pub use super::task::hover::{HOVER_ALTITUDE_M, HOVER_SUCCESS_POS_M, HOVER_SUCCESS_SPEED_M_S};

/// Why an environment could not be made.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The vehicle preset.
    #[error("task.preset: {0}")]
    Preset(#[from] sitl::physics::PresetError),
    /// The course.
    #[error("course: {0}")]
    Course(String),
}

/// How one episode ended (for the record and the evaluation).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EpisodeEnd {
    /// Sum of rewards.
    pub ret: f64,
    /// Control steps.
    pub steps: u32,
    /// Duration, s.
    pub time_s: f64,
    /// Checkpoints passed.
    pub gates: u32,
    /// Mission complete (gates) / holding the point at the end (hover).
    pub success: bool,
    /// Ended by a crash.
    pub crash: bool,
    /// Ended by tau_max (gates).
    pub timeout: bool,
    /// Ended by crossing the gate's plane outside the frame (shaped `miss_radius_m`).
    pub missed: bool,
    /// The checkpoint index the episode started before.
    pub start_gate: u32,
    /// Distance to the target (hover point, or the current gate's centre) at the end, m.
    pub final_error_m: f64,
    /// Speed at the end, m/s.
    pub final_speed_m_s: f64,
}

/// How agents restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetMode {
    /// Training: the paper's rule (first episode at the start, then a random checkpoint after a
    /// crash or timeout), with small perturbations of the initial state.
    Train,
    /// Evaluation: every episode starts at the mission's start, at rest, unperturbed (hover:
    /// the same random initial-state distribution as training).
    Eval,
}

/// One agent: its vehicle, its episode so far and its random stream (the tasks read and
/// write the fields of their episode rules).
#[derive(Debug, Clone)]
pub(super) struct Agent {
    pub(super) state: State,
    pub(super) variant: usize,
    pub(super) last_action: [f32; ACT_DIM],
    pub(super) t_s: f64,
    pub(super) steps: u32,
    pub(super) ret: f64,
    pub(super) gate: usize,
    pub(super) start_gate: usize,
    pub(super) gates: u32,
    pub(super) attempt: Attempt,
    pub(super) prev_dist_m: f64,
    pub(super) first_episode: bool,
    pub(super) rng: Pcg64,
    pub(super) ended: Option<EpisodeEnd>,
    pub(super) target: Vector3<f64>,
    pub(super) course: usize,
    /// Evaluation: the current episode's gate events (see [`VecEnv::take_events`]).
    pub(super) events: Vec<GateEvent>,
    /// The episode's disturbances and estimator errors (`[task.domain]`).
    pub(super) domain: EpisodeDomain,
}

/// What `[task.domain]` drew for one agent's episode.
#[derive(Debug, Clone)]
pub(super) struct EpisodeDomain {
    /// The air (mean wind and turbulence).
    pub(super) wind: Wind,
    /// Actuator latency, physics sub-steps.
    pub(super) latency_substeps: usize,
    /// The last three motor commands, newest first (the latency's pipeline).
    pub(super) cmd_hist: [[f64; 4]; 3],
    /// Rotor-speed scale of the battery.
    pub(super) voltage: f64,
    /// Observation biases: position, velocity, attitude (rotation vector), body rate.
    pub(super) bias: [[f64; 3]; 4],
    /// State latency, control periods.
    pub(super) state_delay: usize,
    /// The estimates of the last `state_delay + 1` periods, a ring (`views_at` the newest);
    /// `views_len` of them written since the episode began.
    pub(super) views: [VehicleView; DomainConfig::MAX_STATE_DELAY + 1],
    pub(super) views_at: usize,
    pub(super) views_len: usize,
}

impl EpisodeDomain {
    fn new(seed: u64) -> EpisodeDomain {
        EpisodeDomain {
            wind: Wind::new(WindConfig::calm(), seed),
            latency_substeps: 0,
            cmd_hist: [[0.0; 4]; 3],
            voltage: 1.0,
            bias: [[0.0; 3]; 4],
            state_delay: 0,
            views: [VehicleView::at_rest([0.0; 3]); DomainConfig::MAX_STATE_DELAY + 1],
            views_at: 0,
            views_len: 0,
        }
    }

    /// Puts this period's estimate in, and returns the one of `state_delay` periods ago (the
    /// oldest there is, early in an episode: the vehicle was at its start before).
    fn delayed(&mut self, v: VehicleView) -> VehicleView {
        if self.state_delay == 0 {
            return v;
        }
        let n = self.views.len();
        self.views_at = (self.views_at + 1) % n;
        self.views[self.views_at] = v;
        self.views_len = (self.views_len + 1).min(n);
        let back = self.state_delay.min(self.views_len - 1);
        self.views[(self.views_at + n - back) % n]
    }
}

/// Read-only context of a step.
pub(super) struct Ctx<'a> {
    pub(super) cfg: &'a TrainConfig,
    /// The task's rules.
    pub(super) task: &'a dyn Task,
    pub(super) quads: &'a [Quadcopter],
    pub(super) courses: &'a [Course],
    pub(super) dt_ctrl_s: f64,
    pub(super) dt_phys_s: f64,
    pub(super) mode: ResetMode,
    pub(super) hover_action: f32,
    /// The physics sub-step of the one body every agent flies (none when bodies are
    /// randomised: each agent then steps its own with [`Quadcopter::step`]).
    pub(super) fixed: Option<FixedStep>,
}

/// One agent's output rows.
struct Rows<'a> {
    obs: &'a mut [f32],
    cobs: &'a mut [f32],
    final_cobs: &'a mut [f32],
}

/// The vectorised environment.
pub struct VecEnv {
    cfg: TrainConfig,
    quads: Vec<Quadcopter>,
    courses: Vec<Course>,
    /// The mission seed of each course.
    course_seeds: Vec<u64>,
    agents: Vec<Agent>,
    mode: ResetMode,
    hover_action: f32,
    /// Width of an actor input row: `task.obs_stack` observations (`autopilot::contract::stack`).
    obs_width: usize,
    /// Current actor inputs `[n, obs_width]`: each row the agent's last `task.obs_stack`
    /// observations, oldest first (the observation itself for a stack of one).
    pub obs: Vec<f32>,
    /// Current critic observations `[n, CRITIC_DIM]`.
    pub cobs: Vec<f32>,
    /// Critic observation after the last step, before any reset `[n, CRITIC_DIM]`.
    pub final_cobs: Vec<f32>,
    /// Rewards of the last step.
    pub reward: Vec<f32>,
    /// Episode ended at the last step.
    pub done: Vec<bool>,
    /// The end was a time limit, not a failure (bootstrap its value).
    pub truncated: Vec<bool>,
    /// See [`Ctx::fixed`].
    fixed: Option<FixedStep>,
    /// The threads that step chunks beside the caller ([`shards`]).
    helpers: shards::Helpers,
}

/// The action that holds hover: the contract maps `a` to command `(a + 1) / 2`.
pub fn hover_action(preset: &Preset) -> f32 {
    (2.0 * preset.hover_command() - 1.0).clamp(-1.0, 1.0) as f32
}

impl VecEnv {
    /// `n` agents on `cfg`'s task, seeded.
    pub fn new(cfg: &TrainConfig, n: usize, seed: u64, mode: ResetMode) -> Result<Self, EnvError> {
        let preset = Preset::load(&cfg.task.preset)?;
        let courses = match cfg.task.kind {
            TaskKind::Gates => {
                // Evaluation: one mission per episode (seeds mission_seed, mission_seed + 1, ...,
                // up to 100), so that 100 episodes are 100 different courses, most of them
                // never trained on, not 100 repeats of one deterministic flight.
                let (k, first) = match mode {
                    ResetMode::Train => (
                        cfg.task.missions,
                        cfg.task.train_mission_seed.unwrap_or(cfg.task.mission_seed),
                    ),
                    ResetMode::Eval => (n.clamp(1, EVAL_MISSIONS), cfg.task.mission_seed),
                };
                // Evaluation measures passes through the true frame.
                let margin = match mode {
                    ResetMode::Train => cfg.task.pass_margin_m,
                    ResetMode::Eval => 0.0,
                };
                (0..k as u64)
                    .map(|i| {
                        let seed = first.wrapping_add(i);
                        Course::for_world(cfg.task.world, seed, cfg.reward.n_check)
                            .map(|c| (c.with_pass_margin(margin), seed))
                            .map_err(|e| EnvError::Course(format!("mission seed {seed}: {e}")))
                    })
                    .collect::<Result<Vec<_>, _>>()?
            }
            TaskKind::Hover => vec![(Course::empty(), cfg.task.mission_seed)],
        };
        let (courses, course_seeds): (Vec<Course>, Vec<u64>) = courses.into_iter().unzip();
        let mut vr = Pcg64::new(seed, 7);
        let r = cfg.task.randomize;
        let d = &cfg.task.domain;
        let mut quads = vec![Quadcopter::new(preset.clone(), ModelKind::RigidBody)];
        if d.body_randomised() {
            // Every variant drawn from the ranges (a fixed factor, `[1.2, 1.2]`, evaluates one
            // perturbed body); a body with no margin to fly (hover command above
            // `max_hover_command`) is drawn again, up to a bound (then kept: the ranges are
            // the user's).
            let mut draw = |r: [f64; 2]| {
                if r[0] == r[1] {
                    r[0]
                } else {
                    vr.range(r[0], r[1])
                }
            };
            quads.clear();
            let mut tries = 0;
            while quads.len() < crate::config::DomainConfig::VARIANTS {
                tries += 1;
                let m = ModelScale {
                    mass: draw(d.mass),
                    inertia: draw(d.inertia),
                    thrust: draw(d.thrust),
                    torque: draw(d.torque),
                    motor_lag: draw(d.motor_lag),
                };
                let p = m.apply(&preset);
                if p.hover_command() <= d.max_hover_command || tries > 100_000 {
                    quads.push(Quadcopter::new(p, ModelKind::RigidBody));
                }
            }
        } else if r.iter().any(|&x| x > 0.0) {
            for _ in 1..VARIANTS {
                let mut p = preset.clone();
                p.mass_kg *= 1.0 + vr.range(-r[0], r[0]);
                p.thrust_coef *= 1.0 + vr.range(-r[1], r[1]);
                let k = 1.0 + vr.range(-r[2], r[2]);
                p.motor_time_constant_s *= k;
                p.motor_time_constant_down_s = p.motor_time_constant_down_s.map(|t| t * k);
                quads.push(Quadcopter::new(p, ModelKind::RigidBody));
            }
        }
        let courses_len = courses.len();
        let agents = (0..n)
            .map(|i| Agent {
                state: State::hovering(&preset, Vector3::zeros(), 0.0),
                variant: 0,
                last_action: [0.0; ACT_DIM],
                t_s: 0.0,
                steps: 0,
                ret: 0.0,
                gate: 0,
                start_gate: 0,
                gates: 0,
                attempt: Attempt::default(),
                prev_dist_m: 0.0,
                first_episode: true,
                rng: Pcg64::new(seed, 1000 + i as u64),
                ended: None,
                target: Vector3::zeros(),
                course: i % courses_len,
                events: Vec::new(),
                domain: EpisodeDomain::new(seed ^ (0x9e37_79b9 * (i as u64 + 1))),
            })
            .collect();
        let dt_phys_s = 1.0 / cfg.task.control_rate_hz / cfg.task.physics_substeps as f64;
        let fixed = (quads.len() == 1).then(|| quads[0].fixed_step(dt_phys_s));
        let mut env = VecEnv {
            fixed,
            helpers: shards::Helpers::default(),
            hover_action: hover_action(&preset),
            cfg: cfg.clone(),
            quads,
            courses,
            course_seeds,
            agents,
            mode,
            obs_width: input_dim(cfg.task.obs_stack.max(1)),
            obs: vec![0.0; n * input_dim(cfg.task.obs_stack.max(1))],
            cobs: vec![0.0; n * CRITIC_DIM],
            final_cobs: vec![0.0; n * CRITIC_DIM],
            reward: vec![0.0; n],
            done: vec![false; n],
            truncated: vec![false; n],
        };
        env.reset_all();
        Ok(env)
    }

    /// Number of agents.
    pub fn len(&self) -> usize {
        self.agents.len()
    }

    /// Whether there are no agents.
    pub fn is_empty(&self) -> bool {
        self.agents.is_empty()
    }

    /// Width of one critic observation row of [`VecEnv::cobs`].
    pub fn critic_dim(&self) -> usize {
        CRITIC_DIM
    }

    /// The configuration the environment was made from.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// Agent `i`'s observation (one frame, the contract's `OBS_DIM`) of the state its last step
    /// reached, before the reset: meaningful only where [`VecEnv::done`] is set (Gymnasium's
    /// `final_obs`; with a stack, the caller pushes it onto the row the step started from). It
    /// is the start of [`VecEnv::final_cobs`], which begins with the actor's observation.
    pub fn final_frame(&self, i: usize) -> &[f32] {
        &self.final_cobs[i * CRITIC_DIM..i * CRITIC_DIM + OBS_DIM]
    }

    /// The courses flown (one empty course for hover).
    pub fn courses(&self) -> &[Course] {
        &self.courses
    }

    /// Width of an actor input row ([`Self::obs`]): `task.obs_stack * OBS_DIM`.
    pub fn obs_dim(&self) -> usize {
        self.obs_width
    }

    /// The action that holds hover for the nominal vehicle.
    pub fn hover_action(&self) -> f32 {
        self.hover_action
    }

    /// Control period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.cfg.task.control_rate_hz
    }

    /// Restarts every agent (as at the first episode) and writes the observations.
    pub fn reset_all(&mut self) {
        let dt_ctrl_s = 1.0 / self.cfg.task.control_rate_hz;
        let ctx = Ctx {
            cfg: &self.cfg,
            task: task::of_kind(self.cfg.task.kind),
            quads: &self.quads,
            courses: &self.courses,
            dt_ctrl_s,
            dt_phys_s: dt_ctrl_s / self.cfg.task.physics_substeps as f64,
            mode: self.mode,
            hover_action: self.hover_action,
            fixed: self.fixed,
        };
        let w = self.obs_width;
        for (i, a) in self.agents.iter_mut().enumerate() {
            a.first_episode = true;
            reset(&ctx, a, false);
            let rows = Rows {
                obs: &mut self.obs[i * w..(i + 1) * w],
                cobs: &mut self.cobs[i * CRITIC_DIM..(i + 1) * CRITIC_DIM],
                final_cobs: &mut [],
            };
            let o = observe(&ctx, a, rows.cobs);
            push_frame(rows.obs, &o, true);
        }
    }

    /// Applies one action per agent (`[n, ACT_DIM]`, checked and mapped by the contract) and
    /// advances every agent by one control period; ended episodes restart at once.
    pub fn step(&mut self, actions: &[f32]) {
        // Built from disjoint field borrows (not `self.ctx()`) so the buffers below can be
        // borrowed mutably at the same time.
        let dt_ctrl_s = 1.0 / self.cfg.task.control_rate_hz;
        let ctx = Ctx {
            cfg: &self.cfg,
            task: task::of_kind(self.cfg.task.kind),
            quads: &self.quads,
            courses: &self.courses,
            dt_ctrl_s,
            dt_phys_s: dt_ctrl_s / self.cfg.task.physics_substeps as f64,
            mode: self.mode,
            hover_action: self.hover_action,
            fixed: self.fixed,
        };
        let n = self.agents.len();
        assert!(actions.len() >= n * ACT_DIM);
        let shards = shards::Shards::new(
            &mut self.agents,
            &actions[..n * ACT_DIM],
            self.obs_width,
            &mut self.obs,
            &mut self.cobs,
            &mut self.final_cobs,
            &mut self.reward,
            &mut self.done,
            &mut self.truncated,
        );
        shards.run(&self.helpers, |c| step_chunk(&ctx, c));
    }

    /// Moves the records of episodes that ended since the last call into `out`.
    pub fn drain_ended(&mut self, out: &mut Vec<EpisodeEnd>) {
        for a in &mut self.agents {
            if let Some(e) = a.ended.take() {
                out.push(e);
            }
        }
    }

    /// Like [`VecEnv::drain_ended`], with the agent index.
    pub fn drain_ended_indexed(&mut self, out: &mut Vec<(usize, EpisodeEnd)>) {
        for (i, a) in self.agents.iter_mut().enumerate() {
            if let Some(e) = a.ended.take() {
                out.push((i, e));
            }
        }
    }

    /// The record of agent `i`'s episode as it stands, for an episode cut short by the caller
    /// (an evaluation's time limit): not a success, not a crash, a timeout.
    pub fn unfinished(&self, i: usize) -> EpisodeEnd {
        let a = &self.agents[i];
        EpisodeEnd {
            ret: a.ret,
            steps: a.steps,
            time_s: a.t_s,
            gates: a.gates,
            success: false,
            crash: false,
            timeout: true,
            missed: false,
            start_gate: a.start_gate as u32,
            final_error_m: (a.target - a.state.pos_ned_m).norm(),
            final_speed_m_s: a.state.vel_ned_m_s.norm(),
        }
    }

    /// The seed of the mission agent `i` flies now (hover: the config's `mission_seed`).
    pub fn mission_seed(&self, i: usize) -> u64 {
        self.course_seeds[self.agents[i].course]
    }

    /// Evaluation: the gate events of agent `i` since the last call, in order (none in
    /// training). Taken right after an episode ends, they are that episode's.
    pub fn take_events(&mut self, i: usize) -> Vec<GateEvent> {
        std::mem::take(&mut self.agents[i].events)
    }

    /// Vehicle states (for tests and figures).
    pub fn states(&self) -> impl Iterator<Item = &State> {
        self.agents.iter().map(|a| &a.state)
    }
}

/// Restarts one agent. `failed`: the episode that just ended was a crash or a timeout.
fn reset(ctx: &Ctx, a: &mut Agent, failed: bool) {
    a.variant = if ctx.quads.len() > 1 {
        a.rng.below(ctx.quads.len())
    } else {
        0
    };
    a.t_s = 0.0;
    a.steps = 0;
    a.ret = 0.0;
    a.gates = 0;
    a.attempt = Attempt::default();
    let h = ctx.hover_action;
    a.last_action = [h; ACT_DIM];
    draw_domain(ctx, a);
    ctx.task.reset(ctx, a, failed);
}

/// Draws the episode's battery, latency, wind and observation biases (`[task.domain]`). Draws
/// nothing from the agent's stream for what is not randomised, so a config without a domain
/// trains exactly as before.
fn draw_domain(ctx: &Ctx, a: &mut Agent) {
    let d = &ctx.cfg.task.domain;
    let rng = &mut a.rng;
    let draw = |r: [f64; 2], rng: &mut Pcg64| {
        if r[0] == r[1] {
            r[0]
        } else {
            rng.range(r[0], r[1])
        }
    };
    let e = &mut a.domain;
    e.voltage = draw(d.voltage, rng);
    let substep_ms = 1000.0 * ctx.dt_phys_s;
    let max_substeps = 2 * ctx.cfg.task.physics_substeps;
    e.latency_substeps =
        ((draw(d.latency_ms, rng) / substep_ms).round() as usize).min(max_substeps);
    // Drawn only when set, so that a config without it trains exactly as before.
    e.views_len = 0;
    if d.state_latency_ms != [0.0, 0.0] {
        let period_ms = 1000.0 * ctx.dt_ctrl_s;
        e.state_delay = ((draw(d.state_latency_ms, rng) / period_ms).round() as usize)
            .min(DomainConfig::MAX_STATE_DELAY);
    }
    // The pipeline starts full of the hover command (the start is a hovering vehicle).
    let hover_cmd = f64::from((ctx.hover_action + 1.0) / 2.0);
    e.cmd_hist = [[hover_cmd; 4]; 3];
    if d.wind_m_s != [0.0, 0.0] || d.turbulence != [0.0, 0.0] {
        let speed = draw(d.wind_m_s, rng);
        let from_deg = rng.range(0.0, 360.0);
        let t = rng.range(0.0, 1.0);
        let turbulence = if t < d.turbulence[0] {
            Turbulence::Light
        } else if t < d.turbulence[0] + d.turbulence[1] {
            Turbulence::Moderate
        } else {
            Turbulence::None
        };
        e.wind
            .set_config(WindConfig::from_direction(speed, from_deg, turbulence));
    }
    for (slot, sd) in e.bias.iter_mut().zip(d.obs_bias) {
        if sd > 0.0 {
            *slot = [sd * rng.normal(), sd * rng.normal(), sd * rng.normal()];
        } else {
            *slot = [0.0; 3];
        }
    }
}

fn noisy(v: Vector3<f64>, sd: f64, r: &mut Pcg64) -> [f64; 3] {
    if sd > 0.0 {
        [
            v.x + sd * r.normal(),
            v.y + sd * r.normal(),
            v.z + sd * r.normal(),
        ]
    } else {
        [v.x, v.y, v.z]
    }
}

/// The domain's estimator errors on every slot of the vehicle's state: the episode's bias
/// plus white noise (position, velocity, attitude as a small rotation, body rate).
fn estimator_errors(ctx: &Ctx, a: &mut Agent, v: &mut VehicleView) {
    let d = &ctx.cfg.task.domain;
    if d.obs_noise == [0.0; 4] && d.obs_bias == [0.0; 4] {
        return;
    }
    let b = a.domain.bias;
    let r = &mut a.rng;
    let err = |slot: usize, r: &mut Pcg64| -> [f64; 3] {
        let sd = d.obs_noise[slot];
        let mut e = b[slot];
        if sd > 0.0 {
            for x in &mut e {
                *x += sd * r.normal();
            }
        }
        e
    };
    let add = |x: &mut [f64; 3], e: [f64; 3]| {
        for (x, e) in x.iter_mut().zip(e) {
            *x += e;
        }
    };
    add(&mut v.pos_ned_m, err(0, r));
    add(&mut v.vel_ned_m_s, err(1, r));
    let e = err(2, r);
    let [w, x, y, z] = v.q_wxyz;
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
        * UnitQuaternion::from_scaled_axis(Vector3::new(e[0], e[1], e[2]));
    v.q_wxyz = [q.w, q.i, q.j, q.k];
    add(&mut v.omega_frd_rad_s, err(3, r));
}

/// `v` as the autopilot reads it off the policy link: sitl's encoder (policy-wire) around sitl's
/// default home, then the autopilot's decoder. The specific force is not observed.
fn through_the_link(v: &VehicleView) -> VehicleView {
    let home = mission::PX4_SITL_HOME;
    let sent = policy_wire::state::encode(
        &home,
        &policy_wire::VehicleState {
            time_us: 0,
            q_wxyz: v.q_wxyz,
            omega_frd_rad_s: v.omega_frd_rad_s,
            pos_ned_m: v.pos_ned_m,
            vel_ned_m_s: v.vel_ned_m_s,
            specific_force_frd_m_s2: [0.0; 3],
        },
    );
    autopilot::link::vehicle_view(&home, &sent)
}

/// The actor's (contract) observation of agent `a`; writes the critic's into `cobs`.
fn observe(ctx: &Ctx, a: &mut Agent, cobs: &mut [f32]) -> [f32; OBS_DIM] {
    let s = &a.state;
    let [sp, sv, sw] = ctx.cfg.task.obs_noise;
    let q = s.att.quaternion();
    let mut vehicle = VehicleView {
        pos_ned_m: noisy(s.pos_ned_m, sp, &mut a.rng),
        vel_ned_m_s: noisy(s.vel_ned_m_s, sv, &mut a.rng),
        q_wxyz: [q.w, q.i, q.j, q.k],
        omega_frd_rad_s: noisy(s.omega_frd_rad_s, sw, &mut a.rng),
    };
    estimator_errors(ctx, a, &mut vehicle);
    if ctx.cfg.task.obs_wire_quantised {
        vehicle = through_the_link(&vehicle);
    }
    let vehicle = a.domain.delayed(vehicle);
    let (current, next) = ctx.task.targets(ctx, a);
    let input = ObservationInput {
        vehicle,
        current,
        next,
        last_action: a.last_action,
    };
    let mut o = [0.0f32; OBS_DIM];
    write_observation(&input, &mut o);
    write_critic(ctx, a, &o, cobs);
    o
}

fn write_critic(ctx: &Ctx, a: &Agent, o: &[f32; OBS_DIM], cobs: &mut [f32]) {
    cobs[..OBS_DIM].copy_from_slice(o);
    let e = a.target - a.state.pos_ned_m;
    let wmax = ctx.quads[a.variant].preset().rotor_speed_max_rad_s;
    let mut i = OBS_DIM;
    for c in [e.x, e.y, e.z] {
        cobs[i] = if c.is_finite() {
            c.clamp(-20.0, 20.0) as f32
        } else {
            0.0
        };
        i += 1;
    }
    for w in a.state.rotor_speed_rad_s {
        cobs[i] = if w.is_finite() {
            (w / wmax).clamp(0.0, 2.0) as f32
        } else {
            0.0
        };
        i += 1;
    }
    let (left, course_left) = ctx.task.left(ctx, a);
    cobs[i] = left.clamp(0.0, 1.0) as f32;
    cobs[i + 1] = course_left as f32;
}

/// What a control step keeps of its start for after the physics.
struct Before {
    checked: autopilot::contract::CheckedAction,
    /// The motor command of this period (after the battery).
    cmd: [f64; 4],
    p0: Vector3<f64>,
    was_on_ground: bool,
}

/// The agents of a chunk as the batched physics sees them: their states, in place.
struct AgentStates<'a>(&'a mut [Agent]);

impl StateSlots for AgentStates<'_> {
    #[inline(always)]
    fn slots(&self) -> usize {
        self.0.len()
    }
    #[inline(always)]
    fn slot(&mut self, i: usize) -> &mut State {
        &mut self.0[i].state
    }
}

/// One control step of a chunk of agents: each agent's start, the physics sub-steps of all of
/// them (side by side when they share one body), then each agent's rules, reward, reset and
/// observation. Each agent gets the bits a step of it alone gives (the batch is bit-identical
/// to the single step, and agents share nothing).
fn step_chunk(ctx: &Ctx, c: shards::Chunk) {
    let len = c.agents.len();
    debug_assert!(len <= CHUNK);
    let mut before: [Option<Before>; CHUNK] = [const { None }; CHUNK];
    for (k, a) in c.agents.iter_mut().enumerate() {
        let raw: [f32; ACT_DIM] = std::array::from_fn(|j| c.actions[k * ACT_DIM + j]);
        before[k] = Some(begin_step(ctx, a, &raw));
    }
    let n_sub = ctx.cfg.task.physics_substeps;
    let cmd_of = |a: &Agent, b: &Before, j: usize| -> [f64; 4] {
        let e = &a.domain;
        if e.latency_substeps == 0 {
            b.cmd
        } else {
            // Sub-step j of this period still runs the command of ceil((L - j) / n) periods ago.
            let l = e.latency_substeps;
            let back = if l > j { (l - j).div_ceil(n_sub) } else { 0 };
            e.cmd_hist[back.min(2)]
        }
    };
    match &ctx.fixed {
        Some(fixed) => {
            let quad = &ctx.quads[0];
            let mut cmds = [[0.0f64; 4]; CHUNK];
            for j in 0..n_sub {
                for (k, a) in c.agents.iter().enumerate() {
                    if let Some(b) = &before[k] {
                        cmds[k] = cmd_of(a, b, j);
                    }
                }
                quad.step_slots(&mut AgentStates(c.agents), &cmds[..len], fixed);
            }
        }
        None => {
            for (k, a) in c.agents.iter_mut().enumerate() {
                let quad = &ctx.quads[a.variant];
                if let Some(b) = &before[k] {
                    for j in 0..n_sub {
                        let cmd = cmd_of(a, b, j);
                        quad.step(&mut a.state, &cmd, ctx.dt_phys_s);
                    }
                }
            }
        }
    }
    let w = c.obs_width;
    for (k, a) in c.agents.iter_mut().enumerate() {
        let Some(b) = before[k].take() else { continue };
        let mut rows = Rows {
            obs: &mut c.obs[k * w..(k + 1) * w],
            cobs: &mut c.cobs[k * CRITIC_DIM..(k + 1) * CRITIC_DIM],
            final_cobs: &mut c.final_cobs[k * CRITIC_DIM..(k + 1) * CRITIC_DIM],
        };
        let (r, d, t) = end_step(ctx, a, b, &mut rows);
        c.reward[k] = r;
        c.done[k] = d;
        c.truncated[k] = t;
    }
}

/// A control step's start: the contract's action check and mapping, the battery, the air, and
/// the latency's command pipeline.
fn begin_step(ctx: &Ctx, a: &mut Agent, raw: &[f32; ACT_DIM]) -> Before {
    let checked = action_to_motor_command(raw, &a.last_action);
    let cmd = checked.motor_command.map(f64::from);
    let quad = &ctx.quads[a.variant];
    let p0 = a.state.pos_ned_m;
    let was_on_ground = a.state.on_ground;
    let e = &mut a.domain;
    let cmd = if e.voltage == 1.0 {
        cmd
    } else {
        cmd.map(|u| command_at_voltage(u, e.voltage, quad.preset()))
    };
    e.wind.update(&mut a.state, ctx.dt_ctrl_s);
    if e.latency_substeps != 0 {
        e.cmd_hist = [cmd, e.cmd_hist[0], e.cmd_hist[1]];
    }
    Before {
        checked,
        cmd,
        p0,
        was_on_ground,
    }
}

/// A control step's end, after the physics: returns (reward, done, truncated).
fn end_step(ctx: &Ctx, a: &mut Agent, b: Before, rows: &mut Rows) -> (f32, bool, bool) {
    let Before {
        checked,
        p0,
        was_on_ground,
        ..
    } = b;
    let quad = &ctx.quads[a.variant];
    let p1 = a.state.pos_ned_m;
    a.t_s += ctx.dt_ctrl_s;
    a.steps += 1;
    let da: f64 = checked
        .action
        .iter()
        .zip(&a.last_action)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum();
    a.last_action = checked.action;
    let moved = Moved {
        p0,
        p1,
        finite: a.state.is_finite(),
        rate: a.state.omega_frd_rad_s.norm(),
        da,
        contact: ctx.courses[a.course].contact(
            &a.state,
            was_on_ground,
            quad.preset().collision_radius_m,
        ),
    };
    let v = ctx.task.step(ctx, a, &moved);
    a.ret += v.r;
    // The critic's view of the state the step reached (before any reset), for bootstrapping.
    if v.done {
        observe(ctx, a, rows.final_cobs);
        a.ended = Some(EpisodeEnd {
            ret: a.ret,
            steps: a.steps,
            time_s: a.t_s,
            gates: a.gates,
            success: v.success,
            crash: v.crash,
            timeout: v.timeout,
            missed: v.missed,
            start_gate: a.start_gate as u32,
            final_error_m: (a.target - a.state.pos_ned_m).norm(),
            final_speed_m_s: a.state.vel_ned_m_s.norm(),
        });
        reset(ctx, a, v.crash || v.timeout);
    }
    // A new episode starts its stack afresh: every frame is its first observation.
    let o = observe(ctx, a, rows.cobs);
    push_frame(rows.obs, &o, v.done);
    (v.r as f32, v.done, v.truncated)
}

mod shards;

#[cfg(test)]
mod digest;

#[cfg(test)]
mod tests;

#[cfg(test)]
mod domain_tests;
