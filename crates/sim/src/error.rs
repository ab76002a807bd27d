//! The crate's error type: every variant names the file or field at fault.

use std::path::PathBuf;

/// Errors of the synthetic world generator and its writers.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A directory could not be created.
    #[error("cannot create directory {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A PNG could not be encoded or written.
    #[error("cannot write PNG {path}: {source}")]
    Png {
        path: PathBuf,
        #[source]
        source: png::EncodingError,
    },
    /// The `synth.json` manifest is malformed.
    #[error("malformed manifest {path}: {reason}")]
    Manifest { path: PathBuf, reason: String },
    /// A configuration value is out of range.
    #[error("invalid configuration field `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    /// An unknown preset, scale or sensor name.
    #[error("unknown {what} `{name}` (expected one of: {expected})")]
    UnknownName {
        what: &'static str,
        name: String,
        expected: &'static str,
    },
    /// The output folder holds files that are not a previous synthetic dataset.
    #[error(
        "output folder {path} is not empty and holds no synth.json manifest; \
         refusing to write synthetic data into it"
    )]
    ForeignOutput { path: PathBuf },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, SimError>;
