//! `cargo xtask embed-radar`: not built yet (issue 5, radar network).

/// Arguments of `embed-radar`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`cargo xtask embed-radar` is not built yet")
}
