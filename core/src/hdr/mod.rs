//! From a raw exposure series to a bundle image (paper Sec. 4.2): merge the exposures
//! into an HDR Bayer mosaic, demosaic it (AHD), then white-balance, colour-correct and
//! scale it into linear sRGB radiance relative to a unit light source.

pub mod demosaic;
pub mod merge;

pub use demosaic::{demosaic_ahd, demosaic_bilinear};
pub use merge::{count_saturated, merge_exposures, Exposure, MergeParams};

use crate::color::ColorCorrection;
use crate::image::RgbImage;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HdrError {
    #[error("empty exposure series")]
    EmptySeries,
    #[error("exposure {index} of the series does not match the first frame: {detail}")]
    MismatchedFrame { index: usize, detail: String },
    #[error("exposure {index} has an invalid exposure time of {exposure_us} µs")]
    BadExposure { index: usize, exposure_us: f64 },
}

/// Which demosaicing algorithm to use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Demosaic {
    /// Hirakawa & Parks 2003, as in the paper.
    #[default]
    Ahd,
    Bilinear,
}

/// Everything needed to develop one (camera, light) series.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DevelopParams {
    pub merge: MergeParams,
    pub demosaic: Demosaic,
    pub color: ColorCorrection,
    /// Product of the camera's and the light's per-channel radiance scale factors
    /// (gray-card calibration), applied after the colour correction.
    pub scale: [f64; 3],
}

/// Merge → demosaic → colour correction → scale: the bundle image of one series.
///
/// Radiance is non-negative (`bundle.md` images hold radiance, and readers reject
/// negative values), but a colour matrix's negative cross-talk terms, black-level noise
/// and demosaicing overshoot can push dark or saturated-colour pixels below zero: those
/// are set to 0. Nothing is clipped above.
pub fn develop(frames: &[Exposure<'_>], p: &DevelopParams) -> Result<RgbImage, HdrError> {
    let mosaic = merge_exposures(frames, &p.merge)?;
    let mut img = match p.demosaic {
        Demosaic::Ahd => demosaic_ahd(&mosaic),
        Demosaic::Bilinear => demosaic_bilinear(&mosaic),
    };
    p.color.apply(&mut img, p.scale);
    crate::par::for_each_indexed(&mut img.data, |_, px| {
        for v in px.iter_mut() {
            *v = v.max(0.0);
        }
    });
    Ok(img)
}
