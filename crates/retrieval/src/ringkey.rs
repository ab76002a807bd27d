//! The Ring key baseline: the mean of each range ring of the 40 × 120 image (a 40-d,
//! rotation-invariant key), nearest neighbours by L2 in a kiddo k-d tree.
//!
//! **Ties:** results are ordered by (squared distance, map index). Where several map keys
//! tie exactly at the cut, which of them kiddo returns is unspecified.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use crate::error::{Result, RetrievalError};
use crate::grid::{PolarGrid, RINGS};

/// Ring keys of the map scans in a k-d tree.
pub struct RingKeyIndex {
    keys: Vec<[f32; RINGS]>,
    tree: ImmutableKdTree<f32, RINGS>,
}

impl std::fmt::Debug for RingKeyIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RingKeyIndex")
            .field("len", &self.keys.len())
            .finish()
    }
}

impl RingKeyIndex {
    /// Ring keys of `map` (errors on an empty map).
    pub fn new(map: &[PolarGrid]) -> Result<Self> {
        if map.is_empty() {
            return Err(RetrievalError::EmptySet { set: "map images" });
        }
        let keys: Vec<[f32; RINGS]> = map.iter().map(PolarGrid::ring_key).collect();
        let tree = ImmutableKdTree::new_from_slice(&keys).map_err(|e| RetrievalError::Tree {
            set: "map ring keys",
            reason: e.to_string(),
        })?;
        Ok(Self { keys, tree })
    }

    /// Number of map scans.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Always false (empty maps are rejected).
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The `n` nearest map keys (all if the map is smaller) as (squared distance, index).
    pub fn nearest(&self, key: &[f32; RINGS], n: usize) -> Vec<(f32, usize)> {
        let Some(n) = NonZeroUsize::new(n.min(self.keys.len())) else {
            return Vec::new();
        };
        let mut found: Vec<(f32, usize)> = self
            .tree
            .query(key)
            .nearest_n::<SquaredEuclidean<f32>>(n)
            .execute()
            .into_iter()
            .map(|r| (r.distance, r.item as usize))
            .collect();
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        found
    }

    /// Ring-key rankings (top `n` map indices) of every query.
    pub fn rankings(&self, queries: &[PolarGrid], n: usize) -> Result<Vec<Vec<usize>>> {
        if queries.is_empty() {
            return Err(RetrievalError::EmptySet {
                set: "query images",
            });
        }
        Ok(queries
            .par_iter()
            .map(|q| {
                self.nearest(&q.ring_key(), n)
                    .into_iter()
                    .map(|(_, i)| i)
                    .collect()
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::SECTORS;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_grid(rng: &mut ChaCha8Rng) -> PolarGrid {
        let data = (0..RINGS * SECTORS)
            .map(|_| rng.random_range(0.0f32..1.0))
            .collect();
        PolarGrid::new("test", 0, data, RINGS, SECTORS).unwrap()
    }

    fn brute_force(map: &[PolarGrid], q: &PolarGrid, n: usize) -> Vec<usize> {
        let qk = q.ring_key();
        let mut d: Vec<(f32, usize)> = map
            .iter()
            .enumerate()
            .map(|(i, m)| {
                (
                    m.ring_key()
                        .iter()
                        .zip(&qk)
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum(),
                    i,
                )
            })
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        d.into_iter().take(n).map(|(_, i)| i).collect()
    }

    #[test]
    fn tree_matches_brute_force_and_ignores_rotation() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let map: Vec<PolarGrid> = (0..300).map(|_| random_grid(&mut rng)).collect();
        let queries: Vec<PolarGrid> = (0..20).map(|_| random_grid(&mut rng)).collect();
        let index = RingKeyIndex::new(&map).unwrap();
        let ranked = index.rankings(&queries, 10).unwrap();
        for (q, r) in queries.iter().zip(&ranked) {
            assert_eq!(r, &brute_force(&map, q, 10));
        }
        // A map scan queried rotated finds itself first.
        let rotated = vec![map[42].rolled(37)];
        assert_eq!(index.rankings(&rotated, 1).unwrap()[0], vec![42]);
        assert_eq!(index.nearest(&map[0].ring_key(), 1000).len(), 300);
    }

    #[test]
    fn duplicate_keys_and_empty_sets() {
        // Hundreds of identical (all-zero) scans, as a stationary or blind sensor gives.
        let zero = PolarGrid::new("m", 0, vec![0.0; RINGS * SECTORS], RINGS, SECTORS).unwrap();
        let mut map = vec![zero.clone(); 400];
        map.push(PolarGrid::new("m", 0, vec![1.0; RINGS * SECTORS], RINGS, SECTORS).unwrap());
        let index = RingKeyIndex::new(&map).unwrap();
        let r = index.nearest(&zero.ring_key(), 5);
        assert_eq!(r.len(), 5);
        assert!(r.iter().all(|&(d, i)| d == 0.0 && i < 400));
        assert_eq!(index.nearest(&[1.0; RINGS], 1)[0].1, 400);
        assert!(matches!(
            RingKeyIndex::new(&[]),
            Err(RetrievalError::EmptySet { set: "map images" })
        ));
        assert!(matches!(
            index.rankings(&[], 5),
            Err(RetrievalError::EmptySet {
                set: "query images"
            })
        ));
    }
}
