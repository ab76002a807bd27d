//! Recall@N with the paper's protocol (`docs/paper.md`, "Protocol"):
//!
//! - query readings with no map reading within `query_filter_radius_m` (20 m) are removed;
//! - each remaining query is *localised at N* if any of its top-N retrieved map readings
//!   lies within `d` metres (inclusive) of the query's position, for each `d` in `radii_m`
//!   (5 m and 10 m);
//! - Recall@N = localised queries / remaining queries, for N = 1..=`max_n` (25).
//!
//! The rotated variant ("every query randomly rotated") is the same evaluation run on
//! descriptors or rankings the caller computed from rotated query inputs (see
//! [`crate::rotation`]); reports keep both side by side.

use serde::{Deserialize, Serialize};

use crate::error::{Result, RetrievalError};
use crate::geo::{distance, validate_positions, Position, PositionIndex};
use crate::knn::{DescriptorIndex, Descriptors};

/// Evaluation protocol parameters (paper defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecallConfig {
    /// Success radii `d` in metres.
    pub radii_m: Vec<f64>,
    /// Largest N of Recall@N.
    pub max_n: usize,
    /// Queries with no map reading this close are not evaluated.
    pub query_filter_radius_m: f64,
}

impl Default for RecallConfig {
    fn default() -> Self {
        Self {
            radii_m: vec![5.0, 10.0],
            max_n: 25,
            query_filter_radius_m: 20.0,
        }
    }
}

impl RecallConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.radii_m.is_empty() {
            return Err(RetrievalError::InvalidConfig {
                field: "radii_m",
                reason: "no radius given".into(),
            });
        }
        if let Some(r) = self.radii_m.iter().find(|r| !(r.is_finite() && **r > 0.0)) {
            return Err(RetrievalError::InvalidConfig {
                field: "radii_m",
                reason: format!("radius {r} is not a positive number of metres"),
            });
        }
        if self.max_n == 0 {
            return Err(RetrievalError::InvalidConfig {
                field: "max_n",
                reason: "must be at least 1".into(),
            });
        }
        let f = self.query_filter_radius_m;
        if !(f.is_finite() && f > 0.0) {
            return Err(RetrievalError::InvalidConfig {
                field: "query_filter_radius_m",
                reason: format!("{f} is not a positive number of metres"),
            });
        }
        Ok(())
    }
}

/// Recall@1..=max_n at one radius.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecallCurve {
    /// Success radius in metres.
    pub radius_m: f64,
    /// `recall[n - 1]` = Recall@n.
    pub recall: Vec<f64>,
}

impl RecallCurve {
    /// Recall@n (`n` from 1), if computed.
    pub fn at(&self, n: usize) -> Option<f64> {
        n.checked_sub(1).and_then(|i| self.recall.get(i).copied())
    }
}

/// The outcome of one evaluation (one method on one evaluation set).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecallResult {
    /// Queries given.
    pub num_queries: usize,
    /// Queries evaluated (with a map reading within the filter radius).
    pub num_evaluated: usize,
    /// One curve per radius, in config order.
    pub curves: Vec<RecallCurve>,
}

impl RecallResult {
    /// Recall@n at `radius_m` (matched to 1 mm), if computed.
    pub fn recall_at(&self, radius_m: f64, n: usize) -> Option<f64> {
        self.curves
            .iter()
            .find(|c| (c.radius_m - radius_m).abs() < 1e-3)
            .and_then(|c| c.at(n))
    }
}

/// Positions of one evaluation set's map and queries, with the evaluable queries found.
#[derive(Debug)]
pub struct RecallEvaluator {
    map_positions: Vec<Position>,
    query_positions: Vec<Position>,
    evaluable: Vec<usize>,
    config: RecallConfig,
}

impl RecallEvaluator {
    /// Validates the positions and finds the queries to evaluate.
    ///
    /// Errors: empty or non-finite positions, an invalid config, or no query with a map
    /// reading within the filter radius.
    pub fn new(
        map_positions: &[Position],
        query_positions: &[Position],
        config: RecallConfig,
    ) -> Result<Self> {
        config.validate()?;
        validate_positions("query positions", query_positions)?;
        let index = PositionIndex::new("map positions", map_positions)?;
        let evaluable: Vec<usize> = query_positions
            .iter()
            .enumerate()
            .filter(|(_, p)| index.has_within(p, config.query_filter_radius_m))
            .map(|(i, _)| i)
            .collect();
        if evaluable.is_empty() {
            return Err(RetrievalError::NoEvaluableQueries {
                num_queries: query_positions.len(),
                radius_m: config.query_filter_radius_m,
            });
        }
        Ok(Self {
            map_positions: map_positions.to_vec(),
            query_positions: query_positions.to_vec(),
            evaluable,
            config,
        })
    }

    /// Indices of the queries that are evaluated, ascending.
    pub fn evaluable_queries(&self) -> &[usize] {
        &self.evaluable
    }

    /// Number of map readings.
    pub fn num_map(&self) -> usize {
        self.map_positions.len()
    }

    /// Number of queries (evaluable or not).
    pub fn num_queries(&self) -> usize {
        self.query_positions.len()
    }

    /// The protocol parameters.
    pub fn config(&self) -> &RecallConfig {
        &self.config
    }

    /// Recall@N from one ranking (map indices, best first) per query, for *all* queries
    /// (rankings of non-evaluable queries are ignored and may be empty). A ranking shorter
    /// than N counts only what it has.
    pub fn evaluate_rankings(&self, rankings: &[Vec<usize>]) -> Result<RecallResult> {
        if rankings.len() != self.query_positions.len() {
            return Err(RetrievalError::CountMismatch {
                field: "rankings",
                len: rankings.len(),
                expected: self.query_positions.len(),
                per: "query",
            });
        }
        self.score(|q| rankings.get(q).map(Vec::as_slice).unwrap_or(&[]))
    }

    /// Recall@N of descriptors ranked by Euclidean distance with [`DescriptorIndex`]
    /// (`k = max_n`). Only the evaluable queries are searched.
    pub fn evaluate_descriptors(
        &self,
        map: &DescriptorIndex,
        queries: &Descriptors,
    ) -> Result<RecallResult> {
        if map.map().len() != self.map_positions.len() {
            return Err(RetrievalError::CountMismatch {
                field: "map descriptors",
                len: map.map().len(),
                expected: self.map_positions.len(),
                per: "map position",
            });
        }
        if queries.len() != self.query_positions.len() {
            return Err(RetrievalError::CountMismatch {
                field: "query descriptors",
                len: queries.len(),
                expected: self.query_positions.len(),
                per: "query position",
            });
        }
        let mut subset = Vec::with_capacity(self.evaluable.len() * queries.dim());
        for &q in &self.evaluable {
            subset.extend_from_slice(queries.row(q));
        }
        let subset = Descriptors::new("query descriptors", subset, queries.dim())?;
        let neighbours = map.search(&subset, self.config.max_n)?;
        let mut rankings = vec![Vec::new(); self.query_positions.len()];
        for (i, &q) in self.evaluable.iter().enumerate() {
            rankings[q] = neighbours.indices(i).to_vec();
        }
        self.evaluate_rankings(&rankings)
    }

    fn score<'a>(&self, ranking_of: impl Fn(usize) -> &'a [usize]) -> Result<RecallResult> {
        let max_n = self.config.max_n;
        let num_map = self.map_positions.len();
        // hits[r][n - 1] = queries first localised at rank n for radius r.
        let mut hits = vec![vec![0usize; max_n]; self.config.radii_m.len()];
        for &q in &self.evaluable {
            let ranking = ranking_of(q);
            let qp = &self.query_positions[q];
            for (r, &radius) in self.config.radii_m.iter().enumerate() {
                for (rank, &m) in ranking.iter().take(max_n).enumerate() {
                    let mp = self
                        .map_positions
                        .get(m)
                        .ok_or(RetrievalError::RankingIndex {
                            query: q,
                            index: m,
                            num_map,
                        })?;
                    if distance(qp, mp) <= radius {
                        hits[r][rank] += 1;
                        break;
                    }
                }
            }
            // Also reject out-of-range indices beyond max_n: a bad ranking is a bug upstream.
            if let Some(&m) = ranking.iter().find(|&&m| m >= num_map) {
                return Err(RetrievalError::RankingIndex {
                    query: q,
                    index: m,
                    num_map,
                });
            }
        }
        let total = self.evaluable.len() as f64;
        let curves = self
            .config
            .radii_m
            .iter()
            .zip(hits)
            .map(|(&radius_m, h)| {
                let mut cumulative = 0usize;
                let recall = h
                    .into_iter()
                    .map(|c| {
                        cumulative += c;
                        cumulative as f64 / total
                    })
                    .collect();
                RecallCurve { radius_m, recall }
            })
            .collect();
        Ok(RecallResult {
            num_queries: self.query_positions.len(),
            num_evaluated: self.evaluable.len(),
            curves,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Map on a line every 10 m; queries beside it.
    fn line_map() -> Vec<Position> {
        (0..10).map(|i| [10.0 * i as f64, 0.0]).collect()
    }

    #[test]
    fn recall_counts_first_hit_and_filters_far_queries() {
        let map = line_map();
        let queries = vec![
            [0.0, 3.0],   // q0: nearest map 0 at 3 m
            [50.0, 7.0],  // q1: nearest map 5 at 7 m (only within 10 m)
            [20.0, 0.0],  // q2: map 2 at 0 m
            [500.0, 0.0], // q3: 410 m from the map: filtered out
            [90.0, 19.0], // q4: 19 m from map 9: kept, never within 10 m
        ];
        let config = RecallConfig {
            max_n: 3,
            ..RecallConfig::default()
        };
        let eval = RecallEvaluator::new(&map, &queries, config).unwrap();
        assert_eq!(eval.evaluable_queries(), &[0, 1, 2, 4]);
        let rankings = vec![
            vec![0, 1, 2], // hit at rank 1 for both radii
            vec![9, 5, 4], // 5 m: never; 10 m: rank 2 (map 5 at 7 m)
            vec![7, 8, 2], // rank 3 for both
            vec![],        // filtered
            vec![9, 8, 7], // never
        ];
        let r = eval.evaluate_rankings(&rankings).unwrap();
        assert_eq!(r.num_queries, 5);
        assert_eq!(r.num_evaluated, 4);
        assert_eq!(r.curves[0].recall, vec![0.25, 0.25, 0.5]);
        assert_eq!(r.curves[1].recall, vec![0.25, 0.5, 0.75]);
        assert_eq!(r.recall_at(10.0, 2), Some(0.5));
        assert_eq!(r.recall_at(5.0, 4), None);
    }

    #[test]
    fn descriptor_evaluation_ranks_by_distance() {
        let map = line_map();
        // Descriptor of map i = [i]; query descriptors point at the right place for q0
        // and at a wrong place for q1.
        let map_desc = Descriptors::new("map", (0..10).map(|i| i as f32).collect(), 1).unwrap();
        let queries = vec![[30.0, 1.0], [60.0, 1.0]];
        let q_desc = Descriptors::new("q", vec![3.1, 0.2], 1).unwrap();
        let eval = RecallEvaluator::new(&map, &queries, RecallConfig::default()).unwrap();
        let index = DescriptorIndex::new(map_desc).unwrap();
        let r = eval.evaluate_descriptors(&index, &q_desc).unwrap();
        assert_eq!(r.recall_at(5.0, 1), Some(0.5));
        // q1's ranking is 0, 1, 2, ...: map 6 is its 7th neighbour.
        assert_eq!(r.recall_at(5.0, 6), Some(0.5));
        assert_eq!(r.recall_at(5.0, 7), Some(1.0));
        // k = 25 is clipped to the 10 map readings; the curve still has 25 points.
        assert_eq!(r.curves[0].recall.len(), 25);
        assert_eq!(r.recall_at(10.0, 25), Some(1.0));
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let map = line_map();
        assert!(matches!(
            RecallEvaluator::new(&map, &[[1000.0, 0.0]], RecallConfig::default()),
            Err(RetrievalError::NoEvaluableQueries { num_queries: 1, .. })
        ));
        assert!(matches!(
            RecallEvaluator::new(&[], &[[0.0, 0.0]], RecallConfig::default()),
            Err(RetrievalError::EmptySet {
                set: "map positions"
            })
        ));
        assert!(matches!(
            RecallEvaluator::new(&map, &[], RecallConfig::default()),
            Err(RetrievalError::EmptySet {
                set: "query positions"
            })
        ));
        let bad = RecallConfig {
            radii_m: vec![5.0, -1.0],
            ..RecallConfig::default()
        };
        assert!(matches!(
            RecallEvaluator::new(&map, &[[0.0, 0.0]], bad),
            Err(RetrievalError::InvalidConfig { .. })
        ));
        let eval = RecallEvaluator::new(&map, &[[0.0, 0.0]], RecallConfig::default()).unwrap();
        assert!(matches!(
            eval.evaluate_rankings(&[]),
            Err(RetrievalError::CountMismatch { .. })
        ));
        assert!(matches!(
            eval.evaluate_rankings(&[vec![0, 99]]),
            Err(RetrievalError::RankingIndex {
                query: 0,
                index: 99,
                num_map: 10
            })
        ));
        let q2 = Descriptors::new("q", vec![1.0, 2.0], 2).unwrap();
        let short_map =
            DescriptorIndex::new(Descriptors::new("m", vec![0.0; 6], 2).unwrap()).unwrap();
        assert!(matches!(
            eval.evaluate_descriptors(&short_map, &q2),
            Err(RetrievalError::CountMismatch {
                field: "map descriptors",
                len: 3,
                expected: 10,
                ..
            })
        ));
        let map3 = DescriptorIndex::new(Descriptors::new("m", vec![0.0; 30], 3).unwrap()).unwrap();
        assert!(matches!(
            eval.evaluate_descriptors(&map3, &q2),
            Err(RetrievalError::DimensionMismatch {
                map_dim: 3,
                query_dim: 2
            })
        ));
    }
}
