//! The one angle convention of the workspace: headings and yaw errors wrapped to (-pi, pi].
//!
//! `mission` (gate yaw, plan files), `sitl` and `training` (the heading deviation of the paper's
//! eq. 15) all wrap through here, so a heading of exactly pi reads the same everywhere.

use std::f64::consts::PI;

/// `a` wrapped to (-pi, pi]: `wrap_pi(-pi) == pi`. A non-finite `a` gives NaN.
pub fn wrap_pi(a: f64) -> f64 {
    let mut x = (a + PI).rem_euclid(2.0 * PI) - PI;
    if x <= -PI {
        x += 2.0 * PI;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn edges() {
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert_eq!(wrap_pi(0.0), 0.0);
        assert!(wrap_pi(f64::NAN).is_nan());
        assert!(wrap_pi(f64::INFINITY).is_nan());
    }

    proptest! {
        #[test]
        fn in_range_and_same_angle(a in -1e4f64..1e4) {
            let w = wrap_pi(a);
            prop_assert!(w > -PI && w <= PI);
            // Same direction: sin and cos agree.
            prop_assert!((w.sin() - a.sin()).abs() < 1e-9);
            prop_assert!((w.cos() - a.cos()).abs() < 1e-9);
        }
    }
}
