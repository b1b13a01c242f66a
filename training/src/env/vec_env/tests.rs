//! The environment's tests: episode ends, gate passes and misses, the distance to go, starts.

use super::*;
use crate::env::task::gates::to_go;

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

fn fly_through_gate_0_in(cfg: &TrainConfig, lateral: f64, mode: ResetMode) -> (EpisodeEnd, f32) {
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
    assert!((to_go(course, 0, &(c - 3.0 * n), 4.0, 0.0) - 3.0).abs() < 1e-9);
    // 2 m behind: back to the point 4 m in front (6 m), then to the centre (4 m).
    let behind = c + 2.0 * n;
    assert!((to_go(course, 0, &behind, 4.0, 0.0) - 10.0).abs() < 1e-9);
    assert!((to_go(course, 0, &behind, 0.0, 0.0) - 2.0).abs() < 1e-9);
    // Going around (sideways, then forward of the plane) shortens it all the way, while
    // the straight distance first grows.
    let side = behind + 3.0 * g.right();
    assert!(to_go(course, 0, &side, 4.0, 0.0) < 10.0 + 3.0 + 1e-9);
    let front_side = c - 1.0 * n + 3.0 * g.right();
    assert!(to_go(course, 0, &front_side, 4.0, 0.0) < to_go(course, 0, &side, 4.0, 0.0));
}

#[test]
fn with_around_frame_the_way_back_from_behind_goes_past_an_edge_not_through_the_frame() {
    let cfg = shaped(10.0);
    let env = VecEnv::new(&cfg, 1, 3, ResetMode::Eval).unwrap();
    let course = &env.courses()[0];
    let g = course.gates()[0];
    let (c, n, r, d) = (g.center_ned_m, g.normal(), g.right(), g.down());
    let go = |p: &Vector3<f64>| to_go(course, 0, p, 4.0, 1.0);
    // In front of the plane the option changes nothing.
    let front = c - 3.0 * n + 0.5 * r;
    assert_eq!(go(&front), to_go(course, 0, &front, 4.0, 0.0));
    // 2 m behind, on the axis: the straight way back (10 m) would cross the frame; the way
    // around is longer, past the nearest edge 1 m outside the frame.
    let behind = c + 2.0 * n;
    let (hw, hh) = (g.width_m / 2.0 + 1.0, g.height_m / 2.0 + 1.0);
    let past = |s: Vector3<f64>| (behind - s).norm() + (s - (c - 4.0 * n)).norm() + 4.0;
    let mut expected = past(c + hw * r).min(past(c - hw * r)).min(past(c - hh * d));
    if -(c + hh * d).z > 1.0 {
        expected = expected.min(past(c + hh * d));
    }
    assert!(go(&behind) > 10.0 + 1.0, "{}", go(&behind));
    assert!((go(&behind) - expected).abs() < 1e-9);
    // Moving to the side or up (toward an edge) pays more than closing on the frame's centre.
    let closer = behind - 1.0 * n;
    assert!(go(&(behind + 1.0 * r)) < go(&behind));
    assert!(go(&(behind - 1.0 * d)) < go(&closer));
    // Where the straight way clears the grown frame, it is the straight way, and the
    // distance is continuous at the edge of the grown frame.
    let wide = c + 2.0 * n + (2.0 * hw + 1.0) * r;
    assert_eq!(go(&wide), to_go(course, 0, &wide, 4.0, 0.0));
    // The straight way from p = c + 2n + k r meets the plane at c + k (4/6) r: it clears the
    // grown frame (half-width hw) for k > 1.5 hw.
    let k = 1.5 * hw;
    let at = |k: f64| go(&(c + 2.0 * n + k * r));
    assert!((at(k - 1e-6) - at(k + 1e-6)).abs() < 1e-4);
    // Finite for a point far behind and off to the side.
    assert!(go(&(c + 50.0 * n - 30.0 * d)).is_finite());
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

#[test]
fn the_link_quantises_as_the_wire_does_and_only_that_much() {
    let v = VehicleView {
        pos_ned_m: [12.345_678, -3.210_987, -5.432_1],
        vel_ned_m_s: [4.321_9, -0.123_4, 0.777_7],
        q_wxyz: [0.9, 0.1, -0.2, 0.3],
        omega_frd_rad_s: [0.123_456_789, -1.0, 2.5],
    };
    let w = through_the_link(&v);
    for i in 0..3 {
        // Position: 0.5 mm down, half a degE7 step (<= 5.6 mm) north and east; velocity
        // 0.5 cm/s (policy_wire::state's documented quantisation).
        assert!((w.pos_ned_m[i] - v.pos_ned_m[i]).abs() <= 6e-3, "{w:?}");
        assert!(
            (w.vel_ned_m_s[i] - v.vel_ned_m_s[i]).abs() <= 5e-3 + 1e-12,
            "{w:?}"
        );
        assert_eq!(w.omega_frd_rad_s[i], f64::from(v.omega_frd_rad_s[i] as f32));
    }
    assert_ne!(w.pos_ned_m, v.pos_ned_m);
    // The link's image is a fixed point: sending it again changes nothing.
    let again = through_the_link(&w);
    assert_eq!(again.pos_ned_m, w.pos_ned_m);
    assert_eq!(again.vel_ned_m_s, w.vel_ned_m_s);
}

#[test]
fn quantised_observations_differ_from_exact_ones_and_the_default_is_exact() {
    let mut cfg = shaped(10.0);
    assert!(!cfg.task.obs_wire_quantised);
    let mut exact = VecEnv::new(&cfg, 1, 3, ResetMode::Eval).unwrap();
    cfg.task.obs_wire_quantised = true;
    let mut quant = VecEnv::new(&cfg, 1, 3, ResetMode::Eval).unwrap();
    let act = [exact.hover_action(); ACT_DIM];
    for _ in 0..50 {
        exact.step(&act);
        quant.step(&act);
    }
    let (a, b) = (exact.obs.clone(), quant.obs.clone());
    assert_ne!(a, b);
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 0.05, "largest difference {worst}");
}

#[test]
fn a_stacked_input_is_the_last_observations_oldest_first_and_a_reset_fills_it() {
    // The robust config: observation noise and domain draws, so that the two environments agree
    // only if the stack consumes no random numbers of its own.
    let p =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/gates_urban_robust.toml");
    let one = TrainConfig::from_file(&p).expect("shipped config");
    let mut three = one.clone();
    three.task.obs_stack = 3;
    let n = 4;
    let mut e1 = VecEnv::new(&one, n, 5, ResetMode::Train).unwrap();
    let mut e3 = VecEnv::new(&three, n, 5, ResetMode::Train).unwrap();
    assert_eq!((e1.obs_dim(), e3.obs_dim()), (OBS_DIM, 3 * OBS_DIM));
    let row = |e: &VecEnv, i: usize| e.obs[i * e.obs_dim()..(i + 1) * e.obs_dim()].to_vec();
    // Frames of agent i's stacked row, oldest first.
    let frames = |e: &VecEnv, i: usize| -> Vec<Vec<f32>> {
        row(e, i).chunks(OBS_DIM).map(<[f32]>::to_vec).collect()
    };
    for i in 0..n {
        assert!(
            frames(&e3, i).iter().all(|f| *f == row(&e1, i)),
            "a start fills"
        );
    }
    // history[i]: agent i's observations since its episode began, newest last.
    let mut history: Vec<Vec<Vec<f32>>> = (0..n).map(|i| vec![row(&e1, i)]).collect();
    let mut rng = Pcg64::new(11, 0);
    let mut resets = 0;
    for _ in 0..400 {
        // Strong random actions: crashes, and so resets, within the run.
        let act: Vec<f32> = (0..n * ACT_DIM)
            .map(|_| rng.range(-1.0, 1.0) as f32)
            .collect();
        e1.step(&act);
        e3.step(&act);
        assert_eq!(e1.reward, e3.reward);
        assert_eq!(e1.done, e3.done);
        assert_eq!(
            e1.cobs, e3.cobs,
            "the critic sees the newest observation only"
        );
        for (i, h) in history.iter_mut().enumerate() {
            if e1.done[i] {
                h.clear();
                resets += 1;
            }
            h.push(row(&e1, i));
            // The last 3; fewer since the start: the first observation fills the older frames.
            let mut want = vec![h[0].clone(); 3usize.saturating_sub(h.len())];
            want.extend(h[h.len().saturating_sub(3)..].iter().cloned());
            assert_eq!(frames(&e3, i), want, "agent {i}");
        }
    }
    assert!(resets > 0, "the run must cross a reset");
}
