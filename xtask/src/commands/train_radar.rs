//! `cargo xtask train-radar`: the paper's main experiment (train RadarLoc and, with the
//! config's `[baseline]`, the VGG-16/NetVLAD baseline; evaluate them beside Ring key and
//! ScanContext on every evaluation set, with and without rotation).

use std::path::PathBuf;

use radarloc_experiments::train_radar::{train_radar_command, TrainRadarOptions};

/// Arguments of `train-radar`.
#[derive(clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML). Default: `configs/radarloc-synthetic.toml` on the
    /// synthetic data, the paper's values (`configs/radarloc.toml`) with `--data-root`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Dataset root (MulRan sequences, optionally RobotCar traversals); the synthetic
    /// `small` default is generated into data/synthetic-small when absent.
    #[arg(long)]
    data_root: Option<PathBuf>,
    /// Number of RadarLoc's training epochs (overrides the config; with --resume, the new
    /// total). The baseline keeps its own config's epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Resume the run in this folder (its config.toml is used).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Network to train: `radarloc` or `vgg16-netvlad` (the VGG-16/NetVLAD baseline
    /// alone; default config on the synthetic data: configs/vgg16-netvlad-synthetic.toml).
    #[arg(long, value_name = "MODEL")]
    model: Option<String>,
    /// Do not train the config's `[baseline]` model.
    #[arg(long)]
    no_baseline: bool,
    /// Also evaluate the trained model of an earlier run folder on the same sets and
    /// rotations, as extra rows of every table; repeatable.
    #[arg(long, value_name = "RUN_DIR")]
    with_run: Vec<PathBuf>,
    /// Run folder (default runs/<UTC time>; with --seeds, the folder of the seed runs).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Seed of the weights, sampler and augmentation of both models.
    #[arg(long)]
    seed: Option<u64>,
    /// One run per seed (e.g. `--seeds 0,1,2`) in <run-dir>/seed-<s>, and summary.json /
    /// summary.md with the mean and spread of every Recall@1 cell.
    #[arg(long, value_delimiter = ',')]
    seeds: Vec<u64>,
    /// Train and report Recall on the validation stretch only, reading no evaluation set
    /// (for choosing settings).
    #[arg(long)]
    validation_only: bool,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let options = TrainRadarOptions {
        config: args.config,
        data_root: args.data_root,
        epochs: args.epochs,
        resume: args.resume,
        model: args.model,
        no_baseline: args.no_baseline,
        with_runs: args.with_run,
        run_dir: args.run_dir,
        seed: args.seed,
        seeds: args.seeds,
        validation_only: args.validation_only,
        quiet: args.quiet,
    };
    print!("{}", train_radar_command(&options, &super::repo_root())?);
    Ok(())
}
