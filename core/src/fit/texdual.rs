//! A dual number for the texture parameters alone: derivatives with respect to a
//! channel's `albedo_front`, `albedo_back`, `thickness_front`, `thickness_back` (the
//! first four of [`crate::layered::PARAM_NAMES`]), the globals held constant.
//!
//! It differs from [`Dual<4>`] only in telling the walk that the globals carry no
//! derivatives ([`Real::GLOBALS_CONSTANT`]): every factor that depends on roughness, ior
//! or `g` alone (interface and phase-function ratios `f(θ)/p(θ₀)`) then equals its
//! sampling weight, and the walk skips evaluating the interfaces' BSDFs and densities.
//! That is most of a path's cost, so the texture-only gradient of the layered phase is
//! several times cheaper than the full nine-parameter one.

use crate::math::{Dual, Real};
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// Value and derivatives with respect to the four texture parameters of one channel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TexDual(pub Dual<4>);

impl TexDual {
    /// The texture parameter number `i` (0..4) with value `v`.
    pub fn var(v: f64, i: usize) -> Self {
        Self(Dual::var(v, i))
    }
}

macro_rules! binop {
    ($tr:ident, $f:ident) => {
        impl $tr for TexDual {
            type Output = Self;
            #[inline]
            fn $f(self, o: Self) -> Self {
                Self($tr::$f(self.0, o.0))
            }
        }
        impl $tr<f64> for TexDual {
            type Output = Self;
            #[inline]
            fn $f(self, o: f64) -> Self {
                Self($tr::$f(self.0, o))
            }
        }
    };
}
binop!(Add, add);
binop!(Sub, sub);
binop!(Mul, mul);
binop!(Div, div);

impl Neg for TexDual {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self(-self.0)
    }
}
impl AddAssign for TexDual {
    #[inline]
    fn add_assign(&mut self, o: Self) {
        self.0 += o.0;
    }
}
impl SubAssign for TexDual {
    #[inline]
    fn sub_assign(&mut self, o: Self) {
        self.0 -= o.0;
    }
}
impl MulAssign for TexDual {
    #[inline]
    fn mul_assign(&mut self, o: Self) {
        self.0 *= o.0;
    }
}

impl Real for TexDual {
    const DIFFERENTIABLE: bool = true;
    /// The point of this type: roughness, ior and `g` are constants here.
    const GLOBALS_CONSTANT: bool = true;
    #[inline]
    fn cst(v: f64) -> Self {
        Self(Dual::cst(v))
    }
    #[inline]
    fn val(self) -> f64 {
        self.0.v
    }
    #[inline]
    fn sqrt(self) -> Self {
        Self(self.0.sqrt())
    }
    #[inline]
    fn exp(self) -> Self {
        Self(self.0.exp())
    }
    #[inline]
    fn ln(self) -> Self {
        Self(self.0.ln())
    }
    #[inline]
    fn powi(self, n: i32) -> Self {
        Self(self.0.powi(n))
    }
    #[inline]
    fn powf(self, p: f64) -> Self {
        Self(self.0.powf(p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layered::{slab::Slab, walk, ChannelParams, Estimator, Query, WalkConfig};
    use crate::math::{Sampler, V3};

    #[test]
    fn texture_derivatives_equal_the_full_duals() {
        // Same paths (same seed): the four texture derivatives and the value agree with
        // the nine-parameter dual's, to rounding.
        let p = ChannelParams {
            albedo: [0.7, 0.85],
            thickness: [1.2, 2.0],
            g: [0.3, 0.2],
            roughness: [0.25, 0.4],
            ior: 1.45,
        };
        let cfg = WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        };
        let tp = ChannelParams {
            albedo: [TexDual::var(0.7, 0), TexDual::var(0.85, 1)],
            thickness: [TexDual::var(1.2, 2), TexDual::var(2.0, 3)],
            g: p.g.map(TexDual::cst),
            roughness: p.roughness.map(TexDual::cst),
            ior: TexDual::cst(p.ior),
        };
        let (s_full, s_tex, s0) = (Slab::new(&p.seeded()), Slab::new(&tp), Slab::new(&p));
        for (wi, wo) in [
            (V3::new(0.3, 0.1, 0.95), V3::new(-0.4, 0.2, 0.89)),
            (V3::new(0.3, 0.1, 0.95), V3::new(-0.4, 0.2, -0.89)),
        ] {
            let (wi, wo) = (wi.normalize(), wo.normalize());
            let (mut r1, mut r2) = (Sampler::new(3, 1), Sampler::new(3, 1));
            let (mut a, mut b) = (Dual::<9>::cst(0.0), TexDual::cst(0.0));
            for _ in 0..500 {
                a += walk::sample(&s_full, &s0, wi, Query::Point { wo }, cfg, &mut r1)[0];
                b += walk::sample(&s_tex, &s0, wi, Query::Point { wo }, cfg, &mut r2)[0];
            }
            assert!((a.v - b.0.v).abs() <= 1e-9 * a.v.abs(), "{} {}", a.v, b.0.v);
            for i in 0..4 {
                assert!(
                    (a.d[i] - b.0.d[i]).abs() <= 1e-9 * a.d[i].abs().max(1e-12),
                    "parameter {i}: {} vs {}",
                    a.d[i],
                    b.0.d[i]
                );
            }
        }
    }
}
