//! `prepare`: downsampled radar images next to each sequence's raw scans, then the training
//! tuples and evaluation sets of whichever map/query pairs are present.
//!
//! Outputs, for a data root `D`, dataset `K` (`mulran` / `robotcar`) and sensor `S`:
//!
//! ```text
//! D/<Seq>/polar_384_128/<t>.png        network input (radar only)
//! D/<Seq>/polar_120_40/<t>.png         ScanContext / Ring key input (radar only)
//! D/prepared/K/S/train.json            training tuples (readings outside the test regions)
//! D/prepared/K/S/eval_<name>.json      evaluation sets (map = first, query = second traversal)
//! D/prepared/K/S/summary.json          what was found, written and skipped
//! D/prepared/.lock                     advisory lock held while `prepare` runs
//! ```
//!
//! The JSON files store the readings' paths relative to `D`, so a moved or copied data
//! root reads its own images from any working directory. Every output is written
//! atomically and durably (fsync of the file and its folder), and only when its content
//! changes: a second `prepare` on an up-to-date root rewrites nothing (images newer than
//! their raw scan are kept; tuples and evaluation sets are rebuilt in memory and compared;
//! `summary.json` is rewritten only by a run that wrote something). Two `prepare` runs on
//! one root take turns: the second waits for the lock on `D/prepared/`.
//!
//! LiDAR (`S = lidar`, MulRan `Ouster/`) gets the same tuples and evaluation sets from its
//! own readings (matched to the poses independently of the radar ones; empty scans skipped
//! with a warning, truncated ones an error naming the file) and no derived image: the
//! clouds are read, ground-filtered and quantised when a batch is loaded (`train_lidar`).
//!
//! Sequences with test regions (Sejong and RobotCar published, others from the config)
//! contribute their outside part to the training tuples and their inside part to the
//! evaluation sets; sequences without regions (KAIST, Riverside) are evaluated whole.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use indicatif::{ParallelProgressIterator, ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use radarloc_datasets::{
    list_sequences, paper_pairs, published_test_regions, Circle, DatasetConfig, DatasetKind,
    EvalSetConfig, EvaluationSet, Reading, Selection, SelectionCounts, Sensor, Sequence,
    ShortScanPolicy, TestRegions, TrainingTuples, TupleConfig,
};
use radarloc_polar::{
    decode_scan_file, downsample_scan, write_polar_png_atomic, DecodeConfig, DownsampledSize,
    MissingAzimuthPolicy, DOWNSAMPLED_SIZES,
};

use crate::error::{ExperimentError, Result};

/// A map/query pair given in the config, beside the paper's.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairSpec {
    /// Name of the evaluation set.
    pub name: String,
    /// Map (database) sequence folder name.
    pub map: String,
    /// Query sequence folder name.
    pub query: String,
}

/// Test regions for sequences without published ones (e.g. MulRan DCC).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionSpec {
    /// Applies to every sequence whose folder name starts with this prefix.
    pub sequence_prefix: String,
    /// The circles (dataset coordinates, metres).
    pub regions: Vec<Circle>,
}

/// Configuration of `prepare` (paper defaults; a TOML file overrides parts of it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrepareConfig {
    /// Readers and reading selection.
    pub dataset: DatasetConfig,
    /// Scan decoding (range resolutions). Its 399-azimuth policy follows
    /// `dataset.robotcar.short_scan`, so the reader and the decoder never disagree.
    pub decode: DecodeConfig,
    /// Training tuple radii.
    pub tuples: TupleConfig,
    /// Evaluation set radius.
    pub eval: EvalSetConfig,
    /// Sensors to prepare.
    pub sensors: Vec<Sensor>,
    /// Map/query pairs beyond the paper's.
    pub pairs: Vec<PairSpec>,
    /// Test regions of sequences without published ones.
    pub regions: Vec<RegionSpec>,
}

impl Default for PrepareConfig {
    fn default() -> Self {
        PrepareConfig {
            dataset: DatasetConfig::default(),
            decode: DecodeConfig::default(),
            tuples: TupleConfig::default(),
            eval: EvalSetConfig::default(),
            sensors: vec![Sensor::Radar],
            pairs: Vec::new(),
            regions: Vec::new(),
        }
    }
}

impl PrepareConfig {
    /// The decoder options actually used (policy taken from the reader's).
    pub fn effective_decode(&self) -> DecodeConfig {
        let mut decode = self.decode.clone();
        decode.missing_azimuth_policy = decode_policy(self.dataset.robotcar.short_scan);
        decode
    }

    /// Test regions of a sequence: published, else from the config, else none.
    pub fn test_regions(&self, kind: DatasetKind, sequence_name: &str) -> Option<TestRegions> {
        published_test_regions(kind, sequence_name).or_else(|| {
            self.regions
                .iter()
                .find(|r| sequence_name.starts_with(&r.sequence_prefix))
                .map(|r| TestRegions {
                    regions: r.regions.clone(),
                })
        })
    }

    /// The paper's pairs of `kind` followed by the configured ones.
    pub fn pairs(&self, kind: DatasetKind) -> Vec<PairSpec> {
        paper_pairs(kind)
            .iter()
            .map(|p| PairSpec {
                name: p.name.to_string(),
                map: p.map.to_string(),
                query: p.query.to_string(),
            })
            .chain(self.pairs.iter().cloned())
            .collect()
    }
}

/// The decoder's 399-azimuth policy matching the reader's.
pub(crate) fn decode_policy(short_scan: ShortScanPolicy) -> MissingAzimuthPolicy {
    match short_scan {
        ShortScanPolicy::Pad => MissingAzimuthPolicy::Pad,
        ShortScanPolicy::Reject => MissingAzimuthPolicy::Reject,
    }
}

/// Folder of the prepared files of one dataset and sensor.
pub fn prepared_dir(data_root: &Path, kind: DatasetKind, sensor: Sensor) -> PathBuf {
    data_root
        .join("prepared")
        .join(kind.name())
        .join(sensor.name())
}

/// Path of a prepared evaluation set.
pub fn eval_set_path(data_root: &Path, kind: DatasetKind, sensor: Sensor, name: &str) -> PathBuf {
    prepared_dir(data_root, kind, sensor).join(format!("eval_{name}.json"))
}

/// Path of the prepared training tuples.
pub fn train_tuples_path(data_root: &Path, kind: DatasetKind, sensor: Sensor) -> PathBuf {
    prepared_dir(data_root, kind, sensor).join("train.json")
}

/// Loads every prepared evaluation set of a dataset and sensor, sorted by file name.
/// Errors when there is none (run `prepare` first).
pub fn load_eval_sets(
    data_root: &Path,
    kind: DatasetKind,
    sensor: Sensor,
    config: &EvalSetConfig,
) -> Result<Vec<EvaluationSet>> {
    let dir = prepared_dir(data_root, kind, sensor);
    let mut paths = Vec::new();
    if dir.is_dir() {
        for entry in std::fs::read_dir(&dir).map_err(|e| ExperimentError::io(&dir, e))? {
            let path = entry.map_err(|e| ExperimentError::io(&dir, e))?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.starts_with("eval_") && name.ends_with(".json") {
                paths.push(path);
            }
        }
    }
    if paths.is_empty() {
        return Err(ExperimentError::no_data(
            &dir,
            format!(
                "no evaluation set: run `cargo xtask prepare --data-root {} --dataset {}` first",
                data_root.display(),
                kind.name()
            ),
        ));
    }
    paths.sort();
    paths
        .iter()
        .map(|p| EvaluationSet::load(p, config).map_err(Into::into))
        .collect()
}

/// What happened to one sequence and sensor.
#[derive(Debug, Clone, Serialize)]
pub struct SequenceSummary {
    /// Folder name.
    pub name: String,
    /// Sensor.
    pub sensor: Sensor,
    /// Reading selection counts.
    pub counts: SelectionCounts,
    /// Test regions applied (`None`: evaluated whole, not used for training).
    pub has_test_regions: bool,
    /// Readings outside / inside the test regions.
    pub train_readings: usize,
    /// Readings inside the test regions (all of them when there is no region).
    pub test_readings: usize,
    /// Downsampled image pairs written.
    pub images_written: usize,
    /// Downsampled image pairs already up to date.
    pub images_up_to_date: usize,
}

/// An evaluation set written.
#[derive(Debug, Clone, Serialize)]
pub struct EvalSetSummary {
    /// Name.
    pub name: String,
    /// Sensor.
    pub sensor: Sensor,
    /// Map sequence and readings.
    pub map: String,
    /// Map readings.
    pub map_readings: usize,
    /// Query sequence.
    pub query: String,
    /// Query readings kept.
    pub query_readings: usize,
    /// Queries removed (no map reading within the radius).
    pub dropped_queries: usize,
    /// File written.
    pub path: PathBuf,
}

/// Training tuples written.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Sensor.
    pub sensor: Sensor,
    /// Sequences that contributed.
    pub sequences: Vec<String>,
    /// Readings.
    pub readings: usize,
    /// Mean number of positives per reading.
    pub mean_positives: f64,
    /// Readings without any positive (unusable as anchors).
    pub without_positive: usize,
    /// File written.
    pub path: PathBuf,
}

/// Everything `prepare` did.
#[derive(Debug, Clone, Serialize)]
pub struct PrepareSummary {
    /// Dataset.
    pub dataset: DatasetKind,
    /// Data root.
    pub data_root: PathBuf,
    /// Per sequence and sensor.
    pub sequences: Vec<SequenceSummary>,
    /// Evaluation sets written.
    pub eval_sets: Vec<EvalSetSummary>,
    /// Training tuples written (one per sensor with training data).
    pub train: Vec<TrainSummary>,
    /// Pairs or steps skipped, and why.
    pub notes: Vec<String>,
}

/// A sequence's kept readings, split once: outside / inside its test regions (without
/// regions, everything is a test reading and none is a training one).
struct PreparedSequence {
    name: String,
    has_regions: bool,
    train: Vec<Reading>,
    test: Vec<Reading>,
}

/// Runs `prepare` on `data_root`. `sensors` overrides `config.sensors` when given.
pub fn prepare(
    data_root: &Path,
    kind: DatasetKind,
    config: &PrepareConfig,
    sensors: Option<&[Sensor]>,
) -> Result<PrepareSummary> {
    config.dataset.selection.validate()?;
    config.tuples.validate()?;
    config.eval.validate()?;
    for spec in &config.regions {
        TestRegions {
            regions: spec.regions.clone(),
        }
        .validate()?;
    }
    let decode = config.effective_decode();
    decode.validate()?;
    let sensors = sensors.unwrap_or(&config.sensors);

    let dirs = list_sequences(data_root, kind)?;
    let _lock = PreparedLock::acquire(data_root)?;
    let sequences: Vec<Sequence> = dirs
        .iter()
        .map(|d| Sequence::open(kind, d, &config.dataset))
        .collect::<std::result::Result<_, _>>()?;

    let mut summary = PrepareSummary {
        dataset: kind,
        data_root: data_root.to_path_buf(),
        sequences: Vec::new(),
        eval_sets: Vec::new(),
        train: Vec::new(),
        notes: Vec::new(),
    };

    // Whether any output (image or JSON) was written: an up-to-date root is left alone.
    let mut changed = false;
    for &sensor in sensors {
        let mut prepared = Vec::new();
        for seq in sequences.iter().filter(|s| s.has(sensor)) {
            let name = seq.name();
            let selection = seq.select(sensor, &config.dataset.selection)?;
            let regions = config.test_regions(kind, &name);
            let (images_written, images_up_to_date) = if sensor == Sensor::Radar {
                downsample_readings(&name, &selection.kept, &decode)?
            } else {
                (0, 0)
            };
            changed |= images_written > 0;
            let Selection { kept, counts } = selection;
            let (train, test) = match &regions {
                Some(r) => r.split(&kept),
                None => (Vec::new(), kept),
            };
            let p = PreparedSequence {
                name,
                has_regions: regions.is_some(),
                train,
                test,
            };
            summary.sequences.push(SequenceSummary {
                name: p.name.clone(),
                sensor,
                counts,
                has_test_regions: p.has_regions,
                train_readings: p.train.len(),
                test_readings: p.test.len(),
                images_written,
                images_up_to_date,
            });
            prepared.push(p);
        }
        if prepared.is_empty() {
            summary.notes.push(format!(
                "no {kind} sequence under {} has {sensor} data: nothing prepared for {sensor}",
                data_root.display()
            ));
            continue;
        }
        let out_dir = prepared_dir(data_root, kind, sensor);
        std::fs::create_dir_all(&out_dir).map_err(|e| ExperimentError::io(&out_dir, e))?;

        changed |= write_train_tuples(data_root, kind, sensor, &prepared, config, &mut summary)?;
        changed |= write_eval_sets(data_root, kind, sensor, &prepared, config, &mut summary)?;
    }

    // summary.json describes the run that last wrote something.
    for sensor in sensors {
        let path = prepared_dir(data_root, kind, *sensor).join(SUMMARY_FILE);
        if path.parent().is_some_and(Path::is_dir) && (changed || !path.is_file()) {
            write_json_atomic(&path, &summary)?;
        }
    }
    Ok(summary)
}

/// File name of the summary of the last `prepare` that wrote something.
pub const SUMMARY_FILE: &str = "summary.json";

/// An exclusive advisory lock on `<data root>/prepared/` (the file `prepared/.lock`), held
/// for a whole `prepare`: a second `prepare` on the same root waits for the first to
/// finish instead of interleaving its writes. Released when dropped (or when the process
/// dies).
struct PreparedLock {
    _file: std::fs::File,
}

impl PreparedLock {
    fn acquire(data_root: &Path) -> Result<Self> {
        let dir = data_root.join("prepared");
        std::fs::create_dir_all(&dir).map_err(|e| ExperimentError::io(&dir, e))?;
        let path = dir.join(".lock");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| ExperimentError::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                log::info!(
                    "{}: another prepare holds the lock on {}; waiting for it to finish",
                    path.display(),
                    dir.display()
                );
                file.lock().map_err(|e| ExperimentError::io(&path, e))?;
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(ExperimentError::io(&path, e)),
        }
        Ok(PreparedLock { _file: file })
    }
}

/// Builds and saves the training tuples; returns whether the file was (re)written.
fn write_train_tuples(
    data_root: &Path,
    kind: DatasetKind,
    sensor: Sensor,
    prepared: &[PreparedSequence],
    config: &PrepareConfig,
    summary: &mut PrepareSummary,
) -> Result<bool> {
    let mut readings = Vec::new();
    let mut names = Vec::new();
    for p in prepared.iter().filter(|p| p.has_regions) {
        if !p.train.is_empty() {
            names.push(p.name.clone());
            readings.extend_from_slice(&p.train);
        }
    }
    if readings.is_empty() {
        summary.notes.push(format!(
            "{sensor}: no sequence with test regions has readings outside them: no training tuples written"
        ));
        return Ok(false);
    }
    let tuples = TrainingTuples::build(&readings, config.tuples)?;
    let path = train_tuples_path(data_root, kind, sensor);
    let written = tuples.save_in_root(&path, data_root)?;
    let total_pos: usize = tuples.tuples.iter().map(|t| t.positives.len()).sum();
    summary.train.push(TrainSummary {
        sensor,
        sequences: names,
        readings: tuples.len(),
        mean_positives: total_pos as f64 / tuples.len() as f64,
        without_positive: tuples
            .tuples
            .iter()
            .filter(|t| t.positives.is_empty())
            .count(),
        path,
    });
    Ok(written)
}

/// Builds and saves the evaluation sets; returns whether any file was (re)written.
fn write_eval_sets(
    data_root: &Path,
    kind: DatasetKind,
    sensor: Sensor,
    prepared: &[PreparedSequence],
    config: &PrepareConfig,
    summary: &mut PrepareSummary,
) -> Result<bool> {
    let mut written = false;
    for pair in config.pairs(kind) {
        let find = |name: &str| prepared.iter().find(|p| p.name == name);
        let (Some(map), Some(query)) = (find(&pair.map), find(&pair.query)) else {
            let missing: Vec<&str> = [pair.map.as_str(), pair.query.as_str()]
                .into_iter()
                .filter(|n| find(n).is_none())
                .collect();
            summary.notes.push(format!(
                "{sensor}: pair `{}` skipped: {} not found with {sensor} data",
                pair.name,
                missing.join(" and ")
            ));
            continue;
        };
        let (map_test, query_test) = (&map.test, &query.test);
        if map_test.is_empty() || query_test.is_empty() {
            summary.notes.push(format!(
                "{sensor}: pair `{}` skipped: no reading inside the test regions of {}",
                pair.name,
                if map_test.is_empty() {
                    &pair.map
                } else {
                    &pair.query
                }
            ));
            continue;
        }
        let set = EvaluationSet::build(&pair.name, map_test, query_test, config.eval)?;
        let path = eval_set_path(data_root, kind, sensor, &pair.name);
        written |= set.save_in_root(&path, data_root)?;
        summary.eval_sets.push(EvalSetSummary {
            name: pair.name.clone(),
            sensor,
            map: pair.map.clone(),
            map_readings: set.map.len(),
            query: pair.query.clone(),
            query_readings: set.query.len(),
            dropped_queries: set.dropped_queries,
            path,
        });
    }
    Ok(written)
}

const SIZES: [DownsampledSize; 2] = DOWNSAMPLED_SIZES;

/// Writes both downsampled images of every reading (in parallel, atomically), skipping
/// those whose outputs are newer than the raw scan. Returns (written, up to date).
fn downsample_readings(
    sequence: &str,
    readings: &[Reading],
    decode: &DecodeConfig,
) -> Result<(usize, usize)> {
    for size in SIZES {
        if let Some(first) = readings.first() {
            let dir = first.derived_path(&size.folder_name());
            if let Some(dir) = dir.parent() {
                std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
            }
        }
    }
    let bar = ProgressBar::new(readings.len() as u64).with_style(
        ProgressStyle::with_template(
            "{msg:>14} [{bar:40}] {pos}/{len} scans, {per_sec}, eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(sequence.to_string());
    let written: Vec<bool> = readings
        .par_iter()
        .progress_with(bar.clone())
        .map(|r| downsample_one(r, decode))
        .collect::<Result<_>>()?;
    bar.finish_and_clear();
    let n_written = written.iter().filter(|w| **w).count();
    Ok((n_written, written.len() - n_written))
}

/// Returns whether the outputs were (re)written.
fn downsample_one(reading: &Reading, decode: &DecodeConfig) -> Result<bool> {
    let outputs: Vec<PathBuf> = SIZES
        .iter()
        .map(|s| reading.derived_path(&s.folder_name()))
        .collect();
    let source_time = modified(&reading.path)?;
    let up_to_date = outputs
        .iter()
        .all(|o| o.is_file() && modified(o).is_ok_and(|t| t >= source_time));
    if up_to_date {
        return Ok(false);
    }
    let scan = decode_scan_file(&reading.path, None, decode)?;
    for (size, out) in SIZES.iter().zip(&outputs) {
        let small = downsample_scan(&scan.image, *size)?;
        write_polar_png_atomic(out, &small)?;
    }
    Ok(true)
}

fn modified(path: &Path) -> Result<SystemTime> {
    std::fs::metadata(path)
        .and_then(|m| m.modified())
        .map_err(|e| ExperimentError::io(path, e))
}

/// Writes `value` as pretty JSON through a temporary file and a rename.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| ExperimentError::Json {
        path: path.to_path_buf(),
        source: e,
    })?;
    crate::run_dir::write_atomic(path, text.as_bytes())
}
