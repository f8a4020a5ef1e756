//! `example:leaf`: a procedural dicot leaf (see the module doc of `examples`).
//!
//! The leaf lives in its own frame, rotated a few degrees from the world's: axis `s ∈
//! [0, 1]` from the base of the blade to the tip along a gently bent midrib, and lateral
//! offset `d` (mm) from the midrib. The outline is a `sᵃ (1 − s)ᵇ` profile with a serrated
//! margin and a slight asymmetry; a petiole continues the midrib below the base.
//!
//! Veins (strength `v ∈ [0, 1]`): the midrib (tapering from 0.85 mm half-width), arcuate
//! secondary veins — for each side, curves `s = φ_k + β (|d|/W)^γ` leaving the midrib and
//! bending toward the tip, alternate between the sides, tapering and fading before the
//! margin (the distance to a curve is `|g| / |∇g|` of its implicit function) — and a
//! reticulate network of weak tertiary veins (cell borders of Worley noise, 2.6 mm cells).
//!
//! Tissue values (linear sRGB): chlorophyll-rich blade — green-dominant, front darker than
//! back, transmission mostly green; veins paler and yellower, thicker (less transmission,
//! more optical depth), with a patchy chlorophyll variation and some yellowing.

use super::noise::{fbm, mix64, smoothstep, worley};
use super::{lerp3, per_texel, Texel};
use crate::math::Sampler;

/// Adaxial cuticle glossier than the abaxial side; waxy cuticle index ~1.45.
pub(crate) const BASIC_GLOBALS: [(&str, f64); 3] = [
    ("roughness_front", 0.2),
    ("roughness_back", 0.45),
    ("ior", 1.45),
];
/// As basic, with forward-scattering mesophyll (palisade a little more than spongy).
pub(crate) const LAYERED_GLOBALS: [(&str, f64); 5] = [
    ("roughness_front", 0.2),
    ("roughness_back", 0.45),
    ("g_front", 0.3),
    ("g_back", 0.2),
    ("ior", 1.45),
];

// Basic model: blade and vein end members.
const BLADE_DIFFUSE_FRONT: [f64; 3] = [0.05, 0.11, 0.025];
const VEIN_DIFFUSE_FRONT: [f64; 3] = [0.12, 0.17, 0.07];
const BLADE_DIFFUSE_BACK: [f64; 3] = [0.10, 0.19, 0.06];
const VEIN_DIFFUSE_BACK: [f64; 3] = [0.17, 0.23, 0.11];
const BLADE_TRANSMISSION: [f64; 3] = [0.03, 0.11, 0.008];
const VEIN_TRANSMISSION: [f64; 3] = [0.02, 0.05, 0.008];
// Layered model: front layer = palisade mesophyll (absorbing), back = spongy (scattering).
const BLADE_ALBEDO_FRONT: [f64; 3] = [0.55, 0.75, 0.35];
const VEIN_ALBEDO_FRONT: [f64; 3] = [0.72, 0.84, 0.55];
const BLADE_ALBEDO_BACK: [f64; 3] = [0.82, 0.92, 0.65];
const VEIN_ALBEDO_BACK: [f64; 3] = [0.88, 0.93, 0.76];
const BLADE_THICKNESS_FRONT: [f64; 3] = [2.4, 1.6, 3.4];
const BLADE_THICKNESS_BACK: [f64; 3] = [2.6, 2.2, 3.0];
/// Optical thickness grows by up to this factor on the veins (×1.8 on the midrib).
const VEIN_THICKENING: f64 = 0.8;

/// The seeded shape of one leaf.
struct Shape {
    cos_t: f64,
    sin_t: f64,
    /// Blade base and tip along the leaf axis (mm, leaf frame).
    y0: f64,
    y1: f64,
    /// Lower end of the petiole (mm).
    y_pet: f64,
    /// Largest half-width (mm) and profile exponents.
    w_max: f64,
    a: f64,
    b: f64,
    norm: f64,
    /// Half-width factors of the left (d < 0) and right side.
    asym: [f64; 2],
    teeth: f64,
    tooth_phase: f64,
    tooth_amp: f64,
    /// Sideways bend of the midrib (mm at mid-length).
    bend: f64,
    /// Secondary veins: count per side, first position, spacing, per-side phase,
    /// per-vein jitter (in spacings), curvature β and exponent γ.
    n_veins: usize,
    s_first: f64,
    spacing: f64,
    side_phase: [f64; 2],
    jitter: Vec<[f64; 2]>,
    beta: f64,
    gamma: f64,
    /// Height: cupping across, arch along, tip droop, twist (mm).
    curl: f64,
    arch: f64,
    droop: f64,
    twist: f64,
    noise_seed: u64,
}

impl Shape {
    fn new(seed: u64) -> Self {
        let mut r = Sampler::new(seed, 0x1eaf);
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * r.next_f64();
        let theta = u(-6.0, 6.0).to_radians();
        let (a, b) = (u(0.55, 0.8), u(0.9, 1.25));
        let s_star = a / (a + b);
        let norm = s_star.powf(a) * (1.0 - s_star).powf(b);
        let n_veins = 9 + (u(0.0, 4.0) as usize).min(3);
        let mut jitter = Vec::with_capacity(n_veins);
        for _ in 0..n_veins {
            jitter.push([u(-0.15, 0.15), u(-0.15, 0.15)]);
        }
        let s_first = 0.06;
        let spacing = 0.86 / n_veins as f64;
        let side_phase = [0.0, u(0.35, 0.65)];
        Self {
            cos_t: theta.cos(),
            sin_t: theta.sin(),
            y0: -44.0 + u(-1.0, 1.0),
            y1: 50.0 + u(-1.5, 1.0),
            y_pet: -53.0,
            w_max: u(31.0, 37.0),
            a,
            b,
            norm,
            asym: [1.0 + u(-0.05, 0.05), 1.0 + u(-0.05, 0.05)],
            teeth: u(18.0, 26.0),
            tooth_phase: u(0.0, 1.0),
            tooth_amp: u(0.03, 0.05),
            bend: u(-3.0, 3.0),
            n_veins,
            s_first,
            spacing,
            side_phase,
            jitter,
            beta: u(0.10, 0.16),
            gamma: u(1.25, 1.45),
            curl: u(2.0, 3.5),
            arch: u(0.5, 1.5),
            droop: u(0.5, 2.0),
            twist: u(-1.5, 1.5),
            noise_seed: mix64(seed ^ 0x00c0_ffee),
        }
    }

    /// Half-width of the blade (mm) at axial position `s` on side `side`.
    fn half_width(&self, s: f64, side: usize) -> f64 {
        if !(0.0..=1.0).contains(&s) {
            return 0.0;
        }
        let profile = s.powf(self.a) * (1.0 - s).powf(self.b) / self.norm;
        let t = (self.teeth * s + self.tooth_phase).fract();
        // Sawtooth teeth pointing toward the tip, fading at the base and the tip.
        let fade = smoothstep(0.0, 0.15, s) * smoothstep(1.0, 0.85, s);
        let tooth = 1.0 + self.tooth_amp * fade * (0.5 - t);
        self.w_max * profile * self.asym[side] * tooth
    }
}

/// Per-texel tissue description.
struct Tissue {
    inside: bool,
    /// Vein strength (0 blade … 1 midrib/petiole).
    vein: f64,
    height_mm: f64,
    /// Chlorophyll density relative to the mean (~1 ± 0.12).
    chl: f64,
    /// Yellowing, 0 … ~0.35.
    yellow: f64,
}

fn tissue(sh: &Shape, x: f64, y: f64) -> Tissue {
    // Leaf frame: rotate the world by −θ.
    let xl = sh.cos_t * x + sh.sin_t * y;
    let yl = -sh.sin_t * x + sh.cos_t * y;
    let len = sh.y1 - sh.y0;
    let s = (yl - sh.y0) / len;
    let sc = s.clamp(0.0, 1.0);
    let d = xl - sh.bend * (std::f64::consts::PI * sc).sin();
    let side = usize::from(d >= 0.0);
    let ad = d.abs();
    let hw = sh.half_width(s, side);
    let in_blade = hw > 0.0 && ad <= hw;
    let pet_hw = 0.9 * (1.0 - 0.3 * smoothstep(sh.y0, sh.y_pet, yl));
    let in_petiole = s < 0.02 && yl >= sh.y_pet && ad <= pet_hw;
    let inside = in_blade || in_petiole;

    // Midrib.
    let wm = 0.85 - 0.65 * sc;
    let mut midrib = smoothstep(wm, 0.35 * wm, ad);
    if s < 0.0 {
        midrib = smoothstep(pet_hw, 0.3 * pet_hw, ad);
    }
    // Secondary veins.
    let r = if hw > 0.0 { (ad / hw).min(1.5) } else { 1.5 };
    let mut secondary: f64 = 0.0;
    if hw > 0.0 {
        let q = ad / sh.w_max;
        let psi = s - sh.beta * q.powf(sh.gamma);
        let grad_d = sh.beta * len * sh.gamma * q.powf(sh.gamma - 1.0) / sh.w_max;
        let k0 = ((psi - sh.s_first) / sh.spacing - sh.side_phase[side]).round() as i64;
        let ws = 0.30 * (1.0 - 0.6 * r.min(1.0)) + 0.06;
        for k in (k0 - 1)..=(k0 + 1) {
            if k < 0 || k as usize >= sh.n_veins {
                continue;
            }
            let phi = sh.s_first
                + (k as f64 + sh.side_phase[side] + sh.jitter[k as usize][side]) * sh.spacing;
            let dist = ((psi - phi) * len).abs() / (1.0 + grad_d * grad_d).sqrt();
            secondary = secondary.max(smoothstep(ws, 0.4 * ws, dist));
        }
        secondary *= smoothstep(0.97, 0.72, r);
    }
    // Tertiary network.
    let (f1, f2) = worley(sh.noise_seed ^ 0x7e7, x / 2.6, y / 2.6);
    let tertiary = smoothstep(0.10, 0.02, f2 - f1) * smoothstep(1.0, 0.8, r);
    let vein = midrib.max(0.75 * secondary).max(0.35 * tertiary);

    // Height: cupping, arch, drooping tip, twist, sunken veins, fine and broad undulation.
    let rs = (d / sh.w_max).clamp(-1.3, 1.3);
    let sh_ = s.clamp(-0.1, 1.1);
    let height_mm = sh.curl * rs * rs + sh.arch * 4.0 * sh_ * (1.0 - sh_)
        - sh.droop * ((sh_ - 0.65).max(0.0) / 0.35).powi(2)
        + sh.twist * rs * (sh_ - 0.5)
        - 0.22 * midrib
        - 0.06 * secondary
        + 0.04 * fbm(sh.noise_seed ^ 1, x, y, 1.5, 3)
        + 0.4 * fbm(sh.noise_seed ^ 2, x, y, 25.0, 2);

    let chl = 1.0
        + 0.10 * fbm(sh.noise_seed ^ 3, x, y, 8.0, 4)
        + 0.04 * fbm(sh.noise_seed ^ 4, x, y, 1.2, 2);
    let yellow = 0.35 * smoothstep(0.25, 0.85, fbm(sh.noise_seed ^ 5, x, y, 18.0, 3))
        + 0.15 * smoothstep(0.85, 1.0, r);
    Tissue {
        inside,
        vein,
        height_mm,
        chl,
        yellow,
    }
}

/// Darkening with chlorophyll and reddening with yellowing, applied to a reflectance.
fn tint(v: [f64; 3], chl: f64, yellow: f64, strength: f64) -> [f64; 3] {
    let dark = (2.0 - chl).powf(strength);
    let y = [1.0 + 0.6 * yellow, 1.0 + 0.1 * yellow, 1.0 - 0.3 * yellow];
    [v[0] * dark * y[0], v[1] * dark * y[1], v[2] * dark * y[2]]
}

/// Absorption `1 − c` scales with chlorophyll, less in red and green when yellowed.
fn tint_albedo(c: [f64; 3], chl: f64, yellow: f64) -> [f64; 3] {
    let k = [1.0 - 0.5 * yellow, 1.0 - 0.15 * yellow, 1.0 + 0.1 * yellow];
    [0, 1, 2].map(|i| (1.0 - (1.0 - c[i]) * chl * k[i]).clamp(0.0, 0.995))
}

pub(crate) fn generate(seed: u64, w: usize, h: usize) -> Vec<Texel> {
    let sh = Shape::new(seed);
    let mut texels = per_texel(w, h, |_, _, x, y| {
        let t = tissue(&sh, x, y);
        let v = t.vein;
        let clamp = |a: [f64; 3]| a.map(|c| c.clamp(0.0, 0.9));
        let basic = [
            clamp(tint(
                lerp3(BLADE_DIFFUSE_FRONT, VEIN_DIFFUSE_FRONT, v),
                t.chl,
                t.yellow,
                1.0,
            )),
            clamp(tint(
                lerp3(BLADE_DIFFUSE_BACK, VEIN_DIFFUSE_BACK, v),
                t.chl,
                t.yellow,
                1.0,
            )),
            clamp(tint(
                lerp3(BLADE_TRANSMISSION, VEIN_TRANSMISSION, v),
                t.chl,
                t.yellow,
                1.5,
            )),
        ];
        let thick = 1.0 + VEIN_THICKENING * v;
        let layered = [
            tint_albedo(
                lerp3(BLADE_ALBEDO_FRONT, VEIN_ALBEDO_FRONT, v),
                t.chl,
                t.yellow,
            ),
            tint_albedo(
                lerp3(BLADE_ALBEDO_BACK, VEIN_ALBEDO_BACK, v),
                t.chl,
                t.yellow,
            ),
            BLADE_THICKNESS_FRONT.map(|c| c * thick),
            BLADE_THICKNESS_BACK.map(|c| c * thick),
        ];
        Texel {
            mask: t.inside,
            height_mm: t.height_mm,
            basic,
            layered,
        }
    });
    // Centre the leaf on z = 0 (the rig's cameras look at the origin).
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
