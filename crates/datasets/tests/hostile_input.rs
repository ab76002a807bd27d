//! Files that are well-formed enough to pass a size check but wrong: another dataset's
//! layout, blank lines, implausible values, huge declared sizes. Each is a typed error
//! naming the file, never a silently wrong result.

use std::path::{Path, PathBuf};

use radarloc_datasets::poses::parse_mulran_poses;
use radarloc_datasets::{
    parse_ouster_bin, parse_radar_timestamps, png_info_from_bytes, read_ouster_bin,
    read_ouster_bin_with, read_velodyne_planar_bin, DatasetError, EvalSetConfig, EvaluationSet,
    PointCloudConfig, Reading, RobotCarTraversal, Sensor, TaggedTimestamp, TimeUnit,
    TrainingTuples, TupleConfig,
};

const TU: i64 = 1_547_131_046_353_776;

/// An NCLT `velodyne_sync` scan: 8 bytes per point, uint16 x, y, z (metres = raw · 0.005
/// − 100), uint8 intensity, uint8 label. `points` is even, so the size is a multiple of 16.
fn nclt_bin(points: usize) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(points * 8);
    for i in 0..points {
        let metres = [
            (i as f64 * 0.37) % 60.0 - 30.0,
            (i as f64 * 0.11) % 40.0 - 20.0,
            -1.5 + (i % 7) as f64 * 0.3,
        ];
        for m in metres {
            let raw = ((m + 100.0) / 0.005).round() as u16;
            bytes.extend_from_slice(&raw.to_le_bytes());
        }
        bytes.push((i % 200) as u8);
        bytes.push(0);
    }
    bytes
}

#[test]
fn an_nclt_layout_bin_is_not_read_as_float_points() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let path = tmp.path().join("1326030975726043.bin");
    std::fs::write(&path, nclt_bin(2048))?;
    assert_eq!(
        std::fs::metadata(&path)?.len() % 16,
        0,
        "passes the size check"
    );
    for err in [
        read_ouster_bin(&path).unwrap_err(),
        read_velodyne_planar_bin(&path).unwrap_err(),
    ] {
        assert!(
            matches!(&err, DatasetError::ImplausiblePoint { path: p, max_abs_coordinate_m, .. }
                if *p == path && *max_abs_coordinate_m == 1000.0),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("1326030975726043.bin") && msg.contains("NCLT"),
            "{msg}"
        );
    }
    Ok(())
}

#[test]
fn the_coordinate_range_is_configurable_and_checked_per_point() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let path = tmp.path().join("far.bin");
    let points = [[1.0f32, 2.0, 0.5, 7.0], [-1500.0, 3.0, 0.0, 1.0]];
    let bytes: Vec<u8> = points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    std::fs::write(&path, &bytes)?;
    let err = read_ouster_bin(&path).unwrap_err();
    assert!(
        matches!(&err, DatasetError::ImplausiblePoint { index: 1, values, .. } if values[0] == -1500.0),
        "{err}"
    );
    let wide = PointCloudConfig {
        max_abs_coordinate_m: 2000.0,
        ..PointCloudConfig::default()
    };
    assert_eq!(read_ouster_bin_with(&path, &wide)?, points.to_vec());
    // The in-memory twin agrees with the file reader.
    assert_eq!(parse_ouster_bin(&bytes, &path, &wide)?, points.to_vec());

    // More points than the limit: refused from the size alone.
    let few = PointCloudConfig {
        max_points: 1,
        ..wide
    };
    assert!(matches!(
        read_ouster_bin_with(&path, &few),
        Err(DatasetError::TooManyPoints {
            points: 2,
            max_points: 1,
            ..
        })
    ));
    let bad = PointCloudConfig {
        max_abs_coordinate_m: f32::NAN,
        ..wide
    };
    assert!(matches!(
        read_ouster_bin_with(&path, &bad),
        Err(DatasetError::InvalidConfig {
            field: "max_abs_coordinate_m",
            ..
        })
    ));
    Ok(())
}

#[test]
fn a_blank_line_in_radar_timestamps_is_an_error() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path().join("trav");
    std::fs::create_dir_all(dir.join("radar"))?;
    let path = dir.join("radar.timestamps");
    std::fs::write(
        &path,
        format!("{TU} 1\n\n{} 1\n{} 1\n", TU + 250_000, TU + 500_000),
    )?;
    let err = RobotCarTraversal::open(&dir)?
        .radar_timestamps()
        .unwrap_err();
    assert!(
        matches!(&err, DatasetError::BlankLine { path: p, line: 2 } if *p == path),
        "{err}"
    );
    assert!(err.to_string().contains("radar.timestamps:2"), "{err}");
    // A whitespace-only line is blank too.
    let err = parse_radar_timestamps(&format!("{TU} 1\n \t\n{} 1\n", TU + 1), &path).unwrap_err();
    assert!(
        matches!(err, DatasetError::BlankLine { line: 2, .. }),
        "{err}"
    );

    // Blank lines after the last scan drop nothing and are accepted.
    let stamps = parse_radar_timestamps(&format!("{TU} 1\n{} 1\n\n\n", TU + 250_000), &path)?;
    assert_eq!(stamps.len(), 2);
    Ok(())
}

#[test]
fn a_text_file_that_is_not_utf8_is_named() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path().join("trav");
    std::fs::create_dir_all(dir.join("radar"))?;
    let path = dir.join("radar.timestamps");
    std::fs::write(&path, [b'1', b'5', 0xff, 0xfe, b' ', b'1', b'\n'])?;
    let err = RobotCarTraversal::open(&dir)?
        .radar_timestamps()
        .unwrap_err();
    assert!(
        matches!(&err, DatasetError::NotText { path: p } if *p == path),
        "{err}"
    );
    // The in-memory parsers name the file given.
    let err = parse_mulran_poses("1,2,3\n", Path::new("seq/global_pose.csv")).unwrap_err();
    assert!(err.to_string().contains("seq/global_pose.csv:1"), "{err}");
    Ok(())
}

/// A PNG signature and an IHDR chunk declaring `width × height` 8-bit grayscale (and an
/// IEND), no image data.
fn png_header(width: u32, height: u32) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    drop(enc.write_header().unwrap());
    out
}

#[test]
fn a_header_declaring_a_huge_image_is_read_without_allocating_it() -> anyhow::Result<()> {
    let path = Path::new("tall.png");
    let info = png_info_from_bytes(&png_header(3779, (1 << 31) - 1), path)?;
    assert_eq!((info.cols, info.rows), (3779, (1 << 31) - 1));
    Ok(())
}

fn reading(root: &Path, seq: &str, i: i64, x: f64) -> Reading {
    let t = TaggedTimestamp {
        value: 1_566_279_795_000_000_000 + i * 250_000_000,
        unit: TimeUnit::Nanoseconds,
    };
    Reading {
        sensor: Sensor::Radar,
        timestamp: t,
        pose_timestamp: t,
        x,
        y: 0.0,
        path: root
            .join(seq)
            .join("polar")
            .join(format!("{}.png", t.value)),
        sequence_dir: root.join(seq),
        azimuths: None,
    }
}

fn prepared(root: &Path, name: &str) -> PathBuf {
    root.join("prepared/mulran/radar").join(name)
}

#[test]
fn derived_files_store_paths_relative_to_the_data_root() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let root = tmp.path().join("original");
    let readings: Vec<Reading> = (0..6)
        .map(|i| reading(&root, "Sejong01", i, 3.0 * i as f64))
        .collect();
    let tuples = TrainingTuples::build(&readings, TupleConfig::default())?;
    let path = prepared(&root, "train.json");
    assert!(tuples.save_in_root(&path, &root)?, "first save writes");
    let text = std::fs::read_to_string(&path)?;
    assert!(!text.contains(&root.display().to_string()), "{text}");
    assert!(text.contains("\"data_root\": \"../../..\""), "{text}");
    assert!(text.contains("\"Sejong01/polar/"), "{text}");
    let mtime = std::fs::metadata(&path)?.modified()?;
    assert!(
        !tuples.save_in_root(&path, &root)?,
        "an identical file is left alone"
    );
    assert_eq!(std::fs::metadata(&path)?.modified()?, mtime);

    // The file moved with its root resolves against the new root.
    let copy = tmp.path().join("copy");
    std::fs::create_dir_all(prepared(&copy, ""))?;
    std::fs::copy(&path, prepared(&copy, "train.json"))?;
    std::fs::remove_dir_all(&root)?;
    let back = TrainingTuples::load(&prepared(&copy, "train.json"), &TupleConfig::default())?;
    let moved: Vec<Reading> = (0..6)
        .map(|i| reading(&copy, "Sejong01", i, 3.0 * i as f64))
        .collect();
    assert_eq!(back.readings, moved);
    assert_eq!(back.tuples, tuples.tuples);
    assert_eq!(
        back.readings[2].derived_path("polar_384_128"),
        copy.join(format!(
            "Sejong01/polar_384_128/{}.png",
            1_566_279_795_000_000_000i64 + 500_000_000
        ))
    );

    // Evaluation sets too, from the text in memory.
    let set = EvaluationSet::build("sejong", &moved[..3], &moved[3..], EvalSetConfig::default())?;
    let eval = prepared(&copy, "eval_sejong.json");
    set.save_in_root(&eval, &copy)?;
    let text = std::fs::read_to_string(&eval)?;
    assert_eq!(
        EvaluationSet::from_json(&text, &eval, &EvalSetConfig::default())?,
        set
    );
    Ok(())
}

#[test]
fn old_or_foreign_paths_in_derived_files_are_refused() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let root = tmp.path().join("root");
    let readings: Vec<Reading> = (0..3)
        .map(|i| reading(&root, "KAIST01", i, i as f64))
        .collect();
    let tuples = TrainingTuples::build(&readings, TupleConfig::default())?;
    let path = prepared(&root, "train.json");
    tuples.save_in_root(&path, &root)?;
    let text = std::fs::read_to_string(&path)?;

    // Version 1 stored the paths as given (absolute, or relative to the working folder).
    let v1 = text.replacen(
        &format!("\"version\": {}", TrainingTuples::VERSION),
        "\"version\": 1",
        1,
    );
    let err = TrainingTuples::from_json(&v1, &path, &TupleConfig::default()).unwrap_err();
    assert!(
        matches!(&err, DatasetError::VersionMismatch { found, .. } if found == "1"),
        "{err}"
    );
    assert!(err.to_string().contains("regenerate"), "{err}");

    // An absolute path, or one climbing out of the root, is not a root-relative path.
    for bad in ["/elsewhere/KAIST01", "../KAIST01"] {
        let forged = text.replace("\"KAIST01\"", &format!("{bad:?}"));
        assert_ne!(forged, text);
        let err = TrainingTuples::from_json(&forged, &path, &TupleConfig::default()).unwrap_err();
        assert!(
            matches!(&err, DatasetError::BadStoredPath { path: p, .. } if *p == path),
            "{bad}: {err}"
        );
    }
    let forged = text.replace("\"../../..\"", "\"/\"");
    assert!(matches!(
        TrainingTuples::from_json(&forged, &path, &TupleConfig::default()),
        Err(DatasetError::BadStoredPath { .. })
    ));

    // Saving a reading that lies outside the root given is an error naming it.
    let stranger = reading(&tmp.path().join("other"), "KAIST02", 9, 0.0);
    let mixed = TrainingTuples::build(
        &[readings[0].clone(), stranger.clone()],
        TupleConfig::default(),
    )?;
    let err = mixed.save_in_root(&path, &root).unwrap_err();
    assert!(
        matches!(&err, DatasetError::BadStoredPath { path: p, .. } if *p == stranger.path),
        "{err}"
    );
    Ok(())
}
