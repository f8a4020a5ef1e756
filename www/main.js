// Lamina's page: wires the wasm viewer (lamina-web) to the canvas and the controls.
// Everything runs here, in the browser: files are read locally, nothing is uploaded.
import init, { createViewer } from "./pkg/lamina_web.js";
import { setupFit } from "./fit.js";

const $ = (id) => document.getElementById(id);
const canvas = $("view");
const state = { viewer: null, ready: false, errors: [], loads: [], backend: null, frames: 0 };
window.lamina = state;

function showError(msg) {
  const box = $("error");
  box.textContent = msg;
  box.classList.toggle("shown", !!msg);
  if (msg) state.errors.push(msg);
}

function status() {
  const v = state.viewer;
  if (!v) return;
  const m = JSON.parse(v.models());
  $("status").textContent = `${v.backend()} · ${m.active} model · ${v.samples()} sample${v.samples() === 1 ? "" : "s"}`;
}

function fillSelects() {
  const v = state.viewer;
  const m = JSON.parse(v.models());
  $("model").innerHTML = m.loaded.map((k) => `<option ${k === m.active ? "selected" : ""}>${k}</option>`).join("");
  const names = v.textureNames();
  $("viewsel").innerHTML = [["radiance", "relit radiance"], ...names.map((n, k) => [`texture:${k}`, n]),
    ["normals", "normals"], ["mask", "mask"], ["height", "height"]]
    .map(([val, txt]) => `<option value="${val}">${txt}</option>`).join("");
}

function loop() {
  const v = state.viewer;
  try {
    if (v.needsFrame()) {
      v.frame();
      state.frames += 1;
      status();
    }
  } catch (e) {
    showError(`drawing failed: ${e.message ?? e}`);
    return;
  }
  requestAnimationFrame(loop);
}

async function openFile(file) {
  showError("");
  const bytes = new Uint8Array(await file.arrayBuffer());
  try {
    const summary = state.viewer.loadFile(file.name, bytes);
    state.loads.push(summary);
    if (JSON.parse(state.viewer.captures()).length) {
      if (/capture bundle/.test(summary)) $("compare-info").textContent = summary;
      else $("cmp-note").textContent = `${summary} — press Compare to render it.`;
    }
    fillCaptures();
    fillSelects();
    status();
  } catch (e) {
    showError(e.message ?? String(e));
  }
}

// Compare mode: a capture's photo against core's render of its camera and light with the
// shown material, a flip between them, and a false-colour error map with the RMSE.
const MAX_COMPARE_PIXELS = 160 * 120; // the renderer runs single-threaded here
const cmp = { result: null, mode: "photo", flipTimer: null, busy: false, runs: 0 };
state.compare = cmp;

function fillCaptures() {
  const caps = JSON.parse(state.viewer.captures());
  $("compare-ui").hidden = caps.length === 0;
  $("capture").innerHTML = caps.map((c) =>
    `<option value="${c.index}">${c.camera} (${c.camera_side}) · ${c.light} (${c.light_side})${c.holdout ? " · holdout" : ""}</option>`).join("");
}

function drawCompare() {
  const r = cmp.result;
  if (!r) return;
  const which = cmp.mode === "flip" ? cmp.flipShown : cmp.mode;
  const rgba = state.viewer.compareImage(which);
  const c = $("cmp-canvas");
  c.width = r.width; c.height = r.height;
  c.style.height = `${(320 * r.height) / r.width}px`;
  c.getContext("2d").putImageData(new ImageData(new Uint8ClampedArray(rgba), r.width, r.height), 0, 0);
  $("cmp-shown").textContent = which === "error"
    ? `relative error (render − photo), blue −${r.error_range.toFixed(2)} · white 0 · red +${r.error_range.toFixed(2)} of the photo's RMS`
    : `${which}${cmp.mode === "flip" ? " (flipping)" : ""}`;
  cmp.shown = which;
}

function setCompareMode(mode) {
  cmp.mode = mode;
  for (const m of ["photo", "render", "flip", "error"]) $(`cmp-${m}`).classList.toggle("on", m === mode);
  clearInterval(cmp.flipTimer);
  cmp.flipTimer = null;
  if (mode === "flip") {
    cmp.flipShown = "photo";
    cmp.flipTimer = setInterval(() => {
      cmp.flipShown = cmp.flipShown === "photo" ? "render" : "photo";
      try { drawCompare(); } catch (e) { showError(e.message ?? String(e)); }
    }, 700);
  }
  drawCompare();
}

function runCompare() {
  if (cmp.busy) return;
  cmp.busy = true;
  $("rmse").textContent = "rendering…";
  const index = +$("capture").value, spp = Math.max(1, +$("cmp-spp").value || 4);
  setTimeout(() => {
    try {
      const t0 = performance.now();
      const r = JSON.parse(state.viewer.compare(index, spp, MAX_COMPARE_PIXELS));
      r.ms = performance.now() - t0;
      cmp.result = r;
      cmp.runs += 1;
      $("rmse").textContent = `relative RMSE ${r.rmse.toFixed(4)} over ${r.pixels} object pixels`;
      $("cmp-note").textContent = `${r.model} model, ${r.spp} spp, ${r.width}×${r.height}` +
        (r.scale > 1 ? ` (rendered at 1/${r.scale} of the camera's resolution to stay fast; photo averaged to match)` : "") +
        `, ${Math.round(r.ms)} ms. Monte Carlo noise of photo and render adds to the RMSE.`;
      setCompareMode(cmp.mode);
    } catch (e) {
      $("rmse").textContent = "";
      showError(e.message ?? String(e));
    } finally {
      cmp.busy = false;
    }
  }, 10);
}

function drawLobes(data, texel) {
  const c = $("lobes");
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const models = Object.keys(data);
  const cols = models.length;
  const rowH = c.height / 3;
  const colW = c.width / Math.max(cols, 1);
  const lum = (v) => 0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2];
  g.font = "11px system-ui";
  for (let row = 0; row < 3; row++) {
    // One scale per row, shared by both models, so they compare.
    let max = 1e-12;
    for (const m of models) for (const v of data[m][row].value) max = Math.max(max, lum(v));
    models.forEach((m, col) => {
      const curve = data[m][row];
      const cx = col * colW + colW / 2, cy = row * rowH + rowH / 2 + 6, r = Math.min(colW, rowH) / 2 - 12;
      g.strokeStyle = "#39404a";
      g.beginPath(); g.arc(cx, cy, r, 0, 2 * Math.PI); g.moveTo(cx - r, cy); g.lineTo(cx + r, cy); g.stroke();
      // Incident direction.
      const si = Math.sqrt(1 - curve.cos_i * curve.cos_i);
      g.strokeStyle = "#c9a227";
      g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx - si * r, cy - curve.cos_i * r); g.stroke();
      ["#e66", "#6e6", "#69f"].forEach((colr, ch) => {
        g.strokeStyle = colr;
        g.beginPath();
        curve.theta_deg.forEach((t, k) => {
          const rad = (t * Math.PI) / 180;
          const rr = (r * curve.value[k][ch]) / max;
          const x = cx + Math.sin(rad) * rr, y = cy - Math.cos(rad) * rr;
          if (k === 0) g.moveTo(x, y); else g.lineTo(x, y);
        });
        g.closePath();
        g.stroke();
      });
      g.fillStyle = "#abc";
      g.fillText(`${m}, cos θi = ${curve.cos_i}`, col * colW + 4, row * rowH + 11);
    });
  }
  $("lobe-info").textContent = `texel (${texel[0]}, ${texel[1]}): F·|cos θo| in the plane of incidence (front up)`;
}

function pickAndPlot(ev) {
  const r = canvas.getBoundingClientRect();
  const x = ((ev.clientX - r.left) * canvas.width) / r.width;
  const y = ((ev.clientY - r.top) * canvas.height) / r.height;
  const t = state.viewer.pick(x, y);
  if (!t) { $("lobe-info").textContent = "No texel there: click the object."; return; }
  $("lobe-info").textContent = "computing…";
  setTimeout(() => {
    try {
      const data = JSON.parse(state.viewer.lobes(t[0], t[1], 256));
      state.lastLobes = { texel: t, data };
      drawLobes(data, t);
    } catch (e) { showError(e.message ?? String(e)); }
  }, 0);
}

function wire() {
  const v = state.viewer;
  let drag = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, light: e.shiftKey || e.button === 2, moved: 0 };
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY; drag.moved += Math.abs(dx) + Math.abs(dy);
    if (drag.light) v.moveLight(dx * 0.5, -dy * 0.5); else v.orbit(-dx * 0.4, dy * 0.4);
  });
  canvas.addEventListener("pointerup", (e) => {
    if (drag && drag.moved < 3 && e.button === 0) pickAndPlot(e);
    drag = null;
  });
  canvas.addEventListener("wheel", (e) => { e.preventDefault(); v.zoom(Math.exp(e.deltaY * 0.001)); }, { passive: false });
  $("model").onchange = (e) => { try { v.showModel(e.target.value); fillSelects(); } catch (x) { showError(x.message); } };
  $("viewsel").onchange = (e) => v.setView(e.target.value);
  $("tonemap").onchange = (e) => { v.setToneMap(e.target.value); drawCompare(); };
  $("exposure").oninput = (e) => { v.setExposure(+e.target.value); $("exposure-v").textContent = e.target.value; v.frame(); drawCompare(); };
  $("power").oninput = (e) => v.setLightPower(Math.pow(2, +e.target.value));
  $("bounces").onchange = (e) => v.setMaxBounces(+e.target.value);
  $("front").onclick = () => { v.setLightSide(true); $("front").classList.add("on"); $("back").classList.remove("on"); };
  $("back").onclick = () => { v.setLightSide(false); $("back").classList.add("on"); $("front").classList.remove("on"); };
  $("shot").onclick = async () => {
    const rgba = await v.screenshot();
    const c = document.createElement("canvas");
    c.width = v.width(); c.height = v.height();
    c.getContext("2d").putImageData(new ImageData(new Uint8ClampedArray(rgba), c.width, c.height), 0, 0);
    const a = document.createElement("a");
    a.download = "lamina.png";
    a.href = c.toDataURL("image/png");
    a.click();
  };
  $("cmp-run").onclick = runCompare;
  for (const m of ["photo", "render", "flip", "error"]) $(`cmp-${m}`).onclick = () => setCompareMode(m);
  $("file").onchange = (e) => e.target.files[0] && openFile(e.target.files[0]);
  document.addEventListener("dragover", (e) => { e.preventDefault(); document.body.classList.add("dragging"); });
  document.addEventListener("dragleave", (e) => { if (!e.relatedTarget) document.body.classList.remove("dragging"); });
  document.addEventListener("drop", (e) => {
    e.preventDefault();
    document.body.classList.remove("dragging");
    const f = e.dataTransfer.files[0];
    if (f) openFile(f);
  });
}

async function main() {
  try {
    await init();
    state.viewer = await createViewer(canvas);
    state.backend = state.viewer.backend();
    state.viewer.loadDemo(128);
    fillSelects();
    wire();
    state.refresh = () => { fillSelects(); status(); };
    setupFit(state, showError);
    state.ready = true;
    status();
    requestAnimationFrame(loop);
  } catch (e) {
    showError(`Lamina could not start: ${e.message ?? e}`);
    state.failed = String(e.message ?? e);
  }
}

main();
