//! `baselines`: the hand-crafted Ring key and ScanContext baselines (the paper's Table 2
//! rows) on every prepared evaluation set of a dataset, with and without randomly rotated
//! queries.
//!
//! Reads what `prepare` wrote: `D/prepared/<dataset>/radar/eval_<name>.json` and each
//! reading's `polar_120_40/<t>.png` (40 range rows × 120 azimuth columns). Writes to the
//! output folder:
//!
//! ```text
//! <out>/config.toml               the resolved config
//! <out>/<set>.json                per evaluation set: Recall@1..25 at 5 / 10 m per method
//! <out>/<set>_recall_<d>m.png     Recall@N curves per method (the paper's Fig. 4)
//! <out>/report.md                 Table 2 layout + a Recall@N table per set
//! ```
//!
//! Rotation: each query's 120 × 40 image is rolled along azimuth by a random whole number
//! of columns (3° steps, [`random_column_shifts`] seeded by `rotation_seed`); Ring key and
//! ScanContext are rotation invariant for such rolls, so both rows should match the
//! unrotated ones (a check of the implementation, as in the paper's rotation test).

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use radarloc_datasets::{paper_pairs, DatasetKind, EvalSetConfig, EvaluationSet, Reading, Sensor};
use radarloc_polar::read_downsampled;
use radarloc_retrieval::{
    random_column_shifts, recall_plot_png, table2_markdown, EvaluationReport, PlotConfig,
    PolarGrid, QueryRotation, RecallConfig, RecallEvaluator, ScanContextConfig, ScanContextIndex,
    RINGS, SECTORS,
};

use crate::error::{ExperimentError, Result};
use crate::prepare::{load_eval_sets, write_json_atomic};

/// Method names as printed in the tables.
pub const RING_KEY: &str = "Ring key";
/// Method names as printed in the tables.
pub const SCAN_CONTEXT: &str = "ScanContext";

/// Folder of the downsampled images the baselines read.
pub const IMAGE_FOLDER: &str = "polar_120_40";

/// Parameters of the `baselines` experiment (paper defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaselinesConfig {
    /// Recall@N protocol (radii 5 / 10 m, N up to 25, 20 m query filter).
    pub recall: RecallConfig,
    /// ScanContext re-ranking (50 ring-key candidates).
    pub scancontext: ScanContextConfig,
    /// Parameters the evaluation sets were prepared with (checked on load).
    pub eval_set: EvalSetConfig,
    /// Also evaluate with every query randomly rotated.
    pub random_rotation: bool,
    /// Seed of the random query rotations.
    pub rotation_seed: u64,
    /// Size of the Recall@N plots.
    pub plot: PlotConfig,
}

impl Default for BaselinesConfig {
    fn default() -> Self {
        Self {
            recall: RecallConfig::default(),
            scancontext: ScanContextConfig::default(),
            eval_set: EvalSetConfig::default(),
            random_rotation: true,
            rotation_seed: 2021,
            plot: PlotConfig::default(),
        }
    }
}

/// What `baselines` computed and where it wrote it.
#[derive(Debug, Clone)]
pub struct BaselinesSummary {
    /// Output folder.
    pub out_dir: PathBuf,
    /// One report per evaluation set, in file-name order.
    pub reports: Vec<EvaluationReport>,
    /// Table 2 (Markdown), as printed.
    pub table: String,
}

/// Default output folder: `runs/baselines-<dataset>` (relative to the working directory).
pub fn default_out_dir(kind: DatasetKind) -> PathBuf {
    PathBuf::from("runs").join(format!("baselines-{}", kind.name()))
}

/// Runs both baselines on every prepared evaluation set of `kind` under `data_root` and
/// writes the reports to `out_dir`.
pub fn baselines(
    data_root: &Path,
    kind: DatasetKind,
    out_dir: &Path,
    config: &BaselinesConfig,
) -> Result<BaselinesSummary> {
    config.recall.validate()?;
    let mut sets = load_eval_sets(data_root, kind, Sensor::Radar, &config.eval_set)?;
    // The paper's column order (Sejong, KAIST, Riverside), then any other set by name.
    let paper: Vec<&str> = paper_pairs(kind).iter().map(|p| p.name).collect();
    sets.sort_by_key(|s| {
        let rank = paper.iter().position(|n| n.eq_ignore_ascii_case(&s.name));
        (rank.unwrap_or(paper.len()), s.name.clone())
    });
    std::fs::create_dir_all(out_dir).map_err(|e| ExperimentError::io(out_dir, e))?;
    crate::config::write_toml(&out_dir.join("config.toml"), config)?;

    let mut reports = Vec::with_capacity(sets.len());
    for set in &sets {
        let started = Instant::now();
        let report = evaluate_set(kind, set, config)?;
        log::info!(
            "{}: {} map, {} queries: both baselines{} in {:.1} s",
            set.name,
            set.map.len(),
            set.query.len(),
            if config.random_rotation {
                " (with and without rotation)"
            } else {
                ""
            },
            started.elapsed().as_secs_f64()
        );
        write_set_outputs(out_dir, &report, config)?;
        reports.push(report);
    }

    let table = table2_markdown(&reports)?;
    let mut md = format!(
        "# Hand-crafted baselines on {} (Recall@1)\n\n{table}\n",
        kind.name()
    );
    for r in &reports {
        md.push('\n');
        md.push_str(&r.recall_markdown());
    }
    let md_path = out_dir.join("report.md");
    std::fs::write(&md_path, md).map_err(|e| ExperimentError::io(&md_path, e))?;
    Ok(BaselinesSummary {
        out_dir: out_dir.to_path_buf(),
        reports,
        table,
    })
}

/// Both baselines on one evaluation set (with the rotated variant if configured).
pub fn evaluate_set(
    kind: DatasetKind,
    set: &EvaluationSet,
    config: &BaselinesConfig,
) -> Result<EvaluationReport> {
    if set.map.is_empty() || set.query.is_empty() {
        return Err(ExperimentError::Shape(format!(
            "evaluation set {}: {} map and {} query readings; both must be non-empty",
            set.name,
            set.map.len(),
            set.query.len()
        )));
    }
    let map = load_grids("map images", &set.map)?;
    let queries = load_grids("query images", &set.query)?;
    let map_xy: Vec<[f64; 2]> = set.map.iter().map(Reading::xy).collect();
    let query_xy: Vec<[f64; 2]> = set.query.iter().map(Reading::xy).collect();
    let evaluator = RecallEvaluator::new(&map_xy, &query_xy, config.recall.clone())?;
    let index = ScanContextIndex::new(&map, config.scancontext.clone())?;
    let max_n = config.recall.max_n;

    let mut report = EvaluationReport::new(
        kind.name(),
        &set.name,
        set.map.len(),
        set.query.len(),
        config.recall.clone(),
    );
    let mut variants = vec![(QueryRotation::None, queries.clone())];
    if config.random_rotation {
        let shifts = random_column_shifts(queries.len(), SECTORS, config.rotation_seed);
        let rotated = queries
            .iter()
            .zip(&shifts)
            .map(|(q, &s)| q.rolled(s))
            .collect();
        variants.push((QueryRotation::Random, rotated));
    }
    for (rotation, q) in &variants {
        let ring = index.ring_key_rankings(q, max_n)?;
        report.push(RING_KEY, *rotation, evaluator.evaluate_rankings(&ring)?)?;
        let sc = index.rankings(q, max_n)?;
        report.push(SCAN_CONTEXT, *rotation, evaluator.evaluate_rankings(&sc)?)?;
    }
    Ok(report)
}

/// Reads every reading's `polar_120_40` image (in parallel), checking its size.
fn load_grids(set: &'static str, readings: &[Reading]) -> Result<Vec<PolarGrid>> {
    readings
        .par_iter()
        .enumerate()
        .map(|(i, r)| {
            let path = r.derived_path(IMAGE_FOLDER);
            let image = read_downsampled(&path, SECTORS, RINGS)?;
            PolarGrid::from_u8(set, i, image.data(), RINGS, SECTORS)
                .map_err(|e| ExperimentError::input(&path, e))
        })
        .collect()
}

fn write_set_outputs(
    out_dir: &Path,
    report: &EvaluationReport,
    config: &BaselinesConfig,
) -> Result<()> {
    let stem = sanitise(&report.set);
    write_json_atomic(&out_dir.join(format!("{stem}.json")), report)?;
    for &radius in &config.recall.radii_m {
        let png = recall_plot_png(report, radius, &config.plot)?;
        let path = out_dir.join(format!("{stem}_recall_{radius}m.png"));
        std::fs::write(&path, png).map_err(|e| ExperimentError::io(&path, e))?;
    }
    Ok(())
}

/// A set name as a file stem (keeps letters, digits, `-` and `_`).
fn sanitise(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use radarloc_datasets::{TaggedTimestamp, TimeUnit};
    use radarloc_polar::{write_polar_png_atomic, PolarImage};

    use crate::prepare::eval_set_path;

    /// xorshift64: deterministic test data without an RNG dependency.
    struct XorShift(u64);
    impl XorShift {
        fn below(&mut self, n: u64) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0 % n
        }
    }

    fn reading(root: &Path, seq: &str, t: i64, x: f64, y: f64) -> Reading {
        let ts = TaggedTimestamp {
            value: t,
            unit: TimeUnit::Nanoseconds,
        };
        Reading {
            sensor: Sensor::Radar,
            timestamp: ts,
            pose_timestamp: ts,
            x,
            y,
            path: root.join(seq).join("polar").join(format!("{t}.png")),
            sequence_dir: root.join(seq),
            azimuths: None,
        }
    }

    fn write_image(r: &Reading, pixels: Vec<u8>, rows: usize, cols: usize) {
        let path = r.derived_path(IMAGE_FOLDER);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        write_polar_png_atomic(&path, &PolarImage::from_vec(rows, cols, pixels).unwrap()).unwrap();
    }

    /// A map traversal of 30 places 10 m apart with distinct random scans, and a query
    /// traversal 1 m beside it whose scans are the map's rolled by a random azimuth plus
    /// noise. Returns (map, query) readings; images are written in the real layout.
    fn synthetic_set(root: &Path) -> (Vec<Reading>, Vec<Reading>) {
        let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
        let mut map = Vec::new();
        let mut query = Vec::new();
        for i in 0..30 {
            let m = reading(root, "Sejong01", 1_000 + i, 10.0 * i as f64, 0.0);
            let q = reading(root, "Sejong02", 5_000 + i, 10.0 * i as f64, 1.0);
            let pixels: Vec<u8> = (0..RINGS * SECTORS).map(|_| rng.below(256) as u8).collect();
            let shift = rng.below(SECTORS as u64) as usize;
            let mut rolled = vec![0u8; pixels.len()];
            for r in 0..RINGS {
                for c in 0..SECTORS {
                    let noise = rng.below(7) as i16 - 3;
                    let v = i16::from(pixels[r * SECTORS + c]) + noise;
                    rolled[r * SECTORS + (c + shift) % SECTORS] = v.clamp(0, 255) as u8;
                }
            }
            write_image(&m, pixels, RINGS, SECTORS);
            write_image(&q, rolled, RINGS, SECTORS);
            map.push(m);
            query.push(q);
        }
        (map, query)
    }

    fn save_set(root: &Path, map: &[Reading], query: &[Reading]) {
        let set = EvaluationSet::build("sejong", map, query, EvalSetConfig::default()).unwrap();
        let path = eval_set_path(root, DatasetKind::Mulran, Sensor::Radar, "sejong");
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        set.save(&path).unwrap();
    }

    #[test]
    fn baselines_on_a_small_prepared_set() {
        let root = tempfile::tempdir().unwrap();
        let (map, query) = synthetic_set(root.path());
        save_set(root.path(), &map, &query);
        let out = root.path().join("out");
        let summary = baselines(
            root.path(),
            DatasetKind::Mulran,
            &out,
            &BaselinesConfig::default(),
        )
        .unwrap();
        assert_eq!(summary.reports.len(), 1);
        let r = &summary.reports[0];
        assert_eq!((r.num_map, r.num_queries), (30, 30));
        // Rolled scans with ±3 grey levels of noise: ScanContext finds every place, with
        // and without the extra random rotation; the ring key (rotation invariant) too.
        for m in &r.methods {
            assert_eq!(m.result.recall_at(5.0, 1), Some(1.0), "{}", m.label());
        }
        assert_eq!(r.methods.len(), 4);
        assert!(
            summary
                .table
                .contains("| ScanContext (random rotation) | 1.000 | 1.000 |"),
            "{}",
            summary.table
        );
        for f in [
            "config.toml",
            "report.md",
            "sejong.json",
            "sejong_recall_5m.png",
            "sejong_recall_10m.png",
        ] {
            assert!(out.join(f).is_file(), "{f} missing");
        }
        let json = std::fs::read_to_string(out.join("sejong.json")).unwrap();
        assert_eq!(&EvaluationReport::from_json(&json).unwrap(), r);
        let png = image::open(out.join("sejong_recall_5m.png")).unwrap();
        assert_eq!((png.width(), png.height()), (900, 600));
    }

    #[test]
    fn a_swapped_query_scan_is_a_miss() {
        // Query 0 gets the scan of place 20: ScanContext must send it to place 20, 200 m
        // away, so Recall@1 drops to 29/30.
        let root = tempfile::tempdir().unwrap();
        let (map, query) = synthetic_set(root.path());
        let img20 = std::fs::read(query[20].derived_path(IMAGE_FOLDER)).unwrap();
        std::fs::write(query[0].derived_path(IMAGE_FOLDER), img20).unwrap();
        save_set(root.path(), &map, &query);
        let config = BaselinesConfig {
            random_rotation: false,
            ..BaselinesConfig::default()
        };
        let summary = baselines(
            root.path(),
            DatasetKind::Mulran,
            &root.path().join("o"),
            &config,
        )
        .unwrap();
        let sc = summary.reports[0]
            .methods
            .iter()
            .find(|m| m.method == SCAN_CONTEXT)
            .unwrap();
        assert!((sc.result.recall_at(5.0, 1).unwrap() - 29.0 / 30.0).abs() < 1e-12);
        assert_eq!(summary.reports[0].methods.len(), 2);
    }

    #[test]
    fn missing_or_wrong_size_images_and_missing_sets_are_errors() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        let err = baselines(
            root.path(),
            DatasetKind::Mulran,
            &out,
            &BaselinesConfig::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("no evaluation set"), "{err}");

        let (map, query) = synthetic_set(root.path());
        save_set(root.path(), &map, &query);
        let missing = query[3].derived_path(IMAGE_FOLDER);
        std::fs::remove_file(&missing).unwrap();
        let err = baselines(
            root.path(),
            DatasetKind::Mulran,
            &out,
            &BaselinesConfig::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains(&missing.display().to_string()), "{err}");

        // A network-size image where a 120 × 40 one belongs.
        write_image(&query[3], vec![0u8; 128 * 384], 128, 384);
        let err = baselines(
            root.path(),
            DatasetKind::Mulran,
            &out,
            &BaselinesConfig::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains(&missing.display().to_string()), "{err}");
    }
}
