//! How closely a fitted material reproduces the photos it was fitted to, per capture, in
//! texture space.
//!
//! The held-out error says how well a fit predicts lights it never saw; this says whether
//! it even reproduces the ones it did. The two fail for different reasons: a fit that
//! misses its own training photos by well above their noise has stopped short (the
//! optimiser, or a model that cannot represent them), and no held-out light is to blame.
//! That is how the layered phase was found to be bound by its gradient's noise
//! (`BENCHMARKS.md`, "four paths per observation": the leaf's fit missed its own
//! transmission photos by 21 % where the truth missed them by 8 %).
//!
//! The measure, per capture `i` over every training observation `o` it made and every
//! channel `c`: `√(Σ (p̂ᴬ_oc − y_oc)(p̂ᴮ_oc − y_oc) / Σ y_oc²)`, where `y` is the photo
//! and `p̂ᴬ`, `p̂ᴮ` two independent estimates of the prediction `¼ Σ_q F(wi_q, wo_q) E_q`
//! (`obs`, "Four frames per texel"). The product is unbiased for the square of the
//! *converged* prediction's residual, so the figure does not include the Monte Carlo
//! noise of the estimate (the same device as the held-out renders'
//! `relative_rmse_converged`). The basic model's prediction is exact (closed form,
//! [`super::basic`]), so there `p̂ᴬ = p̂ᴮ`. The layered estimates use hero-channel paths
//! (one path for all three channels, [`crate::layered::eval_sample_hero`]): with plain
//! values, unlike the fit's gradients, they cost about 1/1.6 of one walk per channel.

use super::basic::coefficients;
use super::obs::{Obs, Observations, FRAMES, FRAME_WEIGHT};
use super::pipeline::{basic_fit_of, layered_fit_of};
use super::{check_cancel, FitError, Monitor};
use crate::bsdf::basic::BasicModel;
use crate::layered::{self, LayeredParams};
use crate::layered::{Estimator, WalkConfig};
use crate::material::{Material, ModelKind};
use crate::math::Sampler;

/// How the layered model's predictions are estimated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResidualOptions {
    /// Hero-channel paths per texel quarter in each of the two independent estimates.
    pub samples: u32,
    pub seed: u64,
    /// The walk's path-length limit (the paper's 32).
    pub max_bounces: u32,
}

impl Default for ResidualOptions {
    fn default() -> Self {
        Self {
            samples: 2,
            seed: 1,
            max_bounces: 32,
        }
    }
}

/// Which sides a capture's light and camera are on, as most of its observations see them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CaptureKind {
    /// Light and camera in front.
    FrontReflection,
    /// Light and camera behind.
    BackReflection,
    /// Light in front, camera behind.
    TransmissionFromFront,
    /// Light behind, camera in front.
    TransmissionFromBack,
}

impl CaptureKind {
    /// Every kind, in report order (`kind as usize` indexes it).
    pub const ALL: [Self; 4] = [
        Self::FrontReflection,
        Self::BackReflection,
        Self::TransmissionFromFront,
        Self::TransmissionFromBack,
    ];
    fn of(o: &Obs) -> Self {
        match (o.is_reflection(), o.lit_from_front()) {
            (true, true) => Self::FrontReflection,
            (true, false) => Self::BackReflection,
            (false, true) => Self::TransmissionFromFront,
            (false, false) => Self::TransmissionFromBack,
        }
    }
    /// A short description.
    pub fn label(self) -> &'static str {
        match self {
            Self::FrontReflection => "front reflection",
            Self::BackReflection => "back reflection",
            Self::TransmissionFromFront => "transmission, lit from the front",
            Self::TransmissionFromBack => "transmission, lit from behind",
        }
    }
}

/// One capture's residual on its training observations.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CaptureResidual {
    /// Index into the bundle's `captures`.
    pub capture: usize,
    /// Observations (texels) it contributed.
    pub observations: usize,
    /// What most of them are; none without observations.
    pub kind: Option<CaptureKind>,
    /// `√(Σ (p̂ᴬ − y)(p̂ᴮ − y) / Σ y²)`; none where its photos are all black. A negative
    /// square (possible only when the prediction is within its own noise of the photos)
    /// counts as zero.
    pub relative_rmse: Option<f64>,
    /// `Σ (p̂ᴬ − y)(p̂ᴮ − y) / Σ y²` itself, unbiased for the converged prediction's
    /// relative mean square and so possibly negative: what to average over runs.
    pub relative_square: Option<f64>,
}

/// Per capture (`0..captures`): the sums behind [`CaptureResidual::relative_rmse`].
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    residual: f64,
    photo: f64,
    /// Observations per [`CaptureKind`] (their sum is the capture's observations).
    kinds: [usize; 4],
}

/// One observation's share of its capture's [`Sums`].
#[derive(Clone, Copy, Debug)]
struct Term {
    capture: u32,
    kind: CaptureKind,
    residual: f64,
    photo: f64,
}

/// What a texel's observations are predicted with.
enum Predictor {
    Basic {
        model: BasicModel<f64>,
        /// Per observed texel: `[diffuse_front, diffuse_back, transmission]` RGB.
        albedos: Vec<[[f64; 3]; 3]>,
    },
    Layered(Vec<LayeredParams>),
}

/// Texels per progress report (and cancellation check).
const BATCH: usize = 512;

/// The residual of `material` on the observations `obs` it was fitted to, per capture
/// of a bundle with `captures` captures (those without observations report none).
/// `material` must have `obs`'s texture size.
pub fn capture_residuals(
    material: &Material,
    obs: &Observations,
    captures: usize,
    opts: &ResidualOptions,
    monitor: &dyn Monitor,
) -> Result<Vec<CaptureResidual>, FitError> {
    if opts.samples == 0 {
        return Err(FitError::Invalid(
            "residuals: samples per quarter must be at least 1".into(),
        ));
    }
    if let Some(o) = obs.obs.iter().find(|o| o.capture as usize >= captures) {
        return Err(FitError::Invalid(format!(
            "residuals: an observation of capture {} in a bundle of {captures}",
            o.capture
        )));
    }
    let predictor = match material.model {
        ModelKind::Basic => {
            let fit = basic_fit_of(material, obs)?;
            let g = fit.globals;
            let model = BasicModel::new(g.roughness_front, g.roughness_back, g.ior)
                .map_err(|e| FitError::Invalid(format!("residuals: {e}")))?;
            Predictor::Basic {
                model,
                albedos: fit.albedos,
            }
        }
        ModelKind::Layered => {
            let fit = layered_fit_of(material, obs)?;
            Predictor::Layered(
                fit.texels
                    .iter()
                    .map(|t| super::layered::layered_params(t, &fit.globals))
                    .collect(),
            )
        }
    };
    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces: opts.max_bounces,
    };
    let mut total = vec![Sums::default(); captures];
    let mut per_texel: Vec<Vec<Term>> = Vec::new();
    let mut start = 0;
    while start < obs.len() {
        let end = (start + BATCH).min(obs.len());
        per_texel.clear();
        per_texel.resize(end - start, Vec::new());
        crate::par::for_each_indexed(&mut per_texel, |i, out| {
            let k = start + i;
            for (m, o) in obs.of(k).iter().enumerate() {
                let (a, b) = match &predictor {
                    Predictor::Basic { model, albedos } => {
                        let p = basic_prediction(model, &albedos[k], o);
                        (p, p)
                    }
                    Predictor::Layered(params) => {
                        let stream = (u64::from(obs.texels[k]) << 16) | m as u64;
                        let mut rng = Sampler::new(opts.seed, stream);
                        let a = layered_prediction(&params[k], o, cfg, opts.samples, &mut rng);
                        let b = layered_prediction(&params[k], o, cfg, opts.samples, &mut rng);
                        (a, b)
                    }
                };
                let mut term = Term {
                    capture: o.capture,
                    kind: CaptureKind::of(o),
                    residual: 0.0,
                    photo: 0.0,
                };
                for c in 0..3 {
                    let y = f64::from(o.radiance[c]);
                    term.residual += (a[c] - y) * (b[c] - y);
                    term.photo += y * y;
                }
                out.push(term);
            }
        });
        for term in per_texel.iter().flatten() {
            let t = &mut total[term.capture as usize];
            t.residual += term.residual;
            t.photo += term.photo;
            t.kinds[term.kind as usize] += 1;
        }
        monitor.progress("residuals", end as u64, obs.len() as u64, None);
        check_cancel(monitor)?;
        start = end;
    }
    Ok(total
        .iter()
        .enumerate()
        .map(|(capture, s)| {
            let square = (s.photo > 0.0 && s.residual.is_finite()).then(|| s.residual / s.photo);
            let n = s.kinds.iter().sum();
            let most = (0..4).max_by_key(|&i| s.kinds[i]).unwrap_or(0);
            CaptureResidual {
                capture,
                observations: n,
                kind: (n > 0).then_some(CaptureKind::ALL[most]),
                relative_rmse: square.map(|q| q.max(0.0).sqrt()),
                relative_square: square,
            }
        })
        .collect())
}

/// The basic model's prediction of an observation, per channel: `b + a · albedo` of the
/// lobe it involves ([`coefficients`]).
fn basic_prediction(model: &BasicModel<f64>, albedos: &[[f64; 3]; 3], o: &Obs) -> [f64; 3] {
    let (b, a) = coefficients(model, o);
    let albedo = albedos[o.lobe()];
    [0, 1, 2].map(|c| b[c] + a[c] * albedo[c])
}

/// An estimate of the layered prediction `¼ Σ_q F(wi_q, wo_q) E_q` with `samples`
/// hero-channel paths in each quarter.
fn layered_prediction(
    p: &LayeredParams,
    o: &Obs,
    cfg: WalkConfig,
    samples: u32,
    rng: &mut Sampler,
) -> [f64; 3] {
    let mut pred = [0.0; 3];
    let w = FRAME_WEIGHT / f64::from(samples);
    for f in &o.frames[..FRAMES] {
        if f.irradiance.iter().all(|&e| e <= 0.0) {
            continue; // a shadowed quarter
        }
        for _ in 0..samples {
            let x = layered::eval_sample_hero(p, f.wi(), f.wo(), cfg, rng);
            for (c, v) in pred.iter_mut().enumerate() {
                *v += x[c] * f.e(c) * w;
            }
        }
    }
    pred
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::layered::LayeredFit;
    use crate::fit::testkit;
    use crate::fit::Silent;

    /// The material of `fit` on the synthetic problem's shape.
    fn material_of(fit: &LayeredFit, o: &Observations, p: &testkit::Problem) -> Material {
        fit.to_material(
            o,
            p.truth.object_plane,
            &p.truth.height_mm,
            &p.truth.mask,
            serde_json::Value::Null,
        )
        .unwrap()
    }

    #[test]
    fn basic_residuals_are_exact() {
        // Photos replaced by the basic truth's own predictions: zero residual, to the f32
        // rounding of the photos; photos 1.1× the predictions: exactly 0.1 / 1.1.
        let p = testkit::problem(ModelKind::Basic, 16, 1);
        let mut o = p.observations();
        let captures = p.bundle.manifest.captures.len();
        let fit = basic_fit_of(&p.truth, &o).unwrap();
        let g = fit.globals;
        let model = BasicModel::new(g.roughness_front, g.roughness_back, g.ior).unwrap();
        let exact = |o: &mut Observations, scale: f64| {
            for k in 0..o.len() {
                let (a, b) = (o.offsets[k] as usize, o.offsets[k + 1] as usize);
                for ob in &mut o.obs[a..b] {
                    let pred = basic_prediction(&model, &fit.albedos[k], ob);
                    ob.radiance = pred.map(|v| (scale * v) as f32);
                }
            }
        };
        let opts = ResidualOptions::default();
        let counts = o.count_by_capture(captures);
        for (scale, expected) in [(1.0, 0.0), (1.1, 0.1 / 1.1)] {
            exact(&mut o, scale);
            let r = capture_residuals(&p.truth, &o, captures, &opts, &Silent).unwrap();
            assert_eq!(r.len(), captures);
            for c in &r {
                assert_eq!(c.observations, counts[c.capture]);
                if c.observations == 0 {
                    continue;
                }
                let e = c.relative_rmse.unwrap();
                assert!(
                    (e - expected).abs() < 1e-5,
                    "capture {}: {e} vs {expected}",
                    c.capture
                );
            }
        }
        assert!(counts.iter().filter(|&&n| n > 0).count() > captures / 2);
    }

    #[test]
    fn layered_residuals_are_unbiased_in_the_square() {
        // A material off the truth (front albedo 0.8×, back thickness 1.5×) against the
        // truth's photos: with 1 path per quarter per estimate its per-capture mean square
        // over independent seeds (the signed squares) must agree with 16 paths' within 4.5
        // standard errors.
        // The products of independent estimates carry no Monte Carlo variance of their
        // own; the square of one estimate would add `Σ Var(p̂) / Σ y²`, which at 1 path is
        // many tolerances here (checked below, so the test can tell the two apart).
        let (o, truth, globals) = crate::fit::layered::tests::synthetic(16, 64);
        let p = testkit::problem(ModelKind::Layered, 16, 1);
        let captures = p.bundle.manifest.captures.len();
        let mut fit = LayeredFit {
            globals,
            texels: truth,
            losses: Vec::new(),
        };
        for t in &mut fit.texels {
            t[0] = t[0].map(|a| 0.8 * a);
            t[3] = t[3].map(|x| 1.5 * x);
        }
        let m = material_of(&fit, &o, &p);
        let squares = |samples: u32, seed: u64| -> Vec<f64> {
            let opts = ResidualOptions {
                samples,
                seed,
                ..Default::default()
            };
            capture_residuals(&m, &o, captures, &opts, &Silent)
                .unwrap()
                .iter()
                .map(|c| c.relative_square.unwrap_or(f64::NAN))
                .collect()
        };
        let seeds = 8;
        let stats = |samples: u32| {
            let runs: Vec<Vec<f64>> = (0..seeds).map(|s| squares(samples, 100 + s)).collect();
            (0..captures)
                .map(|i| {
                    let x: Vec<f64> = runs.iter().map(|r| r[i]).collect();
                    let n = x.len() as f64;
                    let mean = x.iter().sum::<f64>() / n;
                    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
                    (mean, (var / n).sqrt())
                })
                .collect::<Vec<_>>()
        };
        let (one, many) = (stats(1), stats(16));
        // The square of a single 1-path estimate, per capture (one seed).
        let cfg = WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        };
        let params: Vec<LayeredParams> = fit
            .texels
            .iter()
            .map(|t| crate::fit::layered::layered_params(t, &fit.globals))
            .collect();
        let mut naive = vec![(0.0, 0.0); captures];
        let mut rng = Sampler::new(7, 7);
        for (k, texel_params) in params.iter().enumerate().take(o.len()) {
            for ob in o.of(k) {
                let a = layered_prediction(texel_params, ob, cfg, 1, &mut rng);
                let n = &mut naive[ob.capture as usize];
                for (c, a_c) in a.iter().enumerate() {
                    let y = f64::from(ob.radiance[c]);
                    n.0 += (a_c - y).powi(2);
                    n.1 += y * y;
                }
            }
        }
        let (mut checked, mut told_apart) = (0, 0);
        for i in 0..captures {
            let ((m1, s1), (m16, s16)) = (one[i], many[i]);
            if !m1.is_finite() {
                continue;
            }
            let tol = 4.5 * (s1 * s1 + s16 * s16).sqrt();
            assert!(
                (m1 - m16).abs() <= tol,
                "capture {i}: mean square {m1} ± {s1} at 1 path, {m16} ± {s16} at 16"
            );
            checked += 1;
            if naive[i].0 / naive[i].1 - m16 > tol {
                told_apart += 1;
            }
        }
        assert!(checked > captures / 2, "{checked}");
        assert!(told_apart > checked / 2, "{told_apart} of {checked}");
    }

    #[test]
    fn a_wrong_material_misses_the_captures_it_changes() {
        // Half the front albedo: the front-lit reflection captures, which see the front
        // layer, miss by far more than the truth does.
        let (o, truth, globals) = crate::fit::layered::tests::synthetic(16, 64);
        let p = testkit::problem(ModelKind::Layered, 16, 1);
        let captures = p.bundle.manifest.captures.len();
        let fit = LayeredFit {
            globals,
            texels: truth,
            losses: Vec::new(),
        };
        let mut wrong = fit.clone();
        for t in &mut wrong.texels {
            t[0] = t[0].map(|a| 0.5 * a);
        }
        let opts = ResidualOptions::default();
        let own = capture_residuals(&material_of(&fit, &o, &p), &o, captures, &opts, &Silent);
        let off = capture_residuals(&material_of(&wrong, &o, &p), &o, captures, &opts, &Silent);
        let (own, off) = (own.unwrap(), off.unwrap());
        let front_reflection: Vec<usize> = (0..captures)
            .filter(|&i| {
                o.obs
                    .iter()
                    .any(|x| x.capture as usize == i && x.is_reflection() && x.lit_from_front())
            })
            .collect();
        assert!(!front_reflection.is_empty());
        for &i in &front_reflection {
            assert_eq!(own[i].kind, Some(CaptureKind::FrontReflection));
            let (e0, e1) = (own[i].relative_rmse.unwrap(), off[i].relative_rmse.unwrap());
            assert!(e1 > 3.0 * e0 && e1 > 0.05, "capture {i}: {e0} -> {e1}");
        }
    }

    #[test]
    fn bad_input_is_one_clear_error() {
        let (o, truth, globals) = crate::fit::layered::tests::synthetic(16, 4);
        let p = testkit::problem(ModelKind::Layered, 16, 1);
        let fit = LayeredFit {
            globals,
            texels: truth,
            losses: Vec::new(),
        };
        let m = material_of(&fit, &o, &p);
        let opts = ResidualOptions::default();
        let e = capture_residuals(&m, &o, 3, &opts, &Silent).unwrap_err();
        assert!(e.to_string().contains("bundle of 3"), "{e}");
        let zero = ResidualOptions { samples: 0, ..opts };
        let e = capture_residuals(&m, &o, 44, &zero, &Silent).unwrap_err();
        assert!(e.to_string().contains("at least 1"), "{e}");
    }
}
