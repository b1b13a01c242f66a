//! Geodetic positions and the local NED frame around a home position.
//!
//! The projection is PX4's `map_projection` (azimuthal equidistant projection on a sphere,
//! PX4-Autopilot `src/lib/geo/geo.cpp`, `MapProjection::project` / `reproject`), so a local
//! position computed here matches the one a PX4 flight controller computes for the same
//! geodetic point: north and east are the distances along the great circle from home, down is
//! home altitude minus altitude. Earth radius: PX4's `CONSTANTS_RADIUS_OF_EARTH`
//! (`src/lib/geo/geo.h`, 6 371 000 m, the mean radius of the IUGG).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Mean Earth radius used by PX4's map projection, m (PX4 `geo.h`, `CONSTANTS_RADIUS_OF_EARTH`).
pub const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// A geodetic position: WGS-84 latitude and longitude in degrees, altitude above mean sea
/// level in metres (the `plannedHomePosition` of a QGroundControl plan, the `alt` of
/// `GLOBAL_POSITION_INT`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geo {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

impl Geo {
    pub const fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        Self {
            lat_deg,
            lon_deg,
            alt_m,
        }
    }

    /// True if latitude is in [-90, 90], longitude in [-180, 180] and all values are finite.
    pub fn is_valid(&self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_m.is_finite()
            && (-90.0..=90.0).contains(&self.lat_deg)
            && (-180.0..=180.0).contains(&self.lon_deg)
    }

    /// Local NED position (m) of `point` with `self` as the origin.
    ///
    /// PX4 `MapProjection::project`: azimuthal equidistant projection around the origin.
    pub fn to_ned(&self, point: &Geo) -> Vector3<f64> {
        let ref_lat = self.lat_deg.to_radians();
        let ref_lon = self.lon_deg.to_radians();
        let (ref_sin_lat, ref_cos_lat) = ref_lat.sin_cos();
        let lat = point.lat_deg.to_radians();
        let lon = point.lon_deg.to_radians();
        let (sin_lat, cos_lat) = lat.sin_cos();
        let d_lon = lon - ref_lon;
        let cos_d_lon = d_lon.cos();
        let arg = (ref_sin_lat * sin_lat + ref_cos_lat * cos_lat * cos_d_lon).clamp(-1.0, 1.0);
        let c = arg.acos();
        // k = c / sin(c) is the azimuthal-equidistant scale factor; 1 at the origin.
        let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
        let north =
            k * (ref_cos_lat * sin_lat - ref_sin_lat * cos_lat * cos_d_lon) * EARTH_RADIUS_M;
        let east = k * cos_lat * d_lon.sin() * EARTH_RADIUS_M;
        Vector3::new(north, east, self.alt_m - point.alt_m)
    }

    /// Geodetic position of the local NED point `ned_m` with `self` as the origin.
    ///
    /// PX4 `MapProjection::reproject`, the inverse of [`Geo::to_ned`].
    pub fn from_ned(&self, ned_m: &Vector3<f64>) -> Geo {
        let ref_lat = self.lat_deg.to_radians();
        let ref_lon = self.lon_deg.to_radians();
        let (ref_sin_lat, ref_cos_lat) = ref_lat.sin_cos();
        let x_rad = ned_m.x / EARTH_RADIUS_M;
        let y_rad = ned_m.y / EARTH_RADIUS_M;
        let c = (x_rad * x_rad + y_rad * y_rad).sqrt();
        let (lat, lon) = if c.abs() > 0.0 {
            let (sin_c, cos_c) = c.sin_cos();
            let lat = (cos_c * ref_sin_lat + (x_rad * sin_c * ref_cos_lat) / c).asin();
            let lon = ref_lon
                + (y_rad * sin_c).atan2(c * ref_cos_lat * cos_c - x_rad * ref_sin_lat * sin_c);
            (lat, lon)
        } else {
            (ref_lat, ref_lon)
        };
        // Keep longitude in (-180, 180] when a local point lies across the antimeridian.
        let mut lon_deg = lon.to_degrees();
        if lon_deg > 180.0 {
            lon_deg -= 360.0;
        } else if lon_deg <= -180.0 {
            lon_deg += 360.0;
        }
        Geo::new(lat.to_degrees(), lon_deg, self.alt_m - ned_m.z)
    }
}

/// Default home: the PX4 SITL default (`PX4_HOME_LAT/LON/ALT` in PX4-Autopilot
/// `Tools/simulation/gazebo-classic/sitl_run.sh` and jMAVSim: Zurich Irchel park, 488 m AMSL).
pub const PX4_SITL_HOME: Geo = Geo::new(47.397742, 8.545594, 488.0);

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn origin_maps_to_zero() {
        let home = PX4_SITL_HOME;
        let p = home.to_ned(&home);
        assert_eq!(p, Vector3::zeros());
        assert_eq!(home.from_ned(&Vector3::zeros()), home);
    }

    #[test]
    fn one_degree_of_latitude_is_r_times_pi_over_180() {
        // Along a meridian the projection is exact: distance = R * delta_lat.
        let home = Geo::new(10.0, 20.0, 0.0);
        let p = home.to_ned(&Geo::new(11.0, 20.0, 0.0));
        let expect = EARTH_RADIUS_M * 1f64.to_radians();
        assert!((p.x - expect).abs() < 1e-6, "{}", p.x);
        assert!(p.y.abs() < 1e-6);
    }

    #[test]
    fn east_is_positive_y_and_up_is_negative_z() {
        let home = PX4_SITL_HOME;
        let p = home.to_ned(&Geo::new(
            home.lat_deg,
            home.lon_deg + 0.001,
            home.alt_m + 10.0,
        ));
        assert!(p.y > 70.0 && p.y < 80.0, "{}", p.y); // 0.001 deg * cos(47.4 deg) * 111 km
        assert!(p.x.abs() < 0.01);
        assert!((p.z + 10.0).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn ned_geodetic_round_trip(
            lat in -85.0f64..85.0, lon in -180.0f64..180.0, alt in -100.0f64..3000.0,
            n in -5000.0f64..5000.0, e in -5000.0f64..5000.0, d in -500.0f64..100.0,
        ) {
            let home = Geo::new(lat, lon, alt);
            let ned = Vector3::new(n, e, d);
            let g = home.from_ned(&ned);
            prop_assert!(g.is_valid());
            let back = home.to_ned(&g);
            prop_assert!((back - ned).norm() < 1e-4, "{ned:?} -> {g:?} -> {back:?}");
        }

        #[test]
        fn geodetic_ned_round_trip(
            lat in -85.0f64..85.0, lon in -179.0f64..179.0, alt in 0.0f64..3000.0,
            dlat in -0.05f64..0.05, dlon in -0.05f64..0.05, dalt in -200.0f64..200.0,
        ) {
            let home = Geo::new(lat, lon, alt);
            let p = Geo::new(lat + dlat, lon + dlon, alt + dalt);
            let back = home.from_ned(&home.to_ned(&p));
            // 1e-9 deg of latitude is 0.1 mm.
            prop_assert!((back.lat_deg - p.lat_deg).abs() < 1e-9);
            prop_assert!((back.lon_deg - p.lon_deg).abs() < 1e-9);
            prop_assert!((back.alt_m - p.alt_m).abs() < 1e-9);
        }

        #[test]
        fn projection_preserves_distance_from_home(
            lat in -80.0f64..80.0, lon in -179.0f64..179.0,
            n in -2000.0f64..2000.0, e in -2000.0f64..2000.0,
        ) {
            // Azimuthal equidistant: the great-circle distance from the origin equals the
            // planar distance (haversine as the independent reference).
            let home = Geo::new(lat, lon, 0.0);
            let g = home.from_ned(&Vector3::new(n, e, 0.0));
            let (p1, p2) = (home.lat_deg.to_radians(), g.lat_deg.to_radians());
            let dl = (g.lon_deg - home.lon_deg).to_radians();
            let dp = p2 - p1;
            let a = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
            let dist = 2.0 * EARTH_RADIUS_M * a.sqrt().asin();
            prop_assert!((dist - (n * n + e * e).sqrt()).abs() < 1e-3);
        }
    }
}
