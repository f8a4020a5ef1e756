//! wasm-bindgen bindings of `lamina-core` for the page and its Web Workers.
//!
//! For now this exposes the library's version and a BSDF query, so the page can prove
//! that the core runs in the browser; the viewer and the fitter's bindings come later.

use wasm_bindgen::prelude::*;

/// The version of the Lamina library compiled into this module.
#[wasm_bindgen]
pub fn version() -> String {
    env!("CARGO_PKG_VERSION").to_string()
}
