//! Exact unpolarised Fresnel reflectance of a dielectric boundary, and the reflection and
//! refraction of directions about a micro-normal.

use crate::math::{Real, V3};

/// Fresnel reflectance for light arriving with `cos_i = |cos θ_i|` on a boundary of
/// relative index `eta = n_t / n_i` (the far side over the near side). Total internal
/// reflection (`eta < 1` past the critical angle) gives 1.
pub fn dielectric<T: Real>(cos_i: T, eta: T) -> T {
    let ci = cos_i.abs().min(T::cst(1.0));
    let s2t = (T::cst(1.0) - ci * ci) / (eta * eta);
    if s2t.val() >= 1.0 {
        return T::cst(1.0);
    }
    let ct = (T::cst(1.0) - s2t).sqrt();
    let rs = (ci - eta * ct) / (ci + eta * ct);
    let rp = (eta * ci - ct) / (eta * ci + ct);
    (rs * rs + rp * rp) * 0.5
}

/// `F0 = ((η − 1)/(η + 1))²`, the normal-incidence reflectance.
pub fn f0<T: Real>(eta: T) -> T {
    ((eta - 1.0) / (eta + 1.0)).sqr()
}

/// Mirror `v` about the normal `m`: `2 (v·m) m − v`.
pub fn reflect<T: Real>(v: V3<T>, m: V3<T>) -> V3<T> {
    m * (v.dot(m) * 2.0) - v
}

/// Refract `v` (pointing away from the boundary on its own side) through the micro-normal
/// `m` (on `v`'s side: `v·m > 0`) into a medium of relative index `eta = n_t / n_i`.
/// The result points away from the boundary on the far side; `None` on total internal
/// reflection.
pub fn refract(v: V3<f64>, m: V3<f64>, eta: f64) -> Option<V3<f64>> {
    let c = v.dot(m);
    let s2t = (1.0 - c * c).max(0.0) / (eta * eta);
    if s2t >= 1.0 {
        return None;
    }
    let ct = (1.0 - s2t).sqrt();
    Some((m * (c / eta - ct) - v * (1.0 / eta)).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        // Normal incidence equals F0; glass at 45°; TIR past the critical angle.
        assert!((dielectric(1.0, 1.5) - 0.04).abs() < 1e-12);
        assert!((dielectric(45f64.to_radians().cos(), 1.5) - 0.050_239_911).abs() < 1e-6);
        assert_eq!(dielectric(0.3, 1.0 / 1.5), 1.0);
        assert!(dielectric(0.9, 1.0).abs() < 1e-15);
        // Reciprocity of transmission: F from inside at the refracted angle equals F outside.
        let (ci, eta) = (0.6f64, 1.4);
        let st = (1.0 - ci * ci).sqrt() / eta;
        let ct = (1.0 - st * st).sqrt();
        assert!((dielectric(ci, eta) - dielectric(ct, 1.0 / eta)).abs() < 1e-12);
    }

    #[test]
    fn refraction_obeys_snell() {
        let v = V3::new(0.6, 0.0, 0.8);
        let m = V3::new(0.0, 0.0, 1.0);
        let t = refract(v, m, 1.5).expect("no TIR entering glass");
        assert!(t.z < 0.0);
        assert!((t.x.abs() * 1.5 - 0.6).abs() < 1e-12, "sinθt·η = sinθi");
        assert!(refract(v, m, 1.0 / 1.5).is_none() == (0.6 * 1.5 > 1.0));
    }
}
