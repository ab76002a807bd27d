//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `radarloc-radar-net`.
#[derive(Debug, thiserror::Error)]
pub enum RadarNetError {
    /// A weights file could not be read or does not hold the RadarLoc parameters.
    #[error("weights file {path}: {source}")]
    WeightsFile {
        /// The file.
        path: PathBuf,
        /// What candle reported.
        #[source]
        source: candle_core::Error,
    },
    /// A weights file has an extension this crate does not read.
    #[error("weights file {path}: unsupported extension (expected .pth, .pt or .safetensors)")]
    WeightsExtension {
        /// The file.
        path: PathBuf,
    },
    /// A parameter is missing from the weights or has the wrong shape.
    #[error("parameter {name}: {source}")]
    Parameter {
        /// State-dict key of the parameter.
        name: String,
        /// What candle reported.
        #[source]
        source: candle_core::Error,
    },
    /// The network input does not have a shape or dtype the network accepts.
    #[error("input {shape:?} ({dtype:?}): {reason}")]
    Input {
        /// Shape of the offending tensor.
        shape: Vec<usize>,
        /// Its dtype.
        dtype: candle_core::DType,
        /// What is wrong.
        reason: String,
    },
    /// A configuration field has a value the network cannot be built with.
    #[error("RadarLocConfig.{field}: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Result alias of this crate.
pub type Result<T, E = RadarNetError> = std::result::Result<T, E>;
