//! Checks shared by bundles and materials: the object plane, per-pixel value ranges,
//! image sizes, codec errors turned into bundle errors, unknown-field collisions.

use super::error::{BundleError, Problems, Stop};
use crate::bundle::ObjectPlane;
use crate::image::RgbImage;
use crate::imageio::CodecError;

/// `object_plane`: finite, `min < max` on both axes.
pub(crate) fn check_plane(
    p: &mut Problems,
    file: &str,
    field: &str,
    plane: &ObjectPlane,
) -> Result<(), Stop> {
    for (axis, k) in ["x", "y"].iter().zip(0..2) {
        let (lo, hi) = (plane.min[k], plane.max[k]);
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            p.report(BundleError::BadValue {
                file: file.into(),
                field: format!("{field}.min[{k}], {field}.max[{k}]"),
                value: format!("{lo}, {hi}"),
                reason: format!("the plane's {axis} range must be finite with min < max"),
            })?;
        }
    }
    Ok(())
}

/// An interval of allowed values, for texels, globals and radiance.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Range {
    pub lo: f64,
    pub lo_open: bool,
    pub hi: f64,
    pub hi_open: bool,
}

impl Range {
    pub(crate) const fn closed(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            lo_open: false,
            hi,
            hi_open: false,
        }
    }
    pub(crate) fn contains(&self, v: f64) -> bool {
        let above = if self.lo_open {
            v > self.lo
        } else {
            v >= self.lo
        };
        let below = if self.hi_open {
            v < self.hi
        } else {
            v <= self.hi
        };
        v.is_finite() && above && below
    }
    pub(crate) fn text(&self) -> String {
        let fmt = |x: f64| {
            if x.is_infinite() {
                if x > 0.0 {
                    "∞".into()
                } else {
                    "-∞".into()
                }
            } else {
                format!("{x}")
            }
        };
        format!(
            "{}{}, {}{}",
            if self.lo_open { "(" } else { "[" },
            fmt(self.lo),
            fmt(self.hi),
            if self.hi_open { ")" } else { "]" }
        )
    }
}

/// Radiance: finite and non-negative.
pub(crate) const RADIANCE: Range = Range::closed(0.0, f64::INFINITY);

fn why_bad(v: f32, range: &Range, what: &str) -> String {
    if v.is_nan() {
        format!("NaN ({what} must be a number in {})", range.text())
    } else if v.is_infinite() {
        format!("infinite ({what} must be finite, in {})", range.text())
    } else {
        format!("{what} must lie in {}", range.text())
    }
}

/// Scans an RGB image; reports the first pixel outside `range` (with a count of the
/// others). `what` names the quantity ("radiance", "albedo").
pub(crate) fn check_rgb_range(
    p: &mut Problems,
    file: &str,
    image: &RgbImage,
    range: &Range,
    what: &str,
) -> Result<(), Stop> {
    let mut first = None;
    let mut count = 0usize;
    for (i, px) in image.data.iter().enumerate() {
        for (c, &v) in px.iter().enumerate() {
            if !range.contains(f64::from(v)) {
                count += 1;
                if first.is_none() {
                    first = Some((i, c, v));
                }
            }
        }
    }
    report_first(
        p,
        file,
        image.width,
        first,
        count,
        ["R", "G", "B"],
        range,
        what,
    )
}

/// Same for one float channel.
pub(crate) fn check_gray_range(
    p: &mut Problems,
    file: &str,
    width: usize,
    data: &[f32],
    range: &Range,
    what: &str,
) -> Result<(), Stop> {
    let mut first = None;
    let mut count = 0usize;
    for (i, &v) in data.iter().enumerate() {
        if !range.contains(f64::from(v)) {
            count += 1;
            if first.is_none() {
                first = Some((i, 0, v));
            }
        }
    }
    report_first(p, file, width, first, count, ["Y", "Y", "Y"], range, what)
}

#[allow(clippy::too_many_arguments)]
fn report_first(
    p: &mut Problems,
    file: &str,
    width: usize,
    first: Option<(usize, usize, f32)>,
    count: usize,
    names: [&str; 3],
    range: &Range,
    what: &str,
) -> Result<(), Stop> {
    if let Some((i, c, v)) = first {
        let w = width.max(1);
        p.report(BundleError::BadPixel {
            file: file.into(),
            x: i % w,
            y: i / w,
            channel: names[c].into(),
            value: v,
            reason: why_bad(v, range, what),
            more: count - 1,
        })?;
    }
    Ok(())
}

/// An image's size against the size something else requires.
#[allow(clippy::too_many_arguments)]
pub(crate) fn check_size(
    p: &mut Problems,
    file: &str,
    width: usize,
    height: usize,
    data_len: usize,
    expected: (usize, usize),
    expected_by: &str,
) -> Result<bool, Stop> {
    if data_len != width.saturating_mul(height) {
        p.report(BundleError::BadValue {
            file: file.into(),
            field: "(pixel data)".into(),
            value: format!("{data_len} pixels"),
            reason: format!(
                "a {width}×{height} image holds {} pixels",
                width.saturating_mul(height)
            ),
        })?;
        return Ok(false);
    }
    if (width, height) != expected {
        p.report(BundleError::ImageSize {
            file: file.into(),
            width,
            height,
            expected_width: expected.0,
            expected_height: expected.1,
            expected_by: expected_by.into(),
        })?;
        return Ok(false);
    }
    Ok(true)
}

/// A codec error, attributed to its file.
pub(crate) fn codec_error(file: &str, e: CodecError) -> BundleError {
    let file = file.to_string();
    match e {
        CodecError::Exr(_) | CodecError::ExrChannels { .. } => BundleError::Exr {
            file,
            msg: e.to_string(),
        },
        CodecError::Png(_) => BundleError::Png {
            file,
            msg: e.to_string(),
        },
        CodecError::PngColor { found } => BundleError::MaskFormat { file, found },
        CodecError::BadSize { width, height } => BundleError::ImageTooLarge {
            file,
            what: "the image".into(),
            width,
            height,
        },
    }
}

/// In-memory values only: an `extra` (unknown-field) map must not hold a known field's
/// name, or the written JSON would have that key twice.
pub(crate) fn check_extra(
    p: &mut Problems,
    file: &str,
    prefix: &str,
    extra: &serde_json::Map<String, serde_json::Value>,
    known: &[&str],
) -> Result<(), Stop> {
    for k in known {
        if extra.contains_key(*k) {
            p.report(BundleError::BadValue {
                file: file.into(),
                field: super::schema::join(prefix, k),
                value: "given twice".into(),
                reason: "the unknown-field map (`extra`) repeats a known field".into(),
            })?;
        }
    }
    Ok(())
}
