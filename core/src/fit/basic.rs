//! Phase 2 (paper Sec. 6): the basic two-sided model on a fixed shape.
//!
//! For fixed globals (`roughness_front`, `roughness_back`, `ior`) the basic model is
//! *linear* in its three albedo textures, and each observation involves exactly one of
//! them: front reflection (`wi.z > 0`, `wo.z > 0`) predicts, per quarter of the texel
//! (`obs`, "Four frames per texel"), `E · (f_spec + w(μi) · diffuse_front / π)`, back
//! reflection the same with the back side's lobe and `diffuse_back`, transmission
//! `E · w(μi) · transmission / π` (`model.md`); the observation's prediction, the mean
//! over its quarters, is `b + a · albedo` per channel. So, per texel and channel, each
//! albedo is a one-dimensional weighted least
//! squares problem with a closed-form solution, clamped to `[0, 1]` (exact for a
//! box-constrained 1-D quadratic). The globals are then fitted on the *profile* loss —
//! textures eliminated — by Adam in log space; by the envelope theorem the profile loss's
//! gradient is the partial derivative at the eliminated optimum, computed with dual
//! numbers through the model (including its `E_ss`/`E_spec` tables). The weights of the
//! chosen [`LossKind`] are recomputed from the current prediction and the photo (IRLS,
//! [`LossKind::irls_weight`]).

use super::adam::Adam;
use super::loss::{median_radiance, LossKind};
use super::obs::{Obs, Observations, FRAME_WEIGHT};
use super::{check_cancel, FitError, Monitor};
use crate::bsdf::basic::BasicModel;
use crate::bundle::Side;
use crate::math::{Dual, Real, V3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The basic model's global parameters (`model.md`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasicGlobals {
    pub roughness_front: f64,
    pub roughness_back: f64,
    pub ior: f64,
}

impl Default for BasicGlobals {
    /// A neutral start: moderately rough, a typical organic index.
    fn default() -> Self {
        Self {
            roughness_front: 0.3,
            roughness_back: 0.3,
            ior: 1.5,
        }
    }
}

/// Settings of [`fit_basic`].
#[derive(Clone, Copy, Debug)]
pub struct BasicFitOptions {
    /// Adam steps on the globals (each re-solves every texture in closed form).
    pub iterations: usize,
    pub loss: LossKind,
    pub learning_rate: f64,
    /// Whether the globals are fitted (otherwise only the textures).
    pub fit_globals: bool,
}

impl Default for BasicFitOptions {
    fn default() -> Self {
        Self {
            iterations: 40,
            loss: LossKind::VarianceWeighted,
            learning_rate: 0.04,
            fit_globals: true,
        }
    }
}

/// The result of [`fit_basic`]: per observed texel (in `Observations::texels` order) the
/// three albedos, `[diffuse_front, diffuse_back, transmission]`, and which were observed.
#[derive(Clone, Debug)]
pub struct BasicFit {
    pub globals: BasicGlobals,
    pub albedos: Vec<[[f64; 3]; 3]>,
    pub observed: Vec<[bool; 3]>,
    /// Relative loss `Σ w r² / Σ w obs²` before each step, then after the last.
    pub losses: Vec<f64>,
}

/// Which albedo an observation involves: 0 diffuse_front, 1 diffuse_back, 2 transmission.
pub fn lobe_of(o: &Obs) -> usize {
    o.lobe()
}

/// Per channel `(b, a)` of an observation: the prediction is `b + a · albedo`, the mean
/// over the texel's quarters of `E · (f_spec + w(μi) · albedo / π)` (no `f_spec` for
/// transmission).
pub(crate) fn coefficients<T: Real>(model: &BasicModel<T>, o: &Obs) -> ([T; 3], [T; 3]) {
    let (mut b, mut a) = ([T::cst(0.0); 3], [T::cst(0.0); 3]);
    for f in &o.frames {
        let (fb, fa) = frame_coefficients(model, f.wi(), f.wo(), f.irradiance.map(f64::from));
        for c in 0..3 {
            b[c] += fb[c];
            a[c] += fa[c];
        }
    }
    (b, a)
}

/// One quarter's share of [`coefficients`]: `FRAME_WEIGHT · E · (f_spec, w(μi) / π)`
/// (no `f_spec` for transmission), per channel.
pub(crate) fn frame_coefficients<T: Real>(
    model: &BasicModel<T>,
    wi: V3<f64>,
    wo: V3<f64>,
    irradiance: [f64; 3],
) -> ([T; 3], [T; 3]) {
    if irradiance.iter().all(|&e| e <= 0.0) {
        return ([T::cst(0.0); 3], [T::cst(0.0); 3]); // a shadowed quarter
    }
    let side = if wi.z > 0.0 { Side::Front } else { Side::Back };
    let wa = model.residual_weight(side, wi.z.abs()) * (FRAME_WEIGHT / PI);
    let wb = if (wi.z > 0.0) != (wo.z > 0.0) {
        T::cst(0.0)
    } else {
        model.eval_specular(wi, wo) * FRAME_WEIGHT
    };
    (irradiance.map(|e| wb * e), irradiance.map(|e| wa * e))
}

/// Per texel: the closed-form albedos for `weights` (per observation and channel).
fn solve(
    obs: &[Obs],
    coef: &[([f64; 3], [f64; 3])],
    weights: &[[f64; 3]],
) -> ([[f64; 3]; 3], [bool; 3]) {
    let mut num = [[0.0; 3]; 3];
    let mut den = [[0.0; 3]; 3];
    for ((o, (b, a)), w) in obs.iter().zip(coef).zip(weights) {
        let l = lobe_of(o);
        for c in 0..3 {
            num[l][c] += w[c] * a[c] * (f64::from(o.radiance[c]) - b[c]);
            den[l][c] += w[c] * a[c] * a[c];
        }
    }
    let mut x = [[0.0; 3]; 3];
    let mut seen = [false; 3];
    for l in 0..3 {
        for c in 0..3 {
            if den[l][c] > 0.0 {
                seen[l] = true;
                x[l][c] = (num[l][c] / den[l][c]).clamp(0.0, 1.0);
            }
        }
    }
    (x, seen)
}

/// The loss weights of a texel's observations for predictions `pred`
/// ([`LossKind::irls_weight`] against each observation's photo).
fn weights_for(
    loss: LossKind,
    obs: &[Obs],
    pred: impl Iterator<Item = [f64; 3]>,
    scale: f64,
) -> Vec<[f64; 3]> {
    obs.iter()
        .zip(pred)
        .map(|(o, p)| [0, 1, 2].map(|c| loss.irls_weight(p[c], f64::from(o.radiance[c]), scale)))
        .collect()
}

/// One texel at the current globals: its albedos, weighted loss, `Σ w obs²` and the loss's
/// gradient with respect to the globals (in the model's parameters).
fn texel_step(
    model: &BasicModel<Dual<3>>,
    model_f: &BasicModel<f64>,
    obs: &[Obs],
    loss: LossKind,
    scale: f64,
) -> TexelOut {
    let coef: Vec<([f64; 3], [f64; 3])> = obs.iter().map(|o| coefficients(model_f, o)).collect();
    let predict = |x: [[f64; 3]; 3]| -> Vec<[f64; 3]> {
        obs.iter()
            .zip(&coef)
            .map(|(o, (b, a))| {
                let l = lobe_of(o);
                [0, 1, 2].map(|c| b[c] + a[c] * x[l][c])
            })
            .collect()
    };
    // IRLS: weights from the photo, then twice from the prediction.
    let mut w = weights_for(
        loss,
        obs,
        obs.iter().map(|o| o.radiance.map(f64::from)),
        scale,
    );
    let (mut x, mut seen) = solve(obs, &coef, &w);
    for _ in 0..2 {
        w = weights_for(loss, obs, predict(x).into_iter(), scale);
        (x, seen) = solve(obs, &coef, &w);
    }
    let mut out = TexelOut {
        albedos: x,
        seen,
        ..Default::default()
    };
    for (o, wt) in obs.iter().zip(&w) {
        let (b, a) = coefficients(model, o);
        let l = lobe_of(o);
        for c in 0..3 {
            let obs_c = f64::from(o.radiance[c]);
            let r = b[c] + a[c] * x[l][c] - obs_c;
            out.loss += wt[c] * r.v * r.v;
            out.norm += wt[c] * obs_c * obs_c;
            for (g, d) in out.grad.iter_mut().zip(r.d) {
                *g += 2.0 * wt[c] * r.v * d;
            }
        }
    }
    out
}

#[derive(Clone, Copy, Debug, Default)]
struct TexelOut {
    albedos: [[f64; 3]; 3],
    seen: [bool; 3],
    loss: f64,
    norm: f64,
    grad: [f64; 3],
}

/// Bounds of the globals during the fit (`model.md`: α > 0; the basic model's tables
/// cover α ≤ 2, η ≤ 3).
const ROUGHNESS_RANGE: (f64, f64) = (0.02, 1.5);
const IOR_RANGE: (f64, f64) = (1.05, 2.5);

/// One pass over every texel at `g`: the per-texel results, the relative loss and its
/// gradient with respect to `(α_front, α_back, η)`.
fn pass(
    obs: &Observations,
    g: BasicGlobals,
    loss: LossKind,
    scale: f64,
) -> Result<(Vec<TexelOut>, f64, [f64; 3]), FitError> {
    let model = BasicModel::new(
        Dual::<3>::var(g.roughness_front, 0),
        Dual::var(g.roughness_back, 1),
        Dual::var(g.ior, 2),
    )
    .map_err(|e| FitError::Invalid(e.to_string()))?;
    let model_f = model.val();
    let mut out = vec![TexelOut::default(); obs.len()];
    crate::par::for_each_indexed(&mut out, |k, o| {
        *o = texel_step(&model, &model_f, obs.of(k), loss, scale);
    });
    let (mut l, mut n, mut grad) = (0.0, 0.0, [0.0; 3]);
    for t in &out {
        l += t.loss;
        n += t.norm;
        for (a, b) in grad.iter_mut().zip(t.grad) {
            *a += b;
        }
    }
    let n = n.max(1e-300);
    Ok((out, l / n, grad.map(|x| x / n)))
}

/// Fit the basic model's textures (and globals) to the observations.
pub fn fit_basic(
    obs: &Observations,
    start: BasicGlobals,
    opts: &BasicFitOptions,
    monitor: &dyn Monitor,
) -> Result<BasicFit, FitError> {
    if obs.is_empty() {
        return Err(FitError::Invalid(
            "no texel is observed by any capture".into(),
        ));
    }
    let scale = median_radiance(obs.obs.iter().flat_map(|o| o.radiance));
    // Parameters θ = (ln α_f, ln α_b, ln(η − 1)).
    let mut theta = vec![
        start.roughness_front.max(ROUGHNESS_RANGE.0).ln(),
        start.roughness_back.max(ROUGHNESS_RANGE.0).ln(),
        (start.ior.max(IOR_RANGE.0) - 1.0).ln(),
    ];
    let globals_of = |t: &[f64]| BasicGlobals {
        roughness_front: t[0].exp().clamp(ROUGHNESS_RANGE.0, ROUGHNESS_RANGE.1),
        roughness_back: t[1].exp().clamp(ROUGHNESS_RANGE.0, ROUGHNESS_RANGE.1),
        ior: (1.0 + t[2].exp()).clamp(IOR_RANGE.0, IOR_RANGE.1),
    };
    let mut adam = Adam::new(3, opts.learning_rate);
    let mut losses = Vec::new();
    let steps = if opts.fit_globals { opts.iterations } else { 0 };
    for it in 0..steps {
        check_cancel(monitor)?;
        let g = globals_of(&theta);
        let (_, l, grad) = pass(obs, g, opts.loss, scale)?;
        losses.push(l);
        monitor.progress("basic", it as u64, steps as u64, Some(l));
        // Chain rule into θ: dα/dθ = α, dη/dθ = η − 1.
        let gt = [
            grad[0] * g.roughness_front,
            grad[1] * g.roughness_back,
            grad[2] * (g.ior - 1.0),
        ];
        adam.step(&mut theta, &gt);
        // Keep θ inside the bounds so Adam's momentum does not run away past a clamp.
        theta[0] = theta[0].clamp(ROUGHNESS_RANGE.0.ln(), ROUGHNESS_RANGE.1.ln());
        theta[1] = theta[1].clamp(ROUGHNESS_RANGE.0.ln(), ROUGHNESS_RANGE.1.ln());
        theta[2] = theta[2].clamp((IOR_RANGE.0 - 1.0).ln(), (IOR_RANGE.1 - 1.0).ln());
    }
    let globals = globals_of(&theta);
    let (out, l, _) = pass(obs, globals, opts.loss, scale)?;
    losses.push(l);
    monitor.progress("basic", steps as u64, steps as u64, Some(l));
    Ok(BasicFit {
        globals,
        albedos: out.iter().map(|t| t.albedos).collect(),
        observed: out.iter().map(|t| t.seen).collect(),
        losses,
    })
}

/// The relative loss `Σ w r² / Σ w obs²` and its gradient with respect to the globals, at
/// the textures eliminated in closed form (for tests and sensitivity).
pub fn profile_loss(
    obs: &Observations,
    g: BasicGlobals,
    loss: LossKind,
) -> Result<(f64, [f64; 3]), FitError> {
    let scale = median_radiance(obs.obs.iter().flat_map(|o| o.radiance));
    let (_, l, grad) = pass(obs, g, loss, scale)?;
    Ok((l, grad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{testkit, Silent};
    use crate::material::ModelKind;

    fn truth_globals(p: &testkit::Problem) -> BasicGlobals {
        BasicGlobals {
            roughness_front: p.truth.globals["roughness_front"],
            roughness_back: p.truth.globals["roughness_back"],
            ior: p.truth.globals["ior"],
        }
    }

    #[test]
    fn globals_gradient_matches_finite_differences() {
        let p = testkit::problem(ModelKind::Basic, 16, 1);
        let o = p.observations();
        let g = BasicGlobals {
            roughness_front: 0.3,
            roughness_back: 0.35,
            ior: 1.6,
        };
        let scale = median_radiance(o.obs.iter().flat_map(|x| x.radiance));
        // The envelope theorem holds for the loss with the weights held fixed, which is
        // what the optimiser uses: compare with differences of that loss, textures and
        // weights frozen at g.
        let (out, _, grad) = pass(&o, g, LossKind::L2, scale).unwrap();
        let frozen = |g2: BasicGlobals| {
            let m = BasicModel::new(g2.roughness_front, g2.roughness_back, g2.ior).unwrap();
            let (mut l, mut n) = (0.0, 0.0);
            for (k, t) in out.iter().enumerate() {
                for ob in o.of(k) {
                    let (b, a) = coefficients(&m, ob);
                    for c in 0..3 {
                        let r = b[c] + a[c] * t.albedos[lobe_of(ob)][c] - f64::from(ob.radiance[c]);
                        l += r * r;
                        n += f64::from(ob.radiance[c]).powi(2);
                    }
                }
            }
            l / n
        };
        let h = 1e-5;
        let fd = [
            (frozen(BasicGlobals {
                roughness_front: g.roughness_front + h,
                ..g
            }) - frozen(BasicGlobals {
                roughness_front: g.roughness_front - h,
                ..g
            })) / (2.0 * h),
            (frozen(BasicGlobals {
                roughness_back: g.roughness_back + h,
                ..g
            }) - frozen(BasicGlobals {
                roughness_back: g.roughness_back - h,
                ..g
            })) / (2.0 * h),
            (frozen(BasicGlobals {
                ior: g.ior + h,
                ..g
            }) - frozen(BasicGlobals {
                ior: g.ior - h,
                ..g
            })) / (2.0 * h),
        ];
        for k in 0..3 {
            let tol = 1e-3 * fd[k].abs().max(grad[k].abs()) + 1e-9;
            assert!(
                (fd[k] - grad[k]).abs() < tol,
                "global {k}: analytic {} vs fd {}",
                grad[k],
                fd[k]
            );
        }
    }

    #[test]
    fn fit_recovers_the_albedos_and_globals_of_a_basic_leaf() {
        let p = testkit::problem(ModelKind::Basic, 20, 1);
        let o = p.observations();
        let fit = fit_basic(
            &o,
            BasicGlobals::default(),
            &BasicFitOptions::default(),
            &Silent,
        )
        .unwrap();
        let t = truth_globals(&p);
        let g = fit.globals;
        assert!(
            (g.roughness_front - t.roughness_front).abs() < 0.05,
            "{g:?} vs {t:?}"
        );
        assert!(
            (g.roughness_back - t.roughness_back).abs() < 0.1,
            "{g:?} vs {t:?}"
        );
        assert!((g.ior - t.ior).abs() < 0.15, "{g:?} vs {t:?}");
        // Albedos: relative RMS error over observed texels.
        let names = ["diffuse_front", "diffuse_back", "transmission"];
        for (l, name) in names.iter().enumerate() {
            let (mut num, mut den) = (0.0, 0.0);
            for (k, &tex) in o.texels.iter().enumerate() {
                if !fit.observed[k][l] {
                    continue;
                }
                let (i, j) = (tex as usize % o.width, tex as usize / o.width);
                let truth = p.truth.textures[*name].get(i, j);
                for (a, t) in fit.albedos[k][l].iter().zip(truth) {
                    num += (a - f64::from(t)).powi(2);
                    den += f64::from(t).powi(2);
                }
            }
            let rel = (num / den).sqrt();
            assert!(rel < 0.08, "{name}: relative RMSE {rel}");
        }
        assert!(fit.losses.last().unwrap() < &fit.losses[0]);
    }
}
