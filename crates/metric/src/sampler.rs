//! Pair batch sampler (MinkLoc's `BatchSampler` with k = 2) and dynamic batch expansion.
//!
//! Each batch is built from pairs (anchor, one of its positives). A pair is only added when
//! none of its two elements is a non-negative of an element already in the batch, so
//! within a batch every element has exactly one positive (its partner) and every other
//! element is a negative. Elements that do not fit are kept for the next batches of the
//! epoch; leftovers that can make no batch of at least two pairs are dropped. An element
//! is used at most once as a pair's first element per epoch; the partner is an unused
//! positive when there is one, else any positive.
//!
//! The batch size starts at `batch_size` and, at the end of an epoch whose fraction of
//! non-zero triplets fell below `expansion_threshold`, grows to
//! `⌊batch_size · expansion_rate⌋` capped at `batch_size_limit`.

use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{MetricError, Result};
use crate::rng::{seeded_rng, RngState};
use crate::tuples::PlaceTuples;

/// Sampler configuration (paper defaults: 32 → 256, ×1.4 below 0.7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatchSamplerConfig {
    /// Initial batch size (elements, an even number ≥ 4).
    pub batch_size: usize,
    /// Largest batch size.
    pub batch_size_limit: usize,
    /// Growth factor.
    pub expansion_rate: f64,
    /// Grow when the last epoch's fraction of non-zero triplets is below this.
    pub expansion_threshold: f64,
}

impl Default for BatchSamplerConfig {
    fn default() -> Self {
        Self {
            batch_size: 32,
            batch_size_limit: 256,
            expansion_rate: 1.4,
            expansion_threshold: 0.7,
        }
    }
}

impl BatchSamplerConfig {
    /// Checks sizes and factors.
    pub fn validate(&self) -> Result<()> {
        if self.batch_size < 4 || !self.batch_size.is_multiple_of(2) {
            return Err(MetricError::config(
                "sampler.batch_size",
                self.batch_size,
                "must be an even number >= 4 (pairs, at least two per batch)",
            ));
        }
        if self.batch_size_limit < self.batch_size {
            return Err(MetricError::config(
                "sampler.batch_size_limit",
                self.batch_size_limit,
                "must be >= batch_size",
            ));
        }
        if !(self.expansion_rate.is_finite() && self.expansion_rate >= 1.0) {
            return Err(MetricError::config(
                "sampler.expansion_rate",
                self.expansion_rate,
                "must be finite and >= 1",
            ));
        }
        if !(0.0..=1.0).contains(&self.expansion_threshold) {
            return Err(MetricError::config(
                "sampler.expansion_threshold",
                self.expansion_threshold,
                "must lie in [0, 1]",
            ));
        }
        Ok(())
    }
}

/// Everything needed to continue sampling exactly.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplerState {
    /// Current batch size.
    pub batch_size: usize,
    /// RNG position.
    pub rng: RngState,
}

/// The seeded pair batch sampler.
#[derive(Debug, Clone)]
pub struct PairBatchSampler {
    config: BatchSamplerConfig,
    batch_size: usize,
    rng: ChaCha8Rng,
}

/// RNG stream of the sampler (the trainer uses others).
const SAMPLER_STREAM: u64 = 1;

impl PairBatchSampler {
    /// A sampler at the initial batch size.
    pub fn new(config: BatchSamplerConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            batch_size: config.batch_size,
            rng: seeded_rng(seed, SAMPLER_STREAM),
        })
    }

    /// Continues from a saved state.
    pub fn from_state(config: BatchSamplerConfig, state: &SamplerState) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            batch_size: state.batch_size,
            rng: state.rng.restore()?,
        })
    }

    /// Current state.
    pub fn state(&self) -> SamplerState {
        SamplerState {
            batch_size: self.batch_size,
            rng: RngState::capture(&self.rng),
        }
    }

    /// Current batch size.
    pub fn batch_size(&self) -> usize {
        self.batch_size
    }

    /// The batches of one epoch (indices into `tuples`). Errors when no element has a
    /// positive.
    pub fn epoch_batches(&mut self, tuples: &PlaceTuples) -> Result<Vec<Vec<usize>>> {
        let mut order: Vec<usize> = (0..tuples.len())
            .filter(|&i| !tuples.positives(i).is_empty())
            .collect();
        if order.is_empty() {
            return Err(MetricError::Tuples(
                "no element has a positive: cannot build pair batches".into(),
            ));
        }
        order.shuffle(&mut self.rng);
        let mut used = vec![false; tuples.len()];
        let mut batches = Vec::new();
        let target = self.batch_size;
        loop {
            let mut batch: Vec<usize> = Vec::with_capacity(target);
            let mut rest = Vec::with_capacity(order.len());
            for &a in &order {
                if used[a] {
                    continue;
                }
                if batch.len() + 2 > target || conflicts(tuples, &batch, a) {
                    rest.push(a);
                    continue;
                }
                let fits = |p: &u32| !conflicts(tuples, &batch, *p as usize);
                let pos = tuples.positives(a);
                let fresh: Vec<u32> = pos
                    .iter()
                    .copied()
                    .filter(|p| !used[*p as usize] && fits(p))
                    .collect();
                let partner = if !fresh.is_empty() {
                    fresh[self.rng.random_range(0..fresh.len())]
                } else {
                    let any: Vec<u32> = pos.iter().copied().filter(fits).collect();
                    if any.is_empty() {
                        rest.push(a);
                        continue;
                    }
                    any[self.rng.random_range(0..any.len())]
                };
                used[a] = true;
                used[partner as usize] = true;
                batch.push(a);
                batch.push(partner as usize);
            }
            if batch.len() < 4 {
                break;
            }
            batches.push(batch);
            order = rest;
            if order.is_empty() {
                break;
            }
        }
        Ok(batches)
    }

    /// End-of-epoch update: grows the batch size when `active_fraction` (non-zero
    /// triplets / triplets of the epoch) is below the threshold. Returns whether it grew.
    pub fn end_epoch(&mut self, active_fraction: f64) -> bool {
        if active_fraction >= self.config.expansion_threshold
            || self.batch_size >= self.config.batch_size_limit
        {
            return false;
        }
        let grown = (self.batch_size as f64 * self.config.expansion_rate).floor() as usize;
        // keep it even (pairs)
        let grown = (grown - grown % 2)
            .max(self.batch_size)
            .min(self.config.batch_size_limit);
        let changed = grown != self.batch_size;
        self.batch_size = grown;
        changed
    }
}

/// Whether `x` is a non-negative of any element of `batch`.
fn conflicts(tuples: &PlaceTuples, batch: &[usize], x: usize) -> bool {
    batch
        .iter()
        .any(|&y| tuples.is_non_negative(x, y) || tuples.is_non_negative(y, x))
}
