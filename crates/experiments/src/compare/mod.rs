//! `compare-radar-lidar`: the paper's radar-vs-LiDAR experiment (Table 3). RadarLoc and
//! MinkLoc are trained (or loaded) on the same training traversals (the Sejong split
//! outside the test regions) and evaluated on the same evaluation sequences (Sejong test
//! regions, KAIST, Riverside); the LiDAR model also on each LiDAR set subsampled (evenly
//! along the traversals) to as many map and query scans as the radar set.
//!
//! With no data root the synthetic default (radar + Ouster LiDAR of the MulRan presets) is
//! generated into `<repo>/data/synthetic-small-lidar` if absent. A run folder holds:
//!
//! ```text
//! runs/<UTC time>-compare/config.toml                the resolved configuration
//! runs/<UTC time>-compare/radar/                     the train-radar run (report.md, weights, ...)
//! runs/<UTC time>-compare/lidar/                     the train-lidar run
//! runs/<UTC time>-compare/report.json                Table 3 + both runs' summaries
//! runs/<UTC time>-compare/report.md                  Table 3 layout, scan counts, timings
//! runs/<UTC time>-compare/recall_<set>_<r>m.png      Recall@N of every method on a set
//! ```
//!
//! `--radar-weights` / `--lidar-weights` take a run folder of `train-radar` /
//! `train-lidar` (or its `checkpoint.safetensors`): the checkpoint is copied into the
//! compare run and evaluated without further training, with the model settings of that
//! run's `config.toml` when present. A comparison interrupted before its `report.json`
//! resumes its `radar/` and `lidar/` runs from their checkpoints when run again into the
//! same folder. `--seeds` makes one comparison per seed ([`seeds`]).

mod seeds;

pub use seeds::run_compare_seeds;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use radarloc_retrieval::{
    recall_plot_png, EvaluationReport, MethodEvaluation, PlotConfig, QueryRotation,
};

use crate::config::{write_toml, ExperimentConfig};
use crate::error::{ExperimentError, Result};
use crate::run_dir::{file_stem, load_checkpoint, resumable, utc_stamp, write_atomic};
use crate::synth::ensure_synthetic;
use crate::train_lidar::{
    self, LidarSyntheticConfig, LidarTimings, SubsampleSpec, TrainLidarConfig, TrainLidarRequest,
    METHOD_SUBSAMPLED,
};
use crate::train_radar::{self, TrainRadarConfig, TrainRadarRequest};

/// Method names in Table 3.
const RADAR_METHOD: &str = "RadarLoc";
const RING_KEY: &str = "Ring key";

/// Configuration of `compare-radar-lidar` (defaults: the paper's settings of both models).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CompareConfig {
    /// The synthetic world both models use when no data root is given.
    pub synthetic: LidarSyntheticConfig,
    /// The radar run (`train-radar`'s configuration).
    pub radar: TrainRadarConfig,
    /// The LiDAR run (`train-lidar`'s configuration).
    pub lidar: TrainLidarConfig,
    /// Plot size of the combined Recall@N plots.
    pub plot: PlotConfig,
}

impl ExperimentConfig for CompareConfig {}

impl CompareConfig {
    /// Checks both runs' configurations.
    pub fn validate(&self) -> Result<()> {
        self.radar.validate()?;
        self.lidar.validate()
    }
}

/// What `compare-radar-lidar` is asked to do.
#[derive(Debug, Clone)]
pub struct CompareRequest {
    /// The configuration.
    pub config: CompareConfig,
    /// Dataset root (MulRan with `polar/` and `Ouster/`); `None`: the synthetic default.
    pub data_root: Option<PathBuf>,
    /// Repository root (synthetic data folder and `runs/`).
    pub repo_root: PathBuf,
    /// Run folder (default `runs/<UTC time>-compare`).
    pub run_dir: Option<PathBuf>,
    /// A trained radar run (folder or checkpoint) to evaluate instead of training.
    pub radar_weights: Option<PathBuf>,
    /// A trained LiDAR run (folder or checkpoint) to evaluate instead of training.
    pub lidar_weights: Option<PathBuf>,
}

/// One cell pair of Table 3.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Table3Entry {
    /// Evaluation set.
    pub set: String,
    /// Row: `RadarLoc`, `MinkLoc`, `MinkLoc (subsampled)`, `Ring key`.
    pub method: String,
    /// Queries as recorded, or each rotated at random (radar: the raw scan by a whole number
    /// of azimuths; LiDAR: the cloud about z).
    #[serde(default)]
    pub rotation: QueryRotation,
    /// Modality of the row.
    pub sensor: String,
    /// Map scans.
    pub map_scans: usize,
    /// Query scans (kept by the 20 m filter of the set).
    pub query_scans: usize,
    /// Recall@1 at 5 m.
    pub at_5m: Option<f64>,
    /// Recall@1 at 10 m.
    pub at_10m: Option<f64>,
}

/// Summary of one of the two runs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// Its folder.
    pub run_dir: PathBuf,
    /// Loaded from weights instead of trained here.
    pub loaded: Option<PathBuf>,
    /// Training readings.
    pub train_readings: usize,
    /// Epochs of the model evaluated.
    pub epochs: usize,
    /// Seconds of training in this run.
    pub seconds_train: f64,
    /// Seconds of evaluation.
    pub seconds_eval: f64,
}

/// What a comparison did (also `report.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CompareReport {
    /// Run folder.
    pub run_dir: PathBuf,
    /// Data root.
    pub data_root: PathBuf,
    /// Wall time of the whole command, seconds.
    pub seconds_total: f64,
    /// Seconds of data generation (synthetic default; 0 when present).
    pub seconds_data: f64,
    /// The radar run.
    pub radar: RunSummary,
    /// The LiDAR run.
    pub lidar: RunSummary,
    /// LiDAR speed figures.
    pub lidar_timings: LidarTimings,
    /// Table 3 (one entry per set, method and query rotation).
    pub table: Vec<Table3Entry>,
    /// RadarLoc, Ring key and MinkLoc on their validation stretches (set `validation`; the
    /// radar and the LiDAR stretch cover the same part of the training road).
    #[serde(default)]
    pub validation: Vec<Table3Entry>,
}

/// Resolves `--*-weights`: the checkpoint file and the run's config file, if any.
fn weights_paths(p: &Path) -> Result<(PathBuf, Option<PathBuf>)> {
    let (ck, dir) = if p.is_dir() {
        (p.join(train_radar::CHECKPOINT_FILE), Some(p.to_path_buf()))
    } else {
        (p.to_path_buf(), p.parent().map(Path::to_path_buf))
    };
    if !ck.is_file() {
        return Err(ExperimentError::bad_run(
            p,
            format!(
                "no checkpoint (expected a run folder holding {} or the file itself)",
                train_radar::CHECKPOINT_FILE
            ),
        ));
    }
    let config = dir
        .map(|d| d.join(train_radar::CONFIG_FILE))
        .filter(|c| c.is_file());
    Ok((ck, config))
}

/// Copies a checkpoint into `dir`; returns its epoch count.
fn adopt_checkpoint(ck: &Path, dir: &Path) -> Result<usize> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    let epochs = load_checkpoint(ck)?.epochs_done;
    let dst = dir.join(train_radar::CHECKPOINT_FILE);
    std::fs::copy(ck, &dst).map_err(|e| ExperimentError::io(&dst, e))?;
    Ok(epochs)
}

/// Runs the comparison.
pub fn run(req: &CompareRequest) -> Result<CompareReport> {
    let started = Instant::now();
    let cfg = &req.config;
    cfg.validate()?;
    let run_dir = req.run_dir.clone().unwrap_or_else(|| {
        req.repo_root
            .join("runs")
            .join(format!("{}-compare", utc_stamp()))
    });
    if run_dir.join("report.json").exists() {
        return Err(ExperimentError::RunExists {
            dir: run_dir.clone(),
            what: "comparison",
            hint: "choose another --run-dir".into(),
        });
    }
    std::fs::create_dir_all(&run_dir).map_err(|e| ExperimentError::io(&run_dir, e))?;
    write_toml(&run_dir.join(train_radar::CONFIG_FILE), cfg)?;

    // One data root for both models.
    let data_root = match &req.data_root {
        Some(r) => r.clone(),
        None => {
            let dir = req.repo_root.join(&cfg.synthetic.folder);
            ensure_synthetic(&cfg.synthetic.synth_config()?, &dir)?;
            dir
        }
    };
    // The unseen world (synthetic default only), evaluated by both runs after training.
    let unseen_root = match (&req.data_root, cfg.synthetic.unseen_seed) {
        (None, Some(seed)) => {
            let dir = req.repo_root.join(&cfg.synthetic.unseen_folder);
            ensure_synthetic(&cfg.synthetic.synth_config_of(seed, true)?, &dir)?;
            Some(dir)
        }
        _ => None,
    };
    let seconds_data = started.elapsed().as_secs_f64();

    // Radar.
    let radar_dir = run_dir.join("radar");
    let mut radar_cfg = cfg.radar.clone();
    let mut radar_resume = None;
    if let Some(w) = &req.radar_weights {
        let (ck, config) = weights_paths(w)?;
        if let Some(c) = config {
            let trained = TrainRadarConfig::from_toml(&c)?;
            radar_cfg.network = trained.network;
            radar_cfg.model = trained.model;
            radar_cfg.vgg = trained.vgg;
            radar_cfg.input = trained.input;
            radar_cfg.normalize = trained.normalize;
        }
        radar_cfg.train.epochs = adopt_checkpoint(&ck, &radar_dir)?;
        radar_resume = Some(radar_dir.clone());
    } else if let Some(dir) = resumable(&radar_dir) {
        log::info!("compare: resuming the radar run in {}", dir.display());
        radar_resume = Some(dir);
    }
    log::info!("compare: radar run in {}", radar_dir.display());
    let radar = train_radar::run(&TrainRadarRequest {
        config: radar_cfg,
        data_root: Some(data_root.clone()),
        repo_root: req.repo_root.clone(),
        run_dir: Some(radar_dir.clone()),
        resume: radar_resume,
        with_runs: Vec::new(),
        unseen_root: unseen_root.clone(),
        validation_only: false,
    })?;
    let radar_sets: Vec<&EvaluationReport> = radar
        .sets
        .iter()
        .filter(|s| s.dataset == radarloc_datasets::DatasetKind::Mulran.name())
        .collect();
    if radar_sets.is_empty() {
        return Err(ExperimentError::no_data(
            &data_root,
            "no MulRan radar evaluation set",
        ));
    }

    // LiDAR, with the radar sets' sizes for the subsampled evaluation.
    let lidar_dir = run_dir.join("lidar");
    let mut lidar_cfg = cfg.lidar.clone();
    let mut lidar_resume = None;
    if let Some(w) = &req.lidar_weights {
        let (ck, config) = weights_paths(w)?;
        if let Some(c) = config {
            let trained = TrainLidarConfig::from_toml(&c)?;
            lidar_cfg.model = trained.model;
            lidar_cfg.preprocess = trained.preprocess;
        }
        lidar_cfg.train.epochs = adopt_checkpoint(&ck, &lidar_dir)?;
        lidar_resume = Some(lidar_dir.clone());
    } else if let Some(dir) = resumable(&lidar_dir) {
        log::info!("compare: resuming the LiDAR run in {}", dir.display());
        lidar_resume = Some(dir);
    }
    let subsample: Vec<SubsampleSpec> = radar_sets
        .iter()
        .map(|s| SubsampleSpec {
            set: s.set.clone(),
            map: s.num_map,
            query: s.num_queries,
        })
        .collect();
    log::info!("compare: LiDAR run in {}", lidar_dir.display());
    let lidar = train_lidar::run(&TrainLidarRequest {
        config: lidar_cfg,
        data_root: Some(data_root.clone()),
        repo_root: req.repo_root.clone(),
        run_dir: Some(lidar_dir.clone()),
        resume: lidar_resume,
        subsample,
        unseen_root,
        validation_only: false,
    })?;

    let table = table3(&radar_sets, &lidar.sets);
    let validation = validation_rows(radar.validation.as_ref(), lidar.validation.as_ref());
    let report = CompareReport {
        run_dir: run_dir.clone(),
        data_root: data_root.clone(),
        seconds_total: started.elapsed().as_secs_f64(),
        seconds_data,
        radar: RunSummary {
            run_dir: radar_dir,
            loaded: req.radar_weights.clone(),
            train_readings: radar.train_readings,
            epochs: radar.epochs,
            seconds_train: radar.seconds_train,
            seconds_eval: radar.seconds_eval,
        },
        lidar: RunSummary {
            run_dir: lidar_dir,
            loaded: req.lidar_weights.clone(),
            train_readings: lidar.train_readings,
            epochs: lidar.epochs,
            seconds_train: lidar.seconds_train,
            seconds_eval: lidar.seconds_eval,
        },
        lidar_timings: lidar.timings,
        table,
        validation,
    };
    write_outputs(&run_dir, &report, &radar_sets, &lidar.sets, cfg)?;
    Ok(report)
}

fn find<'a>(
    s: &'a EvaluationReport,
    method: &str,
    rotation: QueryRotation,
) -> Option<&'a MethodEvaluation> {
    s.methods
        .iter()
        .find(|m| m.method == method && m.rotation == rotation)
}

fn plain<'a>(s: &'a EvaluationReport, method: &str) -> Option<&'a MethodEvaluation> {
    find(s, method, QueryRotation::None)
}

fn entry(s: &EvaluationReport, set: &str, m: &MethodEvaluation, sensor: &str) -> Table3Entry {
    Table3Entry {
        set: set.to_string(),
        method: m.method.clone(),
        rotation: m.rotation,
        sensor: sensor.to_string(),
        map_scans: s.num_map,
        query_scans: m.result.num_evaluated,
        at_5m: m.result.recall_at(5.0, 1),
        at_10m: m.result.recall_at(10.0, 1),
    }
}

impl Table3Entry {
    /// The row's name in tables: the method, with ` (random rotation)` for rotated queries.
    pub fn row(&self) -> String {
        self.rotation.row_label(&self.method)
    }
}

const ROTATIONS: [QueryRotation; 2] = [QueryRotation::None, QueryRotation::Random];

/// The validation rows: RadarLoc and Ring key on the radar validation stretch, MinkLoc on
/// the LiDAR one (set `validation`), with the queries as recorded and then, where the runs
/// evaluated them, randomly rotated.
pub fn validation_rows(
    radar: Option<&EvaluationReport>,
    lidar: Option<&EvaluationReport>,
) -> Vec<Table3Entry> {
    const SET: &str = "validation";
    let mut out = Vec::new();
    for rotation in ROTATIONS {
        if let Some(r) = radar {
            out.extend(find(r, RADAR_METHOD, rotation).map(|m| entry(r, SET, m, "radar")));
        }
        if let Some(l) = lidar {
            out.extend(find(l, train_lidar::METHOD, rotation).map(|m| entry(l, SET, m, "lidar")));
        }
        if let Some(r) = radar {
            out.extend(find(r, RING_KEY, rotation).map(|m| entry(r, SET, m, "radar")));
        }
    }
    out
}

/// Table 3 entries: per radar set, RadarLoc, MinkLoc, MinkLoc subsampled (and Ring key on
/// radar, for reference), with the queries as recorded and then, where the runs evaluated
/// them, randomly rotated.
pub fn table3(radar: &[&EvaluationReport], lidar: &[EvaluationReport]) -> Vec<Table3Entry> {
    let mut out = Vec::new();
    for r in radar {
        let lidar_set = |name: &str| lidar.iter().find(|l| l.set.eq_ignore_ascii_case(name));
        let sub = format!("{} (subsampled)", r.set);
        for rotation in ROTATIONS {
            if let Some(m) = find(r, RADAR_METHOD, rotation) {
                out.push(entry(r, &r.set, m, "radar"));
            }
            // (the half-turned rows only with `[lidar.eval] half_turn_map`)
            for (set, method) in [
                (r.set.as_str(), train_lidar::METHOD),
                (&sub, METHOD_SUBSAMPLED),
                (&r.set, train_lidar::METHOD_HALF_TURN),
                (&sub, train_lidar::METHOD_HALF_TURN_SUBSAMPLED),
            ] {
                if let Some((l, m)) =
                    lidar_set(set).and_then(|l| Some((l, find(l, method, rotation)?)))
                {
                    out.push(entry(l, &r.set, m, "lidar"));
                }
            }
            if let Some(m) = find(r, RING_KEY, rotation) {
                out.push(entry(r, &r.set, m, "radar"));
            }
        }
    }
    out
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("–".to_string(), |v| format!("{v:.3}"))
}

/// Table 3 as markdown: methods as rows, sets × {5 m, 10 m} as columns.
pub fn table3_markdown(table: &[Table3Entry]) -> String {
    let mut sets: Vec<&str> = Vec::new();
    let mut methods: Vec<String> = Vec::new();
    for e in table {
        if !sets.contains(&e.set.as_str()) {
            sets.push(&e.set);
        }
        let row = e.row();
        if !methods.contains(&row) {
            methods.push(row);
        }
    }
    let mut md = String::from("| Method |");
    for s in &sets {
        md.push_str(&format!(" {s} 5 m | {s} 10 m |"));
    }
    md.push_str("\n|---|");
    md.push_str(&"---:|---:|".repeat(sets.len()));
    md.push('\n');
    for m in &methods {
        md.push_str(&format!("| {m} |"));
        for s in &sets {
            match table.iter().find(|e| e.set == *s && e.row() == *m) {
                Some(e) => md.push_str(&format!(" {} | {} |", fmt(e.at_5m), fmt(e.at_10m))),
                None => md.push_str(" – | – |"),
            }
        }
        md.push('\n');
    }
    md
}

fn write_outputs(
    dir: &Path,
    report: &CompareReport,
    radar: &[&EvaluationReport],
    lidar: &[EvaluationReport],
    cfg: &CompareConfig,
) -> Result<()> {
    crate::prepare::write_json_atomic(&dir.join("report.json"), report)?;
    let mut md = String::from("# compare-radar-lidar\n\n");
    md.push_str(&format!(
        "Data: `{}`. Radar: {} training readings, {} epochs{} (`radar/`). LiDAR: {} training \
         readings, {} epochs{} (`lidar/`). Wall time {:.0} s.\n\n",
        report.data_root.display(),
        report.radar.train_readings,
        report.radar.epochs,
        if report.radar.loaded.is_some() {
            ", loaded"
        } else {
            ""
        },
        report.lidar.train_readings,
        report.lidar.epochs,
        if report.lidar.loaded.is_some() {
            ", loaded"
        } else {
            ""
        },
        report.seconds_total
    ));
    if !report.validation.is_empty() {
        md.push_str("## Validation stretch (training region)\n\n");
        md.push_str(&table3_markdown(&report.validation));
        md.push('\n');
    }
    md.push_str("## Recall@1 (Table 3 layout; Ring key on radar for reference)\n\n");
    md.push_str(&table3_markdown(&report.table));
    md.push_str("\n## Scans per evaluation set (map / evaluated queries)\n\n");
    md.push_str("| set | method | map | queries |\n|---|---|---:|---:|\n");
    for e in &report.table {
        md.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            e.set,
            e.row(),
            e.map_scans,
            e.query_scans
        ));
    }
    let t = &report.lidar_timings;
    md.push_str(&format!(
        "\nLiDAR: training {:.2} scans/s; inference {:.1} ms/scan network + {:.1} ms/scan \
         read and quantise ({:.0} voxels/scan).\n",
        t.train_scans_per_s,
        t.eval_network_ms_per_scan,
        t.eval_preprocess_ms_per_scan,
        t.eval_mean_voxels
    ));
    md.push_str("\n## Recall@N\n");
    for r in radar {
        // One plot per set with every method's curve; the methods were evaluated on sets of
        // different sizes (radar, LiDAR, subsampled LiDAR), so they are gathered directly
        // (the plot reads only the curves and labels).
        let mut combined = EvaluationReport::new(
            &r.dataset,
            &format!("{} (radar vs LiDAR)", r.set),
            r.num_map,
            r.num_queries,
            r.config.clone(),
        );
        for m in [RADAR_METHOD, RING_KEY] {
            combined.methods.extend(plain(r, m).cloned());
        }
        let find = |name: &str| lidar.iter().find(|l| l.set.eq_ignore_ascii_case(name));
        let sub = format!("{} (subsampled)", r.set);
        for (set, method) in [
            (r.set.as_str(), train_lidar::METHOD),
            (&sub, METHOD_SUBSAMPLED),
            (&r.set, train_lidar::METHOD_HALF_TURN),
        ] {
            combined
                .methods
                .extend(find(set).and_then(|l| plain(l, method)).cloned());
        }
        for radius in &r.config.radii_m {
            let png = recall_plot_png(&combined, *radius, &cfg.plot)?;
            let name = format!("recall_{}_{}m.png", file_stem(&r.set), radius);
            write_atomic(&dir.join(&name), &png)?;
            md.push_str(&format!("\n![Recall@N {} {radius} m]({name})\n", r.set));
        }
    }
    write_atomic(&dir.join("report.md"), md.as_bytes())
}

/// The options of `compare-radar-lidar`.
#[derive(Debug, Clone, Default)]
pub struct CompareOptions {
    /// `--data-root`.
    pub data_root: Option<PathBuf>,
    /// `--paper`: the paper's settings (`configs/compare.toml`).
    pub paper: bool,
    /// `--config`.
    pub config: Option<PathBuf>,
    /// `--radar-weights`.
    pub radar_weights: Option<PathBuf>,
    /// `--lidar-weights`.
    pub lidar_weights: Option<PathBuf>,
    /// `--radar-epochs`.
    pub radar_epochs: Option<usize>,
    /// `--lidar-epochs`.
    pub lidar_epochs: Option<usize>,
    /// `--run-dir`.
    pub run_dir: Option<PathBuf>,
    /// `--seed`: the seed of both models' weights, sampler and augmentation.
    pub seed: Option<u64>,
    /// `--seeds`: one comparison per seed, and a summary.
    pub seeds: Vec<u64>,
    /// `--quiet`.
    pub quiet: bool,
}

/// The resolved configuration of the options: `--config`, else the paper's file with
/// `--paper`, else the synthetic default without a data root, else the paper's values.
pub fn resolve_compare_config(o: &CompareOptions, repo_root: &Path) -> Result<CompareConfig> {
    let mut config = match (&o.config, o.paper, &o.data_root) {
        (Some(c), _, _) => CompareConfig::from_toml(c)?,
        (None, true, _) => CompareConfig::from_toml(&repo_root.join(crate::config::COMPARE_PAPER))?,
        (None, false, None) => {
            CompareConfig::from_toml(&repo_root.join(crate::config::COMPARE_SYNTHETIC))?
        }
        (None, false, Some(_)) => CompareConfig::default(),
    };
    if let Some(e) = o.radar_epochs {
        config.radar.train.epochs = e;
    }
    if let Some(e) = o.lidar_epochs {
        config.lidar.train.epochs = e;
    }
    if let Some(s) = o.seed {
        config.radar.train.seed = s;
        config.lidar.train.seed = s;
    }
    if o.quiet {
        config.radar.train.progress = false;
        config.lidar.train.progress = false;
    }
    Ok(config)
}

/// Runs `compare-radar-lidar` as the options say and returns what the command prints.
pub fn compare_command(o: &CompareOptions, repo_root: &Path) -> Result<String> {
    use std::fmt::Write as _;
    let req = CompareRequest {
        config: resolve_compare_config(o, repo_root)?,
        data_root: o.data_root.clone(),
        repo_root: repo_root.to_path_buf(),
        run_dir: o.run_dir.clone(),
        radar_weights: o.radar_weights.clone(),
        lidar_weights: o.lidar_weights.clone(),
    };
    if !o.seeds.is_empty() {
        let summary = run_compare_seeds(&req, &o.seeds)?;
        let mut out = train_radar::summary_console(&summary);
        let _ = writeln!(out, "summary in {}", summary.dir.display());
        return Ok(out);
    }
    let report = run(&req)?;
    let mut out = String::new();
    if !report.validation.is_empty() {
        out.push_str("Recall@1 on the validation stretch (training region)\n\n");
        out.push_str(&table3_markdown(&report.validation));
        out.push('\n');
    }
    out.push_str("Recall@1 (Table 3 layout; Ring key on radar for reference)\n\n");
    out.push_str(&table3_markdown(&report.table));
    out.push('\n');
    for e in &report.table {
        let _ = writeln!(
            out,
            "{:<20} {:<40} {:>6} map {:>6} queries",
            e.set,
            e.row(),
            e.map_scans,
            e.query_scans
        );
    }
    let t = &report.lidar_timings;
    let _ = writeln!(
        out,
        "LiDAR: training {:.2} scans/s; inference {:.1} ms/scan network + {:.1} ms/scan read/quantise",
        t.train_scans_per_s, t.eval_network_ms_per_scan, t.eval_preprocess_ms_per_scan
    );
    let _ = writeln!(
        out,
        "run folder {} (wall time {:.0} s: data {:.0} s, radar training {:.0} s, LiDAR training {:.0} s)",
        report.run_dir.display(),
        report.seconds_total,
        report.seconds_data,
        report.radar.seconds_train,
        report.lidar.seconds_train
    );
    Ok(out)
}
