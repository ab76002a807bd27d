//! `cargo xtask train-radar` as one call: the command-line options resolved to a config
//! (the shipped synthetic default, `--config`, a resumed run's own, or the paper's), the
//! run(s), and the console summary.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{
    run, run_seeds, summary_console, RadarModelKind, TrainRadarConfig, TrainRadarRequest,
    BASELINE_DIR,
};
use crate::config::{ConfigSource, RADARLOC_SYNTHETIC, VGG_SYNTHETIC};
use crate::error::{ExperimentError, Result};
use crate::report::recall_console_table;

/// The options of `train-radar`.
#[derive(Debug, Clone, Default)]
pub struct TrainRadarOptions {
    /// `--config`.
    pub config: Option<PathBuf>,
    /// `--data-root`.
    pub data_root: Option<PathBuf>,
    /// `--epochs` (RadarLoc's; with `--resume`, the new total).
    pub epochs: Option<usize>,
    /// `--resume`.
    pub resume: Option<PathBuf>,
    /// `--model`.
    pub model: Option<String>,
    /// `--no-baseline`.
    pub no_baseline: bool,
    /// `--with-run` (repeatable).
    pub with_runs: Vec<PathBuf>,
    /// `--run-dir`.
    pub run_dir: Option<PathBuf>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--seeds` (one run per seed and a summary).
    pub seeds: Vec<u64>,
    /// `--validation-only`: train and report the validation Recall, read no evaluation set.
    pub validation_only: bool,
    /// `--quiet`.
    pub quiet: bool,
}

/// The resolved configuration of the options.
pub fn resolve_config(o: &TrainRadarOptions, repo_root: &Path) -> Result<TrainRadarConfig> {
    let model = o.model.as_deref().map(RadarModelKind::parse).transpose()?;
    let shipped = match model {
        Some(RadarModelKind::Vgg16Netvlad) => VGG_SYNTHETIC,
        _ => RADARLOC_SYNTHETIC,
    };
    let source = ConfigSource::choose(
        o.resume.as_deref(),
        o.config.as_deref(),
        o.data_root.is_some(),
        shipped,
    );
    let mut config: TrainRadarConfig = source.load(repo_root)?;
    if let Some(m) = model {
        if o.resume.is_some() && m != config.network {
            return Err(ExperimentError::InvalidConfig {
                experiment: "train-radar",
                message: format!(
                    "--model {} differs from the resumed run's network {}",
                    m.name(),
                    config.network.name()
                ),
            });
        }
        config.network = m;
        if m == RadarModelKind::Vgg16Netvlad {
            config.baseline.vgg16_netvlad = None;
        }
    }
    if o.no_baseline {
        config.baseline.vgg16_netvlad = None;
    }
    if let Some(e) = o.epochs {
        config.train.epochs = e;
    }
    if let Some(s) = o.seed {
        config.train.seed = s;
    }
    if o.quiet {
        config.train.progress = false;
    }
    if !o.seeds.is_empty() && (o.resume.is_some() || o.seed.is_some()) {
        return Err(ExperimentError::InvalidConfig {
            experiment: "train-radar",
            message: "--seeds runs one run per seed in its own folder: it takes neither \
                      --resume (rerun --seeds with the same --run-dir to continue) nor --seed"
                .into(),
        });
    }
    Ok(config)
}

/// Runs `train-radar` as the options say and returns what the command prints.
pub fn train_radar_command(o: &TrainRadarOptions, repo_root: &Path) -> Result<String> {
    let config = resolve_config(o, repo_root)?;
    let req = TrainRadarRequest {
        config,
        data_root: o.data_root.clone(),
        repo_root: repo_root.to_path_buf(),
        run_dir: o.run_dir.clone(),
        resume: o.resume.clone(),
        with_runs: o.with_runs.clone(),
        unseen_root: None,
        validation_only: o.validation_only,
    };
    let mut out = String::new();
    if !o.seeds.is_empty() {
        let s = run_seeds(&req, &o.seeds)?;
        out.push_str(&summary_console(&s));
        let _ = writeln!(out, "runs and summary.md in {}", s.dir.display());
        return Ok(out);
    }
    let report = run(&req)?;
    if let Some(v) = &report.validation {
        out.push_str("validation stretch (training region):\n");
        out.push_str(&recall_console_table(&crate::report::recall_table(
            std::slice::from_ref(v),
        )));
        out.push('\n');
    }
    if !report.recall_at_1.is_empty() {
        out.push_str(&recall_console_table(&report.recall_at_1));
    }
    let _ = writeln!(
        out,
        "run folder {} (data {:.0} s, training {:.0} s, evaluation {:.0} s)",
        report.run_dir.display(),
        report.seconds_data,
        report.seconds_train,
        report.seconds_eval
    );
    if let Some(b) = &report.baseline {
        let _ = writeln!(
            out,
            "VGG-16/NetVLAD baseline {}/{BASELINE_DIR} ({} epochs, training {:.0} s)",
            report.run_dir.display(),
            b.epochs,
            b.seconds_train
        );
    }
    Ok(out)
}
