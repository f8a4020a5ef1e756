//! The Henyey–Greenstein phase function (`model.md`):
//! `p(cosθ) = (1 − g²) / (4π (1 + g² − 2g cosθ)^{3/2})`, θ between the propagation
//! directions before and after scattering; `g > 0` scatters forward.

use crate::math::{Real, V3};
use std::f64::consts::PI;

/// The phase function's value (per steradian) for the cosine between the propagation
/// directions before and after scattering.
pub fn eval<T: Real>(cos_theta: T, g: T) -> T {
    let denom = T::cst(1.0) + g * g - g * cos_theta * 2.0;
    (T::cst(1.0) - g * g) / (denom * denom.sqrt() * (4.0 * PI))
}

/// Sample the propagation direction after scattering, given the one before (`dir`, unit).
/// Its density is `eval(dir·result, g)`.
pub fn sample(dir: V3<f64>, g: f64, u: [f64; 2]) -> V3<f64> {
    let cos_theta = if g.abs() < 1e-3 {
        1.0 - 2.0 * u[0]
    } else {
        let s = (1.0 - g * g) / (1.0 - g + 2.0 * g * u[0]);
        ((1.0 + g * g - s * s) / (2.0 * g)).clamp(-1.0, 1.0)
    };
    let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
    let phi = 2.0 * PI * u[1];
    let (t, b) = dir.basis();
    (t * (sin_theta * phi.cos()) + b * (sin_theta * phi.sin()) + dir * cos_theta).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_with_mean_cosine_g() {
        for &g in &[-0.7, 0.0, 0.3, 0.9] {
            let n = 100_000;
            let (mut norm, mut mean) = (0.0, 0.0);
            for k in 0..n {
                let c = -1.0 + 2.0 * (k as f64 + 0.5) / n as f64;
                let p = eval(c, g) * 2.0 * PI * (2.0 / n as f64);
                norm += p;
                mean += p * c;
            }
            assert!((norm - 1.0).abs() < 1e-4, "g {g}: {norm}");
            assert!((mean - g).abs() < 1e-4, "g {g}: {mean}");
        }
    }
}
