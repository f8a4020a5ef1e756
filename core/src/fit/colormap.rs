//! False-colour pictures of scalar maps (height maps, error maps, edge points) as 8-bit
//! RGB buffers, with the perceptually uniform *viridis* colour map (a 9-stop table,
//! interpolated linearly; dark blue = low, yellow = high).

use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage};

const VIRIDIS: [[f64; 3]; 9] = [
    [0.267, 0.005, 0.329],
    [0.283, 0.141, 0.458],
    [0.254, 0.265, 0.530],
    [0.207, 0.372, 0.553],
    [0.164, 0.471, 0.558],
    [0.128, 0.567, 0.551],
    [0.135, 0.659, 0.518],
    [0.478, 0.821, 0.318],
    [0.993, 0.906, 0.144],
];

/// The colour of `t ∈ [0, 1]` (clamped), 8-bit sRGB.
pub fn viridis(t: f64) -> [u8; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    [0, 1, 2].map(|c| ((VIRIDIS[i][c] * (1.0 - f) + VIRIDIS[i + 1][c] * f) * 255.0).round() as u8)
}

/// A picture `(width, height, rgb)`.
pub type Picture = (usize, usize, Vec<u8>);

/// `values` mapped from `[lo, hi]` through viridis; texels outside `mask` are gray.
pub fn false_colour(values: &FloatImage, mask: Option<&GrayImage>, lo: f64, hi: f64) -> Picture {
    let span = (hi - lo).max(1e-12);
    let mut rgb = Vec::with_capacity(values.data.len() * 3);
    for (k, &v) in values.data.iter().enumerate() {
        let inside = mask.is_none_or(|m| m.data.get(k).is_some_and(|&x| x >= 128));
        let c = if inside {
            viridis((f64::from(v) - lo) / span)
        } else {
            [96, 96, 96]
        };
        rgb.extend_from_slice(&c);
    }
    (values.width, values.height, rgb)
}

/// An error map (relative errors) with `max` as the top of the scale.
pub fn error_map_picture(map: &FloatImage, max: f64) -> Picture {
    false_colour(map, None, 0.0, max)
}

/// 3-D points drawn in texture space over a `width × height` grid of `plane`, coloured
/// by height in `[lo, hi]` (paper Fig. 7, second panel); the rest black.
pub fn points_picture(
    points_mm: &[[f64; 3]],
    plane: &ObjectPlane,
    width: usize,
    height: usize,
    lo: f64,
    hi: f64,
) -> Picture {
    // Four pixels per texel so single points stay visible.
    let (w, h) = (width * 4, height * 4);
    let mut rgb = vec![0u8; w * h * 3];
    for p in points_mm {
        let [u, v] = plane.mm_to_texel(p[0], p[1], w, h);
        if !(u >= 0.0 && v >= 0.0 && (u as usize) < w && (v as usize) < h) {
            continue;
        }
        let c = viridis((p[2] - lo) / (hi - lo).max(1e-12));
        let (x, y) = (u as usize, v as usize);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (xx, yy) = ((x + dx).min(w - 1), (y + dy).min(h - 1));
            rgb[(yy * w + xx) * 3..(yy * w + xx) * 3 + 3].copy_from_slice(&c);
        }
    }
    (w, h, rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_map_runs_dark_to_bright() {
        let lum = |c: [u8; 3]| {
            0.2126 * f64::from(c[0]) + 0.7152 * f64::from(c[1]) + 0.0722 * f64::from(c[2])
        };
        let mut last = -1.0;
        for k in 0..=20 {
            let l = lum(viridis(k as f64 / 20.0));
            assert!(l > last, "viridis must brighten monotonically");
            last = l;
        }
        assert_eq!(viridis(-1.0), viridis(0.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
    }
}
