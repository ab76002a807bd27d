//! `cargo xtask train-lidar`: train MinkLoc (the paper's LiDAR branch) through the same
//! generic trainer as RadarLoc and evaluate it on every LiDAR evaluation set.

use std::path::PathBuf;

use radarloc_experiments::train_lidar::{train_lidar_command, TrainLidarOptions};

/// Arguments of `train-lidar`.
#[derive(clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML, overrides of the paper's LiDAR defaults). Default:
    /// `configs/minkloc-synthetic.toml` on the synthetic data, the paper's values with
    /// `--data-root`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Dataset root (MulRan sequences with `Ouster/`); the synthetic `small` default with
    /// LiDAR is generated into data/synthetic-small-lidar when absent.
    #[arg(long)]
    data_root: Option<PathBuf>,
    /// Number of training epochs (overrides the config; with --resume, the new total).
    #[arg(long)]
    epochs: Option<usize>,
    /// Use at most this many training scans (0: all).
    #[arg(long)]
    max_train_readings: Option<usize>,
    /// Resume the run in this folder (its config.toml is used).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Run folder (default runs/<UTC time>-lidar).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Seed of the weights, sampler and augmentation.
    #[arg(long)]
    seed: Option<u64>,
    /// Train and report Recall on the validation stretch only, reading no evaluation set
    /// (for choosing settings).
    #[arg(long)]
    validation_only: bool,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let options = TrainLidarOptions {
        config: args.config,
        data_root: args.data_root,
        epochs: args.epochs,
        max_train_readings: args.max_train_readings,
        resume: args.resume,
        run_dir: args.run_dir,
        seed: args.seed,
        validation_only: args.validation_only,
        quiet: args.quiet,
    };
    print!("{}", train_lidar_command(&options, &super::repo_root())?);
    Ok(())
}
