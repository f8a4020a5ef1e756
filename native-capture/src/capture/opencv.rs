//! Reading OpenCV's `cv::FileStorage` output (YAML or JSON) — camera intrinsics from
//! `calibrateCamera`, poses from `solvePnP`, light positions from a bundle adjustment
//! (paper Sec. 5.1) — and merging it into the rig file.
//!
//! FileStorage YAML starts with the non-standard directive `%YAML:1.0` and tags matrices
//! `!!opencv-matrix` (a map of `rows`, `cols`, `dt`, `data`); FileStorage JSON writes the
//! same map with `"type_id": "opencv-matrix"`. Both become a JSON value here. Keys
//! recognised (the names OpenCV's samples write, and the obvious alternatives):
//! - intrinsics: `camera_matrix` | `cameraMatrix` | `K` | `M` (3×3);
//!   distortion: `distortion_coefficients` | `dist_coeffs` | `distCoeffs` | `D` (4, 5 or
//!   more; OpenCV's first five are `[k1, k2, p1, p2, k3]`); image size: `image_width`,
//!   `image_height`;
//! - pose (world → camera, as `solvePnP` gives it): `R` (3×3) or `rvec` (Rodrigues
//!   vector), and `T` | `tvec` (mm, in the rig's world frame);
//! - lights: `light_positions` (N×3, in the rig's light order, or in the order of
//!   `light_ids`, a sequence of ids) and optionally `light_axes` (N×3).

use anyhow::{anyhow, bail, Context, Result};
use lamina_core::bundle::{CameraSpec, LightSpec};
use serde_json::Value;
use std::path::Path;

/// Parses FileStorage text (YAML or JSON) into a JSON value.
pub fn parse_filestorage(text: &str, source: &str) -> Result<Value> {
    let trimmed = text.trim_start();
    if trimmed.starts_with('{') {
        return serde_json::from_str(trimmed).with_context(|| format!("{source}: invalid JSON"));
    }
    // Drop the `%YAML:1.0` directive (not valid YAML 1.2 syntax).
    let body: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("%YAML"))
        .collect::<Vec<_>>()
        .join("\n");
    let docs = yaml_rust2::YamlLoader::load_from_str(&body)
        .map_err(|e| anyhow!("{source}: invalid YAML: {e}"))?;
    let doc = docs
        .into_iter()
        .next()
        .ok_or_else(|| anyhow!("{source}: empty file"))?;
    Ok(yaml_to_json(doc))
}

fn yaml_to_json(y: yaml_rust2::Yaml) -> Value {
    use yaml_rust2::Yaml;
    match y {
        Yaml::Real(s) => s
            .parse::<f64>()
            .ok()
            .and_then(serde_json::Number::from_f64)
            .map(Value::Number)
            .unwrap_or(Value::String(s)),
        Yaml::Integer(i) => Value::from(i),
        Yaml::String(s) => Value::String(s),
        Yaml::Boolean(b) => Value::Bool(b),
        Yaml::Array(a) => Value::Array(a.into_iter().map(yaml_to_json).collect()),
        Yaml::Hash(h) => Value::Object(
            h.into_iter()
                .map(|(k, v)| {
                    let key = match k {
                        Yaml::String(s) | Yaml::Real(s) => s,
                        Yaml::Integer(i) => i.to_string(),
                        other => format!("{other:?}"),
                    };
                    (key, yaml_to_json(v))
                })
                .collect(),
        ),
        Yaml::Alias(_) | Yaml::Null | Yaml::BadValue => Value::Null,
    }
}

/// A matrix node: `{rows, cols, data}` (with or without `type_id`/`dt`), or a plain
/// sequence (a column vector) or sequence of rows.
pub fn matrix(v: &Value, what: &str) -> Result<(usize, usize, Vec<f64>)> {
    let nums = |a: &[Value]| -> Result<Vec<f64>> {
        a.iter()
            .map(|x| {
                x.as_f64()
                    .ok_or_else(|| anyhow!("{what}: {x} is not a number"))
            })
            .collect()
    };
    match v {
        Value::Object(m) => {
            let rows = m
                .get("rows")
                .and_then(Value::as_u64)
                .ok_or_else(|| anyhow!("{what}: matrix without `rows`"))?
                as usize;
            let cols = m
                .get("cols")
                .and_then(Value::as_u64)
                .ok_or_else(|| anyhow!("{what}: matrix without `cols`"))?
                as usize;
            let data = m
                .get("data")
                .and_then(Value::as_array)
                .ok_or_else(|| anyhow!("{what}: matrix without `data`"))?;
            let data = nums(data)?;
            if data.len() != rows * cols {
                bail!("{what}: {rows}x{cols} matrix with {} values", data.len());
            }
            Ok((rows, cols, data))
        }
        Value::Array(a) if a.iter().all(Value::is_array) && !a.is_empty() => {
            let rows: Vec<Vec<f64>> = a
                .iter()
                .map(|r| nums(r.as_array().map(Vec::as_slice).unwrap_or(&[])))
                .collect::<Result<_>>()?;
            let cols = rows[0].len();
            if rows.iter().any(|r| r.len() != cols) {
                bail!("{what}: rows of different lengths");
            }
            Ok((rows.len(), cols, rows.concat()))
        }
        Value::Array(a) => Ok((a.len(), 1, nums(a)?)),
        other => bail!("{what}: expected a matrix, got {other}"),
    }
}

fn find<'a>(root: &'a Value, keys: &[&str]) -> Option<(&'a str, &'a Value)> {
    let obj = root.as_object()?;
    keys.iter()
        .find_map(|k| obj.get_key_value(*k).map(|(k, v)| (k.as_str(), v)))
}

/// Rodrigues vector → rotation matrix.
pub fn rodrigues(r: [f64; 3]) -> [[f64; 3]; 3] {
    let theta = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if theta < 1e-12 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let k = r.map(|v| v / theta);
    let (s, c) = theta.sin_cos();
    let v = 1.0 - c;
    [
        [
            c + k[0] * k[0] * v,
            k[0] * k[1] * v - k[2] * s,
            k[0] * k[2] * v + k[1] * s,
        ],
        [
            k[1] * k[0] * v + k[2] * s,
            c + k[1] * k[1] * v,
            k[1] * k[2] * v - k[0] * s,
        ],
        [
            k[2] * k[0] * v - k[1] * s,
            k[2] * k[1] * v + k[0] * s,
            c + k[2] * k[2] * v,
        ],
    ]
}

/// Updates a camera from a FileStorage document; returns what was imported.
pub fn import_camera(cam: &mut CameraSpec, fs: &Value, source: &str) -> Result<Vec<&'static str>> {
    let mut done = Vec::new();
    if let Some((key, v)) = find(fs, &["camera_matrix", "cameraMatrix", "K", "M"]) {
        let (r, c, k) = matrix(v, &format!("{source}: {key}"))?;
        if (r, c) != (3, 3) {
            bail!("{source}: {key} is {r}x{c}, expected 3x3");
        }
        cam.fx = k[0];
        cam.fy = k[4];
        cam.cx = k[2];
        cam.cy = k[5];
        done.push("intrinsics");
    }
    if let Some((key, v)) = find(
        fs,
        &["distortion_coefficients", "dist_coeffs", "distCoeffs", "D"],
    ) {
        let (_, _, d) = matrix(v, &format!("{source}: {key}"))?;
        if d.len() < 4 {
            bail!(
                "{source}: {key} has {} coefficients, expected at least 4",
                d.len()
            );
        }
        if d.len() > 5 && d[5..].iter().any(|&x| x != 0.0) {
            bail!("{source}: {key} uses OpenCV's rational or prism terms (beyond k3); the bundle stores [k1, k2, p1, p2, k3] only: recalibrate without CALIB_RATIONAL_MODEL/THIN_PRISM");
        }
        cam.distortion = [d[0], d[1], d[2], d[3], d.get(4).copied().unwrap_or(0.0)];
        done.push("distortion");
    }
    for (keys, field) in [
        (["image_width", "width"], 0),
        (["image_height", "height"], 1),
    ] {
        if let Some((key, v)) = find(fs, &keys) {
            let n = v
                .as_u64()
                .and_then(|n| u32::try_from(n).ok())
                .ok_or_else(|| anyhow!("{source}: {key} must be a positive integer"))?;
            if field == 0 {
                cam.width = n;
            } else {
                cam.height = n;
            }
            done.push("image size");
        }
    }
    let rot = match (find(fs, &["R"]), find(fs, &["rvec"])) {
        (Some((key, v)), _) => {
            let (r, c, m) = matrix(v, &format!("{source}: {key}"))?;
            if (r, c) != (3, 3) {
                bail!("{source}: {key} is {r}x{c}, expected 3x3");
            }
            Some([[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]])
        }
        (None, Some((key, v))) => {
            let (_, _, r) = matrix(v, &format!("{source}: {key}"))?;
            if r.len() != 3 {
                bail!("{source}: {key} must have 3 values");
            }
            Some(rodrigues([r[0], r[1], r[2]]))
        }
        _ => None,
    };
    let t = match find(fs, &["T", "tvec"]) {
        Some((key, v)) => {
            let (_, _, t) = matrix(v, &format!("{source}: {key}"))?;
            if t.len() != 3 {
                bail!("{source}: {key} must have 3 values");
            }
            Some([t[0], t[1], t[2]])
        }
        None => None,
    };
    match (rot, t) {
        (Some(r), Some(t)) => {
            // Orthonormality check: a calibration from a different convention shows here.
            for i in 0..3 {
                for j in 0..3 {
                    let d: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    if (d - want).abs() > 1e-4 {
                        bail!("{source}: the rotation is not orthonormal");
                    }
                }
            }
            cam.world_to_camera = [
                [r[0][0], r[0][1], r[0][2], t[0]],
                [r[1][0], r[1][1], r[1][2], t[1]],
                [r[2][0], r[2][1], r[2][2], t[2]],
                [0.0, 0.0, 0.0, 1.0],
            ];
            done.push("pose");
        }
        (None, None) => {}
        _ => bail!(
            "{source}: a pose needs both a rotation (R or rvec) and a translation (T or tvec)"
        ),
    }
    if done.is_empty() {
        bail!("{source}: no camera_matrix, distortion_coefficients or pose found");
    }
    Ok(done)
}

/// Updates light positions (and axes) from a FileStorage document.
pub fn import_lights(lights: &mut [LightSpec], fs: &Value, source: &str) -> Result<usize> {
    let (_, pos) = find(fs, &["light_positions"])
        .ok_or_else(|| anyhow!("{source}: no `light_positions` matrix"))?;
    let (n, c, p) = matrix(pos, &format!("{source}: light_positions"))?;
    if c != 3 {
        bail!("{source}: light_positions must be N×3, is {n}x{c}");
    }
    let order: Vec<usize> = match find(fs, &["light_ids"]) {
        Some((_, Value::Array(ids))) => ids
            .iter()
            .map(|id| {
                let id = id
                    .as_str()
                    .ok_or_else(|| anyhow!("{source}: light_ids must be strings"))?;
                lights
                    .iter()
                    .position(|l| l.id == id)
                    .ok_or_else(|| anyhow!("{source}: light_ids names unknown light {id:?}"))
            })
            .collect::<Result<_>>()?,
        Some(_) => bail!("{source}: light_ids must be a sequence of ids"),
        None => (0..lights.len()).collect(),
    };
    if order.len() != n {
        bail!(
            "{source}: {n} light positions for {} lights (give light_ids to import a subset)",
            order.len()
        );
    }
    let axes = match find(fs, &["light_axes"]) {
        Some((_, v)) => {
            let (an, ac, a) = matrix(v, &format!("{source}: light_axes"))?;
            if (an, ac) != (n, 3) {
                bail!("{source}: light_axes must be {n}x3");
            }
            Some(a)
        }
        None => None,
    };
    for (row, &li) in order.iter().enumerate() {
        lights[li].position = [p[3 * row], p[3 * row + 1], p[3 * row + 2]];
        if let Some(a) = &axes {
            let v = [a[3 * row], a[3 * row + 1], a[3 * row + 2]];
            let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if len.is_nan() || len <= 0.0 {
                bail!("{source}: light_axes row {row} is zero");
            }
            lights[li].axis = v.map(|x| x / len);
        }
    }
    Ok(n)
}

pub fn read_filestorage(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    parse_filestorage(&text, &path.display().to_string())
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use lamina_core::bundle::Side;

    const CALIB_YAML: &str = r#"%YAML:1.0
---
calibration_time: "Sun 13 Dec 2026 21:47:39 UTC"
image_width: 612
image_height: 512
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1.1023e+03, 0., 3.055e+02, 0., 1.1011e+03,
       2.555e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -1.2e-01, 8.5e-02, 1.0e-03, -2.0e-04, 0. ]
rvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 3.14159265358979, 0., 0. ]
tvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0., 0., 250. ]
"#;

    const LIGHTS_JSON: &str = r#"{
    "light_ids": [ "b", "a" ],
    "light_positions": {
        "type_id": "opencv-matrix", "rows": 2, "cols": 3, "dt": "d",
        "data": [ 1.0, 2.0, -200.0, 10.0, 20.0, 200.0 ]
    },
    "light_axes": { "type_id": "opencv-matrix", "rows": 2, "cols": 3, "dt": "d",
        "data": [ 0.0, 0.0, 2.0, 0.0, 0.0, -1.0 ] }
}"#;

    fn cam() -> CameraSpec {
        CameraSpec {
            id: "c".into(),
            side: Side::Front,
            width: 1,
            height: 1,
            fx: 1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
            distortion: [0.0; 5],
            world_to_camera: [[0.0; 4]; 4],
            extra: Default::default(),
        }
    }

    #[test]
    fn imports_opencv_yaml_calibration() {
        let fs = parse_filestorage(CALIB_YAML, "calib.yml").unwrap();
        let mut c = cam();
        let done = import_camera(&mut c, &fs, "calib.yml").unwrap();
        assert!(done.contains(&"pose") && done.contains(&"intrinsics"));
        assert_eq!((c.width, c.height), (612, 512));
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (1102.3, 1101.1, 305.5, 255.5));
        assert_eq!(c.distortion, [-0.12, 0.085, 0.001, -0.0002, 0.0]);
        // rvec = π about x: the bundle.md example's world_to_camera.
        let want = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 250.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        for i in 0..4 {
            for j in 0..4 {
                assert!((c.world_to_camera[i][j] - want[i][j]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn imports_opencv_json_lights_and_rejects_bad_input() {
        let fs = parse_filestorage(LIGHTS_JSON, "lights.json").unwrap();
        let mk = |id: &str| LightSpec {
            id: id.into(),
            side: Side::Front,
            position: [0.0; 3],
            axis: [0.0, 0.0, -1.0],
            radius: 3.0,
            intensity: [1.0; 3],
            extra: Default::default(),
        };
        let mut lights = vec![mk("a"), mk("b")];
        assert_eq!(import_lights(&mut lights, &fs, "lights.json").unwrap(), 2);
        assert_eq!(lights[0].position, [10.0, 20.0, 200.0]);
        assert_eq!(lights[1].position, [1.0, 2.0, -200.0]);
        assert_eq!(lights[1].axis, [0.0, 0.0, 1.0]);

        let bad = CALIB_YAML.replace("rows: 3\n   cols: 3", "rows: 2\n   cols: 3");
        let err = import_camera(
            &mut cam(),
            &parse_filestorage(&bad, "x.yml").unwrap(),
            "x.yml",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("camera_matrix"), "{err}");
        let half_pose = CALIB_YAML.split("tvec:").next().unwrap().to_string();
        let err = import_camera(
            &mut cam(),
            &parse_filestorage(&half_pose, "x.yml").unwrap(),
            "x.yml",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("translation"), "{err}");
        assert!(parse_filestorage("{ nope", "y.json").is_err());
    }
}
