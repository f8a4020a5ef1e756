//! Phase 3 (paper Sec. 6): the position-free layered model on a fixed shape, by Adam on
//! stochastic gradients of the pre-integrated estimator, from the albedo-mapping start
//! ([`super::albedo_init`]).
//!
//! ## Parameters
//! Per observed texel, 12 numbers: `albedo_front`, `albedo_back`, `thickness_front`,
//! `thickness_back` (RGB). Globals: `roughness_front`, `roughness_back`, `g_front`,
//! `g_back`, `ior`. Adam works in unconstrained coordinates that keep every value inside
//! `model.md`'s ranges (no range loss is needed): `c = 0.999 · σ(a)` (logistic),
//! `τ = exp(t)`, `α = exp(θ)`, `g = 0.95 · tanh(θ)`, `η = 1 + exp(θ)`, each coordinate
//! clamped to a box (`τ ∈ [0.01, 60]`, `α ∈ [0.02, 1.5]`, `η ∈ [1.05, 2.5]`) so Adam's
//! momentum cannot run away past a bound.
//!
//! ## Loss and its gradient
//! The data term is the relative weighted ℓ2 of [`super::loss`],
//! `L = Σ_o Σ_c w_oc (p_oc − y_oc)² / Σ_o Σ_c w_oc y_oc²`, over every observation `o` of
//! every texel, where `p_oc = ¼ Σ_q F_c(wi_q, wo_q) · E_qc` is the prediction, the mean
//! over the texel's four quarters (`obs`, "Four frames per texel"), and `F` the layered
//! BSDF (the expectation of the estimator at `max_bounces`). Each path is sampled in a
//! quarter drawn uniformly and weighted by its `E` (`pick_frame`), an unbiased estimate
//! of `p`. Each step estimates its gradient without bias: per observation and channel,
//! the `samples` paths are split into two independent halves `A` and `B`, each giving an
//! estimate `p̂` and its parameter derivatives `∂p̂` (forward mode along fixed paths,
//! `layered::walk`), and `∂[w r²] ≈ w (r_A ∂p̂_B + r_B ∂p̂_A)`, `r = p̂ − y`. Since `A`
//! and `B` are independent, its expectation is `2 w r ∂p` — the gradient of the loss *at
//! the expected prediction* (not of the expected loss of a noisy render, which would add
//! `w Var p̂` and pull the fit toward low-variance parameters). The reported loss is
//! likewise `w r_A r_B`, unbiased for `w r²`.
//!
//! The weights `w` are held constant in the gradient, computed from a per-observation
//! table of the estimator's mean and single-path variance, measured with
//! `variance_samples` paths at the phase's start and then refreshed as an exponential
//! moving average of the paths each step draws (iteratively reweighted least squares):
//! for [`LossKind::VarianceWeighted`] `w = 1/Var` with `Var = Var₁(p̂)/samples` the
//! Monte Carlo variance of the rendered value with this phase's samples per observation,
//! taken at the photo's level `y` (`Var · (y/p̂)²`, [`LossKind::weight_at_photo`]: a
//! mispredicted spike cannot weight itself away), plus its small relative and absolute
//! floors; the table's values, not this step's paths, set the
//! weight, so the weight is independent of the residual.
//! The table is not part of the checkpoint; a resumed run re-measures it.
//!
//! Speed: per texel and step only `obs_per_texel` of its observations are used (a
//! uniform random subset, the sum rescaled: still unbiased); the texture-only derivatives
//! use [`TexDual`] (the interfaces' ratios are then exact sampling weights and are not
//! re-evaluated); only a random fraction `globals_fraction` of the texels per step
//! carries the nine-parameter derivatives that the globals need (rescaled by its
//! inverse). Texels run in parallel (`crate::par`).
//!
//! Measured (test profile, this 2-core machine while shared, load ≈ 4): one path costs
//! ≈ 1.0 µs as `f64`, 1.65 µs with [`TexDual`], 4 µs with the nine-parameter dual; at
//! `example:leaf`'s 256² size (21 975 texels, 44 observations each, 0.97 M observations)
//! two paths per observation take 2.0 s per step and 26 s for the initial variance table
//! (`full_size_step_time`, an ignored test); unloaded, about half. The default is four.
//!
//! ## Paths per observation
//! The gradient's term of an observation is `w (r_A ∂p̂_B + r_B ∂p̂_A)`: a product of two
//! independent estimates, so the variance of its noise-times-noise part falls as the
//! square of the paths in each half, where more observations per step cut it only in
//! proportion. With one path per half the thicknesses and the back layer, which mainly
//! the transmission observations pin, drift under that noise, and the globals with them
//! (`BENCHMARKS.md`, "bound by its gradient's noise": on a sixteenth of the 256-spp
//! layered leaf's texels, 200 steps, the transmission captures' texture-space error
//! against the photos falls from 20.6 % at 2 paths × 8 observations to 14.8 % at 4 × 8
//! and 9.7 % at 8 × 8, the truth's own being 7.5 %; 4 × 4, at 2 × 8's cost, gives
//! 20.5 %, and 400 steps of 2 × 8, at 4 × 8's cost, 17.0 %). So `samples` defaults to
//! 4: on the whole leaf 1.7× the phase's time at 2.
//!
//! Total variation (isotropic, smoothed: [`super::loss::total_variation`]) on each texture channel —
//! the albedos and the *log* thicknesses (thickness varies over decades) — couples
//! neighbouring texels, with weight `tv_weight / texels` so that it does not grow with
//! the resolution (off by default).
//!
//! ## The layers' thickness ratio
//! The photos pin a texel's *total* optical depth far better than its division between
//! the two layers: front reflection, back reflection and transmission change little when
//! depth moves from one layer to the other with the front albedo following. Measured on
//! the 256-spp layered leaf with the true shape and globals (`BENCHMARKS.md`), the fitted
//! front and back thicknesses miss by 15 / 19 % with their errors anti-correlated (−0.75)
//! while their sum misses by 6.8 %, and Adam, given the same loss in coordinates along that
//! direction, only random-walks further along it. So the one direction gets a prior:
//! total variation of `ln(τ_f / τ_b)` per channel, weight `split_tv_weight / texels`
//! (default 0.01) — the layers of a leaf (palisade and spongy mesophyll) or a sheet thicken
//! and thin together (veins, the felt's local mass), so their ratio varies slowly across
//! the surface while the total does not need to. Its gradient moves `ln τ_f` and
//! `ln τ_b` by opposite amounts: it leaves their product alone, and so, where the layers
//! are alike, their total and everything else the photos pin to the data. On that bundle,
//! at 0.003, it brought the thicknesses to 9.4 / 11.3 % (true shape and globals) and
//! 14.7 / 14.9 % in the whole pipeline (18.0 / 18.2 % without), the loss unchanged. On
//! `example:paper`, whose photos are noisier, 0.003 left the ratio scattering by 0.45
//! (log) about the truth's; 0.01 nearly halves that and takes the paper's thicknesses from
//! 25 / 27 % to 20 / 21 % and the leaf's down by up to 2.5 points, the held-out
//! predictions of both closer to the truth's, the leaf's front albedo 0.45–0.9 point
//! further off (`BENCHMARKS.md`, "The split prior's weight"); a heavier 0.03 pulls the
//! fitted g's and the layers' sum down with the ratio.
//!
//! ## Smooth thicknesses (weight 0.3)
//! The transmission photos, which mainly pin the thicknesses, are the noisiest, and each
//! texel's thickness follows its own observations' noise: on `example:paper` (64 spp) the
//! fitted thicknesses' error has a texel-scale part (the error less its Gaussian blur of
//! 2 texels) of 12.7 %, where the truth varies by 2 % at that scale. The paper smooths its
//! maps by total variation (Sec. 6.2); `thickness_tv_weight` adds it on the log
//! thicknesses alone, with weight `thickness_tv_weight · L̄ / texels`, `L̄` the data loss's
//! recent level ([`loss_level`]). The data term is relative, divided by `Σ w y²`, which
//! grows with the photos' signal-to-noise ratio, so a fixed weight weighs most where the
//! photos are cleanest — the wrong way round for a prior: read as a negative log
//! posterior, a relative loss whose residuals sit at a noise level `s²` is the
//! likelihood's term scaled by `s²`, so a fixed prior enters it multiplied by `s²`, which
//! the data loss estimates. Measured (`BENCHMARKS.md`, "Smooth thicknesses"): a fixed
//! weight of 0.01 took the paper's held-out error against the truth from 14.78 to
//! 11.31 % and doubled the leaf's (6.40 → 13.33 %), whose veins are real texel-scale
//! structure and whose loss sits 11× lower; in units of the loss level, weight 1 took the
//! paper to 10.14 % and the leaf to 8.07 %; weight 0.3, the default, took the paper to
//! 12.90 % (thicknesses 19.95 / 20.9 → 13.85 / 17.04 %; its second seed 15.66 → 11.39 %,
//! 21.52 / 22.12 → 17.90 / 18.64 %) and the leaf's two seeds from 6.40 and 6.49 % to 6.34
//! and 6.32 %, the last with one step skipped as an outlier (below).
//!
//! ## Outlying steps
//! Each step's gradient comes from a few paths per observation, and its estimate is
//! heavy-tailed: once in a while a step's data loss comes out many times the level of the
//! steps before it, and its gradient with it. Adam's first moment carries such a
//! gradient into the next ten or so steps, and the pooled globals, whose rates are the
//! largest, go with it: on the leaf (seed 2, thickness TV 0.3) one step at 8.3× the level
//! raised the loss for ten steps and left the fit in another basin (α_back 0.39, g_back
//! 0.05 against 0.45, 0.2; held-out error against the truth 12.86 % against 6.49 %). So a
//! step whose loss exceeds `outlier_loss_ratio` (4) times [`loss_level`] is not applied:
//! the iteration (and with it the schedule) moves on, the parameters and Adam's moments do
//! not, and [`LayeredState::skipped`] records it. The same fit then skipped that step alone
//! and came out at 6.32 %; the other fits measured had none over 4× (their worst 1.2–3.0×
//! their level), so the rule leaves them as they were to the bit (`BENCHMARKS.md`,
//! "Smooth thicknesses").

//! ## A coarse level
//! Each texel's 12 coordinates see only its own observations (8 per step, a few paths
//! each), so its gradient is noisy, and Adam's normalised steps move every texel by about
//! its rate whether the gradient is signal or noise: a rate that lets the textures travel
//! from the start to the optimum within the steps also shakes them, and a smaller one
//! does not get them there. Meanwhile the globals follow textures that have not caught
//! up (`BENCHMARKS.md`, "the globals' valley"). Most of that travel is smooth — the
//! albedo mapping's start is off by a few tens of per cent over whole regions — so the
//! textures get a second, coarse level: per block of `coarse_block × coarse_block`
//! texels of the grid, 12 offsets, with their own Adam (`lr_coarse`) on the *sum* of the
//! block's texels' gradients, each step added to every texel of the block. The texture
//! is then `θ = θ_texel + θ_block` (a two-level parametrisation; its stationary points
//! are the per-texel fit's, since a block's gradient is the sum of its texels'), and the
//! block's gradient, summed over a few hundred texels' observations, carries the
//! common travel with far less noise than any texel's. On the 256-spp layered leaf
//! (`BENCHMARKS.md`, "A coarse level for the textures"), 16-texel blocks at rate 0.05
//! bring albedo_front from 13.6 to 7.8 % and the held-out error against the truth from
//! 8.5 to 6.7 %, with the globals nearer the truth; the level costs one pass over the texels per step,
//! nothing beside their paths. A block moves both layers' log thickness by one offset
//! per channel (its gradient the sum of the two layers'), unless `coarse_split`: the
//! photos hardly pin the layers' ratio (above), so a block's gradient along it is mostly
//! noise, which Adam's normalised steps turn into full-rate moves of the whole block. Free
//! to move it, the blocks left the 256-spp paper's ratio wrong block by block (the log
//! ratio's error 0.23 rms between 16-texel blocks against 0.11 within them); tied, 0.04
//! between and 0.09 within, and its thicknesses 17.0 / 16.0 → 11.9 / 14.5 %, at a
//! held-out error against the truth 0.34 point higher (the leaf: albedo_front 5.99 →
//! 5.18 %, thicknesses 0.3–0.9 point and held-out 0.13 point worse; `BENCHMARKS.md`,
//! "The coarse level's blocks and the layers' ratio"). A tiled fit
//! ([`tiles`]) sums the blocks' gradients over the tiles in the coordinator, which steps
//! the blocks, so it takes the whole fit's steps.
//!
//! ## Pooled rates
//! The learning rates decay geometrically so that Adam's normalised steps stop shaking
//! the per-texel textures, whose gradients are noisy, by the end. The coarse offsets and
//! the globals pool the gradients of hundreds to thousands of texels, so their signal
//! outlasts the per-texel noise; what limits them is travel, the globals sliding along
//! their valley (g_front up from the albedo mapping's isotropic start, the albedos
//! following) with the coarse level carrying the textures along. So their rates are held
//! at their starting values for the first `pooled_hold` of the iterations and only then
//! decay, to the same `lr_final` at the last step, the per-texel textures decaying from
//! the first step as before (`BENCHMARKS.md`, "Holding the pooled rates").
//!
//! ## Per-texel rates (0.005)
//! With the coarse level carrying the smooth travel and the globals pooled, what is left
//! to a texel's own coordinates is its departure from its block: veins, the felt's local
//! mass. Adam moves every texel by about its rate each step whatever the gradient's
//! noise, and that jitter is more than texture noise: the photos are fitted *through*
//! jittered textures, the model is not linear in them, and the globals and blocks settle
//! where they suit the jittered textures rather than the still ones (from the truth, the
//! 0.05 of the single-level fit shook the thicknesses by ~10 % and moved the globals
//! along their valley, where 0.01 did neither; `BENCHMARKS.md`, "the globals' valley").
//! So the per-texel rates start at 0.005, a tenth of the coarse level's (decaying from
//! the first step to `lr_final` of that): on the 256-spp layered leaf, against 0.05, the
//! held-out error against the truth falls from 6.47 / 6.45 % to 4.89 / 4.87 % (two
//! seeds; the photos' own floor 6.47 / 6.36 %), the back-reflection training residual
//! from 7.2–7.4 % to 3.4–4.4 % (the truth's 3.4–3.8 %) and every texture error with
//! them, seed 2's front albedo least (7.06 → 6.33 %: where g_front stops is not the rate's);
//! on the 64-spp paper, both seeds' thicknesses come inside 15 % (10.9 / 11.5 and 13.7 /
//! 14.3 %, from 12.2 / 15.0 and 15.0 / 18.2 %) and the held-out error against the truth
//! falls 13.84 → 10.09 and 11.57 → 10.68 %, at a lower ior (1.36–1.40 against the
//! truth's 1.5) and albedos 0.8–2.4 points further off, inside 5 % (`BENCHMARKS.md`,
//! "Per-texel rates").

use super::adam::{decay_factor, Adam};
use super::albedo_init::{LayeredGlobals, LayeredStart, TexelParams};
use super::loss::{median_radiance, total_variation_owned, LossKind};
use super::obs::{Frame, Obs, Observations, FRAMES, FRAME_WEIGHT};
use super::texdual::TexDual;
use super::{check_cancel, FitError, Monitor};
use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::layered::slab::{ChannelParams, Slab};
use crate::layered::walk::{self, Estimator, Query, WalkConfig};
use crate::layered::LayeredParams;
use crate::material::{Material, ModelKind};
use crate::math::{Dual, Real, Sampler};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub mod tiles;

/// Settings of the layered phase.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayeredFitOptions {
    /// Adam steps.
    pub iterations: usize,
    /// Paths per observation, channel and step (split into two independent halves; ≥ 2;
    /// module doc, "Paths per observation").
    pub samples: u32,
    /// Observations per texel and step, a random subset (0: all).
    pub obs_per_texel: usize,
    /// Adam learning rates of the unconstrained albedo, log-thickness and globals.
    pub lr_albedo: f64,
    pub lr_thickness: f64,
    pub lr_globals: f64,
    /// The learning rates decay geometrically to this fraction at the last iteration (the
    /// pooled ones after their hold, `pooled_hold`).
    pub lr_final: f64,
    pub loss: LossKind,
    /// Weight of the total variation of the textures (0: none).
    pub tv_weight: f64,
    /// Weight of a further total variation of the log thicknesses alone, in units of the
    /// data loss's recent level ([`loss_level`]), added to `tv_weight`'s on those six
    /// channels (0: none; module doc, "Smooth thicknesses"). Absent from older settings:
    /// the default.
    #[serde(default = "default_thickness_tv_weight")]
    pub thickness_tv_weight: f64,
    /// Weight of the total variation of the layers' thickness ratio `ln(τ_f / τ_b)` per
    /// channel (0: none): the direction the photos hardly pin (module doc).
    #[serde(default = "default_split_tv_weight")]
    pub split_tv_weight: f64,
    /// A step whose data loss exceeds this multiple of the loss's recent level
    /// ([`loss_level`]) is not applied: one heavy-tailed estimate would otherwise kick the
    /// globals out of their basin (module doc, "Outlying steps"). 0: every step is applied.
    /// Absent from older settings: the default.
    #[serde(default = "default_outlier_loss_ratio")]
    pub outlier_loss_ratio: f64,
    /// Whether the globals are fitted.
    pub fit_globals: bool,
    /// Fraction of texels per step whose paths carry the globals' derivatives.
    pub globals_fraction: f64,
    /// Paths per observation and channel for the initial mean/variance table (≥ 2).
    pub variance_samples: u32,
    /// Weight of a step's paths in the table's moving average.
    pub variance_ema: f64,
    /// The walk's path-length limit (the paper's 32).
    pub max_bounces: u32,
    pub seed: u64,
    /// Side, in texels, of the square blocks of the textures' coarse level (0: none;
    /// module doc, "A coarse level"). Absent from older settings: none.
    #[serde(default)]
    pub coarse_block: usize,
    /// Adam learning rate of the coarse level's offsets (unconstrained coordinates; 0:
    /// none), held and then decaying as the globals' does (`pooled_hold`).
    #[serde(default)]
    pub lr_coarse: f64,
    /// Fraction of the iterations for which the pooled coordinates' rates — the coarse
    /// level's and the globals' — stay at their starting values before decaying to
    /// `lr_final` over the rest (module doc, "Pooled rates"; 0: decay from the first step,
    /// as the per-texel textures' always do; at most 0.99 takes effect, so the decay
    /// always has a step). Absent from older settings: 0.
    #[serde(default)]
    pub pooled_hold: f64,
    /// Whether the coarse level's blocks may change the layers' thickness ratio. Off (the
    /// default), a block moves both layers' log thickness by one offset per channel, and
    /// the ratio is left to the texels and the split prior (module doc, "A coarse
    /// level"). Absent from older settings: the default.
    #[serde(default)]
    pub coarse_split: bool,
}

impl Default for LayeredFitOptions {
    fn default() -> Self {
        Self {
            iterations: 200,
            samples: 4,
            obs_per_texel: 8,
            lr_albedo: 0.005,
            lr_thickness: 0.005,
            lr_globals: 0.06,
            lr_final: 0.1,
            loss: LossKind::VarianceWeighted,
            tv_weight: 0.0,
            thickness_tv_weight: default_thickness_tv_weight(),
            split_tv_weight: default_split_tv_weight(),
            outlier_loss_ratio: default_outlier_loss_ratio(),
            fit_globals: true,
            globals_fraction: 0.1,
            variance_samples: 8,
            variance_ema: 0.2,
            max_bounces: 32,
            seed: 1,
            coarse_block: 16,
            lr_coarse: 0.05,
            pooled_hold: 0.7,
            coarse_split: false,
        }
    }
}

fn default_split_tv_weight() -> f64 {
    0.01
}

fn default_thickness_tv_weight() -> f64 {
    0.3
}

fn default_outlier_loss_ratio() -> f64 {
    4.0
}

/// Steps whose data loss [`loss_level`] takes the median of.
const LOSS_LEVEL_STEPS: usize = 10;

/// The data loss's recent level: the median of the last ten steps' losses
/// (each an unbiased estimate, which can come out negative: clamped at 0), 0 before the
/// first step. It scales `thickness_tv_weight` (module doc, "Smooth thicknesses").
pub fn loss_level(losses: &[f64]) -> f64 {
    let mut last: Vec<f64> = losses[losses.len().saturating_sub(LOSS_LEVEL_STEPS)..]
        .iter()
        .map(|l| l.max(0.0))
        .collect();
    if last.is_empty() {
        return 0.0;
    }
    last.sort_by(f64::total_cmp);
    let m = last.len() / 2;
    if last.len() % 2 == 1 {
        last[m]
    } else {
        0.5 * (last[m - 1] + last[m])
    }
}

/// Whether a step whose data loss is `loss`, after steps whose losses were `losses`, is an
/// outlier that is not applied: its loss exceeds `ratio` times their level
/// ([`loss_level`]; never before the first step, nor with `ratio` 0).
pub fn is_outlier_step(loss: f64, losses: &[f64], ratio: f64) -> bool {
    let level = loss_level(losses);
    ratio > 0.0 && level > 0.0 && loss > ratio * level
}

/// The total-variation terms' weights over the fit's observed texels
/// ([`LayeredFitOptions::tv_lambdas`]).
#[derive(Clone, Copy, Debug, PartialEq)]
struct TvLambdas {
    /// Each albedo channel's.
    albedo: f64,
    /// Each log-thickness channel's (`tv_weight`'s and `thickness_tv_weight`'s).
    thickness: f64,
    /// Each channel's log thickness ratio of the layers.
    split: f64,
}

impl LayeredFitOptions {
    /// The total-variation weights over the fit's `texels` observed texels (so the terms
    /// do not grow with the resolution), `loss_level` the data loss's ([`loss_level`]);
    /// none when all are off.
    fn tv_lambdas(&self, texels: usize, loss_level: f64) -> Option<TvLambdas> {
        let per_texel = 1.0 / texels.max(1) as f64;
        let thickness = self.tv_weight.max(0.0) + self.thickness_tv_weight.max(0.0) * loss_level;
        let l = TvLambdas {
            albedo: self.tv_weight.max(0.0) * per_texel,
            thickness: thickness * per_texel,
            split: self.split_tv_weight.max(0.0) * per_texel,
        };
        (l.albedo > 0.0 || l.thickness > 0.0 || l.split > 0.0).then_some(l)
    }
    /// Whether the textures' coarse level is on.
    fn coarse_on(&self) -> bool {
        self.coarse_block > 0 && self.lr_coarse > 0.0
    }
    fn walk(&self) -> WalkConfig {
        WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: self.max_bounces,
        }
    }
    fn check(&self) -> Result<(), FitError> {
        if self.samples < 2 {
            return Err(FitError::Invalid(format!(
                "layered fit: samples per observation must be at least 2 (two independent halves), got {}",
                self.samples
            )));
        }
        if self.variance_samples < 2 {
            return Err(FitError::Invalid(format!(
                "layered fit: variance_samples must be at least 2, got {}",
                self.variance_samples
            )));
        }
        if !(self.globals_fraction > 0.0 && self.globals_fraction <= 1.0) {
            return Err(FitError::Invalid(format!(
                "layered fit: globals_fraction must be in (0, 1], got {}",
                self.globals_fraction
            )));
        }
        if !(self.lr_coarse.is_finite() && self.lr_coarse >= 0.0) {
            return Err(FitError::Invalid(format!(
                "layered fit: lr_coarse must be a finite rate of at least 0, got {}",
                self.lr_coarse
            )));
        }
        if !(self.pooled_hold >= 0.0 && self.pooled_hold < 1.0) {
            return Err(FitError::Invalid(format!(
                "layered fit: pooled_hold must be a fraction of the iterations in [0, 1), got {}",
                self.pooled_hold
            )));
        }
        if !(self.variance_ema > 0.0 && self.variance_ema <= 1.0) {
            return Err(FitError::Invalid(format!(
                "layered fit: variance_ema must be in (0, 1], got {}",
                self.variance_ema
            )));
        }
        if !(self.outlier_loss_ratio == 0.0
            || (self.outlier_loss_ratio.is_finite() && self.outlier_loss_ratio > 1.0))
        {
            return Err(FitError::Invalid(format!(
                "layered fit: outlier_loss_ratio must be 0 (off) or a finite ratio above 1, got {}",
                self.outlier_loss_ratio
            )));
        }
        Ok(())
    }
}

/// The result of the layered phase: per observed texel (in `Observations::texels` order)
/// `[albedo_front, albedo_back, thickness_front, thickness_back]` RGB.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayeredFit {
    pub globals: LayeredGlobals,
    pub texels: Vec<TexelParams>,
    /// Relative data loss (estimated, before each step).
    pub losses: Vec<f64>,
}

const ALBEDO_MAX: f64 = 0.999;
const ALBEDO_THETA: (f64, f64) = (-9.0, 9.0);
const THICKNESS_RANGE: (f64, f64) = (0.01, 60.0);
const ROUGHNESS_RANGE: (f64, f64) = (0.02, 1.5);
const IOR_RANGE: (f64, f64) = (1.05, 2.5);
const G_MAX: f64 = 0.95;
const G_THETA: f64 = 2.5;

fn albedo_of(a: f64) -> f64 {
    ALBEDO_MAX / (1.0 + (-a).exp())
}
/// `dc/da` at albedo `c`.
fn albedo_slope(c: f64) -> f64 {
    c * (1.0 - c / ALBEDO_MAX)
}
fn theta_of_albedo(c: f64) -> f64 {
    let x = (c / ALBEDO_MAX).clamp(1e-4, 1.0 - 1e-4);
    (x / (1.0 - x)).ln().clamp(ALBEDO_THETA.0, ALBEDO_THETA.1)
}

fn globals_of(t: &[f64]) -> LayeredGlobals {
    LayeredGlobals {
        roughness_front: t[0].exp(),
        roughness_back: t[1].exp(),
        g_front: G_MAX * t[2].tanh(),
        g_back: G_MAX * t[3].tanh(),
        ior: 1.0 + t[4].exp(),
    }
}
/// `d(global)/dθ` per global.
fn globals_slope(g: &LayeredGlobals) -> [f64; 5] {
    [
        g.roughness_front,
        g.roughness_back,
        G_MAX * (1.0 - (g.g_front / G_MAX).powi(2)),
        G_MAX * (1.0 - (g.g_back / G_MAX).powi(2)),
        g.ior - 1.0,
    ]
}
fn theta_of_globals(g: &LayeredGlobals) -> Vec<f64> {
    let mut t = vec![
        g.roughness_front.ln(),
        g.roughness_back.ln(),
        (g.g_front / G_MAX).clamp(-0.999, 0.999).atanh(),
        (g.g_back / G_MAX).clamp(-0.999, 0.999).atanh(),
        (g.ior - 1.0).max(1e-9).ln(),
    ];
    clamp_globals(&mut t);
    t
}
fn clamp_globals(t: &mut [f64]) {
    let (r0, r1) = (ROUGHNESS_RANGE.0.ln(), ROUGHNESS_RANGE.1.ln());
    t[0] = t[0].clamp(r0, r1);
    t[1] = t[1].clamp(r0, r1);
    t[2] = t[2].clamp(-G_THETA, G_THETA);
    t[3] = t[3].clamp(-G_THETA, G_THETA);
    t[4] = t[4].clamp((IOR_RANGE.0 - 1.0).ln(), (IOR_RANGE.1 - 1.0).ln());
}

/// One channel of a texel's stack.
fn channel(t: &TexelParams, g: &LayeredGlobals, c: usize) -> ChannelParams<f64> {
    ChannelParams {
        albedo: [t[0][c], t[1][c]],
        thickness: [t[2][c], t[3][c]],
        g: [g.g_front, g.g_back],
        roughness: [g.roughness_front, g.roughness_back],
        ior: g.ior,
    }
}

/// An estimate of an observation's prediction `¼ Σ_q F(wi_q, wo_q) · E_q` per channel
/// with `samples` paths in each quarter (streams derived from `stream`).
pub fn predict_obs(
    p: &LayeredParams,
    o: &Obs,
    cfg: WalkConfig,
    samples: u64,
    seed: u64,
    stream: u64,
) -> [f64; 3] {
    let mut pred = [0.0; 3];
    for (q, f) in o.frames.iter().enumerate() {
        let est = crate::layered::eval(
            p,
            f.wi(),
            f.wo(),
            cfg,
            samples,
            seed,
            stream ^ ((q as u64) << 60),
        );
        for (c, v) in pred.iter_mut().enumerate() {
            *v += est.mean[c] * f.e(c) * FRAME_WEIGHT;
        }
    }
    pred
}

/// A texel's parameters as a [`LayeredParams`].
pub fn layered_params(t: &TexelParams, g: &LayeredGlobals) -> LayeredParams {
    LayeredParams {
        albedo_front: t[0],
        albedo_back: t[1],
        thickness_front: t[2],
        thickness_back: t[3],
        g_front: g.g_front,
        g_back: g.g_back,
        roughness_front: g.roughness_front,
        roughness_back: g.roughness_back,
        ior: g.ior,
    }
}

/// Per-texel parameters from the unconstrained coordinates.
fn texels_of(ta: &[f64], tt: &[f64]) -> Vec<TexelParams> {
    ta.chunks_exact(6)
        .zip(tt.chunks_exact(6))
        .map(|(a, t)| {
            let mut p = [[0.0; 3]; 4];
            for c in 0..3 {
                p[0][c] = albedo_of(a[c]);
                p[1][c] = albedo_of(a[3 + c]);
                p[2][c] = t[c].exp();
                p[3][c] = t[3 + c].exp();
            }
            p
        })
        .collect()
}

/// The estimator's running mean and single-path variance per channel of one observation's
/// prediction `F · E` (each path in a random quarter of the texel, `pick_frame`) — the
/// loss weights' source.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ObsStat {
    pub mean: [f32; 3],
    pub var: [f32; 3],
}

/// The value and the nine derivatives (in `PARAM_NAMES` order) of a walk's result.
trait Parts: Real {
    fn parts(self) -> (f64, [f64; 9]);
    fn seed(p: &ChannelParams<f64>) -> ChannelParams<Self>;
    /// Whether the globals' derivatives are carried.
    const FULL: bool;
}
impl Parts for Dual<9> {
    fn parts(self) -> (f64, [f64; 9]) {
        (self.v, self.d)
    }
    fn seed(p: &ChannelParams<f64>) -> ChannelParams<Self> {
        p.seeded()
    }
    const FULL: bool = true;
}
impl Parts for TexDual {
    fn parts(self) -> (f64, [f64; 9]) {
        let mut d = [0.0; 9];
        d[..4].copy_from_slice(&self.0.d);
        (self.0.v, d)
    }
    fn seed(p: &ChannelParams<f64>) -> ChannelParams<Self> {
        ChannelParams {
            albedo: [TexDual::var(p.albedo[0], 0), TexDual::var(p.albedo[1], 1)],
            thickness: [
                TexDual::var(p.thickness[0], 2),
                TexDual::var(p.thickness[1], 3),
            ],
            g: p.g.map(TexDual::cst),
            roughness: p.roughness.map(TexDual::cst),
            ior: TexDual::cst(p.ior),
        }
    }
    const FULL: bool = false;
}

/// The loss weight of channel `c` of an observation whose photo is `y`, from its table
/// entry (the variance at the photo's level, [`LossKind::weight_at_photo`]).
fn weight(loss: LossKind, st: &ObsStat, c: usize, samples: u32, scale: f64, y: f64) -> f64 {
    let pred = f64::from(st.mean[c]);
    let var = f64::from(st.var[c]) / f64::from(samples);
    loss.weight_at_photo(pred, var, y, scale)
}

/// A quarter of the texel drawn uniformly (`obs`, "Four frames per texel"): a path
/// sampled in it and weighted by its irradiance estimates the observation's prediction
/// `¼ Σ_q F(wi_q, wo_q) · E_q` without bias.
pub(crate) fn pick_frame<'a>(o: &'a Obs, rng: &mut Sampler) -> &'a Frame {
    let q = ((rng.next_f64() * FRAMES as f64) as usize).min(FRAMES - 1);
    &o.frames[q]
}

/// One path's estimate of channel `c` of an observation's prediction `F · E`, in a
/// quarter drawn by [`pick_frame`] (plain values, no derivatives).
fn sample_prediction(
    slab: &Slab<f64>,
    o: &Obs,
    c: usize,
    cfg: WalkConfig,
    rng: &mut Sampler,
) -> f64 {
    let f = pick_frame(o, rng);
    walk::sample(slab, slab, f.wi(), Query::Point { wo: f.wo() }, cfg, rng)[0] * f.e(c)
}

/// One texel's share of a step.
#[derive(Clone, Debug, Default)]
struct TexelGrad {
    /// `Σ w r_A r_B` (rescaled for the subset).
    loss: f64,
    /// `Σ w y²` over all its observations.
    norm: f64,
    /// d loss / d physical parameter, at `[3 · parameter + channel]` (parameters in
    /// `TexelParams` order).
    grad: [f64; 12],
    /// d loss / d globals (physical, `LayeredGlobals` order), rescaled for the fraction.
    glob: [f64; 5],
    /// New table entries: (index into the texel's observations, entry).
    updates: Vec<(u32, ObsStat)>,
}

/// Where the paths of one step are sampled (`base`) and where the loss and its
/// derivatives are evaluated (`eval`); the same except in finite-difference tests.
struct Point<'a> {
    eval: &'a TexelParams,
    base: &'a TexelParams,
    g_eval: &'a LayeredGlobals,
    g_base: &'a LayeredGlobals,
}

fn texel_stream(iteration: usize, k: usize) -> u64 {
    ((iteration as u64) << 32) | k as u64
}

/// One texel's loss, gradient and table updates for one step.
fn texel_gradient(
    list: &[Obs],
    stats: &[ObsStat],
    at: &Point<'_>,
    opts: &LayeredFitOptions,
    scale: f64,
    stream: u64,
) -> TexelGrad {
    let mut rng = Sampler::new(opts.seed, stream);
    let full = opts.fit_globals && rng.next_f64() < opts.globals_fraction;
    let n = list.len();
    let m = if opts.obs_per_texel == 0 {
        n
    } else {
        opts.obs_per_texel.min(n)
    };
    let mut idx: Vec<u32> = (0..n as u32).collect();
    if m < n {
        for i in 0..m {
            let j = i + ((rng.next_f64() * (n - i) as f64) as usize).min(n - i - 1);
            idx.swap(i, j);
        }
    }
    idx.truncate(m);
    let factor = n as f64 / m.max(1) as f64;
    let mut out = TexelGrad::default();
    for (o, st) in list.iter().zip(stats) {
        for c in 0..3 {
            let y = f64::from(o.radiance[c]);
            out.norm += weight(opts.loss, st, c, opts.samples, scale, y) * y * y;
        }
    }
    out.updates = idx.iter().map(|&j| (j, stats[j as usize])).collect();
    let gscale = factor / opts.globals_fraction;
    for c in 0..3 {
        let p0 = channel(at.base, at.g_base, c);
        let p = channel(at.eval, at.g_eval, c);
        if full {
            channel_terms::<Dual<9>>(
                list, stats, &idx, &p, &p0, c, opts, scale, factor, gscale, &mut rng, &mut out,
            );
        } else {
            channel_terms::<TexDual>(
                list, stats, &idx, &p, &p0, c, opts, scale, factor, gscale, &mut rng, &mut out,
            );
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn channel_terms<T: Parts>(
    list: &[Obs],
    stats: &[ObsStat],
    idx: &[u32],
    p: &ChannelParams<f64>,
    p0: &ChannelParams<f64>,
    c: usize,
    opts: &LayeredFitOptions,
    scale: f64,
    factor: f64,
    gscale: f64,
    rng: &mut Sampler,
    out: &mut TexelGrad,
) {
    let slab = Slab::new(&T::seed(p));
    let slab0 = Slab::new(p0);
    let cfg = opts.walk();
    let s = opts.samples as usize;
    let half = s / 2;
    let beta = opts.variance_ema as f32;
    for (u, &j) in idx.iter().enumerate() {
        let o = &list[j as usize];
        let (mut sa, mut sb) = (T::cst(0.0), T::cst(0.0));
        let (mut sum, mut sum2) = (0.0, 0.0);
        for i in 0..s {
            let f = pick_frame(o, rng);
            let e = f.e(c);
            let x =
                walk::sample(&slab, &slab0, f.wi(), Query::Point { wo: f.wo() }, cfg, rng)[0] * e;
            if i < half {
                sa += x;
            } else {
                sb += x;
            }
            let v = x.val();
            sum += v;
            sum2 += v * v;
        }
        let (va, da) = (sa / half as f64).parts();
        let (vb, db) = (sb / (s - half) as f64).parts();
        let y = f64::from(o.radiance[c]);
        let w = weight(opts.loss, &stats[j as usize], c, opts.samples, scale, y);
        let (ra, rb) = (va - y, vb - y);
        out.loss += factor * w * ra * rb;
        let k = factor * w;
        for q in 0..4 {
            out.grad[q * 3 + c] += k * (ra * db[q] + rb * da[q]);
        }
        if T::FULL {
            let kg = gscale * w;
            // PARAM_NAMES: g_front 4, g_back 5, roughness_front 6, roughness_back 7, ior 8.
            for (gi, q) in [6, 7, 4, 5, 8].into_iter().enumerate() {
                out.glob[gi] += kg * (ra * db[q] + rb * da[q]);
            }
        }
        // The table's moving average (used from the next step on).
        let mean = (sum / s as f64) as f32;
        let var = ((sum2 - sum * sum / s as f64) / (s - 1) as f64).max(0.0) as f32;
        let st = &mut out.updates[u].1;
        st.mean[c] += beta * (mean - st.mean[c]);
        st.var[c] += beta * (var - st.var[c]);
    }
}

/// The step-wise resumable state of the layered phase (serde: a checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LayeredState {
    /// Steps taken.
    pub iteration: usize,
    /// Per texel `[front RGB, back RGB]`, logistic coordinates.
    pub theta_albedo: Vec<f64>,
    /// Per texel `[front RGB, back RGB]`, `ln τ`.
    pub theta_thickness: Vec<f64>,
    /// `[ln α_f, ln α_b, atanh(g_f/0.95), atanh(g_b/0.95), ln(η − 1)]`.
    pub theta_globals: Vec<f64>,
    adam_albedo: Adam,
    adam_thickness: Adam,
    adam_globals: Adam,
    /// Adam of the coarse level's block offsets (made at the first step that uses one).
    #[serde(default)]
    adam_coarse: Option<Adam>,
    /// Relative data loss before each step.
    pub losses: Vec<f64>,
    /// The loss's brightness scale (median observed radiance).
    pub scale: f64,
    /// Sizes of the observations it was made for (checked on every step).
    pub texels: usize,
    pub observations: usize,
    /// Mean/variance table per observation; not checkpointed (re-measured on resume).
    #[serde(skip)]
    stats: Vec<ObsStat>,
    /// The coarse level's blocks over the observations (made on first use; not
    /// checkpointed).
    #[serde(skip)]
    coarse_grid: Option<CoarseGrid>,
    /// Whether each texel's random streams are keyed by its grid index `j · width + i`
    /// instead of its position in `Observations::texels`: a fit split into tiles
    /// ([`tiles`]) then draws the same numbers per texel as the whole.
    #[serde(default)]
    pub keyed_by_texel: bool,
    /// The steps not applied, their losses outliers (`LayeredFitOptions::outlier_loss_ratio`).
    #[serde(default)]
    pub skipped: Vec<usize>,
    /// The globals before each step, beside `losses` (`globals_path[i]` is where step `i`
    /// started; the last step's result is [`LayeredState::globals`]): whether the globals
    /// have settled or are still travelling is read off it (`lamina fit`'s `globals.svg`).
    /// Absent from older checkpoints: empty, and a resumed one holds only the steps since.
    #[serde(default)]
    pub globals_path: Vec<LayeredGlobals>,
}

impl LayeredState {
    /// The current globals.
    pub fn globals(&self) -> LayeredGlobals {
        globals_of(&self.theta_globals)
    }
    /// The current per-texel parameters.
    pub fn texel_params(&self) -> Vec<TexelParams> {
        texels_of(&self.theta_albedo, &self.theta_thickness)
    }
    /// The fit so far.
    pub fn fit(&self) -> LayeredFit {
        LayeredFit {
            globals: self.globals(),
            texels: self.texel_params(),
            losses: self.losses.clone(),
        }
    }
    /// The loss-weight table (tests, diagnostics).
    pub fn stats(&self) -> &[ObsStat] {
        &self.stats
    }
}

impl LayeredState {
    /// The random-stream key of the `k`-th observed texel.
    fn key(&self, obs: &Observations, k: usize) -> usize {
        if self.keyed_by_texel {
            obs.texels[k] as usize
        } else {
            k
        }
    }
}

fn check_sizes(state: &LayeredState, obs: &Observations) -> Result<(), FitError> {
    if state.texels != obs.len() || state.observations != obs.obs.len() {
        return Err(FitError::Invalid(format!(
            "layered state was made for {} texels / {} observations, given {} / {}",
            state.texels,
            state.observations,
            obs.len(),
            obs.obs.len()
        )));
    }
    Ok(())
}

/// Measure the mean/variance table at the current parameters with `variance_samples`
/// paths per observation and channel.
fn measure_stats(
    state: &LayeredState,
    obs: &Observations,
    opts: &LayeredFitOptions,
    monitor: &dyn Monitor,
) -> Result<Vec<ObsStat>, FitError> {
    let g = state.globals();
    let tex = state.texel_params();
    let cfg = opts.walk();
    let n = opts.variance_samples as usize;
    let mut per: Vec<Vec<ObsStat>> = vec![Vec::new(); obs.len()];
    crate::par::for_each_indexed(&mut per, |k, out| {
        if monitor.cancelled() {
            return;
        }
        let list = obs.of(k);
        *out = vec![ObsStat::default(); list.len()];
        let mut rng = Sampler::new(
            opts.seed ^ 0x7ab1_e000,
            texel_stream(state.iteration, state.key(obs, k)),
        );
        for c in 0..3 {
            let slab = Slab::new(&channel(&tex[k], &g, c));
            for (o, st) in list.iter().zip(out.iter_mut()) {
                let (mut sum, mut sum2) = (0.0, 0.0);
                for _ in 0..n {
                    let v = sample_prediction(&slab, o, c, cfg, &mut rng);
                    sum += v;
                    sum2 += v * v;
                }
                st.mean[c] = (sum / n as f64) as f32;
                st.var[c] = ((sum2 - sum * sum / n as f64) / (n - 1) as f64).max(0.0) as f32;
            }
        }
    });
    check_cancel(monitor)?;
    Ok(per.into_iter().flatten().collect())
}

/// Set up the layered phase at `init` (usually [`super::albedo_init::albedo_mapping`]'s).
pub fn start(
    obs: &Observations,
    init: &LayeredStart,
    opts: &LayeredFitOptions,
    monitor: &dyn Monitor,
) -> Result<LayeredState, FitError> {
    opts.check()?;
    if obs.is_empty() {
        return Err(FitError::Invalid(
            "no texel is observed by any capture".into(),
        ));
    }
    start_with(obs, init, opts, false, monitor)
}

/// [`start`] for any observations (a tile may observe nothing), its random streams keyed
/// as `keyed_by_texel` says.
pub fn start_with(
    obs: &Observations,
    init: &LayeredStart,
    opts: &LayeredFitOptions,
    keyed_by_texel: bool,
    monitor: &dyn Monitor,
) -> Result<LayeredState, FitError> {
    opts.check()?;
    if init.texels.len() != obs.len() {
        return Err(FitError::Invalid(format!(
            "layered start has {} texels, the observations {}",
            init.texels.len(),
            obs.len()
        )));
    }
    let n = obs.len();
    let (mut ta, mut tt) = (vec![0.0; 6 * n], vec![0.0; 6 * n]);
    let (t0, t1) = (THICKNESS_RANGE.0.ln(), THICKNESS_RANGE.1.ln());
    for (k, t) in init.texels.iter().enumerate() {
        for c in 0..3 {
            ta[6 * k + c] = theta_of_albedo(t[0][c]);
            ta[6 * k + 3 + c] = theta_of_albedo(t[1][c]);
            tt[6 * k + c] = t[2][c].max(1e-300).ln().clamp(t0, t1);
            tt[6 * k + 3 + c] = t[3][c].max(1e-300).ln().clamp(t0, t1);
        }
    }
    let mut state = LayeredState {
        iteration: 0,
        theta_albedo: ta,
        theta_thickness: tt,
        theta_globals: theta_of_globals(&init.globals),
        adam_albedo: Adam::new(6 * n, opts.lr_albedo),
        adam_thickness: Adam::new(6 * n, opts.lr_thickness),
        adam_globals: Adam::new(5, opts.lr_globals),
        adam_coarse: None,
        losses: Vec::new(),
        scale: median_radiance(obs.obs.iter().flat_map(|o| o.radiance)),
        texels: n,
        observations: obs.obs.len(),
        stats: Vec::new(),
        coarse_grid: None,
        keyed_by_texel,
        skipped: Vec::new(),
        globals_path: Vec::new(),
    };
    state.stats = measure_stats(&state, obs, opts, monitor)?;
    Ok(state)
}

/// The objective's pieces at one point, for one step's random numbers.
struct Evaluation {
    /// Relative data loss.
    loss: f64,
    /// Total variation term.
    tv: f64,
    /// Gradients in the unconstrained coordinates.
    g_albedo: Vec<f64>,
    g_thickness: Vec<f64>,
    g_globals: [f64; 5],
    updates: Vec<Vec<(u32, ObsStat)>>,
}

/// Every texel's share of one step: its data loss, normaliser, physical gradients and
/// table updates at `eval`, paths sampled at the state's point, with the random numbers
/// of step `iteration`; and the parameters at `eval`.
fn texel_terms(
    state: &LayeredState,
    obs: &Observations,
    opts: &LayeredFitOptions,
    eval: (&[f64], &[f64], &[f64]),
    iteration: usize,
) -> (Vec<TexelGrad>, Vec<TexelParams>, LayeredGlobals) {
    let n = state.texels;
    let (tex0, g0) = (state.texel_params(), state.globals());
    let (tex, g) = (texels_of(eval.0, eval.1), globals_of(eval.2));
    let mut out = vec![TexelGrad::default(); n];
    let scale = state.scale;
    crate::par::for_each_indexed(&mut out, |k, o| {
        let at = Point {
            eval: &tex[k],
            base: &tex0[k],
            g_eval: &g,
            g_base: &g0,
        };
        let r = obs.offsets[k] as usize..obs.offsets[k + 1] as usize;
        *o = texel_gradient(
            obs.of(k),
            &state.stats[r],
            &at,
            opts,
            scale,
            texel_stream(iteration, state.key(obs, k)),
        );
    });
    (out, tex, g)
}

/// The texture gradients in the unconstrained coordinates from the texels' physical ones,
/// divided by the loss's normaliser `norm`.
fn texture_gradients(out: &[TexelGrad], tex: &[TexelParams], norm: f64) -> (Vec<f64>, Vec<f64>) {
    let n = out.len();
    let mut ga = vec![0.0; 6 * n];
    let mut gt = vec![0.0; 6 * n];
    for (k, t) in out.iter().enumerate() {
        for c in 0..3 {
            ga[6 * k + c] = t.grad[c] / norm * albedo_slope(tex[k][0][c]);
            ga[6 * k + 3 + c] = t.grad[3 + c] / norm * albedo_slope(tex[k][1][c]);
            gt[6 * k + c] = t.grad[6 + c] / norm * tex[k][2][c];
            gt[6 * k + 3 + c] = t.grad[9 + c] / norm * tex[k][3][c];
        }
    }
    (ga, gt)
}

/// The globals' gradient in the unconstrained coordinates from the summed physical one.
fn globals_gradient(
    glob: [f64; 5],
    g: &LayeredGlobals,
    norm: f64,
    opts: &LayeredFitOptions,
) -> [f64; 5] {
    if !opts.fit_globals {
        return [0.0; 5];
    }
    let slope = globals_slope(g);
    let mut gg = [0.0; 5];
    for ((a, b), s) in gg.iter_mut().zip(glob).zip(slope) {
        *a = b / norm * s;
    }
    gg
}

/// Total variation over the texture grid, per channel (the albedos and the log
/// thicknesses), of the texels `texels` (grid indices) with parameters `tex` and of the
/// `halo` texels (another tile's, fixed here); its value counts only the terms `texels`
/// own, its gradient (added into `ga`, `gt`, unconstrained) is that of every term.
/// `lambdas` are [`LayeredFitOptions::tv_lambdas`] (per albedo, log-thickness and
/// log-thickness-ratio channel); a zero weight skips its terms.
#[allow(clippy::too_many_arguments)]
fn tv_terms(
    width: usize,
    height: usize,
    texels: &[u32],
    tex: &[TexelParams],
    halo: (&[u32], &[TexelParams]),
    lambdas: TvLambdas,
    ga: &mut [f64],
    gt: &mut [f64],
) -> f64 {
    let (w, h) = (width, height);
    let mut active = vec![false; w * h];
    let mut owned = vec![false; w * h];
    for &t in texels {
        active[t as usize] = true;
        owned[t as usize] = true;
    }
    for &t in halo.0 {
        active[t as usize] = true;
    }
    let owned = (!halo.0.is_empty()).then_some(owned.as_slice());
    let mut tv = 0.0;
    let mut vals = vec![0.0; w * h];
    let mut grid = vec![0.0; w * h];
    for q in 0..15 {
        // q < 6: albedo (front RGB, back RGB) in value; q < 12: log thickness; else the
        // log thickness ratio of the layers, channel q − 12.
        let (layer, c) = ((q % 6) / 3, q % 3);
        let weight = match q {
            0..6 => lambdas.albedo,
            6..12 => lambdas.thickness,
            _ => lambdas.split,
        };
        if weight <= 0.0 {
            continue;
        }
        let value = |p: &TexelParams| {
            if q < 6 {
                p[layer][c]
            } else if q < 12 {
                p[2 + layer][c].ln()
            } else {
                p[2][c].ln() - p[3][c].ln()
            }
        };
        for (k, &t) in texels.iter().enumerate() {
            vals[t as usize] = value(&tex[k]);
        }
        for (&t, p) in halo.0.iter().zip(halo.1) {
            vals[t as usize] = value(p);
        }
        grid.iter_mut().for_each(|x| *x = 0.0);
        tv += total_variation_owned(&vals, w, h, &active, owned, weight, 1e-3, &mut grid);
        for (k, &t) in texels.iter().enumerate() {
            let d = grid[t as usize];
            let i = 6 * k + 3 * layer + c;
            if q < 6 {
                ga[i] += d * albedo_slope(tex[k][layer][c]);
            } else if q < 12 {
                gt[i] += d;
            } else {
                gt[6 * k + c] += d;
                gt[6 * k + 3 + c] -= d;
            }
        }
    }
    tv
}

/// The loss and its gradient at `(theta_*)`, paths sampled at the state's point (the same
/// except in finite-difference tests), with the random numbers of step `iteration`.
fn evaluate(
    state: &LayeredState,
    obs: &Observations,
    opts: &LayeredFitOptions,
    eval: (&[f64], &[f64], &[f64]),
    iteration: usize,
) -> Evaluation {
    let n = state.texels;
    let (out, tex, g) = texel_terms(state, obs, opts, eval, iteration);
    let norm: f64 = out.iter().map(|t| t.norm).sum::<f64>().max(1e-300);
    let loss = out.iter().map(|t| t.loss).sum::<f64>() / norm;
    // Physical gradients → unconstrained.
    let (mut ga, mut gt) = texture_gradients(&out, &tex, norm);
    let mut glob = [0.0; 5];
    for t in &out {
        for (a, b) in glob.iter_mut().zip(t.glob) {
            *a += b;
        }
    }
    let gg = globals_gradient(glob, &g, norm, opts);
    let mut tv = 0.0;
    if let Some(lambdas) = opts.tv_lambdas(n, loss_level(&state.losses)) {
        tv = tv_terms(
            obs.width,
            obs.height,
            &obs.texels,
            &tex,
            (&[], &[]),
            lambdas,
            &mut ga,
            &mut gt,
        );
    }
    Evaluation {
        loss,
        tv,
        g_albedo: ga,
        g_thickness: gt,
        g_globals: gg,
        updates: out.into_iter().map(|t| t.updates).collect(),
    }
}

/// The per-texel textures' learning-rate decay factor at step `it`: geometric, to
/// `lr_final` at the last iteration.
fn lr_decay(opts: &LayeredFitOptions, it: usize) -> f64 {
    decay_factor(it, opts.iterations, opts.lr_final, 0.0)
}

/// The pooled coordinates' (the coarse level's and the globals') decay factor at step
/// `it`: 1 for the first `pooled_hold` of the iterations, then geometric to `lr_final` at
/// the last (module doc, "Pooled rates").
fn pooled_decay(opts: &LayeredFitOptions, it: usize) -> f64 {
    decay_factor(it, opts.iterations, opts.lr_final, opts.pooled_hold)
}

/// Adam on the textures with gradients `ga`, `gt` (unconstrained), plus the coarse level's
/// block offsets where given (per block of the state's grid, which [`CoarseGrid::of`] made
/// current this step), the coordinates kept in their boxes, and the loss-weight table
/// updated.
fn texture_step(
    state: &mut LayeredState,
    obs: &Observations,
    opts: &LayeredFitOptions,
    ga: &[f64],
    gt: &[f64],
    updates: Vec<Vec<(u32, ObsStat)>>,
    coarse: Option<&[[f64; 12]]>,
) {
    let decay = lr_decay(opts, state.iteration);
    state.adam_albedo.learning_rate = opts.lr_albedo * decay;
    state.adam_thickness.learning_rate = opts.lr_thickness * decay;
    state.adam_albedo.step(&mut state.theta_albedo, ga);
    state.adam_thickness.step(&mut state.theta_thickness, gt);
    if let (Some(offsets), Some(grid)) = (coarse, &state.coarse_grid) {
        for (k, &b) in grid.block_of.iter().enumerate() {
            let Some(o) = offsets.get(b) else { continue };
            for q in 0..6 {
                state.theta_albedo[6 * k + q] += o[q];
                state.theta_thickness[6 * k + q] += o[6 + q];
            }
        }
    }
    for a in &mut state.theta_albedo {
        *a = a.clamp(ALBEDO_THETA.0, ALBEDO_THETA.1);
    }
    let (t0, t1) = (THICKNESS_RANGE.0.ln(), THICKNESS_RANGE.1.ln());
    for t in &mut state.theta_thickness {
        *t = t.clamp(t0, t1);
    }
    for (k, ups) in updates.into_iter().enumerate() {
        let base = obs.offsets[k] as usize;
        for (j, st) in ups {
            state.stats[base + j as usize] = st;
        }
    }
}

/// The coarse level's blocks over one set of observations: the block of each observed
/// texel (row-major over the grid's `side × side` blocks) and the number of blocks. Made
/// once per [`LayeredState`] and its observations ([`CoarseGrid::of`]), not per step.
#[derive(Clone, Debug, PartialEq)]
struct CoarseGrid {
    side: usize,
    width: usize,
    height: usize,
    block_of: Vec<usize>,
    blocks: usize,
}

impl CoarseGrid {
    fn new(obs: &Observations, side: usize) -> Self {
        let side = side.max(1);
        let across = obs.width.div_ceil(side);
        let down = obs.height.div_ceil(side);
        let block_of = obs
            .texels
            .iter()
            .map(|&t| {
                let (i, j) = (t as usize % obs.width, t as usize / obs.width);
                (j / side) * across + i / side
            })
            .collect();
        Self {
            side,
            width: obs.width,
            height: obs.height,
            block_of,
            blocks: across * down,
        }
    }

    /// The state's grid for `obs` when the level is on (made on first use, and anew if
    /// the block size or the observations' grid changed); `None` when it is off.
    fn of<'a>(
        cache: &'a mut Option<CoarseGrid>,
        obs: &Observations,
        opts: &LayeredFitOptions,
    ) -> Option<&'a CoarseGrid> {
        if !opts.coarse_on() {
            return None;
        }
        let fits = |g: &CoarseGrid| {
            g.side == opts.coarse_block.max(1)
                && (g.width, g.height) == (obs.width, obs.height)
                && g.block_of.len() == obs.texels.len()
        };
        if !cache.as_ref().is_some_and(fits) {
            *cache = Some(Self::new(obs, opts.coarse_block));
        }
        cache.as_ref()
    }

    /// Per block, the sum of its texels' 12 unconstrained gradients (albedo logits front
    /// RGB, back RGB, then log thicknesses).
    fn sums(&self, ga: &[f64], gt: &[f64]) -> Vec<[f64; 12]> {
        let mut g = vec![[0.0; 12]; self.blocks];
        for (k, &b) in self.block_of.iter().enumerate() {
            for q in 0..6 {
                g[b][q] += ga[6 * k + q];
                g[b][6 + q] += gt[6 * k + q];
            }
        }
        g
    }
}

/// The coarse level's Adam step on the blocks' summed gradients `g`: each block's 12
/// offsets, which every texel of the block adds to its own coordinates. `adam` is made at
/// the first step (and anew if the blocks changed).
fn coarse_offsets(
    adam: &mut Option<Adam>,
    g: &[[f64; 12]],
    opts: &LayeredFitOptions,
    it: usize,
) -> Vec<[f64; 12]> {
    let n = 12 * g.len();
    let adam = match adam {
        Some(a) if a.len() == n => a,
        _ => adam.insert(Adam::new(n, opts.lr_coarse)),
    };
    adam.learning_rate = opts.lr_coarse * pooled_decay(opts, it);
    let mut flat: Vec<f64> = g.iter().flatten().copied().collect();
    if !opts.coarse_split {
        // One offset per channel for both layers' log thickness: its gradient is the sum
        // of the two, given to both coordinates, whose Adam states (zero at the start,
        // then the same gradients) and so whose steps stay equal.
        for b in flat.chunks_exact_mut(12) {
            for c in 0..3 {
                let tied = b[6 + c] + b[9 + c];
                b[6 + c] = tied;
                b[9 + c] = tied;
            }
        }
    }
    let mut offset = vec![0.0; n];
    adam.step(&mut offset, &flat);
    offset
        .chunks_exact(12)
        .map(|c| {
            let mut o = [0.0; 12];
            o.copy_from_slice(c);
            o
        })
        .collect()
}

/// Adam on the globals (unconstrained), kept in their box.
fn globals_step(
    adam: &mut Adam,
    theta: &mut [f64],
    gg: &[f64; 5],
    opts: &LayeredFitOptions,
    it: usize,
) {
    if opts.fit_globals {
        adam.learning_rate = opts.lr_globals * pooled_decay(opts, it);
        adam.step(theta, gg);
        clamp_globals(theta);
    }
}

/// One Adam step of the layered phase; returns the relative data loss before it.
pub fn step(
    state: &mut LayeredState,
    obs: &Observations,
    opts: &LayeredFitOptions,
    monitor: &dyn Monitor,
) -> Result<f64, FitError> {
    check_cancel(monitor)?;
    opts.check()?;
    check_sizes(state, obs)?;
    if state.stats.len() != obs.obs.len() {
        state.stats = measure_stats(state, obs, opts, monitor)?;
    }
    let it = state.iteration;
    let theta = (
        state.theta_albedo.clone(),
        state.theta_thickness.clone(),
        state.theta_globals.clone(),
    );
    let ev = evaluate(state, obs, opts, (&theta.0, &theta.1, &theta.2), it);
    let (loss, objective) = (ev.loss, ev.loss + ev.tv);
    if is_outlier_step(loss, &state.losses, opts.outlier_loss_ratio) {
        // Not applied: neither the parameters nor Adam's moments see this gradient; the
        // schedule moves on and the loss is recorded (module doc, "Outlying steps").
        state.skipped.push(it);
    } else {
        apply_step(state, obs, opts, ev, it);
    }
    state.iteration += 1;
    state.losses.push(loss);
    state.globals_path.push(globals_of(&theta.2));
    monitor.progress(
        "layered",
        state.iteration as u64,
        opts.iterations as u64,
        Some(objective),
    );
    Ok(loss)
}

/// Step `it`'s update from its evaluation `ev`: the coarse level, the textures, the globals.
fn apply_step(
    state: &mut LayeredState,
    obs: &Observations,
    opts: &LayeredFitOptions,
    ev: Evaluation,
    it: usize,
) {
    let coarse = CoarseGrid::of(&mut state.coarse_grid, obs, opts).map(|grid| {
        let g = grid.sums(&ev.g_albedo, &ev.g_thickness);
        coarse_offsets(&mut state.adam_coarse, &g, opts, it)
    });
    texture_step(
        state,
        obs,
        opts,
        &ev.g_albedo,
        &ev.g_thickness,
        ev.updates,
        coarse.as_deref(),
    );
    globals_step(
        &mut state.adam_globals,
        &mut state.theta_globals,
        &ev.g_globals,
        opts,
        it,
    );
}

/// The whole layered phase: [`start`], then [`step`] until `opts.iterations`.
pub fn fit_layered(
    obs: &Observations,
    init: &LayeredStart,
    opts: &LayeredFitOptions,
    monitor: &dyn Monitor,
) -> Result<LayeredFit, FitError> {
    let mut state = start(obs, init, opts, monitor)?;
    resume(&mut state, obs, opts, monitor)
}

/// Continue a (possibly deserialised) state until `opts.iterations`.
pub fn resume(
    state: &mut LayeredState,
    obs: &Observations,
    opts: &LayeredFitOptions,
    monitor: &dyn Monitor,
) -> Result<LayeredFit, FitError> {
    while state.iteration < opts.iterations {
        step(state, obs, opts, monitor)?;
    }
    Ok(state.fit())
}

impl LayeredFit {
    /// The parameters of the `k`-th observed texel.
    pub fn params(&self, k: usize) -> LayeredParams {
        layered_params(&self.texels[k], &self.globals)
    }

    /// A layered [`Material`] over the observations' texture grid: each texture's
    /// unobserved texels take the value of the nearest observed one (breadth-first over
    /// 4-neighbours); `fit` becomes the material's fit record.
    pub fn to_material(
        &self,
        obs: &Observations,
        object_plane: ObjectPlane,
        height_mm: &FloatImage,
        mask: &GrayImage,
        fit: serde_json::Value,
    ) -> Result<Material, FitError> {
        let (w, h) = (obs.width, obs.height);
        if (height_mm.width, height_mm.height) != (w, h) || (mask.width, mask.height) != (w, h) {
            return Err(FitError::Invalid(format!(
                "height map {}×{} and mask {}×{} must match the texture grid {w}×{h}",
                height_mm.width, height_mm.height, mask.width, mask.height
            )));
        }
        if self.texels.len() != obs.len() {
            return Err(FitError::Invalid(format!(
                "layered fit has {} texels, the observations {}",
                self.texels.len(),
                obs.len()
            )));
        }
        let source = nearest_observed(obs);
        let mut textures = BTreeMap::new();
        for (q, name) in ModelKind::Layered.texture_names().iter().enumerate() {
            let mut img = RgbImage::new(w, h);
            for (p, src) in img.data.iter_mut().zip(&source) {
                if let Some(k) = src {
                    *p = self.texels[*k as usize][q].map(|x| x as f32);
                }
            }
            textures.insert((*name).to_string(), img);
        }
        let globals = ModelKind::Layered
            .global_names()
            .iter()
            .zip(self.globals.to_array())
            .map(|(n, v)| ((*n).to_string(), v))
            .collect();
        Ok(Material {
            model: ModelKind::Layered,
            object_plane,
            width: w,
            height: h,
            globals,
            textures,
            height_mm: height_mm.clone(),
            mask: mask.clone(),
            fit,
            extra: Default::default(),
        })
    }
}

/// The globals' path as a fit record holds it (the layered phase's `globals_path`, in
/// `lamina fit`'s record and the page's refined material alike): `from`, the step the
/// path begins at (0, or later where a run was resumed from a checkpoint older than the
/// path), and per global by name its value before each step of `path` and then `now`'s,
/// the value after the last step taken (`iteration` of them).
pub fn globals_path_record(
    path: &[LayeredGlobals],
    now: &LayeredGlobals,
    iteration: usize,
) -> serde_json::Value {
    let mut rec = serde_json::json!({ "from": iteration.saturating_sub(path.len()) });
    for (q, name) in ModelKind::Layered.global_names().iter().enumerate() {
        let v: Vec<f64> = path
            .iter()
            .chain(std::iter::once(now))
            .map(|g| g.to_array()[q])
            .collect();
        rec[*name] = serde_json::Value::from(v);
    }
    rec
}

/// For every texel of the grid, the index (into `obs.texels`) of the nearest observed
/// texel by breadth-first search over 4-neighbours; `None` only when nothing is observed.
pub fn nearest_observed(obs: &Observations) -> Vec<Option<u32>> {
    let sources = obs
        .texels
        .iter()
        .enumerate()
        .map(|(k, &t)| (t as usize, k as u32));
    super::pipeline::nearest_source(obs.width, obs.height, sources)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::fit::albedo_init::{albedo_mapping, InitOptions};
    use crate::fit::basic::{fit_basic, BasicFitOptions, BasicGlobals};
    use crate::fit::{testkit, Silent};
    use std::time::Instant;

    /// Observations of `example:leaf` (layered truth) at `res` texels, their radiance
    /// replaced by `F · E` of the true texel with `samples` paths (near-exact targets),
    /// and the truth per observed texel.
    pub(crate) fn synthetic(
        res: usize,
        samples: u64,
    ) -> (Observations, Vec<TexelParams>, LayeredGlobals) {
        let p = testkit::problem(ModelKind::Layered, res, 1);
        let mut o = p.observations();
        let g = |n: &str| p.truth.globals[n];
        let globals = LayeredGlobals {
            roughness_front: g("roughness_front"),
            roughness_back: g("roughness_back"),
            g_front: g("g_front"),
            g_back: g("g_back"),
            ior: g("ior"),
        };
        let truth: Vec<TexelParams> = o
            .texels
            .iter()
            .map(|&t| {
                let (i, j) = (t as usize % o.width, t as usize / o.width);
                let lp = p.truth.layered_at(i, j);
                [
                    lp.albedo_front,
                    lp.albedo_back,
                    lp.thickness_front,
                    lp.thickness_back,
                ]
            })
            .collect();
        let cfg = WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        };
        let offsets = o.offsets.clone();
        for k in 0..truth.len() {
            let lp = layered_params(&truth[k], &globals);
            for (n, ob) in o.obs[offsets[k] as usize..offsets[k + 1] as usize]
                .iter_mut()
                .enumerate()
            {
                let pred = predict_obs(&lp, ob, cfg, samples, 99, (k * 64 + n) as u64);
                ob.radiance = pred.map(|v| v as f32);
            }
        }
        (o, truth, globals)
    }

    /// A tiny hand-made problem: a 3×2 grid, a few observations per texel.
    fn tiny() -> (Observations, LayeredStart) {
        let dirs = [
            ([0.3f32, 0.1, 0.948], [-0.2f32, 0.3, 0.933]),
            ([0.3, 0.1, 0.948], [-0.2, 0.3, -0.933]),
            ([0.5, -0.2, -0.843], [0.1, 0.1, -0.99]),
            ([0.0, 0.6, 0.8], [0.0, -0.6, 0.8]),
        ];
        let mut o = Observations {
            width: 3,
            height: 2,
            offsets: vec![0],
            ..Default::default()
        };
        for t in 0..6u32 {
            if t == 4 {
                continue;
            }
            o.texels.push(t);
            for (n, (wi, wo)) in dirs.iter().enumerate() {
                // A flat texel: its four quarters see the same.
                let frame = Frame {
                    wi: *wi,
                    wo: *wo,
                    irradiance: [1.0, 0.8, 1.2],
                };
                o.obs.push(Obs {
                    capture: n as u32,
                    frames: [frame; FRAMES],
                    radiance: [0.05 + 0.01 * t as f32, 0.08, 0.03],
                });
            }
            o.offsets.push(o.obs.len() as u32);
        }
        let texels = (0..o.len())
            .map(|k| {
                let x = k as f64 * 0.03;
                [
                    [0.6 + x, 0.75, 0.4],
                    [0.8, 0.9 - x, 0.65],
                    [1.5, 1.2 + x, 2.0],
                    [2.0, 1.8, 2.5 - x],
                ]
            })
            .collect();
        let init = LayeredStart {
            globals: LayeredGlobals {
                roughness_front: 0.25,
                roughness_back: 0.4,
                g_front: 0.3,
                g_back: 0.1,
                ior: 1.45,
            },
            texels,
        };
        (o, init)
    }

    #[test]
    fn the_loss_level_is_the_median_of_the_last_steps() {
        assert_eq!(loss_level(&[]), 0.0);
        // Negative unbiased estimates count as 0.
        assert_eq!(loss_level(&[0.3, -0.1, 0.2]), 0.2);
        assert!((loss_level(&[0.4, 0.1, 0.2, 0.3]) - 0.25).abs() < 1e-15);
        // Only the last ten: the early 9.0s do not enter, and the spike at the end moves
        // the median only to the next value's midpoint (0.05 → 0.055).
        let mut l = vec![9.0; 5];
        l.extend((1..=9).map(|k| k as f64 * 0.01));
        l.push(5.0);
        assert_eq!(l.len(), 15);
        assert!((loss_level(&l) - 0.055).abs() < 1e-12, "{}", loss_level(&l));
    }

    #[test]
    fn the_thickness_tv_weight_is_in_units_of_the_loss_level() {
        let opts = LayeredFitOptions {
            tv_weight: 0.0,
            thickness_tv_weight: 2.0,
            split_tv_weight: 0.0,
            ..Default::default()
        };
        // Before the first step there is no level, so no term at all.
        assert_eq!(opts.tv_lambdas(100, 0.0), None);
        let l = opts.tv_lambdas(100, 0.01).unwrap();
        assert_eq!(l.albedo, 0.0);
        assert!((l.thickness - 2.0 * 0.01 / 100.0).abs() < 1e-15);
        assert_eq!(l.split, 0.0);
        // `tv_weight` adds to both, unscaled.
        let both = LayeredFitOptions {
            tv_weight: 0.5,
            ..opts
        };
        let l = both.tv_lambdas(100, 0.01).unwrap();
        assert!((l.albedo - 0.005).abs() < 1e-15);
        assert!((l.thickness - (0.5 + 0.02) / 100.0).abs() < 1e-15);
    }

    #[test]
    fn an_outlying_step_is_one_whose_loss_exceeds_the_ratio_of_the_level() {
        // No level before the first step.
        assert!(!is_outlier_step(1.0, &[], 4.0));
        let level = [0.001; 10];
        assert!(is_outlier_step(0.0041, &level, 4.0));
        assert!(!is_outlier_step(0.0039, &level, 4.0));
        // Ratio 0: off.
        assert!(!is_outlier_step(1.0, &level, 0.0));
        let bad = LayeredFitOptions {
            outlier_loss_ratio: 0.5,
            ..Default::default()
        };
        let e = bad.check().unwrap_err().to_string();
        assert!(e.contains("outlier_loss_ratio"), "{e}");
    }

    #[test]
    fn an_outlying_step_is_recorded_and_not_applied() {
        let (o, init) = tiny();
        let opts = LayeredFitOptions {
            samples: 4,
            obs_per_texel: 3,
            globals_fraction: 1.0,
            ..Default::default()
        };
        let mut state = start(&o, &init, &opts, &Silent).unwrap();
        step(&mut state, &o, &opts, &Silent).unwrap();
        // A first loss far below any real one makes the next step an outlier.
        state.losses[0] = 1e-12;
        let before = state.clone();
        let json = |a: &Adam| serde_json::to_string(a).unwrap();
        let loss = step(&mut state, &o, &opts, &Silent).unwrap();
        assert!(loss > 4e-12, "{loss}");
        assert_eq!(state.skipped, [1]);
        assert_eq!(state.iteration, 2);
        assert_eq!(state.losses, [1e-12, loss]);
        assert_eq!(state.theta_albedo, before.theta_albedo);
        assert_eq!(state.theta_thickness, before.theta_thickness);
        assert_eq!(state.theta_globals, before.theta_globals);
        for (a, b) in [
            (&state.adam_albedo, &before.adam_albedo),
            (&state.adam_thickness, &before.adam_thickness),
            (&state.adam_globals, &before.adam_globals),
        ] {
            assert_eq!(json(a), json(b));
        }
        // The same step with the rule off is applied.
        let mut applied = before.clone();
        let off = LayeredFitOptions {
            outlier_loss_ratio: 0.0,
            ..opts
        };
        assert_eq!(step(&mut applied, &o, &off, &Silent).unwrap(), loss);
        assert!(applied.skipped.is_empty());
        assert_ne!(applied.theta_albedo, before.theta_albedo);
        assert_ne!(applied.theta_globals, before.theta_globals);
    }

    #[test]
    fn gradient_matches_central_differences_on_fixed_paths() {
        // The loss of one step's random numbers, evaluated with paths held fixed at the
        // current point (reweighted, as the derivatives are), against central differences
        // in every unconstrained coordinate: texture parameters and globals.
        let (o, init) = tiny();
        let opts = LayeredFitOptions {
            samples: 4,
            obs_per_texel: 3,
            globals_fraction: 1.0,
            tv_weight: 0.05,
            split_tv_weight: 0.05,
            ..Default::default()
        };
        let state = start(&o, &init, &opts, &Silent).unwrap();
        let th = (
            state.theta_albedo.clone(),
            state.theta_thickness.clone(),
            state.theta_globals.clone(),
        );
        let it = 5;
        let ev = evaluate(&state, &o, &opts, (&th.0, &th.1, &th.2), it);
        let objective = |ta: &[f64], tt: &[f64], tg: &[f64]| {
            let e = evaluate(&state, &o, &opts, (ta, tt, tg), it);
            e.loss + e.tv
        };
        let h = 1e-5;
        let check = |name: String, analytic: f64, fd: f64| {
            let tol = 2e-4 * analytic.abs().max(fd.abs()) + 1e-9;
            assert!(
                (analytic - fd).abs() <= tol,
                "{name}: analytic {analytic} vs central difference {fd}"
            );
        };
        for i in [0, 4, 8, 13, 29] {
            let (mut p, mut m) = (th.0.clone(), th.0.clone());
            p[i] += h;
            m[i] -= h;
            let fd = (objective(&p, &th.1, &th.2) - objective(&m, &th.1, &th.2)) / (2.0 * h);
            check(format!("albedo θ[{i}]"), ev.g_albedo[i], fd);
        }
        for i in [1, 3, 5, 14, 28] {
            let (mut p, mut m) = (th.1.clone(), th.1.clone());
            p[i] += h;
            m[i] -= h;
            let fd = (objective(&th.0, &p, &th.2) - objective(&th.0, &m, &th.2)) / (2.0 * h);
            check(format!("thickness θ[{i}]"), ev.g_thickness[i], fd);
        }
        for i in 0..5 {
            let (mut p, mut m) = (th.2.clone(), th.2.clone());
            p[i] += h;
            m[i] -= h;
            let fd = (objective(&th.0, &th.1, &p) - objective(&th.0, &th.1, &m)) / (2.0 * h);
            check(format!("global θ[{i}]"), ev.g_globals[i], fd);
        }
        assert!(ev.g_globals.iter().all(|g| *g != 0.0), "{:?}", ev.g_globals);
    }

    fn errors(fit: &[TexelParams], truth: &[TexelParams]) -> [f64; 4] {
        // Relative RMS error per texture over the observed texels.
        let mut e = [0.0; 4];
        for (q, ek) in e.iter_mut().enumerate() {
            let (mut num, mut den) = (0.0, 0.0);
            for (a, b) in fit.iter().zip(truth) {
                for c in 0..3 {
                    num += (a[q][c] - b[q][c]).powi(2);
                    den += b[q][c].powi(2);
                }
            }
            *ek = (num / den).sqrt();
        }
        e
    }

    #[test]
    fn fit_from_the_albedo_mapping_start_moves_toward_the_truth() {
        let t0 = Instant::now();
        let (o, truth, tg) = synthetic(16, 256);
        eprintln!(
            "{} texels, {} observations ({:.1}s)",
            o.len(),
            o.obs.len(),
            t0.elapsed().as_secs_f64()
        );
        let basic = fit_basic(
            &o,
            BasicGlobals::default(),
            &BasicFitOptions::default(),
            &Silent,
        )
        .unwrap();
        let init_opts = InitOptions {
            samples: 1500,
            albedo_nodes: 12,
            ..Default::default()
        };
        let init = albedo_mapping(&basic, &init_opts, &Silent).unwrap();
        let e0 = errors(&init.texels, &truth);
        eprintln!(
            "start errors {e0:?}, globals {:?} ({:.1}s)",
            init.globals,
            t0.elapsed().as_secs_f64()
        );
        let opts = LayeredFitOptions {
            iterations: 120,
            // Every observation each step, half the texels carrying the globals'
            // derivatives: a small problem converges in fewer, dearer steps.
            obs_per_texel: 0,
            globals_fraction: 0.5,
            ..Default::default()
        };
        let t1 = Instant::now();
        let fit = fit_layered(&o, &init, &opts, &Silent).unwrap();
        let per_it = t1.elapsed().as_secs_f64() / opts.iterations as f64;
        let e1 = errors(&fit.texels, &truth);
        // The total optical thickness is well determined; its split between the two
        // layers much less (front and back thickness trade off with each other and g).
        let total = |v: &[TexelParams]| -> Vec<TexelParams> {
            v.iter()
                .map(|t| {
                    let mut u = *t;
                    let back = u[3];
                    for (a, b) in u[2].iter_mut().zip(back) {
                        *a += b;
                    }
                    u
                })
                .collect()
        };
        let (t0, t1) = (
            errors(&total(&init.texels), &total(&truth))[2],
            errors(&total(&fit.texels), &total(&truth))[2],
        );
        let l = &fit.losses;
        let head = l[..5].iter().sum::<f64>() / 5.0;
        let tail = l[l.len() - 10..].iter().sum::<f64>() / 10.0;
        eprintln!(
            "end errors {e1:?}; total thickness {t0} → {t1}; globals {:?} vs truth {tg:?}; \
             loss {head} → {tail}; {per_it:.3}s per iteration",
            fit.globals
        );
        assert!(tail < 0.2 * head, "loss {head} → {tail}");
        assert!(
            e1[0] < 0.8 * e0[0],
            "albedo_front error {} → {}",
            e0[0],
            e1[0]
        );
        assert!(
            e1[1] < 0.8 * e0[1],
            "albedo_back error {} → {}",
            e0[1],
            e1[1]
        );
        assert!(t1 < t0, "total thickness error {t0} → {t1}");
        let (g, t) = (fit.globals, tg);
        assert!((g.ior - t.ior).abs() < 0.03, "ior {} vs {}", g.ior, t.ior);
        assert!(
            (g.roughness_front - t.roughness_front).abs() < 0.03,
            "roughness_front {} vs {}",
            g.roughness_front,
            t.roughness_front
        );
    }

    #[test]
    fn variance_weights_are_inverse_variances_of_the_rendered_value() {
        // The table's weight of an observation is 1/Var of the rendered value F̂·E with
        // `samples` paths, checked against the spread of independent renders.
        let (o, init) = tiny();
        let opts = LayeredFitOptions {
            samples: 2,
            variance_samples: 200_000,
            ..Default::default()
        };
        let state = start(&o, &init, &opts, &Silent).unwrap();
        let cfg = opts.walk();
        let k = 2;
        let list = o.of(k);
        let p = layered_params(&init.texels[k], &init.globals);
        // Pairs where the Monte Carlo variance, not the floors, sets the weight.
        let mut variance_dominated = 0;
        for (j, ob) in list.iter().enumerate() {
            let st = state.stats()[o.offsets[k] as usize + j];
            let mut rng = Sampler::new(1234, j as u64);
            for c in 0..3 {
                let slab = Slab::new(&p.channel(c));
                // Independent renders of `samples` paths each; also the single paths'
                // moments, for the standard error of the variances.
                let reps = 80_000;
                let (mut renders, mut paths) = (Vec::with_capacity(reps), Vec::new());
                for _ in 0..reps {
                    let mut v = 0.0;
                    for _ in 0..opts.samples {
                        let x = sample_prediction(&slab, ob, c, cfg, &mut rng);
                        v += x;
                        paths.push(x);
                    }
                    renders.push(v / f64::from(opts.samples));
                }
                // Variance and the relative standard error of a variance estimate from n
                // values, √((μ4/σ⁴ − 1)/n), with central moments.
                let moments = |x: &[f64]| {
                    let n = x.len() as f64;
                    let m = x.iter().sum::<f64>() / n;
                    let v = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / n;
                    let k = x.iter().map(|a| (a - m).powi(4)).sum::<f64>() / n / (v * v);
                    (m, v, k)
                };
                let (mean, var, kurt) = moments(&renders);
                let (_, _, kurt1) = moments(&paths);
                let se_emp = ((kurt - 1.0) / reps as f64).sqrt();
                let se_tab = ((kurt1 - 1.0) / f64::from(opts.variance_samples)).sqrt();
                let tol = 4.5 * (se_emp * se_emp + se_tab * se_tab).sqrt();
                // At a photo equal to the table's mean the weight is the prediction's own
                // inverse variance (the photo's level: `loss` tests).
                let at = f64::from(st.mean[c]);
                let w = weight(
                    LossKind::VarianceWeighted,
                    &st,
                    c,
                    opts.samples,
                    state.scale,
                    at,
                );
                // LossKind::weight_at_photo's floors: (1e-2 · photo)² and (1e-3 · scale)² (here the photo is the table's mean).
                let floors = (1e-2 * mean).powi(2) + (1e-3 * state.scale).powi(2);
                let ratio = w * (var + floors);
                assert!(
                    (ratio - 1.0).abs() < tol,
                    "observation {j} channel {c}: weight × variance = {ratio} ± {tol} (var {var})"
                );
                assert!(tol < 0.3, "tolerance {tol}");
                if floors < 0.05 * var {
                    variance_dominated += 1;
                }
                // The other losses ignore the variance.
                assert_eq!(
                    weight(LossKind::L2, &st, c, opts.samples, state.scale, at),
                    1.0
                );
            }
        }
        assert!(
            variance_dominated >= 3 * list.len() / 2,
            "{variance_dominated}"
        );
    }

    #[test]
    fn state_round_trips_through_serde_and_resumes() {
        let (o, init) = tiny();
        let opts = LayeredFitOptions {
            iterations: 6,
            variance_samples: 16,
            ..Default::default()
        };
        let mut state = start(&o, &init, &opts, &Silent).unwrap();
        for _ in 0..3 {
            step(&mut state, &o, &opts, &Silent).unwrap();
        }
        let json = serde_json::to_string(&state).unwrap();
        let mut back: LayeredState = serde_json::from_str(&json).unwrap();
        assert_eq!(back.iteration, 3);
        assert_eq!(back.fit(), state.fit());
        // The table is re-measured on the first step after loading.
        assert!(back.stats().is_empty());
        let fit = resume(&mut back, &o, &opts, &Silent).unwrap();
        assert_eq!(back.iteration, 6);
        assert_eq!(fit.losses.len(), 6);
        // The globals' path went through the checkpoint: one entry per step, the first
        // the start's, the fourth where the resumed run began.
        assert_eq!(back.globals_path.len(), 6);
        let started = start(&o, &init, &opts, &Silent).unwrap();
        assert_eq!(back.globals_path[0], started.globals());
        assert_eq!(back.globals_path[3], state.globals());
        // As a record: from step 0, seven values of each global, the last the state's.
        let rec = globals_path_record(&back.globals_path, &back.globals(), back.iteration);
        assert_eq!(rec["from"], 0);
        let g_back = rec["g_back"].as_array().unwrap();
        assert_eq!(g_back.len(), 7);
        assert_eq!(g_back[6].as_f64(), Some(back.globals().g_back));
        // A run resumed at step 3 from a checkpoint without a path holds steps 3 to 5.
        let rec = globals_path_record(&back.globals_path[3..], &back.globals(), 6);
        assert_eq!(rec["from"], 3);
        assert_eq!(rec["ior"].as_array().unwrap().len(), 4);
        assert_eq!(back.stats().len(), o.obs.len());
        // A state made for other observations is refused.
        let (mut o2, _) = tiny();
        o2.obs.pop();
        *o2.offsets.last_mut().unwrap() -= 1;
        assert!(step(&mut back, &o2, &opts, &Silent).is_err());
        // So are impossible settings.
        let bad = LayeredFitOptions { samples: 1, ..opts };
        assert!(start(&o, &init, &bad, &Silent).is_err());
    }

    #[test]
    fn the_thickness_ratio_prior_moves_only_the_ratio() {
        // A 3×1 strip: the total thickness varies, the ratio is constant, so the ratio's
        // TV is (nearly, its smoothing) zero; then one texel's ratio is off.
        let texel = |tf: f64, tb: f64| [[0.5; 3], [0.7; 3], [tf; 3], [tb; 3]];
        let texels = [0u32, 1, 2];
        let run = |tex: &[TexelParams]| {
            let (mut ga, mut gt) = (vec![0.0; 18], vec![0.0; 18]);
            let tv = tv_terms(
                3,
                1,
                &texels,
                tex,
                (&[], &[]),
                TvLambdas {
                    albedo: 0.0,
                    thickness: 0.0,
                    split: 1.0,
                },
                &mut ga,
                &mut gt,
            );
            (tv, ga, gt)
        };
        let (tv, ga, gt) = run(&[texel(1.0, 2.0), texel(3.0, 6.0), texel(0.5, 1.0)]);
        assert!(tv.abs() < 1e-2, "{tv}");
        assert!(ga.iter().chain(&gt).all(|g| g.abs() < 1e-6));
        let (tv, ga, gt) = run(&[texel(1.0, 2.0), texel(6.0, 3.0), texel(0.5, 1.0)]);
        assert!(tv > 1.0, "{tv}");
        assert!(ga.iter().all(|&g| g == 0.0)); // the albedos are not touched
        for k in 0..3 {
            for c in 0..3 {
                let (f, b) = (gt[6 * k + c], gt[6 * k + 3 + c]);
                assert!((f + b).abs() < 1e-12, "the total moves: {f} {b}");
            }
        }
        // Descending it lowers the middle texel's ratio (τ_f / τ_b = 2, the others ½).
        assert!(gt[6] > 0.0 && gt[9] < 0.0, "{gt:?}");
    }

    #[test]
    fn the_coarse_level_moves_each_block_together_down_its_summed_gradient() {
        // Free to change the layers' ratio, each block's 12 coordinates follow their own
        // summed gradients; tied (the default), both layers' log thicknesses follow the
        // sum of their two gradients, by the same offset.
        for coarse_split in [true, false] {
            coarse_level_step(coarse_split);
        }
    }

    fn coarse_level_step(coarse_split: bool) {
        // tiny()'s 3 × 2 grid in 2 × 2 blocks: texels 0, 1, 3 in block 0 (4 is not
        // observed), 2 and 5 in block 1. The texels' own rates are 0, so only the coarse
        // level moves them.
        let (o, init) = tiny();
        let opts = LayeredFitOptions {
            iterations: 4,
            variance_samples: 16,
            lr_albedo: 0.0,
            lr_thickness: 0.0,
            fit_globals: false,
            coarse_block: 2,
            lr_coarse: 0.05,
            coarse_split,
            ..Default::default()
        };
        let grid = CoarseGrid::new(&o, 2);
        assert_eq!(grid.blocks, 2);
        assert_eq!(grid.block_of, vec![0, 0, 1, 0, 1]);
        let block_of = &grid.block_of;
        let mut state = start(&o, &init, &opts, &Silent).unwrap();
        let before = (state.theta_albedo.clone(), state.theta_thickness.clone());
        let theta = (
            state.theta_albedo.clone(),
            state.theta_thickness.clone(),
            state.theta_globals.clone(),
        );
        let ev = evaluate(&state, &o, &opts, (&theta.0, &theta.1, &theta.2), 0);
        let sums = grid.sums(&ev.g_albedo, &ev.g_thickness);
        step(&mut state, &o, &opts, &Silent).unwrap();
        let delta = |k: usize, q: usize| {
            if q < 6 {
                state.theta_albedo[6 * k + q] - before.0[6 * k + q]
            } else {
                state.theta_thickness[6 * k + q - 6] - before.1[6 * k + q - 6]
            }
        };
        // The gradient each coordinate's Adam sees.
        let seen = |b: usize, q: usize| match (coarse_split, q) {
            (false, 6..=11) => sums[b][6 + (q - 6) % 3] + sums[b][9 + (q - 6) % 3],
            _ => sums[b][q],
        };
        let mut full = 0;
        for (k, &b) in block_of.iter().enumerate() {
            if !coarse_split {
                for c in 0..3 {
                    let apart = (delta(k, 6 + c) - delta(k, 9 + c)).abs();
                    assert!(apart < 1e-12, "texel {k}: the ratio moved by {apart}");
                }
            }
            for q in 0..12 {
                let g = seen(b, q);
                // Adam's first step is the rate times g / (|g| + ε): the gradient's sign,
                // at the full rate where |g| ≫ ε.
                let d = delta(k, q);
                let first = block_of.iter().position(|&x| x == b).unwrap();
                let apart = (d - delta(first, q)).abs();
                assert!(
                    apart < 1e-12,
                    "texel {k} moved {apart} apart from its block"
                );
                assert!(
                    d * g <= 0.0 && d.abs() <= 0.05 + 1e-12,
                    "texel {k}, {q}: {d} for {g}"
                );
                if g.abs() > 1e-6 {
                    assert!((d.abs() - 0.05).abs() < 1e-9, "texel {k}, {q}: {d} for {g}");
                    full += 1;
                }
            }
        }
        assert!(full >= 30, "only {full} coordinates had a gradient");
        // The step kept its grid for the next; another block size makes it anew.
        assert_eq!(state.coarse_grid.as_ref(), Some(&grid));
        let wider = LayeredFitOptions {
            coarse_block: 3,
            ..opts
        };
        let regrid = CoarseGrid::of(&mut state.coarse_grid, &o, &wider).unwrap();
        assert_eq!((regrid.side, regrid.blocks), (3, 1));
        assert_eq!(regrid.block_of, vec![0; 5]);
        // Off, the same step leaves the textures where they were.
        let off = LayeredFitOptions {
            coarse_block: 0,
            ..opts
        };
        let mut still = start(&o, &init, &off, &Silent).unwrap();
        step(&mut still, &o, &off, &Silent).unwrap();
        assert_eq!(still.theta_albedo, before.0);
        assert_eq!(still.theta_thickness, before.1);
        assert!(CoarseGrid::of(&mut None, &o, &off).is_none());
    }

    #[test]
    fn pooled_rates_hold_then_decay_to_the_same_end_as_the_textures() {
        // 5 steps, the pooled rates held for the first half: factors 1, 1, 1, √0.1, 0.1
        // against the textures' 0.1^(it/4).
        let (o, init) = tiny();
        let opts = LayeredFitOptions {
            iterations: 5,
            variance_samples: 16,
            lr_final: 0.1,
            coarse_block: 2,
            pooled_hold: 0.5,
            ..Default::default()
        };
        let mut state = start(&o, &init, &opts, &Silent).unwrap();
        let pooled = [1.0, 1.0, 1.0, 0.1f64.sqrt(), 0.1];
        for (it, &p) in pooled.iter().enumerate() {
            step(&mut state, &o, &opts, &Silent).unwrap();
            let texture = 0.1f64.powf(it as f64 / 4.0);
            let near = |a: f64, b: f64| (a - b).abs() < 1e-12 * b.max(1e-12);
            assert!(near(
                state.adam_albedo.learning_rate,
                opts.lr_albedo * texture
            ));
            assert!(near(
                state.adam_thickness.learning_rate,
                opts.lr_thickness * texture
            ));
            assert!(
                near(state.adam_globals.learning_rate, opts.lr_globals * p),
                "{it}"
            );
            let coarse = state.adam_coarse.as_ref().map(|a| a.learning_rate);
            assert!(near(coarse.unwrap_or(f64::NAN), opts.lr_coarse * p), "{it}");
        }
        // Without a hold the pooled rates decay as the textures' do.
        let plain = LayeredFitOptions {
            pooled_hold: 0.0,
            ..opts
        };
        assert!((0..5).all(|it| pooled_decay(&plain, it) == lr_decay(&plain, it)));
        for bad in [1.0, -0.1, f64::NAN] {
            let o = LayeredFitOptions {
                pooled_hold: bad,
                ..opts
            };
            assert!(o.check().is_err(), "{bad}");
        }
    }

    #[test]
    fn material_fills_unobserved_texels_from_the_nearest_observed() {
        let (o, init) = tiny();
        let fit = LayeredFit {
            globals: init.globals,
            texels: init.texels.clone(),
            losses: vec![],
        };
        let mut mask = GrayImage::new(3, 2);
        for &t in &o.texels {
            mask.data[t as usize] = 255;
        }
        let plane = ObjectPlane {
            min: [-10.0, -10.0],
            max: [10.0, 10.0],
        };
        let m = fit
            .to_material(
                &o,
                plane,
                &FloatImage::new(3, 2),
                &mask,
                serde_json::Value::Null,
            )
            .unwrap();
        for (k, &t) in o.texels.iter().enumerate() {
            let (i, j) = (t as usize % 3, t as usize / 3);
            let lp = m.layered_at(i, j);
            let want = fit.params(k);
            for c in 0..3 {
                assert!((lp.albedo_front[c] - want.albedo_front[c]).abs() < 1e-6);
                assert!((lp.thickness_back[c] - want.thickness_back[c]).abs() < 1e-5);
            }
            assert_eq!(lp.ior, want.ior);
        }
        // Texel (1, 1) is unobserved: its 4-neighbours are (0, 1), (2, 1), (1, 0); the
        // breadth-first fill gives it the first of them reached.
        let filled = m.layered_at(1, 1);
        assert!(o.texels.len() == 5 && filled.validate().is_ok());
        let candidates =
            [3usize, 5, 1].map(|t| o.texels.iter().position(|&x| x as usize == t).unwrap());
        assert!(candidates
            .iter()
            .any(|&k| fit.texels[k][0][0] as f32 == filled.albedo_front[0] as f32));
        assert!(crate::render::Scene::new(&m).is_ok());
    }

    #[test]
    #[ignore = "timing: run with --ignored --nocapture"]
    fn walk_costs() {
        let p = ChannelParams {
            albedo: [0.6, 0.85],
            thickness: [1.2, 1.3],
            g: [0.3, 0.2],
            roughness: [0.2, 0.45],
            ior: 1.45,
        };
        let cfg = WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        };
        let wi = crate::math::V3::new(0.3, 0.1, 0.948).normalize();
        let n = 200_000;
        for wo in [
            crate::math::V3::new(-0.2, 0.3, 0.933).normalize(),
            crate::math::V3::new(-0.2, 0.3, -0.933).normalize(),
        ] {
            let s0 = Slab::new(&p);
            let t = Instant::now();
            let mut rng = Sampler::new(1, 1);
            let mut acc = 0.0;
            for _ in 0..n {
                acc += walk::sample(&s0, &s0, wi, Query::Point { wo }, cfg, &mut rng)[0];
            }
            let f = t.elapsed().as_secs_f64() / n as f64 * 1e6;
            let st = Slab::new(&<TexDual as Parts>::seed(&p));
            let t = Instant::now();
            let mut acc2 = TexDual::cst(0.0);
            for _ in 0..n {
                acc2 += walk::sample(&st, &s0, wi, Query::Point { wo }, cfg, &mut rng)[0];
            }
            let td = t.elapsed().as_secs_f64() / n as f64 * 1e6;
            let sf = Slab::new(&p.seeded());
            let t = Instant::now();
            let mut acc3 = Dual::<9>::cst(0.0);
            for _ in 0..n {
                acc3 += walk::sample(&sf, &s0, wi, Query::Point { wo }, cfg, &mut rng)[0];
            }
            let fd = t.elapsed().as_secs_f64() / n as f64 * 1e6;
            eprintln!("wo.z {:.2}: f64 {f:.2} µs, TexDual {td:.2} µs, Dual<9> {fd:.2} µs per path ({acc} {} {})", wo.z, acc2.0.v, acc3.v);
        }
        let m = crate::examples::make("example:leaf", ModelKind::Layered, 256, 3).unwrap();
        let set = m.mask.data.iter().filter(|v| **v >= 128).count();
        eprintln!(
            "256: {}x{} texture, {set} texels in the mask",
            m.width, m.height
        );
    }

    #[test]
    #[ignore = "timing: run with --ignored --nocapture"]
    fn full_size_step_time() {
        // The small synthetic problem's observations tiled to example:leaf's texel count
        // at 256² (21 975 texels in the mask), default options.
        let (small, truth, tg) = synthetic(16, 16);
        let n = 21_975;
        let mut o = Observations {
            width: 233,
            height: 256,
            offsets: vec![0],
            ..Default::default()
        };
        let mut texels = Vec::new();
        for t in 0..n {
            let k = t % small.len();
            o.texels.push(t as u32);
            o.obs.extend_from_slice(small.of(k));
            o.offsets.push(o.obs.len() as u32);
            texels.push(truth[k]);
        }
        let init = LayeredStart {
            globals: tg,
            texels,
        };
        let opts = LayeredFitOptions::default();
        let t0 = Instant::now();
        let mut state = start(&o, &init, &opts, &Silent).unwrap();
        let ts = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let steps = 3;
        for _ in 0..steps {
            step(&mut state, &o, &opts, &Silent).unwrap();
        }
        let per = t1.elapsed().as_secs_f64() / steps as f64;
        eprintln!(
            "{n} texels, {} observations ({:.1} per texel); start (variance table, {} paths) {ts:.1}s; \
             {per:.2}s per iteration ({} obs per texel, {} samples, globals fraction {}), {} threads",
            o.obs.len(),
            o.obs.len() as f64 / n as f64,
            opts.variance_samples,
            opts.obs_per_texel,
            opts.samples,
            opts.globals_fraction,
            std::thread::available_parallelism().map_or(1, |n| n.get())
        );
    }
}
