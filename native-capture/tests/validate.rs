//! `lamina validate` end to end: a valid bundle and material print `ok:`, a broken
//! bundle prints every problem (one line each) and exits non-zero.

// Test helpers outside #[test] functions may unwrap too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use lamina_core::bundle::io;
use lamina_core::bundle::{
    Bundle, CameraSpec, CaptureSpec, LightSpec, Manifest, ObjectPlane, Side,
};
use lamina_core::image::{FloatImage, GrayImage, RgbImage};
use lamina_core::material::{Material, ModelKind};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

fn lamina(args: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lamina"))
        .arg("validate")
        .args(args)
        .output()
        .unwrap()
}

fn bundle() -> Bundle {
    let (w, h) = (8, 6);
    let mut image = RgbImage::new(w, h);
    image.data.fill([0.25, 0.5, 0.125]);
    let mut mask = GrayImage::new(w, h);
    mask.data.fill(255);
    Bundle {
        manifest: Manifest {
            format: "lamina-bundle".into(),
            version: 1,
            units: "mm".into(),
            object_plane: ObjectPlane {
                min: [-50.0, -55.0],
                max: [50.0, 55.0],
            },
            cameras: vec![CameraSpec {
                id: "front0".into(),
                side: Side::Front,
                width: w as u32,
                height: h as u32,
                fx: 10.0,
                fy: 10.0,
                cx: 3.5,
                cy: 2.5,
                distortion: [0.0; 5],
                world_to_camera: [
                    [1.0, 0.0, 0.0, 0.0],
                    [0.0, -1.0, 0.0, 0.0],
                    [0.0, 0.0, -1.0, 250.0],
                    [0.0, 0.0, 0.0, 1.0],
                ],
                extra: Default::default(),
            }],
            lights: vec![LightSpec {
                id: "f0".into(),
                side: Side::Front,
                position: [0.0, 0.0, 200.0],
                axis: [0.0, 0.0, -1.0],
                radius: 3.0,
                intensity: [1.0; 3],
                extra: Default::default(),
            }],
            captures: vec![CaptureSpec {
                camera: "front0".into(),
                light: "f0".into(),
                image: io::default_image_path("front0", "f0"),
                holdout: false,
                extra: Default::default(),
            }],
            masks: BTreeMap::from([("front0".into(), io::default_mask_path("front0"))]),
            capture_info: None,
            extra: Default::default(),
        },
        images: vec![image],
        masks: BTreeMap::from([("front0".into(), mask)]),
        raw: Vec::new(),
    }
}

fn material() -> Material {
    let (w, h) = (2, 2);
    let mut t = RgbImage::new(w, h);
    t.data.fill([0.4; 3]);
    let mut mask = GrayImage::new(w, h);
    mask.data.fill(255);
    Material {
        model: ModelKind::Basic,
        object_plane: ObjectPlane {
            min: [-1.0, -1.0],
            max: [1.0, 1.0],
        },
        width: w,
        height: h,
        globals: BTreeMap::from([
            ("roughness_front".into(), 0.2),
            ("roughness_back".into(), 0.3),
            ("ior".into(), 1.5),
        ]),
        textures: ["diffuse_front", "diffuse_back", "transmission"]
            .iter()
            .map(|n| (n.to_string(), t.clone()))
            .collect(),
        height_mm: FloatImage::new(w, h),
        mask,
        fit: serde_json::Value::Null,
        extra: Default::default(),
    }
}

#[test]
fn valid_bundle_and_material_print_ok() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["b", "b.lamina"] {
        let path = dir.path().join(name);
        io::write_bundle_path(&bundle(), &path).unwrap();
        let out = lamina(&[&path]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{stdout} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.starts_with("ok: "), "{stdout}");
        assert!(
            stdout.contains("1 camera(s)") && stdout.contains("1 capture(s)"),
            "{stdout}"
        );
    }
    for name in ["m", "m.laminamat"] {
        let path = dir.path().join(name);
        io::write_material_path(&material(), &path).unwrap();
        let out = lamina(&[&path]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{stdout}");
        assert!(
            stdout.starts_with("ok: ") && stdout.contains("material (basic)"),
            "{stdout}"
        );
    }
}

#[test]
fn broken_bundle_prints_every_problem_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken");
    io::write_bundle_path(&bundle(), &path).unwrap();
    let manifest = path.join("manifest.json");
    let mut v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    v["cameras"][0]["fx"] = serde_json::json!(0);
    v["lights"][0]["axis"] = serde_json::json!([0, 0, 2]);
    std::fs::write(&manifest, serde_json::to_vec(&v).unwrap()).unwrap();
    std::fs::write(path.join("images/front0_f0.exr"), b"truncated").unwrap();

    let out = lamina(&[&path]);
    assert!(!out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    assert!(
        lines[0].contains("manifest.json") && lines[0].contains("cameras[0].fx"),
        "{stdout}"
    );
    assert!(lines[1].contains("lights[0].axis"), "{stdout}");
    assert!(
        lines[2].contains("images/front0_f0.exr") && lines[2].contains("EXR"),
        "{stdout}"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.starts_with("lamina: error:") && stderr.contains("3 problem(s)"),
        "{stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
}

#[test]
fn missing_path_is_one_line_error() {
    let out = lamina(&[Path::new("/nonexistent/thing.lamina")]);
    assert!(!out.status.success());
    let all = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(all.contains("/nonexistent/thing.lamina"), "{all}");
    assert!(!all.contains("panicked"), "{all}");
}
