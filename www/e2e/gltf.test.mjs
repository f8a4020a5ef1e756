// The Khronos glTF validator (npm `gltf-validator`) on a `.glb` written by
// `lamina export --gltf` (LAMINA_GLB: its path; scripts/test.sh exports the simulated
// truth material). Asserts zero errors and lists warnings and infos. This validator
// release does not know KHR_materials_diffuse_transmission (it reports
// UNSUPPORTED_EXTENSION, an info, and therefore sees the two textures only that
// extension uses as unused), so the extension's object is checked here against the
// extension's schema instead: factors in range, texture references that exist.
import { test } from "node:test";
import assert from "node:assert/strict";
import fs from "node:fs";
import validator from "gltf-validator";

const GLB = process.env.LAMINA_GLB;
const DT = "KHR_materials_diffuse_transmission";
const SEVERITY = ["error", "warning", "info", "hint"];

/// The JSON chunk of a GLB.
function glbJson(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  assert.equal(view.getUint32(0, true), 0x46546c67, "GLB magic");
  assert.equal(view.getUint32(4, true), 2, "GLB version");
  assert.equal(view.getUint32(8, true), bytes.byteLength, "GLB length");
  const len = view.getUint32(12, true);
  assert.equal(view.getUint32(16, true), 0x4e4f534a, "first chunk is JSON");
  return JSON.parse(new TextDecoder().decode(bytes.subarray(20, 20 + len)));
}

test("lamina's .glb passes the Khronos glTF validator", { skip: GLB ? false : "LAMINA_GLB is not set (path of a .glb from `lamina export --gltf`)" }, async () => {
  const bytes = new Uint8Array(fs.readFileSync(GLB));
  const report = await validator.validateBytes(bytes, { uri: GLB, maxIssues: 0 });
  const { issues, info } = report;
  for (const m of issues.messages) {
    if (m.severity <= 2) console.log(`  validator ${SEVERITY[m.severity]}: ${m.code} at ${m.pointer}: ${m.message}`);
  }
  console.log(`  validator: ${issues.numErrors} error(s), ${issues.numWarnings} warning(s), ${issues.numInfos} info(s); ` +
    `${info.totalVertexCount} vertices, ${info.totalTriangleCount} triangles, extensions ${info.extensionsUsed.join(", ")}`);
  assert.equal(issues.numErrors, 0, "the validator reports errors");
  assert.equal(issues.truncated, false);
  assert.ok(info.extensionsUsed.includes(DT), `${DT} is declared`);
  assert.ok(info.extensionsUsed.includes("KHR_materials_ior"));
  assert.ok(info.totalTriangleCount > 0 && info.hasTextures && info.materialCount === 1);
  // Only the diffuse-transmission extension may be unknown to the validator; if a later
  // release knows it, it validates it itself.
  for (const m of issues.messages.filter((m) => m.code === "UNSUPPORTED_EXTENSION")) {
    assert.match(m.message, new RegExp(DT), m.message);
  }
  // The images decoded (the validator reads PNG headers): three 8-bit PNGs.
  const images = info.resources.filter((r) => r.pointer.startsWith("/images/"));
  assert.equal(images.length, 3);
  for (const r of images) assert.equal(r.mimeType, "image/png");

  // The extension against its schema.
  const doc = glbJson(bytes);
  const mat = doc.materials[0];
  const ext = mat.extensions[DT];
  assert.ok(ext, "the material uses the extension");
  const unit = (x) => typeof x === "number" && x >= 0 && x <= 1;
  assert.ok(unit(ext.diffuseTransmissionFactor ?? 0), "diffuseTransmissionFactor in [0, 1]");
  const color = ext.diffuseTransmissionColorFactor ?? [1, 1, 1];
  assert.ok(Array.isArray(color) && color.length === 3 && color.every(unit), "diffuseTransmissionColorFactor");
  for (const key of ["diffuseTransmissionTexture", "diffuseTransmissionColorTexture"]) {
    const ti = ext[key];
    assert.ok(ti && Number.isInteger(ti.index) && ti.index >= 0 && ti.index < doc.textures.length, `${key}.index`);
    assert.ok((ti.texCoord ?? 0) < info.maxUVs, `${key}.texCoord`);
  }
  // The strength is read from the alpha channel: that texture's image has one.
  const strength = doc.textures[ext.diffuseTransmissionTexture.index].source;
  const res = images.find((r) => r.pointer === `/images/${strength}`);
  assert.match(res.image.format, /alpha|rgba/, `diffuseTransmissionTexture's image has alpha (${res.image.format})`);
  assert.equal(mat.doubleSided, true);
  assert.equal(mat.pbrMetallicRoughness.metallicFactor, 0);
});
