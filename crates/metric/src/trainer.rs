//! The generic trainer: per epoch a training phase (pair batches, loss, backward, Adam)
//! and an optional validation phase (eval mode, fixed batches, no update), then an
//! [`EpochRecord`] and a [`Checkpoint`] handed to a [`CheckpointSink`].
//!
//! The trainer sees no path: the encoder ([`Encoder`]) turns a batch into embeddings, the
//! data source ([`BatchSource`]) turns element indices into a batch, and the sink stores
//! what the caller wants where it wants. Batches are loaded on a producer thread, a bounded
//! number ahead of the step (the source may decode in parallel, e.g. with rayon).
//!
//! Reproducibility: the sampler and the trainer have their own seeded ChaCha streams;
//! each training batch gets an augmentation seed drawn in order on the training thread,
//! so the prefetch order cannot change a result. Resuming from a checkpoint continues the
//! same sequence: an interrupted and resumed run ends with the same weights, bit for bit,
//! as an uninterrupted one (given a deterministic encoder).

use std::error::Error as StdError;
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use candle_core::{Tensor, Var};
use indicatif::{ProgressBar, ProgressStyle};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{Checkpoint, NamedTensor};
use crate::error::{MetricError, Result};
use crate::loss::{LossConfig, LossStats};
use crate::optim::{Adam, AdamConfig, MultiStepConfig};
use crate::rng::{seeded_rng, RngState};
use crate::sampler::{BatchSamplerConfig, PairBatchSampler};
use crate::tuples::PlaceTuples;

/// A boxed error from the caller's side (data source, sink).
pub type BoxError = Box<dyn StdError + Send + Sync>;

/// A model that maps a batch to `(B, D)` embeddings.
pub trait Encoder {
    /// The input batch type.
    type Batch: Send;
    /// Embeddings of `batch`; `train` selects training mode (batch statistics).
    fn embed(&self, batch: &Self::Batch, train: bool) -> Result<Tensor>;
    /// Every variable to checkpoint (parameters and buffers), with its name.
    fn variables(&self) -> Vec<(String, Var)>;
    /// Whether the optimiser updates `name` (false for buffers such as BN running stats).
    fn is_trainable(&self, _name: &str) -> bool {
        true
    }
}

/// Loads batches of a training or validation set.
pub trait BatchSource: Sync {
    /// The batch type.
    type Batch: Send;
    /// The elements `indices` as one batch. `augment_seed` is `Some` for training batches
    /// (the batch must be a deterministic function of the indices and the seed) and `None`
    /// for validation batches (no augmentation).
    fn load(&self, indices: &[usize], augment_seed: Option<u64>) -> Result<Self::Batch, BoxError>;
}

/// A training or validation set: its batches' source and its place tuples.
pub struct TrainSet<'a, S> {
    /// Batch loader.
    pub source: &'a S,
    /// Positives / non-negatives of every element.
    pub tuples: &'a PlaceTuples,
}

impl<S> Clone for TrainSet<'_, S> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<S> Copy for TrainSet<'_, S> {}

/// Receives every epoch's record and checkpoint (e.g. appends `metrics.jsonl` and writes
/// the checkpoint file atomically). An error stops the run.
pub trait CheckpointSink {
    /// Called once per completed epoch.
    fn epoch_end(&mut self, record: &EpochRecord, checkpoint: &Checkpoint) -> Result<(), BoxError>;
}

/// Trainer configuration (paper defaults for the radar branch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainerConfig {
    /// Epochs to train (the total; a resumed run continues up to it).
    pub epochs: usize,
    /// Seed of the sampler and augmentation streams.
    pub seed: u64,
    /// Loss.
    pub loss: LossConfig,
    /// Optimiser.
    pub optimizer: AdamConfig,
    /// Learning-rate schedule.
    pub schedule: MultiStepConfig,
    /// Pair batch sampler.
    pub sampler: BatchSamplerConfig,
    /// Validation batch size (elements).
    pub val_batch_size: usize,
    /// At most this many validation batches per epoch (0: all).
    pub val_max_batches: usize,
    /// Batches loaded ahead of the step.
    pub prefetch_batches: usize,
    /// Show a progress bar.
    pub progress: bool,
}

impl Default for TrainerConfig {
    fn default() -> Self {
        Self {
            epochs: 120,
            seed: 0,
            loss: LossConfig::default(),
            optimizer: AdamConfig::default(),
            schedule: MultiStepConfig::default(),
            sampler: BatchSamplerConfig::default(),
            val_batch_size: 32,
            val_max_batches: 0,
            prefetch_batches: 2,
            progress: true,
        }
    }
}

impl TrainerConfig {
    /// Checks every section.
    pub fn validate(&self) -> Result<()> {
        self.loss.validate()?;
        self.optimizer.validate()?;
        self.schedule.validate()?;
        self.sampler.validate()?;
        if self.val_batch_size < 4 || !self.val_batch_size.is_multiple_of(2) {
            return Err(MetricError::config(
                "val_batch_size",
                self.val_batch_size,
                "must be an even number >= 4",
            ));
        }
        if self.prefetch_batches == 0 {
            return Err(MetricError::config(
                "prefetch_batches",
                0,
                "must be at least 1",
            ));
        }
        Ok(())
    }
}

/// Statistics of one phase of one epoch (means over batches unless stated).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PhaseStats {
    /// Batches.
    pub batches: usize,
    /// Elements seen.
    pub elements: usize,
    /// Mean loss.
    pub loss: f64,
    /// Non-zero triplets, summed.
    pub active_triplets: usize,
    /// Mined triplets, summed.
    pub triplets: usize,
    /// `active_triplets / triplets`.
    pub active_fraction: f64,
    /// Mean of the batches' mean positive distance.
    pub positive_distance: f64,
    /// Mean of the batches' mean negative distance.
    pub negative_distance: f64,
    /// Mean embedding norm.
    pub embedding_norm: f64,
    /// Wall time, seconds.
    pub seconds: f64,
}

impl PhaseStats {
    fn add(&mut self, s: &LossStats, elements: usize) {
        self.batches += 1;
        self.elements += elements;
        self.loss += s.loss;
        self.active_triplets += s.active_triplets;
        self.triplets += s.triplets;
        self.positive_distance += s.positive_distance.mean;
        self.negative_distance += s.negative_distance.mean;
        self.embedding_norm += s.mean_embedding_norm;
    }

    fn finish(&mut self, seconds: f64) {
        let b = self.batches.max(1) as f64;
        self.loss /= b;
        self.positive_distance /= b;
        self.negative_distance /= b;
        self.embedding_norm /= b;
        self.active_fraction = if self.triplets == 0 {
            0.0
        } else {
            self.active_triplets as f64 / self.triplets as f64
        };
        self.seconds = seconds;
    }
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch index (from 0).
    pub epoch: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Batch size used.
    pub batch_size: usize,
    /// Batch size for the next epoch (after expansion).
    pub next_batch_size: usize,
    /// Training phase.
    pub train: PhaseStats,
    /// Validation phase, if a validation set was given.
    pub val: Option<PhaseStats>,
}

/// What a finished run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOutcome {
    /// Epoch this call started at (0, or the checkpoint's count).
    pub first_epoch: usize,
    /// Records of the epochs this call trained.
    pub records: Vec<EpochRecord>,
    /// The final checkpoint (`None` if no epoch was left to train).
    pub checkpoint: Option<Checkpoint>,
}

/// RNG stream of the trainer's augmentation seeds.
const TRAINER_STREAM: u64 = 2;
/// RNG stream of the (fixed) validation batches.
const VALIDATION_STREAM: u64 = 3;

/// Sets every encoder variable from the checkpoint (names and shapes must match).
pub fn restore_variables(vars: &[(String, Var)], model: &[NamedTensor]) -> Result<()> {
    for (name, var) in vars {
        let t = model
            .iter()
            .find(|t| &t.name == name)
            .ok_or_else(|| MetricError::Checkpoint(format!("no tensor for variable `{name}`")))?;
        if t.shape != var.dims() || t.data.len() != var.elem_count() {
            return Err(MetricError::Checkpoint(format!(
                "`{name}`: checkpoint shape {:?}, model {:?}",
                t.shape,
                var.dims()
            )));
        }
        var.set(&Tensor::from_vec(t.data.clone(), var.dims(), var.device())?)?;
    }
    Ok(())
}

/// Snapshot of every variable, sorted by name.
pub fn snapshot_variables(vars: &[(String, Var)]) -> Result<Vec<NamedTensor>> {
    let mut out = vars
        .iter()
        .map(|(name, var)| {
            Ok(NamedTensor {
                name: name.clone(),
                shape: var.dims().to_vec(),
                data: var
                    .as_tensor()
                    .to_dtype(candle_core::DType::F32)?
                    .flatten_all()?
                    .to_vec1::<f32>()?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

fn bar(total: usize, enabled: bool, label: String) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>12} [{elapsed_precise}] {bar:30} {pos}/{len} batches ({per_sec}, eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(label);
    bar
}

/// Runs batches through a producer thread that loads up to `prefetch` batches ahead;
/// `step` is called in order on the calling thread.
fn run_prefetched<S, F>(
    source: &S,
    batches: &[Vec<usize>],
    seeds: Option<&[u64]>,
    prefetch: usize,
    epoch: usize,
    mut step: F,
) -> Result<()>
where
    S: BatchSource,
    F: FnMut(usize, S::Batch) -> Result<()>,
{
    std::thread::scope(|scope| {
        let (tx, rx) = sync_channel::<(usize, Result<S::Batch, BoxError>)>(prefetch);
        scope.spawn(move || {
            for (i, b) in batches.iter().enumerate() {
                let seed = seeds.and_then(|s| s.get(i).copied());
                let loaded = source.load(b, seed);
                let failed = loaded.is_err();
                if tx.send((i, loaded)).is_err() || failed {
                    break;
                }
            }
        });
        for (i, loaded) in rx {
            let batch = loaded.map_err(|source| MetricError::Source {
                epoch,
                batch: i,
                source,
            })?;
            step(i, batch)?;
        }
        Ok(())
    })
}

/// Trains `encoder` on `train` (validating on `val` if given) up to `config.epochs`,
/// starting afresh or from `resume`.
pub fn train<E, S, K>(
    encoder: &E,
    train: TrainSet<'_, S>,
    val: Option<TrainSet<'_, S>>,
    config: &TrainerConfig,
    sink: &mut K,
    resume: Option<&Checkpoint>,
) -> Result<TrainOutcome>
where
    E: Encoder,
    S: BatchSource<Batch = E::Batch>,
    K: CheckpointSink,
{
    config.validate()?;
    let vars = encoder.variables();
    let trainable: Vec<(String, Var)> = vars
        .iter()
        .filter(|(n, _)| encoder.is_trainable(n))
        .cloned()
        .collect();
    let mut adam = Adam::new(trainable, config.optimizer)?;
    let (mut sampler, mut rng, first_epoch): (PairBatchSampler, ChaCha8Rng, usize) = match resume {
        Some(ck) => {
            restore_variables(&vars, &ck.model)?;
            adam.load_state(ck.adam.clone())?;
            (
                PairBatchSampler::from_state(config.sampler, &ck.sampler)?,
                ck.rng.restore()?,
                ck.epochs_done,
            )
        }
        None => (
            PairBatchSampler::new(config.sampler, config.seed)?,
            seeded_rng(config.seed, TRAINER_STREAM),
            0,
        ),
    };
    // Validation batches: the same every epoch.
    let val_batches = match &val {
        Some(v) => {
            let cfg = BatchSamplerConfig {
                batch_size: config.val_batch_size,
                batch_size_limit: config.val_batch_size,
                ..config.sampler
            };
            let mut vs = PairBatchSampler::new(cfg, config.seed ^ VALIDATION_STREAM)?;
            let mut b = vs.epoch_batches(v.tuples)?;
            if config.val_max_batches > 0 {
                b.truncate(config.val_max_batches);
            }
            b
        }
        None => Vec::new(),
    };

    let mut outcome = TrainOutcome {
        first_epoch,
        records: Vec::new(),
        checkpoint: None,
    };
    for epoch in first_epoch..config.epochs {
        let lr = config.schedule.lr_at(config.optimizer.lr, epoch);
        adam.set_lr(lr);
        let batch_size = sampler.batch_size();
        let batches = sampler.epoch_batches(train.tuples)?;
        let seeds: Vec<u64> = batches.iter().map(|_| rng.random()).collect();

        // Training phase.
        let started = Instant::now();
        let pb = bar(
            batches.len(),
            config.progress,
            format!("epoch {}/{}", epoch + 1, config.epochs),
        );
        let mut stats = PhaseStats::default();
        run_prefetched(
            train.source,
            &batches,
            Some(&seeds),
            config.prefetch_batches,
            epoch,
            |i, batch| {
                let masks = train.tuples.batch_masks(&batches[i])?;
                let emb = encoder.embed(&batch, true)?;
                let (loss, s) = config.loss.compute(&emb, &masks)?;
                if !s.loss.is_finite() {
                    return Err(MetricError::NonFinite {
                        epoch,
                        batch: i,
                        value: s.loss,
                    });
                }
                let grads = loss.backward()?;
                adam.step(&grads)?;
                stats.add(&s, batches[i].len());
                pb.inc(1);
                pb.set_message(format!(
                    "loss {:.4} active {:.3}",
                    stats.loss / stats.batches as f64,
                    stats.active_triplets as f64 / stats.triplets.max(1) as f64
                ));
                Ok(())
            },
        )?;
        pb.finish_and_clear();
        stats.finish(started.elapsed().as_secs_f64());

        // Validation phase.
        let val_stats = match &val {
            Some(v) => {
                let started = Instant::now();
                let pb = bar(val_batches.len(), config.progress, "validation".into());
                let mut vstats = PhaseStats::default();
                run_prefetched(
                    v.source,
                    &val_batches,
                    None,
                    config.prefetch_batches,
                    epoch,
                    |i, batch| {
                        let masks = v.tuples.batch_masks(&val_batches[i])?;
                        let emb = encoder.embed(&batch, false)?.detach();
                        let (_, s) = config.loss.compute(&emb, &masks)?;
                        vstats.add(&s, val_batches[i].len());
                        pb.inc(1);
                        Ok(())
                    },
                )?;
                pb.finish_and_clear();
                vstats.finish(started.elapsed().as_secs_f64());
                Some(vstats)
            }
            None => None,
        };

        sampler.end_epoch(stats.active_fraction);
        let record = EpochRecord {
            epoch,
            lr,
            batch_size,
            next_batch_size: sampler.batch_size(),
            train: stats,
            val: val_stats,
        };
        log::info!(
            "epoch {}/{}: lr {:.1e} batch {} loss {:.4} active {:.3} ({} batches, {:.1} s){}",
            epoch + 1,
            config.epochs,
            lr,
            batch_size,
            stats.loss,
            stats.active_fraction,
            stats.batches,
            stats.seconds,
            val_stats.map_or(String::new(), |v| format!(
                "; val loss {:.4} active {:.3}",
                v.loss, v.active_fraction
            ))
        );
        let checkpoint = Checkpoint {
            epochs_done: epoch + 1,
            model: snapshot_variables(&vars)?,
            adam: adam.state().clone(),
            sampler: sampler.state(),
            rng: RngState::capture(&rng),
        };
        sink.epoch_end(&record, &checkpoint)
            .map_err(|source| MetricError::Sink { epoch, source })?;
        outcome.records.push(record);
        outcome.checkpoint = Some(checkpoint);
    }
    Ok(outcome)
}
