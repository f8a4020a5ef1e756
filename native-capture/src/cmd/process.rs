//! `lamina process INPUT [--out BUNDLE]`: raw exposure series → bundle images (paper
//! Sec. 4.2): HDR merge, AHD demosaic, white balance, colour matrix and scale factors.
//! INPUT is a capture folder (`rig.json` + `raw/`) or a bundle folder with `raw/`.

use super::capture::DemosaicArg;
use crate::capture::develop::{develop_bundle, input_rig_path, write_bundle_out, DevelopOptions};
use crate::capture::progress_bar;
use crate::capture::rig::Rig;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Capture folder or bundle folder holding raw/.
    pub input: PathBuf,
    /// Bundle to write; default: the capture folder's name without `.capture`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rig file with newer calibration (default: the input's own rig.json / manifest.json).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = DemosaicArg::Ahd)]
    pub demosaic: DemosaicArg,
    /// Put the raw series into the bundle's raw/ too.
    #[arg(long)]
    pub raw_in_bundle: bool,
}

pub fn run(args: Args) -> Result<()> {
    let rig_path = match &args.rig {
        Some(p) => p.clone(),
        None => input_rig_path(&args.input)?,
    };
    let rig = Rig::load(&rig_path)?;
    rig.check_manifest()?;
    let out = match &args.out {
        Some(o) => o.clone(),
        None => {
            let s = args.input.to_string_lossy();
            match s.trim_end_matches('/').strip_suffix(".capture") {
                Some(stem) if !stem.is_empty() => PathBuf::from(stem),
                _ => bail!(
                    "{}: give --out (the input is not a NAME.capture folder)",
                    args.input.display()
                ),
            }
        }
    };
    // Rewriting a bundle in place must keep its raw/.
    let in_place = out.canonicalize().ok() == args.input.canonicalize().ok();
    let opts = DevelopOptions {
        demosaic: args.demosaic.into(),
        include_raw: args.raw_in_bundle || in_place,
        camera_rgb: false,
    };
    let pb = progress_bar(0, "images");
    let bundle = develop_bundle(&rig, &args.input, &opts, &pb);
    pb.finish_and_clear();
    let bundle = bundle.with_context(|| format!("processing {}", args.input.display()))?;
    write_bundle_out(&bundle, &out)?;
    eprintln!(
        "lamina: wrote {} ({} images)",
        out.display(),
        bundle.images.len()
    );
    Ok(())
}
