//! `cargo xtask compare-radar-lidar`: the paper's radar-vs-LiDAR experiment (Table 3):
//! RadarLoc and MinkLoc trained (or loaded) on the same traversals, evaluated on the same
//! sequences, plus MinkLoc on LiDAR sets subsampled to the radar sets' sizes.

use std::path::{Path, PathBuf};

use radarloc_experiments::compare::{
    run as run_experiment, table3_markdown, CompareConfig, CompareRequest,
};

/// Config of the default run (synthetic `small` world, scaled to about an hour on 2 cores).
const SYNTHETIC_CONFIG: &str = "configs/compare-synthetic.toml";
/// Config of `--paper` (both models with the paper's settings).
const PAPER_CONFIG: &str = "configs/compare.toml";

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
    /// Run folder (default runs/<UTC time>-compare).
    #[arg(long)]
    run_dir: Option<PathBuf>,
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
    let mut config = match (&args.config, args.paper, &args.data_root) {
        (Some(c), _, _) => CompareConfig::from_toml(c)?,
        (None, true, _) => CompareConfig::from_toml(&root.join(PAPER_CONFIG))?,
        (None, false, None) => CompareConfig::from_toml(&root.join(SYNTHETIC_CONFIG))?,
        // Real data without --paper: the paper's settings as well (the scaled-down config
        // is for the synthetic world).
        (None, false, Some(_)) => CompareConfig::default(),
    };
    if let Some(e) = args.radar_epochs {
        config.radar.train.epochs = e;
    }
    if let Some(e) = args.lidar_epochs {
        config.lidar.train.epochs = e;
    }
    if args.quiet {
        config.radar.train.progress = false;
        config.lidar.train.progress = false;
    }
    let report = run_experiment(&CompareRequest {
        config,
        data_root: args.data_root,
        repo_root: root,
        run_dir: args.run_dir,
        radar_weights: args.radar_weights,
        lidar_weights: args.lidar_weights,
    })?;
    println!("Recall@1 (Table 3 layout; Ring key on radar for reference)\n");
    println!("{}", table3_markdown(&report.table));
    for e in &report.table {
        println!(
            "{:<12} {:<22} {:>6} map {:>6} queries",
            e.set, e.method, e.map_scans, e.query_scans
        );
    }
    let t = &report.lidar_timings;
    println!(
        "LiDAR: training {:.2} scans/s; inference {:.1} ms/scan network + {:.1} ms/scan read/quantise",
        t.train_scans_per_s, t.eval_network_ms_per_scan, t.eval_preprocess_ms_per_scan
    );
    println!(
        "run folder {} (wall time {:.0} s: data {:.0} s, radar training {:.0} s, LiDAR training {:.0} s)",
        report.run_dir.display(),
        report.seconds_total,
        report.seconds_data,
        report.radar.seconds_train,
        report.lidar.seconds_train
    );
    Ok(())
}
