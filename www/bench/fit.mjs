// A layered refinement in the real page with every worker busy (BENCHMARKS.md), run by
// hand after `cargo xtask www`:
//
//   node www/bench/fit.mjs BUNDLE.lamina MATERIAL.laminamat [iterations] [workers] [every]
//
// Serves www/ on 127.0.0.1, opens it in headless /usr/bin/chromium (playwright-core, the
// WebGL2 tier: the fit runs in wasm on the CPU), hands both files to the page's fit panel
// and times, inside the page: the preparation (every worker reading the bundle, gathering
// its tile's observations, albedo mapping, the variance table), each iteration (wall time
// of a step of the pool, and each worker's compute time of its tile), and end to end.
// Checkpoints, the held-out error and the viewer's update run every `every` iterations
// (default: once, at the end). LAMINA_FIT_OPTIONS (JSON) overrides layered options. The viewer
// shows a texture (no progressive rendering to compete with the workers for the CPU).
import fs from "node:fs";
import path from "node:path";
import { serveWww, launch } from "../e2e/harness.mjs";

const [bundle, material, itArg = "20", workersArg = "8", everyArg] = process.argv.slice(2);
if (!bundle || !material) {
  console.error("usage: [LAMINA_FIT_OPTIONS=JSON] node www/bench/fit.mjs BUNDLE.lamina MATERIAL.laminamat [iterations] [workers] [every]");
  process.exit(2);
}
let overrides = null;
try {
  overrides = JSON.parse(process.env.LAMINA_FIT_OPTIONS ?? "null");
} catch (e) {
  console.error(`LAMINA_FIT_OPTIONS is not JSON: ${e.message}`);
  process.exit(2);
}
const { server, base } = await serveWww();
const browser = await launch("WebGL2");
try {
  const page = await browser.newPage();
  await page.goto(base);
  await page.waitForFunction(() => window.lamina && (window.lamina.ready || window.lamina.failed), null, { timeout: 180000 });
  // No GPU here: a texture view, so that the layered view's progressive rendering does not
  // take CPU from the workers.
  await page.evaluate(() => window.lamina.viewer.setView("texture:0"));
  // Layered options over the page's defaults, e.g. LAMINA_FIT_OPTIONS='{"samples":2}' (the
  // hook www/fit.js merges into the options it hands the workers).
  if (overrides) await page.evaluate((o) => { window.lamina.fitOptions = o; }, overrides);
  await page.fill("#fit-iterations", itArg);
  await page.fill("#fit-every", everyArg ?? itArg);
  await page.fill("#fit-workers", workersArg);
  await page.setInputFiles("#fit-bundle", bundle);
  await page.setInputFiles("#fit-material", material);
  const t0 = Date.now();
  await page.click("#fit-start");
  await page.waitForFunction(() => window.lamina.fit.done || window.lamina.fit.error, null, { timeout: 3600000 });
  const wall = (Date.now() - t0) / 1000;
  const r = await page.evaluate(() => {
    const f = window.lamina.fit;
    return { error: f.error, workers: f.workers, prepareMs: f.prepareMs, stepMs: f.stepMs, workerMs: f.workerMs, checkpointMs: f.checkpointMs,
      losses: f.losses, holdout: f.holdout, info: document.getElementById("fit-info").textContent,
      cores: navigator.hardwareConcurrency, endMs: f.endedAt - f.startedAt };
  });
  if (r.error) throw new Error(r.error);
  const mean = (a) => a.reduce((x, y) => x + y, 0) / a.length;
  const perWorker = r.workerMs[0].map((_, k) => mean(r.workerMs.map((w) => w[k])) / 1000);
  console.log(JSON.stringify({
    bundle: path.basename(bundle), material: path.basename(material), iterations: +itArg, workers: r.workers,
    cores: r.cores, info: r.info, prepare_s: r.prepareMs / 1000, iteration_s: mean(r.stepMs) / 1000,
    worker_compute_s: perWorker, end_to_end_s: r.endMs / 1000, wall_s: wall,
    checkpoint_s: ["holdout", "save", "viewer"].map((k) => mean(r.checkpointMs.map((c) => c[k])) / 1000),
    every: +(everyArg ?? itArg), loss_first: r.losses[0], loss_last: r.losses[r.losses.length - 1], holdout: r.holdout,
  }, null, 1));
} finally {
  await browser.close();
  server.close();
}
