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
