//! `compare-radar-lidar --seeds 0,1,2`: one comparison per seed (weights, sampler and
//! augmentation of both models), in `<folder>/seed-<s>/`, and a summary of every Recall@1
//! cell of Table 3 and of the validation rows over the seeds: mean, sample standard
//! deviation, minimum and maximum (`summary.json`, `summary.md`).

use super::{run, CompareReport, CompareRequest, Table3Entry};
use crate::error::{ExperimentError, Result};
use crate::run_dir::choose_run_dir;
use crate::train_radar::seeds::{per_seed, write_summary};
use crate::train_radar::{SeedSummary, SeedsReport};

/// The summary cells of the comparisons' reports: the validation rows, then Table 3 (every
/// report must have the same rows, in the same order).
pub fn summarise_compare(reports: &[CompareReport]) -> Result<Vec<SeedSummary>> {
    let rows = |r: &CompareReport| -> Vec<Table3Entry> {
        r.validation.iter().chain(&r.table).cloned().collect()
    };
    let Some(first) = reports.first() else {
        return Ok(Vec::new());
    };
    let mut cells: Vec<SeedSummary> = rows(first)
        .iter()
        .map(|e| SeedSummary {
            set: e.set.clone(),
            method: e.method.clone(),
            at_5m: Vec::new(),
            at_10m: Vec::new(),
        })
        .collect();
    for rep in reports {
        let rs = rows(rep);
        let same = rs.len() == cells.len()
            && rs
                .iter()
                .zip(&cells)
                .all(|(e, c)| e.set == c.set && e.method == c.method);
        if !same {
            return Err(ExperimentError::Shape(format!(
                "{}: its Table 3 rows differ from the first seed's ({} rows against {})",
                rep.run_dir.display(),
                rs.len(),
                cells.len()
            )));
        }
        for (c, e) in cells.iter_mut().zip(&rs) {
            c.at_5m.push(e.at_5m.unwrap_or(f64::NAN));
            c.at_10m.push(e.at_10m.unwrap_or(f64::NAN));
        }
    }
    Ok(cells)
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
    let summary = SeedsReport {
        dir: dir.clone(),
        seeds: seeds.to_vec(),
        runs: reports.iter().map(|r| r.run_dir.clone()).collect(),
        cells: summarise_compare(&reports)?,
    };
    write_summary(&summary, "compare-radar-lidar")?;
    Ok(summary)
}
