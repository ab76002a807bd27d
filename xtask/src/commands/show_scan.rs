//! `cargo xtask show-scan`: not built yet (owned by its issue).

/// Arguments of `show-scan`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`cargo xtask show-scan` is not built yet")
}
