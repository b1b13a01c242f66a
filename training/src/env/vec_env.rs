//! The vectorised environment: many agents, each a `sitl` quadcopter (the same `Quadcopter::step`
//! the simulator runs), flying the paper's task (ordered checkpoints of a `mission` course,
//! tau_max per checkpoint, crash and timeout end the attempt with the maximum penalty, restart
//! from a random checkpoint: seed paper sec. 3.2 and 4.2) or the hover task. Observation and
//! action are `autopilot::contract`'s, the one definition the deployed runtime uses.
//!
//! One step of all agents is one parallel pass (rayon over chunks of agents): action mapping,
//! physics sub-steps, gate crossing, collision, reward, reset and the next observation, with no
//! allocation. Every agent has its own random stream, so results do not depend on how rayon
//! splits the work.

use crate::config::{RewardKind, TaskKind, TrainConfig};
use crate::env::course::Course;
use crate::env::reward::{self, Attempt, Outcome};
use crate::rng::Rng;
use autopilot::contract::{
    ACT_DIM, GateView, OBS_DIM, ObservationInput, VehicleView, action_to_motor_command,
    write_observation,
};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use sitl::physics::{ModelKind, Preset, Quadcopter, State};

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
/// Agents per rayon task.
const CHUNK: usize = 16;
/// Hover: altitude of the target point, m (the L2F hover target is the origin of a world
/// without ground; ours has a ground plane, so the target is lifted clear of it).
pub const HOVER_ALTITUDE_M: f64 = 2.0;
/// Hover success: within this distance of the target at the end of the episode, m.
pub const HOVER_SUCCESS_POS_M: f64 = 0.1;
/// Hover success: slower than this at the end of the episode, m/s.
pub const HOVER_SUCCESS_SPEED_M_S: f64 = 0.2;
/// Gates: an agent farther than this from its current gate has left the course (a crash).
pub const COURSE_BOUND_M: f64 = 60.0;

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

/// What an evaluation episode met at its gates (`train eval --events`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateEventKind {
    /// Through the frame, the right way.
    Pass,
    /// Across the gate's plane outside the frame (either way).
    OutsideFrame,
    /// Through the frame against its passing direction.
    WrongWay,
    /// The attempt at the gate ended in a crash.
    Crash,
    /// The attempt at the gate ran out of tau_max.
    Timeout,
}

impl GateEventKind {
    /// The CSV name.
    pub fn name(self) -> &'static str {
        match self {
            GateEventKind::Pass => "pass",
            GateEventKind::OutsideFrame => "outside_frame",
            GateEventKind::WrongWay => "wrong_way",
            GateEventKind::Crash => "crash",
            GateEventKind::Timeout => "timeout",
        }
    }
}

/// One event of an evaluation episode at its current gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateEvent {
    /// What happened.
    pub kind: GateEventKind,
    /// The gate's index in the mission.
    pub gate: u32,
    /// Time into the episode, s.
    pub t_s: f64,
    /// Speed, m/s.
    pub speed_m_s: f64,
    /// Where the plane was crossed, from the gate's centre along its width (right) and height
    /// (down) axes, m; None for a crash or a timeout.
    pub at_m: Option<(f64, f64)>,
    /// How far inside the frame that point is, m: the distance to the nearest side when
    /// positive, and outside by the larger overshoot of the two axes when negative.
    pub clearance_m: Option<f64>,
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

#[derive(Debug, Clone)]
struct Agent {
    state: State,
    variant: usize,
    last_action: [f32; ACT_DIM],
    t_s: f64,
    steps: u32,
    ret: f64,
    gate: usize,
    start_gate: usize,
    gates: u32,
    attempt: Attempt,
    prev_dist_m: f64,
    first_episode: bool,
    rng: Rng,
    ended: Option<EpisodeEnd>,
    target: Vector3<f64>,
    course: usize,
    /// Evaluation: the current episode's gate events (see [`VecEnv::take_events`]).
    events: Vec<GateEvent>,
}

/// Read-only context of a step.
struct Ctx<'a> {
    cfg: &'a TrainConfig,
    quads: &'a [Quadcopter],
    courses: &'a [Course],
    dt_ctrl_s: f64,
    dt_phys_s: f64,
    mode: ResetMode,
    hover_action: f32,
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
    /// Current actor observations `[n, OBS_DIM]`.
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
        let mut vr = Rng::new(seed, 7);
        let r = cfg.task.randomize;
        let mut quads = vec![Quadcopter::new(preset.clone(), ModelKind::RigidBody)];
        if r.iter().any(|&x| x > 0.0) {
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
                rng: Rng::new(seed, 1000 + i as u64),
                ended: None,
                target: Vector3::zeros(),
                course: i % courses_len,
                events: Vec::new(),
            })
            .collect();
        let mut env = VecEnv {
            hover_action: hover_action(&preset),
            cfg: cfg.clone(),
            quads,
            courses,
            course_seeds,
            agents,
            mode,
            obs: vec![0.0; n * OBS_DIM],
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

    /// The courses flown (one empty course for hover).
    pub fn courses(&self) -> &[Course] {
        &self.courses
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
        let ctx = Ctx {
            cfg: &self.cfg,
            quads: &self.quads,
            courses: &self.courses,
            dt_ctrl_s: 1.0 / self.cfg.task.control_rate_hz,
            dt_phys_s: 1.0 / self.cfg.task.control_rate_hz / self.cfg.task.physics_substeps as f64,
            mode: self.mode,
            hover_action: self.hover_action,
        };
        for (i, a) in self.agents.iter_mut().enumerate() {
            a.first_episode = true;
            reset(&ctx, a, false);
            let rows = Rows {
                obs: &mut self.obs[i * OBS_DIM..(i + 1) * OBS_DIM],
                cobs: &mut self.cobs[i * CRITIC_DIM..(i + 1) * CRITIC_DIM],
                final_cobs: &mut [],
            };
            observe(&ctx, a, rows.obs, rows.cobs);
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
            quads: &self.quads,
            courses: &self.courses,
            dt_ctrl_s,
            dt_phys_s: dt_ctrl_s / self.cfg.task.physics_substeps as f64,
            mode: self.mode,
            hover_action: self.hover_action,
        };
        let n = self.agents.len();
        assert!(actions.len() >= n * ACT_DIM);
        self.agents
            .par_chunks_mut(CHUNK)
            .zip(actions[..n * ACT_DIM].par_chunks(CHUNK * ACT_DIM))
            .zip(self.obs.par_chunks_mut(CHUNK * OBS_DIM))
            .zip(self.cobs.par_chunks_mut(CHUNK * CRITIC_DIM))
            .zip(self.final_cobs.par_chunks_mut(CHUNK * CRITIC_DIM))
            .zip(self.reward.par_chunks_mut(CHUNK))
            .zip(self.done.par_chunks_mut(CHUNK))
            .zip(self.truncated.par_chunks_mut(CHUNK))
            .for_each(
                |(((((((ag, act), obs), cobs), fcobs), rew), done), trunc)| {
                    for k in 0..ag.len() {
                        let a: [f32; ACT_DIM] = [
                            act[k * ACT_DIM],
                            act[k * ACT_DIM + 1],
                            act[k * ACT_DIM + 2],
                            act[k * ACT_DIM + 3],
                        ];
                        let mut rows = Rows {
                            obs: &mut obs[k * OBS_DIM..(k + 1) * OBS_DIM],
                            cobs: &mut cobs[k * CRITIC_DIM..(k + 1) * CRITIC_DIM],
                            final_cobs: &mut fcobs[k * CRITIC_DIM..(k + 1) * CRITIC_DIM],
                        };
                        let (r, d, t) = step_agent(&ctx, &mut ag[k], &a, &mut rows);
                        rew[k] = r;
                        done[k] = d;
                        trunc[k] = t;
                    }
                },
            );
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

fn wrap_pi(x: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let y = (x + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if y.is_finite() { y } else { 0.0 }
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

/// Heading deviation Delta_psi of eq. 15: vehicle yaw minus the bearing of the gate centre.
fn heading_deviation(state: &State, target: &Vector3<f64>) -> f64 {
    let d = target - state.pos_ned_m;
    if d.x.abs() + d.y.abs() < 1e-9 {
        return 0.0;
    }
    wrap_pi(yaw_of(&state.att) - d.y.atan2(d.x))
}

/// A vector with components uniform in `[-h, h]` (drawn x, y, z in that order).
fn uniform3(r: &mut Rng, h: f64) -> Vector3<f64> {
    let x = r.range(-h, h);
    let y = r.range(-h, h);
    let z = r.range(-h, h);
    Vector3::new(x, y, z)
}

/// A tilt about a random horizontal axis by an angle uniform in `[0, tilt]`.
fn random_tilt(r: &mut Rng, tilt: f64) -> UnitQuaternion<f64> {
    let axis_angle = r.range(0.0, std::f64::consts::TAU);
    let angle = r.range(0.0, tilt);
    let axis = nalgebra::Unit::new_normalize(Vector3::new(axis_angle.cos(), axis_angle.sin(), 0.0));
    UnitQuaternion::from_axis_angle(&axis, angle)
}

/// Restarts one agent. `failed`: the episode that just ended was a crash or a timeout.
fn reset(ctx: &Ctx, a: &mut Agent, failed: bool) {
    a.variant = if ctx.quads.len() > 1 {
        a.rng.below(ctx.quads.len())
    } else {
        0
    };
    let preset = ctx.quads[a.variant].preset();
    a.t_s = 0.0;
    a.steps = 0;
    a.ret = 0.0;
    a.gates = 0;
    a.attempt = Attempt::default();
    let h = ctx.hover_action;
    a.last_action = [h; ACT_DIM];
    match ctx.cfg.task.kind {
        TaskKind::Hover => {
            let [p, v, tilt, w] = ctx.cfg.task.hover_init;
            a.target = Vector3::new(0.0, 0.0, -HOVER_ALTITUDE_M);
            let r = &mut a.rng;
            let pos = a.target + uniform3(r, p);
            let yaw = r.range(-std::f64::consts::PI, std::f64::consts::PI);
            let mut s = State::hovering(preset, pos, yaw);
            s.vel_ned_m_s = uniform3(r, v);
            s.att = random_tilt(r, tilt) * s.att;
            s.omega_frd_rad_s = uniform3(r, w);
            a.state = s;
            a.gate = 0;
            a.start_gate = 0;
        }
        TaskKind::Gates => {
            if ctx.mode == ResetMode::Train && ctx.cfg.task.resample_missions {
                a.course = a.rng.below(ctx.courses.len());
            }
            let n = ctx.courses[a.course].len();
            let mut random_checkpoint = false;
            let start = match ctx.mode {
                ResetMode::Eval => 0,
                ResetMode::Train => {
                    if a.first_episode {
                        0
                    } else if failed || a.rng.uniform() < ctx.cfg.task.random_start_after_success {
                        random_checkpoint = true;
                        a.rng.below(n)
                    } else {
                        0
                    }
                }
            };
            a.first_episode = false;
            let (mut pos, mut yaw) = ctx.courses[a.course].start_pose(start);
            let spread = ctx.cfg.task.start_spread_m;
            if ctx.mode == ResetMode::Train && start == 0 && spread > 0.0 {
                // Uniform over the disc (radius sqrt(u) R); a draw inside a building or its
                // clearance is drawn again, up to 8 times, else the start stays unmoved.
                let course = &ctx.courses[a.course];
                for _ in 0..8 {
                    let r = &mut a.rng;
                    let rad = spread * r.uniform().sqrt();
                    let ang = r.range(-std::f64::consts::PI, std::f64::consts::PI);
                    let p = pos + Vector3::new(rad * ang.cos(), rad * ang.sin(), 0.0);
                    let yaw_draw = r.range(-std::f64::consts::PI, std::f64::consts::PI);
                    if !course.collides(&p, 2.0 * preset.collision_radius_m + 1.0) {
                        pos = p;
                        yaw = yaw_draw;
                        break;
                    }
                }
            }
            let mut s = State::hovering(preset, pos, yaw);
            if ctx.mode == ResetMode::Train {
                // Not at rest: a flight controller hands over a vehicle still settling from
                // its climb, and a policy must recover from what it is given.
                let [p, v, tilt, w] = ctx.cfg.task.gate_start_noise;
                let r = &mut a.rng;
                s.pos_ned_m += uniform3(r, p);
                s.vel_ned_m_s = uniform3(r, v);
                let tilt_q = random_tilt(r, tilt);
                let yaw_off = r.range(-2.0 * tilt, 2.0 * tilt);
                s.att = tilt_q * UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_off) * s.att;
                s.omega_frd_rad_s = uniform3(r, w);
            }
            let missed = ctx.cfg.task.missed_start_fraction;
            if ctx.mode == ResetMode::Train
                && missed > 0.0
                && random_checkpoint
                && a.rng.uniform() < missed
            {
                // Just past gate `start`'s plane, as after a miss, still flying away.
                let g = ctx.courses[a.course].gates()[start];
                let r = &mut a.rng;
                let (n_, right, down) = (g.normal(), g.right(), g.down());
                let pos = g.center_ned_m
                    + r.range(1.0, 6.0) * n_
                    + r.range(-4.0, 4.0) * right
                    + r.range(-2.0, 2.0) * down;
                if !ctx.courses[a.course].collides(&pos, 1.0) && -pos.z > 1.0 {
                    s.pos_ned_m = pos;
                    s.vel_ned_m_s = r.range(0.0, 4.0) * n_;
                    s.att = UnitQuaternion::from_euler_angles(0.0, 0.0, g.yaw_rad);
                }
            }
            a.state = s;
            a.gate = start;
            a.start_gate = start;
            a.target = ctx.courses[a.course].centre(start);
        }
    }
    a.prev_dist_m = match ctx.cfg.task.kind {
        TaskKind::Gates => to_go(
            &ctx.courses[a.course],
            a.gate,
            &a.state.pos_ned_m,
            ctx.cfg.reward.approach_m,
        ),
        TaskKind::Hover => (a.target - a.state.pos_ned_m).norm(),
    };
}

/// The shaped reward's distance to go from `p` to gate `gate`: straight to its centre from in
/// front of its plane; from behind, via the point `approach_m` in front of the centre (the
/// way around), when `approach_m` > 0.
fn to_go(course: &Course, gate: usize, p: &Vector3<f64>, approach_m: f64) -> f64 {
    let g = &course.gates()[gate];
    if approach_m > 0.0 {
        let n = g.normal();
        if (p - g.center_ned_m).dot(&n) > 0.0 {
            let a = g.center_ned_m - approach_m * n;
            return (p - a).norm() + approach_m;
        }
    }
    (g.center_ned_m - p).norm()
}

fn noisy(v: Vector3<f64>, sd: f64, r: &mut Rng) -> [f64; 3] {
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

/// Writes the actor's (contract) and the critic's observation of agent `a`.
fn observe(ctx: &Ctx, a: &mut Agent, obs: &mut [f32], cobs: &mut [f32]) {
    let s = &a.state;
    let [sp, sv, sw] = ctx.cfg.task.obs_noise;
    let q = s.att.quaternion();
    let vehicle = VehicleView {
        pos_ned_m: noisy(s.pos_ned_m, sp, &mut a.rng),
        vel_ned_m_s: noisy(s.vel_ned_m_s, sv, &mut a.rng),
        q_wxyz: [q.w, q.i, q.j, q.k],
        omega_frd_rad_s: noisy(s.omega_frd_rad_s, sw, &mut a.rng),
    };
    let (current, next) = match ctx.cfg.task.kind {
        TaskKind::Hover => {
            let t = GateView::point([a.target.x, a.target.y, a.target.z], 0.0);
            (t, t)
        }
        TaskKind::Gates => {
            let n = ctx.courses[a.course].len();
            let g = a.gate.min(n - 1);
            (
                ctx.courses[a.course].view(g),
                ctx.courses[a.course].view((g + 1).min(n - 1)),
            )
        }
    };
    let input = ObservationInput {
        vehicle,
        current,
        next,
        last_action: a.last_action,
    };
    let mut o = [0.0f32; OBS_DIM];
    write_observation(&input, &mut o);
    obs.copy_from_slice(&o);
    write_critic(ctx, a, &o, cobs);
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
    let (left, course_left) = match ctx.cfg.task.kind {
        TaskKind::Hover => (1.0 - a.t_s / ctx.cfg.task.episode_s, 0.0),
        TaskKind::Gates => {
            let n = ctx.courses[a.course].len().max(1);
            (
                1.0 - a.attempt.elapsed_s / ctx.cfg.reward.tau_max_s,
                (n - a.gate.min(n)) as f64 / n as f64,
            )
        }
    };
    cobs[i] = left.clamp(0.0, 1.0) as f32;
    cobs[i + 1] = course_left as f32;
}

/// One control step of one agent: returns (reward, done, truncated).
fn step_agent(
    ctx: &Ctx,
    a: &mut Agent,
    raw: &[f32; ACT_DIM],
    rows: &mut Rows,
) -> (f32, bool, bool) {
    let checked = action_to_motor_command(raw, &a.last_action);
    let cmd = checked.motor_command.map(f64::from);
    let quad = &ctx.quads[a.variant];
    let p0 = a.state.pos_ned_m;
    for _ in 0..ctx.cfg.task.physics_substeps {
        quad.step(&mut a.state, &cmd, ctx.dt_phys_s);
    }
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
    let s = &a.state;
    let finite = s.is_finite();
    let rate = s.omega_frd_rad_s.norm();
    let rcfg = &ctx.cfg.reward;

    let mut r = 0.0;
    let mut done = false;
    let mut truncated = false;
    let mut success = false;
    let crash;
    let mut timeout = false;
    let mut a_missed = false;
    match ctx.cfg.task.kind {
        TaskKind::Hover => {
            let err = (p1 - a.target).norm();
            crash = !finite || s.on_ground || err > ctx.cfg.task.hover_bound_m;
            if crash {
                r = reward::HOVER_CRASH;
                done = true;
            } else {
                let r_zz = s.att.transform_vector(&Vector3::z()).z;
                r = reward::hover_step(err, s.vel_ned_m_s.norm(), r_zz, rate, da);
                if a.t_s >= ctx.cfg.task.episode_s - 1e-9 {
                    done = true;
                    truncated = true;
                    success =
                        err < HOVER_SUCCESS_POS_M && s.vel_ned_m_s.norm() < HOVER_SUCCESS_SPEED_M_S;
                }
            }
        }
        TaskKind::Gates => {
            let n = ctx.courses[a.course].len();
            let dpsi = heading_deviation(s, &a.target);
            a.attempt.advance(ctx.dt_ctrl_s, rcfg.alpha_ppsi, dpsi);
            let shaped = rcfg.kind == RewardKind::Shaped;
            let dist = (a.target - p1).norm();
            let course = &ctx.courses[a.course];
            let go = to_go(course, a.gate, &p1, rcfg.approach_m);
            if shaped {
                let mut gained = a.prev_dist_m - go;
                if rcfg.progress_cap_m_s > 0.0 {
                    gained = gained.min(rcfg.progress_cap_m_s * ctx.dt_ctrl_s);
                }
                r += reward::shaped_step(rcfg, gained, rate * rate, da);
                if rcfg.overspeed_penalty > 0.0 && rcfg.progress_cap_m_s > 0.0 {
                    let over = (s.vel_ned_m_s.norm() - rcfg.progress_cap_m_s).max(0.0);
                    r -= rcfg.overspeed_penalty * over * over;
                }
            }
            a.prev_dist_m = go;
            let crossing = if finite {
                ctx.courses[a.course].crossing(a.gate, &p0, &p1)
            } else {
                None
            };
            let crossed = crossing == Some(mission::Crossing::Passed);
            if let (Some(c), ResetMode::Eval) = (crossing, ctx.mode) {
                // Where the step met the plane (the true frame's axes).
                let g = &course.gates()[a.gate];
                let (d0, d1) = (g.signed_distance(&p0), g.signed_distance(&p1));
                let at = p0 + (p1 - p0) * (d0 / (d0 - d1));
                let rel = at - g.center_ned_m;
                let (u, v) = (rel.dot(&g.right()), rel.dot(&g.down()));
                a.events.push(GateEvent {
                    kind: match c {
                        mission::Crossing::Passed => GateEventKind::Pass,
                        mission::Crossing::WrongWay => GateEventKind::WrongWay,
                        mission::Crossing::OutsideFrame => GateEventKind::OutsideFrame,
                    },
                    gate: a.gate as u32,
                    t_s: a.t_s,
                    speed_m_s: s.vel_ned_m_s.norm(),
                    at_m: Some((u, v)),
                    clearance_m: Some((g.width_m / 2.0 - u.abs()).min(g.height_m / 2.0 - v.abs())),
                });
            }
            let missed = rcfg.miss_radius_m > 0.0
                && matches!(
                    crossing,
                    Some(mission::Crossing::OutsideFrame | mission::Crossing::WrongWay)
                )
                && dist <= rcfg.miss_radius_m;
            crash = !finite
                || s.on_ground
                || dist > COURSE_BOUND_M + ctx.cfg.task.start_spread_m
                || ctx.courses[a.course].collides(&p1, quad.preset().collision_radius_m);
            if missed && !rcfg.miss_ends_attempt && !crash {
                // A miss that does not end the attempt costs once; tau_max still applies,
                // from the miss on with `miss_restarts_clock`.
                r -= rcfg.fail_penalty;
                if rcfg.miss_restarts_clock {
                    a.attempt = Attempt::default();
                }
            }
            if crossed {
                let pass = reward::attempt_reward(
                    rcfg,
                    Outcome::Reached,
                    a.attempt.elapsed_s,
                    a.attempt.mean_dir_penalty(rcfg.alpha_ppsi, dpsi),
                );
                r += if shaped {
                    rcfg.gate_reward * pass
                } else {
                    pass
                };
                a.gates += 1;
                a.gate += 1;
                a.attempt = Attempt::default();
                if a.gate >= n {
                    done = true;
                    success = true;
                } else {
                    a.target = ctx.courses[a.course].centre(a.gate);
                    a.prev_dist_m = to_go(&ctx.courses[a.course], a.gate, &p1, rcfg.approach_m);
                }
            } else if crash {
                done = true;
            } else if missed && rcfg.miss_ends_attempt {
                a_missed = true;
                done = true;
            } else if a.attempt.elapsed_s > rcfg.tau_max_s {
                timeout = true;
                done = true;
            }
            if done && !success && ctx.mode == ResetMode::Eval && (crash || timeout) {
                a.events.push(GateEvent {
                    kind: if crash {
                        GateEventKind::Crash
                    } else {
                        GateEventKind::Timeout
                    },
                    gate: a.gate as u32,
                    t_s: a.t_s,
                    speed_m_s: s.vel_ned_m_s.norm(),
                    at_m: None,
                    clearance_m: None,
                });
            }
            if done && !success {
                let outcome = if crash {
                    Outcome::Crash
                } else {
                    Outcome::Timeout
                };
                let fail = reward::attempt_reward(rcfg, outcome, a.attempt.elapsed_s, 0.0);
                r += if shaped {
                    let penalty = if crash {
                        rcfg.crash_penalty()
                    } else {
                        rcfg.fail_penalty
                    };
                    penalty * fail
                } else {
                    fail
                };
            }
        }
    }
    a.ret += r;
    // The critic's view of the state the step reached (before any reset), for bootstrapping.
    if done {
        let mut o = [0.0f32; OBS_DIM];
        observe(ctx, a, &mut o, rows.final_cobs);
        a.ended = Some(EpisodeEnd {
            ret: a.ret,
            steps: a.steps,
            time_s: a.t_s,
            gates: a.gates,
            success,
            crash,
            timeout,
            missed: a_missed,
            start_gate: a.start_gate as u32,
            final_error_m: (a.target - a.state.pos_ned_m).norm(),
            final_speed_m_s: a.state.vel_ned_m_s.norm(),
        });
        reset(ctx, a, crash || timeout);
    }
    observe(ctx, a, rows.obs, rows.cobs);
    (r as f32, done, truncated)
}

#[cfg(test)]
mod digest;

#[cfg(test)]
mod tests {
    use super::*;

    fn shaped(miss_radius_m: f64) -> TrainConfig {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/shaped.toml");
        let mut c = TrainConfig::from_file(&p).expect("shipped config");
        c.reward.miss_radius_m = miss_radius_m;
        c
    }

    #[test]
    fn an_episode_cut_short_reads_as_a_timeout_with_what_it_did() {
        let cfg = shaped(10.0);
        let mut env = VecEnv::new(&cfg, 2, 3, ResetMode::Eval).unwrap();
        let act = [env.hover_action(); 2 * ACT_DIM];
        let mut ended = Vec::new();
        for _ in 0..10 {
            env.step(&act);
            env.drain_ended(&mut ended);
        }
        assert!(ended.is_empty());
        let e = env.unfinished(1);
        assert_eq!(e.steps, 10);
        assert!(e.timeout && !e.success && !e.crash);
        assert!((e.time_s - 10.0 / cfg.task.control_rate_hz).abs() < 1e-9);
        assert_eq!(e.gates, 0);
        assert!(e.final_error_m > 0.0 && e.final_error_m.is_finite());
    }

    /// Puts the single agent 0.3 m before gate 0's plane, `lateral` m to its right, flying
    /// through at 5 m/s, and steps with the hover action until the episode ends.
    fn fly_through_gate_0(cfg: &TrainConfig, lateral: f64) -> (EpisodeEnd, f32) {
        fly_through_gate_0_in(cfg, lateral, ResetMode::Eval)
    }

    fn fly_through_gate_0_in(
        cfg: &TrainConfig,
        lateral: f64,
        mode: ResetMode,
    ) -> (EpisodeEnd, f32) {
        let mut env = VecEnv::new(cfg, 1, 3, mode).unwrap();
        let g = env.courses()[0].gates()[0];
        let a = &mut env.agents[0];
        a.state.pos_ned_m = g.center_ned_m - 0.3 * g.normal() + lateral * g.right();
        a.state.vel_ned_m_s = 5.0 * g.normal();
        a.prev_dist_m = (a.target - a.state.pos_ned_m).norm();
        let act = [env.hover_action(); ACT_DIM];
        let mut ret = 0.0;
        let mut ended = Vec::new();
        for _ in 0..2000 {
            env.step(&act);
            ret += env.reward[0];
            env.drain_ended(&mut ended);
            if !ended.is_empty() {
                return (ended[0], ret);
            }
            if env.agents[0].gates > 0 {
                return (
                    EpisodeEnd {
                        gates: env.agents[0].gates,
                        ..Default::default()
                    },
                    ret,
                );
            }
        }
        panic!("no end and no gate in 2000 steps");
    }

    #[test]
    fn passing_inside_the_frame_counts_the_gate_and_pays_its_reward() {
        let cfg = shaped(10.0);
        let (end, ret) = fly_through_gate_0(&cfg, 0.0);
        assert_eq!(end.gates, 1);
        assert!(f64::from(ret) > 0.5 * cfg.reward.gate_reward, "{ret}");
    }

    #[test]
    fn crossing_outside_the_frame_is_a_miss_that_ends_the_attempt() {
        let cfg = shaped(10.0);
        let g_width = 3.0; // every generated gate is at least this wide
        let (end, ret) = fly_through_gate_0(&cfg, 1.5 * g_width);
        assert!(end.missed && !end.crash && !end.timeout, "{end:?}");
        assert_eq!(end.gates, 0);
        assert!(f64::from(ret) <= -cfg.reward.fail_penalty + 0.5, "{ret}");
        // Without the rule the same flight goes on (it ends later by tau_max or a crash).
        let (off_end, off_ret) = fly_through_gate_0(&shaped(0.0), 1.5 * g_width);
        assert!(!off_end.missed, "{off_end:?}");
        // A miss that does not end the attempt costs the failure penalty once and changes
        // nothing else: the same flight, the same end, the penalty more.
        let mut on = shaped(10.0);
        on.reward.miss_ends_attempt = false;
        let (end, ret) = fly_through_gate_0(&on, 1.5 * g_width);
        assert_eq!(
            (end.missed, end.timeout, end.crash),
            (false, off_end.timeout, off_end.crash)
        );
        let want = f64::from(off_ret) - on.reward.fail_penalty;
        assert!((f64::from(ret) - want).abs() < 1e-3, "{ret} vs {want}");
    }

    #[test]
    fn a_crash_can_cost_more_than_a_timeout() {
        // Motors off from 1 m up: the vehicle falls, and the ground ends the attempt.
        let crash_return = |crash_penalty: Option<f64>| {
            let mut cfg = shaped(10.0);
            cfg.reward.crash_penalty = crash_penalty;
            let mut env = VecEnv::new(&cfg, 1, 3, ResetMode::Eval).unwrap();
            env.agents[0].state.pos_ned_m.z = -1.0;
            let mut ended = Vec::new();
            for _ in 0..500 {
                env.step(&[-1.0; ACT_DIM]);
                env.drain_ended(&mut ended);
                if let Some(e) = ended.first() {
                    assert!(e.crash, "{e:?}");
                    return e.ret;
                }
            }
            panic!("no crash in 500 steps");
        };
        let fail = shaped(10.0).reward.fail_penalty;
        let same = crash_return(None);
        assert!((crash_return(Some(fail)) - same).abs() < 1e-9);
        let more = crash_return(Some(fail + 15.0));
        assert!((same - more - 15.0).abs() < 1e-6, "{same} vs {more}");
    }

    #[test]
    fn a_pass_margin_narrows_the_frame_in_training_only() {
        let mut cfg = shaped(10.0);
        cfg.task.pass_margin_m = 0.5;
        let train = VecEnv::new(&cfg, 1, 3, ResetMode::Train).unwrap();
        let eval = VecEnv::new(&cfg, 1, 3, ResetMode::Eval).unwrap();
        let g = eval.courses()[0].gates()[0];
        // The observation keeps the true frame.
        assert_eq!(train.courses()[0].view(0), eval.courses()[0].view(0));
        // 0.25 m inside the frame's side: a pass in evaluation, a miss in training.
        let edge = g.width_m / 2.0 - 0.25;
        let (end, _) = fly_through_gate_0_in(&cfg, edge, ResetMode::Train);
        assert!(end.missed && end.gates == 0, "{end:?}");
        let (end, _) = fly_through_gate_0_in(&cfg, edge, ResetMode::Eval);
        assert_eq!(end.gates, 1, "{end:?}");
        // Through the middle it is a pass in training too.
        let (end, _) = fly_through_gate_0_in(&cfg, 0.0, ResetMode::Train);
        assert_eq!(end.gates, 1, "{end:?}");
        // No margin: the same flight passes in training.
        cfg.task.pass_margin_m = 0.0;
        let (end, _) = fly_through_gate_0_in(&cfg, edge, ResetMode::Train);
        assert_eq!(end.gates, 1, "{end:?}");
    }

    #[test]
    fn a_miss_can_restart_the_attempts_clock() {
        // 4 s into an attempt, the agent misses gate 0 by 4.5 m and flies on at 5 m/s.
        let end_after_miss = |restart: bool| {
            let mut cfg = shaped(10.0);
            cfg.reward.miss_ends_attempt = false;
            cfg.reward.miss_restarts_clock = restart;
            let mut env = VecEnv::new(&cfg, 1, 3, ResetMode::Eval).unwrap();
            let g = env.courses()[0].gates()[0];
            let a = &mut env.agents[0];
            a.state.pos_ned_m = g.center_ned_m - 0.3 * g.normal() + 4.5 * g.right();
            a.state.vel_ned_m_s = 5.0 * g.normal();
            a.attempt.elapsed_s = 4.0;
            let act = [env.hover_action(); ACT_DIM];
            let mut ended = Vec::new();
            for _ in 0..2000 {
                env.step(&act);
                env.drain_ended(&mut ended);
                if let Some(e) = ended.first() {
                    return *e;
                }
            }
            panic!("no end in 2000 steps");
        };
        let kept = end_after_miss(false);
        assert!(kept.timeout && kept.time_s < 1.2, "{kept:?}");
        let restarted = end_after_miss(true);
        let tau = shaped(10.0).reward.tau_max_s;
        assert!(
            restarted.timeout && restarted.time_s > tau - 0.2,
            "{restarted:?}"
        );
    }

    #[test]
    fn behind_the_gate_the_distance_to_go_leads_around_it() {
        let cfg = shaped(10.0);
        let env = VecEnv::new(&cfg, 1, 3, ResetMode::Eval).unwrap();
        let course = &env.courses()[0];
        let g = course.gates()[0];
        let (c, n) = (g.center_ned_m, g.normal());
        // In front: straight to the centre, with or without the option.
        assert!((to_go(course, 0, &(c - 3.0 * n), 4.0) - 3.0).abs() < 1e-9);
        // 2 m behind: back to the point 4 m in front (6 m), then to the centre (4 m).
        let behind = c + 2.0 * n;
        assert!((to_go(course, 0, &behind, 4.0) - 10.0).abs() < 1e-9);
        assert!((to_go(course, 0, &behind, 0.0) - 2.0).abs() < 1e-9);
        // Going around (sideways, then forward of the plane) shortens it all the way, while
        // the straight distance first grows.
        let side = behind + 3.0 * g.right();
        assert!(to_go(course, 0, &side, 4.0) < 10.0 + 3.0 + 1e-9);
        let front_side = c - 1.0 * n + 3.0 * g.right();
        assert!(to_go(course, 0, &front_side, 4.0) < to_go(course, 0, &side, 4.0));
    }

    #[test]
    fn a_step_writes_finite_bounded_observations_for_every_agent() {
        let cfg = shaped(10.0);
        let mut env = VecEnv::new(&cfg, 40, 5, ResetMode::Train).unwrap();
        let act = vec![0.3f32; 40 * ACT_DIM];
        for _ in 0..50 {
            env.step(&act);
        }
        assert!(env.obs.iter().all(|v| v.is_finite() && v.abs() < 100.0));
        assert!(env.cobs.iter().all(|v| v.is_finite()));
        assert!(env.reward.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn training_missions_can_start_away_from_the_evaluation_ones() {
        let mut cfg = shaped(10.0);
        cfg.task.missions = 2;
        cfg.task.train_mission_seed = Some(1001);
        let gates = |seed: u64| {
            Course::for_world(cfg.task.world, seed, cfg.reward.n_check)
                .unwrap()
                .gates()
                .to_vec()
        };
        let train = VecEnv::new(&cfg, 4, 1, ResetMode::Train).unwrap();
        assert_eq!(train.courses()[0].gates(), gates(1001).as_slice());
        assert_eq!(train.courses()[1].gates(), gates(1002).as_slice());
        let eval = VecEnv::new(&cfg, 4, 1, ResetMode::Eval).unwrap();
        assert_eq!(eval.courses()[0].gates(), gates(1).as_slice());
    }

    #[test]
    fn resampled_missions_reach_beyond_the_first_n_agents() {
        let distinct = |resample: bool| {
            let mut cfg = shaped(10.0);
            cfg.task.missions = 64;
            cfg.task.resample_missions = resample;
            let mut env = VecEnv::new(&cfg, 8, 4, ResetMode::Train).unwrap();
            // Motors off: every agent falls, crashes and restarts, many times.
            let act = vec![-1.0f32; 8 * ACT_DIM];
            let mut seen = std::collections::BTreeSet::new();
            for _ in 0..3000 {
                env.step(&act);
                seen.extend(env.agents.iter().map(|a| a.course));
            }
            seen.len()
        };
        assert_eq!(distinct(false), 8);
        assert!(distinct(true) > 40);
    }

    #[test]
    fn missed_starts_begin_behind_the_gate_flying_away() {
        let mut cfg = shaped(10.0);
        cfg.task.random_start_after_success = 1.0;
        cfg.task.missed_start_fraction = 1.0;
        let mut env = VecEnv::new(&cfg, 64, 2, ResetMode::Train).unwrap();
        // The first episodes start at the mission's start; crash them all to restart at a
        // random checkpoint.
        let act = vec![-1.0f32; 64 * ACT_DIM];
        let mut behind = 0;
        let mut restarts = 0;
        for _ in 0..400 {
            env.step(&act);
            for (i, a) in env.agents.iter().enumerate() {
                if !env.done[i] || a.gate == 0 {
                    continue;
                }
                restarts += 1;
                let g = env.courses()[a.course].gates()[a.gate];
                let past = (a.state.pos_ned_m - g.center_ned_m).dot(&g.normal());
                let away = a.state.vel_ned_m_s.dot(&g.normal());
                if (1.0..=6.0 + 1e-9).contains(&past) && away >= 0.0 {
                    behind += 1;
                }
            }
        }
        assert!(restarts > 50, "{restarts} restarts");
        // Every one, but for draws that would start inside a building or near the ground.
        assert!(
            behind * 10 >= restarts * 9,
            "{behind} of {restarts} behind their gate"
        );
    }

    #[test]
    fn start_spread_moves_first_starts_within_the_disc_and_clear_of_buildings() {
        let mut cfg = shaped(10.0);
        cfg.task.world = crate::config::WorldKind::Urban;
        cfg.task.start_spread_m = 40.0;
        let n = 200;
        let env = VecEnv::new(&cfg, n, 9, ResetMode::Train).unwrap();
        let mut far = 0;
        let mut yaws = Vec::new();
        for a in &env.agents {
            let c = &env.courses()[a.course];
            let (home, _) = c.start_pose(0);
            let d = a.state.pos_ned_m - home;
            let horizontal = d.x.hypot(d.y);
            // The spread plus the start noise of shaped.toml (0.3 m per axis).
            assert!(horizontal <= 40.0 + 0.5, "{horizontal} m");
            assert!(d.z.abs() <= 0.31, "altitude moved by {} m", d.z);
            assert!(
                !c.collides(&a.state.pos_ned_m, 0.5),
                "starts inside a building"
            );
            far += usize::from(horizontal > 20.0);
            yaws.push(a.state.att.euler_angles().2);
        }
        // Uniform over the disc: 3/4 of the area lies beyond half the radius.
        assert!(far > n / 2 && far < n, "{far} of {n} beyond 20 m");
        let spread = yaws.iter().cloned().fold(f64::MIN, f64::max)
            - yaws.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 5.0, "yaws span only {spread} rad");
        // Without the option the starts stay at the take-off point.
        cfg.task.start_spread_m = 0.0;
        let env = VecEnv::new(&cfg, n, 9, ResetMode::Train).unwrap();
        for a in &env.agents {
            let (home, _) = env.courses()[a.course].start_pose(0);
            assert!((a.state.pos_ned_m - home).norm() < 0.6);
        }
    }
}
