//! `lamina export --gltf`: a material written by core (as `lamina simulate --truth` does)
//! becomes a GLB whose JSON and images agree with the material; bad arguments give one
//! clear error line.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use lamina_core::bundle::io;
use lamina_core::examples;
use lamina_core::export::gltf::read_glb;
use lamina_core::material::ModelKind;

mod common;

use common::{fails_with_one_line, ok};

#[test]
fn export_writes_a_glb_of_the_material() {
    let dir = tempfile::tempdir().unwrap();
    for (model, name) in [(ModelKind::Basic, "basic"), (ModelKind::Layered, "layered")] {
        let m = examples::make("example:leaf", model, 40, 5).unwrap();
        let mat = dir.path().join(format!("{name}.laminamat"));
        io::write_material_path(&m, &mat).unwrap();
        let out = dir.path().join(format!("{name}.glb"));
        let mat_s = mat.to_string_lossy().into_owned();
        let out_s = out.to_string_lossy().into_owned();
        ok(&[
            "export",
            &mat_s,
            "--gltf",
            &out_s,
            "--max-side",
            "24",
            "--table-nodes",
            "3",
            "--table-samples",
            "256",
        ]);
        let (doc, bin) = read_glb(&std::fs::read(&out).unwrap()).unwrap();
        assert_eq!(
            doc["buffers"][0]["byteLength"].as_u64().unwrap() as usize,
            bin.len()
        );
        let n = doc["accessors"][0]["count"].as_u64().unwrap() as usize;
        assert!(n > 50 && n <= 24 * 24, "{name}: {n} vertices");
        let lamina = &doc["materials"][0]["extras"]["lamina"];
        assert_eq!(lamina["model"], name);
        let ior = doc["materials"][0]["extensions"]["KHR_materials_ior"]["ior"].as_f64();
        assert_eq!(ior, m.globals.get("ior").copied());
        assert_eq!(doc["images"].as_array().unwrap().len(), 3);
        // No temporary file is left beside the output.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|f| !f.contains("tmp")), "{names:?}");
    }
}

#[test]
fn bad_arguments_give_one_error_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.glb").to_string_lossy().into_owned();
    for (args, expect) in [
        (
            vec!["export", "no-such.laminamat", "--gltf", &out],
            "no-such.laminamat",
        ),
        (
            vec![
                "export",
                "example:leaf",
                "--model",
                "basic",
                "--texture-resolution",
                "16",
                "--gltf",
                &out,
                "--max-side",
                "1",
            ],
            "--max-side 1",
        ),
        (
            vec![
                "export",
                "example:leaf",
                "--model",
                "basic",
                "--texture-resolution",
                "16",
                "--gltf",
                "/no/such/folder/x.glb",
            ],
            "/no/such/folder",
        ),
    ] {
        let line = fails_with_one_line(&args, expect);
        assert!(line.starts_with("lamina: error:"), "{line}");
    }
    assert!(!dir.path().join("x.glb").exists());
}
