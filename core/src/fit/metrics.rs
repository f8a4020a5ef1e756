//! Error measures of a fit against a known truth (simulated bundles): mask overlap, and
//! the distance between two displaced surfaces over the same object plane — vertical
//! (RMSE, maximum) and the symmetric Hausdorff distance, the paper's measure of shape
//! error (Fig. 12).
//!
//! # The Hausdorff distance used here
//! Each height map is a surface through its texel-centre points `(x, y, h)` (mm). Surface
//! B is taken as the piecewise-linear triangulation of those points (each 2×2 block of
//! texel centres split along its main diagonal), restricted to the mask: a triangle
//! belongs to it when its three texels are in the mask. Surface A is sampled at its
//! masked texel centres. The one-sided distance of A to B is the largest, over A's
//! samples, of the exact distance to the nearest triangle (or masked vertex) of B; the
//! symmetric distance is the larger of A→B and B→A.
//!
//! Approximations, all small for maps sampled finely enough to be fitted at all:
//! - The triangulation, not the bilinear patches of `Heightfield`: they agree at texel
//!   centres and differ inside a cell by at most a quarter of the cell's twist
//!   `|h00 − h10 − h01 + h11| / 4`.
//! - A is sampled at texel centres only (no finer sampling), so a maximum between centres
//!   is missed (the same order as the previous point).
//! - The nearest triangle is searched ring by ring of cells around the sample, stopping
//!   once a ring's horizontal distance exceeds the best distance found (exact), or after
//!   [`MAX_RINGS`] rings (then the result may be an over-estimate).
//!
//! Since B's vertex below/above each of A's samples is one of the candidates (the mask is
//! shared), each sample's distance is at most its vertical difference: the Hausdorff
//! distance is ≤ the maximum vertical error, and equals it for a constant offset.

use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage};
use glam::DVec3;

/// Largest search radius, in cells, of the nearest-point search.
pub const MAX_RINGS: usize = 64;

/// Intersection over union of two masks (set ≥ 128). 1 if both are empty; NaN if their
/// sizes differ.
pub fn iou(a: &GrayImage, b: &GrayImage) -> f64 {
    if (a.width, a.height) != (b.width, b.height) || a.data.len() != b.data.len() {
        return f64::NAN;
    }
    let (mut inter, mut union) = (0usize, 0usize);
    for (&p, &q) in a.data.iter().zip(&b.data) {
        let (p, q) = (p >= 128, q >= 128);
        inter += usize::from(p && q);
        union += usize::from(p || q);
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Whether the three images have one size (and consistent buffers).
fn same_size(a: &FloatImage, b: &FloatImage, mask: &GrayImage) -> bool {
    a.width == b.width
        && a.height == b.height
        && mask.width == a.width
        && mask.height == a.height
        && a.data.len() == a.width * a.height
        && b.data.len() == a.data.len()
        && mask.data.len() == a.data.len()
}

/// Vertical differences `a − b` (mm) over the masked texels; `None` if the sizes differ.
fn vertical(a: &FloatImage, b: &FloatImage, mask: &GrayImage) -> Option<Vec<f64>> {
    if !same_size(a, b, mask) {
        return None;
    }
    Some(
        a.data
            .iter()
            .zip(&b.data)
            .zip(&mask.data)
            .filter(|(_, &m)| m >= 128)
            .map(|((&p, &q), _)| f64::from(p) - f64::from(q))
            .collect(),
    )
}

/// Root-mean-square height difference (mm) over the mask; NaN if the sizes differ or the
/// mask is empty.
pub fn height_rmse_mm(a: &FloatImage, b: &FloatImage, mask: &GrayImage) -> f64 {
    match vertical(a, b, mask) {
        Some(d) if !d.is_empty() => (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt(),
        _ => f64::NAN,
    }
}

/// Largest absolute height difference (mm) over the mask; NaN if the sizes differ or the
/// mask is empty.
pub fn max_vertical_error_mm(a: &FloatImage, b: &FloatImage, mask: &GrayImage) -> f64 {
    match vertical(a, b, mask) {
        Some(d) if !d.is_empty() => d.iter().fold(0.0f64, |m, v| m.max(v.abs())),
        _ => f64::NAN,
    }
}

/// Symmetric Hausdorff distance (mm) between the surfaces of height maps `a` and `b` over
/// `plane`, restricted to `mask` (see the module doc for the exact definition). NaN if the
/// sizes differ or the mask is empty.
pub fn hausdorff_mm(a: &FloatImage, b: &FloatImage, mask: &GrayImage, plane: &ObjectPlane) -> f64 {
    let fold = |d: Option<FloatImage>| {
        d.map(|img| {
            img.data
                .iter()
                .filter(|v| !v.is_nan())
                .fold(f64::NAN, |m, &v| m.max(f64::from(v)))
        })
    };
    match (
        fold(one_sided_distances_mm(a, b, mask, plane)),
        fold(one_sided_distances_mm(b, a, mask, plane)),
    ) {
        (Some(ab), Some(ba)) => ab.max(ba),
        _ => f64::NAN,
    }
}

/// For every masked texel of `a`, the distance (mm) from its texel-centre point to the
/// surface of `b` (module doc); NaN outside the mask. `None` if the sizes differ.
/// An error map; [`hausdorff_mm`] is the larger of the maxima of the two directions.
pub fn one_sided_distances_mm(
    a: &FloatImage,
    b: &FloatImage,
    mask: &GrayImage,
    plane: &ObjectPlane,
) -> Option<FloatImage> {
    if !same_size(a, b, mask) {
        return None;
    }
    let (w, h) = (a.width, a.height);
    let mut out = FloatImage::new(w, h);
    let surf = Surface {
        b,
        mask,
        plane,
        w,
        h,
    };
    let texel_mm = ((plane.max[0] - plane.min[0]) / w as f64)
        .abs()
        .min(((plane.max[1] - plane.min[1]) / h as f64).abs());
    crate::par::for_each_row(&mut out.data, w, |j, row| {
        for (i, o) in row.iter_mut().enumerate() {
            let t = j * w + i;
            if mask.data[t] < 128 {
                *o = f32::NAN;
                continue;
            }
            let p = surf.point(i, j, f64::from(a.data[t]));
            *o = surf.distance(p, i, j, texel_mm) as f32;
        }
    });
    Some(out)
}

/// Surface B of the module doc.
struct Surface<'a> {
    b: &'a FloatImage,
    mask: &'a GrayImage,
    plane: &'a ObjectPlane,
    w: usize,
    h: usize,
}

impl Surface<'_> {
    fn point(&self, i: usize, j: usize, z: f64) -> DVec3 {
        let [x, y] = self.plane.texel_center_mm(i, j, self.w, self.h);
        DVec3::new(x, y, z)
    }

    /// B's vertex at texel `(i, j)` if it is in the mask.
    fn vertex(&self, i: isize, j: isize) -> Option<DVec3> {
        if i < 0 || j < 0 || i as usize >= self.w || j as usize >= self.h {
            return None;
        }
        let (i, j) = (i as usize, j as usize);
        let t = j * self.w + i;
        (self.mask.data[t] >= 128).then(|| self.point(i, j, f64::from(self.b.data[t])))
    }

    /// Squared distance from `p` to the part of B in cell `(ci, cj)` (texels `ci..=ci+1`,
    /// `cj..=cj+1`): its two triangles where their vertices are masked, else its masked
    /// vertices.
    fn cell_distance2(&self, p: DVec3, ci: isize, cj: isize) -> f64 {
        let v00 = self.vertex(ci, cj);
        let v10 = self.vertex(ci + 1, cj);
        let v01 = self.vertex(ci, cj + 1);
        let v11 = self.vertex(ci + 1, cj + 1);
        let mut best = f64::INFINITY;
        for tri in [[v00, v10, v11], [v00, v11, v01]] {
            if let [Some(a), Some(b), Some(c)] = tri {
                best = best.min(closest_on_triangle(p, a, b, c).distance_squared(p));
            }
        }
        for v in [v00, v10, v01, v11].into_iter().flatten() {
            best = best.min(v.distance_squared(p));
        }
        best
    }

    /// Distance from `p` (above texel `(i, j)`) to B, by rings of cells (module doc).
    fn distance(&self, p: DVec3, i: usize, j: usize, texel_mm: f64) -> f64 {
        let (i, j) = (i as isize, j as isize);
        let mut best2 = f64::INFINITY;
        for k in 0..=MAX_RINGS as isize {
            // Cells at Chebyshev ring k: top-left corners in [i−k−1, i+k] × [j−k−1, j+k],
            // on the square's perimeter.
            let (lo_i, hi_i, lo_j, hi_j) = (i - k - 1, i + k, j - k - 1, j + k);
            let horizontal = k as f64 * texel_mm;
            if k > 0 && horizontal * horizontal > best2 {
                break;
            }
            for cj in lo_j..=hi_j {
                let edge_row = cj == lo_j || cj == hi_j;
                let mut ci = lo_i;
                while ci <= hi_i {
                    best2 = best2.min(self.cell_distance2(p, ci, cj));
                    ci = if edge_row || ci == hi_i { ci + 1 } else { hi_i };
                }
            }
        }
        best2.sqrt()
    }
}

/// The point of triangle `abc` nearest to `p` (Ericson, "Real-Time Collision Detection",
/// 5.1.5: Voronoi regions of the vertices, edges and face).
fn closest_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

#[cfg(test)]
mod tests {
    use super::*;

    const PLANE: ObjectPlane = ObjectPlane {
        min: [-20.0, -15.0],
        max: [20.0, 15.0],
    };

    fn map(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> FloatImage {
        let mut img = FloatImage::new(w, h);
        for j in 0..h {
            for i in 0..w {
                let [x, y] = PLANE.texel_center_mm(i, j, w, h);
                img.set(i, j, f(x, y) as f32);
            }
        }
        img
    }

    fn full(w: usize, h: usize) -> GrayImage {
        let mut m = GrayImage::new(w, h);
        m.data.fill(255);
        m
    }

    #[test]
    fn offset_plane_is_at_its_offset() {
        let (w, h) = (40, 30);
        let a = map(w, h, |_, _| 1.0);
        let b = map(w, h, |_, _| 1.75);
        let m = full(w, h);
        assert!((hausdorff_mm(&a, &b, &m, &PLANE) - 0.75).abs() < 1e-6);
        assert!((height_rmse_mm(&a, &b, &m) - 0.75).abs() < 1e-6);
        assert!((max_vertical_error_mm(&a, &b, &m) - 0.75).abs() < 1e-6);
        assert_eq!(hausdorff_mm(&a, &a, &m, &PLANE), 0.0);
    }

    /// Two parallel tilted planes `d` apart vertically are `d / √(1 + s²)` apart inside;
    /// at the border where the perpendicular foot leaves the other surface, the nearest
    /// point is on its border edge, at distance `d` — so Hausdorff = d there.
    #[test]
    fn tilted_planes() {
        let (w, h) = (40, 30);
        let (s, d) = (0.5, 1.2);
        let a = map(w, h, |x, _| s * x + d);
        let b = map(w, h, |x, _| s * x);
        let m = full(w, h);
        let dist = one_sided_distances_mm(&a, &b, &m, &PLANE).unwrap();
        let perp = d / (1.0 + s * s).sqrt();
        // The foot moves by s·d/(1+s²) = 0.48 mm toward +x: far from the +x border (texel
        // 1 mm wide) the distance is the perpendicular one.
        for j in 0..h {
            for i in 0..w - 2 {
                assert!((f64::from(dist.get(i, j)) - perp).abs() < 1e-5, "{i} {j}");
            }
            assert!((f64::from(dist.get(w - 1, j)) - d).abs() < 1e-5);
        }
        assert!((hausdorff_mm(&a, &b, &m, &PLANE) - d).abs() < 1e-5);
        // Restricted to an interior mask, the border effect moves with the mask.
        let mut inner = GrayImage::new(w, h);
        for j in 5..25 {
            for i in 5..30 {
                inner.set(i, j, 255);
            }
        }
        let dist = one_sided_distances_mm(&a, &b, &inner, &PLANE).unwrap();
        assert!(dist.get(0, 0).is_nan());
        assert!((f64::from(dist.get(10, 10)) - perp).abs() < 1e-5);
        assert!((f64::from(dist.get(29, 10)) - d).abs() < 1e-5);
    }

    /// A bump: Hausdorff is at most the largest vertical error and, for a smooth bump
    /// wider than it is high, close to it; a steep step is much closer horizontally.
    #[test]
    fn hausdorff_is_bounded_by_the_vertical_error() {
        let (w, h) = (40, 30);
        let m = full(w, h);
        let flat = map(w, h, |_, _| 0.0);
        let bump = map(w, h, |x, y| 0.5 * (-(x * x + y * y) / 50.0).exp());
        let hd = hausdorff_mm(&flat, &bump, &m, &PLANE);
        let mv = max_vertical_error_mm(&flat, &bump, &m);
        assert!(hd <= mv + 1e-9 && hd > 0.9 * mv, "{hd} vs {mv}");
        // A 5 mm cliff one texel (1 mm) away from another: vertically 5 mm apart next to
        // the cliffs, but only 5/√26 mm from the other map's slanted triangles.
        let cliff = map(w, h, |x, _| if x > 0.0 { 5.0 } else { 0.0 });
        let moved = map(w, h, |x, _| if x > 1.0 { 5.0 } else { 0.0 });
        let hd = hausdorff_mm(&cliff, &moved, &m, &PLANE);
        assert!((hd - 5.0 / 26f64.sqrt()).abs() < 1e-5, "{hd}");
        assert_eq!(max_vertical_error_mm(&cliff, &moved, &m), 5.0);
    }

    #[test]
    fn iou_and_bad_sizes() {
        let mut a = GrayImage::new(4, 4);
        let mut b = GrayImage::new(4, 4);
        assert_eq!(iou(&a, &b), 1.0);
        for x in 0..4 {
            a.set(x, 0, 255);
            a.set(x, 1, 200);
            b.set(x, 1, 128);
            b.set(x, 2, 255);
        }
        assert!((iou(&a, &b) - 4.0 / 12.0).abs() < 1e-12);
        assert!(iou(&a, &GrayImage::new(3, 4)).is_nan());
        let f = FloatImage::new(4, 4);
        assert!(height_rmse_mm(&f, &FloatImage::new(4, 3), &a).is_nan());
        assert!(hausdorff_mm(&f, &f, &GrayImage::new(4, 4), &PLANE).is_nan());
    }
}
