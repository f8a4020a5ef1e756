//! `lamina validate BUNDLE|MATERIAL` (cli.md): checks a capture bundle or a fitted
//! material against `bundle.md` and prints every problem it finds, one line each, on
//! stdout; exits non-zero if there is any, else prints `ok: <summary>`.
//!
//! The argument is a folder, a `.lamina` / `.laminamat` zip, or a bare rig manifest; the
//! kind is told by extension, else by the file at its root (`manifest.json` or
//! `material.json`). The checks are lamina-core's own (`bundle::io::check_*`), the very
//! ones every reader runs.

use anyhow::{bail, Result};
use lamina_core::bundle::io::{self, Artifact};
use lamina_core::bundle::Bundle;
use lamina_core::material::Material;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// A bundle (folder or .lamina) or a material (folder or .laminamat).
    pub path: PathBuf,
}

/// One line describing a valid bundle.
pub fn bundle_summary(b: &Bundle) -> String {
    let m = &b.manifest;
    let holdout = m.captures.iter().filter(|c| c.holdout).count();
    let sizes: Vec<String> = m
        .cameras
        .iter()
        .map(|c| format!("{} {}×{}", c.id, c.width, c.height))
        .collect();
    format!(
        "bundle v{}: {} camera(s) [{}], {} light(s), {} capture(s) ({} holdout), {} mask(s), {} raw file(s)",
        m.version,
        m.cameras.len(),
        sizes.join(", "),
        m.lights.len(),
        m.captures.len(),
        holdout,
        b.masks.len(),
        b.raw.len()
    )
}

/// One line describing a valid material.
pub fn material_summary(m: &Material) -> String {
    let model = match m.model {
        lamina_core::material::ModelKind::Basic => "basic",
        lamina_core::material::ModelKind::Layered => "layered",
    };
    let names: Vec<&str> = m.textures.keys().map(String::as_str).collect();
    format!(
        "material ({model}): {}×{} texels, textures [{}], {} global(s)",
        m.width,
        m.height,
        names.join(", "),
        m.globals.len()
    )
}

pub fn run(args: Args) -> Result<()> {
    let path = &args.path;
    let kind = match io::detect_path(path) {
        Ok(k) => k,
        Err(e) => {
            println!("{e}");
            bail!("{}: not a bundle or material", path.display());
        }
    };
    let (summary, problems) = match kind {
        Artifact::Bundle => match io::check_bundle_path(path) {
            Ok(b) => (bundle_summary(&b), Vec::new()),
            Err(p) => (String::new(), p),
        },
        Artifact::Material => match io::check_material_path(path) {
            Ok(m) => (material_summary(&m), Vec::new()),
            Err(p) => (String::new(), p),
        },
    };
    if problems.is_empty() {
        println!("ok: {}: {summary}", path.display());
        return Ok(());
    }
    for p in &problems {
        println!("{}: {p}", path.display());
    }
    let what = match kind {
        Artifact::Bundle => "bundle",
        Artifact::Material => "material",
    };
    bail!(
        "{}: invalid {what}: {} problem(s)",
        path.display(),
        problems.len()
    )
}
