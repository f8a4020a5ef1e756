//! `lamina mask INPUT --light ID …`: foreground masks from a back-lit capture (threshold +
//! morphological cleanup, `lamina_core::mask`), written as editable 8-bit PNGs to
//! `INPUT/masks/<camera>.png`, where `lamina process` picks them up.

use crate::capture::develop::{develop_pair, input_rig_path, write_mask, DevelopOptions};
use crate::capture::rig::Rig;
use anyhow::{anyhow, Context, Result};
use lamina_core::mask::{foreground_mask, luminance, MaskParams};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Capture folder (or bundle folder with raw/).
    pub input: PathBuf,
    /// Back light(s): each camera uses the first one listed on the other side of the object.
    #[arg(long = "light", required = true)]
    pub lights: Vec<String>,
    /// Only these cameras (default: all).
    #[arg(long = "camera")]
    pub cameras: Vec<String>,
    /// Fixed luminance threshold (default: Otsu on log luminance).
    #[arg(long)]
    pub threshold: Option<f32>,
    /// The object is brighter than the background (front-lit on a dark ground).
    #[arg(long)]
    pub bright_object: bool,
    /// Opening radius (pixels), removes specks.
    #[arg(long, default_value_t = 2)]
    pub open: usize,
    /// Closing radius (pixels), fills cracks.
    #[arg(long, default_value_t = 2)]
    pub close: usize,
    /// Components smaller than this (pixels) are dropped.
    #[arg(long, default_value_t = 64)]
    pub min_area: usize,
}

pub fn run(args: Args) -> Result<()> {
    let rig = Rig::load(&input_rig_path(&args.input)?)?;
    for l in &args.lights {
        if rig.manifest.light(l).is_none() {
            return Err(anyhow!("--light {l}: no such light in {}", rig.source));
        }
    }
    for c in &args.cameras {
        if rig.manifest.camera(c).is_none() {
            return Err(anyhow!("--camera {c}: no such camera in {}", rig.source));
        }
    }
    let params = MaskParams {
        threshold: args.threshold,
        object_is_dark: !args.bright_object,
        open_radius: args.open,
        close_radius: args.close,
        min_area: args.min_area,
        fill_holes: true,
    };
    for (ci, cam) in rig.manifest.cameras.iter().enumerate() {
        if !args.cameras.is_empty() && !args.cameras.contains(&cam.id) {
            continue;
        }
        let light = args
            .lights
            .iter()
            .find(|l| rig.manifest.light(l).is_some_and(|ls| ls.side != cam.side))
            .ok_or_else(|| {
                anyhow!(
                    "camera {}: none of the --light lights is behind the object from its side",
                    cam.id
                )
            })?;
        let li = rig
            .lights
            .iter()
            .position(|l| &l.id == light)
            .ok_or_else(|| anyhow!("light {light} missing"))?;
        let img = develop_pair(&rig, &args.input, ci, li, &DevelopOptions::default())
            .with_context(|| format!("mask for camera {}", cam.id))?;
        let (mask, t) = foreground_mask(&luminance(&img), &params);
        let path = args.input.join("masks").join(format!("{}.png", cam.id));
        write_mask(&path, &mask)?;
        let frac =
            mask.data.iter().filter(|&&v| v == 255).count() as f64 / mask.data.len().max(1) as f64;
        eprintln!(
            "lamina: {}: light {light}, threshold {}, {:.1} % object",
            path.display(),
            t.map_or("none (no split found)".to_string(), |t| format!("{t:.4}")),
            100.0 * frac
        );
    }
    Ok(())
}
