//! `lamina`, the native tool: capture, process, simulate, fit, render, validate, bsdf.
//!
//! Every sub-command prints one clear error line and exits non-zero on bad input, never a
//! panic trace (`cli.md`). Machine-readable output goes to stdout or files; progress to
//! stderr.

mod capture;
mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "lamina",
    version,
    about = "Relightable materials of thin translucent objects"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate a model's BSDF for a batch of direction pairs (cli.md).
    Bsdf(cmd::bsdf::Args),
    /// Benchmarks (`lamina bench bsdf`): figures for BENCHMARKS.md.
    Bench(cmd::bench::Args),
    /// Render a synthetic capture of a known material with a rig into a bundle (cli.md).
    Simulate(cmd::simulate::Args),
    /// Fit a material to a bundle: geometry, basic model, albedo mapping, layered model (cli.md).
    Fit(cmd::fit::Args),
    /// Render what a bundle's camera sees under one light with a material (cli.md).
    Render(cmd::render::Args),
    /// Check a bundle or material against bundle.md, printing every problem (cli.md).
    Validate(cmd::validate::Args),
    /// Drive the rig: every light in turn, an HDR exposure series per camera → bundle.
    Capture(cmd::capture::Args),
    /// Raw exposure series (capture folder or bundle raw/) → the bundle's HDR images.
    Process(cmd::process::Args),
    /// Colour, radiance-scale and geometry calibration of the rig file.
    Calibrate(cmd::calibrate::Args),
    /// Foreground masks from a back-lit capture, as editable PNGs.
    Mask(cmd::mask::Args),
    /// A material as a binary glTF 2.0 (`--gltf OUT.glb`): mesh, textures, diffuse transmission.
    Export(cmd::export::Args),
    /// Per capture, how strongly each fitted parameter responds to its pixels' noise, under each loss.
    Sensitivity(cmd::sensitivity::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bsdf(a) => cmd::bsdf::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Fit(a) => cmd::fit::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::Validate(a) => cmd::validate::run(a),
        Command::Capture(a) => cmd::capture::run(a),
        Command::Process(a) => cmd::process::run(a),
        Command::Calibrate(a) => cmd::calibrate::run(a),
        Command::Mask(a) => cmd::mask::run(a),
        Command::Export(a) => cmd::export::run(a),
        Command::Sensitivity(a) => cmd::sensitivity::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the error and its causes.
            let msg: Vec<String> = e.chain().map(|c| c.to_string()).collect();
            eprintln!("lamina: error: {}", msg.join(": "));
            ExitCode::FAILURE
        }
    }
}
