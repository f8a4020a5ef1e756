//! `lamina fit BUNDLE --out MATERIAL` (cli.md): the paper's pipeline on a bundle —
//! geometry (Sec. 6.1), the basic model (Sec. 6), albedo mapping and the layered model
//! (Sec. 5.5, 6) — then validation on the held-out captures (Sec. 7, Fig. 10).
//!
//! Each phase's result is checkpointed in `<MATERIAL>.checkpoint/` as it completes (the
//! layered phase every 20 steps too); a rerun resumes after the last completed phase
//! whose settings are unchanged (`Keys`: other layered settings keep the geometry and the
//! basic model; other basic settings keep the geometry; another bundle, resolution or
//! geometry setting starts over, as does `--restart`). Pictures (height maps, edge points, loss curves, held-out
//! error maps) go to `<MATERIAL>.report/`.

use super::common::progress;
use super::training;
use anyhow::{bail, Context, Result};
use indicatif::ProgressBar;
use lamina_core::bundle::io::{self, native::write_file_atomic};
use lamina_core::bundle::Bundle;
use lamina_core::fit::basic::{BasicFitOptions, BasicGlobals};
use lamina_core::fit::colormap;
use lamina_core::fit::layered::{self, LayeredFitOptions, LayeredState};
use lamina_core::fit::loss::LossKind;
use lamina_core::fit::obs::{gather, GatherOptions, Observations};
use lamina_core::fit::pipeline::{self, GeometryOptions};
use lamina_core::fit::start::{choose_start, StartOptions};
use lamina_core::fit::{metrics, pictures, FitError, Monitor};
use lamina_core::image::{FloatImage, RgbImage};
use lamina_core::imageio;
use lamina_core::layered::{Estimator, WalkConfig};
use lamina_core::material::{Material, ModelKind};
use lamina_core::render::RenderOptions;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// The capture bundle: a folder or a `.lamina` zip.
    pub bundle: PathBuf,
    /// Output material: a folder, or a `.laminamat` zip.
    #[arg(long)]
    pub out: PathBuf,
    /// `basic` stops after the basic model; `layered` runs the whole pipeline.
    #[arg(long, value_enum, default_value_t = FitModel::Layered)]
    pub model: FitModel,
    /// Texels along y of the fitted textures.
    #[arg(long, default_value_t = 256)]
    pub resolution: usize,
    /// Iterations per phase, e.g. `geometry=240,basic=40,layered=200` (any subset);
    /// `geometry` is the refinement's steps (its stages, run per candidate shape, and the
    /// detail stage), all scaled in proportion to the defaults.
    #[arg(long, value_delimiter = ',')]
    pub iterations: Vec<String>,
    /// Photometric loss of the material phases.
    #[arg(long, value_enum, default_value_t = Loss::VarianceWeighted)]
    pub loss: Loss,
    /// Samples per pixel of the held-out renders.
    #[arg(long, default_value_t = 16)]
    pub holdout_spp: u32,
    /// Ground-truth material (e.g. from `lamina simulate --truth`): errors against it
    /// are reported and recorded.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Ignore an existing checkpoint and start over.
    #[arg(long)]
    pub restart: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FitModel {
    Basic,
    Layered,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Loss {
    L2,
    ToneMapped,
    VarianceWeighted,
}

impl From<Loss> for LossKind {
    fn from(l: Loss) -> Self {
        match l {
            Loss::L2 => LossKind::L2,
            Loss::ToneMapped => LossKind::ToneMapped,
            Loss::VarianceWeighted => LossKind::VarianceWeighted,
        }
    }
}

/// Iteration counts per phase.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct Iterations {
    geometry: usize,
    basic: usize,
    layered: usize,
}

fn parse_iterations(list: &[String]) -> Result<Iterations> {
    let mut it = Iterations {
        geometry: 240,
        basic: 40,
        layered: 200,
    };
    for item in list {
        let (k, v) = item
            .split_once('=')
            .with_context(|| format!("--iterations {item:?}: expected PHASE=N"))?;
        let n: usize = v
            .parse()
            .with_context(|| format!("--iterations {item:?}: {v:?} is not a count"))?;
        match k {
            "geometry" => it.geometry = n,
            "basic" => it.basic = n,
            "layered" => it.layered = n,
            _ => bail!("--iterations {item:?}: phases are geometry, basic, layered"),
        }
    }
    Ok(it)
}

/// The checkpoint's record: what was fitted, with what, and how far it got.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Checkpoint {
    /// Identifies the bundle and the geometry phase's settings; a mismatch starts over.
    key: String,
    /// The basic phase's settings ([`Keys`]); a mismatch redoes it and the layered phase.
    #[serde(default)]
    basic_key: Option<String>,
    /// The layered phase's settings; a mismatch redoes that phase alone.
    #[serde(default)]
    layered_key: Option<String>,
    phases: Vec<serde_json::Value>,
    geometry_done: bool,
    basic_done: bool,
    #[serde(default)]
    coarse_globals: Option<BasicGlobals>,
}

impl Checkpoint {
    /// Nothing done yet.
    fn new(key: String) -> Self {
        Self {
            key,
            basic_key: None,
            layered_key: None,
            phases: vec![],
            geometry_done: false,
            basic_done: false,
            coarse_globals: None,
        }
    }
}

/// The progress bar as a fitting monitor; Ctrl-C cancels.
struct BarMonitor {
    bar: Mutex<Option<(String, ProgressBar)>>,
    stop: Arc<AtomicBool>,
}

impl Monitor for BarMonitor {
    fn progress(&self, phase: &str, done: u64, total: u64, loss: Option<f64>) {
        let Ok(mut slot) = self.bar.lock() else {
            return;
        };
        if slot.as_ref().is_none_or(|(p, _)| p != phase) {
            if let Some((_, b)) = slot.take() {
                b.finish_and_clear();
            }
            *slot = Some((phase.to_string(), progress(total, phase)));
        }
        if let Some((_, b)) = slot.as_ref() {
            b.set_length(total.max(1));
            b.set_position(done);
            if let Some(l) = loss {
                b.set_message(format!("{phase} loss {l:.3e}"));
            }
        }
    }
    fn cancelled(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

impl BarMonitor {
    fn clear(&self) {
        if let Ok(mut slot) = self.bar.lock() {
            if let Some((_, b)) = slot.take() {
                b.finish_and_clear();
            }
        }
    }
}

/// Every phase's settings, the command line's and the code's defaults together: built
/// once, used by the phases and hashed into their checkpoint keys.
struct PhaseOptions {
    geometry: GeometryOptions,
    /// The basic phase's, and the layered start's albedo re-solution under it
    /// (`fit::start::candidate_fits` holds its globals, so its iterations do not enter).
    basic: BasicFitOptions,
    start: StartOptions,
    gather: GatherOptions,
    layered: LayeredFitOptions,
}

fn phase_options(args: &Args, it: &Iterations) -> PhaseOptions {
    let mut geometry = GeometryOptions {
        coarse_basic_iterations: 15,
        ..Default::default()
    };
    // `geometry` is the refinement's total steps (detail stage included), spread over its
    // stages as the defaults are.
    let default_steps: usize = geometry
        .refine
        .stages
        .iter()
        .chain(&geometry.detail)
        .map(|s| s.iterations)
        .sum();
    let scale = it.geometry as f64 / default_steps.max(1) as f64;
    for s in geometry
        .refine
        .stages
        .iter_mut()
        .chain(&mut geometry.detail)
    {
        s.iterations = ((s.iterations as f64) * scale).round() as usize;
    }
    PhaseOptions {
        geometry,
        basic: BasicFitOptions {
            iterations: it.basic,
            loss: args.loss.into(),
            ..Default::default()
        },
        start: StartOptions::default(),
        gather: GatherOptions::default(),
        layered: LayeredFitOptions {
            iterations: it.layered,
            loss: args.loss.into(),
            seed: args.seed,
            ..Default::default()
        },
    }
}

/// What each phase's checkpointed result depends on, one key per phase: a rerun with
/// other layered settings keeps the geometry and the basic model, one with other basic
/// settings keeps the geometry. Each key hashes its phase's whole settings
/// ([`PhaseOptions`], defaults included), so a build whose defaults differ redoes the
/// phases they touch rather than resuming results made under others.
struct Keys {
    /// lamina's version, the bundle (its manifest and a sample of its images' bytes), the
    /// resolution and the geometry phase's settings.
    geometry: String,
    /// The gather (the basic phase gathers on a resumed shape) and the basic phase's
    /// settings.
    basic: String,
    /// The start's scoring and the layered phase's settings (seed and iterations
    /// included: the learning rates' schedule depends on them). What the basic key covers
    /// (the gather, the start's albedo re-solution) redoes the layered phase with the basic.
    layered: String,
}

/// FNV-1a, 64 bits.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn eat(mut self, bytes: &[u8]) -> Self {
        for b in bytes {
            self.0 ^= u64::from(*b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        self
    }
    fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

fn keys(bundle: &Bundle, args: &Args, opts: &PhaseOptions) -> Result<Keys> {
    let mut h = Fnv::new().eat(&serde_json::to_vec(&bundle.manifest)?);
    for img in &bundle.images {
        for p in img.data.iter().step_by(97) {
            for c in p {
                h = h.eat(&c.to_le_bytes());
            }
        }
    }
    let settings = format!(
        "{}|{}|{:?}",
        env!("CARGO_PKG_VERSION"),
        args.resolution,
        opts.geometry
    );
    let of = |text: String| Fnv::new().eat(text.as_bytes()).hex();
    Ok(Keys {
        geometry: h.eat(settings.as_bytes()).hex(),
        basic: of(format!("{:?}|{:?}", opts.gather, opts.basic)),
        layered: of(format!("{:?}|{:?}", opts.start, opts.layered)),
    })
}

/// Forget the records of `phases` (a phase about to be redone).
fn drop_records(ck: &mut Checkpoint, phases: &[&str]) {
    ck.phases.retain(|p| {
        p.get("phase")
            .and_then(|v| v.as_str())
            .is_none_or(|name| !phases.contains(&name))
    });
}

fn fit_err(e: FitError) -> anyhow::Error {
    match e {
        FitError::Cancelled => anyhow::anyhow!(
            "cancelled (the checkpoint keeps the phases already finished; rerun to resume)"
        ),
        e => anyhow::Error::new(e),
    }
}

fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

fn write_png(path: &Path, (w, h, rgb): (usize, usize, Vec<u8>)) -> Result<()> {
    let bytes = imageio::encode_png_rgb8(w, h, &rgb)?;
    write_file_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let it = parse_iterations(&args.iterations)?;
    if !(8..=4096).contains(&args.resolution) {
        bail!("--resolution {}: must be 8..4096 texels", args.resolution);
    }
    let bundle = io::read_bundle_path(&args.bundle)
        .with_context(|| format!("bundle {}", args.bundle.display()))?;
    let truth = match &args.truth {
        Some(p) => {
            Some(io::read_material_path(p).with_context(|| format!("truth {}", p.display()))?)
        }
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second handler (capture's) is never installed in the same process.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed));
    }
    let monitor = BarMonitor {
        bar: Mutex::new(None),
        stop: stop.clone(),
    };
    let ck_dir = sibling(&args.out, ".checkpoint");
    let report = sibling(&args.out, ".report");
    std::fs::create_dir_all(&report).with_context(|| format!("creating {}", report.display()))?;
    let popts = phase_options(&args, &it);
    let keys = keys(&bundle, &args, &popts)?;
    let ck_file = ck_dir.join("checkpoint.json");
    let mut ck = match std::fs::read(&ck_file) {
        Ok(bytes) if !args.restart => match serde_json::from_slice::<Checkpoint>(&bytes) {
            Ok(c) if c.key == keys.geometry => {
                eprintln!("resuming from {}", ck_dir.display());
                c
            }
            _ => Checkpoint::new(keys.geometry.clone()),
        },
        _ => Checkpoint::new(keys.geometry.clone()),
    };
    std::fs::create_dir_all(&ck_dir).with_context(|| format!("creating {}", ck_dir.display()))?;
    if ck.basic_key.as_deref() != Some(keys.basic.as_str()) {
        if ck.basic_done {
            eprintln!("basic settings changed: redoing the basic and layered phases");
        }
        ck.basic_done = false;
        ck.layered_key = None;
        drop_records(&mut ck, &["basic", "layered"]);
    }
    let layered_changed = ck.layered_key.as_deref() != Some(keys.layered.as_str());
    if layered_changed && ck.layered_key.is_some() {
        eprintln!("layered settings changed: redoing the layered phase");
    }
    if !ck.geometry_done || !ck.basic_done || layered_changed {
        // Earlier phases redone, or other layered settings: an earlier run's layered
        // state must not be resumed into this one.
        drop_records(&mut ck, &["layered"]);
        for stale in ["layered_state.json", "layered_start.json"] {
            let path = ck_dir.join(stale);
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e).with_context(|| format!("removing {}", path.display())),
            }
        }
    }
    let save_ck = |ck: &Checkpoint| -> Result<()> {
        write_file_atomic(&ck_file, &serde_json::to_vec_pretty(ck)?)?;
        Ok(())
    };
    ck.basic_key = Some(keys.basic);
    ck.layered_key = Some(keys.layered);
    save_ck(&ck)?;
    let start_all = Instant::now();

    // Phase 1: geometry.
    let (height_mm, mask) = if ck.geometry_done {
        let h = imageio::decode_exr_gray(&std::fs::read(ck_dir.join("height.exr"))?)?;
        let m = imageio::decode_png_gray8(&std::fs::read(ck_dir.join("mask.png"))?)?;
        (h, m)
    } else {
        let t0 = Instant::now();
        let gopts = &popts.geometry;
        let g =
            pipeline::geometry_phase(&bundle, args.resolution, gopts, &monitor).map_err(fit_err)?;
        monitor.clear();
        let secs = t0.elapsed().as_secs_f64();
        let range = pictures::height_range_mm(&g.height_mm, Some(&g.mask)).unwrap_or((0.0, 1.0));
        write_png(
            &report.join("height_initial.png"),
            pictures::height_map_picture(&g.initial.height_mm, Some(&g.mask), range),
        )?;
        write_png(
            &report.join("height_refined.png"),
            pictures::height_map_picture(&g.height_mm, Some(&g.mask), range),
        )?;
        let plane = bundle.manifest.object_plane;
        write_png(
            &report.join("edge_points.png"),
            pictures::edge_points_picture(
                &g.initial.edge_points_mm,
                &plane,
                g.height_mm.width,
                g.height_mm.height,
                range,
            ),
        )?;
        let mut rec = json!({
            "phase": "geometry", "seconds": secs, "losses": g.losses,
            "iterations": g.losses.len(), "edge_points": g.initial.edge_points_mm.len(),
            "coarse_globals": g.globals,
            "anchor_weight": g.anchor_weight,
            "anchor_candidates": g.candidates.iter().map(|(w, l)| json!({"anchor_weight": w, "profile_loss": l})).collect::<Vec<_>>(),
            "detail_stage": g.detail.as_ref().map(|d| json!({
                "iterations": gopts.detail.map_or(0, |s| s.iterations),
                "kept": d.kept(),
                "rounds": d.rounds.iter().map(|r| json!({
                    "profile_loss_before": r.profile_loss_before,
                    "profile_loss_after": r.profile_loss_after,
                    "kept": r.kept,
                })).collect::<Vec<_>>(),
            })),
        });
        if let Some(t) = &truth {
            if (t.width, t.height) == (g.height_mm.width, g.height_mm.height) {
                let e = |h: &FloatImage| {
                    json!({
                        "hausdorff_mm": metrics::hausdorff_mm(h, &t.height_mm, &t.mask, &plane),
                        "rmse_mm": metrics::height_rmse_mm(h, &t.height_mm, &t.mask),
                    })
                };
                rec["truth"] = json!({
                    "initial": e(&g.initial.height_mm),
                    "refined": e(&g.height_mm),
                    "mask_iou": metrics::iou(&g.mask, &t.mask),
                });
            } else {
                eprintln!(
                    "note: truth is {}×{} texels, the fit {}×{}: geometry errors not computed",
                    t.width, t.height, g.height_mm.width, g.height_mm.height
                );
            }
        }
        eprintln!(
            "geometry: {:.1} s, loss {:.4} → {:.4}{}",
            secs,
            g.losses.first().copied().unwrap_or(0.0),
            g.losses.last().copied().unwrap_or(0.0),
            rec.get("truth")
                .map(|t| format!("; vs truth {t}"))
                .unwrap_or_default()
        );
        write_file_atomic(
            &ck_dir.join("height.exr"),
            &imageio::encode_exr_gray(&g.height_mm)?,
        )?;
        write_file_atomic(
            &ck_dir.join("mask.png"),
            &imageio::encode_png_gray8(&g.mask)?,
        )?;
        ck.phases.push(rec);
        ck.geometry_done = true;
        ck.coarse_globals = Some(g.globals);
        save_ck(&ck)?;
        (g.height_mm, g.mask)
    };

    // Phase 2: the basic model.
    let basic_path = ck_dir.join("basic.laminamat");
    // The basic phase's observations are the layered phase's too (same shape, same
    // captures); a run resumed after the basic phase gathers them again.
    let (basic, basic_obs): (Material, Option<Observations>) = if ck.basic_done {
        (io::read_material_path(&basic_path)?, None)
    } else {
        let t0 = Instant::now();
        let opts = popts.basic;
        let start = ck.coarse_globals.unwrap_or_default();
        let (m, fit, obs) =
            pipeline::basic_phase(&bundle, &height_mm, &mask, start, &opts, &monitor)
                .map_err(fit_err)?;
        monitor.clear();
        let secs = t0.elapsed().as_secs_f64();
        eprintln!(
            "basic: {:.1} s, loss {:.4} → {:.4}, globals {:?}",
            secs,
            fit.losses[0],
            fit.losses.last().copied().unwrap_or(0.0),
            fit.globals
        );
        let mut rec = json!({"phase": "basic", "seconds": secs, "losses": fit.losses, "iterations": it.basic, "globals": fit.globals});
        if let Some(t) = &truth {
            if t.model == ModelKind::Basic {
                rec["truth"] = texture_errors(&m, t);
            }
        }
        io::write_material_path(&m, &basic_path)?;
        ck.phases.push(rec);
        ck.basic_done = true;
        save_ck(&ck)?;
        (m, Some(obs))
    };

    // The training captures' observations on the final shape: the basic phase's, or
    // gathered anew where a resumed run skipped that phase.
    let training_obs = |obs: Option<Observations>| -> Result<Observations> {
        match obs {
            Some(o) => Ok(o),
            None => gather(
                &bundle,
                &height_mm,
                &mask,
                &pipeline::training_captures(&bundle),
                &popts.gather,
                &monitor,
            )
            .map_err(fit_err),
        }
    };

    // Phase 3: albedo mapping and the layered model.
    // The fitted material and the training observations it was fitted to (none when a
    // resumed run skipped the phases that gather them).
    let (mut material, train_obs) = match args.model {
        FitModel::Basic => (basic, basic_obs),
        FitModel::Layered => {
            let t0 = Instant::now();
            let obs = training_obs(basic_obs)?;
            let lopts = popts.layered;
            let state_path = ck_dir.join("layered_state.json");
            let resumed = std::fs::read(&state_path)
                .ok()
                .and_then(|b| serde_json::from_slice::<LayeredState>(&b).ok())
                .filter(|s| s.texels == obs.len() && s.observations == obs.obs.len());
            // How the start was chosen, kept beside the state so a resumed run records it.
            let start_path = ck_dir.join("layered_start.json");
            let mut start_record = serde_json::Value::Null;
            let mut state = match resumed {
                Some(s) => {
                    eprintln!("layered: resuming at iteration {}", s.iteration);
                    if let Some(v) = std::fs::read(&start_path)
                        .ok()
                        .and_then(|b| serde_json::from_slice(&b).ok())
                    {
                        start_record = v;
                    }
                    s
                }
                None => {
                    // Albedo mapping of the basic fit, or of the basic model at the
                    // geometry phase's coarse globals if that start's layered predictions
                    // miss the photos less (`fit::start`: scored by the plain relative
                    // error, in which a start's spikes count in full).
                    let bfit = pipeline::basic_fit_of(&basic, &obs).map_err(fit_err)?;
                    let alternatives: Vec<BasicGlobals> = ck.coarse_globals.into_iter().collect();
                    let chosen = choose_start(
                        &obs,
                        &bfit,
                        &alternatives,
                        &popts.basic,
                        &popts.start,
                        &monitor,
                    )
                    .map_err(fit_err)?;
                    for (i, c) in chosen.candidates.iter().enumerate() {
                        eprintln!(
                            "layered start {}: {:?}, plain relative error {:.4}{}",
                            i,
                            c.globals,
                            c.relative_error,
                            if i == chosen.chosen { " (chosen)" } else { "" }
                        );
                    }
                    start_record =
                        json!({"candidates": chosen.candidates, "chosen": chosen.chosen});
                    write_file_atomic(&start_path, &serde_json::to_vec(&start_record)?)?;
                    layered::start(&obs, &chosen.start, &lopts, &monitor).map_err(fit_err)?
                }
            };
            while state.iteration < lopts.iterations {
                layered::step(&mut state, &obs, &lopts, &monitor).map_err(fit_err)?;
                if state.iteration % 20 == 0 || state.iteration == lopts.iterations {
                    write_file_atomic(&state_path, &serde_json::to_vec(&state)?)?;
                }
            }
            monitor.clear();
            let lf = state.fit();
            let secs = t0.elapsed().as_secs_f64();
            let m = lf
                .to_material(
                    &obs,
                    bundle.manifest.object_plane,
                    &height_mm,
                    &mask,
                    serde_json::Value::Null,
                )
                .map_err(fit_err)?;
            eprintln!(
                "layered: {:.1} s, loss {:.4} → {:.4}, globals {:?}",
                secs,
                lf.losses.first().copied().unwrap_or(0.0),
                lf.losses.last().copied().unwrap_or(0.0),
                lf.globals
            );
            if !state.skipped.is_empty() {
                eprintln!(
                    "layered: {} step(s) not applied, their losses over {}× the recent level: {:?}",
                    state.skipped.len(),
                    lopts.outlier_loss_ratio,
                    state.skipped
                );
            }
            let mut rec = json!({"phase": "layered", "seconds": secs, "losses": lf.losses, "iterations": it.layered, "globals": lf.globals, "skipped_steps": state.skipped, "globals_path": layered::globals_path_record(&state.globals_path, &lf.globals, state.iteration)});
            if !start_record.is_null() {
                rec["start"] = start_record;
            }
            if let Some(t) = &truth {
                if t.model == ModelKind::Layered {
                    rec["truth"] = texture_errors(&m, t);
                }
            }
            drop_records(&mut ck, &["layered"]);
            ck.phases.push(rec);
            save_ck(&ck)?;
            (m, Some(obs))
        }
    };

    // Validation on the held-out captures.
    let t0 = Instant::now();
    let ropts = RenderOptions {
        spp: args.holdout_spp.max(1),
        seed: args.seed,
        walk: WalkConfig {
            estimator: Estimator::Preintegrated,
            max_bounces: 32,
        },
    };
    // With a ground truth (a simulated bundle) the truth is rendered with the same
    // streams: its own error is the floor these photos set, and the fit against it is
    // the prediction's error without any noise.
    let (hold, against_truth) =
        pipeline::holdout_errors(&bundle, &material, truth.as_ref(), &ropts, &stop)?;
    let mut holdout = Vec::new();
    for e in &hold {
        let pic = colormap::error_map_picture(&e.error_map, 0.25);
        write_png(
            &report.join(format!("holdout_{}_{}.png", e.camera, e.light)),
            pic,
        )?;
        holdout.push(json!({
            "camera": e.camera,
            "light": e.light,
            "relative_rmse": e.relative_rmse,
            "relative_rmse_converged": e.relative_rmse_converged,
        }));
        eprintln!(
            "held out {}_{}: relative RMSE {:.2} % ({} spp), {:.2} % converged",
            e.camera,
            e.light,
            100.0 * e.relative_rmse,
            ropts.spp,
            100.0 * e.relative_rmse_converged
        );
    }
    let holdout_rmse = mean_of(&hold, |e| e.relative_rmse);
    let holdout_rmse_converged = mean_of(&hold, |e| e.relative_rmse_converged);
    let truth_holdout = if against_truth.is_empty() {
        serde_json::Value::Null
    } else {
        let per: Vec<_> = against_truth
            .iter()
            .map(|e| {
                json!({
                    "camera": e.camera,
                    "light": e.light,
                    "relative_rmse_converged": e.floor_converged,
                    "fit_relative_rmse_to_truth": e.relative_rmse_to_truth,
                })
            })
            .collect();
        let floor = mean_of(&against_truth, |e| e.floor_converged);
        let to_truth = mean_of(&against_truth, |e| e.relative_rmse_to_truth);
        for e in &against_truth {
            eprintln!(
                "held out {}_{}: the fit against the truth {:.2} %, the truth against the photo {:.2} %",
                e.camera,
                e.light,
                100.0 * e.relative_rmse_to_truth,
                100.0 * e.floor_converged
            );
        }
        if let (Some(f), Some(t)) = (floor, to_truth) {
            eprintln!(
                "held out, the truth itself: {:.2} % converged (the photos' noise); the fit against the truth: {:.2} %",
                100.0 * f,
                100.0 * t
            );
        }
        json!({"holdout": per, "holdout_rmse_converged": floor, "fit_rmse_to_truth": to_truth})
    };
    // How closely the fit reproduces its own training photos, per capture.
    let train_obs = training_obs(train_obs)?;
    let training = training::report(
        &bundle,
        &material,
        truth.as_ref(),
        &train_obs,
        args.seed,
        &monitor,
        &report.join("training.svg"),
    )?;
    monitor.clear();
    let last_losses = ck
        .phases
        .last()
        .and_then(|p| p.get("losses"))
        .cloned()
        .unwrap_or(json!([]));
    let iterations: u64 = ck
        .phases
        .iter()
        .filter_map(|p| p.get("iterations").and_then(|v| v.as_u64()))
        .sum();
    let mut record = json!({
        "losses": last_losses,
        "iterations": iterations,
        "holdout_rmse": holdout_rmse,
        "holdout_rmse_converged": holdout_rmse_converged,
        "holdout_spp": ropts.spp,
        "holdout": holdout,
        "phases": ck.phases,
        "loss": LossKind::from(args.loss).name(),
        "resolution": args.resolution,
        "validation_seconds": t0.elapsed().as_secs_f64(),
        "seconds": start_all.elapsed().as_secs_f64(),
        "tool": format!("lamina fit {}", env!("CARGO_PKG_VERSION")),
    });
    if let Some(t) = &truth {
        if t.model == material.model {
            record["truth"] = texture_errors(&material, t);
            print_texture_errors(&record["truth"]);
        }
    }
    if !truth_holdout.is_null() {
        record["truth_holdout"] = truth_holdout;
    }
    record["training"] = training;
    material.fit = record;
    plot_losses(&ck.phases, &report.join("loss.svg"))?;
    let truth_globals = truth
        .as_ref()
        .filter(|t| t.model == ModelKind::Layered)
        .map(|t| &t.globals);
    plot_globals(&ck.phases, truth_globals, &report.join("globals.svg"))?;
    io::write_material_path(&material, &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "wrote {} in {:.1} s (report in {})",
        args.out.display(),
        start_all.elapsed().as_secs_f64(),
        report.display()
    );
    Ok(())
}

/// The mean of `f` over held-out errors (none when there are none: null in JSON).
fn mean_of<E>(errors: &[E], f: fn(&E) -> f64) -> Option<f64> {
    (!errors.is_empty()).then(|| errors.iter().map(f).sum::<f64>() / errors.len() as f64)
}

/// Each texture against a ground truth of the same model and size, inside both masks:
/// its relative RMSE; per channel its relative bias `Σ (fit − truth) / Σ truth`; and its
/// relative RMSE once each channel is divided by `1 + bias` — how much of the error a
/// uniform scale per channel explains (a fit that slid along a valley of the globals, its
/// texture compensating, misses by such a scale: `BENCHMARKS.md`, "The front albedo's
/// error is a scale per channel").
fn texture_errors(m: &Material, t: &Material) -> serde_json::Value {
    if (m.width, m.height) != (t.width, t.height) || m.model != t.model {
        return json!(null);
    }
    let inside = |k: usize| t.mask.data[k] >= 128 && m.mask.data[k] >= 128;
    let (mut out, mut bias, mut scaled) = (
        serde_json::Map::new(),
        serde_json::Map::new(),
        serde_json::Map::new(),
    );
    for name in m.model.texture_names() {
        let (Some(a), Some(b)) = (m.textures.get(*name), t.textures.get(*name)) else {
            continue;
        };
        let e = texture_error(a, b, inside);
        out.insert((*name).to_string(), json!(e.relative_rmse));
        bias.insert((*name).to_string(), json!(e.channel_bias));
        scaled.insert((*name).to_string(), json!(e.relative_rmse_scale_removed));
    }
    let mut g = serde_json::Map::new();
    for (k, v) in &m.globals {
        if let Some(tv) = t.globals.get(k) {
            g.insert(k.clone(), json!({"fit": v, "truth": tv}));
        }
    }
    json!({
        "texture_relative_rmse": out,
        "texture_channel_bias": bias,
        "texture_relative_rmse_scale_removed": scaled,
        "globals": g,
    })
}

/// One texture against the truth's ([`texture_errors`]).
#[derive(Debug)]
struct TextureError {
    relative_rmse: f64,
    channel_bias: [f64; 3],
    relative_rmse_scale_removed: f64,
}

fn texture_error(fit: &RgbImage, truth: &RgbImage, inside: impl Fn(usize) -> bool) -> TextureError {
    let texels = || {
        (0..fit.data.len().min(truth.data.len()))
            .filter(|&k| inside(k))
            .map(|k| (fit.data[k].map(f64::from), truth.data[k].map(f64::from)))
    };
    let (mut diff, mut sum) = ([0.0f64; 3], [0.0f64; 3]);
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in texels() {
        for c in 0..3 {
            diff[c] += x[c] - y[c];
            sum[c] += y[c];
            num += (x[c] - y[c]).powi(2);
            den += y[c] * y[c];
        }
    }
    let channel_bias: [f64; 3] =
        std::array::from_fn(|c| if sum[c] > 0.0 { diff[c] / sum[c] } else { 0.0 });
    let mut num_scaled = 0.0f64;
    for (x, y) in texels() {
        for c in 0..3 {
            num_scaled += (x[c] / (1.0 + channel_bias[c]) - y[c]).powi(2);
        }
    }
    let den = den.max(1e-300);
    TextureError {
        relative_rmse: (num / den).sqrt(),
        channel_bias,
        relative_rmse_scale_removed: (num_scaled / den).sqrt(),
    }
}

/// One line per texture of [`texture_errors`]' record, for the terminal.
fn print_texture_errors(record: &serde_json::Value) {
    let Some(rmse) = record["texture_relative_rmse"].as_object() else {
        return;
    };
    for (name, e) in rmse {
        let pct = |v: &serde_json::Value| 100.0 * v.as_f64().unwrap_or(f64::NAN);
        let bias = &record["texture_channel_bias"][name];
        eprintln!(
            "{name} against the truth: {:.2} %; per channel a bias of {:+.2} / {:+.2} / {:+.2} %, without which {:.2} %",
            pct(e),
            pct(&bias[0]),
            pct(&bias[1]),
            pct(&bias[2]),
            pct(&record["texture_relative_rmse_scale_removed"][name]),
        );
    }
}

/// The layered phase's globals against the step (`globals_path` of its record), one
/// panel each, with the truth's value where a simulated bundle's truth is known: whether
/// they have settled or were still travelling when the phase ended. Nothing is written
/// without a layered record that holds a path.
fn plot_globals(
    phases: &[serde_json::Value],
    truth: Option<&std::collections::BTreeMap<String, f64>>,
    path: &Path,
) -> Result<()> {
    use plotters::prelude::*;
    let Some(rec) = phases
        .iter()
        .rev()
        .find(|p| p.get("phase").and_then(|v| v.as_str()) == Some("layered"))
        .and_then(|p| p.get("globals_path"))
    else {
        return Ok(());
    };
    let from = rec.get("from").and_then(|v| v.as_u64()).unwrap_or(0) as usize;
    let names = ModelKind::Layered.global_names();
    // Every value a number (a JSON null, for one that was not finite, would misalign the
    // steps: no plot then), and at least one step.
    let curves: Vec<(&str, Vec<f64>)> = names
        .iter()
        .filter_map(|n| {
            let v: Vec<f64> = rec
                .get(*n)?
                .as_array()?
                .iter()
                .map(|x| x.as_f64())
                .collect::<Option<_>>()?;
            (v.len() >= 2).then_some((*n, v))
        })
        .collect();
    if curves.len() != names.len() {
        return Ok(());
    }
    let plot_err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plot: {e}");
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (900, 170 * curves.len() as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let areas = root.split_evenly((curves.len(), 1));
        for (area, (name, v)) in areas.iter().zip(&curves) {
            let t = truth.and_then(|t| t.get(*name)).copied();
            let (mut lo, mut hi) = v
                .iter()
                .chain(t.as_ref())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                    (a.min(*x), b.max(*x))
                });
            let pad = 0.08 * (hi - lo).max(1e-3 * hi.abs().max(1e-3));
            (lo, hi) = (lo - pad, hi + pad);
            let last = from + v.len() - 1;
            let caption = match t {
                Some(t) => format!("{name}: {:.3} at the end (truth {t:.3})", v[v.len() - 1]),
                None => format!("{name}: {:.3} at the end", v[v.len() - 1]),
            };
            let mut chart = ChartBuilder::on(area)
                .caption(caption, ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(60)
                .build_cartesian_2d(from..last.max(from + 1), lo..hi)
                .map_err(|e| plot_err(&e))?;
            chart
                .configure_mesh()
                .x_desc("layered step")
                .y_labels(5)
                .draw()
                .map_err(|e| plot_err(&e))?;
            if let Some(t) = t {
                chart
                    .draw_series(LineSeries::new([(from, t), (last, t)], RED.stroke_width(1)))
                    .map_err(|e| plot_err(&e))?;
            }
            chart
                .draw_series(LineSeries::new(
                    v.iter().enumerate().map(|(i, x)| (from + i, *x)),
                    &BLUE,
                ))
                .map_err(|e| plot_err(&e))?;
        }
        root.present().map_err(|e| plot_err(&e))?;
    }
    write_file_atomic(path, svg.as_bytes())?;
    Ok(())
}

/// The loss curve of every phase (log scale), as an SVG.
fn plot_losses(phases: &[serde_json::Value], path: &Path) -> Result<()> {
    use plotters::prelude::*;
    let curves: Vec<(String, Vec<f64>)> = phases
        .iter()
        .filter_map(|p| {
            let name = p.get("phase")?.as_str()?.to_string();
            let l: Vec<f64> = p
                .get("losses")?
                .as_array()?
                .iter()
                .filter_map(|v| v.as_f64())
                .filter(|v| *v > 0.0)
                .collect();
            (!l.is_empty()).then_some((name, l))
        })
        .collect();
    if curves.is_empty() {
        return Ok(());
    }
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (900, 300 * curves.len() as u32)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        let areas = root.split_evenly((curves.len(), 1));
        for (area, (name, l)) in areas.iter().zip(&curves) {
            let lo = l.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = l.iter().cloned().fold(0.0, f64::max);
            let (lo, hi) = (lo * 0.9, hi * 1.1);
            let ticks = super::axis::LogTicks::new(lo, hi);
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{name}: relative loss"), ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(0..l.len().max(2), ticks.coord())
                .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
            chart
                .configure_mesh()
                .x_desc("iteration")
                .y_label_formatter(&|v| ticks.label(*v))
                .draw()
                .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
            chart
                .draw_series(LineSeries::new(
                    l.iter().enumerate().map(|(i, v)| (i, *v)),
                    &BLUE,
                ))
                .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        }
        root.present().map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    }
    write_file_atomic(path, svg.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A texture off by a scale per channel: its error is that scale's, all of it bias,
    /// none left once the scale is removed; texels outside the mask do not count.
    #[test]
    fn a_texture_off_by_a_scale_per_channel_is_all_bias() {
        let mut truth = RgbImage::new(4, 1);
        let mut fit = RgbImage::new(4, 1);
        let scale = [0.9, 1.0, 1.2];
        for k in 0..3 {
            truth.data[k] = [0.2 + 0.1 * k as f32, 0.5, 0.3 - 0.05 * k as f32];
            fit.data[k] = std::array::from_fn(|c| truth.data[k][c] * scale[c] as f32);
        }
        // Outside: wildly off, ignored.
        fit.data[3] = [9.0; 3];
        let e = texture_error(&fit, &truth, |k| k < 3);
        for (b, s) in e.channel_bias.iter().zip(scale) {
            assert!((b - (s - 1.0)).abs() < 1e-6, "{e:?}");
        }
        assert!(e.relative_rmse_scale_removed < 1e-6, "{e:?}");
        assert!(e.relative_rmse > 0.05, "{e:?}");
        // A texel-scale error is no bias: it stays once the (zero) scale is removed.
        let mut noisy = truth.clone();
        noisy.data[0][0] += 0.02;
        noisy.data[1][0] -= 0.02;
        let n = texture_error(&noisy, &truth, |k| k < 3);
        assert!(n.channel_bias[0].abs() < 1e-6, "{n:?}");
        assert!(
            (n.relative_rmse_scale_removed - n.relative_rmse).abs() < 1e-9,
            "{n:?}"
        );
    }

    /// The globals' plot has a panel per global, captioned with its end value and the
    /// truth's, and is not written for a fit without a layered path.
    #[test]
    fn the_globals_plot_shows_each_global_against_the_truth() {
        let state_path = |g: f64| -> Vec<f64> { (0..=10).map(|i| g * i as f64 / 10.0).collect() };
        let mut rec = json!({"from": 0});
        for (q, name) in ModelKind::Layered.global_names().iter().enumerate() {
            rec[*name] = json!(state_path(0.1 * (q + 1) as f64));
        }
        let phases = vec![
            json!({"phase": "basic", "losses": [0.2, 0.1]}),
            json!({"phase": "layered", "losses": vec![0.1; 10], "globals_path": rec}),
        ];
        let truth: std::collections::BTreeMap<String, f64> =
            [("g_front".to_string(), 0.3)].into_iter().collect();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("globals.svg");
        plot_globals(&phases, Some(&truth), &path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(
            svg.contains("g_front: 0.300 at the end (truth 0.300)"),
            "{svg}"
        );
        assert!(svg.contains("ior: 0.500 at the end\n<"), "{svg}");
        for name in ModelKind::Layered.global_names() {
            assert!(svg.contains(&format!("{name}: ")), "no panel for {name}");
        }
        // A basic fit (no layered record) and an older record without a path: no plot.
        let none = dir.path().join("none.svg");
        plot_globals(&phases[..1], None, &none).unwrap();
        plot_globals(&[json!({"phase": "layered", "losses": [0.1]})], None, &none).unwrap();
        // Nor for a path with a value that is not a number: its steps would not line up.
        let mut holed = phases[1].clone();
        holed["globals_path"]["ior"][4] = serde_json::Value::Null;
        plot_globals(&[holed], None, &none).unwrap();
        assert!(!none.exists());
    }

    /// A phase whose loss moves by a few per cent still gets a readable axis: plotters'
    /// own log ticks give such a range no label at all.
    #[test]
    fn a_flat_loss_curve_gets_labelled_ticks() {
        let losses: Vec<f64> = (0..40).map(|i| 0.258 - 0.0001 * i as f64).collect();
        let phases = vec![json!({"phase": "basic", "losses": losses})];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.svg");
        plot_losses(&phases, &path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        for label in ["0.24", "0.26", "0.28"] {
            assert!(
                super::super::axis::svg_has_label(&svg, label),
                "no tick label {label}"
            );
        }
    }
}
