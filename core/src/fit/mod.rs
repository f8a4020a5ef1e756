//! The fitter (paper Sec. 6): recover a material from a bundle's captures.
//!
//! Three phases share the machinery here: the shape (a height map over `object_plane`,
//! Sec. 6.1), the basic two-sided model (Sec. 5.2, 6), and the layered model initialised
//! from it by albedo mapping (Sec. 5.5). Once the shape is fixed, each texel's loss only
//! involves the pixels that see it, so the fit works in *texture space*: every texel
//! gathers its observations (local light and view directions, irradiance, observed
//! radiance) from every capture that sees it ([`obs`]), and the loss over a bundle is a
//! sum over texels — the same loss as image-space rendering at one sample per texel,
//! far cheaper, and parallel over tiles. Image-space rendering (`render`) stays the judge
//! of results (held-out captures are rendered with it).
//!
//! Everything here is platform-free (it runs in the browser's workers too); long work
//! reports through a [`Monitor`] and stops when it says so.

pub mod geometry;
pub mod metrics;
pub mod pictures;
pub mod sparse;

use std::sync::atomic::{AtomicBool, Ordering};

pub mod adam;
pub mod albedo_init;
pub mod basic;
pub mod colormap;
pub mod extrapolate;
#[cfg(test)]
mod figures;
pub mod layered;
pub mod loss;
pub mod obs;
pub mod pipeline;
pub mod refine;
pub mod residuals;
pub mod sensitivity;
pub mod start;
#[cfg(test)]
mod testkit;
pub mod texdual;

/// Why a fit could not run.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error("bundle: {0}")]
    Bundle(String),
    #[error(transparent)]
    Geometry(#[from] crate::geometry::GeometryError),
    #[error("linear solve: {0}")]
    Solve(String),
    #[error("{0}")]
    Invalid(String),
    #[error("cancelled")]
    Cancelled,
}

/// Where long fitting work reports progress and learns that it should stop.
pub trait Monitor: Sync {
    /// `done` of `total` steps of `phase` are finished; `loss` is the current loss.
    fn progress(&self, phase: &str, done: u64, total: u64, loss: Option<f64>);
    /// Whether the work should stop now (it then returns [`FitError::Cancelled`]).
    fn cancelled(&self) -> bool;
}

/// A monitor that shows nothing and never cancels (tests, batch use).
pub struct Silent;

impl Monitor for Silent {
    fn progress(&self, _: &str, _: u64, _: u64, _: Option<f64>) {}
    fn cancelled(&self) -> bool {
        false
    }
}

/// A monitor that only cancels, when its flag is set.
pub struct CancelFlag<'a>(pub &'a AtomicBool);

impl Monitor for CancelFlag<'_> {
    fn progress(&self, _: &str, _: u64, _: u64, _: Option<f64>) {}
    fn cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// `Err(Cancelled)` once the monitor asks to stop.
pub fn check_cancel(m: &dyn Monitor) -> Result<(), FitError> {
    if m.cancelled() {
        Err(FitError::Cancelled)
    } else {
        Ok(())
    }
}
