//! Texture-space observations: for every texel of a fixed shape, what each capture that
//! sees it measured, and under which geometry.
//!
//! `model.md`'s measurement model at a surface point `x` with normal `n` is
//! `L = F(wi, wo) · I · max(0, −n_l·wi) · |n·wi| / r² · V(x, p)`. Everything but `F` is
//! geometry, fixed once the shape is: so an observation stores the local directions
//! (`wi`, `wo` in the texel's shading frame), the *irradiance factor*
//! `E = I · max(0, −n_l·wi) · |n·wi| / r²` (RGB) and the observed radiance, and the
//! predicted value of any material is `F(wi, wo) · E`. The observed radiance is the photo
//! sampled (bilinearly) where the texel's centre projects; a texel is observed by a capture
//! when its centre is the first surface point along the camera ray (not hidden by another
//! part of the sheet), the light reaches it unshadowed, and the photo's pixels around the
//! projection all lie inside the camera's mask (no mixed object/background pixels).
//!
//! The shading frame is that of the height map's central-difference normal at the texel
//! centre (the average of the four bilinear patches that meet there), the frame the
//! renderer's footprint samples average to.

use super::{check_cancel, FitError, Monitor};
use crate::bundle::{Bundle, LightSpec, ObjectPlane};
use crate::geometry::{Camera, Heightfield, Ray};
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::math::V3;
use glam::{DVec2, DVec3};

/// One capture's view of one texel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obs {
    /// Index into the bundle's `captures`.
    pub capture: u32,
    /// Toward the light, local frame (`+z` the front normal).
    pub wi: [f32; 3],
    /// Toward the camera, local frame.
    pub wo: [f32; 3],
    /// `I · max(0, −n_l·wi) · |n·wi| / r²` per channel: the predicted radiance is `F · E`.
    pub irradiance: [f32; 3],
    /// The photo's radiance at the texel's projection.
    pub radiance: [f32; 3],
}

impl Obs {
    pub fn wi(&self) -> V3<f64> {
        V3::new(self.wi[0].into(), self.wi[1].into(), self.wi[2].into())
    }
    pub fn wo(&self) -> V3<f64> {
        V3::new(self.wo[0].into(), self.wo[1].into(), self.wo[2].into())
    }
    /// Whether the light and the camera are on the same side (reflection, `model.md`).
    pub fn is_reflection(&self) -> bool {
        (self.wi[2] > 0.0) == (self.wo[2] > 0.0)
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
        }
    }
}

/// Centre point (mm) and central-difference unit normal of texel `(i, j)` of a height map.
pub fn texel_frame(
    height_mm: &FloatImage,
    plane: &ObjectPlane,
    i: usize,
    j: usize,
) -> (DVec3, DVec3) {
    texel_frame_with(plane, height_mm.width, height_mm.height, i, j, |i, j| {
        f64::from(height_mm.get(i, j))
    })
}

/// [`texel_frame`] for heights given by `at(i, j)` on a `w × h` grid.
pub fn texel_frame_with(
    plane: &ObjectPlane,
    w: usize,
    h: usize,
    i: usize,
    j: usize,
    at: impl Fn(usize, usize) -> f64,
) -> (DVec3, DVec3) {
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
    let n = DVec3::new(-dhdx, -dhdy, 1.0).normalize();
    (DVec3::new(x, y, at(i, j)), n)
}

/// A world direction in the local frame of normal `n` (the renderer's frame).
pub fn to_local(n: DVec3, w: DVec3) -> V3<f64> {
    let nn = V3::new(n.x, n.y, n.z);
    let (t, b) = nn.basis();
    let w = V3::new(w.x, w.y, w.z);
    V3::new(t.dot(w), b.dot(w), nn.dot(w))
}

/// `I · max(0, −n_l·wi) · |n·wi| / r²` and `wi` (world) for a light seen from `x`.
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
    (g > 0.0).then(|| (light.intensity.map(|i| i * g), wi))
}

/// An observation in double precision (see [`Obs`]): what finite differences of the
/// geometry need, where `f32` rounding would swamp the differences.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObsF64 {
    pub wi: V3<f64>,
    pub wo: V3<f64>,
    pub irradiance: [f64; 3],
    pub radiance: [f64; 3],
}

impl ObsF64 {
    /// Which albedo it involves (as [`super::basic::lobe_of`]).
    pub fn lobe(&self) -> usize {
        match (self.wi.z > 0.0, self.wo.z > 0.0) {
            (true, true) => 0,
            (false, false) => 1,
            _ => 2,
        }
    }

    /// The compact form stored per texel, for capture `capture`.
    pub fn to_obs(&self, capture: u32) -> Obs {
        let v = |w: V3<f64>| [w.x as f32, w.y as f32, w.z as f32];
        Obs {
            capture,
            wi: v(self.wi),
            wo: v(self.wo),
            irradiance: self.irradiance.map(|x| x as f32),
            radiance: self.radiance.map(|x| x as f32),
        }
    }
}

/// The observation of surface point `x` (normal `n`) seen along `wo` (world, toward the
/// camera) at pixel `px` of `image`, lit by `light` — no visibility test (the caller has
/// made it). `None` where the light does not reach the side it faces or `px` is outside
/// the image.
pub fn observe_at(
    light: &LightSpec,
    image: &RgbImage,
    x: DVec3,
    n: DVec3,
    wo: DVec3,
    px: DVec2,
) -> Option<ObsF64> {
    let (e, wi) = irradiance(light, x, n)?;
    let radiance = crate::color::sample_bilinear(image, px.x, px.y)?;
    Some(ObsF64 {
        wi: to_local(n, wi),
        wo: to_local(n, wo),
        irradiance: e,
        radiance,
    })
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
        image: &'a RgbImage,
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
            image,
        });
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
            let (x, n) = texel_frame(height_mm, &m.object_plane, i, j);
            // Per camera: the local view direction and the pixel, if the texel is seen.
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
                    let wo = -ray.dir;
                    if n.dot(wo).abs() < opts.min_view_cos {
                        return None;
                    }
                    let px = cam.project(x)?;
                    mask_interior(cmask, px, opts.mask_margin_px).then_some((wo, px))
                })
                .collect();
            let mut list = Vec::new();
            for v in &views {
                let Some((wo, px)) = seen[v.camera] else {
                    continue;
                };
                if !surface.visible(x, n, DVec3::from_array(v.light.position)) {
                    continue;
                }
                if let Some(o) = observe_at(v.light, v.image, x, n, wo, px) {
                    if o.wi.z.abs() >= opts.min_light_cos {
                        list.push(o.to_obs(v.capture));
                    }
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
    use crate::fit::testkit;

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
                let f = model.eval(&texel, ob.wi(), ob.wo());
                for ((fc, e), r) in f.iter().zip(ob.irradiance).zip(ob.radiance) {
                    let pred = fc * f64::from(e);
                    let d = pred - f64::from(r);
                    num += d * d;
                    den += pred * pred;
                }
            }
        }
        let rel = (num / den).sqrt();
        eprintln!("relative RMS mismatch {rel}, {} obs", o.obs.len());
        assert!(rel < 0.05, "relative RMS mismatch {rel}");
    }
}
