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

/// Each camera's mask of the surface, by camera id.
pub(crate) fn render_masks(manifest: &Manifest, hf: &Heightfield) -> BTreeMap<String, GrayImage> {
    let mut out = BTreeMap::new();
    for spec in &manifest.cameras {
        let cam = Camera::from_spec(spec).unwrap();
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut mask = GrayImage::new(w, h);
        crate::par::for_each_row(&mut mask.data, w, |j, row| {
            for (i, o) in row.iter_mut().enumerate() {
                let hit = cam
                    .ray(DVec2::new(i as f64, j as f64))
                    .and_then(|r| hf.first_hit(&r, f64::INFINITY));
                *o = if hit.is_some() { 255 } else { 0 };
            }
        });
        out.insert(spec.id.clone(), mask);
    }
    out
}

/// Each camera's coverage image, by camera id: the fraction of `n × n` stratified points
/// of each pixel (centre at integer coordinates, extent ±½) whose ray hits the surface —
/// a photo of a uniformly bright object on a black background.
pub(crate) fn render_coverage(
    manifest: &Manifest,
    hf: &Heightfield,
    n: usize,
) -> BTreeMap<String, FloatImage> {
    let mut out = BTreeMap::new();
    for spec in &manifest.cameras {
        let cam = Camera::from_spec(spec).unwrap();
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut img = FloatImage::new(w, h);
        crate::par::for_each_row(&mut img.data, w, |j, row| {
            for (i, o) in row.iter_mut().enumerate() {
                let mut hits = 0usize;
                for b in 0..n {
                    for a in 0..n {
                        let p = DVec2::new(
                            i as f64 - 0.5 + (a as f64 + 0.5) / n as f64,
                            j as f64 - 0.5 + (b as f64 + 0.5) / n as f64,
                        );
                        let hit = cam.ray(p).and_then(|r| hf.first_hit(&r, f64::INFINITY));
                        hits += usize::from(hit.is_some());
                    }
                }
                *o = hits as f32 / (n * n) as f32;
            }
        });
        out.insert(spec.id.clone(), img);
    }
    out
}
