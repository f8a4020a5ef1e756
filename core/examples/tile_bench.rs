//! Native timing of one tile of a tiled layered refinement (BENCHMARKS.md: the browser's
//! per-worker step time against native single-thread): the same work one of the page's
//! Web Workers does for tile `K` of `TILES` bands, on one thread when built with
//! `--no-default-features` (no rayon, as in wasm).
//!
//! ```sh
//! cargo run --release -p lamina-core --no-default-features --example tile_bench -- \
//!     BUNDLE.lamina MATERIAL.laminamat TILES K ITERATIONS
//! ```
//! Prints the start (gather, albedo mapping and scoring of each start candidate, variance
//! table) and per-step times in seconds.

use lamina_core::bundle::io;
use lamina_core::fit::layered::tiles::{
    bands, summed_start, PreparedTile, TileCoordinator, TileFit,
};
use lamina_core::fit::layered::LayeredFitOptions;
use lamina_core::fit::Silent;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() != 5 {
        return Err("usage: tile_bench BUNDLE MATERIAL TILES K ITERATIONS".into());
    }
    let t0 = Instant::now();
    let bundle = io::read_bundle_zip(&std::fs::read(&a[0])?)?;
    let material = io::read_material_zip(&std::fs::read(&a[1])?)?;
    let (n, k, iterations): (usize, usize, usize) = (a[2].parse()?, a[3].parse()?, a[4].parse()?);
    let read = t0.elapsed().as_secs_f64();
    let rects = bands(&material.mask, n);
    let rect = *rects.get(k).ok_or("no such tile")?;
    let opts = LayeredFitOptions {
        iterations,
        ..Default::default()
    };
    let t1 = Instant::now();
    // As a worker starts: gather, map and score the candidate starts, begin at the lowest
    // (of this tile's scores alone; the page sums every tile's).
    let prepared = PreparedTile::new(&bundle, &material, rect, opts.loss, &Silent)?;
    let chosen = summed_start(std::slice::from_ref(&prepared.starts.scores))?.chosen;
    let mut tile = prepared.begin(chosen, &opts, &Silent)?;
    let start = t1.elapsed().as_secs_f64();
    // The coordinator as for this tile alone (its numbers differ from the whole fit's, its
    // cost is negligible either way).
    let mut coord = TileCoordinator::new(
        &tile.globals,
        &opts,
        tile.train.len(),
        TileFit::radiances(&tile.train).into_iter(),
    );
    let mut steps = Vec::new();
    for _ in 0..iterations {
        let t = Instant::now();
        let req = coord.request(Default::default());
        let p = tile.fit.partial(&tile.train, &opts, &req, &Silent)?;
        let apply = coord.reduce(&[p], &opts)?;
        tile.fit.apply(&tile.train, &opts, &apply)?;
        steps.push(t.elapsed().as_secs_f64());
    }
    let mean = steps.iter().sum::<f64>() / steps.len().max(1) as f64;
    println!(
        "{{\"tile\": {k}, \"tiles\": {n}, \"rect\": {}, \"texels\": {}, \"observations\": {}, \"read_s\": {read:.2}, \"start_s\": {start:.2}, \"step_s\": {mean:.3}, \"steps\": {steps:?}, \"parallel\": {}}}",
        serde_json::to_string(&rect)?,
        tile.train.len(),
        tile.train.obs.len(),
        cfg!(feature = "parallel")
    );
    Ok(())
}
