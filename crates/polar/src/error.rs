//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong in `radarloc-polar`.
///
/// Variants that come from a file carry its path; variants that come from an in-memory
/// operation name the argument or configuration field at fault.
#[derive(Debug, thiserror::Error)]
pub enum PolarError {
    /// The file could not be opened, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The file is not a decodable PNG (bad signature, corrupt or truncated data).
    #[error("{path}: not a valid PNG: {source}")]
    PngDecode {
        path: PathBuf,
        #[source]
        source: png::DecodingError,
    },

    /// The PNG could not be encoded.
    #[error("{path}: cannot encode PNG: {source}")]
    PngEncode {
        path: PathBuf,
        #[source]
        source: png::EncodingError,
    },

    /// The PNG is not 8-bit single-channel grayscale.
    #[error(
        "{path}: expected an 8-bit grayscale PNG, found {bit_depth}-bit {color_type} \
         (radar scans are 8-bit grayscale)"
    )]
    UnsupportedPixelFormat {
        path: PathBuf,
        bit_depth: u8,
        color_type: String,
    },

    /// The image has a size that none of the expected layouts has.
    #[error("{path}: unexpected image size {width}×{height} (width×height); expected {expected}")]
    UnexpectedSize {
        path: PathBuf,
        width: usize,
        height: usize,
        expected: String,
    },

    /// A scan has fewer azimuths than the layout requires and the configuration says to
    /// reject it (`MissingAzimuthPolicy::Reject`).
    #[error(
        "{path}: scan has {found} azimuths, expected {expected} (dropped packets); rejected \
         by missing_azimuth_policy = \"reject\""
    )]
    MissingAzimuths {
        path: PathBuf,
        found: usize,
        expected: usize,
    },

    /// An Oxford-form scan whose per-azimuth timestamps are not positive and strictly
    /// increasing (blank metadata columns, or pixels of another format).
    #[error(
        "{path}: azimuth {azimuth} has timestamp {found} {unit}: {reason}; per-azimuth \
         timestamps must be positive and strictly increasing"
    )]
    BadAzimuthTimestamp {
        path: PathBuf,
        azimuth: usize,
        found: i64,
        unit: &'static str,
        reason: String,
    },

    /// An in-memory buffer does not match the dimensions it is declared with.
    #[error("{what}: expected {expected} values, found {found}")]
    ShapeMismatch {
        what: String,
        expected: usize,
        found: usize,
    },

    /// A requested resize is not a supported area downscale.
    #[error("cannot area-resize {src_width}×{src_height} to {dst_width}×{dst_height}: {reason}")]
    UnsupportedResize {
        src_width: usize,
        src_height: usize,
        dst_width: usize,
        dst_height: usize,
        reason: &'static str,
    },

    /// A configuration value is out of its valid range.
    #[error("invalid configuration: {field} = {value}: {reason}")]
    InvalidConfig {
        field: &'static str,
        value: String,
        reason: &'static str,
    },

    /// An image or batch argument is unusable (empty, mismatched sizes...).
    #[error("invalid input {what}: {reason}")]
    InvalidInput { what: String, reason: String },
}

/// Shorthand for `Result<T, PolarError>`.
pub type Result<T, E = PolarError> = std::result::Result<T, E>;
