//! HOME_POSITION: the origin of the local NED frame both ends share. `latitude`/`longitude`
//! degE7, `altitude` mm AMSL; the local position `x, y, z` is 0 (home is the origin), the
//! attitude `q` the identity and the approach vector 0; `time_usec` is when home was set (0:
//! not set yet). Quantisation: 5e-8 deg, 0.5 mm.

use mavlink::dialects::common::HOME_POSITION_DATA;
use mission::Geo;

use crate::units::{deg_to_e7, e7_to_deg, m_to_mm, mm_to_m};

/// The message for `home`, set at `time_us` (0: not yet).
pub fn encode(home: &Geo, time_us: u64) -> HOME_POSITION_DATA {
    HOME_POSITION_DATA {
        latitude: deg_to_e7(home.lat_deg),
        longitude: deg_to_e7(home.lon_deg),
        altitude: m_to_mm(home.alt_m),
        x: 0.0,
        y: 0.0,
        z: 0.0,
        q: [1.0, 0.0, 0.0, 0.0],
        approach_x: 0.0,
        approach_y: 0.0,
        approach_z: 0.0,
        time_usec: time_us,
    }
}

/// The home `m` carries. Not validated: a latitude beyond 90 degrees decodes as it is, and
/// the caller refuses it with [`Geo::is_valid`].
pub fn decode(m: &HOME_POSITION_DATA) -> Geo {
    Geo::new(
        e7_to_deg(m.latitude),
        e7_to_deg(m.longitude),
        mm_to_m(m.altitude),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn px4_home() {
        let m = encode(&mission::PX4_SITL_HOME, 5);
        assert_eq!(
            (m.latitude, m.longitude, m.altitude),
            (473977420, 85455940, 488_000)
        );
        assert_eq!(m.time_usec, 5);
        assert!(decode(&m).is_valid());
    }

    #[test]
    fn an_impossible_latitude_decodes_and_is_refused_by_the_caller() {
        let mut m = encode(&mission::PX4_SITL_HOME, 0);
        m.latitude = 95 * 10_000_000;
        assert!(!decode(&m).is_valid());
    }

    proptest! {
        #[test]
        fn round_trip(lat in -90.0f64..90.0, lon in -180.0f64..180.0, alt in -500.0f64..9000.0) {
            let d = decode(&encode(&Geo::new(lat, lon, alt), 0));
            prop_assert!((d.lat_deg - lat).abs() <= 0.5e-7 + 1e-12);
            prop_assert!((d.lon_deg - lon).abs() <= 0.5e-7 + 1e-12);
            prop_assert!((d.alt_m - alt).abs() <= 0.5e-3 + 1e-9);
            prop_assert_eq!(decode(&encode(&d, 0)), d);
        }
    }
}
