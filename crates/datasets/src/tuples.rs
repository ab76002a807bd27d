//! Training tuples and evaluation sets, saved as versioned JSON.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::geo::within_radius;
use crate::reading::Reading;
use crate::versioned::{common_root, load_json, parse_json, same_param, save_json, WithReadings};

/// Parameters of the training tuples (paper values in `Default`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TupleConfig {
    /// Other readings within this distance (m, inclusive) are positives.
    pub positive_radius_m: f64,
    /// Readings within this distance (m, inclusive) are not negatives.
    pub non_negative_radius_m: f64,
}

impl Default for TupleConfig {
    fn default() -> Self {
        TupleConfig {
            positive_radius_m: 5.0,
            non_negative_radius_m: 20.0,
        }
    }
}

impl TupleConfig {
    /// Radii finite, positive, and positive ≤ non-negative.
    pub fn validate(&self) -> Result<()> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.positive_radius_m) {
            return Err(DatasetError::InvalidConfig {
                field: "positive_radius_m",
                reason: format!("must be finite and > 0, got {}", self.positive_radius_m),
            });
        }
        if !ok(self.non_negative_radius_m) || self.non_negative_radius_m < self.positive_radius_m {
            return Err(DatasetError::InvalidConfig {
                field: "non_negative_radius_m",
                reason: format!(
                    "must be finite and >= positive_radius_m ({}), got {}",
                    self.positive_radius_m, self.non_negative_radius_m
                ),
            });
        }
        Ok(())
    }

    fn matches(&self, other: &TupleConfig) -> bool {
        same_param(self.positive_radius_m, other.positive_radius_m)
            && same_param(self.non_negative_radius_m, other.non_negative_radius_m)
    }
}

/// Neighbours of one reading (indices into [`TrainingTuples::readings`], ascending).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingTuple {
    /// Other readings within `positive_radius_m` (never the reading itself).
    pub positives: Vec<u32>,
    /// Readings within `non_negative_radius_m`, the reading itself included; every
    /// reading not listed here is a negative.
    pub non_negatives: Vec<u32>,
}

/// Training tuples of a set of readings: `tuples[i]` belongs to `readings[i]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingTuples {
    kind: String,
    version: u32,
    /// Parameters that made the tuples.
    pub params: TupleConfig,
    /// The readings.
    pub readings: Vec<Reading>,
    /// One tuple per reading.
    pub tuples: Vec<TrainingTuple>,
}

impl TrainingTuples {
    /// `kind` field of the file.
    pub const KIND: &'static str = "radarloc-training-tuples";
    /// Format version written and accepted (2: paths relative to the data root).
    pub const VERSION: u32 = 2;

    /// Builds the tuples with kiddo radius queries.
    pub fn build(readings: &[Reading], config: TupleConfig) -> Result<Self> {
        config.validate()?;
        let points: Vec<[f64; 2]> = readings.iter().map(Reading::xy).collect();
        let positives = within_radius(&points, &points, config.positive_radius_m)?;
        let non_negatives = within_radius(&points, &points, config.non_negative_radius_m)?;
        let tuples = positives
            .into_iter()
            .zip(non_negatives)
            .enumerate()
            .map(|(i, (mut pos, non_neg))| {
                pos.retain(|&j| j as usize != i);
                TrainingTuple {
                    positives: pos,
                    non_negatives: non_neg,
                }
            })
            .collect();
        Ok(TrainingTuples {
            kind: Self::KIND.to_string(),
            version: Self::VERSION,
            params: config,
            readings: readings.to_vec(),
            tuples,
        })
    }

    /// Number of readings.
    pub fn len(&self) -> usize {
        self.readings.len()
    }

    /// Whether there is no reading.
    pub fn is_empty(&self) -> bool {
        self.readings.is_empty()
    }

    /// Writes the tuples as versioned JSON (atomically and durably), the readings' paths
    /// relative to `data_root`, which must hold the file and every reading. A file already
    /// holding the same content is left untouched; returns whether the file was written.
    pub fn save_in_root(&self, path: &Path, data_root: &Path) -> Result<bool> {
        save_json(path, self, data_root)
    }

    /// [`TrainingTuples::save_in_root`] with the data root taken as the deepest folder
    /// holding the file and every reading (for a file under `<root>/prepared/`: `<root>`).
    pub fn save(&self, path: &Path) -> Result<bool> {
        self.save_in_root(path, &common_root(path, self)?)
    }

    /// Reads tuples saved by [`TrainingTuples::save`], their paths resolved against the
    /// data root the file lies in; a file of another version (version 1 stored paths as
    /// given, not relative to the root: run `prepare` again), or made with other parameters
    /// than `expected`, is an error.
    pub fn load(path: &Path, expected: &TupleConfig) -> Result<Self> {
        let t: TrainingTuples = load_json(path, Self::KIND, Self::VERSION)?;
        t.checked(path, expected)
    }

    /// [`TrainingTuples::load`] on the file's text held in memory; `path` is where the file
    /// lies (it locates the data root) and names it in messages.
    pub fn from_json(text: &str, path: &Path, expected: &TupleConfig) -> Result<Self> {
        let t: TrainingTuples = parse_json(text, path, Self::KIND, Self::VERSION)?;
        t.checked(path, expected)
    }

    fn checked(self, path: &Path, expected: &TupleConfig) -> Result<Self> {
        if !self.params.matches(expected) {
            return Err(DatasetError::ParamsMismatch {
                path: path.to_path_buf(),
                found: format!("{:?}", self.params),
                requested: format!("{expected:?}"),
            });
        }
        self.check_consistent(path)?;
        Ok(self)
    }

    fn check_consistent(&self, path: &Path) -> Result<()> {
        let n = self.readings.len();
        let bad = self.tuples.len() != n
            || self
                .tuples
                .iter()
                .flat_map(|t| t.positives.iter().chain(&t.non_negatives))
                .any(|&j| j as usize >= n);
        if bad {
            return Err(DatasetError::InvalidInput(format!(
                "{}: tuples do not match the {n} readings (count or index out of range)",
                path.display()
            )));
        }
        Ok(())
    }
}

/// Parameters of an evaluation set (paper value in `Default`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSetConfig {
    /// Queries with no map reading within this distance (m, inclusive) are removed.
    pub query_map_radius_m: f64,
}

impl Default for EvalSetConfig {
    fn default() -> Self {
        EvalSetConfig {
            query_map_radius_m: 20.0,
        }
    }
}

impl EvalSetConfig {
    /// Radius finite and positive.
    pub fn validate(&self) -> Result<()> {
        if !(self.query_map_radius_m.is_finite() && self.query_map_radius_m > 0.0) {
            return Err(DatasetError::InvalidConfig {
                field: "query_map_radius_m",
                reason: format!("must be finite and > 0, got {}", self.query_map_radius_m),
            });
        }
        Ok(())
    }
}

/// A named evaluation set: the map traversal's readings and the query traversal's
/// readings that have a map reading within `query_map_radius_m`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSet {
    kind: String,
    version: u32,
    /// Name (e.g. `sejong`, `kaist`, `riverside`, `robotcar`).
    pub name: String,
    /// Parameters that made the set.
    pub params: EvalSetConfig,
    /// Map (database) readings.
    pub map: Vec<Reading>,
    /// Query readings kept.
    pub query: Vec<Reading>,
    /// Number of query readings removed (no map reading near enough).
    pub dropped_queries: usize,
}

impl EvaluationSet {
    /// `kind` field of the file.
    pub const KIND: &'static str = "radarloc-evaluation-set";
    /// Format version written and accepted (2: paths relative to the data root).
    pub const VERSION: u32 = 2;

    /// Builds the set: keeps every map reading and the queries with a map reading within
    /// `query_map_radius_m`.
    pub fn build(
        name: &str,
        map: &[Reading],
        query: &[Reading],
        config: EvalSetConfig,
    ) -> Result<Self> {
        config.validate()?;
        let map_xy: Vec<[f64; 2]> = map.iter().map(Reading::xy).collect();
        let query_xy: Vec<[f64; 2]> = query.iter().map(Reading::xy).collect();
        let near = within_radius(&map_xy, &query_xy, config.query_map_radius_m)?;
        let kept: Vec<Reading> = query
            .iter()
            .zip(&near)
            .filter(|(_, n)| !n.is_empty())
            .map(|(q, _)| q.clone())
            .collect();
        Ok(EvaluationSet {
            kind: Self::KIND.to_string(),
            version: Self::VERSION,
            name: name.to_string(),
            params: config,
            map: map.to_vec(),
            dropped_queries: query.len() - kept.len(),
            query: kept,
        })
    }

    /// Writes the set as versioned JSON (atomically and durably), the readings' paths
    /// relative to `data_root`, which must hold the file and every reading. A file already
    /// holding the same content is left untouched; returns whether the file was written.
    pub fn save_in_root(&self, path: &Path, data_root: &Path) -> Result<bool> {
        save_json(path, self, data_root)
    }

    /// [`EvaluationSet::save_in_root`] with the data root taken as the deepest folder
    /// holding the file and every reading (for a file under `<root>/prepared/`: `<root>`).
    pub fn save(&self, path: &Path) -> Result<bool> {
        self.save_in_root(path, &common_root(path, self)?)
    }

    /// Reads a set saved by [`EvaluationSet::save`], its paths resolved against the data
    /// root the file lies in; a file of another version (version 1 stored paths as given:
    /// run `prepare` again), or made with other parameters than `expected`, is an error.
    pub fn load(path: &Path, expected: &EvalSetConfig) -> Result<Self> {
        let s: EvaluationSet = load_json(path, Self::KIND, Self::VERSION)?;
        s.checked(path, expected)
    }

    /// [`EvaluationSet::load`] on the file's text held in memory; `path` is where the file
    /// lies (it locates the data root) and names it in messages.
    pub fn from_json(text: &str, path: &Path, expected: &EvalSetConfig) -> Result<Self> {
        let s: EvaluationSet = parse_json(text, path, Self::KIND, Self::VERSION)?;
        s.checked(path, expected)
    }

    fn checked(self, path: &Path, expected: &EvalSetConfig) -> Result<Self> {
        if !same_param(self.params.query_map_radius_m, expected.query_map_radius_m) {
            return Err(DatasetError::ParamsMismatch {
                path: path.to_path_buf(),
                found: format!("{:?}", self.params),
                requested: format!("{expected:?}"),
            });
        }
        Ok(self)
    }
}

impl WithReadings for TrainingTuples {
    fn readings_mut(&mut self) -> Vec<&mut Reading> {
        self.readings.iter_mut().collect()
    }
}

impl WithReadings for EvaluationSet {
    fn readings_mut(&mut self) -> Vec<&mut Reading> {
        self.map.iter_mut().chain(self.query.iter_mut()).collect()
    }
}
