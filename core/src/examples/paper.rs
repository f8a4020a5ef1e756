//! `example:paper`: a printed sheet of thin office paper (see the module doc of `examples`).
//!
//! An 86 mm × 98 mm sheet, rotated a few degrees and offset a little on the object plane.
//! Paper is a felt of cellulose fibres: its local mass (hence optical thickness, and the
//! share of light reflected rather than transmitted) varies with the flocculation of the
//! fibres ("formation", a few-mm blotchy texture) and with the individual fibres, which
//! are stamped as line segments 0.6–3 mm long, mostly along the machine direction (the
//! sheet's long axis). Fibres also carry a little absorption of their own.
//!
//! The print (front side): lines of pseudo-text in black, a red headline, a blue ring and
//! a cyan/magenta/yellow/black patch strip. Ink replaces the paper's reflectance by its
//! own on the front; through the sheet it acts as a filter, whose transmittance is the
//! square root of the ratio of inked to bare reflectance (light crosses the ink once when
//! transmitted, twice when reflected), and it darkens the back a little (show-through).
//! Ink coverage is supersampled 3 × 3 per texel, so small print stays smooth.

use super::noise::{fbm, mix64, unit};
use super::{lerp3, per_texel, Texel, EXAMPLE_PLANE};
use crate::math::Sampler;

pub(crate) const BASIC_GLOBALS: [(&str, f64); 3] = [
    ("roughness_front", 0.55),
    ("roughness_back", 0.6),
    ("ior", 1.5),
];
pub(crate) const LAYERED_GLOBALS: [(&str, f64); 5] = [
    ("roughness_front", 0.55),
    ("roughness_back", 0.6),
    ("g_front", 0.2),
    ("g_back", 0.2),
    ("ior", 1.5),
];

const PAPER_DIFFUSE_FRONT: [f64; 3] = [0.74, 0.74, 0.72];
const PAPER_DIFFUSE_BACK: [f64; 3] = [0.70, 0.70, 0.68];
const PAPER_TRANSMISSION: [f64; 3] = [0.20, 0.20, 0.19];
const PAPER_ALBEDO_FRONT: [f64; 3] = [0.995, 0.995, 0.994];
const PAPER_ALBEDO_BACK: [f64; 3] = [0.994, 0.994, 0.993];
const PAPER_THICKNESS: [f64; 3] = [3.5, 3.5, 3.5];
/// Single-scattering albedo of a front layer soaked with black ink (reflects ≈ 0.06).
const INK_ALBEDO_BLACK: f64 = 0.4;

/// Inks by reflectance (linear sRGB) on this paper.
const INKS: [[f64; 3]; 6] = [
    [0.03, 0.03, 0.035], // black
    [0.70, 0.08, 0.07],  // red
    [0.05, 0.12, 0.55],  // blue
    [0.08, 0.45, 0.70],  // cyan
    [0.65, 0.10, 0.40],  // magenta
    [0.75, 0.68, 0.06],  // yellow
];

struct Sheet {
    cos_t: f64,
    sin_t: f64,
    centre: [f64; 2],
    half: [f64; 2],
    bend: f64,
    seed: u64,
}

impl Sheet {
    fn new(seed: u64) -> Self {
        let mut r = Sampler::new(seed, 0x9a9e);
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * r.next_f64();
        let theta = u(-4.0, 4.0).to_radians();
        Self {
            cos_t: theta.cos(),
            sin_t: theta.sin(),
            centre: [u(-1.5, 1.5), u(-1.5, 1.5)],
            half: [43.0, 49.0],
            bend: u(0.3, 0.7),
            seed: mix64(seed ^ 0x5ee7),
        }
    }
    /// Sheet coordinates (mm; u right, v up along the long side) of world `(x, y)`.
    fn local(&self, x: f64, y: f64) -> [f64; 2] {
        let (dx, dy) = (x - self.centre[0], y - self.centre[1]);
        [
            self.cos_t * dx + self.sin_t * dy,
            -self.sin_t * dx + self.cos_t * dy,
        ]
    }
    fn world(&self, u: f64, v: f64) -> [f64; 2] {
        [
            self.centre[0] + self.cos_t * u - self.sin_t * v,
            self.centre[1] + self.sin_t * u + self.cos_t * v,
        ]
    }
}

#[inline]
fn h3(seed: u64, a: i64, b: i64, c: i64) -> u64 {
    mix64(seed ^ mix64((a as u64) ^ mix64((b as u64) ^ mix64(c as u64))))
}

/// The ink at sheet point `(u, v)` (mm), as an index into [`INKS`].
fn ink_at(seed: u64, u: f64, v: f64) -> Option<usize> {
    // Blue ring.
    let rr = ((u - 22.0).powi(2) + (v + 30.0).powi(2)).sqrt();
    if (rr - 8.0).abs() < 0.75 {
        return Some(2);
    }
    // CMYK patch strip.
    if (-44.0..=-37.0).contains(&v) && (-35.0..=-1.0).contains(&u) {
        let k = ((u + 35.0) / 8.5).floor();
        if (u + 35.0) - 8.5 * k <= 7.0 {
            return Some([3, 4, 5, 0][(k as usize).min(3)]);
        }
        return None;
    }
    // Headline: bold pseudo-letters, 4 mm tall, in red.
    if (38.0..=42.0).contains(&v) {
        return text_line(seed ^ 0x4ead, -1, u, v - 38.0, 2.6, 4.0, 0.7, 18.0).then_some(1);
    }
    // Body text: lines 4 mm apart, x-height 1.6 mm, a paragraph break after line 6.
    if (-22.0..=34.0).contains(&v) {
        let line = ((34.0 - v) / 4.0).floor() as i64;
        if line == 6 {
            return None;
        }
        let base = 34.0 - 4.0 * (line as f64 + 1.0) + 1.2;
        // Paragraphs end short.
        let line_end = if line == 5 || line == 13 { 5.0 } else { 35.0 };
        return text_line(seed, line, u, v - base, 1.15, 1.6, 0.22, line_end).then_some(0);
    }
    None
}

/// A line of pseudo-text from `u = −35` mm to `line_end`: words of 2–9 letters of width
/// `letter_w` separated by one letter's gap, letters `height` tall (a quarter of them
/// with an ascender of 0.375 × height), strokes `stroke` wide; `y` is the height above
/// the baseline.
#[allow(clippy::too_many_arguments)]
fn text_line(
    seed: u64,
    line: i64,
    u: f64,
    y: f64,
    letter_w: f64,
    height: f64,
    stroke: f64,
    line_end: f64,
) -> bool {
    if !(-35.0..=line_end).contains(&u) || !(0.0..=1.375 * height).contains(&y) {
        return false;
    }
    let mut start = -35.0;
    let mut k = 0;
    while start < line_end {
        let letters = 2 + (unit(h3(seed, line, k, 0)) * 8.0) as i64;
        let end = start + letters as f64 * letter_w;
        if u < start {
            return false;
        }
        if u <= end {
            let x = u - start;
            let li = (x / letter_w).floor() as i64;
            let tall = unit(h3(seed, line, k, li + 1)) < 0.25;
            let h = if tall { 1.375 * height } else { height };
            return glyph(
                h3(seed, line, k, li),
                x - li as f64 * letter_w,
                y,
                letter_w,
                h,
                stroke,
            );
        }
        start = end + letter_w;
        k += 1;
    }
    false
}

/// A pseudo-glyph in a `cell_w × cell_h` cell (letter gap included) at local `(x, y)`:
/// strokes of width `stroke` chosen by the hash — a left stem, a right stem, a top, a
/// middle and a bottom bar.
fn glyph(h: u64, x: f64, y: f64, cell_w: f64, cell_h: f64, stroke: f64) -> bool {
    let gap = 0.2 * cell_w;
    let w = cell_w - gap;
    if x > w || x < 0.0 || y < 0.0 || y > cell_h {
        return false;
    }
    let bits = mix64(h) | 1; // the left stem is always there
    let left = x < stroke;
    let right = x > w - stroke && bits & 2 != 0;
    let bottom = y < stroke && bits & 4 != 0;
    let top = y > cell_h - stroke && bits & 8 != 0;
    let mid = (y - 0.5 * cell_h).abs() < 0.5 * stroke && bits & 16 != 0;
    left || right || bottom || top || mid
}

/// Fibre length per texel (mm of fibre), stamped from the seeded fibre population.
fn stamp_fibres(sheet: &Sheet, w: usize, h: usize) -> Vec<f64> {
    let p = EXAMPLE_PLANE;
    let mut d = vec![0.0; w * h];
    let area = 4.0 * sheet.half[0] * sheet.half[1];
    // About 14 fibres per mm²: dense enough that formation and fibres both show.
    let count = (14.0 * area) as usize;
    let mut r = Sampler::new(sheet.seed, 0xf1b5e);
    let texel_mm = (p.max[1] - p.min[1]) / h as f64;
    let step = 0.5 * texel_mm;
    for _ in 0..count {
        let u = (2.0 * r.next_f64() - 1.0) * sheet.half[0];
        let v = (2.0 * r.next_f64() - 1.0) * sheet.half[1];
        // Orientation: 60 % within ±30° of the machine direction (v), the rest uniform.
        let angle = if r.next_f64() < 0.6 {
            std::f64::consts::FRAC_PI_2 + (r.next_f64() - 0.5) * std::f64::consts::FRAC_PI_3
        } else {
            r.next_f64() * std::f64::consts::PI
        };
        let len = 0.6 + 2.4 * r.next_f64() * r.next_f64();
        let (ca, sa) = (angle.cos(), angle.sin());
        let n = (len / step).ceil().max(1.0) as usize;
        let dl = len / n as f64;
        for k in 0..n {
            let t = (k as f64 + 0.5) * dl - 0.5 * len;
            let (uu, vv) = (u + t * ca, v + t * sa);
            if uu.abs() > sheet.half[0] || vv.abs() > sheet.half[1] {
                continue;
            }
            let [x, y] = sheet.world(uu, vv);
            let [tu, tv] = p.mm_to_texel(x, y, w, h);
            if tu >= 0.0 && tv >= 0.0 {
                let (i, j) = (tu as usize, tv as usize);
                if i < w && j < h {
                    d[j * w + i] += dl;
                }
            }
        }
    }
    d
}

pub(crate) fn generate(seed: u64, w: usize, h: usize) -> Vec<Texel> {
    let sheet = Sheet::new(seed);
    let p = EXAMPLE_PLANE;
    let texel_mm = [
        (p.max[0] - p.min[0]) / w as f64,
        (p.max[1] - p.min[1]) / h as f64,
    ];
    let fibres = stamp_fibres(&sheet, w, h);
    // Mean fibre length per texel inside the sheet, for the relative fluctuation.
    let inside = |x: f64, y: f64| {
        let [u, v] = sheet.local(x, y);
        u.abs() <= sheet.half[0] && v.abs() <= sheet.half[1]
    };
    let mean_fibre = 14.0 * 1.2 * texel_mm[0] * texel_mm[1];
    let mut texels = per_texel(w, h, |i, j, x, y| {
        let mask = inside(x, y);
        let [u, _] = sheet.local(x, y);
        // Fibres: relative excess of fibre length, clamped; formation: blotches of a few mm.
        let fib = ((fibres[j * w + i] - mean_fibre) / mean_fibre).clamp(-1.0, 1.0);
        let formation = fbm(sheet.seed ^ 1, x, y, 3.5, 4);
        let rho = 1.0 + 0.12 * formation + 0.05 * fib;
        // Ink coverage, 3 × 3 samples over the texel.
        let (mut cov, mut ink) = (0.0, [0.0; 3]);
        for sj in 0..3 {
            for si in 0..3 {
                let ox = (si as f64 - 1.0) / 3.0 * texel_mm[0];
                let oy = (sj as f64 - 1.0) / 3.0 * texel_mm[1];
                let [su, sv] = sheet.local(x + ox, y + oy);
                if su.abs() <= sheet.half[0] && sv.abs() <= sheet.half[1] {
                    if let Some(k) = ink_at(sheet.seed, su, sv) {
                        cov += 1.0 / 9.0;
                        for c in 0..3 {
                            ink[c] += INKS[k][c] / 9.0;
                        }
                    }
                }
            }
        }
        let ink_refl = if cov > 0.0 {
            ink.map(|c| c / cov)
        } else {
            PAPER_DIFFUSE_FRONT
        };
        // Ink as a filter through the sheet: one pass of what reflection sees twice.
        let filter: [f64; 3] = [0, 1, 2].map(|c| (ink_refl[c] / PAPER_DIFFUSE_FRONT[c]).sqrt());
        // Bare paper: more mass reflects a little more and transmits less.
        let df = PAPER_DIFFUSE_FRONT.map(|c| c * (1.0 + 0.25 * (rho - 1.0)));
        let db = PAPER_DIFFUSE_BACK.map(|c| c * (1.0 + 0.25 * (rho - 1.0)));
        let tr = PAPER_TRANSMISSION.map(|c| c * (1.0 - 1.2 * (rho - 1.0)));
        let basic = [
            lerp3(df, ink_refl, cov),
            [0, 1, 2].map(|c| db[c] * (1.0 - cov * 0.15 * (1.0 - filter[c]))),
            [0, 1, 2].map(|c| tr[c] * (1.0 - cov * (1.0 - filter[c]))),
        ];
        // Layered: fibres carry a little absorption; ink lowers the front layer's albedo,
        // mapped from its reflectance between black ink and bare paper.
        let absorb = 1.0 + 0.4 * fib;
        let af: [f64; 3] = [0, 1, 2].map(|c| 1.0 - (1.0 - PAPER_ALBEDO_FRONT[c]) * absorb);
        let ab: [f64; 3] = [0, 1, 2].map(|c| 1.0 - (1.0 - PAPER_ALBEDO_BACK[c]) * absorb);
        let ink_albedo: [f64; 3] = [0, 1, 2].map(|c| {
            let t = ((ink_refl[c] - INKS[0][c]) / (PAPER_DIFFUSE_FRONT[c] - INKS[0][c]))
                .clamp(0.0, 1.0);
            INK_ALBEDO_BLACK + (af[c] - INK_ALBEDO_BLACK) * t.sqrt()
        });
        let layered = [
            lerp3(af, ink_albedo, cov),
            ab,
            PAPER_THICKNESS.map(|c| c * rho),
            PAPER_THICKNESS.map(|c| c * rho),
        ];
        let height_mm = sheet.bend * (u / sheet.half[0]).powi(2)
            + 0.35 * fbm(sheet.seed ^ 2, x, y, 25.0, 2)
            + 0.05 * fbm(sheet.seed ^ 3, x, y, 4.0, 2);
        Texel {
            mask,
            height_mm,
            basic,
            layered,
        }
    });
    let (sum, n) = texels
        .iter()
        .filter(|t| t.mask)
        .fold((0.0, 0usize), |(s, n), t| (s + t.height_mm, n + 1));
    if n > 0 {
        let mean = sum / n as f64;
        for t in &mut texels {
            t.height_mm -= mean;
        }
    }
    texels
}
