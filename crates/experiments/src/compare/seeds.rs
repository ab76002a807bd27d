//! `compare-radar-lidar --seeds 0,1,2`: one comparison per seed (weights, sampler and
//! augmentation of both models), in `<folder>/seed-<s>/`, and a summary of every Recall@1
//! cell of Table 3 and of the validation rows over the seeds: mean, sample standard
//! deviation, minimum and maximum (`summary.json`, `summary.md`).

use std::path::Path;

use super::{run, CompareReport, CompareRequest, Table3Entry};
use crate::error::Result;
use crate::run_dir::choose_run_dir;
use crate::train_radar::seeds::{per_seed, summarise_cells, write_summary, SeedCell};
use crate::train_radar::{SeedSummary, SeedsReport};

/// The summary cells of the comparisons' reports: the validation rows, then Table 3 (every
/// report must have the same rows, in the same order).
pub fn summarise_compare(reports: &[CompareReport]) -> Result<Vec<SeedSummary>> {
    let runs: Vec<(&Path, Vec<SeedCell>)> = reports
        .iter()
        .map(|r| {
            let cells = r
                .validation
                .iter()
                .chain(&r.table)
                .map(|e: &Table3Entry| SeedCell {
                    set: e.set.clone(),
                    method: e.row(),
                    at_5m: e.at_5m,
                    at_10m: e.at_10m,
                })
                .collect();
            (r.run_dir.as_path(), cells)
        })
        .collect();
    summarise_cells(&runs)
}

/// Runs one comparison per seed into `<run_dir>/seed-<s>` (default run folder
/// `runs/<UTC time>-compare-seeds`) and writes `summary.json` and `summary.md` there. A seed
/// whose folder holds a finished comparison (`report.json`) is not run again; an interrupted
/// one resumes its runs.
pub fn run_compare_seeds(req: &CompareRequest, seeds: &[u64]) -> Result<SeedsReport> {
    let dir = choose_run_dir(
        None,
        req.run_dir.as_deref(),
        &req.repo_root,
        "-compare-seeds",
    );
    let reports = per_seed(&dir, seeds, |seed, seed_dir| {
        let mut r = req.clone();
        r.config.radar.train.seed = seed;
        r.config.lidar.train.seed = seed;
        r.run_dir = Some(seed_dir.to_path_buf());
        log::info!("compare: seed {seed} in {}", seed_dir.display());
        run(&r)
    })?;
    let runs = reports.iter().map(|r| r.run_dir.clone()).collect();
    write_summary(
        dir,
        seeds,
        runs,
        summarise_compare(&reports)?,
        "compare-radar-lidar",
    )
}
