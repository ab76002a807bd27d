//! `train-radar`: the paper's main experiment. Train RadarLoc (or the VGG-16/NetVLAD
//! baseline, `network = "vgg16-netvlad"`) on the Sejong training split (outside the test
//! regions), then evaluate it beside Ring key and ScanContext on every evaluation set,
//! with and without randomly rotated queries (Table 2). With `[baseline] vgg16_netvlad`
//! ([`BaselineConfig`]; on in the synthetic default) the same run also trains the
//! VGG-16/NetVLAD baseline on the same data, so every table holds Ring key, ScanContext,
//! VGG-16/NetVLAD and RadarLoc. Trained models of earlier runs
//! ([`TrainRadarRequest::with_runs`]) are evaluated on the same sets and rotations as extra
//! rows.
//!
//! Rotations: the training roll and the evaluation's random query rotation are drawn in
//! columns of the prepared 384-column image (multiples of 360° / 384) and applied before
//! the image is downsampled to a smaller network input ([`InputConfig::roll_before_resize`]).
//! With [`InputConfig::canonical_phase`] (our addition beyond the paper; on in the synthetic
//! default) every input is then rolled by its canonical azimuth phase modulo the network's
//! width stride, which makes the descriptors exactly invariant to every integer column roll
//! of the input (the network alone is only invariant to multiples of its stride).
//!
//! With no data root the synthetic default (`small`, radar only) is generated into
//! `<repo>/data/synthetic-small` if absent, and prepared as MulRan and RobotCar data; the
//! RobotCar-format set is the cross-dataset column. A run folder holds:
//!
//! ```text
//! runs/<UTC time>/config.toml              the resolved configuration
//! runs/<UTC time>/metrics.jsonl            one EpochRecord per line
//! runs/<UTC time>/checkpoint.safetensors   weights + Adam moments + sampler/RNG state (atomic)
//! runs/<UTC time>/weights.safetensors      weights only (PyTorch state-dict names)
//! runs/<UTC time>/report.json              every set's EvaluationReport + timings
//! runs/<UTC time>/report.md                Table 2 layout + per-set Recall@N tables
//! runs/<UTC time>/recall_<set>_<r>m.png    Recall@N at 5 m (and 10 m)
//! runs/<UTC time>/vgg16-netvlad/           the [baseline] model: config, metrics, checkpoint, weights
//! ```
//!
//! The model and loss code see no path: the trainer (crate `metric`) gets a batch source,
//! an encoder and a checkpoint sink from here, and returns checkpoints as bytes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use radarloc_datasets::{
    list_sequences, DatasetKind, EvaluationSet, Reading, Sensor, TrainingTuples,
};
use radarloc_metric::{
    BatchSource, BoxError, Checkpoint, Encoder, PlaceTuples, TrainSet, TrainerConfig,
};
use radarloc_polar::{
    canonicalize_azimuth_phase_in_place, flip_azimuth_in_place, normalize, read_downsampled,
    resize_area, roll_azimuth_in_place, train_transform, NormalizeConfig, PolarImage,
    RadarAugmentConfig, NETWORK_SIZE, SCAN_CONTEXT_SIZE,
};
use radarloc_radar_net::weights::load_state_dict;
use radarloc_radar_net::{
    is_buffer, NetVlad, RadarLoc, RadarLocConfig, Vgg16NetVlad, Vgg16NetVladConfig,
};
use radarloc_retrieval::{
    random_column_shifts, recall_plot_png, table2_markdown, DescriptorIndex, Descriptors,
    EvaluationReport, PlotConfig, PolarGrid, QueryRotation, RecallConfig, RecallEvaluator,
    ScanContextConfig, ScanContextIndex, RINGS, SECTORS,
};

use crate::config::write_toml;
use crate::error::{ExperimentError, Result};
use crate::prepare::{prepare, prepared_dir, train_tuples_path, PrepareConfig};
pub use crate::run_dir::Recall1;
use crate::run_dir::{recall_table, train_in_run, truncate_metrics, utc_stamp, write_atomic};
use crate::synth::{ensure_synthetic, Preset, Scale, Sensors, SynthConfig};

/// Network input size (downsampled further from the prepared 384 × 128 images when
/// smaller; RadarLoc needs multiples of its size multiple, 32).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputConfig {
    /// Azimuth columns.
    pub width: usize,
    /// Range rows.
    pub height: usize,
    /// Apply the azimuth roll (training augmentation and evaluation rotation) to the
    /// prepared 384-column image before it is downsampled to the input, so that a roll is
    /// any multiple of 360° / 384 (sub-column at a smaller input, area-interpolated) and
    /// the evaluation rotations are the same angles for every input size. `false`: roll
    /// the downsampled input by whole input columns.
    pub roll_before_resize: bool,
    /// Azimuth phase canonicalisation (our addition beyond the paper, default off): roll
    /// every network input, in training (after the augmentation roll and flip) and in
    /// evaluation, by its canonical phase modulo the network's width stride (RadarLoc 32,
    /// VGG-16 16 input columns; `radarloc_polar::canonicalize_azimuth_phase_in_place`, at
    /// the input resolution). The network is exactly invariant to rolls by multiples of
    /// its stride, so its descriptors become exactly invariant to every integer column
    /// roll of the input. Stored in the run's `config.toml`, so a run's weights are always
    /// embedded the same way.
    pub canonical_phase: bool,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            width: NETWORK_SIZE.width,
            height: NETWORK_SIZE.height,
            roll_before_resize: true,
            canonical_phase: false,
        }
    }
}

/// Which learned radar model `train-radar` trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RadarModelKind {
    /// RadarLoc (`[model]`).
    #[default]
    Radarloc,
    /// The VGG-16/NetVLAD baseline (`[vgg]`).
    Vgg16Netvlad,
}

impl RadarModelKind {
    /// Every kind, in the order of the report tables.
    pub const ALL: [RadarModelKind; 2] = [RadarModelKind::Vgg16Netvlad, RadarModelKind::Radarloc];

    /// The name of its rows in the reports.
    pub fn method_name(self) -> &'static str {
        match self {
            RadarModelKind::Radarloc => "RadarLoc",
            RadarModelKind::Vgg16Netvlad => "VGG-16/NetVLAD",
        }
    }

    /// The command-line / config spelling (`radarloc`, `vgg16-netvlad`).
    pub fn name(self) -> &'static str {
        match self {
            RadarModelKind::Radarloc => "radarloc",
            RadarModelKind::Vgg16Netvlad => "vgg16-netvlad",
        }
    }

    /// Parses [`RadarModelKind::name`].
    pub fn parse(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                ExperimentError::Invalid(format!(
                    "unknown model {s:?}: expected one of radarloc, vgg16-netvlad"
                ))
            })
    }
}

/// The synthetic default dataset (used when no data root is given).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticConfig {
    /// Scale of the generated world.
    pub scale: Scale,
    /// Seed of the world.
    pub seed: u64,
    /// Folder under the repository root.
    pub folder: String,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            scale: Scale::Small,
            seed: 0,
            folder: "data/synthetic-small".into(),
        }
    }
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadarEvalConfig {
    /// Recall@N protocol (5 / 10 m, N ≤ 25, 20 m query filter).
    pub recall: RecallConfig,
    /// ScanContext re-ranking.
    pub scan_context: ScanContextConfig,
    /// Descriptor batch size.
    pub batch_size: usize,
    /// Seed of the random query rotations.
    pub rotation_seed: u64,
    /// Plot size.
    pub plot: PlotConfig,
}

impl Default for RadarEvalConfig {
    fn default() -> Self {
        Self {
            recall: RecallConfig::default(),
            scan_context: ScanContextConfig::default(),
            batch_size: 16,
            rotation_seed: 1,
            plot: PlotConfig::default(),
        }
    }
}

/// Configuration of `train-radar` (paper defaults, every section's own `Default`;
/// `configs/radarloc.toml`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainRadarConfig {
    /// Which network to train (`radarloc` or `vgg16-netvlad`).
    pub network: RadarModelKind,
    /// RadarLoc network.
    pub model: RadarLocConfig,
    /// VGG-16/NetVLAD network.
    pub vgg: Vgg16NetVladConfig,
    /// Trainer: epochs, loss, optimiser, schedule, sampler.
    pub train: TrainerConfig,
    /// Training augmentation.
    pub augment: RadarAugmentConfig,
    /// Image normalisation.
    pub normalize: NormalizeConfig,
    /// Network input size.
    pub input: InputConfig,
    /// `prepare` settings (readers, tuples, evaluation sets).
    pub prepare: PrepareConfig,
    /// Evaluation.
    pub eval: RadarEvalConfig,
    /// Synthetic default dataset.
    pub synthetic: SyntheticConfig,
    /// Use at most this many training readings (0: all), taken evenly along the list.
    pub max_train_readings: usize,
    /// Baseline trained beside RadarLoc in the same run (`[baseline]`; default: none).
    pub baseline: BaselineConfig,
}

/// The VGG-16/NetVLAD baseline trained in the same run as RadarLoc (`[baseline]`), so that
/// every table of the run holds Ring key, ScanContext, VGG-16/NetVLAD and RadarLoc.
///
/// The baseline's network, input, trainer, augmentation and normalisation come from its
/// own config file; its data, evaluation and seed are the run's (the `[synthetic]`,
/// `[prepare]`, `[eval]`, `max_train_readings`, `train.seed` and `train.progress` of the
/// RadarLoc config replace the file's), so both models are trained on the same readings
/// and tuples and evaluated on the same sets and rotations. It is trained after RadarLoc
/// into the run's `vgg16-netvlad/` folder (its own `config.toml`, `metrics.jsonl`,
/// checkpoint and weights); a resumed run resumes it from there and retrains neither model
/// past the epochs it already has.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaselineConfig {
    /// Config file of the VGG-16/NetVLAD baseline, relative to the repository root (or
    /// absolute); `None`: no baseline.
    pub vgg16_netvlad: Option<PathBuf>,
}

/// The baseline's folder inside a run folder.
pub const BASELINE_DIR: &str = "vgg16-netvlad";

impl TrainRadarConfig {
    /// Checks what can be checked before any data is read.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |message: String| ExperimentError::Invalid(format!("train-radar config: {message}"));
        self.train.validate()?;
        self.augment.validate()?;
        self.normalize.validate()?;
        self.eval.recall.validate()?;
        let i = self.input;
        let m = match self.network {
            RadarModelKind::Radarloc => {
                self.model
                    .validate()
                    .map_err(|e| bad(format!("[model] {e}")))?;
                self.model.size_multiple()
            }
            RadarModelKind::Vgg16Netvlad => {
                self.vgg.validate().map_err(|e| bad(format!("[vgg] {e}")))?;
                if i.width < self.vgg.min_size() || i.height < self.vgg.min_size() {
                    return Err(bad(format!(
                        "[input] {} × {} is smaller than VGG-16's total stride {}",
                        i.width,
                        i.height,
                        self.vgg.min_size()
                    )));
                }
                1
            }
        };
        if i.width == 0
            || i.height == 0
            || !i.width.is_multiple_of(m)
            || !i.height.is_multiple_of(m)
        {
            return Err(bad(format!(
                "[input] {} × {} must be positive multiples of {m}",
                i.width, i.height
            )));
        }
        if i.width > NETWORK_SIZE.width || i.height > NETWORK_SIZE.height {
            return Err(bad(format!(
                "[input] {} × {} is larger than the prepared {} × {} images",
                i.width, i.height, NETWORK_SIZE.width, NETWORK_SIZE.height
            )));
        }
        if i.canonical_phase && !i.width.is_multiple_of(self.width_stride()) {
            return Err(bad(format!(
                "[input] canonical_phase needs a width that is a multiple of the network's width stride {} (width {})",
                self.width_stride(),
                i.width
            )));
        }
        if self.eval.batch_size == 0 {
            return Err(bad("[eval] batch_size must be at least 1".into()));
        }
        if self.baseline.vgg16_netvlad.is_some() && self.network != RadarModelKind::Radarloc {
            return Err(bad(format!(
                "[baseline] vgg16_netvlad trains a baseline beside RadarLoc, but network is {}",
                self.network.name()
            )));
        }
        Ok(())
    }

    /// The resolved configuration of the `[baseline]` VGG-16/NetVLAD model (`None` when
    /// there is none): its file (relative paths from `repo_root`) with this config's data,
    /// evaluation, seed and progress settings ([`BaselineConfig`]), validated. The file must
    /// select `network = "vgg16-netvlad"` and hold no `[baseline]` of its own.
    pub fn baseline_config(&self, repo_root: &Path) -> Result<Option<TrainRadarConfig>> {
        let Some(file) = &self.baseline.vgg16_netvlad else {
            return Ok(None);
        };
        let path = repo_root.join(file);
        let mut b: TrainRadarConfig = crate::config::load_toml_or_default(Some(&path))?;
        let bad = |message: String| {
            ExperimentError::Invalid(format!("[baseline] {}: {message}", path.display()))
        };
        if b.network != RadarModelKind::Vgg16Netvlad {
            return Err(bad(format!(
                "network is {}, expected vgg16-netvlad",
                b.network.name()
            )));
        }
        if b.baseline.vgg16_netvlad.is_some() {
            return Err(bad(
                "a baseline config cannot name a baseline of its own".into()
            ));
        }
        self.share_data_with(&mut b);
        b.validate().map_err(|e| bad(e.to_string()))?;
        Ok(Some(b))
    }

    /// Gives `other` this config's data, evaluation, seed and progress settings.
    fn share_data_with(&self, other: &mut TrainRadarConfig) {
        other.synthetic = self.synthetic.clone();
        other.prepare = self.prepare.clone();
        other.eval = self.eval.clone();
        other.max_train_readings = self.max_train_readings;
        other.train.seed = self.train.seed;
        other.train.progress = self.train.progress;
    }

    /// The network's total stride along azimuth, in input columns: its descriptor is
    /// exactly invariant to input rolls by multiples of it (RadarLoc: conv0 × four
    /// stride-2 levels; VGG-16: four 2 × 2 poolings).
    pub fn width_stride(&self) -> usize {
        match self.network {
            RadarModelKind::Radarloc => self.model.size_multiple(),
            RadarModelKind::Vgg16Netvlad => self.vgg.min_size(),
        }
    }

    /// The canonicalisation period of the network inputs: the width stride when
    /// [`InputConfig::canonical_phase`] is on.
    pub fn canonical_period(&self) -> Option<usize> {
        self.input.canonical_phase.then(|| self.width_stride())
    }
}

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
    /// evaluated on the same sets and rotations, as extra rows of every table (e.g. a
    /// VGG-16/NetVLAD run beside RadarLoc).
    pub with_runs: Vec<PathBuf>,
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
    /// Epochs completed.
    pub epochs: usize,
    /// Final training loss and active fraction.
    pub final_train_loss: Option<f64>,
    /// Final active-triplet fraction.
    pub final_active_fraction: Option<f64>,
    /// Seconds: data generation + preparation, training, evaluation.
    pub seconds_data: f64,
    /// Seconds of training (this call).
    pub seconds_train: f64,
    /// Seconds of evaluation.
    pub seconds_eval: f64,
    /// The `[baseline]` model trained in this run, if any.
    #[serde(default)]
    pub baseline: Option<BaselineReport>,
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
    /// Epochs it has.
    pub epochs: usize,
    /// Final training loss of this call's training (`None`: nothing left to train).
    pub final_train_loss: Option<f64>,
    /// Seconds of its training (this call).
    pub seconds_train: f64,
}

/// Training images whose local descriptors initialise the NetVLAD centroids.
const NETVLAD_INIT_IMAGES: usize = 64;

pub use crate::run_dir::{CHECKPOINT_FILE, CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE};

/// Runs the experiment.
pub fn run(req: &TrainRadarRequest) -> Result<TrainRadarReport> {
    let cfg = &req.config;
    cfg.validate()?;
    let started = Instant::now();

    // Run folder.
    let run_dir = match (&req.resume, &req.run_dir) {
        (Some(r), _) => r.clone(),
        (None, Some(d)) => d.clone(),
        (None, None) => req.repo_root.join("runs").join(utc_stamp()),
    };
    if req.resume.is_none() {
        if run_dir.join(CHECKPOINT_FILE).exists() {
            return Err(ExperimentError::Invalid(format!(
                "{} already holds a run: pass --resume {} to continue it",
                run_dir.display(),
                run_dir.display()
            )));
        }
        std::fs::create_dir_all(&run_dir).map_err(|e| ExperimentError::io(&run_dir, e))?;
    }
    // The resolved config (on resume: the run's own, with the new epoch count if any).
    write_toml(&run_dir.join(CONFIG_FILE), cfg)?;
    let resume = match &req.resume {
        Some(dir) => Some(read_checkpoint(dir)?),
        None => None,
    };
    // The baseline (checked before any data is read or model trained): on resume, its own
    // resolved config and checkpoint when it has completed an epoch.
    let baseline_dir = run_dir.join(BASELINE_DIR);
    let baseline = match cfg.baseline_config(&req.repo_root)? {
        None => None,
        Some(fresh) => {
            let has_ck = baseline_dir.join(CHECKPOINT_FILE).is_file();
            if req.resume.is_none() && has_ck {
                return Err(ExperimentError::Invalid(format!(
                    "{} already holds a baseline run: pass --resume {} to continue it",
                    baseline_dir.display(),
                    run_dir.display()
                )));
            }
            let (bcfg, bck) = if has_ck {
                let c: TrainRadarConfig =
                    crate::config::load_toml_or_default(Some(&baseline_dir.join(CONFIG_FILE)))?;
                c.validate()?;
                (c, Some(read_checkpoint(&baseline_dir)?))
            } else {
                (fresh, None)
            };
            std::fs::create_dir_all(&baseline_dir)
                .map_err(|e| ExperimentError::io(&baseline_dir, e))?;
            write_toml(&baseline_dir.join(CONFIG_FILE), &bcfg)?;
            Some((bcfg, bck))
        }
    };
    log::info!("train-radar: run folder {}", run_dir.display());

    // Data.
    let (data_root, kinds) = prepare_data(req)?;
    let seconds_data = started.elapsed().as_secs_f64();

    // Training set.
    let tuples_path = train_tuples_path(&data_root, DatasetKind::Mulran, Sensor::Radar);
    let train_tuples = TrainingTuples::load(&tuples_path, &cfg.prepare.tuples)?;
    let (train_readings, train_place) = subset(&train_tuples, cfg.max_train_readings)?;
    let val_readings = validation_readings(&data_root, cfg)?;
    let val_place = place_tuples(&TrainingTuples::build(&val_readings, cfg.prepare.tuples)?)?;
    log::info!(
        "train-radar: {} training readings, {} validation readings",
        train_readings.len(),
        val_readings.len()
    );
    let data = TrainData {
        train_readings: &train_readings,
        train_place: &train_place,
        val_readings: &val_readings,
        val_place: &val_place,
    };

    // Models of earlier runs evaluated beside this one (checked before training).
    let mut others = Vec::new();
    for dir in &req.with_runs {
        let (enc, other_cfg) = RadarEncoder::load_run(dir)?;
        others.push((dir.clone(), enc, other_cfg));
    }
    let main = train_model(cfg, &data, &run_dir, resume.as_ref())?;
    let (encoder, outcome, epochs, seconds_train) =
        (main.encoder, main.outcome, main.epochs, main.seconds);
    let baseline = match &baseline {
        None => None,
        Some((bcfg, bck)) => {
            log::info!(
                "train-radar: VGG-16/NetVLAD baseline in {}",
                baseline_dir.display()
            );
            Some((bcfg, train_model(bcfg, &data, &baseline_dir, bck.as_ref())?))
        }
    };

    // Evaluation.
    let t1 = Instant::now();
    let mut sets = Vec::new();
    let mut learned = vec![Learned {
        method: cfg.network.method_name().to_string(),
        kind: cfg.network,
        encoder: &encoder,
        input: cfg.input,
        normalize: cfg.normalize,
        canonical_period: cfg.canonical_period(),
    }];
    if let Some((bcfg, b)) = &baseline {
        learned.push(Learned {
            method: bcfg.network.method_name().to_string(),
            kind: bcfg.network,
            encoder: &b.encoder,
            input: bcfg.input,
            normalize: bcfg.normalize,
            canonical_period: bcfg.canonical_period(),
        });
    }
    for (dir, enc, other) in &others {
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
            input: other.input,
            normalize: other.normalize,
            canonical_period: other.canonical_period(),
        });
    }
    // Table order: VGG-16/NetVLAD rows before RadarLoc rows (the paper's Table 2).
    learned.sort_by_key(|l| RadarModelKind::ALL.iter().position(|k| *k == l.kind));
    for kind in kinds {
        for set in load_sets(&data_root, kind, cfg)? {
            sets.push(evaluate_set(&learned, kind, &set, cfg)?);
        }
    }
    let seconds_eval = t1.elapsed().as_secs_f64();

    let last = outcome.records.last();
    let report = TrainRadarReport {
        run_dir: run_dir.clone(),
        data_root: data_root.clone(),
        train_readings: train_readings.len(),
        val_readings: val_readings.len(),
        epochs,
        final_train_loss: last.map(|r| r.train.loss),
        final_active_fraction: last.map(|r| r.train.active_fraction),
        seconds_data,
        seconds_train,
        seconds_eval,
        baseline: baseline.as_ref().map(|(_, b)| BaselineReport {
            run_dir: baseline_dir.clone(),
            epochs: b.epochs,
            final_train_loss: b.outcome.records.last().map(|r| r.train.loss),
            seconds_train: b.seconds,
        }),
        recall_at_1: recall_table(&sets),
        sets,
    };
    write_reports(&run_dir, &report, cfg)?;
    Ok(report)
}

/// The training and validation data shared by every model of a run.
struct TrainData<'a> {
    train_readings: &'a [Reading],
    train_place: &'a PlaceTuples,
    val_readings: &'a [Reading],
    val_place: &'a PlaceTuples,
}

/// A model trained (or restored) by [`train_model`].
struct TrainedModel {
    encoder: RadarEncoder,
    outcome: radarloc_metric::TrainOutcome,
    epochs: usize,
    seconds: f64,
}

/// The checkpoint of the run in `dir`, with metrics lines past it dropped.
fn read_checkpoint(dir: &Path) -> Result<Checkpoint> {
    let path = dir.join(CHECKPOINT_FILE);
    let bytes = std::fs::read(&path).map_err(|e| ExperimentError::io(&path, e))?;
    let ck = Checkpoint::from_bytes(&bytes)
        .map_err(|e| ExperimentError::Invalid(format!("{}: {e}", path.display())))?;
    truncate_metrics(&dir.join(METRICS_FILE), ck.epochs_done)?;
    Ok(ck)
}

/// Builds the network of `cfg` (NetVLAD initialised from the training data unless
/// resuming) and trains it into `dir` up to `cfg.train.epochs`, from `resume` if given.
fn train_model(
    cfg: &TrainRadarConfig,
    data: &TrainData,
    dir: &Path,
    resume: Option<&Checkpoint>,
) -> Result<TrainedModel> {
    let train_source = RadarImages::new(data.train_readings, cfg);
    let val_source = RadarImages::new(data.val_readings, cfg);
    let encoder = RadarEncoder::new(cfg, cfg.train.seed)?;
    if resume.is_none() {
        encoder.init_netvlad_from_data(&train_source, NETVLAD_INIT_IMAGES, cfg.train.seed)?;
    }
    let t0 = Instant::now();
    let (outcome, epochs) = train_in_run(
        &encoder,
        TrainSet {
            source: &train_source,
            tuples: data.train_place,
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
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Generates / prepares the data; returns the data root and the dataset kinds present.
fn prepare_data(req: &TrainRadarRequest) -> Result<(PathBuf, Vec<DatasetKind>)> {
    let cfg = &req.config;
    let root = match &req.data_root {
        Some(r) => r.clone(),
        None => {
            let dir = req.repo_root.join(&cfg.synthetic.folder);
            let synth = SynthConfig {
                presets: Preset::ALL.to_vec(),
                scale: cfg.synthetic.scale,
                seed: cfg.synthetic.seed,
                sensors: Sensors::parse("radar")
                    .map_err(|e| ExperimentError::Invalid(e.to_string()))?,
                ..SynthConfig::default()
            };
            ensure_synthetic(&synth, &dir)?;
            dir
        }
    };
    let mut kinds = Vec::new();
    for kind in [DatasetKind::Mulran, DatasetKind::RobotCar] {
        if list_sequences(&root, kind).is_err() {
            continue;
        }
        let summary = prepare(&root, kind, &cfg.prepare, Some(&[Sensor::Radar]))?;
        for note in &summary.notes {
            log::info!("prepare {}: {note}", kind.name());
        }
        kinds.push(kind);
    }
    if !kinds.contains(&DatasetKind::Mulran) {
        return Err(ExperimentError::Invalid(format!(
            "no MulRan sequence under {}: train-radar trains on the Sejong training split",
            root.display()
        )));
    }
    let tuples = train_tuples_path(&root, DatasetKind::Mulran, Sensor::Radar);
    if !tuples.is_file() {
        return Err(ExperimentError::Invalid(format!(
            "{} was not written: no MulRan sequence with test regions (Sejong) has readings outside them",
            tuples.display()
        )));
    }
    Ok((root, kinds))
}

/// Training readings and their tuples, thinned to at most `max` readings (0: all).
fn subset(t: &TrainingTuples, max: usize) -> Result<(Vec<Reading>, PlaceTuples)> {
    if max == 0 || t.len() <= max {
        return Ok((t.readings.clone(), place_tuples(t)?));
    }
    let keep: Vec<usize> = (0..max).map(|i| i * t.len() / max).collect();
    let readings: Vec<Reading> = keep.iter().map(|&i| t.readings[i].clone()).collect();
    let sub = TrainingTuples::build(&readings, t.params)?;
    Ok((readings, place_tuples(&sub)?))
}

fn place_tuples(t: &TrainingTuples) -> Result<PlaceTuples> {
    Ok(PlaceTuples::new(
        t.tuples.iter().map(|x| x.positives.clone()).collect(),
        t.tuples.iter().map(|x| x.non_negatives.clone()).collect(),
    )?)
}

/// Validation readings: the map and query readings of the first MulRan evaluation set
/// with test regions (Sejong), used only to monitor the loss (no model selection).
fn validation_readings(root: &Path, cfg: &TrainRadarConfig) -> Result<Vec<Reading>> {
    let sets = load_sets(root, DatasetKind::Mulran, cfg)?;
    let Some(set) = sets
        .iter()
        .find(|s| s.name.eq_ignore_ascii_case("sejong"))
        .or(sets.first())
    else {
        return Ok(Vec::new());
    };
    let mut r = set.map.clone();
    r.extend(set.query.iter().cloned());
    Ok(r)
}

fn load_sets(root: &Path, kind: DatasetKind, cfg: &TrainRadarConfig) -> Result<Vec<EvaluationSet>> {
    let dir = prepared_dir(root, kind, Sensor::Radar);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    match crate::prepare::load_eval_sets(root, kind, Sensor::Radar, &cfg.prepare.eval) {
        Ok(s) => Ok(s),
        Err(ExperimentError::Invalid(_)) => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

/// How [`read_input`] turns a prepared image into a network input.
#[derive(Debug, Clone, Copy)]
struct InputTransform {
    /// Azimuth roll in columns of the prepared 384-column image.
    roll: isize,
    /// Mirror the azimuth axis (the training batch flip).
    flip: bool,
    /// Canonicalise the azimuth phase modulo this period (input columns).
    canonical_period: Option<usize>,
}

/// Reads one network input image (downsampled further if the input is smaller), rolled
/// along azimuth by `t.roll` columns of the prepared 384-column image (before the
/// downsampling with `roll_before_resize`, else rounded to whole input columns after it),
/// then flipped and phase-canonicalised at the input resolution as `t` says.
fn read_input(reading: &Reading, input: InputConfig, t: InputTransform) -> Result<PolarImage<u8>> {
    let path = reading.derived_path(&NETWORK_SIZE.folder_name());
    let img = read_downsampled(&path, NETWORK_SIZE.width, NETWORK_SIZE.height)?;
    input_image(img, input, t)
}

/// [`read_input`] after the read: a prepared 384 × 128 image to a network input.
fn input_image(
    mut img: PolarImage<u8>,
    input: InputConfig,
    t: InputTransform,
) -> Result<PolarImage<u8>> {
    let same = input.width == NETWORK_SIZE.width && input.height == NETWORK_SIZE.height;
    if input.roll_before_resize || same {
        roll_azimuth_in_place(&mut img, t.roll);
    }
    let mut out = if same {
        img
    } else {
        resize_area(&img, input.width, input.height)?
    };
    if !input.roll_before_resize && !same {
        let cols = (t.roll as f64 * input.width as f64 / NETWORK_SIZE.width as f64).round();
        roll_azimuth_in_place(&mut out, cols as isize);
    }
    if t.flip {
        flip_azimuth_in_place(&mut out);
    }
    if let Some(p) = t.canonical_period {
        canonicalize_azimuth_phase_in_place(&mut out, p)?;
    }
    Ok(out)
}

/// The largest training roll in prepared-image columns (`max_roll_deg` of 384 columns).
fn max_roll_columns(augment: &RadarAugmentConfig) -> i64 {
    (NETWORK_SIZE.width as f64 * f64::from(augment.max_roll_deg) / 360.0).floor() as i64
}

fn to_batch(images: &[PolarImage<f32>], input: InputConfig) -> Result<Tensor> {
    let mut data = Vec::with_capacity(images.len() * input.width * input.height);
    for img in images {
        data.extend_from_slice(img.data());
    }
    Ok(Tensor::from_vec(
        data,
        (images.len(), 1, input.height, input.width),
        &Device::Cpu,
    )
    .map_err(radarloc_metric::MetricError::from)?)
}

/// Training / validation images of a list of readings.
struct RadarImages {
    readings: Vec<Reading>,
    augment: RadarAugmentConfig,
    normalize: NormalizeConfig,
    input: InputConfig,
    canonical_period: Option<usize>,
}

impl RadarImages {
    fn new(readings: &[Reading], cfg: &TrainRadarConfig) -> Self {
        Self {
            readings: readings.to_vec(),
            augment: cfg.augment,
            normalize: cfg.normalize,
            input: cfg.input,
            canonical_period: cfg.canonical_period(),
        }
    }

    fn load_batch(&self, indices: &[usize], seed: Option<u64>) -> Result<Tensor> {
        // One flip decision per batch (before the phase canonicalisation, which it would
        // otherwise undo).
        let flip = seed.is_some_and(|s| {
            ChaCha8Rng::seed_from_u64(s).random::<f32>() < self.augment.flip_probability
        });
        let images = indices
            .par_iter()
            .enumerate()
            .map(|(k, &i)| {
                let reading = self.readings.get(i).ok_or_else(|| {
                    ExperimentError::Invalid(format!(
                        "batch element {i} out of range ({} readings)",
                        self.readings.len()
                    ))
                })?;
                match seed {
                    Some(s) => {
                        let mut rng = ChaCha8Rng::seed_from_u64(s);
                        rng.set_stream(k as u64 + 1);
                        // The roll at the prepared resolution (uniform over ±max), then
                        // erase + speckle on the input.
                        let m = max_roll_columns(&self.augment);
                        let roll = if m > 0 { rng.random_range(-m..=m) } else { 0 };
                        let t = InputTransform {
                            roll: roll as isize,
                            flip,
                            canonical_period: self.canonical_period,
                        };
                        let img = read_input(reading, self.input, t)?;
                        let rest = RadarAugmentConfig {
                            max_roll_deg: 0.0,
                            ..self.augment
                        };
                        Ok(train_transform(&img, &rest, &self.normalize, &mut rng)?.0)
                    }
                    None => {
                        let t = InputTransform {
                            roll: 0,
                            flip: false,
                            canonical_period: self.canonical_period,
                        };
                        Ok(normalize(
                            &read_input(reading, self.input, t)?,
                            &self.normalize,
                        )?)
                    }
                }
            })
            .collect::<Result<Vec<_>>>()?;
        to_batch(&images, self.input)
    }
}

impl BatchSource for RadarImages {
    type Batch = Tensor;
    fn load(&self, indices: &[usize], seed: Option<u64>) -> std::result::Result<Tensor, BoxError> {
        self.load_batch(indices, seed)
            .map_err(|e| Box::new(e) as BoxError)
    }
}

/// The network behind a [`RadarEncoder`].
enum RadarNet {
    RadarLoc(Box<RadarLoc>),
    Vgg(Box<Vgg16NetVlad>),
}

/// A learned radar model behind the trainer's encoder trait.
struct RadarEncoder {
    varmap: VarMap,
    net: RadarNet,
}

fn candle_err(e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Invalid(e.to_string())
}

impl RadarEncoder {
    /// A fresh network of `cfg.network` with weights drawn from a seeded RNG (candle's CPU
    /// RNG cannot be seeded): conv weights ~ N(0, 2 / fan_out) as the networks' own
    /// initialiser, ECA weights ~ U(±1/√k), the VGG projection ~ U(±1/√fan_in) (PyTorch's
    /// `Linear`), NetVLAD centroids random non-negative unit vectors (the statistics of
    /// ReLU'd, L2-normalised local descriptors) with the assignment derived from them;
    /// constants (BN, GeM p) as built.
    fn new(cfg: &TrainRadarConfig, seed: u64) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let net = match cfg.network {
            RadarModelKind::Radarloc => {
                RadarNet::RadarLoc(Box::new(RadarLoc::new(&cfg.model, vb).map_err(|e| {
                    ExperimentError::Invalid(format!("building RadarLoc: {e}"))
                })?))
            }
            RadarModelKind::Vgg16Netvlad => {
                RadarNet::Vgg(Box::new(Vgg16NetVlad::new(&cfg.vgg, vb).map_err(|e| {
                    ExperimentError::Invalid(format!("building VGG-16/NetVLAD: {e}"))
                })?))
            }
        };
        let enc = Self { varmap, net };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(99);
        let set = |var: &Var, v: Vec<f32>| -> Result<()> {
            let t = Tensor::from_vec(v, var.dims(), &Device::Cpu)
                .map_err(radarloc_metric::MetricError::from)?;
            var.set(&t).map_err(radarloc_metric::MetricError::from)?;
            Ok(())
        };
        let mut centroids = None;
        for (name, var) in enc.variables() {
            let dims = var.dims().to_vec();
            let n = var.elem_count();
            let values: Option<Vec<f32>> = match dims.as_slice() {
                [co, _, kh, kw] if name.ends_with("weight") => {
                    let std = (2.0 / (co * kh * kw) as f64).sqrt();
                    let normal = Normal::new(0.0, std).map_err(candle_err)?;
                    Some((0..n).map(|_| normal.sample(&mut rng) as f32).collect())
                }
                [1, 1, k] if name.ends_with("weight") => {
                    let b = 1.0 / (*k as f64).sqrt();
                    Some((0..n).map(|_| rng.random_range(-b..b) as f32).collect())
                }
                [k, d] if name == "netvlad.centroids" => {
                    let normal = Normal::new(0.0f64, 1.0).map_err(candle_err)?;
                    let mut v = Vec::with_capacity(n);
                    for _ in 0..*k {
                        let row: Vec<f64> =
                            (0..*d).map(|_| normal.sample(&mut rng).abs()).collect();
                        let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
                        v.extend(row.iter().map(|x| (x / norm) as f32));
                    }
                    centroids = Some(var.clone());
                    Some(v)
                }
                [_, fan_in] if name == "projection.weight" => {
                    let b = 1.0 / (*fan_in as f64).sqrt();
                    Some((0..n).map(|_| rng.random_range(-b..b) as f32).collect())
                }
                // A zero bias: a random one would dominate the tiny initial variation of
                // the projected NetVLAD vectors and collapse every descriptor onto it.
                [_] if name == "projection.bias" => Some(vec![0.0; n]),
                _ => None,
            };
            if let Some(v) = values {
                set(&var, v)?;
            }
        }
        if let (Some(c), RadarNet::Vgg(vgg)) = (centroids, &enc.net) {
            let (w, b) =
                NetVlad::assignment_from_centroids(c.as_tensor(), vgg.config().assignment_alpha)
                    .map_err(radarloc_metric::MetricError::from)?;
            let vars = enc.variables();
            for (name, value) in [("netvlad.conv.weight", w), ("netvlad.conv.bias", b)] {
                let var = vars
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|(_, v)| v)
                    .ok_or_else(|| {
                        ExperimentError::Invalid(format!("VGG-16/NetVLAD has no {name}"))
                    })?;
                var.set(&value)
                    .map_err(radarloc_metric::MetricError::from)?;
            }
        }
        Ok(enc)
    }

    /// NetVLAD's data-driven initialisation (VGG only; RadarLoc: nothing): the centroids
    /// are k-means centres (10 Lloyd iterations from distinct random descriptors) of the
    /// trunk's local descriptors of `images` training images (no augmentation, batch
    /// statistics; the BN running statistics are restored afterwards), the assignment
    /// sharpness α is NetVLAD's rule `−ln(0.01) / mean(d²₂ − d²₁)` over the two nearest
    /// centroids of every descriptor, and the assignment is derived from both.
    fn init_netvlad_from_data(&self, source: &RadarImages, images: usize, seed: u64) -> Result<()> {
        let RadarNet::Vgg(vgg) = &self.net else {
            return Ok(());
        };
        let me = radarloc_metric::MetricError::from;
        let n = source.readings.len();
        let count = images.min(n);
        if count == 0 {
            return Ok(());
        }
        let idx: Vec<usize> = (0..count).map(|i| i * n / count).collect();
        let x = source.load_batch(&idx, None)?;
        let vars = self.variables();
        let mut saved = Vec::new();
        for (name, v) in &vars {
            if is_buffer(name) {
                saved.push((v.clone(), v.as_tensor().copy().map_err(me)?));
            }
        }
        let f = candle_core::ModuleT::forward_t(vgg.trunk(), &x, true).map_err(me)?;
        for (v, t) in &saved {
            v.set(t).map_err(me)?;
        }
        let (b, d, h, w) = f.dims4().map_err(me)?;
        let mut xs = f
            .reshape((b, d, h * w))
            .and_then(|t| t.transpose(1, 2))
            .and_then(|t| t.contiguous())
            .and_then(|t| t.reshape((b * h * w, d)))
            .map_err(me)?;
        if vgg.config().normalize_input {
            xs = radarloc_radar_net::netvlad::l2_normalize(&xs, 1).map_err(me)?;
        }
        let data: Vec<f32> = xs.flatten_all().and_then(|t| t.to_vec1()).map_err(me)?;
        let k = vgg.config().clusters;
        let rows = b * h * w;
        if rows < k {
            log::warn!(
                "VGG-16/NetVLAD: {rows} local descriptors for {k} clusters, keeping the random centroids"
            );
            return Ok(());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(98);
        let row = |i: usize| &data[i * d..(i + 1) * d];
        let mut picked: Vec<usize> = Vec::with_capacity(k);
        while picked.len() < k {
            let i = rng.random_range(0..rows);
            if !picked.contains(&i) {
                picked.push(i);
            }
        }
        let mut c: Vec<f32> = picked.iter().flat_map(|&i| row(i).to_vec()).collect();
        let d2 = |a: &[f32], b: &[f32]| -> f64 {
            a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum()
        };
        let nearest_two = |c: &[f32], x: &[f32]| -> (usize, f64, f64) {
            let (mut best, mut d1, mut dd2) = (0, f64::INFINITY, f64::INFINITY);
            for j in 0..k {
                let dist = d2(&c[j * d..(j + 1) * d], x);
                if dist < d1 {
                    dd2 = d1;
                    d1 = dist;
                    best = j;
                } else if dist < dd2 {
                    dd2 = dist;
                }
            }
            (best, d1, dd2)
        };
        for _ in 0..10 {
            let assign: Vec<usize> = (0..rows)
                .into_par_iter()
                .map(|i| nearest_two(&c, row(i)).0)
                .collect();
            let mut sum = vec![0.0f64; k * d];
            let mut cnt = vec![0usize; k];
            for (i, &j) in assign.iter().enumerate() {
                cnt[j] += 1;
                for (s, v) in sum[j * d..(j + 1) * d].iter_mut().zip(row(i)) {
                    *s += f64::from(*v);
                }
            }
            for j in 0..k {
                if cnt[j] > 0 {
                    for (cv, s) in c[j * d..(j + 1) * d]
                        .iter_mut()
                        .zip(&sum[j * d..(j + 1) * d])
                    {
                        *cv = (*s / cnt[j] as f64) as f32;
                    }
                }
            }
        }
        let gaps: Vec<f64> = (0..rows)
            .into_par_iter()
            .map(|i| {
                let (_, a, b) = nearest_two(&c, row(i));
                b - a
            })
            .collect();
        let mean_gap = gaps.iter().sum::<f64>() / rows as f64;
        let alpha = if mean_gap > 1e-12 && k > 1 {
            -(0.01f64).ln() / mean_gap
        } else {
            vgg.config().assignment_alpha
        };
        let ct = Tensor::from_vec(c, (k, d), &Device::Cpu).map_err(me)?;
        let (wt, bt) = NetVlad::assignment_from_centroids(&ct, alpha).map_err(me)?;
        for (name, value) in [
            ("netvlad.centroids", ct),
            ("netvlad.conv.weight", wt),
            ("netvlad.conv.bias", bt),
        ] {
            let var = vars
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v)
                .ok_or_else(|| ExperimentError::Invalid(format!("VGG-16/NetVLAD has no {name}")))?;
            var.set(&value).map_err(me)?;
        }
        log::info!(
            "VGG-16/NetVLAD: {k} centroids from {rows} local descriptors of {count} training images, α = {alpha:.1}"
        );
        Ok(())
    }

    /// A trained model of an earlier run: its resolved `config.toml` and its
    /// `weights.safetensors`.
    fn load_run(dir: &Path) -> Result<(Self, TrainRadarConfig)> {
        let cfg: TrainRadarConfig =
            crate::config::load_toml_or_default(Some(&dir.join(CONFIG_FILE)))?;
        let path = dir.join(WEIGHTS_FILE);
        if !path.is_file() {
            return Err(ExperimentError::Invalid(format!(
                "{}: no trained weights (the run has not completed an epoch)",
                path.display()
            )));
        }
        let sd = load_state_dict(&path, DType::F32, &Device::Cpu)
            .map_err(|e| ExperimentError::Invalid(e.to_string()))?;
        let n_file = sd.len();
        let varmap = VarMap::new();
        {
            let mut data = match varmap.data().lock() {
                Ok(d) => d,
                Err(poisoned) => poisoned.into_inner(),
            };
            for (name, t) in sd {
                data.insert(name, Var::from_tensor(&t).map_err(candle_err)?);
            }
        }
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let wrap = |e: radarloc_radar_net::RadarNetError| {
            ExperimentError::Invalid(format!("{}: {e}", path.display()))
        };
        let net = match cfg.network {
            RadarModelKind::Radarloc => {
                RadarNet::RadarLoc(Box::new(RadarLoc::new(&cfg.model, vb).map_err(wrap)?))
            }
            RadarModelKind::Vgg16Netvlad => {
                RadarNet::Vgg(Box::new(Vgg16NetVlad::new(&cfg.vgg, vb).map_err(wrap)?))
            }
        };
        // Every tensor of the file must be a variable of the network (and vice versa: a
        // missing one would have been created fresh by the VarMap).
        let enc = Self { varmap, net };
        let check = RadarEncoder::new(&cfg, 0)?;
        if check.variables().len() != n_file || enc.variables().len() != n_file {
            return Err(ExperimentError::Invalid(format!(
                "{}: {} tensors, the {} network of {} has {}",
                path.display(),
                n_file,
                cfg.network.name(),
                dir.join(CONFIG_FILE).display(),
                check.variables().len()
            )));
        }
        Ok((enc, cfg))
    }

    fn descriptor_dim(&self) -> usize {
        match &self.net {
            RadarNet::RadarLoc(m) => m.descriptor_dim(),
            RadarNet::Vgg(m) => m.descriptor_dim(),
        }
    }

    /// Descriptors of `images` in eval mode.
    fn describe(&self, images: &[PolarImage<f32>], input: InputConfig) -> Result<Vec<f32>> {
        let x = to_batch(images, input)?;
        let d = self.embed(&x, false)?;
        Ok(d.flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(radarloc_metric::MetricError::from)?)
    }
}

impl Encoder for RadarEncoder {
    type Batch = Tensor;
    fn embed(&self, batch: &Tensor, train: bool) -> radarloc_metric::Result<Tensor> {
        let wrap = |e| radarloc_metric::MetricError::Candle(candle_core::Error::wrap(e));
        match &self.net {
            RadarNet::RadarLoc(m) => m.forward_t(batch, train).map_err(wrap),
            RadarNet::Vgg(m) => m.forward_t(batch, train).map_err(wrap),
        }
    }
    fn variables(&self) -> Vec<(String, Var)> {
        let data = match self.varmap.data().lock() {
            Ok(d) => d,
            Err(poisoned) => poisoned.into_inner(),
        };
        let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
    fn is_trainable(&self, name: &str) -> bool {
        !is_buffer(name)
    }
}

fn positions(readings: &[Reading]) -> Vec<[f64; 2]> {
    readings.iter().map(Reading::xy).collect()
}

fn scan_context_grid(set: &'static str, i: usize, r: &Reading, shift: usize) -> Result<PolarGrid> {
    let path = r.derived_path(&SCAN_CONTEXT_SIZE.folder_name());
    let mut img = read_downsampled(&path, SCAN_CONTEXT_SIZE.width, SCAN_CONTEXT_SIZE.height)?;
    roll_azimuth_in_place(&mut img, shift as isize);
    Ok(PolarGrid::from_u8(set, i, img.data(), RINGS, SECTORS)?)
}

/// A learned model evaluated by [`evaluate_set`]: this run's or an earlier run's.
struct Learned<'a> {
    method: String,
    kind: RadarModelKind,
    encoder: &'a RadarEncoder,
    input: InputConfig,
    normalize: NormalizeConfig,
    canonical_period: Option<usize>,
}

/// Descriptors of readings (eval mode), each rolled by its shift (prepared-image columns).
fn descriptors(
    model: &Learned,
    readings: &[Reading],
    shifts: Option<&[usize]>,
    batch_size: usize,
) -> Result<Vec<f32>> {
    let mut out = Vec::with_capacity(readings.len() * model.encoder.descriptor_dim());
    let idx: Vec<usize> = (0..readings.len()).collect();
    for chunk in idx.chunks(batch_size) {
        let images = chunk
            .par_iter()
            .map(|&i| {
                let t = InputTransform {
                    roll: shifts.and_then(|s| s.get(i)).copied().unwrap_or(0) as isize,
                    flip: false,
                    canonical_period: model.canonical_period,
                };
                let img = read_input(&readings[i], model.input, t)?;
                Ok(normalize(&img, &model.normalize)?)
            })
            .collect::<Result<Vec<_>>>()?;
        out.extend(model.encoder.describe(&images, model.input)?);
    }
    Ok(out)
}

fn evaluate_set(
    learned: &[Learned],
    kind: DatasetKind,
    set: &EvaluationSet,
    cfg: &TrainRadarConfig,
) -> Result<EvaluationReport> {
    let t = Instant::now();
    let rc = &cfg.eval.recall;
    let eval = RecallEvaluator::new(&positions(&set.map), &positions(&set.query), rc.clone())?;
    let mut report = EvaluationReport::new(
        kind.name(),
        &set.name,
        set.map.len(),
        set.query.len(),
        rc.clone(),
    );
    let nq = set.query.len();
    let seed = cfg.eval.rotation_seed;

    // Hand-crafted baselines on the 120 × 40 images.
    let map_grids = set
        .map
        .par_iter()
        .enumerate()
        .map(|(i, r)| scan_context_grid("map", i, r, 0))
        .collect::<Result<Vec<_>>>()?;
    let sc = ScanContextIndex::new(&map_grids, cfg.eval.scan_context.clone())?;
    let sc_shifts = random_column_shifts(nq, SECTORS, seed);
    for rotation in [QueryRotation::None, QueryRotation::Random] {
        let queries = set
            .query
            .par_iter()
            .enumerate()
            .map(|(i, r)| {
                let s = if rotation == QueryRotation::Random {
                    sc_shifts[i]
                } else {
                    0
                };
                scan_context_grid("query", i, r, s)
            })
            .collect::<Result<Vec<_>>>()?;
        report.push(
            "Ring key",
            rotation,
            eval.evaluate_rankings(&sc.ring_key_rankings(&queries, rc.max_n)?)?,
        )?;
        report.push(
            "ScanContext",
            rotation,
            eval.evaluate_rankings(&sc.rankings(&queries, rc.max_n)?)?,
        )?;
    }

    // Learned models: the same random rotations (columns of the prepared 384-column
    // image, i.e. multiples of 360° / 384) for every model.
    let net_shifts = random_column_shifts(nq, NETWORK_SIZE.width, seed.wrapping_add(1));
    for model in learned {
        let dim = model.encoder.descriptor_dim();
        let map = DescriptorIndex::new(Descriptors::new(
            "map descriptors",
            descriptors(model, &set.map, None, cfg.eval.batch_size)?,
            dim,
        )?)?;
        for rotation in [QueryRotation::None, QueryRotation::Random] {
            let shifts = (rotation == QueryRotation::Random).then_some(net_shifts.as_slice());
            let q = Descriptors::new(
                "query descriptors",
                descriptors(model, &set.query, shifts, cfg.eval.batch_size)?,
                dim,
            )?;
            report.push(
                &model.method,
                rotation,
                eval.evaluate_descriptors(&map, &q)?,
            )?;
        }
    }
    log::info!(
        "evaluated {} {} ({} map, {} queries) in {:.1} s",
        kind.name(),
        set.name,
        set.map.len(),
        nq,
        t.elapsed().as_secs_f64()
    );
    Ok(report)
}

fn write_reports(dir: &Path, report: &TrainRadarReport, cfg: &TrainRadarConfig) -> Result<()> {
    let json_path = dir.join("report.json");
    crate::prepare::write_json_atomic(&json_path, report)?;
    let mut md = String::from("# train-radar\n\n");
    md.push_str(&format!(
        "Data: `{}`; {} training readings; {} epochs; training {:.0} s, evaluation {:.0} s.\n\n",
        report.data_root.display(),
        report.train_readings,
        report.epochs,
        report.seconds_train,
        report.seconds_eval
    ));
    if let Some(b) = &report.baseline {
        md.push_str(&format!(
            "VGG-16/NetVLAD baseline (`{}/`): {} epochs; training {:.0} s.\n\n",
            BASELINE_DIR, b.epochs, b.seconds_train
        ));
    }
    if !report.sets.is_empty() {
        md.push_str("## Recall@1 (Table 2 layout)\n\n");
        md.push_str(&table2_markdown(&report.sets)?);
        md.push('\n');
        md.push_str("\n## Recall@N per evaluation set\n");
        for s in &report.sets {
            md.push('\n');
            md.push_str(&s.recall_markdown());
            md.push('\n');
            for radius in &cfg.eval.recall.radii_m {
                let png = recall_plot_png(s, *radius, &cfg.eval.plot)?;
                let name = format!("recall_{}_{}m.png", s.set.to_lowercase(), radius);
                write_atomic(&dir.join(&name), &png)?;
                md.push_str(&format!("\n![Recall@N {} {radius} m]({name})\n", s.set));
            }
        }
    }
    write_atomic(&dir.join("report.md"), md.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_configs_parse_and_validate() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for (file, network) in [
            ("radarloc.toml", RadarModelKind::Radarloc),
            ("radarloc-synthetic.toml", RadarModelKind::Radarloc),
            ("vgg16-netvlad.toml", RadarModelKind::Vgg16Netvlad),
            ("vgg16-netvlad-synthetic.toml", RadarModelKind::Vgg16Netvlad),
        ] {
            let c: TrainRadarConfig =
                crate::config::load_toml_or_default(Some(&dir.join(file))).unwrap();
            c.validate().unwrap();
            assert_eq!(c.network, network, "{file}");
        }
    }

    #[test]
    fn shipped_radarloc_configs_train_the_vgg_baseline_on_their_data() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        for (file, baseline, width) in [
            (
                "radarloc-synthetic.toml",
                "vgg16-netvlad-synthetic.toml",
                192,
            ),
            ("radarloc.toml", "vgg16-netvlad.toml", 384),
        ] {
            let mut c: TrainRadarConfig =
                crate::config::load_toml_or_default(Some(&root.join("configs").join(file)))
                    .unwrap();
            assert_eq!(
                c.baseline.vgg16_netvlad.as_deref(),
                Some(Path::new("configs").join(baseline).as_path()),
                "{file}"
            );
            c.train.seed = 7;
            c.max_train_readings = 123;
            let b = c.baseline_config(&root).unwrap().unwrap();
            assert_eq!(b.network, RadarModelKind::Vgg16Netvlad, "{file}");
            assert_eq!(b.input.width, width, "{file}");
            // The run's data, evaluation and seed; the baseline's own network and trainer.
            assert_eq!((b.train.seed, b.max_train_readings), (7, 123), "{file}");
            assert_eq!(
                (&b.prepare, &b.eval, &b.synthetic),
                (&c.prepare, &c.eval, &c.synthetic)
            );
            assert_eq!(b.baseline, BaselineConfig::default());
        }
        // Built-in default: no baseline.
        assert!(TrainRadarConfig::default()
            .baseline_config(&root)
            .unwrap()
            .is_none());
    }

    #[test]
    fn bad_baseline_configs_are_clear_errors() {
        let tmp = tempfile::tempdir().unwrap();
        let with = |file: &str| TrainRadarConfig {
            baseline: BaselineConfig {
                vgg16_netvlad: Some(PathBuf::from(file)),
            },
            ..TrainRadarConfig::default()
        };
        // Missing file: named.
        let e = with("nowhere.toml")
            .baseline_config(tmp.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("nowhere.toml"), "{e}");
        // A RadarLoc config as the baseline.
        std::fs::write(tmp.path().join("rl.toml"), "network = \"radarloc\"\n").unwrap();
        let e = with("rl.toml")
            .baseline_config(tmp.path())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("rl.toml") && e.contains("expected vgg16-netvlad"),
            "{e}"
        );
        // An invalid baseline input size, named with the file.
        std::fs::write(
            tmp.path().join("small.toml"),
            "network = \"vgg16-netvlad\"\n[input]\nwidth = 8\nheight = 8\n",
        )
        .unwrap();
        let e = with("small.toml")
            .baseline_config(tmp.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("small.toml") && e.contains("[input]"), "{e}");
        // A baseline beside a VGG run.
        let c = TrainRadarConfig {
            network: RadarModelKind::Vgg16Netvlad,
            ..with("x.toml")
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("[baseline]"), "{e}");
        // Parsing: unknown keys in [baseline] are refused.
        let r: std::result::Result<TrainRadarConfig, _> =
            toml::from_str("[baseline]\nvgg = \"a.toml\"\n");
        assert!(r.is_err());
    }

    #[test]
    fn config_rejects_bad_input_sizes() {
        let mut c = TrainRadarConfig::default();
        c.validate().unwrap();
        c.input.width = 100;
        assert!(c.validate().unwrap_err().to_string().contains("[input]"));
        let c = TrainRadarConfig {
            input: InputConfig {
                width: 768,
                height: 128,
                ..InputConfig::default()
            },
            ..TrainRadarConfig::default()
        };
        assert!(c.validate().is_err());
    }

    /// Descriptors (eval mode, freshly initialised network) of a random prepared image
    /// rolled by `rolls` prepared-image columns, through the evaluation's input path.
    fn rolled_descriptors(cfg: &TrainRadarConfig, rolls: &[isize]) -> Vec<Vec<f32>> {
        cfg.validate().unwrap();
        let enc = RadarEncoder::new(cfg, 3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (w, h) = (NETWORK_SIZE.width, NETWORK_SIZE.height);
        let data: Vec<u8> = (0..w * h).map(|_| rng.random::<u8>()).collect();
        let img = PolarImage::from_vec(h, w, data).unwrap();
        let images: Vec<PolarImage<f32>> = rolls
            .iter()
            .map(|&roll| {
                let t = InputTransform {
                    roll,
                    flip: false,
                    canonical_period: cfg.canonical_period(),
                };
                let x = input_image(img.clone(), cfg.input, t).unwrap();
                normalize(&x, &cfg.normalize).unwrap()
            })
            .collect();
        let d = enc.describe(&images, cfg.input).unwrap();
        d.chunks(enc.descriptor_dim())
            .map(<[f32]>::to_vec)
            .collect()
    }

    /// ‖a − b‖ / ‖a‖.
    fn relative_diff(a: &[f32], b: &[f32]) -> f32 {
        let d: f32 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
        let n: f32 = a.iter().map(|x| x * x).sum();
        (d / n).sqrt()
    }

    #[test]
    fn canonical_phase_makes_descriptors_invariant_to_every_column_roll() {
        // RadarLoc at 384 × 64 (stride 32; rolls in input columns = prepared columns) and
        // VGG-16/NetVLAD at 96 × 32 (stride 16; rolls of 4 prepared columns = 1 input
        // column, applied after the resize).
        let radarloc = TrainRadarConfig {
            input: InputConfig {
                width: 384,
                height: 64,
                ..InputConfig::default()
            },
            ..TrainRadarConfig::default()
        };
        let vgg = TrainRadarConfig {
            network: RadarModelKind::Vgg16Netvlad,
            input: InputConfig {
                width: 96,
                height: 32,
                roll_before_resize: false,
                canonical_phase: false,
            },
            ..TrainRadarConfig::default()
        };
        for (base, scale) in [(radarloc, 1isize), (vgg, 4)] {
            let rolls: Vec<isize> = [0, 1, 7, 31, 100].iter().map(|r| r * scale).collect();
            let mut on = base.clone();
            on.input.canonical_phase = true;
            let d_on = rolled_descriptors(&on, &rolls);
            let d_off = rolled_descriptors(&base, &rolls);
            let name = base.network.name();
            for k in 1..rolls.len() {
                let on_diff = relative_diff(&d_on[0], &d_on[k]);
                let off_diff = relative_diff(&d_off[0], &d_off[k]);
                eprintln!(
                    "{name} roll {}: on {on_diff:.1e}, off {off_diff:.1e}",
                    rolls[k]
                );
                assert!(on_diff < 1e-5, "{name} roll {}: on {on_diff}", rolls[k]);
                assert!(off_diff > 1e-3, "{name} roll {}: off {off_diff}", rolls[k]);
            }
        }
    }

    #[test]
    fn canonical_phase_needs_a_width_multiple_of_the_stride() {
        let c = TrainRadarConfig {
            network: RadarModelKind::Vgg16Netvlad,
            input: InputConfig {
                width: 104,
                height: 32,
                roll_before_resize: false,
                canonical_phase: true,
            },
            ..TrainRadarConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("width stride 16"), "{e}");
        let ok = TrainRadarConfig {
            input: InputConfig {
                canonical_phase: false,
                ..c.input
            },
            ..c
        };
        ok.validate().unwrap();
    }
}
