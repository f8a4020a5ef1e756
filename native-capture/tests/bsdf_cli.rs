//! `lamina bsdf` end to end (cli.md): every query shape for both models and both
//! estimators, reproducibility for a seed, and one clear error line for bad input.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use serde_json::{json, Value};
use std::io::Write;
use std::process::{Command, Output, Stdio};

fn bsdf(query: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lamina"))
        .args(["bsdf", "--query", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(query.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

fn layered_params() -> Value {
    json!({ "albedo_front": [0.8,0.7,0.6], "thickness_front": [1.0,1.0,1.0],
            "albedo_back": [0.5,0.5,0.5], "thickness_back": [2.0,2.0,2.0],
            "g_front": 0.0, "g_back": 0.3, "roughness_front": 0.2,
            "roughness_back": 0.3, "ior": 1.45 })
}

fn basic_params() -> Value {
    json!({ "diffuse_front": [0.3,0.5,0.2], "diffuse_back": [0.4,0.6,0.3],
            "transmission": [0.2,0.3,0.1], "roughness_front": 0.3,
            "roughness_back": 0.5, "ior": 1.4 })
}

fn queries() -> Value {
    json!([ { "wi": [0.0, 0.6, 0.8], "wo": [0.3, 0.0, -0.95] },
            { "wi": [0.0, 0.6, 0.8], "wo": [0.3, 0.0, 0.95] },
            { "albedo_of": [0.0, 0.0, 1.0] },
            { "albedo_of": [0.2, 0.0, -1.0] } ])
}

fn ok(q: &Value) -> Value {
    let out = bsdf(&q.to_string());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn check_shapes(out: &Value, exact: bool) {
    let r = out["results"].as_array().unwrap();
    assert_eq!(r.len(), 4);
    for (i, res) in r.iter().enumerate() {
        let keys: &[&str] = if i < 2 {
            &["value", "stderr"]
        } else {
            &[
                "reflectance",
                "transmittance",
                "stderr_reflectance",
                "stderr_transmittance",
            ]
        };
        for k in keys {
            let v = res[k]
                .as_array()
                .unwrap_or_else(|| panic!("result {i} lacks {k}"));
            assert_eq!(v.len(), 3);
            for x in v {
                let x = x.as_f64().unwrap();
                assert!(x.is_finite() && x >= 0.0);
                if exact && k.starts_with("stderr") {
                    assert_eq!(x, 0.0);
                }
            }
        }
    }
    assert!(out["seconds"].as_f64().unwrap() >= 0.0);
}

#[test]
fn every_query_shape_for_both_models_and_estimators() {
    check_shapes(
        &ok(&json!({ "model": "basic", "params": basic_params(), "queries": queries() })),
        true,
    );
    for est in ["preintegrated", "naive"] {
        let q = json!({ "model": "layered", "params": layered_params(), "estimator": est,
                        "max_bounces": 32, "samples": 4000, "seed": 1, "queries": queries() });
        let out = ok(&q);
        check_shapes(&out, false);
        // Reproducible for a seed, different for another.
        let again = ok(&q);
        assert_eq!(out["results"], again["results"]);
        let mut other = q.clone();
        other["seed"] = json!(2);
        assert_ne!(out["results"], ok(&other)["results"]);
    }
}

#[test]
fn bad_input_is_one_line_and_a_failure() {
    let layered = |params: Value, queries: Value| {
        json!({ "model": "layered", "params": params, "samples": 10, "queries": queries })
            .to_string()
    };
    let mut bad_albedo = layered_params();
    bad_albedo["albedo_front"] = json!([1.0, 0.5, 0.5]);
    let mut bad_thickness = layered_params();
    bad_thickness["thickness_back"] = json!([-1.0, 1.0, 1.0]);
    let mut unknown = layered_params();
    unknown["albedo_middle"] = json!([0.5, 0.5, 0.5]);
    let cases = [
        ("{ not json", "malformed"),
        (
            &json!({ "model": "velvet", "params": {}, "queries": [] }).to_string()[..],
            "unknown model",
        ),
        (&layered(unknown, queries()), "albedo_middle"),
        (&layered(bad_albedo, queries()), "albedo_front"),
        (&layered(bad_thickness, queries()), "thickness_back"),
        (
            &layered(layered_params(), json!([{ "wi": [0,0,0], "wo": [0,0,1] }])),
            "non-zero",
        ),
        (
            &layered(layered_params(), json!([{ "wi": [0,0,1] }])),
            "either",
        ),
    ];
    for (input, needle) in cases {
        let out = bsdf(input);
        assert!(!out.status.success(), "accepted: {input}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "not one line: {err}");
        assert!(err.contains(needle), "{err:?} does not name {needle:?}");
        assert!(!err.contains("panicked"));
    }
}
