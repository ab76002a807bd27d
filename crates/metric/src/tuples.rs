//! Which elements of a training set are positives / non-negatives of each other, and the
//! masks of one batch built from them.

use crate::error::{MetricError, Result};

/// Neighbour lists of every element of a training set (indices into the set).
///
/// `positives[i]` never holds `i`; `non_negatives[i]` holds `i` and every positive; an
/// element not in `non_negatives[i]` is a negative of `i`. Lists are sorted ascending.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlaceTuples {
    positives: Vec<Vec<u32>>,
    non_negatives: Vec<Vec<u32>>,
}

impl PlaceTuples {
    /// Checks and sorts the lists: same length, indices in range, no self-positive, every
    /// positive also a non-negative.
    pub fn new(mut positives: Vec<Vec<u32>>, mut non_negatives: Vec<Vec<u32>>) -> Result<Self> {
        let n = positives.len();
        if non_negatives.len() != n {
            return Err(MetricError::Tuples(format!(
                "{} positive lists but {} non-negative lists",
                n,
                non_negatives.len()
            )));
        }
        for (i, (pos, nn)) in positives.iter_mut().zip(&mut non_negatives).enumerate() {
            pos.sort_unstable();
            pos.dedup();
            nn.sort_unstable();
            nn.dedup();
            if let Some(&bad) = pos.iter().chain(nn.iter()).find(|&&j| j as usize >= n) {
                return Err(MetricError::Tuples(format!(
                    "element {i} lists neighbour {bad}, but there are only {n} elements"
                )));
            }
            if pos.binary_search(&(i as u32)).is_ok() {
                return Err(MetricError::Tuples(format!(
                    "element {i} is listed as its own positive"
                )));
            }
            if let Some(&p) = pos.iter().find(|p| nn.binary_search(p).is_err()) {
                return Err(MetricError::Tuples(format!(
                    "element {i}: positive {p} is not among its non-negatives"
                )));
            }
            if nn.binary_search(&(i as u32)).is_err() {
                nn.insert(nn.partition_point(|&j| j < i as u32), i as u32);
            }
        }
        Ok(Self {
            positives,
            non_negatives,
        })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.positives.len()
    }

    /// True when there is no element.
    pub fn is_empty(&self) -> bool {
        self.positives.is_empty()
    }

    /// Positives of `i` (empty when out of range).
    pub fn positives(&self, i: usize) -> &[u32] {
        self.positives.get(i).map_or(&[], Vec::as_slice)
    }

    /// Non-negatives of `i`, `i` included (empty when out of range).
    pub fn non_negatives(&self, i: usize) -> &[u32] {
        self.non_negatives.get(i).map_or(&[], Vec::as_slice)
    }

    /// Whether `j` is a positive of `i`.
    pub fn is_positive(&self, i: usize, j: usize) -> bool {
        self.positives(i).binary_search(&(j as u32)).is_ok()
    }

    /// Whether `j` is a non-negative of `i` (within the non-negative radius, or `i` itself).
    pub fn is_non_negative(&self, i: usize, j: usize) -> bool {
        self.non_negatives(i).binary_search(&(j as u32)).is_ok()
    }

    /// Masks of the batch made of the elements `batch` (in that order).
    pub fn batch_masks(&self, batch: &[usize]) -> Result<BatchMasks> {
        if let Some(&bad) = batch.iter().find(|&&i| i >= self.len()) {
            return Err(MetricError::Tuples(format!(
                "batch element {bad} out of range ({} elements)",
                self.len()
            )));
        }
        let n = batch.len();
        let mut positive = vec![false; n * n];
        let mut negative = vec![false; n * n];
        for (a, &ia) in batch.iter().enumerate() {
            for (b, &ib) in batch.iter().enumerate() {
                if a == b {
                    continue;
                }
                positive[a * n + b] = self.is_positive(ia, ib);
                negative[a * n + b] = !self.is_non_negative(ia, ib);
            }
        }
        Ok(BatchMasks {
            n,
            positive,
            negative,
        })
    }
}

/// Positive and negative masks of one batch, row-major `n × n`; the diagonal is neither.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BatchMasks {
    n: usize,
    positive: Vec<bool>,
    negative: Vec<bool>,
}

impl BatchMasks {
    /// Masks from row-major `n × n` boolean matrices. The diagonal is cleared; a pair may
    /// not be both positive and negative.
    pub fn new(n: usize, mut positive: Vec<bool>, mut negative: Vec<bool>) -> Result<Self> {
        if positive.len() != n * n || negative.len() != n * n {
            return Err(MetricError::Input {
                what: "batch masks",
                reason: format!(
                    "expected {n}×{n} = {} entries, got {} positive and {} negative",
                    n * n,
                    positive.len(),
                    negative.len()
                ),
            });
        }
        for i in 0..n {
            positive[i * n + i] = false;
            negative[i * n + i] = false;
        }
        if let Some(k) = (0..n * n).find(|&k| positive[k] && negative[k]) {
            return Err(MetricError::Input {
                what: "batch masks",
                reason: format!("pair ({}, {}) is both positive and negative", k / n, k % n),
            });
        }
        Ok(Self {
            n,
            positive,
            negative,
        })
    }

    /// Batch size.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True for an empty batch.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Whether `b` is a positive of anchor `a`.
    pub fn positive(&self, a: usize, b: usize) -> bool {
        a < self.n && b < self.n && self.positive[a * self.n + b]
    }

    /// Whether `b` is a negative of anchor `a`.
    pub fn negative(&self, a: usize, b: usize) -> bool {
        a < self.n && b < self.n && self.negative[a * self.n + b]
    }
}
