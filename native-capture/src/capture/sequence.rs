//! The capture sequence (paper Sec. 4.2): for each light, switched on alone, for each
//! camera, an exposure series starting at `start_us` (2 s) and halving until no pixel is
//! saturated. Raw frames go to the capture folder as they arrive (see `store`), so a
//! failure loses at most the series in progress, and a rerun resumes where it stopped.
//!
//! Lights: everything off before the first light, between lights, and — through the
//! [`LightsOff`] guard — when the sequence ends for any reason.

use super::camera::{Camera, CameraProvider, Frame};
use super::leds::{lock, LedState, LightsOff, SharedLeds};
use super::rig::{pair_name, Rig};
use super::store::{self, FrameMeta, SeriesMeta, Storage};
use anyhow::{anyhow, bail, Context, Result};
use indicatif::ProgressBar;
use lamina_core::hdr::count_saturated;
use lamina_core::raw::pgm;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What a run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CaptureSummary {
    /// Series captured by this run.
    pub captured: usize,
    /// Series already on disk, skipped.
    pub skipped: usize,
    /// Frames grabbed by this run.
    pub frames: usize,
}

/// Why a series ended.
const UNSATURATED: &str = "unsaturated";
const MIN_EXPOSURE: &str = "min_exposure";
const MAX_FRAMES: &str = "max_frames";

/// Prepares the capture folder: a new one gets the rig; an existing one must have been
/// started with the same hardware set-up.
pub fn prepare_capture_dir(rig: &Rig, dir: &Path, storage: &dyn Storage) -> Result<()> {
    let rig_path = dir.join("rig.json");
    if rig_path.exists() {
        let old = super::rig::Rig::load(&rig_path)
            .with_context(|| format!("resuming from {}", dir.display()))?;
        if old.capture_identity() != rig.capture_identity() {
            bail!(
                "{} was started with a different rig (cameras, lights, channels or exposure plan differ); \
                 finish it with that rig, or capture into another folder",
                dir.display()
            );
        }
    }
    // Always (re)write it: calibration fields may have been updated since.
    let text = serde_json::to_vec_pretty(&rig.manifest)?;
    storage
        .write_atomic(&rig_path, &text)
        .map_err(|e| store::describe_write_error(&rig_path, &e))
}

/// Runs the whole sequence into `dir`. `stop` (Ctrl-C) is checked between frames.
pub fn run_capture(
    rig: &Rig,
    dir: &Path,
    cameras: &mut dyn CameraProvider,
    leds: &SharedLeds,
    storage: &dyn Storage,
    stop: &AtomicBool,
    progress: &ProgressBar,
) -> Result<CaptureSummary> {
    rig.check_for_capture()?;
    prepare_capture_dir(rig, dir, storage)?;
    let mut summary = CaptureSummary::default();

    // What is left to do, light by light.
    let mut pending: Vec<(usize, Vec<usize>)> = Vec::new();
    for (li, light) in rig.lights.iter().enumerate() {
        let mut cams = Vec::new();
        for (ci, cam) in rig.cameras.iter().enumerate() {
            let pair = pair_name(&cam.id, &light.id);
            match store::read_series(dir, &pair) {
                Ok(Some(_)) => summary.skipped += 1,
                // A damaged series.json is redone, not trusted.
                Ok(None) | Err(_) => {
                    let _ = std::fs::remove_file(store::series_json(dir, &pair));
                    store::clear_unfinished(dir, &pair)?;
                    cams.push(ci);
                }
            }
        }
        if !cams.is_empty() {
            pending.push((li, cams));
        }
    }
    let todo: usize = pending.iter().map(|(_, c)| c.len()).sum();
    progress.set_length(todo as u64);
    if todo == 0 {
        return Ok(summary);
    }

    // Open every camera still needed before any light goes on: a missing camera fails fast.
    let mut open: Vec<Option<Box<dyn Camera>>> = (0..rig.cameras.len()).map(|_| None).collect();
    for (_, cams) in &pending {
        for &ci in cams {
            if open[ci].is_none() {
                let c = &rig.cameras[ci];
                let device = c.device.as_deref().unwrap_or_default();
                progress.set_message(format!("opening camera {} ({device})", c.id));
                open[ci] = Some(
                    cameras
                        .open(device, &c.config)
                        .with_context(|| format!("camera {}", c.id))?,
                );
            }
        }
    }

    let _guard = LightsOff::new(leds.clone());
    lock(leds)
        .off()
        .context("switching all lights off before the capture")?;
    // A dark frame per camera (all lights off, shortest exposure): the black level,
    // unless the rig fixes it.
    for (ci, cam) in open.iter_mut().enumerate() {
        if let Some(cam) = cam {
            if store::read_series(dir, &store::dark_name(&rig.cameras[ci].id))
                .ok()
                .flatten()
                .is_none()
            {
                check_stop(stop)?;
                capture_dark(rig, dir, ci, cam.as_mut(), storage)
                    .with_context(|| format!("dark frame, camera {}", rig.cameras[ci].id))?;
                summary.frames += 1;
            }
        }
    }
    for (li, cams) in &pending {
        let light = &rig.lights[*li];
        let channel = light.led_channel.unwrap_or_default();
        check_stop(stop)?;
        {
            let mut c = lock(leds);
            c.on(channel)
                .with_context(|| format!("switching light {} (channel {channel}) on", light.id))?;
            // Trust but verify: a miswired or confused controller shows here.
            let state = c
                .state()
                .with_context(|| format!("checking light {} is on", light.id))?;
            if state != LedState::On(channel) {
                bail!(
                    "light {}: the controller reports {state:?} after `ON {channel}`",
                    light.id
                );
            }
        }
        if rig.exposure.settle_ms > 0 {
            std::thread::sleep(Duration::from_millis(rig.exposure.settle_ms));
        }
        for &ci in cams {
            let cam_id = &rig.cameras[ci].id;
            let cam = open[ci]
                .as_mut()
                .ok_or_else(|| anyhow!("camera {cam_id} not open"))?;
            let frames = capture_series(rig, dir, ci, *li, cam.as_mut(), storage, stop, progress)
                .with_context(|| format!("light {}, camera {cam_id}", light.id))?;
            summary.captured += 1;
            summary.frames += frames;
            progress.inc(1);
        }
        lock(leds)
            .off()
            .with_context(|| format!("switching light {} off", light.id))?;
    }
    Ok(summary)
}

fn check_stop(stop: &AtomicBool) -> Result<()> {
    if stop.load(Ordering::SeqCst) {
        bail!("interrupted");
    }
    Ok(())
}

/// One exposure series; returns the number of frames.
#[allow(clippy::too_many_arguments)]
fn capture_series(
    rig: &Rig,
    dir: &Path,
    ci: usize,
    li: usize,
    cam: &mut dyn Camera,
    storage: &dyn Storage,
    stop: &AtomicBool,
    progress: &ProgressBar,
) -> Result<usize> {
    let rc = &rig.cameras[ci];
    let light = &rig.lights[li];
    let pair = pair_name(&rc.id, &light.id);
    let sdir = store::series_dir(dir, &pair);
    let plan = &rig.exposure;
    let format = cam.raw_format();
    let saturation_dn = rc.saturation_dn.unwrap_or(0.95 * format.max_value() as f32);
    let (lo, hi) = cam.exposure_bounds_us()?;
    let min_us = plan.min_us.max(lo);
    let mut t_us = plan.start_us.min(hi);
    let mut frames: Vec<FrameMeta> = Vec::new();
    let mut first: Option<Frame> = None;
    let stop_reason = loop {
        check_stop(stop)?;
        progress.set_message(format!(
            "light {} · camera {} · {}",
            light.id,
            rc.id,
            human_exposure(t_us)
        ));
        let actual = cam.set_exposure_us(t_us)?;
        let timeout = Duration::from_micros(actual.max(0.0) as u64)
            + Duration::from_millis(plan.timeout_margin_ms);
        let frame = cam
            .grab(timeout)
            .with_context(|| format!("exposure {} ({})", frames.len(), human_exposure(actual)))?;
        if let Some(f0) = &first {
            if f0.mosaic.width != frame.mosaic.width
                || f0.mosaic.height != frame.mosaic.height
                || f0.format != frame.format
            {
                bail!("the camera changed its frame size or pixel format mid-series");
            }
        }
        let saturated = count_saturated(&frame.mosaic, saturation_dn);
        let file = store::frame_file(frames.len(), frame.exposure_us);
        let path = sdir.join(&file);
        storage
            .write_atomic(&path, &pgm::encode_pgm(&frame.mosaic))
            .map_err(|e| store::describe_write_error(&path, &e))?;
        frames.push(FrameMeta {
            file,
            exposure_us: frame.exposure_us,
            requested_exposure_us: t_us,
            saturated_pixels: saturated,
            max_dn: frame.mosaic.data.iter().copied().max().unwrap_or(0),
            timestamp_ns: frame.timestamp_ns,
        });
        if first.is_none() {
            first = Some(frame);
        }
        if saturated <= plan.saturated_pixels_allowed {
            break UNSATURATED;
        }
        if frames.len() >= plan.max_frames {
            break MAX_FRAMES;
        }
        if t_us / 2.0 < min_us {
            break MIN_EXPOSURE;
        }
        t_us /= 2.0;
    };
    let f0 = first.ok_or_else(|| anyhow!("no frame captured"))?;
    let meta = SeriesMeta {
        camera: rc.id.clone(),
        light: light.id.clone(),
        led_channel: light.led_channel,
        device: cam.info().clone(),
        pixel_format: f0.format.pfnc_name(),
        pattern: f0.mosaic.pattern,
        bits: f0.mosaic.bits,
        width: f0.mosaic.width,
        height: f0.mosaic.height,
        saturation_dn,
        frames,
        stop_reason: stop_reason.to_string(),
        captured_at: store::now_rfc3339(),
    };
    if stop_reason != UNSATURATED {
        progress.println(format!(
            "lamina: warning: light {} camera {}: still saturated at the shortest exposure ({}); the brightest pixels are lower bounds",
            light.id,
            rc.id,
            stop_reason
        ));
    }
    let n = meta.frames.len();
    let path = store::series_json(dir, &pair);
    storage
        .write_atomic(&path, &serde_json::to_vec_pretty(&meta)?)
        .map_err(|e| store::describe_write_error(&path, &e))?;
    Ok(n)
}

/// One frame with every light off at the series' shortest exposure, stored like a
/// one-frame series under `raw/<camera>.dark/`.
fn capture_dark(
    rig: &Rig,
    dir: &Path,
    ci: usize,
    cam: &mut dyn Camera,
    storage: &dyn Storage,
) -> Result<()> {
    let rc = &rig.cameras[ci];
    let name = store::dark_name(&rc.id);
    store::clear_unfinished(dir, &name)?;
    let (lo, _) = cam.exposure_bounds_us()?;
    let actual = cam.set_exposure_us(rig.exposure.min_us.max(lo))?;
    let timeout = Duration::from_micros(actual.max(0.0) as u64)
        + Duration::from_millis(rig.exposure.timeout_margin_ms);
    let frame = cam.grab(timeout)?;
    let file = store::frame_file(0, frame.exposure_us);
    let path = store::series_dir(dir, &name).join(&file);
    storage
        .write_atomic(&path, &pgm::encode_pgm(&frame.mosaic))
        .map_err(|e| store::describe_write_error(&path, &e))?;
    let meta = SeriesMeta {
        camera: rc.id.clone(),
        light: String::new(),
        led_channel: None,
        device: cam.info().clone(),
        pixel_format: frame.format.pfnc_name(),
        pattern: frame.mosaic.pattern,
        bits: frame.mosaic.bits,
        width: frame.mosaic.width,
        height: frame.mosaic.height,
        saturation_dn: frame.format.max_value() as f32,
        frames: vec![FrameMeta {
            file,
            exposure_us: frame.exposure_us,
            requested_exposure_us: rig.exposure.min_us.max(lo),
            saturated_pixels: 0,
            max_dn: frame.mosaic.data.iter().copied().max().unwrap_or(0),
            timestamp_ns: frame.timestamp_ns,
        }],
        stop_reason: "dark".into(),
        captured_at: store::now_rfc3339(),
    };
    let path = store::series_json(dir, &name);
    storage
        .write_atomic(&path, &serde_json::to_vec_pretty(&meta)?)
        .map_err(|e| store::describe_write_error(&path, &e))
}

pub fn human_exposure(us: f64) -> String {
    if us >= 1e6 {
        format!("{:.3} s", us * 1e-6)
    } else if us >= 1e3 {
        format!("{:.3} ms", us * 1e-3)
    } else {
        format!("{us:.0} µs")
    }
}

#[cfg(test)]
pub mod tests {
    use super::*;
    use crate::capture::camera::sim::{Faults, SimProvider};
    use crate::capture::leds::sim::{Behavior, SimController};
    use crate::capture::leds::LedController;
    use crate::capture::rig::tests::test_rig_json;
    use crate::capture::store::{tempdir, Disk};
    use std::sync::{Arc, Mutex};

    pub fn sim_rig(dir_hint: &str) -> Rig {
        let json = test_rig_json(
            16,
            12,
            "sim",
            [&format!("{dir_hint}-a"), &format!("{dir_hint}-b")],
        );
        Rig::from_manifest(serde_json::from_str(&json).unwrap(), "rig.json").unwrap()
    }

    pub fn leds_for(sim: &SimController) -> SharedLeds {
        let c: LedController = sim.connect(Duration::from_millis(300)).unwrap();
        Arc::new(Mutex::new(c))
    }

    /// A disk that fills up after `ok_writes` files.
    pub struct FillingDisk {
        pub ok_writes: Mutex<usize>,
    }
    impl Storage for FillingDisk {
        fn write_atomic(&self, path: &Path, bytes: &[u8]) -> std::io::Result<()> {
            let mut n = self.ok_writes.lock().unwrap();
            if *n == 0 {
                return Err(std::io::Error::from_raw_os_error(28));
            }
            *n -= 1;
            store::write_atomic(path, bytes)
        }
    }

    fn run(
        rig: &Rig,
        dir: &Path,
        prov: &mut SimProvider,
        leds: &SharedLeds,
        storage: &dyn Storage,
    ) -> Result<CaptureSummary> {
        run_capture(
            rig,
            dir,
            prov,
            leds,
            storage,
            &AtomicBool::new(false),
            &ProgressBar::hidden(),
        )
    }

    #[test]
    fn full_sequence_halves_until_unsaturated_and_lights_each_alone() {
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::Normal, lit.clone()).unwrap();
        let leds = leds_for(&sim);
        let dir = tempdir("seq-full");
        let rig = sim_rig("full");
        let mut prov = SimProvider {
            lit: lit.clone(),
            ..Default::default()
        };
        let s = run(&rig, &dir, &mut prov, &leds, &Disk).unwrap();
        assert_eq!((s.captured, s.skipped), (6, 0));
        assert_eq!(sim.lit_now(), None);
        // Request order: off, then each light on alone and off again; finally off.
        let reqs = sim.requests();
        let ons: Vec<&String> = reqs.iter().filter(|r| r.starts_with("ON")).collect();
        assert!(reqs.contains(&"STATE?".to_string()));
        assert_eq!(ons, ["ON 0", "ON 1", "ON 3"]);
        assert_eq!(reqs.last().map(String::as_str), Some("OFF"));
        for cam in ["front0", "back0"] {
            for (light, ch) in [("f0", 0u32), ("f1", 1), ("b0", 3)] {
                let meta = store::read_series(&dir, &pair_name(cam, light))
                    .unwrap()
                    .unwrap();
                assert_eq!(meta.led_channel, Some(ch));
                assert_eq!(meta.stop_reason, UNSATURATED);
                // 64 ms, 32, 16, ... each half the previous; only the last unsaturated.
                for (k, f) in meta.frames.iter().enumerate() {
                    assert!((f.requested_exposure_us - 64000.0 / 2f64.powi(k as i32)).abs() < 1e-6);
                    assert_eq!(
                        f.saturated_pixels == 0,
                        k + 1 == meta.frames.len(),
                        "{cam} {light} {k}"
                    );
                }
                assert!(meta.frames.len() >= 2);
                // Frames were grabbed with this light on (the sim camera sees the channel).
                let frames = store::read_frames(&dir, &pair_name(cam, light), &meta).unwrap();
                let last = &frames.last().unwrap().0;
                let peak = last.data.iter().copied().max().unwrap() as f64;
                let t = meta.frames.last().unwrap().exposure_us * 1e-6;
                let want = 64.0 + 200_000.0 * (1.0 + ch as f64) * t;
                assert!((peak - want).abs() <= 1.0, "{peak} vs {want}");
            }
        }
        // A rerun finds everything on disk and switches no light on.
        let before = sim.requests().len();
        let s2 = run(&rig, &dir, &mut prov, &leds, &Disk).unwrap();
        assert_eq!((s2.captured, s2.skipped), (0, 6));
        assert!(!sim.requests()[before..].iter().any(|r| r.starts_with("ON")));
    }

    #[test]
    fn camera_vanishing_mid_series_then_resume() {
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::Normal, lit.clone()).unwrap();
        let leds = leds_for(&sim);
        let dir = tempdir("seq-vanish");
        let rig = sim_rig("vanish");
        let mut faults = std::collections::BTreeMap::new();
        // back0 disappears during its second series (light f1).
        faults.insert(
            "vanish-b".to_string(),
            Faults {
                vanish_after: Some(5),
                ..Default::default()
            },
        );
        let mut prov = SimProvider {
            lit: lit.clone(),
            faults,
            ..Default::default()
        };
        let err = format!(
            "{:#}",
            run(&rig, &dir, &mut prov, &leds, &Disk).unwrap_err()
        );
        assert!(
            err.contains("camera back0") && err.contains("disconnected"),
            "{err}"
        );
        assert_eq!(sim.lit_now(), None, "light left on after the error");
        assert!(store::read_series(&dir, "front0_f0").unwrap().is_some());
        assert!(store::read_series(&dir, "back0_f1").unwrap().is_none());
        // Camera back again: the rerun redoes only what is missing.
        let mut prov = SimProvider {
            lit: lit.clone(),
            ..Default::default()
        };
        let s = run(&rig, &dir, &mut prov, &leds, &Disk).unwrap();
        assert_eq!(s.skipped + s.captured, 6);
        assert!(s.skipped >= 2 && s.captured >= 1);
        assert_eq!(sim.lit_now(), None);
    }

    #[test]
    fn frame_timeout_is_a_clear_error_and_lights_go_off() {
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::Normal, lit.clone()).unwrap();
        let leds = leds_for(&sim);
        let dir = tempdir("seq-timeout");
        let rig = sim_rig("timeout");
        let mut faults = std::collections::BTreeMap::new();
        faults.insert(
            "timeout-a".to_string(),
            Faults {
                timeout_at: Some(1),
                ..Default::default()
            },
        );
        let mut prov = SimProvider {
            lit,
            faults,
            ..Default::default()
        };
        let err = format!(
            "{:#}",
            run(&rig, &dir, &mut prov, &leds, &Disk).unwrap_err()
        );
        assert!(
            err.contains("no frame within") && err.contains("light f0, camera front0"),
            "{err}"
        );
        assert_eq!(sim.lit_now(), None);
        // The half-done series left nothing that looks finished.
        assert!(store::read_series(&dir, "front0_f0").unwrap().is_none());
    }

    #[test]
    fn led_err_reply_and_silent_controller() {
        // ERR on switching light f1 (channel 1) on.
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::RefuseOn(vec![1]), lit.clone()).unwrap();
        let leds = leds_for(&sim);
        let dir = tempdir("seq-ledERR");
        let rig = sim_rig("ledERR");
        let mut prov = SimProvider {
            lit: lit.clone(),
            ..Default::default()
        };
        let err = format!(
            "{:#}",
            run(&rig, &dir, &mut prov, &leds, &Disk).unwrap_err()
        );
        assert!(
            err.contains("light f1 (channel 1) on") && err.contains("ERR"),
            "{err}"
        );
        assert_eq!(sim.lit_now(), None);
        assert!(store::read_series(&dir, "back0_f0").unwrap().is_some());

        // A controller that stops answering mid-capture.
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::SilentAfter(4), lit.clone()).unwrap();
        let leds = leds_for(&sim); // uses 2 replies (ID?, OFF)
        let dir = tempdir("seq-ledsilent");
        let mut prov = SimProvider {
            lit,
            ..Default::default()
        };
        let err = format!(
            "{:#}",
            run(&rig, &dir, &mut prov, &leds, &Disk).unwrap_err()
        );
        assert!(err.contains("no reply to"), "{err}");
    }

    #[test]
    fn full_disk_mid_capture_then_resume() {
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::Normal, lit.clone()).unwrap();
        let leds = leds_for(&sim);
        let dir = tempdir("seq-disk");
        let rig = sim_rig("disk");
        let mut prov = SimProvider {
            lit: lit.clone(),
            ..Default::default()
        };
        let disk = FillingDisk {
            ok_writes: Mutex::new(9),
        };
        let err = format!(
            "{:#}",
            run(&rig, &dir, &mut prov, &leds, &disk).unwrap_err()
        );
        assert!(err.contains("disk full writing"), "{err}");
        assert_eq!(sim.lit_now(), None);
        // No temporary files left behind anywhere.
        fn walk(p: &Path, out: &mut Vec<String>) {
            for e in std::fs::read_dir(p).unwrap() {
                let e = e.unwrap();
                if e.path().is_dir() {
                    walk(&e.path(), out)
                } else {
                    out.push(e.file_name().to_string_lossy().to_string())
                }
            }
        }
        let mut files = Vec::new();
        walk(&dir, &mut files);
        assert!(
            !files.iter().any(|f| f.starts_with(store::TMP_PREFIX)),
            "{files:?}"
        );
        let s = run(&rig, &dir, &mut prov, &leds, &Disk).unwrap();
        assert_eq!(s.captured + s.skipped, 6);
        assert!(s.skipped >= 1);
    }

    #[test]
    fn interrupted_between_frames() {
        let lit = Arc::new(Mutex::new(None));
        let sim = SimController::spawn(4, Behavior::Normal, lit.clone()).unwrap();
        let leds = leds_for(&sim);
        let dir = tempdir("seq-stop");
        let rig = sim_rig("stop");
        let mut prov = SimProvider {
            lit,
            ..Default::default()
        };
        let stop = AtomicBool::new(true);
        let err = run_capture(
            &rig,
            &dir,
            &mut prov,
            &leds,
            &Disk,
            &stop,
            &ProgressBar::hidden(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("interrupted"), "{err}");
        assert_eq!(sim.lit_now(), None);
    }

    #[test]
    fn resuming_with_a_different_rig_is_refused() {
        let dir = tempdir("seq-rigchange");
        let rig = sim_rig("x");
        prepare_capture_dir(&rig, &dir, &Disk).unwrap();
        let other = sim_rig("y");
        let err = prepare_capture_dir(&other, &dir, &Disk)
            .unwrap_err()
            .to_string();
        assert!(err.contains("different rig"), "{err}");
    }
}
