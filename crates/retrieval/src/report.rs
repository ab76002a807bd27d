//! Evaluation reports: one [`EvaluationReport`] per evaluation set (serialised as JSON),
//! the paper's Table 2 layout in Markdown ([`table2_markdown`]: rows = methods, columns =
//! set × radius, Recall@1) and a per-set Recall@N table. Plots are in [`crate::plot`].
//!
//! Nothing here touches the file system: the caller writes the strings and bytes.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::error::{Result, RetrievalError};
use crate::recall::{RecallConfig, RecallResult};
use crate::rotation::QueryRotation;

/// Version of the report JSON layout.
pub const REPORT_VERSION: u32 = 1;

/// One method evaluated on one set, with or without rotated queries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodEvaluation {
    /// Method name as printed (e.g. `"ScanContext"`).
    pub method: String,
    /// Whether queries were randomly rotated.
    pub rotation: QueryRotation,
    /// Recall@N curves.
    pub result: RecallResult,
}

impl MethodEvaluation {
    /// Row label: the method, plus the rotation variant if any.
    pub fn label(&self) -> String {
        self.rotation.row_label(&self.method)
    }
}

/// All methods evaluated on one evaluation set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationReport {
    /// Layout version ([`REPORT_VERSION`]).
    pub version: u32,
    /// Dataset (e.g. `"mulran"`).
    pub dataset: String,
    /// Evaluation set (e.g. `"Sejong"`).
    pub set: String,
    /// Map readings.
    pub num_map: usize,
    /// Query readings (before the 20 m filter).
    pub num_queries: usize,
    /// The protocol used.
    pub config: RecallConfig,
    /// One entry per method and rotation variant.
    pub methods: Vec<MethodEvaluation>,
}

impl EvaluationReport {
    /// An empty report for one set.
    pub fn new(
        dataset: &str,
        set: &str,
        num_map: usize,
        num_queries: usize,
        config: RecallConfig,
    ) -> Self {
        Self {
            version: REPORT_VERSION,
            dataset: dataset.to_owned(),
            set: set.to_owned(),
            num_map,
            num_queries,
            config,
            methods: Vec::new(),
        }
    }

    /// Adds one method's result; errors if it was computed on another number of queries.
    pub fn push(
        &mut self,
        method: &str,
        rotation: QueryRotation,
        result: RecallResult,
    ) -> Result<()> {
        if result.num_queries != self.num_queries {
            return Err(RetrievalError::Report(format!(
                "{method} on {}: result has {} queries, the set has {}",
                self.set, result.num_queries, self.num_queries
            )));
        }
        self.methods.push(MethodEvaluation {
            method: method.to_owned(),
            rotation,
            result,
        });
        Ok(())
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// Parses JSON written by [`EvaluationReport::to_json`] (errors on another version).
    pub fn from_json(text: &str) -> Result<Self> {
        let report: Self = serde_json::from_str(text)?;
        if report.version != REPORT_VERSION {
            return Err(RetrievalError::Report(format!(
                "report version {} (this build reads {REPORT_VERSION})",
                report.version
            )));
        }
        Ok(report)
    }

    /// Evaluated queries (after the filter), taken from the first method.
    pub fn num_evaluated(&self) -> Option<usize> {
        self.methods.first().map(|m| m.result.num_evaluated)
    }

    /// Recall@N table of this set: one row per method, columns Recall@{1, 5, 10, 25} (those
    /// within `max_n`) at every radius.
    pub fn recall_markdown(&self) -> String {
        let ns: Vec<usize> = [1, 5, 10, 25]
            .into_iter()
            .filter(|&n| n <= self.config.max_n)
            .collect();
        let mut header = String::from("| Method |");
        let mut rule = String::from("|---|");
        for r in &self.config.radii_m {
            for n in &ns {
                let _ = write!(header, " R@{n} {} m |", fmt_radius(*r));
                rule.push_str("---:|");
            }
        }
        let mut out = format!(
            "### {} / {}: {} map, {} queries, {} evaluated\n\n{header}\n{rule}\n",
            self.dataset,
            self.set,
            self.num_map,
            self.num_queries,
            self.num_evaluated()
                .map_or_else(|| "–".to_owned(), |n| n.to_string())
        );
        for m in &self.methods {
            let _ = write!(out, "| {} |", m.label());
            for &r in &self.config.radii_m {
                for &n in &ns {
                    let _ = write!(out, " {} |", fmt_recall(m.result.recall_at(r, n)));
                }
            }
            out.push('\n');
        }
        out
    }
}

fn fmt_recall(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_owned(), |v| format!("{v:.3}"))
}

fn fmt_radius(r: f64) -> String {
    if r.fract() == 0.0 {
        format!("{r:.0}")
    } else {
        format!("{r}")
    }
}

/// The paper's Table 2 layout: one row per method (and rotation variant, in order of first
/// appearance), one column per evaluation set × radius, Recall@1. Missing cells are "–".
/// All reports must use the same radii.
pub fn table2_markdown(reports: &[EvaluationReport]) -> Result<String> {
    let Some(first) = reports.first() else {
        return Err(RetrievalError::Report(
            "no evaluation set to tabulate".into(),
        ));
    };
    let radii = &first.config.radii_m;
    if let Some(r) = reports.iter().find(|r| &r.config.radii_m != radii) {
        return Err(RetrievalError::Report(format!(
            "set {} uses radii {:?}, set {} uses {:?}",
            r.set, r.config.radii_m, first.set, radii
        )));
    }
    let mut rows: Vec<(String, QueryRotation, String)> = Vec::new();
    for m in reports.iter().flat_map(|r| &r.methods) {
        if !rows
            .iter()
            .any(|(name, rot, _)| name == &m.method && *rot == m.rotation)
        {
            rows.push((m.method.clone(), m.rotation, m.label()));
        }
    }
    // Group the rotation variants under their method, in order of first appearance.
    let mut methods: Vec<String> = Vec::new();
    for (name, _, _) in &rows {
        if !methods.contains(name) {
            methods.push(name.clone());
        }
    }
    let method_rank = |name: &str| methods.iter().position(|m| *m == name);
    rows.sort_by_key(|(name, rot, _)| (method_rank(name), *rot != QueryRotation::None));
    let mut out = String::from("| Method |");
    let mut rule = String::from("|---|");
    for r in reports {
        for radius in radii {
            let _ = write!(out, " {} {} m |", r.set, fmt_radius(*radius));
            rule.push_str("---:|");
        }
    }
    out.push('\n');
    out.push_str(&rule);
    out.push('\n');
    for (name, rot, label) in &rows {
        let _ = write!(out, "| {label} |");
        for r in reports {
            let m = r
                .methods
                .iter()
                .find(|m| &m.method == name && m.rotation == *rot);
            for &radius in radii {
                let _ = write!(
                    out,
                    " {} |",
                    fmt_recall(m.and_then(|m| m.result.recall_at(radius, 1)))
                );
            }
        }
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recall::RecallCurve;

    fn result(r1_5: f64, r1_10: f64) -> RecallResult {
        RecallResult {
            num_queries: 10,
            num_evaluated: 8,
            curves: vec![
                RecallCurve {
                    radius_m: 5.0,
                    recall: vec![r1_5, 0.9, 1.0],
                },
                RecallCurve {
                    radius_m: 10.0,
                    recall: vec![r1_10, 0.95, 1.0],
                },
            ],
        }
    }

    fn report(set: &str) -> EvaluationReport {
        let config = RecallConfig {
            max_n: 3,
            ..RecallConfig::default()
        };
        let mut r = EvaluationReport::new("mulran", set, 12, 10, config);
        r.push("Ring key", QueryRotation::None, result(0.5, 0.625))
            .unwrap();
        r.push("ScanContext", QueryRotation::None, result(0.875, 0.875))
            .unwrap();
        r.push("ScanContext", QueryRotation::Random, result(0.75, 0.875))
            .unwrap();
        r
    }

    #[test]
    fn table2_has_paper_layout() {
        let mut kaist = report("KAIST");
        kaist.methods.remove(0);
        let t = table2_markdown(&[report("Sejong"), kaist]).unwrap();
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(
            lines[0],
            "| Method | Sejong 5 m | Sejong 10 m | KAIST 5 m | KAIST 10 m |"
        );
        assert_eq!(lines[1], "|---|---:|---:|---:|---:|");
        assert_eq!(lines[2], "| Ring key | 0.500 | 0.625 | – | – |");
        assert_eq!(lines[3], "| ScanContext | 0.875 | 0.875 | 0.875 | 0.875 |");
        assert_eq!(
            lines[4],
            "| ScanContext (random rotation) | 0.750 | 0.875 | 0.750 | 0.875 |"
        );
        assert_eq!(lines.len(), 5);
    }

    #[test]
    fn per_set_table_and_json_round_trip() {
        let r = report("Sejong");
        let md = r.recall_markdown();
        assert!(md.starts_with("### mulran / Sejong: 12 map, 10 queries, 8 evaluated"));
        assert!(md.contains("| Method | R@1 5 m | R@1 10 m |"), "{md}");
        assert!(
            md.contains("| ScanContext (random rotation) | 0.750 | 0.875 |"),
            "{md}"
        );
        let back = EvaluationReport::from_json(&r.to_json().unwrap()).unwrap();
        assert_eq!(back, r);
        let bumped = r
            .to_json()
            .unwrap()
            .replace("\"version\": 1", "\"version\": 9");
        assert!(matches!(
            EvaluationReport::from_json(&bumped),
            Err(RetrievalError::Report(_))
        ));
        assert!(matches!(
            EvaluationReport::from_json("{"),
            Err(RetrievalError::Json(_))
        ));
    }

    #[test]
    fn inconsistent_reports_are_errors() {
        assert!(table2_markdown(&[]).is_err());
        let mut other = report("KAIST");
        other.config.radii_m = vec![5.0];
        assert!(matches!(
            table2_markdown(&[report("Sejong"), other]),
            Err(RetrievalError::Report(_))
        ));
        let mut r = report("Sejong");
        let mut bad = result(0.1, 0.2);
        bad.num_queries = 3;
        assert!(r.push("X", QueryRotation::None, bad).is_err());
    }
}
