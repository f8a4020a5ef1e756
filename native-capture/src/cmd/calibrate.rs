//! `lamina calibrate …` (paper Sec. 5.1), each sub-command updating the rig file in place
//! (atomically):
//! - `color`: white balance and camera → linear sRGB matrix of one camera from a
//!   colour-checker capture, by least squares against the chart's reference values
//!   (the ColorChecker 24 ships; `--reference` takes others);
//! - `gray`: per-camera and per-light radiance scale factors from gray-card captures;
//! - `import`: camera intrinsics, distortion and poses, and light positions, from OpenCV
//!   `FileStorage` YAML/JSON.

use crate::capture::develop::{develop_pair, DevelopOptions};
use crate::capture::opencv;
use crate::capture::rig::{save_manifest, Rig};
use anyhow::{anyhow, bail, Context, Result};
use lamina_core::calib::{fit_scale_factors, gray_card_ratio, GrayCard, PairScale};
use lamina_core::color::{
    chart_patch_means, colorchecker24_linear, fit_color_correction, COLORCHECKER24_NEUTRALS,
};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// White balance + colour matrix of one camera from a colour-checker capture.
    Color(ColorArgs),
    /// Per-camera and per-light scale factors from gray-card captures.
    Gray(GrayArgs),
    /// Intrinsics/poses (per camera) and light positions from OpenCV FileStorage files.
    Import(ImportArgs),
}

// The help texts show JSON (`[r,g,b]`), not intra-doc links.
#[allow(rustdoc::broken_intra_doc_links)]
#[derive(clap::Args)]
pub struct ColorArgs {
    /// Rig file to update.
    #[arg(long)]
    pub rig: PathBuf,
    /// Capture folder holding the chart's raw series.
    #[arg(long)]
    pub capture: PathBuf,
    #[arg(long)]
    pub camera: String,
    #[arg(long)]
    pub light: String,
    /// Image corners of the chart's patch grid: top-left of the first patch ("dark skin"),
    /// top-right, bottom-right, bottom-left: "x,y x,y x,y x,y" (pixels).
    #[arg(long)]
    pub corners: String,
    /// Fraction of each patch cell sampled (its centre).
    #[arg(long, default_value_t = 0.5)]
    pub fraction: f64,
    /// Reference chart instead of the ColorChecker 24: JSON {"cols": 6, "rows": 4,
    /// "linear_srgb": [[r,g,b], …] row by row, "neutrals": [indices]}.
    #[arg(long)]
    pub reference: Option<PathBuf>,
}

// The help texts show JSON (`[r,g,b]`), not intra-doc links.
#[allow(rustdoc::broken_intra_doc_links)]
#[derive(clap::Args)]
pub struct GrayArgs {
    #[arg(long)]
    pub rig: PathBuf,
    /// Card file: {"albedo": 0.18, "size_mm": [w, h], "sessions": [{"capture": DIR,
    /// "center": [x,y,z], "normal": [..], "u_axis": [..]}, …]} (capture paths relative
    /// to the card file).
    #[arg(long)]
    pub card: PathBuf,
    /// Ignore this much of the card's border (mm).
    #[arg(long, default_value_t = 5.0)]
    pub margin_mm: f64,
    /// A (camera, light) pair counts when at least this many card pixels are seen lit.
    #[arg(long, default_value_t = 200)]
    pub min_pixels: usize,
}

#[derive(clap::Args)]
pub struct ImportArgs {
    #[arg(long)]
    pub rig: PathBuf,
    /// CAMERA_ID=FILE: an OpenCV calibration (camera_matrix, distortion_coefficients,
    /// image size, and/or R|rvec + T|tvec world→camera).
    #[arg(long = "camera", value_name = "ID=FILE")]
    pub cameras: Vec<String>,
    /// FileStorage with `light_positions` (N×3) [+ `light_ids`, `light_axes`].
    #[arg(long)]
    pub lights: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    match args.what {
        What::Color(a) => color(a),
        What::Gray(a) => gray(a),
        What::Import(a) => import(a),
    }
}

fn parse_corners(s: &str) -> Result<[[f64; 2]; 4]> {
    let pts: Vec<[f64; 2]> = s
        .split_whitespace()
        .map(|p| {
            let v: Vec<f64> = p
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|_| anyhow!("--corners: {p:?} is not x,y"))?;
            match v.as_slice() {
                [x, y] => Ok([*x, *y]),
                _ => bail!("--corners: {p:?} is not x,y"),
            }
        })
        .collect::<Result<_>>()?;
    pts.try_into()
        .map_err(|v: Vec<[f64; 2]>| anyhow!("--corners needs 4 points, got {}", v.len()))
}

fn index_of(rig: &Rig, camera: &str, light: &str) -> Result<(usize, usize)> {
    let ci = rig
        .cameras
        .iter()
        .position(|c| c.id == camera)
        .ok_or_else(|| anyhow!("no camera {camera:?} in {}", rig.source))?;
    let li = rig
        .lights
        .iter()
        .position(|l| l.id == light)
        .ok_or_else(|| anyhow!("no light {light:?} in {}", rig.source))?;
    Ok((ci, li))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ChartReference {
    cols: usize,
    rows: usize,
    linear_srgb: Vec<[f64; 3]>,
    neutrals: Vec<usize>,
}

fn color(a: ColorArgs) -> Result<()> {
    let mut rig = Rig::load(&a.rig)?;
    let (ci, li) = index_of(&rig, &a.camera, &a.light)?;
    let corners = parse_corners(&a.corners)?;
    let reference = match &a.reference {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
            let r: ChartReference = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a chart reference", p.display()))?;
            if r.linear_srgb.len() != r.cols * r.rows {
                bail!(
                    "{}: {} values for a {}x{} chart",
                    p.display(),
                    r.linear_srgb.len(),
                    r.cols,
                    r.rows
                );
            }
            r
        }
        None => ChartReference {
            cols: 6,
            rows: 4,
            linear_srgb: colorchecker24_linear(),
            neutrals: COLORCHECKER24_NEUTRALS.to_vec(),
        },
    };
    // The chart in the camera's own RGB: merged and demosaiced, not colour-corrected.
    let img = develop_pair(
        &rig,
        &a.capture,
        ci,
        li,
        &DevelopOptions {
            camera_rgb: true,
            ..Default::default()
        },
    )?;
    let measured = chart_patch_means(&img, corners, reference.cols, reference.rows, a.fraction)?;
    let cc = fit_color_correction(&measured, &reference.linear_srgb, &reference.neutrals)?;
    // Report the fit's residual on the patches (exposure normalised on the neutrals).
    let corrected: Vec<[f32; 3]> = measured
        .iter()
        .map(|m| cc.apply_px(m.map(|v| v as f32), [1.0; 3]))
        .collect();
    let (mut sn, mut sr) = (0.0, 0.0);
    for &i in &reference.neutrals {
        sn += corrected[i].iter().map(|&v| v as f64).sum::<f64>();
        sr += reference.linear_srgb[i].iter().sum::<f64>();
    }
    let k = sr / sn;
    let rms = (corrected
        .iter()
        .zip(&reference.linear_srgb)
        .map(|(c, r)| {
            (0..3)
                .map(|j| (c[j] as f64 * k - r[j]).powi(2))
                .sum::<f64>()
        })
        .sum::<f64>()
        / (3 * corrected.len()) as f64)
        .sqrt();
    rig.manifest.cameras[ci]
        .extra
        .insert("color".into(), serde_json::to_value(cc)?);
    save_manifest(&rig.manifest, &a.rig)?;
    eprintln!(
        "lamina: camera {}: white balance {:?}, matrix {:?}; patch RMS error {:.4} (linear sRGB); {} updated",
        a.camera,
        cc.white_balance,
        cc.camera_to_srgb,
        rms,
        a.rig.display()
    );
    Ok(())
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CardFile {
    albedo: f64,
    size_mm: [f64; 2],
    sessions: Vec<CardSession>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CardSession {
    capture: PathBuf,
    center: [f64; 3],
    normal: [f64; 3],
    u_axis: [f64; 3],
}

fn gray(a: GrayArgs) -> Result<()> {
    let mut rig = Rig::load(&a.rig)?;
    let text = std::fs::read_to_string(&a.card).with_context(|| format!("{}", a.card.display()))?;
    let card: CardFile = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a gray-card file", a.card.display()))?;
    let base = a.card.parent().unwrap_or(Path::new("."));
    let mut obs = Vec::new();
    for (si, s) in card.sessions.iter().enumerate() {
        let dir = base.join(&s.capture);
        let gc = GrayCard {
            center: s.center,
            normal: s.normal,
            u_axis: s.u_axis,
            size_mm: card.size_mm,
            albedo: card.albedo,
        };
        for ci in 0..rig.cameras.len() {
            for li in 0..rig.lights.len() {
                let pair = crate::capture::rig::pair_name(&rig.cameras[ci].id, &rig.lights[li].id);
                if crate::capture::store::read_series(&dir, &pair)?.is_none() {
                    continue;
                }
                // Colour-corrected, unscaled.
                let mut probe = rig.clone();
                probe.cameras[ci].radiance_scale = [1.0; 3];
                probe.lights[li].radiance_scale = [1.0; 3];
                let img = develop_pair(&probe, &dir, ci, li, &DevelopOptions::default())?;
                let r = gray_card_ratio(
                    &img,
                    &rig.manifest.cameras[ci],
                    &rig.manifest.lights[li],
                    &gc,
                    a.margin_mm,
                    a.min_pixels,
                )
                .with_context(|| format!("{}: sessions[{si}]", a.card.display()))?;
                if let Some(ratio) = r {
                    obs.push(PairScale {
                        camera: ci,
                        light: li,
                        ratio,
                    });
                }
            }
        }
    }
    let f = fit_scale_factors(rig.cameras.len(), rig.lights.len(), &obs).map_err(|e| {
        anyhow!(
            "{e} ({} usable (camera, light) pairs in {})",
            obs.len(),
            a.card.display()
        )
    })?;
    for (ci, s) in f.camera.iter().enumerate() {
        rig.manifest.cameras[ci]
            .extra
            .insert("radiance_scale".into(), serde_json::to_value(s)?);
    }
    for (li, s) in f.light.iter().enumerate() {
        rig.manifest.lights[li]
            .extra
            .insert("radiance_scale".into(), serde_json::to_value(s)?);
    }
    save_manifest(&rig.manifest, &a.rig)?;
    eprintln!(
        "lamina: radiance scale factors from {} (camera, light) pairs written to {}",
        obs.len(),
        a.rig.display()
    );
    Ok(())
}

fn import(a: ImportArgs) -> Result<()> {
    if a.cameras.is_empty() && a.lights.is_none() {
        bail!("nothing to import: give --camera ID=FILE and/or --lights FILE");
    }
    let mut rig = Rig::load(&a.rig)?;
    for spec in &a.cameras {
        let (id, file) = spec
            .split_once('=')
            .ok_or_else(|| anyhow!("--camera {spec:?}: expected ID=FILE"))?;
        let cam = rig
            .manifest
            .cameras
            .iter_mut()
            .find(|c| c.id == id)
            .ok_or_else(|| anyhow!("--camera {id}: no such camera in {}", a.rig.display()))?;
        let fs = opencv::read_filestorage(Path::new(file))?;
        let done = opencv::import_camera(cam, &fs, file)?;
        eprintln!(
            "lamina: camera {id}: imported {} from {file}",
            done.join(", ")
        );
    }
    if let Some(p) = &a.lights {
        let fs = opencv::read_filestorage(p)?;
        let n = opencv::import_lights(&mut rig.manifest.lights, &fs, &p.display().to_string())?;
        eprintln!("lamina: imported {n} light positions from {}", p.display());
    }
    // Re-check the result before writing it.
    Rig::from_manifest(rig.manifest.clone(), &a.rig.display().to_string())?.check_manifest()?;
    save_manifest(&rig.manifest, &a.rig)
}
