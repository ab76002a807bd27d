//! 8-bit grayscale PNG reading and atomic writing.

use std::io::{BufWriter, Cursor, Write};
use std::path::Path;

use crate::error::{PolarError, Result};
use crate::image::PolarImage;

/// A decoded 8-bit grayscale PNG, row-major (`width` pixels per row).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gray8 {
    /// Pixels per row.
    pub width: usize,
    /// Number of rows.
    pub height: usize,
    /// `width * height` pixels.
    pub pixels: Vec<u8>,
}

/// Reads an 8-bit grayscale PNG file.
///
/// Any other bit depth or colour type is an error (no silent conversion: a 16-bit or RGB
/// "radar scan" is not a radar scan of the supported sensors).
pub fn read_gray8_png(path: &Path) -> Result<Gray8> {
    let bytes = std::fs::read(path).map_err(|source| PolarError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_gray8_png(&bytes, path)
}

/// Decodes an 8-bit grayscale PNG held in memory; `path` is only used in error messages.
pub fn decode_gray8_png(bytes: &[u8], path: &Path) -> Result<Gray8> {
    let png_err = |source| PolarError::PngDecode {
        path: path.to_path_buf(),
        source,
    };
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(png_err)?;
    let (color_type, bit_depth) = {
        let info = reader.info();
        (info.color_type, info.bit_depth)
    };
    if color_type != png::ColorType::Grayscale || bit_depth != png::BitDepth::Eight {
        return Err(PolarError::UnsupportedPixelFormat {
            path: path.to_path_buf(),
            bit_depth: bit_depth as u8,
            color_type: format!("{color_type:?}"),
        });
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| PolarError::InvalidInput {
            what: path.display().to_string(),
            reason: "PNG dimensions overflow the address space".into(),
        })?;
    let mut pixels = vec![0u8; size];
    let frame = reader.next_frame(&mut pixels).map_err(png_err)?;
    let width = frame.width as usize;
    let height = frame.height as usize;
    if frame.line_size != width || width * height > pixels.len() {
        return Err(PolarError::InvalidInput {
            what: path.display().to_string(),
            reason: format!(
                "decoded line size {} does not match width {width}",
                frame.line_size
            ),
        });
    }
    pixels.truncate(width * height);
    Ok(Gray8 {
        width,
        height,
        pixels,
    })
}

/// Encodes `pixels` (`width × height`, row-major) as an 8-bit grayscale PNG.
pub fn encode_gray8_png(
    width: usize,
    height: usize,
    pixels: &[u8],
    path: &Path,
) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    write_gray8_png_to(&mut out, width, height, pixels, path)?;
    Ok(out)
}

fn write_gray8_png_to<W: Write>(
    w: W,
    width: usize,
    height: usize,
    pixels: &[u8],
    path: &Path,
) -> Result<()> {
    let expected = width.saturating_mul(height);
    if pixels.len() != expected || width == 0 || height == 0 {
        return Err(PolarError::ShapeMismatch {
            what: format!("{} ({width}×{height} grayscale PNG)", path.display()),
            expected,
            found: pixels.len(),
        });
    }
    let too_big = |_| PolarError::InvalidInput {
        what: path.display().to_string(),
        reason: format!("{width}×{height} is too large for a PNG"),
    };
    let w32 = u32::try_from(width).map_err(too_big)?;
    let h32 = u32::try_from(height).map_err(too_big)?;
    let enc_err = |source| PolarError::PngEncode {
        path: path.to_path_buf(),
        source,
    };
    let mut encoder = png::Encoder::new(w, w32, h32);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(enc_err)?;
    writer.write_image_data(pixels).map_err(enc_err)?;
    writer.finish().map_err(enc_err)
}

/// Writes an 8-bit grayscale PNG atomically: the image goes to a temporary file in the
/// destination's directory, which is then renamed over `path`. A reader never sees a
/// half-written file, and an interrupted write leaves no file at `path`.
pub fn write_gray_png_atomic(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[u8],
) -> Result<()> {
    let io_err = |source| PolarError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut builder = tempfile::Builder::new();
    builder.prefix(".tmp-").suffix(".png");
    // Temporary files are private (0600) by default; the final image is an ordinary
    // file (0644 less the umask).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    let tmp = builder.tempfile_in(dir).map_err(io_err)?;
    {
        let mut buf = BufWriter::new(tmp.as_file());
        write_gray8_png_to(&mut buf, width, height, pixels, path)?;
        buf.flush().map_err(io_err)?;
    }
    tmp.persist(path).map_err(|e| io_err(e.error))?;
    Ok(())
}

/// Writes a [`PolarImage`] atomically (width = azimuths, height = range bins).
pub fn write_polar_png_atomic(path: &Path, image: &PolarImage<u8>) -> Result<()> {
    write_gray_png_atomic(path, image.width(), image.height(), image.data())
}

/// Reads a downsampled image (e.g. `polar_384_128/<t>.png`) and checks its size: `width`
/// azimuths × `height` range bins.
pub fn read_downsampled(path: &Path, width: usize, height: usize) -> Result<PolarImage<u8>> {
    let img = read_gray8_png(path)?;
    if img.width != width || img.height != height {
        return Err(PolarError::UnexpectedSize {
            path: path.to_path_buf(),
            width: img.width,
            height: img.height,
            expected: format!("{width}×{height} (a downsampled polar image)"),
        });
    }
    PolarImage::from_vec(height, width, img.pixels)
}
