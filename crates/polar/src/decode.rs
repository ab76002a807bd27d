//! Decoding of the three on-disk scan layouts into a [`PolarScan`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{PolarError, Result};
use crate::image::PolarImage;
use crate::png_io::{decode_gray8_png_checked, read_gray8_png_checked, Gray8};
use crate::scan::{AzimuthMeta, PolarScan, ScanLayout, TimeUnit, AZIMUTHS, METADATA_COLUMNS};
use crate::DOWNSAMPLED_SIZES;

/// What to do with an Oxford-form scan that has 399 azimuths instead of 400 (a dropped
/// packet, seen in RobotCar).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissingAzimuthPolicy {
    /// Repeat the last azimuth (data, timestamp and encoder; its valid flag is set to 0)
    /// and log a warning.
    #[default]
    Pad,
    /// Fail with [`PolarError::MissingAzimuths`].
    Reject,
}

/// Decoding options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecodeConfig {
    /// Handling of 399-azimuth scans.
    pub missing_azimuth_policy: MissingAzimuthPolicy,
    /// MulRan range bin size in metres (200 m / 3360 bins).
    pub mulran_range_resolution_m: f64,
    /// RobotCar range bin size in metres: 0.0432 in the official SDK (the dataset
    /// documentation says 0.0438).
    pub robotcar_range_resolution_m: f64,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        Self {
            missing_azimuth_policy: MissingAzimuthPolicy::Pad,
            mulran_range_resolution_m: 200.0 / 3360.0,
            robotcar_range_resolution_m: 0.0432,
        }
    }
}

impl DecodeConfig {
    /// Checks that the values are usable.
    pub fn validate(&self) -> Result<()> {
        for (field, value) in [
            ("mulran_range_resolution_m", self.mulran_range_resolution_m),
            (
                "robotcar_range_resolution_m",
                self.robotcar_range_resolution_m,
            ),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(PolarError::InvalidConfig {
                    field,
                    value: value.to_string(),
                    reason: "must be a finite positive number of metres",
                });
            }
        }
        Ok(())
    }

    /// Range bin size of `layout`.
    pub fn range_resolution_m(&self, layout: ScanLayout) -> f64 {
        match layout {
            ScanLayout::MulranPolar | ScanLayout::MulranOxfordForm => {
                self.mulran_range_resolution_m
            }
            ScanLayout::RobotCar => self.robotcar_range_resolution_m,
        }
    }
}

/// Reads and decodes a scan file. With `layout = None` the layout is recognised from the
/// image size ([`ScanLayout::detect`]). The size in the PNG header is checked against the
/// layouts before any pixel buffer is allocated.
pub fn decode_scan_file(
    path: &Path,
    layout: Option<ScanLayout>,
    config: &DecodeConfig,
) -> Result<PolarScan> {
    config.validate()?;
    let gray = read_gray8_png_checked(path, |w, h| layout_of_size(path, w, h, layout).map(|_| ()))?;
    scan_from_gray8(gray, path, layout, config)
}

/// Decodes a scan PNG held in memory; `path` is only used in messages. As
/// [`decode_scan_file`], the header's size is checked before anything is allocated.
pub fn decode_scan_bytes(
    bytes: &[u8],
    path: &Path,
    layout: Option<ScanLayout>,
    config: &DecodeConfig,
) -> Result<PolarScan> {
    config.validate()?;
    let gray = decode_gray8_png_checked(bytes, path, |w, h| {
        layout_of_size(path, w, h, layout).map(|_| ())
    })?;
    scan_from_gray8(gray, path, layout, config)
}

/// What a polar image file holds: a raw scan of one of the [`ScanLayout`]s, or an image
/// already downsampled to one of [`DOWNSAMPLED_SIZES`] (range × azimuth, no metadata).
#[derive(Debug, Clone, PartialEq)]
pub enum PolarFile {
    /// A raw scan.
    Scan(PolarScan),
    /// A downsampled image (`polar_384_128/`, `polar_120_40/`).
    Downsampled(PolarImage<u8>),
}

/// Reads a raw scan of any layout or a downsampled image, recognised from the size in the
/// PNG header; every other size is an error before the pixels are allocated.
pub fn decode_polar_file(path: &Path, config: &DecodeConfig) -> Result<PolarFile> {
    config.validate()?;
    let gray = read_gray8_png_checked(path, |w, h| polar_file_size_check(path, w, h))?;
    polar_file_from_gray8(gray, path, config)
}

/// [`decode_polar_file`] on a PNG held in memory; `path` is only used in messages.
pub fn decode_polar_bytes(bytes: &[u8], path: &Path, config: &DecodeConfig) -> Result<PolarFile> {
    config.validate()?;
    let gray = decode_gray8_png_checked(bytes, path, |w, h| polar_file_size_check(path, w, h))?;
    polar_file_from_gray8(gray, path, config)
}

fn is_downsampled_size(width: usize, height: usize) -> bool {
    DOWNSAMPLED_SIZES
        .iter()
        .any(|s| (s.width, s.height) == (width, height))
}

fn polar_file_size_check(path: &Path, width: usize, height: usize) -> Result<()> {
    if is_downsampled_size(width, height) || ScanLayout::detect(width, height).is_some() {
        return Ok(());
    }
    let downsampled: Vec<String> = DOWNSAMPLED_SIZES
        .iter()
        .map(|s| format!("{}×{}", s.width, s.height))
        .collect();
    Err(PolarError::UnexpectedSize {
        path: path.to_path_buf(),
        width,
        height,
        expected: format!(
            "a raw scan, {}, or a downsampled image, {}",
            expected_sizes_text(None),
            downsampled.join(" or ")
        ),
    })
}

fn polar_file_from_gray8(gray: Gray8, path: &Path, config: &DecodeConfig) -> Result<PolarFile> {
    if is_downsampled_size(gray.width, gray.height) {
        return Ok(PolarFile::Downsampled(PolarImage::from_vec(
            gray.height,
            gray.width,
            gray.pixels,
        )?));
    }
    scan_from_gray8(gray, path, None, config).map(PolarFile::Scan)
}

/// Decodes a raw MulRan polar scan (`polar/<t_ns>.png`, 3360 × 400, no metadata).
pub fn decode_mulran_polar(path: &Path, config: &DecodeConfig) -> Result<PolarScan> {
    decode_scan_file(path, Some(ScanLayout::MulranPolar), config)
}

/// Decodes a MulRan `polar_oxford_form/<t_ns>.png` scan (ns timestamps).
pub fn decode_mulran_oxford_form(path: &Path, config: &DecodeConfig) -> Result<PolarScan> {
    decode_scan_file(path, Some(ScanLayout::MulranOxfordForm), config)
}

/// Decodes an Oxford Radar RobotCar `radar/<t_us>.png` scan (µs timestamps).
pub fn decode_robotcar(path: &Path, config: &DecodeConfig) -> Result<PolarScan> {
    decode_scan_file(path, Some(ScanLayout::RobotCar), config)
}

fn expected_sizes_text(layout: Option<ScanLayout>) -> String {
    let describe = |l: ScanLayout| {
        let (w, h) = l.file_size();
        if l.has_metadata() {
            format!("{w}×{h} or {w}×{} ({l:?})", h - 1)
        } else {
            format!("{w}×{h} ({l:?})")
        }
    };
    match layout {
        Some(l) => describe(l),
        None => [
            ScanLayout::MulranPolar,
            ScanLayout::MulranOxfordForm,
            ScanLayout::RobotCar,
        ]
        .into_iter()
        .map(describe)
        .collect::<Vec<_>>()
        .join(", "),
    }
}

/// The layout an image of `width × height` has: the one its size says, which must be
/// `layout` when one is requested.
fn layout_of_size(
    path: &Path,
    width: usize,
    height: usize,
    layout: Option<ScanLayout>,
) -> Result<ScanLayout> {
    let size_error = || PolarError::UnexpectedSize {
        path: path.to_path_buf(),
        width,
        height,
        expected: expected_sizes_text(layout),
    };
    let detected = ScanLayout::detect(width, height).ok_or_else(size_error)?;
    match layout {
        Some(l) if l != detected => Err(size_error()),
        _ => Ok(detected),
    }
}

/// Turns a decoded grayscale image into a [`PolarScan`] of `layout` (or of the layout its
/// size says when `layout` is `None`).
///
/// An Oxford-form scan's per-azimuth timestamps must be positive and strictly increasing
/// ([`PolarError::BadAzimuthTimestamp`] otherwise: blank metadata columns, or data of
/// another format).
pub fn scan_from_gray8(
    gray: Gray8,
    path: &Path,
    layout: Option<ScanLayout>,
    config: &DecodeConfig,
) -> Result<PolarScan> {
    config.validate()?;
    let layout = layout_of_size(path, gray.width, gray.height, layout)?;
    let range_resolution_m = config.range_resolution_m(layout);
    if !layout.has_metadata() {
        let image = PolarImage::from_vec(gray.height, gray.width, gray.pixels)?;
        return Ok(PolarScan {
            image,
            layout,
            meta: None,
            range_resolution_m,
            padded_azimuths: 0,
        });
    }
    oxford_form_to_scan(gray, path, layout, config, range_resolution_m)
}

fn oxford_form_to_scan(
    gray: Gray8,
    path: &Path,
    layout: ScanLayout,
    config: &DecodeConfig,
    range_resolution_m: f64,
) -> Result<PolarScan> {
    let time_unit = layout.time_unit().ok_or_else(|| PolarError::InvalidInput {
        what: path.display().to_string(),
        reason: format!("layout {layout:?} has no per-azimuth metadata"),
    })?;
    let found = gray.height;
    let padded_azimuths = AZIMUTHS.saturating_sub(found);
    if padded_azimuths > 0 {
        match config.missing_azimuth_policy {
            MissingAzimuthPolicy::Reject => {
                return Err(PolarError::MissingAzimuths {
                    path: path.to_path_buf(),
                    found,
                    expected: AZIMUTHS,
                })
            }
            MissingAzimuthPolicy::Pad => log::warn!(
                "{}: scan has {found} azimuths, padding to {AZIMUTHS} by repeating the last one",
                path.display()
            ),
        }
    }
    let stride = gray.width;
    let range_bins = stride - METADATA_COLUMNS;
    let rows: Vec<&[u8]> = gray.pixels.chunks_exact(stride).collect();
    let last = *rows.last().ok_or_else(|| PolarError::UnexpectedSize {
        path: path.to_path_buf(),
        width: gray.width,
        height: gray.height,
        expected: expected_sizes_text(Some(layout)),
    })?;
    // Azimuth rows, the missing ones repeated from the last row.
    let azimuth_rows: Vec<&[u8]> = rows
        .iter()
        .copied()
        .chain(std::iter::repeat_n(last, padded_azimuths))
        .collect();

    let mut timestamps = Vec::with_capacity(AZIMUTHS);
    let mut encoders = Vec::with_capacity(AZIMUTHS);
    let mut valid = Vec::with_capacity(AZIMUTHS);
    for (a, row) in azimuth_rows.iter().enumerate() {
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&row[0..8]);
        timestamps.push(i64::from_le_bytes(ts));
        encoders.push(u16::from_le_bytes([row[8], row[9]]));
        valid.push(if a < found { row[10] } else { 0 });
    }

    check_azimuth_timestamps(&timestamps[..found.min(timestamps.len())], time_unit, path)?;

    let image = transpose_bins(&azimuth_rows, range_bins);
    Ok(PolarScan {
        image: PolarImage::from_vec(range_bins, AZIMUTHS, image)?,
        layout,
        meta: Some(AzimuthMeta {
            timestamps,
            time_unit,
            encoders,
            valid,
        }),
        range_resolution_m,
        padded_azimuths,
    })
}

/// Every timestamp positive, each after the one before.
fn check_azimuth_timestamps(timestamps: &[i64], unit: TimeUnit, path: &Path) -> Result<()> {
    let unit = match unit {
        TimeUnit::Nanoseconds => "ns",
        TimeUnit::Microseconds => "µs",
    };
    let bad = |azimuth: usize, found: i64, reason: String| PolarError::BadAzimuthTimestamp {
        path: path.to_path_buf(),
        azimuth,
        found,
        unit,
        reason,
    };
    for (a, &t) in timestamps.iter().enumerate() {
        if t <= 0 {
            let what = if t == 0 { "zero" } else { "negative" };
            return Err(bad(a, t, format!("{what} (blank metadata columns?)")));
        }
        if let Some(&previous) = a.checked_sub(1).and_then(|p| timestamps.get(p)) {
            if t <= previous {
                return Err(bad(
                    a,
                    t,
                    format!("not after azimuth {}'s {previous} {unit}", a - 1),
                ));
            }
        }
    }
    Ok(())
}

/// `out[r * A + a] = rows[a][11 + r]`: azimuth-major rows to the range × azimuth layout,
/// through 16 × 16 tiles held in fixed-size arrays (few bounds checks, cache-friendly).
fn transpose_bins(rows: &[&[u8]], range_bins: usize) -> Vec<u8> {
    const T: usize = 16;
    let azimuths = rows.len();
    let mut out = vec![0u8; range_bins * azimuths];
    let bins: Vec<&[u8]> = rows
        .iter()
        .map(|row| &row[METADATA_COLUMNS..METADATA_COLUMNS + range_bins])
        .collect();
    for (tile_a, tile_rows) in bins.chunks(T).enumerate() {
        let a0 = tile_a * T;
        let mut r0 = 0;
        if tile_rows.len() == T {
            while r0 + T <= range_bins {
                let mut tile = [[0u8; T]; T];
                for (t, src) in tile.iter_mut().zip(tile_rows) {
                    t.copy_from_slice(&src[r0..r0 + T]);
                }
                let out_rows = out[r0 * azimuths..].chunks_exact_mut(azimuths).take(T);
                for (dr, out_row) in out_rows.enumerate() {
                    for (d, t) in out_row[a0..a0 + T].iter_mut().zip(&tile) {
                        *d = t[dr];
                    }
                }
                r0 += T;
            }
        }
        // Ragged edges (the last range bins, or a partial tile of azimuths).
        for r in r0..range_bins {
            let start = r * azimuths + a0;
            for (d, src) in out[start..start + tile_rows.len()]
                .iter_mut()
                .zip(tile_rows)
            {
                *d = src[r];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiled_transpose_handles_ragged_edges() {
        for (azimuths, bins) in [(21usize, 37usize), (16, 16), (32, 48), (5, 3), (400, 3768)] {
            let w = METADATA_COLUMNS + bins;
            let data: Vec<u8> = (0..azimuths * w).map(|i| (i * 31 % 253) as u8).collect();
            let rows: Vec<&[u8]> = data.chunks_exact(w).collect();
            let out = transpose_bins(&rows, bins);
            for r in 0..bins {
                for a in 0..azimuths {
                    assert_eq!(
                        out[r * azimuths + a],
                        rows[a][METADATA_COLUMNS + r],
                        "{azimuths}×{bins}: ({r}, {a})"
                    );
                }
            }
        }
    }
}
