//! From the basic model's fit to the layered model's starting point (paper Sec. 5.5).
//!
//! The basic fit gives, per texel and channel, a front and a back diffuse reflectance
//! `d_f`, `d_b` and a diffuse transmission `t` (`model.md`: the lobes are scaled by the
//! energy the specular lobe leaves, `w = 1 − E_spec`). The layered model's analogues, for
//! single-scattering albedo `c` and optical thickness `τ`, averaged over cosine-weighted
//! incidence (`layered::albedo_map`'s definition, extended to transmission):
//!
//! - `d_s(c, τ) = ⟨R_s − R₀_s⟩ / (1 − ⟨R₀_s⟩)` for light from side `s` (`R₀_s` the
//!   reflection off that side's interface alone, the walk with one vertex), and
//! - `t(c, τ) = ⟨T_f⟩ / (1 − ⟨R₀_f⟩)`: the basic model transmits `w(μi) · t`, and
//!   `1 − ⟨R₀⟩` is the layered stack's `⟨w⟩`.
//!
//! **The rule.** Both layers start with the same optical thickness, `τ_f = τ_b = τ/2`,
//! and, for the thickness choice, the same albedo. On a geometric grid of total
//! thicknesses `τ_k` the three curves are tabulated over the albedo (one table per node,
//! shared by every texel and channel: the channels differ only in albedo and thickness,
//! so the tables are built once, at the basic fit's roughness and ior and `g = 0`, with
//! common random numbers and forced monotone in `c`). Per texel and channel:
//! 1. at each node, the albedo `c_k` whose mean diffuse reflectance `(d_f + d_b)/2`
//!    matches the basic fit's (monotone inversion, as `AlbedoMap`), and the transmission
//!    `t_k = t(c_k, τ_k)` it implies;
//! 2. `τ` where `t_k` crosses the basic fit's transmission, interpolated in `ln τ`
//!    (thicker slabs transmit less at the same reflectance; outside the grid, the end
//!    node nearest in transmission);
//! 3. `albedo_front` = the inversion of `d_f` on the front curve, `albedo_back` of `d_b`
//!    on the back curve, at the two nodes around `τ`, interpolated likewise.
//!
//! The globals keep the basic fit's roughness and ior (the interfaces are the same model
//! in both phases, Sec. 5.5); `g_front = g_back = 0` (isotropic: nothing in the basic
//! fit measures anisotropy, and the fit moves it). Lobes a texel was never seen in
//! (e.g. no back view) take the median of the observed texels.

use super::basic::BasicFit;
use super::{check_cancel, FitError, Monitor};
use crate::layered::albedo_map::{interpolate, AlbedoMap};
use crate::layered::slab::{ChannelParams, Slab};
use crate::layered::walk::{self, Estimator, Query, WalkConfig};
use crate::math::{Sampler, V3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The layered model's global parameters, in `ModelKind::Layered.global_names()` order.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayeredGlobals {
    pub roughness_front: f64,
    pub roughness_back: f64,
    pub g_front: f64,
    pub g_back: f64,
    pub ior: f64,
}

impl LayeredGlobals {
    pub fn to_array(self) -> [f64; 5] {
        [
            self.roughness_front,
            self.roughness_back,
            self.g_front,
            self.g_back,
            self.ior,
        ]
    }
    pub fn from_array(a: [f64; 5]) -> Self {
        Self {
            roughness_front: a[0],
            roughness_back: a[1],
            g_front: a[2],
            g_back: a[3],
            ior: a[4],
        }
    }
}

/// Per texel: `[albedo_front, albedo_back, thickness_front, thickness_back]`, RGB each.
pub type TexelParams = [[f64; 3]; 4];

/// A starting point (or result) of the layered phase: globals and per observed texel
/// parameters, in `Observations::texels` order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayeredStart {
    pub globals: LayeredGlobals,
    pub texels: Vec<TexelParams>,
}

/// Settings of [`albedo_mapping`].
#[derive(Clone, Debug)]
pub struct InitOptions {
    /// Total optical thicknesses `τ_f + τ_b` of the grid, increasing.
    pub thickness_nodes: Vec<f64>,
    /// Albedo nodes per table.
    pub albedo_nodes: usize,
    /// Paths per table entry and side.
    pub samples: usize,
    /// The walk's path-length limit: that of the fit (the paper's 32).
    pub max_bounces: u32,
    pub seed: u64,
}

impl Default for InitOptions {
    fn default() -> Self {
        Self {
            thickness_nodes: (0..9).map(|k| 0.1 * 2f64.powi(k)).collect(),
            albedo_nodes: 16,
            samples: 6000,
            max_bounces: 32,
            seed: 11,
        }
    }
}

/// One thickness node's curves over the albedo grid.
#[derive(Clone, Debug)]
struct Node {
    front: AlbedoMap,
    back: AlbedoMap,
    mean: AlbedoMap,
    /// `t(c)` at the grid's albedos.
    transmission: Vec<f64>,
}

/// Mean reflectance and transmittance for cosine-weighted incidence on one side, with
/// common random numbers (the same `seed` gives the same directions and paths' numbers).
fn mean_albedo(
    p: &ChannelParams<f64>,
    back_side: bool,
    max_bounces: u32,
    samples: usize,
    seed: u64,
) -> (f64, f64) {
    let slab = Slab::new(p);
    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces,
    };
    let mut rng = Sampler::new(seed, 0x1a17_0001 + u64::from(back_side));
    let (mut r, mut t) = (0.0, 0.0);
    for _ in 0..samples {
        let [u1, u2] = rng.next_2d();
        let s = u1.sqrt();
        let z = (1.0 - u1).max(0.0).sqrt();
        let wi = V3::new(
            s * (2.0 * PI * u2).cos(),
            s * (2.0 * PI * u2).sin(),
            if back_side { -z } else { z },
        );
        let f = walk::sample(&slab, &slab, wi, Query::Albedo, cfg, &mut rng);
        let (ri, ti) = if back_side { (1, 0) } else { (0, 1) };
        r += f[ri];
        t += f[ti];
    }
    let n = samples.max(1) as f64;
    (r / n, t / n)
}

fn monotone(mut v: Vec<f64>) -> Vec<f64> {
    for i in 1..v.len() {
        if v[i] < v[i - 1] {
            v[i] = v[i - 1];
        }
    }
    v
}

fn build_node(g: &LayeredGlobals, tau: f64, opts: &InitOptions) -> Node {
    let n = opts.albedo_nodes.max(3);
    // Denser near 1, where multiple scattering makes the curves steep.
    let albedo: Vec<f64> = (0..n)
        .map(|i| {
            let x = i as f64 / (n - 1) as f64;
            (1.0 - (1.0 - x) * (1.0 - x)).min(0.999)
        })
        .collect();
    let stack = |c: f64| ChannelParams {
        albedo: [c, c],
        thickness: [0.5 * tau, 0.5 * tau],
        g: [g.g_front, g.g_back],
        roughness: [g.roughness_front, g.roughness_back],
        ior: g.ior,
    };
    let (s, seed) = (opts.samples, opts.seed);
    let r0_f = mean_albedo(&stack(0.5), false, 1, s, seed).0;
    let r0_b = mean_albedo(&stack(0.5), true, 1, s, seed).0;
    let (mut df, mut db, mut tr) = (Vec::new(), Vec::new(), Vec::new());
    for &c in &albedo {
        let (rf, tf) = mean_albedo(&stack(c), false, opts.max_bounces, s, seed);
        let (rb, _) = mean_albedo(&stack(c), true, opts.max_bounces, s, seed);
        df.push(((rf - r0_f) / (1.0 - r0_f)).max(0.0));
        db.push(((rb - r0_b) / (1.0 - r0_b)).max(0.0));
        tr.push(tf / (1.0 - r0_f));
    }
    let (df, db) = (monotone(df), monotone(db));
    let mean: Vec<f64> = df.iter().zip(&db).map(|(a, b)| 0.5 * (a + b)).collect();
    Node {
        front: AlbedoMap {
            albedo: albedo.clone(),
            diffuse: df,
        },
        back: AlbedoMap {
            albedo: albedo.clone(),
            diffuse: db,
        },
        mean: AlbedoMap {
            albedo,
            diffuse: mean,
        },
        transmission: tr,
    }
}

/// The tables of the rule in the module doc, for one set of globals.
pub struct ThicknessTables {
    tau: Vec<f64>,
    nodes: Vec<Node>,
}

impl ThicknessTables {
    /// Build every node's tables (in parallel over the nodes).
    pub fn new(
        g: &LayeredGlobals,
        opts: &InitOptions,
        monitor: &dyn Monitor,
    ) -> Result<Self, FitError> {
        let tau = opts.thickness_nodes.clone();
        if tau.len() < 2 || tau.windows(2).any(|w| w[1] <= w[0]) || tau[0] <= 0.0 {
            return Err(FitError::Invalid(format!(
                "thickness_nodes must be positive and increasing, at least two: {tau:?}"
            )));
        }
        let mut nodes: Vec<Option<Node>> = vec![None; tau.len()];
        let done = std::sync::atomic::AtomicUsize::new(0);
        crate::par::for_each_indexed(&mut nodes, |k, node| {
            if monitor.cancelled() {
                return;
            }
            *node = Some(build_node(g, tau[k], opts));
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            monitor.progress("albedo mapping", d as u64, tau.len() as u64, None);
        });
        check_cancel(monitor)?;
        let nodes = nodes.into_iter().flatten().collect();
        Ok(Self { tau, nodes })
    }

    /// `[albedo_front, albedo_back, thickness_front, thickness_back]` of one channel for
    /// the basic model's `(d_f, d_b, t)`.
    pub fn map(&self, d_front: f64, d_back: f64, transmission: f64) -> [f64; 4] {
        let dm = 0.5 * (d_front + d_back);
        let t: Vec<f64> = self
            .nodes
            .iter()
            .map(|n| interpolate(&n.mean.albedo, &n.transmission, n.mean.invert(dm)))
            .collect();
        let ln_tau: Vec<f64> = self.tau.iter().map(|x| x.ln()).collect();
        // Position along the grid: k + λ, λ ∈ [0, 1].
        let mut pos = None;
        for k in 0..t.len() - 1 {
            let (a, b) = (t[k] - transmission, t[k + 1] - transmission);
            if a >= 0.0 && b <= 0.0 {
                let lam = if a - b > 0.0 { a / (a - b) } else { 0.0 };
                pos = Some((k, lam));
                break;
            }
        }
        let (k, lam) = pos.unwrap_or_else(|| {
            // No crossing: the node closest in transmission.
            let best = (0..t.len())
                .min_by(|&i, &j| {
                    (t[i] - transmission)
                        .abs()
                        .total_cmp(&(t[j] - transmission).abs())
                })
                .unwrap_or(0);
            if best + 1 < t.len() {
                (best, 0.0)
            } else {
                (best - 1, 1.0)
            }
        });
        let tau = (ln_tau[k] + lam * (ln_tau[k + 1] - ln_tau[k])).exp();
        let (n0, n1) = (&self.nodes[k], &self.nodes[k + 1]);
        let lerp = |a: f64, b: f64| a + lam * (b - a);
        let af = lerp(n0.front.invert(d_front), n1.front.invert(d_front));
        let ab = lerp(n0.back.invert(d_back), n1.back.invert(d_back));
        [af, ab, 0.5 * tau, 0.5 * tau]
    }
}

/// The median of the values where `seen`, or `fallback` when none is.
fn median_where(values: impl Iterator<Item = (f64, bool)>, fallback: f64) -> f64 {
    let mut v: Vec<f64> = values.filter(|(_, s)| *s).map(|(x, _)| x).collect();
    if v.is_empty() {
        return fallback;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

/// Albedo mapping (paper Sec. 5.5): the layered start from a basic fit (see the module
/// doc for the rule).
pub fn albedo_mapping(
    basic: &BasicFit,
    opts: &InitOptions,
    monitor: &dyn Monitor,
) -> Result<LayeredStart, FitError> {
    let globals = LayeredGlobals {
        roughness_front: basic.globals.roughness_front,
        roughness_back: basic.globals.roughness_back,
        g_front: 0.0,
        g_back: 0.0,
        ior: basic.globals.ior,
    };
    if basic.albedos.len() != basic.observed.len() {
        return Err(FitError::Invalid(
            "basic fit: albedos and observed flags differ in length".into(),
        ));
    }
    let tables = ThicknessTables::new(&globals, opts, monitor)?;
    // Fallbacks for lobes a texel was never seen in.
    let mut fallback = [[0.0; 3]; 3];
    for (l, fl) in fallback.iter_mut().enumerate() {
        for (c, f) in fl.iter_mut().enumerate() {
            *f = median_where(
                basic
                    .albedos
                    .iter()
                    .zip(&basic.observed)
                    .map(|(a, s)| (a[l][c], s[l])),
                [0.1, 0.1, 0.05][l],
            );
        }
    }
    let mut texels = vec![[[0.0; 3]; 4]; basic.albedos.len()];
    crate::par::for_each_indexed(&mut texels, |k, out| {
        let (a, seen) = (basic.albedos[k], basic.observed[k]);
        for c in 0..3 {
            let v = |l: usize| {
                if seen[l] {
                    a[l][c].clamp(0.0, 1.0)
                } else {
                    fallback[l][c]
                }
            };
            let m = tables.map(v(0), v(1), v(2));
            for (p, x) in out.iter_mut().zip(m) {
                p[c] = x;
            }
        }
    });
    check_cancel(monitor)?;
    Ok(LayeredStart { globals, texels })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quick() -> InitOptions {
        InitOptions {
            thickness_nodes: (0..7).map(|k| 0.25 * 2f64.powi(k)).collect(),
            albedo_nodes: 12,
            samples: 1500,
            max_bounces: 32,
            seed: 3,
        }
    }

    fn leaf_globals() -> LayeredGlobals {
        LayeredGlobals {
            roughness_front: 0.2,
            roughness_back: 0.45,
            g_front: 0.0,
            g_back: 0.0,
            ior: 1.45,
        }
    }

    #[test]
    fn mapping_reproduces_the_basic_quantities_it_was_given() {
        // Forward-model a layered stack with the tables' own definitions, then map its
        // diffuse reflectances and transmission back: the thickness and albedos must come
        // back close (the tables are Monte Carlo and interpolated).
        let g = leaf_globals();
        let opts = quick();
        let tables = ThicknessTables::new(&g, &opts, &super::super::Silent).unwrap();
        for &(c, tau) in &[(0.8, 2.0), (0.6, 1.0), (0.95, 6.0)] {
            let p = ChannelParams {
                albedo: [c, c],
                thickness: [0.5 * tau, 0.5 * tau],
                g: [0.0, 0.0],
                roughness: [g.roughness_front, g.roughness_back],
                ior: g.ior,
            };
            let (s, seed) = (20_000, 77);
            let r0f = mean_albedo(&p, false, 1, s, seed).0;
            let r0b = mean_albedo(&p, true, 1, s, seed).0;
            let (rf, tf) = mean_albedo(&p, false, 32, s, seed);
            let (rb, _) = mean_albedo(&p, true, 32, s, seed);
            let df = (rf - r0f) / (1.0 - r0f);
            let db = (rb - r0b) / (1.0 - r0b);
            let t = tf / (1.0 - r0f);
            let m = tables.map(df, db, t);
            let tau_got = m[2] + m[3];
            assert!(
                (tau_got / tau).ln().abs() < 0.25,
                "c {c} τ {tau}: got τ {tau_got} (d_f {df}, d_b {db}, t {t})"
            );
            assert!(
                (m[0] - c).abs() < 0.05,
                "c {c} τ {tau}: front albedo {}",
                m[0]
            );
            assert!(
                (m[1] - c).abs() < 0.05,
                "c {c} τ {tau}: back albedo {}",
                m[1]
            );
        }
    }
}
