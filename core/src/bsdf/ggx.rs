//! The GGX (Trowbridge–Reitz) microfacet distribution with separable Smith masking
//! (Walter et al. 2007), and sampling of its visible normals (Heitz 2018).
//!
//! `alpha` is Walter's α — not a perceptual roughness; nothing is squared (`model.md`).
//! All directions are in a local frame whose `+z` is the macro-surface normal.

use crate::math::{Real, V3};
use std::f64::consts::PI;

/// `D(m)`: the density of micro-normals `m` (unit, `m.z > 0`) per unit projected area
/// and solid angle, `∫ D(m) m.z dm = 1`.
pub fn d<T: Real>(m: V3<T>, alpha: T) -> T {
    if m.z.val() <= 0.0 {
        return T::cst(0.0);
    }
    let a2 = alpha * alpha;
    let c2 = m.z * m.z;
    let denom = c2 * (a2 - 1.0) + 1.0;
    a2 / (denom * denom * PI)
}

/// Smith's `Λ(v)` for GGX: `(−1 + √(1 + α² tan²θ_v)) / 2`.
pub fn lambda<T: Real>(v: V3<T>, alpha: T) -> T {
    let c2 = v.z * v.z;
    if c2.val() <= 0.0 {
        return T::cst(f64::INFINITY);
    }
    let s2 = (T::cst(1.0) - c2).max(T::cst(0.0));
    let t2 = s2 / c2;
    ((T::cst(1.0) + alpha * alpha * t2).sqrt() - 1.0) * 0.5
}

/// Smith masking `G1(v, m) = χ⁺((v·m)/(v·n)) / (1 + Λ(v))`, for `v` on either side.
pub fn g1<T: Real>(v: V3<T>, m: V3<T>, alpha: T) -> T {
    if v.dot(m).val() * v.z.val() <= 0.0 {
        return T::cst(0.0);
    }
    (T::cst(1.0) + lambda(v, alpha)).recip()
}

/// Sample a visible normal for the view `v` (`v.z > 0`), with density
/// `D_v(m) = G1(v, m) max(0, v·m) D(m) / v.z` (Heitz 2018, "Sampling the GGX
/// distribution of visible normals").
pub fn sample_vndf(v: V3<f64>, alpha: f64, u: [f64; 2]) -> V3<f64> {
    // Stretch the view to the configuration of a unit-roughness hemisphere.
    let vh = V3::new(alpha * v.x, alpha * v.y, v.z).normalize();
    let len2 = vh.x * vh.x + vh.y * vh.y;
    let t1 = if len2 > 0.0 {
        V3::new(-vh.y, vh.x, 0.0) * (1.0 / len2.sqrt())
    } else {
        V3::new(1.0, 0.0, 0.0)
    };
    let t2 = vh.cross(t1);
    // A uniform point on the projected disc, warped to the visible half.
    let r = u[0].sqrt();
    let phi = 2.0 * PI * u[1];
    let p1 = r * phi.cos();
    let mut p2 = r * phi.sin();
    let s = 0.5 * (1.0 + vh.z);
    p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * p2;
    let p3 = (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt();
    let nh = t1 * p1 + t2 * p2 + vh * p3;
    // Unstretch.
    V3::new(alpha * nh.x, alpha * nh.y, nh.z.max(1e-12)).normalize()
}

/// The density of [`sample_vndf`] (per solid angle of `m`).
pub fn pdf_vndf(v: V3<f64>, m: V3<f64>, alpha: f64) -> f64 {
    if v.z <= 0.0 {
        return 0.0;
    }
    let vm = v.dot(m);
    if vm <= 0.0 {
        return 0.0;
    }
    g1(v, m, alpha) * vm * d(m, alpha) / v.z
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn d_is_normalised_in_projected_area() {
        // ∫ D(m) cosθ dω = 1, by midpoint quadrature over θ (φ is symmetric).
        for &alpha in &[0.05, 0.3, 1.0] {
            let n = 200_000;
            let mut sum = 0.0;
            for k in 0..n {
                // Substitute t = tan²θ / α² spread over [0, ∞) via θ on a fine grid.
                let theta = (k as f64 + 0.5) / n as f64 * PI / 2.0;
                let m = V3::new(theta.sin(), 0.0, theta.cos());
                sum += d(m, alpha) * theta.cos() * theta.sin() * 2.0 * PI * (PI / 2.0 / n as f64);
            }
            assert!((sum - 1.0).abs() < 2e-3, "alpha {alpha}: {sum}");
        }
    }
}
