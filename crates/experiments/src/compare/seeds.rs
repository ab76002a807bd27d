//! `compare-radar-lidar --seeds 0,1,2`: one comparison per seed (weights, sampler and
//! augmentation of both models), in `<folder>/seed-<s>/`, and a summary of every Recall@1
//! cell of Table 3 and of the validation rows over the seeds: mean, sample standard
//! deviation, minimum and maximum (`summary.json`, `summary.md`).

use std::path::Path;

use super::{run, CompareReport, CompareRequest, Table3Entry};
use crate::error::{ExperimentError, Result};
use crate::run_dir::{choose_run_dir, write_atomic};
use crate::train_radar::{seeds_markdown, SeedSummary, SeedsReport};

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
    if seeds.is_empty() {
        return Err(ExperimentError::Shape("--seeds: no seed given".into()));
    }
    let dir = choose_run_dir(
        None,
        req.run_dir.as_deref(),
        &req.repo_root,
        "-compare-seeds",
    );
    std::fs::create_dir_all(&dir).map_err(|e| ExperimentError::io(&dir, e))?;
    let mut reports = Vec::new();
    for &seed in seeds {
        let seed_dir = dir.join(format!("seed-{seed}"));
        let done = seed_dir.join("report.json");
        let report = if done.is_file() {
            read_report(&done)?
        } else {
            let mut r = req.clone();
            r.config.radar.train.seed = seed;
            r.config.lidar.train.seed = seed;
            r.run_dir = Some(seed_dir.clone());
            log::info!("compare: seed {seed} in {}", seed_dir.display());
            run(&r)?
        };
        reports.push(report);
    }
    let summary = SeedsReport {
        dir: dir.clone(),
        seeds: seeds.to_vec(),
        runs: reports.iter().map(|r| r.run_dir.clone()).collect(),
        cells: summarise_compare(&reports)?,
    };
    crate::prepare::write_json_atomic(&dir.join("summary.json"), &summary)?;
    write_atomic(
        &dir.join("summary.md"),
        seeds_markdown("compare-radar-lidar", &summary).as_bytes(),
    )?;
    Ok(summary)
}

fn read_report(path: &Path) -> Result<CompareReport> {
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| ExperimentError::Json {
        path: path.to_path_buf(),
        source: e,
    })
}
