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

/// Keeps freed memory in the process (glibc) unless malloc was tuned through the environment.
///
/// By default glibc serves blocks above a dynamic threshold (≤ 32 MiB) with fresh mappings and
/// hands the heap's free top back to the kernel once it exceeds twice that threshold. The
/// training steps allocate and free buffers of several MB per op (conv and batch-norm outputs,
/// candle's `zeros_like` and `add` for every gradient), so every step page-faulted those pages
/// in again. A fixed 32 MiB mmap threshold (the dynamic one's ceiling) and a 1 GiB trim
/// threshold let the next step reuse them; the RadarLoc and MinkLoc training steps were faster
/// this way, at ≈ 5 % more peak memory (BENCHMARKS.md, sparse section). `GLIBC_TUNABLES`,
/// `MALLOC_MMAP_THRESHOLD_` or `MALLOC_TRIM_THRESHOLD_` in the environment leave glibc's
/// settings alone.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    use std::os::raw::c_int;
    // glibc's <malloc.h>
    const M_TRIM_THRESHOLD: c_int = -1;
    const M_MMAP_THRESHOLD: c_int = -3;
    extern "C" {
        fn mallopt(param: c_int, value: c_int) -> c_int;
    }
    let tuned = [
        "GLIBC_TUNABLES",
        "MALLOC_MMAP_THRESHOLD_",
        "MALLOC_TRIM_THRESHOLD_",
    ]
    .iter()
    .any(|v| std::env::var_os(v).is_some());
    if !tuned {
        // SAFETY: `mallopt` only sets glibc's allocator parameters (it takes the arena lock
        // itself); called first thing in `main`, before any other thread exists.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, 1 << 30);
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

fn main() -> anyhow::Result<()> {
    default_candle_threads();
    keep_freed_memory();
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
