//! Point preprocessing: validation, ground removal and quantisation into voxels with a
//! constant feature 1 (the MinkLoc input).
//!
//! Order (as in the original pipeline): validate → remove the ground → (training only)
//! augment ([`crate::augment`](mod@crate::augment)) → drop points beyond the quantiser range → quantise.
//!
//! Bad input handling, never a panic:
//! * an empty cloud: [`LidarNetError::EmptyCloud`];
//! * a NaN / infinite coordinate: [`LidarNetError::NonFinitePoint`] (index of the first);
//! * every point below the ground: [`LidarNetError::AllGround`];
//! * points beyond the range (horizontal distance > `max_range_m` or |z| > `max_abs_z_m`)
//!   and the no-return points at the sensor (nearer than `min_range_m`, 0.1 m: Ouster
//!   files store them as (0, 0, 0)) are dropped and counted in
//!   [`VoxelCloud::dropped_out_of_range`]; when no point is left:
//!   [`LidarNetError::OutOfRange`]. The limits keep every voxel index far inside
//!   `i32` whatever the quantisation step.

use std::f32::consts::PI;

use serde::{Deserialize, Serialize};

use crate::error::{LidarNetError, Result};

/// A point → quantiser-space map.
type PointMap = fn([f32; 3]) -> [f32; 3];

/// How points become voxel coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum QuantizerConfig {
    /// Polar: (sector of `180° + atan2(y, x)`, ring of the horizontal distance, z).
    Polar {
        /// Sector width, degrees (paper: 1°).
        sector_deg: f32,
        /// Ring width, metres (paper: 0.3 m).
        ring_m: f32,
        /// Height step, metres (paper: 0.2 m).
        z_m: f32,
        /// Cylindrical padding of the sector axis: the network's convolutions wrap the
        /// sector index around ([`VoxelCloud::x_period`]), so the cells either side of the
        /// seam (straight behind the sensor) are neighbours and a rotation about z is a
        /// shift without an edge — the LiDAR counterpart of RadarLoc's circular padding
        /// along azimuth. Needs `360 / sector_deg` to be a whole number. Not in the paper
        /// or MinkLoc (off by default).
        #[serde(default)]
        circular: bool,
    },
    /// Cartesian: `floor(p / step)` per axis.
    Cartesian {
        /// Voxel size, metres, per axis.
        step_m: [f32; 3],
    },
}

impl Default for QuantizerConfig {
    fn default() -> Self {
        QuantizerConfig::Polar {
            sector_deg: 1.0,
            ring_m: 0.3,
            z_m: 0.2,
            circular: false,
        }
    }
}

impl QuantizerConfig {
    /// Checks that every step is positive and finite (and sectors divide into a circle).
    pub fn validate(&self) -> Result<()> {
        let positive = |field: &'static str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(LidarNetError::config(
                    "QuantizerConfig",
                    field,
                    format!("{v} must be positive and finite"),
                ))
            }
        };
        match *self {
            QuantizerConfig::Polar {
                sector_deg,
                ring_m,
                z_m,
                circular,
            } => {
                positive("sector_deg", sector_deg)?;
                if sector_deg > 360.0 {
                    return Err(LidarNetError::config(
                        "QuantizerConfig",
                        "sector_deg",
                        format!("{sector_deg} is larger than a full circle"),
                    ));
                }
                if circular && whole_sectors(sector_deg).is_none() {
                    return Err(LidarNetError::config(
                        "QuantizerConfig",
                        "circular",
                        format!(
                            "a circular sector axis needs a whole number of sectors; \
                             360 / {sector_deg} = {}",
                            360.0 / sector_deg
                        ),
                    ));
                }
                positive("ring_m", ring_m)?;
                positive("z_m", z_m)
            }
            QuantizerConfig::Cartesian { step_m } => {
                positive("step_m[0]", step_m[0])?;
                positive("step_m[1]", step_m[1])?;
                positive("step_m[2]", step_m[2])
            }
        }
    }

    /// Quantiser steps per axis and the point → quantiser-space map: polar points become
    /// (θ in [0, 360) degrees, horizontal distance, z), Cartesian ones stay as they are.
    fn space(&self) -> ([f32; 3], PointMap) {
        fn polar(p: [f32; 3]) -> [f32; 3] {
            let mut theta = 180.0 + p[1].atan2(p[0]).to_degrees();
            // atan2 = π exactly gives 360°: the same sector as -π.
            if theta >= 360.0 {
                theta -= 360.0;
            }
            [theta, (p[0] * p[0] + p[1] * p[1]).sqrt(), p[2]]
        }
        fn cartesian(p: [f32; 3]) -> [f32; 3] {
            p
        }
        match *self {
            QuantizerConfig::Polar {
                sector_deg,
                ring_m,
                z_m,
                ..
            } => ([sector_deg, ring_m, z_m], polar),
            QuantizerConfig::Cartesian { step_m } => (step_m, cartesian),
        }
    }

    /// The period of the sector axis when it is circular (`360 / sector_deg`), else `None`.
    pub fn circular_sectors(&self) -> Option<u32> {
        match *self {
            QuantizerConfig::Polar {
                sector_deg,
                circular: true,
                ..
            } => whole_sectors(sector_deg),
            _ => None,
        }
    }

    /// Voxel coordinate of one point (no range check).
    pub fn voxel(&self, p: [f32; 3]) -> [i32; 3] {
        let (steps, map) = self.space();
        let q = map(p);
        [0, 1, 2].map(|a| (f64::from(q[a]) / f64::from(steps[a])).floor() as i32)
    }
}

/// Preprocessing of one cloud (paper defaults: MulRan ground level −0.9 m, polar 1° /
/// 0.3 m / 0.2 m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessConfig {
    /// Points with z below this level (sensor frame, metres) are ground and removed.
    pub ground_z: f32,
    /// Quantiser.
    pub quantizer: QuantizerConfig,
    /// Points nearer than this (3-D distance, metres) are dropped: the Ouster `.bin` files
    /// store beams without a return as (0, 0, 0).
    pub min_range_m: f32,
    /// Points farther than this horizontally are dropped (metres; Ouster OS1-64: 120 m).
    pub max_range_m: f32,
    /// Points with |z| above this are dropped (metres).
    pub max_abs_z_m: f32,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        PreprocessConfig {
            ground_z: -0.9,
            quantizer: QuantizerConfig::default(),
            min_range_m: 0.1,
            max_range_m: 120.0,
            max_abs_z_m: 30.0,
        }
    }
}

impl PreprocessConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if !self.ground_z.is_finite() {
            return Err(LidarNetError::config(
                "PreprocessConfig",
                "ground_z",
                format!("{} must be finite", self.ground_z),
            ));
        }
        if !(self.min_range_m.is_finite()
            && self.min_range_m >= 0.0
            && self.min_range_m < self.max_range_m)
        {
            return Err(LidarNetError::config(
                "PreprocessConfig",
                "min_range_m",
                format!("{} must be in [0, max_range_m)", self.min_range_m),
            ));
        }
        for (field, v) in [
            ("max_range_m", self.max_range_m),
            ("max_abs_z_m", self.max_abs_z_m),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 10_000.0) {
                return Err(LidarNetError::config(
                    "PreprocessConfig",
                    field,
                    format!("{v} must be in (0, 10000] m"),
                ));
            }
        }
        self.quantizer.validate()?;
        // Every voxel index must fit the sparse crate's coordinate range with room to spare.
        let steps: [f32; 3] = match self.quantizer {
            QuantizerConfig::Polar { ring_m, z_m, .. } => [1.0, ring_m, z_m],
            QuantizerConfig::Cartesian { step_m } => step_m,
        };
        let extent = self.max_range_m.max(self.max_abs_z_m);
        let limit = radarloc_sparse::AXIS_MAX as f32 / 2.0;
        if steps.iter().any(|s| extent / s > limit) {
            return Err(LidarNetError::config(
                "PreprocessConfig",
                "quantizer",
                format!(
                    "steps {steps:?} give more than {limit} voxels per axis over {extent} m \
                     (the sparse coordinate range)"
                ),
            ));
        }
        Ok(())
    }
}

/// `360 / sector_deg` when it is a whole number (to 1e-4).
fn whole_sectors(sector_deg: f32) -> Option<u32> {
    let n = 360.0 / f64::from(sector_deg);
    let r = n.round();
    ((n - r).abs() < 1e-4 && r >= 1.0).then_some(r as u32)
}

/// A quantised cloud: unique voxel coordinates (sorted), each with feature 1.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelCloud {
    /// Unique voxel coordinates, sorted.
    pub coords: Vec<[i32; 3]>,
    /// Points that were beyond the quantiser range and dropped.
    pub dropped_out_of_range: usize,
    /// The period of the first (sector) axis when it is circular
    /// ([`QuantizerConfig::circular_sectors`]): every x is in `0..period`, and a batch of
    /// such clouds wraps x around in its convolutions.
    pub x_period: Option<u32>,
}

impl VoxelCloud {
    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there is no voxel (never the case for a cloud made by [`quantize`]).
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// The constant input feature: 1 per voxel.
    pub fn features(&self) -> Vec<f32> {
        vec![1.0; self.coords.len()]
    }
}

/// The xyz of `[x, y, z, intensity]` points (as the readers return them).
pub fn xyz(points: &[[f32; 4]]) -> Vec<[f32; 3]> {
    points.iter().map(|p| [p[0], p[1], p[2]]).collect()
}

/// Checks that the cloud is not empty and every coordinate is finite.
pub fn validate_points(points: &[[f32; 3]]) -> Result<()> {
    if points.is_empty() {
        return Err(LidarNetError::EmptyCloud);
    }
    if let Some(index) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(LidarNetError::NonFinitePoint {
            index,
            values: points[index],
        });
    }
    Ok(())
}

/// Validates the cloud and keeps the points with `z >= ground_z`.
pub fn remove_ground(points: &[[f32; 3]], ground_z: f32) -> Result<Vec<[f32; 3]>> {
    validate_points(points)?;
    let kept: Vec<[f32; 3]> = points
        .iter()
        .copied()
        .filter(|p| p[2] >= ground_z)
        .collect();
    if kept.is_empty() {
        return Err(LidarNetError::AllGround {
            points: points.len(),
            ground_z,
        });
    }
    Ok(kept)
}

/// Drops the points beyond the range, then quantises the rest into unique sorted voxels.
pub fn quantize(points: &[[f32; 3]], cfg: &PreprocessConfig) -> Result<VoxelCloud> {
    validate_points(points)?;
    let r2 = cfg.max_range_m * cfg.max_range_m;
    let near2 = cfg.min_range_m * cfg.min_range_m;
    let (steps, map) = cfg.quantizer.space();
    let inside: Vec<[f32; 3]> = points
        .iter()
        .filter(|p| {
            let h2 = p[0] * p[0] + p[1] * p[1];
            h2 <= r2 && h2 + p[2] * p[2] >= near2 && p[2].abs() <= cfg.max_abs_z_m
        })
        .map(|p| map(*p))
        .collect();
    let dropped = points.len() - inside.len();
    if inside.is_empty() {
        return Err(LidarNetError::OutOfRange {
            points: points.len(),
            min_range_m: cfg.min_range_m,
            max_range_m: cfg.max_range_m,
            max_abs_z_m: cfg.max_abs_z_m,
        });
    }
    let mut coords = radarloc_sparse::quantize(&inside, steps)?.coords;
    let x_period = cfg.quantizer.circular_sectors();
    if let Some(n) = x_period {
        // θ < 360° always, but θ / step in f32 can round up to n for θ just below 360°:
        // that sector is sector 0 (the wrap), re-sorted and de-duplicated
        let n = n as i32;
        if coords.iter().any(|c| c[0] >= n) {
            for c in &mut coords {
                c[0] = c[0].rem_euclid(n);
            }
            coords.sort_unstable();
            coords.dedup();
        }
    }
    Ok(VoxelCloud {
        coords,
        dropped_out_of_range: dropped,
        x_period,
    })
}

/// Evaluation-mode preprocessing: ground removal, range filter, quantisation.
pub fn preprocess(points: &[[f32; 3]], cfg: &PreprocessConfig) -> Result<VoxelCloud> {
    let above = remove_ground(points, cfg.ground_z)?;
    quantize(&above, cfg)
}

/// Rotates points about z by `angle` radians (counter-clockwise seen from above).
pub fn rotate_z(points: &mut [[f32; 3]], angle: f32) {
    let (s, c) = angle.sin_cos();
    for p in points {
        let (x, y) = (p[0], p[1]);
        p[0] = c * x - s * y;
        p[1] = s * x + c * y;
    }
}

/// Number of polar sectors of a config (`None` for a Cartesian one).
pub fn polar_sectors(q: &QuantizerConfig) -> Option<i32> {
    match *q {
        QuantizerConfig::Polar { sector_deg, .. } => {
            Some((360.0 / sector_deg).floor().max(1.0) as i32)
        }
        QuantizerConfig::Cartesian { .. } => None,
    }
}

/// Degrees to radians (f32).
pub(crate) fn deg(d: f32) -> f32 {
    d * PI / 180.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polar_voxel_of_known_points() {
        let q = QuantizerConfig::default();
        // (1, 0, 0.5): atan2 = 0 → theta 180° → sector 180; dist 1 → ring 3; z 0.5 → 2.
        assert_eq!(q.voxel([1.0, 0.0, 0.5]), [180, 3, 2]);
        // (0, 2, -0.3): atan2 = 90° → 270; dist 2 → ring 6; z → floor(-1.5) = -2.
        assert_eq!(q.voxel([0.0, 2.0, -0.3]), [270, 6, -2]);
        // (-1, -1e-9, 0): atan2 ≈ -180° → sector 0.
        assert_eq!(q.voxel([-1.0, -1e-9, 0.0])[0], 0);
        // (-1, +0, 0): atan2 = +180° → 360° wraps to sector 0.
        assert_eq!(q.voxel([-1.0, 0.0, 0.0])[0], 0);
    }

    #[test]
    fn cartesian_voxel_floors() {
        let q = QuantizerConfig::Cartesian {
            step_m: [0.5, 0.5, 0.25],
        };
        assert_eq!(q.voxel([1.2, -0.1, 0.3]), [2, -1, 1]);
    }

    #[test]
    fn deg_is_radians() {
        assert!((deg(180.0) - PI).abs() < 1e-6);
    }
}
