//! Approximate k-nearest-neighbour search for maps larger than exact search serves well:
//! an HNSW graph (the `instant-distance` crate) over the map descriptors, whose candidates
//! are re-ranked by the exact squared distance of [`crate::knn`] (`Σ (q_i − m_i)²` in f64,
//! ties to the lower map index), so that every distance returned is exact and only the
//! candidate list is approximate.
//!
//! [`crate::DescriptorIndex`] stays the default everywhere; this index is an option. The
//! graph keeps 32 neighbours per node on the upper layers and 64 on the bottom one (the
//! crate's fixed `M`), one 24-byte handle per map row, and shares the map's descriptors
//! instead of copying them. Its build runs on the rayon pool; with more than one thread
//! the graph (and so, rarely, a result) may differ between two builds of the same map.
//!
//! ```
//! use radarloc_retrieval::{AnnConfig, ApproximateIndex, Descriptors};
//! let map = Descriptors::new("map descriptors", vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0], 2)?;
//! let index = ApproximateIndex::new(map, AnnConfig::default())?;
//! let query = Descriptors::new("query descriptors", vec![0.9, 0.1], 2)?;
//! let hits = index.search(&query, 2)?;
//! assert_eq!(hits[0][0].index, 1);
//! # Ok::<(), radarloc_retrieval::RetrievalError>(())
//! ```

use std::sync::Arc;

use instant_distance::{Builder, Hnsw, Point, Search};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RetrievalError};
use crate::knn::Descriptors;

/// Build and search parameters of [`ApproximateIndex`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AnnConfig {
    /// Candidate list length while inserting (HNSW `efConstruction`): higher builds a
    /// better graph, more slowly.
    pub ef_construction: usize,
    /// Candidate list length of a search (HNSW `ef`); also the largest `k` a search
    /// returns.
    pub ef_search: usize,
    /// Seed of the layer assignment.
    pub seed: u64,
}

impl Default for AnnConfig {
    /// `ef_construction` 40, `ef_search` 32: recall@1 against exact search 1.000 on the
    /// benchmark's synthetic descriptors (`benches/ann.rs`) at 10⁵ and 10⁶ map entries,
    /// a lone query under 1 ms at both on 2 cores.
    fn default() -> Self {
        Self {
            ef_construction: 40,
            ef_search: 32,
            seed: 0,
        }
    }
}

impl AnnConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        for (field, value) in [
            ("ef_construction", self.ef_construction),
            ("ef_search", self.ef_search),
        ] {
            if value == 0 {
                return Err(RetrievalError::InvalidConfig {
                    field,
                    reason: "must be at least 1".into(),
                });
            }
        }
        Ok(())
    }
}

/// One neighbour: the map row and its exact Euclidean distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Map row.
    pub index: usize,
    /// Euclidean distance (not squared), computed as [`crate::knn`] does.
    pub distance: f32,
}

/// A map row as the graph sees it: the shared descriptors and the row number.
#[derive(Clone)]
struct Row {
    data: Arc<[f32]>,
    dim: u32,
    row: u32,
}

impl Row {
    fn values(&self) -> &[f32] {
        let (d, r) = (self.dim as usize, self.row as usize);
        &self.data[r * d..(r + 1) * d]
    }
}

impl Point for Row {
    fn distance(&self, other: &Self) -> f32 {
        squared_distance_f32(self.values(), other.values())
    }
}

/// `Σ (a_i − b_i)²` in f32, in 16 independent lanes so that the compiler vectorises it.
fn squared_distance_f32(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 16;
    let mut acc = [0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| (x - y) * (x - y))
        .sum();
    for (xa, xb) in ca.zip(cb) {
        for i in 0..LANES {
            let d = xa[i] - xb[i];
            acc[i] += d * d;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// The exact squared distance of the exact index (f64 accumulation).
fn squared_distance_f64(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = f64::from(x) - f64::from(y);
            d * d
        })
        .sum()
}

/// An HNSW index over a fixed set of map descriptors.
pub struct ApproximateIndex {
    data: Arc<[f32]>,
    dim: usize,
    len: usize,
    graph: Hnsw<Row>,
    /// Map row of each graph node.
    rows_of_nodes: Vec<u32>,
    config: AnnConfig,
}

impl std::fmt::Debug for ApproximateIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ApproximateIndex")
            .field("len", &self.len)
            .field("dim", &self.dim)
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl ApproximateIndex {
    /// Builds the graph over `map` (in parallel on the rayon pool).
    ///
    /// Errors: an invalid config, or more than `u32::MAX − 1` rows.
    pub fn new(map: Descriptors, config: AnnConfig) -> Result<Self> {
        config.validate()?;
        let (len, dim) = (map.len(), map.dim());
        if u32::try_from(len).map_or(true, |n| n == u32::MAX) || u32::try_from(dim).is_err() {
            return Err(RetrievalError::MapTooLarge { rows: len });
        }
        let data: Arc<[f32]> = map.as_slice().into();
        drop(map);
        let points: Vec<Row> = (0..len as u32)
            .map(|row| Row {
                data: Arc::clone(&data),
                dim: dim as u32,
                row,
            })
            .collect();
        let (graph, nodes) = Builder::default()
            .ef_construction(config.ef_construction)
            .ef_search(config.ef_search)
            .seed(config.seed)
            .build_hnsw(points);
        let mut rows_of_nodes = vec![0u32; len];
        for (row, node) in nodes.iter().enumerate() {
            rows_of_nodes[node.into_inner() as usize] = row as u32;
        }
        Ok(Self {
            data,
            dim,
            len,
            graph,
            rows_of_nodes,
            config,
        })
    }

    /// Number of map rows.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false: an empty map is rejected by [`Descriptors`].
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Descriptor dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The parameters it was built with.
    pub fn config(&self) -> &AnnConfig {
        &self.config
    }

    /// The `k` nearest map rows found for each query (all of them for a map smaller than
    /// `k`), nearest first by exact distance, ties to the lower row. Queries run in
    /// parallel.
    ///
    /// Errors: `k == 0` or `k > ef_search`, or queries of another dimension than the map.
    pub fn search(&self, queries: &Descriptors, k: usize) -> Result<Vec<Vec<Hit>>> {
        if queries.dim() != self.dim {
            return Err(RetrievalError::DimensionMismatch {
                map_dim: self.dim,
                query_dim: queries.dim(),
            });
        }
        if k == 0 || k > self.config.ef_search {
            return Err(RetrievalError::InvalidConfig {
                field: "k",
                reason: format!(
                    "{k} neighbours asked of an approximate index searching {} candidates (ef_search): \
                     ask for 1 to {} or build it with a larger ef_search",
                    self.config.ef_search, self.config.ef_search
                ),
            });
        }
        Ok((0..queries.len())
            .into_par_iter()
            .map_init(Search::default, |search, q| {
                self.search_one(queries.row(q), k, search)
            })
            .collect())
    }

    fn search_one(&self, query: &[f32], k: usize, search: &mut Search) -> Vec<Hit> {
        let point = Row {
            data: query.into(),
            dim: self.dim as u32,
            row: 0,
        };
        let mut hits: Vec<(f64, usize)> = self
            .graph
            .search(&point, search)
            .map(|item| {
                let row = self.rows_of_nodes[item.pid.into_inner() as usize] as usize;
                let values = &self.data[row * self.dim..(row + 1) * self.dim];
                (squared_distance_f64(query, values), row)
            })
            .collect();
        hits.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        hits.truncate(k);
        hits.into_iter()
            .map(|(d, index)| Hit {
                index,
                distance: d.sqrt() as f32,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::knn::brute_force_knn;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn gauss(rng: &mut ChaCha8Rng) -> f32 {
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        ((-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
    }

    /// `normalise(B z + noise)` appended to `out`.
    fn embed(basis: &[f32], z: &[f32], rng: &mut ChaCha8Rng, out: &mut Vec<f32>) {
        let start = out.len();
        for b in basis.chunks_exact(z.len()) {
            let v: f32 = b.iter().zip(z).map(|(b, z)| b * z).sum();
            out.push(v + 0.05 * gauss(rng));
        }
        let norm = out[start..].iter().map(|v| v * v).sum::<f32>().sqrt();
        out[start..].iter_mut().for_each(|v| *v /= norm);
    }

    /// Unit-norm descriptors near a random 8-d subspace of R^64, and queries that are
    /// noisy copies of map rows (revisits).
    fn clustered(n: usize, nq: usize, seed: u64) -> (Descriptors, Descriptors) {
        let (dim, latent) = (64, 8);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let basis: Vec<f32> = (0..dim * latent).map(|_| gauss(&mut rng)).collect();
        let zs: Vec<Vec<f32>> = (0..n)
            .map(|_| (0..latent).map(|_| gauss(&mut rng)).collect())
            .collect();
        let mut map = Vec::with_capacity(n * dim);
        for z in &zs {
            embed(&basis, z, &mut rng, &mut map);
        }
        let mut queries = Vec::with_capacity(nq * dim);
        for q in 0..nq {
            let z: Vec<f32> = zs[(q * 7919) % n]
                .iter()
                .map(|v| v + 0.05 * gauss(&mut rng))
                .collect();
            embed(&basis, &z, &mut rng, &mut queries);
        }
        (
            Descriptors::new("map descriptors", map, dim).unwrap(),
            Descriptors::new("query descriptors", queries, dim).unwrap(),
        )
    }

    #[test]
    fn agrees_with_exact_search_on_clustered_descriptors() {
        let (map, queries) = clustered(4000, 300, 3);
        let exact = brute_force_knn(&map, &queries, 5).unwrap();
        let index = ApproximateIndex::new(map, AnnConfig::default()).unwrap();
        let hits = index.search(&queries, 5).unwrap();
        assert_eq!(hits.len(), 300);
        let mut same = 0;
        for (q, h) in hits.iter().enumerate() {
            assert_eq!(h.len(), 5);
            assert!(h.windows(2).all(|w| w[0].distance <= w[1].distance));
            if h[0].index == exact.indices(q)[0] {
                // The distance is the exact one, not an approximation of it.
                assert_eq!(h[0].distance, exact.distances(q)[0]);
                same += 1;
            }
        }
        let recall = same as f64 / 300.0;
        assert!(recall >= 0.99, "recall@1 {recall}");
    }

    #[test]
    fn small_maps_rank_everything_and_bad_requests_are_errors() {
        let map = Descriptors::new("map descriptors", vec![0.0, 3.0, 1.0, 2.0], 1).unwrap();
        let index = ApproximateIndex::new(map, AnnConfig::default()).unwrap();
        let q = Descriptors::new("query descriptors", vec![1.9], 1).unwrap();
        let hits = index.search(&q, 10).unwrap();
        let order: Vec<usize> = hits[0].iter().map(|h| h.index).collect();
        assert_eq!(order, [3, 2, 1, 0]);
        assert!((hits[0][0].distance - 0.1).abs() < 1e-6);

        let too_many = AnnConfig::default().ef_search + 1;
        let e = index.search(&q, too_many).unwrap_err().to_string();
        assert!(e.contains("ef_search"), "{e}");
        let q2 = Descriptors::new("query descriptors", vec![1.0, 2.0], 2).unwrap();
        assert!(matches!(
            index.search(&q2, 1),
            Err(RetrievalError::DimensionMismatch { .. })
        ));
        let bad = AnnConfig {
            ef_search: 0,
            ..AnnConfig::default()
        };
        let map = Descriptors::new("map descriptors", vec![0.0], 1).unwrap();
        assert!(ApproximateIndex::new(map, bad).is_err());
    }

    #[test]
    fn the_vectorised_distance_matches_the_plain_sum() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for dim in [1, 15, 16, 17, 256, 259] {
            let a: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let fast = f64::from(squared_distance_f32(&a, &b));
            let slow = squared_distance_f64(&a, &b);
            assert!(
                (fast - slow).abs() <= 1e-5 * slow.max(1.0),
                "{dim}: {fast} {slow}"
            );
        }
    }
}
