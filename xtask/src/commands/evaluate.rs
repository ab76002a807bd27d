//! `cargo xtask evaluate --run RUN_DIR --data-root D --dataset mulran|robotcar`: a trained
//! run evaluated on any data root with its own model settings (reports, Recall@N plots and
//! one hit / miss map plot per evaluation set).

use std::path::PathBuf;

use radarloc_experiments::evaluate::{evaluate, EvaluateRequest};
use radarloc_experiments::report::recall_console_table;

/// Arguments of `evaluate`.
#[derive(clap::Args)]
pub struct Args {
    /// A train-radar (RadarLoc, VGG-16/NetVLAD) or train-lidar (MinkLoc) run folder.
    #[arg(long)]
    run: PathBuf,
    /// Data root to evaluate on (prepared there if needed).
    #[arg(long)]
    data_root: PathBuf,
    /// Layout of the data root: mulran or robotcar.
    #[arg(long)]
    dataset: String,
    /// Overrides of the run's [prepare] and [eval] sections (e.g. test regions or extra
    /// map/query pairs of this data root).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder (default <run>/evaluate-<data root name>-<dataset>).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let report = evaluate(&EvaluateRequest {
        run: args.run,
        data_root: args.data_root,
        dataset: args.dataset.parse()?,
        config: args.config,
        out: args.out,
    })?;
    print!("{}", recall_console_table(&report.recall_at_1));
    println!(
        "{} of {} on {}: reports and {} map plots in {} ({:.0} s)",
        report.method,
        report.run.display(),
        report.data_root.display(),
        report.map_plots.len(),
        report.out.display(),
        report.seconds
    );
    Ok(())
}
