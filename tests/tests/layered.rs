//! Statistical tests of the layered model (`model.md`, paper Sec. 5.3–5.4): against an
//! independent analog walk, closed forms, the white furnace, reciprocity, the two
//! estimators against each other, derivatives against finite differences, and the
//! spec's worked examples. Every comparison is a z-test with fixed seeds, so a test
//! neither flakes nor passes vacuously.

use lamina_core::layered::{
    self, slab::ChannelParams, walk, Estimator, LayeredParams, Query, Slab, WalkConfig,
};
use lamina_core::math::{Dual, Real, Sampler, V3};
use lamina_tests::oracle::{trace, Fate, Stack};
use lamina_tests::stats::{z_score, Moments};

/// Five standard errors: with the few dozen comparisons below, a correct model fails
/// one by chance with probability well under 1e-4.
const Z: f64 = 5.0;

fn dir(theta_deg: f64, phi_deg: f64) -> V3<f64> {
    let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
    V3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
}

fn cfg(estimator: Estimator, max_bounces: u32) -> WalkConfig {
    WalkConfig {
        estimator,
        max_bounces,
    }
}

const BOTH: [Estimator; 2] = [Estimator::Naive, Estimator::Preintegrated];

fn stacks() -> Vec<ChannelParams<f64>> {
    vec![
        // Rough, moderately scattering, forward/backward layers.
        ChannelParams {
            albedo: [0.8, 0.5],
            thickness: [1.0, 2.0],
            g: [0.3, -0.2],
            roughness: [0.3, 0.5],
            ior: 1.45,
        },
        // Glossy, thin, bright: many internal reflections and TIR.
        ChannelParams {
            albedo: [0.95, 0.9],
            thickness: [0.3, 0.2],
            g: [0.6, 0.0],
            roughness: [0.08, 0.15],
            ior: 1.5,
        },
        // Index-matched: interfaces are null events.
        ChannelParams {
            albedo: [0.7, 0.9],
            thickness: [0.5, 1.5],
            g: [0.0, 0.7],
            roughness: [0.2, 0.2],
            ior: 1.0,
        },
    ]
}

fn oracle_albedo(
    p: &ChannelParams<f64>,
    wi: V3<f64>,
    max: u32,
    n: usize,
    seed: u64,
) -> [Moments; 2] {
    let s = Stack {
        albedo: p.albedo,
        thickness: p.thickness,
        g: p.g,
        roughness: p.roughness,
        ior: p.ior,
    };
    let mut rng = Sampler::new(seed, 99);
    let mut m = [Moments::default(); 2];
    for _ in 0..n {
        let fate = trace(&s, wi, max, &mut rng);
        m[0].add(f64::from(u8::from(fate == Fate::Front)));
        m[1].add(f64::from(u8::from(fate == Fate::Back)));
    }
    m
}

fn estimator_albedo(
    p: &ChannelParams<f64>,
    wi: V3<f64>,
    c: WalkConfig,
    n: usize,
    seed: u64,
) -> [Moments; 2] {
    let slab = Slab::new(p);
    let mut rng = Sampler::new(seed, 7);
    let mut m = [Moments::default(); 2];
    for _ in 0..n {
        let t = walk::sample(&slab, &slab, wi, Query::Albedo, c, &mut rng);
        m[0].add(t[0]);
        m[1].add(t[1]);
    }
    m
}

#[test]
fn both_estimators_agree_with_the_analog_walk_on_directional_albedo() {
    for (k, p) in stacks().iter().enumerate() {
        for wi in [dir(0.0, 0.0), dir(60.0, 30.0), dir(180.0 - 80.0, 200.0)] {
            // A short limit checks `model.md`'s vertex counting; a long one the full BSDF.
            for max in [2, 3, 5, 4096] {
                let o = oracle_albedo(p, wi, max, 60_000, 11 + k as u64);
                for est in BOTH {
                    let e = estimator_albedo(p, wi, cfg(est, max), 30_000, 5 + k as u64);
                    for side in 0..2 {
                        let z = z_score(
                            o[side].mean(),
                            o[side].stderr(),
                            e[side].mean(),
                            e[side].stderr(),
                        );
                        assert!(
                            z < Z,
                            "stack {k} wi {wi:?} max {max} {est:?} side {side}: oracle {:.5}±{:.5} vs {:.5}±{:.5}",
                            o[side].mean(),
                            o[side].stderr(),
                            e[side].mean(),
                            e[side].stderr()
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn white_furnace_conserves_energy() {
    // Albedo 1, ior 1, no absorption: every photon leaves, R + T = 1 (model.md).
    let p = ChannelParams {
        albedo: [1.0, 1.0],
        thickness: [0.7, 1.6],
        g: [0.4, -0.3],
        roughness: [0.3, 0.3],
        ior: 1.0,
    };
    for est in BOTH {
        for wi in [dir(10.0, 0.0), dir(75.0, 40.0), dir(130.0, 0.0)] {
            let slab = Slab::new(&p);
            let mut rng = Sampler::new(3, 1);
            let mut sum = Moments::default();
            for _ in 0..40_000 {
                let t = walk::sample(&slab, &slab, wi, Query::Albedo, cfg(est, 100_000), &mut rng);
                sum.add(t[0] + t[1]);
            }
            assert!(
                (sum.mean() - 1.0).abs() < Z * sum.stderr() + 1e-12,
                "{est:?} {wi:?}: R+T = {} ± {}",
                sum.mean(),
                sum.stderr()
            );
        }
    }
}

/// Single scattering of an index-matched homogeneous layer of optical thickness τ:
/// reflection `c p (1 − e^{−τ(1/μi + 1/μo)}) / (μi + μo)`,
/// transmission `c p (e^{−τ/μo} − e^{−τ/μi}) / (μo − μi)`.
fn single_scattering(c: f64, g: f64, tau: f64, wi: V3<f64>, wo: V3<f64>) -> f64 {
    let (mi, mo) = (wi.z.abs(), wo.z.abs());
    let p = lamina_core::bsdf::hg::eval((-wi).dot(wo), g);
    if wi.z * wo.z > 0.0 {
        c * p * (1.0 - (-tau * (1.0 / mi + 1.0 / mo)).exp()) / (mi + mo)
    } else {
        // (e^{−τ/μo} − e^{−τ/μi}) / (μo − μi), written to stay finite when μo = μi
        // (limit τ e^{−τ/μ} / μ²): with x = τ (1/μi − 1/μo) it is e^{−τ/μo} τ/(μi μo) · (1 − e^{−x})/x.
        let x = tau * (1.0 / mi - 1.0 / mo);
        let one_minus_exp_over_x = if x.abs() < 1e-6 {
            1.0 - x / 2.0
        } else {
            -(-x).exp_m1() / x
        };
        c * p * (-tau / mo).exp() * tau / (mi * mo) * one_minus_exp_over_x
    }
}

#[test]
fn single_scattering_closed_form_of_a_thin_index_matched_layer() {
    let (c, g, tau) = (0.6, 0.35, 0.2);
    // Two layers with equal properties form one layer of thickness τ.
    let p = ChannelParams {
        albedo: [c, c],
        thickness: [tau * 0.4, tau * 0.6],
        g: [g, g],
        roughness: [0.5, 0.5],
        ior: 1.0,
    };
    let slab = Slab::new(&p);
    // max_bounces = 1: exactly single scattering (null interfaces are not vertices).
    for (wi, wo) in [
        (dir(30.0, 0.0), dir(50.0, 120.0)),
        (dir(30.0, 0.0), dir(140.0, 10.0)),
        (dir(160.0, 40.0), dir(120.0, 200.0)),
        (dir(70.0, 0.0), dir(180.0 - 70.0, 0.0)),
    ] {
        let want = single_scattering(c, g, tau, wi, wo);
        // The pre-integrated estimator is then exact: no random choice is left.
        let mut rng = Sampler::new(1, 0);
        let pre: f64 = walk::sample(
            &slab,
            &slab,
            wi,
            Query::Point { wo },
            cfg(Estimator::Preintegrated, 1),
            &mut rng,
        )[0];
        assert!(
            (pre - want).abs() <= 1e-10 * want,
            "pre-integrated {pre} vs {want}"
        );
        let mut m = Moments::default();
        for _ in 0..200_000 {
            m.add(
                walk::sample(
                    &slab,
                    &slab,
                    wi,
                    Query::Point { wo },
                    cfg(Estimator::Naive, 1),
                    &mut rng,
                )[0],
            );
        }
        assert!(
            (m.mean() - want).abs() < Z * m.stderr(),
            "naive {} ± {} vs {want}",
            m.mean(),
            m.stderr()
        );
    }
}

fn point(
    p: &ChannelParams<f64>,
    wi: V3<f64>,
    wo: V3<f64>,
    c: WalkConfig,
    n: usize,
    seed: u64,
) -> Moments {
    let slab = Slab::new(p);
    let mut rng = Sampler::new(seed, 3);
    let mut m = Moments::default();
    for _ in 0..n {
        m.add(walk::sample(&slab, &slab, wi, Query::Point { wo }, c, &mut rng)[0]);
    }
    m
}

#[test]
fn reciprocity() {
    for (k, p) in stacks().iter().enumerate() {
        for (wi, wo) in [
            (dir(20.0, 0.0), dir(65.0, 130.0)),
            (dir(40.0, 0.0), dir(150.0, 70.0)),
            (dir(110.0, 10.0), dir(170.0, 250.0)),
        ] {
            for est in BOTH {
                let a = point(p, wi, wo, cfg(est, 4096), 60_000, 21);
                let b = point(p, wo, wi, cfg(est, 4096), 60_000, 22);
                let z = z_score(a.mean(), a.stderr(), b.mean(), b.stderr());
                assert!(
                    z < Z,
                    "stack {k} {est:?}: F(wi,wo) {} ± {} vs F(wo,wi) {} ± {}",
                    a.mean(),
                    a.stderr(),
                    b.mean(),
                    b.stderr()
                );
            }
        }
    }
}

#[test]
fn estimators_agree_in_mean_and_preintegration_lowers_variance() {
    // Agreement in mean at several path-length limits.
    for (k, p) in stacks().iter().enumerate() {
        for (wi, wo) in [
            (dir(30.0, 0.0), dir(50.0, 100.0)),
            (dir(30.0, 0.0), dir(160.0, 30.0)),
        ] {
            for max in [3, 32] {
                let a = point(p, wi, wo, cfg(Estimator::Naive, max), 60_000, 31);
                let b = point(p, wi, wo, cfg(Estimator::Preintegrated, max), 60_000, 32);
                let z = z_score(a.mean(), a.stderr(), b.mean(), b.stderr());
                assert!(
                    z < Z,
                    "stack {k} max {max}: naive {} ± {} vs pre {} ± {}",
                    a.mean(),
                    a.stderr(),
                    b.mean(),
                    b.stderr()
                );
            }
        }
    }
    // Where single scattering dominates (thin and dark, away from the unscattered
    // straight-through direction; paper Fig. 5) the pre-integrated estimator's variance
    // is far lower: measured ratios are 30–130 (index-matched) and ~60 (rough interfaces,
    // single scattering). The bound 4 leaves a wide margin for the noise of a variance
    // estimated from 60k samples, and still fails if pre-integration does nothing.
    let thin = |ior: f64| ChannelParams {
        albedo: [0.3, 0.3],
        thickness: [0.15, 0.15],
        g: [0.2, 0.2],
        roughness: [0.3, 0.3],
        ior,
    };
    for (ior, max, wi, wo) in [
        (1.0, 32, dir(20.0, 0.0), dir(160.0, 50.0)),
        (1.0, 32, dir(20.0, 0.0), dir(40.0, 180.0)),
        (1.0, 32, dir(20.0, 0.0), dir(130.0, 0.0)),
        (1.4, 3, dir(20.0, 0.0), dir(130.0, 0.0)),
    ] {
        let a = point(&thin(ior), wi, wo, cfg(Estimator::Naive, max), 60_000, 41);
        let b = point(
            &thin(ior),
            wi,
            wo,
            cfg(Estimator::Preintegrated, max),
            60_000,
            42,
        );
        assert!(
            b.variance() * 4.0 < a.variance(),
            "ior {ior}, wo {wo:?}: variance naive {} vs pre-integrated {}",
            a.variance(),
            b.variance()
        );
    }
}

/// One path's contribution with the path sampled at `p0` and evaluated at `p`.
fn fixed_path(
    p: &ChannelParams<f64>,
    p0: &ChannelParams<f64>,
    wi: V3<f64>,
    wo: V3<f64>,
    c: WalkConfig,
    rng: &mut Sampler,
) -> f64 {
    // `Dual<1>` constants carry no derivative but make the walk form the full ratios
    // f(θ)/p(θ₀) (for plain f64 it uses the sampling weights, valid only at θ = θ₀).
    let lift = |x: f64| Dual::<1>::cst(x);
    let pt = ChannelParams {
        albedo: p.albedo.map(lift),
        thickness: p.thickness.map(lift),
        g: p.g.map(lift),
        roughness: p.roughness.map(lift),
        ior: lift(p.ior),
    };
    walk::sample(
        &Slab::new(&pt),
        &Slab::new(p0),
        wi,
        Query::Point { wo },
        c,
        rng,
    )[0]
    .val()
}

fn perturbed(p: &ChannelParams<f64>, i: usize, h: f64) -> ChannelParams<f64> {
    let mut q = *p;
    match i {
        0 | 1 => q.albedo[i] += h,
        2 | 3 => q.thickness[i - 2] += h,
        4 | 5 => q.g[i - 4] += h,
        6 | 7 => q.roughness[i - 6] += h,
        _ => q.ior += h,
    }
    q
}

#[test]
fn derivatives_match_central_differences_with_common_random_numbers() {
    let p = stacks()[0];
    for est in BOTH {
        for (wi, wo) in [
            (dir(30.0, 0.0), dir(50.0, 100.0)),
            (dir(30.0, 0.0), dir(150.0, 30.0)),
        ] {
            let c = cfg(est, 32);
            let n = 2000;
            // Forward mode over the same paths.
            let mut rng = Sampler::new(8, 0);
            let mut grad = Dual::<9>::cst(0.0);
            for _ in 0..n {
                grad += layered::eval_sample_grad(&p, wi, wo, c, &mut rng);
            }
            for i in 0..9 {
                let h = 1e-5;
                let (plus, minus) = (perturbed(&p, i, h), perturbed(&p, i, -h));
                let (mut rp, mut rm) = (Sampler::new(8, 0), Sampler::new(8, 0));
                let (mut fp, mut fm) = (0.0, 0.0);
                for _ in 0..n {
                    fp += fixed_path(&plus, &p, wi, wo, c, &mut rp);
                    fm += fixed_path(&minus, &p, wi, wo, c, &mut rm);
                }
                let fd = (fp - fm) / (2.0 * h);
                let ad = grad.d[i];
                assert!(
                    (fd - ad).abs() <= 1e-4 * fd.abs().max(ad.abs()) + 1e-7 * grad.v.abs(),
                    "{est:?} {}: forward mode {ad} vs central difference {fd}",
                    layered::PARAM_NAMES[i]
                );
            }
        }
    }
}

#[test]
fn reweighted_paths_estimate_the_perturbed_bsdf() {
    // Holding paths fixed is valid: paths sampled at θ₀ and weighted f(θ)/p(θ₀) estimate
    // F(θ) itself. Together with the test above this makes the forward-mode derivative
    // the derivative of the BSDF, not just of a per-path expression.
    let p0 = stacks()[0];
    let (wi, wo) = (dir(30.0, 0.0), dir(150.0, 30.0));
    let c = cfg(Estimator::Preintegrated, 32);
    for i in 0..9 {
        let step = [0.1, 0.1, 0.4, 0.6, 0.2, 0.2, 0.15, 0.2, 0.2][i];
        let p = perturbed(&p0, i, step);
        let mut rng = Sampler::new(5, 5);
        let mut re = Moments::default();
        for _ in 0..40_000 {
            re.add(fixed_path(&p, &p0, wi, wo, c, &mut rng));
        }
        let direct = point(&p, wi, wo, c, 40_000, 77);
        let z = z_score(re.mean(), re.stderr(), direct.mean(), direct.stderr());
        assert!(
            z < Z,
            "{}: reweighted {} ± {} vs direct {} ± {}",
            layered::PARAM_NAMES[i],
            re.mean(),
            re.stderr(),
            direct.mean(),
            direct.stderr()
        );
    }
}

#[test]
fn single_scattering_derivatives_are_exact() {
    // With max_bounces = 1 and ior = 1 the pre-integrated estimator is deterministic, so
    // its derivatives must match central differences of the closed form.
    let (wi, wo) = (dir(35.0, 0.0), dir(150.0, 60.0));
    let base = ChannelParams {
        albedo: [0.6, 0.6],
        thickness: [0.3, 0.3],
        g: [0.2, 0.2],
        roughness: [0.3, 0.3],
        ior: 1.0,
    };
    let mut rng = Sampler::new(1, 1);
    let d = layered::eval_sample_grad(&base, wi, wo, cfg(Estimator::Preintegrated, 1), &mut rng);
    let f = |c: f64, tau: f64, g: f64| single_scattering(c, g, tau, wi, wo);
    let h = 1e-6;
    let dc = (f(0.6 + h, 0.6, 0.2) - f(0.6 - h, 0.6, 0.2)) / (2.0 * h);
    let dt = (f(0.6, 0.6 + h, 0.2) - f(0.6, 0.6 - h, 0.2)) / (2.0 * h);
    let dg = (f(0.6, 0.6, 0.2 + h) - f(0.6, 0.6, 0.2 - h)) / (2.0 * h);
    assert!((d.v - f(0.6, 0.6, 0.2)).abs() < 1e-12);
    assert!((d.d[0] + d.d[1] - dc).abs() < 1e-6 * dc.abs(), "albedo");
    // F depends on the layers' thicknesses only through their sum τ.
    assert!(
        (d.d[2] - dt).abs() < 1e-6 * dt.abs(),
        "thickness_front: {} vs {dt}",
        d.d[2]
    );
    assert!(
        (d.d[3] - dt).abs() < 1e-6 * dt.abs(),
        "thickness_back: {} vs {dt}",
        d.d[3]
    );
    assert!((d.d[4] + d.d[5] - dg).abs() < 1e-6 * dg.abs(), "g");
}

#[test]
fn reproducible_for_a_seed() {
    let p = LayeredParams {
        albedo_front: [0.8, 0.7, 0.6],
        thickness_front: [1.0, 1.0, 1.0],
        albedo_back: [0.5, 0.5, 0.5],
        thickness_back: [2.0, 2.0, 2.0],
        g_front: 0.0,
        g_back: 0.3,
        roughness_front: 0.2,
        roughness_back: 0.3,
        ior: 1.45,
    };
    let c = cfg(Estimator::Preintegrated, 32);
    let (wi, wo) = (dir(36.87, 90.0), dir(161.8, 0.0));
    let a = layered::eval(&p, wi, wo, c, 20_000, 1, 0);
    let b = layered::eval(&p, wi, wo, c, 20_000, 1, 0);
    let other = layered::eval(&p, wi, wo, c, 20_000, 2, 0);
    assert_eq!(a, b);
    assert_ne!(a, other);
}

/// `model.md`'s worked examples: within 3 combined standard errors plus 1%.
#[test]
fn worked_examples() {
    for file in ["layered_point.json", "layered_albedo.json"] {
        let path = format!("{}/data/examples/{file}", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).expect("example file");
        let examples: Vec<serde_json::Value> = serde_json::from_str(&text).expect("example JSON");
        for ex in examples {
            let p: LayeredParams = serde_json::from_value(ex["params"].clone()).expect("params");
            let c = cfg(Estimator::Preintegrated, 4096);
            for (i, (q, want)) in ex["queries"]
                .as_array()
                .expect("queries")
                .iter()
                .zip(ex["expected"].as_array().expect("expected"))
                .enumerate()
            {
                let v = |x: &serde_json::Value| {
                    V3::from_array(serde_json::from_value::<[f64; 3]>(x.clone()).expect("vec"))
                        .normalize()
                };
                let check = |got: &layered::Estimate, key: &str, se_key: &str| {
                    for ch in 0..3 {
                        let w = want[key][ch].as_f64().expect("value");
                        let wse = want[se_key][ch].as_f64().expect("stderr");
                        let tol =
                            3.0 * (got.stderr[ch].powi(2) + wse * wse).sqrt() + 0.01 * w.abs();
                        assert!(
                            (got.mean[ch] - w).abs() <= tol,
                            "{} query {i} {key}[{ch}]: {} ± {} vs {w}",
                            ex["name"],
                            got.mean[ch],
                            got.stderr[ch]
                        );
                    }
                };
                if q.get("albedo_of").is_some() {
                    let (r, t) = layered::albedo(&p, v(&q["albedo_of"]), c, 100_000, 1, i as u64);
                    check(&r, "reflectance", "stderr_reflectance");
                    check(&t, "transmittance", "stderr_transmittance");
                } else {
                    let e = layered::eval(&p, v(&q["wi"]), v(&q["wo"]), c, 100_000, 1, i as u64);
                    check(&e, "value", "stderr");
                }
            }
        }
    }
}

#[test]
fn hero_channel_sampling_agrees_with_one_walk_per_channel() {
    // Channels far apart in albedo and thickness stress the spectral MIS weights.
    let p = LayeredParams {
        albedo_front: [0.3, 0.9, 0.6],
        thickness_front: [0.4, 2.5, 1.0],
        albedo_back: [0.95, 0.5, 0.8],
        thickness_back: [3.0, 0.3, 1.5],
        g_front: 0.3,
        g_back: -0.1,
        roughness_front: 0.3,
        roughness_back: 0.45,
        ior: 1.45,
    };
    for est in BOTH {
        for (wi, wo) in [
            (dir(30.0, 0.0), dir(55.0, 110.0)),
            (dir(30.0, 0.0), dir(150.0, 40.0)),
            (dir(120.0, 0.0), dir(150.0, 250.0)),
        ] {
            let c = cfg(est, 32);
            let (mut rh, mut rs) = (Sampler::new(4, 1), Sampler::new(4, 2));
            let mut hero = [Moments::default(); 3];
            let mut split = [Moments::default(); 3];
            for _ in 0..60_000 {
                let a = layered::eval_sample_hero(&p, wi, wo, c, &mut rh);
                let b = layered::eval_sample(&p, wi, wo, c, &mut rs);
                for ch in 0..3 {
                    hero[ch].add(a[ch]);
                    split[ch].add(b[ch]);
                }
            }
            for ch in 0..3 {
                let z = z_score(
                    hero[ch].mean(),
                    hero[ch].stderr(),
                    split[ch].mean(),
                    split[ch].stderr(),
                );
                assert!(
                    z < Z,
                    "{est:?} {wo:?} channel {ch}: hero {} ± {} vs per-channel {} ± {}",
                    hero[ch].mean(),
                    hero[ch].stderr(),
                    split[ch].mean(),
                    split[ch].stderr()
                );
            }
        }
    }
}
