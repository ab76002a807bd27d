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
    /// Train RadarLoc and evaluate it beside the baselines (the paper's main experiment).
    TrainRadar(commands::train_radar::Args),
    /// Train MinkLoc (the LiDAR branch) and evaluate it on every LiDAR evaluation set.
    TrainLidar(commands::train_lidar::Args),
    /// Train (or load) RadarLoc and MinkLoc on the same data and print the paper's Table 3.
    CompareRadarLidar(commands::compare_radar_lidar::Args),
}

/// Turns candle's element-wise thread pool off unless the user set `CANDLE_NUM_THREADS`.
///
/// candle 0.11.1 runs every element-wise op of ≥ 64 Ki elements (among them the `zeros_like`
/// and `add` its backprop does for every node's input gradients) on its own "barrier pool" of
/// `CANDLE_NUM_THREADS − 1` threads (default: rayon's thread count), whose workers spin
/// 25 000 iterations after each op — on the same cores as the rayon workers that run this
/// project's kernels. With the pool off (`CANDLE_NUM_THREADS=1`) those ops run on the calling
/// thread; the RadarLoc and MinkLoc training steps were faster that way at 2 threads
/// (BENCHMARKS.md, sparse section). Rayon's own thread count (`RAYON_NUM_THREADS`) is not
/// touched.
fn default_candle_threads() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // Sound: called first thing in `main`, while the process is still single-threaded
        // (no logger, rayon or candle pool has started), so nothing reads the environment
        // concurrently; candle reads the variable when it first builds its pool, later.
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}

fn main() -> anyhow::Result<()> {
    default_candle_threads();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    match Cli::parse().command {
        Command::ListReadings(args) => commands::list_readings::run(args),
        Command::Prepare(args) => commands::prepare::run(args),
        Command::ShowScan(args) => commands::show_scan::run(args),
        Command::Synth(args) => commands::synth::run(args),
        Command::Baselines(args) => commands::baselines::run(args),
        Command::EmbedRadar(args) => commands::embed_radar::run(args),
        Command::TrainRadar(args) => commands::train_radar::run(args),
        Command::TrainLidar(args) => commands::train_lidar::run(args),
        Command::CompareRadarLidar(args) => commands::compare_radar_lidar::run(args),
    }
}
