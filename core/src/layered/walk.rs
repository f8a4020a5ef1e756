//! The random walk through the stack: one path sample of the layered BSDF (point queries)
//! or of its directional reflectance and transmittance (albedo queries), with either
//! estimator.
//!
//! ## The estimator (paper Eq. 2–3, Guo et al. 2018)
//! A path enters through the interface on `wi`'s side (a sampled refraction), then
//! alternates free flights (depth only: position-free) with volume scattering
//! (Henyey–Greenstein) and, where a flight reaches a boundary, internal reflection.
//! Contributions toward the exit are gathered by connections, never by paths that happen
//! to leave (a point query's `wo` can't be hit by chance):
//! - after a **volume** vertex: a next-event connection — a direction through the exit
//!   interface sampled from `wo` (point) or from the phase function (albedo), the phase
//!   function's value, the transmittance to the boundary and the interface's weight;
//! - after an **interface** vertex (the entry refraction or an internal reflection): the
//!   continuation of the path itself, if its flight reaches the exit boundary unscattered.
//!
//! Since every exit is counted by exactly one of these, a path that reaches a boundary is
//! always reflected back (weight `F·G1`: leaving contributes nothing more).
//!
//! - `naive`: every distance is sampled; the connection happens at the sampled vertex.
//! - `preintegrated` (Sec. 5.4): before sampling a flight, its *next* vertex's connection
//!   is integrated over the flight's distance in closed form ([`super::preintegral`]),
//!   and so is the probability that the flight reaches the boundary. This replaces a
//!   random variable by its conditional expectation (Rao–Blackwellisation): same mean,
//!   lower variance, most of all where single scattering dominates (paper Fig. 5).
//!
//! `max_bounces` counts every scattering vertex: interface reflection or refraction
//! (when `ior ≠ 1`) and volume scattering (`model.md`); a connection's vertices are
//! counted too, so both estimators are unbiased for the same truncated sum.
//!
//! ## Derivatives
//! The walk is generic over [`Real`]. Paths are sampled with the parameters' values and
//! then held fixed in the normalised depth coordinate of [`super::slab`]; each sampled
//! factor is the ratio `f(θ) / p(θ₀)` of its contribution to its sampling density, whose
//! value is the usual Monte Carlo weight and whose derivative is `∂f/∂θ / p` — the
//! derivative of the expectation, without score-function terms. Discrete choices
//! (Russian roulette) use probabilities taken from values only.

use super::preintegral::{segment_piece, Exit};
use super::slab::{layer_of, Slab};
use crate::bsdf::dielectric::RoughDielectric;
use crate::bsdf::hg;
use crate::math::{Real, Sampler, V3};

/// Which estimator of `model.md` to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Estimator {
    /// Every free-flight distance sampled.
    Naive,
    /// The last distance of each segment integrated in closed form (paper Sec. 5.4).
    Preintegrated,
}

/// How the walk is run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WalkConfig {
    pub estimator: Estimator,
    /// The largest number of scattering vertices on a path (`model.md`).
    pub max_bounces: u32,
}

/// What a walk estimates.
#[derive(Clone, Copy, Debug)]
pub enum Query {
    /// `F(wi, wo)`.
    Point { wo: V3<f64> },
    /// Directional albedo: flux leaving through the front (index 0) and the back (1).
    Albedo,
}

/// Russian roulette starts after this many vertices.
const RR_START: u32 = 6;

struct Walk<'a, T: Real> {
    slab: &'a Slab<T>,
    slab0: &'a Slab<f64>,
    cfg: WalkConfig,
    rng: &'a mut Sampler,
    /// 1 where interfaces are real scattering vertices, 0 when index-matched.
    n_if: u32,
    tally: [T; 2],
    /// A point query's connection through the exit interface, sampled once per path and
    /// shared by all its vertices: each vertex's connection stays an unbiased estimate,
    /// and the interface is sampled once instead of at every vertex.
    connection: Option<Option<Connection<T>>>,
}

/// One path sample. Point query: `[F(wi, wo), 0]`. Albedo query: the flux leaving
/// through the front and through the back, per unit incident irradiance.
pub fn sample<T: Real>(
    slab: &Slab<T>,
    slab0: &Slab<f64>,
    wi: V3<f64>,
    query: Query,
    cfg: WalkConfig,
    rng: &mut Sampler,
) -> [T; 2] {
    let mut walk = Walk {
        slab,
        slab0,
        cfg,
        rng,
        n_if: u32::from(!slab0.index_matched),
        tally: [T::cst(0.0); 2],
        connection: None,
    };
    walk.run(wi, query);
    walk.tally
}

/// `f̃(a, b) |b.z| / pdf` for a direction sampled by refraction or reflection; for `f64`
/// it is the sampler's own weight.
#[inline]
fn ratio<T: Real>(
    iface: &RoughDielectric<T>,
    iface0: &RoughDielectric<f64>,
    a: V3<f64>,
    b: V3<f64>,
    weight: f64,
    refraction: bool,
) -> T {
    if T::GLOBALS_CONSTANT {
        return T::cst(weight);
    }
    let pdf = if refraction {
        iface0.pdf_refraction(a, b)
    } else {
        iface0.pdf_reflection(a, b)
    };
    if pdf <= 0.0 {
        return T::cst(0.0);
    }
    iface.eval(a.cast(), b.cast()) * (b.z.abs() / pdf)
}

/// A connection toward the exit for a point query: the travel direction `e` inside, its
/// cosine, the exit, and the factor `f̃(wo, b) / pdf(b)` (`1/|wo.z|` when index-matched).
#[derive(Clone, Copy)]
struct Connection<T> {
    e: V3<f64>,
    mu_e: f64,
    exit: Exit,
    x: T,
}

impl<T: Real> Walk<'_, T> {
    fn side(exit_back: bool) -> Exit {
        if exit_back {
            Exit::Back
        } else {
            Exit::Front
        }
    }

    fn run(&mut self, wi: V3<f64>, query: Query) {
        let (slab, slab0) = (self.slab, self.slab0);
        let max = self.cfg.max_bounces;
        let matched = slab0.index_matched;
        let entry_back = wi.z < 0.0;
        let entry = slab.interface(entry_back);
        let entry0 = slab0.interface(entry_back);
        if max == 0 || wi.z == 0.0 {
            return;
        }

        // Zeroth order: reflection off the entry interface (one vertex).
        if !matched {
            match query {
                Query::Point { wo } => {
                    if wo.z * wi.z > 0.0 {
                        self.tally[0] += entry.eval(wi.cast(), wo.cast());
                    }
                }
                Query::Albedo => {
                    if let Some((b, w)) = entry0.sample_reflection(wi, self.rng.next_2d()) {
                        self.tally[usize::from(entry_back)] +=
                            ratio(entry, entry0, wi, b, w, false);
                    }
                }
            }
        }

        // Entry refraction.
        // `w0` is the weight at the sampled values: Russian roulette looks only at it, so
        // that the path (and the random numbers it draws) does not depend on the
        // parameters' derivatives or on where they are evaluated.
        let (mut d, mut w, mut w0, mut k) = if matched {
            (-wi, T::cst(1.0), 1.0, 0)
        } else {
            match entry0.sample_refraction(wi, self.rng.next_2d()) {
                Some((b, wt)) => (b, ratio(entry, entry0, wi, b, wt, true), wt, 1),
                None => return,
            }
        };
        let mut u = if entry_back { 2.0 } else { 0.0 };
        let mut from_interface = true;
        // Lane types: the ratio of each lane's path density to the hero's (distances
        // are the only factors whose density differs between colour channels).
        let mut pr = T::cst(1.0);
        let preint = self.cfg.estimator == Estimator::Preintegrated;

        loop {
            let mu = d.z.abs();
            if mu < 1e-12 || w0 == 0.0 {
                return;
            }
            let deeper = d.z < 0.0;
            let s0 = slab.depth(u);
            let s0v = slab0.depth(u);
            let (s_end, s_end0) = if deeper {
                (slab.total_depth(), slab0.total_depth())
            } else {
                (T::cst(0.0), 0.0)
            };

            if preint {
                let wm = w * T::hero_mis(pr);
                if from_interface && k + self.n_if <= max {
                    let tr = (-(s_end - s0).abs() / mu).exp();
                    self.direct_exit(query, deeper, d, wm * tr);
                }
                if k + 1 + self.n_if <= max {
                    self.segment_connection(query, u, s0, d, wm);
                }
            }

            // Sample the free flight with the values.
            let t = -(1.0 - self.rng.next_f64()).ln();
            let s_new0 = if deeper { s0v + t * mu } else { s0v - t * mu };
            let reached = if deeper {
                s_new0 >= s_end0
            } else {
                s_new0 <= 0.0
            };
            if reached {
                if T::DIFFERENTIABLE {
                    let reach = (-((s_end - s0).abs() - (s_end0 - s0v).abs()) / mu).exp();
                    w *= reach;
                    pr *= reach;
                }
                if !preint && from_interface && k + self.n_if <= max {
                    self.direct_exit(query, deeper, d, w * T::hero_mis(pr));
                }
                // Internal reflection (vertex k+1), worth it only if an exit can follow.
                if matched || k + 2 > max {
                    return;
                }
                let a = -d;
                let (iface, iface0) = (slab.interface(deeper), slab0.interface(deeper));
                let Some((b, wr)) = iface0.sample_reflection(a, self.rng.next_2d()) else {
                    return;
                };
                w *= ratio(iface, iface0, a, b, wr, false);
                w0 *= wr;
                d = b;
                k += 1;
                u = if deeper { 2.0 } else { 0.0 };
                from_interface = true;
            } else {
                let u_new = slab0.u_of(s_new0);
                let l = layer_of(u_new);
                if T::DIFFERENTIABLE {
                    // c_l τ_l(θ) e^{−Δs(θ)/μ} over τ_l(θ₀) e^{−Δs(θ₀)/μ}.
                    let ds = (slab.depth(u_new) - s0).abs();
                    let ds0 = (slab0.depth(u_new) - s0v).abs();
                    let dist = (slab.thickness[l] / slab0.thickness[l]) * (-(ds - ds0) / mu).exp();
                    w *= slab.albedo[l] * dist;
                    pr *= dist;
                } else {
                    w *= slab.albedo[l];
                }
                w0 *= slab0.albedo[l];
                k += 1;
                u = u_new;
                if !preint && k + self.n_if <= max {
                    self.vertex_connection(query, u, d, w * T::hero_mis(pr));
                }
                if k + 1 + self.n_if > max {
                    return;
                }
                if k >= RR_START {
                    let q = T::rr_magnitude(w * T::hero_mis(pr), w0).min(1.0);
                    if q < 0.5 {
                        if self.rng.next_f64() >= q {
                            return;
                        }
                        w = w / q;
                        w0 /= q;
                    }
                }
                let d_new = hg::sample(d, slab0.g[l], self.rng.next_2d());
                if !T::GLOBALS_CONSTANT {
                    let c = d.dot(d_new);
                    w *= hg::eval(T::cst(c), slab.g[l]) / hg::eval(c, slab0.g[l]);
                }
                d = d_new;
                from_interface = false;
            }
        }
    }

    /// The path, arriving at the boundary it travels toward (`deeper`: the back) along
    /// `d` with weight `w`, leaves through it.
    fn direct_exit(&mut self, query: Query, deeper: bool, d: V3<f64>, w: T) {
        let iface = self.slab.interface(deeper);
        match query {
            Query::Point { wo } => {
                // A null interface passes the path on in one direction only: a delta.
                if self.slab0.index_matched || (wo.z < 0.0) != deeper {
                    return;
                }
                self.tally[0] += w * iface.eval((-d).cast(), wo.cast());
            }
            Query::Albedo => {
                let esc = self.escape(deeper, d);
                self.tally[usize::from(deeper)] += w * esc;
            }
        }
    }

    /// The weight of leaving through the boundary (`back` or front) along the travel
    /// direction `e`: 1 if index-matched, else a sampled refraction's.
    fn escape(&mut self, back: bool, e: V3<f64>) -> T {
        if self.slab0.index_matched {
            return T::cst(1.0);
        }
        let (iface, iface0) = (self.slab.interface(back), self.slab0.interface(back));
        let a = -e;
        match iface0.sample_refraction(a, self.rng.next_2d()) {
            Some((b, wt)) => ratio(iface, iface0, a, b, wt, true),
            None => T::cst(0.0),
        }
    }

    /// A connection through the exit interface toward `wo` (sampled on first use).
    fn point_connection(&mut self, wo: V3<f64>) -> Option<Connection<T>> {
        if let Some(c) = self.connection {
            return c;
        }
        let c = self.sample_connection(wo);
        self.connection = Some(c);
        c
    }

    fn sample_connection(&mut self, wo: V3<f64>) -> Option<Connection<T>> {
        let back = wo.z < 0.0;
        let exit = Self::side(back);
        if self.slab0.index_matched {
            return Some(Connection {
                e: wo,
                mu_e: wo.z.abs(),
                exit,
                x: T::cst(1.0 / wo.z.abs()),
            });
        }
        let (iface, iface0) = (self.slab.interface(back), self.slab0.interface(back));
        let (b, wt) = iface0.sample_refraction(wo, self.rng.next_2d())?;
        let mu_e = b.z.abs();
        let x = if !T::GLOBALS_CONSTANT {
            let pdf = iface0.pdf_refraction(wo, b);
            if pdf <= 0.0 {
                return None;
            }
            iface.eval(wo.cast(), b.cast()) / pdf
        } else {
            T::cst(wt / mu_e)
        };
        Some(Connection {
            e: -b,
            mu_e,
            exit,
            x,
        })
    }

    /// Naive estimator: connect the vertex at normalised depth `u` (reached along `d`,
    /// weight `w` including the vertex's albedo) to the exit.
    fn vertex_connection(&mut self, query: Query, u: f64, d: V3<f64>, w: T) {
        let l = layer_of(u);
        let s = self.slab.depth(u);
        match query {
            Query::Point { wo } => {
                let Some(c) = self.point_connection(wo) else {
                    return;
                };
                let path = match c.exit {
                    Exit::Front => s,
                    Exit::Back => self.slab.total_depth() - s,
                };
                let phase = hg::eval(T::cst(d.dot(c.e)), self.slab.g[l]);
                self.tally[0] += w * phase * (-path / c.mu_e).exp() * c.x;
            }
            Query::Albedo => {
                let (e, hw) = self.phase_sample(d, l);
                if e.z.abs() < 1e-12 {
                    return;
                }
                let back = e.z < 0.0;
                let path = if back { self.slab.total_depth() - s } else { s };
                let esc = self.escape(back, e);
                self.tally[usize::from(back)] += w * hw * (-path / e.z.abs()).exp() * esc;
            }
        }
    }

    /// A direction sampled from the layer's phase function and its derivative ratio.
    fn phase_sample(&mut self, d: V3<f64>, l: usize) -> (V3<f64>, T) {
        let e = hg::sample(d, self.slab0.g[l], self.rng.next_2d());
        let r = if !T::GLOBALS_CONSTANT {
            let c = d.dot(e);
            hg::eval(T::cst(c), self.slab.g[l]) / hg::eval(c, self.slab0.g[l])
        } else {
            T::cst(1.0)
        };
        (e, r)
    }

    /// Pre-integrated estimator: the expected connection of the next vertex of the
    /// segment leaving normalised depth `u` (optical depth `s0`) along `d`.
    fn segment_connection(&mut self, query: Query, u: f64, s0: T, d: V3<f64>, w: T) {
        let deeper = d.z < 0.0;
        let mu = d.z.abs();
        let total = self.slab.total_depth();
        // Pieces of the segment in each layer, in normalised depth.
        let mut pieces: [(usize, f64, f64); 2] = [(0, 0.0, 0.0); 2];
        let n = match (deeper, u < 1.0) {
            (true, true) => {
                pieces = [(0, u, 1.0), (1, 1.0, 2.0)];
                2
            }
            (true, false) => {
                pieces[0] = (1, u, 2.0);
                1
            }
            (false, false) if u > 1.0 => {
                pieces = [(1, 1.0, u), (0, 0.0, 1.0)];
                2
            }
            (false, _) => {
                pieces[0] = (0, 0.0, u);
                1
            }
        };
        match query {
            Query::Point { wo } => {
                let Some(c) = self.point_connection(wo) else {
                    return;
                };
                let cos = d.dot(c.e);
                let mut sum = T::cst(0.0);
                for &(l, ua, ub) in &pieces[..n] {
                    let (sa, sb) = (self.slab.depth(ua), self.slab.depth(ub));
                    let integral = segment_piece(s0, deeper, mu, c.exit, c.mu_e, total, sa, sb);
                    sum += self.slab.albedo[l] * hg::eval(T::cst(cos), self.slab.g[l]) * integral;
                }
                self.tally[0] += w * sum * c.x;
            }
            Query::Albedo => {
                for &(l, ua, ub) in &pieces[..n] {
                    let (e, hw) = self.phase_sample(d, l);
                    if e.z.abs() < 1e-12 {
                        continue;
                    }
                    let back = e.z < 0.0;
                    let (sa, sb) = (self.slab.depth(ua), self.slab.depth(ub));
                    let integral =
                        segment_piece(s0, deeper, mu, Self::side(back), e.z.abs(), total, sa, sb);
                    let esc = self.escape(back, e);
                    self.tally[usize::from(back)] += w * hw * self.slab.albedo[l] * integral * esc;
                }
            }
        }
    }
}
