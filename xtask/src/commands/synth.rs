//! `cargo xtask synth`: not built yet (owned by its issue).

/// Arguments of `synth`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`cargo xtask synth` is not built yet")
}
