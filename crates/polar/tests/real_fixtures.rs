//! Conformance on the real scans in `real/` of the fixture folder (see `radarloc-fixtures`):
//! skipped with a message when they are absent, a failure when CI is set.

mod common;

use radarloc_polar::{
    decode_scan_file, render_cartesian, CartesianConfig, DecodeConfig, PolarScan, ScanLayout,
    TimeUnit,
};

/// Every fixture this crate's tests read (these and `opencv_parity`'s).
#[test]
fn fixtures_present() {
    let opencv: Vec<String> = common::OPENCV_IMAGES
        .iter()
        .map(|&(kind, stamp, w, h)| format!("opencv/{}", common::opencv_name(kind, stamp, w, h)))
        .collect();
    let mut files = vec![
        common::MULRAN_POLAR,
        common::MULRAN_OXFORD_FORM,
        common::ROBOTCAR_DIR,
        "opencv/golden.json",
    ];
    files.extend(opencv.iter().map(String::as_str));
    radarloc_fixtures::assert_present(&files);
}

fn stamp_of(path: &std::path::Path) -> anyhow::Result<i64> {
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .ok_or_else(|| anyhow::anyhow!("{}: no file stem", path.display()))?;
    Ok(stem.parse()?)
}

fn check_encoders(scan: &PolarScan, first: u16) {
    let meta = scan.meta.as_ref().expect("Oxford form has metadata");
    assert_eq!(meta.encoders.len(), 400);
    for (i, &e) in meta.encoders.iter().enumerate() {
        assert_eq!(e, first + 14 * i as u16, "encoder of azimuth {i}");
    }
    assert!(meta.valid.iter().all(|&v| v == 255));
    assert!(
        meta.timestamps.windows(2).all(|w| w[0] < w[1]),
        "per-azimuth timestamps increase"
    );
}

#[test]
fn mulran_scan_sizes_metadata_and_transpose() -> anyhow::Result<()> {
    let Some(fx) = radarloc_fixtures::root() else {
        return Ok(());
    };
    let cfg = DecodeConfig::default();
    let raw_path = common::mulran_polar(&fx);
    let oxf_path = common::mulran_oxford_form(&fx);
    let raw = decode_scan_file(&raw_path, None, &cfg)?;
    let oxf = decode_scan_file(&oxf_path, None, &cfg)?;
    assert_eq!(raw.layout, ScanLayout::MulranPolar);
    assert_eq!(oxf.layout, ScanLayout::MulranOxfordForm);
    assert_eq!((raw.image.range_bins(), raw.image.azimuths()), (3360, 400));
    assert_eq!((oxf.image.range_bins(), oxf.image.azimuths()), (3360, 400));

    check_encoders(&oxf, 7);
    let meta = oxf.meta.as_ref().expect("metadata");
    assert_eq!(meta.encoders[399], 5593);
    assert_eq!(meta.time_unit, TimeUnit::Nanoseconds);
    // MulRan names files by the end of the sweep: last azimuth ≈ file name (ns), and the
    // sweep lasts ≈ 250 ms.
    let name = stamp_of(&oxf_path)?;
    let last = meta.timestamps[399];
    eprintln!(
        "MulRan: file name {name}, last azimuth {last}, first {}",
        meta.timestamps[0]
    );
    assert!(
        (last - name).abs() < 1_000_000,
        "last {last} vs name {name}"
    );
    let sweep = last - meta.timestamps[0];
    assert!(
        (200_000_000..300_000_000).contains(&sweep),
        "sweep {sweep} ns"
    );

    // The raw image is exactly the transpose of the Oxford-form data block.
    assert_eq!(raw.image, oxf.image);
    Ok(())
}

#[test]
fn robotcar_scan_sizes_and_metadata() -> anyhow::Result<()> {
    let Some(fx) = radarloc_fixtures::root() else {
        return Ok(());
    };
    let mut paths: Vec<_> = std::fs::read_dir(common::robotcar_dir(&fx))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    paths.sort();
    assert_eq!(paths.len(), 3);
    let mut previous_end = i64::MIN;
    for path in &paths {
        let scan = decode_scan_file(path, None, &DecodeConfig::default())?;
        assert_eq!(scan.layout, ScanLayout::RobotCar);
        assert_eq!(
            (scan.image.range_bins(), scan.image.azimuths()),
            (3768, 400)
        );
        assert_eq!(scan.padded_azimuths, 0);
        check_encoders(&scan, 13);
        let meta = scan.meta.as_ref().expect("metadata");
        assert_eq!(meta.encoders[399], 5599);
        assert_eq!(meta.time_unit, TimeUnit::Microseconds);
        // RobotCar names files by the first azimuth (µs).
        assert_eq!(meta.timestamps[0], stamp_of(path)?);
        let sweep = meta.timestamps[399] - meta.timestamps[0];
        assert!((200_000..300_000).contains(&sweep), "sweep {sweep} µs");
        assert!(
            meta.timestamps[0] > previous_end,
            "consecutive scans do not overlap"
        );
        previous_end = meta.timestamps[399];
    }
    Ok(())
}

#[test]
fn both_mulran_layouts_render_the_same_cartesian_view() -> anyhow::Result<()> {
    let Some(fx) = radarloc_fixtures::root() else {
        return Ok(());
    };
    let cfg = DecodeConfig::default();
    let raw = decode_scan_file(&common::mulran_polar(&fx), None, &cfg)?;
    let oxf = decode_scan_file(&common::mulran_oxford_form(&fx), None, &cfg)?;
    // Without metadata azimuth a is centred at (a + ½)·0.9°, which is what the encoders
    // (7 + 14a of 5600) say: the two renderings must agree.
    let (g_raw, g_oxf) = (raw.geometry(), oxf.geometry());
    assert!((g_raw.first_azimuth_rad - g_oxf.first_azimuth_rad).abs() < 1e-12);
    let view = CartesianConfig {
        size_px: 256,
        ..CartesianConfig::default()
    };
    let a = render_cartesian(&raw.image, &g_raw, &view)?;
    let b = render_cartesian(&oxf.image, &g_oxf, &view)?;
    assert_eq!(a, b);
    assert!(a.data().iter().any(|&v| v > 0), "the view is not empty");
    Ok(())
}
