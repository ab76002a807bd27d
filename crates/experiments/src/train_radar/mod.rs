//! `train-radar`: the paper's main experiment. Train RadarLoc (or the VGG-16/NetVLAD
//! baseline, `network = "vgg16-netvlad"`) on the Sejong training split (outside the test
//! regions), less a validation stretch held out with a spatial gap
//! ([`crate::splits::split_validation`]); report Recall on the validation stretch (what
//! defaults are chosen on); then evaluate it beside Ring key and ScanContext on every
//! evaluation set, with and without randomly rotated queries (Table 2). With
//! `[baseline] vgg16_netvlad` ([`BaselineConfig`]; on in the synthetic default) the same
//! run also trains the VGG-16/NetVLAD baseline, so every table holds Ring key, ScanContext,
//! VGG-16/NetVLAD and RadarLoc. Trained models of earlier runs
//! ([`TrainRadarRequest::with_runs`]) are evaluated on the same sets as extra rows.
//!
//! The evaluation sets are read only by the final evaluation, which first checks that no
//! training or validation reading belongs to one. With no data root the synthetic default
//! (`small`, radar only) is generated into `<repo>/data/synthetic-small` if absent and
//! prepared as MulRan and RobotCar data (the RobotCar-format set is the cross-dataset
//! column); with `[synthetic] unseen_seed` a second world of the same presets and another
//! seed is generated after training and evaluated as the "unseen" column group. A run
//! folder holds:
//!
//! ```text
//! runs/<UTC time>/config.toml              the resolved configuration
//! runs/<UTC time>/metrics.jsonl            one EpochRecord per line
//! runs/<UTC time>/checkpoint.safetensors   weights + Adam moments + sampler/RNG state (atomic)
//! runs/<UTC time>/weights.safetensors      weights only (PyTorch state-dict names)
//! runs/<UTC time>/report.json              validation + every set's EvaluationReport + timings
//! runs/<UTC time>/report.md                Table 2 layout + per-set Recall@N tables
//! runs/<UTC time>/recall_<set>_<r>m.png    Recall@N at 5 m (and 10 m)
//! runs/<UTC time>/vgg16-netvlad/           the [baseline] model: config, metrics, checkpoint, weights
//! ```
//!
//! The model and loss code see no path: the trainer (crate `metric`) gets a batch source,
//! an encoder and a checkpoint sink from here, and returns checkpoints as bytes.

mod config;
mod data;
mod encoder;
pub(crate) mod evaluate;
pub(crate) mod input;
mod options;
pub(crate) mod seeds;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use radarloc_datasets::{EvaluationSet, Reading};
use radarloc_metric::{Checkpoint, PlaceTuples, TrainSet};
use radarloc_retrieval::{table2_markdown, EvaluationReport};

pub use config::{
    BaselineConfig, InputConfig, RadarEvalConfig, RadarModelKind, SyntheticConfig,
    TrainRadarConfig, BASELINE_DIR,
};
pub use data::{prepare_data, training_split, unseen_sets, unseen_world, PreparedData};
pub use encoder::RadarEncoder;
pub use options::{resolve_config, train_radar_command, TrainRadarOptions};
pub use seeds::{run_seeds, summary_console, SeedSummary, SeedsReport};

use crate::config::{write_toml, ExperimentConfig};
use crate::error::Result;
use crate::report::{recall_table, write_report_files, Recall1};
use crate::run_dir::{choose_run_dir, open_run_dir, read_checkpoint, train_in_run};
pub use crate::run_dir::{CHECKPOINT_FILE, CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE};
use crate::splits::{check_disjoint, place_tuples, thin, validation_set, SplitSummary};
use evaluate::{evaluate_set, Learned};
use input::RadarImages;

/// What `train-radar` is asked to do.
#[derive(Debug, Clone)]
pub struct TrainRadarRequest {
    /// The configuration (for a resumed run: the run's own `config.toml`).
    pub config: TrainRadarConfig,
    /// Dataset root (MulRan layout, optionally RobotCar traversals beside); `None`: the
    /// synthetic default.
    pub data_root: Option<PathBuf>,
    /// Repository root (synthetic data folder and `runs/`).
    pub repo_root: PathBuf,
    /// Run folder to create (default `runs/<UTC time>`).
    pub run_dir: Option<PathBuf>,
    /// Resume the run in this folder.
    pub resume: Option<PathBuf>,
    /// Earlier runs whose trained models (their `config.toml` + `weights.safetensors`) are
    /// evaluated on the same sets and rotations, as extra rows of every table.
    pub with_runs: Vec<PathBuf>,
    /// A data root evaluated as the unseen column group after training (`None`: the
    /// synthetic default's `[synthetic] unseen_seed` world when no data root is given).
    pub unseen_root: Option<PathBuf>,
    /// Stop after the validation Recall: no evaluation set is read (for choosing settings).
    pub validation_only: bool,
}

/// What a run did (also `report.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainRadarReport {
    /// Run folder.
    pub run_dir: PathBuf,
    /// Data root used.
    pub data_root: PathBuf,
    /// Training readings (elements of the training set).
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
    /// Seconds of data generation + preparation (both worlds).
    pub seconds_data: f64,
    /// Seconds of training (this call).
    pub seconds_train: f64,
    /// Seconds of evaluation (validation and evaluation sets).
    pub seconds_eval: f64,
    /// The `[baseline]` model trained in this run, if any.
    #[serde(default)]
    pub baseline: Option<BaselineReport>,
    /// Every method on the validation stretch (none without one).
    #[serde(default)]
    pub validation: Option<EvaluationReport>,
    /// Recall@1 table.
    pub recall_at_1: Vec<Recall1>,
    /// Every set's full report.
    pub sets: Vec<EvaluationReport>,
}

/// What the `[baseline]` training of a run did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BaselineReport {
    /// Its folder (`<run>/vgg16-netvlad`).
    pub run_dir: PathBuf,
    /// Its training readings.
    #[serde(default)]
    pub train_readings: usize,
    /// Epochs it has.
    pub epochs: usize,
    /// Final training loss of this call's training (`None`: nothing left to train).
    pub final_train_loss: Option<f64>,
    /// Seconds of its training (this call).
    pub seconds_train: f64,
}

/// A model trained (or restored) by [`train_model`].
struct TrainedModel {
    encoder: RadarEncoder,
    outcome: radarloc_metric::TrainOutcome,
    epochs: usize,
    train_readings: usize,
    seconds: f64,
}

/// The training split of a run, before each model's thinning.
struct TrainData<'a> {
    train: &'a [Reading],
    val: &'a [Reading],
    val_place: &'a PlaceTuples,
}

/// Builds the network of `cfg` (NetVLAD initialised from the training data unless
/// resuming) and trains it into `dir` up to `cfg.train.epochs`, from `resume` if given.
fn train_model(
    cfg: &TrainRadarConfig,
    data: &TrainData,
    dir: &Path,
    resume: Option<&Checkpoint>,
) -> Result<TrainedModel> {
    let readings = thin(data.train, cfg.max_train_readings);
    let tuples = place_tuples(&readings, cfg.prepare.tuples)?;
    let mut train_source = RadarImages::new(&readings, cfg);
    if cfg.augment.raw_rotation {
        train_source = train_source.with_raw_scans(&cfg.prepare.effective_decode())?;
    }
    let val_source = RadarImages::new(data.val, cfg);
    let encoder = RadarEncoder::new(cfg, cfg.train.seed)?;
    if resume.is_none() {
        encoder.init_netvlad_from_data(&train_source, cfg.train.seed)?;
    }
    let t0 = Instant::now();
    let (outcome, epochs) = train_in_run(
        &encoder,
        TrainSet {
            source: &train_source,
            tuples: &tuples,
        },
        TrainSet {
            source: &val_source,
            tuples: data.val_place,
        },
        &cfg.train,
        dir,
        resume,
    )?;
    Ok(TrainedModel {
        encoder,
        outcome,
        epochs,
        train_readings: readings.len(),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Resolves the `[baseline]` of a run: its config (a resumed run's own) and checkpoint.
fn baseline_of(
    cfg: &TrainRadarConfig,
    req: &TrainRadarRequest,
    run_dir: &Path,
) -> Result<Option<(TrainRadarConfig, Option<Checkpoint>)>> {
    let dir = &run_dir.join(BASELINE_DIR);
    let Some(fresh) = cfg.baseline_config(&req.repo_root)? else {
        return Ok(None);
    };
    let has_ck = dir.join(CHECKPOINT_FILE).is_file();
    if req.resume.is_none() && has_ck {
        return Err(crate::ExperimentError::RunExists {
            dir: dir.to_path_buf(),
            what: "baseline run",
            hint: format!("pass --resume {} to continue it", run_dir.display()),
        });
    }
    let (bcfg, bck) = if has_ck {
        let c = TrainRadarConfig::from_toml(&dir.join(CONFIG_FILE))?;
        c.validate()?;
        (c, Some(read_checkpoint(dir)?))
    } else {
        (fresh, None)
    };
    std::fs::create_dir_all(dir).map_err(|e| crate::ExperimentError::io(dir, e))?;
    write_toml(&dir.join(CONFIG_FILE), &bcfg)?;
    Ok(Some((bcfg, bck)))
}

/// Runs the experiment.
pub fn run(req: &TrainRadarRequest) -> Result<TrainRadarReport> {
    let cfg = &req.config;
    cfg.validate()?;
    let started = Instant::now();
    let run_dir = choose_run_dir(
        req.resume.as_deref(),
        req.run_dir.as_deref(),
        &req.repo_root,
        "",
    );
    open_run_dir(&run_dir, req.resume.is_some(), "run")?;
    // The resolved config (on resume: the run's own, with the new epoch count if any).
    write_toml(&run_dir.join(CONFIG_FILE), cfg)?;
    let resume = match &req.resume {
        Some(dir) => Some(read_checkpoint(dir)?),
        None => None,
    };
    let baseline_dir = run_dir.join(BASELINE_DIR);
    let baseline = baseline_of(cfg, req, &run_dir)?;
    // Models of earlier runs evaluated beside this one (checked before training).
    let others = req
        .with_runs
        .iter()
        .map(|dir| Ok((dir.clone(), RadarEncoder::load_run(dir)?)))
        .collect::<Result<Vec<_>>>()?;
    log::info!("train-radar: run folder {}", run_dir.display());

    // Data and split.
    let data = prepare_data(cfg, req.data_root.as_deref(), &req.repo_root)?;
    let mut seconds_data = started.elapsed().as_secs_f64();
    let split = training_split(&data.root, cfg)?;
    let val_place = place_tuples(&split.val, cfg.prepare.tuples)?;
    let train_data = TrainData {
        train: &split.train,
        val: &split.val,
        val_place: &val_place,
    };
    log::info!(
        "train-radar: {} training readings, {} validation readings, {} in the gap",
        split.train.len(),
        split.val.len(),
        split.gap
    );

    // Training.
    let main = train_model(cfg, &train_data, &run_dir, resume.as_ref())?;
    let baseline = match &baseline {
        None => None,
        Some((bcfg, bck)) => {
            log::info!(
                "train-radar: VGG-16/NetVLAD baseline in {}",
                baseline_dir.display()
            );
            Some((
                bcfg,
                train_model(bcfg, &train_data, &baseline_dir, bck.as_ref())?,
            ))
        }
    };

    // The learned models in Table 2 order (VGG-16/NetVLAD rows before RadarLoc rows).
    let mut learned = vec![Learned {
        method: cfg.network.method_name().to_string(),
        kind: cfg.network,
        encoder: &main.encoder,
    }];
    if let Some((bcfg, b)) = &baseline {
        learned.push(Learned {
            method: bcfg.network.method_name().to_string(),
            kind: bcfg.network,
            encoder: &b.encoder,
        });
    }
    for (dir, (enc, other)) in &others {
        let mut method = other.network.method_name().to_string();
        if learned.iter().any(|l| l.method == method) {
            let tag = dir.file_name().map_or_else(
                || dir.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            method = format!("{method} [{tag}]");
        }
        learned.push(Learned {
            method,
            kind: other.network,
            encoder: enc,
        });
    }
    learned.sort_by_key(|l| RadarModelKind::ALL.iter().position(|k| *k == l.kind));

    // Validation Recall (the training region only).
    let t1 = Instant::now();
    let decode = cfg.prepare.effective_decode();
    let validation = match validation_set(&split.val, cfg.prepare.eval)? {
        Some(set) => Some(evaluate_set(&learned, "validation", &set, &cfg.eval, &decode)?.0),
        None => None,
    };
    let mut seconds_eval = t1.elapsed().as_secs_f64();

    // The final evaluation: the evaluation sets are read here for the first time.
    let t2 = Instant::now();
    let unseen_root = match (&req.unseen_root, &req.data_root) {
        _ if req.validation_only => None,
        (Some(r), _) => Some(r.clone()),
        (None, None) => unseen_world(cfg, &req.repo_root)?,
        (None, Some(_)) => None,
    };
    let mut all_sets: Vec<(String, EvaluationSet)> = if req.validation_only {
        Vec::new()
    } else {
        data.load_sets(cfg)?
    };
    if let Some(root) = &unseen_root {
        all_sets.extend(unseen_sets(root, cfg)?);
    }
    seconds_data += t2.elapsed().as_secs_f64();
    let t3 = Instant::now();
    let just_sets: Vec<EvaluationSet> = all_sets.iter().map(|(_, s)| s.clone()).collect();
    check_disjoint(&split.train, &split.val, &just_sets)?;
    let mut sets = Vec::new();
    for (dataset, set) in &all_sets {
        sets.push(evaluate_set(&learned, dataset, set, &cfg.eval, &decode)?.0);
    }
    seconds_eval += t3.elapsed().as_secs_f64();

    let last = main.outcome.records.last();
    let report = TrainRadarReport {
        run_dir: run_dir.clone(),
        data_root: data.root.clone(),
        train_readings: main.train_readings,
        val_readings: split.val.len(),
        split: SplitSummary {
            train: main.train_readings,
            val: split.val.len(),
            val_queries: validation
                .as_ref()
                .and_then(EvaluationReport::num_evaluated)
                .unwrap_or(0),
            gap: split.gap,
        },
        epochs: main.epochs,
        final_train_loss: last.map(|r| r.train.loss),
        final_active_fraction: last.map(|r| r.train.active_fraction),
        seconds_data,
        seconds_train: main.seconds,
        seconds_eval,
        baseline: baseline.as_ref().map(|(_, b)| BaselineReport {
            run_dir: baseline_dir.clone(),
            train_readings: b.train_readings,
            epochs: b.epochs,
            final_train_loss: b.outcome.records.last().map(|r| r.train.loss),
            seconds_train: b.seconds,
        }),
        validation,
        recall_at_1: recall_table(&sets),
        sets,
    };
    write_reports(&run_dir, &report, cfg)?;
    Ok(report)
}

fn write_reports(dir: &Path, report: &TrainRadarReport, cfg: &TrainRadarConfig) -> Result<()> {
    let mut md = String::from("# train-radar\n\n");
    md.push_str(&format!(
        "Data: `{}`; {} training readings, {} validation readings ({} in the gap); {} epochs; \
         training {:.0} s, evaluation {:.0} s.\n\n",
        report.data_root.display(),
        report.train_readings,
        report.val_readings,
        report.split.gap,
        report.epochs,
        report.seconds_train,
        report.seconds_eval
    ));
    if let Some(b) = &report.baseline {
        md.push_str(&format!(
            "VGG-16/NetVLAD baseline (`{BASELINE_DIR}/`): {} training readings, {} epochs; training {:.0} s.\n\n",
            b.train_readings, b.epochs, b.seconds_train
        ));
    }
    if let Some(v) = &report.validation {
        md.push_str("## Validation stretch (training region; what defaults are chosen on)\n\n");
        md.push_str(&table2_markdown(std::slice::from_ref(v))?);
        md.push('\n');
    }
    if !report.sets.is_empty() {
        md.push_str("## Recall@1 (Table 2 layout)\n\n");
        md.push_str(&table2_markdown(&report.sets)?);
        md.push('\n');
    }
    write_report_files(
        dir,
        report,
        md,
        &report.sets,
        &cfg.eval.recall,
        &cfg.eval.plot,
    )
}
