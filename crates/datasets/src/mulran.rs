//! MulRan sequence reader (both layouts).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::png_header::{check_radar_png, RadarImageLayout};
use crate::poses::{read_mulran_poses, Pose};
use crate::reading::{check_lidar_sizes, list_stamped_files, ScanFile, Sensor};
use crate::selection::{select_readings, Selection, SelectionConfig};
use crate::time::TimestampNs;

/// Folder layout of a MulRan sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MulranLayout {
    /// RadarLoc's layout: `<Seq>/polar/`, `<Seq>/Ouster/`, `<Seq>/global_pose.csv`.
    RadarLoc,
    /// The official file player's layout: `<Seq>/sensor_data/radar/polar/`,
    /// `<Seq>/sensor_data/Ouster/`, `<Seq>/global_pose.csv`.
    SensorData,
}

/// Which radar images a MulRan sequence is read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MulranRadarFolder {
    /// Raw polar images (3360 × 400), `polar/`.
    #[default]
    Polar,
    /// `polar_oxford_form/` images (400 × 3371, with per-azimuth metadata).
    PolarOxfordForm,
}

/// Options of the MulRan reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MulranConfig {
    /// Radar folder to read (default: raw `polar/`).
    pub radar_folder: MulranRadarFolder,
}

/// One MulRan sequence folder (e.g. `<root>/Sejong01`).
#[derive(Debug, Clone)]
pub struct MulranSequence {
    dir: PathBuf,
    layout: MulranLayout,
    config: MulranConfig,
}

impl MulranSequence {
    /// Opens a sequence with the default options (raw `polar/` radar images).
    pub fn open(dir: &Path) -> Result<Self> {
        Self::open_with(dir, MulranConfig::default())
    }

    /// Opens a sequence, detecting the layout: `polar/`, `polar_oxford_form/` or `Ouster/`
    /// beside `global_pose.csv` → RadarLoc layout; else `sensor_data/` → official layout.
    pub fn open_with(dir: &Path, config: MulranConfig) -> Result<Self> {
        if !dir.is_dir() {
            return Err(DatasetError::MissingDir {
                path: dir.to_path_buf(),
                what: "MulRan sequence",
            });
        }
        let flat = ["polar", "polar_oxford_form", "Ouster"]
            .iter()
            .any(|d| dir.join(d).is_dir());
        let layout = if flat {
            MulranLayout::RadarLoc
        } else if dir.join("sensor_data").is_dir() {
            MulranLayout::SensorData
        } else {
            return Err(DatasetError::NotASequence {
                path: dir.to_path_buf(),
                dataset: "MulRan",
                reason: "no polar/, polar_oxford_form/, Ouster/ or sensor_data/ folder".into(),
            });
        };
        Ok(MulranSequence {
            dir: dir.to_path_buf(),
            layout,
            config,
        })
    }

    /// The sequence folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Folder name (e.g. `Sejong01`).
    pub fn name(&self) -> String {
        dir_name(&self.dir)
    }

    /// Detected layout.
    pub fn layout(&self) -> MulranLayout {
        self.layout
    }

    /// Path of `global_pose.csv`.
    pub fn pose_path(&self) -> PathBuf {
        self.dir.join("global_pose.csv")
    }

    /// Folder of the configured radar images.
    pub fn radar_dir(&self) -> PathBuf {
        let folder = match self.config.radar_folder {
            MulranRadarFolder::Polar => "polar",
            MulranRadarFolder::PolarOxfordForm => "polar_oxford_form",
        };
        match self.layout {
            MulranLayout::RadarLoc => self.dir.join(folder),
            MulranLayout::SensorData => self.dir.join("sensor_data").join("radar").join(folder),
        }
    }

    /// Folder of the Ouster scans.
    pub fn lidar_dir(&self) -> PathBuf {
        match self.layout {
            MulranLayout::RadarLoc => self.dir.join("Ouster"),
            MulranLayout::SensorData => self.dir.join("sensor_data").join("Ouster"),
        }
    }

    /// Whether the sequence has files of `sensor` (its folder exists).
    pub fn has(&self, sensor: Sensor) -> bool {
        match sensor {
            Sensor::Radar => self.radar_dir().is_dir(),
            Sensor::Lidar => self.lidar_dir().is_dir(),
        }
    }

    /// Image layout of the configured radar folder.
    pub fn radar_layout(&self) -> RadarImageLayout {
        match self.config.radar_folder {
            MulranRadarFolder::Polar => RadarImageLayout::MulranPolar,
            MulranRadarFolder::PolarOxfordForm => RadarImageLayout::MulranOxfordForm,
        }
    }

    /// Ground-truth poses from `global_pose.csv`.
    pub fn poses(&self) -> Result<Vec<Pose<TimestampNs>>> {
        read_mulran_poses(&self.pose_path())
    }

    /// Radar scans sorted by time; every PNG header is checked (8-bit gray, layout size).
    pub fn radar_scans(&self) -> Result<Vec<ScanFile<TimestampNs>>> {
        let layout = self.radar_layout();
        let files = list_stamped_files(&self.radar_dir(), "png", "MulRan radar folder")?;
        for f in &files {
            check_radar_png(&f.path, layout, false)?;
        }
        Ok(files)
    }

    /// Ouster scans sorted by time; sizes are checked (multiple of 16 bytes; 0 = empty).
    pub fn lidar_scans(&self) -> Result<Vec<ScanFile<TimestampNs>>> {
        let files = list_stamped_files(&self.lidar_dir(), "bin", "MulRan Ouster folder")?;
        check_lidar_sizes(&files)?;
        Ok(files)
    }

    /// Scans of `sensor`.
    pub fn scans(&self, sensor: Sensor) -> Result<Vec<ScanFile<TimestampNs>>> {
        match sensor {
            Sensor::Radar => self.radar_scans(),
            Sensor::Lidar => self.lidar_scans(),
        }
    }

    /// Lists the scans of `sensor`, reads the poses and runs [`select_readings`].
    pub fn select(&self, sensor: Sensor, config: &SelectionConfig) -> Result<Selection> {
        let scans = self.scans(sensor)?;
        let poses = self.poses()?;
        select_readings(sensor, &self.dir, &scans, &poses, config)
    }
}

pub(crate) fn dir_name(dir: &Path) -> String {
    dir.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string())
}
