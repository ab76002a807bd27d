//! [`PolarImage`]: a dense range × azimuth image.

use crate::error::{PolarError, Result};

/// A polar image stored row-major with **rows = range bins** (row 0 nearest to the sensor)
/// and **columns = azimuths** (evenly spaced over 360°, column 0 first).
///
/// This is the layout of a raw MulRan polar PNG and of the downsampled images
/// (`polar_384_128/`: 128 rows × 384 columns); `height == range_bins`,
/// `width == azimuths`. Pixel `(r, a)` is `data[r * azimuths + a]`.
#[derive(Debug, Clone, PartialEq)]
pub struct PolarImage<T = u8> {
    range_bins: usize,
    azimuths: usize,
    data: Vec<T>,
}

impl<T: Copy> PolarImage<T> {
    /// Wraps `data` (row-major, `range_bins` rows of `azimuths` values).
    pub fn from_vec(range_bins: usize, azimuths: usize, data: Vec<T>) -> Result<Self> {
        let expected =
            range_bins
                .checked_mul(azimuths)
                .ok_or_else(|| PolarError::InvalidInput {
                    what: "polar image".into(),
                    reason: format!("{range_bins}×{azimuths} overflows"),
                })?;
        if data.len() != expected {
            return Err(PolarError::ShapeMismatch {
                what: format!("polar image of {range_bins} range bins × {azimuths} azimuths"),
                expected,
                found: data.len(),
            });
        }
        Ok(Self {
            range_bins,
            azimuths,
            data,
        })
    }

    /// An image with every pixel set to `value`.
    pub fn filled(range_bins: usize, azimuths: usize, value: T) -> Self {
        Self {
            range_bins,
            azimuths,
            data: vec![value; range_bins * azimuths],
        }
    }

    /// Number of range bins (rows, image height).
    pub fn range_bins(&self) -> usize {
        self.range_bins
    }

    /// Number of azimuths (columns, image width).
    pub fn azimuths(&self) -> usize {
        self.azimuths
    }

    /// Image width = number of azimuths.
    pub fn width(&self) -> usize {
        self.azimuths
    }

    /// Image height = number of range bins.
    pub fn height(&self) -> usize {
        self.range_bins
    }

    /// Row-major pixels.
    pub fn data(&self) -> &[T] {
        &self.data
    }

    /// Row-major pixels, mutable.
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }

    /// The pixel buffer.
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }

    /// Pixel at range bin `r`, azimuth `a`, or `None` outside the image.
    pub fn get(&self, r: usize, a: usize) -> Option<T> {
        if a >= self.azimuths {
            return None;
        }
        self.data
            .get(r.checked_mul(self.azimuths)?.checked_add(a)?)
            .copied()
    }

    /// One range row (all azimuths at range bin `r`).
    pub fn row(&self, r: usize) -> Option<&[T]> {
        let start = r.checked_mul(self.azimuths)?;
        self.data.get(start..start.checked_add(self.azimuths)?)
    }

    /// Iterator over the range rows.
    pub fn rows(&self) -> impl Iterator<Item = &[T]> {
        self.data.chunks_exact(self.azimuths.max(1))
    }

    /// Applies `f` to every pixel.
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> PolarImage<U> {
        PolarImage {
            range_bins: self.range_bins,
            azimuths: self.azimuths,
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }
}
