//! Dataset-level API: dataset kinds, sequence discovery, the paper's map/query pairs and
//! a sequence type covering both datasets.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::lidar::PointCloudConfig;
use crate::mulran::{MulranConfig, MulranSequence};
use crate::reading::Sensor;
use crate::robotcar::{RobotCarConfig, RobotCarTraversal};
use crate::selection::{Selection, SelectionConfig};
use crate::split::TestRegions;
use crate::time::TimeUnit;

/// The supported datasets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetKind {
    /// MulRan (Navtech CIR204-H radar, Ouster OS1-64 LiDAR; timestamps in ns).
    Mulran,
    /// Oxford Radar RobotCar (Navtech CTS350-X radar, Velodyne HDL-32E; timestamps in µs).
    #[serde(rename = "robotcar")]
    RobotCar,
}

impl DatasetKind {
    /// Lower-case name (`mulran`, `robotcar`).
    pub const fn name(self) -> &'static str {
        match self {
            DatasetKind::Mulran => "mulran",
            DatasetKind::RobotCar => "robotcar",
        }
    }

    /// Unit of the dataset's timestamps.
    pub const fn time_unit(self) -> TimeUnit {
        match self {
            DatasetKind::Mulran => TimeUnit::Nanoseconds,
            DatasetKind::RobotCar => TimeUnit::Microseconds,
        }
    }
}

impl fmt::Display for DatasetKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for DatasetKind {
    type Err = DatasetError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "mulran" => Ok(DatasetKind::Mulran),
            "robotcar" => Ok(DatasetKind::RobotCar),
            _ => Err(DatasetError::UnknownName {
                what: "dataset",
                value: s.to_string(),
                expected: "mulran, robotcar",
            }),
        }
    }
}

/// A map/query pair of traversals evaluated in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct MapQueryPair {
    /// Name of the evaluation set (`sejong`, `kaist`, `riverside`, `robotcar`).
    pub name: &'static str,
    /// Map (database) sequence folder name.
    pub map: &'static str,
    /// Query sequence folder name.
    pub query: &'static str,
}

const MULRAN_PAIRS: [MapQueryPair; 3] = [
    MapQueryPair {
        name: "sejong",
        map: "Sejong01",
        query: "Sejong02",
    },
    MapQueryPair {
        name: "kaist",
        map: "KAIST01",
        query: "KAIST02",
    },
    MapQueryPair {
        name: "riverside",
        map: "Riverside01",
        query: "Riverside02",
    },
];

const ROBOTCAR_PAIRS: [MapQueryPair; 1] = [MapQueryPair {
    name: "robotcar",
    map: "2019-01-15-13-06-37-radar-oxford-10k",
    query: "2019-01-18-14-14-42-radar-oxford-10k",
}];

/// The paper's map/query pairs of a dataset (map = first traversal, query = second).
pub fn paper_pairs(kind: DatasetKind) -> &'static [MapQueryPair] {
    match kind {
        DatasetKind::Mulran => &MULRAN_PAIRS,
        DatasetKind::RobotCar => &ROBOTCAR_PAIRS,
    }
}

/// The published test regions of a sequence, where the paper defines them: Sejong
/// sequences (name starting with `Sejong`) and every RobotCar traversal. `None`
/// otherwise: such sequences take their regions from a config.
pub fn published_test_regions(kind: DatasetKind, sequence_name: &str) -> Option<TestRegions> {
    match kind {
        DatasetKind::RobotCar => Some(TestRegions::robotcar()),
        DatasetKind::Mulran if sequence_name.starts_with("Sejong") => Some(TestRegions::sejong()),
        DatasetKind::Mulran => None,
    }
}

/// Reader options of both datasets plus the selection parameters.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatasetConfig {
    /// MulRan reader options.
    pub mulran: MulranConfig,
    /// RobotCar reader options.
    pub robotcar: RobotCarConfig,
    /// Reading selection.
    pub selection: SelectionConfig,
    /// Plausibility limits of the LiDAR point clouds.
    pub lidar: PointCloudConfig,
}

/// Sequence folders of `kind` directly under `root`, sorted by name. A MulRan sequence
/// is a folder with `global_pose.csv`, `polar/`, `polar_oxford_form/`, `Ouster/` or
/// `sensor_data/`; a RobotCar traversal one with `radar.timestamps`, `radar/` or
/// `velodyne_left/`. Errors when `root` is missing or holds no sequence.
pub fn list_sequences(root: &Path, kind: DatasetKind) -> Result<Vec<PathBuf>> {
    if !root.is_dir() {
        return Err(DatasetError::MissingDir {
            path: root.to_path_buf(),
            what: "data root",
        });
    }
    let markers: &[&str] = match kind {
        DatasetKind::Mulran => &[
            "global_pose.csv",
            "polar",
            "polar_oxford_form",
            "Ouster",
            "sensor_data",
        ],
        DatasetKind::RobotCar => &["radar.timestamps", "radar", "velodyne_left"],
    };
    let entries = std::fs::read_dir(root).map_err(|e| DatasetError::io(root, e))?;
    let mut out = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| DatasetError::io(root, e))?.path();
        if path.is_dir() && markers.iter().any(|m| path.join(m).exists()) {
            out.push(path);
        }
    }
    if out.is_empty() {
        return Err(DatasetError::NoSequences {
            root: root.to_path_buf(),
            dataset: kind.name(),
        });
    }
    out.sort();
    Ok(out)
}

/// A sequence of either dataset.
#[derive(Debug, Clone)]
pub enum Sequence {
    /// A MulRan sequence.
    Mulran(MulranSequence),
    /// A RobotCar traversal.
    RobotCar(RobotCarTraversal),
}

impl Sequence {
    /// Opens `dir` as a sequence of `kind`.
    pub fn open(kind: DatasetKind, dir: &Path, config: &DatasetConfig) -> Result<Self> {
        Ok(match kind {
            DatasetKind::Mulran => Sequence::Mulran(MulranSequence::open_with(dir, config.mulran)?),
            DatasetKind::RobotCar => {
                Sequence::RobotCar(RobotCarTraversal::open_with(dir, config.robotcar)?)
            }
        })
    }

    /// Dataset of the sequence.
    pub fn kind(&self) -> DatasetKind {
        match self {
            Sequence::Mulran(_) => DatasetKind::Mulran,
            Sequence::RobotCar(_) => DatasetKind::RobotCar,
        }
    }

    /// Folder name.
    pub fn name(&self) -> String {
        match self {
            Sequence::Mulran(s) => s.name(),
            Sequence::RobotCar(s) => s.name(),
        }
    }

    /// Folder.
    pub fn dir(&self) -> &Path {
        match self {
            Sequence::Mulran(s) => s.dir(),
            Sequence::RobotCar(s) => s.dir(),
        }
    }

    /// Whether the sequence has files of `sensor`.
    pub fn has(&self, sensor: Sensor) -> bool {
        match self {
            Sequence::Mulran(s) => s.has(sensor),
            Sequence::RobotCar(s) => s.has(sensor),
        }
    }

    /// Sensors present, radar first.
    pub fn sensors(&self) -> Vec<Sensor> {
        [Sensor::Radar, Sensor::Lidar]
            .into_iter()
            .filter(|s| self.has(*s))
            .collect()
    }

    /// Runs the reading selection for `sensor`.
    pub fn select(&self, sensor: Sensor, config: &SelectionConfig) -> Result<Selection> {
        match self {
            Sequence::Mulran(s) => s.select(sensor, config),
            Sequence::RobotCar(s) => s.select(sensor, config),
        }
    }
}
