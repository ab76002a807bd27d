//! The crate's error type.

/// Everything that can go wrong in `radarloc-sparse`.
#[derive(Debug, thiserror::Error)]
pub enum SparseError {
    /// A quantisation step is not a finite positive number.
    #[error("quantize: step of axis {axis} is {value}, expected a finite positive number")]
    BadStep {
        /// Axis (0 = x, 1 = y, 2 = z).
        axis: usize,
        /// The step given.
        value: f32,
    },
    /// A point coordinate is NaN or infinite.
    #[error("quantize: point {index} has a non-finite coordinate on axis {axis} ({value})")]
    NonFinitePoint {
        /// Row of the point.
        index: usize,
        /// Axis (0 = x, 1 = y, 2 = z).
        axis: usize,
        /// The value found.
        value: f32,
    },
    /// `quantize` was given no points.
    #[error("quantize: the point cloud is empty")]
    EmptyPointCloud,
    /// A coordinate (or a point after quantisation) falls outside the packable range.
    #[error("coordinate row {row} = {coord:?} is out of range (batch 0..{max_batch}, axes {axis_min}..={axis_max})")]
    CoordinateOutOfRange {
        /// Row of the offending coordinate.
        row: usize,
        /// The coordinate (batch, x, y, z).
        coord: [i64; 4],
        /// Exclusive upper bound of the batch index.
        max_batch: usize,
        /// Smallest allowed axis value.
        axis_min: i64,
        /// Largest allowed axis value.
        axis_max: i64,
    },
    /// The same (batch, x, y, z) appears twice in a coordinate set.
    #[error("coordinate {coord:?} appears twice (rows {first} and {second})")]
    DuplicateCoordinate {
        /// The duplicated coordinate (batch, x, y, z).
        coord: [i32; 4],
        /// First row holding it.
        first: usize,
        /// Second row holding it.
        second: usize,
    },
    /// A coordinate of a set with a circular x axis lies outside `0..period`.
    #[error("coordinate row {row} has x = {x}, outside the circular axis 0..{period}")]
    OutsidePeriod {
        /// Row of the coordinate.
        row: usize,
        /// Its x.
        x: i32,
        /// The period of the x axis.
        period: u32,
    },
    /// A coordinate's batch index is not below the declared batch size.
    #[error("coordinate row {row} has batch index {batch}, but the batch size is {batch_size}")]
    BatchIndexOutOfRange {
        /// Row of the coordinate.
        row: usize,
        /// Its batch index.
        batch: i32,
        /// Declared batch size.
        batch_size: usize,
    },
    /// A layer was configured with an unusable kernel size or stride.
    #[error("{op}: bad {field} = {value} ({reason})")]
    BadConfig {
        /// The layer or op.
        op: &'static str,
        /// Which parameter.
        field: &'static str,
        /// Its value.
        value: usize,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// A tensor has the wrong shape.
    #[error("{op}: {what} has shape {got:?}, expected {expected}")]
    Shape {
        /// The op.
        op: &'static str,
        /// Which operand.
        what: &'static str,
        /// Its shape.
        got: Vec<usize>,
        /// What was expected, in words.
        expected: String,
    },
    /// Two sparse tensors that must share a coordinate set do not.
    #[error("{op}: the operands live on different coordinate sets ({left} vs {right} voxels, tensor strides {left_stride} vs {right_stride})")]
    CoordinateMismatch {
        /// The op.
        op: &'static str,
        /// Voxels of the left operand.
        left: usize,
        /// Voxels of the right operand.
        right: usize,
        /// Tensor stride of the left operand.
        left_stride: u32,
        /// Tensor stride of the right operand.
        right_stride: u32,
    },
    /// A transposed convolution's target coordinates are not `stride` times finer than its input.
    #[error("{op}: target tensor stride {target} × layer stride {stride} != input tensor stride {input}")]
    StrideMismatch {
        /// The op.
        op: &'static str,
        /// Tensor stride of the target coordinates.
        target: u32,
        /// The layer's stride.
        stride: usize,
        /// Tensor stride of the input.
        input: u32,
    },
    /// An op that needs voxels got none (training batch norm needs at least two).
    #[error("{op}: needs at least {needed} voxel(s), got {got}")]
    TooFewVoxels {
        /// The op.
        op: &'static str,
        /// Voxels needed.
        needed: usize,
        /// Voxels present.
        got: usize,
    },
    /// A per-sample pooling met a sample without voxels.
    #[error("{op}: sample {batch} of {batch_size} has no voxels")]
    EmptySample {
        /// The op.
        op: &'static str,
        /// The empty sample.
        batch: usize,
        /// Batch size.
        batch_size: usize,
    },
    /// An error from candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

impl From<SparseError> for candle_core::Error {
    fn from(e: SparseError) -> Self {
        match e {
            SparseError::Candle(c) => c,
            other => candle_core::Error::wrap(other),
        }
    }
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, SparseError>;
