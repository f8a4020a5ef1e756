//! The position-free layered model (paper Sec. 5.3–5.4; Guo et al. 2018), exactly as
//! `model.md` defines it: air | rough dielectric (front) | volume layer front | volume
//! layer back | rough dielectric (back) | air, each colour channel an independent scalar
//! problem, estimated by Monte Carlo with the `naive` or the `preintegrated` estimator.
//!
//! - [`slab`]: one channel's stack and the normalised depth coordinate;
//! - [`walk`]: one path sample (point or albedo query), generic over [`Real`] so the same
//!   code gives forward-mode derivatives;
//! - [`preintegral`]: the closed-form last-distance integrals and their derivation;
//! - this module: batches of samples, split into fixed chunks so that results are
//!   reproducible for a seed whatever the number of threads.

pub mod albedo_map;
pub mod preintegral;
pub mod slab;
pub mod walk;

pub use slab::{ChannelParams, Slab, PARAM_NAMES};
pub use walk::{Estimator, Query, WalkConfig};

use crate::math::{Dual, Lanes, Real, Sampler, V3};
use serde::{Deserialize, Serialize};

/// The layered model's parameters at one point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayeredParams {
    /// Single-scattering albedo of the front volume layer, RGB in [0, 1).
    pub albedo_front: [f64; 3],
    /// Optical thickness τ = σt·d of the front layer, RGB, > 0.
    pub thickness_front: [f64; 3],
    pub albedo_back: [f64; 3],
    pub thickness_back: [f64; 3],
    /// Henyey–Greenstein mean cosine of the front layer.
    pub g_front: f64,
    pub g_back: f64,
    /// GGX alpha of the front interface.
    pub roughness_front: f64,
    pub roughness_back: f64,
    pub ior: f64,
}

impl LayeredParams {
    /// Colour channel `c` (0 = R, 1 = G, 2 = B) as a scalar problem.
    pub fn channel(&self, c: usize) -> ChannelParams<f64> {
        ChannelParams {
            albedo: [self.albedo_front[c], self.albedo_back[c]],
            thickness: [self.thickness_front[c], self.thickness_back[c]],
            g: [self.g_front, self.g_back],
            roughness: [self.roughness_front, self.roughness_back],
            ior: self.ior,
        }
    }

    /// Checks `model.md`'s ranges; the message names the offending parameter.
    pub fn validate(&self) -> Result<(), String> {
        let rgb = [
            ("albedo_front", self.albedo_front),
            ("albedo_back", self.albedo_back),
        ];
        for (name, v) in rgb {
            if v.iter().any(|x| !x.is_finite() || !(0.0..1.0).contains(x)) {
                return Err(format!("{name} must be in [0, 1), got {v:?}"));
            }
        }
        for (name, v) in [
            ("thickness_front", self.thickness_front),
            ("thickness_back", self.thickness_back),
        ] {
            if v.iter().any(|x| !x.is_finite() || *x <= 0.0) {
                return Err(format!("{name} must be > 0 (optical thickness), got {v:?}"));
            }
        }
        for (name, g) in [("g_front", self.g_front), ("g_back", self.g_back)] {
            if !g.is_finite() || g <= -1.0 || g >= 1.0 {
                return Err(format!("{name} must be in (-1, 1), got {g}"));
            }
        }
        for (name, a) in [
            ("roughness_front", self.roughness_front),
            ("roughness_back", self.roughness_back),
        ] {
            if !a.is_finite() || a <= 0.0 {
                return Err(format!("{name} (GGX alpha) must be > 0, got {a}"));
            }
        }
        if !self.ior.is_finite() || self.ior < 1.0 {
            return Err(format!("ior must be >= 1, got {}", self.ior));
        }
        Ok(())
    }
}

/// A Monte Carlo estimate per channel: the mean and its standard error.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Estimate {
    pub mean: [f64; 3],
    pub stderr: [f64; 3],
}

/// Samples per reproducible chunk: chunk `j` of a query draws from its own stream.
const CHUNK: u64 = 4096;

/// Running sums of one quantity over samples.
#[derive(Clone, Copy, Debug, Default)]
struct Moments {
    n: f64,
    sum: f64,
    sum_sq: f64,
}

impl Moments {
    fn add(&mut self, x: f64) {
        self.n += 1.0;
        self.sum += x;
        self.sum_sq += x * x;
    }
    fn merge(self, o: Self) -> Self {
        Self {
            n: self.n + o.n,
            sum: self.sum + o.sum,
            sum_sq: self.sum_sq + o.sum_sq,
        }
    }
    fn mean(&self) -> f64 {
        if self.n > 0.0 {
            self.sum / self.n
        } else {
            0.0
        }
    }
    fn stderr(&self) -> f64 {
        if self.n < 2.0 {
            return 0.0;
        }
        let m = self.mean();
        ((self.sum_sq / self.n - m * m).max(0.0) / (self.n - 1.0)).sqrt()
    }
}

/// The stream of chunk `j` of channel `c` of query `stream`.
fn chunk_stream(stream: u64, channel: usize, j: u64) -> u64 {
    stream
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add((channel as u64) << 56)
        .wrapping_add(j)
}

/// Run `samples` path samples of one channel in reproducible chunks (in parallel where
/// the `parallel` feature is on) and reduce their two tallies.
fn run_chunks(
    samples: u64,
    seed: u64,
    stream: u64,
    channel: usize,
    f: &(dyn Fn(&mut Sampler) -> [f64; 2] + Sync),
) -> [Moments; 2] {
    let chunks = samples.div_ceil(CHUNK);
    let one = |j: u64| {
        let mut rng = Sampler::new(seed, chunk_stream(stream, channel, j));
        let n = CHUNK.min(samples - j * CHUNK);
        let mut m = [Moments::default(); 2];
        for _ in 0..n {
            let t = f(&mut rng);
            m[0].add(t[0]);
            m[1].add(t[1]);
        }
        m
    };
    #[cfg(feature = "parallel")]
    let parts: Vec<[Moments; 2]> = {
        use rayon::prelude::*;
        (0..chunks).into_par_iter().map(one).collect()
    };
    #[cfg(not(feature = "parallel"))]
    let parts: Vec<[Moments; 2]> = (0..chunks).map(one).collect();
    // Reduce in chunk order: the same sums whatever the thread count.
    parts.into_iter().fold([Moments::default(); 2], |a, b| {
        [a[0].merge(b[0]), a[1].merge(b[1])]
    })
}

/// `F(wi, wo)` per channel with `samples` paths each (`wi`, `wo` unit, local frame).
pub fn eval(
    p: &LayeredParams,
    wi: V3<f64>,
    wo: V3<f64>,
    cfg: WalkConfig,
    samples: u64,
    seed: u64,
    stream: u64,
) -> Estimate {
    let mut out = Estimate::default();
    for c in 0..3 {
        let slab = Slab::new(&p.channel(c));
        let m = run_chunks(samples, seed, stream, c, &|rng| {
            walk::sample(&slab, &slab, wi, Query::Point { wo }, cfg, rng)
        });
        out.mean[c] = m[0].mean();
        out.stderr[c] = m[0].stderr();
    }
    out
}

/// Directional reflectance and transmittance for light from `wi`:
/// `R = ∫_refl F |wo.z| dwo`, `T = ∫_trans F |wo.z| dwo`.
pub fn albedo(
    p: &LayeredParams,
    wi: V3<f64>,
    cfg: WalkConfig,
    samples: u64,
    seed: u64,
    stream: u64,
) -> (Estimate, Estimate) {
    let (mut r, mut t) = (Estimate::default(), Estimate::default());
    // Tallies are by exit side; reflection is the side light came from.
    let (ri, ti) = if wi.z >= 0.0 { (0, 1) } else { (1, 0) };
    for c in 0..3 {
        let slab = Slab::new(&p.channel(c));
        let m = run_chunks(samples, seed, stream, c, &|rng| {
            walk::sample(&slab, &slab, wi, Query::Albedo, cfg, rng)
        });
        r.mean[c] = m[ri].mean();
        r.stderr[c] = m[ri].stderr();
        t.mean[c] = m[ti].mean();
        t.stderr[c] = m[ti].stderr();
    }
    (r, t)
}

/// One path sample of `F(wi, wo)` for all three channels at once — for renderers that
/// average over pixels. The path is sampled with one channel's parameters (the "hero",
/// chosen uniformly) and weighted for every channel by the balance heuristic over the
/// three channels' path densities (spectral MIS, Wilkie et al. 2014): unbiased for each
/// channel, and about 1/3 of the cost of three separate walks when the channels share
/// the interfaces and phase functions, which they always do (`model.md`'s globals).
pub fn eval_sample_hero(
    p: &LayeredParams,
    wi: V3<f64>,
    wo: V3<f64>,
    cfg: WalkConfig,
    rng: &mut Sampler,
) -> [f64; 3] {
    let hero = ((rng.next_f64() * 3.0) as usize).min(2);
    let lanes = ChannelParams {
        albedo: [Lanes(p.albedo_front), Lanes(p.albedo_back)],
        thickness: [Lanes(p.thickness_front), Lanes(p.thickness_back)],
        g: [Lanes::cst(p.g_front), Lanes::cst(p.g_back)],
        roughness: [Lanes::cst(p.roughness_front), Lanes::cst(p.roughness_back)],
        ior: Lanes::cst(p.ior),
    };
    let slab = Slab::new(&lanes);
    let slab0 = Slab::new(&p.channel(hero));
    walk::sample(&slab, &slab0, wi, Query::Point { wo }, cfg, rng)[0].0
}

/// One path sample of `F(wi, wo)` per channel, one walk per channel.
pub fn eval_sample(
    p: &LayeredParams,
    wi: V3<f64>,
    wo: V3<f64>,
    cfg: WalkConfig,
    rng: &mut Sampler,
) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let slab = Slab::new(&p.channel(c));
        *o = walk::sample(&slab, &slab, wi, Query::Point { wo }, cfg, rng)[0];
    }
    out
}

/// One path sample of `F(wi, wo)` of one channel and its derivatives with respect to
/// the channel's nine parameters ([`PARAM_NAMES`]).
pub fn eval_sample_grad(
    p: &ChannelParams<f64>,
    wi: V3<f64>,
    wo: V3<f64>,
    cfg: WalkConfig,
    rng: &mut Sampler,
) -> Dual<9> {
    let slab = Slab::new(&p.seeded());
    let slab0 = Slab::new(p);
    walk::sample(&slab, &slab0, wi, Query::Point { wo }, cfg, rng)[0]
}

/// `F(wi, wo)` and its gradient per channel, averaged over `samples` paths with common
/// random numbers: `(mean[c], gradient[c][parameter])`.
pub fn eval_grad(
    p: &LayeredParams,
    wi: V3<f64>,
    wo: V3<f64>,
    cfg: WalkConfig,
    samples: u64,
    seed: u64,
    stream: u64,
) -> ([f64; 3], [[f64; 9]; 3]) {
    let mut mean = [0.0; 3];
    let mut grad = [[0.0; 9]; 3];
    for c in 0..3 {
        let ch = p.channel(c);
        let chunks = samples.div_ceil(CHUNK);
        let mut acc = Dual::<9>::cst(0.0);
        for j in 0..chunks {
            let mut rng = Sampler::new(seed, chunk_stream(stream, c, j));
            for _ in 0..CHUNK.min(samples - j * CHUNK) {
                acc += eval_sample_grad(&ch, wi, wo, cfg, &mut rng);
            }
        }
        let n = samples.max(1) as f64;
        mean[c] = acc.v / n;
        for (g, d) in grad[c].iter_mut().zip(acc.d) {
            *g = d / n;
        }
    }
    (mean, grad)
}
