//! The crate's error type. The crate sees no path: callers add the file a cloud came from.

/// Everything that can go wrong in `radarloc-lidar-net`.
#[derive(Debug, thiserror::Error)]
pub enum LidarNetError {
    /// The point cloud has no point at all.
    #[error("empty point cloud")]
    EmptyCloud,
    /// A point has a NaN or infinite coordinate.
    #[error("point {index} is not finite: {values:?}")]
    NonFinitePoint {
        /// Index of the first offending point.
        index: usize,
        /// Its coordinates.
        values: [f32; 3],
    },
    /// Every point lies below the ground level (nothing left after ground removal).
    #[error("all {points} points are at or below the ground level z = {ground_z} m")]
    AllGround {
        /// Points in the cloud.
        points: usize,
        /// The ground level used.
        ground_z: f32,
    },
    /// Every point above the ground lies outside the quantiser's range.
    #[error(
        "all {points} points above the ground lie outside the quantiser range \
         ({min_range_m}–{max_range_m} m from the sensor, |z| ≤ {max_abs_z_m} m)"
    )]
    OutOfRange {
        /// Points above the ground.
        points: usize,
        /// Nearest distance kept (no-return points lie at the sensor).
        min_range_m: f32,
        /// Horizontal range limit.
        max_range_m: f32,
        /// Height limit.
        max_abs_z_m: f32,
    },
    /// A configuration field has a value that cannot be used.
    #[error("{config}.{field}: {reason}")]
    Config {
        /// The config struct.
        config: &'static str,
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A batch without any cloud, or with an element the network cannot take.
    #[error("batch: {0}")]
    Batch(String),
    /// A weights file does not hold the MinkLoc parameters.
    #[error("weights: {0}")]
    Weights(String),
    /// A sparse tensor operation failed.
    #[error(transparent)]
    Sparse(#[from] radarloc_sparse::SparseError),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

impl LidarNetError {
    pub(crate) fn config(
        config: &'static str,
        field: &'static str,
        reason: impl Into<String>,
    ) -> Self {
        LidarNetError::Config {
            config,
            field,
            reason: reason.into(),
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = LidarNetError> = std::result::Result<T, E>;
