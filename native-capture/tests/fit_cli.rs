//! `lamina fit` end to end on a small simulated bundle: it writes a valid material with
//! its fit record (per-phase losses, held-out errors), pictures beside it, resumes from its
//! checkpoint, and refuses bad input with one line.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use lamina_core::bundle::io;
use std::path::Path;

mod common;

use common::{fails_with_one_line, ok, simulate_small_leaf};

/// `lamina fit` of `dir`'s small bundle (`simulate_small_leaf`) into `dir/fit.laminamat`
/// at 24 texels with 4-spp held-out renders, under `model` and `iterations`.
fn small_fit_args(dir: &Path, model: &str, iterations: &str) -> Vec<String> {
    let d = |name: &str| dir.join(name).to_string_lossy().into_owned();
    [
        "fit",
        &d("leaf.lamina"),
        "--out",
        &d("fit.laminamat"),
        "--model",
        model,
        "--resolution",
        "24",
        "--iterations",
        iterations,
        "--holdout-spp",
        "4",
    ]
    .map(String::from)
    .to_vec()
}

/// `lamina fit` with `args` (as [`small_fit_args`] gives them); its stderr.
fn fit_stderr(args: &[String]) -> String {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    String::from_utf8_lossy(&ok(&args).stderr).into_owned()
}

/// Whether a phase ran: a line of `err` starts with its report (`geometry:`, …).
fn ran(err: &str, phase: &str) -> bool {
    err.lines().any(|l| l.starts_with(&format!("{phase}:")))
}

/// The phases a fit record lists, in order.
fn phase_names(fit: &serde_json::Value) -> Vec<&str> {
    fit["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["phase"].as_str().unwrap())
        .collect()
}

#[test]
fn fit_a_small_basic_bundle_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    simulate_small_leaf(dir.path(), "basic", "4", "f3,b1");
    let mut owned = small_fit_args(dir.path(), "basic", "geometry=30,basic=15");
    owned.extend(["--truth".to_string(), d("truth.laminamat")]);
    fit_stderr(&owned);
    let m = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(m.model, lamina_core::material::ModelKind::Basic);
    let fit = &m.fit;
    assert_eq!(phase_names(fit), ["geometry", "basic"]);
    // Two held-out lights × four cameras.
    assert_eq!(fit["holdout"].as_array().unwrap().len(), 8);
    let rmse = fit["holdout_rmse"].as_f64().unwrap();
    assert!(rmse > 0.0 && rmse < 0.2, "held-out relative RMSE {rmse}");
    // The converged render's error leaves out the render's own noise; with `--truth`,
    // the truth's is recorded as the photos' floor.
    let converged = fit["holdout_rmse_converged"].as_f64().unwrap();
    assert!(
        converged > 0.0 && converged < rmse,
        "{converged} against {rmse}"
    );
    for h in fit["holdout"].as_array().unwrap() {
        let (a, b) = (
            h["relative_rmse"].as_f64().unwrap(),
            h["relative_rmse_converged"].as_f64().unwrap(),
        );
        assert!(b <= a, "{h}");
    }
    let floor = fit["truth_holdout"]["holdout_rmse_converged"]
        .as_f64()
        .unwrap();
    assert!(
        floor >= 0.0 && floor < converged,
        "truth {floor} against the fit's {converged}"
    );
    // The fit against the truth has neither the photos' noise nor the renders': its
    // square and the floor's add up to about the fit's converged square (the fit's error
    // and the photos' noise are independent), so it lies below the fit's converged error.
    let to_truth = fit["truth_holdout"]["fit_rmse_to_truth"].as_f64().unwrap();
    assert!(
        to_truth > 0.0 && to_truth < converged,
        "the fit against the truth {to_truth}, against the photos {converged}"
    );
    assert_eq!(fit["truth_holdout"]["holdout"].as_array().unwrap().len(), 8);
    assert!(fit["losses"].as_array().unwrap().len() > 1);
    // The textures against the truth: each one's error, its bias per channel and its
    // error without that bias.
    for name in ["diffuse_front", "diffuse_back", "transmission"] {
        let t = &fit["truth"];
        let e = t["texture_relative_rmse"][name].as_f64().unwrap();
        let s = t["texture_relative_rmse_scale_removed"][name]
            .as_f64()
            .unwrap();
        let bias = t["texture_channel_bias"][name].as_array().unwrap();
        assert!(e > 0.0 && e < 0.5 && s.is_finite(), "{t}");
        assert_eq!(bias.len(), 3, "{t}");
        assert!(bias.iter().all(|b| b.as_f64().unwrap().abs() < 0.5), "{t}");
    }
    let geo = &fit["phases"][0]["truth"];
    assert!(geo["mask_iou"].as_f64().unwrap() > 0.9, "{geo}");
    // The detail stage's rounds: each from the last kept shape, kept where it lowered
    // the profile loss, a second one only after a kept first that cut it by a quarter.
    let detail = &fit["phases"][0]["detail_stage"];
    let rounds = detail["rounds"].as_array().unwrap();
    assert!((1..=2).contains(&rounds.len()), "{detail}");
    let loss = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    for r in rounds {
        let kept = loss(r, "profile_loss_after") < loss(r, "profile_loss_before");
        assert_eq!(r["kept"].as_bool(), Some(kept), "{detail}");
    }
    if let [first, second] = rounds.as_slice() {
        assert_eq!(first["kept"].as_bool(), Some(true), "{detail}");
        assert!(
            loss(first, "profile_loss_after") <= 0.75 * loss(first, "profile_loss_before"),
            "{detail}"
        );
        assert_eq!(
            loss(second, "profile_loss_before"),
            loss(first, "profile_loss_after"),
            "{detail}"
        );
    }
    assert_eq!(
        detail["kept"].as_bool(),
        Some(rounds.iter().any(|r| r["kept"] == true)),
        "{detail}"
    );
    // The training residuals: one entry per training capture that saw the sheet (the 36
    // not held out), each with its kind and, with `--truth`, the truth's on the same
    // observations; the means per kind.
    let training = &fit["training"];
    let per = training["captures"].as_array().unwrap();
    assert!(per.len() > 30 && per.len() <= 36, "{training}");
    let kinds = [
        "front_reflection",
        "back_reflection",
        "transmission_from_front",
        "transmission_from_back",
    ];
    for c in per {
        assert!(kinds.contains(&c["kind"].as_str().unwrap()), "{c}");
        assert!(c["observations"].as_u64().unwrap() > 0, "{c}");
        let e = c["relative_rmse"].as_f64().unwrap();
        let t = c["truth_relative_rmse"].as_f64().unwrap();
        assert!((0.0..1.0).contains(&e) && (0.0..1.0).contains(&t), "{c}");
        assert!(c["light"] != "f3" && c["light"] != "b1", "{c}");
    }
    for k in kinds {
        let mean = training["by_kind"][k]["mean_relative_rmse"]
            .as_f64()
            .unwrap();
        assert!(mean.is_finite(), "{training}");
    }
    for pic in [
        "height_initial.png",
        "height_refined.png",
        "edge_points.png",
        "loss.svg",
        "training.svg",
        "holdout_front0_f3.png",
    ] {
        assert!(
            dir.path().join("fit.laminamat.report").join(pic).is_file(),
            "{pic} missing"
        );
    }
    // A rerun resumes: both phases come from the checkpoint, the result is the same.
    let err = fit_stderr(&owned);
    assert!(err.contains("resuming"), "{err}");
    let again = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(again.textures, m.textures);
    assert_eq!(again.height_mm, m.height_mm);
    // Its training residuals come from observations gathered anew: the same ones.
    assert_eq!(
        again.fit["training"]["captures"],
        fit["training"]["captures"]
    );
    // The result validates.
    ok(&["validate", &d("fit.laminamat")]);
}

#[test]
fn fit_a_small_bundle_through_the_layered_phase_records_its_start() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    simulate_small_leaf(dir.path(), "basic", "4", "f3");
    let owned = small_fit_args(dir.path(), "layered", "geometry=30,basic=15,layered=4");
    let err = fit_stderr(&owned);
    assert!(err.contains("(chosen)"), "{err}");
    let m = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(m.model, lamina_core::material::ModelKind::Layered);
    assert_eq!(phase_names(&m.fit), ["geometry", "basic", "layered"]);
    let phases = m.fit["phases"].as_array().unwrap();
    // The start: the basic fit's globals and the geometry phase's coarse ones, each
    // scored; the lower score is the one chosen.
    let start = &phases[2]["start"];
    let cands = start["candidates"].as_array().unwrap();
    assert_eq!(cands.len(), 2, "{start}");
    assert_eq!(cands[0]["globals"], phases[1]["globals"], "{start}");
    assert_eq!(cands[1]["globals"], phases[0]["coarse_globals"], "{start}");
    let e: Vec<f64> = cands
        .iter()
        .map(|c| c["relative_error"].as_f64().unwrap())
        .collect();
    assert!(e.iter().all(|x| x.is_finite() && *x > 0.0), "{start}");
    let best = if e[1] < e[0] { 1 } else { 0 };
    assert_eq!(start["chosen"].as_u64(), Some(best), "{start}");
    // The layered fit's training residuals (no truth given: none of the truth's).
    let per = m.fit["training"]["captures"].as_array().unwrap();
    assert!(per.len() > 30, "{}", m.fit["training"]);
    assert!(per
        .iter()
        .all(|c| c["relative_rmse"].as_f64().is_some() && c.get("truth_relative_rmse").is_none()));
    // A rerun resumes the layered state and keeps the record of its start.
    let err = fit_stderr(&owned);
    assert!(err.contains("layered: resuming"), "{err}");
    let again = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(again.fit["phases"][2]["start"], *start);
    assert_eq!(again.textures, m.textures);
    // Other layered settings redo the layered phase alone: the geometry and the basic
    // model come from the checkpoint.
    let err = fit_stderr(&small_fit_args(
        dir.path(),
        "layered",
        "geometry=30,basic=15,layered=6",
    ));
    assert!(err.contains("layered settings changed"), "{err}");
    assert!(!ran(&err, "geometry") && !ran(&err, "basic"), "{err}");
    assert!(
        err.contains("(chosen)") && !err.contains("layered: resuming"),
        "{err}"
    );
    let six = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(phase_names(&six.fit), ["geometry", "basic", "layered"]);
    let phases = six.fit["phases"].as_array().unwrap();
    assert_eq!(phases[2]["iterations"].as_u64(), Some(6));
    assert_eq!(phases[2]["losses"].as_array().unwrap().len(), 6);
    assert_eq!(phases[1], m.fit["phases"][1]);
    // Other basic settings redo the basic and the layered phases, not the geometry.
    let err = fit_stderr(&small_fit_args(
        dir.path(),
        "layered",
        "geometry=30,basic=16,layered=6",
    ));
    assert!(err.contains("basic settings changed"), "{err}");
    assert!(
        !ran(&err, "geometry") && ran(&err, "basic") && ran(&err, "layered"),
        "{err}"
    );
    let redone = io::read_material_path(&dir.path().join("fit.laminamat")).unwrap();
    assert_eq!(redone.fit["phases"][1]["iterations"].as_u64(), Some(16));
    assert_eq!(redone.fit["phases"][0], m.fit["phases"][0]);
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
    fails_with_one_line(&["fit", &missing, "--out", &out_path], "none.lamina");
    fails_with_one_line(
        &[
            "fit",
            &missing,
            "--out",
            &out_path,
            "--iterations",
            "shape=3",
        ],
        "phases are",
    );
}
