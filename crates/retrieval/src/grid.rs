//! The 40 × 120 polar image (`polar_120_40`: 40 range rows, 120 azimuth columns) that the
//! Ring key and ScanContext baselines work on.

use crate::error::{Result, RetrievalError};

/// Range rows ("rings") of the baseline image.
pub const RINGS: usize = 40;
/// Azimuth columns ("sectors") of the baseline image.
pub const SECTORS: usize = 120;

/// A validated 40 × 120 polar image, row-major (row = range ring, column = azimuth), finite
/// values (the downsampled scan's pixels / 255).
#[derive(Debug, Clone, PartialEq)]
pub struct PolarGrid {
    data: Vec<f32>,
}

impl PolarGrid {
    /// Wraps `rows × cols` row-major values; `set` and `index` name the image in errors.
    pub fn new(
        set: &'static str,
        index: usize,
        data: Vec<f32>,
        rows: usize,
        cols: usize,
    ) -> Result<Self> {
        if data.len() != rows * cols {
            return Err(RetrievalError::PixelCount {
                set,
                index,
                len: data.len(),
                rows,
                cols,
            });
        }
        if rows != RINGS || cols != SECTORS {
            return Err(RetrievalError::ImageShape {
                set,
                index,
                rows,
                cols,
                expected_rows: RINGS,
                expected_cols: SECTORS,
            });
        }
        if let Some((i, &v)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(RetrievalError::NonFinite {
                set,
                row: index,
                col: i,
                value: f64::from(v),
            });
        }
        Ok(Self { data })
    }

    /// From 8-bit grey pixels (`rows × cols`, row-major), scaled to `[0, 1]`.
    pub fn from_u8(
        set: &'static str,
        index: usize,
        pixels: &[u8],
        rows: usize,
        cols: usize,
    ) -> Result<Self> {
        Self::new(
            set,
            index,
            pixels.iter().map(|&p| f32::from(p) / 255.0).collect(),
            rows,
            cols,
        )
    }

    /// Pixel at (`ring`, `sector`); panics out of range, like slice indexing.
    pub fn get(&self, ring: usize, sector: usize) -> f32 {
        self.data[ring * SECTORS + sector]
    }

    /// The row-major values.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// The image rolled along azimuth: column `c` moves to `(c + shift) % 120`, i.e. the
    /// scene rotated by `shift × 3°`.
    pub fn rolled(&self, shift: usize) -> Self {
        let shift = shift % SECTORS;
        let mut data = vec![0f32; RINGS * SECTORS];
        for (src, dst) in self
            .data
            .chunks_exact(SECTORS)
            .zip(data.chunks_exact_mut(SECTORS))
        {
            dst[shift..].copy_from_slice(&src[..SECTORS - shift]);
            dst[..shift].copy_from_slice(&src[SECTORS - shift..]);
        }
        Self { data }
    }

    /// The ring key: the mean of each range row.
    pub fn ring_key(&self) -> [f32; RINGS] {
        let mut key = [0f32; RINGS];
        for (k, row) in key.iter_mut().zip(self.data.chunks_exact(SECTORS)) {
            *k = row.iter().sum::<f32>() / SECTORS as f32;
        }
        key
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> PolarGrid {
        let data = (0..RINGS * SECTORS)
            .map(|i| (i % 7) as f32 + (i / SECTORS) as f32 * 10.0)
            .collect();
        PolarGrid::new("test", 0, data, RINGS, SECTORS).unwrap()
    }

    #[test]
    fn roll_moves_columns_and_keeps_ring_key() {
        let g = ramp();
        let r = g.rolled(5);
        for ring in 0..RINGS {
            for c in 0..SECTORS {
                assert_eq!(r.get(ring, (c + 5) % SECTORS), g.get(ring, c));
            }
        }
        assert_eq!(g.rolled(0), g);
        assert_eq!(g.rolled(SECTORS + 3), g.rolled(3));
        let (a, b) = (g.ring_key(), r.ring_key());
        for i in 0..RINGS {
            assert!((a[i] - b[i]).abs() < 1e-4);
        }
        // Row 2 is 20 + (i % 7) over i = 240..360: mean 20 + 3 - small offset.
        let expected = (240..360).map(|i| 20.0 + (i % 7) as f32).sum::<f32>() / 120.0;
        assert!((a[2] - expected).abs() < 1e-4);
    }

    #[test]
    fn rejects_wrong_shape_and_nan() {
        let err = PolarGrid::new("query images", 3, vec![0.0; 384 * 128], 128, 384).unwrap_err();
        assert!(
            err.to_string()
                .contains("query images: image 3 is 128 x 384"),
            "{err}"
        );
        let err = PolarGrid::from_u8("map images", 1, &[0u8; 100], RINGS, SECTORS).unwrap_err();
        assert!(matches!(
            err,
            RetrievalError::PixelCount {
                index: 1,
                len: 100,
                rows: 40,
                cols: 120,
                ..
            }
        ));
        let mut data = vec![0.0; RINGS * SECTORS];
        data[130] = f32::NAN;
        let err = PolarGrid::new("map images", 4, data, RINGS, SECTORS).unwrap_err();
        assert!(matches!(
            err,
            RetrievalError::NonFinite {
                row: 4,
                col: 130,
                ..
            }
        ));
        let g = PolarGrid::from_u8("m", 0, &[255u8; RINGS * SECTORS], RINGS, SECTORS).unwrap();
        assert_eq!(g.get(39, 119), 1.0);
    }
}
