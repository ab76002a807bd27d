//! `show_scan`: render one polar radar scan as a Cartesian (bird's-eye) PNG.
//!
//! The input layout is recognised from the image size: raw MulRan polar (400 × 3360),
//! MulRan `polar_oxford_form` (3371 × 400), RobotCar (3779 × 400; 399 rows are padded or
//! rejected per [`DecodeConfig`]), or one of the two downsampled range × azimuth sizes
//! (384 × 128 of `polar_384_128/`, 120 × 40 of `polar_120_40/`), whose source dataset
//! (`source_hint`) gives its range resolution and azimuth direction. Any other size is an
//! error naming the file and the sizes accepted, before the pixels are allocated.
//!
//! Orientation: see [`radarloc_polar::render_cartesian`] — the sensor sits at the centre,
//! angle 0 points up (or along +x), MulRan azimuths grow counter-clockwise and RobotCar
//! azimuths clockwise, so the picture is the scene seen from above.

use std::path::{Path, PathBuf};

use serde::Serialize;

use radarloc_polar::{
    decode_polar_file, render_cartesian, write_polar_png_atomic, PolarFile, PolarGeometry,
    PolarImage,
};
pub use radarloc_polar::{AzimuthZero, CartesianConfig, DecodeConfig, ScanLayout};

use crate::error::Result;

/// Options of [`show_scan`].
#[derive(Debug, Clone, PartialEq)]
pub struct ShowScanOptions {
    /// The scan PNG.
    pub file: PathBuf,
    /// The Cartesian PNG to write (atomically).
    pub out: PathBuf,
    /// Output size, range, orientation, gain.
    pub cartesian: CartesianConfig,
    /// Decoding options (range resolutions, 399-azimuth policy).
    pub decode: DecodeConfig,
    /// Dataset a downsampled image was made from (`MulranPolar` or `RobotCar`); ignored for
    /// raw scans, whose layout is recognised from their size.
    pub source_hint: ScanLayout,
}

/// What [`show_scan`] rendered.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShowScanSummary {
    /// Input file.
    pub file: PathBuf,
    /// Recognised layout (`mulran_polar`, `mulran_oxford_form`, `robotcar`, or
    /// `downsampled`).
    pub layout: String,
    /// Range bins × azimuths of the polar image.
    pub range_bins: usize,
    /// Azimuths of the polar image.
    pub azimuths: usize,
    /// Metres per range bin used.
    pub range_resolution_m: f64,
    /// Half-width of the rendered square, m.
    pub max_range_m: f64,
    /// Written file.
    pub out: PathBuf,
    /// Output width = height, pixels.
    pub size_px: usize,
    /// Azimuths added by padding (399-azimuth scans).
    pub padded_azimuths: usize,
}

/// Decodes `options.file` (any supported layout), renders it and writes the PNG.
pub fn show_scan(options: &ShowScanOptions) -> Result<ShowScanSummary> {
    let (image, geometry, layout, padded) = load_polar(&options.file, options)?;
    let view = render_cartesian(&image, &geometry, &options.cartesian)?;
    write_polar_png_atomic(&options.out, &view)?;
    let full_range = image.range_bins() as f64 * geometry.range_resolution_m;
    Ok(ShowScanSummary {
        file: options.file.clone(),
        layout,
        range_bins: image.range_bins(),
        azimuths: image.azimuths(),
        range_resolution_m: geometry.range_resolution_m,
        max_range_m: options.cartesian.max_range_m.unwrap_or(full_range),
        out: options.out.clone(),
        size_px: view.width(),
        padded_azimuths: padded,
    })
}

fn load_polar(
    path: &Path,
    options: &ShowScanOptions,
) -> Result<(PolarImage<u8>, PolarGeometry, String, usize)> {
    Ok(match decode_polar_file(path, &options.decode)? {
        PolarFile::Scan(scan) => {
            let layout = scan.layout.name().to_owned();
            let geometry = scan.geometry();
            (scan.image, geometry, layout, scan.padded_azimuths)
        }
        PolarFile::Downsampled(image) => {
            let geometry = PolarGeometry::downsampled(
                options.source_hint,
                image.range_bins(),
                image.azimuths(),
                &options.decode,
            );
            (image, geometry, "downsampled".to_owned(), 0)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use radarloc_polar::{read_gray8_png, write_gray_png_atomic};

    fn options(file: PathBuf, out: PathBuf) -> ShowScanOptions {
        ShowScanOptions {
            file,
            out,
            cartesian: CartesianConfig {
                size_px: 64,
                ..CartesianConfig::default()
            },
            decode: DecodeConfig::default(),
            source_hint: ScanLayout::MulranPolar,
        }
    }

    #[test]
    fn renders_raw_and_downsampled_scans() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        // Raw MulRan polar: a bright ring at range bin 1000 (≈ 59.5 m of 200 m).
        let raw = dir.path().join("raw.png");
        let mut px = vec![0u8; 3360 * 400];
        px[1000 * 400..1001 * 400].fill(200);
        write_gray_png_atomic(&raw, 400, 3360, &px)?;
        let out = dir.path().join("raw_view.png");
        let summary = show_scan(&options(raw.clone(), out.clone()))?;
        assert_eq!(summary.layout, "mulran_polar");
        assert_eq!((summary.range_bins, summary.azimuths), (3360, 400));
        assert!((summary.max_range_m - 200.0).abs() < 1e-9);
        let view = read_gray8_png(&out)?;
        assert_eq!((view.width, view.height), (64, 64));
        assert!(view.pixels.iter().any(|&v| v > 0));

        // A 384×128 downsampled image is recognised as such.
        let small = dir.path().join("small.png");
        write_gray_png_atomic(&small, 384, 128, &vec![9u8; 384 * 128])?;
        let summary = show_scan(&options(small, dir.path().join("small_view.png")))?;
        assert_eq!(summary.layout, "downsampled");
        assert!((summary.range_resolution_m - 200.0 / 128.0).abs() < 1e-9);
        Ok(())
    }

    #[test]
    fn missing_input_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.png");
        let err = show_scan(&options(missing, dir.path().join("o.png"))).unwrap_err();
        assert!(err.to_string().contains("missing.png"), "{err}");
        assert!(!dir.path().join("o.png").exists());
    }
}
