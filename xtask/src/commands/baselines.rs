//! `cargo xtask baselines`: Ring key and ScanContext Recall@N on every prepared evaluation
//! set, with and without randomly rotated queries; prints the paper's Table 2 rows.

use std::path::PathBuf;

use radarloc_experiments::baselines::{baselines, default_out_dir, BaselinesConfig};
use radarloc_experiments::config::load_toml_or_default;

/// Arguments of `baselines`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (holds the sequences and `prepared/` written by `cargo xtask prepare`).
    #[arg(long)]
    data_root: PathBuf,
    /// Dataset layout.
    #[arg(long, value_parser = ["mulran", "robotcar"])]
    dataset: String,
    /// Output folder for the JSON / Markdown / PNG reports (default: runs/baselines-<dataset>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// TOML overriding parts of the paper defaults (recall radii, candidates, seed...).
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let config: BaselinesConfig = load_toml_or_default(args.config.as_deref())?;
    let kind = args.dataset.parse()?;
    let out = args.out.unwrap_or_else(|| default_out_dir(kind));
    let summary = baselines(&args.data_root, kind, &out, &config)?;
    for r in &summary.reports {
        println!(
            "{}: {} map, {} queries, {} evaluated",
            r.set,
            r.num_map,
            r.num_queries,
            r.num_evaluated().unwrap_or(0)
        );
    }
    println!("\n{}", summary.table);
    println!("reports written to {}", summary.out_dir.display());
    Ok(())
}
