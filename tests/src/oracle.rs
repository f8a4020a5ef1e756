//! An analog random walk through the layered stack of `model.md`, written independently
//! of `lamina_core::layered`: it tracks optical depth explicitly, samples every event
//! (no next-event estimation, no pre-integration, no weights: absorption and Smith
//! masking kill the path with their probabilities) and tallies the flux that leaves each
//! side. Only the sampling primitives (GGX visible normals, Fresnel, Henyey–Greenstein),
//! which have their own chi² tests, are shared.
//!
//! Counting is `model.md`'s: every interface reflection or refraction (when `ior ≠ 1`)
//! and every volume scattering is one vertex; a path with more than `max_bounces`
//! vertices contributes nothing.

use lamina_core::bsdf::fresnel::{dielectric, reflect, refract};
use lamina_core::bsdf::{ggx, hg};
use lamina_core::math::{Sampler, V3};

/// One channel of the stack.
#[derive(Clone, Copy, Debug)]
pub struct Stack {
    pub albedo: [f64; 2],
    pub thickness: [f64; 2],
    pub g: [f64; 2],
    pub roughness: [f64; 2],
    pub ior: f64,
}

/// Where a path ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    /// Left through the front (toward +z).
    Front,
    /// Left through the back.
    Back,
    Absorbed,
}

/// Crossing or bouncing off a rough boundary, analog: visible normal, Fresnel choice,
/// then masking of the outgoing direction. `v` points away from the boundary on the
/// incident side, in a frame where that side is `+z`; `eta` is far over near index.
/// Returns the new direction (same frame) or `None` if masked.
fn boundary(v: V3<f64>, alpha: f64, eta: f64, rng: &mut Sampler) -> Option<V3<f64>> {
    let m = ggx::sample_vndf(v, alpha, rng.next_2d());
    let f = dielectric(v.dot(m), eta);
    let out = if rng.next_f64() < f {
        let r = reflect(v, m);
        if r.z <= 0.0 {
            return None;
        }
        r
    } else {
        let t = refract(v, m, eta)?;
        if t.z >= 0.0 {
            return None;
        }
        t
    };
    // Smith masking of the outgoing direction: survive with probability G1.
    let g1 = 1.0 / (1.0 + ggx::lambda(out, alpha));
    if rng.next_f64() < g1 {
        Some(out)
    } else {
        None
    }
}

/// Follow one photon arriving from direction `wi` (pointing toward the light).
pub fn trace(s: &Stack, wi: V3<f64>, max_bounces: u32, rng: &mut Sampler) -> Fate {
    let total = s.thickness[0] + s.thickness[1];
    let matched = s.ior == 1.0;
    let mut vertices = 0u32;
    let mut count = |n: u32| {
        vertices += n;
        vertices <= max_bounces
    };
    // Propagation direction (travel), and optical depth below the front surface.
    let mut dir = -wi;
    let mut depth = if wi.z > 0.0 { 0.0 } else { total };
    // Enter.
    if !matched {
        let from_front = wi.z > 0.0;
        let (v, eta) = if from_front {
            (wi, s.ior)
        } else {
            (wi.flip_z(), s.ior)
        };
        let alpha = if from_front {
            s.roughness[0]
        } else {
            s.roughness[1]
        };
        let Some(out) = boundary(v, alpha, eta, rng) else {
            return Fate::Absorbed;
        };
        if !count(1) {
            return Fate::Absorbed;
        }
        if out.z > 0.0 {
            // Reflected off the outside.
            return if from_front { Fate::Front } else { Fate::Back };
        }
        // `out` points away from the boundary into the slab: that is the travel direction.
        dir = if from_front { out } else { out.flip_z() };
    }
    loop {
        let flight = -(1.0 - rng.next_f64()).ln();
        let new_depth = depth - dir.z * flight;
        if new_depth > 0.0 && new_depth < total {
            depth = new_depth;
            let layer = usize::from(depth > s.thickness[0]);
            if !count(1) || rng.next_f64() >= s.albedo[layer] {
                return Fate::Absorbed;
            }
            dir = hg::sample(dir, s.g[layer], rng.next_2d());
            continue;
        }
        // At a boundary: front if travelling up.
        let at_front = dir.z > 0.0;
        depth = if at_front { 0.0 } else { total };
        if matched {
            return if at_front { Fate::Front } else { Fate::Back };
        }
        // Frame where the incident (inside) side is +z.
        let v = if at_front { -dir.flip_z() } else { -dir };
        let alpha = if at_front {
            s.roughness[0]
        } else {
            s.roughness[1]
        };
        let Some(out) = boundary(v, alpha, 1.0 / s.ior, rng) else {
            return Fate::Absorbed;
        };
        if !count(1) {
            return Fate::Absorbed;
        }
        let out = if at_front { out.flip_z() } else { out };
        if out.z.signum() == dir.z.signum() {
            return if at_front { Fate::Front } else { Fate::Back };
        }
        dir = out;
    }
}
