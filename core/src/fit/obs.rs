//! Texture-space observations: for every texel of a fixed shape, what each capture that
//! sees it measured, and under which geometry.
//!
//! `model.md`'s measurement model at a surface point `x` with normal `n` is
//! `L = F(wi, wo) · I · max(0, −n_l·wi) · |n·wi| / r² · V(x, p)`. Everything but `F` is
//! geometry, fixed once the shape is: so an observation stores local directions (`wi`,
//! `wo` in a shading frame), the *irradiance factor* `E = I · max(0, −n_l·wi) · |n·wi| /
//! r² · V` (RGB) and the observed radiance, and the predicted value of any material is
//! built from `F(wi, wo) · E`. The observed radiance is the photo sampled (bilinearly)
//! where the texel's centre projects; a texel is observed by a capture when its centre is
//! the first surface point along the camera ray (not hidden by another part of the sheet),
//! the photo's pixels around the projection all lie inside the camera's mask (no mixed
//! object/background pixels), and the light is not grazing.
//!
//! # Four frames per texel
//! The surface is made of bilinear patches between texel centres (`geometry::heightfield`),
//! so one texel is covered by the corners of four patches, each with its own normal: where
//! the height changes at the texel scale (a vein one texel wide, a crease) the four
//! quarters of a texel face quite different ways. A pixel that sees the texel averages
//! over them, and so does the renderer's footprint; a sharp highlight seen at the single
//! central-difference normal (their average) would be far off — on `example:leaf`'s
//! veins the truth's own prediction missed its photos by 6–23 % under front lights that
//! way, against 2–5 % with the quarters. So each observation holds one [`Frame`] per
//! quarter, at the quarter's centre (its point, patch normal, light and view directions,
//! irradiance and shadowing), and the prediction is their mean:
//! `pred = ¼ Σ_q F(wi_q, wo_q) · E_q`. The photo is sampled once, at the centre.
//! A capture whose light or camera lies on different sides of the quarters (a lobe
//! boundary inside the texel) is not used for that texel.
//!
//! # The photo at the texel's scale
//! The prediction is the texel's mean over its area, with one texture value per texel;
//! the photo sample must be the same mean, not the radiance at one point. A bilinear
//! sample averages over about the pixel's box and the bilinear tent (variance
//! `1/12 + 1/6 = 1/4` px²), which is the texel's own box (variance `t²/12` for a texel
//! `t` pixels on a side) only while `t` is under about 1.7 px — `--resolution 256` in the
//! paper rig (1.65 px). A coarser grid sampled that way fits the photos' sub-texel detail
//! (a highlight on a vein, a texture's grain) as if it were the texel's mean: on the
//! layered leaf at 64 or 128 texels the layered loss stalled at ten times its level, the
//! globals ran off (g_front 0.6–0.8 against 0.3) and the held-out error against the
//! truth was 27–29 % (`BENCHMARKS.md`, "Fits at other resolutions"). So each photo is first
//! blurred by a Gaussian that adds what is missing, `σ² = t²/12 − 1/4`
//! ([`texel_prefilter_sigma_px`], per camera at the object plane's centre; none for
//! smaller texels), within the camera's mask so that no background pixel mixes into the
//! outline's texels ([`RgbImage::blurred_within`]). The shape refinement's stages blur
//! their photos at least as much for their own grids (`refine.rs`).

use super::{check_cancel, FitError, Monitor};
use crate::bundle::{Bundle, LightSpec, ObjectPlane};
use crate::geometry::{Camera, Heightfield, Ray};
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::math::V3;
use glam::{DVec2, DVec3};

/// Number of frames (texel quarters) per observation, and each one's weight in the
/// prediction.
pub const FRAMES: usize = 4;
pub const FRAME_WEIGHT: f64 = 1.0 / FRAMES as f64;

/// One quarter of a texel seen by one capture.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Frame {
    /// Toward the light, local frame (`+z` the quarter's front normal).
    pub wi: [f32; 3],
    /// Toward the camera, local frame.
    pub wo: [f32; 3],
    /// `I · max(0, −n_l·wi) · |n·wi| / r²` per channel, zero where the quarter is
    /// shadowed: the quarter's predicted radiance is `F · E`.
    pub irradiance: [f32; 3],
}

impl Frame {
    pub fn wi(&self) -> V3<f64> {
        V3::new(self.wi[0].into(), self.wi[1].into(), self.wi[2].into())
    }
    pub fn wo(&self) -> V3<f64> {
        V3::new(self.wo[0].into(), self.wo[1].into(), self.wo[2].into())
    }
    /// Irradiance factor of channel `c`.
    pub fn e(&self, c: usize) -> f64 {
        f64::from(self.irradiance[c])
    }
}

/// One capture's view of one texel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obs {
    /// Index into the bundle's `captures`.
    pub capture: u32,
    /// The texel's quarters (all on the same sides of light and camera).
    pub frames: [Frame; FRAMES],
    /// The photo's radiance at the texel's projection.
    pub radiance: [f32; 3],
}

impl Obs {
    /// Whether the light and the camera are on the same side (reflection, `model.md`).
    pub fn is_reflection(&self) -> bool {
        (self.frames[0].wi[2] > 0.0) == (self.frames[0].wo[2] > 0.0)
    }
    /// Whether the light is on the front side.
    pub fn lit_from_front(&self) -> bool {
        self.frames[0].wi[2] > 0.0
    }
    /// Which albedo of the basic model it involves: 0 diffuse_front, 1 diffuse_back,
    /// 2 transmission.
    pub fn lobe(&self) -> usize {
        lobe_of_sides(self.frames[0].wi[2] > 0.0, self.frames[0].wo[2] > 0.0)
    }
    /// `Σ_q FRAME_WEIGHT · E_q` of channel `c`: the prediction of a BSDF constant in
    /// direction, divided by it.
    pub fn mean_irradiance(&self, c: usize) -> f64 {
        self.frames.iter().map(|f| f.e(c)).sum::<f64>() * FRAME_WEIGHT
    }
}

/// The basic model's lobe for a light on the front (`lit_front`) and a camera on the
/// front (`seen_front`).
pub fn lobe_of_sides(lit_front: bool, seen_front: bool) -> usize {
    match (lit_front, seen_front) {
        (true, true) => 0,
        (false, false) => 1,
        _ => 2,
    }
}

/// All observations of a texture, grouped by texel (compressed rows).
#[derive(Clone, Debug, Default)]
pub struct Observations {
    pub width: usize,
    pub height: usize,
    /// Texels with at least one observation (`j · width + i`), ascending.
    pub texels: Vec<u32>,
    /// `obs[offsets[k]..offsets[k + 1]]` are the observations of `texels[k]`.
    pub offsets: Vec<u32>,
    pub obs: Vec<Obs>,
}

impl Observations {
    /// Number of observed texels.
    pub fn len(&self) -> usize {
        self.texels.len()
    }
    pub fn is_empty(&self) -> bool {
        self.texels.is_empty()
    }
    /// The observations of the `k`-th observed texel.
    pub fn of(&self, k: usize) -> &[Obs] {
        &self.obs[self.offsets[k] as usize..self.offsets[k + 1] as usize]
    }
    /// Observations per capture (for diagnostics and sensitivity).
    pub fn count_by_capture(&self, captures: usize) -> Vec<usize> {
        let mut n = vec![0; captures];
        for o in &self.obs {
            if let Some(c) = n.get_mut(o.capture as usize) {
                *c += 1;
            }
        }
        n
    }
}

/// Settings of [`gather`].
#[derive(Clone, Copy, Debug)]
pub struct GatherOptions {
    /// Views more grazing than this (|cos| to the normal) are dropped: their pixels
    /// smear many texels.
    pub min_view_cos: f64,
    /// Lights more grazing than this (|cos| to the normal) are dropped: the irradiance
    /// `∝ cos θ_i` is then set by a normal known only to a texel's resolution (a pixel's
    /// footprint spans patches lit at quite different angles), so its relative error is
    /// unbounded as `cos θ_i → 0` and a relative loss would be ruled by it.
    pub min_light_cos: f64,
    /// Pixels within this many pixels of the camera mask's edge are dropped (mixed pixels).
    pub mask_margin_px: usize,
    /// Only texels inside this rectangle are gathered (a tile of a fit split over
    /// workers, [`super::layered::tiles`]); `None`: the whole texture.
    pub region: Option<TexelRect>,
    /// Whether each photo is first averaged to the texel's footprint in its camera
    /// ([`texel_prefilter_sigma_px`]; module doc, "The photo at the texel's scale"). Off
    /// in the shape refinement's stages, whose photos are blurred by their own schedule.
    pub texel_prefilter: bool,
}

/// A rectangle of texels: columns `x0..x1`, rows `y0..y1` (half-open).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TexelRect {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl TexelRect {
    /// Whether texel `(i, j)` lies inside.
    pub fn contains(&self, i: usize, j: usize) -> bool {
        i >= self.x0 && i < self.x1 && j >= self.y0 && j < self.y1
    }
}

impl Default for GatherOptions {
    fn default() -> Self {
        Self {
            min_view_cos: 0.15,
            min_light_cos: 0.1,
            mask_margin_px: 1,
            region: None,
            texel_prefilter: true,
        }
    }
}

/// A texel's geometry: its centre point (mm) and central-difference unit normal (the
/// average of the four patches that meet there; used to drop grazing views and lights),
/// and its four quarters' centre points and patch normals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TexelGeometry {
    pub centre: DVec3,
    pub normal: DVec3,
    pub quarters: [(DVec3, DVec3); FRAMES],
}

/// [`TexelGeometry`] of texel `(i, j)` of a height map.
pub fn texel_geometry(
    height_mm: &FloatImage,
    plane: &ObjectPlane,
    i: usize,
    j: usize,
) -> TexelGeometry {
    texel_geometry_with(plane, height_mm.width, height_mm.height, i, j, |i, j| {
        f64::from(height_mm.get(i, j))
    })
}

/// The quarters' offsets from a texel's centre, in texels `(±¼, ±¼)` (columns, rows).
pub const QUARTERS: [(i64, i64); FRAMES] = [(-1, -1), (1, -1), (-1, 1), (1, 1)];

/// [`texel_geometry`] for heights given by `at(i, j)` on a `w × h` grid. The surface is
/// `geometry::heightfield`'s: bilinear between texel centres, the outermost centres
/// replicated beyond the border. Quarter `(sa, sb)` lies in the patch spanned by texels
/// `(i, j)`, `(i + sa, j)`, `(i, j + sb)`, `(i + sa, j + sb)`, a quarter texel from the
/// centre along both axes: it depends on those four heights only.
pub fn texel_geometry_with(
    plane: &ObjectPlane,
    w: usize,
    h: usize,
    i: usize,
    j: usize,
    at: impl Fn(usize, usize) -> f64,
) -> TexelGeometry {
    let [x, y] = plane.texel_center_mm(i, j, w, h);
    let dx_mm = (plane.max[0] - plane.min[0]) / w as f64;
    let dy_mm = (plane.max[1] - plane.min[1]) / h as f64;
    let (il, ir) = (i.saturating_sub(1), (i + 1).min(w - 1));
    let (ju, jd) = (j.saturating_sub(1), (j + 1).min(h - 1));
    // Rows run toward −y.
    let dhdx = if ir > il {
        (at(ir, j) - at(il, j)) / ((ir - il) as f64 * dx_mm)
    } else {
        0.0
    };
    let dhdy = if jd > ju {
        (at(i, ju) - at(i, jd)) / ((jd - ju) as f64 * dy_mm)
    } else {
        0.0
    };
    let normal = DVec3::new(-dhdx, -dhdy, 1.0).normalize();
    let quarters = std::array::from_fn(|q| quarter_geometry(plane, w, h, i, j, q, &at));
    TexelGeometry {
        centre: DVec3::new(x, y, at(i, j)),
        normal,
        quarters,
    }
}

/// The texels whose heights set quarter `q` of texel `(i, j)` on a `w × h` grid:
/// `(i, j)`, `(i + sa, j)`, `(i, j + sb)`, `(i + sa, j + sb)`, clamped into the grid
/// (where the border replicates its outermost centres).
pub fn quarter_corners(w: usize, h: usize, i: usize, j: usize, q: usize) -> [(usize, usize); 4] {
    let (sa, sb) = QUARTERS[q];
    let step = |k: usize, s: i64, n: usize| -> usize {
        if s < 0 {
            k.saturating_sub(1)
        } else {
            (k + 1).min(n - 1)
        }
    };
    let (ia, jb) = (step(i, sa, w), step(j, sb, h));
    [(i, j), (ia, j), (i, jb), (ia, jb)]
}

/// The centre point (mm) and patch normal of quarter `q` of texel `(i, j)` (see
/// [`texel_geometry_with`]).
pub fn quarter_geometry(
    plane: &ObjectPlane,
    w: usize,
    h: usize,
    i: usize,
    j: usize,
    q: usize,
    at: impl Fn(usize, usize) -> f64,
) -> (DVec3, DVec3) {
    let corners = quarter_corners(w, h, i, j, q);
    let heights = corners.map(|(a, b)| at(a, b));
    QuarterPatch::new(plane, w, h, i, j, q).at(&heights)
}

/// Where quarter `q` of texel `(i, j)` lies and how its height `z` and its patch's
/// height differences `(da, db)` (per texel, toward the patch's far corner along each
/// axis) follow from its corners' heights `[h00, h10, h01, h11]` (as
/// [`quarter_corners`]): all three are linear in them, with the weights below.
#[derive(Clone, Copy, Debug)]
pub struct QuarterPatch {
    /// The quarter's centre `(x, y)`, mm.
    pub xy_mm: [f64; 2],
    /// `∂h/∂x = sa · da / dx`, `∂h/∂y = −sb · db / dy` (rows run toward −y).
    pub dhdx_per_da: f64,
    pub dhdy_per_db: f64,
}

/// Bilinear weights a quarter of the way from a texel's centre toward the patch's far
/// corner: `z = Σ Z_WEIGHTS[k] h_k`, `da = Σ DA_WEIGHTS[k] h_k`, `db = Σ DB_WEIGHTS[k] h_k`
/// over the corners `[h00, h10, h01, h11]`.
pub const Z_WEIGHTS: [f64; 4] = [0.5625, 0.1875, 0.1875, 0.0625];
pub const DA_WEIGHTS: [f64; 4] = [-0.75, 0.75, -0.25, 0.25];
pub const DB_WEIGHTS: [f64; 4] = [-0.75, -0.25, 0.75, 0.25];

impl QuarterPatch {
    pub fn new(plane: &ObjectPlane, w: usize, h: usize, i: usize, j: usize, q: usize) -> Self {
        let [x, y] = plane.texel_center_mm(i, j, w, h);
        let dx_mm = (plane.max[0] - plane.min[0]) / w as f64;
        let dy_mm = (plane.max[1] - plane.min[1]) / h as f64;
        let (sa, sb) = QUARTERS[q];
        let (sa, sb) = (sa as f64, sb as f64);
        Self {
            xy_mm: [x + sa * 0.25 * dx_mm, y - sb * 0.25 * dy_mm],
            dhdx_per_da: sa / dx_mm,
            dhdy_per_db: -sb / dy_mm,
        }
    }

    /// `(z, da, db)` from the corners' heights.
    pub fn params(heights: &[f64; 4]) -> (f64, f64, f64) {
        let dot = |wts: &[f64; 4]| wts.iter().zip(heights).map(|(a, b)| a * b).sum::<f64>();
        (dot(&Z_WEIGHTS), dot(&DA_WEIGHTS), dot(&DB_WEIGHTS))
    }

    /// The point and unit normal for height `z` and height differences `(da, db)`.
    pub fn point_normal(&self, z: f64, da: f64, db: f64) -> (DVec3, DVec3) {
        let (dhdx, dhdy) = (self.dhdx_per_da * da, self.dhdy_per_db * db);
        (
            DVec3::new(self.xy_mm[0], self.xy_mm[1], z),
            DVec3::new(-dhdx, -dhdy, 1.0).normalize(),
        )
    }

    /// The point and unit normal for the corners' heights.
    pub fn at(&self, heights: &[f64; 4]) -> (DVec3, DVec3) {
        let (z, da, db) = Self::params(heights);
        self.point_normal(z, da, db)
    }
}

/// A world direction in the local frame of normal `n` (the renderer's frame).
pub fn to_local(n: DVec3, w: DVec3) -> V3<f64> {
    let nn = V3::new(n.x, n.y, n.z);
    let (t, b) = nn.basis();
    let w = V3::new(w.x, w.y, w.z);
    V3::new(t.dot(w), b.dot(w), nn.dot(w))
}

/// `I · max(0, −n_l·wi) · |n·wi| / r²` (zero where the light does not shine toward `x`)
/// and `wi` (world) for a light seen from `x`; `None` if `x` is at the light.
pub fn irradiance(light: &LightSpec, x: DVec3, n: DVec3) -> Option<([f64; 3], DVec3)> {
    let p = DVec3::from_array(light.position);
    let d = p - x;
    let r2 = d.length_squared();
    if r2 <= 0.0 {
        return None;
    }
    let wi = d / r2.sqrt();
    let emission = (-DVec3::from_array(light.axis).dot(wi)).max(0.0);
    let g = emission * n.dot(wi).abs() / r2;
    Some((light.intensity.map(|i| i * g), wi))
}

/// One quarter in double precision (see [`Frame`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameF64 {
    pub wi: V3<f64>,
    pub wo: V3<f64>,
    pub irradiance: [f64; 3],
}

/// An observation in double precision (see [`Obs`]): what finite differences of the
/// geometry need, where `f32` rounding would swamp the differences.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObsF64 {
    pub frames: [FrameF64; FRAMES],
    pub radiance: [f64; 3],
}

impl ObsF64 {
    /// Which albedo it involves (as [`Obs::lobe`]).
    pub fn lobe(&self) -> usize {
        lobe_of_sides(self.frames[0].wi.z > 0.0, self.frames[0].wo.z > 0.0)
    }

    /// The compact form stored per texel, for capture `capture`.
    pub fn to_obs(&self, capture: u32) -> Obs {
        let v = |w: V3<f64>| [w.x as f32, w.y as f32, w.z as f32];
        Obs {
            capture,
            frames: self.frames.map(|f| Frame {
                wi: v(f.wi),
                wo: v(f.wo),
                irradiance: f.irradiance.map(|x| x as f32),
            }),
            radiance: self.radiance.map(|x| x as f32),
        }
    }
}

/// One quarter `(x, n)` seen from `eye` under `light`; `lit` says whether the light
/// reaches it (shadowing, tested by the caller). `None` if `x` is at the light.
pub fn quarter_frame(
    light: &LightSpec,
    eye: DVec3,
    (x, n): (DVec3, DVec3),
    lit: bool,
) -> Option<FrameF64> {
    let (e, wi) = irradiance(light, x, n)?;
    let wo = (eye - x).normalize();
    // One frame for both directions (as `to_local`).
    let nn = V3::new(n.x, n.y, n.z);
    let (t, b) = nn.basis();
    let local = |w: DVec3| {
        let w = V3::new(w.x, w.y, w.z);
        V3::new(t.dot(w), b.dot(w), nn.dot(w))
    };
    Some(FrameF64 {
        wi: local(wi),
        wo: local(wo),
        irradiance: if lit { e } else { [0.0; 3] },
    })
}

/// The observation of a texel of geometry `g` seen from `eye` at pixel `px` of `image`,
/// lit by `light`, with `lit(q)` whether quarter `q` is unshadowed — no camera visibility
/// test (the caller has made it). `None` where `px` is outside the image, the light is
/// grazing at the centre (`|cos| < min_light_cos` with the central-difference normal),
/// no quarter is lit, or the quarters disagree on which side light or camera are.
pub fn observe_texel(
    light: &LightSpec,
    image: &RgbImage,
    g: &TexelGeometry,
    eye: DVec3,
    px: DVec2,
    min_light_cos: f64,
    lit: impl Fn(usize) -> bool,
) -> Option<ObsF64> {
    let (e_centre, wi_centre) = irradiance(light, g.centre, g.normal)?;
    if g.normal.dot(wi_centre).abs() < min_light_cos || e_centre.iter().all(|&e| e <= 0.0) {
        return None;
    }
    let mut frames = [FrameF64 {
        wi: V3::new(0.0, 0.0, 1.0),
        wo: V3::new(0.0, 0.0, 1.0),
        irradiance: [0.0; 3],
    }; FRAMES];
    let mut any_lit = false;
    for (q, f) in frames.iter_mut().enumerate() {
        *f = quarter_frame(light, eye, g.quarters[q], lit(q))?;
        any_lit |= f.irradiance.iter().any(|&e| e > 0.0);
    }
    let sides = |f: &FrameF64| (f.wi.z > 0.0, f.wo.z > 0.0);
    if !any_lit || frames.iter().any(|f| sides(f) != sides(&frames[0])) {
        return None;
    }
    let radiance = crate::color::sample_bilinear(image, px.x, px.y)?;
    Some(ObsF64 { frames, radiance })
}

/// Whether every pixel within `margin` of the 2×2 bilinear neighbourhood of `p` is set in
/// `mask` (≥ 128).
pub fn mask_interior(mask: &GrayImage, p: DVec2, margin: usize) -> bool {
    let (x0, y0) = (p.x.floor() as i64, p.y.floor() as i64);
    let m = margin as i64;
    for y in y0 - m..=y0 + 1 + m {
        for x in x0 - m..=x0 + 1 + m {
            if x < 0 || y < 0 || x >= mask.width as i64 || y >= mask.height as i64 {
                return false;
            }
            if !mask.is_set(x as usize, y as usize) {
                return false;
            }
        }
    }
    true
}

/// The Gaussian blur, in pixels, that brings a photo sampled bilinearly at a texel's
/// centre to the average over the texel (module doc, "The photo at the texel's scale"):
/// the texel's footprint in `camera`, `t` pixels on a side (the square root of the
/// projected area of a `w × h` grid's texel at the object plane's centre), is a box of
/// variance `t²/12`; the sample already averages over the pixel's box and the bilinear
/// tent, variance `1/12 + 1/6 = 1/4`; the blur adds the difference, none where the texel
/// is smaller than about 1.7 pixels.
pub fn texel_prefilter_sigma_px(camera: &Camera, plane: &ObjectPlane, w: usize, h: usize) -> f64 {
    let (sx, sy) = (
        (plane.max[0] - plane.min[0]) / w.max(1) as f64,
        (plane.max[1] - plane.min[1]) / h.max(1) as f64,
    );
    let c = DVec3::new(
        0.5 * (plane.min[0] + plane.max[0]),
        0.5 * (plane.min[1] + plane.max[1]),
        0.0,
    );
    let span = |d: DVec3| Some(camera.project(c + 0.5 * d)? - camera.project(c - 0.5 * d)?);
    let (Some(u), Some(v)) = (
        span(DVec3::new(sx, 0.0, 0.0)),
        span(DVec3::new(0.0, sy, 0.0)),
    ) else {
        return 0.0;
    };
    let t2 = (u.x * v.y - u.y * v.x).abs();
    let var = t2 / 12.0 - 0.25;
    if var.is_finite() && var > 0.0 {
        var.sqrt()
    } else {
        0.0
    }
}

/// Gather the observations of every texel set in `mask` (texture space, the height map's
/// size) from the captures listed in `captures` (indices into the bundle's captures; the
/// caller leaves out held-out ones). `height_mm` is the shape.
pub fn gather(
    bundle: &Bundle,
    height_mm: &FloatImage,
    mask: &GrayImage,
    captures: &[usize],
    opts: &GatherOptions,
    monitor: &dyn Monitor,
) -> Result<Observations, FitError> {
    let m = &bundle.manifest;
    let (w, h) = (height_mm.width, height_mm.height);
    if (mask.width, mask.height) != (w, h) {
        return Err(FitError::Invalid(format!(
            "mask is {}×{}, height map {w}×{h}",
            mask.width, mask.height
        )));
    }
    let surface = Heightfield::new(m.object_plane, height_mm, Some(mask))?;
    // Per capture: its camera (built once per camera), light, photo and camera mask.
    struct View<'a> {
        capture: u32,
        camera: usize,
        light: &'a LightSpec,
        image: std::borrow::Cow<'a, RgbImage>,
    }
    let mut cameras: Vec<(Camera, &GrayImage)> = Vec::new();
    let mut camera_ids: Vec<&str> = Vec::new();
    let mut views = Vec::new();
    for &k in captures {
        let cap = m
            .captures
            .get(k)
            .ok_or_else(|| FitError::Invalid(format!("capture index {k} out of range")))?;
        let ci = match camera_ids.iter().position(|id| *id == cap.camera) {
            Some(ci) => ci,
            None => {
                let spec = m.camera(&cap.camera).ok_or_else(|| {
                    FitError::Bundle(format!("capture {k}: unknown camera `{}`", cap.camera))
                })?;
                let cmask = bundle.masks.get(&cap.camera).ok_or_else(|| {
                    FitError::Bundle(format!("no mask for camera `{}`", cap.camera))
                })?;
                cameras.push((Camera::from_spec(spec)?, cmask));
                camera_ids.push(&cap.camera);
                cameras.len() - 1
            }
        };
        let light = m.light(&cap.light).ok_or_else(|| {
            FitError::Bundle(format!("capture {k}: unknown light `{}`", cap.light))
        })?;
        let image = bundle
            .images
            .get(k)
            .ok_or_else(|| FitError::Bundle(format!("capture {k} has no image")))?;
        views.push(View {
            capture: k as u32,
            camera: ci,
            light,
            image: std::borrow::Cow::Borrowed(image),
        });
    }
    // The photos averaged to the texels' footprint, within each camera's mask.
    if opts.texel_prefilter {
        let sigma: Vec<f64> = cameras
            .iter()
            .map(|(cam, _)| texel_prefilter_sigma_px(cam, &m.object_plane, w, h))
            .collect();
        if sigma.iter().any(|&s| s > 0.0) {
            crate::par::for_each_indexed(&mut views, |_, v| {
                let (s, cmask) = (sigma[v.camera], cameras[v.camera].1);
                if s > 0.0 && !monitor.cancelled() {
                    v.image = std::borrow::Cow::Owned(v.image.blurred_within(cmask, s));
                }
            });
            check_cancel(monitor)?;
        }
    }

    // One row of texels per task: (texel, its observations).
    let mut rows: Vec<Vec<(u32, Vec<Obs>)>> = vec![Vec::new(); h];
    let rows_done = std::sync::atomic::AtomicUsize::new(0);
    crate::par::for_each_indexed(&mut rows, |j, out| {
        if monitor.cancelled() {
            return;
        }
        for i in 0..w {
            if !mask.is_set(i, j) || opts.region.is_some_and(|r| !r.contains(i, j)) {
                continue;
            }
            let g = texel_geometry(height_mm, &m.object_plane, i, j);
            let (x, n) = (g.centre, g.normal);
            // Per camera: its centre and the pixel, if the texel is seen.
            let seen: Vec<Option<(DVec3, DVec2)>> = cameras
                .iter()
                .map(|(cam, cmask)| {
                    let eye = cam.center_world();
                    let d = x - eye;
                    let dist = d.length();
                    let ray = Ray {
                        origin: eye,
                        dir: d / dist,
                    };
                    let hit = surface.first_hit(&ray, dist + 1.0)?;
                    // The centre must be the first surface point along the ray.
                    if (hit.t - dist).abs() > 0.02 * (1.0 + dist * 1e-3) + 0.05 {
                        return None;
                    }
                    if n.dot(-ray.dir).abs() < opts.min_view_cos {
                        return None;
                    }
                    let px = cam.project(x)?;
                    mask_interior(cmask, px, opts.mask_margin_px).then_some((eye, px))
                })
                .collect();
            let mut list = Vec::new();
            for v in &views {
                let Some((eye, px)) = seen[v.camera] else {
                    continue;
                };
                let p = DVec3::from_array(v.light.position);
                let lit = |q: usize| {
                    let (xq, nq) = g.quarters[q];
                    surface.visible(xq, nq, p)
                };
                if let Some(o) =
                    observe_texel(v.light, &v.image, &g, eye, px, opts.min_light_cos, lit)
                {
                    list.push(o.to_obs(v.capture));
                }
            }
            if !list.is_empty() {
                out.push(((j * w + i) as u32, list));
            }
        }
        let done = rows_done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        monitor.progress("gather", done as u64, h as u64, None);
    });
    check_cancel(monitor)?;
    let mut o = Observations {
        width: w,
        height: h,
        offsets: vec![0],
        ..Default::default()
    };
    for row in rows {
        for (t, list) in row {
            o.texels.push(t);
            o.obs.extend(list);
            o.offsets.push(o.obs.len() as u32);
        }
    }
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::testkit;

    #[test]
    fn quarters_are_the_height_fields_points_and_normals() {
        // A bumpy 7×5 height map: every texel's quarters (interior, edges and corners,
        // where the border replicates) must be the surface points and patch normals of
        // `Heightfield` at the quarter centres.
        let (w, h) = (7, 5);
        let mut height = FloatImage::new(w, h);
        for j in 0..h {
            for i in 0..w {
                let v = 0.3 * ((i * 7 + j * 3) % 5) as f32 - 0.2 * (j as f32);
                height.data[j * w + i] = v;
            }
        }
        let plane = ObjectPlane {
            min: [-3.0, -2.0],
            max: [4.0, 3.0],
        };
        let hf = Heightfield::new(plane, &height, None).unwrap();
        for j in 0..h {
            for i in 0..w {
                let g = texel_geometry(&height, &plane, i, j);
                let c = hf.point_at_texel(i as f64 + 0.5, j as f64 + 0.5);
                assert!((g.centre - c).length() < 1e-9, "centre {i},{j}");
                for (q, &(sa, sb)) in QUARTERS.iter().enumerate() {
                    let u = i as f64 + 0.5 + 0.25 * sa as f64;
                    let v = j as f64 + 0.5 + 0.25 * sb as f64;
                    let p = hf.point_at_texel(u, v);
                    let (x, n) = g.quarters[q];
                    assert!((x - p).length() < 1e-6, "point {i},{j},{q}: {x} vs {p}");
                    let n_hf = hf.normal_at(p.x, p.y);
                    assert!(
                        (n - n_hf).length() < 1e-6,
                        "normal {i},{j},{q}: {n} vs {n_hf}"
                    );
                }
            }
        }
    }

    #[test]
    fn quarters_predict_photos_of_texel_scale_relief_that_the_centre_normal_misses() {
        // A basic leaf with texels of about a pixel and a half (1.25 mm; as `lamina fit`'s
        // 256² leaf in the paper rig's full-size photos), under front lights seen from the
        // front: the relative mismatch of the predictions on the true shape, from the
        // quarters' mean and from the texel-centre normal alone (their average).
        let mismatch = |bump_mm: f32| -> (f64, f64) {
            let mut truth =
                crate::examples::make("example:leaf", crate::material::ModelKind::Basic, 88, 3)
                    .unwrap();
            let w = truth.width;
            for (k, v) in truth.height_mm.data.iter_mut().enumerate() {
                let (i, j) = (k % w, k / w);
                *v += if (i + j) % 2 == 0 { bump_mm } else { -bump_mm };
            }
            let p = testkit::problem_of(truth, 204, 170, 4);
            let o = p.observations();
            let m = &p.bundle.manifest;
            let g = |n: &str| p.truth.globals[n];
            let model = crate::bsdf::basic::BasicModel::new(
                g("roughness_front"),
                g("roughness_back"),
                g("ior"),
            )
            .unwrap();
            let cams: Vec<Camera> = m
                .cameras
                .iter()
                .map(|c| Camera::from_spec(c).unwrap())
                .collect();
            let (mut quarters, mut centre, mut den) = (0.0, 0.0, 0.0);
            for k in 0..o.len() {
                let t = o.texels[k] as usize;
                let (i, j) = (t % o.width, t / o.width);
                let texel = crate::bsdf::basic::BasicTexel::from_params(&p.truth.basic_at(i, j));
                let geo = texel_geometry(&p.truth.height_mm, &m.object_plane, i, j);
                for ob in o
                    .of(k)
                    .iter()
                    .filter(|ob| ob.is_reflection() && ob.lit_from_front())
                {
                    let cap = &m.captures[ob.capture as usize];
                    let ci = m.cameras.iter().position(|c| c.id == cap.camera).unwrap();
                    let eye = cams[ci].center_world();
                    let light = m.light(&cap.light).unwrap();
                    let (e, wi) = irradiance(light, geo.centre, geo.normal).unwrap();
                    let wo = (eye - geo.centre).normalize();
                    let fc = model.eval(&texel, to_local(geo.normal, wi), to_local(geo.normal, wo));
                    let mut pred = [0.0; 3];
                    for f in &ob.frames {
                        let v = model.eval(&texel, f.wi(), f.wo());
                        for c in 0..3 {
                            pred[c] += FRAME_WEIGHT * v[c] * f.e(c);
                        }
                    }
                    for c in 0..3 {
                        let y = f64::from(ob.radiance[c]);
                        quarters += (pred[c] - y).powi(2);
                        centre += (fc[c] * e[c] - y).powi(2);
                        den += y * y;
                    }
                }
            }
            ((quarters / den).sqrt(), (centre / den).sqrt())
        };
        // With a ±0.06 mm checker of one-texel bumps (facets sloped like `example:leaf`'s
        // veins, at the highest frequency the grid holds) the quarters must more than
        // halve the centre normal's error (measured: 6.3 % against 14.2 %; on the leaf as
        // it is, 2.6 % against 5.5 %).
        let (smooth_quarters, smooth_centre) = mismatch(0.0);
        let (quarters, centre) = mismatch(0.06);
        eprintln!(
            "smooth: quarters {smooth_quarters:.4}, centre {smooth_centre:.4}; \
             bumps: quarters {quarters:.4}, centre {centre:.4}"
        );
        assert!(
            centre > 2.0 * quarters,
            "centre {centre} vs quarters {quarters}"
        );
        assert!(quarters < 0.1, "quarters {quarters}");
    }

    #[test]
    fn observations_of_a_basic_material_predict_its_photos() {
        // A flat-ish small leaf, rendered exactly (basic model): F · E at each observation
        // must match the photo sampled there, up to the footprint averaging of the pixels.
        let p = testkit::problem(crate::material::ModelKind::Basic, 24, 1);
        let o = p.observations();
        assert!(o.len() > 100, "{} texels observed", o.len());
        let g = |n: &str| p.truth.globals[n];
        let model = crate::bsdf::basic::BasicModel::new(
            g("roughness_front"),
            g("roughness_back"),
            g("ior"),
        )
        .unwrap();
        let (mut num, mut den) = (0.0, 0.0);
        for k in 0..o.len() {
            let t = o.texels[k] as usize;
            let (i, j) = (t % o.width, t / o.width);
            let texel = crate::bsdf::basic::BasicTexel::from_params(&p.truth.basic_at(i, j));
            for ob in o.of(k) {
                let mut pred = [0.0; 3];
                for f in &ob.frames {
                    let v = model.eval(&texel, f.wi(), f.wo());
                    for c in 0..3 {
                        pred[c] += super::FRAME_WEIGHT * v[c] * f.e(c);
                    }
                }
                for (p, r) in pred.iter().zip(ob.radiance) {
                    let d = p - f64::from(r);
                    num += d * d;
                    den += p * p;
                }
            }
        }
        let rel = (num / den).sqrt();
        eprintln!("relative RMS mismatch {rel}, {} obs", o.obs.len());
        assert!(rel < 0.05, "relative RMS mismatch {rel}");
    }

    #[test]
    fn the_texel_prefilter_is_the_texels_box_less_the_samples_own_footprint() {
        // The paper rig at full size (612 × 512, f = 1150 px, 300 mm away) over a
        // 100 × 110 mm plane: a texel of a 64-texel-high grid is 1.72 mm, 6.59 px head-on
        // and by |cos θ| less in area for a camera tilted by θ; the sample's own footprint
        // (variance 1/4 px²) is taken off the box's `t²/12`. At 256 texels (1.65 px) the
        // texel is smaller than the sample's footprint: no blur.
        let rig = crate::rig::builtin_rig("paper").unwrap();
        let plane = ObjectPlane {
            min: [-50.0, -55.0],
            max: [50.0, 55.0],
        };
        for spec in &rig.cameras {
            let cam = Camera::from_spec(spec).unwrap();
            let (w, h) = crate::fit::pipeline::texture_size(&plane, 64);
            let t0 = 110.0 / h as f64 * spec.fx / 300.0;
            let cos = cam.forward_world().z.abs();
            let want = (t0 * t0 * cos / 12.0 - 0.25).sqrt();
            let got = texel_prefilter_sigma_px(&cam, &plane, w, h);
            assert!(
                (got - want).abs() < 0.01 * want,
                "{}: {got} px, want {want}",
                spec.id
            );
            let (w, h) = crate::fit::pipeline::texture_size(&plane, 256);
            assert_eq!(
                texel_prefilter_sigma_px(&cam, &plane, w, h),
                0.0,
                "{}",
                spec.id
            );
            // The shape refinement of a 256-texel fit: its stages' 2 and 1 px of blur
            // already cover their grids' texels (a quarter and a half of 256), so their
            // photos are blurred as before.
            for stage in &crate::fit::refine::RefineOptions::default().stages {
                let ds = stage.downsample.max(1);
                let need = texel_prefilter_sigma_px(&cam, &plane, w / ds, h / ds);
                assert!(need <= stage.blur_px, "{}: 1/{ds}: {need} px", spec.id);
            }
        }
    }

    #[test]
    fn a_prefiltered_photo_is_sampled_at_the_texels_scale() {
        // A pixel checker (1 and 3) in place of every photo, seen on a 16-texel grid
        // (texels of about 9 px in these 204 × 170 cameras): sampled bilinearly at the
        // texels' centres it gives anything from 1 to 3, averaged to the texel's
        // footprint (within the camera's mask) the checker's mean, 2.
        let mut p = testkit::problem(crate::material::ModelKind::Basic, 16, 1);
        for img in &mut p.bundle.images {
            for y in 0..img.height {
                for x in 0..img.width {
                    img.set(x, y, if (x + y) % 2 == 0 { [1.0; 3] } else { [3.0; 3] });
                }
            }
        }
        let all: Vec<usize> = (0..p.bundle.manifest.captures.len()).collect();
        let spread = |prefilter: bool| {
            let opts = GatherOptions {
                texel_prefilter: prefilter,
                ..Default::default()
            };
            let o = gather(
                &p.bundle,
                &p.truth.height_mm,
                &p.truth.mask,
                &all,
                &opts,
                &crate::fit::Silent,
            )
            .unwrap();
            assert!(o.obs.len() > 100, "{} observations", o.obs.len());
            o.obs
                .iter()
                .map(|ob| (f64::from(ob.radiance[0]) - 2.0).abs())
                .fold(0.0, f64::max)
        };
        let (on, off) = (spread(true), spread(false));
        assert!(on < 0.05, "prefiltered: {on} off the mean");
        assert!(off > 0.3, "point samples: only {off} off the mean");
    }
}
