//! `train-lidar`: the LiDAR branch of the paper. Train MinkLoc on the Sejong training split
//! (outside the test regions) through the same generic trainer as RadarLoc, monitoring the
//! loss on a held-out stretch of that split ([`split_validation`]), then evaluate it on
//! every LiDAR evaluation set, with and without randomly rotated queries (and, with
//! `[eval] half_turn_map`, with half-turned map scans); optionally also on evaluation sets
//! subsampled to given sizes (the radar sets' sizes, for `compare-radar-lidar`).
//!
//! With no data root the synthetic default (`small`, radar + LiDAR, MulRan presets) is
//! generated into `<repo>/data/synthetic-small-lidar` if absent, and prepared. A run
//! folder holds:
//!
//! ```text
//! runs/<UTC time>/config.toml              the resolved configuration
//! runs/<UTC time>/metrics.jsonl            one EpochRecord per line
//! runs/<UTC time>/checkpoint.safetensors   weights + Adam moments + sampler/RNG state (atomic)
//! runs/<UTC time>/weights.safetensors      weights only (MinkLoc3Dv2 state-dict names)
//! runs/<UTC time>/report.json              every set's EvaluationReport + timings
//! runs/<UTC time>/report.md                Recall@1 table + per-set Recall@N tables
//! runs/<UTC time>/recall_<set>_<r>m.png    Recall@N plots
//! ```
//!
//! A config file overrides the paper defaults key by key ([`TrainLidarConfig::from_toml`]):
//! a partial `[train]` section keeps the LiDAR values of every key it does not name.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use radarloc_datasets::{
    list_sequences, read_ouster_bin, DatasetKind, EvaluationSet, Reading, Sensor, TrainingTuples,
};
use radarloc_lidar_net::{
    augment, is_buffer, quantize, remove_ground, seeded_init, xyz, LidarNetError, MinkLoc,
    MinkLocBatch, MinkLocConfig, PointAugmentConfig, PreprocessConfig, VoxelCloud,
};
use radarloc_metric::{
    AdamConfig, BatchSamplerConfig, BatchSource, BoxError, Checkpoint, Encoder, MultiStepConfig,
    PlaceTuples, TrainSet, TrainerConfig,
};
use radarloc_retrieval::{
    recall_plot_png, DescriptorIndex, Descriptors, EvaluationReport, PlotConfig, QueryRotation,
    RecallConfig, RecallEvaluator,
};

use crate::error::{ExperimentError, Result};
use crate::prepare::{prepare, prepared_dir, train_tuples_path, PrepareConfig};
pub use crate::run_dir::Recall1;
use crate::run_dir::{recall_table, train_in_run, truncate_metrics, write_atomic};
use crate::synth::{ensure_synthetic, Preset, Scale, Sensors, SynthConfig};

pub use crate::run_dir::{
    file_stem, utc_stamp, CHECKPOINT_FILE, CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE,
};
/// Method name of the LiDAR model in reports.
pub const METHOD: &str = "MinkLoc";
/// Method name of the LiDAR model on the subsampled sets.
pub const METHOD_SUBSAMPLED: &str = "MinkLoc (subsampled)";
/// Method name of the LiDAR model with half-turned map scans ([`LidarEvalConfig::half_turn_map`]).
pub const METHOD_HALF_TURN: &str = "MinkLoc + half-turned map";
/// The same on the subsampled sets.
pub const METHOD_HALF_TURN_SUBSAMPLED: &str = "MinkLoc + half-turned map (subsampled)";

/// The trainer with the LiDAR values of the paper (../shared/reference.md, "Training"):
/// 80 epochs, LR ×0.1 at 50, Adam lr 1e-3 / weight decay 1e-4, batches 32 → 64.
pub fn lidar_trainer_defaults() -> TrainerConfig {
    TrainerConfig {
        epochs: 80,
        optimizer: AdamConfig {
            weight_decay: 1e-4,
            ..AdamConfig::default()
        },
        schedule: MultiStepConfig {
            milestones: vec![50],
            gamma: 0.1,
        },
        sampler: BatchSamplerConfig {
            batch_size: 32,
            batch_size_limit: 64,
            expansion_rate: 1.4,
            expansion_threshold: 0.7,
        },
        ..TrainerConfig::default()
    }
}

/// The synthetic default dataset of the LiDAR experiments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarSyntheticConfig {
    /// Scale of the generated world.
    pub scale: Scale,
    /// Seed of the world.
    pub seed: u64,
    /// Folder under the repository root.
    pub folder: String,
}

impl Default for LidarSyntheticConfig {
    fn default() -> Self {
        Self {
            scale: Scale::Small,
            seed: 0,
            folder: "data/synthetic-small-lidar".into(),
        }
    }
}

impl LidarSyntheticConfig {
    /// The simulator request: the MulRan presets with radar and Ouster LiDAR.
    pub fn synth_config(&self) -> Result<SynthConfig> {
        Ok(SynthConfig {
            presets: vec![Preset::Sejong, Preset::Kaist, Preset::Riverside],
            scale: self.scale,
            seed: self.seed,
            sensors: Sensors::parse("radar,lidar")?,
            ..SynthConfig::default()
        })
    }
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarEvalConfig {
    /// Recall@N protocol (5 / 10 m, N ≤ 25, 20 m query filter).
    pub recall: RecallConfig,
    /// Clouds per descriptor batch.
    pub batch_size: usize,
    /// Seed of the random query rotations (about z, uniform in ±180°).
    pub rotation_seed: u64,
    /// Also evaluate every set with randomly rotated queries (embeds the queries twice).
    pub rotated_queries: bool,
    /// Also evaluate with every map scan described twice, as recorded and rotated by 180°
    /// about z (as seen driving the other way), a query ranking each map scan by the nearer
    /// of its two descriptors (method [`METHOD_HALF_TURN`]; embeds the map twice). Not in
    /// the paper: for revisits driven in the opposite direction, which the polar MinkLoc
    /// does not match (its descriptor is not rotation invariant).
    pub half_turn_map: bool,
    /// Plot size.
    pub plot: PlotConfig,
}

impl Default for LidarEvalConfig {
    fn default() -> Self {
        Self {
            recall: RecallConfig::default(),
            batch_size: 16,
            rotation_seed: 1,
            rotated_queries: true,
            half_turn_map: false,
            plot: PlotConfig::default(),
        }
    }
}

/// Configuration of `train-lidar` (paper defaults; `configs/minkloc.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainLidarConfig {
    /// Network.
    pub model: MinkLocConfig,
    /// Trainer (LiDAR defaults: [`lidar_trainer_defaults`]).
    pub train: TrainerConfig,
    /// Training augmentation.
    pub augment: PointAugmentConfig,
    /// Ground removal and quantisation.
    pub preprocess: PreprocessConfig,
    /// `prepare` settings (readers, tuples, evaluation sets).
    pub prepare: PrepareConfig,
    /// Evaluation.
    pub eval: LidarEvalConfig,
    /// Synthetic default dataset.
    pub synthetic: LidarSyntheticConfig,
    /// Use at most this many training readings (0: all), taken evenly along the list
    /// (after the validation stretch is held out).
    pub max_train_readings: usize,
    /// Fraction of the training traversals held out to monitor the validation loss: the
    /// last `val_fraction` of the first traversal's readings (one stretch of road) and
    /// every reading of the other traversals within the tuples' non-negative radius of it
    /// ([`split_validation`]). 0: no validation loss. The evaluation sets are never used.
    pub val_fraction: f64,
}

impl Default for TrainLidarConfig {
    fn default() -> Self {
        Self {
            model: MinkLocConfig::default(),
            train: lidar_trainer_defaults(),
            augment: PointAugmentConfig::default(),
            preprocess: PreprocessConfig::default(),
            prepare: PrepareConfig {
                sensors: vec![Sensor::Lidar],
                ..PrepareConfig::default()
            },
            eval: LidarEvalConfig::default(),
            synthetic: LidarSyntheticConfig::default(),
            max_train_readings: 0,
            val_fraction: 0.1,
        }
    }
}

/// Deep-merges `over` into `base` (tables key by key, other values replaced). A table that
/// changes the `kind` tag and brings keys the base table lacks is another variant of an
/// internally tagged enum (the quantiser: `kind = "cartesian"` with `step_m`), whose fields
/// differ, so it replaces the base table whole; a `kind` change alone (the loss, a struct
/// whose other fields apply to every kind) still merges key by key.
pub fn merge_toml(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o))
            if o.get("kind").is_some_and(|k| b.get("kind") != Some(k))
                && o.keys().any(|key| !b.contains_key(key)) =>
        {
            *b = o;
        }
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(existing) => merge_toml(existing, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// Parses `text` as overrides of `defaults` (key by key, nested tables included), so that a
/// partial section keeps the defaults' values, not its type's own `Default`.
pub fn overlay_toml<T>(defaults: &T, text: &str, path: &Path) -> Result<T>
where
    T: Serialize + serde::de::DeserializeOwned,
{
    let config_err = |message: String| ExperimentError::Config {
        path: path.to_path_buf(),
        message,
    };
    let mut base = toml::Value::try_from(defaults).map_err(|e| config_err(e.to_string()))?;
    let over: toml::Table = toml::from_str(text).map_err(|e| config_err(e.to_string()))?;
    merge_toml(&mut base, toml::Value::Table(over));
    base.try_into()
        .map_err(|e: toml::de::Error| config_err(e.to_string()))
}

impl TrainLidarConfig {
    /// Reads a config file as overrides of the paper defaults.
    pub fn from_toml(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
        overlay_toml(&Self::default(), &text, path)
    }

    /// Checks what can be checked before any data is read.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |message: String| ExperimentError::Invalid(format!("train-lidar config: {message}"));
        self.train.validate()?;
        self.eval.recall.validate()?;
        self.model
            .validate()
            .map_err(|e| bad(format!("[model] {e}")))?;
        self.augment
            .validate()
            .map_err(|e| bad(format!("[augment] {e}")))?;
        self.preprocess
            .validate()
            .map_err(|e| bad(format!("[preprocess] {e}")))?;
        if self.eval.batch_size == 0 {
            return Err(bad("[eval] batch_size must be at least 1".into()));
        }
        if self.model.half_turn_pooling
            && self
                .preprocess
                .quantizer
                .circular_sectors()
                .is_none_or(|n| n % 2 != 0)
        {
            return Err(bad(
                "[model] half_turn_pooling needs [preprocess.quantizer] kind = \"polar\" with \
                 circular = true and an even number of sectors"
                    .into(),
            ));
        }
        if !(0.0..0.5).contains(&self.val_fraction) {
            return Err(bad(format!(
                "val_fraction {} must be in [0, 0.5)",
                self.val_fraction
            )));
        }
        Ok(())
    }
}

/// Sizes to subsample an evaluation set to (`compare-radar-lidar`: the radar set's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubsampleSpec {
    /// Evaluation set name (e.g. `Sejong`).
    pub set: String,
    /// Map readings to keep.
    pub map: usize,
    /// Query readings to keep.
    pub query: usize,
}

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
}

/// Speed figures of a run.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct LidarTimings {
    /// Training scans per second over this call's epochs (load, augment, quantise, forward,
    /// backward, Adam; the loader runs ahead on its own thread).
    pub train_scans_per_s: f64,
    /// Evaluation: milliseconds per scan for read + ground removal + quantisation.
    pub eval_preprocess_ms_per_scan: f64,
    /// Evaluation: milliseconds per scan of the network (eval mode, batched).
    pub eval_network_ms_per_scan: f64,
    /// Mean voxels per evaluated scan.
    pub eval_mean_voxels: f64,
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

    let run_dir = match (&req.resume, &req.run_dir) {
        (Some(r), _) => r.clone(),
        (None, Some(d)) => d.clone(),
        (None, None) => req
            .repo_root
            .join("runs")
            .join(format!("{}-lidar", utc_stamp())),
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
    crate::config::write_toml(&run_dir.join(CONFIG_FILE), cfg)?;
    let resume = match &req.resume {
        Some(dir) => {
            let ck = load_checkpoint(&dir.join(CHECKPOINT_FILE))?;
            truncate_metrics(&dir.join(METRICS_FILE), ck.epochs_done)?;
            Some(ck)
        }
        None => None,
    };
    log::info!("train-lidar: run folder {}", run_dir.display());

    let data_root = prepare_lidar_data(req.data_root.as_deref(), &req.repo_root, cfg)?;
    let seconds_data = started.elapsed().as_secs_f64();

    let tuples_path = train_tuples_path(&data_root, DatasetKind::Mulran, Sensor::Lidar);
    let train_tuples = TrainingTuples::load(&tuples_path, &cfg.prepare.tuples)?;
    let (train_all, val_readings) = split_validation(
        &train_tuples.readings,
        cfg.val_fraction,
        train_tuples.params.non_negative_radius_m,
    );
    let (train_readings, train_place) =
        subset(&train_all, train_tuples.params, cfg.max_train_readings)?;
    let sets = load_lidar_sets(&data_root, cfg)?;
    let val_place = place_tuples(&TrainingTuples::build(&val_readings, cfg.prepare.tuples)?)?;
    log::info!(
        "train-lidar: {} training readings, {} validation readings",
        train_readings.len(),
        val_readings.len()
    );
    let train_source = LidarClouds::new(&train_readings, cfg);
    let val_source = LidarClouds::new(&val_readings, cfg);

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
    let mut reports = Vec::new();
    let mut speed = SpeedAcc::default();
    for set in &sets {
        let spec = req
            .subsample
            .iter()
            .find(|s| s.set.eq_ignore_ascii_case(&set.name));
        reports.extend(evaluate_set(&encoder, set, spec, cfg, &mut speed)?);
    }
    let seconds_eval = t1.elapsed().as_secs_f64();

    let last = outcome.records.last();
    let report = TrainLidarReport {
        run_dir: run_dir.clone(),
        data_root,
        train_readings: train_readings.len(),
        val_readings: val_readings.len(),
        epochs,
        final_train_loss: last.map(|r| r.train.loss),
        final_active_fraction: last.map(|r| r.train.active_fraction),
        seconds_data,
        seconds_train,
        seconds_eval,
        timings: LidarTimings {
            train_scans_per_s: if train_secs > 0.0 {
                train_elems as f64 / train_secs
            } else {
                0.0
            },
            ..speed.finish()
        },
        recall_at_1: recall_table(&reports),
        sets: reports,
    };
    write_reports(&run_dir, &report, cfg)?;
    Ok(report)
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
    if list_sequences(&root, DatasetKind::Mulran).is_err() {
        return Err(ExperimentError::Invalid(format!(
            "no MulRan sequence under {}: train-lidar trains on the Sejong training split",
            root.display()
        )));
    }
    let summary = prepare(
        &root,
        DatasetKind::Mulran,
        &cfg.prepare,
        Some(&[Sensor::Lidar]),
    )?;
    for note in &summary.notes {
        log::info!("prepare mulran: {note}");
    }
    let tuples = train_tuples_path(&root, DatasetKind::Mulran, Sensor::Lidar);
    if !tuples.is_file() {
        return Err(ExperimentError::Invalid(format!(
            "{} was not written: no MulRan sequence with test regions (Sejong) has LiDAR readings \
             outside them (is there an Ouster/ folder?)",
            tuples.display()
        )));
    }
    Ok(root)
}

/// The prepared LiDAR evaluation sets of a data root (none: empty).
pub fn load_lidar_sets(root: &Path, cfg: &TrainLidarConfig) -> Result<Vec<EvaluationSet>> {
    let dir = prepared_dir(root, DatasetKind::Mulran, Sensor::Lidar);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    match crate::prepare::load_eval_sets(
        root,
        DatasetKind::Mulran,
        Sensor::Lidar,
        &cfg.prepare.eval,
    ) {
        Ok(s) => Ok(s),
        Err(ExperimentError::Invalid(_)) => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

/// Splits training readings into (training, validation) by place: the validation part is
/// the last `fraction` (by time) of the first traversal's readings, a stretch of road, plus
/// every reading of any traversal within `radius_m` of one of them; the rest trains.
/// `fraction` 0 holds nothing out.
pub fn split_validation(
    readings: &[Reading],
    fraction: f64,
    radius_m: f64,
) -> (Vec<Reading>, Vec<Reading>) {
    let Some(first) = readings.first().map(|r| r.sequence_dir.clone()) else {
        return (Vec::new(), Vec::new());
    };
    let mut own: Vec<&Reading> = readings
        .iter()
        .filter(|r| r.sequence_dir == first)
        .collect();
    own.sort_by_key(|r| r.timestamp.value);
    let n_held = (own.len() as f64 * fraction).round() as usize;
    if n_held == 0 {
        return (readings.to_vec(), Vec::new());
    }
    let anchors: Vec<[f64; 2]> = own[own.len() - n_held..].iter().map(|r| r.xy()).collect();
    let r2 = radius_m * radius_m;
    readings.iter().cloned().partition(|r| {
        let p = r.xy();
        !anchors
            .iter()
            .any(|a| (a[0] - p[0]).powi(2) + (a[1] - p[1]).powi(2) <= r2)
    })
}

fn subset(
    readings: &[Reading],
    params: radarloc_datasets::TupleConfig,
    max: usize,
) -> Result<(Vec<Reading>, PlaceTuples)> {
    let keep: Vec<Reading> = if max == 0 || readings.len() <= max {
        readings.to_vec()
    } else {
        (0..max)
            .map(|i| readings[i * readings.len() / max].clone())
            .collect()
    };
    let sub = TrainingTuples::build(&keep, params)?;
    Ok((keep, place_tuples(&sub)?))
}

fn place_tuples(t: &TrainingTuples) -> Result<PlaceTuples> {
    Ok(PlaceTuples::new(
        t.tuples.iter().map(|x| x.positives.clone()).collect(),
        t.tuples.iter().map(|x| x.non_negatives.clone()).collect(),
    )?)
}

fn lidar_error(path: &Path, source: LidarNetError) -> ExperimentError {
    ExperimentError::Lidar {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads one scan and removes its ground (typed errors naming the file).
pub fn read_cloud(path: &Path, cfg: &PreprocessConfig) -> Result<Vec<[f32; 3]>> {
    let points = read_ouster_bin(path)?;
    remove_ground(&xyz(&points), cfg.ground_z).map_err(|e| lidar_error(path, e))
}

/// Reads, (optionally) rotates about z by `angle` radians, and quantises one scan.
pub fn load_voxels(path: &Path, cfg: &PreprocessConfig, angle: f32) -> Result<VoxelCloud> {
    let mut pts = read_cloud(path, cfg)?;
    if angle != 0.0 {
        radarloc_lidar_net::preprocess::rotate_z(&mut pts, angle);
    }
    quantize(&pts, cfg).map_err(|e| lidar_error(path, e))
}

/// Training / validation clouds of a list of readings.
pub struct LidarClouds {
    readings: Vec<Reading>,
    augment: PointAugmentConfig,
    preprocess: PreprocessConfig,
    half_turns: bool,
}

impl LidarClouds {
    /// A source over `readings` with the config's preprocessing and augmentation.
    pub fn new(readings: &[Reading], cfg: &TrainLidarConfig) -> Self {
        Self {
            readings: readings.to_vec(),
            augment: cfg.augment,
            preprocess: cfg.preprocess,
            half_turns: cfg.model.half_turn_pooling,
        }
    }

    /// The batch of `indices`; with a seed, cloud `k` is augmented from stream `k + 1` of it.
    pub fn load_batch(&self, indices: &[usize], seed: Option<u64>) -> Result<MinkLocBatch> {
        let clouds = indices
            .par_iter()
            .enumerate()
            .map(|(k, &i)| {
                let reading = self.readings.get(i).ok_or_else(|| {
                    ExperimentError::Invalid(format!(
                        "batch element {i} out of range ({} readings)",
                        self.readings.len()
                    ))
                })?;
                let mut pts = read_cloud(&reading.path, &self.preprocess)?;
                if let Some(s) = seed {
                    let mut rng = ChaCha8Rng::seed_from_u64(s);
                    rng.set_stream(k as u64 + 1);
                    augment(&mut pts, &self.augment, &mut rng);
                }
                quantize(&pts, &self.preprocess).map_err(|e| lidar_error(&reading.path, e))
            })
            .collect::<Result<Vec<_>>>()?;
        MinkLocBatch::for_pooling(&clouds, self.half_turns)
            .map_err(|e| ExperimentError::Invalid(format!("batch: {e}")))
    }
}

impl BatchSource for LidarClouds {
    type Batch = MinkLocBatch;
    fn load(
        &self,
        indices: &[usize],
        seed: Option<u64>,
    ) -> std::result::Result<MinkLocBatch, BoxError> {
        self.load_batch(indices, seed)
            .map_err(|e| Box::new(e) as BoxError)
    }
}

/// MinkLoc behind the trainer's encoder trait.
pub struct LidarEncoder {
    varmap: VarMap,
    model: MinkLoc,
}

fn net_err(e: LidarNetError) -> radarloc_metric::MetricError {
    radarloc_metric::MetricError::Candle(candle_core::Error::wrap(e))
}

impl LidarEncoder {
    /// A fresh network with weights drawn from a seeded RNG.
    pub fn new(cfg: &MinkLocConfig, seed: u64) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = MinkLoc::new(cfg, vb)
            .map_err(|e| ExperimentError::Invalid(format!("building MinkLoc: {e}")))?;
        let enc = Self { varmap, model };
        seeded_init(&enc.variables(), seed)
            .map_err(|e| ExperimentError::Invalid(format!("initialising MinkLoc: {e}")))?;
        Ok(enc)
    }

    /// Loads the weights of a checkpoint (`checkpoint.safetensors` of a run).
    pub fn load(&self, ck: &Checkpoint) -> Result<()> {
        Ok(radarloc_metric::restore_variables(
            &self.variables(),
            &ck.model,
        )?)
    }

    /// The network.
    pub fn model(&self) -> &MinkLoc {
        &self.model
    }

    /// Descriptors of `clouds` in eval mode, row-major `(len, dim)`.
    pub fn describe(&self, clouds: &[VoxelCloud]) -> Result<Vec<f32>> {
        let batch = self
            .model
            .batch(clouds)
            .map_err(|e| ExperimentError::Invalid(format!("batch: {e}")))?;
        let d = self.embed(&batch, false)?;
        Ok(d.flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(radarloc_metric::MetricError::from)?)
    }
}

impl Encoder for LidarEncoder {
    type Batch = MinkLocBatch;
    fn embed(&self, batch: &MinkLocBatch, train: bool) -> radarloc_metric::Result<Tensor> {
        self.model.forward_t(batch, train).map_err(net_err)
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

/// Reads a run's `checkpoint.safetensors`.
pub fn load_checkpoint(path: &Path) -> Result<Checkpoint> {
    let bytes = std::fs::read(path).map_err(|e| ExperimentError::io(path, e))?;
    Checkpoint::from_bytes(&bytes)
        .map_err(|e| ExperimentError::Invalid(format!("{}: {e}", path.display())))
}

#[derive(Default)]
struct SpeedAcc {
    scans: usize,
    voxels: usize,
    preprocess_s: f64,
    network_s: f64,
}

impl SpeedAcc {
    fn finish(&self) -> LidarTimings {
        let n = self.scans.max(1) as f64;
        LidarTimings {
            train_scans_per_s: 0.0,
            eval_preprocess_ms_per_scan: 1e3 * self.preprocess_s / n,
            eval_network_ms_per_scan: 1e3 * self.network_s / n,
            eval_mean_voxels: self.voxels as f64 / n,
        }
    }
}

/// Descriptors of readings (eval mode), each rotated about z by its angle (radians).
fn descriptors(
    enc: &LidarEncoder,
    readings: &[Reading],
    angles: Option<&[f32]>,
    cfg: &TrainLidarConfig,
    speed: &mut SpeedAcc,
) -> Result<Vec<f32>> {
    let mut out = Vec::with_capacity(readings.len() * enc.model.descriptor_dim());
    let idx: Vec<usize> = (0..readings.len()).collect();
    for chunk in idx.chunks(cfg.eval.batch_size) {
        let t = Instant::now();
        let clouds = chunk
            .par_iter()
            .map(|&i| {
                let a = angles.and_then(|a| a.get(i).copied()).unwrap_or(0.0);
                load_voxels(&readings[i].path, &cfg.preprocess, a)
            })
            .collect::<Result<Vec<_>>>()?;
        speed.preprocess_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        out.extend(enc.describe(&clouds)?);
        speed.network_s += t.elapsed().as_secs_f64();
        speed.scans += clouds.len();
        speed.voxels += clouds.iter().map(VoxelCloud::len).sum::<usize>();
    }
    Ok(out)
}

fn positions(readings: &[Reading]) -> Vec<[f64; 2]> {
    readings.iter().map(Reading::xy).collect()
}

/// `m` indices spread evenly over `0..n` (all of them when `m >= n`).
pub fn even_subsample(n: usize, m: usize) -> Vec<usize> {
    if m >= n {
        return (0..n).collect();
    }
    (0..m).map(|i| i * n / m).collect()
}

fn rows(data: &[f32], dim: usize, keep: &[usize]) -> Vec<f32> {
    keep.iter()
        .flat_map(|&i| data[i * dim..(i + 1) * dim].iter().copied())
        .collect()
}

fn evaluate_set(
    enc: &LidarEncoder,
    set: &EvaluationSet,
    subsample: Option<&SubsampleSpec>,
    cfg: &TrainLidarConfig,
    speed: &mut SpeedAcc,
) -> Result<Vec<EvaluationReport>> {
    let t = Instant::now();
    let rc = &cfg.eval.recall;
    let kind = DatasetKind::Mulran.name();
    let dim = enc.model.descriptor_dim();
    let map_d = descriptors(enc, &set.map, None, cfg, speed)?;
    let q_d = descriptors(enc, &set.query, None, cfg, speed)?;
    let eval = RecallEvaluator::new(&positions(&set.map), &positions(&set.query), rc.clone())?;
    let mut report =
        EvaluationReport::new(kind, &set.name, set.map.len(), set.query.len(), rc.clone());
    let map = DescriptorIndex::new(Descriptors::new("map descriptors", map_d.clone(), dim)?)?;
    report.push(
        METHOD,
        QueryRotation::None,
        eval.evaluate_descriptors(
            &map,
            &Descriptors::new("query descriptors", q_d.clone(), dim)?,
        )?,
    )?;
    if cfg.eval.rotated_queries {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.eval.rotation_seed);
        let angles: Vec<f32> = (0..set.query.len())
            .map(|_| rng.random_range(-std::f32::consts::PI..std::f32::consts::PI))
            .collect();
        let rotated = descriptors(enc, &set.query, Some(&angles), cfg, speed)?;
        report.push(
            METHOD,
            QueryRotation::Random,
            eval.evaluate_descriptors(&map, &Descriptors::new("query descriptors", rotated, dim)?)?,
        )?;
    }
    let half_turned = if cfg.eval.half_turn_map {
        let turned = descriptors(
            enc,
            &set.map,
            Some(&vec![std::f32::consts::PI; set.map.len()]),
            cfg,
            speed,
        )?;
        let ranks = half_turn_rankings(&map_d, &turned, &q_d, dim, rc.max_n)?;
        report.push(
            METHOD_HALF_TURN,
            QueryRotation::None,
            eval.evaluate_rankings(&ranks)?,
        )?;
        Some(turned)
    } else {
        None
    };
    let mut out = vec![report];
    if let Some(spec) = subsample {
        let mk = even_subsample(set.map.len(), spec.map);
        let qk = even_subsample(set.query.len(), spec.query);
        let map_r: Vec<Reading> = mk.iter().map(|&i| set.map[i].clone()).collect();
        let q_r: Vec<Reading> = qk.iter().map(|&i| set.query[i].clone()).collect();
        let sub_eval = RecallEvaluator::new(&positions(&map_r), &positions(&q_r), rc.clone())?;
        let sub_map = DescriptorIndex::new(Descriptors::new(
            "subsampled map descriptors",
            rows(&map_d, dim, &mk),
            dim,
        )?)?;
        let sub_q = Descriptors::new("subsampled query descriptors", rows(&q_d, dim, &qk), dim)?;
        let mut sub = EvaluationReport::new(
            kind,
            &format!("{} (subsampled)", set.name),
            map_r.len(),
            q_r.len(),
            rc.clone(),
        );
        sub.push(
            METHOD_SUBSAMPLED,
            QueryRotation::None,
            sub_eval.evaluate_descriptors(&sub_map, &sub_q)?,
        )?;
        if let Some(turned) = &half_turned {
            let ranks = half_turn_rankings(
                &rows(&map_d, dim, &mk),
                &rows(turned, dim, &mk),
                &rows(&q_d, dim, &qk),
                dim,
                rc.max_n,
            )?;
            sub.push(
                METHOD_HALF_TURN_SUBSAMPLED,
                QueryRotation::None,
                sub_eval.evaluate_rankings(&ranks)?,
            )?;
        }
        log::info!(
            "{}: LiDAR subsampled {} → {} map, {} → {} queries",
            set.name,
            set.map.len(),
            map_r.len(),
            set.query.len(),
            q_r.len()
        );
        out.push(sub);
    }
    log::info!(
        "evaluated LiDAR {} ({} map, {} queries) in {:.1} s",
        set.name,
        set.map.len(),
        set.query.len(),
        t.elapsed().as_secs_f64()
    );
    Ok(out)
}

/// Rankings (up to `max_n` map scans per query) over a map described twice, as recorded
/// (`map`) and half-turned (`turned`), both row-major `(len, dim)`: each map scan ranks by the
/// nearer of its two descriptors.
pub fn half_turn_rankings(
    map: &[f32],
    turned: &[f32],
    queries: &[f32],
    dim: usize,
    max_n: usize,
) -> Result<Vec<Vec<usize>>> {
    view_rankings(&[map, turned], queries, dim, max_n)
}

/// Rankings (up to `max_n` map scans per query) over a map described once per view (each
/// row-major `(len, dim)`, the same scans in the same order): each map scan ranks by the
/// nearest of its descriptors.
pub fn view_rankings(
    views: &[&[f32]],
    queries: &[f32],
    dim: usize,
    max_n: usize,
) -> Result<Vec<Vec<usize>>> {
    let len = views.first().map_or(0, |v| v.len());
    if views.is_empty() || views.iter().any(|v| v.len() != len) || dim == 0 {
        return Err(ExperimentError::Invalid(format!(
            "map views: {:?} values of dimension {dim}",
            views.iter().map(|v| v.len()).collect::<Vec<_>>()
        )));
    }
    let n = len / dim;
    let index = DescriptorIndex::new(Descriptors::new("map descriptors", views.concat(), dim)?)?;
    let nb = index.search(
        &Descriptors::new("query descriptors", queries.to_vec(), dim)?,
        views.len() * max_n,
    )?;
    Ok((0..nb.num_queries())
        .map(|q| {
            let mut seen = vec![false; n];
            let mut r = Vec::with_capacity(max_n);
            for &i in nb.indices(q) {
                let m = i % n;
                if !seen[m] {
                    seen[m] = true;
                    r.push(m);
                    if r.len() == max_n {
                        break;
                    }
                }
            }
            r
        })
        .collect())
}

fn fmt_recall(v: Option<f64>) -> String {
    v.map_or("–".to_string(), |v| format!("{v:.3}"))
}

fn write_reports(dir: &Path, report: &TrainLidarReport, cfg: &TrainLidarConfig) -> Result<()> {
    crate::prepare::write_json_atomic(&dir.join("report.json"), report)?;
    let mut md = String::from("# train-lidar\n\n");
    md.push_str(&format!(
        "Data: `{}`; {} training readings; {} epochs; training {:.0} s ({:.2} scans/s), \
         evaluation {:.0} s ({:.1} ms/scan preprocessing + {:.1} ms/scan network, {:.0} voxels/scan).\n\n",
        report.data_root.display(),
        report.train_readings,
        report.epochs,
        report.seconds_train,
        report.timings.train_scans_per_s,
        report.seconds_eval,
        report.timings.eval_preprocess_ms_per_scan,
        report.timings.eval_network_ms_per_scan,
        report.timings.eval_mean_voxels,
    ));
    md.push_str("## Recall@1\n\n| set | method | R@1 5 m | R@1 10 m |\n|---|---|---:|---:|\n");
    for r in &report.recall_at_1 {
        let label = match r.rotation.label() {
            "" => r.method.clone(),
            l => format!("{} ({l})", r.method),
        };
        md.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            r.set,
            label,
            fmt_recall(r.at_5m),
            fmt_recall(r.at_10m)
        ));
    }
    md.push_str("\n## Recall@N per evaluation set\n");
    for s in &report.sets {
        md.push('\n');
        md.push_str(&s.recall_markdown());
        md.push('\n');
        for radius in &cfg.eval.recall.radii_m {
            let png = recall_plot_png(s, *radius, &cfg.eval.plot)?;
            let name = format!("recall_{}_{}m.png", file_stem(&s.set), radius);
            write_atomic(&dir.join(&name), &png)?;
            md.push_str(&format!("\n![Recall@N {} {radius} m]({name})\n", s.set));
        }
    }
    write_atomic(&dir.join("report.md"), md.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use radarloc_lidar_net::QuantizerConfig;

    fn reading(seq: &str, t: i64, x: f64) -> Reading {
        let ts = radarloc_datasets::TaggedTimestamp {
            value: t,
            unit: radarloc_datasets::TimeUnit::Nanoseconds,
        };
        Reading {
            sensor: Sensor::Lidar,
            timestamp: ts,
            pose_timestamp: ts,
            x,
            y: 0.0,
            path: PathBuf::from(format!("/d/{seq}/Ouster/{t}.bin")),
            sequence_dir: PathBuf::from(format!("/d/{seq}")),
            azimuths: None,
        }
    }

    #[test]
    fn validation_is_a_held_out_stretch_of_the_training_traversals() {
        // Two traversals of one 200 m road, a reading every 2 m; the second listed first
        // in time order reversed, to check the split sorts by time.
        let mut rs: Vec<Reading> = (0..100)
            .map(|i| reading("Seq01", i, 2.0 * i as f64))
            .collect();
        rs.extend(
            (0..100)
                .rev()
                .map(|i| reading("Seq02", 1000 + i, 2.0 * i as f64 + 1.0)),
        );
        let (train, val) = split_validation(&rs, 0.1, 20.0);
        assert_eq!(train.len() + val.len(), rs.len());
        // The last 10 readings of Seq01 (x 180..198) and everything within 20 m of them.
        assert!(
            val.iter().all(|r| r.x >= 160.0),
            "{:?}",
            val.iter().map(|r| r.x).collect::<Vec<_>>()
        );
        assert!(train.iter().all(|r| r.x < 160.0));
        assert!(val.iter().any(|r| r.sequence_name() == "Seq02"));
        assert_eq!(
            val.iter().filter(|r| r.sequence_name() == "Seq01").count(),
            20
        );
        // Fraction 0 holds nothing out; the defaults hold out 10 %.
        let (all, none) = split_validation(&rs, 0.0, 20.0);
        assert_eq!((all.len(), none.len()), (rs.len(), 0));
        assert_eq!(TrainLidarConfig::default().val_fraction, 0.1);
        let bad = TrainLidarConfig {
            val_fraction: 0.7,
            ..TrainLidarConfig::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn half_turned_map_ranks_each_scan_once_by_its_nearer_descriptor() {
        // Three map scans in 2-D descriptor space, as recorded and half-turned.
        let map = [0.0, 0.0, 10.0, 0.0, 0.0, 10.0];
        let turned = [5.0, 5.0, -10.0, 0.0, 0.0, -10.0];
        // Query 0 sits on scan 2's half-turned descriptor, query 1 on scan 1 as recorded.
        let q = [0.0, -9.0, 9.0, 0.5];
        let r = half_turn_rankings(&map, &turned, &q, 2, 3).unwrap();
        assert_eq!(r.len(), 2);
        // Scan 2 (turned, distance 1) before scan 0 (recorded, 9) before scan 1 (turned, 13.5).
        assert_eq!(r[0], vec![2, 0, 1]);
        assert_eq!(r[1], vec![1, 0, 2]);
        // max_n cuts the list; each scan appears once.
        assert_eq!(
            half_turn_rankings(&map, &turned, &q, 2, 1).unwrap()[0],
            vec![2]
        );
        assert!(half_turn_rankings(&map, &turned[..4], &q, 2, 3).is_err());
    }

    #[test]
    fn even_subsample_spreads_indices() {
        assert_eq!(even_subsample(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(even_subsample(3, 5), vec![0, 1, 2]);
    }

    #[test]
    fn partial_train_section_keeps_the_lidar_defaults() {
        let c = overlay_toml(
            &TrainLidarConfig::default(),
            "[train]\nepochs = 3\n[train.sampler]\nbatch_size = 8\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(c.train.epochs, 3);
        assert_eq!(c.train.sampler.batch_size, 8);
        assert_eq!(c.train.sampler.batch_size_limit, 64);
        assert_eq!(c.train.optimizer.weight_decay, 1e-4);
        assert_eq!(c.train.schedule.milestones, vec![50]);
        let err = overlay_toml(
            &TrainLidarConfig::default(),
            "[train]\nbogus = 1\n",
            Path::new("x.toml"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("x.toml"), "{err}");
    }

    #[test]
    fn config_can_switch_the_quantiser_variant() {
        let c = overlay_toml(
            &TrainLidarConfig::default(),
            "[preprocess.quantizer]\nkind = \"cartesian\"\nstep_m = [0.3, 0.3, 0.2]\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(
            c.preprocess.quantizer,
            QuantizerConfig::Cartesian {
                step_m: [0.3, 0.3, 0.2]
            }
        );
        // The same variant still merges key by key onto the defaults.
        let c = overlay_toml(
            &TrainLidarConfig::default(),
            "[preprocess.quantizer]\nkind = \"polar\"\nring_m = 0.6\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(
            c.preprocess.quantizer,
            QuantizerConfig::Polar {
                sector_deg: 1.0,
                ring_m: 0.6,
                z_m: 0.2,
                circular: false
            }
        );
        // Half-turn pooling needs a circular sector axis with an even number of sectors.
        let pooled = |extra: &str| {
            overlay_toml(
                &TrainLidarConfig::default(),
                &format!("[model]\nhalf_turn_pooling = true\n{extra}"),
                Path::new("x.toml"),
            )
            .unwrap()
            .validate()
        };
        let e = pooled("").unwrap_err().to_string();
        assert!(
            e.contains("half_turn_pooling") && e.contains("circular"),
            "{e}"
        );
        pooled("[preprocess.quantizer]\nkind = \"polar\"\ncircular = true\n").unwrap();
        let e =
            pooled("[preprocess.quantizer]\nkind = \"polar\"\ncircular = true\nsector_deg = 8.0\n")
                .unwrap_err()
                .to_string();
        assert!(e.contains("even number"), "{e}");
        // A variant switch keeps deny_unknown_fields: fields of the other variant are errors.
        let err = overlay_toml(
            &TrainLidarConfig::default(),
            "[preprocess.quantizer]\nkind = \"cartesian\"\nstep_m = [0.3, 0.3, 0.2]\nring_m = 0.3\n",
            Path::new("x.toml"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("ring_m"), "{err}");
        // A kind switch of the loss (a struct, not a tagged enum) keeps its other values.
        let base = TrainLidarConfig::default();
        let c = overlay_toml(
            &base,
            "[train.loss]\nkind = \"truncated_smooth_ap\"\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_ne!(c.train.loss.kind, base.train.loss.kind);
        assert_eq!(c.train.loss.margin, base.train.loss.margin);
    }
}
