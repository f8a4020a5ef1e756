//! The object's displaced surface: a height map over `object_plane` (`bundle.md`,
//! "Texture space"), its normals, and ray casting against it.
//!
//! # The surface
//! Texel `(i, j)` of a `W × H` height map holds the height (mm, along `+z`) at its centre
//! (`ObjectPlane::texel_center_mm`). Between texel centres the height is the bilinear
//! interpolation of the four nearest centres; within half a texel of the border it is
//! clamped (the texture coordinate is clamped to the outermost centres), so the surface is
//! defined, continuous, over the whole `object_plane` and nowhere else. It is a thin
//! two-sided sheet: a ray may hit it from above (front) or below (back).
//!
//! Internally everything works in *grid coordinates* `G = (u + ½, v + ½)`, `(u, v)` the
//! continuous texel coordinates of `ObjectPlane::mm_to_texel`. Texel centres sit at integer
//! `G`, and the `(W + 1) × (H + 1)` unit *cells* between them (border cells between a
//! replicated centre and itself, which is the clamping) are exact bilinear patches. The
//! object plane is `G ∈ [½, W + ½] × [½, H + ½]`.
//!
//! Normals are the analytic normals of the bilinear patch that was hit (`(−∂h/∂x,
//! −∂h/∂y, 1)` normalized, the front side): exactly the surface that is intersected,
//! continuous inside a cell, with creases along cell edges.
//!
//! # The mask
//! Where the mask (optional, a `W × H` [`GrayImage`], set ≥ 128) is unset there is no
//! object: rays pass through, and those texels cast no shadow. A point belongs to the texel
//! that contains it (nearest-texel mask).
//!
//! # Ray casting and its cost
//! A ray is first clipped to the box `object_plane × [min h, max h]`. It then walks a
//! min/max quadtree ("max mip") of the cells front to back: a node is skipped when the
//! ray's height range over the node's footprint misses the node's height range (or the node
//! holds no object texel); leaves are intersected exactly — along a ray, `z − h(x, y)` over
//! one bilinear patch is a quadratic in `t`, solved in closed form (numerically stable
//! roots). Front-to-back order makes the first root found the nearest hit.
//!
//! Cost: building is `O(W·H)` time and memory (about 1.4 × 16 bytes per cell for the
//! pyramid, 8 per texel height, 1 per mask texel). A cast visits `O(log N + k)` nodes where `k` is the
//! number of cells whose height range the ray actually grazes: a camera ray crossing a
//! near-flat sheet touches a handful of cells; a shadow ray toward a grazing light that
//! skims a curled surface can touch `O(√N)` cells (the worst case, a ray skimming a
//! perfectly flat sheet, is `O(W + H)`). The walk starts at the smallest pyramid node that
//! holds the whole clipped segment, so a camera ray skips the upper levels.
//!
//! Measured (`speed_sanity`, a 512 × 563 curled sheet, rays in scanline order, test
//! profile, one core of a shared 2-core machine): a camera ray visits 12 nodes and tests 1
//! cell; a shadow ray toward a 11°-elevation light visits 48 nodes and tests 2 cells; about
//! 2 million casts per second per core, mixed. Random (incoherent) ray order is about
//! half as fast (cache misses on the pyramid).

use super::{GeometryError, Ray};
use crate::bundle::ObjectPlane;
use crate::image::{FloatImage, GrayImage};
use crate::material::Material;
use crate::math::floor_index;
use glam::{DVec2, DVec3};

/// Largest height map accepted, texels per side (memory stays below ~2 GB).
pub const MAX_HEIGHTFIELD_SIDE: usize = 16_384;

/// Where a ray meets the surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit: distance from the ray's origin, mm.
    pub t: f64,
    /// The hit point in world coordinates, mm.
    pub point: DVec3,
    /// Unit geometric normal of the surface at the hit, on the front side (`z > 0`).
    pub normal: DVec3,
    /// Continuous texel coordinates `(u, v)` of the hit (`ObjectPlane::mm_to_texel`):
    /// texel `(i, j)` spans `[i, i+1) × [j, j+1)`, its centre at `(i + ½, j + ½)`.
    pub texel: DVec2,
    /// The texel containing the hit, `(column, row)`, clamped into the texture.
    pub texel_index: [usize; 2],
    /// Whether the mask is set at the hit (always true for hits that honour the mask).
    pub in_mask: bool,
    /// Whether the ray arrived from the front side (`dir · normal < 0`).
    pub front_facing: bool,
}

/// One level of the min/max pyramid: node `(ix, iy)` holds the conservative height range
/// `[lo, hi]` of its cells that hold object texels (empty, `lo > hi`, if none: one load
/// prunes by height and mask), and that of all its cells (for mask-ignoring casts).
#[derive(Clone, Debug)]
struct Level {
    nx: usize,
    ny: usize,
    range: Vec<[f32; 2]>,
    surface: Vec<[f32; 2]>,
}

/// A heightfield over an object plane, ready for ray casting (see the module doc).
#[derive(Clone, Debug)]
pub struct Heightfield {
    plane: ObjectPlane,
    width: usize,
    height: usize,
    /// Grid coordinates of world `(x, y)`: `G = (x·sx + ox, y·sy + oy)`.
    sx: f64,
    sy: f64,
    ox: f64,
    oy: f64,
    /// Texel centre heights padded by one replicated ring: `(W + 2) × (H + 2)`, node
    /// `(gx, gy)` at integer grid coordinates at index `gy · (W + 2) + gx`.
    nodes: Vec<f64>,
    /// Object texels (`W × H`).
    mask: Vec<bool>,
    /// Level 0 = the `(W + 1) × (H + 1)` cells; the last level is a single node.
    levels: Vec<Level>,
    /// Height range over cells holding object texels (`lo > hi` if there are none).
    z_lo: f64,
    z_hi: f64,
    /// Height range of the whole surface.
    surf_lo: f64,
    surf_hi: f64,
    /// Offset used to leave the surface for shadow rays, mm.
    eps_mm: f64,
}

/// Counts of work done by one cast (for tests and tuning).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CastStats {
    pub nodes_visited: usize,
    pub cells_tested: usize,
}

/// Widens an `f64` range to `f32` conservatively.
fn range_f32(lo: f64, hi: f64) -> [f32; 2] {
    let m = |v: f64| 1e-6 * v.abs() + 1e-6;
    [(lo - m(lo)) as f32, (hi + m(hi)) as f32]
}

const EMPTY: [f32; 2] = [f32::INFINITY, f32::NEG_INFINITY];

impl Heightfield {
    /// Builds the surface from a height map (mm) and an optional mask of the same size.
    pub fn new(
        plane: ObjectPlane,
        height_mm: &FloatImage,
        mask: Option<&GrayImage>,
    ) -> Result<Self, GeometryError> {
        let err = |s: String| GeometryError::Heightfield(s);
        let (w, h) = (height_mm.width, height_mm.height);
        if w == 0 || h == 0 {
            return Err(err(format!("height map is empty ({w}×{h})")));
        }
        if w > MAX_HEIGHTFIELD_SIDE || h > MAX_HEIGHTFIELD_SIDE {
            return Err(err(format!(
                "height map {w}×{h} exceeds {MAX_HEIGHTFIELD_SIDE} texels per side"
            )));
        }
        if height_mm.data.len() != w * h {
            return Err(err(format!(
                "height map holds {} values, not {w}×{h}",
                height_mm.data.len()
            )));
        }
        let ext = [plane.max[0] - plane.min[0], plane.max[1] - plane.min[1]];
        if !(ext[0].is_finite() && ext[1].is_finite() && ext[0] > 0.0 && ext[1] > 0.0) {
            return Err(err(format!(
                "object_plane {:?}–{:?} is not a proper rectangle",
                plane.min, plane.max
            )));
        }
        if let Some(k) = height_mm.data.iter().position(|v| !v.is_finite()) {
            return Err(err(format!(
                "height at texel ({}, {}) is not finite",
                k % w,
                k / w
            )));
        }
        let mask: Vec<bool> = match mask {
            Some(m) => {
                if m.width != w || m.height != h || m.data.len() != w * h {
                    return Err(err(format!(
                        "mask is {}×{}, height map {w}×{h}",
                        m.width, m.height
                    )));
                }
                m.data.iter().map(|&v| v >= 128).collect()
            }
            None => vec![true; w * h],
        };

        // Padded nodes: node (gx, gy) = texel (clamp(gx − 1), clamp(gy − 1)).
        let (pw, ph) = (w + 2, h + 2);
        let mut nodes = vec![0.0; pw * ph];
        for gy in 0..ph {
            let j = gy.saturating_sub(1).min(h - 1);
            for gx in 0..pw {
                let i = gx.saturating_sub(1).min(w - 1);
                nodes[gy * pw + gx] = f64::from(height_mm.data[j * w + i]);
            }
        }

        // Level 0: cells (ci, cj) with corners at nodes (ci..ci+1, cj..cj+1); a cell
        // covers texels ci−1, ci (columns) and cj−1, cj (rows), clamped.
        let (nx, ny) = (w + 1, h + 1);
        let mut range = vec![EMPTY; nx * ny];
        let mut surface = vec![EMPTY; nx * ny];
        let (mut z_lo, mut z_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut surf_lo, mut surf_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for cj in 0..ny {
            let rows = [cj.saturating_sub(1), cj.min(h - 1)];
            for ci in 0..nx {
                let cols = [ci.saturating_sub(1), ci.min(w - 1)];
                let any = rows.iter().any(|&j| cols.iter().any(|&i| mask[j * w + i]));
                let c = [
                    nodes[cj * pw + ci],
                    nodes[cj * pw + ci + 1],
                    nodes[(cj + 1) * pw + ci],
                    nodes[(cj + 1) * pw + ci + 1],
                ];
                // A bilinear patch takes its extremes at its corners.
                let lo = c.iter().fold(f64::INFINITY, |a, &b| a.min(b));
                let hi = c.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
                surf_lo = surf_lo.min(lo);
                surf_hi = surf_hi.max(hi);
                if any {
                    z_lo = z_lo.min(lo);
                    z_hi = z_hi.max(hi);
                }
                surface[cj * nx + ci] = range_f32(lo, hi);
                if any {
                    range[cj * nx + ci] = range_f32(lo, hi);
                }
            }
        }
        let mut levels = vec![Level {
            nx,
            ny,
            range,
            surface,
        }];
        while let Some(prev) = levels.last() {
            if prev.nx == 1 && prev.ny == 1 {
                break;
            }
            let (qx, qy) = (prev.nx.div_ceil(2), prev.ny.div_ceil(2));
            let mut r = vec![EMPTY; qx * qy];
            let mut o = vec![EMPTY; qx * qy];
            for iy in 0..qy {
                for ix in 0..qx {
                    let (mut acc, mut acc_s) = (EMPTY, EMPTY);
                    for (a, b) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let (cx, cy) = (2 * ix + a, 2 * iy + b);
                        if cx < prev.nx && cy < prev.ny {
                            let v = prev.range[cy * prev.nx + cx];
                            acc = [acc[0].min(v[0]), acc[1].max(v[1])];
                            let v = prev.surface[cy * prev.nx + cx];
                            acc_s = [acc_s[0].min(v[0]), acc_s[1].max(v[1])];
                        }
                    }
                    r[iy * qx + ix] = acc;
                    o[iy * qx + ix] = acc_s;
                }
            }
            levels.push(Level {
                nx: qx,
                ny: qy,
                range: r,
                surface: o,
            });
        }

        let dx = ext[0] / w as f64;
        let dy = ext[1] / h as f64;
        let zspan = surf_hi.abs().max(surf_lo.abs());
        let eps_mm = 1e-6 * ext[0].max(ext[1]).max(zspan);
        Ok(Self {
            plane,
            width: w,
            height: h,
            sx: 1.0 / dx,
            sy: -1.0 / dy,
            ox: 0.5 - plane.min[0] / dx,
            oy: 0.5 + plane.max[1] / dy,
            nodes,
            mask,
            levels,
            z_lo,
            z_hi,
            surf_lo,
            surf_hi,
            eps_mm,
        })
    }

    /// The surface of a material: its height map and consensus mask over its object plane.
    pub fn from_material(m: &Material) -> Result<Self, GeometryError> {
        Self::new(m.object_plane, &m.height_mm, Some(&m.mask))
    }

    pub fn plane(&self) -> ObjectPlane {
        self.plane
    }
    /// Height map size in texels, `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    /// Lowest and highest height (mm) where there is object; `None` if the mask is empty.
    pub fn height_range(&self) -> Option<(f64, f64)> {
        (self.z_lo <= self.z_hi).then_some((self.z_lo, self.z_hi))
    }

    #[inline]
    fn grid(&self, x: f64, y: f64) -> DVec2 {
        DVec2::new(x * self.sx + self.ox, y * self.sy + self.oy)
    }

    #[inline]
    fn node(&self, gx: usize, gy: usize) -> f64 {
        self.nodes[gy * (self.width + 2) + gx]
    }

    /// The cell containing grid point `g` (clamped to the object plane) and the local
    /// coordinates `(a, b) ∈ [0, 1]²` in it.
    #[inline]
    fn cell_of(&self, g: DVec2) -> (usize, usize, f64, f64) {
        let gx = g.x.clamp(0.5, self.width as f64 + 0.5);
        let gy = g.y.clamp(0.5, self.height as f64 + 0.5);
        let ci = floor_index(gx).min(self.width);
        let cj = floor_index(gy).min(self.height);
        (ci, cj, gx - ci as f64, gy - cj as f64)
    }

    /// Height and its gradient in grid units `(∂h/∂a, ∂h/∂b)` of cell `(ci, cj)` at `(a, b)`.
    #[inline]
    fn patch(&self, ci: usize, cj: usize, a: f64, b: f64) -> (f64, f64, f64) {
        let h00 = self.node(ci, cj);
        let h10 = self.node(ci + 1, cj);
        let h01 = self.node(ci, cj + 1);
        let h11 = self.node(ci + 1, cj + 1);
        let e1 = h10 - h00;
        let e2 = h01 - h00;
        let e3 = h00 - h10 - h01 + h11;
        (h00 + e1 * a + e2 * b + e3 * a * b, e1 + e3 * b, e2 + e3 * a)
    }

    /// The front-side unit normal from a gradient in grid units.
    #[inline]
    fn normal_from_grid_gradient(&self, ha: f64, hb: f64) -> DVec3 {
        // ∂h/∂x = ∂h/∂a · sx, ∂h/∂y = ∂h/∂b · sy.
        DVec3::new(-ha * self.sx, -hb * self.sy, 1.0).normalize()
    }

    /// Surface height (mm) at world `(x, y)`; clamped outside the object plane.
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let (ci, cj, a, b) = self.cell_of(self.grid(x, y));
        self.patch(ci, cj, a, b).0
    }

    /// Gradient `(∂h/∂x, ∂h/∂y)` of the surface at world `(x, y)` (that of the bilinear
    /// patch containing it).
    pub fn gradient_at(&self, x: f64, y: f64) -> DVec2 {
        let (ci, cj, a, b) = self.cell_of(self.grid(x, y));
        let (_, ha, hb) = self.patch(ci, cj, a, b);
        DVec2::new(ha * self.sx, hb * self.sy)
    }

    /// Unit front-side normal of the surface at world `(x, y)`.
    pub fn normal_at(&self, x: f64, y: f64) -> DVec3 {
        let (ci, cj, a, b) = self.cell_of(self.grid(x, y));
        let (_, ha, hb) = self.patch(ci, cj, a, b);
        self.normal_from_grid_gradient(ha, hb)
    }

    /// The surface point (world, mm) at continuous texel coordinates `(u, v)`.
    pub fn point_at_texel(&self, u: f64, v: f64) -> DVec3 {
        let x = self.plane.min[0] + u / self.sx;
        let y = self.plane.max[1] + v / self.sy;
        DVec3::new(x, y, self.height_at(x, y))
    }

    /// Whether world `(x, y)` lies on the object plane.
    pub fn contains_xy(&self, x: f64, y: f64) -> bool {
        x >= self.plane.min[0]
            && x <= self.plane.max[0]
            && y >= self.plane.min[1]
            && y <= self.plane.max[1]
    }

    /// The texel containing grid point `g`, clamped.
    #[inline]
    fn texel_index(&self, g: DVec2) -> [usize; 2] {
        let i = floor_index(g.x - 0.5).min(self.width - 1);
        let j = floor_index(g.y - 0.5).min(self.height - 1);
        [i, j]
    }

    /// Whether world `(x, y)` is on the object plane and the mask is set there.
    pub fn in_mask(&self, x: f64, y: f64) -> bool {
        if !self.contains_xy(x, y) {
            return false;
        }
        let [i, j] = self.texel_index(self.grid(x, y));
        self.mask[j * self.width + i]
    }

    /// The nearest intersection of `ray` with the object (mask honoured: rays pass
    /// through unmasked texels) with `t ∈ [0, t_max]`.
    pub fn first_hit(&self, ray: &Ray, t_max: f64) -> Option<Hit> {
        self.cast(ray, 0.0, t_max, true, &mut CastStats::default())
    }

    /// The nearest intersection with the surface over the whole object plane, mask
    /// ignored (`Hit::in_mask` tells whether it is on the object).
    pub fn first_hit_unmasked(&self, ray: &Ray, t_max: f64) -> Option<Hit> {
        self.cast(ray, 0.0, t_max, false, &mut CastStats::default())
    }

    /// [`Heightfield::first_hit`] reporting the work done.
    pub fn first_hit_with_stats(&self, ray: &Ray, t_max: f64) -> (Option<Hit>, CastStats) {
        let mut s = CastStats::default();
        (self.cast(ray, 0.0, t_max, true, &mut s), s)
    }

    /// The self-shadowing test of the measurement model (`model.md`): whether the
    /// segment from the surface point `x` (with its normal `normal`, either side) to the
    /// light position `p` meets the object anywhere else. The segment starts a hair
    /// (`1e-6` × the scene size) off the surface on the light's side, so `x`'s own patch
    /// does not shadow it.
    pub fn occluded(&self, x: DVec3, normal: DVec3, p: DVec3) -> bool {
        self.occluded_with_stats(x, normal, p, &mut CastStats::default())
    }

    /// `!occluded`: the visibility `V(x, p)` of the measurement model.
    pub fn visible(&self, x: DVec3, normal: DVec3, p: DVec3) -> bool {
        !self.occluded(x, normal, p)
    }

    /// [`Heightfield::occluded`] adding the work done to `stats`.
    pub fn occluded_with_stats(
        &self,
        x: DVec3,
        normal: DVec3,
        p: DVec3,
        stats: &mut CastStats,
    ) -> bool {
        let side = if normal.dot(p - x) >= 0.0 { 1.0 } else { -1.0 };
        let o = x + normal * (side * self.eps_mm);
        let d = p - o;
        let len = d.length();
        let long_enough = len > 2.0 * self.eps_mm; // false for NaN too
        if !long_enough {
            return false;
        }
        let ray = Ray {
            origin: o,
            dir: d / len,
        };
        self.cast(&ray, self.eps_mm, len, true, stats).is_some()
    }

    /// The traversal of the module doc.
    fn cast(
        &self,
        ray: &Ray,
        t_min: f64,
        t_max: f64,
        honour_mask: bool,
        stats: &mut CastStats,
    ) -> Option<Hit> {
        // Global z range of the cells that can be hit.
        let (zl, zh) = if honour_mask {
            (self.z_lo, self.z_hi)
        } else {
            (self.surf_lo, self.surf_hi)
        };
        if zl > zh || !ray.origin.is_finite() || !ray.dir.is_finite() {
            return None;
        }
        // The ray in grid coordinates; t is unchanged (world mm along the ray).
        let g0 = self.grid(ray.origin.x, ray.origin.y);
        let gd = DVec2::new(ray.dir.x * self.sx, ray.dir.y * self.sy);
        let (oz, dz) = (ray.origin.z, ray.dir.z);

        // Clip to the object plane × [zl, zh].
        let mut t0 = t_min.max(0.0);
        let mut t1 = t_max;
        let (a, b) = slab(g0.x, gd.x, 0.5, self.width as f64 + 0.5);
        t0 = t0.max(a);
        t1 = t1.min(b);
        let (a, b) = slab(g0.y, gd.y, 0.5, self.height as f64 + 0.5);
        t0 = t0.max(a);
        t1 = t1.min(b);
        let (a, b) = slab(oz, dz, zl - self.eps_mm, zh + self.eps_mm);
        t0 = t0.max(a);
        t1 = t1.min(b);
        if t0 > t1 || t0.is_nan() || t1.is_nan() {
            return None;
        }

        self.walk(ray, g0, gd, oz, dz, t0, t1, honour_mask, stats)
    }

    #[allow(clippy::too_many_arguments)]
    fn walk(
        &self,
        ray: &Ray,
        g0: DVec2,
        gd: DVec2,
        oz: f64,
        dz: f64,
        t_lo: f64,
        t_hi: f64,
        honour_mask: bool,
        stats: &mut CastStats,
    ) -> Option<Hit> {
        let top = self.levels.len() - 1;
        // Start at the smallest node holding the whole clipped segment: for a camera ray
        // crossing a near-flat sheet that skips most of the pyramid.
        let (nx0, ny0) = (self.levels[0].nx, self.levels[0].ny);
        let cell = |g: f64, n: usize| floor_index(g).min(n - 1);
        let (ga, gb) = (g0 + gd * t_lo, g0 + gd * t_hi);
        let (ia, ib) = (cell(ga.x, nx0), cell(gb.x, nx0));
        let (ja, jb) = (cell(ga.y, ny0), cell(gb.y, ny0));
        let diff = (ia ^ ib) | (ja ^ jb);
        let l0 = ((usize::BITS - diff.leading_zeros()) as usize).min(top);
        // Depth-first, children pushed back to front; entries pack (level, ix, iy) as
        // `level << 48 | ix << 24 | iy` (sides ≤ 16 384 cells, ≤ 16 levels, so depth-first
        // needs at most 3 · 15 + 1 = 46 entries).
        let pack =
            |l: usize, ix: usize, iy: usize| ((l as u64) << 48) | ((ix as u64) << 24) | iy as u64;
        let mut stack = [0u64; 48];
        let mut sp = 1usize;
        stack[0] = pack(l0, ia >> l0, ja >> l0);
        let inv = Inv::new(g0, gd);
        // Child order along the ray: nearer half first on each axis.
        let fx = usize::from(gd.x < 0.0);
        let fy = usize::from(gd.y < 0.0);
        let order = [(fx, fy), (1 - fx, fy), (fx, 1 - fy), (1 - fx, 1 - fy)];
        while sp > 0 {
            sp -= 1;
            let e = stack[sp];
            let (l, ix, iy) = (
                (e >> 48) as usize,
                ((e >> 24) & 0xff_ffff) as usize,
                (e & 0xff_ffff) as usize,
            );
            stats.nodes_visited += 1;
            let lvl = &self.levels[l];
            let span = (1usize << l) as f64;
            let x0 = ix as f64 * span;
            let y0 = iy as f64 * span;
            let (ax, bx) = inv.x(x0, x0 + span);
            let (ay, by) = inv.y(y0, y0 + span);
            let ta = t_lo.max(ax).max(ay);
            let tb = t_hi.min(bx).min(by);
            if ta > tb {
                continue;
            }
            let k = iy * lvl.nx + ix;
            let [lo, hi] = if honour_mask {
                lvl.range[k]
            } else {
                lvl.surface[k]
            };
            let (za, zb) = (oz + dz * ta, oz + dz * tb);
            if za.max(zb) < f64::from(lo) || za.min(zb) > f64::from(hi) {
                continue;
            }
            if l == 0 {
                stats.cells_tested += 1;
                if let Some(hit) = self.cell_hit(ray, g0, gd, oz, dz, ix, iy, ta, tb, honour_mask) {
                    return Some(hit);
                }
                continue;
            }
            let child = &self.levels[l - 1];
            for &(a, b) in order.iter().rev() {
                let (cx, cy) = (2 * ix + a, 2 * iy + b);
                if cx < child.nx && cy < child.ny && sp < stack.len() {
                    stack[sp] = pack(l - 1, cx, cy);
                    sp += 1;
                }
            }
        }
        None
    }

    /// Exact intersection with the bilinear patch of cell `(ci, cj)` for `t ∈ [ta, tb]`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn cell_hit(
        &self,
        ray: &Ray,
        g0: DVec2,
        gd: DVec2,
        oz: f64,
        dz: f64,
        ci: usize,
        cj: usize,
        ta: f64,
        tb: f64,
        honour_mask: bool,
    ) -> Option<Hit> {
        let h00 = self.node(ci, cj);
        let h10 = self.node(ci + 1, cj);
        let h01 = self.node(ci, cj + 1);
        let h11 = self.node(ci + 1, cj + 1);
        let e1 = h10 - h00;
        let e2 = h01 - h00;
        let e3 = h00 - h10 - h01 + h11;
        // Local coordinates at the cell entry, τ = t − ta.
        let a0 = g0.x + gd.x * ta - ci as f64;
        let b0 = g0.y + gd.y * ta - cj as f64;
        let z0 = oz + dz * ta;
        let (da, db) = (gd.x, gd.y);
        // f(τ) = z(τ) − h(a(τ), b(τ)) = Aτ² + Bτ + C.
        let qa = -e3 * da * db;
        let qb = dz - e1 * da - e2 * db - e3 * (a0 * db + b0 * da);
        let qc = z0 - (h00 + e1 * a0 + e2 * b0 + e3 * a0 * b0);
        let len = tb - ta;
        let tol = 1e-9 * len.max(1e-3);
        let mut roots = [f64::NAN; 2];
        if qa == 0.0 {
            if qb != 0.0 {
                roots[0] = -qc / qb;
            } else if qc == 0.0 {
                roots[0] = 0.0;
            }
        } else {
            let disc = qb * qb - 4.0 * qa * qc;
            if disc >= 0.0 {
                let s = disc.sqrt();
                let q = -0.5 * (qb + if qb >= 0.0 { s } else { -s });
                if q != 0.0 {
                    let (r1, r2) = (q / qa, qc / q);
                    roots = if r1 <= r2 { [r1, r2] } else { [r2, r1] };
                } else {
                    roots[0] = 0.0;
                }
            }
        }
        for tau in roots {
            if !(tau >= -tol && tau <= len + tol) {
                continue;
            }
            let tau = tau.clamp(0.0, len);
            let t = ta + tau;
            let g = g0 + gd * t;
            let texel_index = self.texel_index(g);
            let in_mask = self.mask[texel_index[1] * self.width + texel_index[0]];
            if honour_mask && !in_mask {
                continue;
            }
            let a = (a0 + da * tau).clamp(0.0, 1.0);
            let b = (b0 + db * tau).clamp(0.0, 1.0);
            let (_, ha, hb) = self.patch(ci, cj, a, b);
            let normal = self.normal_from_grid_gradient(ha, hb);
            let point = ray.at(t);
            return Some(Hit {
                t,
                point,
                normal,
                texel: DVec2::new(g.x - 0.5, g.y - 0.5),
                texel_index,
                in_mask,
                front_facing: ray.dir.dot(normal) < 0.0,
            });
        }
        None
    }
}

/// A ray's grid-space origin and reciprocal direction for repeated slab tests.
struct Inv {
    o: DVec2,
    inv: DVec2,
    zero: [bool; 2],
}

impl Inv {
    #[inline]
    fn new(o: DVec2, d: DVec2) -> Self {
        Self {
            o,
            inv: DVec2::new(1.0 / d.x, 1.0 / d.y),
            zero: [d.x == 0.0, d.y == 0.0],
        }
    }
    #[inline]
    fn axis(o: f64, inv: f64, zero: bool, lo: f64, hi: f64) -> (f64, f64) {
        if zero {
            if o >= lo && o <= hi {
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                (f64::INFINITY, f64::NEG_INFINITY)
            }
        } else {
            let (a, b) = ((lo - o) * inv, (hi - o) * inv);
            if inv >= 0.0 {
                (a, b)
            } else {
                (b, a)
            }
        }
    }
    #[inline]
    fn x(&self, lo: f64, hi: f64) -> (f64, f64) {
        Self::axis(self.o.x, self.inv.x, self.zero[0], lo, hi)
    }
    #[inline]
    fn y(&self, lo: f64, hi: f64) -> (f64, f64) {
        Self::axis(self.o.y, self.inv.y, self.zero[1], lo, hi)
    }
}

/// The parameter interval where `o + t·d` lies in `[lo, hi]` (empty: `a > b`).
#[inline]
fn slab(o: f64, d: f64, lo: f64, hi: f64) -> (f64, f64) {
    if d == 0.0 {
        if o >= lo && o <= hi {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            (f64::INFINITY, f64::NEG_INFINITY)
        }
    } else {
        let inv = 1.0 / d;
        let (a, b) = ((lo - o) * inv, (hi - o) * inv);
        if a <= b {
            (a, b)
        } else {
            (b, a)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Sampler;

    const PLANE: ObjectPlane = ObjectPlane {
        min: [-50.0, -55.0],
        max: [50.0, 55.0],
    };

    fn map(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> FloatImage {
        let mut img = FloatImage::new(w, h);
        for j in 0..h {
            for i in 0..w {
                let [x, y] = PLANE.texel_center_mm(i, j, w, h);
                img.set(i, j, f(x, y) as f32);
            }
        }
        img
    }

    fn ray_to(from: DVec3, to: DVec3) -> Ray {
        Ray {
            origin: from,
            dir: (to - from).normalize(),
        }
    }

    #[test]
    fn flat_plane_hits_from_both_sides() {
        let (w, h) = (64, 70);
        let hf = Heightfield::new(PLANE, &map(w, h, |_, _| 2.0), None).unwrap();
        assert_eq!(hf.height_range(), Some((2.0, 2.0)));
        let mut s = Sampler::new(1, 0);
        for k in 0..500 {
            let target = DVec3::new(
                -49.9 + 99.8 * s.next_f64(),
                -54.9 + 109.8 * s.next_f64(),
                2.0,
            );
            let from = if k % 2 == 0 {
                DVec3::new(30.0, -20.0, 300.0)
            } else {
                DVec3::new(-10.0, 15.0, -280.0)
            };
            let r = ray_to(from, target);
            let hit = hf
                .first_hit(&r, f64::INFINITY)
                .expect("flat plane must be hit");
            assert!(
                (hit.point - target).length() < 1e-9,
                "{:?} vs {target:?}",
                hit.point
            );
            assert!((hit.t - (target - from).length()).abs() < 1e-9);
            assert!((hit.normal - DVec3::Z).length() < 1e-12);
            assert_eq!(hit.front_facing, k % 2 == 0);
            let [u, v] = PLANE.mm_to_texel(target.x, target.y, w, h);
            assert!((hit.texel - DVec2::new(u, v)).length() < 1e-9);
            assert_eq!(hit.texel_index, [u.floor() as usize, v.floor() as usize]);
            assert!(hit.in_mask);
        }
        // Outside the object plane, parallel to the sheet, short t_max, pointing away: miss.
        let from = DVec3::new(0.0, 0.0, 300.0);
        assert!(hf
            .first_hit(&ray_to(from, DVec3::new(60.0, 0.0, 2.0)), f64::INFINITY)
            .is_none());
        let par = Ray {
            origin: DVec3::new(-80.0, 0.0, 3.0),
            dir: DVec3::X,
        };
        assert!(hf.first_hit(&par, f64::INFINITY).is_none());
        assert!(hf
            .first_hit(&ray_to(from, DVec3::new(0.0, 0.0, 2.0)), 297.0)
            .is_none());
        let away = Ray {
            origin: from,
            dir: DVec3::Z,
        };
        assert!(hf.first_hit(&away, f64::INFINITY).is_none());
    }

    #[test]
    fn tilted_plane_normals_and_hits() {
        let (gx, gy) = (0.1, -0.05);
        let f = move |x: f64, y: f64| 1.0 + gx * x + gy * y;
        let hf = Heightfield::new(PLANE, &map(80, 88, f), None).unwrap();
        let want = DVec3::new(-gx, -gy, 1.0).normalize();
        let mut s = Sampler::new(2, 0);
        for _ in 0..300 {
            // Interior: more than half a texel (0.625 mm) from the border, where the
            // clamped strip is flat.
            let x = -49.0 + 98.0 * s.next_f64();
            let y = -54.0 + 108.0 * s.next_f64();
            assert!((hf.normal_at(x, y) - want).length() < 1e-6);
            assert!((hf.height_at(x, y) - f(x, y)).abs() < 1e-5);
            let g = hf.gradient_at(x, y);
            assert!((g - DVec2::new(gx, gy)).length() < 1e-6);
            let target = DVec3::new(x, y, f(x, y));
            let from = DVec3::new(-60.0, 40.0, 250.0);
            let hit = hf.first_hit(&ray_to(from, target), f64::INFINITY).unwrap();
            assert!(
                (hit.point - target).length() < 1e-4,
                "{:?} {target:?}",
                hit.point
            );
            assert!((hit.normal - want).length() < 1e-6);
        }
        // The clamped border strip: constant across the last half texel.
        let edge = hf.height_at(49.9, 0.0);
        assert!((edge - hf.height_at(50.0, 0.0)).abs() < 1e-12);
        assert!((hf.height_at(80.0, 0.0) - edge).abs() < 1e-12);
    }

    /// A 5 mm step at x = 0 (the ramp between the two texel centres either side).
    fn step() -> Heightfield {
        Heightfield::new(
            PLANE,
            &map(100, 110, |x, _| if x < 0.0 { 0.0 } else { 5.0 }),
            None,
        )
        .unwrap()
    }

    #[test]
    fn step_shadows_points_behind_it_and_not_in_front() {
        let hf = step();
        // Grazing light on the high side: elevation about 11°.
        let light = DVec3::new(200.0, 3.0, 40.0);
        let up = DVec3::Z;
        for k in 0..40 {
            let xp = -49.0 + 48.0 * k as f64 / 39.0; // low side, x ∈ [−49, −1]
            let x = DVec3::new(xp, 3.0, 0.0);
            // Height of the segment where it crosses the ramp's top (x = 0.5 mm).
            let z_at_top = light.z * (0.5 - xp) / (light.x - xp);
            if z_at_top < 5.0 - 0.5 {
                assert!(hf.occluded(x, up, light), "x = {xp} must be in shadow");
            } else if z_at_top > 5.0 + 0.5 {
                assert!(hf.visible(x, up, light), "x = {xp} must be lit");
            }
        }
        // Some of each, so the test covers both.
        let shadowed = (0..40)
            .filter(|&k| {
                hf.occluded(
                    DVec3::new(-49.0 + 48.0 * k as f64 / 39.0, 3.0, 0.0),
                    up,
                    light,
                )
            })
            .count();
        assert!(shadowed > 5 && shadowed < 35, "{shadowed}");
        // The top of the step is lit; so is the low side when the light is on its side.
        for xp in [1.0, 10.0, 45.0] {
            assert!(hf.visible(DVec3::new(xp, 0.0, 5.0), up, light));
        }
        let front_light = DVec3::new(-200.0, 3.0, 40.0);
        for xp in [-45.0, -20.0, -2.0] {
            assert!(hf.visible(DVec3::new(xp, 3.0, 0.0), up, front_light));
        }
        // From below (a back light, grazing from −x): the underside of the low part
        // hides the underside of the high part near the step.
        let back_light = DVec3::new(-200.0, 3.0, -40.0);
        assert!(hf.occluded(DVec3::new(3.0, 3.0, 5.0), up, back_light));
        assert!(hf.visible(DVec3::new(-3.0, 3.0, 0.0), up, back_light));
        // A surface point's own patch never shadows it, for lights on either side.
        let m = hf
            .first_hit(
                &ray_to(DVec3::new(0.0, 0.0, 300.0), DVec3::new(20.0, 7.0, 5.0)),
                f64::INFINITY,
            )
            .unwrap();
        assert!(hf.visible(m.point, m.normal, DVec3::new(0.0, 0.0, 300.0)));
        assert!(hf.visible(m.point, m.normal, DVec3::new(0.0, 0.0, -300.0)));
    }

    #[test]
    fn masked_out_texels_are_transparent_and_cast_no_shadow() {
        let (w, h) = (100, 110);
        let mut mask = GrayImage::new(w, h);
        // Object only where x < 0 (the low side of the step).
        for j in 0..h {
            for i in 0..w / 2 {
                mask.set(i, j, 255);
            }
        }
        // A 5 mm step at x = 10, outside the object.
        let hmap = map(w, h, |x, _| if x < 10.0 { 0.0 } else { 5.0 });
        let hf = Heightfield::new(PLANE, &hmap, Some(&mask)).unwrap();
        let unmasked = Heightfield::new(PLANE, &hmap, None).unwrap();
        let light = DVec3::new(200.0, 3.0, 40.0);
        // The step is not object: nothing shadows the low side (it would without the mask).
        for xp in [-12.0, -6.0, -2.0] {
            assert!(hf.visible(DVec3::new(xp, 3.0, 0.0), DVec3::Z, light));
            assert!(unmasked.occluded(DVec3::new(xp, 3.0, 0.0), DVec3::Z, light));
        }
        // A camera ray at the high side passes through.
        let from = DVec3::new(0.0, 0.0, 300.0);
        let r = ray_to(from, DVec3::new(20.0, 0.0, 5.0));
        assert!(hf.first_hit(&r, f64::INFINITY).is_none());
        let u = hf.first_hit_unmasked(&r, f64::INFINITY).unwrap();
        assert!(!u.in_mask && (u.point.z - 5.0).abs() < 1e-9);
        assert!(hf.in_mask(-20.0, 0.0) && !hf.in_mask(20.0, 0.0) && !hf.in_mask(-60.0, 0.0));
        // Empty mask: nothing at all.
        let empty = Heightfield::new(PLANE, &hmap, Some(&GrayImage::new(w, h))).unwrap();
        assert!(empty.height_range().is_none());
        assert!(empty
            .first_hit(&ray_to(from, DVec3::ZERO), f64::INFINITY)
            .is_none());
    }

    /// A bumpy surface: sums of sines of a few mm over a coarse grid (steep cells).
    fn bumpy(w: usize, h: usize) -> Heightfield {
        let f = |x: f64, y: f64| {
            3.0 * (0.11 * x).sin() * (0.07 * y + 0.3).cos()
                + 1.5 * (0.31 * x + 0.23 * y).sin()
                + 0.02 * (x * x - y * y) / 50.0
        };
        Heightfield::new(PLANE, &map(w, h, f), None).unwrap()
    }

    /// Brute force: march the ray in tiny steps and find the first sign change of
    /// z − h(x, y), refined by bisection.
    fn brute_first_hit(hf: &Heightfield, r: &Ray, t_max: f64) -> Option<f64> {
        let f = |t: f64| {
            let p = r.at(t);
            if !hf.contains_xy(p.x, p.y) {
                return None;
            }
            Some(p.z - hf.height_at(p.x, p.y))
        };
        let dt = 0.01;
        let mut t = 0.0;
        let mut prev: Option<(f64, f64)> = None;
        while t <= t_max {
            let cur = f(t);
            if let (Some((tp, fp)), Some(fc)) = (prev, cur) {
                if fp == 0.0 || fp.signum() != fc.signum() {
                    let (mut lo, mut hi) = (tp, t);
                    for _ in 0..60 {
                        let mid = 0.5 * (lo + hi);
                        let fm = f(mid).unwrap_or(fp);
                        if fm.signum() == fp.signum() {
                            lo = mid
                        } else {
                            hi = mid
                        }
                    }
                    return Some(0.5 * (lo + hi));
                }
            }
            prev = cur.map(|c| (t, c));
            t += dt;
        }
        None
    }

    #[test]
    fn agrees_with_brute_force_on_a_bumpy_surface() {
        let hf = bumpy(40, 44);
        let mut s = Sampler::new(3, 0);
        let mut hits = 0;
        for k in 0..300 {
            // Rays from a sphere around the sheet toward random points near it, many grazing.
            let target = DVec3::new(
                -50.0 + 100.0 * s.next_f64(),
                -55.0 + 110.0 * s.next_f64(),
                -4.0 + 8.0 * s.next_f64(),
            );
            let az = std::f64::consts::TAU * s.next_f64();
            let el = if k % 3 == 0 {
                0.05 + 0.2 * s.next_f64()
            } else {
                1.2 * s.next_f64() + 0.05
            };
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let from = target
                + DVec3::new(el.cos() * az.cos(), el.cos() * az.sin(), sign * el.sin()) * 150.0;
            let r = ray_to(from, target);
            let t_max = 400.0;
            let got = hf.first_hit(&r, t_max);
            let want = brute_first_hit(&hf, &r, t_max);
            match (got, want) {
                (Some(g), Some(w)) => {
                    hits += 1;
                    assert!(
                        (g.t - w).abs() < 1e-6,
                        "ray {k}: caster t = {}, brute force t = {w}",
                        g.t
                    );
                    let p = g.point;
                    assert!((p.z - hf.height_at(p.x, p.y)).abs() < 1e-7);
                    // The hit's normal is that of the patch at the hit point (away from
                    // cell edges, where the patch on either side may be reported).
                    let gp = hf.grid(p.x, p.y);
                    let edge =
                        (gp.x - gp.x.round()).abs() < 1e-6 || (gp.y - gp.y.round()).abs() < 1e-6;
                    if !edge {
                        assert!((hf.normal_at(p.x, p.y) - g.normal).length() < 1e-6);
                    }
                }
                (None, None) => {}
                (g, w) => panic!("ray {k}: caster {:?}, brute force {w:?}", g.map(|h| h.t)),
            }
        }
        assert!(hits > 100, "{hits}");
    }

    #[test]
    fn watertight_at_cell_edges_and_texel_centres() {
        // Rays crossing the sheet from above to below (or back), aimed exactly at cell
        // edges, texel centres and corners, some axis-aligned or vertical: every one must
        // hit, and on the surface.
        let (w, h) = (40, 44);
        let hf = bumpy(w, h);
        let (lo, hi) = hf.height_range().unwrap();
        let plane = hf.plane();
        let dx = (plane.max[0] - plane.min[0]) / w as f64;
        let dy = (plane.max[1] - plane.min[1]) / h as f64;
        let mut s = Sampler::new(6, 0);
        let mut n = 0;
        for i in 2..w - 2 {
            for j in 2..h - 2 {
                for (fx, fy) in [(0.0, 0.0), (0.5, 0.5), (0.5, 0.0), (0.0, 0.5)] {
                    let x = plane.min[0] + (i as f64 + fx) * dx;
                    let y = plane.max[1] - (j as f64 + fy) * dy;
                    let z = hf.height_at(x, y);
                    let k = s.next_f64();
                    // Vertical, axis-aligned tilted, or oblique, from either side.
                    let off = if k < 0.25 {
                        DVec3::new(0.0, 0.0, 1.0)
                    } else if k < 0.5 {
                        DVec3::new(0.3, 0.0, 1.0)
                    } else if k < 0.75 {
                        DVec3::new(0.0, -0.3, 1.0)
                    } else {
                        DVec3::new(0.2 * (s.next_f64() - 0.5), 0.2 * (s.next_f64() - 0.5), 1.0)
                    };
                    let sign = if s.next_f64() < 0.5 { 1.0 } else { -1.0 };
                    let from = DVec3::new(x, y, z) + off * (sign * (hi - lo + 5.0));
                    let r = ray_to(from, DVec3::new(x, y, z));
                    let hit = hf.first_hit(&r, f64::INFINITY);
                    let hit = hit.unwrap_or_else(|| panic!("crack at ({x}, {y}) from {from:?}"));
                    let p = hit.point;
                    assert!((p.z - hf.height_at(p.x, p.y)).abs() < 1e-9);
                    n += 1;
                }
            }
        }
        assert!(n > 5000);
    }

    #[test]
    fn normals_match_finite_differences_inside_cells() {
        let hf = bumpy(40, 44);
        let mut s = Sampler::new(4, 0);
        for _ in 0..200 {
            let x = -48.0 + 96.0 * s.next_f64();
            let y = -53.0 + 106.0 * s.next_f64();
            let e = 1e-6;
            // Stay inside one cell for the difference quotient.
            let g = hf.grid(x, y);
            if (g.x - g.x.round()).abs() < 1e-3 || (g.y - g.y.round()).abs() < 1e-3 {
                continue;
            }
            let hx = (hf.height_at(x + e, y) - hf.height_at(x - e, y)) / (2.0 * e);
            let hy = (hf.height_at(x, y + e) - hf.height_at(x, y - e)) / (2.0 * e);
            let want = DVec3::new(-hx, -hy, 1.0).normalize();
            assert!((hf.normal_at(x, y) - want).length() < 1e-6);
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert!(Heightfield::new(PLANE, &FloatImage::new(0, 3), None).is_err());
        let mut m = FloatImage::new(4, 4);
        m.data[5] = f32::NAN;
        let e = Heightfield::new(PLANE, &m, None).unwrap_err().to_string();
        assert!(e.contains("(1, 1)"), "{e}");
        let e = Heightfield::new(PLANE, &FloatImage::new(4, 4), Some(&GrayImage::new(3, 4)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("mask"), "{e}");
        let bad = ObjectPlane {
            min: [0.0, 0.0],
            max: [0.0, 1.0],
        };
        assert!(Heightfield::new(bad, &FloatImage::new(4, 4), None).is_err());
    }

    /// Speed sanity: a 512-texel curled sheet seen by a camera 300 mm away, and shadow rays
    /// toward a grazing light. Counts are deterministic; the time bound is loose (2 cores
    /// shared, opt-level 2), the figure printed is informative.
    #[test]
    fn speed_sanity() {
        let (w, h) = (512, 563);
        let f = |x: f64, y: f64| {
            3.0 * (x / 50.0).powi(2)
                + 1.0 * (y / 55.0 * 1.5).sin()
                + 0.2 * (0.9 * x).sin() * (0.8 * y).cos()
        };
        let hf = Heightfield::new(PLANE, &map(w, h, f), None).unwrap();
        let cam = DVec3::new(-40.0, 20.0, 300.0);
        let light = DVec3::new(280.0, 30.0, 55.0);
        // Targets in scanline order, as a renderer casts them (coherent memory access).
        let (gw, gh) = (400, 500);
        let n = gw * gh;
        let start = std::time::Instant::now();
        let (mut prim, mut shad) = (CastStats::default(), CastStats::default());
        let mut hits = 0;
        let mut shadowed = 0;
        for k in 0..n {
            let (a, b) = ((k % gw) as f64 + 0.5, (k / gw) as f64 + 0.5);
            let target = DVec3::new(
                -50.0 + 100.0 * a / gw as f64,
                55.0 - 110.0 * b / gh as f64,
                0.0,
            );
            let (hit, st) = hf.first_hit_with_stats(&ray_to(cam, target), f64::INFINITY);
            prim.nodes_visited += st.nodes_visited;
            prim.cells_tested += st.cells_tested;
            if let Some(hit) = hit {
                hits += 1;
                if hf.occluded_with_stats(hit.point, hit.normal, light, &mut shad) {
                    shadowed += 1;
                }
            }
        }
        let secs = start.elapsed().as_secs_f64();
        let per = |c: usize| c as f64 / n as f64;
        eprintln!(
            "speed: {:.2} M (primary + shadow) casts/s; primary {:.1} nodes {:.1} cells; shadow {:.1} nodes {:.1} cells; {shadowed} shadowed",
            2.0 * n as f64 / secs / 1e6,
            per(prim.nodes_visited),
            per(prim.cells_tested),
            per(shad.nodes_visited),
            per(shad.cells_tested)
        );
        assert!(hits > n * 95 / 100);
        assert!(per(prim.nodes_visited) < 120.0, "{prim:?}");
        assert!(per(shad.nodes_visited) < 400.0, "{shad:?}");
        assert!(secs < 30.0, "{secs} s");
    }
}
