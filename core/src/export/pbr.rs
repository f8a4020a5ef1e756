//! From Lamina's appearance models (`model.md`) to glTF's metallic-roughness material with
//! `KHR_materials_diffuse_transmission`: the per-texel diffuse reflectance and
//! transmittance of a material, and how they are split into glTF's base colour,
//! diffuse-transmission strength and diffuse-transmission colour.
//!
//! ## What glTF can express
//! glTF's dielectric BSDF (spec Appendix B, with the extension's normative change) is
//!
//! `fresnel_mix(ior, base = mix(diffuse_brdf(baseColor), diffuse_btdf(dtColor), t),
//!              layer = specular_brdf(α = roughness²))`
//!
//! i.e. a GGX specular lobe on top, and below it, weighted by what the Fresnel term leaves,
//! a Lambertian lobe that reflects `(1 − t) · baseColor` and transmits `t · dtColor`, with
//! one scalar `t` (`diffuseTransmissionFactor × diffuseTransmissionTexture.a`) per texel and
//! RGB colours in [0, 1]. The basic model has the same structure (`model.md`: reflection
//! `f_spec + w · diffuse_s / π`, transmission `w · transmission / π`, `w = 1 − E_spec`), so
//! the part below the specular lobe maps one to one: reflect `d = diffuse_s`, transmit
//! `T = transmission`.
//!
//! ## The split ([`split_diffuse`])
//! Given `d` and `T` (RGB), find `t ∈ [0, 1]`, `B, C ∈ [0, 1]³` with `(1 − t) · B = d` and
//! `t · C = T`. This is exact iff `max(T) ≤ t ≤ 1 − max(d)`, i.e. iff
//! `max(d) + max(T) ≤ 1`. Then we take the smallest such `t = max(T)`: the transmission
//! colour then spans the full 8-bit range (`max(C) = 1`), and the base colour is inflated
//! the least (`B = d / (1 − t)`), so a viewer that ignores the extension shows the
//! reflectance closest to the true one. Otherwise (a texel that reflects one colour and
//! transmits another, both strongly) no exact split exists; we take the `t` minimising
//! `Σ_c (max(0, d_c − (1 − t))² + max(0, T_c − t)²)`, the squared error of reflectance and
//! transmittance with `B = min(1, d / (1 − t))`, `C = min(1, T / t)` (a convex function of
//! `t`, minimised by bisection on its derivative).
//!
//! ## The layered model ([`LayeredTable`])
//! The layered model's diffuse part is defined as in the albedo mapping (paper Sec. 5.5,
//! [`crate::layered::albedo_map`]): with `R`, `T` its reflectance and transmittance
//! averaged over cosine-weighted incidence on the lit side (the hemispherical albedos a
//! Lambertian lobe is matched by) and `R₀` the reflectance of the entry interface alone
//! (the stack with a black opaque volume; for `ior > 1` the same as the mapping's walk with
//! `max_bounces = 1`, and 0 at `ior = 1`),
//! `d = (R − R₀) / (1 − R₀)`, `T' = T / (1 − R₀)` — what reaches below the specular layer,
//! relative to what the interface lets through, exactly like the basic model's `w`. By
//! reciprocity the bi-hemispherical transmittance is the same lit from either side, as in
//! glTF's symmetric diffuse BTDF.
//!
//! Each colour channel is an independent scalar problem of four per-texel numbers
//! (albedo and optical thickness of the two layers) and the shared globals, so one table
//! serves every texel and channel: `d` and `T'` are estimated by Monte Carlo on a grid
//! over the material's own range of those four numbers (in `−ln(1 − albedo)` and
//! `ln(thickness)`, where they vary smoothly), then interpolated multilinearly per texel.
//! An axis the material does not vary has one node. The cost is `nodes⁴ × samples` walks,
//! whatever the texture size; the error is the table's Monte Carlo error plus the
//! interpolation error (see the tests).

use crate::bundle::Side;
use crate::layered::walk::{self, Estimator, Query, WalkConfig};
use crate::layered::{ChannelParams, Slab};
use crate::material::{Material, ModelKind};
use crate::math::{Sampler, V3};
use std::f64::consts::PI;

/// One texel's glTF diffuse parameters (linear, each in [0, 1]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiffuseSplit {
    /// `baseColor`.
    pub base_color: [f64; 3],
    /// `diffuseTransmission` (the strength `t`).
    pub transmission_factor: f64,
    /// `diffuseTransmissionColor`.
    pub transmission_color: [f64; 3],
}

impl DiffuseSplit {
    /// The diffuse reflectance `(1 − t) · baseColor` glTF gives.
    pub fn reflectance(&self) -> [f64; 3] {
        self.base_color
            .map(|b| (1.0 - self.transmission_factor) * b)
    }
    /// The diffuse transmittance `t · diffuseTransmissionColor` glTF gives.
    pub fn transmittance(&self) -> [f64; 3] {
        self.transmission_color
            .map(|c| self.transmission_factor * c)
    }
}

fn max3(v: [f64; 3]) -> f64 {
    v[0].max(v[1]).max(v[2])
}

/// Splits a diffuse reflectance `d` and transmittance `t` (RGB, below the specular
/// layer) into glTF's `baseColor`, `diffuseTransmission` and `diffuseTransmissionColor`
/// (module doc, "The split"). Inputs are clamped to [0, 1] first.
pub fn split_diffuse(reflect: [f64; 3], transmit: [f64; 3]) -> DiffuseSplit {
    let clamp = |v: [f64; 3]| {
        v.map(|x| {
            if x.is_finite() {
                x.clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
    };
    let (d, tr) = (clamp(reflect), clamp(transmit));
    let (md, mt) = (max3(d), max3(tr));
    let t = if md + mt <= 1.0 {
        mt
    } else {
        // d/dt of the squared error: Σ 2·max(0, d_c − 1 + t) − 2·max(0, T_c − t), increasing
        // in t; negative at t = 0 unless nothing is transmitted, positive at t = 1 unless
        // nothing is reflected. Bisection to well below 8-bit resolution.
        let slope = |t: f64| -> f64 {
            (0..3)
                .map(|c| (d[c] - 1.0 + t).max(0.0) - (tr[c] - t).max(0.0))
                .sum()
        };
        let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
        for _ in 0..48 {
            let mid = 0.5 * (lo + hi);
            if slope(mid) < 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    };
    let base_color = d.map(|x| {
        if t < 1.0 {
            (x / (1.0 - t)).min(1.0)
        } else {
            0.0
        }
    });
    let transmission_color = if t > 0.0 {
        tr.map(|x| (x / t).min(1.0))
    } else {
        // Nothing is transmitted; the colour is irrelevant. White keeps the texture tidy.
        [1.0; 3]
    };
    DiffuseSplit {
        base_color,
        transmission_factor: t,
        transmission_color,
    }
}

/// How the layered model's diffuse albedos are estimated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayeredSettings {
    /// Nodes per varying axis of the table (≥ 2; 1 for an axis the material does not vary).
    pub nodes: usize,
    /// Path samples per table node.
    pub samples: u64,
    pub seed: u64,
}

/// Largest path length of the table's walks: converged (`model.md`: ≥ 1024).
const MAX_BOUNCES: u32 = 1024;
/// Samples of the interface-only reflectance `R₀`, relative to a node's.
const R0_SAMPLE_FACTOR: u64 = 16;

/// The axes of the table: `−ln(1 − albedo_front)`, `−ln(1 − albedo_back)`,
/// `ln(thickness_front)`, `ln(thickness_back)`.
/// Albedos are clamped to `[0, 1 − 10⁻⁶]` and thicknesses to `≥ 10⁻⁹` so that the axes
/// stay finite.
fn to_axes(albedo: [f64; 2], thickness: [f64; 2]) -> [f64; 4] {
    let a = albedo.map(|a| -(1.0 - a.clamp(0.0, 1.0 - 1e-6)).ln());
    let t = thickness.map(|t| t.max(1e-9).ln());
    [a[0], a[1], t[0], t[1]]
}

fn from_axes(x: [f64; 4]) -> ([f64; 2], [f64; 2]) {
    (
        [1.0 - (-x[0]).exp(), 1.0 - (-x[1]).exp()],
        [x[2].exp(), x[3].exp()],
    )
}

/// A cosine-weighted direction on side `side` (`z > 0` for the front).
fn cosine_direction(rng: &mut Sampler, side: Side) -> V3<f64> {
    let [u1, u2] = rng.next_2d();
    let r = u1.sqrt();
    let z = (1.0 - u1).max(0.0).sqrt();
    let (s, c) = (2.0 * PI * u2).sin_cos();
    V3::new(r * c, r * s, if side == Side::Front { z } else { -z })
}

/// A Monte Carlo mean and its standard error.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Mean {
    pub mean: f64,
    pub stderr: f64,
}

#[derive(Clone, Copy, Default)]
struct Moments {
    sum: f64,
    sum_sq: f64,
}

impl Moments {
    fn add(&mut self, x: f64) {
        self.sum += x;
        self.sum_sq += x * x;
    }
    fn finish(self, n: u64) -> Mean {
        let n = n.max(1) as f64;
        let mean = self.sum / n;
        let var = (self.sum_sq / n - mean * mean).max(0.0);
        Mean {
            mean,
            stderr: (var / (n - 1.0).max(1.0)).sqrt(),
        }
    }
}

/// Reflectance, transmittance and their sum for one channel, lit with cosine-weighted
/// incidence on `side`, `max_bounces` vertices at most, `samples` paths.
fn hemispherical_albedo(
    p: &ChannelParams<f64>,
    side: Side,
    max_bounces: u32,
    samples: u64,
    seed: u64,
    stream: u64,
) -> [Mean; 3] {
    let slab = Slab::new(p);
    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces,
    };
    let mut rng = Sampler::new(seed, stream);
    let lit = usize::from(side == Side::Back);
    let mut m = [Moments::default(); 3];
    for _ in 0..samples {
        let wi = cosine_direction(&mut rng, side);
        let out = walk::sample(&slab, &slab, wi, Query::Albedo, cfg, &mut rng);
        m[0].add(out[lit]);
        m[1].add(out[1 - lit]);
        m[2].add(out[0] + out[1]);
    }
    m.map(|x| x.finish(samples))
}

/// `d` and `T'` (module doc) of one channel of the layered model, lit from `side`,
/// estimated directly with `samples` paths (and `R₀` with `16 × samples`), with their
/// standard errors.
pub fn layered_diffuse(
    p: &ChannelParams<f64>,
    side: Side,
    samples: u64,
    seed: u64,
    stream: u64,
) -> (Mean, Mean) {
    let r0 = interface_reflectance(p, side, samples * R0_SAMPLE_FACTOR, seed);
    let [r, t, _] = hemispherical_albedo(p, side, MAX_BOUNCES, samples, seed, stream);
    let (d, tt) = diffuse_of(r.mean, t.mean, r0.mean);
    let k = 1.0 / (1.0 - r0.mean).max(1e-9);
    (
        Mean {
            mean: d,
            stderr: k * r.stderr.hypot(r0.stderr),
        },
        Mean {
            mean: tt,
            stderr: k * t.stderr,
        },
    )
}

/// `R₀`: the reflectance of the lit side's interface alone — the stack with a black,
/// opaque volume (albedo 0, optical thickness 10³), so that nothing comes back from below.
/// For `ior > 1` this is the walk's first vertex reflecting (what the albedo mapping's
/// `max_bounces = 1` gives); at `ior = 1` the interfaces vanish and it is 0.
fn interface_reflectance(p: &ChannelParams<f64>, side: Side, samples: u64, seed: u64) -> Mean {
    let black = ChannelParams {
        albedo: [0.0, 0.0],
        thickness: [1e3, 1e3],
        ..*p
    };
    hemispherical_albedo(&black, side, MAX_BOUNCES, samples, seed, u64::MAX)[0]
}

fn diffuse_of(r: f64, t: f64, r0: f64) -> (f64, f64) {
    let k = 1.0 / (1.0 - r0).max(1e-9);
    (((r - r0) * k).max(0.0), (t * k).max(0.0))
}

/// The layered model's `(d, T')` on a grid over a material's parameter range, shared by
/// all texels and channels (module doc).
#[derive(Clone, Debug)]
pub struct LayeredTable {
    /// Per axis: the node coordinates (increasing; one node for a constant axis).
    axes: [Vec<f64>; 4],
    /// `(d, T')` per node, the last axis fastest.
    values: Vec<(f64, f64)>,
}

impl LayeredTable {
    /// Tabulates `(d, T')` for the globals of `base` (its albedos and thicknesses are
    /// replaced by the nodes'), lit from `side`, over the box `[lo, hi]` of
    /// `(albedo_front, albedo_back, thickness_front, thickness_back)`. `progress(done,
    /// total)` is called as nodes finish.
    pub fn new(
        base: &ChannelParams<f64>,
        side: Side,
        lo: [f64; 4],
        hi: [f64; 4],
        settings: LayeredSettings,
        progress: &(dyn Fn(usize, usize) + Sync),
    ) -> Self {
        let xl = to_axes([lo[0], lo[1]], [lo[2], lo[3]]);
        let xh = to_axes([hi[0], hi[1]], [hi[2], hi[3]]);
        let n = settings.nodes.max(2);
        let axes: [Vec<f64>; 4] = std::array::from_fn(|k| {
            let (a, b) = (xl[k].min(xh[k]), xl[k].max(xh[k]));
            if b - a <= 1e-9 * (1.0 + a.abs()) {
                vec![a]
            } else {
                (0..n)
                    .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
                    .collect()
            }
        });
        let dims: [usize; 4] = std::array::from_fn(|k| axes[k].len());
        let total: usize = dims.iter().product();
        let r0 = interface_reflectance(
            base,
            side,
            settings.samples * R0_SAMPLE_FACTOR,
            settings.seed,
        )
        .mean;
        let mut values = vec![(0.0, 0.0); total];
        // In batches, so that progress can be reported between them.
        let batch = 64;
        let mut done = 0;
        progress(0, total);
        for (b, chunk) in values.chunks_mut(batch).enumerate() {
            crate::par::for_each_indexed(chunk, |i, v| {
                let index = b * batch + i;
                let mut rest = index;
                let mut x = [0.0; 4];
                for k in (0..4).rev() {
                    x[k] = axes[k][rest % dims[k]];
                    rest /= dims[k];
                }
                let (albedo, thickness) = from_axes(x);
                let p = ChannelParams {
                    albedo: albedo.map(|a| a.clamp(0.0, 0.999_999)),
                    thickness,
                    ..*base
                };
                let [r, t, _] = hemispherical_albedo(
                    &p,
                    side,
                    MAX_BOUNCES,
                    settings.samples,
                    settings.seed,
                    index as u64,
                );
                *v = diffuse_of(r.mean, t.mean, r0);
            });
            done += chunk.len();
            progress(done, total);
        }
        Self { axes, values }
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// `(d, T')` at the given albedos and thicknesses, interpolated multilinearly in the
    /// table's coordinates (clamped to its box).
    pub fn eval(&self, albedo: [f64; 2], thickness: [f64; 2]) -> (f64, f64) {
        let x = to_axes(albedo, thickness);
        // Per axis: the lower node and the weight of the upper one.
        let mut cell = [(0usize, 0.0f64); 4];
        for k in 0..4 {
            let a = &self.axes[k];
            if a.len() < 2 {
                continue;
            }
            let (first, last) = (a[0], a[a.len() - 1]);
            let xk = if x[k].is_finite() {
                x[k].clamp(first, last)
            } else if x[k] > 0.0 {
                last
            } else {
                first
            };
            let i = a.partition_point(|&v| v <= xk).clamp(1, a.len() - 1) - 1;
            let w = ((xk - a[i]) / (a[i + 1] - a[i])).clamp(0.0, 1.0);
            cell[k] = (i, w);
        }
        let dims: [usize; 4] = std::array::from_fn(|k| self.axes[k].len());
        let (mut d, mut t) = (0.0, 0.0);
        for corner in 0..16usize {
            let mut weight = 1.0;
            let mut index = 0;
            for k in 0..4 {
                let up = (corner >> k) & 1;
                let (i, w) = cell[k];
                if dims[k] < 2 && up == 1 {
                    weight = 0.0;
                    break;
                }
                weight *= if dims[k] < 2 {
                    1.0
                } else if up == 1 {
                    w
                } else {
                    1.0 - w
                };
                index = index * dims[k] + (i + up).min(dims[k] - 1);
            }
            if weight > 0.0 {
                let v = self.values[index];
                d += weight * v.0;
                t += weight * v.1;
            }
        }
        (d, t)
    }
}

/// Per texel (row-major, `width × height`): the diffuse reflectance of side `side` and
/// the diffuse transmittance below the specular layer (module doc), for texels inside the
/// mask; `None` outside it.
pub fn diffuse_albedos(
    m: &Material,
    side: Side,
    settings: LayeredSettings,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<Option<([f64; 3], [f64; 3])>> {
    let (w, h) = (m.width, m.height);
    let inside = |i: usize, j: usize| m.mask.is_set(i, j);
    match m.model {
        ModelKind::Basic => {
            let name = match side {
                Side::Front => "diffuse_front",
                Side::Back => "diffuse_back",
            };
            (0..w * h)
                .map(|k| {
                    let (i, j) = (k % w, k / w);
                    inside(i, j).then(|| {
                        let p = m.basic_at(i, j);
                        let d = match name {
                            "diffuse_front" => p.diffuse_front,
                            _ => p.diffuse_back,
                        };
                        (d, p.transmission)
                    })
                })
                .collect()
        }
        ModelKind::Layered => {
            // The box of the four per-channel numbers over the mask.
            let mut lo = [f64::INFINITY; 4];
            let mut hi = [f64::NEG_INFINITY; 4];
            let mut any = false;
            for j in 0..h {
                for i in 0..w {
                    if !inside(i, j) {
                        continue;
                    }
                    let p = m.layered_at(i, j);
                    for c in 0..3 {
                        let ch = p.channel(c);
                        let v = [ch.albedo[0], ch.albedo[1], ch.thickness[0], ch.thickness[1]];
                        for k in 0..4 {
                            lo[k] = lo[k].min(v[k]);
                            hi[k] = hi[k].max(v[k]);
                        }
                        any = true;
                    }
                }
            }
            if !any {
                return vec![None; w * h];
            }
            let g = m.layered_at(0, 0).channel(0);
            let table = LayeredTable::new(&g, side, lo, hi, settings, progress);
            (0..w * h)
                .map(|k| {
                    let (i, j) = (k % w, k / w);
                    inside(i, j).then(|| {
                        let p = m.layered_at(i, j);
                        let mut d = [0.0; 3];
                        let mut t = [0.0; 3];
                        for c in 0..3 {
                            let ch = p.channel(c);
                            (d[c], t[c]) = table.eval(ch.albedo, ch.thickness);
                        }
                        (d, t)
                    })
                })
                .collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn split_is_exact_when_feasible() {
        let cases = [
            ([0.07, 0.13, 0.05], [0.03, 0.11, 0.005]),
            ([0.6, 0.6, 0.58], [0.24, 0.25, 0.22]),
            ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
            ([0.3, 0.2, 0.1], [0.0, 0.0, 0.0]),
            ([0.0, 0.0, 0.0], [0.5, 0.9, 0.2]),
        ];
        for (d, t) in cases {
            let s = split_diffuse(d, t);
            assert!(close(s.reflectance(), d, 1e-12), "{d:?} {t:?}: {s:?}");
            assert!(close(s.transmittance(), t, 1e-12), "{d:?} {t:?}: {s:?}");
            assert!((0.0..=1.0).contains(&s.transmission_factor));
            for v in s.base_color.iter().chain(&s.transmission_color) {
                assert!((0.0..=1.0).contains(v), "{s:?}");
            }
            // The smallest exact t: the transmission colour peaks at 1 when anything is
            // transmitted.
            if max3(t) > 0.0 {
                assert!((max3(s.transmission_color) - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn split_minimises_the_error_when_infeasible() {
        // Reflects red strongly and transmits green strongly: max d + max T = 1.5.
        let (d, t) = ([0.8, 0.1, 0.1], [0.1, 0.7, 0.1]);
        let s = split_diffuse(d, t);
        let err = |tt: f64| -> f64 {
            let b = d.map(|x| (x / (1.0 - tt)).min(1.0));
            let c = t.map(|x| (x / tt).min(1.0));
            (0..3)
                .map(|k| ((1.0 - tt) * b[k] - d[k]).powi(2) + (tt * c[k] - t[k]).powi(2))
                .sum()
        };
        let best = err(s.transmission_factor);
        for k in 1..100 {
            let tt = k as f64 / 100.0;
            assert!(best <= err(tt) + 1e-12, "t = {tt} beats {s:?}");
        }
        // The symmetric case lands in the middle, with both errors equal.
        assert!((s.transmission_factor - 0.45).abs() < 1e-9, "{s:?}");
    }

    fn leafy(albedo: f64, thickness: f64) -> ChannelParams<f64> {
        ChannelParams {
            albedo: [albedo, albedo * 0.9],
            thickness: [thickness, thickness * 1.3],
            g: [0.3, 0.2],
            roughness: [0.2, 0.45],
            ior: 1.45,
        }
    }

    #[test]
    fn index_matched_white_slab_conserves_energy() {
        // ior 1, albedo 1: R₀ = 0 and R + T = 1 (white furnace, `model.md`).
        let mut p = leafy(1.0, 1.0);
        p.albedo = [1.0, 1.0];
        p.ior = 1.0;
        let [r, t, sum] = hemispherical_albedo(&p, Side::Front, MAX_BOUNCES, 20_000, 1, 0);
        assert!((sum.mean - 1.0).abs() < 5.0 * sum.stderr, "R + T = {sum:?}");
        assert!(r.mean > 0.1 && t.mean > 0.1, "R {r:?}, T {t:?}");
        assert_eq!(interface_reflectance(&p, Side::Front, 20_000, 1).mean, 0.0);
        // With an interface: the same as the walk's first vertex alone (`max_bounces = 1`).
        p.ior = 1.45;
        let r0 = interface_reflectance(&p, Side::Front, 20_000, 1);
        let first = hemispherical_albedo(&p, Side::Front, 1, 20_000, 2, 5)[0];
        assert!(r0.mean > 0.03 && r0.mean < 0.15, "{r0:?}");
        let tol = 5.0 * r0.stderr.hypot(first.stderr);
        assert!((r0.mean - first.mean).abs() < tol, "{r0:?} vs {first:?}");
    }

    #[test]
    fn table_matches_direct_estimates() {
        // A box like the leaf's range; fresh random numbers for the direct estimates.
        let base = leafy(0.5, 1.0);
        let (lo, hi) = ([0.3, 0.3, 0.8, 0.8], [0.95, 0.95, 4.0, 4.0]);
        let settings = LayeredSettings {
            nodes: 5,
            samples: 3000,
            seed: 7,
        };
        let table = LayeredTable::new(&base, Side::Front, lo, hi, settings, &|_, _| {});
        assert_eq!(table.len(), 625);
        let n = 20_000u64;
        for (k, &(a, b, ta, tb)) in [
            (0.5, 0.5, 1.0, 1.0),
            (0.9, 0.7, 2.5, 1.1),
            (0.35, 0.93, 0.9, 3.7),
        ]
        .iter()
        .enumerate()
        {
            let p = ChannelParams {
                albedo: [a, b],
                thickness: [ta, tb],
                ..base
            };
            let (d, t) = layered_diffuse(&p, Side::Front, n, 99, 1000 + k as u64);
            // The table's node error: a node has 3000 samples against the direct
            // estimate's 20 000, so about √(20000/3000) ≈ 2.6 times its standard error
            // (an interpolated value, a weighted mean of nodes, has at most that).
            let (dt, tt) = table.eval([a, b], [ta, tb]);
            let node = (n as f64 / 3000.0).sqrt();
            for (what, direct, tab) in [("d", d, dt), ("T", t, tt)] {
                let sigma = direct.stderr * (1.0 + node * node).sqrt();
                // 4σ plus an allowance for the multilinear interpolation.
                let tol = 4.0 * sigma + 0.003;
                assert!(
                    (direct.mean - tab).abs() < tol,
                    "{what} at {:?}: direct {direct:?}, table {tab}, tol {tol}",
                    (a, b, ta, tb)
                );
            }
        }
    }
}
