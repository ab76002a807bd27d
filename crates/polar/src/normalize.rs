//! u8 → f32 conversion and mean / std normalisation of downsampled images.

use serde::{Deserialize, Serialize};

use crate::error::{PolarError, Result};
use crate::image::PolarImage;

/// Normalisation of `[0, 1]` intensities: `(v − mean) / std`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NormalizeConfig {
    /// Mean of the downsampled `[0, 1]` images (paper: 0.031).
    pub mean: f32,
    /// Standard deviation of the downsampled `[0, 1]` images (paper: 0.048).
    pub std: f32,
}

impl Default for NormalizeConfig {
    fn default() -> Self {
        Self {
            mean: 0.031,
            std: 0.048,
        }
    }
}

impl NormalizeConfig {
    /// Checks that `mean` is finite and `std` finite and positive.
    pub fn validate(&self) -> Result<()> {
        if !self.mean.is_finite() {
            return Err(PolarError::InvalidConfig {
                field: "mean",
                value: self.mean.to_string(),
                reason: "must be finite",
            });
        }
        if !(self.std.is_finite() && self.std > 0.0) {
            return Err(PolarError::InvalidConfig {
                field: "std",
                value: self.std.to_string(),
                reason: "must be finite and > 0",
            });
        }
        Ok(())
    }

    /// Normalised value of a `[0, 1]` intensity.
    pub fn apply(&self, unit: f32) -> f32 {
        (unit - self.mean) / self.std
    }

    /// Inverse of [`apply`](Self::apply).
    pub fn invert(&self, normalized: f32) -> f32 {
        normalized * self.std + self.mean
    }
}

/// `v / 255` for every pixel (what `torchvision.transforms.ToTensor` does).
pub fn to_unit(image: &PolarImage<u8>) -> PolarImage<f32> {
    image.map(|v| f32::from(v) / 255.0)
}

/// Normalises `[0, 1]` intensities in place.
pub fn normalize_unit_in_place(
    image: &mut PolarImage<f32>,
    config: &NormalizeConfig,
) -> Result<()> {
    config.validate()?;
    for v in image.data_mut() {
        *v = config.apply(*v);
    }
    Ok(())
}

/// `(v / 255 − mean) / std` for every pixel.
pub fn normalize(image: &PolarImage<u8>, config: &NormalizeConfig) -> Result<PolarImage<f32>> {
    config.validate()?;
    Ok(image.map(|v| config.apply(f32::from(v) / 255.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_with_paper_constants() {
        let img = PolarImage::from_vec(1, 3, vec![0u8, 8, 255]).unwrap();
        let n = normalize(&img, &NormalizeConfig::default()).unwrap();
        let d = n.data();
        assert!((d[0] - (-0.031 / 0.048)).abs() < 1e-6);
        assert!((d[1] - ((8.0 / 255.0 - 0.031) / 0.048)).abs() < 1e-5);
        assert!((d[2] - ((1.0 - 0.031) / 0.048)).abs() < 1e-5);
        assert!((NormalizeConfig::default().invert(d[1]) - 8.0 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn rejects_zero_or_nan_std() {
        let img = PolarImage::filled(2, 2, 1u8);
        for std in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            let cfg = NormalizeConfig { mean: 0.0, std };
            assert!(matches!(
                normalize(&img, &cfg),
                Err(PolarError::InvalidConfig { field: "std", .. })
            ));
        }
        let cfg = NormalizeConfig {
            mean: f32::NAN,
            std: 1.0,
        };
        assert!(matches!(
            normalize(&img, &cfg),
            Err(PolarError::InvalidConfig { field: "mean", .. })
        ));
    }

    #[test]
    fn config_overrides_partially_and_rejects_unknown_fields() {
        let cfg: NormalizeConfig = serde_json::from_str(r#"{"std": 0.5}"#).unwrap();
        assert_eq!(cfg.mean, 0.031);
        assert_eq!(cfg.std, 0.5);
        assert!(serde_json::from_str::<NormalizeConfig>(r#"{"sdt": 0.5}"#).is_err());
    }
}
