//! `lamina export MATERIAL --gltf OUT.glb`: a fitted material as a binary glTF 2.0 file —
//! the displaced mesh, its textures and `KHR_materials_diffuse_transmission` — for
//! Blender, three.js or a path tracer. The conversion is lamina-core's
//! (`export::gltf`, whose module doc gives the mapping), the same the browser runs; this
//! command loads, shows progress for the layered model's albedo table, and writes the
//! file atomically.

use super::common::{load_material, progress};
use super::simulate::Model;
use anyhow::{bail, Context, Result};
use lamina_core::bundle::{io, Side};
use lamina_core::export::gltf::{material_to_glb_with_progress, GltfOptions};
use lamina_core::export::pbr::LayeredSettings;
use lamina_core::material::ModelKind;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// The material: a folder or `.laminamat` (or `example:leaf`, `example:paper`).
    pub material: String,
    /// Write a binary glTF 2.0 (`.glb`) here.
    #[arg(long, value_name = "OUT.glb")]
    pub gltf: PathBuf,
    /// At most this many mesh vertices along each side (the textures keep their size).
    #[arg(long, default_value_t = 512)]
    pub max_side: usize,
    /// Whose reflectance and roughness glTF's single base colour and roughness get.
    #[arg(long, value_enum, default_value_t = SideArg::Front)]
    pub side: SideArg,
    /// Layered model: nodes per axis of the diffuse-albedo table (2 to 16).
    #[arg(long, default_value_t = 6)]
    pub table_nodes: usize,
    /// Layered model: Monte Carlo paths per table node.
    #[arg(long, default_value_t = 2048)]
    pub table_samples: u64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model of an `example:` material.
    #[arg(long, value_enum, default_value_t = Model::Layered)]
    pub model: Model,
    /// Texels along y of an `example:` material.
    #[arg(long, default_value_t = 256)]
    pub texture_resolution: usize,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum SideArg {
    Front,
    Back,
}

pub fn run(args: Args) -> Result<()> {
    if args.max_side < 2 {
        bail!("--max-side {}: must be at least 2", args.max_side);
    }
    if !(2..=16).contains(&args.table_nodes) {
        bail!("--table-nodes {}: must be 2 to 16", args.table_nodes);
    }
    if args.table_samples == 0 {
        bail!("--table-samples must be at least 1");
    }
    let material = load_material(
        &args.material,
        args.model.into(),
        args.texture_resolution,
        args.seed,
    )?;
    let opts = GltfOptions {
        max_side: args.max_side,
        side: match args.side {
            SideArg::Front => Side::Front,
            SideArg::Back => Side::Back,
        },
        layered: LayeredSettings {
            nodes: args.table_nodes,
            samples: args.table_samples,
            seed: args.seed,
        },
    };
    let start = Instant::now();
    let bar = (material.model == ModelKind::Layered).then(|| progress(0, "albedo table"));
    let report = |done: usize, total: usize| {
        if let Some(b) = &bar {
            b.set_length(total as u64);
            b.set_position(done as u64);
        }
    };
    let glb = material_to_glb_with_progress(&material, &opts, &report)
        .with_context(|| format!("exporting {} to glTF", args.material))?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    io::native::write_file_atomic(&args.gltf, &glb)
        .with_context(|| format!("writing {}", args.gltf.display()))?;
    eprintln!(
        "wrote {} ({} KiB, {}×{} texels) in {:.1} s",
        args.gltf.display(),
        glb.len().div_ceil(1024),
        material.width,
        material.height,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
