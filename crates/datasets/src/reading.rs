//! Sensor files as listed by the readers, and readings after selection.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::time::{TaggedTimestamp, Timestamp};

/// The two sensors of the datasets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensor {
    /// Navtech radar polar scans (PNG).
    Radar,
    /// LiDAR point clouds (`.bin`).
    Lidar,
}

impl Sensor {
    /// Lower-case name (`radar`, `lidar`).
    pub const fn name(self) -> &'static str {
        match self {
            Sensor::Radar => "radar",
            Sensor::Lidar => "lidar",
        }
    }
}

impl fmt::Display for Sensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Sensor {
    type Err = DatasetError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "radar" => Ok(Sensor::Radar),
            "lidar" => Ok(Sensor::Lidar),
            _ => Err(DatasetError::UnknownName {
                what: "sensor",
                value: s.to_string(),
                expected: "radar, lidar",
            }),
        }
    }
}

/// One sensor file of a sequence, as listed by a reader (before pose matching).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanFile<T> {
    /// Timestamp from the file name (or from `radar.timestamps` for RobotCar).
    pub t: T,
    /// Path of the raw file.
    pub path: PathBuf,
    /// File size in bytes (0 = an empty LiDAR scan, skipped with a warning).
    pub bytes: u64,
    /// Number of azimuth rows in the PNG header, for radar layouts that store azimuths
    /// as rows (RobotCar: 400, or 399 for a scan with a dropped packet).
    pub azimuths: Option<u32>,
}

/// A reading kept by the selection: a sensor file with the position of its pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reading {
    /// Which sensor.
    pub sensor: Sensor,
    /// Timestamp of the file, with its unit.
    pub timestamp: TaggedTimestamp,
    /// Timestamp of the matched pose (same unit).
    pub pose_timestamp: TaggedTimestamp,
    /// First horizontal coordinate of the matched pose (MulRan: UTM x; RobotCar: northing).
    pub x: f64,
    /// Second horizontal coordinate (MulRan: UTM y; RobotCar: easting).
    pub y: f64,
    /// Path of the raw file.
    pub path: PathBuf,
    /// The sequence (traversal) folder the file belongs to.
    pub sequence_dir: PathBuf,
    /// Azimuth rows of the PNG where the reader checked them (RobotCar; 399 = short scan
    /// that the decoder must pad by repeating the last azimuth).
    #[serde(default)]
    pub azimuths: Option<u32>,
}

impl Reading {
    pub(crate) fn from_scan<T: Timestamp>(
        sensor: Sensor,
        scan: &ScanFile<T>,
        pose_t: T,
        x: f64,
        y: f64,
        sequence_dir: &Path,
    ) -> Self {
        Reading {
            sensor,
            timestamp: scan.t.tagged(),
            pose_timestamp: pose_t.tagged(),
            x,
            y,
            path: scan.path.clone(),
            sequence_dir: sequence_dir.to_path_buf(),
            azimuths: scan.azimuths,
        }
    }

    /// `<sequence dir>/<folder>/<file stem>.png`: where preprocessing writes derived
    /// images (`polar_384_128/`, `polar_120_40/`).
    pub fn derived_path(&self, folder: &str) -> PathBuf {
        let stem = self
            .path
            .file_stem()
            .map(|s| s.to_os_string())
            .unwrap_or_default();
        let mut name = stem;
        name.push(".png");
        self.sequence_dir.join(folder).join(name)
    }

    /// Name of the sequence folder (e.g. `Sejong01`).
    pub fn sequence_name(&self) -> String {
        self.sequence_dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    }

    /// Position as `[x, y]`.
    pub fn xy(&self) -> [f64; 2] {
        [self.x, self.y]
    }
}

/// Lists `<dir>/<integer>.<ext>` files sorted by timestamp. Other extensions are ignored;
/// a file with the extension but a non-integer stem is an error.
pub(crate) fn list_stamped_files<T: Timestamp>(
    dir: &Path,
    ext: &str,
    what: &'static str,
) -> Result<Vec<ScanFile<T>>> {
    if !dir.is_dir() {
        return Err(DatasetError::MissingDir {
            path: dir.to_path_buf(),
            what,
        });
    }
    let entries = std::fs::read_dir(dir).map_err(|e| DatasetError::io(dir, e))?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| DatasetError::io(dir, e))?;
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some(ext) {
            continue;
        }
        let t = path
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse::<i64>().ok())
            .ok_or_else(|| DatasetError::BadFileName { path: path.clone() })?;
        let meta = std::fs::metadata(&path).map_err(|e| DatasetError::io(&path, e))?;
        if !meta.is_file() {
            continue;
        }
        files.push(ScanFile {
            t: T::from_raw(t),
            path,
            bytes: meta.len(),
            azimuths: None,
        });
    }
    files.sort_by_key(|f| f.t);
    Ok(files)
}

/// Checks LiDAR file sizes (a whole number of 16-byte points; 0 is allowed = empty scan).
pub(crate) fn check_lidar_sizes<T>(files: &[ScanFile<T>]) -> Result<()> {
    for f in files {
        if f.bytes % crate::lidar::POINT_BYTES != 0 {
            return Err(DatasetError::BinSize {
                path: f.path.clone(),
                len: f.bytes,
                point_bytes: crate::lidar::POINT_BYTES,
            });
        }
    }
    Ok(())
}
