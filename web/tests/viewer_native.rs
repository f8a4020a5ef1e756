//! The viewer's renderer off-screen on the first Vulkan adapter (llvmpipe in CI): the
//! mesh appears where the mask is, channel views show the textures, and the layered
//! view's progressive Monte Carlo converges.

#![allow(clippy::expect_used)]

mod common;

use lamina_core::bundle::ObjectPlane;
use lamina_core::image::{FloatImage, GrayImage, RgbImage};
use lamina_core::material::{Material, ModelKind};
use lamina_web::viewer::{Renderer, View};
use std::collections::BTreeMap;

/// A 64×64 layered disc of radius 40 mm over a 100 mm square, gently domed.
fn disc() -> Material {
    let (w, h) = (64, 64);
    let mut textures = BTreeMap::new();
    let fill = |v: [f32; 3]| {
        let mut t = RgbImage::new(w, h);
        t.data.iter_mut().for_each(|c| *c = v);
        t
    };
    textures.insert("albedo_front".into(), fill([0.6, 0.9, 0.3]));
    textures.insert("albedo_back".into(), fill([0.7, 0.9, 0.4]));
    textures.insert("thickness_front".into(), fill([1.0, 0.8, 1.5]));
    textures.insert("thickness_back".into(), fill([1.0, 0.8, 1.5]));
    let mut mask = GrayImage::new(w, h);
    let mut height_mm = FloatImage::new(w, h);
    for j in 0..h {
        for i in 0..w {
            let x = (i as f32 + 0.5) / w as f32 * 100.0 - 50.0;
            let y = 50.0 - (j as f32 + 0.5) / h as f32 * 100.0;
            let r2 = x * x + y * y;
            mask.set(i, j, if r2 < 1600.0 { 255 } else { 0 });
            height_mm.set(i, j, 3.0 * (1.0 - r2 / 2500.0).max(0.0));
        }
    }
    let globals = [
        ("roughness_front", 0.3),
        ("roughness_back", 0.4),
        ("g_front", 0.3),
        ("g_back", 0.5),
        ("ior", 1.45),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    Material {
        model: ModelKind::Layered,
        object_plane: ObjectPlane {
            min: [-50.0, -50.0],
            max: [50.0, 50.0],
        },
        width: w,
        height: h,
        globals,
        textures,
        height_mm,
        mask,
        fit: serde_json::Value::Null,
        extra: Default::default(),
    }
}

fn read(r: &mut Renderer) -> Vec<u8> {
    pollster::block_on(r.read_rgba()).expect("readback")
}

fn pixel(img: &[u8], w: u32, x: u32, y: u32) -> [u8; 3] {
    let k = ((y * w + x) * 4) as usize;
    [img[k], img[k + 1], img[k + 2]]
}

/// Mean absolute difference of two RGBA8 images over RGB.
fn mad(a: &[u8], b: &[u8]) -> f64 {
    let s: u64 = a
        .iter()
        .zip(b)
        .enumerate()
        .filter(|(k, _)| k % 4 != 3)
        .map(|(_, (x, y))| u64::from(x.abs_diff(*y)))
        .sum();
    s as f64 / (a.len() as f64 * 0.75)
}

#[test]
fn layered_view_shows_the_disc_and_converges() {
    let gpu = common::gpu();
    let (w, h) = (96, 72);
    let mut r = Renderer::new(gpu.device.clone(), gpu.queue.clone(), w, h);
    let m = disc();
    r.set_material(&m).expect("upload");
    let first = read(&mut r);
    // The centre is lit, the corner is background.
    let c = pixel(&first, w, w / 2, h / 2);
    let bg = pixel(&first, w, 1, 1);
    assert!(
        c.iter().map(|&v| u32::from(v)).sum::<u32>() > 60,
        "centre {c:?}"
    );
    assert!(bg.iter().all(|&v| v < 60), "background {bg:?}");
    // Convergence: frames 2 → 3 differ more than frames 64 → 65.
    let second = read(&mut r);
    let early = mad(&first, &second);
    for _ in 0..60 {
        let _ = read(&mut r);
    }
    let a = read(&mut r);
    let b = read(&mut r);
    let late = mad(&a, &b);
    eprintln!("early {early:.3}, late {late:.3}, samples {}", r.samples());
    assert!(r.samples() >= 64);
    assert!(late < 0.5 * early, "early {early}, late {late}");

    // Moving the light restarts accumulation.
    r.state.light_azimuth_deg += 90.0;
    let _ = read(&mut r);
    assert_eq!(r.samples(), 1);

    // Channel view: the front albedo texture, raw, sRGB-encoded.
    r.state.view = View::Texture(0);
    let img = read(&mut r);
    let c = pixel(&img, w, w / 2, h / 2);
    let enc = |x: f32| (255.0 * (1.055 * x.powf(1.0 / 2.4) - 0.055)).round();
    let want = [enc(0.6), enc(0.9), enc(0.3)];
    for k in 0..3 {
        assert!(
            (f32::from(c[k]) - want[k]).abs() <= 2.0,
            "{c:?} vs {want:?}"
        );
    }
    // Picking the centre pixel finds the centre texel.
    let (i, j) = r.pick(&m, w as f32 / 2.0, h as f32 / 2.0).expect("a texel");
    assert!(i.abs_diff(32) <= 1 && j.abs_diff(32) <= 1, "{i} {j}");
}
