// The viewer's passes (needs common.wgsl, basic.wgsl, layered.wgsl before it):
// - vs_mesh / fs_accumulate: the displaced mesh under a point light, written as
//   `previous + new sample` into a float target (ping-pong, no blending needed), alpha
//   counting samples; the layered model adds one Monte Carlo estimate per frame;
// - vs_full / fs_display: average, exposure, tone mapping and sRGB encoding.
// Measurement model of model.md without the self-shadowing term V:
// L = F(wi, wo) · I · max(0, −n_l·wi) · |n·wi| / r².

struct Frame {
    view_proj: mat4x4f,
    camera: vec4f,
    light: vec4f,
    // xyz: unit emission axis of the Lambertian source.
    light_axis: vec4f,
    // rgb: radiant intensity along the axis.
    intensity: vec4f,
    // object_plane: min.x, min.y, max.x, max.y (mm).
    plane: vec4f,
    // Layered globals: g_front, g_back, roughness_front, roughness_back.
    layered_g_rough: vec4f,
    // x: ior (layered), y: exposure (stops), z: height min, w: height max (mm).
    misc: vec4f,
    // x: view (0 radiance, 1–4 parameter texture, 5 normals, 6 mask, 7 height),
    // y: model (0 basic, 1 layered), z: frame index, w: 1 = restart accumulation.
    mode: vec4u,
    // x: tone map (0 clamp, 1 Reinhard, 2 ACES), y: encode sRGB in the shader,
    // z: max_bounces, w: texture layers in use.
    display: vec4u,
}

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<uniform> basic_globals: BasicGlobals;
// Layers 0..3: the model's RGB textures in ModelKind::texture_names order; layer 4:
// (mask, height mm, 0, 0).
@group(0) @binding(2) var textures: texture_2d_array<f32>;
@group(1) @binding(0) var previous: texture_2d<f32>;

struct MeshOut {
    @builtin(position) pos: vec4f,
    @location(0) world: vec3f,
    @location(1) normal: vec3f,
    @location(2) uv: vec2f,
}

@vertex
fn vs_mesh(@location(0) pos: vec3f, @location(1) normal: vec3f, @location(2) uv: vec2f) -> MeshOut {
    var out: MeshOut;
    out.pos = frame.view_proj * vec4f(pos, 1.0);
    out.world = pos;
    out.normal = normal;
    out.uv = uv;
    return out;
}

fn texel_of(uv: vec2f) -> vec2i {
    let size = vec2i(textureDimensions(textures));
    return clamp(vec2i(floor(uv * vec2f(size))), vec2i(0), size - vec2i(1));
}

// A false-colour ramp for scalar channel views.
fn ramp(t: f32) -> vec3f {
    let x = clamp(t, 0.0, 1.0);
    return clamp(vec3f(1.5 - abs(4.0 * x - 3.0), 1.5 - abs(4.0 * x - 2.0), 1.5 - abs(4.0 * x - 1.0)),
                 vec3f(0.0), vec3f(1.0));
}

@fragment
fn fs_accumulate(in: MeshOut) -> @location(0) vec4f {
    let t = texel_of(in.uv);
    let aux = textureLoad(textures, t, 4, 0);
    if (aux.x < 0.5) { discard; }
    let px = vec2i(floor(in.pos.xy));
    var acc = textureLoad(previous, px, 0);
    if (frame.mode.w == 1u) { acc = vec4f(0.0); }
    let view = frame.mode.x;
    if (view >= 1u && view <= 4u) {
        return vec4f(textureLoad(textures, t, i32(view - 1u), 0).rgb, 1.0);
    }
    var n = normalize(in.normal);
    if (view == 5u) { return vec4f(n * 0.5 + 0.5, 1.0); }
    if (view == 6u) { return vec4f(vec3f(aux.x), 1.0); }
    if (view == 7u) {
        let span = max(frame.misc.w - frame.misc.z, 1e-6);
        return vec4f(ramp((aux.y - frame.misc.z) / span), 1.0);
    }
    // Radiance. Local frame of the shading normal (front = +z, the side height
    // displaces toward).
    let tg = basis_t(n);
    let bt = basis_b(n);
    let to_light = frame.light.xyz - in.world;
    let r2 = dot(to_light, to_light);
    let wi_w = to_light / sqrt(r2);
    let wo_w = normalize(frame.camera.xyz - in.world);
    let wi = vec3f(dot(wi_w, tg), dot(wi_w, bt), dot(wi_w, n));
    let wo = vec3f(dot(wo_w, tg), dot(wo_w, bt), dot(wo_w, n));
    let emit = max(0.0, -dot(frame.light_axis.xyz, wi_w));
    let geom = frame.intensity.rgb * emit * abs(wi.z) / r2;
    var f = vec3f(0.0);
    if (frame.mode.y == 0u) {
        let p = BasicTexel(textureLoad(textures, t, 0, 0).rgb, textureLoad(textures, t, 1, 0).rgb,
                           textureLoad(textures, t, 2, 0).rgb);
        f = basic_eval(p, wi, wo);
        return vec4f(f * geom, 1.0);
    }
    let p = LayeredPoint(textureLoad(textures, t, 0, 0).rgb, textureLoad(textures, t, 1, 0).rgb,
                         textureLoad(textures, t, 2, 0).rgb, textureLoad(textures, t, 3, 0).rgb,
                         frame.layered_g_rough.xy, frame.layered_g_rough.zw, frame.misc.x);
    rng_seed(u32(px.x) + 65536u * u32(px.y), frame.mode.z, 0x1a3e7u);
    f = layered_sample(p, wi, wo, frame.display.z);
    return acc + vec4f(f * geom, 1.0);
}

@vertex
fn vs_full(@builtin(vertex_index) i: u32) -> @builtin(position) vec4f {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    return vec4f(x * 2.0 - 1.0, y * 2.0 - 1.0, 0.0, 1.0);
}

fn aces(x: vec3f) -> vec3f {
    // Narkowicz 2015 fit of the ACES filmic curve.
    return clamp((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), vec3f(0.0), vec3f(1.0));
}

fn srgb_encode(c: vec3f) -> vec3f {
    let lo = c * 12.92;
    let hi = 1.055 * pow(c, vec3f(1.0 / 2.4)) - 0.055;
    return select(hi, lo, c <= vec3f(0.0031308));
}

@group(1) @binding(1) var accum: texture_2d<f32>;

@fragment
fn fs_display(@builtin(position) pos: vec4f) -> @location(0) vec4f {
    let a = textureLoad(accum, vec2i(floor(pos.xy)), 0);
    var c = vec3f(0.11, 0.12, 0.14);
    if (a.w > 0.0) {
        c = a.rgb / a.w;
        if (frame.mode.x == 0u) {
            c = max(c * exp2(frame.misc.y), vec3f(0.0));
            if (frame.display.x == 1u) {
                c = c / (1.0 + c);
            } else if (frame.display.x == 2u) {
                c = aces(c);
            }
        }
        c = clamp(c, vec3f(0.0), vec3f(1.0));
        if (frame.display.y == 1u) { c = srgb_encode(c); }
        return vec4f(c, 1.0);
    }
    if (frame.display.y == 0u) { c = pow(c, vec3f(2.2)); }
    return vec4f(c, 1.0);
}
