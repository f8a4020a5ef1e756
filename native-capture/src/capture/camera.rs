//! The camera abstraction the capture sequence drives: open a configured camera, set an
//! exposure, software-trigger and grab one raw frame. Aravis implements it for real
//! GenICam cameras (and Aravis's own in-process fake camera); the tests implement it
//! with synthetic scenes and injected faults so the HDR logic runs without hardware.

use anyhow::Result;
use lamina_core::raw::{RawFormat, RawMosaic};
use std::time::Duration;

/// Who a camera is (for the raw metadata and error messages).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DeviceInfo {
    /// The id Aravis opens it by.
    pub id: String,
    pub serial: String,
    pub vendor: String,
    pub model: String,
}

/// How the rig wants a camera set up (from the rig file's camera `extra` fields).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraConfig {
    /// PFNC pixel format to use (e.g. `BayerRG12p`); `None`: the deepest Bayer format the
    /// camera offers.
    pub pixel_format: Option<String>,
    /// Fixed analog gain (camera units, usually dB); `None`: the camera's minimum.
    pub gain: Option<f64>,
}

/// One raw frame as grabbed.
#[derive(Clone, Debug)]
pub struct Frame {
    pub mosaic: RawMosaic,
    pub format: RawFormat,
    /// The exposure the camera reports having used, µs.
    pub exposure_us: f64,
    /// Camera timestamp, ns (0 if unknown).
    pub timestamp_ns: u64,
}

/// A configured camera: manual exposure and gain, software trigger, acquisition running.
pub trait Camera {
    fn info(&self) -> &DeviceInfo;
    /// The pixel format frames arrive in.
    fn raw_format(&self) -> RawFormat;
    /// The exposure range the camera accepts, µs.
    fn exposure_bounds_us(&self) -> Result<(f64, f64)>;
    /// Sets the exposure time and returns the value the camera actually uses (cameras
    /// round to their line time), µs.
    fn set_exposure_us(&mut self, exposure_us: f64) -> Result<f64>;
    /// Software-triggers one exposure and waits up to `timeout` for its frame.
    fn grab(&mut self, timeout: Duration) -> Result<Frame>;
}

/// Opens cameras by the rig's device string.
pub trait CameraProvider {
    fn open(&mut self, device: &str, config: &CameraConfig) -> Result<Box<dyn Camera>>;
}

#[cfg(test)]
pub mod sim {
    //! A synthetic camera for tests: a known radiance scene, a linear 12-bit sensor with
    //! saturation, and injectable faults.

    use super::*;
    use anyhow::bail;
    use lamina_core::raw::{CfaPattern, Packing};
    use std::collections::BTreeMap;

    /// What goes wrong, and when (counted in frames grabbed by this camera).
    #[derive(Clone, Debug, Default)]
    pub struct Faults {
        /// The camera disappears (every call fails) after this many frames.
        pub vanish_after: Option<usize>,
        /// This frame (0-based) times out.
        pub timeout_at: Option<usize>,
    }

    /// Radiance (DN per second) at photosite (x, y) under the scene's light.
    pub type Scene = fn(usize, usize) -> f64;

    pub struct SimCamera {
        pub info: DeviceInfo,
        pub width: usize,
        pub height: usize,
        pub scene: Scene,
        pub exposure_us: f64,
        pub grabbed: usize,
        pub faults: Faults,
        /// Shared with the test: how the world is lit (the lit LED channel), read at grab.
        pub lit: std::sync::Arc<std::sync::Mutex<Option<u32>>>,
    }

    impl Camera for SimCamera {
        fn info(&self) -> &DeviceInfo {
            &self.info
        }
        fn raw_format(&self) -> RawFormat {
            RawFormat {
                pattern: CfaPattern::Rggb,
                bits: 12,
                packing: Packing::LsbPacked,
            }
        }
        fn exposure_bounds_us(&self) -> Result<(f64, f64)> {
            Ok((20.0, 4e6))
        }
        fn set_exposure_us(&mut self, exposure_us: f64) -> Result<f64> {
            if self.faults.vanish_after.is_some_and(|n| self.grabbed >= n) {
                bail!("camera {}: device not found (disconnected?)", self.info.id);
            }
            // Round to a 10 µs line time, as real cameras do.
            self.exposure_us = (exposure_us / 10.0).round() * 10.0;
            Ok(self.exposure_us)
        }
        fn grab(&mut self, timeout: Duration) -> Result<Frame> {
            if self.faults.vanish_after.is_some_and(|n| self.grabbed >= n) {
                bail!("camera {}: device not found (disconnected?)", self.info.id);
            }
            if self.faults.timeout_at == Some(self.grabbed) {
                self.grabbed += 1;
                bail!(
                    "camera {}: no frame within {} ms of the trigger",
                    self.info.id,
                    timeout.as_millis()
                );
            }
            self.grabbed += 1;
            let lit = *self.lit.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
            let gain = match lit {
                Some(ch) => 1.0 + ch as f64,
                None => 0.0, // lights off: only the black level
            };
            let t_s = self.exposure_us * 1e-6;
            let data = (0..self.width * self.height)
                .map(|i| {
                    let l = (self.scene)(i % self.width, i / self.width) * gain;
                    (64.0 + l * t_s).round().clamp(0.0, 4095.0) as u16
                })
                .collect();
            let f = self.raw_format();
            Ok(Frame {
                mosaic: RawMosaic::new(self.width, self.height, f.pattern, 12, data)?,
                format: f,
                exposure_us: self.exposure_us,
                timestamp_ns: self.grabbed as u64,
            })
        }
    }

    /// Opens `SimCamera`s by device string, with per-device faults.
    #[derive(Default)]
    pub struct SimProvider {
        pub faults: BTreeMap<String, Faults>,
        pub lit: std::sync::Arc<std::sync::Mutex<Option<u32>>>,
        pub size: (usize, usize),
        pub scene: Option<Scene>,
        pub opened: Vec<String>,
    }

    fn default_scene(x: usize, y: usize) -> f64 {
        // 200 … 200 000 DN/s: needs several exposures.
        200.0 * 10f64.powf(3.0 * ((x + 2 * y) % 37) as f64 / 36.0)
    }

    impl CameraProvider for SimProvider {
        fn open(&mut self, device: &str, _config: &CameraConfig) -> Result<Box<dyn Camera>> {
            self.opened.push(device.to_string());
            let (w, h) = if self.size == (0, 0) {
                (16, 12)
            } else {
                self.size
            };
            Ok(Box::new(SimCamera {
                info: DeviceInfo {
                    id: device.to_string(),
                    serial: device.to_string(),
                    vendor: "Sim".into(),
                    model: "SimCam".into(),
                },
                width: w,
                height: h,
                scene: self.scene.unwrap_or(default_scene),
                exposure_us: 1000.0,
                grabbed: 0,
                faults: self.faults.get(device).cloned().unwrap_or_default(),
                lit: self.lit.clone(),
            }))
        }
    }
}
