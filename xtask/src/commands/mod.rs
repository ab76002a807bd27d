//! One module per command; each exposes `Args` (clap) and `run(Args)`.

pub mod baselines;
pub mod embed_radar;
pub mod list_readings;
pub mod prepare;
pub mod show_scan;
pub mod synth;
pub mod train_radar;
