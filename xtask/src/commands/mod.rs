//! One module per command; each exposes `Args` (clap) and `run(Args)`.

pub mod baselines;
pub mod build_map;
pub mod compare_radar_lidar;
pub mod embed_lidar;
pub mod embed_radar;
pub mod evaluate;
pub mod fuzz;
pub mod list_readings;
pub mod localize;
pub mod prepare;
pub mod show_scan;
pub mod synth;
pub mod train_lidar;
pub mod train_radar;

/// The repository root (the synthetic data folders, `configs/` and `runs/` live there).
pub fn repo_root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(std::path::Path::to_path_buf)
        .unwrap_or_else(|| std::path::PathBuf::from("."))
}
