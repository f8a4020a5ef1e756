//! A small fitting problem for the browser fit's tests: `example:leaf` (layered) seen by
//! the paper rig at a low camera resolution, one capture held out, and the same leaf's
//! basic-model example as the material to refine (as a `.laminamat` from `lamina fit
//! --model basic` would be); and a driver that runs a fit split over tiles through the
//! step-wise API, exactly as the page's workers and coordinator do.

#![allow(dead_code, clippy::expect_used, clippy::unwrap_used)]

use lamina_core::bundle::{io, Bundle, CaptureSpec};
use lamina_core::layered::{Estimator, WalkConfig};
use lamina_core::material::ModelKind;
use lamina_core::render::{RenderOptions, Scene};
use lamina_web::fit::{choose, tiles_json, Coordinator, Prepared, Session};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize};

/// `(bundle zip, basic material zip)`.
pub fn problem(resolution: usize, width: u32, height: u32) -> (Vec<u8>, Vec<u8>) {
    let truth =
        lamina_core::examples::make("example:leaf", ModelKind::Layered, resolution, 3).unwrap();
    let start =
        lamina_core::examples::make("example:leaf", ModelKind::Basic, resolution, 3).unwrap();
    let rig = lamina_core::rig::builtin_rig("paper").unwrap();
    let mut manifest = lamina_core::rig::with_resolution(&rig, width, height).unwrap();
    manifest.object_plane = truth.object_plane;
    let scene = Scene::new(&truth).unwrap();
    let opts = RenderOptions {
        spp: 2,
        seed: 7,
        walk: WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        },
    };
    let lights: Vec<_> = manifest.lights.iter().collect();
    let (mut captures, mut images, mut masks, mut mask_paths) =
        (Vec::new(), Vec::new(), BTreeMap::new(), BTreeMap::new());
    for cam in &manifest.cameras {
        let r = scene
            .render_camera(
                cam,
                &lights,
                &opts,
                &AtomicUsize::new(0),
                &AtomicBool::new(false),
            )
            .unwrap();
        for (light, img) in lights.iter().zip(r.images) {
            captures.push(CaptureSpec {
                camera: cam.id.clone(),
                light: light.id.clone(),
                image: io::default_image_path(&cam.id, &light.id),
                holdout: cam.id == "front1" && light.id == "f2",
                extra: Default::default(),
            });
            images.push(img);
        }
        mask_paths.insert(cam.id.clone(), io::default_mask_path(&cam.id));
        masks.insert(cam.id.clone(), r.mask);
    }
    manifest.captures = captures;
    manifest.masks = mask_paths;
    let bundle = Bundle {
        manifest,
        images,
        masks,
        raw: Vec::new(),
    };
    (
        io::write_bundle_zip(&bundle).unwrap(),
        io::write_material_zip(&start).unwrap(),
    )
}

/// What a run gave: the losses, the held-out relative RMSE before and after, the refined
/// material.
pub struct Run {
    pub losses: Vec<f64>,
    pub holdout: [f64; 2],
    pub material: Vec<u8>,
    pub sessions: Vec<Session>,
    pub coordinator: Coordinator,
}

fn holdout(s: &[Session]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for x in s {
        let v: serde_json::Value = serde_json::from_str(&x.holdout(8).unwrap()).unwrap();
        num += v["num"].as_f64().unwrap();
        den += v["den"].as_f64().unwrap();
    }
    (num / den).sqrt()
}

/// Steps a started fit `steps` times, as the page does.
pub fn steps(sessions: &mut [Session], coord: &mut Coordinator, steps: usize) {
    for _ in 0..steps {
        let partials: Vec<serde_json::Value> = sessions
            .iter_mut()
            .enumerate()
            .map(|(k, s)| {
                serde_json::from_str(&s.partial(&coord.request(k).unwrap()).unwrap()).unwrap()
            })
            .collect();
        let apply = coord
            .reduce(&serde_json::to_string(&partials).unwrap())
            .unwrap();
        for (k, s) in sessions.iter_mut().enumerate() {
            coord.set_border(k, &s.apply(&apply).unwrap()).unwrap();
        }
    }
}

/// The texels of all tiles and the texture's width, from the tiles' `info()`.
pub fn texels_and_width(infos: &[serde_json::Value]) -> (usize, usize) {
    let total = infos
        .iter()
        .map(|i| i["texels"].as_u64().unwrap() as usize)
        .sum();
    (total, infos[0]["width"].as_u64().unwrap() as usize)
}

/// The numbers of a JSON array.
pub fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The page's start over the tiles `rects`: every tile prepared (gathered, its candidates
/// scored), the start chosen from the summed scores (`choose`'s JSON).
pub fn prepare(
    bundle: &[u8],
    material: &[u8],
    rects: &[serde_json::Value],
    options: &str,
) -> (serde_json::Value, Vec<Prepared>) {
    let prepared: Vec<Prepared> = rects
        .iter()
        .map(|r| Prepared::new(bundle, material, &r.to_string(), options).unwrap())
        .collect();
    let scores: Vec<serde_json::Value> = prepared
        .iter()
        .map(|p| serde_json::from_str(&p.scores().unwrap()).unwrap())
        .collect();
    let chosen = choose(&serde_json::to_string(&scores).unwrap()).unwrap();
    (serde_json::from_str(&chosen).unwrap(), prepared)
}

/// The tiles of `material` over `n` workers (`tiles_json`).
pub fn rects(material: &[u8], n: usize) -> Vec<serde_json::Value> {
    serde_json::from_str(&tiles_json(material, n).unwrap()).unwrap()
}

/// Starts a fit over `tiles` tiles (the start chosen as the page chooses it) and runs `n`
/// steps of `options`.
pub fn run(bundle: &[u8], material: &[u8], tiles: usize, options: &str, n: usize) -> Run {
    let rects = rects(material, tiles);
    let (chosen, prepared) = prepare(bundle, material, &rects, options);
    let candidate = chosen["chosen"].as_u64().unwrap() as usize;
    let mut sessions: Vec<Session> = prepared
        .into_iter()
        .map(|p| p.begin(candidate).unwrap())
        .collect();
    let infos: Vec<serde_json::Value> = sessions
        .iter()
        .map(|s| serde_json::from_str(&s.info().unwrap()).unwrap())
        .collect();
    let (total, width) = texels_and_width(&infos);
    let radiances: Vec<f32> = sessions.iter().flat_map(|s| s.radiances()).collect();
    let mut coord = Coordinator::new(
        &serde_json::to_string(&rects).unwrap(),
        width,
        &infos[0]["globals"].to_string(),
        options,
        total,
        &radiances,
    )
    .unwrap();
    for (k, s) in sessions.iter().enumerate() {
        coord.set_border(k, &s.border().unwrap()).unwrap();
    }
    let h0 = holdout(&sessions);
    steps(&mut sessions, &mut coord, n);
    let h1 = holdout(&sessions);
    let (mut texels, mut params) = (Vec::new(), Vec::new());
    for s in &sessions {
        texels.extend(s.texels());
        params.extend(s.params());
    }
    let material = lamina_web::fit::material_zip(
        material,
        &texels,
        &params,
        &coord.globals().unwrap(),
        r#"{"tool": "test"}"#,
    )
    .unwrap();
    let p: serde_json::Value = serde_json::from_str(&coord.progress().unwrap()).unwrap();
    Run {
        losses: f64s(&p["losses"]),
        holdout: [h0, h1],
        material,
        sessions,
        coordinator: coord,
    }
}
