//! Train/test split by circular test regions.

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};
use crate::reading::Reading;

/// A circular region in the dataset's planar coordinates (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Circle {
    /// Centre, first coordinate (MulRan UTM x; RobotCar northing).
    pub x: f64,
    /// Centre, second coordinate (MulRan UTM y; RobotCar easting).
    pub y: f64,
    /// Radius (m).
    pub radius: f64,
}

impl Circle {
    /// Whether (x, y) lies strictly inside.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (x - self.x).hypot(y - self.y) < self.radius
    }
}

/// Test regions: a reading strictly inside any circle is a test reading, every other one
/// is a training reading. `Default` has no region (everything is training); the
/// published regions are [`TestRegions::sejong`] and [`TestRegions::robotcar`]; any other
/// sequence takes its regions from a config file (`regions = [{ x, y, radius }, ...]`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TestRegions {
    /// The circles.
    pub regions: Vec<Circle>,
}

impl TestRegions {
    /// MulRan Sejong: four circles of radius 500 m in UTM coordinates.
    pub fn sejong() -> Self {
        let centres = [
            (345_090.074_3, 4_037_591.323),
            (345_090.483, 4_044_700.04),
            (350_552.030_8, 4_041_000.71),
            (349_252.030_8, 4_044_800.71),
        ];
        Self::from_centres(&centres, 500.0)
    }

    /// Oxford Radar RobotCar: four circles of radius 200 m, (northing, easting).
    pub fn robotcar() -> Self {
        let centres = [
            (5_735_712.768_124, 620_084.402_381),
            (5_735_611.299_219, 620_540.270_327),
            (5_735_237.358_209, 620_543.094_379),
            (5_734_749.303_802, 619_932.693_364),
        ];
        Self::from_centres(&centres, 200.0)
    }

    fn from_centres(centres: &[(f64, f64)], radius: f64) -> Self {
        TestRegions {
            regions: centres
                .iter()
                .map(|&(x, y)| Circle { x, y, radius })
                .collect(),
        }
    }

    /// Checks every circle has finite coordinates and a finite positive radius.
    pub fn validate(&self) -> Result<()> {
        for (i, c) in self.regions.iter().enumerate() {
            if !(c.x.is_finite() && c.y.is_finite()) {
                return Err(DatasetError::InvalidConfig {
                    field: "regions",
                    reason: format!("region {i} has a non-finite centre ({}, {})", c.x, c.y),
                });
            }
            if !(c.radius.is_finite() && c.radius > 0.0) {
                return Err(DatasetError::InvalidConfig {
                    field: "regions",
                    reason: format!("region {i} has radius {}, must be finite and > 0", c.radius),
                });
            }
        }
        Ok(())
    }

    /// Whether (x, y) is inside any test region.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        self.regions.iter().any(|c| c.contains(x, y))
    }

    /// Splits readings into (train, test), keeping their order.
    pub fn split(&self, readings: &[Reading]) -> (Vec<Reading>, Vec<Reading>) {
        readings
            .iter()
            .cloned()
            .partition(|r| !self.contains(r.x, r.y))
    }
}
