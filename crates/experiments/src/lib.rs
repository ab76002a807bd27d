//! Typed experiment configs and one function per experiment. The only crate that knows
//! configs and run folders; `xtask` calls into it, nothing else depends on it.
//!
//! Each experiment is a module whose stages have modules of their own (config, data, model,
//! evaluation, report); what radar and LiDAR share lives beside them: [`config`] (one TOML
//! overlay for every experiment), [`run_dir`] (run folders, checkpoints), [`splits`]
//! (training / validation split, leak check) and [`report`] (report files, tables, plots).

pub mod baselines;
pub mod compare;
pub mod config;
pub mod embed;
pub mod embed_lidar;
mod error;
pub mod evaluate;
pub mod list_readings;
pub mod localize;
pub mod localizer;
pub mod map;
pub mod prepare;
pub mod progress;
pub mod report;
pub mod run_dir;
pub mod show_scan;
pub mod splits;
pub mod synth;
pub mod train_lidar;
pub mod train_radar;

pub use error::{ExperimentError, Result};

impl config::ExperimentConfig for prepare::PrepareConfig {}
impl config::ExperimentConfig for baselines::BaselinesConfig {}
impl config::ExperimentConfig for radarloc_polar::DecodeConfig {}
impl config::ExperimentConfig for radarloc_datasets::DatasetConfig {}
