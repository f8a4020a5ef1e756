//! Built-in example materials, made procedurally at any resolution and seed, with known
//! truth for simulated captures (issue 3, item 4; the paper's synthetic validations, its
//! Fig. 9 and 12, use the same idea).
//!
//! - `example:leaf` — a serrated, slightly asymmetric leaf outline (the mask) with a
//!   petiole, a midrib, arcuate secondary veins and a fine reticulate network that differ
//!   from the blade in albedo (paler, yellower) and thickness (thicker: less transmission);
//!   the adaxial (front) side darker and glossier than the abaxial (back); a gentle curl of
//!   a few mm (cupping across the blade, an arch, a drooping tip, a slight twist) and a
//!   sunken midrib.
//! - `example:paper` — a slightly rotated rectangular sheet, near-flat (≈1 mm of
//!   waviness), with fibre-like variation (stamped fibres plus flocculation "formation")
//!   in albedo and thickness, and a printed pattern (text lines, a red headline, a blue
//!   ring, a CMYK patch strip) that lowers albedo on the front and transmission through
//!   the sheet.
//!
//! Both exist in the basic and the layered model (`model.md`) with physically plausible
//! values; the layered values were chosen with an independent 1-D Monte Carlo of the slab
//! (smooth interfaces, η = 1.45) so that the leaf reflects about (0.07, 0.13, 0.05) on the
//! front, (0.13, 0.22, 0.09) on the back and transmits about (0.03, 0.11, 0.005) (linear
//! sRGB, normal incidence), and the paper reflects about 0.6 and transmits about 0.24.
//!
//! `resolution` is the number of texels along the longer side of the object plane (y,
//! 110 mm); texels are square. Everything is a pure function of `(seed, position in mm)`
//! except the paper's stamped fibres (a function of the seed and the texel grid): the same
//! seed gives the same material, and other resolutions sample the same object.

mod leaf;
pub(crate) mod noise;
mod paper;

use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::material::{Material, ModelKind};
use std::collections::BTreeMap;

/// The object plane of the examples: the built-in `paper` rig's, 100 mm × 110 mm.
pub const EXAMPLE_PLANE: ObjectPlane = ObjectPlane {
    min: [-50.0, -55.0],
    max: [50.0, 55.0],
};

/// Names accepted by [`make`] (the prefix `example:` is optional there).
pub const EXAMPLE_NAMES: &[&str] = &["example:leaf", "example:paper"];

/// Smallest and largest `resolution` accepted.
pub const MIN_RESOLUTION: usize = 16;
pub const MAX_RESOLUTION: usize = 4096;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ExampleError {
    #[error("unknown example material `{0}` (examples: example:leaf, example:paper)")]
    UnknownName(String),
    #[error("example resolution {0} is outside {MIN_RESOLUTION}..={MAX_RESOLUTION} texels")]
    Resolution(usize),
}

/// Whether `name` names a built-in example (`example:leaf`, `leaf`, ...).
pub fn is_example(name: &str) -> bool {
    matches!(strip(name), "leaf" | "paper")
}

fn strip(name: &str) -> &str {
    name.strip_prefix("example:").unwrap_or(name)
}

/// Texture size `(width, height)` for a resolution: `resolution` texels along y (110 mm),
/// square texels.
pub fn texture_size(resolution: usize) -> (usize, usize) {
    let ext = [
        EXAMPLE_PLANE.max[0] - EXAMPLE_PLANE.min[0],
        EXAMPLE_PLANE.max[1] - EXAMPLE_PLANE.min[1],
    ];
    let w = ((resolution as f64) * ext[0] / ext[1]).round().max(1.0) as usize;
    (w, resolution)
}

/// One texel of an example, in terms both models are made from.
pub(crate) struct Texel {
    pub mask: bool,
    pub height_mm: f64,
    /// `diffuse_front`, `diffuse_back`, `transmission`.
    pub basic: [[f64; 3]; 3],
    /// `albedo_front`, `albedo_back`, `thickness_front`, `thickness_back`.
    pub layered: [[f64; 3]; 4],
}

/// The example material `name` (`example:leaf` / `example:paper`, or without the prefix)
/// in `model`'s form, `resolution` texels along y, deterministic for `seed`.
pub fn make(
    name: &str,
    model: ModelKind,
    resolution: usize,
    seed: u64,
) -> Result<Material, ExampleError> {
    if !(MIN_RESOLUTION..=MAX_RESOLUTION).contains(&resolution) {
        return Err(ExampleError::Resolution(resolution));
    }
    let (w, h) = texture_size(resolution);
    let kind = strip(name);
    let (texels, globals): (Vec<Texel>, Vec<(&str, f64)>) = match kind {
        "leaf" => (
            leaf::generate(seed, w, h),
            match model {
                ModelKind::Basic => leaf::BASIC_GLOBALS.to_vec(),
                ModelKind::Layered => leaf::LAYERED_GLOBALS.to_vec(),
            },
        ),
        "paper" => (
            paper::generate(seed, w, h),
            match model {
                ModelKind::Basic => paper::BASIC_GLOBALS.to_vec(),
                ModelKind::Layered => paper::LAYERED_GLOBALS.to_vec(),
            },
        ),
        _ => return Err(ExampleError::UnknownName(name.to_string())),
    };
    let names = model.texture_names();
    let mut textures: Vec<RgbImage> = names.iter().map(|_| RgbImage::new(w, h)).collect();
    let mut height_mm = FloatImage::new(w, h);
    let mut mask = GrayImage::new(w, h);
    for (k, t) in texels.iter().enumerate() {
        let values: &[[f64; 3]] = match model {
            ModelKind::Basic => &t.basic,
            ModelKind::Layered => &t.layered,
        };
        for (tex, v) in textures.iter_mut().zip(values) {
            tex.data[k] = v.map(|c| c as f32);
        }
        height_mm.data[k] = t.height_mm as f32;
        mask.data[k] = if t.mask { 255 } else { 0 };
    }
    let mut extra = serde_json::Map::new();
    extra.insert(
        "example".into(),
        serde_json::json!({ "name": format!("example:{kind}"), "seed": seed, "resolution": resolution }),
    );
    Ok(Material {
        model,
        object_plane: EXAMPLE_PLANE,
        width: w,
        height: h,
        globals: globals
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect::<BTreeMap<_, _>>(),
        textures: names.iter().map(|n| n.to_string()).zip(textures).collect(),
        height_mm,
        mask,
        fit: serde_json::json!({}),
        extra,
    })
}

/// Evaluates `f` at every texel centre of a `w × h` texture over [`EXAMPLE_PLANE`], row by
/// row (in parallel where the `parallel` feature is on).
pub(crate) fn per_texel<F>(w: usize, h: usize, f: F) -> Vec<Texel>
where
    F: Fn(usize, usize, f64, f64) -> Texel + Sync,
{
    let row = |j: usize| -> Vec<Texel> {
        (0..w)
            .map(|i| {
                let [x, y] = EXAMPLE_PLANE.texel_center_mm(i, j, w, h);
                f(i, j, x, y)
            })
            .collect()
    };
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        (0..h).into_par_iter().flat_map_iter(row).collect()
    }
    #[cfg(not(feature = "parallel"))]
    {
        (0..h).flat_map(row).collect()
    }
}

#[inline]
pub(crate) fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mean_over(img: &RgbImage, sel: impl Fn(usize) -> bool) -> [f64; 3] {
        let mut s = [0.0; 3];
        let mut n = 0.0;
        for (k, v) in img.data.iter().enumerate() {
            if sel(k) {
                for c in 0..3 {
                    s[c] += f64::from(v[c]);
                }
                n += 1.0;
            }
        }
        s.map(|v| v / n)
    }

    fn in_mask(m: &Material) -> impl Fn(usize) -> bool + '_ {
        move |k| m.mask.data[k] >= 128
    }

    /// Height range over the mask.
    fn height_span(m: &Material) -> f64 {
        let hs: Vec<f32> = (0..m.mask.data.len())
            .filter(|&k| m.mask.data[k] >= 128)
            .map(|k| m.height_mm.data[k])
            .collect();
        let lo = hs.iter().fold(f32::INFINITY, |a, &b| a.min(b));
        let hi = hs.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        f64::from(hi - lo)
    }

    fn check_ranges(m: &Material) {
        assert_eq!(m.textures.len(), m.model.texture_names().len());
        for n in m.model.global_names() {
            assert!(m.globals.contains_key(*n), "{n}");
        }
        for (name, t) in &m.textures {
            assert_eq!((t.width, t.height), (m.width, m.height));
            for v in t.data.iter().flatten() {
                assert!(v.is_finite() && *v >= 0.0, "{name}: {v}");
                if name.starts_with("albedo") {
                    assert!(*v < 1.0, "{name}: {v}");
                }
                if name.starts_with("thickness") {
                    assert!(*v > 0.2 && *v < 10.0, "{name}: {v}");
                }
            }
        }
        if m.model == ModelKind::Basic {
            let (df, db, tr) = (
                &m.textures["diffuse_front"],
                &m.textures["diffuse_back"],
                &m.textures["transmission"],
            );
            for k in 0..df.data.len() {
                for c in 0..3 {
                    // Energy: diffuse reflection and transmission share the residual weight.
                    assert!(df.data[k][c] + tr.data[k][c] < 1.0);
                    assert!(db.data[k][c] + tr.data[k][c] < 1.0);
                }
            }
        }
        for (n, v) in &m.globals {
            if n.starts_with("roughness") {
                assert!(*v > 0.01 && *v < 1.0);
            }
            if n == "ior" {
                assert!(*v > 1.2 && *v < 1.7);
            }
            if n.starts_with("g_") {
                assert!(v.abs() < 0.9);
            }
        }
    }

    #[test]
    fn leaf_is_plausible_in_both_models() {
        for model in [ModelKind::Basic, ModelKind::Layered] {
            let m = make("example:leaf", model, 160, 3).unwrap();
            assert_eq!((m.width, m.height), (145, 160));
            check_ranges(&m);
            // Not a rectangle: the outline fills well under its bounding box.
            let (w, h) = (m.width, m.height);
            let set: Vec<usize> = (0..w * h).filter(|&k| m.mask.data[k] >= 128).collect();
            let (mut i0, mut i1, mut j0, mut j1) = (w, 0, h, 0);
            for &k in &set {
                let (i, j) = (k % w, k / w);
                i0 = i0.min(i);
                i1 = i1.max(i);
                j0 = j0.min(j);
                j1 = j1.max(j);
            }
            let bbox = ((i1 - i0 + 1) * (j1 - j0 + 1)) as f64;
            let fill = set.len() as f64 / bbox;
            assert!(fill > 0.4 && fill < 0.8, "fill {fill}");
            // A leaf of sensible size: most of the plane's height, inside its borders.
            assert!(j1 - j0 > h * 3 / 4 && i0 > 0 && i1 < w - 1 && j0 > 0);
            // A gentle curl of a few mm.
            let span = height_span(&m);
            assert!(span > 1.5 && span < 8.0, "curl {span} mm");
            if model == ModelKind::Basic {
                let df = &m.textures["diffuse_front"];
                let db = &m.textures["diffuse_back"];
                let tr = &m.textures["transmission"];
                let blade = mean_over(df, in_mask(&m));
                // Green dominant; the front darker than the back.
                assert!(
                    blade[1] > 1.5 * blade[0] && blade[1] > 1.5 * blade[2],
                    "{blade:?}"
                );
                let back = mean_over(db, in_mask(&m));
                assert!(
                    back.iter().zip(&blade).all(|(b, f)| b > f),
                    "{back:?} {blade:?}"
                );
                // Transmission visible when back-lit: green transmission of ~0.1.
                let t = mean_over(tr, in_mask(&m));
                assert!(t[1] > 0.05 && t[1] > t[0] && t[1] > t[2], "{t:?}");
            } else {
                let af = mean_over(&m.textures["albedo_front"], in_mask(&m));
                let ab = mean_over(&m.textures["albedo_back"], in_mask(&m));
                assert!(af[1] > af[0] && af[1] > af[2]);
                assert!(ab.iter().zip(&af).all(|(b, f)| b > f));
                let tf = mean_over(&m.textures["thickness_front"], in_mask(&m));
                assert!(tf.iter().all(|&t| (1.0..=4.5).contains(&t)), "{tf:?}");
                assert!(m.globals["roughness_front"] < m.globals["roughness_back"]);
            }
        }
    }

    #[test]
    fn leaf_veins_differ_from_the_blade() {
        // The midrib runs along the leaf's axis, near x = 0: compare texels on it with
        // blade texels 8 mm to the side, in both models.
        let res = 400;
        for model in [ModelKind::Basic, ModelKind::Layered] {
            let m = make("leaf", model, res, 11).unwrap();
            let (w, h) = (m.width, m.height);
            let (name_a, name_t) = match model {
                ModelKind::Basic => ("diffuse_front", "transmission"),
                ModelKind::Layered => ("albedo_front", "thickness_front"),
            };
            let (a, t) = (&m.textures[name_a], &m.textures[name_t]);
            let mut diffs_a = 0;
            let mut diffs_t = 0;
            let mut rows = 0;
            for j in (h / 4..3 * h / 4).step_by(10) {
                // The midrib: the texel of this row with the highest albedo near the axis.
                let near: Vec<usize> = (0..w)
                    .filter(|&i| {
                        let [x, _] = m.object_plane.texel_center_mm(i, j, w, h);
                        x.abs() < 8.0 && m.mask.is_set(i, j)
                    })
                    .collect();
                let Some(&im) = near
                    .iter()
                    .max_by(|&&p, &&q| a.get(p, j)[1].total_cmp(&a.get(q, j)[1]))
                else {
                    continue;
                };
                let side = im + (8.0 / 100.0 * w as f64) as usize;
                if !m.mask.is_set(side, j) {
                    continue;
                }
                rows += 1;
                let (va, vb) = (a.get(im, j)[1], a.get(side, j)[1]);
                // Paler veins: more diffuse reflectance (basic), less absorption 1 − c
                // per scattering event (layered).
                let paler = match model {
                    ModelKind::Basic => va > 1.15 * vb,
                    ModelKind::Layered => 1.0 - va < 0.85 * (1.0 - vb),
                };
                if paler {
                    diffs_a += 1;
                }
                let (ta, tb) = (t.get(im, j)[1], t.get(side, j)[1]);
                // Veins are thicker: less transmission (basic), more optical depth (layered).
                let differs = match model {
                    ModelKind::Basic => ta < 0.85 * tb,
                    ModelKind::Layered => ta > 1.2 * tb,
                };
                if differs {
                    diffs_t += 1;
                }
            }
            assert!(rows >= 15, "{rows}");
            assert!(
                diffs_a * 10 >= rows * 8,
                "{model:?}: albedo differs on {diffs_a}/{rows} rows"
            );
            assert!(
                diffs_t * 10 >= rows * 8,
                "{model:?}: thickness differs on {diffs_t}/{rows} rows"
            );
        }
        // Branching veins: across the blade, away from the midrib, albedo along a line
        // parallel to the axis rises and falls several times (secondary veins crossing).
        let m = make("leaf", ModelKind::Basic, res, 11).unwrap();
        let (w, h) = (m.width, m.height);
        let a = &m.textures["diffuse_front"];
        let i = (w as f64 * (50.0 - 15.0) / 100.0) as usize; // x = −15 mm
        let vals: Vec<f32> = (0..h)
            .filter(|&j| m.mask.is_set(i, j))
            .map(|j| a.get(i, j)[1])
            .collect();
        let mean = vals.iter().sum::<f32>() / vals.len() as f32;
        let crossings = vals
            .windows(2)
            .filter(|p| (p[0] > 1.2 * mean) != (p[1] > 1.2 * mean))
            .count();
        assert!(crossings >= 10, "{crossings} vein crossings");
    }

    #[test]
    fn paper_is_plausible_in_both_models() {
        for model in [ModelKind::Basic, ModelKind::Layered] {
            let m = make("example:paper", model, 220, 5).unwrap();
            check_ranges(&m);
            let span = height_span(&m);
            assert!(span > 0.1 && span < 3.0, "near-flat, not {span} mm");
            let name = match model {
                ModelKind::Basic => "diffuse_front",
                ModelKind::Layered => "albedo_front",
            };
            let a = &m.textures[name];
            // The darkest channel: every ink absorbs strongly in at least one.
            let vals: Vec<f64> = (0..a.data.len())
                .filter(|&k| m.mask.data[k] >= 128)
                .map(|k| f64::from(a.data[k].iter().fold(f32::INFINITY, |x, &y| x.min(y))))
                .collect();
            let mut sorted = vals.clone();
            sorted.sort_by(f64::total_cmp);
            let median = sorted[sorted.len() / 2];
            // Printed: a few per cent of the sheet far darker than the paper (layered: far
            // more absorbing per scattering event).
            let printed = |v: f64| match model {
                ModelKind::Basic => v < 0.5 * median,
                ModelKind::Layered => 1.0 - v > 20.0 * (1.0 - median),
            };
            let dark = vals.iter().filter(|&&v| printed(v)).count() as f64 / vals.len() as f64;
            assert!(
                dark > 0.02 && dark < 0.4,
                "{model:?}: printed fraction {dark}"
            );
            // Fibre-like variation of the unprinted paper: present, but a few per cent.
            let bare = |v: f64| match model {
                ModelKind::Basic => v > 0.9 * median,
                ModelKind::Layered => 1.0 - v < 2.0 * (1.0 - median),
            };
            let plain: Vec<f64> = vals.iter().copied().filter(|&v| bare(v)).collect();
            let mean = plain.iter().sum::<f64>() / plain.len() as f64;
            let sd =
                (plain.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / plain.len() as f64).sqrt();
            let rel = match model {
                ModelKind::Basic => sd / mean,
                // Albedo near 1: the variation is in the absorption 1 − c.
                ModelKind::Layered => sd / (1.0 - mean),
            };
            assert!(rel > 0.005 && rel < 0.3, "{model:?}: fibre variation {rel}");
            if model == ModelKind::Basic {
                assert!(median > 0.6 && median < 0.85, "{median}");
            }
        }
    }

    #[test]
    fn deterministic_for_a_seed_and_names_resolve() {
        let a = make("example:leaf", ModelKind::Layered, 64, 9).unwrap();
        let b = make("leaf", ModelKind::Layered, 64, 9).unwrap();
        assert_eq!(a.textures, b.textures);
        assert_eq!(a.height_mm, b.height_mm);
        assert_eq!(a.mask, b.mask);
        let c = make("example:leaf", ModelKind::Layered, 64, 10).unwrap();
        assert_ne!(a.mask, c.mask);
        let p1 = make("paper", ModelKind::Basic, 64, 2).unwrap();
        let p2 = make("example:paper", ModelKind::Basic, 64, 2).unwrap();
        assert_eq!(p1.textures, p2.textures);
        assert!(matches!(
            make("example:stone", ModelKind::Basic, 64, 0),
            Err(ExampleError::UnknownName(_))
        ));
        assert_eq!(
            make("leaf", ModelKind::Basic, 4, 0).unwrap_err(),
            ExampleError::Resolution(4)
        );
        assert!(is_example("example:paper") && is_example("leaf") && !is_example("leaf.laminamat"));
        assert_eq!(a.extra["example"]["name"], "example:leaf");
    }
}
