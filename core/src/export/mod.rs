//! Taking a material away: exports of a fitted [`crate::material::Material`] to formats
//! other tools read. Platform-free (bytes in, bytes out), so the browser uses the same
//! code as `lamina export`.
//!
//! - [`gltf`]: a binary glTF 2.0 (`.glb`) of the displaced mesh with embedded PNG
//!   textures and `KHR_materials_diffuse_transmission`;
//! - [`pbr`]: the mapping of Lamina's models onto glTF's PBR material.

pub mod gltf;
pub mod pbr;

pub use gltf::{
    material_to_glb, material_to_glb_with_progress, read_glb, ExportError, GltfOptions,
};
