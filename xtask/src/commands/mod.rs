//! One module per command; each exposes `Args` (clap) and `run(Args)`.

pub mod baselines;
pub mod compare_radar_lidar;
pub mod embed_radar;
pub mod list_readings;
pub mod prepare;
pub mod show_scan;
pub mod synth;
pub mod train_lidar;
pub mod train_radar;
