//! `cargo xtask localize --map MAP_DIR --run RUN_DIR --scans PATH [--k 5] --out OUT.csv`:
//! the scans of a sequence folder or of a folder of raw scans localised against a map: one
//! CSV row per scan and rank, the top-1 error fractions when the scans have poses, and a
//! trajectory plot beside the CSV (`OUT.png`).

use std::path::PathBuf;

use radarloc_experiments::localize::{localize, LocalizeRequest};
use radarloc_experiments::map::{AnnConfig, MapIndex};

/// Arguments of `localize`.
#[derive(clap::Args)]
pub struct Args {
    /// The map folder (written by build-map).
    #[arg(long)]
    map: PathBuf,
    /// The run the map was built with.
    #[arg(long)]
    run: PathBuf,
    /// A sequence folder (MulRan / RobotCar layout, with poses) or a folder of raw scans.
    #[arg(long)]
    scans: PathBuf,
    /// Matches per scan.
    #[arg(long, default_value_t = 5)]
    k: usize,
    /// Only the scans inside the sequence's test regions (its evaluation set's queries).
    #[arg(long)]
    within_test_regions: bool,
    /// Search an HNSW graph built at load time instead of exact kNN (maps of millions of
    /// scans).
    #[arg(long)]
    approximate: bool,
    /// Candidates of the approximate search (HNSW ef; at least --k).
    #[arg(long, default_value_t = AnnConfig::default().ef_search)]
    ef_search: usize,
    /// Candidates while building the approximate index (HNSW efConstruction): higher
    /// builds a better graph, more slowly.
    #[arg(long, default_value_t = AnnConfig::default().ef_construction)]
    ef_construction: usize,
    /// The CSV to write (the plot goes beside it, as .png).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let index = if args.approximate {
        MapIndex::Approximate(AnnConfig {
            ef_search: args.ef_search,
            ef_construction: args.ef_construction,
            ..AnnConfig::default()
        })
    } else {
        MapIndex::Exact
    };
    let s = localize(&LocalizeRequest {
        map: args.map,
        run: args.run,
        scans: args.scans,
        k: args.k,
        out: args.out,
        within_test_regions: args.within_test_regions,
        index,
    })?;
    println!(
        "{} scans localised: {} ({:.3} ms of map search per scan), plot {}",
        s.scans,
        s.out.display(),
        s.search_ms_per_scan,
        s.plot.display()
    );
    if let Some(e) = &s.errors {
        println!(
            "top-1 within 5 m: {:.4}, within 10 m: {:.4} of the {} scans with a map entry within {} m \
             (median error {:.2} m); of all scans with poses: {:.4} / {:.4}",
            e.within_5m,
            e.within_10m,
            e.evaluated,
            e.filter_radius_m,
            e.median_error_m,
            e.all_within_5m,
            e.all_within_10m
        );
    }
    Ok(())
}
