//! A bundle camera as a function between world points and pixels: OpenCV's pinhole model
//! with its five-term distortion `[k1, k2, p1, p2, k3]` (`bundle.md`, "Cameras").
//!
//! Conventions (OpenCV's): the camera frame has `x` right, `y` down, `z` forward; a point
//! `(X, Y, Z)` of that frame has normalized coordinates `x = X/Z`, `y = Y/Z`, which are
//! distorted to
//!
//! ```text
//! r² = x² + y²,  radial = 1 + k1 r² + k2 r⁴ + k3 r⁶
//! x_d = x · radial + 2 p1 x y + p2 (r² + 2x²)
//! y_d = y · radial + p1 (r² + 2y²) + 2 p2 x y
//! ```
//!
//! and land on pixel `(fx · x_d + cx, fy · y_d + cy)`. Pixel centres are at integer
//! coordinates: pixel `(i, j)` covers `[i − ½, i + ½) × [j − ½, j + ½)`.
//!
//! Going back from a pixel to a ray needs the inverse of the distortion, which has no
//! closed form. [`Camera::undistort`] solves it with Newton's method on the 2×2 system
//! (analytic Jacobian, step halving when a step would not lower the residual), started at
//! the distorted point, until the residual is below `1e-11 px` (measured in pixels, i.e.
//! normalized residual × `max(fx, fy)`), at most 50 iterations; typically 3–6 suffice.
//!
//! Valid region: a polynomial distortion folds over far enough from the axis (the radial
//! map `r ↦ r · radial(r)` stops increasing), where projection would stop being one to one
//! and OpenCV silently returns a wrong pixel. The camera finds the first radius where the
//! radial map's derivative `1 + 3k1 r² + 5k2 r⁴ + 7k3 r⁶` reaches zero and treats normalized
//! points beyond it as not imaged ([`Camera::project`] gives `None`, [`Camera::ray`] too).
//! Tangential terms are small in any real lens and are not considered for that bound.

use super::{GeometryError, Ray};
use crate::bundle::{CameraSpec, Side};
use glam::{DMat3, DMat4, DVec2, DVec3, DVec4};

/// Largest normalized radius² ever considered imaged (r = 10, about 84° off axis).
const R2_SEARCH_LIMIT: f64 = 100.0;
/// Newton's residual bound for undistortion, in pixels.
const UNDISTORT_TOL_PX: f64 = 1e-11;
const UNDISTORT_MAX_ITERS: usize = 50;
/// Tolerance on the rotation part of `world_to_camera` being orthonormal.
const RIGID_TOL: f64 = 1e-4;

/// A camera built from a [`CameraSpec`]: projection, back-projection, pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub id: String,
    pub side: Side,
    /// Image size in pixels.
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// OpenCV `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
    camera_from_world: DMat4,
    world_from_camera: DMat4,
    /// Normalized radius² beyond which the distortion folds over (`f64::INFINITY` if never).
    r2_max: f64,
}

impl Camera {
    /// Builds the camera, checking what the model needs: a positive image size, finite
    /// positive focal lengths, finite centre and distortion, and a rigid `world_to_camera`
    /// (orthonormal rotation with determinant +1 to within 1e-4, last row `[0, 0, 0, 1]`).
    pub fn from_spec(spec: &CameraSpec) -> Result<Self, GeometryError> {
        let err = |field: &'static str, problem: String| GeometryError::Camera {
            camera: spec.id.clone(),
            field,
            problem,
        };
        if spec.width == 0 || spec.height == 0 {
            return Err(err(
                "width/height",
                format!("image size {}×{} is empty", spec.width, spec.height),
            ));
        }
        for (field, v) in [("fx", spec.fx), ("fy", spec.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(
                    field,
                    format!("focal length {v} is not a positive number"),
                ));
            }
        }
        for (field, v) in [("cx", spec.cx), ("cy", spec.cy)] {
            if !v.is_finite() {
                return Err(err(field, format!("{v} is not finite")));
            }
        }
        if spec.distortion.iter().any(|v| !v.is_finite()) {
            return Err(err("distortion", "a coefficient is not finite".into()));
        }
        let rows = spec.world_to_camera;
        if rows.iter().flatten().any(|v| !v.is_finite()) {
            return Err(err("world_to_camera", "an entry is not finite".into()));
        }
        if rows[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(err(
                "world_to_camera",
                format!("last row is {:?}, not [0, 0, 0, 1]", rows[3]),
            ));
        }
        // glam is column-major: build from rows, then transpose.
        let camera_from_world = DMat4::from_cols_array_2d(&rows).transpose();
        let rot = DMat3::from_mat4(camera_from_world);
        let gram = rot.transpose() * rot;
        let off = (gram - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        if off > RIGID_TOL || rot.determinant() <= 0.0 {
            return Err(err(
                "world_to_camera",
                format!(
                    "not a rigid transform (rotation part off orthonormal by {off:.2e}, \
                     determinant {:.6})",
                    rot.determinant()
                ),
            ));
        }
        // The exact inverse (not Rᵀ) keeps ray() and project() inverse to each other even
        // when the rotation is orthonormal only to the tolerance above.
        let world_from_camera = camera_from_world.inverse();
        Ok(Self {
            id: spec.id.clone(),
            side: spec.side,
            width: spec.width,
            height: spec.height,
            fx: spec.fx,
            fy: spec.fy,
            cx: spec.cx,
            cy: spec.cy,
            distortion: spec.distortion,
            camera_from_world,
            world_from_camera,
            r2_max: fold_radius2(&spec.distortion),
        })
    }

    /// The rigid transform from world (mm) to the OpenCV camera frame.
    #[inline]
    pub fn camera_from_world(&self) -> DMat4 {
        self.camera_from_world
    }

    /// The rigid transform from the OpenCV camera frame to world (mm).
    #[inline]
    pub fn world_from_camera(&self) -> DMat4 {
        self.world_from_camera
    }

    /// The centre of projection in world coordinates (mm).
    #[inline]
    pub fn center_world(&self) -> DVec3 {
        self.world_from_camera.w_axis.truncate()
    }

    /// The camera's axes in world coordinates, unit vectors: `[right, down, forward]`
    /// (OpenCV's `x`, `y`, `z`).
    pub fn axes_world(&self) -> [DVec3; 3] {
        let m = self.world_from_camera;
        [
            m.x_axis.truncate().normalize(),
            m.y_axis.truncate().normalize(),
            m.z_axis.truncate().normalize(),
        ]
    }

    /// The viewing direction (optical axis) in world coordinates, unit.
    #[inline]
    pub fn forward_world(&self) -> DVec3 {
        self.world_from_camera.z_axis.truncate().normalize()
    }

    /// Largest normalized radius² that is imaged (see the module doc); infinite for a
    /// distortion that never folds over.
    #[inline]
    pub fn max_normalized_radius2(&self) -> f64 {
        self.r2_max
    }

    /// Whether a (continuous) pixel position lies on the sensor:
    /// `[−½, width − ½) × [−½, height − ½)`.
    #[inline]
    pub fn in_image(&self, pixel: DVec2) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x < self.width as f64 - 0.5
            && pixel.y < self.height as f64 - 0.5
    }

    /// OpenCV's distortion of normalized coordinates.
    #[inline]
    pub fn distort(&self, p: DVec2) -> DVec2 {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        DVec2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The distortion and its Jacobian `[[∂x_d/∂x, ∂x_d/∂y], [∂y_d/∂x, ∂y_d/∂y]]`.
    #[inline]
    fn distort_jacobian(&self, p: DVec2) -> (DVec2, [[f64; 2]; 2]) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // ∂radial/∂x = dr · x with dr = 2k1 + 4k2 r² + 6k3 r⁴ (same for y).
        let dr = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2);
        let d = DVec2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        );
        let cross = dr * x * y + 2.0 * p1 * x + 2.0 * p2 * y;
        let j = [
            [radial + dr * x * x + 2.0 * p1 * y + 6.0 * p2 * x, cross],
            [cross, radial + dr * y * y + 6.0 * p1 * y + 2.0 * p2 * x],
        ];
        (d, j)
    }

    /// Inverts [`Camera::distort`]: the normalized point whose distortion is `pd`, by
    /// Newton's method (see the module doc). `None` if it does not converge or the
    /// solution lies beyond the fold-over radius.
    pub fn undistort(&self, pd: DVec2) -> Option<DVec2> {
        if self.distortion.iter().all(|&k| k == 0.0) {
            return Some(pd);
        }
        let tol = UNDISTORT_TOL_PX / self.fx.max(self.fy);
        let mut p = pd;
        let (d, mut j) = self.distort_jacobian(p);
        let mut res = d - pd;
        let mut res_norm = res.length();
        for _ in 0..UNDISTORT_MAX_ITERS {
            if res_norm <= tol {
                break;
            }
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if det.abs() < 1e-300 || !det.is_finite() {
                return None;
            }
            let step = DVec2::new(
                (j[1][1] * res.x - j[0][1] * res.y) / det,
                (-j[1][0] * res.x + j[0][0] * res.y) / det,
            );
            // Step halving: accept the first fraction of the Newton step that lowers the
            // residual (plain Newton takes the full step near the solution).
            let mut lambda = 1.0;
            let mut accepted = false;
            for _ in 0..30 {
                let q = p - step * lambda;
                let (dq, jq) = self.distort_jacobian(q);
                let rq = dq - pd;
                let nq = rq.length();
                if nq < res_norm {
                    p = q;
                    j = jq;
                    res = rq;
                    res_norm = nq;
                    accepted = true;
                    break;
                }
                lambda *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        if res_norm <= tol && p.length_squared() <= self.r2_max {
            Some(p)
        } else {
            None
        }
    }

    /// The pixel (continuous, centres at integers) where the world point `p_world` (mm)
    /// is imaged; `None` if it is behind the camera (or on its centre plane) or beyond the
    /// distortion's fold-over radius. The pixel may lie outside the image
    /// ([`Camera::in_image`]).
    pub fn project(&self, p_world: DVec3) -> Option<DVec2> {
        let pc = self.camera_from_world.transform_point3(p_world);
        let in_front = pc.z > 0.0; // false for NaN too
        if !in_front {
            return None;
        }
        let n = DVec2::new(pc.x / pc.z, pc.y / pc.z);
        let imaged = n.length_squared() <= self.r2_max;
        if !imaged {
            return None;
        }
        let d = self.distort(n);
        Some(DVec2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy))
    }

    /// The world-space ray through a (continuous) pixel position: origin at the camera
    /// centre, unit direction. `None` only where the distortion cannot be inverted (beyond
    /// its fold-over radius).
    pub fn ray(&self, pixel: DVec2) -> Option<Ray> {
        let pd = DVec2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        let n = self.undistort(pd)?;
        let dir_cam = DVec4::new(n.x, n.y, 1.0, 0.0);
        let dir = (self.world_from_camera * dir_cam).truncate().normalize();
        Some(Ray {
            origin: self.center_world(),
            dir,
        })
    }

    /// Depth of a world point along the optical axis (the camera-frame `z`, mm).
    #[inline]
    pub fn depth(&self, p_world: DVec3) -> f64 {
        self.camera_from_world.transform_point3(p_world).z
    }
}

/// Smallest normalized radius² where `d(r · radial)/dr = 1 + 3k1 q + 5k2 q² + 7k3 q³`
/// (`q = r²`) reaches zero, searched over `(0, R2_SEARCH_LIMIT]`; `INFINITY` if the
/// radial map is increasing there and all radial terms vanish, else the search limit.
fn fold_radius2(dist: &[f64; 5]) -> f64 {
    let [k1, k2, _, _, k3] = *dist;
    if k1 == 0.0 && k2 == 0.0 && k3 == 0.0 {
        return f64::INFINITY;
    }
    let g = |q: f64| 1.0 + q * (3.0 * k1 + q * (5.0 * k2 + q * 7.0 * k3));
    const STEPS: usize = 20_000;
    let mut prev = 0.0;
    for s in 1..=STEPS {
        let q = R2_SEARCH_LIMIT * s as f64 / STEPS as f64;
        if g(q) <= 0.0 {
            // Bisect in (prev, q]; keep the side where g > 0, with a safety margin.
            let (mut lo, mut hi) = (prev, q);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if g(mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return lo * 0.999;
        }
        prev = q;
    }
    R2_SEARCH_LIMIT
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(distortion: [f64; 5]) -> CameraSpec {
        // A camera at (40, -30, 280) looking at the origin, image up ≈ world +y.
        let c = DVec3::new(40.0, -30.0, 280.0);
        let z = (-c).normalize();
        let x = (DVec3::X - z * z.x).normalize();
        let y = z.cross(x);
        let t = DVec3::new(-x.dot(c), -y.dot(c), -z.dot(c));
        CameraSpec {
            id: "test".into(),
            side: Side::Front,
            width: 612,
            height: 512,
            fx: 1180.0,
            fy: 1175.0,
            cx: 305.7,
            cy: 254.9,
            distortion,
            world_to_camera: [
                [x.x, x.y, x.z, t.x],
                [y.x, y.y, y.z, t.y],
                [z.x, z.y, z.z, t.z],
                [0.0, 0.0, 0.0, 1.0],
            ],
            extra: Default::default(),
        }
    }

    const DIST: [f64; 5] = [-0.21, 0.12, 1.3e-3, -8e-4, -0.03];

    #[test]
    fn round_trip_with_distortion_over_the_image() {
        let cam = Camera::from_spec(&spec(DIST)).unwrap();
        let mut worst: f64 = 0.0;
        let mut n = 0;
        // A grid over the whole sensor, corners included.
        for j in 0..=32 {
            for i in 0..=32 {
                let px = DVec2::new(
                    -0.5 + (cam.width as f64) * i as f64 / 32.0,
                    -0.5 + (cam.height as f64) * j as f64 / 32.0,
                );
                let ray = cam.ray(px).expect("pixel inside the image must invert");
                assert!((ray.dir.length() - 1.0).abs() < 1e-12);
                for t in [120.0, 290.0, 700.0] {
                    let back = cam.project(ray.at(t)).unwrap();
                    worst = worst.max((back - px).length());
                    n += 1;
                }
            }
        }
        assert!(n > 3000);
        assert!(worst < 1e-6, "worst round-trip error {worst} px");
    }

    #[test]
    fn undistort_converges_tightly() {
        let cam = Camera::from_spec(&spec(DIST)).unwrap();
        for &(x, y) in &[(0.0, 0.0), (0.2, -0.15), (-0.27, 0.22), (0.3, 0.25)] {
            let p = DVec2::new(x, y);
            let back = cam.undistort(cam.distort(p)).unwrap();
            // 1e-10 px in normalized units.
            assert!((back - p).length() * cam.fx < 1e-10, "{p:?} -> {back:?}");
        }
    }

    #[test]
    fn pinhole_without_distortion_matches_formula() {
        let s = spec([0.0; 5]);
        let cam = Camera::from_spec(&s).unwrap();
        let p = DVec3::new(12.0, -7.0, 3.0);
        let m = s.world_to_camera;
        let pc: Vec<f64> = (0..3)
            .map(|r| m[r][0] * p.x + m[r][1] * p.y + m[r][2] * p.z + m[r][3])
            .collect();
        let want = DVec2::new(s.fx * pc[0] / pc[2] + s.cx, s.fy * pc[1] / pc[2] + s.cy);
        let got = cam.project(p).unwrap();
        assert!((got - want).length() < 1e-9);
        // The origin is on the optical axis: imaged at the principal point.
        let o = cam.project(DVec3::ZERO).unwrap();
        assert!((o - DVec2::new(s.cx, s.cy)).length() < 1e-9);
    }

    #[test]
    fn pose_centre_axes_and_transforms() {
        let cam = Camera::from_spec(&spec(DIST)).unwrap();
        let c = cam.center_world();
        assert!((c - DVec3::new(40.0, -30.0, 280.0)).length() < 1e-9);
        let [x, y, z] = cam.axes_world();
        assert!((z - (-c).normalize()).length() < 1e-12);
        assert!(x.dot(y).abs() < 1e-12 && x.cross(y).dot(z) > 0.999_999);
        let id = cam.camera_from_world() * cam.world_from_camera();
        assert!(id.abs_diff_eq(DMat4::IDENTITY, 1e-12));
        // Behind the camera: not imaged.
        assert_eq!(cam.project(c + (c - DVec3::ZERO)), None);
        assert!(cam.depth(DVec3::ZERO) > 0.0);
        // The principal ray points along the optical axis.
        let r = cam.ray(DVec2::new(cam.cx, cam.cy)).unwrap();
        assert!((r.dir - z).length() < 1e-12);
    }

    #[test]
    fn fold_over_region_is_not_imaged() {
        // k1 < 0 alone: d(r(1 + k1 r²))/dr = 1 + 3 k1 r² = 0 at r² = −1/(3 k1).
        let cam = Camera::from_spec(&spec([-0.5, 0.0, 0.0, 0.0, 0.0])).unwrap();
        let r2 = cam.max_normalized_radius2();
        assert!((r2 - 1.0 / 1.5).abs() < 1e-3, "{r2}");
        // A point at normalized radius 1 (45° off axis) is beyond the fold.
        let axes = cam.axes_world();
        let far = cam.center_world() + axes[2] * 100.0 + axes[0] * 100.0;
        assert_eq!(cam.project(far), None);
        let near = cam.center_world() + axes[2] * 100.0 + axes[0] * 50.0;
        assert!(cam.project(near).is_some());
    }

    #[test]
    fn bad_specs_are_refused_with_the_field_named() {
        let mut s = spec([0.0; 5]);
        s.fx = -3.0;
        let e = Camera::from_spec(&s).unwrap_err().to_string();
        assert!(e.contains("fx") && e.contains("test"), "{e}");
        let mut s = spec([0.0; 5]);
        s.world_to_camera[0][0] *= 2.0;
        let e = Camera::from_spec(&s).unwrap_err().to_string();
        assert!(e.contains("world_to_camera") && e.contains("rigid"), "{e}");
        let mut s = spec([0.0; 5]);
        s.world_to_camera[3] = [0.0, 0.0, 1.0, 1.0];
        assert!(Camera::from_spec(&s).is_err());
        let mut s = spec([0.0; 5]);
        s.distortion[2] = f64::NAN;
        let e = Camera::from_spec(&s).unwrap_err().to_string();
        assert!(e.contains("distortion"), "{e}");
        let mut s = spec([0.0; 5]);
        s.width = 0;
        assert!(Camera::from_spec(&s).is_err());
        // A reflection (det −1) is not a camera pose.
        let mut s = spec([0.0; 5]);
        for c in 0..4 {
            s.world_to_camera[0][c] = -s.world_to_camera[0][c];
        }
        assert!(Camera::from_spec(&s).is_err());
    }
}
