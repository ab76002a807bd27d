//! Metric learning for RadarLoc (and the LiDAR branch): losses, batch sampling, the
//! optimiser and a generic trainer. No paths and no experiment config here: the trainer
//! talks to its caller through three traits ([`Encoder`], [`BatchSource`],
//! [`CheckpointSink`]) and returns checkpoints as bytes.
//!
//! * [`loss`]: [`batch_hard_triplet_loss`] (margin 0.2, swap, mean over non-zero
//!   triplets) and [`truncated_smooth_ap_loss`], both returning [`LossStats`].
//! * [`tuples`]: [`PlaceTuples`] (positives / non-negatives of a training set) and the
//!   [`BatchMasks`] of a batch.
//! * [`sampler`]: [`PairBatchSampler`] — k = 2 pair batches, dynamic batch expansion,
//!   seeded, with a serialisable [`SamplerState`].
//! * [`optim`]: PyTorch-style [`Adam`] (L2 weight decay in the gradient) and
//!   [`MultiStepConfig`].
//! * [`trainer`]: [`train`], per-epoch train / validation phases, prefetching loader,
//!   [`EpochRecord`]s and [`Checkpoint`]s; exact resume.

pub mod checkpoint;
mod error;
pub mod loss;
pub mod optim;
pub mod rng;
pub mod sampler;
pub mod trainer;
pub mod tuples;

pub use checkpoint::{tensors_to_safetensors, Checkpoint, NamedTensor};
pub use error::{MetricError, Result};
pub use loss::{
    batch_hard_triplet_loss, mine_batch_hard, truncated_smooth_ap_loss, DistanceStats, LossConfig,
    LossKind, LossStats, Triplet,
};
pub use optim::{Adam, AdamConfig, AdamState, MultiStepConfig, ParamMoments};
pub use rng::{seeded_rng, RngState};
pub use sampler::{BatchSamplerConfig, PairBatchSampler, SamplerState};
pub use trainer::{
    restore_variables, snapshot_variables, train, BatchSource, BoxError, CheckpointSink, Encoder,
    EpochRecord, PhaseStats, TrainOutcome, TrainSet, TrainerConfig,
};
pub use tuples::{BatchMasks, PlaceTuples};
