//! `cargo xtask compare-radar-lidar`: the paper's radar-vs-LiDAR experiment (Table 3):
//! RadarLoc and MinkLoc trained (or loaded) on the same traversals, evaluated on the same
//! sequences, plus MinkLoc on LiDAR sets subsampled to the radar sets' sizes.

use std::path::PathBuf;

use radarloc_experiments::compare::{compare_command, CompareOptions};

/// Arguments of `compare-radar-lidar`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (MulRan sequences with polar/ and Ouster/); default: the synthetic
    /// world (radar + LiDAR of Sejong, KAIST, Riverside), generated when absent.
    #[arg(long)]
    data_root: Option<PathBuf>,
    /// Use the paper's settings (configs/compare.toml: full epochs and batches; the
    /// synthetic world at paper scale without --data-root).
    #[arg(long)]
    paper: bool,
    /// Configuration file instead (overrides of the paper values, key by key).
    #[arg(long, conflicts_with = "paper")]
    config: Option<PathBuf>,
    /// Evaluate this train-radar run (folder or checkpoint.safetensors) instead of training.
    #[arg(long)]
    radar_weights: Option<PathBuf>,
    /// Evaluate this train-lidar run (folder or checkpoint.safetensors) instead of training.
    #[arg(long)]
    lidar_weights: Option<PathBuf>,
    /// Radar training epochs (overrides the config).
    #[arg(long)]
    radar_epochs: Option<usize>,
    /// LiDAR training epochs (overrides the config).
    #[arg(long)]
    lidar_epochs: Option<usize>,
    /// Run folder (default runs/<UTC time>-compare; with --seeds
    /// runs/<UTC time>-compare-seeds). Run again into the same folder, an interrupted
    /// comparison resumes its runs.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Seed of the weights, sampler and augmentation of both models.
    #[arg(long)]
    seed: Option<u64>,
    /// One comparison per seed (e.g. `--seeds 0,1,2`) in <run-dir>/seed-<s>, and
    /// summary.json / summary.md with the mean and spread of every Recall@1 cell.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["seed", "radar_weights", "lidar_weights"])]
    seeds: Vec<u64>,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let options = CompareOptions {
        data_root: args.data_root,
        paper: args.paper,
        config: args.config,
        radar_weights: args.radar_weights,
        lidar_weights: args.lidar_weights,
        radar_epochs: args.radar_epochs,
        lidar_epochs: args.lidar_epochs,
        run_dir: args.run_dir,
        seed: args.seed,
        seeds: args.seeds,
        quiet: args.quiet,
    };
    print!("{}", compare_command(&options, &super::repo_root())?);
    Ok(())
}
