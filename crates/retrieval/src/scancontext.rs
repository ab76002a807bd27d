//! The ScanContext baseline on the 40 × 120 polar image.
//!
//! Distance between scans `q` and `m` (Kim & Kim 2018, as used in the paper):
//! `1 − max_s mean_{c ∈ C(s)} cos(q_c, m_{(c+s) mod 120})`, where `q_c` is column `c`
//! (a 40-vector over range), `s` runs over all 120 column shifts and `C(s)` holds the
//! columns non-empty (non-zero) in both `q` and the shifted `m`. A shift with no common
//! non-empty column has similarity 0 (distance 1). Retrieval takes the top
//! `candidates` (50) map scans by ring key ([`crate::ringkey`]) and re-ranks them by this
//! distance; ties are broken by map index.
//!
//! **Cost.** Each query costs `candidates × 120 shifts × 120 columns × 40 rings` ≈ 29 M
//! multiply-adds. Columns are normalised once (map columns at index time), which turns all
//! shift-wise cosines of one query against all its candidates into a single GEMM: the
//! 120 × 40 normalised query columns times the 40 × (120 · candidates) normalised candidate
//! columns gives every column-pair cosine; the similarity at shift `s` is then the sum of
//! one wrapped diagonal, and the count of columns non-empty in both is a popcount of two
//! 120-bit masks. Queries run in parallel.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RetrievalError};
use crate::grid::{PolarGrid, RINGS, SECTORS};
use crate::ringkey::RingKeyIndex;

/// ScanContext re-ranking parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanContextConfig {
    /// Ring-key candidates re-ranked per query.
    pub candidates: usize,
}

impl Default for ScanContextConfig {
    fn default() -> Self {
        Self { candidates: 50 }
    }
}

/// ScanContext distance of one pair and the shift that achieves it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanContextMatch {
    /// `1 − best mean cosine`, in `[0, 2]`.
    pub distance: f32,
    /// The best shift `s` (query column `c` matches map column `(c + s) % 120`).
    pub shift: usize,
}

/// Reference ScanContext distance by direct loops (slow; for tests and single pairs).
pub fn scancontext_distance(query: &PolarGrid, map: &PolarGrid) -> ScanContextMatch {
    let column = |g: &PolarGrid, c: usize| -> Vec<f64> {
        (0..RINGS).map(|r| f64::from(g.get(r, c))).collect()
    };
    let q: Vec<Vec<f64>> = (0..SECTORS).map(|c| column(query, c)).collect();
    let m: Vec<Vec<f64>> = (0..SECTORS).map(|c| column(map, c)).collect();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut best = (f64::NEG_INFINITY, 0usize);
    for s in 0..SECTORS {
        let (mut sum, mut count) = (0f64, 0usize);
        for c in 0..SECTORS {
            let (a, b) = (&q[c], &m[(c + s) % SECTORS]);
            let (na, nb) = (norm(a), norm(b));
            if na > 0.0 && nb > 0.0 {
                sum += a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>() / (na * nb);
                count += 1;
            }
        }
        let sim = if count == 0 { 0.0 } else { sum / count as f64 };
        if sim > best.0 {
            best = (sim, s);
        }
    }
    ScanContextMatch {
        distance: (1.0 - best.0) as f32,
        shift: best.1,
    }
}

/// Map scans prepared for ScanContext retrieval: ring-key tree, unit-norm columns and
/// non-empty column masks.
#[derive(Debug)]
pub struct ScanContextIndex {
    ring: RingKeyIndex,
    /// Per map scan: 120 columns × 40 rings, each column unit-norm (or zero if empty).
    columns: Vec<f32>,
    masks: Vec<u128>,
    config: ScanContextConfig,
}

const COLUMN_BLOCK: usize = SECTORS * RINGS;
const MASK_120: u128 = (1u128 << SECTORS) - 1;

/// Unit-norm columns (column-major: column `c` at `[c * 40..(c + 1) * 40]`) and the
/// non-empty mask (bit `c` set when column `c` has a non-zero norm).
fn normalised_columns(g: &PolarGrid, out: &mut [f32]) -> u128 {
    let mut mask = 0u128;
    let data = g.as_slice();
    for c in 0..SECTORS {
        let col = &mut out[c * RINGS..(c + 1) * RINGS];
        for (r, v) in col.iter_mut().enumerate() {
            *v = data[r * SECTORS + c];
        }
        let norm = col
            .iter()
            .map(|v| f64::from(*v) * f64::from(*v))
            .sum::<f64>()
            .sqrt();
        if norm > 0.0 {
            mask |= 1u128 << c;
            let inv = (1.0 / norm) as f32;
            col.iter_mut().for_each(|v| *v *= inv);
        }
    }
    mask
}

/// `mask` rotated so that bit `c` of the result is bit `(c + s) % 120` of `mask`.
fn rotate_mask(mask: u128, s: usize) -> u128 {
    if s == 0 {
        mask
    } else {
        ((mask >> s) | (mask << (SECTORS - s))) & MASK_120
    }
}

impl ScanContextIndex {
    /// Prepares `map` (errors on an empty map or `candidates == 0`).
    pub fn new(map: &[PolarGrid], config: ScanContextConfig) -> Result<Self> {
        if config.candidates == 0 {
            return Err(RetrievalError::InvalidConfig {
                field: "candidates",
                reason: "must be at least 1".into(),
            });
        }
        let ring = RingKeyIndex::new(map)?;
        let mut columns = vec![0f32; map.len() * COLUMN_BLOCK];
        let masks = columns
            .par_chunks_mut(COLUMN_BLOCK)
            .zip(map.par_iter())
            .map(|(out, g)| normalised_columns(g, out))
            .collect();
        Ok(Self {
            ring,
            columns,
            masks,
            config,
        })
    }

    /// Number of map scans.
    pub fn len(&self) -> usize {
        self.masks.len()
    }

    /// Always false (empty maps are rejected).
    pub fn is_empty(&self) -> bool {
        self.masks.is_empty()
    }

    /// The ring-key index (for the Ring key baseline without re-ranking).
    pub fn ring_keys(&self) -> &RingKeyIndex {
        &self.ring
    }

    /// Ring-key rankings: the top `n` map scans by ring key alone (no re-ranking).
    pub fn ring_key_rankings(&self, queries: &[PolarGrid], n: usize) -> Result<Vec<Vec<usize>>> {
        self.ring.rankings(queries, n)
    }

    /// ScanContext rankings: the top `candidates` by ring key re-ranked by ScanContext
    /// distance, truncated to `n`.
    pub fn rankings(&self, queries: &[PolarGrid], n: usize) -> Result<Vec<Vec<usize>>> {
        Ok(self
            .ranked_matches(queries)?
            .into_iter()
            .map(|r| r.into_iter().take(n).map(|(i, _)| i).collect())
            .collect())
    }

    /// For every query, its re-ranked candidates as (map index, match), best first.
    pub fn ranked_matches(
        &self,
        queries: &[PolarGrid],
    ) -> Result<Vec<Vec<(usize, ScanContextMatch)>>> {
        if queries.is_empty() {
            return Err(RetrievalError::EmptySet {
                set: "query images",
            });
        }
        Ok(queries
            .par_iter()
            .map_init(Workspace::default, |ws, q| {
                let candidates: Vec<usize> = self
                    .ring
                    .nearest(&q.ring_key(), self.config.candidates)
                    .into_iter()
                    .map(|(_, i)| i)
                    .collect();
                let mut scored: Vec<(usize, ScanContextMatch)> = candidates
                    .iter()
                    .copied()
                    .zip(self.matches(q, &candidates, ws))
                    .collect();
                scored.sort_by(|a, b| a.1.distance.total_cmp(&b.1.distance).then(a.0.cmp(&b.0)));
                scored
            })
            .collect())
    }

    /// ScanContext matches of `query` against the given map scans (fast path).
    /// Panics if an index is out of range (callers pass indices from the ring-key tree).
    fn matches(
        &self,
        query: &PolarGrid,
        candidates: &[usize],
        ws: &mut Workspace,
    ) -> Vec<ScanContextMatch> {
        let nc = candidates.len();
        ws.query.resize(COLUMN_BLOCK, 0.0);
        let q_mask = normalised_columns(query, &mut ws.query);
        ws.gathered.resize(nc * COLUMN_BLOCK, 0.0);
        for (dst, &m) in ws.gathered.chunks_exact_mut(COLUMN_BLOCK).zip(candidates) {
            dst.copy_from_slice(&self.columns[m * COLUMN_BLOCK..(m + 1) * COLUMN_BLOCK]);
        }
        // cos[c][j * 120 + c'] = q̂_c · m̂_{j, c'}
        let ld = nc * SECTORS;
        ws.cos.resize(SECTORS * ld, 0.0);
        assert!(
            ws.query.len() >= SECTORS * RINGS
                && ws.gathered.len() >= ld * RINGS
                && ws.cos.len() >= SECTORS * ld
        );
        // SAFETY: bounds checked by the assert: dst is 120 × ld row-major (row stride ld,
        // column stride 1); lhs is the query's 120 columns × 40 rings, row-major; rhs is the
        // 40 × ld transpose of the gathered columns, element (r, col) at gathered[col * 40 + r]
        // (row stride 1, column stride 40). No overlap between the three buffers.
        unsafe {
            gemm::gemm(
                SECTORS,
                ld,
                RINGS,
                ws.cos.as_mut_ptr(),
                1,
                ld as isize,
                false,
                ws.query.as_ptr(),
                1,
                RINGS as isize,
                ws.gathered.as_ptr(),
                RINGS as isize,
                1,
                0.0f32,
                1.0f32,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
        let mut out = Vec::with_capacity(nc);
        let mut sums = [0f32; SECTORS];
        for (j, &m) in candidates.iter().enumerate() {
            sums.fill(0.0);
            for c in 0..SECTORS {
                let row = &ws.cos[c * ld + j * SECTORS..c * ld + (j + 1) * SECTORS];
                // shift s pairs column c with column (c + s) % 120
                let (head, tail) = sums.split_at_mut(SECTORS - c);
                head.iter_mut().zip(&row[c..]).for_each(|(a, b)| *a += b);
                tail.iter_mut().zip(&row[..c]).for_each(|(a, b)| *a += b);
            }
            let m_mask = self.masks[m];
            let mut best = (f32::NEG_INFINITY, 0usize);
            for (s, &sum) in sums.iter().enumerate() {
                let count = (q_mask & rotate_mask(m_mask, s)).count_ones();
                let sim = if count == 0 { 0.0 } else { sum / count as f32 };
                if sim > best.0 {
                    best = (sim, s);
                }
            }
            out.push(ScanContextMatch {
                distance: 1.0 - best.0,
                shift: best.1,
            });
        }
        out
    }

    /// ScanContext match of `query` against map scan `map_index` (fast path); `None` if out
    /// of range.
    pub fn match_one(&self, query: &PolarGrid, map_index: usize) -> Option<ScanContextMatch> {
        (map_index < self.len())
            .then(|| self.matches(query, &[map_index], &mut Workspace::default())[0])
    }
}

/// Per-thread scratch buffers of the re-ranking.
#[derive(Default)]
struct Workspace {
    query: Vec<f32>,
    gathered: Vec<f32>,
    cos: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random grid with some empty columns, as a radar scan with blanked azimuths.
    fn random_grid(rng: &mut ChaCha8Rng) -> PolarGrid {
        let empty: Vec<bool> = (0..SECTORS).map(|_| rng.random_bool(0.15)).collect();
        let data = (0..RINGS * SECTORS)
            .map(|i| {
                if empty[i % SECTORS] {
                    0.0
                } else {
                    rng.random_range(0.0f32..1.0).powi(3)
                }
            })
            .collect();
        PolarGrid::new("test", 0, data, RINGS, SECTORS).unwrap()
    }

    #[test]
    fn fast_path_matches_reference_loops() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let map: Vec<PolarGrid> = (0..60).map(|_| random_grid(&mut rng)).collect();
        let index = ScanContextIndex::new(&map, ScanContextConfig::default()).unwrap();
        let q = random_grid(&mut rng);
        let all: Vec<usize> = (0..60).collect();
        let fast = index.matches(&q, &all, &mut Workspace::default());
        for (m, f) in map.iter().zip(&fast) {
            let slow = scancontext_distance(&q, m);
            assert!(
                (slow.distance - f.distance).abs() < 1e-5,
                "{slow:?} vs {f:?}"
            );
            assert_eq!(slow.shift, f.shift);
        }
    }

    #[test]
    fn rotated_scan_matches_itself_with_the_right_shift() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let map: Vec<PolarGrid> = (0..80).map(|_| random_grid(&mut rng)).collect();
        let index = ScanContextIndex::new(&map, ScanContextConfig::default()).unwrap();
        let q = map[17].rolled(33);
        let m = index.match_one(&q, 17).unwrap();
        assert!(m.distance.abs() < 1e-5, "{m:?}");
        // q column c = map column c − 33, i.e. shift s = 120 − 33.
        assert_eq!(m.shift, SECTORS - 33);
        assert_eq!(scancontext_distance(&q, &map[17]).shift, SECTORS - 33);
        let ranked = index.rankings(&[q, map[5].clone()], 3).unwrap();
        assert_eq!(ranked[0][0], 17);
        assert_eq!(ranked[1][0], 5);
        assert_eq!(ranked[0].len(), 3);
        assert!(index.match_one(&map[0], 80).is_none());
    }

    #[test]
    fn empty_columns_and_bad_input() {
        let zero = PolarGrid::new("m", 0, vec![0.0; RINGS * SECTORS], RINGS, SECTORS).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let g = random_grid(&mut rng);
        // No common non-empty column: similarity 0, distance 1.
        assert_eq!(scancontext_distance(&zero, &g).distance, 1.0);
        let index = ScanContextIndex::new(&[zero.clone(), g.clone()], ScanContextConfig::default())
            .unwrap();
        assert_eq!(index.match_one(&zero, 1).unwrap().distance, 1.0);
        assert!(index.match_one(&g, 1).unwrap().distance.abs() < 1e-5);
        assert!(matches!(
            ScanContextIndex::new(&[], ScanContextConfig::default()),
            Err(RetrievalError::EmptySet { .. })
        ));
        assert!(matches!(
            ScanContextIndex::new(&[g], ScanContextConfig { candidates: 0 }),
            Err(RetrievalError::InvalidConfig {
                field: "candidates",
                ..
            })
        ));
        assert!(matches!(
            index.rankings(&[], 1),
            Err(RetrievalError::EmptySet {
                set: "query images"
            })
        ));
        assert_eq!(rotate_mask(0b1011, 1), 0b101 | (1u128 << 119));
    }
}
