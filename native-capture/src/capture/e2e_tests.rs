//! End-to-end tests without hardware: Aravis's own fake cameras and a simulated LED
//! controller on a pseudo-terminal, through the real capture sequence and processing;
//! and the calibration commands on synthetic captures.

#![allow(clippy::needless_range_loop)]

use super::aravis_cam::AravisProvider;
use super::develop::tests::check_bundle_consistency;
use super::develop::{develop_bundle, DevelopOptions};
use super::leds::sim::{Behavior, SimController};
use super::rig::Rig;
use super::sequence::run_capture;
use super::sequence::tests::leds_for;
use super::store::{self, tempdir, Disk, FrameMeta, SeriesMeta};
use indicatif::ProgressBar;
use lamina_core::image::RgbImage;
use lamina_core::raw::{pgm, CfaPattern, RawMosaic};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

/// The rig of `rig::tests::test_rig_json` with two Aravis fake cameras (512 × 512) and
/// exposures the fake camera's pattern needs: it saturates above ~1 ms.
fn fake_rig(tag: &str) -> Rig {
    let json = super::rig::tests::test_rig_json(
        512,
        512,
        "sim",
        [&format!("fake:{tag}0"), &format!("fake:{tag}1")],
    )
    .replace(r#""start_us": 64000"#, r#""start_us": 20000"#);
    Rig::from_manifest(serde_json::from_str(&json).unwrap(), "rig.json").unwrap()
}

#[test]
fn fake_cameras_and_simulated_leds_capture_then_process() {
    let _g = super::aravis_cam::tests::aravis_lock();
    let sim = SimController::spawn(4, Behavior::Normal, Arc::new(Mutex::new(None))).unwrap();
    let leds = leds_for(&sim);
    let dir = tempdir("e2e-fake");
    let rig = fake_rig("E2E");
    let s = run_capture(
        &rig,
        &dir,
        &mut AravisProvider,
        &leds,
        &Disk,
        &AtomicBool::new(false),
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!((s.captured, s.skipped), (6, 0));
    assert_eq!(sim.lit_now(), None);
    for pair in ["front0_f0", "back0_b0"] {
        let meta = store::read_series(&dir, pair).unwrap().unwrap();
        assert_eq!(meta.pixel_format, "BayerBG8"); // the fake camera's deepest Bayer format
        assert!(meta.frames.len() >= 2, "{pair}: {:?}", meta.frames);
        assert!(meta.device.serial.starts_with("E2E"));
        // Halving from 20 ms.
        assert!((meta.frames[1].requested_exposure_us - 10_000.0).abs() < 1e-6);
    }
    let bundle = develop_bundle(
        &rig,
        &dir,
        &DevelopOptions::default(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    check_bundle_consistency(&bundle);
    assert_eq!(bundle.images.len(), 6);
    assert!(bundle.images[0].data.iter().flatten().any(|&v| v > 0.0));
    // Resume: nothing left to do, and no light switched on.
    let n = sim.requests().len();
    let s = run_capture(
        &rig,
        &dir,
        &mut AravisProvider,
        &leds,
        &Disk,
        &AtomicBool::new(false),
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(s.skipped, 6);
    assert!(!sim.requests()[n..].iter().any(|r| r.starts_with("ON")));
}

/// Writes a one-exposure series of a camera-RGB image as a 12-bit RGGB mosaic.
pub fn write_synthetic_series(dir: &Path, pair: &str, img: &RgbImage, exposure_us: f64) {
    let t = exposure_us * 1e-6;
    let data: Vec<u16> = (0..img.width * img.height)
        .map(|i| {
            let c = CfaPattern::Rggb.color_at(i % img.width, i / img.width);
            (img.data[i][c] as f64 * t).round().clamp(0.0, 4095.0) as u16
        })
        .collect();
    let m = RawMosaic::new(img.width, img.height, CfaPattern::Rggb, 12, data).unwrap();
    let file = store::frame_file(0, exposure_us);
    store::write_atomic(
        &store::series_dir(dir, pair).join(&file),
        &pgm::encode_pgm(&m),
    )
    .unwrap();
    let meta = SeriesMeta {
        camera: String::new(),
        light: String::new(),
        led_channel: None,
        device: Default::default(),
        pixel_format: "BayerRG12p".into(),
        pattern: CfaPattern::Rggb,
        bits: 12,
        width: img.width,
        height: img.height,
        saturation_dn: 3890.0,
        frames: vec![FrameMeta {
            file,
            exposure_us,
            requested_exposure_us: exposure_us,
            saturated_pixels: 0,
            max_dn: m.data.iter().copied().max().unwrap_or(0),
            timestamp_ns: 0,
        }],
        stop_reason: "unsaturated".into(),
        captured_at: store::now_rfc3339(),
    };
    store::write_atomic(
        &store::series_json(dir, pair),
        &serde_json::to_vec_pretty(&meta).unwrap(),
    )
    .unwrap();
}

#[test]
fn calibrate_color_recovers_the_camera_matrix_from_a_chart_capture() {
    use lamina_core::color::{colorchecker24_linear, Homography};
    let dir = tempdir("calib-color");
    let json = super::rig::tests::test_rig_json(96, 64, "sim", ["a", "b"]);
    let rig_path = dir.join("rig.json");
    std::fs::write(&rig_path, &json).unwrap();
    // The chart seen by a camera with cross-talk M⁻¹ and sensitivities (0.5, 1, 0.8).
    let m_true = [[1.6, -0.45, -0.15], [-0.25, 1.45, -0.2], [0.05, -0.55, 1.5]];
    let inv = {
        // Inverse by Cramer's rule.
        let m = m_true;
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        let mut inv = [[0.0f64; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                let (r1, r2) = ((c + 1) % 3, (c + 2) % 3);
                let (c1, c2) = ((r + 1) % 3, (r + 2) % 3);
                inv[r][c] = (m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]) / det;
            }
        }
        inv
    };
    let sens = [0.5, 1.0, 0.8];
    let mut reference = colorchecker24_linear();
    for i in 19..24 {
        let g = reference[i][1];
        reference[i] = [g; 3];
    }
    let corners = [[8.0, 6.0], [88.0, 6.0], [88.0, 58.0], [8.0, 58.0]];
    let _ = Homography::unit_square_to(corners).unwrap();
    let mut img = RgbImage::new(96, 64);
    for y in 0..64 {
        for x in 0..96 {
            let (u, v) = ((x as f64 - 8.0) / 80.0, (y as f64 - 6.0) / 52.0);
            let srgb = if (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) {
                reference[(v * 4.0) as usize * 6 + (u * 6.0) as usize]
            } else {
                [0.05; 3]
            };
            let cam: Vec<f32> = (0..3)
                .map(|r| {
                    (sens[r]
                        * (inv[r][0] * srgb[0] + inv[r][1] * srgb[1] + inv[r][2] * srgb[2])
                        * 40_000.0) as f32
                })
                .collect();
            img.set(x, y, [cam[0], cam[1], cam[2]]);
        }
    }
    let cap = dir.join("chart.capture");
    write_synthetic_series(&cap, "front0_f0", &img, 100_000.0);
    crate::cmd::calibrate::run(crate::cmd::calibrate::Args {
        what: crate::cmd::calibrate::What::Color(crate::cmd::calibrate::ColorArgs {
            rig: rig_path.clone(),
            capture: cap,
            camera: "front0".into(),
            light: "f0".into(),
            corners: "8,6 88,6 88,58 8,58".into(),
            fraction: 0.5,
            reference: None,
        }),
    })
    .unwrap();
    let rig = Rig::load(&rig_path).unwrap();
    let cc = rig.cameras[0].color;
    // 12-bit quantisation and demosaicing at patch borders limit the accuracy.
    for r in 0..3 {
        assert!(
            (cc.white_balance[r] - sens[1] / sens[r]).abs() < 0.02,
            "{cc:?}"
        );
        for c in 0..3 {
            assert!(
                (cc.camera_to_srgb[r][c] - m_true[r][c]).abs() < 0.05,
                "{cc:?}"
            );
        }
    }
    // Everything else in the rig survived the rewrite.
    assert_eq!(rig.lights[2].led_channel, Some(3));
    assert_eq!(rig.cameras[0].device.as_deref(), Some("a"));
}

#[test]
fn calibrate_gray_gives_scale_factors_that_make_radiance_per_unit_source() {
    use lamina_core::calib::{gray_card_radiance, pixel_ray, GrayCard};
    let dir = tempdir("calib-gray");
    // front0 looks down at the plane z = 0 from +z, back0 up from −z. Light f1 is moved
    // to a grazing position so that a tilted card can be lit by it and seen by back0:
    // that session links the two sides (paper Sec. 5.1: "a gray card was photographed
    // in several orientations so that it was seen by each camera and illuminated by
    // each source").
    let json = super::rig::tests::test_rig_json(48, 40, "sim", ["a", "b"]).replace(
        r#""position": [80.0, 0.0, 200.0],
      "axis": [-0.37, 0.0, -0.93]"#,
        r#""position": [0.0, 200.0, 20.0],
      "axis": [0.0, -0.995, -0.0995]"#,
    );
    assert!(json.contains("[0.0, 200.0, 20.0]"));
    let rig_path = dir.join("rig.json");
    std::fs::write(&rig_path, &json).unwrap();
    let rig = Rig::load(&rig_path).unwrap();
    let sens_cam = [[2.0, 3.0, 4.0], [0.5, 0.6, 0.7]];
    let sens_light = [[1.0, 1.2, 1.4], [3.0, 3.0, 3.0], [0.8, 0.9, 1.0]];
    let card_front = GrayCard {
        center: [0.0, 0.0, 0.0],
        normal: [0.0, 0.0, 1.0],
        u_axis: [1.0, 0.0, 0.0],
        size_mm: [200.0, 200.0],
        albedo: 0.18,
    };
    let card_back = GrayCard {
        normal: [0.0, 0.0, -1.0],
        ..card_front.clone()
    };
    // Tilted towards +y and −z: seen by back0, lit by b0 and by the grazing f1.
    let tilted = GrayCard {
        center: [0.0, 0.0, 0.0],
        normal: [0.0, 0.8, -0.6],
        u_axis: [1.0, 0.0, 0.0],
        size_mm: [200.0, 200.0],
        albedo: 0.18,
    };
    let sessions = [
        ("s_front", &card_front),
        ("s_back", &card_back),
        ("s_tilt", &tilted),
    ];
    let mut card_json = Vec::new();
    for (name, card) in sessions {
        let cap = dir.join(name);
        for (ci, cam) in rig.manifest.cameras.iter().enumerate() {
            for (li, light) in rig.manifest.lights.iter().enumerate() {
                let mut img = RgbImage::new(48, 40);
                let mut lit = 0;
                for y in 0..40 {
                    for x in 0..48 {
                        let (o, d) = pixel_ray(cam, x as f64, y as f64);
                        let n = card.normal;
                        let denom = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
                        if denom >= 0.0 {
                            continue;
                        }
                        let s = -(o[0] * n[0] + o[1] * n[1] + o[2] * n[2]) / denom;
                        let p = [o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2]];
                        let l = gray_card_radiance(card, light, p);
                        if l > 0.0 {
                            lit += 1;
                        }
                        // What the camera records: radiance × light × camera sensitivity,
                        // then undone by the rig's colour correction (identity for back0,
                        // a real one for front0), so express it in camera RGB.
                        let srgb: Vec<f64> = (0..3)
                            .map(|k| l * sens_cam[ci][k] * sens_light[li][k])
                            .collect();
                        let cc = rig.cameras[ci].color;
                        let cam_rgb = invert_color(&cc, [srgb[0], srgb[1], srgb[2]]);
                        img.set(x, y, cam_rgb.map(|v| (v * 1e8) as f32));
                    }
                }
                if lit > 400 {
                    write_synthetic_series(&cap, &format!("{}_{}", cam.id, light.id), &img, 1e6);
                }
            }
        }
        card_json.push(serde_json::json!({
            "capture": name, "center": card.center, "normal": card.normal, "u_axis": card.u_axis
        }));
    }
    let card_path = dir.join("card.json");
    std::fs::write(
        &card_path,
        serde_json::to_vec(&serde_json::json!({
            "albedo": 0.18, "size_mm": [200.0, 200.0], "sessions": card_json
        }))
        .unwrap(),
    )
    .unwrap();
    crate::cmd::calibrate::run(crate::cmd::calibrate::Args {
        what: crate::cmd::calibrate::What::Gray(crate::cmd::calibrate::GrayArgs {
            rig: rig_path.clone(),
            card: card_path,
            margin_mm: 2.0,
            min_pixels: 400,
        }),
    })
    .unwrap();
    let rig = Rig::load(&rig_path).unwrap();
    for ci in 0..2 {
        for li in 0..3 {
            for k in 0..3 {
                // image (∝ 1e8 · sens) × camera factor × light factor = radiance per unit.
                let prod = rig.cameras[ci].radiance_scale[k]
                    * rig.lights[li].radiance_scale[k]
                    * 1e8
                    * sens_cam[ci][k]
                    * sens_light[li][k];
                assert!((prod - 1.0).abs() < 0.02, "c{ci} l{li} k{k}: {prod}");
            }
        }
    }
}

/// Camera RGB that the colour correction maps to `srgb` (inverse of M · (wb ⊙ ·)).
fn invert_color(cc: &lamina_core::color::ColorCorrection, srgb: [f64; 3]) -> [f64; 3] {
    let m = cc.camera_to_srgb;
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let mut inv = [[0.0f64; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            let (r1, r2) = ((c + 1) % 3, (c + 2) % 3);
            let (c1, c2) = ((r + 1) % 3, (r + 2) % 3);
            inv[r][c] = (m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]) / det;
        }
    }
    [0, 1, 2].map(|r| {
        (inv[r][0] * srgb[0] + inv[r][1] * srgb[1] + inv[r][2] * srgb[2]) / cc.white_balance[r]
    })
}

#[test]
fn mask_command_segments_a_backlit_leaf() {
    let dir = tempdir("mask-cmd");
    let cap = dir.join("leaf.capture");
    let json = super::rig::tests::test_rig_json(64, 48, "sim", ["a", "b"]);
    std::fs::create_dir_all(&cap).unwrap();
    std::fs::write(cap.join("rig.json"), &json).unwrap();
    // front0 sees the leaf dark against back light b0; back0 against front light f0.
    let inside = |x: usize, y: usize| {
        (x as f64 - 30.0).powi(2) + (y as f64 - 24.0).powi(2) < 15.0f64.powi(2)
    };
    for (pair, bright) in [("front0_b0", 3000.0f32), ("back0_f0", 2000.0)] {
        let mut img = RgbImage::new(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                let v = if inside(x, y) { bright / 100.0 } else { bright };
                img.set(x, y, [v; 3]);
            }
        }
        write_synthetic_series(&cap, pair, &img, 1e6);
    }
    crate::cmd::mask::run(crate::cmd::mask::Args {
        input: cap.clone(),
        lights: vec!["b0".into(), "f0".into()],
        cameras: vec![],
        threshold: None,
        bright_object: false,
        open: 1,
        close: 1,
        min_area: 16,
    })
    .unwrap();
    for cam in ["front0", "back0"] {
        let m = super::develop::read_mask(&cap, cam).unwrap().unwrap();
        assert_eq!((m.width, m.height), (64, 48));
        let wrong = (0..48)
            .flat_map(|y| (0..64).map(move |x| (x, y)))
            .filter(|&(x, y)| m.is_set(x, y) != inside(x, y))
            .count();
        assert!(wrong < 30, "{cam}: {wrong} wrong pixels");
    }
    // A light on the camera's own side is no back light.
    let err = crate::cmd::mask::run(crate::cmd::mask::Args {
        input: cap,
        lights: vec!["f0".into()],
        cameras: vec!["front0".into()],
        threshold: None,
        bright_object: false,
        open: 1,
        close: 1,
        min_area: 16,
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("behind the object"), "{err}");
}
