//! Three values carried through one computation: the colour channels of a path that is
//! sampled once with one channel's parameters (hero-wavelength sampling, Wilkie et al.
//! 2014) and evaluated for all three.

use super::Real;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// One value per colour channel; [`Real::val`] is lane 0. Branches in the models are made
/// on quantities that are equal in every lane (directions, global parameters), and
/// [`Real::abs`], [`Real::max`], [`Real::min`] and [`Real::exprel`] work per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lanes(pub [f64; 3]);

impl Lanes {
    #[inline]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        Self(self.0.map(f))
    }
    #[inline]
    fn zip(self, o: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        Self([
            f(self.0[0], o.0[0]),
            f(self.0[1], o.0[1]),
            f(self.0[2], o.0[2]),
        ])
    }
}

impl Add for Lanes {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        self.zip(o, |a, b| a + b)
    }
}
impl Sub for Lanes {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        self.zip(o, |a, b| a - b)
    }
}
impl Mul for Lanes {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        self.zip(o, |a, b| a * b)
    }
}
impl Div for Lanes {
    type Output = Self;
    #[inline]
    fn div(self, o: Self) -> Self {
        self.zip(o, |a, b| a / b)
    }
}
impl Neg for Lanes {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        self.map(|a| -a)
    }
}
impl Add<f64> for Lanes {
    type Output = Self;
    #[inline]
    fn add(self, o: f64) -> Self {
        self.map(|a| a + o)
    }
}
impl Sub<f64> for Lanes {
    type Output = Self;
    #[inline]
    fn sub(self, o: f64) -> Self {
        self.map(|a| a - o)
    }
}
impl Mul<f64> for Lanes {
    type Output = Self;
    #[inline]
    fn mul(self, o: f64) -> Self {
        self.map(|a| a * o)
    }
}
impl Div<f64> for Lanes {
    type Output = Self;
    #[inline]
    fn div(self, o: f64) -> Self {
        self.map(|a| a / o)
    }
}
impl AddAssign for Lanes {
    #[inline]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}
impl SubAssign for Lanes {
    #[inline]
    fn sub_assign(&mut self, o: Self) {
        *self = *self - o;
    }
}
impl MulAssign for Lanes {
    #[inline]
    fn mul_assign(&mut self, o: Self) {
        *self = *self * o;
    }
}

impl Real for Lanes {
    /// Lanes other than the hero need the full ratios `f(θ_lane) / p(θ_hero)`.
    const DIFFERENTIABLE: bool = true;
    /// Lanes are colour channels: the globals are shared by all of them.
    const GLOBALS_CONSTANT: bool = true;
    #[inline]
    fn cst(v: f64) -> Self {
        Self([v; 3])
    }
    #[inline]
    fn val(self) -> f64 {
        self.0[0]
    }
    #[inline]
    fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }
    #[inline]
    fn exp(self) -> Self {
        self.map(f64::exp)
    }
    #[inline]
    fn ln(self) -> Self {
        self.map(f64::ln)
    }
    #[inline]
    fn powi(self, n: i32) -> Self {
        self.map(|a| a.powi(n))
    }
    #[inline]
    fn powf(self, p: f64) -> Self {
        self.map(|a| a.powf(p))
    }
    #[inline]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    #[inline]
    fn max(self, o: Self) -> Self {
        self.zip(o, f64::max)
    }
    #[inline]
    fn min(self, o: Self) -> Self {
        self.zip(o, f64::min)
    }
    #[inline]
    fn exprel(self) -> Self {
        self.map(super::exprel_generic)
    }
    #[inline]
    fn rr_magnitude(weighted: Self, _sampled: f64) -> f64 {
        weighted.0.iter().fold(0.0, |m, x| m.max(x.abs()))
    }
    #[inline]
    fn hero_mis(pr: Self) -> Self {
        let sum = pr.0[0] + pr.0[1] + pr.0[2];
        Self::cst(if sum > 0.0 { 3.0 / sum } else { 0.0 })
    }
}
