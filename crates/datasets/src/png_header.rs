//! PNG header checks: size and bit depth of the radar scan layouts, without decoding pixels.

use std::fs::File;
use std::io::{BufRead, BufReader, Cursor, Seek};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DatasetError, Result};

/// Width of the per-azimuth metadata block of the Oxford layout (8 + 2 + 1 bytes).
pub const OXFORD_METADATA_COLUMNS: u32 = 11;
/// MulRan range bins per azimuth.
pub const MULRAN_RANGE_BINS: u32 = 3360;
/// RobotCar range bins per azimuth.
pub const ROBOTCAR_RANGE_BINS: u32 = 3768;
/// Azimuths per full sweep (both radars).
pub const AZIMUTHS: u32 = 400;

/// The radar image layouts the readers accept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RadarImageLayout {
    /// MulRan raw polar: 3360 rows (range bins) × 400 columns (azimuths).
    MulranPolar,
    /// MulRan `polar_oxford_form`: 400 rows × (11 + 3360) columns.
    MulranOxfordForm,
    /// RobotCar: 400 rows (or 399) × (11 + 3768) columns.
    RobotCar,
}

impl RadarImageLayout {
    /// Expected (rows, columns) of a complete scan.
    pub const fn shape(self) -> (u32, u32) {
        match self {
            RadarImageLayout::MulranPolar => (MULRAN_RANGE_BINS, AZIMUTHS),
            RadarImageLayout::MulranOxfordForm => {
                (AZIMUTHS, OXFORD_METADATA_COLUMNS + MULRAN_RANGE_BINS)
            }
            RadarImageLayout::RobotCar => (AZIMUTHS, OXFORD_METADATA_COLUMNS + ROBOTCAR_RANGE_BINS),
        }
    }

    /// Human-readable name.
    pub const fn name(self) -> &'static str {
        match self {
            RadarImageLayout::MulranPolar => "MulRan raw polar",
            RadarImageLayout::MulranOxfordForm => "MulRan polar_oxford_form",
            RadarImageLayout::RobotCar => "RobotCar radar",
        }
    }
}

/// What the header of a PNG says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PngInfo {
    /// Image height.
    pub rows: u32,
    /// Image width.
    pub cols: u32,
}

/// Reads a PNG header (the signature and `IHDR` only: nothing sized by the header is
/// allocated) and checks it is 8-bit grayscale (interlaced or not: both are accepted),
/// returning its size. The pixel data is not read: a truncated file passes.
pub fn read_png_info(path: &Path) -> Result<PngInfo> {
    let file = File::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DatasetError::MissingFile {
            path: path.to_path_buf(),
            what: "radar scan",
        },
        _ => DatasetError::io(path, e),
    })?;
    png_info_from(BufReader::new(file), path)
}

/// [`read_png_info`] on the file's bytes held in memory; `path` is only used in messages.
pub fn png_info_from_bytes(bytes: &[u8], path: &Path) -> Result<PngInfo> {
    png_info_from(Cursor::new(bytes), path)
}

fn png_info_from<R: BufRead + Seek>(input: R, path: &Path) -> Result<PngInfo> {
    let mut decoder = png::Decoder::new(input);
    let info = decoder
        .read_header_info()
        .map_err(|e| DatasetError::BadPng {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Eight {
        return Err(DatasetError::PngFormat {
            path: path.to_path_buf(),
            found: format!(
                "{:?} with {} bits per sample",
                info.color_type, info.bit_depth as u8
            ),
        });
    }
    Ok(PngInfo {
        rows: info.height,
        cols: info.width,
    })
}

/// Checks a radar PNG against `layout`; `allow_short` accepts 399 rows (RobotCar only).
pub(crate) fn check_radar_png(
    path: &Path,
    layout: RadarImageLayout,
    allow_399: bool,
) -> Result<PngInfo> {
    let info = read_png_info(path)?;
    let (rows, cols) = layout.shape();
    let rows_ok = info.rows == rows || (allow_399 && info.rows == rows - 1);
    if !rows_ok || info.cols != cols {
        let expected = if allow_399 {
            format!("{rows} (or {}) rows x {cols} columns", rows - 1)
        } else {
            format!("{rows} rows x {cols} columns")
        };
        return Err(DatasetError::PngSize {
            path: path.to_path_buf(),
            layout: layout.name(),
            expected,
            rows: info.rows,
            cols: info.cols,
        });
    }
    Ok(info)
}
