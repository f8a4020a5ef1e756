//! Exposure merge of a raw Bayer series into one floating-point radiance mosaic
//! (paper Sec. 4.2: "standard methods to merge the exposures into a floating-point high
//! dynamic range image", done before demosaicing, in the raw Bayer domain).
//!
//! Each photosite's sample in exposure `i` is `v_i = b + k·L·t_i + noise`, with `b` the
//! black level, `t_i` the exposure time and `L` the radiance (up to the camera's gain
//! `k`). Every unsaturated, not-too-dark sample gives an estimate `(v_i − b) / t_i`; they
//! are averaged with weights `w_i = t_i`, the inverse-variance weights under photon
//! (shot) noise, whose variance in `v` grows like `L·t_i` so that the variance of the
//! estimate falls like `L / t_i`. Samples at or above the saturation level carry no
//! information beyond a lower bound, and samples within the noise floor of black are
//! dominated by read noise and quantisation: both get weight zero.
//!
//! The result is in DN per second of exposure (black subtracted), one value per photosite.

use super::HdrError;
use crate::raw::{FloatMosaic, RawMosaic};

/// How samples are judged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MergeParams {
    /// Sensor black level, DN (subtracted from every sample).
    pub black_level_dn: f32,
    /// Samples at or above this raw value are saturated (weight 0), DN.
    pub saturation_dn: f32,
    /// Samples less than this far above black are "near black" (weight 0), DN.
    pub noise_floor_dn: f32,
}

impl MergeParams {
    /// Defaults for a sensor with `bits` significant bits: saturation at 95 % of full
    /// scale (sensors compress before they clip), noise floor 4 DN per 10 bits.
    pub fn for_bits(bits: u8, black_level_dn: f32) -> Self {
        let max = if bits >= 16 {
            65535.0
        } else {
            ((1u32 << bits) - 1) as f32
        };
        Self {
            black_level_dn,
            saturation_dn: 0.95 * max,
            noise_floor_dn: 4.0 * (max / 1023.0).max(1.0 / 4.0),
        }
    }
}

/// One frame of an exposure series.
#[derive(Clone, Copy, Debug)]
pub struct Exposure<'a> {
    pub mosaic: &'a RawMosaic,
    /// Exposure time actually used by the camera, µs.
    pub exposure_us: f64,
}

/// Number of photosites at or above `saturation_dn`.
pub fn count_saturated(mosaic: &RawMosaic, saturation_dn: f32) -> usize {
    mosaic
        .data
        .iter()
        .filter(|&&v| v as f32 >= saturation_dn)
        .count()
}

/// Merges an exposure series (any order) into a radiance mosaic in DN/s.
///
/// Where no sample of a photosite is usable, the best bound is kept: the longest
/// unsaturated exposure's estimate (a dark pixel: that is the least noisy), or if every
/// sample is saturated, the shortest exposure's (a lower bound on the radiance).
pub fn merge_exposures(
    frames: &[Exposure<'_>],
    params: &MergeParams,
) -> Result<FloatMosaic, HdrError> {
    let first = frames.first().ok_or(HdrError::EmptySeries)?;
    let (w, h, pattern) = (
        first.mosaic.width,
        first.mosaic.height,
        first.mosaic.pattern,
    );
    for (i, f) in frames.iter().enumerate() {
        if f.mosaic.width != w || f.mosaic.height != h || f.mosaic.pattern != pattern {
            return Err(HdrError::MismatchedFrame {
                index: i,
                detail: format!(
                    "{}x{} {:?} vs {}x{} {:?}",
                    f.mosaic.width, f.mosaic.height, f.mosaic.pattern, w, h, pattern
                ),
            });
        }
        if !(f.exposure_us.is_finite() && f.exposure_us > 0.0) {
            return Err(HdrError::BadExposure {
                index: i,
                exposure_us: f.exposure_us,
            });
        }
        if f.mosaic.data.len() != w * h {
            return Err(HdrError::MismatchedFrame {
                index: i,
                detail: format!("{} samples for {}x{}", f.mosaic.data.len(), w, h),
            });
        }
    }
    // Sort by exposure so the fallbacks are simple to pick.
    let mut order: Vec<&Exposure<'_>> = frames.iter().collect();
    order.sort_by(|a, b| a.exposure_us.total_cmp(&b.exposure_us));
    let times_s: Vec<f64> = order.iter().map(|f| f.exposure_us * 1e-6).collect();
    let b = params.black_level_dn as f64;
    let sat = params.saturation_dn;
    let floor = params.black_level_dn + params.noise_floor_dn;

    let mut data = vec![0.0f32; w * h];
    let merge_px = |i: usize| -> f32 {
        let mut sum_w = 0.0f64;
        let mut sum = 0.0f64;
        let mut longest_unsat: Option<usize> = None;
        for (k, f) in order.iter().enumerate() {
            let v = f.mosaic.data[i] as f32;
            if v >= sat {
                continue;
            }
            longest_unsat = Some(k);
            if v <= floor {
                continue;
            }
            let t = times_s[k];
            // w = t; estimate (v − b)/t, so w·estimate = v − b.
            sum_w += t;
            sum += v as f64 - b;
        }
        if sum_w > 0.0 {
            (sum / sum_w) as f32
        } else {
            let k = longest_unsat.unwrap_or(0);
            ((order[k].mosaic.data[i] as f64 - b) / times_s[k]) as f32
        }
    };
    crate::par::for_each_indexed(&mut data, |i, out| *out = merge_px(i));
    Ok(FloatMosaic {
        width: w,
        height: h,
        pattern,
        data,
    })
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::math::Sampler;
    use crate::raw::CfaPattern;

    fn gauss(s: &mut Sampler) -> f64 {
        let [u1, u2] = s.next_2d();
        (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A 10-bit sensor, black level 64 DN, Gaussian read noise; radiance spans 5 decades.
    #[test]
    fn recovers_known_radiance_with_saturation() {
        let (w, h) = (64usize, 48usize);
        let black = 64.0f64;
        let sigma_dn = 1.5f64;
        let max = 1023.0f64;
        // Radiance in DN/s: log-uniform from 2 to 2e5 DN/s across the image.
        let radiance: Vec<f64> = (0..w * h)
            .map(|i| 2.0 * 10f64.powf(5.0 * i as f64 / (w * h - 1) as f64))
            .collect();
        let times_us: Vec<f64> = (0..12).map(|k| 2e6 / 2f64.powi(k)).collect();
        let mut rng = Sampler::new(7, 0);
        let mosaics: Vec<RawMosaic> = times_us
            .iter()
            .map(|&t| {
                let data = radiance
                    .iter()
                    .map(|&l| {
                        let v = black + l * t * 1e-6 + sigma_dn * gauss(&mut rng);
                        v.round().clamp(0.0, max) as u16
                    })
                    .collect();
                RawMosaic::new(w, h, CfaPattern::Rggb, 10, data).unwrap()
            })
            .collect();
        let frames: Vec<Exposure> = mosaics
            .iter()
            .zip(&times_us)
            .map(|(m, &t)| Exposure {
                mosaic: m,
                exposure_us: t,
            })
            .collect();
        let params = MergeParams::for_bits(10, black as f32);
        let hdr = merge_exposures(&frames, &params).unwrap();

        // The longest exposure saturates most of the image: the merge must not be fooled.
        assert!(count_saturated(&mosaics[0], params.saturation_dn) > w * h / 2);
        let mut chi2 = 0.0;
        let mut n = 0usize;
        for (i, &l) in radiance.iter().enumerate() {
            // Predicted standard error of the weighted mean: the usable exposures are those
            // with b + floor < v < sat; sd = sqrt(n·σ_eff²) / Σt with σ_eff² = σ² + 1/12
            // (read noise and rounding).
            // The exposures the merge used are those whose sample fell inside the
            // thresholds; skip pixels where one is expected within 4σ of saturation
            // (whether it is used there is a coin flip that biases the mean).
            let sat_dn = params.saturation_dn as f64;
            if times_us
                .iter()
                .any(|t| (black + l * t * 1e-6 - sat_dn).abs() < 4.0 * sigma_dn)
            {
                continue;
            }
            let used: Vec<f64> = times_us
                .iter()
                .zip(&mosaics)
                .filter(|(_, m)| {
                    let v = m.data[i] as f32;
                    v < params.saturation_dn && v > params.black_level_dn + params.noise_floor_dn
                })
                .map(|(t, _)| t * 1e-6)
                .collect();
            if used.is_empty() {
                continue;
            }
            let sum_t: f64 = used.iter().sum();
            let sd = ((used.len() as f64) * (sigma_dn * sigma_dn + 1.0 / 12.0)).sqrt() / sum_t;
            let z = (hdr.data[i] as f64 - l) / sd;
            assert!(
                z.abs() < 5.5,
                "pixel {i}: L = {l}, got {}, z = {z}",
                hdr.data[i]
            );
            chi2 += z * z;
            n += 1;
        }
        assert!(n > w * h * 9 / 10, "only {n} pixels checked");
        // Mean z² ≈ 1 (5 sigma band of a chi² mean over n samples: sd = sqrt(2/n)).
        let mean_chi2 = chi2 / n as f64;
        assert!(
            (mean_chi2 - 1.0).abs() < 5.0 * (2.0 / n as f64).sqrt() + 0.1,
            "mean z² = {mean_chi2}"
        );
    }

    #[test]
    fn fallbacks_for_all_saturated_and_all_dark() {
        let m_long = RawMosaic::new(2, 1, CfaPattern::Rggb, 10, vec![1023, 64]).unwrap();
        let m_short = RawMosaic::new(2, 1, CfaPattern::Rggb, 10, vec![1023, 65]).unwrap();
        let frames = [
            Exposure {
                mosaic: &m_long,
                exposure_us: 1e6,
            },
            Exposure {
                mosaic: &m_short,
                exposure_us: 5e5,
            },
        ];
        let hdr = merge_exposures(&frames, &MergeParams::for_bits(10, 64.0)).unwrap();
        // All saturated: lower bound from the shortest exposure, (1023 − 64) / 0.5 s.
        assert!((hdr.data[0] - 1918.0).abs() < 1e-3);
        // All within the noise floor: the longest exposure's estimate, (64 − 64) / 1 s.
        assert_eq!(hdr.data[1], 0.0);
    }

    #[test]
    fn bad_series_are_errors() {
        assert!(matches!(
            merge_exposures(&[], &MergeParams::for_bits(10, 0.0)),
            Err(HdrError::EmptySeries)
        ));
        let a = RawMosaic::new(2, 1, CfaPattern::Rggb, 10, vec![1, 2]).unwrap();
        let b = RawMosaic::new(1, 2, CfaPattern::Rggb, 10, vec![1, 2]).unwrap();
        let r = merge_exposures(
            &[
                Exposure {
                    mosaic: &a,
                    exposure_us: 1.0,
                },
                Exposure {
                    mosaic: &b,
                    exposure_us: 2.0,
                },
            ],
            &MergeParams::for_bits(10, 0.0),
        );
        assert!(matches!(r, Err(HdrError::MismatchedFrame { index: 1, .. })));
        let r = merge_exposures(
            &[Exposure {
                mosaic: &a,
                exposure_us: 0.0,
            }],
            &MergeParams::for_bits(10, 0.0),
        );
        assert!(matches!(r, Err(HdrError::BadExposure { .. })));
    }
}
