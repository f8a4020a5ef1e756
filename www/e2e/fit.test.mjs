// End-to-end test of the page's fits in Web Workers (headless Chromium via playwright-core,
// the WebGL2 tier only: the fit runs in wasm on the CPU, the tier only changes the viewer).
// Inputs from scripts/test.sh: LAMINA_FIT_BUNDLE (a `lamina simulate` bundle with held-out
// captures), LAMINA_FIT_MATERIAL (a basic material of the same leaf to refine),
// LAMINA_HELDOUT_BUNDLE (every capture held out: the workers' error must be shown). Checks: a
// short fit runs in a pool of workers, its loss falls, the held-out RMSE is shown and the
// viewer shows the refined textures; a reload mid-fit offers to resume from the last
// checkpoint in IndexedDB and the fit continues from its iteration; cancel stops it; the
// refined .laminamat and .glb download (written to LAMINA_FIT_OUT, where the script
// checks them with `lamina validate` and the glTF validator); a worker's error is shown;
// no request leaves 127.0.0.1.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import fs from "node:fs";
import path from "node:path";
import { serveWww, launch } from "./harness.mjs";

const { LAMINA_FIT_BUNDLE: BUNDLE, LAMINA_FIT_MATERIAL: MATERIAL, LAMINA_HELDOUT_BUNDLE: HELDOUT, LAMINA_FIT_OUT: OUT } = process.env;

let server, base;
before(async () => {
  ({ server, base } = await serveWww());
});
after(() => server.close());

const fitState = (page) => page.evaluate(() => {
  const f = window.lamina.fit;
  return { iteration: f.iteration, iterations: f.iterations, losses: f.losses, phase: f.phase, running: f.running,
    checkpoints: f.checkpoints, holdout: f.holdout, error: f.error, workers: f.workers, resumable: f.resumable,
    resumedFrom: f.resumedFrom, viewerUpdates: f.viewerUpdates ?? 0, stepMs: f.stepMs, start: f.start };
});

async function ready(page) {
  await page.waitForFunction(() => window.lamina && (window.lamina.ready || window.lamina.failed), null, { timeout: 180000 });
  const failed = await page.evaluate(() => window.lamina.failed);
  assert.equal(failed, undefined, `page failed: ${failed}`);
}

const mean = (a) => a.reduce((x, y) => x + y, 0) / a.length;

test("fit in Web Workers: loss falls, held-out RMSE, resume after reload, cancel, downloads, local only",
  { timeout: 900000, skip: BUNDLE && MATERIAL ? false : "LAMINA_FIT_BUNDLE / LAMINA_FIT_MATERIAL not set" }, async () => {
    const browser = await launch("WebGL2");
    const requests = [];
    try {
      const context = await browser.newContext({ acceptDownloads: true, viewport: { width: 1300, height: 900 } });
      context.on("request", (r) => requests.push(r.url()));
      const page = await context.newPage();
      page.on("worker", (w) => w.on("console", () => {}));
      await page.goto(base);
      await ready(page);

      // On a machine without a GPU the layered view's progressive rendering would compete
      // with the workers for the CPU: show a texture instead (no accumulation).
      await page.evaluate(() => window.lamina.viewer.setView("texture:0"));

      // A bundle with nothing to fit: the workers refuse it, and the page says so.
      if (HELDOUT) {
        await page.setInputFiles("#fit-bundle", HELDOUT);
        await page.setInputFiles("#fit-material", MATERIAL);
        await page.click("#fit-start");
        await page.waitForSelector("#error.shown", { timeout: 120000 });
        const msg = await page.textContent("#error");
        assert.match(msg, /fit worker \d+: fit start: every capture is held out/, msg);
      }

      // A fit of 400 iterations, checkpoints every 5; reloaded after the second.
      await page.fill("#fit-iterations", "400");
      await page.fill("#fit-every", "5");
      await page.setInputFiles("#fit-bundle", BUNDLE);
      await page.setInputFiles("#fit-material", MATERIAL);
      await page.click("#fit-start");
      await page.waitForFunction(() => window.lamina.fit.checkpoints >= 2 || window.lamina.fit.error, null, { timeout: 600000 });
      const mid = await fitState(page);
      assert.equal(mid.error, null, `fit error: ${mid.error}`);
      assert.ok(mid.workers >= 1, `${mid.workers} workers`);
      // The start was chosen over the tiles' summed scores: this material (a basic truth,
      // no fit record) offers its own globals alone, scored.
      assert.equal(mid.start.chosen, 0, JSON.stringify(mid.start));
      assert.equal(mid.start.relative_errors.length, 1, JSON.stringify(mid.start));
      assert.ok(mid.start.relative_errors[0] > 0 && mid.start.relative_errors[0] < 10, JSON.stringify(mid.start));
      assert.ok(mid.iteration >= 10 && mid.iteration < 400, `iteration ${mid.iteration}`);
      assert.ok(mid.holdout.length >= 2, "held-out RMSE measured");
      assert.match(await page.textContent("#fit-holdout"), /held-out relative RMSE \d\.\d{4}/);
      assert.ok(mid.viewerUpdates >= 1, "the viewer got the refined textures");
      const loaded = await page.evaluate(() => JSON.parse(window.lamina.viewer.models()).loaded);
      assert.ok(loaded.includes("layered"), `viewer models ${loaded}`);
      console.log(`  ${mid.workers} workers; ${mean(mid.stepMs).toFixed(0)} ms per iteration; loss ${mid.losses[0].toFixed(5)} → ${mid.losses[mid.losses.length - 1].toFixed(5)}; held-out ${mid.holdout.map((h) => h.rmse.toFixed(4)).join(", ")}`);

      // Reload mid-fit: the page offers to resume from the last checkpoint.
      await page.reload();
      await ready(page);
      await page.waitForFunction(() => window.lamina.fit && window.lamina.fit.resumable, null, { timeout: 30000 });
      const saved = (await fitState(page)).resumable;
      assert.ok(saved.iteration >= 10 && saved.iteration % 5 === 0 && saved.iteration <= mid.iteration + 5, `saved at ${saved.iteration}`);
      assert.match(await page.textContent("#fit-resume"), new RegExp(`iteration ${saved.iteration} of 400`));
      await page.click("#fit-resume");
      await page.evaluate(() => window.lamina.viewer.setView("texture:0"));
      await page.waitForFunction((it) => window.lamina.fit.iteration >= it + 10 || window.lamina.fit.error, saved.iteration, { timeout: 600000 });
      const res = await fitState(page);
      assert.equal(res.error, null, `fit error after resume: ${res.error}`);
      assert.equal(res.resumedFrom, saved.iteration);
      assert.deepEqual(res.start, mid.start, "the start's record survives the reload");
      assert.ok(res.losses.length === res.iteration, `${res.losses.length} losses at iteration ${res.iteration}`);

      // Cancel: stops after the current step, before the end.
      await page.click("#fit-cancel");
      await page.waitForFunction(() => window.lamina.fit.phase === "cancelled", null, { timeout: 120000 });
      const end = await fitState(page);
      assert.equal(end.phase, "cancelled");
      assert.ok(end.iteration < 400, `cancelled at ${end.iteration}`);
      const l = end.losses;
      assert.ok(mean(l.slice(-3)) < 0.8 * mean(l.slice(0, 3)), `loss ${mean(l.slice(0, 3))} → ${mean(l.slice(-3))}`);
      // The cancelled fit stays resumable.
      assert.ok(end.resumable && end.resumable.iteration === end.iteration, `resumable ${JSON.stringify(end.resumable)}`);

      // Downloads.
      const grab = async (id, name) => {
        const [dl] = await Promise.all([page.waitForEvent("download", { timeout: 300000 }), page.click(id)]);
        const file = path.join(OUT ?? fs.mkdtempSync("/tmp/lamina-fit-"), name);
        await dl.saveAs(file);
        return fs.readFileSync(file);
      };
      const mat = await grab("#fit-dl-mat", "refined.laminamat");
      assert.equal(mat.subarray(0, 2).toString(), "PK");
      const glb = await grab("#fit-dl-glb", "refined.glb");
      assert.equal(glb.subarray(0, 4).toString(), "glTF");
      const errors = await page.evaluate(() => window.lamina.errors);
      assert.ok(!errors.some((e) => /fit worker/.test(e) && !/held out/.test(e)), `errors: ${errors}`);
    } finally {
      await browser.close();
    }
    const outside = requests.filter((u) => !u.startsWith(base) && !u.startsWith("blob:") && !u.startsWith("data:"));
    assert.deepEqual(outside, [], "requests left 127.0.0.1");
    assert.ok(requests.some((u) => u.endsWith("fit-worker.js")), "the worker script was loaded");
  });
