//! The forward renderer (image space): what a bundle camera sees under one light for a
//! material, following `model.md`'s measurement model,
//!
//! `L = F(wi, wo) · I · max(0, −n_l·wi) · |n·wi| / r² · V(x, p)`,
//!
//! averaged over each pixel's footprint with several jittered samples. The basic model is
//! evaluated exactly; the layered model with one Monte Carlo path per sample, so its
//! noise falls as the sample count grows. One camera ray per sample is shared by every
//! light; rows run in parallel natively (rayon) and in sequence in wasm, with the same
//! result for a seed.

use crate::bsdf::basic::{BasicError, BasicModel, BasicTexel};
use crate::bundle::{CameraSpec, LightSpec};
use crate::geometry::heightfield::Hit;
use crate::geometry::{Camera, GeometryError, Heightfield};
use crate::image::{GrayImage, RgbImage};
use crate::layered::{self, WalkConfig};
use crate::material::{Material, ModelKind};
use crate::math::{Sampler, V3};
use glam::{DVec2, DVec3};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

pub mod contact;
pub mod noise;

/// Why a render could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error("material: {0}")]
    Basic(#[from] BasicError),
    #[error("material: {0}")]
    Material(String),
    #[error("cancelled")]
    Cancelled,
}

/// Settings of a render.
#[derive(Clone, Copy, Debug)]
pub struct RenderOptions {
    /// Samples per pixel (footprint positions; one layered path each).
    pub spp: u32,
    pub seed: u64,
    /// The layered model's estimator and path-length limit.
    pub walk: WalkConfig,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            spp: 16,
            seed: 1,
            walk: WalkConfig {
                estimator: layered::Estimator::Preintegrated,
                max_bounces: 32,
            },
        }
    }
}

enum Shader {
    Basic(BasicModel<f64>),
    Layered,
}

/// A material ready to render: its surface and its model.
pub struct Scene<'a> {
    material: &'a Material,
    surface: Heightfield,
    shader: Shader,
}

/// What one camera sees: an image per light, the variance of each pixel's mean, and the
/// object's mask.
#[derive(Clone, Debug)]
pub struct CameraImages {
    pub images: Vec<RgbImage>,
    /// Per pixel and channel: the variance of the pixel's mean over its samples.
    pub variance: Vec<RgbImage>,
    pub mask: GrayImage,
}

impl<'a> Scene<'a> {
    pub fn new(material: &'a Material) -> Result<Self, RenderError> {
        let surface = Heightfield::from_material(material)?;
        let g = |name: &str| {
            material
                .globals
                .get(name)
                .copied()
                .ok_or_else(|| RenderError::Material(format!("missing global `{name}`")))
        };
        let shader = match material.model {
            ModelKind::Basic => Shader::Basic(BasicModel::new(
                g("roughness_front")?,
                g("roughness_back")?,
                g("ior")?,
            )?),
            // Texel values are validated when a material is loaded (`bundle::io`).
            ModelKind::Layered => Shader::Layered,
        };
        Ok(Self {
            material,
            surface,
            shader,
        })
    }

    pub fn surface(&self) -> &Heightfield {
        &self.surface
    }

    /// `F(wi, wo)` at a hit, directions in world space; one path (walked with `walk`)
    /// for the layered model.
    fn bsdf(
        &self,
        hit: &Hit,
        wi: DVec3,
        wo: DVec3,
        walk: WalkConfig,
        rng: &mut Sampler,
    ) -> [f64; 3] {
        let n = hit.normal;
        let (t, b) = V3::new(n.x, n.y, n.z).basis();
        let local = |w: DVec3| {
            let w = V3::new(w.x, w.y, w.z);
            V3::new(t.dot(w), b.dot(w), V3::new(n.x, n.y, n.z).dot(w))
        };
        let (wi_l, wo_l) = (local(wi), local(wo));
        let [i, j] = hit.texel_index;
        match &self.shader {
            Shader::Basic(m) => {
                let texel = BasicTexel::from_params(&self.material.basic_at(i, j));
                m.eval(&texel, wi_l, wo_l)
            }
            Shader::Layered => {
                layered::eval_sample_hero(&self.material.layered_at(i, j), wi_l, wo_l, walk, rng)
            }
        }
    }

    /// The measured radiance at a hit seen from `eye` under `light` (`model.md`).
    pub fn radiance(
        &self,
        hit: &Hit,
        eye: DVec3,
        light: &LightSpec,
        walk: WalkConfig,
        rng: &mut Sampler,
    ) -> [f64; 3] {
        let x = hit.point;
        let p = DVec3::from_array(light.position);
        let to_light = p - x;
        let r2 = to_light.length_squared();
        if r2 <= 0.0 {
            return [0.0; 3];
        }
        let wi = to_light / r2.sqrt();
        let emission = (-DVec3::from_array(light.axis).dot(wi)).max(0.0);
        if emission == 0.0 || !self.surface.visible(x, hit.normal, p) {
            return [0.0; 3];
        }
        let wo = (eye - x).normalize();
        let f = self.bsdf(hit, wi, wo, walk, rng);
        let g = emission * hit.normal.dot(wi).abs() / r2;
        [0, 1, 2].map(|c| f[c] * light.intensity[c] * g)
    }

    /// Render what `camera` sees under each of `lights`. `rows_done` counts finished rows
    /// (for progress); setting `cancel` stops the render with [`RenderError::Cancelled`].
    pub fn render_camera(
        &self,
        camera: &CameraSpec,
        lights: &[&LightSpec],
        opts: &RenderOptions,
        rows_done: &AtomicUsize,
        cancel: &AtomicBool,
    ) -> Result<CameraImages, RenderError> {
        let cam = Camera::from_spec(camera)?;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let eye = cam.center_world();
        let spp = opts.spp.max(1);
        let nl = lights.len();
        // Stratify the footprint on a k×k grid where spp is a square, else jitter freely.
        let k = (spp as f64).sqrt().round() as u32;
        let stratified = k * k == spp;
        let cam_stream = camera_stream(&camera.id);

        let row = |y: usize| -> Option<RowOut> {
            if cancel.load(Ordering::Relaxed) {
                return None;
            }
            let mut out = RowOut::new(w, nl);
            for x in 0..w {
                let mut rng = Sampler::new(opts.seed, cam_stream ^ ((y * w + x) as u64));
                let mut sum = vec![[0.0f64; 3]; nl];
                let mut sum_sq = vec![[0.0f64; 3]; nl];
                for s in 0..spp {
                    let [u, v] = rng.next_2d();
                    let (du, dv) = if stratified {
                        (
                            ((s % k) as f64 + u) / k as f64,
                            ((s / k) as f64 + v) / k as f64,
                        )
                    } else {
                        (u, v)
                    };
                    // Pixel centres at integer coordinates: the footprint is ±½.
                    let pixel = DVec2::new(x as f64 - 0.5 + du, y as f64 - 0.5 + dv);
                    let Some(ray) = cam.ray(pixel) else { continue };
                    let Some(hit) = self.surface.first_hit(&ray, f64::INFINITY) else {
                        continue;
                    };
                    for (l, light) in lights.iter().enumerate() {
                        let r = self.radiance(&hit, eye, light, opts.walk, &mut rng);
                        for c in 0..3 {
                            sum[l][c] += r[c];
                            sum_sq[l][c] += r[c] * r[c];
                        }
                    }
                }
                let n = f64::from(spp);
                for l in 0..nl {
                    let mean = sum[l].map(|s| s / n);
                    let var = [0, 1, 2].map(|c| {
                        ((sum_sq[l][c] / n - mean[c] * mean[c]).max(0.0) / (n - 1.0).max(1.0))
                            as f32
                    });
                    out.images[l][x] = mean.map(|m| m as f32);
                    out.variance[l][x] = var;
                }
                let centre = cam.ray(DVec2::new(x as f64, y as f64));
                out.mask[x] = match centre.and_then(|r| self.surface.first_hit(&r, f64::INFINITY)) {
                    Some(_) => 255,
                    None => 0,
                };
            }
            rows_done.fetch_add(1, Ordering::Relaxed);
            Some(out)
        };

        #[cfg(feature = "parallel")]
        let rows: Vec<Option<RowOut>> = {
            use rayon::prelude::*;
            (0..h).into_par_iter().map(row).collect()
        };
        #[cfg(not(feature = "parallel"))]
        let rows: Vec<Option<RowOut>> = (0..h).map(row).collect();

        let mut result = CameraImages {
            images: vec![RgbImage::new(w, h); nl],
            variance: vec![RgbImage::new(w, h); nl],
            mask: GrayImage::new(w, h),
        };
        for (y, r) in rows.into_iter().enumerate() {
            let r = r.ok_or(RenderError::Cancelled)?;
            for l in 0..nl {
                result.images[l].data[y * w..(y + 1) * w].copy_from_slice(&r.images[l]);
                result.variance[l].data[y * w..(y + 1) * w].copy_from_slice(&r.variance[l]);
            }
            result.mask.data[y * w..(y + 1) * w].copy_from_slice(&r.mask);
        }
        Ok(result)
    }
}

/// One rendered row.
struct RowOut {
    images: Vec<Vec<[f32; 3]>>,
    variance: Vec<Vec<[f32; 3]>>,
    mask: Vec<u8>,
}

impl RowOut {
    fn new(w: usize, lights: usize) -> Self {
        Self {
            images: vec![vec![[0.0; 3]; w]; lights],
            variance: vec![vec![[0.0; 3]; w]; lights],
            mask: vec![0; w],
        }
    }
}

/// A stream number per camera id (FNV-1a), so cameras draw independent numbers.
fn camera_stream(id: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in id.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h << 24
}

#[cfg(test)]
mod tests;
