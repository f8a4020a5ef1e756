//! Fitted materials (`bundle.md`, "The fitted material"): `material.json`, `height.exr`
//! (one channel, mm), `mask.png` (8-bit gray, texture space), one RGB EXR per per-texel
//! parameter. Checking, loading from a file map, and turning a [`Material`] into files.
//!
//! Physical bounds (checked on load and before writing; see the constants in
//! [`super`]): layered `albedo_*` in `[0, 1)` (single-scattering albedo, `model.md`),
//! `thickness_*` in `(0, MAX_OPTICAL_THICKNESS]`; basic `diffuse_*` and `transmission` in
//! `[0, 1]` (reflectances); `roughness_*` (GGX α) in `(0, MAX_ROUGHNESS]`; `ior` in
//! `[MIN_IOR, MAX_IOR]`; `g_*` (Henyey–Greenstein mean cosine) in `(−1, 1)`; height
//! finite within `±MAX_HEIGHT_MM`. Unknown textures and globals are kept, and need only
//! be finite.

use super::archive::check_file_map;
use super::bundle_rw::PLANE;
use super::checks::{
    check_extra, check_gray_range, check_plane, check_rgb_range, check_size, codec_error, Range,
};
use super::error::{BundleError, Problems, Stop};
use super::paths::{is_plain_name, unsafe_reason};
use super::schema::{check_object, describe, opt, parse_header, req, Field, Ty};
use super::{
    FileMap, MAX_HEIGHT_MM, MAX_IOR, MAX_JSON_BYTES, MAX_OPTICAL_THICKNESS, MAX_ROUGHNESS, MIN_IOR,
};
use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage, RgbImage};
use crate::imageio::{self, size_ok};
use crate::material::{Material, ModelKind, MATERIAL_FORMAT, MATERIAL_VERSION};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The material description at the material root.
pub const MATERIAL_FILE: &str = "material.json";
/// The height map (one channel, mm along +z).
pub const HEIGHT_FILE: &str = "height.exr";
/// The consensus mask in texture space.
pub const MASK_FILE: &str = "mask.png";

const MATERIAL_FIELDS: &[Field] = &[
    req("model", Ty::Str),
    req("object_plane", Ty::Obj(PLANE)),
    req("globals", Ty::NumMap),
    req("textures", Ty::StrMap),
    opt("fit", Ty::Any),
];
const MATERIAL_KNOWN: &[&str] = &[
    "format",
    "version",
    "model",
    "object_plane",
    "globals",
    "textures",
    "fit",
];

/// `material.json` as written.
#[derive(Serialize, Deserialize)]
struct MaterialDoc {
    format: String,
    version: u32,
    model: ModelKind,
    object_plane: ObjectPlane,
    globals: BTreeMap<String, f64>,
    textures: BTreeMap<String, String>,
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    fit: serde_json::Value,
    #[serde(flatten)]
    extra: serde_json::Map<String, serde_json::Value>,
}

fn model_name(m: ModelKind) -> &'static str {
    match m {
        ModelKind::Basic => "basic",
        ModelKind::Layered => "layered",
    }
}

const fn open_closed(lo: f64, hi: f64) -> Range {
    Range {
        lo,
        lo_open: true,
        hi,
        hi_open: false,
    }
}

/// The allowed range of a texture's texels, with the quantity's name.
fn texture_range(model: ModelKind, name: &str) -> (Range, &'static str) {
    match (model, name) {
        (ModelKind::Layered, "albedo_front" | "albedo_back") => (
            Range {
                lo: 0.0,
                lo_open: false,
                hi: 1.0,
                hi_open: true,
            },
            "a single-scattering albedo",
        ),
        (ModelKind::Layered, "thickness_front" | "thickness_back") => (
            open_closed(0.0, f64::from(MAX_OPTICAL_THICKNESS)),
            "an optical thickness",
        ),
        (ModelKind::Basic, "diffuse_front" | "diffuse_back" | "transmission") => {
            (Range::closed(0.0, 1.0), "a reflectance")
        }
        _ => (
            Range::closed(f64::NEG_INFINITY, f64::INFINITY),
            "a texel value",
        ),
    }
}

/// The allowed range of a global parameter.
fn global_range(name: &str) -> (Range, &'static str) {
    match name {
        "roughness_front" | "roughness_back" => (open_closed(0.0, MAX_ROUGHNESS), "a GGX alpha"),
        "ior" => (Range::closed(MIN_IOR, MAX_IOR), "an index of refraction"),
        "g_front" | "g_back" => (
            Range {
                lo: -1.0,
                lo_open: true,
                hi: 1.0,
                hi_open: true,
            },
            "a Henyey–Greenstein mean cosine",
        ),
        _ => (
            Range::closed(f64::NEG_INFINITY, f64::INFINITY),
            "a global parameter",
        ),
    }
}

fn height_range() -> Range {
    Range::closed(-f64::from(MAX_HEIGHT_MM), f64::from(MAX_HEIGHT_MM))
}

fn texture_file(name: &str) -> String {
    format!("{name}.exr")
}

/// Model, globals, texture names: what `material.json` must say.
fn check_description(
    p: &mut Problems,
    model: ModelKind,
    globals: &BTreeMap<String, f64>,
    texture_names: &[&str],
) -> Result<(), Stop> {
    let f = MATERIAL_FILE;
    let model_text = model_name(model);
    for name in model.texture_names() {
        if !texture_names.contains(name) {
            p.report(BundleError::MissingTexture {
                file: f.into(),
                name: (*name).into(),
                model: model_text.into(),
                all: model.texture_names().join(", "),
            })?;
        }
    }
    for name in texture_names {
        if !is_plain_name(name) || *name == "height" || *name == "mask" || *name == "material" {
            p.report(BundleError::BadValue {
                file: f.into(),
                field: format!("textures.{name}"),
                value: format!("the name \"{name}\""),
                reason: "a texture name must be a plain file name (letters, digits, '_', '-', \
                         '.') other than height, mask and material"
                    .into(),
            })?;
        }
    }
    for name in model.global_names() {
        if !globals.contains_key(*name) {
            p.report(BundleError::MissingGlobal {
                file: f.into(),
                name: (*name).into(),
                model: model_text.into(),
                all: model.global_names().join(", "),
            })?;
        }
    }
    for (name, v) in globals {
        let (range, what) = global_range(name);
        if !range.contains(*v) {
            p.report(BundleError::BadValue {
                file: f.into(),
                field: format!("globals.{name}"),
                value: format!("{v}"),
                reason: format!("{what} must lie in {}", range.text()),
            })?;
        }
    }
    Ok(())
}

fn check_texture(
    p: &mut Problems,
    model: ModelKind,
    name: &str,
    file: &str,
    image: &RgbImage,
    size: (usize, usize),
) -> Result<(), Stop> {
    if check_size(
        p,
        file,
        image.width,
        image.height,
        image.data.len(),
        size,
        "the material's texture size (that of height.exr)",
    )? {
        let (range, what) = texture_range(model, name);
        check_rgb_range(p, file, image, &range, what)?;
    }
    Ok(())
}

fn check_height(p: &mut Problems, h: &FloatImage, size: (usize, usize)) -> Result<(), Stop> {
    if check_size(
        p,
        HEIGHT_FILE,
        h.width,
        h.height,
        h.data.len(),
        size,
        "the material's texture size",
    )? {
        check_gray_range(
            p,
            HEIGHT_FILE,
            h.width,
            &h.data,
            &height_range(),
            "a height in mm",
        )?;
    }
    Ok(())
}

fn check_mask(p: &mut Problems, m: &GrayImage, size: (usize, usize)) -> Result<(), Stop> {
    check_size(
        p,
        MASK_FILE,
        m.width,
        m.height,
        m.data.len(),
        size,
        "the material's texture size (that of height.exr)",
    )?;
    Ok(())
}

/// Loads and checks a whole material from its files.
pub(crate) fn load_material(files: &FileMap, p: &mut Problems) -> Result<Material, Stop> {
    let f = MATERIAL_FILE;
    let mark = p.len();
    check_file_map(files, "material", p)?;
    p.stop_if_new(mark)?;
    let Some(bytes) = files.get(f) else {
        return Err(p.fatal(BundleError::MissingFile {
            file: f.into(),
            why: "every material has one at its root".into(),
        }));
    };
    let obj = parse_header(
        p,
        f,
        bytes,
        MAX_JSON_BYTES,
        MATERIAL_FORMAT,
        MATERIAL_VERSION,
    )?;
    check_object(p, f, "", &obj, MATERIAL_FIELDS)?;
    p.stop_if_new(mark)?;
    match obj.get("model").and_then(|v| v.as_str()) {
        Some("basic") | Some("layered") => {}
        other => {
            let found = other.map_or_else(|| "absent".into(), |s| format!("\"{s}\""));
            return Err(p.fatal(BundleError::UnknownModel {
                file: f.into(),
                found,
            }));
        }
    }
    let doc: MaterialDoc = serde_json::from_value(serde_json::Value::Object(obj)).map_err(|e| {
        p.fatal(BundleError::Json {
            file: f.into(),
            msg: format!("does not match the material's schema: {e}"),
        })
    })?;
    check_plane(p, f, "object_plane", &doc.object_plane)?;
    let names: Vec<&str> = doc.textures.keys().map(String::as_str).collect();
    check_description(p, doc.model, &doc.globals, &names)?;

    // The height map fixes the texture size; without it, the first texture does.
    let height_mm = match files.get(HEIGHT_FILE) {
        None => {
            p.report(BundleError::MissingFile {
                file: HEIGHT_FILE.into(),
                why: "every material has one".into(),
            })?;
            None
        }
        Some(b) => match imageio::decode_exr_gray(b) {
            Ok(h) => Some(h),
            Err(e) => {
                p.report(codec_error(HEIGHT_FILE, e))?;
                None
            }
        },
    };
    let mut textures = BTreeMap::new();
    let mut size = height_mm.as_ref().map(|h| (h.width, h.height));
    for (name, path) in &doc.textures {
        let field = format!("textures.{name}");
        if let Some(reason) = unsafe_reason(path, false) {
            p.report(BundleError::UnsafePath {
                file: f.into(),
                field: format!("`{field}`"),
                path: path.clone(),
                reason: reason.into(),
            })?;
            continue;
        }
        let Some(b) = files.get(path) else {
            p.report(BundleError::MissingFile {
                file: path.clone(),
                why: format!("named by `{field}` in material.json"),
            })?;
            continue;
        };
        // Compare the header's size with the texture size before allocating any pixels.
        if let (Some(want), Ok(found)) = (size, imageio::exr_size(b)) {
            if found != want {
                p.report(BundleError::ImageSize {
                    file: path.clone(),
                    width: found.0,
                    height: found.1,
                    expected_width: want.0,
                    expected_height: want.1,
                    expected_by: "the material's texture size (that of height.exr)".into(),
                })?;
                continue;
            }
        }
        let image = match imageio::decode_exr_rgb(b) {
            Ok(im) => im,
            Err(e) => {
                p.report(codec_error(path, e))?;
                continue;
            }
        };
        let want = *size.get_or_insert((image.width, image.height));
        check_texture(p, doc.model, name, path, &image, want)?;
        textures.insert(name.clone(), image);
    }
    let (width, height) = size.unwrap_or((0, 0));
    if let Some(h) = &height_mm {
        check_height(p, h, (width, height))?;
    }
    let mask = match files.get(MASK_FILE) {
        None => {
            p.report(BundleError::MissingFile {
                file: MASK_FILE.into(),
                why: "every material has one".into(),
            })?;
            None
        }
        Some(b) => match imageio::decode_png_gray8(b) {
            Ok(m) => {
                check_mask(p, &m, (width, height))?;
                Some(m)
            }
            Err(e) => {
                p.report(codec_error(MASK_FILE, e))?;
                None
            }
        },
    };
    Ok(Material {
        model: doc.model,
        object_plane: doc.object_plane,
        width,
        height,
        globals: doc.globals,
        textures,
        height_mm: height_mm.unwrap_or_else(|| FloatImage::new(0, 0)),
        mask: mask.unwrap_or_else(|| GrayImage::new(0, 0)),
        fit: doc.fit,
        extra: doc.extra,
    })
}

/// Every check of an in-memory material, before it is written.
pub(crate) fn check_material(m: &Material, p: &mut Problems) -> Result<(), Stop> {
    let f = MATERIAL_FILE;
    let size = (m.width, m.height);
    if !size_ok(m.width, m.height) {
        return Err(p.fatal(BundleError::ImageTooLarge {
            file: f.into(),
            what: "the texture size".into(),
            width: m.width,
            height: m.height,
        }));
    }
    check_plane(p, f, "object_plane", &m.object_plane)?;
    check_extra(p, f, "", &m.extra, MATERIAL_KNOWN)?;
    let names: Vec<&str> = m.textures.keys().map(String::as_str).collect();
    check_description(p, m.model, &m.globals, &names)?;
    for (name, image) in &m.textures {
        check_texture(p, m.model, name, &texture_file(name), image, size)?;
    }
    check_height(p, &m.height_mm, size)?;
    check_mask(p, &m.mask, size)?;
    if !(m.fit.is_null() || m.fit.is_object()) {
        p.report(BundleError::WrongType {
            file: f.into(),
            field: "fit".into(),
            expected: "an object".into(),
            found: describe(&m.fit),
        })?;
    }
    Ok(())
}

/// The files of a checked material.
pub(crate) fn material_files(m: &Material) -> Result<FileMap, BundleError> {
    let doc = MaterialDoc {
        format: MATERIAL_FORMAT.into(),
        version: MATERIAL_VERSION,
        model: m.model,
        object_plane: m.object_plane,
        globals: m.globals.clone(),
        textures: m
            .textures
            .keys()
            .map(|k| (k.clone(), texture_file(k)))
            .collect(),
        fit: m.fit.clone(),
        extra: m.extra.clone(),
    };
    let mut files = FileMap::new();
    let json = serde_json::to_vec_pretty(&doc).map_err(|e| BundleError::Json {
        file: MATERIAL_FILE.into(),
        msg: format!("cannot be written: {e}"),
    })?;
    files.insert(MATERIAL_FILE.into(), json);
    files.insert(
        HEIGHT_FILE.into(),
        imageio::encode_exr_gray(&m.height_mm).map_err(|e| codec_error(HEIGHT_FILE, e))?,
    );
    files.insert(
        MASK_FILE.into(),
        imageio::encode_png_gray8(&m.mask).map_err(|e| codec_error(MASK_FILE, e))?,
    );
    for (name, image) in &m.textures {
        let file = texture_file(name);
        let bytes = imageio::encode_exr_rgb(image).map_err(|e| codec_error(&file, e))?;
        files.insert(file, bytes);
    }
    Ok(files)
}
