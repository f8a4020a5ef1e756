//! `lamina sensitivity` on small simulated bundles and their ground truths: a table per
//! loss, `sensitivity.json` with finite, positive sensitivities for every capture and
//! parameter, the figure, the layered model's Monte Carlo effort, and one line for bad
//! input.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{fails_with_one_line, ok, simulate_small_leaf};
use std::path::Path;

/// `dir/out/sensitivity.json`, after checking that it holds the three losses, each with a
/// row of `groups` finite, non-negative sensitivities per capture and imbalances ≥ 1.
fn sensitivities(dir: &Path, out: &str, groups: usize) -> serde_json::Value {
    let rec: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join(out).join("sensitivity.json")).unwrap())
            .unwrap();
    let captures = rec["captures"].as_array().unwrap().len();
    let losses = rec["losses"].as_array().unwrap();
    assert_eq!(losses.len(), 3);
    for l in losses {
        let values = l["values"].as_array().unwrap();
        assert_eq!(values.len(), captures);
        for row in values {
            let row = row.as_array().unwrap();
            assert_eq!(row.len(), groups);
            assert!(
                row.iter()
                    .all(|v| v.as_f64().is_some_and(|v| v.is_finite() && v >= 0.0)),
                "{row:?}"
            );
        }
        assert!(l["imbalance"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v.as_f64().unwrap() >= 1.0));
    }
    rec
}

#[test]
fn sensitivity_of_a_small_basic_bundle_under_the_three_losses() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    simulate_small_leaf(dir.path(), "basic", "1", "f3");
    let out = ok(&[
        "sensitivity",
        &d("leaf.lamina"),
        &d("truth.laminamat"),
        "--out",
        &d("sens"),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    for loss in ["l2", "tone_mapped", "variance_weighted"] {
        assert!(table.contains(&format!("loss {loss}")), "{table}");
    }
    // Three textures and three globals.
    let rec = sensitivities(dir.path(), "sens", 6);
    let captures = rec["captures"].as_array().unwrap();
    // The held-out light's captures never enter.
    assert!(!captures.is_empty());
    assert!(
        captures
            .iter()
            .all(|c| !c.as_str().unwrap().ends_with("_f3")),
        "{captures:?}"
    );
    let svg = std::fs::read_to_string(dir.path().join("sens/sensitivity.svg")).unwrap();
    assert!(
        svg.starts_with("<svg") && svg.contains("variance_weighted"),
        "figure"
    );

    // Bad input: one line naming the problem.
    fails_with_one_line(
        &[
            "sensitivity",
            &d("leaf.lamina"),
            &d("missing.laminamat"),
            "--out",
            &d("x"),
        ],
        "missing.laminamat",
    );
}

#[test]
fn sensitivity_of_a_small_layered_bundle_takes_its_monte_carlo_effort() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    simulate_small_leaf(dir.path(), "layered", "1", "f3");
    let run = |weight_samples: &str, out: &str| {
        ok(&[
            "sensitivity",
            &d("leaf.lamina"),
            &d("truth.laminamat"),
            "--out",
            &d(out),
            "--samples",
            "8",
            "--weight-samples",
            weight_samples,
            "--max-texels",
            "40",
        ]);
        // Four textures and five globals.
        sensitivities(dir.path(), out, 9)
    };
    let a = run("4", "a");
    let b = run("32", "b");
    // The flag reaches the variance-weighted loss's weights (the same seed otherwise: an
    // ignored flag would repeat the run to the bit).
    assert_eq!(a["losses"][2]["loss"], "variance_weighted");
    assert_ne!(a["losses"][2]["values"], b["losses"][2]["values"]);

    fails_with_one_line(
        &[
            "sensitivity",
            &d("leaf.lamina"),
            &d("truth.laminamat"),
            "--out",
            &d("x"),
            "--weight-samples",
            "1",
        ],
        "--weight-samples must be at least 2",
    );
}
