//! Camera colour → linear sRGB: white balance and a 3×3 colour matrix (paper Sec. 4.2
//! and 5.1: "white balancing and a color matrix transformation, using parameters
//! determined during calibration"), fitted by least squares from a colour-checker
//! capture against the chart's reference values, which ship here.
//!
//! Convention: `srgb = M · (wb ⊙ camera)`. The white-balance gains carry the per-channel
//! sensitivity (green gain 1), and every row of `M` sums to 1, so a white-balanced neutral
//! stays neutral with the same value: the absolute scale is left to the per-camera and
//! per-light radiance scale factors of the gray-card calibration.

use crate::image::RgbImage;
use crate::math::floor_index;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ColorError {
    #[error("colour fit needs {needed} patches, got {got}")]
    TooFewPatches { needed: usize, got: usize },
    #[error("colour fit: measured and reference patch counts differ ({measured} vs {reference})")]
    CountMismatch { measured: usize, reference: usize },
    #[error("colour fit: neutral patch {0} is out of range")]
    BadNeutral(usize),
    #[error("colour fit: the neutral patches have a non-positive channel mean ({0:?}); is the chart lit and in the frame?")]
    DarkNeutrals([f64; 3]),
    #[error("colour fit: the patches do not span colour space (singular normal equations)")]
    Degenerate,
    #[error("chart corners are degenerate (three or more collinear)")]
    BadCorners,
    #[error("chart patch {patch} lies outside the {width}x{height} image")]
    PatchOutside {
        patch: usize,
        width: usize,
        height: usize,
    },
}

/// White balance and colour matrix of one camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ColorCorrection {
    /// Per-channel gains applied to the camera's RGB first (green = 1 after a fit).
    pub white_balance: [f64; 3],
    /// Row-major camera-RGB (white-balanced) → linear sRGB matrix.
    pub camera_to_srgb: [[f64; 3]; 3],
}

impl Default for ColorCorrection {
    fn default() -> Self {
        Self {
            white_balance: [1.0; 3],
            camera_to_srgb: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }
}

impl ColorCorrection {
    /// `scale ⊙ (M · (wb ⊙ rgb))`: `scale` is the per-channel radiance scale factor (in
    /// sRGB) of the gray-card calibration.
    #[inline]
    pub fn apply_px(&self, rgb: [f32; 3], scale: [f64; 3]) -> [f32; 3] {
        let v = [0, 1, 2].map(|c| rgb[c] as f64 * self.white_balance[c]);
        let m = &self.camera_to_srgb;
        [0, 1, 2].map(|r| (scale[r] * (m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])) as f32)
    }

    /// Applies the correction and radiance scale factors to a whole image.
    pub fn apply(&self, img: &mut RgbImage, scale: [f64; 3]) {
        let me = *self;
        crate::par::for_each_indexed(&mut img.data, move |_, p| *p = me.apply_px(*p, scale));
    }
}

/// The sRGB electro-optical transfer function: encoded [0, 1] → linear.
pub fn srgb_to_linear(v: f64) -> f64 {
    if v <= 0.040_45 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// The sRGB opto-electronic transfer function, the inverse of [`srgb_to_linear`]:
/// linear [0, 1] → encoded (values outside [0, 1] are clamped).
pub fn linear_to_srgb(v: f64) -> f64 {
    let v = if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        0.0
    };
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// The 24 patches of the X-Rite ColorChecker Classic, row by row from "dark skin" (top
/// left, with the chart's dark-to-light neutral row at the bottom), as 8-bit sRGB under
/// D65 — X-Rite's published values for charts made after November 2014.
pub const COLORCHECKER24_SRGB8: [[u8; 3]; 24] = [
    [115, 82, 68],   // dark skin
    [194, 150, 130], // light skin
    [98, 122, 157],  // blue sky
    [87, 108, 67],   // foliage
    [133, 128, 177], // blue flower
    [103, 189, 170], // bluish green
    [214, 126, 44],  // orange
    [80, 91, 166],   // purplish blue
    [193, 90, 99],   // moderate red
    [94, 60, 108],   // purple
    [157, 188, 64],  // yellow green
    [224, 163, 46],  // orange yellow
    [56, 61, 150],   // blue
    [70, 148, 73],   // green
    [175, 54, 60],   // red
    [231, 199, 31],  // yellow
    [187, 86, 149],  // magenta
    [8, 133, 161],   // cyan
    [243, 243, 242], // white 9.5
    [200, 200, 200], // neutral 8
    [160, 160, 160], // neutral 6.5
    [122, 122, 121], // neutral 5
    [85, 85, 85],    // neutral 3.5
    [52, 52, 52],    // black 2
];

/// Indices of the ColorChecker's neutral patches (bottom row), used for white balance.
/// The white patch is left out: it is the first to clip.
pub const COLORCHECKER24_NEUTRALS: [usize; 5] = [19, 20, 21, 22, 23];

/// The ColorChecker's reference values in linear sRGB (white patch ≈ 0.9).
pub fn colorchecker24_linear() -> Vec<[f64; 3]> {
    COLORCHECKER24_SRGB8
        .iter()
        .map(|p| p.map(|v| srgb_to_linear(v as f64 / 255.0)))
        .collect()
}

/// Fits white balance and the colour matrix from patch means.
///
/// `measured[i]`: the camera's mean RGB of patch `i` (demosaiced, not yet corrected, any
/// exposure); `reference[i]`: its linear sRGB value; `neutrals`: the gray patches.
/// White balance equalises the neutrals' channel means (green gain 1); the matrix, with
/// rows summing to 1, is the least-squares fit of the white-balanced, exposure-normalised
/// patches to the reference.
pub fn fit_color_correction(
    measured: &[[f64; 3]],
    reference: &[[f64; 3]],
    neutrals: &[usize],
) -> Result<ColorCorrection, ColorError> {
    if measured.len() != reference.len() {
        return Err(ColorError::CountMismatch {
            measured: measured.len(),
            reference: reference.len(),
        });
    }
    if measured.len() < 3 {
        return Err(ColorError::TooFewPatches {
            needed: 3,
            got: measured.len(),
        });
    }
    if neutrals.is_empty() {
        return Err(ColorError::TooFewPatches { needed: 1, got: 0 });
    }
    let mut nm = [0.0f64; 3];
    let mut nr = [0.0f64; 3];
    for &i in neutrals {
        let (m, r) = (
            measured.get(i).ok_or(ColorError::BadNeutral(i))?,
            reference.get(i).ok_or(ColorError::BadNeutral(i))?,
        );
        for c in 0..3 {
            nm[c] += m[c];
            nr[c] += r[c];
        }
    }
    if nm.iter().any(|&v| v.is_nan() || v <= 0.0) {
        return Err(ColorError::DarkNeutrals(
            nm.map(|v| v / neutrals.len() as f64),
        ));
    }
    // White balance: neutral channel means equal to green's.
    let wb = [nm[1] / nm[0], 1.0, nm[1] / nm[2]];
    // Exposure normalisation: the balanced neutrals' mean matches the reference's
    // (the reference neutrals are near-neutral: use their mean over channels).
    let exposure = (nr.iter().sum::<f64>() / 3.0) / nm[1];
    let x: Vec<[f64; 3]> = measured
        .iter()
        .map(|m| [0, 1, 2].map(|c| m[c] * wb[c] * exposure))
        .collect();
    // Each row r of M = [a, b, 1 − a − b]: ref_r − x_B = a (x_R − x_B) + b (x_G − x_B).
    let mut m = [[0.0f64; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        let (mut s11, mut s12, mut s22, mut t1, mut t2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (xi, ri) in x.iter().zip(reference) {
            let u = xi[0] - xi[2];
            let v = xi[1] - xi[2];
            let y = ri[r] - xi[2];
            s11 += u * u;
            s12 += u * v;
            s22 += v * v;
            t1 += u * y;
            t2 += v * y;
        }
        let det = s11 * s22 - s12 * s12;
        if det.is_nan() || det.abs() <= 1e-12 * (s11 * s22).max(1e-300) {
            return Err(ColorError::Degenerate);
        }
        let a = (t1 * s22 - t2 * s12) / det;
        let b = (s11 * t2 - s12 * t1) / det;
        *row = [a, b, 1.0 - a - b];
    }
    Ok(ColorCorrection {
        white_balance: wb,
        camera_to_srgb: m,
    })
}

/// A projective map of the unit square onto an image quadrilateral.
#[derive(Clone, Copy, Debug)]
pub struct Homography(pub [[f64; 3]; 3]);

impl Homography {
    /// Maps `(0,0), (1,0), (1,1), (0,1)` to the four corners, in that order.
    pub fn unit_square_to(corners: [[f64; 2]; 4]) -> Result<Self, ColorError> {
        // Heckbert's closed form for square → quad.
        let [[x0, y0], [x1, y1], [x2, y2], [x3, y3]] = corners;
        let (sx, sy) = (x0 - x1 + x2 - x3, y0 - y1 + y2 - y3);
        let (dx1, dx2, dy1, dy2) = (x1 - x2, x3 - x2, y1 - y2, y3 - y2);
        let den = dx1 * dy2 - dx2 * dy1;
        if den.abs() < 1e-12 {
            return Err(ColorError::BadCorners);
        }
        let g = (sx * dy2 - dx2 * sy) / den;
        let h = (dx1 * sy - sx * dy1) / den;
        let m = [
            [x1 - x0 + g * x1, x3 - x0 + h * x3, x0],
            [y1 - y0 + g * y1, y3 - y0 + h * y3, y0],
            [g, h, 1.0],
        ];
        Ok(Self(m))
    }

    pub fn apply(&self, u: f64, v: f64) -> [f64; 2] {
        let m = &self.0;
        let w = m[2][0] * u + m[2][1] * v + m[2][2];
        [
            (m[0][0] * u + m[0][1] * v + m[0][2]) / w,
            (m[1][0] * u + m[1][1] * v + m[1][2]) / w,
        ]
    }
}

/// Mean RGB of each patch of a `cols × rows` chart whose outer patch-grid corners are
/// `corners` (image pixels: top-left of the first patch, top-right, bottom-right,
/// bottom-left). Each patch is sampled over the central `fraction` of its cell, avoiding
/// the chart's black gaps and blurred borders. Patches are returned row by row.
pub fn chart_patch_means(
    img: &RgbImage,
    corners: [[f64; 2]; 4],
    cols: usize,
    rows: usize,
    fraction: f64,
) -> Result<Vec<[f64; 3]>, ColorError> {
    let hmg = Homography::unit_square_to(corners)?;
    let steps = 8usize; // 8 × 8 sample grid per patch, bilinear.
    let mut out = Vec::with_capacity(cols * rows);
    for j in 0..rows {
        for i in 0..cols {
            let mut sum = [0.0f64; 3];
            for sj in 0..steps {
                for si in 0..steps {
                    let fu = (si as f64 + 0.5) / steps as f64 - 0.5;
                    let fv = (sj as f64 + 0.5) / steps as f64 - 0.5;
                    let u = (i as f64 + 0.5 + fraction * fu) / cols as f64;
                    let v = (j as f64 + 0.5 + fraction * fv) / rows as f64;
                    let [x, y] = hmg.apply(u, v);
                    let p = sample_bilinear(img, x, y).ok_or(ColorError::PatchOutside {
                        patch: j * cols + i,
                        width: img.width,
                        height: img.height,
                    })?;
                    for c in 0..3 {
                        sum[c] += p[c];
                    }
                }
            }
            out.push(sum.map(|s| s / (steps * steps) as f64));
        }
    }
    Ok(out)
}

/// Bilinear sample at pixel coordinates (pixel centres at integers), `None` outside;
/// computed in double precision (the fitter differentiates it by finite differences).
pub fn sample_bilinear(img: &RgbImage, x: f64, y: f64) -> Option<[f64; 3]> {
    if !(x >= 0.0 && y >= 0.0 && x <= (img.width - 1) as f64 && y <= (img.height - 1) as f64) {
        return None;
    }
    let (x0, y0) = (floor_index(x), floor_index(y));
    let (x1, y1) = ((x0 + 1).min(img.width - 1), (y0 + 1).min(img.height - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let g = |x: usize, y: usize| img.get(x, y).map(f64::from);
    let (a, b, c, d) = (g(x0, y0), g(x1, y0), g(x0, y1), g(x1, y1));
    Some([0, 1, 2].map(|k| {
        (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
    }))
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::math::Sampler;

    #[test]
    fn srgb_transfer_functions_are_inverse() {
        for k in 0..=1000 {
            let v = k as f64 / 1000.0;
            assert!((srgb_to_linear(linear_to_srgb(v)) - v).abs() < 1e-12, "{v}");
        }
        assert_eq!(linear_to_srgb(-1.0), 0.0);
        assert!((linear_to_srgb(2.0) - 1.0).abs() < 1e-12);
        assert!((linear_to_srgb(0.5) - 0.735_356_983).abs() < 1e-6);
    }

    fn mat_mul_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
    }

    fn inverse(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        let mut inv = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                let (r1, r2) = ((c + 1) % 3, (c + 2) % 3);
                let (c1, c2) = ((r + 1) % 3, (r + 2) % 3);
                inv[r][c] = (m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]) / det;
            }
        }
        inv
    }

    /// A camera with cross-talk between channels (rows of M_true sum to 1) and uneven
    /// channel sensitivities photographs the chart; the fit must recover both.
    fn synthetic_chart(noise: f64, seed: u64) -> (Vec<[f64; 3]>, [[f64; 3]; 3], [f64; 3]) {
        let m_true = [[1.6, -0.45, -0.15], [-0.25, 1.45, -0.2], [0.05, -0.55, 1.5]];
        let sens = [0.55, 1.0, 0.7]; // camera's per-channel sensitivity
        let exposure = 3.7;
        // The reference neutrals are not exactly neutral; make the synthetic ones exact
        // so the recovered white balance is exact.
        let mut reference = colorchecker24_linear();
        for &i in &COLORCHECKER24_NEUTRALS {
            let g = reference[i][1];
            reference[i] = [g, g, g];
        }
        let inv = inverse(&m_true);
        let mut rng = Sampler::new(seed, 3);
        let measured = reference
            .iter()
            .map(|r| {
                let cam = mat_mul_vec(&inv, *r);
                [0, 1, 2]
                    .map(|c| cam[c] * sens[c] * exposure * (1.0 + noise * (rng.next_f64() - 0.5)))
            })
            .collect();
        (measured, m_true, sens)
    }

    #[test]
    fn recovers_matrix_and_white_balance_from_synthetic_chart() {
        let (measured, m_true, sens) = synthetic_chart(0.0, 1);
        let mut reference = colorchecker24_linear();
        for &i in &COLORCHECKER24_NEUTRALS {
            let g = reference[i][1];
            reference[i] = [g, g, g];
        }
        let cc = fit_color_correction(&measured, &reference, &COLORCHECKER24_NEUTRALS).unwrap();
        for c in 0..3 {
            assert!(
                (cc.white_balance[c] - sens[1] / sens[c]).abs() < 1e-9,
                "{cc:?}"
            );
            for k in 0..3 {
                assert!(
                    (cc.camera_to_srgb[c][k] - m_true[c][k]).abs() < 1e-6,
                    "{cc:?}"
                );
            }
        }
        // Applied to the measured patches it reproduces the reference up to the
        // exposure, which the matrix leaves to the scale factors.
        let scale = reference[21][1] / (measured[21][1]);
        for (m, r) in measured.iter().zip(&reference) {
            let out = cc.apply_px(m.map(|v| v as f32), [scale; 3]);
            for c in 0..3 {
                assert!((out[c] as f64 - r[c]).abs() < 1e-5, "{out:?} vs {r:?}");
            }
        }
    }

    #[test]
    fn noisy_chart_still_close_with_real_reference() {
        // ±1 % multiplicative noise, and the real (not exactly neutral) reference.
        let (measured, m_true, _) = synthetic_chart(0.02, 9);
        let cc = fit_color_correction(
            &measured,
            &colorchecker24_linear(),
            &COLORCHECKER24_NEUTRALS,
        )
        .unwrap();
        for c in 0..3 {
            for k in 0..3 {
                assert!(
                    (cc.camera_to_srgb[c][k] - m_true[c][k]).abs() < 0.08,
                    "{cc:?}"
                );
            }
            let row: f64 = cc.camera_to_srgb[c].iter().sum();
            assert!((row - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn fit_errors() {
        let r = colorchecker24_linear();
        assert!(matches!(
            fit_color_correction(&r[..3], &r, &[0]),
            Err(ColorError::CountMismatch { .. })
        ));
        assert!(matches!(
            fit_color_correction(&r, &r, &[30]),
            Err(ColorError::BadNeutral(30))
        ));
        let gray = vec![[0.5, 0.5, 0.5]; 24];
        assert_eq!(
            fit_color_correction(&gray, &r, &[19]),
            Err(ColorError::Degenerate)
        );
        let dark = vec![[0.0, 0.0, 0.0]; 24];
        assert!(matches!(
            fit_color_correction(&dark, &r, &[19]),
            Err(ColorError::DarkNeutrals(_))
        ));
    }

    #[test]
    fn chart_patches_are_found_through_a_homography() {
        // Render a 6 × 4 chart into a skewed quad and read it back.
        let (w, h) = (200, 150);
        let corners = [[20.0, 15.0], [180.0, 25.0], [170.0, 135.0], [30.0, 120.0]];
        let hmg = Homography::unit_square_to(corners).unwrap();
        assert!((hmg.apply(1.0, 1.0)[0] - 170.0).abs() < 1e-9);
        // Inverse map by brute force: for each pixel, find (u, v) by Newton on the forward map.
        let reference = colorchecker24_linear();
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (mut u, mut v) = (0.5, 0.5);
                for _ in 0..30 {
                    let p = hmg.apply(u, v);
                    let e = 1e-6;
                    let pu = hmg.apply(u + e, v);
                    let pv = hmg.apply(u, v + e);
                    let j = [
                        [(pu[0] - p[0]) / e, (pv[0] - p[0]) / e],
                        [(pu[1] - p[1]) / e, (pv[1] - p[1]) / e],
                    ];
                    let (rx, ry) = (x as f64 - p[0], y as f64 - p[1]);
                    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
                    u += (j[1][1] * rx - j[0][1] * ry) / det;
                    v += (-j[1][0] * rx + j[0][0] * ry) / det;
                }
                if (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) {
                    let (i, jj) = ((u * 6.0) as usize, (v * 4.0) as usize);
                    img.set(x, y, reference[jj * 6 + i].map(|c| c as f32));
                }
            }
        }
        let means = chart_patch_means(&img, corners, 6, 4, 0.5).unwrap();
        for (m, r) in means.iter().zip(&reference) {
            for c in 0..3 {
                assert!((m[c] - r[c]).abs() < 1e-6, "{m:?} vs {r:?}");
            }
        }
        let outside = [[-50.0, 15.0], [180.0, 25.0], [170.0, 135.0], [30.0, 120.0]];
        assert!(matches!(
            chart_patch_means(&img, outside, 6, 4, 0.9),
            Err(ColorError::PatchOutside { .. })
        ));
    }
}
