//! The geometry phase of the fit (paper Sec. 6.1): the object's shape as a height map over
//! the object plane. [`init`] builds the starting point — 3-D edge points triangulated
//! from the front masks, a smooth height map through them, and the consensus mask — which
//! the photometric height refinement then improves.

pub mod init;
#[cfg(test)]
pub(crate) mod scene;

pub use init::{edge_images, initial_geometry, InitOptions, InitStats, InitialGeometry};
