// Shared scattering building blocks, a line-by-line f32 port of lamina-core's `bsdf`
// (ggx.rs, fresnel.rs, dielectric.rs, hg.rs) and `math::exprel`. core is the source of
// truth: every function here names its original, and the native test
// (web/tests/wgsl_models.rs) checks the composite models against core.
// Frames as in model.md: +z is the front normal, directions point away from the surface.

const PI: f32 = 3.14159265358979;

struct Dir { d: vec3f, w: f32, ok: bool }

// ggx::d — GGX normal distribution, alpha is Walter's α (no squaring).
fn ggx_d(m: vec3f, alpha: f32) -> f32 {
    if (m.z <= 0.0) { return 0.0; }
    let a2 = alpha * alpha;
    let c2 = m.z * m.z;
    let denom = c2 * (a2 - 1.0) + 1.0;
    return a2 / (denom * denom * PI);
}

// ggx::g1 — separable Smith masking, 1 / (1 + Λ(v)) with
// Λ = (√(1 + α² tan²θ) − 1) / 2, written x / (2 (√(1 + x) + 1)) against f32 cancellation.
fn ggx_g1(v: vec3f, m: vec3f, alpha: f32) -> f32 {
    if (dot(v, m) * v.z <= 0.0) { return 0.0; }
    let c2 = v.z * v.z;
    if (c2 <= 0.0) { return 0.0; }
    let x = alpha * alpha * max(1.0 - c2, 0.0) / c2;
    let lambda = x / (2.0 * (sqrt(1.0 + x) + 1.0));
    return 1.0 / (1.0 + lambda);
}

// ggx::sample_vndf — visible normals (Heitz 2018) for v.z > 0.
fn ggx_sample_vndf(v: vec3f, alpha: f32, u: vec2f) -> vec3f {
    let vh = normalize(vec3f(alpha * v.x, alpha * v.y, v.z));
    let len2 = vh.x * vh.x + vh.y * vh.y;
    var t1 = vec3f(1.0, 0.0, 0.0);
    if (len2 > 0.0) { t1 = vec3f(-vh.y, vh.x, 0.0) / sqrt(len2); }
    let t2 = cross(vh, t1);
    let r = sqrt(u.x);
    let phi = 2.0 * PI * u.y;
    let p1 = r * cos(phi);
    var p2 = r * sin(phi);
    let s = 0.5 * (1.0 + vh.z);
    p2 = (1.0 - s) * sqrt(max(1.0 - p1 * p1, 0.0)) + s * p2;
    let p3 = sqrt(max(1.0 - p1 * p1 - p2 * p2, 0.0));
    let nh = t1 * p1 + t2 * p2 + vh * p3;
    return normalize(vec3f(alpha * nh.x, alpha * nh.y, max(nh.z, 1e-7)));
}

// fresnel::dielectric — exact unpolarised Fresnel, eta = n_t / n_i, TIR gives 1.
fn fresnel_dielectric(cos_i: f32, eta: f32) -> f32 {
    let ci = min(abs(cos_i), 1.0);
    let s2t = (1.0 - ci * ci) / (eta * eta);
    if (s2t >= 1.0) { return 1.0; }
    let ct = sqrt(1.0 - s2t);
    let rs = (ci - eta * ct) / (ci + eta * ct);
    let rp = (eta * ci - ct) / (eta * ci + ct);
    return (rs * rs + rp * rp) * 0.5;
}

fn fresnel_f0(eta: f32) -> f32 {
    let r = (eta - 1.0) / (eta + 1.0);
    return r * r;
}

fn reflect_about(v: vec3f, m: vec3f) -> vec3f {
    return m * (2.0 * dot(v, m)) - v;
}

// fresnel::refract — v on its own side (v·m > 0) into relative index eta; ok = false on TIR.
fn refract_through(v: vec3f, m: vec3f, eta: f32) -> Dir {
    let c = dot(v, m);
    let s2t = max(1.0 - c * c, 0.0) / (eta * eta);
    if (s2t >= 1.0) { return Dir(vec3f(0.0), 0.0, false); }
    let ct = sqrt(1.0 - s2t);
    return Dir(normalize(m * (c / eta - ct) - v / eta), 1.0, true);
}

fn flip_z(v: vec3f) -> vec3f { return vec3f(v.x, v.y, -v.z); }

// dielectric::RoughDielectric — boundary at z = 0, upper medium index 1, lower `eta`.
// (n_a, n_b): the indices of a's side and of the other side.
fn iface_indices(a_z: f32, eta: f32) -> vec2f {
    if (a_z > 0.0) { return vec2f(1.0, eta); }
    return vec2f(eta, 1.0);
}

// RoughDielectric::eval — the symmetric kernel f̃ = f_Walter · n_a / n_b in 1/sr.
fn iface_eval(a: vec3f, b: vec3f, alpha: f32, eta: f32) -> f32 {
    if (a.z == 0.0 || b.z == 0.0) { return 0.0; }
    let n = iface_indices(a.z, eta);
    if (a.z * b.z > 0.0) {
        var h = normalize(a + b);
        if (h.z < 0.0) { h = -h; }
        let f = fresnel_dielectric(abs(dot(a, h)), n.y / n.x);
        let dg = ggx_d(h, alpha) * ggx_g1(a, h, alpha) * ggx_g1(b, h, alpha);
        return f * dg / (abs(a.z) * abs(b.z) * 4.0);
    }
    let hs = -(a * n.x + b * n.y);
    if (length(hs) < 1e-6) { return 0.0; }
    var h = normalize(hs);
    if (h.z < 0.0) { h = -h; }
    let ah = dot(a, h);
    let bh = dot(b, h);
    let g = ggx_g1(a, h, alpha) * ggx_g1(b, h, alpha);
    if (g == 0.0) { return 0.0; }
    let f = fresnel_dielectric(abs(ah), n.y / n.x);
    let denom = ah * n.x + bh * n.y;
    return abs(ah * bh) / abs(a.z * b.z) * (1.0 - f) * ggx_d(h, alpha) * g * n.x * n.y
        / (denom * denom);
}

// RoughDielectric::sample_reflection — weight F(a·m) G1(b, m).
fn iface_sample_reflection(a: vec3f, alpha: f32, eta: f32, u: vec2f) -> Dir {
    let flip = a.z < 0.0;
    let n = iface_indices(a.z, eta);
    var ao = a;
    if (flip) { ao = flip_z(a); }
    if (ao.z <= 0.0) { return Dir(vec3f(0.0), 0.0, false); }
    let m = ggx_sample_vndf(ao, alpha, u);
    var b = reflect_about(ao, m);
    if (b.z <= 0.0) { return Dir(vec3f(0.0), 0.0, false); }
    let w = fresnel_dielectric(dot(ao, m), n.y / n.x) * ggx_g1(b, m, alpha);
    if (flip) { b = flip_z(b); }
    return Dir(b, w, true);
}

// RoughDielectric::sample_refraction — weight (n_a / n_b) (1 − F(a·m)) G1(b, m).
fn iface_sample_refraction(a: vec3f, alpha: f32, eta: f32, u: vec2f) -> Dir {
    let flip = a.z < 0.0;
    let n = iface_indices(a.z, eta);
    var ao = a;
    if (flip) { ao = flip_z(a); }
    if (ao.z <= 0.0) { return Dir(vec3f(0.0), 0.0, false); }
    let m = ggx_sample_vndf(ao, alpha, u);
    let t = refract_through(ao, m, n.y / n.x);
    if (!t.ok || t.d.z >= 0.0) { return Dir(vec3f(0.0), 0.0, false); }
    let w = n.x / n.y * (1.0 - fresnel_dielectric(dot(ao, m), n.y / n.x)) * ggx_g1(t.d, m, alpha);
    var b = t.d;
    if (flip) { b = flip_z(b); }
    return Dir(b, w, true);
}

// hg::eval — Henyey–Greenstein per steradian.
fn hg_eval(cos_theta: f32, g: f32) -> f32 {
    let denom = 1.0 + g * g - 2.0 * g * cos_theta;
    return (1.0 - g * g) / (denom * sqrt(denom) * 4.0 * PI);
}

// V3::basis — Duff et al. 2017.
fn basis_t(n: vec3f) -> vec3f {
    let sign = select(-1.0, 1.0, n.z >= 0.0);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    return vec3f(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
}
fn basis_b(n: vec3f) -> vec3f {
    let sign = select(-1.0, 1.0, n.z >= 0.0);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    return vec3f(b, sign + n.y * n.y * a, -n.y);
}

// hg::sample — the propagation direction after scattering, density hg_eval(dir·result).
fn hg_sample(dir: vec3f, g: f32, u: vec2f) -> vec3f {
    var cos_theta = 1.0 - 2.0 * u.x;
    if (abs(g) >= 1e-3) {
        let s = (1.0 - g * g) / (1.0 - g + 2.0 * g * u.x);
        cos_theta = clamp((1.0 + g * g - s * s) / (2.0 * g), -1.0, 1.0);
    }
    let sin_theta = sqrt(max(1.0 - cos_theta * cos_theta, 0.0));
    let phi = 2.0 * PI * u.y;
    return normalize(basis_t(dir) * (sin_theta * cos(phi)) + basis_b(dir) * (sin_theta * sin(phi))
        + dir * cos_theta);
}

// math::exprel — (eˣ − 1)/x; in f32 the series holds to |x| < 1e-2 (error < 1e-10).
fn exprel(x: f32) -> f32 {
    if (abs(x) < 1e-2) {
        return 1.0 + x * (0.5 + x * (1.0 / 6.0 + x * (1.0 / 24.0)));
    }
    return (exp(x) - 1.0) / x;
}
