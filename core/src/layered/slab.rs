//! One colour channel of the layered stack, as a scalar problem in depth.
//!
//! Depth is tracked in a *normalised* coordinate `u`: the front layer spans `u ∈ [0, 1]`,
//! the back layer `u ∈ [1, 2]`. A sampled path is a fixed sequence of `u` values and
//! directions; its optical depths `s(u)` follow the thicknesses. Holding `u` fixed while
//! differentiating keeps the layer boundaries fixed, so the derivative of a path's
//! contribution with respect to a thickness has no boundary term to miss.

use crate::bsdf::dielectric::RoughDielectric;
use crate::math::{Dual, Real};

/// The parameters of one channel: index 0 is the front layer or interface, 1 the back.
#[derive(Clone, Copy, Debug)]
pub struct ChannelParams<T> {
    pub albedo: [T; 2],
    pub thickness: [T; 2],
    pub g: [T; 2],
    pub roughness: [T; 2],
    pub ior: T,
}

/// The order of the partial derivatives in [`ChannelParams::<Dual<9>>::seeded`].
pub const PARAM_NAMES: [&str; 9] = [
    "albedo_front",
    "albedo_back",
    "thickness_front",
    "thickness_back",
    "g_front",
    "g_back",
    "roughness_front",
    "roughness_back",
    "ior",
];

impl<T: Real> ChannelParams<T> {
    /// The values, without derivatives (what paths are sampled with).
    pub fn values(&self) -> ChannelParams<f64> {
        ChannelParams {
            albedo: self.albedo.map(Real::val),
            thickness: self.thickness.map(Real::val),
            g: self.g.map(Real::val),
            roughness: self.roughness.map(Real::val),
            ior: self.ior.val(),
        }
    }
}

impl ChannelParams<f64> {
    /// Every parameter as an independent variable, in [`PARAM_NAMES`]'s order.
    pub fn seeded(&self) -> ChannelParams<Dual<9>> {
        ChannelParams {
            albedo: [Dual::var(self.albedo[0], 0), Dual::var(self.albedo[1], 1)],
            thickness: [
                Dual::var(self.thickness[0], 2),
                Dual::var(self.thickness[1], 3),
            ],
            g: [Dual::var(self.g[0], 4), Dual::var(self.g[1], 5)],
            roughness: [
                Dual::var(self.roughness[0], 6),
                Dual::var(self.roughness[1], 7),
            ],
            ior: Dual::var(self.ior, 8),
        }
    }
}

/// A channel's stack ready for transport: the two interfaces and the two layers.
#[derive(Clone, Copy, Debug)]
pub struct Slab<T> {
    pub albedo: [T; 2],
    pub thickness: [T; 2],
    pub g: [T; 2],
    /// Air above, the slab (index `ior`) below.
    pub front: RoughDielectric<T>,
    /// The slab above, air below: relative index `1/ior`.
    pub back: RoughDielectric<T>,
    /// `ior == 1` exactly: both interfaces are null events (`model.md`).
    pub index_matched: bool,
}

impl<T: Real> Slab<T> {
    pub fn new(p: &ChannelParams<T>) -> Self {
        Self {
            albedo: p.albedo,
            thickness: p.thickness,
            g: p.g,
            front: RoughDielectric::new(p.roughness[0], p.ior),
            back: RoughDielectric::new(p.roughness[1], p.ior.recip()),
            index_matched: p.ior.val() == 1.0,
        }
    }

    /// Total optical depth `T = τ_f + τ_b`.
    #[inline]
    pub fn total_depth(&self) -> T {
        self.thickness[0] + self.thickness[1]
    }

    /// Optical depth at normalised depth `u ∈ [0, 2]`.
    #[inline]
    pub fn depth(&self, u: f64) -> T {
        if u <= 1.0 {
            self.thickness[0] * u
        } else {
            self.thickness[0] + self.thickness[1] * (u - 1.0)
        }
    }

    /// The interface at normalised depth 0 (front) or 2 (back).
    #[inline]
    pub fn interface(&self, back: bool) -> &RoughDielectric<T> {
        if back {
            &self.back
        } else {
            &self.front
        }
    }
}

impl Slab<f64> {
    /// Normalised depth of optical depth `s ∈ [0, T]`.
    #[inline]
    pub fn u_of(&self, s: f64) -> f64 {
        if s <= self.thickness[0] {
            s / self.thickness[0]
        } else {
            (1.0 + (s - self.thickness[0]) / self.thickness[1]).min(2.0)
        }
    }
}

/// The layer (0 front, 1 back) at normalised depth `u`.
#[inline]
pub fn layer_of(u: f64) -> usize {
    usize::from(u > 1.0)
}
