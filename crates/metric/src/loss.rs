//! Metric-learning losses over a batch of embeddings: the batch-hard triplet margin loss
//! (RadarLoc / MinkLoc) and the truncated Smooth-AP loss (MinkLoc3Dv2).
//!
//! Both take the `(B, D)` embeddings and the [`BatchMasks`] of the batch, and return the
//! loss tensor (differentiable w.r.t. the embeddings) with a [`LossStats`] value: nothing
//! is stored between calls.
//!
//! Mining is done on a detached copy of the embeddings (exact distances in f64); the loss
//! is then rebuilt from the selected pairs with tensor ops, so gradients flow only through
//! the mined distances, as in `pytorch_metric_learning`'s miner + loss pair.

use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{MetricError, Result};
use crate::tuples::BatchMasks;

/// Added under the square root of every distance, so identical embeddings have a finite
/// gradient.
pub const DISTANCE_EPS: f64 = 1e-12;

/// Which loss to train with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Batch-hard triplet margin loss (the paper's).
    #[default]
    BatchHardTriplet,
    /// Truncated Smooth-AP (MinkLoc3Dv2).
    TruncatedSmoothAp,
}

/// Loss configuration (paper defaults: batch-hard triplet, margin 0.2, swap).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// Which loss.
    pub kind: LossKind,
    /// Triplet margin.
    pub margin: f64,
    /// Triplet "swap": the negative distance is `min(d(a, n), d(p, n))`.
    pub swap: bool,
    /// Smooth-AP sigmoid temperature.
    pub tau: f64,
    /// Smooth-AP: closest positives per query taken into the AP.
    pub positives_per_query: usize,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            kind: LossKind::BatchHardTriplet,
            margin: 0.2,
            swap: true,
            tau: 0.01,
            positives_per_query: 4,
        }
    }
}

impl LossConfig {
    /// Checks the fields of the selected loss.
    pub fn validate(&self) -> Result<()> {
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(MetricError::config(
                "loss.margin",
                self.margin,
                "must be finite and >= 0",
            ));
        }
        if !(self.tau.is_finite() && self.tau > 0.0) {
            return Err(MetricError::config(
                "loss.tau",
                self.tau,
                "must be finite and > 0",
            ));
        }
        if self.positives_per_query == 0 {
            return Err(MetricError::config(
                "loss.positives_per_query",
                0,
                "must be at least 1",
            ));
        }
        Ok(())
    }

    /// Evaluates the configured loss.
    pub fn compute(&self, embeddings: &Tensor, masks: &BatchMasks) -> Result<(Tensor, LossStats)> {
        self.validate()?;
        match self.kind {
            LossKind::BatchHardTriplet => {
                batch_hard_triplet_loss(embeddings, masks, self.margin, self.swap)
            }
            LossKind::TruncatedSmoothAp => {
                truncated_smooth_ap_loss(embeddings, masks, self.tau, self.positives_per_query)
            }
        }
    }
}

/// Minimum, mean and maximum of a set of distances (all 0 for an empty set).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DistanceStats {
    /// Smallest.
    pub min: f64,
    /// Mean.
    pub mean: f64,
    /// Largest.
    pub max: f64,
}

impl DistanceStats {
    fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        Self { min, mean, max }
    }
}

/// What one loss evaluation saw.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LossStats {
    /// Loss value.
    pub loss: f64,
    /// Triplets with a non-zero loss (Smooth-AP: queries with a negative ranked above
    /// their closest positive).
    pub active_triplets: usize,
    /// Mined triplets: anchors with at least one positive and one negative
    /// (Smooth-AP: queries with a positive).
    pub triplets: usize,
    /// Anchor–positive distances of the mined triplets.
    pub positive_distance: DistanceStats,
    /// Negative distances of the mined triplets (after the swap).
    pub negative_distance: DistanceStats,
    /// Mean L2 norm of the embeddings.
    pub mean_embedding_norm: f64,
}

impl LossStats {
    /// Fraction of mined triplets with a non-zero loss (0 when none was mined).
    pub fn active_fraction(&self) -> f64 {
        if self.triplets == 0 {
            0.0
        } else {
            self.active_triplets as f64 / self.triplets as f64
        }
    }
}

/// A mined triplet: anchor, hardest positive, hardest negative, and the pair whose
/// distance is the negative distance (`(a, n)` or, with the swap, possibly `(p, n)`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Triplet {
    /// Anchor.
    pub anchor: usize,
    /// Hardest (farthest) positive of the anchor.
    pub positive: usize,
    /// Hardest (closest) negative of the anchor.
    pub negative: usize,
    /// First element of the pair giving the negative distance (anchor or positive).
    pub negative_from: usize,
}

/// Checks shape and values and returns the embeddings as f64 rows.
fn embedding_rows(embeddings: &Tensor, masks: &BatchMasks) -> Result<Vec<Vec<f64>>> {
    let (n, d) = embeddings.dims2().map_err(|_| MetricError::Input {
        what: "embeddings",
        reason: format!(
            "expected a (batch, dim) tensor, got shape {:?}",
            embeddings.dims()
        ),
    })?;
    if n != masks.len() {
        return Err(MetricError::Input {
            what: "embeddings",
            reason: format!(
                "{n} rows but the batch masks are {}×{}",
                masks.len(),
                masks.len()
            ),
        });
    }
    if d == 0 {
        return Err(MetricError::Input {
            what: "embeddings",
            reason: "zero-length embeddings".into(),
        });
    }
    let rows = embeddings.detach().to_dtype(DType::F64)?.to_vec2::<f64>()?;
    if let Some((i, _)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| r.iter().any(|v| !v.is_finite()))
    {
        return Err(MetricError::Input {
            what: "embeddings",
            reason: format!("row {i} holds a NaN or infinite value"),
        });
    }
    Ok(rows)
}

fn distance_matrix(rows: &[Vec<f64>]) -> Vec<f64> {
    let n = rows.len();
    let mut d = vec![0.0; n * n];
    for i in 0..n {
        for j in i + 1..n {
            let s: f64 = rows[i]
                .iter()
                .zip(&rows[j])
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            let v = (s + DISTANCE_EPS).sqrt();
            d[i * n + j] = v;
            d[j * n + i] = v;
        }
    }
    d
}

fn mean_norm(rows: &[Vec<f64>]) -> f64 {
    if rows.is_empty() {
        return 0.0;
    }
    rows.iter()
        .map(|r| r.iter().map(|v| v * v).sum::<f64>().sqrt())
        .sum::<f64>()
        / rows.len() as f64
}

/// Batch-hard mining: for each anchor with a positive and a negative, its farthest
/// positive and closest negative (ties: lowest index); with `swap`, the negative distance
/// is taken from whichever of `(a, n)`, `(p, n)` is closer.
pub fn mine_batch_hard(
    embeddings: &Tensor,
    masks: &BatchMasks,
    swap: bool,
) -> Result<Vec<Triplet>> {
    let rows = embedding_rows(embeddings, masks)?;
    Ok(mine(&rows, masks, swap).0)
}

fn mine(rows: &[Vec<f64>], masks: &BatchMasks, swap: bool) -> (Vec<Triplet>, Vec<f64>) {
    let n = rows.len();
    let d = distance_matrix(rows);
    let mut out = Vec::new();
    for a in 0..n {
        let mut pos: Option<usize> = None;
        let mut neg: Option<usize> = None;
        for b in 0..n {
            let dab = d[a * n + b];
            if masks.positive(a, b) && pos.is_none_or(|p| dab > d[a * n + p]) {
                pos = Some(b);
            }
            if masks.negative(a, b) && neg.is_none_or(|m| dab < d[a * n + m]) {
                neg = Some(b);
            }
        }
        if let (Some(p), Some(m)) = (pos, neg) {
            let negative_from = if swap && d[p * n + m] < d[a * n + m] {
                p
            } else {
                a
            };
            out.push(Triplet {
                anchor: a,
                positive: p,
                negative: m,
                negative_from,
            });
        }
    }
    (out, d)
}

fn index_tensor(values: &[usize], like: &Tensor) -> Result<Tensor> {
    let v: Vec<u32> = values.iter().map(|&i| i as u32).collect();
    Ok(Tensor::from_vec(v, values.len(), like.device())?)
}

/// Euclidean distances between rows `i[k]` and `j[k]` of `x`.
fn pair_distances(x: &Tensor, i: &[usize], j: &[usize]) -> Result<Tensor> {
    let xi = x.index_select(&index_tensor(i, x)?, 0)?;
    let xj = x.index_select(&index_tensor(j, x)?, 0)?;
    Ok(((xi - xj)?.sqr()?.sum(1)? + DISTANCE_EPS)?.sqrt()?)
}

/// A zero loss that still depends on `x` (so `backward` works and gives zero gradients).
fn zero_loss(x: &Tensor) -> Result<Tensor> {
    // `x · 0` would be pruned from the graph by candle; `x − x` keeps it (gradient 0).
    Ok(x.sub(x)?.sum_all()?)
}

/// Batch-hard triplet margin loss: `max(0, d(a, p) − d_neg + margin)` per mined anchor,
/// averaged over the non-zero terms (0 when none). `d_neg = d(a, n)`, or with `swap`
/// `min(d(a, n), d(p, n))`.
pub fn batch_hard_triplet_loss(
    embeddings: &Tensor,
    masks: &BatchMasks,
    margin: f64,
    swap: bool,
) -> Result<(Tensor, LossStats)> {
    let rows = embedding_rows(embeddings, masks)?;
    let (triplets, d) = mine(&rows, masks, swap);
    let n = rows.len();
    let mut stats = LossStats {
        triplets: triplets.len(),
        mean_embedding_norm: mean_norm(&rows),
        ..LossStats::default()
    };
    if triplets.is_empty() {
        return Ok((zero_loss(embeddings)?, stats));
    }
    let pos_d: Vec<f64> = triplets
        .iter()
        .map(|t| d[t.anchor * n + t.positive])
        .collect();
    let neg_d: Vec<f64> = triplets
        .iter()
        .map(|t| d[t.negative_from * n + t.negative])
        .collect();
    stats.positive_distance = DistanceStats::of(&pos_d);
    stats.negative_distance = DistanceStats::of(&neg_d);

    let a: Vec<usize> = triplets.iter().map(|t| t.anchor).collect();
    let p: Vec<usize> = triplets.iter().map(|t| t.positive).collect();
    let nf: Vec<usize> = triplets.iter().map(|t| t.negative_from).collect();
    let ng: Vec<usize> = triplets.iter().map(|t| t.negative).collect();
    let dap = pair_distances(embeddings, &a, &p)?;
    let dn = pair_distances(embeddings, &nf, &ng)?;
    let terms = ((dap - dn)? + margin)?.relu()?;
    let values = terms.to_dtype(DType::F64)?.to_vec1::<f64>()?;
    let active = values.iter().filter(|&&v| v > 0.0).count();
    stats.active_triplets = active;
    if active == 0 {
        return Ok((zero_loss(embeddings)?, stats));
    }
    let loss = (terms.sum_all()? / active as f64)?;
    stats.loss = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    Ok((loss, stats))
}

/// Truncated Smooth-AP (MinkLoc3Dv2, Euclidean similarity `s = −d`): for each query, the
/// smoothed average precision of its `positives_per_query` closest positives among its
/// positives and negatives (sigmoid of similarity differences at temperature `tau`,
/// exponent clamped to ±50); loss = 1 − mean AP over queries with a positive.
pub fn truncated_smooth_ap_loss(
    embeddings: &Tensor,
    masks: &BatchMasks,
    tau: f64,
    positives_per_query: usize,
) -> Result<(Tensor, LossStats)> {
    let rows = embedding_rows(embeddings, masks)?;
    let n = rows.len();
    let d = distance_matrix(&rows);
    let k = positives_per_query;
    let mut stats = LossStats {
        mean_embedding_norm: mean_norm(&rows),
        ..LossStats::default()
    };
    // Closest positives per query (padding entries are invalid, weight 0).
    let mut closest = vec![0u32; n * k];
    let mut weight = vec![0f32; n * k];
    let mut queries = 0usize;
    let mut pos_d = Vec::new();
    let mut neg_d = Vec::new();
    for q in 0..n {
        let mut pos: Vec<usize> = (0..n).filter(|&z| masks.positive(q, z)).collect();
        pos.sort_by(|&x, &y| d[q * n + x].total_cmp(&d[q * n + y]).then(x.cmp(&y)));
        pos.truncate(k);
        if pos.is_empty() {
            continue;
        }
        queries += 1;
        for (j, &z) in pos.iter().enumerate() {
            closest[q * k + j] = z as u32;
            weight[q * k + j] = 1.0 / pos.len() as f32;
        }
        let best = d[q * n + pos[0]];
        pos_d.push(best);
        let hardest_neg = (0..n)
            .filter(|&z| masks.negative(q, z))
            .map(|z| d[q * n + z])
            .fold(f64::INFINITY, f64::min);
        if hardest_neg.is_finite() {
            neg_d.push(hardest_neg);
            if hardest_neg < best {
                stats.active_triplets += 1;
            }
        }
    }
    stats.triplets = queries;
    stats.positive_distance = DistanceStats::of(&pos_d);
    stats.negative_distance = DistanceStats::of(&neg_d);
    if queries == 0 {
        return Ok((zero_loss(embeddings)?, stats));
    }
    let dev = embeddings.device();
    let dt = embeddings.dtype();
    // s = −D, full matrix with gradients.
    let x1 = embeddings.unsqueeze(1)?;
    let x0 = embeddings.unsqueeze(0)?;
    let dist = (x1.broadcast_sub(&x0)?.sqr()?.sum(2)? + DISTANCE_EPS)?.sqrt()?;
    let s = dist.neg()?;
    let idx = Tensor::from_vec(closest.clone(), (n, k), dev)?;
    let sp = s.gather(&idx, 1)?; // (n, k)
    let diff = s.unsqueeze(1)?.broadcast_sub(&sp.unsqueeze(2)?)?; // (n, k, n)
    let expo = (diff.neg()? / tau)?.clamp(-50.0, 50.0)?;
    let sig = (expo.exp()? + 1.0)?.recip()?;
    // Positive mask without the positive itself; negative mask.
    let mut pm = vec![0f32; n * k * n];
    let mut nm = vec![0f32; n * n];
    for q in 0..n {
        for z in 0..n {
            if masks.negative(q, z) {
                nm[q * n + z] = 1.0;
            }
            if masks.positive(q, z) {
                for j in 0..k {
                    if closest[q * k + j] as usize != z {
                        pm[(q * k + j) * n + z] = 1.0;
                    }
                }
            }
        }
    }
    let pm = Tensor::from_vec(pm, (n, k, n), dev)?.to_dtype(dt)?;
    let nm = Tensor::from_vec(nm, (n, 1, n), dev)?.to_dtype(dt)?;
    let r_p = ((&sig * &pm)?.sum(2)? + 1.0)?;
    let r_omega = (&r_p + sig.broadcast_mul(&nm)?.sum(2)?)?;
    let r = (r_p / r_omega)?;
    let w = (Tensor::from_vec(weight, (n, k), dev)? / queries as f64)?.to_dtype(dt)?;
    let ap = (r * w)?.sum_all()?;
    let loss = (ap.neg()? + 1.0)?;
    stats.loss = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    Ok((loss, stats))
}
