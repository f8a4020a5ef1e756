//! `lamina`, the native tool: capture, process, simulate, fit, render, validate, bsdf.
//!
//! Every sub-command prints one clear error line and exits non-zero on bad input, never a
//! panic trace (`cli.md`). Machine-readable output goes to stdout or files; progress to
//! stderr.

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
    /// Check a bundle or material against bundle.md, printing every problem (cli.md).
    Validate(cmd::validate::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bsdf(a) => cmd::bsdf::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Validate(a) => cmd::validate::run(a),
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
