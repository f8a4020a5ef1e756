//! `lamina fit`'s training-residual report: how closely the fitted material reproduces
//! each training capture's photos (`lamina_core::fit::residuals`), grouped by the sides
//! its light and camera are on, beside the truth's on the same observations when a ground
//! truth is given — printed, recorded in `material.json` (`fit.training`) and drawn as a
//! bar chart (`training.svg` in the report directory).
//!
//! The held-out errors say how well the fit predicts new lights; these say whether it
//! reproduces the ones it was fitted to: a training residual well above the photos' noise
//! means the fit stopped short, whatever the held-out captures say.

use anyhow::Result;
use lamina_core::bundle::io::native::write_file_atomic;
use lamina_core::bundle::Bundle;
use lamina_core::fit::obs::Observations;
use lamina_core::fit::residuals::{
    capture_residuals, CaptureKind, CaptureResidual, ResidualOptions,
};
use lamina_core::fit::{FitError, Monitor};
use lamina_core::material::Material;
use serde_json::json;
use std::path::Path;
use std::time::Instant;

/// Computes, prints and draws the report; returns its JSON record.
pub fn report(
    bundle: &Bundle,
    material: &Material,
    truth: Option<&Material>,
    obs: &Observations,
    seed: u64,
    monitor: &dyn Monitor,
    svg: &Path,
) -> Result<serde_json::Value> {
    let t0 = Instant::now();
    let captures = &bundle.manifest.captures;
    let opts = ResidualOptions {
        seed,
        ..ResidualOptions::default()
    };
    let err = |e: FitError| anyhow::anyhow!("training residuals: {e}");
    let fit = capture_residuals(material, obs, captures.len(), &opts, monitor).map_err(err)?;
    // The truth's textures on the fitted shape: the same observations, so the same photos
    // and the same shape errors; what is left between the two is the material's. Only a
    // truth whose texels are the fit's (same model, size and object plane) can be read so.
    let same_grid = |t: &Material| {
        t.model == material.model
            && (t.width, t.height) == (material.width, material.height)
            && t.object_plane == material.object_plane
    };
    let truth_res = match truth.filter(|t| same_grid(t)) {
        Some(t) => Some(capture_residuals(t, obs, captures.len(), &opts, monitor).map_err(err)?),
        None => None,
    };
    let name = |i: usize| format!("{}_{}", captures[i].camera, captures[i].light);
    let mut per = Vec::new();
    for r in fit.iter().filter(|r| r.observations > 0) {
        let mut v = json!({
            "camera": captures[r.capture].camera,
            "light": captures[r.capture].light,
            "kind": r.kind,
            "observations": r.observations,
            "relative_rmse": r.relative_rmse,
            "relative_square": r.relative_square,
        });
        if let Some(t) = &truth_res {
            v["truth_relative_rmse"] = json!(t[r.capture].relative_rmse);
        }
        per.push(v);
    }
    let mut by_kind = serde_json::Map::new();
    eprintln!(
        "training residuals (texture space, per capture, the converged prediction's relative RMSE{}):",
        if truth_res.is_some() {
            "; the truth's on the same observations"
        } else {
            ""
        }
    );
    for kind in CaptureKind::ALL {
        let of_kind: Vec<&CaptureResidual> = fit.iter().filter(|r| r.kind == Some(kind)).collect();
        let Some(mean) = mean_rmse(&of_kind) else {
            continue;
        };
        let truth_mean = truth_res.as_ref().and_then(|t| {
            let rs: Vec<&CaptureResidual> = of_kind.iter().map(|r| &t[r.capture]).collect();
            mean_rmse(&rs)
        });
        let worst = of_kind
            .iter()
            .filter_map(|r| r.relative_rmse.map(|e| (e, r.capture)))
            .fold(None, |m: Option<(f64, usize)>, x| match m {
                Some(m) if m.0 >= x.0 => Some(m),
                _ => Some(x),
            });
        eprintln!(
            "  {:<33} {:>2} captures: {:6.2} %{}{}",
            kind.label(),
            of_kind.len(),
            100.0 * mean,
            truth_mean
                .map(|t| format!(" (truth {:.2} %)", 100.0 * t))
                .unwrap_or_default(),
            worst
                .map(|(e, i)| format!("; worst {} {:.2} %", name(i), 100.0 * e))
                .unwrap_or_default()
        );
        let mut k = json!({"captures": of_kind.len(), "mean_relative_rmse": mean});
        if let Some(t) = truth_mean {
            k["truth_mean_relative_rmse"] = json!(t);
        }
        by_kind.insert(kind_key(kind).to_string(), k);
    }
    plot(&fit, truth_res.as_deref(), &name, svg)?;
    Ok(json!({
        "captures": per,
        "by_kind": by_kind,
        "samples_per_quarter": opts.samples,
        "seconds": t0.elapsed().as_secs_f64(),
    }))
}

/// The serde name of a kind (the JSON record's key).
fn kind_key(kind: CaptureKind) -> String {
    serde_json::to_value(kind)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// The mean relative RMSE over captures that have one.
fn mean_rmse(rs: &[&CaptureResidual]) -> Option<f64> {
    let e: Vec<f64> = rs.iter().filter_map(|r| r.relative_rmse).collect();
    (!e.is_empty()).then(|| e.iter().sum::<f64>() / e.len() as f64)
}

/// A bar per capture with observations, grouped by kind: the fit's residual, and the
/// truth's beside it.
fn plot(
    fit: &[CaptureResidual],
    truth: Option<&[CaptureResidual]>,
    name: &dyn Fn(usize) -> String,
    path: &Path,
) -> Result<()> {
    use plotters::prelude::*;
    let mut order: Vec<&CaptureResidual> =
        fit.iter().filter(|r| r.relative_rmse.is_some()).collect();
    if order.is_empty() {
        return Ok(());
    }
    order.sort_by_key(|r| (r.kind.map(|k| k as usize), name(r.capture)));
    let pct = |r: &CaptureResidual| 100.0 * r.relative_rmse.unwrap_or(0.0);
    let top = order
        .iter()
        .map(|r| pct(r))
        .chain(
            truth
                .into_iter()
                .flat_map(|t| order.iter().map(|r| pct(&t[r.capture]))),
        )
        .fold(0.0, f64::max)
        .max(1.0)
        * 1.1;
    let colour = |k: Option<CaptureKind>| match k {
        Some(CaptureKind::FrontReflection) => RGBColor(31, 119, 180),
        Some(CaptureKind::BackReflection) => RGBColor(44, 160, 44),
        Some(CaptureKind::TransmissionFromFront) => RGBColor(255, 127, 14),
        Some(CaptureKind::TransmissionFromBack) => RGBColor(214, 39, 40),
        None => RGBColor(127, 127, 127),
    };
    let n = order.len();
    let plot_err = |e: &dyn std::fmt::Display| anyhow::anyhow!("training plot: {e}");
    let mut svg = String::new();
    {
        // The chart, and beside it a column for the legend, so that it never covers a bar.
        let legend_px = 230;
        let chart_px = (60 + 22 * n as u32).max(500);
        let root =
            SVGBackend::with_string(&mut svg, (chart_px + legend_px, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let (chart_area, legend_area) = root.split_horizontally(chart_px);
        let mut chart = ChartBuilder::on(&chart_area)
            .caption("training residual per capture", ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(110)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..n as f64, 0.0..top)
            .map_err(|e| plot_err(&e))?;
        // The x axis's ticks and labels by hand: the mesh's would fall on round values of
        // the axis, not between and under the bars. A tick between each two captures, the
        // names rotated under their bars.
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("relative RMSE (%)")
            .draw()
            .map_err(|e| plot_err(&e))?;
        for i in 0..=n {
            let (x_px, y_px) = chart.backend_coord(&(i as f64, 0.0));
            chart_area
                .draw(&PathElement::new(
                    vec![(x_px, y_px), (x_px, y_px + 5)],
                    BLACK,
                ))
                .map_err(|e| plot_err(&e))?;
        }
        let label_style = TextStyle::from(
            ("sans-serif", 10)
                .into_font()
                .transform(FontTransform::Rotate90),
        )
        .color(&BLACK);
        for (i, r) in order.iter().enumerate() {
            let (x_px, y_px) = chart.backend_coord(&(i as f64 + 0.5, 0.0));
            chart_area
                .draw_text(&name(r.capture), &label_style, (x_px + 5, y_px + 6))
                .map_err(|e| plot_err(&e))?;
        }
        chart
            .draw_series(order.iter().enumerate().map(|(i, r)| {
                let x = i as f64;
                Rectangle::new([(x + 0.1, 0.0), (x + 0.6, pct(r))], colour(r.kind).filled())
            }))
            .map_err(|e| plot_err(&e))?;
        let truth_colour = RGBColor(150, 150, 150);
        if let Some(t) = truth {
            chart
                .draw_series(order.iter().enumerate().map(|(i, r)| {
                    let x = i as f64;
                    Rectangle::new(
                        [(x + 0.6, 0.0), (x + 0.9, pct(&t[r.capture]))],
                        truth_colour.filled(),
                    )
                }))
                .map_err(|e| plot_err(&e))?;
        }
        // The legend: a swatch and a line of text per kind of capture, then the truth's.
        let mut entries: Vec<(RGBColor, &str)> = CaptureKind::ALL
            .iter()
            .map(|k| (colour(Some(*k)), k.label()))
            .collect();
        if truth.is_some() {
            entries.push((truth_colour, "the truth, same observations"));
        }
        let text = TextStyle::from(("sans-serif", 12).into_font()).color(&BLACK);
        for (j, (c, label)) in entries.iter().enumerate() {
            let y = 40 + 20 * j as i32;
            legend_area
                .draw(&Rectangle::new([(10, y), (22, y + 12)], c.filled()))
                .map_err(|e| plot_err(&e))?;
            legend_area
                .draw_text(label, &text, (30, y))
                .map_err(|e| plot_err(&e))?;
        }
        root.present().map_err(|e| plot_err(&e))?;
    }
    write_file_atomic(path, svg.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn residual(capture: usize, kind: CaptureKind, e: f64) -> CaptureResidual {
        CaptureResidual {
            capture,
            observations: 10,
            kind: Some(kind),
            relative_rmse: Some(e),
            relative_square: Some(e * e),
        }
    }

    /// Every capture with a residual gets a bar and its name under it; one without
    /// observations (or all-black photos) gets neither.
    #[test]
    fn the_plot_names_every_capture_it_draws() {
        let fit = vec![
            residual(0, CaptureKind::FrontReflection, 0.04),
            residual(1, CaptureKind::TransmissionFromBack, 0.15),
            CaptureResidual {
                relative_rmse: None,
                relative_square: None,
                ..residual(2, CaptureKind::BackReflection, 0.0)
            },
            residual(3, CaptureKind::TransmissionFromFront, 0.12),
        ];
        let truth: Vec<CaptureResidual> = fit
            .iter()
            .map(|r| CaptureResidual {
                relative_rmse: r.relative_rmse.map(|e| e / 2.0),
                ..*r
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("training.svg");
        let name = |i: usize| format!("cam{i}_light{i}");
        plot(&fit, Some(&truth), &name, &path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        for i in [0, 1, 3] {
            assert!(svg.contains(&name(i)), "no label for capture {i}");
        }
        assert!(
            !svg.contains(&name(2)),
            "a capture without a residual is labelled"
        );
        // The legend, beside the chart, names every kind of capture and the truth's bars.
        for label in CaptureKind::ALL
            .iter()
            .map(|k| k.label())
            .chain(["the truth, same observations"])
        {
            assert!(svg.contains(label), "no legend entry {label}");
        }
    }
}
