//! Hostile PNGs: headers declaring sizes no layout has (up to 2³¹ − 1 rows), truncated
//! data, and Oxford-form scans whose per-azimuth timestamps are blank or decreasing. Each
//! is a typed error naming the file, before anything of the declared size is allocated.

use std::path::Path;

use radarloc_polar::{
    decode_downsampled, decode_gray8_png, decode_polar_bytes, decode_polar_file, decode_scan_bytes,
    decode_scan_file, encode_gray8_png, read_downsampled, DecodeConfig, PolarError, PolarFile,
    ScanLayout, MAX_GRAY8_PIXELS,
};

/// A PNG whose header declares `width × height` 8-bit grayscale pixels, followed by a
/// small valid zlib stream (one empty stored block) as its only image data: 74 bytes.
fn declared_png(width: u32, height: u32) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().unwrap();
        w.write_chunk(
            png::chunk::IDAT,
            &[
                0x78, 0x01, 0x01, 0x00, 0x00, 0xff, 0xff, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0,
            ],
        )
        .unwrap();
        // Dropping the writer appends IEND.
    }
    out
}

/// An Oxford-form scan (`azimuths` rows × (11 + bins) columns) with the given timestamps.
fn oxford_png(bins: usize, timestamps: &[i64]) -> Vec<u8> {
    let w = 11 + bins;
    let mut px = vec![0u8; timestamps.len() * w];
    for (a, t) in timestamps.iter().enumerate() {
        let row = &mut px[a * w..(a + 1) * w];
        row[0..8].copy_from_slice(&t.to_le_bytes());
        row[8..10].copy_from_slice(&(13 + 14 * a as u16).to_le_bytes());
        row[10] = 255;
        row[11..].fill((a % 200) as u8);
    }
    encode_gray8_png(w, timestamps.len(), &px, Path::new("test")).unwrap()
}

fn robotcar_times(n: usize) -> Vec<i64> {
    (0..n as i64)
        .map(|a| 1_547_131_046_353_776 + 625 * a)
        .collect()
}

#[test]
fn a_74_byte_png_declaring_2_31_rows_is_an_error_not_an_abort() {
    let path = Path::new("radar/1547131046353776.png");
    for (w, h) in [
        (3779, (1u32 << 31) - 1),
        (400, 100_000_000),
        (1 << 20, 1 << 20),
    ] {
        let bytes = declared_png(w, h);
        assert!(bytes.len() <= 80, "{} bytes", bytes.len());
        let config = DecodeConfig::default();
        for err in [
            decode_scan_bytes(&bytes, path, None, &config).unwrap_err(),
            decode_scan_bytes(&bytes, path, Some(ScanLayout::RobotCar), &config).unwrap_err(),
            decode_gray8_png(&bytes, path).unwrap_err(),
            decode_downsampled(&bytes, path, 384, 128).unwrap_err(),
            match decode_polar_bytes(&bytes, path, &config) {
                Err(e) => e,
                Ok(_) => panic!("{w}×{h} accepted"),
            },
        ] {
            assert!(
                matches!(&err, PolarError::UnexpectedSize { path: p, width, height, .. }
                    if p == path && *width == w as usize && *height == h as usize),
                "{w}×{h}: {err}"
            );
            assert!(err.to_string().contains("1547131046353776.png"), "{err}");
        }
    }
}

#[test]
fn the_file_readers_check_the_header_too() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tall.png");
    std::fs::write(&path, declared_png(3779, (1 << 31) - 1)).unwrap();
    let config = DecodeConfig::default();
    assert!(matches!(
        decode_scan_file(&path, None, &config),
        Err(PolarError::UnexpectedSize { .. })
    ));
    assert!(matches!(
        decode_polar_file(&path, &config),
        Err(PolarError::UnexpectedSize { .. })
    ));
    assert!(matches!(
        read_downsampled(&path, 120, 40),
        Err(PolarError::UnexpectedSize { .. })
    ));
}

#[test]
fn a_generic_decode_is_capped() {
    let side = (MAX_GRAY8_PIXELS as f64).sqrt() as u32 + 1;
    let err = decode_gray8_png(&declared_png(side, side), Path::new("big.png")).unwrap_err();
    assert!(
        matches!(&err, PolarError::UnexpectedSize { expected, .. } if expected.contains("at most")),
        "{err}"
    );
}

#[test]
fn truncated_data_with_a_valid_header_is_a_decode_error() {
    let path = Path::new("cut.png");
    let full = oxford_png(3768, &robotcar_times(400));
    for keep in [40, full.len() / 3, full.len() - 3000] {
        let err =
            decode_scan_bytes(&full[..keep], path, None, &DecodeConfig::default()).unwrap_err();
        assert!(
            matches!(&err, PolarError::PngDecode { path: p, .. } if p == path),
            "{keep}: {err}"
        );
    }
    assert!(decode_scan_bytes(&full, path, None, &DecodeConfig::default()).is_ok());
}

#[test]
fn zero_azimuth_timestamps_are_rejected() {
    let path = Path::new("radar/1547131046353776.png");
    let bytes = oxford_png(3768, &[0; 400]);
    let err = decode_scan_bytes(&bytes, path, None, &DecodeConfig::default()).unwrap_err();
    assert!(
        matches!(&err, PolarError::BadAzimuthTimestamp { path: p, azimuth: 0, found: 0, unit: "µs", .. }
            if p == path),
        "{err}"
    );
    assert!(err.to_string().contains("zero"), "{err}");

    // One zero in the middle of MulRan's ns timestamps.
    let mut t: Vec<i64> = (0..400)
        .map(|a| 1_567_410_201_563_630_080 + 625_000 * a)
        .collect();
    t[17] = 0;
    let err =
        decode_scan_bytes(&oxford_png(3360, &t), path, None, &DecodeConfig::default()).unwrap_err();
    assert!(
        matches!(
            &err,
            PolarError::BadAzimuthTimestamp {
                azimuth: 17,
                unit: "ns",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn decreasing_or_repeated_azimuth_timestamps_are_rejected() {
    let path = Path::new("scan.png");
    // (azimuth, repeated instead of decreasing)
    for (a, repeated) in [(250usize, false), (399, true), (1, false)] {
        let mut t = robotcar_times(400);
        t[a] = if repeated { t[a - 1] } else { t[a - 1] - 625 };
        let err = decode_scan_bytes(&oxford_png(3768, &t), path, None, &DecodeConfig::default())
            .unwrap_err();
        assert!(
            matches!(&err, PolarError::BadAzimuthTimestamp { azimuth, found, .. }
                if *azimuth == a && *found == t[a]),
            "{a}: {err}"
        );
        assert!(err.to_string().contains("not after"), "{err}");
    }
    // A 399-azimuth scan is padded with its last timestamp repeated: that is not an error.
    let short = decode_scan_bytes(
        &oxford_png(3768, &robotcar_times(399)),
        path,
        None,
        &DecodeConfig::default(),
    )
    .unwrap();
    assert_eq!(short.padded_azimuths, 1);
}

#[test]
fn only_the_layouts_and_the_two_downsampled_sizes_are_polar_files() {
    let path = Path::new("input.png");
    let config = DecodeConfig::default();
    let image = |w: usize, h: usize| encode_gray8_png(w, h, &vec![9u8; w * h], path).unwrap();
    for (w, h) in [(384, 128), (120, 40)] {
        match decode_polar_bytes(&image(w, h), path, &config).unwrap() {
            PolarFile::Downsampled(img) => assert_eq!((img.width(), img.height()), (w, h)),
            other => panic!("{w}×{h}: {other:?}"),
        }
    }
    match decode_polar_bytes(&image(400, 3360), path, &config).unwrap() {
        PolarFile::Scan(scan) => assert_eq!(scan.layout, ScanLayout::MulranPolar),
        other => panic!("{other:?}"),
    }
    // 399 or 401 azimuths of raw MulRan, 401 rows of RobotCar, other downsampled sizes, a
    // 20 000 × 20 000 header.
    for (w, h) in [
        (399, 3360),
        (401, 3360),
        (3779, 401),
        (384, 127),
        (192, 64),
        (1, 1),
    ] {
        let err = decode_polar_bytes(&image(w, h), path, &config).unwrap_err();
        assert!(
            matches!(&err, PolarError::UnexpectedSize { width, height, expected, .. }
                if (*width, *height) == (w, h) && expected.contains("384×128")),
            "{w}×{h}: {err}"
        );
    }
    assert!(matches!(
        decode_polar_bytes(&declared_png(20_000, 20_000), path, &config),
        Err(PolarError::UnexpectedSize {
            width: 20_000,
            height: 20_000,
            ..
        })
    ));
}
