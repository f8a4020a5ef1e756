//! The basic model's `E_ss` / `E_spec` tables for the GPU (the `BasicGlobals` uniform of
//! `basic.wgsl`): core builds them by quadrature for a material's globals; here they are
//! resampled onto `BASIC_TABLE_N` nodes uniform in `s ∈ [0, 1]`, `μ = s (s + κ) / (1 + κ)`,
//! `κ = clamp(2α, 0.05, 1)` per side, which the shader interpolates linearly.

use lamina_core::bsdf::basic::BasicModel;
use lamina_core::bundle::Side;
use lamina_core::material::Material;
use lamina_core::math::V3;

/// Nodes per table (`BASIC_TABLE_N` in basic.wgsl).
pub const BASIC_TABLE_N: usize = 256;
/// Size of the `BasicGlobals` uniform: two `vec4f` then the table.
pub const BASIC_UNIFORM_BYTES: usize = 32 + BASIC_TABLE_N * 16;

/// `κ` of the node spacing for GGX alpha `alpha`.
pub fn kappa(alpha: f64) -> f64 {
    (2.0 * alpha).clamp(0.05, 1.0)
}

/// `μ` of node `k`.
pub fn node_mu(kappa: f64, k: usize) -> f64 {
    let s = k as f64 / (BASIC_TABLE_N - 1) as f64;
    (s * (s + kappa) / (1.0 + kappa)).min(1.0)
}

/// The `BasicGlobals` uniform of a basic material.
pub fn basic_uniform(m: &Material) -> Result<Vec<u8>, String> {
    let g = |n: &str| {
        m.globals
            .get(n)
            .copied()
            .ok_or_else(|| format!("material.json: globals.{n} is missing"))
    };
    basic_uniform_for(g("roughness_front")?, g("roughness_back")?, g("ior")?)
}

/// The `BasicGlobals` uniform for the globals: `(α_front, α_back, η, 0)`, `(κ_front,
/// κ_back, 0, 0)`, then per node `(E_ss front, E_spec front, E_ss back, E_spec back)`.
pub fn basic_uniform_for(
    roughness_front: f64,
    roughness_back: f64,
    ior: f64,
) -> Result<Vec<u8>, String> {
    let model = BasicModel::<f64>::new(roughness_front, roughness_back, ior)
        .map_err(|e| format!("material.json: {e}"))?;
    let (kf, kb) = (kappa(roughness_front), kappa(roughness_back));
    let mut v: Vec<f32> = vec![
        roughness_front as f32,
        roughness_back as f32,
        ior as f32,
        0.0,
        kf as f32,
        kb as f32,
        0.0,
        0.0,
    ];
    for k in 0..BASIC_TABLE_N {
        let (mf, mb) = (node_mu(kf, k), node_mu(kb, k));
        v.extend([
            model.e_ss(Side::Front, mf) as f32,
            model.e_spec(Side::Front, mf) as f32,
            model.e_ss(Side::Back, mb) as f32,
            model.e_spec(Side::Back, mb) as f32,
        ]);
    }
    Ok(bytemuck::cast_slice(&v).to_vec())
}

/// The basic model's `F(wi, wo)` at texel `(i, j)` of a basic material (for lobe plots).
pub fn basic_eval(
    m: &Material,
    i: usize,
    j: usize,
    wi: V3<f64>,
    wo: V3<f64>,
) -> Result<[f64; 3], String> {
    let (model, texel) =
        BasicModel::from_params(&m.basic_at(i, j)).map_err(|e| format!("texel ({i}, {j}): {e}"))?;
    Ok(model.eval(&texel, wi, wo))
}
