//! The WGSL sources of the models, one copy shared by the viewer and the native shader
//! tests. `lamina-core` is the source of truth; these are f32 ports of it:
//!
//! - `common.wgsl`: GGX, Smith, Fresnel, the rough dielectric interface (symmetric form),
//!   Henyey–Greenstein, `exprel` (core's `bsdf` and `math`);
//! - `basic.wgsl`: the basic model, exact, with its `E_ss`/`E_spec` tables uploaded by
//!   [`crate::tables`];
//! - `layered.wgsl`: one path sample of the layered model with the pre-integrated
//!   estimator (core's `layered::walk`), and a PCG random number generator.
//!
//! WGSL has no includes: [`with_models`] concatenates the pieces before an entry point.

pub const COMMON: &str = include_str!("wgsl/common.wgsl");
pub const BASIC: &str = include_str!("wgsl/basic.wgsl");
pub const LAYERED: &str = include_str!("wgsl/layered.wgsl");

/// `main` (which declares its bindings, including `basic_globals`) after both models.
pub fn with_models(main: &str) -> String {
    format!("{COMMON}\n{BASIC}\n{LAYERED}\n{main}")
}
/// The viewer's passes (mesh accumulation and display).
pub const VIEWER: &str = include_str!("wgsl/viewer.wgsl");
