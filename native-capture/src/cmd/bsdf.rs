//! `lamina bsdf --query FILE.json` (cli.md).

use anyhow::Result;

#[derive(clap::Args)]
pub struct Args {
    /// Query file (JSON, cli.md's format), or `-` for stdin.
    #[arg(long)]
    pub query: String,
}

pub fn run(args: Args) -> Result<()> {
    anyhow::bail!("{}: the BSDF models are not built yet", args.query)
}
