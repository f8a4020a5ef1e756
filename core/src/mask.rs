//! Foreground masks from a back-lit capture: threshold + morphological cleanup.
//!
//! Lit from behind, the background (the light or a diffuser) is much brighter than the
//! thin object, even a translucent one, so the object is where the image is dark. The
//! threshold is Otsu's on the log luminance by default (the two populations are far apart
//! in log space). The cleanup: a morphological opening removes specks, a closing fills
//! cracks, components smaller than `min_area` go, and holes in the object are filled
//! (a leaf has none; a hole in the mask is a highlight or a vein that transmits more).

use crate::image::{FloatImage, GrayImage, RgbImage};
use serde::{Deserialize, Serialize};

/// How a mask is made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskParams {
    /// Luminance threshold; `None`: Otsu on log luminance.
    pub threshold: Option<f32>,
    /// `true` (back-lit): the object is darker than the threshold.
    pub object_is_dark: bool,
    /// Radius (pixels) of the square opening that removes specks.
    pub open_radius: usize,
    /// Radius of the square closing that fills cracks.
    pub close_radius: usize,
    /// Object components below this many pixels are dropped; holes below it are filled.
    pub min_area: usize,
    /// Fill every hole enclosed by the object, whatever its size.
    pub fill_holes: bool,
}

impl Default for MaskParams {
    fn default() -> Self {
        Self {
            threshold: None,
            object_is_dark: true,
            open_radius: 2,
            close_radius: 2,
            min_area: 64,
            fill_holes: true,
        }
    }
}

/// Rec. 709 luminance of linear RGB.
pub fn luminance(img: &RgbImage) -> FloatImage {
    FloatImage {
        width: img.width,
        height: img.height,
        data: img
            .data
            .iter()
            .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
            .collect(),
    }
}

/// Otsu's threshold of `log10` of the positive finite values, returned in linear units.
/// `None` if there are fewer than two distinct positive values.
pub fn otsu_threshold_log(values: &[f32]) -> Option<f32> {
    let logs: Vec<f32> = values
        .iter()
        .filter(|v| v.is_finite() && **v > 0.0)
        .map(|v| v.log10())
        .collect();
    let (lo, hi) = logs
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if logs.len() < 2 || hi <= lo {
        return None;
    }
    const BINS: usize = 256;
    let mut hist = [0u64; BINS];
    let bin = |v: f32| (((v - lo) / (hi - lo) * (BINS - 1) as f32).round() as usize).min(BINS - 1);
    for &v in &logs {
        hist[bin(v)] += 1;
    }
    let total = logs.len() as f64;
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &c)| i as f64 * c as f64)
        .sum();
    let (mut w0, mut sum0) = (0.0f64, 0.0f64);
    let (mut best, mut best_t) = (-1.0f64, 0usize);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        sum0 += t as f64 * c as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    // Threshold between bin best_t and the next.
    let log_t = lo + (best_t as f32 + 0.5) / (BINS - 1) as f32 * (hi - lo);
    Some(10f32.powf(log_t))
}

/// Separable square min (erode) or max (dilate) filter of radius `r` on a 0/1 map.
fn morph(m: &[bool], w: usize, h: usize, r: usize, dilate: bool) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let pass = |src: &[bool], horizontal: bool| -> Vec<bool> {
        let mut out = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let (c, n) = if horizontal { (x, w) } else { (y, h) };
                let (a, b) = (c.saturating_sub(r), (c + r).min(n - 1));
                let get = |k: usize| {
                    if horizontal {
                        src[y * w + k]
                    } else {
                        src[k * w + x]
                    }
                };
                out[y * w + x] = if dilate {
                    (a..=b).any(get)
                } else {
                    // The window is clipped to the image, so objects touching the
                    // border are not eaten from outside it.
                    (a..=b).all(get)
                };
            }
        }
        out
    };
    let t = pass(m, true);
    pass(&t, false)
}

/// Labels 4-connected components of `value` pixels; returns (labels, sizes,
/// touches-border) with label 0 for the other pixels.
fn components(m: &[bool], w: usize, h: usize, value: bool) -> (Vec<u32>, Vec<usize>, Vec<bool>) {
    let mut labels = vec![0u32; w * h];
    let mut sizes = vec![0usize];
    let mut border = vec![false];
    let mut stack = Vec::new();
    for start in 0..w * h {
        if m[start] != value || labels[start] != 0 {
            continue;
        }
        let id = sizes.len() as u32;
        sizes.push(0);
        border.push(false);
        labels[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            sizes[id as usize] += 1;
            let (x, y) = (i % w, i / w);
            if x == 0 || y == 0 || x == w - 1 || y == h - 1 {
                border[id as usize] = true;
            }
            let mut push = |j: usize| {
                if m[j] == value && labels[j] == 0 {
                    labels[j] = id;
                    stack.push(j);
                }
            };
            if x > 0 {
                push(i - 1);
            }
            if x + 1 < w {
                push(i + 1);
            }
            if y > 0 {
                push(i - w);
            }
            if y + 1 < h {
                push(i + w);
            }
        }
    }
    (labels, sizes, border)
}

/// Binary foreground mask (255 = object, 0 = background) of a luminance image.
/// Returns the mask and the threshold used; `None` threshold if Otsu found no split.
pub fn foreground_mask(lum: &FloatImage, p: &MaskParams) -> (GrayImage, Option<f32>) {
    let (w, h) = (lum.width, lum.height);
    let threshold = p.threshold.or_else(|| otsu_threshold_log(&lum.data));
    let mut m: Vec<bool> = match threshold {
        Some(t) => lum
            .data
            .iter()
            .map(|&v| if p.object_is_dark { v < t } else { v > t })
            .collect(),
        None => vec![false; w * h],
    };
    if w > 0 && h > 0 {
        m = morph(
            &morph(&m, w, h, p.open_radius, false),
            w,
            h,
            p.open_radius,
            true,
        );
        m = morph(
            &morph(&m, w, h, p.close_radius, true),
            w,
            h,
            p.close_radius,
            false,
        );
        let (labels, sizes, _) = components(&m, w, h, true);
        for (v, &l) in m.iter_mut().zip(&labels) {
            if l != 0 && sizes[l as usize] < p.min_area {
                *v = false;
            }
        }
        let (labels, sizes, border) = components(&m, w, h, false);
        for (v, &l) in m.iter_mut().zip(&labels) {
            let l = l as usize;
            if l != 0 && !border[l] && (p.fill_holes || sizes[l] < p.min_area) {
                *v = true;
            }
        }
    }
    let mut out = GrayImage::new(w, h);
    for (o, &v) in out.data.iter_mut().zip(&m) {
        *o = if v { 255 } else { 0 };
    }
    (out, threshold)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn backlit_disc_with_noise_specks_and_a_hole() {
        let (w, h) = (80, 60);
        let mut img = RgbImage::new(w, h);
        let inside = |x: usize, y: usize| {
            let (dx, dy) = (x as f32 - 40.0, y as f32 - 30.0);
            dx * dx + dy * dy < 20.0 * 20.0
        };
        for y in 0..h {
            for x in 0..w {
                // Bright back light (1000) vs a translucent leaf (5): 200× apart.
                let v = if inside(x, y) { 5.0 } else { 1000.0 };
                img.set(x, y, [v; 3]);
            }
        }
        // Specks: dark dust in the background, bright pin-holes in the object, and a
        // bright 3×3 vein spot in the middle.
        img.set(5, 5, [3.0; 3]);
        img.set(70, 50, [4.0; 3]);
        img.set(35, 28, [900.0; 3]);
        for y in 29..32 {
            for x in 44..47 {
                img.set(x, y, [800.0; 3]);
            }
        }
        let (mask, t) = foreground_mask(&luminance(&img), &MaskParams::default());
        let t = t.unwrap();
        assert!(t > 5.0 && t < 1000.0, "threshold {t}");
        let mut wrong = 0;
        for y in 0..h {
            for x in 0..w {
                if mask.is_set(x, y) != inside(x, y) {
                    wrong += 1;
                }
            }
        }
        // Only the disc's rim may differ by the square structuring element's corners.
        assert!(wrong < 40, "{wrong} wrong pixels");
        assert!(!mask.is_set(5, 5) && !mask.is_set(70, 50));
        assert!(mask.is_set(35, 28) && mask.is_set(45, 30));
    }

    #[test]
    fn fixed_threshold_and_bright_objects() {
        let lum = FloatImage {
            width: 20,
            height: 20,
            data: (0..400)
                .map(|i| {
                    if (5..15).contains(&(i % 20)) && (5..15).contains(&(i / 20)) {
                        9.0
                    } else {
                        1.0
                    }
                })
                .collect(),
        };
        let p = MaskParams {
            threshold: Some(3.0),
            object_is_dark: false,
            min_area: 4,
            ..Default::default()
        };
        let (mask, t) = foreground_mask(&lum, &p);
        assert_eq!(t, Some(3.0));
        assert_eq!(mask.data.iter().filter(|&&v| v == 255).count(), 100);
        assert!(otsu_threshold_log(&[1.0; 10]).is_none());
    }
}
