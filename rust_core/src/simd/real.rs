//! The arithmetic the model is written over (`f64` or lanes: [`Real`]) and where the sin/cos of
//! each RK4 stage comes from ([`StageTrig`]: the first stage's, shifted to the later stages by
//! [`sin_cos_shifted`]), shared by the scalar plant and every batch kernel so that both give the
//! same bits (the plant's own, `simd::trig::Trig`, is written over lanes). It sits below the plant: the model imports it, it imports nothing of the model.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Arithmetic the model is written over: `f64` for one pendulum, SIMD lanes for a batch
/// ([`crate::simd::Lane`]). Both run the model's same functions, so the same bits per lane.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    fn splat(v: f64) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
}

/// Stage angles within this of the step's angle take their sin/cos from the first stage's by
/// the angle-addition formulas; farther ones (|alpha_dot| h above ~1/16) call the full sin/cos.
pub const SHIFT_MAX: f64 = 1.0 / 16.0;

/// Error bound of [`sin_cos_shifted`] against libm's `sin_cos(alpha + d)`, tested in
/// `shifted_sin_cos_is_within_its_bound`: |err| <= SHIFT_REL_BOUND (|f(alpha + d)| + |d|).
/// The |d| term is the absolute error that s = sin(alpha) (within 0.5 ulp) carries into a
/// result that nearly cancels (sin(alpha + d) ~ 0 with |alpha| ~ |d|).
pub const SHIFT_REL_BOUND: f64 = 3.0 * f64::EPSILON;

/// Taylor coefficients of sin d = d (1 + z (S1 + z (S2 + z (S3 + z S4)))) and
/// cos d - 1 = z (C1 + z (C2 + z (C3 + z C4))), z = d^2: for |d| <= 1/16 the first omitted
/// terms are below 2e-21 |d| and 3e-19 (a thousandth of an ulp).
mod shift {
    pub const S1: f64 = -1.0 / 6.0;
    pub const S2: f64 = 1.0 / 120.0;
    pub const S3: f64 = -1.0 / 5040.0;
    pub const S4: f64 = 1.0 / 362_880.0;
    pub const C1: f64 = -0.5;
    pub const C2: f64 = 1.0 / 24.0;
    pub const C3: f64 = -1.0 / 720.0;
    pub const C4: f64 = 1.0 / 40_320.0;
}

/// sin and cos of alpha + d from s = sin(alpha), c = cos(alpha), for |d| <= [`SHIFT_MAX`]:
/// s + (s (cos d - 1) + c sin d) and c + (c (cos d - 1) - s sin d), the corrections being
/// small so that each result is rounded about once. Only +, - and *: one source of the bits
/// for the scalar plant and every batch kernel.
#[inline(always)]
pub fn sin_cos_shifted<T: Real>(s: T, c: T, d: T) -> (T, T) {
    use shift::*;
    let sp = T::splat;
    let z = d * d;
    let sd = d + d * (z * (sp(S1) + z * (sp(S2) + z * (sp(S3) + z * sp(S4)))));
    let cm = z * (sp(C1) + z * (sp(C2) + z * (sp(C3) + z * sp(C4))));
    (s + (s * cm + c * sd), c + (c * cm - s * sd))
}

/// Where the sin/cos of each RK4 stage come from.
pub trait StageTrig<T> {
    /// sin and cos of a step's (or substep's) angle: the first stage.
    fn sin_cos(&self, a: T) -> (T, T);
    /// sin and cos of a later stage's angle `a`, given (s, c) of the step's angle `alpha`:
    /// [`sin_cos_shifted`] with d = a - alpha (exact: a is alpha plus a smaller increment,
    /// rounded), or [`Self::sin_cos`] of `a` where |d| > [`SHIFT_MAX`] or is NaN.
    fn shifted(&self, a: T, alpha: T, s: T, c: T) -> (T, T);
}
