//! Numbers, vectors and random numbers shared by every model.
//!
//! The appearance models are written once, generic over [`Real`], so that the same code
//! gives plain values (`f64`) and forward-mode derivatives ([`Dual`]). Forward mode keeps
//! memory constant however long a light path is, which is what the layered model needs
//! (the paper's reverse-mode graph for 32-bounce paths was its bottleneck, Sec. 7).

mod dual;
mod lanes;
mod real;
mod rng;
mod vec3;

pub use dual::Dual;
pub use lanes::Lanes;
pub use real::Real;
pub use rng::Sampler;
pub use vec3::V3;

/// `(e^x − 1) / x`, stable near `x = 0` (its limit there is 1).
///
/// Every closed-form integral of an exponential over an interval in this crate is written
/// as `length · exprel(rate · length)`, which stays finite when the rate vanishes.
pub fn exprel<T: Real>(x: T) -> T {
    x.exprel()
}

/// [`exprel`] for one value (lane types call it per lane).
pub(crate) fn exprel_generic<T: Real>(x: T) -> T {
    if x.val().abs() < 1e-4 {
        // 1 + x/2 + x²/6 + x³/24: truncation error below 1e-17 for |x| < 1e-4.
        T::cst(1.0) + x * (T::cst(0.5) + x * (T::cst(1.0 / 6.0) + x * T::cst(1.0 / 24.0)))
    } else {
        (x.exp() - T::cst(1.0)) / x
    }
}

/// `⌊x⌋` as an index: 0 for negative `x` and NaN, saturating at `usize::MAX`.
///
/// The same value as `x.floor() as usize`, for every `x`: the cast truncates towards zero
/// and saturates, which is the floor wherever it is not clamped to 0. Without the floor:
/// on baseline x86-64 (no SSE4.1, the portable target) `f64::floor` is a call into libm,
/// and the texel and table lookups of the geometry and basic phases spent ~4 % of
/// their time in it (`BENCHMARKS.md`).
#[inline]
pub fn floor_index(x: f64) -> usize {
    x as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exprel_matches_definition_and_limit() {
        for &x in &[-30.0f64, -2.0, -1e-3, -1e-5, 0.0, 1e-6, 1e-3, 0.5, 3.0] {
            let want = if x == 0.0 { 1.0 } else { x.exp_m1() / x };
            assert!(
                (exprel(x) - want).abs() <= 1e-12 * want.abs().max(1.0),
                "x = {x}"
            );
        }
        // Derivative of exprel at 0 is 1/2.
        let d = exprel(Dual::<1>::var(0.0, 0));
        assert!((d.d[0] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn floor_index_is_the_floor_cast_to_an_index() {
        let mut rng = Sampler::new(3, 0);
        let special = [
            -1e300,
            -2.5,
            -1.0,
            -0.5,
            -0.0,
            0.0,
            1e-300,
            0.5,
            0.999_999,
            1.0,
            2.0,
            3.7,
            4096.0,
            1e19,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        let random = (0..10_000).map(|_| 600.0 * rng.next_f64() - 100.0);
        for x in special.into_iter().chain(random) {
            assert_eq!(floor_index(x), x.floor() as usize, "x = {x}");
        }
    }
}
