//! Vehicle presets: the physical parameters of one quadcopter, read from TOML files whose
//! comments cite the source of every number (`sitl/presets/*.toml`).
//!
//! Conventions (binding for every preset):
//! - Rotor positions are in the body FRD frame (x forward, y right, z down), metres, relative to
//!   the centre of mass, listed in PX4 quad-X motor order: motor 1 front right, 2 rear left,
//!   3 front left, 4 rear right (PX4 `x500_base/model.sdf`, rotor_0..rotor_3).
//! - `rotor_spin[i]` is +1 for a propeller turning counter-clockwise seen from above (PX4/Gazebo
//!   `turningDirection` "ccw") and -1 for clockwise. The drag (reaction) torque a CCW propeller
//!   puts on the body is clockwise seen from above, i.e. +z in FRD: tau_z,i = rotor_spin[i] * k_m w_i^2.
//! - Rotor speeds are in rad/s, thrust k_f w^2 (N), drag torque k_m w^2 (N m).

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Standard gravity (m/s^2): CGPM 1901 conventional value, also PX4's `CONSTANTS_ONE_G`
/// (`src/lib/geo/geo.h`).
pub const GRAVITY_M_S2: f64 = 9.80665;

/// Names of the presets compiled into the binary (the files of `sitl/presets/`).
pub const BUILTIN_PRESETS: [&str; 2] = ["px4_quad", "crazyflie"];

/// The default preset of `sitl`: the PX4 reference quad (Gazebo x500).
pub const DEFAULT_PRESET: &str = "px4_quad";

const PX4_QUAD_TOML: &str = include_str!("../../presets/px4_quad.toml");
const CRAZYFLIE_TOML: &str = include_str!("../../presets/crazyflie.toml");

/// Physical parameters of one quadcopter. See the module documentation for frames and signs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    /// Preset name (e.g. "px4_quad").
    pub name: String,
    /// Total mass (kg).
    pub mass_kg: f64,
    /// Principal moments of inertia about the body FRD axes, [Jxx, Jyy, Jzz] (kg m^2).
    pub inertia_kg_m2: [f64; 3],
    /// Distance from the centre of mass to each rotor axis in the x-y plane (m).
    pub arm_length_m: f64,
    /// Rotor hub positions, body FRD (m), PX4 motor order.
    pub rotor_pos_frd_m: [[f64; 3]; 4],
    /// +1 = counter-clockwise seen from above, -1 = clockwise, PX4 motor order.
    pub rotor_spin: [f64; 4],
    /// Thrust coefficient k_f: thrust = k_f w^2 (N / (rad/s)^2).
    pub thrust_coef: f64,
    /// Drag torque coefficient k_m: torque = k_m w^2 (N m / (rad/s)^2).
    pub torque_coef: f64,
    /// First-order motor time constant when spinning up (s).
    pub motor_time_constant_s: f64,
    /// First-order motor time constant when spinning down (s); equal to the spin-up constant
    /// when the source gives only one.
    #[serde(default)]
    pub motor_time_constant_down_s: Option<f64>,
    /// Rotor speed at command 0 of an armed vehicle (rad/s).
    pub rotor_speed_min_rad_s: f64,
    /// Rotor speed at command 1 (rad/s).
    pub rotor_speed_max_rad_s: f64,
    /// Linear aerodynamic drag per axis in the body frame, F = -d * v_body (N per m/s).
    pub linear_drag: [f64; 3],
    /// Radius of the sphere used for collisions with obstacles and gates (m).
    pub collision_radius_m: f64,
    /// Battery cells in series (for the flight controller's battery model).
    pub battery_cells: u32,
    /// Battery capacity (mAh).
    pub battery_capacity_mah: f64,
}

/// Why a preset could not be loaded. Every variant names where the preset came from.
#[derive(Debug, thiserror::Error)]
pub enum PresetError {
    /// Not a built-in name and no such file.
    #[error(
        "unknown preset `{name}`: not a built-in ({builtins}) and not a readable file: {source}"
    )]
    Unknown {
        name: String,
        builtins: String,
        #[source]
        source: std::io::Error,
    },
    /// The file could not be read.
    #[error("{}: cannot read preset: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML, a missing or unknown field, or a value of the wrong type.
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    /// A field has a value outside its physical range.
    #[error("{origin}: field `{field}`: {reason}")]
    Invalid {
        origin: String,
        field: &'static str,
        reason: String,
    },
}

impl Preset {
    /// One of the compiled-in presets: "px4_quad" or "crazyflie".
    pub fn builtin(name: &str) -> Result<Preset, PresetError> {
        let text = match name {
            "px4_quad" => PX4_QUAD_TOML,
            "crazyflie" => CRAZYFLIE_TOML,
            _ => {
                return Err(PresetError::Unknown {
                    name: name.to_owned(),
                    builtins: BUILTIN_PRESETS.join(", "),
                    source: std::io::Error::new(std::io::ErrorKind::NotFound, "not built in"),
                });
            }
        };
        Preset::from_toml_str(text, &format!("built-in preset `{name}`"))
    }

    /// Parses and validates a preset. `origin` (a file name) prefixes every error message.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Preset, PresetError> {
        let preset: Preset = toml::from_str(text).map_err(|e| PresetError::Parse {
            origin: origin.to_owned(),
            message: e.to_string().trim_end().replace('\n', " | "),
        })?;
        preset.validate(origin)?;
        Ok(preset)
    }

    /// Reads and validates a preset file.
    pub fn from_file(path: &Path) -> Result<Preset, PresetError> {
        let text = std::fs::read_to_string(path).map_err(|source| PresetError::Io {
            path: path.to_owned(),
            source,
        })?;
        Preset::from_toml_str(&text, &path.display().to_string())
    }

    /// A built-in name, or else a path to a TOML file.
    pub fn load(name_or_path: &str) -> Result<Preset, PresetError> {
        if BUILTIN_PRESETS.contains(&name_or_path) {
            return Preset::builtin(name_or_path);
        }
        let path = Path::new(name_or_path);
        match std::fs::read_to_string(path) {
            Ok(text) => Preset::from_toml_str(&text, &path.display().to_string()),
            Err(source) if source.kind() == std::io::ErrorKind::NotFound => {
                Err(PresetError::Unknown {
                    name: name_or_path.to_owned(),
                    builtins: BUILTIN_PRESETS.join(", "),
                    source,
                })
            }
            Err(source) => Err(PresetError::Io {
                path: path.to_owned(),
                source,
            }),
        }
    }

    /// Rotor speed at which the four rotors together carry the weight: w = sqrt(m g / (4 k_f)).
    pub fn hover_rotor_speed_rad_s(&self) -> f64 {
        (self.mass_kg * GRAVITY_M_S2 / (4.0 * self.thrust_coef)).sqrt()
    }

    /// The normalised motor command in [0, 1] that holds `hover_rotor_speed_rad_s`
    /// (inverse of [`crate::physics::command_to_rotor_speed`]).
    pub fn hover_command(&self) -> f64 {
        crate::physics::rotor_speed_to_command(self.hover_rotor_speed_rad_s(), self)
    }

    /// Spin-down time constant (s).
    pub fn motor_time_constant_down(&self) -> f64 {
        self.motor_time_constant_down_s
            .unwrap_or(self.motor_time_constant_s)
    }

    /// Largest total thrust (N), all rotors at `rotor_speed_max_rad_s`.
    pub fn max_thrust_n(&self) -> f64 {
        4.0 * self.thrust_coef * self.rotor_speed_max_rad_s * self.rotor_speed_max_rad_s
    }

    /// Thrust-to-weight ratio at full command.
    pub fn thrust_to_weight(&self) -> f64 {
        self.max_thrust_n() / (self.mass_kg * GRAVITY_M_S2)
    }

    /// Every check of a loaded preset, in order; the first failure names its field.
    fn validate(&self, origin: &str) -> Result<(), PresetError> {
        self.validate_body(origin)?;
        self.validate_motors(origin)?;
        self.validate_drag_and_battery(origin)?;
        self.validate_rotor_layout(origin)?;
        self.validate_lift(origin)
    }

    /// Name, mass, inertia (a rigid body's) and arm length.
    fn validate_body(&self, origin: &str) -> Result<(), PresetError> {
        if self.name.trim().is_empty() {
            return invalid(origin, "name", "must not be empty".into());
        }
        positive(origin, "mass_kg", self.mass_kg)?;
        for j in self.inertia_kg_m2 {
            positive(origin, "inertia_kg_m2", j)?;
        }
        // Principal moments of a rigid body obey the triangle inequality (J_a + J_b >= J_c).
        let [jx, jy, jz] = self.inertia_kg_m2;
        if jx + jy < jz * (1.0 - 1e-9) || jx + jz < jy * (1.0 - 1e-9) || jy + jz < jx * (1.0 - 1e-9)
        {
            return invalid(
                origin,
                "inertia_kg_m2",
                format!(
                    "{:?} violates J_a + J_b >= J_c (not a rigid body)",
                    self.inertia_kg_m2
                ),
            );
        }
        positive(origin, "arm_length_m", self.arm_length_m)?;
        Ok(())
    }

    /// Rotor coefficients, motor lag and speed range.
    fn validate_motors(&self, origin: &str) -> Result<(), PresetError> {
        positive(origin, "thrust_coef", self.thrust_coef)?;
        positive(origin, "torque_coef", self.torque_coef)?;
        positive(origin, "motor_time_constant_s", self.motor_time_constant_s)?;
        if let Some(t) = self.motor_time_constant_down_s {
            positive(origin, "motor_time_constant_down_s", t)?;
        }
        positive(origin, "rotor_speed_max_rad_s", self.rotor_speed_max_rad_s)?;
        if !(self.rotor_speed_min_rad_s.is_finite()
            && self.rotor_speed_min_rad_s >= 0.0
            && self.rotor_speed_min_rad_s < self.rotor_speed_max_rad_s)
        {
            return invalid(
                origin,
                "rotor_speed_min_rad_s",
                format!(
                    "{} must be >= 0 and below rotor_speed_max_rad_s ({})",
                    self.rotor_speed_min_rad_s, self.rotor_speed_max_rad_s
                ),
            );
        }
        Ok(())
    }

    /// Drag, collision radius and battery.
    fn validate_drag_and_battery(&self, origin: &str) -> Result<(), PresetError> {
        for d in self.linear_drag {
            if !(d.is_finite() && d >= 0.0) {
                return invalid(
                    origin,
                    "linear_drag",
                    format!("{d} must be a finite number >= 0"),
                );
            }
        }
        positive(origin, "collision_radius_m", self.collision_radius_m)?;
        positive(origin, "battery_capacity_mah", self.battery_capacity_mah)?;
        if self.battery_cells == 0 {
            return invalid(origin, "battery_cells", "must be at least 1".into());
        }
        Ok(())
    }

    /// Spin directions and rotor positions (PX4 quad X).
    fn validate_rotor_layout(&self, origin: &str) -> Result<(), PresetError> {
        for (i, s) in self.rotor_spin.iter().enumerate() {
            if *s != 1.0 && *s != -1.0 {
                return invalid(
                    origin,
                    "rotor_spin",
                    format!("motor {}: {s} must be +1 (CCW) or -1 (CW)", i + 1),
                );
            }
        }
        if self.rotor_spin.iter().sum::<f64>() != 0.0 {
            return invalid(
                origin,
                "rotor_spin",
                "two rotors must turn each way, or yaw cannot be balanced".into(),
            );
        }
        for (i, p) in self.rotor_pos_frd_m.iter().enumerate() {
            if p.iter().any(|c| !c.is_finite()) {
                return invalid(
                    origin,
                    "rotor_pos_frd_m",
                    format!("motor {}: {p:?} is not finite", i + 1),
                );
            }
            let r = p[0].hypot(p[1]);
            if (r - self.arm_length_m).abs() > 0.02 * self.arm_length_m {
                return invalid(
                    origin,
                    "rotor_pos_frd_m",
                    format!(
                        "motor {}: distance {r:.4} m from the centre differs from arm_length_m {} by more than 2 %",
                        i + 1,
                        self.arm_length_m
                    ),
                );
            }
        }
        // PX4 quad-X order: 1 front right, 2 rear left, 3 front left, 4 rear right.
        let expected = [(1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0)];
        for (i, (p, (sx, sy))) in self.rotor_pos_frd_m.iter().zip(expected).enumerate() {
            if p[0].signum() != sx || p[1].signum() != sy {
                return invalid(
                    origin,
                    "rotor_pos_frd_m",
                    format!(
                        "motor {} at {p:?} is not where PX4 quad X puts it (1 front right, 2 rear left, 3 front left, 4 rear right; FRD)",
                        i + 1
                    ),
                );
            }
        }
        Ok(())
    }

    /// Full thrust lifts the vehicle and idle does not.
    fn validate_lift(&self, origin: &str) -> Result<(), PresetError> {
        if self.thrust_to_weight() <= 1.0 {
            return invalid(
                origin,
                "rotor_speed_max_rad_s",
                format!(
                    "full thrust {:.3} N does not lift the weight {:.3} N",
                    self.max_thrust_n(),
                    self.mass_kg * GRAVITY_M_S2
                ),
            );
        }
        if self.hover_rotor_speed_rad_s() <= self.rotor_speed_min_rad_s {
            return invalid(
                origin,
                "rotor_speed_min_rad_s",
                "the idle rotor speed already lifts the vehicle".into(),
            );
        }
        Ok(())
    }
}

/// A preset field's error.
fn invalid(origin: &str, field: &'static str, reason: String) -> Result<(), PresetError> {
    Err(PresetError::Invalid {
        origin: origin.to_owned(),
        field,
        reason,
    })
}

/// `v` must be a finite positive number.
fn positive(origin: &str, field: &'static str, v: f64) -> Result<(), PresetError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        invalid(origin, field, format!("{v} must be a finite number > 0"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load_and_hover_inside_the_rotor_range() {
        for name in BUILTIN_PRESETS {
            let p = Preset::builtin(name).unwrap();
            assert_eq!(p.name, name);
            let w = p.hover_rotor_speed_rad_s();
            assert!(
                w > p.rotor_speed_min_rad_s && w < p.rotor_speed_max_rad_s,
                "{name}: {w}"
            );
            let u = p.hover_command();
            assert!(u > 0.0 && u < 1.0, "{name}: {u}");
        }
    }

    #[test]
    fn px4_quad_hovers_near_the_gazebo_value() {
        // x500: sqrt(2.064 kg * g / (4 * 8.54858e-6)) = 769 rad/s.
        let p = Preset::builtin("px4_quad").unwrap();
        assert!((p.hover_rotor_speed_rad_s() - 769.4).abs() < 1.0);
    }

    #[test]
    fn crazyflie_hover_matches_l2f_relative_throttle() {
        // L2F crazy_flie.h: hovering throttle 14475.8 RPM = 0.667 of 21702 RPM.
        let p = Preset::builtin("crazyflie").unwrap();
        let rpm = p.hover_rotor_speed_rad_s() * 60.0 / (2.0 * std::f64::consts::PI);
        assert!((rpm - 14475.8).abs() < 15.0, "{rpm}");
    }

    #[test]
    fn unknown_name_is_an_error_naming_the_builtins() {
        let e = Preset::load("no_such_vehicle").unwrap_err().to_string();
        assert!(
            e.contains("no_such_vehicle") && e.contains("px4_quad"),
            "{e}"
        );
    }

    #[test]
    fn bad_value_names_the_origin_and_field() {
        let text = PX4_QUAD_TOML.replace("mass_kg = 2.0643", "mass_kg = -1.0");
        assert_ne!(text, PX4_QUAD_TOML);
        let e = Preset::from_toml_str(&text, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.toml") && e.contains("mass_kg"), "{e}");
    }

    #[test]
    fn missing_and_unknown_fields_are_named() {
        let missing: String = PX4_QUAD_TOML
            .lines()
            .filter(|l| !l.starts_with("thrust_coef"))
            .collect::<Vec<_>>()
            .join("\n");
        let e = Preset::from_toml_str(&missing, "m.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.toml") && e.contains("thrust_coef"), "{e}");
        let extra = format!("{PX4_QUAD_TOML}\nwingspan_m = 3.0\n");
        let e = Preset::from_toml_str(&extra, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("wingspan_m"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let text = PX4_QUAD_TOML.replace("battery_cells = 4", "battery_cells = \"four\"");
        let e = Preset::from_toml_str(&text, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.toml") && e.contains("battery_cells"), "{e}");
    }

    #[test]
    fn motor_order_is_checked() {
        let p = Preset::builtin("px4_quad").unwrap();
        let mut text = String::from(PX4_QUAD_TOML);
        let a = format!("{:?}", p.rotor_pos_frd_m[0]);
        assert!(text.contains("rotor_pos_frd_m"));
        // Swap motors 1 and 3 (front right and front left).
        let old = "[0.174, 0.174, -0.06],";
        let _ = a;
        assert!(
            text.contains(old),
            "preset layout changed; update this test"
        );
        text = text.replacen(old, "[0.174, -0.174, -0.06], #", 1);
        let e = Preset::from_toml_str(&text, "o.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("rotor_pos_frd_m") && e.contains("motor 1"),
            "{e}"
        );
    }

    #[test]
    fn from_file_names_the_path() {
        let dir = std::env::temp_dir().join(format!("sitl-preset-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("broken.toml");
        std::fs::write(&path, "name = \"x\"\nmass_kg = 1.0\n").unwrap();
        let e = Preset::from_file(&path).unwrap_err().to_string();
        assert!(e.contains("broken.toml"), "{e}");
        let e = Preset::load(path.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("broken.toml"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
