//! `manifest.json` of a capture bundle, exactly as `bundle.md` defines it.
//!
//! Unknown fields are kept (`extra`) and written back, so a round trip loses nothing.

use serde::{Deserialize, Serialize};

pub const BUNDLE_FORMAT: &str = "lamina-bundle";
pub const BUNDLE_VERSION: u32 = 1;

/// Which side of the object a camera looks at or a light shines on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Front,
    Back,
}

/// The rectangle (mm, world x and y) that the material's textures cover.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectPlane {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl ObjectPlane {
    /// World `(x, y)` in mm of the centre of texel `(i, j)` of a `w × h` texture.
    pub fn texel_center_mm(&self, i: usize, j: usize, w: usize, h: usize) -> [f64; 2] {
        [
            self.min[0] + (i as f64 + 0.5) / w as f64 * (self.max[0] - self.min[0]),
            self.max[1] - (j as f64 + 0.5) / h as f64 * (self.max[1] - self.min[1]),
        ]
    }
    /// Continuous texel coordinates `(u, v)` of world `(x, y)`: texel `(i, j)` spans
    /// `[i, i+1) × [j, j+1)`.
    pub fn mm_to_texel(&self, x: f64, y: f64, w: usize, h: usize) -> [f64; 2] {
        [
            (x - self.min[0]) / (self.max[0] - self.min[0]) * w as f64,
            (self.max[1] - y) / (self.max[1] - self.min[1]) * h as f64,
        ]
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraSpec {
    pub id: String,
    pub side: Side,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// OpenCV `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
    /// Row-major rigid transform from world (mm) to the OpenCV camera frame.
    pub world_to_camera: [[f64; 4]; 4],
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightSpec {
    pub id: String,
    pub side: Side,
    /// mm.
    pub position: [f64; 3],
    /// Unit emission axis.
    pub axis: [f64; 3],
    /// Disc radius, mm.
    pub radius: f64,
    /// Radiant intensity along the axis, RGB.
    pub intensity: [f64; 3],
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaptureSpec {
    pub camera: String,
    pub light: String,
    /// Path of the EXR relative to the bundle root.
    pub image: String,
    #[serde(default)]
    pub holdout: bool,
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    pub units: String,
    pub object_plane: ObjectPlane,
    pub cameras: Vec<CameraSpec>,
    pub lights: Vec<LightSpec>,
    /// Empty for a rig file (a manifest without captures).
    #[serde(default)]
    pub captures: Vec<CaptureSpec>,
    /// Mask path by camera id.
    #[serde(default)]
    pub masks: std::collections::BTreeMap<String, String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture_info: Option<serde_json::Value>,
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Manifest {
    pub fn camera(&self, id: &str) -> Option<&CameraSpec> {
        self.cameras.iter().find(|c| c.id == id)
    }
    pub fn light(&self, id: &str) -> Option<&LightSpec> {
        self.lights.iter().find(|l| l.id == id)
    }
}
