//! Build chores: `cargo xtask <task>`.
//!
//! - `cargo xtask wasm`: build `lamina-core` and `lamina-web` for `wasm32-unknown-unknown`.

use anyhow::{bail, Context, Result};
use std::process::Command;

fn main() -> Result<()> {
    let task = std::env::args().nth(1).unwrap_or_default();
    match task.as_str() {
        "wasm" => wasm(),
        _ => {
            eprintln!("usage: cargo xtask <wasm>");
            bail!("unknown task {task:?}")
        }
    }
}

fn run(cmd: &mut Command) -> Result<()> {
    let status = cmd.status().with_context(|| format!("running {cmd:?}"))?;
    if !status.success() {
        bail!("{cmd:?} failed with {status}");
    }
    Ok(())
}

fn wasm() -> Result<()> {
    run(Command::new("rustup").args(["target", "add", "wasm32-unknown-unknown"]))?;
    run(Command::new("cargo").args([
        "build",
        "-p",
        "lamina-core",
        "-p",
        "lamina-web",
        "--no-default-features",
        "--target",
        "wasm32-unknown-unknown",
        "--release",
    ]))
}
