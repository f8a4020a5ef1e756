//! Lobe plots at one texel (paper Fig. 11): `F(wi, wo) |wo.z|` over outgoing directions
//! in the plane of incidence, for incident cosines 0.4, 0.99 and −0.99 (lit from the
//! back), computed with `lamina-core` (the layered model by Monte Carlo with the
//! pre-integrated estimator and a converged bounce limit).

use lamina_core::layered::{self, Estimator, WalkConfig};
use lamina_core::material::{Material, ModelKind};
use lamina_core::math::V3;
use serde::Serialize;

/// The incident cosines of the paper's Fig. 11.
pub const INCIDENT_COSINES: [f64; 3] = [0.4, 0.99, -0.99];
/// Outgoing directions per curve, over the full circle of the plane of incidence.
pub const STEPS: usize = 72;

#[derive(Clone, Debug, Serialize)]
pub struct Curve {
    pub cos_i: f64,
    /// Outgoing angle from +z toward +x, in (−180°, 180°]: |θ| < 90° is the front
    /// hemisphere.
    pub theta_deg: Vec<f64>,
    /// `F(wi, wo) |wo.z|` per channel.
    pub value: Vec<[f64; 3]>,
}

/// The curves of material `m` at texel `(i, j)`; `samples` paths per layered point.
pub fn lobes(m: &Material, i: usize, j: usize, samples: u64) -> Result<Vec<Curve>, String> {
    let mut out = Vec::new();
    for (ci, &cos_i) in INCIDENT_COSINES.iter().enumerate() {
        let sin_i = (1.0 - cos_i * cos_i).sqrt();
        // wi leans toward −x, so the specular peak is at +θ.
        let wi = V3::new(-sin_i, 0.0, cos_i);
        let mut curve = Curve {
            cos_i,
            theta_deg: Vec::with_capacity(STEPS),
            value: Vec::with_capacity(STEPS),
        };
        for k in 0..STEPS {
            let t = -180.0 + (k as f64 + 0.5) * 360.0 / STEPS as f64;
            let wo = V3::new(t.to_radians().sin(), 0.0, t.to_radians().cos());
            let f = match m.model {
                ModelKind::Layered => {
                    let p = m.layered_at(i, j);
                    let cfg = WalkConfig {
                        estimator: Estimator::Preintegrated,
                        max_bounces: 256,
                    };
                    layered::eval(&p, wi, wo, cfg, samples, 1, (ci * STEPS + k) as u64).mean
                }
                ModelKind::Basic => crate::tables::basic_eval(m, i, j, wi, wo)?,
            };
            curve.theta_deg.push(t);
            curve.value.push(f.map(|x| x * wo.z.abs()));
        }
        out.push(curve);
    }
    Ok(out)
}
