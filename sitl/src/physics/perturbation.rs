//! A vehicle that is not its nominal model: scale factors on the preset's physical constants
//! (`sitl --perturb`, training's randomisation, the robustness bench).
//!
//! Only the physics sees the scaled model. What the vehicle says it is (its airframe
//! parameters), the own controller's tuning and the policy's metadata stay nominal, as a real
//! airframe's configuration does when its payload, propellers or motors differ from the
//! catalogue's: that difference is what a controller must absorb.

use super::preset::Preset;

/// Largest relative change accepted per factor (design choice: 0.25x to 4x covers a payload
/// doubling the mass, worn propellers and slow ESCs; beyond it the vehicle is another airframe).
pub const FACTOR_RANGE: std::ops::RangeInclusive<f64> = 0.25..=4.0;

/// Multiplicative factors on the preset (1 = nominal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelScale {
    pub mass: f64,
    pub inertia: f64,
    /// Thrust coefficient k_f.
    pub thrust: f64,
    /// Rotor drag-torque coefficient k_m.
    pub torque: f64,
    /// Motor time constants (up and down).
    pub motor_lag: f64,
}

impl Default for ModelScale {
    fn default() -> Self {
        ModelScale::NOMINAL
    }
}

impl ModelScale {
    pub const NOMINAL: ModelScale = ModelScale {
        mass: 1.0,
        inertia: 1.0,
        thrust: 1.0,
        torque: 1.0,
        motor_lag: 1.0,
    };

    pub fn is_nominal(&self) -> bool {
        *self == ModelScale::NOMINAL
    }

    /// The preset with the factors applied.
    pub fn apply(&self, p: &Preset) -> Preset {
        let mut q = p.clone();
        q.mass_kg *= self.mass;
        q.inertia_kg_m2 = q.inertia_kg_m2.map(|j| j * self.inertia);
        q.thrust_coef *= self.thrust;
        q.torque_coef *= self.torque;
        q.motor_time_constant_s *= self.motor_lag;
        q.motor_time_constant_down_s = q.motor_time_constant_down_s.map(|t| t * self.motor_lag);
        q
    }

    /// Parses `KEY=FACTOR[,KEY=FACTOR...]` with keys `mass`, `inertia`, `thrust`, `torque`,
    /// `motor-lag` (the `sitl --perturb` flag): `mass=1.2,thrust=0.85`.
    pub fn parse(s: &str) -> Result<ModelScale, String> {
        let mut m = ModelScale::NOMINAL;
        for item in s.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            let (k, v) = item
                .split_once('=')
                .ok_or_else(|| format!("{item:?}: expected KEY=FACTOR"))?;
            let f: f64 = v
                .trim()
                .parse()
                .map_err(|e| format!("{item:?}: {e}: expected a factor"))?;
            if !(f.is_finite() && FACTOR_RANGE.contains(&f)) {
                return Err(format!(
                    "{item:?}: factor {f}: expected {} to {}",
                    FACTOR_RANGE.start(),
                    FACTOR_RANGE.end()
                ));
            }
            let slot = match k.trim() {
                "mass" => &mut m.mass,
                "inertia" => &mut m.inertia,
                "thrust" => &mut m.thrust,
                "torque" => &mut m.torque,
                "motor-lag" | "motor_lag" => &mut m.motor_lag,
                other => {
                    return Err(format!(
                        "{other:?}: expected mass, inertia, thrust, torque or motor-lag"
                    ));
                }
            };
            *slot = f;
        }
        Ok(m)
    }
}

impl std::fmt::Display for ModelScale {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "mass={},inertia={},thrust={},torque={},motor-lag={}",
            self.mass, self.inertia, self.thrust, self.torque, self.motor_lag
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_apply() {
        let m = ModelScale::parse("mass=1.2, thrust=0.85,motor-lag=2").unwrap();
        let p = Preset::builtin("px4_quad").unwrap();
        let q = m.apply(&p);
        assert_eq!(q.mass_kg, p.mass_kg * 1.2);
        assert_eq!(q.thrust_coef, p.thrust_coef * 0.85);
        assert_eq!(q.motor_time_constant_s, p.motor_time_constant_s * 2.0);
        assert_eq!(
            q.motor_time_constant_down_s,
            p.motor_time_constant_down_s.map(|t| t * 2.0)
        );
        assert_eq!(q.inertia_kg_m2, p.inertia_kg_m2);
        assert_eq!(ModelScale::parse("").unwrap(), ModelScale::NOMINAL);
        assert!(ModelScale::NOMINAL.apply(&p) == p);
        for bad in ["mass", "mass=x", "mass=0", "mass=nan", "wings=2", "mass=10"] {
            assert!(ModelScale::parse(bad).is_err(), "{bad}");
        }
        let round = ModelScale::parse(&m.to_string()).unwrap();
        assert_eq!(round, m);
    }
}
