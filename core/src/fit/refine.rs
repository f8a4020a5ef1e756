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
//! its 3×3 neighbourhood. Its gradient: by the envelope theorem the profile loss's
//! derivative is the partial one at the eliminated albedos; each quarter's coefficients
//! depend on its patch only through three numbers linear in the patch's corner heights —
//! its height and the patch's two height differences — so per view and quarter three
//! forward differences (and one of the photo sample in the centre's height) give, by the
//! chain rule, the derivative in all nine heights (five forward differences of whole
//! quarters per quarter would be needed otherwise). The loss weights are held fixed at
//! the unperturbed prediction; visibility (which captures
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
//! jittering at the step size, a random walk where the gradient is mostly noise). A
//! stage's photos are blurred by its `blur_px`, or by more where its texels are larger in
//! a camera than the blur covers (`obs`, "The photo at the texel's scale": the blur the
//! material phases' gather adds for that grid). At `--resolution 256` in the paper rig
//! the schedule's 2 and 1 px already exceed it (1.8 and 0.8 px at the stages' 64 and
//! 128 texels); at 64 the stages' 16, 32 and 64 texels need 7.7, 3.7 and 1.8 px.
//!
//! # The overall height
//! Every texel's gradient carries a small share of the sheet's overall height (how the
//! views register against each other), which Adam, its steps normalised per texel and
//! ruled by the detail the photos show, moves only slowly: on `example:leaf` a refinement
//! once ended 0.31 mm above the truth with its shape about that offset right to 0.025 mm
//! rms, where the loss itself was 40 % lower 0.3 mm down. So each stage ends with a 1-D
//! search over a global offset of its heights, on the same loss (spring included),
//! visibility held (`offset_search`: a few loss evaluations, each about a fifth of a
//! step).
//!
//! # An optional spring to the initial shape
//! `anchor_weight` adds `ρ · mean((x − x₀)²)` (mm²): on a plain, nearly flat sheet the
//! photos hardly see the sheet's overall height, which then drifts;
//! [`super::pipeline::geometry_phase`] refines with and without it through the coarser
//! stages and goes on with the shape the full-resolution photometric loss prefers.

use super::adam::{decay_factor, Adam};
use super::basic::{frame_coefficients, BasicGlobals};
use super::loss::{median_radiance, LossKind};
use super::obs::{
    gather, lobe_of_sides, quarter_corners, quarter_frame, texel_prefilter_sigma_px, GatherOptions,
    QuarterPatch, DA_WEIGHTS, DB_WEIGHTS, FRAMES, Z_WEIGHTS,
};
use super::sparse::{GridGraph, SpdSolver};
use super::{check_cancel, FitError, Monitor};
use crate::bsdf::basic::BasicModel;
use crate::bundle::{Bundle, LightSpec, ObjectPlane};
use crate::geometry::Camera;
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::math::floor_index;
use glam::DVec3;

/// One coarse-to-fine stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage {
    /// The height map is refined at `1/downsample` of the target resolution.
    pub downsample: usize,
    /// Gaussian blur of the photos, pixels (standard deviation); more where the stage's
    /// texels need it (module doc, "Coarse to fine").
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
    /// The shape the spring pulls toward (over the same plane, any size); `None`: the
    /// refinement's start.
    pub anchor_to: Option<FloatImage>,
    /// First step of the search over the sheet's overall height after each stage, mm
    /// (module docs, "The overall height"); 0: no search.
    pub offset_step_mm: f64,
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
            gather: GatherOptions {
                texel_prefilter: false,
                ..Default::default()
            },
            fd_step_mm: 1e-3,
            lr_final: 0.2,
            anchor_weight: 0.0,
            anchor_to: None,
            offset_step_mm: 0.05,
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
            let (i0, j0) = (floor_index(u), floor_index(v));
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

/// The per-channel albedo solution of a texel from its observations' lobes and
/// coefficients `(l, b, a)` and photos, for fixed weights: the weighted least-squares
/// `x_lc` of `b + a · x ≈ y`, clamped to `[0, 1]` (`fit::basic`).
fn solve_albedos(
    coef: &[(usize, [f64; 3], [f64; 3])],
    y: &[[f64; 3]],
    weights: &[[f64; 3]],
) -> [[f64; 3]; 3] {
    let (mut num, mut den) = ([[0.0; 3]; 3], [[0.0; 3]; 3]);
    for (((l, b, a), y), w) in coef.iter().zip(y).zip(weights) {
        for c in 0..3 {
            num[*l][c] += w[c] * a[c] * (y[c] - b[c]);
            den[*l][c] += w[c] * a[c] * a[c];
        }
    }
    [0, 1, 2].map(|l| {
        [0, 1, 2].map(|c| {
            if den[l][c] > 0.0 {
                (num[l][c] / den[l][c]).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
    })
}

/// Quarter `q` of a texel seen in view `v` with the quarter's patch at height `z` and
/// height differences `(da, db)`.
fn observe_quarter(
    model: &BasicModel<f64>,
    v: &View,
    patch: &QuarterPatch,
    q: usize,
    (z, da, db): (f64, f64, f64),
) -> Option<Quarter> {
    let xn = patch.point_normal(z, da, db);
    let f = quarter_frame(v.light, v.camera.center_world(), xn, v.lit[q])?;
    let (b, a) = frame_coefficients(model, f.wi, f.wo, f.irradiance);
    Some(Quarter {
        b,
        a,
        sides: (f.wi.z > 0.0, f.wo.z > 0.0),
    })
}

/// The photo of view `v` at the projection of the texel centre `(x, y)` (mm) at height
/// `z`.
fn photo_at(v: &View, [x, y]: [f64; 2], z: f64) -> Option<[f64; 3]> {
    let px = v.camera.project(DVec3::new(x, y, z))?;
    crate::color::sample_bilinear(v.image, px.x, px.y)
}

/// One view's terms of a texel's loss: the observation's lobe, coefficients summed over
/// the quarters and photo, and their derivatives — per quarter in its patch's height
/// differences `(da, db)` and its height `z`, and the photo's in the centre's height.
struct ViewTerms {
    lobe: usize,
    b: [f64; 3],
    a: [f64; 3],
    y: [f64; 3],
    /// Per quarter: `(∂b/∂da, ∂a/∂da, ∂b/∂db, ∂a/∂db, ∂b/∂z, ∂a/∂z)`.
    d_quarters: [[[f64; 3]; 6]; FRAMES],
    dy_dh: [f64; 3],
}

/// A view's [`ViewTerms`] by forward differences of step `fd`; `None` if the view is lost
/// at the base heights (a quarter or the photo out of reach, or the quarters on different
/// sides). A difference whose step loses the quarter or flips its sides counts as zero.
fn view_terms(
    model: &BasicModel<f64>,
    v: &View,
    patches: &[(QuarterPatch, (f64, f64, f64)); FRAMES],
    centre: ([f64; 2], f64),
    fd: Option<f64>,
) -> Option<ViewTerms> {
    let mut t = ViewTerms {
        lobe: 0,
        b: [0.0; 3],
        a: [0.0; 3],
        y: photo_at(v, centre.0, centre.1)?,
        d_quarters: [[[0.0; 3]; 6]; FRAMES],
        dy_dh: [0.0; 3],
    };
    let mut sides = None;
    for (q, (patch, (z, da, db))) in patches.iter().enumerate() {
        let base = observe_quarter(model, v, patch, q, (*z, *da, *db))?;
        if *sides.get_or_insert(base.sides) != base.sides {
            return None;
        }
        for c in 0..3 {
            t.b[c] += base.b[c];
            t.a[c] += base.a[c];
        }
        let Some(fd) = fd else { continue };
        for (k, p) in [(*z, da + fd, *db), (*z, *da, db + fd), (z + fd, *da, *db)]
            .into_iter()
            .enumerate()
        {
            let Some(moved) =
                observe_quarter(model, v, patch, q, p).filter(|m| m.sides == base.sides)
            else {
                continue;
            };
            for c in 0..3 {
                t.d_quarters[q][2 * k][c] = (moved.b[c] - base.b[c]) / fd;
                t.d_quarters[q][2 * k + 1][c] = (moved.a[c] - base.a[c]) / fd;
            }
        }
    }
    let (lit_front, seen_front) = sides?;
    t.lobe = lobe_of_sides(lit_front, seen_front);
    if let Some(fd) = fd {
        if let Some(y1) = photo_at(v, centre.0, centre.1 + fd) {
            t.dy_dh = [0, 1, 2].map(|c| (y1[c] - t.y[c]) / fd);
        }
    }
    Some(t)
}

/// The loss of the current heights and its gradient with respect to every texel's height
/// (`w · h`, zero where not involved), over the texels observed in `lists` (each with its
/// captures and their lit quarters). With `fd_mm` `None` the loss alone (the gradient
/// zero).
///
/// Per texel the loss is the closed-form profile loss `Σ w (b + a · x − y)²` (albedos `x`
/// eliminated, the weights fixed). By the envelope theorem its derivative in a height is
/// `Σ 2 w r (∂b + x ∂a − ∂y)` at the eliminated albedos, `r` the residual. `b` and `a`
/// sum over the quarters, each a function of its point's height `z` and its patch's
/// height differences `(da, db)` (the normal), all three linear in the patch's four corner
/// heights ([`QuarterPatch`]); `y`, the photo at the centre's projection, moves with the
/// centre's height (registration).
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
    fd_mm: Option<f64>,
) -> (f64, f64, Vec<f64>) {
    // Per listed texel: loss, norm, and the derivatives for the 3×3 neighbourhood
    // (row-major, offsets −1..=1), the heights its quarters depend on.
    let mut out: Vec<(f64, f64, [f64; 9])> = vec![(0.0, 0.0, [0.0; 9]); lists.len()];
    crate::par::for_each_indexed(&mut out, |k, slot| {
        let (t, caps) = &lists[k];
        let t = *t as usize;
        let (i, j) = (t % w, t / w);
        let corners: [[(usize, usize); 4]; FRAMES] =
            std::array::from_fn(|q| quarter_corners(w, h, i, j, q));
        let patches: [(QuarterPatch, (f64, f64, f64)); FRAMES] = std::array::from_fn(|q| {
            let hs = corners[q].map(|(a, b)| heights[b * w + a]);
            (
                QuarterPatch::new(plane, w, h, i, j, q),
                QuarterPatch::params(&hs),
            )
        });
        let centre = (plane.texel_center_mm(i, j, w, h), heights[t]);
        let terms: Vec<ViewTerms> = caps
            .iter()
            .filter_map(|&(c, lit)| views_of(c, lit))
            .filter_map(|v| view_terms(model, &v, &patches, centre, fd_mm))
            .collect();
        if terms.is_empty() {
            return;
        }
        // Weights from the photo, its values floored at 2 % of the median: the cameras'
        // read noise, so dark pixels do not dominate a relative loss.
        let weights: Vec<[f64; 3]> = terms
            .iter()
            .map(|o| o.y.map(|r| loss.weight(r.max(0.02 * scale), scale)))
            .collect();
        let coef: Vec<(usize, [f64; 3], [f64; 3])> =
            terms.iter().map(|o| (o.lobe, o.b, o.a)).collect();
        let ys: Vec<[f64; 3]> = terms.iter().map(|o| o.y).collect();
        let x = solve_albedos(&coef, &ys, &weights);
        let (mut l0, mut norm) = (0.0, 0.0);
        let mut d = [0.0; 9];
        let offset = |(a, b): (usize, usize)| (b + 1 - j) * 3 + (a + 1 - i);
        for (o, wt) in terms.iter().zip(&weights) {
            for c in 0..3 {
                let xl = x[o.lobe][c];
                let r = o.b[c] + o.a[c] * xl - o.y[c];
                l0 += wt[c] * r * r;
                norm += wt[c] * o.y[c] * o.y[c];
                let g = 2.0 * wt[c] * r;
                for (q, dq) in o.d_quarters.iter().enumerate() {
                    let d_da = dq[0][c] + xl * dq[1][c];
                    let d_db = dq[2][c] + xl * dq[3][c];
                    let d_z = dq[4][c] + xl * dq[5][c];
                    for (n, &corner) in corners[q].iter().enumerate() {
                        d[offset(corner)] +=
                            g * (d_da * DA_WEIGHTS[n] + d_db * DB_WEIGHTS[n] + d_z * Z_WEIGHTS[n]);
                    }
                }
                d[4] -= g * o.dy_dh[c];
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

/// The offset `δ` (mm) that lowers `f(δ)` most, from `f(0)`: a step of `step` both ways,
/// doubling downhill while the loss falls (at most six doublings), then the vertex of the
/// parabola through the last three points; the best point evaluated is returned (0 if
/// none is lower, or `step` is 0).
fn offset_search(f: impl Fn(f64) -> f64, step: f64) -> f64 {
    if step <= 0.0 {
        return 0.0;
    }
    let f0 = f(0.0);
    let (fp, fm) = (f(step), f(-step));
    if !(fp < f0 || fm < f0) {
        // Bracketed at 0: the parabola's vertex, if it is lower.
        let den = fp + fm - 2.0 * f0;
        if den > 0.0 {
            let v = 0.5 * step * (fm - fp) / den;
            let fv = f(v);
            if fv < f0 {
                return v;
            }
        }
        return 0.0;
    }
    let dir = if fp < fm { 1.0 } else { -1.0 };
    // Points along the downhill direction: (δ, f), the last one the lowest so far.
    let mut pts = vec![(0.0, f0), (dir * step, fp.min(fm))];
    let mut s = step;
    for _ in 0..6 {
        s *= 2.0;
        let d = dir * s;
        let fd = f(d);
        pts.push((d, fd));
        if fd >= pts[pts.len() - 2].1 {
            break;
        }
    }
    let (best_d, best_f) =
        pts.iter()
            .copied()
            .fold((0.0, f64::INFINITY), |b, p| if p.1 < b.1 { p } else { b });
    // The parabola through the best point and its neighbours.
    let k = pts.iter().position(|p| p.0 == best_d).unwrap_or(0);
    if k > 0 && k + 1 < pts.len() {
        let ((a, fa), (b, fb), (c, fc)) = (pts[k - 1], pts[k], pts[k + 1]);
        let num = (b - a).powi(2) * (fb - fc) - (b - c).powi(2) * (fb - fa);
        let den = (b - a) * (fb - fc) - (b - c) * (fb - fa);
        if den.abs() > 0.0 {
            let v = b - 0.5 * num / den;
            if v.is_finite() && (v - a) * (v - c) < 0.0 {
                let fv = f(v);
                if fv < best_f {
                    return v;
                }
            }
        }
    }
    best_d
}

/// The one-texel (4-neighbour) dilation of `mask`: the refinement's unknowns.
pub(crate) fn dilate(mask: &GrayImage) -> Vec<bool> {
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
        // Blurred photos for this stage (a bundle sharing the manifest): the stage's blur,
        // or more where the stage's texels are larger than it in a camera (the gather's
        // texel prefilter, `obs::texel_prefilter_sigma_px`, for this stage's grid).
        let mut images: Vec<RgbImage> = vec![RgbImage::new(1, 1); bundle.images.len()];
        {
            let sigma: Vec<Option<f64>> = (0..bundle.images.len())
                .map(|k| {
                    let cap = m.captures.get(k).filter(|_| captures.contains(&k))?;
                    let texel = cameras
                        .iter()
                        .find(|(id, _)| *id == cap.camera)
                        .map_or(0.0, |(_, cam)| {
                            texel_prefilter_sigma_px(cam, &m.object_plane, w, h)
                        });
                    Some(stage.blur_px.max(texel))
                })
                .collect();
            crate::par::for_each_indexed(&mut images, |k, out| {
                if let Some(s) = sigma[k] {
                    *out = bundle.images[k].blurred(s);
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
            let init = resample_height(opts.anchor_to.as_ref().unwrap_or(height0), w, h);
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
                Some(opts.fd_step_mm),
            );
            let n_active = graph.len() as f64;
            let l_total = l / norm + anchor_term(&x, &x0, 0.0, opts.anchor_weight);
            losses.push(l_total);
            adam.learning_rate =
                stage.learning_rate_mm * decay_factor(it, stage.iterations, opts.lr_final, 0.0);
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
        // The sheet's overall height (module docs, "The overall height").
        let objective = |delta: f64| -> f64 {
            let hs: Vec<f64> = heights_img
                .data
                .iter()
                .map(|&v| f64::from(v) + delta)
                .collect();
            let (l, norm, _) = loss_and_gradient(
                &hs,
                (w, h),
                &plane,
                &lists,
                &views_of,
                &model,
                opts.loss,
                scale,
                None,
            );
            l / norm + anchor_term(&x, &x0, delta, opts.anchor_weight)
        };
        let delta = offset_search(objective, opts.offset_step_mm);
        for v in heights_img.data.iter_mut() {
            *v += delta as f32;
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

/// The anchor's share of the refinement's loss: `weight · mean_k (x_k + delta − x0_k)²`
/// over the active texels (`delta`: a shift of the whole sheet, the offset search's).
fn anchor_term(x: &[f64], x0: &[f64], delta: f64, weight: f64) -> f64 {
    let sum: f64 = x.iter().zip(x0).map(|(a, b)| (a + delta - b).powi(2)).sum();
    sum * weight / x.len().max(1) as f64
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
            Some(2e-5),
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
                Some(2e-5),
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

    #[test]
    fn offset_search_finds_the_minimum_of_a_valley_and_keeps_a_flat_loss() {
        // A parabola with its minimum 0.37 below: reached by doubling then the vertex.
        let d = offset_search(|x: f64| (x + 0.37).powi(2) + 1.0, 0.05);
        assert!((d + 0.37).abs() < 1e-9, "{d}");
        // Bracketed at the start: the vertex in between.
        let d = offset_search(|x: f64| (x - 0.01).powi(2), 0.05);
        assert!((d - 0.01).abs() < 1e-9, "{d}");
        // Nothing lower anywhere: no move.
        assert_eq!(offset_search(|_| 2.0, 0.05), 0.0);
        assert_eq!(offset_search(|x: f64| x.abs(), 0.05), 0.0);
        // Disabled.
        assert_eq!(offset_search(|x: f64| (x + 1.0).powi(2), 0.0), 0.0);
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
