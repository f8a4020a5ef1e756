//! The fitting pipeline's phases as whole steps (paper Sec. 6): what `lamina fit` runs
//! natively — with files, checkpoints and progress bars around it — and what the browser's
//! workers will run: geometry (initial height from mask edges, then photometric
//! refinement), the basic model, and validation on held-out captures with the image-space
//! renderer as the judge.

use super::albedo_init::LayeredGlobals;
use super::basic::{fit_basic, profile_loss, BasicFit, BasicFitOptions, BasicGlobals};
use super::extrapolate::continue_border;
use super::geometry::init::{edge_images, initial_geometry, InitOptions, InitialGeometry};
use super::layered::LayeredFit;
use super::obs::{gather, GatherOptions, Observations};
use super::refine::{refine_height, RefineOptions, RefineResult, Stage};
use super::{check_cancel, FitError, Monitor};
use crate::bundle::{Bundle, ObjectPlane};
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::material::{Material, ModelKind};
use crate::render::{RenderError, RenderOptions, Scene};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize};

/// Captures a fit may use: all but the held-out ones.
pub fn training_captures(bundle: &Bundle) -> Vec<usize> {
    (0..bundle.manifest.captures.len())
        .filter(|&k| !bundle.manifest.captures[k].holdout)
        .collect()
}

/// Of `captures`, those whose camera and light are on the same side of the sheet:
/// reflection. Captures naming an unknown camera or light, and indices past the
/// manifest's captures, are left out.
pub fn reflection_captures(bundle: &Bundle, captures: &[usize]) -> Vec<usize> {
    let m = &bundle.manifest;
    captures
        .iter()
        .copied()
        .filter(|&k| {
            let Some(c) = m.captures.get(k) else {
                return false;
            };
            match (m.camera(&c.camera), m.light(&c.light)) {
                (Some(cam), Some(light)) => cam.side == light.side,
                _ => false,
            }
        })
        .collect()
}

/// Texture size for `resolution` texels along y of `plane`, square texels.
pub fn texture_size(plane: &ObjectPlane, resolution: usize) -> (usize, usize) {
    let ex = plane.max[0] - plane.min[0];
    let ey = plane.max[1] - plane.min[1];
    let w = ((resolution as f64) * ex / ey).round().max(1.0) as usize;
    (w, resolution.max(1))
}

/// What the geometry phase found.
#[derive(Clone, Debug)]
pub struct GeometryResult {
    pub initial: InitialGeometry,
    pub height_mm: FloatImage,
    pub mask: GrayImage,
    /// The coarse basic globals the refinement used (fitted on the initial shape).
    pub globals: BasicGlobals,
    /// The refinement's losses (the chosen candidate's).
    pub losses: Vec<f64>,
    /// Per candidate anchor weight: the weight and the full-resolution profile loss of
    /// its shape after every refinement stage but the last (the selection criterion);
    /// the lowest went on to the last stage.
    pub candidates: Vec<(f64, f64)>,
    /// The chosen anchor weight.
    pub anchor_weight: f64,
    /// The detail stage's outcome, where one ran ([`GeometryOptions::detail`]).
    pub detail: Option<DetailOutcome>,
}

/// What the geometry phase's detail stage did: one entry per round run
/// ([`GeometryOptions::detail_rounds`]).
#[derive(Clone, Debug, PartialEq)]
pub struct DetailOutcome {
    pub rounds: Vec<DetailRound>,
}

/// One round of the detail stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetailRound {
    /// Full-resolution profile loss before and after the round.
    pub profile_loss_before: f64,
    pub profile_loss_after: f64,
    /// Whether its shape was kept (its loss was lower; its steps' losses are then
    /// appended to [`GeometryResult::losses`]).
    pub kept: bool,
}

impl DetailOutcome {
    /// Whether any round's shape was kept.
    pub fn kept(&self) -> bool {
        self.rounds.iter().any(|r| r.kept)
    }
}

/// Settings of the geometry phase.
#[derive(Clone, Debug)]
pub struct GeometryOptions {
    pub init: InitOptions,
    pub refine: RefineOptions,
    /// Adam steps of the coarse globals fit before the refinement.
    pub coarse_basic_iterations: usize,
    /// Candidate weights of the refinement's spring to the initial shape
    /// ([`RefineOptions::anchor_weight`]); each is refined through every stage but the
    /// last, and the shape whose full-resolution profile loss (albedos eliminated, coarse
    /// globals) is then lowest goes on to the last stage (the costly full-resolution
    /// one; the choice is made by then: the spring acts on the low frequencies the
    /// coarser stages set).
    /// Textured objects pin their shape photometrically and want none; plain ones (paper)
    /// need it to keep modes the photos hardly see from drifting. Empty: the refinement's
    /// own weight only.
    pub anchor_weights: Vec<f64>,
    /// A last refinement stage at full resolution with little smoothing, run from the
    /// chosen shape (its spring now to that shape, at the chosen weight) and kept only
    /// where it lowers the full-resolution profile loss. A textured object's fine relief
    /// (sunken veins, a groove a few texels wide) sets its highlights and needs it; on a
    /// plain sheet the photos cannot steer texel-sized detail, the stage only adds noise
    /// and is dropped. `None`: no detail stage.
    pub detail: Option<Stage>,
    /// At most this many rounds of the detail stage, each from the last kept shape with
    /// its step size restarted. A round follows only where the one before was kept and
    /// lowered the profile loss by at least `detail_continue_gain` (a fraction): the
    /// relief is then what the photos show and the stage had not converged (the textured
    /// leaf: −90 % in the first round, and its loss still falling at the end), while a
    /// sheet whose detail hardly matters (the paper: −3 % or worse) pays for one round
    /// only. 1: a single round.
    pub detail_rounds: usize,
    /// The fraction by which a kept round must lower the profile loss for another round
    /// to follow (0.25: by a quarter).
    pub detail_continue_gain: f64,
    /// Whether the coarse globals and the photometric refinement see only the reflection
    /// captures (camera and light on the same side) where the rig has some. The paper's
    /// geometry phase fits a displacement map with "coarse roughness and reflectance
    /// values" (Sec. 6.1) before the basic stage, for which "all the training view-light
    /// pairs are used"; the basic model's diffuse transmission is also what misfits a
    /// translucent sheet's forward-scattered light, and the refinement bends the heights
    /// to ease that misfit. Measured on `example:leaf` (`BENCHMARKS.md`): on layered
    /// photos Hausdorff 0.65 → 0.25 mm, on basic ones 0.22 → 0.17 mm, and faster.
    pub reflection_only: bool,
    /// Whether the refined shape's one-texel ring outside the mask is set, at the end of
    /// the phase, to the first-order continuation of the heights inside
    /// ([`super::extrapolate`]): no photo sees that ring, yet it shapes the outline
    /// texels' outer patches, and the refinement leaves it where the smoothing dragged it.
    pub continue_border: bool,
    /// The camera-mask margin of the detail stage's gather, pixels (the other stages use
    /// `refine.gather`'s). The margin keeps pixels that mix the object and the background
    /// out of the observations, but it also leaves the outline texels and a petiole's
    /// sides unobserved, their heights then set only through their neighbours' quarters;
    /// the unblurred photos of the detail stage need no more than the bilinear footprint
    /// inside the mask (0). Measured on `example:leaf` (`BENCHMARKS.md`).
    pub detail_mask_margin_px: usize,
}

impl Default for GeometryOptions {
    fn default() -> Self {
        Self {
            init: InitOptions::default(),
            refine: RefineOptions::default(),
            coarse_basic_iterations: 15,
            anchor_weights: vec![0.0, 3e-3],
            detail: Some(Stage {
                downsample: 1,
                blur_px: 0.0,
                smoothing_mm: 0.2,
                iterations: 90,
                learning_rate_mm: 0.05,
            }),
            detail_rounds: 2,
            detail_continue_gain: 0.25,
            reflection_only: true,
            continue_border: true,
            detail_mask_margin_px: 0,
        }
    }
}

/// Geometry (Sec. 6.1): edges and epipolar search → Laplace initial height and consensus
/// mask → coarse basic globals on that shape → photometric refinement.
pub fn geometry_phase(
    bundle: &Bundle,
    resolution: usize,
    opts: &GeometryOptions,
    monitor: &dyn Monitor,
) -> Result<GeometryResult, FitError> {
    let (w, h) = texture_size(&bundle.manifest.object_plane, resolution);
    let train = training_captures(bundle);
    if train.is_empty() {
        return Err(FitError::Invalid(
            "every capture is held out: nothing to fit".into(),
        ));
    }
    // Held-out captures never inform the fit, not even the edges.
    let edges = edge_images(&bundle.manifest, &bundle.images, &train);
    // The captures the coarse globals and the refinement see: reflection where there is
    // some (`GeometryOptions::reflection_only`).
    let reflection = if opts.reflection_only {
        reflection_captures(bundle, &train)
    } else {
        Vec::new()
    };
    let shape_captures = if reflection.is_empty() {
        train.clone()
    } else {
        reflection
    };
    let initial = initial_geometry(
        &bundle.manifest,
        &bundle.masks,
        &edges,
        w,
        h,
        &opts.init,
        monitor,
    )?;
    check_cancel(monitor)?;
    let obs = gather(
        bundle,
        &initial.height_mm,
        &initial.mask,
        &shape_captures,
        &GatherOptions::default(),
        monitor,
    )?;
    let coarse = fit_basic(
        &obs,
        BasicGlobals::default(),
        &BasicFitOptions {
            iterations: opts.coarse_basic_iterations.max(1),
            ..Default::default()
        },
        monitor,
    )?;
    let weights = if opts.anchor_weights.is_empty() {
        vec![opts.refine.anchor_weight]
    } else {
        opts.anchor_weights.clone()
    };
    let mut best: Option<(f64, RefineResult, f64)> = None;
    let mut candidates = Vec::new();
    // The candidates run every stage but the last; the chosen one runs the last.
    let (early, last) = match opts.refine.stages.split_last() {
        Some((last, early)) if !early.is_empty() => (early.to_vec(), vec![*last]),
        _ => (opts.refine.stages.clone(), Vec::new()),
    };
    let steps = |stages: &[Stage]| stages.iter().map(|s| s.iterations).sum::<usize>();
    let per_candidate = steps(&early);
    let detail_steps = opts.detail.map_or(0, |s| s.iterations) * opts.detail_rounds.max(1);
    // One "geometry" bar over every candidate's refinement, the last stage and the
    // detail stage's rounds (those not run are skipped over at the end).
    let steps_total = (weights.len() * per_candidate + steps(&last) + detail_steps) as u64;
    let stepped = |offset: usize| Stepped {
        inner: monitor,
        phase: "geometry",
        offset: offset as u64,
        total: steps_total,
    };
    // The full-resolution profile loss of a shape, on the captures the shape sees.
    let score = |height_mm: &FloatImage| -> Result<f64, FitError> {
        let o = gather(
            bundle,
            height_mm,
            &initial.mask,
            &shape_captures,
            &GatherOptions::default(),
            monitor,
        )?;
        Ok(profile_loss(&o, coarse.globals, opts.refine.loss)?.0)
    };
    for (n, &anchor_weight) in weights.iter().enumerate() {
        let refine = RefineOptions {
            stages: early.clone(),
            globals: coarse.globals,
            anchor_weight,
            ..opts.refine.clone()
        };
        let r = refine_height(
            bundle,
            &shape_captures,
            &initial.height_mm,
            &initial.mask,
            &refine,
            &stepped(n * per_candidate),
        )?;
        let criterion = score(&r.height_mm)?;
        candidates.push((anchor_weight, criterion));
        if best.as_ref().is_none_or(|b| criterion < b.0) {
            best = Some((criterion, r, anchor_weight));
        }
    }
    let Some((_, mut r, anchor_weight)) = best else {
        return Err(FitError::Invalid("no refinement candidate".into()));
    };
    let mut offset = weights.len() * per_candidate;
    if !last.is_empty() {
        // The last stage, its spring still to the initial shape.
        let refine = RefineOptions {
            stages: last.clone(),
            globals: coarse.globals,
            anchor_weight,
            anchor_to: Some(initial.height_mm.clone()),
            ..opts.refine.clone()
        };
        let l = refine_height(
            bundle,
            &shape_captures,
            &r.height_mm,
            &initial.mask,
            &refine,
            &stepped(offset),
        )?;
        offset += steps(&last);
        r.height_mm = l.height_mm;
        r.losses.extend(l.losses);
    }
    let mut criterion = score(&r.height_mm)?;
    let (mut height_mm, mut losses) = (r.height_mm, r.losses);
    let mut detail = None;
    if let Some(stage) = opts.detail.filter(|s| s.iterations > 0) {
        let refine = RefineOptions {
            stages: vec![stage],
            globals: coarse.globals,
            anchor_weight,
            gather: GatherOptions {
                mask_margin_px: opts.detail_mask_margin_px,
                ..opts.refine.gather
            },
            ..opts.refine.clone()
        };
        let mut rounds = Vec::new();
        for round in 0..opts.detail_rounds.max(1) {
            let d = refine_height(
                bundle,
                &shape_captures,
                &height_mm,
                &initial.mask,
                &refine,
                &stepped(offset + round * stage.iterations),
            )?;
            let after = score(&d.height_mm)?;
            let before = criterion;
            let kept = after < before;
            if kept {
                height_mm = d.height_mm;
                losses.extend(d.losses);
                criterion = after;
            }
            rounds.push(DetailRound {
                profile_loss_before: before,
                profile_loss_after: after,
                kept,
            });
            if !(kept && after <= before * (1.0 - opts.detail_continue_gain)) {
                break;
            }
        }
        monitor.progress("geometry", steps_total, steps_total, None);
        detail = Some(DetailOutcome { rounds });
    }
    if opts.continue_border {
        continue_border(&mut height_mm, &initial.mask);
    }
    Ok(GeometryResult {
        mask: initial.mask.clone(),
        initial,
        height_mm,
        globals: coarse.globals,
        losses,
        candidates,
        anchor_weight,
        detail,
    })
}

/// Forwards `phase`'s progress as step `offset + done` of `total` (one bar over several
/// runs of a step-counted routine); other phases pass through.
struct Stepped<'a> {
    inner: &'a dyn Monitor,
    phase: &'a str,
    offset: u64,
    total: u64,
}

impl Monitor for Stepped<'_> {
    fn progress(&self, phase: &str, done: u64, total: u64, loss: Option<f64>) {
        if phase == self.phase {
            self.inner
                .progress(phase, self.offset + done, self.total, loss);
        } else {
            self.inner.progress(phase, done, total, loss);
        }
    }
    fn cancelled(&self) -> bool {
        self.inner.cancelled()
    }
}

/// For every texel of a `w × h` grid, the source (`k` of a `(texel, k)` pair) whose texel is
/// nearest by breadth-first search over 4-neighbours; `None` only when there is no source.
pub fn nearest_source(
    w: usize,
    h: usize,
    sources: impl Iterator<Item = (usize, u32)>,
) -> Vec<Option<u32>> {
    let mut src: Vec<Option<u32>> = vec![None; w * h];
    let mut queue = std::collections::VecDeque::new();
    for (t, k) in sources {
        if let Some(s) = src.get_mut(t) {
            *s = Some(k);
            queue.push_back(t);
        }
    }
    while let Some(p) = queue.pop_front() {
        let (i, j) = (p % w, p / w);
        let v = src[p];
        let mut visit = |q: usize| {
            if src[q].is_none() {
                src[q] = v;
                queue.push_back(q);
            }
        };
        if i > 0 {
            visit(p - 1);
        }
        if i + 1 < w {
            visit(p + 1);
        }
        if j > 0 {
            visit(p - w);
        }
        if j + 1 < h {
            visit(p + w);
        }
    }
    src
}

/// Per-texel values over a `w × h` grid from the observed texels' values; every other
/// texel takes the value of the nearest observed one ([`nearest_source`]), so textures are
/// defined everywhere (the viewer samples them bilinearly across the mask's edge).
pub fn fill_texture(
    w: usize,
    h: usize,
    texels: &[u32],
    values: &[[f64; 3]],
    known: &[bool],
) -> RgbImage {
    let sources = texels
        .iter()
        .zip(known)
        .enumerate()
        .filter(|(_, (_, &k))| k)
        .map(|(k, (&t, _))| (t as usize, k as u32));
    let mut img = RgbImage::new(w, h);
    for (px, s) in img.data.iter_mut().zip(nearest_source(w, h, sources)) {
        if let Some(k) = s {
            *px = values[k as usize].map(|x| x as f32);
        }
    }
    img
}

/// The basic-model material of a fit on a shape.
pub fn basic_material(
    plane: ObjectPlane,
    height_mm: &FloatImage,
    mask: &GrayImage,
    obs: &Observations,
    fit: &BasicFit,
) -> Material {
    let (w, h) = (height_mm.width, height_mm.height);
    let mut textures = BTreeMap::new();
    for (l, name) in ModelKind::Basic.texture_names().iter().enumerate() {
        let values: Vec<[f64; 3]> = fit.albedos.iter().map(|a| a[l]).collect();
        let known: Vec<bool> = fit.observed.iter().map(|o| o[l]).collect();
        textures.insert(
            (*name).to_string(),
            fill_texture(w, h, &obs.texels, &values, &known),
        );
    }
    let g = fit.globals;
    Material {
        model: ModelKind::Basic,
        object_plane: plane,
        width: w,
        height: h,
        globals: BTreeMap::from([
            ("roughness_front".to_string(), g.roughness_front),
            ("roughness_back".to_string(), g.roughness_back),
            ("ior".to_string(), g.ior),
        ]),
        textures,
        height_mm: height_mm.clone(),
        mask: mask.clone(),
        fit: serde_json::Value::Null,
        extra: Default::default(),
    }
}

/// A [`BasicFit`] read back from a basic material at the observed texels (to resume the
/// pipeline after the basic phase from its checkpointed material).
pub fn basic_fit_of(m: &Material, obs: &Observations) -> Result<BasicFit, FitError> {
    if m.model != ModelKind::Basic || (m.width, m.height) != (obs.width, obs.height) {
        return Err(FitError::Invalid(
            "the basic material does not match the observations".into(),
        ));
    }
    let g = |n: &str| {
        m.globals
            .get(n)
            .copied()
            .ok_or_else(|| FitError::Invalid(format!("basic material without `{n}`")))
    };
    let names = ModelKind::Basic.texture_names();
    let mut albedos = Vec::with_capacity(obs.len());
    for &t in &obs.texels {
        let (i, j) = (t as usize % obs.width, t as usize / obs.width);
        let mut a = [[0.0; 3]; 3];
        for (l, name) in names.iter().enumerate() {
            let tex = m
                .textures
                .get(*name)
                .ok_or_else(|| FitError::Invalid(format!("basic material without `{name}`")))?;
            a[l] = tex.get(i, j).map(f64::from);
        }
        albedos.push(a);
    }
    Ok(BasicFit {
        globals: BasicGlobals {
            roughness_front: g("roughness_front")?,
            roughness_back: g("roughness_back")?,
            ior: g("ior")?,
        },
        observed: vec![[true; 3]; albedos.len()],
        albedos,
        losses: Vec::new(),
    })
}

/// A [`LayeredFit`] read back from a layered material at the observed texels (a layered
/// start, or a solution to analyse).
pub fn layered_fit_of(m: &Material, obs: &Observations) -> Result<LayeredFit, FitError> {
    if m.model != ModelKind::Layered || (m.width, m.height) != (obs.width, obs.height) {
        return Err(FitError::Invalid(
            "the layered material does not match the observations".into(),
        ));
    }
    // The globals are the same at every texel.
    let p0 = m.layered_at(0, 0);
    let globals = LayeredGlobals {
        roughness_front: p0.roughness_front,
        roughness_back: p0.roughness_back,
        g_front: p0.g_front,
        g_back: p0.g_back,
        ior: p0.ior,
    };
    let texels = obs
        .texels
        .iter()
        .map(|&t| {
            let p = m.layered_at(t as usize % obs.width, t as usize / obs.width);
            [
                p.albedo_front,
                p.albedo_back,
                p.thickness_front,
                p.thickness_back,
            ]
        })
        .collect();
    Ok(LayeredFit {
        globals,
        texels,
        losses: Vec::new(),
    })
}

/// The basic phase on a fixed shape: the training captures' observations gathered on it
/// (every training capture, whichever the geometry phase's refinement saw), then the fit.
pub fn basic_phase(
    bundle: &Bundle,
    height_mm: &FloatImage,
    mask: &GrayImage,
    start: BasicGlobals,
    opts: &BasicFitOptions,
    monitor: &dyn Monitor,
) -> Result<(Material, BasicFit, Observations), FitError> {
    let obs = gather(
        bundle,
        height_mm,
        mask,
        &training_captures(bundle),
        &GatherOptions::default(),
        monitor,
    )?;
    let fit = fit_basic(&obs, start, opts, monitor)?;
    let m = basic_material(bundle.manifest.object_plane, height_mm, mask, &obs, &fit);
    Ok((m, fit, obs))
}

/// A held-out capture rendered with the fitted material and compared with its photo.
#[derive(Clone, Debug)]
pub struct HoldoutError {
    pub capture: usize,
    pub camera: String,
    pub light: String,
    /// `√(Σ (render − photo)² / Σ photo²)` over the pixels inside the camera's mask, of
    /// a render with the options' samples per pixel (its Monte Carlo noise included).
    pub relative_rmse: f64,
    /// The same for the *converged* render, the expectation `R̄` of the renderer: a second,
    /// independent render `B` beside the first `A` gives `Σ (A − photo)(B − photo)`,
    /// whose expectation is `Σ (R̄ − photo)²` exactly (`A` and `B` are independent), so
    /// the render's own noise is removed without bias in the square; the photo's noise
    /// stays in. Negative estimates (a converged render within the noise) count as 0.
    pub relative_rmse_converged: f64,
    /// Per pixel `|render − photo|` (mean over channels) relative to the mean photo
    /// value inside the mask; 0 outside it.
    pub error_map: FloatImage,
}

/// A held-out capture of a simulated bundle: the truth's own error and the fit's render
/// against the truth's ([`holdout_errors`]).
#[derive(Clone, Debug)]
pub struct TruthHoldout {
    pub capture: usize,
    pub camera: String,
    pub light: String,
    /// The truth's converged error against the photo
    /// ([`HoldoutError::relative_rmse_converged`] of the truth): the floor the photo's own
    /// noise sets.
    pub floor_converged: f64,
    /// `√(Σ (F̄ − T̄)² / Σ T̄²)` over the camera's mask: the fitted material's converged
    /// render `F̄` against the truth's `T̄`, what the fit predicts under this light with
    /// neither the photo's noise nor the renders' in it. Estimated from the two renders
    /// of each, `A` and `B` (the same two random streams for both materials):
    /// `Σ (F_A − T_A)(F_B − T_B) / Σ T_A T_B`, each sum unbiased because the streams are
    /// independent (and the common numbers within a stream cancel most of the noise of
    /// the differences). Negative estimates count as 0.
    pub relative_rmse_to_truth: f64,
}

/// Render every held-out capture of `bundle` with `material` (image space, `model.md`'s
/// measurement model: the same renderer as `lamina render`) and compare. Each camera is
/// rendered twice, with independent random numbers ([`HoldoutError::relative_rmse_converged`]),
/// both streams apart from the one `lamina simulate` draws with the same seed: a
/// simulated photo and its render would otherwise share their Monte Carlo noise and
/// agree better than the material does. With the ground `truth` of a simulated bundle,
/// the truth is rendered too, in the same two streams: its own floor and the fit against
/// it ([`TruthHoldout`]; none without a truth). One camera's renders at a time.
pub fn holdout_errors(
    bundle: &Bundle,
    material: &Material,
    truth: Option<&Material>,
    opts: &RenderOptions,
    cancel: &AtomicBool,
) -> Result<(Vec<HoldoutError>, Vec<TruthHoldout>), RenderError> {
    let scene = Scene::new(material)?;
    let truth_scene = truth.map(Scene::new).transpose()?;
    let m = &bundle.manifest;
    let with_seed = |salt: u64| RenderOptions {
        seed: opts.seed ^ salt,
        ..*opts
    };
    let (first, second) = (with_seed(0x401d_0a7a), with_seed(0x401d_0b7b));
    let (mut out, mut against) = (Vec::new(), Vec::new());
    for cam in &m.cameras {
        let caps: Vec<usize> = (0..m.captures.len())
            .filter(|&k| m.captures[k].holdout && m.captures[k].camera == cam.id)
            .collect();
        if caps.is_empty() {
            continue;
        }
        let lights: Vec<_> = caps
            .iter()
            .map(|&k| {
                m.light(&m.captures[k].light).ok_or_else(|| {
                    RenderError::Material(format!("unknown light `{}`", m.captures[k].light))
                })
            })
            .collect::<Result<_, _>>()?;
        let render = |sc: &Scene, o: &RenderOptions| {
            sc.render_camera(cam, &lights, o, &AtomicUsize::new(0), cancel)
        };
        let a = render(&scene, &first)?;
        let b = render(&scene, &second)?;
        let truth_renders = match &truth_scene {
            Some(ts) => Some((render(ts, &first)?, render(ts, &second)?)),
            None => None,
        };
        let cmask = bundle.masks.get(&cam.id);
        let inside = |p: usize| cmask.is_none_or(|mk| mk.data.get(p).is_some_and(|&v| v >= 128));
        for (n, &k) in caps.iter().enumerate() {
            let photo = &bundle.images[k];
            let (fa, fb) = (&a.images[n], &b.images[n]);
            if let Some((ta, tb)) = &truth_renders {
                let (ta, tb) = (&ta.images[n], &tb.images[n]);
                against.push(TruthHoldout {
                    capture: k,
                    camera: cam.id.clone(),
                    light: m.captures[k].light.clone(),
                    floor_converged: relative_rmse([ta, tb], [photo, photo], inside),
                    relative_rmse_to_truth: relative_rmse([fa, fb], [ta, tb], inside),
                });
            }
            out.push(HoldoutError {
                capture: k,
                camera: cam.id.clone(),
                light: m.captures[k].light.clone(),
                relative_rmse: relative_rmse([fa, fa], [photo, photo], inside),
                relative_rmse_converged: relative_rmse([fa, fb], [photo, photo], inside),
                error_map: error_map(photo, fa, inside),
            });
        }
    }
    Ok((out, against))
}

/// `√(Σ (x_A − r_A)(x_B − r_B) / Σ r_A r_B)` over the pixels where `inside` holds: the
/// relative RMSE of images `x` against a reference `r`, each given in two streams A and B.
/// With independent streams each sum is unbiased for its expectation's, so this is the
/// error of the converged `x̄` against `r̄` ([`HoldoutError::relative_rmse_converged`]:
/// a photo as both of `r`; [`TruthHoldout::relative_rmse_to_truth`]: the truth's renders);
/// with one image twice, `[x, x]` against `[y, y]`, the plain relative RMSE. Negative
/// estimates (a converged error within the noise) count as 0.
fn relative_rmse(x: [&RgbImage; 2], r: [&RgbImage; 2], inside: impl Fn(usize) -> bool) -> f64 {
    let (mut cross, mut den) = (0.0f64, 0.0f64);
    for p in 0..r[0].data.len() {
        if !inside(p) {
            continue;
        }
        for c in 0..3 {
            let v = |img: &RgbImage| f64::from(img.data[p][c]);
            cross += (v(x[0]) - v(r[0])) * (v(x[1]) - v(r[1]));
            den += v(r[0]) * v(r[1]);
        }
    }
    (cross.max(0.0) / den.max(1e-300)).sqrt()
}

/// [`HoldoutError::error_map`] of render `a` against `photo` over the pixels where
/// `inside` holds.
fn error_map(photo: &RgbImage, a: &RgbImage, inside: impl Fn(usize) -> bool) -> FloatImage {
    let (mut sum, mut cnt) = (0.0f64, 0.0f64);
    for p in (0..photo.data.len()).filter(|&p| inside(p)) {
        for y in photo.data[p] {
            sum += f64::from(y);
            cnt += 1.0;
        }
    }
    let mean = (sum / cnt.max(1.0)).max(1e-30);
    let mut map = FloatImage::new(photo.width, photo.height);
    for p in 0..photo.data.len() {
        if inside(p) {
            let d: f64 = (0..3)
                .map(|c| (f64::from(a.data[p][c]) - f64::from(photo.data[p][c])).abs())
                .sum::<f64>()
                / 3.0;
            map.data[p] = (d / mean) as f32;
        }
    }
    map
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    struct Record(Mutex<Vec<(String, u64, u64)>>);

    impl Monitor for Record {
        fn progress(&self, phase: &str, done: u64, total: u64, _: Option<f64>) {
            if let Ok(mut v) = self.0.lock() {
                v.push((phase.to_string(), done, total));
            }
        }
        fn cancelled(&self) -> bool {
            false
        }
    }

    #[test]
    fn reflection_captures_pair_a_camera_and_a_light_on_one_side() {
        let mut manifest = crate::rig::builtin_rig("paper").unwrap();
        let capture = |camera: &str, light: &str| crate::bundle::manifest::CaptureSpec {
            camera: camera.into(),
            light: light.into(),
            image: format!("images/{camera}_{light}.exr"),
            holdout: false,
            extra: Default::default(),
        };
        manifest.captures = vec![
            capture("front0", "f0"), // reflection, front
            capture("front0", "b0"), // transmission
            capture("back0", "b1"),  // reflection, back
            capture("back0", "f2"),  // transmission
            capture("front1", "f9"), // an unknown light
            capture("front2", "f3"), // reflection, not asked for
        ];
        let bundle = Bundle {
            manifest,
            images: Vec::new(),
            masks: Default::default(),
            raw: Vec::new(),
        };
        assert_eq!(reflection_captures(&bundle, &[0, 1, 2, 3, 4]), [0, 2]);
        assert_eq!(reflection_captures(&bundle, &[1, 3]), Vec::<usize>::new());
        assert_eq!(reflection_captures(&bundle, &[2, 6, 99]), [2]);
    }

    /// Renders `a`, `b` = a biased image (the converged render is 10 % above the photo)
    /// plus independent uniform noise of standard deviation 0.3: the plain measure sees
    /// `√(0.1² + 0.3²)`, the converged one `0.1`. Tolerances: four standard errors of
    /// the estimated mean squares over the 3 · 20 000 values.
    #[test]
    fn converged_holdout_error_removes_the_renders_noise_and_keeps_its_bias() {
        use crate::math::Sampler;
        let (w, h) = (200, 100);
        let photo = RgbImage {
            width: w,
            height: h,
            data: vec![[1.0; 3]; w * h],
        };
        let mut rng = Sampler::new(7, 0);
        let half = 0.3 * 3f64.sqrt();
        let mut noisy = || {
            let mut img = photo.clone();
            for px in &mut img.data {
                for v in px.iter_mut() {
                    *v = (1.1 + half * (2.0 * rng.next_f64() - 1.0)) as f32;
                }
            }
            img
        };
        let (a, b) = (noisy(), noisy());
        let y = [&photo, &photo];
        let n = (3 * w * h) as f64;
        // Var of one term (0.1 + ε)²: E(0.1+ε)⁴ − (0.01 + 0.09)², ε uniform (E ε⁴ = 9/5 σ⁴).
        let (s2, s4) = (0.09, 0.09f64 * 0.09 * 9.0 / 5.0);
        let var_sq = 0.01f64.powi(2) + 6.0 * 0.01 * s2 + s4 - (0.01 + s2).powi(2);
        let se_plain = (var_sq / n).sqrt();
        // One cross term (0.1 + ε_a)(0.1 + ε_b): variance (0.01 + σ²)² − 0.01².
        let se_cross = (((0.01 + s2) * (0.01 + s2) - 1e-4) / n).sqrt();
        let plain_sq = relative_rmse([&a, &a], y, |_| true).powi(2);
        let conv_sq = relative_rmse([&a, &b], y, |_| true).powi(2);
        assert!((plain_sq - 0.1).abs() < 4.0 * se_plain, "{plain_sq}");
        assert!((conv_sq - 0.01).abs() < 4.0 * se_cross, "{conv_sq}");
        // Outside the mask nothing counts.
        assert_eq!(relative_rmse([&a, &b], y, |_| false), 0.0);
        // The error map: |a − photo| over the photo's mean 1, as a's noise and bias give
        // it (0.1 + ε, mostly positive), only inside the mask.
        let map = error_map(&photo, &a, |p| p % 2 == 0);
        let want = (0..3)
            .map(|c| (f64::from(a.data[4][c]) - 1.0).abs())
            .sum::<f64>()
            / 3.0;
        assert!((f64::from(map.data[4]) - want).abs() < 1e-6);
        assert_eq!(map.data[5], 0.0);
    }

    /// The fit's converged render 10 % above the truth's, each render with independent
    /// uniform noise of standard deviation 0.3 (none shared between the streams): the
    /// estimate is `0.1` within four standard errors of the cross sum's mean over the
    /// 3 · 20 000 values (the denominator's own noise is far smaller: its terms have
    /// mean 1 and variance `(1 + σ²)² − 1`, within 0.02 % here).
    #[test]
    fn the_fit_against_the_truth_leaves_out_both_renders_noise() {
        use crate::math::Sampler;
        let (w, h) = (200, 100);
        let mut rng = Sampler::new(11, 0);
        let half = 0.3 * 3f64.sqrt();
        let mut noisy = |mean: f64| RgbImage {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|_| [0; 3].map(|_| (mean + half * (2.0 * rng.next_f64() - 1.0)) as f32))
                .collect(),
        };
        let (fa, fb, ta, tb) = (noisy(1.1), noisy(1.1), noisy(1.0), noisy(1.0));
        let e = relative_rmse([&fa, &fb], [&ta, &tb], |_| true);
        let n = (3 * w * h) as f64;
        // One cross term (0.1 + δ_A)(0.1 + δ_B), δ the difference of two renders' noise
        // (variance 2σ²): variance (0.01 + 2σ²)² − 0.01².
        let s2 = 2.0 * 0.09;
        let se = (((0.01 + s2) * (0.01 + s2) - 1e-4) / n).sqrt();
        assert!((e * e - 0.01).abs() < 4.0 * se, "{}", e * e);
        // The truth against itself: nothing to predict.
        assert!(relative_rmse([&ta, &tb], [&ta, &tb], |_| true) == 0.0);
        // Outside the mask nothing counts.
        assert_eq!(relative_rmse([&fa, &fb], [&ta, &tb], |_| false), 0.0);
    }

    #[test]
    fn stepped_progress_runs_one_bar_over_several_runs() {
        let rec = Record(Mutex::new(Vec::new()));
        let at = |offset| Stepped {
            inner: &rec,
            phase: "geometry",
            offset,
            total: 25,
        };
        at(0).progress("geometry", 10, 10, Some(1.0));
        at(10).progress("geometry", 3, 10, None);
        at(10).progress("gather", 2, 7, None);
        at(20).progress("geometry", 5, 5, None);
        let v = rec.0.lock().unwrap().clone();
        let want = [
            ("geometry", 10, 25),
            ("geometry", 13, 25),
            ("gather", 2, 7),
            ("geometry", 25, 25),
        ];
        assert_eq!(v.len(), want.len());
        for (got, want) in v.iter().zip(want) {
            assert_eq!((got.0.as_str(), got.1, got.2), want);
        }
    }
}
