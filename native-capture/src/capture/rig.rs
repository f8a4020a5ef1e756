//! The rig file: a bundle manifest without captures (`bundle.md`), plus the hardware and
//! calibration the capture and processing need, kept in the manifest's `extra` fields
//! (unknown to other readers, who keep and ignore them):
//!
//! ```json
//! { "format": "lamina-bundle", "version": 1, "units": "mm", "object_plane": {...},
//!   "led_port": "/dev/ttyACM0",
//!   "exposure": { "start_us": 2000000, "min_us": 30, "max_frames": 16,
//!                 "saturated_pixels_allowed": 0, "settle_ms": 200, "timeout_margin_ms": 3000 },
//!   "holdout": [ { "camera": "front2" }, { "camera": "front0", "light": "f5" } ],
//!   "cameras": [ { "id": "front0", ..., "device": "Allied Vision-1AB22C00041A",
//!                  "pixel_format": "BayerRG12p", "gain": 0.0, "black_level_dn": 0,
//!                  "saturation_dn": 3890,
//!                  "color": { "white_balance": [..], "camera_to_srgb": [[..], [..], [..]] },
//!                  "radiance_scale": [1, 1, 1] } ],
//!   "lights": [ { "id": "f0", ..., "led_channel": 0, "radiance_scale": [1, 1, 1] } ] }
//! ```
//!
//! Only the capture needs `led_port`, `device` and `led_channel`; processing runs from the
//! same file (or a bundle's manifest) without them.

use super::camera::CameraConfig;
use anyhow::{anyhow, bail, Context, Result};
use lamina_core::bundle::manifest::{BUNDLE_FORMAT, BUNDLE_VERSION};
use lamina_core::bundle::Manifest;
use lamina_core::color::ColorCorrection;
use serde_json::{Map, Value};
use std::collections::BTreeSet;
use std::path::Path;

/// When an exposure series stops (paper Sec. 4.2: "beginning with a 2 s exposure time and
/// successively halving the time until no pixels are saturated").
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExposurePlan {
    /// First exposure, µs.
    pub start_us: f64,
    /// Never expose shorter than this (nor below the camera's minimum), µs.
    pub min_us: f64,
    /// At most this many frames per series.
    pub max_frames: usize,
    /// The series ends once at most this many photosites are saturated (hot pixels).
    pub saturated_pixels_allowed: usize,
    /// Wait after switching a light on before the first exposure (LED warm-up), ms.
    pub settle_ms: u64,
    /// Frame timeout beyond the exposure time, ms.
    pub timeout_margin_ms: u64,
}

impl Default for ExposurePlan {
    fn default() -> Self {
        Self {
            start_us: 2e6,
            min_us: 10.0,
            max_frames: 20,
            saturated_pixels_allowed: 0,
            settle_ms: 200,
            timeout_margin_ms: 3000,
        }
    }
}

/// One camera's hardware and calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct RigCamera {
    pub id: String,
    /// Aravis device id or serial (`fake:SERIAL`: Aravis's fake camera); capture only.
    pub device: Option<String>,
    pub config: CameraConfig,
    /// Sensor black level, DN; `None`: 0.
    pub black_level_dn: Option<f32>,
    /// Saturation threshold, DN; `None`: 95 % of full scale.
    pub saturation_dn: Option<f32>,
    pub color: ColorCorrection,
    pub radiance_scale: [f64; 3],
}

#[derive(Clone, Debug, PartialEq)]
pub struct RigLight {
    pub id: String,
    /// Controller channel; capture only.
    pub led_channel: Option<u32>,
    pub radiance_scale: [f64; 3],
}

/// Captures excluded from fitting: every pair matching a rule (a missing field matches all).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoldoutRule {
    #[serde(default)]
    pub camera: Option<String>,
    #[serde(default)]
    pub light: Option<String>,
}

#[derive(Clone, Debug)]
pub struct Rig {
    /// The manifest, captures and masks cleared; extras kept.
    pub manifest: Manifest,
    pub led_port: Option<String>,
    pub exposure: ExposurePlan,
    pub holdout: Vec<HoldoutRule>,
    /// Same order as `manifest.cameras`.
    pub cameras: Vec<RigCamera>,
    /// Same order as `manifest.lights`.
    pub lights: Vec<RigLight>,
    /// Where it was read from (for messages).
    pub source: String,
}

fn get_f64(extra: &Map<String, Value>, key: &str, at: &str) -> Result<Option<f64>> {
    match extra.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v
            .as_f64()
            .map(Some)
            .ok_or_else(|| anyhow!("{at}: `{key}` must be a number, got {v}")),
    }
}

fn get_scale(extra: &Map<String, Value>, at: &str) -> Result<[f64; 3]> {
    let s = match extra.get("radiance_scale") {
        None | Some(Value::Null) => [1.0; 3],
        Some(Value::Number(n)) => [n.as_f64().unwrap_or(f64::NAN); 3],
        Some(v) => serde_json::from_value::<[f64; 3]>(v.clone()).map_err(|_| {
            anyhow!("{at}: `radiance_scale` must be a number or [r, g, b], got {v}")
        })?,
    };
    if s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        bail!("{at}: `radiance_scale` must be positive, got {s:?}");
    }
    Ok(s)
}

impl Rig {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a rig file (a bundle manifest)", path.display()))?;
        Self::from_manifest(manifest, &path.display().to_string())
    }

    pub fn from_manifest(mut manifest: Manifest, source: &str) -> Result<Self> {
        if manifest.format != BUNDLE_FORMAT {
            bail!(
                "{source}: `format` is {:?}, expected {BUNDLE_FORMAT:?}",
                manifest.format
            );
        }
        if manifest.version != BUNDLE_VERSION {
            bail!(
                "{source}: `version` {} is not one this tool knows ({BUNDLE_VERSION})",
                manifest.version
            );
        }
        if manifest.cameras.is_empty() || manifest.lights.is_empty() {
            bail!("{source}: a rig needs at least one camera and one light");
        }
        manifest.captures.clear();
        manifest.masks.clear();
        let mut ids = BTreeSet::new();
        for c in &manifest.cameras {
            if !ids.insert(format!("camera {}", c.id)) {
                bail!("{source}: camera id {:?} appears twice", c.id);
            }
            if c.id.is_empty() || c.id.contains(['/', '\\']) {
                bail!("{source}: camera id {:?} must be non-empty without '/' or '\\' (it names files)", c.id);
            }
        }
        for l in &manifest.lights {
            if !ids.insert(format!("light {}", l.id)) {
                bail!("{source}: light id {:?} appears twice", l.id);
            }
            if l.id.is_empty() || l.id.contains(['/', '\\']) {
                bail!("{source}: light id {:?} must be non-empty without '/' or '\\' (it names files)", l.id);
            }
        }
        // Files are named `<camera>_<light>`: two pairs must not share a name.
        let mut names = BTreeSet::new();
        for c in &manifest.cameras {
            for l in &manifest.lights {
                if !names.insert(pair_name(&c.id, &l.id)) {
                    bail!(
                        "{source}: camera/light ids make the file name {:?} ambiguous; rename one",
                        pair_name(&c.id, &l.id)
                    );
                }
            }
        }
        let led_port = match manifest.extra.get("led_port") {
            None | Some(Value::Null) => None,
            Some(Value::String(s)) => Some(s.clone()),
            Some(v) => bail!("{source}: `led_port` must be a string, got {v}"),
        };
        let exposure: ExposurePlan = match manifest.extra.get("exposure") {
            None | Some(Value::Null) => ExposurePlan::default(),
            Some(v) => serde_json::from_value(v.clone())
                .map_err(|e| anyhow!("{source}: `exposure`: {e}"))?,
        };
        if !(exposure.start_us > 0.0
            && exposure.min_us > 0.0
            && exposure.min_us <= exposure.start_us)
        {
            bail!(
                "{source}: `exposure`: need 0 < min_us ≤ start_us, got min_us {} start_us {}",
                exposure.min_us,
                exposure.start_us
            );
        }
        if exposure.max_frames == 0 {
            bail!("{source}: `exposure.max_frames` must be at least 1");
        }
        let holdout: Vec<HoldoutRule> = match manifest.extra.get("holdout") {
            None | Some(Value::Null) => Vec::new(),
            Some(v) => serde_json::from_value(v.clone())
                .map_err(|e| anyhow!("{source}: `holdout`: {e}"))?,
        };
        for r in &holdout {
            if let Some(c) = &r.camera {
                if manifest.camera(c).is_none() {
                    bail!("{source}: `holdout` names unknown camera {c:?}");
                }
            }
            if let Some(l) = &r.light {
                if manifest.light(l).is_none() {
                    bail!("{source}: `holdout` names unknown light {l:?}");
                }
            }
        }
        let mut cameras = Vec::new();
        for (i, c) in manifest.cameras.iter().enumerate() {
            let at = format!("{source}: cameras[{i}] ({})", c.id);
            let e = &c.extra;
            let device = match e.get("device") {
                None | Some(Value::Null) => None,
                Some(Value::String(s)) => Some(s.clone()),
                Some(v) => bail!("{at}: `device` must be a string, got {v}"),
            };
            let pixel_format = match e.get("pixel_format") {
                None | Some(Value::Null) => None,
                Some(Value::String(s)) => {
                    lamina_core::raw::RawFormat::from_pfnc_name(s)
                        .map_err(|err| anyhow!("{at}: `pixel_format`: {err}"))?;
                    Some(s.clone())
                }
                Some(v) => bail!("{at}: `pixel_format` must be a string, got {v}"),
            };
            let color = match e.get("color") {
                None | Some(Value::Null) => ColorCorrection::default(),
                Some(v) => serde_json::from_value(v.clone())
                    .map_err(|err| anyhow!("{at}: `color`: {err}"))?,
            };
            cameras.push(RigCamera {
                id: c.id.clone(),
                device,
                config: CameraConfig {
                    pixel_format,
                    gain: get_f64(e, "gain", &at)?,
                },
                black_level_dn: get_f64(e, "black_level_dn", &at)?.map(|v| v as f32),
                saturation_dn: get_f64(e, "saturation_dn", &at)?.map(|v| v as f32),
                color,
                radiance_scale: get_scale(e, &at)?,
            });
        }
        let mut lights = Vec::new();
        let mut channels = BTreeSet::new();
        for (i, l) in manifest.lights.iter().enumerate() {
            let at = format!("{source}: lights[{i}] ({})", l.id);
            let led_channel = match l.extra.get("led_channel") {
                None | Some(Value::Null) => None,
                Some(v) => Some(v.as_u64().and_then(|n| u32::try_from(n).ok()).ok_or_else(
                    || anyhow!("{at}: `led_channel` must be a channel number, got {v}"),
                )?),
            };
            if let Some(ch) = led_channel {
                if !channels.insert(ch) {
                    bail!("{at}: `led_channel` {ch} is already used by another light");
                }
            }
            lights.push(RigLight {
                id: l.id.clone(),
                led_channel,
                radiance_scale: get_scale(&l.extra, &at)?,
            });
        }
        Ok(Self {
            manifest,
            led_port,
            exposure,
            holdout,
            cameras,
            lights,
            source: source.to_string(),
        })
    }

    /// Runs the bundle readers' own manifest checks (`bundle::io`) on the rig, so that a
    /// rig the bundle writer would refuse fails now, not after a 25-minute capture.
    pub fn check_manifest(&self) -> Result<()> {
        let bytes = serde_json::to_vec(&self.manifest)?;
        lamina_core::bundle::io::parse_manifest(&bytes)
            .map(|_| ())
            .map_err(|e| anyhow!("{}: {e}", self.source))
    }

    /// Checks that everything the capture needs is present.
    pub fn check_for_capture(&self) -> Result<()> {
        self.check_manifest()?;
        if self.led_port.is_none() {
            bail!(
                "{}: `led_port` (the LED controller's serial port) is missing",
                self.source
            );
        }
        for (i, c) in self.cameras.iter().enumerate() {
            if c.device.is_none() {
                bail!(
                    "{}: cameras[{i}] ({}): `device` (Aravis id or serial) is missing",
                    self.source,
                    c.id
                );
            }
        }
        for (i, l) in self.lights.iter().enumerate() {
            if l.led_channel.is_none() {
                bail!(
                    "{}: lights[{i}] ({}): `led_channel` is missing",
                    self.source,
                    l.id
                );
            }
        }
        Ok(())
    }

    pub fn is_holdout(&self, camera: &str, light: &str) -> bool {
        self.holdout.iter().any(|r| {
            r.camera.as_deref().is_none_or(|c| c == camera)
                && r.light.as_deref().is_none_or(|l| l == light)
        })
    }

    /// What identifies a capture's hardware set-up: a resumed capture must match it.
    pub fn capture_identity(&self) -> Value {
        serde_json::json!({
            "cameras": self.cameras.iter().map(|c| serde_json::json!({
                "id": c.id, "device": c.device, "pixel_format": c.config.pixel_format,
                "gain": c.config.gain })).collect::<Vec<_>>(),
            "lights": self.lights.iter().map(|l| serde_json::json!({
                "id": l.id, "led_channel": l.led_channel })).collect::<Vec<_>>(),
            "exposure": self.exposure,
        })
    }
}

/// Writes a rig (a manifest) back, atomically, pretty-printed.
pub fn save_manifest(manifest: &Manifest, path: &Path) -> Result<()> {
    let mut text = serde_json::to_vec_pretty(manifest)?;
    text.push(b'\n');
    super::store::write_atomic(path, &text)
        .map_err(|e| super::store::describe_write_error(path, &e))
}

/// Name of a (camera, light) series' folder under `raw/`, and of its image.
pub fn pair_name(camera: &str, light: &str) -> String {
    format!("{camera}_{light}")
}

#[cfg(test)]
pub mod tests {
    use super::*;

    /// A small two-camera, three-light rig (front and back), with hardware fields.
    pub fn test_rig_json(width: u32, height: u32, led_port: &str, devices: [&str; 2]) -> String {
        let cx = (width as f64 - 1.0) / 2.0;
        let cy = (height as f64 - 1.0) / 2.0;
        format!(
            r#"{{
  "format": "lamina-bundle", "version": 1, "units": "mm",
  "object_plane": {{ "min": [-50.0, -55.0], "max": [50.0, 55.0] }},
  "led_port": "{led_port}",
  "exposure": {{ "start_us": 64000, "min_us": 100, "max_frames": 12, "settle_ms": 0,
                 "timeout_margin_ms": 2000 }},
  "holdout": [ {{ "camera": "front0", "light": "b0" }} ],
  "cameras": [
    {{ "id": "front0", "side": "front", "width": {width}, "height": {height},
      "fx": 100.0, "fy": 100.0, "cx": {cx}, "cy": {cy},
      "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
      "world_to_camera": [[1,0,0,0],[0,-1,0,0],[0,0,-1,250],[0,0,0,1]],
      "device": "{d0}", "radiance_scale": 2.0,
      "color": {{ "white_balance": [2.0, 1.0, 1.5],
                  "camera_to_srgb": [[1.5,-0.3,-0.2],[-0.2,1.4,-0.2],[0.0,-0.4,1.4]] }} }},
    {{ "id": "back0", "side": "back", "width": {width}, "height": {height},
      "fx": 100.0, "fy": 100.0, "cx": {cx}, "cy": {cy},
      "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
      "world_to_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,250],[0,0,0,1]],
      "device": "{d1}" }}
  ],
  "lights": [
    {{ "id": "f0", "side": "front", "position": [0.0, 80.0, 200.0],
      "axis": [0.0, -0.37, -0.93], "radius": 3.0, "intensity": [1.0, 1.0, 1.0],
      "led_channel": 0 }},
    {{ "id": "f1", "side": "front", "position": [80.0, 0.0, 200.0],
      "axis": [-0.37, 0.0, -0.93], "radius": 3.0, "intensity": [1.0, 1.0, 1.0],
      "led_channel": 1, "radiance_scale": [0.5, 0.5, 0.5] }},
    {{ "id": "b0", "side": "back", "position": [0.0, 0.0, -200.0],
      "axis": [0.0, 0.0, 1.0], "radius": 3.0, "intensity": [1.0, 1.0, 1.0],
      "led_channel": 3 }}
  ]
}}"#,
            d0 = devices[0],
            d1 = devices[1]
        )
    }

    fn parse(s: &str) -> Result<Rig> {
        Rig::from_manifest(serde_json::from_str(s)?, "rig.json")
    }

    #[test]
    fn parses_hardware_and_calibration_fields() {
        let rig = parse(&test_rig_json(16, 12, "/dev/ttyACM0", ["cam-a", "cam-b"])).unwrap();
        rig.check_for_capture().unwrap();
        assert_eq!(rig.led_port.as_deref(), Some("/dev/ttyACM0"));
        assert_eq!(rig.cameras[0].device.as_deref(), Some("cam-a"));
        assert_eq!(rig.cameras[0].radiance_scale, [2.0; 3]);
        assert_eq!(rig.cameras[0].color.white_balance, [2.0, 1.0, 1.5]);
        assert_eq!(rig.cameras[1].color, ColorCorrection::default());
        assert_eq!(rig.lights[2].led_channel, Some(3));
        assert_eq!(rig.lights[1].radiance_scale, [0.5; 3]);
        assert_eq!(rig.exposure.start_us, 64000.0);
        assert_eq!(rig.exposure.saturated_pixels_allowed, 0);
        assert!(rig.is_holdout("front0", "b0"));
        assert!(!rig.is_holdout("back0", "b0"));
    }

    #[test]
    fn errors_name_the_field() {
        let good = test_rig_json(16, 12, "/dev/ttyACM0", ["a", "b"]);
        let cases = [
            (
                r#""led_channel": 1,"#,
                r#""led_channel": 0,"#,
                "already used",
            ),
            (
                r#""led_channel": 3"#,
                r#""led_channel": "x""#,
                "lights[2] (b0): `led_channel`",
            ),
            (
                r#""radiance_scale": 2.0"#,
                r#""radiance_scale": -2.0"#,
                "cameras[0] (front0): `radiance_scale`",
            ),
            (
                r#""settle_ms": 0"#,
                r#""settle_ms": 0, "bogus": 1"#,
                "`exposure`",
            ),
            (
                r#""camera": "front0""#,
                r#""camera": "nope""#,
                "unknown camera",
            ),
            (r#""id": "back0""#, r#""id": "front0""#, "appears twice"),
            (r#""version": 1"#, r#""version": 7"#, "`version` 7"),
        ];
        for (from, to, want) in cases {
            assert!(good.contains(from), "{from}");
            let err = parse(&good.replacen(from, to, 1)).unwrap_err().to_string();
            assert!(err.contains(want), "{to}: {err}");
        }
        // The bundle readers' checks run before a capture.
        let bent = parse(&good.replace("[0.0, -0.37, -0.93]", "[0.0, -0.3, -0.93]")).unwrap();
        let err = bent.check_for_capture().unwrap_err().to_string();
        assert!(err.contains("rig.json") && err.contains("axis"), "{err}");
        // Processing needs no hardware; capture does.
        let no_hw = good.replace(r#""device": "a", "#, "");
        let rig = parse(&no_hw).unwrap();
        let err = rig.check_for_capture().unwrap_err().to_string();
        assert!(err.contains("cameras[0] (front0): `device`"), "{err}");
        // A missing required manifest field names it.
        let err = parse(&good.replace(r#""units": "mm","#, ""))
            .unwrap_err()
            .to_string();
        assert!(err.contains("units"), "{err}");
    }
}
