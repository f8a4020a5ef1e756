//! Chi² tests of every sampling routine against its own pdf (`testing::chi2`, after
//! Mitsuba 3): GGX visible normals, the rough dielectric interface (`sample`,
//! `sample_reflection`, `sample_refraction`), Henyey–Greenstein and the basic model.
//! Roughnesses from 0.05 to 1, views from normal to 89°, both sides of the interface,
//! `eta` 1.5 and 1/1.5 including total internal reflection.

use super::basic::{BasicModel, BasicTexel};
use super::dielectric::RoughDielectric;
use super::fresnel::{reflect, refract};
use super::{ggx, hg};
use crate::math::{Sampler, V3};
use crate::testing::chi2::{Chi2Test, Domain};
use std::f64::consts::PI;

/// The direction at polar angle `theta_deg` from `+z`, azimuth `phi_deg`.
fn dir(theta_deg: f64, phi_deg: f64) -> V3<f64> {
    let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
    V3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
}

fn u3(s: &mut Sampler) -> [f64; 3] {
    [s.next_f64(), s.next_f64(), s.next_f64()]
}

const Z: V3<f64> = V3 {
    x: 0.0,
    y: 0.0,
    z: 1.0,
};

// ---------------------------------------------------------------------------------------
// GGX visible normals.

/// The grid for a VNDF: the upper hemisphere about `+z`, with rows crowded toward the
/// normal for small α.
fn vndf_domain(alpha: f64) -> Domain {
    let p = if alpha < 0.1 {
        3.0
    } else if alpha < 0.5 {
        2.0
    } else {
        1.0
    };
    Domain::new(Z).theta_max(PI / 2.0).power(p)
}

#[test]
fn chi2_ggx_visible_normals() {
    for &alpha in &[0.05, 0.3, 1.0] {
        for &view in &[0.0, 45.0, 85.0, 89.0] {
            let v = dir(view, 30.0);
            Chi2Test::new(
                format!("vndf alpha {alpha} view {view}°"),
                vndf_domain(alpha),
            )
            .run(
                |s| Some(ggx::sample_vndf(v, alpha, s.next_2d())),
                |m| ggx::pdf_vndf(v, m, alpha),
            )
            .assert_ok();
        }
    }
}

// ---------------------------------------------------------------------------------------
// The rough dielectric interface.

/// `a` mirrored about the macro-normal (the centre of the reflection lobe).
fn mirror(a: V3<f64>) -> V3<f64> {
    reflect(a, if a.z > 0.0 { Z } else { -Z })
}

/// The centre of the refraction lobe (`None` past the critical angle).
fn refracted(a: V3<f64>, eta: f64) -> Option<V3<f64>> {
    if a.z > 0.0 {
        refract(a, Z, eta)
    } else {
        refract(a, -Z, 1.0 / eta)
    }
}

#[test]
fn chi2_dielectric_sample() {
    // (eta, alpha, incidence θ from +z): front and back, entering and leaving the denser
    // medium, grazing, and past the critical angle (TIR: only reflection).
    let cases = [
        (1.5, 0.1, 30.0),
        (1.5, 0.5, 30.0),
        (1.5, 0.3, 150.0),
        (1.5, 0.3, 120.0),
        (1.0 / 1.5, 0.3, 60.0),
        (1.0 / 1.5, 0.1, 20.0),
        (1.5, 0.3, 87.0),
        (1.5, 0.5, 95.0),
        (1.0 / 1.5, 0.1, 91.0),
    ];
    for (k, &(eta, alpha, theta)) in cases.iter().enumerate() {
        let i = RoughDielectric::new(alpha, eta);
        let a = dir(theta, 10.0);
        // The whole sphere about the normal (the two lobes lie on either side of it).
        let domain = Domain::new(Z).resolution(60, 120);
        Chi2Test::new(
            format!("dielectric sample eta {eta:.3} alpha {alpha} θ {theta}°"),
            domain,
        )
        .seed(k as u64)
        .run(|s| i.sample(a, u3(s)).map(|x| x.dir), |b| i.pdf(a, b))
        .assert_ok();
    }
}

#[test]
fn chi2_dielectric_sample_reflection() {
    for (k, &(eta, alpha, theta)) in [(1.5, 0.05, 40.0), (1.5, 0.5, 88.0), (1.5, 0.2, 120.0)]
        .iter()
        .enumerate()
    {
        let i = RoughDielectric::new(alpha, eta);
        let a = dir(theta, -20.0);
        let domain = if alpha < 0.1 {
            Domain::new(mirror(a)).power(2.0)
        } else {
            Domain::new(Z)
        };
        Chi2Test::new(
            format!("dielectric reflection eta {eta} alpha {alpha} θ {theta}°"),
            domain,
        )
        .seed(10 + k as u64)
        .run(
            |s| i.sample_reflection(a, s.next_2d()).map(|x| x.0),
            |b| i.pdf_reflection(a, b),
        )
        .assert_ok();
    }
}

#[test]
fn chi2_dielectric_sample_refraction() {
    let cases = [
        (1.5, 0.05, 40.0),
        (1.5, 0.3, 150.0),
        (1.0 / 1.5, 0.5, 30.0),
        (1.5, 0.2, 85.0),
    ];
    for (k, &(eta, alpha, theta)) in cases.iter().enumerate() {
        let i = RoughDielectric::new(alpha, eta);
        let a = dir(theta, 70.0);
        let domain = match refracted(a, eta) {
            Some(t) if alpha < 0.1 => Domain::new(t).power(2.0),
            _ => Domain::new(Z),
        };
        Chi2Test::new(
            format!("dielectric refraction eta {eta:.3} alpha {alpha} θ {theta}°"),
            domain,
        )
        .seed(20 + k as u64)
        .run(
            |s| i.sample_refraction(a, s.next_2d()).map(|x| x.0),
            |b| i.pdf_refraction(a, b),
        )
        .assert_ok();
    }
}

// ---------------------------------------------------------------------------------------
// Henyey–Greenstein.

#[test]
fn chi2_henyey_greenstein() {
    let d = V3::new(0.3, -0.5, 0.8).normalize();
    for (k, &g) in [-0.7, 0.0, 0.5, 0.95].iter().enumerate() {
        let axis = if g < 0.0 { -d } else { d };
        let domain = Domain::new(axis).power(if g > 0.9 { 2.0 } else { 1.0 });
        Chi2Test::new(format!("hg g {g}"), domain)
            .seed(30 + k as u64)
            .run(
                |s| Some(hg::sample(d, g, s.next_2d())),
                |w| hg::eval(d.dot(w), g),
            )
            .assert_ok();
    }
}

// ---------------------------------------------------------------------------------------
// The basic model.

#[test]
fn chi2_basic_model() {
    let texel = BasicTexel {
        diffuse_front: [0.2, 0.5, 0.3],
        diffuse_back: [0.6, 0.4, 0.3],
        transmission: [0.3, 0.2, 0.1],
    };
    let black = BasicTexel {
        diffuse_front: [0.0; 3],
        diffuse_back: [0.0; 3],
        transmission: [0.0; 3],
    };
    let clear = BasicTexel {
        diffuse_front: [0.0; 3],
        diffuse_back: [0.0; 3],
        transmission: [0.5; 3],
    };
    // (model globals, texel, incidence θ): mixed lobes front and back, grazing on a
    // nearly smooth side, specular only (front and back), transmission only. In a mixed
    // texel only E_spec ≈ 5 % of the samples are specular, so the specular lobe's shape
    // is tested by the black texels.
    let cases = [
        ((0.3, 0.6, 1.5), texel, 30.0),
        ((0.05, 0.6, 1.5), texel, 85.0),
        ((0.3, 0.6, 1.4), texel, 140.0),
        ((0.1, 0.6, 1.5), black, 30.0),
        ((0.1, 0.3, 1.5), black, 140.0),
        ((0.3, 0.6, 1.0), clear, 60.0),
    ];
    for (k, &((af, ab, ior), t, theta)) in cases.iter().enumerate() {
        let m = BasicModel::new(af, ab, ior).expect("valid");
        let wi = dir(theta, 45.0);
        let domain = Domain::new(Z).resolution(60, 120);
        Chi2Test::new(format!("basic {af} {ab} {ior} θ {theta}°"), domain)
            .seed(40 + k as u64)
            .run(
                |s| m.sample(&t, wi, u3(s)).map(|x| x.wo),
                |wo| m.pdf(&t, wi, wo),
            )
            .assert_ok();
    }
}
