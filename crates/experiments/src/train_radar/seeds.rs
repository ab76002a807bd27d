//! `train-radar --seeds 0,1,2`: one run per seed (weights, sampler and augmentation of
//! every model), in `<folder>/seed-<s>/`, and a summary of every Recall@1 cell over the
//! seeds: mean, sample standard deviation, minimum and maximum.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::{run, TrainRadarReport, TrainRadarRequest};
use crate::error::{ExperimentError, Result};
use crate::run_dir::{choose_run_dir, resumable, write_atomic};

/// One cell of the summary: a method on a set, over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedSummary {
    /// Evaluation set (`validation` for the validation stretch).
    pub set: String,
    /// Row label (method and rotation).
    pub method: String,
    /// Recall@1 at 5 m of each seed, in seed order.
    pub at_5m: Vec<f64>,
    /// Recall@1 at 10 m of each seed.
    pub at_10m: Vec<f64>,
}

/// Mean, sample standard deviation, minimum and maximum of `v`.
pub fn spread(v: &[f64]) -> (f64, f64, f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    let min = v.iter().copied().fold(f64::INFINITY, f64::min);
    let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (mean, var.sqrt(), min, max)
}

impl SeedSummary {
    /// `mean ± std` at 5 m.
    pub fn fmt_5m(&self) -> String {
        let (m, s, _, _) = spread(&self.at_5m);
        format!("{m:.3} ± {s:.3}")
    }
    /// `mean ± std` at 10 m.
    pub fn fmt_10m(&self) -> String {
        let (m, s, _, _) = spread(&self.at_10m);
        format!("{m:.3} ± {s:.3}")
    }
}

/// What a multi-seed call did (also `summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SeedsReport {
    /// The folder holding `seed-<s>/` runs.
    pub dir: PathBuf,
    /// The seeds, in run order.
    pub seeds: Vec<u64>,
    /// Each seed's run folder.
    pub runs: Vec<PathBuf>,
    /// Every Recall@1 cell over the seeds (validation first).
    pub cells: Vec<SeedSummary>,
}

/// The summary cells of the runs' reports (every run must have the same rows).
pub fn summarise(reports: &[TrainRadarReport]) -> Result<Vec<SeedSummary>> {
    let runs: Vec<(&Path, Vec<SeedCell>)> = reports
        .iter()
        .map(|r| {
            let mut rows = r
                .validation
                .as_ref()
                .map(|v| crate::report::recall_table(std::slice::from_ref(v)))
                .unwrap_or_default();
            rows.extend(r.recall_at_1.iter().cloned());
            let cells = rows
                .iter()
                .map(|x| SeedCell {
                    set: x.set.clone(),
                    method: x.label(),
                    at_5m: x.at_5m,
                    at_10m: x.at_10m,
                })
                .collect();
            (r.run_dir.as_path(), cells)
        })
        .collect();
    summarise_cells(&runs)
}

/// One Recall@1 cell of one seed's run.
pub(crate) struct SeedCell {
    pub set: String,
    pub method: String,
    pub at_5m: Option<f64>,
    pub at_10m: Option<f64>,
}

/// The summary of every run's cells (each run folder with its cells; every run must have
/// the same sets and methods in the same order).
pub(crate) fn summarise_cells(runs: &[(&Path, Vec<SeedCell>)]) -> Result<Vec<SeedSummary>> {
    let Some((_, first)) = runs.first() else {
        return Ok(Vec::new());
    };
    let mut out: Vec<SeedSummary> = first
        .iter()
        .map(|c| SeedSummary {
            set: c.set.clone(),
            method: c.method.clone(),
            at_5m: Vec::new(),
            at_10m: Vec::new(),
        })
        .collect();
    for (dir, cells) in runs {
        let same = cells.len() == out.len()
            && cells
                .iter()
                .zip(&out)
                .all(|(c, o)| c.set == o.set && c.method == o.method);
        if !same {
            return Err(ExperimentError::Shape(format!(
                "{}: its Recall@1 rows differ from the first seed's run ({} rows against {})",
                dir.display(),
                cells.len(),
                out.len()
            )));
        }
        for (o, c) in out.iter_mut().zip(cells) {
            o.at_5m.push(c.at_5m.unwrap_or(f64::NAN));
            o.at_10m.push(c.at_10m.unwrap_or(f64::NAN));
        }
    }
    Ok(out)
}

/// The summary as markdown under the title of `command`: one row per set and method,
/// mean ± std (min–max) per radius.
pub fn seeds_markdown(command: &str, s: &SeedsReport) -> String {
    let seeds: Vec<String> = s.seeds.iter().map(u64::to_string).collect();
    let mut md = format!(
        "# {command} over seeds {}\n\nRecall@1, mean ± sample standard deviation (min–max) over the seeds.\n\n\
         | set | method | 5 m | 10 m |\n|---|---|---:|---:|\n",
        seeds.join(", ")
    );
    for c in &s.cells {
        let (_, _, lo5, hi5) = spread(&c.at_5m);
        let (_, _, lo10, hi10) = spread(&c.at_10m);
        md.push_str(&format!(
            "| {} | {} | {} ({lo5:.3}–{hi5:.3}) | {} ({lo10:.3}–{hi10:.3}) |\n",
            c.set,
            c.method,
            c.fmt_5m(),
            c.fmt_10m()
        ));
    }
    md
}

/// The summary as console lines: one per set and method, mean ± std per radius, and the
/// seeds.
pub fn summary_console(s: &SeedsReport) -> String {
    use std::fmt::Write as _;
    let mut out = format!(
        "{:<20} {:<36} {:>16} {:>16}\n",
        "set", "method", "R@1 5 m", "R@1 10 m"
    );
    for c in &s.cells {
        let _ = writeln!(
            out,
            "{:<20} {:<36} {:>16} {:>16}",
            c.set,
            c.method,
            c.fmt_5m(),
            c.fmt_10m()
        );
    }
    let _ = writeln!(
        out,
        "mean ± sample standard deviation over seeds {:?}",
        s.seeds
    );
    out
}

/// Trains and evaluates one run per seed into `<run_dir>/seed-<s>` (default run folder
/// `runs/<UTC time>-seeds`) and writes `summary.json` and `summary.md` there. A seed whose
/// folder already holds a finished run (`report.json`) is not run again.
pub fn run_seeds(req: &TrainRadarRequest, seeds: &[u64]) -> Result<SeedsReport> {
    let dir = choose_run_dir(None, req.run_dir.as_deref(), &req.repo_root, "-seeds");
    let reports = per_seed(&dir, seeds, |seed, seed_dir| {
        let mut r = req.clone();
        r.config.train.seed = seed;
        r.run_dir = Some(seed_dir.to_path_buf());
        r.resume = resumable(seed_dir);
        log::info!("train-radar: seed {seed} in {}", seed_dir.display());
        run(&r)
    })?;
    let runs = reports.iter().map(|r| r.run_dir.clone()).collect();
    write_summary(dir, seeds, runs, summarise(&reports)?, "train-radar")
}

/// One report per seed, in seed order: read from `<dir>/seed-<s>/report.json` when that
/// run is finished, else made by `run_one(seed, seed folder)`.
pub(crate) fn per_seed<R: DeserializeOwned>(
    dir: &Path,
    seeds: &[u64],
    mut run_one: impl FnMut(u64, &Path) -> Result<R>,
) -> Result<Vec<R>> {
    if seeds.is_empty() {
        return Err(ExperimentError::Shape("--seeds: no seed given".into()));
    }
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    seeds
        .iter()
        .map(|&seed| {
            let seed_dir = dir.join(format!("seed-{seed}"));
            let done = seed_dir.join("report.json");
            if done.is_file() {
                read_report(&done)
            } else {
                run_one(seed, &seed_dir)
            }
        })
        .collect()
}

/// The summary of the seeds' runs, written as `summary.json` and `summary.md` (titled with
/// `command`) into `dir`.
pub(crate) fn write_summary(
    dir: PathBuf,
    seeds: &[u64],
    runs: Vec<PathBuf>,
    cells: Vec<SeedSummary>,
    command: &str,
) -> Result<SeedsReport> {
    let summary = SeedsReport {
        dir,
        seeds: seeds.to_vec(),
        runs,
        cells,
    };
    crate::prepare::write_json_atomic(&summary.dir.join("summary.json"), &summary)?;
    write_atomic(
        &summary.dir.join("summary.md"),
        seeds_markdown(command, &summary).as_bytes(),
    )?;
    Ok(summary)
}

fn read_report<R: DeserializeOwned>(path: &Path) -> Result<R> {
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| ExperimentError::Json {
        path: path.to_path_buf(),
        source: e,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_mean_sample_std_min_max() {
        let (m, s, lo, hi) = spread(&[0.8, 0.9, 1.0]);
        assert!((m - 0.9).abs() < 1e-12 && (s - 0.1).abs() < 1e-12);
        assert_eq!((lo, hi), (0.8, 1.0));
        assert_eq!(spread(&[0.5]).1, 0.0);
    }
}
