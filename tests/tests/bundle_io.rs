//! Bundle and material I/O (`bundle.md`): round trips (file map, folder, zip) that load
//! back bit-identical, and one test per class of malformed input, each asserting that
//! the error names the problem, its file and its field.
//!
//! The bundles are tiny and built here: one camera of 8×6 pixels, two lights.

// Test helpers outside #[test] functions may unwrap too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use lamina_core::bundle::io::{self, BundleError, FileMap};
use lamina_core::bundle::{
    Bundle, CameraSpec, CaptureSpec, LightSpec, Manifest, ObjectPlane, Side,
};
use lamina_core::image::{FloatImage, GrayImage, RgbImage};
use lamina_core::imageio;
use lamina_core::material::{Material, ModelKind};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{Cursor, Write};

const W: usize = 8;
const H: usize = 6;

fn extra(v: Value) -> serde_json::Map<String, Value> {
    match v {
        Value::Object(m) => m,
        _ => serde_json::Map::new(),
    }
}

fn camera(id: &str) -> CameraSpec {
    CameraSpec {
        id: id.into(),
        side: Side::Front,
        width: W as u32,
        height: H as u32,
        fx: 11.5,
        fy: 11.25,
        cx: 3.5,
        cy: 2.5,
        distortion: [0.01, -0.002, 0.0, 0.0, 1e-4],
        world_to_camera: [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 250.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        extra: extra(json!({"serial": "A1-77", "note": {"k": [1, 2]}})),
    }
}

fn light(id: &str, y: f64) -> LightSpec {
    let len = (y * y + 200.0f64 * 200.0).sqrt();
    LightSpec {
        id: id.into(),
        side: Side::Front,
        position: [0.0, y, 200.0],
        axis: [0.0, -y / len, -200.0 / len],
        radius: 3.0,
        intensity: [1.0, 0.9, 0.8],
        extra: serde_json::Map::new(),
    }
}

fn image(seed: f32) -> RgbImage {
    let mut im = RgbImage::new(W, H);
    for y in 0..H {
        for x in 0..W {
            // Values with full mantissas, to catch any lossy step.
            let v = (x as f32 + 0.1 * seed + 1.7) / (y as f32 + 3.3);
            im.set(x, y, [v, v * 0.3333333, v.sqrt() * 1e-3]);
        }
    }
    im
}

fn tiny_bundle() -> Bundle {
    let mut mask = GrayImage::new(W, H);
    for y in 1..H - 1 {
        for x in 1..W - 1 {
            mask.set(x, y, 255);
        }
    }
    let manifest = Manifest {
        format: "lamina-bundle".into(),
        version: 1,
        units: "mm".into(),
        object_plane: ObjectPlane {
            min: [-50.0, -55.0],
            max: [50.0, 55.0],
        },
        cameras: vec![camera("front0")],
        lights: vec![light("f0", 80.0), light("f1", -30.0)],
        captures: vec![
            CaptureSpec {
                camera: "front0".into(),
                light: "f0".into(),
                image: io::default_image_path("front0", "f0"),
                holdout: false,
                extra: serde_json::Map::new(),
            },
            CaptureSpec {
                camera: "front0".into(),
                light: "f1".into(),
                image: io::default_image_path("front0", "f1"),
                holdout: true,
                extra: extra(json!({"exposure_us": [100, 1000]})),
            },
        ],
        masks: BTreeMap::from([("front0".to_string(), io::default_mask_path("front0"))]),
        capture_info: Some(json!({"tool": "bundle_io test", "date": "2024-01-01"})),
        extra: extra(json!({"future": {"x": 1.5}})),
    };
    Bundle {
        manifest,
        images: vec![image(1.0), image(2.0)],
        masks: BTreeMap::from([("front0".to_string(), mask)]),
        raw: vec![("raw/front0_f0/e100.bin".to_string(), vec![1, 2, 3, 250])],
    }
}

fn bundle_files() -> FileMap {
    io::bundle_to_files(&tiny_bundle()).unwrap()
}

fn manifest_of(files: &FileMap) -> Value {
    serde_json::from_slice(&files["manifest.json"]).unwrap()
}

/// Rewrites `manifest.json` of a file map.
fn edit_manifest(files: &mut FileMap, edit: impl FnOnce(&mut Value)) {
    let mut v = manifest_of(files);
    edit(&mut v);
    files.insert("manifest.json".into(), serde_json::to_vec(&v).unwrap());
}

/// The message of the first problem, checking that collect mode finds it too.
fn bundle_error(files: &FileMap) -> String {
    let first = io::read_bundle_files(files).expect_err("must be refused");
    let all = io::check_bundle_files(files).expect_err("must be refused");
    let first_text = first.to_string();
    assert!(
        all.iter().any(|e| e.to_string() == first_text),
        "collect mode misses {first}: {all:?}"
    );
    first.to_string()
}

fn assert_names(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} does not name {p:?}");
    }
}

fn assert_images_bit_identical(a: &[RgbImage], b: &[RgbImage]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!((x.width, x.height), (y.width, y.height));
        for (p, q) in x.data.iter().zip(&y.data) {
            for c in 0..3 {
                assert_eq!(p[c].to_bits(), q[c].to_bits());
            }
        }
    }
}

// ---------------------------------------------------------------- round trips

#[test]
fn bundle_round_trip_file_map() {
    let b = tiny_bundle();
    let back = io::read_bundle_files(&io::bundle_to_files(&b).unwrap()).unwrap();
    assert_images_bit_identical(&b.images, &back.images);
    assert_eq!(back, b);
    // Unknown fields survive.
    assert_eq!(back.manifest.cameras[0].extra["serial"], json!("A1-77"));
    assert_eq!(back.manifest.extra["future"], json!({"x": 1.5}));
    assert_eq!(
        back.manifest.captures[1].extra["exposure_us"],
        json!([100, 1000])
    );
}

#[test]
fn bundle_round_trip_zip_bytes() {
    let b = tiny_bundle();
    let bytes = io::write_bundle_zip(&b).unwrap();
    let back = io::read_bundle_zip(&bytes).unwrap();
    assert_images_bit_identical(&b.images, &back.images);
    assert_eq!(back, b);
    // Deterministic bytes.
    assert_eq!(io::write_bundle_zip(&back).unwrap(), bytes);
}

#[test]
fn bundle_round_trip_folder_and_zip_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let b = tiny_bundle();
    for name in ["leaf", "leaf.lamina"] {
        let path = dir.path().join(name);
        io::write_bundle_path(&b, &path).unwrap();
        assert_eq!(path.is_dir(), name == "leaf");
        let back = io::read_bundle_path(&path).unwrap();
        assert_images_bit_identical(&b.images, &back.images);
        assert_eq!(back, b);
        assert_eq!(io::check_bundle_path(&path).unwrap(), b);
        assert_eq!(io::detect_path(&path).unwrap(), io::Artifact::Bundle);
        // Writing again replaces it.
        io::write_bundle_path(&b, &path).unwrap();
        assert_eq!(io::read_bundle_path(&path).unwrap(), b);
    }
    // Nothing but the two outputs is left behind (no temporary files or folders).
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["leaf", "leaf.lamina"]);
}

#[test]
fn rig_manifest_without_captures_reads_alone() {
    let mut b = tiny_bundle();
    b.manifest.captures.clear();
    b.manifest.masks.clear();
    b.images.clear();
    b.masks.clear();
    b.raw.clear();
    let json = serde_json::to_vec_pretty(&b.manifest).unwrap();
    assert_eq!(io::parse_manifest(&json).unwrap(), b.manifest);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.json");
    std::fs::write(&path, &json).unwrap();
    assert_eq!(io::read_bundle_path(&path).unwrap(), b);
}

fn tiny_material() -> Material {
    let (w, h) = (4, 3);
    let fill = |v: [f32; 3]| {
        let mut t = RgbImage::new(w, h);
        for (i, p) in t.data.iter_mut().enumerate() {
            let k = 1.0 - 0.01 * i as f32;
            *p = [v[0] * k, v[1] * k, v[2] * k];
        }
        t
    };
    let mut height_mm = FloatImage::new(w, h);
    for (i, v) in height_mm.data.iter_mut().enumerate() {
        *v = 0.123_456_7 * i as f32 - 0.5;
    }
    let mut mask = GrayImage::new(w, h);
    mask.data.fill(255);
    mask.set(0, 0, 0);
    Material {
        model: ModelKind::Layered,
        object_plane: ObjectPlane {
            min: [-50.0, -55.0],
            max: [50.0, 55.0],
        },
        width: w,
        height: h,
        globals: BTreeMap::from([
            ("roughness_front".into(), 0.2),
            ("roughness_back".into(), 0.3),
            ("g_front".into(), 0.0),
            ("g_back".into(), 0.3),
            ("ior".into(), 1.45),
        ]),
        textures: BTreeMap::from([
            ("albedo_front".into(), fill([0.8, 0.7, 0.6])),
            ("albedo_back".into(), fill([0.5, 0.5, 0.5])),
            ("thickness_front".into(), fill([1.0, 1.5, 2.0])),
            ("thickness_back".into(), fill([2.0, 2.0, 2.0])),
        ]),
        height_mm,
        mask,
        fit: json!({"losses": [1.0, 0.25], "iterations": 12, "holdout_rmse": 0.0123}),
        extra: extra(json!({"future": [1, 2, 3]})),
    }
}

fn basic_material() -> Material {
    let mut m = tiny_material();
    m.model = ModelKind::Basic;
    let t = m.textures["albedo_back"].clone();
    m.textures = BTreeMap::from([
        ("diffuse_front".into(), t.clone()),
        ("diffuse_back".into(), t.clone()),
        ("transmission".into(), t),
    ]);
    m.globals.remove("g_front");
    m.globals.remove("g_back");
    m.fit = Value::Null;
    m
}

fn material_files() -> FileMap {
    io::material_to_files(&tiny_material()).unwrap()
}

fn edit_material_json(files: &mut FileMap, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_slice(&files["material.json"]).unwrap();
    edit(&mut v);
    files.insert("material.json".into(), serde_json::to_vec(&v).unwrap());
}

fn material_error(files: &FileMap) -> String {
    let first = io::read_material_files(files).expect_err("must be refused");
    let all = io::check_material_files(files).expect_err("must be refused");
    let first_text = first.to_string();
    assert!(
        all.iter().any(|e| e.to_string() == first_text),
        "collect mode misses {first}: {all:?}"
    );
    first.to_string()
}

#[test]
fn material_round_trip_file_map_and_zip() {
    for m in [tiny_material(), basic_material()] {
        let back = io::read_material_files(&io::material_to_files(&m).unwrap()).unwrap();
        assert_eq!(back, m);
        let bytes = io::write_material_zip(&m).unwrap();
        assert_eq!(io::read_material_zip(&bytes).unwrap(), m);
        for (name, t) in &m.textures {
            assert_images_bit_identical(std::slice::from_ref(t), &[back.textures[name].clone()]);
        }
        let bits = |f: &FloatImage| f.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.height_mm), bits(&m.height_mm));
    }
}

#[test]
fn material_round_trip_folder_and_zip_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_material();
    for name in ["leaf_fit", "leaf.laminamat"] {
        let path = dir.path().join(name);
        io::write_material_path(&m, &path).unwrap();
        assert_eq!(path.is_dir(), name == "leaf_fit");
        assert_eq!(io::read_material_path(&path).unwrap(), m);
        assert_eq!(io::check_material_path(&path).unwrap(), m);
        assert_eq!(io::detect_path(&path).unwrap(), io::Artifact::Material);
        io::write_material_path(&m, &path).unwrap();
    }
    let files = io::native::read_dir_files(&dir.path().join("leaf_fit")).unwrap();
    let names: Vec<&str> = files.keys().map(String::as_str).collect();
    assert_eq!(
        names,
        [
            "albedo_back.exr",
            "albedo_front.exr",
            "height.exr",
            "mask.png",
            "material.json",
            "thickness_back.exr",
            "thickness_front.exr"
        ]
    );
    let json: Value = serde_json::from_slice(&files["material.json"]).unwrap();
    assert_eq!(json["format"], "lamina-material");
    assert_eq!(json["model"], "layered");
    assert_eq!(json["textures"]["albedo_front"], "albedo_front.exr");
    assert_eq!(json["fit"]["iterations"], 12);
}

// ------------------------------------------------- writers are atomic and contained

#[test]
fn writers_refuse_to_replace_a_foreign_folder_or_write_outside() {
    let dir = tempfile::tempdir().unwrap();
    let foreign = dir.path().join("photos");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("holiday.jpg"), b"keep me").unwrap();
    let e = io::write_bundle_path(&tiny_bundle(), &foreign).unwrap_err();
    assert_names(&e.to_string(), &["photos", "refusing"]);
    assert_eq!(
        std::fs::read(foreign.join("holiday.jpg")).unwrap(),
        b"keep me"
    );

    // A manifest path climbing out of the bundle is refused before anything is written.
    let mut b = tiny_bundle();
    b.manifest.captures[0].image = "../escaped.exr".into();
    let out = dir.path().join("out");
    let e = io::write_bundle_path(&b, &out).unwrap_err();
    assert_names(&e.to_string(), &["captures[0].image", "../escaped.exr"]);
    assert!(!out.exists());
    assert!(!dir.path().join("escaped.exr").exists());

    // An invalid bundle (NaN radiance) is not written either.
    let mut b = tiny_bundle();
    b.images[1].set(2, 1, [0.0, f32::NAN, 0.0]);
    let e = io::write_bundle_path(&b, &dir.path().join("nan.lamina")).unwrap_err();
    assert_names(
        &e.to_string(),
        &["images/front0_f1.exr", "pixel (2, 1)", "NaN"],
    );
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(left.len(), 1, "only the foreign folder remains");
}

// ------------------------------------------------------- malformed bundles, one per class

#[test]
fn bad_json() {
    let mut files = bundle_files();
    files.insert(
        "manifest.json".into(),
        b"{ \"format\": \"lamina-bundle\", ".to_vec(),
    );
    assert_names(
        &bundle_error(&files),
        &["manifest.json", "not valid JSON", "line 1"],
    );
}

#[test]
fn missing_field() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        m["cameras"][0].as_object_mut().unwrap().remove("fx");
    });
    assert_names(
        &bundle_error(&files),
        &["manifest.json", "missing", "`cameras[0].fx`"],
    );
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        m.as_object_mut().unwrap().remove("lights");
    });
    assert_names(
        &bundle_error(&files),
        &["manifest.json", "missing", "`lights`"],
    );
}

#[test]
fn wrong_typed_field() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        m["cameras"][0]["width"] = json!("eight");
        m["lights"][1]["axis"] = json!([0.0, 1.0]);
        m["captures"][0]["holdout"] = json!("no");
    });
    let msg = bundle_error(&files);
    assert_names(
        &msg,
        &[
            "manifest.json",
            "`cameras[0].width`",
            "wrong type",
            "\"eight\"",
        ],
    );
    let all = io::check_bundle_files(&files).unwrap_err();
    let all: Vec<String> = all.iter().map(|e| e.to_string()).collect();
    assert_eq!(all.len(), 3, "{all:#?}");
    assert_names(&all[1], &["`lights[1].axis`", "an array of 3 numbers"]);
    assert_names(&all[2], &["`captures[0].holdout`"]);
}

#[test]
fn wrong_format() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| m["format"] = json!("lamina-material"));
    assert_names(
        &bundle_error(&files),
        &[
            "manifest.json",
            "`format`",
            "lamina-material",
            "lamina-bundle",
        ],
    );
}

#[test]
fn unknown_version() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| m["version"] = json!(2));
    assert_names(
        &bundle_error(&files),
        &["manifest.json", "`version`", "2", "version 1"],
    );
}

#[test]
fn ids_that_do_not_resolve() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        m["captures"][0]["camera"] = json!("back9");
        m["captures"][1]["light"] = json!("zz");
        m["masks"]["ghost"] = json!("masks/ghost.png");
    });
    assert_names(
        &bundle_error(&files),
        &[
            "manifest.json",
            "`captures[0].camera`",
            "\"back9\"",
            "camera",
        ],
    );
    let all: Vec<String> = io::check_bundle_files(&files)
        .unwrap_err()
        .iter()
        .map(|e| e.to_string())
        .collect();
    assert!(
        all.iter()
            .any(|m| m.contains("`captures[1].light`") && m.contains("\"zz\"")),
        "{all:#?}"
    );
    assert!(all.iter().any(|m| m.contains("`masks.ghost`")), "{all:#?}");
}

#[test]
fn duplicate_ids() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        let l = m["lights"][0].clone();
        m["lights"].as_array_mut().unwrap().push(l);
    });
    assert_names(
        &bundle_error(&files),
        &["manifest.json", "`lights[2].id`", "\"f0\"", "`lights[0]`"],
    );
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        let c = m["captures"][0].clone();
        m["captures"].as_array_mut().unwrap().push(c);
    });
    assert_names(
        &bundle_error(&files),
        &["`captures[2]`", "front0, f0", "`captures[0]`"],
    );
}

#[test]
fn image_size_disagrees_with_camera() {
    let mut files = bundle_files();
    let small = imageio::encode_exr_rgb(&RgbImage::new(W - 1, H)).unwrap();
    files.insert("images/front0_f1.exr".into(), small);
    assert_names(
        &bundle_error(&files),
        &[
            "images/front0_f1.exr",
            "7×6",
            "8×6",
            "camera \"front0\"",
            "cameras[0]",
        ],
    );
}

#[test]
fn nan_inf_and_negative_radiance() {
    for (bad, word) in [
        (f32::NAN, "NaN"),
        (f32::INFINITY, "infinite"),
        (-0.5, "radiance must lie in [0, ∞]"),
    ] {
        let mut files = bundle_files();
        let mut im = image(1.0);
        im.set(3, 2, [0.1, bad, 0.1]);
        im.set(5, 4, [bad, 0.1, 0.1]);
        files.insert(
            "images/front0_f0.exr".into(),
            imageio::encode_exr_rgb(&im).unwrap(),
        );
        assert_names(
            &bundle_error(&files),
            &[
                "images/front0_f0.exr",
                "pixel (3, 2) channel G",
                word,
                "1 more",
            ],
        );
    }
}

#[test]
fn non_unit_light_axis() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        m["lights"][1]["axis"] = json!([0.0, -0.5, -0.5])
    });
    assert_names(
        &bundle_error(&files),
        &["manifest.json", "`lights[1].axis`", "unit vector", "0.707"],
    );
}

#[test]
fn non_rigid_world_to_camera() {
    let cases = [
        (
            json!([[2, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 250], [0, 0, 0, 1]]),
            "orthonormal",
        ),
        (
            json!([[-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 250], [0, 0, 0, 1]]),
            "reflection",
        ),
        (
            json!([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 250], [0, 0, 1, 1]]),
            "bottom row",
        ),
    ];
    for (matrix, word) in cases {
        let mut files = bundle_files();
        edit_manifest(&mut files, |m| m["cameras"][0]["world_to_camera"] = matrix);
        assert_names(
            &bundle_error(&files),
            &[
                "manifest.json",
                "`cameras[0].world_to_camera`",
                "rigid",
                word,
            ],
        );
    }
}

#[test]
fn bad_intrinsics() {
    for (field, value) in [
        ("fx", json!(0.0)),
        ("fy", json!(-1100.0)),
        ("width", json!(0)),
    ] {
        let mut files = bundle_files();
        edit_manifest(&mut files, |m| m["cameras"][0][field] = value);
        assert_names(
            &bundle_error(&files),
            &[
                "manifest.json",
                &format!("`cameras[0].{field}`"),
                "intrinsics",
            ],
        );
    }
}

#[test]
fn missing_image_file() {
    let mut files = bundle_files();
    files.remove("images/front0_f1.exr");
    assert_names(
        &bundle_error(&files),
        &["images/front0_f1.exr", "missing", "`captures[1].image`"],
    );
}

#[test]
fn truncated_or_non_exr_image() {
    let mut files = bundle_files();
    let full = files["images/front0_f0.exr"].clone();
    files.insert(
        "images/front0_f0.exr".into(),
        full[..full.len() / 2].to_vec(),
    );
    assert_names(&bundle_error(&files), &["images/front0_f0.exr", "EXR"]);
    files.insert(
        "images/front0_f0.exr".into(),
        b"P6 8 6 255 not an exr".to_vec(),
    );
    assert_names(
        &bundle_error(&files),
        &["images/front0_f0.exr", "not a readable EXR"],
    );
    // A one-channel EXR is not radiance.
    files.insert(
        "images/front0_f0.exr".into(),
        imageio::encode_exr_gray(&FloatImage::new(W, H)).unwrap(),
    );
    assert_names(
        &bundle_error(&files),
        &["images/front0_f0.exr", "channels", "R, G, B"],
    );
}

#[test]
fn mask_not_8bit_gray_or_wrong_size() {
    let mut files = bundle_files();
    let rgb = imageio::encode_png_rgb8(W, H, &[255u8; W * H * 3]).unwrap();
    files.insert("masks/front0.png".into(), rgb);
    assert_names(
        &bundle_error(&files),
        &["masks/front0.png", "8-bit gray", "Rgb8"],
    );
    let small = imageio::encode_png_gray8(&GrayImage::new(W, H + 1)).unwrap();
    files.insert("masks/front0.png".into(), small);
    assert_names(
        &bundle_error(&files),
        &["masks/front0.png", "8×7", "8×6", "front0"],
    );
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        m["masks"].as_object_mut().unwrap().remove("front0");
    });
    assert_names(
        &bundle_error(&files),
        &["manifest.json", "`masks.front0`", "missing"],
    );
}

#[test]
fn absurd_camera_size() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| m["cameras"][0]["width"] = json!(100_000));
    assert_names(
        &bundle_error(&files),
        &[
            "manifest.json",
            "camera \"front0\"",
            "`cameras[0].width`",
            "100000×6",
            "16384",
        ],
    );
}

#[test]
fn collect_mode_reports_every_problem() {
    let mut files = bundle_files();
    edit_manifest(&mut files, |m| {
        m["cameras"][0]["fx"] = json!(-1);
        m["lights"][0]["axis"] = json!([0, 0, 3]);
        m["lights"][1]["radius"] = json!(0);
    });
    let mut im = image(1.0);
    im.set(0, 0, [f32::NAN; 3]);
    files.insert(
        "images/front0_f1.exr".into(),
        imageio::encode_exr_rgb(&im).unwrap(),
    );
    let all: Vec<String> = io::check_bundle_files(&files)
        .unwrap_err()
        .iter()
        .map(|e| e.to_string())
        .collect();
    assert_eq!(all.len(), 4, "{all:#?}");
    assert_names(
        &all.join("\n"),
        &[
            "cameras[0].fx",
            "lights[0].axis",
            "lights[1].radius",
            "images/front0_f1.exr",
        ],
    );
}

// ------------------------------------------------------------- hostile archives

fn zip_with(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (name, data) in entries {
        w.start_file(*name, opts).unwrap();
        w.write_all(data).unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn zip_of_bundle_plus(extra: &[(&str, &[u8])]) -> Vec<u8> {
    let files = bundle_files();
    let mut entries: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_slice()))
        .collect();
    entries.extend_from_slice(extra);
    zip_with(&entries)
}

fn zip_error(bytes: &[u8]) -> String {
    let first = io::read_bundle_zip(bytes).expect_err("must be refused");
    let all = io::check_bundle_zip(bytes).expect_err("must be refused");
    let first_text = first.to_string();
    assert!(
        all.iter().any(|e| e.to_string() == first_text),
        "collect mode misses {first}: {all:?}"
    );
    first.to_string()
}

#[test]
fn zip_slip_entries() {
    for (name, why) in [
        ("../evil.exr", "'..'"),
        ("images/../../evil.exr", "'..'"),
        ("/etc/evil", "absolute"),
        ("images\\evil.exr", "backslash"),
        ("C:/evil", "':'"),
    ] {
        let bytes = zip_of_bundle_plus(&[(name, b"x")]);
        assert_names(
            &zip_error(&bytes),
            &["bundle archive", name, why, "refused"],
        );
    }
}

#[test]
fn symlink_entries() {
    let files = bundle_files();
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default();
    for (k, v) in &files {
        w.start_file(k.as_str(), opts).unwrap();
        w.write_all(v).unwrap();
    }
    w.add_symlink("raw/link", "/etc/passwd", opts).unwrap();
    let bytes = w.finish().unwrap().into_inner();
    assert_names(
        &zip_error(&bytes),
        &["bundle archive", "raw/link", "symbolic link"],
    );
}

#[test]
fn too_many_entries() {
    let names: Vec<String> = (0..=io::MAX_ENTRIES).map(|i| format!("raw/{i}")).collect();
    let entries: Vec<(&str, &[u8])> = names.iter().map(|n| (n.as_str(), &b""[..])).collect();
    let bytes = zip_with(&entries);
    assert_names(
        &zip_error(&bytes),
        &["bundle archive", "10001 entries", "limit of 10000"],
    );
}

/// Rewrites the declared uncompressed size of every entry (local and central headers).
fn patch_declared_sizes(bytes: &mut [u8], size: u32) {
    let mut i = 0;
    while i + 4 <= bytes.len() {
        let at = |o: usize| o..o + 4;
        match &bytes[i..i + 4] {
            [0x50, 0x4b, 0x03, 0x04] => bytes[at(i + 22)].copy_from_slice(&size.to_le_bytes()),
            [0x50, 0x4b, 0x01, 0x02] => bytes[at(i + 24)].copy_from_slice(&size.to_le_bytes()),
            _ => {}
        }
        i += 1;
    }
}

#[test]
fn declared_sizes_beyond_limits() {
    // One entry declaring more than MAX_ENTRY_BYTES.
    let mut bytes = zip_with(&[("manifest.json", b"{}")]);
    patch_declared_sizes(&mut bytes, 1_500_000_000);
    assert_names(
        &zip_error(&bytes),
        &["bundle archive", "manifest.json", "declared size", "limit"],
    );
    // Entries each within the limit, together beyond MAX_TOTAL_BYTES.
    let mut bytes = zip_with(&[("raw/a", b"1"), ("raw/b", b"2"), ("raw/c", b"3")]);
    patch_declared_sizes(&mut bytes, 1_000_000_000);
    assert_names(
        &zip_error(&bytes),
        &[
            "bundle archive",
            "sum of the entries' declared sizes",
            "3000000000",
        ],
    );
}

#[test]
fn entry_inflating_beyond_its_declared_size() {
    // A zip bomb in miniature: 1 MiB of zeros whose headers declare 100 bytes.
    let zeros = vec![0u8; 1 << 20];
    let mut bytes = zip_with(&[("raw/bomb", &zeros)]);
    patch_declared_sizes(&mut bytes, 100);
    assert_names(
        &zip_error(&bytes),
        &["bundle archive", "raw/bomb", "declared"],
    );
}

#[test]
fn not_a_zip() {
    assert_names(
        &zip_error(b"definitely not a zip"),
        &["bundle archive", "not a readable zip"],
    );
    let bytes = io::write_bundle_zip(&tiny_bundle()).unwrap();
    assert_names(&zip_error(&bytes[..bytes.len() / 2]), &["bundle archive"]);
}

#[test]
fn unsafe_file_map_keys_are_refused() {
    let mut files = bundle_files();
    files.insert("../outside".into(), vec![1]);
    assert_names(&bundle_error(&files), &["../outside", "'..'"]);
}

// ------------------------------------------------------ malformed materials, one per class

#[test]
fn material_unknown_model() {
    let mut files = material_files();
    edit_material_json(&mut files, |m| m["model"] = json!("subsurface"));
    assert_names(
        &material_error(&files),
        &[
            "material.json",
            "`model`",
            "\"subsurface\"",
            "unknown model",
        ],
    );
}

#[test]
fn material_missing_texture() {
    let mut files = material_files();
    edit_material_json(&mut files, |m| {
        m["textures"].as_object_mut().unwrap().remove("albedo_back");
    });
    assert_names(
        &material_error(&files),
        &["material.json", "`textures.albedo_back`", "layered"],
    );
    // Listed but absent file.
    let mut files = material_files();
    files.remove("thickness_front.exr");
    assert_names(
        &material_error(&files),
        &[
            "thickness_front.exr",
            "missing",
            "`textures.thickness_front`",
        ],
    );
}

#[test]
fn material_missing_global() {
    let mut files = material_files();
    edit_material_json(&mut files, |m| {
        m["globals"].as_object_mut().unwrap().remove("ior");
    });
    assert_names(
        &material_error(&files),
        &["material.json", "`globals.ior`", "missing"],
    );
}

#[test]
fn material_texture_size_mismatch() {
    let mut files = material_files();
    let big = imageio::encode_exr_rgb(&RgbImage::new(5, 3)).unwrap();
    files.insert("albedo_front.exr".into(), big);
    assert_names(&material_error(&files), &["albedo_front.exr", "5×3", "4×3"]);
    let mut files = material_files();
    files.insert(
        "mask.png".into(),
        imageio::encode_png_gray8(&GrayImage::new(4, 4)).unwrap(),
    );
    assert_names(&material_error(&files), &["mask.png", "4×4", "4×3"]);
}

#[test]
fn material_values_out_of_range() {
    let texel = |name: &str, v: f32| {
        let mut files = material_files();
        let mut t = RgbImage::new(4, 3);
        t.data.fill([0.5; 3]);
        t.set(2, 1, [0.5, 0.5, v]);
        files.insert(format!("{name}.exr"), imageio::encode_exr_rgb(&t).unwrap());
        material_error(&files)
    };
    assert_names(
        &texel("albedo_front", 1.0),
        &["albedo_front.exr", "pixel (2, 1) channel B", "[0, 1)"],
    );
    assert_names(
        &texel("albedo_back", -0.1),
        &["albedo_back.exr", "pixel (2, 1)", "[0, 1)"],
    );
    assert_names(
        &texel("thickness_back", 0.0),
        &["thickness_back.exr", "optical thickness", "(0, 10000]"],
    );
    assert_names(
        &texel("thickness_front", f32::NAN),
        &["thickness_front.exr", "NaN"],
    );
    for (name, v, range) in [
        ("roughness_front", 0.0, "(0, 2]"),
        ("ior", 0.9, "[1, 3]"),
        ("g_back", 1.0, "(-1, 1)"),
    ] {
        let mut files = material_files();
        edit_material_json(&mut files, |m| m["globals"][name] = json!(v));
        assert_names(
            &material_error(&files),
            &["material.json", &format!("`globals.{name}`"), range],
        );
    }
    // Height: non-finite.
    let mut files = material_files();
    let mut h = FloatImage::new(4, 3);
    h.set(1, 2, f32::INFINITY);
    files.insert("height.exr".into(), imageio::encode_exr_gray(&h).unwrap());
    assert_names(
        &material_error(&files),
        &["height.exr", "pixel (1, 2)", "infinite"],
    );
}

#[test]
fn material_wrong_format_and_version() {
    let mut files = material_files();
    edit_material_json(&mut files, |m| m["version"] = json!(7));
    assert_names(
        &material_error(&files),
        &["material.json", "`version`", "7"],
    );
    let mut files = material_files();
    edit_material_json(&mut files, |m| m["format"] = json!("lamina-bundle"));
    assert_names(&material_error(&files), &["material.json", "`format`"]);
}

#[test]
fn material_zip_with_unsafe_entry() {
    let files = material_files();
    let mut entries: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_slice()))
        .collect();
    entries.push(("../../x.exr", b"1"));
    let bytes = zip_with(&entries);
    let e = io::read_material_zip(&bytes).unwrap_err();
    assert!(matches!(e, BundleError::UnsafePath { .. }), "{e}");
    assert_names(&e.to_string(), &["material archive", "../../x.exr"]);
}

// ------------------------------------------------------------ no panic on garbage

/// Random byte corruptions of a valid archive, EXR and PNG (fixed seed): every one must
/// come back as `Ok` or as an error, never as a panic.
#[test]
fn corrupted_inputs_never_panic() {
    use rand_core::{RngCore, SeedableRng};
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let files = bundle_files();
    let zip = io::write_bundle_zip(&tiny_bundle()).unwrap();
    let exr = files["images/front0_f0.exr"].clone();
    let png = files["masks/front0.png"].clone();
    let mut mutate = |src: &[u8]| {
        let mut b = src.to_vec();
        let flips = 1 + rng.next_u32() as usize % 8;
        for _ in 0..flips {
            let i = rng.next_u32() as usize % b.len();
            b[i] = rng.next_u32() as u8;
        }
        if rng.next_u32() % 4 == 0 {
            b.truncate(rng.next_u32() as usize % b.len());
        }
        b
    };
    for _ in 0..300 {
        let _ = io::read_bundle_zip(&mutate(&zip));
        let _ = imageio::decode_exr_rgb(&mutate(&exr));
        let _ = imageio::decode_png_gray8(&mutate(&png));
    }
}
