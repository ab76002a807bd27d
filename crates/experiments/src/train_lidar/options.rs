//! `cargo xtask train-lidar` as one call: options resolved to a config, the run, and the
//! console summary.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{run, TrainLidarConfig, TrainLidarRequest};
use crate::config::{ConfigSource, MINKLOC_SYNTHETIC};
use crate::error::Result;
use crate::report::{recall_console_table, recall_table};

/// The options of `train-lidar`.
#[derive(Debug, Clone, Default)]
pub struct TrainLidarOptions {
    /// `--config`.
    pub config: Option<PathBuf>,
    /// `--data-root`.
    pub data_root: Option<PathBuf>,
    /// `--epochs`.
    pub epochs: Option<usize>,
    /// `--max-train-readings`.
    pub max_train_readings: Option<usize>,
    /// `--resume`.
    pub resume: Option<PathBuf>,
    /// `--run-dir`.
    pub run_dir: Option<PathBuf>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--validation-only`: train and report the validation Recall, read no evaluation set.
    pub validation_only: bool,
    /// `--quiet`.
    pub quiet: bool,
}

/// The resolved configuration of the options.
pub fn resolve_lidar_config(o: &TrainLidarOptions, repo_root: &Path) -> Result<TrainLidarConfig> {
    let source = ConfigSource::choose(
        o.resume.as_deref(),
        o.config.as_deref(),
        o.data_root.is_some(),
        MINKLOC_SYNTHETIC,
    );
    let mut config: TrainLidarConfig = source.load(repo_root)?;
    if let Some(e) = o.epochs {
        config.train.epochs = e;
    }
    if let Some(m) = o.max_train_readings {
        config.max_train_readings = m;
    }
    if let Some(s) = o.seed {
        config.train.seed = s;
    }
    if o.quiet {
        config.train.progress = false;
    }
    Ok(config)
}

/// Runs `train-lidar` as the options say and returns what the command prints.
pub fn train_lidar_command(o: &TrainLidarOptions, repo_root: &Path) -> Result<String> {
    let report = run(&TrainLidarRequest {
        config: resolve_lidar_config(o, repo_root)?,
        data_root: o.data_root.clone(),
        repo_root: repo_root.to_path_buf(),
        run_dir: o.run_dir.clone(),
        resume: o.resume.clone(),
        subsample: Vec::new(),
        unseen_root: None,
        validation_only: o.validation_only,
    })?;
    let mut out = String::new();
    if let Some(v) = &report.validation {
        out.push_str("validation stretch (training region):\n");
        out.push_str(&recall_console_table(&recall_table(std::slice::from_ref(
            v,
        ))));
        out.push('\n');
    }
    out.push_str(&recall_console_table(&report.recall_at_1));
    let t = &report.timings;
    let _ = writeln!(
        out,
        "training {:.2} scans/s; inference {:.1} ms/scan network + {:.1} ms/scan read/quantise ({:.0} voxels/scan)",
        t.train_scans_per_s, t.eval_network_ms_per_scan, t.eval_preprocess_ms_per_scan, t.eval_mean_voxels
    );
    let _ = writeln!(
        out,
        "run folder {} (data {:.0} s, training {:.0} s, evaluation {:.0} s)",
        report.run_dir.display(),
        report.seconds_data,
        report.seconds_train,
        report.seconds_eval
    );
    Ok(out)
}
