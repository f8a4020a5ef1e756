//! Seeded, reproducible random numbers for Monte Carlo estimators.

use rand_core::{RngCore, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// A stream of uniform numbers in `[0, 1)`.
///
/// Streams are derived from `(seed, stream)` so that work split across threads or across
/// queries gives the same numbers whatever the split: reproducibility for a seed is part
/// of `lamina bsdf`'s contract (`cli.md`).
pub struct Sampler {
    rng: Pcg64Mcg,
}

impl Sampler {
    pub fn new(seed: u64, stream: u64) -> Self {
        // SplitMix64 of (seed, stream) gives well-separated 128-bit states.
        let a = splitmix64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let b = splitmix64(a ^ stream.wrapping_mul(0xd1b5_4a32_d192_ed03));
        let c = splitmix64(b);
        let state = ((b as u128) << 64) | (c as u128) | 1;
        Self {
            rng: Pcg64Mcg::from_seed(state.to_le_bytes()),
        }
    }

    /// A uniform number in `[0, 1)` with 53 random bits.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    #[inline]
    pub fn next_2d(&mut self) -> [f64; 2] {
        [self.next_f64(), self.next_f64()]
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.rng.next_u64()
    }
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproducible_and_uniform() {
        let mut a = Sampler::new(7, 3);
        let mut b = Sampler::new(7, 3);
        let mut c = Sampler::new(7, 4);
        let (mut sum, n) = (0.0, 100_000);
        let mut differ = false;
        for _ in 0..n {
            let x = a.next_f64();
            assert_eq!(x, b.next_f64());
            differ |= x != c.next_f64();
            assert!((0.0..1.0).contains(&x));
            sum += x;
        }
        assert!(differ);
        // Mean of U(0,1): 1/2 with standard error 1/sqrt(12 n); 5 sigma.
        assert!((sum / n as f64 - 0.5).abs() < 5.0 / (12.0 * n as f64).sqrt());
    }
}
