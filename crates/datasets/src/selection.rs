//! Reading selection: pose matching, empty-scan skipping, displacement filtering.

use std::path::Path;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::poses::{nearest_pose, Pose};
use crate::reading::{Reading, ScanFile, Sensor};
use crate::time::Timestamp;

/// Parameters of the reading selection (paper protocol in `Default`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SelectionConfig {
    /// A reading whose nearest pose is more than this far in time is dropped (s).
    pub max_pose_time_diff_s: f64,
    /// A reading at most this far (xy, m) from the previous matched reading is dropped.
    pub min_displacement_m: f64,
}

impl Default for SelectionConfig {
    fn default() -> Self {
        SelectionConfig {
            max_pose_time_diff_s: 1.0,
            min_displacement_m: 0.1,
        }
    }
}

impl SelectionConfig {
    /// Checks the values are finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("max_pose_time_diff_s", self.max_pose_time_diff_s),
            ("min_displacement_m", self.min_displacement_m),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(DatasetError::InvalidConfig {
                    field,
                    reason: format!("must be a finite non-negative number, got {v}"),
                });
            }
        }
        Ok(())
    }
}

/// How many files each selection step removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SelectionCounts {
    /// Sensor files listed.
    pub files: usize,
    /// Dropped: no pose within `max_pose_time_diff_s`.
    pub rejected_time: usize,
    /// Dropped: empty LiDAR scan.
    pub empty: usize,
    /// Dropped: within `min_displacement_m` of the previous matched reading.
    pub dropped_displacement: usize,
    /// Kept.
    pub kept: usize,
}

/// Result of [`select_readings`].
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    /// Kept readings in time order.
    pub kept: Vec<Reading>,
    /// Step counts (`files = rejected_time + empty + dropped_displacement + kept`).
    pub counts: SelectionCounts,
}

/// Selects readings, exactly in this order:
/// 1. match each file to the nearest pose by timestamp (tie → the earlier pose) and drop
///    it when |Δt| > `max_pose_time_diff_s`;
/// 2. skip empty LiDAR scans (0 bytes) with a warning;
/// 3. walk the list left by 1–2 and drop reading i when its xy distance to reading i−1
///    *of that list* (not the last kept one) is ≤ `min_displacement_m`; the first is kept.
///
/// `files` may come in any order (they are sorted by time); `poses` must be sorted.
pub fn select_readings<T: Timestamp>(
    sensor: Sensor,
    sequence_dir: &Path,
    files: &[ScanFile<T>],
    poses: &[Pose<T>],
    config: &SelectionConfig,
) -> Result<Selection> {
    config.validate()?;
    if let Some(w) = poses.windows(2).find(|w| w[1].t < w[0].t) {
        return Err(DatasetError::InvalidInput(format!(
            "poses of {} are not sorted by time ({:?} before {:?})",
            sequence_dir.display(),
            w[0].t,
            w[1].t
        )));
    }
    let max_dt = Duration::from_secs_f64(config.max_pose_time_diff_s);
    let mut sorted: Vec<&ScanFile<T>> = files.iter().collect();
    sorted.sort_by_key(|f| f.t);

    let mut counts = SelectionCounts {
        files: files.len(),
        ..SelectionCounts::default()
    };
    let mut matched: Vec<Reading> = Vec::with_capacity(files.len());
    for file in sorted {
        let pose = match nearest_pose(poses, file.t) {
            Some((i, dt)) if dt <= max_dt => poses.get(i),
            _ => None,
        };
        let Some(pose) = pose else {
            counts.rejected_time += 1;
            continue;
        };
        if sensor == Sensor::Lidar && file.bytes == 0 {
            log::warn!("skipping empty LiDAR scan {}", file.path.display());
            counts.empty += 1;
            continue;
        }
        matched.push(Reading::from_scan(
            sensor,
            file,
            pose.t,
            pose.x,
            pose.y,
            sequence_dir,
        ));
    }

    let mut kept = Vec::with_capacity(matched.len());
    let mut previous: Option<[f64; 2]> = None;
    for reading in matched {
        let xy = reading.xy();
        let too_close = previous
            .is_some_and(|p| (xy[0] - p[0]).hypot(xy[1] - p[1]) <= config.min_displacement_m);
        previous = Some(xy);
        if too_close {
            counts.dropped_displacement += 1;
        } else {
            kept.push(reading);
        }
    }
    counts.kept = kept.len();
    Ok(Selection { kept, counts })
}
