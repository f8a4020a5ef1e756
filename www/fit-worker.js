// One tile of a browser fit, in a dedicated Web Worker with its own wasm instance (the
// page posts the compiled WebAssembly.Module; nothing is shared). Requests
// {id, type, ...} are answered {id, ok, ...} or {id, error}; see fit.js for the protocol.
import init, { FitPrepared, FitWorker, fitMaterial, exportGlb } from "./pkg/lamina_web.js";

let tile = null, prepared = null;

function answer(id, body, transfer = []) {
  self.postMessage({ id, ok: true, ...body }, transfer);
}

function need() {
  if (!tile) throw new Error("this worker has no tile yet");
  return tile;
}

const handlers = {
  async init(m) { await init({ module_or_path: m.module }); return {}; },
  // Gathers the tile and scores its start candidates; the page sums them and picks.
  prepare(m) {
    prepared = FitPrepared.prepare(m.bundle, m.material, JSON.stringify(m.rect), m.options);
    return { scores: JSON.parse(prepared.scores()) };
  },
  begin(m) {
    if (!prepared) throw new Error("this worker has no prepared tile");
    tile = prepared.begin(m.candidate);
    prepared = null;
    const radiances = tile.radiances();
    return { body: { info: JSON.parse(tile.info()), border: tile.border(), radiances }, transfer: [radiances.buffer] };
  },
  resume(m) {
    tile = FitWorker.resume(m.bundle, m.material, m.state, m.options);
    return { info: JSON.parse(tile.info()), border: tile.border() };
  },
  partial(m) { const t0 = performance.now(); const p = need().partial(m.request); return { partial: p, ms: performance.now() - t0 }; },
  apply(m) { return { border: need().apply(m.apply) }; },
  holdout(m) { return JSON.parse(need().holdout(m.samples)); },
  state() { return { state: need().state() }; },
  params() {
    const t = need(), texels = t.texels(), params = t.params();
    return { body: { texels, params }, transfer: [texels.buffer, params.buffer] };
  },
  material(m) {
    const bytes = fitMaterial(m.material, m.texels, m.params, m.globals, m.record);
    return { body: { bytes }, transfer: [bytes.buffer] };
  },
  glb(m) { const bytes = exportGlb(m.material); return { body: { bytes }, transfer: [bytes.buffer] }; },
};

self.onmessage = async (ev) => {
  const m = ev.data;
  try {
    const h = handlers[m.type];
    if (!h) throw new Error(`unknown request ${m.type}`);
    const r = await h(m);
    if (r && r.body) answer(m.id, r.body, r.transfer ?? []);
    else answer(m.id, r ?? {});
  } catch (e) {
    self.postMessage({ id: m.id, error: String(e && e.message ? e.message : e) });
  }
};
