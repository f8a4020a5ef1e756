//! `wasm-bindgen-test` in a dedicated Web Worker (headless Chromium): the step-wise fit
//! API where the page runs it — the wasm-bindgen classes the workers and the coordinator
//! use, a short tiled refinement whose loss falls, a checkpoint taken up again, the
//! refined material and its glTF.

#![cfg(target_arch = "wasm32")]
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod fitdata;

use lamina_web::fit::bindings::{
    choose_start, export_glb, fit_material, fit_tiles, FitCoordinator, FitPrepared, FitWorker,
};
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_dedicated_worker);

const OPTIONS: &str =
    r#"{"iterations": 10, "obs_per_texel": 0, "globals_fraction": 0.5, "variance_samples": 4}"#;

fn ok<T>(r: Result<T, wasm_bindgen::JsError>) -> T {
    match r {
        Ok(v) => v,
        Err(_) => panic!("the fit API threw"),
    }
}

#[wasm_bindgen_test]
fn a_tiled_fit_runs_in_a_dedicated_worker() {
    let in_worker = js_sys::eval(
        "typeof WorkerGlobalScope !== 'undefined' && self instanceof WorkerGlobalScope",
    )
    .unwrap()
    .as_bool()
    .unwrap();
    assert!(in_worker, "not in a dedicated worker");
    let (bundle, material) = fitdata::problem(16, 64, 48);
    let tiles = ok(fit_tiles(&material, 2));
    let rects: Vec<serde_json::Value> = serde_json::from_str(&tiles).unwrap();
    // Prepared, scored, the start chosen over the tiles, begun: the page's start.
    let mut prepared: Vec<FitPrepared> = rects
        .iter()
        .map(|r| {
            ok(FitPrepared::prepare(
                &bundle,
                &material,
                &r.to_string(),
                OPTIONS,
            ))
        })
        .collect();
    let scores: Vec<serde_json::Value> = prepared
        .iter()
        .map(|p| serde_json::from_str(&ok(p.scores())).unwrap())
        .collect();
    let chosen: serde_json::Value =
        serde_json::from_str(&ok(choose_start(&serde_json::to_string(&scores).unwrap()))).unwrap();
    let candidate = chosen["chosen"].as_u64().unwrap() as usize;
    // A wrong index is an error that leaves the tile ready to begin.
    assert!(prepared[0].begin(candidate + 10).is_err());
    assert!(prepared[0].scores().is_ok());
    let mut workers: Vec<FitWorker> = prepared
        .iter_mut()
        .map(|p| ok(p.begin(candidate)))
        .collect();
    // A tile begins once.
    assert!(prepared[0].begin(candidate).is_err());
    let infos: Vec<serde_json::Value> = workers
        .iter()
        .map(|w| serde_json::from_str(&ok(w.info())).unwrap())
        .collect();
    let (total, width) = fitdata::texels_and_width(&infos);
    let radiances: Vec<f32> = workers.iter().flat_map(|w| w.radiances()).collect();
    let mut coord = ok(FitCoordinator::new(
        &tiles,
        width,
        &infos[0]["globals"].to_string(),
        OPTIONS,
        total,
        &radiances,
    ));
    for (k, w) in workers.iter().enumerate() {
        ok(coord.set_border(k, &ok(w.border())));
    }
    let step = |workers: &mut Vec<FitWorker>, coord: &mut FitCoordinator| {
        let partials: Vec<serde_json::Value> = workers
            .iter_mut()
            .enumerate()
            .map(|(k, w)| serde_json::from_str(&ok(w.partial(&ok(coord.request(k))))).unwrap())
            .collect();
        let apply = ok(coord.reduce(&serde_json::to_string(&partials).unwrap()));
        for (k, w) in workers.iter_mut().enumerate() {
            ok(coord.set_border(k, &ok(w.apply(&apply))));
        }
    };
    for _ in 0..6 {
        step(&mut workers, &mut coord);
    }
    let p: serde_json::Value = serde_json::from_str(&ok(coord.progress())).unwrap();
    let l = fitdata::f64s(&p["losses"]);
    assert_eq!(l.len(), 6);
    assert!(l[5] < l[0], "losses {l:?}");
    // The globals' path, as `lamina fit` records it: where each step started, then now.
    let path: serde_json::Value = serde_json::from_str(&ok(coord.globals_path())).unwrap();
    assert_eq!(path["from"], 0, "{path}");
    let ior = fitdata::f64s(&path["ior"]);
    assert_eq!(ior.len(), 7, "{path}");
    assert_eq!(ior[6], p["globals"]["ior"].as_f64().unwrap(), "{path}");
    let h: serde_json::Value = serde_json::from_str(&ok(workers[0].holdout(4))).unwrap();
    assert!(h["den"].as_f64().unwrap() > 0.0, "{h}");
    // A checkpoint taken up again continues from its iteration.
    let state = ok(workers[1].state());
    let mut again = ok(FitWorker::resume(&bundle, &material, &state, OPTIONS));
    assert_eq!(again.iteration(), 6);
    let req = ok(coord.request(1));
    assert!(again.partial(&req).is_ok());
    // The refined material and its glTF.
    let (mut texels, mut params) = (Vec::new(), Vec::new());
    for w in &workers {
        texels.extend(w.texels());
        params.extend(w.params());
    }
    let mat = ok(fit_material(
        &material,
        &texels,
        &params,
        &ok(coord.globals()),
        "{}",
    ));
    let m = lamina_core::bundle::io::read_material_zip(&mat).unwrap();
    assert_eq!(m.model, lamina_core::material::ModelKind::Layered);
    let glb = ok(export_glb(&mat));
    assert_eq!(&glb[..4], b"glTF");
    // Bad input throws (a JsError), never panics.
    assert!(FitPrepared::prepare(b"junk", &material, &rects[0].to_string(), OPTIONS).is_err());
}
