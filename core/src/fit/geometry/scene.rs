//! Small synthetic scenes for the geometry tests: the paper rig scaled down, and masks
//! rendered the way the simulator renders them (a pixel is object when the ray through
//! its centre hits the surface).

use crate::bundle::Manifest;
use crate::geometry::{Camera, Heightfield};
use crate::image::GrayImage;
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
