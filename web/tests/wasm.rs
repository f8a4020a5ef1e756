//! `wasm-bindgen-test` in headless Chromium: the bindings the page calls, without a GPU.

#![cfg(target_arch = "wasm32")]
// `#[wasm_bindgen_test]` functions are not `#[test]`s to clippy's allow-expect-in-tests.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use lamina_core::material::ModelKind;
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_browser);

#[wasm_bindgen_test]
fn version_is_the_crate_version() {
    assert_eq!(lamina_web::version(), env!("CARGO_PKG_VERSION"));
}

#[wasm_bindgen_test]
fn uploads_are_checked_in_the_browser() {
    assert!(lamina_web::app::check_upload("broken.lamina", b"garbage").is_err());
    let m = lamina_core::examples::make("example:leaf", ModelKind::Basic, 24, 3).expect("example");
    let bytes = lamina_core::bundle::io::write_material_zip(&m).expect("zip");
    let s = lamina_web::app::check_upload("leaf.laminamat", &bytes).expect("valid");
    assert!(s.contains("basic material"), "{s}");
}

#[wasm_bindgen_test]
fn lobes_of_the_demo_leaf() {
    let m =
        lamina_core::examples::make("example:leaf", ModelKind::Layered, 24, 1).expect("example");
    let (i, j) = (m.width / 2, m.height / 2);
    let curves = lamina_web::lobe::lobes(&m, i, j, 16).expect("lobes");
    assert_eq!(curves.len(), 3);
    assert!(curves.iter().all(|c| c
        .value
        .iter()
        .all(|v| v.iter().all(|x| x.is_finite() && *x >= 0.0))));
}
