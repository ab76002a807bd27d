//! 8-bit grayscale PNG reading and atomic writing.

use std::io::{BufRead, BufReader, BufWriter, Cursor, Seek, Write};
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

/// Largest image [`read_gray8_png`] and [`decode_gray8_png`] decode: 64 Mi pixels (e.g.
/// 8192 × 8192, 64 MiB). The radar layouts are about 1.3 Mi pixels; a header declaring more
/// is an error before any pixel buffer is allocated.
pub const MAX_GRAY8_PIXELS: usize = 1 << 26;

/// Reads an 8-bit grayscale PNG file of at most [`MAX_GRAY8_PIXELS`] pixels.
///
/// Any other bit depth or colour type is an error (no silent conversion: a 16-bit or RGB
/// "radar scan" is not a radar scan of the supported sensors).
pub fn read_gray8_png(path: &Path) -> Result<Gray8> {
    read_gray8_png_checked(path, |_, _| Ok(()))
}

/// Decodes an 8-bit grayscale PNG held in memory of at most [`MAX_GRAY8_PIXELS`] pixels;
/// `path` is only used in error messages.
pub fn decode_gray8_png(bytes: &[u8], path: &Path) -> Result<Gray8> {
    decode_gray8_png_checked(bytes, path, |_, _| Ok(()))
}

/// As [`read_gray8_png`], with `check(width, height)` run on the header's size before the
/// pixel buffer is allocated: a caller that knows the sizes it accepts rejects any other
/// one without allocating it. The file is streamed, never read whole into memory.
pub fn read_gray8_png_checked(
    path: &Path,
    check: impl FnOnce(usize, usize) -> Result<()>,
) -> Result<Gray8> {
    let file = std::fs::File::open(path).map_err(|source| PolarError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_from(BufReader::new(file), path, check)
}

/// As [`decode_gray8_png`], with `check(width, height)` run on the header's size before the
/// pixel buffer is allocated (see [`read_gray8_png_checked`]).
pub fn decode_gray8_png_checked(
    bytes: &[u8],
    path: &Path,
    check: impl FnOnce(usize, usize) -> Result<()>,
) -> Result<Gray8> {
    decode_from(Cursor::new(bytes), path, check)
}

fn decode_from<R: BufRead + Seek>(
    input: R,
    path: &Path,
    check: impl FnOnce(usize, usize) -> Result<()>,
) -> Result<Gray8> {
    let png_err = |source| PolarError::PngDecode {
        path: path.to_path_buf(),
        source,
    };
    let mut decoder = png::Decoder::new(input);
    decoder.set_transformations(png::Transformations::IDENTITY);
    // The header alone: nothing sized by it has been allocated yet.
    let (width, height, color_type, bit_depth) = {
        let info = decoder.read_header_info().map_err(png_err)?;
        (
            info.width as usize,
            info.height as usize,
            info.color_type,
            info.bit_depth,
        )
    };
    if color_type != png::ColorType::Grayscale || bit_depth != png::BitDepth::Eight {
        return Err(PolarError::UnsupportedPixelFormat {
            path: path.to_path_buf(),
            bit_depth: bit_depth as u8,
            color_type: format!("{color_type:?}"),
        });
    }
    check(width, height)?;
    if width.saturating_mul(height) > MAX_GRAY8_PIXELS {
        return Err(PolarError::UnexpectedSize {
            path: path.to_path_buf(),
            width,
            height,
            expected: format!("at most {MAX_GRAY8_PIXELS} pixels"),
        });
    }
    let mut reader = decoder.read_info().map_err(png_err)?;
    let size = reader
        .output_buffer_size()
        .filter(|&n| n == width * height)
        .ok_or_else(|| PolarError::InvalidInput {
            what: path.display().to_string(),
            reason: format!("an 8-bit grayscale {width}×{height} PNG of unexpected buffer size"),
        })?;
    let mut pixels = vec![0u8; size];
    let frame = reader.next_frame(&mut pixels).map_err(png_err)?;
    if frame.line_size != width || frame.width as usize != width || frame.height as usize != height
    {
        return Err(PolarError::InvalidInput {
            what: path.display().to_string(),
            reason: format!(
                "decoded frame {}×{} (line size {}) does not match the header's {width}×{height}",
                frame.width, frame.height, frame.line_size
            ),
        });
    }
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

/// Writes an 8-bit grayscale PNG atomically and durably: the image goes to a temporary file
/// in the destination's directory, which is flushed to disk, renamed over `path`, and the
/// directory flushed too. A reader never sees a half-written file, an interrupted write
/// leaves no file at `path`, and a power loss after the return cannot lose it.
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
    tmp.as_file().sync_all().map_err(io_err)?;
    tmp.persist(path).map_err(|e| io_err(e.error))?;
    // The rename itself is durable once the folder is flushed (where it opens as a file).
    #[cfg(unix)]
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|source| PolarError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    Ok(())
}

/// Writes a [`PolarImage`] atomically (width = azimuths, height = range bins).
pub fn write_polar_png_atomic(path: &Path, image: &PolarImage<u8>) -> Result<()> {
    write_gray_png_atomic(path, image.width(), image.height(), image.data())
}

/// Reads a downsampled image (e.g. `polar_384_128/<t>.png`) and checks its size: `width`
/// azimuths × `height` range bins. Any other size is an error before its pixels are
/// allocated.
pub fn read_downsampled(path: &Path, width: usize, height: usize) -> Result<PolarImage<u8>> {
    let img = read_gray8_png_checked(path, |w, h| {
        downsampled_size_check(path, w, h, width, height)
    })?;
    PolarImage::from_vec(height, width, img.pixels)
}

/// [`read_downsampled`] on a PNG held in memory; `path` is only used in messages.
pub fn decode_downsampled(
    bytes: &[u8],
    path: &Path,
    width: usize,
    height: usize,
) -> Result<PolarImage<u8>> {
    let img = decode_gray8_png_checked(bytes, path, |w, h| {
        downsampled_size_check(path, w, h, width, height)
    })?;
    PolarImage::from_vec(height, width, img.pixels)
}

fn downsampled_size_check(
    path: &Path,
    found_width: usize,
    found_height: usize,
    width: usize,
    height: usize,
) -> Result<()> {
    if (found_width, found_height) == (width, height) {
        return Ok(());
    }
    Err(PolarError::UnexpectedSize {
        path: path.to_path_buf(),
        width: found_width,
        height: found_height,
        expected: format!("{width}×{height} (a downsampled polar image)"),
    })
}
