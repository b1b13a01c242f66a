//! The hover task: hold a point (the L2F hover task, with its reward, `reward::hover_step`),
//! from a random initial state; the episode ends after `episode_s` (a truncation) or at a
//! crash.

use super::{Moved, Task, Verdict, crashed, random_tilt, uniform3};
use crate::env::reward;
use crate::env::vec_env::{Agent, Ctx};
use autopilot::contract::GateView;
use nalgebra::Vector3;
use sitl::physics::State;

/// Hover: altitude of the target point, m (the L2F hover target is the origin of a world
/// without ground; ours has a ground plane, so the target is lifted clear of it).
pub const HOVER_ALTITUDE_M: f64 = 2.0;
/// Hover success: within this distance of the target at the end of the episode, m.
pub const HOVER_SUCCESS_POS_M: f64 = 0.1;
/// Hover success: slower than this at the end of the episode, m/s.
pub const HOVER_SUCCESS_SPEED_M_S: f64 = 0.2;

/// Hold the point `HOVER_ALTITUDE_M` above the origin.
pub struct HoverTask;

impl Task for HoverTask {
    fn reset(&self, ctx: &Ctx, a: &mut Agent, _failed: bool) {
        let preset = ctx.quads[a.variant].preset();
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
        a.prev_dist_m = (a.target - a.state.pos_ned_m).norm();
    }

    fn step(&self, ctx: &Ctx, a: &mut Agent, m: &Moved) -> Verdict {
        let s = &a.state;
        let mut v = Verdict::default();
        let err = (m.p1 - a.target).norm();
        v.crash = crashed(&m.contact) || err > ctx.cfg.task.hover_bound_m;
        if v.crash {
            v.r = reward::HOVER_CRASH;
            v.done = true;
        } else {
            let r_zz = s.att.transform_vector(&Vector3::z()).z;
            v.r = reward::hover_step(err, s.vel_ned_m_s.norm(), r_zz, m.rate, m.da);
            if a.t_s >= ctx.cfg.task.episode_s - 1e-9 {
                v.done = true;
                v.truncated = true;
                v.success =
                    err < HOVER_SUCCESS_POS_M && s.vel_ned_m_s.norm() < HOVER_SUCCESS_SPEED_M_S;
            }
        }
        v
    }

    fn targets(&self, _ctx: &Ctx, a: &Agent) -> (GateView, GateView) {
        let t = GateView::point([a.target.x, a.target.y, a.target.z], 0.0);
        (t, t)
    }

    fn left(&self, ctx: &Ctx, a: &Agent) -> (f64, f64) {
        (1.0 - a.t_s / ctx.cfg.task.episode_s, 0.0)
    }
}
