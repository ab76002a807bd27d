//! The crate's single error type: the library crates' errors plus run-folder, config and
//! data problems, each naming the file, folder or config key at fault.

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

    /// A configuration file that does not parse.
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },

    /// A configuration value that cannot work: the experiment, the `[section] key` and why.
    #[error("{experiment} config: {message}")]
    InvalidConfig {
        experiment: &'static str,
        message: String,
    },

    /// A JSON file that could not be written or read.
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },

    /// A name (model, dataset, sensor) that is not one of the known ones.
    #[error("unknown {what} {name:?}: expected one of {expected}")]
    UnknownName {
        what: &'static str,
        name: String,
        expected: &'static str,
    },

    /// A run folder that already holds what a new run would write.
    #[error("{dir} already holds a {what}: {hint}")]
    RunExists {
        dir: PathBuf,
        what: &'static str,
        hint: String,
    },

    /// A run folder (or file of one) that lacks what the request needs.
    #[error("{path}: {message}")]
    BadRun { path: PathBuf, message: String },

    /// A data root without the data the experiment needs.
    #[error("{root}: {message}")]
    NoData { root: PathBuf, message: String },

    /// A training or validation reading that also belongs to an evaluation set.
    #[error("{reading} is a {split} reading and also in evaluation set {set}: the splits leak")]
    SplitLeak {
        reading: PathBuf,
        split: &'static str,
        set: String,
    },

    /// A model that could not be built, initialised or run (the model and the cause).
    #[error("{model}: {message}")]
    Model {
        model: &'static str,
        message: String,
    },

    /// An input file (image folder, tensor, output path) the command cannot use.
    #[error("{path}: {message}")]
    Input { path: PathBuf, message: String },

    /// A batch, descriptor block or option whose sizes do not fit together.
    #[error("{0}")]
    Shape(String),
}

impl ExperimentError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ExperimentError::Io {
            path: path.into(),
            source,
        }
    }

    /// A [`ExperimentError::BadRun`] naming `path`.
    pub fn bad_run(path: impl Into<PathBuf>, message: impl std::fmt::Display) -> Self {
        ExperimentError::BadRun {
            path: path.into(),
            message: message.to_string(),
        }
    }

    /// A [`ExperimentError::NoData`] naming `root`.
    pub fn no_data(root: impl Into<PathBuf>, message: impl std::fmt::Display) -> Self {
        ExperimentError::NoData {
            root: root.into(),
            message: message.to_string(),
        }
    }

    /// A [`ExperimentError::Input`] naming `path`.
    pub fn input(path: impl Into<PathBuf>, message: impl std::fmt::Display) -> Self {
        ExperimentError::Input {
            path: path.into(),
            message: message.to_string(),
        }
    }

    /// A [`ExperimentError::Model`] of `model`.
    pub fn model(model: &'static str, message: impl std::fmt::Display) -> Self {
        ExperimentError::Model {
            model,
            message: message.to_string(),
        }
    }
}

/// Result of this crate.
pub type Result<T, E = ExperimentError> = std::result::Result<T, E>;
