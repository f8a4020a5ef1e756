//! # lamina-core
//!
//! The library behind Lamina: the appearance models of Deng et al. 2024, "Reconstructing
//! Translucent Thin Objects from Photos" (the basic two-sided SVBSDF and the
//! position-free layered model of Guo et al. 2018 with pre-integrated distance sampling),
//! and, built on them, bundle I/O, rendering and fitting.
//!
//! Everything here compiles natively and to `wasm32-unknown-unknown`: no platform code.
//! Conventions (frames, units, parameter names) are those of the project's `model.md`.

pub mod bsdf;
pub mod bundle;
pub mod calib;
pub mod color;
pub mod examples;
pub mod export;
pub mod fit;
pub mod geometry;
pub mod hdr;
pub mod image;
pub mod imageio;
pub mod layered;
pub mod mask;
pub mod material;
pub mod math;
mod par;
pub mod raw;
pub mod render;
pub mod rig;
#[cfg(test)]
pub(crate) mod testing;
