//! `cargo xtask list-readings`: reading counts and kept readings of a dataset.

use std::path::PathBuf;

use radarloc_experiments::config::load_toml_or_default;
use radarloc_experiments::list_readings::{list_readings, write_table};

/// Arguments of `list-readings`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (holds the sequence / traversal folders).
    #[arg(long)]
    data_root: PathBuf,
    /// Dataset layout.
    #[arg(long, value_parser = ["mulran", "robotcar"])]
    dataset: String,
    /// Only this sequence (folder name under the data root).
    #[arg(long)]
    sequence: Option<String>,
    /// Only this sensor (default: every sensor present).
    #[arg(long, value_parser = ["radar", "lidar"])]
    sensor: Option<String>,
    /// TOML overriding parts of the reader / selection defaults (the `DatasetConfig` of
    /// radarloc-datasets, e.g. `[robotcar] pose_source = "gps"`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let config = load_toml_or_default(args.config.as_deref())?;
    let sensor = args.sensor.as_deref().map(str::parse).transpose()?;
    let report = list_readings(
        &args.data_root,
        args.dataset.parse()?,
        args.sequence.as_deref(),
        sensor,
        &config,
    )?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        write_table(&report, &mut std::io::stdout().lock())?;
    }
    Ok(())
}
