//! One module per sub-command.

pub mod bsdf;
pub mod validate;
