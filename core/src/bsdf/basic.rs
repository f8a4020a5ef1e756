//! The basic two-sided model (paper Sec. 5.2, Eq. 1; `model.md`, "The basic model").
//!
//! ```text
//!            ⎧ f_spec^front + w^front(μi) · diffuse_front / π    wi.z > 0, wo.z > 0
//! F(wi, wo) = ⎨ f_spec^back  + w^back(μi)  · diffuse_back  / π    wi.z < 0, wo.z < 0
//!            ⎩ w^s(μi) · transmission / π                        wi.z · wo.z < 0
//! ```
//! Each side is an opaque reflector made of a glossy GGX lobe (Walter et al. 2007) over a
//! Lambertian lobe, and a Lambertian transmission lobe joins the two. The side `s` is the
//! one `wi` lies on; the back side is the front side in the mirrored frame (`z → −z`) with
//! `roughness_back` and `diffuse_back`. `ior` (η) is shared.
//!
//! **Specular lobe** — the GGX single-scattering BRDF with exact dielectric Fresnel,
//! `f_ss = F(wi·h, η) D(h) G1(wi, h) G1(wo, h) / (4 μi μo)`, compensated for the energy that
//! single scattering loses to multiple bounces between microfacets (Turquin 2019):
//! `f_spec = f_ss · (1 + F0 (1 − E_ss(μo)) / E_ss(μo))`, `F0 = ((η−1)/(η+1))²`, where
//! `E_ss(μ)` is the directional albedo of `f_ss` with `F ≡ 1` (paper Sec. 6.2: above roughness
//! ~0.5 the uncompensated lobe loses so much energy that the fit over-fits dark views).
//!
//! **Lobe weights** — the paper's `w_D = w_T` hold "the residual energy of the GGX lobe":
//! `w(μi) = 1 − E_spec(μi)`, `E_spec(μi) = ∫ f_spec(wi, wo) |wo.z| dwo` (reflection
//! hemisphere). So the directional reflectance and transmittance are exactly
//! `R = E_spec + w · diffuse_s` and `T = w · transmission` ([`BasicModel::albedo`]), and
//! `R + T ≤ 1` whenever `diffuse_s + transmission ≤ 1` per channel and `E_spec ≤ 1`, which
//! holds over the accepted parameter range ([`MAX_ROUGHNESS`], [`MAX_IOR`]).
//!
//! **Energy of the compensated lobe** — with `F ≡ 1` (`F0 = 1`) Turquin's lobe is
//! `f_ss / E_ss(μo)`: in a white furnace the camera at `wo` sees
//! `∫ f_ss(wi, wo) / E_ss(μo) |wi.z| dwi = 1` exactly (f_ss is reciprocal), so the lobe is
//! lossless seen from any view. Integrated over `wo` for a fixed `wi` (as `E_spec` is) it
//! is not: at α = 1 that reflectance is about 1.55 at μi = 0.05 and 0.81 at μi = 1. With
//! a dielectric's small `F0` the factor stays near 1 and `E_spec` well below 1.
//!
//! **Tables** — `E_ss(μ)` and `E_spec(μ)` depend on the globals only, so they are computed
//! once per set of globals ([`BasicModel::new`]: 40 μ nodes × ~400 quadrature points ×
//! 2 tables × 2 sides, about 3–4 ms per side single-threaded in the test profile; equal
//! roughnesses share one side's tables, distinct ones are built on two threads with the
//! `parallel` feature) on a grid in μ and interpolated (Catmull–Rom). Each node is a 2-D
//! quadrature in the sample domain of the visible normals (the spherical-cap form of
//! Dupuy & Benyoub 2023, `CapRule`): the directional albedo of a microfacet BRDF is the
//! mean of `F(wi·m) G1(wo, m)` over visible normals. The rule cuts the domain where `wo`
//! crosses the horizon (the integrand's kink), uses a logarithmic height variable (the tail
//! of small-α normals crowds near the cap's rim) and an azimuth warped toward the
//! back-scattering side, so that 16 × 24 points give ~5e-5 relative accuracy from α = 0.02
//! to 2; the tables agree with brute-force quadrature to ≲ 2e-4 (interpolation included)
//! and the worked examples of `model.md` to 1.5e-5.
//!
//! **Derivatives** — everything is generic over [`Real`]. The tables are built in
//! `Dual<2>` with respect to the side's α and η (with the quadrature points held fixed:
//! the derivative of the quadrature is the quadrature of the derivative, and the cut
//! points move nothing to first order since the integrand vanishes there) and lifted to
//! `T` by the first-order chain rule, so `BasicModel<Dual<N>>` gives first derivatives of
//! every value with respect to the three RGB textures, both roughnesses and the ior. The
//! table derivatives are good to ~1e-3 relative (~1 % for α ≲ 0.05 at grazing μ); second
//! derivatives (nested duals) are not supported.
//!
//! **Reciprocity** — `f_ss` is reciprocal, but the model as `model.md` defines it is not,
//! in general: the compensation factor depends on μo only and the lobe weights on μi only.
//! It holds where those factors agree: reflection with `μi = μo`, transmission with
//! `w^s(μi) = w^s'(μo)`, and everywhere at `η = 1` (no specular lobe, `w ≡ 1`).

use super::fresnel;
use super::ggx;
use crate::bundle::Side;
use crate::math::{floor_index, Dual, Real, V3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The basic model's parameters at one point (RGB per texel, scalars global).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasicParams {
    pub diffuse_front: [f64; 3],
    pub diffuse_back: [f64; 3],
    pub transmission: [f64; 3],
    /// GGX alpha of the front side.
    pub roughness_front: f64,
    /// GGX alpha of the back side.
    pub roughness_back: f64,
    pub ior: f64,
}

/// A parameter of the basic model out of its range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BasicError {
    #[error("basic model: {name} = {value} is out of range ({range})")]
    OutOfRange {
        name: &'static str,
        value: f64,
        range: &'static str,
    },
}

/// The smallest GGX alpha the model accepts (the lobe is then about 0.1° wide).
pub const MIN_ROUGHNESS: f64 = 1e-3;
/// The largest GGX alpha the model accepts.
pub const MAX_ROUGHNESS: f64 = 2.0;
/// The largest ior the model accepts. Turquin's factor grows with `F0` and with the energy
/// single scattering loses; within these ranges `E_spec ≤ 0.25`, so `w > 0` (at α = 2,
/// η = 10 it would pass 1 and the diffuse weight would turn negative).
pub const MAX_IOR: f64 = 3.0;

impl BasicParams {
    /// Checks every parameter: textures in `[0, 1]`, roughness in
    /// `[MIN_ROUGHNESS, MAX_ROUGHNESS]`, ior in `[1, MAX_IOR]`, all finite.
    pub fn validate(&self) -> Result<(), BasicError> {
        let textures = [
            ("diffuse_front", self.diffuse_front),
            ("diffuse_back", self.diffuse_back),
            ("transmission", self.transmission),
        ];
        for (name, rgb) in textures {
            for v in rgb {
                if !(0.0..=1.0).contains(&v) {
                    return Err(BasicError::OutOfRange {
                        name,
                        value: v,
                        range: "0 to 1",
                    });
                }
            }
        }
        check_globals(self.roughness_front, self.roughness_back, self.ior)
    }
}

fn check_globals(roughness_front: f64, roughness_back: f64, ior: f64) -> Result<(), BasicError> {
    for (name, v) in [
        ("roughness_front", roughness_front),
        ("roughness_back", roughness_back),
    ] {
        if !(MIN_ROUGHNESS..=MAX_ROUGHNESS).contains(&v) {
            return Err(BasicError::OutOfRange {
                name,
                value: v,
                range: "1e-3 to 2 (GGX alpha)",
            });
        }
    }
    if !(1.0..=MAX_IOR).contains(&ior) {
        return Err(BasicError::OutOfRange {
            name: "ior",
            value: ior,
            range: "1 to 3",
        });
    }
    Ok(())
}

/// The per-texel RGB parameters, in any [`Real`] (duals to differentiate).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BasicTexel<T> {
    pub diffuse_front: [T; 3],
    pub diffuse_back: [T; 3],
    pub transmission: [T; 3],
}

impl BasicTexel<f64> {
    pub fn from_params(p: &BasicParams) -> Self {
        Self {
            diffuse_front: p.diffuse_front,
            diffuse_back: p.diffuse_back,
            transmission: p.transmission,
        }
    }
}

impl<T: Real> BasicTexel<T> {
    /// The diffuse reflectance of side `s`.
    pub fn diffuse(&self, side: Side) -> [T; 3] {
        match side {
            Side::Front => self.diffuse_front,
            Side::Back => self.diffuse_back,
        }
    }
    /// The values, without derivatives.
    pub fn val(&self) -> BasicTexel<f64> {
        let v = |a: [T; 3]| a.map(|x| x.val());
        BasicTexel {
            diffuse_front: v(self.diffuse_front),
            diffuse_back: v(self.diffuse_back),
            transmission: v(self.transmission),
        }
    }
}

/// Which lobe [`BasicModel::sample`] drew from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BasicLobe {
    Specular,
    Diffuse,
    Transmission,
}

/// A direction drawn by [`BasicModel::sample`]: `weight = F(wi, wo) |wo.z| / pdf` per
/// channel, `pdf` the density of the whole sampler (all lobes) per solid angle of `wo`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BasicSample {
    pub wo: V3<f64>,
    pub weight: [f64; 3],
    pub pdf: f64,
    pub lobe: BasicLobe,
}

// ---------------------------------------------------------------------------------------
// Tables.

/// Table values carry their derivatives with respect to (side α, η).
type D2 = Dual<2>;

/// Nodes of the μ grid.
const N_MU: usize = 40;
/// Gauss–Legendre nodes in the cap height of the visible-normal sample domain.
const N_CAP: usize = 16;
/// Midpoint nodes in the azimuth over `[0, π]` (the integrand is even in φ).
const N_PHI: usize = 24;

/// The μ grid of one side: uniform in `s ∈ [0, 1]` with `μ = s (s + κ) / (1 + κ)`,
/// `κ = clamp(2α, 0.05, 1)`. The albedos change over `μ ~ α` near grazing; the grid's
/// spacing there is about `κ / (1 + κ) / (N_MU − 1)`, at `μ = 1` about `2 / (N_MU − 1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct MuGrid {
    kappa: f64,
}

impl MuGrid {
    fn new(alpha: f64) -> Self {
        Self {
            kappa: (2.0 * alpha).clamp(0.05, 1.0),
        }
    }
    fn mu(&self, k: usize) -> f64 {
        let s = k as f64 / (N_MU - 1) as f64;
        (s * (s + self.kappa) / (1.0 + self.kappa)).min(1.0)
    }
    /// The inverse of [`Self::mu`].
    fn s<U: Real>(&self, mu: U) -> U {
        let k = self.kappa;
        ((mu * (4.0 * (1.0 + k)) + k * k).sqrt() - k) * 0.5
    }
    /// Catmull–Rom interpolation of node values at `mu` (clamped to `[0, 1]`), with
    /// quadratically extrapolated ghost nodes at both ends. Generic so that the position may
    /// carry derivatives (while the tables are built, μo depends on α).
    fn interp(&self, table: &[D2], mu: D2) -> D2 {
        let x = self.s(mu.max(D2::cst(0.0)).min(D2::cst(1.0))) * (N_MU - 1) as f64;
        let k = floor_index(x.val()).min(N_MU - 2);
        Self::catmull_rom(|i| table[i], k, x - k as f64)
    }

    /// [`Self::interp`] at a constant `mu` (the same values; the position's arithmetic in
    /// plain `f64`, which is most of the cost where the fitter evaluates the model).
    fn interp_at(&self, table: &[D2], mu: f64) -> D2 {
        let (k, t) = self.node_at(mu);
        Self::catmull_rom(|i| table[i], k, D2::cst(t))
    }

    /// The value alone of [`Self::interp_at`] (the same arithmetic on the value lane).
    fn value_at(&self, table: &[D2], mu: f64) -> f64 {
        let (k, t) = self.node_at(mu);
        Self::catmull_rom(|i| table[i].v, k, t)
    }

    /// The interval `k` and the fraction `t` in it of a constant `mu`.
    fn node_at(&self, mu: f64) -> (usize, f64) {
        let x = self.s(mu.clamp(0.0, 1.0)) * (N_MU - 1) as f64;
        let k = floor_index(x).min(N_MU - 2);
        (k, x - k as f64)
    }

    /// Catmull–Rom between nodes `k` and `k + 1` at fraction `t`, node `i`'s value
    /// `node(i)`.
    fn catmull_rom<U: Real>(node: impl Fn(usize) -> U, k: usize, t: U) -> U {
        let at = |i: isize| -> U {
            let n = N_MU as isize;
            if i < 0 {
                node(0) * 3.0 - node(1) * 3.0 + node(2)
            } else if i >= n {
                node(N_MU - 1) * 3.0 - node(N_MU - 2) * 3.0 + node(N_MU - 3)
            } else {
                node(i as usize)
            }
        };
        let k = k as isize;
        let (p0, p1, p2, p3) = (at(k - 1), at(k), at(k + 1), at(k + 2));
        let t2 = t * t;
        let t3 = t2 * t;
        // Catmull–Rom basis: ½[(−t + 2t² − t³), (2 − 5t² + 3t³), (t + 4t² − 3t³), (t³ − t²)].
        (p0 * (t2 * 2.0 - t - t3)
            + p1 * (t3 * 3.0 - t2 * 5.0 + 2.0)
            + p2 * (t + t2 * 4.0 - t3 * 3.0)
            + p3 * (t3 - t2))
            * 0.5
    }
}

/// Gauss–Legendre nodes and weights on `[0, 1]` (Newton iteration on the Legendre
/// recurrence; the weights sum to 1).
pub(crate) fn gauss_legendre_01(n: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        // Tricomi's initial guess for the i-th root of P_n on [−1, 1].
        let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, x);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            // P_n'(x) = n (x P_n − P_{n−1}) / (x² − 1).
            dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
            let dx = p1 / dp;
            x -= dx;
            if dx.abs() < 1e-15 {
                break;
            }
        }
        let w = 2.0 / ((1.0 - x * x) * dp * dp);
        out.push((0.5 * (1.0 - x), 0.5 * w));
    }
    out
}

/// A quadrature rule over the visible normals of `wi = (√(1−μ²), 0, μ)`.
///
/// Visible normals are the spherical-cap construction of Dupuy & Benyoub 2023: in the
/// frame stretched to unit roughness, a point `c` uniform on the cap `z ≥ −v.z` of the
/// unit sphere (`v` the stretched view) gives `m ∝ unstretch(c + v)`, distributed as the
/// visible-normal density `D_v(m)`. The mean of a function of `m` is then
/// `1 / (2π (1 + v.z)) ∫ dz ∫ dφ`. Reflected directions `wo` below the horizon contribute
/// nothing, and the integrand `G1(wo, m)` falls to 0 there with a kink; so for each
/// azimuth (midpoint rule over `[0, π]`, the integrand being even in φ) the `z` range is
/// cut where `wo.z` changes sign and each part where `wo.z > 0` gets its own
/// Gauss–Legendre rule. The cut points are values (no derivatives): the integrand
/// vanishes there, so moving them does not change the integral to first order.
///
/// Two changes of variable make the rule accurate at few points: the height is
/// integrated in `t = ln(z − z_rim + 0.1 α²)` (for small α almost every normal comes from
/// near `c = −v`, and the integrand changes on the scale of α² there), and the azimuth
/// `φ = τ + 0.8 sin τ` with `τ` uniform crowds the points toward `φ = π`, where `−v`
/// lies (a smooth, odd, periodic warp, so the midpoint rule stays spectrally accurate).
#[derive(Clone, Debug, PartialEq)]
struct CapRule {
    mu: f64,
    /// `(z, cos φ, sin φ, weight)`; the weights include `1 / n_phi` but not `1 / (1 + v.z)`.
    points: Vec<(f64, f64, f64, f64)>,
}

/// The stretched view of `wi = (sin_i, 0, mu)` for roughness `alpha`.
fn stretched_view<U: Real>(sin_i: f64, mu: f64, alpha: U) -> V3<U> {
    V3::new(alpha * sin_i, U::cst(0.0), U::cst(mu)).normalize()
}

/// The micro-normal of the cap point at height `z`, azimuth `(cos φ, sin φ)`, or `None`
/// at the cap's rim (`m.z = 0`).
fn cap_normal<U: Real>(v: V3<U>, alpha: U, z: U, cos_phi: f64, sin_phi: f64) -> Option<V3<U>> {
    let r = (-(z * z) + 1.0).max(U::cst(0.0)).sqrt();
    let h = V3::new(r * cos_phi + v.x, r * sin_phi + v.y, z + v.z);
    let m = V3::new(alpha * h.x, alpha * h.y, h.z);
    (m.z.val() > 0.0).then(|| m.normalize())
}

impl CapRule {
    fn new(mu: f64, alpha: f64, gl: &[(f64, f64)], n_phi: usize) -> Self {
        /// Scan points per azimuth to find the sign changes of `wo.z`.
        const N_SCAN: usize = 24;
        let mu = mu.clamp(0.0, 1.0);
        let sin_i = (1.0 - mu * mu).sqrt();
        let wi = V3::new(sin_i, 0.0, mu);
        let v = stretched_view(sin_i, mu, alpha);
        let z_lo = -v.z;
        let mut points = Vec::with_capacity(n_phi * gl.len());
        // Azimuths warped toward φ = π (see the type's doc), and the offset of the
        // logarithmic height variable.
        const BETA: f64 = 0.8;
        let eps = 0.1 * alpha * alpha;
        for k in 0..n_phi {
            let tau = PI * (k as f64 + 0.5) / n_phi as f64;
            let phi = tau + BETA * tau.sin();
            let dphi = 1.0 + BETA * tau.cos();
            let (cp, sp) = (phi.cos(), phi.sin());
            let az = Azimuth {
                cos: cp,
                sin: sp,
                weight: dphi / n_phi as f64,
            };
            let wo_z = |z: f64| match cap_normal(v, alpha, z, cp, sp) {
                Some(m) => 2.0 * wi.dot(m) * m.z - mu,
                None => -1.0,
            };
            let at = |j: usize| z_lo + (1.0 - z_lo) * (j as f64 / N_SCAN as f64).powi(2);
            let mut start: Option<f64> = None;
            let mut prev = (at(0), wo_z(at(0)) > 0.0);
            if prev.1 {
                start = Some(prev.0);
            }
            for j in 1..=N_SCAN {
                let z = at(j);
                let ok = wo_z(z) > 0.0;
                if ok != prev.1 {
                    let cut = bisect(&wo_z, prev.0, z);
                    if ok {
                        start = Some(cut);
                    } else if let Some(a) = start.take() {
                        push_segment(&mut points, gl, (a, cut), z_lo - eps, az);
                    }
                }
                prev = (z, ok);
            }
            if let Some(a) = start {
                push_segment(&mut points, gl, (a, 1.0), z_lo - eps, az);
            }
        }
        Self { mu, points }
    }

    /// The mean over visible normals of `fresnel(wi·m) · G1(wo, m) · comp(wo.z)` — the
    /// directional albedo `∫ F D G1(wi) G1(wo) / (4 μi μo) · comp(μo) μo dwo` of a GGX
    /// reflection lobe with Fresnel term `fresnel` and compensation `comp`.
    fn albedo<U: Real>(&self, alpha: U, fresnel: impl Fn(U) -> U, comp: impl Fn(U) -> U) -> U {
        let mu = self.mu;
        let sin_i = (1.0 - mu * mu).sqrt();
        let wi = V3::new(U::cst(sin_i), U::cst(0.0), U::cst(mu));
        let v = stretched_view(sin_i, mu, alpha);
        let mut sum = U::cst(0.0);
        for &(z, cp, sp, w) in &self.points {
            let Some(m) = cap_normal(v, alpha, U::cst(z), cp, sp) else {
                continue;
            };
            let cos_im = wi.dot(m);
            let wo = m * (cos_im * 2.0) - wi;
            if cos_im.val() <= 0.0 || wo.z.val() <= 0.0 {
                continue;
            }
            sum += fresnel(cos_im) * ggx::g1(wo, m, alpha) * comp(wo.z) * w;
        }
        sum / (v.z + 1.0)
    }
}

/// The root of `f` in `[a, b]` where `f` changes sign: bisection to 1e-8 (the integrand
/// vanishes at the root, so an error δ there changes the integral by O(δ²)).
fn bisect(f: &impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let fa_pos = f(a) > 0.0;
    while b - a > 1e-8 {
        let c = 0.5 * (a + b);
        if (f(c) > 0.0) == fa_pos {
            a = c;
        } else {
            b = c;
        }
    }
    0.5 * (a + b)
}

/// One azimuth of a [`CapRule`]: `cos φ`, `sin φ` and its weight.
#[derive(Clone, Copy)]
struct Azimuth {
    cos: f64,
    sin: f64,
    weight: f64,
}

/// Gauss–Legendre points on `[a, b]` in the variable `t = ln(z − z0)`.
fn push_segment(
    points: &mut Vec<(f64, f64, f64, f64)>,
    gl: &[(f64, f64)],
    (a, b): (f64, f64),
    z0: f64,
    az: Azimuth,
) {
    let (ta, tb) = ((a - z0).ln(), (b - z0).ln());
    for &(x, w) in gl {
        let e = (ta + (tb - ta) * x).exp();
        points.push((z0 + e, az.cos, az.sin, (tb - ta) * w * e * az.weight));
    }
}

/// `E_ss` and `E_spec` of one side on its μ grid, as functions of (α, η).
#[derive(Clone, Debug, PartialEq)]
struct SideTables {
    grid: MuGrid,
    e_ss: Vec<D2>,
    e_spec: Vec<D2>,
}

impl SideTables {
    fn build(alpha: f64, eta: f64, gl: &[(f64, f64)]) -> Self {
        let grid = MuGrid::new(alpha);
        let rules: Vec<CapRule> = (0..N_MU)
            .map(|k| CapRule::new(grid.mu(k), alpha, gl, N_PHI))
            .collect();
        let a = D2::var(alpha, 0);
        let e = D2::var(eta, 1);
        let one = |_: D2| D2::cst(1.0);
        let e_ss: Vec<D2> = rules.iter().map(|r| r.albedo(a, one, one)).collect();
        let f0 = fresnel::f0(e);
        let e_spec = rules
            .iter()
            .map(|r| {
                r.albedo(
                    a,
                    |c| fresnel::dielectric(c, e),
                    |mu_o| compensation(f0, grid.interp(&e_ss, mu_o)),
                )
            })
            .collect();
        Self { grid, e_ss, e_spec }
    }
}

/// Turquin's factor `1 + F0 (1 − E_ss) / E_ss`.
fn compensation<U: Real>(f0: U, e_ss: U) -> U {
    f0 * (U::cst(1.0) - e_ss) / e_ss + 1.0
}

// ---------------------------------------------------------------------------------------
// The model.

/// The basic model for one set of globals, with its `E_ss` / `E_spec` tables.
///
/// `T` is `f64` for values or a [`Dual`] for values and derivatives; the texel
/// parameters are passed to each call in the same `T`.
#[derive(Clone, Debug, PartialEq)]
pub struct BasicModel<T> {
    /// GGX α of the front and back sides.
    roughness: [T; 2],
    ior: T,
    /// `roughness − roughness.val()` and `ior − ior.val()`: zero values that carry the
    /// parameters' derivatives, to lift the tables' `Dual<2>` derivatives to `T`.
    d_roughness: [T; 2],
    d_ior: T,
    tables: [SideTables; 2],
}

fn side_index(side: Side) -> usize {
    match side {
        Side::Front => 0,
        Side::Back => 1,
    }
}

/// `(side of wi, wi and wo mirrored so that wi.z > 0)`.
fn to_side_frame(wi: V3<f64>, wo: V3<f64>) -> (Side, V3<f64>, V3<f64>) {
    if wi.z > 0.0 {
        (Side::Front, wi, wo)
    } else {
        (Side::Back, wi.flip_z(), wo.flip_z())
    }
}

impl<T: Real> BasicModel<T> {
    /// Builds the model (and its tables) for the given globals. Errors when one is out of
    /// range (see [`BasicParams::validate`]).
    pub fn new(roughness_front: T, roughness_back: T, ior: T) -> Result<Self, BasicError> {
        check_globals(roughness_front.val(), roughness_back.val(), ior.val())?;
        let nodes = gauss_legendre_01(N_CAP);
        let (a_front, a_back, eta) = (roughness_front.val(), roughness_back.val(), ior.val());
        // The tables depend on values only; equal roughness values share them.
        let (front, back) = if a_back == a_front {
            let t = SideTables::build(a_front, eta, &nodes);
            (t.clone(), t)
        } else {
            join(
                || SideTables::build(a_front, eta, &nodes),
                || SideTables::build(a_back, eta, &nodes),
            )
        };
        let zero_val = |x: T| x - x.val();
        Ok(Self {
            roughness: [roughness_front, roughness_back],
            ior,
            d_roughness: [zero_val(roughness_front), zero_val(roughness_back)],
            d_ior: zero_val(ior),
            tables: [front, back],
        })
    }

    pub fn roughness(&self, side: Side) -> T {
        self.roughness[side_index(side)]
    }

    pub fn ior(&self) -> T {
        self.ior
    }

    /// The same model without derivatives (no tables are rebuilt).
    pub fn val(&self) -> BasicModel<f64> {
        BasicModel {
            roughness: self.roughness.map(|x| x.val()),
            ior: self.ior.val(),
            d_roughness: [0.0; 2],
            d_ior: 0.0,
            tables: self.tables.clone(),
        }
    }

    /// A table value (with derivatives in α_s, η) as a `T`: first-order chain rule.
    fn lift(&self, side: usize, v: D2) -> T {
        self.d_roughness[side] * v.d[0] + self.d_ior * v.d[1] + v.v
    }

    /// A table at `mu`: where the globals carry no derivatives (`lift` would add zeros)
    /// the value alone, else with its derivatives.
    fn table_at(&self, side: usize, table: &[D2], mu: f64) -> T {
        let grid = &self.tables[side].grid;
        if T::GLOBALS_CONSTANT {
            T::cst(grid.value_at(table, mu))
        } else {
            self.lift(side, grid.interp_at(table, mu))
        }
    }

    fn e_ss_at(&self, side: usize, mu: f64) -> T {
        self.table_at(side, &self.tables[side].e_ss, mu)
    }

    fn e_spec_at(&self, side: usize, mu: f64) -> T {
        self.table_at(side, &self.tables[side].e_spec, mu)
    }

    /// `E_ss(μ)`: the directional albedo of side `side`'s GGX single-scattering lobe with
    /// `F ≡ 1`, at `μ = |w.z|` (interpolated from the table).
    pub fn e_ss(&self, side: Side, mu: f64) -> T {
        self.e_ss_at(side_index(side), mu.abs())
    }

    /// `E_spec(μ) = ∫ f_spec |wo.z| dwo`: the directional albedo of side `side`'s
    /// compensated specular lobe with dielectric Fresnel.
    pub fn e_spec(&self, side: Side, mu: f64) -> T {
        self.e_spec_at(side_index(side), mu.abs())
    }

    /// The residual weight `w(μ) = 1 − E_spec(μ)` of side `side`'s diffuse and
    /// transmission lobes.
    pub fn residual_weight(&self, side: Side, mu: f64) -> T {
        T::cst(1.0) - self.e_spec(side, mu)
    }

    /// `f_spec` of the side frame (`wi.z > 0`, `wo.z > 0`, both unit).
    fn f_spec(&self, side: usize, wi: V3<f64>, wo: V3<f64>) -> T {
        let h = (wi + wo).normalize();
        if h.z.is_nan() || h.z <= 0.0 {
            return T::cst(0.0);
        }
        let alpha = self.roughness[side];
        let (hc, ic, oc) = (h.cast::<T>(), wi.cast::<T>(), wo.cast::<T>());
        let f = fresnel::dielectric(T::cst(wi.dot(h)), self.ior);
        let dg = ggx::d(hc, alpha) * ggx::g1(ic, hc, alpha) * ggx::g1(oc, hc, alpha);
        let f_ss = f * dg / (4.0 * wi.z * wo.z);
        let f0 = fresnel::f0(self.ior);
        f_ss * compensation(f0, self.e_ss_at(side, wo.z))
    }

    /// The specular lobe `f_spec(wi, wo)` alone (1/sr; 0 for transmission).
    pub fn eval_specular(&self, wi: V3<f64>, wo: V3<f64>) -> T {
        let (side, wi_s, wo_s) = to_side_frame(wi, wo);
        if wi_s.z <= 0.0 || wo_s.z <= 0.0 {
            return T::cst(0.0);
        }
        self.f_spec(side_index(side), wi_s, wo_s)
    }

    /// `F(wi, wo)` in 1/sr, without cosine (`model.md`); `wi`, `wo` unit, in the local
    /// frame. Zero when either lies in the `z = 0` plane.
    pub fn eval(&self, texel: &BasicTexel<T>, wi: V3<f64>, wo: V3<f64>) -> [T; 3] {
        let zero = [T::cst(0.0); 3];
        if wi.z == 0.0 || wo.z == 0.0 || !wi.z.is_finite() || !wo.z.is_finite() {
            return zero;
        }
        let (side, wi_s, wo_s) = to_side_frame(wi, wo);
        let s = side_index(side);
        let w = T::cst(1.0) - self.e_spec_at(s, wi_s.z);
        if wo_s.z > 0.0 {
            let spec = self.f_spec(s, wi_s, wo_s);
            texel.diffuse(side).map(|d| spec + w * d * (1.0 / PI))
        } else {
            texel.transmission.map(|t| w * t * (1.0 / PI))
        }
    }

    /// The directional reflectance `R = ∫_refl F |wo.z| dwo = E_spec + w · diffuse_s` and
    /// transmittance `T = ∫_trans F |wo.z| dwo = w · transmission` for light from `wi`.
    pub fn albedo(&self, texel: &BasicTexel<T>, wi: V3<f64>) -> ([T; 3], [T; 3]) {
        let zero = [T::cst(0.0); 3];
        if wi.z == 0.0 || !wi.z.is_finite() {
            return (zero, zero);
        }
        let side = if wi.z > 0.0 { Side::Front } else { Side::Back };
        let s = side_index(side);
        let e = self.e_spec_at(s, wi.z.abs());
        let w = T::cst(1.0) - e;
        (
            texel.diffuse(side).map(|d| e + w * d),
            texel.transmission.map(|t| w * t),
        )
    }
}

impl BasicModel<f64> {
    /// The model and texel of a [`BasicParams`] (validated first).
    pub fn from_params(p: &BasicParams) -> Result<(Self, BasicTexel<f64>), BasicError> {
        p.validate()?;
        let model = Self::new(p.roughness_front, p.roughness_back, p.ior)?;
        Ok((model, BasicTexel::from_params(p)))
    }

    /// The probabilities with which [`Self::sample`] picks the specular, diffuse and
    /// transmission lobes for light from `wi`: proportional to each lobe's share of the
    /// directional albedo, `E_spec`, `w · mean(diffuse_s)`, `w · mean(transmission)` — the
    /// lobes' weights in the estimator are then nearly equal. All zero when the BSDF is
    /// zero (then nothing is sampled).
    pub fn lobe_probabilities(&self, texel: &BasicTexel<f64>, wi: V3<f64>) -> [f64; 3] {
        if wi.z == 0.0 || !wi.z.is_finite() {
            return [0.0; 3];
        }
        let side = if wi.z > 0.0 { Side::Front } else { Side::Back };
        let e = self.e_spec_at(side_index(side), wi.z.abs()).max(0.0);
        let w = (1.0 - e).max(0.0);
        let mean = |a: [f64; 3]| (a[0].max(0.0) + a[1].max(0.0) + a[2].max(0.0)) / 3.0;
        let p = [
            e,
            w * mean(texel.diffuse(side)),
            w * mean(texel.transmission),
        ];
        let sum = p[0] + p[1] + p[2];
        if sum > 0.0 && sum.is_finite() {
            p.map(|x| x / sum)
        } else {
            [0.0; 3]
        }
    }

    /// Draws `wo` for light from `wi` (pbrt-style one-sample mixture): `u[0]` picks a
    /// lobe with [`Self::lobe_probabilities`], `u[1], u[2]` draw its direction (visible
    /// normals for the specular lobe, cosine-weighted hemispheres otherwise). The weight
    /// and pdf are those of the whole mixture. `None` when nothing can be drawn or the
    /// specular sample leaves the hemisphere.
    pub fn sample(&self, texel: &BasicTexel<f64>, wi: V3<f64>, u: [f64; 3]) -> Option<BasicSample> {
        let p = self.lobe_probabilities(texel, wi);
        if p == [0.0; 3] {
            return None;
        }
        let (side, wi_s, _) = to_side_frame(wi, wi);
        let (lobe, wo_s) = if u[0] < p[0] {
            let m = ggx::sample_vndf(wi_s, self.roughness[side_index(side)], [u[1], u[2]]);
            let wo = fresnel::reflect(wi_s, m);
            if wo.z <= 0.0 {
                return None;
            }
            (BasicLobe::Specular, wo)
        } else if u[0] < p[0] + p[1] {
            (BasicLobe::Diffuse, cosine_hemisphere([u[1], u[2]]))
        } else {
            (
                BasicLobe::Transmission,
                cosine_hemisphere([u[1], u[2]]).flip_z(),
            )
        };
        let wo = if side == Side::Back {
            wo_s.flip_z()
        } else {
            wo_s
        };
        let pdf = self.pdf_with(p, wi, wo);
        if pdf.is_nan() || pdf <= 0.0 {
            return None;
        }
        let f = self.eval(texel, wi, wo);
        let weight = f.map(|x| x * wo.z.abs() / pdf);
        Some(BasicSample {
            wo,
            weight,
            pdf,
            lobe,
        })
    }

    /// The density of [`Self::sample`] per solid angle of `wo`.
    pub fn pdf(&self, texel: &BasicTexel<f64>, wi: V3<f64>, wo: V3<f64>) -> f64 {
        let p = self.lobe_probabilities(texel, wi);
        self.pdf_with(p, wi, wo)
    }

    fn pdf_with(&self, p: [f64; 3], wi: V3<f64>, wo: V3<f64>) -> f64 {
        if wi.z == 0.0 || wo.z == 0.0 || !wo.z.is_finite() {
            return 0.0;
        }
        let (side, wi_s, wo_s) = to_side_frame(wi, wo);
        if wo_s.z < 0.0 {
            return p[2] * (-wo_s.z) / PI;
        }
        let mut pdf = p[1] * wo_s.z / PI;
        if p[0] > 0.0 {
            let h = (wi_s + wo_s).normalize();
            if h.z > 0.0 {
                let alpha = self.roughness[side_index(side)];
                pdf += p[0] * ggx::pdf_vndf(wi_s, h, alpha) / (4.0 * wi_s.dot(h));
            }
        }
        pdf
    }
}

/// Both closures, on two threads where the `parallel` feature is on.
fn join<A: Send, B: Send>(a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    #[cfg(feature = "parallel")]
    {
        rayon::join(a, b)
    }
    #[cfg(not(feature = "parallel"))]
    {
        (a(), b())
    }
}

/// A cosine-weighted direction on the upper hemisphere (density `z / π`).
fn cosine_hemisphere(u: [f64; 2]) -> V3<f64> {
    let r = u[0].sqrt();
    let phi = 2.0 * PI * u[1];
    V3::new(r * phi.cos(), r * phi.sin(), (1.0 - u[0]).max(0.0).sqrt())
}

#[cfg(test)]
mod tests;
