//! Three values carried through one computation: the colour channels of a path that is
//! sampled once with one channel's parameters (hero-wavelength sampling, Wilkie et al.
//! 2014) and evaluated for all three. Each lane is any [`Real`]: plain values for the
//! renderer, dual numbers (each lane's derivatives with respect to its own channel's
//! parameters) for the layered fit's gradients.

use super::Real;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// One value per colour channel; [`Real::val`] is lane 0. Branches in the models are made
/// on quantities that are equal in every lane (directions, global parameters), and
/// [`Real::abs`], [`Real::max`], [`Real::min`] and [`Real::exprel`] work per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lanes<T = f64>(pub [T; 3]);

impl<T: Real> Lanes<T> {
    #[inline(always)]
    fn map(self, f: impl Fn(T) -> T) -> Self {
        Self([f(self.0[0]), f(self.0[1]), f(self.0[2])])
    }
    #[inline(always)]
    fn zip(self, o: Self, f: impl Fn(T, T) -> T) -> Self {
        Self([
            f(self.0[0], o.0[0]),
            f(self.0[1], o.0[1]),
            f(self.0[2], o.0[2]),
        ])
    }
}

impl<T: Real> Add for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        self.zip(o, |a, b| a + b)
    }
}
impl<T: Real> Sub for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        self.zip(o, |a, b| a - b)
    }
}
impl<T: Real> Mul for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        self.zip(o, |a, b| a * b)
    }
}
impl<T: Real> Div for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        self.zip(o, |a, b| a / b)
    }
}
impl<T: Real> Neg for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.map(|a| -a)
    }
}
impl<T: Real> Add<f64> for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: f64) -> Self {
        self.map(|a| a + o)
    }
}
impl<T: Real> Sub<f64> for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: f64) -> Self {
        self.map(|a| a - o)
    }
}
impl<T: Real> Mul<f64> for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: f64) -> Self {
        self.map(|a| a * o)
    }
}
impl<T: Real> Div<f64> for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: f64) -> Self {
        self.map(|a| a / o)
    }
}
impl<T: Real> AddAssign for Lanes<T> {
    #[inline(always)]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}
impl<T: Real> SubAssign for Lanes<T> {
    #[inline(always)]
    fn sub_assign(&mut self, o: Self) {
        *self = *self - o;
    }
}
impl<T: Real> MulAssign for Lanes<T> {
    #[inline(always)]
    fn mul_assign(&mut self, o: Self) {
        *self = *self * o;
    }
}

impl<T: Real> Real for Lanes<T> {
    /// Lanes other than the hero need the full ratios `f(θ_lane) / p(θ_hero)`.
    const DIFFERENTIABLE: bool = true;
    /// Lanes are colour channels: the globals are shared by all of them, and constant
    /// unless the lanes carry their derivatives.
    const GLOBALS_CONSTANT: bool = T::GLOBALS_CONSTANT;
    #[inline(always)]
    fn cst(v: f64) -> Self {
        Self([T::cst(v); 3])
    }
    #[inline(always)]
    fn val(self) -> f64 {
        self.0[0].val()
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(T::sqrt)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        self.map(T::exp)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        self.map(T::ln)
    }
    #[inline(always)]
    fn powi(self, n: i32) -> Self {
        self.map(|a| a.powi(n))
    }
    #[inline(always)]
    fn powf(self, p: f64) -> Self {
        self.map(|a| a.powf(p))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(T::abs)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        self.zip(o, T::max)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        self.zip(o, T::min)
    }
    #[inline(always)]
    fn exprel(self) -> Self {
        self.map(T::exprel)
    }
}
