//! The layered phase's start, chosen among albedo mappings (paper Sec. 5.5) of basic fits
//! at a few candidate globals.
//!
//! **Why.** Both balanced losses of the layered phase weight an observation by its own
//! *prediction* — the variance-weighted ℓ2 by `1/Var p̂`, the tone-mapped by
//! `s²/((p+s)³(y+s))` (`loss`). A start that predicts sharp spikes where the photos have none
//! (a far too small roughness: a near-specular lobe, high in value and variance) gives
//! those observations almost no weight, so the fit does not see its worst mistakes and
//! can sharpen the lobe further. This happens when the basic model's globals are poor on
//! the fitted shape: on `example:leaf`'s layered photos with 18 % noise the basic phase
//! gives `roughness_back` 0.076 (truth 0.45), the layered phase then ends at 0.063 with
//! held-out errors of 100–490 %, while from the geometry phase's coarse globals (0.36)
//! the same phase converges to 0.49 (`BENCHMARKS.md`, "Why the layered phase keeps the
//! bad α_back"). (That was measured before the variance-weighted loss took the variance
//! at the photo's level, `loss::LossKind::weight_at_photo`, which no longer lets a spike
//! discount itself; the tone-mapped loss still does, its weight being its own gradient's
//! and falling as `1/p³` — the tone-mapped values saturate — and a start of spikes is
//! still a worse start.)
//!
//! **The rule.** For each candidate globals (the basic fit's own first), the basic
//! albedos are re-solved in closed form at those globals (the model is linear in them),
//! mapped to a layered start, and scored by the *plain* relative ℓ2 of its layered
//! predictions, `√(Σ (p − y)² / Σ y²)` over a fixed spread subset of the observations —
//! a measure in which a spike counts in full. The lowest score wins; ties keep the
//! earlier candidate. The loss of the layered phase itself is unchanged.

use super::albedo_init::{albedo_mapping, InitOptions, LayeredStart};
use super::basic::{fit_basic, BasicFit, BasicFitOptions, BasicGlobals};
use super::layered::{layered_params, predict_obs};
use super::obs::Observations;
use super::{check_cancel, FitError, Monitor};
use crate::layered::{Estimator, WalkConfig};

/// Settings of [`choose_start`].
#[derive(Clone, Debug)]
pub struct StartOptions {
    /// Albedo mapping's settings.
    pub init: InitOptions,
    /// About this many observations enter each score (every `n/subset`-th).
    pub subset: usize,
    /// Paths per observation and quarter of the scores' predictions.
    pub samples: u64,
    pub max_bounces: u32,
    pub seed: u64,
}

impl Default for StartOptions {
    fn default() -> Self {
        Self {
            init: InitOptions::default(),
            subset: 20_000,
            samples: 8,
            max_bounces: 32,
            seed: 11,
        }
    }
}

/// One candidate start and its score.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StartCandidate {
    /// The basic globals it was mapped from.
    pub globals: BasicGlobals,
    /// Plain relative ℓ2 of its layered predictions on the scoring subset.
    pub relative_error: f64,
}

/// The chosen start, the index of its candidate and every candidate's score.
#[derive(Clone, Debug)]
pub struct ChosenStart {
    pub start: LayeredStart,
    pub chosen: usize,
    pub candidates: Vec<StartCandidate>,
}

/// Plain relative ℓ2 `√(Σ (p − y)² / Σ y²)` of a layered start's predictions over every
/// `stride`-th observation (the same paths for every start: common random numbers).
pub fn plain_relative_error(
    start: &LayeredStart,
    obs: &Observations,
    opts: &StartOptions,
    monitor: &dyn Monitor,
) -> Result<f64, FitError> {
    let sums = plain_error_sums(start, obs, opts, monitor)?;
    sums.relative_error().ok_or_else(|| {
        FitError::Invalid(
            "layered start: no observation with a positive radiance to score it".into(),
        )
    })
}

/// A start's score as sums: `Σ (p − y)²` and `Σ y²` over the scored observations, each
/// multiplied by the stride (estimates of the sums over all observations), so that the
/// sums of the tiles of a split fit ([`super::layered::tiles`]) add up to a score of the
/// whole.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorSums {
    pub residual: f64,
    pub photo: f64,
}

impl ErrorSums {
    /// `√(residual / photo)`; none without a positive photo sum or with a non-finite
    /// residual.
    pub fn relative_error(&self) -> Option<f64> {
        (self.photo > 0.0 && self.residual.is_finite()).then(|| (self.residual / self.photo).sqrt())
    }
}

impl std::ops::Add for ErrorSums {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            residual: self.residual + o.residual,
            photo: self.photo + o.photo,
        }
    }
}

/// [`plain_relative_error`]'s sums (every `stride`-th observation, `stride` from
/// `opts.subset`).
pub fn plain_error_sums(
    start: &LayeredStart,
    obs: &Observations,
    opts: &StartOptions,
    monitor: &dyn Monitor,
) -> Result<ErrorSums, FitError> {
    if start.texels.len() != obs.len() {
        return Err(FitError::Invalid(
            "layered start: texel count differs from the observations'".into(),
        ));
    }
    let stride = (obs.obs.len() / opts.subset.max(1)).max(1);
    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces: opts.max_bounces,
    };
    // Per texel: (Σ r², Σ y²) of its observations in the subset.
    let mut sums = vec![(0.0f64, 0.0f64); obs.len()];
    crate::par::for_each_indexed(&mut sums, |k, out| {
        if monitor.cancelled() {
            return;
        }
        let p = layered_params(&start.texels[k], &start.globals);
        let first = obs.offsets[k] as usize;
        for (m, o) in obs.of(k).iter().enumerate() {
            let n = first + m;
            if !n.is_multiple_of(stride) {
                continue;
            }
            let pred = predict_obs(&p, o, cfg, opts.samples, opts.seed, n as u64);
            for (c, &pc) in pred.iter().enumerate() {
                let y = f64::from(o.radiance[c]);
                out.0 += (pc - y) * (pc - y);
                out.1 += y * y;
            }
        }
    });
    check_cancel(monitor)?;
    let (num, den) = sums
        .iter()
        .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x, b + y));
    Ok(ErrorSums {
        residual: num * stride as f64,
        photo: den * stride as f64,
    })
}

/// The basic fits whose albedo mappings are the candidate starts: `basic` itself, then
/// the basic model re-solved in closed form at each of `alternatives` that differs from
/// its globals (`basic_opts.loss` is the loss it is re-solved under).
pub fn candidate_fits(
    obs: &Observations,
    basic: &BasicFit,
    alternatives: &[BasicGlobals],
    basic_opts: &BasicFitOptions,
    monitor: &dyn Monitor,
) -> Result<Vec<BasicFit>, FitError> {
    let resolve = BasicFitOptions {
        iterations: 0,
        fit_globals: false,
        ..*basic_opts
    };
    let mut fits = vec![basic.clone()];
    for g in alternatives.iter().filter(|g| **g != basic.globals) {
        if obs.is_empty() {
            // Nothing to re-solve (a tile of a split fit may observe nothing): the
            // candidate is its globals alone.
            fits.push(BasicFit {
                globals: *g,
                albedos: Vec::new(),
                observed: Vec::new(),
                losses: Vec::new(),
            });
        } else {
            fits.push(fit_basic(obs, *g, &resolve, monitor)?);
        }
    }
    Ok(fits)
}

/// The layered start (module doc): albedo mapping of `basic`, and of the basic model
/// re-solved at each of `alternatives`, scored and the best kept. `basic_opts.loss` is
/// the loss the albedos are re-solved under (the basic phase's).
pub fn choose_start(
    obs: &Observations,
    basic: &BasicFit,
    alternatives: &[BasicGlobals],
    basic_opts: &BasicFitOptions,
    opts: &StartOptions,
    monitor: &dyn Monitor,
) -> Result<ChosenStart, FitError> {
    let (mut starts, mut candidates) = (Vec::new(), Vec::new());
    for bf in candidate_fits(obs, basic, alternatives, basic_opts, monitor)? {
        let start = albedo_mapping(&bf, &opts.init, monitor)?;
        candidates.push(StartCandidate {
            globals: bf.globals,
            relative_error: plain_relative_error(&start, obs, opts, monitor)?,
        });
        starts.push(start);
    }
    let scores: Vec<Option<f64>> = candidates.iter().map(|c| Some(c.relative_error)).collect();
    let chosen = lowest(&scores).ok_or_else(|| FitError::Invalid("no layered start".into()))?;
    Ok(ChosenStart {
        start: starts.swap_remove(chosen),
        chosen,
        candidates,
    })
}

/// The index of the lowest score (the earlier on ties), none if no candidate has a finite
/// one: the rule `choose_start` applies, and the page to its tiles' summed scores.
pub fn lowest(scores: &[Option<f64>]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, e) in scores.iter().enumerate() {
        if let Some(e) = e.filter(|e| e.is_finite()) {
            if best.is_none_or(|(_, b)| e < b) {
                best = Some((i, e));
            }
        }
    }
    best.map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::super::testkit::problem;
    use super::super::Silent;
    use super::*;
    use crate::material::ModelKind;

    fn quick() -> StartOptions {
        StartOptions {
            init: InitOptions {
                thickness_nodes: (0..7).map(|k| 0.25 * 2f64.powi(k)).collect(),
                albedo_nodes: 12,
                samples: 1500,
                max_bounces: 32,
                seed: 3,
            },
            subset: 3000,
            samples: 8,
            max_bounces: 32,
            seed: 11,
        }
    }

    #[test]
    fn a_tile_that_observes_nothing_offers_every_candidate_and_scores_zero() {
        // A band of a split fit may hold no observed texel: its candidates are the
        // globals alone (nothing to re-solve), and its sums add nothing to the whole's.
        let empty = Observations {
            width: 8,
            height: 8,
            texels: vec![],
            offsets: vec![0],
            obs: vec![],
        };
        let own = BasicFit {
            globals: BasicGlobals::default(),
            albedos: vec![],
            observed: vec![],
            losses: vec![],
        };
        let alt = BasicGlobals {
            roughness_back: 0.31,
            ..BasicGlobals::default()
        };
        let fits =
            candidate_fits(&empty, &own, &[alt], &BasicFitOptions::default(), &Silent).unwrap();
        assert_eq!(fits.len(), 2);
        assert_eq!(fits[1].globals, alt);
        let start = albedo_mapping(&fits[1], &quick().init, &Silent).unwrap();
        assert!(start.texels.is_empty());
        let sums = plain_error_sums(&start, &empty, &quick(), &Silent).unwrap();
        assert_eq!(sums, ErrorSums::default());
        assert_eq!(sums.relative_error(), None);
    }

    #[test]
    fn a_start_of_spikes_scores_worse_than_the_basic_fits_own_and_is_not_chosen() {
        // Photos of the layered leaf (truth roughness 0.2 / 0.45); the basic model fitted
        // to them, and a candidate with a far too sharp back interface (0.06). Its layered
        // start predicts spikes in transmission and back reflection, so its plain
        // relative error is well above the basic fit's start (measured 3.2 against 1.8:
        // that start is not good either — g = 0 and the basic model's own mismatch — but
        // the layered phase mends it, Fig. 13). The two differ by far more than the
        // scores' Monte Carlo noise (3000 observations, common random numbers).
        let p = problem(ModelKind::Layered, 16, 16);
        let obs = p.observations();
        let bopts = BasicFitOptions::default();
        let basic = fit_basic(&obs, BasicGlobals::default(), &bopts, &Silent).unwrap();
        let sharp = BasicGlobals {
            roughness_back: 0.06,
            ..basic.globals
        };
        let c = choose_start(&obs, &basic, &[sharp], &bopts, &quick(), &Silent).unwrap();
        assert_eq!(c.candidates.len(), 2);
        assert_eq!(c.candidates[0].globals, basic.globals);
        assert_eq!(c.candidates[1].globals, sharp);
        let (good, bad) = (
            c.candidates[0].relative_error,
            c.candidates[1].relative_error,
        );
        assert!(
            bad > 1.3 * good,
            "scores {good} / {bad}, basic globals {:?}",
            basic.globals
        );
        assert_eq!(c.chosen, 0);
        assert_eq!(c.start.globals.roughness_back, basic.globals.roughness_back);
        // And the other way round: offered the sharp fit as the basic one, the rule
        // switches to the basic fit's globals.
        let sharp_fit = fit_basic(
            &obs,
            sharp,
            &BasicFitOptions {
                iterations: 0,
                fit_globals: false,
                ..bopts
            },
            &Silent,
        )
        .unwrap();
        let c2 = choose_start(
            &obs,
            &sharp_fit,
            &[basic.globals],
            &bopts,
            &quick(),
            &Silent,
        )
        .unwrap();
        assert_eq!(c2.chosen, 1);
        assert_eq!(
            c2.start.globals.roughness_back,
            basic.globals.roughness_back
        );
        // The same paths score the same start alike (common random numbers; the albedos
        // re-solved at the same globals).
        let again = c2.candidates[1].relative_error;
        assert!((again - good).abs() <= 1e-6 * good, "{again} vs {good}");
    }
}
