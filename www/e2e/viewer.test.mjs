// End-to-end tests of the page in headless Chromium (playwright-core driving
// /usr/bin/chromium), on WebGPU (SwiftShader) and on WebGL2 (ANGLE/SwiftShader):
// the demo loads and shows the leaf — compared with the native renderer's image of the
// same view (LAMINA_DEMO_REF, made by `cargo run -p lamina-web --example render_demo`);
// a malformed bundle shows its error; the layered view converges; no request leaves
// 127.0.0.1. Run by scripts/test.sh after `cargo xtask www`.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import http from "node:http";
import fs from "node:fs";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const WWW = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const REF = process.env.LAMINA_DEMO_REF;
const [REF_W, REF_H] = [400, 300];
const BASE_FLAGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
  "--disable-sync", "--no-first-run", "--disable-quic"];
const WEBGPU_FLAGS = ["--enable-unsafe-webgpu", "--enable-features=Vulkan", "--use-vulkan=swiftshader",
  "--use-angle=swiftshader"];
const TYPES = { ".html": "text/html", ".js": "text/javascript", ".wasm": "application/wasm" };

let server;
let base;

before(async () => {
  server = http.createServer((req, res) => {
    const url = new URL(req.url, "http://x");
    const rel = url.pathname === "/" ? "index.html" : url.pathname.slice(1);
    const file = path.resolve(WWW, rel);
    if (!file.startsWith(WWW) || rel.includes("..") || !fs.existsSync(file) || !fs.statSync(file).isFile()) {
      res.writeHead(404).end("not found");
      return;
    }
    res.writeHead(200, { "Content-Type": TYPES[path.extname(file)] ?? "application/octet-stream" });
    res.end(fs.readFileSync(file));
  });
  await new Promise((ok) => server.listen(0, "127.0.0.1", ok));
  base = `http://127.0.0.1:${server.address().port}/`;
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
    const args = tier === "WebGPU" ? [...BASE_FLAGS, ...WEBGPU_FLAGS] : BASE_FLAGS;
    const browser = await chromium.launch({ executablePath: "/usr/bin/chromium", args, headless: true });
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
