//! False-colour pictures of the geometry phase (the paper's Fig. 7 panels): height maps and
//! the 3-D edge points in texture space, coloured by height with viridis (perceptually
//! uniform, readable in grey and by colour-blind viewers), as 8-bit sRGB buffers
//! (`width × height × 3` bytes, row-major, row 0 at the top — texture row 0, the object
//! plane's `max.y` edge) for [`crate::imageio::encode_png_rgb8`].
//!
//! Layout: the texture, enlarged by an integer factor so that its longer side is at least
//! [`MIN_SIDE_PX`] pixels (nearest neighbour: one texel = one block), then a colour bar on
//! the right from the range's low end (bottom) to its high end (top), with tick marks at a
//! round step (1, 2 or 5 × 10ⁿ mm, at most about ten ticks; the tick at 0 mm is longer).
//! The range is the caller's, so that pictures to be compared share one scale; heights
//! outside it are clamped. Texels outside the mask and non-finite heights are dark grey.

use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage};
use crate::math::floor_index;

/// Smallest longer side of the texture part of a picture, px.
pub const MIN_SIDE_PX: usize = 256;

const BACKGROUND: [u8; 3] = [40, 40, 40];
const TICK: [u8; 3] = [230, 230, 230];

/// Viridis at 9 evenly spaced points (matplotlib's, as `viridisLite::viridis(9)`).
const VIRIDIS: [[u8; 3]; 9] = [
    [0x44, 0x01, 0x54],
    [0x47, 0x2D, 0x7B],
    [0x3B, 0x52, 0x8B],
    [0x2C, 0x72, 0x8E],
    [0x21, 0x90, 0x8C],
    [0x27, 0xAD, 0x81],
    [0x5D, 0xC8, 0x63],
    [0xAA, 0xDC, 0x32],
    [0xFD, 0xE7, 0x25],
];

/// Viridis at `t ∈ [0, 1]` (clamped; NaN gives the low end), interpolated linearly.
pub fn viridis(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let k = floor_index(x).min(VIRIDIS.len() - 2);
    let f = x - k as f64;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    [0, 1, 2].map(|c| (f64::from(a[c]) * (1.0 - f) + f64::from(b[c]) * f).round() as u8)
}

/// Lowest and highest finite height (mm) over the mask (all texels without one); `None`
/// if there is none.
pub fn height_range_mm(height: &FloatImage, mask: Option<&GrayImage>) -> Option<(f64, f64)> {
    let mut range: Option<(f64, f64)> = None;
    for (t, &v) in height.data.iter().enumerate() {
        let inside = mask.is_none_or(|m| m.data.get(t).is_some_and(|&b| b >= 128));
        if inside && v.is_finite() {
            let v = f64::from(v);
            range = Some(range.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))));
        }
    }
    range
}

/// A picture under construction: the texture part and the colour bar.
struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    /// Enlargement of the texture.
    scale: usize,
}

impl Canvas {
    /// A canvas for a `tw × th` texture with its colour bar for `range_mm`.
    fn new(tw: usize, th: usize, range_mm: (f64, f64)) -> Self {
        let scale = MIN_SIDE_PX.div_ceil(tw.max(th).max(1)).max(1);
        let (pw, ph) = (tw * scale, th * scale);
        let gap = 6;
        let bar = 14;
        let ticks = 8;
        let width = pw + gap + bar + ticks;
        let height = ph.max(32);
        let mut c = Canvas {
            width,
            height,
            rgb: BACKGROUND.repeat(width * height),
            scale,
        };
        c.colour_bar(pw + gap, bar, ticks, range_mm);
        c
    }

    fn put(&mut self, x: usize, y: usize, v: [u8; 3]) {
        if x < self.width && y < self.height {
            let k = 3 * (y * self.width + x);
            self.rgb[k..k + 3].copy_from_slice(&v);
        }
    }

    /// Fills texel `(i, j)`'s block.
    fn texel(&mut self, i: usize, j: usize, v: [u8; 3]) {
        for y in j * self.scale..(j + 1) * self.scale {
            for x in i * self.scale..(i + 1) * self.scale {
                self.put(x, y, v);
            }
        }
    }

    /// The bar at columns `x0..x0 + bar`, ticks in the `ticks` columns right of it.
    fn colour_bar(&mut self, x0: usize, bar: usize, ticks: usize, (lo, hi): (f64, f64)) {
        let h = self.height;
        if h < 2 {
            return;
        }
        for y in 0..h {
            let t = 1.0 - y as f64 / (h - 1) as f64;
            let v = viridis(t);
            for x in x0..x0 + bar {
                self.put(x, y, v);
            }
        }
        let span = hi - lo;
        if !(span.is_finite() && span > 0.0) {
            return;
        }
        let step = tick_step(span);
        let mut k = (lo / step).ceil();
        while k * step <= hi + 1e-9 * span {
            let value = k * step;
            let y = ((hi - value) / span * (h - 1) as f64).round() as usize;
            let len = if k == 0.0 { ticks } else { ticks / 2 };
            for x in x0 + bar..x0 + bar + len {
                self.put(x, y, TICK);
            }
            k += 1.0;
        }
    }

    fn finish(self) -> (usize, usize, Vec<u8>) {
        (self.width, self.height, self.rgb)
    }
}

/// The round tick step (1, 2 or 5 × 10ⁿ) giving at most about ten ticks over `span`.
fn tick_step(span: f64) -> f64 {
    let raw = span / 10.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * p)
}

/// Where `v` falls in `range_mm`, 0 to 1.
fn unit(v: f64, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        (v - lo) / (hi - lo)
    } else {
        0.5
    }
}

/// A height map in false colour with its colour bar (module doc); `mask` (optional, same
/// size) greys out the texels outside the object. Returns `(width, height, rgb)`.
pub fn height_map_picture(
    height: &FloatImage,
    mask: Option<&GrayImage>,
    range_mm: (f64, f64),
) -> (usize, usize, Vec<u8>) {
    let (w, h) = (height.width, height.height);
    let mut c = Canvas::new(w, h, range_mm);
    for j in 0..h {
        for i in 0..w {
            let t = j * w + i;
            let v = height.data.get(t).copied().unwrap_or(f32::NAN);
            let inside = mask.is_none_or(|m| m.data.get(t).is_some_and(|&b| b >= 128));
            let colour = if inside && v.is_finite() {
                viridis(unit(f64::from(v), range_mm))
            } else {
                BACKGROUND
            };
            c.texel(i, j, colour);
        }
    }
    c.finish()
}

/// 3-D points (world mm) in texture space — `(x, y)` on a `width × height` texture of
/// `plane` — each a dot coloured by its height `z` (the paper's Fig. 7, second panel),
/// with the colour bar. Points off the plane are left out. Returns `(width, height, rgb)`.
pub fn edge_points_picture(
    points: &[[f64; 3]],
    plane: &ObjectPlane,
    width: usize,
    height: usize,
    range_mm: (f64, f64),
) -> (usize, usize, Vec<u8>) {
    let mut c = Canvas::new(width, height, range_mm);
    let (pw, ph) = (width * c.scale, height * c.scale);
    // Dots of 3×3 px, a little darker plate behind the texture area.
    for y in 0..ph {
        for x in 0..pw {
            c.put(x, y, [24, 24, 24]);
        }
    }
    for p in points {
        let [u, v] = plane.mm_to_texel(p[0], p[1], width, height);
        if !(u >= 0.0 && v >= 0.0 && u < width as f64 && v < height as f64) {
            continue;
        }
        let (x, y) = ((u * c.scale as f64) as usize, (v * c.scale as f64) as usize);
        let colour = viridis(unit(p[2], range_mm));
        for dy in 0..3 {
            for dx in 0..3 {
                let (xx, yy) = ((x + dx).saturating_sub(1), (y + dy).saturating_sub(1));
                if xx < pw && yy < ph {
                    c.put(xx, yy, colour);
                }
            }
        }
    }
    c.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn px(pic: &(usize, usize, Vec<u8>), x: usize, y: usize) -> [u8; 3] {
        let k = 3 * (y * pic.0 + x);
        [pic.2[k], pic.2[k + 1], pic.2[k + 2]]
    }

    #[test]
    fn viridis_ends_and_monotone_lightness() {
        assert_eq!(viridis(0.0), [0x44, 0x01, 0x54]);
        assert_eq!(viridis(1.0), [0xFD, 0xE7, 0x25]);
        assert_eq!(viridis(-3.0), viridis(0.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
        // Viridis brightens monotonically (Rec. 709 luma as a proxy).
        let luma = |c: [u8; 3]| 0.2126 * c[0] as f64 + 0.7152 * c[1] as f64 + 0.0722 * c[2] as f64;
        let mut prev = -1.0;
        for k in 0..=100 {
            let l = luma(viridis(k as f64 / 100.0));
            assert!(l >= prev - 0.5, "{k}");
            prev = l;
        }
        assert_eq!(tick_step(6.0), 1.0);
        assert_eq!(tick_step(30.0), 5.0);
        assert_eq!(tick_step(0.9), 0.1);
    }

    #[test]
    fn height_map_picture_layout() {
        let (w, h) = (64, 32);
        let mut hm = FloatImage::new(w, h);
        let mut mask = GrayImage::new(w, h);
        for j in 0..h {
            for i in 0..w {
                hm.set(i, j, i as f32 / (w - 1) as f32 * 4.0 - 2.0);
                mask.set(i, j, if j < 16 { 255 } else { 0 });
            }
        }
        let pic = height_map_picture(&hm, Some(&mask), (-2.0, 2.0));
        let scale = 4; // 256 / 64
        assert_eq!(pic.1, h * scale);
        assert!(pic.0 > w * scale);
        assert_eq!(pic.2.len(), pic.0 * pic.1 * 3);
        assert_eq!(px(&pic, 0, 0), viridis(0.0));
        assert_eq!(px(&pic, w * scale - 1, 0), viridis(1.0));
        assert_eq!(px(&pic, 5, 20 * scale), BACKGROUND);
        // The bar: high end on top.
        let bar_x = w * scale + 8;
        assert_eq!(px(&pic, bar_x, 0), viridis(1.0));
        assert_eq!(px(&pic, bar_x, pic.1 - 1), viridis(0.0));
        // The zero tick, mid-height, long.
        let y0 = (pic.1 - 1) / 2;
        let tick = (y0.saturating_sub(1)..=y0 + 1).any(|y| px(&pic, pic.0 - 1, y) == TICK);
        assert!(tick);
        assert!(crate::imageio::encode_png_rgb8(pic.0, pic.1, &pic.2).is_ok());
    }

    #[test]
    fn edge_points_land_where_they_are() {
        let plane = ObjectPlane {
            min: [-10.0, -10.0],
            max: [10.0, 10.0],
        };
        let pts = [[-9.0, 9.0, 1.0], [9.0, -9.0, -1.0], [50.0, 0.0, 0.0]];
        let pic = edge_points_picture(&pts, &plane, 128, 128, (-1.0, 1.0));
        let s = 2; // 256 / 128
                   // (−9, 9) mm is texel (6.4, 6.4), pixel 12.8 at 2× scale.
        assert_eq!(px(&pic, 12, 12), viridis(1.0));
        assert_eq!(
            px(
                &pic,
                (121.6 * s as f64) as usize,
                (121.6 * s as f64) as usize
            ),
            viridis(0.0)
        );
        assert_eq!(px(&pic, 128, 128), [24, 24, 24]);
    }
}
