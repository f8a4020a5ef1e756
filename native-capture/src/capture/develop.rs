//! Processing (`lamina process`, and the end of `lamina capture`): a capture folder (or a
//! bundle with its `raw/`) → an in-memory [`Bundle`]: per (camera, light) series, HDR
//! merge, AHD demosaic, white balance, colour matrix and radiance scale factors
//! (`lamina_core::hdr::develop`), plus the manifest, masks and optionally the raw files.

use super::rig::{pair_name, Rig};
use super::store;
use anyhow::{anyhow, bail, Context, Result};
use indicatif::ProgressBar;
use lamina_core::bundle::{Bundle, CaptureSpec};
use lamina_core::hdr::{self, DevelopParams, Exposure, MergeParams};
use lamina_core::image::{GrayImage, RgbImage};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Default)]
pub struct DevelopOptions {
    pub demosaic: hdr::Demosaic,
    /// Carry the raw series into the bundle's `raw/` (all in memory: small rigs only).
    pub include_raw: bool,
    /// Leave out the colour correction and scale factors: camera RGB, as calibration
    /// from a chart needs it.
    pub camera_rgb: bool,
}

/// Where a processing input keeps its rig: a capture folder's `rig.json`, or a bundle's
/// `manifest.json`.
pub fn input_rig_path(input: &Path) -> Result<PathBuf> {
    for name in ["rig.json", "manifest.json"] {
        let p = input.join(name);
        if p.is_file() {
            return Ok(p);
        }
    }
    if input.extension().is_some_and(|e| e == "lamina") && input.is_file() {
        bail!(
            "{}: processing reads folders; unzip the .lamina bundle first",
            input.display()
        );
    }
    bail!(
        "{}: not a capture folder or bundle (no rig.json or manifest.json)",
        input.display()
    )
}

/// Develops one series into an image.
pub fn develop_pair(
    rig: &Rig,
    input: &Path,
    ci: usize,
    li: usize,
    opts: &DevelopOptions,
) -> Result<RgbImage> {
    let rc = &rig.cameras[ci];
    let rl = &rig.lights[li];
    let pair = pair_name(&rc.id, &rl.id);
    let meta = store::read_series(input, &pair)?.ok_or_else(|| {
        anyhow!(
            "{}: series missing or unfinished (rerun `lamina capture` to complete it)",
            store::series_json(input, &pair).display()
        )
    })?;
    let spec = &rig.manifest.cameras[ci];
    if (meta.width, meta.height) != (spec.width as usize, spec.height as usize) {
        bail!(
            "{}: frames are {}x{} but {} says camera {} is {}x{}",
            store::series_json(input, &pair).display(),
            meta.width,
            meta.height,
            rig.source,
            rc.id,
            spec.width,
            spec.height
        );
    }
    let frames = store::read_frames(input, &pair, &meta)?;
    let exposures: Vec<Exposure> = frames
        .iter()
        .map(|(m, t)| Exposure {
            mosaic: m,
            exposure_us: *t,
        })
        .collect();
    let black = match rc.black_level_dn {
        Some(b) => b,
        None => dark_level(input, &rc.id)?.unwrap_or(0.0),
    };
    let mut merge = MergeParams::for_bits(meta.bits, black);
    merge.saturation_dn = rc.saturation_dn.unwrap_or(meta.saturation_dn);
    let (color, scale) = if opts.camera_rgb {
        (Default::default(), [1.0; 3])
    } else {
        (
            rc.color,
            [0, 1, 2].map(|k| rc.radiance_scale[k] * rl.radiance_scale[k]),
        )
    };
    let params = DevelopParams {
        merge,
        demosaic: opts.demosaic,
        color,
        scale,
    };
    hdr::develop(&exposures, &params).with_context(|| format!("series {pair}"))
}

/// The black level from a camera's dark frame: the median sample, DN.
pub fn dark_level(input: &Path, camera: &str) -> Result<Option<f32>> {
    let name = store::dark_name(camera);
    let Some(meta) = store::read_series(input, &name)? else {
        return Ok(None);
    };
    let frames = store::read_frames(input, &name, &meta)?;
    let Some((m, _)) = frames.first() else {
        return Ok(None);
    };
    let mut v = m.data.clone();
    if v.is_empty() {
        return Ok(None);
    }
    let k = v.len() / 2;
    let (_, med, _) = v.select_nth_unstable(k);
    Ok(Some(*med as f32))
}

/// Reads `masks/<camera>.png` (8-bit gray) if present.
pub fn read_mask(input: &Path, camera: &str) -> Result<Option<GrayImage>> {
    let p = input.join("masks").join(format!("{camera}.png"));
    if !p.exists() {
        return Ok(None);
    }
    let img = image::open(&p)
        .with_context(|| format!("{}", p.display()))?
        .to_luma8();
    Ok(Some(GrayImage {
        width: img.width() as usize,
        height: img.height() as usize,
        data: img.into_raw(),
    }))
}

/// Writes a mask as an 8-bit gray PNG, atomically.
pub fn write_mask(path: &Path, mask: &GrayImage) -> Result<()> {
    let img = image::GrayImage::from_raw(mask.width as u32, mask.height as u32, mask.data.clone())
        .ok_or_else(|| anyhow!("mask buffer does not match its size"))?;
    let mut bytes = Vec::new();
    image::DynamicImage::ImageLuma8(img)
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|e| anyhow!("encoding {}: {e}", path.display()))?;
    store::write_atomic(path, &bytes).map_err(|e| store::describe_write_error(path, &e))
}

/// Processes a whole capture folder or bundle folder into a bundle.
pub fn develop_bundle(
    rig: &Rig,
    input: &Path,
    opts: &DevelopOptions,
    progress: &ProgressBar,
) -> Result<Bundle> {
    let mut manifest = rig.manifest.clone();
    let mut images = Vec::new();
    progress.set_length((rig.cameras.len() * rig.lights.len()) as u64);
    for (ci, rc) in rig.cameras.iter().enumerate() {
        for (li, rl) in rig.lights.iter().enumerate() {
            progress.set_message(format!("camera {} · light {}", rc.id, rl.id));
            images.push(develop_pair(rig, input, ci, li, opts)?);
            manifest.captures.push(CaptureSpec {
                camera: rc.id.clone(),
                light: rl.id.clone(),
                image: format!("images/{}.exr", pair_name(&rc.id, &rl.id)),
                holdout: rig.is_holdout(&rc.id, &rl.id),
                extra: Default::default(),
            });
            progress.inc(1);
        }
    }
    let mut masks = BTreeMap::new();
    let mut defaulted = Vec::new();
    for (ci, rc) in rig.cameras.iter().enumerate() {
        let spec = &rig.manifest.cameras[ci];
        let Some(m) = read_mask(input, &rc.id)? else {
            // bundle.md wants a mask per camera: without one, the whole image is object.
            let mut all = GrayImage::new(spec.width as usize, spec.height as usize);
            all.data.fill(255);
            manifest
                .masks
                .insert(rc.id.clone(), format!("masks/{}.png", rc.id));
            masks.insert(rc.id.clone(), all);
            defaulted.push(rc.id.clone());
            continue;
        };
        {
            if (m.width, m.height) != (spec.width as usize, spec.height as usize) {
                bail!(
                    "{}: mask is {}x{}, camera {} is {}x{}",
                    input.join("masks").join(format!("{}.png", rc.id)).display(),
                    m.width,
                    m.height,
                    rc.id,
                    spec.width,
                    spec.height
                );
            }
            manifest
                .masks
                .insert(rc.id.clone(), format!("masks/{}.png", rc.id));
            masks.insert(rc.id.clone(), m);
        }
    }
    let mut raw = Vec::new();
    if opts.include_raw {
        let root = input.join("raw");
        let mut stack = vec![root.clone()];
        while let Some(d) = stack.pop() {
            let mut entries: Vec<_> = std::fs::read_dir(&d)
                .with_context(|| format!("{}", d.display()))?
                .collect::<std::io::Result<Vec<_>>>()?;
            entries.sort_by_key(|e| e.path());
            for e in entries {
                let p = e.path();
                let name = e.file_name().to_string_lossy().to_string();
                if p.is_dir() {
                    stack.push(p);
                } else if !name.starts_with(store::TMP_PREFIX) {
                    let rel = p
                        .strip_prefix(input)
                        .map_err(|_| anyhow!("{} outside the input", p.display()))?;
                    let rel = rel
                        .components()
                        .map(|c| c.as_os_str().to_string_lossy())
                        .collect::<Vec<_>>()
                        .join("/");
                    raw.push((
                        rel,
                        std::fs::read(&p).with_context(|| format!("{}", p.display()))?,
                    ));
                }
            }
        }
    }
    let mut info = serde_json::Map::new();
    info.insert(
        "tool".into(),
        format!("lamina {} (capture + process)", env!("CARGO_PKG_VERSION")).into(),
    );
    info.insert("date".into(), store::now_rfc3339().into());
    info.insert(
        "notes".into(),
        format!(
            "HDR merged from raw exposure series, {:?} demosaic, white-balanced and colour-corrected to linear sRGB, radiance per unit source",
            opts.demosaic
        )
        .into(),
    );
    if !defaulted.is_empty() {
        progress.println(format!(
            "lamina: no mask for camera(s) {}: using all-foreground masks (`lamina mask` makes real ones)",
            defaulted.join(", ")
        ));
        info.insert("masks_all_foreground".into(), defaulted.into());
    }
    if let Some(serde_json::Value::Object(old)) = &rig.manifest.capture_info {
        for (k, v) in old {
            info.entry(k.clone()).or_insert(v.clone());
        }
    }
    manifest.capture_info = Some(serde_json::Value::Object(info));
    Ok(Bundle {
        manifest,
        images,
        masks,
        raw,
    })
}

/// The one place a finished bundle is written to disk: `bundle::io`'s writer, which
/// checks the bundle against `bundle.md` first and writes atomically (a folder, or a
/// `.lamina` zip by extension), so no half-written bundle ever appears.
pub fn write_bundle_out(bundle: &Bundle, out: &Path) -> Result<()> {
    lamina_core::bundle::io::write_bundle_path(bundle, out)
        .with_context(|| format!("writing the bundle {}", out.display()))
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
pub mod tests {
    use super::*;
    use crate::capture::camera::sim::SimProvider;
    use crate::capture::leds::sim::{Behavior, SimController};
    use crate::capture::sequence::run_capture;
    use crate::capture::sequence::tests::{leds_for, sim_rig};
    use crate::capture::store::{tempdir, Disk};
    use std::sync::atomic::AtomicBool;
    use std::sync::{Arc, Mutex};

    #[test]
    fn capture_then_process_with_sim_camera_gives_known_radiance() {
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::Normal, lit.clone()).unwrap();
        let leds = leds_for(&sim);
        let dir = tempdir("develop");
        let rig = sim_rig("develop");
        let mut prov = SimProvider {
            lit,
            ..Default::default()
        };
        run_capture(
            &rig,
            &dir,
            &mut prov,
            &leds,
            &Disk,
            &AtomicBool::new(false),
            &ProgressBar::hidden(),
        )
        .unwrap();
        // Camera-RGB development recovers the sim scene's radiance (DN/s) exactly where
        // the mosaic is flat enough (the scene is a per-photosite ramp, so check the
        // raw merge through a bilinear-free route: the measured samples).
        let opts = DevelopOptions {
            camera_rgb: true,
            ..Default::default()
        };
        let img = develop_pair(&rig, &dir, 1, 0, &opts).unwrap();
        let pattern = lamina_core::raw::CfaPattern::Rggb;
        let mut checked = 0;
        for y in 0..12 {
            for x in 0..16 {
                let want = 200.0 * 10f64.powf(3.0 * ((x + 2 * y) % 37) as f64 / 36.0);
                let got = img.get(x, y)[pattern.color_at(x, y)] as f64;
                // Quantisation: ±0.5 DN over the longest unsaturated exposure (≥ 8 ms).
                assert!(
                    (got - want).abs() <= 0.5 / 0.008 + 1e-3 * want,
                    "({x},{y}) {got} vs {want}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 192);

        // Full development: colour correction and the scale factors of front0 (2.0) and
        // f1 (0.5) are applied on top.
        let full = develop_pair(&rig, &dir, 0, 1, &DevelopOptions::default()).unwrap();
        let cam = develop_pair(
            &rig,
            &dir,
            0,
            1,
            &DevelopOptions {
                camera_rgb: true,
                ..Default::default()
            },
        )
        .unwrap();
        let cc = rig.cameras[0].color;
        for i in [0usize, 17, 100] {
            let want = cc.apply_px(cam.data[i], [1.0; 3]).map(|v| v.max(0.0));
            for k in 0..3 {
                assert!((full.data[i][k] - want[k]).abs() <= 1e-4 * want[k].abs().max(1.0));
            }
        }

        // A mask in the capture folder travels into the bundle.
        let mut mask = GrayImage::new(16, 12);
        mask.data[5] = 255;
        write_mask(&dir.join("masks/front0.png"), &mask).unwrap();
        let b = develop_bundle(
            &rig,
            &dir,
            &DevelopOptions {
                include_raw: true,
                ..Default::default()
            },
            &ProgressBar::hidden(),
        )
        .unwrap();
        check_bundle_consistency(&b);
        assert_eq!(b.manifest.captures.len(), 6);
        assert_eq!(b.masks["front0"], mask);
        assert_eq!(b.manifest.masks["front0"], "masks/front0.png");
        let holdouts: Vec<_> = b
            .manifest
            .captures
            .iter()
            .filter(|c| c.holdout)
            .map(|c| (c.camera.as_str(), c.light.as_str()))
            .collect();
        assert_eq!(holdouts, [("front0", "b0")]);
        assert!(b.raw.iter().any(|(p, _)| p == "raw/front0_f0/series.json"));
        assert!(b.raw.iter().all(|(p, _)| p.starts_with("raw/")));
    }

    /// What the capture promises about its bundle, and the checks `lamina validate` runs.
    pub fn check_bundle_consistency(b: &Bundle) {
        let m = &b.manifest;
        assert_eq!(m.format, "lamina-bundle");
        assert_eq!(m.version, 1);
        assert_eq!(b.images.len(), m.captures.len());
        let mut seen = std::collections::BTreeSet::new();
        for (c, img) in m.captures.iter().zip(&b.images) {
            let cam = m.camera(&c.camera).expect("capture names a known camera");
            assert!(m.light(&c.light).is_some(), "capture names a known light");
            assert_eq!(
                (img.width, img.height),
                (cam.width as usize, cam.height as usize)
            );
            assert!(img.data.iter().flatten().all(|v| v.is_finite()));
            assert!(seen.insert(c.image.clone()), "duplicate image path");
            assert_eq!(c.image, format!("images/{}_{}.exr", c.camera, c.light));
        }
        for (id, mask) in &b.masks {
            let cam = m.camera(id).expect("mask of a known camera");
            assert_eq!(
                (mask.width, mask.height),
                (cam.width as usize, cam.height as usize)
            );
            assert_eq!(m.masks[id], format!("masks/{id}.png"));
        }
        assert!(m.capture_info.is_some());
        // The manifest round-trips through JSON.
        let text = serde_json::to_string(m).unwrap();
        let back: lamina_core::bundle::Manifest = serde_json::from_str(&text).unwrap();
        assert_eq!(&back, m);
        // And the bundle passes every check `lamina validate` runs.
        let files = lamina_core::bundle::io::bundle_to_files(b).unwrap();
        if let Err(problems) = lamina_core::bundle::io::check_bundle_files(&files) {
            panic!("{problems:?}");
        }
    }
}
