//! The layered phase split by texture tiles, for workers that share no memory (the
//! browser's Web Workers): each tile holds the state of its own texels, a coordinator
//! holds the globals, and they exchange a few numbers per step.
//!
//! ## Why the split is exact
//! The data loss is `L = N / D`, `N = Σ_texels w r_A r_B`, `D = Σ_texels Σ_o w y²`: both
//! are sums over texels, so each tile computes its texels' partial `N`, `D`, physical
//! texture gradients and the globals' partial physical gradient; the coordinator sums
//! `N`, `D` and the globals' gradient over tiles, steps the globals (Adam), and sends `D`
//! back, with which each tile finishes its texture gradients (`∂/D`) and steps its own
//! textures (Adam is per coordinate, so per-tile Adam states are the whole one's). Random
//! numbers are keyed by the grid index of each texel ([`super::LayeredState::keyed_by_texel`]),
//! so a tile draws what the unsplit fit (keyed likewise) draws for the same texel. The
//! loss scale (the median observed radiance) is the median over all tiles' observations,
//! computed by the coordinator from the tiles' radiances; the TV weight's texel count is
//! the whole fit's.
//!
//! Total variation couples neighbouring texels. Each texel owns the term of its forward
//! differences (`loss::total_variation_owned`); a tile evaluates TV over its texels plus a
//! **one-texel halo** — the current values of the neighbouring tiles' texels that touch it
//! (8-neighbourhood, corners included: the term owned by the texel left of a tile involves
//! the one below it), sent by the coordinator before each step from the tiles' borders
//! after the previous step. The terms a tile owns then see exactly the values the unsplit
//! fit sees, and so do the halo terms that involve its texels: the split step equals the
//! unsplit one up to the order of floating-point sums (tested).
//!
//! ## Protocol (one step)
//! 1. coordinator → every tile: [`TileStep`] (iteration, globals, scale, texel count, halo);
//!    tile → coordinator: [`TilePartial`] ([`TileFit::partial`]);
//! 2. coordinator ([`TileCoordinator::reduce`]): sums, steps the globals, → [`TileApply`];
//!    tile ([`TileFit::apply`]): steps its textures, → its border for the next halo.

use super::{
    check_sizes, coarse_offsets, globals_gradient, globals_of, globals_step, is_outlier_step,
    layered_params, measure_stats, predict_obs, start_with, texel_terms, texels_of,
    texture_gradients, texture_step, theta_of_globals, tv_terms, CoarseGrid, LayeredFit,
    LayeredFitOptions, LayeredState, TexelGrad,
};
use crate::bundle::Bundle;
use crate::fit::adam::Adam;
use crate::fit::albedo_init::TexelParams;
use crate::fit::albedo_init::{albedo_mapping, InitOptions, LayeredGlobals, LayeredStart};
use crate::fit::basic::{BasicFitOptions, BasicGlobals};
use crate::fit::loss::{median_radiance, LossKind};
use crate::fit::obs::{gather, GatherOptions, Observations, TexelRect};
use crate::fit::start::{candidate_fits, lowest, plain_error_sums, ErrorSums, StartOptions};
use crate::fit::{check_cancel, pipeline, FitError, Monitor};
use crate::layered::walk::{Estimator, WalkConfig};
use crate::material::{Material, ModelKind};
use serde::{Deserialize, Serialize};

/// Texels of other tiles: grid indices and their 12 unconstrained coordinates (albedo
/// logits front RGB, back RGB, then log thicknesses front RGB, back RGB).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Halo {
    pub texels: Vec<u32>,
    pub theta: Vec<[f64; 12]>,
}

/// What the coordinator sends every tile before a step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TileStep {
    pub iteration: usize,
    pub theta_globals: Vec<f64>,
    /// The loss's brightness scale over all tiles.
    pub scale: f64,
    /// Observed texels over all tiles (the TV weight).
    pub total_texels: usize,
    /// The data loss's recent level over all tiles ([`super::loss_level`]; the thickness
    /// TV's weight). Absent from older requests: 0.
    #[serde(default)]
    pub loss_level: f64,
    pub halo: Halo,
}

/// A tile's share of a step.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TilePartial {
    pub iteration: usize,
    /// `Σ w r_A r_B` over the tile's texels.
    pub loss: f64,
    /// `Σ w y²` over the tile's texels.
    pub norm: f64,
    /// The globals' physical gradient of `N` (not yet divided by `D`).
    pub glob: [f64; 5],
    /// The TV terms the tile owns.
    pub tv: f64,
    /// The coarse level ([`LayeredFitOptions::coarse_block`]): its number of blocks over
    /// the whole grid (0: off), and per block the tile's texels touch, its texels' summed
    /// unconstrained gradients, the data's part not yet divided by `D`.
    #[serde(default)]
    pub coarse_blocks: usize,
    #[serde(default)]
    pub coarse: Vec<CoarsePartial>,
}

/// A tile's sums for one block of the coarse level (12 unconstrained coordinates each:
/// albedo logits front RGB, back RGB, then log thicknesses).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoarsePartial {
    pub block: u32,
    /// The data term's gradient summed over the block's texels in the tile, times `D`.
    pub data: [f64; 12],
    /// The TV terms' gradient, likewise.
    pub tv: [f64; 12],
}

/// What the coordinator sends back once it has every partial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TileApply {
    pub iteration: usize,
    /// `D`, summed over tiles.
    pub norm: f64,
    /// The step's relative data loss `N / D` (recorded by the tiles too).
    pub loss: f64,
    /// The coarse level's offsets `(block, 12 offsets)` of every block any tile touches
    /// (empty: the level is off), added to each texel of the block after its own step.
    #[serde(default)]
    pub coarse: Vec<(u32, [f64; 12])>,
    /// The step is an outlier and not applied ([`super::is_outlier_step`]): the tiles
    /// only record it. Absent from older answers: applied.
    #[serde(default)]
    pub skip: bool,
}

/// The gradient of a step between [`TileFit::partial`] and [`TileFit::apply`].
#[derive(Clone, Debug)]
struct Pending {
    iteration: usize,
    out: Vec<TexelGrad>,
    tex: Vec<TexelParams>,
    tv_albedo: Vec<f64>,
    tv_thickness: Vec<f64>,
}

/// One tile's part of a layered fit (serde: its checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TileFit {
    pub rect: TexelRect,
    pub state: LayeredState,
    #[serde(skip)]
    pending: Option<Pending>,
}

fn theta12(state: &LayeredState, k: usize) -> [f64; 12] {
    let mut t = [0.0; 12];
    t[..6].copy_from_slice(&state.theta_albedo[6 * k..6 * k + 6]);
    t[6..].copy_from_slice(&state.theta_thickness[6 * k..6 * k + 6]);
    t
}

impl TileFit {
    /// A tile's state at `init` (per texel of `obs`, the tile's observations).
    pub fn start(
        obs: &Observations,
        rect: TexelRect,
        init: &LayeredStart,
        opts: &LayeredFitOptions,
        monitor: &dyn Monitor,
    ) -> Result<Self, FitError> {
        if let Some(&t) = obs
            .texels
            .iter()
            .find(|&&t| !rect.contains(t as usize % obs.width, t as usize / obs.width))
        {
            return Err(FitError::Invalid(format!(
                "tile {rect:?}: observed texel {t} lies outside it"
            )));
        }
        Ok(Self {
            rect,
            state: start_with(obs, init, opts, true, monitor)?,
            pending: None,
        })
    }

    /// The tile's observed radiances (all channels), for the coordinator's scale.
    pub fn radiances(obs: &Observations) -> Vec<f32> {
        obs.obs.iter().flat_map(|o| o.radiance).collect()
    }

    /// Step 1: the tile's share of step `req.iteration`.
    pub fn partial(
        &mut self,
        obs: &Observations,
        opts: &LayeredFitOptions,
        req: &TileStep,
        monitor: &dyn Monitor,
    ) -> Result<TilePartial, FitError> {
        check_cancel(monitor)?;
        opts.check()?;
        let st = &mut self.state;
        check_sizes(st, obs)?;
        if req.iteration != st.iteration {
            return Err(FitError::Invalid(format!(
                "tile {:?} is at iteration {}, asked for {}",
                self.rect, st.iteration, req.iteration
            )));
        }
        if req.theta_globals.len() != 5 || req.halo.texels.len() != req.halo.theta.len() {
            return Err(FitError::Invalid("malformed tile step request".into()));
        }
        if let Some(&t) = req
            .halo
            .texels
            .iter()
            .find(|&&t| t as usize >= obs.width * obs.height)
        {
            return Err(FitError::Invalid(format!(
                "halo texel {t} outside the texture"
            )));
        }
        st.theta_globals.clone_from(&req.theta_globals);
        st.scale = req.scale;
        if st.stats.len() != obs.obs.len() {
            st.stats = measure_stats(st, obs, opts, monitor)?;
        }
        let theta = (
            st.theta_albedo.clone(),
            st.theta_thickness.clone(),
            st.theta_globals.clone(),
        );
        let (out, tex, _) =
            texel_terms(st, obs, opts, (&theta.0, &theta.1, &theta.2), st.iteration);
        let mut p = TilePartial {
            iteration: st.iteration,
            ..Default::default()
        };
        for t in &out {
            p.loss += t.loss;
            p.norm += t.norm;
            for (a, b) in p.glob.iter_mut().zip(t.glob) {
                *a += b;
            }
        }
        let n = out.len();
        let (mut ga, mut gt) = (vec![0.0; 6 * n], vec![0.0; 6 * n]);
        if let Some(lambdas) = opts.tv_lambdas(req.total_texels, req.loss_level) {
            let a: Vec<f64> = req
                .halo
                .theta
                .iter()
                .flat_map(|t| t[..6].to_vec())
                .collect();
            let b: Vec<f64> = req
                .halo
                .theta
                .iter()
                .flat_map(|t| t[6..].to_vec())
                .collect();
            let halo_tex = texels_of(&a, &b);
            p.tv = tv_terms(
                obs.width,
                obs.height,
                &obs.texels,
                &tex,
                (&req.halo.texels, &halo_tex),
                lambdas,
                &mut ga,
                &mut gt,
            );
        }
        if let Some(grid) = CoarseGrid::of(&mut st.coarse_grid, obs, opts) {
            let (data_a, data_t) = texture_gradients(&out, &tex, 1.0);
            let data = grid.sums(&data_a, &data_t);
            let tv = grid.sums(&ga, &gt);
            let mut touched = grid.block_of.clone();
            touched.sort_unstable();
            touched.dedup();
            p.coarse_blocks = grid.blocks;
            p.coarse = touched
                .into_iter()
                .filter_map(|b| {
                    Some(CoarsePartial {
                        block: b as u32,
                        data: *data.get(b)?,
                        tv: *tv.get(b)?,
                    })
                })
                .collect();
        }
        self.pending = Some(Pending {
            iteration: st.iteration,
            out,
            tex,
            tv_albedo: ga,
            tv_thickness: gt,
        });
        Ok(p)
    }

    /// Step 2: the textures' Adam step with the summed normaliser; returns the tile's
    /// border (for the neighbours' halos).
    pub fn apply(
        &mut self,
        obs: &Observations,
        opts: &LayeredFitOptions,
        a: &TileApply,
    ) -> Result<Halo, FitError> {
        check_sizes(&self.state, obs)?;
        let p = match self.pending.take() {
            Some(p) if p.iteration == a.iteration && a.iteration == self.state.iteration => p,
            _ => {
                return Err(FitError::Invalid(format!(
                    "tile {:?}: no evaluated step {} to apply",
                    self.rect, a.iteration
                )))
            }
        };
        if a.skip {
            self.state.skipped.push(a.iteration);
        } else {
            self.step_textures(obs, opts, a, p);
        }
        self.state.iteration += 1;
        self.state.losses.push(a.loss);
        Ok(self.border(obs))
    }

    /// The textures' step of [`TileFit::apply`] from the tile's evaluated step `p`.
    fn step_textures(
        &mut self,
        obs: &Observations,
        opts: &LayeredFitOptions,
        a: &TileApply,
        p: Pending,
    ) {
        let norm = a.norm.max(1e-300);
        let (mut ga, mut gt) = texture_gradients(&p.out, &p.tex, norm);
        for (x, y) in ga.iter_mut().zip(&p.tv_albedo) {
            *x += y;
        }
        for (x, y) in gt.iter_mut().zip(&p.tv_thickness) {
            *x += y;
        }
        let updates = p.out.into_iter().map(|t| t.updates).collect();
        let coarse = CoarseGrid::of(&mut self.state.coarse_grid, obs, opts).map(|grid| {
            let mut offsets = vec![[0.0; 12]; grid.blocks];
            for (b, o) in &a.coarse {
                if let Some(x) = offsets.get_mut(*b as usize) {
                    *x = *o;
                }
            }
            offsets
        });
        texture_step(
            &mut self.state,
            obs,
            opts,
            &ga,
            &gt,
            updates,
            coarse.as_deref(),
        );
    }

    /// The tile's texels on its rectangle's edge, which neighbouring tiles' halos need.
    pub fn border(&self, obs: &Observations) -> Halo {
        let r = self.rect;
        let mut h = Halo::default();
        for (k, &t) in obs.texels.iter().enumerate() {
            let (i, j) = (t as usize % obs.width, t as usize / obs.width);
            if i == r.x0 || i + 1 == r.x1 || j == r.y0 || j + 1 == r.y1 {
                h.texels.push(t);
                h.theta.push(theta12(&self.state, k));
            }
        }
        h
    }

    /// The tile's fit so far (its texels, in `obs.texels` order; the globals last sent).
    pub fn fit(&self) -> LayeredFit {
        self.state.fit()
    }
}

/// The halo of tile `rect` on a `width`-wide grid: the border texels of other tiles in
/// the one-texel ring around it.
pub fn halo_for(rect: TexelRect, width: usize, borders: &[Halo]) -> Halo {
    let mut h = Halo::default();
    for b in borders {
        for (&t, th) in b.texels.iter().zip(&b.theta) {
            let (i, j) = (t as usize % width, t as usize / width);
            let ring = i + 1 >= rect.x0 && i <= rect.x1 && j + 1 >= rect.y0 && j <= rect.y1;
            if ring && !rect.contains(i, j) {
                h.texels.push(t);
                h.theta.push(*th);
            }
        }
    }
    h
}

/// The coordinator's state: the globals and their Adam, the step count and the losses
/// (serde: its checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TileCoordinator {
    pub iteration: usize,
    pub theta_globals: Vec<f64>,
    adam_globals: Adam,
    /// Relative data loss before each step.
    pub losses: Vec<f64>,
    /// Data loss plus TV before each step.
    pub objective: Vec<f64>,
    pub scale: f64,
    pub total_texels: usize,
    /// Adam of the coarse level's block offsets (made at the first step that uses one).
    #[serde(default)]
    adam_coarse: Option<Adam>,
    /// The globals before each step, beside `losses` (as `LayeredState::globals_path`).
    #[serde(default)]
    pub globals_path: Vec<LayeredGlobals>,
}

impl TileCoordinator {
    /// Starts at `globals`, with the tiles' observed texel count and radiances.
    pub fn new(
        globals: &LayeredGlobals,
        opts: &LayeredFitOptions,
        total_texels: usize,
        radiances: impl Iterator<Item = f32>,
    ) -> Self {
        Self {
            iteration: 0,
            theta_globals: theta_of_globals(globals),
            adam_globals: Adam::new(5, opts.lr_globals),
            losses: Vec::new(),
            objective: Vec::new(),
            scale: median_radiance(radiances),
            total_texels,
            adam_coarse: None,
            globals_path: Vec::new(),
        }
    }

    pub fn globals(&self) -> LayeredGlobals {
        globals_of(&self.theta_globals)
    }

    /// The request of the next step, with the tile's halo.
    pub fn request(&self, halo: Halo) -> TileStep {
        TileStep {
            iteration: self.iteration,
            theta_globals: self.theta_globals.clone(),
            scale: self.scale,
            total_texels: self.total_texels,
            loss_level: super::loss_level(&self.losses),
            halo,
        }
    }

    /// Sums the tiles' partials, steps the globals and returns what every tile applies.
    pub fn reduce(
        &mut self,
        partials: &[TilePartial],
        opts: &LayeredFitOptions,
    ) -> Result<TileApply, FitError> {
        if let Some(p) = partials.iter().find(|p| p.iteration != self.iteration) {
            return Err(FitError::Invalid(format!(
                "a tile answered for iteration {}, the coordinator is at {}",
                p.iteration, self.iteration
            )));
        }
        let norm = partials.iter().map(|p| p.norm).sum::<f64>().max(1e-300);
        let loss = partials.iter().map(|p| p.loss).sum::<f64>() / norm;
        let tv: f64 = partials.iter().map(|p| p.tv).sum();
        let it = self.iteration;
        // As the whole fit's `step`: an outlying step is not applied, only recorded.
        let skip = is_outlier_step(loss, &self.losses, opts.outlier_loss_ratio);
        let before = self.globals();
        let coarse = if skip {
            Vec::new()
        } else {
            self.step_globals(partials, norm, opts, it)?
        };
        self.iteration += 1;
        self.losses.push(loss);
        self.objective.push(loss + tv);
        self.globals_path.push(before);
        Ok(TileApply {
            iteration: it,
            norm,
            loss,
            coarse,
            skip,
        })
    }

    /// Step `it` of the globals and the coarse level from the tiles' partials; the coarse
    /// level's offsets for the tiles.
    fn step_globals(
        &mut self,
        partials: &[TilePartial],
        norm: f64,
        opts: &LayeredFitOptions,
        it: usize,
    ) -> Result<Vec<(u32, [f64; 12])>, FitError> {
        let mut glob = [0.0; 5];
        for p in partials {
            for (a, b) in glob.iter_mut().zip(p.glob) {
                *a += b;
            }
        }
        let g = self.globals();
        let gg = globals_gradient(glob, &g, norm, opts);
        let coarse = self.coarse_step(partials, norm, opts, it)?;
        globals_step(
            &mut self.adam_globals,
            &mut self.theta_globals,
            &gg,
            opts,
            it,
        );
        Ok(coarse)
    }

    /// The coarse level's step from the tiles' block sums (`[]` when it is off): the
    /// whole fit's `coarse_sums` are the tiles' data sums over `D` plus their TV sums.
    fn coarse_step(
        &mut self,
        partials: &[TilePartial],
        norm: f64,
        opts: &LayeredFitOptions,
        it: usize,
    ) -> Result<Vec<(u32, [f64; 12])>, FitError> {
        if !opts.coarse_on() {
            return Ok(Vec::new());
        }
        let blocks = partials.first().map_or(0, |p| p.coarse_blocks);
        if partials.iter().any(|p| p.coarse_blocks != blocks)
            || partials
                .iter()
                .flat_map(|p| &p.coarse)
                .any(|c| c.block as usize >= blocks)
        {
            return Err(FitError::Invalid(
                "the tiles' coarse levels do not agree (their grids or block sizes differ)".into(),
            ));
        }
        let mut g = vec![[0.0; 12]; blocks];
        let mut touched = vec![false; blocks];
        for c in partials.iter().flat_map(|p| &p.coarse) {
            let b = c.block as usize;
            touched[b] = true;
            for ((x, d), t) in g[b].iter_mut().zip(&c.data).zip(&c.tv) {
                *x += d / norm + t;
            }
        }
        let offsets = coarse_offsets(&mut self.adam_coarse, &g, opts, it);
        Ok(offsets
            .into_iter()
            .enumerate()
            .filter(|(b, _)| touched[*b])
            .map(|(b, o)| (b as u32, o))
            .collect())
    }
}

/// A whole fit from its tiles: per tile its observed texels (grid indices) and
/// parameters; returns observations with those texels (ascending, no observations: what
/// [`LayeredFit::to_material`] needs) and the fit.
pub fn assemble(
    width: usize,
    height: usize,
    parts: &[(Vec<u32>, Vec<TexelParams>)],
    globals: LayeredGlobals,
    losses: Vec<f64>,
) -> Result<(Observations, LayeredFit), FitError> {
    let mut all: Vec<(u32, TexelParams)> = Vec::new();
    for (t, p) in parts {
        if t.len() != p.len() {
            return Err(FitError::Invalid(
                "tile texels and parameters differ in length".into(),
            ));
        }
        all.extend(t.iter().copied().zip(p.iter().copied()));
    }
    all.sort_by_key(|(t, _)| *t);
    if all.windows(2).any(|w| w[0].0 == w[1].0)
        || all.iter().any(|(t, _)| *t as usize >= width * height)
    {
        return Err(FitError::Invalid(
            "tiles overlap or lie outside the texture".into(),
        ));
    }
    let obs = Observations {
        width,
        height,
        texels: all.iter().map(|(t, _)| *t).collect(),
        offsets: vec![0; all.len() + 1],
        obs: Vec::new(),
    };
    let fit = LayeredFit {
        globals,
        texels: all.into_iter().map(|(_, p)| p).collect(),
        losses,
    };
    Ok((obs, fit))
}

/// The observations of `obs` whose texel lies inside `rect` (what [`gather`] with that
/// region gives).
pub fn restrict(obs: &Observations, rect: TexelRect) -> Observations {
    let mut o = Observations {
        width: obs.width,
        height: obs.height,
        offsets: vec![0],
        ..Default::default()
    };
    for (k, &t) in obs.texels.iter().enumerate() {
        if rect.contains(t as usize % obs.width, t as usize / obs.width) {
            o.texels.push(t);
            o.obs.extend_from_slice(obs.of(k));
            o.offsets.push(o.obs.len() as u32);
        }
    }
    o
}

/// `n` horizontal bands of the texture with about the same number of mask texels each
/// (a tile per worker; bands keep each tile's halo to two rows).
pub fn bands(mask: &crate::image::GrayImage, n: usize) -> Vec<TexelRect> {
    let (w, h) = (mask.width, mask.height);
    let n = n.clamp(1, h.max(1));
    let rows: Vec<usize> = (0..h)
        .map(|j| (0..w).filter(|&i| mask.is_set(i, j)).count())
        .collect();
    let mut cum = vec![0usize; h + 1];
    for (j, r) in rows.iter().enumerate() {
        cum[j + 1] = cum[j] + r;
    }
    let total = cum[h];
    // Band k starts at the first row where the rows above hold k/n of the mask, at least a
    // row after the band before it and leaving a row for every band after it.
    let mut starts = vec![0usize];
    for k in 1..n {
        let first = (1..h).find(|&r| cum[r] * n >= k * total).unwrap_or(h - 1);
        starts.push(first.max(starts[k - 1] + 1).min(h - (n - k)));
    }
    starts.push(h);
    starts
        .windows(2)
        .map(|s| TexelRect {
            x0: 0,
            y0: s[0],
            x1: w,
            y1: s[1],
        })
        .collect()
}

/// Relative RMSE of held-out observations with the fitted parameters: sums
/// `Σ (p − y)², Σ y²` over the channels of every held-out observation of a texel the fit
/// holds (`p = ¼ Σ_q F_q E_q` the prediction), and the count of observations used;
/// `√(num/den)` is the relative RMSE. The held-out score in texture space: the same
/// observations as the fit's, from the captures it never used. `p` is estimated without
/// bias *in the square* as the fit's loss is: two independent estimates `p̂_A`, `p̂_B` of
/// `samples` paths per quarter each ([`super::predict_obs`]) give `(p̂_A − y)(p̂_B − y)`,
/// whose mean is `(p − y)²` (the square of one estimate would
/// add its Monte Carlo variance, which at a few paths dominates near specular views).
pub fn holdout_sums(
    train: &Observations,
    fit: &LayeredFit,
    holdout: &Observations,
    samples: u64,
    seed: u64,
) -> (f64, f64, usize) {
    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces: 32,
    };
    let (mut num, mut den, mut n) = (0.0, 0.0, 0);
    for (k, &t) in holdout.texels.iter().enumerate() {
        let Ok(q) = train.texels.binary_search(&t) else {
            continue;
        };
        let Some(tp) = fit.texels.get(q) else {
            continue;
        };
        let p = layered_params(tp, &fit.globals);
        for (m, o) in holdout.of(k).iter().enumerate() {
            let stream = (u64::from(t) << 17) | ((m as u64) << 1);
            let fa = predict_obs(&p, o, cfg, samples, seed, stream);
            let fb = predict_obs(&p, o, cfg, samples, seed, stream | 1);
            for c in 0..3 {
                let y = f64::from(o.radiance[c]);
                num += (fa[c] - y) * (fb[c] - y);
                den += y * y;
            }
            n += 1;
        }
    }
    (num.max(0.0), den, n)
}

/// A tile of a refinement from a fitted material (`lamina fit`'s layered phase on the
/// material's shape): the tile's training and held-out observations and its state, begun
/// ([`PreparedTile::begin`]) at the start the coordinator chose among [`tile_starts`] (as
/// `lamina fit` chooses).
pub struct MaterialTile {
    pub train: Observations,
    pub holdout: Observations,
    pub fit: TileFit,
    /// The starting globals (the coordinator's start).
    pub globals: LayeredGlobals,
}

/// The observations of a tile: training captures and held-out ones.
pub fn tile_observations(
    bundle: &Bundle,
    material: &Material,
    rect: TexelRect,
    monitor: &dyn Monitor,
) -> Result<(Observations, Observations), FitError> {
    if bundle.manifest.object_plane != material.object_plane {
        return Err(FitError::Invalid(
            "the material's object_plane differs from the bundle's: not a fit of this bundle"
                .into(),
        ));
    }
    let opts = GatherOptions {
        region: Some(rect),
        ..Default::default()
    };
    let train = pipeline::training_captures(bundle);
    if train.is_empty() {
        return Err(FitError::Invalid(
            "every capture is held out: nothing to fit".into(),
        ));
    }
    let held: Vec<usize> = (0..bundle.manifest.captures.len())
        .filter(|&k| bundle.manifest.captures[k].holdout)
        .collect();
    let t = gather(
        bundle,
        &material.height_mm,
        &material.mask,
        &train,
        &opts,
        monitor,
    )?;
    let h = gather(
        bundle,
        &material.height_mm,
        &material.mask,
        &held,
        &opts,
        monitor,
    )?;
    Ok((t, h))
}

/// The globals a basic material offers as alternative layered starts besides its own
/// ([`crate::fit::start`]): the geometry phase's coarse globals, from the fit record
/// `lamina fit` writes (none in a material without one).
pub fn recorded_alternatives(material: &Material) -> Vec<BasicGlobals> {
    let phases = material.fit.get("phases").and_then(|p| p.as_array());
    phases
        .into_iter()
        .flatten()
        .filter(|p| p.get("phase").and_then(|v| v.as_str()) == Some("geometry"))
        .filter_map(|p| p.get("coarse_globals"))
        .filter_map(|g| serde_json::from_value::<BasicGlobals>(g.clone()).ok())
        .collect()
}

/// One candidate start of a split fit and its score's sums over a tile: the tiles' sums
/// add up to the whole's ([`ErrorSums`]), and the coordinator starts every tile from the
/// candidate with the lowest total ([`crate::fit::start::lowest`]), as `lamina fit` does.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartScore {
    pub globals: BasicGlobals,
    pub sums: ErrorSums,
}

/// A tile's candidate starts: for a basic material the albedo mappings of its own globals
/// and of the basic model re-solved at [`recorded_alternatives`]
/// ([`crate::fit::start::candidate_fits`]) with their scores; for a layered one its own
/// parameters alone (nothing to choose, no scores).
pub struct TileStarts {
    pub starts: Vec<LayeredStart>,
    pub scores: Vec<StartScore>,
}

/// Every candidate start of `material` over the tile's observations `obs`, scored; the
/// albedos re-solved under `loss`, the fit's, as `lamina fit` does.
pub fn tile_starts(
    material: &Material,
    obs: &Observations,
    loss: LossKind,
    init: &InitOptions,
    opts: &StartOptions,
    monitor: &dyn Monitor,
) -> Result<TileStarts, FitError> {
    if material.model == ModelKind::Layered {
        let f = pipeline::layered_fit_of(material, obs)?;
        return Ok(TileStarts {
            starts: vec![LayeredStart {
                globals: f.globals,
                texels: f.texels,
            }],
            scores: Vec::new(),
        });
    }
    let basic_opts = BasicFitOptions {
        loss,
        ..Default::default()
    };
    let own = pipeline::basic_fit_of(material, obs)?;
    let fits = candidate_fits(
        obs,
        &own,
        &recorded_alternatives(material),
        &basic_opts,
        monitor,
    )?;
    let (mut starts, mut scores) = (Vec::new(), Vec::new());
    for bf in fits {
        let start = albedo_mapping(&bf, init, monitor)?;
        scores.push(StartScore {
            globals: bf.globals,
            sums: plain_error_sums(&start, obs, opts, monitor)?,
        });
        starts.push(start);
    }
    Ok(TileStarts { starts, scores })
}

/// A tile gathered and its candidate starts scored, not yet begun: what every worker of a
/// split fit does before the coordinator picks the start over all tiles
/// ([`summed_start`]).
pub struct PreparedTile {
    pub train: Observations,
    pub holdout: Observations,
    pub rect: TexelRect,
    pub starts: TileStarts,
}

impl PreparedTile {
    /// Gathers the tile `rect` of `bundle` on `material`'s shape ([`tile_observations`])
    /// and maps and scores its candidate starts ([`tile_starts`] at the default mapping
    /// and scoring settings, as `lamina fit`; the albedos re-solved under `loss`).
    pub fn new(
        bundle: &Bundle,
        material: &Material,
        rect: TexelRect,
        loss: LossKind,
        monitor: &dyn Monitor,
    ) -> Result<Self, FitError> {
        let (train, holdout) = tile_observations(bundle, material, rect, monitor)?;
        let starts = tile_starts(
            material,
            &train,
            loss,
            &InitOptions::default(),
            &StartOptions::default(),
            monitor,
        )?;
        Ok(Self {
            train,
            holdout,
            rect,
            starts,
        })
    }

    /// Whether `candidate` names one of the tile's starts (the error names the count).
    pub fn check_candidate(&self, candidate: usize) -> Result<(), FitError> {
        let n = self.starts.starts.len();
        if candidate < n {
            Ok(())
        } else {
            Err(FitError::Invalid(format!(
                "candidate {candidate} of {n} (the candidates are 0 to {})",
                n.saturating_sub(1)
            )))
        }
    }

    /// Starts the tile's state at candidate `candidate` (the coordinator's choice).
    pub fn begin(
        self,
        candidate: usize,
        opts: &LayeredFitOptions,
        monitor: &dyn Monitor,
    ) -> Result<MaterialTile, FitError> {
        self.check_candidate(candidate)?;
        let start = &self.starts.starts[candidate];
        let fit = TileFit::start(&self.train, self.rect, start, opts, monitor)?;
        Ok(MaterialTile {
            train: self.train,
            holdout: self.holdout,
            fit,
            globals: start.globals,
        })
    }
}

/// The start every tile of a split fit takes ([`summed_start`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SummedStart {
    /// The candidate (0 when there are none: a layered material starts from itself).
    pub chosen: usize,
    /// Per candidate, the relative error of its sums over every tile.
    pub relative_errors: Vec<Option<f64>>,
    pub globals: Vec<BasicGlobals>,
}

/// Sums each candidate's scores over the tiles (`per_tile`: every tile's
/// [`TileStarts::scores`]) and picks the lowest total ([`crate::fit::start::lowest`], the
/// rule `lamina fit` applies to the whole).
pub fn summed_start(per_tile: &[Vec<StartScore>]) -> Result<SummedStart, FitError> {
    let n = per_tile.first().map_or(0, Vec::len);
    if per_tile.iter().any(|t| t.len() != n) {
        return Err(FitError::Invalid(
            "start scores: the tiles offer different numbers of candidates".into(),
        ));
    }
    let mut total = vec![ErrorSums::default(); n];
    for t in per_tile {
        for (a, s) in total.iter_mut().zip(t) {
            *a = *a + s.sums;
        }
    }
    let relative_errors: Vec<Option<f64>> = total.iter().map(ErrorSums::relative_error).collect();
    let chosen = if n == 0 {
        0
    } else {
        lowest(&relative_errors).ok_or_else(|| {
            FitError::Invalid("start scores: no candidate has a finite score".into())
        })?
    };
    Ok(SummedStart {
        chosen,
        relative_errors,
        globals: per_tile
            .first()
            .map_or(Vec::new(), |t| t.iter().map(|s| s.globals).collect()),
    })
}

impl MaterialTile {
    /// Gathers the tile's observations again and takes up a checkpointed state.
    pub fn resume(
        bundle: &Bundle,
        material: &Material,
        fit: TileFit,
        monitor: &dyn Monitor,
    ) -> Result<Self, FitError> {
        let (train, holdout) = tile_observations(bundle, material, fit.rect, monitor)?;
        check_sizes(&fit.state, &train)?;
        let globals = fit.state.globals();
        Ok(Self {
            train,
            holdout,
            fit,
            globals,
        })
    }

    /// Held-out sums of the tile at its current parameters ([`holdout_sums`]).
    pub fn holdout(&self, samples: u64, seed: u64) -> (f64, f64, usize) {
        holdout_sums(&self.train, &self.fit.fit(), &self.holdout, samples, seed)
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::synthetic;
    use super::super::{start_with, step};
    use super::*;
    use crate::fit::Silent;
    use crate::image::GrayImage;

    fn mask_of(o: &Observations) -> GrayImage {
        let mut m = GrayImage::new(o.width, o.height);
        for &t in &o.texels {
            m.data[t as usize] = 255;
        }
        m
    }

    #[test]
    fn a_fit_split_into_tiles_takes_the_unsplit_steps() {
        let (o, truth, tg) = synthetic(16, 64);
        // A start away from the truth, so that the steps move everything.
        let init = LayeredStart {
            globals: LayeredGlobals {
                roughness_front: tg.roughness_front * 1.3,
                ior: tg.ior + 0.1,
                ..tg
            },
            texels: truth
                .iter()
                .enumerate()
                .map(|(k, t)| {
                    let mut u = *t;
                    u[0][k % 3] *= 0.8;
                    u[3][(k + 1) % 3] *= 1.5;
                    u
                })
                .collect(),
        };
        let opts = LayeredFitOptions {
            iterations: 4,
            tv_weight: 0.5,
            thickness_tv_weight: 0.3,
            split_tv_weight: 0.5,
            globals_fraction: 0.5,
            variance_samples: 4,
            // 4 × 4 blocks, which the three bands cut across.
            coarse_block: 4,
            lr_coarse: 0.05,
            ..Default::default()
        };
        let steps = 4;
        // A first loss far below the next makes step 1 an outlier in both (not applied;
        // `outlier_loss_ratio`); steps 2 and 3 then have a loss level for the thickness TV.
        let outlier_history = 1e-12;
        let mut whole = start_with(&o, &init, &opts, true, &Silent).unwrap();
        for s in 0..steps {
            step(&mut whole, &o, &opts, &Silent).unwrap();
            if s == 0 {
                whole.losses[0] = outlier_history;
            }
        }
        assert_eq!(whole.skipped, [1]);
        let rects = bands(&mask_of(&o), 3);
        assert_eq!(rects.len(), 3);
        let tile_of = |r: TexelRect| {
            let to = restrict(&o, r);
            let sub = LayeredStart {
                globals: init.globals,
                texels: to
                    .texels
                    .iter()
                    .map(|t| init.texels[o.texels.binary_search(t).unwrap()])
                    .collect(),
            };
            let f = TileFit::start(&to, r, &sub, &opts, &Silent).unwrap();
            (to, f)
        };
        let mut tiles: Vec<(Observations, TileFit)> = rects.iter().map(|&r| tile_of(r)).collect();
        assert!(tiles.iter().all(|(to, _)| to.len() > 10));
        assert_eq!(tiles.iter().map(|(to, _)| to.len()).sum::<usize>(), o.len());
        let radiances: Vec<f32> = tiles
            .iter()
            .flat_map(|(to, _)| TileFit::radiances(to))
            .collect();
        let mut coord = TileCoordinator::new(&init.globals, &opts, o.len(), radiances.into_iter());
        assert_eq!(coord.scale, whole.scale);
        let mut borders: Vec<Halo> = tiles.iter().map(|(to, f)| f.border(to)).collect();
        for s in 0..steps {
            let partials: Vec<TilePartial> = tiles
                .iter_mut()
                .zip(&rects)
                .map(|((to, f), r)| {
                    let req = coord.request(halo_for(*r, o.width, &borders));
                    f.partial(to, &opts, &req, &Silent).unwrap()
                })
                .collect();
            let apply = coord.reduce(&partials, &opts).unwrap();
            assert_eq!(apply.skip, s == 1);
            borders = tiles
                .iter_mut()
                .map(|(to, f)| f.apply(to, &opts, &apply).unwrap())
                .collect();
            if s == 0 {
                coord.losses[0] = outlier_history;
            }
        }
        // The same losses and parameters, up to the order of floating-point sums.
        let close = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs())),
                "{what}: split {a} vs whole {b}"
            )
        };
        for (a, b) in coord.losses.iter().zip(&whole.losses) {
            close(*a, *b, "loss");
        }
        assert_eq!(coord.losses.len(), steps);
        for (a, b) in coord.theta_globals.iter().zip(&whole.theta_globals) {
            close(*a, *b, "global");
        }
        // The globals' paths too: one entry per step, each where that step started.
        assert_eq!(coord.globals_path.len(), steps);
        assert_eq!(whole.globals_path.len(), steps);
        for (a, b) in coord.globals_path.iter().zip(&whole.globals_path) {
            for (x, y) in a.to_array().iter().zip(b.to_array()) {
                close(*x, y, "globals' path");
            }
        }
        let mut moved = 0.0f64;
        for (to, f) in &tiles {
            assert_eq!(f.state.iteration, steps);
            assert_eq!(f.state.skipped, [1]);
            for (k, t) in to.texels.iter().enumerate() {
                let q = o.texels.binary_search(t).unwrap();
                for c in 0..6 {
                    close(
                        f.state.theta_albedo[6 * k + c],
                        whole.theta_albedo[6 * q + c],
                        "albedo",
                    );
                    close(
                        f.state.theta_thickness[6 * k + c],
                        whole.theta_thickness[6 * q + c],
                        "thickness",
                    );
                }
            }
        }
        let w0 = start_with(&o, &init, &opts, true, &Silent).unwrap();
        for (a, b) in whole.theta_albedo.iter().zip(&w0.theta_albedo) {
            moved = moved.max((a - b).abs());
        }
        assert!(moved > 1e-3, "the steps moved the albedos by {moved}");
        // TV's coupling matters here: without its halo a tile's TV differs.
        let fresh: Vec<(Observations, TileFit)> = rects.iter().map(|&r| tile_of(r)).collect();
        let b: Vec<Halo> = fresh.iter().map(|(to, f)| f.border(to)).collect();
        let (to, f) = &fresh[1];
        let c0 = TileCoordinator::new(
            &init.globals,
            &opts,
            o.len(),
            o.obs.iter().flat_map(|x| x.radiance),
        );
        let with = f
            .clone()
            .partial(
                to,
                &opts,
                &c0.request(halo_for(rects[1], o.width, &b)),
                &Silent,
            )
            .unwrap();
        let without = f
            .clone()
            .partial(to, &opts, &c0.request(Halo::default()), &Silent)
            .unwrap();
        assert!(with.tv > without.tv, "{} vs {}", with.tv, without.tv);
        assert_eq!(with.loss, without.loss);
    }

    #[test]
    fn the_held_out_score_is_unbiased_in_the_square() {
        // Targets rendered from the truth with many paths: at the truth the score is near
        // zero whatever the paths per estimate (the square of one noisy estimate would
        // report its Monte Carlo noise instead); away from it, clearly larger.
        let (o, truth, tg) = synthetic(16, 512);
        let at = |texels: Vec<TexelParams>| {
            let fit = LayeredFit {
                globals: tg,
                texels,
                losses: vec![],
            };
            let (num, den, n) = holdout_sums(&o, &fit, &o, 4, 3);
            assert_eq!(n, o.obs.len());
            (num / den).sqrt()
        };
        let exact = at(truth.clone());
        let off = at(truth
            .iter()
            .map(|t| {
                let mut u = *t;
                u[0] = u[0].map(|a| a * 0.85);
                u
            })
            .collect());
        // One 4-path estimate squared, for comparison.
        let fit = LayeredFit {
            globals: tg,
            texels: truth.clone(),
            losses: vec![],
        };
        let cfg = WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        };
        let (mut naive, mut den) = (0.0, 0.0);
        for k in 0..o.len() {
            let p = layered_params(&fit.texels[k], &tg);
            for (m, ob) in o.of(k).iter().enumerate() {
                let f = predict_obs(&p, ob, cfg, 1, 5, (k * 1000 + m) as u64);
                for (fc, y) in f.iter().zip(ob.radiance) {
                    let y = f64::from(y);
                    naive += (fc - y).powi(2);
                    den += y * y;
                }
            }
        }
        let naive = (naive / den).sqrt();
        eprintln!(
            "held-out score at the truth {exact}, 15 % off {off}, one estimate squared {naive}"
        );
        assert!(exact < 0.5 * naive, "{exact} vs {naive}");
        assert!(off > 2.0 * exact, "{off} vs {exact}");
    }

    #[test]
    fn gathering_a_region_gives_the_restricted_observations() {
        let p = crate::fit::testkit::problem(ModelKind::Layered, 16, 1);
        let all: Vec<usize> = (0..p.bundle.manifest.captures.len()).collect();
        let g = |region| {
            gather(
                &p.bundle,
                &p.truth.height_mm,
                &p.truth.mask,
                &all,
                &GatherOptions {
                    region,
                    ..Default::default()
                },
                &Silent,
            )
            .unwrap()
        };
        let full = g(None);
        let r = TexelRect {
            x0: 3,
            y0: 5,
            x1: 11,
            y1: 12,
        };
        let part = g(Some(r));
        let want = restrict(&full, r);
        assert!(part.len() > 5 && part.len() < full.len());
        assert_eq!(part.texels, want.texels);
        assert_eq!(part.offsets, want.offsets);
        assert_eq!(part.obs, want.obs);
    }

    #[test]
    fn bands_cover_the_texture_with_balanced_mask_counts() {
        let mut m = GrayImage::new(10, 40);
        for j in 10..40 {
            for i in 0..(j / 4) {
                m.data[j * 10 + i] = 255;
            }
        }
        let b = bands(&m, 4);
        assert_eq!(b.len(), 4);
        assert_eq!(b[0].y0, 0);
        assert_eq!(b[3].y1, 40);
        let counts: Vec<usize> = b
            .iter()
            .map(|r| {
                (r.y0..r.y1)
                    .map(|j| (0..10).filter(|&i| m.is_set(i, j)).count())
                    .sum()
            })
            .collect();
        let total: usize = counts.iter().sum();
        for (w, r) in b.windows(2).zip(&counts) {
            assert_eq!(w[0].y1, w[1].y0);
            assert!(*r * 4 < 2 * total, "{counts:?}");
        }
        assert_eq!(bands(&m, 1).len(), 1);
        assert_eq!(bands(&m, 100).len(), 40);
    }
}
