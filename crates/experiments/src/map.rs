//! Maps for localisation: the descriptors of every kept reading of one drive, with their
//! poses, written by [`Map::build`] (`cargo xtask build-map`) and searched by
//! [`Map::nearest`].
//!
//! A map folder holds three files:
//!
//! ```text
//! MAP_DIR/descriptors.npy   (N, D) float32, C order (numpy.load reads it)
//! MAP_DIR/poses.csv         `timestamp,x,y`: one row per descriptor, in the same order
//! MAP_DIR/map.json          format version, model (method, sensor, run, fingerprint,
//!                           input settings), source (data root, dataset, sequence,
//!                           selection), N and D
//! ```
//!
//! `map.json` is written last, so a folder without it is not a map. Loading checks every
//! file against `map.json` (shape, dtype, row count, finite values) and names the file at
//! fault; a descriptor from another run than the map's is refused.
//!
//! Search is exact ([`DescriptorIndex`], the evaluation's ranking) unless the map is
//! loaded with [`MapIndex::Approximate`] (an HNSW graph, [`ApproximateIndex`]), for maps
//! of millions of scans.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use radarloc_datasets::{DatasetKind, Reading, Sensor, Sequence};
pub use radarloc_retrieval::AnnConfig;
use radarloc_retrieval::{ApproximateIndex, DescriptorIndex, Descriptors, Position, PositionIndex};

use crate::embed_lidar::npy_bytes;
use crate::error::{ExperimentError, Result};
use crate::localizer::{Descriptor, Localizer, ModelInfo};
use crate::progress::Progress;
use crate::run_dir::write_atomic;

/// Version of the map folder format.
pub const MAP_FORMAT_VERSION: u32 = 1;
/// The descriptor file of a map folder.
pub const DESCRIPTORS_FILE: &str = "descriptors.npy";
/// The pose file of a map folder.
pub const POSES_FILE: &str = "poses.csv";
/// The metadata file of a map folder.
pub const META_FILE: &str = "map.json";
const POSES_HEADER: &str = "timestamp,x,y";

/// Which readings of a data root a map is built from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapSource {
    /// The data root.
    pub data_root: PathBuf,
    /// Its layout.
    pub dataset: DatasetKind,
    /// The sequence (traversal) folder name under the data root.
    pub sequence: String,
    /// Only the readings inside the sequence's test regions (published, or from the run's
    /// `[prepare] regions`): the map of its evaluation set.
    #[serde(default)]
    pub within_test_regions: bool,
}

impl MapSource {
    /// Every kept reading of `sequence` under `data_root`.
    pub fn new(data_root: impl Into<PathBuf>, dataset: DatasetKind, sequence: &str) -> Self {
        Self {
            data_root: data_root.into(),
            dataset,
            sequence: sequence.to_string(),
            within_test_regions: false,
        }
    }
}

/// `map.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapMeta {
    /// [`MAP_FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// The model that computed the descriptors.
    pub model: ModelInfo,
    /// Where the readings came from.
    pub source: MapSource,
    /// The reading selection used (the run's `[prepare.dataset.selection]`).
    pub selection: serde_json::Value,
    /// Unit of the timestamps of `poses.csv` (`nanoseconds`, `microseconds`).
    pub timestamp_unit: String,
    /// Descriptors (rows).
    pub entries: usize,
    /// Descriptor length.
    pub dim: usize,
    /// The writing program and its version.
    pub created_with: String,
}

/// One map entry's reading: its timestamp (the dataset's unit) and position (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPose {
    /// Timestamp of the scan.
    pub timestamp: i64,
    /// First horizontal coordinate (MulRan: UTM x; RobotCar: northing).
    pub x: f64,
    /// Second horizontal coordinate.
    pub y: f64,
}

/// One result of [`Map::nearest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Rank, from 1.
    pub rank: usize,
    /// Map row.
    pub index: usize,
    /// The map reading.
    pub pose: MapPose,
    /// Euclidean descriptor distance.
    pub distance: f32,
}

/// How a loaded map is searched.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum MapIndex {
    /// Exact kNN, as the evaluation ranks (the default).
    #[default]
    Exact,
    /// An HNSW graph built at load time.
    Approximate(AnnConfig),
}

enum Index {
    Exact(DescriptorIndex),
    Approximate(ApproximateIndex),
}

/// A map: descriptors, poses and metadata, indexed for search.
pub struct Map {
    dir: PathBuf,
    meta: MapMeta,
    poses: Vec<MapPose>,
    index: Index,
}

impl std::fmt::Debug for Map {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Map")
            .field("dir", &self.dir)
            .field("meta", &self.meta)
            .finish_non_exhaustive()
    }
}

/// The kept readings of a source, as `prepare` selects them for the run's sensor.
pub fn source_readings(
    localizer: &Localizer,
    source: &MapSource,
    dir: &Path,
) -> Result<Vec<Reading>> {
    let prepare = localizer.prepare_config();
    let seq = Sequence::open(source.dataset, dir, &prepare.dataset)?;
    let sensor = localizer.sensor();
    if !seq.has(sensor) {
        return Err(ExperimentError::no_data(
            dir,
            format!(
                "no {sensor} scans in this {} sequence ({} describes {sensor} scans)",
                source.dataset,
                localizer.info().method
            ),
        ));
    }
    let kept = seq.select(sensor, &prepare.dataset.selection)?.kept;
    let kept = if source.within_test_regions {
        let regions = prepare
            .test_regions(source.dataset, &seq.name())
            .ok_or_else(|| {
                ExperimentError::no_data(
                    dir,
                    "no test regions for this sequence (published, or in the run's [prepare] regions)",
                )
            })?;
        regions.split(&kept).1
    } else {
        kept
    };
    if kept.is_empty() {
        return Err(ExperimentError::no_data(dir, "no reading kept"));
    }
    Ok(kept)
}

fn bad(path: &Path, message: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::input(path, message)
}

impl Map {
    /// Embeds every kept reading of `source` with `localizer` and writes the map folder
    /// `out` (refused when it already holds a map).
    pub fn build(localizer: &Localizer, source: &MapSource, out: impl AsRef<Path>) -> Result<Map> {
        let out = out.as_ref();
        if out.join(META_FILE).exists() {
            return Err(ExperimentError::RunExists {
                dir: out.to_path_buf(),
                what: "map",
                hint: "remove it or choose another output folder".into(),
            });
        }
        let seq_dir = source.data_root.join(&source.sequence);
        let readings = source_readings(localizer, source, &seq_dir)?;
        let files: Vec<PathBuf> = readings.iter().map(|r| r.path.clone()).collect();
        let mut progress = Progress::new(format!("map {}", source.sequence), files.len(), "scans");
        let values = localizer.describe_files(&files, &mut progress)?;
        progress.finish();
        let poses: Vec<MapPose> = readings
            .iter()
            .map(|r| MapPose {
                timestamp: r.timestamp.value,
                x: r.x,
                y: r.y,
            })
            .collect();
        let dim = localizer.dim();
        let meta = MapMeta {
            format_version: MAP_FORMAT_VERSION,
            model: localizer.info().clone(),
            source: source.clone(),
            selection: serde_json::to_value(localizer.prepare_config().dataset.selection).map_err(
                |e| ExperimentError::Json {
                    path: out.join(META_FILE),
                    source: e,
                },
            )?,
            timestamp_unit: format!("{:?}", source.dataset.time_unit()).to_lowercase(),
            entries: poses.len(),
            dim,
            created_with: format!("radarloc {}", env!("CARGO_PKG_VERSION")),
        };
        std::fs::create_dir_all(out).map_err(|e| ExperimentError::io(out, e))?;
        write_atomic(
            &out.join(DESCRIPTORS_FILE),
            &npy_bytes(&values, poses.len(), dim)?,
        )?;
        write_atomic(&out.join(POSES_FILE), poses_csv(&poses).as_bytes())?;
        crate::prepare::write_json_atomic(&out.join(META_FILE), &meta)?;
        let descriptors = Descriptors::new("map descriptors", values, dim)?;
        Ok(Map {
            dir: out.to_path_buf(),
            meta,
            poses,
            index: Index::Exact(DescriptorIndex::new(descriptors)?),
        })
    }

    /// Loads a map folder for exact search.
    pub fn load(dir: impl AsRef<Path>) -> Result<Map> {
        Self::load_with(dir, MapIndex::Exact)
    }

    /// Loads a map folder, indexed as `index` says. Every file is checked against
    /// `map.json`; errors name the file.
    pub fn load_with(dir: impl AsRef<Path>, index: MapIndex) -> Result<Map> {
        let dir = dir.as_ref();
        let meta_path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&meta_path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => bad(
                &meta_path,
                "no such file: not a map folder (cargo xtask build-map writes one)",
            ),
            _ => ExperimentError::io(&meta_path, e),
        })?;
        let meta: MapMeta = serde_json::from_str(&text).map_err(|e| ExperimentError::Json {
            path: meta_path.clone(),
            source: e,
        })?;
        if meta.format_version != MAP_FORMAT_VERSION {
            return Err(bad(
                &meta_path,
                format!(
                    "map format version {}, this program reads version {MAP_FORMAT_VERSION}: rebuild the map",
                    meta.format_version
                ),
            ));
        }
        if meta.dim != meta.model.dim || meta.dim == 0 || meta.entries == 0 {
            return Err(bad(
                &meta_path,
                format!(
                    "inconsistent: {} entries of dimension {}, the model's dimension is {}",
                    meta.entries, meta.dim, meta.model.dim
                ),
            ));
        }
        let values = read_descriptors(&dir.join(DESCRIPTORS_FILE), &meta)?;
        let poses = read_poses(&dir.join(POSES_FILE), meta.entries)?;
        let desc_path = dir.join(DESCRIPTORS_FILE);
        let descriptors = Descriptors::new("map descriptors", values, meta.dim)
            .map_err(|e| bad(&desc_path, e))?;
        let index = match index {
            MapIndex::Exact => Index::Exact(DescriptorIndex::new(descriptors)?),
            MapIndex::Approximate(cfg) => {
                Index::Approximate(ApproximateIndex::new(descriptors, cfg)?)
            }
        };
        Ok(Map {
            dir: dir.to_path_buf(),
            meta,
            poses,
            index,
        })
    }

    /// The map folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Its `map.json`.
    pub fn meta(&self) -> &MapMeta {
        &self.meta
    }

    /// The readings, in descriptor order.
    pub fn poses(&self) -> &[MapPose] {
        &self.poses
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Always false: a map holds at least one entry.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The sensor of its scans.
    pub fn sensor(&self) -> Sensor {
        self.meta.model.sensor
    }

    /// Errors unless `localizer` is the run the map was built with (same weights and
    /// input settings), naming both runs.
    pub fn check_localizer(&self, localizer: &Localizer) -> Result<()> {
        self.check_fingerprint(&localizer.info().fingerprint, Some(&localizer.info().run))
    }

    fn check_fingerprint(&self, fp: &str, run: Option<&Path>) -> Result<()> {
        if fp == self.meta.model.fingerprint {
            return Ok(());
        }
        let other = run.map_or_else(
            || format!("another model (fingerprint {fp})"),
            |r| format!("run {} (fingerprint {fp})", r.display()),
        );
        Err(bad(
            &self.dir.join(META_FILE),
            format!(
                "the map was built with {} of run {} (fingerprint {}), not with {other}: \
                 query it with its own run, or build a map with this one",
                self.meta.model.method,
                self.meta.model.run.display(),
                self.meta.model.fingerprint
            ),
        ))
    }

    /// The `k` nearest map entries of a descriptor, nearest first.
    pub fn nearest(&self, descriptor: &Descriptor, k: usize) -> Result<Vec<Match>> {
        let mut all = self.nearest_batch(std::slice::from_ref(descriptor), k)?;
        Ok(all.pop().unwrap_or_default())
    }

    /// [`Map::nearest`] of many descriptors at once (one search, in parallel).
    pub fn nearest_batch(&self, descriptors: &[Descriptor], k: usize) -> Result<Vec<Vec<Match>>> {
        let Some(first) = descriptors.first() else {
            return Ok(Vec::new());
        };
        for d in descriptors {
            self.check_fingerprint(d.fingerprint(), None)?;
        }
        let dim = first.values().len();
        let mut flat = Vec::with_capacity(descriptors.len() * dim);
        for d in descriptors {
            flat.extend_from_slice(d.values());
        }
        let queries = Descriptors::new("query descriptors", flat, dim)?;
        let hits: Vec<Vec<(usize, f32)>> = match &self.index {
            Index::Exact(index) => {
                let nb = index.search(&queries, k)?;
                (0..nb.num_queries())
                    .map(|q| {
                        nb.indices(q)
                            .iter()
                            .copied()
                            .zip(nb.distances(q).iter().copied())
                            .collect()
                    })
                    .collect()
            }
            Index::Approximate(index) => index
                .search(&queries, k)?
                .into_iter()
                .map(|h| h.into_iter().map(|h| (h.index, h.distance)).collect())
                .collect(),
        };
        Ok(hits
            .into_iter()
            .map(|h| {
                h.into_iter()
                    .enumerate()
                    .map(|(r, (index, distance))| Match {
                        rank: r + 1,
                        index,
                        pose: self.poses[index],
                        distance,
                    })
                    .collect()
            })
            .collect())
    }

    /// The map positions in a geographic index (for distances to the map).
    pub fn position_index(&self) -> Result<PositionIndex> {
        let positions: Vec<Position> = self.poses.iter().map(|p| [p.x, p.y]).collect();
        Ok(PositionIndex::new("map positions", &positions)?)
    }
}

fn poses_csv(poses: &[MapPose]) -> String {
    let mut s = String::with_capacity(poses.len() * 40 + 16);
    s.push_str(POSES_HEADER);
    s.push('\n');
    for p in poses {
        let _ = writeln!(s, "{},{},{}", p.timestamp, p.x, p.y);
    }
    s
}

fn read_descriptors(path: &Path, meta: &MapMeta) -> Result<Vec<f32>> {
    let file = std::fs::File::open(path).map_err(|e| ExperimentError::io(path, e))?;
    let array: ndarray::Array2<f32> =
        ndarray_npy::ReadNpyExt::read_npy(std::io::BufReader::new(file)).map_err(|e| {
            bad(
                path,
                format!("not a 2-d float32 .npy array of descriptors ({e})"),
            )
        })?;
    let (rows, dim) = array.dim();
    if (rows, dim) != (meta.entries, meta.dim) {
        return Err(bad(
            path,
            format!(
                "shape ({rows}, {dim}), map.json says ({}, {}) ({} descriptors of {})",
                meta.entries, meta.dim, meta.dim, meta.model.method
            ),
        ));
    }
    Ok(if array.is_standard_layout() {
        array.into_raw_vec_and_offset().0
    } else {
        array.iter().copied().collect()
    })
}

fn read_poses(path: &Path, entries: usize) -> Result<Vec<MapPose>> {
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.trim() == POSES_HEADER => {}
        other => {
            return Err(bad(
                path,
                format!(
                    "line 1: header {:?}, expected {POSES_HEADER:?}",
                    other.unwrap_or("")
                ),
            ))
        }
    }
    let mut poses = Vec::with_capacity(entries);
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        if line.trim().is_empty() {
            return Err(bad(path, format!("line {n}: blank line")));
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let parsed = match f.as_slice() {
            [t, x, y] => t
                .parse::<i64>()
                .ok()
                .zip(x.parse::<f64>().ok())
                .zip(y.parse::<f64>().ok())
                .filter(|((_, x), y)| x.is_finite() && y.is_finite()),
            _ => None,
        };
        let ((timestamp, x), y) = parsed.ok_or_else(|| {
            bad(
                path,
                format!("line {n}: {line:?} is not `integer timestamp,finite x,finite y`"),
            )
        })?;
        poses.push(MapPose { timestamp, x, y });
    }
    if poses.len() != entries {
        return Err(bad(
            path,
            format!(
                "{} poses, map.json and descriptors.npy hold {entries} entries",
                poses.len()
            ),
        ));
    }
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_round_trip_and_bad_lines_name_the_file_and_line() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join(POSES_FILE);
        let poses = vec![
            MapPose {
                timestamp: 1_567_410_201_812_840_928,
                x: 353_000.125,
                y: 4_026_000.5,
            },
            MapPose {
                timestamp: 2,
                x: -1.0,
                y: 0.1,
            },
        ];
        std::fs::write(&path, poses_csv(&poses)).unwrap();
        assert_eq!(read_poses(&path, 2).unwrap(), poses);
        let e = read_poses(&path, 3).unwrap_err().to_string();
        assert!(e.contains("poses.csv") && e.contains("2 poses"), "{e}");
        std::fs::write(&path, "timestamp,x,y\n1,2,3\n4,nan,6\n").unwrap();
        let e = read_poses(&path, 2).unwrap_err().to_string();
        assert!(e.contains("poses.csv") && e.contains("line 3"), "{e}");
        std::fs::write(&path, "t,x,y\n").unwrap();
        let e = read_poses(&path, 0).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
    }
}
