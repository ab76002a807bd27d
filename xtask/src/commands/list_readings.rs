//! `cargo xtask list-readings`: not built yet (owned by its issue).

/// Arguments of `list-readings`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`cargo xtask list-readings` is not built yet")
}
