//! `cargo xtask train-lidar`: train MinkLoc (the paper's LiDAR branch) through the same
//! generic trainer as RadarLoc and evaluate it on every LiDAR evaluation set.

use std::path::{Path, PathBuf};

use radarloc_experiments::train_lidar::{
    run as run_experiment, TrainLidarConfig, TrainLidarRequest, CONFIG_FILE,
};

/// Config used when neither `--config` nor `--data-root` is given (the synthetic default).
const SYNTHETIC_CONFIG: &str = "configs/minkloc-synthetic.toml";

/// Arguments of `train-lidar`.
#[derive(clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML, overrides of the paper values key by key). Default:
    /// `configs/minkloc-synthetic.toml` on the synthetic data, the paper's values
    /// (`configs/minkloc.toml`) with `--data-root`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Dataset root (MulRan sequences with `Ouster/`); the synthetic `small` default (radar
    /// + LiDAR) is generated into data/synthetic-small-lidar when absent.
    #[arg(long)]
    data_root: Option<PathBuf>,
    /// Number of training epochs (overrides the config; with --resume, the new total).
    #[arg(long)]
    epochs: Option<usize>,
    /// Use at most this many training readings (overrides the config; 0: all).
    #[arg(long)]
    max_train_readings: Option<usize>,
    /// Resume the run in this folder (its config.toml is used).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Run folder (default runs/<UTC time>-lidar).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Seed of the weights, sampler and augmentation (overrides the config).
    #[arg(long)]
    seed: Option<u64>,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let root = repo_root();
    let mut config = match (&args.resume, &args.config, &args.data_root) {
        (Some(dir), _, _) => TrainLidarConfig::from_toml(&dir.join(CONFIG_FILE))?,
        (None, Some(c), _) => TrainLidarConfig::from_toml(c)?,
        (None, None, None) => TrainLidarConfig::from_toml(&root.join(SYNTHETIC_CONFIG))?,
        (None, None, Some(_)) => TrainLidarConfig::default(),
    };
    if let Some(e) = args.epochs {
        config.train.epochs = e;
    }
    if let Some(m) = args.max_train_readings {
        config.max_train_readings = m;
    }
    if let Some(s) = args.seed {
        config.train.seed = s;
    }
    if args.quiet {
        config.train.progress = false;
    }
    let report = run_experiment(&TrainLidarRequest {
        config,
        data_root: args.data_root,
        repo_root: root,
        run_dir: args.run_dir,
        resume: args.resume,
        subsample: Vec::new(),
    })?;
    println!(
        "{:<24} {:<28} {:>10} {:>10}",
        "set", "method", "R@1 5 m", "R@1 10 m"
    );
    let fmt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.3}"));
    for r in &report.recall_at_1 {
        let label = match r.rotation.label() {
            "" => r.method.clone(),
            l => format!("{} ({l})", r.method),
        };
        println!(
            "{:<24} {:<28} {:>10} {:>10}",
            r.set,
            label,
            fmt(r.at_5m),
            fmt(r.at_10m)
        );
    }
    let t = &report.timings;
    println!(
        "training {:.2} scans/s; inference {:.1} ms/scan network + {:.1} ms/scan read/quantise ({:.0} voxels/scan)",
        t.train_scans_per_s,
        t.eval_network_ms_per_scan,
        t.eval_preprocess_ms_per_scan,
        t.eval_mean_voxels
    );
    println!(
        "run folder {} (data {:.0} s, training {:.0} s, evaluation {:.0} s)",
        report.run_dir.display(),
        report.seconds_data,
        report.seconds_train,
        report.seconds_eval
    );
    Ok(())
}
