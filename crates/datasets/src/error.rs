//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong while reading a dataset or a derived file.
///
/// Every variant names the file (and, for text files, the 1-based line) at fault.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A folder the layout requires does not exist.
    #[error("{what}: folder {path} does not exist")]
    MissingDir { path: PathBuf, what: &'static str },

    /// A file the layout requires does not exist.
    #[error("{what}: file {path} does not exist")]
    MissingFile { path: PathBuf, what: &'static str },

    /// The folder is not a sequence of the requested dataset.
    #[error("{path} is not a {dataset} sequence: {reason}")]
    NotASequence {
        path: PathBuf,
        dataset: &'static str,
        reason: String,
    },

    /// No sequence of the requested dataset was found under a data root.
    #[error("no {dataset} sequence found under {root}")]
    NoSequences {
        root: PathBuf,
        dataset: &'static str,
    },

    /// An I/O error while reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A CSV / text line with the wrong number of fields.
    #[error("{path}:{line}: expected {expected} fields, found {found}")]
    FieldCount {
        path: PathBuf,
        line: usize,
        expected: usize,
        found: usize,
    },

    /// A field that does not parse as a number.
    #[error("{path}:{line}: field `{field}` is not a valid {kind}: {value:?}")]
    NotANumber {
        path: PathBuf,
        line: usize,
        field: &'static str,
        kind: &'static str,
        value: String,
    },

    /// A coordinate or angle that is NaN or infinite.
    #[error("{path}:{line}: field `{field}` is not finite: {value:?}")]
    NonFinite {
        path: PathBuf,
        line: usize,
        field: &'static str,
        value: String,
    },

    /// A CSV header that differs from the one the format prescribes.
    #[error("{path}:1: unexpected header {found:?}, expected {expected:?}")]
    BadHeader {
        path: PathBuf,
        expected: &'static str,
        found: String,
    },

    /// A timestamp that is not after the previous one.
    #[error("{path}:{line}: timestamp {found} is out of order (previous line has {previous})")]
    OutOfOrder {
        path: PathBuf,
        line: usize,
        previous: i64,
        found: i64,
    },

    /// A text file with no data lines.
    #[error("{path}: no data lines")]
    NoData { path: PathBuf },

    /// A sensor file whose name is not `<integer timestamp>.<ext>`.
    #[error("{path}: file name is not an integer timestamp")]
    BadFileName { path: PathBuf },

    /// A file that is not a readable PNG.
    #[error("{path}: not a readable PNG: {reason}")]
    BadPng { path: PathBuf, reason: String },

    /// A PNG that is not 8-bit grayscale.
    #[error("{path}: expected an 8-bit grayscale PNG, found {found}")]
    PngFormat { path: PathBuf, found: String },

    /// A PNG whose size differs from the layout's.
    #[error("{path}: expected {expected} ({layout}), found {rows} rows x {cols} columns")]
    PngSize {
        path: PathBuf,
        layout: &'static str,
        expected: String,
        rows: u32,
        cols: u32,
    },

    /// A RobotCar scan with 399 azimuths while the policy is to reject such scans.
    #[error(
        "{path}: RobotCar scan has {rows} azimuth rows instead of 400 (short-scan policy: reject)"
    )]
    ShortScan { path: PathBuf, rows: u32 },

    /// A point-cloud `.bin` whose size is not a whole number of points.
    #[error(
        "{path}: size {len} bytes is not a multiple of {point_bytes} (one point = 4 x float32)"
    )]
    BinSize {
        path: PathBuf,
        len: u64,
        point_bytes: u64,
    },

    /// A point cloud with no points where one is required.
    #[error("{path}: empty point cloud")]
    EmptyPointCloud { path: PathBuf },

    /// A point with a NaN or infinite coordinate.
    #[error("{path}: point {index} has a non-finite value {values:?}")]
    NonFinitePoint {
        path: PathBuf,
        index: usize,
        values: [f32; 4],
    },

    /// A point with a coordinate beyond the plausible range: most likely a file of another
    /// layout read as float32 x, y, z, intensity points.
    #[error(
        "{path}: point {index} = {values:?} has a coordinate beyond ±{max_abs_coordinate_m} m: \
         not a cloud of float32 x, y, z, intensity points (e.g. an NCLT velodyne .bin, whose \
         8-byte points hold uint16 x, y, z)?"
    )]
    ImplausiblePoint {
        path: PathBuf,
        index: usize,
        values: [f32; 4],
        max_abs_coordinate_m: f32,
    },

    /// A point-cloud file with more points than the configured limit.
    #[error("{path}: {points} points, more than the limit of {max_points} points of one scan")]
    TooManyPoints {
        path: PathBuf,
        points: u64,
        max_points: u64,
    },

    /// A blank line between the data lines of a file where each line stands for a scan.
    #[error("{path}:{line}: blank line (each line must list one scan)")]
    BlankLine { path: PathBuf, line: usize },

    /// A text file that is not UTF-8.
    #[error("{path}: not a UTF-8 text file")]
    NotText { path: PathBuf },

    /// A path in a derived file (or given to write one) that does not lie inside the data
    /// root the file's paths are relative to.
    #[error("{path}: {reason}")]
    BadStoredPath { path: PathBuf, reason: String },

    /// An in-memory input the caller built violates a precondition.
    #[error("invalid input: {0}")]
    InvalidInput(String),

    /// A configuration value out of its valid range.
    #[error("invalid configuration `{field}`: {reason}")]
    InvalidConfig { field: &'static str, reason: String },

    /// A value that does not name a dataset, sensor or other enumerated option.
    #[error("unknown {what} {value:?} (expected one of: {expected})")]
    UnknownName {
        what: &'static str,
        value: String,
        expected: &'static str,
    },

    /// A derived JSON file that does not parse.
    #[error("{path}: invalid JSON: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },

    /// A derived file of another kind than requested.
    #[error("{path}: file is a {found:?} file, expected {expected:?}")]
    WrongFileKind {
        path: PathBuf,
        expected: &'static str,
        found: String,
    },

    /// A derived file written by another format version.
    #[error("{path}: format version {found}, this build reads version {expected}; regenerate it")]
    VersionMismatch {
        path: PathBuf,
        expected: u32,
        found: String,
    },

    /// A derived file made with other parameters than requested.
    #[error("{path}: made with {found}, but {requested} was requested; regenerate it")]
    ParamsMismatch {
        path: PathBuf,
        found: String,
        requested: String,
    },

    /// The geometric index could not be built.
    #[error("geo index: {0}")]
    GeoIndex(String),
}

/// Result alias of this crate.
pub type Result<T, E = DatasetError> = std::result::Result<T, E>;

impl DatasetError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.into(),
            source,
        }
    }
}
