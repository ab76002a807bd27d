//! `cargo xtask prepare`: downsampled images, training tuples and evaluation sets.

use std::path::PathBuf;

use radarloc_experiments::config::load_toml_or_default;
use radarloc_experiments::prepare::{prepare, PrepareConfig};

/// Arguments of `prepare`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (holds the sequence / traversal folders).
    #[arg(long)]
    data_root: PathBuf,
    /// Dataset layout.
    #[arg(long, value_parser = ["mulran", "robotcar"])]
    dataset: String,
    /// Sensors to prepare (default: the config's, radar).
    #[arg(long, value_delimiter = ',', value_parser = ["radar", "lidar"])]
    sensor: Vec<String>,
    /// TOML overriding parts of the paper defaults (e.g. `configs/prepare.toml`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let config: PrepareConfig = load_toml_or_default(args.config.as_deref())?;
    let kind = args.dataset.parse()?;
    let sensors = args
        .sensor
        .iter()
        .map(|s| s.parse())
        .collect::<Result<Vec<_>, _>>()?;
    let sensors = (!sensors.is_empty()).then_some(sensors.as_slice());
    let summary = prepare(&args.data_root, kind, &config, sensors)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!(
        "{:<40} {:>6} {:>6} {:>6} {:>8} {:>8}",
        "sequence", "sensor", "kept", "train", "test", "images"
    );
    for s in &summary.sequences {
        println!(
            "{:<40} {:>6} {:>6} {:>6} {:>8} {:>8}",
            s.name,
            s.sensor.name(),
            s.counts.kept,
            if s.has_test_regions {
                s.train_readings.to_string()
            } else {
                "-".into()
            },
            s.test_readings,
            format!("{}+{}", s.images_written, s.images_up_to_date)
        );
    }
    for t in &summary.train {
        println!(
            "train ({}): {} readings from {}, {:.1} positives each, {} without positive -> {}",
            t.sensor.name(),
            t.readings,
            t.sequences.join(", "),
            t.mean_positives,
            t.without_positive,
            t.path.display()
        );
    }
    for e in &summary.eval_sets {
        println!(
            "eval {} ({}): map {} × {}, query {} × {} ({} dropped) -> {}",
            e.name,
            e.sensor.name(),
            e.map,
            e.map_readings,
            e.query,
            e.query_readings,
            e.dropped_queries,
            e.path.display()
        );
    }
    for n in &summary.notes {
        println!("note: {n}");
    }
    Ok(())
}
