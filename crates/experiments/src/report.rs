//! Reports shared by every experiment: the Recall@1 rows of `report.json`, the report
//! files of a run (`report.json`, `report.md` with per-set Recall@N tables, Recall@N
//! plots), the console table, and the map plot of a set's queries by hit or miss.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use radarloc_datasets::Reading;
use radarloc_retrieval::{
    recall_plot_png, trajectory_plot_png, EvaluationReport, PlotConfig, QueryRotation,
    RecallConfig, TrajectoryPoint,
};

use crate::error::Result;
use crate::prepare::write_json_atomic;
use crate::run_dir::{file_stem, write_atomic};

/// Recall@1 of one method on one set.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Recall1 {
    /// Evaluation set.
    pub set: String,
    /// Method.
    pub method: String,
    /// Rotation variant.
    pub rotation: QueryRotation,
    /// Recall@1 at 5 m.
    pub at_5m: Option<f64>,
    /// Recall@1 at 10 m.
    pub at_10m: Option<f64>,
}

impl Recall1 {
    /// The method with its rotation variant, as table rows show it.
    pub fn label(&self) -> String {
        self.rotation.row_label(&self.method)
    }
}

/// Recall@1 at 5 m and 10 m of every method on every set.
pub fn recall_table(sets: &[EvaluationReport]) -> Vec<Recall1> {
    sets.iter()
        .flat_map(|s| {
            s.methods.iter().map(|m| Recall1 {
                set: s.set.clone(),
                method: m.method.clone(),
                rotation: m.rotation,
                at_5m: m.result.recall_at(5.0, 1),
                at_10m: m.result.recall_at(10.0, 1),
            })
        })
        .collect()
}

/// A Recall@1 value as tables print it (`–` when absent).
pub fn fmt_recall(v: Option<f64>) -> String {
    v.map_or("–".to_string(), |v| format!("{v:.3}"))
}

/// The Recall@1 rows as a console table (set, method, 5 m, 10 m).
pub fn recall_console_table(rows: &[Recall1]) -> String {
    let w = rows.iter().map(|r| r.set.len()).max().unwrap_or(3).max(3) + 2;
    let mut out = format!(
        "{:<w$} {:<36} {:>10} {:>10}\n",
        "set", "method", "R@1 5 m", "R@1 10 m"
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{:<w$} {:<36} {:>10} {:>10}",
            r.set,
            r.label(),
            fmt_recall(r.at_5m),
            fmt_recall(r.at_10m)
        );
    }
    out
}

/// The Recall@1 rows as a markdown table.
pub fn recall_markdown_table(rows: &[Recall1]) -> String {
    let mut md = String::from("| set | method | R@1 5 m | R@1 10 m |\n|---|---|---:|---:|\n");
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            r.set,
            r.label(),
            fmt_recall(r.at_5m),
            fmt_recall(r.at_10m)
        );
    }
    md
}

/// Writes a run's `report.json` (`report`), and `report.md`: `head`, then every set's
/// Recall@N table with its plots (`recall_<set>_<r>m.png`, one per radius).
pub fn write_report_files<T: Serialize>(
    dir: &Path,
    report: &T,
    head: String,
    sets: &[EvaluationReport],
    recall: &RecallConfig,
    plot: &PlotConfig,
) -> Result<()> {
    write_json_atomic(&dir.join("report.json"), report)?;
    let mut md = head;
    if !sets.is_empty() {
        md.push_str("\n## Recall@N per evaluation set\n");
    }
    for s in sets {
        md.push('\n');
        md.push_str(&s.recall_markdown());
        md.push('\n');
        for radius in &recall.radii_m {
            let png = recall_plot_png(s, *radius, plot)?;
            let name = format!("recall_{}_{}m.png", file_stem(&s.set), radius);
            write_atomic(&dir.join(&name), &png)?;
            let _ = writeln!(md, "\n![Recall@N {} {radius} m]({name})", s.set);
        }
    }
    write_atomic(&dir.join("report.md"), md.as_bytes())
}

/// The queries of one set by whether a method's top-1 lies within a radius.
#[derive(Debug, Clone, Copy)]
pub struct HitMap<'a> {
    /// The set.
    pub set: &'a str,
    /// The method.
    pub method: &'a str,
    /// Map readings (the trajectory).
    pub map: &'a [Reading],
    /// Query readings.
    pub query: &'a [Reading],
    /// Per query: hit, miss, or `None` (not evaluated).
    pub hits: &'a [Option<bool>],
    /// The radius of a hit, metres.
    pub radius_m: f64,
}

/// Writes `map_<set>.png`: the map trajectory, and the queries coloured by whether the
/// method's top-1 lies within the radius (grey: not evaluated). Returns the file name.
pub fn write_hit_map(dir: &Path, plot: &PlotConfig, h: &HitMap) -> Result<String> {
    let points: Vec<TrajectoryPoint> = h
        .query
        .iter()
        .zip(h.hits)
        .map(|(q, hit)| TrajectoryPoint {
            xy: q.xy(),
            class: match hit {
                Some(true) => 0,
                Some(false) => 1,
                None => 2,
            },
        })
        .collect();
    let map_xy: Vec<[f64; 2]> = h.map.iter().map(Reading::xy).collect();
    let n_hit = h.hits.iter().filter(|x| **x == Some(true)).count();
    let n_eval = h.hits.iter().filter(|x| x.is_some()).count();
    let title = format!(
        "{}: {} top-1 within {} m ({n_hit}/{n_eval} queries)",
        h.set, h.method, h.radius_m
    );
    let png = trajectory_plot_png(
        &title,
        &map_xy,
        &points,
        &[
            ("hit", [30, 150, 60]),
            ("miss", [210, 40, 40]),
            ("not evaluated", [160, 160, 160]),
        ],
        plot,
    )?;
    let name = format!("map_{}.png", file_stem(h.set));
    write_atomic(&dir.join(&name), &png)?;
    Ok(name)
}
