//! `cargo xtask <command>`: the radarloc-rs command line (see `.cargo/config.toml`).
//!
//! Thin by design (the cargo-xtask pattern): every command parses its flags, then
//! calls one function of `radarloc-experiments`.

mod commands;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "cargo xtask",
    about = "radarloc-rs: radar place recognition without PyTorch"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print, per sequence and sensor, the reading counts and every kept reading of a dataset.
    ListReadings(commands::list_readings::Args),
    /// Downsample raw radar scans to polar_384_128/ and polar_120_40/ and build tuples and evaluation sets.
    Prepare(commands::prepare::Args),
    /// Render one polar radar scan (any supported layout) as a Cartesian PNG.
    ShowScan(commands::show_scan::Args),
    /// Generate a synthetic world and write its sensor data in the real MulRan / RobotCar formats.
    Synth(commands::synth::Args),
    /// Evaluate the hand-crafted baselines (Ring key, ScanContext) on every evaluation set found.
    Baselines(commands::baselines::Args),
    /// Compute RadarLoc descriptors for a folder of downsampled scans or a tensor (eval mode).
    EmbedRadar(commands::embed_radar::Args),
    /// Compute MinkLoc descriptors of a folder of LiDAR scans with a train-lidar run (eval mode).
    EmbedLidar(commands::embed_lidar::Args),
    /// Train RadarLoc and evaluate it beside the baselines (the paper's main experiment).
    TrainRadar(commands::train_radar::Args),
    /// Evaluate a trained run (RadarLoc, VGG-16/NetVLAD or MinkLoc) on any data root.
    Evaluate(commands::evaluate::Args),
    /// Embed every kept reading of one sequence with a run's model into a map folder.
    BuildMap(commands::build_map::Args),
    /// Localise the scans of a sequence or a folder of raw scans against a map.
    Localize(commands::localize::Args),
    /// Train MinkLoc (the LiDAR branch) and evaluate it on every LiDAR evaluation set.
    TrainLidar(commands::train_lidar::Args),
    /// Train (or load) RadarLoc and MinkLoc on the same data and print the paper's Table 3.
    CompareRadarLidar(commands::compare_radar_lidar::Args),
    /// Seeded mutation fuzzing of the dataset and scan readers (`--target <reader> --seconds N`).
    Fuzz(commands::fuzz::Args),
}

fn main() -> anyhow::Result<()> {
    // SAFETY: first thing in `main`, before any other thread exists (no logger, rayon or
    // candle pool yet). What and why: the `radarloc-process` crate docs.
    let applied = unsafe { radarloc_process::apply_defaults() };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    log::debug!(
        "CANDLE_NUM_THREADS={}, {}",
        applied.candle_threads,
        applied.malloc
    );
    match Cli::parse().command {
        Command::ListReadings(args) => commands::list_readings::run(args),
        Command::Prepare(args) => commands::prepare::run(args),
        Command::ShowScan(args) => commands::show_scan::run(args),
        Command::Synth(args) => commands::synth::run(args),
        Command::Baselines(args) => commands::baselines::run(args),
        Command::EmbedRadar(args) => commands::embed_radar::run(args),
        Command::EmbedLidar(args) => commands::embed_lidar::run(args),
        Command::Evaluate(args) => commands::evaluate::run(args),
        Command::BuildMap(args) => commands::build_map::run(args),
        Command::Localize(args) => commands::localize::run(args),
        Command::TrainRadar(args) => commands::train_radar::run(args),
        Command::TrainLidar(args) => commands::train_lidar::run(args),
        Command::CompareRadarLidar(args) => commands::compare_radar_lidar::run(args),
        Command::Fuzz(args) => commands::fuzz::run(args),
    }
}
