//! `lamina capture --rig RIG --out BUNDLE`: drives the rig (paper Sec. 4.2) — every light
//! in turn, an exposure series per camera — into a resumable capture folder, then
//! processes it into the bundle.

use crate::capture::aravis_cam::AravisProvider;
use crate::capture::develop::{develop_bundle, write_bundle_out, DevelopOptions};
use crate::capture::leds::{self, sim::SimController, LedController, SharedLeds};
use crate::capture::progress_bar;
use crate::capture::rig::Rig;
use crate::capture::sequence::run_capture;
use crate::capture::store::Disk;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

#[derive(clap::Args)]
pub struct Args {
    /// Rig file: a bundle manifest without captures, plus the hardware fields.
    #[arg(long)]
    pub rig: PathBuf,
    /// The bundle to write (a folder, or a `.lamina` file).
    #[arg(long)]
    pub out: PathBuf,
    /// Capture folder for the raw series (resumable); default: OUT.capture.
    #[arg(long)]
    pub capture_dir: Option<PathBuf>,
    /// Only capture; run `lamina process` on the capture folder later.
    #[arg(long)]
    pub no_process: bool,
    /// Also put the raw series into the bundle's raw/ (held in memory: small rigs only).
    #[arg(long)]
    pub raw_in_bundle: bool,
    /// Demosaicing algorithm.
    #[arg(long, value_enum, default_value_t = DemosaicArg::Ahd)]
    pub demosaic: DemosaicArg,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum DemosaicArg {
    Ahd,
    Bilinear,
}

impl From<DemosaicArg> for lamina_core::hdr::Demosaic {
    fn from(d: DemosaicArg) -> Self {
        match d {
            DemosaicArg::Ahd => Self::Ahd,
            DemosaicArg::Bilinear => Self::Bilinear,
        }
    }
}

/// `OUT.capture` beside the bundle.
pub fn default_capture_dir(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_os_string();
    s.push(".capture");
    PathBuf::from(s)
}

/// Connects to the rig's LED controller; `sim` starts a simulated one on a pty (dry runs).
pub fn connect_leds(rig: &Rig) -> Result<(SharedLeds, Option<SimController>)> {
    let port = rig.led_port.as_deref().unwrap_or_default();
    if port == "sim" {
        let channels = rig
            .lights
            .iter()
            .filter_map(|l| l.led_channel)
            .max()
            .map_or(1, |m| m + 1);
        let sim = SimController::spawn(
            channels,
            leds::sim::Behavior::Normal,
            Arc::new(Mutex::new(None)),
        )?;
        let c = sim.connect(leds::DEFAULT_REPLY_TIMEOUT)?;
        return Ok((Arc::new(Mutex::new(c)), Some(sim)));
    }
    let c = LedController::open(port)?;
    Ok((Arc::new(Mutex::new(c)), None))
}

pub fn run(args: Args) -> Result<()> {
    let rig = Rig::load(&args.rig)?;
    rig.check_for_capture()?;
    let dir = args
        .capture_dir
        .clone()
        .unwrap_or_else(|| default_capture_dir(&args.out));
    let (leds, _sim) = connect_leds(&rig)?;
    {
        let c = leds::lock(&leds);
        eprintln!(
            "lamina: LED controller on {}: firmware {}, {} channels",
            c.port_name(),
            c.firmware,
            c.channels
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    leds::install_ctrlc_handler(leds.clone(), stop.clone())?;
    let pb = progress_bar(0, "series");
    let result = run_capture(&rig, &dir, &mut AravisProvider, &leds, &Disk, &stop, &pb);
    pb.finish_and_clear();
    let summary = result.with_context(|| {
        format!(
            "capture stopped; lights off; finished series are kept in {} — rerun the same command to resume",
            dir.display()
        )
    })?;
    eprintln!(
        "lamina: captured {} series ({} frames), {} already on disk, in {}",
        summary.captured,
        summary.frames,
        summary.skipped,
        dir.display()
    );
    if args.no_process {
        return Ok(());
    }
    let opts = DevelopOptions {
        demosaic: args.demosaic.into(),
        include_raw: args.raw_in_bundle,
        camera_rgb: false,
    };
    let pb = progress_bar(0, "images");
    let bundle = develop_bundle(&rig, &dir, &opts, &pb);
    pb.finish_and_clear();
    let bundle = bundle.with_context(|| format!("processing {}", dir.display()))?;
    write_bundle_out(&bundle, &args.out)?;
    eprintln!("lamina: wrote {}", args.out.display());
    if args.raw_in_bundle {
        // Everything the capture folder held is in the bundle now.
        std::fs::remove_dir_all(&dir)
            .with_context(|| format!("removing the capture folder {}", dir.display()))?;
    } else {
        eprintln!(
            "lamina: the raw series stay in {} (`lamina process` reruns from it)",
            dir.display()
        );
    }
    Ok(())
}
