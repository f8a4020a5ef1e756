//! A 3-vector over any [`Real`], for directions in a local shading frame.

use super::Real;
use std::ops::{Add, Mul, Neg, Sub};

/// A 3-vector. Directions in the models are in the local frame of `model.md`:
/// `+z` is the front side's normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct V3<T> {
    pub x: T,
    pub y: T,
    pub z: T,
}

impl<T: Real> V3<T> {
    #[inline]
    pub fn new(x: T, y: T, z: T) -> Self {
        Self { x, y, z }
    }
    #[inline]
    pub fn dot(self, o: Self) -> T {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline]
    pub fn length(self) -> T {
        self.dot(self).sqrt()
    }
    #[inline]
    pub fn normalize(self) -> Self {
        self * self.length().recip()
    }
    #[inline]
    pub fn cross(self, o: Self) -> Self {
        Self::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }
    /// The same vector with every component a constant of type `U`.
    #[inline]
    pub fn cast<U: Real>(self) -> V3<U> {
        V3::new(
            U::cst(self.x.val()),
            U::cst(self.y.val()),
            U::cst(self.z.val()),
        )
    }
    /// The values, without derivatives.
    #[inline]
    pub fn val(self) -> V3<f64> {
        V3::new(self.x.val(), self.y.val(), self.z.val())
    }
    /// Mirror through the `z = 0` plane (the back side seen as a front side).
    #[inline]
    pub fn flip_z(self) -> Self {
        Self::new(self.x, self.y, -self.z)
    }
}

impl V3<f64> {
    pub fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
    /// Two unit vectors that complete `self` (unit) to an orthonormal basis
    /// (Duff et al. 2017, "Building an orthonormal basis, revisited").
    pub fn basis(self) -> (Self, Self) {
        let sign = 1.0f64.copysign(self.z);
        let a = -1.0 / (sign + self.z);
        let b = self.x * self.y * a;
        (
            Self::new(1.0 + sign * self.x * self.x * a, sign * b, -sign * self.x),
            Self::new(b, sign + self.y * self.y * a, -self.y),
        )
    }
}

impl<T: Real> Add for V3<T> {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl<T: Real> Sub for V3<T> {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl<T: Real> Neg for V3<T> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self::new(-self.x, -self.y, -self.z)
    }
}
impl<T: Real> Mul<T> for V3<T> {
    type Output = Self;
    #[inline]
    fn mul(self, s: T) -> Self {
        Self::new(self.x * s, self.y * s, self.z * s)
    }
}
