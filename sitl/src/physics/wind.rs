//! Wind: a steady mean wind plus Dryden turbulence, the air velocity the vehicle flies in.
//!
//! The vehicle's state carries the air velocity at its position ([`State::wind_ned_m_s`]); the
//! rigid-body model's drag acts on the velocity relative to that air. A [`Wind`] generator,
//! one per vehicle (sitl) or per agent (training), updates it between steps: pure, seeded, no
//! allocation.
//!
//! Turbulence follows the Dryden form of MIL-F-8785C (sec. 3.7.2) and MIL-HDBK-1797
//! (appendix A, "atmospheric disturbances"), low-altitude model (h < 1000 ft):
//! - scale lengths (h in ft): `L_w = h`, `L_u = L_v = h / (0.177 + 0.000823 h)^1.2`;
//! - intensities: `sigma_w = 0.1 W20`, `sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4`,
//!   with W20 the wind speed at 20 ft of the severity: light 15 kt, moderate 30 kt, severe
//!   45 kt (MIL-F-8785C fig. 11 / MIL-HDBK-1797 "low altitude turbulence intensities");
//! - axes: u along the mean wind, v across it, w vertical (the low-altitude model's axes are
//!   aligned with the mean wind, MIL-HDBK-1797), here w positive down (NED).
//!
//! Each component is the first-order shaping filter of the discrete Dryden model (Yeager,
//! "Implementation and testing of turbulence models for the F18-HARV simulation", NASA
//! CR-1998-206937, the form MATLAB's "Dryden Wind Turbulence Model (Discrete)" block uses):
//! a Gauss-Markov process with correlation time `L / V` and standard deviation `sigma`,
//! advanced here with its exact discretisation `x' = a x + sigma sqrt(1 - a^2) n`,
//! `a = exp(-V dt / L)`, stable at any step (Yeager's `1 - V dt / L` is its first-order
//! approximation). `V` is the speed of the vehicle through the air mass (Taylor's frozen
//! turbulence); a hovering multirotor has none of its own, so `V` is floored at
//! [`MIN_AIRSPEED_M_S`] (design choice: without it a hovering vehicle in calm air would see a
//! frozen gust).

use mission::rng::Pcg64;
use nalgebra::Vector3;

use super::state::State;

/// Metres per foot (exact, international foot).
const M_PER_FT: f64 = 0.3048;
/// Metres per second per knot (exact: 1852 m per hour).
const M_S_PER_KT: f64 = 1852.0 / 3600.0;
/// The low-altitude model holds from 10 ft (MIL-F-8785C: below, use 10 ft) to 1000 ft.
const MIN_HEIGHT_FT: f64 = 10.0;
const MAX_HEIGHT_FT: f64 = 1000.0;
/// Floor of the speed through the air mass used for the correlation times, m/s (design
/// choice, see the module doc).
pub const MIN_AIRSPEED_M_S: f64 = 1.0;
/// Largest mean wind accepted, m/s (design choice: storm force 11 on the Beaufort scale is
/// 28.5-32.6 m/s; no multirotor of ours flies in more).
pub const MAX_MEAN_WIND_M_S: f64 = 30.0;

/// Severity of the turbulence (MIL-F-8785C's categories).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Turbulence {
    #[default]
    None,
    Light,
    Moderate,
    Severe,
}

impl Turbulence {
    /// W20, the wind speed at 20 ft that sets the intensity, m/s (15, 30 and 45 kt).
    pub fn w20_m_s(self) -> f64 {
        M_S_PER_KT
            * match self {
                Turbulence::None => 0.0,
                Turbulence::Light => 15.0,
                Turbulence::Moderate => 30.0,
                Turbulence::Severe => 45.0,
            }
    }

    pub fn name(self) -> &'static str {
        match self {
            Turbulence::None => "none",
            Turbulence::Light => "light",
            Turbulence::Moderate => "moderate",
            Turbulence::Severe => "severe",
        }
    }
}

impl std::str::FromStr for Turbulence {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "none" | "off" => Turbulence::None,
            "light" => Turbulence::Light,
            "moderate" => Turbulence::Moderate,
            "severe" => Turbulence::Severe,
            _ => {
                return Err(format!("{s:?}: expected none, light, moderate or severe"));
            }
        })
    }
}

impl std::fmt::Display for Turbulence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The wind a vehicle flies in: a steady mean and the turbulence on top.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WindConfig {
    /// Velocity of the air mass, NED, m/s: a wind *from* the north blows towards the south,
    /// `(-speed, 0, 0)` (see [`WindConfig::from_direction`]).
    pub mean_ned_m_s: Vector3<f64>,
    pub turbulence: Turbulence,
}

impl WindConfig {
    /// Still air.
    pub fn calm() -> WindConfig {
        WindConfig::default()
    }

    /// A wind of `speed_m_s` blowing *from* `from_deg` (meteorological convention, as METARs
    /// and PX4's wind estimate report it: 0 = from the north, 90 = from the east).
    pub fn from_direction(speed_m_s: f64, from_deg: f64, turbulence: Turbulence) -> WindConfig {
        let to = from_deg.to_radians() + std::f64::consts::PI;
        WindConfig {
            mean_ned_m_s: Vector3::new(speed_m_s * to.cos(), speed_m_s * to.sin(), 0.0),
            turbulence,
        }
    }

    pub fn is_calm(&self) -> bool {
        self.mean_ned_m_s == Vector3::zeros() && self.turbulence == Turbulence::None
    }

    /// Parses `SPEED[,FROM_DEG[,TURBULENCE]]` (the `sitl --wind` flag): `5`, `5,270`,
    /// `5,270,moderate`. Speed in m/s in `[0, MAX_MEAN_WIND_M_S]`, direction in degrees.
    pub fn parse(s: &str) -> Result<WindConfig, String> {
        let mut parts = s.split(',').map(str::trim);
        let speed: f64 =
            parts.next().unwrap_or("").parse().map_err(|e| {
                format!("{s:?}: speed: {e}: expected SPEED[,FROM_DEG[,TURBULENCE]]")
            })?;
        if !(speed.is_finite() && (0.0..=MAX_MEAN_WIND_M_S).contains(&speed)) {
            return Err(format!(
                "{s:?}: speed {speed} m/s: expected 0 to {MAX_MEAN_WIND_M_S} m/s"
            ));
        }
        let from_deg: f64 = match parts.next() {
            None => 0.0,
            Some(d) => d
                .parse()
                .map_err(|e| format!("{s:?}: direction {d:?}: {e}: expected degrees"))?,
        };
        if !(from_deg.is_finite() && (-360.0..=360.0).contains(&from_deg)) {
            return Err(format!(
                "{s:?}: direction {from_deg}: expected degrees in [-360, 360]"
            ));
        }
        let turbulence = match parts.next() {
            None => Turbulence::None,
            Some(t) => t.parse().map_err(|e| format!("{s:?}: turbulence {e}"))?,
        };
        if parts.next().is_some() {
            return Err(format!("{s:?}: expected SPEED[,FROM_DEG[,TURBULENCE]]"));
        }
        Ok(WindConfig::from_direction(speed, from_deg, turbulence))
    }
}

/// Dryden scale lengths (u/v, w) and intensities (u/v, w) at `height_m`, SI units.
pub fn dryden_scales(height_m: f64, turbulence: Turbulence) -> ([f64; 2], [f64; 2]) {
    let h_ft = (height_m / M_PER_FT).clamp(MIN_HEIGHT_FT, MAX_HEIGHT_FT);
    let k = 0.177 + 0.000_823 * h_ft;
    let l_w = h_ft * M_PER_FT;
    let l_uv = h_ft / k.powf(1.2) * M_PER_FT;
    let sigma_w = 0.1 * turbulence.w20_m_s();
    let sigma_uv = sigma_w / k.powf(0.4);
    ([l_uv, l_w], [sigma_uv, sigma_w])
}

/// One vehicle's wind: the configuration and the turbulence filters' state.
#[derive(Debug, Clone)]
pub struct Wind {
    cfg: WindConfig,
    /// Gust components (u along the mean wind, v across, w down), m/s.
    gust_uvw_m_s: [f64; 3],
    rng: Pcg64,
    started: bool,
}

impl Wind {
    pub fn new(cfg: WindConfig, seed: u64) -> Wind {
        Wind {
            cfg,
            gust_uvw_m_s: [0.0; 3],
            rng: Pcg64::new(seed, 0x7769_6e64), // "wind"
            started: false,
        }
    }

    pub fn config(&self) -> &WindConfig {
        &self.cfg
    }

    /// A new mean and severity, keeping the filters' state (training draws one per episode).
    pub fn set_config(&mut self, cfg: WindConfig) {
        self.cfg = cfg;
        self.started = false;
    }

    /// The current gusts, NED, m/s.
    pub fn gust_ned_m_s(&self) -> Vector3<f64> {
        let (c, s) = self.axes();
        let [u, v, w] = self.gust_uvw_m_s;
        Vector3::new(c * u - s * v, s * u + c * v, w)
    }

    /// Unit vector of the mean wind in the horizontal plane (north if calm), as (cos, sin).
    fn axes(&self) -> (f64, f64) {
        let m = self.cfg.mean_ned_m_s;
        let n = m.x.hypot(m.y);
        if n > 1e-9 {
            (m.x / n, m.y / n)
        } else {
            (1.0, 0.0)
        }
    }

    /// Advances the turbulence by `dt_s` for a vehicle in `state` and writes the air velocity
    /// into `state.wind_ned_m_s`. Calm air writes zero and draws nothing (so a calm flight is
    /// bit-identical to one without a generator).
    pub fn update(&mut self, state: &mut State, dt_s: f64) {
        if self.cfg.turbulence == Turbulence::None {
            state.wind_ned_m_s = self.cfg.mean_ned_m_s;
            return;
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let h = state.height_m().max(0.0);
        let ([l_uv, l_w], [s_uv, s_w]) = dryden_scales(h, self.cfg.turbulence);
        let rel = state.vel_ned_m_s - self.cfg.mean_ned_m_s;
        let v = if rel.norm().is_finite() {
            rel.norm().max(MIN_AIRSPEED_M_S)
        } else {
            MIN_AIRSPEED_M_S
        };
        let sigmas = [s_uv, s_uv, s_w];
        let lengths = [l_uv, l_uv, l_w];
        for i in 0..3 {
            let n = self.rng.normal();
            if !self.started {
                // Start in the process's stationary distribution, not at zero.
                self.gust_uvw_m_s[i] = sigmas[i] * n;
            } else {
                let a = (-v * dt_s / lengths[i]).exp();
                self.gust_uvw_m_s[i] =
                    a * self.gust_uvw_m_s[i] + sigmas[i] * (1.0 - a * a).sqrt() * n;
            }
        }
        self.started = true;
        state.wind_ned_m_s = self.cfg.mean_ned_m_s + self.gust_ned_m_s();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_speed_direction_turbulence() {
        let w = WindConfig::parse("5,270,moderate").unwrap();
        // From the west: blows towards the east (+y).
        assert!(
            (w.mean_ned_m_s - Vector3::new(0.0, 5.0, 0.0)).norm() < 1e-12,
            "{w:?}"
        );
        assert_eq!(w.turbulence, Turbulence::Moderate);
        let n = WindConfig::parse("3").unwrap();
        assert!((n.mean_ned_m_s - Vector3::new(-3.0, 0.0, 0.0)).norm() < 1e-12);
        for bad in [
            "",
            "x",
            "-1",
            "31",
            "nan",
            "5,abc",
            "5,0,stormy",
            "5,0,light,1",
            "5,1e9",
        ] {
            assert!(WindConfig::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn dryden_low_altitude_figures() {
        // At 10 ft (the model's floor) and moderate turbulence: sigma_w = 0.1 * 30 kt
        // = 1.543 m/s, sigma_u = sigma_w / 0.18523^0.4 = 3.030 m/s, L_w = 10 ft = 3.048 m,
        // L_u = 10 ft / 0.18523^1.2 = 75.6 ft = 23.05 m (MIL-F-8785C low-altitude formulas).
        let ([l_uv, l_w], [s_uv, s_w]) = dryden_scales(1.0, Turbulence::Moderate);
        assert!((s_w - 1.5433).abs() < 1e-3, "{s_w}");
        assert!((s_uv - 3.0295).abs() < 1e-3, "{s_uv}");
        assert!((l_w - 3.048).abs() < 1e-9, "{l_w}");
        assert!((l_uv - 23.0).abs() < 0.1, "{l_uv}");
        assert_eq!(dryden_scales(5.0, Turbulence::None).1, [0.0, 0.0]);
    }

    #[test]
    fn calm_air_draws_nothing_and_writes_the_mean() {
        let mut w = Wind::new(WindConfig::from_direction(4.0, 90.0, Turbulence::None), 1);
        let mut s = State::default();
        w.update(&mut s, 0.01);
        assert!((s.wind_ned_m_s - Vector3::new(0.0, -4.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn turbulence_has_the_dryden_intensity_and_correlation() {
        // Hovering at 10 m in a 5 m/s wind: the gusts' standard deviations match the
        // model's sigmas, their mean is the mean wind, and successive samples 0.01 s apart
        // are strongly correlated.
        let cfg = WindConfig::from_direction(5.0, 0.0, Turbulence::Moderate);
        let mut w = Wind::new(cfg, 42);
        let mut s = State::default();
        s.pos_ned_m.z = -10.0;
        s.on_ground = false;
        let dt = 0.01;
        let n = 400_000;
        let (mut sum, mut sum2) = (Vector3::zeros(), Vector3::zeros());
        let mut prev = Vector3::zeros();
        let mut lag1 = 0.0;
        for i in 0..n {
            w.update(&mut s, dt);
            let g = s.wind_ned_m_s - cfg.mean_ned_m_s;
            sum += g;
            sum2 += g.component_mul(&g);
            if i > 0 {
                lag1 += g.z * prev.z;
            }
            prev = g;
        }
        let nf = n as f64;
        let mean = sum / nf;
        let sd = (sum2 / nf - mean.component_mul(&mean)).map(f64::sqrt);
        let (_, [s_uv, s_w]) = dryden_scales(10.0, Turbulence::Moderate);
        // u lies along the mean wind (towards the south here: -x).
        assert!((sd.x - s_uv).abs() < 0.1 * s_uv, "{sd} vs {s_uv}");
        assert!((sd.y - s_uv).abs() < 0.1 * s_uv, "{sd} vs {s_uv}");
        assert!((sd.z - s_w).abs() < 0.05 * s_w, "{sd} vs {s_w}");
        assert!(mean.norm() < 0.2 * s_uv, "{mean}");
        // Correlation over one step: exp(-V dt / L_w) with V = 5 m/s, L_w = 10 m.
        let rho = lag1 / nf / (sd.z * sd.z);
        let expect = (-5.0 * dt / 10.0f64).exp();
        assert!((rho - expect).abs() < 0.01, "{rho} vs {expect}");
    }

    #[test]
    fn same_seed_same_gusts() {
        let cfg = WindConfig::from_direction(3.0, 45.0, Turbulence::Light);
        let (mut a, mut b) = (Wind::new(cfg, 7), Wind::new(cfg, 7));
        let (mut sa, mut sb) = (State::default(), State::default());
        for _ in 0..100 {
            a.update(&mut sa, 0.001);
            b.update(&mut sb, 0.001);
            assert_eq!(sa.wind_ned_m_s, sb.wind_ned_m_s);
        }
    }
}
