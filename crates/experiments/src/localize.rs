//! `localize`: the scans of another drive localised against a map ([`crate::map`]): one
//! CSV row per scan and rank, and, when the scans have poses, their top-1 errors, the
//! fractions within 5 m and 10 m, and a trajectory plot coloured by the top-1 error.
//!
//! The scans are a sequence folder (MulRan or RobotCar layout: its kept readings, selected
//! as `prepare` selects them, with their poses) or a folder of raw scan files of the map's
//! sensor (radar PNGs of any supported layout, Ouster `.bin`; no poses, named by file
//! stem). The fractions count, as the evaluation's Recall@1 does, the scans with a map
//! entry within the run's query filter radius (20 m by default); with
//! `within_test_regions` on both the map and the scans, they are the evaluation set's
//! R@1 at 5 m and 10 m.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use radarloc_datasets::{DatasetKind, Sensor};
use radarloc_retrieval::{trajectory_plot_png, TrajectoryPoint};

use crate::error::{ExperimentError, Result};
use crate::localizer::Localizer;
use crate::map::{source_readings, Map, MapIndex, MapSource, Match};
use crate::progress::Progress;
use crate::run_dir::write_atomic;

/// What `localize` is asked to do.
#[derive(Debug, Clone)]
pub struct LocalizeRequest {
    /// The map folder.
    pub map: PathBuf,
    /// The run folder (must be the map's).
    pub run: PathBuf,
    /// A sequence folder or a folder of raw scans.
    pub scans: PathBuf,
    /// Matches per scan.
    pub k: usize,
    /// The CSV written.
    pub out: PathBuf,
    /// Only the scans inside the sequence's test regions (the evaluation's queries).
    pub within_test_regions: bool,
    /// How the map is searched.
    pub index: MapIndex,
}

/// Top-1 errors of the scans with poses.
#[derive(Debug, Clone, Serialize)]
pub struct LocalizeErrors {
    /// Scans with a map entry within the query filter radius (evaluated).
    pub evaluated: usize,
    /// The filter radius, metres.
    pub filter_radius_m: f64,
    /// Fraction of the evaluated scans whose top-1 lies within 5 m.
    pub within_5m: f64,
    /// Within 10 m.
    pub within_10m: f64,
    /// Fraction of all scans with poses whose top-1 lies within 5 m.
    pub all_within_5m: f64,
    /// Within 10 m.
    pub all_within_10m: f64,
    /// Median top-1 error of the evaluated scans, metres.
    pub median_error_m: f64,
}

/// What `localize` did.
#[derive(Debug, Clone, Serialize)]
pub struct LocalizeSummary {
    /// Scans localised.
    pub scans: usize,
    /// The CSV.
    pub out: PathBuf,
    /// The trajectory plot.
    pub plot: PathBuf,
    /// Errors, when the scans have poses.
    pub errors: Option<LocalizeErrors>,
    /// Seconds reading and describing the scans.
    pub seconds_describe: f64,
    /// Milliseconds of map search per scan (the forward pass excluded).
    pub search_ms_per_scan: f64,
}

/// One scan to localise.
struct Query {
    id: String,
    file: PathBuf,
    xy: Option<[f64; 2]>,
}

/// The dataset layout of a sequence folder, if it is one.
fn sequence_kind(dir: &Path, preferred: DatasetKind) -> Option<DatasetKind> {
    let is = |kind: DatasetKind| match kind {
        DatasetKind::Mulran => dir.join("global_pose.csv").is_file(),
        DatasetKind::RobotCar => dir.join("radar.timestamps").is_file(),
    };
    [preferred, DatasetKind::Mulran, DatasetKind::RobotCar]
        .into_iter()
        .find(|&k| is(k))
}

fn list_queries(
    localizer: &Localizer,
    map: &Map,
    scans: &Path,
    within_test_regions: bool,
) -> Result<Vec<Query>> {
    if !scans.is_dir() {
        return Err(ExperimentError::input(
            scans,
            "not a folder: give a sequence folder or a folder of raw scans",
        ));
    }
    if let Some(kind) = sequence_kind(scans, map.meta().source.dataset) {
        let source = MapSource {
            data_root: scans.parent().unwrap_or(Path::new(".")).to_path_buf(),
            dataset: kind,
            sequence: scans
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            within_test_regions,
        };
        return Ok(source_readings(localizer, &source, scans)?
            .into_iter()
            .map(|r| Query {
                id: r.timestamp.value.to_string(),
                xy: Some(r.xy()),
                file: r.path,
            })
            .collect());
    }
    if within_test_regions {
        return Err(ExperimentError::input(
            scans,
            "a folder of raw scans has no poses, so no test regions: give its sequence folder",
        ));
    }
    let ext = match localizer.sensor() {
        Sensor::Radar => "png",
        Sensor::Lidar => "bin",
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(scans).map_err(|e| ExperimentError::io(scans, e))? {
        let path = entry.map_err(|e| ExperimentError::io(scans, e))?.path();
        if path.is_file()
            && path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case(ext))
        {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(ExperimentError::input(
            scans,
            format!(
                "no .{ext} scan and no sequence layout (global_pose.csv, radar.timestamps) found"
            ),
        ));
    }
    Ok(files
        .into_iter()
        .map(|file| Query {
            id: file
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            xy: None,
            file,
        })
        .collect())
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn csv(queries: &[Query], matches: &[Vec<Match>]) -> String {
    let with_poses = queries.iter().any(|q| q.xy.is_some());
    let mut s = String::from("query_timestamp,rank,map_timestamp,map_x,map_y,distance");
    if with_poses {
        s.push_str(",query_x,query_y,error_m");
    }
    s.push('\n');
    for (q, ms) in queries.iter().zip(matches) {
        for m in ms {
            let p = m.pose;
            let _ = write!(
                s,
                "{},{},{},{:.3},{:.3},{:.6}",
                q.id, m.rank, p.timestamp, p.x, p.y, m.distance
            );
            if let Some(xy) = q.xy {
                let e = distance(xy, [p.x, p.y]);
                let _ = write!(s, ",{:.3},{:.3},{e:.3}", xy[0], xy[1]);
            }
            s.push('\n');
        }
    }
    s
}

/// Top-1 errors of the scans with poses (`None` without any).
fn errors(
    map: &Map,
    queries: &[Query],
    matches: &[Vec<Match>],
    filter_radius_m: f64,
) -> Result<Option<(LocalizeErrors, Vec<Option<f64>>)>> {
    if queries.iter().all(|q| q.xy.is_none()) {
        return Ok(None);
    }
    let positions = map.position_index()?;
    let mut per_query = Vec::with_capacity(queries.len());
    let (mut all, mut all5, mut all10) = (0usize, 0usize, 0usize);
    let mut evaluated = Vec::new();
    for (q, ms) in queries.iter().zip(matches) {
        let e =
            q.xy.zip(ms.first())
                .map(|(xy, m)| distance(xy, [m.pose.x, m.pose.y]));
        per_query.push(e);
        let (Some(xy), Some(e)) = (q.xy, e) else {
            continue;
        };
        all += 1;
        all5 += usize::from(e <= 5.0);
        all10 += usize::from(e <= 10.0);
        if positions.has_within(&xy, filter_radius_m) {
            evaluated.push(e);
        }
    }
    let n = evaluated.len();
    let frac = |r: f64| evaluated.iter().filter(|&&e| e <= r).count() as f64 / n.max(1) as f64;
    let (within_5m, within_10m) = (frac(5.0), frac(10.0));
    evaluated.sort_by(f64::total_cmp);
    let median_error_m = evaluated.get(n / 2).copied().unwrap_or(f64::NAN);
    Ok(Some((
        LocalizeErrors {
            evaluated: n,
            filter_radius_m,
            within_5m,
            within_10m,
            all_within_5m: all5 as f64 / all.max(1) as f64,
            all_within_10m: all10 as f64 / all.max(1) as f64,
            median_error_m,
        },
        per_query,
    )))
}

const CLASSES: [(&str, [u8; 3]); 4] = [
    ("top-1 within 5 m", [30, 150, 60]),
    ("top-1 5-10 m away", [240, 160, 20]),
    ("top-1 over 10 m away", [210, 40, 40]),
    ("top-1 match (scan without pose)", [40, 90, 200]),
];

fn plot(
    localizer: &Localizer,
    map: &Map,
    queries: &[Query],
    matches: &[Vec<Match>],
    per_query: Option<&[Option<f64>]>,
) -> Result<Vec<u8>> {
    let path: Vec<[f64; 2]> = map.poses().iter().map(|p| [p.x, p.y]).collect();
    let mut points = Vec::new();
    for (i, (q, ms)) in queries.iter().zip(matches).enumerate() {
        let e = per_query.and_then(|p| p[i]);
        match (q.xy, e, ms.first()) {
            (Some(xy), Some(e), _) => points.push(TrajectoryPoint {
                xy,
                class: if e <= 5.0 {
                    0
                } else if e <= 10.0 {
                    1
                } else {
                    2
                },
            }),
            (None, _, Some(m)) => points.push(TrajectoryPoint {
                xy: [m.pose.x, m.pose.y],
                class: 3,
            }),
            _ => {}
        }
    }
    let title = format!(
        "{} scans against the map of {} ({})",
        queries.len(),
        map.meta().source.sequence,
        map.meta().model.method
    );
    Ok(trajectory_plot_png(
        &title,
        &path,
        &points,
        &CLASSES,
        localizer.plot_config(),
    )?)
}

/// Runs `localize`.
pub fn localize(req: &LocalizeRequest) -> Result<LocalizeSummary> {
    if req.k == 0 {
        return Err(ExperimentError::Shape("--k must be at least 1".into()));
    }
    let localizer = Localizer::from_run(&req.run)?;
    // The metadata and the run are checked before the descriptors are read and indexed.
    let map = Map::load_with(&req.map, req.index)?;
    map.check_localizer(&localizer)?;
    let queries = list_queries(&localizer, &map, &req.scans, req.within_test_regions)?;
    log::info!(
        "localize: {} scans of {} against {} map entries of {}",
        queries.len(),
        req.scans.display(),
        map.len(),
        map.meta().source.sequence
    );
    let t = Instant::now();
    let files: Vec<PathBuf> = queries.iter().map(|q| q.file.clone()).collect();
    let mut progress = Progress::new("localize", files.len(), "scans");
    let values = localizer.describe_files(&files, &mut progress)?;
    progress.finish();
    let seconds_describe = t.elapsed().as_secs_f64();
    let descriptors = localizer.descriptors_of(values);
    let t = Instant::now();
    let matches = map.nearest_batch(&descriptors, req.k)?;
    let search_ms_per_scan = t.elapsed().as_secs_f64() * 1e3 / queries.len().max(1) as f64;

    if let Some(dir) = req.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    }
    write_atomic(&req.out, csv(&queries, &matches).as_bytes())?;
    let filter = localizer.recall_config().query_filter_radius_m;
    let errs = errors(&map, &queries, &matches, filter)?;
    let png = plot(
        &localizer,
        &map,
        &queries,
        &matches,
        errs.as_ref().map(|e| e.1.as_slice()),
    )?;
    let plot_path = req.out.with_extension("png");
    write_atomic(&plot_path, &png)?;
    Ok(LocalizeSummary {
        scans: queries.len(),
        out: req.out.clone(),
        plot: plot_path,
        errors: errs.map(|e| e.0),
        seconds_describe,
        search_ms_per_scan,
    })
}
