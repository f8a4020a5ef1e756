//! A fitted material as a binary glTF 2.0 file (`.glb`): the displaced mesh, its textures
//! as embedded PNGs, and a metallic-roughness material with `KHR_materials_ior` and
//! `KHR_materials_diffuse_transmission` (the Khronos extension for thin translucent
//! surfaces such as leaves and paper), for Blender, three.js or a path tracer.
//!
//! ## Geometry
//! - **Frame**: glTF is right-handed, `+y` up, in metres, and an asset's front faces
//!   `+z`. Lamina's world (`bundle.md`) has the object near `z = 0` with its front toward
//!   `+z`, so the map is the identity up to units: glTF `(x, y, z) = world (x, y, z) mm ×
//!   0.001`. The object stands upright, the top of its textures (`object_plane.max.y`) up,
//!   its front facing the default glTF viewpoint.
//! - **Mesh**: a regular grid of vertices over `object_plane`, at most
//!   [`GltfOptions::max_side`] along each side; at full resolution one vertex per texel
//!   centre, otherwise the texel-centre span resampled evenly. Each vertex is displaced
//!   along `+z` by the height map (mm), bilinearly interpolated over the texels inside
//!   the mask. A grid cell is split into two triangles, counter-clockwise seen from the
//!   front; a triangle is kept only if its three vertices lie inside the mask (nearest
//!   texel), and unused vertices are dropped. Normals are the area-weighted mean of the
//!   kept faces' normals; the front normal is `+z`.
//! - **UVs**: glTF's UV origin is the image's top-left with `v` downward, and `bundle.md`
//!   puts texel row 0 at the top, so texel `(i, j)`'s centre is at
//!   `((i + 0.5) / W, (j + 0.5) / H)` and the images are stored unflipped.
//!
//! ## Material (see [`super::pbr`] for the formulas)
//! - `pbrMetallicRoughness`: `metallicFactor` 0 (a dielectric); `roughnessFactor =
//!   min(1, √α)` with `α` the GGX alpha of the chosen side (glTF's specular lobe uses
//!   `α = roughness²`); `baseColorTexture` (8-bit sRGB) = the diffuse reflectance split by
//!   [`super::pbr::split_diffuse`].
//! - `KHR_materials_ior`: `ior` = the model's `ior`.
//! - `KHR_materials_diffuse_transmission`: `diffuseTransmissionFactor` 1 ×
//!   `diffuseTransmissionTexture` (the strength `t` in its alpha channel, linear 8-bit) and
//!   `diffuseTransmissionColorFactor` 1 × `diffuseTransmissionColorTexture` (8-bit sRGB).
//! - `doubleSided: true`, `alphaMode: OPAQUE`. Texels outside the mask are filled from
//!   their neighbours so that filtering at the silhouette does not bleed background in.
//!
//! ## What is lost
//! glTF has one base colour and one roughness for both faces of a double-sided surface:
//! the other side's reflectance (`diffuse_back` of the basic model, the back-lit diffuse
//! reflectance of the layered model) and roughness are dropped ([`GltfOptions::side`]
//! picks which side is kept). glTF's specular lobe is single-scattering GGX with a
//! Schlick-style Fresnel, without the basic model's energy compensation; its diffuse
//! lobes are Lambertian, so the layered model's angular dependence (forward scattering,
//! the Fresnel of its interfaces at grazing angles) is reduced to its hemispherical
//! albedos. The mesh is a height field; a normal map of the full-resolution height is not
//! written (a decimated mesh loses the finest relief).

use super::pbr::{self, LayeredSettings};
use crate::bundle::Side;
use crate::color::linear_to_srgb;
use crate::imageio::{self, CodecError};
use crate::material::{Material, ModelKind};
use crate::math::floor_index;
use serde_json::{json, Value};

/// What [`material_to_glb`] writes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GltfOptions {
    /// The largest number of mesh vertices along either side of the grid (≥ 2); a texture
    /// at most this size gets one vertex per texel. Textures keep their full resolution.
    pub max_side: usize,
    /// Which side's reflectance and roughness become glTF's (it has one for both faces).
    pub side: Side,
    /// How the layered model's diffuse albedos are estimated (ignored for the basic model).
    pub layered: LayeredSettings,
}

impl Default for GltfOptions {
    fn default() -> Self {
        Self {
            max_side: 512,
            side: Side::Front,
            layered: LayeredSettings {
                nodes: 6,
                samples: 2048,
                seed: 1,
            },
        }
    }
}

/// Why a material could not be exported (or a GLB not read).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ExportError {
    #[error("the material has no `{0}` texture, which its model needs")]
    MissingTexture(String),
    #[error("the material has no global `{0}`, which its model needs")]
    MissingGlobal(String),
    #[error("the material's `{name}` is {found}, but its textures are {width}×{height}")]
    SizeMismatch {
        name: String,
        found: String,
        width: usize,
        height: usize,
    },
    #[error("the material's global `{name}` is {value}: {reason}")]
    BadGlobal {
        name: String,
        value: f64,
        reason: &'static str,
    },
    #[error("the material is {width}×{height} texels; a mesh needs at least 2×2")]
    TooSmall { width: usize, height: usize },
    #[error("max_side is {0}; it must be at least 2")]
    BadMaxSide(usize),
    #[error("the mask holds no triangle of the mesh: nothing to export")]
    EmptyMesh,
    #[error("the glTF binary would exceed the 4 GiB a GLB can hold")]
    TooLarge,
    #[error("encoding the {texture} texture: {error}")]
    Png { texture: String, error: CodecError },
    #[error("writing the glTF JSON: {0}")]
    Json(String),
    #[error("not a GLB file: {0}")]
    NotGlb(String),
}

const GLB_MAGIC: u32 = 0x4654_6c67; // "glTF"
const CHUNK_JSON: u32 = 0x4e4f_534a; // "JSON"
const CHUNK_BIN: u32 = 0x004e_4942; // "BIN\0"
const MM_TO_M: f64 = 1e-3;

// glTF enums.
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const LINEAR: u32 = 9729;
const LINEAR_MIPMAP_LINEAR: u32 = 9987;
const CLAMP_TO_EDGE: u32 = 33071;
const TRIANGLES: u32 = 4;

/// The material as a `.glb` (module doc). Deterministic for given options.
pub fn material_to_glb(m: &Material, opts: &GltfOptions) -> Result<Vec<u8>, ExportError> {
    material_to_glb_with_progress(m, opts, &|_, _| {})
}

/// As [`material_to_glb`], calling `progress(done, total)` as the layered model's
/// albedo table fills (the only slow part; not called for the basic model).
pub fn material_to_glb_with_progress(
    m: &Material,
    opts: &GltfOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<u8>, ExportError> {
    check_material(m)?;
    if opts.max_side < 2 {
        return Err(ExportError::BadMaxSide(opts.max_side));
    }
    let mesh = build_mesh(m, opts.max_side)?;
    let side_name = match opts.side {
        Side::Front => "front",
        Side::Back => "back",
    };
    let global = |name: &str| -> Result<f64, ExportError> {
        m.globals
            .get(name)
            .copied()
            .ok_or_else(|| ExportError::MissingGlobal(name.to_string()))
    };
    let alpha = global(&format!("roughness_{side_name}"))?;
    let ior = global("ior")?;
    let roughness = alpha.max(0.0).sqrt().min(1.0);

    let (w, h) = (m.width, m.height);
    let albedos = pbr::diffuse_albedos(m, opts.side, opts.layered, progress);
    // base colour, t, transmission colour per texel; outside the mask filled later.
    let mut texels: Vec<[f64; 7]> = vec![[0.0; 7]; w * h];
    let mut known = vec![false; w * h];
    for (k, a) in albedos.iter().enumerate() {
        if let Some((d, t)) = a {
            let s = pbr::split_diffuse(*d, *t);
            let b = s.base_color;
            let c = s.transmission_color;
            texels[k] = [b[0], b[1], b[2], s.transmission_factor, c[0], c[1], c[2]];
            known[k] = true;
        }
    }
    fill_outside(&mut texels, &known, w, h);
    let srgb8 = |v: f64| (linear_to_srgb(v) * 255.0).round() as u8;
    let lin8 = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    let base: Vec<u8> = texels
        .iter()
        .flat_map(|t| [srgb8(t[0]), srgb8(t[1]), srgb8(t[2])])
        .collect();
    let color: Vec<u8> = texels
        .iter()
        .flat_map(|t| [srgb8(t[4]), srgb8(t[5]), srgb8(t[6])])
        .collect();
    // The strength is read from the alpha channel; gray holds the same value for viewing.
    let strength: Vec<u8> = texels
        .iter()
        .flat_map(|t| [lin8(t[3]), lin8(t[3])])
        .collect();
    let png = |name: &str, r: Result<Vec<u8>, CodecError>| {
        r.map_err(|error| ExportError::Png {
            texture: name.to_string(),
            error,
        })
    };
    let images = [
        (
            "baseColor",
            png("baseColor", imageio::encode_png_rgb8(w, h, &base))?,
        ),
        (
            "diffuseTransmissionColor",
            png(
                "diffuseTransmissionColor",
                imageio::encode_png_rgb8(w, h, &color),
            )?,
        ),
        (
            "diffuseTransmission",
            png(
                "diffuseTransmission",
                imageio::encode_png_gray_alpha8(w, h, &strength),
            )?,
        ),
    ];

    let model = match m.model {
        ModelKind::Basic => "basic",
        ModelKind::Layered => "layered",
    };
    let info = Info {
        model,
        side: side_name,
        roughness,
        ior,
        globals: m
            .globals
            .iter()
            .map(|(k, v)| (k.clone(), json!(v)))
            .collect(),
        layered: (m.model == ModelKind::Layered).then_some(opts.layered),
    };
    assemble(&mesh, &images, &info)
}

/// What the JSON's material records besides the textures.
struct Info {
    model: &'static str,
    side: &'static str,
    roughness: f64,
    ior: f64,
    globals: serde_json::Map<String, Value>,
    layered: Option<LayeredSettings>,
}

fn check_material(m: &Material) -> Result<(), ExportError> {
    let (w, h) = (m.width, m.height);
    if w < 2 || h < 2 {
        return Err(ExportError::TooSmall {
            width: w,
            height: h,
        });
    }
    let mismatch = |name: &str, fw: usize, fh: usize| ExportError::SizeMismatch {
        name: name.to_string(),
        found: format!("{fw}×{fh}"),
        width: w,
        height: h,
    };
    for name in m.model.texture_names() {
        let t = m
            .textures
            .get(*name)
            .ok_or_else(|| ExportError::MissingTexture(name.to_string()))?;
        if (t.width, t.height) != (w, h) || t.data.len() != w * h {
            return Err(mismatch(name, t.width, t.height));
        }
    }
    if (m.height_mm.width, m.height_mm.height) != (w, h) || m.height_mm.data.len() != w * h {
        return Err(mismatch("height", m.height_mm.width, m.height_mm.height));
    }
    if (m.mask.width, m.mask.height) != (w, h) || m.mask.data.len() != w * h {
        return Err(mismatch("mask", m.mask.width, m.mask.height));
    }
    for name in m.model.global_names() {
        let v = *m
            .globals
            .get(*name)
            .ok_or_else(|| ExportError::MissingGlobal(name.to_string()))?;
        let bad = |reason| ExportError::BadGlobal {
            name: name.to_string(),
            value: v,
            reason,
        };
        if !v.is_finite() {
            return Err(bad("not a finite number"));
        }
        if *name == "ior" && v < 1.0 {
            return Err(bad("an index of refraction must be at least 1"));
        }
        if name.starts_with("roughness") && v <= 0.0 {
            return Err(bad("a GGX alpha must be positive"));
        }
    }
    Ok(())
}

/// Sets texels not `known` from their known 4-neighbours, ring by ring (a few rings: what
/// bilinear filtering and a few mip levels reach), then the rest to the mean.
fn fill_outside<const N: usize>(v: &mut [[f64; N]], known: &[bool], w: usize, h: usize) {
    let mut known = known.to_vec();
    let count = known.iter().filter(|&&k| k).count();
    if count == 0 {
        return;
    }
    for _ in 0..8 {
        let mut next = known.clone();
        let mut changed = false;
        for j in 0..h {
            for i in 0..w {
                let k = j * w + i;
                if known[k] {
                    continue;
                }
                let mut sum = [0.0; N];
                let mut n = 0.0;
                let neighbours = [
                    (i > 0).then(|| k - 1),
                    (i + 1 < w).then(|| k + 1),
                    (j > 0).then(|| k - w),
                    (j + 1 < h).then(|| k + w),
                ];
                for q in neighbours.into_iter().flatten() {
                    if known[q] {
                        for c in 0..N {
                            sum[c] += v[q][c];
                        }
                        n += 1.0;
                    }
                }
                if n > 0.0 {
                    v[k] = sum.map(|s| s / n);
                    next[k] = true;
                    changed = true;
                }
            }
        }
        known = next;
        if !changed {
            break;
        }
    }
    let mut mean = [0.0; N];
    let mut n = 0.0;
    for (x, _) in v.iter().zip(&known).filter(|(_, &k)| k) {
        for c in 0..N {
            mean[c] += x[c];
        }
        n += 1.0;
    }
    let mean = mean.map(|s| s / n);
    for (x, _) in v.iter_mut().zip(&known).filter(|(_, &k)| !k) {
        *x = mean;
    }
}

/// The triangle mesh, in glTF's frame (metres).
#[derive(Clone, Debug, Default)]
struct Mesh {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    indices: Vec<u32>,
}

fn build_mesh(m: &Material, max_side: usize) -> Result<Mesh, ExportError> {
    let (w, h) = (m.width, m.height);
    let (nx, ny) = (w.min(max_side), h.min(max_side));
    // Texel-index coordinates of grid line k: texel centres 0 ..= w − 1, evenly.
    let fx = |k: usize| k as f64 * (w - 1) as f64 / (nx - 1) as f64;
    let fy = |l: usize| l as f64 * (h - 1) as f64 / (ny - 1) as f64;
    let plane = &m.object_plane;
    let ext = [plane.max[0] - plane.min[0], plane.max[1] - plane.min[1]];
    let inside = |x: f64, y: f64| {
        let i = (x.round() as usize).min(w - 1);
        let j = (y.round() as usize).min(h - 1);
        m.mask.is_set(i, j)
    };
    // Bilinear height over the texels inside the mask.
    let height_at = |x: f64, y: f64| -> f64 {
        let (i0, j0) = (floor_index(x).min(w - 1), floor_index(y).min(h - 1));
        let (i1, j1) = ((i0 + 1).min(w - 1), (j0 + 1).min(h - 1));
        let (tx, ty) = (x - i0 as f64, y - j0 as f64);
        let mut sum = 0.0;
        let mut wsum = 0.0;
        for (i, j, wt) in [
            (i0, j0, (1.0 - tx) * (1.0 - ty)),
            (i1, j0, tx * (1.0 - ty)),
            (i0, j1, (1.0 - tx) * ty),
            (i1, j1, tx * ty),
        ] {
            if wt > 0.0 && m.mask.is_set(i, j) {
                let v = f64::from(m.height_mm.get(i, j));
                if v.is_finite() {
                    sum += wt * v;
                    wsum += wt;
                }
            }
        }
        if wsum > 0.0 {
            sum / wsum
        } else {
            0.0
        }
    };
    let grid = |k: usize, l: usize| l * nx + k;
    let mut in_mask = vec![false; nx * ny];
    for l in 0..ny {
        for k in 0..nx {
            in_mask[grid(k, l)] = inside(fx(k), fy(l));
        }
    }
    // Triangles over grid indices, counter-clockwise seen from +z: x grows with k, y
    // falls with l.
    let mut tris: Vec<[usize; 3]> = Vec::new();
    for l in 0..ny - 1 {
        for k in 0..nx - 1 {
            let (a, b, c, d) = (
                grid(k, l),
                grid(k, l + 1),
                grid(k + 1, l),
                grid(k + 1, l + 1),
            );
            for t in [[a, b, c], [c, b, d]] {
                if t.iter().all(|&v| in_mask[v]) {
                    tris.push(t);
                }
            }
        }
    }
    if tris.is_empty() {
        return Err(ExportError::EmptyMesh);
    }
    let mut remap = vec![u32::MAX; nx * ny];
    let mut mesh = Mesh::default();
    let mut pos64: Vec<[f64; 3]> = Vec::new();
    for t in &tris {
        for &g in t {
            if remap[g] != u32::MAX {
                continue;
            }
            let n = u32::try_from(pos64.len()).map_err(|_| ExportError::TooLarge)?;
            remap[g] = n;
            let (k, l) = (g % nx, g / nx);
            let (x, y) = (fx(k), fy(l));
            // Texture coordinates: the texel centre x = i + 0.5 in texel units.
            let (u, v) = ((x + 0.5) / w as f64, (y + 0.5) / h as f64);
            let p = [
                (plane.min[0] + u * ext[0]) * MM_TO_M,
                (plane.max[1] - v * ext[1]) * MM_TO_M,
                height_at(x, y) * MM_TO_M,
            ];
            pos64.push(p);
            mesh.uvs.push([u as f32, v as f32]);
        }
    }
    let mut normals = vec![[0.0f64; 3]; pos64.len()];
    for t in &tris {
        let [a, b, c] = t.map(|g| remap[g] as usize);
        let (pa, pb, pc) = (pos64[a], pos64[b], pos64[c]);
        let e1 = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
        let e2 = [pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2]];
        // Twice the area times the unit normal: an area-weighted sum.
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        for v in [a, b, c] {
            for q in 0..3 {
                normals[v][q] += n[q];
            }
        }
        mesh.indices.extend([a as u32, b as u32, c as u32]);
    }
    mesh.normals = normals
        .iter()
        .map(|n| {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 && len.is_finite() {
                [
                    (n[0] / len) as f32,
                    (n[1] / len) as f32,
                    (n[2] / len) as f32,
                ]
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect();
    mesh.positions = pos64
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    Ok(mesh)
}

/// The binary chunk being built and its buffer views.
#[derive(Default)]
struct Bin {
    data: Vec<u8>,
    views: Vec<Value>,
}

impl Bin {
    /// Appends `bytes` as a new buffer view (4-byte aligned) and returns its index.
    fn push(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.data.len().is_multiple_of(4) {
            self.data.push(0);
        }
        let mut view = json!({
            "buffer": 0,
            "byteOffset": self.data.len(),
            "byteLength": bytes.len(),
        });
        if let (Some(t), Some(o)) = (target, view.as_object_mut()) {
            o.insert("target".into(), json!(t));
        }
        self.data.extend_from_slice(bytes);
        self.views.push(view);
        self.views.len() - 1
    }
}

fn f32_bytes<const N: usize>(v: &[[f32; N]]) -> Vec<u8> {
    v.iter()
        .flat_map(|a| a.iter().flat_map(|x| x.to_le_bytes()))
        .collect()
}

fn min_max<const N: usize>(v: &[[f32; N]]) -> ([f32; N], [f32; N]) {
    let mut lo = [f32::INFINITY; N];
    let mut hi = [f32::NEG_INFINITY; N];
    for a in v {
        for c in 0..N {
            lo[c] = lo[c].min(a[c]);
            hi[c] = hi[c].max(a[c]);
        }
    }
    (lo, hi)
}

fn assemble(mesh: &Mesh, images: &[(&str, Vec<u8>)], info: &Info) -> Result<Vec<u8>, ExportError> {
    let mut bin = Bin::default();
    let n = mesh.positions.len();
    let pos_view = bin.push(&f32_bytes(&mesh.positions), Some(ARRAY_BUFFER));
    let nrm_view = bin.push(&f32_bytes(&mesh.normals), Some(ARRAY_BUFFER));
    let uv_view = bin.push(&f32_bytes(&mesh.uvs), Some(ARRAY_BUFFER));
    let idx_bytes: Vec<u8> = mesh.indices.iter().flat_map(|i| i.to_le_bytes()).collect();
    let idx_view = bin.push(&idx_bytes, Some(ELEMENT_ARRAY_BUFFER));
    let (pmin, pmax) = min_max(&mesh.positions);
    let (imin, imax) = mesh
        .indices
        .iter()
        .fold((u32::MAX, 0u32), |(a, b), &i| (a.min(i), b.max(i)));
    let accessors = json!([
        { "bufferView": pos_view, "componentType": FLOAT, "count": n, "type": "VEC3",
          "min": pmin, "max": pmax },
        { "bufferView": nrm_view, "componentType": FLOAT, "count": n, "type": "VEC3" },
        { "bufferView": uv_view, "componentType": FLOAT, "count": n, "type": "VEC2" },
        { "bufferView": idx_view, "componentType": UNSIGNED_INT, "count": mesh.indices.len(),
          "type": "SCALAR", "min": [imin], "max": [imax] },
    ]);
    let mut image_json = Vec::new();
    for (name, png) in images {
        let view = bin.push(png, None);
        image_json.push(json!({ "name": name, "bufferView": view, "mimeType": "image/png" }));
    }
    let textures: Vec<Value> = (0..images.len())
        .map(|i| json!({ "sampler": 0, "source": i }))
        .collect();
    while !bin.data.len().is_multiple_of(4) {
        bin.data.push(0);
    }
    let mut lamina = json!({
        "model": info.model,
        "side": info.side,
        "globals": info.globals,
        "mapping": "lamina export: see lamina_core::export::gltf",
    });
    if let (Some(l), Some(o)) = (info.layered, lamina.as_object_mut()) {
        o.insert(
            "layered_table".into(),
            json!({ "nodes_per_axis": l.nodes, "samples_per_node": l.samples, "seed": l.seed }),
        );
    }
    let doc = json!({
        "asset": {
            "version": "2.0",
            "generator": concat!("Lamina ", env!("CARGO_PKG_VERSION")),
        },
        "extensionsUsed": ["KHR_materials_diffuse_transmission", "KHR_materials_ior"],
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "name": "lamina material", "mesh": 0 }],
        "meshes": [{
            "name": "lamina material",
            "primitives": [{
                "attributes": { "POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2 },
                "indices": 3,
                "material": 0,
                "mode": TRIANGLES,
            }],
        }],
        "materials": [{
            "name": "lamina material",
            "pbrMetallicRoughness": {
                "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                "baseColorTexture": { "index": 0 },
                "metallicFactor": 0.0,
                "roughnessFactor": info.roughness,
            },
            "doubleSided": true,
            "alphaMode": "OPAQUE",
            "extensions": {
                "KHR_materials_ior": { "ior": info.ior },
                "KHR_materials_diffuse_transmission": {
                    "diffuseTransmissionFactor": 1.0,
                    "diffuseTransmissionTexture": { "index": 2 },
                    "diffuseTransmissionColorFactor": [1.0, 1.0, 1.0],
                    "diffuseTransmissionColorTexture": { "index": 1 },
                },
            },
            "extras": { "lamina": lamina },
        }],
        "samplers": [{
            "magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR,
            "wrapS": CLAMP_TO_EDGE, "wrapT": CLAMP_TO_EDGE,
        }],
        "textures": textures,
        "images": image_json,
        "accessors": accessors,
        "bufferViews": bin.views,
        "buffers": [{ "byteLength": bin.data.len() }],
    });
    let mut json_bytes = serde_json::to_vec(&doc).map_err(|e| ExportError::Json(e.to_string()))?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.data.len();
    let len32 = |x: usize| u32::try_from(x).map_err(|_| ExportError::TooLarge);
    let mut out = Vec::with_capacity(total);
    out.extend(GLB_MAGIC.to_le_bytes());
    out.extend(2u32.to_le_bytes());
    out.extend(len32(total)?.to_le_bytes());
    out.extend(len32(json_bytes.len())?.to_le_bytes());
    out.extend(CHUNK_JSON.to_le_bytes());
    out.extend(&json_bytes);
    out.extend(len32(bin.data.len())?.to_le_bytes());
    out.extend(CHUNK_BIN.to_le_bytes());
    out.extend(&bin.data);
    Ok(out)
}

/// Splits a GLB into its JSON document and its binary chunk (empty when absent),
/// checking the header and chunk structure.
pub fn read_glb(bytes: &[u8]) -> Result<(Value, Vec<u8>), ExportError> {
    let bad = |m: &str| ExportError::NotGlb(m.to_string());
    let u32_at = |o: usize| -> Result<u32, ExportError> {
        bytes
            .get(o..o + 4)
            .and_then(|s| s.try_into().ok())
            .map(u32::from_le_bytes)
            .ok_or_else(|| bad("truncated"))
    };
    if u32_at(0)? != GLB_MAGIC {
        return Err(bad("wrong magic (expected \"glTF\")"));
    }
    if u32_at(4)? != 2 {
        return Err(bad("not GLB version 2"));
    }
    if u32_at(8)? as usize != bytes.len() {
        return Err(bad("header length differs from the file's"));
    }
    let json_len = u32_at(12)? as usize;
    if u32_at(16)? != CHUNK_JSON || !json_len.is_multiple_of(4) {
        return Err(bad("the first chunk is not a 4-byte aligned JSON chunk"));
    }
    let json_end = 20 + json_len;
    let json_bytes = bytes
        .get(20..json_end)
        .ok_or_else(|| bad("truncated JSON chunk"))?;
    let doc: Value =
        serde_json::from_slice(json_bytes).map_err(|e| bad(&format!("JSON chunk: {e}")))?;
    if json_end == bytes.len() {
        return Ok((doc, Vec::new()));
    }
    let bin_len = u32_at(json_end)? as usize;
    if u32_at(json_end + 4)? != CHUNK_BIN || !bin_len.is_multiple_of(4) {
        return Err(bad("the second chunk is not a 4-byte aligned BIN chunk"));
    }
    let bin = bytes
        .get(json_end + 8..json_end + 8 + bin_len)
        .ok_or_else(|| bad("truncated BIN chunk"))?;
    if json_end + 8 + bin_len != bytes.len() {
        return Err(bad("bytes after the BIN chunk"));
    }
    Ok((doc, bin.to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::examples;

    fn leaf(model: ModelKind, res: usize) -> Material {
        examples::make("example:leaf", model, res, 3).unwrap()
    }

    fn accessor_f32(doc: &Value, bin: &[u8], a: usize) -> Vec<f32> {
        let acc = &doc["accessors"][a];
        let view = &doc["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
        let off = view["byteOffset"].as_u64().unwrap() as usize;
        let len = view["byteLength"].as_u64().unwrap() as usize;
        bin[off..off + len]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    fn image(doc: &Value, bin: &[u8], i: usize) -> image::DynamicImage {
        let view = &doc["bufferViews"][doc["images"][i]["bufferView"].as_u64().unwrap() as usize];
        let off = view["byteOffset"].as_u64().unwrap() as usize;
        let len = view["byteLength"].as_u64().unwrap() as usize;
        image::load_from_memory_with_format(&bin[off..off + len], image::ImageFormat::Png).unwrap()
    }

    #[test]
    fn glb_structure_accessors_and_indices() {
        let m = leaf(ModelKind::Basic, 48);
        let glb = material_to_glb(&m, &GltfOptions::default()).unwrap();
        // Header and chunks.
        assert_eq!(&glb[0..4], b"glTF");
        assert_eq!(u32::from_le_bytes(glb[4..8].try_into().unwrap()), 2);
        assert_eq!(
            u32::from_le_bytes(glb[8..12].try_into().unwrap()) as usize,
            glb.len()
        );
        assert_eq!(&glb[16..20], b"JSON");
        let (doc, bin) = read_glb(&glb).unwrap();
        assert_eq!(doc["asset"]["version"], "2.0");
        assert_eq!(
            doc["buffers"][0]["byteLength"].as_u64().unwrap() as usize,
            bin.len()
        );
        // Every buffer view inside the buffer, 4-byte aligned.
        for v in doc["bufferViews"].as_array().unwrap() {
            let off = v["byteOffset"].as_u64().unwrap() as usize;
            assert!(off.is_multiple_of(4));
            assert!(off + v["byteLength"].as_u64().unwrap() as usize <= bin.len());
        }
        let acc = doc["accessors"].as_array().unwrap();
        let n = acc[0]["count"].as_u64().unwrap() as usize;
        let pos = accessor_f32(&doc, &bin, 0);
        let nrm = accessor_f32(&doc, &bin, 1);
        let uv = accessor_f32(&doc, &bin, 2);
        assert_eq!((pos.len(), nrm.len(), uv.len()), (3 * n, 3 * n, 2 * n));
        for a in acc.iter().take(3) {
            assert_eq!(a["count"].as_u64().unwrap() as usize, n);
        }
        // POSITION min/max are exactly the data's.
        let as_f32 = |v: &Value| -> Vec<f32> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        };
        let (lo, hi): (Vec<f32>, Vec<f32>) = (0..3)
            .map(|c| {
                let vals = pos.iter().skip(c).step_by(3);
                let lo = vals.clone().fold(f32::INFINITY, |a, &b| a.min(b));
                (lo, vals.fold(f32::NEG_INFINITY, |a, &b| a.max(b)))
            })
            .unzip();
        assert_eq!(as_f32(&acc[0]["min"]), lo);
        assert_eq!(as_f32(&acc[0]["max"]), hi);
        // Within the object plane in metres, heights of a few mm.
        for p in pos.chunks_exact(3) {
            assert!(
                p[0].abs() <= 0.050 && p[1].abs() <= 0.055 && p[2].abs() < 0.02,
                "{p:?}"
            );
        }
        // Unit normals, facing the front on the whole.
        let mean_nz: f32 = nrm.chunks_exact(3).map(|v| v[2]).sum::<f32>() / n as f32;
        assert!(mean_nz > 0.9, "mean normal z {mean_nz}");
        for v in nrm.chunks_exact(3) {
            assert!(((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() - 1.0).abs() < 1e-5);
        }
        // UVs in [0, 1]; and each vertex's UV maps back to its position on the plane.
        for (p, t) in pos.chunks_exact(3).zip(uv.chunks_exact(2)) {
            assert!((0.0..=1.0).contains(&t[0]) && (0.0..=1.0).contains(&t[1]));
            let x = (-50.0 + f64::from(t[0]) * 100.0) * 1e-3;
            let y = (55.0 - f64::from(t[1]) * 110.0) * 1e-3;
            assert!((f64::from(p[0]) - x).abs() < 1e-6 && (f64::from(p[1]) - y).abs() < 1e-6);
        }
        // Indices: a whole number of triangles, all in range, every vertex used.
        let ia = &acc[3];
        assert_eq!(ia["componentType"], UNSIGNED_INT);
        let view = &doc["bufferViews"][ia["bufferView"].as_u64().unwrap() as usize];
        assert_eq!(view["target"], ELEMENT_ARRAY_BUFFER);
        let off = view["byteOffset"].as_u64().unwrap() as usize;
        let count = ia["count"].as_u64().unwrap() as usize;
        let idx: Vec<u32> = bin[off..off + 4 * count]
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert!(count > 0 && count.is_multiple_of(3));
        assert!(idx.iter().all(|&i| (i as usize) < n));
        let mut used = vec![false; n];
        idx.iter().for_each(|&i| used[i as usize] = true);
        assert!(used.iter().all(|&u| u));
        assert_eq!(ia["max"][0].as_u64().unwrap() as usize, n - 1);
        // Fewer vertices than texels: the background is dropped; the mesh covers roughly
        // the mask.
        let inside = m.mask.data.iter().filter(|&&v| v >= 128).count();
        assert!(
            n <= inside && n * 10 >= inside * 8,
            "{n} vertices, {inside} texels inside"
        );
        // Counter-clockwise seen from the front: face normals agree with +z.
        for t in idx.chunks_exact(3) {
            let p = |i: u32| &pos[3 * i as usize..3 * i as usize + 3];
            let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
            let z = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
            assert!(z > 0.0);
        }
        // The material and its extension.
        let mat = &doc["materials"][0];
        assert_eq!(mat["doubleSided"], true);
        assert_eq!(mat["alphaMode"], "OPAQUE");
        assert_eq!(mat["pbrMetallicRoughness"]["metallicFactor"], 0.0);
        let r = mat["pbrMetallicRoughness"]["roughnessFactor"]
            .as_f64()
            .unwrap();
        assert!((r - 0.2f64.sqrt()).abs() < 1e-12);
        assert_eq!(mat["extensions"]["KHR_materials_ior"]["ior"], 1.45);
        let dt = &mat["extensions"]["KHR_materials_diffuse_transmission"];
        assert_eq!(dt["diffuseTransmissionTexture"]["index"], 2);
        assert_eq!(dt["diffuseTransmissionColorTexture"]["index"], 1);
        let used: Vec<&str> = doc["extensionsUsed"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert!(used.contains(&"KHR_materials_diffuse_transmission"));
        assert!(used.contains(&"KHR_materials_ior"));
        // Images decode at the texture size.
        for i in 0..3 {
            let img = image(&doc, &bin, i);
            assert_eq!(
                (img.width() as usize, img.height() as usize),
                (m.width, m.height)
            );
        }
    }

    #[test]
    fn textures_reproduce_the_basic_models_reflectance_and_transmittance() {
        let m = leaf(ModelKind::Basic, 48);
        let glb = material_to_glb(&m, &GltfOptions::default()).unwrap();
        let (doc, bin) = read_glb(&glb).unwrap();
        let base = image(&doc, &bin, 0).to_rgb8();
        let color = image(&doc, &bin, 1).to_rgb8();
        let strength = image(&doc, &bin, 2).to_luma_alpha8();
        let lin = |v: u8| crate::color::srgb_to_linear(f64::from(v) / 255.0);
        let mut checked = 0;
        for (i, j) in [(24, 24), (20, 30), (28, 16), (24, 40), (16, 24)] {
            if !m.mask.is_set(i, j) {
                continue;
            }
            let p = m.basic_at(i, j);
            let (b, c) = (
                base.get_pixel(i as u32, j as u32),
                color.get_pixel(i as u32, j as u32),
            );
            let t = f64::from(strength.get_pixel(i as u32, j as u32)[1]) / 255.0;
            for k in 0..3 {
                // 8-bit quantisation: half a step of sRGB (and of t) in linear terms.
                let r = (1.0 - t) * lin(b[k]);
                let tr = t * lin(c[k]);
                let tol = 0.5 / 255.0 * 1.5 + 0.5 / 255.0;
                assert!(
                    (r - p.diffuse_front[k]).abs() < tol,
                    "R at ({i},{j})[{k}]: {r} vs {p:?}"
                );
                assert!(
                    (tr - p.transmission[k]).abs() < tol,
                    "T at ({i},{j})[{k}]: {tr} vs {p:?}"
                );
            }
            checked += 1;
        }
        assert!(checked >= 3);
    }

    #[test]
    fn decimation_bounds_the_grid() {
        let m = leaf(ModelKind::Basic, 64);
        let opts = GltfOptions {
            max_side: 16,
            ..GltfOptions::default()
        };
        let (doc, _) = read_glb(&material_to_glb(&m, &opts).unwrap()).unwrap();
        let n = doc["accessors"][0]["count"].as_u64().unwrap() as usize;
        assert!(n > 16 && n <= 16 * 16, "{n} vertices");
        let full = read_glb(&material_to_glb(&m, &GltfOptions::default()).unwrap())
            .unwrap()
            .0;
        assert!(full["accessors"][0]["count"].as_u64().unwrap() as usize > 4 * n);
        // Still the same extent (up to the mask's outline at the coarse grid).
        let span = |d: &Value| {
            d["accessors"][0]["max"][1].as_f64().unwrap()
                - d["accessors"][0]["min"][1].as_f64().unwrap()
        };
        assert!((span(&doc) - span(&full)).abs() < 0.015);
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut m = leaf(ModelKind::Basic, 32);
        let opts = GltfOptions::default();
        assert_eq!(
            material_to_glb(
                &m,
                &GltfOptions {
                    max_side: 1,
                    ..opts
                }
            ),
            Err(ExportError::BadMaxSide(1))
        );
        let mut empty = m.clone();
        empty.mask.data.iter_mut().for_each(|v| *v = 0);
        assert_eq!(material_to_glb(&empty, &opts), Err(ExportError::EmptyMesh));
        let mut nan = m.clone();
        nan.globals.insert("ior".into(), f64::NAN);
        assert!(matches!(
            material_to_glb(&nan, &opts),
            Err(ExportError::BadGlobal { .. })
        ));
        m.textures.remove("transmission");
        assert_eq!(
            material_to_glb(&m, &opts),
            Err(ExportError::MissingTexture("transmission".into()))
        );
        assert!(matches!(
            read_glb(b"glTF\x02\0\0\0"),
            Err(ExportError::NotGlb(_))
        ));
        assert!(matches!(read_glb(&[0u8; 20]), Err(ExportError::NotGlb(_))));
    }

    #[test]
    fn layered_export_matches_the_table_and_reports_progress() {
        let m = leaf(ModelKind::Layered, 32);
        let opts = GltfOptions {
            layered: LayeredSettings {
                nodes: 3,
                samples: 256,
                seed: 2,
            },
            ..GltfOptions::default()
        };
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let glb = material_to_glb_with_progress(&m, &opts, &|done, total| {
            assert!(done <= total);
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .unwrap();
        assert!(calls.into_inner() >= 2);
        let (doc, bin) = read_glb(&glb).unwrap();
        let lamina = &doc["materials"][0]["extras"]["lamina"];
        assert_eq!(lamina["model"], "layered");
        assert_eq!(lamina["layered_table"]["nodes_per_axis"], 3);
        // The leaf reflects and transmits little, mostly green (examples doc).
        let base = image(&doc, &bin, 0).to_rgb8();
        let (i, j) = (m.width / 2, m.height / 2);
        assert!(m.mask.is_set(i, j));
        let b = base.get_pixel(i as u32, j as u32);
        assert!(b[1] > b[0] && b[1] > b[2], "base colour {b:?}");
        // Deterministic.
        assert_eq!(glb, material_to_glb(&m, &opts).unwrap());
    }
}
