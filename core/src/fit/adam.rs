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
}
