//! The rough dielectric interface (Walter et al. 2007): GGX reflection and refraction with
//! the generalised half vector, exact Fresnel, total internal reflection.
//!
//! The boundary lies in the local `z = 0` plane between the upper medium (`+z`, index 1)
//! and the lower medium (index `eta`, relative). Directions point away from the boundary.
//!
//! **Symmetric form.** Walter's BTDF carries a factor `n_o²` of the outgoing side, so it is
//! not symmetric. [`RoughDielectric::eval`] returns the symmetric kernel
//! `f̃ = f_Walter · n_i / n_o`, for which `f̃(a, b) = f̃(b, a)`. Along any light path that
//! starts and ends in the same medium (the layered model has air on both outer sides) the
//! factors `n_o / n_i` telescope to 1, so the composite BSDF is the same with either form
//! (`model.md`: "any consistent convention yields the same composite BSDF"), and with the
//! symmetric form it does not matter which way a path is traced.

use super::fresnel::{dielectric as fresnel, reflect, refract};
use super::ggx;
use crate::math::{Real, V3};

/// A rough dielectric boundary: GGX `alpha` and relative index `eta = n_lower / n_upper`.
#[derive(Clone, Copy, Debug)]
pub struct RoughDielectric<T> {
    pub alpha: T,
    pub eta: T,
}

/// Which way a sampled direction left the boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lobe {
    Reflection,
    Refraction,
}

/// A sampled direction and its weight `f̃ |b.z| / pdf`.
#[derive(Clone, Copy, Debug)]
pub struct InterfaceSample {
    pub dir: V3<f64>,
    pub weight: f64,
    pub pdf: f64,
    pub lobe: Lobe,
}

impl<T: Real> RoughDielectric<T> {
    pub fn new(alpha: T, eta: T) -> Self {
        Self { alpha, eta }
    }

    /// The indices of the media of `a`'s side and the other side.
    fn indices(&self, a_z: f64) -> (T, T) {
        if a_z > 0.0 {
            (T::cst(1.0), self.eta)
        } else {
            (self.eta, T::cst(1.0))
        }
    }

    /// The symmetric kernel `f̃(a, b)` in 1/sr (reflection when `a.z` and `b.z` share a
    /// sign, refraction otherwise).
    pub fn eval(&self, a: V3<T>, b: V3<T>) -> T {
        let (az, bz) = (a.z.val(), b.z.val());
        if az == 0.0 || bz == 0.0 {
            return T::cst(0.0);
        }
        let (n_a, n_b) = self.indices(az);
        if az * bz > 0.0 {
            let mut h = (a + b).normalize();
            if h.z.val() < 0.0 {
                h = -h;
            }
            let f = fresnel(a.dot(h).abs(), n_b / n_a);
            let dg = ggx::d(h, self.alpha) * ggx::g1(a, h, self.alpha) * ggx::g1(b, h, self.alpha);
            f * dg / (a.z.abs() * b.z.abs() * 4.0)
        } else {
            let hs = -(a * n_a + b * n_b);
            if hs.length().val() < 1e-12 {
                return T::cst(0.0);
            }
            let mut h = hs.normalize();
            if h.z.val() < 0.0 {
                h = -h;
            }
            let (ah, bh) = (a.dot(h), b.dot(h));
            let g = ggx::g1(a, h, self.alpha) * ggx::g1(b, h, self.alpha);
            if g.val() == 0.0 {
                return T::cst(0.0);
            }
            let f = fresnel(ah.abs(), n_b / n_a);
            let denom = ah * n_a + bh * n_b;
            (ah * bh).abs() / (a.z * b.z).abs()
                * (T::cst(1.0) - f)
                * ggx::d(h, self.alpha)
                * g
                * n_a
                * n_b
                / (denom * denom)
        }
    }
}

impl RoughDielectric<f64> {
    /// `a` mirrored into the upper hemisphere, with the indices of its side and the other.
    fn oriented(&self, a: V3<f64>) -> (V3<f64>, f64, f64, bool) {
        let flip = a.z < 0.0;
        let (n_a, n_b) = self.indices(a.z);
        (if flip { a.flip_z() } else { a }, n_a, n_b, flip)
    }

    /// Sample `b` from `a`: a visible micro-normal, then reflection with probability
    /// `F(a·m)` or refraction. `None` when the sample leaves the valid hemisphere (the
    /// estimator's contribution is then 0).
    pub fn sample(&self, a: V3<f64>, u: [f64; 3]) -> Option<InterfaceSample> {
        let (ao, n_a, n_b, flip) = self.oriented(a);
        if ao.z <= 0.0 {
            return None;
        }
        let m = ggx::sample_vndf(ao, self.alpha, [u[0], u[1]]);
        let f = fresnel(ao.dot(m), n_b / n_a);
        let (bo, weight, lobe) = if u[2] < f {
            let b = reflect(ao, m);
            if b.z <= 0.0 {
                return None;
            }
            (b, ggx::g1(b, m, self.alpha), Lobe::Reflection)
        } else {
            let b = refract(ao, m, n_b / n_a)?;
            if b.z >= 0.0 {
                return None;
            }
            (b, n_a / n_b * ggx::g1(b, m, self.alpha), Lobe::Refraction)
        };
        let dir = if flip { bo.flip_z() } else { bo };
        Some(InterfaceSample {
            dir,
            weight,
            pdf: self.pdf(a, dir),
            lobe,
        })
    }

    /// The density (per solid angle of `b`) of [`Self::sample`].
    pub fn pdf(&self, a: V3<f64>, b: V3<f64>) -> f64 {
        if a.z * b.z > 0.0 {
            match self.reflection_half(a, b) {
                Some(h) => fresnel(a.dot(h).abs(), self.rel_eta(a.z)) * self.pdf_reflection(a, b),
                None => 0.0,
            }
        } else {
            match self.refraction_half(a, b) {
                Some(h) => {
                    (1.0 - fresnel(a.dot(h).abs(), self.rel_eta(a.z))) * self.pdf_refraction(a, b)
                }
                None => 0.0,
            }
        }
    }

    fn rel_eta(&self, a_z: f64) -> f64 {
        let (n_a, n_b) = self.indices(a_z);
        n_b / n_a
    }

    fn reflection_half(&self, a: V3<f64>, b: V3<f64>) -> Option<V3<f64>> {
        let h = (a + b).normalize();
        let h = if h.z < 0.0 { -h } else { h };
        (h.z > 0.0 && h.x.is_finite()).then_some(h)
    }

    fn refraction_half(&self, a: V3<f64>, b: V3<f64>) -> Option<V3<f64>> {
        let (n_a, n_b) = self.indices(a.z);
        let hs = -(a * n_a + b * n_b);
        if hs.length() < 1e-12 {
            return None;
        }
        let h = hs.normalize();
        Some(if h.z < 0.0 { -h } else { h })
    }

    /// Sample reflection only (every sample reflects): weight `F(a·m) G1(b, m)`.
    pub fn sample_reflection(&self, a: V3<f64>, u: [f64; 2]) -> Option<(V3<f64>, f64)> {
        let (ao, n_a, n_b, flip) = self.oriented(a);
        if ao.z <= 0.0 {
            return None;
        }
        let m = ggx::sample_vndf(ao, self.alpha, u);
        let b = reflect(ao, m);
        if b.z <= 0.0 {
            return None;
        }
        let w = fresnel(ao.dot(m), n_b / n_a) * ggx::g1(b, m, self.alpha);
        Some((if flip { b.flip_z() } else { b }, w))
    }

    /// The density of [`Self::sample_reflection`]: `D_a(h) / (4 |a·h|)`.
    pub fn pdf_reflection(&self, a: V3<f64>, b: V3<f64>) -> f64 {
        if a.z * b.z <= 0.0 {
            return 0.0;
        }
        let (ao, bo) = orient(a, b);
        let h = (ao + bo).normalize();
        if h.z.is_nan() || h.z <= 0.0 {
            return 0.0;
        }
        ggx::pdf_vndf(ao, h, self.alpha) / (4.0 * ao.dot(h))
    }

    /// Sample refraction only: weight `(n_a / n_b) (1 − F(a·m)) G1(b, m)`; `None` on total
    /// internal reflection.
    pub fn sample_refraction(&self, a: V3<f64>, u: [f64; 2]) -> Option<(V3<f64>, f64)> {
        let (ao, n_a, n_b, flip) = self.oriented(a);
        if ao.z <= 0.0 {
            return None;
        }
        let m = ggx::sample_vndf(ao, self.alpha, u);
        let b = refract(ao, m, n_b / n_a)?;
        if b.z >= 0.0 {
            return None;
        }
        let w = n_a / n_b * (1.0 - fresnel(ao.dot(m), n_b / n_a)) * ggx::g1(b, m, self.alpha);
        Some((if flip { b.flip_z() } else { b }, w))
    }

    /// The density of [`Self::sample_refraction`]:
    /// `D_a(h) · n_b² |b·h| / (n_a a·h + n_b b·h)²`.
    pub fn pdf_refraction(&self, a: V3<f64>, b: V3<f64>) -> f64 {
        if a.z * b.z >= 0.0 {
            return 0.0;
        }
        let (n_a, n_b) = self.indices(a.z);
        let (ao, bo) = orient(a, b);
        let hs = -(ao * n_a + bo * n_b);
        if hs.length() < 1e-12 {
            return 0.0;
        }
        let h = hs.normalize();
        let h = if h.z < 0.0 { -h } else { h };
        let (ah, bh) = (ao.dot(h), bo.dot(h));
        if ah <= 0.0 || bh >= 0.0 {
            return 0.0;
        }
        let denom = n_a * ah + n_b * bh;
        ggx::pdf_vndf(ao, h, self.alpha) * n_b * n_b * bh.abs() / (denom * denom)
    }
}

/// `a` and `b` mirrored together so that `a` is in the upper hemisphere: the lower side
/// of the boundary seen as an upper side (GGX is isotropic and symmetric).
fn orient(a: V3<f64>, b: V3<f64>) -> (V3<f64>, V3<f64>) {
    if a.z < 0.0 {
        (a.flip_z(), b.flip_z())
    } else {
        (a, b)
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Sampler;

    fn dir(theta_deg: f64, phi_deg: f64) -> V3<f64> {
        let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
        V3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
    }

    #[test]
    fn eval_is_symmetric() {
        let i = RoughDielectric::new(0.3, 1.45);
        for &(a, b) in &[
            (dir(30.0, 0.0), dir(50.0, 120.0)),
            (dir(30.0, 0.0), dir(160.0, 200.0)),
            (dir(170.0, 10.0), dir(120.0, 40.0)),
            (dir(150.0, 10.0), dir(20.0, 250.0)),
        ] {
            let (x, y) = (i.eval(a, b), i.eval(b, a));
            assert!(x > 0.0 && (x - y).abs() <= 1e-12 * x, "{x} vs {y}");
        }
    }

    #[test]
    fn sample_weight_matches_eval_over_pdf() {
        let mut s = Sampler::new(1, 0);
        for (i, a) in [1.5, 1.0 / 1.45].iter().flat_map(|&eta| {
            [dir(40.0, 30.0), dir(150.0, 200.0), dir(85.0, 0.0)]
                .map(|a| (RoughDielectric::new(0.4, eta), a))
        }) {
            for _ in 0..200 {
                let u = [s.next_f64(), s.next_f64(), s.next_f64()];
                if let Some(smp) = i.sample(a, u) {
                    assert!(smp.pdf > 0.0 && smp.pdf.is_finite());
                    let want = i.eval(a, smp.dir) * smp.dir.z.abs() / smp.pdf;
                    assert!(
                        (smp.weight - want).abs() <= 1e-9 * want.max(1e-9),
                        "{:?}: {} vs {}",
                        smp.lobe,
                        smp.weight,
                        want
                    );
                }
                let u2 = [u[0], u[1]];
                if let Some((b, w)) = i.sample_refraction(a, u2) {
                    assert!(i.pdf_refraction(a, b) > 0.0 && i.pdf_refraction(a, b).is_finite());
                    let want = i.eval(a, b) * b.z.abs() / i.pdf_refraction(a, b);
                    assert!((w - want).abs() <= 1e-9 * want.max(1e-9));
                }
                if let Some((b, w)) = i.sample_reflection(a, u2) {
                    assert!(i.pdf_reflection(a, b) > 0.0 && i.pdf_reflection(a, b).is_finite());
                    let want = i.eval(a, b) * b.z.abs() / i.pdf_reflection(a, b);
                    assert!((w - want).abs() <= 1e-9 * want.max(1e-9));
                }
            }
        }
    }
}
