//! The crate's single error type: the library crates' errors plus run-folder and config
//! problems, each naming the file at fault.

use std::path::PathBuf;

/// Everything that can go wrong in an experiment.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// Reading a dataset or a derived file.
    #[error(transparent)]
    Dataset(#[from] radarloc_datasets::DatasetError),

    /// Decoding, downsampling or writing a polar image.
    #[error(transparent)]
    Polar(#[from] radarloc_polar::PolarError),

    /// Generating the synthetic world.
    #[error(transparent)]
    Sim(#[from] radarloc_sim::SimError),

    /// Metric learning / training.
    #[error(transparent)]
    Metric(#[from] radarloc_metric::MetricError),

    /// The radar network (weights, input, kernels).
    #[error(transparent)]
    RadarNet(#[from] radarloc_radar_net::RadarNetError),

    /// A LiDAR scan the MinkLoc preprocessing rejects (empty, all ground, NaN, out of range).
    #[error("{path}: {source}")]
    Lidar {
        path: PathBuf,
        #[source]
        source: radarloc_lidar_net::LidarNetError,
    },

    /// The LiDAR network (building, weights, batches).
    #[error(transparent)]
    LidarNet(#[from] radarloc_lidar_net::LidarNetError),

    /// Retrieval, evaluation or reports.
    #[error(transparent)]
    Retrieval(#[from] radarloc_retrieval::RetrievalError),

    /// A file or folder that could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A configuration file that does not parse or holds an invalid value.
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },

    /// A JSON file that could not be written or read.
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },

    /// The request cannot be carried out on the data found.
    #[error("{0}")]
    Invalid(String),
}

impl ExperimentError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ExperimentError::Io {
            path: path.into(),
            source,
        }
    }
}

/// Result of this crate.
pub type Result<T, E = ExperimentError> = std::result::Result<T, E>;
