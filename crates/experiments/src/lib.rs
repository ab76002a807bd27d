//! Typed experiment configs and one function per experiment. The only crate that knows
//! configs and run folders; `xtask` calls into it, nothing else depends on it.

pub mod baselines;
pub mod compare;
pub mod config;
pub mod embed;
mod error;
pub mod list_readings;
pub mod prepare;
pub mod run_dir;
pub mod show_scan;
pub mod synth;
pub mod train_lidar;
pub mod train_radar;

pub use error::{ExperimentError, Result};
