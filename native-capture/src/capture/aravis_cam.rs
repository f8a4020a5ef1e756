//! [`Camera`] for GenICam cameras through Aravis (GigE Vision, USB3 Vision).
//!
//! Set-up, in the order cameras want it: range checking on (a value out of a feature's
//! range is an error, not silently clamped), acquisition stopped, the pixel format (the
//! rig's, or the deepest raw Bayer format offered), auto exposure and auto gain off, a
//! fixed gain, continuous acquisition mode with the frame-start trigger on software, then
//! a stream with a few buffers and acquisition started. Each [`grab`](Camera::grab)
//! fires `TriggerSoftware` and waits for that one frame. Exposure goes through Aravis's
//! own setter, which knows whether a camera calls it `ExposureTime` (SFNC) or
//! `ExposureTimeAbs` (older GigE cameras).
//!
//! A device string `fake:SERIAL` opens Aravis's in-process fake camera (`ArvFakeDevice`)
//! with that serial: the real Aravis code paths, no hardware and no network.

use super::camera::{Camera, CameraConfig, CameraProvider, DeviceInfo, Frame};
use anyhow::{anyhow, bail, Context, Result};
use aravis::prelude::*;
use lamina_core::raw::{Packing, RawFormat, RawMosaic};
use std::time::Duration;

/// Buffers queued on the stream: one frame is in flight at a time, spares absorb a
/// stray frame (a camera that fires once on trigger-mode change).
const N_BUFFERS: usize = 3;

pub struct AravisCamera {
    cam: aravis::Camera,
    stream: aravis::Stream,
    format: RawFormat,
    info: DeviceInfo,
}

/// Opens cameras through Aravis.
#[derive(Default)]
pub struct AravisProvider;

impl CameraProvider for AravisProvider {
    fn open(&mut self, device: &str, config: &CameraConfig) -> Result<Box<dyn Camera>> {
        Ok(Box::new(AravisCamera::open(device, config)?))
    }
}

fn gerr(what: &str, id: &str) -> impl FnOnce(aravis::glib::Error) -> anyhow::Error {
    let (what, id) = (what.to_string(), id.to_string());
    move |e| anyhow!("camera {id}: {what}: {}", e.message())
}

/// The devices Aravis can see, as "id (vendor model, serial)" lines for error messages.
fn device_list() -> Vec<String> {
    // SAFETY: Aravis's device list is global state; the capture tool touches it from one
    // thread only, and only to build this message.
    let list = unsafe { aravis::get_device_list() };
    list.iter()
        .map(|d| {
            format!(
                "{} ({} {}, {})",
                d.id.to_string_lossy(),
                d.vendor.to_string_lossy(),
                d.model.to_string_lossy(),
                d.physical_id.to_string_lossy()
            )
        })
        .collect()
}

/// Preference order when the rig names no pixel format: deepest first, packed (less
/// bandwidth) before unpacked.
const FORMAT_PREFERENCE: [(u8, Packing); 7] = [
    (12, Packing::LsbPacked),
    (12, Packing::GigEPacked),
    (12, Packing::Unpacked),
    (10, Packing::LsbPacked),
    (10, Packing::GigEPacked),
    (10, Packing::Unpacked),
    (8, Packing::Unpacked),
];

impl AravisCamera {
    pub fn open(device: &str, config: &CameraConfig) -> Result<Self> {
        let cam = if let Some(serial) = device.strip_prefix("fake:") {
            let dev = aravis::FakeDevice::new(serial)
                .map_err(gerr("cannot create Aravis's fake device", device))?;
            aravis::Camera::with_device(&dev).map_err(gerr("cannot open fake camera", device))?
        } else {
            aravis::Camera::new(Some(device)).map_err(|e| {
                let found = device_list();
                anyhow!(
                    "camera {device}: cannot open it ({}); cameras found: {}",
                    e.message(),
                    if found.is_empty() {
                        "none".to_string()
                    } else {
                        found.join(", ")
                    }
                )
            })?
        };
        Self::configure(cam, device, config)
    }

    fn configure(cam: aravis::Camera, device: &str, config: &CameraConfig) -> Result<Self> {
        let id = device;
        cam.set_range_check_policy(aravis::RangeCheckPolicy::Enable);
        // A camera left streaming by a crashed run refuses most changes: stop it first.
        let _ = cam.stop_acquisition();
        let info = DeviceInfo {
            id: device.to_string(),
            serial: cam
                .device_serial_number()
                .map(|s| s.to_string())
                .unwrap_or_default(),
            vendor: cam.vendor_name().map(|s| s.to_string()).unwrap_or_default(),
            model: cam.model_name().map(|s| s.to_string()).unwrap_or_default(),
        };

        // Pixel format.
        let available: Vec<String> = cam
            .dup_available_pixel_formats_as_strings()
            .map_err(gerr("cannot list pixel formats", id))?
            .iter()
            .map(|s| s.to_string())
            .collect();
        let wanted = match &config.pixel_format {
            Some(name) => {
                RawFormat::from_pfnc_name(name)
                    .with_context(|| format!("camera {id}: rig pixel_format"))?;
                if !available.iter().any(|a| a == name) {
                    bail!(
                        "camera {id}: pixel format {name} not offered (offered: {})",
                        available.join(", ")
                    );
                }
                name.clone()
            }
            None => {
                let parsed: Vec<(String, RawFormat)> = available
                    .iter()
                    .filter_map(|a| RawFormat::from_pfnc_name(a).ok().map(|f| (a.clone(), f)))
                    .collect();
                FORMAT_PREFERENCE
                    .iter()
                    .find_map(|(bits, packing)| {
                        parsed
                            .iter()
                            .find(|(_, f)| f.bits == *bits && f.packing == *packing)
                            .map(|(n, _)| n.clone())
                    })
                    .ok_or_else(|| {
                        anyhow!(
                            "camera {id}: offers no raw Bayer pixel format (offered: {})",
                            available.join(", ")
                        )
                    })?
            }
        };
        cam.set_pixel_format_from_string(&wanted)
            .map_err(gerr("cannot set the pixel format", id))?;
        let code = cam
            .pixel_format()
            .map_err(gerr("cannot read the pixel format", id))?
            .raw();
        let format = RawFormat::from_pfnc_code(code)
            .with_context(|| format!("camera {id}: after selecting {wanted}"))?;

        // Manual exposure and gain: HDR needs the sensor's response to be fixed.
        if cam.is_exposure_auto_available().unwrap_or(false) {
            cam.set_exposure_time_auto(aravis::Auto::Off)
                .map_err(gerr("cannot switch auto exposure off", id))?;
        }
        if cam.is_gain_auto_available().unwrap_or(false) {
            cam.set_gain_auto(aravis::Auto::Off)
                .map_err(gerr("cannot switch auto gain off", id))?;
        }
        if cam.is_gain_available().unwrap_or(false) {
            let gain = match config.gain {
                Some(g) => g,
                None => cam.gain_bounds().map(|(lo, _)| lo).unwrap_or(0.0),
            };
            cam.set_gain(gain)
                .map_err(gerr(&format!("cannot set gain {gain}"), id))?;
        } else if config.gain.is_some() {
            bail!("camera {id}: the rig sets a gain but the camera has no Gain feature");
        }

        // One frame per software trigger.
        cam.set_acquisition_mode(aravis::AcquisitionMode::Continuous)
            .map_err(gerr("cannot set continuous acquisition", id))?;
        cam.set_trigger("Software")
            .map_err(gerr("cannot select the software trigger", id))?;

        let stream = cam
            .create_stream()
            .map_err(gerr("cannot create a stream", id))?;
        let payload = cam
            .payload()
            .map_err(gerr("cannot read the payload size", id))? as usize;
        for _ in 0..N_BUFFERS {
            stream.push_buffer(aravis::Buffer::new_allocate(payload));
        }
        cam.start_acquisition()
            .map_err(gerr("cannot start acquisition", id))?;
        Ok(Self {
            cam,
            stream,
            format,
            info,
        })
    }
}

impl Camera for AravisCamera {
    fn info(&self) -> &DeviceInfo {
        &self.info
    }

    fn raw_format(&self) -> RawFormat {
        self.format
    }

    fn exposure_bounds_us(&self) -> Result<(f64, f64)> {
        self.cam
            .exposure_time_bounds()
            .map_err(gerr("cannot read the exposure range", &self.info.id))
    }

    fn set_exposure_us(&mut self, exposure_us: f64) -> Result<f64> {
        let id = &self.info.id;
        self.cam
            .set_exposure_time(exposure_us)
            .map_err(gerr(&format!("cannot set exposure {exposure_us} µs"), id))?;
        self.cam
            .exposure_time()
            .map_err(gerr("cannot read the exposure back", id))
    }

    fn grab(&mut self, timeout: Duration) -> Result<Frame> {
        let id = self.info.id.clone();
        // A stale frame (e.g. one fired when the trigger mode changed) is not ours.
        while let Some(b) = self.stream.try_pop_buffer() {
            self.stream.push_buffer(b);
        }
        // One can still arrive after that drain (filled before the trigger, delivered
        // late under load): Aravis stamps each buffer with the host's wall clock when it
        // arrives (`system_timestamp`, CLOCK_REALTIME like `SystemTime`), so a frame
        // stamped before the trigger went out was exposed with an earlier setting and is
        // put back. Aravis's stamps have microsecond resolution, hence the slack; a stamp
        // of 0, or one on another clock (over an hour off), is no evidence: accepted.
        let trigger_ns = wall_clock_ns();
        self.cam
            .software_trigger()
            .map_err(gerr("software trigger failed (disconnected?)", &id))?;
        let deadline = std::time::Instant::now() + timeout;
        let buf = loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let buf = self
                .stream
                .timeout_pop_buffer(left.as_micros() as u64)
                .ok_or_else(|| {
                    anyhow!(
                        "camera {id}: no frame within {} ms of the trigger (disconnected, or the trigger not wired?)",
                        timeout.as_millis()
                    )
                })?;
            let stamp_ns = buf.system_timestamp();
            if is_before_trigger(stamp_ns, trigger_ns) {
                self.stream.push_buffer(buf);
                continue;
            }
            break buf;
        };
        let status = buf.status();
        if status != aravis::BufferStatus::Success {
            self.stream.push_buffer(buf);
            bail!("camera {id}: frame arrived incomplete ({status:?})");
        }
        let (w, h) = (buf.image_width() as usize, buf.image_height() as usize);
        let code = buf.image_pixel_format().raw();
        let bytes = buf.image_data();
        let timestamp_ns = buf.timestamp();
        self.stream.push_buffer(buf);
        let format = RawFormat::from_pfnc_code(code)
            .with_context(|| format!("camera {id}: frame pixel format"))?;
        let mosaic = RawMosaic::decode(format, w, h, &bytes)
            .with_context(|| format!("camera {id}: decoding a frame"))?;
        let exposure_us = self
            .cam
            .exposure_time()
            .map_err(gerr("cannot read the exposure back", &id))?;
        Ok(Frame {
            mosaic,
            format,
            exposure_us,
            timestamp_ns,
        })
    }
}

/// Whether a buffer's host stamp shows it arrived before the trigger went out.
fn is_before_trigger(stamp_ns: u64, trigger_ns: u64) -> bool {
    const SLACK_NS: u64 = 1_000;
    const OTHER_CLOCK_NS: u64 = 3_600 * 1_000_000_000;
    stamp_ns != 0 && stamp_ns + SLACK_NS < trigger_ns && trigger_ns - stamp_ns < OTHER_CLOCK_NS
}

/// Nanoseconds since the Unix epoch on the host's wall clock (0 if it reads before 1970).
fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl Drop for AravisCamera {
    fn drop(&mut self) {
        let _ = self.cam.stop_acquisition();
    }
}

#[cfg(test)]
pub mod tests {
    //! Against Aravis's in-process fake camera: the library's real code paths.

    use super::*;
    use lamina_core::raw::CfaPattern;
    use std::sync::Mutex;

    /// Aravis's global state (device lists, the GenICam parser) is not safe to use from
    /// several threads at once; the test harness runs tests in parallel, so they take turns.
    pub(crate) static ARAVIS_LOCK: Mutex<()> = Mutex::new(());

    /// Takes the Aravis lock, and makes sure device discovery only ever looks at the
    /// in-process Fake interface: GigE Vision discovery would broadcast on the machine's
    /// networks, USB3 Vision would probe its buses. Tests must not do either.
    pub(crate) fn aravis_lock() -> std::sync::MutexGuard<'static, ()> {
        let g = ARAVIS_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: plain calls into Aravis's interface registry with NUL-terminated ids
        // it returned itself, serialised by the lock.
        unsafe {
            let n = aravis_sys::arv_get_n_interfaces();
            let ids: Vec<std::ffi::CString> = (0..n)
                .filter_map(|i| {
                    let p = aravis_sys::arv_get_interface_id(i);
                    (!p.is_null()).then(|| std::ffi::CStr::from_ptr(p).to_owned())
                })
                .collect();
            for id in &ids {
                if id.as_bytes() == b"Fake" {
                    aravis_sys::arv_enable_interface(id.as_ptr());
                } else {
                    aravis_sys::arv_disable_interface(id.as_ptr());
                }
            }
        }
        g
    }

    #[test]
    fn discovery_is_limited_to_the_fake_interface() {
        let _g = aravis_lock();
        // With only the Fake interface enabled, the device list is Aravis's "Fake_1".
        let list = device_list();
        assert!(list.iter().all(|d| d.starts_with("Fake_1")), "{list:?}");
    }

    #[test]
    fn fake_camera_open_configure_trigger_acquire() {
        let _g = aravis_lock();
        let mut cam = AravisCamera::open("fake:LAMINA01", &CameraConfig::default()).expect(
            "Aravis's fake camera must open (is libaravis installed? scripts/install-deps.sh)",
        );
        // The fake camera offers 8-bit Bayer only: the deepest raw Bayer format it has.
        let f = cam.raw_format();
        assert_eq!(f.bits, 8);
        assert_eq!(f.packing, Packing::Unpacked);
        assert_eq!(cam.info().serial, "LAMINA01");
        let (lo, hi) = cam.exposure_bounds_us().unwrap();
        assert!(lo > 0.0 && hi >= 2e6, "{lo} {hi}");
        // The fake camera's pattern brightens with log10(exposure / 10 ms).
        let t = cam.set_exposure_us(20_000.0).unwrap();
        assert!((t - 20_000.0).abs() < 1.0, "{t}");
        let bright = cam.grab(Duration::from_secs(3)).unwrap();
        assert_eq!(bright.mosaic.width, 512);
        assert_eq!(bright.mosaic.height, 512);
        assert_eq!(bright.exposure_us, t);
        cam.set_exposure_us(2_000.0).unwrap();
        let dark = cam.grab(Duration::from_secs(3)).unwrap();
        let mean = |f: &Frame| f.mosaic.data.iter().map(|&v| v as f64).sum::<f64>();
        assert!(mean(&bright) > mean(&dark));
        // Range checking on: an exposure far outside the range is refused.
        assert!(cam.set_exposure_us(1e12).is_err());
    }

    #[test]
    fn fake_camera_rig_pixel_format_and_gain() {
        let _g = aravis_lock();
        let cfg = CameraConfig {
            pixel_format: Some("BayerGR8".into()),
            gain: Some(2.0),
        };
        let mut cam = AravisCamera::open("fake:LAMINA02", &cfg).unwrap();
        assert_eq!(cam.raw_format().pattern, CfaPattern::Grbg);
        let frame = cam.grab(Duration::from_secs(3)).unwrap();
        assert_eq!(frame.format.pattern, CfaPattern::Grbg);
        let bad = CameraConfig {
            pixel_format: Some("BayerRG12p".into()),
            gain: None,
        };
        let err = AravisCamera::open("fake:LAMINA03", &bad)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("not offered"), "{err}");
    }

    #[test]
    fn only_a_frame_stamped_before_the_trigger_is_stale() {
        let t = 1_800_000_000_000_000_000; // 2027, in ns
        assert!(is_before_trigger(t - 5_000_000, t)); // 5 ms before: an earlier frame
        assert!(!is_before_trigger(t + 5_000_000, t)); // after: ours
        assert!(!is_before_trigger(t - 500, t)); // within the stamps' microsecond
        assert!(!is_before_trigger(0, t)); // the transport stamps nothing
                                           // Another clock (e.g. monotonic):
        assert!(!is_before_trigger(12_345_678_901, t));
        // On Aravis's fake camera: a frame of an earlier trigger carries a host stamp on the
        // wall clock, which the rule tells stale against a later trigger (a stamp on
        // another clock would be accepted, and the rule would protect nothing); a grab
        // after it still gets its own frame.
        let _g = aravis_lock();
        let mut cam = AravisCamera::open("fake:LAMINA04", &CameraConfig::default()).unwrap();
        cam.cam.software_trigger().unwrap();
        let stray = cam
            .stream
            .timeout_pop_buffer(3_000_000)
            .expect("the stray frame");
        let stamp_ns = stray.system_timestamp();
        cam.stream.push_buffer(stray);
        std::thread::sleep(Duration::from_millis(2));
        assert!(is_before_trigger(stamp_ns, wall_clock_ns()), "{stamp_ns}");
        cam.grab(Duration::from_secs(3)).unwrap();
    }

    #[test]
    fn missing_camera_is_a_clear_error() {
        let _g = aravis_lock();
        let err = AravisCamera::open("NoSuchCamera-1234", &CameraConfig::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("NoSuchCamera-1234") && err.contains("cameras found"),
            "{err}"
        );
    }
}
