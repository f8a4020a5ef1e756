//! The browser side of Lamina: WGSL versions of both appearance models, the wgpu viewer,
//! and the wasm-bindgen bindings of `lamina-core` that the page calls.

#[cfg(target_arch = "wasm32")]
pub mod app;
pub mod compare;
pub mod fit;
pub mod lobe;
pub mod shaders;
pub mod tables;
pub mod upload;
pub mod viewer;

use wasm_bindgen::prelude::*;

/// The version of the Lamina library compiled into this module.
#[wasm_bindgen]
pub fn version() -> String {
    env!("CARGO_PKG_VERSION").to_string()
}
