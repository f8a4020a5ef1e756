// End-to-end tests of the page in headless Chromium (playwright-core driving
// /usr/bin/chromium), on WebGPU (SwiftShader) and on WebGL2 (ANGLE/SwiftShader):
// the demo loads and shows the leaf — compared with the native renderer's image of the
// same view (LAMINA_DEMO_REF, made by `cargo run -p lamina-web --example render_demo`);
// a malformed bundle shows its error; the layered view converges; compare mode on bundles
// made by `lamina simulate`, checked against `lamina render`; no request leaves 127.0.0.1.
// Every test runs on both tiers. Run by scripts/test.sh after `cargo xtask www`.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import fs from "node:fs";
import path from "node:path";
import { serveWww, launch } from "./harness.mjs";

const REF = process.env.LAMINA_DEMO_REF;
const [REF_W, REF_H] = [400, 300];

let server;
let base;

before(async () => {
  ({ server, base } = await serveWww());
});

after(() => server.close());

/// Mean absolute RGB difference and the share of pixels within `tol` on every channel.
function compare(a, b, tol) {
  let sum = 0, within = 0;
  const n = a.length / 4;
  for (let p = 0; p < n; p++) {
    let worst = 0;
    for (let c = 0; c < 3; c++) {
      const d = Math.abs(a[4 * p + c] - b[4 * p + c]);
      sum += d;
      worst = Math.max(worst, d);
    }
    if (worst <= tol) within++;
  }
  return { mad: sum / (3 * n), within: within / n };
}

async function shot(page) {
  return Buffer.from(await page.evaluate(async () => Array.from(await window.lamina.viewer.screenshot())));
}

async function resize(page, w, h) {
  await page.evaluate(([w, h]) => {
    const c = document.getElementById("view");
    c.width = w; c.height = h;
    window.lamina.viewer.resize(w, h);
  }, [w, h]);
}

for (const tier of ["WebGPU", "WebGL2"]) {
  test(`${tier}: demo, reference image, bad upload, convergence, local only`, { timeout: 600000 }, async () => {
    const browser = await launch(tier);
    const requests = [];
    try {
      const page = await browser.newPage({ viewport: { width: 1200, height: 800 } });
      page.on("request", (r) => requests.push(r.url()));
      await page.goto(base);
      await page.waitForFunction(() => window.lamina && (window.lamina.ready || window.lamina.failed),
        null, { timeout: 180000 });
      const st = await page.evaluate(() => ({ ready: window.lamina.ready, failed: window.lamina.failed,
        backend: window.lamina.backend }));
      assert.equal(st.failed, undefined, `page failed: ${st.failed}`);
      assert.equal(st.backend, tier);

      // The demo leaf in the basic model (exact, deterministic) against the native render.
      await page.evaluate(() => window.lamina.viewer.showModel("basic"));
      await resize(page, REF_W, REF_H);
      const img = await shot(page);
      assert.equal(img.length, REF_W * REF_H * 4);
      // The leaf covers part of the view, green dominating red and blue there.
      let leaf = 0, green = 0;
      for (let p = 0; p < REF_W * REF_H; p++) {
        const [r, g, b] = [img[4 * p], img[4 * p + 1], img[4 * p + 2]];
        const bg = Math.abs(r - 28) + Math.abs(g - 31) + Math.abs(b - 36) < 12;
        if (!bg) { leaf++; if (g >= r && g >= b) green++; }
      }
      const cover = leaf / (REF_W * REF_H);
      assert.ok(cover > 0.08 && cover < 0.6, `leaf covers ${cover}`);
      assert.ok(green / leaf > 0.8, `green share ${green / leaf}`);
      if (REF) {
        const ref = fs.readFileSync(REF);
        const { mad, within } = compare(img, ref, 12);
        console.log(`${tier}: vs native render: mean |Δ| ${mad.toFixed(3)} / 255, ${(100 * within).toFixed(2)}% within 12`);
        // Stated tolerance: rasterisers differ only along silhouette and texel edges.
        assert.ok(mad < 3 && within > 0.97, `mean |Δ| ${mad}, within ${within}`);
      }

      // A malformed bundle shows its error, naming the file.
      await page.setInputFiles("#file", { name: "broken.lamina", mimeType: "application/zip",
        buffer: Buffer.from("this is not a zip archive") });
      await page.waitForSelector("#error.shown", { timeout: 30000 });
      const msg = await page.textContent("#error");
      assert.match(msg, /^broken\.lamina: /);

      // The layered view converges: two late frames differ less than two early ones.
      await page.evaluate(() => window.lamina.viewer.showModel("layered"));
      await resize(page, 160, 120);
      const a1 = await shot(page);
      const a2 = await shot(page);
      for (let k = 0; k < 40; k++) await shot(page);
      const b1 = await shot(page);
      const b2 = await shot(page);
      const early = compare(a1, a2, 0).mad, late = compare(b1, b2, 0).mad;
      const samples = await page.evaluate(() => window.lamina.viewer.samples());
      console.log(`${tier}: layered frame-to-frame |Δ| early ${early.toFixed(3)}, late ${late.toFixed(3)} (${samples} samples)`);
      assert.ok(samples >= 44, `samples ${samples}`);
      assert.ok(late < 0.5 * early, `early ${early}, late ${late}`);
    } finally {
      await browser.close();
    }
    const foreign = requests.filter((u) => !u.startsWith(base) && !u.startsWith("data:") && !u.startsWith("blob:"));
    assert.deepEqual(foreign, [], "requests left 127.0.0.1");
    assert.ok(requests.length > 0);
  });
}

// Compare mode on a bundle made by `lamina simulate` (scripts/test.sh passes LAMINA_SIM_BUNDLE,
// its ground truth LAMINA_SIM_TRUTH, and an unrelated material LAMINA_OTHER_MAT; a basic-model
// bundle LAMINA_BASIC_BUNDLE with its truth LAMINA_BASIC_TRUTH; and in LAMINA_RENDER_REFS,
// `lamina render` images of some of their captures with the bundles' photos and masks, as
// raw floats written by web/examples/capture_ref.rs).
const SIM = process.env.LAMINA_SIM_BUNDLE, TRUTH = process.env.LAMINA_SIM_TRUTH, OTHER = process.env.LAMINA_OTHER_MAT;
const BASIC = process.env.LAMINA_BASIC_BUNDLE, BASIC_TRUTH = process.env.LAMINA_BASIC_TRUTH;
const REFS = process.env.LAMINA_RENDER_REFS;
const SPP = 4;

/// A capture_ref file: a JSON line {width, height, camera, light, spp, seed}, then the
/// photo and the `lamina render` image (f32 RGB, little-endian) and the mask (u8).
function readRef(name) {
  const buf = fs.readFileSync(path.join(REFS, `${name}.bin`));
  const nl = buf.indexOf(10);
  const head = JSON.parse(buf.subarray(0, nl).toString());
  const n = head.width * head.height, at = nl + 1;
  assert.equal(buf.length, at + 25 * n, `${name}.bin: size`);
  const rgb = (off) => { const v = new Float32Array(3 * n); for (let i = 0; i < 3 * n; i++) v[i] = buf.readFloatLE(off + 4 * i); return v; };
  return { ...head, photo: rgb(at), render: rgb(at + 12 * n), mask: Array.from(buf.subarray(at + 24 * n), (m) => (m ? 1 : 0)) };
}

/// Relative RMSE as compare.rs defines it: sqrt(Σ(render − photo)² / Σ photo²) over the
/// masked pixels and the three channels (an independent implementation).
function relRmse(photo, render, mask) {
  let se = 0, ss = 0;
  for (let p = 0; p < mask.length; p++) {
    if (!mask[p]) continue;
    for (let c = 0; c < 3; c++) {
      const [a, b] = [photo[3 * p + c], render[3 * p + c]];
      se += (b - a) ** 2; ss += a * a;
    }
  }
  return Math.sqrt(se / ss);
}

/// The page's compare result (its reported RMSE `r`, its linear photo, render and mask)
/// against `lamina render`'s image `ref` of the same capture. `exact`: the same seed and
/// spp and the basic model, so the two renders are the same computation and must agree to
/// rounding; otherwise independent seeds at the same spp, and the checks are statistical.
async function checkAgainstRender(page, label, r, ref, exact) {
  const get = (w) => page.evaluate((w) => Array.from(window.lamina.viewer.compareLinear(w)), w);
  const [photo, render, mask] = [await get("photo"), await get("render"), await get("mask")];
  assert.deepEqual([r.width, r.height, r.scale, r.spp], [ref.width, ref.height, 1, ref.spp], `${label}: size, spp`);
  assert.deepEqual([r.camera, r.light], [ref.camera, ref.light]);
  // The page shows the bundle's photo and mask as lamina-core decodes them natively.
  assert.ok(photo.every((v, i) => v === ref.photo[i]), `${label}: the page's photo differs from the bundle's`);
  assert.deepEqual(mask, ref.mask, `${label}: mask`);
  assert.equal(mask.reduce((a, b) => a + b, 0), r.pixels);
  // The RMSE the page reports is that of its photo and render.
  const own = relRmse(photo, render, mask);
  assert.ok(Math.abs(own - r.rmse) <= 1e-9 * r.rmse, `${label}: reported RMSE ${r.rmse}, recomputed ${own}`);
  const native = relRmse(ref.photo, ref.render, mask);
  if (exact) {
    let worst = 0, scale = 0;
    for (let i = 0; i < render.length; i++) scale = Math.max(scale, Math.abs(ref.render[i]));
    for (let i = 0; i < render.length; i++) {
      worst = Math.max(worst, Math.abs(render[i] - ref.render[i]) / (Math.abs(ref.render[i]) + 1e-6 * scale));
    }
    console.log(`${label}: page render vs lamina render (same seed, ${ref.spp} spp): worst relative |Δ| ${worst.toExponential(2)}; ` +
      `RMSE page ${r.rmse.toFixed(6)}, from lamina render ${native.toFixed(6)}`);
    // Stated tolerance: f32 rounding and wasm's vs the platform's libm (a few ulp of f64).
    assert.ok(worst < 1e-5, `${label}: worst relative difference ${worst}`);
    assert.ok(Math.abs(r.rmse - native) <= 1e-5 * native, `${label}: RMSE page ${r.rmse}, lamina render ${native}`);
    return;
  }
  // Independent renders A (page) and B (lamina render) of the same estimator at the same
  // spp: per pixel i, e_i = Σ_c (A − P)² − (B − P)² has mean 0 (P the photo), and the e_i
  // are independent (each pixel has its own random stream), so D = Σ e_i = Q·(rmse_A² −
  // rmse_B²) (Q = Σ P²) has standard error sqrt(Σ e_i²). The same for the bias of A − B per
  // channel. Stated tolerance: 5 standard errors.
  let d = 0, d2 = 0, q = 0;
  const bias = [0, 0, 0], bias2 = [0, 0, 0];
  for (let p = 0; p < mask.length; p++) {
    if (!mask[p]) continue;
    let e = 0;
    for (let c = 0; c < 3; c++) {
      const [a, b, ph] = [render[3 * p + c], ref.render[3 * p + c], ref.photo[3 * p + c]];
      e += (a - ph) ** 2 - (b - ph) ** 2;
      q += ph * ph;
      bias[c] += a - b; bias2[c] += (a - b) ** 2;
    }
    d += e; d2 += e * e;
  }
  const z = d / Math.sqrt(d2), zc = bias.map((b, c) => b / Math.sqrt(bias2[c]));
  const sigma = Math.sqrt(d2) / q / (2 * native); // standard error of the RMSE difference
  console.log(`${label}: RMSE page ${r.rmse.toFixed(4)} (seed 1), from lamina render ${native.toFixed(4)} (seed ${ref.seed}), ` +
    `${ref.spp} spp: difference ${(r.rmse - native).toFixed(4)} ± ${sigma.toFixed(4)} (z ${z.toFixed(2)}); ` +
    `page − lamina render mean per channel z ${zc.map((v) => v.toFixed(2)).join(", ")}`);
  assert.ok(Math.abs(z) < 5, `${label}: RMSE page ${r.rmse}, lamina render ${native}, z ${z}`);
  assert.ok(zc.every((v) => Math.abs(v) < 5), `${label}: page render biased against lamina render, z ${zc}`);
}

// Clicks through the DOM: Playwright's actionability wait ("stable" over two animation
// frames) can starve while the layered view keeps SwiftShader busy.
async function press(page, sel) {
  await page.evaluate((sel) => document.querySelector(sel).click(), sel);
}

async function upload(page, file) {
  const n = await page.evaluate(() => window.lamina.loads.length);
  await page.setInputFiles("#file", file);
  await page.waitForFunction((n) => window.lamina.loads.length > n || document.getElementById("error").textContent,
    n, { timeout: 60000 });
  const e = await page.textContent("#error");
  assert.equal(e, "", `upload of ${file} failed: ${e}`);
}

async function runCompare(page, index, spp = SPP) {
  const runs = await page.evaluate(() => window.lamina.compare.runs);
  await page.selectOption("#capture", String(index));
  await page.fill("#cmp-spp", String(spp));
  await press(page, "#cmp-run");
  await page.waitForFunction((r) => window.lamina.compare.runs > r || document.getElementById("error").textContent,
    runs, { timeout: 300000 });
  assert.equal(await page.textContent("#error"), "");
  return page.evaluate(() => window.lamina.compare.result);
}

async function canvasPixels(page) {
  return page.evaluate(() => {
    const c = document.getElementById("cmp-canvas");
    return Array.from(c.getContext("2d").getImageData(0, 0, c.width, c.height).data);
  });
}

for (const tier of ["WebGPU", "WebGL2"]) test(`${tier}: compare mode: simulated bundles, their truth, lamina render, an unrelated material`, { skip: !SIM, timeout: 600000 }, async () => {
  const browser = await launch(tier);
  const requests = [];
  try {
    const page = await browser.newPage({ viewport: { width: 1200, height: 900 } });
    page.on("request", (r) => requests.push(r.url()));
    await page.goto(base);
    await page.waitForFunction(() => window.lamina && (window.lamina.ready || window.lamina.failed), null, { timeout: 180000 });
    assert.equal(await page.evaluate(() => window.lamina.failed), undefined);
    assert.equal(await page.evaluate(() => window.lamina.backend), tier);
    // Compare mode does not draw on the canvas: keep the viewer's progressive layered view
    // small so it does not starve the page (WebGL2 on SwiftShader draws on the main thread).
    await resize(page, 40, 30);

    await upload(page, SIM);
    const caps = JSON.parse(await page.evaluate(() => window.lamina.viewer.captures()));
    assert.ok(caps.length >= 2, `captures: ${caps.length}`);
    assert.equal(await page.isVisible("#capture"), true);
    // A front-lit and a back-lit (transmission) capture seen from the front.
    const front = caps.find((c) => c.camera_side === "front" && c.light_side === "front");
    const back = caps.find((c) => c.camera_side === "front" && c.light_side === "back");
    assert.ok(front && back, "the paper rig has front- and back-lit captures");

    // With the truth only Monte Carlo noise remains (the photo has 16 spp, the render
    // `spp`, same per-sample variance a per pixel): RMSE² ∝ a·(1/spp + 1/16), so going
    // from 4 to 16 spp divides RMSE² by (1/4 + 1/16)/(2/16) = 2.5 — a wrong material's
    // bias would not fall. Stated tolerance: ratio of RMSE² in [0.3, 0.55] (prediction 0.4).
    await upload(page, TRUTH);
    const rmse = {};
    for (const c of [back, front]) {
      const r16 = await runCompare(page, c.index, 16);
      const r4 = await runCompare(page, c.index, SPP);
      const ratio = (r16.rmse / r4.rmse) ** 2;
      console.log(`${tier}: compare ${c.camera}/${c.light} with the truth (${r4.model}): relative RMSE ${r4.rmse.toFixed(4)} at ${SPP} spp, ` +
        `${r16.rmse.toFixed(4)} at 16 spp (RMSE² ratio ${ratio.toFixed(3)}, noise-only prediction 0.4), ` +
        `${r4.width}×${r4.height}, ${r4.pixels} object pixels, ${Math.round(r4.ms)} ms`);
      assert.ok(ratio > 0.3 && ratio < 0.55, `${c.camera}/${c.light}: RMSE² ratio ${ratio}`);
      rmse[c.light_side] = r4.rmse;
    }
    // The page's render and RMSE against `lamina render` of the same captures.
    if (REFS) {
      for (const c of [front, back]) {
        const ref = readRef(`sim_${c.camera}_${c.light}`);
        await checkAgainstRender(page, `${tier} ${c.camera}/${c.light} (layered)`, await runCompare(page, c.index, ref.spp), ref, false);
      }
    }
    // Absolute bound, front-lit at 4 spp: simulate reports ~19 % noise per pixel at 16 spp,
    // so ~22 % per pixel for photo and render together weighted by brightness... less on
    // the bright texels that dominate the RMS: measured 0.14 here; bound 0.3.
    const truth = await runCompare(page, front.index, SPP);
    assert.equal(truth.spp, SPP);
    assert.ok(truth.pixels > 200, `object pixels ${truth.pixels}`);
    assert.match(await page.textContent("#rmse"), new RegExp(`relative RMSE ${truth.rmse.toFixed(4)} `));
    assert.ok(truth.rmse < 0.3, `truth RMSE ${truth.rmse}`);
    const cap = front;

    // Photo and render on the canvas: both show the object, and look alike.
    const photo = await canvasPixels(page);
    await press(page, "#cmp-render");
    const render = await canvasPixels(page);
    assert.equal(photo.length, truth.width * truth.height * 4);
    const lit = (px) => { let s = 0; for (let k = 0; k < px.length; k += 4) s += px[k] + px[k + 1] + px[k + 2]; return s / (px.length / 4); };
    assert.ok(lit(photo) > 5 && lit(render) > 5, `photo ${lit(photo)}, render ${lit(render)}`);
    const d = compare(photo, render, 40);
    console.log(`${tier}: compare: tone-mapped photo vs render mean |Δ| ${d.mad.toFixed(2)} / 255, ${(100 * d.within).toFixed(1)}% within 40`);
    assert.ok(d.within > 0.8, `within ${d.within}`);
    // Flip alternates between the two.
    await press(page, "#cmp-flip");
    const seen = new Set();
    for (let k = 0; k < 20 && seen.size < 2; k++) {
      seen.add(await page.evaluate(() => window.lamina.compare.shown));
      await page.waitForTimeout(200);
    }
    assert.deepEqual([...seen].sort(), ["photo", "render"]);
    await press(page, "#cmp-error");
    assert.equal(await page.evaluate(() => window.lamina.compare.shown), "error");
    if (process.env.LAMINA_SHOT_DIR) {
      await page.screenshot({ path: path.join(process.env.LAMINA_SHOT_DIR, "compare-truth.png"), fullPage: true });
      for (const m of ["photo", "render", "error"]) {
        await press(page, `#cmp-${m}`);
        await page.locator("#compare-box").screenshot({ path: path.join(process.env.LAMINA_SHOT_DIR, `compare-${m}.png`) });
      }
    }

    // An unrelated material (a basic-model sheet of paper): clearly larger.
    await upload(page, OTHER);
    const other = await runCompare(page, cap.index);
    console.log(`${tier}: compare ${cap.camera}/${cap.light} with another material (${other.model}): relative RMSE ${other.rmse.toFixed(4)}`);
    assert.equal(other.pixels, truth.pixels, "the RMSE is over the bundle's mask");
    assert.ok(other.rmse > 2 * truth.rmse && other.rmse > 0.5, `other ${other.rmse}, truth ${truth.rmse}`);
    // Its error is bias, not noise: it does not fall with more samples.
    const other16 = await runCompare(page, cap.index, 16);
    assert.ok((other16.rmse / other.rmse) ** 2 > 0.8, `other: ${other.rmse} at ${SPP} spp, ${other16.rmse} at 16`);

    // A basic-model bundle and its truth: the page renders exactly what `lamina render` does.
    if (REFS && BASIC) {
      await upload(page, BASIC);
      await upload(page, BASIC_TRUTH);
      const bcaps = JSON.parse(await page.evaluate(() => window.lamina.viewer.captures()));
      const bf = bcaps.find((c) => c.camera_side === "front" && c.light_side === "front");
      const ref = readRef(`basic_${bf.camera}_${bf.light}`);
      assert.equal(ref.seed, 1, "the page renders with seed 1");
      const r = await runCompare(page, bf.index, ref.spp);
      assert.equal(r.model, "basic");
      await checkAgainstRender(page, `${tier} ${bf.camera}/${bf.light} (basic)`, r, ref, true);
    }
  } finally {
    await browser.close();
  }
  const foreign = requests.filter((u) => !u.startsWith(base) && !u.startsWith("data:") && !u.startsWith("blob:"));
  assert.deepEqual(foreign, [], "requests left 127.0.0.1");
});
