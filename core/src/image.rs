//! In-memory images: linear RGB radiance, one-channel float maps, 8-bit masks.
//!
//! Row-major, row 0 at the top, pixel `(x, y)` at index `y * width + x` — the layout of
//! the bundle's EXR and PNG files (`bundle.md`).

/// Linear RGB (Rec.709 primaries) radiance, `f32` per channel.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[f32; 3]>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![[0.0; 3]; width * height],
        }
    }
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> [f32; 3] {
        self.data[y * self.width + x]
    }
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: [f32; 3]) {
        self.data[y * self.width + x] = v;
    }

    /// Gaussian blur (separable, ±3σ, clamped borders); `sigma_px ≤ 0` copies.
    pub fn blurred(&self, sigma_px: f64) -> RgbImage {
        self.blurred_weighted(sigma_px, None)
    }

    /// Gaussian blur over the pixels set in `mask` only (normalised convolution:
    /// `G∗(I·M) / G∗M`), so that no background pixel mixes into the object's: a pixel
    /// with no mask pixel within ±3σ keeps its value. `mask` is the image's size.
    pub fn blurred_within(&self, mask: &GrayImage, sigma_px: f64) -> RgbImage {
        let fits = (mask.width, mask.height) == (self.width, self.height);
        self.blurred_weighted(sigma_px, fits.then_some(mask))
    }

    fn blurred_weighted(&self, sigma_px: f64, mask: Option<&GrayImage>) -> RgbImage {
        if sigma_px <= 0.0 || !sigma_px.is_finite() || self.data.is_empty() {
            return self.clone();
        }
        let r = (3.0 * sigma_px).ceil() as i64;
        let k: Vec<f32> = (-r..=r)
            .map(|d| (-(d * d) as f64 / (2.0 * sigma_px * sigma_px)).exp() as f32)
            .collect();
        let (w, h) = (self.width as i64, self.height as i64);
        // Each pixel as (w·r, w·g, w·b, w), w its weight: 1, or the mask's 0/1.
        let start: Vec<[f32; 4]> = self
            .data
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let m = mask.map_or(1.0, |m| if m.data[i] >= 128 { 1.0 } else { 0.0 });
                [m * p[0], m * p[1], m * p[2], m]
            })
            .collect();
        // Unmasked, each pass divides by the kernel's sum (clamped borders keep every tap);
        // masked, the weight channel's sum divides at the end.
        let ksum: f32 = k.iter().sum();
        let pass = |src: &[[f32; 4]], horizontal: bool| -> Vec<[f32; 4]> {
            let mut out = vec![[0.0f32; 4]; src.len()];
            for y in 0..h {
                for x in 0..w {
                    let mut acc = [0.0f32; 4];
                    for (t, kv) in k.iter().enumerate() {
                        let d = t as i64 - r;
                        let (sx, sy) = if horizontal {
                            ((x + d).clamp(0, w - 1), y)
                        } else {
                            (x, (y + d).clamp(0, h - 1))
                        };
                        let p = src[(sy * w + sx) as usize];
                        for c in 0..4 {
                            acc[c] += kv * p[c];
                        }
                    }
                    out[(y * w + x) as usize] = if mask.is_none() {
                        acc.map(|a| a / ksum)
                    } else {
                        acc
                    };
                }
            }
            out
        };
        let sums = pass(&pass(&start, true), false);
        let data = sums
            .iter()
            .zip(&self.data)
            .map(|(s, p)| {
                if mask.is_none() {
                    [s[0], s[1], s[2]]
                } else if s[3] > 0.0 {
                    [s[0] / s[3], s[1] / s[3], s[2] / s[3]]
                } else {
                    *p
                }
            })
            .collect();
        RgbImage {
            width: self.width,
            height: self.height,
            data,
        }
    }
}

/// One float channel per pixel (a height map in mm, an error map, ...).
#[derive(Clone, Debug, PartialEq)]
pub struct FloatImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl FloatImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: f32) {
        self.data[y * self.width + x] = v;
    }
}

/// An 8-bit gray mask: 255 = object, 0 = background.
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl GrayImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height],
        }
    }
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: u8) {
        self.data[y * self.width + x] = v;
    }
    /// Whether pixel `(x, y)` is foreground (≥ 128).
    #[inline]
    pub fn is_set(&self, x: usize, y: usize) -> bool {
        self.get(x, y) >= 128
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_blur_within_the_mask_keeps_the_background_out() {
        // A bright object (left half, 1.0) on a background 100 times brighter: the plain
        // blur mixes the background into the object's edge, the masked one does not; a
        // zero sigma copies.
        let (w, h) = (24, 9);
        let mut img = RgbImage::new(w, h);
        let mut mask = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let inside = x < w / 2;
                img.set(x, y, if inside { [1.0, 2.0, 3.0] } else { [100.0; 3] });
                mask.set(x, y, if inside { 255 } else { 0 });
            }
        }
        let masked = img.blurred_within(&mask, 2.0);
        let plain = img.blurred(2.0);
        for y in 0..h {
            for x in 0..w / 2 {
                let m = masked.get(x, y);
                assert!(
                    (m[0] - 1.0).abs() < 1e-5 && (m[2] - 3.0).abs() < 1e-5,
                    "{x},{y}: {m:?}"
                );
            }
        }
        assert!(
            plain.get(w / 2 - 1, 4)[0] > 20.0,
            "{:?}",
            plain.get(w / 2 - 1, 4)
        );
        assert_eq!(img.blurred(0.0), img);
        assert_eq!(img.blurred_within(&mask, 0.0), img);
    }

    #[test]
    fn a_blur_averages_a_pixel_checker_and_keeps_a_constant() {
        let (w, h) = (16, 16);
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                img.set(x, y, if (x + y) % 2 == 0 { [1.0; 3] } else { [3.0; 3] });
            }
        }
        let mut all = GrayImage::new(w, h);
        all.data.fill(255);
        for b in [img.blurred(1.5), img.blurred_within(&all, 1.5)] {
            for y in 4..12 {
                for x in 4..12 {
                    assert!(
                        (b.get(x, y)[1] - 2.0).abs() < 0.01,
                        "{x},{y}: {:?}",
                        b.get(x, y)
                    );
                }
            }
        }
        let mut flat = RgbImage::new(w, h);
        flat.data.fill([0.25, 0.5, 0.75]);
        assert!(flat
            .blurred(3.0)
            .data
            .iter()
            .all(|p| (p[0] - 0.25).abs() < 1e-6 && (p[2] - 0.75).abs() < 1e-6));
    }
}
