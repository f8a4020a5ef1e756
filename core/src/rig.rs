//! Rigs: the cameras and lights of a capture setup, written as a bundle manifest without
//! captures (`bundle.md`; `cli.md`, `lamina simulate --rig`).
//!
//! The built-in rig `paper` (`core/rigs/paper.json`, documented in `core/rigs/README.md`)
//! follows the acquisition system of Deng et al. 2024, Sec. 4.1: three front cameras (two
//! for reflectance and stereo, one for geometry and validation), one back camera, and 11
//! Lambertian disc LEDs of 3 mm radius, 6 on the front and 5 on the back, at specular,
//! near-retroreflection and grazing angles, for objects up to 100 mm × 110 mm.
//!
//! A user's own rig is any manifest: its captures and masks, if it has some, are dropped,
//! so a real capture's manifest can be reused as the rig of a simulation. Readers work from
//! bytes (no file system in core).

use crate::bundle::manifest::{BUNDLE_FORMAT, BUNDLE_VERSION};
use crate::bundle::Manifest;
use crate::geometry::Camera;
use std::collections::BTreeSet;

/// The built-in `paper` rig, as shipped.
pub const PAPER_RIG_JSON: &str = include_str!("../rigs/paper.json");

/// Names accepted by [`builtin_rig`].
pub const BUILTIN_RIGS: &[&str] = &["paper"];

/// Tolerance on a light axis being a unit vector.
const AXIS_TOL: f64 = 1e-6;

/// Why a rig could not be loaded. Messages name the source and the field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RigError {
    #[error("unknown built-in rig `{0}` (built-in rigs: paper)")]
    UnknownBuiltin(String),
    #[error("{source_name}: not a valid rig manifest: {message}")]
    Json {
        source_name: String,
        message: String,
    },
    #[error("{source_name}: field `{field}`: {problem}")]
    Invalid {
        source_name: String,
        field: String,
        problem: String,
    },
}

/// Where a rig comes from: a built-in name, or manifest JSON bytes (with a name for
/// messages, typically the file path).
#[derive(Clone, Copy, Debug)]
pub enum RigSource<'a> {
    Builtin(&'a str),
    Json { bytes: &'a [u8], name: &'a str },
}

/// Loads a rig from either source, validated (see [`parse_rig`]).
pub fn load_rig(source: RigSource<'_>) -> Result<Manifest, RigError> {
    match source {
        RigSource::Builtin(name) => builtin_rig(name),
        RigSource::Json { bytes, name } => parse_rig(bytes, name),
    }
}

/// A built-in rig by name (`"paper"`).
pub fn builtin_rig(name: &str) -> Result<Manifest, RigError> {
    match name {
        "paper" => parse_rig(PAPER_RIG_JSON.as_bytes(), "built-in rig `paper`"),
        _ => Err(RigError::UnknownBuiltin(name.to_string())),
    }
}

/// Parses and validates a rig manifest: `bundle.md`'s manifest fields (unknown fields
/// kept), format `lamina-bundle`, version 1, units mm, a proper object plane, at least one
/// camera and one light, unique ids, cameras the camera model accepts
/// ([`Camera::from_spec`]), lights with finite positions, unit axes, positive radius and
/// finite non-negative intensity. Captures, masks and capture info are dropped.
pub fn parse_rig(bytes: &[u8], source_name: &str) -> Result<Manifest, RigError> {
    let mut m: Manifest = serde_json::from_slice(bytes).map_err(|e| RigError::Json {
        source_name: source_name.to_string(),
        message: e.to_string(),
    })?;
    m.captures.clear();
    m.masks.clear();
    m.capture_info = None;
    validate_rig(&m, source_name)?;
    Ok(m)
}

/// The checks of [`parse_rig`] on a manifest already in memory.
pub fn validate_rig(m: &Manifest, source_name: &str) -> Result<(), RigError> {
    let bad = |field: String, problem: String| RigError::Invalid {
        source_name: source_name.to_string(),
        field,
        problem,
    };
    if m.format != BUNDLE_FORMAT {
        return Err(bad(
            "format".into(),
            format!("`{}` is not `{BUNDLE_FORMAT}`", m.format),
        ));
    }
    if m.version != BUNDLE_VERSION {
        return Err(bad(
            "version".into(),
            format!(
                "unknown version {} (this reader knows {BUNDLE_VERSION})",
                m.version
            ),
        ));
    }
    if m.units != "mm" {
        return Err(bad("units".into(), format!("`{}` is not `mm`", m.units)));
    }
    let p = m.object_plane;
    let finite = p.min.iter().chain(p.max.iter()).all(|v| v.is_finite());
    if !(finite && p.max[0] > p.min[0] && p.max[1] > p.min[1]) {
        return Err(bad(
            "object_plane".into(),
            format!("{:?}–{:?} is not a proper rectangle", p.min, p.max),
        ));
    }
    if m.cameras.is_empty() {
        return Err(bad(
            "cameras".into(),
            "a rig needs at least one camera".into(),
        ));
    }
    if m.lights.is_empty() {
        return Err(bad(
            "lights".into(),
            "a rig needs at least one light".into(),
        ));
    }
    let mut ids = BTreeSet::new();
    for (k, c) in m.cameras.iter().enumerate() {
        if c.id.is_empty() || !ids.insert(c.id.as_str()) {
            return Err(bad(
                format!("cameras[{k}].id"),
                format!("`{}` is empty or not unique", c.id),
            ));
        }
        Camera::from_spec(c).map_err(|e| bad(format!("cameras[{k}]"), e.to_string()))?;
    }
    let mut ids = BTreeSet::new();
    for (k, l) in m.lights.iter().enumerate() {
        if l.id.is_empty() || !ids.insert(l.id.as_str()) {
            return Err(bad(
                format!("lights[{k}].id"),
                format!("`{}` is empty or not unique", l.id),
            ));
        }
        if l.position.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("lights[{k}].position"), "not finite".into()));
        }
        let n = l.axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        let unit = (n - 1.0).abs() <= AXIS_TOL; // false for NaN too
        if !unit {
            return Err(bad(
                format!("lights[{k}].axis"),
                format!("not a unit vector (length {n})"),
            ));
        }
        if !(l.radius.is_finite() && l.radius > 0.0) {
            return Err(bad(
                format!("lights[{k}].radius"),
                format!("{} is not a positive length", l.radius),
            ));
        }
        if l.intensity.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(bad(
                format!("lights[{k}].intensity"),
                format!("{:?} is not finite and non-negative", l.intensity),
            ));
        }
    }
    Ok(())
}

/// The rig with every camera resampled to `width × height` pixels: focal lengths scale
/// with the image, and the principal point keeps its place on the sensor (pixel centres
/// at integers, so `c' = (c + ½) · s − ½`). The field of view is unchanged; a different
/// aspect ratio gives non-square pixels (`fx ≠ fy`).
pub fn with_resolution(m: &Manifest, width: u32, height: u32) -> Result<Manifest, RigError> {
    if width == 0 || height == 0 {
        return Err(RigError::Invalid {
            source_name: "--resolution".into(),
            field: "resolution".into(),
            problem: format!("{width}×{height} is empty"),
        });
    }
    let mut out = m.clone();
    for c in &mut out.cameras {
        let sx = f64::from(width) / f64::from(c.width);
        let sy = f64::from(height) / f64::from(c.height);
        c.fx *= sx;
        c.fy *= sy;
        c.cx = (c.cx + 0.5) * sx - 0.5;
        c.cy = (c.cy + 0.5) * sy - 0.5;
        c.width = width;
        c.height = height;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bundle::Side;
    use glam::{DVec2, DVec3};

    fn dir(p: [f64; 3]) -> DVec3 {
        DVec3::from_array(p).normalize()
    }
    fn angle_deg(a: DVec3, b: DVec3) -> f64 {
        a.normalize()
            .dot(b.normalize())
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }
    /// Mirror of a direction about the sheet's normal (z).
    fn mirror(d: DVec3) -> DVec3 {
        DVec3::new(-d.x, -d.y, d.z)
    }

    #[test]
    fn paper_rig_has_the_papers_layout() {
        let m = builtin_rig("paper").unwrap();
        let ids: Vec<_> = m.cameras.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(ids, ["front0", "front1", "front2", "back0"]);
        let ids: Vec<_> = m.lights.iter().map(|l| l.id.as_str()).collect();
        assert_eq!(
            ids,
            ["f0", "f1", "f2", "f3", "f4", "f5", "b0", "b1", "b2", "b3", "b4"]
        );
        assert_eq!(m.object_plane.min, [-50.0, -55.0]);
        assert_eq!(m.object_plane.max, [50.0, 55.0]);
        assert!(m.captures.is_empty());
        let cams: Vec<Camera> = m
            .cameras
            .iter()
            .map(|c| Camera::from_spec(c).unwrap())
            .collect();
        for c in &cams {
            assert_eq!((c.width, c.height), (612, 512));
            // Looks at the origin from its side, 300 mm away.
            let centre = c.center_world();
            assert!((centre.length() - 300.0).abs() < 1e-6);
            assert!(angle_deg(c.forward_world(), -centre) < 1e-6);
            assert_eq!(centre.z > 0.0, c.side == Side::Front);
            // Image up is world +y (the sheet's top at the image top), in every view.
            let up = -c.axes_world()[1];
            assert!(up.y > 0.8, "{}: {up:?}", c.id);
            // The whole object (heights within ±8 mm) is in frame, with a margin.
            for x in [-50.0, 50.0] {
                for y in [-55.0, 55.0] {
                    for z in [-8.0, 8.0] {
                        let px = c.project(DVec3::new(x, y, z)).unwrap();
                        assert!(
                            px.x > 20.0 && px.x < 591.0 && px.y > 20.0 && px.y < 491.0,
                            "{} {px:?}",
                            c.id
                        );
                    }
                }
            }
        }
        // The object fills most of the frame: its 110 mm span over at least 80 % of the
        // image height in front0.
        let top = cams[0].project(DVec3::new(0.0, 55.0, 0.0)).unwrap();
        let bottom = cams[0].project(DVec3::new(0.0, -55.0, 0.0)).unwrap();
        assert!((bottom - top).length() > 0.8 * 512.0);
        let cdir = |k: usize| cams[k].center_world().normalize();
        let l = |id: &str| {
            let l = m.light(id).unwrap();
            dir(l.position)
        };
        for light in &m.lights {
            assert_eq!(light.radius, 3.0);
            assert_eq!(light.position[2] > 0.0, light.side == Side::Front);
            // Emits toward the object's centre.
            assert!(angle_deg(dir(light.axis), -dir(light.position)) < 1e-6);
        }
        // Specular and near-retroreflection configurations.
        assert!(angle_deg(l("f0"), mirror(cdir(0))) < 5.0);
        assert!(angle_deg(l("f1"), mirror(cdir(1))) < 5.0);
        assert!(angle_deg(l("f2"), mirror(cdir(2))) < 1.0);
        assert!(angle_deg(l("f1"), cdir(0)) < 5.0);
        assert!(angle_deg(l("f0"), cdir(1)) < 5.0);
        assert!(angle_deg(l("f3"), cdir(2)) < 8.0);
        assert!(angle_deg(l("b0"), mirror(cdir(3))) < 6.0);
        assert!(angle_deg(l("b1"), cdir(3)) < 10.0);
        // Straight-through transmission for the front cameras.
        assert!(angle_deg(l("b0"), -cdir(0)) < 1.0);
        assert!(angle_deg(l("b2"), -cdir(2)) < 1.0);
        // Grazing: elevations below 20°.
        for id in ["f4", "f5", "b3"] {
            assert!(l(id).z.abs() < 20f64.to_radians().sin(), "{id}");
        }
        // Stereo: front0 and front1 are 30° apart.
        assert!((angle_deg(cdir(0), cdir(1)) - 30.0).abs() < 1e-6);
    }

    #[test]
    fn load_rig_sources_and_user_rigs() {
        let paper = load_rig(RigSource::Builtin("paper")).unwrap();
        // A user's rig: the same file, read from bytes; captures in it are dropped.
        let mut v: serde_json::Value = serde_json::from_str(PAPER_RIG_JSON).unwrap();
        v["captures"] = serde_json::json!([
            { "camera": "front0", "light": "f0", "image": "images/front0_f0.exr" }
        ]);
        let bytes = serde_json::to_vec(&v).unwrap();
        let user = load_rig(RigSource::Json {
            bytes: &bytes,
            name: "my_rig.json",
        })
        .unwrap();
        assert_eq!(user, paper);
        assert!(matches!(
            builtin_rig("lab"),
            Err(RigError::UnknownBuiltin(_))
        ));
    }

    fn broken(edit: impl Fn(&mut serde_json::Value)) -> String {
        let mut v: serde_json::Value = serde_json::from_str(PAPER_RIG_JSON).unwrap();
        edit(&mut v);
        let bytes = serde_json::to_vec(&v).unwrap();
        parse_rig(&bytes, "rig.json").unwrap_err().to_string()
    }

    #[test]
    fn malformed_rigs_are_refused_naming_the_field() {
        let e = parse_rig(b"{ not json", "rig.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rig.json"), "{e}");
        let e = broken(|v| {
            v["cameras"][0].as_object_mut().unwrap().remove("fx");
        });
        assert!(e.contains("fx"), "{e}");
        let e = broken(|v| v["version"] = 2.into());
        assert!(e.contains("version") && e.contains('2'), "{e}");
        let e = broken(|v| v["lights"][3]["id"] = "f0".into());
        assert!(e.contains("lights[3].id"), "{e}");
        let e = broken(|v| v["lights"][2]["axis"] = serde_json::json!([0.0, 0.5, -0.5]));
        assert!(e.contains("lights[2].axis") && e.contains("unit"), "{e}");
        let e = broken(|v| v["lights"][1]["radius"] = (-3.0).into());
        assert!(e.contains("radius"), "{e}");
        let e = broken(|v| v["cameras"][1]["world_to_camera"][0][0] = 3.0.into());
        assert!(
            e.contains("cameras[1]") && e.contains("world_to_camera"),
            "{e}"
        );
        let e = broken(|v| v["units"] = "inch".into());
        assert!(e.contains("units"), "{e}");
        let e = broken(|v| v["lights"] = serde_json::json!([]));
        assert!(e.contains("lights"), "{e}");
    }

    #[test]
    fn resolution_change_keeps_the_view() {
        let m = builtin_rig("paper").unwrap();
        let half = with_resolution(&m, 306, 256).unwrap();
        for (a, b) in m.cameras.iter().zip(&half.cameras) {
            let (a, b) = (Camera::from_spec(a).unwrap(), Camera::from_spec(b).unwrap());
            let p = DVec3::new(31.0, -17.0, 2.0);
            let (pa, pb) = (a.project(p).unwrap(), b.project(p).unwrap());
            // Same place on the sensor: (p + ½) scales by the size ratio.
            let want = (pa + DVec2::splat(0.5)) * 0.5 - DVec2::splat(0.5);
            assert!((pb - want).length() < 1e-9);
        }
        assert!(with_resolution(&m, 0, 10).is_err());
    }
}
