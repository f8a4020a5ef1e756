//! `lamina render` (cli.md): what a bundle's camera sees under one of its lights with a
//! material — the same measurement model as `simulate`, so a held-out photo and its
//! render compare pixel for pixel.

use super::common::{load_material, progress, render_with_progress};
use anyhow::{Context, Result};
use lamina_core::bundle::io;
use lamina_core::layered::{Estimator, WalkConfig};
use lamina_core::material::ModelKind;
use lamina_core::render::{RenderOptions, Scene};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The material (folder, `.laminamat`, or `example:leaf` / `example:paper`).
    #[arg(long)]
    pub material: String,
    /// The bundle whose camera and light to use.
    #[arg(long)]
    pub bundle: PathBuf,
    #[arg(long)]
    pub camera: String,
    #[arg(long)]
    pub light: String,
    /// Output EXR (linear RGB, float).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 16)]
    pub spp: u32,
    #[arg(long, default_value_t = 2)]
    pub seed: u64,
}

pub fn run(args: Args) -> Result<()> {
    anyhow::ensure!(args.spp >= 1, "--spp must be at least 1");
    let bundle = io::read_bundle_path(&args.bundle)
        .with_context(|| format!("bundle {}", args.bundle.display()))?;
    let m = &bundle.manifest;
    let cam = m.camera(&args.camera).with_context(|| {
        format!(
            "--camera {:?}: not a camera of {}",
            args.camera,
            args.bundle.display()
        )
    })?;
    let light = m.light(&args.light).with_context(|| {
        format!(
            "--light {:?}: not a light of {}",
            args.light,
            args.bundle.display()
        )
    })?;
    let material = load_material(&args.material, ModelKind::Layered, 256, 1)?;
    let opts = RenderOptions {
        spp: args.spp,
        seed: args.seed,
        walk: WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        },
    };
    let scene = Scene::new(&material).context("preparing the material")?;
    let bar = progress(u64::from(cam.height), "rendering");
    let out = render_with_progress(&scene, cam, &[light], &opts, &bar, 0);
    bar.finish_and_clear();
    let mut out = out?;
    let image = out.images.swap_remove(0);
    let exr = lamina_core::imageio::encode_exr_rgb(&image)?;
    io::native::write_file_atomic(&args.out, &exr)
        .with_context(|| format!("writing {}", args.out.display()))?;
    Ok(())
}
