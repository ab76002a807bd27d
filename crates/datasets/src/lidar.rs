//! LiDAR point clouds: MulRan Ouster `.bin` (interleaved) and RobotCar `velodyne_left`
//! `.bin` (planar). Both are little-endian float32, 4 values (x, y, z, intensity) per point.

use std::path::Path;

use crate::error::{DatasetError, Result};

/// Bytes per point (4 × float32).
pub const POINT_BYTES: u64 = 16;

fn read_bin(path: &Path) -> Result<Vec<f32>> {
    let bytes = std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DatasetError::MissingFile {
            path: path.to_path_buf(),
            what: "LiDAR scan",
        },
        _ => DatasetError::io(path, e),
    })?;
    let len = bytes.len() as u64;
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
    Ok(bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

fn check_finite(path: &Path, points: &[[f32; 4]]) -> Result<()> {
    match points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        None => Ok(()),
        Some(index) => Err(DatasetError::NonFinitePoint {
            path: path.to_path_buf(),
            index,
            values: points.get(index).copied().unwrap_or_default(),
        }),
    }
}

/// Reads a MulRan Ouster (or KITTI) `.bin`: interleaved `x0 y0 z0 i0 x1 y1 ...`.
///
/// Errors: missing file, size not a multiple of 16 bytes, empty file, non-finite value.
pub fn read_ouster_bin(path: &Path) -> Result<Vec<[f32; 4]>> {
    let values = read_bin(path)?;
    let points: Vec<[f32; 4]> = values
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    check_finite(path, &points)?;
    Ok(points)
}

/// Reads a RobotCar `velodyne_left` `.bin`: planar, all x, then all y, z, intensity
/// (a (4, N) array).
///
/// Errors: missing file, size not a multiple of 16 bytes, empty file, non-finite value.
pub fn read_velodyne_planar_bin(path: &Path) -> Result<Vec<[f32; 4]>> {
    let values = read_bin(path)?;
    let n = values.len() / 4;
    let (xs, rest) = values.split_at(n);
    let (ys, rest) = rest.split_at(n);
    let (zs, is) = rest.split_at(n);
    let points: Vec<[f32; 4]> = xs
        .iter()
        .zip(ys)
        .zip(zs)
        .zip(is)
        .map(|(((x, y), z), i)| [*x, *y, *z, *i])
        .collect();
    check_finite(path, &points)?;
    Ok(points)
}
