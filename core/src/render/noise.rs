//! A camera noise model for simulated captures: shot noise and read noise.
//!
//! An HDR capture merges an exposure series chosen so that the brightest pixels are just
//! below saturation (paper Sec. 4.2), so noise is relative to each image's peak `v_peak`
//! (its 99.9th percentile): a pixel of radiance `v` gets Gaussian noise of variance
//! `σ² · v_peak · v` (shot noise, Poisson in photo-electrons) plus `(σ · v_peak / 100)²`
//! (read noise), clamped at 0 since radiance is not negative. `σ` is thus the relative
//! noise at the peak: `--noise 0.01` is 1 %.

use crate::image::RgbImage;
use crate::math::Sampler;

/// Add noise of level `sigma` to `img` in place, reproducibly for `(seed, stream)`.
pub fn add_camera_noise(img: &mut RgbImage, sigma: f64, seed: u64, stream: u64) {
    if sigma <= 0.0 {
        return;
    }
    let mut v: Vec<f32> = img
        .data
        .iter()
        .flat_map(|p| *p)
        .filter(|x| *x > 0.0)
        .collect();
    if v.is_empty() {
        return;
    }
    let k = ((v.len() as f64 * 0.999) as usize).min(v.len() - 1);
    let (_, peak, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    let peak = f64::from(*peak);
    let read_sd = sigma * peak / 100.0;
    let mut rng = Sampler::new(seed, stream);
    for p in &mut img.data {
        for c in p.iter_mut() {
            let x = f64::from(*c);
            let sd = (sigma * sigma * peak * x.max(0.0) + read_sd * read_sd).sqrt();
            // Box–Muller.
            let [u1, u2] = rng.next_2d();
            let n = (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            *c = (x + sd * n).max(0.0) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_stated_variance() {
        let mut img = RgbImage::new(200, 200);
        for (i, p) in img.data.iter_mut().enumerate() {
            *p = if i % 2 == 0 { [1.0; 3] } else { [0.25; 3] };
        }
        let clean = img.clone();
        add_camera_noise(&mut img, 0.02, 1, 2);
        // Peak 1: at v = 0.25 the variance is 0.02²·0.25 + (0.02/100)².
        let mut s2 = 0.0;
        let mut n = 0.0;
        for (a, b) in img.data.iter().zip(&clean.data).skip(1).step_by(2) {
            for c in 0..3 {
                s2 += f64::from(a[c] - b[c]).powi(2);
                n += 1.0;
            }
        }
        let want = 0.02f64.powi(2) * 0.25 + (0.02f64 / 100.0).powi(2);
        let got = s2 / n;
        // The variance estimate from 60k samples has relative error sqrt(2/n) ≈ 0.6 %.
        assert!(
            (got / want - 1.0).abs() < 5.0 * (2.0 / n).sqrt(),
            "{got} vs {want}"
        );
        assert!(img.data.iter().flatten().all(|x| *x >= 0.0));
    }
}
