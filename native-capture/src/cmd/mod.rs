//! One module per sub-command, and the helpers they share (`common`, `axis`).

pub mod axis;
pub mod bench;
pub mod bsdf;
pub mod calibrate;
pub mod capture;
pub mod common;
pub mod export;
pub mod fit;
pub mod mask;
pub mod process;
pub mod render;
pub mod sensitivity;
pub mod simulate;
pub mod training;
pub mod validate;
