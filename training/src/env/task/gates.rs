//! The gates task: the seed paper's ordered checkpoints of a `mission` course (sec. 3.2 and
//! 4.2): tau_max per checkpoint, a crash or a timeout ends the attempt with the maximum
//! penalty, and training restarts from a random checkpoint. The reward is the paper's
//! (eqs. 14-19) or the shaped one (`reward::shaped_step`, progress to the gate).

use super::{Moved, Task, Verdict, crashed, random_tilt, uniform3};
use crate::config::RewardKind;
use crate::env::course::Course;
use crate::env::events::GateEvent;
use crate::env::reward::{self, Attempt, Outcome};
use crate::env::vec_env::{Agent, Ctx, ResetMode};
use autopilot::contract::GateView;
use mission::Crossing;
use mission::angle::wrap_pi;
use nalgebra::{UnitQuaternion, Vector3};
use sitl::physics::{Preset, State};

/// Gates: an agent farther than this from its current gate has left the course (a crash).
pub const COURSE_BOUND_M: f64 = 60.0;

/// Fly the course's gates in order.
pub struct GatesTask;

impl Task for GatesTask {
    fn reset(&self, ctx: &Ctx, a: &mut Agent, failed: bool) {
        let preset = ctx.quads[a.variant].preset();
        if ctx.mode == ResetMode::Train && ctx.cfg.task.resample_missions {
            a.course = a.rng.below(ctx.courses.len());
        }
        let (start, random_checkpoint) = start_gate(ctx, a, failed);
        a.first_episode = false;
        let (mut pos, mut yaw) = ctx.courses[a.course].start_pose(start);
        let spread = ctx.cfg.task.start_spread_m;
        if ctx.mode == ResetMode::Train && start == 0 && spread > 0.0 {
            spread_start(ctx, a, preset, &mut pos, &mut yaw);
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
            missed_start(ctx, a, start, &mut s);
        }
        a.state = s;
        a.gate = start;
        a.start_gate = start;
        a.target = ctx.courses[a.course].centre(start);
        a.prev_dist_m = to_go(
            &ctx.courses[a.course],
            a.gate,
            &a.state.pos_ned_m,
            ctx.cfg.reward.approach_m,
            ctx.cfg.reward.around_frame_m,
        );
    }

    fn step(&self, ctx: &Ctx, a: &mut Agent, m: &Moved) -> Verdict {
        let rcfg = &ctx.cfg.reward;
        let course = &ctx.courses[a.course];
        let mut v = Verdict::default();
        let dpsi = heading_deviation(&a.state, &a.target);
        a.attempt.advance(ctx.dt_ctrl_s, rcfg.alpha_ppsi, dpsi);
        let shaped = rcfg.kind == RewardKind::Shaped;
        let dist = (a.target - m.p1).norm();
        let go = to_go(course, a.gate, &m.p1, rcfg.approach_m, rcfg.around_frame_m);
        if shaped {
            progress_reward(ctx, a, go, m, &mut v.r);
        }
        a.prev_dist_m = go;
        let crossing = if m.finite {
            course.crossing(a.gate, &m.p0, &m.p1)
        } else {
            None
        };
        if let (Some(c), ResetMode::Eval) = (crossing, ctx.mode) {
            // Where the step met the plane (the true frame's axes).
            let g = &course.gates()[a.gate];
            let speed = a.state.vel_ned_m_s.norm();
            let event = GateEvent::crossing(g, a.gate, c, &m.p0, &m.p1, a.t_s, speed);
            a.events.push(event);
        }
        let missed = rcfg.miss_radius_m > 0.0
            && matches!(crossing, Some(Crossing::OutsideFrame | Crossing::WrongWay))
            && dist <= rcfg.miss_radius_m;
        // Besides the contacts: leaving the course, and the world's ground plane in the air
        // (the centre at or below it while not on the ground, as `Course::collides` counts it).
        v.crash = crashed(&m.contact)
            || dist > COURSE_BOUND_M + ctx.cfg.task.start_spread_m
            || course.below_ground(&m.p1);
        if missed && !rcfg.miss_ends_attempt && !v.crash {
            // A miss that does not end the attempt costs once; tau_max still applies,
            // from the miss on with `miss_restarts_clock`.
            v.r -= rcfg.fail_penalty;
            if rcfg.miss_restarts_clock {
                a.attempt = Attempt::default();
            }
        }
        if crossing == Some(Crossing::Passed) {
            pass(ctx, a, dpsi, &m.p1, &mut v);
        } else if v.crash {
            v.done = true;
        } else if missed && rcfg.miss_ends_attempt {
            v.missed = true;
            v.done = true;
        } else if a.attempt.elapsed_s > rcfg.tau_max_s {
            v.timeout = true;
            v.done = true;
        }
        if v.done && !v.success && ctx.mode == ResetMode::Eval && (v.crash || v.timeout) {
            let speed = a.state.vel_ned_m_s.norm();
            let event = GateEvent::attempt_ended(v.crash, a.gate, a.t_s, speed);
            a.events.push(event);
        }
        if v.done && !v.success {
            v.r += failure_reward(ctx, v.crash, a.attempt.elapsed_s);
        }
        v
    }

    fn targets(&self, ctx: &Ctx, a: &Agent) -> (GateView, GateView) {
        let n = ctx.courses[a.course].len();
        let g = a.gate.min(n - 1);
        (
            ctx.courses[a.course].view(g),
            ctx.courses[a.course].view((g + 1).min(n - 1)),
        )
    }

    fn left(&self, ctx: &Ctx, a: &Agent) -> (f64, f64) {
        let n = ctx.courses[a.course].len().max(1);
        (
            1.0 - a.attempt.elapsed_s / ctx.cfg.reward.tau_max_s,
            (n - a.gate.min(n)) as f64 / n as f64,
        )
    }
}

/// The checkpoint an episode starts before, and whether it was drawn at random (the paper's
/// rule in training: the first episode at the start, then a random checkpoint after a crash or
/// timeout, and after a success with probability `random_start_after_success`).
fn start_gate(ctx: &Ctx, a: &mut Agent, failed: bool) -> (usize, bool) {
    let n = ctx.courses[a.course].len();
    match ctx.mode {
        ResetMode::Eval => (0, false),
        ResetMode::Train => {
            if a.first_episode {
                (0, false)
            } else if failed || a.rng.uniform() < ctx.cfg.task.random_start_after_success {
                (a.rng.below(n), true)
            } else {
                (0, false)
            }
        }
    }
}

/// Moves a start at the mission's start anywhere within `start_spread_m`, facing any way.
fn spread_start(ctx: &Ctx, a: &mut Agent, preset: &Preset, pos: &mut Vector3<f64>, yaw: &mut f64) {
    // Uniform over the disc (radius sqrt(u) R); a draw inside a building or its
    // clearance is drawn again, up to 8 times, else the start stays unmoved.
    let spread = ctx.cfg.task.start_spread_m;
    let course = &ctx.courses[a.course];
    for _ in 0..8 {
        let r = &mut a.rng;
        let rad = spread * r.uniform().sqrt();
        let ang = r.range(-std::f64::consts::PI, std::f64::consts::PI);
        let p = *pos + Vector3::new(rad * ang.cos(), rad * ang.sin(), 0.0);
        let yaw_draw = r.range(-std::f64::consts::PI, std::f64::consts::PI);
        if !course.collides(&p, 2.0 * preset.collision_radius_m + 1.0) {
            *pos = p;
            *yaw = yaw_draw;
            break;
        }
    }
}

/// Puts the start just past gate `start`'s plane, as after a miss, still flying away (unless
/// that point is inside a building or near the ground).
fn missed_start(ctx: &Ctx, a: &mut Agent, start: usize, s: &mut State) {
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

/// The shaped reward's progress term (and its overspeed penalty) of a step that left `go` m
/// to go, added to `r` in that order.
fn progress_reward(ctx: &Ctx, a: &Agent, go: f64, m: &Moved, r: &mut f64) {
    let rcfg = &ctx.cfg.reward;
    let mut gained = a.prev_dist_m - go;
    if rcfg.progress_cap_m_s > 0.0 {
        gained = gained.min(rcfg.progress_cap_m_s * ctx.dt_ctrl_s);
    }
    *r += reward::shaped_step(rcfg, gained, m.rate * m.rate, m.da);
    if rcfg.overspeed_penalty > 0.0 && rcfg.progress_cap_m_s > 0.0 {
        let over = (a.state.vel_ned_m_s.norm() - rcfg.progress_cap_m_s).max(0.0);
        *r -= rcfg.overspeed_penalty * over * over;
    }
}

/// Gate `a.gate` passed at `p1`: its reward, and on to the next gate (or the mission is done).
fn pass(ctx: &Ctx, a: &mut Agent, dpsi: f64, p1: &Vector3<f64>, v: &mut Verdict) {
    let rcfg = &ctx.cfg.reward;
    let pass = reward::attempt_reward(
        rcfg,
        Outcome::Reached,
        a.attempt.elapsed_s,
        a.attempt.mean_dir_penalty(rcfg.alpha_ppsi, dpsi),
    );
    v.r += if rcfg.kind == RewardKind::Shaped {
        rcfg.gate_reward * pass
    } else {
        pass
    };
    a.gates += 1;
    a.gate += 1;
    a.attempt = Attempt::default();
    let course = &ctx.courses[a.course];
    if a.gate >= course.len() {
        v.done = true;
        v.success = true;
    } else {
        a.target = course.centre(a.gate);
        a.prev_dist_m = to_go(course, a.gate, p1, rcfg.approach_m, rcfg.around_frame_m);
    }
}

/// The reward of an attempt that ended in a crash (`crash`) or a timeout after `elapsed_s`.
fn failure_reward(ctx: &Ctx, crash: bool, elapsed_s: f64) -> f64 {
    let rcfg = &ctx.cfg.reward;
    let outcome = if crash {
        Outcome::Crash
    } else {
        Outcome::Timeout
    };
    let fail = reward::attempt_reward(rcfg, outcome, elapsed_s, 0.0);
    if rcfg.kind == RewardKind::Shaped {
        let penalty = if crash {
            rcfg.crash_penalty()
        } else {
            rcfg.fail_penalty
        };
        penalty * fail
    } else {
        fail
    }
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

/// Heading deviation Delta_psi of eq. 15: vehicle yaw minus the bearing of the gate centre,
/// in (-pi, pi] (`mission::angle`; eq. 15 squares it, so -pi and pi pay the same), and 0 for
/// a diverged state (so that its penalty stays finite, as it always has).
fn heading_deviation(state: &State, target: &Vector3<f64>) -> f64 {
    let d = target - state.pos_ned_m;
    if d.x.abs() + d.y.abs() < 1e-9 {
        return 0.0;
    }
    let dpsi = wrap_pi(yaw_of(&state.att) - d.y.atan2(d.x));
    if dpsi.is_finite() { dpsi } else { 0.0 }
}

/// The shaped reward's distance to go from `p` to gate `gate`: straight to its centre from in
/// front of its plane; from behind, via the point `approach_m` in front of the centre (the
/// way around), when `approach_m` > 0. With `around_m` > 0 as well, a way back to that point
/// that would cross the frame (grown by `around_m` on each side) goes around it instead: past
/// the nearest of its edges, `around_m` outside the frame (the bottom edge only where that
/// point is more than 1 m above the ground). The shortest of those ways is taken, so the
/// distance is continuous where the straight way just clears the grown frame.
pub(crate) fn to_go(
    course: &Course,
    gate: usize,
    p: &Vector3<f64>,
    approach_m: f64,
    around_m: f64,
) -> f64 {
    let g = &course.gates()[gate];
    if approach_m > 0.0 {
        let n = g.normal();
        let behind = (p - g.center_ned_m).dot(&n);
        if behind > 0.0 {
            let a = g.center_ned_m - approach_m * n;
            let straight = (p - a).norm() + approach_m;
            if around_m > 0.0 {
                return around_frame(g, p, &a, behind, approach_m, around_m).unwrap_or(straight);
            }
            return straight;
        }
    }
    (g.center_ned_m - p).norm()
}

/// [`to_go`] from `p`, `behind` m past gate `g`'s plane, to the approach point `a` (`approach_m`
/// in front of the centre) around the frame grown by `around_m`: None when the straight way
/// clears the grown frame.
fn around_frame(
    g: &mission::Gate,
    p: &Vector3<f64>,
    a: &Vector3<f64>,
    behind: f64,
    approach_m: f64,
    around_m: f64,
) -> Option<f64> {
    // Where the straight way p -> a meets the plane, in the frame's axes.
    let t = behind / (behind + approach_m);
    let x = p + t * (a - p) - g.center_ned_m;
    let (right, down) = (g.right(), g.down());
    let (lat, vert) = (x.dot(&right), x.dot(&down));
    let (hw, hh) = (g.width_m / 2.0 + around_m, g.height_m / 2.0 + around_m);
    if !(lat.abs() < hw && vert.abs() < hh) {
        return None;
    }
    let via = |s: Vector3<f64>| (p - s).norm() + (s - a).norm() + approach_m;
    let c = g.center_ned_m;
    let mut best = via(c - hw * right + vert * down)
        .min(via(c + hw * right + vert * down))
        .min(via(c + lat * right - hh * down));
    let bottom = c + lat * right + hh * down;
    if -bottom.z > 1.0 {
        best = best.min(via(bottom));
    }
    Some(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::reward::direction_penalty;

    #[test]
    fn the_heading_deviation_is_wrapped_and_finite() {
        // Facing north with the gate due south: exactly half a turn off, which wraps to pi,
        // and eq. 15 pays the same for -pi.
        let s = State::landed(Vector3::zeros(), 0.0);
        let behind = Vector3::new(-5.0, 0.0, 0.0);
        assert_eq!(heading_deviation(&s, &behind), std::f64::consts::PI);
        let a = std::f64::consts::FRAC_PI_2;
        let pi = std::f64::consts::PI;
        assert_eq!(direction_penalty(a, pi), direction_penalty(a, -pi));
        // A diverged state reads as no deviation.
        let mut bad = s;
        bad.pos_ned_m.x = f64::NAN;
        assert_eq!(heading_deviation(&bad, &behind), 0.0);
    }
}
