//! Seeded procedural noise for the example materials: lattice value noise, its fractal
//! sum, and cellular (Worley) distances. Pure functions of `(seed, position)`, so a
//! material is the same for a seed whatever its resolution or the order of evaluation.

/// SplitMix64 finalizer: a well-mixed 64-bit hash.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash of a lattice point and a seed.
#[inline]
fn hash2(seed: u64, ix: i64, iy: i64) -> u64 {
    mix64(seed ^ mix64((ix as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ mix64(iy as u64)))
}

/// A uniform number in `[0, 1)` from a hash.
#[inline]
pub(crate) fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Value noise in `[−1, 1]`, unit lattice spacing, quintic interpolation (C² smooth).
pub(crate) fn value(seed: u64, x: f64, y: f64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (x - fx, y - fy);
    let q = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (q(tx), q(ty));
    let v = |a: i64, b: i64| 2.0 * unit(hash2(seed, ix + a, iy + b)) - 1.0;
    let top = v(0, 0) + (v(1, 0) - v(0, 0)) * sx;
    let bottom = v(0, 1) + (v(1, 1) - v(0, 1)) * sx;
    top + (bottom - top) * sy
}

/// Fractal sum of `octaves` value-noise octaves (frequency ×2, amplitude ×½), normalized
/// to about `[−1, 1]`; `scale_mm` is the feature size of the first octave.
pub(crate) fn fbm(seed: u64, x: f64, y: f64, scale_mm: f64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0 / scale_mm);
    for o in 0..octaves {
        let s = mix64(seed.wrapping_add(u64::from(o) * 0x51_7cc1_b727_220a));
        // Offsets decorrelate the octaves' lattices.
        sum += amp * value(s, x * f + 17.3 * f64::from(o), y * f + 5.1 * f64::from(o));
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

/// Cellular noise: distances to the nearest and second-nearest of one jittered point per
/// unit cell, `(F1, F2)`, in cell units.
pub(crate) fn worley(seed: u64, x: f64, y: f64) -> (f64, f64) {
    let (ix, iy) = (x.floor() as i64, y.floor() as i64);
    let (mut f1, mut f2) = (f64::INFINITY, f64::INFINITY);
    for b in -1..=1 {
        for a in -1..=1 {
            let h = hash2(seed, ix + a, iy + b);
            let px = (ix + a) as f64 + 0.1 + 0.8 * unit(h);
            let py = (iy + b) as f64 + 0.1 + 0.8 * unit(mix64(h));
            let d = ((px - x).powi(2) + (py - y).powi(2)).sqrt();
            if d < f1 {
                f2 = f1;
                f1 = d;
            } else if d < f2 {
                f2 = d;
            }
        }
    }
    (f1, f2)
}

/// Hermite step from 0 at `e0` to 1 at `e1` (either order).
#[inline]
pub(crate) fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_varied() {
        let mut lo: f64 = 0.0;
        let mut hi: f64 = 0.0;
        for k in 0..2000 {
            let (x, y) = (k as f64 * 0.173, k as f64 * 0.311 - 40.0);
            let v = value(7, x, y);
            assert_eq!(v, value(7, x, y));
            assert!((-1.0..=1.0).contains(&v));
            lo = lo.min(v);
            hi = hi.max(v);
            let f = fbm(7, x, y, 3.0, 4);
            assert!((-1.0..=1.0).contains(&f));
            let (f1, f2) = worley(7, x, y);
            assert!(f1 <= f2 && f1 < 1.5);
        }
        assert!(lo < -0.5 && hi > 0.5);
        assert_ne!(value(7, 0.5, 0.5), value(8, 0.5, 0.5));
    }
}
