//! `train-lidar`: the LiDAR branch of the paper. Train MinkLoc on the Sejong training split
//! (outside the test regions) through the same generic trainer as RadarLoc, less a
//! validation stretch held out with a spatial gap ([`crate::splits::split_validation`]);
//! report Recall on the validation stretch; then evaluate it on every LiDAR evaluation set,
//! with and without randomly rotated queries (and, with `[eval] half_turn_map`, with
//! half-turned map scans); optionally also on evaluation sets subsampled to given sizes (the
//! radar sets' sizes, for `compare-radar-lidar`).
//!
//! With no data root the synthetic default (`small`, radar + LiDAR, MulRan presets) is
//! generated into `<repo>/data/synthetic-small-lidar` if absent, and prepared; with
//! `[synthetic] unseen_seed` the unseen world is evaluated too, as sets named
//! `<set> (unseen)`. A run folder holds:
//!
//! ```text
//! runs/<UTC time>/config.toml              the resolved configuration
//! runs/<UTC time>/metrics.jsonl            one EpochRecord per line
//! runs/<UTC time>/checkpoint.safetensors   weights + Adam moments + sampler/RNG state (atomic)
//! runs/<UTC time>/weights.safetensors      weights only (MinkLoc3Dv2 state-dict names)
//! runs/<UTC time>/report.json              validation + every set's EvaluationReport + timings
//! runs/<UTC time>/report.md                Recall@1 table + per-set Recall@N tables
//! runs/<UTC time>/recall_<set>_<r>m.png    Recall@N plots
//! ```
//!
//! A config file overrides the paper defaults key by key ([`crate::config::overlay_toml`]):
//! a partial `[train]` section keeps the LiDAR values of every key it does not name.

mod clouds;
mod config;
mod encoder;
mod evaluate;
mod options;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use radarloc_datasets::{list_sequences, DatasetKind, EvaluationSet, Sensor, TrainingTuples};
use radarloc_metric::TrainSet;
use radarloc_retrieval::EvaluationReport;

pub use clouds::{load_voxels, read_cloud, LidarClouds};
pub use config::{lidar_trainer_defaults, LidarEvalConfig, LidarSyntheticConfig, TrainLidarConfig};
pub use encoder::{LidarEncoder, LidarTimings};
pub use evaluate::{
    even_subsample, half_turn_rankings, view_rankings, SubsampleSpec, METHOD, METHOD_HALF_TURN,
    METHOD_HALF_TURN_SUBSAMPLED, METHOD_SUBSAMPLED,
};
pub use options::{resolve_lidar_config, train_lidar_command, TrainLidarOptions};

use crate::config::write_toml;
use crate::error::{ExperimentError, Result};
use crate::prepare::{load_eval_sets, prepare, prepared_dir, train_tuples_path};
use crate::report::{recall_markdown_table, recall_table, write_report_files, Recall1};
use crate::run_dir::{choose_run_dir, open_run_dir, read_checkpoint, train_in_run};
pub use crate::run_dir::{
    file_stem, load_checkpoint, utc_stamp, CHECKPOINT_FILE, CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE,
};
use crate::splits::{
    check_disjoint, place_tuples, split_validation, thin, validation_set, Split, SplitSummary,
};
use crate::synth::ensure_synthetic;
pub(crate) use encoder::{descriptors, SpeedAcc};

/// What `train-lidar` is asked to do.
#[derive(Debug, Clone)]
pub struct TrainLidarRequest {
    /// The configuration (for a resumed run: the run's own `config.toml`).
    pub config: TrainLidarConfig,
    /// Dataset root (MulRan layout with `Ouster/`); `None`: the synthetic default.
    pub data_root: Option<PathBuf>,
    /// Repository root (synthetic data folder and `runs/`).
    pub repo_root: PathBuf,
    /// Run folder to create (default `runs/<UTC time>-lidar`).
    pub run_dir: Option<PathBuf>,
    /// Resume the run in this folder.
    pub resume: Option<PathBuf>,
    /// Also evaluate on these sets subsampled (evenly along each traversal) to these sizes.
    pub subsample: Vec<SubsampleSpec>,
    /// A data root evaluated as the unseen column group after training (`None`: the
    /// synthetic default's `[synthetic] unseen_seed` world when no data root is given).
    pub unseen_root: Option<PathBuf>,
    /// Stop after the validation Recall: no evaluation set is read (for choosing settings).
    pub validation_only: bool,
}

/// What a run did (also `report.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainLidarReport {
    /// Run folder.
    pub run_dir: PathBuf,
    /// Data root used.
    pub data_root: PathBuf,
    /// Training readings.
    pub train_readings: usize,
    /// Validation readings.
    pub val_readings: usize,
    /// The split of the training traversals.
    #[serde(default)]
    pub split: SplitSummary,
    /// Epochs completed.
    pub epochs: usize,
    /// Final training loss.
    pub final_train_loss: Option<f64>,
    /// Final active-triplet fraction.
    pub final_active_fraction: Option<f64>,
    /// Seconds of data generation + preparation.
    pub seconds_data: f64,
    /// Seconds of training (this call).
    pub seconds_train: f64,
    /// Seconds of evaluation.
    pub seconds_eval: f64,
    /// Speed figures.
    pub timings: LidarTimings,
    /// MinkLoc on the validation stretch (none without one).
    #[serde(default)]
    pub validation: Option<EvaluationReport>,
    /// Recall@1 table.
    pub recall_at_1: Vec<Recall1>,
    /// Every set's full report (the subsampled ones named `<set> (subsampled)`).
    pub sets: Vec<EvaluationReport>,
}

/// Runs the experiment.
pub fn run(req: &TrainLidarRequest) -> Result<TrainLidarReport> {
    let cfg = &req.config;
    cfg.validate()?;
    let started = Instant::now();
    let run_dir = choose_run_dir(
        req.resume.as_deref(),
        req.run_dir.as_deref(),
        &req.repo_root,
        "-lidar",
    );
    open_run_dir(&run_dir, req.resume.is_some(), "run")?;
    write_toml(&run_dir.join(CONFIG_FILE), cfg)?;
    let resume = match &req.resume {
        Some(dir) => Some(read_checkpoint(dir)?),
        None => None,
    };
    log::info!("train-lidar: run folder {}", run_dir.display());

    let data_root = prepare_lidar_data(req.data_root.as_deref(), &req.repo_root, cfg)?;
    let mut seconds_data = started.elapsed().as_secs_f64();
    let split = lidar_training_split(&data_root, cfg)?;
    let train_readings = thin(&split.train, cfg.max_train_readings);
    let train_place = place_tuples(&train_readings, cfg.prepare.tuples)?;
    let val_place = place_tuples(&split.val, cfg.prepare.tuples)?;
    log::info!(
        "train-lidar: {} training readings, {} validation readings, {} in the gap",
        train_readings.len(),
        split.val.len(),
        split.gap
    );
    let train_source = LidarClouds::new(&train_readings, cfg);
    let val_source = LidarClouds::new(&split.val, cfg);

    let encoder = LidarEncoder::new(&cfg.model, cfg.train.seed)?;
    let t0 = Instant::now();
    let (outcome, epochs) = train_in_run(
        &encoder,
        TrainSet {
            source: &train_source,
            tuples: &train_place,
        },
        TrainSet {
            source: &val_source,
            tuples: &val_place,
        },
        &cfg.train,
        &run_dir,
        resume.as_ref(),
    )?;
    let seconds_train = t0.elapsed().as_secs_f64();
    let (train_elems, train_secs) = outcome.records.iter().fold((0usize, 0f64), |(n, s), r| {
        (n + r.train.elements, s + r.train.seconds)
    });

    let t1 = Instant::now();
    let mut speed = SpeedAcc::default();
    let validation = match validation_set(&split.val, cfg.prepare.eval)? {
        Some(set) => evaluate::evaluate_set(&encoder, &set, None, cfg, &mut speed)?
            .into_iter()
            .next(),
        None => None,
    };
    // The final evaluation: the evaluation sets are read here for the first time.
    let mut seconds_eval = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let unseen_root = match (&req.unseen_root, &req.data_root) {
        _ if req.validation_only => None,
        (Some(r), _) => Some(r.clone()),
        (None, None) => unseen_lidar_world(cfg, &req.repo_root)?,
        (None, Some(_)) => None,
    };
    let mut sets = if req.validation_only {
        Vec::new()
    } else {
        load_lidar_sets(&data_root, cfg)?
    };
    if let Some(root) = &unseen_root {
        sets.extend(unseen_lidar_sets(root, cfg)?);
    }
    seconds_data += t2.elapsed().as_secs_f64();
    let t3 = Instant::now();
    check_disjoint(&split.train, &split.val, &sets)?;
    let mut reports = Vec::new();
    for set in &sets {
        let spec = req
            .subsample
            .iter()
            .find(|s| s.set.eq_ignore_ascii_case(&set.name));
        reports.extend(evaluate::evaluate_set(
            &encoder, set, spec, cfg, &mut speed,
        )?);
    }
    seconds_eval += t3.elapsed().as_secs_f64();

    let last = outcome.records.last();
    let report = TrainLidarReport {
        run_dir: run_dir.clone(),
        data_root,
        train_readings: train_readings.len(),
        val_readings: split.val.len(),
        split: SplitSummary {
            train: train_readings.len(),
            val: split.val.len(),
            val_queries: validation
                .as_ref()
                .and_then(EvaluationReport::num_evaluated)
                .unwrap_or(0),
            gap: split.gap,
        },
        epochs,
        final_train_loss: last.map(|r| r.train.loss),
        final_active_fraction: last.map(|r| r.train.active_fraction),
        seconds_data,
        seconds_train,
        seconds_eval,
        timings: speed.finish(if train_secs > 0.0 {
            train_elems as f64 / train_secs
        } else {
            0.0
        }),
        validation,
        recall_at_1: recall_table(&reports),
        sets: reports,
    };
    write_reports(&run_dir, &report, cfg)?;
    Ok(report)
}

/// MinkLoc on one evaluation set (no subsampling), as a run's evaluation does it.
pub(crate) fn evaluate_lidar_set(
    encoder: &LidarEncoder,
    set: &EvaluationSet,
    cfg: &TrainLidarConfig,
    speed: &mut SpeedAcc,
) -> Result<Vec<EvaluationReport>> {
    evaluate::evaluate_set(encoder, set, None, cfg, speed)
}

/// The LiDAR training split of a prepared root ([`TrainLidarConfig::validation`]).
pub fn lidar_training_split(root: &Path, cfg: &TrainLidarConfig) -> Result<Split> {
    let path = train_tuples_path(root, DatasetKind::Mulran, Sensor::Lidar);
    let tuples = TrainingTuples::load(&path, &cfg.prepare.tuples)?;
    Ok(split_validation(&tuples.readings, &cfg.validation))
}

/// Generates (synthetic default) and prepares the LiDAR data; returns the data root.
pub fn prepare_lidar_data(
    data_root: Option<&Path>,
    repo_root: &Path,
    cfg: &TrainLidarConfig,
) -> Result<PathBuf> {
    let root = match data_root {
        Some(r) => r.to_path_buf(),
        None => {
            let dir = repo_root.join(&cfg.synthetic.folder);
            ensure_synthetic(&cfg.synthetic.synth_config()?, &dir)?;
            dir
        }
    };
    prepare_lidar_root(&root, cfg)?;
    let tuples = train_tuples_path(&root, DatasetKind::Mulran, Sensor::Lidar);
    if !tuples.is_file() {
        return Err(ExperimentError::no_data(
            &tuples,
            "not written: no MulRan sequence with test regions (Sejong) has LiDAR readings \
             outside them (is there an Ouster/ folder?)",
        ));
    }
    Ok(root)
}

fn prepare_lidar_root(root: &Path, cfg: &TrainLidarConfig) -> Result<()> {
    if list_sequences(root, DatasetKind::Mulran).is_err() {
        return Err(ExperimentError::no_data(
            root,
            "no MulRan sequence: train-lidar trains on the Sejong training split",
        ));
    }
    let summary = prepare(
        root,
        DatasetKind::Mulran,
        &cfg.prepare,
        Some(&[Sensor::Lidar]),
    )?;
    for note in &summary.notes {
        log::info!("prepare mulran: {note}");
    }
    Ok(())
}

/// The prepared LiDAR evaluation sets of a data root (none: empty).
pub fn load_lidar_sets(root: &Path, cfg: &TrainLidarConfig) -> Result<Vec<EvaluationSet>> {
    if !prepared_dir(root, DatasetKind::Mulran, Sensor::Lidar).is_dir() {
        return Ok(Vec::new());
    }
    match load_eval_sets(root, DatasetKind::Mulran, Sensor::Lidar, &cfg.prepare.eval) {
        Ok(s) => Ok(s),
        Err(ExperimentError::NoData { .. }) => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

/// The unseen world of the synthetic default (`[synthetic] unseen_seed`), generated into
/// `[synthetic] unseen_folder` if absent (`None` without an unseen seed).
pub fn unseen_lidar_world(cfg: &TrainLidarConfig, repo_root: &Path) -> Result<Option<PathBuf>> {
    let Some(seed) = cfg.synthetic.unseen_seed else {
        return Ok(None);
    };
    let dir = repo_root.join(&cfg.synthetic.unseen_folder);
    ensure_synthetic(&cfg.synthetic.synth_config_of(seed, true)?, &dir)?;
    Ok(Some(dir))
}

/// The LiDAR evaluation sets of an unseen world's root, prepared if needed, named
/// `<set> (unseen)`.
pub fn unseen_lidar_sets(root: &Path, cfg: &TrainLidarConfig) -> Result<Vec<EvaluationSet>> {
    prepare_lidar_root(root, cfg)?;
    Ok(load_lidar_sets(root, cfg)?
        .into_iter()
        .map(|mut s| {
            s.name = format!("{} (unseen)", s.name);
            s
        })
        .collect())
}

fn write_reports(dir: &Path, report: &TrainLidarReport, cfg: &TrainLidarConfig) -> Result<()> {
    let mut md = String::from("# train-lidar\n\n");
    md.push_str(&format!(
        "Data: `{}`; {} training readings, {} validation readings ({} in the gap); {} epochs; \
         training {:.0} s ({:.2} scans/s), evaluation {:.0} s ({:.1} ms/scan preprocessing + \
         {:.1} ms/scan network, {:.0} voxels/scan).\n\n",
        report.data_root.display(),
        report.train_readings,
        report.val_readings,
        report.split.gap,
        report.epochs,
        report.seconds_train,
        report.timings.train_scans_per_s,
        report.seconds_eval,
        report.timings.eval_preprocess_ms_per_scan,
        report.timings.eval_network_ms_per_scan,
        report.timings.eval_mean_voxels,
    ));
    if let Some(v) = &report.validation {
        md.push_str("## Validation stretch (training region)\n\n");
        md.push_str(&recall_markdown_table(&recall_table(std::slice::from_ref(
            v,
        ))));
        md.push('\n');
    }
    md.push_str("## Recall@1\n\n");
    md.push_str(&recall_markdown_table(&report.recall_at_1));
    write_report_files(
        dir,
        report,
        md,
        &report.sets,
        &cfg.eval.recall,
        &cfg.eval.plot,
    )
}
