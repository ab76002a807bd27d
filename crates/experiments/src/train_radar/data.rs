//! The data of `train-radar`: the (synthetic or given) data root prepared, the training
//! split with its validation stretch, and the evaluation sets — loaded only for the final
//! evaluation — including the unseen synthetic world.

use std::path::{Path, PathBuf};

use radarloc_datasets::{list_sequences, DatasetKind, EvaluationSet, Sensor, TrainingTuples};

use super::config::TrainRadarConfig;
use crate::error::{ExperimentError, Result};
use crate::prepare::{load_eval_sets, prepare, prepared_dir, train_tuples_path};
use crate::splits::{split_validation, Split};
use crate::synth::{ensure_synthetic, Preset, Sensors, SynthConfig};

/// A prepared data root and the dataset kinds found in it.
#[derive(Debug, Clone)]
pub struct PreparedData {
    /// The root.
    pub root: PathBuf,
    /// MulRan first, then RobotCar when present.
    pub kinds: Vec<DatasetKind>,
}

impl PreparedData {
    /// Every prepared radar evaluation set of the root, with its dataset name (for the
    /// final evaluation only).
    pub fn load_sets(&self, cfg: &TrainRadarConfig) -> Result<Vec<(String, EvaluationSet)>> {
        let mut out = Vec::new();
        for &kind in &self.kinds {
            for set in radar_sets(&self.root, kind, cfg)? {
                out.push((kind.name().to_string(), set));
            }
        }
        Ok(out)
    }
}

/// The radar-only simulator request of a synthetic world (an evaluation-only one drives
/// the evaluated route parts only).
fn synth_request(cfg: &TrainRadarConfig, seed: u64, evaluation_only: bool) -> Result<SynthConfig> {
    Ok(SynthConfig {
        presets: Preset::ALL.to_vec(),
        scale: cfg.synthetic.scale,
        seed,
        sensors: Sensors::parse("radar")?,
        evaluation_only,
        ..SynthConfig::default()
    })
}

/// Prepares every dataset kind found under `root` (radar only).
fn prepare_root(root: &Path, cfg: &TrainRadarConfig) -> Result<Vec<DatasetKind>> {
    let mut kinds = Vec::new();
    for kind in [DatasetKind::Mulran, DatasetKind::RobotCar] {
        if list_sequences(root, kind).is_err() {
            continue;
        }
        let summary = prepare(root, kind, &cfg.prepare, Some(&[Sensor::Radar]))?;
        for note in &summary.notes {
            log::info!("prepare {}: {note}", kind.name());
        }
        kinds.push(kind);
    }
    Ok(kinds)
}

/// Generates (synthetic default, when `data_root` is `None`) and prepares the training
/// world.
pub fn prepare_data(
    cfg: &TrainRadarConfig,
    data_root: Option<&Path>,
    repo_root: &Path,
) -> Result<PreparedData> {
    let root = match data_root {
        Some(r) => r.to_path_buf(),
        None => {
            let dir = repo_root.join(&cfg.synthetic.folder);
            ensure_synthetic(&synth_request(cfg, cfg.synthetic.seed, false)?, &dir)?;
            dir
        }
    };
    let kinds = prepare_root(&root, cfg)?;
    if !kinds.contains(&DatasetKind::Mulran) {
        return Err(ExperimentError::no_data(
            &root,
            "no MulRan sequence: train-radar trains on the Sejong training split",
        ));
    }
    let tuples = train_tuples_path(&root, DatasetKind::Mulran, Sensor::Radar);
    if !tuples.is_file() {
        return Err(ExperimentError::no_data(
            &tuples,
            "not written: no MulRan sequence with test regions (Sejong) has readings outside them",
        ));
    }
    Ok(PreparedData { root, kinds })
}

/// The training split of a prepared root: the readings outside the test regions, less the
/// validation stretch and its gap ([`TrainRadarConfig::validation`]).
pub fn training_split(root: &Path, cfg: &TrainRadarConfig) -> Result<Split> {
    let path = train_tuples_path(root, DatasetKind::Mulran, Sensor::Radar);
    let tuples = TrainingTuples::load(&path, &cfg.prepare.tuples)?;
    Ok(split_validation(&tuples.readings, &cfg.validation))
}

/// The radar evaluation sets of one dataset kind of a root (none when not prepared).
fn radar_sets(
    root: &Path,
    kind: DatasetKind,
    cfg: &TrainRadarConfig,
) -> Result<Vec<EvaluationSet>> {
    if !prepared_dir(root, kind, Sensor::Radar).is_dir() {
        return Ok(Vec::new());
    }
    match load_eval_sets(root, kind, Sensor::Radar, &cfg.prepare.eval) {
        Ok(s) => Ok(s),
        Err(ExperimentError::NoData { .. }) => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

/// The unseen world of the synthetic default (`[synthetic] unseen_seed`): the same
/// presets and scale with another world seed, the evaluated route parts only (no training
/// road), generated into `[synthetic] unseen_folder` if absent (`None` without an unseen
/// seed).
pub fn unseen_world(cfg: &TrainRadarConfig, repo_root: &Path) -> Result<Option<PathBuf>> {
    let Some(seed) = cfg.synthetic.unseen_seed else {
        return Ok(None);
    };
    let dir = repo_root.join(&cfg.synthetic.unseen_folder);
    ensure_synthetic(&synth_request(cfg, seed, true)?, &dir)?;
    Ok(Some(dir))
}

/// The radar evaluation sets of an unseen world's root, prepared if needed, named
/// `<set> (unseen)`.
pub fn unseen_sets(root: &Path, cfg: &TrainRadarConfig) -> Result<Vec<(String, EvaluationSet)>> {
    let data = PreparedData {
        kinds: prepare_root(root, cfg)?,
        root: root.to_path_buf(),
    };
    Ok(data
        .load_sets(cfg)?
        .into_iter()
        .map(|(kind, mut s)| {
            s.name = format!("{} (unseen)", s.name);
            (kind, s)
        })
        .collect())
}
