//! The WGSL layered model (pre-integrated estimator, GPU random numbers) against
//! `lamina_core::layered::eval`, the source of truth: a compute pass on the first Vulkan
//! adapter (llvmpipe in CI) draws path samples for a batch of direction pairs and
//! parameters; each mean must agree with core's within Monte Carlo error (a z-test at
//! 5 combined standard errors, plus the f32 rounding allowance).

mod common;

use lamina_core::layered::{self, Estimator, LayeredParams, WalkConfig};
use lamina_core::math::{Sampler, V3};

/// Invocations per case, samples per invocation: 8192 GPU samples per case.
const INVOCATIONS: u32 = 128;
const SAMPLES: u32 = 64;
const CPU_SAMPLES: u64 = 16384;
const MAX_BOUNCES: u32 = 32;

const HARNESS: &str = r#"
struct Case {
    wi: vec4f, wo: vec4f,
    albedo_front: vec4f, albedo_back: vec4f,
    thickness_front: vec4f, thickness_back: vec4f,
    // g_front, g_back, roughness_front, roughness_back
    gr: vec4f,
    // ior, max_bounces, samples, unused
    misc: vec4f,
}
@group(0) @binding(0) var<storage, read> cases: array<Case>;
@group(0) @binding(1) var<storage, read_write> out: array<vec4f>;
// Declared for basic.wgsl; unused here, so not in the pipeline's layout.
@group(0) @binding(2) var<uniform> basic_globals: BasicGlobals;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let n_inv = nwg.x * 64u;
    let c = cases[gid.y];
    let p = LayeredPoint(c.albedo_front.xyz, c.albedo_back.xyz, c.thickness_front.xyz,
                         c.thickness_back.xyz, c.gr.xy, c.gr.zw, c.misc.x);
    rng_seed(gid.x, gid.y, 0x51ab5eedu);
    var sum = vec3f(0.0);
    var sum_sq = vec3f(0.0);
    let n = u32(c.misc.z);
    for (var s = 0u; s < n; s++) {
        let f = layered_sample(p, c.wi.xyz, c.wo.xyz, u32(c.misc.y));
        sum += f;
        sum_sq += f * f;
    }
    let slot = (gid.y * n_inv + gid.x) * 2u;
    out[slot] = vec4f(sum, 0.0);
    out[slot + 1u] = vec4f(sum_sq, 0.0);
}
"#;

/// A direction with `|z| ≥ 0.15` on the side `sign`, rounded to f32 (what the GPU sees).
fn dir(rng: &mut Sampler, sign: f64) -> V3<f64> {
    let z = 0.15 + 0.84 * rng.next_f64();
    let phi = 2.0 * std::f64::consts::PI * rng.next_f64();
    let r = (1.0 - z * z).sqrt();
    let v = V3::new(r * phi.cos(), r * phi.sin(), sign * z);
    V3::new(v.x as f32 as f64, v.y as f32 as f64, v.z as f32 as f64)
}

fn rgb(rng: &mut Sampler, lo: f64, hi: f64) -> [f64; 3] {
    [0; 3].map(|_| (lo + (hi - lo) * rng.next_f64()) as f32 as f64)
}

fn uni(rng: &mut Sampler, lo: f64, hi: f64) -> f64 {
    (lo + (hi - lo) * rng.next_f64()) as f32 as f64
}

#[test]
fn wgsl_layered_matches_core_within_monte_carlo_error() {
    let gpu = common::gpu();
    eprintln!("adapter: {}", gpu.adapter_name);
    let mut rng = Sampler::new(20261208, 0);
    let mut cases = Vec::new();
    for k in 0..24 {
        // Reflection and transmission, from either side; every sixth case index-matched.
        let si = if k % 2 == 0 { 1.0 } else { -1.0 };
        let so = if k % 4 < 2 { si } else { -si };
        let wi = dir(&mut rng, si);
        let wo = dir(&mut rng, so);
        let p = LayeredParams {
            albedo_front: rgb(&mut rng, 0.2, 0.97),
            albedo_back: rgb(&mut rng, 0.2, 0.97),
            thickness_front: rgb(&mut rng, 0.1, 3.0),
            thickness_back: rgb(&mut rng, 0.1, 3.0),
            g_front: uni(&mut rng, -0.3, 0.8),
            g_back: uni(&mut rng, -0.3, 0.8),
            roughness_front: uni(&mut rng, 0.15, 0.7),
            roughness_back: uni(&mut rng, 0.15, 0.7),
            ior: if k % 6 == 5 {
                1.0
            } else {
                uni(&mut rng, 1.2, 1.6)
            },
        };
        cases.push((wi, wo, p));
    }
    let mut input = Vec::new();
    for (wi, wo, p) in &cases {
        let v = |a: [f64; 3]| [a[0] as f32, a[1] as f32, a[2] as f32, 0.0];
        input.extend(v(wi.to_array()));
        input.extend(v(wo.to_array()));
        input.extend(v(p.albedo_front));
        input.extend(v(p.albedo_back));
        input.extend(v(p.thickness_front));
        input.extend(v(p.thickness_back));
        input.extend([
            p.g_front as f32,
            p.g_back as f32,
            p.roughness_front as f32,
            p.roughness_back as f32,
        ]);
        input.extend([p.ior as f32, MAX_BOUNCES as f32, SAMPLES as f32, 0.0]);
    }
    let n_cases = cases.len() as u32;
    let out_len = u64::from(n_cases * INVOCATIONS * 2 * 16);
    let source = lamina_web::shaders::with_models(HARNESS);
    let out = common::f32s(&common::dispatch(
        &gpu,
        &source,
        &common::bytes(&input),
        None,
        out_len,
        (INVOCATIONS / 64, n_cases, 1),
    ));

    let cfg = WalkConfig {
        estimator: Estimator::Preintegrated,
        max_bounces: MAX_BOUNCES,
    };
    let n_gpu = f64::from(INVOCATIONS * SAMPLES);
    let mut worst: f64 = 0.0;
    let mut failures = Vec::new();
    for (ci, (wi, wo, p)) in cases.iter().enumerate() {
        let cpu = layered::eval(p, *wi, *wo, cfg, CPU_SAMPLES, 7, ci as u64);
        for ch in 0..3 {
            let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
            for inv in 0..INVOCATIONS as usize {
                let slot = (ci * INVOCATIONS as usize + inv) * 2;
                sum += f64::from(out[slot * 4 + ch]);
                sum_sq += f64::from(out[(slot + 1) * 4 + ch]);
            }
            let mean = sum / n_gpu;
            let var = (sum_sq / n_gpu - mean * mean).max(0.0) * n_gpu / (n_gpu - 1.0);
            let se_gpu = (var / n_gpu).sqrt();
            let se = (se_gpu * se_gpu + cpu.stderr[ch] * cpu.stderr[ch]).sqrt();
            let diff = (mean - cpu.mean[ch]).abs();
            let tol = 5.0 * se + 1e-4 * cpu.mean[ch].abs() + 1e-6;
            let z = diff / se.max(1e-12);
            worst = worst.max(z);
            eprintln!(
                "case {ci:2} ch {ch}: gpu {mean:.5} ± {se_gpu:.5}  core {:.5} ± {:.5}  z {z:.2}",
                cpu.mean[ch], cpu.stderr[ch]
            );
            assert!(
                mean.is_finite() && mean >= 0.0,
                "case {ci}: GPU mean {mean}"
            );
            if diff > tol {
                failures.push(format!(
                    "case {ci} channel {ch} ({wi:?} → {wo:?}, {p:?}): gpu {mean} vs core {}",
                    cpu.mean[ch]
                ));
            }
        }
    }
    eprintln!("worst z = {worst:.2}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
