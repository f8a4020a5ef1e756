// What the page's end-to-end tests and benchmarks share: www/ served on 127.0.0.1 (nothing
// else is reachable through it) and headless /usr/bin/chromium with the flags this machine
// needs (README: the WebGPU tier draws on a SwiftShader fallback adapter).
import http from "node:http";
import fs from "node:fs";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

export const WWW = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
export const BASE_FLAGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
  "--disable-sync", "--no-first-run", "--disable-quic"];
export const WEBGPU_FLAGS = ["--enable-unsafe-webgpu", "--enable-features=Vulkan", "--use-vulkan=swiftshader",
  "--use-angle=swiftshader"];
const TYPES = { ".html": "text/html", ".js": "text/javascript", ".wasm": "application/wasm" };

/// Serves www/ on a free port of 127.0.0.1: `{ server, base }`, base the page's URL.
export async function serveWww() {
  const server = http.createServer((req, res) => {
    const rel = new URL(req.url, "http://x").pathname.slice(1) || "index.html";
    const file = path.resolve(WWW, rel);
    if (!file.startsWith(WWW) || rel.includes("..") || !fs.existsSync(file) || !fs.statSync(file).isFile()) {
      res.writeHead(404).end("not found");
      return;
    }
    res.writeHead(200, { "Content-Type": TYPES[path.extname(file)] ?? "application/octet-stream" });
    res.end(fs.readFileSync(file));
  });
  await new Promise((ok) => server.listen(0, "127.0.0.1", ok));
  return { server, base: `http://127.0.0.1:${server.address().port}/` };
}

/// Headless Chromium for a tier ("WebGPU" adds the SwiftShader WebGPU flags; "WebGL2" does not).
export function launch(tier = "WebGL2") {
  const args = tier === "WebGPU" ? [...BASE_FLAGS, ...WEBGPU_FLAGS] : BASE_FLAGS;
  return chromium.launch({ executablePath: "/usr/bin/chromium", args, headless: true });
}
