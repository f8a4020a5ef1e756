//! What several sub-commands share: resolving a material or a rig argument, progress.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use lamina_core::bundle::{io, Manifest};
use lamina_core::bundle::{CameraSpec, LightSpec};
use lamina_core::examples;
use lamina_core::material::{Material, ModelKind};
use lamina_core::render::{CameraImages, RenderOptions, Scene};
use lamina_core::rig::{self, RigSource};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

/// A material argument: `example:leaf` / `example:paper` (made procedurally with `model`,
/// `texture_resolution` texels along y and `seed`), or a material folder / `.laminamat`.
pub fn load_material(
    arg: &str,
    model: ModelKind,
    texture_resolution: usize,
    seed: u64,
) -> Result<Material> {
    if examples::is_example(arg) {
        return examples::make(arg, model, texture_resolution, seed)
            .with_context(|| format!("material {arg}"));
    }
    io::read_material_path(Path::new(arg)).with_context(|| format!("material {arg}"))
}

/// A rig argument: a built-in name (`paper`), a manifest JSON file, or a bundle.
pub fn load_rig(arg: &str) -> Result<Manifest> {
    if rig::BUILTIN_RIGS.contains(&arg) {
        return rig::load_rig(RigSource::Builtin(arg)).with_context(|| format!("rig {arg}"));
    }
    let path = Path::new(arg);
    if path.is_file() && path.extension().is_some_and(|e| e == "json") {
        let bytes = std::fs::read(path).with_context(|| format!("reading rig {arg}"))?;
        return rig::load_rig(RigSource::Json {
            bytes: &bytes,
            name: arg,
        })
        .map_err(Into::into);
    }
    let bundle = io::read_bundle_path(path).with_context(|| format!("rig {arg}"))?;
    let bytes = serde_json::to_vec(&bundle.manifest)?;
    rig::load_rig(RigSource::Json {
        bytes: &bytes,
        name: arg,
    })
    .map_err(Into::into)
}

/// A progress bar on stderr with a message, position/length and time left.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template(
        "{msg:>12} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar.set_message(what.to_string());
    bar
}

/// Parse `WxH`.
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("--resolution {s:?}: expected WxH, e.g. 612x512"))?;
    let parse = |v: &str| -> Result<u32> {
        let n: u32 = v
            .trim()
            .parse()
            .with_context(|| format!("--resolution {s:?}: {v:?} is not a size"))?;
        anyhow::ensure!(
            (1..=16384).contains(&n),
            "--resolution {s:?}: sizes must be 1..16384"
        );
        Ok(n)
    };
    Ok((parse(w)?, parse(h)?))
}

/// Render one camera under `lights` on a worker thread while `bar` shows finished rows
/// (offset by `rows_before`, for renders of several cameras under one bar).
pub fn render_with_progress(
    scene: &Scene<'_>,
    camera: &CameraSpec,
    lights: &[&LightSpec],
    opts: &RenderOptions,
    bar: &ProgressBar,
    rows_before: u64,
) -> Result<CameraImages> {
    let rows = AtomicUsize::new(0);
    let cancel = AtomicBool::new(false);
    let out = std::thread::scope(|s| {
        let job = s.spawn(|| scene.render_camera(camera, lights, opts, &rows, &cancel));
        while !job.is_finished() {
            bar.set_position(rows_before + rows.load(Ordering::Relaxed) as u64);
            std::thread::sleep(Duration::from_millis(100));
        }
        job.join()
    });
    match out {
        Ok(r) => Ok(r?),
        Err(_) => anyhow::bail!("the renderer stopped unexpectedly"),
    }
}
