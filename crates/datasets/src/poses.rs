//! Ground-truth poses: MulRan `global_pose.csv`, RobotCar `gps/ins.csv` and `gps/gps.csv`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::text::{fields, finite, int, numbered_lines, read_text, OrderCheck};
use crate::time::{Timestamp, TimestampNs, TimestampUs};

/// One ground-truth pose. Positions are f64 metres (UTM coordinates do not fit in f32).
///
/// MulRan: `x`, `y`, `z` = UTM easting-like `tx`, `ty`, `tz` of `global_pose.csv` and
/// `matrix` the full 3×4 `[R|t]`; `yaw = atan2(r21, r11)`.
/// RobotCar: `x` = northing, `y` = easting (the order of the published test regions),
/// `z` = −down; `yaw` from `ins.csv`, `None` for `gps.csv` fixes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose<T> {
    /// Timestamp of the pose.
    pub t: T,
    /// First horizontal coordinate (m).
    pub x: f64,
    /// Second horizontal coordinate (m).
    pub y: f64,
    /// Height (m).
    pub z: f64,
    /// Heading (rad) where the source has it.
    pub yaw: Option<f64>,
    /// Row-major 3×4 `[R|t]` where the source has it (MulRan).
    pub matrix: Option<[[f64; 4]; 3]>,
}

const MULRAN_FIELDS: [&str; 13] = [
    "t_ns", "r11", "r12", "r13", "tx", "r21", "r22", "r23", "ty", "r31", "r32", "r33", "tz",
];

/// Reads a MulRan `global_pose.csv`: no header, 13 fields per line
/// (`t_ns, r11, r12, r13, tx, r21, r22, r23, ty, r31, r32, r33, tz`), timestamps in
/// non-decreasing order.
pub fn read_mulran_poses(path: &Path) -> Result<Vec<Pose<TimestampNs>>> {
    let text = read_text(path, "MulRan poses (global_pose.csv)")?;
    parse_mulran_poses(&text, path)
}

/// [`read_mulran_poses`] on the file's text held in memory; `path` is only used in messages.
pub fn parse_mulran_poses(text: &str, path: &Path) -> Result<Vec<Pose<TimestampNs>>> {
    let mut order = OrderCheck::new(false);
    let mut poses = Vec::new();
    for (lineno, line) in numbered_lines(text) {
        let f = fields(line, Some(','), 13, path, lineno)?;
        let t = int(f[0], MULRAN_FIELDS[0], path, lineno)?;
        order.check(t, path, lineno)?;
        let mut v = [0.0f64; 12];
        for (k, slot) in v.iter_mut().enumerate() {
            *slot = finite(f[k + 1], MULRAN_FIELDS[k + 1], path, lineno)?;
        }
        let matrix = [
            [v[0], v[1], v[2], v[3]],
            [v[4], v[5], v[6], v[7]],
            [v[8], v[9], v[10], v[11]],
        ];
        poses.push(Pose {
            t: TimestampNs(t),
            x: v[3],
            y: v[7],
            z: v[11],
            yaw: Some(v[4].atan2(v[0])),
            matrix: Some(matrix),
        });
    }
    if poses.is_empty() {
        return Err(DatasetError::NoData {
            path: path.to_path_buf(),
        });
    }
    Ok(poses)
}

/// The exact header of RobotCar `gps/ins.csv`.
pub const INS_HEADER: &str = "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,velocity_north,velocity_east,velocity_down,roll,pitch,yaw";

/// The header of RobotCar `gps/gps.csv`.
pub const GPS_HEADER: &str = "timestamp,num_satellites,latitude,longitude,altitude,latitude_sigma,longitude_sigma,altitude_sigma,northing,easting,down,utm_zone";

/// Reads RobotCar `gps/ins.csv` (header [`INS_HEADER`], timestamps in µs, non-decreasing).
/// Position = (northing, easting).
pub fn read_robotcar_ins(path: &Path) -> Result<Vec<Pose<TimestampUs>>> {
    let text = read_text(path, "RobotCar INS poses (gps/ins.csv)")?;
    parse_robotcar_ins(&text, path)
}

/// [`read_robotcar_ins`] on the file's text held in memory; `path` is only used in messages.
pub fn parse_robotcar_ins(text: &str, path: &Path) -> Result<Vec<Pose<TimestampUs>>> {
    let mut lines = numbered_lines(text);
    check_header(lines.next(), INS_HEADER, path)?;
    let mut order = OrderCheck::new(false);
    let mut poses = Vec::new();
    for (lineno, line) in lines {
        let f = fields(line, Some(','), 15, path, lineno)?;
        let t = int(f[0], "timestamp", path, lineno)?;
        order.check(t, path, lineno)?;
        poses.push(Pose {
            t: TimestampUs(t),
            x: finite(f[5], "northing", path, lineno)?,
            y: finite(f[6], "easting", path, lineno)?,
            z: -finite(f[7], "down", path, lineno)?,
            yaw: Some(finite(f[14], "yaw", path, lineno)?),
            matrix: None,
        });
    }
    if poses.is_empty() {
        return Err(DatasetError::NoData {
            path: path.to_path_buf(),
        });
    }
    Ok(poses)
}

/// One row of RobotCar `gps/gps.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GpsFix {
    /// Timestamp (µs; the file zero-pads it to 19 characters).
    pub t: TimestampUs,
    /// Number of satellites.
    pub num_satellites: i64,
    /// Latitude (degrees).
    pub latitude: f64,
    /// Longitude (degrees).
    pub longitude: f64,
    /// UTM northing (m).
    pub northing: f64,
    /// UTM easting (m).
    pub easting: f64,
    /// Down (m).
    pub down: f64,
}

impl GpsFix {
    /// The fix as a pose (x = northing, y = easting, no heading).
    pub fn to_pose(&self) -> Pose<TimestampUs> {
        Pose {
            t: self.t,
            x: self.northing,
            y: self.easting,
            z: -self.down,
            yaw: None,
            matrix: None,
        }
    }
}

/// Reads RobotCar `gps/gps.csv` (header [`GPS_HEADER`]; 19-character zero-padded µs
/// timestamps such as `0001547131010502681`, parsed as integers).
pub fn read_robotcar_gps(path: &Path) -> Result<Vec<GpsFix>> {
    let text = read_text(path, "RobotCar GPS (gps/gps.csv)")?;
    parse_robotcar_gps(&text, path)
}

/// [`read_robotcar_gps`] on the file's text held in memory; `path` is only used in messages.
pub fn parse_robotcar_gps(text: &str, path: &Path) -> Result<Vec<GpsFix>> {
    let mut lines = numbered_lines(text);
    check_header(lines.next(), GPS_HEADER, path)?;
    let mut order = OrderCheck::new(false);
    let mut fixes = Vec::new();
    for (lineno, line) in lines {
        let f = fields(line, Some(','), 12, path, lineno)?;
        let t = int(f[0], "timestamp", path, lineno)?;
        order.check(t, path, lineno)?;
        fixes.push(GpsFix {
            t: TimestampUs(t),
            num_satellites: int(f[1], "num_satellites", path, lineno)?,
            latitude: finite(f[2], "latitude", path, lineno)?,
            longitude: finite(f[3], "longitude", path, lineno)?,
            northing: finite(f[8], "northing", path, lineno)?,
            easting: finite(f[9], "easting", path, lineno)?,
            down: finite(f[10], "down", path, lineno)?,
        });
    }
    if fixes.is_empty() {
        return Err(DatasetError::NoData {
            path: path.to_path_buf(),
        });
    }
    Ok(fixes)
}

fn check_header(first: Option<(usize, &str)>, expected: &'static str, path: &Path) -> Result<()> {
    match first {
        Some((1, line)) if line == expected => Ok(()),
        Some((_, line)) => Err(DatasetError::BadHeader {
            path: path.to_path_buf(),
            expected,
            found: line.to_string(),
        }),
        None => Err(DatasetError::NoData {
            path: path.to_path_buf(),
        }),
    }
}

/// Index of the pose nearest in time to `t` (ties → the earlier pose), with |Δt|.
/// `poses` must be sorted by time (the readers guarantee it). `None` when empty.
pub fn nearest_pose<T: Timestamp>(poses: &[Pose<T>], t: T) -> Option<(usize, std::time::Duration)> {
    let after = poses.partition_point(|p| p.t < t);
    let next = poses.get(after).map(|p| (after, p.t.abs_diff(t)));
    let prev = after
        .checked_sub(1)
        .and_then(|i| poses.get(i).map(|p| (i, p.t.abs_diff(t))));
    let best = match (prev, next) {
        (Some(p), Some(n)) => Some(if p.1 <= n.1 { p } else { n }),
        (p, n) => p.or(n),
    }?;
    // Among poses with the same timestamp, the earliest one.
    let t_best = poses.get(best.0)?.t;
    let first_equal = poses.partition_point(|p| p.t < t_best);
    Some((first_equal, best.1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: i64, x: f64) -> Pose<TimestampNs> {
        Pose {
            t: TimestampNs(t),
            x,
            y: 0.0,
            z: 0.0,
            yaw: None,
            matrix: None,
        }
    }

    #[test]
    fn nearest_pose_prefers_the_earlier_on_a_tie() {
        let poses = [pose(0, 0.0), pose(10, 1.0), pose(20, 2.0)];
        assert_eq!(nearest_pose(&poses, TimestampNs(15)).map(|p| p.0), Some(1));
        assert_eq!(nearest_pose(&poses, TimestampNs(16)).map(|p| p.0), Some(2));
        assert_eq!(nearest_pose(&poses, TimestampNs(14)).map(|p| p.0), Some(1));
        assert_eq!(nearest_pose(&poses, TimestampNs(-5)).map(|p| p.0), Some(0));
        assert_eq!(
            nearest_pose(&poses, TimestampNs(99)),
            Some((2, std::time::Duration::from_nanos(79)))
        );
        assert_eq!(nearest_pose(&poses, TimestampNs(10)).map(|p| p.0), Some(1));
        assert_eq!(nearest_pose::<TimestampNs>(&[], TimestampNs(1)), None);
    }

    #[test]
    fn nearest_pose_with_duplicate_times_takes_the_first() {
        let poses = [pose(0, 0.0), pose(10, 1.0), pose(10, 2.0), pose(30, 3.0)];
        assert_eq!(nearest_pose(&poses, TimestampNs(12)).map(|p| p.0), Some(1));
    }
}
