//! `lamina simulate` (cli.md): a synthetic capture of a known material with a rig —
//! every (camera, light) pair rendered with the measurement model of `model.md`, with
//! optional camera noise and held-out captures — written as a bundle.

use super::common::{load_material, load_rig, parse_size, progress, render_with_progress};
use anyhow::{bail, Context, Result};
use lamina_core::bundle::{io, Bundle, CaptureSpec};
use lamina_core::image::RgbImage;
use lamina_core::layered::{Estimator, WalkConfig};
use lamina_core::material::ModelKind;
use lamina_core::render::contact::{contact_sheet, Tile};
use lamina_core::render::noise::add_camera_noise;
use lamina_core::render::{RenderOptions, Scene};
use lamina_core::rig;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// The material: `example:leaf`, `example:paper`, a material folder or `.laminamat`.
    #[arg(long)]
    pub material: String,
    /// The rig: `paper` (built in), a manifest JSON, or a bundle whose rig to reuse.
    #[arg(long)]
    pub rig: String,
    /// Output bundle: a folder, or a `.lamina` zip.
    #[arg(long)]
    pub out: PathBuf,
    /// Camera resolution `WxH` (the rig's own by default); intrinsics are scaled.
    #[arg(long)]
    pub resolution: Option<String>,
    /// Camera noise: relative shot noise at each image's peak (e.g. 0.01), plus read noise.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Captures to mark `holdout`: light ids, camera ids or `camera_light` pairs, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub holdout: Vec<String>,
    /// Samples per pixel: footprint positions, each with one layered Monte Carlo path
    /// (noise falls as 1/√spp; the default 4 gives ~25 % per pixel for the examples'
    /// layered model, 64 gives ~6 %).
    #[arg(long, default_value_t = 4)]
    pub spp: u32,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model of an `example:` material.
    #[arg(long, value_enum, default_value_t = Model::Layered)]
    pub model: Model,
    /// Texels along y of an `example:` material.
    #[arg(long, default_value_t = 256)]
    pub texture_resolution: usize,
    /// Also write the material that was rendered (the ground truth) here.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Also write a contact sheet PNG of every capture (tone-mapped) here.
    #[arg(long)]
    pub contact_sheet: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Model {
    Basic,
    Layered,
}

impl From<Model> for ModelKind {
    fn from(m: Model) -> Self {
        match m {
            Model::Basic => ModelKind::Basic,
            Model::Layered => ModelKind::Layered,
        }
    }
}

pub fn run(args: Args) -> Result<()> {
    if !(0.0..1.0).contains(&args.noise) || !args.noise.is_finite() {
        bail!("--noise {}: must be in [0, 1)", args.noise);
    }
    if args.spp == 0 {
        bail!("--spp must be at least 1");
    }
    let material = load_material(
        &args.material,
        args.model.into(),
        args.texture_resolution,
        args.seed,
    )?;
    let mut manifest = load_rig(&args.rig)?;
    if let Some(r) = &args.resolution {
        let (w, h) = parse_size(r)?;
        manifest = rig::with_resolution(&manifest, w, h)?;
    }
    for h in &args.holdout {
        let known = manifest.light(h).is_some()
            || manifest.camera(h).is_some()
            || manifest.cameras.iter().any(|c| {
                manifest
                    .lights
                    .iter()
                    .any(|l| format!("{}_{}", c.id, l.id) == *h)
            });
        if !known {
            bail!("--holdout {h:?}: no light, camera or camera_light pair of that name in the rig");
        }
    }
    manifest.object_plane = material.object_plane;
    let opts = RenderOptions {
        spp: args.spp,
        seed: args.seed,
        walk: WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        },
    };
    let scene = Scene::new(&material).context("preparing the material")?;

    let start = Instant::now();
    let total_rows: u64 = manifest.cameras.iter().map(|c| u64::from(c.height)).sum();
    let bar = progress(total_rows, "rendering");
    let lights: Vec<_> = manifest.lights.iter().collect();
    let mut captures = Vec::new();
    let mut images = Vec::new();
    let mut masks = BTreeMap::new();
    let mut mask_paths = BTreeMap::new();
    let mut done_before = 0u64;
    // Mean relative Monte Carlo standard error of lit object pixels (before camera noise).
    let (mut noise_sum, mut noise_n) = (0.0f64, 0.0f64);
    for (ci, cam) in manifest.cameras.iter().enumerate() {
        let rendered = render_with_progress(&scene, cam, &lights, &opts, &bar, done_before)?;
        done_before += u64::from(cam.height);
        for (img, var) in rendered.images.iter().zip(&rendered.variance) {
            for (p, v) in img.data.iter().zip(&var.data) {
                let lum = p[0] + p[1] + p[2];
                if lum > 0.0 {
                    noise_sum += f64::from((v[0] + v[1] + v[2]).sqrt() / lum);
                    noise_n += 1.0;
                }
            }
        }
        for (li, (light, mut img)) in lights.iter().zip(rendered.images).enumerate() {
            let stream = (ci * lights.len() + li) as u64;
            add_camera_noise(&mut img, args.noise, args.seed ^ 0x006e_6f69_7365, stream);
            let holdout = args.holdout.iter().any(|h| {
                *h == light.id || *h == cam.id || *h == format!("{}_{}", cam.id, light.id)
            });
            captures.push(CaptureSpec {
                camera: cam.id.clone(),
                light: light.id.clone(),
                image: io::default_image_path(&cam.id, &light.id),
                holdout,
                extra: Default::default(),
            });
            images.push(img);
        }
        mask_paths.insert(cam.id.clone(), io::default_mask_path(&cam.id));
        masks.insert(cam.id.clone(), rendered.mask);
    }
    bar.finish_and_clear();
    manifest.captures = captures;
    manifest.masks = mask_paths;
    manifest.capture_info = Some(serde_json::json!({
        "tool": format!("lamina simulate {}", env!("CARGO_PKG_VERSION")),
        "notes": format!(
            "material {}, model {:?}, spp {}, noise {}, seed {}",
            args.material, material.model, args.spp, args.noise, args.seed
        ),
    }));
    let bundle = Bundle {
        manifest,
        images,
        masks,
        raw: Vec::new(),
    };
    io::write_bundle_path(&bundle, &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(t) = &args.truth {
        io::write_material_path(&material, t)
            .with_context(|| format!("writing {}", t.display()))?;
    }
    if let Some(sheet) = &args.contact_sheet {
        write_contact_sheet(&bundle, sheet)?;
    }
    eprintln!(
        "wrote {} ({} captures) in {:.1} s; Monte Carlo noise {:.2} % per pixel (mean relative standard error)",
        args.out.display(),
        bundle.images.len(),
        start.elapsed().as_secs_f64(),
        100.0 * noise_sum / noise_n.max(1.0)
    );
    Ok(())
}

/// Cameras as rows, lights as columns; held-out captures framed in red.
fn write_contact_sheet(bundle: &Bundle, path: &std::path::Path) -> Result<()> {
    let m = &bundle.manifest;
    let by_pair: BTreeMap<(&str, &str), (&RgbImage, bool)> = m
        .captures
        .iter()
        .zip(&bundle.images)
        .map(|(c, img)| ((c.camera.as_str(), c.light.as_str()), (img, c.holdout)))
        .collect();
    let rows: Vec<Vec<Tile<'_>>> = m
        .cameras
        .iter()
        .map(|cam| {
            m.lights
                .iter()
                .filter_map(|l| by_pair.get(&(cam.id.as_str(), l.id.as_str())))
                .map(|&(image, highlight)| Tile { image, highlight })
                .collect()
        })
        .collect();
    let (w, h, rgb) = contact_sheet(&rows, 2);
    let png = lamina_core::imageio::encode_png_rgb8(w, h, &rgb)?;
    io::native::write_file_atomic(path, &png)?;
    Ok(())
}
