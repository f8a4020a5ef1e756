//! Small synthetic fitting problems for the fitter's tests: an example material rendered
//! with the paper rig at a reduced camera resolution (what `lamina simulate` does, minus
//! noise and files).

use super::obs::{gather, GatherOptions, Observations};
use super::Silent;
use crate::bundle::{io, Bundle, CaptureSpec};
use crate::layered::{Estimator, WalkConfig};
use crate::material::{Material, ModelKind};
use crate::render::{RenderOptions, Scene};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize};

pub struct Problem {
    pub bundle: Bundle,
    pub truth: Material,
}

impl Problem {
    /// Every capture's observations on the true shape (default gather).
    pub fn observations(&self) -> Observations {
        let all: Vec<usize> = (0..self.bundle.manifest.captures.len()).collect();
        gather(
            &self.bundle,
            &self.truth.height_mm,
            &self.truth.mask,
            &all,
            &GatherOptions::default(),
            &Silent,
        )
        .unwrap()
    }
}

/// `example:leaf` of `model` with `resolution` texels along y, seen by the paper rig's
/// cameras at 204×170 pixels, every light, `spp` samples per pixel.
pub fn problem(model: ModelKind, resolution: usize, spp: u32) -> Problem {
    problem_of(
        crate::examples::make("example:leaf", model, resolution, 3).unwrap(),
        204,
        170,
        spp,
    )
}

/// `truth` seen by the paper rig at `width × height` pixels.
pub fn problem_of(truth: Material, width: u32, height: u32, spp: u32) -> Problem {
    let rig = crate::rig::builtin_rig("paper").unwrap();
    let mut manifest = crate::rig::with_resolution(&rig, width, height).unwrap();
    manifest.object_plane = truth.object_plane;
    let scene = Scene::new(&truth).unwrap();
    let opts = RenderOptions {
        spp,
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
                holdout: false,
                extra: Default::default(),
            });
            images.push(img);
        }
        mask_paths.insert(cam.id.clone(), io::default_mask_path(&cam.id));
        masks.insert(cam.id.clone(), r.mask);
    }
    manifest.captures = captures;
    manifest.masks = mask_paths;
    Problem {
        bundle: Bundle {
            manifest,
            images,
            masks,
            raw: Vec::new(),
        },
        truth,
    }
}
