//! Training augmentations of polar images, all driven by an explicit RNG.
//!
//! The per-image augmentations work on `[0, 1]` intensities *before* normalisation, in the
//! order of the original RadarLoc training transform: random roll along azimuth, random
//! erasing of a vertical (azimuth) strip, multiplicative speckle noise. The horizontal flip
//! is decided once per batch and mirrors the azimuth axis of every image of the batch.
//!
//! Differences from the original code, on purpose: the roll is drawn from `[−max, +max]`
//! (the original drew `[0, max)`; with the default 180° both cover the whole circle), and
//! the erased strip is never clipped at the right border, so its width always lies within
//! the configured fraction of the width (the original clipped it at `width − 1`).

use std::ops::Range;

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{PolarError, Result};
use crate::image::PolarImage;
use crate::normalize::{normalize_unit_in_place, to_unit, NormalizeConfig};

/// Radar image augmentation parameters (paper defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadarAugmentConfig {
    /// Largest random roll along azimuth, in degrees (either direction).
    pub max_roll_deg: f32,
    /// Probability of erasing one vertical strip.
    pub erase_probability: f32,
    /// Smallest erased strip width as a fraction of the image width.
    pub erase_min_fraction: f32,
    /// Largest erased strip width as a fraction of the image width.
    pub erase_max_fraction: f32,
    /// Value written into the erased strip (a `[0, 1]` intensity, before normalisation).
    pub erase_value: f32,
    /// Standard deviation of the multiplicative speckle noise: `v ← v · (1 + σ·n)`.
    pub speckle_sigma: f32,
    /// Probability of flipping a whole batch along azimuth.
    pub flip_probability: f32,
    /// Add to every roll a uniformly random fraction of a column in `[0, 1)`, resampling
    /// the image by linear interpolation between neighbouring columns (our addition beyond
    /// the paper, default off). A rotation of the raw scan by an angle that is not a whole
    /// number of image columns is such a resampling: the area-downsampled image of a
    /// rotated scan is the area-downsampled image of the scan shifted by a fraction of a
    /// column.
    pub subcolumn_roll: bool,
    /// Rotate each training scan by a uniformly random whole number of its raw azimuths
    /// (within `max_roll_deg`) before the downsampling, instead of rolling the downsampled
    /// image by whole columns (our addition beyond the paper, default off): training then
    /// sees the images of real rotations, which are in general not whole-column rolls (25
    /// raw azimuths are 24 of 384 columns). The caller keeps the raw scans (downsampled
    /// along range only) and applies it; [`augment_image`] ignores it.
    pub raw_rotation: bool,
}

impl Default for RadarAugmentConfig {
    fn default() -> Self {
        Self {
            max_roll_deg: 180.0,
            erase_probability: 0.5,
            erase_min_fraction: 0.02,
            erase_max_fraction: 0.33,
            erase_value: 0.0,
            speckle_sigma: 0.2,
            flip_probability: 0.5,
            subcolumn_roll: false,
            raw_rotation: false,
        }
    }
}

impl RadarAugmentConfig {
    /// Checks ranges: probabilities and fractions in `[0, 1]`, `min ≤ max`, roll in
    /// `[0, 360]`, σ finite and ≥ 0.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: f32, reason| {
            Err(PolarError::InvalidConfig {
                field,
                value: value.to_string(),
                reason,
            })
        };
        for (field, v) in [
            ("erase_probability", self.erase_probability),
            ("flip_probability", self.flip_probability),
            ("erase_min_fraction", self.erase_min_fraction),
            ("erase_max_fraction", self.erase_max_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, v, "must lie in [0, 1]");
            }
        }
        if self.erase_min_fraction > self.erase_max_fraction {
            return bad(
                "erase_min_fraction",
                self.erase_min_fraction,
                "must not exceed erase_max_fraction",
            );
        }
        if !(0.0..=360.0).contains(&self.max_roll_deg) {
            return bad("max_roll_deg", self.max_roll_deg, "must lie in [0, 360]");
        }
        if !(self.speckle_sigma.is_finite() && self.speckle_sigma >= 0.0) {
            return bad(
                "speckle_sigma",
                self.speckle_sigma,
                "must be finite and >= 0",
            );
        }
        if !self.erase_value.is_finite() {
            return bad("erase_value", self.erase_value, "must be finite");
        }
        if self.subcolumn_roll && self.raw_rotation {
            return Err(PolarError::InvalidConfig {
                field: "raw_rotation",
                value: "true".into(),
                reason: "choose one of subcolumn_roll and raw_rotation",
            });
        }
        Ok(())
    }
}

/// What [`augment_image`] did to one image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AugmentRecord {
    /// Azimuth shift applied by the roll (columns; positive = towards higher indices).
    pub roll: isize,
    /// Columns erased, if any.
    pub erased: Option<Range<usize>>,
}

/// Rolls every range row by `shift` columns with wrap-around (as `torch.roll` along the
/// width): the value at azimuth `a` moves to `(a + shift) mod width`. Used for training
/// augmentation and for the rotation-invariance evaluation.
pub fn roll_azimuth<T: Copy>(image: &PolarImage<T>, shift: isize) -> PolarImage<T> {
    let mut out = image.clone();
    roll_azimuth_in_place(&mut out, shift);
    out
}

/// In-place [`roll_azimuth`].
pub fn roll_azimuth_in_place<T: Copy>(image: &mut PolarImage<T>, shift: isize) {
    let w = image.width();
    if w == 0 {
        return;
    }
    let k = shift.rem_euclid(w as isize) as usize;
    if k == 0 {
        return;
    }
    for row in image.data_mut().chunks_exact_mut(w) {
        row.rotate_right(k);
    }
}

/// The image shifted along azimuth by `shift` columns, with wrap-around, where `shift` may
/// be fractional: the value at azimuth `a` moves to `a + shift`, each output column the
/// linear interpolation of the two input columns it overlaps (the area average of the
/// columns read as constant over their width), rounded to the nearest intensity. A whole
/// `shift` is [`roll_azimuth`] exactly.
pub fn shift_azimuth(image: &PolarImage<u8>, shift: f64) -> Result<PolarImage<u8>> {
    if !shift.is_finite() {
        return Err(PolarError::InvalidConfig {
            field: "shift",
            value: shift.to_string(),
            reason: "must be finite",
        });
    }
    let whole = shift.floor();
    let f = (shift - whole) as f32;
    let w = image.width();
    let k = whole.rem_euclid(w.max(1) as f64) as usize;
    if w == 0 || f == 0.0 {
        return Ok(roll_azimuth(image, k as isize));
    }
    let mut out = image.clone();
    for (src, dst) in image
        .data()
        .chunks_exact(w)
        .zip(out.data_mut().chunks_exact_mut(w))
    {
        for (a, d) in dst.iter_mut().enumerate() {
            // Output column a covers input columns [a − shift, a + 1 − shift): the end of
            // column a − k − 1 (weight f) and the start of column a − k (weight 1 − f).
            let i = (a + w - k) % w;
            let j = (i + w - 1) % w;
            let v = (1.0 - f) * f32::from(src[i]) + f * f32::from(src[j]);
            *d = v.round().clamp(0.0, 255.0) as u8;
        }
    }
    Ok(out)
}

/// Mirrors the azimuth axis in place: column `a` ↔ column `width − 1 − a`.
pub fn flip_azimuth_in_place<T: Copy>(image: &mut PolarImage<T>) {
    let w = image.width();
    if w == 0 {
        return;
    }
    for row in image.data_mut().chunks_exact_mut(w) {
        row.reverse();
    }
}

/// Mirrors the azimuth axis of every image of a batch.
pub fn flip_batch_azimuth<T: Copy>(batch: &mut [PolarImage<T>]) {
    for image in batch {
        flip_azimuth_in_place(image);
    }
}

/// With probability `probability`, flips the whole batch along azimuth; returns whether
/// it did. One draw per batch.
pub fn random_flip_batch<T: Copy>(
    batch: &mut [PolarImage<T>],
    probability: f32,
    rng: &mut impl Rng,
) -> bool {
    let flip = rng.random::<f32>() < probability;
    if flip {
        flip_batch_azimuth(batch);
    }
    flip
}

/// Draws a roll of up to `max_roll_deg` degrees either way and applies it; returns the
/// shift in columns (uniform over `[−m, m]`, `m = ⌊width · max / 360⌋`).
pub fn random_roll<T: Copy>(
    image: &mut PolarImage<T>,
    max_roll_deg: f32,
    rng: &mut impl Rng,
) -> isize {
    let m = (image.width() as f64 * f64::from(max_roll_deg) / 360.0).floor() as i64;
    if m <= 0 {
        return 0;
    }
    let shift = rng.random_range(-m..=m) as isize;
    roll_azimuth_in_place(image, shift);
    shift
}

/// With probability `erase_probability`, sets a vertical strip (all range bins of a run of
/// azimuths) to `erase_value`. The strip width is `⌊width · f⌋` with `f` uniform in
/// `[erase_min_fraction, erase_max_fraction)`, its start uniform over the positions where
/// it fits. Returns the erased columns.
pub fn random_erase(
    image: &mut PolarImage<f32>,
    config: &RadarAugmentConfig,
    rng: &mut impl Rng,
) -> Option<Range<usize>> {
    let w = image.width();
    if w == 0 || rng.random::<f32>() >= config.erase_probability {
        return None;
    }
    let span = config.erase_max_fraction - config.erase_min_fraction;
    let f = config.erase_min_fraction + rng.random::<f32>() * span;
    let width = ((w as f64 * f64::from(f)).floor() as usize).min(w);
    if width == 0 {
        return None;
    }
    let start = rng.random_range(0..=(w - width) as u64) as usize;
    let cols = start..start + width;
    for row in image.data_mut().chunks_exact_mut(w) {
        row[cols.clone()].fill(config.erase_value);
    }
    Some(cols)
}

/// Multiplicative speckle noise: `v ← v + v · σ · n`, `n ~ N(0, 1)` per pixel.
pub fn speckle_noise(image: &mut PolarImage<f32>, sigma: f32, rng: &mut impl Rng) {
    if sigma == 0.0 {
        return;
    }
    for v in image.data_mut() {
        let n: f32 = StandardNormal.sample(rng);
        *v += *v * sigma * n;
    }
}

/// The per-image training augmentations, in order: roll, erase, speckle (on `[0, 1]`
/// intensities).
pub fn augment_image(
    image: &mut PolarImage<f32>,
    config: &RadarAugmentConfig,
    rng: &mut impl Rng,
) -> Result<AugmentRecord> {
    config.validate()?;
    let roll = random_roll(image, config.max_roll_deg, rng);
    let erased = random_erase(image, config, rng);
    speckle_noise(image, config.speckle_sigma, rng);
    Ok(AugmentRecord { roll, erased })
}

/// Training transform of one downsampled image: `v/255`, [`augment_image`], normalise.
pub fn train_transform(
    image: &PolarImage<u8>,
    augment: &RadarAugmentConfig,
    normalize: &NormalizeConfig,
    rng: &mut impl Rng,
) -> Result<(PolarImage<f32>, AugmentRecord)> {
    let mut unit = to_unit(image);
    let record = augment_image(&mut unit, augment, rng)?;
    normalize_unit_in_place(&mut unit, normalize)?;
    Ok((unit, record))
}
