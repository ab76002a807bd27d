//! LiDAR branch of RadarLoc: the MinkLoc sparse network and its point preprocessing.
//!
//! * [`preprocess`](mod@preprocess): validation (empty / NaN clouds), ground removal (z below −0.9 m for
//!   MulRan), polar (1° × 0.3 m × 0.2 m) and Cartesian quantisers, range limits; the
//!   result is a [`VoxelCloud`] whose every voxel has the constant feature 1. Off by
//!   default and not in the paper: a circular sector axis (`circular = true`; the
//!   convolutions wrap the sector index around).
//! * [`augment`](mod@augment): seeded training augmentation (jitter, point removal, translation, block
//!   erasing, rotation about z, axis flip; off by default and not in the paper: a horizontal
//!   shift and a half turn).
//!
//! * [`model`]: [`MinkLoc`] (conv0 5³, seven stride-2 levels with ECA basic blocks, a
//!   top-down head from levels 5–7 to 256 channels, GeM) on the `sparse` crate, in train
//!   and eval modes; [`MinkLocBatch`] puts quantised clouds on one coordinate set
//!   ([`MinkLoc::batch`] builds the one a network reads). Off by default and not in the
//!   paper: half-turn pooling ([`MinkLocConfig::half_turn_pooling`]), which describes each
//!   cloud together with its 180° turn, so the descriptor is exactly half-turn invariant.
//!
//! The crate sees no path and no experiment config: callers pass points and plain configs.

pub mod augment;
mod error;
pub mod model;
pub mod preprocess;

pub use augment::{augment, PointAugmentConfig};
pub use error::{LidarNetError, Result};
pub use model::{is_buffer, seeded_init, MinkLoc, MinkLocBatch, MinkLocConfig};
pub use preprocess::{
    preprocess, quantize, remove_ground, validate_points, xyz, PreprocessConfig, QuantizerConfig,
    VoxelCloud,
};
