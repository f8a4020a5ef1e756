//! Tick values and labels for the reports' logarithmic axes (the loss curves, the
//! sensitivity plot).
//!
//! plotters places a log axis's labels at powers of ten and some of their multiples, so a
//! curve that spans less than about a decade — a basic phase whose loss moves by a tenth,
//! a layered phase between 0.001 and 0.01 — gets one label or none and cannot be read.
//! These ticks are chosen for the data's range instead: the first of `1`, `1 2 5`,
//! `1 … 9` (times the powers of ten) that puts at least three ticks inside it, and on a
//! range narrower than that, evenly spaced round values.

use plotters::coord::combinators::{BindKeyPoints, IntoLogRange, LogCoord, WithKeyPoints};

/// The fewest ticks an axis should carry to be read.
const MIN_TICKS: usize = 3;

/// Tick values inside `[lo, hi]` (`0 < lo < hi`, finite) for a logarithmic axis,
/// ascending; empty when the range is not such.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return Vec::new();
    }
    let first = lo.log10().floor() as i32;
    let last = hi.log10().ceil() as i32;
    for mantissas in [
        &[1.0][..],
        &[1.0, 2.0, 5.0],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
    ] {
        let ticks: Vec<f64> = (first..=last)
            .flat_map(|e| mantissas.iter().map(move |m| decimal(*m, e)))
            .filter(|v| (lo..=hi).contains(v))
            .collect();
        if ticks.len() >= MIN_TICKS {
            return ticks;
        }
    }
    linear_ticks(lo, hi)
}

/// `m · 10^e`, correctly rounded (a product with `powi` can miss a range's exact end).
fn decimal(m: f64, e: i32) -> f64 {
    format!("{m}e{e}").parse().unwrap_or(m * 10f64.powi(e))
}

/// Round, evenly spaced values inside `[lo, hi]`: a step of 1, 2 or 5 times a power of
/// ten, the largest that gives at least `MIN_TICKS` of them.
fn linear_ticks(lo: f64, hi: f64) -> Vec<f64> {
    // The span's own order: 10^e ≤ hi - lo < 10^(e+1).
    let e = (hi - lo).log10().floor() as i32;
    for (m, exponent) in [(5.0, e), (2.0, e), (1.0, e), (5.0, e - 1)] {
        let ticks = multiples(lo, hi, m, exponent);
        if ticks.len() >= MIN_TICKS {
            return ticks;
        }
    }
    // A step of 2 · 10^(e-1) is at most a fifth of the span, so at least four multiples
    // of it lie inside: the search ends here.
    multiples(lo, hi, 2.0, e - 1)
}

/// The multiples `k · m · 10^exponent` inside `[lo, hi]`, each written exactly.
fn multiples(lo: f64, hi: f64, m: f64, exponent: i32) -> Vec<f64> {
    let step = decimal(m, exponent);
    let start = (lo / step - 1e-9).ceil() as i64;
    let end = (hi / step + 1e-9).floor() as i64;
    (start..=end)
        .map(|k| decimal(k as f64 * m, exponent))
        .filter(|v| (lo..=hi).contains(v))
        .collect()
}

/// A logarithmic axis over a range: its ticks and the significant digits their labels
/// need.
pub struct LogTicks {
    lo: f64,
    hi: f64,
    /// The tick values, ascending ([`log_ticks`]).
    values: Vec<f64>,
    digits: usize,
}

impl LogTicks {
    /// The ticks of an axis over `[lo, hi]`.
    pub fn new(lo: f64, hi: f64) -> Self {
        let values = log_ticks(lo, hi);
        // The fewest significant digits that write every tick exactly (they are round
        // values, so a few at most), the same count for every label of the axis.
        let digits = (1..=4)
            .find(|&d| {
                values.iter().all(|v| {
                    let back: f64 = format_digits(*v, d).parse().unwrap_or(f64::NAN);
                    (back - v).abs() <= 1e-9 * v.abs()
                })
            })
            .unwrap_or(4);
        Self {
            lo,
            hi,
            values,
            digits,
        }
    }

    /// The plotters coordinate of the axis: logarithmic over the range, ticked at
    /// its values (label them with [`Self::label`]).
    pub fn coord(&self) -> WithKeyPoints<LogCoord<f64>> {
        (self.lo..self.hi)
            .log_scale()
            .with_key_points(self.values.clone())
    }

    /// The label of the value `v`.
    pub fn label(&self, v: f64) -> String {
        format_digits(v, self.digits)
    }
}

/// `v` to `digits` significant digits: fixed-point from 1e-4 to 1e5, scientific beyond.
fn format_digits(v: f64, digits: usize) -> String {
    if !(v.is_finite() && v > 0.0) {
        return format!("{v}");
    }
    let digits = digits.max(1);
    if (1e-4..1e5).contains(&v) {
        let decimals = (digits as i32 - 1 - v.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        let decimals = digits - 1;
        format!("{v:.decimals$e}")
    }
}

/// Whether an SVG drawn by plotters carries the axis label `label` (plotters writes each
/// label's text on a line of its own). For the plots' tests.
#[cfg(test)]
pub fn svg_has_label(svg: &str, label: &str) -> bool {
    svg.contains(&format!("\n{label}\n"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The labels an axis over `[lo, hi]` gets.
    fn labels(lo: f64, hi: f64) -> Vec<String> {
        let t = LogTicks::new(lo, hi);
        t.values.iter().map(|v| t.label(*v)).collect()
    }

    /// Every range a loss curve can have gets at least three ticks, all inside it,
    /// ascending, with labels that differ.
    #[test]
    fn every_range_gets_three_distinct_labelled_ticks() {
        for (lo, hi) in [
            (1e-6, 1.0),
            (0.0008, 0.011),
            (0.0045, 0.0052),
            (0.00456, 0.00459),
            (0.02, 0.03),
            (3.0, 300.0),
            (1.2e-7, 1.5e-7),
        ] {
            let t = log_ticks(lo, hi);
            assert!(t.len() >= MIN_TICKS, "{lo}..{hi}: {t:?}");
            assert!(t.iter().all(|v| (lo..=hi).contains(v)), "{lo}..{hi}: {t:?}");
            assert!(t.windows(2).all(|w| w[0] < w[1]), "{lo}..{hi}: {t:?}");
            let l = labels(lo, hi);
            let mut distinct = l.clone();
            distinct.dedup();
            assert_eq!(distinct.len(), l.len(), "{lo}..{hi}: {l:?}");
        }
    }

    /// The linear search's last step always puts three in: spans from just over a power
    /// of ten to just under the next, at offsets across several decades.
    #[test]
    fn the_linear_search_always_ends_with_three_ticks() {
        for e in -6..=3 {
            for k in 0..=90 {
                let span = 10f64.powi(e) * (1.0 + k as f64 * 0.1);
                for lo in [1e-7, 0.0123, 0.5, 1.05, 7.7, 123.4] {
                    let t = linear_ticks(lo, lo + span);
                    assert!(t.len() >= MIN_TICKS, "{lo} + {span}: {t:?}");
                }
            }
        }
    }

    /// Wide ranges keep the decades; a decade gets 1-2-5; a narrow range round steps.
    #[test]
    fn ticks_are_the_round_values_a_reader_expects() {
        assert_eq!(
            labels(1e-6, 1.0),
            ["1e-6", "1e-5", "0.0001", "0.001", "0.01", "0.1", "1"]
        );
        assert_eq!(labels(0.0008, 0.011), ["0.001", "0.002", "0.005", "0.01"]);
        assert_eq!(
            labels(0.0045, 0.0052),
            ["0.0046", "0.0048", "0.0050", "0.0052"]
        );
        assert_eq!(labels(0.02, 0.03), ["0.020", "0.025", "0.030"]);
        // No step of the span's own order puts three inside; a tenth of it does.
        assert_eq!(labels(1.05, 2.95), ["1.5", "2.0", "2.5"]);
        assert_eq!(
            labels(1.2e-7, 1.5e-7),
            ["1.2e-7", "1.3e-7", "1.4e-7", "1.5e-7"]
        );
        assert!(log_ticks(0.0, 1.0).is_empty());
        assert!(log_ticks(1.0, f64::NAN).is_empty());
    }
}
