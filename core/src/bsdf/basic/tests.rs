//! Tests of the basic model: tables against brute force, energy, Turquin's compensation,
//! reciprocity where `model.md` implies it, derivatives, and the sampler's weights.
//! (The sampler's chi² test is in `bsdf::chi2_tests`; the worked examples of `model.md`
//! in `core/tests/basic_examples.rs`.)

use super::*;
use crate::math::Sampler;

// ---------------------------------------------------------------------------------------
// An independent reference: GGX written again from Walter et al. 2007 (Eq. 33–34, in
// tangent form), integrated by brute force on a dense (θ, φ) midpoint grid.

fn ggx_d(cos_h: f64, alpha: f64) -> f64 {
    if cos_h <= 0.0 {
        return 0.0;
    }
    let c2 = cos_h * cos_h;
    let t2 = (1.0 - c2) / c2;
    let a2 = alpha * alpha;
    a2 / (PI * c2 * c2 * (a2 + t2).powi(2))
}

fn ggx_g1(cos_v: f64, cos_vh: f64, alpha: f64) -> f64 {
    if cos_v <= 0.0 || cos_vh <= 0.0 {
        return 0.0;
    }
    let t2 = (1.0 - cos_v * cos_v) / (cos_v * cos_v);
    2.0 / (1.0 + (1.0 + alpha * alpha * t2).sqrt())
}

fn dir(theta: f64, phi: f64) -> V3<f64> {
    V3::new(
        theta.sin() * phi.cos(),
        theta.sin() * phi.sin(),
        theta.cos(),
    )
}

/// `∫ f(wo) wo.z dwo` over the upper hemisphere, midpoint rule in (θ, φ) with
/// `φ ∈ [0, π]` doubled (every integrand here is even in `wo.y`).
fn hemisphere(n_theta: usize, n_phi: usize, f: impl Fn(V3<f64>) -> f64) -> f64 {
    let (dt, dp) = (0.5 * PI / n_theta as f64, PI / n_phi as f64);
    let mut sum = 0.0;
    for i in 0..n_theta {
        let t = (i as f64 + 0.5) * dt;
        let mut row = 0.0;
        for j in 0..n_phi {
            row += f(dir(t, (j as f64 + 0.5) * dp));
        }
        sum += row * t.cos() * t.sin();
    }
    2.0 * sum * dt * dp
}

/// [`hemisphere`] for an RGB integrand.
fn hemisphere3(n_theta: usize, n_phi: usize, f: impl Fn(V3<f64>) -> [f64; 3]) -> [f64; 3] {
    let (dt, dp) = (0.5 * PI / n_theta as f64, PI / n_phi as f64);
    let mut sum = [0.0; 3];
    for i in 0..n_theta {
        let t = (i as f64 + 0.5) * dt;
        let w = t.cos() * t.sin() * 2.0 * dt * dp;
        for j in 0..n_phi {
            let v = f(dir(t, (j as f64 + 0.5) * dp));
            for c in 0..3 {
                sum[c] += v[c] * w;
            }
        }
    }
    sum
}

/// The single-scattering GGX BRDF with `F ≡ 1`, independent formulas.
fn f_ss_white(wi: V3<f64>, wo: V3<f64>, alpha: f64) -> f64 {
    if wi.z <= 0.0 || wo.z <= 0.0 {
        return 0.0;
    }
    let h = (wi + wo).normalize();
    let ih = wi.dot(h);
    ggx_d(h.z, alpha) * ggx_g1(wi.z, ih, alpha) * ggx_g1(wo.z, ih, alpha) / (4.0 * wi.z * wo.z)
}

fn wi_at(mu: f64) -> V3<f64> {
    V3::new((1.0 - mu * mu).sqrt(), 0.0, mu)
}

/// A grid fine enough for the midpoint rule on a lobe of width ~α.
fn grid_for(alpha: f64) -> (usize, usize) {
    let n = ((40.0 / alpha) as usize).clamp(300, 900);
    (n, 2 * n)
}

#[test]
fn e_ss_matches_brute_force_quadrature() {
    // Off-node directions, small to large roughness, grazing to normal.
    for &alpha in &[0.05, 0.15, 0.5, 1.0, 2.0] {
        let m = BasicModel::new(alpha, 0.3, 1.5).expect("valid");
        let (nt, np) = grid_for(alpha);
        for &mu in &[0.04, 0.23, 0.61, 0.97] {
            let wi = wi_at(mu);
            let brute = hemisphere(nt, np, |wo| f_ss_white(wi, wo, alpha));
            let table = m.e_ss(Side::Front, mu);
            // Table: quadrature ≲ 6e-5, interpolation ≲ 2e-4 (relative); the midpoint
            // grid adds ≲ 1e-4.
            assert!(
                (table - brute).abs() <= 4e-4 * brute,
                "alpha {alpha} mu {mu}: table {table} brute {brute}"
            );
        }
    }
}

#[test]
fn back_side_tables_use_roughness_back() {
    let m = BasicModel::new(0.1, 0.8, 1.4).expect("valid");
    let front = BasicModel::new(0.8, 0.1, 1.4).expect("valid");
    for &mu in &[0.1, 0.5, 0.9] {
        assert_eq!(m.e_ss(Side::Back, mu), front.e_ss(Side::Front, mu));
        assert_eq!(m.e_spec(Side::Back, mu), front.e_spec(Side::Front, mu));
        assert!(m.e_ss(Side::Back, mu) < m.e_ss(Side::Front, mu));
    }
}

#[test]
fn albedo_matches_brute_force_integral_of_eval() {
    // R = ∫_refl F |wo.z| and T = ∫_trans F |wo.z| of `eval` (which interpolates E_ss at
    // μo) against `albedo` (which interpolates the E_spec table): two quadratures of the
    // same definition.
    let texel = BasicTexel {
        diffuse_front: [0.2, 0.5, 0.9],
        diffuse_back: [0.6, 0.1, 0.3],
        transmission: [0.3, 0.25, 0.05],
    };
    for &(af, ab, ior) in &[(0.07, 0.6, 1.5), (0.3, 1.2, 1.33), (1.0, 0.2, 2.2)] {
        let m = BasicModel::new(af, ab, ior).expect("valid");
        for &(mu, side) in &[(0.93, Side::Front), (0.35, Side::Front), (0.1, Side::Back)] {
            let (alpha, flip) = match side {
                Side::Front => (af, 1.0),
                Side::Back => (ab, -1.0),
            };
            let wi = wi_at(mu);
            let wi = V3::new(wi.x, wi.y, flip * wi.z);
            let (nt, np) = grid_for(alpha);
            let (r, t) = m.albedo(&texel, wi);
            let refl = hemisphere3(nt, np, |wo| {
                m.eval(&texel, wi, V3::new(wo.x, wo.y, flip * wo.z))
            });
            let trans = hemisphere3(200, 100, |wo| {
                m.eval(&texel, wi, V3::new(wo.x, wo.y, -flip * wo.z))
            });
            for c in 0..3 {
                assert!(
                    (r[c] - refl[c]).abs() <= 3e-4 * refl[c],
                    "{af} {ab} {ior} {mu}: R {} vs {}",
                    r[c],
                    refl[c]
                );
                assert!(
                    (t[c] - trans[c]).abs() <= 2e-5 * trans[c],
                    "T {} vs {}",
                    t[c],
                    trans[c]
                );
            }
            // And E_spec itself: the specular lobe alone.
            let spec = hemisphere(nt, np, |wo| {
                m.eval_specular(wi, V3::new(wo.x, wo.y, flip * wo.z))
            });
            let e = m.e_spec(side, mu);
            assert!(
                (e - spec).abs() <= 3e-4 * spec + 1e-7,
                "E_spec {e} vs {spec}"
            );
        }
    }
}

#[test]
fn turquin_compensation_restores_a_white_lobe_in_the_furnace() {
    // Turquin 2019 divides the F ≡ 1 lobe by E_ss(μo) of the view direction wo. In a
    // white furnace (uniform unit radiance from every wi) the camera sees
    // L(wo) = ∫ f_ss(wi, wo) / E_ss(μo) |wi.z| dwi = E_ss(μo) / E_ss(μo) = 1 (f_ss is
    // reciprocal): compensation makes the white lobe lossless, whatever α. The integral
    // is a brute-force one of the independent f_ss; what is checked is the model's
    // E_ss table, so the tolerance is the table's accuracy plus the grid's (≤ 5e-4),
    // while the uncompensated lobe loses up to 92 % here (α = 2).
    for &alpha in &[0.05, 0.3, 0.7, 1.0, 2.0] {
        let m = BasicModel::new(alpha, alpha, 1.5).expect("valid");
        let (nt, np) = grid_for(alpha);
        let mut worst_uncompensated = 0.0f64;
        for &mu_o in &[0.08, 0.4, 0.75, 1.0] {
            let wo = wi_at(mu_o);
            let single = hemisphere(nt, np, |wi| f_ss_white(wi, wo, alpha));
            let compensated = single / m.e_ss(Side::Front, mu_o);
            assert!(
                (compensated - 1.0).abs() <= 5e-4,
                "alpha {alpha} mu_o {mu_o}: {compensated}"
            );
            worst_uncompensated = worst_uncompensated.max(1.0 - single);
        }
        assert!(worst_uncompensated > 20.0 * 5e-4 || alpha < 0.1);
    }
}

#[test]
fn white_lobe_reflectance_over_outgoing_directions_is_not_one() {
    // model.md's E_spec integrates over wo with wi fixed, while the compensation factor
    // depends on μo: there the white compensated lobe is not lossless (it can even exceed
    // 1 at grazing incidence for rough surfaces). This documents that property of the
    // definition (the worked examples confirm the definition itself): at α = 1 the
    // directional reflectance of the white lobe is about 1.55 at μi = 0.05 and 0.81 at
    // μi = 1, against E_ss = 0.58 and 0.31 uncompensated.
    let alpha = 1.0;
    let m = BasicModel::new(alpha, alpha, 1.5).expect("valid");
    let (nt, np) = grid_for(alpha);
    let white = |mu: f64| {
        let wi = wi_at(mu);
        hemisphere(nt, np, |wo| {
            f_ss_white(wi, wo, alpha) / m.e_ss(Side::Front, wo.z)
        })
    };
    let (grazing, normal) = (white(0.05), white(1.0));
    assert!((grazing - 1.552).abs() < 0.01, "{grazing}");
    assert!((normal - 0.8147).abs() < 0.01, "{normal}");
}

#[test]
fn energy_is_bounded_over_random_parameters() {
    // R + T = E_spec + w (diffuse_s + transmission) ≤ 1 whenever diffuse_s + transmission
    // ≤ 1 per channel, which needs 0 ≤ E_spec ≤ 1 across the accepted parameter range.
    let mut s = Sampler::new(11, 0);
    let mut worst = 0.0f64;
    for _ in 0..60 {
        let lerp = |a: f64, b: f64, u: f64| a + (b - a) * u;
        let af = MIN_ROUGHNESS * (MAX_ROUGHNESS / MIN_ROUGHNESS).powf(s.next_f64());
        let ab = lerp(MIN_ROUGHNESS, MAX_ROUGHNESS, s.next_f64());
        let ior = lerp(1.0, MAX_IOR, s.next_f64());
        let m = BasicModel::new(af, ab, ior).expect("valid");
        let mut texel = BasicTexel {
            diffuse_front: [0.0; 3],
            diffuse_back: [0.0; 3],
            transmission: [0.0; 3],
        };
        for c in 0..3 {
            let t = s.next_f64();
            texel.transmission[c] = t;
            texel.diffuse_front[c] = (1.0 - t) * s.next_f64().sqrt();
            texel.diffuse_back[c] = 1.0 - t;
        }
        for _ in 0..20 {
            let wi = dir((s.next_f64() * 2.0 - 1.0).acos(), 2.0 * PI * s.next_f64());
            let (r, t) = m.albedo(&texel, wi);
            for c in 0..3 {
                assert!(r[c] >= 0.0 && t[c] >= 0.0);
                assert!(r[c] + t[c] <= 1.0 + 1e-12, "R {} T {}", r[c], t[c]);
                worst = worst.max(r[c] + t[c]);
            }
            let e = m.e_spec(Side::Front, wi.z);
            assert!((0.0..=1.0).contains(&e));
        }
    }
    // The bound is reached (white, lossless texels), so the test is not vacuous.
    assert!(worst > 0.999, "{worst}");
}

#[test]
fn ior_one_leaves_only_the_lambertian_lobes() {
    let m = BasicModel::new(0.4, 0.2, 1.0).expect("valid");
    let texel = BasicTexel {
        diffuse_front: [0.2, 0.5, 0.9],
        diffuse_back: [0.6, 0.1, 0.3],
        transmission: [0.3, 0.25, 0.05],
    };
    let (a, b) = (dir(0.3, 0.2), dir(2.0, 1.9));
    let close = |x: [f64; 3], y: [f64; 3]| (0..3).all(|c| (x[c] - y[c]).abs() <= 1e-15 * y[c]);
    assert!(m.e_spec(Side::Front, 0.3).abs() < 1e-30);
    assert!(close(
        m.eval(&texel, a, dir(1.0, 4.0)),
        texel.diffuse_front.map(|d| d / PI)
    ));
    assert!(close(
        m.eval(&texel, b, dir(2.9, 0.0)),
        texel.diffuse_back.map(|d| d / PI)
    ));
    assert!(close(
        m.eval(&texel, a, b),
        texel.transmission.map(|t| t / PI)
    ));
    // Reciprocal everywhere then.
    assert!(close(m.eval(&texel, b, a), m.eval(&texel, a, b)));
}

#[test]
fn reciprocity_where_model_md_implies_it() {
    let texel = BasicTexel {
        diffuse_front: [0.2, 0.5, 0.9],
        diffuse_back: [0.6, 0.1, 0.3],
        transmission: [0.3, 0.25, 0.05],
    };
    let m = BasicModel::new(0.25, 0.6, 1.45).expect("valid");
    let mut s = Sampler::new(5, 0);
    for _ in 0..200 {
        let (t1, p1, p2) = (
            s.next_f64() * 1.5,
            2.0 * PI * s.next_f64(),
            2.0 * PI * s.next_f64(),
        );
        // Reflection with μi = μo (front and back): compensation and weight agree.
        for flip in [false, true] {
            let (a, b) = (dir(t1, p1), dir(t1, p2));
            let (a, b) = if flip {
                (a.flip_z(), b.flip_z())
            } else {
                (a, b)
            };
            let (x, y) = (m.eval(&texel, a, b), m.eval(&texel, b, a));
            for c in 0..3 {
                assert!((x[c] - y[c]).abs() <= 1e-12 * x[c], "{x:?} {y:?}");
            }
        }
        // In general: F(a, b) / comp(μb) − w(μa) d / π is the reciprocal f_ss, and
        // transmission obeys F(a, b) / w_s(μa) = F(b, a) / w_s'(μb) = t / π.
        let t2 = s.next_f64() * 1.5;
        let (a, b) = (dir(t1, p1), dir(t2, p2));
        let f0 = fresnel::f0(m.ior());
        let comp = |w: V3<f64>| compensation(f0, m.e_ss(Side::Front, w.z));
        let ss_ab = m.eval_specular(a, b) / comp(b);
        let ss_ba = m.eval_specular(b, a) / comp(a);
        assert!((ss_ab - ss_ba).abs() <= 1e-12 * ss_ab.max(1e-300));
        let spec_ab = m.eval(&texel, a, b)[0] - m.residual_weight(Side::Front, a.z) * 0.2 / PI;
        assert!((spec_ab - m.eval_specular(a, b)).abs() <= 1e-12);
        let back = b.flip_z();
        let fab = m.eval(&texel, a, back)[1] / m.residual_weight(Side::Front, a.z);
        let fba = m.eval(&texel, back, a)[1] / m.residual_weight(Side::Back, back.z);
        assert!((fab - 0.25 / PI).abs() < 1e-14 && (fba - 0.25 / PI).abs() < 1e-14);
    }
    // ... and it is broken where they differ (so the identities above are not vacuous).
    let (a, b) = (dir(0.2, 0.0), dir(1.4, 2.0));
    let (x, y) = (m.eval(&texel, a, b)[0], m.eval(&texel, b, a)[0]);
    assert!((x - y).abs() > 1e-3 * x);
    let (x, y) = (
        m.eval(&texel, a, b.flip_z())[0],
        m.eval(&texel, b.flip_z(), a)[0],
    );
    assert!((x - y).abs() > 1e-3 * x);
}

#[test]
fn eval_matches_the_definition_pointwise() {
    // f_spec = F(wi·h, η) D G1 G1 / (4 μi μo) · (1 + F0 (1 − E_ss(μo)) / E_ss(μo)),
    // the back side mirrored, with the independent GGX formulas.
    let m = BasicModel::new(0.3, 0.12, 1.6).expect("valid");
    let texel = BasicTexel {
        diffuse_front: [0.2, 0.5, 0.9],
        diffuse_back: [0.6, 0.1, 0.3],
        transmission: [0.3, 0.25, 0.05],
    };
    let f0 = (0.6f64 / 2.6).powi(2);
    for &(a, b, side) in &[
        (dir(0.4, 0.0), dir(0.9, 2.5), Side::Front),
        (dir(2.5, 1.0), dir(2.0, 4.0), Side::Back),
    ] {
        let (alpha, d, a_s, b_s) = match side {
            Side::Front => (0.3, texel.diffuse_front, a, b),
            Side::Back => (0.12, texel.diffuse_back, a.flip_z(), b.flip_z()),
        };
        let h = (a_s + b_s).normalize();
        let f = fresnel::dielectric(a_s.dot(h), 1.6);
        let e = m.e_ss(side, b_s.z);
        let spec = f * f_ss_white(a_s, b_s, alpha) * (1.0 + f0 * (1.0 - e) / e);
        let w = 1.0 - m.e_spec(side, a_s.z);
        let got = m.eval(&texel, a, b);
        for c in 0..3 {
            let want = spec + w * d[c] / PI;
            assert!(
                (got[c] - want).abs() <= 1e-12 * want,
                "{} vs {want}",
                got[c]
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// Derivatives.

type D12 = Dual<12>;

/// Every output the fitter needs, as a flat list, for given parameters in any `Real`:
/// `eval` on front and back reflection, both transmissions, and both albedos.
fn outputs<T: Real>(p: [T; 12]) -> Vec<T> {
    let texel = BasicTexel {
        diffuse_front: [p[0], p[1], p[2]],
        diffuse_back: [p[3], p[4], p[5]],
        transmission: [p[6], p[7], p[8]],
    };
    let m = BasicModel::new(p[9], p[10], p[11]).expect("valid");
    let mut out = Vec::new();
    let pairs = [
        (dir(0.5, 0.0), dir(0.7, 2.8)),
        (dir(1.3, 0.0), dir(1.2, 3.0)),
        (dir(2.3, 0.4), dir(2.6, 3.0)),
        (dir(0.2, 0.0), dir(2.2, 1.0)),
        (dir(2.8, 0.0), dir(0.9, 1.0)),
    ];
    for (a, b) in pairs {
        out.extend(m.eval(&texel, a, b));
    }
    for wi in [dir(0.3, 0.0), dir(1.45, 0.0), dir(2.0, 0.0)] {
        let (r, t) = m.albedo(&texel, wi);
        out.extend(r);
        out.extend(t);
    }
    out
}

#[test]
fn derivatives_match_central_differences() {
    let p = [
        0.2, 0.5, 0.7, 0.6, 0.3, 0.1, 0.25, 0.2, 0.05, 0.35, 0.08, 1.45,
    ];
    let duals: [D12; 12] = std::array::from_fn(|i| D12::var(p[i], i));
    let ad = outputs(duals);
    let values = outputs(p);
    for (a, v) in ad.iter().zip(&values) {
        assert_eq!(a.v, *v, "the dual value is the plain value");
    }
    for j in 0..12 {
        // Relative steps for the globals (the tables are rebuilt, on a grid and with cut
        // points that follow α's value: the duals differentiate the quadrature with its
        // nodes held, so the two differ by the change of the quadrature error, ≲ 1e-3
        // relative); central differences add O(h²).
        let h = if j < 9 { 1e-6 } else { 1e-3 * p[j] };
        let (mut lo, mut hi) = (p, p);
        lo[j] -= h;
        hi[j] += h;
        let (vl, vh) = (outputs(lo), outputs(hi));
        let mut nonzero = 0;
        for k in 0..ad.len() {
            let fd = (vh[k] - vl[k]) / (2.0 * h);
            let an = ad[k].d[j];
            let tol = 1e-3 * fd.abs().max(an.abs()) + 1e-6 * values[k].abs().max(1e-3);
            assert!(
                (an - fd).abs() <= tol,
                "output {k} parameter {j}: dual {an} vs central difference {fd}"
            );
            nonzero += (an.abs() > 1e-6) as usize;
        }
        assert!(nonzero > 0, "parameter {j} moves nothing");
    }
}

#[test]
fn table_derivatives_match_the_exact_derivatives() {
    // dE_ss/dα, dE_spec/dα and dE_spec/dη of the tables (duals) against central
    // differences of a fine direct quadrature (64 × 64 nodes, no interpolation, error
    // ≲ 1e-6), at off-node μ. The tables' values are good to ~2e-4 relative and vary over
    // μ ~ α, so their derivatives are good to a few 1e-4 of E/α: the tolerance is 1e-3
    // relative plus 5e-4 E/α (the worst case is small α at grazing, ~1 % there).
    let gl = gauss_legendre_01(64);
    for &(alpha, eta) in &[(0.05, 1.5), (0.4, 1.3), (1.5, 2.0)] {
        let m = BasicModel::new(D12::var(alpha, 9), D12::var(0.3, 10), D12::var(eta, 11))
            .expect("valid");
        let (ha, he) = (1e-4 * alpha, 1e-4);
        for &mu in &[0.03, 0.3, 0.83, 1.0] {
            let fine = |a: f64, e: f64| {
                let rule = CapRule::new(mu, a, &gl, 64);
                let model = BasicModel::new(a, 0.3, e).expect("valid");
                let ess = |mu_o: f64| model.e_ss(Side::Front, mu_o);
                let f0 = fresnel::f0(e);
                // E_spec needs E_ss(μo): the model's table (its error enters both sides).
                let e_ss = rule.albedo(a, |_| 1.0, |_| 1.0);
                let e_spec = rule.albedo(
                    a,
                    |c| fresnel::dielectric(c, e),
                    |mo| compensation(f0, ess(mo)),
                );
                (e_ss, e_spec)
            };
            let (ssp, spp) = fine(alpha + ha, eta);
            let (ssm, spm) = fine(alpha - ha, eta);
            let (_, spe) = fine(alpha, eta + he);
            let (_, spf) = fine(alpha, eta - he);
            let (ss, sp) = (m.e_ss(Side::Front, mu), m.e_spec(Side::Front, mu));
            let check = |an: f64, fd: f64, value: f64, what: &str| {
                let tol = 1e-3 * fd.abs() + 5e-4 * value / alpha;
                assert!(
                    (an - fd).abs() <= tol,
                    "alpha {alpha} eta {eta} mu {mu} {what}: {an} vs {fd}"
                );
            };
            check(ss.d[9], (ssp - ssm) / (2.0 * ha), ss.v, "dE_ss/dα");
            check(sp.d[9], (spp - spm) / (2.0 * ha), sp.v, "dE_spec/dα");
            check(sp.d[11], (spe - spf) / (2.0 * he), sp.v, "dE_spec/dη");
            assert_eq!(ss.d[11], 0.0, "E_ss does not depend on η");
            assert_eq!(ss.d[10], 0.0, "nor on the other side's α");
        }
    }
}

// ---------------------------------------------------------------------------------------
// Sampling.

#[test]
fn sample_weight_is_eval_cos_over_pdf_and_averages_to_the_albedo() {
    let texel = BasicTexel {
        diffuse_front: [0.2, 0.5, 0.9],
        diffuse_back: [0.6, 0.1, 0.3],
        transmission: [0.3, 0.25, 0.05],
    };
    let m = BasicModel::new(0.15, 0.5, 1.5).expect("valid");
    let mut s = Sampler::new(3, 1);
    for wi in [dir(0.3, 0.5), dir(1.4, 2.0), dir(2.2, 0.1), dir(3.0, 4.0)] {
        let n = 40_000;
        let (mut sum, mut sum2) = ([0.0; 3], [0.0; 3]);
        let mut lobes = [0usize; 3];
        for _ in 0..n {
            let u = [s.next_f64(), s.next_f64(), s.next_f64()];
            let Some(smp) = m.sample(&texel, wi, u) else {
                continue;
            };
            lobes[smp.lobe as usize] += 1;
            let f = m.eval(&texel, wi, smp.wo);
            let pdf = m.pdf(&texel, wi, smp.wo);
            assert!((pdf - smp.pdf).abs() <= 1e-12 * pdf);
            for c in 0..3 {
                let want = f[c] * smp.wo.z.abs() / pdf;
                assert!((smp.weight[c] - want).abs() <= 1e-12 * want.max(1e-12));
                sum[c] += smp.weight[c];
                sum2[c] += smp.weight[c] * smp.weight[c];
            }
        }
        assert!(
            lobes.iter().all(|&k| k > 0),
            "every lobe is drawn: {lobes:?}"
        );
        let (r, t) = m.albedo(&texel, wi);
        for c in 0..3 {
            let mean = sum[c] / n as f64;
            let se = ((sum2[c] / n as f64 - mean * mean) / n as f64).sqrt();
            let want = r[c] + t[c];
            assert!(
                (mean - want).abs() <= 5.0 * se + 1e-9,
                "{mean} ± {se} vs {want}"
            );
        }
    }
}

#[test]
fn lobe_probabilities_follow_the_albedo_shares() {
    let texel = BasicTexel {
        diffuse_front: [0.3, 0.3, 0.3],
        diffuse_back: [0.0; 3],
        transmission: [0.6, 0.6, 0.6],
    };
    let m = BasicModel::new(0.2, 0.2, 1.5).expect("valid");
    let wi = dir(0.5, 0.0);
    let p = m.lobe_probabilities(&texel, wi);
    let e = m.e_spec(Side::Front, wi.z);
    let total = e + (1.0 - e) * 0.9;
    assert!((p[0] - e / total).abs() < 1e-12);
    assert!((p[2] - 2.0 * p[1]).abs() < 1e-12);
    // A black texel has only its specular lobe.
    let black = BasicTexel {
        diffuse_front: [0.0; 3],
        diffuse_back: [0.0; 3],
        transmission: [0.0; 3],
    };
    assert_eq!(m.lobe_probabilities(&black, wi), [1.0, 0.0, 0.0]);
    let smp = m
        .sample(&black, wi, [0.7, 0.3, 0.6])
        .expect("a specular sample");
    assert_eq!(smp.lobe, BasicLobe::Specular);
    assert_eq!(
        m.pdf(&black, wi, dir(2.0, 1.0)),
        0.0,
        "no transmission lobe"
    );
}

#[test]
fn bad_parameters_are_errors() {
    assert!(BasicModel::new(0.0, 0.3, 1.5).is_err());
    assert!(BasicModel::new(0.3, f64::NAN, 1.5).is_err());
    assert!(BasicModel::new(0.3, 0.3, 0.9).is_err());
    assert!(BasicModel::new(0.3, 0.3, MAX_IOR + 0.1).is_err());
    let mut p = BasicParams {
        diffuse_front: [0.2; 3],
        diffuse_back: [0.2; 3],
        transmission: [0.2; 3],
        roughness_front: 0.3,
        roughness_back: 0.3,
        ior: 1.5,
    };
    assert!(BasicModel::from_params(&p).is_ok());
    p.transmission[1] = 1.2;
    let err = BasicModel::from_params(&p).err().map(|e| e.to_string());
    assert_eq!(
        err.as_deref(),
        Some("basic model: transmission = 1.2 is out of range (0 to 1)")
    );
}
