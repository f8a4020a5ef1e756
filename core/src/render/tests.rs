//! The renderer against closed forms: a flat Lambertian plate under one light, and the
//! shadow of a step.

use super::*;
use crate::bundle::{ObjectPlane, Side};
use crate::image::FloatImage;
use std::collections::BTreeMap;

fn plate(height: impl Fn(f64, f64) -> f32) -> Material {
    let (w, h) = (64, 64);
    let plane = ObjectPlane {
        min: [-50.0, -50.0],
        max: [50.0, 50.0],
    };
    let mut height_mm = FloatImage::new(w, h);
    for j in 0..h {
        for i in 0..w {
            let [x, y] = plane.texel_center_mm(i, j, w, h);
            height_mm.set(i, j, height(x, y));
        }
    }
    let mut textures = BTreeMap::new();
    let mut diffuse = RgbImage::new(w, h);
    diffuse.data.fill([0.5, 0.25, 0.125]);
    textures.insert("diffuse_front".to_string(), diffuse.clone());
    textures.insert("diffuse_back".to_string(), diffuse);
    textures.insert("transmission".to_string(), RgbImage::new(w, h));
    let mut mask = GrayImage::new(w, h);
    mask.data.fill(255);
    Material {
        model: ModelKind::Basic,
        object_plane: plane,
        width: w,
        height: h,
        // ior = 1: no specular lobe, E_spec = 0, so F = diffuse / π exactly.
        globals: [
            ("roughness_front", 0.5),
            ("roughness_back", 0.5),
            ("ior", 1.0),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect(),
        textures,
        height_mm,
        mask,
        fit: serde_json::Value::Null,
        extra: Default::default(),
    }
}

fn camera_above(distance_mm: f64, size: u32, f: f64) -> CameraSpec {
    CameraSpec {
        id: "top".into(),
        side: Side::Front,
        width: size,
        height: size,
        fx: f,
        fy: f,
        cx: (f64::from(size) - 1.0) / 2.0,
        cy: (f64::from(size) - 1.0) / 2.0,
        distortion: [0.0; 5],
        world_to_camera: [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, distance_mm],
            [0.0, 0.0, 0.0, 1.0],
        ],
        extra: Default::default(),
    }
}

fn light_at(p: [f64; 3]) -> LightSpec {
    let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    LightSpec {
        id: "l".into(),
        side: Side::Front,
        position: p,
        axis: p.map(|c| -c / len),
        radius: 3.0,
        intensity: [1e5; 3],
        extra: Default::default(),
    }
}

fn render(m: &Material, cam: &CameraSpec, light: &LightSpec, spp: u32) -> CameraImages {
    let scene = Scene::new(m).expect("scene");
    let opts = RenderOptions {
        spp,
        ..RenderOptions::default()
    };
    scene
        .render_camera(
            cam,
            &[light],
            &opts,
            &AtomicUsize::new(0),
            &AtomicBool::new(false),
        )
        .expect("render")
}

#[test]
fn flat_lambertian_plate_matches_the_closed_form() {
    let m = plate(|_, _| 0.0);
    let cam = camera_above(300.0, 48, 200.0);
    let light = light_at([30.0, 20.0, 200.0]);
    let out = render(&m, &cam, &light, 16);
    let camera = Camera::from_spec(&cam).expect("camera");
    let p = DVec3::from_array(light.position);
    let n_l = DVec3::from_array(light.axis);
    let mut checked = 0;
    for y in 0..48 {
        for x in 0..48 {
            let ray = camera.ray(DVec2::new(x as f64, y as f64)).expect("ray");
            let t = -ray.origin.z / ray.dir.z;
            let hit = ray.at(t);
            if hit.x.abs() > 49.0 || hit.y.abs() > 49.0 {
                continue;
            }
            // L = ρ/π · I · max(0, −n_l·wi) · |n·wi| / r².
            let to_l = p - hit;
            let r2 = to_l.length_squared();
            let wi = to_l / r2.sqrt();
            let g = (-n_l.dot(wi)).max(0.0) * wi.z.abs() / r2 * 1e5 / std::f64::consts::PI;
            let got = out.images[0].get(x, y);
            for (c, rho) in [0.5, 0.25, 0.125].into_iter().enumerate() {
                let want = rho * g;
                // The pixel averages a smooth function over its footprint: the difference
                // from the centre value is second order in the footprint, far below 0.1 %.
                assert!(
                    (f64::from(got[c]) - want).abs() <= 1e-3 * want,
                    "pixel ({x},{y}) channel {c}: {} vs {want}",
                    got[c]
                );
            }
            assert_eq!(out.mask.get(x, y), 255);
            checked += 1;
        }
    }
    assert!(checked > 1000);
}

#[test]
fn a_step_casts_its_shadow() {
    // A 10 mm step up at x = 0; a distant light from +x at 20° elevation shadows
    // 10 / tan 20° ≈ 27 mm of the low side behind the step.
    let m = plate(|x, _| if x >= 0.0 { 10.0 } else { 0.0 });
    let cam = camera_above(400.0, 64, 250.0);
    let elev = 20f64.to_radians();
    let light = light_at([5000.0 * elev.cos(), 0.0, 5000.0 * elev.sin()]);
    let out = render(&m, &cam, &light, 4);
    let camera = Camera::from_spec(&cam).expect("camera");
    let (mut shadowed, mut lit) = (0, 0);
    for y in 20..44 {
        for x in 0..64 {
            let ray = camera.ray(DVec2::new(x as f64, y as f64)).expect("ray");
            let hit = ray.at(-ray.origin.z / ray.dir.z);
            let v = out.images[0].get(x, y)[0];
            // Allow a texel (1.6 mm) of the bilinear ramp at the step, and the footprint.
            if hit.x > -24.0 && hit.x < -4.0 {
                assert_eq!(v, 0.0, "x = {:.1} mm should be in shadow", hit.x);
                shadowed += 1;
            } else if hit.x < -32.0 && hit.x > -49.0 {
                assert!(v > 0.0, "x = {:.1} mm should be lit", hit.x);
                lit += 1;
            }
        }
    }
    assert!(
        shadowed > 100 && lit > 50,
        "{shadowed} shadowed, {lit} lit pixels checked"
    );
}

#[test]
fn cancel_stops_a_render() {
    let m = plate(|_, _| 0.0);
    let scene = Scene::new(&m).expect("scene");
    let cam = camera_above(300.0, 32, 150.0);
    let light = light_at([0.0, 0.0, 200.0]);
    let r = scene.render_camera(
        &cam,
        &[&light],
        &RenderOptions::default(),
        &AtomicUsize::new(0),
        &AtomicBool::new(true),
    );
    assert!(matches!(r, Err(RenderError::Cancelled)));
}
