//! `cargo xtask train-radar`: the paper's main experiment. Not built yet: the radar
//! network, metric-learning and trainer issues fill it in.

use std::path::PathBuf;

/// Arguments of `train-radar`.
#[derive(clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML); paper defaults when absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Dataset root; the synthetic `small` default is generated when absent.
    #[arg(long)]
    data_root: Option<PathBuf>,
    /// Number of training epochs (overrides the config).
    #[arg(long)]
    epochs: Option<usize>,
    /// Resume the run in this folder.
    #[arg(long)]
    resume: Option<PathBuf>,
}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!(
        "`cargo xtask train-radar` is not built yet: the radar network (issue 5) and the \
         trainer (issue 6) have not landed. Available now: synth, prepare, list-readings, \
         show-scan, baselines (see `cargo xtask --help`)."
    )
}
