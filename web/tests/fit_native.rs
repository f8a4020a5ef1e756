//! The browser fit's step-wise API natively (the same code the workers run): a small
//! simulated bundle refined from a basic material over tiles, the loss falling, the
//! held-out error, checkpoints taken up again, the refined material and its glTF.

#![allow(clippy::expect_used, clippy::unwrap_used)]

mod fitdata;

use lamina_core::bundle::io;
use lamina_core::material::ModelKind;
use lamina_web::fit::{Coordinator, Session};

const OPTIONS: &str = r#"{"iterations": 12, "obs_per_texel": 0, "globals_fraction": 0.5, "variance_samples": 4, "tv_weight": 0.05}"#;

#[test]
fn a_tiled_refinement_lowers_the_loss_resumes_and_exports() {
    let (bundle, material) = fitdata::problem(20, 96, 80);
    let mut run = fitdata::run(&bundle, &material, 3, OPTIONS, 8);
    let l = &run.losses;
    eprintln!("losses {l:?}, held-out RMSE {:?}", run.holdout);
    assert_eq!(l.len(), 8);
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
    assert!(sessions.iter().all(|s| s.iteration() == 8));
    let width = io::read_material_zip(&material).unwrap().width;
    let mut coord = Coordinator::resume(&tiles, width, &cstate, OPTIONS).unwrap();
    for (k, s) in sessions.iter().enumerate() {
        coord.set_border(k, &s.border().unwrap()).unwrap();
    }
    fitdata::steps(&mut sessions, &mut coord, 2);
    assert_eq!(coord.iteration(), 10);
    assert!(sessions.iter().all(|s| s.iteration() == 10));
    // A request for the wrong iteration is one clear error.
    let stale = run.coordinator.request(0).unwrap();
    let e = sessions[0].partial(&stale).unwrap_err();
    assert!(e.contains("iteration"), "{e}");
    // Bad input is an error, not a panic.
    assert!(Session::start(b"junk", &material, &tiles, OPTIONS).is_err());
    let _ = &mut run;
}
