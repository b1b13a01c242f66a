//! Classical fixed-step fourth-order Runge-Kutta (Kutta 1901; e.g. Hairer, Norsett, Wanner,
//! "Solving Ordinary Differential Equations I", table II.1.1, the "3/8"-free classical scheme).

use super::lanes::Real;

/// Where in the step an RK4 stage samples the inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// t0
    Start,
    /// t0 + dt/2 (stages 2 and 3)
    Mid,
    /// t0 + dt
    End,
}

/// One RK4 step of dx/dt = f(stage, x) over `dt_s`. `f` gets the stage time as a [`Stage`]
/// so that time-varying inputs (rotor speeds) can be sampled there. No allocation.
#[inline(always)]
pub fn rk4<T: Real, const N: usize>(
    x: &[T; N],
    dt_s: f64,
    f: impl FnMut(Stage, &[T; N]) -> [T; N],
) -> [T; N] {
    rk4_of(x, dt_s, &mut ByClosure(f))
}

/// The right-hand side of an ODE for [`rk4_of`]: dx/dt at a stage's time.
pub trait Derivative<T, const N: usize> {
    fn at(&mut self, stage: Stage, x: &[T; N]) -> [T; N];
}

struct ByClosure<F>(F);

impl<T, const N: usize, F: FnMut(Stage, &[T; N]) -> [T; N]> Derivative<T, N> for ByClosure<F> {
    #[inline(always)]
    fn at(&mut self, stage: Stage, x: &[T; N]) -> [T; N] {
        (self.0)(stage, x)
    }
}

/// [`rk4`] with the derivative as a [`Derivative`] (whose `at` the caller can force inline, as a
/// closure's body cannot be). Over `f64` for one vehicle, over [`Lanes`](super::lanes::Lanes)
/// for several side by side: the same operations in the same order, the same bits per vehicle.
#[inline(always)]
pub fn rk4_of<T: Real, const N: usize>(
    x: &[T; N],
    dt_s: f64,
    f: &mut impl Derivative<T, N>,
) -> [T; N] {
    let h = dt_s;
    // The step's factors, each rounded once in f64 as the scalar expressions `0.5 * h * k`,
    // `h * k` and `h / 6.0 * (..)` round them (left to right).
    let (half_h, full_h, sixth_h) = (T::splat(0.5 * h), T::splat(h), T::splat(h / 6.0));
    let two = T::splat(2.0);
    let k1 = f.at(Stage::Start, x);
    let mut tmp = *x;
    for i in 0..N {
        tmp[i] = x[i] + half_h * k1[i];
    }
    let k2 = f.at(Stage::Mid, &tmp);
    for i in 0..N {
        tmp[i] = x[i] + half_h * k2[i];
    }
    let k3 = f.at(Stage::Mid, &tmp);
    for i in 0..N {
        tmp[i] = x[i] + full_h * k3[i];
    }
    let k4 = f.at(Stage::End, &tmp);
    let mut out = *x;
    for i in 0..N {
        out[i] = x[i] + sixth_h * (k1[i] + two * k2[i] + two * k3[i] + k4[i]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exp_error(dt: f64) -> f64 {
        // dx/dt = -x over t in [0, 1]
        let n = (1.0 / dt).round() as usize;
        let mut x = [1.0];
        for _ in 0..n {
            x = rk4(&x, dt, |_, x| [-x[0]]);
        }
        (x[0] - (-1.0f64).exp()).abs()
    }

    #[test]
    fn fourth_order_convergence() {
        let e1 = exp_error(0.1);
        let e2 = exp_error(0.05);
        let order = (e1 / e2).log2();
        assert!((order - 4.0).abs() < 0.15, "order {order}");
    }

    #[test]
    fn stages_sample_start_mid_mid_end() {
        let mut seen = Vec::new();
        rk4(&[0.0], 1.0, |s, _| {
            seen.push(s);
            [0.0]
        });
        assert_eq!(seen, vec![Stage::Start, Stage::Mid, Stage::Mid, Stage::End]);
    }

    #[test]
    fn time_dependent_input_is_integrated_exactly_for_cubics() {
        // dx/dt = t^3 on [0, 1] (Simpson's rule is exact for cubics): x(1) = 1/4.
        let t_of = |s: Stage| match s {
            Stage::Start => 0.0,
            Stage::Mid => 0.5,
            Stage::End => 1.0,
        };
        let x = rk4(&[0.0], 1.0, |s, _| [f64::powi(t_of(s), 3)]);
        assert!((x[0] - 0.25).abs() < 1e-15);
    }
}
