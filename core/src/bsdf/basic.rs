//! The basic two-sided model (paper Sec. 5.2, `model.md`).

use serde::{Deserialize, Serialize};

/// The basic model's parameters at one point (RGB per texel, scalars global).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasicParams {
    pub diffuse_front: [f64; 3],
    pub diffuse_back: [f64; 3],
    pub transmission: [f64; 3],
    /// GGX alpha of the front side.
    pub roughness_front: f64,
    /// GGX alpha of the back side.
    pub roughness_back: f64,
    pub ior: f64,
}
