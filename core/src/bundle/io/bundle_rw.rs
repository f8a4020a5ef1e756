//! Capture bundles (`bundle.md`): `manifest.json`, one EXR per capture, one PNG mask per
//! camera, `raw/...` carried through. Checking, loading from a file map, and turning a
//! [`Bundle`] back into files.

use super::archive::check_file_map;
use super::checks::{check_extra, check_plane, check_rgb_range, check_size, codec_error, RADIANCE};
use super::error::{BundleError, Problems, Stop};
use super::paths::unsafe_reason;
use super::schema::{check_object, opt, parse_header, req, Field, Ty};
use super::{FileMap, AXIS_TOLERANCE, MAX_JSON_BYTES, RIGID_TOLERANCE};
use crate::bundle::manifest::{BUNDLE_FORMAT, BUNDLE_VERSION};
use crate::bundle::{Bundle, CameraSpec, Manifest};
use crate::imageio::{self, size_ok};
use std::collections::BTreeMap;

/// The manifest's name at the bundle root.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Where optional raw exposure series live; carried through untouched.
pub const RAW_DIR: &str = "raw/";

pub(crate) const PLANE: &[Field] = &[req("min", Ty::Nums(2)), req("max", Ty::Nums(2))];
const CAMERA: &[Field] = &[
    req("id", Ty::Str),
    req("side", Ty::Side),
    req("width", Ty::U32),
    req("height", Ty::U32),
    req("fx", Ty::Num),
    req("fy", Ty::Num),
    req("cx", Ty::Num),
    req("cy", Ty::Num),
    req("distortion", Ty::Nums(5)),
    req("world_to_camera", Ty::Mat4),
];
const LIGHT: &[Field] = &[
    req("id", Ty::Str),
    req("side", Ty::Side),
    req("position", Ty::Nums(3)),
    req("axis", Ty::Nums(3)),
    req("radius", Ty::Num),
    req("intensity", Ty::Nums(3)),
];
const CAPTURE: &[Field] = &[
    req("camera", Ty::Str),
    req("light", Ty::Str),
    req("image", Ty::Str),
    opt("holdout", Ty::Bool),
];
const MANIFEST_FIELDS: &[Field] = &[
    req("units", Ty::Str),
    req("object_plane", Ty::Obj(PLANE)),
    req("cameras", Ty::List(CAMERA)),
    req("lights", Ty::List(LIGHT)),
    opt("captures", Ty::List(CAPTURE)),
    opt("masks", Ty::StrMap),
    opt("capture_info", Ty::Any),
];
const MANIFEST_KNOWN: &[&str] = &[
    "format",
    "version",
    "units",
    "object_plane",
    "cameras",
    "lights",
    "captures",
    "masks",
    "capture_info",
];

fn names(fields: &[Field]) -> Vec<&'static str> {
    fields.iter().map(|f| f.name).collect()
}

/// Parses and checks `manifest.json` bytes: JSON, format, version, fields and types,
/// then the meaning (ids, intrinsics, transforms, axes, paths).
pub(crate) fn parse_manifest(bytes: &[u8], p: &mut Problems) -> Result<Manifest, Stop> {
    let f = MANIFEST_FILE;
    let obj = parse_header(p, f, bytes, MAX_JSON_BYTES, BUNDLE_FORMAT, BUNDLE_VERSION)?;
    let mark = p.len();
    check_object(p, f, "", &obj, MANIFEST_FIELDS)?;
    p.stop_if_new(mark)?;
    let manifest: Manifest =
        serde_json::from_value(serde_json::Value::Object(obj)).map_err(|e| {
            p.fatal(BundleError::Json {
                file: f.into(),
                msg: format!("does not match the manifest's schema: {e}"),
            })
        })?;
    check_manifest(&manifest, p)?;
    Ok(manifest)
}

fn intrinsics(
    p: &mut Problems,
    field: String,
    value: f64,
    ok: bool,
    reason: &str,
) -> Result<(), Stop> {
    if ok {
        return Ok(());
    }
    p.report(BundleError::BadIntrinsics {
        file: MANIFEST_FILE.into(),
        field,
        value: format!("{value}"),
        reason: reason.into(),
    })
}

/// Why a row-major 4×4 is not a rigid transform, or `None`.
fn rigid_problem(m: &[[f64; 4]; 4]) -> Option<String> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Some("it has a non-finite entry".into());
    }
    let bottom = [0.0, 0.0, 0.0, 1.0];
    if m[3].iter().zip(bottom).any(|(a, b)| (a - b).abs() > 1e-9) {
        return Some(format!(
            "its bottom row is {:?}, expected [0, 0, 0, 1]",
            m[3]
        ));
    }
    // R·Rᵀ = I for the upper-left 3×3.
    let mut worst: f64 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[i][k] * m[j][k]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((dot - want).abs());
        }
    }
    if worst > RIGID_TOLERANCE {
        return Some(format!(
            "its rotation part is not orthonormal (largest |R·Rᵀ − I| entry {worst:.3e}, tolerance {RIGID_TOLERANCE:e})"
        ));
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if det < 0.0 {
        return Some(format!("its rotation part is a reflection (det {det:.6})"));
    }
    None
}

fn check_camera(p: &mut Problems, i: usize, c: &CameraSpec) -> Result<(), Stop> {
    let f = MANIFEST_FILE;
    let at = |k: &str| format!("cameras[{i}].{k}");
    let (w, h) = (c.width as usize, c.height as usize);
    intrinsics(
        p,
        at("width"),
        c.width as f64,
        w >= 1,
        "the image must be at least 1 pixel wide",
    )?;
    intrinsics(
        p,
        at("height"),
        c.height as f64,
        h >= 1,
        "the image must be at least 1 pixel high",
    )?;
    if w >= 1 && h >= 1 && !size_ok(w, h) {
        p.report(BundleError::ImageTooLarge {
            file: f.into(),
            what: format!(
                "camera \"{}\" (`{}`, `{}`)",
                c.id,
                at("width"),
                at("height")
            ),
            width: w,
            height: h,
        })?;
    }
    for (k, v) in [("fx", c.fx), ("fy", c.fy)] {
        intrinsics(
            p,
            at(k),
            v,
            v.is_finite() && v > 0.0,
            "a focal length in pixels must be > 0",
        )?;
    }
    for (k, v) in [("cx", c.cx), ("cy", c.cy)] {
        intrinsics(
            p,
            at(k),
            v,
            v.is_finite(),
            "the principal point must be finite",
        )?;
    }
    for (k, v) in c.distortion.iter().enumerate() {
        intrinsics(
            p,
            format!("{}[{k}]", at("distortion")),
            *v,
            v.is_finite(),
            "must be finite",
        )?;
    }
    if let Some(reason) = rigid_problem(&c.world_to_camera) {
        p.report(BundleError::NonRigid {
            file: f.into(),
            field: at("world_to_camera"),
            reason,
        })?;
    }
    check_extra(p, f, &format!("cameras[{i}]"), &c.extra, &names(CAMERA))
}

/// Every check of a typed manifest that does not need the images.
pub(crate) fn check_manifest(m: &Manifest, p: &mut Problems) -> Result<(), Stop> {
    let f = MANIFEST_FILE;
    let bad = |field: String, value: String, reason: &str| BundleError::BadValue {
        file: f.into(),
        field,
        value,
        reason: reason.into(),
    };
    if m.format != BUNDLE_FORMAT {
        p.report(BundleError::WrongFormat {
            file: f.into(),
            found: format!("\"{}\"", m.format),
            expected: BUNDLE_FORMAT.into(),
        })?;
    }
    if m.version != BUNDLE_VERSION {
        p.report(BundleError::UnknownVersion {
            file: f.into(),
            found: m.version.to_string(),
            supported: BUNDLE_VERSION,
        })?;
    }
    if m.units != "mm" {
        p.report(bad(
            "units".into(),
            format!("\"{}\"", m.units),
            "must be \"mm\"",
        ))?;
    }
    check_plane(p, f, "object_plane", &m.object_plane)?;
    check_extra(p, f, "", &m.extra, MANIFEST_KNOWN)?;

    // Cameras and lights: unique non-empty ids, sane values.
    let mut cams: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, c) in m.cameras.iter().enumerate() {
        if c.id.is_empty() {
            p.report(bad(
                format!("cameras[{i}].id"),
                "\"\"".into(),
                "an id must not be empty",
            ))?;
        } else if let Some(j) = cams.insert(&c.id, i) {
            p.report(BundleError::DuplicateId {
                file: f.into(),
                field: format!("cameras[{i}].id"),
                what: "camera id".into(),
                id: c.id.clone(),
                first: format!("cameras[{j}]"),
            })?;
            cams.insert(&c.id, j);
        }
        check_camera(p, i, c)?;
    }
    let mut lights: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, l) in m.lights.iter().enumerate() {
        let at = |k: &str| format!("lights[{i}].{k}");
        if l.id.is_empty() {
            p.report(bad(at("id"), "\"\"".into(), "an id must not be empty"))?;
        } else if let Some(j) = lights.insert(&l.id, i) {
            p.report(BundleError::DuplicateId {
                file: f.into(),
                field: at("id"),
                what: "light id".into(),
                id: l.id.clone(),
                first: format!("lights[{j}]"),
            })?;
            lights.insert(&l.id, j);
        }
        if l.position.iter().any(|v| !v.is_finite()) {
            p.report(bad(
                at("position"),
                format!("{:?}", l.position),
                "must be finite",
            ))?;
        }
        let norm = l.axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm.is_nan() || (norm - 1.0).abs() > AXIS_TOLERANCE {
            p.report(BundleError::NonUnitAxis {
                file: f.into(),
                field: at("axis"),
                norm,
                tolerance: AXIS_TOLERANCE,
            })?;
        }
        if !(l.radius.is_finite() && l.radius > 0.0) {
            p.report(bad(
                at("radius"),
                format!("{}", l.radius),
                "a disc radius in mm must be > 0",
            ))?;
        }
        if l.intensity.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            p.report(bad(
                at("intensity"),
                format!("{:?}", l.intensity),
                "radiant intensity must be finite and ≥ 0",
            ))?;
        }
        check_extra(p, f, &format!("lights[{i}]"), &l.extra, &names(LIGHT))?;
    }

    // Captures: ids resolve, one per (camera, light); images and masks at distinct safe paths.
    let mut pairs: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    let mut seen: BTreeMap<&str, String> = BTreeMap::new();
    for (i, c) in m.captures.iter().enumerate() {
        let at = |k: &str| format!("captures[{i}].{k}");
        if !cams.contains_key(c.camera.as_str()) {
            p.report(BundleError::UnknownId {
                file: f.into(),
                field: at("camera"),
                id: c.camera.clone(),
                kind: "camera".into(),
                list: "cameras".into(),
            })?;
        }
        if !lights.contains_key(c.light.as_str()) {
            p.report(BundleError::UnknownId {
                file: f.into(),
                field: at("light"),
                id: c.light.clone(),
                kind: "light".into(),
                list: "lights".into(),
            })?;
        }
        if let Some(j) = pairs.insert((&c.camera, &c.light), i) {
            p.report(BundleError::DuplicateId {
                file: f.into(),
                field: format!("captures[{i}]"),
                what: "capture (camera, light)".into(),
                id: format!("{}, {}", c.camera, c.light),
                first: format!("captures[{j}]"),
            })?;
            pairs.insert((&c.camera, &c.light), j);
        }
        check_ref_path(p, &mut seen, at("image"), &c.image)?;
        check_extra(p, f, &format!("captures[{i}]"), &c.extra, &names(CAPTURE))?;
    }
    for (cam, path) in &m.masks {
        let field = format!("masks.{cam}");
        if !cams.contains_key(cam.as_str()) {
            p.report(BundleError::UnknownId {
                file: f.into(),
                field: field.clone(),
                id: cam.clone(),
                kind: "camera".into(),
                list: "cameras".into(),
            })?;
        }
        check_ref_path(p, &mut seen, field, path)?;
    }
    // Every camera that took a capture has a mask.
    let mut needs: Vec<&str> = m.captures.iter().map(|c| c.camera.as_str()).collect();
    needs.sort_unstable();
    needs.dedup();
    for cam in needs {
        if cams.contains_key(cam) && !m.masks.contains_key(cam) {
            p.report(BundleError::MissingField {
                file: f.into(),
                field: format!("masks.{cam}"),
            })?;
        }
    }
    Ok(())
}

/// A path named in the manifest: safe, not the manifest, not under `raw/`, not named twice.
fn check_ref_path<'m>(
    p: &mut Problems,
    seen: &mut BTreeMap<&'m str, String>,
    field: String,
    path: &'m str,
) -> Result<(), Stop> {
    let reason = unsafe_reason(path, false).or(if path == MANIFEST_FILE {
        Some("it is the manifest itself")
    } else if path.starts_with(RAW_DIR) {
        Some("images and masks may not live under raw/")
    } else {
        None
    });
    if let Some(reason) = reason {
        return p.report(BundleError::UnsafePath {
            file: MANIFEST_FILE.into(),
            field: format!("`{field}`"),
            path: path.into(),
            reason: reason.into(),
        });
    }
    if let Some(first) = seen.get(path) {
        return p.report(BundleError::DuplicateId {
            file: MANIFEST_FILE.into(),
            field,
            what: "file path".into(),
            id: path.into(),
            first: first.clone(),
        });
    }
    seen.insert(path, field);
    Ok(())
}

fn camera_size(m: &Manifest, id: &str) -> Option<((usize, usize), String)> {
    let i = m.cameras.iter().position(|c| c.id == id)?;
    let c = &m.cameras[i];
    Some((
        (c.width as usize, c.height as usize),
        format!("camera \"{id}\" (manifest.json `cameras[{i}]`)"),
    ))
}

/// Loads and checks a whole bundle from its files.
pub(crate) fn load_bundle(files: &FileMap, p: &mut Problems) -> Result<Bundle, Stop> {
    let mark = p.len();
    check_file_map(files, "bundle", p)?;
    p.stop_if_new(mark)?;
    let Some(bytes) = files.get(MANIFEST_FILE) else {
        return Err(p.fatal(BundleError::MissingFile {
            file: MANIFEST_FILE.into(),
            why: "every bundle has one at its root".into(),
        }));
    };
    // Problems of meaning in the manifest do not stop the images from being checked.
    let manifest = parse_manifest(bytes, p)?;

    let mut images = Vec::with_capacity(manifest.captures.len());
    for i in 0..manifest.captures.len() {
        let image = load_image(files, &manifest, i, p)?;
        images.push(image.unwrap_or_else(|| crate::image::RgbImage::new(0, 0)));
    }
    let mut masks = BTreeMap::new();
    for (cam, path) in &manifest.masks {
        if unsafe_reason(path, false).is_some() {
            continue; // already reported by check_manifest
        }
        let Some(bytes) = files.get(path) else {
            p.report(BundleError::MissingFile {
                file: path.clone(),
                why: format!("named by `masks.{cam}` in manifest.json"),
            })?;
            continue;
        };
        match imageio::decode_png_gray8(bytes) {
            Err(e) => p.report(codec_error(path, e))?,
            Ok(mask) => {
                if let Some((size, by)) = camera_size(&manifest, cam) {
                    check_size(p, path, mask.width, mask.height, mask.data.len(), size, &by)?;
                }
                masks.insert(cam.clone(), mask);
            }
        }
    }
    let raw = files
        .iter()
        .filter(|(k, _)| k.starts_with(RAW_DIR))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    Ok(Bundle {
        manifest,
        images,
        masks,
        raw,
    })
}

fn load_image(
    files: &FileMap,
    m: &Manifest,
    i: usize,
    p: &mut Problems,
) -> Result<Option<crate::image::RgbImage>, Stop> {
    let c = &m.captures[i];
    let path = &c.image;
    if unsafe_reason(path, false).is_some() {
        return Ok(None); // already reported by check_manifest
    }
    let Some(bytes) = files.get(path) else {
        p.report(BundleError::MissingFile {
            file: path.clone(),
            why: format!("named by `captures[{i}].image` in manifest.json"),
        })?;
        return Ok(None);
    };
    // Compare the header's size with the camera's before allocating any pixels.
    if let (Ok((w, h)), Some((size, by))) = (imageio::exr_size(bytes), camera_size(m, &c.camera)) {
        if (w, h) != size {
            p.report(BundleError::ImageSize {
                file: path.clone(),
                width: w,
                height: h,
                expected_width: size.0,
                expected_height: size.1,
                expected_by: by,
            })?;
            return Ok(None);
        }
    }
    let image = match imageio::decode_exr_rgb(bytes) {
        Ok(im) => im,
        Err(e) => {
            p.report(codec_error(path, e))?;
            return Ok(None);
        }
    };
    check_capture_image(p, m, i, &image)?;
    Ok(Some(image))
}

fn check_capture_image(
    p: &mut Problems,
    m: &Manifest,
    i: usize,
    image: &crate::image::RgbImage,
) -> Result<(), Stop> {
    let c = &m.captures[i];
    if let Some((size, by)) = camera_size(m, &c.camera) {
        if !check_size(
            p,
            &c.image,
            image.width,
            image.height,
            image.data.len(),
            size,
            &by,
        )? {
            return Ok(());
        }
    }
    check_rgb_range(p, &c.image, image, &RADIANCE, "radiance")
}

/// Every check of an in-memory bundle, before it is written.
pub(crate) fn check_bundle(b: &Bundle, p: &mut Problems) -> Result<(), Stop> {
    let m = &b.manifest;
    let mark = p.len();
    check_manifest(m, p)?;
    p.stop_if_new(mark)?;
    if b.images.len() != m.captures.len() {
        return Err(p.fatal(BundleError::BadValue {
            file: MANIFEST_FILE.into(),
            field: "captures".into(),
            value: format!("{} captures", m.captures.len()),
            reason: format!(
                "the bundle holds {} images, one per capture is needed",
                b.images.len()
            ),
        }));
    }
    for (i, image) in b.images.iter().enumerate() {
        check_capture_image(p, m, i, image)?;
    }
    for (cam, path) in &m.masks {
        match b.masks.get(cam) {
            None => p.report(BundleError::MissingFile {
                file: path.clone(),
                why: format!("named by `masks.{cam}` in manifest.json, but the bundle holds no mask for camera \"{cam}\""),
            })?,
            Some(mask) => {
                if let Some((size, by)) = camera_size(m, cam) {
                    check_size(p, path, mask.width, mask.height, mask.data.len(), size, &by)?;
                }
            }
        }
    }
    for cam in b.masks.keys() {
        if !m.masks.contains_key(cam) {
            p.report(BundleError::MissingField {
                file: MANIFEST_FILE.into(),
                field: format!("masks.{cam}"),
            })?;
        }
    }
    let mut raw_seen = std::collections::BTreeSet::new();
    for (path, _) in &b.raw {
        let reason = unsafe_reason(path, false).or(if !path.starts_with(RAW_DIR) {
            Some("raw files must live under raw/")
        } else if !raw_seen.insert(path.as_str()) {
            Some("it is given twice")
        } else {
            None
        });
        if let Some(reason) = reason {
            p.report(BundleError::UnsafePath {
                file: "bundle".into(),
                field: "the raw files".into(),
                path: path.clone(),
                reason: reason.into(),
            })?;
        }
    }
    Ok(())
}

/// The files of a checked bundle.
pub(crate) fn bundle_files(b: &Bundle) -> Result<FileMap, BundleError> {
    let mut files = FileMap::new();
    let json = serde_json::to_vec_pretty(&b.manifest).map_err(|e| BundleError::Json {
        file: MANIFEST_FILE.into(),
        msg: format!("cannot be written: {e}"),
    })?;
    files.insert(MANIFEST_FILE.into(), json);
    for (c, image) in b.manifest.captures.iter().zip(&b.images) {
        let bytes = imageio::encode_exr_rgb(image).map_err(|e| codec_error(&c.image, e))?;
        files.insert(c.image.clone(), bytes);
    }
    for (cam, path) in &b.manifest.masks {
        if let Some(mask) = b.masks.get(cam) {
            let bytes = imageio::encode_png_gray8(mask).map_err(|e| codec_error(path, e))?;
            files.insert(path.clone(), bytes);
        }
    }
    for (path, bytes) in &b.raw {
        files.insert(path.clone(), bytes.clone());
    }
    Ok(files)
}
