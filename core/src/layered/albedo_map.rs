//! Albedo mapping (paper Sec. 5.5, after d'Eon 2022): the single-scattering albedo `c`
//! for which the layered model's *diffuse* reflectance equals a given diffuse reflectance
//! of the basic model, the other parameters held fixed.
//!
//! The basic model splits reflectance into a specular part and a diffuse part scaled by
//! the energy the specular lobe leaves: `R = E_spec + (1 − E_spec) · diffuse`, so
//! `diffuse = (R − E_spec) / (1 − E_spec)`. The layered model's analogue takes the part
//! of its reflectance that went through the slab, relative to what the entry interface
//! did not reflect, averaged over cosine-weighted incident directions on the lit side:
//!
//! `d(c) = ⟨R(c) − R₀⟩ / (1 − ⟨R₀⟩)`,
//!
//! with `R₀` the reflection off the entry interface alone (the zeroth-order term: the
//! model with `max_bounces = 1`). `d` grows monotonically with `c`; it is tabulated on a
//! grid of albedos, estimated with common random numbers so the table is smooth, forced
//! monotone, and inverted by interpolation. Fig. 6 of the paper shows why the identity
//! map is a poor start: `d(c)` is far below `c` for all but the thickest white layers.

use super::slab::{ChannelParams, Slab};
use super::walk::{self, Estimator, Query, WalkConfig};
use crate::math::{Sampler, V3};
use std::f64::consts::PI;

/// Which layer's albedo a map varies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// The front layer, matching the front side's diffuse reflectance.
    Front,
    /// The back layer, matching the back side's diffuse reflectance.
    Back,
    /// Both layers together (a single albedo), matching the front side.
    Both,
}

/// A monotone table `c ↦ d(c)` and its inverse.
#[derive(Clone, Debug)]
pub struct AlbedoMap {
    /// Albedos, increasing, from 0 to just below 1.
    pub albedo: Vec<f64>,
    /// The diffuse reflectance at each albedo, non-decreasing.
    pub diffuse: Vec<f64>,
}

impl AlbedoMap {
    /// Tabulate `d(c)` on `nodes` albedos for the channel `p` (its albedo for `target` is
    /// replaced), with `samples` paths per node.
    pub fn new(
        p: &ChannelParams<f64>,
        target: Target,
        nodes: usize,
        samples: usize,
        seed: u64,
    ) -> Self {
        let nodes = nodes.max(3);
        // Denser near 1, where multiple scattering makes d(c) steep: c = 1 − (1 − x)².
        let albedo: Vec<f64> = (0..nodes)
            .map(|i| {
                let x = i as f64 / (nodes - 1) as f64;
                (1.0 - (1.0 - x) * (1.0 - x)).min(0.999)
            })
            .collect();
        let back_side = target == Target::Back;
        let r0 = mean_reflectance(p, back_side, 1, samples, seed);
        let mut diffuse: Vec<f64> = albedo
            .iter()
            .map(|&c| {
                let mut q = *p;
                match target {
                    Target::Front => q.albedo[0] = c,
                    Target::Back => q.albedo[1] = c,
                    Target::Both => q.albedo = [c, c],
                }
                let r = mean_reflectance(&q, back_side, 4096, samples, seed);
                ((r - r0) / (1.0 - r0)).max(0.0)
            })
            .collect();
        // Monotone by construction of the physics; enforce it against residual noise.
        for i in 1..diffuse.len() {
            if diffuse[i] < diffuse[i - 1] {
                diffuse[i] = diffuse[i - 1];
            }
        }
        Self { albedo, diffuse }
    }

    /// `d(c)` by interpolation.
    pub fn forward(&self, c: f64) -> f64 {
        interpolate(&self.albedo, &self.diffuse, c)
    }

    /// The albedo whose diffuse reflectance is `d`, clamped to the table's range: a
    /// reflectance above what the stack can reach at these thicknesses maps to the
    /// largest tabulated albedo (the fit then has to change the thickness too).
    pub fn invert(&self, d: f64) -> f64 {
        interpolate(&self.diffuse, &self.albedo, d)
    }
}

/// Piecewise-linear interpolation in a non-decreasing `xs`, clamped at the ends.
pub(crate) fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let n = xs.len();
    if n == 0 {
        return 0.0;
    }
    if x <= xs[0] {
        return ys[0];
    }
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    let i = xs.partition_point(|&v| v <= x).clamp(1, n - 1);
    let (x0, x1) = (xs[i - 1], xs[i]);
    if x1 <= x0 {
        return ys[i];
    }
    let t = (x - x0) / (x1 - x0);
    ys[i - 1] + t * (ys[i] - ys[i - 1])
}

/// Reflectance averaged over cosine-weighted incidence on one side, with a limit on the
/// path length. The same seed gives the same incident directions and random numbers
/// for every albedo (common random numbers).
fn mean_reflectance(
    p: &ChannelParams<f64>,
    back_side: bool,
    max_bounces: u32,
    samples: usize,
    seed: u64,
) -> f64 {
    let slab = Slab::new(p);
    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces,
    };
    let mut rng = Sampler::new(seed, 0x00a1_bed0);
    let side = usize::from(back_side);
    let mut sum = 0.0;
    for _ in 0..samples {
        // Cosine-weighted incident direction on the lit side.
        let [u1, u2] = rng.next_2d();
        let r = u1.sqrt();
        let z = (1.0 - u1).max(0.0).sqrt();
        let wi = V3::new(
            r * (2.0 * PI * u2).cos(),
            r * (2.0 * PI * u2).sin(),
            if back_side { -z } else { z },
        );
        sum += walk::sample(&slab, &slab, wi, Query::Albedo, cfg, &mut rng)[side];
    }
    sum / samples.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leafy() -> ChannelParams<f64> {
        ChannelParams {
            albedo: [0.5, 0.5],
            thickness: [1.5, 2.0],
            g: [0.3, 0.3],
            roughness: [0.3, 0.4],
            ior: 1.45,
        }
    }

    #[test]
    fn monotone_invertible_and_not_the_identity() {
        let map = AlbedoMap::new(&leafy(), Target::Both, 12, 4000, 3);
        assert!(map.diffuse.windows(2).all(|w| w[1] >= w[0]));
        // Strictly increasing overall, and well below the identity (paper Fig. 6).
        assert!(map.diffuse[map.diffuse.len() - 1] > map.diffuse[1] + 0.2);
        assert!(
            map.forward(0.8) < 0.8 - 0.1,
            "d(0.8) = {}",
            map.forward(0.8)
        );
        for &d in &[0.05, 0.15, 0.3] {
            let c = map.invert(d);
            assert!((map.forward(c) - d).abs() < 1e-9, "round trip at {d}");
            assert!(c > d, "an albedo of {c} for a diffuse reflectance of {d}");
        }
    }

    #[test]
    fn inversion_reproduces_the_target_diffuse_reflectance() {
        // Independent check: the layered model at the mapped albedo, estimated with fresh
        // random numbers, has the requested diffuse reflectance. The tolerance covers the
        // table's Monte Carlo error (a few 1e-3 at 20k samples) and interpolation.
        let p = leafy();
        let map = AlbedoMap::new(&p, Target::Front, 16, 20_000, 5);
        for &d in &[0.05, 0.12] {
            let c = map.invert(d);
            let mut q = p;
            q.albedo[0] = c;
            let r0 = mean_reflectance(&q, false, 1, 40_000, 99);
            let r = mean_reflectance(&q, false, 4096, 40_000, 99);
            let got = (r - r0) / (1.0 - r0);
            assert!(
                (got - d).abs() < 0.015,
                "target {d}, mapped albedo {c}, got {got}"
            );
        }
    }
}
