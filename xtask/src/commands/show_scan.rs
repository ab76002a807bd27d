//! `cargo xtask show-scan FILE --out OUT.png`: Cartesian view of a polar radar scan.

use std::path::PathBuf;

use radarloc_experiments::config::load_toml_or_default;
use radarloc_experiments::show_scan::{
    show_scan, AzimuthZero, CartesianConfig, ScanLayout, ShowScanOptions,
};

/// Arguments of `show-scan`.
#[derive(clap::Args)]
pub struct Args {
    /// Scan PNG: raw MulRan polar, MulRan polar_oxford_form, RobotCar radar, or a downsampled
    /// image of 384 × 128 or 120 × 40 (recognised from its size; any other size is refused).
    file: PathBuf,
    /// Output PNG (8-bit grayscale, sensor at the centre).
    #[arg(long)]
    out: PathBuf,
    /// Output width and height in pixels.
    #[arg(long, default_value_t = 1024)]
    size: usize,
    /// Half-width of the rendered square in metres (default: the scan's full range).
    #[arg(long)]
    max_range: Option<f64>,
    /// Where azimuth 0 (the sensor's forward axis) points: up, or along +x (right).
    #[arg(long, value_parser = ["up", "plus-x"], default_value = "up")]
    zero: String,
    /// Intensity gain (radar scans are dark).
    #[arg(long, default_value_t = 1.0)]
    gain: f32,
    /// Dataset a downsampled image comes from (range resolution, azimuth direction).
    #[arg(long, value_parser = ["mulran", "robotcar"], default_value = "mulran")]
    source: String,
    /// TOML overriding the decoding defaults (`DecodeConfig` of radarloc-polar, e.g.
    /// `missing_azimuth_policy = "reject"`).
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let options = ShowScanOptions {
        file: args.file,
        out: args.out,
        cartesian: CartesianConfig {
            size_px: args.size,
            max_range_m: args.max_range,
            azimuth_zero: if args.zero == "plus-x" {
                AzimuthZero::PlusX
            } else {
                AzimuthZero::Up
            },
            gain: args.gain,
        },
        decode: load_toml_or_default(args.config.as_deref())?,
        source_hint: if args.source == "robotcar" {
            ScanLayout::RobotCar
        } else {
            ScanLayout::MulranPolar
        },
    };
    let summary = show_scan(&options)?;
    log::info!(
        "{}: {} scan, {} range bins × {} azimuths at {:.4} m/bin, {:.1} m shown → {} ({}×{} px)",
        summary.file.display(),
        summary.layout,
        summary.range_bins,
        summary.azimuths,
        summary.range_resolution_m,
        summary.max_range_m,
        summary.out.display(),
        summary.size_px,
        summary.size_px
    );
    Ok(())
}
