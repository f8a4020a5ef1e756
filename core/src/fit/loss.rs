//! Photometric losses (paper Sec. 6.2) and the per-observation weights they reduce to.
//!
//! Every loss here is a weighted ℓ2 over observations, `Σ w · (pred − obs)²`, with the
//! weight *held constant in the gradient* (recomputed between steps from the current
//! prediction — iteratively reweighted least squares):
//! - [`LossKind::L2`]: `w = 1`. Bright views (specular highlights, straight-through
//!   transmission) dominate.
//! - [`LossKind::ToneMapped`]: ℓ2 on tone-mapped values `T(x) = x / (x + s)` (Reinhard,
//!   `s` the median observed radiance). Against a photo `y` the weight is the one whose
//!   held-constant gradient is the tone-mapped loss's own ([`LossKind::irls_weight`]):
//!   `∂(T(p) − T(y))²/∂p = 2 T'(p) (T(p) − T(y)) = 2 w (p − y)` with
//!   `w = T'(p) · (T(p) − T(y)) / (p − y) = s² / ((p + s)³ (y + s))`. At the solution
//!   (`p = y`) it is the Gauss–Newton weight `T'(p)² = s² / (p + s)⁴`
//!   ([`LossKind::weight`]); away from it the first-order weight `T'(p)²` would
//!   understate the gradient of a too-bright prediction by `(y + s) / (p + s)`.
//! - [`LossKind::VarianceWeighted`] (the paper's choice): each residual weighted by the
//!   inverse of the rendered value's Monte Carlo variance. For a Monte Carlo estimate the
//!   variance is that of the estimator (the layered phase measures it); for the basic
//!   model, evaluated exactly here, the variance of the paper's path-traced render of it
//!   is taken as relative, `Var ∝ pred²`, so `w = 1 / (pred² + floor²)` — a relative ℓ2,
//!   with a floor (`1e-3 s`) that keeps black pixels from dominating.
//!
//!   The layered phase takes the estimator's variance *at the photo's level*
//!   ([`LossKind::weight_at_photo`]): its relative variance `Var(p̂)/p²` times the observed
//!   value `y²`, i.e. the variance the rendered value would have were the prediction
//!   right. At the solution (`p ≈ y`) this is the paper's weight. Away from it, the
//!   variance of the prediction itself grows with the prediction, so a sharp spike that a
//!   wrong start predicts (too thin a layer: straight-through transmission) would weight
//!   itself down by `(y/p)²` and the fit would never remove it — measured on the
//!   full-size layered leaf (`BENCHMARKS.md`), where it kept straight-through
//!   transmission 2× too bright.
//!
//! Texture regularisers: total variation (the isotropic, smoothed form
//! `Σ √(|∇x|² + ε²)`) and range losses (quadratic penalties outside physical bounds).

use serde::{Deserialize, Serialize};

/// The variance-weighted loss's absolute floor, relative to the brightness scale: values
/// below `ABSOLUTE_FLOOR · scale` weigh as that.
const ABSOLUTE_FLOOR: f64 = 1e-3;

/// Which photometric loss a phase minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    L2,
    ToneMapped,
    VarianceWeighted,
}

impl LossKind {
    pub const ALL: [LossKind; 3] = [
        LossKind::L2,
        LossKind::ToneMapped,
        LossKind::VarianceWeighted,
    ];

    pub fn name(self) -> &'static str {
        match self {
            LossKind::L2 => "l2",
            LossKind::ToneMapped => "tone_mapped",
            LossKind::VarianceWeighted => "variance_weighted",
        }
    }

    /// The weight of a residual whose prediction `pred` is exact (no Monte Carlo noise of
    /// its own), `scale` the median observed radiance. For [`LossKind::VarianceWeighted`]
    /// the noise is taken as relative, `Var ∝ pred²`.
    pub fn weight(self, pred: f64, scale: f64) -> f64 {
        let s = scale.max(1e-12);
        match self {
            LossKind::L2 => 1.0,
            LossKind::ToneMapped => {
                let p = pred.max(0.0);
                s * s / (p + s).powi(4)
            }
            LossKind::VarianceWeighted => {
                let floor = ABSOLUTE_FLOOR * s;
                1.0 / (pred * pred + floor * floor)
            }
        }
    }

    /// The weight of the residual of an exact prediction `pred` against the photo value
    /// `photo` such that, held constant, `w · (pred − photo)²` has the loss's gradient at
    /// `pred` (iteratively reweighted least squares converges to the loss's own
    /// stationary points). For [`LossKind::ToneMapped`] that is
    /// `T'(p) (T(p) − T(y)) / (p − y) = s² / ((p + s)³ (y + s))` (module doc); plain ℓ2's
    /// is 1, and the variance-weighted loss's is its definition's, the inverse variance
    /// at the prediction held constant ([`LossKind::weight`]).
    pub fn irls_weight(self, pred: f64, photo: f64, scale: f64) -> f64 {
        match self {
            LossKind::ToneMapped => {
                let s = scale.max(1e-12);
                let (p, y) = (pred.max(0.0), photo.max(0.0));
                s * s / ((p + s).powi(3) * (y + s))
            }
            LossKind::L2 | LossKind::VarianceWeighted => self.weight(pred, scale),
        }
    }

    /// The weight of a residual whose prediction `pred` is a Monte Carlo estimate of
    /// variance `variance`, against the photo value `photo`. For
    /// [`LossKind::VarianceWeighted`] the variance is taken at the photo's level,
    /// `Var · (photo/pred)²` (the relative variance of the estimate times the observed
    /// value squared), plus a relative floor `(1e-2 · photo)²` and the absolute floor;
    /// predictions and photos below the absolute floor (`ABSOLUTE_FLOOR · scale`) count as
    /// the floor, so a black prediction cannot inflate the variance. The other losses
    /// ignore the variance ([`LossKind::irls_weight`]).
    pub fn weight_at_photo(self, pred: f64, variance: f64, photo: f64, scale: f64) -> f64 {
        match self {
            LossKind::VarianceWeighted => {
                let floor = ABSOLUTE_FLOOR * scale.max(1e-12);
                let (p, y) = (pred.max(floor), photo.max(floor));
                let var = (variance * (y / p).powi(2)).max(0.0) + (1e-2 * y).powi(2);
                1.0 / (var + floor * floor)
            }
            _ => self.irls_weight(pred, photo, scale),
        }
    }
}

/// The median of the observed radiances (all channels), the loss's brightness scale.
pub fn median_radiance(values: impl Iterator<Item = f32>) -> f64 {
    let mut v: Vec<f32> = values.filter(|x| x.is_finite() && *x > 0.0).collect();
    if v.is_empty() {
        return 1.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    f64::from(*m)
}

/// Smoothed total variation of a texture channel over the texels in `active`, and its
/// gradient added into `grad` with weight `lambda` (forward differences between active
/// neighbours).
pub fn total_variation(
    values: &[f64],
    width: usize,
    height: usize,
    active: &[bool],
    lambda: f64,
    eps: f64,
    grad: &mut [f64],
) -> f64 {
    total_variation_owned(values, width, height, active, None, lambda, eps, grad)
}

/// [`total_variation`] where only the terms of texels set in `owned` (each texel owns
/// the term of its forward differences) count toward the returned value, while the
/// gradient of every term is added. A texture split into tiles with a one-texel halo of
/// its neighbours' values: each tile owns its texels' terms, so the tiles' values sum to
/// the whole texture's, and each tile's gradient at its own texels is exact (the
/// halo's terms that involve them are included).
#[allow(clippy::too_many_arguments)]
pub fn total_variation_owned(
    values: &[f64],
    width: usize,
    height: usize,
    active: &[bool],
    owned: Option<&[bool]>,
    lambda: f64,
    eps: f64,
    grad: &mut [f64],
) -> f64 {
    let mut tv = 0.0;
    for j in 0..height {
        for i in 0..width {
            let k = j * width + i;
            if !active[k] {
                continue;
            }
            let dx = (i + 1 < width && active[k + 1]).then(|| values[k + 1] - values[k]);
            let dy = (j + 1 < height && active[k + width]).then(|| values[k + width] - values[k]);
            let (gx, gy) = (dx.unwrap_or(0.0), dy.unwrap_or(0.0));
            let m = (gx * gx + gy * gy + eps * eps).sqrt();
            if owned.is_none_or(|o| o[k]) {
                tv += m - eps;
            }
            let s = lambda / m;
            if let Some(d) = dx {
                grad[k + 1] += s * d;
                grad[k] -= s * d;
            }
            if let Some(d) = dy {
                grad[k + width] += s * d;
                grad[k] -= s * d;
            }
        }
    }
    lambda * tv
}

/// Quadratic penalty `λ·(lo − x)²` below `lo` and `λ·(x − hi)²` above `hi`, and its
/// derivative.
pub fn range_penalty(x: f64, lo: f64, hi: f64, lambda: f64) -> (f64, f64) {
    if x < lo {
        (lambda * (lo - x).powi(2), -2.0 * lambda * (lo - x))
    } else if x > hi {
        (lambda * (x - hi).powi(2), 2.0 * lambda * (x - hi))
    } else {
        (0.0, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn total_variation_gradient_matches_finite_differences() {
        let (w, h) = (5, 4);
        let vals: Vec<f64> = (0..w * h).map(|k| ((k * 37 % 11) as f64) * 0.1).collect();
        let mut active = vec![true; w * h];
        active[7] = false;
        let mut g = vec![0.0; w * h];
        let f0 = total_variation(&vals, w, h, &active, 0.3, 0.01, &mut g);
        for k in [0, 3, 8, 12, 19] {
            let e = 1e-6;
            let mut v = vals.clone();
            v[k] += e;
            let mut tmp = vec![0.0; w * h];
            let f1 = total_variation(&v, w, h, &active, 0.3, 0.01, &mut tmp);
            let fd = (f1 - f0) / e;
            assert!((fd - g[k]).abs() < 1e-4, "texel {k}: {fd} vs {}", g[k]);
        }
    }

    #[test]
    fn weights_follow_their_definitions() {
        assert_eq!(LossKind::L2.weight(5.0, 1.0), 1.0);
        // Relative: doubling the prediction quarters the weight (far above the floor).
        let a = LossKind::VarianceWeighted.weight(1.0, 1.0);
        let b = LossKind::VarianceWeighted.weight(2.0, 1.0);
        assert!((a / b - 4.0).abs() < 1e-3);
        // Tone mapping: d/dx x/(x+s) at x = s is 1/(4s).
        let t = LossKind::ToneMapped.weight(2.0, 2.0);
        assert!((t - (1.0f64 / 8.0).powi(2)).abs() < 1e-12);
    }
    #[test]
    fn the_tone_mapped_weight_gives_the_tone_mapped_loss_gradient() {
        let s = 0.7;
        let tm = |x: f64| x / (x + s);
        let k = LossKind::ToneMapped;
        for (p, y) in [(0.3, 0.3), (0.1, 0.9), (0.9, 0.1), (12.0, 0.5), (0.05, 2.0)] {
            let loss = |q: f64| (tm(q) - tm(y)).powi(2);
            let h = 1e-6;
            let fd = (loss(p + h) - loss(p - h)) / (2.0 * h);
            let irls = 2.0 * k.irls_weight(p, y, s) * (p - y);
            assert!(
                (fd - irls).abs() <= 1e-6 * fd.abs() + 1e-9,
                "p {p}, y {y}: loss gradient {fd} against the weight's {irls}"
            );
        }
        // At the solution it is the Gauss–Newton weight `T'(p)²`, which would give a
        // prediction 24× too bright only (y + s)/(p + s) ≈ 0.094 of the loss's gradient.
        assert!((k.irls_weight(0.3, 0.3, s) - k.weight(0.3, s)).abs() < 1e-15);
        let (p, y) = (12.0, 0.5);
        let ratio = k.weight(p, s) / k.irls_weight(p, y, s);
        assert!((ratio - (y + s) / (p + s)).abs() < 1e-12);
        // Plain ℓ2 and the variance-weighted loss keep their prediction-only weights.
        for k in [LossKind::L2, LossKind::VarianceWeighted] {
            assert_eq!(k.irls_weight(3.0, 1.0, 1.0), k.weight(3.0, 1.0));
        }
    }

    #[test]
    fn the_variance_at_the_photos_level_does_not_let_a_spike_discount_itself() {
        let vw = LossKind::VarianceWeighted;
        // Inverse of the variance plus the relative and absolute floors, at `y`.
        let inverse = |var: f64, y: f64| 1.0 / (var + (1e-2 * y).powi(2) + ABSOLUTE_FLOOR.powi(2));
        // At the solution it is the inverse of the prediction's own variance.
        let (p, var) = (2.0, 0.5);
        assert!((vw.weight_at_photo(p, var, p, 1.0) - inverse(var, p)).abs() < 1e-12);
        // A spike predicted 4× too bright, its variance 16× the solution's (relative
        // variance unchanged): weighted as the solution, not as its own 16× variance.
        let at_y = vw.weight_at_photo(4.0 * p, 16.0 * var, p, 1.0);
        assert!((at_y - inverse(var, p)).abs() < 1e-12);
        assert!(at_y > 10.0 * inverse(16.0 * var, 4.0 * p));
        // The other losses ignore the variance.
        for k in [LossKind::L2, LossKind::ToneMapped] {
            assert_eq!(
                k.weight_at_photo(3.0, 1.0, 1.0, 1.0),
                k.irls_weight(3.0, 1.0, 1.0)
            );
        }
        // A black prediction or photo stays finite.
        assert!(vw.weight_at_photo(0.0, 0.0, 1.0, 1.0).is_finite());
        assert!(vw.weight_at_photo(1.0, 0.1, 0.0, 1.0).is_finite());
    }
}
