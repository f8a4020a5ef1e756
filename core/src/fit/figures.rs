//! The paper's fitting studies as benchmarks (ignored tests; their printed tables are in
//! `BENCHMARKS.md`): Fig. 13, the layered fit from the basic model's start (albedo
//! mapping) against a random start and, as the reference, against the fit started at the
//! truth itself (how far the noise and the model's approximations move it); and Fig. 8
//! (b–c), the layered fit under the three losses from one start. Each runs the real phase-3 code on a small `example:leaf`
//! layered problem (the paper rig at 204×170 pixels, all lights) on its true shape, and
//! reports, against iterations, the data loss and the textures' relative RMSE against the
//! ground truth.
//!
//! `cargo test -p lamina-core --release fit::figures -- --ignored --nocapture`

use super::albedo_init::{albedo_mapping, InitOptions, LayeredGlobals, LayeredStart};
use super::basic::{fit_basic, BasicFitOptions, BasicGlobals};
use super::layered::{start, step, LayeredFitOptions, LayeredState};
use super::loss::LossKind;
use super::obs::Observations;
use super::{testkit, Silent};
use crate::material::{Material, ModelKind};
use crate::math::Sampler;

/// Relative RMSE of the albedos (both layers) and of the thicknesses against the truth.
fn texture_errors(state: &LayeredState, obs: &Observations, truth: &Material) -> (f64, f64) {
    let (mut na, mut da, mut nt, mut dt) = (0.0, 0.0, 0.0, 0.0);
    for (k, p) in state.texel_params().iter().enumerate() {
        let t = obs.texels[k] as usize;
        let q = truth.layered_at(t % truth.width, t / truth.width);
        let want = [
            q.albedo_front,
            q.albedo_back,
            q.thickness_front,
            q.thickness_back,
        ];
        for l in 0..4 {
            for c in 0..3 {
                let (e, w) = ((p[l][c] - want[l][c]).powi(2), want[l][c].powi(2));
                if l < 2 {
                    na += e;
                    da += w;
                } else {
                    nt += e;
                    dt += w;
                }
            }
        }
    }
    ((na / da).sqrt(), (nt / dt).sqrt())
}

struct Run {
    name: String,
    /// (iteration, data loss, albedo error, thickness error)
    rows: Vec<(usize, f64, f64, f64)>,
}

fn run(
    name: &str,
    obs: &Observations,
    init: &LayeredStart,
    opts: &LayeredFitOptions,
    truth: &Material,
    every: usize,
) -> Run {
    let mut state = start(obs, init, opts, &Silent).unwrap();
    let mut rows = Vec::new();
    for it in 0..=opts.iterations {
        if it % every == 0 || it == opts.iterations {
            let (ea, et) = texture_errors(&state, obs, truth);
            let l = state.losses.last().copied().unwrap_or(f64::NAN);
            rows.push((it, l, ea, et));
        }
        if it < opts.iterations {
            step(&mut state, obs, opts, &Silent).unwrap();
        }
    }
    let g = state.globals();
    eprintln!("{name}: final globals {g:?}");
    // Steps the outlier rule did not apply (`LayeredFitOptions::outlier_loss_ratio`).
    eprintln!("{name}: steps not applied {:?}", state.skipped);
    Run {
        name: name.to_string(),
        rows,
    }
}

fn print(title: &str, runs: &[Run]) {
    eprintln!("\n{title}");
    eprint!("{:>6}", "iter");
    for r in runs {
        eprint!(" | {:^34}", r.name);
    }
    eprintln!();
    eprint!("{:>6}", "");
    for _ in runs {
        eprint!(
            " | {:>10} {:>11} {:>11}",
            "loss", "albedo err", "thick. err"
        );
    }
    eprintln!();
    for k in 0..runs[0].rows.len() {
        eprint!("{:>6}", runs[0].rows[k].0);
        for r in runs {
            let (_, l, a, t) = r.rows[k];
            eprint!(" | {l:>10.5} {:>10.1}% {:>10.1}%", 100.0 * a, 100.0 * t);
        }
        eprintln!();
    }
}

/// The small problem: layered photos (64 spp), observations on the true shape, and the
/// basic model's start by albedo mapping.
fn setup() -> (testkit::Problem, Observations, LayeredStart) {
    let p = testkit::problem(ModelKind::Layered, 32, 64);
    let obs = p.observations();
    let basic = fit_basic(
        &obs,
        BasicGlobals::default(),
        &BasicFitOptions::default(),
        &Silent,
    )
    .unwrap();
    let init = albedo_mapping(&basic, &InitOptions::default(), &Silent).unwrap();
    (p, obs, init)
}

/// The studies' settings: 400 steps with every observation per step, under `loss`.
fn study_options(loss: LossKind) -> LayeredFitOptions {
    LayeredFitOptions {
        iterations: 400,
        obs_per_texel: 0,
        // The paths per observation the figures in BENCHMARKS.md were recorded with
        // (the pipeline's default was 2 then): the small problem sees every
        // observation each step, so its gradient is far less noisy than the full fit's.
        samples: 2,
        // Nor had the pipeline the textures' coarse level then (a 32-texel grid holds few
        // of its blocks anyway).
        coarse_block: 0,
        // Their globals' rate decayed from the first step.
        pooled_hold: 0.0,
        // And their per-texel rates were the single level's.
        lr_albedo: 0.05,
        lr_thickness: 0.05,
        loss,
        ..Default::default()
    }
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn fig13_basic_start_against_random_start() {
    let (p, obs, basic_start) = setup();
    let mut rng = Sampler::new(13, 0);
    let mut u = |a: f64, b: f64| a + (b - a) * rng.next_f64();
    let random_globals = LayeredGlobals {
        roughness_front: u(0.1, 0.8),
        roughness_back: u(0.1, 0.8),
        g_front: u(-0.5, 0.5),
        g_back: u(-0.5, 0.5),
        ior: u(1.2, 1.8),
    };
    let texels = (0..obs.len())
        .map(|_| {
            let mut t = [[0.0; 3]; 4];
            for (l, layer) in t.iter_mut().enumerate() {
                for v in layer.iter_mut() {
                    *v = if l < 2 {
                        u(0.05, 0.95)
                    } else {
                        10f64.powf(u(-1.0, 1.0))
                    };
                }
            }
            t
        })
        .collect();
    let random_start = LayeredStart {
        globals: random_globals,
        texels,
    };
    // The reference: where the fit drifts to from the truth is the floor this problem
    // sets (photo noise, the estimator's noise, the texel-centre approximation of the
    // observations); the basic-model start is judged against it.
    let truth = super::pipeline::layered_fit_of(&p.truth, &obs).unwrap();
    let truth_start = LayeredStart {
        globals: truth.globals,
        texels: truth.texels,
    };
    let opts = study_options(LayeredFitOptions::default().loss);
    let runs = [
        run("basic-model start", &obs, &basic_start, &opts, &p.truth, 25),
        run("random start", &obs, &random_start, &opts, &p.truth, 25),
        run("truth start", &obs, &truth_start, &opts, &p.truth, 25),
    ];
    print(
        "Fig. 13: layered fit of example:leaf (32 texels along y, 44 captures, 64 spp photos)",
        &runs,
    );
    let last = |r: &Run| r.rows.last().map(|x| x.2).unwrap_or(f64::NAN);
    assert!(
        last(&runs[0]) < last(&runs[1]),
        "the basic-model start ends with the lower albedo error"
    );
    assert!(
        last(&runs[2]) < last(&runs[0]),
        "started at the truth, the albedos end closer to it"
    );
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn fig8_the_three_losses_from_one_start() {
    let (p, obs, init) = setup();
    let runs: Vec<Run> = LossKind::ALL
        .iter()
        .map(|&loss| run(loss.name(), &obs, &init, &study_options(loss), &p.truth, 25))
        .collect();
    print(
        "Fig. 8 (b-c): layered fit of example:leaf from the basic-model start under each loss",
        &runs,
    );
}
