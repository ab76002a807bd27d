//! The data of the learned models: a validation stretch held out of the training split
//! with a spatial gap, the validation evaluation set made from it, thinning, place tuples,
//! and the check that no training or validation reading belongs to an evaluation set.
//!
//! The evaluation sets are never read here before training: [`check_disjoint`] runs at the
//! final evaluation, when the sets are loaded for it.

use std::collections::HashSet;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use radarloc_datasets::{EvalSetConfig, EvaluationSet, Reading, TrainingTuples, TupleConfig};
use radarloc_metric::PlaceTuples;

use crate::error::{ExperimentError, Result};

/// How the validation stretch is held out of the training split.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValidationConfig {
    /// Fraction of the first training traversal's readings (the last ones in time, one
    /// stretch of road) that anchor the validation stretch; 0: no validation.
    pub fraction: f64,
    /// Readings of every traversal within this distance of an anchor are validation
    /// readings (the other traversals' passes of the same stretch), metres.
    pub link_m: f64,
    /// Training readings are at least this far from every validation reading; readings
    /// in between are used by neither, metres.
    pub gap_m: f64,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            fraction: 0.1,
            link_m: 20.0,
            gap_m: 20.0,
        }
    }
}

impl ValidationConfig {
    /// Checks the values.
    pub fn validate(&self, experiment: &'static str) -> Result<()> {
        let bad = |message: String| ExperimentError::InvalidConfig {
            experiment,
            message,
        };
        if !(0.0..0.5).contains(&self.fraction) {
            return Err(bad(format!(
                "[validation] fraction {} must be in [0, 0.5)",
                self.fraction
            )));
        }
        if !(self.link_m >= 0.0 && self.gap_m >= 0.0) {
            return Err(bad(format!(
                "[validation] link_m {} and gap_m {} must be non-negative",
                self.link_m, self.gap_m
            )));
        }
        Ok(())
    }
}

/// Training readings split into training, validation and the gap between them.
#[derive(Debug, Clone, Default)]
pub struct Split {
    /// Readings to train on.
    pub train: Vec<Reading>,
    /// The validation stretch (every traversal's pass of it).
    pub val: Vec<Reading>,
    /// Readings in the gap, used by neither.
    pub gap: usize,
}

/// Splits training readings by place ([`ValidationConfig`]): the validation stretch is
/// anchored by the last `fraction` (by time) of the first traversal's readings and holds
/// every reading within `link_m` of an anchor; the training part holds every reading at
/// least `gap_m` from all validation readings.
pub fn split_validation(readings: &[Reading], cfg: &ValidationConfig) -> Split {
    let Some(first) = readings.first().map(|r| r.sequence_dir.clone()) else {
        return Split::default();
    };
    let mut own: Vec<&Reading> = readings
        .iter()
        .filter(|r| r.sequence_dir == first)
        .collect();
    own.sort_by_key(|r| r.timestamp.value);
    let n_held = (own.len() as f64 * cfg.fraction).round() as usize;
    if n_held == 0 {
        return Split {
            train: readings.to_vec(),
            ..Split::default()
        };
    }
    let anchors: Vec<[f64; 2]> = own[own.len() - n_held..].iter().map(|r| r.xy()).collect();
    let near = |p: [f64; 2], set: &[[f64; 2]], r: f64| {
        let r2 = r * r;
        set.iter()
            .any(|a| (a[0] - p[0]).powi(2) + (a[1] - p[1]).powi(2) <= r2)
    };
    let (val, rest): (Vec<Reading>, Vec<Reading>) = readings
        .iter()
        .cloned()
        .partition(|r| near(r.xy(), &anchors, cfg.link_m));
    let val_xy: Vec<[f64; 2]> = val.iter().map(Reading::xy).collect();
    // Strictly less than the gap is too near.
    let (gap, train): (Vec<Reading>, Vec<Reading>) = rest.into_iter().partition(|r| {
        let p = r.xy();
        val_xy
            .iter()
            .any(|a| (a[0] - p[0]).powi(2) + (a[1] - p[1]).powi(2) < cfg.gap_m * cfg.gap_m)
    });
    Split {
        train,
        val,
        gap: gap.len(),
    }
}

/// The validation evaluation set: the first traversal's validation readings as the map,
/// the other traversals' as queries (those with a map reading within the set radius).
pub fn validation_set(val: &[Reading], config: EvalSetConfig) -> Result<Option<EvaluationSet>> {
    let Some(first) = val.first().map(|r| r.sequence_dir.clone()) else {
        return Ok(None);
    };
    let (map, query): (Vec<Reading>, Vec<Reading>) =
        val.iter().cloned().partition(|r| r.sequence_dir == first);
    if map.is_empty() || query.is_empty() {
        return Ok(None);
    }
    let set = EvaluationSet::build("validation", &map, &query, config)?;
    Ok((!set.query.is_empty()).then_some(set))
}

/// `max` readings spread evenly along `readings` (all of them for `max` 0 or more than
/// there are).
pub fn thin(readings: &[Reading], max: usize) -> Vec<Reading> {
    if max == 0 || readings.len() <= max {
        return readings.to_vec();
    }
    (0..max)
        .map(|i| readings[i * readings.len() / max].clone())
        .collect()
}

/// The trainer's place tuples of `readings` (positives and non-negatives by distance).
pub fn place_tuples(readings: &[Reading], params: TupleConfig) -> Result<PlaceTuples> {
    let t = TrainingTuples::build(readings, params)?;
    Ok(PlaceTuples::new(
        t.tuples.iter().map(|x| x.positives.clone()).collect(),
        t.tuples.iter().map(|x| x.non_negatives.clone()).collect(),
    )?)
}

/// Planar positions of readings.
pub fn positions(readings: &[Reading]) -> Vec<[f64; 2]> {
    readings.iter().map(Reading::xy).collect()
}

/// Errors when a training or validation reading is also a map or query reading of an
/// evaluation set (same raw file).
pub fn check_disjoint(train: &[Reading], val: &[Reading], sets: &[EvaluationSet]) -> Result<()> {
    for set in sets {
        let files: HashSet<&PathBuf> = set.map.iter().chain(&set.query).map(|r| &r.path).collect();
        for (split, readings) in [("training", train), ("validation", val)] {
            if let Some(r) = readings.iter().find(|r| files.contains(&r.path)) {
                return Err(ExperimentError::SplitLeak {
                    reading: r.path.clone(),
                    split,
                    set: set.name.clone(),
                });
            }
        }
    }
    Ok(())
}

/// The validation readings and gap of a split, for reports.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct SplitSummary {
    /// Training readings (after thinning).
    pub train: usize,
    /// Validation readings.
    pub val: usize,
    /// Validation queries kept by the evaluation set's radius filter.
    pub val_queries: usize,
    /// Readings in the gap.
    pub gap: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use radarloc_datasets::{Sensor, TaggedTimestamp, TimeUnit};

    fn reading(seq: &str, t: i64, x: f64) -> Reading {
        let ts = TaggedTimestamp {
            value: t,
            unit: TimeUnit::Nanoseconds,
        };
        Reading {
            sensor: Sensor::Radar,
            timestamp: ts,
            pose_timestamp: ts,
            x,
            y: 0.0,
            path: PathBuf::from(format!("{seq}/{t}.png")),
            sequence_dir: PathBuf::from(seq),
            azimuths: None,
        }
    }

    /// Two traversals of a straight 1 km road, a reading every 2 m.
    fn road() -> Vec<Reading> {
        let mut r = Vec::new();
        for (k, seq) in ["A", "B"].iter().enumerate() {
            for i in 0..500 {
                r.push(reading(seq, i, 2.0 * i as f64 + k as f64 * 0.7));
            }
        }
        r
    }

    #[test]
    fn the_validation_stretch_is_the_end_of_the_road_with_a_gap() {
        let cfg = ValidationConfig::default();
        let s = split_validation(&road(), &cfg);
        assert_eq!(s.train.len() + s.val.len() + s.gap, 1000);
        // The last 10 % of A (x ≥ 900) and B's pass of it, linked within 20 m.
        let min_val = s.val.iter().map(|r| r.x).fold(f64::INFINITY, f64::min);
        assert!((878.0..=900.0).contains(&min_val), "{min_val}");
        // Every training reading at least 20 m from every validation reading.
        let min_gap = s
            .train
            .iter()
            .flat_map(|t| s.val.iter().map(move |v| (t.x - v.x).abs()))
            .fold(f64::INFINITY, f64::min);
        assert!(min_gap >= 20.0, "{min_gap}");
        assert!(s.gap >= 18, "{}", s.gap);
        // Both traversals are in the validation set, as map and queries.
        let set = validation_set(&s.val, EvalSetConfig::default())
            .unwrap()
            .unwrap();
        assert!(set
            .map
            .iter()
            .all(|r| r.sequence_dir == std::path::Path::new("A")));
        assert!(set.query.len() > 40, "{}", set.query.len());
        // No validation: everything trains.
        let none = split_validation(
            &road(),
            &ValidationConfig {
                fraction: 0.0,
                ..cfg
            },
        );
        assert_eq!((none.train.len(), none.val.len()), (1000, 0));
    }

    #[test]
    fn a_reading_shared_with_an_evaluation_set_is_a_leak() {
        let all = road();
        let (train, val) = (all[..400].to_vec(), all[450..500].to_vec());
        let set = EvaluationSet::build(
            "test",
            &all[600..700],
            &all[700..800],
            EvalSetConfig::default(),
        )
        .unwrap();
        check_disjoint(&train, &val, std::slice::from_ref(&set)).unwrap();
        // Validation readings as the map of an evaluation set.
        let leaky = EvaluationSet::build(
            "test",
            &all[470..480],
            &all[970..980],
            EvalSetConfig::default(),
        )
        .unwrap();
        let e = check_disjoint(&train, &val, &[leaky])
            .unwrap_err()
            .to_string();
        assert!(e.contains("validation") && e.contains("test"), "{e}");
    }

    #[test]
    fn thinning_keeps_readings_evenly() {
        let r = road();
        let t = thin(&r, 10);
        assert_eq!(t.len(), 10);
        assert_eq!(t[1].path, r[100].path);
        assert_eq!(thin(&r, 0).len(), 1000);
    }

    #[test]
    fn bad_validation_configs_are_refused() {
        let bad = ValidationConfig {
            fraction: 0.7,
            ..ValidationConfig::default()
        };
        assert!(bad
            .validate("train-radar")
            .unwrap_err()
            .to_string()
            .contains("fraction"));
    }
}
