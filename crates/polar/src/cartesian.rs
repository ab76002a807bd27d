//! Polar → Cartesian (bird's-eye view) rendering.
//!
//! The output is a square `size_px × size_px` 8-bit image with the sensor at its centre,
//! covering `[−max_range, max_range]` metres on both axes; north-up conventions do not
//! apply, the image is in the sensor frame:
//!
//! * [`AzimuthZero::Up`] (default): the sensor's forward axis (angle 0) points to the top of
//!   the image;
//! * [`AzimuthZero::PlusX`]: angle 0 points to the right (the image's +x axis).
//!
//! Angles then grow counter-clockwise or clockwise on the image according to the scan's
//! [`AzimuthDirection`] (MulRan counter-clockwise, RobotCar clockwise), so the picture is
//! the scene seen from above. Each pixel samples the polar image bilinearly: range bin `r`
//! is centred at `(r + ½) · resolution`, column `a` at `first_azimuth + a · 360°/N`,
//! wrapping around in azimuth. Pixels beyond `max_range` (or the last range bin) are 0.
//! When one output pixel spans more than 1.5 range bins, the range axis is first
//! area-downsampled to about one bin per pixel, so thin echoes do not vanish.

use std::f64::consts::TAU;

use serde::{Deserialize, Serialize};

use crate::error::{PolarError, Result};
use crate::image::PolarImage;
use crate::resize::AreaResizer;
use crate::scan::{AzimuthDirection, PolarGeometry};

/// Where angle 0 points in the rendered image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AzimuthZero {
    /// Towards the top of the image.
    #[default]
    Up,
    /// Towards the right of the image (+x).
    PlusX,
}

/// Cartesian rendering options.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CartesianConfig {
    /// Width and height of the output image in pixels.
    pub size_px: usize,
    /// Half-width of the rendered square in metres; `None` = the scan's full range.
    pub max_range_m: Option<f64>,
    /// Where angle 0 points.
    pub azimuth_zero: AzimuthZero,
    /// Intensity gain (radar images are dark: most values are below 20).
    pub gain: f32,
}

impl Default for CartesianConfig {
    fn default() -> Self {
        Self {
            size_px: 1024,
            max_range_m: None,
            azimuth_zero: AzimuthZero::Up,
            gain: 1.0,
        }
    }
}

impl CartesianConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if self.size_px == 0 || self.size_px > 16_384 {
            return Err(PolarError::InvalidConfig {
                field: "size_px",
                value: self.size_px.to_string(),
                reason: "must lie in 1..=16384",
            });
        }
        if let Some(r) = self.max_range_m {
            if !(r.is_finite() && r > 0.0) {
                return Err(PolarError::InvalidConfig {
                    field: "max_range_m",
                    value: r.to_string(),
                    reason: "must be a finite positive number of metres",
                });
            }
        }
        if !(self.gain.is_finite() && self.gain > 0.0) {
            return Err(PolarError::InvalidConfig {
                field: "gain",
                value: self.gain.to_string(),
                reason: "must be finite and > 0",
            });
        }
        Ok(())
    }
}

/// Renders `image` (range × azimuth) as a Cartesian image; returns `size_px × size_px`
/// row-major pixels (row 0 at the top).
pub fn render_cartesian(
    image: &PolarImage<u8>,
    geometry: &PolarGeometry,
    config: &CartesianConfig,
) -> Result<PolarImage<u8>> {
    config.validate()?;
    let res = geometry.range_resolution_m;
    if !(res.is_finite() && res > 0.0) {
        return Err(PolarError::InvalidConfig {
            field: "range_resolution_m",
            value: res.to_string(),
            reason: "must be a finite positive number of metres",
        });
    }
    if !geometry.first_azimuth_rad.is_finite() {
        return Err(PolarError::InvalidConfig {
            field: "first_azimuth_rad",
            value: geometry.first_azimuth_rad.to_string(),
            reason: "must be finite",
        });
    }
    let (bins, azimuths) = (image.range_bins(), image.azimuths());
    if bins == 0 || azimuths == 0 {
        return Err(PolarError::InvalidInput {
            what: "polar image to render".into(),
            reason: "it has no pixels".into(),
        });
    }
    let full_range = bins as f64 * res;
    let max_range = config.max_range_m.unwrap_or(full_range);
    let n = config.size_px;
    let cell = 2.0 * max_range / n as f64;
    // When a pixel spans several range bins, area-average the range axis first so thin
    // echoes are not skipped by point sampling.
    let coarse;
    let (image, res) = if cell > 1.5 * res {
        let new_bins = ((full_range / cell).ceil() as usize).clamp(1, bins);
        coarse = AreaResizer::new(azimuths, bins, azimuths, new_bins)?.resize(image)?;
        (&coarse, full_range / new_bins as f64)
    } else {
        (image, res)
    };
    let bins = image.range_bins();
    let centre = (n as f64 - 1.0) / 2.0;
    let zero = match config.azimuth_zero {
        AzimuthZero::Up => TAU / 4.0,
        AzimuthZero::PlusX => 0.0,
    };
    let step = TAU / azimuths as f64;
    let data = image.data();
    let pixel = |r: usize, a: usize| f64::from(data[r * azimuths + a]);

    let mut out = vec![0u8; n * n];
    for (py, out_row) in out.chunks_exact_mut(n).enumerate() {
        let y = (centre - py as f64) * cell;
        for (px, o) in out_row.iter_mut().enumerate() {
            let x = (px as f64 - centre) * cell;
            let dist = x.hypot(y);
            if dist > max_range {
                continue;
            }
            let v = dist / res - 0.5;
            if v > (bins - 1) as f64 {
                continue;
            }
            let v = v.max(0.0);
            let phi = y.atan2(x);
            let theta = match geometry.direction {
                AzimuthDirection::CounterClockwise => phi - zero,
                AzimuthDirection::Clockwise => zero - phi,
            };
            let u = (theta - geometry.first_azimuth_rad).rem_euclid(TAU) / step;
            let a0 = (u.floor() as usize).min(azimuths - 1);
            let a1 = (a0 + 1) % azimuths;
            let fu = u - a0 as f64;
            let r0 = (v.floor() as usize).min(bins - 1);
            let r1 = (r0 + 1).min(bins - 1);
            let fv = v - r0 as f64;
            let top = pixel(r0, a0) * (1.0 - fu) + pixel(r0, a1) * fu;
            let bottom = pixel(r1, a0) * (1.0 - fu) + pixel(r1, a1) * fu;
            let value = (top * (1.0 - fv) + bottom * fv) * f64::from(config.gain);
            *o = value.round().clamp(0.0, 255.0) as u8;
        }
    }
    PolarImage::from_vec(n, n, out)
}
