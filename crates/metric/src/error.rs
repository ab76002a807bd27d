//! The crate's single error type. Variants name the field, tensor or batch at fault.

/// Everything that can go wrong in metric learning.
#[derive(Debug, thiserror::Error)]
pub enum MetricError {
    /// A configuration value out of range.
    #[error("invalid config field `{field}` = {value}: {reason}")]
    Config {
        field: &'static str,
        value: String,
        reason: String,
    },

    /// Embeddings or masks of the wrong shape, or non-finite values.
    #[error("invalid {what}: {reason}")]
    Input { what: &'static str, reason: String },

    /// Place tuples that cannot be used (index out of range, no usable anchor...).
    #[error("place tuples: {0}")]
    Tuples(String),

    /// A candle operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),

    /// A checkpoint that cannot be written or read back.
    #[error("checkpoint: {0}")]
    Checkpoint(String),

    /// The data source failed to deliver a batch (e.g. an unreadable image).
    #[error("batch {batch} of epoch {epoch}: {source}")]
    Source {
        epoch: usize,
        batch: usize,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },

    /// The checkpoint sink failed (file system, or a simulated crash in tests).
    #[error("after epoch {epoch}: {source}")]
    Sink {
        epoch: usize,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },

    /// The loss became NaN or infinite.
    #[error("non-finite loss {value} at epoch {epoch}, batch {batch}")]
    NonFinite {
        epoch: usize,
        batch: usize,
        value: f64,
    },
}

impl MetricError {
    pub(crate) fn config(field: &'static str, value: impl ToString, reason: &str) -> Self {
        MetricError::Config {
            field,
            value: value.to_string(),
            reason: reason.to_string(),
        }
    }
}

/// Result of this crate.
pub type Result<T, E = MetricError> = std::result::Result<T, E>;
