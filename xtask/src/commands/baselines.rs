//! `cargo xtask baselines`: not built yet (owned by its issue).

/// Arguments of `baselines`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`cargo xtask baselines` is not built yet")
}
