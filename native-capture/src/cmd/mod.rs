//! One module per sub-command.

pub mod bench;
pub mod bsdf;
pub mod common;
pub mod render;
pub mod simulate;
pub mod validate;
