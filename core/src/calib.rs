//! Radiometric calibration of the rig (paper Sec. 5.1): per-camera and per-light scale
//! factors from gray-card captures, "that correct for camera sensitivity and light
//! intensity so that pixel values can be interpreted as radiance measurements relative to
//! a unit source intensity".
//!
//! A gray card of known albedo `ρ` in a known pose is photographed by camera `c` under
//! light `l`. Each card pixel's expected radiance for a unit source follows from the
//! geometry: the light is a small Lambertian disc (`bundle.md`), so its radiant intensity
//! towards direction `ω` is `I·max(0, axis·ω)`, the card's irradiance is
//! `I·(axis·ω)·(n·(−ω)) / d²`, and a Lambertian card reflects `ρ/π` of it. The ratio of
//! expected to measured gives the pair's scale `s_cl`; the model `s_cl = a_c · b_l` is
//! fitted in the log domain by least squares over all measured pairs (each channel on
//! its own: LED spectra differ), so that pairs never measured together (a front camera
//! and a back light, with the card in an orientation seen by one and lit by the other)
//! still get a factor. The split between `a` and `b` is a free gauge: the cameras'
//! factors are normalised to a geometric mean of 1.

use crate::bundle::{CameraSpec, LightSpec};
use crate::image::RgbImage;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibError {
    #[error("scale calibration: {what} {index} has no gray-card measurement")]
    Unmeasured { what: &'static str, index: usize },
    #[error("scale calibration: the measured (camera, light) pairs do not connect camera {camera} with light {light}; photograph the card in an orientation that links them")]
    Disconnected { camera: usize, light: usize },
    #[error(
        "scale calibration: measurement {index} has a non-positive or non-finite ratio {ratio:?}"
    )]
    BadRatio { index: usize, ratio: [f64; 3] },
    #[error("scale calibration: measurement {index} names camera {camera} / light {light}, out of range")]
    OutOfRange {
        index: usize,
        camera: usize,
        light: usize,
    },
    #[error("gray card: {0}")]
    BadCard(String),
}

/// A flat Lambertian gray card in a known pose (world frame, mm).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GrayCard {
    /// Centre of the card, mm.
    pub center: [f64; 3],
    /// Unit normal of the photographed face.
    pub normal: [f64; 3],
    /// Unit in-plane direction of the card's width.
    pub u_axis: [f64; 3],
    /// Width and height, mm.
    pub size_mm: [f64; 2],
    /// Diffuse albedo (an 18 % card: 0.18).
    pub albedo: f64,
}

/// Scale of one (camera, light) pair: expected ÷ measured radiance, per channel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairScale {
    pub camera: usize,
    pub light: usize,
    pub ratio: [f64; 3],
}

/// Fitted factors, per channel: image × camera\[c\] × light\[l\] = radiance per unit source.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleFactors {
    pub camera: Vec<[f64; 3]>,
    pub light: Vec<[f64; 3]>,
}

fn add3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale3(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm3(a: [f64; 3]) -> f64 {
    dot3(a, a).sqrt()
}
fn cross3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Fits `ratio_cl ≈ a_c · b_l` (see the module docs).
pub fn fit_scale_factors(
    n_cameras: usize,
    n_lights: usize,
    obs: &[PairScale],
) -> Result<ScaleFactors, CalibError> {
    for (i, o) in obs.iter().enumerate() {
        if o.camera >= n_cameras || o.light >= n_lights {
            return Err(CalibError::OutOfRange {
                index: i,
                camera: o.camera,
                light: o.light,
            });
        }
        if o.ratio.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
            return Err(CalibError::BadRatio {
                index: i,
                ratio: o.ratio,
            });
        }
    }
    // Every node measured, and the bipartite graph connected (union-find).
    let n = n_cameras + n_lights;
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let mut seen = vec![false; n];
    for o in obs {
        let (a, b) = (o.camera, n_cameras + o.light);
        seen[a] = true;
        seen[b] = true;
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        parent[ra] = rb;
    }
    for (i, s) in seen.iter().enumerate() {
        if !s {
            return Err(if i < n_cameras {
                CalibError::Unmeasured {
                    what: "camera",
                    index: i,
                }
            } else {
                CalibError::Unmeasured {
                    what: "light",
                    index: i - n_cameras,
                }
            });
        }
    }
    if n_cameras > 0 {
        let root = find(&mut parent, 0);
        for l in 0..n_lights {
            if find(&mut parent, n_cameras + l) != root {
                return Err(CalibError::Disconnected {
                    camera: 0,
                    light: l,
                });
            }
        }
        for c in 0..n_cameras {
            if find(&mut parent, c) != root {
                return Err(CalibError::Disconnected {
                    camera: c,
                    light: 0,
                });
            }
        }
    }
    let mut camera = vec![[0.0; 3]; n_cameras];
    let mut light = vec![[0.0; 3]; n_lights];
    for ch in 0..3 {
        // Normal equations of Σ (α_c + β_l − log r)² + (Σ α_c)² (the gauge).
        let mut a = vec![vec![0.0f64; n]; n];
        let mut rhs = vec![0.0f64; n];
        for o in obs {
            let (i, j) = (o.camera, n_cameras + o.light);
            let y = o.ratio[ch].ln();
            a[i][i] += 1.0;
            a[j][j] += 1.0;
            a[i][j] += 1.0;
            a[j][i] += 1.0;
            rhs[i] += y;
            rhs[j] += y;
        }
        for row in a.iter_mut().take(n_cameras) {
            for v in row.iter_mut().take(n_cameras) {
                *v += 1.0;
            }
        }
        let x = solve_dense(a, rhs).ok_or(CalibError::Disconnected {
            camera: 0,
            light: 0,
        })?;
        for c in 0..n_cameras {
            camera[c][ch] = x[c].exp();
        }
        for l in 0..n_lights {
            light[l][ch] = x[n_cameras + l].exp();
        }
    }
    Ok(ScaleFactors { camera, light })
}

/// Gaussian elimination with partial pivoting; `None` if singular.
pub(crate) fn solve_dense(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..n {
            let f = a[r][col] / a[col][col];
            if f != 0.0 {
                let (top, bottom) = a.split_at_mut(r);
                for (x, &p) in bottom[0][col..].iter_mut().zip(&top[col][col..]) {
                    *x -= f * p;
                }
                b[r] -= f * b[col];
            }
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

/// Normalised camera coordinates `(x, y)` (z = 1) of pixel `(u, v)`: the inverse of
/// OpenCV's `[k1, k2, p1, p2, k3]` distortion by fixed-point iteration (as
/// `cv::undistortPoints` does).
pub fn undistort_pixel(cam: &CameraSpec, u: f64, v: f64) -> [f64; 2] {
    let [k1, k2, p1, p2, k3] = cam.distortion;
    let (x0, y0) = ((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy);
    let (mut x, mut y) = (x0, y0);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        x = (x0 - dx) / radial;
        y = (y0 - dy) / radial;
    }
    [x, y]
}

/// The camera's centre and the unit world direction of pixel `(u, v)`'s ray.
pub fn pixel_ray(cam: &CameraSpec, u: f64, v: f64) -> ([f64; 3], [f64; 3]) {
    let m = &cam.world_to_camera;
    // x_cam = R x_world + t  ⇒  centre = −Rᵀ t, direction = Rᵀ d_cam.
    let r = |i: usize, j: usize| m[i][j];
    let t = [m[0][3], m[1][3], m[2][3]];
    let center = [0, 1, 2].map(|j| -(r(0, j) * t[0] + r(1, j) * t[1] + r(2, j) * t[2]));
    let [x, y] = undistort_pixel(cam, u, v);
    let d_cam = [x, y, 1.0];
    let d = [0, 1, 2].map(|j| r(0, j) * d_cam[0] + r(1, j) * d_cam[1] + r(2, j) * d_cam[2]);
    let len = norm3(d);
    (center, scale3(d, 1.0 / len))
}

/// Expected radiance of a card point for a unit-intensity light (zero if unlit).
pub fn gray_card_radiance(card: &GrayCard, light: &LightSpec, point: [f64; 3]) -> f64 {
    let to_point = sub3(point, light.position);
    let d2 = dot3(to_point, to_point);
    let w = scale3(to_point, 1.0 / d2.sqrt());
    let axis_len = norm3(light.axis);
    let emit = (dot3(light.axis, w) / axis_len).max(0.0);
    let incident = (-dot3(card.normal, w) / norm3(card.normal)).max(0.0);
    card.albedo / std::f64::consts::PI * emit * incident / d2
}

/// The card's scale for one (camera, light) image: mean expected over mean measured, per
/// channel, over the pixels whose rays hit the card at least `margin_mm` inside its
/// edges, seen from the front and lit. `img` is colour-corrected but not yet scaled.
/// `None` if fewer than `min_pixels` such pixels are found.
pub fn gray_card_ratio(
    img: &RgbImage,
    cam: &CameraSpec,
    light: &LightSpec,
    card: &GrayCard,
    margin_mm: f64,
    min_pixels: usize,
) -> Result<Option<[f64; 3]>, CalibError> {
    let nlen = norm3(card.normal);
    let ulen = norm3(card.u_axis);
    if nlen <= 0.0 || ulen <= 0.0 || card.albedo.is_nan() || card.albedo <= 0.0 {
        return Err(CalibError::BadCard(
            "normal and u_axis must be non-zero and albedo positive".into(),
        ));
    }
    let n = scale3(card.normal, 1.0 / nlen);
    let u_axis = scale3(card.u_axis, 1.0 / ulen);
    if dot3(n, u_axis).abs() > 1e-3 {
        return Err(CalibError::BadCard(
            "u_axis must lie in the card's plane (perpendicular to the normal)".into(),
        ));
    }
    let v_axis = cross3(n, u_axis);
    let half = [
        0.5 * card.size_mm[0] - margin_mm,
        0.5 * card.size_mm[1] - margin_mm,
    ];
    if !(half[0] > 0.0 && half[1] > 0.0) {
        return Err(CalibError::BadCard(format!(
            "size_mm {:?} leaves nothing inside a {margin_mm} mm margin",
            card.size_mm
        )));
    }
    let mut expected = 0.0f64;
    let mut measured = [0.0f64; 3];
    let mut count = 0usize;
    for y in 0..img.height {
        for x in 0..img.width {
            let (o, d) = pixel_ray(cam, x as f64, y as f64);
            let denom = dot3(d, n);
            if denom >= -1e-9 {
                continue; // the ray meets the card's back face or runs parallel to it
            }
            let s = dot3(sub3(card.center, o), n) / denom;
            if s <= 0.0 {
                continue;
            }
            let p = add3(o, scale3(d, s));
            let rel = sub3(p, card.center);
            if dot3(rel, u_axis).abs() > half[0] || dot3(rel, v_axis).abs() > half[1] {
                continue;
            }
            let e = gray_card_radiance(card, light, p);
            if e <= 0.0 {
                continue;
            }
            let px = img.get(x, y);
            expected += e;
            for c in 0..3 {
                measured[c] += px[c] as f64;
            }
            count += 1;
        }
    }
    if count < min_pixels.max(1) {
        return Ok(None);
    }
    Ok(Some(measured.map(|m| expected / m)))
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::bundle::Side;

    #[test]
    fn factors_recovered_and_unmeasured_pairs_predicted() {
        let cams = [[1.0, 0.9, 1.2], [0.5, 0.55, 0.6], [2.0, 2.1, 1.8]];
        let lights = [
            [3.0, 2.5, 2.0],
            [0.7, 0.8, 0.9],
            [1.5, 1.5, 1.5],
            [0.2, 0.25, 0.3],
        ];
        // Cameras 0, 1 "front" with lights 0, 1; camera 2 "back" with lights 2, 3; one
        // tilted-card session links camera 1 with light 2.
        let pairs = [(0, 0), (0, 1), (1, 0), (1, 1), (2, 2), (2, 3), (1, 2)];
        let obs: Vec<PairScale> = pairs
            .iter()
            .map(|&(c, l)| PairScale {
                camera: c,
                light: l,
                ratio: [0, 1, 2].map(|k| cams[c][k] * lights[l][k]),
            })
            .collect();
        let f = fit_scale_factors(3, 4, &obs).unwrap();
        for c in 0..3 {
            for l in 0..4 {
                for k in 0..3 {
                    let want = cams[c][k] * lights[l][k];
                    let got = f.camera[c][k] * f.light[l][k];
                    assert!(
                        (got / want - 1.0).abs() < 1e-9,
                        "c{c} l{l} k{k}: {got} vs {want}"
                    );
                }
            }
        }
        // Gauge: cameras' geometric mean is 1.
        for k in 0..3 {
            let g: f64 = f.camera.iter().map(|c| c[k].ln()).sum();
            assert!(g.abs() < 1e-9);
        }
    }

    #[test]
    fn scale_fit_errors() {
        let o = |c, l| PairScale {
            camera: c,
            light: l,
            ratio: [1.0; 3],
        };
        assert!(matches!(
            fit_scale_factors(2, 2, &[o(0, 0), o(1, 1)]),
            Err(CalibError::Disconnected { .. })
        ));
        assert!(matches!(
            fit_scale_factors(2, 2, &[o(0, 0), o(0, 1)]),
            Err(CalibError::Unmeasured {
                what: "camera",
                index: 1
            })
        ));
        assert!(matches!(
            fit_scale_factors(1, 1, &[o(0, 3)]),
            Err(CalibError::OutOfRange { .. })
        ));
        let mut bad = o(0, 0);
        bad.ratio[1] = 0.0;
        assert!(matches!(
            fit_scale_factors(1, 1, &[bad]),
            Err(CalibError::BadRatio { .. })
        ));
    }

    fn camera_looking_down(w: u32, h: u32) -> CameraSpec {
        CameraSpec {
            id: "c".into(),
            side: Side::Front,
            width: w,
            height: h,
            fx: 100.0,
            fy: 100.0,
            cx: (w as f64 - 1.0) / 2.0,
            cy: (h as f64 - 1.0) / 2.0,
            distortion: [-0.1, 0.02, 0.001, -0.002, 0.0],
            world_to_camera: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, -1.0, 0.0, 0.0],
                [0.0, 0.0, -1.0, 250.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            extra: Default::default(),
        }
    }

    #[test]
    fn undistortion_inverts_opencv_distortion() {
        let cam = camera_looking_down(64, 48);
        let [k1, k2, p1, p2, k3] = cam.distortion;
        for &(x, y) in &[(0.1, -0.2), (0.3, 0.25), (-0.05, 0.0)] {
            let r2: f64 = x * x + y * y;
            let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
            let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let [ux, uy] = undistort_pixel(&cam, cam.fx * xd + cam.cx, cam.fy * yd + cam.cy);
            assert!((ux - x).abs() < 1e-9 && (uy - y).abs() < 1e-9);
        }
        // The centre pixel looks straight down −z from (0, 0, 250).
        let (o, d) = pixel_ray(&cam, cam.cx, cam.cy);
        assert!((o[2] - 250.0).abs() < 1e-9 && (d[2] + 1.0).abs() < 1e-9);
    }

    #[test]
    fn gray_card_ratio_of_a_rendered_card() {
        let cam = camera_looking_down(64, 48);
        let light = LightSpec {
            id: "l".into(),
            side: Side::Front,
            position: [30.0, 40.0, 200.0],
            axis: [-0.15, -0.2, -0.97],
            radius: 3.0,
            intensity: [1.0; 3],
            extra: Default::default(),
        };
        let card = GrayCard {
            center: [0.0, 0.0, 0.0],
            normal: [0.0, 0.0, 1.0],
            u_axis: [1.0, 0.0, 0.0],
            size_mm: [80.0, 60.0],
            albedo: 0.18,
        };
        // Render what a camera with sensitivity (2, 3, 4) would record.
        let mut img = RgbImage::new(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                let (o, d) = pixel_ray(&cam, x as f64, y as f64);
                let s = -o[2] / d[2];
                let p = add3(o, scale3(d, s));
                let l = gray_card_radiance(&card, &light, p) as f32;
                img.set(x, y, [2.0 * l, 3.0 * l, 4.0 * l]);
            }
        }
        let r = gray_card_ratio(&img, &cam, &light, &card, 2.0, 100)
            .unwrap()
            .unwrap();
        for (k, s) in [2.0, 3.0, 4.0].iter().enumerate() {
            assert!((r[k] * s - 1.0).abs() < 1e-5, "{r:?}");
        }
        // A card seen from behind gives nothing.
        let flipped = GrayCard {
            normal: [0.0, 0.0, -1.0],
            ..card.clone()
        };
        assert_eq!(
            gray_card_ratio(&img, &cam, &light, &flipped, 2.0, 1).unwrap(),
            None
        );
        let bad = GrayCard {
            u_axis: [0.0, 0.0, 1.0],
            ..card
        };
        assert!(gray_card_ratio(&img, &cam, &light, &bad, 2.0, 1).is_err());
    }
}
