//! Height refinement (paper Sec. 6.1, after the initial geometry): photometric
//! optimisation of the height map with the "large steps" preconditioner of Nicolet et al.
//! 2021.
//!
//! # The loss
//! At a texel with height `h`, the centre point `x(h)` sets where each capture that sees
//! the texel samples its photo (`π_k(x)`), and the four quarters of the texel — points
//! and normals of the bilinear patches around the centre, so the eight neighbours'
//! heights too — set the local directions and irradiance factors (`obs`, "Four frames
//! per texel"). The shape is judged by how well *one* set of basic-model albedos per
//! texel explains all of its observations: the albedos are eliminated in closed form
//! (`fit::basic`; variable projection) with the globals (one roughness per side and the
//! ior, fitted coarsely on the initial shape and then held) fixed. A wrong height
//! misregisters the views — each samples the leaf somewhere else — and tilts the normals,
//! and no single albedo fits them all. Per texel the loss depends on the nine heights of
//! its 3×3 neighbourhood, so its gradient is taken by forward differences of the exact
//! texel loss in those nine (only the quarters a height moves are recomputed; the albedos
//! re-eliminated: the envelope theorem makes that the profile gradient),
//! the loss weights held fixed at the unperturbed prediction; visibility (which captures
//! see a texel, shadows) is recomputed every few steps, as a renderer's discrete
//! visibility would be held fixed by its derivative.
//!
//! # Large steps
//! Heights `x` (the masked texels and a one-texel ring, whose heights shape the border
//! patches) are parametrised as `x = (I + λL)⁻¹ u`, `L` the grid graph Laplacian, and
//! Adam runs on `u` with `∂f/∂u = (I + λL)⁻¹ ∂f/∂x` (the matrix is symmetric). The
//! system is factored once per stage (sparse Cholesky, `fit::sparse`) and each step costs
//! two solves. This moves low frequencies fast and keeps the surface smooth without a
//! smoothness term in the loss.
//!
//! # Coarse to fine
//! Registration has a basin of a pixel or two, so stages run from a coarse height map
//! against blurred photos to the full resolution against sharp ones; each stage starts from
//! the previous one's result, resampled. The coarse stage, strongly smoothed, sets the
//! shape and runs longest (it is cheap); the finer stages smooth over only a few texels,
//! because the loss is stiff in the normals: a strongly smoothed fine stage can only move
//! low frequencies, and it then bends the whole shape to ease errors it cannot reach.
//! Each stage's step size decays geometrically (Adam's normalised steps otherwise keep
//! jittering at the step size, a random walk where the gradient is mostly noise).
//!
//! # An optional spring to the initial shape
//! `anchor_weight` adds `ρ · mean((x − x₀)²)` (mm²): on a plain, nearly flat sheet the
//! photos hardly see the sheet's overall height, which then drifts;
//! [`super::pipeline::geometry_phase`] refines with and without it and keeps the shape
//! the full-resolution photometric loss prefers.

use super::adam::Adam;
use super::basic::{frame_coefficients, BasicGlobals};
use super::loss::{median_radiance, LossKind};
use super::obs::{
    gather, lobe_of_sides, quarter_corners, quarter_frame, quarter_geometry, GatherOptions, FRAMES,
};
use super::sparse::{GridGraph, SpdSolver};
use super::{check_cancel, FitError, Monitor};
use crate::bsdf::basic::BasicModel;
use crate::bundle::{Bundle, LightSpec, ObjectPlane};
use crate::geometry::Camera;
use crate::image::{FloatImage, GrayImage, RgbImage};
use glam::DVec3;

/// One coarse-to-fine stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage {
    /// The height map is refined at `1/downsample` of the target resolution.
    pub downsample: usize,
    /// Gaussian blur of the photos, pixels (standard deviation).
    pub blur_px: f64,
    /// Large-steps smoothing length, mm: `λ = (smoothing_mm / texel size)²`, so a stage
    /// smooths the same physical scale whatever its resolution.
    pub smoothing_mm: f64,
    pub iterations: usize,
    /// Adam step size in `u` space, mm.
    pub learning_rate_mm: f64,
}

/// Settings of [`refine_height`].
#[derive(Clone, Debug)]
pub struct RefineOptions {
    pub stages: Vec<Stage>,
    /// Visibility and observation lists are recomputed every this many steps.
    pub regather_every: usize,
    pub globals: BasicGlobals,
    pub loss: LossKind,
    pub gather: GatherOptions,
    /// Height step of the forward differences, mm.
    pub fd_step_mm: f64,
    /// Each stage's step size decays geometrically to this fraction at its last step, so
    /// the iterate settles instead of jittering at the step size.
    pub lr_final: f64,
    /// Weight `ρ` of a weak spring to the initial shape, `ρ · mean((x − x₀)² / 1 mm²)`
    /// added to the relative photometric loss. Where the photos pin the shape (texture,
    /// shading) the photometric term rules; modes they hardly see — the whole sheet's
    /// height over a plain paper, whose shift changes neither normals nor, without
    /// texture, registration — would otherwise random-walk under Adam's normalised steps.
    pub anchor_weight: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            stages: vec![
                Stage {
                    downsample: 4,
                    blur_px: 2.0,
                    smoothing_mm: 12.0,
                    iterations: 80,
                    learning_rate_mm: 0.2,
                },
                Stage {
                    downsample: 2,
                    blur_px: 1.0,
                    smoothing_mm: 2.0,
                    iterations: 40,
                    learning_rate_mm: 0.02,
                },
                Stage {
                    downsample: 1,
                    blur_px: 0.0,
                    smoothing_mm: 1.0,
                    iterations: 30,
                    learning_rate_mm: 0.01,
                },
            ],
            regather_every: 5,
            globals: BasicGlobals::default(),
            loss: LossKind::VarianceWeighted,
            gather: GatherOptions::default(),
            fd_step_mm: 1e-3,
            lr_final: 0.2,
            anchor_weight: 0.0,
        }
    }
}

/// The refined height map and the loss before every step (all stages in order).
#[derive(Clone, Debug)]
pub struct RefineResult {
    pub height_mm: FloatImage,
    pub losses: Vec<f64>,
    /// Index into `losses` where each stage starts.
    pub stage_starts: Vec<usize>,
}

/// Gaussian blur (separable, ±3σ, clamped borders) of an RGB image.
pub fn blur(img: &RgbImage, sigma_px: f64) -> RgbImage {
    if sigma_px <= 0.0 {
        return img.clone();
    }
    let r = (3.0 * sigma_px).ceil() as i64;
    let k: Vec<f32> = (-r..=r)
        .map(|d| (-(d * d) as f64 / (2.0 * sigma_px * sigma_px)).exp() as f32)
        .collect();
    let ksum: f32 = k.iter().sum();
    let (w, h) = (img.width as i64, img.height as i64);
    let pass = |src: &RgbImage, horizontal: bool| {
        let mut out = RgbImage::new(img.width, img.height);
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                for (t, kv) in k.iter().enumerate() {
                    let d = t as i64 - r;
                    let (sx, sy) = if horizontal {
                        ((x + d).clamp(0, w - 1), y)
                    } else {
                        (x, (y + d).clamp(0, h - 1))
                    };
                    let p = src.get(sx as usize, sy as usize);
                    for c in 0..3 {
                        acc[c] += kv * p[c];
                    }
                }
                out.set(x as usize, y as usize, acc.map(|a| a / ksum));
            }
        }
        out
    };
    pass(&pass(img, true), false)
}

/// `src` resampled (bilinear in texture coordinates, clamped) to `w × h` over the same
/// plane.
pub fn resample_height(src: &FloatImage, w: usize, h: usize) -> FloatImage {
    let mut out = FloatImage::new(w, h);
    for j in 0..h {
        for i in 0..w {
            // Continuous source texel coordinates of this texel's centre.
            let u = ((i as f64 + 0.5) / w as f64 * src.width as f64 - 0.5)
                .clamp(0.0, (src.width - 1) as f64);
            let v = ((j as f64 + 0.5) / h as f64 * src.height as f64 - 0.5)
                .clamp(0.0, (src.height - 1) as f64);
            let (i0, j0) = (u.floor() as usize, v.floor() as usize);
            let (i1, j1) = ((i0 + 1).min(src.width - 1), (j0 + 1).min(src.height - 1));
            let (a, b) = ((u - i0 as f64) as f32, (v - j0 as f64) as f32);
            let val = (1.0 - b) * ((1.0 - a) * src.get(i0, j0) + a * src.get(i1, j0))
                + b * ((1.0 - a) * src.get(i0, j1) + a * src.get(i1, j1));
            out.set(i, j, val);
        }
    }
    out
}

/// `src` resampled to `w × h` by nearest texel.
pub fn resample_mask(src: &GrayImage, w: usize, h: usize) -> GrayImage {
    let mut out = GrayImage::new(w, h);
    for j in 0..h {
        for i in 0..w {
            let si = ((i as f64 + 0.5) / w as f64 * src.width as f64) as usize;
            let sj = ((j as f64 + 0.5) / h as f64 * src.height as f64) as usize;
            out.set(i, j, src.get(si.min(src.width - 1), sj.min(src.height - 1)));
        }
    }
    out
}

/// What a texel's loss needs of one capture that sees it: the camera, the light, the
/// photo, and which of the texel's quarters the light reaches (from the last gather:
/// shadows are held between regathers, as the rest of visibility is).
#[derive(Clone, Copy)]
struct View<'a> {
    camera: &'a Camera,
    light: &'a LightSpec,
    image: &'a RgbImage,
    lit: [bool; FRAMES],
}

/// Per observed texel (`j · width + i`), the captures that see it and which of its
/// quarters each one's light reaches.
type TexelLists = Vec<(u32, Vec<(u32, [bool; FRAMES])>)>;

/// One quarter's share of an observation's prediction `b + a · albedo` per channel
/// (`basic::frame_coefficients`) and the sides of light and camera there.
#[derive(Clone, Copy, Debug)]
struct Quarter {
    b: [f64; 3],
    a: [f64; 3],
    sides: (bool, bool),
}

/// One view's observation of a texel: its quarters and the photo at the centre's
/// projection.
#[derive(Clone, Copy, Debug)]
struct TexelObs {
    quarters: [Quarter; FRAMES],
    radiance: [f64; 3],
}

impl TexelObs {
    /// The lobe and `(b, a)` summed over the quarters; `None` if the quarters disagree on
    /// the sides (a lobe boundary inside the texel: the observation is not used).
    fn coefficients(&self) -> Option<(usize, [f64; 3], [f64; 3])> {
        let sides = self.quarters[0].sides;
        if self.quarters.iter().any(|q| q.sides != sides) {
            return None;
        }
        let (mut b, mut a) = ([0.0; 3], [0.0; 3]);
        for q in &self.quarters {
            for c in 0..3 {
                b[c] += q.b[c];
                a[c] += q.a[c];
            }
        }
        Some((lobe_of_sides(sides.0, sides.1), b, a))
    }
}

/// The closed-form profile loss of one texel's observations for fixed weights (per
/// observation and channel), or `None` if an observation is lost.
fn texel_loss(obs: &[Option<TexelObs>], weights: &[[f64; 3]]) -> Option<f64> {
    let mut coef = Vec::with_capacity(obs.len());
    let (mut num, mut den) = ([[0.0; 3]; 3], [[0.0; 3]; 3]);
    for (o, w) in obs.iter().zip(weights) {
        let o = o.as_ref()?;
        let (l, b, a) = o.coefficients()?;
        for c in 0..3 {
            num[l][c] += w[c] * a[c] * (o.radiance[c] - b[c]);
            den[l][c] += w[c] * a[c] * a[c];
        }
        coef.push((l, b, a));
    }
    let x = [0, 1, 2].map(|l| {
        [0, 1, 2].map(|c| {
            if den[l][c] > 0.0 {
                (num[l][c] / den[l][c]).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
    });
    let mut loss = 0.0;
    for ((o, (l, b, a)), w) in obs.iter().zip(&coef).zip(weights) {
        let o = o.as_ref()?;
        for c in 0..3 {
            let r = b[c] + a[c] * x[*l][c] - o.radiance[c];
            loss += w[c] * r * r;
        }
    }
    Some(loss)
}

/// Quarter `q` of texel `(i, j)` seen in view `v`, heights given by `at`.
#[allow(clippy::too_many_arguments)]
fn observe_quarter(
    model: &BasicModel<f64>,
    v: &View,
    plane: &ObjectPlane,
    (w, h): (usize, usize),
    (i, j): (usize, usize),
    q: usize,
    at: impl Fn(usize, usize) -> f64,
) -> Option<Quarter> {
    let xn = quarter_geometry(plane, w, h, i, j, q, at);
    let f = quarter_frame(v.light, v.camera.center_world(), xn, v.lit[q])?;
    let (b, a) = frame_coefficients(model, f.wi, f.wo, f.irradiance);
    Some(Quarter {
        b,
        a,
        sides: (f.wi.z > 0.0, f.wo.z > 0.0),
    })
}

/// The photo of view `v` at the projection of texel `(i, j)`'s centre.
fn photo_at(
    v: &View,
    plane: &ObjectPlane,
    (w, h): (usize, usize),
    (i, j): (usize, usize),
    height_mm: f64,
) -> Option<[f64; 3]> {
    let [x, y] = plane.texel_center_mm(i, j, w, h);
    let px = v.camera.project(DVec3::new(x, y, height_mm))?;
    crate::color::sample_bilinear(v.image, px.x, px.y)
}

/// A texel's observations in `views` with heights given by `at`.
fn observe_texel(
    model: &BasicModel<f64>,
    views: &[View],
    plane: &ObjectPlane,
    wh: (usize, usize),
    ij: (usize, usize),
    at: impl Fn(usize, usize) -> f64 + Copy,
) -> Vec<Option<TexelObs>> {
    views
        .iter()
        .map(|v| {
            let first = observe_quarter(model, v, plane, wh, ij, 0, at)?;
            let mut quarters = [first; FRAMES];
            for (q, slot) in quarters.iter_mut().enumerate().skip(1) {
                *slot = observe_quarter(model, v, plane, wh, ij, q, at)?;
            }
            Some(TexelObs {
                quarters,
                radiance: photo_at(v, plane, wh, ij, at(ij.0, ij.1))?,
            })
        })
        .collect()
}

/// The loss of the current heights and its gradient with respect to every texel's height
/// (`w · h`, zero where not involved), over the texels observed in `lists` (each with its
/// captures and their lit quarters).
#[allow(clippy::too_many_arguments)]
fn loss_and_gradient<'v>(
    heights: &[f64],
    (w, h): (usize, usize),
    plane: &ObjectPlane,
    lists: &TexelLists,
    views_of: &(dyn Fn(u32, [bool; FRAMES]) -> Option<View<'v>> + Sync),
    model: &BasicModel<f64>,
    loss: LossKind,
    scale: f64,
    fd_mm: f64,
) -> (f64, f64, Vec<f64>) {
    // Per listed texel: loss, norm, and the derivatives for the 3×3 neighbourhood
    // (row-major, offsets −1..=1), the heights its quarters depend on.
    let mut out: Vec<(f64, f64, [f64; 9])> = vec![(0.0, 0.0, [0.0; 9]); lists.len()];
    crate::par::for_each_indexed(&mut out, |k, slot| {
        let (t, caps) = &lists[k];
        let t = *t as usize;
        let (i, j) = (t % w, t / w);
        let views: Vec<View> = caps
            .iter()
            .filter_map(|&(c, lit)| views_of(c, lit))
            .collect();
        let at = |a: usize, b: usize| heights[b * w + a];
        let base = observe_texel(model, &views, plane, (w, h), (i, j), at);
        // Drop observations lost at the base point (they carry no weight).
        let keep: Vec<usize> = (0..base.len())
            .filter(|&q| base[q].is_some_and(|o| o.coefficients().is_some()))
            .collect();
        let views: Vec<View> = keep.iter().map(|&q| views[q]).collect();
        let base: Vec<Option<TexelObs>> = keep.iter().map(|&q| base[q]).collect();
        // Weights from the photo, its values floored at 2 % of the median: the cameras'
        // read noise, so dark pixels do not dominate a relative loss.
        let weights: Vec<[f64; 3]> = base
            .iter()
            .map(|o| match o {
                Some(o) => o
                    .radiance
                    .map(|r| loss.weight(r.max(0.02 * scale), None, scale)),
                None => [0.0; 3],
            })
            .collect();
        let Some(l0) = texel_loss(&base, &weights) else {
            return;
        };
        let norm: f64 = base
            .iter()
            .zip(&weights)
            .filter_map(|(o, w)| {
                o.map(|o| (0..3).map(|c| w[c] * o.radiance[c].powi(2)).sum::<f64>())
            })
            .sum();
        let mut d = [0.0; 9];
        for (n, dn) in d.iter_mut().enumerate() {
            let (di, dj) = (n as i64 % 3 - 1, n as i64 / 3 - 1);
            let (pi, pj) = (i as i64 + di, j as i64 + dj);
            if pi < 0 || pj < 0 || pi >= w as i64 || pj >= h as i64 {
                continue;
            }
            let (pi, pj) = (pi as usize, pj as usize);
            let bumped = |a: usize, b: usize| {
                heights[b * w + a] + if (a, b) == (pi, pj) { fd_mm } else { 0.0 }
            };
            // Only the quarters whose patch holds the bumped texel change, and the photo
            // sample only when the centre moves.
            let obs: Vec<Option<TexelObs>> = views
                .iter()
                .zip(&base)
                .map(|(v, o)| {
                    let mut o = (*o)?;
                    for q in 0..FRAMES {
                        if quarter_corners(w, h, i, j, q).contains(&(pi, pj)) {
                            o.quarters[q] =
                                observe_quarter(model, v, plane, (w, h), (i, j), q, bumped)?;
                        }
                    }
                    if (pi, pj) == (i, j) {
                        o.radiance = photo_at(v, plane, (w, h), (i, j), bumped(i, j))?;
                    }
                    Some(o)
                })
                .collect();
            if let Some(l1) = texel_loss(&obs, &weights) {
                *dn = (l1 - l0) / fd_mm;
            }
        }
        *slot = (l0, norm, d);
    });
    let mut grad = vec![0.0; w * h];
    let (mut total, mut norm) = (0.0, 0.0);
    for ((t, _), (l, n, d)) in lists.iter().zip(&out) {
        let t = *t as usize;
        let (i, j) = ((t % w) as i64, (t / w) as i64);
        total += l;
        norm += n;
        for (k, dk) in d.iter().enumerate() {
            let (pi, pj) = (i + k as i64 % 3 - 1, j + k as i64 / 3 - 1);
            if pi >= 0 && pj >= 0 && pi < w as i64 && pj < h as i64 {
                grad[pj as usize * w + pi as usize] += dk;
            }
        }
    }
    (total, norm.max(1e-300), grad)
}

/// Per observed texel, the captures that see it and which of its quarters each one's
/// light reaches.
fn lists_of(o: &super::obs::Observations) -> TexelLists {
    (0..o.len())
        .map(|k| {
            let caps = o
                .of(k)
                .iter()
                .map(|ob| {
                    (
                        ob.capture,
                        ob.frames.map(|f| f.irradiance.iter().any(|&e| e > 0.0)),
                    )
                })
                .collect();
            (o.texels[k], caps)
        })
        .collect()
}

/// The one-texel dilation of `mask`.
fn dilate(mask: &GrayImage) -> Vec<bool> {
    let (w, h) = (mask.width, mask.height);
    let mut out = vec![false; w * h];
    for j in 0..h {
        for i in 0..w {
            let set = |a: i64, b: i64| {
                a >= 0
                    && b >= 0
                    && (a as usize) < w
                    && (b as usize) < h
                    && mask.is_set(a as usize, b as usize)
            };
            let (a, b) = (i as i64, j as i64);
            out[j * w + i] =
                set(a, b) || set(a - 1, b) || set(a + 1, b) || set(a, b - 1) || set(a, b + 1);
        }
    }
    out
}

/// Refine `height0` (mm, over the bundle's object plane) photometrically, using the
/// captures listed in `captures` and the texture-space `mask`.
pub fn refine_height(
    bundle: &Bundle,
    captures: &[usize],
    height0: &FloatImage,
    mask: &GrayImage,
    opts: &RefineOptions,
    monitor: &dyn Monitor,
) -> Result<RefineResult, FitError> {
    let (w_full, h_full) = (height0.width, height0.height);
    if (mask.width, mask.height) != (w_full, h_full) {
        return Err(FitError::Invalid(
            "mask and height map differ in size".into(),
        ));
    }
    let m = &bundle.manifest;
    let plane = m.object_plane;
    let model = BasicModel::new(
        opts.globals.roughness_front,
        opts.globals.roughness_back,
        opts.globals.ior,
    )
    .map_err(|e| FitError::Invalid(e.to_string()))?;
    let mut cameras: Vec<(String, Camera)> = Vec::new();
    for c in &m.cameras {
        cameras.push((c.id.clone(), Camera::from_spec(c)?));
    }
    let mut current = height0.clone();
    let mut losses = Vec::new();
    let mut stage_starts = Vec::new();
    let total_steps: usize = opts.stages.iter().map(|s| s.iterations).sum();
    let mut step_no = 0usize;
    for stage in &opts.stages {
        stage_starts.push(losses.len());
        let ds = stage.downsample.max(1);
        let (w, h) = ((w_full / ds).max(4), (h_full / ds).max(4));
        let mut heights_img = resample_height(&current, w, h);
        let smask = resample_mask(mask, w, h);
        // Blurred photos for this stage (a bundle sharing the manifest).
        let mut images: Vec<RgbImage> = vec![RgbImage::new(1, 1); bundle.images.len()];
        {
            let wanted: Vec<bool> = (0..bundle.images.len())
                .map(|k| captures.contains(&k))
                .collect();
            crate::par::for_each_indexed(&mut images, |k, out| {
                if wanted[k] {
                    *out = blur(&bundle.images[k], stage.blur_px);
                }
            });
        }
        check_cancel(monitor)?;
        let staged = Bundle {
            manifest: bundle.manifest.clone(),
            images,
            masks: bundle.masks.clone(),
            raw: Vec::new(),
        };
        // The gather validated the captures (their camera and light exist); one that
        // did not resolve would be left out, never read through another camera.
        let views_of = |c: u32, lit: [bool; FRAMES]| -> Option<View<'_>> {
            let cap = m.captures.get(c as usize)?;
            let camera = cameras
                .iter()
                .find(|(id, _)| *id == cap.camera)
                .map(|(_, cam)| cam)?;
            Some(View {
                camera,
                light: m.light(&cap.light)?,
                image: staged.images.get(c as usize)?,
                lit,
            })
        };
        // Large steps: unknowns are the dilated mask's texels.
        let active = dilate(&smask);
        let graph = GridGraph::new(w, h, &active);
        if graph.is_empty() {
            return Err(FitError::Invalid("the mask is empty".into()));
        }
        let mut trip = graph.laplacian_triplets();
        let texel_mm = (plane.max[1] - plane.min[1]) / h as f64;
        let lambda = (stage.smoothing_mm / texel_mm).powi(2);
        for t in trip.iter_mut() {
            t.2 *= lambda;
        }
        for k in 0..graph.len() {
            trip.push((k, k, 1.0));
        }
        let solver = SpdSolver::factor(graph.len(), &trip)?;
        let apply = |x: &[f64]| -> Vec<f64> {
            // (I + λL) x, from the triplets.
            let mut y = vec![0.0; x.len()];
            for &(r, c, v) in &trip {
                y[r] += v * x[c];
            }
            y
        };
        let mut x: Vec<f64> = (0..graph.len())
            .map(|k| f64::from(heights_img.data[graph.texel(k)]))
            .collect();
        let x0: Vec<f64> = {
            let init = resample_height(height0, w, h);
            (0..graph.len())
                .map(|k| f64::from(init.data[graph.texel(k)]))
                .collect()
        };
        let mut u = apply(&x);
        let mut adam = Adam::new(graph.len(), stage.learning_rate_mm);
        adam.uniform = true;
        let mut lists: TexelLists = Vec::new();
        let mut scale = 1.0;
        for it in 0..stage.iterations {
            check_cancel(monitor)?;
            if it % opts.regather_every.max(1) == 0 {
                let o = gather(
                    &staged,
                    &heights_img,
                    &smask,
                    captures,
                    &opts.gather,
                    &super::Silent,
                )?;
                scale = median_radiance(o.obs.iter().flat_map(|x| x.radiance));
                lists = lists_of(&o);
            }
            let heights: Vec<f64> = heights_img.data.iter().map(|&v| f64::from(v)).collect();
            let (l, norm, grad) = loss_and_gradient(
                &heights,
                (w, h),
                &plane,
                &lists,
                &views_of,
                &model,
                opts.loss,
                scale,
                opts.fd_step_mm,
            );
            let n_active = graph.len() as f64;
            let anchor: f64 = x.iter().zip(&x0).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
                * opts.anchor_weight
                / n_active;
            let l_total = l / norm + anchor;
            losses.push(l_total);
            let frac = it as f64 / (stage.iterations.max(2) - 1) as f64;
            adam.learning_rate =
                stage.learning_rate_mm * opts.lr_final.clamp(1e-6, 1.0).powf(frac.min(1.0));
            step_no += 1;
            monitor.progress(
                "geometry",
                step_no as u64,
                total_steps as u64,
                Some(l_total),
            );
            let mut gx: Vec<f64> = (0..graph.len())
                .map(|k| {
                    grad[graph.texel(k)] / norm
                        + 2.0 * opts.anchor_weight * (x[k] - x0[k]) / n_active
                })
                .collect();
            solver.solve_in_place(&mut gx)?;
            adam.step(&mut u, &gx);
            x.copy_from_slice(&u);
            solver.solve_in_place(&mut x)?;
            for (k, &v) in x.iter().enumerate() {
                heights_img.data[graph.texel(k)] = v as f32;
            }
        }
        // Back to full resolution: the change made at this stage, upsampled.
        let start = resample_height(&current, w, h);
        let mut delta = FloatImage::new(w, h);
        for k in 0..w * h {
            delta.data[k] = heights_img.data[k] - start.data[k];
        }
        let up = resample_height(&delta, w_full, h_full);
        for k in 0..w_full * h_full {
            current.data[k] += up.data[k];
        }
    }
    Ok(RefineResult {
        height_mm: current,
        losses,
        stage_starts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{metrics, testkit, Silent};
    use crate::material::ModelKind;

    #[test]
    fn height_gradient_matches_differences_of_the_total_loss() {
        let p = testkit::problem(ModelKind::Basic, 16, 1);
        let b = &p.bundle;
        let (w, h) = (p.truth.width, p.truth.height);
        let o = p.observations();
        let lists = lists_of(&o);
        let cams: Vec<(String, Camera)> = b
            .manifest
            .cameras
            .iter()
            .map(|c| (c.id.clone(), Camera::from_spec(c).unwrap()))
            .collect();
        let views_of = |c: u32, lit: [bool; FRAMES]| {
            let cap = &b.manifest.captures[c as usize];
            Some(View {
                camera: &cams.iter().find(|(id, _)| *id == cap.camera).unwrap().1,
                light: b.manifest.light(&cap.light).unwrap(),
                image: &b.images[c as usize],
                lit,
            })
        };
        let model = BasicModel::new(0.3, 0.4, 1.5).unwrap();
        // Off the optimum: heights offset by a smooth bump.
        let heights: Vec<f64> = (0..w * h)
            .map(|k| f64::from(p.truth.height_mm.data[k]) + 0.4 * (((k % w) as f64) * 0.3).sin())
            .collect();
        let scale = 0.05;
        let (l0, _, grad) = loss_and_gradient(
            &heights,
            (w, h),
            &b.manifest.object_plane,
            &lists,
            &views_of,
            &model,
            LossKind::L2,
            scale,
            2e-5,
        );
        assert!(l0 > 0.0);
        // The weights of L2 are constant, so the total loss is a plain function of heights.
        let total = |hs: &[f64]| {
            loss_and_gradient(
                hs,
                (w, h),
                &b.manifest.object_plane,
                &lists,
                &views_of,
                &model,
                LossKind::L2,
                scale,
                2e-5,
            )
            .0
        };
        let mut checked = 0;
        for &t in o.texels.iter().step_by(5).take(8) {
            let t = t as usize;
            let e = 1e-4;
            let (mut hp, mut hm) = (heights.clone(), heights.clone());
            hp[t] += e;
            hm[t] -= e;
            let fd = (total(&hp) - total(&hm)) / (2.0 * e);
            let tol = 0.02 * fd.abs().max(grad[t].abs()) + 1e-6 * l0;
            assert!(
                (fd - grad[t]).abs() < tol,
                "texel {t}: analytic {} vs central {fd}",
                grad[t]
            );
            checked += 1;
        }
        assert_eq!(checked, 8);
    }

    /// A 32² basic leaf refined from a flat start with the true globals and `opts`' other
    /// settings: the problem, the flat start and the refined heights.
    fn refine_from_flat(opts: RefineOptions) -> (testkit::Problem, FloatImage, RefineResult) {
        let p = testkit::problem(ModelKind::Basic, 32, 1);
        let all: Vec<usize> = (0..p.bundle.manifest.captures.len()).collect();
        let flat = FloatImage::new(p.truth.width, p.truth.height);
        let opts = RefineOptions {
            globals: BasicGlobals {
                roughness_front: 0.2,
                roughness_back: 0.45,
                ior: 1.45,
            },
            ..opts
        };
        let r = refine_height(&p.bundle, &all, &flat, &p.truth.mask, &opts, &Silent).unwrap();
        (p, flat, r)
    }

    #[test]
    fn refinement_recovers_a_curl_from_a_flat_start() {
        let (p, flat, r) = refine_from_flat(RefineOptions::default());
        let plane = p.truth.object_plane;
        let before = metrics::hausdorff_mm(&flat, &p.truth.height_mm, &p.truth.mask, &plane);
        let after = metrics::hausdorff_mm(&r.height_mm, &p.truth.height_mm, &p.truth.mask, &plane);
        let rmse = metrics::height_rmse_mm(&r.height_mm, &p.truth.height_mm, &p.truth.mask);
        eprintln!("flat start: Hausdorff {before:.3} mm → {after:.3} mm, RMSE {rmse:.3} mm; loss {:.4} → {:.4}", r.losses[0], r.losses.last().unwrap());
        assert!(after < 0.5 * before, "{before} → {after}");
    }

    #[test]
    fn a_strong_anchor_holds_the_initial_shape() {
        // With the spring dominating, a refinement from a flat start must stay near flat
        // where one without it moves.
        let moved = |anchor_weight: f64| {
            let (p, flat, r) = refine_from_flat(RefineOptions {
                anchor_weight,
                stages: vec![Stage {
                    downsample: 2,
                    blur_px: 1.0,
                    smoothing_mm: 12.0,
                    iterations: 20,
                    learning_rate_mm: 0.2,
                }],
                ..Default::default()
            });
            metrics::height_rmse_mm(&r.height_mm, &flat, &p.truth.mask)
        };
        let (free, held) = (moved(0.0), moved(1e4));
        eprintln!("RMS change from flat: free {free:.4} mm, anchored {held:.4} mm");
        assert!(free > 0.2, "{free}");
        assert!(held < 0.1 * free, "{held} vs {free}");
    }
}
