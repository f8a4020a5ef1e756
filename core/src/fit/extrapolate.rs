//! The heights of texels no photo constrains, continued from their neighbours'.
//!
//! The texels just outside the mask are seen by no photo, yet they shape the rendered
//! surface: the surface is bilinear between texel centres and the mask is cut at the
//! texel's square, so the outer half of an outline texel's square lies in the patch
//! towards the outside texel. The outline texels themselves go unobserved too wherever
//! the gather keeps a margin inside the camera's mask (their pixels mix the object and
//! the background: `obs`; only the detail stage gathers without one). Under the
//! refinement (`refine`) the outside ring gets
//! gradient only through an observed neighbour's outer quarters, and otherwise follows
//! the large-steps smoothing wherever it drags it: on `example:leaf` the fitted sheet
//! bent up or down over its last texel, which put a line of wrong shading along the rim
//! of the front views under a held-out light (`BENCHMARKS.md`).
//!
//! A thin sheet is smooth at the scale of a texel, so the unconstrained heights continue
//! the constrained ones to first order: each is the least-squares line through the
//! nearest known heights along each of the eight grid directions, evaluated at the
//! texel, averaged over the directions that have at least two; layer by layer outwards,
//! each layer from the known heights and the layers before it. The geometry phase
//! applies it to the outside ring once, after the refinement
//! (`GeometryOptions::continue_border`); applied at every regather inside the
//! refinement instead, or to the unobserved texels inside the mask as well, it did worse
//! on `example:leaf` (the texels it overwrote carried what the outer quarters of their
//! observed neighbours had told the refinement).

use super::refine::dilate;
use crate::image::{FloatImage, GrayImage};

/// The eight grid directions.
const DIRECTIONS: [(i64, i64); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

/// Continue `height` (over `w × h` texels) into the texels where `fill` is set and
/// `known` is not, from the `known` ones: the first-order continuation of the module
/// docs. A texel is filled once a known (or already filled) texel neighbours it; one that
/// never is (cut off from every known texel) keeps its height. `known` and `fill` are
/// `w · h` long, row-major like `height`.
pub fn continue_heights(height: &mut FloatImage, known: &[bool], fill: &[bool]) {
    let (w, h) = (height.width, height.height);
    if known.len() != w * h || fill.len() != w * h {
        return;
    }
    let mut have = known.to_vec();
    let at = |i: i64, j: i64| -> Option<usize> {
        (i >= 0 && j >= 0 && (i as usize) < w && (j as usize) < h)
            .then(|| j as usize * w + i as usize)
    };
    loop {
        let mut layer: Vec<(usize, f32)> = Vec::new();
        for j in 0..h as i64 {
            for i in 0..w as i64 {
                let t = j as usize * w + i as usize;
                if have[t] || !fill[t] {
                    continue;
                }
                if let Some(v) = continuation(&height.data, &have, i, j, at) {
                    layer.push((t, v));
                }
            }
        }
        if layer.is_empty() {
            return;
        }
        for (t, v) in layer {
            height.data[t] = v;
            have[t] = true;
        }
    }
}

/// Set the heights of the one-texel (4-neighbour) ring around `mask` to the continuation
/// of the heights inside it.
pub fn continue_border(height: &mut FloatImage, mask: &GrayImage) {
    let (w, h) = (height.width, height.height);
    if (mask.width, mask.height) != (w, h) {
        return;
    }
    let inside: Vec<bool> = (0..w * h).map(|t| mask.is_set(t % w, t / w)).collect();
    // The refinement's unknowns outside the mask (`refine`: the mask's dilation).
    let ring: Vec<bool> = dilate(mask)
        .iter()
        .zip(&inside)
        .map(|(&d, &i)| d && !i)
        .collect();
    continue_heights(height, &inside, &ring);
}

/// The continued height of texel `(i, j)` from the `have` texels, if one neighbours
/// it.
fn continuation(
    data: &[f32],
    have: &[bool],
    i: i64,
    j: i64,
    at: impl Fn(i64, i64) -> Option<usize>,
) -> Option<f32> {
    // Per direction, the known heights at distances 1, 2, 3 (a run from the texel out).
    let (mut sum_linear, mut n_linear) = (0.0f64, 0usize);
    let (mut sum_nearest, mut n_nearest) = (0.0f64, 0usize);
    for (di, dj) in DIRECTIONS {
        let mut run = [0.0f64; 3];
        let mut len = 0;
        for (s, slot) in run.iter_mut().enumerate() {
            let step = s as i64 + 1;
            match at(i + step * di, j + step * dj) {
                Some(q) if have[q] => {
                    *slot = f64::from(data[q]);
                    len += 1;
                }
                _ => break,
            }
        }
        // The least-squares line through (1, y1) … (len, y_len), at 0.
        match len {
            3 => {
                sum_linear += (4.0 * run[0] + run[1] - 2.0 * run[2]) / 3.0;
                n_linear += 1;
            }
            2 => {
                sum_linear += 2.0 * run[0] - run[1];
                n_linear += 1;
            }
            1 => {
                sum_nearest += run[0];
                n_nearest += 1;
            }
            _ => {}
        }
    }
    if n_linear > 0 {
        Some((sum_linear / n_linear as f64) as f32)
    } else if n_nearest > 0 {
        Some((sum_nearest / n_nearest as f64) as f32)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disk of known texels inside a 24 × 20 grid, and the texels around it to fill.
    fn disk(w: usize, h: usize, r: f64) -> (Vec<bool>, Vec<bool>) {
        let inside = |i: usize, j: usize| {
            let (x, y) = (i as f64 - 11.3, j as f64 - 9.6);
            x * x + y * y <= r * r
        };
        let known: Vec<bool> = (0..w * h).map(|t| inside(t % w, t / w)).collect();
        let fill: Vec<bool> = (0..w * h)
            .map(|t| !known[t] && (t % w) > 0 && (t % w) + 1 < w && t / w > 0 && t / w + 1 < h)
            .collect();
        (known, fill)
    }

    #[test]
    fn a_plane_continues_exactly_and_cut_off_texels_keep_their_heights() {
        let (w, h) = (24, 20);
        let plane = |t: usize| 0.37 * (t % w) as f32 - 0.21 * (t / w) as f32 + 1.5;
        let (known, mut fill) = disk(w, h, 6.5);
        let mut height = FloatImage::new(w, h);
        for ((t, v), &k) in height.data.iter_mut().enumerate().zip(&known) {
            *v = if k { plane(t) } else { -9.0 };
        }
        // A fill texel walled off by texels neither known nor filled is never reached.
        let lone = 2 * w + 2;
        for (di, dj) in DIRECTIONS {
            fill[(lone as i64 + di + dj * w as i64) as usize] = false;
        }
        continue_heights(&mut height, &known, &fill);
        let mut filled = 0;
        for t in 0..w * h {
            if t == lone {
                assert_eq!(height.data[t], -9.0, "the walled-off texel moved");
            } else if fill[t] {
                // Every other fill texel is reached and lies on the plane: the
                // least-squares lines of a plane are the plane.
                assert!(
                    (height.data[t] - plane(t)).abs() < 1e-4,
                    "texel {t}: {} against {}",
                    height.data[t],
                    plane(t)
                );
                filled += 1;
            } else if known[t] {
                assert_eq!(height.data[t], plane(t), "a known texel changed");
            }
        }
        assert!(filled > 100, "{filled} texels filled");
    }

    #[test]
    fn the_border_is_the_ring_the_refinement_leaves_to_smoothing() {
        // A plane over a disk mask: the 4-neighbour ring outside it takes the plane,
        // everything else (inside, and beyond the ring) keeps its height.
        let (w, h) = (24, 20);
        let (known, _) = disk(w, h, 6.5);
        let mut mask = GrayImage::new(w, h);
        for (v, &k) in mask.data.iter_mut().zip(&known) {
            *v = if k { 255 } else { 0 };
        }
        let plane = |t: usize| 0.37 * (t % w) as f32 - 0.21 * (t / w) as f32 + 1.5;
        let mut height = FloatImage::new(w, h);
        for ((t, v), &k) in height.data.iter_mut().enumerate().zip(&known) {
            *v = if k { plane(t) } else { -9.0 };
        }
        continue_border(&mut height, &mask);
        let ring = dilate(&mask);
        let mut n_ring = 0;
        for t in 0..w * h {
            if ring[t] && !known[t] {
                assert!((height.data[t] - plane(t)).abs() < 1e-4, "ring texel {t}");
                n_ring += 1;
            } else if known[t] {
                assert_eq!(height.data[t], plane(t), "an inside texel changed");
            } else {
                assert_eq!(height.data[t], -9.0, "a texel beyond the ring changed");
            }
        }
        assert!(n_ring > 20, "{n_ring} ring texels");
    }

    #[test]
    fn a_curved_sheet_continues_to_first_order() {
        // On a quadratic surface the continuation errs by its curvature term only.
        // Along a direction where the surface is a line plus `q t²` (`t` in steps), the
        // least-squares line through distances 1, 2, 3 misses the texel by
        // `|4q + 4q − 18q| / 3 = 10q/3` (through 1, 2: `2q`), and `q ≤ 1.5c` on
        // `c (x² + y²/2)` (the diagonals); holding the nearest known height instead would
        // err by the slope, up to ~0.18 per texel here.
        let (w, h) = (24, 20);
        let c = 0.01f32;
        let surf = |t: usize| {
            let (x, y) = ((t % w) as f32 - 11.3, (t / w) as f32 - 9.6);
            c * (x * x + 0.5 * y * y) + 0.05 * x
        };
        let (known, fill) = disk(w, h, 6.5);
        let mut height = FloatImage::new(w, h);
        for ((t, v), &k) in height.data.iter_mut().enumerate().zip(&known) {
            *v = if k { surf(t) } else { 0.0 };
        }
        let near = |t: usize| {
            let (i, j) = ((t % w) as i64, (t / w) as i64);
            DIRECTIONS.iter().any(|&(di, dj)| {
                let (a, b) = (i + di, j + dj);
                a >= 0
                    && b >= 0
                    && (a as usize) < w
                    && (b as usize) < h
                    && known[b as usize * w + a as usize]
            })
        };
        continue_heights(&mut height, &known, &fill);
        let mut worst = 0.0f32;
        for t in (0..w * h).filter(|&t| fill[t] && near(t)) {
            worst = worst.max((height.data[t] - surf(t)).abs());
        }
        let bound = 10.0 / 3.0 * 1.5 * c + 1e-5;
        assert!(worst <= bound, "worst first-ring error {worst} > {bound}");
    }
}
