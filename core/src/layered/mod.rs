//! The position-free layered model (paper Sec. 5.3–5.4; Guo et al. 2018).

use serde::{Deserialize, Serialize};

/// The layered model's parameters at one point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayeredParams {
    /// Single-scattering albedo of the front volume layer, RGB in [0, 1).
    pub albedo_front: [f64; 3],
    /// Optical thickness τ = σt·d of the front layer, RGB, > 0.
    pub thickness_front: [f64; 3],
    pub albedo_back: [f64; 3],
    pub thickness_back: [f64; 3],
    /// Henyey–Greenstein mean cosine of the front layer.
    pub g_front: f64,
    pub g_back: f64,
    /// GGX alpha of the front interface.
    pub roughness_front: f64,
    pub roughness_back: f64,
    pub ior: f64,
}
