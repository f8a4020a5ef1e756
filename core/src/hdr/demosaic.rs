//! Demosaicing of a floating-point (HDR) Bayer mosaic into RGB: bilinear, and the
//! adaptive homogeneity-directed (AHD) algorithm of Hirakawa & Parks 2003, which the
//! paper uses in the HDR domain (Sec. 4.2).
//!
//! AHD in brief:
//! 1. Interpolate the green plane twice, once along rows and once along columns, with the
//!    edge-preserving filter `G = (G₋₁ + G₊₁)/2 + (2C₀ − C₋₂ − C₊₂)/4` (the second-order
//!    term of the co-sited colour `C` sharpens the estimate), limited to the range of the
//!    two green neighbours so it cannot ring.
//! 2. For each of the two green planes, interpolate red and blue as colour differences
//!    `R − G`, `B − G` (smooth inside objects, the "constant hue" prior).
//! 3. Convert both candidates to CIELab and measure, at each pixel, how many of its four
//!    neighbours lie within a luminance and a colour tolerance of it (the *homogeneity*);
//!    the tolerances are the smaller of the two directions' own neighbour differences
//!    along their interpolation axis (the adaptive ε of the paper).
//! 4. Sum the homogeneity over a 3×3 window and keep, per pixel, the direction that is
//!    more homogeneous (the average of both on a tie).
//!
//! Interpolating along an edge rather than across it is what removes bilinear's zipper
//! and colour fringes at edges. Borders are handled by mirroring about the edge pixel,
//! which keeps the colour filter parity. Lab needs a white point: HDR values are scaled so
//! that the mosaic's 99th percentile is 1 (the cube root makes the choice unimportant).

use crate::image::RgbImage;
use crate::raw::{FloatMosaic, GREEN};

/// Mirrors an index into `[0, n)` about the end pixels (−1 → 1, n → n − 2), keeping parity.
#[inline]
fn mirror(i: isize, n: usize) -> usize {
    let n = n as isize;
    let mut i = i;
    if i < 0 {
        i = -i;
    }
    if i >= n {
        i = 2 * (n - 1) - i;
    }
    i.clamp(0, n - 1) as usize
}

#[inline]
fn at(m: &FloatMosaic, x: isize, y: isize) -> (usize, usize) {
    (mirror(x, m.width), mirror(y, m.height))
}

/// Bilinear demosaic: each missing channel is the mean of the same-coloured photosites in
/// the 3×3 neighbourhood. The reference AHD is measured against.
pub fn demosaic_bilinear(m: &FloatMosaic) -> RgbImage {
    let (w, h) = (m.width, m.height);
    let mut out = RgbImage::new(w, h);
    crate::par::for_each_row(&mut out.data, w, |y, row| {
        for (x, px) in row.iter_mut().enumerate() {
            let mut sum = [0.0f32; 3];
            let mut cnt = [0u32; 3];
            for dy in -1..=1isize {
                for dx in -1..=1isize {
                    let (qx, qy) = at(m, x as isize + dx, y as isize + dy);
                    let c = m.color_at(qx, qy);
                    sum[c] += m.get(qx, qy);
                    cnt[c] += 1;
                }
            }
            let c0 = m.color_at(x, y);
            for c in 0..3 {
                px[c] = if c == c0 {
                    m.get(x, y)
                } else if cnt[c] > 0 {
                    sum[c] / cnt[c] as f32
                } else {
                    0.0
                };
            }
        }
    });
    out
}

/// Green interpolated along one axis (`horizontal` = along rows).
fn green_directional(m: &FloatMosaic, horizontal: bool) -> Vec<f32> {
    let (w, h) = (m.width, m.height);
    let mut g = vec![0.0f32; w * h];
    crate::par::for_each_row(&mut g, w, |y, row| {
        for (x, out) in row.iter_mut().enumerate() {
            let c0 = m.get(x, y);
            if m.color_at(x, y) == GREEN {
                *out = c0;
                continue;
            }
            let (xi, yi) = (x as isize, y as isize);
            let off = |k: isize| {
                let (qx, qy) = if horizontal {
                    at(m, xi + k, yi)
                } else {
                    at(m, xi, yi + k)
                };
                m.get(qx, qy)
            };
            let (a, b) = (off(-1), off(1));
            let est = 0.5 * (a + b) + 0.25 * (2.0 * c0 - off(-2) - off(2));
            *out = est.clamp(a.min(b), a.max(b));
        }
    });
    g
}

/// Full RGB from a green plane: red and blue as interpolated colour differences.
fn rgb_from_green(m: &FloatMosaic, g: &[f32]) -> Vec<[f32; 3]> {
    let (w, h) = (m.width, m.height);
    let mut rgb = vec![[0.0f32; 3]; w * h];
    crate::par::for_each_row(&mut rgb, w, |y, row| {
        for (x, px) in row.iter_mut().enumerate() {
            let c0 = m.color_at(x, y);
            let gp = g[y * w + x];
            let mut diff = [0.0f32; 3];
            let mut cnt = [0u32; 3];
            for dy in -1..=1isize {
                for dx in -1..=1isize {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let (qx, qy) = at(m, x as isize + dx, y as isize + dy);
                    let c = m.color_at(qx, qy);
                    if c != GREEN {
                        diff[c] += m.get(qx, qy) - g[qy * w + qx];
                        cnt[c] += 1;
                    }
                }
            }
            for c in 0..3 {
                px[c] = if c == GREEN {
                    gp
                } else if c == c0 {
                    m.get(x, y)
                } else if cnt[c] > 0 {
                    gp + diff[c] / cnt[c] as f32
                } else {
                    gp
                };
            }
        }
    });
    rgb
}

/// CIELab of linear sRGB scaled by `inv_white` (D65 white at Y = 1).
#[inline]
fn lab(rgb: [f32; 3], inv_white: f32) -> [f32; 3] {
    let [r, g, b] = rgb.map(|v| v * inv_white);
    // Linear sRGB → XYZ (D65), each row divided by the white point's X, Y, Z.
    let x = (0.412_456_4 * r + 0.357_576_1 * g + 0.180_437_5 * b) / 0.950_47;
    let yy = 0.212_672_9 * r + 0.715_152_2 * g + 0.072_175 * b;
    let z = (0.019_333_9 * r + 0.119_192 * g + 0.950_304_1 * b) / 1.088_83;
    let f = |t: f32| {
        if t > 0.008_856 {
            t.cbrt()
        } else {
            7.787 * t + 16.0 / 116.0
        }
    };
    let (fx, fy, fz) = (f(x), f(yy), f(z));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// The value below which `q` of the mosaic's positive samples lie (1 if there are none).
fn positive_quantile(data: &[f32], q: f64) -> f32 {
    let mut v: Vec<f32> = data
        .iter()
        .copied()
        .filter(|x| x.is_finite() && *x > 0.0)
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, val, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *val
}

/// AHD demosaic (Hirakawa & Parks 2003) of an HDR mosaic; see the module docs.
pub fn demosaic_ahd(m: &FloatMosaic) -> RgbImage {
    let (w, h) = (m.width, m.height);
    let white = positive_quantile(&m.data, 0.99);
    let inv_white = 1.0 / white;
    let cand: [Vec<[f32; 3]>; 2] = [
        rgb_from_green(m, &green_directional(m, true)),
        rgb_from_green(m, &green_directional(m, false)),
    ];
    let labs: [Vec<[f32; 3]>; 2] =
        [0, 1].map(|d| cand[d].iter().map(|&p| lab(p, inv_white)).collect());

    // Homogeneity maps: for each direction, how many of the 4 neighbours are within the
    // adaptive luminance and chrominance tolerances.
    let mut homog = vec![[0u8; 2]; w * h];
    crate::par::for_each_indexed(&mut homog, |i, out| {
        let (x, y) = ((i % w) as isize, (i / w) as isize);
        // Neighbours: left, right, up, down.
        let nb = [(-1, 0), (1, 0), (0, -1), (0, 1)].map(|(dx, dy)| {
            let (qx, qy) = at(m, x + dx, y + dy);
            qy * w + qx
        });
        let mut ld = [[0.0f32; 4]; 2];
        let mut cd = [[0.0f32; 4]; 2];
        for d in 0..2 {
            let p = labs[d][i];
            for (k, &q) in nb.iter().enumerate() {
                let o = labs[d][q];
                ld[d][k] = (p[0] - o[0]).abs();
                cd[d][k] = (p[1] - o[1]).powi(2) + (p[2] - o[2]).powi(2);
            }
        }
        // Adaptive tolerances: along each candidate's own interpolation axis.
        let eps_l = ld[0][0].max(ld[0][1]).min(ld[1][2].max(ld[1][3]));
        let eps_c = cd[0][0].max(cd[0][1]).min(cd[1][2].max(cd[1][3]));
        let count = |d: usize| {
            (0..4)
                .filter(|&k| ld[d][k] <= eps_l && cd[d][k] <= eps_c)
                .count() as u8
        };
        *out = [count(0), count(1)];
    });

    let mut out = RgbImage::new(w, h);
    crate::par::for_each_row(&mut out.data, w, |y, row| {
        for (x, px) in row.iter_mut().enumerate() {
            let mut s = [0u32; 2];
            for dy in -1..=1isize {
                for dx in -1..=1isize {
                    let (qx, qy) = at(m, x as isize + dx, y as isize + dy);
                    for (d, sd) in s.iter_mut().enumerate() {
                        *sd += homog[qy * w + qx][d] as u32;
                    }
                }
            }
            let i = y * w + x;
            *px = match s[0].cmp(&s[1]) {
                std::cmp::Ordering::Greater => cand[0][i],
                std::cmp::Ordering::Less => cand[1][i],
                std::cmp::Ordering::Equal => {
                    let (a, b) = (cand[0][i], cand[1][i]);
                    [
                        0.5 * (a[0] + b[0]),
                        0.5 * (a[1] + b[1]),
                        0.5 * (a[2] + b[2]),
                    ]
                }
            };
        }
    });
    out
}

/// Samples a full-colour image through a colour filter array (the tests' forward model).
pub fn mosaic_of(img: &RgbImage, pattern: crate::raw::CfaPattern) -> FloatMosaic {
    let data = (0..img.width * img.height)
        .map(|i| img.data[i][pattern.color_at(i % img.width, i / img.width)])
        .collect();
    FloatMosaic {
        width: img.width,
        height: img.height,
        pattern,
        data,
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::raw::CfaPattern;

    /// A scene of flat-coloured regions with sharp edges at several orientations over a
    /// smooth HDR gradient: a disc, a vertical and a horizontal edge, and a diagonal one.
    fn scene(w: usize, h: usize) -> (RgbImage, Vec<bool>) {
        // Natural-image-like: edges mostly in brightness, with moderate hue changes (the
        // channels correlate at high frequencies, the prior both AHD steps rely on).
        let colors = [
            [0.8f32, 0.7, 0.5],
            [0.2, 0.18, 0.12],
            [0.45, 0.55, 0.3],
            [0.1, 0.12, 0.08],
        ];
        let region = |x: f32, y: f32| -> usize {
            let (cx, cy, r) = (0.3 * w as f32, 0.35 * h as f32, 0.18 * w as f32);
            if (x - cx).powi(2) + (y - cy).powi(2) < r * r {
                0
            } else if x > 0.62 * w as f32 {
                if y > 0.55 * h as f32 {
                    1
                } else {
                    2
                }
            } else if y > x * 0.4 + 0.55 * h as f32 {
                3
            } else {
                1
            }
        };
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                // 16× supersampled box filter: a real lens/sensor integrates the edge.
                let mut acc = [0.0f32; 3];
                for sy in 0..4 {
                    for sx in 0..4 {
                        let c = colors[region(
                            x as f32 + (sx as f32 + 0.5) / 4.0,
                            y as f32 + (sy as f32 + 0.5) / 4.0,
                        )];
                        for k in 0..3 {
                            acc[k] += c[k] / 16.0;
                        }
                    }
                }
                // HDR: brightness varies over 100× across the image.
                let gain = 10f32.powf(2.0 * x as f32 / w as f32) * 50.0;
                img.set(x, y, acc.map(|v| v * gain));
            }
        }
        // Edge pixels: those whose 5×5 neighbourhood spans two regions.
        let mut edge = vec![false; w * h];
        for y in 2..h - 2 {
            for x in 2..w - 2 {
                let r0 = region(x as f32 + 0.5, y as f32 + 0.5);
                edge[y * w + x] = (0..5).any(|dy| {
                    (0..5).any(|dx| {
                        region((x + dx - 2) as f32 + 0.5, (y + dy - 2) as f32 + 0.5) != r0
                    })
                });
            }
        }
        (img, edge)
    }

    /// Mean squared relative error over the masked pixels (relative to the local
    /// brightness, so the HDR gradient does not let the bright side dominate).
    fn rel_mse(a: &RgbImage, b: &RgbImage, mask: &[bool]) -> f64 {
        let mut s = 0.0;
        let mut n = 0;
        for (i, &on) in mask.iter().enumerate() {
            if !on {
                continue;
            }
            let scale = (b.data[i].iter().sum::<f32>() / 3.0).max(1e-6) as f64;
            for k in 0..3 {
                s += ((a.data[i][k] - b.data[i][k]) as f64 / scale).powi(2);
            }
            n += 3;
        }
        s / n as f64
    }

    #[test]
    fn ahd_beats_bilinear_at_edges() {
        let (w, h) = (96, 80);
        let (truth, edge) = scene(w, h);
        for pattern in [
            CfaPattern::Rggb,
            CfaPattern::Bggr,
            CfaPattern::Grbg,
            CfaPattern::Gbrg,
        ] {
            let m = mosaic_of(&truth, pattern);
            let bil = demosaic_bilinear(&m);
            let ahd = demosaic_ahd(&m);
            let e_bil = rel_mse(&bil, &truth, &edge);
            let e_ahd = rel_mse(&ahd, &truth, &edge);
            assert!(
                e_ahd < 0.35 * e_bil,
                "{pattern:?}: AHD edge error {e_ahd:.3e} not well below bilinear {e_bil:.3e}"
            );
            // Both keep the measured samples exactly.
            for y in 0..h {
                for x in 0..w {
                    let c = pattern.color_at(x, y);
                    assert_eq!(ahd.get(x, y)[c], m.get(x, y));
                    assert_eq!(bil.get(x, y)[c], m.get(x, y));
                }
            }
        }
    }

    #[test]
    fn flat_field_is_reproduced_exactly() {
        let mut img = RgbImage::new(10, 8);
        img.data.iter_mut().for_each(|p| *p = [3.0, 2.0, 1.0]);
        for pattern in [CfaPattern::Rggb, CfaPattern::Gbrg] {
            let m = mosaic_of(&img, pattern);
            for out in [demosaic_ahd(&m), demosaic_bilinear(&m)] {
                for p in &out.data {
                    for k in 0..3 {
                        assert!((p[k] - img.data[0][k]).abs() < 1e-5, "{p:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn mirror_keeps_parity() {
        assert_eq!(mirror(-1, 10), 1);
        assert_eq!(mirror(-2, 10), 2);
        assert_eq!(mirror(10, 10), 8);
        assert_eq!(mirror(11, 10), 7);
        assert_eq!(mirror(3, 10), 3);
        assert_eq!(mirror(5, 1), 0);
    }
}
