//! LiDAR point clouds: MulRan Ouster `.bin` (interleaved) and RobotCar `velodyne_left`
//! `.bin` (planar). Both are little-endian float32, 4 values (x, y, z, intensity) per point.
//!
//! Nothing in such a file says what it holds, so every cloud is checked for plausibility
//! ([`PointCloudConfig`]): a file of another layout read as float32 points (an NCLT
//! `velodyne_sync` `.bin` has 8-byte points of uint16 x, y, z) gives coordinates of
//! 10^30 m and more, which is an error naming the file and the first such point.

use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};

/// Bytes per point (4 × float32).
pub const POINT_BYTES: u64 = 16;

/// Plausibility limits of a point cloud file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointCloudConfig {
    /// Largest |x|, |y| or |z| of a point, metres (the sensors reach about 120 m).
    pub max_abs_coordinate_m: f32,
    /// Largest number of points of one file (a complete scan has about 65 536 for the
    /// Ouster OS1-64, 120 000 for the HDL-64E): a bigger file is an error before it is read.
    pub max_points: u64,
}

impl Default for PointCloudConfig {
    fn default() -> Self {
        PointCloudConfig {
            max_abs_coordinate_m: 1000.0,
            max_points: 1 << 22,
        }
    }
}

impl PointCloudConfig {
    /// Limits positive and finite.
    pub fn validate(&self) -> Result<()> {
        if !(self.max_abs_coordinate_m.is_finite() && self.max_abs_coordinate_m > 0.0) {
            return Err(DatasetError::InvalidConfig {
                field: "max_abs_coordinate_m",
                reason: format!("must be finite and > 0, got {}", self.max_abs_coordinate_m),
            });
        }
        if self.max_points == 0 {
            return Err(DatasetError::InvalidConfig {
                field: "max_points",
                reason: "must be > 0".into(),
            });
        }
        Ok(())
    }

    fn max_bytes(&self) -> u64 {
        self.max_points.saturating_mul(POINT_BYTES)
    }
}

fn read_bin(path: &Path, config: &PointCloudConfig) -> Result<Vec<u8>> {
    let open_err = |e: std::io::Error| match e.kind() {
        std::io::ErrorKind::NotFound => DatasetError::MissingFile {
            path: path.to_path_buf(),
            what: "LiDAR scan",
        },
        _ => DatasetError::io(path, e),
    };
    let file = std::fs::File::open(path).map_err(open_err)?;
    let len = file
        .metadata()
        .map_err(|e| DatasetError::io(path, e))?
        .len();
    check_len(path, len, config)?;
    // Read at most one byte more than the size checked: a file that grows meanwhile (or
    // a device) is caught by the checks on what was actually read.
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(config.max_bytes().saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| DatasetError::io(path, e))?;
    Ok(bytes)
}

fn check_len(path: &Path, len: u64, config: &PointCloudConfig) -> Result<()> {
    config.validate()?;
    if !len.is_multiple_of(POINT_BYTES) {
        return Err(DatasetError::BinSize {
            path: path.to_path_buf(),
            len,
            point_bytes: POINT_BYTES,
        });
    }
    if len == 0 {
        return Err(DatasetError::EmptyPointCloud {
            path: path.to_path_buf(),
        });
    }
    if len > config.max_bytes() {
        return Err(DatasetError::TooManyPoints {
            path: path.to_path_buf(),
            points: len / POINT_BYTES,
            max_points: config.max_points,
        });
    }
    Ok(())
}

fn floats(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Every value finite and every coordinate within the configured range.
fn check_points(path: &Path, points: &[[f32; 4]], config: &PointCloudConfig) -> Result<()> {
    for (index, p) in points.iter().enumerate() {
        if p.iter().any(|v| !v.is_finite()) {
            return Err(DatasetError::NonFinitePoint {
                path: path.to_path_buf(),
                index,
                values: *p,
            });
        }
        if p[..3].iter().any(|v| v.abs() > config.max_abs_coordinate_m) {
            return Err(DatasetError::ImplausiblePoint {
                path: path.to_path_buf(),
                index,
                values: *p,
                max_abs_coordinate_m: config.max_abs_coordinate_m,
            });
        }
    }
    Ok(())
}

/// How the four values of each point are laid out in a file.
#[derive(Clone, Copy)]
enum Layout {
    /// `x0 y0 z0 i0 x1 y1 ...` (MulRan Ouster, KITTI).
    Interleaved,
    /// All x, then all y, z, intensity (RobotCar `velodyne_left`).
    Planar,
}

fn parse(
    bytes: &[u8],
    path: &Path,
    config: &PointCloudConfig,
    layout: Layout,
) -> Result<Vec<[f32; 4]>> {
    check_len(path, bytes.len() as u64, config)?;
    let values = floats(bytes);
    let n = values.len() / 4;
    let points: Vec<[f32; 4]> = match layout {
        Layout::Interleaved => values
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect(),
        Layout::Planar => (0..n)
            .map(|i| {
                [
                    values[i],
                    values[n + i],
                    values[2 * n + i],
                    values[3 * n + i],
                ]
            })
            .collect(),
    };
    check_points(path, &points, config)?;
    Ok(points)
}

/// Reads a MulRan Ouster (or KITTI) `.bin`: interleaved `x0 y0 z0 i0 x1 y1 ...`, with the
/// default [`PointCloudConfig`].
///
/// Errors: missing file, size not a multiple of 16 bytes, empty or too big a file, a
/// non-finite value, a coordinate beyond ±1000 m.
pub fn read_ouster_bin(path: &Path) -> Result<Vec<[f32; 4]>> {
    read_ouster_bin_with(path, &PointCloudConfig::default())
}

/// [`read_ouster_bin`] with the given limits.
pub fn read_ouster_bin_with(path: &Path, config: &PointCloudConfig) -> Result<Vec<[f32; 4]>> {
    parse(&read_bin(path, config)?, path, config, Layout::Interleaved)
}

/// [`read_ouster_bin_with`] on the file's bytes held in memory; `path` is only used in
/// messages.
pub fn parse_ouster_bin(
    bytes: &[u8],
    path: &Path,
    config: &PointCloudConfig,
) -> Result<Vec<[f32; 4]>> {
    parse(bytes, path, config, Layout::Interleaved)
}

/// Reads a RobotCar `velodyne_left` `.bin`: planar, all x, then all y, z, intensity
/// (a (4, N) array), with the default [`PointCloudConfig`].
///
/// Errors: as [`read_ouster_bin`].
pub fn read_velodyne_planar_bin(path: &Path) -> Result<Vec<[f32; 4]>> {
    read_velodyne_planar_bin_with(path, &PointCloudConfig::default())
}

/// [`read_velodyne_planar_bin`] with the given limits.
pub fn read_velodyne_planar_bin_with(
    path: &Path,
    config: &PointCloudConfig,
) -> Result<Vec<[f32; 4]>> {
    parse(&read_bin(path, config)?, path, config, Layout::Planar)
}

/// [`read_velodyne_planar_bin_with`] on the file's bytes held in memory; `path` is only
/// used in messages.
pub fn parse_velodyne_planar_bin(
    bytes: &[u8],
    path: &Path,
    config: &PointCloudConfig,
) -> Result<Vec<[f32; 4]>> {
    parse(bytes, path, config, Layout::Planar)
}
