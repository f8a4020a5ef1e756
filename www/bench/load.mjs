// Load time of a capture bundle in the real page (BENCHMARKS.md), run by hand after
// `cargo xtask www`:
//
//   node www/bench/load.mjs BUNDLE.lamina [WebGPU|WebGL2] [runs]
//
// Serves www/ on 127.0.0.1, opens it in headless /usr/bin/chromium (playwright-core; the
// WebGPU flags as in e2e/), waits for the demo, then hands the bundle to the page's file
// input `runs` times (default 3) and times, inside the page, from the input's `change`
// event (what a drop or the file picker triggers) to the compare-mode capture list being
// filled (the bundle read, unzipped, validated, its EXR images and PNG masks decoded). It
// then splits one load: `File.arrayBuffer()`, and lamina-web's `checkUpload` (unzip +
// validation + decoding, the same parse as `loadFile`).
import fs from "node:fs";
import path from "node:path";
import { serveWww, launch } from "../e2e/harness.mjs";

const [bundle, tier = "WebGPU", runsArg = "3"] = process.argv.slice(2);
if (!bundle || !["WebGPU", "WebGL2"].includes(tier)) {
  console.error("usage: node www/bench/load.mjs BUNDLE.lamina [WebGPU|WebGL2] [runs]");
  process.exit(2);
}
const { server, base } = await serveWww();

const browser = await launch(tier);
try {
  const page = await browser.newPage({ viewport: { width: 1200, height: 800 } });
  await page.goto(base);
  await page.waitForFunction(() => window.lamina && (window.lamina.ready || window.lamina.failed), null,
    { timeout: 180000 });
  const st = await page.evaluate(() => ({ failed: window.lamina.failed, backend: window.lamina.backend,
    adapter: window.lamina.viewer?.adapter() }));
  if (st.failed) throw new Error(`page failed: ${st.failed}`);
  if (st.backend !== tier) throw new Error(`asked for ${tier}, the page runs ${st.backend}`);
  // The view is not what is measured: keep the progressive layered demo small.
  await page.evaluate(() => {
    const c = document.getElementById("view");
    c.width = 40; c.height = 30;
    window.lamina.viewer.resize(40, 30);
  });
  // In-page clock: `change` on the file input, then the capture list filled.
  await page.evaluate(() => {
    const t = (window.__load = { start: [], ready: [] });
    document.getElementById("file").addEventListener("change", () => t.start.push(performance.now()), true);
    new MutationObserver(() => {
      if (document.getElementById("capture").options.length) t.ready.push(performance.now());
    }).observe(document.getElementById("capture"), { childList: true });
  });
  const size = fs.statSync(bundle).size;
  console.log(`${path.basename(bundle)}: ${size} bytes; ${tier} (${st.adapter}); ${base}`);
  const runs = Math.max(1, Number(runsArg) || 3);
  for (let k = 0; k < runs; k++) {
    // A new selection each time (the same file again fires no `change` otherwise).
    await page.evaluate(() => { document.getElementById("capture").innerHTML = ""; document.getElementById("file").value = ""; });
    const n = await page.evaluate(() => window.__load.ready.length);
    await page.setInputFiles("#file", bundle);
    await page.waitForFunction((n) => window.__load.ready.length > n || document.getElementById("error").textContent,
      n, { timeout: 300000, polling: 100 });
    const err = await page.textContent("#error");
    if (err) throw new Error(`upload failed: ${err}`);
    const { start, ready } = await page.evaluate(() => window.__load);
    const captures = await page.evaluate(() => JSON.parse(window.lamina.viewer.captures()).length);
    console.log(`run ${k + 1}: change → capture list ready ${(ready.at(-1) - start.at(-1)).toFixed(0)} ms (${captures} captures)`);
  }
  const split = await page.evaluate(async () => {
    const f = document.getElementById("file").files[0];
    const t0 = performance.now();
    const bytes = new Uint8Array(await f.arrayBuffer());
    const t1 = performance.now();
    const { checkUpload } = await import("./pkg/lamina_web.js");
    const t2 = performance.now();
    checkUpload(f.name, bytes);
    const t3 = performance.now();
    return { read: t1 - t0, parse: t3 - t2 };
  });
  console.log(`split: File.arrayBuffer ${split.read.toFixed(0)} ms, checkUpload (unzip, validate, decode) ${split.parse.toFixed(0)} ms`);
} finally {
  await browser.close();
  server.close();
}
