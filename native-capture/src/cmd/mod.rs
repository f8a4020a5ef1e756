//! One module per sub-command.

pub mod bench;
pub mod bsdf;
pub mod validate;
