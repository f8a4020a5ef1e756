// The page's fits: a pool of dedicated Web Workers (one wasm instance each, the compiled
// module posted to them; no SharedArrayBuffer), each holding one tile (a band of texture
// rows) of a layered refinement (lamina-web's FitWorker); the main thread holds the
// FitCoordinator (the globals) and only passes messages and draws. Start: every worker
// gathers its tile and scores the start candidates ("prepare"), chooseStart picks from the
// summed scores, every worker begins there ("begin"). Per step: every
// worker's partial sums → the coordinator's reduction → every worker applies; the TV halo
// is the neighbours' border rows. Checkpoints (every tile's state and the coordinator's)
// go to IndexedDB every few steps with the inputs, so a reload offers to resume.
import { fitTiles, chooseStart, FitCoordinator } from "./pkg/lamina_web.js";

const $ = (id) => document.getElementById(id);
const DB = "lamina-fit", STORE = "kv";
const MAX_WORKERS = 8;

function db() {
  return new Promise((ok, fail) => {
    const r = indexedDB.open(DB, 1);
    r.onupgradeneeded = () => r.result.createObjectStore(STORE);
    r.onsuccess = () => ok(r.result);
    r.onerror = () => fail(r.error);
  });
}
async function dbOp(mode, f) {
  const d = await db();
  return new Promise((ok, fail) => {
    const tx = d.transaction(STORE, mode);
    const req = f(tx.objectStore(STORE));
    tx.oncomplete = () => { d.close(); ok(req && req.result); };
    tx.onerror = () => { d.close(); fail(tx.error); };
  });
}
const dbGet = (k) => dbOp("readonly", (s) => s.get(k));
const dbPut = (k, v) => dbOp("readwrite", (s) => s.put(v, k));
const dbDel = (k) => dbOp("readwrite", (s) => s.delete(k));

let wasmModule = null;
async function compiledModule() {
  if (!wasmModule) wasmModule = await WebAssembly.compileStreaming(fetch(new URL("./pkg/lamina_web_bg.wasm", import.meta.url)));
  return wasmModule;
}

/// A worker with promise-returning requests; a crash rejects everything pending.
class Tile {
  constructor(k, onCrash) {
    this.k = k;
    this.pending = new Map();
    this.next = 0;
    this.w = new Worker(new URL("./fit-worker.js", import.meta.url), { type: "module" });
    this.w.onmessage = (ev) => {
      const m = ev.data, p = this.pending.get(m.id);
      if (!p) return;
      this.pending.delete(m.id);
      if (m.error !== undefined) p.fail(new Error(`fit worker ${k}: ${m.error}`)); else p.ok(m);
    };
    this.w.onerror = (ev) => {
      ev.preventDefault();
      const e = new Error(`fit worker ${k} crashed: ${ev.message || "unknown error"}`);
      for (const p of this.pending.values()) p.fail(e);
      this.pending.clear();
      onCrash(e);
    };
  }
  call(type, body = {}, transfer = []) {
    const id = this.next++;
    return new Promise((ok, fail) => {
      this.pending.set(id, { ok, fail });
      this.w.postMessage({ id, type, ...body }, transfer);
    });
  }
  terminate() { this.w.terminate(); }
}

export function setupFit(app, showError) {
  const fit = {
    running: false, cancelled: false, iteration: 0, iterations: 0, losses: [], objective: [],
    holdout: [], stepMs: [], workerMs: [], checkpointMs: [], checkpoints: 0, workers: 0, phase: "idle", done: false,
    resumable: null, error: null, material: null, startedAt: 0,
  };
  app.fit = fit;
  let tiles = [], coord = null, inputs = null, tileRects = null;

  const setPhase = (phase, done, total) => {
    fit.phase = phase;
    $("fit-phase").textContent = phase;
    if (phase === "preparing") { $("fit-prep").max = total; $("fit-prep").value = done; }
    if (phase === "refining" || phase === "finished" || phase === "cancelled") {
      $("fit-prep").value = $("fit-prep").max;
      $("fit-iter").max = total; $("fit-iter").value = done;
    }
  };

  function drawLoss() {
    const c = $("fit-loss"), g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    const l = fit.losses.filter((v) => v > 0);
    if (l.length < 1) return;
    const lo = Math.log10(Math.min(...l)), hi = Math.log10(Math.max(...l)) + 1e-9;
    const x = (i) => 30 + (i / Math.max(1, fit.iterations - 1)) * (c.width - 36);
    const y = (v) => 8 + ((hi - Math.log10(v)) / Math.max(hi - lo, 1e-6)) * (c.height - 24);
    g.strokeStyle = "#39404a"; g.strokeRect(30, 8, c.width - 36, c.height - 24);
    g.strokeStyle = "#6cf"; g.beginPath();
    l.forEach((v, i) => (i ? g.lineTo(x(i), y(v)) : g.moveTo(x(i), y(v))));
    g.stroke();
    g.fillStyle = "#abc"; g.font = "11px system-ui";
    g.fillText(Math.max(...l).toPrecision(3), 0, 16);
    g.fillText(Math.min(...l).toPrecision(3), 0, c.height - 14);
    g.fillText("relative data loss (log) per iteration", 34, c.height - 3);
  }

  function fail(e) {
    const msg = e && e.message ? e.message : String(e);
    fit.error = msg;
    showError(msg);
    stopWorkers();
    fit.running = false;
    $("fit-start").disabled = false;
    $("fit-cancel").disabled = true;
    refreshResume();
  }

  function stopWorkers() {
    for (const t of tiles) t.terminate();
    tiles = [];
  }

  async function spawn(n) {
    const module = await compiledModule();
    let crashed = false;
    tiles = [...Array(n).keys()].map((k) => new Tile(k, (e) => { if (!crashed) { crashed = true; fail(e); } }));
    fit.workers = n;
    await Promise.all(tiles.map((t) => t.call("init", { module })));
  }

  async function checkpoint() {
    const states = await Promise.all(tiles.map((t) => t.call("state")));
    await dbPut("checkpoint", {
      iteration: coord.iteration(), iterations: coord.iterations(), coord: coord.state(),
      tiles: states.map((s) => s.state), rects: tileRects, losses: fit.losses, holdout: fit.holdout, start: fit.start ?? null,
      savedAt: Date.now(),
    });
    fit.checkpoints += 1;
  }

  async function measureHoldout() {
    // Two paths per quarter and estimate: the score is unbiased at any count, and over
    // ~10⁵ held-out observations 2 move it by < 1 % from 8 at a quarter of the cost
    // (BENCHMARKS.md, "Refining a fit in the page").
    const r = await Promise.all(tiles.map((t) => t.call("holdout", { samples: 2 })));
    const num = r.reduce((a, b) => a + b.num, 0), den = r.reduce((a, b) => a + b.den, 0);
    const n = r.reduce((a, b) => a + b.n, 0);
    if (n === 0 || den <= 0) { $("fit-holdout").textContent = "no held-out captures in this bundle"; return; }
    const rmse = Math.sqrt(num / den);
    fit.holdout.push({ iteration: coord.iteration(), rmse, n });
    $("fit-holdout").textContent = `held-out relative RMSE ${rmse.toFixed(4)} (texture space, ${n} observations, iteration ${coord.iteration()})`;
  }

  /// The current refined material (a .laminamat), built in worker 0.
  async function currentMaterial() {
    const parts = await Promise.all(tiles.map((t) => t.call("params")));
    const count = parts.reduce((a, p) => a + p.texels.length, 0);
    const texels = new Uint32Array(count), params = new Float64Array(12 * count);
    let o = 0;
    for (const p of parts) { texels.set(p.texels, o); params.set(p.params, 12 * o); o += p.texels.length; }
    const last = fit.holdout[fit.holdout.length - 1];
    const record = JSON.stringify({
      tool: "lamina page fit", phase: "layered", iterations: coord.iteration(), losses: fit.losses,
      holdout_rmse: last ? last.rmse : null, holdout_kind: "texture-space relative RMSE of held-out observations",
      workers: tiles.length, start: fit.start ?? null, globals_path: JSON.parse(coord.globalsPath()),
    });
    const r = await tiles[0].call("material", { material: inputs.material, texels, params, globals: coord.globals(), record },
      [texels.buffer, params.buffer]);
    fit.material = r.bytes;
    fit.materialAt = coord.iteration();
    return r.bytes;
  }

  async function showInViewer() {
    const bytes = await currentMaterial();
    app.viewer.loadFile("fit.laminamat", bytes);
    app.viewer.showModel("layered");
    app.refresh();
    fit.viewerUpdates = (fit.viewerUpdates ?? 0) + 1;
  }

  async function run() {
    fit.running = true;
    $("fit-cancel").disabled = false;
    $("fit-start").disabled = true;
    const every = Math.max(1, +$("fit-every").value || 5);
    fit.iterations = coord.iterations();
    setPhase("refining", coord.iteration(), fit.iterations);
    while (coord.iteration() < coord.iterations() && !fit.cancelled) {
      const t0 = performance.now();
      const partials = await Promise.all(tiles.map((t, k) => t.call("partial", { request: coord.request(k) })));
      fit.workerMs.push(partials.map((p) => p.ms));
      const apply = coord.reduce(`[${partials.map((p) => p.partial).join(",")}]`);
      const borders = await Promise.all(tiles.map((t) => t.call("apply", { apply })));
      borders.forEach((b, k) => coord.setBorder(k, b.border));
      fit.stepMs.push(performance.now() - t0);
      const p = JSON.parse(coord.progress());
      fit.losses = p.losses; fit.objective = p.objective; fit.iteration = p.iteration;
      $("fit-loss-v").textContent = `loss ${p.losses[p.losses.length - 1].toExponential(3)} · ${(fit.stepMs[fit.stepMs.length - 1] / 1000).toFixed(2)} s/iteration · ${tiles.length} workers`;
      setPhase("refining", p.iteration, p.iterations);
      drawLoss();
      if (p.iteration % every === 0 || p.iteration === p.iterations) {
        const c0 = performance.now();
        await measureHoldout();
        const c1 = performance.now();
        await checkpoint();
        const c2 = performance.now();
        await showInViewer();
        fit.checkpointMs.push({ holdout: c1 - c0, save: c2 - c1, viewer: performance.now() - c2 });
      }
    }
    $("fit-cancel").disabled = true;
    if (fit.cancelled) await checkpoint();
    else await dbDel("checkpoint");
    if (fit.materialAt !== coord.iteration()) await showInViewer();
    $("fit-downloads").hidden = false;
    fit.endedAt = performance.now();
    fit.running = false;
    $("fit-start").disabled = false;
    await refreshResume();
    setPhase(fit.cancelled ? "cancelled" : "finished", coord.iteration(), coord.iterations());
    fit.done = !fit.cancelled;
  }

  // A run's state, cleared for a fresh start or restored from a checkpoint (`carried`: the
  // loss and held-out curves, the iteration resumed from and the chosen start).
  function resetRun(carried) {
    Object.assign(fit, {
      cancelled: false, done: false, losses: [], holdout: [], stepMs: [], workerMs: [], checkpointMs: [],
      error: null, material: null, materialAt: -1, startedAt: performance.now(), resumedFrom: null, start: null,
    }, carried);
  }

  async function start() {
    const b = $("fit-bundle").files[0], m = $("fit-material").files[0];
    if (!b || !m) { showError("Choose a capture bundle (.lamina) and a fitted material (.laminamat) to refine."); return; }
    showError("");
    stopWorkers();
    resetRun({});
    try {
      const bundle = new Uint8Array(await b.arrayBuffer()), material = new Uint8Array(await m.arrayBuffer());
      const iterations = Math.max(1, +$("fit-iterations").value || 200);
      const options = JSON.stringify({ iterations, ...(app.fitOptions ?? {}) });
      const n = Math.max(1, Math.min(navigator.hardwareConcurrency || 2, MAX_WORKERS, +($("fit-workers").value || 99)));
      tileRects = JSON.parse(fitTiles(material, n));
      inputs = { bundle, material, options, names: [b.name, m.name] };
      await dbDel("checkpoint");
      await dbPut("inputs", inputs);
      setPhase("preparing", 0, tileRects.length);
      await spawn(tileRects.length);
      let ready = 0;
      // Each tile gathered and its start candidates scored (a basic material: its own
      // globals and the coarse ones its fit record holds); the summed scores choose the
      // start every tile begins at, as `lamina fit` chooses it.
      const prepared = await Promise.all(tiles.map((t, k) => t.call("prepare", { bundle, material, rect: tileRects[k], options })
        .then((r) => { ready += 1; setPhase("preparing", ready, tileRects.length); return r; })));
      fit.start = JSON.parse(chooseStart(JSON.stringify(prepared.map((p) => p.scores))));
      const started = await Promise.all(tiles.map((t) => t.call("begin", { candidate: fit.start.chosen })));
      const total = started.reduce((a, s) => a + s.info.texels, 0);
      const rad = new Float32Array(started.reduce((a, s) => a + s.radiances.length, 0));
      let o = 0;
      for (const s of started) { rad.set(s.radiances, o); o += s.radiances.length; }
      coord = new FitCoordinator(JSON.stringify(tileRects), started[0].info.width, JSON.stringify(started[0].info.globals), options, total, rad);
      started.forEach((s, k) => coord.setBorder(k, s.border));
      fit.prepareMs = performance.now() - fit.startedAt;
      const errs = fit.start.relative_errors;
      const startNote = errs.length > 1
        ? `, start: ${fit.start.chosen === 0 ? "the material's own globals" : "the geometry phase's coarse globals"} (plain error ${errs.map((e) => e === null ? "–" : e.toFixed(3)).join(" / ")})`
        : "";
      $("fit-info").textContent = `${total} texels, ${started.reduce((a, s) => a + s.info.observations, 0)} observations, ${started.reduce((a, s) => a + s.info.holdout_observations, 0)} held out, ${tiles.length} workers${startNote}`;
      await measureHoldout();
      await run();
    } catch (e) { fail(e); }
  }

  async function resume() {
    showError("");
    try {
      stopWorkers();
      const ck = await dbGet("checkpoint");
      inputs = await dbGet("inputs");
      if (!ck || !inputs) throw new Error("no saved fit to resume");
      resetRun({ losses: ck.losses ?? [], holdout: ck.holdout ?? [], resumedFrom: ck.iteration, start: ck.start ?? null });
      tileRects = ck.rects;
      setPhase("preparing", 0, tileRects.length);
      await spawn(tileRects.length);
      let ready = 0;
      const resumed = await Promise.all(tiles.map((t, k) => t.call("resume", { bundle: inputs.bundle, material: inputs.material, state: ck.tiles[k], options: inputs.options })
        .then((r) => { ready += 1; setPhase("preparing", ready, tileRects.length); return r; })));
      coord = FitCoordinator.resume(JSON.stringify(tileRects), resumed[0].info.width, ck.coord, inputs.options);
      resumed.forEach((s, k) => coord.setBorder(k, s.border));
      fit.iteration = coord.iteration();
      $("fit-info").textContent = `resumed at iteration ${coord.iteration()} (${inputs.names.join(" + ")}), ${tiles.length} workers`;
      drawLoss();
      await run();
    } catch (e) { fail(e); }
  }

  async function refreshResume() {
    try {
      const ck = await dbGet("checkpoint");
      fit.resumable = ck && !fit.running ? { iteration: ck.iteration, iterations: ck.iterations } : null;
      $("fit-resume").hidden = !fit.resumable;
      if (fit.resumable) $("fit-resume").textContent = `Resume the saved fit (iteration ${ck.iteration} of ${ck.iterations})`;
    } catch (e) { showError(`saved fits unavailable: ${e.message ?? e}`); }
  }

  function download(bytes, name, type) {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([bytes], { type }));
    a.download = name;
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 60000);
  }

  $("fit-start").onclick = start;
  $("fit-resume").onclick = resume;
  $("fit-cancel").onclick = () => { fit.cancelled = true; $("fit-phase").textContent = "cancelling after this step…"; };
  $("fit-dl-mat").onclick = async () => {
    try { download(fit.material ?? await currentMaterial(), "refined.laminamat", "application/zip"); } catch (e) { showError(e.message ?? String(e)); }
  };
  $("fit-dl-glb").onclick = async () => {
    try {
      $("fit-dl-note").textContent = "exporting…";
      const mat = fit.material ?? await currentMaterial();
      const r = await tiles[0].call("glb", { material: mat });
      download(r.bytes, "refined.glb", "model/gltf-binary");
      $("fit-dl-note").textContent = `refined.glb: ${r.bytes.length} bytes`;
    } catch (e) { showError(e.message ?? String(e)); }
  };
  refreshResume();
  return fit;
}
