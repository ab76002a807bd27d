//! Oxford Radar RobotCar traversal reader.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::mulran::dir_name;
use crate::png_header::{check_radar_png, RadarImageLayout, AZIMUTHS};
use crate::poses::{read_robotcar_gps, read_robotcar_ins, GpsFix, Pose};
use crate::reading::{check_lidar_sizes, list_stamped_files, ScanFile, Sensor};
use crate::selection::{select_readings, Selection, SelectionConfig};
use crate::text::{dense_lines, fields, int, read_text, OrderCheck};
use crate::time::TimestampUs;

/// What to do with a RobotCar scan that has 399 azimuth rows (a dropped packet).
///
/// The reader only checks and reports the row count ([`ScanFile::azimuths`],
/// [`crate::Reading::azimuths`]); padding the pixels (repeat the last azimuth) is the
/// decoder's job in the `polar` crate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShortScanPolicy {
    /// Accept the scan with a warning; the decoder repeats the last azimuth.
    #[default]
    Pad,
    /// Reject the scan with [`DatasetError::ShortScan`].
    Reject,
}

/// Which file gives the RobotCar poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotCarPoseSource {
    /// `gps/ins.csv` (the INS solution, as in the paper).
    #[default]
    Ins,
    /// `gps/gps.csv` (raw GPS fixes; for traversals without `ins.csv`).
    Gps,
}

/// Options of the RobotCar reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotCarConfig {
    /// Handling of 399-azimuth scans.
    pub short_scan: ShortScanPolicy,
    /// Pose file.
    pub pose_source: RobotCarPoseSource,
}

/// One line of `radar.timestamps`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RadarTimestamp {
    /// Timestamp (µs) = the PNG's file name.
    pub t: TimestampUs,
    /// Chunk number of the dataset download.
    pub chunk: i64,
}

/// One RobotCar traversal folder (e.g. `<root>/2019-01-15-13-06-37-radar-oxford-10k`).
#[derive(Debug, Clone)]
pub struct RobotCarTraversal {
    dir: PathBuf,
    config: RobotCarConfig,
}

impl RobotCarTraversal {
    /// Opens a traversal with the default options.
    pub fn open(dir: &Path) -> Result<Self> {
        Self::open_with(dir, RobotCarConfig::default())
    }

    /// Opens a traversal: the folder must hold `radar.timestamps`, `radar/` or
    /// `velodyne_left/`.
    pub fn open_with(dir: &Path, config: RobotCarConfig) -> Result<Self> {
        if !dir.is_dir() {
            return Err(DatasetError::MissingDir {
                path: dir.to_path_buf(),
                what: "RobotCar traversal",
            });
        }
        let looks_like = dir.join("radar.timestamps").is_file()
            || dir.join("radar").is_dir()
            || dir.join("velodyne_left").is_dir();
        if !looks_like {
            return Err(DatasetError::NotASequence {
                path: dir.to_path_buf(),
                dataset: "RobotCar",
                reason: "no radar.timestamps, radar/ or velodyne_left/".into(),
            });
        }
        Ok(RobotCarTraversal {
            dir: dir.to_path_buf(),
            config,
        })
    }

    /// The traversal folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Folder name.
    pub fn name(&self) -> String {
        dir_name(&self.dir)
    }

    /// Path of `radar.timestamps`.
    pub fn radar_timestamps_path(&self) -> PathBuf {
        self.dir.join("radar.timestamps")
    }

    /// Folder of the radar PNGs.
    pub fn radar_dir(&self) -> PathBuf {
        self.dir.join("radar")
    }

    /// Folder of the planar LiDAR `.bin` files.
    pub fn lidar_dir(&self) -> PathBuf {
        self.dir.join("velodyne_left")
    }

    /// Path of `gps/ins.csv`.
    pub fn ins_path(&self) -> PathBuf {
        self.dir.join("gps").join("ins.csv")
    }

    /// Path of `gps/gps.csv`.
    pub fn gps_path(&self) -> PathBuf {
        self.dir.join("gps").join("gps.csv")
    }

    /// Whether the traversal has files of `sensor`.
    pub fn has(&self, sensor: Sensor) -> bool {
        match sensor {
            Sensor::Radar => self.radar_timestamps_path().is_file() || self.radar_dir().is_dir(),
            Sensor::Lidar => self.lidar_dir().is_dir(),
        }
    }

    /// Parses `radar.timestamps` ([`parse_radar_timestamps`]).
    pub fn radar_timestamps(&self) -> Result<Vec<RadarTimestamp>> {
        let path = self.radar_timestamps_path();
        let text = read_text(&path, "RobotCar radar.timestamps")?;
        parse_radar_timestamps(&text, &path)
    }

    /// Radar scans in `radar.timestamps` order. Each `radar/<t>.png` must exist and be an
    /// 8-bit gray 400 × 3779 PNG; 399 rows are accepted with a warning or rejected,
    /// per [`RobotCarConfig::short_scan`]. The row count is in [`ScanFile::azimuths`].
    pub fn radar_scans(&self) -> Result<Vec<ScanFile<TimestampUs>>> {
        let radar_dir = self.radar_dir();
        if !radar_dir.is_dir() {
            return Err(DatasetError::MissingDir {
                path: radar_dir,
                what: "RobotCar radar folder",
            });
        }
        let stamps = self.radar_timestamps()?;
        let mut scans = Vec::with_capacity(stamps.len());
        for s in stamps {
            let path = radar_dir.join(format!("{}.png", s.t.0));
            let info = check_radar_png(&path, RadarImageLayout::RobotCar, true)?;
            if info.rows < AZIMUTHS {
                match self.config.short_scan {
                    ShortScanPolicy::Reject => {
                        return Err(DatasetError::ShortScan {
                            path,
                            rows: info.rows,
                        })
                    }
                    ShortScanPolicy::Pad => log::warn!(
                        "{}: {} azimuths instead of {AZIMUTHS}; the last azimuth will be repeated",
                        path.display(),
                        info.rows
                    ),
                }
            }
            let bytes = std::fs::metadata(&path)
                .map_err(|e| DatasetError::io(&path, e))?
                .len();
            scans.push(ScanFile {
                t: s.t,
                path,
                bytes,
                azimuths: Some(info.rows),
            });
        }
        Ok(scans)
    }

    /// Planar LiDAR scans of `velodyne_left/` sorted by time (sizes checked).
    pub fn lidar_scans(&self) -> Result<Vec<ScanFile<TimestampUs>>> {
        let files = list_stamped_files(&self.lidar_dir(), "bin", "RobotCar velodyne_left folder")?;
        check_lidar_sizes(&files)?;
        Ok(files)
    }

    /// Scans of `sensor`.
    pub fn scans(&self, sensor: Sensor) -> Result<Vec<ScanFile<TimestampUs>>> {
        match sensor {
            Sensor::Radar => self.radar_scans(),
            Sensor::Lidar => self.lidar_scans(),
        }
    }

    /// INS poses from `gps/ins.csv`.
    pub fn ins_poses(&self) -> Result<Vec<Pose<TimestampUs>>> {
        read_robotcar_ins(&self.ins_path())
    }

    /// GPS fixes from `gps/gps.csv`.
    pub fn gps_fixes(&self) -> Result<Vec<GpsFix>> {
        read_robotcar_gps(&self.gps_path())
    }

    /// Poses from the configured source.
    pub fn poses(&self) -> Result<Vec<Pose<TimestampUs>>> {
        match self.config.pose_source {
            RobotCarPoseSource::Ins => self.ins_poses(),
            RobotCarPoseSource::Gps => Ok(self.gps_fixes()?.iter().map(GpsFix::to_pose).collect()),
        }
    }

    /// Lists the scans of `sensor`, reads the poses and runs [`select_readings`].
    pub fn select(&self, sensor: Sensor, config: &SelectionConfig) -> Result<Selection> {
        let scans = self.scans(sensor)?;
        let poses = self.poses()?;
        select_readings(sensor, &self.dir, &scans, &poses, config)
    }
}

/// Parses the text of a `radar.timestamps` file; `path` is only used in messages.
///
/// One `<t_us> <chunk>` line per scan, timestamps strictly increasing. A blank line
/// between data lines is an error ([`DatasetError::BlankLine`]): it would silently drop a
/// scan. Blank lines at the end of the file are ignored.
pub fn parse_radar_timestamps(text: &str, path: &Path) -> Result<Vec<RadarTimestamp>> {
    let mut order = OrderCheck::new(true);
    let mut out = Vec::new();
    for line in dense_lines(text, path) {
        let (lineno, line) = line?;
        let f = fields(line, None, 2, path, lineno)?;
        let t = int(f[0], "timestamp", path, lineno)?;
        order.check(t, path, lineno)?;
        let chunk = int(f[1], "chunk", path, lineno)?;
        out.push(RadarTimestamp {
            t: TimestampUs(t),
            chunk,
        });
    }
    if out.is_empty() {
        return Err(DatasetError::NoData {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}
