//! The initial geometry (paper Sec. 6.1): 3-D edge points triangulated from the front
//! cameras' masks, a smooth height map through them (a Laplace solve), and the consensus
//! mask in texture space.
//!
//! # Edges, sub-pixel
//! Each front mask (set ≥ 128) is blurred with a Gaussian (σ = `blur_sigma_px`, 1 px by
//! default) and read bilinearly, pixel centres at integers: a continuous function `m(p)`
//! whose ½-level line is the object's outline to a fraction of a pixel (for a straight
//! boundary the blurred staircase of a point-sampled mask crosses ½ on the true edge; on a
//! curved one the shift is about `σ²κ/2`). Structures thinner than about a pixel (a leaf's
//! petiole seen from afar) blur below ½ and vanish, which is what we want: they carry no
//! reliable edge. An *edge pixel* is an object pixel with a background 4-neighbour inside
//! the image (an object cut by the image border has no edge there); its edge point is the
//! ½-crossing of `m` along the gradient through the pixel centre.
//!
//! # Sub-pixel edges from the photos
//! A point-sampled mask places a near-axis-aligned straight edge only to ±½ px: its
//! staircase steps are longer than the blur, so the located edge sits still for many rows
//! and then jumps (on the paper rig, ±¼ mm of height, correlated along the whole edge —
//! a straight petiole comes out level). The photos are not point-sampled: a pixel on the
//! outline integrates object and background, so its value is
//! `I = c·I_in + (1 − c)·I_out` with `c` the covered fraction of the pixel. Where an
//! *edge image* of the camera is given (the caller passes the sum of the camera's
//! training photos' luminance, [`edge_images`]), every pixel on the mask's outline (set
//! with an unset 4-neighbour, or the reverse) takes `c` from it: `I_in` and `I_out` are
//! the medians of the edge image over the pixels within `coverage_radius_px` that are
//! surely object (set, with all 8 neighbours set: wholly covered) or surely background.
//! The mask decided which side of ½ the pixel's centre is on, so `c` is clamped to
//! `[½, 1]` for a set pixel and `[0, ½]` for an unset one: the photo moves the edge within
//! its pixel, never by a pixel. Where the two levels are too close to tell apart (less
//! than [`MIN_CONTRAST`] of the larger), or either is missing, the pixel keeps its mask
//! value. `m` is then the blur of this coverage map; for a straight edge the blurred
//! exact coverage crosses ½ on the true edge. Texture near the outline biases `c` (the
//! reference pixels are 1–3 px inside); summing the luminance over all lights averages
//! out shading and noise.
//!
//! # Epipolar search and consensus
//! The ray of an edge point of reference view A is parametrised by world height `z`
//! (`bundle.md`: the object near `z = 0`, front toward `+z`) over `[z_min_mm, z_max_mm]`.
//! In every other front view V the ray's image is an epipolar segment; it is sampled every
//! `step_px` pixels and each sign change of `m_V − ½` is refined by bisection to a crossing
//! height `z_V`. A crossing also gets its *sensitivity* `k_V` (px/mm): how fast the ray's
//! image moves across V's edge (along the edge normal) per mm of height; `1/|k_V|` is the
//! height error per pixel of edge error, large where the edge runs along the epipolar line.
//!
//! For each combination of one crossing per view, the heights are fused by inverse variance,
//! `z* = Σ k_V² z_V / Σ k_V²`, and the 3-D point `X(z*)` is kept only where it lies on
//! *every* view's edge: its distance to V's ½-line, `(m_V − ½)/|∇m_V|` at its image, is at
//! most `tolerance_px` in all views, and the fused height is determined well enough
//! (`√Σ k_V² ≥ min_sensitivity_px_per_mm`). An edge point with no such combination (hidden
//! in some view, or a false crossing) gives nothing; one with several that disagree is
//! ambiguous and dropped. Every front view serves as the reference in turn and the points
//! are pooled.
//!
//! Outliers: a pooled point is dropped when it has fewer than 3 others within
//! `outlier_radius_mm` (in `x, y`), or when its height is farther than
//! `max(outlier_mm, 3 · 1.4826 · MAD)` from their median.
//!
//! # Laplace solve
//! The points are projected to the base plane and binned into texels (mean height per
//! texel). The height map minimises
//! `Σ_edges (h_a − h_b)² + edge_weight · Σ_constrained (h_t − c_t)²`
//! over the whole texture (4-neighbour edges of the [`GridGraph`]): soft constraints, so
//! that the edge heights' noise is smoothed a little along the outline instead of being
//! pinned, and the interior (and everything outside the object) is harmonic. The normal
//! equations `(L + W) h = W c` are solved with [`SpdSolver`].
//!
//! # Consensus mask
//! Texel `t` with centre `(x, y)` is set when its surface point `(x, y, h_t)` projects into
//! the object in every camera with a mask (front and back) whose image contains it, and
//! at least two images contain it. The mask is read at the nearest pixel.

use super::super::sparse::{GridGraph, SpdSolver};
use super::super::{check_cancel, FitError, Monitor};
use crate::bundle::{Manifest, Side};
use crate::geometry::Camera;
use crate::image::{FloatImage, GrayImage};
use crate::math::floor_index;
use glam::{DVec2, DVec3};
use std::collections::BTreeMap;

/// Settings of [`initial_geometry`] (module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct InitOptions {
    /// Height range searched along each edge ray, mm (world `z`).
    pub z_min_mm: f64,
    pub z_max_mm: f64,
    /// How far (px) a triangulated point may lie from each view's edge.
    pub tolerance_px: f64,
    /// Gaussian blur of the masks before edge location, px.
    pub blur_sigma_px: f64,
    /// Sampling step along the epipolar segments, px.
    pub step_px: f64,
    /// Smallest combined sensitivity `√Σ k_V²` (px of edge motion per mm of height).
    pub min_sensitivity_px_per_mm: f64,
    /// Neighbourhood radius (mm, in `x, y`) of the outlier test.
    pub outlier_radius_mm: f64,
    /// Smallest height deviation (mm) from the neighbours' median that makes an outlier.
    pub outlier_mm: f64,
    /// Weight of an edge texel's height constraint against the Laplacian's unit edges
    /// (1: the edge heights are smoothed a little along the outline; large: pinned).
    pub edge_weight: f64,
    /// Fewest 3-D edge points (after outlier removal) accepted.
    pub min_edge_points: usize,
    /// Window radius (px) of the object and background levels used to read an outline
    /// pixel's coverage from the camera's edge image (module doc); 0 ignores the images.
    pub coverage_radius_px: usize,
}

impl Default for InitOptions {
    fn default() -> Self {
        Self {
            z_min_mm: -30.0,
            z_max_mm: 30.0,
            tolerance_px: 1.0,
            blur_sigma_px: 1.0,
            step_px: 0.5,
            min_sensitivity_px_per_mm: 0.25,
            outlier_radius_mm: 3.0,
            outlier_mm: 1.0,
            edge_weight: 1.0,
            min_edge_points: 20,
            coverage_radius_px: 3,
        }
    }
}

/// Counts from the steps of [`initial_geometry`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InitStats {
    /// Edge pixels over all front views.
    pub edge_pixels: usize,
    /// Edge points that all front views agreed on (pooled, before outlier removal).
    pub triangulated: usize,
    /// Points kept after outlier removal (`edge_points_mm.len()`).
    pub kept: usize,
    /// Texels holding at least one edge point (the Laplace solve's constraints).
    pub constrained_texels: usize,
    /// Cameras whose masks voted in the consensus mask.
    pub mask_cameras: usize,
}

/// The result of [`initial_geometry`].
#[derive(Clone, Debug, PartialEq)]
pub struct InitialGeometry {
    /// Smooth height map (mm) over the object plane, `width × height` texels.
    pub height_mm: FloatImage,
    /// Consensus mask in texture space (255 = object).
    pub mask: GrayImage,
    /// The 3-D edge points (world, mm) the height map was fitted to.
    pub edge_points_mm: Vec<[f64; 3]>,
    pub stats: InitStats,
}

/// The initial height map and consensus mask of a `width × height` texture over
/// `manifest.object_plane`, from the cameras' masks (by camera id; every front camera
/// needs one, back cameras' masks are used for the consensus mask where present) and,
/// where given, their edge images (by camera id, each its mask's size; [`edge_images`]).
/// See the module doc.
pub fn initial_geometry(
    manifest: &Manifest,
    masks: &BTreeMap<String, GrayImage>,
    edge_images: &BTreeMap<String, FloatImage>,
    width: usize,
    height: usize,
    opts: &InitOptions,
    monitor: &dyn Monitor,
) -> Result<InitialGeometry, FitError> {
    check_options(opts)?;
    if width == 0 || height == 0 {
        return Err(FitError::Invalid(format!(
            "texture size {width}×{height} is empty"
        )));
    }
    let mut views = Vec::new();
    for spec in &manifest.cameras {
        let cam = Camera::from_spec(spec)?;
        let mask = match masks.get(&spec.id) {
            Some(m) => m,
            None if spec.side == Side::Front => {
                return Err(FitError::Bundle(format!(
                "no mask for front camera `{}` (the initial geometry needs one per front camera)",
                spec.id
            )))
            }
            None => continue,
        };
        if (mask.width, mask.height) != (cam.width as usize, cam.height as usize)
            || mask.data.len() != mask.width * mask.height
        {
            return Err(FitError::Bundle(format!(
                "mask of camera `{}` is {}×{}, the camera's image {}×{}",
                spec.id, mask.width, mask.height, cam.width, cam.height
            )));
        }
        let image = match edge_images.get(&spec.id) {
            Some(img)
                if (img.width, img.height) != (mask.width, mask.height)
                    || img.data.len() != img.width * img.height =>
            {
                return Err(FitError::Bundle(format!(
                    "edge image of camera `{}` is {}×{}, its mask {}×{}",
                    spec.id, img.width, img.height, mask.width, mask.height
                )))
            }
            Some(img) if opts.coverage_radius_px > 0 => Some(img),
            _ => None,
        };
        views.push((cam, mask, image));
    }
    let fronts: Vec<View> = views
        .iter()
        .filter(|(c, _, _)| c.side == Side::Front)
        .map(|(c, m, img)| View::new(c, m, *img, opts))
        .collect();
    if fronts.len() < 2 {
        return Err(FitError::Bundle(format!(
            "the initial geometry triangulates mask edges between front cameras and needs at least 2; the bundle has {}",
            fronts.len()
        )));
    }
    let phase = "initial geometry";
    let total = fronts.len() as u64 + 2;
    monitor.progress(phase, 0, total, None);

    let mut stats = InitStats::default();
    let mut points: Vec<EdgePoint> = Vec::new();
    for (a, reference) in fronts.iter().enumerate() {
        check_cancel(monitor)?;
        let edges = reference.edge_points();
        stats.edge_pixels += edges.len();
        let others: Vec<&View> = fronts
            .iter()
            .enumerate()
            .filter(|&(b, _)| b != a)
            .map(|(_, v)| v)
            .collect();
        let mut found: Vec<Option<EdgePoint>> = vec![None; edges.len()];
        crate::par::for_each_indexed(&mut found, |k, out| {
            if !monitor.cancelled() {
                *out = triangulate(reference, &others, edges[k], opts);
            }
        });
        check_cancel(monitor)?;
        points.extend(found.into_iter().flatten());
        monitor.progress(phase, a as u64 + 1, total, None);
    }
    stats.triangulated = points.len();
    let points = remove_outliers(&points, opts);
    stats.kept = points.len();
    if points.len() < opts.min_edge_points {
        return Err(FitError::Invalid(format!(
            "only {} 3-D edge points were found where all {} front views agree (need {}): \
             do the masks match the cameras, and does the object lie within z ∈ [{}, {}] mm?",
            points.len(),
            fronts.len(),
            opts.min_edge_points,
            opts.z_min_mm,
            opts.z_max_mm
        )));
    }

    let (height_mm, constrained) = laplace_heights(manifest, &points, width, height, opts)?;
    stats.constrained_texels = constrained;
    check_cancel(monitor)?;
    monitor.progress(phase, total - 1, total, None);

    let cams: Vec<(&Camera, &GrayImage)> = views.iter().map(|(c, m, _)| (c, *m)).collect();
    stats.mask_cameras = cams.len();
    let mask = consensus_mask(manifest, &height_mm, &cams);
    monitor.progress(phase, total, total, None);
    Ok(InitialGeometry {
        height_mm,
        mask,
        edge_points_mm: points.iter().map(|e| e.p).collect(),
        stats,
    })
}

fn check_options(o: &InitOptions) -> Result<(), FitError> {
    let bad = |field: &str, why: &str| Err(FitError::Invalid(format!("{field}: {why}")));
    let positive = [
        ("tolerance_px", o.tolerance_px),
        ("blur_sigma_px", o.blur_sigma_px),
        ("step_px", o.step_px),
        ("outlier_radius_mm", o.outlier_radius_mm),
        ("edge_weight", o.edge_weight),
    ];
    for (name, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return bad(name, &format!("{v} is not a positive number"));
        }
    }
    for (name, v) in [
        ("min_sensitivity_px_per_mm", o.min_sensitivity_px_per_mm),
        ("outlier_mm", o.outlier_mm),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return bad(name, &format!("{v} is not a non-negative number"));
        }
    }
    if !(o.z_min_mm.is_finite() && o.z_max_mm.is_finite() && o.z_min_mm < o.z_max_mm) {
        return bad(
            "z_min_mm/z_max_mm",
            &format!("[{}, {}] is not a height range", o.z_min_mm, o.z_max_mm),
        );
    }
    Ok(())
}

/// The smallest mask-gradient magnitude (per px) at which an edge is located.
const MIN_GRADIENT: f64 = 0.05;
/// Most crossings per view kept along one epipolar segment.
const MAX_CROSSINGS: usize = 8;

/// A camera with its blurred mask.
struct View<'a> {
    cam: &'a Camera,
    mask: &'a GrayImage,
    w: usize,
    h: usize,
    soft: Vec<f32>,
}

impl<'a> View<'a> {
    fn new(
        cam: &'a Camera,
        mask: &'a GrayImage,
        edge_image: Option<&FloatImage>,
        opts: &InitOptions,
    ) -> Self {
        let (w, h) = (mask.width, mask.height);
        let src = match edge_image {
            Some(img) => coverage(mask, img, opts.coverage_radius_px),
            None => binary(mask),
        };
        View {
            cam,
            mask,
            w,
            h,
            soft: gaussian_blur(&src, w, h, opts.blur_sigma_px),
        }
    }

    fn is_set(&self, i: usize, j: usize) -> bool {
        self.mask.data[j * self.w + i] >= 128
    }

    /// The blurred mask at a continuous pixel position; `None` outside the pixel centres'
    /// hull.
    fn m(&self, p: DVec2) -> Option<f64> {
        let (x, y) = (p.x, p.y);
        if !(x >= 0.0 && y >= 0.0 && x <= (self.w - 1) as f64 && y <= (self.h - 1) as f64) {
            return None;
        }
        let (i, j) = (
            floor_index(x).min(self.w.saturating_sub(2)),
            floor_index(y).min(self.h.saturating_sub(2)),
        );
        let (a, b) = (x - i as f64, y - j as f64);
        let at = |i: usize, j: usize| {
            f64::from(self.soft[j.min(self.h - 1) * self.w + i.min(self.w - 1)])
        };
        Some(
            (1.0 - b) * ((1.0 - a) * at(i, j) + a * at(i + 1, j))
                + b * ((1.0 - a) * at(i, j + 1) + a * at(i + 1, j + 1)),
        )
    }

    /// Gradient of `m` by central differences (±½ px).
    fn grad(&self, p: DVec2) -> Option<DVec2> {
        let dx = DVec2::new(0.5, 0.0);
        let dy = DVec2::new(0.0, 0.5);
        Some(DVec2::new(
            self.m(p + dx)? - self.m(p - dx)?,
            self.m(p + dy)? - self.m(p - dy)?,
        ))
    }

    /// Sub-pixel edge points of the edge pixels (module doc).
    fn edge_points(&self) -> Vec<DVec2> {
        let mut out = Vec::new();
        for j in 0..self.h {
            for i in 0..self.w {
                if !self.is_set(i, j) {
                    continue;
                }
                let background = (i > 0 && !self.is_set(i - 1, j))
                    || (i + 1 < self.w && !self.is_set(i + 1, j))
                    || (j > 0 && !self.is_set(i, j - 1))
                    || (j + 1 < self.h && !self.is_set(i, j + 1));
                if background {
                    if let Some(p) = self.locate_edge(DVec2::new(i as f64, j as f64)) {
                        out.push(p);
                    }
                }
            }
        }
        out
    }

    /// The ½-crossing of `m` along its gradient through `p0`, nearest to half a pixel
    /// outward.
    fn locate_edge(&self, p0: DVec2) -> Option<DVec2> {
        let g = self.grad(p0)?;
        if g.length() < MIN_GRADIENT {
            return None;
        }
        let n = -g.normalize(); // toward the background
        let f = |t: f64| self.m(p0 + n * t).map(|v| v - 0.5);
        let steps = 16;
        let (t_lo, t_hi) = (-2.0, 2.0);
        let mut best: Option<f64> = None;
        let mut prev: Option<(f64, f64)> = None;
        for s in 0..=steps {
            let t = t_lo + (t_hi - t_lo) * s as f64 / steps as f64;
            let cur = f(t).map(|v| (t, v));
            if let (Some((t0, v0)), Some((t1, v1))) = (prev, cur) {
                if (v0 >= 0.0) != (v1 >= 0.0) {
                    let tc = bisect(&f, t0, v0, t1)?;
                    if best.is_none_or(|b| (tc - 0.5).abs() < (b - 0.5).abs()) {
                        best = Some(tc);
                    }
                }
            }
            prev = cur;
        }
        best.map(|t| p0 + n * t)
    }
}

/// Smallest contrast `|I_in − I_out| / max(|I_in|, |I_out|)` at which an outline pixel's
/// coverage is read from the edge image.
pub const MIN_CONTRAST: f64 = 0.2;

/// The mask as 0/1.
fn binary(mask: &GrayImage) -> Vec<f32> {
    mask.data
        .iter()
        .map(|&v| if v >= 128 { 1.0 } else { 0.0 })
        .collect()
}

/// The mask as coverage in `[0, 1]`, its outline pixels' coverage read from `image`
/// (module doc).
fn coverage(mask: &GrayImage, image: &FloatImage, radius: usize) -> Vec<f32> {
    let (w, h) = (mask.width, mask.height);
    let set = |i: usize, j: usize| mask.data[j * w + i] >= 128;
    // The pixel and all its 8-neighbours inside the image are on one side.
    let settled = |i: usize, j: usize| {
        let s = set(i, j);
        (j.saturating_sub(1)..=(j + 1).min(h - 1))
            .all(|y| (i.saturating_sub(1)..=(i + 1).min(w - 1)).all(|x| set(x, y) == s))
    };
    let mut out = binary(mask);
    crate::par::for_each_row(&mut out, w, |j, row| {
        let (mut inside, mut outside) = (Vec::new(), Vec::new());
        for (i, o) in row.iter_mut().enumerate() {
            let s = set(i, j);
            let outline = (i > 0 && set(i - 1, j) != s)
                || (i + 1 < w && set(i + 1, j) != s)
                || (j > 0 && set(i, j - 1) != s)
                || (j + 1 < h && set(i, j + 1) != s);
            let value = f64::from(image.data[j * w + i]);
            if !outline || !value.is_finite() {
                continue;
            }
            inside.clear();
            outside.clear();
            for y in j.saturating_sub(radius)..=(j + radius).min(h - 1) {
                for x in i.saturating_sub(radius)..=(i + radius).min(w - 1) {
                    let v = f64::from(image.data[y * w + x]);
                    if v.is_finite() && settled(x, y) {
                        if set(x, y) {
                            inside.push(v);
                        } else {
                            outside.push(v);
                        }
                    }
                }
            }
            if inside.is_empty() || outside.is_empty() {
                continue;
            }
            let (lin, lout) = (median(&mut inside), median(&mut outside));
            let contrast = (lin - lout).abs();
            if !(contrast > 0.0 && contrast >= MIN_CONTRAST * lin.abs().max(lout.abs())) {
                continue;
            }
            let c = (value - lout) / (lin - lout);
            *o = if s {
                c.clamp(0.5, 1.0)
            } else {
                c.clamp(0.0, 0.5)
            } as f32;
        }
    });
    out
}

/// Each camera's edge image (module doc): the luminance (mean of R, G, B) summed over
/// `captures` (indices into `manifest.captures`, `images` in the same order; the fit
/// passes its training captures), by camera id. A capture whose image differs in size from
/// the camera's first is skipped (bundle validation reports it).
pub fn edge_images(
    manifest: &Manifest,
    images: &[crate::image::RgbImage],
    captures: &[usize],
) -> BTreeMap<String, FloatImage> {
    let mut out: BTreeMap<String, FloatImage> = BTreeMap::new();
    for &k in captures {
        let (Some(cap), Some(img)) = (manifest.captures.get(k), images.get(k)) else {
            continue;
        };
        if img.data.len() != img.width * img.height {
            continue;
        }
        let sum = out
            .entry(cap.camera.clone())
            .or_insert_with(|| FloatImage::new(img.width, img.height));
        if (sum.width, sum.height) != (img.width, img.height) {
            continue;
        }
        for (s, p) in sum.data.iter_mut().zip(&img.data) {
            *s += (p[0] + p[1] + p[2]) / 3.0;
        }
    }
    out
}

/// Root of `f` in `[a, b]` where `f(a) = fa` and `f(b)` differ in sign (60 halvings or
/// until the bracket is below 1e-9).
fn bisect(f: &impl Fn(f64) -> Option<f64>, mut a: f64, mut fa: f64, mut b: f64) -> Option<f64> {
    for _ in 0..60 {
        let m = 0.5 * (a + b);
        let fm = f(m)?;
        if (fm >= 0.0) == (fa >= 0.0) {
            a = m;
            fa = fm;
        } else {
            b = m;
        }
        if (b - a).abs() < 1e-9 {
            break;
        }
    }
    Some(0.5 * (a + b))
}

/// Separable Gaussian blur with clamped borders.
fn gaussian_blur(src: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as isize;
    let k: Vec<f64> = (-r..=r)
        .map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f64 = k.iter().sum();
    let k: Vec<f64> = k.iter().map(|v| v / norm).collect();
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let mut tmp = vec![0f32; w * h];
    for j in 0..h {
        for i in 0..w {
            let mut s = 0.0;
            for (d, kv) in (-r..=r).zip(&k) {
                s += kv * f64::from(src[j * w + clamp(i as isize + d, w)]);
            }
            tmp[j * w + i] = s as f32;
        }
    }
    let mut out = vec![0f32; w * h];
    for j in 0..h {
        for i in 0..w {
            let mut s = 0.0;
            for (d, kv) in (-r..=r).zip(&k) {
                s += kv * f64::from(tmp[clamp(j as isize + d, h) * w + i]);
            }
            out[j * w + i] = s as f32;
        }
    }
    out
}

/// A ray parametrised by world height: `X(z)`.
struct HeightRay {
    origin: DVec3,
    dir: DVec3,
}

impl HeightRay {
    fn at(&self, z: f64) -> DVec3 {
        self.origin + self.dir * ((z - self.origin.z) / self.dir.z)
    }
}

/// One ½-crossing of a view's mask along an epipolar segment.
#[derive(Clone, Copy, Debug)]
struct Crossing {
    z: f64,
    /// Sensitivity `k_V`, px of motion along the edge normal per mm of height.
    k: f64,
}

/// The 3-D point of reference edge point `p` that all other views agree on (module doc).
fn triangulate(
    reference: &View,
    others: &[&View],
    p: DVec2,
    opts: &InitOptions,
) -> Option<EdgePoint> {
    let ray = reference.cam.ray(p)?;
    if ray.dir.z.abs() < 1e-9 {
        return None;
    }
    let ray = HeightRay {
        origin: ray.origin,
        dir: ray.dir,
    };
    // The search range must lie in front of the camera.
    let t = |z: f64| (z - ray.origin.z) / ray.dir.z;
    if t(opts.z_min_mm) <= 0.0 || t(opts.z_max_mm) <= 0.0 {
        return None;
    }
    let mut crossings: Vec<Vec<Crossing>> = Vec::with_capacity(others.len());
    for v in others {
        let c = crossings_along(v, &ray, opts);
        if c.is_empty() {
            return None;
        }
        crossings.push(c);
    }
    // Every combination of one crossing per view.
    let mut accepted: Vec<(f64, f64, f64)> = Vec::new(); // (z*, worst residual px, √Σk²)
    let mut pick = vec![0usize; others.len()];
    loop {
        let (mut sw, mut swz) = (0.0, 0.0);
        for (c, &i) in crossings.iter().zip(&pick) {
            let k2 = c[i].k * c[i].k;
            sw += k2;
            swz += k2 * c[i].z;
        }
        if sw > 0.0 && sw.sqrt() >= opts.min_sensitivity_px_per_mm {
            let z = swz / sw;
            let x = ray.at(z);
            let worst = others
                .iter()
                .map(|v| edge_distance_px(v, x).unwrap_or(f64::INFINITY))
                .fold(0.0f64, f64::max);
            if worst <= opts.tolerance_px {
                accepted.push((z, worst, sw.sqrt()));
            }
        }
        // Next combination.
        let mut d = 0;
        loop {
            if d == pick.len() {
                break;
            }
            pick[d] += 1;
            if pick[d] < crossings[d].len() {
                break;
            }
            pick[d] = 0;
            d += 1;
        }
        if d == pick.len() {
            break;
        }
    }
    let best = accepted
        .iter()
        .copied()
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    // Ambiguous when another accepted point is clearly elsewhere on the ray.
    let ambiguous = accepted
        .iter()
        .any(|&(z, _, s)| (z - best.0).abs() * s.min(best.2) > 2.0 * opts.tolerance_px);
    if ambiguous {
        return None;
    }
    let x = ray.at(best.0);
    Some(EdgePoint {
        p: [x.x, x.y, x.z],
        sensitivity: best.2,
    })
}

/// A triangulated edge point and its combined sensitivity `√Σ k_V²` (px/mm): the height's
/// standard error is the edge location error (px) over it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct EdgePoint {
    p: [f64; 3],
    sensitivity: f64,
}

/// Distance (px) of world point `x`'s image from view `v`'s ½-line, by linearisation.
fn edge_distance_px(v: &View, x: DVec3) -> Option<f64> {
    let p = v.cam.project(x)?;
    let g = v.grad(p)?.length();
    if g < MIN_GRADIENT {
        return None;
    }
    Some((v.m(p)? - 0.5).abs() / g)
}

/// The ½-crossings of `v`'s blurred mask along the ray's image for `z` in the search
/// range, with their sensitivities.
fn crossings_along(v: &View, ray: &HeightRay, opts: &InitOptions) -> Vec<Crossing> {
    let (z0, z1) = (opts.z_min_mm, opts.z_max_mm);
    let len_px = match (v.cam.project(ray.at(z0)), v.cam.project(ray.at(z1))) {
        (Some(a), Some(b)) => (a - b).length(),
        _ => 4000.0,
    };
    let n = ((len_px / opts.step_px).ceil() as usize).clamp(2, 100_000);
    let f = |z: f64| -> Option<f64> {
        let p = v.cam.project(ray.at(z))?;
        Some(v.m(p)? - 0.5)
    };
    let mut out = Vec::new();
    let mut prev: Option<(f64, f64)> = None;
    for s in 0..=n {
        let z = z0 + (z1 - z0) * s as f64 / n as f64;
        let cur = f(z).map(|val| (z, val));
        if let (Some((za, fa)), Some((zb, fb))) = (prev, cur) {
            if (fa >= 0.0) != (fb >= 0.0) {
                if let Some(zc) = bisect(&f, za, fa, zb) {
                    if let Some(k) = sensitivity(v, ray, zc) {
                        out.push(Crossing { z: zc, k });
                    }
                }
                if out.len() > MAX_CROSSINGS {
                    return Vec::new(); // a ragged segment: no reliable correspondence
                }
            }
        }
        prev = cur;
    }
    out
}

/// `k_V` at height `z`: the ray image's velocity (px/mm) along the edge normal.
fn sensitivity(v: &View, ray: &HeightRay, z: f64) -> Option<f64> {
    let eps = 1e-3;
    let pa = v.cam.project(ray.at(z - eps))?;
    let pb = v.cam.project(ray.at(z + eps))?;
    let vel = (pb - pa) / (2.0 * eps);
    let p = v.cam.project(ray.at(z))?;
    let g = v.grad(p)?;
    let gl = g.length();
    if gl < MIN_GRADIENT {
        return None;
    }
    Some(vel.dot(g) / gl)
}

/// Drops isolated points and height outliers (module doc).
fn remove_outliers(points: &[EdgePoint], opts: &InitOptions) -> Vec<EdgePoint> {
    let r = opts.outlier_radius_mm;
    let cell = |p: &[f64; 3]| ((p[0] / r).floor() as i64, (p[1] / r).floor() as i64);
    let mut grid: BTreeMap<(i64, i64), Vec<usize>> = BTreeMap::new();
    for (k, e) in points.iter().enumerate() {
        grid.entry(cell(&e.p)).or_default().push(k);
    }
    let mut keep = vec![false; points.len()];
    crate::par::for_each_indexed(&mut keep, |k, out| {
        let p = &points[k].p;
        let (ci, cj) = cell(p);
        let mut zs = Vec::new();
        for dj in -1..=1 {
            for di in -1..=1 {
                if let Some(list) = grid.get(&(ci + di, cj + dj)) {
                    for &q in list {
                        let o = &points[q].p;
                        let d2 = (o[0] - p[0]).powi(2) + (o[1] - p[1]).powi(2);
                        if q != k && d2 <= r * r {
                            zs.push(o[2]);
                        }
                    }
                }
            }
        }
        if zs.len() < 3 {
            return;
        }
        let med = median(&mut zs);
        let mut dev: Vec<f64> = zs.iter().map(|z| (z - med).abs()).collect();
        let mad = median(&mut dev);
        let limit = opts.outlier_mm.max(3.0 * 1.4826 * mad);
        *out = (p[2] - med).abs() <= limit;
    });
    points
        .iter()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(p, _)| *p)
        .collect()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The smooth height map through the edge points (module doc) and the number of
/// constrained texels.
fn laplace_heights(
    manifest: &Manifest,
    points: &[EdgePoint],
    width: usize,
    height: usize,
    opts: &InitOptions,
) -> Result<(FloatImage, usize), FitError> {
    let plane = &manifest.object_plane;
    let n = width * height;
    let mut sum = vec![0.0f64; n];
    let mut count = vec![0usize; n];
    let mut weight = vec![0.0f64; n];
    for e in points {
        let p = e.p;
        let [u, v] = plane.mm_to_texel(p[0], p[1], width, height);
        if u >= 0.0 && v >= 0.0 && u < width as f64 && v < height as f64 {
            let t = floor_index(v) * width + floor_index(u);
            let w = e.sensitivity * e.sensitivity;
            sum[t] += w * p[2];
            weight[t] += w;
            count[t] += 1;
        }
    }
    let constrained = count.iter().filter(|&&c| c > 0).count();
    if constrained == 0 {
        return Err(FitError::Invalid(
            "none of the 3-D edge points lies on the object plane".into(),
        ));
    }
    let graph = GridGraph::full(width, height);
    let mut triplets = graph.laplacian_triplets();
    let mut rhs = vec![0.0; n];
    for t in 0..n {
        if count[t] > 0 {
            let k = graph
                .unknown(t)
                .ok_or_else(|| FitError::Invalid("texel numbering".into()))?;
            triplets.push((k, k, opts.edge_weight));
            rhs[k] = opts.edge_weight * sum[t] / weight[t];
        }
    }
    let solver = SpdSolver::factor(graph.len(), &triplets)?;
    solver.solve_in_place(&mut rhs)?;
    let mut out = FloatImage::new(width, height);
    for (k, z) in rhs.iter().enumerate() {
        out.data[graph.texel(k)] = *z as f32;
    }
    Ok((out, constrained))
}

/// The consensus mask (module doc).
fn consensus_mask(
    manifest: &Manifest,
    height_mm: &FloatImage,
    cams: &[(&Camera, &GrayImage)],
) -> GrayImage {
    let (w, h) = (height_mm.width, height_mm.height);
    let plane = manifest.object_plane;
    let mut out = GrayImage::new(w, h);
    crate::par::for_each_row(&mut out.data, w, |j, row| {
        for (i, o) in row.iter_mut().enumerate() {
            let [x, y] = plane.texel_center_mm(i, j, w, h);
            let p = DVec3::new(x, y, f64::from(height_mm.data[j * w + i]));
            let (mut seen, mut inside) = (0, true);
            for (cam, mask) in cams {
                let Some(px) = cam.project(p) else { continue };
                if !cam.in_image(px) {
                    continue;
                }
                seen += 1;
                let (pi, pj) = (
                    (px.x.round().max(0.0) as usize).min(mask.width - 1),
                    (px.y.round().max(0.0) as usize).min(mask.height - 1),
                );
                if mask.data[pj * mask.width + pi] < 128 {
                    inside = false;
                    break;
                }
            }
            *o = if inside && seen >= 2 { 255 } else { 0 };
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::super::scene;
    use super::*;
    use crate::examples;
    use crate::fit::metrics;
    use crate::fit::Silent;
    use crate::geometry::Heightfield;
    use crate::material::ModelKind;
    use std::time::Instant;

    /// The example leaf at `res` texels, the paper rig at `cam_w × cam_h`: the initial
    /// geometry against the truth, from the masks alone or (`coverage`) with edge images
    /// of 4 × 4 samples per pixel.
    fn run(
        res: usize,
        cam_w: u32,
        cam_h: u32,
        coverage: bool,
    ) -> (crate::material::Material, Heightfield, InitialGeometry) {
        let m = examples::make("example:leaf", ModelKind::Basic, res, 1).unwrap();
        let hf = Heightfield::from_material(&m).unwrap();
        let mut rig = scene::paper_rig(cam_w, cam_h);
        rig.object_plane = m.object_plane;
        let t0 = Instant::now();
        let masks = scene::render_masks(&rig, &hf);
        let edges = if coverage {
            scene::render_coverage(&rig, &hf, 4)
        } else {
            BTreeMap::new()
        };
        let t1 = Instant::now();
        let g = initial_geometry(
            &rig,
            &masks,
            &edges,
            m.width,
            m.height,
            &InitOptions::default(),
            &Silent,
        )
        .unwrap();
        eprintln!(
            "{}×{} texels, cameras {cam_w}×{cam_h}: masks {:.2} s, initial geometry {:.2} s; {:?}",
            m.width,
            m.height,
            (t1 - t0).as_secs_f64(),
            t1.elapsed().as_secs_f64(),
            g.stats
        );
        (m, hf, g)
    }

    /// Height errors (mm) of the edge points against the true surface: (count, mean, rms,
    /// 95th percentile of |error|).
    fn edge_errors(hf: &Heightfield, g: &InitialGeometry) -> (usize, f64, f64, f64) {
        let errs: Vec<f64> = g
            .edge_points_mm
            .iter()
            .map(|p| p[2] - hf.height_at(p[0], p[1]))
            .collect();
        let n = errs.len() as f64;
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        let mean = errs.iter().sum::<f64>() / n;
        let mut abs: Vec<f64> = errs.iter().map(|e| e.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let p95 = abs[((0.95 * n) as usize).min(abs.len() - 1)];
        let (lo, hi) = hf.height_range().unwrap();
        eprintln!(
            "{} edge points: height error mean {mean:.3} rms {rms:.3} p95 {p95:.3} mm (true heights {lo:.2}..{hi:.2} mm)",
            errs.len()
        );
        (errs.len(), mean, rms, p95)
    }

    #[test]
    fn leaf_edges_heights_and_consensus_mask() {
        let (m, hf, g) = run(64, 306, 256, false);
        // Edge points lie on the true surface.
        let (count, mean, rms, p95) = edge_errors(&hf, &g);
        assert!(count > 500, "{count}");
        // A binary mask locates a near-axis-aligned edge only to ±½ px (its staircase is
        // longer than the blur), about 0.3 px rms, and a pixel here is ~0.5 mm on the
        // object with ~1.2 px of edge motion per mm of height: ~0.4 mm rms is expected.
        assert!(
            rms < 0.5 && p95 < 1.0 && mean.abs() < 0.1,
            "rms {rms} p95 {p95} mean {mean}"
        );
        // The photos' coverage of the outline pixels places the edges within their
        // pixels (module doc).
        let (_, hf_c, g_c) = run(64, 306, 256, true);
        let (count_c, mean_c, rms_c, p95_c) = edge_errors(&hf_c, &g_c);
        assert!(count_c > 500, "{count_c}");
        assert!(
            rms_c < 0.6 * rms && p95_c < 0.6 * p95 && mean_c.abs() < 0.1,
            "rms {rms_c} p95 {p95_c} mean {mean_c} (mask only: {rms} {p95})"
        );

        // The smooth initial map vs the truth, and vs the flat guess.
        let hd = metrics::hausdorff_mm(&g.height_mm, &m.height_mm, &m.mask, &m.object_plane);
        let rmse = metrics::height_rmse_mm(&g.height_mm, &m.height_mm, &m.mask);
        let flat = FloatImage::new(m.width, m.height);
        let hd_flat = metrics::hausdorff_mm(&flat, &m.height_mm, &m.mask, &m.object_plane);
        let rmse_flat = metrics::height_rmse_mm(&flat, &m.height_mm, &m.mask);
        eprintln!("initial height: Hausdorff {hd:.3} mm, RMSE {rmse:.3} mm (flat z = 0: {hd_flat:.3}, {rmse_flat:.3})");
        // The interior of a curled leaf is not harmonic (its curl is a constant Laplacian),
        // so a Laplace fill from the rim misses it by about the curl: the start is only
        // somewhat better than flat overall, but right at the rim.
        assert!(
            hd < 0.7 * hd_flat && rmse < 0.95 * rmse_flat,
            "{hd} {rmse} vs {hd_flat} {rmse_flat}"
        );
        let rim = rim_mask(&m.mask);
        let rim_rmse = metrics::height_rmse_mm(&g.height_mm, &m.height_mm, &rim);
        let rim_flat = metrics::height_rmse_mm(&flat, &m.height_mm, &rim);
        eprintln!("at the rim: RMSE {rim_rmse:.3} mm (flat {rim_flat:.3})");
        assert!(
            rim_rmse < 0.35 && rim_rmse < 0.3 * rim_flat,
            "{rim_rmse} vs {rim_flat}"
        );

        // The consensus mask.
        let iou = metrics::iou(&g.mask, &m.mask);
        eprintln!("consensus mask IoU {iou:.4}");
        assert!(iou >= 0.98, "{iou}");
    }

    /// A straight edge at a slope of 1/40 px per row, point-sampled into a mask (its
    /// staircase steps are 40 rows long) and area-sampled into an image (object 2.0 over
    /// background 0.1, with ±2 % of deterministic pattern noise): the blurred mask's
    /// ½-crossing misses the edge by up to ½ px, the coverage map's by a small fraction.
    #[test]
    fn coverage_places_a_straight_edge_within_its_pixel() {
        let (w, h) = (40usize, 120usize);
        let edge_x = |y: f64| 17.3 + y / 40.0;
        let (lin, lout) = (2.0, 0.1);
        let mut mask = GrayImage::new(w, h);
        let mut image = FloatImage::new(w, h);
        let n = 32;
        for j in 0..h {
            for i in 0..w {
                // Object left of the edge.
                let set = (i as f64) < edge_x(j as f64);
                mask.set(i, j, if set { 255 } else { 0 });
                let mut c = 0.0;
                for b in 0..n {
                    for a in 0..n {
                        let x = i as f64 - 0.5 + (a as f64 + 0.5) / n as f64;
                        let y = j as f64 - 0.5 + (b as f64 + 0.5) / n as f64;
                        c += f64::from(u8::from(x < edge_x(y)));
                    }
                }
                c /= (n * n) as f64;
                let noise = 1.0 + 0.02 * ((i * 7 + j * 13) % 5) as f64 / 2.0 - 0.02;
                image.set(i, j, ((c * lin + (1.0 - c) * lout) * noise) as f32);
            }
        }
        // Worst distance of the ½-crossing along each row from the true edge, for rows
        // away from the ends.
        let worst = |map: &[f32]| {
            let soft = gaussian_blur(map, w, h, 1.0);
            let mut worst = 0.0f64;
            for j in 5..h - 5 {
                let row = &soft[j * w..(j + 1) * w];
                let i = (0..w - 1)
                    .find(|&i| row[i] >= 0.5 && row[i + 1] < 0.5)
                    .unwrap();
                let (a, b) = (f64::from(row[i]), f64::from(row[i + 1]));
                let x = i as f64 + (a - 0.5) / (a - b);
                // The image's columns hold pixel centres at integers; the edge is where
                // the object ends.
                worst = worst.max((x - edge_x(j as f64)).abs());
            }
            worst
        };
        let from_mask = worst(&binary(&mask));
        let from_image = worst(&coverage(&mask, &image, 3));
        eprintln!("½-crossing off the edge by up to {from_mask:.3} px (mask), {from_image:.3} px (coverage)");
        assert!(from_mask > 0.4, "{from_mask}");
        assert!(from_image < 0.1, "{from_image}");
        // Without contrast the mask stands.
        let flat = FloatImage {
            width: w,
            height: h,
            data: vec![1.0; w * h],
        };
        assert_eq!(coverage(&mask, &flat, 3), binary(&mask));
    }

    /// A camera's edge image sums the luminance of the captures given (the caller leaves
    /// out the held-out ones), per camera.
    #[test]
    fn edge_images_sum_the_given_captures_per_camera() {
        let mut rig = scene::paper_rig(8, 6);
        let light = rig.lights[0].id.clone();
        let light2 = rig.lights[1].id.clone();
        let cap = |camera: &str, light: &str| crate::bundle::CaptureSpec {
            camera: camera.into(),
            light: light.into(),
            image: format!("{camera}_{light}.exr"),
            holdout: false,
            extra: Default::default(),
        };
        rig.captures = vec![
            cap("front0", &light),
            cap("front0", &light2),
            cap("front1", &light),
        ];
        let img = |v: f32| crate::image::RgbImage {
            width: 8,
            height: 6,
            data: vec![[v, 2.0 * v, 3.0 * v]; 48],
        };
        let images = [img(1.0), img(10.0), img(100.0)];
        let all = edge_images(&rig, &images, &[0, 1, 2]);
        assert_eq!(all.len(), 2);
        assert_eq!(all["front0"].data[0], 2.0 + 20.0);
        assert_eq!(all["front1"].data[0], 200.0);
        let some = edge_images(&rig, &images, &[0, 2]);
        assert_eq!(some["front0"].data[0], 2.0);
    }

    /// Masked texels with an unmasked (or missing) 4-neighbour.
    fn rim_mask(mask: &GrayImage) -> GrayImage {
        let (w, h) = (mask.width, mask.height);
        let set = |i: isize, j: isize| {
            i >= 0
                && j >= 0
                && (i as usize) < w
                && (j as usize) < h
                && mask.is_set(i as usize, j as usize)
        };
        let mut out = GrayImage::new(w, h);
        for j in 0..h as isize {
            for i in 0..w as isize {
                if set(i, j) && !(set(i - 1, j) && set(i + 1, j) && set(i, j - 1) && set(i, j + 1))
                {
                    out.set(i as usize, j as usize, 255);
                }
            }
        }
        out
    }

    /// A harmonic sheet (tilted plane plus saddle, ±6 mm) with the leaf's outline: the
    /// Laplace fill is then right everywhere, up to the edge heights' noise.
    #[test]
    fn harmonic_sheet_is_recovered_everywhere() {
        let mut m = examples::make("example:leaf", ModelKind::Basic, 64, 3).unwrap();
        for j in 0..m.height {
            for i in 0..m.width {
                let [x, y] = m.object_plane.texel_center_mm(i, j, m.width, m.height);
                m.height_mm.set(
                    i,
                    j,
                    (0.04 * x - 0.02 * y + 0.0015 * (x * x - y * y)) as f32,
                );
            }
        }
        let hf = Heightfield::from_material(&m).unwrap();
        let mut rig = scene::paper_rig(306, 256);
        rig.object_plane = m.object_plane;
        let masks = scene::render_masks(&rig, &hf);
        let g = initial_geometry(
            &rig,
            &masks,
            &BTreeMap::new(),
            m.width,
            m.height,
            &InitOptions::default(),
            &Silent,
        )
        .unwrap();
        let hd = metrics::hausdorff_mm(&g.height_mm, &m.height_mm, &m.mask, &m.object_plane);
        let rmse = metrics::height_rmse_mm(&g.height_mm, &m.height_mm, &m.mask);
        let iou = metrics::iou(&g.mask, &m.mask);
        eprintln!("harmonic sheet: Hausdorff {hd:.3} mm, RMSE {rmse:.3} mm, IoU {iou:.4}");
        assert!(rmse < 0.15 && hd < 0.7, "{rmse} {hd}");
        assert!(iou >= 0.98, "{iou}");
    }

    #[test]
    fn small_leaf_in_small_cameras() {
        // 32² texels, cameras a quarter of the paper's size: still a usable start.
        let (m, hf, g) = run(32, 153, 128, false);
        let rms = (g
            .edge_points_mm
            .iter()
            .map(|p| (p[2] - hf.height_at(p[0], p[1])).powi(2))
            .sum::<f64>()
            / g.edge_points_mm.len() as f64)
            .sqrt();
        let iou = metrics::iou(&g.mask, &m.mask);
        eprintln!(
            "{} points, rms {rms:.3} mm, IoU {iou:.4}",
            g.edge_points_mm.len()
        );
        assert!(g.edge_points_mm.len() > 100 && rms < 1.0, "{rms}");
        assert!(iou > 0.95, "{iou}");
    }

    #[test]
    fn bad_inputs_are_clear_errors() {
        let m = examples::make("example:leaf", ModelKind::Basic, 32, 1).unwrap();
        let hf = Heightfield::from_material(&m).unwrap();
        let mut rig = scene::paper_rig(153, 128);
        rig.object_plane = m.object_plane;
        let masks = scene::render_masks(&rig, &hf);
        let o = InitOptions::default();
        let go = |rig: &Manifest, masks: &BTreeMap<String, GrayImage>, o: &InitOptions| {
            initial_geometry(rig, masks, &BTreeMap::new(), m.width, m.height, o, &Silent)
                .map(|_| ())
                .unwrap_err()
                .to_string()
        };
        let mut only_back = rig.clone();
        only_back.cameras.retain(|c| c.side == Side::Back);
        let e = go(&only_back, &masks, &o);
        assert!(e.contains("at least 2") && e.contains("has 0"), "{e}");
        let mut missing = masks.clone();
        missing.remove("front1");
        let e = go(&rig, &missing, &o);
        assert!(e.contains("no mask for front camera `front1`"), "{e}");
        let mut small = masks.clone();
        small.insert("front2".into(), GrayImage::new(100, 80));
        let e = go(&rig, &small, &o);
        assert!(
            e.contains("mask of camera `front2` is 100×80") && e.contains("153×128"),
            "{e}"
        );
        let empty: BTreeMap<String, GrayImage> = masks
            .iter()
            .map(|(k, v)| (k.clone(), GrayImage::new(v.width, v.height)))
            .collect();
        let e = go(&rig, &empty, &o);
        assert!(e.contains("only 0 3-D edge points"), "{e}");
        // Masks of one camera moved by 12 px: the views no longer agree.
        let mut moved = masks.clone();
        let f1 = &masks["front1"];
        let mut shifted = GrayImage::new(f1.width, f1.height);
        for j in 0..f1.height {
            for i in 12..f1.width {
                shifted.set(i, j, f1.get(i - 12, j));
            }
        }
        moved.insert("front1".into(), shifted);
        let strict = InitOptions {
            min_edge_points: 200,
            ..InitOptions::default()
        };
        let e = go(&rig, &moved, &strict);
        assert!(e.contains("3-D edge points were found"), "{e}");
        let e = go(
            &rig,
            &masks,
            &InitOptions {
                z_min_mm: 5.0,
                z_max_mm: -5.0,
                ..InitOptions::default()
            },
        );
        assert!(e.contains("z_min_mm"), "{e}");
        let e = initial_geometry(&rig, &masks, &BTreeMap::new(), 0, 10, &o, &Silent)
            .unwrap_err()
            .to_string();
        assert!(e.contains("empty"), "{e}");
        let mut edges = BTreeMap::new();
        edges.insert("front0".to_string(), FloatImage::new(10, 10));
        let e = initial_geometry(&rig, &masks, &edges, m.width, m.height, &o, &Silent)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("edge image of camera `front0` is 10×10") && e.contains("153×128"),
            "{e}"
        );
        let stop = std::sync::atomic::AtomicBool::new(true);
        let e = initial_geometry(
            &rig,
            &masks,
            &BTreeMap::new(),
            m.width,
            m.height,
            &o,
            &crate::fit::CancelFlag(&stop),
        );
        assert!(matches!(e, Err(FitError::Cancelled)));
    }
}
