//! Compare mode: one capture of a bundle (its photo) against `lamina-core`'s render of the
//! same camera and light with a material, and a false-colour map of their difference.
//!
//! Platform independent (the page calls it through `app.rs`; native tests call it
//! directly). The render is `lamina_core::render::Scene::render_camera`, the same code as
//! `lamina render` and `lamina simulate`, so in wasm it runs single-threaded: large cameras
//! are rendered at a reduced resolution (an integer factor `k`, the photo box-averaged over
//! `k × k` blocks to match), which the page states.
//!
//! The error measure is the relative RMSE over the object's pixels (the bundle's mask of
//! that camera, or the render's own mask where the bundle has none), in linear HDR units:
//! `sqrt(mean((render − photo)²)) / sqrt(mean(photo²))`, averaged over pixels and the three
//! channels. It does not depend on exposure or tone mapping.

use lamina_core::bundle::{Bundle, CameraSpec};
use lamina_core::image::{GrayImage, RgbImage};
use lamina_core::material::Material;
use lamina_core::render::{RenderOptions, Scene};
use std::sync::atomic::{AtomicBool, AtomicUsize};

/// Display curve applied to the photo and the render (the viewer's choices).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Curve {
    Clamp,
    Reinhard,
    Aces,
}

/// The result of one comparison; images are RGBA8, `width × height`, row-major.
#[derive(Clone, Debug)]
pub struct Comparison {
    pub width: usize,
    pub height: usize,
    /// The reduction factor of the camera's resolution (1 = full).
    pub scale: usize,
    pub rmse: f64,
    /// Object pixels the RMSE is taken over.
    pub pixels: usize,
    /// Linear photo and render at the compared resolution (tone-mapped on demand).
    pub photo: RgbImage,
    pub render: RgbImage,
    pub mask: GrayImage,
    /// False-colour relative error (blue −, white 0, red +; background dark grey).
    pub error_rgba: Vec<u8>,
    /// The error of a fully red or blue pixel, relative to the RMS of the photo.
    pub error_range: f64,
}

/// Relative RMSE of `render` against `photo` over the pixels set in `mask`:
/// `sqrt(mean((render − photo)²)) / sqrt(mean(photo²))`, over pixels and channels.
/// `None` when no pixel is masked or the photo is black there.
pub fn relative_rmse(photo: &RgbImage, render: &RgbImage, mask: &GrayImage) -> Option<f64> {
    let (mut se, mut ss, mut n) = (0.0f64, 0.0f64, 0usize);
    for (k, (p, r)) in photo.data.iter().zip(&render.data).enumerate() {
        if mask.data.get(k).copied().unwrap_or(0) == 0 {
            continue;
        }
        for c in 0..3 {
            let (p, r) = (f64::from(p[c]), f64::from(r[c]));
            se += (r - p) * (r - p);
            ss += p * p;
        }
        n += 1;
    }
    (n > 0 && ss > 0.0).then(|| (se / ss).sqrt())
}

/// The camera seen at `1/k` of its resolution: pixel `x` of the result covers pixels
/// `k·x .. k·x + k` of the original (pixel centres at integers, so `c' = (c + ½)/k − ½`).
fn reduced_camera(cam: &CameraSpec, k: usize) -> CameraSpec {
    let s = 1.0 / k as f64;
    let mut c = cam.clone();
    c.width = (cam.width as usize / k) as u32;
    c.height = (cam.height as usize / k) as u32;
    c.fx *= s;
    c.fy *= s;
    c.cx = (cam.cx + 0.5) * s - 0.5;
    c.cy = (cam.cy + 0.5) * s - 0.5;
    c
}

/// Box-averages `img` over `k × k` blocks into `w × h`.
fn box_down(img: &RgbImage, k: usize, w: usize, h: usize) -> RgbImage {
    let mut out = RgbImage::new(w, h);
    let inv = 1.0 / (k * k) as f32;
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for dy in 0..k {
                for dx in 0..k {
                    let v = img.get(x * k + dx, y * k + dy);
                    for c in 0..3 {
                        acc[c] += v[c];
                    }
                }
            }
            out.set(x, y, acc.map(|a| a * inv));
        }
    }
    out
}

/// A mask reduced over `k × k` blocks: set where every pixel of the block is set.
fn mask_down(m: &GrayImage, k: usize, w: usize, h: usize) -> GrayImage {
    let mut out = GrayImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let all = (0..k).all(|dy| (0..k).all(|dx| m.is_set(x * k + dx, y * k + dy)));
            out.set(x, y, if all { 255 } else { 0 });
        }
    }
    out
}

/// Compares capture `index` of `bundle` with `material` rendered at `spp`, reducing the
/// resolution by the smallest integer factor that brings it to at most `max_pixels`.
pub fn compare(
    bundle: &Bundle,
    index: usize,
    material: &Material,
    spp: u32,
    max_pixels: usize,
) -> Result<Comparison, String> {
    let m = &bundle.manifest;
    let cap = m.captures.get(index).ok_or_else(|| {
        format!(
            "capture {index} does not exist (the bundle has {})",
            m.captures.len()
        )
    })?;
    let cam = m
        .camera(&cap.camera)
        .ok_or_else(|| format!("capture {index}: unknown camera `{}`", cap.camera))?;
    let light = m
        .light(&cap.light)
        .ok_or_else(|| format!("capture {index}: unknown light `{}`", cap.light))?;
    let photo_full = bundle
        .images
        .get(index)
        .ok_or_else(|| format!("capture {index}: the bundle has no image for it"))?;
    let (w0, h0) = (cam.width as usize, cam.height as usize);
    if photo_full.width != w0 || photo_full.height != h0 {
        return Err(format!(
            "capture {index}: image is {}×{}, camera `{}` is {w0}×{h0}",
            photo_full.width, photo_full.height, cam.id
        ));
    }
    let max_pixels = max_pixels.max(1);
    let mut k = 1;
    while (w0 / k) * (h0 / k) > max_pixels && w0 / k > 1 && h0 / k > 1 {
        k += 1;
    }
    let cam_k = reduced_camera(cam, k);
    let (w, h) = (cam_k.width as usize, cam_k.height as usize);
    let photo = if k == 1 {
        photo_full.clone()
    } else {
        box_down(photo_full, k, w, h)
    };

    let opts = RenderOptions {
        spp: spp.max(1),
        seed: 1,
        ..RenderOptions::default()
    };
    let scene = Scene::new(material).map_err(|e| format!("material: {e}"))?;
    let out = scene
        .render_camera(
            &cam_k,
            &[light],
            &opts,
            &AtomicUsize::new(0),
            &AtomicBool::new(false),
        )
        .map_err(|e| format!("render of camera `{}`: {e}", cam.id))?;
    let render = out
        .images
        .into_iter()
        .next()
        .ok_or_else(|| "the renderer returned no image".to_string())?;
    let mask = match bundle.masks.get(&cam.id) {
        Some(mk) if mk.width == w0 && mk.height == h0 => {
            if k == 1 {
                mk.clone()
            } else {
                mask_down(mk, k, w, h)
            }
        }
        _ => out.mask,
    };
    let pixels = mask.data.iter().filter(|&&v| v != 0).count();
    let rmse = relative_rmse(&photo, &render, &mask).ok_or_else(|| {
        format!("capture {index}: the photo is black on the object (or the mask is empty); no RMSE")
    })?;

    // False colour: blue-white-red of the signed error relative to the photo's RMS, full
    // colour at ±2 × the RMSE (at least ±0.1 of the RMS) so the map shows structure.
    let (mut ss, mut n) = (0.0f64, 0usize);
    for (p, &mv) in photo.data.iter().zip(&mask.data) {
        if mv != 0 {
            ss += p.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>();
            n += 3;
        }
    }
    let rms = (ss / n.max(1) as f64).sqrt();
    let error_range = (2.0 * rmse).max(0.1);
    let mut error_rgba = Vec::with_capacity(w * h * 4);
    for ((p, r), &mv) in photo.data.iter().zip(&render.data).zip(&mask.data) {
        if mv == 0 {
            error_rgba.extend_from_slice(&[40, 42, 48, 255]);
            continue;
        }
        let d: f64 = (0..3)
            .map(|c| f64::from(r[c]) - f64::from(p[c]))
            .sum::<f64>()
            / 3.0;
        let t = (d / (rms * error_range)).clamp(-1.0, 1.0);
        error_rgba.extend_from_slice(&diverging(t));
    }
    Ok(Comparison {
        width: w,
        height: h,
        scale: k,
        rmse,
        pixels,
        photo,
        render,
        mask,
        error_rgba,
        error_range,
    })
}

/// Blue (−1) → white (0) → red (+1).
pub fn diverging(t: f64) -> [u8; 4] {
    let (lo, hi) = ([59.0, 76.0, 192.0], [180.0, 4.0, 38.0]);
    let mid = [242.0, 242.0, 242.0];
    let (a, b, s) = if t < 0.0 { (mid, lo, -t) } else { (mid, hi, t) };
    let c = |i: usize| (a[i] + (b[i] - a[i]) * s).round().clamp(0.0, 255.0) as u8;
    [c(0), c(1), c(2), 255]
}

/// Tone-maps a linear image to RGBA8 as the viewer does: `2^stops` exposure, the curve,
/// then sRGB encoding.
pub fn tone_map(img: &RgbImage, stops: f32, curve: Curve) -> Vec<u8> {
    let gain = stops.exp2();
    let mut out = Vec::with_capacity(img.data.len() * 4);
    for px in &img.data {
        for &v in px {
            let x = (v * gain).max(0.0);
            let y = match curve {
                Curve::Clamp => x,
                Curve::Reinhard => x / (1.0 + x),
                // Narkowicz 2015 fit of the ACES filmic curve (as in viewer.wgsl).
                Curve::Aces => (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14),
            }
            .clamp(0.0, 1.0);
            let s = if y <= 0.003_130_8 {
                12.92 * y
            } else {
                1.055 * y.powf(1.0 / 2.4) - 0.055
            };
            out.push((s * 255.0).round().clamp(0.0, 255.0) as u8);
        }
        out.push(255);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(w: usize, h: usize, f: impl Fn(usize, usize) -> [f32; 3]) -> RgbImage {
        let mut m = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                m.set(x, y, f(x, y));
            }
        }
        m
    }

    #[test]
    fn relative_rmse_definition() {
        let photo = img(4, 2, |x, _| [1.0 + x as f32, 2.0, 3.0]);
        let mut mask = GrayImage::new(4, 2);
        for x in 0..4 {
            mask.set(x, 0, 255);
        }
        // A render 10 % too bright everywhere: relative RMSE exactly 0.1.
        let render = img(4, 2, |x, _| [1.1 * (1.0 + x as f32), 2.2, 3.3]);
        let r = relative_rmse(&photo, &render, &mask).unwrap_or(f64::NAN);
        assert!((r - 0.1).abs() < 1e-6, "{r}");
        // Unmasked pixels do not count.
        let mut render2 = render.clone();
        render2.set(0, 1, [100.0; 3]);
        assert_eq!(relative_rmse(&photo, &render2, &mask), Some(r));
        assert_eq!(relative_rmse(&photo, &photo, &mask), Some(0.0));
        assert_eq!(relative_rmse(&photo, &render, &GrayImage::new(4, 2)), None);
    }

    #[test]
    fn reduction_keeps_the_view() {
        let photo = img(6, 4, |x, y| [(x + 10 * y) as f32, 0.0, 1.0]);
        let d = box_down(&photo, 2, 3, 2);
        // Block (1, 1) averages pixels (2..4, 2..4).
        assert_eq!(d.get(1, 1)[0], (22.0 + 23.0 + 32.0 + 33.0) / 4.0);
        let mut m = GrayImage::new(6, 4);
        for (x, y) in [(0, 0), (1, 0), (0, 1), (1, 1), (2, 0)] {
            m.set(x, y, 255);
        }
        let md = mask_down(&m, 2, 3, 2);
        assert_eq!(md.data, vec![255, 0, 0, 0, 0, 0]);
        assert_eq!(diverging(0.0), [242, 242, 242, 255]);
        assert_eq!(diverging(1.0), [180, 4, 38, 255]);
        let t = tone_map(&img(1, 1, |_, _| [0.0, 1.0, 100.0]), 0.0, Curve::Clamp);
        assert_eq!(t, vec![0, 255, 255, 255]);
    }
}
