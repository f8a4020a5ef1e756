//! Small synthetic scenes for the geometry tests: the paper rig scaled down, masks
//! rendered the way the simulator renders them (a pixel is object when the ray through
//! its centre hits the surface), and edge images as a photo sees the outline (each
//! pixel's covered fraction).

use crate::bundle::Manifest;
use crate::geometry::{Camera, Heightfield};
use crate::image::{FloatImage, GrayImage};
use crate::rig;
use glam::DVec2;
use std::collections::BTreeMap;

/// The paper rig with every camera resampled to `width × height` pixels.
pub(crate) fn paper_rig(width: u32, height: u32) -> Manifest {
    let m = rig::builtin_rig("paper").unwrap();
    rig::with_resolution(&m, width, height).unwrap()
}

/// `f(camera, pixel position)` at every pixel of each camera (pixel centres at integer
/// coordinates), row-major, by camera id with the image's size.
fn per_pixel<T: Clone + Default + Send>(
    manifest: &Manifest,
    f: impl Fn(&Camera, DVec2) -> T + Sync,
) -> BTreeMap<String, (usize, usize, Vec<T>)> {
    let mut out = BTreeMap::new();
    for spec in &manifest.cameras {
        let cam = Camera::from_spec(spec).unwrap();
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut data = vec![T::default(); w * h];
        crate::par::for_each_row(&mut data, w, |j, row| {
            for (i, o) in row.iter_mut().enumerate() {
                *o = f(&cam, DVec2::new(i as f64, j as f64));
            }
        });
        out.insert(spec.id.clone(), (w, h, data));
    }
    out
}

/// Whether the ray through `p` hits the surface.
fn hits(cam: &Camera, hf: &Heightfield, p: DVec2) -> bool {
    cam.ray(p)
        .and_then(|r| hf.first_hit(&r, f64::INFINITY))
        .is_some()
}

/// Each camera's mask of the surface, by camera id.
pub(crate) fn render_masks(manifest: &Manifest, hf: &Heightfield) -> BTreeMap<String, GrayImage> {
    per_pixel(manifest, |cam, p| if hits(cam, hf, p) { 255u8 } else { 0 })
        .into_iter()
        .map(|(id, (width, height, data))| {
            (
                id,
                GrayImage {
                    width,
                    height,
                    data,
                },
            )
        })
        .collect()
}

/// Each camera's coverage image, by camera id: the fraction of `n × n` stratified points
/// of each pixel (centre at integer coordinates, extent ±½) whose ray hits the surface —
/// a photo of a uniformly bright object on a black background.
pub(crate) fn render_coverage(
    manifest: &Manifest,
    hf: &Heightfield,
    n: usize,
) -> BTreeMap<String, FloatImage> {
    let offset = |k: usize| -0.5 + (k as f64 + 0.5) / n as f64;
    per_pixel(manifest, |cam, p| {
        let mut count = 0usize;
        for b in 0..n {
            for a in 0..n {
                count += usize::from(hits(cam, hf, p + DVec2::new(offset(a), offset(b))));
            }
        }
        count as f32 / (n * n) as f32
    })
    .into_iter()
    .map(|(id, (width, height, data))| {
        (
            id,
            FloatImage {
                width,
                height,
                data,
            },
        )
    })
    .collect()
}
