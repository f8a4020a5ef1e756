//! The capture bundle (`bundle.md`): a manifest, one HDR image per (camera, light) pair,
//! a mask per camera, and optionally the raw exposure series.

pub mod io;
pub mod manifest;

pub use manifest::{CameraSpec, CaptureSpec, LightSpec, Manifest, ObjectPlane, Side};

use crate::image::{GrayImage, RgbImage};
use std::collections::BTreeMap;

/// A bundle in memory, after validation.
#[derive(Clone, Debug, PartialEq)]
pub struct Bundle {
    pub manifest: Manifest,
    /// One image per entry of `manifest.captures`, in the same order.
    pub images: Vec<RgbImage>,
    /// Masks by camera id.
    pub masks: BTreeMap<String, GrayImage>,
    /// Files under `raw/` (path relative to the bundle root, bytes), carried through untouched.
    pub raw: Vec<(String, Vec<u8>)>,
}
