//! One test per bad-input class: every one is a typed error naming the file (and line),
//! never a panic.

mod common;

use common::{write_gray16_png, write_gray_png, MulranTree, RobotCarTree, INS_HEADER};
use radarloc_datasets::{
    read_ouster_bin, read_velodyne_planar_bin, DatasetError, MulranSequence, RobotCarConfig,
    RobotCarTraversal, Sensor, ShortScanPolicy,
};

const T0: i64 = 1_566_279_795_000_000_000;
const TU: i64 = 1_547_131_046_353_776;

#[test]
fn missing_folder() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let absent = tmp.path().join("Sejong01");
    let err = MulranSequence::open(&absent).unwrap_err();
    assert!(
        matches!(&err, DatasetError::MissingDir { path, .. } if *path == absent),
        "{err}"
    );

    // A sequence with Ouster/ but no polar/: asking for radar names the missing folder.
    let seq = MulranTree::new(tmp.path(), "KAIST01");
    seq.poses(&[(T0, 0.0, 0.0)]).lidar("Ouster", &[(T0, 1)]);
    let err = MulranSequence::open(&seq.dir)?.radar_scans().unwrap_err();
    assert!(
        matches!(&err, DatasetError::MissingDir { path, .. } if *path == seq.dir.join("polar")),
        "{err}"
    );
    assert!(err.to_string().contains("polar"));

    // A folder that is no sequence at all.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty)?;
    assert!(matches!(
        MulranSequence::open(&empty),
        Err(DatasetError::NotASequence { .. })
    ));
    Ok(())
}

#[test]
fn missing_file() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.radar("polar", &[T0]);
    let err = MulranSequence::open(&seq.dir)?.poses().unwrap_err();
    assert!(
        matches!(&err, DatasetError::MissingFile { path, .. } if *path == seq.dir.join("global_pose.csv")),
        "{err}"
    );

    // RobotCar: a scan listed in radar.timestamps without its PNG, and no ins.csv.
    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.radar(&[(TU, 400), (TU + 250_000, 400)]);
    let lost = trav.dir.join("radar").join(format!("{}.png", TU + 250_000));
    std::fs::remove_file(&lost)?;
    let r = RobotCarTraversal::open(&trav.dir)?;
    let err = r.radar_scans().unwrap_err();
    assert!(
        matches!(&err, DatasetError::MissingFile { path, .. } if *path == lost),
        "{err}"
    );
    let err = r.ins_poses().unwrap_err();
    assert!(
        matches!(&err, DatasetError::MissingFile { path, .. } if path.ends_with("gps/ins.csv")),
        "{err}"
    );
    Ok(())
}

#[test]
fn csv_line_with_wrong_field_count() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[(T0, 0.0, 0.0), (T0 + 1, 0.0, 0.0)]);
    let path = seq.dir.join("global_pose.csv");
    let mut text = std::fs::read_to_string(&path)?;
    text.push_str(&format!("{},1,0,0,5\n", T0 + 2));
    std::fs::write(&path, text)?;
    let err = mulran_pose_error(&seq.dir)?;
    assert!(
        matches!(&err, DatasetError::FieldCount { path: p, line: 3, expected: 13, found: 5 } if *p == path),
        "{err}"
    );
    assert!(err.to_string().contains("global_pose.csv:3"));

    // RobotCar radar.timestamps needs 2 fields.
    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.radar(&[(TU, 400)]);
    std::fs::write(
        trav.dir.join("radar.timestamps"),
        format!("{TU} 1\n{} 1 7\n", TU + 1),
    )?;
    let err = RobotCarTraversal::open(&trav.dir)?
        .radar_timestamps()
        .unwrap_err();
    assert!(
        matches!(
            &err,
            DatasetError::FieldCount {
                line: 2,
                expected: 2,
                found: 3,
                ..
            }
        ),
        "{err}"
    );
    Ok(())
}

#[test]
fn csv_field_that_is_not_a_number() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.ins(&[(TU, 5_735_712.0, 620_084.0)]);
    let path = trav.dir.join("gps/ins.csv");
    let mut text = std::fs::read_to_string(&path)?;
    text.push_str(&format!(
        "{},INS_SOLUTION_GOOD,51.76,-1.26,110.5,5735713.x,620085.0,-110.5,30U,0,0,0,0,0,1\n",
        TU + 1
    ));
    std::fs::write(&path, text)?;
    let err = ins_error(&trav.dir)?;
    assert!(
        matches!(&err, DatasetError::NotANumber { path: p, line: 3, field: "northing", .. } if *p == path),
        "{err}"
    );

    // A timestamp that is not an integer in global_pose.csv.
    let seq = MulranTree::new(tmp.path(), "S");
    std::fs::write(
        seq.dir.join("global_pose.csv"),
        "12.5e3,1,0,0,0,0,1,0,0,0,0,1,0\n",
    )?;
    let err = mulran_pose_error(&seq.dir)?;
    assert!(
        matches!(
            &err,
            DatasetError::NotANumber {
                line: 1,
                field: "t_ns",
                ..
            }
        ),
        "{err}"
    );

    // A header that is not the one of the format.
    std::fs::write(
        &path,
        format!("{}\n", INS_HEADER.replace("northing", "north")),
    )?;
    let err = ins_error(&trav.dir)?;
    assert!(matches!(&err, DatasetError::BadHeader { .. }), "{err}");
    Ok(())
}

#[test]
fn png_of_the_wrong_size() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[(T0, 0.0, 0.0)]);
    // Transposed raw polar image: 400 rows x 3360 columns.
    let bad = seq.dir.join("polar").join(format!("{T0}.png"));
    write_gray_png(&bad, 400, 3360);
    let err = MulranSequence::open(&seq.dir)?.radar_scans().unwrap_err();
    assert!(
        matches!(&err, DatasetError::PngSize { path, rows: 400, cols: 3360, .. } if *path == bad),
        "{err}"
    );

    // RobotCar: 398 rows is not a short scan, it is a wrong size.
    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.radar(&[(TU, 398)]);
    let err = RobotCarTraversal::open(&trav.dir)?
        .radar_scans()
        .unwrap_err();
    assert!(
        matches!(
            &err,
            DatasetError::PngSize {
                rows: 398,
                cols: 3779,
                ..
            }
        ),
        "{err}"
    );

    // Not a PNG at all.
    let trav2 = RobotCarTree::new(tmp.path(), "trav2");
    trav2.radar(&[(TU, 400)]);
    std::fs::write(
        trav2.dir.join("radar").join(format!("{TU}.png")),
        b"not a png",
    )?;
    let err = RobotCarTraversal::open(&trav2.dir)?
        .radar_scans()
        .unwrap_err();
    assert!(matches!(&err, DatasetError::BadPng { .. }), "{err}");
    Ok(())
}

#[test]
fn png_of_the_wrong_bit_depth() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[(T0, 0.0, 0.0)]);
    let bad = seq.dir.join("polar_oxford_form").join(format!("{T0}.png"));
    write_gray16_png(&bad, 400, 3371);
    let s = MulranSequence::open_with(
        &seq.dir,
        radarloc_datasets::MulranConfig {
            radar_folder: radarloc_datasets::MulranRadarFolder::PolarOxfordForm,
        },
    )?;
    let err = s.radar_scans().unwrap_err();
    assert!(
        matches!(&err, DatasetError::PngFormat { path, .. } if *path == bad),
        "{err}"
    );
    assert!(err.to_string().contains("16 bits"), "{err}");
    Ok(())
}

#[test]
fn bin_size_not_a_multiple_of_16() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[(T0, 0.0, 0.0)]).lidar("Ouster", &[(T0, 2)]);
    let bad = seq.dir.join("Ouster").join(format!("{}.bin", T0 + 1));
    std::fs::write(&bad, [0u8; 36])?;
    let err = MulranSequence::open(&seq.dir)?.lidar_scans().unwrap_err();
    assert!(
        matches!(&err, DatasetError::BinSize { path, len: 36, .. } if *path == bad),
        "{err}"
    );
    let err = read_ouster_bin(&bad).unwrap_err();
    assert!(
        matches!(&err, DatasetError::BinSize { len: 36, .. }),
        "{err}"
    );

    // Planar RobotCar LiDAR: same rule.
    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.lidar(&[(TU, 1)]);
    let bad = trav
        .dir
        .join("velodyne_left")
        .join(format!("{}.bin", TU + 1));
    std::fs::write(&bad, [0u8; 20])?;
    assert!(matches!(
        RobotCarTraversal::open(&trav.dir)?.lidar_scans(),
        Err(DatasetError::BinSize { len: 20, .. })
    ));
    assert!(matches!(
        read_velodyne_planar_bin(&bad),
        Err(DatasetError::BinSize { len: 20, .. })
    ));
    Ok(())
}

#[test]
fn empty_point_cloud() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[(T0, 0.0, 0.0), (T0 + 100_000_000, 10.0, 0.0)])
        .lidar("Ouster", &[(T0, 2), (T0 + 100_000_000, 0)]);
    let empty = seq
        .dir
        .join("Ouster")
        .join(format!("{}.bin", T0 + 100_000_000));
    assert!(
        matches!(read_ouster_bin(&empty), Err(DatasetError::EmptyPointCloud { path }) if path == empty)
    );
    assert!(matches!(
        read_velodyne_planar_bin(&empty),
        Err(DatasetError::EmptyPointCloud { .. })
    ));
    // The selection skips it (counted), it is not an error there.
    let sel = MulranSequence::open(&seq.dir)?.select(Sensor::Lidar, &Default::default())?;
    assert_eq!(
        (sel.counts.files, sel.counts.empty, sel.counts.kept),
        (2, 1, 1)
    );
    Ok(())
}

#[test]
fn nan_or_inf_coordinates() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    let path = seq.dir.join("global_pose.csv");
    std::fs::write(&path, format!("{T0},1,0,0,NaN,0,1,0,5,0,0,1,0\n"))?;
    let err = mulran_pose_error(&seq.dir)?;
    assert!(
        matches!(
            &err,
            DatasetError::NonFinite {
                line: 1,
                field: "tx",
                ..
            }
        ),
        "{err}"
    );

    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.gps(&[(TU, 5_736_000.0, f64::INFINITY)]);
    let err =
        radarloc_datasets::poses::read_robotcar_gps(&trav.dir.join("gps/gps.csv")).unwrap_err();
    assert!(
        matches!(
            &err,
            DatasetError::NonFinite {
                line: 2,
                field: "easting",
                ..
            }
        ),
        "{err}"
    );

    // A non-finite LiDAR point.
    let bin = tmp.path().join("nan.bin");
    let mut bytes = Vec::new();
    for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, f32::NAN, 0.0, 0.0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(&bin, bytes)?;
    assert!(matches!(
        read_ouster_bin(&bin),
        Err(DatasetError::NonFinitePoint { index: 1, .. })
    ));
    Ok(())
}

#[test]
fn timestamps_out_of_order() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[(T0, 0.0, 0.0), (T0 + 10, 0.0, 0.0), (T0 + 5, 1.0, 0.0)]);
    let err = mulran_pose_error(&seq.dir)?;
    assert!(
        matches!(&err, DatasetError::OutOfOrder { line: 3, previous, found, .. } if *previous == T0 + 10 && *found == T0 + 5),
        "{err}"
    );

    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.radar(&[(TU, 400)]);
    std::fs::write(
        trav.dir.join("radar.timestamps"),
        format!("{TU} 1\n{TU} 1\n"),
    )?;
    let err = RobotCarTraversal::open(&trav.dir)?
        .radar_timestamps()
        .unwrap_err();
    assert!(
        matches!(&err, DatasetError::OutOfOrder { line: 2, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("radar.timestamps:2"), "{err}");

    trav.ins(&[(TU + 5, 0.0, 0.0), (TU, 0.0, 0.0)]);
    let err = RobotCarTraversal::open(&trav.dir)?.ins_poses().unwrap_err();
    assert!(
        matches!(&err, DatasetError::OutOfOrder { line: 3, .. }),
        "{err}"
    );
    Ok(())
}

#[test]
fn robotcar_scan_with_399_azimuths() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let trav = RobotCarTree::new(tmp.path(), "trav");
    trav.radar(&[(TU, 400), (TU + 250_000, 399)])
        .ins(&[(TU, 0.0, 0.0), (TU + 250_000, 5.0, 0.0)]);
    // Default policy: accepted (warning), the row count is reported for the decoder.
    let r = RobotCarTraversal::open(&trav.dir)?;
    let scans = r.radar_scans()?;
    assert_eq!(
        scans.iter().map(|s| s.azimuths).collect::<Vec<_>>(),
        vec![Some(400), Some(399)]
    );
    let sel = r.select(Sensor::Radar, &Default::default())?;
    assert_eq!(sel.kept[1].azimuths, Some(399));

    let strict = RobotCarTraversal::open_with(
        &trav.dir,
        RobotCarConfig {
            short_scan: ShortScanPolicy::Reject,
            ..Default::default()
        },
    )?;
    let err = strict.radar_scans().unwrap_err();
    assert!(
        matches!(&err, DatasetError::ShortScan { path, rows: 399 } if path.ends_with(format!("{}.png", TU + 250_000))),
        "{err}"
    );
    Ok(())
}

#[test]
fn file_name_that_is_not_a_timestamp() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[(T0, 0.0, 0.0)]).radar("polar", &[T0]);
    let bad = seq.dir.join("polar").join("scan_copy.png");
    write_gray_png(&bad, 3360, 400);
    let err = MulranSequence::open(&seq.dir)?.radar_scans().unwrap_err();
    assert!(
        matches!(&err, DatasetError::BadFileName { path } if *path == bad),
        "{err}"
    );
    Ok(())
}

/// The error of reading `<dir>/global_pose.csv` (which must fail).
fn mulran_pose_error(dir: &std::path::Path) -> anyhow::Result<DatasetError> {
    match radarloc_datasets::poses::read_mulran_poses(&dir.join("global_pose.csv")) {
        Ok(p) => anyhow::bail!("expected an error, read {} poses", p.len()),
        Err(e) => Ok(e),
    }
}

/// The error of reading `<dir>/gps/ins.csv` (which must fail).
fn ins_error(dir: &std::path::Path) -> anyhow::Result<DatasetError> {
    match radarloc_datasets::poses::read_robotcar_ins(&dir.join("gps/ins.csv")) {
        Ok(p) => anyhow::bail!("expected an error, read {} poses", p.len()),
        Err(e) => Ok(e),
    }
}
