//! Numbers of the physics: `f64` for one vehicle, [`Lanes`] for [`LANES`] vehicles side by side
//! (struct of arrays), so that one source ([`super::rigid_body`]'s derivative, [`super::integrator`]'s
//! RK4, [`super::mixer`]'s wrench) steps one vehicle in flight and several at once in the batch.
//!
//! Every operation of [`Lanes`] is the `f64` operation lane by lane, in the same order, so a
//! vehicle stepped in a lane gets the same bits as stepped alone (IEEE 754 +, -, *, / and sqrt
//! are correctly rounded; Rust never fuses a multiply and an add on its own). The compiler turns
//! the lane loops into SIMD instructions (SSE2's two f64 per instruction on any x86-64).

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Vehicles stepped side by side in the batch.
pub const LANES: usize = 4;

/// What the shared physics code computes with: `f64` or [`Lanes`].
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// The constant `x` (in every lane).
    fn splat(x: f64) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn splat(x: f64) -> f64 {
        x
    }
}

/// [`LANES`] independent `f64`s, one per vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(align(32))]
pub struct Lanes(pub [f64; LANES]);

impl Lanes {
    /// Lane by lane: `f(self[l])`.
    #[inline(always)]
    pub fn map(self, f: impl Fn(f64) -> f64) -> Lanes {
        let mut out = [0.0; LANES];
        for (o, x) in out.iter_mut().zip(self.0) {
            *o = f(x);
        }
        Lanes(out)
    }
}

macro_rules! lane_op {
    ($trait:ident, $fn:ident, $op:tt) => {
        impl $trait for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $fn(self, rhs: Lanes) -> Lanes {
                let mut out = [0.0; LANES];
                for (o, (a, b)) in out.iter_mut().zip(self.0.iter().zip(&rhs.0)) {
                    *o = a $op b;
                }
                Lanes(out)
            }
        }
    };
}

lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn neg(self) -> Lanes {
        self.map(|x| -x)
    }
}

impl Real for Lanes {
    #[inline(always)]
    fn splat(x: f64) -> Lanes {
        Lanes([x; LANES])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_lane_is_the_f64_operation() {
        let a = [1.5, -0.0, 7.25e-310, 1e-300];
        let b = [3.0, 0.0, 2.0, 1e300];
        let (la, lb) = (Lanes(a), Lanes(b));
        for l in 0..LANES {
            let bits = |x: f64| x.to_bits();
            assert_eq!(bits((la + lb).0[l]), bits(a[l] + b[l]));
            assert_eq!(bits((la - lb).0[l]), bits(a[l] - b[l]));
            assert_eq!(bits((la * lb).0[l]), bits(a[l] * b[l]));
            assert_eq!(bits((la / lb).0[l]), bits(a[l] / b[l]));
            assert_eq!(bits((-la).0[l]), bits(-a[l]));
            assert_eq!(bits(Lanes::splat(a[l]).0[LANES - 1]), bits(a[l]));
        }
    }
}
