//! The browser fit's step-wise API natively (the same code the workers run): a small
//! simulated bundle refined from a basic material over tiles, the loss falling, the
//! held-out error, checkpoints taken up again, the refined material and its glTF.

#![allow(clippy::expect_used, clippy::unwrap_used)]

mod fitdata;

use lamina_core::bundle::io;
use lamina_core::fit::basic::{BasicFitOptions, BasicGlobals};
use lamina_core::fit::layered::tiles::{recorded_alternatives, tile_observations};
use lamina_core::fit::obs::TexelRect;
use lamina_core::fit::pipeline::basic_fit_of;
use lamina_core::fit::start::{choose_start, StartOptions};
use lamina_core::fit::Silent;
use lamina_core::material::ModelKind;
use lamina_web::fit::{Coordinator, Prepared, Session};

// Twenty steps of a 24-step schedule: long enough that the held-out check is the fit's and
// not one short trajectory's (over the first steps the one held-out capture's error goes
// either way). After the 20 it falls 0.241 → 0.172 at the defaults. Before the gather
// averaged each photo to the texel's footprint (this grid's texels are 3.3 px), the
// default 16-texel coarse blocks left it at 0.3213 → 0.3218 and the test needed blocks of
// 4; it no longer does (0.1725 with them).
const OPTIONS: &str = r#"{"iterations": 24, "obs_per_texel": 0, "globals_fraction": 0.5, "variance_samples": 4, "tv_weight": 0.05}"#;
/// Steps of the first run, before the checkpoint is taken up again.
const STEPS: usize = 20;

#[test]
fn a_tiled_refinement_lowers_the_loss_resumes_and_exports() {
    let (bundle, material) = fitdata::problem(20, 96, 80);
    let mut run = fitdata::run(&bundle, &material, 3, OPTIONS, STEPS);
    let l = &run.losses;
    eprintln!("losses {l:?}, held-out RMSE {:?}", run.holdout);
    assert_eq!(l.len(), STEPS);
    let head = l[..2].iter().sum::<f64>() / 2.0;
    let tail = l[l.len() - 2..].iter().sum::<f64>() / 2.0;
    assert!(tail < 0.8 * head, "loss {head} → {tail}");
    assert!(run.holdout.iter().all(|h| h.is_finite() && *h > 0.0));
    assert!(
        run.holdout[1] < run.holdout[0],
        "held-out RMSE {:?}",
        run.holdout
    );
    // The refined material is a valid layered material on the same shape.
    let m = io::read_material_zip(&run.material).unwrap();
    let start = io::read_material_zip(&material).unwrap();
    assert_eq!(m.model, ModelKind::Layered);
    assert_eq!((m.width, m.height), (start.width, start.height));
    assert_eq!(m.height_mm.data, start.height_mm.data);
    assert_eq!(m.fit["tool"], "test");
    let glb = lamina_web::fit::glb_of(&run.material).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    // Checkpoints: every tile and the coordinator from their JSON, then two more steps.
    let states: Vec<String> = run.sessions.iter().map(|s| s.state().unwrap()).collect();
    let tiles = lamina_web::fit::tiles_json(&material, 3).unwrap();
    let cstate = run.coordinator.state().unwrap();
    let mut sessions: Vec<Session> = states
        .iter()
        .map(|s| Session::resume(&bundle, &material, s, OPTIONS).unwrap())
        .collect();
    assert!(sessions.iter().all(|s| s.iteration() == STEPS));
    let width = io::read_material_zip(&material).unwrap().width;
    let mut coord = Coordinator::resume(&tiles, width, &cstate, OPTIONS).unwrap();
    for (k, s) in sessions.iter().enumerate() {
        coord.set_border(k, &s.border().unwrap()).unwrap();
    }
    fitdata::steps(&mut sessions, &mut coord, 2);
    assert_eq!(coord.iteration(), STEPS + 2);
    assert!(sessions.iter().all(|s| s.iteration() == STEPS + 2));
    // A request for the wrong iteration is one clear error.
    let stale = run.coordinator.request(0).unwrap();
    let e = sessions[0].partial(&stale).unwrap_err();
    assert!(e.contains("iteration"), "{e}");
    // Bad input is an error, not a panic.
    assert!(Prepared::new(b"junk", &material, &tiles, OPTIONS).is_err());
    let rect = serde_json::from_str::<Vec<serde_json::Value>>(&tiles).unwrap()[0].to_string();
    let p = Prepared::new(&bundle, &material, &rect, OPTIONS).unwrap();
    let e = p.check_candidate(5).unwrap_err();
    assert!(e.contains("candidate 5 of 1"), "{e}");
    assert!(p.check_candidate(0).is_ok());
    let e = p.begin(5).err().unwrap();
    assert!(e.contains("candidate 5 of 1"), "{e}");
    let _ = &mut run;
}

/// The basic material with globals `own` and, as `lamina fit` records them, the geometry
/// phase's coarse globals `coarse`.
fn with_start_candidates(material: &[u8], own: BasicGlobals, coarse: BasicGlobals) -> Vec<u8> {
    let mut m = io::read_material_zip(material).unwrap();
    m.globals
        .insert("roughness_front".into(), own.roughness_front);
    m.globals
        .insert("roughness_back".into(), own.roughness_back);
    m.globals.insert("ior".into(), own.ior);
    m.fit = serde_json::json!({"phases": [{"phase": "geometry", "coarse_globals": coarse}]});
    io::write_material_zip(&m).unwrap()
}

/// The start chosen over `tiles` tiles, and the tiles prepared.
fn chosen_of(bundle: &[u8], material: &[u8], tiles: usize) -> (serde_json::Value, Vec<Prepared>) {
    fitdata::prepare(bundle, material, &fitdata::rects(material, tiles), OPTIONS)
}

#[test]
fn the_page_chooses_the_start_lamina_fit_would() {
    // The basic material's own globals with a far too sharp back interface (a start of
    // spikes, `fit::start`), its record offering the example's own globals as the coarse
    // ones: the tiles' summed scores choose the coarse ones, as `choose_start` does on
    // the whole; offered the other way round, they keep the material's own.
    let (bundle, material) = fitdata::problem(20, 96, 80);
    let m = io::read_material_zip(&material).unwrap();
    let good = BasicGlobals {
        roughness_front: m.globals["roughness_front"],
        roughness_back: m.globals["roughness_back"],
        ior: m.globals["ior"],
    };
    let sharp = BasicGlobals {
        roughness_back: 0.06,
        ..good
    };
    let sharp_own = with_start_candidates(&material, sharp, good);
    // One tile is the whole: its scores are `choose_start`'s.
    let (whole, _) = chosen_of(&bundle, &sharp_own, 1);
    let b = io::read_bundle_zip(&bundle).unwrap();
    let sm = io::read_material_zip(&sharp_own).unwrap();
    let rect = TexelRect {
        x0: 0,
        y0: 0,
        x1: sm.width,
        y1: sm.height,
    };
    let (obs, _) = tile_observations(&b, &sm, rect, &Silent).unwrap();
    let core = choose_start(
        &obs,
        &basic_fit_of(&sm, &obs).unwrap(),
        &recorded_alternatives(&sm),
        &BasicFitOptions::default(),
        &StartOptions::default(),
        &Silent,
    )
    .unwrap();
    assert_eq!(
        whole["chosen"].as_u64(),
        Some(core.chosen as u64),
        "{whole}"
    );
    for (e, c) in fitdata::f64s(&whole["relative_errors"])
        .into_iter()
        .zip(&core.candidates)
    {
        assert!(
            (e - c.relative_error).abs() <= 1e-9 * c.relative_error,
            "{e} against {}",
            c.relative_error
        );
    }
    // Split in two, the same choice: the coarse (good) globals, well apart.
    let (split, prepared) = chosen_of(&bundle, &sharp_own, 2);
    assert_eq!(split["chosen"].as_u64(), Some(1), "{split}");
    let e = fitdata::f64s(&split["relative_errors"]);
    assert!(e[0] > 1.3 * e[1], "{split}");
    // The tiles then begin at the chosen globals.
    for p in prepared {
        let s = p.begin(1).unwrap();
        let info = serde_json::from_str::<serde_json::Value>(&s.info().unwrap()).unwrap();
        let g = &info["globals"];
        assert_eq!(
            g["roughness_back"].as_f64(),
            Some(good.roughness_back),
            "{g}"
        );
    }
    // The other way round the material's own globals stay.
    let good_own = with_start_candidates(&material, good, sharp);
    assert_eq!(
        chosen_of(&bundle, &good_own, 1).0["chosen"].as_u64(),
        Some(0)
    );
    // A material with no recorded alternatives has one candidate, its own.
    let (one, _) = chosen_of(&bundle, &material, 1);
    assert_eq!(one["chosen"].as_u64(), Some(0), "{one}");
    assert_eq!(one["relative_errors"].as_array().unwrap().len(), 1, "{one}");
}
