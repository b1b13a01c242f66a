//! Training configurations (TOML): the task, the reward, the vehicle and PPO's hyper-parameters.
//! Unknown fields are rejected and every bound is checked, with the field and the bound named
//! in the message (`reward.alpha_pt: 0.07 is outside [0, 0.05) (seed paper eq. 16)`).

use crate::rl::ppo::PpoConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// Not TOML, an unknown field, or a wrong type (the TOML parser names the field).
    #[error("{origin}: {message}")]
    Parse {
        /// File or origin.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A value outside its bound.
    #[error("{origin}: {field}: {value} is outside {bound}")]
    OutOfRange {
        /// File or origin.
        origin: String,
        /// `section.field`.
        field: String,
        /// The value found.
        value: String,
        /// The allowed range and its source.
        bound: &'static str,
    },
    /// An inconsistent combination.
    #[error("{origin}: {message}")]
    Invalid {
        /// File or origin.
        origin: String,
        /// What is wrong.
        message: String,
    },
}

/// Which task the agents learn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Fly through the mission's checkpoints in order (seed paper sec. 3.2).
    Gates,
    /// Recover from a random initial state and hold a point (L2F's benchmark).
    Hover,
}

/// Which world the gates live in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldKind {
    /// The obstacle-free field (seed paper sec. 2.3, option 1).
    Open,
    /// Random buildings (option 2).
    Urban,
}

/// Which reward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// Exactly Table 1 and eqs. 14-19.
    Paper,
    /// The paper's terms plus dense shaping (progress toward the gate, stability).
    Shaped,
    /// The hover reward (L2F-style quadratic cost).
    Hover,
}

/// The task and its simulation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// gates or hover.
    pub kind: TaskKind,
    /// sitl vehicle preset (built-in name or file).
    #[serde(default = "default_preset")]
    pub preset: String,
    /// World of the gates task.
    #[serde(default = "default_world")]
    pub world: WorldKind,
    /// Seed of the mission/world layout (the mission crate's default mission for this seed).
    #[serde(default = "one")]
    pub mission_seed: u64,
    /// Number of different missions trained on (seeds `train_mission_seed` or `mission_seed`, and up;
    /// agent i flies mission i mod missions). Evaluation flies one mission per episode, seeds
    /// mission_seed, mission_seed + 1, ... (up to 100).
    #[serde(default = "one_usize")]
    pub missions: usize,
    /// Training: every episode flies a mission drawn at random from the `missions`, instead
    /// of agent i always flying mission i mod missions (which leaves all but the first
    /// `n_agents` unused).
    #[serde(default)]
    pub resample_missions: bool,
    /// Training: the seed of the first mission trained on, when it is not `mission_seed`
    /// (which evaluation starts from): e.g. 1001, so that `train eval`'s 100 missions are ones
    /// the policy never trained on.
    #[serde(default)]
    pub train_mission_seed: Option<u64>,
    /// Policy rate, Hz.
    #[serde(default = "default_rate")]
    pub control_rate_hz: f64,
    /// Physics steps per control step.
    #[serde(default = "one_usize")]
    pub physics_substeps: usize,
    /// Agents sharing one network (the paper: 16).
    #[serde(default = "default_agents")]
    pub n_agents: usize,
    /// Hover: episode length, s (a truncation, not a failure).
    #[serde(default = "default_episode_s")]
    pub episode_s: f64,
    /// Gates: the first training episode of each agent starts at checkpoint 0, later ones at a
    /// random checkpoint after a crash or timeout (sec. 4.2). Probability that a reset after a
    /// success also starts at a random checkpoint.
    #[serde(default)]
    pub random_start_after_success: f64,
    /// Standard deviation of Gaussian noise on position (m), velocity (m/s), rate (rad/s)
    /// observations; 0 disables.
    #[serde(default)]
    pub obs_noise: [f64; 3],
    /// Observe the state as the autopilot does through the policy link: encoded as
    /// HIL_STATE_QUATERNION around sitl's default home (`mission::PX4_SITL_HOME`; degE7, mm,
    /// cm/s, f32) and decoded by the autopilot's own `link::vehicle_view`, after the
    /// observation noise. Off (the default, and how the shipped policy was trained): the
    /// exact state.
    #[serde(default)]
    pub obs_wire_quantised: bool,
    /// Observations in the actor's input (contract version 2, `autopilot::contract::stack`):
    /// the last `obs_stack` observations, oldest first, so that the policy sees how its last
    /// actions moved the vehicle (what a memoryless policy needs to tell a heavy vehicle from a
    /// light one). 1 (the default): the observation alone, contract version 1. The critic sees
    /// the newest observation and its privileged extras either way.
    #[serde(default = "default_obs_stack")]
    pub obs_stack: usize,
    /// Relative half-width of uniform randomisation of mass, thrust coefficient and motor time
    /// constant per episode (0 disables), for transfer to hardware.
    #[serde(default)]
    pub randomize: [f64; 3],
    /// Hover: half-widths of the initial state distribution: position m, velocity m/s, tilt
    /// rad, body rate rad/s.
    #[serde(default = "default_hover_init")]
    pub hover_init: [f64; 4],
    /// Gates, training: half-widths of the perturbation of each start (at rest at the
    /// previous checkpoint): position m, velocity m/s, tilt rad (and yaw up to twice it),
    /// body rate rad/s.
    #[serde(default = "default_gate_start_noise")]
    pub gate_start_noise: [f64; 4],
    /// Gates, training: a start at the mission's start (checkpoint 0) is moved by a uniform
    /// random horizontal offset within this radius, m, facing a random way (0: none). For
    /// fleets: `sitl --vehicles N` starts the vehicles on a 3 m grid around home (16 within
    /// 6.7 m; `sitl::fleet`), and each climbs where it stands before the policy takes over.
    #[serde(default)]
    pub start_spread_m: f64,
    /// Gates, training: the fraction of resets at a random checkpoint that start just behind
    /// it instead, as after a miss: 1-6 m past its plane, up to 4 m to a side and 2 m up or
    /// down, still flying away at up to 4 m/s. The agent must come back around and through
    /// it. 0: none.
    #[serde(default)]
    pub missed_start_fraction: f64,
    /// Gates, training: a pass must clear the frame by this margin, m (each gate's width and
    /// height shrink by twice it, to at least half their size, for the pass and miss tests
    /// only; the observation keeps the true size). Evaluation uses the true frame, so the
    /// policy learns to pass with room to spare. 0: none.
    #[serde(default)]
    pub pass_margin_m: f64,
    /// Hover: termination when the position error exceeds this, m.
    #[serde(default = "default_hover_bound")]
    pub hover_bound_m: f64,
    /// Domain randomisation for transfer to a real vehicle: the body, the motors, the
    /// battery, the latency, the wind and the estimator's errors differ from episode to
    /// episode (`[task.domain]`; all off by default).
    #[serde(default)]
    pub domain: DomainConfig,
}

/// Domain randomisation (`[task.domain]`, issue 17). Factor ranges `[lo, hi]` are drawn
/// uniformly; `[1, 1]` (the default) is the nominal vehicle. The body's factors make
/// [`DomainConfig::VARIANTS`] vehicles at the start (one drawn per episode); the rest is drawn
/// per episode. Observation errors model what an estimator hands the policy: a bias held for
/// the episode (EKF2's slowly wandering GPS and attitude errors) plus white noise each step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DomainConfig {
    /// Factor range of the mass.
    pub mass: [f64; 2],
    /// Factor range of the inertia (all three axes by one factor).
    pub inertia: [f64; 2],
    /// Factor range of the thrust coefficient k_f.
    pub thrust: [f64; 2],
    /// Factor range of the rotor drag-torque coefficient k_m.
    pub torque: [f64; 2],
    /// Factor range of the motor time constants.
    pub motor_lag: [f64; 2],
    /// A body drawn with a hover command above this (too heavy for its motors: no margin to
    /// fly) is drawn again.
    pub max_hover_command: f64,
    /// Rotor-speed scale of a sagging battery, `[lo, hi]` within (0, 1]
    /// (`sitl::physics::command_at_voltage`).
    pub voltage: [f64; 2],
    /// Actuator latency, ms, uniform in `[lo, hi]`, rounded to physics sub-steps; at most two
    /// control periods.
    pub latency_ms: [f64; 2],
    /// State latency, ms, uniform in `[lo, hi]`, rounded to control periods (at most
    /// [`DomainConfig::MAX_STATE_DELAY`]): the observation is built from the estimate of that
    /// long ago, as `sitl --state-latency-ms` delays what the policy link carries (the gates and
    /// the last action are the present ones: the autopilot knows its mission and its commands).
    pub state_latency_ms: [f64; 2],
    /// Mean wind speed, m/s, uniform in `[lo, hi]`, from a uniformly random direction.
    pub wind_m_s: [f64; 2],
    /// Probabilities of light and of moderate Dryden turbulence (`sitl::physics::wind`); the
    /// rest of the episodes have none.
    pub turbulence: [f64; 2],
    /// White observation noise, standard deviations: position m, velocity m/s, attitude rad
    /// (a random small rotation), body rate rad/s.
    pub obs_noise: [f64; 4],
    /// Per-episode observation bias, standard deviations, same slots.
    pub obs_bias: [f64; 4],
}

impl Default for DomainConfig {
    fn default() -> Self {
        DomainConfig {
            mass: [1.0, 1.0],
            inertia: [1.0, 1.0],
            thrust: [1.0, 1.0],
            torque: [1.0, 1.0],
            motor_lag: [1.0, 1.0],
            max_hover_command: 1.0,
            voltage: [1.0, 1.0],
            latency_ms: [0.0, 0.0],
            state_latency_ms: [0.0, 0.0],
            wind_m_s: [0.0, 0.0],
            turbulence: [0.0, 0.0],
            obs_noise: [0.0; 4],
            obs_bias: [0.0; 4],
        }
    }
}

impl DomainConfig {
    /// Vehicle bodies drawn at the start when the body is randomised.
    pub const VARIANTS: usize = 256;
    /// The longest state latency, control periods (80 ms at 50 Hz).
    pub const MAX_STATE_DELAY: usize = 4;

    /// Whether the body (mass, inertia, coefficients, motors) is randomised.
    pub fn body_randomised(&self) -> bool {
        [
            self.mass,
            self.inertia,
            self.thrust,
            self.torque,
            self.motor_lag,
        ]
        .iter()
        .any(|r| *r != [1.0, 1.0])
    }

    fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let oor = |field: &str, value: String, bound| {
            out_of_range(origin, &format!("task.domain.{field}"), value, bound)
        };
        let range_ok = |r: &[f64; 2], lo: f64, hi: f64| {
            r.iter().all(|v| v.is_finite() && (lo..=hi).contains(v)) && r[0] <= r[1]
        };
        for (name, r) in [
            ("mass", &self.mass),
            ("inertia", &self.inertia),
            ("thrust", &self.thrust),
            ("torque", &self.torque),
            ("motor_lag", &self.motor_lag),
        ] {
            if !range_ok(r, 0.25, 4.0) {
                return oor(
                    name,
                    format!("{r:?}"),
                    "[lo, hi] within [0.25, 4], lo <= hi",
                );
            }
        }
        if !(self.max_hover_command > 0.0 && self.max_hover_command <= 1.0) {
            return oor(
                "max_hover_command",
                self.max_hover_command.to_string(),
                "(0, 1]",
            );
        }
        if !range_ok(&self.voltage, 0.5, 1.0) {
            return oor(
                "voltage",
                format!("{:?}", self.voltage),
                "[lo, hi] within [0.5, 1]",
            );
        }
        if !range_ok(&self.latency_ms, 0.0, 200.0) {
            return oor(
                "latency_ms",
                format!("{:?}", self.latency_ms),
                "[lo, hi] within [0, 200] ms",
            );
        }
        if !range_ok(&self.state_latency_ms, 0.0, 200.0) {
            return oor(
                "state_latency_ms",
                format!("{:?}", self.state_latency_ms),
                "[lo, hi] within [0, 200] ms",
            );
        }
        if !range_ok(&self.wind_m_s, 0.0, sitl::physics::wind::MAX_MEAN_WIND_M_S) {
            return oor(
                "wind_m_s",
                format!("{:?}", self.wind_m_s),
                "[lo, hi] within [0, 30] m/s",
            );
        }
        if !(self.turbulence.iter().all(|p| (0.0..=1.0).contains(p))
            && self.turbulence[0] + self.turbulence[1] <= 1.0)
        {
            return oor(
                "turbulence",
                format!("{:?}", self.turbulence),
                "probabilities in [0, 1] summing to at most 1",
            );
        }
        for (name, v) in [("obs_noise", &self.obs_noise), ("obs_bias", &self.obs_bias)] {
            if v.iter().any(|x| !(0.0..=10.0).contains(x)) {
                return oor(name, format!("{v:?}"), "[0, 10] each");
            }
        }
        Ok(())
    }
}

/// The reward (seed paper Table 1, eqs. 14-19, Table 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// paper, shaped or hover.
    pub kind: RewardKind,
    /// N_check: checkpoints per mission (Table 2: 11).
    #[serde(default = "default_n_check")]
    pub n_check: usize,
    /// alpha_{p,t}: delay penalty per second (eq. 14; bound eq. 16).
    #[serde(default = "default_alpha_pt")]
    pub alpha_pt: f64,
    /// alpha_{p,psi}: direction deviation scale, rad (eq. 15; bound eq. 17).
    #[serde(default = "default_alpha_ppsi")]
    pub alpha_ppsi: f64,
    /// tau_max: time to reach the next checkpoint, s.
    #[serde(default = "default_tau")]
    pub tau_max_s: f64,
    /// w_{p,delay} (eqs. 18-19).
    #[serde(default = "one_f")]
    pub w_delay: f64,
    /// w_{p,psi} (eqs. 18-19).
    #[serde(default)]
    pub w_psi: f64,
    /// Shaped: reward per metre of progress toward the current gate.
    #[serde(default)]
    pub progress: f64,
    /// Shaped: penalty per (rad/s)^2 of body rate per step.
    #[serde(default)]
    pub rate_penalty: f64,
    /// Shaped: penalty per squared action change per step.
    #[serde(default)]
    pub smooth_penalty: f64,
    /// Shaped: crash / timeout penalty (the paper's is 1).
    #[serde(default = "one_f")]
    pub fail_penalty: f64,
    /// Shaped: the penalty of a crash, when it differs from `fail_penalty` (which then
    /// counts for timeouts and misses only). The paper's is 1, the same as a timeout's.
    #[serde(default)]
    pub crash_penalty: Option<f64>,
    /// Shaped: gate reward (the paper's is 1).
    #[serde(default = "one_f")]
    pub gate_reward: f64,
    /// Shaped: crossing the current gate's plane outside its frame (or through it the wrong
    /// way) within this distance of its centre ends the attempt as a failure, m (0: never, as
    /// in the paper, where only tau_max ends a missed attempt). Without it an agent that
    /// misses turns and circles back, and learns precision only slowly.
    #[serde(default)]
    pub miss_radius_m: f64,
    /// Shaped: with `miss_radius_m`, whether a miss ends the attempt (true) or costs
    /// `fail_penalty` once and the agent flies on to come back through the gate within
    /// tau_max (false): a flight controller does not end a mission at a missed gate.
    #[serde(default = "yes")]
    pub miss_ends_attempt: bool,
    /// Shaped, with `miss_ends_attempt = false`: a miss also restarts the attempt's clock, so
    /// the agent has a whole tau_max to come back around (else the rest of it rarely suffices,
    /// and it learns to give up: in sitl, where no clock ends the attempt, it then hovers).
    #[serde(default)]
    pub miss_restarts_clock: bool,
    /// Shaped: behind the current gate's plane, progress is measured along the way back
    /// around: to the point this far in front of the gate's centre, then to the centre (0:
    /// straight to the centre, which pays for flying at the gate from behind, where it cannot
    /// be passed). m.
    #[serde(default)]
    pub approach_m: f64,
    /// Shaped, with `approach_m`: behind the gate's plane, when the straight way to the
    /// approach point would go through the frame (where the gate cannot be passed), progress
    /// is measured along the shortest way around it instead: past the nearest of its left,
    /// right and top edges, this far outside the frame. Without it (0) the shaping pays for
    /// closing on the frame from behind, and a policy that missed a gate learned to hover 2 m
    /// behind it (sitl urban seed 4, mass -20 %). m.
    #[serde(default)]
    pub around_frame_m: f64,
    /// Shaped: progress is paid up to this speed toward the gate, m/s (0: no cap). Above it
    /// flying faster earns nothing more, so the agent keeps the margin it needs to turn into
    /// the next gate instead of arriving as fast as it can.
    #[serde(default)]
    pub progress_cap_m_s: f64,
    /// Shaped: penalty per step per (m/s)^2 of speed above `progress_cap_m_s` (0: none).
    #[serde(default)]
    pub overspeed_penalty: f64,
}

/// A whole training configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Name (written into the model's metadata and the record).
    pub name: String,
    /// Task.
    pub task: TaskConfig,
    /// Reward.
    pub reward: RewardConfig,
    /// PPO.
    #[serde(default)]
    pub ppo: PpoConfig,
}

fn default_preset() -> String {
    "px4_quad".into()
}
fn default_world() -> WorldKind {
    WorldKind::Open
}
fn one() -> u64 {
    1
}
fn one_usize() -> usize {
    1
}
fn one_f() -> f64 {
    1.0
}
fn default_rate() -> f64 {
    100.0
}
fn default_agents() -> usize {
    16
}
fn default_episode_s() -> f64 {
    5.0
}
fn yes() -> bool {
    true
}
fn default_gate_start_noise() -> [f64; 4] {
    [0.3, 0.3, 0.0, 0.0]
}
fn default_obs_stack() -> usize {
    1
}

fn default_hover_init() -> [f64; 4] {
    [0.5, 0.5, 0.5, 1.0]
}
fn default_hover_bound() -> f64 {
    1.5
}
fn default_n_check() -> usize {
    11
}
fn default_alpha_pt() -> f64 {
    0.002
}
fn default_alpha_ppsi() -> f64 {
    std::f64::consts::FRAC_PI_2
}
fn default_tau() -> f64 {
    5.0
}

impl RewardConfig {
    /// Shaped: the crash penalty (`crash_penalty`, else `fail_penalty`).
    pub fn crash_penalty(&self) -> f64 {
        self.crash_penalty.unwrap_or(self.fail_penalty)
    }
}

impl TrainConfig {
    /// Parses and validates a configuration; `origin` (a file name) prefixes errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: TrainConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string().trim_end().replace('\n', " | "),
        })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Reads a configuration file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks every bound.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        self.validate_reward(origin)?;
        self.validate_task(origin)?;
        self.validate_ppo(origin)
    }

    /// The reward's bounds (seed paper eqs. 16-19, Table 2).
    fn validate_reward(&self, origin: &str) -> Result<(), ConfigError> {
        let oor = |field, value, bound| out_of_range(origin, field, value, bound);
        let r = &self.reward;
        if !(0.0..0.05).contains(&r.alpha_pt) {
            return oor(
                "reward.alpha_pt",
                r.alpha_pt.to_string(),
                "[0, 0.05) (seed paper eq. 16)",
            );
        }
        // Eq. 17 bounds alpha_psi to [0, pi/2), yet Table 2 uses exactly pi/2; we accept the
        // closed interval so that Table 2 is expressible (a contradiction of the paper).
        if !(0.0..=std::f64::consts::FRAC_PI_2 + 1e-12).contains(&r.alpha_ppsi) {
            return oor(
                "reward.alpha_ppsi",
                r.alpha_ppsi.to_string(),
                "[0, pi/2] rad (seed paper eq. 17; closed at pi/2 for Table 2)",
            );
        }
        for (f, w) in [("reward.w_delay", r.w_delay), ("reward.w_psi", r.w_psi)] {
            if !(0.0..=1.0).contains(&w) {
                return oor(f, w.to_string(), "[0, 1] (seed paper eq. 18)");
            }
        }
        if (r.w_delay + r.w_psi - 1.0).abs() > 1e-9 {
            return Err(ConfigError::Invalid {
                origin: origin.to_string(),
                message: format!(
                    "reward.w_delay + reward.w_psi = {} must be 1 (seed paper eq. 19)",
                    r.w_delay + r.w_psi
                ),
            });
        }
        if !(2..=1000).contains(&r.n_check) {
            return oor("reward.n_check", r.n_check.to_string(), "[2, 1000]");
        }
        if !(r.tau_max_s > 0.0 && r.tau_max_s <= 600.0) {
            return oor("reward.tau_max_s", r.tau_max_s.to_string(), "(0, 600] s");
        }
        for (f, v) in [
            ("reward.progress", r.progress),
            ("reward.rate_penalty", r.rate_penalty),
            ("reward.smooth_penalty", r.smooth_penalty),
            ("reward.fail_penalty", r.fail_penalty),
            ("reward.crash_penalty", r.crash_penalty()),
            ("reward.gate_reward", r.gate_reward),
            ("reward.miss_radius_m", r.miss_radius_m),
            ("reward.progress_cap_m_s", r.progress_cap_m_s),
            ("reward.overspeed_penalty", r.overspeed_penalty),
            ("reward.around_frame_m", r.around_frame_m),
        ] {
            if !(0.0..=1000.0).contains(&v) {
                return oor(f, v.to_string(), "[0, 1000]");
            }
        }
        Ok(())
    }

    /// The task's bounds, and that the reward fits the task.
    fn validate_task(&self, origin: &str) -> Result<(), ConfigError> {
        let oor = |field, value, bound| out_of_range(origin, field, value, bound);
        let (r, t) = (&self.reward, &self.task);
        if !(1..=autopilot::contract::MAX_OBS_STACK).contains(&t.obs_stack) {
            return oor(
                "task.obs_stack",
                t.obs_stack.to_string(),
                "[1, 16] observations",
            );
        }
        if !(t.control_rate_hz >= 10.0 && t.control_rate_hz <= 2000.0) {
            return oor(
                "task.control_rate_hz",
                t.control_rate_hz.to_string(),
                "[10, 2000] Hz",
            );
        }
        if !(1..=100).contains(&t.physics_substeps) {
            return oor(
                "task.physics_substeps",
                t.physics_substeps.to_string(),
                "[1, 100]",
            );
        }
        if !(1..=4096).contains(&t.missions) {
            return oor("task.missions", t.missions.to_string(), "[1, 4096]");
        }
        if !(1..=65536).contains(&t.n_agents) {
            return oor("task.n_agents", t.n_agents.to_string(), "[1, 65536]");
        }
        if !(t.episode_s > 0.0 && t.episode_s <= 3600.0) {
            return oor("task.episode_s", t.episode_s.to_string(), "(0, 3600] s");
        }
        if !(0.0..=1.0).contains(&t.random_start_after_success) {
            return oor(
                "task.random_start_after_success",
                t.random_start_after_success.to_string(),
                "[0, 1]",
            );
        }
        if t.obs_noise.iter().any(|v| !(0.0..=10.0).contains(v)) {
            return oor("task.obs_noise", format!("{:?}", t.obs_noise), "[0, 10]");
        }
        if t.randomize.iter().any(|v| !(0.0..0.5).contains(v)) {
            return oor("task.randomize", format!("{:?}", t.randomize), "[0, 0.5)");
        }
        t.domain.validate(origin)?;
        if t.gate_start_noise.iter().any(|v| !(0.0..=10.0).contains(v)) {
            return oor(
                "task.gate_start_noise",
                format!("{:?}", t.gate_start_noise),
                "[0, 10]",
            );
        }
        if !(0.0..=1.0).contains(&t.missed_start_fraction) {
            return oor(
                "task.missed_start_fraction",
                t.missed_start_fraction.to_string(),
                "[0, 1]",
            );
        }
        if !(0.0..1.0).contains(&t.pass_margin_m) {
            return oor(
                "task.pass_margin_m",
                t.pass_margin_m.to_string(),
                "[0, 1) m",
            );
        }
        if !(0.0..=100.0).contains(&t.start_spread_m) {
            return oor(
                "task.start_spread_m",
                t.start_spread_m.to_string(),
                "[0, 100]",
            );
        }
        if t.hover_init.iter().any(|v| !(0.0..=10.0).contains(v)) {
            return oor("task.hover_init", format!("{:?}", t.hover_init), "[0, 10]");
        }
        if !(t.hover_bound_m > 0.0 && t.hover_bound_m <= 100.0) {
            return oor(
                "task.hover_bound_m",
                t.hover_bound_m.to_string(),
                "(0, 100] m",
            );
        }
        match (t.kind, r.kind) {
            (TaskKind::Hover, RewardKind::Hover)
            | (TaskKind::Gates, RewardKind::Paper | RewardKind::Shaped) => {}
            _ => {
                return Err(ConfigError::Invalid {
                    origin: origin.to_string(),
                    message: format!(
                        "reward.kind {:?} does not fit task.kind {:?} (hover takes hover; gates take paper or shaped)",
                        r.kind, t.kind
                    ),
                });
            }
        }
        Ok(())
    }

    /// PPO's bounds.
    fn validate_ppo(&self, origin: &str) -> Result<(), ConfigError> {
        let oor = |field, value, bound| out_of_range(origin, field, value, bound);
        let p = &self.ppo;
        if !(1..=100_000).contains(&p.n_steps) {
            return oor("ppo.n_steps", p.n_steps.to_string(), "[1, 100000]");
        }
        if !(1..=100).contains(&p.epochs) {
            return oor("ppo.epochs", p.epochs.to_string(), "[1, 100]");
        }
        if !(1..=1 << 22).contains(&p.minibatch_size) {
            return oor(
                "ppo.minibatch_size",
                p.minibatch_size.to_string(),
                "[1, 4194304]",
            );
        }
        for (f, v, bound) in [
            ("ppo.gamma", p.gamma, "[0, 1]"),
            ("ppo.gae_lambda", p.gae_lambda, "[0, 1]"),
            ("ppo.final_lr_fraction", p.final_lr_fraction, "[0, 1]"),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return oor(f, v.to_string(), bound);
            }
        }
        if !(p.clip_eps > 0.0 && p.clip_eps < 1.0) {
            return oor("ppo.clip_eps", p.clip_eps.to_string(), "(0, 1) (eq. 12)");
        }
        if !(p.learning_rate > 0.0 && p.learning_rate <= 1.0) {
            return oor("ppo.learning_rate", p.learning_rate.to_string(), "(0, 1]");
        }
        for (f, v) in [
            ("ppo.ent_coef", p.ent_coef),
            ("ppo.vf_coef", p.vf_coef),
            ("ppo.target_kl", p.target_kl),
        ] {
            if !(0.0..=100.0).contains(&v) {
                return oor(f, v.to_string(), "[0, 100]");
            }
        }
        if !(p.max_grad_norm > 0.0 && p.max_grad_norm <= 1000.0) {
            return oor(
                "ppo.max_grad_norm",
                p.max_grad_norm.to_string(),
                "(0, 1000]",
            );
        }
        if !(-5.0..=1.0).contains(&p.init_log_std) {
            return oor("ppo.init_log_std", p.init_log_std.to_string(), "[-5, 1]");
        }
        if p.hidden.is_empty()
            || p.hidden.len() > 8
            || p.hidden.iter().any(|&h| !(1..=4096).contains(&h))
        {
            return oor(
                "ppo.hidden",
                format!("{:?}", p.hidden),
                "1 to 8 layers of 1 to 4096 units",
            );
        }
        Ok(())
    }
}

/// `field` = `value` is outside `bound` (in the file `origin`).
fn out_of_range(
    origin: &str,
    field: &str,
    value: String,
    bound: &'static str,
) -> Result<(), ConfigError> {
    Err(ConfigError::OutOfRange {
        origin: origin.to_string(),
        field: field.to_string(),
        value,
        bound,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = include_str!("../configs/paper.toml");
    const SHAPED: &str = include_str!("../configs/shaped.toml");
    const HOVER: &str = include_str!("../configs/hover.toml");

    #[test]
    fn shipped_configs_parse_and_paper_is_table_2() {
        let p = TrainConfig::from_toml_str(PAPER, "paper.toml").unwrap();
        assert_eq!(p.reward.kind, RewardKind::Paper);
        assert_eq!(p.reward.n_check, 11);
        assert_eq!(p.reward.alpha_pt, 0.002);
        assert!((p.reward.alpha_ppsi - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(p.reward.tau_max_s, 5.0);
        assert_eq!((p.reward.w_delay, p.reward.w_psi), (1.0, 0.0));
        assert_eq!(p.task.n_agents % 16, 0);
        assert_eq!(p.task.preset, "px4_quad");
        TrainConfig::from_toml_str(SHAPED, "shaped.toml").unwrap();
        let h = TrainConfig::from_toml_str(HOVER, "hover.toml").unwrap();
        assert_eq!(h.task.preset, "crazyflie");
        // Every config in the folder, the later curriculum stages too.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let path = e.unwrap().path();
            if path.extension().is_some_and(|x| x == "toml") {
                TrainConfig::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                n += 1;
            }
        }
        assert!(n >= 7, "{n} configs");
    }

    /// The error for `paper.toml` with `from` replaced by `to`.
    fn refused(from: &str, to: &str) -> String {
        TrainConfig::from_toml_str(&PAPER.replace(from, to), "x.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn alpha_pt_out_of_range_names_field_and_bound() {
        let e = refused("alpha_pt = 0.002", "alpha_pt = 0.07");
        assert!(
            e.contains("reward.alpha_pt") && e.contains("[0, 0.05)") && e.contains("eq. 16"),
            "{e}"
        );
    }

    #[test]
    fn a_pass_margin_of_a_metre_or_more_is_refused() {
        let e = refused("[reward]", "pass_margin_m = 1.0\n\n[reward]");
        assert!(
            e.contains("task.pass_margin_m") && e.contains("[0, 1) m"),
            "{e}"
        );
    }

    #[test]
    fn unknown_field_is_named() {
        let e = refused("[reward]", "[reward]\nalpha_typo = 1.0");
        assert!(e.contains("alpha_typo"), "{e}");
    }

    #[test]
    fn weights_must_sum_to_one() {
        let e = refused("w_psi = 0.0", "w_psi = 0.5");
        assert!(e.contains("eq. 19"), "{e}");
    }
}
