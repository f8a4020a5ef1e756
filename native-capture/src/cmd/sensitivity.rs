//! `lamina sensitivity BUNDLE MATERIAL`: how strongly each parameter of a fitted material
//! responds to noise in each capture's pixels, under the three losses (paper Sec. 6.2,
//! Fig. 8). The analysis is lamina-core's (`fit::sensitivity`, whose module doc gives the
//! definition); this command gathers the bundle's training observations on the material's
//! shape, runs it for `l2`, `tone_mapped` and `variance_weighted`, prints one table per
//! loss and its imbalance (largest over mean, per parameter: 1 is perfectly balanced), and
//! writes the numbers as JSON and the figure as an SVG.

use super::common::progress;
use anyhow::{bail, Context, Result};
use lamina_core::bundle::io::{self, native::write_file_atomic};
use lamina_core::fit::loss::LossKind;
use lamina_core::fit::obs::{gather, GatherOptions};
use lamina_core::fit::pipeline;
use lamina_core::fit::sensitivity::{
    sensitivity_basic, sensitivity_layered, Sensitivity, SensitivityOptions,
};
use lamina_core::fit::Silent;
use lamina_core::material::ModelKind;
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The capture bundle (`.lamina` or folder) the material was fitted to.
    pub bundle: PathBuf,
    /// The fitted material (`.laminamat` or folder), basic or layered.
    pub material: PathBuf,
    /// Write `sensitivity.json` and `sensitivity.svg` into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Layered model: Monte Carlo paths per observation and channel for the Jacobian.
    #[arg(long, default_value_t = 32)]
    pub samples: u32,
    /// Layered model: Monte Carlo paths per observation and channel that measure the
    /// variance behind the variance-weighted loss's weights.
    #[arg(long, default_value_t = 8)]
    pub weight_samples: u32,
    /// Layered model: at most this many texels (spread over the texture) enter.
    #[arg(long, default_value_t = 400)]
    pub max_texels: usize,
    #[arg(long, default_value_t = 5)]
    pub seed: u64,
}

pub fn run(args: Args) -> Result<()> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if args.weight_samples < 2 {
        bail!(
            "--weight-samples must be at least 2 (a variance needs two paths), not {}",
            args.weight_samples
        );
    }
    let bundle = io::read_bundle_path(&args.bundle)
        .with_context(|| format!("bundle {}", args.bundle.display()))?;
    let m = io::read_material_path(&args.material)
        .with_context(|| format!("material {}", args.material.display()))?;
    let plane = bundle.manifest.object_plane;
    if m.object_plane != plane {
        bail!(
            "material {} was fitted over another object plane than the bundle's",
            args.material.display()
        );
    }
    let train = pipeline::training_captures(&bundle);
    if train.is_empty() {
        bail!("every capture of the bundle is held out: nothing to analyse");
    }
    let bar = progress(3, "sensitivity");
    let obs = gather(
        &bundle,
        &m.height_mm,
        &m.mask,
        &train,
        &GatherOptions::default(),
        &Silent,
    )
    .map_err(|e| anyhow::anyhow!("gathering observations: {e}"))?;
    if obs.is_empty() {
        bail!("no texel of the material is seen by a training capture");
    }
    let mut results: Vec<Sensitivity> = Vec::new();
    for loss in LossKind::ALL {
        bar.set_message(loss.name());
        let s = match m.model {
            ModelKind::Basic => {
                let fit = pipeline::basic_fit_of(&m, &obs).map_err(|e| anyhow::anyhow!("{e}"))?;
                sensitivity_basic(&obs, &fit, loss)
            }
            ModelKind::Layered => {
                let fit = pipeline::layered_fit_of(&m, &obs).map_err(|e| anyhow::anyhow!("{e}"))?;
                let opts = SensitivityOptions {
                    samples: args.samples,
                    weight_samples: args.weight_samples,
                    max_texels: args.max_texels,
                    seed: args.seed,
                    ..Default::default()
                };
                sensitivity_layered(&obs, &fit, loss, &opts)
            }
        }
        .map_err(|e| anyhow::anyhow!("sensitivity under {}: {e}", loss.name()))?;
        results.push(s);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let label = |c: u32| {
        let cap = &bundle.manifest.captures[c as usize];
        format!("{}_{}", cap.camera, cap.light)
    };
    for s in &results {
        println!("loss {}", s.loss.name());
        print!("{:<16}", "capture");
        for g in &s.groups {
            print!(" {g:>15}");
        }
        println!();
        for (c, row) in s.captures.iter().zip(&s.values) {
            print!("{:<16}", label(*c));
            for v in row {
                print!(" {v:>15.4e}");
            }
            println!();
        }
        print!("{:<16}", "imbalance");
        for v in s.imbalance() {
            print!(" {v:>15.2}");
        }
        println!("\n");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let record = json!({
        "model": m.model,
        "captures": results.first().map(|s| s.captures.iter().map(|&c| label(c)).collect::<Vec<_>>()),
        "losses": results.iter().map(|s| json!({
            "loss": s.loss.name(), "groups": s.groups, "values": s.values, "imbalance": s.imbalance(),
        })).collect::<Vec<_>>(),
    });
    write_file_atomic(
        &args.out.join("sensitivity.json"),
        &serde_json::to_vec_pretty(&record)?,
    )?;
    let labels: Vec<String> = results
        .first()
        .map(|s| s.captures.iter().map(|&c| label(c)).collect())
        .unwrap_or_default();
    let svg = plot(&results, &labels)?;
    write_file_atomic(&args.out.join("sensitivity.svg"), svg.as_bytes())?;
    eprintln!(
        "wrote {} and {}",
        args.out.join("sensitivity.json").display(),
        args.out.join("sensitivity.svg").display()
    );
    Ok(())
}

/// One panel per loss: each parameter's sensitivity per capture (log scale), the paper's
/// Fig. 8 — a balanced loss draws flat lines.
fn plot(results: &[Sensitivity], labels: &[String]) -> Result<String> {
    use plotters::prelude::*;
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plot: {e}");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 320 * results.len().max(1) as u32))
            .into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let areas = root.split_evenly((results.len().max(1), 1));
        for (area, s) in areas.iter().zip(results) {
            let all: Vec<f64> = s
                .values
                .iter()
                .flatten()
                .copied()
                .filter(|v| *v > 0.0 && v.is_finite())
                .collect();
            let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = all.iter().copied().fold(0.0, f64::max);
            if all.is_empty() {
                continue;
            }
            let imb = s.imbalance();
            let mean_imb = imb.iter().sum::<f64>() / imb.len().max(1) as f64;
            let n = s.captures.len().max(2);
            // Room above and below the extreme values.
            let ticks = super::axis::LogTicks::new(lo * 0.8, hi * 1.25);
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!(
                        "{}: sensitivity per capture (mean imbalance {mean_imb:.2})",
                        s.loss.name()
                    ),
                    ("sans-serif", 18),
                )
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(0..n, ticks.coord())
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc("capture")
                .y_label_formatter(&|v| ticks.label(*v))
                .x_labels(n.min(24))
                .x_label_formatter(&|i| labels.get(*i).cloned().unwrap_or_default())
                .draw()
                .map_err(|e| err(&e))?;
            for (g, name) in s.groups.iter().enumerate() {
                let color = Palette99::pick(g).to_rgba();
                chart
                    .draw_series(LineSeries::new(
                        s.values
                            .iter()
                            .enumerate()
                            .filter(|(_, r)| r[g] > 0.0)
                            .map(|(i, r)| (i, r[g])),
                        color,
                    ))
                    .map_err(|e| err(&e))?
                    .label(name.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sensitivities within less than a decade still get a labelled axis: plotters' own
    /// log ticks over 0.017–0.043 lack these labels (checked: "no tick label 0.02").
    #[test]
    fn a_narrow_range_of_sensitivities_gets_labelled_ticks() {
        let s = Sensitivity {
            loss: LossKind::VarianceWeighted,
            groups: vec!["albedo_front".into(), "thickness_front".into()],
            captures: vec![0, 1, 2],
            values: vec![vec![0.021, 0.025], vec![0.030, 0.034], vec![0.024, 0.022]],
        };
        let labels: Vec<String> = ["front0_f1", "front0_b1", "back0_f1"]
            .map(String::from)
            .to_vec();
        let svg = plot(&[s], &labels).unwrap();
        for label in ["0.02", "0.03", "0.04"] {
            assert!(
                super::super::axis::svg_has_label(&svg, label),
                "no tick label {label}"
            );
        }
    }
}
