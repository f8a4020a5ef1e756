// The basic two-sided model (paper Sec. 5.2, model.md), an f32 port of lamina-core's
// `bsdf::basic::BasicModel::eval`. Needs common.wgsl. The directional albedos E_ss and
// E_spec depend on the globals only; core computes them by quadrature and the host
// resamples them (web/src/tables.rs) onto BASIC_TABLE_N nodes uniform in
// s ∈ [0, 1], μ = s (s + κ) / (1 + κ), κ = clamp(2α, 0.05, 1) per side, which crowds
// nodes toward grazing where the albedos change fastest. Linear interpolation in s.
// The including shader declares `var<uniform> basic_globals: BasicGlobals;`.

const BASIC_TABLE_N: u32 = 256u;

struct BasicGlobals {
    // x: roughness_front, y: roughness_back, z: ior, w: unused.
    globals: vec4f,
    // x: κ front, y: κ back.
    kappa: vec4f,
    // Node k: (E_ss front, E_spec front, E_ss back, E_spec back).
    table: array<vec4f, BASIC_TABLE_N>,
}

// The table's interpolated column `col` (0 E_ss front, 1 E_spec front, 2 E_ss back,
// 3 E_spec back) at μ, with kappa the side's κ.
fn basic_table(col: u32, kappa: f32, mu_in: f32) -> f32 {
    let mu = clamp(mu_in, 0.0, 1.0);
    let s = (sqrt(mu * 4.0 * (1.0 + kappa) + kappa * kappa) - kappa) * 0.5;
    let x = clamp(s, 0.0, 1.0) * f32(BASIC_TABLE_N - 1u);
    let k = min(u32(floor(x)), BASIC_TABLE_N - 2u);
    let t = x - f32(k);
    let a = basic_globals.table[k][col];
    let b = basic_globals.table[k + 1u][col];
    return a + (b - a) * t;
}

// Per-texel RGB parameters.
struct BasicTexel {
    diffuse_front: vec3f,
    diffuse_back: vec3f,
    transmission: vec3f,
}

// F(wi, wo) in 1/sr without cosine (BasicModel::eval).
fn basic_eval(t: BasicTexel, wi: vec3f, wo: vec3f) -> vec3f {
    if (wi.z == 0.0 || wo.z == 0.0) { return vec3f(0.0); }
    // The side of wi; the back side is the front side in the mirrored frame.
    let back = wi.z < 0.0;
    var wi_s = wi;
    var wo_s = wo;
    if (back) { wi_s = flip_z(wi); wo_s = flip_z(wo); }
    let col = select(0u, 2u, back);
    let kappa = select(basic_globals.kappa.x, basic_globals.kappa.y, back);
    let alpha = select(basic_globals.globals.x, basic_globals.globals.y, back);
    let ior = basic_globals.globals.z;
    // Residual weight w(μi) = 1 − E_spec(μi).
    let w = 1.0 - basic_table(col + 1u, kappa, wi_s.z);
    if (wo_s.z > 0.0) {
        var spec = 0.0;
        let h = normalize(wi_s + wo_s);
        if (h.z > 0.0) {
            let f = fresnel_dielectric(dot(wi_s, h), ior);
            let dg = ggx_d(h, alpha) * ggx_g1(wi_s, h, alpha) * ggx_g1(wo_s, h, alpha);
            let f_ss = f * dg / (4.0 * wi_s.z * wo_s.z);
            // Turquin 2019 energy compensation with E_ss at μo.
            let e_ss = basic_table(col, kappa, wo_s.z);
            spec = f_ss * (1.0 + fresnel_f0(ior) * (1.0 - e_ss) / e_ss);
        }
        let diffuse = select(t.diffuse_front, t.diffuse_back, back);
        return vec3f(spec) + w * diffuse / PI;
    }
    return w * t.transmission / PI;
}
