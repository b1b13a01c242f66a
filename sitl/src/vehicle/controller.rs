//! The flight controller's own cascaded controller: position -> velocity -> attitude -> body
//! rate -> mixer -> rotor commands, after PX4's multicopter stack:
//! - position P and velocity PID with acceleration output and thrust from the acceleration
//!   and hover thrust (PX4 `src/modules/mc_pos_control/PositionControl/PositionControl.cpp`,
//!   `_positionControl`, `_velocityControl`, `_accelerationControl`);
//! - attitude from the thrust direction and yaw, P on the quaternion error
//!   (PX4 `src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp`, after
//!   Brescianini, Hehn, D'Andrea, "Nonlinear quadrocopter attitude control", ETH 2013);
//! - body-rate PID with D on the measurement, output as torque normalised to the airframe's
//!   largest torque per axis, as PX4's rate controller outputs normalised torque
//!   (`src/lib/rate_control/rate_control.cpp`);
//! - allocation through the physics crate's X mixer (inverse of the r x F allocation
//!   matrix) with yaw given up first when the motors saturate, as PX4's control allocator
//!   desaturates yaw before roll and pitch.
//!
//! It reads the true state (the simulator has no estimator): a real PX4 reads its EKF.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::physics::{GRAVITY_M_S2, Mixer, Preset, State, rotor_speed_to_command};

use super::params::{Param, ParamStore};

/// Integrator limit of the rate loop (PX4 MC_RR_INT_LIM, MC_PR_INT_LIM 0.3, normalised torque).
const RATE_INT_LIM: f64 = 0.3;
/// Integrator limit of the velocity loop (m/s^2); PX4 limits it by the thrust limits, we use
/// a fixed bound of 0.5 g.
const VEL_INT_LIM_M_S2: f64 = 0.5 * GRAVITY_M_S2;
/// Minimum collective thrust as a fraction of the maximum while flying (PX4 MPC_THR_MIN 0.12).
const THR_MIN_FRACTION: f64 = 0.12;

/// The gains and limits (PX4 parameter names in [`ParamStore`]).
#[derive(Debug, Clone, Copy)]
pub struct Gains {
    pub xy_p: f64,
    pub z_p: f64,
    pub xy_vel_p: f64,
    pub xy_vel_i: f64,
    pub xy_vel_d: f64,
    pub z_vel_p: f64,
    pub z_vel_i: f64,
    pub z_vel_d: f64,
    pub xy_vel_max: f64,
    pub z_vel_max_up: f64,
    pub z_vel_max_dn: f64,
    pub tilt_max_rad: f64,
    pub att_p: Vector3<f64>,
    pub rate_p: Vector3<f64>,
    pub rate_i: Vector3<f64>,
    pub rate_d: Vector3<f64>,
    pub rate_max_rad_s: Vector3<f64>,
    /// MPC_THR_HOVER: collective motor command that hovers.
    pub thr_hover: f64,
}

impl Gains {
    pub fn from_params(p: &ParamStore) -> Gains {
        let f = |n: Param| f64::from(p.f(n));
        let k = Vector3::new(
            f(Param::MC_ROLLRATE_K),
            f(Param::MC_PITCHRATE_K),
            f(Param::MC_YAWRATE_K),
        );
        Gains {
            xy_p: f(Param::MPC_XY_P),
            z_p: f(Param::MPC_Z_P),
            xy_vel_p: f(Param::MPC_XY_VEL_P_ACC),
            xy_vel_i: f(Param::MPC_XY_VEL_I_ACC),
            xy_vel_d: f(Param::MPC_XY_VEL_D_ACC),
            z_vel_p: f(Param::MPC_Z_VEL_P_ACC),
            z_vel_i: f(Param::MPC_Z_VEL_I_ACC),
            z_vel_d: f(Param::MPC_Z_VEL_D_ACC),
            xy_vel_max: f(Param::MPC_XY_VEL_MAX),
            z_vel_max_up: f(Param::MPC_Z_VEL_MAX_UP),
            z_vel_max_dn: f(Param::MPC_Z_VEL_MAX_DN),
            tilt_max_rad: f(Param::MPC_TILTMAX_AIR).to_radians(),
            att_p: Vector3::new(
                f(Param::MC_ROLL_P),
                f(Param::MC_PITCH_P),
                f(Param::MC_YAW_P),
            ),
            // PX4's rate controller scales its three terms by the axis's global gain K
            // (mc_rate_control_params.c, MC_ROLLRATE_K: "output = K * (P * error + I *
            // integral + D * derivative)").
            rate_p: k.component_mul(&Vector3::new(
                f(Param::MC_ROLLRATE_P),
                f(Param::MC_PITCHRATE_P),
                f(Param::MC_YAWRATE_P),
            )),
            rate_i: k.component_mul(&Vector3::new(
                f(Param::MC_ROLLRATE_I),
                f(Param::MC_PITCHRATE_I),
                f(Param::MC_YAWRATE_I),
            )),
            rate_d: k.component_mul(&Vector3::new(
                f(Param::MC_ROLLRATE_D),
                f(Param::MC_PITCHRATE_D),
                0.0,
            )),
            rate_max_rad_s: Vector3::new(
                f(Param::MC_ROLLRATE_MAX).to_radians(),
                f(Param::MC_PITCHRATE_MAX).to_radians(),
                f(Param::MC_YAWRATE_MAX).to_radians(),
            ),
            thr_hover: f(Param::MPC_THR_HOVER),
        }
    }
}

/// Tuning of each built-in preset, as parameter overrides of PX4's defaults. The px4_quad
/// (x500) keeps PX4's multicopter defaults, which PX4 ships tuned for the x500 in Gazebo;
/// MPC_THR_HOVER is the preset's hover command. The Crazyflie's 0.15 s motor lag (its preset)
/// needs a slower attitude loop: gains found by the step-response tests below. The airframe
/// description the vehicle serves (SYS_AUTOSTART, SIH_*, SIM_GZ_EC_*: `super::airframe`) is
/// part of it, so that the tuning and the description come from the same (nominal) preset.
pub fn preset_tuning(preset: &Preset) -> Vec<(Param, f32)> {
    let mut t = super::airframe::param_overrides(preset);
    t.extend_from_slice(&[
        (
            Param::MPC_THR_HOVER,
            preset.hover_command().clamp(0.1, 0.8) as f32,
        ),
        (
            Param::BAT1_N_CELLS,
            preset.battery_cells.clamp(1, 14) as f32,
        ),
        (
            Param::BAT1_CAPACITY,
            preset.battery_capacity_mah.clamp(50.0, 100_000.0) as f32,
        ),
    ]);
    if preset.name == "crazyflie" {
        t.extend_from_slice(&[
            (Param::MC_ROLL_P, 4.0),
            (Param::MC_PITCH_P, 4.0),
            (Param::MC_YAW_P, 1.5),
            (Param::MC_ROLLRATE_P, 0.08),
            (Param::MC_PITCHRATE_P, 0.08),
            (Param::MC_ROLLRATE_I, 0.1),
            (Param::MC_PITCHRATE_I, 0.1),
            (Param::MC_ROLLRATE_D, 0.002),
            (Param::MC_PITCHRATE_D, 0.002),
            (Param::MC_YAWRATE_P, 0.15),
            (Param::MPC_XY_P, 0.8),
            (Param::MPC_XY_VEL_P_ACC, 1.5),
            (Param::MPC_Z_VEL_P_ACC, 3.0),
            (Param::MPC_XY_VEL_MAX, 3.0),
            (Param::MPC_XY_CRUISE, 2.0),
            (Param::MPC_TILTMAX_AIR, 30.0),
            (Param::MIS_TAKEOFF_ALT, 1.0),
            (Param::RTL_RETURN_ALT, 5.0),
            (Param::RTL_DESCEND_ALT, 3.0),
        ]);
    }
    t
}

/// What to fly to. Axes without a position target follow the velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Horizontal position target (north, east), m.
    pub xy_m: Option<[f64; 2]>,
    /// Down position target, m.
    pub z_m: Option<f64>,
    /// Velocity feedforward (or the target where no position is given), NED m/s.
    pub vel_m_s: Vector3<f64>,
    pub yaw_rad: f64,
    /// Horizontal speed limit (m/s), at most MPC_XY_VEL_MAX.
    pub speed_xy_m_s: f64,
    /// Climb speed limit (m/s).
    pub speed_up_m_s: f64,
    /// Descent speed limit (m/s).
    pub speed_down_m_s: f64,
}

impl Setpoint {
    /// Hold `pos` with `yaw`.
    pub fn hold(pos: Vector3<f64>, yaw_rad: f64, g: &Gains) -> Setpoint {
        Setpoint {
            xy_m: Some([pos.x, pos.y]),
            z_m: Some(pos.z),
            vel_m_s: Vector3::zeros(),
            yaw_rad,
            speed_xy_m_s: g.xy_vel_max,
            speed_up_m_s: g.z_vel_max_up,
            speed_down_m_s: g.z_vel_max_dn,
        }
    }
}

/// The acceleration feed-forward of one control step (NED, m/s^2) and, per axis, whether the
/// velocity loop runs (a position or velocity setpoint on that axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccelFeedforward {
    pub acc_m_s2: Vector3<f64>,
    pub vel_controlled: [bool; 3],
}

/// One output of the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// Normalised motor commands in [0, 1], PX4 motor order.
    pub cmd: [f64; 4],
    /// Collective thrust asked for (N).
    pub thrust_n: f64,
    /// Collective thrust over hover thrust (for the land detector).
    pub thrust_over_hover: f64,
}

/// The controller's memory: integrators and the last measurement for D terms.
#[derive(Debug, Clone)]
pub struct Controller {
    mixer: Mixer,
    preset: Preset,
    tau_max: Vector3<f64>,
    vel_int: Vector3<f64>,
    rate_int: Vector3<f64>,
    last_vel: Option<Vector3<f64>>,
    last_rate: Option<Vector3<f64>>,
}

impl Controller {
    pub fn new(preset: &Preset) -> Controller {
        let f_max = preset.thrust_coef * preset.rotor_speed_max_rad_s.powi(2);
        let sx: f64 = preset.rotor_pos_frd_m.iter().map(|r| r[0].abs()).sum();
        let sy: f64 = preset.rotor_pos_frd_m.iter().map(|r| r[1].abs()).sum();
        // Largest torque per axis: half the rotors at full thrust, the other half off.
        let tau_max = Vector3::new(
            f_max * sy / 2.0,
            f_max * sx / 2.0,
            2.0 * preset.torque_coef * preset.rotor_speed_max_rad_s.powi(2),
        );
        Controller {
            mixer: Mixer::new(preset),
            preset: preset.clone(),
            tau_max,
            vel_int: Vector3::zeros(),
            rate_int: Vector3::zeros(),
            last_vel: None,
            last_rate: None,
        }
    }

    /// Forgets the integrators (on arming, and when another controller flew).
    pub fn reset(&mut self) {
        self.vel_int = Vector3::zeros();
        self.rate_int = Vector3::zeros();
        self.last_vel = None;
        self.last_rate = None;
    }

    /// Thrust (N) of the hover command MPC_THR_HOVER.
    fn hover_thrust_n(&self, g: &Gains) -> f64 {
        let w = crate::physics::command_to_rotor_speed(g.thr_hover, &self.preset);
        4.0 * self.preset.thrust_coef * w * w
    }

    /// One control step of `dt_s`.
    pub fn update(&mut self, s: &State, sp: &Setpoint, g: &Gains, dt_s: f64) -> Output {
        self.update_with(s, sp, None, g, dt_s)
    }

    /// One control step with an acceleration feed-forward (OFFBOARD's `afx, afy, afz`): on an
    /// axis whose velocity loop runs the feed-forward is added to its output, on the others it
    /// is the acceleration setpoint itself, as PX4's `PositionControl::_velocityControl` adds the
    /// velocity loop's output only where the velocity setpoint is finite.
    pub fn update_feedforward(
        &mut self,
        s: &State,
        sp: &Setpoint,
        ff: &AccelFeedforward,
        g: &Gains,
        dt_s: f64,
    ) -> Output {
        self.update_with(s, sp, Some(ff), g, dt_s)
    }

    /// One step of the attitude loop and below (OFFBOARD's SET_ATTITUDE_TARGET): the attitude
    /// `q_sp` (body FRD to NED) with the collective motor command `thrust` in [0, 1], the
    /// normalised thrust PX4's attitude setpoint carries.
    pub fn update_attitude(
        &mut self,
        s: &State,
        q_sp: &UnitQuaternion<f64>,
        thrust: f64,
        g: &Gains,
        dt_s: f64,
    ) -> Output {
        let dt = dt_s.max(1e-6);
        // The velocity loop does not run: its D term starts afresh when it runs again.
        self.last_vel = None;
        let hover_n = self.hover_thrust_n(g);
        let thrust_n = self.thrust_of_command(thrust);
        self.attitude_to_output(s, q_sp, thrust_n, hover_n, g, dt)
    }

    /// One step of the rate loop and below (SET_ATTITUDE_TARGET with body rates): `rates_sp`
    /// (FRD, rad/s, within MC_*RATE_MAX) with the collective motor command `thrust` in [0, 1].
    pub fn update_rates(
        &mut self,
        s: &State,
        rates_sp: &Vector3<f64>,
        thrust: f64,
        g: &Gains,
        dt_s: f64,
    ) -> Output {
        let dt = dt_s.max(1e-6);
        self.last_vel = None;
        let hover_n = self.hover_thrust_n(g);
        let thrust_n = self.thrust_of_command(thrust);
        let rate_sp = Vector3::new(
            rates_sp.x.clamp(-g.rate_max_rad_s.x, g.rate_max_rad_s.x),
            rates_sp.y.clamp(-g.rate_max_rad_s.y, g.rate_max_rad_s.y),
            rates_sp.z.clamp(-g.rate_max_rad_s.z, g.rate_max_rad_s.z),
        );
        self.rates_to_output(s, &rate_sp, thrust_n, hover_n, g, dt)
    }

    /// Collective thrust (N) of four motors at command `u` (clamped to [0, 1]): the thrust a
    /// normalised thrust setpoint asks for, MPC_THR_HOVER's command hovering.
    fn thrust_of_command(&self, u: f64) -> f64 {
        let w = crate::physics::command_to_rotor_speed(u, &self.preset);
        4.0 * self.preset.thrust_coef * w * w
    }

    fn update_with(
        &mut self,
        s: &State,
        sp: &Setpoint,
        ff: Option<&AccelFeedforward>,
        g: &Gains,
        dt_s: f64,
    ) -> Output {
        let dt = dt_s.max(1e-6);
        // Position -> velocity (P), with speed limits.
        let mut v_sp = sp.vel_m_s;
        if let Some([n, e]) = sp.xy_m {
            v_sp.x += g.xy_p * (n - s.pos_ned_m.x);
            v_sp.y += g.xy_p * (e - s.pos_ned_m.y);
        }
        if let Some(z) = sp.z_m {
            v_sp.z += g.z_p * (z - s.pos_ned_m.z);
        }
        let lim_xy = sp.speed_xy_m_s.min(g.xy_vel_max).max(0.0);
        let h = (v_sp.x * v_sp.x + v_sp.y * v_sp.y).sqrt();
        if h > lim_xy && h > 0.0 {
            v_sp.x *= lim_xy / h;
            v_sp.y *= lim_xy / h;
        }
        v_sp.z = v_sp
            .z
            .clamp(-sp.speed_up_m_s.max(0.0), sp.speed_down_m_s.max(0.0));

        // Velocity -> acceleration (PID, D on the measurement).
        let v = s.vel_ned_m_s;
        let err = v_sp - v;
        let dv = match self.last_vel {
            Some(l) => (v - l) / dt,
            None => Vector3::zeros(),
        };
        self.last_vel = Some(v);
        let pv = Vector3::new(g.xy_vel_p, g.xy_vel_p, g.z_vel_p);
        let iv = Vector3::new(g.xy_vel_i, g.xy_vel_i, g.z_vel_i);
        let dvg = Vector3::new(g.xy_vel_d, g.xy_vel_d, g.z_vel_d);
        let mut acc = pv.component_mul(&err) + self.vel_int - dvg.component_mul(&dv);
        if let Some(ff) = ff {
            for i in 0..3 {
                acc[i] = if ff.vel_controlled[i] {
                    acc[i] + ff.acc_m_s2[i]
                } else {
                    ff.acc_m_s2[i]
                };
            }
        }
        // Tilt limit on the horizontal acceleration: |a_xy| <= (g - a_z) tan(tilt_max).
        let up = (GRAVITY_M_S2 - acc.z).max(0.1 * GRAVITY_M_S2);
        let a_xy_max = up * g.tilt_max_rad.tan();
        let a_xy = (acc.x * acc.x + acc.y * acc.y).sqrt();
        let xy_sat = a_xy > a_xy_max;
        if xy_sat {
            acc.x *= a_xy_max / a_xy;
            acc.y *= a_xy_max / a_xy;
        }
        // Integrate, stopping on saturation (anti-windup as PX4).
        let mut di = iv.component_mul(&err) * dt;
        if xy_sat {
            di.x = 0.0;
            di.y = 0.0;
        }
        if let Some(ff) = ff {
            for i in 0..3 {
                if !ff.vel_controlled[i] {
                    di[i] = 0.0;
                }
            }
        }
        self.vel_int = (self.vel_int + di).map(|x| x.clamp(-VEL_INT_LIM_M_S2, VEL_INT_LIM_M_S2));

        // Acceleration -> thrust vector. a_T = acc - g e_z (NED); thrust along -z_body.
        let a_t = Vector3::new(acc.x, acc.y, acc.z - GRAVITY_M_S2);
        let hover_n = self.hover_thrust_n(g);
        let mass_est = hover_n / GRAVITY_M_S2;
        let mut z_b_sp = -a_t / a_t.norm().max(1e-6);
        // Keep the thrust direction within the tilt limit.
        // Body z is FRD "down": level flight has z_b = +e_z (NED), so the tilt is acos(z_b.z).
        let cos_tilt = z_b_sp.z;
        if cos_tilt < g.tilt_max_rad.cos() {
            let hxy = Vector3::new(z_b_sp.x, z_b_sp.y, 0.0);
            let n = hxy.norm().max(1e-9);
            let t = g.tilt_max_rad;
            z_b_sp = hxy / n * t.sin() + Vector3::new(0.0, 0.0, t.cos());
        }
        let r = s.att.to_rotation_matrix();
        let z_b = r.matrix().column(2).into_owned();
        let f_max = self.preset.max_thrust_n();
        let thrust_n = (-mass_est * a_t.dot(&z_b)).clamp(THR_MIN_FRACTION * f_max, f_max);

        // Desired attitude from thrust direction and yaw.
        let q_sp = attitude_from_thrust_dir(&z_b_sp, sp.yaw_rad);
        self.attitude_to_output(s, &q_sp, thrust_n, hover_n, g, dt)
    }

    /// Attitude -> rate -> torque -> rotor commands.
    fn attitude_to_output(
        &mut self,
        s: &State,
        q_sp: &UnitQuaternion<f64>,
        thrust_n: f64,
        hover_n: f64,
        g: &Gains,
        dt: f64,
    ) -> Output {
        // Attitude -> rate (P on the quaternion error, body frame).
        let mut q_e = s.att.inverse() * q_sp;
        if q_e.w < 0.0 {
            q_e = UnitQuaternion::new_unchecked(-q_e.into_inner());
        }
        let e = 2.0 * q_e.imag();
        let rate_sp = g.att_p.component_mul(&e);
        let rate_sp = Vector3::new(
            rate_sp.x.clamp(-g.rate_max_rad_s.x, g.rate_max_rad_s.x),
            rate_sp.y.clamp(-g.rate_max_rad_s.y, g.rate_max_rad_s.y),
            rate_sp.z.clamp(-g.rate_max_rad_s.z, g.rate_max_rad_s.z),
        );
        self.rates_to_output(s, &rate_sp, thrust_n, hover_n, g, dt)
    }

    /// Rate -> normalised torque -> rotor commands.
    fn rates_to_output(
        &mut self,
        s: &State,
        rate_sp: &Vector3<f64>,
        thrust_n: f64,
        hover_n: f64,
        g: &Gains,
        dt: f64,
    ) -> Output {
        // Rate -> normalised torque (PID, D on the measurement).
        let w = s.omega_frd_rad_s;
        let dw = match self.last_rate {
            Some(l) => (w - l) / dt,
            None => Vector3::zeros(),
        };
        self.last_rate = Some(w);
        let re = rate_sp - w;
        let u = g.rate_p.component_mul(&re) + self.rate_int - g.rate_d.component_mul(&dw);
        self.rate_int = (self.rate_int + g.rate_i.component_mul(&re) * dt)
            .map(|x| x.clamp(-RATE_INT_LIM, RATE_INT_LIM));
        let u = u.map(|x| x.clamp(-1.0, 1.0));
        let tau = u.component_mul(&self.tau_max);

        let cmd = self.allocate(thrust_n, &tau);
        Output {
            cmd,
            thrust_n,
            thrust_over_hover: thrust_n / hover_n.max(1e-9),
        }
    }

    /// Rotor commands for a wrench, giving up yaw torque first if a rotor saturates.
    fn allocate(&self, thrust_n: f64, tau: &Vector3<f64>) -> [f64; 4] {
        let lo = self.preset.rotor_speed_min_rad_s.powi(2);
        let hi = self.preset.rotor_speed_max_rad_s.powi(2);
        let fits = |sq: &[f64; 4]| sq.iter().all(|&x| x >= lo - 1e-9 && x <= hi + 1e-9);
        let mut sq = self.mixer.rotor_speed_sq_for(thrust_n, tau);
        if !fits(&sq) {
            // Bisect on the yaw share in [0, 1].
            let no_yaw = Vector3::new(tau.x, tau.y, 0.0);
            let base = self.mixer.rotor_speed_sq_for(thrust_n, &no_yaw);
            if fits(&base) {
                let (mut a, mut b) = (0.0, 1.0);
                for _ in 0..8 {
                    let m = 0.5 * (a + b);
                    let t = Vector3::new(tau.x, tau.y, tau.z * m);
                    if fits(&self.mixer.rotor_speed_sq_for(thrust_n, &t)) {
                        a = m;
                    } else {
                        b = m;
                    }
                }
                sq = self
                    .mixer
                    .rotor_speed_sq_for(thrust_n, &Vector3::new(tau.x, tau.y, tau.z * a));
            } else {
                sq = base;
            }
        }
        sq.map(|x| {
            let w = if x.is_finite() {
                x.clamp(lo, hi).sqrt()
            } else {
                0.0
            };
            rotor_speed_to_command(w, &self.preset)
        })
    }
}

/// The attitude whose body z axis is `z_b` (NED, unit) and whose heading is `yaw_rad`
/// (PX4 `ControlMath::bodyzToAttitude`).
pub fn attitude_from_thrust_dir(z_b: &Vector3<f64>, yaw_rad: f64) -> UnitQuaternion<f64> {
    let x_c = Vector3::new(yaw_rad.cos(), yaw_rad.sin(), 0.0);
    let mut y_b = z_b.cross(&x_c);
    if y_b.norm() < 1e-6 {
        // Thrust horizontal along the heading: pick any perpendicular axis.
        y_b = Vector3::new(0.0, 1.0, 0.0);
    }
    let y_b = y_b.normalize();
    let x_b = y_b.cross(z_b).normalize();
    let m = Matrix3::from_columns(&[x_b, y_b, *z_b]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// Heading (rad) of an attitude: the yaw of its x axis.
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let x = q.transform_vector(&Vector3::x());
    x.y.atan2(x.x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::{ModelKind, Quadcopter};

    /// Closed loop: hover at 10 m, start from an attitude/position offset, hold.
    fn fly(
        preset: &str,
        att0: UnitQuaternion<f64>,
        offset: Vector3<f64>,
        seconds: f64,
    ) -> Vec<State> {
        let p = Preset::builtin(preset).unwrap();
        let params = ParamStore::new(&preset_tuning(&p));
        let g = Gains::from_params(&params);
        let quad = Quadcopter::new(p.clone(), ModelKind::RigidBody);
        let mut s = State::hovering(&p, Vector3::new(0.0, 0.0, -10.0) + offset, 0.0);
        s.att = att0;
        let mut c = Controller::new(&p);
        let sp = Setpoint::hold(Vector3::new(0.0, 0.0, -10.0), 0.0, &g);
        let dt = 0.001;
        let mut out = Vec::new();
        for i in 0..(seconds / dt) as usize {
            let o = c.update(&s, &sp, &g, dt);
            quad.step(&mut s, &o.cmd, dt);
            if i % 100 == 0 {
                out.push(s);
            }
        }
        out
    }

    #[test]
    fn positive_torque_request_turns_the_body_the_positive_way() {
        let p = Preset::builtin("px4_quad").unwrap();
        let quad = Quadcopter::new(p.clone(), ModelKind::RigidBody);
        let c = Controller::new(&p);
        let w = p.hover_rotor_speed_rad_s();
        let hover_n = 4.0 * p.thrust_coef * w * w;
        for axis in 0..3 {
            let mut tau = Vector3::zeros();
            tau[axis] = 0.2;
            let cmd = c.allocate(hover_n, &tau);
            let mut s = State::hovering(&p, Vector3::new(0.0, 0.0, -10.0), 0.0);
            for _ in 0..100 {
                quad.step(&mut s, &cmd, 0.001);
            }
            assert!(
                s.omega_frd_rad_s[axis] > 0.05,
                "axis {axis}: {:?}",
                s.omega_frd_rad_s
            );
        }
    }

    #[test]
    fn attitude_offsets_settle_and_position_is_held() {
        for preset in ["px4_quad", "crazyflie"] {
            for q in [
                UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, -0.3, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
            ] {
                let tr = fly(preset, q, Vector3::new(1.0, -1.0, 0.5), 8.0);
                let last = tr.last().unwrap();
                let (r, p, y) = last.euler_rpy_rad();
                assert!(
                    r.abs() < 0.02 && p.abs() < 0.02 && y.abs() < 0.05,
                    "{preset}: {r} {p} {y}"
                );
                let e = last.pos_ned_m - Vector3::new(0.0, 0.0, -10.0);
                assert!(e.norm() < 0.1, "{preset}: position error {e:?}");
                // Never tipped over on the way.
                for s in &tr {
                    let (r, p, _) = s.euler_rpy_rad();
                    assert!(r.abs() < 0.8 && p.abs() < 0.8, "{preset}: tilt {r} {p}");
                }
            }
        }
    }
}
