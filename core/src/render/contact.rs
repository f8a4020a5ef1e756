//! Contact sheets: every capture of a bundle, tone-mapped, on one picture a person can
//! look at (cameras as rows, lights as columns).

use crate::image::RgbImage;

/// Linear radiance to an 8-bit sRGB value, after scaling by `exposure`.
pub fn to_srgb8(v: f32, exposure: f32) -> u8 {
    let x = (v * exposure).clamp(0.0, 1.0);
    let s = if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// The exposure that maps the 99th percentile of an image's nonzero values to 0.8.
pub fn auto_exposure(img: &RgbImage) -> f32 {
    let mut v: Vec<f32> = img
        .data
        .iter()
        .map(|p| p[0].max(p[1]).max(p[2]))
        .filter(|&x| x > 0.0 && x.is_finite())
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    let k = ((v.len() as f64 * 0.99) as usize).min(v.len() - 1);
    let (_, p99, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    if *p99 > 0.0 {
        0.8 / *p99
    } else {
        1.0
    }
}

/// One tile of a sheet.
pub struct Tile<'a> {
    pub image: &'a RgbImage,
    /// Drawn with a red frame (a held-out capture).
    pub highlight: bool,
}

/// Lay `rows` of tiles out on a grid, each shrunk by `shrink` (box filter) and
/// tone-mapped with its own exposure (so dim transmission images stay visible), 4 px of
/// gray between tiles. Returns `(width, height, rgb8)`.
pub fn contact_sheet(rows: &[Vec<Tile<'_>>], shrink: usize) -> (usize, usize, Vec<u8>) {
    let shrink = shrink.max(1);
    let gap = 4;
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0);
    let tw = rows
        .iter()
        .flatten()
        .map(|t| t.image.width / shrink)
        .max()
        .unwrap_or(0);
    let th = rows
        .iter()
        .flatten()
        .map(|t| t.image.height / shrink)
        .max()
        .unwrap_or(0);
    let w = cols * (tw + gap) + gap;
    let h = rows.len() * (th + gap) + gap;
    let mut out = vec![64u8; w * h * 3];
    for (r, row) in rows.iter().enumerate() {
        for (c, tile) in row.iter().enumerate() {
            let exposure = auto_exposure(tile.image);
            let (x0, y0) = (gap + c * (tw + gap), gap + r * (th + gap));
            let img = tile.image;
            for ty in 0..(img.height / shrink) {
                for tx in 0..(img.width / shrink) {
                    let mut acc = [0.0f32; 3];
                    for sy in 0..shrink {
                        for sx in 0..shrink {
                            let p = img.get(tx * shrink + sx, ty * shrink + sy);
                            for k in 0..3 {
                                acc[k] += p[k];
                            }
                        }
                    }
                    let n = (shrink * shrink) as f32;
                    let o = ((y0 + ty) * w + x0 + tx) * 3;
                    for k in 0..3 {
                        out[o + k] = to_srgb8(acc[k] / n, exposure);
                    }
                }
            }
            if tile.highlight {
                let (tw_i, th_i) = (img.width / shrink, img.height / shrink);
                for t in 0..tw_i {
                    for y in [y0, y0 + 1, y0 + th_i - 2, y0 + th_i - 1] {
                        let o = (y * w + x0 + t) * 3;
                        out[o..o + 3].copy_from_slice(&[220, 40, 40]);
                    }
                }
                for t in 0..th_i {
                    for x in [x0, x0 + 1, x0 + tw_i - 2, x0 + tw_i - 1] {
                        let o = ((y0 + t) * w + x) * 3;
                        out[o..o + 3].copy_from_slice(&[220, 40, 40]);
                    }
                }
            }
        }
    }
    (w, h, out)
}
