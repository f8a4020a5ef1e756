// The layered model's pre-integrated estimator (paper Sec. 5.4), an f32 port of
// lamina-core's `layered::walk` for point queries (`Query::Point`, `Estimator::Preintegrated`,
// values only). One call of `layered_sample_channel` is one path sample of one colour
// channel, exactly as `walk::sample` draws it in core, with a GPU random number generator
// in place of core's PCG stream. Needs common.wgsl.

// --- Random numbers: PCG-RXS-M-XS 32 (O'Neill 2014), one stream per invocation. ---
var<private> rng_state: u32;

fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Seeds the stream from up to three keys (pixel, frame or sample index, salt).
fn rng_seed(a: u32, b: u32, c: u32) {
    rng_state = pcg_hash(a ^ pcg_hash(b ^ pcg_hash(c)));
}

// Uniform in [0, 1) with 24 random bits.
fn rng_next() -> f32 {
    rng_state = rng_state * 747796405u + 2891336453u;
    let s = rng_state;
    let word = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return f32(((word >> 22u) ^ word) >> 8u) * (1.0 / 16777216.0);
}

fn rng_next_2d() -> vec2f {
    let x = rng_next();
    return vec2f(x, rng_next());
}

// --- One colour channel of the stack (slab.rs). Index x = front, y = back. ---
struct Channel {
    albedo: vec2f,
    thickness: vec2f,
    g: vec2f,
    roughness: vec2f,
    ior: f32,
}

fn slab_depth(c: Channel, u: f32) -> f32 {
    if (u <= 1.0) { return c.thickness.x * u; }
    return c.thickness.x + c.thickness.y * (u - 1.0);
}

fn slab_u_of(c: Channel, s: f32) -> f32 {
    if (s <= c.thickness.x) { return s / c.thickness.x; }
    return min(1.0 + (s - c.thickness.x) / c.thickness.y, 2.0);
}

fn layer_pick(v: vec2f, l: u32) -> f32 {
    return select(v.x, v.y, l == 1u);
}

// The interface at depth 0 (front: alpha_front, eta = ior) or 2 (back: alpha_back, 1/ior).
fn iface_alpha(c: Channel, back: bool) -> f32 { return select(c.roughness.x, c.roughness.y, back); }
fn iface_eta(c: Channel, back: bool) -> f32 { return select(c.ior, 1.0 / c.ior, back); }

// preintegral::exp_linear_integral — ∫_{s_a}^{s_b} e^{k s + b} ds without overflow.
fn exp_linear_integral(k: f32, b: f32, s_a: f32, s_b: f32) -> f32 {
    let len = s_b - s_a;
    if (len <= 0.0) { return 0.0; }
    if (k > 0.0) {
        return exp(k * s_b + b) * len * exprel(-(k * len));
    }
    return exp(k * s_a + b) * len * exprel(k * len);
}

// preintegral::segment_piece — ∫ e^{−|s−s₀|/μ − L(s)/μₑ} ds / μ over [s_a, s_b].
fn segment_piece(s0: f32, deeper: bool, mu: f32, exit_back: bool, mu_e: f32, total: f32,
                 s_a: f32, s_b: f32) -> f32 {
    let im = 1.0 / mu;
    let ie = 1.0 / mu_e;
    var k: f32;
    var b: f32;
    if (deeper && !exit_back) {
        k = -(im + ie); b = s0 * im;
    } else if (deeper) {
        k = ie - im; b = s0 * im - total * ie;
    } else if (!exit_back) {
        k = im - ie; b = -(s0 * im);
    } else {
        k = im + ie; b = -(s0 * im) - total * ie;
    }
    return exp_linear_integral(k, b, s_a, s_b) * im;
}

// walk.rs's Connection: travel direction e inside, its cosine, the exit, f̃/pdf.
struct Connection { e: vec3f, mu_e: f32, exit_back: bool, x: f32, ok: bool }

fn point_connection(c: Channel, wo: vec3f) -> Connection {
    let back = wo.z < 0.0;
    if (c.ior == 1.0) {
        return Connection(wo, abs(wo.z), back, 1.0 / abs(wo.z), true);
    }
    let s = iface_sample_refraction(wo, iface_alpha(c, back), iface_eta(c, back), rng_next_2d());
    if (!s.ok) { return Connection(vec3f(0.0), 0.0, back, 0.0, false); }
    let mu_e = abs(s.d.z);
    return Connection(-s.d, mu_e, back, s.w / mu_e, true);
}

// Walk::segment_connection — the expected connection of the next vertex of the segment
// leaving normalised depth u (optical depth s0) along d, integrated in closed form.
fn segment_connection(c: Channel, wo: vec3f, u: f32, s0: f32, d: vec3f) -> f32 {
    let deeper = d.z < 0.0;
    let mu = abs(d.z);
    let total = c.thickness.x + c.thickness.y;
    // Up to two pieces (layer, u_a, u_b).
    var l0 = 0u; var a0 = 0.0; var b0 = 0.0;
    var l1 = 0u; var a1 = 0.0; var b1 = 0.0;
    var n = 1u;
    if (deeper && u < 1.0) {
        l0 = 0u; a0 = u; b0 = 1.0; l1 = 1u; a1 = 1.0; b1 = 2.0; n = 2u;
    } else if (deeper) {
        l0 = 1u; a0 = u; b0 = 2.0;
    } else if (u > 1.0) {
        l0 = 1u; a0 = 1.0; b0 = u; l1 = 0u; a1 = 0.0; b1 = 1.0; n = 2u;
    } else {
        l0 = 0u; a0 = 0.0; b0 = u;
    }
    let con = point_connection(c, wo);
    if (!con.ok) { return 0.0; }
    let cs = dot(d, con.e);
    var sum = layer_pick(c.albedo, l0) * hg_eval(cs, layer_pick(c.g, l0))
        * segment_piece(s0, deeper, mu, con.exit_back, con.mu_e, total,
                        slab_depth(c, a0), slab_depth(c, b0));
    if (n == 2u) {
        sum += layer_pick(c.albedo, l1) * hg_eval(cs, layer_pick(c.g, l1))
            * segment_piece(s0, deeper, mu, con.exit_back, con.mu_e, total,
                            slab_depth(c, a1), slab_depth(c, b1));
    }
    return sum * con.x;
}

const RR_START: u32 = 6u;

// walk::sample with Query::Point and the pre-integrated estimator: one path sample of
// F(wi, wo) for one channel; max_bounces counts every scattering vertex (model.md).
fn layered_sample_channel(c: Channel, wi: vec3f, wo: vec3f, max_bounces: u32) -> f32 {
    var tally = 0.0;
    let matched = c.ior == 1.0;
    let n_if = select(1u, 0u, matched);
    let entry_back = wi.z < 0.0;
    if (max_bounces == 0u || wi.z == 0.0) { return 0.0; }
    // Zeroth order: reflection off the entry interface.
    if (!matched && wo.z * wi.z > 0.0) {
        tally += iface_eval(wi, wo, iface_alpha(c, entry_back), iface_eta(c, entry_back));
    }
    // Entry refraction.
    var d = -wi;
    var w = 1.0;
    var k = 0u;
    if (!matched) {
        let s = iface_sample_refraction(wi, iface_alpha(c, entry_back), iface_eta(c, entry_back),
                                        rng_next_2d());
        if (!s.ok) { return tally; }
        d = s.d; w = s.w; k = 1u;
    }
    var u = select(0.0, 2.0, entry_back);
    var from_interface = true;
    let total = c.thickness.x + c.thickness.y;
    // Bounded loop: each pass adds a vertex, so max_bounces + 1 passes always suffice.
    for (var guard = 0u; guard <= max_bounces; guard++) {
        let mu = abs(d.z);
        if (mu < 1e-7 || w == 0.0) { break; }
        let deeper = d.z < 0.0;
        let s0 = slab_depth(c, u);
        let s_end = select(0.0, total, deeper);
        if (from_interface && k + n_if <= max_bounces) {
            // Direct exit: the flight reaches the boundary it travels toward, unscattered.
            let tr = exp(-abs(s_end - s0) / mu);
            if (!matched && (wo.z < 0.0) == deeper) {
                tally += w * tr * iface_eval(-d, wo, iface_alpha(c, deeper), iface_eta(c, deeper));
            }
        }
        if (k + 1u + n_if <= max_bounces) {
            tally += w * segment_connection(c, wo, u, s0, d);
        }
        // Free flight, sampled.
        let t = -log(1.0 - rng_next());
        let s_new = select(s0 - t * mu, s0 + t * mu, deeper);
        let reached = select(s_new <= 0.0, s_new >= s_end, deeper);
        if (reached) {
            if (matched || k + 2u > max_bounces) { break; }
            let r = iface_sample_reflection(-d, iface_alpha(c, deeper), iface_eta(c, deeper),
                                            rng_next_2d());
            if (!r.ok) { break; }
            w *= r.w;
            d = r.d;
            k += 1u;
            u = select(0.0, 2.0, deeper);
            from_interface = true;
        } else {
            let u_new = slab_u_of(c, s_new);
            let l = select(0u, 1u, u_new > 1.0);
            w *= layer_pick(c.albedo, l);
            k += 1u;
            u = u_new;
            if (k + 1u + n_if > max_bounces) { break; }
            if (k >= RR_START) {
                let q = min(abs(w), 1.0);
                if (q < 0.5) {
                    if (rng_next() >= q) { break; }
                    w = w / q;
                }
            }
            d = hg_sample(d, layer_pick(c.g, l), rng_next_2d());
            from_interface = false;
        }
    }
    return tally;
}

// The layered parameters at one point (the 13 per-texel numbers minus height, and the
// globals): RGB in xyz.
struct LayeredPoint {
    albedo_front: vec3f,
    albedo_back: vec3f,
    thickness_front: vec3f,
    thickness_back: vec3f,
    g: vec2f,
    roughness: vec2f,
    ior: f32,
}

fn layered_channel(p: LayeredPoint, i: u32) -> Channel {
    return Channel(vec2f(p.albedo_front[i], p.albedo_back[i]),
                   vec2f(p.thickness_front[i], p.thickness_back[i]), p.g, p.roughness, p.ior);
}

// One path sample per channel of F(wi, wo), as `layered::eval_sample` (1/sr, no cosine).
fn layered_sample(p: LayeredPoint, wi: vec3f, wo: vec3f, max_bounces: u32) -> vec3f {
    return vec3f(layered_sample_channel(layered_channel(p, 0u), wi, wo, max_bounces),
                 layered_sample_channel(layered_channel(p, 1u), wi, wo, max_bounces),
                 layered_sample_channel(layered_channel(p, 2u), wi, wo, max_bounces));
}
