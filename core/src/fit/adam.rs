//! Adam (Kingma & Ba 2015) over a flat parameter vector: the optimiser of every
//! gradient-based phase (heights in "large steps" space, layered textures, globals).

use serde::{Deserialize, Serialize};

/// Adam's state for `n` parameters.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Adam {
    pub learning_rate: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// "Uniform" Adam (Nicolet et al. 2021, Sec. 5): every coordinate is divided by the
    /// *largest* second-moment estimate instead of its own, so the step keeps the direction
    /// of the (preconditioned) gradient — per-coordinate scaling would undo a "large
    /// steps" reparametrisation by boosting the components it damps.
    pub uniform: bool,
    m: Vec<f64>,
    v: Vec<f64>,
    t: u32,
}

impl Adam {
    pub fn new(n: usize, learning_rate: f64) -> Self {
        Self {
            learning_rate,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-12,
            uniform: false,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// The number of parameters.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// One step: `x ← x − lr · m̂ / (√v̂ + ε)`. Non-finite gradient entries are skipped.
    pub fn step(&mut self, x: &mut [f64], grad: &[f64]) {
        self.t += 1;
        let b1t = 1.0 - self.beta1.powi(self.t as i32);
        let b2t = 1.0 - self.beta2.powi(self.t as i32);
        for (k, &g) in grad.iter().enumerate().take(x.len()) {
            if !g.is_finite() {
                continue;
            }
            self.m[k] = self.beta1 * self.m[k] + (1.0 - self.beta1) * g;
            self.v[k] = self.beta2 * self.v[k] + (1.0 - self.beta2) * g * g;
        }
        let v_max = if self.uniform {
            self.v.iter().cloned().fold(0.0, f64::max)
        } else {
            0.0
        };
        for (k, xk) in x.iter_mut().enumerate().take(grad.len()) {
            let mh = self.m[k] / b1t;
            let vh = if self.uniform { v_max } else { self.v[k] } / b2t;
            *xk -= self.learning_rate * mh / (vh.sqrt() + self.eps);
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.t
    }
}

/// A learning rate's schedule factor at step `it` of `iterations`: 1 for the first
/// fraction `hold` of the steps, then geometric down to `final_fraction` at the last step
/// (`hold` 0: from the first). Adam's normalised steps keep their size however small the
/// gradient, so a fit whose gradients are noisy would otherwise shake to its end; the
/// geometric fall shrinks that jitter by the same factor per step. `hold` is clamped to
/// `[0, 0.99]` so the fall always has a step, and `final_fraction` to `[1e-6, 1]`.
pub fn decay_factor(it: usize, iterations: usize, final_fraction: f64, hold: f64) -> f64 {
    let frac = it as f64 / (iterations.max(2) - 1) as f64;
    let hold = hold.clamp(0.0, 0.99);
    let past = ((frac - hold) / (1.0 - hold)).clamp(0.0, 1.0);
    final_fraction.clamp(1e-6, 1.0).powf(past)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_badly_scaled_quadratic() {
        let mut x = vec![3.0, -2.0];
        let mut opt = Adam::new(2, 0.05);
        for _ in 0..2000 {
            let g = [2.0 * 100.0 * x[0], 2.0 * 0.01 * (x[1] - 1.0)];
            opt.step(&mut x, &g);
        }
        assert!(x[0].abs() < 0.05 && (x[1] - 1.0).abs() < 0.05, "{x:?}");
    }

    /// The schedule starts at 1, holds, and ends at the final fraction on the last step.
    #[test]
    fn the_decay_holds_then_falls_geometrically_to_its_end() {
        assert_eq!(decay_factor(0, 11, 0.1, 0.0), 1.0);
        assert!((decay_factor(10, 11, 0.1, 0.0) - 0.1).abs() < 1e-12);
        assert!((decay_factor(5, 11, 0.1, 0.0) - 0.1f64.sqrt()).abs() < 1e-12);
        // Held for half the steps, then the same fall over the other half.
        assert_eq!(decay_factor(5, 11, 0.1, 0.5), 1.0);
        assert!((decay_factor(10, 11, 0.1, 0.5) - 0.1).abs() < 1e-12);
        assert!((decay_factor(8, 11, 0.1, 0.5) - 0.1f64.powf(0.6)).abs() < 1e-12);
        // A hold of the whole run is clamped so the last step still reaches the end.
        assert!((decay_factor(10, 11, 0.1, 1.0) - 0.1).abs() < 1e-12);
    }
}
