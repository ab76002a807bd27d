//! `cargo xtask prepare`: not built yet (owned by its issue).

/// Arguments of `prepare`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`cargo xtask prepare` is not built yet")
}
