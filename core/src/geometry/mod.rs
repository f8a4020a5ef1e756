//! Geometry of a capture: the cameras (OpenCV pinhole with distortion) and the object's
//! displaced surface (a heightfield over `object_plane`), with the ray casts the renderer
//! and the fitter need — first hit from a camera and self-shadowing toward a light
//! (`model.md`, "Measurement model"; `bundle.md`, "Texture space").
//!
//! All geometry is `f64` (`glam::DVec3`, `DMat4`), world lengths in millimetres, world
//! frame of `bundle.md`: the object near `z = 0`, its front toward `+z`.

pub mod camera;
pub mod heightfield;

pub use camera::Camera;
pub use heightfield::{Heightfield, Hit};

use glam::DVec3;

/// A ray `origin + t · dir`, `t ≥ 0`; `dir` is a unit vector, so `t` is a distance in mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: DVec3,
    pub dir: DVec3,
}

impl Ray {
    /// The point at parameter `t` (mm along the ray).
    #[inline]
    pub fn at(&self, t: f64) -> DVec3 {
        self.origin + self.dir * t
    }
}

/// Why a camera or heightfield could not be built from its description.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    #[error("camera `{camera}`: field `{field}`: {problem}")]
    Camera {
        camera: String,
        field: &'static str,
        problem: String,
    },
    #[error("heightfield: {0}")]
    Heightfield(String),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::examples;
    use crate::material::ModelKind;
    use crate::rig;
    use glam::DVec2;

    /// The pieces together: the paper rig's front0 looking at the curled example leaf.
    /// A high light (f0, 75° elevation) must leave essentially no shadow (no "acne" from
    /// the surface shadowing itself at its own hit points), a grazing one (f4, 12°) some;
    /// the back camera sees the same leaf from below.
    #[test]
    fn example_leaf_in_the_paper_rig() {
        let m = examples::make("example:leaf", ModelKind::Basic, 256, 1).unwrap();
        let hf = Heightfield::from_material(&m).unwrap();
        let rig = rig::builtin_rig("paper").unwrap();
        let cam = Camera::from_spec(rig.camera("front0").unwrap()).unwrap();
        let back = Camera::from_spec(rig.camera("back0").unwrap()).unwrap();
        let high = DVec3::from_array(rig.light("f0").unwrap().position);
        let grazing = DVec3::from_array(rig.light("f4").unwrap().position);
        let (mut hits, mut shadow_high, mut shadow_grazing, mut back_hits) = (0, 0, 0, 0);
        for j in (0..cam.height).step_by(4) {
            for i in (0..cam.width).step_by(4) {
                let px = DVec2::new(i as f64, j as f64);
                let Some(ray) = cam.ray(px) else { continue };
                if let Some(hit) = hf.first_hit(&ray, f64::INFINITY) {
                    assert!(hit.front_facing);
                    hits += 1;
                    shadow_high += usize::from(hf.occluded(hit.point, hit.normal, high));
                    shadow_grazing += usize::from(hf.occluded(hit.point, hit.normal, grazing));
                    // The point projects back to its pixel.
                    assert!((cam.project(hit.point).unwrap() - px).length() < 1e-6);
                }
                if let Some(hit) = back.ray(px).and_then(|r| hf.first_hit(&r, f64::INFINITY)) {
                    assert!(!hit.front_facing);
                    back_hits += 1;
                }
            }
        }
        eprintln!("hits {hits}, back {back_hits}, shadowed: high light {shadow_high}, grazing {shadow_grazing}");
        assert!(hits > 2500, "{hits}");
        assert!(
            back_hits as f64 > 0.8 * hits as f64,
            "{back_hits} vs {hits}"
        );
        assert!(
            (shadow_high as f64) < 0.002 * hits as f64,
            "{shadow_high} of {hits}"
        );
        assert!(
            shadow_grazing > 0,
            "a curled leaf under a 12° light casts some shadow"
        );
    }
}
