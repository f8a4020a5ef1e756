//! What the `lamina` command-line tests share: running the binary, its success and
//! one-line failures, and a small simulated leaf bundle.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs `lamina args`.
pub fn lamina(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lamina"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs `lamina args`, which must succeed (its stderr is the failure message).
pub fn ok(args: &[&str]) -> Output {
    let out = lamina(args);
    assert!(
        out.status.success(),
        "lamina {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `lamina args`, which must fail with exactly one non-empty line on stderr that
/// contains `expect`; returns that line.
pub fn fails_with_one_line(args: &[&str], expect: &str) -> String {
    let out = lamina(args);
    assert!(!out.status.success(), "lamina {args:?} succeeded");
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "lamina {args:?}: {err}");
    assert!(lines[0].contains(expect), "lamina {args:?}: {err}");
    lines[0].to_string()
}

/// `lamina simulate` of `example:leaf` (`model` `basic` or `layered`, paper rig at
/// 204×170, 24 texels) at `spp` samples per pixel with `holdout` held out, into `dir`:
/// `leaf.lamina` and its truth `truth.laminamat`.
pub fn simulate_small_leaf(dir: &Path, model: &str, spp: &str, holdout: &str) {
    let d = |name: &str| dir.join(name).to_string_lossy().into_owned();
    ok(&[
        "simulate",
        "--material",
        "example:leaf",
        "--model",
        model,
        "--rig",
        "paper",
        "--resolution",
        "204x170",
        "--texture-resolution",
        "24",
        "--spp",
        spp,
        "--holdout",
        holdout,
        "--out",
        &d("leaf.lamina"),
        "--truth",
        &d("truth.laminamat"),
    ]);
}
