//! The scalar trait the models are generic over.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real number: `f64`, or a [`crate::math::Dual`] carrying derivatives.
///
/// Comparisons and branches in the models are made on [`Real::val`]: a branch is a
/// property of the sampled path, held fixed while differentiating.
pub trait Real:
    Copy
    + Debug
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + 'static
{
    /// Whether the type carries derivatives. Estimators use it to skip computing
    /// derivative-only factors (ratios whose value is exactly 1) for plain `f64`.
    const DIFFERENTIABLE: bool;
    /// Whether the global parameters (roughness, ior, g) carry no derivatives or lane
    /// differences, so that factors depending only on them equal their sampling weights.
    const GLOBALS_CONSTANT: bool = !Self::DIFFERENTIABLE;
    /// A constant (all derivatives zero).
    fn cst(v: f64) -> Self;
    /// The value, without derivatives.
    fn val(self) -> f64;
    fn sqrt(self) -> Self;
    fn exp(self) -> Self;
    fn ln(self) -> Self;
    fn powi(self, n: i32) -> Self;
    /// `self^p` for a constant exponent.
    fn powf(self, p: f64) -> Self;
    fn recip(self) -> Self {
        Self::cst(1.0) / self
    }
    fn abs(self) -> Self {
        if self.val() < 0.0 {
            -self
        } else {
            self
        }
    }
    /// The larger of the two by value (the derivative follows the chosen one).
    fn max(self, o: Self) -> Self {
        if self.val() >= o.val() {
            self
        } else {
            o
        }
    }
    fn min(self, o: Self) -> Self {
        if self.val() <= o.val() {
            self
        } else {
            o
        }
    }
    fn sqr(self) -> Self {
        self * self
    }
    /// `(eˣ − 1)/x`, stable near 0 ([`crate::math::exprel`]); lane types apply it per lane.
    fn exprel(self) -> Self {
        super::exprel_generic(self)
    }
    /// The multiple-importance weight of a path sampled with one lane's parameters (the
    /// "hero") from the ratios `pr` of every lane's path density to the hero's: the
    /// balance heuristic `n / Σ pr`. Types without lanes return 1.
    fn hero_mis(_pr: Self) -> Self {
        Self::cst(1.0)
    }
    /// The throughput Russian roulette compares with: by default the weight at the
    /// sampled values, `sampled` (so a path does not depend on where derivatives are
    /// taken); lane types use their largest MIS-weighted lane, `weighted`, so that a dark
    /// hero channel does not kill, and then inflate, the paths of bright ones.
    fn rr_magnitude(_weighted: Self, sampled: f64) -> f64 {
        sampled.abs()
    }
}

impl Real for f64 {
    const DIFFERENTIABLE: bool = false;
    #[inline]
    fn cst(v: f64) -> Self {
        v
    }
    #[inline]
    fn val(self) -> f64 {
        self
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline]
    fn powi(self, n: i32) -> Self {
        f64::powi(self, n)
    }
    #[inline]
    fn powf(self, p: f64) -> Self {
        f64::powf(self, p)
    }
    #[inline]
    fn recip(self) -> Self {
        1.0 / self
    }
    #[inline]
    fn abs(self) -> Self {
        f64::abs(self)
    }
}
