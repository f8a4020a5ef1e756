//! A fitted (or procedurally made) material: textures over `object_plane`, a height map,
//! a consensus mask and the model's global parameters (`bundle.md`, "The fitted material").

use crate::bsdf::basic::BasicParams;
use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::layered::LayeredParams;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub const MATERIAL_FORMAT: &str = "lamina-material";
pub const MATERIAL_VERSION: u32 = 1;

/// Which appearance model a material uses (`model.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    Basic,
    Layered,
}

impl ModelKind {
    /// The per-texel RGB textures of this model, in `bundle.md`'s order.
    pub fn texture_names(self) -> &'static [&'static str] {
        match self {
            ModelKind::Basic => &["diffuse_front", "diffuse_back", "transmission"],
            ModelKind::Layered => &[
                "albedo_front",
                "albedo_back",
                "thickness_front",
                "thickness_back",
            ],
        }
    }
    /// The global (per-material) parameters of this model.
    pub fn global_names(self) -> &'static [&'static str] {
        match self {
            ModelKind::Basic => &["roughness_front", "roughness_back", "ior"],
            ModelKind::Layered => &[
                "roughness_front",
                "roughness_back",
                "g_front",
                "g_back",
                "ior",
            ],
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub model: ModelKind,
    pub object_plane: ObjectPlane,
    /// Texture size in texels; every texture, the height map and the mask share it.
    pub width: usize,
    pub height: usize,
    pub globals: BTreeMap<String, f64>,
    /// RGB textures by parameter name (`ModelKind::texture_names`).
    pub textures: BTreeMap<String, RgbImage>,
    /// Displacement along +z, mm.
    pub height_mm: FloatImage,
    /// Consensus mask in texture space.
    pub mask: GrayImage,
    /// The fit record of `material.json` (losses, iterations, holdout RMSE, ...).
    pub fit: serde_json::Value,
    /// Unknown fields of `material.json`, kept for a lossless round trip.
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Material {
    fn global(&self, name: &str) -> f64 {
        self.globals.get(name).copied().unwrap_or(0.0)
    }
    fn texel(&self, name: &str, i: usize, j: usize) -> [f64; 3] {
        match self.textures.get(name) {
            Some(t) => t.get(i, j).map(f64::from),
            None => [0.0; 3],
        }
    }
    /// The basic model's parameters at texel `(i, j)` (a basic material; validated on load).
    pub fn basic_at(&self, i: usize, j: usize) -> BasicParams {
        BasicParams {
            diffuse_front: self.texel("diffuse_front", i, j),
            diffuse_back: self.texel("diffuse_back", i, j),
            transmission: self.texel("transmission", i, j),
            roughness_front: self.global("roughness_front"),
            roughness_back: self.global("roughness_back"),
            ior: self.global("ior"),
        }
    }
    /// The layered model's parameters at texel `(i, j)` (a layered material).
    pub fn layered_at(&self, i: usize, j: usize) -> LayeredParams {
        LayeredParams {
            albedo_front: self.texel("albedo_front", i, j),
            albedo_back: self.texel("albedo_back", i, j),
            thickness_front: self.texel("thickness_front", i, j),
            thickness_back: self.texel("thickness_back", i, j),
            g_front: self.global("g_front"),
            g_back: self.global("g_back"),
            roughness_front: self.global("roughness_front"),
            roughness_back: self.global("roughness_back"),
            ior: self.global("ior"),
        }
    }
}
