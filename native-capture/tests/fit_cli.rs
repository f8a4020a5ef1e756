//! `lamina fit` end to end on a small simulated bundle: it writes a valid material with
//! its fit record (per-phase losses, held-out errors), pictures beside it, resumes from its
//! checkpoint, and refuses bad input with one line.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use lamina_core::bundle::io;
use std::process::{Command, Output};

fn lamina(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lamina"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = lamina(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "lamina {args:?}: {err}");
    err
}

#[test]
fn fit_a_small_basic_bundle_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    ok(&[
        "simulate",
        "--material",
        "example:leaf",
        "--model",
        "basic",
        "--rig",
        "paper",
        "--resolution",
        "204x170",
        "--texture-resolution",
        "24",
        "--spp",
        "4",
        "--holdout",
        "f3,b1",
        "--out",
        &d("leaf.lamina"),
        "--truth",
        &d("truth.laminamat"),
    ]);
    let fit_args = [
        "fit",
        &d("leaf.lamina"),
        "--out",
        &d("fit.laminamat"),
        "--model",
        "basic",
        "--resolution",
        "24",
        "--iterations",
        "geometry=30,basic=15",
        "--holdout-spp",
        "4",
        "--truth",
        &d("truth.laminamat"),
    ];
    ok(&fit_args);
    let m = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(m.model, lamina_core::material::ModelKind::Basic);
    let fit = &m.fit;
    let phases: Vec<&str> = fit["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["phase"].as_str().unwrap())
        .collect();
    assert_eq!(phases, ["geometry", "basic"]);
    // Two held-out lights × four cameras.
    assert_eq!(fit["holdout"].as_array().unwrap().len(), 8);
    let rmse = fit["holdout_rmse"].as_f64().unwrap();
    assert!(rmse > 0.0 && rmse < 0.2, "held-out relative RMSE {rmse}");
    assert!(fit["losses"].as_array().unwrap().len() > 1);
    let geo = &fit["phases"][0]["truth"];
    assert!(geo["mask_iou"].as_f64().unwrap() > 0.9, "{geo}");
    for pic in [
        "height_initial.png",
        "height_refined.png",
        "edge_points.png",
        "loss.svg",
        "holdout_front0_f3.png",
    ] {
        assert!(
            dir.path().join("fit.laminamat.report").join(pic).is_file(),
            "{pic} missing"
        );
    }
    // A rerun resumes: both phases come from the checkpoint, the result is the same.
    let err = ok(&fit_args);
    assert!(err.contains("resuming"), "{err}");
    let again = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(again.textures, m.textures);
    assert_eq!(again.height_mm, m.height_mm);
    // The result validates.
    ok(&["validate", &d("fit.laminamat")]);
}

#[test]
fn fit_refuses_bad_input_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir
        .path()
        .join("none.lamina")
        .to_string_lossy()
        .into_owned();
    let out_path = dir
        .path()
        .join("o.laminamat")
        .to_string_lossy()
        .into_owned();
    let out = lamina(&["fit", &missing, "--out", &out_path]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("none.lamina"), "{err}");
    let out = lamina(&[
        "fit",
        &missing,
        "--out",
        &out_path,
        "--iterations",
        "shape=3",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("phases are"), "{err}");
}
