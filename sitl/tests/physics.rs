//! Laws the physics must keep, across modules: the paper's model and the rigid body agree
//! where they should, the batch is the single step, the ground holds, and a fixed run hashes to
//! a fixed value (rapier's golden-digest habit: any change of the numbers shows here).

use nalgebra::{UnitQuaternion, Vector3};
use sitl::physics::{ModelKind, Preset, Quadcopter, State, step_batch, step_batch_serial};

fn wobble(i: usize, hover: f64) -> [f64; 4] {
    wobble_amp(i, hover, 0.002)
}

/// Commands that roll, pitch and yaw a little around hover.
fn wobble_amp(i: usize, hover: f64, amp: f64) -> [f64; 4] {
    let t = i as f64 * 1e-3;
    let d = amp * (7.0 * t).sin();
    let e = amp * (5.0 * t).cos();
    [hover + d, hover + d, hover - d + e, hover - d - e]
}

#[test]
fn paper_and_rigid_body_models_agree_for_small_angles_over_one_second() {
    // The Crazyflie's inertia is ~1000 times smaller: a smaller wobble keeps its angles small.
    for (name, amp) in [("px4_quad", 0.002), ("crazyflie", 0.0004)] {
        let mut p = Preset::builtin(name).unwrap();
        // The paper has no drag: compare like with like.
        p.linear_drag = [0.0; 3];
        let rb = Quadcopter::new(p.clone(), ModelKind::RigidBody);
        let pm = Quadcopter::new(p.clone(), ModelKind::Paper);
        let start = State::hovering(&p, Vector3::new(0.0, 0.0, -10.0), 0.3);
        let (mut a, mut b) = (start, start);
        let hover = p.hover_command();
        for i in 0..1000 {
            let c = wobble_amp(i, hover, amp);
            rb.step(&mut a, &c, 1e-3);
            pm.step(&mut b, &c, 1e-3);
        }
        let (ra, pa, ya) = a.euler_rpy_rad();
        let (rbb, pb, yb) = b.euler_rpy_rad();
        assert!(
            ra.abs() < 0.2 && pa.abs() < 0.2,
            "{name}: angles stay small ({ra}, {pa})"
        );
        let dp = (a.pos_ned_m - b.pos_ned_m).norm();
        let dang = (ra - rbb).abs().max((pa - pb).abs()).max((ya - yb).abs());
        assert!(dp < 0.02, "{name}: positions differ by {dp} m");
        assert!(dang < 0.01, "{name}: attitudes differ by {dang} rad");
    }
}

#[test]
fn the_batch_is_the_single_step() {
    let p = Preset::builtin("crazyflie").unwrap();
    let q = Quadcopter::new(p.clone(), ModelKind::RigidBody);
    let n = 37;
    let mut single: Vec<State> = (0..n)
        .map(|i| State::hovering(&p, Vector3::new(i as f64, 0.0, -5.0), 0.1 * i as f64))
        .collect();
    let mut par = single.clone();
    let mut ser = single.clone();
    let hover = p.hover_command();
    for k in 0..200 {
        let cmds: Vec<[f64; 4]> = (0..n).map(|i| wobble(k + 13 * i, hover)).collect();
        for (s, c) in single.iter_mut().zip(&cmds) {
            q.step(s, c, 0.01);
        }
        step_batch(&q, &mut par, &cmds, 0.01);
        step_batch_serial(&q, &mut ser, &cmds, 0.01);
    }
    for i in 0..n {
        assert_eq!(single[i], par[i], "vehicle {i}: parallel batch differs");
        assert_eq!(single[i], ser[i], "vehicle {i}: serial batch differs");
    }
}

#[test]
fn a_dropped_vehicle_lands_on_the_ground_and_stays_there() {
    let p = Preset::builtin("px4_quad").unwrap();
    let q = Quadcopter::new(p.clone(), ModelKind::RigidBody);
    let mut s = State::hovering(&p, Vector3::new(0.0, 0.0, -1.0), 0.0);
    s.att = UnitQuaternion::from_euler_angles(0.05, -0.03, 0.0);
    for _ in 0..3000 {
        q.step(&mut s, &[0.0; 4], 1e-3);
        assert!(s.pos_ned_m.z <= 1e-9, "sank to z = {}", s.pos_ned_m.z);
    }
    assert!(s.on_ground);
    assert!(
        s.vel_ned_m_s.norm() < 1e-9,
        "still moving: {:?}",
        s.vel_ned_m_s
    );
    // Free fall from 1 m (motors spinning down): close to sqrt(2 g h) = 4.43 m/s.
    assert!(
        s.touchdown_speed_m_s > 3.5 && s.touchdown_speed_m_s < 4.5,
        "{}",
        s.touchdown_speed_m_s
    );
    // And it lifts off again with full thrust.
    for _ in 0..500 {
        q.step(&mut s, &[1.0; 4], 1e-3);
    }
    assert!(!s.on_ground && s.pos_ned_m.z < -0.1);
}

/// FNV-1a over the bits of every state of a fixed run.
fn digest(kind: ModelKind) -> u64 {
    let p = Preset::builtin("px4_quad").unwrap();
    let q = Quadcopter::new(p.clone(), kind);
    let mut s = State::hovering(&p, Vector3::new(1.0, 2.0, -3.0), 0.7);
    let hover = p.hover_command();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: f64| {
        for b in x.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for i in 0..2000 {
        q.step(&mut s, &wobble(i, hover), 1e-3);
        for v in [s.pos_ned_m, s.vel_ned_m_s, s.omega_frd_rad_s] {
            v.iter().for_each(|&x| eat(x));
        }
        s.att.coords.iter().for_each(|&x| eat(x));
        s.rotor_speed_rad_s.iter().for_each(|&x| eat(x));
    }
    h
}

#[test]
fn same_inputs_same_bits_and_a_golden_digest() {
    assert_eq!(digest(ModelKind::RigidBody), digest(ModelKind::RigidBody));
    assert_eq!(digest(ModelKind::Paper), digest(ModelKind::Paper));
    // The golden values: update them only for an intended change of the numbers, and say so.
    let rb = digest(ModelKind::RigidBody);
    let pm = digest(ModelKind::Paper);
    println!("digest rigid_body: {rb:#018x}, paper: {pm:#018x}");
    assert_eq!(
        rb, GOLDEN_RIGID_BODY,
        "rigid-body digest changed: {rb:#018x}"
    );
    assert_eq!(pm, GOLDEN_PAPER, "paper-model digest changed: {pm:#018x}");
}

const GOLDEN_RIGID_BODY: u64 = 0x9a8f_6491_9f2d_6f4b;
const GOLDEN_PAPER: u64 = 0xa0ea_3b19_b03f_eafd;

#[test]
fn a_fixed_step_is_bit_identical_to_the_plain_step() {
    let p = Preset::builtin("px4_quad").unwrap();
    let q = Quadcopter::new(p.clone(), ModelKind::RigidBody);
    let fixed = q.fixed_step(1e-3);
    let mut a = State::hovering(&p, Vector3::new(0.0, 0.0, -3.0), 0.2);
    let mut b = a;
    for i in 0..3000 {
        let c = wobble(i, p.hover_command());
        q.step(&mut a, &c, 1e-3);
        q.step_fixed(&mut b, &c, &fixed);
        assert_eq!(a, b, "step {i}");
    }
}
