//! Pearson's chi² goodness-of-fit test of a direction sampler against its own density,
//! after Mitsuba 3's `chi2` test (`mitsuba.chi2.ChiSquareTest`).
//!
//! Samples are binned on a grid over the sphere; the expected count of each cell is the
//! sample count times the integral of the claimed pdf over the cell (adaptive Simpson
//! cubature, so narrow lobes and the jumps of a pdf at the horizon are resolved);
//! cells expecting fewer than 5 samples are pooled; the statistic's p-value comes from the
//! chi² distribution, and a test fails below a Šidák-corrected significance, so that the
//! whole suite has a 1 % chance of a false alarm. A sampler that loses samples (returns
//! `None`) must have a pdf that integrates to less than 1 by as much: the lost samples
//! (and those outside the grid) are compared with `N (1 − ∫ pdf)` separately, by a
//! 5-sigma test widened by the quadrature's error (see [`Chi2Outcome::lost_ok`]) — in the
//! chi² sum that one count would collect every cell's quadrature error.
//!
//! The grid is polar about an `axis` (the normal, or the centre of a lobe), with `θ`
//! warped as `θ = θ_max x^p` (`x` uniform over the rows), so that a power `p > 1` gives a
//! narrow lobe on the axis many rows; the warp is part of the cell geometry (the pdf is
//! integrated per solid angle), not of the sampler.
//!
//! ```ignore
//! let domain = Domain::new(V3::new(0.0, 0.0, 1.0)).power(3.0).theta_max(PI / 2.0);
//! Chi2Test::new("ggx vndf", domain)
//!     .run(|s| Some(ggx::sample_vndf(v, alpha, s.next_2d())), |m| ggx::pdf_vndf(v, m, alpha))
//!     .assert_ok();
//! ```

use crate::math::{Sampler, V3};
use statrs::distribution::{ChiSquared, ContinuousCDF};
use std::f64::consts::PI;

/// An upper bound on the chi² tests in this crate, for the Šidák correction. Raise it
/// when adding tests beyond it.
pub(crate) const SUITE_TESTS: u32 = 100;
/// The false-alarm probability of the whole suite.
pub(crate) const SUITE_SIGNIFICANCE: f64 = 0.01;
/// Cells expecting fewer samples than this are pooled (Mitsuba's `min_exp_frequency`).
const MIN_EXPECTED: f64 = 5.0;

/// The per-test significance: `1 − (1 − α)^(1/n)`.
pub(crate) fn sidak(alpha: f64, tests: u32) -> f64 {
    1.0 - (1.0 - alpha).powf(1.0 / tests as f64)
}

/// A polar grid of the sphere (or of a cap `θ ≤ θ_max`) about an axis.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Domain {
    axis: V3<f64>,
    t: V3<f64>,
    b: V3<f64>,
    theta_max: f64,
    power: f64,
    n_theta: usize,
    n_phi: usize,
}

impl Domain {
    /// The whole sphere about `axis` (normalised here), 40 × 80 cells, `θ` uniform.
    pub(crate) fn new(axis: V3<f64>) -> Self {
        let axis = axis.normalize();
        let (t, b) = axis.basis();
        Self {
            axis,
            t,
            b,
            theta_max: PI,
            power: 1.0,
            n_theta: 40,
            n_phi: 80,
        }
    }
    /// `θ = θ_max x^p`: `p > 1` puts more rows near the axis.
    pub(crate) fn power(mut self, p: f64) -> Self {
        self.power = p;
        self
    }
    /// Only the cap `θ ≤ θ_max` is gridded; the rest counts with the lost samples.
    pub(crate) fn theta_max(mut self, theta_max: f64) -> Self {
        self.theta_max = theta_max;
        self
    }
    pub(crate) fn resolution(mut self, n_theta: usize, n_phi: usize) -> Self {
        self.n_theta = n_theta;
        self.n_phi = n_phi;
        self
    }

    fn cells(&self) -> usize {
        self.n_theta * self.n_phi
    }

    /// The direction at grid coordinates `(x, y) ∈ [0, 1]²`, and `dω / (dx dy)`.
    fn dir(&self, x: f64, y: f64) -> (V3<f64>, f64) {
        let theta = self.theta_max * x.powf(self.power);
        let dtheta_dx = if self.power == 1.0 {
            self.theta_max
        } else {
            self.theta_max * self.power * x.powf(self.power - 1.0)
        };
        let phi = 2.0 * PI * y;
        let (st, ct) = (theta.sin(), theta.cos());
        let w = self.t * (st * phi.cos()) + self.b * (st * phi.sin()) + self.axis * ct;
        (w, st * dtheta_dx * 2.0 * PI)
    }

    /// The cell of a direction, or `None` outside the grid.
    fn cell(&self, w: V3<f64>) -> Option<usize> {
        let len = w.length();
        if len.is_nan() || len <= 0.0 || !len.is_finite() {
            return None;
        }
        let w = w * (1.0 / len);
        let theta = w.dot(self.axis).clamp(-1.0, 1.0).acos();
        if theta > self.theta_max {
            return None;
        }
        let x = (theta / self.theta_max).powf(1.0 / self.power);
        let phi = w.dot(self.b).atan2(w.dot(self.t));
        let y = (phi / (2.0 * PI)).rem_euclid(1.0);
        let i = ((x * self.n_theta as f64) as usize).min(self.n_theta - 1);
        let j = ((y * self.n_phi as f64) as usize).min(self.n_phi - 1);
        Some(i * self.n_phi + j)
    }
}

/// A configured test: a name for the messages, the grid, the sample count and seed.
pub(crate) struct Chi2Test {
    name: String,
    domain: Domain,
    samples: usize,
    seed: u64,
}

/// The outcome of a test, with what a failure message needs.
#[derive(Debug)]
pub(crate) struct Chi2Outcome {
    pub name: String,
    pub statistic: f64,
    pub dof: usize,
    pub p_value: f64,
    pub threshold: f64,
    /// Samples in cells whose expected count is 0 (always a failure).
    pub impossible: usize,
    /// The pdf's integral over the grid, and a bound on its quadrature error.
    pub integral: f64,
    pub integral_error: f64,
    /// Samples lost or outside the grid, and how many the pdf's deficit predicts.
    pub lost: f64,
    pub lost_expected: f64,
    pub samples: f64,
    /// The worst cells: `(θ°, φ°, observed, expected)`.
    pub worst: Vec<(f64, f64, f64, f64)>,
}

impl Chi2Outcome {
    pub(crate) fn passed(&self) -> bool {
        self.impossible == 0 && self.p_value >= self.threshold && self.lost_ok()
    }

    /// Whether the lost samples agree with the pdf's deficit: within 5 sigma, the
    /// quadrature's error bound, and 2e-4 of the samples (the bound is a heuristic; a
    /// loss of 0.1 % that the pdf does not own is still caught at 300 000 samples).
    pub(crate) fn lost_ok(&self) -> bool {
        let slack =
            5.0 * self.lost_expected.max(1.0).sqrt() + (self.integral_error + 2e-4) * self.samples;
        (self.lost - self.lost_expected).abs() <= slack
    }

    pub(crate) fn assert_ok(&self) {
        assert!(self.passed(), "chi² test failed: {self}");
    }
}

impl std::fmt::Display for Chi2Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: chi² = {:.1} with {} dof, p = {:.3e} (threshold {:.3e}); {} samples where the \
             pdf is 0; ∫pdf over the grid = {:.6} ± {:.1e}; {} samples lost, {:.1} expected; \
             worst cells (θ°, φ°, observed, expected): ",
            self.name,
            self.statistic,
            self.dof,
            self.p_value,
            self.threshold,
            self.impossible,
            self.integral,
            self.integral_error,
            self.lost,
            self.lost_expected
        )?;
        for (t, p, o, e) in &self.worst {
            write!(f, "({t:.1}, {p:.1}, {o}, {e:.1}) ")?;
        }
        Ok(())
    }
}

impl Chi2Test {
    pub(crate) fn new(name: impl Into<String>, domain: Domain) -> Self {
        Self {
            name: name.into(),
            domain,
            samples: 300_000,
            seed: 1,
        }
    }

    pub(crate) fn samples(mut self, n: usize) -> Self {
        self.samples = n;
        self
    }

    pub(crate) fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// Draws the samples, integrates the pdf and computes the statistic.
    pub(crate) fn run(
        &self,
        mut sample: impl FnMut(&mut Sampler) -> Option<V3<f64>>,
        pdf: impl Fn(V3<f64>) -> f64,
    ) -> Chi2Outcome {
        let d = &self.domain;
        let n = self.samples as f64;
        let mut observed = vec![0.0f64; d.cells() + 1];
        let outside = d.cells();
        let mut s = Sampler::new(self.seed, 0x6368_6932);
        for _ in 0..self.samples {
            let cell = sample(&mut s).and_then(|w| d.cell(w));
            observed[cell.unwrap_or(outside)] += 1.0;
        }
        let mut expected = vec![0.0f64; d.cells()];
        let (dx, dy) = (1.0 / d.n_theta as f64, 1.0 / d.n_phi as f64);
        let f = |x: f64, y: f64| {
            let (w, jac) = d.dir(x, y);
            let p = pdf(w);
            if p.is_finite() {
                p * jac
            } else {
                0.0
            }
        };
        let (mut integral, mut integral_error) = (0.0, 0.0);
        for i in 0..d.n_theta {
            for j in 0..d.n_phi {
                let (x0, y0) = (i as f64 * dx, j as f64 * dy);
                let coarse = simpson_3x3(&f, x0, x0 + dx, y0, y0 + dy);
                // Error target in counts: far below the cell's Poisson noise.
                let tol = 0.01 * (coarse * n).max(1.0).sqrt() / n;
                let (p, err) = adaptive(&f, x0, x0 + dx, y0, y0 + dy, coarse, tol, 0);
                expected[i * d.n_phi + j] = p * n;
                integral += p;
                integral_error += err;
            }
        }

        // Pool the cells expecting few samples, in increasing order of expectation
        // (Mitsuba's scheme), and flag samples where the pdf claims none can go.
        let mut order: Vec<usize> = (0..expected.len()).collect();
        order.sort_by(|&a, &b| expected[a].total_cmp(&expected[b]));
        let (mut stat, mut dof) = (0.0, 0usize);
        let (mut pool_exp, mut pool_obs) = (0.0, 0.0);
        let mut impossible = 0usize;
        let mut contributions = Vec::new();
        for &k in &order {
            let (e, o) = (expected[k], observed[k]);
            if e == 0.0 && o > 0.0 {
                impossible += o as usize;
            }
            if e < MIN_EXPECTED || (pool_exp > 0.0 && pool_exp < MIN_EXPECTED) {
                pool_exp += e;
                pool_obs += o;
            } else {
                let c = (o - e).powi(2) / e;
                stat += c;
                dof += 1;
                contributions.push((c, k));
            }
        }
        if pool_exp >= MIN_EXPECTED {
            stat += (pool_obs - pool_exp).powi(2) / pool_exp;
            dof += 1;
        }
        let dof = dof.saturating_sub(1).max(1);
        let p_value = ChiSquared::new(dof as f64)
            .map(|c| c.sf(stat))
            .unwrap_or(0.0);
        contributions.sort_by(|a, b| b.0.total_cmp(&a.0));
        let worst = contributions
            .iter()
            .take(5)
            .map(|&(_, k)| {
                let (i, j) = (k / d.n_phi, k % d.n_phi);
                let x = (i as f64 + 0.5) * dx;
                let theta = d.theta_max * x.powf(d.power);
                (
                    theta.to_degrees(),
                    360.0 * (j as f64 + 0.5) * dy,
                    observed[k],
                    expected[k],
                )
            })
            .collect();
        Chi2Outcome {
            name: self.name.clone(),
            statistic: stat,
            dof,
            p_value,
            threshold: sidak(SUITE_SIGNIFICANCE, SUITE_TESTS),
            impossible,
            integral,
            integral_error,
            lost: observed[outside],
            lost_expected: (1.0 - integral).max(0.0) * n,
            samples: n,
            worst,
        }
    }
}

/// Simpson's rule on `[0, 1]`: its nodes include the ends, so that a cell whose pdf is
/// nonzero only in a sliver along an edge (where a lobe's support begins, e.g. the
/// horizon of a refracted lobe) is not taken for empty, as an interior-node rule would.
const SIMPSON: [(f64, f64); 3] = [(0.0, 1.0 / 6.0), (0.5, 4.0 / 6.0), (1.0, 1.0 / 6.0)];

fn simpson_3x3(f: &impl Fn(f64, f64) -> f64, x0: f64, x1: f64, y0: f64, y1: f64) -> f64 {
    let mut sum = 0.0;
    for &(u, wu) in &SIMPSON {
        for &(v, wv) in &SIMPSON {
            sum += wu * wv * f(x0 + (x1 - x0) * u, y0 + (y1 - y0) * v);
        }
    }
    sum * (x1 - x0) * (y1 - y0)
}

/// Adaptive quadrature by quadrisection: accept the four children's sum when it agrees
/// with the parent's estimate within `tol`, else recurse with `tol / 2` (depth ≤ 7).
/// Returns the integral and the sum of the accepted `|children − parent|`, a bound on
/// its error (the children's sum, which is kept, is usually far better).
#[allow(clippy::too_many_arguments)]
fn adaptive(
    f: &impl Fn(f64, f64) -> f64,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    whole: f64,
    tol: f64,
    depth: u32,
) -> (f64, f64) {
    let (xm, ym) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let quads = [
        (x0, xm, y0, ym),
        (xm, x1, y0, ym),
        (x0, xm, ym, y1),
        (xm, x1, ym, y1),
    ];
    let parts = quads.map(|(a, b, c, d)| simpson_3x3(f, a, b, c, d));
    let sum: f64 = parts.iter().sum();
    if depth >= 7 || (sum - whole).abs() <= tol {
        return (sum, (sum - whole).abs());
    }
    let (mut total, mut err) = (0.0, 0.0);
    for (q, part) in quads.iter().zip(parts) {
        let (v, e) = adaptive(f, q.0, q.1, q.2, q.3, part, tol * 0.5, depth + 1);
        total += v;
        err += e;
    }
    (total, err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uniform_sphere(u: [f64; 2]) -> V3<f64> {
        let z = 1.0 - 2.0 * u[0];
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = 2.0 * PI * u[1];
        V3::new(r * phi.cos(), r * phi.sin(), z)
    }

    #[test]
    fn the_grid_maps_directions_to_their_cells() {
        let d = Domain::new(V3::new(0.3, -0.2, 0.9))
            .power(2.5)
            .resolution(7, 9);
        for i in 0..7 {
            for j in 0..9 {
                let (w, _) = d.dir((i as f64 + 0.5) / 7.0, (j as f64 + 0.5) / 9.0);
                assert_eq!(d.cell(w), Some(i * 9 + j));
            }
        }
        // The Jacobian integrates to the sphere's solid angle.
        let all = simpson_3x3(&|x, y| d.dir(x, y).1, 0.0, 1.0, 0.0, 1.0);
        let (fine, _) = adaptive(&|x, y| d.dir(x, y).1, 0.0, 1.0, 0.0, 1.0, all, 1e-10, 0);
        assert!((fine - 4.0 * PI).abs() < 1e-8, "{fine}");
    }

    #[test]
    fn accepts_a_correct_sampler_and_rejects_wrong_ones() {
        let domain = Domain::new(V3::new(0.0, 0.0, 1.0));
        let uniform = |_: V3<f64>| 1.0 / (4.0 * PI);
        let ok = Chi2Test::new("uniform", domain)
            .samples(100_000)
            .run(|s| Some(uniform_sphere(s.next_2d())), uniform);
        ok.assert_ok();
        assert!((ok.integral - 1.0).abs() < 1e-9);
        // A slightly non-uniform sampler.
        let skewed = Chi2Test::new("skewed", domain).samples(100_000).run(
            |s| {
                let u = s.next_2d();
                Some(uniform_sphere([u[0].powf(1.05), u[1]]))
            },
            uniform,
        );
        assert!(!skewed.passed(), "{skewed}");
        // A sampler losing 2 % of its samples while the pdf claims all.
        let lossy = Chi2Test::new("lossy", domain).samples(100_000).run(
            |s| {
                let u = s.next_2d();
                (s.next_f64() > 0.02).then(|| uniform_sphere(u))
            },
            uniform,
        );
        assert!(!lossy.lost_ok(), "{lossy}");
        // ... which passes once the pdf owns up to the loss.
        let owned = Chi2Test::new("lossy, honest pdf", domain)
            .samples(100_000)
            .run(
                |s| {
                    let u = s.next_2d();
                    (s.next_f64() > 0.02).then(|| uniform_sphere(u))
                },
                |_| 0.98 / (4.0 * PI),
            );
        owned.assert_ok();
        // Samples where the pdf is zero.
        let upper = Chi2Test::new("hemisphere pdf", domain)
            .samples(100_000)
            .run(
                |s| Some(uniform_sphere(s.next_2d())),
                |w| if w.z > 0.0 { 1.0 / (2.0 * PI) } else { 0.0 },
            );
        assert!(upper.impossible > 0 && !upper.passed());
    }

    #[test]
    fn sidak_correction() {
        assert!((sidak(0.01, 1) - 0.01).abs() < 1e-15);
        let a = sidak(0.01, 100);
        assert!((1.0 - (1.0 - a).powi(100) - 0.01).abs() < 1e-12);
    }
}
