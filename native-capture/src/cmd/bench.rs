//! `lamina bench bsdf`: throughput, variance and efficiency of the layered model's two
//! estimators (a benchmark, not a timed test: figures go to `BENCHMARKS.md`).
//!
//! Efficiency is `1 / (time per sample × variance per sample)`: the number of
//! unit-variance estimates per second. Each configuration is run single-threaded and
//! with every core, in the same process, so ratios are comparable on a noisy machine.

use anyhow::{bail, Result};
use lamina_core::layered::{self, walk, Estimator, Query, Slab, WalkConfig};
use lamina_core::math::{Sampler, V3};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// What to benchmark (only `bsdf` for now).
    pub what: String,
    /// Path samples per configuration and estimator.
    #[arg(long, default_value_t = 400_000)]
    pub samples: u64,
    /// The path-length limit (the paper uses 32).
    #[arg(long, default_value_t = 32)]
    pub max_bounces: u32,
}

struct Case {
    name: &'static str,
    params: layered::LayeredParams,
    wi: V3<f64>,
    wo: V3<f64>,
}

fn dir(theta_deg: f64, phi_deg: f64) -> V3<f64> {
    let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
    V3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
}

fn cases() -> Vec<Case> {
    let leaf = layered::LayeredParams {
        albedo_front: [0.55, 0.85, 0.35],
        thickness_front: [1.2, 1.2, 1.2],
        albedo_back: [0.6, 0.9, 0.4],
        thickness_back: [1.8, 1.8, 1.8],
        g_front: 0.3,
        g_back: 0.3,
        roughness_front: 0.25,
        roughness_back: 0.4,
        ior: 1.45,
    };
    let thin = layered::LayeredParams {
        albedo_front: [0.3; 3],
        thickness_front: [0.15; 3],
        albedo_back: [0.3; 3],
        thickness_back: [0.15; 3],
        g_front: 0.2,
        g_back: 0.2,
        roughness_front: 0.3,
        roughness_back: 0.3,
        ior: 1.4,
    };
    vec![
        Case {
            name: "leaf, reflection",
            params: leaf,
            wi: dir(30.0, 0.0),
            wo: dir(45.0, 120.0),
        },
        Case {
            name: "leaf, transmission",
            params: leaf,
            wi: dir(30.0, 0.0),
            wo: dir(140.0, 60.0),
        },
        Case {
            name: "thin dark, transmission",
            params: thin,
            wi: dir(20.0, 0.0),
            wo: dir(130.0, 0.0),
        },
        Case {
            name: "thin dark, index-matched",
            params: layered::LayeredParams { ior: 1.0, ..thin },
            wi: dir(20.0, 0.0),
            wo: dir(130.0, 0.0),
        },
    ]
}

/// Mean time per sample (s) and variance per sample of one channel's estimator.
fn measure(case: &Case, cfg: WalkConfig, samples: u64) -> (f64, f64) {
    let slab = Slab::new(&case.params.channel(1));
    let chunks = 64u64;
    let per = samples / chunks;
    let run = |j: u64| {
        let mut rng = Sampler::new(7, j);
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..per {
            let x = walk::sample(
                &slab,
                &slab,
                case.wi,
                Query::Point { wo: case.wo },
                cfg,
                &mut rng,
            )[0];
            s += x;
            s2 += x * x;
        }
        (s, s2)
    };
    let start = Instant::now();
    let parts: Vec<(f64, f64)> = {
        use rayon::prelude::*;
        (0..chunks).into_par_iter().map(run).collect()
    };
    let secs = start.elapsed().as_secs_f64();
    let n = (per * chunks) as f64;
    let (s, s2) = parts.iter().fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    let mean = s / n;
    (secs / n, (s2 / n - mean * mean).max(0.0))
}

pub fn run(args: Args) -> Result<()> {
    if args.what != "bsdf" {
        bail!("unknown benchmark {:?} (available: bsdf)", args.what);
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let single = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    println!(
        "| case | estimator | threads | samples/s | variance | efficiency 1/(t·σ²) |\n|---|---|---|---|---|---|"
    );
    for case in cases() {
        for estimator in [Estimator::Naive, Estimator::Preintegrated] {
            let cfg = WalkConfig {
                estimator,
                max_bounces: args.max_bounces,
            };
            let one = single.install(|| measure(&case, cfg, args.samples));
            let all = measure(&case, cfg, args.samples);
            for (t, (dt, var)) in [(1, one), (threads, all)] {
                println!(
                    "| {} | {:?} | {} | {:.3e} | {:.3e} | {:.3e} |",
                    case.name,
                    estimator,
                    t,
                    1.0 / dt,
                    var,
                    1.0 / (dt * var)
                );
            }
        }
    }
    Ok(())
}
