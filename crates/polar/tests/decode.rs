//! Decoders on small synthetic PNGs written in the real layouts into temp dirs, one test
//! per bad-input class.

use std::path::{Path, PathBuf};

use radarloc_polar::{
    decode_mulran_oxford_form, decode_mulran_polar, decode_robotcar, decode_scan_file,
    read_downsampled, write_gray_png_atomic, DecodeConfig, MissingAzimuthPolicy, PolarError,
    ScanLayout, TimeUnit,
};

fn pattern(r: usize, a: usize) -> u8 {
    ((r * 7 + a * 3) % 251) as u8
}

/// Raw MulRan polar: 3360 rows (range) × 400 columns (azimuth).
fn write_mulran_raw(path: &Path) {
    let mut px = vec![0u8; 3360 * 400];
    for r in 0..3360 {
        for a in 0..400 {
            px[r * 400 + a] = pattern(r, a);
        }
    }
    write_gray_png_atomic(path, 400, 3360, &px).unwrap();
}

/// Oxford form: `azimuths` rows × (11 + bins) columns, timestamp `t0 + a·dt`, encoder
/// `enc0 + 14a`, valid 255, bins = pattern(r, a).
fn write_oxford_form(path: &Path, azimuths: usize, bins: usize, t0: i64, dt: i64, enc0: u16) {
    let w = 11 + bins;
    let mut px = vec![0u8; azimuths * w];
    for a in 0..azimuths {
        let row = &mut px[a * w..(a + 1) * w];
        row[0..8].copy_from_slice(&(t0 + a as i64 * dt).to_le_bytes());
        row[8..10].copy_from_slice(&(enc0 + 14 * a as u16).to_le_bytes());
        row[10] = 255;
        for r in 0..bins {
            row[11 + r] = pattern(r, a);
        }
    }
    write_gray_png_atomic(path, w, azimuths, &px).unwrap();
}

fn write_png_raw(path: &Path, w: u32, h: u32, color: png::ColorType, depth: png::BitDepth) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(color);
    enc.set_depth(depth);
    let bytes_per_px = match (color, depth) {
        (png::ColorType::Grayscale, png::BitDepth::Sixteen) => 2,
        (png::ColorType::Rgb, png::BitDepth::Eight) => 3,
        (png::ColorType::Grayscale, png::BitDepth::Eight) => 1,
        _ => unreachable!("test helper"),
    };
    let data = vec![7u8; (w * h) as usize * bytes_per_px];
    let mut writer = enc.write_header().unwrap();
    writer.write_image_data(&data).unwrap();
    writer.finish().unwrap();
}

fn tmp() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().to_path_buf();
    (dir, p)
}

#[test]
fn raw_mulran_polar_is_read_as_range_by_azimuth() {
    let (_d, dir) = tmp();
    let path = dir.join("1567410201812840928.png");
    write_mulran_raw(&path);
    let scan = decode_mulran_polar(&path, &DecodeConfig::default()).unwrap();
    assert_eq!(scan.layout, ScanLayout::MulranPolar);
    assert_eq!(
        (scan.image.range_bins(), scan.image.azimuths()),
        (3360, 400)
    );
    assert!(scan.meta.is_none());
    for (r, a) in [(0, 0), (0, 399), (3359, 0), (1234, 321)] {
        assert_eq!(scan.image.get(r, a), Some(pattern(r, a)));
    }
    assert!((scan.range_resolution_m - 0.059_523_8).abs() < 1e-7);
    // Detection from the size gives the same scan.
    let auto = decode_scan_file(&path, None, &DecodeConfig::default()).unwrap();
    assert_eq!(auto, scan);
}

#[test]
fn mulran_oxford_form_is_transposed_with_ns_metadata() {
    let (_d, dir) = tmp();
    let path = dir.join("a.png");
    write_oxford_form(&path, 400, 3360, 1_567_410_201_563_630_080, 625_000, 7);
    let scan = decode_mulran_oxford_form(&path, &DecodeConfig::default()).unwrap();
    assert_eq!(scan.layout, ScanLayout::MulranOxfordForm);
    assert_eq!(
        (scan.image.range_bins(), scan.image.azimuths()),
        (3360, 400)
    );
    for (r, a) in [(0, 0), (0, 399), (3359, 0), (2000, 17)] {
        assert_eq!(
            scan.image.get(r, a),
            Some(pattern(r, a)),
            "pixel ({r}, {a})"
        );
    }
    let meta = scan.meta.unwrap();
    assert_eq!(meta.time_unit, TimeUnit::Nanoseconds);
    assert_eq!(meta.timestamps[0], 1_567_410_201_563_630_080);
    assert_eq!(
        meta.timestamps[399],
        1_567_410_201_563_630_080 + 399 * 625_000
    );
    assert_eq!(meta.encoders[1], 21);
    assert_eq!(meta.encoders[399], 5593);
    assert!(meta.valid.iter().all(|&v| v == 255));
    assert_eq!(scan.padded_azimuths, 0);
}

#[test]
fn robotcar_scan_has_us_metadata_and_3768_bins() {
    let (_d, dir) = tmp();
    let path = dir.join("1547131046353776.png");
    write_oxford_form(&path, 400, 3768, 1_547_131_046_353_776, 625, 13);
    let scan = decode_robotcar(&path, &DecodeConfig::default()).unwrap();
    assert_eq!(scan.layout, ScanLayout::RobotCar);
    assert_eq!(
        (scan.image.range_bins(), scan.image.azimuths()),
        (3768, 400)
    );
    assert_eq!(scan.image.get(3767, 399), Some(pattern(3767, 399)));
    let meta = scan.meta.unwrap();
    assert_eq!(meta.time_unit, TimeUnit::Microseconds);
    assert_eq!(meta.timestamps[0], 1_547_131_046_353_776);
    assert_eq!(meta.encoders[399], 5599);
    assert_eq!(scan.range_resolution_m, 0.0432);
}

#[test]
fn robotcar_with_399_azimuths_is_padded_by_repeating_the_last() {
    let (_d, dir) = tmp();
    let path = dir.join("short.png");
    write_oxford_form(&path, 399, 3768, 1_000_000, 625, 13);
    let scan = decode_robotcar(&path, &DecodeConfig::default()).unwrap();
    assert_eq!(scan.padded_azimuths, 1);
    assert_eq!(scan.image.azimuths(), 400);
    for r in [0, 100, 3767] {
        assert_eq!(scan.image.get(r, 399), Some(pattern(r, 398)));
        assert_eq!(scan.image.get(r, 398), Some(pattern(r, 398)));
    }
    let meta = scan.meta.unwrap();
    assert_eq!(meta.timestamps.len(), 400);
    assert_eq!(meta.timestamps[399], meta.timestamps[398]);
    assert_eq!(meta.valid[398], 255);
    assert_eq!(meta.valid[399], 0, "the padded azimuth is marked invalid");
}

#[test]
fn robotcar_with_399_azimuths_is_rejected_when_configured() {
    let (_d, dir) = tmp();
    let path = dir.join("short.png");
    write_oxford_form(&path, 399, 3768, 1_000_000, 625, 13);
    let cfg = DecodeConfig {
        missing_azimuth_policy: MissingAzimuthPolicy::Reject,
        ..DecodeConfig::default()
    };
    let err = decode_robotcar(&path, &cfg).unwrap_err();
    match &err {
        PolarError::MissingAzimuths {
            path: p,
            found,
            expected,
        } => {
            assert_eq!(p, &path);
            assert_eq!((*found, *expected), (399, 400));
        }
        other => panic!("expected MissingAzimuths, got {other:?}"),
    }
    assert!(err.to_string().contains("short.png"), "{err}");
}

#[test]
fn layout_names_match_their_serde_names() {
    for layout in [
        ScanLayout::MulranPolar,
        ScanLayout::MulranOxfordForm,
        ScanLayout::RobotCar,
    ] {
        let json = serde_json::to_string(&layout).unwrap();
        assert_eq!(json, format!("\"{}\"", layout.name()));
        assert_eq!(layout.to_string(), layout.name());
    }
    assert_eq!(ScanLayout::detect(3779, 400), Some(ScanLayout::RobotCar));
    assert_eq!(
        ScanLayout::detect(3371, 399),
        Some(ScanLayout::MulranOxfordForm)
    );
    assert_eq!(ScanLayout::detect(400, 3360), Some(ScanLayout::MulranPolar));
    assert_eq!(ScanLayout::detect(400, 3359), None);
    assert_eq!(ScanLayout::detect(384, 128), None);
}

#[test]
fn policy_is_read_from_config_text() {
    let cfg: DecodeConfig = toml::from_str("missing_azimuth_policy = \"reject\"").unwrap();
    assert_eq!(cfg.missing_azimuth_policy, MissingAzimuthPolicy::Reject);
    assert_eq!(cfg.robotcar_range_resolution_m, 0.0432);
    assert!(toml::from_str::<DecodeConfig>("missing_azimuth = \"reject\"").is_err());
}

#[test]
fn wrong_sizes_name_the_file_and_the_size_found() {
    let (_d, dir) = tmp();
    // 398 azimuths: not a dropped packet we pad.
    let short = dir.join("398.png");
    write_oxford_form(&short, 398, 3768, 0, 625, 13);
    // A raw MulRan image with a wrong number of range bins.
    let bins = dir.join("bins.png");
    write_gray_png_atomic(&bins, 400, 3000, &vec![1u8; 400 * 3000]).unwrap();
    for (path, w, h) in [(&short, 3779, 398), (&bins, 400, 3000)] {
        let err = decode_scan_file(path, None, &DecodeConfig::default()).unwrap_err();
        match &err {
            PolarError::UnexpectedSize {
                path: p,
                width,
                height,
                ..
            } => {
                assert_eq!(p, path);
                assert_eq!((*width, *height), (w, h));
            }
            other => panic!("expected UnexpectedSize, got {other:?}"),
        }
        let msg = err.to_string();
        assert!(msg.contains(&format!("{w}×{h}")), "{msg}");
    }
    // A valid MulRan raw scan read as a RobotCar scan is a size error too.
    let raw = dir.join("raw.png");
    write_mulran_raw(&raw);
    assert!(matches!(
        decode_robotcar(&raw, &DecodeConfig::default()),
        Err(PolarError::UnexpectedSize {
            width: 400,
            height: 3360,
            ..
        })
    ));
}

#[test]
fn wrong_bit_depth_or_colour_type_is_rejected() {
    let (_d, dir) = tmp();
    let deep = dir.join("deep.png");
    write_png_raw(
        &deep,
        400,
        3360,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
    );
    let rgb = dir.join("rgb.png");
    write_png_raw(&rgb, 400, 3360, png::ColorType::Rgb, png::BitDepth::Eight);
    for (path, depth) in [(&deep, 16), (&rgb, 8)] {
        let err = decode_mulran_polar(path, &DecodeConfig::default()).unwrap_err();
        match &err {
            PolarError::UnsupportedPixelFormat {
                path: p, bit_depth, ..
            } => {
                assert_eq!(p, path);
                assert_eq!(*bit_depth, depth);
            }
            other => panic!("expected UnsupportedPixelFormat, got {other:?}"),
        }
    }
}

#[test]
fn missing_truncated_and_non_png_files_are_typed_errors() {
    let (_d, dir) = tmp();
    let missing = dir.join("missing.png");
    let err = decode_mulran_polar(&missing, &DecodeConfig::default()).unwrap_err();
    assert!(
        matches!(&err, PolarError::Io { path, .. } if path == &missing),
        "{err:?}"
    );
    assert!(err.to_string().contains("missing.png"));

    let good = dir.join("good.png");
    write_mulran_raw(&good);
    let bytes = std::fs::read(&good).unwrap();
    let truncated = dir.join("truncated.png");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let text = dir.join("text.png");
    std::fs::write(&text, "timestamp,x,y\n").unwrap();
    for path in [&truncated, &text] {
        let err = decode_mulran_polar(path, &DecodeConfig::default()).unwrap_err();
        assert!(
            matches!(&err, PolarError::PngDecode { path: p, .. } if p == path),
            "{path:?}: {err:?}"
        );
    }
}

#[test]
fn invalid_decode_config_is_rejected() {
    let (_d, dir) = tmp();
    let path = dir.join("raw.png");
    write_mulran_raw(&path);
    let cfg = DecodeConfig {
        mulran_range_resolution_m: f64::NAN,
        ..DecodeConfig::default()
    };
    assert!(matches!(
        decode_mulran_polar(&path, &cfg),
        Err(PolarError::InvalidConfig {
            field: "mulran_range_resolution_m",
            ..
        })
    ));
}

#[test]
fn atomic_png_write_round_trips_and_leaves_no_temp_files() {
    let (_d, dir) = tmp();
    let path = dir.join("polar_384_128").join("x.png");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let px: Vec<u8> = (0..384 * 128).map(|i| (i % 256) as u8).collect();
    write_gray_png_atomic(&path, 384, 128, &px).unwrap();
    // Overwriting works too.
    write_gray_png_atomic(&path, 384, 128, &px).unwrap();
    let back = read_downsampled(&path, 384, 128).unwrap();
    assert_eq!(back.data(), &px[..]);
    assert_eq!((back.width(), back.height()), (384, 128));
    let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("x.png")]);

    // Reading it back with the other size is an error naming the file.
    let err = read_downsampled(&path, 120, 40).unwrap_err();
    assert!(
        matches!(&err, PolarError::UnexpectedSize { path: p, width: 384, height: 128, .. } if p == &path)
    );
}

#[test]
fn atomic_png_write_rejects_bad_buffers_and_missing_folders() {
    let (_d, dir) = tmp();
    let path = dir.join("bad.png");
    let err = write_gray_png_atomic(&path, 10, 10, &[0u8; 99]).unwrap_err();
    assert!(matches!(
        err,
        PolarError::ShapeMismatch {
            expected: 100,
            found: 99,
            ..
        }
    ));
    assert!(!path.exists());
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        0,
        "no temp file left"
    );

    let nowhere = dir.join("no/such/dir/x.png");
    let err = write_gray_png_atomic(&nowhere, 2, 2, &[0u8; 4]).unwrap_err();
    assert!(matches!(err, PolarError::Io { path, .. } if path == nowhere));
}

#[cfg(unix)]
#[test]
fn atomically_written_pngs_are_readable_by_others() {
    use std::os::unix::fs::PermissionsExt;
    let (_d, dir) = tmp();
    let path = dir.join("x.png");
    write_gray_png_atomic(&path, 2, 2, &[1, 2, 3, 4]).unwrap();
    let mode = std::fs::metadata(&path).unwrap().permissions().mode();
    assert_eq!(mode & 0o044, 0o044 & !umask(), "mode {mode:o}");
}

#[cfg(unix)]
fn umask() -> u32 {
    // The group/other read bits a freshly created ordinary file gets.
    let (_d, dir) = tmp();
    let probe = dir.join("probe");
    std::fs::write(&probe, b"").unwrap();
    use std::os::unix::fs::PermissionsExt;
    !std::fs::metadata(&probe).unwrap().permissions().mode() & 0o777
}
