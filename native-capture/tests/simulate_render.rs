//! `lamina simulate`, `validate` and `render` together: a simulated bundle is valid,
//! loads back bit-identically, and rendering one of its captures again with `lamina
//! render` matches it within Monte Carlo error.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use lamina_core::bundle::io;
use lamina_core::imageio;
use std::path::Path;
use std::process::Command;

fn lamina(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_lamina"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "lamina {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn read_exr(p: &Path) -> Vec<[f32; 3]> {
    imageio::decode_exr_rgb(&std::fs::read(p).unwrap())
        .unwrap()
        .data
}

#[test]
fn simulate_validate_reload_and_render_again() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_string_lossy().into_owned();
    // Small and quick: 96×80 cameras, a 48-texel leaf, layered, 16 samples per pixel.
    let common = [
        "--material",
        "example:leaf",
        "--rig",
        "paper",
        "--resolution",
        "96x80",
        "--texture-resolution",
        "48",
        "--spp",
        "16",
        "--holdout",
        "f2,b1",
    ];
    let zip = d("leaf.lamina");
    let folder = d("leaf_folder");
    lamina(
        &[
            &[
                "simulate",
                "--out",
                &zip,
                "--truth",
                &d("truth.laminamat"),
                "--contact-sheet",
                &d("sheet.png"),
            ][..],
            &common[..],
        ]
        .concat(),
    );
    lamina(&[&["simulate", "--out", &folder][..], &common[..]].concat());
    for p in [&zip, &folder, &d("truth.laminamat")] {
        assert!(lamina(&["validate", p]).starts_with("ok:"));
    }
    assert!(std::fs::metadata(d("sheet.png")).unwrap().len() > 1000);

    // The zip and the folder hold the same bundle, and a write/read round trip is exact.
    let a = io::read_bundle_path(Path::new(&zip)).unwrap();
    let b = io::read_bundle_path(Path::new(&folder)).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.manifest.captures.len(), 44);
    assert_eq!(a.manifest.captures.iter().filter(|c| c.holdout).count(), 8);
    let again = d("again.lamina");
    io::write_bundle_path(&a, Path::new(&again)).unwrap();
    assert_eq!(io::read_bundle_path(Path::new(&again)).unwrap(), a);

    // Render front0 under f0 (reflection) and back0 under f0 (transmission) again with
    // other seeds. If render and simulate are the same process, sim − r has the same
    // spread as the difference of two renders, r₁ − r₂ (both of independent Monte Carlo
    // estimates with equal sample counts), and no mean offset.
    for (cam, light) in [("front0", "f0"), ("back0", "f0")] {
        let idx = a
            .manifest
            .captures
            .iter()
            .position(|c| c.camera == cam && c.light == light)
            .unwrap();
        let sim = &a.images[idx].data;
        let r1 = d(&format!("{cam}_r1.exr"));
        let r2 = d(&format!("{cam}_r2.exr"));
        let base = [
            "render",
            "--material",
            &d("truth.laminamat"),
            "--bundle",
            &zip,
            "--camera",
            cam,
            "--light",
            light,
            "--spp",
            "16",
        ];
        lamina(&[&base[..], &["--out", &r1, "--seed", "11"][..]].concat());
        lamina(&[&base[..], &["--out", &r2, "--seed", "12"][..]].concat());
        let (r1, r2) = (read_exr(Path::new(&r1)), read_exr(Path::new(&r2)));
        let (mut d_sim, mut d_ren, mut mean, mut n) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for ((s, x), y) in sim.iter().zip(&r1).zip(&r2) {
            for c in 0..3 {
                let (s, x, y) = (f64::from(s[c]), f64::from(x[c]), f64::from(y[c]));
                if s > 0.0 || x > 0.0 {
                    d_sim += (s - x).powi(2);
                    d_ren += (x - y).powi(2);
                    mean += s - x;
                    n += 1.0;
                }
            }
        }
        assert!(n > 2000.0, "{cam}: only {n} object samples");
        // Ratio of two mean squares from ~n pixels each: relative error ≈ sqrt(2/n)·√2
        // (pixel noise is not Gaussian; 6 of those still leaves room only for chance).
        let ratio = d_sim / d_ren;
        let tol = 6.0 * (4.0 / n).sqrt();
        assert!(
            (ratio - 1.0).abs() < tol,
            "{cam}/{light}: mean square sim−render {d_sim} vs render−render {d_ren}"
        );
        // No offset: the mean of sim − r is within 5 standard errors of 0 (its per-sample
        // variance is that of r₁ − r₂, d_ren / n).
        let se_mean = (d_ren / n).sqrt() / n.sqrt();
        assert!(
            (mean / n).abs() < 5.0 * se_mean,
            "{cam}/{light}: mean offset {} vs standard error {se_mean}",
            mean / n
        );
    }
}
