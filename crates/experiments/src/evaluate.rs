//! `evaluate`: a trained run (RadarLoc or VGG-16/NetVLAD of `train-radar`, MinkLoc of
//! `train-lidar`) evaluated on any data root, with the run's own model settings: the same
//! `report.json` / `report.md` / Recall@N plots as the run's own evaluation (radar runs
//! beside Ring key and ScanContext), plus one map plot per evaluation set with the queries
//! coloured by whether the model's top-1 lies within 5 m.
//!
//! `--config` overlays the run's config for this evaluation only: its `[prepare]` (readers,
//! regions, pairs of the data root) and `[eval]` sections, and `[model]
//! inference_precision` (a radar run's inference arithmetic, e.g. `"bf16"`); the model's
//! architecture, weights, input and normalisation stay the run's.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use radarloc_datasets::{list_sequences, DatasetKind, Sensor};
use radarloc_retrieval::{
    table2_markdown, DescriptorIndex, Descriptors, EvaluationReport, RecallEvaluator,
};

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::prepare::{load_eval_sets, prepare};
use crate::progress::Progress;
use crate::report::{recall_markdown_table, recall_table, write_hit_map, write_report_files};
use crate::report::{HitMap, Recall1};
use crate::run_dir::CONFIG_FILE;
use crate::splits::positions;
use crate::train_lidar::{LidarEncoder, TrainLidarConfig};
use crate::train_radar::evaluate::{evaluate_set, hits, top_one, Learned};
use crate::train_radar::{RadarEncoder, TrainRadarConfig};

/// The radius of the map plots' hit / miss colouring, metres.
const HIT_RADIUS_M: f64 = 5.0;

/// What `evaluate` is asked to do.
#[derive(Debug, Clone)]
pub struct EvaluateRequest {
    /// The run folder (its `config.toml` and weights).
    pub run: PathBuf,
    /// The data root to evaluate on (prepared here if needed).
    pub data_root: PathBuf,
    /// Its layout.
    pub dataset: DatasetKind,
    /// Overrides of the run's `[prepare]` and `[eval]` sections and of `[model]
    /// inference_precision`.
    pub config: Option<PathBuf>,
    /// Output folder (default `<run>/evaluate-<data root name>-<dataset>`).
    pub out: Option<PathBuf>,
}

/// What `evaluate` did (also `report.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvaluateReport {
    /// The run evaluated.
    pub run: PathBuf,
    /// Its model (`RadarLoc`, `VGG-16/NetVLAD` or `MinkLoc`).
    pub method: String,
    /// The data root.
    pub data_root: PathBuf,
    /// The output folder.
    pub out: PathBuf,
    /// Seconds of preparation and evaluation.
    pub seconds: f64,
    /// The map plots written, one per set.
    pub map_plots: Vec<String>,
    /// Recall@1 table.
    pub recall_at_1: Vec<Recall1>,
    /// Every set's full report.
    pub sets: Vec<EvaluationReport>,
}

/// A run's config with the `[prepare]`, `[eval]` and `[model] inference_precision` of
/// `overlay` laid over it.
fn with_overlay<T: ExperimentConfig + Clone>(run_cfg: &T, overlay: Option<&Path>) -> Result<T> {
    let Some(path) = overlay else {
        return Ok(run_cfg.clone());
    };
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| ExperimentError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    // The model's arithmetic may change, not its architecture or weights.
    let allowed = |k: &str, v: &toml::Value| match k {
        "prepare" | "eval" => true,
        "model" => v
            .as_table()
            .is_some_and(|t| t.keys().all(|f| f == "inference_precision")),
        _ => false,
    };
    if let Some(k) = table.iter().find(|(k, v)| !allowed(k, v)).map(|(k, _)| k) {
        return Err(ExperimentError::Config {
            path: path.to_path_buf(),
            message: format!(
                "[{k}]: evaluate takes only [prepare], [eval] and [model] inference_precision \
                 overrides (the model is the run's)"
            ),
        });
    }
    crate::config::overlay_toml(run_cfg, &text, path)
}

fn default_out(req: &EvaluateRequest) -> PathBuf {
    req.out.clone().unwrap_or_else(|| {
        let name = req
            .data_root
            .file_name()
            .map_or_else(|| "data".into(), |n| n.to_string_lossy().into_owned());
        req.run
            .join(format!("evaluate-{}-{}", name, req.dataset.name()))
    })
}

/// Evaluates the run of `req` on its data root.
pub fn evaluate(req: &EvaluateRequest) -> Result<EvaluateReport> {
    let config = req.run.join(CONFIG_FILE);
    if !config.is_file() {
        return Err(ExperimentError::bad_run(
            &config,
            "no such file (not a train-radar or train-lidar run folder)",
        ));
    }
    if list_sequences(&req.data_root, req.dataset).is_err() {
        return Err(ExperimentError::no_data(
            &req.data_root,
            format!("no {} sequence", req.dataset.name()),
        ));
    }
    let out = default_out(req);
    std::fs::create_dir_all(&out).map_err(|e| ExperimentError::io(&out, e))?;
    match TrainRadarConfig::from_toml(&config) {
        Ok(_) => evaluate_radar(req, out),
        Err(radar_err) => match TrainLidarConfig::from_toml(&config) {
            Ok(_) => evaluate_lidar(req, out),
            Err(_) => Err(radar_err),
        },
    }
}

fn evaluate_radar(req: &EvaluateRequest, out: PathBuf) -> Result<EvaluateReport> {
    let t = Instant::now();
    let (encoder, run_cfg) = RadarEncoder::load_run(&req.run)?;
    let cfg = with_overlay(&run_cfg, req.config.as_deref())?;
    prepare(
        &req.data_root,
        req.dataset,
        &cfg.prepare,
        Some(&[Sensor::Radar]),
    )?;
    let sets = load_eval_sets(
        &req.data_root,
        req.dataset,
        Sensor::Radar,
        &cfg.prepare.eval,
    )?;
    let method = cfg.network.method_name().to_string();
    let learned = [Learned {
        method: method.clone(),
        kind: cfg.network,
        encoder: &encoder,
    }];
    let decode = cfg.prepare.effective_decode();
    let mut reports = Vec::new();
    let mut map_plots = Vec::new();
    for set in &sets {
        let (report, tops) = evaluate_set(&learned, req.dataset.name(), set, &cfg.eval, &decode)?;
        if let Some(top) = tops.first() {
            map_plots.push(write_hit_map(
                &out,
                &cfg.eval.plot,
                &HitMap {
                    set: &set.name,
                    method: &top.method,
                    map: &set.map,
                    query: &set.query,
                    hits: &hits(&set.map, &set.query, &top.top1, HIT_RADIUS_M),
                    radius_m: HIT_RADIUS_M,
                },
            )?);
        }
        reports.push(report);
    }
    let report = EvaluateReport {
        run: req.run.clone(),
        method,
        data_root: req.data_root.clone(),
        out: out.clone(),
        seconds: t.elapsed().as_secs_f64(),
        map_plots,
        recall_at_1: recall_table(&reports),
        sets: reports,
    };
    let mut md = head(&report);
    md.push_str("## Recall@1 (Table 2 layout)\n\n");
    md.push_str(&table2_markdown(&report.sets)?);
    write_report_files(
        &out,
        &report,
        md,
        &report.sets,
        &cfg.eval.recall,
        &cfg.eval.plot,
    )?;
    Ok(report)
}

fn evaluate_lidar(req: &EvaluateRequest, out: PathBuf) -> Result<EvaluateReport> {
    let t = Instant::now();
    let (encoder, run_cfg) = LidarEncoder::load_run(&req.run)?;
    let cfg = with_overlay(&run_cfg, req.config.as_deref())?;
    if req.dataset != DatasetKind::Mulran {
        return Err(ExperimentError::no_data(
            &req.data_root,
            "MinkLoc runs are evaluated on MulRan LiDAR (Ouster) data",
        ));
    }
    prepare(
        &req.data_root,
        req.dataset,
        &cfg.prepare,
        Some(&[Sensor::Lidar]),
    )?;
    let sets = load_eval_sets(
        &req.data_root,
        req.dataset,
        Sensor::Lidar,
        &cfg.prepare.eval,
    )?;
    let mut reports = Vec::new();
    let mut map_plots = Vec::new();
    let mut speed = crate::train_lidar::SpeedAcc::default();
    for set in &sets {
        let dim = encoder.model().descriptor_dim();
        let mut progress = Progress::new(
            format!("embedding LiDAR {}", set.name),
            set.map.len() + set.query.len(),
            "scans",
        );
        let map_d = crate::train_lidar::descriptors(
            &encoder,
            &set.map,
            None,
            &cfg,
            &mut speed,
            Some(&mut progress),
        )?;
        let q_d = crate::train_lidar::descriptors(
            &encoder,
            &set.query,
            None,
            &cfg,
            &mut speed,
            Some(&mut progress),
        )?;
        progress.finish();
        let eval = RecallEvaluator::new(
            &positions(&set.map),
            &positions(&set.query),
            cfg.eval.recall.clone(),
        )?;
        let index = DescriptorIndex::new(Descriptors::new("map descriptors", map_d, dim)?)?;
        let q = Descriptors::new("query descriptors", q_d, dim)?;
        let top1 = top_one(&eval, &index, &q)?;
        map_plots.push(write_hit_map(
            &out,
            &cfg.eval.plot,
            &HitMap {
                set: &set.name,
                method: crate::train_lidar::METHOD,
                map: &set.map,
                query: &set.query,
                hits: &hits(&set.map, &set.query, &top1, HIT_RADIUS_M),
                radius_m: HIT_RADIUS_M,
            },
        )?);
        reports.extend(crate::train_lidar::evaluate_lidar_set(
            &encoder, set, &cfg, &mut speed,
        )?);
    }
    let report = EvaluateReport {
        run: req.run.clone(),
        method: crate::train_lidar::METHOD.to_string(),
        data_root: req.data_root.clone(),
        out: out.clone(),
        seconds: t.elapsed().as_secs_f64(),
        map_plots,
        recall_at_1: recall_table(&reports),
        sets: reports,
    };
    let mut md = head(&report);
    md.push_str("## Recall@1\n\n");
    md.push_str(&recall_markdown_table(&report.recall_at_1));
    write_report_files(
        &out,
        &report,
        md,
        &report.sets,
        &cfg.eval.recall,
        &cfg.eval.plot,
    )?;
    Ok(report)
}

fn head(r: &EvaluateReport) -> String {
    let mut md = format!(
        "# evaluate\n\n{} of run `{}` on `{}`; {:.0} s.\n\n",
        r.method,
        r.run.display(),
        r.data_root.display(),
        r.seconds
    );
    for p in &r.map_plots {
        md.push_str(&format!("![map]({p})\n"));
    }
    md.push('\n');
    md
}
