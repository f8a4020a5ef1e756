//! The WGSL basic model against `lamina_core::bsdf::basic::BasicModel::eval`, the source
//! of truth: a compute pass on the first Vulkan adapter (llvmpipe in CI) evaluates a batch
//! of direction pairs and texels for several sets of globals; every value must match to
//! 1e-4 relative (f32 arithmetic and the resampled E_ss / E_spec tables).

mod common;

use lamina_core::bsdf::basic::{BasicModel, BasicTexel};
use lamina_core::math::{Sampler, V3};
use lamina_web::tables::basic_uniform_for;

const HARNESS: &str = r#"
struct Case { wi: vec4f, wo: vec4f, df: vec4f, db: vec4f, tr: vec4f }
@group(0) @binding(0) var<storage, read> cases: array<Case>;
@group(0) @binding(1) var<storage, read_write> out: array<vec4f>;
@group(0) @binding(2) var<uniform> basic_globals: BasicGlobals;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3u) {
    if (gid.x >= arrayLength(&cases)) { return; }
    let c = cases[gid.x];
    out[gid.x] = vec4f(basic_eval(BasicTexel(c.df.xyz, c.db.xyz, c.tr.xyz), c.wi.xyz, c.wo.xyz), 0.0);
}
"#;

fn dir(rng: &mut Sampler, sign: f64) -> V3<f64> {
    // Down to 2° above the horizon, to exercise the tables near grazing.
    let z = 0.035 + 0.965 * rng.next_f64();
    let phi = 2.0 * std::f64::consts::PI * rng.next_f64();
    let r = (1.0 - z * z).sqrt();
    let v = V3::new(r * phi.cos(), r * phi.sin(), sign * z);
    V3::new(v.x as f32 as f64, v.y as f32 as f64, v.z as f32 as f64)
}

#[test]
fn wgsl_basic_matches_core() {
    let gpu = common::gpu();
    let mut rng = Sampler::new(5, 0);
    let globals = [
        (0.3, 0.5, 1.45),
        (0.05, 0.9, 1.3),
        (1.2, 0.02, 2.0),
        (0.6, 0.6, 1.0),
    ];
    let mut worst: f64 = 0.0;
    for &(rf, rb, ior) in &globals {
        let model = BasicModel::<f64>::new(rf, rb, ior).expect("valid globals");
        let uniform = basic_uniform_for(rf, rb, ior).expect("tables");
        let mut cases = Vec::new();
        let mut input: Vec<f32> = Vec::new();
        for k in 0..512 {
            let si = if k % 2 == 0 { 1.0 } else { -1.0 };
            let so = if k % 4 < 2 { si } else { -si };
            let (wi, wo) = if k % 8 == 7 {
                // Near the mirror direction: the specular peak.
                let wi = dir(&mut rng, si);
                let wo = V3::new(-wi.x, -wi.y, wi.z);
                (wi, wo)
            } else {
                (dir(&mut rng, si), dir(&mut rng, so))
            };
            let rgb = |rng: &mut Sampler| [0; 3].map(|_| rng.next_f64() as f32 as f64);
            let t = BasicTexel {
                diffuse_front: rgb(&mut rng),
                diffuse_back: rgb(&mut rng),
                transmission: rgb(&mut rng),
            };
            for v in [
                wi.to_array(),
                wo.to_array(),
                t.diffuse_front,
                t.diffuse_back,
                t.transmission,
            ] {
                input.extend([v[0] as f32, v[1] as f32, v[2] as f32, 0.0]);
            }
            cases.push((wi, wo, t));
        }
        let n = cases.len() as u32;
        let out = common::f32s(&common::dispatch(
            &gpu,
            &lamina_web::shaders::with_models(HARNESS),
            &common::bytes(&input),
            Some(&uniform),
            u64::from(n) * 16,
            (n.div_ceil(64), 1, 1),
        ));
        for (k, (wi, wo, t)) in cases.iter().enumerate() {
            let want = model.eval(t, *wi, *wo);
            for ch in 0..3 {
                let got = f64::from(out[k * 4 + ch]);
                let rel = (got - want[ch]).abs() / want[ch].abs().max(1e-3);
                worst = worst.max(rel);
                assert!(
                    rel <= 1e-4,
                    "globals ({rf}, {rb}, {ior}) case {k} ch {ch} ({wi:?} → {wo:?}): gpu {got} vs core {}",
                    want[ch]
                );
            }
        }
    }
    eprintln!("worst relative error {worst:.2e}");
}
