//! Writes one capture of a bundle (its photo and its camera's mask) and an EXR made by
//! `lamina render` for the same camera and light as raw little-endian data, so the
//! end-to-end test (www/e2e/) can check the page's compare mode against `lamina render`
//! without an EXR reader in node. Decoding goes through `lamina-core`, the same code the
//! page runs, natively.
//!
//! `cargo run -p lamina-web --example capture_ref -- <bundle> <camera> <light> <render.exr> <spp> <seed> <out.bin>`
//!
//! `spp` and `seed` are those given to `lamina render`, recorded for the test. The output:
//! one line of JSON (`{"width", "height", "camera", "light", "spp", "seed"}`) ending in
//! `\n`, then the photo (`f32` RGB, row-major, `width × height × 3`), the render (the same
//! layout) and the mask (`u8`, `width × height`, 255 = object).

use lamina_core::bundle::io;
use lamina_core::image::RgbImage;
use std::path::Path;

fn floats(img: &RgbImage, out: &mut Vec<u8>) {
    for px in &img.data {
        for v in px {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [bundle_path, camera, light, exr_path, spp, seed, out_path] = args.as_slice() else {
        return Err(
            "usage: capture_ref <bundle> <camera> <light> <render.exr> <spp> <seed> <out.bin>"
                .into(),
        );
    };
    let num = |s: &str| s.parse::<u64>().map_err(|e| format!("{s:?}: {e}"));
    let (spp, seed) = (num(spp)?, num(seed)?);
    let bundle = io::native::read_bundle_path(Path::new(bundle_path))
        .map_err(|e| format!("{bundle_path}: {e}"))?;
    let index = bundle
        .manifest
        .captures
        .iter()
        .position(|c| &c.camera == camera && &c.light == light)
        .ok_or_else(|| {
            format!("{bundle_path}: no capture of camera {camera:?} under light {light:?}")
        })?;
    let photo = bundle
        .images
        .get(index)
        .ok_or_else(|| format!("{bundle_path}: capture {index} has no image"))?;
    let mask = bundle
        .masks
        .get(camera)
        .ok_or_else(|| format!("{bundle_path}: no mask for camera {camera:?}"))?;
    let exr = std::fs::read(exr_path).map_err(|e| format!("{exr_path}: {e}"))?;
    let render =
        lamina_core::imageio::decode_exr_rgb(&exr).map_err(|e| format!("{exr_path}: {e}"))?;
    let (w, h) = (photo.width, photo.height);
    if (render.width, render.height) != (w, h) || (mask.width, mask.height) != (w, h) {
        return Err(format!(
            "sizes differ: photo {w}×{h}, render {}×{}, mask {}×{}",
            render.width, render.height, mask.width, mask.height
        ));
    }
    let header = serde_json::json!({
        "width": w, "height": h, "camera": camera, "light": light, "spp": spp, "seed": seed,
    });
    let mut out = format!("{header}\n").into_bytes();
    floats(photo, &mut out);
    floats(&render, &mut out);
    out.extend_from_slice(&mask.data);
    io::native::write_file_atomic(Path::new(out_path), &out).map_err(|e| format!("{out_path}: {e}"))
}
