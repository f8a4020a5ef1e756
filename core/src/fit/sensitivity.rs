//! Sensitivity analysis of a fitted solution to the noise in each capture (paper Sec. 6.2,
//! Fig. 8): which loss balances the influence of the captures.
//!
//! ## Definition
//! A weighted ℓ2 fit `θ* = argmin Σ_i w_i (f_i(θ) − y_i)²` moves with the data: at the
//! solution the gradient vanishes, and by the implicit function theorem (weights held
//! fixed, Gauss–Newton Hessian `H = Jᵀ W J`)
//!
//! `∂θ*/∂y_i = H⁻¹ J_iᵀ w_i`.
//!
//! The sensitivity of parameter `p` to capture `k` is the spread of `θ*_p` caused by
//! independent *relative* noise of unit size in each of that capture's pixel values
//! (`σ_i = y_i`: HDR pixel noise grows with the signal, and a scale-free measure compares
//! dark and bright captures fairly):
//!
//! `s_{k,p} = √( Σ_{i ∈ k} (∂θ*_p/∂y_i · y_i)² )`,
//!
//! reported per parameter *group* (a texture's RGB, or a global) as the root sum of
//! squares over the group's parameters. As in the paper's synthetic study, every texture
//! is treated as one constant over the texels (its per-texel values move together), so
//! `θ` is small: the three textures and three globals of the basic model, or the four
//! textures and five globals of the layered model. A loss whose sensitivities are similar
//! across captures lets no capture's noise dominate the fit ([`Sensitivity::imbalance`]).
//!
//! For the layered model `J` is estimated by Monte Carlo (forward-mode derivatives with
//! `samples` paths per observation and channel) on up to `max_texels` texels, and the
//! variance-weighted loss's weights are the measured variances of the rendered value with
//! `weight_samples` paths per observation, as in the fit.

use super::albedo_init::TexelParams;
use super::basic::{coefficients, lobe_of, BasicFit};
use super::layered::{layered_params, LayeredFit};
use super::loss::{median_radiance, LossKind};
use super::obs::{Observations, FRAMES, FRAME_WEIGHT};
use super::FitError;
use crate::bsdf::basic::BasicModel;
use crate::layered::slab::Slab;
use crate::layered::walk::{self, Estimator, Query, WalkConfig};
use crate::math::{Dual, Real, Sampler};
use serde::{Deserialize, Serialize};

/// Sensitivities of one loss: `values[capture][group]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sensitivity {
    pub loss: LossKind,
    pub groups: Vec<String>,
    /// Capture indices (into the bundle's captures) with at least one observation.
    pub captures: Vec<u32>,
    pub values: Vec<Vec<f64>>,
}

impl Sensitivity {
    /// Per group, the largest sensitivity over the captures divided by the mean: 1 when
    /// perfectly balanced.
    pub fn imbalance(&self) -> Vec<f64> {
        (0..self.groups.len())
            .map(|g| {
                let v: Vec<f64> = self.values.iter().map(|r| r[g]).collect();
                let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
                let max = v.iter().fold(0.0f64, |m, x| m.max(*x));
                if mean > 0.0 {
                    max / mean
                } else {
                    0.0
                }
            })
            .collect()
    }
}

/// Mixed into the seed of the variance-weighted weights' paths ([`sensitivity_layered`]).
const WEIGHT_STREAM: u64 = 0x7765_6967_6874;

/// Settings of [`sensitivity_layered`].
#[derive(Clone, Copy, Debug)]
pub struct SensitivityOptions {
    pub samples: u32,
    pub weight_samples: u32,
    pub max_texels: usize,
    pub max_bounces: u32,
    pub seed: u64,
}

impl Default for SensitivityOptions {
    fn default() -> Self {
        Self {
            samples: 32,
            weight_samples: 8,
            max_texels: 400,
            max_bounces: 32,
            seed: 5,
        }
    }
}

/// One residual: its capture, weight, observed value and Jacobian row.
struct Row {
    capture: u32,
    w: f64,
    y: f64,
    j: Vec<f64>,
}

/// Solve `H x = b` for a symmetric positive semi-definite `H` (Cholesky with a tiny
/// relative ridge for parameters the data do not constrain).
#[allow(clippy::needless_range_loop)] // dense linear algebra reads best indexed
fn cholesky(h: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, FitError> {
    let n = h.len();
    let trace = (0..n).map(|i| h[i][i]).sum::<f64>().max(1e-300);
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = h[i][j];
            if i == j {
                s += 1e-10 * trace / n as f64;
            }
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if s <= 0.0 {
                    return Err(FitError::Solve(format!(
                        "sensitivity: Gauss–Newton Hessian is not positive definite (pivot {i})"
                    )));
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    Ok(l)
}

#[allow(clippy::needless_range_loop)] // dense linear algebra reads best indexed
fn solve(l: &[Vec<f64>], b: &[f64]) -> Vec<f64> {
    let n = l.len();
    let mut y = b.to_vec();
    for i in 0..n {
        for k in 0..i {
            y[i] -= l[i][k] * y[k];
        }
        y[i] /= l[i][i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= l[k][i] * y[k];
        }
        y[i] /= l[i][i];
    }
    y
}

/// The sensitivities from residual rows, `group_of[p]` the group of parameter `p`.
#[allow(clippy::needless_range_loop)] // dense linear algebra reads best indexed
fn from_rows(
    rows: &[Row],
    groups: &[&str],
    group_of: &[usize],
    loss: LossKind,
) -> Result<Sensitivity, FitError> {
    let n = group_of.len();
    let mut h = vec![vec![0.0; n]; n];
    for r in rows {
        for a in 0..n {
            if r.j[a] == 0.0 {
                continue;
            }
            for b in 0..=a {
                h[a][b] += r.w * r.j[a] * r.j[b];
            }
        }
    }
    for a in 0..n {
        for b in 0..a {
            h[b][a] = h[a][b];
        }
    }
    let l = cholesky(&h)?;
    let mut captures: Vec<u32> = rows.iter().map(|r| r.capture).collect();
    captures.sort_unstable();
    captures.dedup();
    let mut sq = vec![vec![0.0; n]; captures.len()];
    for r in rows {
        let k = captures.partition_point(|&c| c < r.capture);
        let x = solve(&l, &r.j);
        for (p, xp) in x.iter().enumerate() {
            sq[k][p] += (xp * r.w * r.y).powi(2);
        }
    }
    let values = sq
        .iter()
        .map(|s| {
            let mut g = vec![0.0; groups.len()];
            for (p, v) in s.iter().enumerate() {
                g[group_of[p]] += v;
            }
            g.into_iter().map(f64::sqrt).collect()
        })
        .collect();
    Ok(Sensitivity {
        loss,
        groups: groups.iter().map(|s| (*s).to_string()).collect(),
        captures,
        values,
    })
}

/// Sensitivities of a basic-model solution (exact model, no Monte Carlo).
pub fn sensitivity_basic(
    obs: &Observations,
    fit: &BasicFit,
    loss: LossKind,
) -> Result<Sensitivity, FitError> {
    let g = fit.globals;
    let model = BasicModel::new(
        Dual::<3>::var(g.roughness_front, 0),
        Dual::var(g.roughness_back, 1),
        Dual::var(g.ior, 2),
    )
    .map_err(|e| FitError::Invalid(e.to_string()))?;
    let scale = median_radiance(obs.obs.iter().flat_map(|o| o.radiance));
    // Parameters: diffuse_front RGB, diffuse_back RGB, transmission RGB, α_f, α_b, η.
    let mut rows = Vec::new();
    for k in 0..obs.len() {
        let x = fit.albedos[k];
        for o in obs.of(k) {
            let l = lobe_of(o);
            let (b, a) = coefficients(&model, o);
            for c in 0..3 {
                let f = b[c] + a[c] * x[l][c];
                let mut j = vec![0.0; 12];
                j[3 * l + c] = a[c].v;
                j[9..12].copy_from_slice(&f.d);
                rows.push(Row {
                    capture: o.capture,
                    w: loss.weight(f.v, scale),
                    y: f64::from(o.radiance[c]),
                    j,
                });
            }
        }
    }
    from_rows(
        &rows,
        &[
            "diffuse_front",
            "diffuse_back",
            "transmission",
            "roughness_front",
            "roughness_back",
            "ior",
        ],
        &[0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 4, 5],
        loss,
    )
}

/// Sensitivities of a layered-model solution (Monte Carlo Jacobian).
pub fn sensitivity_layered(
    obs: &Observations,
    fit: &LayeredFit,
    loss: LossKind,
    opts: &SensitivityOptions,
) -> Result<Sensitivity, FitError> {
    if fit.texels.len() != obs.len() {
        return Err(FitError::Invalid(format!(
            "layered fit has {} texels, the observations {}",
            fit.texels.len(),
            obs.len()
        )));
    }
    if opts.samples == 0 || opts.weight_samples < 2 {
        return Err(FitError::Invalid(
            "sensitivity: samples must be ≥ 1 and weight_samples ≥ 2".into(),
        ));
    }
    let scale = median_radiance(obs.obs.iter().flat_map(|o| o.radiance));
    // The weights' overall scale cancels in H⁻¹ Jᵀ W; the fit's samples per observation
    // only set where the loss's floors start to matter.
    let fit_samples = f64::from(super::layered::LayeredFitOptions::default().samples);
    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces: opts.max_bounces,
    };
    // An even subset of the texels.
    let stride = obs.len().div_ceil(opts.max_texels.max(1)).max(1);
    let picked: Vec<usize> = (0..obs.len()).step_by(stride).collect();
    let mut per: Vec<Vec<Row>> = (0..picked.len()).map(|_| Vec::new()).collect();
    crate::par::for_each_indexed(&mut per, |n, out| {
        let k = picked[n];
        let t: &TexelParams = &fit.texels[k];
        let p = layered_params(t, &fit.globals);
        let mut rng = Sampler::new(opts.seed, k as u64);
        // The weights' paths draw from a stream of their own, so that `weight_samples`
        // changes the weights alone and not which paths the Jacobian gets.
        let mut weight_rng = Sampler::new(opts.seed ^ WEIGHT_STREAM, k as u64);
        // Each quarter of the texel (`obs`) gets an equal share of the paths; the
        // prediction is the mean over quarters of `F · E`.
        let per_quarter = opts.samples.div_ceil(FRAMES as u32);
        // Only the variance-weighted loss's weights need the variance; the other losses'
        // come from the prediction, so their runs draw no weight paths (a stream of its
        // own: the Jacobian's paths are the same either way).
        let weight_per_quarter = match loss {
            LossKind::VarianceWeighted => opts.weight_samples.div_ceil(FRAMES as u32).max(1),
            LossKind::L2 | LossKind::ToneMapped => 0,
        };
        for o in obs.of(k) {
            for c in 0..3 {
                let ch = p.channel(c);
                let (slab, slab0) = (Slab::new(&ch.seeded()), Slab::new(&ch));
                let mut f = Dual::<9>::cst(0.0);
                // The per-path variance of `F · E_q` over quarters and paths, from
                // separate paths (the fit's weight table estimates the same).
                let (mut s1, mut s2) = (0.0, 0.0);
                for fr in &o.frames {
                    let (wi, wo, e) = (fr.wi(), fr.wo(), fr.e(c));
                    let mut acc = Dual::<9>::cst(0.0);
                    for _ in 0..per_quarter {
                        acc +=
                            walk::sample(&slab, &slab0, wi, Query::Point { wo }, cfg, &mut rng)[0];
                    }
                    f += acc * (e * FRAME_WEIGHT / f64::from(per_quarter));
                    for _ in 0..weight_per_quarter {
                        let v = walk::sample(
                            &slab0,
                            &slab0,
                            wi,
                            Query::Point { wo },
                            cfg,
                            &mut weight_rng,
                        )[0] * e;
                        s1 += v;
                        s2 += v * v;
                    }
                }
                let pred = f.v;
                // Parameters: 4 textures × RGB (index 3·texture + channel), then the
                // globals in LayeredGlobals order.
                let mut j = vec![0.0; 17];
                for q in 0..4 {
                    j[3 * q + c] = f.d[q];
                }
                for (gi, q) in [6, 7, 4, 5, 8].into_iter().enumerate() {
                    j[12 + gi] = f.d[q];
                }
                let y = f64::from(o.radiance[c]);
                // `H = Jᵀ W J` takes the Gauss–Newton weight at the solution
                // ([`LossKind::weight`]; the fit's `irls_weight` is that at `pred = y`),
                // the variance-weighted loss's at the photo's level as the fit takes it.
                let w = match loss {
                    LossKind::VarianceWeighted => {
                        let nf = f64::from(weight_per_quarter * FRAMES as u32);
                        let var1 = ((s2 - s1 * s1 / nf) / (nf - 1.0)).max(0.0);
                        loss.weight_at_photo(pred, var1 / fit_samples, y, scale)
                    }
                    LossKind::L2 | LossKind::ToneMapped => loss.weight(pred, scale),
                };
                out.push(Row {
                    capture: o.capture,
                    w,
                    y,
                    j,
                });
            }
        }
    });
    let rows: Vec<Row> = per.into_iter().flatten().collect();
    let mut group_of: Vec<usize> = (0..12).map(|p| p / 3).collect();
    group_of.extend(4..9);
    from_rows(
        &rows,
        &[
            "albedo_front",
            "albedo_back",
            "thickness_front",
            "thickness_back",
            "roughness_front",
            "roughness_back",
            "g_front",
            "g_back",
            "ior",
        ],
        &group_of,
        loss,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::basic::{fit_basic, BasicFitOptions, BasicGlobals};
    use crate::fit::obs::{gather, GatherOptions};
    use crate::fit::{testkit, Silent};
    use crate::material::ModelKind;

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn sensitivities_are_derivatives_of_the_weighted_least_squares_solution() {
        // A linear model y = A θ: the solution (Aᵀ W A)⁻¹ Aᵀ W y is differentiated
        // numerically in each capture's pixels and compared with `from_rows`.
        let (n, p) = (24, 3);
        let a: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                (0..p)
                    .map(|q| ((i * 7 + q * 3) % 5) as f64 + 0.3 * q as f64 + 0.1)
                    .collect()
            })
            .collect();
        let y: Vec<f64> = (0..n).map(|i| 1.0 + 0.2 * (i % 4) as f64).collect();
        let w: Vec<f64> = (0..n).map(|i| 1.0 / (1.0 + (i % 3) as f64)).collect();
        let capture = |i: usize| (i % 4) as u32;
        let solve_ls = |y: &[f64]| -> Vec<f64> {
            let mut h = vec![vec![0.0; p]; p];
            let mut b = vec![0.0; p];
            for i in 0..n {
                for r in 0..p {
                    b[r] += w[i] * a[i][r] * y[i];
                    for c in 0..p {
                        h[r][c] += w[i] * a[i][r] * a[i][c];
                    }
                }
            }
            solve(&cholesky(&h).unwrap(), &b)
        };
        let rows: Vec<Row> = (0..n)
            .map(|i| Row {
                capture: capture(i),
                w: w[i],
                y: y[i],
                j: a[i].clone(),
            })
            .collect();
        let s = from_rows(&rows, &["a", "b", "c"], &[0, 1, 2], LossKind::L2).unwrap();
        let base = solve_ls(&y);
        for k in 0..4u32 {
            for q in 0..p {
                let mut sq = 0.0;
                for i in (0..n).filter(|&i| capture(i) == k) {
                    let mut yp = y.clone();
                    let h = 1e-6;
                    yp[i] += h;
                    let d = (solve_ls(&yp)[q] - base[q]) / h;
                    sq += (d * y[i]).powi(2);
                }
                let want = sq.sqrt();
                let got = s.values[k as usize][q];
                assert!(
                    (got - want).abs() < 1e-4 * want,
                    "capture {k} parameter {q}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn basic_sensitivities_for_the_three_losses() {
        let pr = testkit::problem(ModelKind::Basic, 16, 1);
        let all: Vec<usize> = (0..pr.bundle.manifest.captures.len()).collect();
        let o = gather(
            &pr.bundle,
            &pr.truth.height_mm,
            &pr.truth.mask,
            &all,
            &GatherOptions::default(),
            &Silent,
        )
        .unwrap();
        for loss in LossKind::ALL {
            let fit = fit_basic(
                &o,
                BasicGlobals::default(),
                &BasicFitOptions {
                    loss,
                    iterations: 15,
                    ..Default::default()
                },
                &Silent,
            )
            .unwrap();
            let s = sensitivity_basic(&o, &fit, loss).unwrap();
            assert_eq!(s.values.len(), s.captures.len());
            assert!(s
                .values
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v >= 0.0));
            // Every capture informs something.
            assert!(s.values.iter().all(|r| r.iter().any(|v| *v > 0.0)));
            eprintln!("{}: imbalance per group {:?}", loss.name(), s.imbalance());
        }
    }

    #[test]
    fn layered_sensitivities_at_the_true_solution() {
        let (o, truth, globals) = crate::fit::layered::tests::synthetic(16, 64);
        let fit = LayeredFit {
            globals,
            texels: truth,
            losses: vec![],
        };
        let opts = SensitivityOptions {
            samples: 16,
            weight_samples: 8,
            max_texels: 30,
            ..Default::default()
        };
        for loss in LossKind::ALL {
            let s = sensitivity_layered(&o, &fit, loss, &opts).unwrap();
            assert_eq!(s.groups.len(), 9);
            assert!(s
                .values
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v >= 0.0));
            assert!(s.values.iter().all(|r| r.iter().any(|v| *v > 0.0)));
            eprintln!("{}: imbalance per group {:?}", loss.name(), s.imbalance());
        }
        let bad = LayeredFit {
            texels: vec![],
            ..fit
        };
        assert!(sensitivity_layered(&o, &bad, LossKind::L2, &opts).is_err());
    }

    #[test]
    fn the_weights_paths_do_not_move_the_other_losses() {
        // ℓ2 and the tone-mapped loss take their weights from the prediction alone, so the
        // paths that measure the variance-weighted loss's weights must not change theirs;
        // the variance-weighted loss's own figures do change.
        let (o, truth, globals) = crate::fit::layered::tests::synthetic(16, 32);
        let fit = LayeredFit {
            globals,
            texels: truth,
            losses: vec![],
        };
        let run = |loss, weight_samples| {
            let opts = SensitivityOptions {
                samples: 8,
                weight_samples,
                max_texels: 16,
                ..Default::default()
            };
            sensitivity_layered(&o, &fit, loss, &opts).unwrap().values
        };
        for loss in [LossKind::L2, LossKind::ToneMapped] {
            assert_eq!(run(loss, 4), run(loss, 16), "{}", loss.name());
        }
        let vw = LossKind::VarianceWeighted;
        assert_ne!(run(vw, 4), run(vw, 16));
    }
}
