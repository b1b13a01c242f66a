//! What the vehicle says it is (issue 17's handshake): the airframe description of
//! `policy_wire::airframe` built from a preset, served as read-only parameters
//! ([`super::params`]) and written by the trainer into the model's metadata, so that both come
//! from one function.
//!
//! The description is the *nominal* preset's (`Config.preset`): a physics perturbation (a
//! heavier payload, weaker motors) changes how the vehicle flies, not what it is, exactly as a
//! real x500 with a camera on it is still airframe 4001 with PX4's x500 parameters.

use policy_wire::airframe::{AIRFRAME_CRAZYFLIE21, AIRFRAME_GZ_X500, Airframe};

use crate::physics::Preset;

use super::params::{DEFS, Param, index_of};

/// PX4's airframe id (`SYS_AUTOSTART`) of a preset: the built-in presets' PX4 airframes,
/// 0 ("none", as PX4 reads SYS_AUTOSTART 0) for any other preset file.
/// - `px4_quad`: 4001, `ROMFS/px4fmu_common/init.d-posix/airframes/4001_gz_x500` (the Gazebo
///   x500 the preset is taken from);
/// - `crazyflie`: 4901, `ROMFS/px4fmu_common/init.d/airframes/4901_crazyflie21` (PX4's
///   Crazyflie 2.1 airframe; PX4 has no SITL airframe for it).
pub fn airframe_id(preset_name: &str) -> i32 {
    match preset_name {
        "px4_quad" => AIRFRAME_GZ_X500,
        "crazyflie" => AIRFRAME_CRAZYFLIE21,
        _ => 0,
    }
}

/// The description of `preset`, in the units and meanings of PX4's parameters
/// (`src/modules/simulation/simulator_sih/sih_params.c`):
/// - `SIH_T_MAX`, "the maximum force delivered by one propeller when the motor is running at
///   full speed": k_f w_max^2; `SIH_Q_MAX` likewise k_m w_max^2;
/// - `SIH_L_ROLL`, "half the distance between the left and right motors": the rotors' mean
///   |y|; `SIH_L_PITCH` the mean |x| (front and rear);
/// - `SIH_T_TAU`: the spin-up time constant (SIH has one; the x500's spin-down 0.025 s has no
///   PX4 parameter);
/// - `SIM_GZ_EC_MIN/MAX1..4`: the rotor speeds at command 0 and 1, the same for every motor.
pub fn describe(preset: &Preset) -> Airframe {
    let w_max = preset.rotor_speed_max_rad_s;
    let mean_abs = |axis: usize| {
        preset
            .rotor_pos_frd_m
            .iter()
            .map(|r| r[axis].abs())
            .sum::<f64>()
            / 4.0
    };
    Airframe {
        airframe_id: airframe_id(&preset.name),
        mass_kg: preset.mass_kg,
        inertia_kg_m2: preset.inertia_kg_m2,
        rotor_thrust_max_n: preset.thrust_coef * w_max * w_max,
        rotor_torque_max_nm: preset.torque_coef * w_max * w_max,
        arm_roll_m: mean_abs(1),
        arm_pitch_m: mean_abs(0),
        motor_time_constant_s: preset.motor_time_constant_s,
        rotor_speed_min_rad_s: [preset.rotor_speed_min_rad_s; 4],
        rotor_speed_max_rad_s: [w_max; 4],
    }
}

/// The parameter overrides that make the vehicle's parameters say `preset` (every parameter
/// of `policy_wire::airframe::PARAMS` is in the table; values are clamped into the table's
/// ranges, which a validated preset is always inside).
pub fn param_overrides(preset: &Preset) -> Vec<(Param, f32)> {
    describe(preset)
        .to_params()
        .into_iter()
        .filter_map(|(name, v)| {
            let i = index_of(name)?;
            let d = &DEFS[i];
            Some((Param::ALL[i], v.clamp(d.min, d.max) as f32))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::params::ParamStore;
    use policy_wire::airframe::PARAMS;

    fn served(preset: &str) -> ParamStore {
        let p = Preset::builtin(preset).unwrap();
        ParamStore::new(&crate::vehicle::controller::preset_tuning(&p))
    }

    fn close(found: f32, want: f64, what: &str) {
        assert!(
            (f64::from(found) - want).abs() <= 1e-6 * want.abs().max(1e-9),
            "{what}: {found} != {want}"
        );
    }

    /// The values for both presets, from their TOML (the sources are cited there):
    /// px4_quad: 2.0643 kg, J = (0.023891, 0.023891, 0.044), k_f 8.54858e-6, k_m 1.367773e-7,
    /// rotors at |x| = |y| = 0.174 m, tau 0.0125 s, 150..1000 rad/s: T_MAX = 8.54858 N,
    /// Q_MAX = 0.1367773 N m. crazyflie: 0.027 kg, J = (3.85e-6, 3.85e-6, 5.9675e-6),
    /// k_f 2.881574e-8, k_m 1.71873e-10, |x| = |y| = 0.028 m, tau 0.15 s, 0..2272.63 rad/s:
    /// T_MAX = 2.881574e-8 * 2272.63^2 = 0.148829 N (0.0607 kg-force: 2.25 : 1 thrust to
    /// weight for four), Q_MAX = 8.877e-4 N m, EC_MAX 2273 (whole rad/s).
    #[test]
    fn both_presets_describe_themselves_with_px4_parameters() {
        let x = served("px4_quad");
        assert_eq!(x.i(Param::SYS_AUTOSTART), 4001);
        close(x.f(Param::SIH_MASS), 2.0643, "x500 mass");
        close(x.f(Param::SIH_IXX), 0.023891, "x500 Jxx");
        close(x.f(Param::SIH_IYY), 0.023891, "x500 Jyy");
        close(x.f(Param::SIH_IZZ), 0.044, "x500 Jzz");
        close(x.f(Param::SIH_T_MAX), 8.54858, "x500 T_MAX");
        close(x.f(Param::SIH_Q_MAX), 0.1367773, "x500 Q_MAX");
        close(x.f(Param::SIH_L_ROLL), 0.174, "x500 L_ROLL");
        close(x.f(Param::SIH_L_PITCH), 0.174, "x500 L_PITCH");
        close(x.f(Param::SIH_T_TAU), 0.0125, "x500 tau");
        assert_eq!(x.i(Param::SIH_VEHICLE_TYPE), 0);
        for p in [
            Param::SIM_GZ_EC_MIN1,
            Param::SIM_GZ_EC_MIN2,
            Param::SIM_GZ_EC_MIN3,
            Param::SIM_GZ_EC_MIN4,
        ] {
            assert_eq!(x.i(p), 150, "{p:?}");
        }
        for p in [
            Param::SIM_GZ_EC_MAX1,
            Param::SIM_GZ_EC_MAX2,
            Param::SIM_GZ_EC_MAX3,
            Param::SIM_GZ_EC_MAX4,
        ] {
            assert_eq!(x.i(p), 1000, "{p:?}");
        }

        let c = served("crazyflie");
        assert_eq!(c.i(Param::SYS_AUTOSTART), 4901);
        close(c.f(Param::SIH_MASS), 0.027, "cf mass");
        close(c.f(Param::SIH_IXX), 3.85e-6, "cf Jxx");
        close(c.f(Param::SIH_IYY), 3.85e-6, "cf Jyy");
        close(c.f(Param::SIH_IZZ), 5.9675e-6, "cf Jzz");
        close(
            c.f(Param::SIH_T_MAX),
            2.881574e-8 * 2272.63 * 2272.63,
            "cf T_MAX",
        );
        assert!((c.f(Param::SIH_T_MAX) - 0.148829).abs() < 1e-5);
        close(
            c.f(Param::SIH_Q_MAX),
            1.718730e-10 * 2272.63 * 2272.63,
            "cf Q_MAX",
        );
        close(c.f(Param::SIH_L_ROLL), 0.028, "cf L_ROLL");
        close(c.f(Param::SIH_L_PITCH), 0.028, "cf L_PITCH");
        close(c.f(Param::SIH_T_TAU), 0.15, "cf tau");
        assert_eq!(c.i(Param::SIM_GZ_EC_MIN1), 0);
        assert_eq!(c.i(Param::SIM_GZ_EC_MAX4), 2273);
    }

    /// What the autopilot decodes from the served PARAM_VALUEs (int32 bytewise) is the
    /// description the trainer writes into the model, to the wire's precision.
    #[test]
    fn the_served_parameters_read_back_as_the_description() {
        for name in ["px4_quad", "crazyflie"] {
            let preset = Preset::builtin(name).unwrap();
            let store = served(name);
            let read = Airframe::from_params(|n| {
                let i = index_of(n)?;
                let v = store.param_value(i)?;
                Some(match v.param_type {
                    mavlink::dialects::common::MavParamType::MAV_PARAM_TYPE_INT32 => {
                        f64::from(crate::vehicle::params::wire_to_int(v.param_value))
                    }
                    _ => f64::from(v.param_value),
                })
            })
            .unwrap();
            let want = describe(&preset);
            assert_eq!(read.airframe_id, want.airframe_id);
            assert!((read.mass_kg - want.mass_kg).abs() < 1e-6 * want.mass_kg);
            assert_eq!(
                read.rotor_speed_max_rad_s,
                want.rotor_speed_max_rad_s.map(f64::round)
            );
            // Every parameter of the description is served with the type it is sent as.
            for (n, int) in PARAMS {
                let d = &DEFS[index_of(n).unwrap()];
                assert_eq!(
                    d.kind == crate::vehicle::params::ParamKind::Int32,
                    int,
                    "{n}"
                );
                assert!(d.read_only, "{n}");
            }
        }
    }

    /// A perturbed body (`--perturb`: mass x1.2, thrust x0.8, ...) flies differently but says
    /// the same airframe: the description is the nominal `Config.preset`'s.
    #[test]
    fn a_perturbed_vehicle_says_its_nominal_airframe() {
        use crate::physics::perturbation::ModelScale;
        let mut cfg = crate::vehicle::Config::new(
            1,
            Preset::builtin("px4_quad").unwrap(),
            mission::World::generate(mission::WorldKind::Open, 1),
            mission::PX4_SITL_HOME,
        );
        cfg.model_scale = ModelScale {
            mass: 1.2,
            inertia: 1.2,
            thrust: 0.8,
            torque: 0.8,
            motor_lag: 1.5,
        };
        let v = crate::vehicle::Vehicle::new(cfg);
        let nominal = served("px4_quad");
        for (n, _) in PARAMS {
            assert_eq!(v.params().get(n), nominal.get(n), "{n}");
        }
        close(v.params().f(Param::SIH_MASS), 2.0643, "nominal mass");
    }

    /// A written SIH_MASS would not change the physics: refused.
    #[test]
    fn the_description_is_written_once_and_cannot_be_set() {
        let mut p = served("crazyflie");
        let e = p.set("SIH_MASS", 2.0).unwrap_err();
        assert!(matches!(
            e,
            crate::vehicle::params::ParamError::ReadOnly { .. }
        ));
        assert!(e.to_string().contains("SIH_MASS"), "{e}");
        close(p.f(Param::SIH_MASS), 0.027, "unchanged");
        assert!(p.set("SYS_AUTOSTART", 4001.0).is_err());
        assert_eq!(airframe_id("my_quad.toml"), 0);
    }
}
