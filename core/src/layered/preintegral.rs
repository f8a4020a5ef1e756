//! Closed-form integrals over the last free-flight distance of a segment (paper Sec. 5.4).
//!
//! ## Derivation
//! Work in optical depth `s` (σt = 1 in both layers: `thickness_*` is optical, so a layer
//! of optical thickness τ spans an interval of length τ). A path leaves depth `s₀` along a
//! direction with cosine magnitude `μ`; with `t` the optical path length, the next vertex
//! is at depth `s = s₀ ± μ t` and free flight has density `e^{−t} dt = e^{−|s−s₀|/μ} ds/μ`.
//! At that vertex the path scatters (weight `c(s)`, the albedo of the layer it is in) and
//! connects to the exit along a direction of cosine `μₑ`, whose transmittance to the exit
//! boundary is `e^{−L(s)/μₑ}` with `L(s) = s` (exit through the front, depth 0) or
//! `L(s) = T − s` (through the back, depth `T = τ_f + τ_b`). Everything else in the
//! connection (phase function, interface) does not depend on `s`, so the expected
//! contribution of the vertex, integrated over the distance instead of sampled, is
//!
//! `I = Σ_layers c_l ∫_{s_a}^{s_b} e^{−|s−s₀|/μ − L(s)/μₑ} ds / μ`,
//!
//! over the pieces `[s_a, s_b]` of the segment inside each layer. On each piece the
//! exponent is linear, `k s + b`, with (`σ = +1` going deeper, `−1` toward the front):
//!
//! | direction | exit  | k               | b                    |
//! |-----------|-------|-----------------|----------------------|
//! | deeper    | front | −(1/μ + 1/μₑ)   | s₀/μ                 |
//! | deeper    | back  | 1/μₑ − 1/μ      | s₀/μ − T/μₑ          |
//! | frontward | front | 1/μ − 1/μₑ      | −s₀/μ                |
//! | frontward | back  | 1/μ + 1/μₑ      | −s₀/μ − T/μₑ         |
//!
//! and `∫_{s_a}^{s_b} e^{k s + b} ds = e^{k s* + b} (s_b − s_a) · exprel(∓k (s_b − s_a))`,
//! expanded about the endpoint `s*` with the larger exponent so nothing overflows, where
//! `exprel(x) = (eˣ − 1)/x`. The same-direction cases (`k = 1/μₑ − 1/μ` and its mirror)
//! vanish when `μ = μₑ`, where the integral tends to `(s_b − s_a) e^{b + k s}`: that is the
//! division by `(a_k − a_{k−1})` that the paper's Eq. 6 prints with misplaced terms; the
//! `exprel` form has no removable singularity. With one homogeneous layer, `s₀ = 0`, exit
//! through the front and `T → ∞` this reduces to `c μ / (μ + μₑ) / μ`, the classic single
//! scattering `c p / (μᵢ + μₒ)` of a semi-infinite slab once the connection's `p/μₑ` is
//! applied — the test below checks it.

use crate::math::{exprel, Real};

/// `∫_{s_a}^{s_b} e^{k s + b} ds` for `s_a ≤ s_b`, without overflow.
pub fn exp_linear_integral<T: Real>(k: T, b: T, s_a: T, s_b: T) -> T {
    let len = s_b - s_a;
    if len.val() <= 0.0 {
        return T::cst(0.0);
    }
    if k.val() > 0.0 {
        (k * s_b + b).exp() * len * exprel(-(k * len))
    } else {
        (k * s_a + b).exp() * len * exprel(k * len)
    }
}

/// Which boundary a connection leaves through.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    /// Depth 0, the front interface.
    Front,
    /// Depth `T`, the back interface.
    Back,
}

/// `∫_{s_a}^{s_b} e^{−|s−s₀|/μ − L(s)/μₑ} ds / μ` for a piece `[s_a, s_b]` lying on one
/// side of `s₀` (`deeper`: the segment goes toward the back, so `s ≥ s₀`).
#[allow(clippy::too_many_arguments)]
pub fn segment_piece<T: Real>(
    s0: T,
    deeper: bool,
    mu: f64,
    exit: Exit,
    mu_e: f64,
    total_depth: T,
    s_a: T,
    s_b: T,
) -> T {
    let (im, ie) = (1.0 / mu, 1.0 / mu_e);
    let (k, b) = match (deeper, exit) {
        (true, Exit::Front) => (T::cst(-(im + ie)), s0 * im),
        (true, Exit::Back) => (T::cst(ie - im), s0 * im - total_depth * ie),
        (false, Exit::Front) => (T::cst(im - ie), -(s0 * im)),
        (false, Exit::Back) => (T::cst(im + ie), -(s0 * im) - total_depth * ie),
    };
    exp_linear_integral(k, b, s_a, s_b) * im
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Dual;

    /// Midpoint quadrature of the integrand, an independent check of the closed form.
    #[allow(clippy::too_many_arguments)]
    fn brute(s0: f64, mu: f64, exit: Exit, mu_e: f64, t: f64, a: f64, b: f64) -> f64 {
        let n = 200_000;
        let h = (b - a) / n as f64;
        (0..n)
            .map(|i| {
                let s = a + (i as f64 + 0.5) * h;
                let l = match exit {
                    Exit::Front => s,
                    Exit::Back => t - s,
                };
                (-(s - s0).abs() / mu - l / mu_e).exp() * h / mu
            })
            .sum()
    }

    #[test]
    fn closed_form_matches_quadrature_in_all_four_cases() {
        let t = 3.0;
        for &(s0, deeper, a, b) in &[
            (0.5, true, 0.5, 3.0),
            (2.5, false, 0.0, 2.5),
            (1.0, true, 1.2, 2.0),
        ] {
            for exit in [Exit::Front, Exit::Back] {
                // μ = μₑ exercises the removable singularity of Eq. 6.
                for &(mu, mu_e) in &[(0.3, 0.8), (0.7, 0.7), (0.05, 0.9), (1.0, 0.02)] {
                    let got = segment_piece(s0, deeper, mu, exit, mu_e, t, a, b);
                    let want = brute(s0, mu, exit, mu_e, t, a, b);
                    assert!(
                        (got - want).abs() <= 1e-6 * want.abs().max(1e-12),
                        "{deeper} {exit:?} μ={mu} μe={mu_e}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn semi_infinite_single_scattering() {
        // ∫_0^∞ e^{−s/μ − s/μₑ} ds/μ = μₑ/(μ + μₑ).
        let (mu, mu_e) = (0.4, 0.9);
        let got = segment_piece(0.0, true, mu, Exit::Front, mu_e, 1e3, 0.0, 1e3);
        assert!((got - mu_e / (mu + mu_e)).abs() < 1e-12);
    }

    #[test]
    fn derivative_in_the_endpoint_and_total_depth() {
        // d/dT of the back-exit integral against central differences.
        let f = |t: f64| segment_piece(0.2, true, 0.5, Exit::Back, 0.6, t, 0.2, t);
        let d = segment_piece(
            Dual::<1>::cst(0.2),
            true,
            0.5,
            Exit::Back,
            0.6,
            Dual::var(2.0, 0),
            Dual::cst(0.2),
            Dual::var(2.0, 0),
        );
        let h = 1e-6;
        let fd = (f(2.0 + h) - f(2.0 - h)) / (2.0 * h);
        assert!((d.d[0] - fd).abs() < 1e-7, "{} vs {fd}", d.d[0]);
    }
}
