//! Small statistics helpers for Monte Carlo tests.

/// Mean and standard error of a sequence of samples.
#[derive(Clone, Copy, Debug, Default)]
pub struct Moments {
    pub n: f64,
    pub sum: f64,
    pub sum_sq: f64,
}

impl Moments {
    pub fn add(&mut self, x: f64) {
        self.n += 1.0;
        self.sum += x;
        self.sum_sq += x * x;
    }
    pub fn mean(&self) -> f64 {
        self.sum / self.n
    }
    /// The variance of one sample.
    pub fn variance(&self) -> f64 {
        let m = self.mean();
        (self.sum_sq / self.n - m * m).max(0.0) * self.n / (self.n - 1.0)
    }
    pub fn stderr(&self) -> f64 {
        (self.variance() / self.n).sqrt()
    }
}

/// `|a − b|` in units of their combined standard error.
pub fn z_score(a: f64, se_a: f64, b: f64, se_b: f64) -> f64 {
    let se = (se_a * se_a + se_b * se_b).sqrt();
    if se == 0.0 {
        if a == b {
            0.0
        } else {
            f64::INFINITY
        }
    } else {
        (a - b).abs() / se
    }
}
